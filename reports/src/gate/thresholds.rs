//! The thresholds file of `disperse gate` (format: `reports/GATE.md`).

use disperse_engine::control::{ALL_LOOPS, CONFIGS};
use disperse_engine::input::{suggest, Doc, InputError, Tbl};

/// The table a metric is read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Table {
    /// One row per case; the metric is a column per configuration (`{config}_{column}`).
    Cases,
    Margins,
    LimitCycles,
}

impl Table {
    pub fn name(self) -> &'static str {
        match self {
            Table::Cases => "cases",
            Table::Margins => "margins",
            Table::LimitCycles => "limit_cycles",
        }
    }
}

/// What a null in the metric's column means for a gate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Null {
    /// The value it stands for (e.g. no gain crossover: an unlimited phase margin).
    Is(f64),
    /// The metric was not computed; a rule on it cannot pass.
    Unavailable,
}

/// A metric a rule can bound.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Metric {
    pub name: &'static str,
    pub table: Table,
    pub column: &'static str,
    /// A yes/no metric (bounded by `expect`), else a number (bounded by `min` or `max`).
    pub flag: bool,
    pub null: Null,
    /// Gate on |value| (signed margins whose sign only says the direction).
    pub magnitude: bool,
    pub unit: &'static str,
}

const fn m(
    name: &'static str,
    table: Table,
    flag: bool,
    null: Null,
    magnitude: bool,
    unit: &'static str,
) -> Metric {
    Metric {
        name,
        table,
        column: name,
        flag,
        null,
        magnitude,
        unit,
    }
}

/// Every metric, with the meaning of its nulls (see `reports/SCHEMA.md`).
pub const METRICS: [Metric; 16] = [
    // No low-side gain margin: no gain reduction destabilises the loop.
    m(
        "gm_low_db",
        Table::Margins,
        false,
        Null::Is(f64::NEG_INFINITY),
        false,
        "dB",
    ),
    m(
        "gm_high_db",
        Table::Margins,
        false,
        Null::Unavailable,
        false,
        "dB",
    ),
    // No gain crossover: phase and delay are unlimited (MATLAB's `margin` says Inf too).
    m(
        "pm_deg",
        Table::Margins,
        false,
        Null::Is(f64::INFINITY),
        false,
        "deg",
    ),
    m(
        "dm_s",
        Table::Margins,
        false,
        Null::Is(f64::INFINITY),
        false,
        "s",
    ),
    // Null only for a rigid-body analysis, where there is no flex band to judge.
    m(
        "flex_gm_db",
        Table::Margins,
        false,
        Null::Unavailable,
        false,
        "dB",
    ),
    m(
        "gain_crossovers",
        Table::Margins,
        false,
        Null::Unavailable,
        false,
        "",
    ),
    m(
        "phase_crossovers",
        Table::Margins,
        false,
        Null::Unavailable,
        false,
        "",
    ),
    m(
        "predicted",
        Table::LimitCycles,
        true,
        Null::Unavailable,
        false,
        "",
    ),
    // No cycle: not a stable one, and of zero amplitude.
    m(
        "stable_cycle",
        Table::LimitCycles,
        true,
        Null::Is(0.0),
        false,
        "",
    ),
    m(
        "amplitude",
        Table::LimitCycles,
        false,
        Null::Is(0.0),
        false,
        "",
    ),
    m(
        "amplitude_jets",
        Table::LimitCycles,
        false,
        Null::Is(0.0),
        false,
        "jets",
    ),
    // Null when a cycle is predicted: no margin is left.
    m(
        "df_gain_margin_db",
        Table::LimitCycles,
        false,
        Null::Is(0.0),
        true,
        "dB",
    ),
    m(
        "df_phase_margin_deg",
        Table::LimitCycles,
        false,
        Null::Is(0.0),
        true,
        "deg",
    ),
    m("stable", Table::Cases, true, Null::Unavailable, false, ""),
    m(
        "max_real",
        Table::Cases,
        false,
        Null::Unavailable,
        false,
        "1/s",
    ),
    m(
        "min_zeta",
        Table::Cases,
        false,
        Null::Unavailable,
        false,
        "",
    ),
];

/// What a rule requires of each case's value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Bound {
    Min(f64),
    Max(f64),
    /// A flag must have this value.
    Expect(bool),
}

impl Bound {
    /// Whether `v` (1.0/0.0 for flags) satisfies the bound.
    pub fn holds(self, v: f64) -> bool {
        match self {
            Bound::Min(b) => v >= b,
            Bound::Max(b) => v <= b,
            Bound::Expect(e) => (v != 0.0) == e,
        }
    }

    /// Whether `a` is worse than `b` with respect to this bound.
    pub fn worse(self, a: f64, b: f64) -> bool {
        match self {
            Bound::Min(_) => a < b,
            Bound::Max(_) => a > b,
            Bound::Expect(e) => (a != 0.0) != e && (b != 0.0) == e,
        }
    }
}

/// How the per-case values of a rule are judged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Statistic {
    /// Every case satisfies the bound.
    All,
    /// The p-th percentile (0–100, linear interpolation as numpy's default) satisfies it.
    Percentile(f64),
    /// At least this fraction of cases satisfies it.
    Fraction(f64),
    /// At least `fraction` of the population satisfies it, shown at `confidence` by the
    /// binomial (order-statistics) bound on the sampled cases.
    Confidence { fraction: f64, confidence: f64 },
}

/// One rule of a thresholds file.
#[derive(Debug, Clone)]
pub struct Rule {
    pub name: String,
    /// Line of its `[[rule]]` header.
    pub line: usize,
    pub metric: Metric,
    /// Glob patterns over configuration and loop names (`*`, `?`).
    pub configs: Vec<String>,
    pub loops: Vec<String>,
    pub bound: Bound,
    pub statistic: Statistic,
    /// Failed cases this rule tolerates.
    pub allow_failed_cases: u64,
    /// How much worse than the baseline the rule's value may get (metric units; a fraction
    /// of cases for fraction rules; cases for flag rules under `all`).
    pub max_regression: f64,
}

impl Rule {
    /// Whether the rule reads (config, loop); `lp` is empty for the cases table.
    pub fn scopes(&self, config: &str, lp: &str) -> bool {
        self.configs.iter().any(|g| glob_match(g, config))
            && (self.metric.table == Table::Cases || self.loops.iter().any(|g| glob_match(g, lp)))
    }

    /// The scope in words, e.g. `pitch_* in aero_only, blended`.
    pub fn scope_text(&self) -> String {
        let c = self.configs.join(",");
        if self.metric.table == Table::Cases {
            c
        } else {
            format!("{} in {c}", self.loops.join(","))
        }
    }
}

/// The keys of a `[[rule]]`.
const RULE_KEYS: &[&str] = &[
    "name",
    "metric",
    "configs",
    "loops",
    "min",
    "max",
    "expect",
    "statistic",
    "percentile",
    "fraction",
    "confidence",
    "allow_failed_cases",
    "max_regression",
];

/// A parsed thresholds file.
#[derive(Debug, Clone)]
pub struct Thresholds {
    pub file: String,
    pub name: String,
    pub rules: Vec<Rule>,
}

/// `*` matches any run of characters, `?` one character.
pub fn glob_match(pattern: &str, name: &str) -> bool {
    let p: Vec<char> = pattern.chars().collect();
    let n: Vec<char> = name.chars().collect();
    // Classic two-pointer match with backtracking to the last `*`.
    let (mut i, mut j, mut star, mut mark) = (0, 0, None, 0);
    while j < n.len() {
        if i < p.len() && (p[i] == '?' || p[i] == n[j]) {
            i += 1;
            j += 1;
        } else if i < p.len() && p[i] == '*' {
            star = Some(i);
            mark = j;
            i += 1;
        } else if let Some(s) = star {
            i = s + 1;
            mark += 1;
            j = mark;
        } else {
            return false;
        }
    }
    while i < p.len() && p[i] == '*' {
        i += 1;
    }
    i == p.len()
}

fn patterns(
    t: &Tbl,
    key: &str,
    names: &[&'static str],
    what: &str,
) -> Result<Vec<String>, InputError> {
    let Some(list) = t.opt_str_list(key)? else {
        return Ok(vec!["*".to_owned()]);
    };
    if list.is_empty() {
        return Err(t.error(
            key,
            format!("an empty list selects no {what}; leave the key out to select all"),
        ));
    }
    for g in &list {
        if !names.iter().any(|n| glob_match(g, n)) {
            let hint = suggest(g, names.iter().copied())
                .map(|s| format!(" (did you mean `{s}`?)"))
                .unwrap_or_default();
            return Err(t.error(
                key,
                format!(
                    "`{g}` matches no {what}; the {what} are {}{hint}",
                    names.join(", ")
                ),
            ));
        }
    }
    Ok(list.into_iter().map(str::to_owned).collect())
}

fn fraction_in(t: &Tbl, key: &str, what: &str) -> Result<f64, InputError> {
    t.f64_where(key, &format!("{what} strictly between 0 and 1"), |x| {
        x > 0.0 && x < 1.0
    })
}

impl Thresholds {
    /// Parses a thresholds file; every error names the file, line and key.
    pub fn parse(file: &str, text: &str) -> Result<Thresholds, InputError> {
        let doc = Doc::parse(file, text)?;
        let root = doc.root();
        let (name, allow_failed, max_regression) = match root.opt_table("gate")? {
            Some(g) => {
                let name = g.opt_str("name")?.unwrap_or("gate").to_owned();
                let allow = g.usize_or("allow_failed_cases", 0)? as u64;
                let reg = g.f64_or_where("max_regression", 0.0, "a number ≥ 0", |x| x >= 0.0)?;
                g.finish(&[])?;
                (name, allow, reg)
            }
            None => ("gate".to_owned(), 0, 0.0),
        };
        let config_names: Vec<&'static str> = CONFIGS.iter().map(|c| c.name()).collect();
        let loop_names: Vec<&'static str> = ALL_LOOPS.iter().map(|l| l.name()).collect();
        let metric_names: Vec<&'static str> = METRICS.iter().map(|m| m.name).collect();
        let mut rules = Vec::new();
        let tables = root.tables("rule")?;
        if tables.is_empty() {
            return Err(doc.error_at(
                0,
                "rule",
                "no [[rule]]: a gate without rules would pass anything",
            ));
        }
        for t in tables {
            // Unknown keys first: a misspelt bound would otherwise read as a missing one.
            t.finish(RULE_KEYS)?;
            let metric_name = t.str("metric")?;
            let metric = *METRICS
                .iter()
                .find(|m| m.name == metric_name)
                .ok_or_else(|| {
                    let hint = suggest(metric_name, metric_names.iter().copied())
                        .map(|s| format!(" (did you mean `{s}`?)"))
                        .unwrap_or_default();
                    t.error(
                        "metric",
                        format!(
                            "unknown metric `{metric_name}`; the metrics are {}{hint}",
                            metric_names.join(", ")
                        ),
                    )
                })?;
            let configs = patterns(&t, "configs", &config_names, "configurations")?;
            let rcs_loops: Vec<&'static str> = loop_names
                .iter()
                .copied()
                .filter(|l| l.ends_with("_rcs"))
                .collect();
            let loops = match metric.table {
                Table::Cases => {
                    if t.has("loops") {
                        return Err(t.error(
                            "loops",
                            format!("`{}` is a closed-loop metric of a whole configuration, not of one loop", metric.name),
                        ));
                    }
                    Vec::new()
                }
                Table::Margins => patterns(&t, "loops", &loop_names, "loops")?,
                Table::LimitCycles => patterns(&t, "loops", &rcs_loops, "RCS loops")?,
            };
            let bound = if metric.flag {
                for k in ["min", "max"] {
                    if t.has(k) {
                        return Err(t.error(
                            k,
                            format!("`{}` is true or false: bound it with `expect`", metric.name),
                        ));
                    }
                }
                if !t.has("expect") {
                    return Err(t.table_error(format!(
                        "`{}` needs `expect = true` or `expect = false`",
                        metric.name
                    )));
                }
                Bound::Expect(t.bool_or("expect", true)?)
            } else {
                if t.has("expect") {
                    return Err(t.error(
                        "expect",
                        format!(
                            "`{}` is a number: bound it with `min` or `max`",
                            metric.name
                        ),
                    ));
                }
                match (t.opt_f64("min")?, t.opt_f64("max")?) {
                    (Some(b), None) => Bound::Min(b),
                    (None, Some(b)) => Bound::Max(b),
                    (Some(_), Some(_)) => {
                        return Err(t.error(
                            "max",
                            "give one of `min` and `max` per rule (write two rules for a band)",
                        ))
                    }
                    (None, None) => {
                        return Err(t.table_error(format!(
                            "`{}` needs a bound: `min = …` or `max = …`",
                            metric.name
                        )))
                    }
                }
            };
            let statistic =
                match t.choice_or("statistic", &["all", "percentile", "fraction"], "all")? {
                    "all" => Statistic::All,
                    "percentile" => {
                        if metric.flag {
                            return Err(t.error(
                                "statistic",
                                "a percentile of a true/false metric means nothing; use `fraction`",
                            ));
                        }
                        Statistic::Percentile(t.f64_where(
                            "percentile",
                            "a percentile from 0 to 100",
                            |p| (0.0..=100.0).contains(&p),
                        )?)
                    }
                    _ => {
                        let fraction = fraction_in(&t, "fraction", "a fraction of cases")?;
                        if t.has("confidence") {
                            Statistic::Confidence {
                                fraction,
                                confidence: fraction_in(&t, "confidence", "a confidence level")?,
                            }
                        } else {
                            Statistic::Fraction(fraction)
                        }
                    }
                };
            for (k, needs) in [
                ("percentile", "percentile"),
                ("fraction", "fraction"),
                ("confidence", "fraction"),
            ] {
                let used = match statistic {
                    Statistic::Percentile(_) => k == "percentile",
                    Statistic::Fraction(_) => k == "fraction",
                    Statistic::Confidence { .. } => k != "percentile",
                    Statistic::All => false,
                };
                if t.has(k) && !used {
                    return Err(t.error(k, format!("`{k}` needs `statistic = \"{needs}\"`")));
                }
            }
            let default_name = format!("{} {}", metric.name, t.path());
            let rule = Rule {
                name: t
                    .opt_str("name")?
                    .map(str::to_owned)
                    .unwrap_or(default_name),
                line: t.line_of("metric"),
                metric,
                configs,
                loops,
                bound,
                statistic,
                allow_failed_cases: t.usize_or("allow_failed_cases", allow_failed as usize)? as u64,
                max_regression: t.f64_or_where(
                    "max_regression",
                    max_regression,
                    "a number ≥ 0",
                    |x| x >= 0.0,
                )?,
            };
            t.finish(&[])?;
            rules.push(rule);
        }
        root.finish(&[])?;
        Ok(Thresholds {
            file: file.to_owned(),
            name,
            rules,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn globs() {
        assert!(glob_match("*", "pitch_aero"));
        assert!(glob_match("pitch_*", "pitch_aero"));
        assert!(glob_match("*_rcs", "nz_rcs"));
        assert!(glob_match("?z_rcs", "nz_rcs"));
        assert!(glob_match("p*t*_a*o", "pitch_aero"));
        assert!(!glob_match("pitch_*", "yaw_aero"));
        assert!(!glob_match("pitch", "pitch_aero"));
        assert!(!glob_match("*_aero", "pitch_rcs"));
    }

    fn parse(text: &str) -> Result<Thresholds, InputError> {
        Thresholds::parse("t.toml", text)
    }

    #[test]
    fn rules_parse_with_defaults() {
        let t = parse(
            "[gate]\nname = \"g\"\nallow_failed_cases = 2\n\
             [[rule]]\nmetric = \"pm_deg\"\nloops = \"*_aero\"\nmin = 30\n\
             [[rule]]\nname = \"no cycles\"\nmetric = \"predicted\"\nexpect = false\nstatistic = \"fraction\"\nfraction = 0.99\nconfidence = 0.95\n",
        )
        .unwrap();
        assert_eq!(t.rules.len(), 2);
        let r = &t.rules[0];
        assert_eq!(r.bound, Bound::Min(30.0));
        assert_eq!(r.statistic, Statistic::All);
        assert_eq!(r.allow_failed_cases, 2);
        assert!(r.scopes("blended", "pitch_aero") && !r.scopes("blended", "pitch_rcs"));
        assert_eq!(r.line, 5);
        assert_eq!(
            t.rules[1].statistic,
            Statistic::Confidence {
                fraction: 0.99,
                confidence: 0.95
            }
        );
    }

    #[test]
    fn errors_name_line_and_key() {
        let cases = [
            ("[[rule]]\nmetric = \"pm_dg\"\nmin = 1\n", "t.toml:2: rule[1].metric: unknown metric `pm_dg`", "did you mean `pm_deg`?"),
            ("[[rule]]\nmetric = \"pm_deg\"\nloops = [\"pich_aero\"]\nmin = 1\n", "t.toml:3: rule[1].loops", "did you mean `pitch_aero`?"),
            ("[[rule]]\nmetric = \"pm_deg\"\nmin = 1\nmax = 2\n", "t.toml:4: rule[1].max", "one of `min` and `max`"),
            ("[[rule]]\nmetric = \"predicted\"\nmin = 1\n", "t.toml:3: rule[1].min", "expect"),
            ("[[rule]]\nmetric = \"stable\"\nloops = \"*\"\nexpect = true\n", "rule[1].loops", "not of one loop"),
            ("[[rule]]\nmetric = \"pm_deg\"\nmin = 1\nstatistic = \"fraction\"\nfraction = 1.5\n", "rule[1].fraction", "between 0 and 1"),
            ("[[rule]]\nmetric = \"pm_deg\"\nmin = 1\npercentile = 5\n", "rule[1].percentile", "statistic = \"percentile\""),
            ("[[rule]]\nmetric = \"pm_deg\"\nmin = 1\nlimit = 3\n", "t.toml:4: rule[1].limit", "unknown key"),
            ("[[rule]]\nmetric = \"amplitude\"\nloops = \"pitch_aero\"\nmax = 1\n", "rule[1].loops", "RCS loops"),
            ("[gate]\nname = \"x\"\n", "t.toml: rule", "no [[rule]]"),
            ("[[rule]]\nmetric = \"pm_deg\"\nmin = nan\n", "rule[1].min", ""),
            ("[[rule]]\nmetric = \"pm_deg\"\n", "t.toml:1: rule[1]", "needs a bound"),
        ];
        for (text, at, what) in cases {
            let e = parse(text).expect_err(text).to_string();
            assert!(e.contains(at) && e.contains(what), "{text:?} gave {e}");
        }
    }
}
