//! Full nominal analysis of one case (3 closed-loop eigenvalue problems plus all 14
//! loop-at-a-time margins), single-threaded, on the full flex model and the rigid body;
//! `*_with_df` add the describing-function limit-cycle check of the RCS loops (the tables
//! built once, outside the timing, as a sweep does).

use criterion::{criterion_group, criterion_main, Criterion};
use disperse_engine::analysis::{analyze_case, analyze_case_with_df, AnalysisOptions};
use disperse_engine::control::design;
use disperse_engine::vehicle::builtin;
use std::hint::black_box;

// The allocator of the `disperse` binary, so that these are the times it runs at.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn analysis(c: &mut Criterion) {
    let (_, v) = builtin("shuttle-entry").unwrap();
    let d = design(&v).unwrap();
    let full = AnalysisOptions::default();
    let rigid = AnalysisOptions::rigid(&v);
    let mix = disperse_engine::plant::mixing(&v).unwrap();
    let df =
        disperse_engine::limitcycle::rcs_describing(&mix, &v.rcs, &Default::default()).unwrap();
    let mut g = c.benchmark_group("analysis");
    g.sample_size(10);
    g.bench_function("full_flex_case", |b| {
        b.iter(|| black_box(analyze_case(black_box(&v), &d, &full).unwrap()))
    });
    // The same case in z (T = 40 ms, 20 ms computational delay, one z^-1 on the estimates):
    // the budget is at most 1.5x full_flex_case.
    let zopts = disperse_engine::zdomain::SampledOptions::default();
    g.bench_function("full_flex_case_z", |b| {
        b.iter(|| {
            black_box(
                disperse_engine::zdomain::analyze_case_z(black_box(&v), &d, &full, &zopts).unwrap(),
            )
        })
    });
    g.bench_function("rigid_case", |b| {
        b.iter(|| black_box(analyze_case(black_box(&v), &d, &rigid).unwrap()))
    });
    g.bench_function("full_flex_case_with_df", |b| {
        b.iter(|| black_box(analyze_case_with_df(black_box(&v), &d, &full, Some(&df)).unwrap()))
    });
    g.bench_function("rigid_case_with_df", |b| {
        b.iter(|| black_box(analyze_case_with_df(black_box(&v), &d, &rigid, Some(&df)).unwrap()))
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().measurement_time(std::time::Duration::from_secs(5)).warm_up_time(std::time::Duration::from_secs(1));
    targets = analysis
}
criterion_main!(benches);
