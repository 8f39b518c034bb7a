//! The plant: vehicle + actuators + sensors as one linear state-space system.
//!
//! The equations (documented with their assumptions in `engine/VEHICLE.md`, "Plant model"):
//!
//! * **Rigid body**, body axes, linearised about the trim point (β₀ = 0, wings level, zero body
//!   rates): states p, q, r, φ, θ, ψ, α, β, V, h. Translational equations are the body-axis
//!   force equations converted to (V, α, β); rotational ones I ω̇ = M about the CG. Euler angles
//!   are relative to the local horizontal, which rotates at V cos γ/(R+h): that term carries the
//!   round-earth (centrifugal) relief into the phugoid together with ∂g/∂h and ∂ρ/∂h.
//! * **Aero** from q̄S·C with moments transferred from the moment reference centre to the CG.
//!   The trim moment is taken as balanced by the trim surfaces, so only forces scale with δq̄.
//!   The gust enters through the air-relative α, β and V.
//! * **Effectors**: surfaces through their derivatives; thruster groups as force T·u at their
//!   location, throttle normalised to the group's maximum thrust (±1 in the linear model).
//!   Tail-wags-dog: the reaction of each surface's angular acceleration on the body.
//! * **Flex**: modal coordinates, η̈ + 2ζωη̇ + ω²η = (1/M)Σ(φ·F + σ·T) over the effector nodes
//!   ("modal data at hinges", no GAFD); sensors see σ·η̇ (gyros) and φ·η̈ (accelerometers).
//! * **Actuators**: hydraulic model (B) per surface (see [`actuator_rows`]).
//! * **Sensors**: gyros and accelerometers with first-order low-pass filters; every measured
//!   signal delayed (gyro/accelerometer delays, α/β and attitude estimate delays), as Padé
//!   states or, in the exact-delay form, as output delays for frequency responses.

mod rows;

use faer::Mat;

use crate::linalg::{cross, inv3, right_pseudo_inverse, sub, V3};
use crate::ss::{pade_delay, Names, StateSpace};
use crate::vehicle::{RateAxes, Vehicle};
use rows::Row;

/// How sensor and estimate delays are represented.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DelayModel {
    /// Padé states of the vehicle file's order (for eigenvalues and time simulation).
    Pade,
    /// Exact e^{−sτ} as output delays (for frequency responses).
    Exact,
}

/// What to build; defaults come from the vehicle file's `[options]`.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantOptions {
    pub flex: bool,
    pub actuators: bool,
    pub sensors: bool,
    pub tail_wags_dog: bool,
    pub rate_axes: RateAxes,
    pub turn_coordination: bool,
    pub delays: DelayModel,
}

impl PlantOptions {
    /// The vehicle file's options, with Padé delays.
    pub fn from_vehicle(v: &Vehicle) -> PlantOptions {
        PlantOptions {
            flex: v.options.flex,
            actuators: v.options.actuators,
            sensors: v.options.sensors,
            tail_wags_dog: v.options.tail_wags_dog,
            rate_axes: v.options.rate_axes,
            turn_coordination: v.options.turn_coordination,
            delays: DelayModel::Pade,
        }
    }
    /// Rigid body only: no flex, actuators or sensor dynamics.
    pub fn rigid(rate_axes: RateAxes, turn_coordination: bool) -> PlantOptions {
        PlantOptions {
            flex: false,
            actuators: false,
            sensors: false,
            tail_wags_dog: false,
            rate_axes,
            turn_coordination,
            delays: DelayModel::Pade,
        }
    }
}

/// Effector maps and the mixing logic derived from them.
#[derive(Debug, Clone, PartialEq)]
pub struct Mixing {
    /// 3×ns: body angular acceleration (ṗ, q̇, ṙ) per radian of each surface.
    pub surface_effect: Mat<f64>,
    /// 4×nj: (ṗ, q̇, ṙ, a_z) per unit throttle of each thruster group (a_z in ft/s², +z down).
    pub jet_effect: Mat<f64>,
    /// ns×3 pseudo-inverse of `surface_effect`.
    pub ksmix: Mat<f64>,
    /// nj×4 pseudo-inverse of `jet_effect`.
    pub kjmix: Mat<f64>,
}

/// Where each group of states sits.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Layout {
    pub rigid: std::ops::Range<usize>,
    pub flex: std::ops::Range<usize>,
    pub actuators: std::ops::Range<usize>,
    pub sensors: std::ops::Range<usize>,
}

/// A built plant.
#[derive(Debug, Clone, PartialEq)]
pub struct Plant {
    pub ss: StateSpace,
    pub layout: Layout,
    pub mixing: Mixing,
}

/// Errors that make a plant impossible to build from an otherwise valid vehicle.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    #[error("no combination of the surfaces produces {0} acceleration: KSmix does not exist")]
    SurfacesCannotReach(&'static str),
    #[error("the thruster groups cannot produce independent roll, pitch, yaw and normal acceleration: KJmix does not exist")]
    JetsCannotReach,
}

/// Rigid-body state indices.
pub mod idx {
    pub const P: usize = 0;
    pub const Q: usize = 1;
    pub const R: usize = 2;
    pub const PHI: usize = 3;
    pub const THETA: usize = 4;
    pub const PSI: usize = 5;
    pub const ALPHA: usize = 6;
    pub const BETA: usize = 7;
    pub const V: usize = 8;
    pub const H: usize = 9;
    pub const RIGID: usize = 10;
    pub const NAMES: [&str; RIGID] = [
        "p", "q", "r", "phi", "theta", "psi", "alpha", "beta", "v", "h",
    ];
}

/// Derived constants of the flight condition, shared by the builders.
struct Trim {
    qs: f64,
    b: f64,
    c: f64,
    v0: f64,
    cos_a: f64,
    sin_a: f64,
    theta: f64,
    gamma: f64,
    g: f64,
    r_h: f64,
    rho_h_over_rho: f64,
    mass: f64,
    inertia_inv: [[f64; 3]; 3],
    cg: V3,
    mrc_arm: V3,
}

impl Trim {
    fn new(v: &Vehicle) -> Trim {
        let f = &v.flight;
        Trim {
            qs: f.qbar_psf * v.geometry.area_ft2,
            b: v.geometry.span_ft,
            c: v.geometry.chord_ft,
            v0: f.velocity_ft_s,
            cos_a: f.alpha_rad.cos(),
            sin_a: f.alpha_rad.sin(),
            theta: f.theta_rad(),
            gamma: f.gamma_rad,
            g: f.gravity_ft_s2,
            r_h: f.earth_radius_ft + f.altitude_ft,
            rho_h_over_rho: f.density_gradient_slug_ft4 / f.density_slug_ft3(),
            mass: v.mass.mass_slug,
            inertia_inv: inv3(&v.mass.inertia),
            cg: v.mass.cg_ft,
            mrc_arm: sub(v.geometry.moment_reference_ft, v.mass.cg_ft),
        }
    }
}

/// The effector maps and mixing matrices of a vehicle (independent of plant options).
pub fn mixing(v: &Vehicle) -> Result<Mixing, PlantError> {
    let t = Trim::new(v);
    let ns = v.surfaces.len();
    let nj = v.thrusters.len();
    let mut surface_effect = Mat::zeros(3, ns);
    for (k, s) in v.surfaces.iter().enumerate() {
        let force = [-t.qs * s.ca_delta, t.qs * s.cy_delta, t.qs * s.cz_delta];
        let aero_m = [
            t.qs * t.b * s.cl_delta,
            t.qs * t.c * s.cm_delta,
            t.qs * t.b * s.cn_delta,
        ];
        let m = crate::linalg::add(aero_m, cross(t.mrc_arm, force));
        let w = crate::linalg::mat_vec(&t.inertia_inv, m);
        for i in 0..3 {
            surface_effect[(i, k)] = w[i];
        }
    }
    let mut jet_effect = Mat::zeros(4, nj);
    for (k, j) in v.thrusters.iter().enumerate() {
        let f = crate::linalg::scale(j.max_thrust_lb(), j.direction());
        let w = crate::linalg::mat_vec(&t.inertia_inv, cross(sub(j.location_ft, t.cg), f));
        for i in 0..3 {
            jet_effect[(i, k)] = w[i];
        }
        jet_effect[(3, k)] = f[2] / t.mass;
    }
    let ksmix = right_pseudo_inverse(&surface_effect)
        .ok_or(PlantError::SurfacesCannotReach("roll, pitch and yaw"))?;
    let kjmix = right_pseudo_inverse(&jet_effect).ok_or(PlantError::JetsCannotReach)?;
    Ok(Mixing {
        surface_effect,
        jet_effect,
        ksmix,
        kjmix,
    })
}

/// Names of the plant inputs: thruster throttles, surface commands, gust.
pub fn input_names(v: &Vehicle) -> Vec<String> {
    v.thrusters
        .iter()
        .map(|j| format!("throttle_{}", j.name))
        .chain(v.surfaces.iter().map(|s| format!("delta_cmd_{}", s.name)))
        .chain(std::iter::once("gust_ft_s".to_owned()))
        .collect()
}

/// Builds the plant of `v` with `opts`.
pub fn build_plant(v: &Vehicle, opts: &PlantOptions) -> Result<Plant, PlantError> {
    build_plant_named(v, opts, None)
}

/// Names of a plant's states, inputs and outputs, shared between plants of the same structure.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantNames {
    pub states: Names,
    pub inputs: Names,
    pub outputs: Names,
}

/// Builds plants of one vehicle structure (same surfaces, thrusters, modes and options) for many
/// sets of coefficients, as a sweep does: the names are made once and shared.
#[derive(Debug, Clone)]
pub struct PlantBuilder {
    opts: PlantOptions,
    names: Option<PlantNames>,
}

impl PlantBuilder {
    pub fn new(opts: PlantOptions) -> PlantBuilder {
        PlantBuilder { opts, names: None }
    }

    /// The plant of `v`; names are reused when `v` has the structure of the previous vehicle.
    pub fn build(&mut self, v: &Vehicle) -> Result<Plant, PlantError> {
        if let Some(names) = &self.names {
            let k = v.thrusters.len();
            let same = names.inputs.len() == k + v.surfaces.len() + 1
                && v.thrusters
                    .iter()
                    .zip(names.inputs.iter())
                    .all(|(j, n)| n.strip_prefix("throttle_") == Some(j.name.as_str()))
                && v.surfaces
                    .iter()
                    .zip(names.inputs[k..].iter())
                    .all(|(s, n)| n.strip_prefix("delta_cmd_") == Some(s.name.as_str()));
            if same {
                let plant = build_plant_named(v, &self.opts, Some(names))?;
                if plant.ss.states.len() == plant.ss.nx() && plant.ss.outputs.len() == plant.ss.ny()
                {
                    return Ok(plant);
                }
            }
        }
        let plant = build_plant_named(v, &self.opts, None)?;
        self.names = Some(PlantNames {
            states: plant.ss.states.clone(),
            inputs: plant.ss.inputs.clone(),
            outputs: plant.ss.outputs.clone(),
        });
        Ok(plant)
    }
}

/// Names collected only when they are being made (a cached set is used otherwise).
struct NameList {
    make: bool,
    names: Vec<String>,
    count: usize,
}

impl NameList {
    fn new(make: bool) -> NameList {
        NameList {
            make,
            names: Vec::new(),
            count: 0,
        }
    }
    fn push(&mut self, f: impl FnOnce() -> String) {
        self.count += 1;
        if self.make {
            self.names.push(f());
        }
    }
}

#[allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)] // parallel arrays indexed alike; negations that refuse NaN
fn build_plant_named(
    v: &Vehicle,
    opts: &PlantOptions,
    names: Option<&PlantNames>,
) -> Result<Plant, PlantError> {
    let mix = mixing(v)?;
    let t = Trim::new(v);
    let ns = v.surfaces.len();
    let nj = v.thrusters.len();
    let nm = if opts.flex { v.flex.modes.len() } else { 0 };
    let pade_n = if opts.delays == DelayModel::Pade {
        v.sensors.pade_order
    } else {
        0
    };
    let sens = &v.sensors;

    // --- state layout --------------------------------------------------------------------
    let make = names.is_none();
    let mut states = NameList::new(make);
    for s in idx::NAMES {
        states.push(|| s.to_string());
    }
    let flex0 = states.count;
    for i in 1..=nm {
        states.push(|| format!("eta_{i}"));
    }
    for i in 1..=nm {
        states.push(|| format!("eta_dot_{i}"));
    }
    let act0 = states.count;
    if opts.actuators {
        for s in &v.surfaces {
            for q in ["delta", "delta_rate", "ram_ft", "dpf"] {
                states.push(|| format!("act_{}_{q}", s.name));
            }
        }
    }
    let sens0 = states.count;
    // Sensor chains: (signal name, low-pass rad/s or 0, delay s). Filters and Padé states are
    // appended after the dynamics rows are known, because their inputs are those rows.
    let rate_names: [&str; 3] = match opts.rate_axes {
        RateAxes::Body => ["gyro_p", "gyro_q", "gyro_r"],
        RateAxes::Stability => ["gyro_p_stab", "gyro_q", "gyro_r_stab"],
    };
    let gyro_w = 2.0 * std::f64::consts::PI * sens.gyro.bandwidth_hz;
    let acc_w = 2.0 * std::f64::consts::PI * sens.accelerometer.bandwidth_hz;
    let chains: Vec<(&str, f64, f64)> = if opts.sensors {
        vec![
            (rate_names[0], gyro_w, sens.gyro.delay_s),
            (rate_names[1], gyro_w, sens.gyro.delay_s),
            (rate_names[2], gyro_w, sens.gyro.delay_s),
            ("accel_x", acc_w, sens.accelerometer.delay_s),
            ("accel_y", acc_w, sens.accelerometer.delay_s),
            ("accel_z", acc_w, sens.accelerometer.delay_s),
            ("alpha_est", 0.0, sens.alpha_beta_delay_s),
            ("beta_est", 0.0, sens.alpha_beta_delay_s),
            ("phi_est", 0.0, sens.attitude_delay_s),
            ("theta_est", 0.0, sens.attitude_delay_s),
            ("psi_est", 0.0, sens.attitude_delay_s),
        ]
    } else {
        [
            rate_names[0],
            rate_names[1],
            rate_names[2],
            "accel_x",
            "accel_y",
            "accel_z",
            "alpha_est",
            "beta_est",
            "phi_est",
            "theta_est",
            "psi_est",
        ]
        .iter()
        .map(|n| (*n, 0.0, 0.0))
        .collect()
    };
    for (name, w, tau) in &chains {
        if *w > 0.0 {
            states.push(|| format!("{name}_filter"));
        }
        let order = if *tau > 0.0 { pade_n } else { 0 };
        for k in 1..=order {
            states.push(|| format!("{name}_pade_{k}"));
        }
    }
    let n = states.count;
    let m = nj + ns + 1;
    let u_thr = |k: usize| k;
    let u_cmd = |k: usize| nj + k;
    let u_gust = nj + ns;

    let mut a = Mat::<f64>::zeros(n, n);
    let mut bm = Mat::<f64>::zeros(n, m);
    let z = || Row::zeros(n, m);

    // --- air-relative angles and deflections ---------------------------------------------
    let gd = v.gust.direction();
    let mut alpha_air = z();
    alpha_air.set_x(idx::ALPHA, 1.0);
    alpha_air.set_u(u_gust, -(t.cos_a * gd[2] - t.sin_a * gd[0]) / t.v0);
    let mut beta_air = z();
    beta_air.set_x(idx::BETA, 1.0);
    beta_air.set_u(u_gust, -gd[1] / t.v0);
    let mut v_air = z();
    v_air.set_x(idx::V, 1.0);
    v_air.set_u(u_gust, -(t.cos_a * gd[0] + t.sin_a * gd[2]));

    // Deflection δ_k and its acceleration δ̈_k as rows (δ̈ only exists with actuator dynamics).
    let mut delta = Vec::with_capacity(ns);
    let mut delta_acc = Vec::with_capacity(ns);
    let mut hinge = Vec::with_capacity(ns);
    for (k, s) in v.surfaces.iter().enumerate() {
        let mut d = z();
        if opts.actuators {
            d.set_x(act0 + 4 * k, 1.0);
        } else {
            d.set_u(u_cmd(k), 1.0);
        }
        let qsc = v.flight.qbar_psf * s.area_ft2 * s.chord_ft;
        let mut h = z();
        h.axpy(qsc * s.chm_alpha, &alpha_air);
        h.axpy(qsc * s.chm_beta, &beta_air);
        h.axpy(qsc * s.chm_delta, &d);
        if opts.actuators {
            let act = &v.actuators[s.actuator];
            let rows = actuator_rows(act, act0 + 4 * k, u_cmd(k), &h, n, m);
            delta_acc.push(Some(rows[1].clone()));
            for (i, r) in rows.iter().enumerate() {
                r.write(&mut a, &mut bm, act0 + 4 * k + i);
            }
        } else {
            delta_acc.push(None);
        }
        delta.push(d);
        hinge.push(h);
    }

    // --- forces (lb, body axes, non-gravitational) and moments about the CG ----------------
    let mut force = [z(), z(), z()];
    let mut moment = [z(), z(), z()];
    let mut aero_force = [z(), z(), z()];
    let ae = &v.aero;
    let (qs, b2v, c2v) = (t.qs, t.b / (2.0 * t.v0), t.c / (2.0 * t.v0));
    aero_force[0].axpy(-qs * ae.ca_alpha, &alpha_air);
    aero_force[2].axpy(qs * ae.cz_alpha, &alpha_air);
    aero_force[1].axpy(qs * ae.cy_beta, &beta_air);
    aero_force[1].add_x(idx::P, qs * ae.cy_p * b2v);
    aero_force[1].add_x(idx::R, qs * ae.cy_r * b2v);
    aero_force[2].add_x(idx::Q, qs * ae.cz_q * c2v);
    // δq̄ = q̄ (2 δV_air / V₀ + (ρ_h/ρ) δh) scales the trim forces.
    let trim_force = [-ae.ca0, ae.cy0, ae.cz0];
    let mut dq_over_q = z();
    dq_over_q.axpy(2.0 / t.v0, &v_air);
    dq_over_q.add_x(idx::H, t.rho_h_over_rho);
    for i in 0..3 {
        aero_force[i].axpy(qs * trim_force[i], &dq_over_q);
    }
    aero_force[0].axpy(-qs * ae.ca_v, &v_air);
    aero_force[2].axpy(qs * ae.cz_v, &v_air);
    for (k, s) in v.surfaces.iter().enumerate() {
        aero_force[0].axpy(-qs * s.ca_delta, &delta[k]);
        aero_force[1].axpy(qs * s.cy_delta, &delta[k]);
        aero_force[2].axpy(qs * s.cz_delta, &delta[k]);
        moment[0].axpy(qs * t.b * s.cl_delta, &delta[k]);
        moment[1].axpy(qs * t.c * s.cm_delta, &delta[k]);
        moment[2].axpy(qs * t.b * s.cn_delta, &delta[k]);
    }
    moment[0].axpy(qs * t.b * ae.cl_beta, &beta_air);
    moment[0].add_x(idx::P, qs * t.b * ae.cl_p * b2v);
    moment[0].add_x(idx::R, qs * t.b * ae.cl_r * b2v);
    moment[1].axpy(qs * t.c * ae.cm_alpha, &alpha_air);
    moment[1].add_x(idx::Q, qs * t.c * ae.cm_q * c2v);
    moment[2].axpy(qs * t.b * ae.cn_beta, &beta_air);
    moment[2].add_x(idx::P, qs * t.b * ae.cn_p * b2v);
    moment[2].add_x(idx::R, qs * t.b * ae.cn_r * b2v);
    // Aero forces act at the moment reference centre: M_cg += d × F.
    add_cross(&mut moment, t.mrc_arm, &aero_force);
    for i in 0..3 {
        force[i].axpy(1.0, &aero_force[i]);
    }
    // Thrusters: force T·u at the group location.
    let mut jet_force = Vec::with_capacity(nj);
    for (k, j) in v.thrusters.iter().enumerate() {
        let f = crate::linalg::scale(j.max_thrust_lb(), j.direction());
        let mm = cross(sub(j.location_ft, t.cg), f);
        for i in 0..3 {
            force[i].add_u(u_thr(k), f[i]);
            moment[i].add_u(u_thr(k), mm[i]);
        }
        jet_force.push(f);
    }
    // Tail-wags-dog: the surface CG accelerates along ê×(−x̂) by l·δ̈; the body feels the
    // reaction force, and the reaction torque −I_h δ̈ ê about the hinge.
    if opts.tail_wags_dog {
        for (k, s) in v.surfaces.iter().enumerate() {
            let Some(dd) = &delta_acc[k] else { continue };
            let e = s.hinge_axis();
            let dir = cross(e, [-1.0, 0.0, 0.0]);
            let mut f = [z(), z(), z()];
            let mut tq = [z(), z(), z()];
            for i in 0..3 {
                f[i].axpy(-s.mass_slug * s.arm_ft * dir[i], dd);
                tq[i].axpy(-s.inertia_slug_ft2 * e[i], dd);
                force[i].axpy(1.0, &f[i]);
                moment[i].axpy(1.0, &tq[i]);
            }
            add_cross(&mut moment, sub(s.hinge_ft, t.cg), &f);
        }
    }

    // --- translational dynamics --------------------------------------------------------------
    let (u0, w0) = (t.v0 * t.cos_a, t.v0 * t.sin_a);
    let (st, ct) = t.theta.sin_cos();
    let dg_dh = -2.0 * t.g / t.r_h;
    let mut udot = z();
    let mut vdot = z();
    let mut wdot = z();
    udot.axpy(1.0 / t.mass, &force[0]);
    vdot.axpy(1.0 / t.mass, &force[1]);
    wdot.axpy(1.0 / t.mass, &force[2]);
    udot.add_x(idx::THETA, -t.g * ct);
    udot.add_x(idx::H, -st * dg_dh);
    udot.add_x(idx::Q, -w0);
    vdot.add_x(idx::PHI, t.g * ct);
    vdot.add_x(idx::R, -u0);
    vdot.add_x(idx::P, w0);
    wdot.add_x(idx::THETA, -t.g * st);
    wdot.add_x(idx::H, ct * dg_dh);
    wdot.add_x(idx::Q, u0);
    let mut vdot_row = z();
    vdot_row.axpy(t.cos_a, &udot);
    vdot_row.axpy(t.sin_a, &wdot);
    let mut alphadot = z();
    alphadot.axpy(t.cos_a / t.v0, &wdot);
    alphadot.axpy(-t.sin_a / t.v0, &udot);
    let mut betadot = z();
    betadot.axpy(1.0 / t.v0, &vdot);
    // Cm_α̇ through the α̇ row itself (exact, no descriptor form needed).
    moment[1].axpy(qs * t.c * ae.cm_alphadot * c2v, &alphadot);

    // --- rotational dynamics -------------------------------------------------------------------
    let mut omega_dot = [z(), z(), z()];
    for i in 0..3 {
        for j in 0..3 {
            omega_dot[i].axpy(t.inertia_inv[i][j], &moment[j]);
        }
    }
    for i in 0..3 {
        omega_dot[i].write(&mut a, &mut bm, idx::P + i);
    }
    alphadot.write(&mut a, &mut bm, idx::ALPHA);
    betadot.write(&mut a, &mut bm, idx::BETA);
    vdot_row.write(&mut a, &mut bm, idx::V);
    // Kinematics (φ₀ = 0): φ̇ = p + tanθ r, ψ̇ = r / cosθ, θ̇ = q − Ω where Ω = V cosγ/(R+h) is
    // the rotation of the local horizontal; δγ = δθ − δα.
    a[(idx::PHI, idx::P)] = 1.0;
    a[(idx::PHI, idx::R)] = st / ct;
    a[(idx::PSI, idx::R)] = 1.0 / ct;
    let (sg, cg) = t.gamma.sin_cos();
    a[(idx::THETA, idx::Q)] = 1.0;
    a[(idx::THETA, idx::V)] = -cg / t.r_h;
    a[(idx::THETA, idx::THETA)] = t.v0 * sg / t.r_h;
    a[(idx::THETA, idx::ALPHA)] = -t.v0 * sg / t.r_h;
    a[(idx::THETA, idx::H)] = t.v0 * cg / (t.r_h * t.r_h);
    a[(idx::H, idx::V)] = sg;
    a[(idx::H, idx::THETA)] = t.v0 * cg;
    a[(idx::H, idx::ALPHA)] = -t.v0 * cg;

    // --- flex ---------------------------------------------------------------------------------
    let node = |name: &str| v.flex.node_index(name).expect("validated at parse time");
    let surface_node: Vec<usize> = v.surfaces.iter().map(|s| node(&s.node)).collect();
    // Hinge axis ê and the direction ê × (−x̂) of the surface CG's motion, per surface.
    let hinge_dirs: Vec<(V3, V3)> = v
        .surfaces
        .iter()
        .map(|s| {
            let e = s.hinge_axis();
            (e, cross(e, [-1.0, 0.0, 0.0]))
        })
        .collect();
    let jet_node: Vec<usize> = v.thrusters.iter().map(|j| node(&j.node)).collect();
    let mut eta_ddot = Vec::with_capacity(nm);
    for (i, mode) in v.flex.modes.iter().take(nm).enumerate() {
        let w = mode.frequency_rad_s * v.flex.frequency_scale;
        let (ie, ied) = (flex0 + i, flex0 + nm + i);
        a[(ie, ied)] = 1.0;
        let mut r = z();
        r.set_x(ie, -w * w);
        r.set_x(ied, -2.0 * mode.damping * w);
        let inv_m = 1.0 / mode.generalised_mass_slug;
        // Generalised force of each surface: its aero force at the hinge (∝ δ) and, with
        // tail-wags-dog, the reaction force and torque (∝ δ̈), projected on the mode shape.
        for (k, s) in v.surfaces.iter().enumerate() {
            let sh = mode.shape[surface_node[k]];
            let f = [-t.qs * s.ca_delta, t.qs * s.cy_delta, t.qs * s.cz_delta];
            r.axpy(
                inv_m * (sh[0] * f[0] + sh[1] * f[1] + sh[2] * f[2]),
                &delta[k],
            );
            if let (true, Some(dd)) = (opts.tail_wags_dog, &delta_acc[k]) {
                let (e, dir) = hinge_dirs[k];
                let gen: f64 = (0..3)
                    .map(|ax| {
                        -s.mass_slug * s.arm_ft * dir[ax] * sh[ax]
                            - s.inertia_slug_ft2 * e[ax] * sh[3 + ax]
                    })
                    .sum();
                r.axpy(inv_m * gen, dd);
            }
        }
        for (k, _) in v.thrusters.iter().enumerate() {
            let sh = mode.shape[jet_node[k]];
            r.add_u(
                u_thr(k),
                inv_m
                    * (sh[0] * jet_force[k][0] + sh[1] * jet_force[k][1] + sh[2] * jet_force[k][2]),
            );
        }
        r.write(&mut a, &mut bm, ied);
        eta_ddot.push(r);
    }

    // --- measured signals before sensor dynamics -------------------------------------------------
    let gyro_node = node(&sens.gyro.node);
    let acc_node = node(&sens.accelerometer.node);
    let mut gyro = [z(), z(), z()];
    for ax in 0..3 {
        gyro[ax].set_x(idx::P + ax, 1.0);
        for (i, mode) in v.flex.modes.iter().take(nm).enumerate() {
            gyro[ax].add_x(flex0 + nm + i, mode.shape[gyro_node][3 + ax]);
        }
    }
    if opts.rate_axes == RateAxes::Stability {
        let (p, r) = (gyro[0].clone(), gyro[2].clone());
        gyro[0] = z();
        gyro[0].axpy(t.cos_a, &p);
        gyro[0].axpy(t.sin_a, &r);
        gyro[2] = z();
        gyro[2].axpy(-t.sin_a, &p);
        gyro[2].axpy(t.cos_a, &r);
    }
    if opts.turn_coordination {
        // Regulate the yaw rate about its coordinated-turn value g·cosγ·φ/V.
        gyro[2].add_x(idx::PHI, -(t.g * cg / t.v0));
    }
    let r_acc = sub(sens.accelerometer.location_ft, t.cg);
    let mut accel = [z(), z(), z()];
    for ax in 0..3 {
        accel[ax].axpy(1.0 / t.mass, &force[ax]);
    }
    // ω̇ × r = −r × ω̇
    let neg_r = crate::linalg::scale(-1.0, r_acc);
    add_cross(&mut accel, neg_r, &omega_dot);
    // Σ φ(acc)·η̈ over the modes: accumulated densely, then made sparse once.
    for ax in 0..3 {
        let mut dense = vec![0.0; n + m];
        accel[ax].add_to_dense(1.0, &mut dense);
        for (i, mode) in v.flex.modes.iter().take(nm).enumerate() {
            eta_ddot[i].add_to_dense(mode.shape[acc_node][ax], &mut dense);
        }
        accel[ax] = Row::from_dense(n, &dense);
    }
    let state_row = |i: usize| {
        let mut r = z();
        r.set_x(i, 1.0);
        r
    };
    let [g0, g1, g2] = gyro;
    let raw: Vec<Row> = vec![
        g0,
        g1,
        g2,
        std::mem::replace(&mut accel[0], z()),
        std::mem::replace(&mut accel[1], z()),
        accel[2].clone(), // also the nz_g output below
        state_row(idx::ALPHA),
        state_row(idx::BETA),
        state_row(idx::PHI),
        state_row(idx::THETA),
        state_row(idx::PSI),
    ];

    // --- sensor filters and delays ----------------------------------------------------------------
    let mut outputs = NameList::new(make);
    let mut out_rows: Vec<Out> = Vec::new();
    let mut out_delay: Vec<f64> = Vec::new();
    let mut si = sens0;
    for ((name, w, tau), sig) in chains.iter().zip(&raw) {
        let mut y = sig.clone();
        if *w > 0.0 {
            let mut f = z();
            f.axpy(*w, &y);
            f.add_x(si, -(w));
            f.write(&mut a, &mut bm, si);
            y = state_row(si);
            si += 1;
        }
        let order = if *tau > 0.0 { pade_n } else { 0 };
        let mut delay = 0.0;
        if *tau > 0.0 && opts.delays == DelayModel::Exact {
            delay = *tau;
        } else if order > 0 {
            let (pa, pb, pc, pd) = pade_delay(*tau, order);
            for r in 0..order {
                let mut row = z();
                for c in 0..order {
                    row.set_x(si + c, pa[(r, c)]);
                }
                row.axpy(pb[r], &y);
                row.write(&mut a, &mut bm, si + r);
            }
            let mut out = z();
            for c in 0..order {
                out.set_x(si + c, pc[c]);
            }
            out.axpy(pd, &y);
            y = out;
            si += order;
        }
        outputs.push(|| name.to_string());
        out_rows.push(Out::Row(y));
        out_delay.push(delay);
    }
    debug_assert_eq!(si, n);

    // --- truth and effector outputs ---------------------------------------------------------------
    for (i, nm_) in idx::NAMES.iter().enumerate() {
        outputs.push(|| nm_.to_string());
        out_rows.push(Out::State(i));
        out_delay.push(0.0);
    }
    let mut p_stab = z();
    p_stab.set_x(idx::P, t.cos_a);
    p_stab.set_x(idx::R, t.sin_a);
    let mut r_stab = z();
    r_stab.set_x(idx::P, -t.sin_a);
    r_stab.set_x(idx::R, t.cos_a);
    for (name, r) in [
        ("p_stab", p_stab),
        ("r_stab", r_stab),
        ("nz_g", {
            // Load factor along −z at the accelerometer, in g (positive up).
            let mut r = z();
            r.axpy(-1.0 / t.g, &accel[2]);
            r
        }),
    ] {
        outputs.push(|| name.into());
        out_rows.push(Out::Row(r));
        out_delay.push(0.0);
    }
    for (k, s) in v.surfaces.iter().enumerate() {
        outputs.push(|| format!("delta_{}", s.name));
        out_rows.push(Out::Row(std::mem::replace(&mut delta[k], z())));
        if opts.actuators {
            outputs.push(|| format!("delta_rate_{}", s.name));
            out_rows.push(Out::State(act0 + 4 * k + 1));
            outputs.push(|| format!("delta_accel_{}", s.name));
            out_rows.push(Out::Row(delta_acc[k].take().expect("actuators on")));
            out_delay.extend([0.0, 0.0]);
        }
        outputs.push(|| format!("hinge_moment_{}", s.name));
        out_rows.push(Out::Row(std::mem::replace(&mut hinge[k], z())));
        out_delay.extend([0.0, 0.0]);
    }
    let mut c = Mat::<f64>::zeros(out_rows.len(), n);
    let mut d = Mat::<f64>::zeros(out_rows.len(), m);
    for (i, r) in out_rows.iter().enumerate() {
        match r {
            Out::Row(r) => r.write(&mut c, &mut d, i),
            Out::State(j) => c[(i, *j)] = 1.0,
        }
    }

    Ok(Plant {
        ss: StateSpace {
            a,
            b: bm,
            c,
            d,
            states: names.map_or_else(|| Names::new(states.names), |c| c.states.clone()),
            inputs: names.map_or_else(|| Names::new(input_names(v)), |c| c.inputs.clone()),
            outputs: names.map_or_else(|| Names::new(outputs.names), |c| c.outputs.clone()),
            output_delay_s: out_delay,
        },
        layout: Layout {
            rigid: 0..idx::RIGID,
            flex: flex0..flex0 + 2 * nm,
            actuators: act0..sens0,
            sensors: sens0..n,
        },
        mixing: mix,
    })
}

/// An output row: a general functional, or one state (written directly, no row built).
enum Out {
    Row(Row),
    State(usize),
}

/// out += arm × F (rows).
fn add_cross(out: &mut [Row; 3], arm: V3, f: &[Row; 3]) {
    // (a × F)_x = a_y F_z − a_z F_y, etc.
    out[0].axpy(arm[1], &f[2]);
    out[0].axpy(-arm[2], &f[1]);
    out[1].axpy(arm[2], &f[0]);
    out[1].axpy(-arm[0], &f[2]);
    out[2].axpy(arm[0], &f[1]);
    out[2].axpy(-arm[1], &f[0]);
}

/// Rows of the hydraulic actuator model (B) for one surface, states [δ, δ̇, x, p_f]:
///
/// * ram force through the series stiffness of piston and mount, F = K_s (x − R δ),
///   K_s = K_t K_l / (K_t + K_l);
/// * differential-pressure feedback through a washout, F_hp = F − p_f, ṗ_f = (F − p_f)/T_c;
/// * servo valve: ẋ = K_act (K_av (δ_c − K_fb x) − K_dpf F_hp);
/// * load: I_e δ̈ = R F − B_e δ̇ − K_b δ + H, H the aerodynamic hinge moment.
///
/// With K_fb·R ≈ 1 the static gain δ/δ_c is 1/(K_fb R).
pub fn actuator_rows(
    act: &crate::vehicle::Actuator,
    s0: usize,
    u_cmd: usize,
    hinge: &Row,
    n: usize,
    m: usize,
) -> [Row; 4] {
    let ks = act.kt_lb_ft * act.mount_stiffness_lb_ft / (act.kt_lb_ft + act.mount_stiffness_lb_ft);
    let (d, dd, x, pf) = (s0, s0 + 1, s0 + 2, s0 + 3);
    let mut ram = Row::zeros(n, m);
    ram.set_x(x, ks);
    ram.set_x(d, -ks * act.arm_ft);
    let mut r_d = Row::zeros(n, m);
    r_d.set_x(dd, 1.0);
    let mut r_dd = Row::zeros(n, m);
    r_dd.axpy(act.arm_ft / act.load_inertia_slug_ft2, &ram);
    r_dd.add_x(
        dd,
        -(act.bearing_damping_ftlb_s / act.load_inertia_slug_ft2),
    );
    r_dd.add_x(
        d,
        -(act.bearing_spring_ftlb_rad / act.load_inertia_slug_ft2),
    );
    r_dd.axpy(1.0 / act.load_inertia_slug_ft2, hinge);
    let mut hp = ram.clone();
    hp.add_x(pf, -(1.0));
    let mut r_x = Row::zeros(n, m);
    r_x.add_u(u_cmd, act.kact_ft_s_ftlb * act.kav_ftlb_rad);
    r_x.add_x(
        x,
        -(act.kact_ft_s_ftlb * act.kav_ftlb_rad * act.feedback_gain_rad_ft),
    );
    r_x.axpy(-act.kact_ft_s_ftlb * act.dpf_gain_ftlb_lb, &hp);
    let mut r_pf = Row::zeros(n, m);
    r_pf.axpy(1.0 / act.dpf_time_constant_s, &hp);
    [r_d, r_dd, r_x, r_pf]
}
