//! The results dataset of a sweep: Parquet tables in long format, one part file per table per
//! batch of cases. The schema is documented in `reports/SCHEMA.md`; its column names are a
//! contract (bump [`SCHEMA_VERSION`] when they change).
//!
//! ```text
//! OUT/cases/PART.parquet         one row per case
//! OUT/margins/PART.parquet       one row per case × configuration × loop
//! OUT/crossovers/PART.parquet    one row per gain or phase crossover
//! OUT/limit_cycles/PART.parquet  one row per case × configuration × RCS loop
//! OUT/eigenvalues/PART.parquet   one row per closed-loop eigenvalue with Im ≥ 0
//! ```
//!
//! A part is written under a temporary name, fsync'd, renamed into place and the directory
//! fsync'd, so a reader never sees a half-written file.

use std::fs::File;
use std::io::{self, Read};
use std::path::Path;
use std::sync::Arc;

use arrow_array::types::UInt8Type;
use arrow_array::{
    ArrayRef, BooleanArray, DictionaryArray, Float64Array, RecordBatch, StringArray, UInt32Array,
    UInt64Array, UInt8Array,
};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use disperse_engine::analysis::CaseAnalysis;
use disperse_engine::control::CONFIGS;
use disperse_engine::margins::CrossoverKind;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::arrow_writer::ArrowWriterOptions;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;
use sha2::{Digest, Sha256};

use crate::storage::{Disk, Storage};

/// Version of the table layout below.
pub const SCHEMA_VERSION: u32 = 2;

/// The tables of a results dataset, in the order their parts are written.
pub const TABLES: [&str; 5] = [
    "cases",
    "margins",
    "crossovers",
    "limit_cycles",
    "eigenvalues",
];

/// One analysed (or failed) case, as the runner hands it to the writer.
#[derive(Debug, Clone)]
pub struct CaseRecord {
    pub case_id: u64,
    /// Swept parameter values, in spec order (the units of each path).
    pub values: Vec<f64>,
    /// The analysis, or the error text of a case that failed.
    pub outcome: Result<CaseAnalysis, String>,
}

/// One Parquet file written.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PartFile {
    pub table: String,
    /// Relative to the dataset directory, with `/` separators.
    pub path: String,
    pub bytes: u64,
    pub rows: u64,
    /// SHA-256 of the file, lower-case hex.
    pub sha256: String,
}

fn f64_col(v: Vec<Option<f64>>) -> ArrayRef {
    Arc::new(Float64Array::from(v))
}

fn str_col(v: Vec<Option<&str>>) -> ArrayRef {
    Arc::new(StringArray::from(v))
}

/// A column of names from a short fixed list (`domain`, `config`, `loop`, `kind`, `status`),
/// built as an Arrow dictionary in order of first appearance: the Parquet writer then hashes
/// each distinct name once per part instead of every row's (a quarter of the encoding's
/// instructions went to interning the rows' strings).
#[derive(Default)]
struct Names {
    names: Vec<&'static str>,
    keys: Vec<u8>,
}

impl Names {
    fn with_capacity(rows: usize) -> Names {
        Names {
            names: Vec::new(),
            keys: Vec::with_capacity(rows),
        }
    }

    fn push(&mut self, name: &'static str) {
        let k = match self.names.iter().position(|n| *n == name) {
            Some(k) => k,
            None => {
                self.names.push(name);
                self.names.len() - 1
            }
        };
        self.keys.push(u8::try_from(k).expect("under 256 names"));
    }

    fn repeated(name: &'static str, n: usize) -> Names {
        Names {
            names: vec![name],
            keys: vec![0; n],
        }
    }

    fn column(self) -> ArrayRef {
        let values: ArrayRef = Arc::new(StringArray::from(self.names));
        Arc::new(
            DictionaryArray::<UInt8Type>::try_new(UInt8Array::from(self.keys), values)
                .expect("every key indexes a name"),
        )
    }
}

/// The columns [`record_batches`] holds as [`Names`]: in the files (whose Arrow schema is
/// not stored) and to every reader they are the plain strings of [`schema`].
const NAME_COLUMNS: [&str; 5] = ["domain", "config", "loop", "kind", "status"];

/// [`schema`] as [`record_batches`] builds it, with the [`NAME_COLUMNS`] as dictionaries.
fn batch_schema(table: &str, params: &[String]) -> SchemaRef {
    let fields: Vec<Field> = schema(table, params)
        .fields()
        .iter()
        .map(|f| {
            if NAME_COLUMNS.contains(&f.name().as_str()) {
                let dict =
                    DataType::Dictionary(Box::new(DataType::UInt8), Box::new(DataType::Utf8));
                f.as_ref().clone().with_data_type(dict)
            } else {
                f.as_ref().clone()
            }
        })
        .collect();
    Arc::new(Schema::new(fields))
}

fn field(name: &str, dt: DataType, nullable: bool) -> Field {
    Field::new(name, dt, nullable)
}

/// The schema of a table; `params` are the swept parameter paths (columns of `cases`).
pub fn schema(table: &str, params: &[String]) -> SchemaRef {
    use DataType::{Boolean, Float64, UInt32, UInt64, Utf8};
    let key = |fields: &mut Vec<Field>| {
        fields.push(field("case_id", UInt64, false));
        fields.push(field("domain", Utf8, false));
        fields.push(field("config", Utf8, false));
        fields.push(field("loop", Utf8, false));
    };
    let mut f = Vec::new();
    match table {
        "cases" => {
            f.push(field("case_id", UInt64, false));
            f.push(field("domain", Utf8, false));
            for p in params {
                f.push(field(p, Float64, false));
            }
            f.push(field("status", Utf8, false));
            f.push(field("error", Utf8, true));
            f.push(field("states", UInt32, true));
            f.push(field("frequency_points", UInt32, true));
            f.push(field("sample_period_s", Float64, true));
            for c in CONFIGS {
                let c = c.name();
                f.push(field(&format!("{c}_stable"), Boolean, true));
                f.push(field(&format!("{c}_max_real"), Float64, true));
                f.push(field(&format!("{c}_min_zeta"), Float64, true));
                f.push(field(&format!("{c}_min_zeta_wn_rad_s"), Float64, true));
            }
        }
        "margins" => {
            key(&mut f);
            for name in [
                "gm_low_db",
                "gm_low_freq_rad_s",
                "gm_high_db",
                "gm_high_freq_rad_s",
                "pm_deg",
                "pm_freq_rad_s",
                "dm_s",
                "flex_gm_db",
                "flex_peak_freq_rad_s",
            ] {
                f.push(field(name, Float64, true));
            }
            f.push(field("gain_crossovers", UInt32, false));
            f.push(field("phase_crossovers", UInt32, false));
        }
        "crossovers" => {
            key(&mut f);
            f.push(field("kind", Utf8, false));
            f.push(field("freq_rad_s", Float64, false));
            f.push(field("pm_deg", Float64, true));
            f.push(field("gm_db", Float64, true));
        }
        "limit_cycles" => {
            key(&mut f);
            f.push(field("predicted", Boolean, false));
            f.push(field("amplitude", Float64, true));
            f.push(field("amplitude_jets", Float64, true));
            f.push(field("freq_rad_s", Float64, true));
            f.push(field("stable_cycle", Boolean, true));
            f.push(field("df_gain_margin_db", Float64, true));
            f.push(field("df_phase_margin_deg", Float64, true));
            f.push(field("cycles", UInt32, false));
        }
        "eigenvalues" => {
            f.push(field("case_id", UInt64, false));
            f.push(field("domain", Utf8, false));
            f.push(field("config", Utf8, false));
            f.push(field("re", Float64, false));
            f.push(field("im", Float64, false));
            f.push(field("wn_rad_s", Float64, false));
            f.push(field("zeta", Float64, false));
            f.push(field("neutral", Boolean, false));
            f.push(field("z_re", Float64, true));
            f.push(field("z_im", Float64, true));
        }
        other => panic!("unknown results table `{other}`"),
    }
    Arc::new(Schema::new(f))
}

/// Rows of the five tables for a batch of cases analysed in `domain` (`"s"` or `"z"`). The
/// name columns are dictionaries (see [`Names`]); [`encode_parquet`] writes them as strings.
pub fn record_batches(
    params: &[String],
    domain: &'static str,
    records: &[CaseRecord],
) -> Vec<(String, RecordBatch)> {
    let mut out = Vec::with_capacity(TABLES.len());
    let domain_col = |n: usize| Names::repeated(domain, n).column();
    let batch = |table: &str, cols: Vec<ArrayRef>| {
        RecordBatch::try_new(batch_schema(table, params), cols).expect("columns match the schema")
    };

    // cases
    {
        let n = records.len();
        let mut cols: Vec<ArrayRef> = Vec::new();
        cols.push(Arc::new(UInt64Array::from_iter_values(
            records.iter().map(|r| r.case_id),
        )));
        cols.push(domain_col(n));
        for j in 0..params.len() {
            cols.push(Arc::new(Float64Array::from_iter_values(
                records.iter().map(|r| r.values[j]),
            )));
        }
        fn ok(r: &CaseRecord) -> Option<&CaseAnalysis> {
            r.outcome.as_ref().ok()
        }
        let mut status = Names::default();
        for r in records {
            status.push(if r.outcome.is_ok() { "ok" } else { "failed" });
        }
        cols.push(status.column());
        cols.push(str_col(
            records
                .iter()
                .map(|r| r.outcome.as_ref().err().map(String::as_str))
                .collect(),
        ));
        cols.push(Arc::new(UInt32Array::from(
            records
                .iter()
                .map(|r| ok(r).map(|a| a.states as u32))
                .collect::<Vec<_>>(),
        )));
        cols.push(Arc::new(UInt32Array::from(
            records
                .iter()
                .map(|r| ok(r).map(|a| a.frequency_points as u32))
                .collect::<Vec<_>>(),
        )));
        cols.push(f64_col(
            records
                .iter()
                .map(|r| ok(r).and_then(|a| a.sample_period_s))
                .collect(),
        ));
        for cfg in CONFIGS {
            let e: Vec<_> = records
                .iter()
                .map(|r| ok(r).and_then(|a| a.eigen.iter().find(|e| e.config == cfg)))
                .collect();
            cols.push(Arc::new(BooleanArray::from(
                e.iter().map(|e| e.map(|e| e.stable)).collect::<Vec<_>>(),
            )));
            cols.push(f64_col(e.iter().map(|e| e.map(|e| e.max_real)).collect()));
            cols.push(f64_col(
                e.iter()
                    .map(|e| e.map(|e| e.min_zeta).filter(|z| z.is_finite()))
                    .collect(),
            ));
            cols.push(f64_col(
                e.iter()
                    .map(|e| {
                        e.filter(|e| e.min_zeta.is_finite())
                            .map(|e| e.min_zeta_wn_rad_s)
                    })
                    .collect(),
            ));
        }
        debug_assert!(cols.iter().all(|c| c.len() == n));
        out.push(("cases".to_owned(), batch("cases", cols)));
    }

    let analysed = || {
        records
            .iter()
            .filter_map(|r| r.outcome.as_ref().ok().map(|a| (r.case_id, a)))
    };

    // margins
    {
        let rows: usize = analysed().map(|(_, a)| a.loops.len()).sum();
        let (mut id, mut cfg, mut lp) = (
            Vec::with_capacity(rows),
            Names::with_capacity(rows),
            Names::with_capacity(rows),
        );
        let mut num: [Vec<Option<f64>>; 9] = std::array::from_fn(|_| Vec::with_capacity(rows));
        let (mut ng, mut np) = (Vec::with_capacity(rows), Vec::with_capacity(rows));
        for (case_id, a) in analysed() {
            for l in &a.loops {
                let m = &l.margins;
                id.push(case_id);
                cfg.push(l.config.name());
                lp.push(l.lp.name());
                // No phase crossover with |L| ≤ 1: the upper gain margin is infinite.
                let gm_high = Some(m.gm_high_db.unwrap_or(f64::INFINITY));
                let vals = [
                    m.gm_low_db,
                    m.gm_low_freq_rad_s,
                    gm_high,
                    m.gm_high_freq_rad_s,
                    m.pm_deg,
                    m.pm_freq_rad_s,
                    m.dm_s,
                    m.flex_gm_db,
                    m.flex_peak_freq_rad_s,
                ];
                for (c, v) in num.iter_mut().zip(vals) {
                    c.push(v);
                }
                let count = |k| m.crossovers.iter().filter(|c| c.kind == k).count() as u32;
                ng.push(count(CrossoverKind::Gain));
                np.push(count(CrossoverKind::Phase));
            }
        }
        let n = id.len();
        let mut cols: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from(id)),
            domain_col(n),
            cfg.column(),
            lp.column(),
        ];
        cols.extend(num.into_iter().map(f64_col));
        cols.push(Arc::new(UInt32Array::from(ng)));
        cols.push(Arc::new(UInt32Array::from(np)));
        out.push(("margins".to_owned(), batch("margins", cols)));
    }

    // crossovers
    {
        let rows: usize = analysed()
            .flat_map(|(_, a)| &a.loops)
            .map(|l| l.margins.crossovers.len())
            .sum();
        let (mut id, mut cfg, mut lp, mut kind) = (
            Vec::with_capacity(rows),
            Names::with_capacity(rows),
            Names::with_capacity(rows),
            Names::with_capacity(rows),
        );
        let (mut w, mut pm, mut gm) = (
            Vec::with_capacity(rows),
            Vec::with_capacity(rows),
            Vec::with_capacity(rows),
        );
        for (case_id, a) in analysed() {
            for l in &a.loops {
                for c in &l.margins.crossovers {
                    id.push(case_id);
                    cfg.push(l.config.name());
                    lp.push(l.lp.name());
                    w.push(c.freq_rad_s);
                    match c.kind {
                        CrossoverKind::Gain => {
                            kind.push("gain");
                            pm.push(Some(c.margin));
                            gm.push(None);
                        }
                        CrossoverKind::Phase => {
                            kind.push("phase");
                            pm.push(None);
                            gm.push(Some(c.margin));
                        }
                    }
                }
            }
        }
        let n = id.len();
        let cols: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from(id)),
            domain_col(n),
            cfg.column(),
            lp.column(),
            kind.column(),
            Arc::new(Float64Array::from(w)),
            f64_col(pm),
            f64_col(gm),
        ];
        out.push(("crossovers".to_owned(), batch("crossovers", cols)));
    }

    // limit_cycles
    {
        let rows: usize = analysed().map(|(_, a)| a.limit_cycles.len()).sum();
        let (mut id, mut cfg, mut lp, mut pred) = (
            Vec::with_capacity(rows),
            Names::with_capacity(rows),
            Names::with_capacity(rows),
            Vec::with_capacity(rows),
        );
        let mut num: [Vec<Option<f64>>; 5] = std::array::from_fn(|_| Vec::with_capacity(rows));
        let (mut stable, mut count) = (Vec::with_capacity(rows), Vec::with_capacity(rows));
        for (case_id, a) in analysed() {
            for r in &a.limit_cycles {
                // The cycle reported is the sustained one (stable by Loeb's criterion) if any,
                // else the smallest; every cycle's count is in `cycles`.
                let c = r
                    .result
                    .cycles
                    .iter()
                    .find(|c| c.stable_cycle)
                    .or(r.result.cycles.first());
                id.push(case_id);
                cfg.push(r.config.name());
                lp.push(r.lp.name());
                pred.push(r.result.predicted);
                let vals = [
                    c.map(|c| c.amplitude),
                    c.map(|c| c.amplitude * r.jet_levels_per_demand),
                    c.map(|c| c.freq_rad_s),
                    r.result.df_gain_margin_db,
                    r.result.df_phase_margin_deg,
                ];
                for (col, v) in num.iter_mut().zip(vals) {
                    col.push(v);
                }
                stable.push(c.map(|c| c.stable_cycle));
                count.push(r.result.cycles.len() as u32);
            }
        }
        let [amp, amp_j, w, dgm, dpm] = num;
        let n = id.len();
        let cols: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from(id)),
            domain_col(n),
            cfg.column(),
            lp.column(),
            Arc::new(BooleanArray::from(pred)),
            f64_col(amp),
            f64_col(amp_j),
            f64_col(w),
            Arc::new(BooleanArray::from(stable)),
            f64_col(dgm),
            f64_col(dpm),
            Arc::new(UInt32Array::from(count)),
        ];
        out.push(("limit_cycles".to_owned(), batch("limit_cycles", cols)));
    }

    // eigenvalues: the upper half plane only (complex eigenvalues come in conjugate pairs).
    {
        // At most: the lower half plane is left out.
        let rows: usize = analysed()
            .flat_map(|(_, a)| &a.eigen)
            .map(|e| e.eigenvalues.len() + e.neutral_eigenvalues.len())
            .sum();
        let (mut id, mut cfg) = (Vec::with_capacity(rows), Names::with_capacity(rows));
        let (mut re, mut im, mut wn, mut zeta, mut neutral) = (
            Vec::with_capacity(rows),
            Vec::with_capacity(rows),
            Vec::with_capacity(rows),
            Vec::with_capacity(rows),
            Vec::with_capacity(rows),
        );
        let (mut zre, mut zim) = (Vec::with_capacity(rows), Vec::with_capacity(rows));
        for (case_id, a) in analysed() {
            for e in &a.eigen {
                let core = e.eigenvalues.iter().map(|z| (z, false));
                let side = e.neutral_eigenvalues.iter().map(|z| (z, true));
                for (z, is_neutral) in core.chain(side).filter(|(z, _)| z.im >= 0.0) {
                    // In z the s-plane columns hold the equivalent s = ln z / T (z = 0, a pure
                    // delay, is s = −∞: infinitely fast and fully damped).
                    let (s, w, zt) = match a.sample_period_s {
                        None => {
                            let (w, zt) = disperse_engine::modes::wn_zeta(*z);
                            (*z, w, zt)
                        }
                        Some(_) if z.norm() == 0.0 => {
                            (faer::c64::new(f64::NEG_INFINITY, 0.0), f64::INFINITY, 1.0)
                        }
                        Some(t) => {
                            let s = disperse_engine::zdomain::s_equivalent(*z, t);
                            let (w, zt) = disperse_engine::modes::wn_zeta(s);
                            (s, w, zt)
                        }
                    };
                    id.push(case_id);
                    cfg.push(e.config.name());
                    re.push(s.re);
                    im.push(s.im);
                    wn.push(w);
                    zeta.push(zt);
                    zre.push(a.sample_period_s.map(|_| z.re));
                    zim.push(a.sample_period_s.map(|_| z.im));
                    neutral.push(is_neutral);
                }
            }
        }
        let n = id.len();
        let cols: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from(id)),
            domain_col(n),
            cfg.column(),
            Arc::new(Float64Array::from(re)),
            Arc::new(Float64Array::from(im)),
            Arc::new(Float64Array::from(wn)),
            Arc::new(Float64Array::from(zeta)),
            Arc::new(BooleanArray::from(neutral)),
            f64_col(zre),
            f64_col(zim),
        ];
        out.push(("eigenvalues".to_owned(), batch("eigenvalues", cols)));
    }
    out
}

/// zstd at its fast level −4 with the floating-point columns byte-stream split (each value's
/// eight bytes spread over eight streams, so the exponent bytes, which repeat, compress
/// together). Against plain values at level 1, measured on the built-in dispersions (256
/// cases): flex-model parts 6 % smaller (9.7 against 10.3 kB a case), rigid ones 1 % smaller,
/// for 21 % fewer instructions encoding them (145 k against 183 k a rigid case); levels −1 to
/// −3 gave larger parts for more work, level 1 with the split 8 % smaller ones for 2 % more.
/// Dictionary encoding only for the string columns (`config`, `loop`, …), whose few distinct
/// values it suits; a dictionary of floats that never repeat is built only to be abandoned,
/// and the attempt left the parts 18 % larger.
fn writer_properties(schema: &Schema) -> WriterProperties {
    let mut props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(
            ZstdLevel::try_new(-4).expect("valid level"),
        ))
        .set_dictionary_enabled(false)
        .set_statistics_enabled(EnabledStatistics::Page)
        .set_created_by(format!("disperse {}", env!("CARGO_PKG_VERSION")));
    for f in schema.fields() {
        let column = ColumnPath::from(f.name().as_str());
        match f.data_type() {
            DataType::Utf8 | DataType::Dictionary(..) => {
                props = props.set_column_dictionary_enabled(column, true);
            }
            DataType::Float64 => {
                props = props.set_column_encoding(column, Encoding::BYTE_STREAM_SPLIT);
            }
            _ => {}
        }
    }
    props.build()
}

/// `batch` as a Parquet file in memory (zstd, page statistics), `metadata` as the file's
/// key–value pairs (see [`PartEncoder`]).
pub fn encode_parquet(batch: &RecordBatch, metadata: &[(String, String)]) -> io::Result<Vec<u8>> {
    // Room for the whole file (the arrays in memory bound it), so the buffer never regrows.
    let mut part = PartEncoder::new(batch.schema(), metadata, batch.get_array_memory_size())?;
    part.write(batch)?;
    part.finish()
}

/// One Parquet file encoded in memory as its rows arrive, one or more record batches (zstd,
/// page statistics, one row group).
///
/// The Arrow schema is not stored beside the Parquet one: every column type here reads back
/// from the Parquet schema alone as it is in [`schema`], and the dictionary-built name columns
/// read back as the plain strings they are (pyarrow would otherwise hand them out as
/// dictionaries, and the dataset's layout check would see another type).
pub struct PartEncoder {
    writer: ArrowWriter<Vec<u8>>,
    schema: SchemaRef,
    /// Per column: a floating-point column that has held no NaN so far.
    nan_free: Vec<bool>,
    rows: usize,
}

impl PartEncoder {
    /// `capacity`: bytes to reserve for the file.
    pub fn new(
        schema: SchemaRef,
        metadata: &[(String, String)],
        capacity: usize,
    ) -> io::Result<PartEncoder> {
        let mut props = writer_properties(&schema).into_builder();
        if !metadata.is_empty() {
            props = props.set_key_value_metadata(Some(
                metadata
                    .iter()
                    .map(|(k, v)| KeyValue::new(k.clone(), v.clone()))
                    .collect(),
            ));
        }
        let options = ArrowWriterOptions::new()
            .with_properties(props.build())
            .with_skip_arrow_metadata(true);
        let writer = ArrowWriter::try_new_with_options(
            Vec::with_capacity(capacity),
            schema.clone(),
            options,
        )
        .map_err(io::Error::other)?;
        let nan_free = schema
            .fields()
            .iter()
            .map(|f| f.data_type() == &DataType::Float64)
            .collect();
        Ok(PartEncoder {
            writer,
            schema,
            nan_free,
            rows: 0,
        })
    }

    /// Appends the rows of `batch` (of the encoder's schema).
    pub fn write(&mut self, batch: &RecordBatch) -> io::Result<()> {
        for (free, col) in self.nan_free.iter_mut().zip(batch.columns()) {
            if *free {
                *free = col
                    .as_any()
                    .downcast_ref::<Float64Array>()
                    .is_some_and(|a| a.iter().flatten().all(|v| !v.is_nan()));
            }
        }
        self.rows += batch.num_rows();
        self.writer.write(batch).map_err(io::Error::other)
    }

    /// Rows written so far.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// The complete file.
    pub fn finish(self) -> io::Result<Vec<u8>> {
        let mut bytes = self.writer.into_inner().map_err(io::Error::other)?;
        declare_float_columns_type_ordered(&mut bytes, &self.schema, &self.nan_free);
        Ok(bytes)
    }
}

/// The five tables' parts of one batch of cases, encoded as the cases arrive (in case order,
/// in any number of pieces): the runner hands the cases over in chunks and drops each chunk's
/// analyses once they are encoded, so a batch need not be held whole.
pub struct BatchParts {
    params: Vec<String>,
    domain: &'static str,
    parts: Vec<(&'static str, PartEncoder)>,
}

impl BatchParts {
    pub fn new(params: &[String], domain: &'static str) -> io::Result<BatchParts> {
        let parts = TABLES
            .iter()
            .map(|&t| Ok((t, PartEncoder::new(batch_schema(t, params), &[], 0)?)))
            .collect::<io::Result<_>>()?;
        Ok(BatchParts {
            params: params.to_vec(),
            domain,
            parts,
        })
    }

    /// Appends the rows of the next cases of the batch.
    pub fn append(&mut self, records: &[CaseRecord]) -> io::Result<()> {
        let batches = record_batches(&self.params, self.domain, records);
        for ((table, part), (name, rb)) in self.parts.iter_mut().zip(batches) {
            debug_assert_eq!(*table, name);
            part.write(&rb)?;
        }
        Ok(())
    }

    /// Each table's part: (table, file bytes, rows), in [`TABLES`] order.
    pub fn finish(self) -> io::Result<Vec<(&'static str, Vec<u8>, usize)>> {
        self.parts
            .into_iter()
            .map(|(table, part)| {
                let rows = part.rows();
                Ok((table, part.finish()?, rows))
            })
            .collect()
    }
}

/// Marks the statistics of the floating-point columns that hold no NaN as
/// `TypeDefinedOrder` in the file footer, instead of the `IEEE754TotalOrder` this parquet
/// version always declares for floats.
///
/// Readers that predate the newer order (pyarrow 26, for one) treat it as unknown and ignore
/// every float column's min/max, so a filter such as `pm_deg < 30` could not skip a single
/// part. Without NaN the two orders give the same min and max (−0.0 and
/// +0.0 aside, which the type-defined order's reading rules allow for), so only the declared
/// order changes. Both orders are three bytes in the footer's compact Thrift
/// (`0x1C 00 00` and `0x2C 00 00`): the patch changes no length and no offset. Where the
/// footer does not end in the expected column-order list, the file is left as written (the
/// client test in `tests/sweep_clients.rs` checks that the statistics are visible).
fn declare_float_columns_type_ordered(bytes: &mut [u8], schema: &Schema, nan_free: &[bool]) {
    const TYPE_DEFINED: u8 = 0x1C; // field 1, struct
    const IEEE_754_TOTAL: u8 = 0x2C; // field 2, struct
    let n = schema.fields().len();
    if schema.fields().iter().any(|f| f.data_type().is_nested()) || bytes.len() < 12 {
        return;
    }
    let len = bytes.len();
    let meta_len = u32::from_le_bytes(bytes[len - 8..len - 4].try_into().unwrap()) as usize;
    if &bytes[len - 4..] != b"PAR1" || meta_len + 8 > len {
        return;
    }
    let meta = &mut bytes[len - 8 - meta_len..len - 8];
    // FileMetaData ends with field 7, `column_orders` (a list of n one-member unions, each
    // three bytes), right after field 6 (`created_by`, always set), and the struct's stop byte.
    let mut header = vec![0x19u8]; // field delta 1, type list
    if n < 15 {
        header.push(((n as u8) << 4) | 0x0C);
    } else {
        header.push(0xFC);
        let mut v = n;
        while v >= 0x80 {
            header.push((v as u8 & 0x7F) | 0x80);
            v >>= 7;
        }
        header.push(v as u8);
    }
    let Some(elems) = meta.len().checked_sub(1 + 3 * n) else {
        return;
    };
    let Some(start) = elems.checked_sub(header.len()) else {
        return;
    };
    let shaped = meta[start..elems] == header[..]
        && meta[meta.len() - 1] == 0
        && meta[elems..meta.len() - 1]
            .chunks_exact(3)
            .all(|e| e[0] & 0x0F == 0x0C && e[0] >> 4 <= 3 && e[1] == 0 && e[2] == 0);
    debug_assert!(
        shaped,
        "unexpected Parquet footer layout: column orders not patched"
    );
    if !shaped {
        return;
    }
    for (i, &nan_free) in nan_free.iter().enumerate() {
        let e = elems + 3 * i;
        if nan_free && meta[e] == IEEE_754_TOTAL {
            meta[e] = TYPE_DEFINED;
        }
    }
}

/// Writes `batch` to `dir/rel` atomically through `storage` (see
/// [`crate::storage::write_atomic_with`]) and describes the part.
pub fn write_parquet_atomic(
    storage: &dyn Storage,
    dir: &Path,
    rel: &str,
    batch: &RecordBatch,
) -> io::Result<PartFile> {
    let path = dir.join(rel);
    let parent = path.parent().expect("part paths have a directory");
    storage
        .create_dir_all(parent)
        .map_err(|e| io::Error::new(e.kind(), format!("creating {}: {e}", parent.display())))?;
    let bytes = encode_parquet(batch, &[])?;
    crate::storage::write_atomic_with(storage, &path, |w| w.write_all(&bytes))?;
    Ok(part_file(rel, &bytes, batch.num_rows()))
}

/// Writes an encoded part atomically through `storage` to `dir` joined with the path
/// `part` describes (made by [`part_file`] from the same bytes, so they are hashed once).
pub fn write_part_bytes(
    storage: &dyn Storage,
    dir: &Path,
    part: PartFile,
    bytes: &[u8],
) -> io::Result<PartFile> {
    let path = dir.join(&part.path);
    let parent = path.parent().expect("part paths have a directory");
    storage
        .create_dir_all(parent)
        .map_err(|e| io::Error::new(e.kind(), format!("creating {}: {e}", parent.display())))?;
    crate::storage::write_atomic_with(storage, &path, |w| w.write_all(bytes))?;
    Ok(part)
}

/// The manifest's description of a part with these bytes at `rel` (`TABLE/NAME.parquet`).
pub fn part_file(rel: &str, bytes: &[u8], rows: usize) -> PartFile {
    PartFile {
        table: rel.split('/').next().unwrap_or_default().to_owned(),
        path: rel.to_owned(),
        bytes: bytes.len() as u64,
        rows: rows as u64,
        sha256: sha256_hex(bytes),
    }
}

/// Writes `text` to `path` atomically on the real disk (temporary name, fsync, rename, fsync
/// of the directory).
pub fn write_atomic(path: &Path, text: &[u8]) -> io::Result<()> {
    crate::storage::write_atomic_with(&Disk, path, |w| w.write_all(text))
}

/// Size and SHA-256 (hex) of a file.
pub fn hash_file(path: &Path) -> io::Result<(u64, String)> {
    let mut f = File::open(path)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    let mut bytes = 0u64;
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        bytes += n as u64;
        h.update(&buf[..n]);
    }
    Ok((bytes, hex(&h.finalize())))
}

/// SHA-256 of bytes, lower-case hex.
pub fn sha256_hex(data: &[u8]) -> String {
    hex(&Sha256::digest(data))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Reads every row of a Parquet file.
pub fn read_parquet(path: &Path) -> io::Result<Vec<RecordBatch>> {
    let file = File::open(path)
        .map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .and_then(|b| b.build())
        .map_err(|e| io::Error::other(format!("{}: {e}", path.display())))?;
    reader
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| io::Error::other(format!("{}: {e}", path.display())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use parquet::basic::{ColumnOrder, SortOrder};
    use parquet::file::reader::{FileReader, SerializedFileReader};

    /// The footer declares the type-defined order for NaN-free float columns, keeps the
    /// total order for a column holding a NaN, and still parses, with the same statistics.
    #[test]
    fn float_columns_without_nan_are_declared_type_ordered() {
        // More than 14 columns: the list header takes its long form.
        let mut fields = vec![Field::new("with_nan", DataType::Float64, true)];
        let mut cols: Vec<ArrayRef> = vec![Arc::new(Float64Array::from(vec![
            Some(1.0),
            Some(f64::NAN),
            None,
        ]))];
        for i in 0..15 {
            fields.push(Field::new(format!("x{i}"), DataType::Float64, true));
            cols.push(Arc::new(Float64Array::from(vec![
                Some(-0.0),
                None,
                Some(i as f64),
            ])));
        }
        fields.push(Field::new("name", DataType::Utf8, false));
        cols.push(Arc::new(StringArray::from(vec!["a", "b", "c"])));
        let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).unwrap();
        let bytes = encode_parquet(&batch, &[]).unwrap();
        let reader = SerializedFileReader::new(bytes::Bytes::from(bytes)).unwrap();
        let orders = reader.metadata().file_metadata().column_orders().unwrap();
        assert_eq!(orders[0], ColumnOrder::IEEE_754_TOTAL_ORDER);
        for o in &orders[1..16] {
            assert_eq!(*o, ColumnOrder::TYPE_DEFINED_ORDER(SortOrder::SIGNED));
        }
        assert_eq!(
            orders[16],
            ColumnOrder::TYPE_DEFINED_ORDER(SortOrder::UNSIGNED)
        );
        let stats = reader
            .metadata()
            .row_group(0)
            .column(15)
            .statistics()
            .unwrap();
        match stats {
            parquet::file::statistics::Statistics::Double(s) => {
                assert_eq!((s.min_opt(), s.max_opt()), (Some(&-0.0), Some(&14.0)));
            }
            other => panic!("{other:?}"),
        }
    }
}
