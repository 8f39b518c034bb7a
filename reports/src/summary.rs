//! The summary of a results dataset, read back from its Parquet parts: worst margins per
//! configuration and loop, predicted limit cycles, unstable and failed cases.

use std::collections::BTreeMap;
use std::io;
use std::path::Path;

use arrow_array::{Array, BooleanArray, Float64Array, RecordBatch, StringArray, UInt64Array};
use disperse_engine::control::{LoopId, ALL_LOOPS, CONFIGS};

use crate::results::read_parquet;

/// The worst value of a margin and the case it came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Worst {
    pub value: f64,
    pub case_id: u64,
}

fn keep_min(slot: &mut Option<Worst>, value: Option<f64>, case_id: u64) {
    if let Some(v) = value.filter(|v| !v.is_nan()) {
        if slot.is_none_or(|w| v < w.value) {
            *slot = Some(Worst { value: v, case_id });
        }
    }
}

fn keep_max(slot: &mut Option<Worst>, value: Option<f64>, case_id: u64) {
    if let Some(v) = value.filter(|v| !v.is_nan()) {
        if slot.is_none_or(|w| v > w.value) {
            *slot = Some(Worst { value: v, case_id });
        }
    }
}

/// Worst margins of one loop in one configuration over the dataset.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LoopSummary {
    pub rows: u64,
    /// Smallest phase margin (signed), degrees.
    pub pm_deg: Option<Worst>,
    /// Smallest upper gain margin, dB (+∞ when every case's is infinite).
    pub gm_high_db: Option<Worst>,
    /// Lower gain margin closest to 0 dB (the largest, as these are negative), dB.
    pub gm_low_db: Option<Worst>,
    /// Smallest delay margin, s.
    pub dm_s: Option<Worst>,
    /// Smallest flex gain margin, dB.
    pub flex_gm_db: Option<Worst>,
    /// Cases with no gain crossover (no phase or delay margin).
    pub no_gain_crossover: u64,
}

/// Limit-cycle predictions of one RCS loop in one configuration.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CycleSummary {
    pub rows: u64,
    pub predicted: u64,
    /// Cases whose reported cycle is stable (a sustained oscillation).
    pub stable: u64,
    /// Largest amplitude of a predicted cycle (demand units).
    pub max_amplitude: Option<Worst>,
    /// Smallest describing-function gain margin among cases without a cycle, dB.
    pub df_gain_margin_db: Option<Worst>,
}

/// What `disperse sweep` prints at the end.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Summary {
    pub cases: u64,
    pub failed: u64,
    /// The first failures by case id: (case_id, error).
    pub failures: Vec<(u64, String)>,
    /// Closed-loop unstable cases per configuration name.
    pub unstable: BTreeMap<String, u64>,
    /// Per (configuration, loop) in the order of `CONFIGS` × `ALL_LOOPS`.
    pub loops: Vec<((String, String), LoopSummary)>,
    pub cycles: Vec<((String, String), CycleSummary)>,
}

/// How many failures a summary lists.
pub const LISTED_FAILURES: usize = 10;

fn col<'a, T: 'static>(b: &'a RecordBatch, name: &str, file: &Path) -> io::Result<&'a T> {
    b.column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "{}: column `{name}` is missing or has the wrong type",
                    file.display()
                ),
            )
        })
}

fn f64_at(a: &Float64Array, i: usize) -> Option<f64> {
    (!a.is_null(i)).then(|| a.value(i))
}

fn order_key(config: &str, lp: &str) -> (usize, usize) {
    let c = CONFIGS
        .iter()
        .position(|c| c.name() == config)
        .unwrap_or(usize::MAX);
    let l = ALL_LOOPS
        .iter()
        .position(|l: &LoopId| l.name() == lp)
        .unwrap_or(usize::MAX);
    (c, l)
}

/// Reads the listed part files (paths relative to `dir`, grouped by their table directory)
/// and summarises them.
pub fn summarise(dir: &Path, parts: &[String]) -> io::Result<Summary> {
    let mut s = Summary::default();
    let mut loops: BTreeMap<(String, String), LoopSummary> = BTreeMap::new();
    let mut cycles: BTreeMap<(String, String), CycleSummary> = BTreeMap::new();
    for rel in parts {
        let table = rel.split('/').next().unwrap_or("");
        let path = dir.join(rel);
        for b in read_parquet(&path)? {
            let id = col::<UInt64Array>(&b, "case_id", &path)?;
            match table {
                "cases" => {
                    let status = col::<StringArray>(&b, "status", &path)?;
                    let error = col::<StringArray>(&b, "error", &path)?;
                    for i in 0..b.num_rows() {
                        s.cases += 1;
                        if status.value(i) != "ok" {
                            s.failed += 1;
                            s.failures.push((id.value(i), error.value(i).to_owned()));
                        }
                    }
                    for c in CONFIGS {
                        let st = col::<BooleanArray>(&b, &format!("{}_stable", c.name()), &path)?;
                        let n = (0..b.num_rows())
                            .filter(|&i| !st.is_null(i) && !st.value(i))
                            .count() as u64;
                        *s.unstable.entry(c.name().to_owned()).or_default() += n;
                    }
                }
                "margins" => {
                    let cfg = col::<StringArray>(&b, "config", &path)?;
                    let lp = col::<StringArray>(&b, "loop", &path)?;
                    let pm = col::<Float64Array>(&b, "pm_deg", &path)?;
                    let gh = col::<Float64Array>(&b, "gm_high_db", &path)?;
                    let gl = col::<Float64Array>(&b, "gm_low_db", &path)?;
                    let dm = col::<Float64Array>(&b, "dm_s", &path)?;
                    let fx = col::<Float64Array>(&b, "flex_gm_db", &path)?;
                    for i in 0..b.num_rows() {
                        let k = id.value(i);
                        let e = loops
                            .entry((cfg.value(i).to_owned(), lp.value(i).to_owned()))
                            .or_default();
                        e.rows += 1;
                        keep_min(&mut e.pm_deg, f64_at(pm, i), k);
                        keep_min(&mut e.gm_high_db, f64_at(gh, i), k);
                        keep_max(&mut e.gm_low_db, f64_at(gl, i), k);
                        keep_min(&mut e.dm_s, f64_at(dm, i), k);
                        keep_min(&mut e.flex_gm_db, f64_at(fx, i), k);
                        if pm.is_null(i) {
                            e.no_gain_crossover += 1;
                        }
                    }
                }
                "limit_cycles" => {
                    let cfg = col::<StringArray>(&b, "config", &path)?;
                    let lp = col::<StringArray>(&b, "loop", &path)?;
                    let pred = col::<BooleanArray>(&b, "predicted", &path)?;
                    let stable = col::<BooleanArray>(&b, "stable_cycle", &path)?;
                    let amp = col::<Float64Array>(&b, "amplitude", &path)?;
                    let dgm = col::<Float64Array>(&b, "df_gain_margin_db", &path)?;
                    for i in 0..b.num_rows() {
                        let k = id.value(i);
                        let e = cycles
                            .entry((cfg.value(i).to_owned(), lp.value(i).to_owned()))
                            .or_default();
                        e.rows += 1;
                        if pred.value(i) {
                            e.predicted += 1;
                            if !stable.is_null(i) && stable.value(i) {
                                e.stable += 1;
                            }
                            keep_max(&mut e.max_amplitude, f64_at(amp, i), k);
                        } else {
                            keep_min(&mut e.df_gain_margin_db, f64_at(dgm, i).map(f64::abs), k);
                        }
                    }
                }
                _ => {}
            }
        }
    }
    s.failures.sort_by_key(|f| f.0);
    s.failures.truncate(LISTED_FAILURES);
    let mut l: Vec<_> = loops.into_iter().collect();
    l.sort_by_key(|((c, lp), _)| order_key(c, lp));
    s.loops = l;
    let mut c: Vec<_> = cycles.into_iter().collect();
    c.sort_by_key(|((c, lp), _)| order_key(c, lp));
    s.cycles = c;
    Ok(s)
}
