//! The CARE / LQR solver against SciPy's `solve_continuous_are` (ordered QZ of the balanced
//! Hamiltonian pencil, an independent algorithm) on random stabilisable systems and on the
//! hard cases of flight-control design: integrators, lightly damped modes and the badly
//! scaled models of a hypersonic vehicle at low dynamic pressure.

mod common;

use common::{json_mat, mat_json, run_oracle};
use disperse_engine::riccati::{lqr, solve_care};
use faer::{c64, Mat};
use serde_json::json;

/// Deterministic pseudo-random numbers (SplitMix64) so the test set is fixed.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform on [0, 1).
    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform integer in `lo..=hi`.
    fn range(&mut self, lo: usize, hi: usize) -> usize {
        lo + (self.next_u64() % (hi - lo + 1) as u64) as usize
    }

    /// Standard normal (Box–Muller).
    fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    fn gaussian(&mut self, rows: usize, cols: usize, sigma: f64) -> Mat<f64> {
        Mat::from_fn(rows, cols, |_, _| sigma * self.normal())
    }
}

struct Case {
    name: String,
    a: Mat<f64>,
    b: Mat<f64>,
    q: Mat<f64>,
    r: Mat<f64>,
}

fn identity(n: usize) -> Mat<f64> {
    Mat::identity(n, n)
}

fn diagonal(values: &[f64]) -> Mat<f64> {
    Mat::from_fn(values.len(), values.len(), |i, j| {
        if i == j {
            values[i]
        } else {
            0.0
        }
    })
}

/// Control weight `NNᵀ/m + I/2`: symmetric positive definite with coupling between inputs.
fn random_r(rng: &mut SplitMix64, m: usize) -> Mat<f64> {
    let n = rng.gaussian(m, m, 1.0);
    Mat::from_fn(m, m, |i, j| {
        let nnt: f64 = (0..m).map(|k| n[(i, k)] * n[(j, k)]).sum();
        nnt / m as f64 + if i == j { 0.5 } else { 0.0 }
    })
}

/// Dense random plant: `A` with spectral radius about 1 (roughly half its modes unstable),
/// Gaussian `B`, `Q = CᵀC` of random rank (positive semidefinite, often singular). Generic,
/// hence controllable and observable. The number of inputs grows with the state dimension so
/// that the problems stay as well conditioned as real designs (a single input driving 40
/// random states has a controllability Gramian conditioned beyond 1e16).
fn random_case(rng: &mut SplitMix64, n: usize, m: usize) -> Case {
    let a = rng.gaussian(n, n, 1.0 / (n as f64).sqrt());
    let b = rng.gaussian(n, m, 1.0);
    let p = rng.range(1, n);
    let c = rng.gaussian(p, n, 1.0);
    let q = c.transpose() * &c;
    let r = random_r(rng, m);
    Case {
        name: format!("random n={n} m={m} rank(Q)={p}"),
        a,
        b,
        q,
        r,
    }
}

/// LQI design plant: a random stable-ish plant augmented with integrators of its outputs,
/// `A = [[Aₚ, 0], [Cₚ, 0]]`, `B = [Bₚ; 0]`. The integrators are eigenvalues at exactly 0.
fn integrator_case(rng: &mut SplitMix64, np: usize, m: usize, outputs: usize) -> Case {
    let n = np + outputs;
    let ap = rng.gaussian(np, np, 1.0 / (np as f64).sqrt());
    let bp = rng.gaussian(np, m, 1.0);
    let cp = rng.gaussian(outputs, np, 1.0);
    let a = Mat::from_fn(n, n, |i, j| match (i < np, j < np) {
        (true, true) => ap[(i, j)],
        (false, true) => cp[(i - np, j)],
        _ => 0.0,
    });
    let b = Mat::from_fn(n, m, |i, j| if i < np { bp[(i, j)] } else { 0.0 });
    let weights: Vec<f64> = (0..n).map(|i| if i < np { 1.0 } else { 10.0 }).collect();
    Case {
        name: format!("LQI n={n} m={m} integrators={outputs}"),
        a,
        b,
        q: diagonal(&weights),
        r: identity(m),
    }
}

/// Pure chain of `n` integrators driven at its end (Jordan block at 0 of size n).
fn integrator_chain(n: usize) -> Case {
    let a = Mat::from_fn(n, n, |i, j| if j == i + 1 { 1.0 } else { 0.0 });
    let b = Mat::from_fn(n, 1, |i, _| if i + 1 == n { 1.0 } else { 0.0 });
    Case {
        name: format!("integrator chain n={n}"),
        a,
        b,
        q: identity(n),
        r: identity(1),
    }
}

/// Structural modes with ζ = 0.005 in modal form, mixed by a random similarity so that `A` is
/// dense, driven by `m` random inputs. With `rigid`, a double-integrator rigid-body mode is
/// added and only it is weighted: the flexible modes are then stable but unobservable through
/// `Q`, the detectability boundary.
fn lightly_damped_case(rng: &mut SplitMix64, omegas: &[f64], m: usize, rigid: bool) -> Case {
    let zeta = 0.005;
    let offset = if rigid { 2 } else { 0 };
    let n = offset + 2 * omegas.len();
    let mut modal = Mat::<f64>::zeros(n, n);
    if rigid {
        modal[(0, 1)] = 1.0;
    }
    for (k, w) in omegas.iter().enumerate() {
        let i = offset + 2 * k;
        modal[(i, i + 1)] = 1.0;
        modal[(i + 1, i)] = -w * w;
        modal[(i + 1, i + 1)] = -2.0 * zeta * w;
    }
    let b_modal = rng.gaussian(n, m, 1.0);
    let q_modal = if rigid {
        diagonal(
            &(0..n)
                .map(|i| if i < 2 { 1.0 } else { 0.0 })
                .collect::<Vec<_>>(),
        )
    } else {
        identity(n)
    };
    // x = T z with T = I + E, ‖E‖ small: dense but well conditioned.
    let t = Mat::from_fn(n, n, |i, j| {
        (if i == j { 1.0 } else { 0.0 }) + 0.3 * rng.normal() / (n as f64).sqrt()
    });
    let t_inv = faer::linalg::solvers::DenseSolveCore::inverse(&t.partial_piv_lu());
    let a = &t * &modal * &t_inv;
    let b = &t * &b_modal;
    let q = t_inv.transpose() * &q_modal * &t_inv;
    let q = Mat::from_fn(n, n, |i, j| 0.5 * (q[(i, j)] + q[(j, i)]));
    Case {
        name: format!(
            "lightly damped zeta=0.005 n={n} m={m}{}",
            if rigid { " (flex unweighted)" } else { "" }
        ),
        a,
        b,
        q,
        r: identity(m),
    }
}

/// A random plant expressed in badly chosen units: `x = T z` with `T = diag(10^u)`,
/// `u ∈ [−2.5, 1.5]`, and inputs scaled by 10^v, `v ∈ [−3, 1]`, so entries span about
/// 1e-5 … 1e3 and the weights span many decades.
fn badly_scaled_case(rng: &mut SplitMix64, n: usize, m: usize) -> Case {
    let base = random_case(rng, n, m);
    let t: Vec<f64> = (0..n)
        .map(|_| 10f64.powf(-2.5 + 4.0 * rng.uniform()))
        .collect();
    let s: Vec<f64> = (0..m)
        .map(|_| 10f64.powf(-3.0 + 4.0 * rng.uniform()))
        .collect();
    let a = Mat::from_fn(n, n, |i, j| base.a[(i, j)] * t[i] / t[j]);
    let b = Mat::from_fn(n, m, |i, j| base.b[(i, j)] * t[i] / s[j]);
    let q = Mat::from_fn(n, n, |i, j| base.q[(i, j)] / (t[i] * t[j]));
    let r = Mat::from_fn(m, m, |i, j| base.r[(i, j)] / (s[i] * s[j]));
    Case {
        name: format!("badly scaled n={n} m={m}"),
        a,
        b,
        q,
        r,
    }
}

/// Longitudinal dynamics of a hypersonic glider at low dynamic pressure (states: V [m/s],
/// γ [rad], α [rad], q [rad/s], h [m], δ_e [rad], ∫(h − h_ref) [m·s]; inputs: elevon command,
/// optionally a reaction-control pitch torque). Aerodynamic derivatives are tiny, gravity and
/// kinematic couplings large (h' = V·γ with V = 3000 m/s), the short period is unstable and the
/// weights follow Bryson's rule, so entries span 1e-6 … 3e3.
fn hypersonic_longitudinal(with_rcs: bool) -> Case {
    let v = 3000.0;
    #[rustfmt::skip]
    let a_rows: [[f64; 7]; 7] = [
        // V        γ        α        q       h        δe       ∫h
        [-2.0e-5, -9.79,   -1.2e-2,  0.0,    3.1e-6,  -3.0e-3, 0.0],
        [ 6.5e-6,  1.0e-4,  2.1e-3,  0.0,    1.2e-9,   1.0e-4, 0.0],
        [-6.5e-6, -1.0e-4, -2.1e-3,  1.0,   -1.2e-9,  -1.0e-4, 0.0],
        [ 1.0e-6,  0.0,     0.31,   -4.8e-3, 0.0,     -5.0e-2, 0.0],
        [ 0.0,     v,       0.0,     0.0,    0.0,      0.0,    0.0],
        [ 0.0,     0.0,     0.0,     0.0,    0.0,    -20.0,    0.0],
        [ 0.0,     0.0,     0.0,     0.0,    1.0,      0.0,    0.0],
    ];
    let a = Mat::from_fn(7, 7, |i, j| a_rows[i][j]);
    let m = if with_rcs { 2 } else { 1 };
    let b = Mat::from_fn(7, m, |i, j| match (i, j) {
        (5, 0) => 20.0,
        (3, 1) => 2.0e-3,
        _ => 0.0,
    });
    // Bryson: 1/x_max² with V 50 m/s, γ 0.5°, α 1°, q 2°/s, h 200 m, δe 10°, ∫h 2000 m·s.
    let deg = std::f64::consts::PI / 180.0;
    let q = diagonal(&[
        1.0 / 50f64.powi(2),
        1.0 / (0.5 * deg).powi(2),
        1.0 / (1.0 * deg).powi(2),
        1.0 / (2.0 * deg).powi(2),
        1.0 / 200f64.powi(2),
        1.0 / (10.0 * deg).powi(2),
        1.0 / 2000f64.powi(2),
    ]);
    let r = if with_rcs {
        diagonal(&[1.0 / (15.0 * deg).powi(2), 1.0 / 0.5f64.powi(2)])
    } else {
        diagonal(&[1.0 / (15.0 * deg).powi(2)])
    };
    Case {
        name: format!(
            "hypersonic longitudinal low q{}",
            if with_rcs { " + RCS" } else { "" }
        ),
        a,
        b,
        q,
        r,
    }
}

/// Lateral-directional dynamics at low dynamic pressure (states: β, p, r, φ, ψ, ∫ψ; inputs:
/// aileron, rudder, RCS yaw): a Dutch roll with ζ = 0.005, a near-neutral spiral, heading and
/// its integral as pure integrators, control derivatives of order 1e-3 … 1e-5.
fn hypersonic_lateral() -> Case {
    let (zeta, omega) = (0.005, 0.8);
    let g_over_v = 9.81 / 3000.0;
    #[rustfmt::skip]
    let a_rows: [[f64; 6]; 6] = [
        // β                  p        r       φ         ψ    ∫ψ
        [-2.0e-4,             0.05,   -1.0,    g_over_v, 0.0, 0.0],
        [-2.0 * omega * omega, -1.0e-3, 0.2,   0.0,      0.0, 0.0],
        [omega * omega,        1.0e-4, -2.0 * zeta * omega, 0.0, 0.0, 0.0],
        [0.0,                  1.0,    0.05,   0.0,      0.0, 0.0],
        [0.0,                  0.0,    1.0,    0.0,      0.0, 0.0],
        [0.0,                  0.0,    0.0,    0.0,      1.0, 0.0],
    ];
    let a = Mat::from_fn(6, 6, |i, j| a_rows[i][j]);
    #[rustfmt::skip]
    let b_rows: [[f64; 3]; 6] = [
        [0.0,     1.0e-5, 0.0],
        [4.0e-3,  1.0e-4, 0.0],
        [-2.0e-4, 1.5e-3, 5.0e-4],
        [0.0,     0.0,    0.0],
        [0.0,     0.0,    0.0],
        [0.0,     0.0,    0.0],
    ];
    let b = Mat::from_fn(6, 3, |i, j| b_rows[i][j]);
    let deg = std::f64::consts::PI / 180.0;
    let q = diagonal(&[
        1.0 / (0.5 * deg).powi(2),
        1.0 / (2.0 * deg).powi(2),
        1.0 / (1.0 * deg).powi(2),
        1.0 / (5.0 * deg).powi(2),
        1.0 / (2.0 * deg).powi(2),
        1.0 / (20.0 * deg).powi(2),
    ]);
    let r = diagonal(&[1.0 / (15.0 * deg).powi(2), 1.0 / (15.0 * deg).powi(2), 1.0]);
    Case {
        name: "hypersonic lateral low q".into(),
        a,
        b,
        q,
        r,
    }
}

fn test_cases() -> Vec<Case> {
    let mut rng = SplitMix64(0x5EED_CA4E);
    let mut cases = Vec::new();
    for &n in &[
        2usize, 2, 3, 3, 4, 4, 5, 6, 6, 7, 8, 9, 10, 12, 14, 16, 18, 20, 24, 28, 32, 36, 40,
    ] {
        let m_min = if n <= 8 { 1 } else { n.div_ceil(10) };
        let m = rng.range(m_min, 4.min(n));
        cases.push(random_case(&mut rng, n, m));
    }
    cases.push(integrator_case(&mut rng, 6, 2, 2));
    cases.push(integrator_case(&mut rng, 12, 3, 3));
    cases.push(integrator_chain(4));
    cases.push(integrator_chain(8));
    cases.push(lightly_damped_case(
        &mut rng,
        &[0.3, 1.0, 4.0, 15.0, 60.0],
        3,
        false,
    ));
    cases.push(lightly_damped_case(&mut rng, &[2.0, 7.0, 25.0], 2, true));
    cases.push(badly_scaled_case(&mut rng, 6, 2));
    cases.push(badly_scaled_case(&mut rng, 12, 3));
    cases.push(hypersonic_longitudinal(false));
    cases.push(hypersonic_longitudinal(true));
    cases.push(hypersonic_lateral());
    cases
}

fn relative_error(x: &Mat<f64>, reference: &Mat<f64>) -> f64 {
    (x - reference).norm_l2() / reference.norm_l2()
}

/// Largest distance from a pole of ours to the nearest oracle pole, relative to the spectral
/// radius (greedy one-to-one matching).
fn pole_mismatch(ours: &[c64], theirs: &[c64]) -> f64 {
    assert_eq!(ours.len(), theirs.len());
    let radius = theirs
        .iter()
        .map(|p| p.norm())
        .fold(0.0, f64::max)
        .max(1e-300);
    let mut unused: Vec<c64> = theirs.to_vec();
    let mut worst: f64 = 0.0;
    for p in ours {
        let (idx, dist) = unused
            .iter()
            .enumerate()
            .map(|(i, t)| (i, (p - t).norm()))
            .min_by(|x, y| x.1.total_cmp(&y.1))
            .unwrap();
        unused.swap_remove(idx);
        worst = worst.max(dist / radius);
    }
    worst
}

#[test]
fn care_and_lqr_match_scipy() {
    let cases = test_cases();
    assert!(cases.len() >= 30);
    let request = json!({
        "cases": cases
            .iter()
            .map(|c| json!({
                "a": mat_json(c.a.as_ref()),
                "b": mat_json(c.b.as_ref()),
                "q": mat_json(c.q.as_ref()),
                "r": mat_json(c.r.as_ref()),
            }))
            .collect::<Vec<_>>(),
    });
    let reply = run_oracle("care.py", &request);
    let results = reply["results"].as_array().expect("results");
    assert_eq!(results.len(), cases.len());

    let (mut worst_x, mut worst_k, mut worst_res, mut worst_poles) =
        (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let mut failures = Vec::new();
    println!(
        "{:<48} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>3} {:>3}",
        "case", "|X|", "dX", "dK", "dX raw", "poles", "residual", "scipy", "nk", "ref"
    );
    for (case, oracle) in cases.iter().zip(results) {
        if let Some(error) = oracle.get("error") {
            failures.push(format!("{}: SciPy failed: {error}", case.name));
            continue;
        }
        let x_ref = json_mat(&oracle["x"]);
        let k_ref = json_mat(&oracle["k"]);
        let poles_ref: Vec<c64> = oracle["poles_re"]
            .as_array()
            .unwrap()
            .iter()
            .zip(oracle["poles_im"].as_array().unwrap())
            .map(|(re, im)| c64::new(re.as_f64().unwrap(), im.as_f64().unwrap()))
            .collect();
        let design = match lqr(
            case.a.as_ref(),
            case.b.as_ref(),
            case.q.as_ref(),
            case.r.as_ref(),
        ) {
            Ok(design) => design,
            Err(e) => {
                failures.push(format!("{}: {e}", case.name));
                continue;
            }
        };
        let care = solve_care(
            case.a.as_ref(),
            case.b.as_ref(),
            case.q.as_ref(),
            case.r.as_ref(),
        )
        .unwrap();
        assert_eq!(
            care.x, design.x,
            "{}: solve_care and lqr disagree",
            case.name
        );
        assert_eq!(care.residual, design.residual);

        let ex = relative_error(&design.x, &x_ref);
        let ek = relative_error(&design.k, &k_ref);
        let ex_raw = relative_error(&design.x, &json_mat(&oracle["x_scipy"]));
        let ep = pole_mismatch(&design.closed_loop_poles, &poles_ref);
        let scipy_residual = oracle["residual_scipy"].as_f64().unwrap();
        println!(
            "{:<48} {:>8.1e} {:>8.1e} {:>8.1e} {:>8.1e} {:>8.1e} {:>8.1e} {:>8.1e} {:>3} {:>3}",
            case.name,
            x_ref.norm_l2(),
            ex,
            ek,
            ex_raw,
            ep,
            design.residual,
            scipy_residual,
            care.newton_steps,
            oracle["refinements"]
        );
        worst_x = worst_x.max(ex);
        worst_k = worst_k.max(ek);
        worst_res = worst_res.max(design.residual);
        worst_poles = worst_poles.max(ep);
        if !(ex <= 1e-8 && ek <= 1e-8 && design.residual < 1e-10 && ep <= 1e-7) {
            failures.push(format!(
                "{}: dX {ex:.2e}, dK {ek:.2e}, residual {:.2e}, poles {ep:.2e}",
                case.name, design.residual
            ));
        }
        assert!(design.closed_loop_poles.iter().all(|p| p.re < 0.0));
    }
    println!(
        "worst over {} cases: dX/|X| {worst_x:.2e}, dK/|K| {worst_k:.2e}, residual {worst_res:.2e}, poles {worst_poles:.2e}",
        cases.len()
    );
    assert!(
        failures.is_empty(),
        "disagreements with SciPy:\n{}",
        failures.join("\n")
    );
}
