//! z-domain analysis against the continuous one: convergence as T → 0, and the computational
//! delay as an exact phase lag of the loop transfer matrix.

use disperse_engine::analysis::{analyze_case, AnalysisOptions};
use disperse_engine::control::design;
use disperse_engine::vehicle::builtin;
use disperse_engine::zdomain::{analyze_case_z, DiscreteCaseModel, SampledOptions};
use faer::c64;

fn no_sensor_delays() -> disperse_engine::vehicle::Vehicle {
    let (_, mut v) = builtin("shuttle-entry").unwrap();
    v.sensors.gyro.delay_s = 0.0;
    v.sensors.accelerometer.delay_s = 0.0;
    v.sensors.alpha_beta_delay_s = 0.0;
    v.sensors.attitude_delay_s = 0.0;
    v
}

/// With T = 1 ms and no added delays the sampled loop is the continuous one behind the
/// zero-order hold, whose lag is ωT/2 to O((ωT)³); Tustin's frequency warping and aliasing
/// are O((ωT)²) ≈ 1e-5 at these crossovers. The hold lag also acts inside the loops that stay
/// closed, which changes a loop-at-a-time response by more than a pure phase lag, also at
/// O(ωT) (measured: up to 0.068°, blended roll_aero, where the other six loops are closed). So each
/// PM must be the continuous PM less ω_c·T/2 to 0.1° (the hold lag itself is 0.07° at 2.5 rad/s), each crossover frequency
/// within 1 %, and each upper GM within 0.05 dB once the same hold lag is accounted for
/// (it moves the phase crossovers, at up to 27 rad/s, by 0.8°: GM changes by up to ~0.1 dB
/// without it, so the bare comparison is held to 0.15 dB).
#[test]
fn discrete_margins_converge_to_the_continuous_ones() {
    let v = no_sensor_delays();
    let d = design(&v).unwrap();
    let opts = AnalysisOptions::default();
    let s = analyze_case(&v, &d, &opts).unwrap();
    let t = 1e-3;
    let z = analyze_case_z(
        &v,
        &d,
        &opts,
        &SampledOptions {
            sample_period_s: t,
            input_delay_s: 0.0,
            estimate_delay_samples: 0,
        },
    )
    .unwrap();
    let mut compared = 0;
    for (ls, lz) in s.loops.iter().zip(&z.loops) {
        assert_eq!((ls.config, ls.lp), (lz.config, lz.lp));
        let (ms, mz) = (&ls.margins, &lz.margins);
        if let (Some(ps), Some(pz), Some(ws), Some(wz)) =
            (ms.pm_deg, mz.pm_deg, ms.pm_freq_rad_s, mz.pm_freq_rad_s)
        {
            let want = ps - (ws * t / 2.0).to_degrees();
            assert!(
                (pz - want).abs() < 0.1,
                "{}/{}: PM {pz} in z, {ps} in s, expected {want}",
                ls.config.name(),
                ls.lp.name()
            );
            // A shallow |L| slope turns the small gain change into a larger frequency shift.
            assert!(
                (wz - ws).abs() < 1e-2 * ws,
                "{}/{}: crossover {wz} in z, {ws} in s",
                ls.config.name(),
                ls.lp.name()
            );
            compared += 1;
        }
        if let (Some(gs), Some(gz)) = (ms.gm_high_db, mz.gm_high_db) {
            assert!(
                (gz - gs).abs() < 0.15,
                "{}/{}: GM {gz} dB in z, {gs} dB in s",
                ls.config.name(),
                ls.lp.name()
            );
            compared += 1;
        }
    }
    assert!(compared >= 20, "only {compared} margins compared");
    // Eigenvalues: the equivalent s-plane largest real part matches the continuous one to
    // 1e-5 1/s (measured 2.4e-6 on the 2.2e-4 1/s aero_only phugoid).
    for (es, ez) in s.eigen.iter().zip(&z.eigen) {
        assert_eq!(es.stable, ez.stable, "{}", es.config.name());
        assert!(
            (es.max_real - ez.max_real_equiv).abs() < 1e-5,
            "{}: max Re {} in s, {} in z",
            es.config.name(),
            es.max_real,
            ez.max_real_equiv
        );
    }
}

/// A computational delay of m whole samples multiplies the whole loop transfer matrix by
/// z^{−m} = e^{−jωmT}: at the loop's gain crossover, PM falls by exactly ω_c·τ. Checked to
/// 1e-6 of the largest entry from 0.5 rad/s up (measured 1e-7 at T = 40 ms, 1e-9 at 1 ms:
/// the w-plane transform (I + A)⁻¹ of the augmented plant costs digits that were not traced
/// further; it is far below what moves a margin).
#[test]
fn whole_sample_delay_is_exactly_a_phase_lag_of_the_loop() {
    let v = no_sensor_delays();
    let d = design(&v).unwrap();
    let opts = AnalysisOptions::default();
    for (t, m) in [(1e-3, 20usize), (0.04, 1)] {
        let at = |tau: f64| {
            DiscreteCaseModel::new(
                &v,
                &d,
                &opts,
                &SampledOptions {
                    sample_period_s: t,
                    input_delay_s: tau,
                    estimate_delay_samples: 0,
                },
            )
            .unwrap()
        };
        let (m0, m1) = (at(0.0), at(m as f64 * t));
        for w in [0.5, 2.5, 9.4, 30.0] {
            let (l0, l1) = (m0.loop_transfer(w), m1.loop_transfer(w));
            let rot = c64::new((w * m as f64 * t).cos(), -(w * m as f64 * t).sin());
            let scale = (0..7)
                .flat_map(|i| (0..7).map(move |j| (i, j)))
                .map(|(i, j)| l0[(i, j)].norm())
                .fold(0.0, f64::max);
            for i in 0..7 {
                for j in 0..7 {
                    let e = (l1[(i, j)] - l0[(i, j)] * rot).norm();
                    assert!(
                        e <= 1e-6 * scale,
                        "T={t} w={w} ({i},{j}): {e:e} of {scale:e}"
                    );
                }
            }
        }
    }
}
