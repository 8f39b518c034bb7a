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
    find_limit_cycles, find_limit_cycles_with_scan, jets_in_group, log_spaced, scan_nodes,
    DescribingError, DfTable, JetModel, LimitCycleOptions, LimitCycleResult, PeriodicDfOptions,
    PulseWidthModulator, QuadratureOptions, RcsAxis,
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
    let mut tables = Vec::with_capacity(4);
    let mut levels = [0.0; 4];
    for axis in 0..4 {
        levels[axis] = jet_levels(kj.as_ref(), axis);
        if axis == 3 {
            tables.push(None);
            continue;
        }
        let nl = RcsAxis::from_mats(
            kj.as_ref(),
            mix.jet_effect.as_ref(),
            axis,
            rcs.activation_threshold,
            JetModel::Pwm(pwm),
        )?;
        let mut elem = nl.pwm().expect("PWM jet model");
        let opts = PeriodicDfOptions {
            min_samples: 1024,
            ..PeriodicDfOptions::default()
        };
        tables.push(Some(DfTable::from_sampled(
            &mut elem,
            amps.clone(),
            freqs.clone(),
            &opts,
        )?));
    }
    Ok(RcsDescribing {
        tables,
        amplitude_range: (amps[0], amps[amps.len() - 1]),
        freq_range_rad_s: grid.freq_range_rad_s,
        jet_levels_per_demand: levels,
    })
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
    let mut tables = Vec::with_capacity(4);
    let mut levels = [0.0; 4];
    for axis in 0..4 {
        levels[axis] = jet_levels(kj.as_ref(), axis);
        if axis == 3 {
            tables.push(None);
            continue;
        }
        let nl = RcsAxis::from_mats(
            kj.as_ref(),
            mix.jet_effect.as_ref(),
            axis,
            rcs.activation_threshold,
            JetModel::Pwm(pwm),
        )?;
        tables.push(Some(DfTable::from_static(
            &nl,
            amps.clone(),
            &QuadratureOptions::default(),
        )?));
    }
    let f_lo = grid.freq_range_rad_s.0;
    let f_hi = grid.freq_range_rad_s.1.min(freq_max_rad_s);
    if !(f_hi > f_lo) {
        return Err(crate::describing::invalid(
            "freq_max_rad_s",
            format!("the search band ({f_lo}, {f_hi}) rad/s is empty"),
        ));
    }
    Ok(RcsDescribing {
        tables,
        amplitude_range: (amps[0], amps[amps.len() - 1]),
        freq_range_rad_s: (f_lo, f_hi),
        jet_levels_per_demand: levels,
    })
}

impl RcsDescribing {
    /// The same tables searched only up to `w_max` (below a discrete loop's Nyquist
    /// frequency, where L(e^{jωT}) is periodic and the tan(ωT/2) map is singular).
    pub fn below(&self, w_max: f64) -> RcsDescribing {
        let mut d = self.clone();
        d.freq_range_rad_s.1 = d.freq_range_rad_s.1.min(w_max);
        d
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
    find_limit_cycles(|w| l(w), |a, w| table.interpolate(a, w), &scan_options(df))
}

/// The search of [`check_loop`].
fn scan_options(df: &RcsDescribing) -> LimitCycleOptions {
    let mut opts = LimitCycleOptions::new(df.amplitude_range, df.freq_range_rad_s);
    opts.amplitude_points = 1000;
    opts.freq_points = 64;
    opts
}

/// N(a, ω) of `axis` at the nodes of [`check_loop`]'s scan grid (`None` for an axis the jets
/// never fire on), for [`check_loop_with_scan`]: every loop seen through one axis shares it.
pub fn scan_values(df: &RcsDescribing, axis: usize) -> Result<Option<Vec<c64>>, DescribingError> {
    let Some(table) = &df.tables[axis] else {
        return Ok(None);
    };
    let (amplitudes, freqs) = scan_nodes(&scan_options(df))?;
    Ok(Some(table.interpolate_grid(&amplitudes, &freqs)))
}

/// [`check_loop`] with N at the scan nodes from [`scan_values`] (same result).
pub fn check_loop_with_scan(
    df: &RcsDescribing,
    axis: usize,
    scan: Option<&[c64]>,
    l: &mut dyn FnMut(f64) -> c64,
) -> Result<LimitCycleResult, DescribingError> {
    match (&df.tables[axis], scan) {
        (Some(table), Some(scan)) => find_limit_cycles_with_scan(
            |w| l(w),
            |a, w| table.interpolate(a, w),
            scan,
            &scan_options(df),
        ),
        _ => check_loop(df, axis, l),
    }
}
