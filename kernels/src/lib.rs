//! Batched numeric stages of disperse behind one [`Backend`] trait: a rayon [`CpuBackend`]
//! and a wgpu [`GpuBackend`] (WGSL in `kernels/shaders/`), same inputs, same outputs.
//!
//! The batched stages, in the order a case meets them:
//! 1. the closed-loop eigenvalues: the core matrix of each configuration's eigenvalue
//!    problem ([`disperse_engine::analysis::ModelledCase::core_matrices`], ~165 states on the
//!    full flex model), balanced, reduced and solved by double-shift QR;
//! 2. the loop-transfer frequency response: for each case of a batch, L(jω) = −K(jω)·P(jω)
//!    (7×7, every loop open) at every frequency the case's analysis reads on a fixed list:
//!    its analysis grid (placed with the eigenvalues) and, with the describing-function
//!    check, the columns of the limit-cycle scan
//!    ([`disperse_engine::analysis::PreparedCase::response_frequencies`]);
//! 3. the describing-function loci scan: for every RCS loop of a batch, L·N at every node of
//!    the scan grid (1000 amplitudes × 64 frequencies), reduced to the blocks of the grid
//!    where the limit-cycle search can find anything
//!    ([`disperse_engine::describing::ScanDf::exact_flags`]).
//!
//! The stages around them (model build, the grid; crossover refinement, margins, the
//! limit-cycle search in the flagged blocks) stay on the CPU, one case per rayon task; see
//! `disperse_sweeps::runner` for how a sweep pipelines them.
//!
//! The GPU backend runs all three in f64 on adapters with `SHADER_F64`; with
//! [`Precision::F32`] (`--backend gpu-f32`) it runs the responses and the loci scan in f32
//! (the scan's boxes widened for f32's rounding, so that its flags hold the f64 ones) and
//! leaves the eigenvalues and the responses marked [`ResponseJob::f64_from`] to the CPU.

use std::fmt;

use disperse_engine::analysis::{rcs_check_pairs, schur_loop, LoopMatrix};
use disperse_engine::describing::ScanDf;
use disperse_engine::fastresp::BlockResponse;
use disperse_engine::limitcycle::{scan_values, RcsDescribing};
use faer::c64;

mod cpu;
mod gpu;
mod gpu_eigen;
mod gpu_scan;

pub use cpu::CpuBackend;
pub use gpu::{response_loop_iterations, AdapterSummary, GpuBackend, GpuTimings};

/// One case's part of a batch: its plant and controller responses (from
/// [`disperse_engine::analysis::CaseModel::responses`]) and the frequencies to evaluate.
#[derive(Clone, Copy)]
pub struct ResponseJob<'a> {
    pub plant: &'a BlockResponse,
    pub controller: &'a BlockResponse,
    pub grid: &'a [f64],
    /// The frequencies from this index on are needed to f64 accuracy (the describing-function
    /// scan's columns, where the limit-cycle search starts); an f32 GPU leaves them to the
    /// CPU. `grid.len()` where all may be f32.
    pub f64_from: usize,
}

/// Floating-point width of the GPU kernels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    F64,
    F32,
}

impl Precision {
    pub fn name(self) -> &'static str {
        match self {
            Precision::F64 => "f64",
            Precision::F32 => "f32",
        }
    }

    /// Bytes per real.
    pub fn bytes(self) -> usize {
        match self {
            Precision::F64 => 8,
            Precision::F32 => 4,
        }
    }
}

impl std::str::FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "f64" => Ok(Precision::F64),
            "f32" => Ok(Precision::F32),
            other => Err(format!("unknown precision `{other}` (expected f64 or f32)")),
        }
    }
}

/// One RCS loop of a loci scan: its describing function at the scan nodes and its
/// loop-at-a-time L at the scan's columns.
#[derive(Clone, Copy)]
pub struct ScanJob<'a> {
    pub scan: &'a ScanDf,
    pub l: &'a [c64],
}

/// A batched evaluator of L(jω), of the describing-function loci scan and of closed-loop
/// eigenvalues.
pub trait Backend: Send + Sync {
    /// L(jω) of every job at every point of its grid, in order.
    fn loop_responses(
        &self,
        jobs: &[ResponseJob<'_>],
    ) -> Result<Vec<Vec<LoopMatrix>>, BackendError>;
    /// The block flags of every job ([`ScanDf::exact_flags`]), in order.
    fn scan_flags(&self, jobs: &[ScanJob<'_>]) -> Result<Vec<Vec<u8>>, BackendError>;
    /// The eigenvalues of every (square) matrix, in order, each in the order
    /// [`disperse_engine::linalg::eigenvalues`] gives them; `None` where that fails (an entry
    /// not finite, or the QR not converging).
    fn eigenvalues(
        &self,
        matrices: &[faer::MatRef<'_, f64>],
    ) -> Result<Vec<Option<Vec<c64>>>, BackendError>;
    /// `cpu` or `gpu`.
    fn name(&self) -> &'static str;
    /// What it runs on, for logs and the manifest (the adapter, or the thread count).
    fn device(&self) -> String;
}

/// (index in [`rcs_check_pairs`] order, L at the scan columns) of each of a case's scanned
/// RCS loops.
pub type ScanLoops = Vec<(usize, Vec<c64>)>;

/// One case's RCS loops for the loci scan, from its L(jω) at the scan's columns (the
/// values after the grid's, in [`PreparedCase::response_frequencies`] order): (index in
/// [`rcs_check_pairs`] order, the loop-at-a-time L at each column) for every pair whose axis
/// has a scan (Nz fires no jet and has none).
///
/// [`PreparedCase::response_frequencies`]: disperse_engine::analysis::PreparedCase::response_frequencies
pub fn scan_loops(df: &RcsDescribing, at_scan: &[LoopMatrix]) -> ScanLoops {
    rcs_check_pairs()
        .iter()
        .enumerate()
        .filter(|(_, (_, lp, _))| scan_values(df, lp.index()).is_some())
        .map(|(k, (_, lp, others))| {
            let l = at_scan
                .iter()
                .map(|m| schur_loop(m, lp.index(), others))
                .collect();
            (k, l)
        })
        .collect()
}

/// The loci scan of many cases' RCS loops ([`scan_loops`]) in one backend call: per case,
/// the flags of every pair in [`rcs_check_pairs`] order (empty where the pair has no scan),
/// for [`PreparedCase::finish_with_scan_flags`]; `None` for a case without loops.
///
/// [`PreparedCase::finish_with_scan_flags`]: disperse_engine::analysis::PreparedCase::finish_with_scan_flags
pub fn case_scan_flags(
    backend: &dyn Backend,
    cases: &[Option<(&RcsDescribing, &ScanLoops)>],
) -> Result<Vec<Option<Vec<Vec<u8>>>>, BackendError> {
    let pairs = rcs_check_pairs().len();
    let jobs: Vec<ScanJob<'_>> = cases
        .iter()
        .flatten()
        .flat_map(|(df, loops)| {
            loops.iter().map(|(k, l)| ScanJob {
                scan: scan_values(df, rcs_check_pairs()[*k].1.index()).expect("a scan axis"),
                l,
            })
        })
        .collect();
    let mut flags = if jobs.is_empty() {
        Vec::new()
    } else {
        backend.scan_flags(&jobs)?
    }
    .into_iter();
    Ok(cases
        .iter()
        .map(|case| {
            case.map(|(_, loops)| {
                let mut f = vec![Vec::new(); pairs];
                for (k, _) in loops {
                    f[*k] = flags.next().expect("one flag set per scan job");
                }
                f
            })
        })
        .collect())
}

/// `--backend`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BackendChoice {
    /// A hardware GPU adapter when one is present, else the CPU.
    Auto,
    Cpu,
    /// A GPU adapter with f64 shaders (software ones included); an error when there is none.
    Gpu,
    /// Any GPU adapter (software ones included), the responses in f32.
    GpuF32,
}

impl std::str::FromStr for BackendChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(BackendChoice::Auto),
            "cpu" => Ok(BackendChoice::Cpu),
            "gpu" => Ok(BackendChoice::Gpu),
            "gpu-f32" => Ok(BackendChoice::GpuF32),
            other => Err(format!(
                "unknown backend `{other}` (expected auto, cpu, gpu or gpu-f32)"
            )),
        }
    }
}

impl fmt::Display for BackendChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            BackendChoice::Auto => "auto",
            BackendChoice::Cpu => "cpu",
            BackendChoice::Gpu => "gpu",
            BackendChoice::GpuF32 => "gpu-f32",
        })
    }
}

/// The resolved backend: `None` is the CPU path.
pub enum Selected {
    Cpu,
    Gpu(Box<GpuBackend>),
}

/// Resolves `--backend`. `Auto` takes the first hardware adapter with f64 shaders and
/// otherwise the CPU, and says which on `log`; `Gpu` takes any adapter with f64 shaders,
/// software (Mesa lavapipe) included, and fails when none exists; `GpuF32` any adapter, with
/// f32 kernels.
pub fn select(choice: BackendChoice, log: &mut dyn FnMut(&str)) -> Result<Selected, BackendError> {
    match choice {
        BackendChoice::Cpu => Ok(Selected::Cpu),
        BackendChoice::Gpu => Ok(Selected::Gpu(Box::new(GpuBackend::new(true)?))),
        BackendChoice::GpuF32 => Ok(Selected::Gpu(Box::new(GpuBackend::with_precision(
            true,
            Precision::F32,
        )?))),
        BackendChoice::Auto => match GpuBackend::new(false) {
            Ok(g) => {
                log(&format!("backend: gpu ({})", g.adapter().describe()));
                Ok(Selected::Gpu(Box::new(g)))
            }
            Err(e) => {
                log(&format!("backend: cpu ({e})"));
                Ok(Selected::Cpu)
            }
        },
    }
}

/// Why a backend could not run.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    #[error("no usable GPU adapter: {0}")]
    NoAdapter(String),
    #[error("GPU device request failed on {adapter}: {message}")]
    Device { adapter: String, message: String },
    #[error("GPU execution failed: {0}")]
    Execution(String),
    #[error("batch too large for the GPU: {0}")]
    TooLarge(String),
}
