//! The bad-input corpus (`tests/bad-inputs/`, written by its `generate.py`): every vehicle file,
//! sweep spec and gate thresholds file there is refused with exit 2, no panic, and the
//! message of `expected.txt` — which names the file and, for anything tied to a line, the line
//! and the key. `DISPERSE_BLESS=1` rewrites `expected.txt` from the current messages (review
//! the diff).

mod common;

use std::fs;
use std::path::Path;

use common::{disperse, path_str, repo, scratch};

/// The command that reads a file of this kind; vehicle files go through `analyze`, which also
/// designs the controller (so an unstabilisable vehicle is caught too).
fn run(kind: &str, file: &Path, out: &Path) -> std::process::Output {
    let f = path_str(file);
    match kind {
        "vehicle" => disperse(&["analyze", "--vehicle", f, "--rigid", "--no-df"]),
        "sweep" => disperse(&["sweep", f, "--out", path_str(out)]),
        "gate" => disperse(&["gate", path_str(&out.join("no-results")), "--thresholds", f]),
        other => panic!("unknown kind {other}"),
    }
}

#[test]
fn every_bad_input_is_refused_with_its_located_message() {
    let dir = repo().join("tests/bad-inputs");
    let scratch = scratch("bad-inputs");
    let mut names: Vec<String> = fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".toml"))
        .collect();
    names.sort();
    let mut got = String::new();
    let mut counts = [0usize; 3];
    for name in &names {
        let kind = ["vehicle", "sweep", "gate"]
            .into_iter()
            .position(|k| name.starts_with(&format!("{k}-")))
            .unwrap_or_else(|| {
                panic!("{name}: the name must start with vehicle-, sweep- or gate-")
            });
        counts[kind] += 1;
        let kind = ["vehicle", "sweep", "gate"][kind];
        let out = scratch.join(name.trim_end_matches(".toml"));
        let o = run(kind, &dir.join(name), &out);
        let stderr =
            String::from_utf8_lossy(&o.stderr).replace(&format!("{}/", path_str(&dir)), "");
        assert!(!stderr.contains("panicked"), "{name}: panic\n{stderr}");
        assert_eq!(
            o.status.code(),
            Some(2),
            "{name}: exit {:?}\n{stderr}",
            o.status.code()
        );
        let first = stderr.lines().next().unwrap_or("").trim();
        assert!(
            first.starts_with(&format!("disperse: error: {name}")),
            "{name}: the message names the file: {first}"
        );
        if kind == "sweep" {
            assert!(
                !out.exists(),
                "{name}: nothing written before the spec is accepted"
            );
        }
        got.push_str(&format!("{first}\n"));
    }
    assert!(
        counts.iter().sum::<usize>() >= 60 && counts.iter().all(|&c| c >= 15),
        "{counts:?}"
    );
    let expected_path = dir.join("expected.txt");
    if std::env::var_os("DISPERSE_BLESS").is_some() {
        fs::write(&expected_path, &got).unwrap();
    }
    let expected = fs::read_to_string(&expected_path)
        .expect("tests/bad-inputs/expected.txt (DISPERSE_BLESS=1 writes it)");
    for (e, g) in expected.lines().zip(got.lines()) {
        assert_eq!(g, e, "message changed (DISPERSE_BLESS=1 to accept)");
    }
    assert_eq!(
        expected.lines().count(),
        got.lines().count(),
        "files added or removed (DISPERSE_BLESS=1)"
    );
}
