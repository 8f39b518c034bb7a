mod common;

use std::f64::consts::PI;

use common::shuttle;
use disperse_sweeps::{apply, nominal, paths, ParamPath};

#[test]
fn per_degree_keys_convert_to_radians() {
    let v0 = shuttle();
    let mut v = v0.clone();
    v.aero.cm_alpha = 0.0;
    apply(&mut v, "aero.cm_alpha_per_deg", -0.008).unwrap();
    // −0.008·180/π to the last bit or so (the two roundings of x/(π/180) and x·180/π
    // may differ by one ulp) ...
    let want = -0.008 * 180.0 / PI;
    assert!((v.aero.cm_alpha - want).abs() <= 2.0 * f64::EPSILON * want.abs());
    assert!((v.aero.cm_alpha - -0.458_366_236_104_658_6).abs() < 1e-15);
    // ... and bit-identical to what the vehicle parser stores for the same file value
    // (the shuttle file has `cm_alpha_per_deg = -0.008`).
    assert_eq!(v.aero.cm_alpha, v0.aero.cm_alpha);
    // Another value, against the parser reading a modified file.
    let text = disperse_engine::vehicle::BUILTIN_SHUTTLE_ENTRY.replace(
        "cm_alpha_per_deg = { value = -0.008,",
        "cm_alpha_per_deg = { value = -0.0113,",
    );
    let parsed = disperse_engine::vehicle::parse_vehicle("m.toml", &text).unwrap();
    apply(&mut v, "aero.cm_alpha_per_deg", -0.0113).unwrap();
    assert_eq!(v.aero.cm_alpha, parsed.aero.cm_alpha);
    assert_eq!(v, parsed);
    assert!((nominal(&v, "aero.cm_alpha_per_deg").unwrap() + 0.0113).abs() < 1e-17);
    apply(&mut v, "flight.alpha_deg", 40.0).unwrap();
    assert!((v.flight.alpha_rad - 40.0 * PI / 180.0).abs() < 1e-15);
    apply(&mut v, "surface[rudder].cn_delta_per_deg", -0.0012).unwrap();
    let rudder = v.surfaces.iter().find(|s| s.name == "rudder").unwrap();
    assert_eq!(rudder.cn_delta, -0.0012 * 180.0 / PI);
    // Per-rad and dimensionless keys are stored as given.
    apply(&mut v, "aero.cm_q_per_rad", -1.25).unwrap();
    assert_eq!(v.aero.cm_q, -1.25);
}

#[test]
fn nominal_reads_the_vehicle_file_values() {
    // Values as written in engine/vehicles/shuttle-entry.toml.
    let v = shuttle();
    let text = disperse_engine::vehicle::BUILTIN_SHUTTLE_ENTRY;
    let doc = disperse_engine::input::Doc::parse("s", text).unwrap();
    let root = doc.root();
    for (table, key) in [
        ("aero", "cm_alpha_per_deg"),
        ("aero", "cn_beta_per_deg"),
        ("aero", "cl_p_per_rad"),
        ("flight", "qbar_psf"),
        ("flight", "alpha_deg"),
        ("flight", "velocity_ft_s"),
        ("mass", "mass_slug"),
        ("mass", "ixx_slug_ft2"),
        ("mass", "ixz_slug_ft2"),
    ] {
        let want = root.table(table).unwrap().f64(key).unwrap();
        let got = nominal(&v, &format!("{table}.{key}")).unwrap();
        assert!(
            (got - want).abs() <= 1e-14 * want.abs(),
            "{table}.{key}: {got} vs {want}"
        );
    }
}

#[test]
fn every_path_round_trips() {
    let v0 = shuttle();
    let all = paths(&v0);
    assert!(all.len() > 100, "{}", all.len());
    for p in &all {
        if p == "flex.damping_scale" {
            continue; // relative, tested below
        }
        let mut v = v0.clone();
        let x = if p == "sampling.estimate_delay_samples" {
            // A whole number of samples (a fraction is refused: below).
            nominal(&v, p).unwrap() + 2.0
        } else {
            nominal(&v, p).unwrap() * 1.37 + 0.011
        };
        apply(&mut v, p, x).unwrap();
        let back = nominal(&v, p).unwrap();
        assert!((back - x).abs() <= 1e-14 * x.abs(), "{p}: {back} vs {x}");
        assert_ne!(v, v0, "{p} changed nothing");
        // Only that one value changed: restoring the nominal restores the vehicle.
        apply(&mut v, p, nominal(&v0, p).unwrap()).unwrap();
        let restored = nominal(&v, p).unwrap();
        assert!((restored - nominal(&v0, p).unwrap()).abs() <= 1e-14 * restored.abs());
    }
}

#[test]
fn sample_counts_must_be_whole() {
    let mut v = shuttle();
    for bad in [1.5, -1.0, 51.0] {
        let e = apply(&mut v, "sampling.estimate_delay_samples", bad).unwrap_err();
        assert!(e.message.contains("whole number of samples"), "{bad}: {e}");
    }
    apply(&mut v, "sampling.estimate_delay_samples", 3.0).unwrap();
    assert_eq!(v.sampling.estimate_delay_samples, 3);
    apply(&mut v, "sampling.period_s", 0.025).unwrap();
    assert_eq!(v.sampling.period_s, 0.025);
}

#[test]
fn required_paths_exist() {
    let v = shuttle();
    let all = paths(&v);
    for p in [
        "flight.qbar_psf",
        "flight.velocity_ft_s",
        "flight.alpha_deg",
        "mass.mass_slug",
        "mass.ixx_slug_ft2",
        "mass.iyy_slug_ft2",
        "mass.izz_slug_ft2",
        "mass.ixz_slug_ft2",
        "flex.frequency_scale",
        "flex.damping_scale",
        "flex.mode[1].frequency_rad_s",
        "flex.mode[50].damping",
        "sensors.gyro.delay_s",
        "sensors.accelerometer.delay_s",
        "sensors.alpha_beta_delay_s",
        "sensors.attitude_delay_s",
        "surface[rudder].cl_delta_per_deg",
        "surface[left_outboard_elevon].cm_delta_per_deg",
        "actuator[outboard_elevon].kt_lb_per_ft",
        "actuator[inboard_elevon].dpf_gain_ftlb_per_lb",
        "thruster[blu].jet_thrust_lb",
        "aero.ca0",
        "aero.cn_r_per_rad",
    ] {
        assert!(all.iter().any(|q| q == p), "{p}");
    }
    let aero = all.iter().filter(|p| p.starts_with("aero.")).count();
    assert_eq!(aero, 21);
}

#[test]
fn inertia_products_enter_with_a_minus_sign() {
    let mut v = shuttle();
    apply(&mut v, "mass.ixz_slug_ft2", 123_456.0).unwrap();
    assert_eq!(v.mass.inertia[0][2], -123_456.0);
    assert_eq!(v.mass.inertia[2][0], -123_456.0);
    assert_eq!(nominal(&v, "mass.ixz_slug_ft2").unwrap(), 123_456.0);
}

#[test]
fn damping_scale_and_modes() {
    let v0 = shuttle();
    let mut v = v0.clone();
    apply(&mut v, "flex.damping_scale", 2.0).unwrap();
    for (a, b) in v.flex.modes.iter().zip(&v0.flex.modes) {
        assert_eq!(a.damping, 2.0 * b.damping);
        assert_eq!(a.frequency_rad_s, b.frequency_rad_s);
    }
    assert_eq!(nominal(&v, "flex.damping_scale").unwrap(), 1.0);
    apply(&mut v, "flex.mode[2].frequency_rad_s", 31.5).unwrap();
    assert_eq!(v.flex.modes[1].frequency_rad_s, 31.5);
    apply(&mut v, "flex.mode[2].damping", 0.02).unwrap();
    assert_eq!(v.flex.modes[1].damping, 0.02);
}

#[test]
fn missing_paths_are_errors_naming_the_path() {
    let mut v = shuttle();
    for (p, msg) in [
        ("flex.mode[99].frequency_rad_s", "mode 99 does not exist"),
        (
            "surface[aileron].cl_delta_per_deg",
            "no surface named `aileron`",
        ),
        ("thruster[xyz].jet_thrust_lb", "no thruster named `xyz`"),
        ("aero.cn_beta", "did you mean `aero.cn_beta_per_deg`"),
        ("flex.mode[one].damping", "must be an integer"),
        ("surface[].cl_delta_per_deg", "unknown parameter path"),
    ] {
        let e = nominal(&v, p).unwrap_err();
        assert_eq!(e.path, p);
        assert!(e.to_string().starts_with(p), "{e}");
        assert!(e.message.contains(msg), "{p}: {e}");
        assert!(apply(&mut v, p, 1.0).is_err());
    }
    let e = apply(&mut v, "flight.qbar_psf", f64::NAN).unwrap_err();
    assert!(e.message.contains("non-finite"), "{e}");
    assert_eq!(
        ParamPath::parse("flight.qbar_psf").unwrap().as_str(),
        "flight.qbar_psf"
    );
}
