//! Rebuilding the plant for a new set of coefficients (what a sweep does per case),
//! single-threaded: the full flex model (50 modes, actuators, sensors) and the rigid body.

use criterion::{criterion_group, criterion_main, Criterion};
use disperse_engine::plant::{PlantBuilder, PlantOptions};
use disperse_engine::vehicle::{builtin, RateAxes};
use std::hint::black_box;

fn rebuild(c: &mut Criterion) {
    let (_, nominal) = builtin("shuttle-entry").unwrap();
    // A sweep builds one structure many times: names are shared (PlantBuilder).
    let mut full = PlantBuilder::new(PlantOptions::from_vehicle(&nominal));
    let mut rigid = PlantBuilder::new(PlantOptions::rigid(RateAxes::Body, false));
    let mut v = nominal.clone();
    let mut k = 0u32;
    let mut g = c.benchmark_group("plant_rebuild");
    g.bench_function("full_flex_158_states", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            v.aero.cm_alpha = nominal.aero.cm_alpha * (1.0 + 1e-3 * f64::from(k % 7));
            v.flex.frequency_scale = 1.0 + 1e-3 * f64::from(k % 5);
            black_box(full.build(black_box(&v)).unwrap())
        })
    });
    g.bench_function("rigid_10_states", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            v.aero.cn_beta = nominal.aero.cn_beta * (1.0 + 1e-3 * f64::from(k % 7));
            black_box(rigid.build(black_box(&v)).unwrap())
        })
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(3)).warm_up_time(std::time::Duration::from_secs(1));
    targets = rebuild
}
criterion_main!(benches);
