//! Analyses the nominal Shuttle case repeatedly (for profiling): `analyze_case [rigid|full] N`.
use disperse_engine::analysis::{analyze_case, AnalysisOptions};
use disperse_engine::plant::PlantOptions;

fn main() {
    let (_, v) = disperse_engine::vehicle::builtin("shuttle-entry").unwrap();
    let d = disperse_engine::control::design(&v).unwrap();
    let mut args = std::env::args().skip(1);
    let rigid = args.next().as_deref() == Some("rigid");
    let n: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(3);
    let opts = if rigid {
        AnalysisOptions {
            plant: Some(PlantOptions::rigid(
                v.options.rate_axes,
                v.options.turn_coordination,
            )),
            flex_filters: false,
            ..AnalysisOptions::default()
        }
    } else {
        AnalysisOptions::default()
    };
    let mut points = 0;
    for _ in 0..n {
        points += analyze_case(&v, &d, &opts).unwrap().frequency_points;
    }
    println!("{points}");
}
