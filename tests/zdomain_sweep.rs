//! The z domain through the sweep, `analyze` and `bench`: `[analysis] domain = "z"`, the
//! vehicle's `[sampling]` swept by path, a `domain` column in every table (read back with
//! DuckDB), and the describing-function check in z.

mod common;

use common::{disperse, path_str, run_oracle, scratch, sweep_into_scratch};
use serde_json::{json, Value};

fn ok_json(args: &[&str]) -> Value {
    let o = disperse(args);
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

fn duckdb(dir: &std::path::Path, queries: &[&str]) -> Vec<Value> {
    let v = run_oracle(
        "query_duckdb.py",
        &json!({"dir": path_str(dir), "queries": queries}),
    );
    v["results"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["rows"].clone())
        .collect()
}

const Z_GRID: &str = r#"[sweep]
name = "z-grid"
vehicle = "builtin:shuttle-entry"
sampler = "grid"

[analysis]
domain = "z"

[[param]]
path = "sampling.period_s"
values = [0.02, 0.04]

[[param]]
path = "sampling.estimate_delay_samples"
values = [0, 2]
"#;

/// Every table says `z`; `cases.sample_period_s` is each case's swept T; the eigenvalue
/// table's s-plane columns are ln z / T of its z columns; and each case's margins and limit
/// cycles are those `analyze --domain z` gives with the same sampling on the command line.
#[test]
fn z_sweep_tables_carry_the_domain_and_equal_analyze() {
    let (_, out) = sweep_into_scratch("z-sweep", Z_GRID, 2);
    let manifest: Value =
        serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["schema_version"], 2);
    assert_eq!(manifest["analysis"]["domain"], "z");
    assert_eq!(manifest["analysis"]["modulators"], "sampling");

    // re, im = ln z / T against DuckDB's own ln(sqrt(|z|²)) and atan2: relative, with a floor
    // of 1 rad/s, because DuckDB's formula for ln|z| near |z| = 1 (a slow eigenvalue) carries
    // an absolute error of about ε/T ≈ 5e-15 rad/s, which a smaller floor would turn into a
    // relative one; a formula error (log base, missing 1/T, wrong branch) is O(1) either way.
    let r = duckdb(
        &out,
        &[
            "SELECT DISTINCT domain FROM (SELECT domain FROM cases UNION ALL SELECT domain FROM margins \
             UNION ALL SELECT domain FROM crossovers UNION ALL SELECT domain FROM limit_cycles \
             UNION ALL SELECT domain FROM eigenvalues)",
            "SELECT count(*) AS n, max(abs(sample_period_s - \"sampling.period_s\")) AS d, \
             count(*) FILTER (WHERE status = 'ok') AS ok FROM cases",
            "SELECT count(*) AS n, count(z_re) AS with_z, \
             max(abs(e.re - ln(sqrt(z_re * z_re + z_im * z_im)) / c.sample_period_s) / greatest(abs(e.re), 1.0)) AS d_re, \
             max(abs(e.im - atan2(z_im, z_re) / c.sample_period_s) / greatest(abs(e.im), 1.0)) AS d_im \
             FROM eigenvalues e JOIN cases c USING (case_id) WHERE z_re * z_re + z_im * z_im > 0",
            "SELECT count(*) AS n FROM limit_cycles",
        ],
    );
    assert_eq!(r[0], json!([{"domain": "z"}]));
    assert_eq!(r[1][0]["n"], 4);
    assert_eq!(r[1][0]["ok"], 4);
    assert_eq!(r[1][0]["d"], 0.0);
    let e = &r[2][0];
    assert!(e["n"].as_u64().unwrap() > 100, "{e}");
    assert_eq!(e["n"], e["with_z"]);
    assert!(e["d_re"].as_f64().unwrap() < 1e-12, "{e}");
    assert!(e["d_im"].as_f64().unwrap() < 1e-12, "{e}");
    assert_eq!(r[3][0]["n"], 4 * 8);

    // Case 3: T = 0.04 s, two estimate samples (grid order: the last parameter fastest).
    let a = ok_json(&[
        "analyze",
        "--domain",
        "z",
        "--sample-period-s",
        "0.04",
        "--estimate-delay-samples",
        "2",
        "--json",
    ]);
    let rows = duckdb(
        &out,
        &[
            "SELECT config, loop, gm_high_db, pm_deg, dm_s FROM margins WHERE case_id = 3",
            "SELECT config, loop, predicted, amplitude, freq_rad_s, df_gain_margin_db FROM limit_cycles WHERE case_id = 3",
        ],
    );
    let margins = a["margins"].as_array().unwrap();
    assert_eq!(rows[0].as_array().unwrap().len(), margins.len());
    let same = |x: &Value, y: &Value| match (x.as_f64(), y.as_f64()) {
        (Some(p), Some(q)) => (p - q).abs() <= 1e-12 * p.abs().max(1.0),
        // +inf and null both reach JSON as null.
        _ => x.is_null() && y.is_null(),
    };
    for row in rows[0].as_array().unwrap() {
        let m = margins
            .iter()
            .find(|m| m["config"] == row["config"] && m["loop"] == row["loop"])
            .unwrap();
        for k in ["gm_high_db", "pm_deg", "dm_s"] {
            assert!(same(&row[k], &m[k]), "{row} vs {m}: {k}");
        }
    }
    let cycles = a["limit_cycles"].as_array().unwrap();
    assert_eq!(cycles.len(), 8);
    for row in rows[1].as_array().unwrap() {
        let c = cycles
            .iter()
            .find(|c| c["config"] == row["config"] && c["loop"] == row["loop"])
            .unwrap();
        assert_eq!(row["predicted"], c["predicted"], "{row}");
        for k in ["amplitude", "freq_rad_s", "df_gain_margin_db"] {
            assert!(same(&row[k], &c[k]), "{row} vs {c}: {k}");
        }
    }
}

/// A sample count that is not a whole number fails that case (with the reason) and the sweep
/// goes on; the GPU backend refuses a z-domain sweep with exit 2.
#[test]
fn z_sweep_fails_a_fractional_sample_count_and_refuses_the_gpu() {
    let dir = scratch("z-sweep-failures");
    let spec = dir.join("z.toml");
    std::fs::write(
        &spec,
        r#"[sweep]
name = "z-fraction"
vehicle = "builtin:shuttle-entry"
sampler = "grid"

[analysis]
domain = "z"
model = "rigid"
describing_function = false

[[param]]
path = "sampling.estimate_delay_samples"
values = [1, 1.5]
"#,
    )
    .unwrap();
    let out = dir.join("out");
    let o = disperse(&["sweep", path_str(&spec), "--out", path_str(&out)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = duckdb(
        &out,
        &["SELECT case_id, status, error, domain, sample_period_s FROM cases ORDER BY case_id"],
    );
    let rows = r[0].as_array().unwrap();
    assert_eq!(rows[0]["status"], "ok");
    assert_eq!(rows[0]["sample_period_s"], 0.04);
    assert_eq!(rows[1]["status"], "failed");
    assert!(rows[1]["sample_period_s"].is_null());
    assert_eq!(rows[1]["domain"], "z");
    let err = rows[1]["error"].as_str().unwrap();
    assert!(err.contains("whole number of samples"), "{err}");

    let o = disperse(&[
        "sweep",
        path_str(&spec),
        "--out",
        path_str(&dir.join("gpu")),
        "--backend",
        "gpu",
    ]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--backend") && e.contains("CPU only"), "{e}");
}

/// `--modulators` picks the jet timing of the z-domain limit-cycle check and is refused where
/// it means nothing.
#[test]
fn analyze_z_modulator_timing() {
    let own = ok_json(&["analyze", "--domain", "z", "--modulators", "own", "--json"]);
    assert_eq!(own["modulators"], "own");
    let tied = ok_json(&["analyze", "--domain", "z", "--json"]);
    assert_eq!(tied["modulators"], "sampling");
    for a in [&own, &tied] {
        let pitch = a["limit_cycles"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["config"] == "rcs_only" && c["loop"] == "pitch_rcs")
            .unwrap();
        assert_eq!(pitch["predicted"], true, "{pitch}");
        let w = pitch["freq_rad_s"].as_f64().unwrap();
        assert!((0.5..0.7).contains(&w), "{pitch}");
    }
    let none = ok_json(&["analyze", "--domain", "z", "--no-df", "--json"]);
    assert_eq!(none["limit_cycles"], json!([]));
    assert!(none["modulators"].is_null());

    for args in [
        &["analyze", "--modulators", "own"][..],
        &[
            "export",
            "--domain",
            "z",
            "--modulators",
            "own",
            "--out",
            "/dev/null",
        ][..],
    ] {
        let o = disperse(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        assert!(
            String::from_utf8_lossy(&o.stderr).contains("--modulators"),
            "{args:?}"
        );
    }
}

/// `bench --domain z` measures each model in s and in z in one run and states the cost ratio.
#[test]
fn bench_compares_z_with_s() {
    let v = ok_json(&[
        "bench",
        "--domain",
        "z",
        "--model",
        "rigid",
        "--cases",
        "4",
        "--no-df",
        "--backend",
        "cpu",
        "--json",
    ]);
    let rows = v["sweeps"].as_array().unwrap();
    let domains: Vec<&str> = rows.iter().map(|r| r["domain"].as_str().unwrap()).collect();
    assert_eq!(domains, ["s", "z"]);
    assert_eq!(rows[1]["cases"], 4);
    let cost = rows[1]["cost_vs_s"].as_f64().unwrap();
    assert!(cost.is_finite() && cost > 0.0, "{cost}");
}

/// The z-domain DF prediction confirmed in time: `simulate --domain z` (the same sampled loop,
/// jet modulators tied to the sampling, real jet logic) settles into the pitch cycle the
/// check predicts in rcs_only — amplitude within 25 %, frequency within 20 %, the tolerances
/// of the continuous case (measured: 3 % and 8 %; the DF's first-harmonic balance ignores the
/// cycle's harmonics, which the pulses have plenty of) — and into no oscillation in blended,
/// where the DF gain margins are 9 dB or more.
#[test]
fn simulation_confirms_the_z_domain_limit_cycles() {
    let a = ok_json(&["analyze", "--domain", "z", "--json"]);
    let row = |cfg: &str, lp: &str| {
        a["limit_cycles"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["config"] == cfg && c["loop"] == lp)
            .unwrap()
            .clone()
    };
    let p = row("rcs_only", "pitch_rcs");
    assert_eq!(p["stable_cycle"], true, "{p}");
    let (a_df, w_df) = (
        p["amplitude"].as_f64().unwrap(),
        p["freq_rad_s"].as_f64().unwrap(),
    );
    let osc = |s: &Value, lp: &str| {
        s["oscillations"]
            .as_array()
            .unwrap()
            .iter()
            .find(|o| o["loop"] == lp)
            .unwrap()
            .clone()
    };
    let s = ok_json(&[
        "simulate",
        "--domain",
        "z",
        "--scenario",
        "limit-cycle",
        "--config",
        "rcs_only",
        "--json",
    ]);
    assert_eq!(s["sampled"]["modulators"], "sampling");
    let o = osc(&s, "pitch_rcs");
    assert_eq!(o["sustained"], true, "{o}");
    let (a_sim, w_sim) = (
        o["amplitude"].as_f64().unwrap(),
        o["freq_rad_s"].as_f64().unwrap(),
    );
    assert!(
        (a_sim / a_df - 1.0).abs() < 0.25,
        "amplitude {a_sim} vs DF {a_df}"
    );
    assert!((w_sim / w_df - 1.0).abs() < 0.20, "ω {w_sim} vs DF {w_df}");

    for lp in ["roll_rcs", "pitch_rcs", "yaw_rcs"] {
        let gm = row("blended", lp)["df_gain_margin_db"].as_f64().unwrap();
        assert!(gm > 8.0, "{lp}: {gm}");
    }
    let s = ok_json(&[
        "simulate",
        "--domain",
        "z",
        "--scenario",
        "limit-cycle",
        "--config",
        "blended",
        "--json",
    ]);
    for lp in ["roll_rcs", "pitch_rcs", "yaw_rcs", "nz_rcs"] {
        let o = osc(&s, lp);
        assert_eq!(o["sustained"], false, "{lp}: {o}");
        assert!(o["amplitude"].as_f64().unwrap() < 1e-4, "{lp}: {o}");
    }
    assert_eq!(s["rcs_activity"]["jet_seconds_measured"], 0.0, "{s}");
}
