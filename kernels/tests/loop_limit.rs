//! Mesa's llvmpipe stops every shader invocation after 65,535 loop iterations, silently. The
//! response kernel's host-side count of its loops (`response_loop_iterations`) decides what a
//! software adapter refuses; these checks bracket that count against the real limit with one
//! dense block of growing size: a model well under the budget comes out right, one well over
//! the limit is refused, and, with the check switched off, really does come out wrong there.
//! On a hardware adapter both sizes must simply be right.

use disperse_engine::analysis::LoopMatrix;
use disperse_engine::fastresp::BlockResponse;
use disperse_kernels::{response_loop_iterations, Backend, BackendError, CpuBackend, ResponseJob};
use faer::Mat;

mod common;
use common::gpu;

/// llvmpipe's limit per invocation.
const LLVMPIPE_LIMIT: u64 = 65_535;

/// A plant of one strongly connected k×k block (a stable, dense, pseudo-random A: the block
/// evaluator's Hessenberg path), 7 inputs and 7 outputs.
fn dense_plant(k: usize) -> BlockResponse {
    dense_plant_scaled(k, 1.0)
}

/// [`dense_plant`] with its A scaled: other values, the same structure.
fn dense_plant_scaled(k: usize, scale: f64) -> BlockResponse {
    let mut x = 0x9e37_79b9_7f4a_7c15u64 ^ k as u64;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    let a = Mat::from_fn(k, k, |i, j| {
        let r = next();
        if i == j {
            -2.0 - r.abs()
        } else {
            0.3 * r / (k as f64).sqrt()
        }
    });
    let a = a * faer::Scale(scale);
    let b = Mat::from_fn(k, 7, |_, _| next());
    let c = Mat::from_fn(7, k, |_, _| next());
    let d = Mat::<f64>::zeros(7, 7);
    BlockResponse::new(a.as_ref(), b.as_ref(), c.as_ref(), d.as_ref(), &[0.0; 7])
}

/// K = I₇, no states.
fn unit_controller() -> BlockResponse {
    let z = Mat::<f64>::zeros(0, 7);
    let d = Mat::from_fn(7, 7, |i, j| if i == j { 1.0 } else { 0.0 });
    BlockResponse::new(
        Mat::<f64>::zeros(0, 0).as_ref(),
        z.as_ref(),
        Mat::<f64>::zeros(7, 0).as_ref(),
        d.as_ref(),
        &[0.0; 7],
    )
}

fn grid() -> Vec<f64> {
    (0..96)
        .map(|i| 0.01 * 10f64.powf(i as f64 / 24.0))
        .collect()
}

/// Largest entry error relative to the largest entry, over every frequency.
fn worst_relative(got: &[LoopMatrix], want: &[LoopMatrix]) -> f64 {
    let scale = want
        .iter()
        .flatten()
        .flatten()
        .fold(0.0f64, |m, z| m.max(z.norm()));
    got.iter()
        .flatten()
        .flatten()
        .zip(want.iter().flatten().flatten())
        .fold(0.0f64, |m, (a, b)| m.max((a - b).norm()))
        / scale
}

/// The smallest block size whose count (over the grid `w`, controller `controller`) satisfies
/// `pick`.
fn block_size(controller: &BlockResponse, w: &[f64], pick: impl Fn(u64) -> bool) -> usize {
    (2..200)
        .find(|&k| {
            let p = dense_plant(k);
            pick(response_loop_iterations(&job(&p, controller, w)))
        })
        .expect("a block size")
}

fn job<'a>(p: &'a BlockResponse, k: &'a BlockResponse, w: &'a [f64]) -> ResponseJob<'a> {
    ResponseJob {
        plant: p,
        controller: k,
        grid: w,
        f64_from: w.len(),
    }
}

#[test]
fn the_loop_count_brackets_a_software_adapters_limit() {
    let w = grid();
    let controller = unit_controller();
    // The largest block well inside the budget, and the smallest well past the limit.
    let small = block_size(&controller, &w, |n| n > 35_000) - 1;
    let large = block_size(&controller, &w, |n| n > LLVMPIPE_LIMIT * 3 / 2);
    let count = |k: usize| response_loop_iterations(&job(&dense_plant(k), &controller, &w));
    assert!(count(small) <= 35_000 && count(large) > 98_000);
    // The count grows with the block as the kernel's loops do, about 7 k² for a k×k block
    // (66 and 121 states here).
    assert!(small > 20 && large > small);

    let g = gpu();
    let software = g.adapter().device_type == "Cpu";
    for (k, over) in [(small, false), (large, true)] {
        let p = dense_plant(k);
        let jobs = [job(&p, &controller, &w)];
        let want = CpuBackend.loop_responses(&jobs).unwrap().pop().unwrap();
        match g.loop_responses(&jobs) {
            Ok(got) => {
                assert!(
                    !(software && over),
                    "a {k}-state block ({} iterations) must be refused on a software adapter",
                    count(k)
                );
                let e = worst_relative(&got[0], &want);
                assert!(e < 1e-9, "{k}-state block: GPU off by {e:e} relative");
            }
            Err(BackendError::TooLarge(msg)) => {
                assert!(software && over, "{k}-state block refused: {msg}");
                assert!(
                    msg.contains("software adapter") && msg.contains(&count(k).to_string()),
                    "{msg}"
                );
            }
            Err(e) => panic!("{k}-state block: {e}"),
        }
    }
    if software {
        // Without the check, the large block's invocations are cut short: the refusal
        // prevents wrong numbers, not slow ones, and the count is not far too cautious. (On
        // Mesa 22.3's llvmpipe the first block to come out wrong has 102 states, counted at
        // 73,505 iterations; 101 states, counted at 72,185, are still right: the count
        // errs on the safe side by about 10 %.)
        let unguarded = gpu().without_software_loop_guard();
        let p = dense_plant(large);
        let jobs = [job(&p, &controller, &w)];
        let want = CpuBackend.loop_responses(&jobs).unwrap().pop().unwrap();
        let got = unguarded.loop_responses(&jobs).unwrap().pop().unwrap();
        let e = worst_relative(&got, &want);
        assert!(
            e > 1e-3,
            "a {large}-state block ({} counted iterations) came out right ({e:e}) past the \
             limit: the count is too cautious",
            count(large)
        );
    }
}

#[test]
fn cases_of_different_structure_sharing_a_workgroup_add_up() {
    // Two cases of 96 frequencies each: workgroups of 64 tasks straddle them. Of one
    // structure, their invocations run the same loops and the batch counts as one case; of
    // two structures, a straddling group runs both sets of loops, and the sum must fit.
    let w = grid();
    let controller = unit_controller();
    let k = block_size(&controller, &w, |n| n > 30_000);
    let (p, same, other) = (
        dense_plant(k),
        dense_plant_scaled(k, 1.25),
        dense_plant(k - 3),
    );
    let count = |p: &BlockResponse| response_loop_iterations(&job(p, &controller, &w));
    assert!(count(&p) <= 40_000 && count(&p) + count(&other) > 40_000);
    let g = gpu();
    let software = g.adapter().device_type == "Cpu";
    for (second, fits) in [(&same, true), (&other, false)] {
        let jobs = [job(&p, &controller, &w), job(second, &controller, &w)];
        let want = CpuBackend.loop_responses(&jobs).unwrap();
        match g.loop_responses(&jobs) {
            Ok(got) => {
                assert!(
                    fits || !software,
                    "two structures must be refused on software"
                );
                for (got, want) in got.iter().zip(&want) {
                    let e = worst_relative(got, want);
                    assert!(e < 1e-9, "GPU off by {e:e} relative");
                }
            }
            Err(BackendError::TooLarge(msg)) => {
                assert!(software && !fits, "refused: {msg}");
                let sum = count(&p) + count(&other);
                assert!(msg.contains(&sum.to_string()), "{msg}");
            }
            Err(e) => panic!("{e}"),
        }
    }
}
