//! Margin gates: a thresholds file turned into pass/fail over a results directory.
//!
//! The gate fails closed. Before any rule is judged, the dataset is opened and checked
//! ([`crate::dataset`]); a directory that cannot be trusted is an error, not a failed rule.
//! Cases planned but missing make the `results complete` check fail; failed cases make every
//! rule fail that does not allow them; a rule whose scope has no rows for some analysed case
//! fails. Each table is streamed once, a part at a time: memory is one part plus, per rule,
//! a few worst cases (and one number per case for percentile rules).

pub mod output;
pub mod thresholds;

use arrow_array::{
    Array, BooleanArray, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array,
};

use crate::dataset::{Dataset, DatasetError};
use disperse_engine::control::{ALL_LOOPS, CONFIGS};
pub use thresholds::{Bound, Metric, Null, Rule, Statistic, Table, Thresholds, METRICS};

/// Worst cases listed per failed rule.
pub const WORST_LISTED: usize = 5;

/// One case's value for a rule: the worst over the rule's rows of that case.
#[derive(Debug, Clone, PartialEq)]
pub struct CaseValue {
    pub case_id: u64,
    /// 1.0/0.0 for flags; `None` when the metric was not computed.
    pub value: Option<f64>,
    pub config: &'static str,
    /// Empty for a closed-loop (per-configuration) metric.
    pub lp: &'static str,
}

/// The outcome of one rule.
#[derive(Debug, Clone, PartialEq)]
pub struct RuleOutcome {
    pub name: String,
    pub scope: String,
    /// Analysed cases judged.
    pub cases: u64,
    /// Cases whose value breaks the bound.
    pub violating: u64,
    /// Cases with no value (metric not computed).
    pub unavailable: u64,
    /// The rule's value: the worst case (`all`, numbers), the number of violating cases
    /// (`all`, flags), the percentile, or the fraction of cases that hold.
    pub value: Option<f64>,
    /// For confidence rules: the confidence with which the fraction is shown.
    pub confidence: Option<f64>,
    /// The worst cases, worst first, with their parameter values (filled for failed rules).
    pub worst: Vec<(CaseValue, Vec<(String, f64)>)>,
    pub passed: bool,
    /// Why it failed, one line each.
    pub reasons: Vec<String>,
    /// Against `--baseline`: the baseline's value and how much worse this run is.
    pub baseline: Option<Option<f64>>,
    pub regression: Option<f64>,
}

/// The outcome of a gate.
#[derive(Debug, Clone, PartialEq)]
pub struct GateOutcome {
    pub name: String,
    pub cases_total: u64,
    pub cases_ok: u64,
    pub cases_failed: u64,
    /// Planned but not in the results.
    pub cases_missing: u64,
    /// Incompleteness, one line each (empty when complete).
    pub gaps: Vec<String>,
    /// A few failed cases with their errors.
    pub failures: Vec<(u64, String)>,
    pub rules: Vec<RuleOutcome>,
}

impl GateOutcome {
    pub fn complete(&self) -> bool {
        self.gaps.is_empty() && self.cases_missing == 0
    }

    pub fn passed(&self) -> bool {
        self.complete() && self.rules.iter().all(|r| r.passed)
    }
}

/// Why a gate could not be judged.
#[derive(Debug, thiserror::Error)]
pub enum GateError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
}

/// Per-rule accumulation while streaming.
struct Acc {
    cases: u64,
    violating: u64,
    unavailable: u64,
    /// Worst cases seen so far, worst first.
    worst: Vec<CaseValue>,
    /// Every case's value (percentile rules only).
    values: Vec<f64>,
}

impl Acc {
    fn new() -> Acc {
        Acc {
            cases: 0,
            violating: 0,
            unavailable: 0,
            worst: Vec::new(),
            values: Vec::new(),
        }
    }

    fn add(&mut self, rule: &Rule, v: CaseValue) {
        self.cases += 1;
        let Some(x) = v.value else {
            self.unavailable += 1;
            return;
        };
        if !rule.bound.holds(x) {
            self.violating += 1;
        }
        if matches!(rule.statistic, Statistic::Percentile(_)) {
            self.values.push(x);
        }
        let pos = self
            .worst
            .iter()
            .position(|w| rule.bound.worse(x, w.value.unwrap_or(x)))
            .unwrap_or(self.worst.len());
        if pos < WORST_LISTED {
            self.worst.insert(pos, v);
            self.worst.truncate(WORST_LISTED);
        }
    }
}

/// Linear-interpolation percentile of sorted `v` (numpy's default), `p` in 0–100.
pub fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let h = (sorted.len() - 1) as f64 * p / 100.0;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    let (a, b) = (sorted[lo], sorted[hi]);
    // Equal neighbours (±inf included) need no interpolation (inf − inf is NaN).
    Some(if a == b {
        a
    } else {
        a + (h - lo as f64) * (b - a)
    })
}

/// P(X ≤ k) for X ~ Binomial(n, q), summed in log space (n up to 10⁸ without underflow).
pub fn binomial_cdf(k: u64, n: u64, q: f64) -> f64 {
    if k >= n || q <= 0.0 {
        return 1.0;
    }
    if q >= 1.0 {
        return 0.0;
    }
    let (lq, lp) = (q.ln(), (1.0 - q).ln());
    let mut log_term = n as f64 * lp; // i = 0
    let mut terms = Vec::with_capacity(k as usize + 1);
    terms.push(log_term);
    for i in 0..k {
        log_term += ((n - i) as f64 / (i + 1) as f64).ln() + lq - lp;
        terms.push(log_term);
    }
    let top = terms.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let sum: f64 = terms.iter().map(|t| (t - top).exp()).sum();
    (top + sum.ln()).exp().min(1.0)
}

/// The confidence with which "at least `fraction` of the population holds" is shown by
/// `violating` of `n` sampled cases: 1 − P(X ≤ violating) for X ~ Binomial(n, 1 − fraction).
pub fn confidence_shown(violating: u64, n: u64, fraction: f64) -> f64 {
    1.0 - binomial_cdf(violating, n, 1.0 - fraction)
}

/// A configuration's name and the values of one metric column for it.
type ConfigColumn = (&'static str, Vec<Option<f64>>);

fn column<'a, T: 'static>(
    b: &'a RecordBatch,
    name: &str,
    table: &str,
) -> Result<&'a T, DatasetError> {
    b.column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| DatasetError {
            path: table.into(),
            message: format!("column `{name}` missing or of the wrong type"),
        })
}

/// Values of a numeric or boolean column as f64 (flags 1.0/0.0), nulls as `None`.
fn numbers(b: &RecordBatch, name: &str, table: &str) -> Result<Vec<Option<f64>>, DatasetError> {
    let c = b.column_by_name(name).ok_or_else(|| DatasetError {
        path: table.into(),
        message: format!("column `{name}` missing"),
    })?;
    let any = c.as_any();
    let get = |i: usize, f: &dyn Fn(usize) -> f64| if c.is_null(i) { None } else { Some(f(i)) };
    let n = b.num_rows();
    if let Some(a) = any.downcast_ref::<Float64Array>() {
        Ok((0..n).map(|i| get(i, &|i| a.value(i))).collect())
    } else if let Some(a) = any.downcast_ref::<BooleanArray>() {
        Ok((0..n)
            .map(|i| get(i, &|i| f64::from(u8::from(a.value(i)))))
            .collect())
    } else if let Some(a) = any.downcast_ref::<UInt32Array>() {
        Ok((0..n).map(|i| get(i, &|i| f64::from(a.value(i)))).collect())
    } else {
        Err(DatasetError {
            path: table.into(),
            message: format!("column `{name}` is not numeric"),
        })
    }
}

fn judge(metric: &Metric, raw: Option<f64>) -> Option<f64> {
    let v = match (raw, metric.null) {
        (Some(v), _) => v,
        (None, Null::Is(v)) => v,
        (None, Null::Unavailable) => return None,
    };
    Some(if metric.magnitude { v.abs() } else { v })
}

/// Keeps in `slot` the worse of it and `cv`; an unavailable value sticks (the case cannot
/// pass a rule whose metric it lacks).
fn keep_worse(rule: &Rule, slot: &mut Option<CaseValue>, cv: CaseValue) {
    let replace = match slot.as_ref().map(|w| w.value) {
        None => true,
        Some(None) => false,
        Some(Some(y)) => cv.value.is_none_or(|x| rule.bound.worse(x, y)),
    };
    if replace {
        *slot = Some(cv);
    }
}

/// What the cases table says about completeness, plus parameter lookup.
struct CaseScan {
    ok: u64,
    failed: u64,
    missing: u64,
    failures: Vec<(u64, String)>,
}

/// Evaluates `rules` over an opened dataset.
pub fn evaluate(ds: &Dataset, t: &Thresholds) -> Result<GateOutcome, GateError> {
    let mut accs: Vec<Acc> = t.rules.iter().map(|_| Acc::new()).collect();
    let scan = scan_cases(ds, t, &mut accs)?;
    let mut unread: Vec<&str> = vec!["crossovers", "eigenvalues"];
    for table in [Table::Margins, Table::LimitCycles] {
        let idx: Vec<usize> = (0..t.rules.len())
            .filter(|&i| t.rules[i].metric.table == table)
            .collect();
        if idx.is_empty() {
            unread.push(table.name());
            continue;
        }
        scan_loops(ds, t, table, &idx, &mut accs)?;
    }
    // Fail closed on the tables no rule reads too: a corrupt results directory never passes.
    ds.verify(&unread)?;
    let mut rules = Vec::new();
    for (rule, acc) in t.rules.iter().zip(accs) {
        rules.push(outcome(ds, rule, acc, &scan)?);
    }
    Ok(GateOutcome {
        name: t.name.clone(),
        cases_total: ds.cases_total,
        cases_ok: scan.ok,
        cases_failed: scan.failed,
        cases_missing: scan.missing,
        gaps: ds.gaps(),
        failures: scan.failures,
        rules,
    })
}

#[allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)] // parallel arrays indexed alike; negations that refuse NaN
fn scan_cases(ds: &Dataset, t: &Thresholds, accs: &mut [Acc]) -> Result<CaseScan, GateError> {
    let configs: Vec<&'static str> = CONFIGS.iter().map(|c| c.name()).collect();
    let mut seen = vec![0u64; ds.cases_total.div_ceil(64) as usize];
    let mut scan = CaseScan {
        ok: 0,
        failed: 0,
        missing: 0,
        failures: Vec::new(),
    };
    let rules: Vec<usize> = (0..t.rules.len())
        .filter(|&i| t.rules[i].metric.table == Table::Cases)
        .collect();
    ds.scan("cases", None, |part, b| -> Result<(), GateError> {
        let path = ds.dir.join(&part.file.path).display().to_string();
        let id = column::<UInt64Array>(b, "case_id", &path)?;
        let status = column::<StringArray>(b, "status", &path)?;
        let error = column::<StringArray>(b, "error", &path)?;
        // Per rule, the columns of its configurations, read once per batch.
        let mut cols: Vec<Vec<ConfigColumn>> = Vec::new();
        for &r in &rules {
            let mut per_config = Vec::new();
            for c in configs.iter().copied().filter(|c| t.rules[r].scopes(c, "")) {
                let name = format!("{c}_{}", t.rules[r].metric.column);
                per_config.push((c, numbers(b, &name, &path)?));
            }
            cols.push(per_config);
        }
        for i in 0..b.num_rows() {
            let k = id.value(i);
            if k >= ds.cases_total
                || part.shard != k % ds.shard_count
                || k < part.first_case
                || k > part.last_case
            {
                return Err(DatasetError {
                    path: path.clone().into(),
                    message: format!(
                        "case {k} does not belong in this part (cases {}..={} of shard {})",
                        part.first_case, part.last_case, part.shard
                    ),
                }
                .into());
            }
            let (w, bit) = ((k / 64) as usize, 1u64 << (k % 64));
            if seen[w] & bit != 0 {
                return Err(DatasetError {
                    path: path.clone().into(),
                    message: format!("case {k} appears twice in the results"),
                }
                .into());
            }
            seen[w] |= bit;
            if status.value(i) != "ok" {
                scan.failed += 1;
                if scan.failures.len() < WORST_LISTED {
                    scan.failures.push((k, error.value(i).to_owned()));
                }
                continue;
            }
            scan.ok += 1;
            for (j, &r) in rules.iter().enumerate() {
                let rule = &t.rules[r];
                let mut worst: Option<CaseValue> = None;
                for (c, values) in &cols[j] {
                    let cv = CaseValue {
                        case_id: k,
                        value: judge(&rule.metric, values[i]),
                        config: c,
                        lp: "",
                    };
                    keep_worse(rule, &mut worst, cv);
                }
                if let Some(w) = worst {
                    accs[r].add(rule, w);
                }
            }
        }
        Ok(())
    })?;
    let present: u64 = seen.iter().map(|w| u64::from(w.count_ones())).sum();
    scan.missing = ds.cases_total - present;
    Ok(scan)
}

#[allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)] // parallel arrays indexed alike; negations that refuse NaN
fn scan_loops(
    ds: &Dataset,
    t: &Thresholds,
    table: Table,
    idx: &[usize],
    accs: &mut [Acc],
) -> Result<(), GateError> {
    let mut cols: Vec<&str> = vec!["case_id", "config", "loop"];
    for &r in idx {
        if !cols.contains(&t.rules[r].metric.column) {
            cols.push(t.rules[r].metric.column);
        }
    }
    let configs: Vec<&'static str> = CONFIGS.iter().map(|c| c.name()).collect();
    let loops: Vec<&'static str> = ALL_LOOPS.iter().map(|l| l.name()).collect();
    // scope[j][config × loop]: whether rule idx[j] reads that row.
    let scope: Vec<Vec<bool>> = idx
        .iter()
        .map(|&r| {
            let mut v = Vec::new();
            for c in &configs {
                for l in &loops {
                    v.push(t.rules[r].scopes(c, l));
                }
            }
            v
        })
        .collect();
    for part in ds.parts(table.name()) {
        // A case's rows never span parts (a part is a batch of whole cases): judge per part,
        // one slot per case of the part (its cases are first, first + N, … for N shards).
        let slots = ((part.last_case - part.first_case) / ds.shard_count + 1) as usize;
        let mut per_case: Vec<Vec<Option<CaseValue>>> =
            idx.iter().map(|_| vec![None; slots]).collect();
        let path = ds.dir.join(&part.file.path).display().to_string();
        for b in ds.read_part(part, Some(&cols))? {
            let id = column::<UInt64Array>(&b, "case_id", &path)?;
            let config = column::<StringArray>(&b, "config", &path)?;
            let lp = column::<StringArray>(&b, "loop", &path)?;
            let mut values: Vec<Vec<Option<f64>>> = Vec::new();
            for &r in idx {
                values.push(numbers(&b, t.rules[r].metric.column, &path)?);
            }
            for i in 0..b.num_rows() {
                let k = id.value(i);
                let bad = |what: String| {
                    GateError::from(DatasetError {
                        path: path.clone().into(),
                        message: what,
                    })
                };
                let (Some(ci), Some(li)) = (
                    configs.iter().position(|c| *c == config.value(i)),
                    loops.iter().position(|l| *l == lp.value(i)),
                ) else {
                    return Err(bad(format!(
                        "row {i}: unknown configuration or loop `{}`/`{}`",
                        config.value(i),
                        lp.value(i)
                    )));
                };
                if k < part.first_case || k > part.last_case || k % ds.shard_count != part.shard {
                    return Err(bad(format!(
                        "case {k} does not belong in this part (cases {}..={} of shard {})",
                        part.first_case, part.last_case, part.shard
                    )));
                }
                let slot = ((k - part.first_case) / ds.shard_count) as usize;
                for (j, &r) in idx.iter().enumerate() {
                    if !scope[j][ci * loops.len() + li] {
                        continue;
                    }
                    let rule = &t.rules[r];
                    let cv = CaseValue {
                        case_id: k,
                        value: judge(&rule.metric, values[j][i]),
                        config: configs[ci],
                        lp: loops[li],
                    };
                    keep_worse(rule, &mut per_case[j][slot], cv);
                }
            }
        }
        for (j, &r) in idx.iter().enumerate() {
            for v in std::mem::take(&mut per_case[j]).into_iter().flatten() {
                accs[r].add(&t.rules[r], v);
            }
        }
    }
    Ok(())
}

fn outcome(
    ds: &Dataset,
    rule: &Rule,
    mut acc: Acc,
    scan: &CaseScan,
) -> Result<RuleOutcome, GateError> {
    let mut reasons = Vec::new();
    let judged = acc.cases - acc.unavailable;
    let holding = judged - acc.violating;
    let (value, confidence, mut passed) = match rule.statistic {
        Statistic::All => {
            let v = if rule.metric.flag {
                Some(acc.violating as f64)
            } else {
                acc.worst.first().and_then(|w| w.value)
            };
            (v, None, acc.violating == 0)
        }
        Statistic::Percentile(p) => {
            acc.values.sort_by(f64::total_cmp);
            let v = percentile(&acc.values, p);
            (v, None, v.is_some_and(|v| rule.bound.holds(v)))
        }
        Statistic::Fraction(f) => {
            let frac = (judged > 0).then(|| holding as f64 / judged as f64);
            (frac, None, frac.is_some_and(|x| x >= f))
        }
        Statistic::Confidence {
            fraction,
            confidence,
        } => {
            let frac = (judged > 0).then(|| holding as f64 / judged as f64);
            let c = confidence_shown(acc.violating, judged, fraction);
            (frac, Some(c), judged > 0 && c >= confidence)
        }
    };
    if acc.cases < scan.ok {
        passed = false;
        reasons.push(if acc.cases == 0 {
            format!(
                "no rows of `{}` in scope {}{}",
                rule.metric.table.name(),
                rule.scope_text(),
                if rule.metric.table == Table::LimitCycles {
                    " (was the sweep run with `describing_function = false`?)"
                } else {
                    ""
                }
            )
        } else {
            format!(
                "{} analysed cases have no rows in scope {}",
                scan.ok - acc.cases,
                rule.scope_text()
            )
        });
    }
    if acc.unavailable > 0 {
        passed = false;
        reasons.push(format!(
            "`{}` was not computed for {} cases{}",
            rule.metric.name,
            acc.unavailable,
            if rule.metric.name == "flex_gm_db" {
                " (a rigid-body analysis has no flex band)"
            } else {
                ""
            }
        ));
    }
    if scan.failed > rule.allow_failed_cases {
        passed = false;
        reasons.push(format!(
            "{} failed cases, {} allowed (`allow_failed_cases`)",
            scan.failed, rule.allow_failed_cases
        ));
    }
    if acc.violating > 0 && !passed {
        reasons.push(format!(
            "{} of {} cases break {}",
            acc.violating,
            judged,
            output::bound_text(rule)
        ));
    }
    let mut worst = Vec::new();
    if !passed {
        for w in acc.worst.drain(..) {
            let params = case_parameters(ds, w.case_id)?;
            worst.push((w, params));
        }
    }
    Ok(RuleOutcome {
        name: rule.name.clone(),
        scope: rule.scope_text(),
        cases: acc.cases,
        violating: acc.violating,
        unavailable: acc.unavailable,
        value,
        confidence,
        worst,
        passed,
        reasons,
        baseline: None,
        regression: None,
    })
}

/// The swept parameter values of case `k`, read from the one part that holds it.
pub fn case_parameters(ds: &Dataset, k: u64) -> Result<Vec<(String, f64)>, DatasetError> {
    let Some(part) = ds.part_of_case("cases", k) else {
        return Ok(Vec::new());
    };
    let mut cols: Vec<&str> = vec!["case_id"];
    cols.extend(ds.params.iter().map(String::as_str));
    for b in ds.read_part(part, Some(&cols))? {
        let path = part.file.path.as_str();
        let id = column::<UInt64Array>(&b, "case_id", path)?;
        if let Some(i) = (0..b.num_rows()).find(|&i| id.value(i) == k) {
            return ds
                .params
                .iter()
                .map(|p| Ok((p.clone(), column::<Float64Array>(&b, p, path)?.value(i))))
                .collect();
        }
    }
    Ok(Vec::new())
}

/// How much worse `current` is than `baseline` for this rule (positive = worse).
pub fn regression(rule: &Rule, current: Option<f64>, baseline: Option<f64>) -> Option<f64> {
    let (c, b) = (current?, baseline?);
    let lower_is_worse = match rule.statistic {
        Statistic::Fraction(_) | Statistic::Confidence { .. } => true,
        _ if rule.metric.flag => false, // a count of violating cases
        _ => matches!(rule.bound, Bound::Min(_)),
    };
    let d = if lower_is_worse { b - c } else { c - b };
    // inf − inf: an unchanged infinite margin.
    Some(if d.is_nan() { 0.0 } else { d })
}

/// Judges `current` against `baseline` (the same rules over a previous results directory):
/// a rule whose value got worse by more than its `max_regression` fails.
pub fn compare(current: &mut GateOutcome, baseline: &GateOutcome, t: &Thresholds) {
    for ((r, b), rule) in current.rules.iter_mut().zip(&baseline.rules).zip(&t.rules) {
        r.baseline = Some(b.value);
        let Some(d) = regression(rule, r.value, b.value) else {
            if b.value.is_some() {
                r.passed = false;
                r.reasons
                    .push("no value to compare with the baseline's".into());
            }
            continue;
        };
        r.regression = Some(d);
        if d > rule.max_regression {
            r.passed = false;
            r.reasons.push(format!(
                "regressed by {} against the baseline ({} → {}), {} allowed (`max_regression`)",
                output::number(d),
                output::number(b.value.unwrap_or(f64::NAN)),
                output::number(r.value.unwrap_or(f64::NAN)),
                output::number(rule.max_regression)
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_match_numpy_linear() {
        // numpy.percentile([1, 2, 3, 4], [0, 25, 50, 90, 100]) = [1, 1.75, 2.5, 3.7, 4]
        let v = [1.0, 2.0, 3.0, 4.0];
        for (p, want) in [
            (0.0, 1.0),
            (25.0, 1.75),
            (50.0, 2.5),
            (90.0, 3.7),
            (100.0, 4.0),
        ] {
            assert!((percentile(&v, p).unwrap() - want).abs() < 1e-12, "p{p}");
        }
        let inf = [1.0, f64::INFINITY, f64::INFINITY];
        assert_eq!(percentile(&inf, 75.0), Some(f64::INFINITY));
        assert_eq!(percentile(&[], 5.0), None);
    }

    #[test]
    fn order_statistics_match_the_classic_sample_sizes() {
        // 95 % of cases at 95 % confidence: 59 cases with no failure, 93 with one, 124 with
        // two (Wilks' one-sided tolerance limits): the smallest n with 1 − F(k; n, 0.05) ≥ 0.95.
        for (k, n) in [(0, 59), (1, 93), (2, 124)] {
            assert!(confidence_shown(k, n, 0.95) >= 0.95, "k={k} n={n}");
            assert!(confidence_shown(k, n - 1, 0.95) < 0.95, "k={k} n={}", n - 1);
        }
        // 0.95^59 = 0.048489…
        assert!((binomial_cdf(0, 59, 0.05) - 0.95f64.powi(59)).abs() < 1e-15);
        // Large n: no underflow; the mean is 10⁴ failures.
        let c = binomial_cdf(10_000, 1_000_000, 0.01);
        assert!((c - 0.5).abs() < 0.01, "{c}");
    }
}
