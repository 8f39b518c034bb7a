//! Margin invariants over random loops (proptest): scaling a loop by k moves every phase
//! crossover's gain margin by −20·log10 k and leaves its frequency; adding a delay τ lowers
//! the phase margin at every gain crossover by ωᵢ·τ and leaves the crossover; a stable loop
//! with a tiny gain has no gain crossover.
//!
//! Loops: L(s) = K·e^{−sτ} / (s·(s/p₁ + 1)·(s/p₂ + 1)), a type-1 loop with two lags and a
//! delay, the shape of an attitude loop with actuator and sensor lags.

use disperse_engine::margins::{analysis_grid, loop_margins, CrossoverKind, MarginOptions};
use faer::c64;
use proptest::prelude::*;

fn response(k: f64, p1: f64, p2: f64, tau: f64) -> impl FnMut(f64) -> c64 {
    move |w: f64| {
        let s = c64::new(0.0, w);
        let one = c64::new(1.0, 0.0);
        let delay = c64::new((w * tau).cos(), -(w * tau).sin());
        c64::new(k, 0.0) * delay / (s * (s / p1 + one) * (s / p2 + one))
    }
}

fn grid() -> Vec<f64> {
    analysis_grid(1e-3, 1e3, 60, 0.0, &[])
}

/// Crossovers of one kind, by frequency.
fn of_kind(l: &mut dyn FnMut(f64) -> c64, kind: CrossoverKind) -> Vec<(f64, f64)> {
    loop_margins(l, &grid(), &MarginOptions::default())
        .crossovers
        .into_iter()
        .filter(|c| c.kind == kind)
        .map(|c| (c.freq_rad_s, c.margin))
        .collect()
}

fn wrap_deg(x: f64) -> f64 {
    let y = (x + 180.0).rem_euclid(360.0) - 180.0;
    if y == -180.0 {
        180.0
    } else {
        y
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn scaling_a_loop_moves_every_gain_margin_by_minus_20_log_k(
        k in 0.05f64..20.0, p1 in 0.5f64..20.0, p2 in 20.0f64..200.0,
        tau in 0.0f64..0.05, scale in 0.1f64..10.0,
    ) {
        let a = of_kind(&mut response(k, p1, p2, tau), CrossoverKind::Phase);
        let b = of_kind(&mut response(k * scale, p1, p2, tau), CrossoverKind::Phase);
        // The phase does not depend on the gain: the same phase crossovers, to the 1e-9
        // relative refinement tolerance (hence 1e-7 on frequency, 1e-6 dB on margins).
        prop_assert_eq!(a.len(), b.len(), "{:?} vs {:?}", a, b);
        prop_assert!(!a.is_empty(), "a lagging type-1 loop crosses −180°");
        for ((wa, ga), (wb, gb)) in a.iter().zip(&b) {
            prop_assert!((wa - wb).abs() <= 1e-7 * wa, "{} vs {}", wa, wb);
            prop_assert!((gb - (ga - 20.0 * scale.log10())).abs() < 1e-6, "{} vs {} for ×{}", ga, gb, scale);
        }
    }

    #[test]
    fn a_delay_lowers_every_phase_margin_by_omega_tau(
        k in 0.05f64..20.0, p1 in 0.5f64..20.0, p2 in 20.0f64..200.0,
        tau in 0.001f64..0.2,
    ) {
        let a = of_kind(&mut response(k, p1, p2, 0.0), CrossoverKind::Gain);
        let b = of_kind(&mut response(k, p1, p2, tau), CrossoverKind::Gain);
        // |e^{−jωτ}| = 1: the gain crossovers stay where they are.
        prop_assert_eq!(a.len(), b.len(), "{:?} vs {:?}", a, b);
        prop_assert!(!a.is_empty(), "an integrating loop has a gain crossover");
        for ((wa, pa), (wb, pb)) in a.iter().zip(&b) {
            prop_assert!((wa - wb).abs() <= 1e-7 * wa);
            let want = wrap_deg(pa - wa * tau * 180.0 / std::f64::consts::PI);
            prop_assert!((wrap_deg(pb - want)).abs() < 1e-6, "PM {} → {}, expected {} (ω {} τ {})", pa, pb, want, wa, tau);
        }
    }

    #[test]
    fn a_stable_loop_with_a_tiny_gain_has_no_gain_crossover(
        k in 1e-9f64..1e-4, p1 in 0.5f64..20.0, p2 in 20.0f64..200.0, tau in 0.0f64..0.2,
    ) {
        // Without the integrator: |L| ≤ k < 1 at every frequency.
        let mut l = |w: f64| response(k, p1, p2, tau)(w) * c64::new(0.0, w);
        let m = loop_margins(&mut l, &grid(), &MarginOptions::default());
        prop_assert!(m.crossovers.iter().all(|c| c.kind != CrossoverKind::Gain));
        prop_assert_eq!(m.pm_deg, None);
        prop_assert_eq!(m.dm_s, None);
        // Every phase crossover is at |L| < 1: its gain margin is positive, at least −20·log10 k.
        if let Some(g) = m.gm_high_db {
            prop_assert!(g >= -20.0 * k.log10() - 1e-9, "{}", g);
        }
        prop_assert_eq!(m.gm_low_db, None);
    }
}
