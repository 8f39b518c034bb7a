//! Shared plumbing for tests that check the engine against an independent Python oracle
//! (scipy / python-control). The interpreter is `$DISPERSE_PYTHON` (set by `.ci/run` to a
//! virtual environment holding the oracles' packages) or `python3`. A missing interpreter or
//! package fails the test: an oracle that cannot run is not a pass.
#![allow(dead_code)]

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};

/// Path of a script under the repository's `tests/oracles/`.
pub fn oracle_script(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/oracles")
        .join(name)
}

/// Runs `tests/oracles/<script>` with `input` on stdin and parses its stdout as JSON.
pub fn run_oracle(script: &str, input: &serde_json::Value) -> serde_json::Value {
    let python = std::env::var("DISPERSE_PYTHON").unwrap_or_else(|_| "python3".into());
    let mut child = Command::new(&python)
        .arg(oracle_script(script))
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
        "oracle {script} failed (is DISPERSE_PYTHON set to an environment with numpy/scipy/control?):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("oracle printed invalid JSON")
}

/// Row-major nested JSON array of a faer matrix.
pub fn mat_json(m: faer::MatRef<'_, f64>) -> serde_json::Value {
    (0..m.nrows())
        .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect::<Vec<_>>())
        .collect::<Vec<_>>()
        .into()
}

/// Parses a row-major nested JSON array into a faer matrix.
pub fn json_mat(v: &serde_json::Value) -> faer::Mat<f64> {
    let rows = v.as_array().expect("matrix rows");
    let n = rows.len();
    let m = if n == 0 {
        0
    } else {
        rows[0].as_array().unwrap().len()
    };
    faer::Mat::from_fn(n, m, |i, j| rows[i][j].as_f64().unwrap())
}
