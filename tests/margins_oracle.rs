//! Loop-at-a-time margins of `disperse analyze` against independent computations on the
//! exported broken loops: a dense scan + bisection in numpy (every crossover), and
//! python-control's `stability_margins` on the same dense frequency response.
//!
//! Tolerances: GM 0.05 dB, PM 0.1°, crossover frequencies 0.1 % (relative). Both sides refine
//! crossings to ~1e-9 relative, so agreement is normally far tighter; the stated tolerances
//! are those of the specification. python-control interpolates on its grid, which is why it is
//! only required to agree on the crossings it finds.

mod common;
use common::*;
use serde_json::{json, Value};

const W_MIN: f64 = 1e-3;
const W_MAX: f64 = 316.227766016838;

/// (kind, frequency, margin) of each entry of a JSON list of crossovers.
fn crossovers(list: &Value) -> Vec<(String, f64, f64)> {
    list.as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["kind"].as_str().unwrap().to_owned(),
                c["freq_rad_s"].as_f64().unwrap(),
                c["margin"].as_f64().unwrap(),
            )
        })
        .collect()
}

fn close(kind: &str, a: &(String, f64, f64), b: (f64, f64)) -> bool {
    let tol = if kind == "gain" { 0.1 } else { 0.05 };
    (a.1 - b.0).abs() <= 1e-3 * b.0 && (a.2 - b.1).abs() <= tol
}

fn check_model(rigid: bool, cases: &[(&str, &str)]) {
    let dir = scratch(if rigid {
        "margins_rigid"
    } else {
        "margins_full"
    });
    let mut args = vec!["analyze", "--json", "--delays", "pade"];
    if rigid {
        args.push("--rigid");
    }
    let out = disperse(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let analysis: Value = serde_json::from_slice(&out.stdout).unwrap();
    let mut pc_matched = 0;
    for &(config, lp) in cases {
        let npz = dir.join(format!("{config}-{lp}.npz"));
        let mut ex = vec![
            "export",
            "--what",
            "loop",
            "--config",
            config,
            "--loop",
            lp,
            "--format",
            "npz",
            "--out",
            path_str(&npz),
        ];
        if rigid {
            ex.push("--rigid");
        }
        let o = disperse(&ex);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let m = analysis["margins"]
            .as_array()
            .unwrap()
            .iter()
            .find(|m| m["config"] == config && m["loop"] == lp)
            .unwrap_or_else(|| panic!("{config}/{lp} missing from analyze"));
        let ours = crossovers(&m["crossovers"]);
        let oracle = run_oracle(
            "margins.py",
            &json!({"npz": npz, "w_min": W_MIN, "w_max": W_MAX, "points": 60000}),
        );
        let dense = crossovers(&oracle["dense"]);
        // Every crossing the dense oracle finds, disperse finds, and vice versa.
        for d in &dense {
            assert!(
                ours.iter()
                    .any(|o| o.0 == d.0 && close(&d.0, o, (d.1, d.2))),
                "{config}/{lp}: oracle crossover {d:?} not found by disperse: {ours:?}"
            );
        }
        for o in &ours {
            let found = dense
                .iter()
                .any(|d| d.0 == o.0 && close(&o.0, d, (o.1, o.2)));
            if !found {
                // disperse found a crossing the 60k-point scan missed (a pair closer than the
                // scan spacing): confirm it directly with a dense local evaluation.
                let local = run_oracle(
                    "margins.py",
                    &json!({"npz": npz, "w_min": o.1 * 0.995, "w_max": o.1 * 1.005, "points": 20000}),
                );
                assert!(
                    local["dense"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .any(|d| d["kind"] == o.0.as_str()
                            && close(
                                &o.0,
                                o,
                                (
                                    d["freq_rad_s"].as_f64().unwrap(),
                                    d["margin"].as_f64().unwrap()
                                )
                            )),
                    "{config}/{lp}: disperse crossover {o:?} not confirmed by a local dense scan"
                );
            }
        }
        // python-control on the dense response: each crossing it reports is one of ours.
        let pc = &oracle["pc"];
        for (w, pm) in pc["wgc"]
            .as_array()
            .unwrap()
            .iter()
            .zip(pc["pm"].as_array().unwrap())
        {
            let (w, pm) = (w.as_f64().unwrap(), pm.as_f64().unwrap());
            if w.is_finite() && pm.is_finite() && w > 1.01 * W_MIN && w < 0.99 * W_MAX {
                let hit = ours.iter().any(|o| {
                    o.0 == "gain"
                        && (o.1 - w).abs() <= 1e-3 * w
                        && ((o.2 - pm + 180.0).rem_euclid(360.0) - 180.0).abs() <= 0.1
                });
                assert!(
                    hit,
                    "{config}/{lp}: python-control gain crossover at {w} (PM {pm}) not in {ours:?}"
                );
                pc_matched += 1;
            }
        }
        for (w, gm) in pc["wpc"]
            .as_array()
            .unwrap()
            .iter()
            .zip(pc["gm"].as_array().unwrap())
        {
            let (w, gm) = (w.as_f64().unwrap(), gm.as_f64().unwrap());
            if w.is_finite() && gm.is_finite() && gm > 0.0 && w > 1.01 * W_MIN && w < 0.99 * W_MAX {
                let gm_db = 20.0 * gm.log10();
                let hit = ours.iter().any(|o| {
                    o.0 == "phase" && (o.1 - w).abs() <= 1e-3 * w && (o.2 - gm_db).abs() <= 0.05
                });
                assert!(hit, "{config}/{lp}: python-control phase crossover at {w} (GM {gm_db} dB) not in {ours:?}");
                pc_matched += 1;
            }
        }
        // Headline numbers follow from the crossover list.
        let pms: Vec<f64> = ours.iter().filter(|o| o.0 == "gain").map(|o| o.2).collect();
        if let Some(best) = pms
            .iter()
            .copied()
            .min_by(|a, b| a.abs().total_cmp(&b.abs()))
        {
            assert!((m["pm_deg"].as_f64().unwrap() - best).abs() < 1e-12);
        } else {
            assert!(m["pm_deg"].is_null());
        }
    }
    assert!(pc_matched > 0, "python-control matched no crossover at all");
}

#[test]
fn rigid_margins_match_independent_oracles() {
    let all = [
        ("aero_only", "roll_aero"),
        ("aero_only", "pitch_aero"),
        ("aero_only", "yaw_aero"),
        ("rcs_only", "roll_rcs"),
        ("rcs_only", "pitch_rcs"),
        ("rcs_only", "yaw_rcs"),
        ("rcs_only", "nz_rcs"),
        ("blended", "pitch_aero"),
        ("blended", "roll_rcs"),
    ];
    check_model(true, &all);
}

#[test]
fn flex_margins_match_independent_oracles() {
    let cases = [
        ("aero_only", "pitch_aero"),
        ("aero_only", "yaw_aero"),
        ("rcs_only", "pitch_rcs"),
        ("blended", "roll_aero"),
    ];
    check_model(false, &cases);
}
