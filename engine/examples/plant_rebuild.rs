//! Rebuilds the Shuttle plant repeatedly through a `PlantBuilder` (for profiling the builder):
//! `plant_rebuild [full|rigid] N`.
use disperse_engine::plant::{PlantBuilder, PlantOptions};
use disperse_engine::vehicle::RateAxes;

fn main() {
    let (_, v) = disperse_engine::vehicle::builtin("shuttle-entry").unwrap();
    let mut args = std::env::args().skip(1);
    let opts = match args.next().as_deref() {
        Some("rigid") => PlantOptions::rigid(RateAxes::Body, false),
        _ => PlantOptions::from_vehicle(&v),
    };
    let n: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(200);
    let mut b = PlantBuilder::new(opts);
    let mut states = 0;
    for _ in 0..n {
        states += b.build(&v).unwrap().ss.nx();
    }
    println!("{states}");
}
