//! Builds a large results dataset from a small real one, to measure `disperse report` (or any
//! reader) at 10⁵–10⁶ cases without computing them: every case of SRC is copied COPIES times,
//! copy c shifting the case ids by c × (cases of SRC), each source batch re-encoded as a part
//! of its own (so the parts have the source's batch size, as a real sweep of that size would),
//! and a manifest listing every part with its length, rows and SHA-256.
//!
//! The copies repeat the source's parameter values, so the statistics of the big dataset are
//! those of the small one with counts multiplied; what it measures is reading, checking and
//! folding the rows. The manifest keeps the source's spec text (whose case count is the
//! source's), so a report re-analyses only case ids below it, which are the originals.
//!
//! ```sh
//! cargo run --release --example replicate_results -- SRC DST COPIES
//! ```

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use arrow_array::{ArrayRef, RecordBatch, UInt64Array};
use disperse_reports::dataset::Dataset;
use disperse_reports::manifest::{self, Part, PartFile};
use disperse_reports::results::{encode_parquet, sha256_hex};
use disperse_sweeps::Shard;

fn shifted(b: &RecordBatch, by: u64) -> Result<RecordBatch> {
    let i = b.schema().index_of("case_id")?;
    let ids = b
        .column(i)
        .as_any()
        .downcast_ref::<UInt64Array>()
        .context("case_id is not uint64")?;
    let moved: UInt64Array = ids.iter().map(|k| k.map(|k| k + by)).collect();
    let mut cols: Vec<ArrayRef> = b.columns().to_vec();
    cols[i] = Arc::new(moved);
    Ok(RecordBatch::try_new(b.schema(), cols)?)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [src, dst, copies] = args.as_slice() else {
        bail!("usage: replicate_results SRC DST COPIES");
    };
    let (src, dst) = (PathBuf::from(src), PathBuf::from(dst));
    let copies: u64 = copies.parse().context("COPIES must be a whole number")?;
    let ds = Dataset::open(&src)?;
    if ds.manifests.len() != 1 || ds.shard_count != 1 {
        bail!(
            "{}: replicate a single-run (unsharded) dataset",
            src.display()
        );
    }
    if dst.exists() {
        bail!("{}: already exists", dst.display());
    }
    let m = &ds.manifests[0].1;
    let n = m.cases_total;
    // Each source batch, decoded once: (part, table, batch).
    let mut source: Vec<(&Part, Vec<(String, RecordBatch)>)> = Vec::new();
    for p in &m.parts {
        let mut tables = Vec::new();
        for f in &p.files {
            let part = ds
                .parts(&f.table)
                .iter()
                .find(|t| t.file.path == f.path)
                .context("listed part")?;
            let batches = ds.read_part(part, None)?;
            let schema = ds.schema(&f.table);
            tables.push((f.table.clone(), arrow_select_concat(&schema, &batches)?));
        }
        source.push((p, tables));
    }
    let shard = Shard::new(0, 1)?;
    let threads = std::thread::available_parallelism().map_or(1, |t| t.get()) as u64;
    let per_copy = m.parts.len() as u64;
    let made: Vec<Result<Vec<Part>>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let (source, dst) = (&source, &dst);
                s.spawn(move || -> Result<Vec<Part>> {
                    let mut parts = Vec::new();
                    for c in (t..copies).step_by(threads as usize) {
                        for (bi, (p, tables)) in source.iter().enumerate() {
                            let batch = c * per_copy + bi as u64;
                            let mut files = Vec::new();
                            for (table, b) in tables {
                                let rel = disperse_sweeps::manifest::part_path(table, shard, batch);
                                let bytes = encode_parquet(&shifted(b, c * n)?, &[])?;
                                let path = dst.join(&rel);
                                std::fs::create_dir_all(path.parent().unwrap())?;
                                std::fs::write(&path, &bytes)?;
                                files.push(PartFile {
                                    table: table.clone(),
                                    path: rel,
                                    bytes: bytes.len() as u64,
                                    rows: b.num_rows() as u64,
                                    sha256: sha256_hex(&bytes),
                                });
                            }
                            parts.push(Part {
                                batch,
                                first_case: p.first_case + c * n,
                                last_case: p.last_case + c * n,
                                cases: p.cases,
                                failed: p.failed,
                                files,
                            });
                        }
                    }
                    Ok(parts)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let mut parts = Vec::new();
    for p in made {
        parts.extend(p?);
    }
    parts.sort_by_key(|p| p.first_case);
    let mut out = m.clone();
    out.cases_total = n * copies;
    out.cases_planned = n * copies;
    out.cases_done = m.cases_done * copies;
    out.cases_failed = m.cases_failed * copies;
    out.parts = parts;
    manifest::write(&dst.join("manifest.json"), &out)?;
    eprintln!(
        "{}: {} cases in {} parts per table",
        dst.display(),
        out.cases_total,
        out.parts.len()
    );
    Ok(())
}

/// The batches of one part as one batch.
fn arrow_select_concat(
    schema: &arrow_schema::SchemaRef,
    batches: &[RecordBatch],
) -> Result<RecordBatch> {
    Ok(arrow_select::concat::concat_batches(schema, batches)?)
}
