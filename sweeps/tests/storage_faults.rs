//! Storage faults injected under a running sweep (`disperse_reports::storage::FaultyDisk`): at
//! every file operation of a small sweep in turn, an I/O error, a full disk or a power loss.
//! Each run must end in an error that says what failed, keep intact everything its manifest
//! calls committed, and `--resume` on the real disk must then produce the dataset of an
//! uninterrupted run, part for part (same files, same SHA-256).

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use disperse_reports::manifest::{self, Manifest};
use disperse_reports::results::hash_file;
use disperse_reports::storage::{Fault, FaultyDisk, Op, Storage, Trigger};
use disperse_sweeps::{run, RunError, RunOptions, Shard, Silent, Sweep};

/// 4 rigid cases without the DF check, in 2 batches of 2: every kind of write (parts of each
/// table, the manifest before, between and after the batches) happens, and a run is cheap.
const SPEC: &str = r#"[sweep]
name = "faults"
vehicle = "builtin:shuttle-entry"
sampler = "grid"

[analysis]
model = "rigid"
describing_function = false

[[param]]
path = "flight.qbar_psf"
values = [3.0, 4.0, 5.0, 6.0]
"#;

fn sweep() -> Sweep {
    Sweep::load("faults.toml", SPEC).unwrap()
}

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("storage-faults")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn run_on(
    sweep: &Sweep,
    out: &Path,
    storage: Arc<dyn Storage>,
    resume: bool,
) -> Result<Manifest, RunError> {
    let opts = RunOptions {
        out: out.to_owned(),
        shard: Shard::ALL,
        resume,
        batch_size: 2,
        threads: Some(1),
        gpu: None,
        storage,
    };
    run(sweep, &opts, &AtomicBool::new(false), &Silent).map(|r| r.manifest)
}

/// (path, SHA-256, rows) of every listed part, sorted.
fn listing(m: &Manifest) -> Vec<(String, String, u64)> {
    let mut v: Vec<_> = m
        .parts
        .iter()
        .flat_map(|p| &p.files)
        .map(|f| (f.path.clone(), f.sha256.clone(), f.rows))
        .collect();
    v.sort();
    v
}

/// What survives on disk is consistent: the manifest, if one is readable, lists only parts
/// whose files are there with their recorded length and hash (no manifest at all is also a
/// consistent state: nothing was committed).
fn committed_parts_intact(out: &Path, what: &str) -> usize {
    let path = out.join("manifest.json");
    if !path.exists() {
        return 0;
    }
    let m = manifest::read(&path)
        .unwrap_or_else(|e| panic!("{what}: the manifest left behind is unreadable: {e}"));
    for f in m.parts.iter().flat_map(|p| &p.files) {
        let (bytes, sha) = hash_file(&out.join(&f.path))
            .unwrap_or_else(|e| panic!("{what}: committed part {} is gone: {e}", f.path));
        assert_eq!(
            (bytes, sha.as_str()),
            (f.bytes, f.sha256.as_str()),
            "{what}: committed part {} damaged",
            f.path
        );
    }
    m.parts.len()
}

/// No temporary file is left once a run has completed.
fn no_temporaries(out: &Path) {
    for table in [
        "",
        "cases",
        "margins",
        "crossovers",
        "limit_cycles",
        "eigenvalues",
    ] {
        let Ok(entries) = std::fs::read_dir(out.join(table)) else {
            continue;
        };
        for e in entries {
            let name = e.unwrap().file_name().to_string_lossy().into_owned();
            assert!(!name.contains(".tmp-"), "{table}/{name} left behind");
        }
    }
}

fn operations(sweep: &Sweep, tag: &str) -> u64 {
    let counter = Arc::new(FaultyDisk::counting());
    run_on(
        sweep,
        &scratch(&format!("{tag}-count")),
        counter.clone(),
        false,
    )
    .unwrap();
    let (by_kind, total) = counter.counts();
    for op in [Op::Create, Op::Write, Op::Sync, Op::Rename, Op::SyncDir] {
        assert!(
            by_kind.get(&op).copied().unwrap_or(0) > 0,
            "{op:?} never happens"
        );
    }
    total
}

fn reference(sweep: &Sweep, tag: &str) -> Vec<(String, String, u64)> {
    let m = run_on(
        sweep,
        &scratch(&format!("{tag}-reference")),
        Arc::new(disperse_reports::storage::Disk),
        false,
    )
    .unwrap();
    assert_eq!(m.cases_done, 4);
    listing(&m)
}

fn survive(
    sweep: &Sweep,
    want: &[(String, String, u64)],
    name: &str,
    trigger: Trigger,
    seed: u64,
) -> usize {
    let out = scratch(name);
    let disk = Arc::new(FaultyDisk::new(trigger, seed));
    let err = match run_on(sweep, &out, disk.clone(), false) {
        Ok(_) => panic!("{name}: the run succeeded despite {trigger:?}"),
        Err(e) => e.to_string(),
    };
    assert!(disk.triggered(), "{name}");
    // The error says what failed, with the file.
    let expected = match trigger.fault {
        Fault::Fail(std::io::ErrorKind::StorageFull) => "No space left on device",
        Fault::Fail(std::io::ErrorKind::ReadOnlyFilesystem) => "Read-only file system",
        Fault::Fail(_) => "input/output error",
        Fault::PowerLoss => "simulated power loss",
        Fault::Call(_) => "fault hook",
    };
    assert!(err.contains(expected), "{name}: {err}");
    assert!(
        err.contains(out.to_str().unwrap()),
        "{name}: the error names no file: {err}"
    );
    let kept = committed_parts_intact(&out, name);
    let m = run_on(sweep, &out, Arc::new(disperse_reports::storage::Disk), true)
        .unwrap_or_else(|e| panic!("{name}: resume failed: {e}"));
    assert_eq!(m.status, "complete", "{name}");
    assert_eq!(m.cases_done, 4, "{name}");
    assert_eq!(listing(&m), want, "{name}: resumed dataset differs");
    no_temporaries(&out);
    kept
}

/// An I/O error at every operation in turn, and a full disk at every write and every fsync
/// (where a full disk shows on file systems that allocate late).
#[test]
fn an_error_at_any_operation_ends_the_run_and_resume_completes_it() {
    let sweep = sweep();
    let want = reference(&sweep, "errors");
    let total = operations(&sweep, "errors");
    let mut survived = 0;
    for i in 0..total {
        let t = Trigger {
            op: None,
            nth: i,
            fault: Fault::Fail(std::io::ErrorKind::Other),
        };
        survive(&sweep, &want, &format!("eio-{i}"), t, i);
        survived += 1;
    }
    for (op, count) in [(Op::Write, 0), (Op::Sync, 0)] {
        let n = {
            let c = Arc::new(FaultyDisk::counting());
            run_on(&sweep, &scratch("errors-count-kind"), c.clone(), false).unwrap();
            c.counts().0[&op]
        };
        for k in count..n {
            let t = Trigger {
                op: Some(op),
                nth: k,
                fault: Fault::Fail(std::io::ErrorKind::StorageFull),
            };
            survive(&sweep, &want, &format!("full-{op:?}-{k}"), t, k);
            survived += 1;
        }
    }
    eprintln!("{total} operations per run; {survived} injected errors survived");
}

/// A power loss at every operation in turn: unsynced data garbled or cut, undurable renames
/// undone. What the surviving manifest lists is intact, and a resume completes the run.
#[test]
fn a_power_loss_at_any_operation_loses_nothing_committed() {
    let sweep = sweep();
    let want = reference(&sweep, "power");
    let total = operations(&sweep, "power");
    let mut kept_any = 0;
    for i in 0..total {
        let t = Trigger {
            op: None,
            nth: i,
            fault: Fault::PowerLoss,
        };
        if survive(&sweep, &want, &format!("power-{i}"), t, i) > 0 {
            kept_any += 1;
        }
    }
    // Losses late in the run find batches already committed (and keep them).
    assert!(kept_any > 0);
    eprintln!("{total} power-loss points survived; {kept_any} of them with committed batches kept");
}

/// A read-only output directory: the first file cannot be created; the error says so and
/// names it.
#[test]
fn a_read_only_directory_is_a_clear_error() {
    let sweep = sweep();
    let out = scratch("read-only");
    let t = Trigger {
        op: Some(Op::Create),
        nth: 0,
        fault: Fault::Fail(std::io::ErrorKind::ReadOnlyFilesystem),
    };
    let err = run_on(&sweep, &out, Arc::new(FaultyDisk::new(t, 0)), false)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("Read-only file system") && err.contains("manifest.json"),
        "{err}"
    );
}

/// Resume is idempotent and never overwrites: a part file already in place but not yet listed
/// (the run stopped after its rename) is kept as it is when its content is what the batch
/// gives, and is an error when it is not; a listed part that is damaged is recomputed, and a
/// recomputation that does not give the hash the manifest recorded is an error.
#[test]
fn resume_keeps_identical_parts_and_refuses_to_overwrite_different_ones() {
    use std::os::unix::fs::MetadataExt;
    let sweep = sweep();
    let want = reference(&sweep, "idempotent");
    // Stop at the directory sync after the first part's rename: the part is in place, unlisted.
    let out = scratch("idempotent-kept");
    let first_part_sync = Trigger {
        op: Some(Op::SyncDir),
        nth: 1,
        fault: Fault::Fail(std::io::ErrorKind::Other),
    };
    run_on(
        &sweep,
        &out,
        Arc::new(FaultyDisk::new(first_part_sync, 0)),
        false,
    )
    .unwrap_err();
    let listed: Vec<String> = manifest::read(&out.join("manifest.json"))
        .unwrap()
        .parts
        .iter()
        .flat_map(|p| p.files.iter().map(|f| f.path.clone()))
        .collect();
    let cases_part = out.join("cases/part-s0of1-b000000.parquet");
    assert!(cases_part.exists() && listed.is_empty(), "{listed:?}");
    let inode = std::fs::metadata(&cases_part).unwrap().ino();
    let m = run_on(
        &sweep,
        &out,
        Arc::new(disperse_reports::storage::Disk),
        true,
    )
    .unwrap();
    assert_eq!(listing(&m), want);
    assert_eq!(
        std::fs::metadata(&cases_part).unwrap().ino(),
        inode,
        "the identical part was rewritten"
    );

    // The same unlisted part with other content: refused, left as it is.
    let out = scratch("idempotent-refused");
    run_on(
        &sweep,
        &out,
        Arc::new(FaultyDisk::new(first_part_sync, 0)),
        false,
    )
    .unwrap_err();
    let cases_part = out.join("cases/part-s0of1-b000000.parquet");
    let mut other = std::fs::read(&cases_part).unwrap();
    let mid = other.len() / 2;
    other[mid] ^= 1;
    std::fs::write(&cases_part, &other).unwrap();
    let err = run_on(
        &sweep,
        &out,
        Arc::new(disperse_reports::storage::Disk),
        true,
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("refusing to overwrite") && err.contains("cases/part-s0of1-b000000"),
        "{err}"
    );
    assert_eq!(std::fs::read(&cases_part).unwrap(), other);

    // A listed part damaged, and its recorded hash not what the batch gives: an error.
    let out = scratch("idempotent-record");
    run_on(
        &sweep,
        &out,
        Arc::new(disperse_reports::storage::Disk),
        false,
    )
    .unwrap();
    let mpath = out.join("manifest.json");
    let text = std::fs::read_to_string(&mpath).unwrap();
    let sha = &want.iter().find(|w| w.0.starts_with("margins/")).unwrap().1;
    std::fs::write(&mpath, text.replacen(sha.as_str(), &"0".repeat(64), 1)).unwrap();
    let err = run_on(
        &sweep,
        &out,
        Arc::new(disperse_reports::storage::Disk),
        true,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("but the manifest recorded 0000"), "{err}");
}

/// 20 one-case batches: the manifest is rewritten at the start, when the part records reach
/// 8 (after batches 8 and 16: an eighth of what it lists, at least 8) and at the end, 4 times
/// where a rewrite per batch would make 22; a power loss at operations spread over the run
/// (mid-run rewrites and record removals included) keeps what was committed, and a resume
/// completes the dataset of an uninterrupted run.
#[test]
fn the_manifest_takes_in_part_records_a_few_times_per_run() {
    let values: Vec<String> = (0..20)
        .map(|i| format!("{:.1}", 2.0 + 0.4 * i as f64))
        .collect();
    let spec = SPEC.replace("[3.0, 4.0, 5.0, 6.0]", &format!("[{}]", values.join(", ")));
    let sweep = Sweep::load("records.toml", &spec).unwrap();
    let run_with = |out: &Path, storage: Arc<dyn Storage>, resume: bool| {
        let opts = RunOptions {
            out: out.to_owned(),
            shard: Shard::ALL,
            resume,
            batch_size: 1,
            threads: Some(1),
            gpu: None,
            storage,
        };
        run(&sweep, &opts, &AtomicBool::new(false), &Silent).map(|r| r.manifest)
    };
    let reference = run_with(
        &scratch("records-reference"),
        Arc::new(disperse_reports::storage::Disk),
        false,
    )
    .unwrap();
    assert_eq!(reference.cases_done, 20);
    let want = listing(&reference);

    let counter = Arc::new(FaultyDisk::counting());
    let out = scratch("records-count");
    run_with(&out, counter.clone(), false).unwrap();
    assert!(!manifest::records_dir(&out.join("manifest.json")).exists());
    let (by_kind, total) = counter.counts();
    // Every batch renames its five parts and its record into place; the rest are manifests.
    let manifest_writes = by_kind[&Op::Rename] - 20 * 6;
    assert_eq!(manifest_writes, 4);

    let mut kept_any = 0;
    for i in (0..total).step_by(11) {
        let name = format!("records-power-{i}");
        let out = scratch(&name);
        let t = Trigger {
            op: None,
            nth: i,
            fault: Fault::PowerLoss,
        };
        let disk = Arc::new(FaultyDisk::new(t, i));
        assert!(run_with(&out, disk.clone(), false).is_err(), "{name}");
        if committed_parts_intact(&out, &name) > 0 {
            kept_any += 1;
        }
        let m = run_with(&out, Arc::new(disperse_reports::storage::Disk), true)
            .unwrap_or_else(|e| panic!("{name}: resume failed: {e}"));
        assert_eq!(
            (m.status.as_str(), m.cases_done),
            ("complete", 20),
            "{name}"
        );
        assert_eq!(listing(&m), want, "{name}: resumed dataset differs");
        assert!(
            !manifest::records_dir(&out.join("manifest.json")).exists(),
            "{name}"
        );
        no_temporaries(&out);
    }
    assert!(kept_any > total as usize / 11 / 2, "{kept_any}");
}
