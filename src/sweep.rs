//! `disperse sweep`: run (or resume) a dispersion sweep into a results directory, then print
//! the summary of the whole directory read back from its Parquet parts.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use disperse_reports::summary::{summarise, Summary, Worst};
use disperse_sweeps::runner::{DEFAULT_SPEC, DEFAULT_SPEC_NAME};
use disperse_sweeps::{manifest, run, Progress, RunError, RunOptions, Shard, Sweep};
use serde_json::json;

use crate::BadInput;

#[derive(clap::Args)]
pub struct SweepArgs {
    /// Sweep spec (TOML, see sweeps/SPEC.md); without one, the built-in Shuttle entry
    /// dispersion sweep.
    pub spec: Option<PathBuf>,
    /// Results directory (the dataset: OUT/TABLE/*.parquet and the manifest).
    #[arg(long, default_value = "disperse-results")]
    pub out: PathBuf,
    /// Continue a run in OUT that was interrupted or killed.
    #[arg(long)]
    pub resume: bool,
    /// Compute only shard i of N (cases k with k mod N = i), e.g. 0/4.
    #[arg(long, default_value = "0/1")]
    pub shard: Shard,
    /// Cases per batch (one Parquet part per table per batch) of a new run [default: 1024 for
    /// the rigid model, 256 for the flex model]
    #[arg(long)]
    pub batch_size: Option<u64>,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Compute backend for the closed-loop eigenvalues and the frequency responses: auto (a
    /// hardware GPU adapter with f64 shaders if present, else the CPU), cpu, gpu (any adapter
    /// with f64 shaders, software ones included; an error if there is none), or gpu-f32 (any
    /// adapter, the responses and the loci scan in f32, the eigenvalues on the CPU).
    #[arg(long, default_value = "auto")]
    pub backend: disperse_kernels::BackendChoice,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// A sweep stopped by Ctrl-C or SIGTERM after writing the batches in flight.
#[derive(Debug, thiserror::Error)]
#[error("interrupted after {done} of {planned} cases; the results so far are in {out}; continue with `disperse sweep {spec} --out {out} --resume`")]
pub struct Interrupted {
    done: u64,
    planned: u64,
    out: String,
    spec: String,
}

static STOP: AtomicBool = AtomicBool::new(false);

#[cfg(unix)]
extern "C" fn on_signal(_: libc::c_int) {
    // A second signal stops at once; the manifest still lists only complete batches.
    if STOP.swap(true, Ordering::SeqCst) {
        unsafe { libc::_exit(130) };
    }
    let msg = b"\ndisperse: stopping after the batches in flight (again to stop now)\n";
    unsafe { libc::write(2, msg.as_ptr().cast(), msg.len()) };
}

fn install_stop_handler() {
    #[cfg(unix)]
    unsafe {
        let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
}

/// A progress bar on a terminal, a log line every 10 s otherwise.
struct Report {
    bar: Option<indicatif::ProgressBar>,
    state: Mutex<(Instant, Instant, u64, u64, u64, u64)>,
}

impl Report {
    fn new() -> Report {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = indicatif::ProgressBar::new(0);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:40} {pos}/{len} cases  {per_sec}  ETA {eta}  {msg}",
                )
                .expect("valid template"),
            );
            b
        });
        let now = Instant::now();
        Report {
            bar,
            state: Mutex::new((now, now, 0, 0, 0, 0)),
        }
    }
}

impl Progress for Report {
    fn start(&self, planned: u64, done: u64) {
        let mut s = self.state.lock().unwrap();
        *s = (Instant::now(), Instant::now(), planned, done, done, 0);
        if let Some(b) = &self.bar {
            b.set_length(planned);
            b.set_position(done);
            b.reset_eta();
        } else {
            eprintln!("disperse: {planned} cases planned, {done} already done");
        }
    }

    fn advance(&self, cases: u64, failed: u64) {
        let mut s = self.state.lock().unwrap();
        s.3 += cases;
        s.5 += failed;
        if let Some(b) = &self.bar {
            b.inc(cases);
            if s.5 > 0 {
                b.set_message(format!("{} failed", s.5));
            }
        } else if s.1.elapsed() >= Duration::from_secs(10) || s.3 == s.2 {
            let rate = (s.3 - s.4) as f64 / s.0.elapsed().as_secs_f64().max(1e-9);
            let eta = (s.2 - s.3) as f64 / rate.max(1e-9);
            eprintln!(
                "disperse: {}/{} cases ({} failed), {rate:.1} cases/s, ETA {eta:.0} s",
                s.3, s.2, s.5
            );
            s.1 = Instant::now();
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// The results storage: the disk, or — for the kill tests (`tests/sweep_cli.rs`) only — the
/// disk with a SIGKILL at an exact file operation, `DISPERSE_STORAGE_FAULT=sigkill:OP:N`
/// (OP one of create, write, sync, rename, sync-dir; N counts from 0).
fn storage_for_tests() -> Result<std::sync::Arc<dyn disperse_reports::storage::Storage>> {
    use disperse_reports::storage::{Fault, FaultyDisk, Op, Trigger};
    let Ok(spec) = std::env::var("DISPERSE_STORAGE_FAULT") else {
        return Ok(disperse_reports::storage::disk());
    };
    let parsed = spec
        .strip_prefix("sigkill:")
        .and_then(|r| r.split_once(':'))
        .and_then(|(op, n)| Some((Op::from_name(op)?, n.parse::<u64>().ok()?)));
    let Some((op, nth)) = parsed else {
        anyhow::bail!("DISPERSE_STORAGE_FAULT: expected sigkill:OP:N (OP create, write, sync, rename or sync-dir), found `{spec}`");
    };
    fn kill() {
        #[cfg(unix)]
        unsafe {
            libc::kill(libc::getpid(), libc::SIGKILL);
        }
        std::process::abort();
    }
    let trigger = Trigger {
        op: Some(op),
        nth,
        fault: Fault::Call(kill),
    };
    Ok(std::sync::Arc::new(FaultyDisk::new(trigger, 0)))
}

pub fn sweep(args: &SweepArgs) -> Result<()> {
    // First of all: a signal from here on stops the run cleanly (reading the spec and probing
    // for a GPU take a moment, and a run stopped before its first batch is still resumable).
    install_stop_handler();
    let (file, text) = match &args.spec {
        Some(p) => (
            p.display().to_string(),
            std::fs::read_to_string(p)
                .with_context(|| format!("cannot read sweep spec {}", p.display()))?,
        ),
        None => (DEFAULT_SPEC_NAME.to_owned(), DEFAULT_SPEC.to_owned()),
    };
    if args.batch_size == Some(0) {
        anyhow::bail!("--batch-size must be at least 1");
    }
    let sweep = Sweep::load(&file, &text).map_err(|e| match e {
        RunError::Input(e) => anyhow::Error::new(BadInput(e)),
        other => anyhow::Error::new(other),
    })?;
    let gpu = if sweep.spec.analysis.domain == disperse_sweeps::spec::TimeDomain::Z {
        // The GPU kernels evaluate continuous responses; the sampled loop is CPU work.
        match args.backend {
                c @ (disperse_kernels::BackendChoice::Gpu
                | disperse_kernels::BackendChoice::GpuF32) => return Err(crate::flag_error(
                    "--backend",
                    format!(
                        "{c}: the z-domain analysis ([analysis] domain = \"z\") runs on the CPU only"
                    ),
                )),
                disperse_kernels::BackendChoice::Auto => {
                    eprintln!("disperse: backend: cpu (the z-domain analysis runs on the CPU)")
                }
                disperse_kernels::BackendChoice::Cpu => {}
            }
        None
    } else {
        crate::gpu_backend(args.backend)?
    };
    let opts = RunOptions {
        out: args.out.clone(),
        shard: args.shard,
        resume: args.resume,
        batch_size: args.batch_size.unwrap_or(sweep.default_batch_size()),
        threads: args.threads,
        gpu,
        storage: storage_for_tests()?,
    };
    let progress = Report::new();
    let report = run(&sweep, &opts, &STOP, &progress)?;
    if let Some(holder) = &report.lock_taken_over {
        eprintln!(
            "disperse: took over the lock of a run that ended without releasing it ({holder})"
        );
    }
    let m = &report.manifest;
    eprintln!(
        "disperse: {} cases computed in {:.1} s ({:.1} cases/s on {} threads; Parquet writing took {:.1} % of the CPU time, its thread was busy {:.1} % of the wall time); {} of {} done in {}",
        report.computed,
        report.wall_s,
        report.computed as f64 / report.wall_s.max(1e-9),
        m.backend.threads,
        100.0 * report.write_cpu_s / (report.wall_s * m.backend.threads as f64).max(1e-9),
        100.0 * report.write_s / report.wall_s.max(1e-9),
        m.cases_done,
        m.cases_planned,
        report.manifest_path.display()
    );
    print_summary(&args.out, args.json)?;
    if report.interrupted {
        return Err(Interrupted {
            done: m.cases_done,
            planned: m.cases_planned,
            out: args.out.display().to_string(),
            spec: args
                .spec
                .as_ref()
                .map_or(String::new(), |p| p.display().to_string()),
        }
        .into());
    }
    Ok(())
}

/// The summary of every part listed by every manifest in `out`.
pub fn dataset_summary(out: &Path) -> Result<(Summary, u64, u64)> {
    let manifests = manifest::read_all(out)?;
    let mut parts = Vec::new();
    let (mut done, mut total) = (0, 0);
    for (_, m) in &manifests {
        done += m.cases_done;
        total = m.cases_total;
        for p in &m.parts {
            parts.extend(p.files.iter().map(|f| f.path.clone()));
        }
    }
    Ok((summarise(out, &parts)?, done, total))
}

fn worst_json(w: &Option<Worst>) -> serde_json::Value {
    match w {
        Some(w) if w.value.is_finite() => json!({"value": w.value, "case_id": w.case_id}),
        Some(w) => {
            json!({"value": if w.value > 0.0 { "inf" } else { "-inf" }, "case_id": w.case_id})
        }
        None => serde_json::Value::Null,
    }
}

fn worst_text(w: &Option<Worst>, prec: usize) -> String {
    match w {
        Some(w) => format!("{:.prec$} (#{})", w.value, w.case_id),
        None => "-".into(),
    }
}

fn print_summary(out: &Path, as_json: bool) -> Result<()> {
    let (s, done, total) = dataset_summary(out)?;
    if as_json {
        let v = json!({
            "cases": s.cases, "cases_total": total, "failed": s.failed,
            "failures": s.failures.iter().map(|(k, e)| json!({"case_id": k, "error": e})).collect::<Vec<_>>(),
            "unstable": s.unstable,
            "margins": s.loops.iter().map(|((c, l), m)| json!({
                "config": c, "loop": l, "rows": m.rows,
                "pm_deg": worst_json(&m.pm_deg), "gm_high_db": worst_json(&m.gm_high_db),
                "gm_low_db": worst_json(&m.gm_low_db), "dm_s": worst_json(&m.dm_s),
                "flex_gm_db": worst_json(&m.flex_gm_db), "no_gain_crossover": m.no_gain_crossover,
            })).collect::<Vec<_>>(),
            "limit_cycles": s.cycles.iter().map(|((c, l), y)| json!({
                "config": c, "loop": l, "rows": y.rows, "predicted": y.predicted, "stable": y.stable,
                "max_amplitude": worst_json(&y.max_amplitude),
                "min_df_gain_margin_db": worst_json(&y.df_gain_margin_db),
            })).collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "{}: {} of {} cases, {} failed",
        out.display(),
        s.cases,
        total.max(done),
        s.failed
    );
    let unstable: Vec<String> = s.unstable.iter().map(|(c, n)| format!("{c} {n}")).collect();
    println!("closed-loop unstable cases: {}", unstable.join(", "));
    println!();
    println!("worst margins (case id):");
    println!(
        "{:<10} {:<11} {:>18} {:>18} {:>18} {:>18} {:>18}",
        "config", "loop", "PM deg", "GM up dB", "GM down dB", "DM s", "flex GM dB"
    );
    for ((c, l), m) in &s.loops {
        println!(
            "{:<10} {:<11} {:>18} {:>18} {:>18} {:>18} {:>18}",
            c,
            l,
            worst_text(&m.pm_deg, 1),
            worst_text(&m.gm_high_db, 1),
            worst_text(&m.gm_low_db, 1),
            worst_text(&m.dm_s, 3),
            worst_text(&m.flex_gm_db, 1)
        );
    }
    if !s.cycles.is_empty() {
        println!();
        println!("limit cycles predicted (describing function):");
        println!(
            "{:<10} {:<11} {:>10} {:>8} {:>22} {:>22}",
            "config", "loop", "cases", "stable", "max amplitude", "min DF GM dB (none)"
        );
        for ((c, l), y) in &s.cycles {
            println!(
                "{:<10} {:<11} {:>10} {:>8} {:>22} {:>22}",
                c,
                l,
                format!("{}/{}", y.predicted, y.rows),
                y.stable,
                worst_text(&y.max_amplitude, 5),
                worst_text(&y.df_gain_margin_db, 1)
            );
        }
    }
    if s.failed > 0 {
        println!();
        println!("failed cases (first {}):", s.failures.len());
        for (k, e) in &s.failures {
            println!("  #{k}: {e}");
        }
    }
    Ok(())
}
