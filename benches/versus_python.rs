//! One full case (3 closed-loop eigenvalue problems + 14 loop-at-a-time margins) with disperse
//! and with numpy/python-control on the same exported matrices, in the same run, single-threaded.
//! Needs `$DISPERSE_PYTHON` (tests/run.sh's environment) or a python3 with numpy/control.

use std::io::Write;
use std::process::{Command, Stdio};
use std::time::Instant;

use disperse_engine::analysis::{analyze_case, AnalysisOptions, CaseModel};
use disperse_engine::control::{closed_loop, design, open_loop_ss, CONFIGS};
use disperse_engine::plant::DelayModel;
use disperse_engine::vehicle::builtin;

// The allocator of the `disperse` binary (see `src/main.rs`).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    let (_, v) = builtin("shuttle-entry").unwrap();
    let d = design(&v).unwrap();
    let dir = std::env::temp_dir().join("disperse-versus-python");
    std::fs::create_dir_all(&dir).unwrap();
    // The same models for both: Padé delays (python-control needs a finite state-space).
    let opts = AnalysisOptions {
        margin_delays: DelayModel::Pade,
        ..AnalysisOptions::default()
    };
    let model = CaseModel::new(&v, &d, &opts).unwrap();
    let mut loops = Vec::new();
    let mut closed = Vec::new();
    for cfg in CONFIGS {
        let cl = closed_loop(&model.plant_pade, &model.controller, &cfg.loops());
        let path = dir.join(format!("{}-closed.npz", cfg.name()));
        disperse_reports::export::write_npz(&cl, &[], &mut std::fs::File::create(&path).unwrap())
            .unwrap();
        closed.push(path.display().to_string());
        for lp in cfg.loops() {
            let others: Vec<_> = cfg.loops().into_iter().filter(|&l| l != lp).collect();
            let ss = open_loop_ss(&model.plant_pade, &model.controller, &others, lp);
            let path = dir.join(format!("{}-{}.npz", cfg.name(), lp.name()));
            disperse_reports::export::write_npz(
                &ss,
                &[],
                &mut std::fs::File::create(&path).unwrap(),
            )
            .unwrap();
            loops.push(path.display().to_string());
        }
    }
    let reps = 10;
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        std::hint::black_box(analyze_case(&v, &d, &opts).unwrap());
        best = best.min(t.elapsed().as_secs_f64());
    }
    let python = std::env::var("DISPERSE_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/oracles/bench_python.py");
    let mut child = Command::new(&python)
        .arg(script)
        .env("OMP_NUM_THREADS", "1")
        .env("OPENBLAS_NUM_THREADS", "1")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("python");
    let req = serde_json::json!({"loops": loops, "closed": closed, "repeats": 1});
    child
        .stdin
        .take()
        .unwrap()
        .write_all(req.to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "python benchmark failed");
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let py = r["seconds_per_case"].as_f64().unwrap();
    println!("full flex case, single-threaded, best of {reps} (disperse) / 1 (python):");
    println!(
        "  disperse         {:>10.2} ms/case  ({:.1} cases/s)",
        best * 1e3,
        1.0 / best
    );
    println!(
        "  python-control   {:>10.2} ms/case  (eigvals {:.1} ms, 14 loops at 8000 points {:.1} ms)",
        py * 1e3,
        r["eig_seconds"].as_f64().unwrap() * 1e3,
        r["margin_seconds"].as_f64().unwrap() * 1e3
    );
    println!("  ratio            {:>10.1}x", py / best);
}
