//! The sweep runner: enumerate → build → analyse → write, resumable and shardable.
//!
//! The cases of a shard are cut into fixed batches of `batch_size` consecutive shard cases.
//! Batches are analysed in order, the cases of a batch in parallel on rayon (one case per
//! task, single-threaded linear algebra inside it) and two batches at a time, so that the
//! workers go on to the next batch's cases while the current one's last finish; a writer
//! thread turns each finished batch into Parquet parts and rewrites the manifest. At most four
//! batches are held in memory (two computing, one queued for the writer, one being written),
//! whatever the size of the sweep. With a GPU backend, a batch's closed-loop
//! eigenvalues and frequency responses are computed on the GPU between parallel stages on the
//! CPU (double-buffered over sub-batches; see `analyse_batch_gpu`).
//!
//! A batch's part files have fixed names, and the manifest, rewritten atomically after each
//! batch, lists the batches that are complete. After a kill at any moment, `--resume` keeps
//! exactly the listed batches and recomputes the others, overwriting any part a killed
//! process renamed into place before it could list it (the same case ids, the same numbers):
//! no case is lost and none is duplicated.

use std::collections::HashMap;
use std::fs;
use std::io;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::sync_channel;
use std::sync::{Arc, Mutex};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use disperse_engine::analysis::{
    analyze_case_with_df, model_case, AnalysisOptions, CaseAnalysis, ModelledCase, PreparedCase,
};
use disperse_engine::control::{design, Design};
use disperse_engine::input::{Doc, InputError};
use disperse_engine::limitcycle::{rcs_describing, rcs_describing_sampled, RcsDescribing};
use disperse_engine::plant::{mixing, DelayModel, PlantOptions};
use disperse_engine::vehicle::{builtin_text, parse_vehicle_doc, Vehicle};
use disperse_engine::zdomain::{analyze_case_z_with_df, SampledOptions};
use disperse_reports::results::{self, CaseRecord};
use rayon::prelude::*;

use crate::manifest::{self, Manifest, Part};
use crate::spec::{Modulators, TimeDomain};
use crate::{Model, Plan, Shard, Spec};

/// The built-in Shuttle dispersion sweep (`disperse sweep` without a spec).
pub const DEFAULT_SPEC_NAME: &str = "builtin:shuttle-dispersions";
pub const DEFAULT_SPEC: &str = include_str!("../specs/shuttle-dispersions.toml");

/// Why a run did not happen or did not finish.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A problem with the spec or the vehicle, found before any case runs.
    #[error(transparent)]
    Input(#[from] InputError),
    /// The output directory holds something this run must not touch or add to.
    #[error("{0}")]
    Refused(String),
    #[error("controller design at the nominal point failed: {0}")]
    Design(String),
    #[error("describing functions of the nominal vehicle: {0}")]
    Describing(String),
    /// The GPU backend failed (a device error, not a case's numbers): the batch in flight
    /// is not written; `--resume` (on any backend) completes the run.
    #[error(transparent)]
    Backend(#[from] disperse_kernels::BackendError),
    #[error(transparent)]
    Io(#[from] io::Error),
}

/// A spec ready to run: parsed, its vehicle read and every path checked.
pub struct Sweep {
    pub spec_file: String,
    pub spec_text: String,
    pub spec: Spec,
    pub plan: Plan,
    pub vehicle_sha256: String,
}

impl Sweep {
    /// Parses `text` (read from `file`), reads the vehicle it names (a path relative to the
    /// spec's directory, or `builtin:NAME`) and resolves every parameter path.
    pub fn load(file: &str, text: &str) -> Result<Sweep, RunError> {
        Sweep::from_spec(file, text, Spec::parse(file, text)?)
    }

    /// As [`load`](Self::load), from a spec already parsed from `text` (and possibly changed
    /// since, e.g. by a benchmark that sets its own case count).
    pub fn from_spec(file: &str, text: &str, spec: Spec) -> Result<Sweep, RunError> {
        let (vehicle_file, vehicle_text) = match spec.vehicle.strip_prefix("builtin:") {
            Some(name) => (spec.vehicle.clone(), builtin_text(name)?.to_owned()),
            None => {
                let base = Path::new(file).parent().unwrap_or(Path::new(""));
                let path = base.join(&spec.vehicle);
                let text = fs::read_to_string(&path).map_err(|e| {
                    let doc = Doc::parse(file, text).expect("parsed above");
                    let sweep = doc.root().table("sweep").expect("parsed above");
                    sweep.error(
                        "vehicle",
                        format!("cannot read vehicle file {}: {e}", path.display()),
                    )
                })?;
                (path.display().to_string(), text)
            }
        };
        let doc = Doc::parse(&vehicle_file, &vehicle_text)?;
        let vehicle = parse_vehicle_doc(&doc)?;
        let plan = spec.resolve(&vehicle)?;
        Ok(Sweep {
            spec_file: file.to_owned(),
            spec_text: text.to_owned(),
            spec,
            plan,
            vehicle_sha256: results::sha256_hex(vehicle_text.as_bytes()),
        })
    }

    /// The analysis options of a case vehicle.
    pub fn analysis_options(&self, v: &Vehicle) -> AnalysisOptions {
        let a = &self.spec.analysis;
        let mut o = AnalysisOptions {
            w_min_rad_s: a.w_min_rad_s,
            w_max_rad_s: a.w_max_rad_s,
            per_decade: a.per_decade,
            margin_delays: if a.exact_delays {
                DelayModel::Exact
            } else {
                DelayModel::Pade
            },
            ..AnalysisOptions::default()
        };
        if a.model == Model::Rigid {
            o.plant = Some(PlantOptions::rigid(
                v.options.rate_axes,
                v.options.turn_coordination,
            ));
            o.flex_filters = false;
        }
        o
    }

    /// The analysis of one case vehicle in the spec's domain (`tables` from
    /// [`Sweep::describing_tables`] for the limit-cycle check).
    pub fn analyse(
        &self,
        v: &Vehicle,
        design: &Design,
        opts: &AnalysisOptions,
        tables: Option<&RcsDescribing>,
    ) -> Result<CaseAnalysis, String> {
        match self.spec.analysis.domain {
            TimeDomain::S => {
                analyze_case_with_df(v, design, opts, tables).map_err(|e| e.to_string())
            }
            TimeDomain::Z => {
                let z = SampledOptions::from_vehicle(v);
                analyze_case_z_with_df(v, design, opts, &z, tables)
                    .map(|a| a.into_case_analysis())
                    .map_err(|e| e.to_string())
            }
        }
    }

    /// The describing-function tables the spec's limit-cycle check uses for vehicle `v`.
    pub fn describing_tables(&self, v: &Vehicle) -> Result<RcsDescribing, String> {
        tables_of(v, DfKind::of(&self.spec.analysis))
    }

    /// The analysis settings as recorded in the manifest.
    pub fn analysis_json(&self) -> serde_json::Value {
        let a = &self.spec.analysis;
        serde_json::json!({
            "model": a.model.name(),
            "delays": if a.exact_delays { "exact" } else { "pade" },
            "w_min_rad_s": a.w_min_rad_s,
            "w_max_rad_s": a.w_max_rad_s,
            "per_decade": a.per_decade,
            "describing_function": a.describing_function,
            "domain": a.domain.name(),
            "modulators": (a.domain == TimeDomain::Z).then_some(a.modulators.name()),
            "controller": "designed once at the nominal vehicle, held fixed",
        })
    }

    /// Cases per batch of a new run when none is asked for: 1,024 for the rigid model, whose
    /// cases take a fraction of a millisecond, so that the fixed costs of a batch's five files
    /// (creating and fsyncing them, some 70 column chunks to set up) weigh on a case a
    /// quarter as much; 256 for the flex model (a few seconds of a 2-core machine per batch), so
    /// that a stop or a kill waits for or loses little. Batches are encoded chunk by chunk
    /// ([`CHUNK_CASES`]), so the memory held does not grow with them.
    pub fn default_batch_size(&self) -> u64 {
        match self.spec.analysis.model {
            Model::Rigid => 1024,
            Model::Full => 256,
        }
    }

    /// Case `k` as the runner hands it to the writer, analysed without the
    /// describing-function check whatever the spec says (a run builds the check's tables once
    /// for all its cases); for benchmarks of the writer.
    pub fn record_without_df(&self, design: &Design, k: u64) -> CaseRecord {
        analyse_case(self, design, None, k).0
    }

    /// Column names of the swept parameters (their paths).
    pub fn param_names(&self) -> Vec<String> {
        self.spec
            .params
            .iter()
            .map(|p| p.path.as_str().to_owned())
            .collect()
    }
}

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub out: PathBuf,
    pub shard: Shard,
    pub resume: bool,
    /// Cases per batch of a new run (a resumed run keeps its manifest's).
    pub batch_size: u64,
    /// Worker threads (`None`: rayon's default, one per core).
    pub threads: Option<usize>,
    /// Evaluate the frequency responses on this GPU (`None`: on the CPU, fused with the
    /// rest of each case's analysis).
    pub gpu: Option<Arc<disperse_kernels::GpuBackend>>,
    /// Where the parts and the manifest are written ([`disperse_reports::storage::disk`];
    /// tests inject faults with a `FaultyDisk`).
    pub storage: Arc<dyn disperse_reports::storage::Storage>,
}

/// What the runner reports as it goes.
pub trait Progress: Sync {
    /// `done` of `planned` shard cases were already complete (resumed).
    fn start(&self, planned: u64, done: u64);
    /// `cases` more were written, `failed` of them failed.
    fn advance(&self, cases: u64, failed: u64);
    fn finish(&self);
}

/// Reports nothing.
pub struct Silent;

impl Progress for Silent {
    fn start(&self, _: u64, _: u64) {}
    fn advance(&self, _: u64, _: u64) {}
    fn finish(&self) {}
}

/// How a run ended.
#[derive(Debug, Clone)]
pub struct RunReport {
    pub manifest_path: PathBuf,
    pub manifest: Manifest,
    /// Cases computed by this process.
    pub computed: u64,
    /// Stopped early by the stop flag; the manifest says `interrupted`.
    pub interrupted: bool,
    /// The lock holder this run took over: a process that was killed while writing.
    pub lock_taken_over: Option<String>,
    /// This process's wall time and writer time, seconds.
    pub wall_s: f64,
    pub write_s: f64,
    /// CPU seconds of the writer thread.
    pub write_cpu_s: f64,
    pub analysis_s: f64,
}

/// CPU seconds of the calling thread (0 where the platform has no thread clock).
fn thread_cpu_s() -> f64 {
    #[cfg(unix)]
    {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: `ts` is a valid timespec to write to; the clock id is a constant.
        if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } == 0 {
            return ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9;
        }
    }
    0.0
}

fn now_unix() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// Describing-function tables per distinct jet logic. A case shares the nominal tables unless
/// its parameters change the jet mixing (thruster data, mass properties) or the modulators.
struct DfTables {
    kind: DfKind,
    nominal_key: Vec<u64>,
    nominal: Arc<RcsDescribing>,
    other: Mutex<HashMap<Vec<u64>, Arc<RcsDescribing>>>,
}

/// Distinct jet-logic settings kept; beyond that a case builds its own tables.
const DF_CACHE_ENTRIES: usize = 64;

fn jet_logic_key(v: &Vehicle, kind: DfKind) -> Result<Vec<u64>, String> {
    let mix = mixing(v).map_err(|e| e.to_string())?;
    let kj = &mix.kjmix;
    let mut key = Vec::with_capacity(kj.nrows() * kj.ncols() + 3);
    for j in 0..kj.ncols() {
        for i in 0..kj.nrows() {
            key.push(kj[(i, j)].to_bits());
        }
    }
    key.push(v.rcs.activation_threshold.to_bits());
    key.push(v.rcs.pwm_period_s.to_bits());
    key.push(v.rcs.pwm_min_on_time_s.to_bits());
    if kind == DfKind::ZSampling {
        // The modulators run at the sample period, and the search stops below its Nyquist.
        key.push(v.sampling.period_s.to_bits());
    }
    Ok(key)
}

/// Which describing functions a sweep's limit-cycle check uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum DfKind {
    /// Modulators at their own period, N(a, ω) (the s domain; z with `modulators = "own"`).
    Own,
    /// z domain, modulators tied to the sampling: N(a) of the period-averaged jet logic.
    ZSampling,
}

impl DfKind {
    fn of(a: &crate::spec::AnalysisSpec) -> DfKind {
        match (a.domain, a.modulators) {
            (TimeDomain::Z, Modulators::Sampling) => DfKind::ZSampling,
            _ => DfKind::Own,
        }
    }
}

/// The describing-function tables of a vehicle's RCS axes (its jet mixing and modulators), as
/// a sweep builds them.
pub fn describing_tables(v: &Vehicle) -> Result<RcsDescribing, String> {
    tables_of(v, DfKind::Own)
}

fn tables_of(v: &Vehicle, kind: DfKind) -> Result<RcsDescribing, String> {
    let mix = mixing(v).map_err(|e| e.to_string())?;
    match kind {
        DfKind::Own => rcs_describing(&mix, &v.rcs, &Default::default()),
        DfKind::ZSampling => {
            let z = SampledOptions::from_vehicle(v);
            z.validate().map_err(|e| e.to_string())?;
            rcs_describing_sampled(
                &mix,
                &v.rcs,
                z.sample_period_s,
                0.95 * z.nyquist_rad_s(),
                &Default::default(),
            )
        }
    }
    .map_err(|e| e.to_string())
}

impl DfTables {
    fn new(nominal: &Vehicle, kind: DfKind) -> Result<DfTables, String> {
        Ok(DfTables {
            kind,
            nominal_key: jet_logic_key(nominal, kind)?,
            nominal: Arc::new(tables_of(nominal, kind)?),
            other: Mutex::new(HashMap::new()),
        })
    }

    fn for_case(&self, v: &Vehicle) -> Result<Arc<RcsDescribing>, String> {
        let key = jet_logic_key(v, self.kind)?;
        if key == self.nominal_key {
            return Ok(self.nominal.clone());
        }
        if let Some(t) = self.other.lock().expect("not poisoned").get(&key) {
            return Ok(t.clone());
        }
        let t = Arc::new(tables_of(v, self.kind)?);
        let mut other = self.other.lock().expect("not poisoned");
        if other.len() < DF_CACHE_ENTRIES {
            other.insert(key, t.clone());
        }
        Ok(t)
    }
}

/// Analyses one case; a numerical failure or a panic becomes the case's error text.
fn analyse_case(
    sweep: &Sweep,
    design: &Design,
    df: Option<&DfTables>,
    k: u64,
) -> (CaseRecord, f64) {
    let t0 = Instant::now();
    let values = sweep.plan.values(k);
    let outcome = guarded(|| {
        let (v, opts, tables) = case_inputs(sweep, df, k, &values)?;
        sweep.analyse(&v, design, &opts, tables.as_deref())
    });
    let record = CaseRecord {
        case_id: k,
        values,
        outcome,
    };
    (record, t0.elapsed().as_secs_f64())
}

/// The vehicle, analysis options and describing-function tables of case `k`.
#[allow(clippy::type_complexity)]
fn case_inputs(
    sweep: &Sweep,
    df: Option<&DfTables>,
    k: u64,
    values: &[f64],
) -> Result<(Vehicle, AnalysisOptions, Option<Arc<RcsDescribing>>), String> {
    sweep.plan.check_values(values)?;
    let v = sweep.plan.vehicle(k);
    let opts = sweep.analysis_options(&v);
    let tables = match df {
        Some(df) => Some(
            df.for_case(&v)
                .map_err(|e| format!("describing functions: {e}"))?,
        ),
        None => None,
    };
    Ok((v, opts, tables))
}

/// Runs `f`, turning a panic into an error text.
fn guarded<T>(f: impl FnOnce() -> Result<T, String>) -> Result<T, String> {
    catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|panic| {
        let msg = panic
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| panic.downcast_ref::<&str>().copied())
            .unwrap_or("(no message)");
        Err(format!("internal error (panic): {msg}"))
    })
}

/// Chunks the CPU path computes at once (see `run`): two, so that the pool always has the
/// next chunk's cases to take up while the current one's last cases finish.
const CPU_CHUNKS_IN_FLIGHT: usize = 2;

/// Cases the CPU path computes and hands to the writer at a time: a batch (the cases of one
/// part per table) is cut into chunks of this many, so that the cases held in memory do not
/// grow with the batch size.
const CHUNK_CASES: usize = 256;

/// A computed chunk of a batch, on its way to the writer.
struct Chunk {
    batch: u64,
    records: Vec<CaseRecord>,
    analysis_s: f64,
    /// The batch's last chunk: with it the batch is complete.
    last: bool,
}

/// The chunks of batch `b` (its case ids `ids`), each with whether it is the last.
fn chunks_of(b: u64, ids: Vec<u64>) -> std::collections::VecDeque<(u64, Vec<u64>, bool)> {
    let n = ids.len().div_ceil(CHUNK_CASES).max(1);
    let mut ids = ids.into_iter();
    (0..n)
        .map(|i| (b, ids.by_ref().take(CHUNK_CASES).collect(), i + 1 == n))
        .collect()
}

/// The batch the writer is encoding, chunk by chunk.
struct OpenBatch {
    batch: u64,
    parts: results::BatchParts,
    cases: u64,
    failed: u64,
    first_case: u64,
    last_case: u64,
    analysis_s: f64,
    /// The writer's wall and CPU seconds on the chunks before the last.
    write_s: f64,
    write_cpu_s: f64,
}

impl OpenBatch {
    fn new(batch: u64, parts: results::BatchParts) -> OpenBatch {
        OpenBatch {
            batch,
            parts,
            cases: 0,
            failed: 0,
            first_case: 0,
            last_case: 0,
            analysis_s: 0.0,
            write_s: 0.0,
            write_cpu_s: 0.0,
        }
    }

    fn append(&mut self, records: &[CaseRecord], analysis_s: f64) -> io::Result<()> {
        if let (0, Some(r)) = (self.cases, records.first()) {
            self.first_case = r.case_id;
        }
        if let Some(r) = records.last() {
            self.last_case = r.case_id;
        }
        self.cases += records.len() as u64;
        self.failed += records.iter().filter(|r| r.outcome.is_err()).count() as u64;
        self.analysis_s += analysis_s;
        self.parts.append(records)
    }
}

/// Sub-batches a GPU batch is cut into, so that the GPU works on one while the pool prepares
/// the next and finishes the previous.
const GPU_STAGES: usize = 4;

/// A case prepared for the GPU: its parameter values, the prepared analysis (or its error)
/// and the CPU seconds spent so far.
type PreparedRow = (
    u64,
    Vec<f64>,
    Result<(PreparedCase, Option<Arc<RcsDescribing>>), String>,
    f64,
);

/// A batch with its closed-loop eigenvalues and frequency responses on the GPU: every case's
/// model and eigenvalue problems built on the pool, their eigenvalues in one backend call, the
/// grid they place on the pool, L(jω) on all the grids in backend calls, then each case
/// finished on the pool (margins, refinement, limit cycles). Results equal the CPU path's to
/// rounding.
///
/// Double-buffered: the batch is cut into [`GPU_STAGES`] sub-batches; while a thread waits on
/// the GPU for sub-batch i, the pool prepares i + 1 and finishes i − 1.
fn analyse_batch_gpu(
    pool: &rayon::ThreadPool,
    gpu: &disperse_kernels::GpuBackend,
    sweep: &Sweep,
    design: &Design,
    df: Option<&DfTables>,
    ids: &[u64],
) -> Result<Vec<(CaseRecord, f64)>, RunError> {
    use disperse_kernels::{Backend, ResponseJob};
    // Model and eigenvalue problems on the pool, every case's eigenvalues in one GPU call,
    // then the grid they place on the pool.
    let prepare = |ids: &[u64]| -> Result<Vec<PreparedRow>, RunError> {
        type Modelled = Result<(ModelledCase, Option<Arc<RcsDescribing>>), String>;
        let modelled: Vec<(u64, Vec<f64>, Modelled, f64)> = pool.install(|| {
            ids.par_iter()
                .map(|&k| {
                    let t0 = Instant::now();
                    let values = sweep.plan.values(k);
                    let m = guarded(|| {
                        let (v, opts, tables) = case_inputs(sweep, df, k, &values)?;
                        let m = model_case(&v, design, &opts).map_err(|e| e.to_string())?;
                        Ok((m, tables))
                    });
                    (k, values, m, t0.elapsed().as_secs_f64())
                })
                .collect()
        });
        let t0 = Instant::now();
        let matrices: Vec<_> = modelled
            .iter()
            .filter_map(|(_, _, m, _)| m.as_ref().ok())
            .flat_map(|(m, _)| m.core_matrices())
            .collect();
        // (On the pool: an f32 GPU leaves them to the CPU.)
        let mut eigenvalues = pool.install(|| gpu.eigenvalues(&matrices))?.into_iter();
        drop(matrices);
        let share = t0.elapsed().as_secs_f64() / modelled.len().max(1) as f64;
        let inputs: Vec<_> = modelled
            .into_iter()
            .map(|(k, values, m, secs)| {
                let ev: Option<Vec<_>> = m.as_ref().ok().map(|(m, _)| {
                    m.core_matrices()
                        .map(|_| eigenvalues.next().expect("one result per matrix"))
                        .collect()
                });
                (k, values, m, ev, secs)
            })
            .collect();
        Ok(pool.install(|| {
            inputs
                .into_par_iter()
                .map(|(k, values, m, ev, secs)| {
                    let t0 = Instant::now();
                    let p = m.and_then(|(m, tables)| {
                        guarded(|| {
                            let ev = ev.expect("eigenvalues of every modelled case");
                            let p = m.with_eigenvalues(ev).map_err(|e| e.to_string())?;
                            Ok((p, tables))
                        })
                    });
                    (k, values, p, secs + share + t0.elapsed().as_secs_f64())
                })
                .collect()
        }))
    };
    let finish = |rows: Vec<PreparedRow>,
                  responses: Vec<Vec<disperse_engine::analysis::LoopMatrix>>,
                  gpu_s: f64|
     -> Result<Vec<(CaseRecord, f64)>, RunError> {
        let mut responses = responses.into_iter();
        let inputs: Vec<_> = rows
            .into_iter()
            .map(|(k, values, p, secs)| {
                let l = p
                    .is_ok()
                    .then(|| responses.next().expect("one response per prepared case"));
                (k, values, p, l, secs)
            })
            .collect();
        // The loci scan of every RCS loop on the GPU: each loop's L at the scan columns (the
        // responses after the grid's, see `response_frequencies`) by Schur complements here,
        // the scan there; the searches then visit only the blocks it flags.
        let t0 = Instant::now();
        // (A prepared case is not Sync: what the Schur complements read is gathered first.)
        let scan_inputs: Vec<_> = inputs
            .iter()
            .map(|(_, _, p, l, _)| match (p, l) {
                (Ok((p, Some(df))), Some(l)) => Some((p.grid.len(), df.clone(), l)),
                _ => None,
            })
            .collect();
        let scan_loops: Vec<Option<disperse_kernels::ScanLoops>> = pool.install(|| {
            scan_inputs
                .par_iter()
                .map(|input| {
                    let (grid_len, df, l) = input.as_ref()?;
                    Some(disperse_kernels::scan_loops(df, l.get(*grid_len..)?))
                })
                .collect()
        });
        let cases: Vec<_> = scan_inputs
            .iter()
            .zip(&scan_loops)
            .map(|(input, loops)| Some((&*input.as_ref()?.1, loops.as_ref()?)))
            .collect();
        let per_case = pool.install(|| disperse_kernels::case_scan_flags(gpu, &cases))?;
        // The GPU time and the scan's, shared out evenly over the cases of the sub-batch.
        let share = (gpu_s + t0.elapsed().as_secs_f64()) / inputs.len().max(1) as f64;
        Ok(pool.install(|| {
            inputs
                .into_par_iter()
                .zip(per_case)
                .map(|((k, values, p, l, secs), flags)| {
                    let t0 = Instant::now();
                    let outcome = p.and_then(|(p, tables)| {
                        guarded(|| {
                            p.finish_with_scan_flags(l, tables.as_deref(), flags)
                                .map_err(|e| e.to_string())
                        })
                    });
                    let record = CaseRecord {
                        case_id: k,
                        values,
                        outcome,
                    };
                    (record, secs + share + t0.elapsed().as_secs_f64())
                })
                .collect()
        }))
    };
    let chunks: Vec<&[u64]> = ids.chunks(ids.len().div_ceil(GPU_STAGES).max(1)).collect();
    let mut out = Vec::with_capacity(ids.len());
    let mut current = chunks.first().map(|c| prepare(c)).transpose()?;
    let mut previous: Option<(Vec<PreparedRow>, Vec<Vec<_>>, f64)> = None;
    for i in 0..chunks.len() {
        let rows = current.take().expect("prepared sub-batch");
        // The analysis grid and, with the DF check, the scan frequencies of every RCS loop.
        let frequencies: Vec<Vec<f64>> = rows
            .iter()
            .filter_map(|(_, _, p, _)| p.as_ref().ok())
            .map(|(p, tables)| p.response_frequencies(tables.as_deref()))
            .collect();
        let jobs: Vec<ResponseJob<'_>> = rows
            .iter()
            .filter_map(|(_, _, p, _)| p.as_ref().ok())
            .zip(&frequencies)
            .map(|((p, _), w)| {
                let (plant, controller) = p.model.responses();
                ResponseJob {
                    plant,
                    controller,
                    grid: w,
                    f64_from: p.grid.len(),
                }
            })
            .collect();
        let (responses, next, finished) = std::thread::scope(|scope| {
            let on_gpu = scope.spawn(|| {
                let t0 = Instant::now();
                gpu.loop_responses(&jobs)
                    .map(|r| (r, t0.elapsed().as_secs_f64()))
            });
            let next = chunks.get(i + 1).map(|c| prepare(c)).transpose();
            let finished = previous.take().map(|(r, l, s)| finish(r, l, s));
            let responses = on_gpu
                .join()
                .unwrap_or_else(|p| std::panic::resume_unwind(p));
            (responses, next, finished)
        });
        drop(jobs);
        if let Some(finished) = finished {
            out.extend(finished?);
        }
        let (responses, gpu_s) = responses?;
        previous = Some((rows, responses, gpu_s));
        current = next?;
    }
    if let Some((r, l, s)) = previous {
        out.extend(finish(r, l, s)?);
    }
    Ok(out)
}

/// The manifest of a new run.
fn new_manifest(sweep: &Sweep, opts: &RunOptions, threads: usize) -> Manifest {
    let total = sweep.plan.cases();
    let now = now_unix();
    Manifest {
        format: manifest::FORMAT.to_owned(),
        schema_version: results::SCHEMA_VERSION,
        engine_version: env!("CARGO_PKG_VERSION").to_owned(),
        sampler_version: crate::sampler::SAMPLER_VERSION,
        spec: manifest::SpecInfo {
            name: sweep.spec.name.clone(),
            file: sweep.spec_file.clone(),
            sha256: results::sha256_hex(sweep.spec_text.as_bytes()),
            text: sweep.spec_text.clone(),
        },
        vehicle: manifest::VehicleInfo {
            source: sweep.spec.vehicle.clone(),
            name: sweep.plan.base_vehicle().name.clone(),
            sha256: sweep.vehicle_sha256.clone(),
        },
        cases_total: total,
        shard: manifest::ShardInfo {
            index: opts.shard.index,
            count: opts.shard.count,
        },
        cases_planned: opts.shard.len(total),
        cases_done: 0,
        cases_failed: 0,
        batch_size: opts.batch_size,
        status: "running".to_owned(),
        backend: manifest::BackendInfo {
            name: if opts.gpu.is_some() { "gpu" } else { "cpu" }.to_owned(),
            threads,
            adapter: opts.gpu.as_ref().map(|g| g.adapter().describe()),
        },
        parameters: sweep
            .spec
            .params
            .iter()
            .zip(sweep.plan.nominals())
            .map(|(p, &nominal)| manifest::ParameterInfo {
                path: p.path.as_str().to_owned(),
                nominal,
            })
            .collect(),
        analysis: sweep.analysis_json(),
        timings: manifest::Timings {
            started_unix_s: now,
            updated_unix_s: now,
            ..Default::default()
        },
        parts: Vec::new(),
    }
}

/// Checks what is already in `out` against this run: the same sweep (spec, vehicle, engine
/// and schema) and a compatible sharding. Returns this shard's manifest when resuming.
fn check_existing(opts: &RunOptions, fresh: &Manifest) -> Result<Option<Manifest>, RunError> {
    let own_path = manifest::manifest_path(&opts.out, opts.shard);
    let mut own = None;
    for (path, m) in manifest::read_all(&opts.out)? {
        let what = path.display();
        let same = [
            ("spec", m.spec.sha256 == fresh.spec.sha256),
            ("vehicle file", m.vehicle.sha256 == fresh.vehicle.sha256),
            ("engine version", m.engine_version == fresh.engine_version),
            (
                "sampler version",
                m.sampler_version == fresh.sampler_version,
            ),
            ("schema version", m.schema_version == fresh.schema_version),
        ];
        if let Some((differs, _)) = same.iter().find(|(_, ok)| !ok) {
            return Err(RunError::Refused(format!(
                "{}: holds results of a different sweep (its {differs} differs: spec `{}` from {}); use another --out directory",
                what, m.spec.name, m.spec.file
            )));
        }
        if m.shard.count != opts.shard.count {
            return Err(RunError::Refused(format!(
                "{what}: holds shard {}/{} of this sweep, which overlaps shard {} (cut into {} shards); use the same shard count, or another --out directory",
                m.shard.index, m.shard.count, opts.shard, opts.shard.count
            )));
        }
        if path == own_path {
            own = Some(m);
        }
    }
    match own {
        Some(m) if !opts.resume => Err(RunError::Refused(format!(
            "{}: {} already holds {} of {} cases of this run ({}); pass --resume to continue it, or choose another --out directory",
            own_path.display(),
            opts.out.display(),
            m.cases_done,
            m.cases_planned,
            m.status
        ))),
        Some(m) => {
            if m.batch_size == 0 {
                return Err(RunError::Refused(format!(
                    "{}: key `batch_size`: must be at least 1",
                    own_path.display()
                )));
            }
            Ok(Some(m))
        }
        None => Ok(None),
    }
}

/// What identifies a directory on its file system (device, inode); `None` off Unix.
fn dir_identity(dir: &Path) -> io::Result<Option<(u64, u64)>> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        let md = fs::metadata(dir)?;
        Ok(Some((md.dev(), md.ino())))
    }
    #[cfg(not(unix))]
    {
        let _ = dir;
        Ok(None)
    }
}

/// Fails when the output directory was removed (or replaced) after the run started: its
/// earlier parts are gone, and writing on would list parts that no longer exist.
fn same_directory(out: &Path, identity: Option<(u64, u64)>) -> io::Result<()> {
    let now = dir_identity(out).ok().flatten();
    if identity.is_some() && now != identity {
        return Err(io::Error::new(
            io::ErrorKind::NotFound,
            format!(
                "{} was removed or replaced while the sweep was writing to it; the parts written \
                 before are lost: start the sweep again",
                out.display()
            ),
        ));
    }
    Ok(())
}

/// Removes temporary files a killed process of this shard left behind.
/// Writes one part, idempotently: a part file already there (a run killed after the rename,
/// before its manifest listed it) with the same content is kept as it is; with other content
/// it is an error, never overwritten. A part the manifest recorded but that is damaged is
/// rewritten only with the content it recorded.
fn write_part(
    storage: &dyn disperse_reports::storage::Storage,
    out: &Path,
    rel: &str,
    bytes: &[u8],
    rows: usize,
    recorded: &HashMap<String, String>,
) -> io::Result<manifest::PartFile> {
    let part = results::part_file(rel, bytes, rows);
    let sha = &part.sha256;
    let path = out.join(rel);
    let differs = |what: &str, other: &str| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!(
                "{}: the recomputed part has SHA-256 {sha}, {what} {other}: the same spec, shard \
                 and batch must give the same bytes; refusing to overwrite (was the engine or its \
                 input changed under this directory?)",
                path.display()
            ),
        )
    };
    match recorded.get(rel) {
        Some(want) if want != sha => return Err(differs("but the manifest recorded", want)),
        Some(_) => {}
        None => {
            if let Ok((_, existing)) = results::hash_file(&path) {
                if existing != *sha {
                    return Err(differs("but the file there has", &existing));
                }
                return Ok(part);
            }
        }
    }
    results::write_part_bytes(storage, out, part, bytes)
}

fn remove_stale_temporaries(out: &Path, shard: Shard) -> io::Result<()> {
    let prefix = format!("part-s{}of{}-", shard.index, shard.count);
    for table in results::TABLES {
        remove_files_named(&out.join(table), |n| {
            n.starts_with(&prefix) && n.contains(".parquet.tmp-")
        })?;
    }
    let own = manifest::manifest_path(out, shard);
    let prefix = format!("{}.tmp-", own.file_name().unwrap().to_string_lossy());
    remove_files_named(out, |n| n.starts_with(&prefix))?;
    // Temporaries of part records (the directory is this shard's own).
    remove_files_named(&manifest::records_dir(&own), |n| n.contains(".json.tmp-"))
}

/// Removes the files of `dir` whose names satisfy `stale`; a missing directory has none.
fn remove_files_named(dir: &Path, stale: impl Fn(&str) -> bool) -> io::Result<()> {
    let Ok(entries) = fs::read_dir(dir) else {
        return Ok(());
    };
    for entry in entries {
        let path = entry?.path();
        if path
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(&stale)
        {
            fs::remove_file(&path)?;
        }
    }
    Ok(())
}

/// Whether the part records since the manifest was last written are due to be taken into it:
/// when they reach an eighth of the parts it lists (at least 8), so that over a run of n
/// batches the manifest is rewritten O(log n) times and each part is written into it about
/// nine times in all (each rewrite 9/8 the size of the last), instead of n/2 times with a
/// rewrite per batch.
fn consolidation_due(records: u64, listed: u64) -> bool {
    records * 8 >= listed.max(64)
}

/// Runs (or resumes) a sweep into `opts.out`. Stops cleanly after the batches in flight (two
/// at most) when `stop` becomes true.
pub fn run(
    sweep: &Sweep,
    opts: &RunOptions,
    stop: &AtomicBool,
    progress: &dyn Progress,
) -> Result<RunReport, RunError> {
    let started = Instant::now();
    if opts.gpu.is_some() && sweep.spec.analysis.domain == TimeDomain::Z {
        return Err(RunError::Refused(
            "the z-domain analysis runs on the CPU only: use --backend cpu (or auto)".into(),
        ));
    }
    let pool = {
        let mut b = rayon::ThreadPoolBuilder::new();
        if let Some(n) = opts.threads {
            b = b.num_threads(n);
        }
        b.build()
            .map_err(|e| RunError::Io(io::Error::other(e.to_string())))?
    };
    let threads = pool.current_num_threads();
    fs::create_dir_all(&opts.out)
        .map_err(|e| io::Error::new(e.kind(), format!("creating {}: {e}", opts.out.display())))?;
    let lock = crate::lock::acquire(&opts.out, opts.shard).map_err(|e| match e {
        crate::lock::LockError::Held { path, holder } => RunError::Refused(format!(
            "{} is being written by {holder} (lock {}); one process per shard: wait for it, \
             or stop it and `--resume`",
            opts.out.display(),
            path.display()
        )),
        crate::lock::LockError::Io(e) => RunError::Io(e),
    })?;
    let identity = dir_identity(&opts.out)?;
    let fresh = new_manifest(sweep, opts, threads);
    let mut m = match check_existing(opts, &fresh)? {
        Some(mut old) => {
            old.backend = fresh.backend.clone();
            old
        }
        None => fresh,
    };
    m.timings.sessions += 1;
    m.status = "running".to_owned();
    remove_stale_temporaries(&opts.out, opts.shard)?;

    // Keep only listed batches whose files are all present with their recorded length and
    // SHA-256; a damaged part is recomputed, and must come out with the hash its manifest
    // recorded (the same spec, shard and batch always give the same bytes).
    let mut recorded: HashMap<String, String> = HashMap::new();
    m.parts.retain(|p| {
        let intact = p.files.len() == results::TABLES.len()
            && p.files.iter().all(|f| {
                results::hash_file(&opts.out.join(&f.path))
                    .is_ok_and(|(bytes, sha)| bytes == f.bytes && sha == f.sha256)
            });
        if !intact {
            recorded.extend(p.files.iter().map(|f| (f.path.clone(), f.sha256.clone())));
        }
        intact
    });
    m.cases_done = m.parts.iter().map(|p| p.cases).sum();
    m.cases_failed = m.parts.iter().map(|p| p.failed).sum();
    let manifest_path = manifest::manifest_path(&opts.out, opts.shard);
    manifest::write_consolidated(&*opts.storage, &manifest_path, &m)?;

    let batch = m.batch_size;
    let planned = m.cases_planned;
    let n_batches = planned.div_ceil(batch);
    let done: std::collections::HashSet<u64> = m.parts.iter().map(|p| p.batch).collect();
    let pending: Vec<u64> = (0..n_batches).filter(|b| !done.contains(b)).collect();
    progress.start(planned, m.cases_done);

    let nominal = sweep.plan.base_vehicle();
    let design = design(nominal).map_err(|e| RunError::Design(e.to_string()))?;
    let df = if sweep.spec.analysis.describing_function {
        Some(
            DfTables::new(nominal, DfKind::of(&sweep.spec.analysis))
                .map_err(RunError::Describing)?,
        )
    } else {
        None
    };
    let params = sweep.param_names();
    let storage = opts.storage.clone();
    let domain = sweep.spec.analysis.domain.name();
    let shard = opts.shard;
    let total = sweep.plan.cases();
    let out = opts.out.clone();

    // Writer thread: Parquet parts and the manifest, one chunk behind the analysis. Each
    // chunk's cases are encoded into their batch's parts as it arrives (and dropped); the
    // batch is written and committed with its last chunk.
    let (tx, rx) = sync_channel::<Chunk>(1);
    let writer_failed = AtomicBool::new(false);
    let session_wall = started;
    let result = std::thread::scope(|scope| {
        let writer = scope.spawn(|| -> Result<(Manifest, f64, f64, u64), io::Error> {
            let mut m = m;
            let mut write_s = 0.0;
            let mut computed = 0u64;
            let mut last_update = started;
            // A failed write stops the run. A directory removed between the check and the
            // write fails the write (ENOENT): name the cause, not its symptom.
            let fail = |e: io::Error| {
                writer_failed.store(true, Ordering::SeqCst);
                same_directory(&out, identity).err().unwrap_or(e)
            };
            let mut write_cpu_s = 0.0;
            // Part records written since the manifest was.
            let mut unconsolidated = 0u64;
            // The batch being encoded; one the analysis left unfinished is not written.
            let mut open: Option<OpenBatch> = None;
            for chunk in rx {
                let t0 = Instant::now();
                let cpu0 = thread_cpu_s();
                let b = chunk.batch;
                if open.as_ref().is_none_or(|o| o.batch != b) {
                    // Chunks come in case order, a batch's last before the next batch's first.
                    debug_assert!(open.is_none(), "batch {b} began before the last one ended");
                    match results::BatchParts::new(&params, domain) {
                        Ok(parts) => open = Some(OpenBatch::new(b, parts)),
                        Err(e) => return Err(fail(e)),
                    }
                }
                let o = open.as_mut().expect("opened above");
                if let Err(e) = o.append(&chunk.records, chunk.analysis_s) {
                    return Err(fail(e));
                }
                drop(chunk.records);
                if !chunk.last {
                    // Counted with the batch, when it is committed.
                    o.write_s += t0.elapsed().as_secs_f64();
                    o.write_cpu_s += thread_cpu_s() - cpu0;
                    continue;
                }
                let o = open.take().expect("opened above");
                let (cases, failed, analysis_s) = (o.cases, o.failed, o.analysis_s);
                let (appending_s, appending_cpu_s) = (o.write_s, o.write_cpu_s);
                let (first_case, last_case) = (o.first_case, o.last_case);
                let written = (|| -> io::Result<Vec<manifest::PartFile>> {
                    same_directory(&out, identity)?;
                    let mut files = Vec::with_capacity(results::TABLES.len());
                    for (table, bytes, rows) in o.parts.finish()? {
                        let rel = manifest::part_path(table, shard, b);
                        files.push(write_part(&*storage, &out, &rel, &bytes, rows, &recorded)?);
                    }
                    Ok(files)
                })();
                let files = match written {
                    Ok(f) => f,
                    Err(e) => return Err(fail(e)),
                };
                let part = Part {
                    batch: b,
                    first_case,
                    last_case,
                    cases,
                    failed,
                    files,
                };
                let committed = same_directory(&out, identity).and_then(|()| {
                    manifest::write_part_record(&*opts.storage, &manifest_path, &part)
                });
                if let Err(e) = committed {
                    return Err(fail(e));
                }
                unconsolidated += 1;
                let at = m.parts.partition_point(|p| p.batch < b);
                m.parts.insert(at, part);
                m.cases_done += cases;
                m.cases_failed += failed;
                computed += cases;
                m.timings.analysis_s += analysis_s;
                let dt = appending_s + t0.elapsed().as_secs_f64();
                write_s += dt;
                m.timings.write_s += dt;
                m.timings.wall_s += last_update.elapsed().as_secs_f64();
                last_update = Instant::now();
                m.timings.updated_unix_s = now_unix();
                let t1 = Instant::now();
                if consolidation_due(unconsolidated, m.parts.len() as u64) {
                    if let Err(e) = same_directory(&out, identity).and_then(|()| {
                        manifest::write_consolidated(&*opts.storage, &manifest_path, &m)
                    }) {
                        return Err(fail(e));
                    }
                    unconsolidated = 0;
                }
                let dt = t1.elapsed().as_secs_f64();
                write_s += dt;
                m.timings.write_s += dt;
                let cpu = appending_cpu_s + thread_cpu_s() - cpu0;
                write_cpu_s += cpu;
                m.timings.write_cpu_s += cpu;
                progress.advance(cases, failed);
            }
            Ok((m, write_s, write_cpu_s, computed))
        });

        let mut analysis_total = 0.0;
        let mut backend_error = None;
        // Shard case j is sweep case index + j·count.
        let batch_ids = |b: u64| -> Vec<u64> {
            (b * batch..((b + 1) * batch).min(planned))
                .map(|j| shard.index + j * shard.count)
                .filter(|&k| k < total)
                .collect()
        };
        let halted = || stop.load(Ordering::SeqCst) || writer_failed.load(Ordering::SeqCst);
        // Hands a computed chunk of batch `b` to the writer (`last`: the batch's last); false
        // when the writer has stopped.
        let mut hand_over = |b: u64, computed: Vec<(CaseRecord, f64)>, last: bool| {
            let secs: f64 = computed.iter().map(|c| c.1).sum();
            analysis_total += secs;
            let records = computed.into_iter().map(|c| c.0).collect();
            tx.send(Chunk {
                batch: b,
                records,
                analysis_s: secs,
                last,
            })
            .is_ok()
        };
        match &opts.gpu {
            None => {
                // Two chunks in flight on the pool: the next one starts as soon as a worker
                // runs out of the current one's cases (rayon's workers take their own work
                // before the queued chunk), so no core waits at a chunk's end while the
                // other finishes its last case or yields to the writer. Each chunk's records
                // are collected on their own, in case order: the parts are the same. A stop
                // lets the batches begun finish (two at most) and begins no other.
                let (design, df) = (&design, df.as_ref());
                pool.in_place_scope(|scope| {
                    let mut in_flight = std::collections::VecDeque::new();
                    let mut next = pending.iter();
                    let mut chunks = std::collections::VecDeque::new();
                    loop {
                        while in_flight.len() < CPU_CHUNKS_IN_FLIGHT {
                            if chunks.is_empty() {
                                if halted() {
                                    break;
                                }
                                let Some(&b) = next.next() else { break };
                                chunks = chunks_of(b, batch_ids(b));
                            }
                            let Some((b, ids, last)) = chunks.pop_front() else {
                                break;
                            };
                            let (done, result) = sync_channel(1);
                            scope.spawn(move |_| {
                                let computed: Vec<(CaseRecord, f64)> = ids
                                    .par_iter()
                                    .map(|&k| analyse_case(sweep, design, df, k))
                                    .collect();
                                // The receiver is gone only if the writer failed.
                                let _ = done.send(computed);
                            });
                            in_flight.push_back((b, last, result));
                        }
                        let Some((b, last, result)) = in_flight.pop_front() else {
                            break;
                        };
                        let computed = result.recv().expect("a started chunk is computed");
                        if writer_failed.load(Ordering::SeqCst) || !hand_over(b, computed, last) {
                            break;
                        }
                    }
                });
            }
            Some(gpu) => {
                for &b in &pending {
                    if halted() {
                        break;
                    }
                    let ids = batch_ids(b);
                    match analyse_batch_gpu(&pool, gpu, sweep, &design, df.as_ref(), &ids) {
                        Ok(c) => {
                            if !hand_over(b, c, true) {
                                break;
                            }
                        }
                        Err(e) => {
                            backend_error = Some(e);
                            break;
                        }
                    }
                }
            }
        }
        drop(tx);
        let joined = writer.join().expect("writer thread does not panic");
        joined.map(|w| (w, analysis_total, backend_error))
    });
    let ((mut m, write_s, write_cpu_s, computed), analysis_s, backend_error) = result?;
    if let Some(e) = backend_error {
        // What the writer finished stays listed; the manifest says where the run stopped.
        m.status = "interrupted".to_owned();
        m.timings.updated_unix_s = now_unix();
        manifest::write_consolidated(&*opts.storage, &manifest_path, &m)?;
        return Err(e);
    }
    let interrupted = m.cases_done < m.cases_planned;
    m.status = if interrupted {
        "interrupted"
    } else {
        "complete"
    }
    .to_owned();
    m.timings.updated_unix_s = now_unix();
    manifest::write_consolidated(&*opts.storage, &manifest_path, &m)?;
    progress.finish();
    Ok(RunReport {
        manifest_path,
        manifest: m,
        computed,
        interrupted,
        lock_taken_over: lock.taken_over.clone(),
        wall_s: session_wall.elapsed().as_secs_f64(),
        write_s,
        write_cpu_s,
        analysis_s,
    })
}
