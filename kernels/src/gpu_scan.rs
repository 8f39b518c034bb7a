//! The describing-function loci scan on the GPU (`shaders/df_scan.wgsl`): the block flags
//! of [`ScanDf::exact_flags`] for a batch of RCS loops, every node of every scan grid.

use std::time::Instant;

use disperse_engine::describing::ScanDf;
use faer::c64;

use crate::gpu::{bytes_u32, Dispatch, GpuBackend};
use crate::{BackendError, Precision, ScanJob};

const WORKGROUP: u32 = 64;

/// The scan shader in f32: f32 for f64, its stand-in for infinity within f32's range, and its
/// boxes widened by 1e-5 of their size instead of 1e-12. Each node's L·N in f32, from L and N
/// rounded to f32, is within a few units of f32's rounding (6e-8) of |L·N| of the f64 value
/// in each part, and |L·N|² within a few of |L·N|²: 1e-5 of the box's size (at least the
/// largest part of a node's L·N over √2) and of the largest |L·N|² covers that many times
/// over, so every f32 box holds its f64 box and the flags are a superset of the f64 ones. The
/// search gives the same result for any superset (a flag only lets it look).
pub(crate) fn f32_scan_shader(f64_source: &str) -> String {
    let constants = [
        ("const WIDEN: f64 = 1e-12;", "const WIDEN: f32 = 1e-5;"),
        ("const BIG: f64 = 1e300;", "const BIG: f32 = 1e30;"),
    ];
    let mut source = f64_source.to_owned();
    for (from, to) in constants {
        assert!(source.contains(from), "df_scan.wgsl declares `{from}`");
        source = source.replace(from, to);
    }
    source.replace("f64", "f32")
}

/// Whether L·N can be formed without overflow for every node: the shader has no test for
/// infinity, so a job that might overflow is flagged everywhere instead (as conservative as
/// the engine's bounds). In f64 the products stay below 1e140, their squares far below the
/// shader's 1e300; in f32 below 1e14, their squares below 1e28 and the f32 shader's 1e30,
/// and L and N are finite once rounded to f32.
fn tame(l: &[c64], scan: &ScanDf, precision: Precision) -> bool {
    let big_l = l
        .iter()
        .filter(|z| z.re.is_finite() && z.im.is_finite())
        .fold(0.0f64, |m, z| m.max(z.re.abs() + z.im.abs()));
    let big_n = scan
        .values()
        .iter()
        .filter(|z| z.re.is_finite() && z.im.is_finite())
        .fold(0.0f64, |m, z| m.max(z.re.abs() + z.im.abs()));
    match precision {
        Precision::F64 => big_l * big_n < 1e140,
        // L and N must also fit f32 themselves (an infinite N times a zero L is NaN).
        Precision::F32 => big_l < 1e30 && big_n < 1e30 && big_l * big_n < 1e14,
    }
}

/// Loop iterations of one invocation of `df_scan.wgsl` (a block of `rows_per_block` rows
/// and the next one's first, over `nw` columns), each loop entered counting once more than
/// its iterations: the flag words' zeroing, then a column box of every column and the one
/// past the last (which returns before its loop).
pub(crate) fn scan_loop_count(nw: usize, rows_per_block: usize) -> u64 {
    let (nw, rows) = (nw as u64, rows_per_block as u64 + 1);
    let words = nw.div_ceil(4);
    (words + 1) + (rows + 1) + (nw + 1) + nw * (rows + 1)
}

impl GpuBackend {
    /// [`ScanDf::exact_flags`] of every job, on the GPU: in groups of consecutive jobs whose
    /// distinct tables fit one binding (a sweep that varies the jet logic gives its cases
    /// tables of their own, 1 MB each on the Shuttle).
    pub(crate) fn scan_flags_gpu(
        &self,
        jobs: &[ScanJob<'_>],
    ) -> Result<Vec<Vec<u8>>, BackendError> {
        let complex = 2 * self.adapter().precision.bytes() as u64;
        let bytes = |t: &[&ScanDf]| {
            t.iter()
                .map(|t| t.values().len() as u64 * complex)
                .sum::<u64>()
        };
        let mut out = Vec::with_capacity(jobs.len());
        let mut start = 0;
        while start < jobs.len() {
            let mut tables: Vec<&ScanDf> = Vec::new();
            let mut end = start;
            while end < jobs.len() {
                if !tables.iter().any(|t| std::ptr::eq(*t, jobs[end].scan)) {
                    tables.push(jobs[end].scan);
                    if end > start && bytes(&tables) > self.max_binding {
                        break;
                    }
                }
                end += 1;
            }
            out.extend(self.scan_group(&jobs[start..end])?);
            start = end;
        }
        Ok(out)
    }

    /// [`Self::scan_flags_gpu`] of one group.
    fn scan_group(&self, jobs: &[ScanJob<'_>]) -> Result<Vec<Vec<u8>>, BackendError> {
        if jobs.is_empty() {
            return Ok(Vec::new());
        }
        let t0 = Instant::now();
        let scan0 = jobs[0].scan;
        let (na, nw) = scan0.shape();
        let blocks = scan0.blocks();
        let rows = scan0.rows_per_block();
        for job in jobs {
            if job.scan.shape() != (na, nw) || job.l.len() != nw {
                return Err(BackendError::Execution(format!(
                    "loci scan jobs of different shapes: {:?} with {} columns of L, and {:?}",
                    job.scan.shape(),
                    job.l.len(),
                    (na, nw)
                )));
            }
        }
        let iterations = scan_loop_count(nw, rows);
        if self.over_loop_limit(iterations) {
            return Err(BackendError::TooLarge(format!(
                "a loci scan of {rows} rows per block and {nw} columns takes up to {iterations} \
                 loop iterations per invocation, more than the {} a software adapter's \
                 invocation may run (llvmpipe stops it silently)",
                crate::gpu::SOFTWARE_LOOP_BUDGET
            )));
        }
        // Distinct tables once each.
        let mut tables: Vec<&ScanDf> = Vec::new();
        let mut nvals: Vec<f64> = Vec::new();
        let mut nkind: Vec<u32> = Vec::new();
        let mut packed_jobs: Vec<u32> = Vec::with_capacity(3 * jobs.len());
        let mut lvals: Vec<f64> = Vec::with_capacity(2 * nw * jobs.len());
        let mut lkind: Vec<u32> = Vec::with_capacity(nw * jobs.len());
        for job in jobs {
            let t = match tables.iter().position(|t| std::ptr::eq(*t, job.scan)) {
                Some(t) => t,
                None => {
                    tables.push(job.scan);
                    for n in job.scan.values() {
                        let finite = n.re.is_finite() && n.im.is_finite();
                        let (re, im) = if finite { (n.re, n.im) } else { (0.0, 0.0) };
                        nvals.push(re);
                        nvals.push(im);
                        nkind.push(match (finite, re != 0.0 || im != 0.0) {
                            (false, _) => 0,
                            (true, false) => 1,
                            (true, true) => 2,
                        });
                    }
                    tables.len() - 1
                }
            };
            packed_jobs.push((t * na * nw) as u32);
            packed_jobs.push(lkind.len() as u32);
            packed_jobs.push(u32::from(!tame(job.l, job.scan, self.adapter().precision)));
            for z in job.l {
                let finite = z.re.is_finite() && z.im.is_finite();
                lvals.push(if finite { z.re } else { 0.0 });
                lvals.push(if finite { z.im } else { 0.0 });
                lkind.push(u32::from(finite));
            }
        }
        let words = nw.div_ceil(4);
        let ntasks = jobs.len() * blocks;
        let per_dispatch = (self.max_binding / (words as u64 * 4))
            .min(65_535 * u64::from(WORKGROUP))
            .min(ntasks as u64) as usize;
        let real = self.adapter().precision.bytes();
        for (what, bytes) in [
            ("N values", nvals.len() * real),
            ("L values", lvals.len() * real),
        ] {
            if bytes as u64 > self.max_binding {
                return Err(BackendError::TooLarge(format!(
                    "loci scan {what}: {bytes} bytes, the adapter binds at most {}",
                    self.max_binding
                )));
            }
        }
        let b_nvals = self.storage_buffer("scan nvals", &self.real_bytes(&nvals));
        let b_nkind = self.storage_buffer("scan nkind", &bytes_u32(&nkind));
        let b_jobs = self.storage_buffer("scan jobs", &bytes_u32(&packed_jobs));
        let b_lvals = self.storage_buffer("scan lvals", &self.real_bytes(&lvals));
        let b_lkind = self.storage_buffer("scan lkind", &bytes_u32(&lkind));
        let (out, readback) = self.result_buffers("scan out", (per_dispatch * words * 4) as u64);
        let params = self.params_buffer("scan params");
        let bind = self.bind_in_order(
            &self.scan_pipeline,
            "df_scan",
            &[
                &b_nvals, &b_nkind, &b_jobs, &b_lvals, &b_lkind, &out, &params,
            ],
        );
        let mut timings = crate::GpuTimings {
            upload: t0.elapsed(),
            ..Default::default()
        };

        let mut words_out = vec![0u32; ntasks * words];
        let mut task0 = 0usize;
        while task0 < ntasks {
            let n = per_dispatch.min(ntasks - task0);
            let p = [
                task0 as u32,
                n as u32,
                blocks as u32,
                rows as u32,
                na as u32,
                nw as u32,
                words as u32,
                0,
            ];
            self.queue.write_buffer(&params, 0, &bytes_u32(&p));
            let dispatch = Dispatch {
                pipeline: &self.scan_pipeline,
                bind: &bind,
                workgroups: (n as u32).div_ceil(WORKGROUP),
                out: &out,
                readback: &readback,
                bytes: (n * words * 4) as u64,
            };
            let dst = &mut words_out[task0 * words..(task0 + n) * words];
            self.run_dispatch(&dispatch, &mut timings, |view| {
                for (d, c) in dst.iter_mut().zip(view.chunks_exact(4)) {
                    *d = u32::from_le_bytes(c.try_into().expect("4 bytes"));
                }
            })?;
            task0 += n;
        }
        // Per job: flags per (block, column), block-major, as `exact_flags` lays them out.
        let t3 = Instant::now();
        let flags = (0..jobs.len())
            .map(|job| {
                let mut f = vec![0u8; blocks * nw];
                for b in 0..blocks {
                    let w = &words_out[(job * blocks + b) * words..(job * blocks + b + 1) * words];
                    for j in 0..nw {
                        f[b * nw + j] = (w[j / 4] >> (8 * (j % 4))) as u8;
                    }
                }
                f
            })
            .collect();
        timings.download += t3.elapsed();
        timings.scan_tasks += ntasks as u64;
        self.record(timings);
        Ok(flags)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use disperse_engine::describing::{scan_nodes, LimitCycleOptions};

    /// A relay's scan over 40 × 8 nodes, scaled by `gain`.
    fn scan(gain: f64) -> ScanDf {
        let mut o = LimitCycleOptions::new((1e-2, 10.0), (0.1, 30.0));
        o.amplitude_points = 40;
        o.freq_points = 8;
        let (amps, freqs) = scan_nodes(&o).unwrap();
        let values = amps
            .iter()
            .flat_map(|&a| {
                let n = gain * 4.0 / (std::f64::consts::PI * a);
                freqs.iter().map(move |_| c64::new(n, 0.0))
            })
            .collect();
        ScanDf::new(values, &o).unwrap()
    }

    #[test]
    fn tables_beyond_one_binding_are_scanned_in_groups() {
        let mut gpu = GpuBackend::new(true).unwrap_or_else(|e| {
            panic!("the GPU backend's tests need an adapter with f64 shaders ({e})")
        });
        let scans: Vec<ScanDf> = (1..=5).map(|k| scan(k as f64)).collect();
        let l: Vec<c64> = scans[0]
            .freqs()
            .iter()
            .map(|&w| {
                let s = c64::new(0.0, w);
                c64::new(3.0, 0.0) / (s * (s + 1.0))
            })
            .collect();
        let jobs: Vec<ScanJob<'_>> = scans
            .iter()
            .chain(&scans)
            .map(|scan| ScanJob { scan, l: &l })
            .collect();
        // Room for two tables per binding: the ten jobs over five tables take several groups.
        gpu.max_binding = 2 * 40 * 8 * 16 + 8;
        let flags = gpu.scan_flags_gpu(&jobs).unwrap();
        assert!(gpu.take_timings().dispatches >= 3);
        for (f, job) in flags.iter().zip(&jobs) {
            assert_eq!(f, &job.scan.exact_flags(job.l));
        }
        assert!(flags.iter().any(|f| f.iter().any(|&b| b != 0)));
    }
}
