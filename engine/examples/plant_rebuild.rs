//! Rebuilds the full Shuttle plant repeatedly (for profiling the builder).
fn main() {
    let (_, v) = disperse_engine::vehicle::builtin("shuttle-entry").unwrap();
    let opts = disperse_engine::plant::PlantOptions::from_vehicle(&v);
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(200);
    let mut states = 0;
    for _ in 0..n {
        states += disperse_engine::plant::build_plant(&v, &opts)
            .unwrap()
            .ss
            .nx();
    }
    println!("{states}");
}
