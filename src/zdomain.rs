//! `--domain s|z` on `analyze` and `export`: the sampled-data (z-domain) model of the
//! source's Section 3 (see `disperse_engine::zdomain`).

use anyhow::{bail, Result};
use clap::ValueEnum;
use disperse_engine::analysis::AnalysisOptions;
use disperse_engine::margins::CrossoverKind;
use disperse_engine::plant::PlantOptions;
use disperse_engine::zdomain::{
    analyze_case_z_with_df, s_equivalent, DiscreteCaseModel, SampledOptions,
};
use serde_json::json;

use disperse_engine::vehicle::Vehicle;

use crate::{flag_error, fmt_opt, opt, AnalyzeArgs, ExportArgs, Format, What};

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Domain {
    /// Continuous time: L(jω), eigenvalues in s.
    S,
    /// Sampled data: ZOH plant with computational delay, Tustin controller, L(e^{jωT}).
    Z,
}

/// The options of the z-domain model (each only with `--domain z`).
#[derive(clap::Args, Clone)]
pub struct DomainArgs {
    /// Continuous (s) or sampled-data (z) analysis.
    #[arg(long, value_enum, default_value = "s")]
    pub domain: Domain,
    /// With --domain z: the sampling period T in seconds, 0 < T <= 1 [default: 0.04].
    #[arg(long)]
    pub sample_period_s: Option<f64>,
    /// With --domain z: the computational delay at the plant inputs in seconds, 0 to 50·T
    /// (whole samples become z^-1, the fraction is exact) [default: 0.02].
    #[arg(long)]
    pub input_delay_s: Option<f64>,
    /// With --domain z: extra z^-1 on the alpha, beta, phi, theta estimates, 0 to 50 [default: 1].
    #[arg(long)]
    pub estimate_delay_samples: Option<usize>,
    /// With --domain z: the jet modulators' timing for the limit-cycle check — `sampling`
    /// (period T, each pulse starting when its sample's demand arrives) or `own` (the
    /// vehicle's PWM period, free-running) [default: sampling].
    #[arg(long, value_enum)]
    pub modulators: Option<Modulators>,
}

/// How the RCS jet modulators are timed against the control sampling.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum, Debug)]
pub enum Modulators {
    /// Period T, tied to the samples: N(a) of the period-averaged jet logic.
    Sampling,
    /// The vehicle's own PWM period: N(a, ω) of the modulators.
    Own,
}

impl Modulators {
    pub fn name(self) -> &'static str {
        match self {
            Modulators::Sampling => "sampling",
            Modulators::Own => "own",
        }
    }
}

/// The describing-function tables of the RCS axes for a z-domain analysis.
pub fn z_describing(
    v: &disperse_engine::vehicle::Vehicle,
    z: &SampledOptions,
    modulators: Modulators,
) -> Result<disperse_engine::limitcycle::RcsDescribing> {
    use disperse_engine::limitcycle::{rcs_describing, rcs_describing_sampled};
    let mix = disperse_engine::plant::mixing(v).map_err(|e| anyhow::anyhow!("{e}"))?;
    let grid = Default::default();
    let d = match modulators {
        Modulators::Sampling => rcs_describing_sampled(
            &mix,
            &v.rcs,
            z.sample_period_s,
            0.95 * z.nyquist_rad_s(),
            &grid,
        ),
        Modulators::Own => rcs_describing(&mix, &v.rcs, &grid),
    };
    d.map_err(|e| anyhow::anyhow!("describing functions: {e}"))
}

impl DomainArgs {
    /// The sampled options of `v` for --domain z (the vehicle's `[sampling]`, then the flags);
    /// `None` for --domain s, where a z option is an error.
    pub fn sampled(&self, v: &Vehicle) -> Result<Option<SampledOptions>> {
        self.check()?;
        if self.domain == Domain::S {
            return Ok(None);
        }
        let d = SampledOptions::from_vehicle(v);
        let o = SampledOptions {
            sample_period_s: self.sample_period_s.unwrap_or(d.sample_period_s),
            input_delay_s: self.input_delay_s.unwrap_or(d.input_delay_s),
            estimate_delay_samples: self
                .estimate_delay_samples
                .unwrap_or(d.estimate_delay_samples),
        };
        if let Err(e) = o.validate() {
            return Err(match &e {
                disperse_engine::zdomain::ZError::Option { option, message } => {
                    flag_error(&format!("--{}", option.replace('_', "-")), message.clone())
                }
                _ => flag_error("--domain", e.to_string()),
            });
        }
        Ok(Some(o))
    }

    /// A z option given with --domain s is an error.
    pub fn check(&self) -> Result<()> {
        if self.domain == Domain::S {
            for (set, flag) in [
                (self.sample_period_s.is_some(), "--sample-period-s"),
                (self.input_delay_s.is_some(), "--input-delay-s"),
                (
                    self.estimate_delay_samples.is_some(),
                    "--estimate-delay-samples",
                ),
                (self.modulators.is_some(), "--modulators"),
            ] {
                if set {
                    return Err(flag_error(flag, "applies to --domain z only".into()));
                }
            }
        }
        Ok(())
    }
}

fn crossovers_json(m: &disperse_engine::margins::LoopMargins) -> serde_json::Value {
    m.crossovers
        .iter()
        .map(|c| {
            json!({
                "kind": match c.kind { CrossoverKind::Gain => "gain", CrossoverKind::Phase => "phase" },
                "freq_rad_s": c.freq_rad_s, "margin": c.margin,
            })
        })
        .collect::<Vec<_>>()
        .into()
}

/// `analyze --domain z`.
pub fn analyze(args: &AnalyzeArgs, v: &Vehicle, z: &SampledOptions) -> Result<()> {
    if args.plots.is_some() {
        bail!("--plots is available with --domain s only");
    }
    if matches!(args.delays, crate::Delays::Pade) {
        bail!("--delays pade applies to --domain s: the z-domain model carries its delays exactly as samples");
    }
    let design = disperse_engine::control::design(v)
        .map_err(|e| anyhow::anyhow!("{}: controller design failed: {e}", args.vehicle))?;
    let mut opts = AnalysisOptions {
        per_decade: args.per_decade,
        ..AnalysisOptions::default()
    };
    if args.rigid {
        opts.plant = Some(PlantOptions::rigid(
            v.options.rate_axes,
            v.options.turn_coordination,
        ));
        opts.flex_filters = false;
    }
    let modulators = args.z.modulators.unwrap_or(Modulators::Sampling);
    let df = if args.no_df {
        None
    } else {
        Some(z_describing(v, z, modulators).map_err(|e| anyhow::anyhow!("{}: {e}", args.vehicle))?)
    };
    let a = analyze_case_z_with_df(v, &design, &opts, z, df.as_ref())
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.vehicle))?;
    let cycle_rows = crate::limit_cycle_rows(&a.limit_cycles);
    let t = z.sample_period_s;
    if args.json {
        let out = json!({
            "vehicle": v.name,
            "domain": "z",
            "dt_s": t,
            "input_delay_s": z.input_delay_s,
            "estimate_delay_samples": z.estimate_delay_samples,
            "nyquist_rad_s": z.nyquist_rad_s(),
            "model": if args.rigid { "rigid" } else { "full" },
            "states": a.states,
            "frequency_points": a.frequency_points,
            "eigen": a.eigen.iter().map(|e| json!({
                "config": e.config.name(), "stable": e.stable,
                "spectral_radius": e.spectral_radius, "max_real": e.max_real_equiv,
                "min_zeta": e.min_zeta, "min_zeta_wn_rad_s": e.min_zeta_wn_rad_s,
                "neutral_states": e.neutral_states,
                "neutral_eigenvalues_z": e.neutral_eigenvalues.iter().map(|z| [z.re, z.im]).collect::<Vec<_>>(),
                "eigenvalues_z": e.eigenvalues.iter().map(|z| [z.re, z.im]).collect::<Vec<_>>(),
                "eigenvalues_s_equivalent": e.eigenvalues.iter().map(|z| { let s = s_equivalent(*z, t); [s.re, s.im] }).collect::<Vec<_>>(),
            })).collect::<Vec<_>>(),
            "margins": a.loops.iter().map(|l| { let m = &l.margins; json!({
                "config": l.config.name(), "loop": l.lp.name(),
                "gm_low_db": opt(m.gm_low_db), "gm_low_freq_rad_s": opt(m.gm_low_freq_rad_s),
                "gm_high_db": opt(m.gm_high_db), "gm_high_freq_rad_s": opt(m.gm_high_freq_rad_s),
                "pm_deg": opt(m.pm_deg), "pm_freq_rad_s": opt(m.pm_freq_rad_s),
                "dm_s": opt(m.dm_s), "dm_samples": opt(a.delay_margin_samples(m)),
                "flex_gm_db": opt(m.flex_gm_db), "flex_peak_freq_rad_s": opt(m.flex_peak_freq_rad_s),
                "crossovers": crossovers_json(m),
            })}).collect::<Vec<_>>(),
            "modulators": df.as_ref().map(|_| modulators.name()),
            "limit_cycles": cycle_rows,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "{}: {} in z: T = {} s (Nyquist {:.4} rad/s), computational delay {} s, {} extra z^-1 on the estimates ({} closed-loop states)",
        args.vehicle,
        if args.rigid { "rigid body" } else { "full model" },
        t,
        z.nyquist_rad_s(),
        z.input_delay_s,
        z.estimate_delay_samples,
        a.states
    );
    println!("\nclosed-loop eigenvalues (z; damping from the equivalent s = ln(z)/T)");
    println!(
        "  {:<10} {:>7} {:>10} {:>12} {:>10} {:>12}",
        "config", "stable", "max_|z|", "max_real_s", "min_zeta", "at_wn_rad_s"
    );
    for e in &a.eigen {
        println!(
            "  {:<10} {:>7} {:>10.6} {:>12.5} {:>10.4} {:>12.4}",
            e.config.name(),
            e.stable,
            e.spectral_radius,
            e.max_real_equiv,
            e.min_zeta,
            e.min_zeta_wn_rad_s
        );
    }
    println!("\nloop-at-a-time margins from L(e^jwT) up to Nyquist (other loops of the configuration closed; '-' = none)");
    println!(
        "  {:<10} {:<11} {:>9} {:>9} {:>9} {:>9} {:>8} {:>9} {:>9} {:>9} {:>9}",
        "config",
        "loop",
        "gm_low",
        "at",
        "gm_high",
        "at",
        "pm_deg",
        "at",
        "dm_s",
        "dm_samp",
        "flex_gm"
    );
    for l in &a.loops {
        let m = &l.margins;
        println!(
            "  {:<10} {:<11} {:>9} {:>9} {:>9} {:>9} {:>8} {:>9} {:>9} {:>9} {:>9}",
            l.config.name(),
            l.lp.name(),
            fmt_opt(m.gm_low_db, 2),
            fmt_opt(m.gm_low_freq_rad_s, 4),
            fmt_opt(m.gm_high_db, 2),
            fmt_opt(m.gm_high_freq_rad_s, 4),
            fmt_opt(m.pm_deg, 1),
            fmt_opt(m.pm_freq_rad_s, 4),
            fmt_opt(m.dm_s, 3),
            fmt_opt(a.delay_margin_samples(m), 2),
            fmt_opt(m.flex_gm_db, 2),
        );
    }
    if df.is_some() {
        println!(
            "\n(limit cycles on L(e^jwT) below 0.95 x Nyquist; jet modulators {})",
            match modulators {
                Modulators::Sampling =>
                    "tied to the sampling: N(a) of the period-averaged jet logic",
                Modulators::Own => "at their own PWM period: N(a, w)",
            }
        );
    }
    crate::print_limit_cycles(&cycle_rows);
    Ok(())
}

fn mat(m: &faer::Mat<f64>) -> serde_json::Value {
    crate::mat_rows(m)
}

/// `export --domain z`: the sampled plant (seven demands → the controller's eight inputs) or
/// one broken loop, with `dt_s`, and the continuous parts it was made from.
pub fn export(args: &ExportArgs, v: &Vehicle, z: &SampledOptions) -> Result<()> {
    use disperse_engine::control::{Config, LoopId};
    if matches!(args.delays, crate::Delays::Exact) {
        bail!("--delays exact applies to --domain s: the z-domain model carries its delays as samples");
    }
    if args.z.modulators.is_some() {
        return Err(flag_error(
            "--modulators",
            "applies to the limit-cycle check (analyze, simulate), not to export".into(),
        ));
    }

    let design = disperse_engine::control::design(v)
        .map_err(|e| anyhow::anyhow!("{}: controller design failed: {e}", args.vehicle))?;
    let rigid = args.rigid || matches!(args.what, What::Rigid);
    let mut opts = AnalysisOptions::default();
    if rigid {
        opts.plant = Some(PlantOptions::rigid(
            v.options.rate_axes,
            v.options.turn_coordination,
        ));
        opts.flex_filters = false;
    }
    let model = DiscreteCaseModel::new(v, &design, &opts, z)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.vehicle))?;
    let pc = &model.plant_continuous;
    let kc = &model.controller_continuous;
    let mut extra = json!({
        "vehicle": v.name, "time_domain": "discrete", "dt_s": z.sample_period_s,
        "input_delay_s": z.input_delay_s, "estimate_delay_samples": z.estimate_delay_samples,
        "model": if rigid { "rigid" } else { "full" },
        "continuous_plant": {
            "a": mat(&pc.a), "b": mat(&pc.b), "c": mat(&pc.c), "d": mat(&pc.d),
            "inputs": pc.inputs.as_slice(), "outputs": pc.outputs.as_slice(),
            "estimated_rows": model.estimated_rows,
            "note": "the seven demands to the controller's inputs, no transport delays: the z model applies the computational delay and the estimate z^-1 instead",
        },
        "continuous_controller": {
            "a": mat(&kc.a), "b": mat(&kc.b), "c": mat(&kc.c), "d": mat(&kc.d),
            "states": kc.states.as_slice(),
            "tustin_steps_s": model.controller_steps_s,
            "prewarp_rad_s": design.filter.notch_rad_s,
        },
    });
    let ss = match args.what {
        What::Plant | What::Rigid => model.plant.ss.clone(),
        What::Loop => {
            let cfg_name = args.config.as_deref().ok_or_else(|| {
                flag_error(
                    "--config",
                    "--what loop needs --config (aero_only, rcs_only, blended)".into(),
                )
            })?;
            let cfg = Config::from_name(cfg_name).ok_or_else(|| {
                flag_error("--config", format!("unknown configuration `{cfg_name}`; expected aero_only, rcs_only or blended"))
            })?;
            let loop_name = args
                .loop_name
                .as_deref()
                .ok_or_else(|| flag_error("--loop", "--what loop needs --loop".into()))?;
            let lp = LoopId::from_name(loop_name)
                .filter(|l| cfg.loops().contains(l))
                .ok_or_else(|| {
                    flag_error(
                        "--loop",
                        format!(
                            "`{loop_name}` is not a loop of {cfg_name}; its loops are {}",
                            cfg.loops()
                                .iter()
                                .map(|l| l.name())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    )
                })?;
            let others: Vec<LoopId> = cfg.loops().into_iter().filter(|&l| l != lp).collect();
            if let Some(o) = extra.as_object_mut() {
                o.insert("config".into(), json!(cfg.name()));
                o.insert("loop".into(), json!(lp.name()));
                o.insert(
                    "closed_loops".into(),
                    json!(others.iter().map(|l| l.name()).collect::<Vec<_>>()),
                );
                o.insert("convention".into(), json!("L(z) from the demand injected at the break point to minus the demand the controller computes; x[k+1] = A x[k] + B u[k], y[k] = C x[k] + D u[k] every dt_s; the loop closes with negative feedback through L (1 + L = 0)"));
            }
            model.open_loop(&others, lp).ss
        }
    };
    let file = std::fs::File::create(&args.out)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", args.out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    match args.format {
        Format::Json => serde_json::to_writer(
            &mut w,
            &disperse_reports::export::state_space_json(&ss, extra),
        )?,
        Format::Npz => disperse_reports::export::write_npz(
            &ss,
            &[
                ("dt_s", z.sample_period_s),
                ("input_delay_s", z.input_delay_s),
                ("estimate_delay_samples", z.estimate_delay_samples as f64),
            ],
            &mut w,
        )?,
    }
    use std::io::Write;
    w.flush()
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", args.out.display()))?;
    eprintln!(
        "wrote {} (discrete, dt {} s: {} states, {} inputs, {} outputs)",
        args.out.display(),
        z.sample_period_s,
        ss.nx(),
        ss.nu(),
        ss.ny()
    );
    Ok(())
}
