//! The default analysis grid (a base of 10 log points per decade, uniform in ω where the
//! delays turn the phase faster than that resolves, clustered at lightly damped poles, then
//! refined wherever a loop turns or swings too far between neighbours) finds every crossover
//! that a base of 240 per decade finds, on dispersed Shuttle cases of the rigid and the full
//! model, continuous and sampled. Coarser log grids were seen to miss phase crossovers of the
//! RCS loops at 140–310 rad/s, where the sensor delays wind the locus; the cases here
//! disperse those delays over the built-in sweep's ranges.

use disperse_engine::analysis::{analyze_case, AnalysisOptions, LoopResult};
use disperse_engine::control::design;
use disperse_engine::vehicle::{builtin, Vehicle};
use disperse_engine::zdomain::{analyze_case_z, SampledOptions};
use disperse_sweeps::params::{apply, nominal};

/// The reference grid's log density.
const DENSE_PER_DECADE: usize = 240;

/// The built-in sweep's parameters: path, range, and whether the range scales the nominal.
/// The flex and sensor ones are left out of the rigid model's cases.
const PARAMS: [(&str, f64, f64, bool); 14] = [
    ("flight.qbar_psf", 2.0, 10.0, false),
    ("aero.cm_alpha_per_deg", 0.7, 1.3, true),
    ("aero.cm_q_per_rad", 0.7, 1.3, true),
    ("aero.cn_beta_per_deg", 0.8, 1.2, true),
    ("aero.cl_beta_per_deg", 0.8, 1.2, true),
    ("aero.cy_beta_per_deg", 0.8, 1.2, true),
    ("surface[rudder].cn_delta_per_deg", 0.8, 1.2, true),
    ("flex.frequency_scale", 0.9, 1.1, false),
    ("flex.mode[1].frequency_rad_s", 0.85, 1.15, true),
    ("sensors.gyro.delay_s", 0.01, 0.04, false),
    ("sensors.accelerometer.delay_s", 0.01, 0.04, false),
    ("sensors.alpha_beta_delay_s", 0.03, 0.09, false),
    ("sensors.attitude_delay_s", 0.02, 0.08, false),
    // Relative to the vehicle it is applied to: last.
    ("flex.damping_scale", 0.5, 2.0, false),
];

/// Two cases of the built-in Latin hypercube (seed 1, 300 cases; the parameters in
/// [`PARAMS`] order) where a 30-per-decade log grid without the uniform part missed phase
/// crossovers of `pitch_rcs` at 140–310 rad/s that the dense grid finds.
const MISSED_BY_A_LOG_GRID: [[f64; 14]; 2] = [
    [
        5.0530745853705845,
        -0.010037208279866348,
        -2.1927411766099256,
        -0.001153825135982607,
        -0.002086745947471662,
        -0.026090664164246408,
        -0.0015338880444942982,
        0.9260929787410497,
        9.454302686744722,
        0.012655279484466334,
        0.01912682050017625,
        0.04830626340808604,
        0.07911575332507904,
        1.8916589938451671,
    ],
    [
        8.12005930345358,
        -0.008491166844327323,
        -2.339661630870306,
        -0.001261333802799809,
        -0.0016636225217838004,
        -0.023370877272323873,
        -0.0017522142432415384,
        1.0961078150433248,
        9.668344329739847,
        0.03407092476591738,
        0.011918973817764545,
        0.08552411533972386,
        0.05250344223938325,
        0.866392330023338,
    ],
];

fn is_rigid_param(path: &str) -> bool {
    !(path.starts_with("flex.") || path.starts_with("sensors."))
}

/// Case `k`'s vehicle: the regression cases first, then the built-in sweep's ranges drawn
/// from a fixed LCG.
fn dispersed(nominal_vehicle: &Vehicle, k: u64, rigid: bool) -> Vehicle {
    let mut x = k.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x5851_F42D_4C95_7F2D;
    let mut u = || {
        x = x
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut v = nominal_vehicle.clone();
    for (i, &(path, lo, hi, scaled)) in PARAMS.iter().enumerate() {
        if rigid && !is_rigid_param(path) {
            continue;
        }
        let value = match MISSED_BY_A_LOG_GRID.get(k as usize) {
            Some(case) => case[i],
            None => {
                let f = lo + (hi - lo) * u();
                if scaled {
                    f * nominal(nominal_vehicle, path).unwrap()
                } else {
                    f
                }
            }
        };
        apply(&mut v, path, value).unwrap();
    }
    v
}

/// Every loop's crossovers on the default grid equal those on the dense one: the same
/// number and kinds, frequencies to 1e-7 and margins to 1e-6 relative (both are refined to
/// 1e-9 in ω from different brackets; the sweeps this was measured on differ by ≤ 5e-7).
fn assert_same_crossovers(what: &str, got: &[LoopResult], dense: &[LoopResult]) -> usize {
    assert_eq!(got.len(), dense.len());
    let mut compared = 0;
    for (g, d) in got.iter().zip(dense) {
        let name = format!("{what} {}/{}", g.config.name(), g.lp.name());
        let (gc, dc) = (&g.margins.crossovers, &d.margins.crossovers);
        assert_eq!(
            gc.len(),
            dc.len(),
            "{name}: {} crossovers on the default grid, {} on the dense one:\n{gc:?}\n{dc:?}",
            gc.len(),
            dc.len()
        );
        for (a, b) in gc.iter().zip(dc) {
            assert_eq!(a.kind, b.kind, "{name}: {a:?} vs {b:?}");
            let rel = |x: f64, y: f64| (x - y).abs() / x.abs().max(y.abs()).max(1.0);
            assert!(
                rel(a.freq_rad_s, b.freq_rad_s) < 1e-7 && rel(a.margin, b.margin) < 1e-6,
                "{name}: {a:?} vs {b:?}"
            );
        }
        compared += gc.len();
    }
    compared
}

fn check(rigid: bool, sampled: bool, cases: u64) {
    let (_, nominal) = builtin("shuttle-entry").unwrap();
    let d = design(&nominal).unwrap();
    let default = if rigid {
        AnalysisOptions::rigid(&nominal)
    } else {
        AnalysisOptions::default()
    };
    let dense = AnalysisOptions {
        per_decade: DENSE_PER_DECADE,
        ..default.clone()
    };
    let mut compared = 0;
    let (mut points, mut dense_points) = (0, 0);
    for k in 0..cases {
        let v = dispersed(&nominal, k, rigid);
        let what = format!("case {k}");
        let (got, reference, p, q) = if sampled {
            let z = SampledOptions::from_vehicle(&v);
            let (a, b) = (
                analyze_case_z(&v, &d, &default, &z).unwrap(),
                analyze_case_z(&v, &d, &dense, &z).unwrap(),
            );
            (a.loops, b.loops, a.frequency_points, b.frequency_points)
        } else {
            let (a, b) = (
                analyze_case(&v, &d, &default).unwrap(),
                analyze_case(&v, &d, &dense).unwrap(),
            );
            (a.loops, b.loops, a.frequency_points, b.frequency_points)
        };
        compared += assert_same_crossovers(&what, &got, &reference);
        points += p;
        dense_points += q;
    }
    // The check must have compared something, on a grid that is actually coarser.
    assert!(compared > cases as usize * 10, "{compared} crossovers");
    assert!(points < dense_points, "{points} vs {dense_points} points");
}

#[test]
fn rigid_model_default_grid_finds_every_crossover() {
    check(true, false, 40);
}

#[test]
fn full_model_default_grid_finds_every_crossover() {
    check(false, false, 12);
}

#[test]
fn sampled_rigid_model_default_grid_finds_every_crossover() {
    check(true, true, 20);
}

#[test]
fn sampled_full_model_default_grid_finds_every_crossover() {
    check(false, true, 4);
}
