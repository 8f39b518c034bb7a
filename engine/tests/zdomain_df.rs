//! The describing-function check on the sampled loop, against independent computations of
//! both sides of the harmonic balance L(e^{jωT})·N(a) = −1.

use disperse_engine::analysis::AnalysisOptions;
use disperse_engine::control::{design, Config, LoopId};
use disperse_engine::describing::{JetModel, PulseWidthModulator, RcsAxis, StaticNonlinearity};
use disperse_engine::limitcycle::rcs_describing_sampled;
use disperse_engine::plant::mixing;
use disperse_engine::ss::StateSpace;
use disperse_engine::vehicle::builtin;
use disperse_engine::zdomain::{analyze_case_z_with_df, DiscreteCaseModel, SampledOptions};
use faer::c64;
use faer::prelude::*;
use faer::Mat;

/// C (zI − A)⁻¹ B + D of a SISO discrete system at z = e^{jθ}, by a dense complex LU (the
/// analysis evaluates the w-plane form with its block-structured solver instead).
fn dense_response(ss: &StateSpace, theta: f64) -> c64 {
    let n = ss.nx();
    let z = c64::new(theta.cos(), theta.sin());
    let m = Mat::from_fn(n, n, |i, j| {
        let a = c64::new(-ss.a[(i, j)], 0.0);
        if i == j {
            a + z
        } else {
            a
        }
    });
    let b = Mat::from_fn(n, 1, |i, _| c64::new(ss.b[(i, 0)], 0.0));
    let x = m.partial_piv_lu().solve(&b);
    let mut y = c64::new(ss.d[(0, 0)], 0.0);
    for j in 0..n {
        y += x[(j, 0)] * ss.c[(0, j)];
    }
    y
}

/// N(a) = (j/(πa))·∫ f(a sin θ) e^{−jθ} dθ by the midpoint rule on 400,000 points: no switching
/// points, no adaptivity (each of the characteristic's few jumps costs at most 2π/M of
/// integrand, so the error is below 1e-4 relative).
fn brute_force_df(nl: &dyn StaticNonlinearity, a: f64) -> c64 {
    let m = 400_000;
    let h = std::f64::consts::TAU / m as f64;
    let (mut s, mut c) = (0.0, 0.0);
    for k in 0..m {
        let th = (k as f64 + 0.5) * h;
        let y = nl.eval(a * th.sin());
        s += y * th.sin();
        c += y * th.cos();
    }
    c64::new(
        s * h / (std::f64::consts::PI * a),
        c * h / (std::f64::consts::PI * a),
    )
}

/// Every harmonic balance the z-domain check reports (the source's 40 ms sampling, 20 ms
/// computational delay, one estimate z⁻¹; modulators tied to the sampling) is checked with L
/// recomputed from the broken loop's discrete state space and N from the period-averaged jet
/// logic by brute force, one side at a time: N is real (the characteristic is odd and
/// memoryless), so L(e^{jωT}) must lie on the negative real axis at the reported ω (to
/// 1e-6 rad: the search refines ω to 1e-9 relative), and the amplitude must be where the exact
/// N equals −1/L (to 0.5 %: the search uses N tabulated and interpolated, and just above the
/// 0.008 activation gate N rises from 0 within a fraction of a percent of a, where a 2 % error
/// of the interpolated N is a 0.1–0.3 % error of the amplitude).
#[test]
fn sampled_limit_cycles_satisfy_the_harmonic_balance() {
    let (_, v) = builtin("shuttle-entry").unwrap();
    let d = design(&v).unwrap();
    let opts = AnalysisOptions::default();
    let z = SampledOptions::from_vehicle(&v);
    let t = z.sample_period_s;
    let mix = mixing(&v).unwrap();
    let df = rcs_describing_sampled(
        &mix,
        &v.rcs,
        t,
        0.95 * z.nyquist_rad_s(),
        &Default::default(),
    )
    .unwrap();
    assert!(df.freq_range_rad_s.1 < z.nyquist_rad_s());
    let a = analyze_case_z_with_df(&v, &d, &opts, &z, Some(&df)).unwrap();
    assert_eq!(a.limit_cycles.len(), 8);
    let model = DiscreteCaseModel::new(&v, &d, &opts, &z).unwrap();
    let pwm = PulseWidthModulator::new(t, v.rcs.pwm_min_on_time_s).unwrap();
    let mut balances = 0;
    let mut worst_amplitude = 0.0f64;
    for r in &a.limit_cycles {
        let others: Vec<LoopId> = r
            .config
            .loops()
            .into_iter()
            .filter(|&l| l != r.lp)
            .collect();
        let ol = model.open_loop(&others, r.lp);
        let axis = r.lp.index();
        for c in &r.result.cycles {
            assert!(c.freq_rad_s < 0.95 * z.nyquist_rad_s());
            let l = dense_response(&ol.ss, c.freq_rad_s * t);
            let nl = RcsAxis::from_mats(
                mix.kjmix.as_ref(),
                mix.jet_effect.as_ref(),
                axis,
                v.rcs.activation_threshold,
                JetModel::Pwm(pwm),
            )
            .unwrap();
            let what = format!(
                "{}/{} at ω = {}",
                r.config.name(),
                r.lp.name(),
                c.freq_rad_s
            );
            let phase = (-l).im.atan2((-l).re);
            assert!(phase.abs() < 1e-6, "{what}: arg(−L) = {phase} (L = {l:?})");
            // The amplitude where the exact N equals −1/L: bisection on the smallest bracket
            // around the reported amplitude (N rises just above the gate and falls in
            // saturation, so a loop may balance on either branch).
            let target = -1.0 / l.re;
            let f = |a: f64| brute_force_df(&nl, a).re - target;
            let (mut lo, mut hi) = [0.005, 0.01, 0.02, 0.05, 0.1, 0.2]
                .into_iter()
                .map(|d| {
                    let lo = (c.amplitude * (1.0 - d)).max(v.rcs.activation_threshold);
                    (lo, c.amplitude * (1.0 + d))
                })
                .find(|&(lo, hi)| f(lo).signum() != f(hi).signum())
                .unwrap_or_else(|| panic!("{what}: no bracket around a = {}", c.amplitude));
            let rising = f(lo) < 0.0;
            for _ in 0..40 {
                let mid = 0.5 * (lo + hi);
                if (f(mid) < 0.0) == rising {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let a1 = 0.5 * (lo + hi);
            let rel = (c.amplitude / a1 - 1.0).abs();
            assert!(
                rel < 5e-3,
                "{what}: amplitude {} vs exact {a1}",
                c.amplitude
            );
            worst_amplitude = worst_amplitude.max(rel);
            balances += 1;
        }
    }
    // As in s: the pitch and yaw RCS loops limit-cycle with the surfaces open, nothing does
    // with them closed.
    let row = |cfg: Config, lp: LoopId| {
        a.limit_cycles
            .iter()
            .find(|r| r.config == cfg && r.lp == lp)
            .unwrap()
    };
    for lp in [LoopId::PitchRcs, LoopId::YawRcs] {
        let r = row(Config::RcsOnly, lp);
        assert!(r.result.predicted, "{}", lp.name());
        assert!(
            r.result.cycles.iter().any(|c| c.stable_cycle),
            "{}",
            lp.name()
        );
    }
    for lp in [LoopId::RollRcs, LoopId::PitchRcs, LoopId::YawRcs] {
        let r = row(Config::Blended, lp);
        assert!(!r.result.predicted, "{}", lp.name());
        let gm = r.result.df_gain_margin_db.unwrap();
        assert!(gm > 3.0 && gm.is_finite(), "{}: {gm}", lp.name());
    }
    assert!(balances >= 2, "{balances}");
    eprintln!("{balances} harmonic balances; worst amplitude error {worst_amplitude:.2e}");
}

/// With modulators tied to the sampling, N is frequency independent and equal to the static
/// DF of the period-averaged jet logic at T (here checked at three amplitudes and two
/// frequencies against the brute-force integral, 1e-4 relative to the ideal gain 1).
#[test]
fn sampled_modulator_tables_are_the_period_averaged_static_df() {
    let (_, v) = builtin("shuttle-entry").unwrap();
    let mix = mixing(&v).unwrap();
    let t = 0.05;
    let df = rcs_describing_sampled(&mix, &v.rcs, t, 50.0, &Default::default()).unwrap();
    assert_eq!(df.freq_range_rad_s.1, 30.0_f64.min(50.0));
    let pwm = PulseWidthModulator::new(t, v.rcs.pwm_min_on_time_s).unwrap();
    for axis in 0..3 {
        let table = df.tables[axis].as_ref().unwrap();
        let nl = RcsAxis::from_mats(
            mix.kjmix.as_ref(),
            mix.jet_effect.as_ref(),
            axis,
            v.rcs.activation_threshold,
            JetModel::Pwm(pwm),
        )
        .unwrap();
        for &a in &table.amplitudes()[table.amplitudes().len() / 3..][..3] {
            let want = brute_force_df(&nl, a);
            for w in [0.1, 20.0] {
                let got = table.interpolate(a, w);
                assert!(
                    (got - want).norm() < 1e-4,
                    "axis {axis}, a = {a}: {got:?} vs {want:?}"
                );
            }
        }
    }
    assert!(df.tables[3].is_none());
}
