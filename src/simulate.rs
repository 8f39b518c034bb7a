//! `disperse simulate`: the closed loop in time, with the real RCS jet logic and per-jet
//! pulse-width modulators, and the oscillation each RCS loop settles into. `--domain z` runs
//! the sampled-data loop exactly as `analyze --domain z` models it.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::ValueEnum;
use disperse_engine::control::Config;
use disperse_engine::plant::PlantOptions;
use disperse_engine::simulate::{self as sim, Scenario, SimOptions, SimResult};
use disperse_reports::timeseries::{time_history_svg, write_parquet, Curve};
use serde_json::json;

use crate::zdomain::DomainArgs;

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ScenarioName {
    /// 1° α step, 40° roll step about the velocity vector, 50 ft/s smoothed gust pulse.
    Manoeuvre,
    /// A small initial rate perturbation, no command: the loops settle into their cycles.
    LimitCycle,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ConfigName {
    /// Surfaces only (RCS loops open).
    #[value(name = "aero_only")]
    AeroOnly,
    /// RCS only (surface loops open).
    #[value(name = "rcs_only")]
    RcsOnly,
    /// Both closed.
    Blended,
}

#[derive(clap::Args)]
pub struct SimulateArgs {
    /// A vehicle file, or builtin:NAME.
    #[arg(long, default_value = "builtin:shuttle-entry")]
    pub vehicle: String,
    /// Which loops are closed.
    #[arg(long, value_enum, default_value = "blended")]
    pub config: ConfigName,
    #[arg(long, value_enum, default_value = "manoeuvre")]
    pub scenario: ScenarioName,
    /// Simulated time (s); default 60 for the manoeuvre, 200 for the limit cycle.
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Integration step (s); must divide the PWM period.
    #[arg(long, default_value_t = 0.001)]
    pub dt_s: f64,
    /// With --domain s: sample the controller every SAMPLE_S seconds (its own exact
    /// discretisation, outputs held; Padé sensor delays, no computational delay); continuous
    /// if absent. For the z analysis's sampled-data loop use --domain z instead.
    #[arg(long)]
    pub sample_s: Option<f64>,
    /// --domain z: the z analysis's sampled-data loop (Tustin controller every T, demands
    /// reaching the plant τ_c later, estimates delayed, no sensor transport delays); the step
    /// must divide T and τ_c mod T.
    #[command(flatten)]
    pub domain: DomainArgs,
    /// Logging interval (s), a multiple of the step.
    #[arg(long, default_value_t = 0.01)]
    pub log_dt_s: f64,
    /// Rigid body only (no flex, actuators or sensor dynamics; no flex filters).
    #[arg(long)]
    pub rigid: bool,
    /// Measure oscillations from this time on (default: the last 40 % of the run).
    #[arg(long)]
    pub measure_from_s: Option<f64>,
    /// Initial value of a plant state, NAME=VALUE in the state's units (rad, rad/s, ft/s,
    /// ft); repeatable; replaces the scenario's initial conditions.
    #[arg(long = "init", value_name = "NAME=VALUE")]
    pub init: Vec<String>,
    /// Write the time history (history.parquet), SVG plots and summary.json into DIR.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Roll and α tracking of the manoeuvre.
fn tracking(
    r: &SimResult,
    signal: &str,
    command: &str,
    band_fraction: f64,
) -> Option<serde_json::Value> {
    let h = &r.history;
    let (t, y, c) = (h.time(), h.column(signal)?, h.column(command)?);
    let target = *c.last()?;
    if target == 0.0 {
        return None;
    }
    let t_cmd = t
        .iter()
        .zip(c)
        .find(|(_, v)| **v != 0.0)
        .map(|(s, _)| *s)
        .unwrap_or(0.0);
    let settle = sim::settling_time(t, y, target, band_fraction * target.abs());
    let peak = y
        .iter()
        .map(|v| v * target.signum())
        .fold(f64::NEG_INFINITY, f64::max);
    Some(json!({
        "signal": signal,
        "command": target,
        "band": band_fraction * target.abs(),
        "settling_time_s": settle.map(|s| s - t_cmd),
        "final_value": y.last(),
        "final_error": y.last().map(|v| v - target),
        "overshoot_fraction": peak / target.abs() - 1.0,
    }))
}

fn summary(
    args: &SimulateArgs,
    v: &disperse_engine::vehicle::Vehicle,
    scenario: &Scenario,
    opts: &SimOptions,
    r: &SimResult,
) -> serde_json::Value {
    let osc: Vec<_> = r
        .oscillations
        .iter()
        .map(|l| {
            let o = &l.oscillation;
            json!({
                "loop": l.lp.name(),
                "sustained": o.sustained,
                "amplitude": o.amplitude,
                "fundamental_amplitude": o.fundamental_amplitude,
                "bias": o.bias,
                "freq_rad_s": o.freq_rad_s,
                "period_s": o.period_s,
                "cycles": o.cycles,
                "growth_ratio": o.growth_ratio,
                "period_spread": o.period_spread,
            })
        })
        .collect();
    let mut manoeuvre = serde_json::Value::Null;
    if args.scenario == ScenarioName::Manoeuvre {
        manoeuvre = json!({
            "roll": tracking(r, "mu_deg", "mu_cmd_deg", 0.05),
            "roll_controller": tracking(r, "mu_ctrl_deg", "mu_cmd_deg", 0.05),
            "alpha": tracking(r, "alpha_deg", "alpha_cmd_deg", 0.05),
        });
    }
    json!({
        "vehicle": v.name,
        "model": if args.rigid { "rigid" } else { "full" },
        "config": opts.config.name(),
        "scenario": scenario.name,
        "duration_s": opts.duration_s,
        "dt_s": opts.dt_s,
        "sample_s": opts.sample_s,
        "domain": if opts.sampled.is_some() { "z" } else { "s" },
        "sampled": opts.sampled.as_ref().map(|z| {
            let (d, f) = z.input_delay_split();
            json!({
                "sample_period_s": z.sample_period_s,
                "input_delay_s": z.input_delay_s,
                "input_delay_whole_samples": d,
                "input_delay_fraction_s": f,
                "estimate_delay_samples": z.estimate_delay_samples,
                "modulators": if opts.tied_modulators { "sampling" } else { "own" },
                "controller": "Tustin, flex filters pre-warped at the notch, as analyze --domain z",
                "plant_delays": "sensor transport delays replaced by the computational delay and the estimate delays",
            })
        }),
        "measure_from_s": opts.measure_from_s,
        "states": r.states,
        "steps": r.steps,
        "integrator": "exact zero-order-hold discretisation (matrix exponential) of the linear part; jet throttles averaged over each step",
        "activation_threshold": v.rcs.activation_threshold,
        "pwm_period_s": v.rcs.pwm_period_s,
        "oscillations": osc,
        "rcs_activity": {
            "last_firing_s": r.rcs.last_firing_s,
            "jet_seconds": r.rcs.jet_seconds,
            "impulse_lbf_s": r.rcs.impulse_lbf_s,
            "firing_periods": r.rcs.firing_periods,
            "jet_seconds_measured": r.rcs.jet_seconds_measured,
        },
        "manoeuvre": manoeuvre,
    })
}

/// The plots: one SVG per group of related signals.
const PLOTS: &[(&str, &str, &[&str])] = &[
    (
        "angles",
        "deg",
        &["alpha_deg", "alpha_cmd_deg", "beta_deg", "theta_deg"],
    ),
    (
        "roll",
        "deg",
        &["mu_deg", "mu_ctrl_deg", "mu_cmd_deg", "phi_deg"],
    ),
    ("body_rates", "deg/s", &["p_deg_s", "q_deg_s", "r_deg_s"]),
    (
        "stability_rates",
        "deg/s",
        &["p_stab_deg_s", "r_stab_deg_s"],
    ),
    (
        "rcs_demands",
        "rad/s^2 (ft/s^2 for nz)",
        &[
            "demand_roll_rcs",
            "demand_pitch_rcs",
            "demand_yaw_rcs",
            "rcs_demand_norm",
        ],
    ),
    (
        "aero_demands",
        "rad/s^2",
        &["demand_roll_aero", "demand_pitch_aero", "demand_yaw_aero"],
    ),
    (
        "jets",
        "jets on (mean over log interval)",
        &["jets_rear", "jets_front", "jets_total"],
    ),
    ("nz", "g", &["nz_g"]),
    ("phugoid", "ft/s, ft/100", &["v_ft_s", "h_ft_100"]),
    ("gust", "ft/s", &["gust_ft_s"]),
];

fn write_outputs(dir: &Path, r: &SimResult, summary: &serde_json::Value) -> Result<Vec<String>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let h = &r.history;
    let path = dir.join("history.parquet");
    write_parquet(
        &path,
        &h.names,
        &h.columns,
        &[
            (
                "disperse.note".into(),
                "closed-loop time history; every signal is a perturbation from the trim point; angles in deg, rates in deg/s, demands in the jet logic's units (rad/s^2, ft/s^2 for nz)".into(),
            ),
            ("disperse.summary".into(), summary.to_string()),
        ],
    )
    .with_context(|| format!("cannot write {}", path.display()))?;
    let mut files = vec!["history.parquet".to_string()];
    let t = h.time();
    let h_scaled: Vec<f64> = h
        .column("h_ft")
        .map(|c| c.iter().map(|v| v / 100.0).collect())
        .unwrap_or_default();
    let mut surf_names: Vec<&str> = h
        .names
        .iter()
        .filter(|n| n.starts_with("delta_") && !n.starts_with("delta_cmd_"))
        .map(|s| s.as_str())
        .collect();
    let mut plots: Vec<(String, String, Vec<&str>)> = PLOTS
        .iter()
        .map(|(n, y, c)| (n.to_string(), y.to_string(), c.to_vec()))
        .collect();
    plots.push((
        "surfaces".into(),
        "deg".into(),
        std::mem::take(&mut surf_names),
    ));
    for (name, ylabel, cols) in &plots {
        let curves: Vec<Curve> = cols
            .iter()
            .filter_map(|c| {
                if *c == "h_ft_100" {
                    Some(Curve {
                        label: "h_ft / 100",
                        values: &h_scaled,
                    })
                } else {
                    h.column(c).map(|values| Curve { label: c, values })
                }
            })
            .collect();
        if curves.is_empty() {
            continue;
        }
        let title = format!(
            "{} — {} ({})",
            name.replace('_', " "),
            summary["scenario"].as_str().unwrap_or(""),
            summary["config"].as_str().unwrap_or("")
        );
        let svg = time_history_svg(&title, ylabel, t, &curves);
        let file = format!("{name}.svg");
        std::fs::write(dir.join(&file), svg)
            .with_context(|| format!("cannot write {}", dir.join(&file).display()))?;
        files.push(file);
    }
    let sp = dir.join("summary.json");
    std::fs::write(&sp, serde_json::to_string_pretty(summary)?)
        .with_context(|| format!("cannot write {}", sp.display()))?;
    files.push("summary.json".into());
    Ok(files)
}

pub fn run(args: &SimulateArgs) -> Result<()> {
    args.domain.check()?;
    if args.domain.domain == crate::zdomain::Domain::Z && args.sample_s.is_some() {
        return Err(super::flag_error(
            "--sample-s",
            "applies to --domain s only (--domain z samples at --sample-period-s)".into(),
        ));
    }
    let v = super::load_vehicle(&args.vehicle)?;
    let sampled = args.domain.sampled(&v)?;
    let tied = sampled.is_some()
        && args
            .domain
            .modulators
            .unwrap_or(crate::zdomain::Modulators::Sampling)
            == crate::zdomain::Modulators::Sampling;
    let design = disperse_engine::control::design(&v)
        .map_err(|e| anyhow::anyhow!("{}: controller design failed: {e}", args.vehicle))?;
    let config = match args.config {
        ConfigName::AeroOnly => Config::AeroOnly,
        ConfigName::RcsOnly => Config::RcsOnly,
        ConfigName::Blended => Config::Blended,
    };
    let mut scenario = match args.scenario {
        ScenarioName::Manoeuvre => Scenario::manoeuvre(),
        ScenarioName::LimitCycle => Scenario::limit_cycle(),
    };
    if !args.init.is_empty() {
        scenario.initial.clear();
        for s in &args.init {
            let (k, val) = s.split_once('=').ok_or_else(|| {
                super::flag_error("--init", format!("`{s}`: expected NAME=VALUE"))
            })?;
            let x: f64 = val.parse().map_err(|_| {
                super::flag_error("--init", format!("`{s}`: `{val}` is not a number"))
            })?;
            scenario.initial.push((k.to_string(), x));
        }
    }
    let duration = args.duration_s.unwrap_or(match args.scenario {
        ScenarioName::Manoeuvre => 60.0,
        ScenarioName::LimitCycle => 200.0,
    });
    let mut opts = SimOptions::new(&v, config, duration);
    opts.dt_s = args.dt_s;
    opts.sample_s = args.sample_s;
    opts.sampled = sampled;
    opts.tied_modulators = tied;
    opts.log_dt_s = args.log_dt_s;
    if let Some(m) = args.measure_from_s {
        opts.measure_from_s = m;
    }
    if args.rigid {
        opts.plant = PlantOptions::rigid(v.options.rate_axes, v.options.turn_coordination);
        opts.flex_filters = false;
    }
    let r = sim::simulate(&v, &design, &scenario, &opts).map_err(|e| match e {
        sim::SimError::Invalid(m) => super::flag_error("simulate", m),
        e => anyhow::anyhow!("{}: {e}", args.vehicle),
    })?;
    let mut s = summary(args, &v, &scenario, &opts, &r);
    if let Some(dir) = &args.out {
        let files = write_outputs(dir, &r, &s)?;
        s["files"] = json!(files);
        eprintln!("wrote {} files to {}", files.len(), dir.display());
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
        return Ok(());
    }
    println!(
        "{}: {} {} ({} model, {} states, {} steps of {} s, controller {})",
        args.vehicle,
        scenario.name,
        config.name(),
        s["model"].as_str().unwrap_or(""),
        r.states,
        r.steps,
        opts.dt_s,
        match (&opts.sampled, opts.sample_s) {
            (Some(z), _) => format!(
                "sampled-data (z): T = {} s, computational delay {} s, {} extra samples on the estimates, jet modulators {}",
                z.sample_period_s,
                z.input_delay_s,
                z.estimate_delay_samples,
                if opts.tied_modulators { "tied to the sampling" } else { "at their own period" }
            ),
            (None, Some(t)) => format!("sampled every {t} s"),
            (None, None) => "continuous".to_string(),
        }
    );
    println!(
        "\noscillation of the RCS demands from t = {} s (amplitude: mean half peak-to-peak, the DF's a)",
        opts.measure_from_s
    );
    println!(
        "  {:<10} {:>9} {:>11} {:>11} {:>11} {:>10} {:>7} {:>7}",
        "loop", "sustained", "amplitude", "fundamental", "bias", "freq", "cycles", "growth"
    );
    for l in &r.oscillations {
        let o = &l.oscillation;
        println!(
            "  {:<10} {:>9} {:>11.5} {:>11.5} {:>11.5} {:>10} {:>7} {:>7.3}",
            l.lp.name(),
            o.sustained,
            o.amplitude,
            o.fundamental_amplitude,
            o.bias,
            o.freq_rad_s.map_or("-".into(), |w| format!("{w:.4}")),
            o.cycles,
            o.growth_ratio
        );
    }
    println!(
        "\nRCS: {:.3} jet·s ({:.0} lbf·s) in {} PWM periods; last pulse ends at {}",
        r.rcs.jet_seconds,
        r.rcs.impulse_lbf_s,
        r.rcs.firing_periods,
        r.rcs
            .last_firing_s
            .map_or("-".into(), |t| format!("{t:.2} s"))
    );
    if !s["manoeuvre"].is_null() {
        for k in ["roll", "alpha"] {
            let m = &s["manoeuvre"][k];
            if m.is_null() {
                continue;
            }
            println!(
                "{k}: command {:.3} deg, settles within 5 % at {} s, final error {:.4} deg, overshoot {:.1} %",
                m["command"].as_f64().unwrap_or(f64::NAN),
                m["settling_time_s"]
                    .as_f64()
                    .map_or("-".into(), |t| format!("{t:.2}")),
                m["final_error"].as_f64().unwrap_or(f64::NAN),
                100.0 * m["overshoot_fraction"].as_f64().unwrap_or(f64::NAN)
            );
        }
    }
    Ok(())
}
