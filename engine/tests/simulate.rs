//! Independent checks of the time-domain integrator, and of the z-domain sampled-data loop
//! in time against the z analysis's discrete closed loop (below).
//!
//! A relay in negative feedback around G(s) = K/(s(s+1)(s+10)) has an exact symmetric limit
//! cycle that Tsypkin's method gives in closed form (the partial-fraction terms of G driven by
//! a square wave); the describing function only approximates it (ω = √10, a = 4M|G(j√10)|/π).
//! The loop is simulated with the engine's exact-discretisation stepper on a different
//! realisation of G (controllable canonical form), the relay switching inside a step handled
//! as the jets are (input averaged over the step, so the impulse is exact).

use disperse_engine::analysis::AnalysisOptions;
use disperse_engine::control::{design, Config, ALL_LOOPS};
use disperse_engine::plant::PlantOptions;
use disperse_engine::simulate::{
    expm, measure, simulate, zoh, Scenario, Signal, SimError, SimOptions, Stepper,
};
use disperse_engine::vehicle::{builtin, Vehicle};
use disperse_engine::zdomain::{DiscreteCaseModel, SampledOptions};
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

// ---------------------------------------------------------------------------------------------
// The z-domain sampled-data loop in time against the z analysis's discrete closed loop.
//
// With the RCS loops open (`aero_only`) every part of the simulated loop is linear, so the
// simulation and the discrete closed-loop model of `DiscreteCaseModel::closed_loop` describe
// the same sampled sequence exactly. They compute it independently: the simulator steps the
// continuous plant by 1 ms exact-ZOH steps, switches the held demand on the step where τ_c
// ends and runs its own delay lines; the model discretises the plant over whole samples by
// the modified z-transform (e^{A(T−f)}, e^{Af}) with the delays as states. Only rounding
// separates them (the two products of matrix exponentials differ in the last bits, ~1e-13
// relative per sample, and the loop's slowest modes are near |z| = 1 so errors neither grow
// nor die out over a few hundred samples). A shift of the delay by one 1 ms step changes the
// demands by ~ω·h ≈ 1e-3 relative, which the comparison must (and does) resolve.

const DEG: f64 = PI / 180.0;

/// A small start on both axes, nothing else.
fn perturbation() -> Scenario {
    Scenario {
        name: "perturbation".into(),
        alpha_cmd_rad: Signal::Zero,
        mu_cmd_rad: Signal::Zero,
        gust_ft_s: Signal::Zero,
        initial: vec![("q".into(), 0.2 * DEG), ("r".into(), 0.2 * DEG)],
    }
}

fn shuttle() -> Vehicle {
    builtin("shuttle-entry").unwrap().1
}

fn z_sim_options(v: &Vehicle, rigid: bool, z: &SampledOptions, duration_s: f64) -> SimOptions {
    let mut o = SimOptions::new(v, Config::AeroOnly, duration_s);
    o.sampled = Some(z.clone());
    o.log_dt_s = z.sample_period_s; // one log row per sample, at the sampling instant
    if rigid {
        o.plant = PlantOptions::rigid(v.options.rate_axes, v.options.turn_coordination);
        o.flex_filters = false;
    }
    o
}

/// The seven demands at the sampling instants: simulated with `sim_z`, and propagated by the
/// z analysis's closed loop with `model_z` (rows: samples, columns: loops).
fn demand_sequences(
    rigid: bool,
    sim_z: &SampledOptions,
    model_z: &SampledOptions,
    duration_s: f64,
) -> (Vec<[f64; 7]>, Vec<[f64; 7]>) {
    let v = shuttle();
    let d = design(&v).unwrap();
    let sc = perturbation();
    let opts = z_sim_options(&v, rigid, sim_z, duration_s);
    let r = simulate(&v, &d, &sc, &opts).unwrap();
    let cols: Vec<&[f64]> = ALL_LOOPS
        .iter()
        .map(|l| r.history.column(&format!("demand_{}", l.name())).unwrap())
        .collect();
    let sim: Vec<[f64; 7]> = (0..r.history.time().len())
        .map(|k| std::array::from_fn(|i| cols[i][k]))
        .collect();

    let aopts = AnalysisOptions {
        plant: Some(opts.plant.clone()),
        flex_filters: opts.flex_filters,
        ..AnalysisOptions::default()
    };
    let model = DiscreteCaseModel::new(&v, &d, &aopts, model_z).unwrap();
    let cl = model.closed_loop(&Config::AeroOnly.loops()).ss;
    // The equivalent initial state: the same plant states, delay lines and controller at 0.
    let mut x = Mat::<f64>::zeros(cl.nx(), 1);
    for (name, val) in &sc.initial {
        x[(cl.state(name).unwrap(), 0)] = *val;
    }
    let mut zseq = Vec::with_capacity(sim.len());
    for _ in 0..sim.len() {
        let y = &cl.c * &x;
        zseq.push(std::array::from_fn(|i| y[(i, 0)]));
        x = &cl.a * &x;
    }
    (sim, zseq)
}

/// Largest difference over samples and loops, each loop's error relative to its own peak.
fn worst_relative(a: &[[f64; 7]], b: &[[f64; 7]]) -> f64 {
    (0..7)
        .map(|i| {
            let peak = b.iter().map(|r| r[i].abs()).fold(0.0, f64::max);
            assert!(peak > 0.0, "loop {i} never moves");
            a.iter()
                .zip(b)
                .map(|(x, y)| (x[i] - y[i]).abs())
                .fold(0.0, f64::max)
                / peak
        })
        .fold(0.0, f64::max)
}

fn zopts(t: f64, tau: f64, n: usize) -> SampledOptions {
    SampledOptions {
        sample_period_s: t,
        input_delay_s: tau,
        estimate_delay_samples: n,
    }
}

/// Sampled demands, simulation against the discrete closed loop, for the four kinds of delay
/// split: τ_c inside the sample (the source's T = 40 ms, τ_c = 20 ms), a whole sample plus a
/// fraction (T = 50 ms, τ_c = 65 ms: d = 1, f = 15 ms, two estimate z⁻¹), whole samples only
/// (τ_c = T, no estimate delay) and none (τ_c = 0, full model: no direct feedthrough).
///
/// Tolerances, on each loop's error relative to its peak over 20 s (400–500 samples):
/// * rigid model 1e-7 (measured ≤ 9.5e-9): rounding only, growing slowly through the neutral
///   integrators and the slightly unstable phugoid.
/// * full model 1e-5 (measured 1.8e-6): the hydraulic actuators' pressure states make the
///   plant matrix badly scaled (entries up to 2.5e7), and e^{Ah} of that block is accurate to
///   only a few 1e-6 relative in double precision by either route: against a 60-digit
///   (mpmath) reference, one 40 ms exponential errs by 1–4e-6 and forty 1 ms ones by 2–7e-6
///   on the pressure row. The two sides here differ by 2e-6 from the first sample on.
#[test]
fn z_simulation_matches_the_discrete_closed_loop() {
    let mut failed = Vec::new();
    for (rigid, z, tol) in [
        (false, zopts(0.04, 0.02, 1), 1e-5),
        (true, zopts(0.05, 0.065, 2), 1e-7),
        (true, zopts(0.04, 0.04, 0), 1e-7),
        (false, zopts(0.04, 0.0, 1), 1e-5),
    ] {
        let (sim, zseq) = demand_sequences(rigid, &z, &z, 20.0);
        assert_eq!(sim.len(), (20.0 / z.sample_period_s).round() as usize + 1);
        let err = worst_relative(&sim, &zseq);
        eprintln!(
            "rigid {rigid}, {z:?}: {} samples, worst relative error {err:.3e} (tolerance {tol:.0e})",
            sim.len()
        );
        if err.is_nan() || err >= tol {
            failed.push((rigid, z, err));
        }
    }
    assert!(failed.is_empty(), "{failed:?}");
}

/// The comparison resolves the delays: one integration step (1 ms) more or less computational
/// delay, or one estimate z⁻¹ more, in the simulation than in the model is far outside the
/// tolerances above (measured 1.6e-3 and 3.9e-2 on the rigid model).
#[test]
fn z_comparison_detects_a_one_step_delay_error() {
    let z = zopts(0.04, 0.02, 1);
    for (what, sim_z) in [
        ("τ_c + 1 ms", zopts(0.04, 0.021, 1)),
        ("τ_c − 1 ms", zopts(0.04, 0.019, 1)),
        ("one more estimate z⁻¹", zopts(0.04, 0.02, 2)),
    ] {
        let (sim, zseq) = demand_sequences(true, &sim_z, &z, 20.0);
        let err = worst_relative(&sim, &zseq);
        eprintln!("{what}: worst relative error {err:.3e}");
        assert!(err > 1e-4, "{what}: {err}");
    }
}

fn sim_error(z: SampledOptions, rigid: bool) -> String {
    let v = shuttle();
    let d = design(&v).unwrap();
    let mut o = z_sim_options(&v, rigid, &z, 1.0);
    o.log_dt_s = o.dt_s;
    match simulate(&v, &d, &perturbation(), &o) {
        Err(SimError::Invalid(m)) => m,
        Err(e) => panic!("{z:?}: unexpected error {e}"),
        Ok(_) => panic!("{z:?}: ran"),
    }
}

/// The demand must change on a step boundary: T and the fraction of τ_c are whole steps.
#[test]
fn z_simulation_rejects_delays_off_the_step_grid() {
    let m = sim_error(zopts(0.04, 0.0205, 1), true);
    assert!(m.contains("fractional part") && m.contains("0.0205"), "{m}");
    // 40.5 ms = one sample + 0.5 ms: the whole sample is fine, the fraction is not.
    let m = sim_error(zopts(0.04, 0.0405, 1), true);
    assert!(m.contains("fractional part"), "{m}");
    let m = sim_error(zopts(0.0405, 0.02, 1), true);
    assert!(m.contains("sampling period"), "{m}");
    // Options the z analysis rejects are rejected here too, by the same check.
    let m = sim_error(zopts(0.04, -0.01, 1), true);
    assert!(m.contains("input_delay_s"), "{m}");
    // τ_c = 0 on the rigid model: its accel_z feeds the surface commands straight through.
    let m = sim_error(zopts(0.04, 0.0, 1), true);
    assert!(m.contains("algebraic loop"), "{m}");
}
