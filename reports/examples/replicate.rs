//! Builds a large results dataset from a small one, for measuring readers (`gate`, `report`)
//! at 10⁶ cases without running 10⁶ analyses: copy c of every part gets case ids shifted by
//! c·N, is re-encoded, hashed and listed in a new manifest (status `complete`).
//!
//! cargo run --release -p disperse-reports --example replicate -- SRC DST COPIES

use std::fs;
use std::path::PathBuf;
use std::sync::Arc;

use arrow_array::{ArrayRef, RecordBatch, UInt64Array};
use disperse_reports::dataset::Dataset;
use disperse_reports::manifest::{self, Part};
use disperse_reports::results::{self, TABLES};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let [_, src, dst, copies] = &args[..] else {
        eprintln!("usage: replicate SRC DST COPIES");
        std::process::exit(2);
    };
    let (src, dst) = (PathBuf::from(src), PathBuf::from(dst));
    let copies: u64 = copies.parse().expect("COPIES is a whole number");
    let ds = Dataset::open(&src).expect("source dataset");
    assert!(
        ds.shard_count == 1 && ds.gaps().is_empty(),
        "a complete single-shard source"
    );
    let (_, base) = ds.manifests[0].clone();
    let n = base.cases_total;
    // Every batch's parts, decoded once.
    let mut batches: Vec<(Part, Vec<(String, RecordBatch)>)> = Vec::new();
    for p in &base.parts {
        let mut tables = Vec::new();
        for f in &p.files {
            let part = ds
                .parts(&f.table)
                .iter()
                .find(|x| x.file.path == f.path)
                .unwrap();
            let rows = ds.read_part(part, None).unwrap();
            let batch = arrow_select_concat(&rows);
            tables.push((f.table.clone(), batch));
        }
        batches.push((p.clone(), tables));
    }
    for t in TABLES {
        fs::create_dir_all(dst.join(t)).unwrap();
    }
    let mut m = base.clone();
    m.cases_total = n * copies;
    m.cases_planned = n * copies;
    m.cases_done = base.cases_done * copies;
    m.cases_failed = base.cases_failed * copies;
    m.parts.clear();
    let nb = batches.len() as u64;
    for c in 0..copies {
        for (i, (p, tables)) in batches.iter().enumerate() {
            let shift = c * n;
            let b = c * nb + i as u64;
            let mut files = Vec::new();
            for (table, batch) in tables {
                let ids = batch
                    .column_by_name("case_id")
                    .unwrap()
                    .as_any()
                    .downcast_ref::<UInt64Array>()
                    .unwrap();
                let shifted: ArrayRef = Arc::new(UInt64Array::from_iter_values(
                    ids.values().iter().map(|k| k + shift),
                ));
                let mut cols = batch.columns().to_vec();
                cols[batch.schema().index_of("case_id").unwrap()] = shifted;
                let rb = RecordBatch::try_new(batch.schema(), cols).unwrap();
                let rel = format!("{table}/part-s0of1-b{b:06}.parquet");
                // Plain writes: this is a measurement fixture, not results to keep (no fsync).
                let bytes = results::encode_parquet(&rb, &[]).unwrap();
                fs::write(dst.join(&rel), &bytes).unwrap();
                files.push(results::PartFile {
                    table: table.clone(),
                    path: rel,
                    bytes: bytes.len() as u64,
                    rows: rb.num_rows() as u64,
                    sha256: results::sha256_hex(&bytes),
                });
            }
            m.parts.push(Part {
                batch: b,
                first_case: p.first_case + shift,
                last_case: p.last_case + shift,
                cases: p.cases,
                failed: p.failed,
                files,
            });
        }
    }
    manifest::write(&dst.join("manifest.json"), &m).unwrap();
    println!(
        "{} cases in {} parts per table",
        m.cases_total,
        m.parts.len()
    );
}

fn arrow_select_concat(rows: &[RecordBatch]) -> RecordBatch {
    assert_eq!(
        rows.len(),
        1,
        "a part decodes into one batch (parts are < 64 Ki rows)"
    );
    rows[0].clone()
}
