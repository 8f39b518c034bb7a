//! Discrete-time (z-domain) analysis: the sampled-data loop of the source's Section 3.
//!
//! # The sampled model
//!
//! * **Plant** (vehicle + flex + actuators + sensor filters + mixing, from the seven demands to
//!   the eight signals the controller reads) discretised **exactly** by zero-order hold at the
//!   sampling period T, with the computational delay τ_c at the plant inputs by the modified
//!   z-transform: with τ_c = d·T + f, 0 ≤ f < T, the demand computed at sample k reaches the
//!   plant at kT + τ_c, so over [kT, (k+1)T) the plant sees v_{k−d−1} until kT + f and v_{k−d}
//!   after it:
//!
//!   $$x_{k+1} = Φ x_k + Γ_1 v_{k-d-1} + Γ_0 v_{k-d},\quad Φ = e^{AT},\;
//!   Γ_0 = Ψ(T-f),\; Γ_1 = e^{A(T-f)} Ψ(f),\; Ψ(h) = \int_0^h e^{As}\,ds\,B.$$
//!
//!   The d + 1 (d when f = 0) past demand vectors are states. A sample y_k = C x(kT) + D u(kT)
//!   reads the input held at that instant (v_{k−d−1} when f > 0), so τ_c > 0 leaves no direct
//!   feedthrough.
//! * **Estimated signals** (α, β, φ, θ estimates) get `estimate_delay_samples` extra z⁻¹
//!   (the source's "additional z⁻¹ delays … to account for the estimation delays").
//! * **Sensor transport delays** of the vehicle file are *not* applied in z: they are the
//!   continuous model's stand-in for the delays the sampled system has explicitly. With the
//!   source's numbers (T = 40 ms, τ_c = 20 ms, one z⁻¹) the rate and Nz paths are delayed by
//!   20 ms (the file's 20 ms gyro and accelerometer delays) and the estimates by
//!   20 + 40 = 60 ms (the file's 60 ms α/β delay; 50 ms attitude); the zero-order hold adds
//!   its own ≈ T/2. Their low-pass filters are kept.
//! * **Controller** by Tustin's rule, s → c·(z − 1)/(z + 1), applied state by state: the flex
//!   filter states with c = ω_n / tan(ω_n T/2) (pre-warped at the notch frequency ω_n, so
//!   the discrete notch sits exactly at ω_n), the integrators with c = 2/T. The filters feed
//!   the integrators but not the reverse, so this is exactly the cascade of the two separately
//!   discretised parts. With H = diag(2/c_i) and E = I − ½HA:
//!
//!   $$A_d = (I + ½HA)E^{-1},\; B_d = E^{-1}HB,\; C_d = CE^{-1},\; D_d = D + ½CE^{-1}HB.$$
//!
//! # Frequency responses
//!
//! On the unit circle z = e^{jωT} = (1 + jν)/(1 − jν) with ν = tan(ωT/2). A discrete system
//! (A, B, C, D) then has the response of the w-plane system
//! A_w = (I + A)⁻¹(A − I), B_w = (I + A)⁻¹B, C_w = C(I − A_w), D_w = D − C B_w at jν, and
//! the Tustin controller that of (½HA, ½HB, C, D) at jν. Both are evaluated by the
//! structure-exploiting [`BlockResponse`] of the continuous analysis. Entries that are zero
//! by structure (no path in the influence graph) are set to exactly zero after each dense
//! step (e^{AT}, the inverses), removing rounding noise and keeping the block-triangular
//! structure that [`BlockResponse`] detects.
//!
//! # Analyses
//!
//! Closed-loop eigenvalues z (stable: |z| < 1), with the equivalent s = ln(z)/T (natural
//! frequency, damping); loop-at-a-time margins of L(e^{jωT}) = −K(z)P(z) up to the Nyquist
//! frequency π/T by [`loop_margins`], where L is real: a negative L(−1) is a phase crossover
//! at π/T. The delay margin is PM/ω_c in seconds and PM/(ω_c T) in samples (exact for a
//! whole number of extra z⁻¹, which multiplies L by e^{−jωkT}).
//!
//! The describing-function check of the RCS loops ([`analyze_case_z_with_df`]) searches
//! L(e^{jωT})·N(a, ω) = −1 below 0.95·π/T. With the jet modulators tied to the sampling
//! (their period is T, each pulse starts at a sample) N is the static DF of the
//! period-averaged jet logic ([`crate::limitcycle::rcs_describing_sampled`]): over a sample
//! the jets deliver the held average that the zero-order hold assumes. With modulators at
//! their own period, N(a, ω) is the continuous analysis's table.

use std::cell::RefCell;
use std::collections::HashMap;
use std::f64::consts::PI;
use std::hash::BuildHasherDefault;

use faer::linalg::solvers::DenseSolveCore;
use faer::prelude::*;
use faer::{c64, Mat, MatRef};

use crate::analysis::{
    merge_resonances, neutral_states, schur_loop, AnalysisOptions, FreqHasher, LimitCycleRow,
    LoopMatrix, LoopResult,
};
use crate::control::{
    controller_ss, interconnect_parts, Config, Design, LoopId, ALL_LOOPS, CONFIGS,
};
use crate::fastresp::{BlockResponse, ResponseScratch};
use crate::limitcycle::RcsDescribing;
use crate::margins::{
    analysis_grid, densify_band, loop_margins_on_grid, refine_grid, Crossover, CrossoverKind,
    GridResponse, LoopMargins, MarginOptions, FLEX_BAND_PER_DECADE,
};
use crate::modes::wn_zeta;
use crate::plant::{build_plant, DelayModel, PlantError, PlantOptions};
use crate::simulate::discrete::zoh;
use crate::ss::{Names, StateSpace};
use crate::vehicle::Vehicle;

/// Controller inputs that are navigation estimates and get the extra z⁻¹.
pub const ESTIMATED_SIGNALS: [&str; 4] = ["alpha_est", "beta_est", "phi_est", "theta_est"];

/// Most samples of delay (computational or on the estimates) a model may carry: each costs
/// seven (or four) states, and more than this is a units mistake rather than a design.
pub const MAX_DELAY_SAMPLES: usize = 50;

/// Sampling of the discrete model (the source's Section 3 by default).
#[derive(Debug, Clone, PartialEq)]
pub struct SampledOptions {
    /// Sampling period T, s: 0 < T ≤ 1.
    pub sample_period_s: f64,
    /// Computational delay at the plant inputs, s: 0 ≤ τ_c ≤ 50·T (any value; whole samples
    /// become z⁻¹ states, the fraction is exact by the modified z-transform).
    pub input_delay_s: f64,
    /// Extra z⁻¹ on each of [`ESTIMATED_SIGNALS`] (0 to 50).
    pub estimate_delay_samples: usize,
}

impl Default for SampledOptions {
    fn default() -> Self {
        SampledOptions {
            sample_period_s: 0.04,
            input_delay_s: 0.02,
            estimate_delay_samples: 1,
        }
    }
}

/// Why a discrete model could not be built or analysed.
#[derive(Debug, thiserror::Error)]
pub enum ZError {
    #[error("{option}: {message}")]
    Option {
        option: &'static str,
        message: String,
    },
    #[error(transparent)]
    Plant(#[from] PlantError),
    #[error("the discrete {0} has a pole at z = −1 (at the Nyquist frequency): its frequency response is unbounded there")]
    NyquistPole(&'static str),
    #[error("closed-loop eigenvalues of {0} (z-domain) did not converge")]
    Eigen(&'static str),
    #[error("describing-function check: {0}")]
    Describing(#[from] crate::describing::DescribingError),
}

impl SampledOptions {
    /// The vehicle file's `[sampling]` (the source's values when it has none).
    pub fn from_vehicle(v: &Vehicle) -> SampledOptions {
        SampledOptions {
            sample_period_s: v.sampling.period_s,
            input_delay_s: v.sampling.computational_delay_s,
            estimate_delay_samples: v.sampling.estimate_delay_samples,
        }
    }

    /// Checks the ranges documented on the fields.
    pub fn validate(&self) -> Result<(), ZError> {
        let t = self.sample_period_s;
        if !(t.is_finite() && t > 0.0 && t <= 1.0) {
            return Err(ZError::Option {
                option: "sample_period_s",
                message: format!("expected a sampling period in (0, 1] s, found {t}"),
            });
        }
        let tau = self.input_delay_s;
        if !(tau.is_finite() && tau >= 0.0) {
            return Err(ZError::Option {
                option: "input_delay_s",
                message: format!("expected a computational delay ≥ 0 s, found {tau}"),
            });
        }
        if tau > MAX_DELAY_SAMPLES as f64 * t {
            return Err(ZError::Option {
                option: "input_delay_s",
                message: format!(
                    "{tau} s is more than {MAX_DELAY_SAMPLES} sampling periods ({} s)",
                    MAX_DELAY_SAMPLES as f64 * t
                ),
            });
        }
        if self.estimate_delay_samples > MAX_DELAY_SAMPLES {
            return Err(ZError::Option {
                option: "estimate_delay_samples",
                message: format!(
                    "expected 0 to {MAX_DELAY_SAMPLES} samples, found {}",
                    self.estimate_delay_samples
                ),
            });
        }
        Ok(())
    }

    /// τ_c = d·T + f with 0 ≤ f < T; a fraction within 1e-9·T of a whole sample is that sample.
    pub fn input_delay_split(&self) -> (usize, f64) {
        let t = self.sample_period_s;
        let r = self.input_delay_s / t;
        let d = r.floor();
        let f = self.input_delay_s - d * t;
        if f <= 1e-9 * t {
            (d as usize, 0.0)
        } else if f >= t * (1.0 - 1e-9) {
            (d as usize + 1, 0.0)
        } else {
            (d as usize, f)
        }
    }

    /// The Nyquist frequency π/T, rad/s.
    pub fn nyquist_rad_s(&self) -> f64 {
        PI / self.sample_period_s
    }
}

/// A discrete system x_{k+1} = A x_k + B u_k, y_k = C x_k + D u_k sampled every `dt_s`
/// (`ss.output_delay_s` is all zero; `ss.freq_response` does not apply to it).
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteSystem {
    pub ss: StateSpace,
    pub dt_s: f64,
}

/// Boolean sparsity pattern, row-major.
#[derive(Debug, Clone)]
struct Pattern {
    rows: usize,
    cols: usize,
    bits: Vec<bool>,
}

impl Pattern {
    fn of(m: MatRef<'_, f64>) -> Pattern {
        let (rows, cols) = (m.nrows(), m.ncols());
        let mut bits = vec![false; rows * cols];
        for i in 0..rows {
            for j in 0..cols {
                bits[i * cols + j] = m[(i, j)] != 0.0;
            }
        }
        Pattern { rows, cols, bits }
    }
    fn get(&self, i: usize, j: usize) -> bool {
        self.bits[i * self.cols + j]
    }
    /// Reflexive-transitive closure of a square pattern: (i, j) iff state j reaches state i.
    fn reach(&self) -> Pattern {
        let n = self.rows;
        let succ: Vec<Vec<usize>> = (0..n)
            .map(|j| (0..n).filter(|&i| i != j && self.get(i, j)).collect())
            .collect();
        let mut bits = vec![false; n * n];
        let mut stack = Vec::with_capacity(n);
        for j in 0..n {
            bits[j * n + j] = true;
            stack.push(j);
            while let Some(k) = stack.pop() {
                for &i in &succ[k] {
                    if !bits[i * n + j] {
                        bits[i * n + j] = true;
                        stack.push(i);
                    }
                }
            }
        }
        Pattern {
            rows: n,
            cols: n,
            bits,
        }
    }
    /// Pattern of a product (structural: no cancellation assumed).
    fn times(&self, other: &Pattern) -> Pattern {
        assert_eq!(self.cols, other.rows);
        let (r, c) = (self.rows, other.cols);
        let mut bits = vec![false; r * c];
        for i in 0..r {
            for k in 0..self.cols {
                if self.get(i, k) {
                    for j in 0..c {
                        bits[i * c + j] |= other.get(k, j);
                    }
                }
            }
        }
        Pattern {
            rows: r,
            cols: c,
            bits,
        }
    }
    fn or(mut self, other: &Pattern) -> Pattern {
        for (a, b) in self.bits.iter_mut().zip(&other.bits) {
            *a |= *b;
        }
        self
    }
    /// Sets every entry of `m` outside the pattern to exactly zero.
    fn mask(&self, m: &mut Mat<f64>) {
        for i in 0..self.rows {
            for j in 0..self.cols {
                if !self.get(i, j) {
                    m[(i, j)] = 0.0;
                }
            }
        }
    }
}

/// Sets to zero the entries of a computed Φ = e^{AT} (n×n) and Ψ-type matrices (n×m) that are
/// zero by structure (no path from j to i, resp. from input j to state i).
fn structural_zoh(
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    h: f64,
    reach: &Pattern,
) -> (Mat<f64>, Mat<f64>) {
    let (mut phi, mut psi) = zoh(a, b, h);
    reach.mask(&mut phi);
    reach.times(&Pattern::of(b)).mask(&mut psi);
    (phi, psi)
}

/// The plant (`a`, `b` from the demands, `c`, `d` of the measured signals), discretised with
/// the computational delay and the estimate delays of `opts` (see the module documentation).
/// `estimated` lists the measured rows that get the extra z⁻¹.
pub fn discretise_plant(
    plant: &StateSpace,
    estimated: &[usize],
    opts: &SampledOptions,
) -> Result<DiscreteSystem, ZError> {
    opts.validate()?;
    let t = opts.sample_period_s;
    let (a, b, c, d) = (&plant.a, &plant.b, &plant.c, &plant.d);
    let (n, m, p) = (plant.nx(), plant.nu(), plant.ny());
    let (dd, f) = opts.input_delay_split();
    let lines = dd + usize::from(f > 0.0);
    let ne = estimated.len() * opts.estimate_delay_samples;
    let nt = n + lines * m + ne;
    let reach = Pattern::of(a.as_ref()).reach();
    // Where the held input comes from: None = the demand computed this sample, Some(i) =
    // delay-line vector i (v_{k−i}, 1-based).
    let late = if dd == 0 { None } else { Some(dd) };
    let early = (f > 0.0).then_some(dd + 1);
    let (phi, g_late, g_early) = if f > 0.0 {
        let (phi_a, psi_a) = structural_zoh(a.as_ref(), b.as_ref(), t - f, &reach);
        let (phi_b, psi_b) = structural_zoh(a.as_ref(), b.as_ref(), f, &reach);
        let mut phi = &phi_a * &phi_b;
        reach.mask(&mut phi);
        let mut g1 = &phi_a * &psi_b;
        reach.times(&Pattern::of(b.as_ref())).mask(&mut g1);
        (phi, psi_a, Some(g1))
    } else {
        let (phi, psi) = structural_zoh(a.as_ref(), b.as_ref(), t, &reach);
        (phi, psi, None)
    };
    let mut ad = Mat::<f64>::zeros(nt, nt);
    let mut bd = Mat::<f64>::zeros(nt, m);
    let mut cd = Mat::<f64>::zeros(p, nt);
    let mut dd_m = Mat::<f64>::zeros(p, m);
    let line0 = |i: usize| n + (i - 1) * m; // first state of v_{k−i}
    for i in 0..n {
        for j in 0..n {
            ad[(i, j)] = phi[(i, j)];
        }
    }
    // Input pieces into the plant rows.
    let put_input = |g: &Mat<f64>, src: Option<usize>, ad: &mut Mat<f64>, bd: &mut Mat<f64>| {
        for i in 0..n {
            for j in 0..m {
                match src {
                    None => bd[(i, j)] += g[(i, j)],
                    Some(l) => ad[(i, line0(l) + j)] += g[(i, j)],
                }
            }
        }
    };
    put_input(&g_late, late, &mut ad, &mut bd);
    if let Some(g1) = &g_early {
        put_input(g1, early, &mut ad, &mut bd);
    }
    // Delay line: v_{k−1}⁺ = v_k, v_{k−i}⁺ = v_{k−i+1}.
    for l in 1..=lines {
        for j in 0..m {
            if l == 1 {
                bd[(line0(1) + j, j)] = 1.0;
            } else {
                ad[(line0(l) + j, line0(l - 1) + j)] = 1.0;
            }
        }
    }
    // The input held at the sampling instant.
    let at_sample = early.or(late);
    // Raw sample of measured row r into (row of A, B) or (row of C, D).
    let raw_into =
        |r: usize, x_row: &mut dyn FnMut(usize, f64), u_row: &mut dyn FnMut(usize, f64)| {
            for j in 0..n {
                if c[(r, j)] != 0.0 {
                    x_row(j, c[(r, j)]);
                }
            }
            for j in 0..m {
                if d[(r, j)] != 0.0 {
                    match at_sample {
                        None => u_row(j, d[(r, j)]),
                        Some(l) => x_row(line0(l) + j, d[(r, j)]),
                    }
                }
            }
        };
    let est0 = n + lines * m;
    let ns = opts.estimate_delay_samples;
    let mut est_names = Vec::new();
    for r in 0..p {
        let e = estimated.iter().position(|&x| x == r).filter(|_| ns > 0);
        match e {
            None => {
                let (mut cx, mut du) = (Vec::new(), Vec::new());
                raw_into(r, &mut |j, v| cx.push((j, v)), &mut |j, v| du.push((j, v)));
                for (j, v) in cx {
                    cd[(r, j)] += v;
                }
                for (j, v) in du {
                    dd_m[(r, j)] += v;
                }
            }
            Some(e) => {
                let s0 = est0 + e * ns;
                let (mut ax, mut bu) = (Vec::new(), Vec::new());
                raw_into(r, &mut |j, v| ax.push((j, v)), &mut |j, v| bu.push((j, v)));
                for (j, v) in ax {
                    ad[(s0, j)] += v;
                }
                for (j, v) in bu {
                    bd[(s0, j)] += v;
                }
                for k in 1..ns {
                    ad[(s0 + k, s0 + k - 1)] = 1.0;
                }
                cd[(r, s0 + ns - 1)] = 1.0;
                for k in 1..=ns {
                    est_names.push(format!("{}_z{k}", plant.outputs[r]));
                }
            }
        }
    }
    // Estimate-delay states are ordered by `estimated`, names by row order: make them agree.
    let mut ordered = estimated.to_vec();
    ordered.sort_unstable();
    let mut names: Vec<String> = plant.states.iter().cloned().collect();
    for l in 1..=lines {
        for j in 0..m {
            names.push(format!("{}_z{l}", plant.inputs[j]));
        }
    }
    let mut est_by_e = vec![Vec::new(); estimated.len()];
    for (k, r) in ordered.iter().enumerate() {
        let e = estimated.iter().position(|x| x == r).expect("listed");
        est_by_e[e] = est_names[k * ns..(k + 1) * ns].to_vec();
    }
    names.extend(est_by_e.into_iter().flatten());
    Ok(DiscreteSystem {
        ss: StateSpace {
            a: ad,
            b: bd,
            c: cd,
            d: dd_m,
            states: Names::new(names),
            inputs: plant.inputs.clone(),
            outputs: plant.outputs.clone(),
            output_delay_s: vec![0.0; p],
        },
        dt_s: t,
    })
}

/// Tustin step sizes h_i = 2/c_i of the controller's states: pre-warped at `prewarp_rad_s` for
/// the flex-filter states, T for the others.
pub fn controller_steps(ctrl: &StateSpace, prewarp_rad_s: f64, t: f64) -> Result<Vec<f64>, ZError> {
    let filt = |s: &str| s.starts_with("flex_filter_");
    if ctrl.states.iter().any(|s| filt(s)) {
        let half = prewarp_rad_s * t / 2.0;
        if !(prewarp_rad_s.is_finite() && prewarp_rad_s > 0.0 && half < PI / 2.0 * (1.0 - 1e-6)) {
            return Err(ZError::Option {
                option: "sample_period_s",
                message: format!(
                    "the flex notch at {prewarp_rad_s} rad/s is not below the Nyquist frequency π/T = {} rad/s of T = {t} s: the pre-warped filter cannot be placed there",
                    PI / t
                ),
            });
        }
    }
    Ok(ctrl
        .states
        .iter()
        .map(|s| {
            if filt(s) {
                2.0 * (prewarp_rad_s * t / 2.0).tan() / prewarp_rad_s
            } else {
                t
            }
        })
        .collect())
}

/// The Tustin discretisation of `ctrl` with per-state steps `h` (see the module documentation).
pub fn discretise_controller(ctrl: &StateSpace, h: &[f64], t: f64) -> DiscreteSystem {
    let n = ctrl.nx();
    let (a, b, c, d) = (&ctrl.a, &ctrl.b, &ctrl.c, &ctrl.d);
    let ha = Mat::from_fn(n, n, |i, j| 0.5 * h[i] * a[(i, j)]);
    let hb = Mat::from_fn(n, ctrl.nu(), |i, j| h[i] * b[(i, j)]);
    let e = Mat::from_fn(n, n, |i, j| if i == j { 1.0 } else { 0.0 } - ha[(i, j)]);
    let lu = e.partial_piv_lu();
    let e_inv = lu.inverse();
    let reach = Pattern::of(a.as_ref()).reach();
    let ip = Mat::from_fn(n, n, |i, j| if i == j { 1.0 } else { 0.0 } + ha[(i, j)]);
    let mut ad = &ip * &e_inv;
    let mut bd = &e_inv * &hb;
    let mut cd = c * &e_inv;
    let mut ddm = d + (&cd * &hb) * 0.5;
    let pb = Pattern::of(b.as_ref());
    let pc = Pattern::of(c.as_ref());
    reach.mask(&mut ad);
    reach.times(&pb).mask(&mut bd);
    pc.times(&reach).mask(&mut cd);
    pc.times(&reach)
        .times(&pb)
        .or(&Pattern::of(d.as_ref()))
        .mask(&mut ddm);
    DiscreteSystem {
        ss: StateSpace {
            a: ad,
            b: bd,
            c: cd,
            d: ddm,
            states: ctrl.states.clone(),
            inputs: ctrl.inputs.clone(),
            outputs: ctrl.outputs.clone(),
            output_delay_s: vec![0.0; ctrl.ny()],
        },
        dt_s: t,
    }
}

/// (A, B, C, D) of a state-space system.
pub type Abcd = (Mat<f64>, Mat<f64>, Mat<f64>, Mat<f64>);

/// The w-plane system whose response at jν, ν = tan(ωT/2), is that of `sys` at z = e^{jωT}.
pub fn w_plane(sys: &StateSpace, what: &'static str) -> Result<Abcd, ZError> {
    let n = sys.nx();
    let (a, b, c, d) = (&sys.a, &sys.b, &sys.c, &sys.d);
    let ipa = Mat::from_fn(n, n, |i, j| if i == j { 1.0 } else { 0.0 } + a[(i, j)]);
    let amd = Mat::from_fn(n, n, |i, j| a[(i, j)] - if i == j { 1.0 } else { 0.0 });
    let lu = ipa.partial_piv_lu();
    let mut aw = lu.solve(&amd);
    let mut bw = lu.solve(b);
    let finite =
        |m: &Mat<f64>| (0..m.nrows()).all(|i| (0..m.ncols()).all(|j| m[(i, j)].is_finite()));
    if !finite(&aw) || !finite(&bw) {
        return Err(ZError::NyquistPole(what));
    }
    let reach = Pattern::of(a.as_ref()).reach();
    let pb = Pattern::of(b.as_ref());
    let pc = Pattern::of(c.as_ref());
    reach.mask(&mut aw);
    reach.times(&pb).mask(&mut bw);
    let i_aw = Mat::from_fn(n, n, |i, j| if i == j { 1.0 } else { 0.0 } - aw[(i, j)]);
    let mut cw = c * &i_aw;
    pc.times(&reach).mask(&mut cw);
    let mut dw = d - c * &bw;
    pc.times(&reach)
        .times(&pb)
        .or(&Pattern::of(d.as_ref()))
        .mask(&mut dw);
    Ok((aw, bw, cw, dw))
}

/// The equivalent s-plane eigenvalue s = ln(z)/T (principal branch: |Im s| ≤ π/T).
pub fn s_equivalent(z: c64, t: f64) -> c64 {
    c64::new(z.norm().ln() / t, z.im.atan2(z.re) / t)
}

/// Closed-loop eigenvalue summary of one configuration, in z.
#[derive(Debug, Clone, PartialEq)]
pub struct ZEigenSummary {
    pub config: Config,
    /// Every core eigenvalue inside the unit circle and every neutral one on or inside it.
    pub stable: bool,
    /// Largest |z| over the core eigenvalues.
    pub spectral_radius: f64,
    /// ln(spectral radius)/T: the largest real part of the equivalent s-plane eigenvalues.
    pub max_real_equiv: f64,
    /// Least damping ratio of the equivalent s = ln(z)/T (z = 0 excluded) and its ωn.
    pub min_zeta: f64,
    pub min_zeta_wn_rad_s: f64,
    /// Eigenvalues z of the closed loop without its neutral states.
    pub eigenvalues: Vec<c64>,
    pub neutral_states: Vec<String>,
    pub neutral_eigenvalues: Vec<c64>,
}

/// Eigenvalues of a discrete closed loop, neutral states split off as in the continuous case
/// (the structural zeros are exact, so the split is exact).
pub fn discrete_eigen(config: Config, cl: &DiscreteSystem) -> Result<ZEigenSummary, ZError> {
    let t = cl.dt_s;
    let a = &cl.ss.a;
    let drop = neutral_states(a);
    let keep: Vec<usize> = (0..a.nrows()).filter(|j| !drop.contains(j)).collect();
    let core = Mat::from_fn(keep.len(), keep.len(), |i, j| a[(keep[i], keep[j])]);
    let ev = crate::linalg::eigenvalues(core.as_ref()).map_err(|_| ZError::Eigen(config.name()))?;
    let neutral = if drop.is_empty() {
        Vec::new()
    } else {
        let an = Mat::from_fn(drop.len(), drop.len(), |i, j| a[(drop[i], drop[j])]);
        crate::linalg::eigenvalues(an.as_ref()).map_err(|_| ZError::Eigen(config.name()))?
    };
    let rho = ev.iter().map(|z| z.norm()).fold(0.0, f64::max);
    let (mut min_zeta, mut min_wn) = (f64::INFINITY, 0.0);
    for z in &ev {
        let s = s_equivalent(*z, t);
        if !(s.re.is_finite() && s.im.is_finite()) {
            continue;
        }
        let (wn, zeta) = wn_zeta(s);
        if wn > 0.0 && zeta < min_zeta {
            min_zeta = zeta;
            min_wn = wn;
        }
    }
    Ok(ZEigenSummary {
        config,
        stable: rho < 1.0 && neutral.iter().all(|z| z.norm() <= 1.0),
        spectral_radius: rho,
        max_real_equiv: rho.ln() / t,
        min_zeta,
        min_zeta_wn_rad_s: min_wn,
        eigenvalues: ev,
        neutral_states: drop.iter().map(|&j| cl.ss.states[j].clone()).collect(),
        neutral_eigenvalues: neutral,
    })
}

/// Plant and controller connected at the seven break points, loops in `closed` closed: the
/// discrete system from the seven demand injections to the seven computed demands (states:
/// plant, then controller), as [`crate::control::closed_loop`] is in s.
pub fn discrete_feedback(
    p: &DiscreteSystem,
    k: &DiscreteSystem,
    closed: &[LoopId],
) -> DiscreteSystem {
    let (pp, kk) = (&p.ss, &k.ss);
    let (n, nc) = (pp.nx(), kk.nx());
    let mut s = Mat::<f64>::zeros(7, 7);
    for l in closed {
        s[(l.index(), l.index())] = 1.0;
    }
    // v = G (d + S C_k ξ + S D_k C_p x), G = (I − S D_k D_p)⁻¹ (identity when D_p = 0).
    let g = (Mat::<f64>::identity(7, 7) - &s * &kk.d * &pp.d)
        .partial_piv_lu()
        .inverse();
    let v_x = &g * &s * &kk.d * &pp.c;
    let v_xi = &g * &s * &kk.c;
    let y_x = &pp.c + &pp.d * &v_x;
    let y_xi = &pp.d * &v_xi;
    let y_d = &pp.d * &g;
    let top_x = &pp.a + &pp.b * &v_x;
    let top_xi = &pp.b * &v_xi;
    let bot_x = &kk.b * &y_x;
    let bot_xi = &kk.a + &kk.b * &y_xi;
    let b_top = &pp.b * &g;
    let b_bot = &kk.b * &y_d;
    let c_x = &kk.d * &y_x;
    let c_xi = &kk.c + &kk.d * &y_xi;
    let d = &kk.d * &y_d;
    let nt = n + nc;
    let a = Mat::from_fn(nt, nt, |i, j| match (i < n, j < n) {
        (true, true) => top_x[(i, j)],
        (true, false) => top_xi[(i, j - n)],
        (false, true) => bot_x[(i - n, j)],
        (false, false) => bot_xi[(i - n, j - n)],
    });
    let b = Mat::from_fn(nt, 7, |i, j| {
        if i < n {
            b_top[(i, j)]
        } else {
            b_bot[(i - n, j)]
        }
    });
    let c = Mat::from_fn(
        7,
        nt,
        |i, j| if j < n { c_x[(i, j)] } else { c_xi[(i, j - n)] },
    );
    let names: Vec<String> = ALL_LOOPS.iter().map(|l| l.name().to_string()).collect();
    DiscreteSystem {
        ss: StateSpace {
            a,
            b,
            c,
            d,
            states: Names::new(pp.states.iter().chain(kk.states.iter()).cloned().collect()),
            inputs: Names::new(names.iter().map(|n| format!("{n}_injected")).collect()),
            outputs: Names::new(names),
            output_delay_s: vec![0.0; 7],
        },
        dt_s: p.dt_s,
    }
}

/// Plant and controller response scratch, P(jν), K(jν) and K·P.
type Scratch = (
    ResponseScratch,
    ResponseScratch,
    Mat<c64>,
    Mat<c64>,
    Mat<c64>,
);

/// The discrete pieces of one case.
pub struct DiscreteCaseModel {
    pub opts: SampledOptions,
    /// The continuous plant from the seven demands to the controller's inputs (no delays).
    pub plant_continuous: StateSpace,
    /// The continuous controller and its Tustin steps.
    pub controller_continuous: StateSpace,
    pub controller_steps_s: Vec<f64>,
    /// Rows of `plant_continuous` that get the extra estimate z⁻¹.
    pub estimated_rows: Vec<usize>,
    pub plant: DiscreteSystem,
    pub controller: DiscreteSystem,
    plant_resp: BlockResponse,
    ctrl_resp: BlockResponse,
    scratch: RefCell<Scratch>,
}

impl DiscreteCaseModel {
    pub fn new(
        v: &Vehicle,
        design: &Design,
        aopts: &AnalysisOptions,
        zopts: &SampledOptions,
    ) -> Result<DiscreteCaseModel, ZError> {
        zopts.validate()?;
        let t = zopts.sample_period_s;
        let mut po = aopts
            .plant
            .clone()
            .unwrap_or_else(|| PlantOptions::from_vehicle(v));
        // Exact form without Padé states; its output delays are replaced by the sampled ones.
        po.delays = DelayModel::Exact;
        let plant = build_plant(v, &po)?;
        let ctrl = controller_ss(design, aopts.flex_filters);
        let (rows, mix) = interconnect_parts(&plant, &ctrl);
        let p = &plant.ss;
        let plant_c = StateSpace {
            a: p.a.clone(),
            b: &p.b * &mix,
            c: Mat::from_fn(rows.len(), p.nx(), |i, j| p.c[(rows[i], j)]),
            d: Mat::from_fn(rows.len(), p.nu(), |i, j| p.d[(rows[i], j)]) * &mix,
            states: p.states.clone(),
            inputs: Names::new(
                ALL_LOOPS
                    .iter()
                    .map(|l| format!("{}_demand", l.name()))
                    .collect(),
            ),
            outputs: ctrl.inputs.clone(),
            output_delay_s: vec![0.0; rows.len()],
        };
        let estimated: Vec<usize> = ctrl
            .inputs
            .iter()
            .enumerate()
            .filter(|(_, n)| ESTIMATED_SIGNALS.contains(&n.as_str()))
            .map(|(i, _)| i)
            .collect();
        let plant_d = discretise_plant(&plant_c, &estimated, zopts)?;
        let h = controller_steps(&ctrl, design.filter.notch_rad_s, t)?;
        let ctrl_d = discretise_controller(&ctrl, &h, t);
        let (aw, bw, cw, dw) = w_plane(&plant_d.ss, "plant")?;
        let plant_resp = BlockResponse::new(
            aw.as_ref(),
            bw.as_ref(),
            cw.as_ref(),
            dw.as_ref(),
            &vec![0.0; cw.nrows()],
        );
        let nc = ctrl.nx();
        let ka = Mat::from_fn(nc, nc, |i, j| 0.5 * h[i] * ctrl.a[(i, j)]);
        let kb = Mat::from_fn(nc, ctrl.nu(), |i, j| 0.5 * h[i] * ctrl.b[(i, j)]);
        let ctrl_resp = BlockResponse::new(
            ka.as_ref(),
            kb.as_ref(),
            ctrl.c.as_ref(),
            ctrl.d.as_ref(),
            &[0.0; 7],
        );
        let scratch = RefCell::new((
            plant_resp.scratch(),
            ctrl_resp.scratch(),
            Mat::zeros(0, 0),
            Mat::zeros(0, 0),
            Mat::zeros(7, 7),
        ));
        Ok(DiscreteCaseModel {
            opts: zopts.clone(),
            plant_continuous: plant_c,
            controller_continuous: ctrl,
            controller_steps_s: h,
            estimated_rows: estimated,
            plant: plant_d,
            controller: ctrl_d,
            plant_resp,
            ctrl_resp,
            scratch,
        })
    }

    /// L(e^{jωT}) with every loop open (7×7): −K(z)·P(z), z = e^{jωT}.
    pub fn loop_transfer(&self, w: f64) -> Mat<c64> {
        let l = self.loop_matrix(w);
        Mat::from_fn(7, 7, |i, j| l[i][j])
    }

    fn loop_matrix(&self, w: f64) -> LoopMatrix {
        let nu = (0.5 * w * self.opts.sample_period_s).tan();
        let mut guard = self.scratch.borrow_mut();
        let (sp, sk, pm, k, kp) = &mut *guard;
        self.plant_resp.eval_into(nu, pm, sp);
        self.ctrl_resp.eval_into(nu, k, sk);
        faer::linalg::matmul::matmul(
            kp.as_mut(),
            faer::Accum::Replace,
            k.as_ref(),
            pm.as_ref(),
            c64::new(1.0, 0.0),
            faer::get_global_parallelism(),
        );
        let mut l = [[c64::new(0.0, 0.0); 7]; 7];
        for (i, row) in l.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = -kp[(i, j)];
            }
        }
        l
    }

    /// The closed loop of the loops `closed` (see [`discrete_feedback`]).
    pub fn closed_loop(&self, closed: &[LoopId]) -> DiscreteSystem {
        discrete_feedback(&self.plant, &self.controller, closed)
    }

    /// The broken loop of `lp` with `closed` (not containing `lp`) closed, SISO, with
    /// transfer L(z) (negative-feedback convention, as [`crate::control::open_loop_ss`]).
    pub fn open_loop(&self, closed: &[LoopId], lp: LoopId) -> DiscreteSystem {
        let cl = self.closed_loop(closed);
        let i = lp.index();
        let mut ss = cl.ss.select(&[i], &[i]);
        ss.c = -&ss.c;
        ss.d = -&ss.d;
        ss.inputs = Names::new(vec![format!("{}_injected", lp.name())]);
        ss.outputs = Names::new(vec![format!("minus_{}_computed", lp.name())]);
        DiscreteSystem { ss, dt_s: cl.dt_s }
    }
}

/// Everything computed for one case in z.
#[derive(Debug, Clone, PartialEq)]
pub struct ZCaseAnalysis {
    pub opts: SampledOptions,
    pub eigen: Vec<ZEigenSummary>,
    /// Margins of every loop; frequencies in rad/s (continuous-time ω of z = e^{jωT}).
    pub loops: Vec<LoopResult>,
    /// States of the discrete closed loop.
    pub states: usize,
    pub frequency_points: usize,
    /// Describing-function check of each RCS loop in `rcs_only` and `blended` on
    /// L(e^{jωT}) (empty without describing-function tables).
    pub limit_cycles: Vec<LimitCycleRow>,
}

impl ZCaseAnalysis {
    /// The same results in the form of the continuous analysis (as a sweep stores them):
    /// eigenvalues z, `max_real` = ln(spectral radius)/T, damping of the equivalent s.
    pub fn into_case_analysis(self) -> crate::analysis::CaseAnalysis {
        crate::analysis::CaseAnalysis {
            eigen: self
                .eigen
                .into_iter()
                .map(|e| crate::analysis::EigenSummary {
                    config: e.config,
                    stable: e.stable,
                    max_real: e.max_real_equiv,
                    min_zeta: e.min_zeta,
                    min_zeta_wn_rad_s: e.min_zeta_wn_rad_s,
                    eigenvalues: e.eigenvalues,
                    neutral_states: e.neutral_states,
                    neutral_eigenvalues: e.neutral_eigenvalues,
                })
                .collect(),
            loops: self.loops,
            states: self.states,
            limit_cycles: self.limit_cycles,
            frequency_points: self.frequency_points,
            sample_period_s: Some(self.opts.sample_period_s),
        }
    }

    /// The delay margin in samples, dm_s / T.
    pub fn delay_margin_samples(&self, m: &LoopMargins) -> Option<f64> {
        m.dm_s.map(|d| d / self.opts.sample_period_s)
    }
}

/// Adds the crossing of the negative real axis at the Nyquist frequency, where a discrete
/// loop's response is real, to margins found on a grid that stops just short of it.
fn add_nyquist_crossing(m: &mut LoopMargins, w_nyq: f64, l: c64) {
    if !(l.re < 0.0 && l.re.is_finite()) {
        return;
    }
    let gm = -20.0 * l.re.abs().log10();
    m.crossovers.push(Crossover {
        kind: CrossoverKind::Phase,
        freq_rad_s: w_nyq,
        margin: gm,
    });
    if gm >= 0.0 {
        if m.gm_high_db.is_none_or(|g| gm < g) {
            m.gm_high_db = Some(gm);
            m.gm_high_freq_rad_s = Some(w_nyq);
        }
    } else if m.gm_low_db.is_none_or(|g| gm > g) {
        m.gm_low_db = Some(gm);
        m.gm_low_freq_rad_s = Some(w_nyq);
    }
}

/// The full z-domain analysis of one case (no describing-function check).
pub fn analyze_case_z(
    v: &Vehicle,
    design: &Design,
    opts: &AnalysisOptions,
    zopts: &SampledOptions,
) -> Result<ZCaseAnalysis, ZError> {
    analyze_case_z_with_df(v, design, opts, zopts, None)
}

/// The full z-domain analysis of one case; with `df`, also the limit-cycle check of the RCS
/// loops on L(e^{jωT}) (tables from [`crate::limitcycle::rcs_describing_sampled`] for
/// modulators tied to the sampling, or [`crate::limitcycle::rcs_describing`] for modulators
/// at their own period). The search stays below 0.95 of the Nyquist frequency.
pub fn analyze_case_z_with_df(
    v: &Vehicle,
    design: &Design,
    opts: &AnalysisOptions,
    zopts: &SampledOptions,
    df: Option<&RcsDescribing>,
) -> Result<ZCaseAnalysis, ZError> {
    let model = DiscreteCaseModel::new(v, design, opts, zopts)?;
    let t = zopts.sample_period_s;
    let mut eigen = Vec::with_capacity(3);
    for cfg in CONFIGS {
        eigen.push(discrete_eigen(cfg, &model.closed_loop(&cfg.loops()))?);
    }
    // Grid clusters at the lightly damped equivalent s-plane poles (aliased into the band
    // below Nyquist by the principal logarithm).
    let flex = opts.plant.as_ref().map_or(v.options.flex, |p| p.flex);
    let mut resonances: Vec<c64> = eigen
        .iter()
        .flat_map(|e| e.eigenvalues.iter().map(|z| s_equivalent(*z, t)))
        .filter(|s| s.re.is_finite())
        .collect();
    for m in v.flex.modes.iter().filter(|_| flex) {
        let w = m.frequency_rad_s * v.flex.frequency_scale;
        let s = c64::new(-m.damping * w, w * (1.0 - m.damping * m.damping).sqrt());
        let z = c64::new(
            (s.re * t).exp() * (s.im * t).cos(),
            (s.re * t).exp() * (s.im * t).sin(),
        );
        resonances.push(s_equivalent(z, t));
    }
    if let Ok(p) = crate::linalg::eigenvalues(model.controller.ss.a.as_ref()) {
        resonances.extend(
            p.iter()
                .map(|z| s_equivalent(*z, t))
                .filter(|s| s.re.is_finite()),
        );
    }
    // The notch zeros (as in s), through the Tustin map of the discrete controller.
    if opts.flex_filters {
        let half = c64::new(0.5 * t, 0.0);
        let one = c64::new(1.0, 0.0);
        resonances.extend(
            design
                .filter
                .notch_zeros()
                .iter()
                .map(|&s| s_equivalent((one + half * s) / (one - half * s), t))
                .filter(|s| s.re.is_finite()),
        );
    }
    let w_nyq = zopts.nyquist_rad_s();
    // The grid stops just short of π/T, where tan(ωT/2) is infinite; the crossing there is
    // checked from L(−1) itself.
    let w_top = opts.w_max_rad_s.min(w_nyq * (1.0 - 1e-6));
    let reaches_nyquist = opts.w_max_rad_s >= w_top
        && w_top < opts.w_max_rad_s.max(w_nyq)
        && opts.w_max_rad_s >= w_nyq * (1.0 - 1e-6);
    // Delays around a sampled loop (the sensors' transport delays are not modelled in z):
    // the computational delay, the estimate's samples and one more period for the hold and
    // the sampling.
    let delay_s = zopts.input_delay_s + (zopts.estimate_delay_samples as f64 + 1.0) * t;
    let mut grid = analysis_grid(
        opts.w_min_rad_s,
        w_top,
        opts.per_decade,
        delay_s,
        &merge_resonances(resonances),
    );
    let flex_lo = v
        .flex
        .modes
        .first()
        .map(|m| 0.8 * m.frequency_rad_s * v.flex.frequency_scale);
    let mopts = MarginOptions {
        flex_band_rad_s: flex_lo
            .filter(|_| flex)
            .filter(|lo| *lo < w_top)
            .map(|lo| (lo, w_top)),
        ..MarginOptions::default()
    };
    if let Some(band) = mopts.flex_band_rad_s {
        densify_band(&mut grid, band, FLEX_BAND_PER_DECADE.max(opts.per_decade));
    }
    let mut index: HashMap<u64, usize, BuildHasherDefault<FreqHasher>> =
        HashMap::with_capacity_and_hasher(grid.len() * 2, Default::default());
    let mut values: Vec<LoopMatrix> = Vec::with_capacity(grid.len() * 2);
    let mut point = |w: f64, values: &mut Vec<LoopMatrix>| match index.get(&w.to_bits()) {
        Some(&k) => k,
        None => {
            values.push(model.loop_matrix(w));
            index.insert(w.to_bits(), values.len() - 1);
            values.len() - 1
        }
    };
    let pairs = crate::analysis::loop_pairs();
    // Every pair on the grid, refined where any of them changes fast (see `refine_grid`).
    let (grid, by_point) = refine_grid(&grid, pairs.len(), &mut |w, out| {
        let k = point(w, &mut values);
        for (v, (_, lp, others)) in out.iter_mut().zip(&pairs) {
            *v = schur_loop(&values[k], lp.index(), others);
        }
    });
    let n = grid.len();
    let ln_w: Vec<f64> = grid.iter().map(|w| w.ln()).collect();
    let mut loops = Vec::with_capacity(pairs.len());
    for (p, (cfg, lp, others)) in pairs.iter().enumerate() {
        let row: Vec<c64> = (0..n).map(|k| by_point[k * pairs.len() + p]).collect();
        let mut f = |w: f64| {
            let k = point(w, &mut values);
            schur_loop(&values[k], lp.index(), others)
        };
        let on_grid = GridResponse {
            w: &grid,
            ln_w: &ln_w,
            l: &row,
        };
        let mut margins = loop_margins_on_grid(on_grid, &mut f, &mopts);
        if reaches_nyquist {
            let l = f(w_nyq);
            add_nyquist_crossing(&mut margins, w_nyq, l);
            margins.evaluations += 1;
        }
        let response = opts.keep_responses.then(|| (grid.clone(), row));
        loops.push(LoopResult {
            config: *cfg,
            lp: *lp,
            margins,
            response,
        });
    }
    let limit_cycles = match df {
        Some(df) => {
            // Searched below the Nyquist frequency; the scan is rebuilt only when that cuts
            // the tables' band.
            let cut;
            let df = if df.freq_range_rad_s.1 <= 0.95 * w_nyq {
                df
            } else {
                cut = df.below(0.95 * w_nyq)?;
                &cut
            };
            let mut loop_at = |w: f64, lp: usize, others: &[usize]| {
                let k = point(w, &mut values);
                schur_loop(&values[k], lp, others)
            };
            crate::analysis::rcs_limit_cycles(df, &grid, &mut loop_at, None)?
        }
        None => Vec::new(),
    };
    Ok(ZCaseAnalysis {
        opts: zopts.clone(),
        eigen,
        loops,
        states: model.plant.ss.nx() + model.controller.ss.nx(),
        frequency_points: values.len(),
        limit_cycles,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn siso(a: &[&[f64]], b: &[f64], c: &[f64], d: f64) -> StateSpace {
        let n = a.len();
        StateSpace {
            a: Mat::from_fn(n, n, |i, j| a[i][j]),
            b: Mat::from_fn(n, 1, |i, _| b[i]),
            c: Mat::from_fn(1, n, |_, j| c[j]),
            d: Mat::from_fn(1, 1, |_, _| d),
            states: Names::new((0..n).map(|i| format!("x{i}")).collect()),
            inputs: Names::new(vec!["u".into()]),
            outputs: Names::new(vec!["y".into()]),
            output_delay_s: vec![0.0],
        }
    }

    fn dense_response(s: &StateSpace, z: c64) -> c64 {
        let n = s.nx();
        let m = Mat::<c64>::from_fn(
            n,
            n,
            |i, j| if i == j { z } else { c64::new(0.0, 0.0) } - c64::new(s.a[(i, j)], 0.0),
        );
        let b = Mat::<c64>::from_fn(n, 1, |i, _| c64::new(s.b[(i, 0)], 0.0));
        let x = m.partial_piv_lu().solve(&b);
        let mut acc = c64::new(s.d[(0, 0)], 0.0);
        for i in 0..n {
            acc += c64::new(s.c[(0, i)], 0.0) * x[(i, 0)];
        }
        acc
    }

    #[test]
    fn fractional_delay_lag_matches_the_modified_z_transform() {
        // ẋ = −p x + p u, y = x, input delayed by τ = d T + f. Modified z-transform of
        // e^{−sτ} p/(s+p) with ZOH (f > 0): z^{−d−1} [ (1 − e^{−p(T−f)}) z + e^{−p(T−f)} − e^{−pT} ] / (z − e^{−pT}).
        let (p, t) = (3.0, 0.04);
        let plant = siso(&[&[-p]], &[p], &[1.0], 0.0);
        for (tau, d) in [(0.013, 0usize), (0.02, 0), (0.071, 1)] {
            let o = SampledOptions {
                sample_period_s: t,
                input_delay_s: tau,
                estimate_delay_samples: 0,
            };
            let f = tau - d as f64 * t;
            let sys = discretise_plant(&plant, &[], &o).unwrap();
            assert_eq!(sys.ss.nx(), 1 + d + 1);
            let e = (-p * t).exp();
            let ef = (-p * (t - f)).exp();
            for w in [0.1, 3.0, 50.0] {
                let z = c64::new((w * t).cos(), (w * t).sin());
                let zinv = c64::new(1.0, 0.0) / z;
                let mut zd = c64::new(1.0, 0.0);
                for _ in 0..=d {
                    zd *= zinv;
                }
                let want = zd * (z * (1.0 - ef) + c64::new(ef - e, 0.0)) / (z - c64::new(e, 0.0));
                let got = dense_response(&sys.ss, z);
                assert!(
                    (got - want).norm() < 1e-13,
                    "τ={tau} w={w}: {got:?} vs {want:?}"
                );
            }
        }
    }

    #[test]
    fn whole_sample_delay_is_a_power_of_z() {
        let plant = siso(&[&[0.0, 1.0], &[-4.0, -0.4]], &[0.0, 4.0], &[1.0, 0.0], 0.0);
        let t = 0.05;
        let base = discretise_plant(
            &plant,
            &[],
            &SampledOptions {
                sample_period_s: t,
                input_delay_s: 0.0,
                estimate_delay_samples: 0,
            },
        )
        .unwrap();
        let del = discretise_plant(
            &plant,
            &[],
            &SampledOptions {
                sample_period_s: t,
                input_delay_s: 3.0 * t,
                estimate_delay_samples: 0,
            },
        )
        .unwrap();
        assert_eq!(del.ss.nx(), 2 + 3);
        for w in [0.2, 2.0, 40.0] {
            let z = c64::new((w * t).cos(), (w * t).sin());
            let want = dense_response(&base.ss, z) / (z * z * z);
            assert!((dense_response(&del.ss, z) - want).norm() < 1e-13);
        }
    }

    #[test]
    fn estimate_delay_and_feedthrough() {
        // y = u (pure feedthrough) with no computational delay, one extra z⁻¹: y_k = u_{k−1}.
        let plant = StateSpace {
            a: Mat::zeros(0, 0),
            b: Mat::zeros(0, 1),
            c: Mat::zeros(1, 0),
            d: Mat::from_fn(1, 1, |_, _| 2.0),
            states: Names::new(vec![]),
            inputs: Names::new(vec!["u".into()]),
            outputs: Names::new(vec!["y".into()]),
            output_delay_s: vec![0.0],
        };
        let o = SampledOptions {
            sample_period_s: 0.1,
            input_delay_s: 0.0,
            estimate_delay_samples: 2,
        };
        let sys = discretise_plant(&plant, &[0], &o).unwrap();
        assert_eq!(sys.ss.nx(), 2);
        assert_eq!(
            sys.ss.states.as_slice(),
            &["y_z1".to_string(), "y_z2".to_string()]
        );
        let z = c64::new(0.3f64.cos(), 0.3f64.sin());
        assert!((dense_response(&sys.ss, z) - c64::new(2.0, 0.0) / (z * z)).norm() < 1e-14);
    }

    #[test]
    fn w_plane_response_equals_the_unit_circle_response() {
        let plant = siso(
            &[&[-0.5, 2.0, 0.0], &[-2.0, -0.5, 0.0], &[1.0, 0.0, -30.0]],
            &[1.0, 0.0, 0.0],
            &[0.0, 0.3, 1.0],
            0.1,
        );
        let t = 0.04;
        let sys = discretise_plant(
            &plant,
            &[],
            &SampledOptions {
                sample_period_s: t,
                input_delay_s: 0.02,
                estimate_delay_samples: 0,
            },
        )
        .unwrap();
        let (aw, bw, cw, dw) = w_plane(&sys.ss, "test").unwrap();
        let r = BlockResponse::new(aw.as_ref(), bw.as_ref(), cw.as_ref(), dw.as_ref(), &[0.0]);
        for w in [1e-3, 0.7, 2.0, 30.0, 78.0] {
            let z = c64::new((w * t).cos(), (w * t).sin());
            let want = dense_response(&sys.ss, z);
            let got = r.eval((w * t / 2.0).tan())[(0, 0)];
            assert!(
                (got - want).norm() <= 1e-12 * want.norm().max(1e-3),
                "w={w}: {got:?} vs {want:?}"
            );
        }
    }

    #[test]
    fn prewarped_tustin_notch_is_exact_at_the_notch() {
        // A notch (s² + 2 d ζ ω s + ω²)/(s² + 2 ζ ω s + ω²) discretised with pre-warping at ω:
        // the discrete response at e^{jωT} equals the continuous one at jω (= d).
        let (wn, zeta, depth, t) = (9.4, 0.5, 0.05, 0.04);
        let ctrl = StateSpace {
            a: Mat::from_fn(2, 2, |i, j| {
                [[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]][i][j]
            }),
            b: Mat::from_fn(2, 1, |i, _| [0.0, 1.0][i]),
            c: Mat::from_fn(1, 2, |_, j| [0.0, 2.0 * zeta * wn * (depth - 1.0)][j]),
            d: Mat::from_fn(1, 1, |_, _| 1.0),
            states: Names::new(vec!["flex_filter_q_1".into(), "flex_filter_q_2".into()]),
            inputs: Names::new(vec!["u".into()]),
            outputs: Names::new(vec!["y".into()]),
            output_delay_s: vec![0.0],
        };
        let h = controller_steps(&ctrl, wn, t).unwrap();
        let kd = discretise_controller(&ctrl, &h, t);
        let z = c64::new((wn * t).cos(), (wn * t).sin());
        let g = dense_response(&kd.ss, z);
        assert!((g - c64::new(depth, 0.0)).norm() < 1e-12, "{g:?}");
        // Plain Tustin (h = T) would put the notch at (2/T)·atan(ωT/2) instead: not exact.
        let plain = discretise_controller(&ctrl, &[t, t], t);
        assert!((dense_response(&plain.ss, z) - c64::new(depth, 0.0)).norm() > 1e-3);
        // Above Nyquist the pre-warp is refused, naming the option.
        let e = controller_steps(&ctrl, 100.0, t).unwrap_err().to_string();
        assert!(
            e.starts_with("sample_period_s:") && e.contains("Nyquist"),
            "{e}"
        );
    }

    #[test]
    fn options_are_validated_with_the_option_named() {
        let bad = |o: SampledOptions| o.validate().unwrap_err().to_string();
        let d = SampledOptions::default();
        assert!(bad(SampledOptions {
            sample_period_s: 0.0,
            ..d.clone()
        })
        .starts_with("sample_period_s: expected a sampling period in (0, 1] s"));
        assert!(bad(SampledOptions {
            sample_period_s: 40.0,
            ..d.clone()
        })
        .starts_with("sample_period_s:"));
        assert!(bad(SampledOptions {
            input_delay_s: -0.01,
            ..d.clone()
        })
        .starts_with("input_delay_s: expected a computational delay ≥ 0 s"));
        assert!(bad(SampledOptions {
            input_delay_s: 3.0,
            ..d.clone()
        })
        .contains("more than 50 sampling periods"));
        assert!(bad(SampledOptions {
            estimate_delay_samples: 51,
            ..d.clone()
        })
        .starts_with("estimate_delay_samples:"));
        assert_eq!(
            SampledOptions {
                input_delay_s: 0.08,
                ..d.clone()
            }
            .input_delay_split(),
            (2, 0.0)
        );
        let (k, f) = SampledOptions {
            input_delay_s: 0.05,
            ..d
        }
        .input_delay_split();
        assert_eq!(k, 1);
        assert!((f - 0.01).abs() < 1e-15);
    }

    #[test]
    fn s_equivalent_inverts_the_exponential() {
        let t = 0.04;
        let s = c64::new(-0.3, 12.0);
        let z = c64::new(
            (s.re * t).exp() * (s.im * t).cos(),
            (s.re * t).exp() * (s.im * t).sin(),
        );
        let back = s_equivalent(z, t);
        assert!((back - s).norm() < 1e-12);
    }
}
