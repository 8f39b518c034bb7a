//! Time histories: a Parquet table (one float64 column per signal, zstd) and a small SVG
//! time-history plot.
//!
//! The Parquet file is encoded in memory and written with `results::write_atomic` (temporary
//! name, fsync, rename, fsync of the directory), so a reader never sees a half-written file.

use std::fmt::Write as _;
use std::io;
use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, Float64Array, RecordBatch};
use arrow_schema::{DataType, Field, Schema};

/// Why a time history could not be written.
#[derive(Debug)]
pub enum TimeseriesError {
    Io(io::Error),
    Parquet(String),
    Shape(String),
}

impl std::fmt::Display for TimeseriesError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TimeseriesError::Io(e) => write!(f, "{e}"),
            TimeseriesError::Parquet(e) => write!(f, "parquet: {e}"),
            TimeseriesError::Shape(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for TimeseriesError {}

impl From<io::Error> for TimeseriesError {
    fn from(e: io::Error) -> Self {
        TimeseriesError::Io(e)
    }
}

fn pq(e: impl std::fmt::Display) -> TimeseriesError {
    TimeseriesError::Parquet(e.to_string())
}

/// Writes `columns` (equal lengths) named `names` as one Parquet row group set, zstd
/// compressed, with `metadata` as key–value pairs of the file.
pub fn write_parquet(
    path: &Path,
    names: &[String],
    columns: &[Vec<f64>],
    metadata: &[(String, String)],
) -> Result<(), TimeseriesError> {
    if names.len() != columns.len() || names.is_empty() {
        return Err(TimeseriesError::Shape(format!(
            "{} names for {} columns",
            names.len(),
            columns.len()
        )));
    }
    let rows = columns[0].len();
    if let Some((n, c)) = names.iter().zip(columns).find(|(_, c)| c.len() != rows) {
        return Err(TimeseriesError::Shape(format!(
            "column {n} has {} rows, expected {rows}",
            c.len()
        )));
    }
    let schema = Arc::new(Schema::new(
        names
            .iter()
            .map(|n| Field::new(n, DataType::Float64, false))
            .collect::<Vec<_>>(),
    ));
    let arrays: Vec<ArrayRef> = columns
        .iter()
        .map(|c| Arc::new(Float64Array::from(c.clone())) as ArrayRef)
        .collect();
    let batch = RecordBatch::try_new(schema, arrays).map_err(pq)?;
    crate::results::write_atomic(path, &crate::results::encode_parquet(&batch, metadata)?)?;
    Ok(())
}

/// One curve of a time-history plot.
#[derive(Debug, Clone, Copy)]
pub struct Curve<'a> {
    pub label: &'a str,
    pub values: &'a [f64],
}

const COLORS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
];
/// The most points drawn per curve (min/max decimation per pixel column keeps the envelope of
/// pulse-modulated signals).
const MAX_COLUMNS: usize = 1200;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn nice_step(span: f64, intervals: f64) -> f64 {
    let raw = span / intervals;
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    let m = if f <= 1.0 {
        1.0
    } else if f <= 2.0 {
        2.0
    } else if f <= 5.0 {
        5.0
    } else {
        10.0
    };
    m * mag
}

fn fmt_tick(v: f64, step: f64) -> String {
    let dec = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    let s = format!("{v:.dec$}");
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

/// A standalone SVG of `curves` against `time_s` (seconds), with a y-axis title.
pub fn time_history_svg(title: &str, y_label: &str, time_s: &[f64], curves: &[Curve]) -> String {
    let (w, h) = (760.0, 380.0);
    let (x0, x1, y0, y1) = (80.0, 740.0, 40.0, 320.0);
    let n = time_s.len();
    let (t_lo, t_hi) = (
        time_s.first().copied().unwrap_or(0.0),
        time_s.last().copied().unwrap_or(1.0),
    );
    let t_hi = if t_hi > t_lo { t_hi } else { t_lo + 1.0 };
    let finite = curves
        .iter()
        .flat_map(|c| c.values.iter().copied())
        .filter(|v| v.is_finite());
    let (mut lo, mut hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if !lo.is_finite() {
        (lo, hi) = (-1.0, 1.0);
    }
    if hi - lo < 1e-12 * lo.abs().max(1e-300) || hi - lo == 0.0 {
        let pad = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
        lo -= pad;
        hi += pad;
    }
    let ystep = nice_step(hi - lo, 6.0);
    let (lo, hi) = ((lo / ystep).floor() * ystep, (hi / ystep).ceil() * ystep);
    let px = |t: f64| x0 + (t - t_lo) / (t_hi - t_lo) * (x1 - x0);
    let py = |v: f64| y1 - (v - lo) / (hi - lo) * (y1 - y0);
    let mut o = String::new();
    let _ = write!(
        o,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = write!(o, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = write!(
        o,
        r#"<text x="{}" y="22" text-anchor="middle" font-size="14">{}</text>"#,
        (x0 + x1) / 2.0,
        esc(title)
    );
    // Grid and ticks.
    let mut v = lo;
    while v <= hi + 0.5 * ystep {
        let y = py(v);
        let _ = write!(
            o,
            r##"<line x1="{x0}" y1="{y:.1}" x2="{x1}" y2="{y:.1}" stroke="#dddddd"/><text x="{}" y="{:.1}" text-anchor="end">{}</text>"##,
            x0 - 6.0,
            y + 4.0,
            fmt_tick(v, ystep)
        );
        v += ystep;
    }
    let tstep = nice_step(t_hi - t_lo, 8.0);
    let mut t = (t_lo / tstep).ceil() * tstep;
    while t <= t_hi + 1e-9 * tstep {
        let x = px(t);
        let _ = write!(
            o,
            r##"<line x1="{x:.1}" y1="{y0}" x2="{x:.1}" y2="{y1}" stroke="#dddddd"/><text x="{x:.1}" y="{}" text-anchor="middle">{}</text>"##,
            y1 + 16.0,
            fmt_tick(t, tstep)
        );
        t += tstep;
    }
    let _ = write!(
        o,
        r##"<rect x="{x0}" y="{y0}" width="{}" height="{}" fill="none" stroke="#333333"/>"##,
        x1 - x0,
        y1 - y0
    );
    let _ = write!(
        o,
        r#"<text x="{}" y="{}" text-anchor="middle">time (s)</text>"#,
        (x0 + x1) / 2.0,
        y1 + 34.0
    );
    let _ = write!(
        o,
        r#"<text x="18" y="{}" text-anchor="middle" transform="rotate(-90 18 {})">{}</text>"#,
        (y0 + y1) / 2.0,
        (y0 + y1) / 2.0,
        esc(y_label)
    );
    // Curves: per pixel column, first/min/max/last sample, so pulses keep their envelope.
    for (ci, c) in curves.iter().enumerate() {
        let color = COLORS[ci % COLORS.len()];
        let m = n.min(c.values.len());
        let mut pts: Vec<(f64, f64)> = Vec::new();
        let per = m.div_ceil(MAX_COLUMNS).max(1);
        let mut k = 0;
        while k < m {
            let end = (k + per).min(m);
            let seg = &c.values[k..end];
            if per == 1 {
                pts.push((time_s[k], seg[0]));
            } else {
                let (imin, imax) = seg.iter().enumerate().fold((0, 0), |(a, b), (i, &v)| {
                    (
                        if v < seg[a] { i } else { a },
                        if v > seg[b] { i } else { b },
                    )
                });
                let (i1, i2) = (imin.min(imax), imin.max(imax));
                for i in [0, i1, i2, seg.len() - 1] {
                    pts.push((time_s[k + i], seg[i]));
                }
            }
            k = end;
        }
        let mut d = String::new();
        let mut pen = false;
        for (t, v) in pts {
            if !v.is_finite() {
                pen = false;
                continue;
            }
            let _ = write!(
                d,
                "{}{:.1},{:.1}",
                if pen { " L" } else { " M" },
                px(t),
                py(v)
            );
            pen = true;
        }
        if !d.is_empty() {
            let _ = write!(
                o,
                r#"<path d="{}" fill="none" stroke="{color}" stroke-width="1.2"/>"#,
                d.trim_start()
            );
        }
        let ly = y0 + 14.0 + 16.0 * ci as f64;
        let _ = write!(
            o,
            r#"<line x1="{}" y1="{:.1}" x2="{}" y2="{:.1}" stroke="{color}" stroke-width="2"/><text x="{}" y="{:.1}">{}</text>"#,
            x0 + 10.0,
            ly - 4.0,
            x0 + 30.0,
            ly - 4.0,
            x0 + 36.0,
            ly,
            esc(c.label)
        );
    }
    o.push_str("</svg>\n");
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use parquet::basic::Compression;
    use parquet::file::reader::{FileReader, SerializedFileReader};
    use std::fs::File;

    #[test]
    fn parquet_round_trip_with_zstd_and_metadata() {
        let dir = std::env::temp_dir().join(format!("disperse-ts-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("h.parquet");
        let names = vec!["time_s".to_string(), "x".to_string()];
        let t: Vec<f64> = (0..1000).map(|k| k as f64 * 0.01).collect();
        let x: Vec<f64> = t.iter().map(|s| s.sin()).collect();
        write_parquet(
            &path,
            &names,
            &[t.clone(), x.clone()],
            &[("note".into(), "test".into())],
        )
        .unwrap();
        let r = SerializedFileReader::new(File::open(&path).unwrap()).unwrap();
        let md = r.metadata();
        assert_eq!(md.file_metadata().num_rows(), 1000);
        // The file records the codec, not the level.
        assert!(matches!(
            md.row_group(0).column(1).compression(),
            Compression::ZSTD(_)
        ));
        let kv = md.file_metadata().key_value_metadata().unwrap();
        assert!(kv
            .iter()
            .any(|k| k.key == "note" && k.value.as_deref() == Some("test")));
        let b = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(
            File::open(&path).unwrap(),
        )
        .unwrap()
        .build()
        .unwrap()
        .next()
        .unwrap()
        .unwrap();
        let col = b.column(1).as_any().downcast_ref::<Float64Array>().unwrap();
        assert_eq!(col.value(123), x[123]);
        // No temporary file is left behind.
        let left: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(left.len(), 1, "{left:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn svg_is_well_formed_and_finite() {
        let t: Vec<f64> = (0..10000).map(|k| k as f64 * 0.01).collect();
        let x: Vec<f64> = t.iter().map(|s| (3.0 * s).sin()).collect();
        let y = vec![f64::NAN; t.len()];
        let svg = time_history_svg(
            "a <title>",
            "y",
            &t,
            &[
                Curve {
                    label: "x",
                    values: &x,
                },
                Curve {
                    label: "nan",
                    values: &y,
                },
            ],
        );
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(!svg.contains("NaN") && !svg.contains("inf"));
        assert!(svg.contains("a &lt;title&gt;"));
        assert_eq!(svg.matches("<path").count(), 1);
    }
}
