//! `disperse analyze` end to end: the JSON contract, the plots, and the limit-cycle section.

mod common;
use common::*;
use serde_json::{json, Value};

#[test]
fn rigid_analysis_json_and_plots() {
    let dir = scratch("analyze_plots");
    let out = disperse(&["analyze", "--rigid", "--json", "--plots", path_str(&dir)]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["eigen"].as_array().unwrap().len(), 3);
    let margins = v["margins"].as_array().unwrap();
    assert_eq!(
        margins.len(),
        14,
        "3 aero_only + 4 rcs_only + 7 blended loops"
    );
    for m in margins {
        for k in [
            "gm_low_db",
            "gm_low_freq_rad_s",
            "gm_high_db",
            "gm_high_freq_rad_s",
            "pm_deg",
            "pm_freq_rad_s",
            "dm_s",
            "flex_gm_db",
            "crossovers",
        ] {
            assert!(m.get(k).is_some(), "missing {k} in {m}");
        }
        // The delay margin is min over gain crossovers of PM_i/ω_i (PM mapped to [0, 360)).
        let gains: Vec<(f64, f64)> = m["crossovers"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|c| c["kind"] == "gain")
            .map(|c| {
                (
                    c["freq_rad_s"].as_f64().unwrap(),
                    c["margin"].as_f64().unwrap(),
                )
            })
            .collect();
        if gains.is_empty() {
            assert!(m["dm_s"].is_null());
        } else {
            let dm = gains
                .iter()
                .map(|(w, pm)| pm.rem_euclid(360.0).to_radians() / w)
                .fold(f64::INFINITY, f64::min);
            assert!(
                (m["dm_s"].as_f64().unwrap() - dm).abs() <= 1e-9 * dm.max(1e-9),
                "{m}"
            );
        }
    }
    let files: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path().display().to_string())
        .collect();
    assert_eq!(files.len(), 14 * 3, "{files:?}");
    let parsed = run_oracle("check_svg.py", &json!({"files": files}));
    for r in parsed["results"].as_array().unwrap() {
        assert_eq!(r["root"], "{http://www.w3.org/2000/svg}svg", "{r}");
        assert!(r["curves"].as_u64().unwrap() >= 1, "{r}");
    }
}

#[test]
fn full_analysis_reports_rcs_limit_cycle_checks() {
    let out = disperse(&["analyze", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = v["limit_cycles"].as_array().unwrap();
    assert_eq!(rows.len(), 8, "4 RCS loops × (rcs_only, blended)");
    for r in rows {
        let predicted = r["predicted"].as_bool().unwrap();
        assert_eq!(
            predicted,
            !r["cycles"].as_array().unwrap().is_empty(),
            "{r}"
        );
        if !predicted {
            // Without a cycle the distance of the loci is given (null = infinite).
            assert!(
                r["df_gain_margin_db"].is_null() || r["df_gain_margin_db"].as_f64().unwrap() > 0.0,
                "{r}"
            );
        }
        if r["config"] == "rcs_only" && (r["loop"] == "pitch_rcs" || r["loop"] == "yaw_rcs") {
            // These loops are conditionally stable (a gain-reduction margin at a phase
            // crossover), and the jet logic's gain rises from 0 at the activation threshold
            // (‖demand‖ = 0.008): harmonic balance must give a stable cycle just above the
            // threshold at (nearly) that phase-crossover frequency, N being nearly real there.
            let m = v["margins"]
                .as_array()
                .unwrap()
                .iter()
                .find(|m| m["config"] == r["config"] && m["loop"] == r["loop"])
                .unwrap();
            let w_pc = m["gm_low_freq_rad_s"]
                .as_f64()
                .expect("conditionally stable loop");
            let small = r["cycles"]
                .as_array()
                .unwrap()
                .iter()
                .find(|c| c["stable_cycle"] == true)
                .expect("stable cycle");
            let (a, w) = (
                small["amplitude"].as_f64().unwrap(),
                small["freq_rad_s"].as_f64().unwrap(),
            );
            assert!(a > 0.008 && a < 0.0088, "{r}");
            assert!(
                (w - w_pc).abs() < 0.02 * w_pc,
                "cycle at {w} vs phase crossover {w_pc}"
            );
        }
        if r["loop"] == "nz_rcs" {
            // The jet logic's gate reads the rotational demands only: no Nz limit cycle.
            assert!(!predicted);
        }
    }
}
