//! `manifest.json`: what a results directory holds. Only the parts a manifest lists count.
//! After every batch the sweep runner commits the batch's part as a small record file in
//! `manifest.parts/` (written atomically: a record exists only once its part files are
//! complete and durable), and it rewrites the manifest itself, with every part, only when the
//! records reach an eighth of the parts it lists (and at the end of a run), removing the
//! records it took in. A manifest rewritten after every batch would make a run's writing
//! quadratic in its length (1.5 KB per part, rewritten per batch); this way each part is
//! written into a manifest about nine times over the whole run, each rewrite 9/8 the size of
//! the last. [`read`] lists the manifest's parts together with its records, so after a kill at
//! any moment it lists exactly the batches whose files are complete.
//!
//! A run of the whole sweep writes `OUT/manifest.json`; shard i of N writes
//! `OUT/manifest-shard-i-of-N.json`, so N processes share one directory without sharing a
//! file. The directory is the dataset: every table is `OUT/TABLE/*.parquet`.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use crate::results::PartFile;

/// The format marker of a manifest.
pub const FORMAT: &str = "disperse-results";

fn first_sampler_version() -> u32 {
    1
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub schema_version: u32,
    pub engine_version: String,
    /// Version of the sampler contracts (`sweeps/SPEC.md`) the cases were drawn under;
    /// manifests written before it was recorded read as 1.
    #[serde(default = "first_sampler_version")]
    pub sampler_version: u32,
    pub spec: SpecInfo,
    pub vehicle: VehicleInfo,
    /// Cases of the whole sweep.
    pub cases_total: u64,
    pub shard: ShardInfo,
    /// Cases of this shard.
    pub cases_planned: u64,
    pub cases_done: u64,
    pub cases_failed: u64,
    /// Cases per batch (one part file per table per batch); fixed for the life of the run.
    pub batch_size: u64,
    /// `running`, `interrupted` or `complete`.
    pub status: String,
    pub backend: BackendInfo,
    pub parameters: Vec<ParameterInfo>,
    pub analysis: serde_json::Value,
    pub timings: Timings,
    /// Completed batches, ascending.
    pub parts: Vec<Part>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpecInfo {
    pub name: String,
    pub file: String,
    pub sha256: String,
    /// The spec exactly as read.
    pub text: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VehicleInfo {
    /// As the spec names it.
    pub source: String,
    pub name: String,
    /// SHA-256 of the vehicle file's text.
    pub sha256: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardInfo {
    pub index: u64,
    pub count: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BackendInfo {
    pub name: String,
    pub threads: usize,
    pub adapter: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParameterInfo {
    pub path: String,
    pub nominal: f64,
}

/// Accumulated over every process that worked on the run (resumes add up).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Unix time (s) of the first start and of the last manifest write.
    pub started_unix_s: u64,
    pub updated_unix_s: u64,
    /// Wall-clock seconds spent running.
    pub wall_s: f64,
    /// Thread-seconds spent analysing cases.
    pub analysis_s: f64,
    /// Seconds spent building and writing Parquet (on the writer thread, overlapped with
    /// the analysis of the next batch; its waits on fsync and for a free core included).
    pub write_s: f64,
    /// CPU seconds of that writing: what it takes from the analysis.
    #[serde(default)]
    pub write_cpu_s: f64,
    /// Number of processes that worked on the run.
    pub sessions: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Part {
    pub batch: u64,
    pub first_case: u64,
    pub last_case: u64,
    pub cases: u64,
    pub failed: u64,
    pub files: Vec<PartFile>,
}

/// Every manifest in a results directory (whole-run and shard manifests), by file name.
pub fn read_all(out: &Path) -> io::Result<Vec<(PathBuf, Manifest)>> {
    let mut found = Vec::new();
    let entries = match fs::read_dir(out) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(found),
        Err(e) => return Err(io::Error::new(e.kind(), format!("{}: {e}", out.display()))),
    };
    for entry in entries {
        let path = entry?.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        let is_manifest = name == "manifest.json"
            || (name.starts_with("manifest-shard-") && name.ends_with(".json"));
        if is_manifest {
            found.push((path.clone(), read(&path)?));
        }
    }
    found.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(found)
}

/// Reads and checks one manifest, with the parts committed in its records directory since it
/// was written (see the module documentation): `parts` is then every committed batch, and
/// `cases_done` and `cases_failed` count them.
pub fn read(path: &Path) -> io::Result<Manifest> {
    let text = fs::read_to_string(path)
        .map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
    let mut m = parse(text.as_bytes())
        .map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
    let records = read_part_records(path)?;
    if !records.is_empty() {
        for part in records {
            // A record the manifest already holds (a run stopped between rewriting the
            // manifest and removing the records it took in) is the same part.
            if let Err(at) = m.parts.binary_search_by_key(&part.batch, |p| p.batch) {
                m.parts.insert(at, part);
            }
        }
        m.cases_done = m.parts.iter().map(|p| p.cases).sum();
        m.cases_failed = m.parts.iter().map(|p| p.failed).sum();
    }
    Ok(m)
}

/// The directory of a manifest's part records: `manifest.json` → `manifest.parts/`.
pub fn records_dir(manifest_path: &Path) -> PathBuf {
    let stem = manifest_path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    manifest_path.with_file_name(format!("{stem}.parts"))
}

/// The record of batch `batch` in `records_dir(manifest_path)`.
fn record_path(manifest_path: &Path, batch: u64) -> PathBuf {
    records_dir(manifest_path).join(format!("b{batch:06}.json"))
}

/// Whether `name` is a part record (not a temporary of one).
fn is_record_name(name: &str) -> bool {
    name.starts_with('b') && name.ends_with(".json")
}

/// The part record files of a manifest (none if its records directory is missing).
fn record_files(manifest_path: &Path) -> io::Result<Vec<PathBuf>> {
    let dir = records_dir(manifest_path);
    let entries = match fs::read_dir(&dir) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(io::Error::new(e.kind(), format!("{}: {e}", dir.display()))),
    };
    let mut files = Vec::new();
    for entry in entries {
        let path = entry?.path();
        if path
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(is_record_name)
        {
            files.push(path);
        }
    }
    Ok(files)
}

/// The part records of a manifest, by batch. A record that cannot be read is an error naming
/// it: records are written atomically, so one is damaged only by the disk itself.
fn read_part_records(manifest_path: &Path) -> io::Result<Vec<Part>> {
    let mut parts = Vec::new();
    for path in record_files(manifest_path)? {
        let bytes = fs::read(&path)
            .map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
        let part: Part = serde_json::from_slice(&bytes).map_err(|e| {
            io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "{}: line {}: not a part record: {e}",
                    path.display(),
                    e.line()
                ),
            )
        })?;
        parts.push(part);
    }
    parts.sort_by_key(|p| p.batch);
    Ok(parts)
}

/// Commits `part` as a record of the manifest at `manifest_path`, atomically and durably,
/// creating the records directory (durably) if it is not there.
pub fn write_part_record(
    storage: &dyn crate::storage::Storage,
    manifest_path: &Path,
    part: &Part,
) -> io::Result<()> {
    let dir = records_dir(manifest_path);
    if !dir.is_dir() {
        storage.create_dir_all(&dir)?;
        if let Some(parent) = dir.parent() {
            storage.sync_dir(parent)?;
        }
    }
    crate::storage::write_atomic_with(storage, &record_path(manifest_path, part.batch), |f| {
        serde_json::to_writer(&mut *f, part).map_err(io::Error::other)?;
        f.write_all(b"\n")
    })
}

/// Writes the manifest `m` (which lists every committed part) and then removes the part
/// records it now holds, and their directory once empty.
pub fn write_consolidated(
    storage: &dyn crate::storage::Storage,
    path: &Path,
    m: &Manifest,
) -> io::Result<()> {
    write_with(storage, path, m)?;
    let dir = records_dir(path);
    let records = record_files(path)?;
    for record in &records {
        storage.remove_file(record)?;
    }
    if !records.is_empty() {
        storage.sync_dir(&dir)?;
    }
    // Only an empty directory goes (a temporary of another process's record keeps it).
    let _ = fs::remove_dir(&dir);
    Ok(())
}

/// Parses and checks the bytes of one manifest (what [`read`] does after reading the file);
/// errors are not prefixed with a file name.
pub fn parse(bytes: &[u8]) -> io::Result<Manifest> {
    let m: Manifest = serde_json::from_slice(bytes).map_err(|e| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!("line {}: not a disperse manifest: {e}", e.line()),
        )
    })?;
    if m.format != FORMAT {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!(
                "key `format`: expected \"{FORMAT}\", found \"{}\"",
                m.format
            ),
        ));
    }
    Ok(m)
}

/// Writes a manifest atomically on the real disk, streamed (a manifest grows with the number
/// of parts).
pub fn write(path: &Path, m: &Manifest) -> io::Result<()> {
    write_with(&crate::storage::Disk, path, m)
}

/// [`write`] through `storage`.
pub fn write_with(
    storage: &dyn crate::storage::Storage,
    path: &Path,
    m: &Manifest,
) -> io::Result<()> {
    crate::storage::write_atomic_with(storage, path, |f| {
        serde_json::to_writer_pretty(&mut *f, m).map_err(io::Error::other)?;
        f.write_all(b"\n")
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::storage::Disk;

    fn part(batch: u64, cases: u64, failed: u64) -> Part {
        Part {
            batch,
            first_case: batch * 10,
            last_case: batch * 10 + cases - 1,
            cases,
            failed,
            files: Vec::new(),
        }
    }

    fn manifest(parts: Vec<Part>) -> Manifest {
        Manifest {
            format: FORMAT.to_owned(),
            schema_version: 2,
            engine_version: "test".to_owned(),
            sampler_version: 2,
            spec: SpecInfo {
                name: "t".to_owned(),
                file: "t.toml".to_owned(),
                sha256: String::new(),
                text: String::new(),
            },
            vehicle: VehicleInfo {
                source: "builtin:shuttle-entry".to_owned(),
                name: "shuttle-entry".to_owned(),
                sha256: String::new(),
            },
            cases_total: 60,
            shard: ShardInfo { index: 0, count: 1 },
            cases_planned: 60,
            cases_done: parts.iter().map(|p| p.cases).sum(),
            cases_failed: parts.iter().map(|p| p.failed).sum(),
            batch_size: 10,
            status: "running".to_owned(),
            backend: BackendInfo {
                name: "cpu".to_owned(),
                threads: 1,
                adapter: None,
            },
            parameters: Vec::new(),
            analysis: serde_json::Value::Null,
            timings: Timings::default(),
            parts,
        }
    }

    /// The manifest on disk lists batches 0 and 1; records commit 1 (again: a run stopped
    /// before removing what the manifest took in), 2 and 4; a record's temporary is not a
    /// record. `read` lists 0, 1, 2, 4 and counts their cases; consolidating writes them all
    /// into the manifest and leaves no records directory.
    #[test]
    fn read_lists_the_manifest_with_its_part_records() {
        let dir = std::env::temp_dir().join(format!("disperse-manifest-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        let path = dir.join("manifest.json");
        write(&path, &manifest(vec![part(0, 10, 0), part(1, 10, 1)])).unwrap();
        for p in [part(1, 10, 1), part(4, 7, 2), part(2, 10, 0)] {
            write_part_record(&Disk, &path, &p).unwrap();
        }
        assert_eq!(records_dir(&path), dir.join("manifest.parts"));
        fs::write(records_dir(&path).join("b000003.json.tmp-1"), b"{ torn").unwrap();

        let m = read(&path).unwrap();
        let batches: Vec<u64> = m.parts.iter().map(|p| p.batch).collect();
        assert_eq!(batches, [0, 1, 2, 4]);
        assert_eq!((m.cases_done, m.cases_failed), (37, 3));
        // The file itself still lists two.
        assert_eq!(parse(&fs::read(&path).unwrap()).unwrap().parts.len(), 2);

        // A damaged record is an error that names it.
        let bad = records_dir(&path).join("b000005.json");
        fs::write(&bad, b"{\"batch\": 5").unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(
            e.contains("b000005.json") && e.contains("not a part record"),
            "{e}"
        );
        fs::remove_file(&bad).unwrap();

        fs::remove_file(records_dir(&path).join("b000003.json.tmp-1")).unwrap();
        write_consolidated(&Disk, &path, &m).unwrap();
        assert!(!records_dir(&path).exists());
        assert_eq!(read(&path).unwrap(), m);
        let _ = fs::remove_dir_all(&dir);
    }
}
