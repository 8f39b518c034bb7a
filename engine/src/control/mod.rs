//! The flight control system: LQR design at the nominal point, the controller as a
//! state-space system, and its interconnection with the plant at seven break points.
//!
//! **Design** (the source's two-step procedure, per axis, on rigid design models):
//! 1. surfaces only (RCS loops open): LQR on the design model with the aero demand input;
//! 2. RCS with the surface loop closed: LQR on A − B_aero·K_aero with the RCS demand inputs.
//!
//! * Pitch design states `[q, θ, α, ∫α]`, inputs: aero q̇ demand (through KSmix), RCS q̇ and
//!   a_z demands (through KJmix). The phugoid states (V, h) are left out of the design model,
//!   as the phugoid is three orders of magnitude slower than the attitude loop.
//! * Lateral design states `[p_s, r_tc, β, μ, ∫β]` in stability axes: p_s, r_s the rates
//!   about and normal to V₀, r_tc = r_s − (g cos γ/V)·μ the yaw rate about its
//!   coordinated-turn value, μ = ∫p_s the roll angle about the velocity vector (what a roll
//!   command about V₀ regulates), ∫β. Inputs: aero and RCS roll and yaw demands.
//!
//! **Controller** (held fixed in a sweep): flex filters (second-order low-pass × notch) on
//! the three rate-gyro signals, the body → stability rate transform with turn coordination,
//! the α-, p_s- and β-integrators, and the four gain matrices. Its seven outputs are the
//! demands `roll_rcs pitch_rcs yaw_rcs nz_rcs roll_aero pitch_aero yaw_aero`, which the
//! mixing logic turns into throttles (KJmix) and surface commands (KSmix).

mod interconnect;

pub use interconnect::{
    closed_loop, demand_mixing, interconnect_parts, measured_part, open_loop_ss, Config,
    DemandSeries, LoopId, MeasuredPart, ALL_LOOPS, CONFIGS,
};

use faer::{c64, Mat, MatRef};

use crate::plant::{build_plant, idx, Plant, PlantError, PlantOptions};
use crate::riccati::{lqr, RiccatiError};
use crate::ss::{Names, StateSpace};
use crate::vehicle::{RateAxes, Vehicle};

/// Why a controller could not be designed.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error(transparent)]
    Plant(#[from] PlantError),
    #[error("LQR for the {step} design: {source}")]
    Lqr {
        step: &'static str,
        #[source]
        source: RiccatiError,
    },
    #[error("the plant has no output named `{0}`, which the controller needs")]
    MissingOutput(String),
}

/// The designed gains and filters, fixed for a sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct Design {
    /// 1×4 on [q, θ, α, ∫α] → aero pitch demand.
    pub k_pitch_aero: Mat<f64>,
    /// 2×4 on [q, θ, α, ∫α] → RCS pitch and a_z demands.
    pub k_pitch_rcs: Mat<f64>,
    /// 2×5 on [p_s, r_tc, β, μ, ∫β] → aero roll and yaw demands.
    pub k_lateral_aero: Mat<f64>,
    /// 2×5 on [p_s, r_tc, β, μ, ∫β] → RCS roll and yaw demands.
    pub k_lateral_rcs: Mat<f64>,
    /// α₀ used by the rate transform.
    pub alpha0_rad: f64,
    /// Turn-coordination gain g·cos γ₀/V₀.
    pub k_turn: f64,
    pub filter: FlexFilter,
    /// Gains of ∫Nz (g·s) into the aero pitch demand (rad/s² per g·s) and the RCS a_z demand
    /// (ft/s² per g·s): phugoid damping, the source's "Nz and Nz-integral feedback".
    pub nz_integral_gain_aero: f64,
    pub nz_integral_gain_rcs: f64,
    pub gravity_ft_s2: f64,
    /// The design models (for reports and tests): pitch (4 states) and lateral (5 states),
    /// with their aero and RCS input matrices.
    pub pitch_model: DesignModel,
    pub lateral_model: DesignModel,
}

/// A design plant and its two input matrices.
#[derive(Debug, Clone, PartialEq)]
pub struct DesignModel {
    pub a: Mat<f64>,
    pub b_aero: Mat<f64>,
    pub b_rcs: Mat<f64>,
}

/// Low-pass × notch on each rate-gyro signal:
/// F(s) = ω_l²/(s² + 2ζ_l ω_l s + ω_l²) · (s² + 2 d w ω_n s + ω_n²)/(s² + 2 w ω_n s + ω_n²).
#[derive(Debug, Clone, PartialEq)]
pub struct FlexFilter {
    pub lowpass_rad_s: f64,
    pub lowpass_damping: f64,
    pub notch_rad_s: f64,
    pub notch_width: f64,
    pub notch_depth: f64,
}

impl FlexFilter {
    /// The notch's zeros, s² + 2·d·w·ω_n·s + ω_n² = 0 (upper half plane first): lightly
    /// damped (ζ = d·w), so the loops through the filter swing fast about ω_n.
    pub fn notch_zeros(&self) -> [c64; 2] {
        let (wn, zeta) = (self.notch_rad_s, self.notch_depth * self.notch_width);
        let (re, im) = (-zeta * wn, wn * (1.0 - zeta * zeta).max(0.0).sqrt());
        [c64::new(re, im), c64::new(re, -im)]
    }

    /// Controllable-form (A, B, C, D) of the 4th-order filter.
    pub fn state_space(&self) -> (Mat<f64>, [f64; 4], [f64; 4], f64) {
        // Cascade: low-pass (states x1, x2 = x1') then notch (x3, x4 = x3').
        let (wl, zl) = (self.lowpass_rad_s, self.lowpass_damping);
        let (wn, w, d) = (self.notch_rad_s, self.notch_width, self.notch_depth);
        let mut a = Mat::zeros(4, 4);
        // low-pass: x1'' = −wl² x1 − 2 zl wl x1' + wl² u, y_l = x1
        a[(0, 1)] = 1.0;
        a[(1, 0)] = -wl * wl;
        a[(1, 1)] = -2.0 * zl * wl;
        let b = [0.0, wl * wl, 0.0, 0.0];
        // notch driven by y_l = x1: x3'' = −wn² x3 − 2 w wn x3' + y_l,
        // y = y_l + (wn² − wn²) x3 + (2 d w wn − 2 w wn) x3' = y_l + 2 w wn (d − 1) x3'
        a[(2, 3)] = 1.0;
        a[(3, 2)] = -wn * wn;
        a[(3, 3)] = -2.0 * w * wn;
        a[(3, 0)] = 1.0;
        let c = [1.0, 0.0, 0.0, 2.0 * w * wn * (d - 1.0)];
        (a, b, c, 0.0)
    }
}

fn sub_matrix(m: MatRef<'_, f64>, rows: &[usize], cols: &[usize]) -> Mat<f64> {
    Mat::from_fn(rows.len(), cols.len(), |i, j| m[(rows[i], cols[j])])
}

fn lqr_gain(
    step: &'static str,
    a: &Mat<f64>,
    b: &Mat<f64>,
    q: &[f64],
    r: &[f64],
) -> Result<Mat<f64>, ControlError> {
    let qm = Mat::from_fn(q.len(), q.len(), |i, j| if i == j { q[i] } else { 0.0 });
    let rm = Mat::from_fn(r.len(), r.len(), |i, j| if i == j { r[i] } else { 0.0 });
    lqr(a.as_ref(), b.as_ref(), qm.as_ref(), rm.as_ref())
        .map(|l| l.k)
        .map_err(|source| ControlError::Lqr { step, source })
}

/// The pitch and lateral design models of a vehicle (rigid body, stability axes).
pub fn design_models(v: &Vehicle) -> Result<(DesignModel, DesignModel, Plant), ControlError> {
    let rigid = build_plant(v, &PlantOptions::rigid(RateAxes::Stability, true))?;
    let (a, b) = (&rigid.ss.a, &rigid.ss.b);
    let nj = v.thrusters.len();
    let ns = v.surfaces.len();
    let thr: Vec<usize> = (0..nj).collect();
    let srf: Vec<usize> = (nj..nj + ns).collect();
    let b_jets = sub_matrix(b.as_ref(), &(0..idx::RIGID).collect::<Vec<_>>(), &thr);
    let b_surf = sub_matrix(b.as_ref(), &(0..idx::RIGID).collect::<Vec<_>>(), &srf);
    let mix = &rigid.mixing;
    // Effect of each demand on the rigid states: B·KSmix, B·KJmix (10×3, 10×4).
    let surf_dem = &b_surf * &mix.ksmix;
    let jet_dem = &b_jets * &mix.kjmix;

    // Pitch: [q, θ, α] + ∫α.
    let pr = [idx::Q, idx::THETA, idx::ALPHA];
    let mut ap = Mat::zeros(4, 4);
    for i in 0..3 {
        for j in 0..3 {
            ap[(i, j)] = a[(pr[i], pr[j])];
        }
    }
    ap[(3, 2)] = 1.0;
    let bp_aero = Mat::from_fn(4, 1, |i, _| if i < 3 { surf_dem[(pr[i], 1)] } else { 0.0 });
    let bp_rcs = Mat::from_fn(4, 2, |i, j| {
        if i < 3 {
            jet_dem[(pr[i], [1, 3][j])]
        } else {
            0.0
        }
    });

    // Lateral: body (p, r, β) → stability (p_s, r_s, β), μ, ∫β, then r_tc = r_s − k μ.
    let al = v.flight.alpha_rad;
    let (sa, ca) = al.sin_cos();
    let t = [[ca, sa, 0.0], [-sa, ca, 0.0], [0.0, 0.0, 1.0]];
    let t_inv = [[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]];
    let lb = [idx::P, idx::R, idx::BETA];
    let a3 = Mat::from_fn(3, 3, |i, j| a[(lb[i], lb[j])]);
    let tm = Mat::from_fn(3, 3, |i, j| t[i][j]);
    let tim = Mat::from_fn(3, 3, |i, j| t_inv[i][j]);
    let as3 = &tm * &a3 * &tim;
    let k_turn = v.flight.gravity_ft_s2 * v.flight.gamma_rad.cos() / v.flight.velocity_ft_s;
    let mut au = Mat::zeros(5, 5);
    for i in 0..3 {
        for j in 0..3 {
            au[(i, j)] = as3[(i, j)];
        }
    }
    au[(2, 3)] = k_turn; // β̇ = … + g cos γ sin μ / V
    au[(3, 0)] = 1.0; // μ̇ = p_s
    au[(4, 2)] = 1.0; // ∫β
    let lat_in = |dem: &Mat<f64>, cols: [usize; 2]| {
        let b3 = Mat::from_fn(3, 2, |i, j| dem[(lb[i], cols[j])]);
        let bs = &tm * &b3;
        Mat::from_fn(5, 2, |i, j| if i < 3 { bs[(i, j)] } else { 0.0 })
    };
    let bu_aero = lat_in(&surf_dem, [0, 2]);
    let bu_rcs = lat_in(&jet_dem, [0, 2]);
    // z = S u with r_tc = r_s − k μ.
    let mut s = Mat::<f64>::identity(5, 5);
    s[(1, 3)] = -k_turn;
    let mut s_inv = Mat::<f64>::identity(5, 5);
    s_inv[(1, 3)] = k_turn;
    let al5 = &s * &au * &s_inv;
    let bl_aero = &s * &bu_aero;
    let bl_rcs = &s * &bu_rcs;
    Ok((
        DesignModel {
            a: ap,
            b_aero: bp_aero,
            b_rcs: bp_rcs,
        },
        DesignModel {
            a: al5,
            b_aero: bl_aero,
            b_rcs: bl_rcs,
        },
        rigid,
    ))
}

/// Designs the controller at the vehicle's (nominal) flight condition.
pub fn design(v: &Vehicle) -> Result<Design, ControlError> {
    let (pm, lm, _) = design_models(v)?;
    let c = &v.controller;
    let k_pa = lqr_gain(
        "pitch aero (step 1)",
        &pm.a,
        &pm.b_aero,
        &c.pitch_aero.q,
        &c.pitch_aero.r,
    )?;
    let a_p2 = &pm.a - &pm.b_aero * &k_pa;
    let k_pr = lqr_gain(
        "pitch RCS (step 2)",
        &a_p2,
        &pm.b_rcs,
        &c.pitch_rcs.q,
        &c.pitch_rcs.r,
    )?;
    let k_la = lqr_gain(
        "lateral aero (step 1)",
        &lm.a,
        &lm.b_aero,
        &c.lateral_aero.q,
        &c.lateral_aero.r,
    )?;
    let a_l2 = &lm.a - &lm.b_aero * &k_la;
    let k_lr = lqr_gain(
        "lateral RCS (step 2)",
        &a_l2,
        &lm.b_rcs,
        &c.lateral_rcs.q,
        &c.lateral_rcs.r,
    )?;
    Ok(Design {
        k_pitch_aero: k_pa,
        k_pitch_rcs: k_pr,
        k_lateral_aero: k_la,
        k_lateral_rcs: k_lr,
        alpha0_rad: v.flight.alpha_rad,
        k_turn: v.flight.gravity_ft_s2 * v.flight.gamma_rad.cos() / v.flight.velocity_ft_s,
        filter: FlexFilter {
            lowpass_rad_s: c.flex_lowpass_rad_s,
            lowpass_damping: c.flex_lowpass_damping,
            notch_rad_s: c.flex_notch_rad_s,
            notch_width: c.flex_notch_width,
            notch_depth: c.flex_notch_depth,
        },
        nz_integral_gain_aero: c.nz_integral_gain_aero,
        nz_integral_gain_rcs: c.nz_integral_gain_rcs,
        gravity_ft_s2: v.flight.gravity_ft_s2,
        pitch_model: pm,
        lateral_model: lm,
    })
}

/// Plant outputs the controller reads, in its input order.
pub const CONTROLLER_INPUTS: [&str; 8] = [
    "gyro_p",
    "gyro_q",
    "gyro_r",
    "alpha_est",
    "beta_est",
    "phi_est",
    "theta_est",
    "accel_z",
];

/// The controller as a state-space system from [`CONTROLLER_INPUTS`] (body-axis plant outputs)
/// to the seven demands in [`ALL_LOOPS`] order, with `filters` switching the flex filters on.
pub fn controller_ss(d: &Design, filters: bool) -> StateSpace {
    let nf = if filters { 12 } else { 0 };
    let n = nf + 4; // filters, then ∫α, μ = ∫p_s, ∫β, ∫Nz
    let (ia, imu, ib, inz) = (nf, nf + 1, nf + 2, nf + 3);
    let ny = CONTROLLER_INPUTS.len();
    let mut a = Mat::zeros(n, n);
    let mut b = Mat::zeros(n, ny);
    // Filtered rates as rows over (controller states, inputs).
    let mut rate_x = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
    let mut rate_u = [vec![0.0; ny], vec![0.0; ny], vec![0.0; ny]];
    for ax in 0..3 {
        if filters {
            let (fa, fb, fc, _) = d.filter.state_space();
            let o = 4 * ax;
            for i in 0..4 {
                for j in 0..4 {
                    a[(o + i, o + j)] = fa[(i, j)];
                }
                b[(o + i, ax)] = fb[i];
                rate_x[ax][o + i] = fc[i];
            }
        } else {
            rate_u[ax][ax] = 1.0;
        }
    }
    let (sa, ca) = d.alpha0_rad.sin_cos();
    // p_s = c p + s r ; r_tc = −s p + c r − k φ
    let comb = |kp: f64, kr: f64| {
        let x: Vec<f64> = (0..n)
            .map(|j| kp * rate_x[0][j] + kr * rate_x[2][j])
            .collect();
        let u: Vec<f64> = (0..ny)
            .map(|j| kp * rate_u[0][j] + kr * rate_u[2][j])
            .collect();
        (x, u)
    };
    let (ps_x, ps_u) = comb(ca, sa);
    let (rtc_x, mut rtc_u) = comb(-sa, ca);
    rtc_u[5] -= d.k_turn;
    // Integrators.
    b[(ia, 3)] = 1.0;
    for j in 0..n {
        a[(imu, j)] += ps_x[j];
    }
    for j in 0..ny {
        b[(imu, j)] += ps_u[j];
    }
    b[(ib, 4)] = 1.0;
    // ∫Nz with Nz = −a_z/g (load factor, positive up).
    b[(inz, 7)] = -1.0 / d.gravity_ft_s2;
    // Design-state vectors as rows.
    let unit_u = |j: usize| {
        let mut u = vec![0.0; ny];
        u[j] = 1.0;
        (vec![0.0; n], u)
    };
    let unit_x = |i: usize| {
        let mut x = vec![0.0; n];
        x[i] = 1.0;
        (x, vec![0.0; ny])
    };
    let pitch = [
        (rate_x[1].clone(), rate_u[1].clone()),
        unit_u(6),
        unit_u(3),
        unit_x(ia),
    ];
    let lat = [
        (ps_x, ps_u),
        (rtc_x, rtc_u),
        unit_u(4),
        unit_x(imu),
        unit_x(ib),
    ];
    let mut c = Mat::zeros(7, n);
    let mut dd = Mat::zeros(7, ny);
    // Demand = −K · design state.
    let mut put = |row: usize, k: MatRef<'_, f64>, kr: usize, vecs: &[(Vec<f64>, Vec<f64>)]| {
        for (s, (x, u)) in vecs.iter().enumerate() {
            let g = -k[(kr, s)];
            for j in 0..n {
                c[(row, j)] += g * x[j];
            }
            for j in 0..ny {
                dd[(row, j)] += g * u[j];
            }
        }
    };
    // ALL_LOOPS order: roll_rcs, pitch_rcs, yaw_rcs, nz_rcs, roll_aero, pitch_aero, yaw_aero.
    put(0, d.k_lateral_rcs.as_ref(), 0, &lat);
    put(1, d.k_pitch_rcs.as_ref(), 0, &pitch);
    put(2, d.k_lateral_rcs.as_ref(), 1, &lat);
    put(3, d.k_pitch_rcs.as_ref(), 1, &pitch);
    put(4, d.k_lateral_aero.as_ref(), 0, &lat);
    put(5, d.k_pitch_aero.as_ref(), 0, &pitch);
    put(6, d.k_lateral_aero.as_ref(), 1, &lat);
    // Phugoid damping by Nz-integral feedback into the pitch demands.
    c[(5, inz)] -= d.nz_integral_gain_aero;
    c[(3, inz)] -= d.nz_integral_gain_rcs;
    let mut states: Vec<String> = Vec::new();
    if filters {
        for ch in ["p", "q", "r"] {
            for k in 1..=4 {
                states.push(format!("flex_filter_{ch}_{k}"));
            }
        }
    }
    states.extend(["int_alpha", "mu", "int_beta", "int_nz"].map(String::from));
    StateSpace {
        a,
        b,
        c,
        d: dd,
        states: Names::new(states),
        inputs: Names::new(CONTROLLER_INPUTS.iter().map(|s| s.to_string()).collect()),
        outputs: Names::new(ALL_LOOPS.iter().map(|l| l.name().to_string()).collect()),
        output_delay_s: vec![0.0; 7],
    }
}
