//! Describing-function limit-cycle check of the RCS loops.
//!
//! Each RCS axis (roll, pitch, yaw, Nz) is seen through its equivalent single-input
//! nonlinearity — the axis effect of a demand on that axis alone through the jet-selection
//! logic (activation gate, positive-only firing at twice the demand, 3-/2-level split,
//! per-jet pulse-width modulators) and the effector map, normalised so that the ideal analog
//! path has gain 1 ([`crate::describing::RcsAxis`]). Its frequency-dependent describing
//! function N(a, ω) is tabulated once per sweep (or per distinct jet-logic parameter set);
//! for each case the loop-at-a-time L(jω) of each RCS loop in `rcs_only` and `blended` is
//! searched for solutions of 1 + L(jω)·N(a, ω) = 0.

use faer::c64;

use crate::describing::{
    find_limit_cycles, find_limit_cycles_polished, find_limit_cycles_with_scan, jets_in_group,
    log_spaced, scan_nodes, DescribingError, DfTable, JetModel, LimitCycleOptions,
    LimitCycleResult, PeriodicDfOptions, PulseWidthModulator, QuadratureOptions, RcsAxis, ScanDf,
};
use crate::plant::Mixing;
use crate::vehicle::RcsLogic;

/// N(a, ω) of the four RCS axes, built once.
#[derive(Debug, Clone, PartialEq)]
pub struct RcsDescribing {
    /// Per axis (roll, pitch, yaw, Nz); `None` for an axis the jet logic never fires on
    /// (the gate looks at the rotational demands only, so a pure Nz demand fires nothing).
    pub tables: Vec<Option<DfTable>>,
    pub amplitude_range: (f64, f64),
    pub freq_range_rad_s: (f64, f64),
    /// |2·KJmix[g, axis]|·jets_g per group: demand → jet levels at the peak of a cycle.
    pub jet_levels_per_demand: [f64; 4],
    /// N of each table at the nodes of the limit-cycle scan, shared by every loop and case.
    scans: Vec<Option<ScanDf>>,
}

/// How densely to tabulate N(a, ω).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DfGrid {
    pub amplitudes: usize,
    pub freqs: usize,
    pub freq_range_rad_s: (f64, f64),
}

impl Default for DfGrid {
    fn default() -> Self {
        DfGrid {
            amplitudes: 48,
            freqs: 24,
            freq_range_rad_s: (0.02, 30.0),
        }
    }
}

/// Amplitudes at which N(a, ω) is tabulated: from half the activation threshold (below it
/// nothing fires) to far into saturation, dense where N changes fast (the gate and each
/// axis's PWM dead band, `dead` = minimum on-time / period).
fn amplitude_grid(
    kj: faer::MatRef<'_, f64>,
    rcs: &RcsLogic,
    dead: f64,
    grid: &DfGrid,
) -> Result<Vec<f64>, DescribingError> {
    // Saturation: every group full on when 2·KJmix·d ≥ 1.
    let max_col = (0..3)
        .flat_map(|ax| (0..kj.nrows()).map(move |g| (g, ax)))
        .map(|(g, ax)| kj[(g, ax)].abs())
        .fold(0.0, f64::max);
    let a_min = 0.5 * rcs.activation_threshold.max(1e-6);
    let a_max = 50.0 * 0.5 / max_col.max(1e-12);
    // The gate opens at the threshold t: N jumps from 0 and rises steeply just above it, so
    // the table is dense there (t·(1 + 10^k), k from −3 to 0) and log-spaced beyond.
    let t = rcs.activation_threshold.max(1e-6);
    let mut amps: Vec<f64> = vec![a_min, 0.999 * t];
    amps.extend((0..8).map(|k| t * (1.0 + 10f64.powf(-3.0 + 3.0 * k as f64 / 7.0))));
    amps.extend(log_spaced(2.5 * t, a_max.max(25.0 * t), grid.amplitudes)?);
    // The per-jet PWM dead band (commands below min_on/period give no pulse) is a second
    // threshold, at the demand where the most-loaded group's first jet reaches it.
    for axis in 0..3 {
        let c = jet_levels(kj, axis);
        if c > 0.0 {
            let d0 = dead / c;
            amps.extend((0..6).map(|k| d0 * (1.0 + 10f64.powf(-3.0 + 3.0 * k as f64 / 5.0))));
        }
    }
    amps.retain(|a| *a > 0.0 && a.is_finite());
    amps.sort_by(f64::total_cmp);
    amps.dedup_by(|a, b| (*a / *b - 1.0).abs() < 1e-9);
    Ok(amps)
}

/// |2·KJmix[g, axis]|·jets_g at the most-loaded group: jet levels per unit demand.
fn jet_levels(kj: faer::MatRef<'_, f64>, axis: usize) -> f64 {
    (0..kj.nrows())
        .map(|g| (2.0 * kj[(g, axis)]).abs() * jets_in_group(g) as f64)
        .fold(0.0, f64::max)
}

/// Tabulates N(a, ω) of the RCS axes of a vehicle (mixing and jet logic), each jet's
/// modulator running at its own period (`rcs.pwm_period_s`).
pub fn rcs_describing(
    mix: &Mixing,
    rcs: &RcsLogic,
    grid: &DfGrid,
) -> Result<RcsDescribing, DescribingError> {
    let pwm = PulseWidthModulator::new(rcs.pwm_period_s, rcs.pwm_min_on_time_s)?;
    let kj = &mix.kjmix;
    let amps = amplitude_grid(
        kj.as_ref(),
        rcs,
        rcs.pwm_min_on_time_s / rcs.pwm_period_s,
        grid,
    )?;
    let freqs = log_spaced(grid.freq_range_rad_s.0, grid.freq_range_rad_s.1, grid.freqs)?;
    let opts = PeriodicDfOptions {
        min_samples: 1024,
        ..PeriodicDfOptions::default()
    };
    let (tables, levels) = axis_tables(mix, rcs, pwm, |nl| {
        DfTable::from_sampled_parallel(
            || nl.pwm().expect("PWM jet model"),
            amps.clone(),
            freqs.clone(),
            &opts,
        )
    })?;
    RcsDescribing {
        tables,
        amplitude_range: (amps[0], amps[amps.len() - 1]),
        freq_range_rad_s: grid.freq_range_rad_s,
        jet_levels_per_demand: levels,
        scans: Vec::new(),
    }
    .with_scans()
}

/// The table of each rotational axis (roll, pitch, yaw; `None` for Nz, which the jets never
/// fire on) by `table` from the axis's nonlinearity with modulator `pwm`, and the jet levels
/// per unit demand of all four.
fn axis_tables(
    mix: &Mixing,
    rcs: &RcsLogic,
    pwm: PulseWidthModulator,
    mut table: impl FnMut(&RcsAxis) -> Result<DfTable, DescribingError>,
) -> Result<(Vec<Option<DfTable>>, [f64; 4]), DescribingError> {
    let kj = mix.kjmix.as_ref();
    let mut tables = Vec::with_capacity(4);
    let mut levels = [0.0; 4];
    for (axis, level) in levels.iter_mut().enumerate() {
        *level = jet_levels(kj, axis);
        if axis == 3 {
            tables.push(None);
            continue;
        }
        let nl = RcsAxis::from_mats(
            kj,
            mix.jet_effect.as_ref(),
            axis,
            rcs.activation_threshold,
            JetModel::Pwm(pwm),
        )?;
        tables.push(Some(table(&nl)?));
    }
    Ok((tables, levels))
}

/// N(a) of the RCS axes of a sampled controller whose jet modulators are tied to its
/// sampling: every jet's PWM has the control period T and starts its pulse at the sample
/// instant, so over each sample a jet delivers exactly its period average — the held input
/// that the zero-order-hold model of the sampled plant assumes. Seen from the sampled loop
/// L(e^{jωT}) the jet logic is then the static, period-averaged characteristic (activation
/// gate, positive-only firing, level split, per-jet dead band `min_on_time / T`), and its
/// describing function is frequency independent. (The pulse's position inside the sample
/// is the one approximation: a pulse of width u·T at the start of the sample instead of a
/// held level u, a timing error below T/2 that the ZOH phase of L already bounds.) The
/// search runs up to `freq_max_rad_s`, which the caller keeps below the Nyquist frequency.
pub fn rcs_describing_sampled(
    mix: &Mixing,
    rcs: &RcsLogic,
    sample_period_s: f64,
    freq_max_rad_s: f64,
    grid: &DfGrid,
) -> Result<RcsDescribing, DescribingError> {
    let pwm = PulseWidthModulator::new(sample_period_s, rcs.pwm_min_on_time_s)?;
    let kj = &mix.kjmix;
    let amps = amplitude_grid(
        kj.as_ref(),
        rcs,
        rcs.pwm_min_on_time_s / sample_period_s,
        grid,
    )?;
    let (tables, levels) = axis_tables(mix, rcs, pwm, |nl| {
        DfTable::from_static(nl, amps.clone(), &QuadratureOptions::default())
    })?;
    let f_lo = grid.freq_range_rad_s.0;
    let f_hi = grid.freq_range_rad_s.1.min(freq_max_rad_s);
    if f_hi.is_nan() || f_lo.is_nan() || f_hi <= f_lo {
        return Err(crate::describing::invalid(
            "freq_max_rad_s",
            format!("the search band ({f_lo}, {f_hi}) rad/s is empty"),
        ));
    }
    RcsDescribing {
        tables,
        amplitude_range: (amps[0], amps[amps.len() - 1]),
        freq_range_rad_s: (f_lo, f_hi),
        jet_levels_per_demand: levels,
        scans: Vec::new(),
    }
    .with_scans()
}

impl RcsDescribing {
    /// The same tables searched only up to `w_max` (below a discrete loop's Nyquist
    /// frequency, where L(e^{jωT}) is periodic and the tan(ωT/2) map is singular).
    pub fn below(&self, w_max: f64) -> Result<RcsDescribing, DescribingError> {
        let mut d = self.clone();
        d.freq_range_rad_s.1 = d.freq_range_rad_s.1.min(w_max);
        d.with_scans()
    }

    /// With N tabulated at the scan nodes of the current search region.
    fn with_scans(mut self) -> Result<RcsDescribing, DescribingError> {
        let options = scan_options(&self);
        let (amplitudes, freqs) = scan_nodes(&options)?;
        self.scans = self
            .tables
            .iter()
            .map(|t| {
                t.as_ref()
                    .map(|t| ScanDf::new(t.interpolate_grid(&amplitudes, &freqs), &options))
                    .transpose()
            })
            .collect::<Result<_, _>>()?;
        Ok(self)
    }
}

/// The limit-cycle check of one RCS loop: `l` is its loop-at-a-time L(jω), `axis` 0..4.
pub fn check_loop(
    df: &RcsDescribing,
    axis: usize,
    l: &mut dyn FnMut(f64) -> c64,
) -> Result<LimitCycleResult, DescribingError> {
    let Some(table) = &df.tables[axis] else {
        // N ≡ 0: the loop is open through the jets; no cycle, no gain or rotation creates one.
        return Ok(LimitCycleResult {
            predicted: false,
            cycles: Vec::new(),
            df_gain_margin_db: Some(f64::INFINITY),
            df_phase_margin_deg: Some(f64::INFINITY),
        });
    };
    find_limit_cycles(&mut *l, |a, w| table.interpolate(a, w), &scan_options(df))
}

/// The search of [`check_loop`].
fn scan_options(df: &RcsDescribing) -> LimitCycleOptions {
    let mut opts = LimitCycleOptions::new(df.amplitude_range, df.freq_range_rad_s);
    opts.amplitude_points = 1000;
    opts.freq_points = 64;
    opts
}

/// The frequencies of the limit-cycle scan's columns (the same for every axis): every RCS
/// loop's exact L(jω) is needed there, so a batched backend evaluates them with the analysis
/// grid (see [`crate::analysis::PreparedCase::response_frequencies`]).
pub fn scan_frequencies(df: &RcsDescribing) -> Result<Vec<f64>, DescribingError> {
    Ok(scan_nodes(&scan_options(df))?.1)
}

/// N(a, ω) of `axis` at the nodes of [`check_loop`]'s scan grid (`None` for an axis the jets
/// never fire on), for [`check_loop_with_scan`]: every loop seen through one axis shares it.
pub fn scan_values(df: &RcsDescribing, axis: usize) -> Option<&ScanDf> {
    df.scans.get(axis).and_then(Option::as_ref)
}

/// A natural cubic spline of a complex function of ω in ln ω (real and imaginary parts
/// separately): the cheap stand-in for a loop's L(jω) between the frequencies where it is
/// known exactly, for [`check_loop_polished`]'s search.
#[derive(Debug, Clone)]
pub struct LogSpline {
    x: Vec<f64>,
    y: Vec<c64>,
    /// Second derivatives at the knots.
    m: Vec<c64>,
}

impl LogSpline {
    /// Through `(ω, value)` points (any order; duplicate frequencies keep the first); `None`
    /// with fewer than 3 distinct finite points.
    pub fn new(mut points: Vec<(f64, c64)>) -> Option<LogSpline> {
        points.retain(|(w, v)| *w > 0.0 && w.is_finite() && v.re.is_finite() && v.im.is_finite());
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        points.dedup_by(|b, a| b.0 == a.0);
        let n = points.len();
        if n < 3 {
            return None;
        }
        let x: Vec<f64> = points.iter().map(|p| p.0.ln()).collect();
        let y: Vec<c64> = points.iter().map(|p| p.1).collect();
        // Tridiagonal system for the second derivatives (natural ends: m = 0), Thomas' algorithm.
        let mut m = vec![c64::new(0.0, 0.0); n];
        let mut c_prime = vec![0.0; n];
        let mut d_prime = vec![c64::new(0.0, 0.0); n];
        for i in 1..n - 1 {
            let h0 = x[i] - x[i - 1];
            let h1 = x[i + 1] - x[i];
            let a = h0 / 6.0;
            let b = (h0 + h1) / 3.0;
            let c = h1 / 6.0;
            let d = (y[i + 1] - y[i]) / h1 - (y[i] - y[i - 1]) / h0;
            let denom = b - a * c_prime[i - 1];
            c_prime[i] = c / denom;
            d_prime[i] = (d - d_prime[i - 1] * a) / denom;
        }
        for i in (1..n - 1).rev() {
            m[i] = d_prime[i] - m[i + 1] * c_prime[i];
        }
        Some(LogSpline { x, y, m })
    }

    /// The spline at ω (clamped to the knots' range).
    pub fn eval(&self, w: f64) -> c64 {
        self.eval_ln(w.ln())
    }

    /// The spline at `ln ω` (clamped to the knots' range).
    pub fn eval_ln(&self, ln_w: f64) -> c64 {
        let n = self.x.len();
        let t = ln_w.clamp(self.x[0], self.x[n - 1]);
        let k = self.x.partition_point(|&x| x <= t).clamp(1, n - 1);
        let (x0, x1) = (self.x[k - 1], self.x[k]);
        let h = x1 - x0;
        let (a, b) = ((x1 - t) / h, (t - x0) / h);
        self.y[k - 1] * a
            + self.y[k] * b
            + (self.m[k - 1] * (a * a * a - a) + self.m[k] * (b * b * b - b)) * (h * h / 6.0)
    }
}

/// [`check_loop_with_scan`] searched on `approx` (a [`LogSpline`] of the loop's L through
/// the frequencies where it is known) and polished on the exact `l`
/// ([`crate::describing::find_limit_cycles_polished`]): the same cycles and margins to the polish's precision,
/// for a few dozen exact evaluations of L instead of about a thousand.
///
/// `flags`, when given, are the scan's block flags of this loop
/// ([`ScanDf::exact_flags`] of its exact L at the scan columns, e.g. from a batched loci
/// scan); otherwise they come from the scan's bounds. The result is the same.
pub fn check_loop_polished(
    df: &RcsDescribing,
    axis: usize,
    scan: Option<&ScanDf>,
    l: &mut dyn FnMut(f64) -> c64,
    approx: &LogSpline,
    flags: Option<&[u8]>,
) -> Result<LimitCycleResult, DescribingError> {
    match (&df.tables[axis], scan) {
        (Some(table), Some(scan)) => find_limit_cycles_polished(
            &mut *l,
            |ln_w| approx.eval_ln(ln_w),
            |ln_a, ln_w| table.interpolate_ln(ln_a, ln_w),
            scan,
            flags,
            &scan_options(df),
        ),
        _ => check_loop(df, axis, l),
    }
}

/// The knots of a loop's [`LogSpline`]: the analysis grid within the describing-function
/// band (and two points beyond each end) and the scan frequencies.
pub fn spline_knots(df: &RcsDescribing, grid: &[f64]) -> Result<Vec<f64>, DescribingError> {
    let (lo, hi) = df.freq_range_rad_s;
    let first = grid.partition_point(|&w| w < lo).saturating_sub(2);
    let last = (grid.partition_point(|&w| w <= hi) + 2).min(grid.len());
    let mut knots: Vec<f64> = grid[first..last].to_vec();
    knots.extend(scan_frequencies(df)?);
    knots.sort_by(f64::total_cmp);
    knots.dedup();
    Ok(knots)
}

/// [`check_loop`] with N at the scan nodes from [`scan_values`] (same result).
pub fn check_loop_with_scan(
    df: &RcsDescribing,
    axis: usize,
    scan: Option<&ScanDf>,
    l: &mut dyn FnMut(f64) -> c64,
) -> Result<LimitCycleResult, DescribingError> {
    match (&df.tables[axis], scan) {
        (Some(table), Some(scan)) => find_limit_cycles_with_scan(
            &mut *l,
            |a, w| table.interpolate(a, w),
            scan,
            &scan_options(df),
        ),
        _ => check_loop(df, axis, l),
    }
}
