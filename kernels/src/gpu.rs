//! The wgpu backend: L(jω) of a batch by the compute shader `shaders/loop_response.wgsl`, and
//! the describing-function loci scan, in f64 where the adapter has `SHADER_F64` (with the
//! eigenvalues on the GPU too), otherwise in f32 (the same shaders with f32 for f64, the scan
//! widening its boxes for f32's rounding; the eigenvalues and the scan's columns of L, which
//! the limit-cycle search needs exact, stay on the CPU).

use std::sync::Mutex;
use std::time::{Duration, Instant};

use disperse_engine::analysis::LoopMatrix;
use disperse_engine::fastresp::FlatResponse;
use faer::c64;

use crate::{Backend, BackendError, CpuBackend, Precision, ResponseJob};

const SHADER: &str = include_str!("../shaders/loop_response.wgsl");
const SCAN_SHADER: &str = include_str!("../shaders/df_scan.wgsl");
const EIGEN_SHADER: &str = include_str!("../shaders/eigenvalues.wgsl");
const WORKGROUP: u32 = 64;
/// f64 per task of output: 7×7 complex.
const OUT_PER_TASK: usize = 98;
/// Loop iterations one invocation of a kernel may run on a software adapter, by the host's
/// count of them (each loop entered counts once more than its iterations). Mesa's llvmpipe
/// silently stops an invocation after 65,535 counted its own way, which the counts do not
/// follow exactly: the eigenvalue kernel's bounds still gave right results at 55,000 and not
/// at 60,000, so 40,000 leaves a margin. Hardware adapters have no such limit.
pub(crate) const SOFTWARE_LOOP_BUDGET: u64 = 40_000;

/// The adapter a [`GpuBackend`] runs on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AdapterSummary {
    pub name: String,
    /// `Vulkan`, `Metal`, …
    pub api: String,
    /// `DiscreteGpu`, `IntegratedGpu`, `VirtualGpu`, `Cpu` (software), `Other`.
    pub device_type: String,
    pub driver: String,
    /// The kernels' floating-point width.
    pub precision: Precision,
}

impl AdapterSummary {
    fn of(info: &wgpu::AdapterInfo, precision: Precision) -> AdapterSummary {
        AdapterSummary {
            precision,
            name: info.name.clone(),
            api: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: [info.driver.as_str(), info.driver_info.as_str()]
                .iter()
                .filter(|s| !s.is_empty())
                .copied()
                .collect::<Vec<_>>()
                .join(" "),
        }
    }

    /// One line: name, API, type and driver.
    pub fn describe(&self) -> String {
        format!(
            "{} via {}, {}, {}, {} shaders",
            self.name,
            self.api,
            self.device_type,
            self.driver,
            self.precision.name()
        )
    }
}

/// Where a GPU batch spent its time (accumulated over every call since the last
/// [`GpuBackend::take_timings`]).
#[derive(Debug, Default, Clone, Copy)]
pub struct GpuTimings {
    /// Flattening the responses and building the task arrays on the CPU.
    pub pack: Duration,
    /// Host → device copies.
    pub upload: Duration,
    /// Submission to completion of the compute passes.
    pub kernels: Duration,
    /// Device → host copies and unpacking.
    pub download: Duration,
    pub tasks: u64,
    /// (RCS loop, block of scan rows) invocations of the loci scan.
    pub scan_tasks: u64,
    /// Matrices whose eigenvalues were computed.
    pub eigen_problems: u64,
    pub dispatches: u64,
}

impl std::ops::AddAssign for GpuTimings {
    fn add_assign(&mut self, t: GpuTimings) {
        self.pack += t.pack;
        self.upload += t.upload;
        self.kernels += t.kernels;
        self.download += t.download;
        self.tasks += t.tasks;
        self.scan_tasks += t.scan_tasks;
        self.eigen_problems += t.eigen_problems;
        self.dispatches += t.dispatches;
    }
}

/// L(jω) on a wgpu adapter with f64 shaders.
pub struct GpuBackend {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    pipeline: wgpu::ComputePipeline,
    /// The describing-function loci scan (`shaders/df_scan.wgsl`, see `gpu_scan`).
    pub(crate) scan_pipeline: wgpu::ComputePipeline,
    /// Closed-loop eigenvalues (`shaders/eigenvalues.wgsl`, see `gpu_eigen`); f64 only.
    pub(crate) eigen_pipeline: Option<wgpu::ComputePipeline>,
    adapter: AdapterSummary,
    /// A software adapter (Mesa's llvmpipe), whose invocations run a limited number of loop
    /// iterations (see `gpu_eigen`).
    pub(crate) software: bool,
    /// Largest storage binding, bytes.
    pub(crate) max_binding: u64,
    /// Whether the response and scan kernels refuse work over [`SOFTWARE_LOOP_BUDGET`] on a
    /// software adapter (always, except in the test that shows what the refusal prevents).
    pub(crate) loop_guard: bool,
    pub(crate) timings: Mutex<GpuTimings>,
}

impl std::fmt::Debug for GpuBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuBackend")
            .field("adapter", &self.adapter)
            .field("max_binding", &self.max_binding)
            .finish()
    }
}

impl GpuBackend {
    /// Opens the best adapter with `SHADER_F64` for f64 kernels: a discrete GPU before an
    /// integrated one before a virtual one; software adapters (Mesa lavapipe) only with
    /// `allow_software`.
    pub fn new(allow_software: bool) -> Result<GpuBackend, BackendError> {
        GpuBackend::with_precision(allow_software, Precision::F64)
    }

    /// [`new`](Self::new) with the kernels' precision chosen: `F32` runs on any adapter (for
    /// GPUs without f64 shaders or with a small fraction of their f32 rate in f64).
    pub fn with_precision(
        allow_software: bool,
        precision: Precision,
    ) -> Result<GpuBackend, BackendError> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
        let mut seen = Vec::new();
        let mut best: Option<(u8, wgpu::Adapter)> = None;
        for a in adapters {
            let info = a.get_info();
            let rank = match info.device_type {
                wgpu::DeviceType::DiscreteGpu => 0,
                wgpu::DeviceType::IntegratedGpu => 1,
                wgpu::DeviceType::VirtualGpu => 2,
                wgpu::DeviceType::Other => 3,
                wgpu::DeviceType::Cpu => 4,
            };
            let f64_ok = a.features().contains(wgpu::Features::SHADER_F64);
            let why_not = if !f64_ok && precision == Precision::F64 {
                Some("no SHADER_F64")
            } else if rank == 4 && !allow_software {
                Some("software rasteriser")
            } else {
                None
            };
            seen.push(format!(
                "{} ({:?}, {:?}{}){}",
                info.name,
                info.backend,
                info.device_type,
                if f64_ok { ", f64" } else { "" },
                why_not.map(|w| format!(": {w}")).unwrap_or_default()
            ));
            if why_not.is_none() && best.as_ref().is_none_or(|(r, _)| rank < *r) {
                best = Some((rank, a));
            }
        }
        let Some((_, adapter)) = best else {
            let found = if seen.is_empty() {
                "no adapters found (is a Vulkan driver installed? Mesa's software one is the \
                 Debian package mesa-vulkan-drivers)"
                    .to_string()
            } else {
                format!("adapters found: {}", seen.join("; "))
            };
            return Err(BackendError::NoAdapter(found));
        };
        let summary = AdapterSummary::of(&adapter.get_info(), precision);
        let software = adapter.get_info().device_type == wgpu::DeviceType::Cpu;
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("disperse"),
            required_features: match precision {
                Precision::F64 => wgpu::Features::SHADER_F64,
                Precision::F32 => wgpu::Features::empty(),
            },
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| BackendError::Device {
            adapter: summary.name.clone(),
            message: e.to_string(),
        })?;
        let compile = |name: &str, source: &str| {
            let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(name),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            });
            let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(name),
                layout: None,
                module: &module,
                entry_point: Some("main"),
                compilation_options: Default::default(),
                cache: None,
            });
            match pollster::block_on(scope.pop()) {
                Some(e) => Err(BackendError::Device {
                    adapter: summary.name.clone(),
                    message: format!("compiling {name}: {e}"),
                }),
                None => Ok(pipeline),
            }
        };
        let (pipeline, scan_pipeline, eigen_pipeline) = match precision {
            Precision::F64 => (
                compile("loop_response.wgsl", SHADER)?,
                compile("df_scan.wgsl", SCAN_SHADER)?,
                Some(compile(
                    "eigenvalues.wgsl",
                    &EIGEN_SHADER.replace(
                        "@workgroup_size(32)",
                        &format!("@workgroup_size({})", crate::gpu_eigen::workgroup(software)),
                    ),
                )?),
            ),
            // The response shader uses f64 only as its real type (no f64-only constants), so
            // its f32 form is the same text with f32 for f64.
            Precision::F32 => (
                compile("loop_response.wgsl (f32)", &SHADER.replace("f64", "f32"))?,
                compile(
                    "df_scan.wgsl (f32)",
                    &crate::gpu_scan::f32_scan_shader(SCAN_SHADER),
                )?,
                None,
            ),
        };
        let max_binding = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        Ok(GpuBackend {
            device,
            queue,
            pipeline,
            scan_pipeline,
            eigen_pipeline,
            adapter: summary,
            software,
            max_binding,
            loop_guard: true,
            timings: Mutex::new(GpuTimings::default()),
        })
    }

    /// The same backend without the response and scan kernels' check of a software
    /// adapter's loop limit: results there may then be silently cut short. Only for the
    /// test that shows the check is needed.
    #[doc(hidden)]
    pub fn without_software_loop_guard(mut self) -> GpuBackend {
        self.loop_guard = false;
        self
    }

    /// Whether a kernel whose invocations each run up to `iterations` loop iterations
    /// must be refused here (a software adapter's limit).
    pub(crate) fn over_loop_limit(&self, iterations: u64) -> bool {
        self.software && self.loop_guard && iterations > SOFTWARE_LOOP_BUDGET
    }

    pub fn adapter(&self) -> &AdapterSummary {
        &self.adapter
    }

    /// The time split accumulated since the last call, reset.
    pub fn take_timings(&self) -> GpuTimings {
        std::mem::take(&mut *self.timings.lock().unwrap_or_else(|e| e.into_inner()))
    }

    /// Adds one call's time split to the accumulated one.
    pub(crate) fn record(&self, t: GpuTimings) {
        *self.timings.lock().unwrap_or_else(|e| e.into_inner()) += t;
    }

    /// Runs one group of cases whose inputs fit in single bindings.
    fn run_group(&self, group: &Packed, t: &mut GpuTimings) -> Result<Vec<f64>, BackendError> {
        let ntasks = group.task_case.len();
        let real = self.adapter.precision.bytes() as u64;
        let scratch_bytes = group.scratch_len as u64 * real;
        let per_dispatch = (self.max_binding / scratch_bytes.max(1))
            .min(self.max_binding / (OUT_PER_TASK as u64 * real))
            .min(65_535 * u64::from(WORKGROUP))
            .min(ntasks as u64) as usize;
        if per_dispatch == 0 {
            return Err(BackendError::TooLarge(format!(
                "one task needs {scratch_bytes} bytes of working memory, the adapter binds at \
                 most {}",
                self.max_binding
            )));
        }
        let iterations = group.workgroup_loop_bound();
        if self.over_loop_limit(iterations) {
            return Err(BackendError::TooLarge(format!(
                "the frequency response of this model takes up to {iterations} loop iterations \
                 per invocation, more than the {SOFTWARE_LOOP_BUDGET} a software adapter's \
                 invocation may run (llvmpipe stops it silently); use the CPU backend"
            )));
        }
        let t0 = Instant::now();
        let ints = self.storage_buffer("ints", &bytes_u32(&group.ints));
        let reals = self.storage_buffer("reals", &self.real_bytes(&group.reals));
        let cases = self.storage_buffer("cases", &bytes_u32(&group.cases));
        let task_case = self.storage_buffer("task_case", &bytes_u32(&group.task_case));
        let taskf = self.storage_buffer("taskf", &self.real_bytes(&group.taskf));
        let (out, readback) =
            self.result_buffers("out", per_dispatch as u64 * OUT_PER_TASK as u64 * real);
        let scratch = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("scratch"),
            size: (per_dispatch as u64 * scratch_bytes).max(8),
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        let params = self.params_buffer("params");
        let bind = self.bind_in_order(
            &self.pipeline,
            "loop_response",
            &[
                &ints, &reals, &cases, &task_case, &taskf, &out, &scratch, &params,
            ],
        );
        t.upload += t0.elapsed();

        let mut result = vec![0.0f64; ntasks * OUT_PER_TASK];
        let mut task0 = 0usize;
        while task0 < ntasks {
            let n = per_dispatch.min(ntasks - task0);
            let p = [
                ntasks as u32,
                group.scratch_len,
                group.taskf_stride,
                n as u32,
                task0 as u32,
                0,
                0,
                0,
            ];
            self.queue.write_buffer(&params, 0, &bytes_u32(&p));
            let bytes = n as u64 * OUT_PER_TASK as u64 * real;
            let dispatch = Dispatch {
                pipeline: &self.pipeline,
                bind: &bind,
                workgroups: (n as u32).div_ceil(WORKGROUP),
                out: &out,
                readback: &readback,
                bytes,
            };
            let dst = &mut result[task0 * OUT_PER_TASK..(task0 + n) * OUT_PER_TASK];
            self.run_dispatch(&dispatch, t, |view| {
                read_reals(view, self.adapter.precision, dst);
            })?;
            task0 += n;
        }
        t.tasks += ntasks as u64;
        Ok(result)
    }
}

/// One dispatch of a compute pipeline whose results are read back.
pub(crate) struct Dispatch<'a> {
    pub pipeline: &'a wgpu::ComputePipeline,
    pub bind: &'a wgpu::BindGroup,
    pub workgroups: u32,
    /// The storage buffer the shader writes, and the mappable buffer it is copied to.
    pub out: &'a wgpu::Buffer,
    pub readback: &'a wgpu::Buffer,
    /// Bytes of `out` to read back.
    pub bytes: u64,
}

impl GpuBackend {
    /// A storage buffer holding `contents`.
    pub(crate) fn storage_buffer(&self, label: &str, contents: &[u8]) -> wgpu::Buffer {
        use wgpu::util::DeviceExt;
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            })
    }

    /// The storage buffer a shader writes its results to (and the host may fill first) and
    /// the mappable one they are copied to, `size` bytes each.
    pub(crate) fn result_buffers(&self, label: &str, size: u64) -> (wgpu::Buffer, wgpu::Buffer) {
        let buffer = |label: String, usage| {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(&label),
                size,
                usage,
                mapped_at_creation: false,
            })
        };
        (
            buffer(
                label.to_owned(),
                wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::COPY_SRC
                    | wgpu::BufferUsages::COPY_DST,
            ),
            buffer(
                format!("{label} readback"),
                wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            ),
        )
    }

    /// The 32-byte uniform buffer of a shader's parameters (eight u32).
    pub(crate) fn params_buffer(&self, label: &str) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: 32,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// The bind group of `pipeline` with `buffers` at bindings 0, 1, 2, … in order.
    pub(crate) fn bind_in_order(
        &self,
        pipeline: &wgpu::ComputePipeline,
        label: &str,
        buffers: &[&wgpu::Buffer],
    ) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry<'_>> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(label),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        })
    }

    /// Runs `d`, waits for it, and hands the bytes read back to `read`; the time until the
    /// results are on the host counts as kernels, reading them as download.
    pub(crate) fn run_dispatch(
        &self,
        d: &Dispatch<'_>,
        t: &mut GpuTimings,
        read: impl FnOnce(&[u8]),
    ) -> Result<(), BackendError> {
        let t1 = Instant::now();
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: None,
                timestamp_writes: None,
            });
            pass.set_pipeline(d.pipeline);
            pass.set_bind_group(0, d.bind, &[]);
            pass.dispatch_workgroups(d.workgroups, 1, 1);
        }
        enc.copy_buffer_to_buffer(d.out, 0, d.readback, 0, d.bytes);
        self.submit_and_read(enc, d.readback, d.bytes, |view| {
            t.kernels += t1.elapsed();
            let t2 = Instant::now();
            read(view);
            t.download += t2.elapsed();
        })?;
        t.dispatches += 1;
        Ok(())
    }

    /// Submits `enc`, waits for it, and hands the first `bytes` of `readback` (which `enc`
    /// fills) to `read`.
    pub(crate) fn submit_and_read(
        &self,
        enc: wgpu::CommandEncoder,
        readback: &wgpu::Buffer,
        bytes: u64,
        read: impl FnOnce(&[u8]),
    ) -> Result<(), BackendError> {
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        self.queue.submit([enc.finish()]);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(BackendError::Execution(e.to_string()));
        }
        let slice = readback.slice(0..bytes);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| BackendError::Execution(e.to_string()))?;
        rx.recv()
            .map_err(|e| BackendError::Execution(e.to_string()))?
            .map_err(|e| BackendError::Execution(format!("reading results back: {e}")))?;
        {
            let view = slice
                .get_mapped_range()
                .map_err(|e| BackendError::Execution(format!("reading results back: {e}")))?;
            read(&view);
        }
        readback.unmap();
        Ok(())
    }
}

impl Backend for GpuBackend {
    fn loop_responses(
        &self,
        jobs: &[ResponseJob<'_>],
    ) -> Result<Vec<Vec<LoopMatrix>>, BackendError> {
        if self.adapter.precision == Precision::F64 {
            return self.responses_on_gpu(jobs);
        }
        // f32: the GPU up to each job's `f64_from`, the CPU from there.
        let heads: Vec<ResponseJob<'_>> = jobs
            .iter()
            .map(|j| ResponseJob {
                grid: &j.grid[..j.f64_from.min(j.grid.len())],
                ..*j
            })
            .collect();
        let mut out = self.responses_on_gpu(&heads)?;
        let tails: Vec<ResponseJob<'_>> = jobs
            .iter()
            .map(|j| ResponseJob {
                grid: &j.grid[j.f64_from.min(j.grid.len())..],
                ..*j
            })
            .collect();
        for (v, tail) in out.iter_mut().zip(CpuBackend.loop_responses(&tails)?) {
            v.extend(tail);
        }
        Ok(out)
    }
    fn scan_flags(&self, jobs: &[crate::ScanJob<'_>]) -> Result<Vec<Vec<u8>>, BackendError> {
        self.scan_flags_gpu(jobs)
    }
    fn eigenvalues(
        &self,
        matrices: &[faer::MatRef<'_, f64>],
    ) -> Result<Vec<Option<Vec<c64>>>, BackendError> {
        match self.adapter.precision {
            Precision::F64 => self.eigenvalues_gpu(matrices),
            Precision::F32 => CpuBackend.eigenvalues(matrices),
        }
    }
    fn name(&self) -> &'static str {
        "gpu"
    }
    fn device(&self) -> String {
        self.adapter.describe()
    }
}

impl GpuBackend {
    /// [`Backend::loop_responses`] of every frequency of every job on the GPU.
    fn responses_on_gpu(
        &self,
        jobs: &[ResponseJob<'_>],
    ) -> Result<Vec<Vec<LoopMatrix>>, BackendError> {
        let mut t = GpuTimings::default();
        let mut out: Vec<Vec<LoopMatrix>> = Vec::with_capacity(jobs.len());
        // Groups of cases whose packed inputs each fit one binding.
        let mut start = 0;
        while start < jobs.len() {
            let t0 = Instant::now();
            let group = Packed::new(&jobs[start..], self.max_binding)?;
            t.pack += t0.elapsed();
            let values = self.run_group(&group, &mut t)?;
            let t2 = Instant::now();
            let mut task = 0;
            for job in &jobs[start..start + group.ncases] {
                let mut v = Vec::with_capacity(job.grid.len());
                for _ in job.grid {
                    let s = &values[task * OUT_PER_TASK..(task + 1) * OUT_PER_TASK];
                    let mut l = [[c64::new(0.0, 0.0); 7]; 7];
                    for (i, row) in l.iter_mut().enumerate() {
                        for (j, z) in row.iter_mut().enumerate() {
                            *z = c64::new(s[2 * (7 * i + j)], s[2 * (7 * i + j) + 1]);
                        }
                    }
                    v.push(l);
                    task += 1;
                }
                out.push(v);
            }
            t.download += t2.elapsed();
            start += group.ncases;
        }
        self.record(t);
        Ok(out)
    }
}

/// The inputs of one group of cases, as the shader reads them.
struct Packed {
    ncases: usize,
    ints: Vec<u32>,
    reals: Vec<f64>,
    cases: Vec<u32>,
    task_case: Vec<u32>,
    taskf: Vec<f64>,
    taskf_stride: u32,
    scratch_len: u32,
    /// Per case: the loop count of a task ([`task_loops`]), and whether its loops' trip
    /// counts differ from the previous case's.
    loop_counts: Vec<(u64, bool)>,
}

impl Packed {
    /// Packs as many leading `jobs` (at least one) as fit `max_binding` bytes per array.
    fn new(jobs: &[ResponseJob<'_>], max_binding: u64) -> Result<Packed, BackendError> {
        let mut flats: Vec<(FlatResponse, FlatResponse)> = Vec::new();
        let (mut n_ints, mut n_reals, mut n_tasks) = (0u64, 0u64, 0u64);
        let mut stride = 1usize;
        for job in jobs {
            let (p, k) = (job.plant.flatten(), job.controller.flatten());
            check_shapes(&p, &k)?;
            let s = stride.max(1 + 2 * (p.delays_s.len() + k.delays_s.len()));
            let ni = n_ints + (p.ints.len() + k.ints.len()) as u64;
            let nr = n_reals + (p.reals.len() + k.reals.len()) as u64;
            let nt = n_tasks + job.grid.len() as u64;
            let fits = ni * 4 <= max_binding
                && nr * 8 <= max_binding
                && nt * s as u64 * 8 <= max_binding
                && nt * 4 <= max_binding;
            if !fits {
                if flats.is_empty() {
                    return Err(BackendError::TooLarge(format!(
                        "one case's response data ({ni} ints, {nr} reals, {nt} frequencies) \
                         exceeds the adapter's {max_binding}-byte bindings"
                    )));
                }
                break;
            }
            (n_ints, n_reals, n_tasks, stride) = (ni, nr, nt, s);
            flats.push((p, k));
        }
        let mut packed = Packed {
            ncases: flats.len(),
            ints: Vec::with_capacity(n_ints as usize),
            reals: Vec::with_capacity(n_reals as usize),
            cases: Vec::with_capacity(4 * flats.len()),
            task_case: Vec::with_capacity(n_tasks as usize),
            taskf: Vec::with_capacity(n_tasks as usize * stride),
            taskf_stride: stride as u32,
            scratch_len: 0,
            loop_counts: Vec::with_capacity(flats.len()),
        };
        let mut previous: Option<LoopTrace> = None;
        for (p, k) in &flats {
            let loops = task_loops(p, k);
            let new = previous.as_ref().is_none_or(|q| q.trips != loops.trips);
            packed.loop_counts.push((loops.count, new));
            previous = Some(loops);
        }
        for (c, ((p, k), job)) in flats.iter().zip(jobs).enumerate() {
            for f in [p, k] {
                packed.cases.push(packed.ints.len() as u32);
                packed.cases.push(packed.reals.len() as u32);
                packed.ints.extend_from_slice(&f.ints);
                packed.reals.extend_from_slice(&f.reals);
            }
            let (pp, pm) = p.shape();
            let (kp, km) = k.shape();
            let need = p.scratch_len().max(k.scratch_len()) + 2 * (pp * pm + kp * km);
            packed.scratch_len = packed.scratch_len.max(need as u32);
            let taus: Vec<f64> = p.delays_s.iter().chain(&k.delays_s).copied().collect();
            for &w in job.grid {
                packed.task_case.push(c as u32);
                let row0 = packed.taskf.len();
                packed.taskf.push(w);
                for &tau in &taus {
                    // e^{−jωτ}, as BlockResponse::eval_into forms it.
                    let (s, co) = (w * tau).sin_cos();
                    packed.taskf.push(co);
                    packed.taskf.push(-s);
                }
                packed.taskf.resize(row0 + stride, 0.0);
            }
        }
        // Bindings may not be empty.
        for v in [&mut packed.ints, &mut packed.cases, &mut packed.task_case] {
            if v.is_empty() {
                v.push(0);
            }
        }
        for v in [&mut packed.reals, &mut packed.taskf] {
            if v.is_empty() {
                v.push(0.0);
            }
        }
        Ok(packed)
    }

    /// The most loop iterations any one invocation may be charged with. A workgroup's
    /// invocations run in SIMD bundles that share llvmpipe's count: cases of one structure
    /// run the same loops the same number of times (the count already takes every branch
    /// on values that holds loops), but where a group spans cases (consecutive tasks) of different
    /// structures, their loops add up, so a group's bound is the sum over the structures
    /// it touches.
    fn workgroup_loop_bound(&self) -> u64 {
        if self.loop_counts.is_empty() {
            return 0;
        }
        let group = WORKGROUP as usize;
        let mut bound = 0;
        let mut first = 0;
        while first < self.task_case.len() {
            let c = self.task_case[first] as usize;
            // A group starting anywhere in case c reaches at most `group - 1` tasks past
            // c's last one.
            let last_of_c = self.task_case[first..].partition_point(|&t| t as usize == c) + first;
            let reach = (last_of_c - 1 + group).min(self.task_case.len());
            let last_case = self.task_case[reach - 1] as usize;
            let sum: u64 = (c..=last_case)
                .filter(|&d| d == c || self.loop_counts[d].1)
                .map(|d| self.loop_counts[d].0)
                .sum();
            bound = bound.max(sum);
            first = last_of_c;
        }
        bound
    }
}

/// The loops of one task of the response kernel, as a software adapter counts them: the
/// iterations of every loop plus one per loop entered, and the trip counts in the shader's
/// order (two cases with the same trips run the same loops the same number of times).
#[derive(Debug, Default, PartialEq)]
struct LoopTrace {
    count: u64,
    /// (iterations, times entered) of each loop, in order.
    trips: Vec<(u64, u64)>,
}

impl LoopTrace {
    /// A loop of `n` iterations entered `times` times.
    fn run(&mut self, n: u64, times: u64) {
        self.count += (n + 1) * times;
        self.trips.push((n, times));
    }

    /// [`run`](Self::run) once.
    fn once(&mut self, n: u64) {
        self.run(n, 1);
    }
}

/// Loop iterations one frequency of `job` takes in the response kernel, counted as a
/// software adapter limits them (a GPU backend there refuses more than 40,000).
pub fn response_loop_iterations(job: &ResponseJob<'_>) -> u64 {
    task_loops(&job.plant.flatten(), &job.controller.flatten()).count
}

/// The loops of one task of `loop_response.wgsl` (its `main`), an upper bound that follows
/// the shader's loops one by one: both evaluations and the 7×7 product.
fn task_loops(p: &FlatResponse, k: &FlatResponse) -> LoopTrace {
    let mut t = LoopTrace::default();
    response_loops(p, &mut t);
    response_loops(k, &mut t);
    let (kp, km) = k.shape();
    let (_, pm) = p.shape();
    let (kp, km, pm) = (kp as u64, km as u64, pm as u64);
    t.once(kp);
    t.run(pm, kp);
    t.run(km, kp * pm);
    t
}

/// The loops of the shader's `eval_response` of `f` into `t`, taking every branch that holds
/// loops (the pivot's row swap, a zero subdiagonal's skip not taken).
fn response_loops(f: &FlatResponse, t: &mut LoopTrace) {
    let at = |k: usize| u64::from(f.ints[k]);
    let (p, m, wc, wp, q, nblocks) = (at(0), at(1), at(3), at(4), at(5), at(8));
    t.once(2 * p * m);
    if wc == 0 {
        return;
    }
    let stride = 2 * wp;
    // `gather` of CSR row `r` whose row pointers start at ints[ptr].
    let gather = |t: &mut LoopTrace, ptr: usize, r: usize| {
        let len = u64::from(f.ints[ptr + r + 1] - f.ints[ptr + r]);
        t.once(stride);
        t.run(len / 2, stride);
    };
    let scale_row = |t: &mut LoopTrace| {
        t.once(1);
        t.once(wp);
    };
    let dense_apply = |t: &mut LoopTrace, k: u64| {
        t.once(k);
        t.run(stride, k);
        t.run(k, k * stride);
    };
    let coupling = f.ints[10] as usize;
    t.once(nblocks);
    for b in 0..f.ints[8] as usize {
        let rec = f.ints[9] as usize + FlatResponse::BLOCK * b;
        let k = u64::from(f.ints[rec]);
        let row0 = f.ints[rec + 3] as usize;
        let (x, in_explicit, kind) = (f.ints[rec + 2], f.ints[rec + 5], f.ints[rec + 6]);
        t.once(k);
        for li in 0..k as usize {
            gather(t, coupling, row0 + li);
        }
        match kind {
            1 => scale_row(t),
            2 => t.once(wp),
            _ => {
                if in_explicit == 1 {
                    dense_apply(t, k);
                }
                // hess_solve: the matrix's fill, the elimination, the back substitution.
                t.once(k);
                for i in 0..k {
                    t.once(k - i.saturating_sub(1));
                }
                t.once(k.saturating_sub(1));
                for i in 0..k.saturating_sub(1) {
                    t.once(k - i);
                    t.once(stride);
                    t.once(k - i - 1);
                    t.once(wp);
                }
                t.once(k);
                for i in (0..k).rev() {
                    t.once(wp);
                    t.run(k - i - 1, wp);
                    scale_row(t);
                }
                if x != FlatResponse::NONE {
                    dense_apply(t, k);
                }
            }
        }
    }
    let collected = f.ints[12] as usize;
    t.once(q);
    for o in 0..q as usize {
        gather(t, collected, o);
    }
    t.once(q);
    t.run(wc, q);
    t.once(at(14));
    t.run(m, at(14));
}

/// The shader forms the 7×7 product K·P: P must have 7 inputs, K 7 outputs, and K's inputs
/// must be P's outputs.
fn check_shapes(p: &FlatResponse, k: &FlatResponse) -> Result<(), BackendError> {
    let (pp, pm) = p.shape();
    let (kp, km) = k.shape();
    if pm != 7 || kp != 7 || km != pp {
        return Err(BackendError::Execution(format!(
            "response shapes do not form a 7-loop L = −K·P: P is {pp}×{pm}, K is {kp}×{km}"
        )));
    }
    Ok(())
}

pub(crate) fn bytes_u32(v: &[u32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

impl GpuBackend {
    /// f64 values as the kernels' reals: f64, or rounded to f32.
    pub(crate) fn real_bytes(&self, v: &[f64]) -> Vec<u8> {
        match self.adapter.precision {
            Precision::F64 => bytes_f64(v),
            Precision::F32 => v.iter().flat_map(|&x| (x as f32).to_le_bytes()).collect(),
        }
    }
}

/// The kernels' reals read back into `dst`.
fn read_reals(view: &[u8], precision: Precision, dst: &mut [f64]) {
    match precision {
        Precision::F64 => {
            for (d, c) in dst.iter_mut().zip(view.chunks_exact(8)) {
                *d = f64::from_le_bytes(c.try_into().expect("8 bytes"));
            }
        }
        Precision::F32 => {
            for (d, c) in dst.iter_mut().zip(view.chunks_exact(4)) {
                *d = f64::from(f32::from_le_bytes(c.try_into().expect("4 bytes")));
            }
        }
    }
}

pub(crate) fn bytes_f64(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}
