//! `disperse report`: the numbers of its tables equal DuckDB's answers on the same Parquet
//! files; the page loads in headless Chromium with no console error, no exception and no
//! request beyond itself, and renders to a non-trivial screenshot; incomplete datasets are
//! flagged; a directory that is not a results directory is refused with exit code 2.

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::{disperse, path_str, run_oracle, scratch, sweep_into_scratch};
use serde_json::{json, Value};

/// Rigid body with the describing-function check (so `limit_cycles` has predictions), in
/// three batches; the untruncated normal on Iyy draws a negative moment of inertia for some
/// cases, which fail, so the page has failures to show.
const SPEC: &str = r#"
[sweep]
name = "test-report"
vehicle = "builtin:shuttle-entry"
sampler = "lhs"
seed = 3
cases = 12

[analysis]
model = "rigid"

[[param]]
path = "flight.qbar_psf"
range = { from = 2.0, to = 10.0 }

[[param]]
path = "aero.cn_beta_per_deg"
scale = { from = 0.8, to = 1.2 }

[[param]]
path = "mass.iyy_slug_ft2"
normal = { mean = 7.3e6, sigma = 5.5e6 }
"#;

struct Made {
    dataset: PathBuf,
    html: PathBuf,
    dir: PathBuf,
}

/// The sweep and its report, made once for the tests of this file.
fn made() -> &'static Made {
    static MADE: OnceLock<Made> = OnceLock::new();
    MADE.get_or_init(|| {
        let (dir, dataset) = sweep_into_scratch("report-cli", SPEC, 5);
        let html = dir.join("report.html");
        let rep = disperse(&[
            "report",
            path_str(&dataset),
            "--out",
            path_str(&html),
            "--threads",
            "2",
        ]);
        let stderr = String::from_utf8_lossy(&rep.stderr);
        assert!(rep.status.success(), "{stderr}");
        assert!(stderr.contains("wrote"), "{stderr}");
        Made { dataset, html, dir }
    })
}

#[test]
fn table_numbers_equal_duckdb_on_the_same_files() {
    let m = made();
    let seen = run_oracle(
        "report_numbers.py",
        &json!({"dir": path_str(&m.dataset), "html": path_str(&m.html)}),
    );
    for k in ["mismatches", "missing", "unexpected", "duplicates"] {
        assert_eq!(seen[k], json!([]), "{k}: {seen:#}");
    }
    // 14 loops × 14 cells, 8 limit-cycle rows × 8, 3 configurations × 11, worst cases, …
    assert!(seen["checked"].as_u64().unwrap() > 300, "{seen}");
    let html = std::fs::read_to_string(&m.html).unwrap();
    // The failures are on the page, at the top.
    let failed = html
        .split(r#"data-k="cases.failed" data-v=""#)
        .nth(1)
        .and_then(|s| s.split('"').next())
        .and_then(|s| s.parse::<u64>().ok())
        .unwrap();
    assert!(failed > 0, "the spec's normal Iyy makes some cases fail");
    let problems = html.find(r#"id="problems""#).expect("a problems box");
    assert!(problems < html.find(r#"id="dataset""#).unwrap());
}

#[test]
fn page_is_self_contained_and_small() {
    let html = std::fs::read_to_string(&made().html).unwrap();
    assert!(html.starts_with("<!DOCTYPE html>"));
    assert!(!html.contains("<script"), "no JavaScript");
    for (i, _) in html.match_indices("http") {
        let rest = &html[i..];
        assert!(
            rest.starts_with("http://www.w3.org/2000/svg"),
            "only the SVG namespace may name a URL: {}",
            &rest[..rest.len().min(80)]
        );
    }
    assert!(!html.contains("NaN"), "no NaN in the markup");
    for section in ["histograms", "heatmaps", "eigen", "nichols"] {
        assert!(html.contains(&format!(r#"id="{section}""#)), "{section}");
    }
    // 14 Nichols charts (every loop of every configuration); the roll, pitch and yaw RCS
    // loops of rcs_only and blended have the −1/N(a) locus in their legend (the jet logic
    // never fires on a pure Nz demand, so nz_rcs has none).
    assert_eq!(html.matches("data-nichols=").count(), 14);
    assert_eq!(html.matches("−1/N(a, ").count(), 6);
    assert!(html.len() < 2_000_000, "{} bytes", html.len());
}

/// Chromium, or `None` (with a note) when it is missing outside CI; in CI a missing
/// browser fails the test.
fn chromium() -> Option<String> {
    let found = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|p| p.join("chromium"))
            .find(|p| p.is_file())
    });
    match found {
        Some(p) => Some(p.display().to_string()),
        None if std::env::var_os("CI").is_some() => {
            panic!("chromium is not installed but CI is set: install Debian `chromium` (apt-get install -y chromium); .ci/run does")
        }
        None => {
            eprintln!("SKIPPED: chromium is not installed (apt-get install -y chromium); with CI set this test fails");
            None
        }
    }
}

fn load_in_chromium(browser: &str, html: &Path, png: &Path) -> Value {
    run_oracle(
        "chromium_page.py",
        &json!({"html": path_str(html), "png": path_str(png), "chromium": browser, "width": 1400}),
    )
}

#[test]
fn page_loads_in_headless_chromium_without_console_errors() {
    let Some(browser) = chromium() else {
        return;
    };
    let m = made();
    let png = m.dir.join("report.png");
    let seen = load_in_chromium(&browser, &m.html, &png);
    for k in ["console_errors", "exceptions", "log_errors", "requests"] {
        assert_eq!(seen[k], json!([]), "{k}: {seen:#}");
    }
    assert_eq!(seen["title"], "disperse report: test-report");
    let shot = &seen["png"];
    assert_eq!(shot["width"], 1400);
    assert!(shot["height"].as_u64().unwrap() > 3000, "{shot}");
    assert!(shot["bytes"].as_u64().unwrap() > 100_000, "{shot}");
    // A blank page filters to nearly all zero bytes (measured: 0.0005 for a heading and
    // one rectangle); text, tables and charts do not.
    assert!(shot["nonzero_fraction"].as_f64().unwrap() > 0.01, "{shot}");
    assert_eq!(
        std::fs::metadata(&png).unwrap().len(),
        shot["bytes"].as_u64().unwrap()
    );
}

#[test]
fn chromium_check_catches_a_broken_page() {
    let Some(browser) = chromium() else {
        return;
    };
    let dir = scratch("report-cli-broken-page");
    let page = dir.join("broken.html");
    std::fs::write(
        &page,
        r#"<!DOCTYPE html><html><head><title>broken</title></head><body><p>x</p>
<img src="missing.png"><script>console.error("deliberate console error"); throw new Error("deliberate exception");</script></body></html>"#,
    )
    .unwrap();
    let seen = load_in_chromium(&browser, &page, &dir.join("broken.png"));
    assert!(
        seen["console_errors"][0]
            .as_str()
            .unwrap()
            .contains("deliberate console error"),
        "{seen}"
    );
    assert!(
        seen["exceptions"][0]
            .as_str()
            .unwrap()
            .contains("deliberate exception"),
        "{seen}"
    );
    assert!(
        seen["log_errors"][0]
            .as_str()
            .unwrap()
            .contains("missing.png"),
        "{seen}"
    );
    assert!(
        seen["requests"][0]
            .as_str()
            .unwrap()
            .ends_with("missing.png"),
        "{seen}"
    );
}

#[test]
fn a_missing_shard_is_shown_as_a_gap() {
    let dir = scratch("report-cli-shard");
    let spec = dir.join("spec.toml");
    std::fs::write(&spec, SPEC.replace("cases = 12", "cases = 4")).unwrap();
    let out = dir.join("results");
    let run = disperse(&[
        "sweep",
        path_str(&spec),
        "--out",
        path_str(&out),
        "--shard",
        "0/2",
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let html = dir.join("report.html");
    let rep = disperse(&[
        "report",
        path_str(&out),
        "--out",
        path_str(&html),
        "--no-nichols",
    ]);
    let stderr = String::from_utf8_lossy(&rep.stderr);
    assert!(rep.status.success(), "{stderr}");
    assert!(stderr.contains("shard 1 of 2"), "{stderr}");
    let page = std::fs::read_to_string(&html).unwrap();
    let problems = page
        .split(r#"id="problems""#)
        .nth(1)
        .expect("a problems box");
    assert!(
        problems.contains("2 of 4 cases without results"),
        "{problems}"
    );
    assert!(problems.contains(r#"<li class="gap">shard 1 of 2: no manifest"#));
}

#[test]
fn not_a_results_directory_exits_2_naming_it() {
    let dir = scratch("report-cli-bad");
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let file = dir.join("file.txt");
    std::fs::write(&file, "x").unwrap();
    for (input, says) in [
        (dir.join("absent"), "cannot read"),
        (empty.clone(), "not a disperse results directory"),
        (file.clone(), "not a directory"),
    ] {
        let out = dir.join("r.html");
        let r = disperse(&["report", path_str(&input), "--out", path_str(&out)]);
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{stderr}");
        assert!(
            stderr.contains(path_str(&input)) && stderr.contains(says),
            "{stderr}"
        );
        assert!(!out.exists());
    }
}
