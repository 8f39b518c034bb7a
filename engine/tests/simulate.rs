//! Independent checks of the time-domain integrator.
//!
//! A relay in negative feedback around G(s) = K/(s(s+1)(s+10)) has an exact symmetric limit
//! cycle that Tsypkin's method gives in closed form (the partial-fraction terms of G driven by
//! a square wave); the describing function only approximates it (ω = √10, a = 4M|G(j√10)|/π).
//! The loop is simulated with the engine's exact-discretisation stepper on a different
//! realisation of G (controllable canonical form), the relay switching inside a step handled
//! as the jets are (input averaged over the step, so the impulse is exact).

use disperse_engine::simulate::{expm, measure, zoh, Stepper};
use faer::Mat;
use std::f64::consts::PI;

const K: f64 = 10.0;
const M: f64 = 1.0;

/// Partial fractions of K/(s(s+1)(s+10)): K[1/(10 s) − 1/(9 (s+1)) + 1/(90 (s+10))].
const RES: [(f64, f64); 3] = [(0.0, 0.1), (1.0, -1.0 / 9.0), (10.0, 1.0 / 90.0)];

/// y at the switching instant of the symmetric cycle with half-period θ (u: +M → −M at 0).
fn y_at_switch(theta: f64) -> f64 {
    K * RES
        .iter()
        .map(|&(p, c)| {
            let x0 = if p == 0.0 {
                M * theta / 2.0
            } else {
                M / p * (p * theta / 2.0).tanh()
            };
            c * x0
        })
        .sum::<f64>()
}

/// y(t) on the half-period after the switch (u = −M).
fn y_after_switch(theta: f64, t: f64) -> f64 {
    K * RES
        .iter()
        .map(|&(p, c)| {
            let x = if p == 0.0 {
                M * theta / 2.0 - M * t
            } else {
                let x0 = M / p * (p * theta / 2.0).tanh();
                -M / p + (x0 + M / p) * (-p * t).exp()
            };
            c * x
        })
        .sum::<f64>()
}

/// The exact cycle: (ω, amplitude of y).
fn tsypkin_cycle() -> (f64, f64) {
    // y(0) = 0 has its root between θ = 0.5 and 2 (DF: θ ≈ π/√10 ≈ 0.99).
    let (mut lo, mut hi) = (0.5, 2.0);
    assert!(y_at_switch(lo) * y_at_switch(hi) < 0.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if y_at_switch(lo) * y_at_switch(mid) <= 0.0 {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    let theta = 0.5 * (lo + hi);
    // Peak of y over the half-period: fine scan, then golden-section refinement.
    let n = 4000;
    let k = (0..=n)
        .max_by(|&a, &b| {
            let f = |i: usize| y_after_switch(theta, theta * i as f64 / n as f64);
            f(a).total_cmp(&f(b))
        })
        .unwrap();
    let (mut a, mut b) = (
        theta * (k.saturating_sub(1)) as f64 / n as f64,
        theta * ((k + 1).min(n)) as f64 / n as f64,
    );
    let g = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..100 {
        let (c, d) = (b - g * (b - a), a + g * (b - a));
        if y_after_switch(theta, c) > y_after_switch(theta, d) {
            b = d;
        } else {
            a = c;
        }
    }
    (PI / theta, y_after_switch(theta, 0.5 * (a + b)))
}

/// Simulates the relay loop with step h for `duration` s; returns (t, y).
fn simulate_relay(h: f64, duration: f64) -> (Vec<f64>, Vec<f64>) {
    // Controllable canonical form of K/(s³ + 11 s² + 10 s).
    let a = Mat::from_fn(3, 3, |i, j| match (i, j) {
        (0, 1) | (1, 2) => 1.0,
        (2, 1) => -10.0,
        (2, 2) => -11.0,
        _ => 0.0,
    });
    let b = Mat::from_fn(3, 1, |i, _| if i == 2 { 1.0 } else { 0.0 });
    let y_of = |s: &Stepper| K * s.x_at(0);
    let mut st = Stepper::new(a.as_ref(), b.as_ref(), h);
    st.set_x(0, 0.01);
    let relay = |y: f64| if y > 0.0 { -M } else { M };
    let steps = (duration / h).round() as usize;
    let (mut t, mut y) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
    let mut u = relay(y_of(&st));
    for k in 0..steps {
        let y0 = y_of(&st);
        t.push(k as f64 * h);
        y.push(y0);
        st.set_u(&[u]);
        let saved = st.clone();
        st.step();
        let y1 = y_of(&st);
        if relay(y1) != u {
            // The relay switched inside the step: the crossing by linear interpolation, the
            // step redone with the input averaged over it.
            let f = (y0 / (y0 - y1)).clamp(0.0, 1.0);
            let u_new = relay(y1);
            st = saved;
            st.set_u(&[f * u + (1.0 - f) * u_new]);
            st.step();
            u = u_new;
        }
    }
    (t, y)
}

#[test]
fn relay_loop_matches_the_exact_tsypkin_cycle() {
    let (w_exact, a_exact) = tsypkin_cycle();
    // The DF approximation of the same cycle.
    let w_df = 10f64.sqrt();
    let a_df = 4.0 * M * K / (110.0 * PI);
    // Tsypkin vs DF: the cycle is close to, but not exactly, the DF's (its square-wave
    // harmonics are filtered by a −60 dB/decade plant).
    assert!((w_exact / w_df - 1.0).abs() < 0.05, "{w_exact} vs {w_df}");
    assert!((a_exact / a_df - 1.0).abs() < 0.15, "{a_exact} vs {a_df}");
    for h in [1e-3, 4e-3] {
        let (t, y) = simulate_relay(h, 60.0);
        let o = measure(&t, &y, 30.0, 1e-6);
        assert!(o.sustained, "h={h}: {o:?}");
        let w = o.freq_rad_s.unwrap();
        eprintln!(
            "exact ω {w_exact:.6} a {a_exact:.6}; DF ω {w_df:.6} a {a_df:.6}; simulated (h = {h}) ω {w:.6} a {:.6}",
            o.amplitude
        );
        // Exact discretisation + in-step switching: errors are O(h²) in the switching time
        // and the sampled peak is within ω²a·h²/8 of the true one.
        assert!(
            (w / w_exact - 1.0).abs() < 2e-4,
            "h={h}: ω {w} vs exact {w_exact} (DF {w_df})"
        );
        assert!(
            (o.amplitude / a_exact - 1.0).abs() < 2e-4,
            "h={h}: a {} vs exact {a_exact} (DF {a_df})",
            o.amplitude
        );
    }
}

#[test]
fn zoh_matches_series_for_a_stiff_coupled_system() {
    // A 12-state chain with poles from −0.01 to −3000 (stiffness 3·10⁵) and coupling, whose
    // Φ and Γ are checked against the Taylor series summed with substeps (e^{Ah} =
    // (e^{Ah/m})^m, each factor by 30 terms).
    let n = 12;
    let a = Mat::from_fn(n, n, |i, j| {
        if i == j {
            -0.01 * 3e5f64.powf(i as f64 / (n - 1) as f64)
        } else if j == i + 1 {
            0.7 * (i as f64 + 1.0)
        } else if i == j + 2 {
            -0.3
        } else {
            0.0
        }
    });
    let b = Mat::from_fn(n, 2, |i, j| ((i + 3 * j) as f64 * 0.37).sin());
    let h = 1e-3;
    let (phi, gamma) = zoh(a.as_ref(), b.as_ref(), h);
    let m = 4096;
    let hs = h / m as f64;
    let mut f = Mat::<f64>::identity(n, n);
    let mut term = Mat::<f64>::identity(n, n);
    for k in 1..30 {
        term = &term * &a * (hs / k as f64);
        f += &term;
    }
    // Γ by the recursion Γ(2τ) = Γ(τ) + Φ(τ)Γ(τ), starting from the series of Γ(hs).
    let mut g_small = b.clone() * hs;
    let mut t2 = b.clone() * hs;
    for k in 2..30 {
        t2 = &a * &t2 * (hs / k as f64);
        g_small += &t2;
    }
    let (mut p, mut g) = (f, g_small);
    let mut steps = m;
    while steps > 1 {
        g = &g + &p * &g;
        p = &p * &p;
        steps /= 2;
    }
    let err_p = (&phi - &p).norm_max();
    let err_g = (&gamma - &g).norm_max() / g.norm_max();
    assert!(err_p < 1e-12, "Φ error {err_p}");
    assert!(err_g < 1e-11, "Γ error {err_g}");
    // And e^{A·0} = I, e^{A}e^{−A} = I.
    let e1 = expm((a.clone() * 1e-3).as_ref());
    let e2 = expm((a * -1e-3).as_ref());
    let err = (&e1 * &e2 - Mat::<f64>::identity(n, n)).norm_max();
    assert!(err < 1e-9, "{err}");
}
