//! `disperse sweep` end to end: shards equal one run row for row, a run killed at any moment
//! (SIGKILL, SIGINT) and resumed equals an uninterrupted one, nothing is duplicated, bad
//! input and foreign directories are refused before any work.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use arrow_array::{
    Array, BooleanArray, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array,
};
use common::{disperse, path_str, scratch};
use disperse_reports::results::{read_parquet, TABLES};

/// A rigid-body Latin hypercube: fast enough to run many times in a test.
const SPEC: &str = r#"
[sweep]
name = "test-rigid"
vehicle = "builtin:shuttle-entry"
sampler = "lhs"
seed = 7
cases = 45

[analysis]
model = "rigid"
describing_function = false

[[param]]
path = "flight.qbar_psf"
range = { from = 2.0, to = 10.0 }

[[param]]
path = "aero.cn_beta_per_deg"
scale = { from = 0.8, to = 1.2 }

[[param]]
path = "aero.cl_beta_per_deg"
uniform = { from = -0.0022, to = -0.0014 }
"#;

fn write_spec(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.to_str().unwrap().to_owned()
}

fn cell(b: &RecordBatch, col: usize, row: usize) -> String {
    let c = b.column(col);
    if c.is_null(row) {
        return "null".into();
    }
    let any = c.as_any();
    if let Some(a) = any.downcast_ref::<Float64Array>() {
        // Bit for bit.
        format!("{:016x}", a.value(row).to_bits())
    } else if let Some(a) = any.downcast_ref::<UInt64Array>() {
        a.value(row).to_string()
    } else if let Some(a) = any.downcast_ref::<UInt32Array>() {
        a.value(row).to_string()
    } else if let Some(a) = any.downcast_ref::<StringArray>() {
        format!("{:?}", a.value(row))
    } else if let Some(a) = any.downcast_ref::<BooleanArray>() {
        a.value(row).to_string()
    } else {
        panic!("unexpected column type {:?}", c.data_type())
    }
}

/// Every row of every table under `dir` (all part files, listed or not), as text, in file
/// order; rows of a case keep their order, cases are ordered by case id.
fn dataset(dir: &Path) -> BTreeMap<String, Vec<(u64, String)>> {
    let mut out = BTreeMap::new();
    for table in TABLES {
        let mut rows = Vec::new();
        let mut files: Vec<_> = std::fs::read_dir(dir.join(table))
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        files.sort();
        for f in files {
            let name = f.file_name().unwrap().to_str().unwrap().to_owned();
            assert!(
                name.ends_with(".parquet"),
                "{table}: stray file {name} in a finished dataset"
            );
            for b in read_parquet(&f).unwrap() {
                let id = b.column(0).as_any().downcast_ref::<UInt64Array>().unwrap();
                for r in 0..b.num_rows() {
                    let line: Vec<String> = (0..b.num_columns()).map(|c| cell(&b, c, r)).collect();
                    rows.push((id.value(r), line.join(",")));
                }
            }
        }
        // Stable: the rows of one case stay in their written order.
        rows.sort_by_key(|r| r.0);
        out.insert(table.to_owned(), rows);
    }
    out
}

fn case_ids(d: &BTreeMap<String, Vec<(u64, String)>>) -> Vec<u64> {
    d["cases"].iter().map(|r| r.0).collect()
}

fn manifest(dir: &Path, name: &str) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join(name)).unwrap()).unwrap()
}

fn sweep_ok(args: &[&str]) {
    let out = disperse(args);
    assert!(
        out.status.success(),
        "disperse {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn shards_run_as_separate_processes_equal_one_run_row_for_row() {
    let dir = scratch("sweep-shards");
    let spec = write_spec(&dir, "spec.toml", SPEC);
    let one = dir.join("one");
    sweep_ok(&["sweep", &spec, "--out", path_str(&one), "--batch-size", "8"]);
    let sharded = dir.join("sharded");
    let children: Vec<_> = (0..3)
        .map(|i| {
            Command::new(env!("CARGO_BIN_EXE_disperse"))
                .args([
                    "sweep",
                    &spec,
                    "--out",
                    path_str(&sharded),
                    "--batch-size",
                    "4",
                ])
                .args(["--shard", &format!("{i}/3"), "--threads", "1"])
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for c in children {
        let out = c.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // The Slurm array script, run as its three tasks would be.
    let slurm = dir.join("slurm");
    for i in 0..3 {
        let out = Command::new("bash")
            .arg(common::repo().join("deploy/slurm-sweep.sh"))
            .args([&spec, path_str(&slurm)])
            .env("DISPERSE", env!("CARGO_BIN_EXE_disperse"))
            .env("SLURM_ARRAY_TASK_COUNT", "3")
            .env("SLURM_ARRAY_TASK_ID", i.to_string())
            .env("SLURM_CPUS_PER_TASK", "1")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let (a, b) = (dataset(&one), dataset(&sharded));
    assert_eq!(
        dataset(&slurm),
        b,
        "the Slurm tasks wrote the same dataset as the shards"
    );
    assert_eq!(case_ids(&a), (0..45).collect::<Vec<u64>>());
    for table in TABLES {
        assert!(
            !a[table].is_empty() || table == "limit_cycles",
            "{table} is empty"
        );
        assert_eq!(
            a[table], b[table],
            "table {table} differs between one run and 3 shards"
        );
    }
    for i in 0..3 {
        let m = manifest(&sharded, &format!("manifest-shard-{i}-of-3.json"));
        assert_eq!(m["status"], "complete");
        assert_eq!(m["cases_done"], 15);
        assert_eq!(m["cases_total"], 45);
    }
    let m = manifest(&one, "manifest.json");
    assert_eq!(m["status"], "complete");
    assert_eq!(m["cases_done"], 45);
    // The manifest's part list is the dataset: every file listed, with its size and hash.
    let mut listed = 0;
    for p in m["parts"].as_array().unwrap() {
        for f in p["files"].as_array().unwrap() {
            let path = one.join(f["path"].as_str().unwrap());
            let (bytes, sha) = disperse_reports::results::hash_file(&path).unwrap();
            assert_eq!(bytes, f["bytes"].as_u64().unwrap());
            assert_eq!(sha, f["sha256"].as_str().unwrap());
            listed += 1;
        }
    }
    assert_eq!(
        listed,
        6 * TABLES.len(),
        "45 cases in batches of 8 are 6 parts per table"
    );
}

/// A rigid sweep's default batch (1,024 cases) is analysed and encoded in chunks of 256: a
/// 600-case run in one batch of three chunks (256, 256, 88) writes the rows of a run in
/// batches of 100 (one chunk each), row for row, in one part per table.
#[test]
fn a_batch_of_several_chunks_equals_small_batches_row_for_row() {
    let dir = scratch("sweep-chunks");
    let spec = write_spec(
        &dir,
        "spec.toml",
        &SPEC.replace("cases = 45", "cases = 600"),
    );
    let (whole, small) = (dir.join("whole"), dir.join("small"));
    sweep_ok(&["sweep", &spec, "--out", path_str(&whole), "--json"]);
    sweep_ok(&[
        "sweep",
        &spec,
        "--out",
        path_str(&small),
        "--batch-size",
        "100",
        "--threads",
        "1",
        "--json",
    ]);
    let m = manifest(&whole, "manifest.json");
    assert_eq!(m["batch_size"], 1024, "the rigid model's default batch");
    assert_eq!(m["parts"].as_array().unwrap().len(), 1);
    let part = &m["parts"][0];
    assert_eq!(
        (&part["cases"], &part["first_case"], &part["last_case"]),
        (&600.into(), &0.into(), &599.into())
    );
    assert_eq!(
        manifest(&small, "manifest.json")["parts"]
            .as_array()
            .unwrap()
            .len(),
        6
    );
    let (a, b) = (dataset(&whole), dataset(&small));
    assert_eq!(case_ids(&a), (0..600).collect::<Vec<u64>>());
    for table in TABLES {
        assert_eq!(a[table], b[table], "{table}: rows differ");
    }
    assert_eq!(a["margins"].len(), 600 * 14);
}

/// A sweep of `spec` into `out` in batches of 5 (resuming if asked), output discarded.
fn spawn_sweep(spec: &str, out: &Path, resume: bool) -> std::process::Child {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_disperse"));
    cmd.args(["sweep", spec, "--out", path_str(out), "--batch-size", "5"]);
    if resume {
        cmd.arg("--resume");
    }
    cmd.stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

/// Starts a sweep, lets it run for `after` from the moment it catches SIGTERM, then sends
/// `signal`; returns the exit status.
fn run_and_signal(
    spec: &str,
    out: &Path,
    resume: bool,
    after: Duration,
    signal: i32,
) -> Option<i32> {
    let mut child = spawn_sweep(spec, out, resume);
    wait_for_stop_handler(&mut child);
    std::thread::sleep(after);
    unsafe { libc::kill(child.id() as i32, signal) };
    child.wait().unwrap().code()
}

/// Waits until the child catches SIGTERM (`SigCgt` of `/proc/PID/status`), or has exited. A
/// signal before the process installs its handler, a few ms into its start, ends it by the
/// default action, before it has read its spec: a loaded machine can take longer than the
/// shortest delays of the kill test to get there, so the delays count from here.
fn wait_for_stop_handler(child: &mut std::process::Child) {
    let status = format!("/proc/{}/status", child.id());
    let t0 = std::time::Instant::now();
    loop {
        let caught = std::fs::read_to_string(&status).ok().and_then(|s| {
            let mask = s.lines().find_map(|l| l.strip_prefix("SigCgt:"))?;
            u64::from_str_radix(mask.trim(), 16).ok()
        });
        if caught.is_some_and(|m| m & (1 << (libc::SIGTERM - 1)) != 0)
            || child.try_wait().unwrap().is_some()
        {
            return;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "no stop handler");
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Starts a sweep in batches of 5 and SIGKILLs it once `done` cases are committed (at once
/// for 0); returns the exit status, `Some(0)` when it finished first.
fn run_and_kill_at(spec: &str, out: &Path, resume: bool, done: u64) -> Option<i32> {
    let mut child = spawn_sweep(spec, out, resume);
    let t0 = std::time::Instant::now();
    while manifest_done(out) < done {
        if let Some(status) = child.try_wait().unwrap() {
            return status.code();
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "no progress");
        std::thread::sleep(Duration::from_millis(1));
    }
    unsafe { libc::kill(child.id() as i32, libc::SIGKILL) };
    child.wait().unwrap().code()
}

#[test]
fn killed_and_resumed_runs_equal_an_uninterrupted_run() {
    let dir = scratch("sweep-resume");
    let spec = write_spec(&dir, "spec.toml", SPEC);
    let reference = dir.join("reference");
    sweep_ok(&[
        "sweep",
        &spec,
        "--out",
        path_str(&reference),
        "--batch-size",
        "5",
    ]);
    let expected = dataset(&reference);

    let out = dir.join("killed");
    // Kill points from before the first batch to late in the run, set by the cases committed
    // rather than by the clock, so a faster build or machine still gets killed mid-run; each
    // resume goes on from whatever the previous kill left.
    let mut kills = 0;
    for (i, target) in [0u64, 10, 20, 30, 40].iter().enumerate() {
        let code = run_and_kill_at(&spec, &out, i > 0, *target);
        if code == Some(0) {
            break; // finished before the kill
        }
        kills += 1;
    }
    assert!(
        kills >= 2,
        "the sweep finished before it could be killed twice"
    );
    sweep_ok(&["sweep", &spec, "--out", path_str(&out), "--resume"]);
    let m = manifest(&out, "manifest.json");
    assert_eq!(m["status"], "complete");
    assert_eq!(m["cases_done"], 45);
    assert!(m["timings"]["sessions"].as_u64().unwrap() >= 3);
    let got = dataset(&out);
    assert_eq!(
        case_ids(&got),
        (0..45).collect::<Vec<u64>>(),
        "no case lost or duplicated"
    );
    for table in TABLES {
        assert_eq!(
            got[table], expected[table],
            "table {table} differs after kills and resumes"
        );
    }
    // Resuming a complete run computes nothing and changes nothing.
    sweep_ok(&["sweep", &spec, "--out", path_str(&out), "--resume"]);
    assert_eq!(dataset(&out), expected);
}

#[test]
fn ctrl_c_stops_after_the_batches_in_flight_and_resumes() {
    let dir = scratch("sweep-sigint");
    let spec = write_spec(
        &dir,
        "spec.toml",
        &SPEC.replace("cases = 45", "cases = 400"),
    );
    let out = dir.join("out");
    let child = Command::new(env!("CARGO_BIN_EXE_disperse"))
        .args([
            "sweep",
            &spec,
            "--out",
            path_str(&out),
            "--batch-size",
            "10",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until some batches are written, then interrupt.
    let t0 = std::time::Instant::now();
    while manifest_done(&out) < 20 {
        assert!(t0.elapsed() < Duration::from_secs(120), "no progress");
        std::thread::sleep(Duration::from_millis(20));
    }
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let status = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&status.stderr);
    assert_eq!(status.status.code(), Some(130), "{err}");
    assert!(err.contains("--resume"), "{err}");
    let m = manifest(&out, "manifest.json");
    assert_eq!(m["status"], "interrupted");
    let done = m["cases_done"].as_u64().unwrap();
    assert!(
        (20..400).contains(&done) && done % 10 == 0,
        "{done} cases done"
    );
    sweep_ok(&["sweep", &spec, "--out", path_str(&out), "--resume"]);
    let m = manifest(&out, "manifest.json");
    assert_eq!(m["status"], "complete");
    assert_eq!(case_ids(&dataset(&out)), (0..400).collect::<Vec<u64>>());
}

#[test]
fn a_case_outside_the_physical_domain_fails_alone_and_the_sweep_goes_on() {
    let dir = scratch("sweep-failures");
    let text = r#"
[sweep]
name = "failures"
vehicle = "builtin:shuttle-entry"
sampler = "monte-carlo"
seed = 1
cases = 24

[analysis]
model = "rigid"
describing_function = false

[[param]]
path = "flight.qbar_psf"
normal = { mean = 4.0, sigma = 8.0 }
"#;
    let spec = write_spec(&dir, "spec.toml", text);
    let out = dir.join("out");
    let run = disperse(&["sweep", &spec, "--out", path_str(&out), "--json"]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let d = dataset(&out);
    let failed: Vec<&(u64, String)> = d["cases"]
        .iter()
        .filter(|r| r.1.contains("\"failed\""))
        .collect();
    // About 31 % of N(4, 8) is ≤ 0.
    assert!(
        !failed.is_empty() && failed.len() < 24,
        "{} failed",
        failed.len()
    );
    assert_eq!(summary["failed"], failed.len());
    assert_eq!(
        manifest(&out, "manifest.json")["cases_failed"],
        failed.len()
    );
    for f in &failed {
        assert!(
            f.1.contains("flight.qbar_psf = -") && f.1.contains("is not > 0"),
            "{}",
            f.1
        );
        assert!(
            !d["margins"].iter().any(|m| m.0 == f.0),
            "a failed case has margin rows"
        );
    }
    let ok = 24 - failed.len();
    assert_eq!(d["margins"].len(), ok * 14);
}

fn stderr_of(args: &[&str]) -> (Option<i32>, String) {
    let out = disperse(args);
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn foreign_and_existing_directories_are_refused() {
    let dir = scratch("sweep-refuse");
    let spec = write_spec(&dir, "spec.toml", SPEC);
    let out = dir.join("out");
    sweep_ok(&["sweep", &spec, "--out", path_str(&out)]);
    let before = dataset(&out);

    let (code, err) = stderr_of(&["sweep", &spec, "--out", path_str(&out)]);
    assert_eq!(code, Some(2));
    assert!(err.contains("pass --resume"), "{err}");

    let other = write_spec(&dir, "other.toml", &SPEC.replace("seed = 7", "seed = 8"));
    let (code, err) = stderr_of(&["sweep", &other, "--out", path_str(&out), "--resume"]);
    assert_eq!(code, Some(2));
    assert!(
        err.contains("different sweep") && err.contains("spec"),
        "{err}"
    );

    // A run started before the sampler contracts were versioned (its manifest has no
    // `sampler_version`: version 1, whose Latin hypercube drew other cases) is not resumed.
    let path = out.join("manifest.json");
    let written = std::fs::read(&path).unwrap();
    let mut m = manifest(&out, "manifest.json");
    assert_eq!(m["sampler_version"], 2);
    m.as_object_mut().unwrap().remove("sampler_version");
    std::fs::write(&path, serde_json::to_vec_pretty(&m).unwrap()).unwrap();
    let (code, err) = stderr_of(&["sweep", &spec, "--out", path_str(&out), "--resume"]);
    assert_eq!(code, Some(2));
    assert!(
        err.contains("different sweep") && err.contains("sampler version"),
        "{err}"
    );
    std::fs::write(&path, written).unwrap();

    let (code, err) = stderr_of(&["sweep", &spec, "--out", path_str(&out), "--shard", "1/2"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("same shard count"), "{err}");
    assert_eq!(dataset(&out), before, "a refused run changed the dataset");
}

#[test]
fn bad_specs_name_file_line_and_key_before_any_work() {
    let dir = scratch("sweep-bad");
    let cases = [
        (
            SPEC.replace("flight.qbar_psf", "flight.qbar_pfs"),
            "param[1].path",
            "did you mean `flight.qbar_psf`",
        ),
        (
            SPEC.replace("cases = 45", "cases = 0"),
            "sweep.cases",
            "at least 1",
        ),
        (
            SPEC.replace("model = \"rigid\"", "model = \"rigd\""),
            "analysis.model",
            "did you mean `rigid`",
        ),
        (
            SPEC.replace("from = 2.0, to = 10.0", "from = 10.0, to = 2.0"),
            "param[1].range",
            "",
        ),
        (
            SPEC.replace("seed = 7", "seed = \"seven\""),
            "sweep.seed",
            "",
        ),
    ];
    for (i, (text, key, hint)) in cases.iter().enumerate() {
        let spec = write_spec(&dir, &format!("bad{i}.toml"), text);
        let out = dir.join(format!("out{i}"));
        let (code, err) = stderr_of(&["sweep", &spec, "--out", path_str(&out)]);
        assert_eq!(code, Some(2), "{err}");
        assert!(
            err.contains(&format!("bad{i}.toml:")),
            "no file:line in {err}"
        );
        assert!(err.contains(key), "no key {key} in {err}");
        assert!(err.contains(hint), "no hint {hint} in {err}");
        assert!(
            !out.exists(),
            "the output directory was created for a bad spec"
        );
    }
}

/// Two processes for the same shard (a duplicated pod, a sweep started twice): the second is
/// refused while the first holds the lock and the first completes alone; the lock of a killed
/// run is taken over by the resume.
#[test]
fn a_second_writer_of_the_same_shard_is_refused_and_a_dead_ones_lock_is_taken_over() {
    let dir = scratch("sweep-lock");
    // With the describing-function check the first run lasts seconds, long enough for the
    // second to find it running.
    let slow = write_spec(
        &dir,
        "slow.toml",
        &SPEC.replace("describing_function = false", "describing_function = true"),
    );
    let out = dir.join("out");
    let first = Command::new(env!("CARGO_BIN_EXE_disperse"))
        .args(["sweep", &slow, "--out", path_str(&out), "--batch-size", "5"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Wait for the lock file to name its holder.
    let lock = out.join(".sweep-lock");
    let t0 = std::time::Instant::now();
    while !std::fs::read_to_string(&lock).is_ok_and(|s| s.contains(&format!("pid {}", first.id())))
    {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the first run never took its lock"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let (code, err) = stderr_of(&["sweep", &slow, "--out", path_str(&out), "--resume"]);
    let mut first = first;
    let first_code = first.wait().unwrap().code();
    assert_eq!(first_code, Some(0));
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains(&format!("is being written by pid {}", first.id())),
        "{err}"
    );
    assert_eq!(manifest(&out, "manifest.json")["cases_done"], 45);
    assert_eq!(
        std::fs::read_to_string(&lock).unwrap(),
        "",
        "a finished run leaves its lock empty"
    );
    // Killed while holding the lock: the next run takes it over and says so.
    let killed = dir.join("killed");
    let code = run_and_kill_at(&slow, &killed, false, 5);
    assert_eq!(code, None, "killed by the signal");
    let (code, err) = stderr_of(&["sweep", &slow, "--out", path_str(&killed), "--resume"]);
    assert_eq!(code, Some(0), "{err}");
    assert!(
        err.contains("took over the lock of a run that ended without releasing it (pid"),
        "{err}"
    );
}

/// A listed part damaged after the run (same length, one byte changed) is found by its
/// SHA-256 on resume, recomputed and rewritten with the original content.
#[test]
fn resume_recomputes_a_part_whose_hash_does_not_match() {
    let dir = scratch("sweep-bad-part");
    let spec = write_spec(&dir, "spec.toml", SPEC);
    let out = dir.join("out");
    sweep_ok(&["sweep", &spec, "--out", path_str(&out), "--batch-size", "5"]);
    let expected = dataset(&out);
    let m = manifest(&out, "manifest.json");
    let part = out.join(m["parts"][2]["files"][1]["path"].as_str().unwrap());
    let original = std::fs::read(&part).unwrap();
    let mut bytes = original.clone();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x10;
    std::fs::write(&part, &bytes).unwrap();
    sweep_ok(&["sweep", &spec, "--out", path_str(&out), "--resume"]);
    assert_eq!(
        std::fs::read(&part).unwrap(),
        original,
        "the part is rewritten bit for bit"
    );
    assert_eq!(dataset(&out), expected);
    assert_eq!(manifest(&out, "manifest.json")["cases_done"], 45);
}

/// Twenty seeded kill moments for each of SIGKILL and SIGTERM, from process start (vehicle
/// and controller set-up) through part writes and manifest updates: each run resumes what the
/// last one left; the finished dataset equals an uninterrupted run, every case once.
#[test]
fn twenty_seeded_kills_of_each_signal_lose_and_duplicate_nothing() {
    let dir = scratch("sweep-seeded-kills");
    let spec = write_spec(&dir, "spec.toml", &SPEC.replace("cases = 45", "cases = 90"));
    let reference = dir.join("reference");
    sweep_ok(&[
        "sweep",
        &spec,
        "--out",
        path_str(&reference),
        "--batch-size",
        "5",
    ]);
    let expected = dataset(&reference);
    // A fixed linear congruential sequence: the same kill moments on every run of the test.
    let mut state: u64 = 0x5eed;
    let mut next_ms = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        10 + (state >> 33) % 900
    };
    for signal in [libc::SIGKILL, libc::SIGTERM] {
        let out = dir.join(format!("killed-{signal}"));
        let mut interrupted = 0;
        let mut started_fresh = true;
        while interrupted < 20 {
            let code = run_and_signal(
                &spec,
                &out,
                !started_fresh,
                Duration::from_millis(next_ms()),
                signal,
            );
            started_fresh = false;
            match code {
                // Finished before the signal: start over so that the next kill lands in a run.
                Some(0) => {
                    assert_eq!(dataset(&out), expected);
                    std::fs::remove_dir_all(&out).unwrap();
                    started_fresh = true;
                }
                None if signal == libc::SIGKILL => interrupted += 1,
                // SIGTERM: the batch in flight is finished, the manifest says so, exit 130.
                Some(130) if signal == libc::SIGTERM => {
                    interrupted += 1;
                    assert_eq!(manifest(&out, "manifest.json")["status"], "interrupted");
                }
                other => panic!("signal {signal}: unexpected exit {other:?}"),
            }
        }
        if out.exists() {
            sweep_ok(&["sweep", &spec, "--out", path_str(&out), "--resume"]);
        } else {
            sweep_ok(&["sweep", &spec, "--out", path_str(&out), "--batch-size", "5"]);
        }
        let got = dataset(&out);
        assert_eq!(
            case_ids(&got),
            (0..90).collect::<Vec<u64>>(),
            "signal {signal}: every case once"
        );
        assert_eq!(
            got, expected,
            "signal {signal}: identical to the uninterrupted run"
        );
    }
}

/// The output directory removed while the sweep writes to it: the sweep stops with an error
/// naming the directory instead of writing on into a re-created one and listing lost parts.
#[test]
fn an_output_directory_removed_mid_run_stops_the_sweep_with_a_clear_error() {
    let dir = scratch("sweep-dir-removed");
    let spec = write_spec(
        &dir,
        "spec.toml",
        &SPEC.replace("describing_function = false", "describing_function = true"),
    );
    let out = dir.join("out");
    let child = Command::new(env!("CARGO_BIN_EXE_disperse"))
        .args(["sweep", &spec, "--out", path_str(&out), "--batch-size", "5"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while manifest_done(&out) < 5 {
        assert!(t0.elapsed() < Duration::from_secs(60), "no progress");
        std::thread::sleep(Duration::from_millis(10));
    }
    // Moved away, then removed once the sweep has stopped: a plain `remove_dir_all` races with
    // the writer creating files in the directory it empties (ENOTEMPTY). To the sweep both look
    // the same: no directory with the identity it started with at its path.
    let gone = dir.join("out-removed");
    std::fs::rename(&out, &gone).unwrap();
    let o = child.wait_with_output().unwrap();
    std::fs::remove_dir_all(&gone).unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("was removed or replaced while the sweep was writing to it"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

/// Cases committed so far: those the manifest lists and those of the part records written
/// since (`manifest.parts/`; the manifest takes them in only every few batches).
fn manifest_done(out: &Path) -> u64 {
    let json = |path: &Path| {
        std::fs::read(path)
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
    };
    let listed = json(&out.join("manifest.json"))
        .and_then(|m| m["cases_done"].as_u64())
        .unwrap_or(0);
    let recorded: u64 = std::fs::read_dir(out.join("manifest.parts"))
        .into_iter()
        .flatten()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".json"))
        .filter_map(|e| json(&e.path()))
        .filter_map(|p| p["cases"].as_u64())
        .sum();
    listed + recorded
}

/// SIGKILL at exact file operations (`DISPERSE_STORAGE_FAULT=sigkill:OP:N`, a test hook of the
/// CLI): just before every rename (a part, a record or a manifest complete under its temporary
/// name) and just after it, before the directory is synced and before the batch's record lists
/// the part. Each killed run is resumed; the dataset equals an uninterrupted run.
#[test]
fn sigkill_before_and_after_every_rename_loses_and_duplicates_nothing() {
    let dir = scratch("sweep-targeted-kills");
    let spec = write_spec(&dir, "spec.toml", &SPEC.replace("cases = 45", "cases = 10"));
    let reference = dir.join("reference");
    sweep_ok(&[
        "sweep",
        &spec,
        "--out",
        path_str(&reference),
        "--batch-size",
        "5",
    ]);
    let expected = dataset(&reference);
    // 2 batches: the first manifest, 5 parts and a record per batch, the final manifest.
    let renames = 1 + 2 * 6 + 1;
    let mut killed = 0;
    for op in ["rename", "sync-dir"] {
        for k in 0..renames {
            let out = dir.join(format!("{op}-{k}"));
            let o = Command::new(env!("CARGO_BIN_EXE_disperse"))
                .args(["sweep", &spec, "--out", path_str(&out), "--batch-size", "5"])
                .env("DISPERSE_STORAGE_FAULT", format!("sigkill:{op}:{k}"))
                .output()
                .unwrap();
            use std::os::unix::process::ExitStatusExt;
            assert_eq!(
                o.status.signal(),
                Some(libc::SIGKILL),
                "{op} {k}: {:?} {}",
                o.status,
                String::from_utf8_lossy(&o.stderr)
            );
            killed += 1;
            sweep_ok(&["sweep", &spec, "--out", path_str(&out), "--resume"]);
            assert_eq!(dataset(&out), expected, "killed at {op} {k}");
        }
    }
    // One past the last rename: the hook never fires and the run completes.
    let out = dir.join("past-the-end");
    let o = Command::new(env!("CARGO_BIN_EXE_disperse"))
        .args(["sweep", &spec, "--out", path_str(&out), "--batch-size", "5"])
        .env(
            "DISPERSE_STORAGE_FAULT",
            format!("sigkill:rename:{renames}"),
        )
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(dataset(&out), expected);
    assert_eq!(killed, 28);
}
