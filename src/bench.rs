//! `disperse bench`: sweep throughput on this machine, against a baseline measured in the
//! same run (the single-threaded analysis of the nominal case, times the thread count, is
//! what perfect scaling would give).

use std::process::Command;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::{Context, Result};
use disperse_sweeps::runner::{DEFAULT_SPEC, DEFAULT_SPEC_NAME};
use disperse_sweeps::spec::TimeDomain;
use disperse_sweeps::{run, Model, RunOptions, Shard, Silent, Spec, Sweep};
use serde_json::json;

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Cases per measured sweep (the built-in Shuttle dispersions, first N cases of an LHS of N).
    #[arg(long, default_value_t = 200)]
    pub cases: u64,
    /// Which models to measure.
    #[arg(long, value_enum, default_value = "both")]
    pub model: BenchModel,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Without the describing-function check.
    #[arg(long)]
    pub no_df: bool,
    /// Also measure peak RSS of whole sweeps of these sizes (rigid model, no DF check), each
    /// in its own process, e.g. 1000,100000.
    #[arg(long, value_delimiter = ',')]
    pub rss: Vec<u64>,
    #[arg(long)]
    pub json: bool,
    /// Backend: with a GPU (auto finding one, gpu or gpu-f32), each model is measured on the
    /// CPU path and on the GPU, in this run, with the GPU's time split.
    #[arg(long, default_value = "auto")]
    pub backend: disperse_kernels::BackendChoice,
    /// With z, each model is also measured as a sampled-data (z-domain) sweep of the same
    /// dispersions, with its cost against the continuous sweep of this run.
    #[arg(long, value_enum, default_value = "s")]
    pub domain: crate::zdomain::Domain,
    /// Internal: run one sweep of --cases and print its peak RSS (for --rss).
    #[arg(long, hide = true)]
    pub rss_child: bool,
}

#[derive(Clone, Copy, PartialEq, clap::ValueEnum)]
pub enum BenchModel {
    Full,
    Rigid,
    Both,
}

/// User + system CPU seconds and peak RSS (KiB) of this process so far.
fn usage() -> (f64, u64) {
    #[cfg(unix)]
    unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_SELF, &mut u);
        let t = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
        (t(u.ru_utime) + t(u.ru_stime), u.ru_maxrss as u64)
    }
    #[cfg(not(unix))]
    (0.0, 0)
}

/// A `kB` field of /proc/self/status (Linux), e.g. `VmHWM` or `VmRSS`.
fn proc_status_kib(key: &str) -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let value = status
        .lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix(':'))?;
    value.trim().trim_end_matches("kB").trim().parse().ok()
}

/// Peak RSS (KiB) of this process's own address space: `VmHWM` where /proc has it.
/// `ru_maxrss` also counts the parent's peak when the process was spawned (vfork shares the
/// parent's memory until the exec, and the exec keeps its high-water mark), which made every
/// child of a large `disperse bench` report the parent's peak.
fn peak_rss_kib() -> u64 {
    proc_status_kib("VmHWM").unwrap_or_else(|| usage().1)
}

fn sweep_of(model: Model, cases: u64, df: bool, domain: TimeDomain) -> Result<Sweep> {
    let mut spec = Spec::parse(DEFAULT_SPEC_NAME, DEFAULT_SPEC)?;
    spec.cases = cases;
    spec.analysis.model = model;
    spec.analysis.describing_function = df;
    spec.analysis.domain = domain;
    if domain == TimeDomain::Z {
        // The sampled model replaces the sensors' transport delays by its own.
        spec.params
            .retain(|p| disperse_sweeps::params::z_domain_ignores(p.path.as_str()).is_none());
    }
    if model == Model::Rigid {
        // The dispersions of flex, sensors and actuators mean nothing to the rigid model
        // (and a rigid sweep refuses them): the rigid benchmark disperses the rest.
        spec.params
            .retain(|p| disperse_sweeps::params::rigid_ignores(p.path.as_str()).is_none());
    }
    Ok(Sweep::from_spec(DEFAULT_SPEC_NAME, DEFAULT_SPEC, spec)?)
}

/// A whole-sweep run of `sweep` into an empty scratch directory, in the batches `disperse
/// sweep` would use.
fn fresh_run(sweep: &Sweep, tag: &str, threads: Option<usize>) -> RunOptions {
    fresh_run_on(sweep, tag, threads, None)
}

fn fresh_run_on(
    sweep: &Sweep,
    tag: &str,
    threads: Option<usize>,
    gpu: Option<std::sync::Arc<disperse_kernels::GpuBackend>>,
) -> RunOptions {
    let out = std::env::temp_dir().join(format!("disperse-bench-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    RunOptions {
        out,
        shard: Shard::ALL,
        resume: false,
        batch_size: sweep.default_batch_size(),
        threads,
        gpu,
        storage: disperse_reports::storage::disk(),
    }
}

/// One measured sweep: cases/s, CPU use, the Parquet writer's share of CPU and wall time.
fn measure(
    model: Model,
    domain: TimeDomain,
    args: &BenchArgs,
    gpu: Option<&std::sync::Arc<disperse_kernels::GpuBackend>>,
) -> Result<serde_json::Value> {
    let df = !args.no_df;
    let sweep = sweep_of(model, args.cases, df, domain)?;
    // Baseline: the nominal case analysed single-threaded, as the sweep analyses each case.
    let nominal = sweep.plan.base_vehicle().clone();
    let design = disperse_engine::control::design(&nominal)?;
    let opts = sweep.analysis_options(&nominal);
    let tables = if df {
        Some(
            sweep
                .describing_tables(&nominal)
                .map_err(anyhow::Error::msg)?,
        )
    } else {
        None
    };
    let reps = if model == Model::Rigid { 50 } else { 10 };
    let t0 = Instant::now();
    for _ in 0..reps {
        sweep
            .analyse(&nominal, &design, &opts, tables.as_ref())
            .map_err(anyhow::Error::msg)?;
    }
    let single_s = t0.elapsed().as_secs_f64() / reps as f64;

    let tag = format!("{}-{}", model.name(), domain.name());
    let opts = fresh_run_on(&sweep, &tag, args.threads, gpu.cloned());
    if let Some(g) = gpu {
        g.take_timings();
    }
    let (cpu0, _) = usage();
    let t0 = Instant::now();
    let report = run(&sweep, &opts, &AtomicBool::new(false), &Silent)?;
    let wall = t0.elapsed().as_secs_f64();
    let (cpu1, _) = usage();
    let bytes: u64 = report
        .manifest
        .parts
        .iter()
        .flat_map(|p| &p.files)
        .map(|f| f.bytes)
        .sum();
    std::fs::remove_dir_all(&opts.out).ok();
    let threads = report.manifest.backend.threads;
    let rate = report.computed as f64 / wall;
    let ideal = threads as f64 / single_s;
    let gpu_split = gpu.map(|g| {
        let t = g.take_timings();
        let stages = t.pack + t.upload + t.kernels + t.download;
        json!({
            "adapter": g.adapter().describe(),
            "tasks": t.tasks,
            "scan_tasks": t.scan_tasks,
            "eigen_problems": t.eigen_problems,
            "dispatches": t.dispatches,
            "pack_s": t.pack.as_secs_f64(),
            "upload_s": t.upload.as_secs_f64(),
            "kernels_s": t.kernels.as_secs_f64(),
            "download_s": t.download.as_secs_f64(),
            "cpu_stages_and_writing_s": (wall - stages.as_secs_f64()).max(0.0),
        })
    });
    Ok(json!({
        "backend": if gpu.is_some() { "gpu" } else { "cpu" },
        "gpu": gpu_split,
        "model": model.name(),
        "domain": domain.name(),
        "describing_function": df,
        "cases": report.computed,
        "failed": report.manifest.cases_failed,
        "threads": threads,
        "wall_s": wall,
        "cases_per_s": rate,
        "cpu_percent": 100.0 * (cpu1 - cpu0) / wall,
        // The writer overlaps the analysis: its CPU time is what writing takes from it; its
        // busy time also counts waits on fsync and for a core.
        "parquet_cpu_percent": 100.0 * report.write_cpu_s / (wall * threads as f64),
        "parquet_write_percent": 100.0 * report.write_s / wall,
        "bytes_per_case": bytes as f64 / report.computed.max(1) as f64,
        "baseline_single_thread_ms_per_case": 1e3 * single_s,
        "baseline_ideal_cases_per_s": ideal,
        "parallel_efficiency": rate / ideal,
    }))
}

fn rss_child(args: &BenchArgs) -> Result<()> {
    let sweep = sweep_of(Model::Rigid, args.cases, false, TimeDomain::S)?;
    let opts = fresh_run(&sweep, &format!("rss-{}", args.cases), args.threads);
    let t0 = Instant::now();
    run(&sweep, &opts, &AtomicBool::new(false), &Silent)?;
    let wall = t0.elapsed().as_secs_f64();
    std::fs::remove_dir_all(&opts.out).ok();
    println!(
        "{}",
        json!({"cases": args.cases, "peak_rss_kib": peak_rss_kib(), "wall_s": wall})
    );
    Ok(())
}

pub fn bench(args: &BenchArgs) -> Result<()> {
    if args.rss_child {
        return rss_child(args);
    }
    let models: &[Model] = match args.model {
        BenchModel::Full => &[Model::Full],
        BenchModel::Rigid => &[Model::Rigid],
        BenchModel::Both => &[Model::Rigid, Model::Full],
    };
    let gpu = crate::gpu_backend(args.backend)?;
    let mut rows = Vec::new();
    for &m in models {
        let mut runs = vec![measure(m, TimeDomain::S, args, None)?];
        if !args.json {
            print_cpu(&runs[0]);
        }
        if args.domain == crate::zdomain::Domain::Z {
            let mut r = measure(m, TimeDomain::Z, args, None)?;
            // Cost per case of the sampled analysis against the continuous one, both from
            // whole sweeps of this run (and from the single-threaded baselines).
            let cost = runs[0]["cases_per_s"].as_f64().unwrap_or(f64::NAN)
                / r["cases_per_s"].as_f64().unwrap_or(f64::NAN);
            let single = r["baseline_single_thread_ms_per_case"]
                .as_f64()
                .unwrap_or(f64::NAN)
                / runs[0]["baseline_single_thread_ms_per_case"]
                    .as_f64()
                    .unwrap_or(f64::NAN);
            r["cost_vs_s"] = json!(cost);
            r["single_thread_cost_vs_s"] = json!(single);
            if !args.json {
                print_cpu(&r);
                println!(
                    "{:<5} z: a sampled-data case costs {:.2}× a continuous one (sweeps), {:.2}× single-threaded",
                    m.name(),
                    cost,
                    single
                );
            }
            runs.push(r);
        }
        if let Some(g) = &gpu {
            let r = measure(m, TimeDomain::S, args, Some(g))?;
            let ratio = r["cases_per_s"].as_f64().unwrap_or(0.0)
                / runs[0]["cases_per_s"].as_f64().unwrap_or(f64::NAN);
            if !args.json {
                let t = &r["gpu"];
                println!(
                    "{:<5} gpu: {:.1} cases/s = {:.2}× the CPU path above; {} response tasks, {} loci-scan tasks and {} eigenvalue problems in {} dispatches: pack {:.3} s, upload {:.3} s, kernels {:.3} s, download {:.3} s, CPU stages + writing {:.3} s ({})",
                    m.name(),
                    r["cases_per_s"].as_f64().unwrap_or(0.0),
                    ratio,
                    t["tasks"],
                    t["scan_tasks"],
                    t["eigen_problems"],
                    t["dispatches"],
                    t["pack_s"].as_f64().unwrap_or(0.0),
                    t["upload_s"].as_f64().unwrap_or(0.0),
                    t["kernels_s"].as_f64().unwrap_or(0.0),
                    t["download_s"].as_f64().unwrap_or(0.0),
                    t["cpu_stages_and_writing_s"].as_f64().unwrap_or(0.0),
                    t["adapter"].as_str().unwrap_or(""),
                );
            }
            let mut r = r;
            r["speedup_over_cpu"] = json!(ratio);
            runs.push(r);
        }
        rows.extend(runs);
    }
    let mut rss = Vec::new();
    for &n in &args.rss {
        let exe = std::env::current_exe()?;
        let mut cmd = Command::new(exe);
        cmd.args(["bench", "--rss-child", "--cases", &n.to_string()]);
        if let Some(t) = args.threads {
            cmd.args(["--threads", &t.to_string()]);
        }
        let out = cmd.output().context("running the RSS measurement")?;
        anyhow::ensure!(
            out.status.success(),
            "RSS measurement of {n} cases failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout)?;
        if !args.json {
            println!(
                "peak RSS, rigid sweep of {n} cases: {:.1} MiB ({:.1} s)",
                v["peak_rss_kib"].as_f64().unwrap() / 1024.0,
                v["wall_s"].as_f64().unwrap()
            );
        }
        rss.push(v);
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({"sweeps": rows, "peak_rss": rss}))?
        );
    }
    Ok(())
}

/// One line for a CPU-path measurement.
fn print_cpu(r: &serde_json::Value) {
    println!(
        "{:<5} {} {:>6} cases  {:>8.1} cases/s on {} threads ({:.0} % CPU)  baseline {:.2} ms/case single-threaded → ideal {:.1} cases/s, efficiency {:.0} %  Parquet {:.1} % of CPU (writer busy {:.1} % of wall), {:.0} bytes/case",
        r["model"].as_str().unwrap(),
        r["domain"].as_str().unwrap(),
        r["cases"],
        r["cases_per_s"].as_f64().unwrap(),
        r["threads"],
        r["cpu_percent"].as_f64().unwrap(),
        r["baseline_single_thread_ms_per_case"].as_f64().unwrap(),
        r["baseline_ideal_cases_per_s"].as_f64().unwrap(),
        100.0 * r["parallel_efficiency"].as_f64().unwrap(),
        r["parquet_cpu_percent"].as_f64().unwrap(),
        r["parquet_write_percent"].as_f64().unwrap(),
        r["bytes_per_case"].as_f64().unwrap(),
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The peak follows this process's own memory: after touching 64 MiB more it is at least
    /// the resident size before plus 64 MiB.
    #[test]
    #[cfg(target_os = "linux")]
    fn peak_rss_counts_what_this_process_touches() {
        let before = proc_status_kib("VmRSS").expect("VmRSS in /proc/self/status");
        let block = vec![1u8; 64 << 20];
        std::hint::black_box(&block);
        let peak = peak_rss_kib();
        assert!(
            peak >= before + (64 << 10),
            "resident {before} KiB, peak {peak} KiB"
        );
    }
}
