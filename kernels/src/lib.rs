//! Batched numeric stages of disperse behind one [`Backend`] trait: a rayon [`CpuBackend`]
//! and a wgpu [`GpuBackend`] (WGSL in `kernels/shaders/`), same inputs, same outputs.
//!
//! The batched stage is the loop-transfer frequency response: for each case of a batch,
//! L(jω) = −K(jω)·P(jω) (7×7, every loop open) at every frequency the case's analysis reads
//! on a fixed list: its analysis grid and, with the describing-function check, the columns of
//! the limit-cycle scan ([`disperse_engine::analysis::PreparedCase::response_frequencies`]). The stages before it (model build,
//! closed-loop eigenvalues, the grid) and after it (crossover refinement, margins, the
//! describing-function search) stay on the CPU, one case per rayon task; see
//! `disperse_sweeps::runner` for how a sweep pipelines them.

use std::fmt;

use disperse_engine::analysis::LoopMatrix;
use disperse_engine::fastresp::BlockResponse;

mod cpu;
mod gpu;

pub use cpu::CpuBackend;
pub use gpu::{AdapterSummary, GpuBackend, GpuTimings};

/// One case's part of a batch: its plant and controller responses (from
/// [`disperse_engine::analysis::CaseModel::responses`]) and the frequencies to evaluate.
#[derive(Clone, Copy)]
pub struct ResponseJob<'a> {
    pub plant: &'a BlockResponse,
    pub controller: &'a BlockResponse,
    pub grid: &'a [f64],
}

/// A batched evaluator of L(jω).
pub trait Backend: Send + Sync {
    /// L(jω) of every job at every point of its grid, in order.
    fn loop_responses(
        &self,
        jobs: &[ResponseJob<'_>],
    ) -> Result<Vec<Vec<LoopMatrix>>, BackendError>;
    /// `cpu` or `gpu`.
    fn name(&self) -> &'static str;
    /// What it runs on, for logs and the manifest (the adapter, or the thread count).
    fn device(&self) -> String;
}

/// `--backend`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BackendChoice {
    /// A hardware GPU adapter when one is present, else the CPU.
    Auto,
    Cpu,
    /// A GPU adapter (software ones included); an error when there is none.
    Gpu,
}

impl std::str::FromStr for BackendChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(BackendChoice::Auto),
            "cpu" => Ok(BackendChoice::Cpu),
            "gpu" => Ok(BackendChoice::Gpu),
            other => Err(format!(
                "unknown backend `{other}` (expected auto, cpu or gpu)"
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
/// software (Mesa lavapipe) included, and fails when none exists.
pub fn select(choice: BackendChoice, log: &mut dyn FnMut(&str)) -> Result<Selected, BackendError> {
    match choice {
        BackendChoice::Cpu => Ok(Selected::Cpu),
        BackendChoice::Gpu => Ok(Selected::Gpu(Box::new(GpuBackend::new(true)?))),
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
