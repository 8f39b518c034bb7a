//! Times the limit-cycle check of the nominal Shuttle case given L(jω): each of the 8 RCS
//! loop/configuration pairs checked repeatedly, with every L(jω) it asks for memoised after
//! the first run, so that only the check itself is timed (the quantity of the ≤ 1 ms goal).
//! `df_check [rigid|full] [N]`.
use std::collections::HashMap;
use std::time::Instant;

use disperse_engine::analysis::{prepare_case, schur_loop, AnalysisOptions};
use disperse_engine::control::Config;
use disperse_engine::limitcycle::{
    check_loop_polished, rcs_describing, scan_values, spline_knots, LogSpline,
};
use faer::c64;

fn main() {
    let (_, v) = disperse_engine::vehicle::builtin("shuttle-entry").unwrap();
    let d = disperse_engine::control::design(&v).unwrap();
    let mut args = std::env::args().skip(1);
    let rigid = args.next().as_deref() == Some("rigid");
    let n: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(200);
    let opts = if rigid {
        AnalysisOptions::rigid(&v)
    } else {
        AnalysisOptions::default()
    };
    let mix = disperse_engine::plant::mixing(&v).unwrap();
    let t = Instant::now();
    let df = rcs_describing(&mix, &v.rcs, &Default::default()).unwrap();
    println!(
        "N(a, ω) tables and scan values, once per sweep: {:.0} ms",
        t.elapsed().as_secs_f64() * 1e3
    );
    let p = prepare_case(&v, &d, &opts).unwrap();
    let knots = spline_knots(&df, &p.grid).unwrap();
    let mut total = 0.0;
    for cfg in [Config::RcsOnly, Config::Blended] {
        let closed = cfg.loops();
        for &lp in closed.iter().filter(|l| l.is_rcs()) {
            let i = lp.index();
            let others = cfg.others(lp);
            let mut memo: HashMap<u64, c64> = HashMap::new();
            let mut l = |w: f64| {
                *memo
                    .entry(w.to_bits())
                    .or_insert_with(|| schur_loop(&p.model.loop_matrix(w), i, &others))
            };
            let values: Vec<(f64, c64)> = knots.iter().map(|&w| (w, l(w))).collect();
            let mut check = || {
                // The spline is part of the check (built per loop from L at the knots).
                let spline = LogSpline::new(values.clone()).unwrap();
                check_loop_polished(&df, i, scan_values(&df, i), &mut l, &spline, None).unwrap()
            };
            let r = check();
            let t = Instant::now();
            for _ in 0..n {
                std::hint::black_box(check());
            }
            let dt = t.elapsed().as_secs_f64() / n.max(1) as f64;
            total += dt;
            println!(
                "{:<8} {:<10} {:7.3} ms  cycle predicted: {:<5}  DF GM {:?} dB  DF PM {:?}°",
                cfg.name(),
                lp.name(),
                dt * 1e3,
                r.predicted,
                r.df_gain_margin_db,
                r.df_phase_margin_deg
            );
        }
    }
    println!("all 8 pairs: {:.3} ms per case given L", total * 1e3);
}
