//! Replays the committed fuzz corpora (`fuzz/corpus/TARGET/`) and crash reproducers
//! (`fuzz/artifacts/TARGET/`, where there are any) through the same entry points as the
//! cargo-fuzz targets (`fuzz/fuzz_targets/`), on stable: every input must come back without a
//! panic. A missing or empty corpus directory fails the test, so it cannot pass vacuously.
//!
//! A panic is caught and named; an abort (a stack overflow, running out of memory) ends the
//! test binary instead: rerun with `FUZZ_CORPUS_TRACE=1 cargo test --test fuzz_corpus --
//! --nocapture` to see the file it was reading.

use std::fs;
use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};

/// The entry point of a fuzz target: the raw bytes of one input.
type Entry = fn(&[u8]);

/// Every fuzz target and its entry point.
const TARGETS: &[(&str, Entry)] = &[
    ("vehicle", disperse_engine::fuzz::vehicle),
    ("sweep", disperse_sweeps::fuzz::sweep),
    ("gate", disperse_reports::fuzz::gate),
    ("manifest", disperse_reports::fuzz::manifest),
    ("tf", disperse_engine::fuzz::tf),
];

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz")
}

/// The files of `dir`, sorted; `None` when it does not exist.
fn files(dir: &Path) -> Option<Vec<PathBuf>> {
    let entries = fs::read_dir(dir).ok()?;
    let mut out: Vec<PathBuf> = entries
        .map(|e| e.expect("reading a corpus directory").path())
        .filter(|p| p.is_file())
        .collect();
    out.sort();
    Some(out)
}

/// Feeds each file to `entry` under `catch_unwind`; returns `path: panic message` per panic.
fn replay(entry: Entry, inputs: &[PathBuf]) -> Vec<String> {
    let trace = std::env::var_os("FUZZ_CORPUS_TRACE").is_some();
    let mut panics = Vec::new();
    for path in inputs {
        let data = fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        if trace {
            eprintln!("replaying {}", path.display());
        }
        if let Err(payload) = panic::catch_unwind(AssertUnwindSafe(|| entry(&data))) {
            let message = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "(a panic without a message)".to_owned());
            panics.push(format!("{}: {message}", path.display()));
        }
    }
    panics
}

#[test]
fn every_corpus_directory_belongs_to_a_target() {
    let corpus = fuzz_dir().join("corpus");
    let entries = fs::read_dir(&corpus).unwrap_or_else(|e| panic!("{}: {e}", corpus.display()));
    for e in entries {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(
            TARGETS.iter().any(|(t, _)| *t == name),
            "fuzz/corpus/{name} has no entry in this test's TARGETS"
        );
    }
}

#[test]
fn every_corpus_and_artifact_input_runs_without_a_panic() {
    let mut panics = Vec::new();
    let mut counts = Vec::new();
    for (target, entry) in TARGETS {
        let corpus = fuzz_dir().join("corpus").join(target);
        let inputs = files(&corpus)
            .unwrap_or_else(|| panic!("{}: no such corpus directory", corpus.display()));
        assert!(
            !inputs.is_empty(),
            "{}: the corpus is empty",
            corpus.display()
        );
        let artifacts = files(&fuzz_dir().join("artifacts").join(target)).unwrap_or_default();
        counts.push(format!(
            "{target}: {} corpus, {} artifacts",
            inputs.len(),
            artifacts.len()
        ));
        panics.extend(replay(*entry, &inputs));
        panics.extend(replay(*entry, &artifacts));
    }
    eprintln!("replayed {}", counts.join("; "));
    assert!(
        panics.is_empty(),
        "{} input(s) panicked:\n{}",
        panics.len(),
        panics.join("\n")
    );
}
