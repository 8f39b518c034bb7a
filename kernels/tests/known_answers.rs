//! Both backends against closed-form answers, on a system built to take every path of the
//! block evaluator: a 1×1 block, a lightly damped 2×2 mode, a 3×3 block (Hessenberg
//! elimination), a coupling from one block into another, feedthrough, output delays, and
//! both orientations (the plant has more outputs than inputs, the controller more inputs
//! than outputs, so the controller is solved transposed).
//!
//! The GPU backend runs on any adapter with f64 shaders (Mesa lavapipe in CI); without one the
//! test fails and says what to install.

use disperse_engine::analysis::LoopMatrix;
use disperse_engine::fastresp::BlockResponse;
use disperse_kernels::{Backend, CpuBackend, ResponseJob};

mod common;
use common::gpu;
use faer::{c64, Mat};

const ZETA: f64 = 0.005;
const WN: f64 = 3.0;
const TAU_P: f64 = 0.1;
const TAU_K: f64 = 0.05;

/// Plant: 7 inputs, 8 outputs, 7 states.
fn plant() -> BlockResponse {
    let mut a = Mat::<f64>::zeros(7, 7);
    let mut b = Mat::<f64>::zeros(7, 7);
    let mut c = Mat::<f64>::zeros(8, 7);
    let mut d = Mat::<f64>::zeros(8, 7);
    // y0 = 1/(s+1) u0
    a[(0, 0)] = -1.0;
    b[(0, 0)] = 1.0;
    c[(0, 0)] = 1.0;
    // y1 = wn²/(s² + 2ζwn s + wn²) u1
    a[(1, 2)] = 1.0;
    a[(2, 1)] = -WN * WN;
    a[(2, 2)] = -2.0 * ZETA * WN;
    b[(2, 1)] = 1.0;
    c[(1, 1)] = WN * WN;
    // y2 = 1/((s+1)(s+2)(s+3)) u2 (companion form: one 3×3 block)
    a[(3, 4)] = 1.0;
    a[(4, 5)] = 1.0;
    a[(5, 3)] = -6.0;
    a[(5, 4)] = -11.0;
    a[(5, 5)] = -6.0;
    b[(5, 2)] = 1.0;
    c[(2, 3)] = 1.0;
    // y3 = 2/((s+1)(s+5)) u0 (state 6 driven by state 0)
    a[(6, 6)] = -5.0;
    a[(6, 0)] = 2.0;
    c[(3, 6)] = 1.0;
    // Feedthrough: y4..y7 from u3..u6; y7 is also delayed.
    for (i, j, v) in [(4, 3, 1.5), (5, 4, -0.5), (6, 5, 2.0), (7, 6, 0.5)] {
        d[(i, j)] = v;
    }
    let delays = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, TAU_P];
    BlockResponse::new(a.as_ref(), b.as_ref(), c.as_ref(), d.as_ref(), &delays)
}

/// Controller: 8 inputs, 7 outputs, one state: K = [I₇ | e₀] + e₀·10/(s+10)·e₀ᵀ, output 1
/// delayed.
fn controller() -> BlockResponse {
    let a = Mat::from_fn(1, 1, |_, _| -10.0);
    let b = Mat::from_fn(1, 8, |_, j| if j == 0 { 1.0 } else { 0.0 });
    let c = Mat::from_fn(7, 1, |i, _| if i == 0 { 10.0 } else { 0.0 });
    let d = Mat::from_fn(7, 8, |i, j| {
        if i == j || (i == 0 && j == 7) {
            1.0
        } else {
            0.0
        }
    });
    let mut delays = [0.0; 7];
    delays[1] = TAU_K;
    BlockResponse::new(a.as_ref(), b.as_ref(), c.as_ref(), d.as_ref(), &delays)
}

fn j(w: f64) -> c64 {
    c64::new(0.0, w)
}

fn delay(w: f64, tau: f64) -> c64 {
    c64::new((w * tau).cos(), -(w * tau).sin())
}

/// −K(jω)·P(jω) in closed form.
fn exact(w: f64) -> LoopMatrix {
    let s = j(w);
    let one = c64::new(1.0, 0.0);
    let mut p = [[c64::new(0.0, 0.0); 7]; 8];
    p[0][0] = one / (s + 1.0);
    p[1][1] = c64::new(WN * WN, 0.0) / (s * s + s * (2.0 * ZETA * WN) + WN * WN);
    p[2][2] = one / ((s + 1.0) * (s + 2.0) * (s + 3.0));
    p[3][0] = c64::new(2.0, 0.0) / ((s + 1.0) * (s + 5.0));
    p[4][3] = c64::new(1.5, 0.0);
    p[5][4] = c64::new(-0.5, 0.0);
    p[6][5] = c64::new(2.0, 0.0);
    p[7][6] = c64::new(0.5, 0.0) * delay(w, TAU_P);
    let mut k = [[c64::new(0.0, 0.0); 8]; 7];
    for (i, row) in k.iter_mut().enumerate() {
        row[i] = one;
    }
    k[0][7] = one;
    k[0][0] += c64::new(10.0, 0.0) / (s + 10.0);
    for v in k[1].iter_mut() {
        *v *= delay(w, TAU_K);
    }
    let mut l = [[c64::new(0.0, 0.0); 7]; 7];
    for i in 0..7 {
        for jj in 0..7 {
            let mut acc = c64::new(0.0, 0.0);
            for r in 0..8 {
                acc += k[i][r] * p[r][jj];
            }
            l[i][jj] = -acc;
        }
    }
    l
}

/// Frequencies on a log grid, plus the resonance itself and points within 1e-4 of it.
fn grid() -> Vec<f64> {
    let mut g: Vec<f64> = (0..=120)
        .map(|i| 10f64.powf(-2.0 + 4.0 * i as f64 / 120.0))
        .collect();
    let wr = WN * (1.0 - ZETA * ZETA).sqrt();
    g.extend([wr, wr * (1.0 - 1e-4), wr * (1.0 + 1e-4), 1.0, 2.0, 3.0]);
    g
}

/// Largest entry error relative to the largest entry of the exact L at that frequency.
fn worst_relative(values: &[LoopMatrix], grid: &[f64]) -> f64 {
    let mut worst = 0.0f64;
    for (l, &w) in values.iter().zip(grid) {
        let e = exact(w);
        let scale = e.iter().flatten().map(|z| z.norm()).fold(0.0, f64::max);
        for i in 0..7 {
            for jj in 0..7 {
                worst = worst.max((l[i][jj] - e[i][jj]).norm() / scale);
            }
        }
    }
    worst
}

#[test]
fn cpu_backend_matches_the_closed_form() {
    let (p, k, g) = (plant(), controller(), grid());
    let jobs = [ResponseJob {
        plant: &p,
        controller: &k,
        grid: &g,
        f64_from: g.len(),
    }];
    let out = CpuBackend.loop_responses(&jobs).unwrap();
    let err = worst_relative(&out[0], &g);
    // Near the ζ = 0.005 resonance |P₁₁| ≈ 100 and the closed form itself rounds at a few
    // 1e-14 relative to it; 1e-12 leaves room for that and nothing for a wrong path.
    assert!(err < 1e-12, "CPU backend vs closed form: {err:e}");
}

#[test]
fn gpu_backend_matches_the_closed_form_and_the_cpu() {
    let gpu = gpu();
    let (p, k, g) = (plant(), controller(), grid());
    // The same system three times with different grids: several cases in one batch.
    let g2: Vec<f64> = g.iter().map(|w| w * 1.37).collect();
    let g3: Vec<f64> = g[..5].to_vec();
    let jobs = [
        ResponseJob {
            plant: &p,
            controller: &k,
            grid: &g,
            f64_from: g.len(),
        },
        ResponseJob {
            plant: &p,
            controller: &k,
            grid: &g2,
            f64_from: g2.len(),
        },
        ResponseJob {
            plant: &p,
            controller: &k,
            grid: &g3,
            f64_from: g3.len(),
        },
    ];
    let out = gpu.loop_responses(&jobs).unwrap();
    assert_eq!(out.len(), 3);
    for (o, job) in out.iter().zip(&jobs) {
        assert_eq!(o.len(), job.grid.len());
        let err = worst_relative(o, job.grid);
        assert!(
            err < 1e-12,
            "GPU ({}) vs closed form: {err:e}",
            gpu.adapter().describe()
        );
    }
    // Against the CPU backend entry by entry: the evaluators perform the same operations in
    // the same order, so only the final 7×8·8×7 product may round differently.
    let cpu = CpuBackend.loop_responses(&jobs).unwrap();
    let (mut worst, mut same, mut total) = (0.0f64, 0usize, 0usize);
    for (a, b) in out.iter().flatten().zip(cpu.iter().flatten()) {
        for i in 0..7 {
            for jj in 0..7 {
                let scale = b[i][jj].norm().max(1e-300);
                worst = worst.max((a[i][jj] - b[i][jj]).norm() / scale);
                same += usize::from(a[i][jj] == b[i][jj]);
                total += 1;
            }
        }
    }
    eprintln!(
        "GPU ({}) vs CPU: worst relative entry difference {worst:e}; {same} of {total} entries bit-identical",
        gpu.adapter().describe()
    );
    assert!(worst < 1e-13, "GPU vs CPU backend, worst entry: {worst:e}");
}

#[test]
fn gpu_backend_splits_batches_larger_than_one_dispatch() {
    let gpu = gpu();
    let (p, k) = (plant(), controller());
    // 70 000 frequencies: their working memory is past the 128 MiB a storage binding holds
    // on lavapipe, so the batch runs in several dispatches there.
    let g: Vec<f64> = (0..70_000).map(|i| 0.01 + i as f64 * 1e-3).collect();
    let jobs = [ResponseJob {
        plant: &p,
        controller: &k,
        grid: &g,
        f64_from: g.len(),
    }];
    let out = gpu.loop_responses(&jobs).unwrap();
    let t = gpu.take_timings();
    assert_eq!(t.tasks, 70_000);
    eprintln!("70 000 tasks in {} dispatches", t.dispatches);
    let err = worst_relative(&out[0], &g);
    assert!(
        err < 1e-12,
        "GPU vs closed form over 70 000 frequencies: {err:e}"
    );
}

#[test]
fn f32_backend_bounds_its_error_and_leaves_the_exact_tail_to_the_cpu() {
    let gpu = disperse_kernels::GpuBackend::with_precision(true, disperse_kernels::Precision::F32)
        .expect("any adapter runs the f32 kernels");
    assert_eq!(gpu.adapter().precision, disperse_kernels::Precision::F32);
    let (p, k, g) = (plant(), controller(), grid());
    // The last 5 frequencies are needed exact (as a sweep marks the loci scan's columns).
    let head = g.len() - 5;
    let jobs = [ResponseJob {
        plant: &p,
        controller: &k,
        grid: &g,
        f64_from: head,
    }];
    let out = gpu.loop_responses(&jobs).unwrap();
    let cpu = CpuBackend.loop_responses(&jobs).unwrap();
    assert_eq!(out[0].len(), g.len());
    assert_eq!(
        out[0][head..],
        cpu[0][head..],
        "the exact tail is the CPU's"
    );
    // In f32 (ε = 6e-8) the block solve loses up to the conditioning of jωI − A near the
    // ζ = 0.005 resonance (≈ 1/(2ζ) = 100): relative errors of 1e-5 are expected there,
    // 1e-4 allowed; far below what moves a margin by 0.05 dB (6e-3 relative).
    let err = worst_relative(&out[0][..head], &g[..head]);
    eprintln!(
        "f32 GPU ({}) vs closed form: {err:e}",
        gpu.adapter().describe()
    );
    assert!(err < 1e-4, "f32 GPU vs closed form: {err:e}");
    assert!(
        err > 1e-9,
        "an f32 result this exact was not computed in f32: {err:e}"
    );
}
