//! `disperse`: robustness analysis of flight control systems. A thin CLI over the workspace
//! crates: argument parsing, file I/O and printing live here, the physics in `disperse-engine`.
//!
//! Exit codes: 0 success, 1 a check failed (gates), 2 unusable input or an error, 130 a sweep
//! stopped by Ctrl-C or SIGTERM (resumable).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use disperse_engine::input::{InputError, Provenance};
use disperse_engine::modes::classify_poles;
use disperse_engine::plant::{build_plant, DelayModel, PlantOptions};
use disperse_engine::vehicle::{self, Vehicle};
use serde_json::json;

/// mimalloc (its v2 line) instead of glibc's malloc. A sweep allocates per case in two worker
/// threads and frees the records in the writer: with glibc's arenas the allocator took ~12 %
/// of a rigid sweep's CPU samples and peak RSS grew with the run (+11 % from 10³ to 10⁵
/// cases); with mimalloc ~4 %, and the peak stays flat (~47 MiB, held in its per-thread
/// segments). mimalloc's v3 line grew with the run as glibc did.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

mod bench;
mod gate;
mod query;
mod report;
mod simulate;
mod sweep;
mod zdomain;

#[derive(Parser)]
#[command(
    name = "disperse",
    version,
    about = "Robustness analysis of flight control systems: margins, eigenvalues and limit cycles over dispersion sweeps"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Inspect vehicle files.
    Vehicle {
        #[command(subcommand)]
        command: VehicleCommand,
    },
    /// Write a model for other tools (python-control, MATLAB, scipy) to check.
    Export(ExportArgs),
    /// Design the controller at the nominal point and analyse the closed loop: eigenvalues
    /// per configuration and loop-at-a-time margins of every loop.
    Analyze(AnalyzeArgs),
    /// Describing functions of built-in nonlinearities and, with a plant, the limit cycles
    /// they predict (negative feedback, 1 + G(jω)·N(a, ω) = 0).
    Df(DfArgs),
    /// Run a dispersion sweep (or resume one, or one shard of one) into a results directory
    /// of Parquet tables, and print the worst margins, predicted limit cycles and failures.
    Sweep(sweep::SweepArgs),
    /// Sweep throughput on this machine (cases/s, CPU use, Parquet share, peak RSS) against
    /// the single-threaded analysis of one case measured in the same run.
    Bench(bench::BenchArgs),
    /// Simulate the closed loop in time with the real RCS jet logic and pulse-width
    /// modulators, and measure the oscillation each RCS loop settles into.
    Simulate(simulate::SimulateArgs),
    /// Judge a results directory against margin thresholds (exit 0 pass, 1 fail, 2 unusable
    /// input), optionally against a baseline run; JUnit XML and Markdown for CI.
    Gate(gate::GateArgs),
    /// SQL over a results directory (tables cases, margins, crossovers, limit_cycles,
    /// eigenvalues), printed as a table, CSV or JSON. Needs a build with `--features query`.
    Query(query::QueryArgs),
    /// One self-contained HTML page summarising a results directory: tables, margin
    /// histograms, parameter heatmaps, eigenvalue maps, Nichols charts of the worst cases.
    Report(report::ReportArgs),
}

#[derive(clap::Args)]
struct DfArgs {
    /// relay:M=, deadzone-relay:M=,d=, hysteresis-relay:M=,h=, quantizer:q=,levels=,
    /// saturation:k=,limit=, or rcs:roll|pitch|yaw|nz (the vehicle's jet logic with PWM).
    #[arg(long)]
    nonlinearity: String,
    /// Input amplitudes a0:a1:n, log-spaced.
    #[arg(long, default_value = "0.1:10:21")]
    amplitudes: String,
    /// Frequencies (rad/s) at which a frequency-dependent N(a, ω) is printed, comma-separated.
    #[arg(long, default_value = "0.1,1,10")]
    freqs: String,
    /// A plant as a transfer function in s, e.g. "10/(s*(s+1)*(s+10))".
    #[arg(long)]
    plant: Option<String>,
    /// Vehicle for rcs:<axis>.
    #[arg(long, default_value = "builtin:shuttle-entry")]
    vehicle: String,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct AnalyzeArgs {
    /// A vehicle file, or builtin:NAME.
    #[arg(long, default_value = "builtin:shuttle-entry")]
    vehicle: String,
    /// Rigid body only (no flex, actuators or sensor dynamics; no flex filters).
    #[arg(long)]
    rigid: bool,
    /// Delay form for the margins.
    #[arg(long, value_enum, default_value = "exact")]
    delays: Delays,
    /// Print machine-readable JSON.
    #[arg(long)]
    json: bool,
    /// Write Bode, Nichols and Nyquist SVGs of every loop and configuration into this directory.
    #[arg(long)]
    plots: Option<PathBuf>,
    /// Skip the describing-function limit-cycle check of the RCS loops.
    #[arg(long)]
    no_df: bool,
    /// Analysis grid density (log points per decade of the base grid, before resonance
    /// clustering, the uniform spacing where the delays turn the phase fast and the refinement
    /// wherever a loop changes fast).
    #[arg(long, default_value_t = disperse_engine::analysis::AnalysisOptions::default().per_decade)]
    per_decade: usize,
    #[command(flatten)]
    z: zdomain::DomainArgs,
    /// Backend for the eigenvalues and frequency responses (auto, cpu, gpu, gpu-f32; see
    /// `disperse sweep --help`).
    #[arg(long, default_value = "auto")]
    backend: disperse_kernels::BackendChoice,
}

#[derive(Subcommand)]
enum VehicleCommand {
    /// Validate a vehicle file and summarise its plant and open-loop poles.
    Check {
        /// A vehicle file, or builtin:NAME (e.g. builtin:shuttle-entry).
        vehicle: String,
        /// Print the summary as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Print the text of a built-in vehicle file (to copy and edit).
    Show {
        /// builtin:NAME
        vehicle: String,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum What {
    /// The full plant (vehicle, actuators, sensors) with the vehicle file's options.
    Plant,
    /// The rigid body alone (no flex, actuators or sensor dynamics).
    Rigid,
    /// One broken loop (--config, --loop) of the closed-loop system, SISO, Padé delays.
    Loop,
}

#[derive(Clone, Copy, ValueEnum)]
enum Format {
    Json,
    Npz,
}

#[derive(Clone, Copy, ValueEnum)]
enum Delays {
    /// Padé states (the vehicle file's order): a finite-dimensional model.
    Pade,
    /// Exact e^{-sτ} on the outputs, listed in `output_delay_s`.
    Exact,
}

#[derive(clap::Args)]
struct ExportArgs {
    /// A vehicle file, or builtin:NAME.
    #[arg(long, default_value = "builtin:shuttle-entry")]
    vehicle: String,
    #[arg(long, value_enum, default_value = "plant")]
    what: What,
    #[arg(long, value_enum, default_value = "json")]
    format: Format,
    #[arg(long, value_enum, default_value = "pade")]
    delays: Delays,
    /// With --what loop: the configuration (aero_only, rcs_only, blended).
    #[arg(long)]
    config: Option<String>,
    /// With --what loop: the break point (roll_aero, pitch_aero, yaw_aero, roll_rcs, pitch_rcs, yaw_rcs, nz_rcs).
    #[arg(long = "loop")]
    loop_name: Option<String>,
    /// With --what loop: the rigid-body model (no flex, actuators, sensors, flex filters).
    #[arg(long)]
    rigid: bool,
    /// Output file.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    z: zdomain::DomainArgs,
}

/// The GPU backend `choice` resolves to (`None`: the CPU path). `auto` says on stderr which
/// it took; `gpu` without a usable adapter is an error (exit 2).
pub(crate) fn gpu_backend(
    choice: disperse_kernels::BackendChoice,
) -> Result<Option<std::sync::Arc<disperse_kernels::GpuBackend>>> {
    if choice == disperse_kernels::BackendChoice::Cpu {
        return Ok(None);
    }
    // Mesa's Vulkan drivers complain on stderr when a headless machine has no runtime
    // directory (they look for a display server); give them one.
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    let selected = disperse_kernels::select(choice, &mut |line| eprintln!("disperse: {line}"))?;
    Ok(match selected {
        disperse_kernels::Selected::Cpu => None,
        disperse_kernels::Selected::Gpu(g) => {
            if choice != disperse_kernels::BackendChoice::Auto {
                eprintln!("disperse: backend: gpu ({})", g.adapter().describe());
            }
            Some(std::sync::Arc::new(*g))
        }
    })
}

/// An input error already formatted with file, line and key: exit code 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct BadInput(InputError);

fn load_vehicle(spec: &str) -> Result<Vehicle> {
    Ok(load_vehicle_counted(spec)?.0)
}

/// The vehicle and how many of its values are annotated (from the source, assumed), from one
/// read and one parse of the file.
fn load_vehicle_counted(spec: &str) -> Result<(Vehicle, (usize, usize))> {
    let text = match spec.strip_prefix("builtin:") {
        Some(name) => std::borrow::Cow::Borrowed(vehicle::builtin_text(name).map_err(BadInput)?),
        None => std::borrow::Cow::Owned(
            std::fs::read_to_string(spec)
                .with_context(|| format!("cannot read vehicle file {spec}"))?,
        ),
    };
    let doc = disperse_engine::input::Doc::parse(spec, &text).map_err(BadInput)?;
    let v = vehicle::parse_vehicle_doc(&doc).map_err(BadInput)?;
    let p = doc.provenance();
    let assumed = p
        .iter()
        .filter(|(_, p)| matches!(p, Provenance::Assumed(_)))
        .count();
    Ok((v, (p.len() - assumed, assumed)))
}

fn vehicle_check(spec: &str, as_json: bool) -> Result<()> {
    let (v, prov) = load_vehicle_counted(spec)?;
    let opts = PlantOptions::from_vehicle(&v);
    let plant = build_plant(&v, &opts).map_err(|e| anyhow::anyhow!("{spec}: {e}"))?;
    let poles = classify_poles(&plant)
        .map_err(|e| anyhow::anyhow!("open-loop eigenvalues did not converge: {e:?}"))?;
    let ss = &plant.ss;
    let synthetic = v.flex.modes.iter().filter(|m| m.synthetic).count();
    let lay = &plant.layout;
    if as_json {
        let out = json!({
            "vehicle": v.name,
            "title": v.title,
            "states": ss.nx(),
            "state_groups": {
                "rigid": lay.rigid.len(), "flex": lay.flex.len(),
                "actuators": lay.actuators.len(), "sensors": lay.sensors.len(),
            },
            "inputs": ss.nu(),
            "outputs": ss.ny(),
            "flex_modes": v.flex.modes.len(),
            "synthetic_mode_shapes": synthetic,
            "values_from_source": prov.0,
            "values_assumed": prov.1,
            "poles": poles.iter().map(|p| json!({
                "kind": p.kind.name(), "re": p.pole.re, "im": p.pole.im,
                "wn_rad_s": p.wn_rad_s, "zeta": p.zeta,
            })).collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!("{spec}: {}", v.title);
    println!(
        "  states   {} (rigid {}, flex {} = {} modes of which {} with synthetic shapes, actuators {}, sensors {})",
        ss.nx(),
        lay.rigid.len(),
        lay.flex.len(),
        v.flex.modes.len(),
        synthetic,
        lay.actuators.len(),
        lay.sensors.len()
    );
    println!(
        "  inputs   {} ({} thruster throttles, {} surface commands, 1 gust)",
        ss.nu(),
        v.thrusters.len(),
        v.surfaces.len()
    );
    println!("  outputs  {}", ss.ny());
    println!(
        "  values   {} annotated from the source, {} assumed (see the file's `assumed` notes)",
        prov.0, prov.1
    );
    println!("open-loop poles:");
    let mut last = None;
    for p in &poles {
        let kind = p.kind.name();
        if p.kind == disperse_engine::modes::ModeKind::Flex
            || p.kind == disperse_engine::modes::ModeKind::Sensor
        {
            if last == Some(p.kind) {
                continue;
            }
            let group: Vec<_> = poles.iter().filter(|q| q.kind == p.kind).collect();
            let (lo, hi) = (
                group.first().unwrap().wn_rad_s,
                group.last().unwrap().wn_rad_s,
            );
            let zmin = group.iter().map(|q| q.zeta).fold(f64::INFINITY, f64::min);
            println!(
                "  {kind:<13} {:>3} poles, wn {lo:.4} .. {hi:.4} rad/s, least zeta {zmin:.4}",
                group.len()
            );
            last = Some(p.kind);
            continue;
        }
        last = Some(p.kind);
        let im = if p.pole.im > 0.0 {
            format!(" ± {:.6}j", p.pole.im)
        } else {
            String::new()
        };
        println!(
            "  {kind:<13} {:>12.6}{im:<16}  wn {:.5} rad/s  zeta {:.4}",
            p.pole.re, p.wn_rad_s, p.zeta
        );
    }
    Ok(())
}

fn export(args: &ExportArgs) -> Result<()> {
    args.z.check()?;
    let v = load_vehicle(&args.vehicle)?;
    if let Some(z) = args.z.sampled(&v)? {
        return zdomain::export(args, &v, &z);
    }
    let delays = match args.delays {
        Delays::Pade => DelayModel::Pade,
        Delays::Exact => DelayModel::Exact,
    };
    let (ss, extra) = match args.what {
        What::Plant | What::Rigid => {
            let mut opts = match args.what {
                What::Rigid => {
                    PlantOptions::rigid(v.options.rate_axes, v.options.turn_coordination)
                }
                _ => PlantOptions::from_vehicle(&v),
            };
            opts.delays = delays;
            let plant =
                build_plant(&v, &opts).map_err(|e| anyhow::anyhow!("{}: {e}", args.vehicle))?;
            let extra = json!({ "vehicle": v.name, "time_domain": "continuous", "mixing": {
                "ksmix": mat_rows(&plant.mixing.ksmix), "kjmix": mat_rows(&plant.mixing.kjmix),
                "surface_effect": mat_rows(&plant.mixing.surface_effect), "jet_effect": mat_rows(&plant.mixing.jet_effect),
            }});
            (plant.ss, extra)
        }
        What::Loop => {
            use disperse_engine::control::{Config, LoopId};
            let cfg_name = args
                .config
                .as_deref()
                .context("--what loop needs --config (aero_only, rcs_only, blended)")?;
            let cfg = Config::from_name(cfg_name).ok_or_else(|| BadInput(InputError {
                file: "--config".into(), line: 0, key: String::new(),
                message: format!("unknown configuration `{cfg_name}`; expected aero_only, rcs_only or blended"),
            }))?;
            let loop_name = args
                .loop_name
                .as_deref()
                .context("--what loop needs --loop")?;
            let lp = LoopId::from_name(loop_name)
                .filter(|l| cfg.loops().contains(l))
                .ok_or_else(|| {
                    BadInput(InputError {
                        file: "--loop".into(),
                        line: 0,
                        key: String::new(),
                        message: format!(
                            "`{loop_name}` is not a loop of {cfg_name}; its loops are {}",
                            cfg.loops()
                                .iter()
                                .map(|l| l.name())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    })
                })?;
            if delays == DelayModel::Exact {
                bail!("a broken loop is exported as one state-space system: use --delays pade");
            }
            let design = disperse_engine::control::design(&v)
                .map_err(|e| anyhow::anyhow!("{}: controller design failed: {e}", args.vehicle))?;
            let popts = if args.rigid {
                PlantOptions::rigid(v.options.rate_axes, v.options.turn_coordination)
            } else {
                PlantOptions::from_vehicle(&v)
            };
            let plant =
                build_plant(&v, &popts).map_err(|e| anyhow::anyhow!("{}: {e}", args.vehicle))?;
            let ctrl = disperse_engine::control::controller_ss(&design, !args.rigid);
            let others: Vec<LoopId> = cfg.loops().into_iter().filter(|&l| l != lp).collect();
            let ss = disperse_engine::control::open_loop_ss(&plant, &ctrl, &others, lp);
            let extra = json!({
                "vehicle": v.name, "time_domain": "continuous", "config": cfg.name(), "loop": lp.name(),
                "closed_loops": others.iter().map(|l| l.name()).collect::<Vec<_>>(),
                "convention": "L(s) from the demand injected at the break point to minus the demand the controller computes; the loop closes with negative feedback through L (1 + L = 0)",
            });
            (ss, extra)
        }
    };
    let file = std::fs::File::create(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    match args.format {
        Format::Json => serde_json::to_writer(
            &mut w,
            &disperse_reports::export::state_space_json(&ss, extra),
        )?,
        Format::Npz => disperse_reports::export::write_npz(&ss, &[], &mut w)?,
    }
    use std::io::Write;
    w.flush()
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    eprintln!(
        "wrote {} ({} states, {} inputs, {} outputs)",
        args.out.display(),
        ss.nx(),
        ss.nu(),
        ss.ny()
    );
    Ok(())
}

fn opt(x: Option<f64>) -> serde_json::Value {
    x.map_or(serde_json::Value::Null, |v| json!(v))
}

fn fmt_opt(x: Option<f64>, prec: usize) -> String {
    x.map_or("-".into(), |v| format!("{v:.prec$}"))
}

fn analyze(args: &AnalyzeArgs) -> Result<()> {
    use disperse_engine::analysis::AnalysisOptions;
    args.z.check()?;
    let v = load_vehicle(&args.vehicle)?;
    if let Some(z) = args.z.sampled(&v)? {
        return zdomain::analyze(args, &v, &z);
    }
    let design = disperse_engine::control::design(&v)
        .map_err(|e| anyhow::anyhow!("{}: controller design failed: {e}", args.vehicle))?;
    let mut opts = AnalysisOptions {
        per_decade: args.per_decade,
        keep_responses: args.plots.is_some(),
        ..AnalysisOptions::default()
    };
    opts.margin_delays = match args.delays {
        Delays::Pade => DelayModel::Pade,
        Delays::Exact => DelayModel::Exact,
    };
    if args.rigid {
        opts.plant = Some(PlantOptions::rigid(
            v.options.rate_axes,
            v.options.turn_coordination,
        ));
        opts.flex_filters = false;
    }
    let df = if args.no_df {
        None
    } else {
        let mix = disperse_engine::plant::mixing(&v)
            .map_err(|e| anyhow::anyhow!("{}: {e}", args.vehicle))?;
        Some(
            disperse_engine::limitcycle::rcs_describing(&mix, &v.rcs, &Default::default())
                .map_err(|e| anyhow::anyhow!("{}: describing functions: {e}", args.vehicle))?,
        )
    };
    let gpu = gpu_backend(args.backend)?;
    let modelled = disperse_engine::analysis::model_case(&v, &design, &opts)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.vehicle))?;
    // The closed-loop eigenvalues on the backend (with a GPU, there).
    let backend: &dyn disperse_kernels::Backend = match &gpu {
        Some(g) => &**g,
        None => &disperse_kernels::CpuBackend,
    };
    let eigenvalues = backend.eigenvalues(&modelled.core_matrices().collect::<Vec<_>>())?;
    let prepared = modelled
        .with_eigenvalues(eigenvalues)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.vehicle))?;
    // With a GPU: L(jω) at the grid and the DF scan's columns there, and the loci scan of
    // every RCS loop from those values.
    let (grid_values, scan_flags) = match gpu {
        Some(gpu) => {
            use disperse_kernels::Backend;
            let (plant, controller) = prepared.model.responses();
            let frequencies = prepared.response_frequencies(df.as_ref());
            let job = disperse_kernels::ResponseJob {
                plant,
                controller,
                grid: &frequencies,
                f64_from: prepared.grid.len(),
            };
            let values = gpu.loop_responses(&[job])?.pop();
            let flags = match (&df, &values) {
                (Some(df), Some(v)) => {
                    let loops = disperse_kernels::scan_loops(df, &v[prepared.grid.len()..]);
                    disperse_kernels::case_scan_flags(&*gpu, &[Some((df, &loops))])?
                        .pop()
                        .flatten()
                }
                _ => None,
            };
            (values, flags)
        }
        None => (None, None),
    };
    let a = prepared
        .finish_with_scan_flags(grid_values, df.as_ref(), scan_flags)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.vehicle))?;
    if let Some(dir) = &args.plots {
        write_plots(dir, &a, df.as_ref())?;
    }
    let cycle_rows = limit_cycle_rows(&a.limit_cycles);
    if args.json {
        let out = json!({
            "vehicle": v.name,
            "domain": "s",
            "model": if args.rigid { "rigid" } else { "full" },
            "states": a.states,
            "frequency_points": a.frequency_points,
            "eigen": a.eigen.iter().map(|e| json!({
                "config": e.config.name(), "stable": e.stable, "max_real": e.max_real,
                "min_zeta": e.min_zeta, "min_zeta_wn_rad_s": e.min_zeta_wn_rad_s,
                "neutral_states": e.neutral_states,
                "eigenvalues": e.eigenvalues.iter().map(|z| [z.re, z.im]).collect::<Vec<_>>(),
            })).collect::<Vec<_>>(),
            "margins": a.loops.iter().map(|l| { let m = &l.margins; json!({
                "config": l.config.name(), "loop": l.lp.name(),
                "gm_low_db": opt(m.gm_low_db), "gm_low_freq_rad_s": opt(m.gm_low_freq_rad_s),
                "gm_high_db": opt(m.gm_high_db), "gm_high_freq_rad_s": opt(m.gm_high_freq_rad_s),
                "pm_deg": opt(m.pm_deg), "pm_freq_rad_s": opt(m.pm_freq_rad_s), "dm_s": opt(m.dm_s),
                "flex_gm_db": opt(m.flex_gm_db), "flex_peak_freq_rad_s": opt(m.flex_peak_freq_rad_s),
                "crossovers": m.crossovers.iter().map(|c| json!({
                    "kind": match c.kind { disperse_engine::margins::CrossoverKind::Gain => "gain", disperse_engine::margins::CrossoverKind::Phase => "phase" },
                    "freq_rad_s": c.freq_rad_s, "margin": c.margin,
                })).collect::<Vec<_>>(),
            })}).collect::<Vec<_>>(),
            "limit_cycles": cycle_rows,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "{}: {} ({} closed-loop states)",
        args.vehicle,
        if args.rigid {
            "rigid body"
        } else {
            "full model"
        },
        a.states
    );
    println!("\nclosed-loop eigenvalues");
    println!(
        "  {:<10} {:>7} {:>12} {:>10} {:>12}",
        "config", "stable", "max_real", "min_zeta", "at_wn_rad_s"
    );
    for e in &a.eigen {
        println!(
            "  {:<10} {:>7} {:>12.5} {:>10.4} {:>12.4}",
            e.config.name(),
            e.stable,
            e.max_real,
            e.min_zeta,
            e.min_zeta_wn_rad_s
        );
    }
    println!("  states that cannot influence the loops (split off; `stable` also needs their eigenvalues at Re <= 0):");
    for e in a.eigen.iter().filter(|e| !e.neutral_states.is_empty()) {
        println!("    {:<10} {}", e.config.name(), e.neutral_states.join(" "));
    }
    println!("\nloop-at-a-time margins (other loops of the configuration closed; '-' = none)");
    println!(
        "  {:<10} {:<11} {:>9} {:>9} {:>9} {:>9} {:>8} {:>9} {:>9} {:>9}  crossovers (gain: PM deg, phase: GM dB)",
        "config", "loop", "gm_low", "at", "gm_high", "at", "pm_deg", "at", "dm_s", "flex_gm"
    );
    for l in &a.loops {
        let m = &l.margins;
        let xs: Vec<String> = m
            .crossovers
            .iter()
            .map(|c| match c.kind {
                disperse_engine::margins::CrossoverKind::Gain => {
                    format!("g@{:.4}:{:.1}", c.freq_rad_s, c.margin)
                }
                disperse_engine::margins::CrossoverKind::Phase => {
                    format!("p@{:.4}:{:.1}", c.freq_rad_s, c.margin)
                }
            })
            .collect();
        println!(
            "  {:<10} {:<11} {:>9} {:>9} {:>9} {:>9} {:>8} {:>9} {:>9} {:>9}  {}",
            l.config.name(),
            l.lp.name(),
            fmt_opt(m.gm_low_db, 2),
            fmt_opt(m.gm_low_freq_rad_s, 4),
            fmt_opt(m.gm_high_db, 2),
            fmt_opt(m.gm_high_freq_rad_s, 4),
            fmt_opt(m.pm_deg, 1),
            fmt_opt(m.pm_freq_rad_s, 4),
            fmt_opt(m.dm_s, 3),
            fmt_opt(m.flex_gm_db, 2),
            xs.join(" ")
        );
    }
    print_limit_cycles(&cycle_rows);
    Ok(())
}

/// The limit-cycle rows of `analyze --json` (and of the table it prints).
fn limit_cycle_rows(rows: &[disperse_engine::analysis::LimitCycleRow]) -> Vec<serde_json::Value> {
    rows.iter()
        .map(|r| {
            let c = r.result.cycles.iter().find(|c| c.stable_cycle).or(r.result.cycles.first());
            json!({
                "config": r.config.name(), "loop": r.lp.name(), "predicted": r.result.predicted,
                "amplitude": opt(c.map(|c| c.amplitude)),
                "amplitude_jets": opt(c.map(|c| c.amplitude * r.jet_levels_per_demand)),
                "freq_rad_s": opt(c.map(|c| c.freq_rad_s)),
                "stable_cycle": c.map(|c| c.stable_cycle),
                "df_gain_margin_db": opt(r.result.df_gain_margin_db),
                "df_phase_margin_deg": opt(r.result.df_phase_margin_deg),
                "cycles": r.result.cycles.iter().map(|c| json!({
                    "amplitude": c.amplitude, "freq_rad_s": c.freq_rad_s, "stable_cycle": c.stable_cycle,
                })).collect::<Vec<_>>(),
            })
        })
        .collect()
}

/// The limit-cycle table of `analyze`.
fn print_limit_cycles(cycle_rows: &[serde_json::Value]) {
    if cycle_rows.is_empty() {
        return;
    }
    println!("\ndescribing-function limit cycles of the RCS loops (jet logic + PWM; '-' = none, inf = no gain or rotation creates one)");
    println!(
        "  {:<10} {:<11} {:>9} {:>11} {:>10} {:>10} {:>7} {:>10} {:>11}",
        "config",
        "loop",
        "predicted",
        "amplitude",
        "amp_jets",
        "freq",
        "stable",
        "df_gm_db",
        "df_pm_deg"
    );
    for r in cycle_rows {
        let f = |k: &str, p: usize| fmt_opt(r[k].as_f64(), p);
        let inf = |k: &str, p: usize| {
            if r[k].is_null() && !r["predicted"].as_bool().unwrap_or(false) {
                "inf".to_string()
            } else {
                f(k, p)
            }
        };
        println!(
            "  {:<10} {:<11} {:>9} {:>11} {:>10} {:>10} {:>7} {:>10} {:>11}",
            r["config"].as_str().unwrap(),
            r["loop"].as_str().unwrap(),
            r["predicted"],
            f("amplitude", 5),
            f("amplitude_jets", 2),
            f("freq_rad_s", 4),
            r["stable_cycle"]
                .as_bool()
                .map_or("-".into(), |b| b.to_string()),
            inf("df_gain_margin_db", 2),
            inf("df_phase_margin_deg", 1)
        );
    }
}

/// Bode, Nichols and Nyquist SVGs per loop and configuration, with the margins marked and,
/// on the RCS loops, the −1/N(a, ω) locus of the jet logic at the loop's crossover frequency.
fn write_plots(
    dir: &std::path::Path,
    a: &disperse_engine::analysis::CaseAnalysis,
    df: Option<&disperse_engine::limitcycle::RcsDescribing>,
) -> Result<()> {
    use disperse_reports::plots::{bode_svg, nichols_svg, nyquist_svg, LoopPlotData, Marker};
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut n = 0;
    for l in &a.loops {
        let Some((w, resp)) = &l.response else {
            continue;
        };
        let m = &l.margins;
        let mut markers = Vec::new();
        if let (Some(pm), Some(wc)) = (m.pm_deg, m.pm_freq_rad_s) {
            markers.push(Marker {
                freq_rad_s: wc,
                label: format!("PM {pm:.1}° @ {wc:.3} rad/s"),
            });
        }
        if let (Some(gm), Some(wp)) = (m.gm_high_db, m.gm_high_freq_rad_s) {
            markers.push(Marker {
                freq_rad_s: wp,
                label: format!("GM {gm:.1} dB @ {wp:.3} rad/s"),
            });
        }
        if let (Some(gm), Some(wp)) = (m.gm_low_db, m.gm_low_freq_rad_s) {
            markers.push(Marker {
                freq_rad_s: wp,
                label: format!("GM {gm:.1} dB @ {wp:.3} rad/s"),
            });
        }
        let mut extra = Vec::new();
        if let (Some(df), true) = (df, l.lp.is_rcs()) {
            if let Some(t) = &df.tables[l.lp.index()] {
                let wl = m
                    .pm_freq_rad_s
                    .unwrap_or(1.0)
                    .clamp(t.freqs()[0], t.freqs()[t.freqs().len() - 1]);
                let locus: Vec<(f64, f64)> = t
                    .amplitudes()
                    .iter()
                    .map(|&amp| -faer::c64::new(1.0, 0.0) / t.interpolate(amp, wl))
                    .filter(|z| z.re.is_finite() && z.im.is_finite())
                    .map(|z| (z.re, z.im))
                    .collect();
                extra.push((format!("-1/N(a, {wl:.3} rad/s), jet logic + PWM"), locus));
            }
        }
        let extra_ref: Vec<(&str, Vec<(f64, f64)>)> =
            extra.iter().map(|(s, v)| (s.as_str(), v.clone())).collect();
        let pts: Vec<(f64, f64)> = resp.iter().map(|z| (z.re, z.im)).collect();
        let title = format!(
            "{} loop, {} (others of the configuration closed)",
            l.lp.name(),
            l.config.name()
        );
        let data = LoopPlotData {
            title: &title,
            freq_rad_s: w,
            response: &pts,
            markers: &markers,
            extra: &extra_ref,
        };
        for (kind, svg) in [
            ("bode", bode_svg(&data)),
            ("nichols", nichols_svg(&data)),
            ("nyquist", nyquist_svg(&data)),
        ] {
            let path = dir.join(format!("{}-{}-{kind}.svg", l.config.name(), l.lp.name()));
            std::fs::write(&path, svg)
                .with_context(|| format!("cannot write {}", path.display()))?;
            n += 1;
        }
    }
    eprintln!("wrote {n} plots to {}", dir.display());
    Ok(())
}

fn flag_error(flag: &str, message: String) -> anyhow::Error {
    BadInput(InputError {
        file: flag.into(),
        line: 0,
        key: String::new(),
        message,
    })
    .into()
}

fn df(args: &DfArgs) -> Result<()> {
    use disperse_engine::describing::{self as d, StaticNonlinearity};
    use faer::c64;
    let (name, params) = args
        .nonlinearity
        .split_once(':')
        .unwrap_or((args.nonlinearity.as_str(), ""));
    let mut kv = std::collections::BTreeMap::new();
    if name != "rcs" {
        for part in params.split(',').filter(|p| !p.is_empty()) {
            let (k, v) = part.split_once('=').ok_or_else(|| {
                flag_error("--nonlinearity", format!("`{part}`: expected key=value"))
            })?;
            let x: f64 = v.parse().map_err(|_| {
                flag_error(
                    "--nonlinearity",
                    format!("`{k}={v}`: `{v}` is not a number"),
                )
            })?;
            kv.insert(k.to_string(), x);
        }
    }
    let take = |kv: &mut std::collections::BTreeMap<String, f64>, k: &str| {
        kv.remove(k)
            .ok_or_else(|| flag_error("--nonlinearity", format!("{name} needs {k}=")))
    };
    let bad = |e: d::DescribingError| flag_error("--nonlinearity", e.to_string());
    let mut static_nl: Option<Box<dyn StaticNonlinearity>> = None;
    let mut table: Option<d::DfTable> = None;
    match name {
        "relay" => static_nl = Some(Box::new(d::Relay::new(take(&mut kv, "M")?).map_err(bad)?)),
        "deadzone-relay" => {
            let m = take(&mut kv, "M")?;
            static_nl = Some(Box::new(
                d::DeadZoneRelay::new(m, take(&mut kv, "d")?).map_err(bad)?,
            ))
        }
        "hysteresis-relay" => {
            let m = take(&mut kv, "M")?;
            static_nl = Some(Box::new(
                d::HysteresisRelay::new(m, take(&mut kv, "h")?).map_err(bad)?,
            ))
        }
        "quantizer" => {
            let q = take(&mut kv, "q")?;
            let levels = take(&mut kv, "levels")?;
            if levels < 1.0 || levels.fract() != 0.0 {
                return Err(flag_error(
                    "--nonlinearity",
                    format!("levels must be a positive integer, found {levels}"),
                ));
            }
            static_nl = Some(Box::new(
                d::Quantizer::new(q, levels as usize).map_err(bad)?,
            ))
        }
        "saturation" => {
            let k = take(&mut kv, "k")?;
            static_nl = Some(Box::new(
                d::Saturation::new(k, take(&mut kv, "limit")?).map_err(bad)?,
            ))
        }
        "rcs" => {
            let axis = ["roll", "pitch", "yaw", "nz"]
                .iter()
                .position(|a| *a == params)
                .ok_or_else(|| {
                    flag_error(
                        "--nonlinearity",
                        format!("rcs:<axis> with axis roll, pitch, yaw or nz, found `{params}`"),
                    )
                })?;
            let v = load_vehicle(&args.vehicle)?;
            let mix = disperse_engine::plant::mixing(&v)
                .map_err(|e| anyhow::anyhow!("{}: {e}", args.vehicle))?;
            let t = disperse_engine::limitcycle::rcs_describing(&mix, &v.rcs, &Default::default())
                .map_err(bad)?;
            table = Some(t.tables[axis].clone().ok_or_else(|| {
                flag_error("--nonlinearity", "the jet logic never fires on a pure Nz demand (its gate looks at the rotational demands only): N = 0".into())
            })?);
        }
        other => {
            let known = [
                "relay",
                "deadzone-relay",
                "hysteresis-relay",
                "quantizer",
                "saturation",
                "rcs",
            ];
            let hint = disperse_engine::input::suggest(other, known)
                .map(|s| format!(" (did you mean `{s}`?)"))
                .unwrap_or_default();
            return Err(flag_error(
                "--nonlinearity",
                format!(
                    "unknown nonlinearity `{other}`{hint}; known: {}",
                    known.join(", ")
                ),
            ));
        }
    }
    if let Some(k) = kv.keys().next() {
        return Err(flag_error(
            "--nonlinearity",
            format!("{name} takes no parameter `{k}`"),
        ));
    }
    let parts: Vec<&str> = args.amplitudes.split(':').collect();
    let amps = match parts.as_slice() {
        [a0, a1, n] => {
            let (a0, a1, n): (f64, f64, usize) = (
                a0.parse()
                    .map_err(|_| flag_error("--amplitudes", format!("`{a0}` is not a number")))?,
                a1.parse()
                    .map_err(|_| flag_error("--amplitudes", format!("`{a1}` is not a number")))?,
                n.parse()
                    .map_err(|_| flag_error("--amplitudes", format!("`{n}` is not a count")))?,
            );
            if n == 1 && a0 == a1 && a0 > 0.0 && a0.is_finite() {
                vec![a0]
            } else {
                d::log_spaced(a0, a1, n).map_err(|e| flag_error("--amplitudes", e.to_string()))?
            }
        }
        _ => {
            return Err(flag_error(
                "--amplitudes",
                format!("expected a0:a1:n, found `{}`", args.amplitudes),
            ))
        }
    };
    let freqs: Vec<f64> = args
        .freqs
        .split(',')
        .map(|f| {
            f.trim()
                .parse::<f64>()
                .ok()
                .filter(|x| *x > 0.0 && x.is_finite())
                .ok_or_else(|| flag_error("--freqs", format!("`{f}` is not a positive frequency")))
        })
        .collect::<Result<_>>()?;
    let n_of = |a: f64, w: f64| -> c64 {
        match (&static_nl, &table) {
            (Some(nl), _) => d::describing_function(nl.as_ref(), a),
            (None, Some(t)) => t.interpolate(a, w),
            _ => unreachable!("one of them is set"),
        }
    };
    let mut rows = Vec::new();
    for &a in &amps {
        if static_nl.is_some() {
            let n = n_of(a, 1.0);
            rows.push(json!({"a": a, "n_re": n.re, "n_im": n.im}));
        } else {
            for &w in &freqs {
                let n = n_of(a, w);
                rows.push(json!({"a": a, "w_rad_s": w, "n_re": n.re, "n_im": n.im}));
            }
        }
    }
    let mut cycles_json = serde_json::Value::Null;
    if let Some(text) = &args.plant {
        let g = disperse_engine::tf::TransferFunction::parse(text)
            .map_err(|e| flag_error("--plant", e.to_string()))?;
        let (wlo, whi) = match &table {
            Some(t) => (t.freqs()[0], t.freqs()[t.freqs().len() - 1]),
            None => (1e-3, 1e3),
        };
        let opts = d::LimitCycleOptions::new((amps[0], amps[amps.len() - 1]), (wlo, whi));
        let r = d::find_limit_cycles(|w| g.eval(w), &n_of, &opts)
            .map_err(|e| anyhow::anyhow!("limit-cycle search: {e}"))?;
        cycles_json = json!({
            "predicted": r.predicted,
            "cycles": r.cycles.iter().map(|c| json!({"amplitude": c.amplitude, "freq_rad_s": c.freq_rad_s, "stable_cycle": c.stable_cycle})).collect::<Vec<_>>(),
            "df_gain_margin_db": opt(r.df_gain_margin_db),
            "df_phase_margin_deg": opt(r.df_phase_margin_deg),
        });
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &json!({"nonlinearity": args.nonlinearity, "df": rows, "limit_cycles": cycles_json})
            )?
        );
        return Ok(());
    }
    println!("describing function of {}", args.nonlinearity);
    for r in &rows {
        match r.get("w_rad_s") {
            Some(w) => println!(
                "  a {:>12.6}  w {:>8.4}  N {:>12.6} {:+.6}j",
                r["a"].as_f64().unwrap(),
                w.as_f64().unwrap(),
                r["n_re"].as_f64().unwrap(),
                r["n_im"].as_f64().unwrap()
            ),
            None => println!(
                "  a {:>12.6}  N {:>12.6} {:+.6}j",
                r["a"].as_f64().unwrap(),
                r["n_re"].as_f64().unwrap(),
                r["n_im"].as_f64().unwrap()
            ),
        }
    }
    if !cycles_json.is_null() {
        println!("limit cycles with {}:", args.plant.as_deref().unwrap_or(""));
        let cycles = cycles_json["cycles"].as_array().unwrap();
        if cycles.is_empty() {
            println!(
                "  none; distance of the loci: gain {} dB, phase {} deg",
                fmt_opt(cycles_json["df_gain_margin_db"].as_f64(), 3),
                fmt_opt(cycles_json["df_phase_margin_deg"].as_f64(), 2)
            );
        }
        for c in cycles {
            println!(
                "  amplitude {:.6}  freq {:.6} rad/s  {}",
                c["amplitude"].as_f64().unwrap(),
                c["freq_rad_s"].as_f64().unwrap(),
                if c["stable_cycle"].as_bool().unwrap() {
                    "stable (sustained oscillation)"
                } else {
                    "unstable"
                }
            );
        }
    }
    Ok(())
}

fn mat_rows(m: &faer::Mat<f64>) -> serde_json::Value {
    (0..m.nrows())
        .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect::<Vec<_>>())
        .collect::<Vec<_>>()
        .into()
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Vehicle {
            command: VehicleCommand::Check { vehicle, json },
        } => vehicle_check(&vehicle, json),
        Command::Vehicle {
            command: VehicleCommand::Show { vehicle },
        } => {
            let Some(name) = vehicle.strip_prefix("builtin:") else {
                bail!("`vehicle show` prints built-in files; give builtin:NAME");
            };
            print!("{}", vehicle::builtin(name).map_err(BadInput)?.0);
            Ok(())
        }
        Command::Export(args) => export(&args),
        Command::Analyze(args) => analyze(&args),
        Command::Df(args) => df(&args),
        Command::Sweep(args) => sweep::sweep(&args),
        Command::Bench(args) => bench::bench(&args),
        Command::Simulate(args) => simulate::run(&args),
        Command::Gate(args) => gate::run(&args),
        Command::Query(args) => query::run(&args),
        Command::Report(args) => report::report(&args),
    }
}

fn main() -> ExitCode {
    // Like other command-line tools, stop quietly when the reader of our output goes away
    // (`disperse analyze | head`) instead of panicking on a broken pipe.
    #[cfg(unix)]
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if let Some(i) = e.downcast_ref::<sweep::Interrupted>() {
                eprintln!("disperse: {i}");
                return ExitCode::from(130);
            }
            if e.downcast_ref::<gate::GateFailed>().is_some() {
                return ExitCode::from(1);
            }
            if let Some(bad) = e.downcast_ref::<BadInput>() {
                eprintln!("disperse: error: {bad}");
            } else {
                eprintln!("disperse: error: {e:#}");
            }
            ExitCode::from(2)
        }
    }
}
