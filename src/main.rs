//! `disperse`: robustness analysis of flight control systems. A thin CLI over the workspace
//! crates: argument parsing, file I/O and printing live here, the physics in `disperse-engine`.
//!
//! Exit codes: 0 success, 1 a check failed (gates), 2 unusable input or an error.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use disperse_engine::input::{InputError, Provenance};
use disperse_engine::modes::classify_poles;
use disperse_engine::plant::{build_plant, DelayModel, PlantOptions};
use disperse_engine::vehicle::{self, Vehicle};
use serde_json::json;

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
    /// Output file.
    #[arg(long)]
    out: PathBuf,
}

/// An input error already formatted with file, line and key: exit code 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct BadInput(InputError);

fn load_vehicle(spec: &str) -> Result<Vehicle> {
    if let Some(name) = spec.strip_prefix("builtin:") {
        return Ok(vehicle::builtin(name).map_err(BadInput)?.1);
    }
    let text = std::fs::read_to_string(spec)
        .with_context(|| format!("cannot read vehicle file {spec}"))?;
    Ok(vehicle::parse_vehicle(spec, &text).map_err(BadInput)?)
}

fn vehicle_check(spec: &str, as_json: bool) -> Result<()> {
    let v = load_vehicle(spec)?;
    let prov = provenance_counts(spec)?;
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

/// (from source, assumed) counts of annotated values.
fn provenance_counts(spec: &str) -> Result<(usize, usize)> {
    let text = match spec.strip_prefix("builtin:") {
        Some(name) => vehicle::builtin(name).map_err(BadInput)?.0.to_owned(),
        None => std::fs::read_to_string(spec)?,
    };
    let doc = disperse_engine::input::Doc::parse(spec, &text).map_err(BadInput)?;
    vehicle::parse_vehicle_doc(&doc).map_err(BadInput)?; // reading records every annotation
    let p = doc.provenance();
    let assumed = p
        .iter()
        .filter(|(_, p)| matches!(p, Provenance::Assumed(_)))
        .count();
    Ok((p.len() - assumed, assumed))
}

fn export(args: &ExportArgs) -> Result<()> {
    let v = load_vehicle(&args.vehicle)?;
    let mut opts = match args.what {
        What::Plant => PlantOptions::from_vehicle(&v),
        What::Rigid => PlantOptions::rigid(v.options.rate_axes, v.options.turn_coordination),
    };
    opts.delays = match args.delays {
        Delays::Pade => DelayModel::Pade,
        Delays::Exact => DelayModel::Exact,
    };
    let plant = build_plant(&v, &opts).map_err(|e| anyhow::anyhow!("{}: {e}", args.vehicle))?;
    let file = std::fs::File::create(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    match args.format {
        Format::Json => {
            let extra = json!({ "vehicle": v.name, "time_domain": "continuous", "mixing": {
                "ksmix": mat_rows(&plant.mixing.ksmix), "kjmix": mat_rows(&plant.mixing.kjmix),
                "surface_effect": mat_rows(&plant.mixing.surface_effect), "jet_effect": mat_rows(&plant.mixing.jet_effect),
            }});
            serde_json::to_writer(
                &mut w,
                &disperse_reports::export::state_space_json(&plant.ss, extra),
            )?;
        }
        Format::Npz => disperse_reports::export::write_npz(&plant.ss, &[], &mut w)?,
    }
    use std::io::Write;
    w.flush()
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    eprintln!(
        "wrote {} ({} states, {} inputs, {} outputs)",
        args.out.display(),
        plant.ss.nx(),
        plant.ss.nu(),
        plant.ss.ny()
    );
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
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if let Some(bad) = e.downcast_ref::<BadInput>() {
                eprintln!("disperse: error: {bad}");
            } else {
                eprintln!("disperse: error: {e:#}");
            }
            ExitCode::from(2)
        }
    }
}
