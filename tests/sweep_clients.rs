//! A results dataset read by real clients: pyarrow sees the documented schema and the
//! manifest's row counts; DuckDB's worst margins and limit-cycle counts equal what
//! `disperse sweep --json` reports; the README's example queries run and agree.

mod common;

use arrow_schema::DataType;
use common::{disperse, path_str, repo, run_oracle, scratch};
use disperse_reports::results::{schema, TABLES};
use serde_json::{json, Value};

/// Full model with the describing-function check: the nominal Shuttle has stable limit
/// cycles on the pitch and yaw RCS loops in `rcs_only`, so `limit_cycles` has predictions.
const SPEC: &str = r#"
[sweep]
name = "test-clients"
vehicle = "builtin:shuttle-entry"
sampler = "grid"

[[param]]
path = "flight.qbar_psf"
values = [3.0, 4.0, 6.0]

[[param]]
path = "aero.cn_beta_per_deg"
scale = { from = 0.9, to = 1.1 }
steps = 2
"#;

/// The ```sql blocks of the README's "Querying results" section.
fn readme_queries() -> Vec<String> {
    let readme = std::fs::read_to_string(repo().join("README.md")).unwrap();
    let section = readme
        .split("## Querying results")
        .nth(1)
        .expect("README has a `## Querying results` section");
    let section = section.split("\n## ").next().unwrap();
    section
        .split("```sql")
        .skip(1)
        .map(|b| b.split("```").next().unwrap().trim().to_owned())
        .collect()
}

fn same(a: &Value, b: &Value) -> bool {
    match (a.as_f64(), b.as_f64()) {
        (Some(x), Some(y)) => x == y,
        _ => a == b,
    }
}

#[test]
fn pyarrow_and_duckdb_read_what_disperse_reports() {
    let dir = scratch("sweep-clients");
    let spec = dir.join("spec.toml");
    std::fs::write(&spec, SPEC).unwrap();
    let out = dir.join("disperse-results");
    let run = disperse(&["sweep", path_str(&spec), "--out", path_str(&out), "--json"]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let summary: Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(summary["cases"], 6);
    let manifest: Value =
        serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();

    let queries = readme_queries();
    assert_eq!(queries.len(), 2, "the README shows two example queries");
    let seen = run_oracle(
        "results_clients.py",
        &json!({"dir": path_str(&out), "queries": queries}),
    );

    // pyarrow: the schema of reports/SCHEMA.md (as `results::schema` defines it) and the
    // manifest's row counts.
    let params = vec![
        "flight.qbar_psf".to_owned(),
        "aero.cn_beta_per_deg".to_owned(),
    ];
    for table in TABLES {
        let t = &seen["tables"][table];
        let expected: Vec<String> = schema(table, &params)
            .fields()
            .iter()
            .map(|f| f.name().clone())
            .collect();
        let got: Vec<String> = serde_json::from_value(t["columns"].clone()).unwrap();
        assert_eq!(got, expected, "{table} columns");
        // The types pyarrow reads from the Parquet schema alone (no Arrow schema is stored):
        // the name columns, built as dictionaries, are plain strings to readers.
        let expected_types: Vec<&str> = schema(table, &params)
            .fields()
            .iter()
            .map(|f| match f.data_type() {
                DataType::Utf8 => "string",
                DataType::Float64 => "double",
                DataType::UInt64 => "uint64",
                DataType::UInt32 => "uint32",
                DataType::Boolean => "bool",
                other => panic!("{table}.{}: no pyarrow name for {other}", f.name()),
            })
            .collect();
        let got_types: Vec<String> = serde_json::from_value(t["types"].clone()).unwrap();
        assert_eq!(got_types, expected_types, "{table} column types");
        let listed: u64 = manifest["parts"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|p| p["files"].as_array().unwrap())
            .filter(|f| f["table"] == table)
            .map(|f| f["rows"].as_u64().unwrap())
            .sum();
        assert_eq!(t["rows"].as_u64().unwrap(), listed, "{table} rows");
        assert_eq!(t["distinct_cases"], 6, "{table}: every case present");
        // Every column chunk is zstd with min/max statistics (what readers prune row groups
        // by); only the string columns are dictionary-encoded, and the floating-point ones
        // byte-stream split (`results::writer_properties`).
        for c in t["chunks"].as_array().unwrap() {
            let what = format!("{table}.{}", c["column"]);
            assert_eq!(c["compression"], "ZSTD", "{what}");
            assert_eq!(c["min_max"], true, "{what}: no statistics");
            assert_eq!(c["dictionary"], c["type"] == "BYTE_ARRAY", "{what}: {c}");
            assert_eq!(c["byte_stream_split"], c["type"] == "DOUBLE", "{what}: {c}");
        }
    }
    assert_eq!(seen["tables"]["margins"]["rows"], 6 * 14);
    assert_eq!(seen["tables"]["limit_cycles"]["rows"], 6 * 8);
    assert_eq!(seen["failed"], summary["failed"]);

    // DuckDB's aggregates equal disperse's summary, value for value.
    let duck = seen["margins"].as_array().unwrap();
    let ours = summary["margins"].as_array().unwrap();
    assert_eq!(duck.len(), ours.len());
    for o in ours {
        let d = duck
            .iter()
            .find(|d| d["config"] == o["config"] && d["loop"] == o["loop"])
            .unwrap_or_else(|| panic!("DuckDB has no row for {o}"));
        for key in ["pm_deg", "gm_high_db", "gm_low_db", "dm_s", "flex_gm_db"] {
            let ov = if o[key].is_null() {
                Value::Null
            } else {
                o[key]["value"].clone()
            };
            assert!(
                same(&d[key], &ov),
                "{key} of {}: DuckDB {} vs disperse {}",
                o["loop"],
                d[key],
                ov
            );
        }
        if !o["pm_deg"].is_null() {
            assert_eq!(d["pm_case"], o["pm_deg"]["case_id"]);
        }
        assert_eq!(d["no_gain_crossover"], o["no_gain_crossover"]);
    }
    // An infinite upper gain margin is stored as +inf, which DuckDB reads as such.
    let inf_rows: u64 = duck
        .iter()
        .map(|d| d["infinite_gm_high"].as_u64().unwrap())
        .sum();
    let inf_summary = ours
        .iter()
        .filter(|o| o["gm_high_db"]["value"] == "inf")
        .count();
    assert!(inf_rows as usize >= inf_summary);

    let duck_lc = seen["limit_cycles"].as_array().unwrap();
    let ours_lc = summary["limit_cycles"].as_array().unwrap();
    let predicted: u64 = ours_lc
        .iter()
        .map(|c| c["predicted"].as_u64().unwrap())
        .sum();
    assert!(
        predicted > 0,
        "the nominal-like cases predict RCS limit cycles"
    );
    for o in ours_lc {
        let d = duck_lc
            .iter()
            .find(|d| d["config"] == o["config"] && d["loop"] == o["loop"])
            .unwrap();
        assert_eq!(d["predicted"], o["predicted"], "{o}");
        assert_eq!(d["stable"], o["stable"], "{o}");
        let ov = if o["max_amplitude"].is_null() {
            Value::Null
        } else {
            o["max_amplitude"]["value"].clone()
        };
        assert!(same(&d["max_amplitude"], &ov), "{o}");
    }

    // README query 1: worst phase margin per configuration and loop.
    let q1 = seen["queries"][0].as_array().unwrap();
    assert_eq!(q1.len(), ours.len());
    for row in q1 {
        let o = ours
            .iter()
            .find(|o| o["config"] == row[0] && o["loop"] == row[1])
            .unwrap();
        let ov = if o["pm_deg"].is_null() {
            Value::Null
        } else {
            o["pm_deg"]["value"].clone()
        };
        assert!(same(&row[2], &ov), "README query 1 row {row:?} vs {o}");
    }
    // README query 2: one row per predicted limit cycle.
    assert_eq!(
        seen["queries"][1].as_array().unwrap().len() as u64,
        predicted
    );
}
