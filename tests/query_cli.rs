//! `disperse query`. Built with `--features query`: the answers of DataFusion over the
//! registered tables equal DuckDB's over the same Parquet files, as JSON, CSV and a table;
//! unusable input (not a results directory, bad SQL, an unknown table or column) and damaged
//! results are refused with exit 2 and a message naming the problem. Built without it: the
//! command says how to build it.

mod common;

#[cfg(not(feature = "query"))]
#[test]
fn without_the_feature_the_command_says_how_to_build_it() {
    let dir = common::scratch("query-no-feature");
    let o = common::disperse(&["query", common::path_str(&dir), "SELECT 1"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--features query"), "{err}");
    assert!(o.stdout.is_empty());
}

#[cfg(feature = "query")]
mod sql {
    use std::fs;
    use std::path::{Path, PathBuf};
    use std::process::Output;
    use std::sync::OnceLock;

    use super::common::{disperse, path_str, run_oracle, scratch, sweep_into_scratch};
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

    /// A 6-case sweep in 2 batches (so every table has several parts).
    fn dataset() -> &'static Path {
        static DIR: OnceLock<PathBuf> = OnceLock::new();
        DIR.get_or_init(|| sweep_into_scratch("query-dataset", SPEC, 4).1)
    }

    /// Queries over every table: aggregates per configuration and loop (with the +inf of
    /// `gm_high_db`), a join on `case_id` with the swept parameters as quoted columns (their
    /// names contain a dot), a count of predicted limit cycles, an eigenvalue filter,
    /// booleans and nulls. Each is totally ordered, so rows compare one by one.
    const QUERIES: [&str; 8] = [
        "SELECT count(*) AS n FROM cases",
        "SELECT config, loop, min(pm_deg) AS pm_min, max(pm_deg) AS pm_max, \
         min(gm_high_db) AS gm_min, max(gm_high_db) AS gm_max, \
         count(*) FILTER (WHERE gm_high_db > 1e308) AS gm_inf, avg(dm_s) AS dm_avg, \
         count(*) AS n FROM margins GROUP BY config, loop ORDER BY config, loop",
        "SELECT c.\"flight.qbar_psf\" AS qbar, c.\"aero.cn_beta_per_deg\" AS cn_beta, \
         m.pm_deg, m.gm_high_db FROM margins m JOIN cases c USING (case_id) \
         WHERE m.config = 'blended' AND m.loop = 'pitch_rcs' \
         AND c.\"flight.qbar_psf\" >= 4 ORDER BY qbar, cn_beta",
        "SELECT count(*) AS cycles FROM limit_cycles WHERE predicted",
        "SELECT config, loop, count(*) AS n, count(*) FILTER (WHERE predicted) AS predicted, \
         max(amplitude) AS amp, max(df_gain_margin_db) AS df_gm_max \
         FROM limit_cycles GROUP BY config, loop ORDER BY config, loop",
        "SELECT case_id, config, re, im, zeta FROM eigenvalues \
         WHERE NOT neutral AND im > 0 AND zeta < 0.5 ORDER BY case_id, config, re, im",
        "SELECT kind, count(*) AS n, sum(CASE WHEN pm_deg IS NULL THEN 1 ELSE 0 END) AS no_pm \
         FROM crossovers GROUP BY kind ORDER BY kind",
        "SELECT case_id, status, error, blended_stable, rcs_only_min_zeta FROM cases \
         ORDER BY case_id",
    ];

    fn query_output(dir: &Path, args: &[&str]) -> Output {
        let mut a = vec!["query", path_str(dir)];
        a.extend_from_slice(args);
        disperse(&a)
    }

    fn query(args: &[&str]) -> String {
        let o = query_output(dataset(), args);
        assert!(
            o.status.success(),
            "query {args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8(o.stdout).unwrap()
    }

    fn close(x: f64, y: f64) -> bool {
        x == y || (x - y).abs() <= 1e-12 * x.abs().max(y.abs()) || (x.is_nan() && y.is_nan())
    }

    fn same(a: &Value, b: &Value) -> bool {
        match (a, b) {
            (Value::Number(x), Value::Number(y)) => close(x.as_f64().unwrap(), y.as_f64().unwrap()),
            (Value::Array(x), Value::Array(y)) => {
                x.len() == y.len() && x.iter().zip(y).all(|(p, q)| same(p, q))
            }
            (Value::Object(x), Value::Object(y)) => {
                x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| same(v, w)))
            }
            _ => a == b,
        }
    }

    /// A CSV record per line (RFC 4180 quoting; no field of these queries spans lines).
    fn csv_records(text: &str) -> Vec<Vec<String>> {
        text.lines()
            .map(|line| {
                let mut fields = vec![String::new()];
                let (mut quoted, mut chars) = (false, line.chars().peekable());
                while let Some(c) = chars.next() {
                    match c {
                        '"' if quoted && chars.peek() == Some(&'"') => {
                            chars.next();
                            fields.last_mut().unwrap().push('"');
                        }
                        '"' => quoted = !quoted,
                        ',' if !quoted => fields.push(String::new()),
                        c => fields.last_mut().unwrap().push(c),
                    }
                }
                fields
            })
            .collect()
    }

    /// A CSV field against DuckDB's value: empty for null, `true`/`false`, numbers (and
    /// `inf`, `-inf`, `NaN`) by value, text as it is.
    fn same_cell(field: &str, v: &Value) -> bool {
        match v {
            Value::Null => field.is_empty(),
            Value::Bool(b) => field == if *b { "true" } else { "false" },
            Value::Number(n) => field
                .parse::<f64>()
                .is_ok_and(|x| close(x, n.as_f64().unwrap())),
            Value::Object(o) => {
                let want: f64 = o["float"].as_str().unwrap().parse().unwrap();
                field.parse::<f64>().is_ok_and(|x| close(x, want))
            }
            Value::String(s) => field == s,
            Value::Array(_) => false,
        }
    }

    /// The cells of an arrow pretty-printed table: header first.
    fn table_records(text: &str) -> Vec<Vec<String>> {
        text.lines()
            .filter(|l| l.starts_with('|'))
            .map(|l| {
                let inner = &l[1..l.len() - 1];
                inner.split('|').map(|c| c.trim().to_string()).collect()
            })
            .collect()
    }

    fn oracle() -> &'static Value {
        static ORACLE: OnceLock<Value> = OnceLock::new();
        ORACLE.get_or_init(|| {
            run_oracle(
                "query_duckdb.py",
                &json!({"dir": path_str(dataset()), "queries": QUERIES}),
            )
        })
    }

    #[test]
    fn json_answers_equal_duckdb_on_the_same_files() {
        for (i, q) in QUERIES.iter().enumerate() {
            let ours: Value =
                serde_json::from_str(&query(&["--json", q])).unwrap_or_else(|e| panic!("{q}: {e}"));
            let theirs = &oracle()["results"][i]["rows"];
            assert!(
                same(&ours, theirs),
                "{q}\n disperse: {ours}\n duckdb:   {theirs}"
            );
            assert!(
                ours.as_array().is_some_and(|r| !r.is_empty()),
                "{q}: no rows"
            );
        }
        // The data exercise what the queries are about: a 6-case sweep, infinite gain
        // margins, eigenvalues past the filter.
        let r = &oracle()["results"];
        assert_eq!(r[0]["rows"][0]["n"], 6);
        assert!(
            r[1]["rows"]
                .as_array()
                .unwrap()
                .iter()
                .any(|row| row["gm_inf"].as_u64() > Some(0) && row["gm_max"].is_null()),
            "some loop has gm_high_db = +inf: {}",
            r[1]["rows"]
        );
        assert_eq!(r[2]["rows"].as_array().unwrap().len(), 4);
    }

    #[test]
    fn csv_answers_equal_duckdb_with_infinities() {
        let mut infinities = 0;
        for (i, q) in QUERIES.iter().enumerate() {
            let csv = query(&["--csv", q]);
            let records = csv_records(&csv);
            let theirs = &oracle()["results"][i];
            let header: Vec<&str> = theirs["columns"]
                .as_array()
                .unwrap()
                .iter()
                .map(|c| c.as_str().unwrap())
                .collect();
            assert_eq!(records[0], header, "{q}: header\n{csv}");
            let cells = theirs["cells"].as_array().unwrap();
            assert_eq!(records.len() - 1, cells.len(), "{q}: rows\n{csv}");
            for (row, want) in records[1..].iter().zip(cells) {
                let want = want.as_array().unwrap();
                assert_eq!(row.len(), want.len(), "{q}: {row:?}");
                for (field, v) in row.iter().zip(want) {
                    assert!(same_cell(field, v), "{q}: {field:?} vs DuckDB {v}\n{csv}");
                    infinities += usize::from(v.get("float").is_some());
                }
            }
        }
        assert!(infinities > 0, "the CSV comparison met no +inf");
    }

    #[test]
    fn table_carries_the_csv_answer() {
        for q in [QUERIES[1], QUERIES[2], QUERIES[7]] {
            let table = table_records(&query(&[q]));
            let csv = csv_records(&query(&["--csv", q]));
            assert_eq!(table.len(), csv.len(), "{q}\n{table:?}");
            for (t, c) in table.iter().zip(&csv) {
                assert_eq!(t.len(), c.len(), "{q}: {t:?} vs {c:?}");
                for (a, b) in t.iter().zip(c) {
                    let numeric = a
                        .parse::<f64>()
                        .ok()
                        .zip(b.parse::<f64>().ok())
                        .is_some_and(|(x, y)| close(x, y));
                    assert!(a == b || numeric, "{q}: table {a:?} vs CSV {b:?}");
                }
            }
        }
        // No rows: the columns are still printed.
        let csv = query(&[
            "--csv",
            "SELECT case_id, status FROM cases WHERE case_id > 99",
        ]);
        assert_eq!(csv.trim(), "case_id,status");
        let json = query(&["--json", "SELECT case_id FROM cases WHERE case_id > 99"]);
        assert_eq!(json.trim(), "[]");
    }

    /// As [`refused`], the last of `needles` said once (not repeated down an error chain).
    fn refused_once(o: &Output, needles: &[&str]) {
        refused(o, needles);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(err.matches(needles[needles.len() - 1]).count(), 1, "{err}");
    }

    /// Exit 2, nothing on stdout, and every `needles` in the message.
    fn refused(o: &Output, needles: &[&str]) {
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(
            o.stdout.is_empty(),
            "{}",
            String::from_utf8_lossy(&o.stdout)
        );
        for n in needles {
            assert!(err.contains(n), "message lacks {n:?}: {err}");
        }
    }

    #[test]
    fn bad_input_is_refused_naming_the_problem() {
        let empty = scratch("query-not-results");
        refused(
            &query_output(&empty, &["SELECT 1"]),
            &[path_str(&empty), "not a disperse results directory"],
        );
        let missing = empty.join("missing");
        refused(
            &query_output(&missing, &["SELECT 1"]),
            &[path_str(&missing), "cannot read"],
        );
        refused_once(
            &query_output(dataset(), &["SELEC count(*) FROM cases"]),
            &[
                "query: sql parser error",
                "found: SELEC",
                "Line: 1, Column: 1",
            ],
        );
        refused_once(
            &query_output(dataset(), &["SELECT count(*) FROM nope"]),
            &[
                "query",
                "'datafusion.public.nope' not found",
                "the tables are cases, margins",
            ],
        );
        refused_once(
            &query_output(dataset(), &["SELECT nope FROM margins"]),
            &["query", "No field named nope", "margins.pm_deg"],
        );
        // Unquoted, a dotted parameter reads as column `qbar_psf` of a table `flight`.
        refused_once(
            &query_output(dataset(), &["SELECT flight.qbar_psf FROM cases"]),
            &[
                "query",
                "No field named flight.qbar_psf",
                "Did you mean 'cases.\"flight.qbar_psf\"'",
            ],
        );
    }

    fn copy_of_dataset(name: &str) -> PathBuf {
        let copy = scratch(name).join("results");
        let cp = std::process::Command::new("cp")
            .args(["-r", path_str(dataset()), path_str(&copy)])
            .status()
            .unwrap();
        assert!(cp.success());
        copy
    }

    #[test]
    fn damaged_results_are_refused() {
        // One flipped bit in an eigenvalue part refuses every query, even one of `cases`.
        let copy = copy_of_dataset("query-damaged");
        let m: Value =
            serde_json::from_str(&fs::read_to_string(copy.join("manifest.json")).unwrap()).unwrap();
        let file = &m["parts"][0]["files"][4];
        assert_eq!(file["table"], "eigenvalues");
        let rel = file["path"].as_str().unwrap();
        let part = copy.join(rel);
        let mut bytes = fs::read(&part).unwrap();
        let n = bytes.len();
        bytes[n / 2] ^= 1;
        fs::write(&part, bytes).unwrap();
        refused(
            &query_output(&copy, &["SELECT count(*) FROM cases"]),
            &[rel, "SHA-256"],
        );

        // A truncated part.
        let copy = copy_of_dataset("query-truncated");
        let rel = m["parts"][1]["files"][1]["path"].as_str().unwrap();
        let part = copy.join(rel);
        let bytes = fs::read(&part).unwrap();
        fs::write(&part, &bytes[..bytes.len() - 100]).unwrap();
        refused(
            &query_output(&copy, &["SELECT count(*) FROM margins"]),
            &[rel, "truncated"],
        );

        // A Parquet file that no manifest lists would add rows: refused, not read.
        let copy = copy_of_dataset("query-unlisted");
        let rel = m["parts"][0]["files"][1]["path"].as_str().unwrap();
        fs::copy(copy.join(rel), copy.join("margins/extra.parquet")).unwrap();
        refused(
            &query_output(&copy, &["SELECT count(*) FROM margins"]),
            &["extra.parquet", "no manifest lists"],
        );
    }
}
