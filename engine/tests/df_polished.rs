//! The limit-cycle check as the analysis runs it — searched on a spline of each loop's L(jω)
//! through the analysis grid and polished on the exact L — against the exact search (every
//! evaluation of L exact), on the nominal Shuttle and perturbed cases.

use disperse_engine::analysis::{prepare_case, schur_loop, AnalysisOptions};
use disperse_engine::control::{design, Config};
use disperse_engine::limitcycle::{check_loop_with_scan, rcs_describing, scan_values};
use disperse_engine::plant::mixing;
use disperse_engine::vehicle::builtin;

/// Verdicts (predicted, number of cycles, Loeb stability) identical; cycles within 1e-8
/// relative (both are Newton roots to |1 + L·N| ≤ 1e-10); DF margins within 1e-6 dB and 1e-5°
/// (the polish projects the spline's minimiser onto the exact curve: second order in the
/// spline's error). Measured over 40 such cases: 1.7e-10, 6e-11, 1.8e-9 dB, 7.6e-9°. And the
/// point of it: at most 300 exact frequencies beyond those of the margins (the exact search needs
/// about 8,900 for the nominal case).
#[test]
fn polished_search_equals_the_exact_search() {
    let (_, v0) = builtin("shuttle-entry").unwrap();
    let d = design(&v0).unwrap();
    let opts = AnalysisOptions::default();
    let df = rcs_describing(&mixing(&v0).unwrap(), &v0.rcs, &Default::default()).unwrap();
    let mut predicted = 0;
    let mut margins = 0;
    for k in 0..10u64 {
        let mut v = v0.clone();
        // A deterministic spread of ±25 % on the coefficients that move the RCS loops.
        let s = |i: u64| 1.0 + 0.25 * (((k * 7 + i * 13) % 17) as f64 / 8.0 - 1.0);
        if k > 0 {
            v.aero.cm_alpha *= s(1);
            v.aero.cn_beta *= s(2);
            v.aero.cl_beta *= s(3);
            v.flight.qbar_psf *= s(4);
            v.flex.frequency_scale *= 1.0 + 0.1 * (s(5) - 1.0);
        }
        // Frequencies the margins alone evaluate (grid and crossover refinement).
        let margins_only = prepare_case(&v, &d, &opts)
            .unwrap()
            .finish(None, None)
            .unwrap()
            .frequency_points;
        let p = prepare_case(&v, &d, &opts).unwrap();
        let mut exact = Vec::new();
        for cfg in [Config::RcsOnly, Config::Blended] {
            let closed = cfg.loops();
            for &lp in closed.iter().filter(|l| l.is_rcs()) {
                let others = cfg.others(lp);
                let scan = scan_values(&df, lp.index());
                let mut f = |w: f64| schur_loop(&p.model.loop_matrix(w), lp.index(), &others);
                exact.push(check_loop_with_scan(&df, lp.index(), scan, &mut f).unwrap());
            }
        }
        let a = p.finish(None, Some(&df)).unwrap();
        assert!(
            a.frequency_points <= margins_only + 300,
            "case {k}: {} frequencies, {margins_only} for the margins alone",
            a.frequency_points
        );
        assert_eq!(a.limit_cycles.len(), exact.len());
        for (e, r) in exact.iter().zip(&a.limit_cycles) {
            let what = format!("case {k} {}/{}", r.config.name(), r.lp.name());
            let q = &r.result;
            assert_eq!(e.predicted, q.predicted, "{what}");
            assert_eq!(e.cycles.len(), q.cycles.len(), "{what}: {e:?} vs {q:?}");
            for (c, d) in e.cycles.iter().zip(&q.cycles) {
                assert_eq!(c.stable_cycle, d.stable_cycle, "{what}");
                assert!(
                    (c.amplitude / d.amplitude - 1.0).abs() < 1e-8,
                    "{what}: {c:?} vs {d:?}"
                );
                assert!(
                    (c.freq_rad_s / d.freq_rad_s - 1.0).abs() < 1e-8,
                    "{what}: {c:?} vs {d:?}"
                );
                predicted += 1;
            }
            for (x, y, tol) in [
                (e.df_gain_margin_db, q.df_gain_margin_db, 1e-6),
                (e.df_phase_margin_deg, q.df_phase_margin_deg, 1e-5),
            ] {
                match (x, y) {
                    (None, None) => {}
                    (Some(x), Some(y)) if x.is_infinite() || y.is_infinite() => {
                        assert_eq!(x, y, "{what}")
                    }
                    (Some(x), Some(y)) => {
                        assert!((x - y).abs() < tol, "{what}: {x} vs {y}");
                        margins += 1;
                    }
                    other => panic!("{what}: {other:?}"),
                }
            }
        }
    }
    // Both kinds of result were compared, many times.
    assert!(
        predicted >= 10 && margins >= 40,
        "{predicted} cycles, {margins} margins"
    );
}

/// The spline passes through its knots and, at the analysis grid's 60 points per decade,
/// follows a smooth loop shape to better than 1e-5 relative between them.
#[test]
fn log_spline_interpolates_a_smooth_response() {
    use disperse_engine::limitcycle::LogSpline;
    use faer::c64;
    let g = |w: f64| c64::new(1.0, 0.0) / (c64::new(1.0, w) * c64::new(0.1 * w, 1.0));
    let knots: Vec<f64> = (0..=240)
        .map(|i| 10f64.powf(-2.0 + i as f64 / 60.0))
        .collect();
    let s = LogSpline::new(knots.iter().map(|&w| (w, g(w))).collect()).unwrap();
    for &w in &knots {
        assert!((s.eval(w) - g(w)).norm() <= 1e-15 * g(w).norm(), "{w}");
    }
    let mut worst = 0.0f64;
    // Away from the ends, where the natural end condition (zero curvature) does not hold.
    for w in knots[10..knots.len() - 10]
        .windows(2)
        .map(|p| (p[0] * p[1]).sqrt())
    {
        worst = worst.max((s.eval(w) - g(w)).norm() / g(w).norm());
    }
    assert!(worst < 1e-5 && worst > 0.0, "{worst}");
    assert!(LogSpline::new(vec![(1.0, g(1.0)), (2.0, g(2.0))]).is_none());
}
