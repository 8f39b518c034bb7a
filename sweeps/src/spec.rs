//! Sweep specs: which vehicle, which sampler, which parameters over which distributions.
//! The format is documented in `sweeps/SPEC.md`. Every problem is an [`InputError`] naming
//! file, line and key, found by [`Spec::parse`] (form) or [`Spec::resolve`] (against the
//! vehicle) before any case is run.

use std::collections::HashMap;

use disperse_engine::input::{Doc, InputError, Tbl};

use crate::params::ParamPath;

/// Largest grid accepted without `force = true` (a larger one is more often a typo than a plan).
pub const MAX_CASES_UNFORCED: u64 = 10_000_000;

/// Largest number of Sobol dimensions (the Joe–Kuo `new-joe-kuo-6.21201` table).
pub const MAX_SOBOL_DIMS: usize = 21_201;

/// How case indices become points.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SamplerKind {
    Grid,
    Lhs,
    MonteCarlo,
    Sobol,
}

impl SamplerKind {
    /// The name used in spec files.
    pub fn name(self) -> &'static str {
        match self {
            SamplerKind::Grid => "grid",
            SamplerKind::Lhs => "lhs",
            SamplerKind::MonteCarlo => "monte-carlo",
            SamplerKind::Sobol => "sobol",
        }
    }
}

/// Mean and standard deviation of a normal parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Moments {
    /// `mean`, `sigma` in the path's units.
    Absolute { mean: f64, sigma: f64 },
    /// `mean_scale`, `sigma_scale`: mean = mean_scale·nominal, σ = sigma_scale·|nominal|.
    Relative { mean_scale: f64, sigma_scale: f64 },
}

/// The distribution (or list of levels) of one parameter.
#[derive(Debug, Clone, PartialEq)]
pub enum Dist {
    /// Explicit values.
    Values(Vec<f64>),
    /// Absolute values from `from` to `to`; `steps` levels (grid only).
    Range {
        from: f64,
        to: f64,
        steps: Option<usize>,
    },
    /// Factors on the nominal value from `from` to `to`; `steps` levels (grid only).
    Scale {
        from: f64,
        to: f64,
        steps: Option<usize>,
    },
    /// Uniform over [from, to) in absolute values (not with grid).
    Uniform { from: f64, to: f64 },
    /// Normal, optionally truncated at ±`truncate_sigma` σ (not with grid).
    Normal {
        moments: Moments,
        truncate_sigma: Option<f64>,
    },
}

impl Dist {
    /// The smallest and largest value the distribution can give, for a parameter whose
    /// nominal is `nominal`; `None` for an untruncated normal.
    pub fn bounds(&self, nominal: f64) -> Option<(f64, f64)> {
        let span = |a: f64, b: f64| Some((a.min(b), a.max(b)));
        match self {
            Dist::Values(v) => span(
                v.iter().copied().fold(f64::INFINITY, f64::min),
                v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ),
            Dist::Range { from, to, .. } | Dist::Uniform { from, to } => span(*from, *to),
            Dist::Scale { from, to, .. } => span(nominal * from, nominal * to),
            Dist::Normal {
                moments,
                truncate_sigma: Some(t),
            } => {
                let (mean, sigma) = match *moments {
                    Moments::Absolute { mean, sigma } => (mean, sigma),
                    Moments::Relative {
                        mean_scale,
                        sigma_scale,
                    } => (mean_scale * nominal, sigma_scale * nominal.abs()),
                };
                span(mean - t * sigma, mean + t * sigma)
            }
            Dist::Normal { .. } => None,
        }
    }

    /// Grid levels of this parameter (`None` for distributions without levels).
    pub fn levels(&self) -> Option<usize> {
        match self {
            Dist::Values(v) => Some(v.len()),
            Dist::Range { steps, .. } | Dist::Scale { steps, .. } => *steps,
            Dist::Uniform { .. } | Dist::Normal { .. } => None,
        }
    }
}

/// One `[[param]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    pub path: ParamPath,
    pub dist: Dist,
    /// Line of the `path` key, for errors found against the vehicle.
    pub line: usize,
    /// Key of the path in the spec, `param[N].path`.
    pub key: String,
}

/// Which model each case analyses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Model {
    /// Rigid body, flex modes, actuators, sensors and delays, as the vehicle file sets them.
    Full,
    /// Rigid body only: no flex, actuator or sensor dynamics, no flex filters.
    Rigid,
}

impl Model {
    pub fn name(self) -> &'static str {
        match self {
            Model::Full => "full",
            Model::Rigid => "rigid",
        }
    }
}

/// Continuous or sampled-data analysis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeDomain {
    /// L(jω), eigenvalues in s.
    S,
    /// The vehicle's `[sampling]`: ZOH plant with computational delay, Tustin controller,
    /// L(e^{jωT}), eigenvalues in z.
    Z,
}

impl TimeDomain {
    pub fn name(self) -> &'static str {
        match self {
            TimeDomain::S => "s",
            TimeDomain::Z => "z",
        }
    }
}

/// How the jet modulators are timed in a z-domain limit-cycle check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Modulators {
    /// Period T, each pulse starting at its sample: N(a) of the period-averaged jet logic.
    Sampling,
    /// The vehicle's own PWM period: N(a, ω).
    Own,
}

impl Modulators {
    pub fn name(self) -> &'static str {
        match self {
            Modulators::Sampling => "sampling",
            Modulators::Own => "own",
        }
    }
}

/// `[analysis]`: how each case is analysed (all keys optional).
#[derive(Debug, Clone, PartialEq)]
pub struct AnalysisSpec {
    pub model: Model,
    /// Delays in the margins: exact e^{−sτ} (`true`, default) or the Padé states.
    pub exact_delays: bool,
    pub w_min_rad_s: f64,
    pub w_max_rad_s: f64,
    pub per_decade: usize,
    /// Describing-function limit-cycle check of the RCS loops.
    pub describing_function: bool,
    pub domain: TimeDomain,
    /// z domain only.
    pub modulators: Modulators,
}

impl Default for AnalysisSpec {
    fn default() -> Self {
        let d = disperse_engine::analysis::AnalysisOptions::default();
        AnalysisSpec {
            model: Model::Full,
            exact_delays: true,
            w_min_rad_s: d.w_min_rad_s,
            w_max_rad_s: d.w_max_rad_s,
            per_decade: d.per_decade,
            describing_function: true,
            domain: TimeDomain::S,
            modulators: Modulators::Sampling,
        }
    }
}

fn analysis(t: &Tbl) -> Result<AnalysisSpec, InputError> {
    let d = AnalysisSpec::default();
    let model = match t.choice_or("model", &["full", "rigid"], "full")? {
        "rigid" => Model::Rigid,
        _ => Model::Full,
    };
    let exact_delays = t.choice_or("delays", &["exact", "pade"], "exact")? == "exact";
    let w_min_rad_s =
        t.f64_or_where("w_min_rad_s", d.w_min_rad_s, "a positive frequency", |x| {
            x > 0.0
        })?;
    let w_max_rad_s =
        t.f64_or_where("w_max_rad_s", d.w_max_rad_s, "a positive frequency", |x| {
            x > 0.0
        })?;
    if w_max_rad_s <= w_min_rad_s {
        return Err(t.error(
            "w_max_rad_s",
            format!("expected w_max_rad_s > w_min_rad_s = {w_min_rad_s}, found {w_max_rad_s}"),
        ));
    }
    let per_decade = t.usize_or("per_decade", d.per_decade)?;
    if !(4..=10_000).contains(&per_decade) {
        return Err(t.error(
            "per_decade",
            format!("expected 4 to 10000 points per decade, found {per_decade}"),
        ));
    }
    let describing_function = t.bool_or("describing_function", true)?;
    let domain = match t.choice_or("domain", &["s", "z"], "s")? {
        "z" => TimeDomain::Z,
        _ => TimeDomain::S,
    };
    if domain == TimeDomain::Z && t.has("delays") {
        return Err(t.error(
            "delays",
            "applies to domain = \"s\": the z-domain model carries its delays as samples",
        ));
    }
    if domain == TimeDomain::S && t.has("modulators") {
        return Err(t.error(
            "modulators",
            "applies to domain = \"z\" (the jet modulators' timing against the sampling)",
        ));
    }
    let modulators = match t.choice_or("modulators", &["sampling", "own"], "sampling")? {
        "own" => Modulators::Own,
        _ => Modulators::Sampling,
    };
    t.finish(&[])?;
    Ok(AnalysisSpec {
        model,
        exact_delays,
        w_min_rad_s,
        w_max_rad_s,
        per_decade,
        describing_function,
        domain,
        modulators,
    })
}

/// A parsed sweep spec.
#[derive(Debug, Clone, PartialEq)]
pub struct Spec {
    /// The spec file name errors are reported against.
    pub file: String,
    pub name: String,
    /// `builtin:NAME` or a path, as written (not read here).
    pub vehicle: String,
    pub sampler: SamplerKind,
    pub seed: u64,
    /// Number of cases; for grid the product of the levels.
    pub cases: u64,
    pub force: bool,
    pub params: Vec<Param>,
    pub analysis: AnalysisSpec,
}

const DIST_KEYS: [&str; 5] = ["values", "range", "scale", "normal", "uniform"];

impl Spec {
    /// Parses and checks a spec (everything that does not need the vehicle).
    pub fn parse(file: &str, text: &str) -> Result<Spec, InputError> {
        let doc = Doc::parse(file, text)?;
        let root = doc.root();
        let sweep = root.table("sweep")?;
        let name = sweep.str("name")?.to_owned();
        if name.trim().is_empty() {
            return Err(sweep.error("name", "expected a non-empty name"));
        }
        let vehicle = sweep.str("vehicle")?.to_owned();
        if vehicle.trim().is_empty() {
            return Err(sweep.error("vehicle", "expected `builtin:NAME` or a vehicle file path"));
        }
        if !sweep.has("sampler") {
            sweep.str("sampler")?;
        }
        let sampler =
            match sweep.choice_or("sampler", &["grid", "lhs", "monte-carlo", "sobol"], "grid")? {
                "grid" => SamplerKind::Grid,
                "lhs" => SamplerKind::Lhs,
                "monte-carlo" => SamplerKind::MonteCarlo,
                _ => SamplerKind::Sobol,
            };
        let seed = sweep.usize_or("seed", 0)? as u64;
        let force = sweep.bool_or("force", false)?;
        let given_cases = if sweep.has("cases") {
            let n = sweep.usize_or("cases", 0)? as u64;
            if n == 0 {
                return Err(sweep.error("cases", "expected at least 1 case, found 0"));
            }
            Some(n)
        } else {
            None
        };
        sweep.finish(&[])?;

        let tables = root.tables("param")?;
        if tables.is_empty() {
            return Err(doc.error_at(0, "param", "a sweep needs at least one [[param]]"));
        }
        let mut params = Vec::with_capacity(tables.len());
        let mut seen: HashMap<String, usize> = HashMap::new();
        for t in &tables {
            let p = param(t, sampler)?;
            if let Some(first) = seen.insert(p.path.as_str().to_owned(), p.line) {
                return Err(t.error(
                    "path",
                    format!(
                        "duplicate parameter `{}` (first given at line {first})",
                        p.path.as_str()
                    ),
                ));
            }
            params.push(p);
        }
        let analysis = match root.opt_table("analysis")? {
            Some(t) => analysis(&t)?,
            None => AnalysisSpec::default(),
        };
        root.finish(&[])?;

        let cases = if sampler == SamplerKind::Grid {
            if given_cases.is_some() {
                return Err(sweep.error(
                    "cases",
                    "a grid has as many cases as the product of its levels; remove `cases`",
                ));
            }
            let mut n: u64 = 1;
            for p in &params {
                let levels = p.dist.levels().expect("checked per param") as u64;
                n = n.saturating_mul(levels);
            }
            if n > MAX_CASES_UNFORCED && !force {
                return Err(sweep.error(
                    "sampler",
                    format!(
                        "the grid has {n} cases, more than {MAX_CASES_UNFORCED}; set `force = true` in [sweep] to run it anyway"
                    ),
                ));
            }
            n
        } else {
            let Some(n) = given_cases else {
                return Err(doc.error_at(
                    sweep.line_of("cases"),
                    &sweep.path_of("cases"),
                    format!(
                        "missing key; the {} sampler needs `cases = N`",
                        sampler.name()
                    ),
                ));
            };
            match sampler {
                SamplerKind::Sobol if n >= (1u64 << 53) - 1 => {
                    return Err(sweep.error("cases", "a Sobol sweep has fewer than 2^53 − 1 cases"))
                }
                _ => {}
            }
            n
        };
        if sampler == SamplerKind::Sobol && params.len() > MAX_SOBOL_DIMS {
            return Err(sweep.error(
                "sampler",
                format!("Sobol direction numbers exist for at most {MAX_SOBOL_DIMS} parameters, found {}", params.len()),
            ));
        }
        Ok(Spec {
            file: file.to_owned(),
            name,
            vehicle,
            sampler,
            seed,
            cases,
            force,
            params,
            analysis,
        })
    }

    /// An error about parameter `i` at its path's line.
    pub fn param_error(&self, i: usize, message: impl Into<String>) -> InputError {
        InputError {
            file: self.file.clone(),
            line: self.params[i].line,
            key: self.params[i].key.clone(),
            message: message.into(),
        }
    }
}

fn from_to(t: &Tbl, key: &str, what: &str) -> Result<(f64, f64), InputError> {
    let r = t.table(key)?;
    let from = r.f64("from")?;
    let to = r.f64("to")?;
    r.finish(&[])?;
    if from == to {
        return Err(t.error(key, format!("empty {what}: from = to = {from}")));
    }
    if from > to {
        return Err(t.error(key, format!("reversed {what}: from = {from} > to = {to}")));
    }
    Ok((from, to))
}

fn steps(t: &Tbl, sampler: SamplerKind) -> Result<Option<usize>, InputError> {
    if sampler != SamplerKind::Grid {
        if t.has("steps") {
            return Err(t.error("steps", "`steps` is only used by the grid sampler"));
        }
        return Ok(None);
    }
    if !t.has("steps") {
        return Err(t.error(
            "steps",
            "missing key; a grid needs `steps = N` (N ≥ 2) with `range` or `scale`",
        ));
    }
    let n = t.usize_or("steps", 0)?;
    if n < 2 {
        return Err(t.error("steps", format!("expected at least 2 steps, found {n}")));
    }
    Ok(Some(n))
}

fn param(t: &Tbl, sampler: SamplerKind) -> Result<Param, InputError> {
    let path_text = t.str("path")?;
    let path = ParamPath::parse(path_text).map_err(|e| t.error("path", e.message))?;
    let given: Vec<&str> = DIST_KEYS.iter().copied().filter(|k| t.has(k)).collect();
    let kind = match given.as_slice() {
        [one] => *one,
        [] => {
            return Err(t.table_error(format!(
                "give exactly one of {} for `{path_text}`",
                DIST_KEYS.join(", ")
            )))
        }
        [first, second, ..] => {
            return Err(t.error(
                second,
                format!(
                    "`{first}` and `{second}` both given; give exactly one of {}",
                    DIST_KEYS.join(", ")
                ),
            ))
        }
    };
    let dist = match kind {
        "values" => {
            let v = t.f64_array("values", None)?;
            if v.is_empty() {
                return Err(t.error("values", "expected at least one value, found an empty list"));
            }
            Dist::Values(v)
        }
        "range" => {
            let (from, to) = from_to(t, "range", "range")?;
            Dist::Range {
                from,
                to,
                steps: steps(t, sampler)?,
            }
        }
        "scale" => {
            let (from, to) = from_to(t, "scale", "scale range")?;
            Dist::Scale {
                from,
                to,
                steps: steps(t, sampler)?,
            }
        }
        "uniform" => {
            if sampler == SamplerKind::Grid {
                return Err(t.error(
                    "uniform",
                    "a grid has no distributions; use `range` with `steps` (or `values`)",
                ));
            }
            let (from, to) = from_to(t, "uniform", "range")?;
            Dist::Uniform { from, to }
        }
        _ => {
            if sampler == SamplerKind::Grid {
                return Err(t.error(
                    "normal",
                    "a grid has no distributions; use `range` or `scale` with `steps` (or `values`)",
                ));
            }
            normal(t)?
        }
    };
    let line = t.line_of("path");
    let key = t.path_of("path");
    t.finish(&[])?;
    Ok(Param {
        path,
        dist,
        line,
        key,
    })
}

fn normal(t: &Tbl) -> Result<Dist, InputError> {
    let n = t.table("normal")?;
    let abs = n.has("mean") || n.has("sigma");
    let rel = n.has("mean_scale") || n.has("sigma_scale");
    let moments = match (abs, rel) {
        (true, true) => {
            return Err(t.error(
                "normal",
                "give either `mean` and `sigma` (absolute) or `mean_scale` and `sigma_scale` (relative to the nominal), not both",
            ))
        }
        (false, false) => {
            return Err(t.error(
                "normal",
                "missing moments; give `mean` and `sigma`, or `mean_scale` and `sigma_scale`",
            ))
        }
        (true, false) => Moments::Absolute {
            mean: n.f64("mean")?,
            sigma: n.f64_where("sigma", "a standard deviation > 0", |s| s > 0.0)?,
        },
        (false, true) => Moments::Relative {
            mean_scale: n.f64("mean_scale")?,
            sigma_scale: n.f64_where("sigma_scale", "a relative standard deviation > 0", |s| s > 0.0)?,
        },
    };
    let truncate_sigma = if n.has("truncate_sigma") {
        Some(n.f64_where("truncate_sigma", "a truncation > 0 (in σ)", |s| s > 0.0)?)
    } else {
        None
    };
    n.finish(&[])?;
    Ok(Dist::Normal {
        moments,
        truncate_sigma,
    })
}
