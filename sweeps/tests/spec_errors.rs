mod common;

use common::shuttle;
use disperse_sweeps::Spec;

const HEAD: &str = "[sweep]\nname = \"s\"\nvehicle = \"builtin:shuttle-entry\"\n";

/// (what, spec text, line, key, message substring). Lines are 1-based; HEAD is lines 1–3.
fn cases() -> Vec<(&'static str, String, usize, &'static str, &'static str)> {
    let h = HEAD;
    vec![
        (
            "unknown path",
            format!("{h}sampler = \"lhs\"\ncases = 10\n[[param]]\npath = \"aero.cn_beta_per_dg\"\nscale = {{ from = 0.8, to = 1.2 }}\n"),
            7,
            "param[1].path",
            "unknown parameter path (did you mean `aero.cn_beta_per_deg`?)",
        ),
        (
            "unknown indexed field keeps the index",
            format!("{h}sampler = \"lhs\"\ncases = 10\n[[param]]\npath = \"flex.mode[3].frequency_rads\"\nscale = {{ from = 0.8, to = 1.2 }}\n"),
            7,
            "param[1].path",
            "did you mean `flex.mode[3].frequency_rad_s`?",
        ),
        (
            "empty range",
            format!("{h}sampler = \"lhs\"\ncases = 10\n[[param]]\npath = \"flight.qbar_psf\"\nrange = {{ from = 2.0, to = 2.0 }}\n"),
            8,
            "param[1].range",
            "empty range: from = to = 2",
        ),
        (
            "reversed range",
            format!("{h}sampler = \"monte-carlo\"\ncases = 10\n[[param]]\npath = \"flight.qbar_psf\"\n\nrange = {{ from = 10.0, to = 2.0 }}\n"),
            9,
            "param[1].range",
            "reversed range: from = 10 > to = 2",
        ),
        (
            "one step",
            format!("{h}sampler = \"grid\"\n[[param]]\npath = \"flight.qbar_psf\"\nrange = {{ from = 2.0, to = 10.0 }}\nsteps = 1\n"),
            8,
            "param[1].steps",
            "expected at least 2 steps, found 1",
        ),
        (
            "zero steps",
            format!("{h}sampler = \"grid\"\n[[param]]\npath = \"flight.qbar_psf\"\nscale = {{ from = 0.5, to = 2.0 }}\nsteps = 0\n"),
            8,
            "param[1].steps",
            "expected at least 2 steps, found 0",
        ),
        (
            "grid without steps",
            format!("{h}sampler = \"grid\"\n[[param]]\npath = \"flight.qbar_psf\"\nrange = {{ from = 2.0, to = 10.0 }}\n"),
            5,
            "param[1].steps",
            "a grid needs `steps = N`",
        ),
        (
            "grid too large",
            format!(
                "{h}sampler = \"grid\"\n[[param]]\npath = \"flight.qbar_psf\"\nrange = {{ from = 2.0, to = 10.0 }}\nsteps = 10000\n[[param]]\npath = \"aero.cm_alpha_per_deg\"\nscale = {{ from = 0.5, to = 1.5 }}\nsteps = 1001\n"
            ),
            4,
            "sweep.sampler",
            "the grid has 10010000 cases, more than 10000000; set `force = true`",
        ),
        (
            "cases given for a grid",
            format!("{h}sampler = \"grid\"\ncases = 6\n[[param]]\npath = \"flight.qbar_psf\"\nvalues = [1, 2]\n"),
            5,
            "sweep.cases",
            "remove `cases`",
        ),
        (
            "cases missing",
            format!("{h}sampler = \"sobol\"\n[[param]]\npath = \"flight.qbar_psf\"\nvalues = [1, 2]\n"),
            1,
            "sweep.cases",
            "the sobol sampler needs `cases = N`",
        ),
        (
            "wrong type",
            format!("{h}sampler = \"lhs\"\ncases = \"many\"\n[[param]]\npath = \"flight.qbar_psf\"\nvalues = [1, 2]\n"),
            5,
            "sweep.cases",
            "expected a non-negative integer, found a string",
        ),
        (
            "duplicate path",
            format!(
                "{h}sampler = \"lhs\"\ncases = 10\n[[param]]\npath = \"flight.qbar_psf\"\nvalues = [1, 2]\n[[param]]\npath = \"flight.qbar_psf\"\nvalues = [3]\n"
            ),
            10,
            "param[2].path",
            "duplicate parameter `flight.qbar_psf` (first given at line 7)",
        ),
        (
            "NaN",
            format!("{h}sampler = \"lhs\"\ncases = 10\n[[param]]\npath = \"flight.qbar_psf\"\nvalues = [1.0, nan]\n"),
            8,
            "param[1].values",
            "expected finite numbers, found NaN",
        ),
        (
            "NaN in a range",
            format!("{h}sampler = \"lhs\"\ncases = 10\n[[param]]\npath = \"flight.qbar_psf\"\nrange = {{ from = nan, to = 1.0 }}\n"),
            8,
            "param[1].range.from",
            "expected a finite number, found NaN",
        ),
        (
            "two distributions",
            format!("{h}sampler = \"lhs\"\ncases = 10\n[[param]]\npath = \"flight.qbar_psf\"\nvalues = [1]\nuniform = {{ from = 1, to = 2 }}\n"),
            9,
            "param[1].uniform",
            "`values` and `uniform` both given",
        ),
        (
            "no distribution",
            format!("{h}sampler = \"lhs\"\ncases = 10\n[[param]]\npath = \"flight.qbar_psf\"\n"),
            6,
            "param[1]",
            "give exactly one of values, range, scale, normal, uniform",
        ),
        (
            "normal in a grid",
            format!("{h}sampler = \"grid\"\n[[param]]\npath = \"flight.qbar_psf\"\nnormal = {{ mean = 4, sigma = 1 }}\n"),
            7,
            "param[1].normal",
            "a grid has no distributions",
        ),
        (
            "normal mixing absolute and relative",
            format!("{h}sampler = \"lhs\"\ncases = 10\n[[param]]\npath = \"flight.qbar_psf\"\nnormal = {{ mean = 4, sigma_scale = 0.1 }}\n"),
            8,
            "param[1].normal",
            "not both",
        ),
        (
            "normal with a negative sigma",
            format!("{h}sampler = \"lhs\"\ncases = 10\n[[param]]\npath = \"flight.qbar_psf\"\nnormal = {{ mean = 4, sigma = -1 }}\n"),
            8,
            "param[1].normal.sigma",
            "expected a standard deviation > 0, found -1",
        ),
        (
            "steps outside a grid",
            format!("{h}sampler = \"lhs\"\ncases = 10\n[[param]]\npath = \"flight.qbar_psf\"\nrange = {{ from = 1, to = 2 }}\nsteps = 4\n"),
            9,
            "param[1].steps",
            "only used by the grid sampler",
        ),
        (
            "unknown sampler",
            format!("{h}sampler = \"latin\"\ncases = 10\n[[param]]\npath = \"flight.qbar_psf\"\nvalues = [1]\n"),
            4,
            "sweep.sampler",
            "expected one of grid, lhs, monte-carlo, sobol, found `latin`",
        ),
        (
            "unknown key in [sweep]",
            format!("{h}sampler = \"lhs\"\ncases = 10\nsed = 3\n[[param]]\npath = \"flight.qbar_psf\"\nvalues = [1]\n"),
            6,
            "sweep.sed",
            "unknown key (did you mean `seed`?)",
        ),
        (
            "unknown key in a range",
            format!("{h}sampler = \"lhs\"\ncases = 10\n[[param]]\npath = \"flight.qbar_psf\"\nrange = {{ from = 1, too = 2 }}\n"),
            8,
            "param[1].range.to",
            "missing key; expected a number",
        ),
        (
            "empty values",
            format!("{h}sampler = \"lhs\"\ncases = 10\n[[param]]\npath = \"flight.qbar_psf\"\nvalues = []\n"),
            8,
            "param[1].values",
            "expected at least one value",
        ),
        (
            "no parameters",
            format!("{h}sampler = \"lhs\"\ncases = 10\n"),
            0,
            "param",
            "at least one [[param]]",
        ),
        (
            "zero cases",
            format!("{h}sampler = \"monte-carlo\"\ncases = 0\n[[param]]\npath = \"flight.qbar_psf\"\nvalues = [1]\n"),
            5,
            "sweep.cases",
            "expected at least 1 case",
        ),
        (
            "mode index 0",
            format!("{h}sampler = \"lhs\"\ncases = 10\n[[param]]\npath = \"flex.mode[0].damping\"\nvalues = [0.01]\n"),
            7,
            "param[1].path",
            "must be an integer ≥ 1",
        ),
        (
            "syntax error",
            format!("{h}sampler = \"lhs\"\ncases = = 10\n"),
            5,
            "",
            "TOML syntax error",
        ),
    ]
}

#[test]
fn malformed_specs_are_located() {
    let cases = cases();
    assert!(cases.len() >= 12);
    for (what, text, line, key, msg) in cases {
        let e = Spec::parse("bad.toml", &text).expect_err(what);
        assert_eq!(e.file, "bad.toml", "{what}");
        assert_eq!((e.line, e.key.as_str()), (line, key), "{what}: {e}");
        assert!(
            e.message.contains(msg),
            "{what}: `{}` lacks `{msg}`",
            e.message
        );
    }
}

#[test]
fn force_allows_a_large_grid() {
    let text = format!(
        "{HEAD}sampler = \"grid\"\nforce = true\n[[param]]\npath = \"flight.qbar_psf\"\nrange = {{ from = 2.0, to = 10.0 }}\nsteps = 10000\n[[param]]\npath = \"aero.cm_alpha_per_deg\"\nscale = {{ from = 0.5, to = 1.5 }}\nsteps = 1001\n"
    );
    assert_eq!(Spec::parse("big.toml", &text).unwrap().cases, 10_010_000);
}

/// Errors that need the vehicle come from `resolve`, still before any case is run.
#[test]
fn vehicle_errors_are_located() {
    let v = shuttle();
    let cases = [
        (
            "flex.mode[99].frequency_rad_s",
            "scale = { from = 0.9, to = 1.1 }",
            "mode 99 does not exist: the vehicle has 50 flex modes",
        ),
        (
            "surface[rudderr].cl_delta_per_deg",
            "scale = { from = 0.9, to = 1.1 }",
            "no surface named `rudderr` (did you mean `surface[rudder]`?)",
        ),
        (
            "actuator[outboard].kt_lb_per_ft",
            "scale = { from = 0.9, to = 1.1 }",
            "no actuator named `outboard`",
        ),
        (
            "aero.cy0",
            "scale = { from = 0.9, to = 1.1 }",
            "is 0 in the vehicle",
        ),
    ];
    for (path, dist, msg) in cases {
        let text = format!(
            "{HEAD}sampler = \"lhs\"\ncases = 10\n[[param]]\npath = \"flight.qbar_psf\"\nvalues = [4]\n\n[[param]]\npath = \"{path}\"\n{dist}\n"
        );
        let spec = Spec::parse("v.toml", &text).unwrap();
        let e = spec.resolve(&v).expect_err(path);
        assert_eq!(
            (e.file.as_str(), e.line, e.key.as_str()),
            ("v.toml", 11, "param[2].path"),
            "{path}: {e}"
        );
        assert!(e.message.contains(msg), "{path}: {e}");
    }
}
