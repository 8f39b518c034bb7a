//! A dispersed Shuttle case on which faer's default eigenvalue path (aggressive early
//! deflation) never returns: the closed-loop `rcs_only` matrix of case 1 of a Latin hypercube
//! over q̄ and Cm_α. The engine's eigenvalue routine must return, and its eigenvalues must
//! satisfy the trace identities Σλ = tr A and Σλ² = tr A².

use std::sync::mpsc;
use std::time::Duration;

use disperse_engine::analysis::{AnalysisOptions, CaseModel};
use disperse_engine::control::{closed_loop, design, Config};
use disperse_engine::linalg::eigenvalues;
use disperse_sweeps::Sweep;

const SPEC: &str = r#"
[sweep]
name = "eigen-regression"
vehicle = "builtin:shuttle-entry"
sampler = "grid"

[[param]]
path = "flight.qbar_psf"
values = [6.751111779410644]

[[param]]
path = "aero.cm_alpha_per_deg"
values = [-7.7927119725128245e-3]
"#;

#[test]
fn eigenvalues_of_a_case_that_hung_faer_default_path() {
    let sweep = Sweep::load("eigen-regression.toml", SPEC).unwrap();
    let d = design(sweep.plan.base_vehicle()).unwrap();
    let v = sweep.plan.vehicle(0);
    let m = CaseModel::new(&v, &d, &AnalysisOptions::default()).unwrap();
    let cl = closed_loop(&m.plant_pade, &m.controller, &Config::RcsOnly.loops());
    let a = cl.a.clone();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || tx.send(eigenvalues(a.as_ref())).unwrap());
    let ev = rx
        .recv_timeout(Duration::from_secs(120))
        .expect("eigenvalues returned within 120 s")
        .expect("eigenvalues converged");
    let a = &cl.a;
    let n = a.nrows();
    assert_eq!(ev.len(), n);
    let tr: f64 = (0..n).map(|i| a[(i, i)]).sum();
    let a2 = a * a;
    let tr2: f64 = (0..n).map(|i| a2[(i, i)]).sum();
    let sum: faer::c64 = ev.iter().copied().sum();
    let sum2: faer::c64 = ev.iter().map(|z| z * z).sum();
    // Eigenvalues are backward stable: errors of order ε·‖A‖ each, summed over n of them.
    let norm: f64 = (0..n)
        .flat_map(|i| (0..n).map(move |j| (i, j)))
        .map(|(i, j)| a[(i, j)].abs())
        .fold(0.0, f64::max);
    let tol = 1e-10 * n as f64 * norm;
    assert!(
        (sum.re - tr).abs() < tol && sum.im.abs() < tol,
        "Σλ = {sum:?}, tr A = {tr}"
    );
    assert!(
        (sum2.re - tr2).abs() < tol * norm && sum2.im.abs() < tol * norm,
        "Σλ² = {sum2:?}, tr A² = {tr2}"
    );
}
