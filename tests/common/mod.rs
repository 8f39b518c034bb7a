//! Helpers for end-to-end tests: running the `disperse` binary and Python oracles.
//! The interpreter is `$DISPERSE_PYTHON` (set by `.ci/run`) or `python3`; an oracle that cannot
//! run fails the test.
#![allow(dead_code)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

pub fn disperse(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_disperse"))
        .args(args)
        .output()
        .expect("run disperse")
}

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh scratch directory under the target directory (kept for inspection on failure).
pub fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Writes `spec` into a fresh scratch directory `name` and sweeps it into `name/results` in
/// batches of `batch_size` (so the tables have several parts); panics with the sweep's
/// stderr if it fails. Returns (scratch directory, results directory).
pub fn sweep_into_scratch(name: &str, spec: &str, batch_size: u64) -> (PathBuf, PathBuf) {
    let dir = scratch(name);
    let spec_path = dir.join("spec.toml");
    std::fs::write(&spec_path, spec).unwrap();
    let out = dir.join("results");
    let run = disperse(&[
        "sweep",
        path_str(&spec_path),
        "--out",
        path_str(&out),
        "--batch-size",
        &batch_size.to_string(),
    ]);
    assert!(
        run.status.success(),
        "sweep of {name}: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    (dir, out)
}

pub fn run_oracle(script: &str, input: &serde_json::Value) -> serde_json::Value {
    let python = std::env::var("DISPERSE_PYTHON").unwrap_or_else(|_| "python3".into());
    let path: PathBuf = repo().join("tests/oracles").join(script);
    let mut child = Command::new(&python)
        .arg(&path)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start the oracle interpreter {python}: {e}"));
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "oracle {script} failed (is DISPERSE_PYTHON an environment with numpy/scipy/control?):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("oracle printed invalid JSON")
}

pub fn path_str(p: &Path) -> &str {
    p.to_str().unwrap()
}
