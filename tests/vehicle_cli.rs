//! `disperse vehicle check` and `export` on good and bad vehicle files: every bad file gives
//! exit code 2 and one message naming the file, the line, the key and what was expected.

mod common;
use common::*;
use disperse_engine::vehicle::BUILTIN_SHUTTLE_ENTRY;

/// One malformed file: the built-in Shuttle file with `from` replaced by `to` (first match).
/// The message must be `FILE:LINE: KEY: …MSG…`, LINE being the line of the modified text that
/// contains `line_of` (found here by plain text search, independently of the parser).
struct Bad {
    name: &'static str,
    from: &'static str,
    to: &'static str,
    line_of: &'static str,
    key: &'static str,
    msg: &'static str,
}

const BAD: &[Bad] = &[
    Bad { name: "unknown-key", from: "[mass]\n", to: "[mass]\nixx_slugft2 = 3.0\n", line_of: "ixx_slugft2", key: "mass.ixx_slugft2", msg: "unknown key (did you mean `ixx_slug_ft2`?)" },
    Bad { name: "missing-key", from: "iyy_slug_ft2 = { value = 7325110.0, source = \"seed L561\" }\n", to: "", line_of: "[mass]", key: "mass.iyy_slug_ft2", msg: "missing key; expected a number" },
    Bad { name: "wrong-type", from: "mass_slug = { value = 7460.4, source = \"seed L560 (240,001 lb)\" }", to: "mass_slug = \"heavy\"", line_of: "mass_slug = \"heavy\"", key: "mass.mass_slug", msg: "expected a number, found a string" },
    Bad { name: "non-finite", from: "qbar_psf = { value = 4.0,", to: "qbar_psf = { value = nan,", line_of: "qbar_psf", key: "flight.qbar_psf", msg: "expected a finite number, found NaN" },
    Bad { name: "infinite", from: "velocity_ft_s = { value = 18640.0,", to: "velocity_ft_s = { value = inf,", line_of: "velocity_ft_s", key: "flight.velocity_ft_s", msg: "expected a finite number, found inf" },
    Bad { name: "negative-mass", from: "mass_slug = { value = 7460.4,", to: "mass_slug = { value = -7460.4,", line_of: "mass_slug = { value = -7460.4", key: "mass.mass_slug", msg: "expected a mass > 0, found -7460.4" },
    Bad { name: "negative-damping", from: "damping = { value = 0.005,", to: "damping = { value = -0.005,", line_of: "damping = { value = -0.005", key: "flex.damping", msg: "expected a damping ratio ≥ 0" },
    Bad { name: "inertia-not-positive-definite", from: "ixz_slug_ft2 = { value = 1.50e5,", to: "ixz_slug_ft2 = { value = 3.0e6,", line_of: "ixz_slug_ft2", key: "mass.ixz_slug_ft2", msg: "the inertia tensor is not positive definite" },
    Bad { name: "unknown-node", from: "node = \"rate_gyro\"", to: "node = \"rate_gyr0\"", line_of: "rate_gyr0", key: "sensors.gyro.node", msg: "no [[flex.node]] is named `rate_gyr0` (did you mean `rate_gyro`?)" },
    Bad { name: "unknown-actuator", from: "actuator = \"inboard_elevon\"", to: "actuator = \"inbord_elevon\"", line_of: "inbord_elevon", key: "surface[2].actuator", msg: "no [[actuator]] is named `inbord_elevon` (did you mean `inboard_elevon`?)" },
    Bad { name: "syntax-error", from: "cg_ft = { value = [-82.85, 0.0, 2.7]", to: "cg_ft = { value = [-82.85, 0.0, 2.7", line_of: "cg_ft", key: "", msg: "TOML syntax error" },
    Bad { name: "pade-order", from: "pade_order = 2", to: "pade_order = 12", line_of: "pade_order", key: "sensors.pade_order", msg: "expected a Padé order from 0 to 8, found 12" },
    Bad { name: "modes-out-of-order", from: "frequency_rad_s = { value = 9.4123,", to: "frequency_rad_s = { value = 5.0,", line_of: "value = 5.0,", key: "flex.mode[2].frequency_rad_s", msg: "modes must be in ascending frequency" },
    Bad { name: "positive-min-deflection", from: "min_deg = { value = -35.0,", to: "min_deg = { value = 5.0,", line_of: "min_deg = { value = 5.0", key: "surface[1].min_deg", msg: "must be < 0" },
    Bad { name: "zero-jets", from: "jets = { value = 3,", to: "jets = { value = 0,", line_of: "jets = { value = 0", key: "thruster[1].jets", msg: "expected the number of jets in the group" },
    Bad { name: "bad-annotation", from: "qbar_psf = { value = 4.0, source =", to: "qbar_psf = { value = 4.0, sorce =", line_of: "sorce", key: "flight.qbar_psf", msg: "unknown key `sorce` in an annotated value; expected value, source or assumed (did you mean `source`?)" },
    Bad { name: "wrong-length", from: "cg_ft = { value = [-82.85, 0.0, 2.7]", to: "cg_ft = { value = [-82.85, 0.0]", line_of: "cg_ft", key: "mass.cg_ft", msg: "expected an array of 3 numbers, found 2" },
    Bad { name: "bad-choice", from: "rate_axes = \"body\"", to: "rate_axes = \"stabilty\"", line_of: "rate_axes", key: "options.rate_axes", msg: "expected one of body, stability, found `stabilty` (did you mean `stability`?)" },
    Bad { name: "duplicate-surface", from: "name = \"rudder\"", to: "name = \"left_outboard_elevon\"", line_of: "[[surface]]", key: "surface", msg: "two surfaces are named `left_outboard_elevon`" },
    Bad { name: "shape-at-unknown-node", from: "cabin_accelerometer = [0.0,", to: "cabin_accelerometr = [0.0,", line_of: "cabin_accelerometr =", key: "flex.mode[1].shape.cabin_accelerometr", msg: "(did you mean `cabin_accelerometer`?)" },
    Bad { name: "weights-wrong-count", from: "[controller.pitch_rcs]\nq = { value = [0.4, 0.4, 0.4, 0.08]", to: "[controller.pitch_rcs]\nq = { value = [0.4, 0.4, 0.4]", line_of: "q = { value = [0.4, 0.4, 0.4]", key: "controller.pitch_rcs.q", msg: "expected an array of 4 numbers, found 3" },
    Bad { name: "negative-delay", from: "attitude_delay_s = { value = 0.05,", to: "attitude_delay_s = { value = -0.05,", line_of: "attitude_delay_s", key: "sensors.attitude_delay_s", msg: "expected a delay ≥ 0, found -0.05" },
];

#[test]
fn bad_vehicle_files_name_file_line_and_key() {
    let dir = scratch("bad_vehicles");
    assert!(BAD.len() >= 15);
    for case in BAD {
        assert!(
            BUILTIN_SHUTTLE_ENTRY.contains(case.from),
            "{}: edit does not apply",
            case.name
        );
        let text = BUILTIN_SHUTTLE_ENTRY.replacen(case.from, case.to, 1);
        let line = text
            .lines()
            .position(|l| l.contains(case.line_of))
            .unwrap_or_else(|| panic!("{}: marker", case.name))
            + 1;
        let path = dir.join(format!("vehicle-{}.toml", case.name));
        std::fs::write(&path, &text).unwrap();
        let out = disperse(&["vehicle", "check", path_str(&path)]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{}: {err}", case.name);
        assert!(!err.contains("panicked"), "{}: {err}", case.name);
        let prefix = if case.key.is_empty() {
            format!("disperse: error: {}:{line}: ", path.display())
        } else {
            format!("disperse: error: {}:{line}: {}: ", path.display(), case.key)
        };
        assert!(
            err.starts_with(&prefix),
            "{}: expected prefix {prefix:?}, got {err:?}",
            case.name
        );
        assert!(
            err.contains(case.msg),
            "{}: expected {:?} in {err:?}",
            case.name,
            case.msg
        );
        assert_eq!(
            err.trim_end().lines().count(),
            1,
            "{}: one message, got {err:?}",
            case.name
        );
    }
}

#[test]
fn unreadable_and_unknown_vehicles_exit_2() {
    let out = disperse(&["vehicle", "check", "/nonexistent/vehicle.toml"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr)
        .contains("cannot read vehicle file /nonexistent/vehicle.toml"));
    let out = disperse(&["vehicle", "check", "builtin:shuttle"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("known: builtin:shuttle-entry"));
}

#[test]
fn builtin_check_summarises_the_plant() {
    let out = disperse(&["vehicle", "check", "builtin:shuttle-entry", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["flex_modes"], 50);
    assert_eq!(v["synthetic_mode_shapes"], 49);
    assert_eq!(v["inputs"], 17);
    // 10 rigid + 100 flex + 5×4 actuator + sensors (3 gyro + 3 accel filters, 11 delayed
    // signals × Padé order 2) = 158.
    assert_eq!(v["states"], 10 + 100 + 20 + 6 + 22);
    let kinds: Vec<&str> = v["poles"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["kind"].as_str().unwrap())
        .collect();
    for k in [
        "short_period",
        "phugoid",
        "roll",
        "dutch_roll",
        "spiral",
        "heading",
        "flex",
        "actuator",
        "sensor",
    ] {
        assert!(kinds.contains(&k), "no {k} pole in {kinds:?}");
    }
    assert_eq!(kinds.iter().filter(|k| **k == "flex").count(), 50);
    assert!(
        v["values_assumed"].as_u64().unwrap() > 0
            && v["values_from_source"].as_u64().unwrap() > 100
    );
    // The shipped file round-trips through `vehicle show`.
    let out = disperse(&["vehicle", "show", "builtin:shuttle-entry"]);
    assert_eq!(String::from_utf8_lossy(&out.stdout), BUILTIN_SHUTTLE_ENTRY);
}
