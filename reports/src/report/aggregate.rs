//! The two streaming passes over a results dataset behind the report.
//!
//! Pass 1 reads `cases` (one row per case): statuses, failures, stability per
//! configuration, and the range of every swept parameter (the heatmap axes). Pass 2 reads,
//! batch by batch, the parts of `cases`, `margins`, `limit_cycles` and `eigenvalues` that
//! hold the same cases, and folds them into fixed-size accumulators ([`super::stats`]).
//! `crossovers` is not read. Batches are spread over threads (each with its own
//! accumulators, merged at the end); at most one batch per thread is in memory, so memory
//! does not depend on the number of cases.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;

use arrow_array::{Array, BooleanArray, Float64Array, RecordBatch, StringArray, UInt64Array};
use disperse_engine::control::{Config, LoopId, CONFIGS};

use super::stats::{
    bin, keep, merge_extreme, Corr, Edges, Extreme, Grid2, MetricAgg, PairGrid, TopK,
    MARGIN_METRICS,
};
use crate::dataset::{Dataset, DatasetError, TablePart};

/// Cells per axis of a parameter-pair heatmap.
pub const HEATMAP_BINS: usize = 20;
/// Parameters (in spec order) whose pairs get heatmap grids; a sweep of more parameters has
/// its heatmaps drawn from the pairs of the first ones (the report says so).
pub const MAX_HEATMAP_PARAMS: usize = 24;
/// Rows of each worst-case table.
pub const WORST_CASES: usize = 10;
/// Failed cases listed by id and error (all are counted).
pub const LISTED_FAILURES: usize = 20;
/// Eigenvalue density grid: cells along Re and along Im (the map shows the occupied part,
/// merged into at most 120 × 60 cells).
pub const EIG_NX: usize = 480;
pub const EIG_NY: usize = 240;
/// The eigenvalue axes are `asinh(v / EIG_PIVOT)`: linear within ±0.01 1/s, logarithmic
/// beyond, so slow modes near the imaginary axis and fast ones both show.
pub const EIG_PIVOT: f64 = 0.01;
/// Ranges of Re λ and Im λ of the density grid, 1/s (outside: counted, not drawn).
pub const EIG_RE: (f64, f64) = (-1.0e4, 1.0e2);
pub const EIG_IM: (f64, f64) = (0.0, 1.0e4);

/// The eigenvalue axis coordinate of `v` (see [`EIG_PIVOT`]).
pub fn slog(v: f64) -> f64 {
    (v / EIG_PIVOT).asinh()
}

/// Every (configuration, loop) of the margins table, in report order.
pub fn loop_keys() -> Vec<(Config, LoopId)> {
    CONFIGS
        .iter()
        .flat_map(|&c| c.loops().into_iter().map(move |l| (c, l)))
        .collect()
}

/// Every (configuration, RCS loop) of the limit-cycle table.
pub fn cycle_keys() -> Vec<(Config, LoopId)> {
    loop_keys()
        .into_iter()
        .filter(|(c, l)| *c != Config::AeroOnly && l.is_rcs())
        .collect()
}

/// One loop of one configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopAgg {
    pub config: Config,
    pub lp: LoopId,
    pub rows: u64,
    /// In the order of [`MARGIN_METRICS`].
    pub metrics: Vec<MetricAgg>,
}

/// Limit-cycle predictions of one RCS loop in one configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct CycleAgg {
    pub config: Config,
    pub lp: LoopId,
    pub rows: u64,
    pub predicted: u64,
    /// Predicted cycles that are stable (sustained oscillations).
    pub stable: u64,
    pub max_amplitude: Option<Extreme>,
    /// Among cases without a cycle: the smallest |df_gain_margin_db| (finite).
    pub min_df_gm: Option<Extreme>,
    /// Cases without a cycle where no gain change creates one (+∞).
    pub df_gm_inf: u64,
}

/// Closed-loop stability of one configuration (from `cases`).
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigAgg {
    pub config: Config,
    pub stable: u64,
    pub unstable: u64,
    /// Cases without a value (failed).
    pub null: u64,
    pub max_real: Option<Extreme>,
    pub min_zeta: Option<Extreme>,
}

/// Eigenvalues of one configuration (from `eigenvalues`).
#[derive(Debug, Clone, PartialEq)]
pub struct EigenAgg {
    pub config: Config,
    pub rows: u64,
    /// Eigenvalues of states that cannot influence the loops: counted, not drawn.
    pub neutral: u64,
    /// Density of the other eigenvalues over (slog Re, slog Im).
    pub grid: Grid2,
    /// The rightmost non-neutral eigenvalue's real part and its case.
    pub max_re: Option<Extreme>,
}

/// One swept parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamAgg {
    pub path: String,
    pub nominal: f64,
    pub min: f64,
    pub max: f64,
    /// Against the case's worst phase margin and worst upper gain margin.
    pub corr_pm: Corr,
    pub corr_gm: Corr,
}

/// A case as the worst-case tables show it.
#[derive(Debug, Clone, PartialEq)]
pub struct CaseWorst {
    /// Smallest phase margin over every loop and configuration, and where (index into
    /// [`loop_keys`]).
    pub pm: Option<(f64, usize)>,
    /// Smallest finite upper gain margin, and where.
    pub gm: Option<(f64, usize)>,
    /// Closed loop unstable, per configuration (in `CONFIGS` order).
    pub unstable: [bool; 3],
    /// Predicted limit cycles (rows of `limit_cycles` with `predicted`).
    pub cycles: u32,
    pub params: Vec<f64>,
}

/// Parameter-pair grids of the two per-case worst margins.
#[derive(Debug, Clone, PartialEq)]
pub struct Heatmaps {
    /// Index pairs (i < j) into the parameters.
    pub pairs: Vec<(usize, usize)>,
    pub pm: Vec<PairGrid>,
    pub gm: Vec<PairGrid>,
    /// Failed cases per cell, per pair.
    pub failed: Vec<Vec<u32>>,
    /// Parameters considered (the first `params_used`).
    pub params_used: usize,
}

/// Everything the report shows that comes from the dataset.
#[derive(Debug, Clone)]
pub struct Aggregate {
    pub dir: PathBuf,
    pub spec_name: String,
    pub vehicle: String,
    pub engine_version: String,
    /// The `analysis` object of the first manifest.
    pub analysis: serde_json::Value,
    pub cases_total: u64,
    /// Cases the manifests list as done.
    pub cases_listed: u64,
    pub shard_count: u64,
    pub manifests: Vec<(String, String)>,
    pub gaps: Vec<String>,
    /// Rows of `cases`, of them `ok` and failed.
    pub rows: u64,
    pub ok: u64,
    pub failed: u64,
    /// The first failures by case id.
    pub failures: Vec<(u64, String)>,
    pub configs: Vec<ConfigAgg>,
    pub loops: Vec<LoopAgg>,
    pub cycles: Vec<CycleAgg>,
    pub eigen: Vec<EigenAgg>,
    pub params: Vec<ParamAgg>,
    pub heatmaps: Heatmaps,
    pub worst_pm: TopK<CaseWorst>,
    pub worst_gm: TopK<CaseWorst>,
    /// Analysed cases with no phase margin in any loop (no gain crossover anywhere).
    pub no_pm_cases: u64,
    /// Analysed cases whose every upper gain margin is +∞.
    pub inf_gm_cases: u64,
}

impl Aggregate {
    /// The loop aggregate of (config, loop).
    pub fn loop_agg(&self, config: Config, lp: LoopId) -> Option<&LoopAgg> {
        self.loops.iter().find(|l| l.config == config && l.lp == lp)
    }
}

fn col<'a, T: 'static>(
    b: &'a RecordBatch,
    name: &str,
    part: &TablePart,
    ds: &Dataset,
) -> Result<&'a T, DatasetError> {
    b.column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| DatasetError {
            path: ds.dir.join(&part.file.path),
            message: format!("column `{name}` is missing or has the wrong type"),
        })
}

fn f64_at(a: &Float64Array, i: usize) -> Option<f64> {
    (!a.is_null(i)).then(|| a.value(i))
}

fn bool_at(a: &BooleanArray, i: usize) -> Option<bool> {
    (!a.is_null(i)).then(|| a.value(i))
}

fn bad_value(ds: &Dataset, part: &TablePart, what: &str, v: &str) -> DatasetError {
    DatasetError {
        path: ds.dir.join(&part.file.path),
        message: format!("unknown {what} `{v}`"),
    }
}

/// Pass 1: `cases`.
struct CasesPass {
    rows: u64,
    ok: u64,
    failed: u64,
    failures: Vec<(u64, String)>,
    configs: Vec<ConfigAgg>,
    ranges: Vec<(f64, f64)>,
}

fn cases_pass(ds: &Dataset) -> Result<CasesPass, DatasetError> {
    let mut p = CasesPass {
        rows: 0,
        ok: 0,
        failed: 0,
        failures: Vec::new(),
        configs: CONFIGS
            .iter()
            .map(|&config| ConfigAgg {
                config,
                stable: 0,
                unstable: 0,
                null: 0,
                max_real: None,
                min_zeta: None,
            })
            .collect(),
        ranges: vec![(f64::INFINITY, f64::NEG_INFINITY); ds.params.len()],
    };
    ds.scan("cases", None, |part, b| -> Result<(), DatasetError> {
        let id = col::<UInt64Array>(b, "case_id", part, ds)?;
        let status = col::<StringArray>(b, "status", part, ds)?;
        let error = col::<StringArray>(b, "error", part, ds)?;
        for i in 0..b.num_rows() {
            p.rows += 1;
            if status.value(i) == "ok" {
                p.ok += 1;
            } else {
                p.failed += 1;
                let k = id.value(i);
                if p.failures.len() < LISTED_FAILURES || p.failures.last().is_some_and(|f| k < f.0)
                {
                    let e = if error.is_null(i) { "" } else { error.value(i) };
                    p.failures.push((k, e.to_owned()));
                    p.failures.sort_by_key(|f| f.0);
                    p.failures.truncate(LISTED_FAILURES);
                }
            }
        }
        for (j, path) in ds.params.iter().enumerate() {
            let x = col::<Float64Array>(b, path, part, ds)?;
            let r = &mut p.ranges[j];
            for v in x.values().iter().filter(|v| v.is_finite()) {
                r.0 = r.0.min(*v);
                r.1 = r.1.max(*v);
            }
        }
        for c in &mut p.configs {
            let n = c.config.name();
            let st = col::<BooleanArray>(b, &format!("{n}_stable"), part, ds)?;
            let mr = col::<Float64Array>(b, &format!("{n}_max_real"), part, ds)?;
            let mz = col::<Float64Array>(b, &format!("{n}_min_zeta"), part, ds)?;
            for i in 0..b.num_rows() {
                let k = id.value(i);
                match bool_at(st, i) {
                    Some(true) => c.stable += 1,
                    Some(false) => c.unstable += 1,
                    None => c.null += 1,
                }
                if let Some(v) = f64_at(mr, i) {
                    keep(&mut c.max_real, v, k, true);
                }
                if let Some(v) = f64_at(mz, i) {
                    keep(&mut c.min_zeta, v, k, false);
                }
            }
        }
        Ok(())
    })?;
    Ok(p)
}

/// Pass 2 accumulators of one thread.
#[derive(Clone)]
struct Fold {
    loops: Vec<LoopAgg>,
    cycles: Vec<CycleAgg>,
    eigen: Vec<EigenAgg>,
    corr_pm: Vec<Corr>,
    corr_gm: Vec<Corr>,
    heat: Heatmaps,
    worst_pm: TopK<CaseWorst>,
    worst_gm: TopK<CaseWorst>,
    no_pm_cases: u64,
    inf_gm_cases: u64,
    /// Cell edges of the eigenvalue grids in Re and Im (1/s).
    eig_x: Edges,
    eig_y: Edges,
}

/// slog⁻¹.
fn unslog(u: f64) -> f64 {
    u.sinh() * EIG_PIVOT
}

impl Fold {
    fn new(params: usize) -> Fold {
        let used = params.min(MAX_HEATMAP_PARAMS);
        let pairs: Vec<(usize, usize)> = (0..used)
            .flat_map(|i| (i + 1..used).map(move |j| (i, j)))
            .collect();
        let cells = HEATMAP_BINS * HEATMAP_BINS;
        Fold {
            loops: loop_keys()
                .into_iter()
                .map(|(config, lp)| LoopAgg {
                    config,
                    lp,
                    rows: 0,
                    metrics: MARGIN_METRICS.iter().map(MetricAgg::new).collect(),
                })
                .collect(),
            cycles: cycle_keys()
                .into_iter()
                .map(|(config, lp)| CycleAgg {
                    config,
                    lp,
                    rows: 0,
                    predicted: 0,
                    stable: 0,
                    max_amplitude: None,
                    min_df_gm: None,
                    df_gm_inf: 0,
                })
                .collect(),
            eigen: CONFIGS
                .iter()
                .map(|&config| EigenAgg {
                    config,
                    rows: 0,
                    neutral: 0,
                    grid: Grid2::new(
                        EIG_NX,
                        EIG_NY,
                        (slog(EIG_RE.0), slog(EIG_RE.1)),
                        (slog(EIG_IM.0), slog(EIG_IM.1)),
                    ),
                    max_re: None,
                })
                .collect(),
            corr_pm: vec![Corr::default(); params],
            corr_gm: vec![Corr::default(); params],
            heat: Heatmaps {
                pm: vec![PairGrid::new(cells); pairs.len()],
                gm: vec![PairGrid::new(cells); pairs.len()],
                failed: vec![vec![0; cells]; pairs.len()],
                pairs,
                params_used: used,
            },
            worst_pm: TopK::new(WORST_CASES),
            worst_gm: TopK::new(WORST_CASES),
            no_pm_cases: 0,
            inf_gm_cases: 0,
            eig_x: Edges::new(slog(EIG_RE.0), slog(EIG_RE.1), EIG_NX, unslog),
            eig_y: Edges::new(slog(EIG_IM.0), slog(EIG_IM.1), EIG_NY, unslog),
        }
    }

    fn merge(&mut self, o: &Fold) {
        for (a, b) in self.loops.iter_mut().zip(&o.loops) {
            a.rows += b.rows;
            for (x, y) in a.metrics.iter_mut().zip(&b.metrics) {
                x.merge(y);
            }
        }
        for (a, b) in self.cycles.iter_mut().zip(&o.cycles) {
            a.rows += b.rows;
            a.predicted += b.predicted;
            a.stable += b.stable;
            a.df_gm_inf += b.df_gm_inf;
            merge_extreme(&mut a.max_amplitude, b.max_amplitude, true);
            merge_extreme(&mut a.min_df_gm, b.min_df_gm, false);
        }
        for (a, b) in self.eigen.iter_mut().zip(&o.eigen) {
            a.rows += b.rows;
            a.neutral += b.neutral;
            a.grid.merge(&b.grid);
            merge_extreme(&mut a.max_re, b.max_re, true);
        }
        for (a, b) in self.corr_pm.iter_mut().zip(&o.corr_pm) {
            a.merge(b);
        }
        for (a, b) in self.corr_gm.iter_mut().zip(&o.corr_gm) {
            a.merge(b);
        }
        for p in 0..self.heat.pairs.len() {
            self.heat.pm[p].merge(&o.heat.pm[p]);
            self.heat.gm[p].merge(&o.heat.gm[p]);
            for (a, b) in self.heat.failed[p].iter_mut().zip(&o.heat.failed[p]) {
                *a += b;
            }
        }
        self.worst_pm.merge(&o.worst_pm);
        self.worst_gm.merge(&o.worst_gm);
        self.no_pm_cases += o.no_pm_cases;
        self.inf_gm_cases += o.inf_gm_cases;
    }
}

/// Indices of (config, loop) names into [`loop_keys`] and [`cycle_keys`], looked up
/// without allocating.
struct KeyIndex {
    /// By configuration index (in `CONFIGS`) and loop index (in `ALL_LOOPS`).
    loops: [[Option<usize>; 7]; 3],
    cycles: [[Option<usize>; 7]; 3],
}

impl KeyIndex {
    fn new() -> KeyIndex {
        let table = |keys: Vec<(Config, LoopId)>| {
            let mut t = [[None; 7]; 3];
            for (i, (c, l)) in keys.into_iter().enumerate() {
                t[config_index(c)][l.index()] = Some(i);
            }
            t
        };
        KeyIndex {
            loops: table(loop_keys()),
            cycles: table(cycle_keys()),
        }
    }

    fn get(t: &[[Option<usize>; 7]; 3], config: &str, lp: &str) -> Option<usize> {
        let c = CONFIGS.iter().position(|c| c.name() == config)?;
        t[c][LoopId::from_name(lp)?.index()]
    }

    fn config(&self, name: &str) -> Option<usize> {
        CONFIGS.iter().position(|c| c.name() == name)
    }
}

fn config_index(c: Config) -> usize {
    CONFIGS.iter().position(|&x| x == c).expect("listed")
}

/// What one batch knows about each of its cases while it is folded.
struct BatchCase {
    worst: CaseWorst,
    gm_all_inf: bool,
    analysed: bool,
}

fn fold_batch(
    ds: &Dataset,
    keys: &KeyIndex,
    ranges: &[(f64, f64)],
    parts: &BTreeMap<&str, BTreeMap<u64, &TablePart>>,
    cases_part: &TablePart,
    f: &mut Fold,
) -> Result<(), DatasetError> {
    let first = cases_part.first_case;
    let part_of = |t: &str| parts.get(t).and_then(|m| m.get(&first)).copied();
    let stable_cols: Vec<String> = CONFIGS
        .iter()
        .map(|c| format!("{}_stable", c.name()))
        .collect();
    let mut cols: Vec<&str> = vec!["case_id", "status"];
    cols.extend(ds.params.iter().map(String::as_str));
    cols.extend(stable_cols.iter().map(String::as_str));
    let mut cases: HashMap<u64, BatchCase> = HashMap::new();
    for b in ds.read_part(cases_part, Some(&cols))? {
        let id = col::<UInt64Array>(&b, "case_id", cases_part, ds)?;
        let status = col::<StringArray>(&b, "status", cases_part, ds)?;
        let xs = ds
            .params
            .iter()
            .map(|p| col::<Float64Array>(&b, p, cases_part, ds))
            .collect::<Result<Vec<_>, _>>()?;
        let st = stable_cols
            .iter()
            .map(|c| col::<BooleanArray>(&b, c, cases_part, ds))
            .collect::<Result<Vec<_>, _>>()?;
        for i in 0..b.num_rows() {
            let mut unstable = [false; 3];
            for (u, s) in unstable.iter_mut().zip(&st) {
                *u = bool_at(s, i) == Some(false);
            }
            cases.insert(
                id.value(i),
                BatchCase {
                    worst: CaseWorst {
                        pm: None,
                        gm: None,
                        unstable,
                        cycles: 0,
                        params: xs.iter().map(|x| x.value(i)).collect(),
                    },
                    gm_all_inf: true,
                    analysed: status.value(i) == "ok",
                },
            );
        }
    }

    if let Some(part) = part_of("margins") {
        let mut cols = vec!["case_id", "config", "loop"];
        cols.extend(MARGIN_METRICS.iter().map(|m| m.column));
        for b in ds.read_part(part, Some(&cols))? {
            let id = col::<UInt64Array>(&b, "case_id", part, ds)?;
            let cfg = col::<StringArray>(&b, "config", part, ds)?;
            let lp = col::<StringArray>(&b, "loop", part, ds)?;
            let ms = MARGIN_METRICS
                .iter()
                .map(|m| col::<Float64Array>(&b, m.column, part, ds))
                .collect::<Result<Vec<_>, _>>()?;
            for i in 0..b.num_rows() {
                let k = id.value(i);
                let Some(li) = KeyIndex::get(&keys.loops, cfg.value(i), lp.value(i)) else {
                    let key = format!("{} {}", cfg.value(i), lp.value(i));
                    return Err(bad_value(ds, part, "configuration and loop", &key));
                };
                let agg = &mut f.loops[li];
                agg.rows += 1;
                for (m, a) in agg.metrics.iter_mut().zip(&ms) {
                    m.add(f64_at(a, i), k);
                }
                let Some(c) = cases.get_mut(&k) else {
                    return Err(bad_value(
                        ds,
                        part,
                        "case id (not in `cases`)",
                        &k.to_string(),
                    ));
                };
                if let Some(pm) = f64_at(ms[0], i).filter(|v| v.is_finite()) {
                    if c.worst.pm.is_none_or(|w| pm < w.0) {
                        c.worst.pm = Some((pm, li));
                    }
                }
                if let Some(gm) = f64_at(ms[1], i) {
                    if gm != f64::INFINITY {
                        c.gm_all_inf = false;
                    }
                    if gm.is_finite() && c.worst.gm.is_none_or(|w| gm < w.0) {
                        c.worst.gm = Some((gm, li));
                    }
                }
            }
        }
    }

    if let Some(part) = part_of("limit_cycles") {
        let cols = [
            "case_id",
            "config",
            "loop",
            "predicted",
            "stable_cycle",
            "amplitude",
            "df_gain_margin_db",
        ];
        for b in ds.read_part(part, Some(&cols))? {
            let id = col::<UInt64Array>(&b, "case_id", part, ds)?;
            let cfg = col::<StringArray>(&b, "config", part, ds)?;
            let lp = col::<StringArray>(&b, "loop", part, ds)?;
            let pred = col::<BooleanArray>(&b, "predicted", part, ds)?;
            let stable = col::<BooleanArray>(&b, "stable_cycle", part, ds)?;
            let amp = col::<Float64Array>(&b, "amplitude", part, ds)?;
            let dgm = col::<Float64Array>(&b, "df_gain_margin_db", part, ds)?;
            for i in 0..b.num_rows() {
                let k = id.value(i);
                let Some(ci) = KeyIndex::get(&keys.cycles, cfg.value(i), lp.value(i)) else {
                    let key = format!("{} {}", cfg.value(i), lp.value(i));
                    return Err(bad_value(ds, part, "configuration and RCS loop", &key));
                };
                let a = &mut f.cycles[ci];
                a.rows += 1;
                if pred.value(i) {
                    a.predicted += 1;
                    if bool_at(stable, i) == Some(true) {
                        a.stable += 1;
                    }
                    if let Some(v) = f64_at(amp, i) {
                        keep(&mut a.max_amplitude, v, k, true);
                    }
                    if let Some(c) = cases.get_mut(&k) {
                        c.worst.cycles += 1;
                    }
                } else if let Some(v) = f64_at(dgm, i) {
                    if v.is_infinite() {
                        a.df_gm_inf += 1;
                    } else {
                        keep(&mut a.min_df_gm, v.abs(), k, false);
                    }
                }
            }
        }
    }

    if let Some(part) = part_of("eigenvalues") {
        let cols = ["case_id", "config", "re", "im", "neutral"];
        for b in ds.read_part(part, Some(&cols))? {
            let id = col::<UInt64Array>(&b, "case_id", part, ds)?;
            let cfg = col::<StringArray>(&b, "config", part, ds)?;
            let re = col::<Float64Array>(&b, "re", part, ds)?;
            let im = col::<Float64Array>(&b, "im", part, ds)?;
            let neutral = col::<BooleanArray>(&b, "neutral", part, ds)?;
            // Rows come grouped by configuration: look the name up once per run of rows.
            let mut last: Option<(usize, usize)> = None;
            for i in 0..b.num_rows() {
                let ci = match last {
                    Some((start, ci)) if cfg.value(i) == cfg.value(start) => ci,
                    _ => {
                        let name = cfg.value(i);
                        let Some(ci) = keys.config(name) else {
                            return Err(bad_value(ds, part, "configuration", name));
                        };
                        last = Some((i, ci));
                        ci
                    }
                };
                let e = &mut f.eigen[ci];
                e.rows += 1;
                if neutral.value(i) {
                    e.neutral += 1;
                    continue;
                }
                let (x, y) = (re.value(i), im.value(i));
                match (f.eig_x.bin(x), f.eig_y.bin(y)) {
                    (Some(bx), Some(by)) => e.grid.counts[by * EIG_NX + bx] += 1,
                    _ => e.grid.outside += 1,
                }
                keep(&mut e.max_re, x, id.value(i), true);
            }
        }
    }

    // Per-case quantities: correlations, heatmaps, worst-case lists.
    let mut ids: Vec<u64> = cases.keys().copied().collect();
    ids.sort_unstable();
    for k in ids {
        let c = &cases[&k];
        let bins: Vec<Option<usize>> = c
            .worst
            .params
            .iter()
            .zip(ranges)
            .take(f.heat.params_used)
            .map(|(&x, &r)| bin(x, r, HEATMAP_BINS))
            .collect();
        let cell_of = |(i, j): (usize, usize)| Some(bins[j]? * HEATMAP_BINS + bins[i]?);
        if !c.analysed {
            for (p, &pair) in f.heat.pairs.iter().enumerate() {
                if let Some(cell) = cell_of(pair) {
                    f.heat.failed[p][cell] += 1;
                }
            }
            continue;
        }
        match c.worst.pm {
            Some((pm, _)) => {
                for (j, &x) in c.worst.params.iter().enumerate() {
                    f.corr_pm[j].add(x, pm);
                }
                for (p, &pair) in f.heat.pairs.iter().enumerate() {
                    if let Some(cell) = cell_of(pair) {
                        f.heat.pm[p].add(cell, pm);
                    }
                }
                if f.worst_pm.wants(pm, k) {
                    f.worst_pm.push(pm, k, c.worst.clone());
                }
            }
            None => f.no_pm_cases += 1,
        }
        match c.worst.gm {
            Some((gm, _)) => {
                for (j, &x) in c.worst.params.iter().enumerate() {
                    f.corr_gm[j].add(x, gm);
                }
                for (p, &pair) in f.heat.pairs.iter().enumerate() {
                    if let Some(cell) = cell_of(pair) {
                        f.heat.gm[p].add(cell, gm);
                    }
                }
                if f.worst_gm.wants(gm, k) {
                    f.worst_gm.push(gm, k, c.worst.clone());
                }
            }
            None => {
                if c.gm_all_inf {
                    f.inf_gm_cases += 1;
                }
            }
        }
    }
    Ok(())
}

/// Reads the dataset in two streaming passes (see the module doc) on up to `threads`
/// threads.
pub fn aggregate(ds: &Dataset, threads: usize) -> Result<Aggregate, DatasetError> {
    let p1 = cases_pass(ds)?;
    let keys = KeyIndex::new();
    let mut by_table: BTreeMap<&str, BTreeMap<u64, &TablePart>> = BTreeMap::new();
    for t in ["margins", "limit_cycles", "eigenvalues"] {
        by_table.insert(t, ds.parts(t).iter().map(|p| (p.first_case, p)).collect());
    }
    let batches = ds.parts("cases");
    let threads = threads.clamp(1, batches.len().max(1));
    let folds: Vec<Result<Fold, DatasetError>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let (keys, by_table, ranges) = (&keys, &by_table, &p1.ranges);
                s.spawn(move || {
                    let mut f = Fold::new(ds.params.len());
                    for part in batches.iter().skip(t).step_by(threads) {
                        fold_batch(ds, keys, ranges, by_table, part, &mut f)?;
                    }
                    Ok(f)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a report thread panicked"))
            .collect()
    });
    let mut total = Fold::new(ds.params.len());
    for f in folds {
        total.merge(&f?);
    }
    let first = &ds.manifests[0].1;
    Ok(Aggregate {
        dir: ds.dir.clone(),
        spec_name: first.spec.name.clone(),
        vehicle: format!("{} ({})", first.vehicle.name, first.vehicle.source),
        engine_version: first.engine_version.clone(),
        analysis: first.analysis.clone(),
        cases_total: ds.cases_total,
        cases_listed: ds.cases_done(),
        shard_count: ds.shard_count,
        manifests: ds
            .manifests
            .iter()
            .map(|(p, m)| {
                let name = p.file_name().map_or_else(
                    || p.display().to_string(),
                    |n| n.to_string_lossy().into_owned(),
                );
                (name, m.status.clone())
            })
            .collect(),
        gaps: ds.gaps(),
        rows: p1.rows,
        ok: p1.ok,
        failed: p1.failed,
        failures: p1.failures,
        configs: p1.configs,
        loops: total.loops,
        cycles: total.cycles,
        eigen: total.eigen,
        params: ds
            .params
            .iter()
            .enumerate()
            .map(|(j, path)| ParamAgg {
                path: path.clone(),
                nominal: first.parameters.get(j).map_or(f64::NAN, |p| p.nominal),
                min: p1.ranges[j].0,
                max: p1.ranges[j].1,
                corr_pm: total.corr_pm[j],
                corr_gm: total.corr_gm[j],
            })
            .collect(),
        heatmaps: total.heat,
        worst_pm: total.worst_pm,
        worst_gm: total.worst_gm,
        no_pm_cases: total.no_pm_cases,
        inf_gm_cases: total.inf_gm_cases,
    })
}
