//! `disperse query` (built with `--features query`): the answers of DataFusion over the
//! registered tables equal DuckDB's over the same Parquet files, as a table, CSV and JSON; a
//! damaged directory is refused.
#![cfg(feature = "query")]

mod common;

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::{disperse, path_str, run_oracle, scratch};
use serde_json::{json, Value};

const SPEC: &str = r#"
[sweep]
name = "query-test"
vehicle = "builtin:shuttle-entry"
sampler = "grid"

[analysis]
model = "rigid"

[[param]]
path = "flight.qbar_psf"
values = [3.0, 4.0, 6.0]

[[param]]
path = "aero.cn_beta_per_deg"
scale = { from = 0.9, to = 1.1 }
steps = 2
"#;

fn dataset() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = scratch("query-dataset");
        let spec = dir.join("spec.toml");
        fs::write(&spec, SPEC).unwrap();
        let out = dir.join("results");
        let run = disperse(&[
            "sweep",
            path_str(&spec),
            "--out",
            path_str(&out),
            "--batch-size",
            "4",
        ]);
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
        out
    })
}

/// Queries that touch every table, aggregates, joins on `case_id`, quoted parameter columns,
/// booleans, nulls and infinities.
const QUERIES: [&str; 7] = [
    "SELECT count(*) AS n FROM cases",
    "SELECT config, loop, min(pm_deg) AS pm, max(gm_high_db) AS gm, count(*) AS n FROM margins GROUP BY config, loop ORDER BY config, loop",
    "SELECT c.\"flight.qbar_psf\" AS qbar, m.pm_deg FROM margins m JOIN cases c USING (case_id) WHERE m.config = 'blended' AND m.loop = 'pitch_rcs' ORDER BY qbar, m.pm_deg",
    "SELECT config, loop, count(*) FILTER (WHERE predicted) AS predicted, max(amplitude) AS amp FROM limit_cycles GROUP BY config, loop ORDER BY config, loop",
    "SELECT config, count(*) AS n, min(zeta) AS zmin FROM eigenvalues WHERE NOT neutral GROUP BY config ORDER BY config",
    "SELECT kind, count(*) AS n, sum(CASE WHEN pm_deg IS NULL THEN 1 ELSE 0 END) AS no_pm FROM crossovers GROUP BY kind ORDER BY kind",
    "SELECT case_id, blended_stable, rcs_only_min_zeta FROM cases WHERE status = 'ok' ORDER BY case_id",
];

fn query(args: &[&str]) -> String {
    let mut a = vec!["query", path_str(dataset())];
    a.extend_from_slice(args);
    let o = disperse(&a);
    assert!(
        o.status.success(),
        "query {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).unwrap()
}

fn same(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            x == y || (x - y).abs() <= 1e-12 * x.abs().max(y.abs())
        }
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(p, q)| same(p, q))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| same(v, w)))
        }
        _ => a == b,
    }
}

#[test]
fn answers_equal_duckdb_on_the_same_files() {
    let ours: Vec<Value> = QUERIES
        .iter()
        .map(|q| {
            serde_json::from_str(&query(&["--json", q])).unwrap_or_else(|e| panic!("{q}: {e}"))
        })
        .collect();
    let theirs = run_oracle(
        "query_duckdb.py",
        &json!({"dir": path_str(dataset()), "queries": QUERIES}),
    );
    for (i, q) in QUERIES.iter().enumerate() {
        let (a, b) = (&ours[i], &theirs["results"][i]);
        assert!(same(a, b), "{q}\n disperse: {a}\n duckdb:   {b}");
        assert!(
            a.as_array().is_some_and(|r| !r.is_empty()),
            "{q}: rows returned"
        );
    }
    // The table and CSV forms carry the same answer.
    let csv = query(&["--csv", QUERIES[0]]);
    assert_eq!(csv.trim(), format!("n\n{}", theirs["results"][0][0]["n"]));
    let table = query(&[QUERIES[1]]);
    assert!(
        table.contains("| config") && table.contains("pitch_rcs"),
        "{table}"
    );
}

#[test]
fn damaged_results_and_bad_sql_are_errors() {
    let dir = scratch("query-damaged");
    let copy = dir.join("results");
    let cp = std::process::Command::new("cp")
        .args(["-r", path_str(dataset()), path_str(&copy)])
        .status()
        .unwrap();
    assert!(cp.success());
    let m: Value =
        serde_json::from_str(&fs::read_to_string(copy.join("manifest.json")).unwrap()).unwrap();
    let part = copy.join(m["parts"][0]["files"][4]["path"].as_str().unwrap());
    let mut bytes = fs::read(&part).unwrap();
    let n = bytes.len();
    bytes[n / 2] ^= 1;
    fs::write(&part, bytes).unwrap();
    let o = disperse(&["query", path_str(&copy), "SELECT count(*) FROM cases"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("SHA-256"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let o = disperse(&["query", path_str(dataset()), "SELECT nope FROM margins"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("nope"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
