//! Analyses the nominal Shuttle case repeatedly (for profiling):
//! `analyze_case [rigid|full] N [df]` (`df`: with the describing-function check, tables
//! built once before the loop).
use disperse_engine::analysis::{analyze_case_with_df, AnalysisOptions};

fn main() {
    let (_, v) = disperse_engine::vehicle::builtin("shuttle-entry").unwrap();
    let d = disperse_engine::control::design(&v).unwrap();
    let mut args = std::env::args().skip(1);
    let rigid = args.next().as_deref() == Some("rigid");
    let n: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(3);
    let with_df = args.next().as_deref() == Some("df");
    let opts = if rigid {
        AnalysisOptions::rigid(&v)
    } else {
        AnalysisOptions::default()
    };
    let df = with_df.then(|| {
        let mix = disperse_engine::plant::mixing(&v).unwrap();
        disperse_engine::limitcycle::rcs_describing(&mix, &v.rcs, &Default::default()).unwrap()
    });
    let t = std::time::Instant::now();
    let mut points = 0;
    for _ in 0..n {
        points += analyze_case_with_df(&v, &d, &opts, df.as_ref())
            .unwrap()
            .frequency_points;
    }
    let dt = t.elapsed().as_secs_f64() / n.max(1) as f64;
    println!("{} points/case, {:.3} ms/case", points / n.max(1), dt * 1e3);
}
