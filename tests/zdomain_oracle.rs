//! `disperse analyze --domain z` against an independent rebuild of the sampled loop from the
//! exported continuous parts (`tests/oracles/zdomain.py`: scipy `cont2discrete` zoh over the
//! two pieces of the fractionally delayed sample, the controller's filter and integrator parts
//! Tustin-discretised separately and cascaded, its own dense scan + bisection, and
//! python-control's `stability_margins` on the dense response), at the source's sampling
//! (T = 40 ms, 20 ms computational delay, one extra z⁻¹ on the estimates).
//!
//! Tolerances are those of the continuous margins (`margins_oracle.rs`): GM 0.05 dB, PM 0.1°,
//! crossover frequencies 0.1 %. Both sides refine to ~1e-9, so agreement is normally far
//! tighter. The exported discrete loop must reproduce the rebuilt response to 1e-4 relative
//! from 0.1 rad/s up (below it, dense solves of zI − A near z = 1 lose digits on both sides:
//! 1e-3 there). Closed-loop eigenvalues: 1e-5 for the same reason (measured 1.0e-6 at
//! |z| = 0.65 on the flex model; 1e-9 on the rigid one). Measured: 2e-8 on the rigid model, 1.4e-5 on the full flex model, where the
//! margins of `analyze` and of the oracle also differ by ~1e-5 (dB, degrees): the two sides'
//! matrix exponentials of the stiff flex + actuator plant (‖A·T‖₁ in the hundreds, many
//! squarings) agree to about that. It is three orders below the margin tolerances. Closed-loop eigenvalues with |z| > 0.05 are compared (defective integrator
//! chains at z = 1 have ~√ε sensitivity; the deadbeat delay states at z = 0 are skipped).

mod common;
use common::*;
use serde_json::{json, Value};

const W_MIN: f64 = 1e-3;
const W_MAX: f64 = 316.227766016838;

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

fn pairs(v: &Value) -> Vec<(f64, f64)> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|p| (p[0].as_f64().unwrap(), p[1].as_f64().unwrap()))
        .collect()
}

fn check_model(rigid: bool, cases: &[(&str, &str)]) {
    let dir = scratch(if rigid {
        "zdomain_rigid"
    } else {
        "zdomain_full"
    });
    let mut args = vec!["analyze", "--json", "--domain", "z", "--no-df"];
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
    assert_eq!(analysis["domain"], "z");
    assert_eq!(analysis["dt_s"].as_f64(), Some(0.04));
    let mut pc_matched = 0;
    for &(config, lp) in cases {
        let file = dir.join(format!("{config}-{lp}.json"));
        let mut ex = vec![
            "export",
            "--domain",
            "z",
            "--what",
            "loop",
            "--config",
            config,
            "--loop",
            lp,
            "--format",
            "json",
            "--out",
            path_str(&file),
        ];
        if rigid {
            ex.push("--rigid");
        }
        let o = disperse(&ex);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let exported: Value = serde_json::from_slice(&std::fs::read(&file).unwrap()).unwrap();
        assert_eq!(exported["time_domain"], "discrete");
        assert_eq!(exported["dt_s"].as_f64(), Some(0.04));
        let m = analysis["margins"]
            .as_array()
            .unwrap()
            .iter()
            .find(|m| m["config"] == config && m["loop"] == lp)
            .unwrap_or_else(|| panic!("{config}/{lp} missing from analyze"));
        let ours = crossovers(&m["crossovers"]);
        let oracle = run_oracle(
            "zdomain.py",
            &json!({"json": file, "w_min": W_MIN, "w_max": W_MAX, "points": 20000}),
        );
        let rel = oracle["loop_rel_err"].as_f64().unwrap();
        let rel_low = oracle["loop_rel_err_low"].as_f64().unwrap();
        assert!(
            rel < 1e-4,
            "{config}/{lp}: exported discrete loop differs from the rebuilt one by {rel:e}"
        );
        assert!(
            rel_low < 1e-3,
            "{config}/{lp}: below 0.1 rad/s the exported loop differs by {rel_low:e}"
        );
        let dense = crossovers(&oracle["dense"]);
        for d in &dense {
            assert!(
                ours.iter()
                    .any(|o| o.0 == d.0 && close(&d.0, o, (d.1, d.2))),
                "{config}/{lp}: oracle crossover {d:?} not found by disperse: {ours:?}"
            );
        }
        for o in &ours {
            if dense
                .iter()
                .any(|d| d.0 == o.0 && close(&o.0, d, (o.1, o.2)))
            {
                continue;
            }
            // A pair closer than the oracle's scan spacing: confirm it with a local scan.
            let local = run_oracle(
                "zdomain.py",
                &json!({"json": file, "w_min": o.1 * 0.995, "w_max": o.1 * 1.005, "points": 4000}),
            );
            assert!(
                crossovers(&local["dense"])
                    .iter()
                    .any(|d| d.0 == o.0 && close(&o.0, o, (d.1, d.2))),
                "{config}/{lp}: disperse crossover {o:?} not confirmed by a local dense scan"
            );
        }
        let pc = &oracle["pc"];
        for (w, pm) in pc["wgc"]
            .as_array()
            .unwrap()
            .iter()
            .zip(pc["pm"].as_array().unwrap())
        {
            let (w, pm) = (w.as_f64().unwrap(), pm.as_f64().unwrap());
            if w.is_finite()
                && pm.is_finite()
                && w > 1.01 * W_MIN
                && w < 0.99 * analysis["nyquist_rad_s"].as_f64().unwrap()
            {
                assert!(
                    ours.iter().any(|o| o.0 == "gain"
                        && (o.1 - w).abs() <= 1e-3 * w
                        && ((o.2 - pm + 180.0).rem_euclid(360.0) - 180.0).abs() <= 0.1),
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
            if w.is_finite()
                && gm.is_finite()
                && gm > 0.0
                && w > 1.01 * W_MIN
                && w < 0.99 * analysis["nyquist_rad_s"].as_f64().unwrap()
            {
                let gm_db = 20.0 * gm.log10();
                assert!(
                    ours.iter().any(|o| o.0 == "phase" && (o.1 - w).abs() <= 1e-3 * w && (o.2 - gm_db).abs() <= 0.05),
                    "{config}/{lp}: python-control phase crossover at {w} (GM {gm_db} dB) not in {ours:?}"
                );
                pc_matched += 1;
            }
        }
        // Delay margin in samples is dm_s / T.
        if let (Some(dm), Some(ds)) = (m["dm_s"].as_f64(), m["dm_samples"].as_f64()) {
            assert!((ds - dm / 0.04).abs() <= 1e-12 * ds.abs().max(1.0));
        }
        // Eigenvalues of the configuration's closed loop (the exported loop, closed).
        let e = analysis["eigen"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["config"] == config)
            .unwrap();
        let mut ours_ev = pairs(&e["eigenvalues_z"]);
        ours_ev.extend(pairs(&e["neutral_eigenvalues_z"]));
        let theirs = pairs(&oracle["eig_z"]);
        assert_eq!(
            ours_ev.len(),
            theirs.len(),
            "{config}: closed-loop orders differ"
        );
        for z in theirs.iter().filter(|z| z.0.hypot(z.1) > 0.05) {
            let best = ours_ev
                .iter()
                .map(|o| (o.0 - z.0).hypot(o.1 - z.1))
                .fold(f64::INFINITY, f64::min);
            assert!(
                best < 1e-5,
                "{config}: oracle eigenvalue {z:?} nearest disperse one is {best:e} away"
            );
        }
    }
    assert!(pc_matched > 0, "python-control matched no crossover at all");
}

#[test]
fn rigid_z_margins_match_independent_oracles() {
    check_model(
        true,
        &[
            ("aero_only", "roll_aero"),
            ("aero_only", "pitch_aero"),
            ("aero_only", "yaw_aero"),
            ("rcs_only", "roll_rcs"),
            ("rcs_only", "pitch_rcs"),
            ("rcs_only", "yaw_rcs"),
            ("rcs_only", "nz_rcs"),
            ("blended", "pitch_aero"),
        ],
    );
}

#[test]
fn flex_z_margins_match_independent_oracles() {
    check_model(
        false,
        &[("rcs_only", "pitch_rcs"), ("blended", "roll_aero")],
    );
}

#[test]
fn z_options_are_checked_with_the_flag_named() {
    let o = disperse(&[
        "analyze",
        "--domain",
        "z",
        "--sample-period-s",
        "0",
        "--no-df",
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--sample-period-s")
            && err.contains("expected a sampling period in (0, 1] s, found 0"),
        "{err}"
    );
    let o = disperse(&[
        "analyze",
        "--domain",
        "z",
        "--input-delay-s=-0.01",
        "--no-df",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--input-delay-s"));
    let o = disperse(&["analyze", "--sample-period-s", "0.02", "--no-df"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr)
        .contains("--sample-period-s: applies to --domain z only"));
}
