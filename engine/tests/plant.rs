//! The plant builder against independent results: hand formulas for the rigid-body modes,
//! r × F for every jet, the pseudo-inverse identities of the mixing logic, and the exact poles
//! of uncoupled flex modes.

use disperse_engine::modes::{classify_poles, ModeKind};
use disperse_engine::plant::{build_plant, idx, PlantOptions};
use disperse_engine::vehicle::{builtin, RateAxes, Vehicle};
use faer::linalg::solvers::DenseSolveCore;
use faer::{c64, Mat};

fn shuttle() -> Vehicle {
    builtin("shuttle-entry").unwrap().1
}

fn rigid(v: &Vehicle) -> disperse_engine::plant::Plant {
    build_plant(v, &PlantOptions::rigid(RateAxes::Body, false)).unwrap()
}

#[test]
fn mixing_inverts_the_effector_maps() {
    let v = shuttle();
    let p = rigid(&v);
    let m = &p.mixing;
    let s = &m.surface_effect * &m.ksmix;
    let j = &m.jet_effect * &m.kjmix;
    let es = (&s - Mat::<f64>::identity(3, 3)).norm_max();
    let ej = (&j - Mat::<f64>::identity(4, 4)).norm_max();
    assert!(es < 1e-9, "KSmix residual {es}");
    assert!(ej < 1e-9, "KJmix residual {ej}");
    assert_eq!((m.ksmix.nrows(), m.ksmix.ncols()), (5, 3));
    assert_eq!((m.kjmix.nrows(), m.kjmix.ncols()), (11, 4));
    // Minimum-norm: KSmix lies in the row space of the effector map (KSmix = Bᵀ·Y).
    let proj = m.surface_effect.transpose()
        * (&m.surface_effect * m.surface_effect.transpose())
            .partial_piv_lu()
            .inverse()
        * &m.surface_effect;
    let resid = (&proj * &m.ksmix - &m.ksmix).norm_max();
    assert!(
        resid < 1e-9 * m.ksmix.norm_max(),
        "KSmix is not the minimum-norm inverse: {resid}"
    );
}

#[test]
fn every_jet_moment_is_r_cross_f() {
    let v = shuttle();
    for opts in [
        PlantOptions::rigid(RateAxes::Body, false),
        PlantOptions::from_vehicle(&v),
    ] {
        let p = build_plant(&v, &opts).unwrap();
        let i_inv = Mat::from_fn(3, 3, |i, j| v.mass.inertia[i][j])
            .partial_piv_lu()
            .inverse();
        for (k, j) in v.thrusters.iter().enumerate() {
            let (e, a) = (j.elevation_rad, j.azimuth_rad);
            let t = j.jets as f64 * j.jet_thrust_lb;
            let f = [t * e.cos() * a.cos(), t * e.cos() * a.sin(), -t * e.sin()];
            let r = [
                j.location_ft[0] - v.mass.cg_ft[0],
                j.location_ft[1] - v.mass.cg_ft[1],
                j.location_ft[2] - v.mass.cg_ft[2],
            ];
            let m = [
                r[1] * f[2] - r[2] * f[1],
                r[2] * f[0] - r[0] * f[2],
                r[0] * f[1] - r[1] * f[0],
            ];
            let col = p.ss.input(&format!("throttle_{}", j.name)).unwrap();
            for ax in 0..3 {
                let expect: f64 = (0..3).map(|c| i_inv[(ax, c)] * m[c]).sum();
                let got = p.ss.b[(idx::P + ax, col)];
                assert!(
                    (got - expect).abs() <= 1e-12 * expect.abs().max(1e-6),
                    "{} axis {ax}: {got} vs {expect}",
                    j.name
                );
                assert!(
                    (p.mixing.jet_effect[(ax, k)] - expect).abs() <= 1e-12 * expect.abs().max(1e-6)
                );
            }
        }
    }
}

/// Short period: ω² ≈ −M_α with the moment transferred from the MRC to the CG,
/// M_α = q̄S(c·Cm_α − d_z·Ca_α − d_x·Cz_α)/I_yy. Z_α/V, M_q and the phugoid shift it by well under 1 %
/// at this condition; 2 % is the stated tolerance.
#[test]
fn short_period_matches_hand_formula() {
    let v = shuttle();
    let qs = v.flight.qbar_psf * v.geometry.area_ft2;
    let d = [
        v.geometry.moment_reference_ft[0] - v.mass.cg_ft[0],
        0.0,
        v.geometry.moment_reference_ft[2] - v.mass.cg_ft[2],
    ];
    let a = &v.aero;
    let m_alpha = qs * (v.geometry.chord_ft * a.cm_alpha - d[2] * a.ca_alpha - d[0] * a.cz_alpha)
        / v.mass.inertia[1][1];
    assert!(m_alpha < 0.0);
    let w_hand = (-m_alpha).sqrt();
    let poles = classify_poles(&rigid(&v)).unwrap();
    let sp: Vec<_> = poles
        .iter()
        .filter(|p| p.kind == ModeKind::ShortPeriod)
        .collect();
    assert_eq!(sp.len(), 1, "{poles:?}");
    let rel = (sp[0].wn_rad_s - w_hand).abs() / w_hand;
    assert!(
        rel < 0.02,
        "short period {} vs hand {w_hand} ({rel})",
        sp[0].wn_rad_s
    );
    assert!(
        sp[0].zeta.abs() < 0.02,
        "short period is nearly undamped at 4 psf: {}",
        sp[0].zeta
    );
}

/// Dutch roll: ω² ≈ (q̄Sb/I_zz)·Cn_β,dyn with Cn_β,dyn = Cn_β cos α − (I_zz/I_xx) Cl_β sin α and both
/// derivatives transferred to the CG (Cn_β += (d_x/b)Cy_β, Cl_β −= (d_z/b)Cy_β). I_xz and the
/// side-force and gravity terms are left out of the formula: 2 % tolerance.
#[test]
fn dutch_roll_matches_hand_formula() {
    let v = shuttle();
    let (qs, b) = (v.flight.qbar_psf * v.geometry.area_ft2, v.geometry.span_ft);
    let dx = v.geometry.moment_reference_ft[0] - v.mass.cg_ft[0];
    let dz = v.geometry.moment_reference_ft[2] - v.mass.cg_ft[2];
    let a = &v.aero;
    let cn_b = a.cn_beta + dx / b * a.cy_beta;
    let cl_b = a.cl_beta - dz / b * a.cy_beta;
    let (ixx, izz) = (v.mass.inertia[0][0], v.mass.inertia[2][2]);
    let al = v.flight.alpha_rad;
    let cn_dyn = cn_b * al.cos() - izz / ixx * cl_b * al.sin();
    let w_hand = (qs * b / izz * cn_dyn).sqrt();
    let poles = classify_poles(&rigid(&v)).unwrap();
    let dr: Vec<_> = poles
        .iter()
        .filter(|p| p.kind == ModeKind::DutchRoll)
        .collect();
    assert_eq!(dr.len(), 1, "{poles:?}");
    let rel = (dr[0].wn_rad_s - w_hand).abs() / w_hand;
    assert!(
        rel < 0.02,
        "Dutch roll {} vs hand {w_hand} ({rel})",
        dr[0].wn_rad_s
    );
}

/// Roll subsidence λ = L_p = q̄Sb²Cl_p/(2V·I_xx) where roll is decoupled: α = 0, no Cl_β,
/// no cross-derivatives, no product of inertia. Then the formula is exact (1e-9).
#[test]
fn roll_subsidence_matches_hand_formula_when_decoupled() {
    let mut v = shuttle();
    v.flight.alpha_rad = 0.0;
    v.flight.gamma_rad = 0.0;
    v.flight.qbar_psf = 100.0;
    v.aero.cl_beta = 0.0;
    v.aero.cl_r = 0.0;
    v.aero.cn_p = 0.0;
    v.aero.cy_p = 0.0;
    v.mass.inertia[0][2] = 0.0;
    v.mass.inertia[2][0] = 0.0;
    let (qs, b) = (v.flight.qbar_psf * v.geometry.area_ft2, v.geometry.span_ft);
    // Moment reference and CG aligned so side force adds no rolling moment.
    v.geometry.moment_reference_ft = v.mass.cg_ft;
    let lp = qs * b * b * v.aero.cl_p / (2.0 * v.flight.velocity_ft_s * v.mass.inertia[0][0]);
    let p = rigid(&v);
    let poles = p.ss.poles().unwrap();
    let best = poles
        .iter()
        .map(|z| (z - c64::new(lp, 0.0)).norm())
        .fold(f64::INFINITY, f64::min);
    assert!(best < 1e-9 * lp.abs(), "no pole at L_p = {lp}: {poles:?}");
}

/// With every mode shape zeroed the flex modes decouple and their poles are exactly
/// ω(−ζ ± j√(1−ζ²)), ω the (scaled) modal frequency.
#[test]
fn uncoupled_flex_poles_are_exact() {
    for scale in [1.0, 1.1] {
        let mut v = shuttle();
        v.flex.frequency_scale = scale;
        for m in &mut v.flex.modes {
            for s in &mut m.shape {
                *s = [0.0; 6];
            }
        }
        let p = build_plant(&v, &PlantOptions::from_vehicle(&v)).unwrap();
        let fl = p.layout.flex.clone();
        let n = fl.len();
        let block = Mat::from_fn(n, n, |i, j| p.ss.a[(fl.start + i, fl.start + j)]);
        // The block is decoupled from the rest: no other state drives it.
        for i in fl.clone() {
            for j in 0..p.ss.nx() {
                if !fl.contains(&j) {
                    assert_eq!(p.ss.a[(i, j)], 0.0);
                }
            }
            assert!((0..p.ss.nu()).all(|j| p.ss.b[(i, j)] == 0.0));
        }
        let poles = block.eigenvalues().unwrap();
        for m in &v.flex.modes {
            let w = m.frequency_rad_s * scale;
            let z = m.damping;
            let expect = c64::new(-z * w, w * (1.0 - z * z).sqrt());
            let err = poles
                .iter()
                .map(|p| (p - expect).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(err < 1e-9 * w, "mode at {w}: error {err}");
        }
    }
}

/// The actuator's static gain is 1/(K_fb·R) with no hinge load, and all its poles are stable.
#[test]
fn actuator_static_gain_and_stability() {
    let mut v = shuttle();
    v.flight.qbar_psf = 1e-9; // no hinge moment, no aero coupling to speak of
    let p = build_plant(&v, &PlantOptions::from_vehicle(&v)).unwrap();
    for s in &v.surfaces {
        let act = &v.actuators[s.actuator];
        let u = p.ss.input(&format!("delta_cmd_{}", s.name)).unwrap();
        let y = p.ss.output(&format!("delta_{}", s.name)).unwrap();
        let g = p.ss.freq_response(1e-6)[(y, u)];
        let expect = 1.0 / (act.feedback_gain_rad_ft * act.arm_ft);
        assert!(
            (g.re - expect).abs() < 1e-6 && g.im.abs() < 1e-4,
            "{}: {g} vs {expect}",
            s.name
        );
    }
    let rng = p.layout.actuators.clone();
    let n = rng.len();
    let block = Mat::from_fn(n, n, |i, j| p.ss.a[(rng.start + i, rng.start + j)]);
    assert!(block.eigenvalues().unwrap().iter().all(|z| z.re < 0.0));
}

/// Stability-axis rates are the body rates rotated by α₀; turn coordination subtracts g·cosγ·φ/V.
#[test]
fn stability_axis_outputs() {
    let v = shuttle();
    let body = build_plant(&v, &PlantOptions::rigid(RateAxes::Body, false)).unwrap();
    let stab = build_plant(&v, &PlantOptions::rigid(RateAxes::Stability, true)).unwrap();
    let (sa, ca) = v.flight.alpha_rad.sin_cos();
    let yp = stab.ss.output("gyro_p_stab").unwrap();
    let yr = stab.ss.output("gyro_r_stab").unwrap();
    assert!(
        (stab.ss.c[(yp, idx::P)] - ca).abs() < 1e-15
            && (stab.ss.c[(yp, idx::R)] - sa).abs() < 1e-15
    );
    assert!(
        (stab.ss.c[(yr, idx::P)] + sa).abs() < 1e-15
            && (stab.ss.c[(yr, idx::R)] - ca).abs() < 1e-15
    );
    let tc = v.flight.gravity_ft_s2 * v.flight.gamma_rad.cos() / v.flight.velocity_ft_s;
    assert!((stab.ss.c[(yr, idx::PHI)] + tc).abs() < 1e-15);
    assert_eq!(
        body.ss.a, stab.ss.a,
        "the output axes do not change the dynamics"
    );
}

/// The builder that shares names across cases gives exactly the plant `build_plant` gives, and
/// notices a change of structure.
#[test]
fn plant_builder_matches_build_plant() {
    use disperse_engine::plant::PlantBuilder;
    let mut v = shuttle();
    let opts = PlantOptions::from_vehicle(&v);
    let mut b = PlantBuilder::new(opts.clone());
    for k in 0..3 {
        v.aero.cm_alpha *= 1.0 + 0.01 * k as f64;
        v.flex.frequency_scale = 1.0 + 0.02 * k as f64;
        assert_eq!(b.build(&v).unwrap(), build_plant(&v, &opts).unwrap());
    }
    v.flex.modes.truncate(10);
    v.surfaces[4].name = "rudder_2".into();
    let p = b.build(&v).unwrap();
    assert_eq!(p, build_plant(&v, &opts).unwrap());
    assert_eq!(p.ss.states.len(), p.ss.nx());
    assert!(p.ss.inputs.iter().any(|n| n == "delta_cmd_rudder_2"));
}
