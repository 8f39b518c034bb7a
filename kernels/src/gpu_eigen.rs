//! Closed-loop eigenvalues on the GPU (`shaders/eigenvalues.wgsl`): balancing, Householder
//! reduction to Hessenberg form and the double-shift QR of a batch of matrices, one
//! invocation per matrix, the operations of
//! [`disperse_engine::linalg::eigenvalues_unblocked`] in order.

use std::collections::BTreeMap;
use std::time::Instant;

use faer::{c64, MatRef};

use crate::gpu::{bytes_f64, bytes_u32, GpuBackend};
use crate::BackendError;

/// Invocations per workgroup: one warp on hardware (the shader's own size, 32); one on a
/// software adapter. llvmpipe runs the invocations of a workgroup in SIMD bundles whose
/// loop-iteration limit is shared, and invocations at different places in the algorithm
/// then run each other's loops too, which the per-matrix budget does not bound (seen: a
/// 161-state matrix off by 4e-6 of its norm with 32 per group).
pub(crate) fn workgroup(software: bool) -> u32 {
    if software {
        1
    } else {
        32
    }
}
/// u32 of state per matrix (`state` in the shader).
const STATE_LEN: usize = 4;
/// The shader's first finished stage (`STAGE_DONE`; `STAGE_FAILED` follows it).
const STAGE_DONE: u32 = 4;
/// Loop iterations a software adapter's dispatch may take per invocation by the shader's
/// bounds (`unit_cost`): [`crate::gpu::SOFTWARE_LOOP_BUDGET`], which takes matrices up to
/// 196 states.
const SOFTWARE_LOOP_BUDGET: usize = crate::gpu::SOFTWARE_LOOP_BUDGET as usize;

impl GpuBackend {
    /// Eigenvalues of every matrix (`None` where the QR did not converge or an entry is not
    /// finite, as [`disperse_engine::linalg::eigenvalues`] fails), in order. Matrices of one
    /// size go together, interleaved, in dispatches that fit the adapter's bindings.
    pub(crate) fn eigenvalues_gpu(
        &self,
        matrices: &[MatRef<'_, f64>],
    ) -> Result<Vec<Option<Vec<c64>>>, BackendError> {
        let mut out: Vec<Option<Vec<c64>>> = vec![None; matrices.len()];
        let mut by_size: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for (i, m) in matrices.iter().enumerate() {
            assert_eq!(m.nrows(), m.ncols(), "eigenvalues of a non-square matrix");
            let finite = (0..m.ncols()).all(|j| (0..m.nrows()).all(|r| m[(r, j)].is_finite()));
            match m.nrows() {
                0 => out[i] = Some(Vec::new()),
                _ if finite => by_size.entry(m.nrows()).or_default().push(i),
                _ => {}
            }
        }
        let mut t = crate::GpuTimings::default();
        for (n, members) in by_size {
            // The largest binding per matrix is the matrix itself (n² ≥ 2n + 1 for n ≥ 3;
            // 2n + 1 bounds them all below that).
            let per_matrix = (n * n).max(2 * n + 1) as u64 * 8;
            let per_dispatch = (self.max_binding / per_matrix)
                .min(65_535 * u64::from(workgroup(self.software)))
                .min(members.len() as u64) as usize;
            if per_dispatch == 0 {
                return Err(BackendError::TooLarge(format!(
                    "one {n}×{n} eigenvalue problem needs {per_matrix} bytes, the adapter binds \
                     at most {}",
                    self.max_binding
                )));
            }
            for chunk in members.chunks(per_dispatch) {
                let values = self.eigen_dispatch(n, chunk, matrices, &mut t)?;
                out_from(n, chunk, &values, &mut out);
            }
        }
        self.record(t);
        Ok(out)
    }

    /// One batch of n×n matrices (`members` of `matrices`), run to the end in as many
    /// dispatches as it takes.
    fn eigen_dispatch(
        &self,
        n: usize,
        members: &[usize],
        matrices: &[MatRef<'_, f64>],
        t: &mut crate::GpuTimings,
    ) -> Result<Vec<f64>, BackendError> {
        let (chunk, units, budget) = self.eigen_schedule(n)?;
        let t0 = Instant::now();
        let count = members.len();
        // Entry (r, c) of matrix b at (c·n + r)·count + b.
        let mut packed = vec![0.0f64; n * n * count];
        for (b, &i) in members.iter().enumerate() {
            let m = matrices[i];
            for c in 0..n {
                for r in 0..n {
                    packed[(c * n + r) * count + b] = m[(r, c)];
                }
            }
        }
        // Every matrix starts a balancing round (stage 0, round 0, row 0) that has scaled
        // nothing yet (field 3 = 1).
        let mut state = vec![0u32; STATE_LEN * count];
        state[3 * count..].fill(1);
        t.pack += t0.elapsed();
        let t1 = Instant::now();
        let a = self.storage_buffer("eigen matrices", &bytes_f64(&packed));
        drop(packed);
        // wgpu zero-fills new buffers: nothing to upload.
        let work = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("eigen work"),
            size: ((2 * n + 1) * count * 8) as u64,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        let out_len = (2 * n + 1) * count;
        let (out, readback) = self.result_buffers("eigenvalues", (out_len * 8) as u64);
        let state_bytes = bytes_u32(&state);
        let (state_buf, state_readback) =
            self.result_buffers("eigen state", state_bytes.len() as u64);
        self.queue.write_buffer(&state_buf, 0, &state_bytes);
        let params = self.params_buffer("eigen params");
        let p = [
            n as u32,
            count as u32,
            chunk as u32,
            units as u32,
            budget,
            0,
            0,
            0,
        ];
        self.queue.write_buffer(&params, 0, &bytes_u32(&p));
        let bind = self.bind_in_order(
            self.eigen_pipeline
                .as_ref()
                .expect("eigenvalues run on f64 adapters"),
            "eigenvalues",
            &[&a, &work, &out, &state_buf, &params],
        );
        t.upload += t1.elapsed();

        // Dispatches a batch needs, about. On hardware: the units (a few balancing rounds,
        // the reduction's four parts per column, a few QR iterations per eigenvalue) over
        // `units`. On a software adapter the budget limits a dispatch: 3n³ iterations by the
        // bounds in all (measured: 340 dispatches of 40,000 for the 161-state Shuttle
        // matrices). Then the stages are read back, and an eighth as many dispatches repeated
        // until every matrix is done or has failed.
        let slices = n.div_ceil(chunk);
        let expected = if self.software {
            (3 * n * n * n).div_ceil(budget as usize) + 1
        } else {
            (4 * slices + (n.saturating_sub(2)) * (1 + 3 * slices) + 4 * n).div_ceil(units)
        };
        let mut dispatches = expected;
        // A bound no run reaches (100 rounds, every reduction part, dlahqr's iteration limit
        // for every eigenvalue): past it the kernel is broken, not slow.
        // A dispatch always takes at least one unit (one always fits the budget), and on
        // hardware `units`.
        let guaranteed = if self.software { 1 } else { units };
        let limit = (100 * slices + n * (1 + 3 * slices) + n * (30 * n.max(10) + 1))
            .div_ceil(guaranteed)
            + 1;
        let mut spent = 0usize;
        let t2 = Instant::now();
        loop {
            let mut enc = self
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
            for _ in 0..dispatches {
                // One pass per dispatch: each sees the state the previous one left.
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: None,
                    timestamp_writes: None,
                });
                pass.set_pipeline(
                    self.eigen_pipeline
                        .as_ref()
                        .expect("eigenvalues run on f64 adapters"),
                );
                pass.set_bind_group(0, &bind, &[]);
                pass.dispatch_workgroups((count as u32).div_ceil(workgroup(self.software)), 1, 1);
            }
            // The stages (field 0 of every matrix).
            enc.copy_buffer_to_buffer(&state_buf, 0, &state_readback, 0, (count * 4) as u64);
            spent += dispatches;
            t.dispatches += dispatches as u64;
            let mut running = 0usize;
            self.submit_and_read(enc, &state_readback, (count * 4) as u64, |view| {
                running = view
                    .chunks_exact(4)
                    .filter(|c| u32::from_le_bytes((*c).try_into().expect("4 bytes")) < STAGE_DONE)
                    .count();
            })?;
            if running == 0 {
                break;
            }
            if spent > limit {
                return Err(BackendError::Execution(format!(
                    "the eigenvalue kernel had {running} of {count} {n}×{n} matrices unfinished \
                     after {spent} dispatches"
                )));
            }
            dispatches = (expected / 8).max(2);
        }
        t.kernels += t2.elapsed();
        let t3 = Instant::now();
        let mut values = vec![0.0f64; out_len];
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        enc.copy_buffer_to_buffer(&out, 0, &readback, 0, (out_len * 8) as u64);
        self.submit_and_read(enc, &readback, (out_len * 8) as u64, |view| {
            for (d, c) in values.iter_mut().zip(view.chunks_exact(8)) {
                *d = f64::from_le_bytes(c.try_into().expect("8 bytes"));
            }
        })?;
        t.download += t3.elapsed();
        t.eigen_problems += count as u64;
        Ok(values)
    }

    /// Rows or columns per unit of work, units per dispatch and the loop iterations a
    /// dispatch may take, for n×n matrices. A hardware adapter takes whole passes, 256 units
    /// a dispatch. Mesa's llvmpipe ends an invocation after 65,535 loop iterations counted
    /// over all its loops, so there every dispatch is kept within [`SOFTWARE_LOOP_BUDGET`]
    /// iterations, the shader checking each unit's bound against what is left (`unit_cost`
    /// there): a unit costs at most `chunk`·(3n + 1100) (a balancing slice: its sums, scalings
    /// and the scale factor's doubling loops, at most ~1,100 over the f64 range),
    /// `chunk`·2n + n (a reduction part) or n² + 7n + 100 (one QR iteration over the whole
    /// matrix: the searches, the sweep's bulge steps of at most n + 5 each, the reflector's
    /// and the 2×2 block's short loops), so one always fits.
    fn eigen_schedule(&self, n: usize) -> Result<(usize, usize, u32), BackendError> {
        if !self.software {
            return Ok((n, 256, u32::MAX));
        }
        let budget = SOFTWARE_LOOP_BUDGET;
        let qr = n * n + 7 * n + 100;
        if qr > budget {
            return Err(BackendError::TooLarge(format!(
                "a {n}×{n} eigenvalue problem: one QR iteration takes about {qr} loop \
                 iterations, more than the {budget} a software adapter's invocation may run"
            )));
        }
        let chunk = (budget / 2 / (3 * n + 1100)).clamp(1, n);
        Ok((chunk, u32::MAX as usize, budget as u32))
    }
}

/// Unpacks one dispatch's results (real parts, imaginary parts, the convergence flag, each
/// interleaved over the dispatch's matrices) into `out`.
fn out_from(n: usize, members: &[usize], values: &[f64], out: &mut [Option<Vec<c64>>]) {
    let count = members.len();
    for (b, &i) in members.iter().enumerate() {
        let converged = values[2 * n * count + b] == 1.0;
        out[i] = converged.then(|| {
            (0..n)
                .map(|e| c64::new(values[e * count + b], values[(n + e) * count + b]))
                .collect()
        });
    }
}
