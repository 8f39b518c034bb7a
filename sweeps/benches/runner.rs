//! The sweep runner's own costs: turning a batch of analysed cases into the five Parquet parts
//! (which must stay a small share of a sweep's wall time), split into building the Arrow
//! arrays and encoding them in memory, and a small rigid-body sweep end to end, in cases per
//! second (criterion's throughput), against the single-threaded analysis of the same cases in
//! the same run.

use std::sync::atomic::AtomicBool;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use disperse_engine::analysis::analyze_case_with_df;
use disperse_engine::control::design;
use disperse_reports::results::{encode_parquet, record_batches, write_parquet_atomic, CaseRecord};
use disperse_sweeps::{run, RunOptions, Shard, Silent, Sweep};

const SPEC: &str = r#"
[sweep]
name = "bench"
vehicle = "builtin:shuttle-entry"
sampler = "lhs"
seed = 1
cases = 64

[analysis]
model = "rigid"
describing_function = false

[[param]]
path = "flight.qbar_psf"
range = { from = 2.0, to = 10.0 }

[[param]]
path = "aero.cm_alpha_per_deg"
scale = { from = 0.7, to = 1.3 }
"#;

fn runner(c: &mut Criterion) {
    let sweep = Sweep::load("bench.toml", SPEC).unwrap();
    let d = design(sweep.plan.base_vehicle()).unwrap();
    let records: Vec<CaseRecord> = (0..64).map(|k| sweep.record_without_df(&d, k)).collect();
    let params = sweep.param_names();
    let dir = std::env::temp_dir().join(format!("disperse-bench-runner-{}", std::process::id()));
    let mut g = c.benchmark_group("runner");
    g.sample_size(10);
    g.throughput(Throughput::Elements(64));
    g.bench_function("parquet_parts_64_cases", |b| {
        b.iter(|| {
            for (table, rb) in record_batches(&params, "s", &records) {
                write_parquet_atomic(
                    &disperse_reports::storage::Disk,
                    &dir,
                    &format!("{table}/part.parquet"),
                    &rb,
                )
                .unwrap();
            }
        })
    });
    // The arrays alone: the writer's share that is not Parquet encoding or file I/O.
    g.bench_function("record_batches_64_cases", |b| {
        b.iter(|| record_batches(&params, "s", &records))
    });
    // Parquet encoding alone, in memory (no file, no fsync), of a sweep's default batch of
    // 256 cases (the 64 four times over).
    let batch_256: Vec<CaseRecord> = (0..256)
        .map(|k| CaseRecord {
            case_id: k,
            ..records[k as usize % 64].clone()
        })
        .collect();
    let batches = record_batches(&params, "s", &batch_256);
    g.throughput(Throughput::Elements(256));
    g.bench_function("encode_parquet_256_cases", |b| {
        b.iter(|| {
            batches
                .iter()
                .map(|(_, rb)| encode_parquet(rb, &[]).unwrap().len())
                .sum::<usize>()
        })
    });
    g.throughput(Throughput::Elements(64));
    g.bench_function("analysis_64_rigid_cases_single_thread", |b| {
        b.iter(|| {
            for k in 0..64 {
                let v = sweep.plan.vehicle(k);
                let o = sweep.analysis_options(&v);
                analyze_case_with_df(&v, &d, &o, None).unwrap();
            }
        })
    });
    g.bench_function("sweep_64_rigid_cases_all_threads", |b| {
        b.iter(|| {
            let out = dir.join("sweep");
            let _ = std::fs::remove_dir_all(&out);
            let opts = RunOptions {
                out,
                shard: Shard::ALL,
                resume: false,
                batch_size: 16,
                threads: None,
                gpu: None,
                storage: disperse_reports::storage::disk(),
            };
            run(&sweep, &opts, &AtomicBool::new(false), &Silent).unwrap()
        })
    });
    g.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, runner);
criterion_main!(benches);
