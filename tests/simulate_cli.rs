//! `disperse simulate` end to end on the nominal Shuttle: the time-domain confirmation of the
//! describing-function limit-cycle predictions, and the source's manoeuvre.

mod common;
use common::*;
use serde_json::Value;

fn run_json(args: &[&str]) -> Value {
    let out = disperse(args);
    assert!(
        out.status.success(),
        "disperse {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn loop_row<'a>(v: &'a Value, key: &str, name: &str) -> &'a Value {
    v[key]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["loop"] == name)
        .unwrap_or_else(|| panic!("no {name} in {key}"))
}

/// The stable cycle `analyze` predicts for `lp` in `rcs_only`: (amplitude, ω).
fn df_prediction(analysis: &Value, lp: &str) -> (f64, f64) {
    let row = analysis["limit_cycles"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["config"] == "rcs_only" && r["loop"] == lp)
        .unwrap();
    assert_eq!(row["predicted"], true, "{row}");
    assert_eq!(row["stable_cycle"], true, "{row}");
    (
        row["amplitude"].as_f64().unwrap(),
        row["freq_rad_s"].as_f64().unwrap(),
    )
}

/// (a) The pitch RCS loop in `rcs_only` settles into the describing function's stable cycle.
///
/// Tolerances: 25 % on the amplitude, 20 % on the frequency. The DF treats the loop one at a
/// time (the other loops linear), replaces the jets' pulse train by its fundamental and the
/// sampled modulator by a frequency response; the simulated cycle is a dead-band cycle whose
/// waveform is far from a sine (drift inside the gate, a burst at each peak; its fundamental
/// is only ≈ 63 % of its peak) and whose period is quantised by the 40 ms PWM frames (cycle
/// to cycle it varies between ≈ 9.4 and 11.3 s). Measured on the nominal model: amplitude
/// 0.00816 (DF 0.00804, +1.5 %), ω 0.614 rad/s (DF 0.585, +4.9 %).
#[test]
fn rcs_only_pitch_limit_cycle_confirms_the_describing_function() {
    let analysis = run_json(&["analyze", "--json"]);
    let (a_df, w_df) = df_prediction(&analysis, "pitch_rcs");
    let dir = scratch("simulate_limit_cycle");
    let s = run_json(&[
        "simulate",
        "--config",
        "rcs_only",
        "--scenario",
        "limit-cycle",
        "--duration-s",
        "240",
        "--json",
        "--out",
        path_str(&dir),
    ]);
    let p = loop_row(&s, "oscillations", "pitch_rcs");
    assert_eq!(p["sustained"], true, "{p}");
    let (a, w) = (
        p["amplitude"].as_f64().unwrap(),
        p["freq_rad_s"].as_f64().unwrap(),
    );
    assert!(p["cycles"].as_u64().unwrap() >= 6, "{p}");
    assert!((a / a_df - 1.0).abs() < 0.25, "amplitude {a} vs DF {a_df}");
    assert!((w / w_df - 1.0).abs() < 0.20, "ω {w} vs DF {w_df}");
    // The cycle lives at the activation gate: its peak is just above the 0.008 threshold.
    assert!(a > 0.95 * 0.008 && a < 1.2 * 0.008, "{a}");
    // The jets keep firing through the measured window (it is the RCS that sustains it).
    assert!(s["rcs_activity"]["jet_seconds_measured"].as_f64().unwrap() > 1.0);
    // The outputs: a Parquet history and the plots.
    let pq = std::fs::read(dir.join("history.parquet")).unwrap();
    assert_eq!(&pq[..4], b"PAR1");
    assert_eq!(&pq[pq.len() - 4..], b"PAR1");
    for f in ["rcs_demands.svg", "angles.svg", "jets.svg", "summary.json"] {
        assert!(dir.join(f).exists(), "{f}");
    }
}

/// (b) Where the DF margin is large (`blended`: no cycle, DF gain margins 9–11 dB), the same
/// perturbation dies out: no sustained oscillation, and the jets stop.
#[test]
fn blended_has_no_sustained_oscillation() {
    let s = run_json(&[
        "simulate",
        "--config",
        "blended",
        "--scenario",
        "limit-cycle",
        "--duration-s",
        "120",
        "--json",
    ]);
    for lp in ["roll_rcs", "pitch_rcs", "yaw_rcs", "nz_rcs"] {
        let o = loop_row(&s, "oscillations", lp);
        assert_eq!(o["sustained"], false, "{lp}: {o}");
        assert!(o["amplitude"].as_f64().unwrap() < 1e-4, "{lp}: {o}");
    }
    assert_eq!(s["rcs_activity"]["jet_seconds_measured"], 0.0, "{s}");
}

/// (d) The source's manoeuvre (1° α step, 40° roll step about V, 50 ft/s gust) in `blended`:
/// the roll step is complete in ≈ 10 s with no steady-state error, and the RCS is busy for
/// the first ≈ 14 s only.
#[test]
fn manoeuvre_roll_step_and_rcs_activity() {
    let s = run_json(&[
        "simulate",
        "--config",
        "blended",
        "--scenario",
        "manoeuvre",
        "--duration-s",
        "60",
        "--measure-from-s",
        "14",
        "--json",
    ]);
    let roll = &s["manoeuvre"]["roll"];
    let ts = roll["settling_time_s"].as_f64().unwrap();
    // Source: "takes 10 seconds"; measured 8.3 s to the 5 % band.
    assert!((5.0..=12.0).contains(&ts), "roll settling {ts} s");
    // "No steady-state error": to 0.4 % here (measured 0.13° on both the true roll angle
    // about V and the controller's μ = ∫p_s). μ enters the lateral law as a state, not
    // through an integrator of its error, so a steady lateral moment demand in the banked
    // state (met by μ − μ_c and ∫β together) leaves a small offset; the rebuilt model's
    // steady demand is not the source's.
    let ctrl = &s["manoeuvre"]["roll_controller"];
    for r in [roll, ctrl] {
        assert!(r["final_error"].as_f64().unwrap().abs() < 0.4, "{r}");
    }
    let alpha = &s["manoeuvre"]["alpha"];
    assert!(
        alpha["final_error"].as_f64().unwrap().abs() < 0.02,
        "{alpha}"
    );
    // RCS: busy at first, then (nearly) off. The mean number of jets firing after 14 s is
    // below 5 % of that during the first 14 s (measured 3.6 %: a stray pulse when the steady
    // pitch demand that trims the α step, ≈ 0.0065, plus ripple touches the 0.008 gate).
    let rcs = &s["rcs_activity"];
    let (all, late) = (
        rcs["jet_seconds"].as_f64().unwrap(),
        rcs["jet_seconds_measured"].as_f64().unwrap(),
    );
    let rate_early = (all - late) / 14.0;
    let rate_late = late / (60.0 - 14.0);
    assert!(rate_early > 1.0, "{rcs}");
    assert!(rate_late < 0.05 * rate_early, "{rate_late} vs {rate_early}");
}

/// `--domain z`: the sampled-data loop of `analyze --domain z` in time, with the real jets. The
/// summary names the domain and the sampling; the source's manoeuvre still completes the roll
/// step in ≈ 10 s (the z loop's extra ≈ 20 ms of hold lag barely changes it: measured 8.33 s
/// in z against 8.3 s in s) with the RCS busy. The sample-against-model agreement itself is
/// checked in `engine/tests/simulate.rs`.
#[test]
fn simulate_domain_z_reports_the_sampled_loop() {
    let common = [
        "simulate",
        "--config",
        "blended",
        "--scenario",
        "manoeuvre",
        "--duration-s",
        "30",
        "--measure-from-s",
        "14",
        "--json",
    ];
    let z = run_json(&[&common[..], &["--domain", "z"]].concat());
    assert_eq!(z["domain"], "z", "{z}");
    let sp = &z["sampled"];
    assert_eq!(sp["sample_period_s"], 0.04, "{sp}");
    assert_eq!(sp["input_delay_s"], 0.02, "{sp}");
    assert_eq!(sp["input_delay_whole_samples"], 0, "{sp}");
    assert_eq!(sp["input_delay_fraction_s"], 0.02, "{sp}");
    assert_eq!(sp["estimate_delay_samples"], 1, "{sp}");
    assert!(z["sample_s"].is_null());
    let s = run_json(&common);
    assert_eq!(s["domain"], "s");
    assert!(s["sampled"].is_null());
    let settle = |v: &Value| v["manoeuvre"]["roll"]["settling_time_s"].as_f64().unwrap();
    let (tz, ts) = (settle(&z), settle(&s));
    assert!((5.0..=12.0).contains(&tz), "roll settling {tz} s in z");
    assert!(
        (tz - ts).abs() < 1.0,
        "roll settling {tz} s in z, {ts} s in s"
    );
    assert!(
        z["rcs_activity"]["jet_seconds"].as_f64().unwrap() > 1.0,
        "{z}"
    );
    // The z plant has no Padé sensor-delay states.
    assert!(
        z["states"].as_u64().unwrap() < s["states"].as_u64().unwrap(),
        "{} vs {}",
        z["states"],
        s["states"]
    );

    // A delay of a whole sample and a fraction, and two estimate delays, on the rigid model.
    let r = run_json(&[
        "simulate",
        "--rigid",
        "--config",
        "aero_only",
        "--scenario",
        "limit-cycle",
        "--duration-s",
        "2",
        "--domain",
        "z",
        "--input-delay-s",
        "0.06",
        "--estimate-delay-samples",
        "2",
        "--json",
    ]);
    let sp = &r["sampled"];
    assert_eq!(sp["input_delay_whole_samples"], 1, "{sp}");
    let f = sp["input_delay_fraction_s"].as_f64().unwrap();
    assert!((f - 0.02).abs() < 1e-12, "{sp}");
    assert_eq!(sp["estimate_delay_samples"], 2, "{sp}");
}

/// The z flags need `--domain z`, `--sample-s` needs `--domain s`, and a delay off the step
/// grid is refused: each exits 2 naming what is wrong.
#[test]
fn simulate_domain_flags_are_checked() {
    for (args, needle) in [
        (
            vec!["--sample-period-s", "0.05"],
            "--sample-period-s: applies to --domain z only",
        ),
        (
            vec!["--input-delay-s", "0.02"],
            "--input-delay-s: applies to --domain z only",
        ),
        (
            vec!["--estimate-delay-samples", "2"],
            "--estimate-delay-samples: applies to --domain z only",
        ),
        (
            vec!["--domain", "z", "--sample-s", "0.04"],
            "--sample-s: applies to --domain s only",
        ),
        (
            vec!["--modulators", "own"],
            "--modulators: applies to --domain z only",
        ),
        (
            vec!["--domain", "z", "--input-delay-s", "0.0205"],
            "fractional part",
        ),
        (
            vec!["--domain", "z", "--sample-period-s", "0"],
            "--sample-period-s",
        ),
        (
            vec!["--domain", "z", "--sample-period-s", "0.0405"],
            "sampling period",
        ),
    ] {
        let all = [&["simulate", "--duration-s", "1"][..], &args[..]].concat();
        let out = disperse(&all);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{all:?}: {err}");
        assert!(err.contains(needle), "{all:?}: {err}");
    }
}
