//! The describing-function loci scan on both backends: the GPU's block flags equal the
//! engine's [`ScanDf::exact_flags`] bit for bit, on synthetic scans built to take every
//! path (a dead zone where N vanishes, non-finite N and L, two tables in one batch, a last
//! block shorter than the others) and on the nominal Shuttle's RCS loops, where the
//! limit-cycle results with the GPU's flags equal the analysis's own. In f32 the flags hold
//! the exact ones (on these jobs they equal them) and give the same limit-cycle results.
//!
//! Runs on any adapter with f64 shaders (Mesa lavapipe in CI); without one the test fails and
//! says what to install.

use disperse_engine::analysis::{prepare_case, rcs_check_pairs, schur_loop, AnalysisOptions};
use disperse_engine::describing::{
    scan_nodes, LimitCycleOptions, ScanDf, BLOCK_NEGATIVE_REAL, BLOCK_STARTS, BLOCK_UNIT_CIRCLE,
};
use disperse_kernels::{Backend, CpuBackend, ScanJob};

mod common;
use common::gpu;
use faer::c64;

/// A scan of 75 amplitudes (five blocks, the last of 10 rows) × 12 frequencies of a dead-zone
/// relay (N = 0 below the dead band) with a frequency-dependent lag, one node's N not finite.
fn synthetic_scan(lag: f64) -> ScanDf {
    let mut o = LimitCycleOptions::new((1e-2, 10.0), (0.1, 30.0));
    o.amplitude_points = 75;
    o.freq_points = 12;
    let (amps, freqs) = scan_nodes(&o).unwrap();
    let mut values = Vec::new();
    for (i, &a) in amps.iter().enumerate() {
        for (j, &w) in freqs.iter().enumerate() {
            let n = if a <= 0.1 {
                0.0
            } else {
                let r = 0.1 / a;
                (4.0 / (std::f64::consts::PI * a)) * (1.0 - r * r).sqrt()
            };
            let v = c64::from_polar(n, -lag * (1.0 + w).ln());
            values.push(if (i, j) == (40, 5) {
                c64::new(f64::NAN, 0.0)
            } else {
                v
            });
        }
    }
    ScanDf::new(values, &o).unwrap()
}

/// The synthetic jobs of [`gpu_loci_scan_equals_the_exact_flags`]: type-1 loops
/// K·e^{−jωτ}/(jω(jω + 1)) across gains that put −1/N inside, at and outside the scan, one
/// with L infinite at a column.
fn synthetic_loops(freqs: &[f64]) -> Vec<Vec<c64>> {
    let mut loops: Vec<Vec<c64>> = Vec::new();
    for k in [0.01, 0.3, 1.0, 3.0, 10.0, 100.0] {
        for tau in [0.0, 0.2] {
            loops.push(
                freqs
                    .iter()
                    .map(|&w| {
                        let s = c64::new(0.0, w);
                        c64::from_polar(k, -w * tau) / (s * (s + 1.0))
                    })
                    .collect(),
            );
        }
    }
    loops[3][7] = c64::new(f64::INFINITY, 0.0);
    loops
}

/// One job per synthetic loop, alternating between the two scans.
fn synthetic_jobs<'a>(scans: &'a [ScanDf; 2], loops: &'a [Vec<c64>]) -> Vec<ScanJob<'a>> {
    loops
        .iter()
        .enumerate()
        .map(|(i, l)| ScanJob {
            scan: &scans[i % 2],
            l,
        })
        .collect()
}

/// The nominal Shuttle's rigid case with its describing-function tables, and each RCS
/// loop/configuration pair's L at the scan columns ([`rcs_check_pairs`] order).
struct ShuttleLoops {
    v: disperse_engine::vehicle::Vehicle,
    d: disperse_engine::control::Design,
    df: disperse_engine::limitcycle::RcsDescribing,
    opts: AnalysisOptions,
    loops: Vec<Vec<c64>>,
}

impl ShuttleLoops {
    fn nominal() -> ShuttleLoops {
        let (_, v) = disperse_engine::vehicle::builtin("shuttle-entry").unwrap();
        let d = disperse_engine::control::design(&v).unwrap();
        let mix = disperse_engine::plant::mixing(&v).unwrap();
        let df =
            disperse_engine::limitcycle::rcs_describing(&mix, &v.rcs, &Default::default()).unwrap();
        let opts = AnalysisOptions::rigid(&v);
        let p = prepare_case(&v, &d, &opts).unwrap();
        let w = disperse_engine::limitcycle::scan_frequencies(&df).unwrap();
        let l: Vec<_> = w.iter().map(|&w| p.model.loop_matrix(w)).collect();
        let loops = rcs_check_pairs()
            .iter()
            .map(|(_, lp, others)| {
                l.iter()
                    .map(|l| schur_loop(l, lp.index(), others))
                    .collect()
            })
            .collect();
        ShuttleLoops {
            v,
            d,
            df,
            opts,
            loops,
        }
    }

    /// The scan job of pair `k`; `None` where its axis has no scan (Nz fires no jet).
    fn job(&self, k: usize) -> Option<ScanJob<'_>> {
        let axis = rcs_check_pairs()[k].1.index();
        disperse_engine::limitcycle::scan_values(&self.df, axis).map(|scan| ScanJob {
            scan,
            l: &self.loops[k],
        })
    }

    /// The case's analysis with these per-pair flags equals its analysis with its own.
    fn assert_same_analysis(&self, per_pair: Vec<Vec<u8>>) {
        let prepared = || prepare_case(&self.v, &self.d, &self.opts).unwrap();
        let with_flags = prepared()
            .finish_with_scan_flags(None, Some(&self.df), Some(per_pair))
            .unwrap();
        let own = prepared().finish(None, Some(&self.df)).unwrap();
        assert_eq!(with_flags.limit_cycles.len(), 8);
        assert_eq!(with_flags, own);
    }
}

#[test]
fn gpu_loci_scan_equals_the_exact_flags() {
    let scans = [synthetic_scan(0.0), synthetic_scan(0.4)];
    let loops = synthetic_loops(scans[0].freqs());
    let jobs = synthetic_jobs(&scans, &loops);
    let on_gpu = gpu().scan_flags(&jobs).unwrap();
    let on_cpu = CpuBackend.scan_flags(&jobs).unwrap();
    let mut seen = 0u8;
    for (i, (g, c)) in on_gpu.iter().zip(&on_cpu).enumerate() {
        assert_eq!(
            g,
            &jobs[i].scan.exact_flags(jobs[i].l),
            "job {i}: CPU backend"
        );
        assert_eq!(g, c, "job {i}");
        seen |= g.iter().fold(0, |a, &f| a | f);
        assert!(g.contains(&0), "job {i}: every block flagged");
    }
    // Every kind of flag was set somewhere.
    assert_eq!(seen, BLOCK_STARTS | BLOCK_NEGATIVE_REAL | BLOCK_UNIT_CIRCLE);
}

#[test]
fn shuttle_limit_cycle_check_with_gpu_flags_equals_the_analysis() {
    let shuttle = ShuttleLoops::nominal();
    let jobs: Vec<(usize, ScanJob<'_>)> = (0..shuttle.loops.len())
        .filter_map(|k| shuttle.job(k).map(|j| (k, j)))
        .collect();
    // Roll, pitch and yaw in both configurations; Nz fires no jet and has no scan.
    assert_eq!(jobs.len(), 6);
    let scan_jobs: Vec<ScanJob<'_>> = jobs.iter().map(|j| j.1).collect();
    let flags = gpu().scan_flags(&scan_jobs).unwrap();
    let mut per_pair = vec![Vec::new(); shuttle.loops.len()];
    for ((k, job), f) in jobs.iter().zip(flags) {
        assert_eq!(f, job.scan.exact_flags(job.l), "pair {k}");
        per_pair[*k] = f;
    }
    shuttle.assert_same_analysis(per_pair);
}

/// Flags `f32` hold every flag of `exact` (a superset, which the search treats the same);
/// returns how many (block, column) entries have a flag more.
fn superset(f32: &[u8], exact: &[u8], what: &str) -> usize {
    assert_eq!(f32.len(), exact.len(), "{what}");
    for (k, (&a, &b)) in f32.iter().zip(exact).enumerate() {
        assert_eq!(a & b, b, "{what}: entry {k}: f32 {a:03b}, f64 {b:03b}");
    }
    f32.iter().zip(exact).filter(|(a, b)| a != b).count()
}

#[test]
fn f32_loci_scan_flags_a_superset_and_the_same_limit_cycles() {
    let g = disperse_kernels::GpuBackend::with_precision(true, disperse_kernels::Precision::F32)
        .expect("an adapter (any precision)");
    // Synthetic: every job's f32 flags contain the exact f64 ones, and drop none of the
    // blocks that are clear (the widening is 1e-5 of a box, not a flag everywhere).
    let scans = [synthetic_scan(0.0), synthetic_scan(0.4)];
    let loops = synthetic_loops(scans[0].freqs());
    let jobs = synthetic_jobs(&scans, &loops);
    let flags = g.scan_flags(&jobs).unwrap();
    let (mut extra, mut entries) = (0, 0);
    for (i, (f, job)) in flags.iter().zip(&jobs).enumerate() {
        let exact = job.scan.exact_flags(job.l);
        extra += superset(f, &exact, &format!("job {i}"));
        entries += f.len();
        assert!(f.contains(&0), "job {i}: every block flagged");
    }
    assert!(
        extra * 20 < entries,
        "{extra} of {entries} entries flagged more"
    );

    // The Shuttle's RCS loops: with the f32 flags the limit-cycle check gives the analysis's
    // own result.
    let shuttle = ShuttleLoops::nominal();
    let mut per_pair = vec![Vec::new(); shuttle.loops.len()];
    for (k, flags) in per_pair.iter_mut().enumerate() {
        let Some(job) = shuttle.job(k) else { continue };
        let f = g.scan_flags(&[job]).unwrap().pop().unwrap();
        superset(&f, &job.scan.exact_flags(job.l), &format!("pair {k}"));
        *flags = f;
    }
    shuttle.assert_same_analysis(per_pair);
}
