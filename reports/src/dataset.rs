//! A results directory opened for reading, checked so that whatever reads it fails closed.
//!
//! [`Dataset::open`] reads every manifest and refuses a directory it cannot trust: no manifest,
//! manifests of different sweeps, an unknown schema version, a part listed twice, parts whose
//! cases overlap, or a Parquet file in a table directory that no manifest lists.
//! [`Dataset::gaps`] lists what is incomplete (a shard with no manifest, a run that did not
//! finish). [`Dataset::scan`] streams a table part by part — one part in memory at a time —
//! and checks each against its manifest entry (byte length, SHA-256, row count, column
//! layout) before any of its rows is seen.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::fs;
use std::path::{Path, PathBuf};

use arrow_array::RecordBatch;
use arrow_schema::SchemaRef;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ProjectionMask;

use crate::manifest::{self, Manifest, PartFile};
use crate::results::{self, SCHEMA_VERSION, TABLES};

/// Why a results directory cannot be used.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DatasetError {
    /// The file (or directory) at fault.
    pub path: PathBuf,
    pub message: String,
}

impl fmt::Display for DatasetError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.message)
    }
}

impl std::error::Error for DatasetError {}

fn err(path: impl Into<PathBuf>, message: impl Into<String>) -> DatasetError {
    DatasetError {
        path: path.into(),
        message: message.into(),
    }
}

/// A listed part of one table.
#[derive(Debug, Clone)]
pub struct TablePart {
    pub file: PartFile,
    /// The manifest that lists it.
    pub manifest: PathBuf,
    pub first_case: u64,
    pub last_case: u64,
}

/// An opened results directory.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub dir: PathBuf,
    /// Every manifest, by file name.
    pub manifests: Vec<(PathBuf, Manifest)>,
    /// Swept parameter paths (the parameter columns of `cases`), in spec order.
    pub params: Vec<String>,
    /// Cases of the whole sweep.
    pub cases_total: u64,
    /// Shards the sweep was split into (1 for a single run).
    pub shard_count: u64,
    parts: BTreeMap<String, Vec<TablePart>>,
}

impl Dataset {
    /// Opens `dir` and checks its manifests against each other and against the files present.
    pub fn open(dir: &Path) -> Result<Dataset, DatasetError> {
        let meta = fs::metadata(dir).map_err(|e| err(dir, format!("cannot read: {e}")))?;
        if !meta.is_dir() {
            return Err(err(dir, "not a directory"));
        }
        let manifests = manifest::read_all(dir).map_err(|e| err(dir, e.to_string()))?;
        let Some((first_path, first)) = manifests.first() else {
            return Err(err(
                dir,
                "no manifest.json or manifest-shard-*.json: not a disperse results directory",
            ));
        };
        for (path, m) in &manifests {
            if m.schema_version != SCHEMA_VERSION {
                return Err(err(
                    path,
                    format!(
                        "key `schema_version`: this disperse reads schema version {SCHEMA_VERSION}, found {}",
                        m.schema_version
                    ),
                ));
            }
            let disagree = |key: &str, a: &dyn fmt::Debug, b: &dyn fmt::Debug| {
                err(
                    path,
                    format!(
                        "key `{key}` is {b:?} but {} has {a:?}: manifests of different runs in one directory",
                        first_path.display()
                    ),
                )
            };
            if m.spec.sha256 != first.spec.sha256 {
                return Err(disagree("spec.sha256", &first.spec.sha256, &m.spec.sha256));
            }
            if m.vehicle.sha256 != first.vehicle.sha256 {
                return Err(disagree(
                    "vehicle.sha256",
                    &first.vehicle.sha256,
                    &m.vehicle.sha256,
                ));
            }
            if m.engine_version != first.engine_version {
                return Err(disagree(
                    "engine_version",
                    &first.engine_version,
                    &m.engine_version,
                ));
            }
            if m.shard.count != first.shard.count {
                return Err(disagree("shard.count", &first.shard.count, &m.shard.count));
            }
            if m.cases_total != first.cases_total {
                return Err(disagree("cases_total", &first.cases_total, &m.cases_total));
            }
            let params: Vec<&str> = m.parameters.iter().map(|p| p.path.as_str()).collect();
            let first_params: Vec<&str> =
                first.parameters.iter().map(|p| p.path.as_str()).collect();
            if params != first_params {
                return Err(disagree("parameters", &first_params, &params));
            }
            if m.shard.index >= m.shard.count {
                return Err(err(
                    path,
                    format!(
                        "key `shard`: index {} is not below count {}",
                        m.shard.index, m.shard.count
                    ),
                ));
            }
        }
        let mut seen_shards = BTreeMap::new();
        for (path, m) in &manifests {
            if let Some(other) = seen_shards.insert(m.shard.index, path) {
                return Err(err(
                    path,
                    format!(
                        "shard {} also has manifest {}",
                        m.shard.index,
                        other.display()
                    ),
                ));
            }
        }

        let mut parts: BTreeMap<String, Vec<TablePart>> = BTreeMap::new();
        let mut listed = BTreeSet::new();
        for (path, m) in &manifests {
            let mut last_case = None;
            for p in &m.parts {
                if last_case.is_some_and(|l| p.first_case <= l) || p.first_case > p.last_case {
                    return Err(err(
                        path,
                        format!(
                            "part of batch {} (cases {}..={}) overlaps the one before or is empty",
                            p.batch, p.first_case, p.last_case
                        ),
                    ));
                }
                last_case = Some(p.last_case);
                for f in &p.files {
                    if !TABLES.contains(&f.table.as_str()) {
                        return Err(err(
                            path,
                            format!("part {}: unknown table `{}`", f.path, f.table),
                        ));
                    }
                    if !listed.insert(f.path.clone()) {
                        return Err(err(path, format!("part {} is listed twice", f.path)));
                    }
                    parts.entry(f.table.clone()).or_default().push(TablePart {
                        file: f.clone(),
                        manifest: path.clone(),
                        first_case: p.first_case,
                        last_case: p.last_case,
                    });
                }
            }
        }
        for t in &TABLES {
            let tdir = dir.join(t);
            let Ok(entries) = fs::read_dir(&tdir) else {
                continue;
            };
            for e in entries {
                let e = e.map_err(|e| err(&tdir, e.to_string()))?;
                let name = e.file_name().to_string_lossy().into_owned();
                // `*.parquet.tmp-PID`: an unfinished write of a killed process, never a part.
                if name.ends_with(".parquet") && !listed.contains(&format!("{t}/{name}")) {
                    return Err(err(
                        e.path(),
                        "a Parquet file that no manifest lists: results of another run, or a part \
                         whose manifest update was lost (`disperse sweep --resume` rewrites it)",
                    ));
                }
            }
        }
        for list in parts.values_mut() {
            list.sort_by_key(|p| p.first_case);
        }
        Ok(Dataset {
            dir: dir.to_path_buf(),
            params: first.parameters.iter().map(|p| p.path.clone()).collect(),
            cases_total: first.cases_total,
            shard_count: first.shard.count,
            manifests,
            parts,
        })
    }

    /// What is incomplete: shards without a manifest, runs that did not finish, cases planned
    /// but not done. Empty for a complete sweep.
    pub fn gaps(&self) -> Vec<String> {
        let mut gaps = Vec::new();
        let present: BTreeSet<u64> = self.manifests.iter().map(|(_, m)| m.shard.index).collect();
        for i in 0..self.shard_count {
            if !present.contains(&i) {
                let n = (self.cases_total + self.shard_count - 1 - i) / self.shard_count;
                gaps.push(format!(
                    "shard {i} of {}: no manifest (its {n} cases are missing)",
                    self.shard_count
                ));
            }
        }
        for (path, m) in &self.manifests {
            let done: u64 = m.parts.iter().map(|p| p.cases).sum();
            if m.status != "complete" || done < m.cases_planned {
                gaps.push(format!(
                    "{}: status `{}`, {done} of {} planned cases done",
                    path.display(),
                    m.status,
                    m.cases_planned
                ));
            }
        }
        gaps
    }

    /// Cases listed as done (analysed or failed) across all manifests.
    pub fn cases_done(&self) -> u64 {
        self.manifests
            .iter()
            .map(|(_, m)| m.parts.iter().map(|p| p.cases).sum::<u64>())
            .sum()
    }

    /// The listed parts of `table`, ascending by first case.
    pub fn parts(&self, table: &str) -> &[TablePart] {
        self.parts.get(table).map(Vec::as_slice).unwrap_or(&[])
    }

    /// The column layout `table` must have.
    pub fn schema(&self, table: &str) -> SchemaRef {
        results::schema(table, &self.params)
    }

    /// Reads one part after checking it against its manifest entry; `columns` projects (all
    /// columns when `None`). The whole file is read once: hashed, then decoded from memory.
    pub fn read_part(
        &self,
        part: &TablePart,
        columns: Option<&[&str]>,
    ) -> Result<Vec<RecordBatch>, DatasetError> {
        let path = self.dir.join(&part.file.path);
        let bytes =
            fs::read(&path).map_err(|e| err(&path, format!("listed part cannot be read: {e}")))?;
        if bytes.len() as u64 != part.file.bytes {
            return Err(err(
                &path,
                format!(
                    "{} bytes, but {} lists {} (truncated or replaced)",
                    bytes.len(),
                    part.manifest.display(),
                    part.file.bytes
                ),
            ));
        }
        let sha = results::sha256_hex(&bytes);
        if sha != part.file.sha256 {
            return Err(err(
                &path,
                format!(
                    "SHA-256 {sha} differs from {}'s {} (the file is corrupt)",
                    part.manifest.display(),
                    part.file.sha256
                ),
            ));
        }
        let bad =
            |e: parquet::errors::ParquetError| err(&path, format!("not readable as Parquet: {e}"));
        let builder =
            ParquetRecordBatchReaderBuilder::try_new(bytes::Bytes::from(bytes)).map_err(bad)?;
        let expected = self.schema(&part.file.table);
        let found = builder.schema();
        let layout = |s: &arrow_schema::Schema| -> Vec<(String, arrow_schema::DataType)> {
            s.fields()
                .iter()
                .map(|f| (f.name().clone(), f.data_type().clone()))
                .collect()
        };
        if layout(found) != layout(&expected) {
            return Err(err(
                &path,
                format!(
                    "columns differ from schema version {SCHEMA_VERSION} of table `{}`",
                    part.file.table
                ),
            ));
        }
        let rows = builder.metadata().file_metadata().num_rows();
        if rows < 0 || rows as u64 != part.file.rows {
            return Err(err(
                &path,
                format!(
                    "{rows} rows, but {} lists {}",
                    part.manifest.display(),
                    part.file.rows
                ),
            ));
        }
        let builder = match columns {
            Some(cols) => {
                // By root field, not `ProjectionMask::columns`: that one reads a name as a
                // dotted path into nested groups, so `flight.qbar_psf` would select nothing.
                let schema = builder.parquet_schema();
                let roots: Vec<usize> = schema
                    .root_schema()
                    .get_fields()
                    .iter()
                    .enumerate()
                    .filter(|(_, f)| cols.contains(&f.name()))
                    .map(|(i, _)| i)
                    .collect();
                let mask = ProjectionMask::roots(schema, roots);
                builder.with_projection(mask)
            }
            None => builder,
        };
        let reader = builder.with_batch_size(64 * 1024).build().map_err(bad)?;
        reader
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| err(&path, format!("not readable as Parquet: {e}")))
    }

    /// Streams every listed part of `table` through `visit`, in case order, checking each
    /// part first (see [`Dataset::read_part`]).
    pub fn scan<E: From<DatasetError>>(
        &self,
        table: &str,
        columns: Option<&[&str]>,
        mut visit: impl FnMut(&TablePart, &RecordBatch) -> Result<(), E>,
    ) -> Result<(), E> {
        for part in self.parts(table) {
            for batch in self.read_part(part, columns)? {
                visit(part, &batch)?;
            }
        }
        Ok(())
    }

    /// Checks every listed part of every table (length, hash, layout, rows) without keeping
    /// their rows.
    pub fn verify(&self) -> Result<(), DatasetError> {
        for t in TABLES {
            for part in self.parts(t) {
                self.read_part(part, Some(&["case_id"]))?;
            }
        }
        Ok(())
    }
}
