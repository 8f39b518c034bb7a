//! `disperse gate` end to end: rule values recomputed by DuckDB/numpy/scipy from the same
//! Parquet files; thresholds that must pass and must fail; every fail-closed path (missing
//! cases, failed cases, truncated or corrupt or unlisted parts, unknown schema version, metric
//! not computed, rows absent, bad thresholds); the baseline regression check; JUnit validated
//! against the JUnit schema.

mod common;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

use common::{disperse, path_str, run_oracle, scratch};
use serde_json::{json, Value};

/// 12 rigid-body cases with the describing-function check: q̄, Cn_β and Cm_α varied, so
/// margins differ between cases.
const SPEC: &str = r#"
[sweep]
name = "gate-test"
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

[[param]]
path = "aero.cm_alpha_per_deg"
values = [-0.008, -0.006]
"#;

fn sweep(dir: &Path, name: &str, spec: &str, extra: &[&str]) -> PathBuf {
    let spec_path = dir.join(format!("{name}.toml"));
    fs::write(&spec_path, spec).unwrap();
    let out = dir.join(name);
    let mut args = vec![
        "sweep",
        path_str(&spec_path),
        "--out",
        path_str(&out),
        "--batch-size",
        "4",
    ];
    args.extend_from_slice(extra);
    let run = disperse(&args);
    assert!(
        run.status.success(),
        "sweep failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    out
}

/// The 12-case dataset, made once and copied by each test that damages it.
fn dataset() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| sweep(&scratch("gate-dataset"), "results", SPEC, &[]))
}

fn copy_dir(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for e in fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            fs::copy(e.path(), target).unwrap();
        }
    }
}

/// A private copy of the dataset to damage.
fn damaged(name: &str) -> PathBuf {
    let dir = scratch(name).join("results");
    copy_dir(dataset(), &dir);
    dir
}

fn write_thresholds(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    fs::write(&p, text).unwrap();
    p
}

fn gate(results: &Path, thresholds: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "gate",
        path_str(results),
        "--thresholds",
        path_str(thresholds),
    ];
    args.extend_from_slice(extra);
    disperse(&args)
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn code(o: &Output) -> i32 {
    o.status.code().expect("exited")
}

fn num(v: &Value) -> f64 {
    match v {
        Value::String(s) if s == "+inf" => f64::INFINITY,
        Value::String(s) if s == "-inf" => f64::NEG_INFINITY,
        v => v.as_f64().unwrap_or_else(|| panic!("not a number: {v}")),
    }
}

const AERO: [&str; 3] = ["roll_aero", "pitch_aero", "yaw_aero"];
const RCS: [&str; 4] = ["roll_rcs", "pitch_rcs", "yaw_rcs", "nz_rcs"];

/// A rule as written in a thresholds file and as the oracle reads it (configurations and
/// loops spelled out, nulls as SCHEMA.md/GATE.md define them).
struct Case {
    toml: String,
    oracle: Value,
}

fn rule(
    metric: &str,
    table: &str,
    null_means: Value,
    scope: (&[&str], &[&str]),
    bound: (&str, Value),
    stat: &str,
) -> Case {
    let (configs, loops) = scope;
    let flag = bound.0 == "expect";
    let magnitude = metric.starts_with("df_");
    let mut toml = format!(
        "[[rule]]\nname = \"{metric} {stat}\"\nmetric = \"{metric}\"\nconfigs = {configs:?}\n"
    );
    if table != "cases" {
        toml += &format!("loops = {loops:?}\n");
    }
    toml += &format!("{} = {}\n", bound.0, bound.1);
    let mut oracle = json!({"table": table, "column": metric, "configs": configs, "loops": loops,
        "null": null_means, "magnitude": magnitude, "flag": flag, "bound": {bound.0: bound.1}});
    match stat {
        "all" => oracle["statistic"] = "all".into(),
        "p10" => {
            toml += "statistic = \"percentile\"\npercentile = 10\n";
            oracle["statistic"] = "percentile".into();
            oracle["percentile"] = 10.into();
        }
        "fraction" => {
            toml += "statistic = \"fraction\"\nfraction = 0.75\n";
            oracle["statistic"] = "fraction".into();
            oracle["fraction"] = 0.75.into();
        }
        "confidence" => {
            toml += "statistic = \"fraction\"\nfraction = 0.8\nconfidence = 0.5\n";
            oracle["statistic"] = "confidence".into();
            oracle["fraction"] = 0.8.into();
            oracle["confidence"] = 0.5.into();
        }
        other => panic!("{other}"),
    }
    Case { toml, oracle }
}

fn rules() -> Vec<Case> {
    let inf = json!(f64::MAX); // stands in for +inf in the oracle: compared by order only
    let both = ["rcs_only", "blended"];
    vec![
        rule(
            "pm_deg",
            "margins",
            inf.clone(),
            (&["aero_only", "blended"], &AERO),
            ("min", json!(30.0)),
            "all",
        ),
        rule(
            "pm_deg",
            "margins",
            inf.clone(),
            (&["blended"], &RCS),
            ("min", json!(30.0)),
            "p10",
        ),
        rule(
            "gm_high_db",
            "margins",
            "unavailable".into(),
            (&["blended"], &AERO),
            ("min", json!(6.0)),
            "fraction",
        ),
        rule(
            "dm_s",
            "margins",
            inf,
            (&["rcs_only"], &RCS[..3]),
            ("min", json!(0.3)),
            "confidence",
        ),
        rule(
            "gm_low_db",
            "margins",
            json!(-1e300),
            (&["aero_only"], &AERO),
            ("max", json!(-6.0)),
            "all",
        ),
        rule(
            "predicted",
            "limit_cycles",
            "unavailable".into(),
            (&both, &RCS),
            ("expect", json!(false)),
            "all",
        ),
        rule(
            "predicted",
            "limit_cycles",
            "unavailable".into(),
            (&both, &RCS),
            ("expect", json!(false)),
            "fraction",
        ),
        rule(
            "amplitude",
            "limit_cycles",
            json!(0.0),
            (&["rcs_only"], &RCS),
            ("max", json!(0.005)),
            "all",
        ),
        rule(
            "df_gain_margin_db",
            "limit_cycles",
            json!(0.0),
            (&["blended"], &RCS[..3]),
            ("min", json!(6.0)),
            "all",
        ),
        rule(
            "stable",
            "cases",
            "unavailable".into(),
            (&["aero_only", "rcs_only", "blended"], &[]),
            ("expect", json!(true)),
            "all",
        ),
        rule(
            "min_zeta",
            "cases",
            "unavailable".into(),
            (&["blended"], &[]),
            ("min", json!(0.05)),
            "p10",
        ),
        rule(
            "max_real",
            "cases",
            "unavailable".into(),
            (&["rcs_only", "blended"], &[]),
            ("max", json!(0.0)),
            "fraction",
        ),
    ]
}

#[test]
fn rule_values_equal_duckdb_numpy_and_scipy_and_junit_is_valid() {
    let dir = scratch("gate-values");
    let cases = rules();
    let toml: String = cases.iter().map(|c| c.toml.clone() + "\n").collect();
    let t = write_thresholds(&dir, "t.toml", &toml);
    let (json_path, junit, md) = (dir.join("o.json"), dir.join("o.xml"), dir.join("o.md"));
    let o = gate(
        dataset(),
        &t,
        &[
            "--json",
            path_str(&json_path),
            "--junit",
            path_str(&junit),
            "--markdown",
            path_str(&md),
        ],
    );
    assert!(matches!(code(&o), 0 | 1), "{}", text(&o));
    let got: Value = serde_json::from_str(&fs::read_to_string(&json_path).unwrap()).unwrap();
    let oracle = run_oracle(
        "gate_oracle.py",
        &json!({"dir": path_str(dataset()), "rules": cases.iter().map(|c| c.oracle.clone()).collect::<Vec<_>>(),
                "junit": [path_str(&junit)]}),
    );
    assert_eq!(got["cases_total"], 12);
    assert_eq!(got["cases_ok"], 12);
    let mut any_pass = false;
    let mut any_fail = false;
    for (i, (g, w)) in got["rules"]
        .as_array()
        .unwrap()
        .iter()
        .zip(oracle["rules"].as_array().unwrap())
        .enumerate()
    {
        let name = g["name"].as_str().unwrap();
        assert_eq!(g["cases"], w["cases"], "{name}: cases");
        assert_eq!(g["violating"], w["violating"], "{name}: violating");
        let (gv, wv) = (num(&g["value"]), num(&w["value"]));
        // Same doubles read from the same files: only the percentile interpolation and the
        // binomial sum do arithmetic (1e-12 relative covers their rounding).
        // ±1e300 and beyond stand for ±inf (JSON has no infinities).
        let close = |a: f64, b: f64| {
            a == b
                || (a - b).abs() <= 1e-12 * a.abs().max(b.abs())
                || (a >= 1e300 && b >= 1e300)
                || (a <= -1e300 && b <= -1e300)
        };
        assert!(close(gv, wv), "{name}: value {gv} vs oracle {wv}");
        if !w["confidence"].is_null() {
            assert!(
                close(num(&g["confidence"]), num(&w["confidence"])),
                "{name}: confidence {} vs {}",
                g["confidence"],
                w["confidence"]
            );
        }
        let listed = g["worst"].as_array().unwrap();
        if g["passed"] == false && !listed.is_empty() {
            assert!(
                listed[0]["parameters"]["flight.qbar_psf"].is_number(),
                "{name}: parameters listed"
            );
            if cases[i].oracle["statistic"] == "all" && cases[i].oracle["flag"] == false {
                // The first listed case carries the worst value (ties may list any of them).
                assert!(
                    close(num(&listed[0]["value"]), wv),
                    "{name}: worst listed {}",
                    listed[0]
                );
            }
        }
        any_pass |= g["passed"] == true;
        any_fail |= g["passed"] == false;
    }
    assert!(any_pass && any_fail, "the rule set exercises both outcomes");
    let j = &oracle["junit"][0];
    assert_eq!(j["valid"], true, "JUnit invalid: {}", j["error"]);
    assert_eq!(j["tests"], j["testcases"]);
    assert_eq!(
        j["tests"],
        cases.len() + 1,
        "one test case per rule plus completeness"
    );
    assert_eq!(j["failures"], j["failure_elements"]);
    let failed = got["rules"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["passed"] == false)
        .count();
    assert_eq!(j["failures"], failed);
    assert_eq!(code(&o), 1);
    let md = fs::read_to_string(&md).unwrap();
    assert!(
        md.contains("| check | scope |") && md.contains("**FAIL**"),
        "{md}"
    );
}

/// Bounds placed on either side of each rule's own value: the gate must pass the ones just on
/// the safe side and fail the ones just beyond.
#[test]
fn thresholds_that_must_pass_pass_and_ones_that_must_fail_fail() {
    let dir = scratch("gate-pass-fail");
    let probe = write_thresholds(
        &dir,
        "probe.toml",
        "[[rule]]\nmetric = \"pm_deg\"\nconfigs = \"blended\"\nloops = \"*_aero\"\nmin = 0\n\
         [[rule]]\nmetric = \"dm_s\"\nconfigs = \"rcs_only\"\nloops = \"pitch_rcs\"\nmin = 0\n\
         [[rule]]\nmetric = \"min_zeta\"\nconfigs = \"rcs_only\"\nmin = 0\nstatistic = \"percentile\"\npercentile = 50\n",
    );
    let j = dir.join("probe.json");
    gate(dataset(), &probe, &["--json", path_str(&j)]);
    let got: Value = serde_json::from_str(&fs::read_to_string(&j).unwrap()).unwrap();
    let v: Vec<f64> = got["rules"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| num(&r["value"]))
        .collect();
    assert!(v.iter().all(|x| x.is_finite()), "{v:?}");
    let make = |eps: f64| {
        format!(
            "[gate]\nname = \"g\"\n\
             [[rule]]\nmetric = \"pm_deg\"\nconfigs = \"blended\"\nloops = \"*_aero\"\nmin = {}\n\
             [[rule]]\nmetric = \"dm_s\"\nconfigs = \"rcs_only\"\nloops = \"pitch_rcs\"\nmin = {}\n\
             [[rule]]\nmetric = \"min_zeta\"\nconfigs = \"rcs_only\"\nmin = {}\nstatistic = \"percentile\"\npercentile = 50\n",
            v[0] - eps,
            v[1] - eps,
            v[2] - eps * 1e-3
        )
    };
    let pass = gate(
        dataset(),
        &write_thresholds(&dir, "pass.toml", &make(1e-3)),
        &[],
    );
    assert_eq!(code(&pass), 0, "{}", text(&pass));
    assert!(text(&pass).contains("): pass"), "{}", text(&pass));
    for (i, rule) in ["pm_deg", "dm_s", "min_zeta"].iter().enumerate() {
        // Tighten one rule at a time.
        let mut t = make(1e-3);
        let old = format!("{}", [v[0] - 1e-3, v[1] - 1e-3, v[2] - 1e-6][i]);
        let new = format!("{}", [v[0] + 1e-3, v[1] + 1e-3, v[2] + 1e-6][i]);
        t = t.replacen(&format!("min = {old}"), &format!("min = {new}"), 1);
        let fail = gate(dataset(), &write_thresholds(&dir, "fail.toml", &t), &[]);
        assert_eq!(code(&fail), 1, "{rule}: {}", text(&fail));
        assert!(
            text(&fail).contains(&format!("{rule} = ")),
            "{rule}: worst case listed\n{}",
            text(&fail)
        );
    }
}

fn simple_rule(dir: &Path) -> PathBuf {
    write_thresholds(
        dir,
        "t.toml",
        "[[rule]]\nmetric = \"pm_deg\"\nconfigs = \"blended\"\nmin = -180\n",
    )
}

#[test]
fn a_shard_that_did_not_run_fails_the_gate() {
    let dir = scratch("gate-shard-missing");
    let out = sweep(&dir, "half", SPEC, &["--shard", "0/2"]);
    let o = gate(&out, &simple_rule(&dir), &[]);
    assert_eq!(code(&o), 1, "{}", text(&o));
    assert!(
        text(&o).contains("shard 1 of 2: no manifest (its 6 cases are missing)"),
        "{}",
        text(&o)
    );
    // Both shards present: complete.
    let _ = sweep(&dir, "half", SPEC, &["--shard", "1/2"]);
    let o = gate(&out, &simple_rule(&dir), &[]);
    assert_eq!(code(&o), 0, "{}", text(&o));
}

#[test]
fn an_interrupted_run_fails_the_gate() {
    let out = damaged("gate-interrupted");
    let m_path = out.join("manifest.json");
    let mut m: Value = serde_json::from_str(&fs::read_to_string(&m_path).unwrap()).unwrap();
    let last = m["parts"].as_array_mut().unwrap().pop().unwrap();
    for f in last["files"].as_array().unwrap() {
        fs::remove_file(out.join(f["path"].as_str().unwrap())).unwrap();
    }
    m["status"] = "interrupted".into();
    fs::write(&m_path, serde_json::to_string(&m).unwrap()).unwrap();
    let o = gate(&out, &simple_rule(out.parent().unwrap()), &[]);
    assert_eq!(code(&o), 1, "{}", text(&o));
    assert!(
        text(&o).contains("status `interrupted`, 8 of 12 planned cases done"),
        "{}",
        text(&o)
    );
    assert!(
        text(&o).contains("4 planned cases have no row in `cases`"),
        "{}",
        text(&o)
    );
}

#[test]
fn failed_cases_fail_every_rule_without_a_budget() {
    let dir = scratch("gate-failed-cases");
    let spec = "[sweep]\nname = \"failures\"\nvehicle = \"builtin:shuttle-entry\"\nsampler = \"monte-carlo\"\nseed = 1\ncases = 16\n\
                [analysis]\nmodel = \"rigid\"\ndescribing_function = false\n\
                [[param]]\npath = \"flight.qbar_psf\"\nnormal = { mean = 4.0, sigma = 8.0 }\n";
    let out = sweep(&dir, "mc", spec, &[]);
    let m: Value =
        serde_json::from_str(&fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    let failed = m["cases_failed"].as_u64().unwrap();
    assert!(failed > 0 && failed < 16, "{failed}");
    let o = gate(&out, &simple_rule(&dir), &[]);
    assert_eq!(code(&o), 1, "{}", text(&o));
    assert!(
        text(&o).contains(&format!("{failed} failed cases, 0 allowed")),
        "{}",
        text(&o)
    );
    assert!(
        text(&o).contains("flight.qbar_psf"),
        "failed cases listed with their errors: {}",
        text(&o)
    );
    let budget = write_thresholds(
        &dir,
        "budget.toml",
        &format!("[[rule]]\nmetric = \"pm_deg\"\nconfigs = \"blended\"\nmin = -180\nallow_failed_cases = {failed}\n"),
    );
    let o = gate(&out, &budget, &[]);
    assert_eq!(code(&o), 0, "{}", text(&o));
}

fn first_part(out: &Path, table: &str) -> PathBuf {
    let m: Value =
        serde_json::from_str(&fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    let f = m["parts"][0]["files"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["table"] == table)
        .unwrap();
    out.join(f["path"].as_str().unwrap())
}

fn assert_unusable(out: &Path, needle: &str) {
    let dir = out.parent().unwrap();
    let junit = dir.join("error.xml");
    let o = gate(out, &simple_rule(dir), &["--junit", path_str(&junit)]);
    assert_eq!(code(&o), 2, "{}", text(&o));
    assert!(
        text(&o).contains(needle),
        "expected `{needle}` in:\n{}",
        text(&o)
    );
    let oracle = run_oracle(
        "gate_oracle.py",
        &json!({"dir": path_str(out), "junit": [path_str(&junit)]}),
    );
    let j = &oracle["junit"][0];
    assert_eq!(j["valid"], true, "{}", j["error"]);
    assert_eq!(
        (j["errors"].as_u64(), j["error_elements"].as_u64()),
        (Some(1), Some(1))
    );
}

#[test]
fn a_truncated_part_is_unusable_input() {
    let out = damaged("gate-truncated");
    let p = first_part(&out, "margins");
    let bytes = fs::read(&p).unwrap();
    fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    assert_unusable(&out, "truncated or replaced");
}

#[test]
fn a_corrupt_part_of_the_right_length_is_caught_by_its_hash() {
    let out = damaged("gate-corrupt");
    // eigenvalues: a table the rules do not read is checked too.
    let p = first_part(&out, "eigenvalues");
    let mut bytes = fs::read(&p).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    fs::write(&p, &bytes).unwrap();
    assert_unusable(&out, "SHA-256");
}

#[test]
fn an_unknown_schema_version_is_unusable_input() {
    let out = damaged("gate-schema");
    let m_path = out.join("manifest.json");
    let text = fs::read_to_string(&m_path)
        .unwrap()
        .replace("\"schema_version\": 2", "\"schema_version\": 99");
    fs::write(&m_path, text).unwrap();
    assert_unusable(&out, "schema version 2, found 99");
}

#[test]
fn a_part_no_manifest_lists_is_unusable_input() {
    let out = damaged("gate-extra");
    let p = first_part(&out, "cases");
    fs::copy(&p, out.join("cases/part-s0of1-b999999.parquet")).unwrap();
    assert_unusable(&out, "no manifest lists");
}

#[test]
fn a_missing_listed_part_and_a_directory_without_manifest_are_unusable_input() {
    let out = damaged("gate-missing-part");
    fs::remove_file(first_part(&out, "limit_cycles")).unwrap();
    assert_unusable(&out, "listed part cannot be read");
    let empty = scratch("gate-empty").join("results");
    fs::create_dir_all(&empty).unwrap();
    assert_unusable(&empty, "not a disperse results directory");
}

#[test]
fn metrics_not_computed_and_rows_absent_fail_closed() {
    let dir = scratch("gate-absent");
    let t = write_thresholds(
        &dir,
        "flex.toml",
        "[[rule]]\nmetric = \"flex_gm_db\"\nmin = 0\n",
    );
    let o = gate(dataset(), &t, &[]);
    assert_eq!(code(&o), 1, "{}", text(&o));
    assert!(
        text(&o).contains("`flex_gm_db` was not computed for 12 cases (a rigid-body analysis"),
        "{}",
        text(&o)
    );
    let no_df = sweep(
        &dir,
        "nodf",
        &SPEC.replace(
            "model = \"rigid\"",
            "model = \"rigid\"\ndescribing_function = false",
        ),
        &[],
    );
    let t = write_thresholds(
        &dir,
        "lc.toml",
        "[[rule]]\nmetric = \"predicted\"\nexpect = false\n",
    );
    let o = gate(&no_df, &t, &[]);
    assert_eq!(code(&o), 1, "{}", text(&o));
    assert!(
        text(&o).contains("no rows of `limit_cycles`"),
        "{}",
        text(&o)
    );
}

#[test]
fn bad_thresholds_files_are_errors_naming_line_and_key() {
    let dir = scratch("gate-bad-thresholds");
    for (body, needle) in [
        (
            "[[rule]]\nmetric = \"phase_margin\"\nmin = 30\n",
            "t.toml:2: rule[1].metric: unknown metric `phase_margin`",
        ),
        (
            "[[rule]]\nmetric = \"pm_deg\"\nloops = \"pitch_aeor\"\nmin = 30\n",
            "t.toml:3: rule[1].loops: `pitch_aeor` matches no loops",
        ),
        (
            "[[rule]]\nmetric = \"pm_deg\"\nconfigs = \"hybrid\"\nmin = 30\n",
            "t.toml:3: rule[1].configs: `hybrid` matches no configurations",
        ),
        (
            "[[rule]]\nmetric = \"pm_deg\"\nmin = \"30\"\n",
            "t.toml:3: rule[1].min",
        ),
        (
            "[[rule]\nmetric = \"pm_deg\"\n",
            "t.toml:1: TOML syntax error",
        ),
    ] {
        let t = write_thresholds(&dir, "t.toml", body);
        let o = gate(dataset(), &t, &[]);
        assert_eq!(code(&o), 2, "{}", text(&o));
        assert!(
            text(&o).contains(needle),
            "expected `{needle}` in:\n{}",
            text(&o)
        );
    }
}

/// Two runs that differ in their q̄ grid: whichever has the lower worst phase margin is the
/// regressed one against the other as baseline.
#[test]
fn a_regression_against_the_baseline_beyond_its_allowance_fails() {
    let dir = scratch("gate-regression");
    let other = sweep(
        &dir,
        "other",
        &SPEC.replace("values = [3.0, 4.0, 6.0]", "values = [2.0, 2.5, 3.0]"),
        &[],
    );
    let rule = |allow: f64| {
        format!("[gate]\nmax_regression = {allow}\n[[rule]]\nmetric = \"pm_deg\"\nconfigs = \"blended\"\nloops = \"roll_aero\"\nmin = 0\n")
    };
    let j = dir.join("r.json");
    gate(
        &other,
        &write_thresholds(&dir, "r.toml", &rule(0.0)),
        &["--baseline", path_str(dataset()), "--json", path_str(&j)],
    );
    let got: Value = serde_json::from_str(&fs::read_to_string(&j).unwrap()).unwrap();
    let r = &got["rules"][0];
    let (a, b) = (num(&r["value"]), num(&r["baseline"]));
    assert!(
        a != b && a.is_finite() && b.is_finite(),
        "the q̄ grids give different worst phase margins: {a} vs {b}"
    );
    let (worse, better): (&Path, &Path) = if a < b {
        (&other, dataset())
    } else {
        (dataset(), other.as_path())
    };
    let d = (a - b).abs();
    let o_worse = gate(
        worse,
        &write_thresholds(&dir, "r.toml", &rule(d / 2.0)),
        &["--baseline", path_str(better), "--json", path_str(&j)],
    );
    assert_eq!(code(&o_worse), 1, "{}", text(&o_worse));
    assert!(
        text(&o_worse).contains("regressed by"),
        "{}",
        text(&o_worse)
    );
    let got: Value = serde_json::from_str(&fs::read_to_string(&j).unwrap()).unwrap();
    assert!((num(&got["rules"][0]["regression"]) - d).abs() <= 1e-12 * d.max(1.0));
    let o = gate(
        worse,
        &write_thresholds(&dir, "r.toml", &rule(2.0 * d)),
        &["--baseline", path_str(better)],
    );
    assert_eq!(code(&o), 0, "{}", text(&o));
    // The other way round is an improvement; a run against itself regresses by nothing.
    let o = gate(
        better,
        &write_thresholds(&dir, "r.toml", &rule(0.0)),
        &["--baseline", path_str(worse)],
    );
    assert_eq!(code(&o), 0, "{}", text(&o));
    let o = gate(
        worse,
        &write_thresholds(&dir, "r.toml", &rule(0.0)),
        &["--baseline", path_str(worse)],
    );
    assert_eq!(code(&o), 0, "{}", text(&o));
}

#[test]
fn the_example_thresholds_parse_and_judge_the_dataset() {
    let examples = common::repo().join("examples/gates");
    let mut n = 0;
    for e in fs::read_dir(&examples).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            n += 1;
            let o = gate(dataset(), &p, &[]);
            // The rigid test dataset has no flex results: a flex rule fails closed (1), never 2.
            assert!(matches!(code(&o), 0 | 1), "{}: {}", p.display(), text(&o));
        }
    }
    assert!(n >= 2, "examples/gates holds example thresholds");
}
