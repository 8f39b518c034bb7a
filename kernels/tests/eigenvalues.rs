//! Closed-loop eigenvalues on the GPU (`shaders/eigenvalues.wgsl`) against known spectra, the
//! CPU's mirror of the kernel (`linalg::eigenvalues_unblocked`, the same operations in the
//! same order) and the CPU path's own solver, on made-up matrices and on the Shuttle's
//! closed loops (rigid and full flex, nominal and dispersed).
//!
//! The GPU backend runs on any adapter with f64 shaders (Mesa lavapipe in CI); without one the
//! test fails and says what to install.

use disperse_engine::analysis::{model_case, AnalysisOptions};
use disperse_engine::linalg::{eigenvalues, eigenvalues_unblocked};
use disperse_kernels::{Backend, CpuBackend};
use faer::linalg::solvers::DenseSolveCore;
use faer::{c64, Mat, MatRef};

mod common;
use common::gpu;

/// A reproducible uniform draw in [−1, 1) (SplitMix64).
struct Draw(u64);
impl Draw {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
}

/// Every eigenvalue of `got` paired with a distinct one of `want` (greedy nearest); the
/// largest distance. Panics when the counts differ.
fn worst_match(got: &[c64], want: &[c64]) -> f64 {
    assert_eq!(got.len(), want.len(), "eigenvalue counts");
    let mut left: Vec<c64> = want.to_vec();
    let mut worst = 0.0f64;
    for z in got {
        let (k, d) = left
            .iter()
            .enumerate()
            .map(|(k, w)| (k, (z - w).norm()))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("one left");
        worst = worst.max(d);
        left.swap_remove(k);
    }
    worst
}

fn frobenius(a: MatRef<'_, f64>) -> f64 {
    (0..a.ncols())
        .flat_map(|j| (0..a.nrows()).map(move |i| a[(i, j)] * a[(i, j)]))
        .sum::<f64>()
        .sqrt()
}

/// S·D·S⁻¹ for a block diagonal D of the given real eigenvalues and complex pairs (a ± jb as
/// [a b; −b a]) and a random S = I + 0.3·R (well conditioned), badly scaled by 10^±3 per state
/// so that the balancing has work to do.
fn similar(reals: &[f64], pairs: &[(f64, f64)], seed: u64) -> (Mat<f64>, Vec<c64>) {
    let n = reals.len() + 2 * pairs.len();
    let mut d = Mat::<f64>::zeros(n, n);
    let mut spectrum = Vec::new();
    for (k, &r) in reals.iter().enumerate() {
        d[(k, k)] = r;
        spectrum.push(c64::new(r, 0.0));
    }
    for (p, &(re, im)) in pairs.iter().enumerate() {
        let k = reals.len() + 2 * p;
        d[(k, k)] = re;
        d[(k + 1, k + 1)] = re;
        d[(k, k + 1)] = im;
        d[(k + 1, k)] = -im;
        spectrum.push(c64::new(re, im));
        spectrum.push(c64::new(re, -im));
    }
    let mut g = Draw(seed);
    let scale: Vec<f64> = (0..n).map(|_| 10f64.powf(3.0 * g.next())).collect();
    let s = Mat::from_fn(n, n, |i, j| {
        (if i == j { 1.0 } else { 0.0 } + 0.3 * g.next() / (n as f64).sqrt()) * scale[i]
    });
    let s_inv = s.as_ref().partial_piv_lu().inverse();
    (&s * &d * &s_inv, spectrum)
}

/// The Shuttle's closed-loop eigenvalue problems (three per case): nominal and dispersed in
/// q̄ and in the flex frequencies, rigid and full flex.
fn shuttle_problems() -> Vec<Mat<f64>> {
    let (_, base) = disperse_engine::vehicle::builtin("shuttle-entry").unwrap();
    let design = disperse_engine::control::design(&base).unwrap();
    let mut out = Vec::new();
    for (qbar_scale, flex_scale) in [(1.0, 1.0), (1.3, 0.85), (0.7, 1.2)] {
        let mut v = base.clone();
        v.flight.qbar_psf *= qbar_scale;
        v.flex.frequency_scale *= flex_scale;
        for opts in [AnalysisOptions::rigid(&v), AnalysisOptions::default()] {
            let m = model_case(&v, &design, &opts).unwrap();
            out.extend(m.core_matrices().map(|a| a.to_owned()));
        }
    }
    out
}

#[test]
fn known_spectra_of_every_size_in_one_batch() {
    let cases: Vec<(Mat<f64>, Vec<c64>)> = vec![
        (Mat::from_fn(1, 1, |_, _| -2.5), vec![c64::new(-2.5, 0.0)]),
        similar(&[], &[(-0.1, 3.0)], 1),
        similar(&[-1.0, 0.5, 2.0], &[], 2),
        similar(&[-3.0], &[(-0.02, 0.4), (0.0, 1.0)], 3),
        similar(
            &[-1.0, -2.0, -5.0, -10.0],
            &[
                (-0.005, 0.016),
                (-0.3, 2.0),
                (-1.0, 20.0),
                (-0.01, 0.11),
                (-2.0, 0.5),
            ],
            4,
        ),
        similar(
            &(0..20).map(|k| -0.5 - k as f64).collect::<Vec<_>>(),
            &(0..20)
                .map(|k| (-0.01 * (k + 1) as f64, 0.3 * (k + 1) as f64))
                .collect::<Vec<_>>(),
            5,
        ),
    ];
    let mats: Vec<MatRef<'_, f64>> = cases.iter().map(|(a, _)| a.as_ref()).collect();
    let got = gpu().eigenvalues(&mats).unwrap();
    for ((a, want), got) in cases.iter().zip(&got) {
        let got = got.as_ref().expect("converged");
        // Backward stable: the eigenvalues of A + E with ‖E‖ ≈ n·ε·‖A‖, here moved by at most
        // cond(S)·‖E‖ (cond(S) < 10⁷ with the badly scaled S; the balancing removes most of it).
        let tol = 1e-9 * frobenius(a.as_ref());
        let worst = worst_match(got, want);
        assert!(
            worst <= tol,
            "n = {}: off by {worst:e} (tolerance {tol:e})",
            a.nrows()
        );
    }
}

#[test]
fn the_gpu_runs_the_cpus_operations() {
    // Random dense matrices and the Shuttle's closed loops (rigid ≈ 14 states, full ≈ 165):
    // against `eigenvalues_unblocked`, the kernel's operations on the CPU, the GPU's
    // eigenvalues are bit for bit the same where the device neither contracts a·b + c into a
    // fused multiply-add nor reorders; a device that contracts rounds differently in the last
    // place of each operation, and the eigenvalues move by about n·ε·‖A‖·cond. The bound
    // allowed, 1e-11·‖A‖_F, is backward-error size for n ≈ 165 (165·2.2e-16 ≈ 4e-14) times
    // a condition of up to a few hundred.
    let mut g = Draw(7);
    let mut mats: Vec<Mat<f64>> = [2usize, 3, 7, 16, 33, 60]
        .iter()
        .map(|&n| Mat::from_fn(n, n, |_, _| g.next()))
        .collect();
    mats.extend(shuttle_problems());
    let refs: Vec<MatRef<'_, f64>> = mats.iter().map(|a| a.as_ref()).collect();
    let got = gpu().eigenvalues(&refs).unwrap();
    let (mut identical, mut worst_rel) = (0usize, 0.0f64);
    for (a, got) in mats.iter().zip(&got) {
        let got = got.as_ref().expect("converged");
        let mirror = eigenvalues_unblocked(a.as_ref()).unwrap();
        let rel = worst_match(got, &mirror) / frobenius(a.as_ref());
        identical += usize::from(got == &mirror);
        worst_rel = worst_rel.max(rel);
        assert!(
            rel <= 1e-11,
            "n = {}: {rel:e} of ‖A‖ from the CPU's mirror",
            a.nrows()
        );
        // And against the CPU path itself (faer's blocked reduction above 32 states): the
        // same backward error, reached by other roundings.
        let cpu = eigenvalues(a.as_ref()).unwrap();
        let rel = worst_match(got, &cpu) / frobenius(a.as_ref());
        assert!(
            rel <= 1e-11,
            "n = {}: {rel:e} of ‖A‖ from the CPU path",
            a.nrows()
        );
    }
    eprintln!(
        "{identical} of {} eigenvalue sets bit-identical to the CPU's mirror; worst {worst_rel:e} of ‖A‖",
        mats.len()
    );
}

#[test]
fn failures_and_sizes_are_reported_in_order() {
    let mut bad = Mat::<f64>::identity(4, 4);
    bad[(1, 2)] = f64::NAN;
    let empty = Mat::<f64>::zeros(0, 0);
    let (ok5, want5) = similar(&[-1.0, -2.0, -3.0], &[(-0.5, 1.0)], 9);
    let (ok2, want2) = similar(&[], &[(0.0, 2.0)], 10);
    let mats = [
        bad.as_ref(),
        ok5.as_ref(),
        empty.as_ref(),
        ok2.as_ref(),
        ok5.as_ref(),
    ];
    for backend in [&gpu() as &dyn Backend, &CpuBackend] {
        let got = backend.eigenvalues(&mats).unwrap();
        assert_eq!(got.len(), 5, "{}", backend.name());
        assert!(got[0].is_none(), "{}: a NaN entry fails", backend.name());
        assert_eq!(got[2].as_deref(), Some(&[][..]), "{}", backend.name());
        for (k, want) in [(1, &want5), (3, &want2), (4, &want5)] {
            let z = got[k].as_ref().expect("converged");
            assert!(
                worst_match(z, want) < 1e-12,
                "{}: matrix {k}",
                backend.name()
            );
        }
    }
}

#[test]
fn a_software_adapter_refuses_what_its_loop_limit_cannot_finish() {
    // llvmpipe stops an invocation after 65,535 loop iterations; one QR iteration of a
    // 250-state matrix takes about 64,000, so a software adapter refuses it up front (a
    // hardware adapter solves it).
    let (a, want) = similar(
        &(0..250).map(|k| -1.0 - 0.1 * k as f64).collect::<Vec<_>>(),
        &[],
        12,
    );
    let g = gpu();
    match g.eigenvalues(&[a.as_ref()]) {
        Err(disperse_kernels::BackendError::TooLarge(msg)) => {
            assert_eq!(
                g.adapter().device_type,
                "Cpu",
                "only a software adapter refuses"
            );
            assert!(
                msg.contains("250×250") && msg.contains("software adapter"),
                "{msg}"
            );
        }
        Ok(got) => {
            assert_ne!(
                g.adapter().device_type,
                "Cpu",
                "a software adapter cannot finish it"
            );
            let worst = worst_match(got[0].as_ref().expect("converged"), &want);
            assert!(worst <= 1e-9 * frobenius(a.as_ref()), "off by {worst:e}");
        }
        Err(e) => panic!("{e}"),
    }
}
