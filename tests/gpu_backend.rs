//! The GPU backend end to end: the same Shuttle dispersion sweeps run with `--backend cpu`
//! and `--backend gpu` give the same margins (GM within 0.05 dB, PM within 0.1°, delay margins
//! within 0.1 %), the same closed-loop eigenvalues (to 1e-7 relative) and stability
//! verdicts, and identical limit-cycle verdicts; backend selection and its failures.
//!
//! On a machine without a GPU the GPU backend runs on Mesa's software Vulkan (lavapipe), which
//! `.ci/run` installs; without any Vulkan adapter with f64 shaders these tests fail and say so.

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use arrow_array::{Array, BooleanArray, Float64Array, RecordBatch, StringArray, UInt64Array};
use common::{disperse, path_str, scratch};
use disperse_reports::results::read_parquet;

/// 200 rigid-model cases with the describing-function check, over the aero and mass
/// parameters the rigid model uses.
const RIGID: &str = r#"
[sweep]
name = "gpu-equivalence-rigid"
vehicle = "builtin:shuttle-entry"
sampler = "lhs"
cases = 200
seed = 11

[analysis]
model = "rigid"

[[param]]
path = "flight.qbar_psf"
range = { from = 2.0, to = 12.0 }

[[param]]
path = "aero.cm_alpha_per_deg"
scale = { from = 0.5, to = 1.5 }

[[param]]
path = "aero.cn_beta_per_deg"
scale = { from = 0.6, to = 1.4 }

[[param]]
path = "aero.cl_beta_per_deg"
scale = { from = 0.6, to = 1.4 }
"#;

/// 12 full-model cases (flex modes, actuators, sensors, exact delays) with the check.
const FULL: &str = r#"
[sweep]
name = "gpu-equivalence-full"
vehicle = "builtin:shuttle-entry"
sampler = "lhs"
cases = 12
seed = 5

[[param]]
path = "flight.qbar_psf"
range = { from = 2.0, to = 10.0 }

[[param]]
path = "flex.frequency_scale"
range = { from = 0.8, to = 1.2 }

[[param]]
path = "sensors.gyro.delay_s"
range = { from = 0.0, to = 0.06 }
"#;

fn gpu_missing_help(stderr: &str) -> String {
    format!(
        "the GPU backend needs a Vulkan adapter with f64 shaders; without a GPU install Mesa's \
         software one (apt-get install mesa-vulkan-drivers libvulkan1). stderr:\n{stderr}"
    )
}

fn sweep(spec: &Path, out: &Path, backend: &str) -> String {
    let o = disperse(&[
        "sweep",
        path_str(spec),
        "--out",
        path_str(out),
        "--backend",
        backend,
        "--batch-size",
        "64",
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(
        o.status.success(),
        "sweep --backend {backend} failed: {}",
        if backend.starts_with("gpu") {
            gpu_missing_help(&stderr)
        } else {
            stderr.clone()
        }
    );
    stderr
}

fn batches(dir: &Path, table: &str) -> Vec<RecordBatch> {
    let mut files: Vec<_> = std::fs::read_dir(dir.join(table))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
        .iter()
        .flat_map(|f| read_parquet(f).unwrap())
        .collect()
}

fn f64s<'a>(b: &'a RecordBatch, name: &str) -> &'a Float64Array {
    b.column_by_name(name)
        .unwrap_or_else(|| panic!("column {name}"))
        .as_any()
        .downcast_ref()
        .unwrap()
}

fn strs<'a>(b: &'a RecordBatch, name: &str) -> &'a StringArray {
    b.column_by_name(name)
        .unwrap()
        .as_any()
        .downcast_ref()
        .unwrap()
}

fn bools<'a>(b: &'a RecordBatch, name: &str) -> &'a BooleanArray {
    b.column_by_name(name)
        .unwrap()
        .as_any()
        .downcast_ref()
        .unwrap()
}

fn ids(b: &RecordBatch) -> &UInt64Array {
    b.column(0).as_any().downcast_ref().unwrap()
}

type Key = (u64, String, String);

/// The float and flag columns of one row.
type Columns = (Vec<Option<f64>>, Vec<Option<bool>>);

/// Rows of `table` keyed by (case, config, loop), with the named float and bool columns.
fn keyed(dir: &Path, table: &str, floats: &[&str], flags: &[&str]) -> BTreeMap<Key, Columns> {
    let mut out = BTreeMap::new();
    for b in batches(dir, table) {
        for r in 0..b.num_rows() {
            let key = (
                ids(&b).value(r),
                strs(&b, "config").value(r).to_owned(),
                strs(&b, "loop").value(r).to_owned(),
            );
            let fs = floats
                .iter()
                .map(|c| {
                    let a = f64s(&b, c);
                    (!a.is_null(r)).then(|| a.value(r))
                })
                .collect();
            let bs = flags
                .iter()
                .map(|c| {
                    let a = bools(&b, c);
                    (!a.is_null(r)).then(|| a.value(r))
                })
                .collect();
            assert!(
                out.insert(key, (fs, bs)).is_none(),
                "{table}: duplicate row"
            );
        }
    }
    out
}

/// Largest |a − b| over paired values (equal infinities and equal nulls count as 0; a null
/// against a number, or a finite value against an infinite one, as infinity).
fn worst_abs(a: Option<f64>, b: Option<f64>) -> f64 {
    match (a, b) {
        (None, None) => 0.0,
        (Some(x), Some(y)) if x == y => 0.0,
        (Some(x), Some(y)) if x.is_finite() && y.is_finite() => (x - y).abs(),
        _ => f64::INFINITY,
    }
}

/// Compares two datasets of the same spec, one per backend; returns a line of statistics.
fn compare(cpu: &Path, gpu: &Path) -> String {
    const M: [&str; 5] = ["gm_low_db", "gm_high_db", "pm_deg", "dm_s", "flex_gm_db"];
    let a = keyed(cpu, "margins", &M, &[]);
    let b = keyed(gpu, "margins", &M, &[]);
    assert_eq!(a.len(), b.len());
    assert!(!a.is_empty());
    let mut worst = [0.0f64; 5];
    let mut equal = 0usize;
    for (k, (va, _)) in &a {
        let (vb, _) = b
            .get(k)
            .unwrap_or_else(|| panic!("{k:?} missing from the GPU run"));
        for (i, (x, y)) in va.iter().zip(vb).enumerate() {
            let d = worst_abs(*x, *y);
            // The delay margin is compared relative to its size.
            let d = if i == 3 {
                d / x.unwrap_or(1.0).abs().max(1e-12)
            } else {
                d
            };
            worst[i] = worst[i].max(d);
            equal += usize::from(x.map(f64::to_bits) == y.map(f64::to_bits));
        }
    }
    let limits = [0.05, 0.05, 0.1, 1e-3, 0.05];
    for i in 0..5 {
        assert!(
            worst[i] <= limits[i],
            "{}: GPU and CPU differ by {} (limit {})",
            M[i],
            worst[i],
            limits[i]
        );
    }
    // Limit cycles: the same verdicts; amplitudes and frequencies to 1e-6 relative.
    const LF: [&str; 2] = ["amplitude", "freq_rad_s"];
    let la = keyed(cpu, "limit_cycles", &LF, &["predicted"]);
    let lb = keyed(gpu, "limit_cycles", &LF, &["predicted"]);
    assert_eq!(la.len(), lb.len());
    let mut predicted = 0;
    for (k, (fa, ba)) in &la {
        let (fb, bb) = &lb[k];
        assert_eq!(
            ba, bb,
            "{k:?}: limit-cycle verdict differs between backends"
        );
        predicted += usize::from(ba[0] == Some(true));
        for (x, y) in fa.iter().zip(fb) {
            let d = worst_abs(*x, *y) / x.unwrap_or(1.0).abs().max(1e-12);
            assert!(d <= 1e-6, "{k:?}: limit cycle differs by {d:e} relative");
        }
    }
    // Eigenvalues: the GPU's kernel runs the CPU's balancing and QR, but reduces to
    // Hessenberg form one reflector at a time where the CPU uses faer's blocked reduction
    // above 32 states, and the device may contract a·b + c; both are backward stable, so the
    // eigenvalues agree to about n·ε·‖A‖ times their condition number. Seen on lavapipe: 2e-16
    // relative (rigid) and 5e-12 (full flex). Allowed: 1e-7 relative to max(1, |λ|), room for
    // a device that contracts every a·b + c and for the model's ill-conditioned eigenvalues
    // (its nearly defective rigid-body modes have an eigenvector basis of condition ~10⁶).
    // Each (case, configuration, neutral) set is paired greedily, nearest first; the counts
    // (a real eigenvalue turning into a pair) and every stability verdict must be equal.
    let eig = |dir: &Path| -> BTreeMap<(u64, String, bool), Vec<(f64, f64)>> {
        let mut sets: BTreeMap<_, Vec<_>> = BTreeMap::new();
        for b in batches(dir, "eigenvalues") {
            for r in 0..b.num_rows() {
                let key = (
                    ids(&b).value(r),
                    strs(&b, "config").value(r).to_owned(),
                    bools(&b, "neutral").value(r),
                );
                let z = (f64s(&b, "re").value(r), f64s(&b, "im").value(r));
                sets.entry(key).or_default().push(z);
            }
        }
        sets
    };
    let (ea, eb) = (eig(cpu), eig(gpu));
    assert_eq!(
        ea.keys().collect::<Vec<_>>(),
        eb.keys().collect::<Vec<_>>(),
        "eigenvalue sets"
    );
    let (mut eig_worst, mut eig_equal, mut eig_count) = (0.0f64, 0usize, 0usize);
    for (k, za) in &ea {
        let mut left = eb[k].clone();
        assert_eq!(za.len(), left.len(), "{k:?}: eigenvalue counts differ");
        for &(re, im) in za {
            let (j, d) = left
                .iter()
                .enumerate()
                .map(|(j, &(r2, i2))| (j, (re - r2).hypot(im - i2)))
                .min_by(|x, y| x.1.total_cmp(&y.1))
                .expect("one left");
            let rel = d / re.hypot(im).max(1.0);
            assert!(
                rel <= 1e-7,
                "{k:?}: eigenvalue {re} {im:+}j differs by {rel:e}"
            );
            eig_worst = eig_worst.max(rel);
            eig_equal += usize::from(d == 0.0);
            eig_count += 1;
            left.swap_remove(j);
        }
    }
    let stable = |dir: &Path| -> Vec<(u64, [Option<bool>; 3])> {
        batches(dir, "cases")
            .iter()
            .flat_map(|b| {
                (0..b.num_rows())
                    .map(|r| {
                        let v = |c: &str| {
                            let a = bools(b, &format!("{c}_stable"));
                            (!a.is_null(r)).then(|| a.value(r))
                        };
                        (
                            ids(b).value(r),
                            [v("aero_only"), v("rcs_only"), v("blended")],
                        )
                    })
                    .collect::<Vec<_>>()
            })
            .collect()
    };
    assert_eq!(
        stable(cpu),
        stable(gpu),
        "stability verdicts differ between backends"
    );
    format!(
        "{} loop rows: worst |ΔGM low| {:.1e} dB, |ΔGM high| {:.1e} dB, |ΔPM| {:.1e}°, ΔDM {:.1e} relative, |Δflex GM| {:.1e} dB; {} of {} values bit-identical; {} limit-cycle rows ({} predicted) with identical verdicts; {} eigenvalues ({} bit-identical), worst {:.1e} relative, identical stability verdicts",
        a.len(),
        worst[0],
        worst[1],
        worst[2],
        worst[3],
        worst[4],
        equal,
        5 * a.len(),
        la.len(),
        predicted,
        eig_count,
        eig_equal,
        eig_worst
    )
}

fn manifest_backend(dir: &Path) -> serde_json::Value {
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap();
    m["backend"].clone()
}

/// Runs `spec_text` on the CPU and with `backend` (`gpu` or `gpu-f32`) and compares.
fn run_pair(name: &str, spec_text: &str, backend: &str) {
    let dir = scratch(name);
    let spec = dir.join("spec.toml");
    std::fs::write(&spec, spec_text).unwrap();
    let (cpu, gpu) = (dir.join("cpu"), dir.join("gpu"));
    sweep(&spec, &cpu, "cpu");
    let stderr = sweep(&spec, &gpu, backend);
    assert!(
        stderr.contains("backend: gpu ("),
        "the GPU run names its adapter: {stderr}"
    );
    let stats = compare(&cpu, &gpu);
    eprintln!("{name}: {stats}");
    assert_eq!(manifest_backend(&cpu)["name"], "cpu");
    let b = manifest_backend(&gpu);
    assert_eq!(b["name"], "gpu");
    let shaders = if backend == "gpu-f32" {
        "f32 shaders"
    } else {
        "f64 shaders"
    };
    assert!(
        b["adapter"].as_str().is_some_and(|a| a.contains(shaders)),
        "the manifest records the adapter and its precision: {b}"
    );
}

#[test]
fn rigid_sweep_on_the_gpu_matches_the_cpu() {
    run_pair("gpu-rigid", RIGID, "gpu");
}

#[test]
fn full_sweep_on_the_gpu_matches_the_cpu() {
    run_pair("gpu-full", FULL, "gpu");
}

/// The f32 kernels (on any adapter; the eigenvalues, the loci scan and the scan's columns of
/// L on the CPU) give margins within the same 0.05 dB and 0.1° on the full flex model, and
/// the same limit-cycle and stability verdicts.
#[test]
fn full_sweep_in_f32_on_the_gpu_matches_the_cpu() {
    run_pair("gpu-full-f32", FULL, "gpu-f32");
}

#[test]
fn analyze_on_the_gpu_matches_the_cpu() {
    let run = |backend: &str| -> serde_json::Value {
        let o = disperse(&["analyze", "--json", "--backend", backend]);
        assert!(
            o.status.success(),
            "analyze --backend {backend}: {}",
            gpu_missing_help(&String::from_utf8_lossy(&o.stderr))
        );
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let (c, g) = (run("cpu"), run("gpu"));
    let (lc, lg) = (
        c["margins"].as_array().unwrap(),
        g["margins"].as_array().unwrap(),
    );
    assert_eq!(lc.len(), 14);
    assert_eq!(lc.len(), lg.len());
    for (a, b) in lc.iter().zip(lg) {
        assert_eq!(a["config"], b["config"]);
        assert_eq!(a["loop"], b["loop"]);
        for (key, tol) in [("pm_deg", 0.1), ("gm_high_db", 0.05), ("flex_gm_db", 0.05)] {
            let (x, y) = (a[key].as_f64(), b[key].as_f64());
            assert!(
                worst_abs(x, y) <= tol,
                "{} {} {key}: cpu {x:?}, gpu {y:?}",
                a["config"],
                a["loop"]
            );
        }
    }
    let verdicts = |v: &serde_json::Value| -> Vec<(String, bool)> {
        v["limit_cycles"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                (
                    format!("{} {}", r["config"], r["loop"]),
                    r["predicted"].as_bool().unwrap(),
                )
            })
            .collect()
    };
    assert_eq!(verdicts(&c), verdicts(&g));
}

#[test]
fn backend_selection_without_an_adapter() {
    // A Vulkan loader pointed at no driver finds no adapter.
    let run = |backend: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_disperse"))
            .args(["analyze", "--no-df", "--json", "--backend", backend])
            .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
            .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
            .output()
            .unwrap()
    };
    let gpu = run("gpu");
    assert_eq!(
        gpu.status.code(),
        Some(2),
        "--backend gpu without an adapter exits 2"
    );
    let err = String::from_utf8_lossy(&gpu.stderr);
    assert!(err.contains("no usable GPU adapter"), "{err}");
    assert!(gpu.stdout.is_empty());
    // auto falls back to the CPU, in one line saying so, and still analyses.
    let auto = run("auto");
    assert!(auto.status.success());
    let err = String::from_utf8_lossy(&auto.stderr);
    let lines: Vec<&str> = err.lines().filter(|l| l.contains("backend:")).collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(lines[0].contains("backend: cpu ("), "{err}");
    let v: serde_json::Value = serde_json::from_slice(&auto.stdout).unwrap();
    assert_eq!(v["margins"].as_array().unwrap().len(), 14);
    // A software adapter is not taken by auto.
    let auto = disperse(&["analyze", "--no-df", "--json", "--backend", "auto"]);
    let err = String::from_utf8_lossy(&auto.stderr);
    if err.contains("Cpu") || err.contains("software") {
        assert!(
            err.contains("backend: cpu ("),
            "auto must not pick a software adapter: {err}"
        );
    }
    // An unknown backend is a usage error.
    let bad = disperse(&["analyze", "--backend", "tpu"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown backend `tpu`"));
}

#[test]
fn bench_measures_the_cpu_and_the_gpu_path_in_one_run() {
    let o = disperse(&[
        "bench",
        "--cases",
        "6",
        "--model",
        "both",
        "--no-df",
        "--backend",
        "gpu",
        "--json",
    ]);
    assert!(
        o.status.success(),
        "bench: {}",
        gpu_missing_help(&String::from_utf8_lossy(&o.stderr))
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = v["sweeps"].as_array().unwrap();
    let kinds: Vec<(String, String)> = rows
        .iter()
        .map(|r| {
            (
                r["model"].as_str().unwrap().to_owned(),
                r["backend"].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    let want = [
        ("rigid", "cpu"),
        ("rigid", "gpu"),
        ("full", "cpu"),
        ("full", "gpu"),
    ];
    assert_eq!(
        kinds,
        want.map(|(m, b)| (m.to_owned(), b.to_owned())).to_vec()
    );
    for r in rows {
        assert_eq!(r["cases"], 6, "{r}");
        assert_eq!(r["failed"], 0, "{r}");
        assert!(r["cases_per_s"].as_f64().unwrap() > 0.0);
        if r["backend"] == "gpu" {
            let g = &r["gpu"];
            // Every base grid point of every case went through the GPU (the rigid model's
            // base grid has about 80 points; its refinement is evaluated on the CPU).
            assert!(g["tasks"].as_u64().unwrap() >= 6 * 75, "{g}");
            assert!(g["dispatches"].as_u64().unwrap() >= 1);
            for k in ["pack_s", "upload_s", "kernels_s", "download_s"] {
                assert!(g[k].as_f64().unwrap() >= 0.0, "{k}: {g}");
            }
            assert!(r["speedup_over_cpu"].as_f64().unwrap().is_finite());
        }
    }
}
