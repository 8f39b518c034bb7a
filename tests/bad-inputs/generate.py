"""Writes the bad-input corpus: vehicle files (one mutation each of the built-in Shuttle
vehicle), sweep specs and gate thresholds, every one of which must be refused with exit 2
and a message naming the file, the line and the key (tests/bad_inputs.rs checks them against
expected.txt).

    disperse vehicle show builtin:shuttle-entry > /tmp/base.toml
    python3 tests/bad-inputs/generate.py /tmp/base.toml
"""
import os
import re
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def sub(text, pattern, repl, count=1):
    new, n = re.subn(pattern, repl, text, count=count, flags=re.M)
    assert n >= 1, f"pattern not found: {pattern}"
    return new


VEHICLE = [
    ("syntax-unclosed-table", lambda t: sub(t, r"^\[mass\]$", "[mass")),
    ("syntax-missing-value", lambda t: sub(t, r"^mach = .*$", "mach =")),
    ("unknown-key-typo", lambda t: sub(t, r"^mass_slug = ", "mass_slugs = ")),
    ("unknown-table", lambda t: t + "\n[aerodynamics]\ncl0 = 0.1\n"),
    ("wrong-type-string", lambda t: sub(t, r"^ixx_slug_ft2 = \{ value = 804000.0", 'ixx_slug_ft2 = { value = "big"')),
    ("wrong-type-array", lambda t: sub(t, r"^cg_ft = \{ value = \[-82.85, 0.0, 2.7\]", "cg_ft = { value = -82.85")),
    ("nan-mass", lambda t: sub(t, r"^mass_slug = \{ value = 7460.4", "mass_slug = { value = nan")),
    ("inf-qbar", lambda t: sub(t, r"^qbar_psf = \{ value = 4.0", "qbar_psf = { value = inf")),
    ("negative-mass", lambda t: sub(t, r"^mass_slug = \{ value = 7460.4", "mass_slug = { value = -7460.4")),
    ("zero-inertia", lambda t: sub(t, r"^iyy_slug_ft2 = \{ value = 7325110.0", "iyy_slug_ft2 = { value = 0.0")),
    ("inertia-not-positive-definite", lambda t: sub(t, r"^ixz_slug_ft2 = \{ value = 1.50e5", "ixz_slug_ft2 = { value = 5.0e6")),
    ("missing-required-key", lambda t: sub(t, r"^mach = .*\n", "")),
    ("cg-two-components", lambda t: sub(t, r"^cg_ft = \{ value = \[-82.85, 0.0, 2.7\]", "cg_ft = { value = [-82.85, 0.0]")),
    ("source-and-assumed", lambda t: sub(t, r'^ca0 = \{ value = 0.103, source = "seed L570" \}', 'ca0 = { value = 0.103, source = "seed L570", assumed = "x" }')),
    ("annotation-unknown-key", lambda t: sub(t, r'^ca0 = \{ value = 0.103, source = "seed L570" \}', 'ca0 = { value = 0.103, sorce = "seed L570" }')),
    ("surface-unknown-actuator", lambda t: sub(t, r'^actuator = "outboard_elevon"', 'actuator = "outbord_elevon"')),
    ("surface-unknown-node", lambda t: sub(t, r'^node = "left_outboard_elevon_hinge"', 'node = "left_outboard_hinge"')),
    ("surface-limits-reversed", lambda t: sub(t, r"^max_deg = \{ value = 30.0", "max_deg = { value = -40.0")),
    ("thruster-negative-jets", lambda t: sub(t, r"^jets = \{ value = 3,", "jets = { value = -3,")),
    ("thruster-fractional-jets", lambda t: sub(t, r"^jets = \{ value = 3,", "jets = { value = 2.5,")),
    ("thruster-negative-thrust", lambda t: sub(t, r"^jet_thrust_lb = \{ value = 800.0", "jet_thrust_lb = { value = -800.0")),
    ("gyro-negative-bandwidth", lambda t: sub(t, r"^bandwidth_hz = \{ value = 13.0", "bandwidth_hz = { value = -13.0")),
    ("gyro-negative-delay", lambda t: sub(t, r"^delay_s = \{ value = 0.02, source = \"seed L1488\" \}", "delay_s = { value = -0.02 }")),
    ("pade-order-nine", lambda t: sub(t, r"^pade_order = 2", "pade_order = 9")),
    ("flex-negative-damping", lambda t: sub(t, r"^damping = \{ value = 0.005", "damping = { value = -0.005")),
    ("flex-negative-frequency", lambda t: sub(t, r"^frequency_rad_s = \{ value = 9.4123", "frequency_rad_s = { value = -9.4123")),
    ("flex-shape-five-numbers", lambda t: sub(t, r"^rudder_hinge = \[-0.0051453, -0.00068149, 0.032814, 0, 0, 0\]", "rudder_hinge = [-0.0051453, -0.00068149, 0.032814, 0, 0]")),
    ("flex-shape-unknown-node", lambda t: sub(t, r"^rudder_hinge = \[", "rudder_hing = [")),
    ("options-bad-choice", lambda t: sub(t, r'^rate_axes = "body"', 'rate_axes = "wind"')),
    ("options-wrong-type", lambda t: sub(t, r"^flex = true", 'flex = "yes"')),
    ("controller-q-wrong-length", lambda t: sub(t, r"^q = \{ value = \[0.8, 0.8, 0.8, 0.04\]", "q = { value = [0.8, 0.8, 0.8]")),
    ("controller-r-negative", lambda t: sub(t, r"^r = \{ value = \[30.0\]", "r = { value = [-30.0]")),
    ("pwm-min-on-longer-than-period", lambda t: sub(t, r"^pwm_min_on_time_s = \{ value = 0.004", "pwm_min_on_time_s = { value = 0.08")),
    ("rcs-negative-threshold", lambda t: sub(t, r"^activation_threshold = \{ value = 0.008", "activation_threshold = { value = -0.008")),
    ("sampling-zero-period", lambda t: sub(t, r"^period_s = \{ value = 0.04", "period_s = { value = 0.0")),
    ("sampling-delay-fifty-one-samples", lambda t: sub(t, r"^computational_delay_s = \{ value = 0.02", "computational_delay_s = { value = 2.05")),
    ("sampling-fractional-estimate-delay", lambda t: sub(t, r"^estimate_delay_samples = \{ value = 1,", "estimate_delay_samples = { value = 1.5,")),
    ("sampling-unknown-key", lambda t: sub(t, r"^period_s = \{ value = 0.04", "period = { value = 0.04")),
    # Valid as a file, but with no lateral surface effectiveness the surface (aero) design
    # cannot stabilise the directionally unstable Dutch roll: LQR has no stabilising solution.
    ("not-stabilisable", lambda t: re.sub(r"^(cl|cn|cy)_delta_per_deg = \{ value = [-0-9.e]+", r"\1_delta_per_deg = { value = 0.0", t, flags=re.M)),
]

SPEC = """[sweep]
name = "bad"
vehicle = "builtin:shuttle-entry"
sampler = "lhs"
seed = 1
cases = 10

[analysis]
model = "rigid"

[[param]]
path = "flight.qbar_psf"
range = { from = 2.0, to = 10.0 }
"""

GRID = """[sweep]
name = "bad-grid"
vehicle = "builtin:shuttle-entry"
sampler = "grid"

[[param]]
path = "flight.qbar_psf"
range = { from = 2.0, to = 10.0 }
steps = 3
"""

ZSPEC = SPEC.replace('model = "rigid"', 'model = "rigid"\ndomain = "z"')

SWEEP = [
    ("syntax-error", SPEC.replace('name = "bad"', 'name = "bad')),
    ("unknown-key", SPEC.replace("seed = 1", "sed = 1")),
    ("unknown-table", SPEC + "\n[output]\ndir = \"x\"\n"),
    ("unknown-sampler", SPEC.replace('"lhs"', '"latin"')),
    ("zero-cases", SPEC.replace("cases = 10", "cases = 0")),
    ("negative-cases", SPEC.replace("cases = 10", "cases = -5")),
    ("seed-string", SPEC.replace("seed = 1", 'seed = "one"')),
    ("unknown-path", SPEC.replace("flight.qbar_psf", "flight.qbar")),
    ("index-out-of-range", SPEC.replace("flight.qbar_psf", "flex.mode[99].frequency_rad_s")),
    ("range-reversed", SPEC.replace("from = 2.0, to = 10.0", "from = 10.0, to = 2.0")),
    ("range-empty", SPEC.replace("from = 2.0, to = 10.0", "from = 2.0, to = 2.0")),
    ("range-nan", SPEC.replace("from = 2.0, to = 10.0", "from = nan, to = 10.0")),
    ("range-outside-domain", SPEC.replace("from = 2.0, to = 10.0", "from = -2.0, to = 10.0")),
    ("two-distributions", SPEC.replace("range = { from = 2.0, to = 10.0 }", "range = { from = 2.0, to = 10.0 }\nvalues = [3.0]")),
    ("no-distribution", SPEC.replace("range = { from = 2.0, to = 10.0 }\n", "")),
    ("normal-negative-sigma", SPEC.replace("range = { from = 2.0, to = 10.0 }", "normal = { mean = 4.0, sigma = -1.0 }")),
    ("normal-zero-truncation", SPEC.replace("range = { from = 2.0, to = 10.0 }", "normal = { mean = 4.0, sigma = 1.0, truncate_sigma = 0 }")),
    ("uniform-reversed", SPEC.replace("range = { from = 2.0, to = 10.0 }", "uniform = { from = 5.0, to = 1.0 }")),
    ("duplicate-path", SPEC + '\n[[param]]\npath = "flight.qbar_psf"\nrange = { from = 3.0, to = 4.0 }\n'),
    ("analysis-bad-model", SPEC.replace('model = "rigid"', 'model = "rigd"')),
    ("analysis-grid-reversed", SPEC.replace('model = "rigid"', 'model = "rigid"\nw_min_rad_s = 100.0\nw_max_rad_s = 1.0')),
    ("analysis-zero-per-decade", SPEC.replace('model = "rigid"', 'model = "rigid"\nper_decade = 0')),
    ("vehicle-file-missing", SPEC.replace('"builtin:shuttle-entry"', '"no-such-vehicle.toml"')),
    ("grid-zero-steps", GRID.replace("steps = 3", "steps = 0")),
    ("grid-with-cases", GRID.replace('sampler = "grid"', 'sampler = "grid"\ncases = 5')),
    ("grid-too-large-without-force", GRID.replace("steps = 3", "steps = 3") + "".join(
        f'\n[[param]]\npath = "flex.mode[{i}].frequency_rad_s"\nscale = {{ from = 0.9, to = 1.1 }}\nsteps = 10\n' for i in range(1, 10))),
    ("rigid-model-sensor-parameter", SPEC.replace("flight.qbar_psf", "sensors.gyro.delay_s").replace("from = 2.0, to = 10.0", "from = 0.01, to = 0.04")),
    ("z-sampling-parameter-in-s", SPEC.replace("flight.qbar_psf", "sampling.period_s").replace("from = 2.0, to = 10.0", "from = 0.02, to = 0.05")),
    ("z-sensor-delay-parameter", ZSPEC.replace("flight.qbar_psf", "sensors.alpha_beta_delay_s").replace("from = 2.0, to = 10.0", "from = 0.02, to = 0.08")),
    ("z-delays-key", ZSPEC.replace('domain = "z"', 'domain = "z"\ndelays = "pade"')),
    ("z-modulators-in-s", SPEC.replace('model = "rigid"', 'model = "rigid"\nmodulators = "own"')),
    ("z-unknown-domain", SPEC.replace('model = "rigid"', 'model = "rigid"\ndomain = "w"')),
    ("z-unknown-modulators", ZSPEC.replace('domain = "z"', 'domain = "z"\nmodulators = "async"')),
    ("z-period-outside-domain", ZSPEC.replace("flight.qbar_psf", "sampling.period_s").replace("from = 2.0, to = 10.0", "from = -0.01, to = 0.05")),
    ("z-path-typo", ZSPEC.replace("flight.qbar_psf", "sampling.period").replace("from = 2.0, to = 10.0", "from = 0.02, to = 0.05")),
    ("values-empty", GRID.replace("range = { from = 2.0, to = 10.0 }\nsteps = 3", "values = []")),
]

GATE = [
    ("syntax-error", '[[rule]\nmetric = "pm_deg"\nmin = 30\n'),
    ("no-rules", '[gate]\nname = "empty"\n'),
    ("unknown-metric", '[[rule]]\nmetric = "phase_margin"\nmin = 30\n'),
    ("unknown-loop", '[[rule]]\nmetric = "pm_deg"\nloops = ["pitch_aeor"]\nmin = 30\n'),
    ("unknown-config", '[[rule]]\nmetric = "pm_deg"\nconfigs = ["hybrid"]\nmin = 30\n'),
    ("aero-loop-for-limit-cycles", '[[rule]]\nmetric = "amplitude"\nloops = ["pitch_aero"]\nmax = 1\n'),
    ("loops-on-closed-loop-metric", '[[rule]]\nmetric = "stable"\nloops = ["*"]\nexpect = true\n'),
    ("min-and-max", '[[rule]]\nmetric = "pm_deg"\nmin = 30\nmax = 90\n'),
    ("no-bound", '[[rule]]\nmetric = "pm_deg"\n'),
    ("expect-on-number", '[[rule]]\nmetric = "pm_deg"\nexpect = true\n'),
    ("min-on-flag", '[[rule]]\nmetric = "predicted"\nmin = 0\n'),
    ("bound-string", '[[rule]]\nmetric = "pm_deg"\nmin = "30"\n'),
    ("bound-nan", '[[rule]]\nmetric = "pm_deg"\nmin = nan\n'),
    ("percentile-out-of-range", '[[rule]]\nmetric = "pm_deg"\nmin = 30\nstatistic = "percentile"\npercentile = 150\n'),
    ("percentile-without-statistic", '[[rule]]\nmetric = "pm_deg"\nmin = 30\npercentile = 5\n'),
    ("fraction-zero", '[[rule]]\nmetric = "pm_deg"\nmin = 30\nstatistic = "fraction"\nfraction = 0\n'),
    ("confidence-one", '[[rule]]\nmetric = "pm_deg"\nmin = 30\nstatistic = "fraction"\nfraction = 0.95\nconfidence = 1.0\n'),
    ("unknown-statistic", '[[rule]]\nmetric = "pm_deg"\nmin = 30\nstatistic = "median"\n'),
    ("unknown-gate-key", '[gate]\nallowed_failures = 3\n[[rule]]\nmetric = "pm_deg"\nmin = 30\n'),
    ("negative-regression", '[gate]\nmax_regression = -1\n[[rule]]\nmetric = "pm_deg"\nmin = 30\n'),
    ("negative-budget", '[[rule]]\nmetric = "pm_deg"\nmin = 30\nallow_failed_cases = -1\n'),
    ("empty-loop-list", '[[rule]]\nmetric = "pm_deg"\nloops = []\nmin = 30\n'),
    ("unknown-rule-key", '[[rule]]\nmetric = "pm_deg"\nminimum = 30\n'),
]


def main():
    base = open(sys.argv[1]).read()
    for name, f in VEHICLE:
        with open(os.path.join(HERE, f"vehicle-{name}.toml"), "w") as out:
            out.write(f(base))
    for name, text in SWEEP:
        with open(os.path.join(HERE, f"sweep-{name}.toml"), "w") as out:
            out.write(text)
    for name, text in GATE:
        with open(os.path.join(HERE, f"gate-{name}.toml"), "w") as out:
            out.write(text)
    print(len(VEHICLE), "vehicle,", len(SWEEP), "sweep,", len(GATE), "gate files")


if __name__ == "__main__":
    main()
