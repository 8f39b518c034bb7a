//! `manifest.json`: what a results directory holds. Only the parts a manifest lists count;
//! the sweep runner rewrites it atomically after every batch, so after a kill at any moment it
//! lists exactly the batches whose files are complete.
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

/// Reads and checks one manifest.
pub fn read(path: &Path) -> io::Result<Manifest> {
    let text = fs::read_to_string(path)
        .map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
    parse(text.as_bytes()).map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", path.display())))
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
