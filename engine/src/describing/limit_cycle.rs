//! Harmonic-balance limit-cycle prediction, Loeb stability, and the
//! describing-function gain/phase margins.

use super::{invalid, DescribingError};
use crate::analysis::FreqHasher;
use faer::c64;
use std::collections::HashMap;
use std::f64::consts::PI;
use std::hash::BuildHasherDefault;

/// Search region and numerical settings of [`find_limit_cycles`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitCycleOptions {
    /// Amplitudes `[a_min, a_max]` searched (input amplitude of the
    /// nonlinearity).
    pub amplitude_range: (f64, f64),
    /// Frequencies `[ω_min, ω_max]` searched, rad/s.
    pub freq_range_rad_s: (f64, f64),
    /// Scan grid points in amplitude (log-spaced).
    pub amplitude_points: usize,
    /// Scan grid points in frequency (log-spaced).
    pub freq_points: usize,
    /// Newton stops when `|1 + L·N| ≤ residual_tol`.
    pub residual_tol: f64,
    /// Newton iteration limit per start.
    pub max_newton_iterations: usize,
}

impl LimitCycleOptions {
    /// Search over the given ranges with a 64 × 128 scan grid and the
    /// residual tolerance 1e-10.
    pub fn new(amplitude_range: (f64, f64), freq_range_rad_s: (f64, f64)) -> Self {
        Self {
            amplitude_range,
            freq_range_rad_s,
            amplitude_points: 64,
            freq_points: 128,
            residual_tol: 1e-10,
            max_newton_iterations: 60,
        }
    }

    fn validate(&self) -> Result<(), DescribingError> {
        let ok = |(lo, hi): (f64, f64)| lo.is_finite() && hi.is_finite() && lo > 0.0 && hi > lo;
        if !ok(self.amplitude_range) {
            return Err(invalid(
                "amplitude_range",
                format!("need 0 < min < max < ∞, got {:?}", self.amplitude_range),
            ));
        }
        if !ok(self.freq_range_rad_s) {
            return Err(invalid(
                "freq_range_rad_s",
                format!("need 0 < min < max < ∞, got {:?}", self.freq_range_rad_s),
            ));
        }
        if self.amplitude_points < 2 || self.freq_points < 2 {
            return Err(invalid(
                "amplitude_points/freq_points",
                "need at least 2 points each",
            ));
        }
        if !(self.residual_tol.is_finite() && self.residual_tol > 0.0) {
            return Err(invalid("residual_tol", "must be positive"));
        }
        Ok(())
    }
}

/// One predicted limit cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitCycle {
    /// Amplitude of the oscillation at the nonlinearity's input.
    pub amplitude: f64,
    /// Oscillation frequency, rad/s.
    pub freq_rad_s: f64,
    /// Loeb criterion: a perturbation of the amplitude decays back to the
    /// cycle (a sustained oscillation), as opposed to an unstable cycle that
    /// separates decaying from growing motions.
    pub stable_cycle: bool,
}

/// Describing-function analysis of one loop.
#[derive(Debug, Clone, PartialEq)]
pub struct LimitCycleResult {
    /// Whether at least one harmonic balance exists in the search region.
    pub predicted: bool,
    /// All harmonic balances found, by increasing amplitude.
    pub cycles: Vec<LimitCycle>,
    /// When no cycle is predicted: the gain change of `L`, in dB, that would
    /// first create one, `min |20·log₁₀ k|` over solutions of
    /// `1 + k·L(jω)·N(a, ω) = 0` with real `k > 0` in the search region
    /// (reported with its sign: positive means `L` must be *increased*). On
    /// the set where `L·N` is negative real, `k = 1/|L·N|`. For a real DF
    /// with range `[0, N_max]` the `−1/N` locus is the negative real axis
    /// left of `−1/N_max`, and this is `20·log₁₀` of the ratio of `1/N_max`
    /// to the magnitude of `L`'s negative-real-axis crossing. `+∞` when `L·N`
    /// is never negative real in the region (no gain change can create a
    /// cycle); `None` when a cycle is predicted.
    pub df_gain_margin_db: Option<f64>,
    /// When no cycle is predicted: the rotation of `L`, in degrees, that
    /// would first create one, i.e. `180° + arg(L·N)` wrapped to
    /// `(−180°, 180°]` on the set where `|L·N| = 1`, taken where its
    /// magnitude is smallest (positive: extra lag of that much creates the
    /// cycle; negative: extra lead). `+∞` when
    /// `|L·N|` never equals 1 in the region; `None` when a cycle is
    /// predicted.
    pub df_phase_margin_deg: Option<f64>,
}

/// Finds all solutions of the harmonic-balance equation
/// `1 + L(jω)·N(a, ω) = 0` in the search region, classifies them, and, if
/// there are none, measures how far the loop is from one.
///
/// `loop_tf(ω)` is the frequency response of the negative-feedback loop
/// without the nonlinearity; `df(a, ω)` the describing function (a closure
/// over [`describing_function`](super::describing_function), or
/// [`DfTable::interpolate`](super::DfTable::interpolate)).
///
/// # Method
///
/// Work in `u = ln a`, `v = ln ω`, where the region is a rectangle.
/// 1. Scan a grid; every cell where both `P = Re(1 + L·N)` and
///    `Q = Im(1 + L·N)` change sign over its corners, and every local minimum
///    of `|1 + L·N|` below 0.25, starts a damped Newton iteration with a
///    central-difference Jacobian, run to `|1 + L·N| ≤ residual_tol`.
/// 2. Roots closer than 1e-7 in `(u, v)` are merged.
/// 3. Stability by Loeb's criterion. Writing the characteristic equation
///    near the cycle as `F(a, s) = 1 + L(s)·N(a) = 0`, `s = σ + jω`, a
///    perturbation `Δa` moves the root by `Δσ`, and with `F` analytic in `s`
///    (`∂F/∂ω = j·∂F/∂σ`) one finds
///    `Δσ/Δa = −(∂P/∂a·∂Q/∂ω − ∂P/∂ω·∂Q/∂a)/|∂F/∂ω|²`.
///    The cycle is stable (a larger amplitude decays, a smaller one grows)
///    iff
///    `∂P/∂a·∂Q/∂ω − ∂P/∂ω·∂Q/∂a > 0`,
///    which for an ω-independent `N` is the condition that the `−1/N(a)`
///    locus, traversed with increasing `a`, leaves the region encircled by
///    the Nyquist plot of `L` (J. C. Loeb, "A general linearizing process for
///    nonlinear control systems", in A. Tustin (ed.), *Automatic and Manual
///    Control*, Butterworths, 1952; see also A. Gelb and W. E. Vander Velde,
///    *Multiple-Input Describing Functions and Nonlinear System Design*,
///    McGraw-Hill, 1968, ch. 2). For a frequency-dependent `N` the same
///    determinant is used, which assumes `N(a, s)` continues analytically
///    off the jω axis. The determinant has the same sign in `(ln a, ln ω)`.
/// 4. Without roots, the margins of [`LimitCycleResult`] are found on the
///    curves `arg(L·N) = ±180°` (gain) and `|L·N| = 1` (phase): their crossings
///    of the scan-grid edges are located by regula falsi, and around the best
///    few the objective is minimised along the curve (Brent's method, the
///    curve parametrised by `ln ω` or `ln a`, whichever it is not parallel
///    to).
///
/// `L` is evaluated once per scan frequency and then only where Newton or
/// the margin search needs a new frequency (values are cached by `ω`), since
/// for a full vehicle model each evaluation is a large linear solve.
pub fn find_limit_cycles<L, N>(
    loop_tf: L,
    df: N,
    options: &LimitCycleOptions,
) -> Result<LimitCycleResult, DescribingError>
where
    L: FnMut(f64) -> c64,
    N: FnMut(f64, f64) -> c64,
{
    find_limit_cycles_impl(loop_tf, df, None, options)
}

/// The nodes of the scan grid of [`find_limit_cycles`]: its amplitudes and frequencies (the
/// grid is their product, amplitude-major).
pub fn scan_nodes(options: &LimitCycleOptions) -> Result<(Vec<f64>, Vec<f64>), DescribingError> {
    options.validate()?;
    let s = Solver::new(|_| c64::new(0.0, 0.0), |_, _| c64::new(0.0, 0.0), options);
    let amplitudes = (0..options.amplitude_points)
        .map(|i| s.node(i, 0)[0].exp())
        .collect();
    let freqs = (0..options.freq_points)
        .map(|j| s.node(0, j)[1].exp())
        .collect();
    Ok((amplitudes, freqs))
}

/// [`find_limit_cycles`] with the describing function at the scan-grid nodes given:
/// `scan_df[i·freq_points + j]` must be `df(a_i, ω_j)` at the nodes of [`scan_nodes`] (e.g.
/// from [`DfTable::interpolate_grid`](super::DfTable::interpolate_grid)); the scan then reads
/// it instead of calling `df`, so one grid serves every loop seen through the same
/// nonlinearity. The result is the same as [`find_limit_cycles`]'s.
pub fn find_limit_cycles_with_scan<L, N>(
    loop_tf: L,
    df: N,
    scan_df: &ScanDf,
    options: &LimitCycleOptions,
) -> Result<LimitCycleResult, DescribingError>
where
    L: FnMut(f64) -> c64,
    N: FnMut(f64, f64) -> c64,
{
    check_scan_len(scan_df, options)?;
    find_limit_cycles_impl(loop_tf, df, Some(scan_df), options)
}

fn find_limit_cycles_impl<L, N>(
    loop_tf: L,
    mut df: N,
    scan_df: Option<&ScanDf>,
    options: &LimitCycleOptions,
) -> Result<LimitCycleResult, DescribingError>
where
    L: FnMut(f64) -> c64,
    N: FnMut(f64, f64) -> c64,
{
    options.validate()?;
    let own;
    let scan_df = match scan_df {
        Some(s) => s,
        None => {
            let (amps, freqs) = scan_nodes(options)?;
            let values = amps
                .iter()
                .flat_map(|&a| freqs.iter().map(move |&w| (a, w)))
                .map(|(a, w)| df(a, w))
                .collect();
            own = ScanDf::new(values, options)?;
            &own
        }
    };
    let mut solver = Solver::new(loop_tf, df, options);
    solver.scan(scan_df);
    let cycles = solver.solve_roots();
    if !cycles.is_empty() {
        return Ok(LimitCycleResult {
            predicted: true,
            cycles,
            df_gain_margin_db: None,
            df_phase_margin_deg: None,
        });
    }
    let gain = solver
        .margin(NEGATIVE_REAL)
        .map(|g| -20.0 * g.norm().log10())
        .unwrap_or(f64::INFINITY);
    let phase = solver
        .margin(UNIT_CIRCLE)
        .map(|g| wrap_pi(g.arg() + PI).to_degrees())
        .unwrap_or(f64::INFINITY);
    Ok(LimitCycleResult {
        predicted: false,
        cycles,
        df_gain_margin_db: Some(gain),
        df_phase_margin_deg: Some(phase),
    })
}

/// The cycles of Newton roots, by amplitude.
fn cycles_of(roots: Vec<(Point, [c64; 2])>) -> Vec<LimitCycle> {
    let mut cycles: Vec<LimitCycle> = roots
        .into_iter()
        .map(|(x, jac)| {
            // Loeb determinant in (ln a, ln ω); same sign as in (a, ω).
            let loeb = jac[0].re * jac[1].im - jac[1].re * jac[0].im;
            LimitCycle {
                amplitude: x[0].exp(),
                freq_rad_s: x[1].exp(),
                stable_cycle: loeb > 0.0,
            }
        })
        .collect();
    cycles.sort_by(|a, b| a.amplitude.total_cmp(&b.amplitude));
    cycles
}

/// [`find_limit_cycles_with_scan`] at a fraction of the evaluations of the exact `L`: the
/// search (Newton from every start, the margin curves followed and minimised) runs on
/// `approx`, a cheap interpolant of `L`, and its results are polished on `exact` — each root
/// by Newton on the exact `1 + L·N` (so its residual, and the Loeb classification from the
/// exact Jacobian, are those of the exact search), each margin's minimiser projected onto the
/// exact curve (the value is stationary there, so the error is second order in the
/// interpolant's). The scan nodes use `exact` (their frequencies are evaluated once and
/// shared by every loop of a case), so the starts and crossings are the exact search's.
/// Where a polish fails, or starts exist but the approximate search finds no root, that part
/// falls back to the exact search.
///
/// Unlike `exact` (called with ω), `approx_ln` is called with `ln ω` and `df_ln` with
/// `(ln a, ln ω)`, the coordinates the search works in: an interpolant in those coordinates
/// then costs no `exp`/`ln` round trip per call.
///
/// `flags`, where given, are the scan's block flags from [`ScanDf::exact_flags`] of this
/// loop's exact L at the scan columns (as a batched loci scan computes them), used instead of
/// the bounds: the same result.
pub fn find_limit_cycles_polished<L, A, N>(
    mut exact: L,
    approx_ln: A,
    df_ln: N,
    scan_df: &ScanDf,
    flags: Option<&[u8]>,
    options: &LimitCycleOptions,
) -> Result<LimitCycleResult, DescribingError>
where
    L: FnMut(f64) -> c64,
    A: FnMut(f64) -> c64,
    N: Fn(f64, f64) -> c64,
{
    options.validate()?;
    check_scan_len(scan_df, options)?;
    let exact_at_nodes: Vec<(u64, c64)> = (scan_df.freqs.iter())
        .map(|&w| (w.to_bits(), exact(w)))
        .collect();
    // Stage 1: the search on the interpolant (the exact L at the scan nodes).
    let mut a = Solver::new(approx_ln, &df_ln, options);
    a.memoise = false;
    a.l_takes_ln = true;
    a.n_takes_ln = true;
    a.scan_known(scan_df, &exact_at_nodes, flags);
    let starts = a.newton_starts();
    let approx_roots = a.roots_from(&starts);
    let approx_gain = approx_roots
        .is_empty()
        .then(|| a.margin_point(NEGATIVE_REAL))
        .flatten();
    let approx_phase = approx_roots
        .is_empty()
        .then(|| a.margin_point(UNIT_CIRCLE))
        .flatten();
    let grid = a.grid.take();
    drop(a);

    // Stage 2: polish on the exact L.
    let mut b = Solver::new(&mut exact, &df_ln, options);
    b.n_takes_ln = true;
    b.l_cache.extend(exact_at_nodes.iter().copied());
    b.grid = grid;
    let mut roots: Vec<(Point, [c64; 2])> = Vec::new();
    let mut polished_all = true;
    for (x, _) in &approx_roots {
        match b.newton(*x) {
            Some((r, jac)) => {
                if !roots.iter().any(|(q, _)| {
                    (q[0] - r[0]).abs() < MERGE_TOL && (q[1] - r[1]).abs() < MERGE_TOL
                }) {
                    roots.push((r, jac));
                }
            }
            None => polished_all = false,
        }
    }
    if !polished_all || (approx_roots.is_empty() && !starts.is_empty()) {
        roots = b.roots_from(&starts);
    }
    if !roots.is_empty() {
        return Ok(LimitCycleResult {
            predicted: true,
            cycles: cycles_of(roots),
            df_gain_margin_db: None,
            df_phase_margin_deg: None,
        });
    }
    let mut polish = |found: Option<(Point, c64)>, curve: Curve| {
        // No crossing on the interpolant: none on the exact L either, unless the two differ
        // near a node; the exact search settles it.
        let Some((x, _)) = found else {
            return b.margin_point(curve).map(|m| m.1);
        };
        b.project_on_curve(x, curve.constraint)
            .map(|p| p.1)
            .or_else(|| b.margin_point(curve).map(|m| m.1))
    };
    let gain = polish(approx_gain, NEGATIVE_REAL)
        .map(|g| -20.0 * g.norm().log10())
        .unwrap_or(f64::INFINITY);
    let phase = polish(approx_phase, UNIT_CIRCLE)
        .map(|g| wrap_pi(g.arg() + PI).to_degrees())
        .unwrap_or(f64::INFINITY);
    Ok(LimitCycleResult {
        predicted: false,
        cycles: Vec::new(),
        df_gain_margin_db: Some(gain),
        df_phase_margin_deg: Some(phase),
    })
}

/// `scan_df` must be tabulated on the scan grid of `options`.
fn check_scan_len(scan_df: &ScanDf, options: &LimitCycleOptions) -> Result<(), DescribingError> {
    if (scan_df.amplitude_points, scan_df.freq_points)
        != (options.amplitude_points, options.freq_points)
    {
        return Err(DescribingError::DimensionMismatch {
            what: "scan-grid describing-function values",
            expected: format!("{} × {}", options.amplitude_points, options.freq_points),
            got: format!("{} × {}", scan_df.amplitude_points, scan_df.freq_points),
        });
    }
    Ok(())
}

/// Scan-grid rows per block of [`ScanDf`]'s bounds.
const BOUND_ROWS: usize = 16;

/// Blocks per group: a group's bounds hold those of its blocks, so a column where the group
/// can hold nothing skips all of them (most columns of most groups: 8 tests become 1). On the
/// Shuttle loops 8 costs least: 4 tests more groups, 16 more blocks (2 % and 6 % more
/// instructions per limit-cycle check).
const GROUP_BLOCKS: usize = 8;

/// The describing function at the nodes of a scan grid ([`scan_nodes`]), amplitude-major,
/// with bounds of N over blocks of [`BOUND_ROWS`] + 1 consecutive rows in each column.
/// Built once per nonlinearity; every loop searched through it multiplies the bounds by its
/// L at the column and visits only the blocks where a sign change, a Newton start or a
/// margin-curve crossing can lie — a few percent of the grid — with the same result as a
/// visit of every node.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanDf {
    values: Vec<c64>,
    amplitude_points: usize,
    freq_points: usize,
    /// The scan frequencies (columns).
    freqs: Vec<f64>,
    /// Per (block, column), block-major.
    bounds: Vec<DfBounds>,
    /// Per (group of [`GROUP_BLOCKS`] blocks, column), group-major: the bounds over all the
    /// rows of the group's blocks.
    group_bounds: Vec<DfBounds>,
    /// `false`: every block is visited and every crossing ranked (see
    /// [`ScanDf::visiting_every_node`]).
    cull: bool,
}

/// Bounds of N over one block of one scan column: the box of its finite nonzero values
/// (empty, `lo > hi`, when there are none) and the range of |N| over its finite values.
#[derive(Debug, Clone, Copy, PartialEq)]
struct DfBounds {
    re: (f64, f64),
    im: (f64, f64),
    abs: (f64, f64),
    /// The largest magnitude of the box's bounds (0 when empty).
    big: f64,
}

const EMPTY: (f64, f64) = (f64::INFINITY, f64::NEG_INFINITY);

impl DfBounds {
    /// The bounds of column `j` of `values` (`nw` columns) over `rows`.
    fn over(values: &[c64], nw: usize, rows: std::ops::RangeInclusive<usize>, j: usize) -> Self {
        let mut d = DfBounds {
            re: EMPTY,
            im: EMPTY,
            abs: EMPTY,
            big: 0.0,
        };
        for i in rows {
            let n = values[i * nw + j];
            if !(n.re.is_finite() && n.im.is_finite()) {
                continue;
            }
            let m = n.norm();
            d.abs = (d.abs.0.min(m), d.abs.1.max(m));
            if n.re != 0.0 || n.im != 0.0 {
                d.re = (d.re.0.min(n.re), d.re.1.max(n.re));
                d.im = (d.im.0.min(n.im), d.im.1.max(n.im));
                d.big = d.big.max(n.re.abs()).max(n.im.abs());
            }
        }
        d
    }
}

impl ScanDf {
    /// `values[i·freq_points + j]` = N(a_i, ω_j) at the nodes of [`scan_nodes`]`(options)`.
    pub fn new(values: Vec<c64>, options: &LimitCycleOptions) -> Result<ScanDf, DescribingError> {
        let (na, nw) = (options.amplitude_points, options.freq_points);
        if values.len() != na * nw || na < 2 || nw < 1 {
            return Err(DescribingError::DimensionMismatch {
                what: "scan-grid describing-function values",
                expected: (na * nw).to_string(),
                got: values.len().to_string(),
            });
        }
        let blocks = block_count(na);
        let rows_of = |b: usize, span: usize| b * span..=((b + 1) * span).min(na - 1);
        let mut bounds = Vec::with_capacity(blocks * nw);
        for b in 0..blocks {
            for j in 0..nw {
                bounds.push(DfBounds::over(&values, nw, rows_of(b, BOUND_ROWS), j));
            }
        }
        let groups = blocks.div_ceil(GROUP_BLOCKS);
        let mut group_bounds = Vec::with_capacity(groups * nw);
        for g in 0..groups {
            let rows = rows_of(g, GROUP_BLOCKS * BOUND_ROWS);
            for j in 0..nw {
                group_bounds.push(DfBounds::over(&values, nw, rows.clone(), j));
            }
        }
        Ok(ScanDf {
            values,
            amplitude_points: na,
            freq_points: nw,
            freqs: scan_nodes(options)?.1,
            bounds,
            group_bounds,
            cull: true,
        })
    }

    /// The same values, with every node visited by the searches and every margin-curve
    /// crossing ranked: the reference that the bounded visit must reproduce exactly.
    pub fn visiting_every_node(mut self) -> ScanDf {
        self.cull = false;
        self
    }

    /// N at the scan nodes, amplitude-major.
    pub fn values(&self) -> &[c64] {
        &self.values
    }

    /// Scan amplitudes (rows) and frequencies (columns).
    pub fn shape(&self) -> (usize, usize) {
        (self.amplitude_points, self.freq_points)
    }

    /// The scan's column frequencies.
    pub fn freqs(&self) -> &[f64] {
        &self.freqs
    }

    /// Blocks of rows the flags are kept for; block b covers rows
    /// [`block_rows`](Self::block_rows)`(b)` (each block also takes the next one's first row,
    /// which the cells and edges of its last row reach).
    pub fn blocks(&self) -> usize {
        block_count(self.amplitude_points)
    }

    /// Rows per block: block b starts at row b × this.
    pub fn rows_per_block(&self) -> usize {
        BOUND_ROWS
    }

    /// The rows of block `b` (first, last inclusive).
    pub fn block_rows(&self, b: usize) -> (usize, usize) {
        let na = self.amplitude_points;
        (b * BOUND_ROWS, ((b + 1) * BOUND_ROWS).min(na - 1))
    }

    /// The exact block flags of the loop whose L at the scan columns is `l`: per (block,
    /// column), block-major, the searches (`BLOCK_*` bits) that the block's nodes at this
    /// column and the next may hold anything for, from the box of the node values of L·N
    /// (those with a finite N; the real and imaginary parts over a nonzero N, as the searches
    /// skip the nodes where N vanishes) widened by 1e-12 of its size for rounding. A subset
    /// of what the bounds flag, and so the same search result: what a batched loci scan
    /// computes for every node of every loop at once (`kernels/shaders/df_scan.wgsl`).
    pub fn exact_flags(&self, l: &[c64]) -> Vec<u8> {
        let (na, nw) = (self.amplitude_points, self.freq_points);
        assert_eq!(l.len(), nw, "L at every scan column");
        let blocks = self.blocks();
        let mut flags = vec![0u8; blocks * nw];
        for b in 0..blocks {
            let (r0, r1) = self.block_rows(b);
            let column = |j: usize| -> NodeBox {
                let mut bx = NodeBox::EMPTY;
                if j >= nw || !(l[j].re.is_finite() && l[j].im.is_finite()) {
                    return bx;
                }
                for i in r0..=r1.min(na - 1) {
                    bx.add(l[j], self.values[i * nw + j]);
                }
                bx
            };
            let mut here = column(0);
            for j in 0..nw {
                let next = column(j + 1);
                flags[b * nw + j] = here.union(&next).flags();
                here = next;
            }
        }
        flags
    }
}

/// The box of the node values g = L·N over some nodes, for [`ScanDf::exact_flags`] (and
/// mirrored by the GPU's loci scan).
#[derive(Debug, Clone, Copy)]
struct NodeBox {
    re: (f64, f64),
    im: (f64, f64),
    /// Range of |g|².
    abs2: (f64, f64),
    /// A product overflowed: the box holds everything.
    all: bool,
}

impl NodeBox {
    const EMPTY: NodeBox = NodeBox {
        re: EMPTY,
        im: EMPTY,
        abs2: EMPTY,
        all: false,
    };

    fn add(&mut self, l: c64, n: c64) {
        if !(n.re.is_finite() && n.im.is_finite()) {
            return;
        }
        let g = c64::new(l.re * n.re - l.im * n.im, l.re * n.im + l.im * n.re);
        let m2 = g.re * g.re + g.im * g.im;
        if !(g.re.is_finite() && g.im.is_finite() && m2.is_finite()) {
            self.all = true;
            return;
        }
        let grow = |(lo, hi): (f64, f64), v: f64| (lo.min(v), hi.max(v));
        self.abs2 = grow(self.abs2, m2);
        if n.re != 0.0 || n.im != 0.0 {
            self.re = grow(self.re, g.re);
            self.im = grow(self.im, g.im);
        }
    }

    fn union(&self, o: &NodeBox) -> NodeBox {
        let u = |(a, b): (f64, f64), (c, d): (f64, f64)| (a.min(c), b.max(d));
        NodeBox {
            re: u(self.re, o.re),
            im: u(self.im, o.im),
            abs2: u(self.abs2, o.abs2),
            all: self.all || o.all,
        }
    }

    fn flags(&self) -> u8 {
        if self.all {
            return BLOCK_STARTS | BLOCK_NEGATIVE_REAL | BLOCK_UNIT_CIRCLE;
        }
        // Widened by far more than the rounding of one product (a few ulp of |g|), so that
        // the values the searches compute, on any device, lie inside.
        const WIDEN: f64 = 1e-12;
        let size = [self.re.0, self.re.1, self.im.0, self.im.1]
            .iter()
            .filter(|v| v.is_finite())
            .fold(0.0f64, |m, v| m.max(v.abs()));
        let by = WIDEN * size;
        let widen = |(lo, hi): (f64, f64), by: f64| (lo - by, hi + by);
        let (re, im) = (widen(self.re, by), widen(self.im, by));
        let abs2 = widen(self.abs2, WIDEN * self.abs2.1.abs().min(f64::MAX));
        let mut f = 0;
        if meets(re, -1.0 - NEAR_ZERO, -1.0 + NEAR_ZERO) && meets(im, -NEAR_ZERO, NEAR_ZERO) {
            f |= BLOCK_STARTS;
        }
        if meets(im, 0.0, 0.0) {
            f |= BLOCK_NEGATIVE_REAL;
        }
        if meets(abs2, 1.0, 1.0) {
            f |= BLOCK_UNIT_CIRCLE;
        }
        f
    }
}

fn block_count(amplitude_points: usize) -> usize {
    (amplitude_points - 1).div_ceil(BOUND_ROWS).max(1)
}

/// Bounds of `L·N` over one block of one column, widened by far more than the rounding of
/// the products, so that every node value computed there lies inside.
#[derive(Debug, Clone, Copy)]
struct LoopGainBounds {
    re: (f64, f64),
    im: (f64, f64),
    abs: (f64, f64),
}

impl LoopGainBounds {
    const EMPTY: LoopGainBounds = LoopGainBounds {
        re: EMPTY,
        im: EMPTY,
        abs: EMPTY,
    };

    fn of(l: c64, n: &DfBounds) -> LoopGainBounds {
        if !(l.re.is_finite() && l.im.is_finite()) || n.abs.0 > n.abs.1 {
            // Every node of the block is non-finite (L is) or has no finite N.
            return LoopGainBounds::EMPTY;
        }
        const WIDEN: f64 = 1e-12;
        // s is finite and lo ≤ hi are finite, so the products are ordered by the sign of s
        // (rounding is monotone); no NaN-aware min/max is needed.
        let scale = |s: f64, (lo, hi): (f64, f64)| {
            let (a, b) = (s * lo, s * hi);
            if s >= 0.0 {
                (a, b)
            } else {
                (b, a)
            }
        };
        let sum = |(a, b): (f64, f64), (c, d): (f64, f64)| (a + c, b + d);
        // Below 1e150 in both factors no product, sum or widening can overflow, so no NaN
        // can arise and the checks are skipped.
        let tame = l.re.abs() + l.im.abs() < 1e150 && n.big < 1e150;
        let widen = |(lo, hi): (f64, f64), by: f64| {
            if !tame && (lo.is_nan() || hi.is_nan() || by.is_nan()) {
                (f64::NEG_INFINITY, f64::INFINITY)
            } else {
                (lo - by, hi + by)
            }
        };
        let (re, im) = if n.re.0 > n.re.1 {
            (EMPTY, EMPTY)
        } else {
            let by = WIDEN * (l.re.abs() + l.im.abs()) * n.big;
            (
                widen(sum(scale(l.re, n.re), scale(-l.im, n.im)), by),
                widen(sum(scale(l.re, n.im), scale(l.im, n.re)), by),
            )
        };
        let m = modulus(l);
        let abs = widen((m * n.abs.0, m * n.abs.1), WIDEN * m * n.abs.1);
        LoopGainBounds { re, im, abs }
    }

    fn union(self, o: LoopGainBounds) -> LoopGainBounds {
        // Plain comparisons (one instruction each): a NaN bound, which `of` never makes, would
        // propagate or be dropped, and `meets` lets a NaN through.
        let u = |(a, b): (f64, f64), (c, d): (f64, f64)| {
            (if c < a { c } else { a }, if d > b { d } else { b })
        };
        LoopGainBounds {
            re: u(self.re, o.re),
            im: u(self.im, o.im),
            abs: u(self.abs, o.abs),
        }
    }
}

/// Whether `range` meets `[lo, hi]` (a NaN bound meets everything).
#[allow(clippy::neg_cmp_op_on_partial_ord)] // negations that let NaN through
fn meets((a, b): (f64, f64), lo: f64, hi: f64) -> bool {
    !(a > hi) && !(b < lo)
}

/// Which searches a block of the scan may hold anything for: Newton starts, crossings of
/// the curve `L·N` negative real (gain margin), crossings of `|L·N| = 1` (phase margin).
/// [`ScanDf::exact_flags`] and the GPU's loci scan (`kernels/shaders/df_scan.wgsl`) set the
/// same bits.
pub const BLOCK_STARTS: u8 = 1;
pub const BLOCK_NEGATIVE_REAL: u8 = 2;
pub const BLOCK_UNIT_CIRCLE: u8 = 4;

/// `L·N` on the scan grid: L at the scan columns, N from a [`ScanDf`], and per (block,
/// column) what the block's cells and edges towards the next column may hold.
struct Grid<'s> {
    df: &'s ScanDf,
    l: Vec<c64>,
    blocks: usize,
    flags: Vec<u8>,
}

impl<'s> Grid<'s> {
    /// The grid, with the block flags `given` (from [`ScanDf::exact_flags`] or a batched
    /// loci scan of the same L) or computed from the bounds.
    fn new(df: &'s ScanDf, l: Vec<c64>, given: Option<&[u8]>) -> Grid<'s> {
        let (na, nw) = (df.amplitude_points, df.freq_points);
        let blocks = block_count(na);
        if let Some(flags) = given.filter(|_| df.cull) {
            assert_eq!(
                flags.len(),
                blocks * nw,
                "one flag set per block and column"
            );
            return Grid {
                df,
                l,
                blocks,
                flags: flags.to_vec(),
            };
        }
        let mut flags = vec![if df.cull { 0 } else { u8::MAX }; blocks * nw];
        // What a cell or an edge from column j to column j + 1 may hold, given bounds of
        // L·N over the rows in question at both columns.
        let reach = |here: LoopGainBounds, next: LoopGainBounds| {
            let u = here.union(next);
            let mut f = 0;
            // Cells whose Re and Im of 1 + L·N change sign, and nodes with
            // |Re|, |Im| of 1 + L·N below NEAR_ZERO.
            if meets(u.re, -1.0 - NEAR_ZERO, -1.0 + NEAR_ZERO) && meets(u.im, -NEAR_ZERO, NEAR_ZERO)
            {
                f |= BLOCK_STARTS;
            }
            if meets(u.im, 0.0, 0.0) {
                f |= BLOCK_NEGATIVE_REAL;
            }
            if meets(u.abs, 1.0, 1.0) {
                f |= BLOCK_UNIT_CIRCLE;
            }
            f
        };
        let at = |bounds: &[DfBounds], b: usize, j: usize| {
            if j < nw {
                LoopGainBounds::of(l[j], &bounds[b * nw + j])
            } else {
                LoopGainBounds::EMPTY
            }
        };
        if df.cull {
            // A group's bounds contain its blocks' (interval products are monotone in their
            // operands, and the widening grows with them), so a column where the group
            // reaches nothing leaves every block of it unflagged: only the others are tested.
            let mut group_reaches = vec![false; nw];
            for g in 0..blocks.div_ceil(GROUP_BLOCKS) {
                let mut here = at(&df.group_bounds, g, 0);
                for (j, reaches) in group_reaches.iter_mut().enumerate() {
                    let next = at(&df.group_bounds, g, j + 1);
                    *reaches = reach(here, next) != 0;
                    here = next;
                }
                for b in g * GROUP_BLOCKS..((g + 1) * GROUP_BLOCKS).min(blocks) {
                    // A block's bounds at column j + 1, kept for the next column (the
                    // columns a group reaches come in runs).
                    let mut kept: Option<(usize, LoopGainBounds)> = None;
                    for j in (0..nw).filter(|&j| group_reaches[j]) {
                        let here = match kept {
                            Some((k, bounds)) if k == j => bounds,
                            _ => at(&df.bounds, b, j),
                        };
                        let next = at(&df.bounds, b, j + 1);
                        flags[b * nw + j] = reach(here, next);
                        kept = Some((j + 1, next));
                    }
                }
            }
        }
        Grid {
            df,
            l,
            blocks,
            flags,
        }
    }

    fn at(&self, i: usize, j: usize) -> Option<c64> {
        let g = self.l[j] * self.df.values[i * self.df.freq_points + j];
        (g.re.is_finite() && g.im.is_finite()).then_some(g)
    }

    /// The (block, column) pairs flagged for the searches in `flag`, as (the block's rows,
    /// column), block by block.
    fn flagged_block_columns(&self, flag: u8) -> Vec<(std::ops::Range<usize>, usize)> {
        let (na, nw) = (self.df.amplitude_points, self.df.freq_points);
        let mut out = Vec::new();
        for b in 0..self.blocks {
            // The rows whose block this is: its bounds also cover the next block's first
            // row, which the cells and edges of its last row reach.
            let end = if b + 1 == self.blocks {
                na
            } else {
                (b + 1) * BOUND_ROWS
            };
            for j in 0..nw {
                if self.flags[b * nw + j] & flag != 0 {
                    out.push((b * BOUND_ROWS..end, j));
                }
            }
        }
        out
    }

    /// The nodes (i, j) whose cell, node and edges to (i + 1, j) and (i, j + 1) may hold
    /// anything for the searches in `flag`, block by block (rows of each block in order).
    fn nodes_that_may_hold(&self, flag: u8) -> Vec<Node> {
        let columns = self.flagged_block_columns(flag);
        // Sized up front (a few thousand nodes would regrow it a dozen times).
        let mut nodes = Vec::with_capacity(columns.iter().map(|(rows, _)| rows.len()).sum());
        for (rows, j) in columns {
            nodes.extend(rows.map(|i| (i, j)));
        }
        nodes
    }
}

/// |z| by a square root where that cannot overflow or underflow (the searches evaluate it
/// at every visited node; `hypot` is several times dearer), else by `hypot`.
fn modulus(z: c64) -> f64 {
    let m2 = z.re * z.re + z.im * z.im;
    if m2 > 1e-290 && m2 < 1e290 {
        m2.sqrt()
    } else {
        z.norm()
    }
}

/// Wraps an angle into `(−π, π]` (the convention of the linear margins).
fn wrap_pi(x: f64) -> f64 {
    x - 2.0 * PI * ((x - PI) / (2.0 * PI)).ceil()
}

/// `L·N` is negative real where this is zero and `Re(L·N) < 0`.
fn gain_constraint(g: c64) -> f64 {
    let m = modulus(g);
    if m > 0.0 {
        g.im / m
    } else {
        f64::NAN
    }
}

/// Sign of [`gain_constraint`] where it is certainly nonzero and far from underflow
/// (|value| > 1e-100: a product of two such values cannot underflow), else 0.
fn gain_sign(g: c64) -> i8 {
    let s = g.re.abs() + g.im.abs();
    // |Im g|/|g| ≥ |Im g|/(|Re g| + |Im g|) (to rounding).
    if s.is_finite() && g.im.abs() > 1e-100 * s {
        if g.im > 0.0 {
            1
        } else {
            -1
        }
    } else {
        0
    }
}

fn gain_objective(g: c64) -> f64 {
    if g.re < 0.0 && modulus(g) > 0.0 {
        modulus(g).ln().abs()
    } else {
        f64::INFINITY
    }
}

fn phase_constraint(g: c64) -> f64 {
    modulus(g) - 1.0
}

/// Sign of [`phase_constraint`] where |L·N| is clearly away from 1 (by more than the
/// rounding of |L·N|², so that the sign of |L·N| − 1 is certain), else 0.
fn phase_sign(g: c64) -> i8 {
    let m2 = g.re * g.re + g.im * g.im;
    if m2.is_finite() && m2 > 1.0 + 1e-9 {
        1
    } else if m2 < 1.0 - 1e-9 {
        -1
    } else {
        0
    }
}

fn phase_objective(g: c64) -> f64 {
    wrap_pi(g.arg() + PI).abs()
}

/// A bound on a margin curve's objective, prepared so that testing a node against it needs no
/// `ln` or `atan2`: the edge scan ranks crossings by an objective interpolated between the
/// two ends, and once it holds enough candidates an edge whose ends both exceed the worst of
/// them cannot rank among them.
#[derive(Clone, Copy)]
struct ObjectiveBound {
    /// The bound, widened by 1e-9 relative and absolute (far above the rounding of the
    /// objectives, of their interpolation and of the tests below).
    value: f64,
    /// `cos(value)`: the phase objective (the angle θ ∈ [0, π] from the negative real axis)
    /// exceeds `value` where `cos θ = −Re g/|g|` is below this.
    cos: f64,
    /// `|ln |g||` exceeds `value` where `|g|²` is outside `[lo2, hi2]` (0 and ∞: no test).
    lo2: f64,
    hi2: f64,
}

impl ObjectiveBound {
    fn new(bound: f64) -> ObjectiveBound {
        let value = bound + 1e-9 * (1.0 + bound.abs());
        let (lo2, hi2) = ((-2.0 * value).exp(), (2.0 * value).exp());
        ObjectiveBound {
            value,
            cos: if value < PI {
                value.cos() - 1e-12
            } else {
                -2.0
            },
            lo2: if lo2 > 1e-280 {
                lo2 * (1.0 - 1e-12)
            } else {
                0.0
            },
            hi2: if hi2 < 1e280 {
                hi2 * (1.0 + 1e-12)
            } else {
                f64::INFINITY
            },
        }
    }
}

/// Whether [`gain_objective`]`(g)` certainly exceeds `b`.
fn gain_objective_exceeds(g: c64, b: &ObjectiveBound) -> bool {
    if g.re >= 0.0 || g.re.is_nan() {
        // The objective is +∞ (ranked as 1e300).
        return b.value < 1e300;
    }
    let m2 = g.re * g.re + g.im * g.im;
    m2 < b.lo2 || m2 > b.hi2
}

/// Whether [`phase_objective`]`(g)` certainly exceeds `b`.
fn phase_objective_exceeds(g: c64, b: &ObjectiveBound) -> bool {
    // NaN (g = 0) compares false: no claim.
    -g.re / modulus(g) < b.cos
}

/// Central-difference step in `(ln a, ln ω)`.
const FD_STEP: f64 = 1e-6;
/// Roots closer than this in `(ln a, ln ω)` are one root.
const MERGE_TOL: f64 = 1e-7;
/// Grid-node values of `|1 + L·N|` below this that are local minima also
/// start Newton (tangential or near-double roots without sign changes).
const NEAR_ZERO: f64 = 0.25;
/// Number of best grid crossings refined along each margin curve.
const MARGIN_CANDIDATES: usize = 3;
/// A point is on a margin curve when its constraint is this small (the
/// constraints are `sin arg(L·N)` and `|L·N| − 1`, both O(1)).
const CURVE_TOL: f64 = 1e-13;

/// A margin curve: its constraint (zero on the curve), a cheap certain sign of it (0 where
/// not certain, which lets the edge scan skip edges without a crossing before evaluating the
/// constraint), the objective minimised along it, and the scan blocks that may hold it.
#[derive(Clone, Copy)]
struct Curve {
    constraint: fn(c64) -> f64,
    sign: fn(c64) -> i8,
    objective: fn(c64) -> f64,
    /// Whether `objective` certainly exceeds a bound (false where not certain).
    exceeds: fn(c64, &ObjectiveBound) -> bool,
    block: u8,
}

/// `L·N` negative real: the gain margin's curve.
const NEGATIVE_REAL: Curve = Curve {
    constraint: gain_constraint,
    sign: gain_sign,
    objective: gain_objective,
    exceeds: gain_objective_exceeds,
    block: BLOCK_NEGATIVE_REAL,
};

/// `|L·N| = 1`: the phase margin's curve.
const UNIT_CIRCLE: Curve = Curve {
    constraint: phase_constraint,
    sign: phase_sign,
    objective: phase_objective,
    exceeds: phase_objective_exceeds,
    block: BLOCK_UNIT_CIRCLE,
};

struct Solver<'o, L, N> {
    l: L,
    n: N,
    options: &'o LimitCycleOptions,
    /// `(u_min, u_max)`, `(v_min, v_max)`.
    bounds: [(f64, f64); 2],
    /// Grid spacing in `u` and `v`.
    step: [f64; 2],
    /// `L·N` on the scan grid (after [`scan`](Self::scan)).
    grid: Option<Grid<'o>>,
    /// `L(jω)` by the bits of `ω`: `L` may be a solve of a large system,
    /// and Newton's amplitude steps, vertical grid edges and ω-independent
    /// curves revisit the same frequencies.
    l_cache: HashMap<u64, c64, BuildHasherDefault<FreqHasher>>,
    /// Whether to use `l_cache`: not for an `L` cheaper than the lookup (an interpolant).
    memoise: bool,
    /// `l` takes `ln ω` rather than `ω`; `n` takes `(ln a, ln ω)` rather than `(a, ω)`.
    l_takes_ln: bool,
    n_takes_ln: bool,
    /// The last [`loop_gain`](Self::loop_gain) evaluated, and where.
    last_gain: Option<(Point, Option<c64>)>,
}

type Point = [f64; 2];
/// Grid node `(amplitude index, frequency index)`.
type Node = (usize, usize);

impl<'o, L, N> Solver<'o, L, N>
where
    L: FnMut(f64) -> c64,
    N: FnMut(f64, f64) -> c64,
{
    fn new(l: L, n: N, options: &'o LimitCycleOptions) -> Self {
        let bounds = [
            (
                options.amplitude_range.0.ln(),
                options.amplitude_range.1.ln(),
            ),
            (
                options.freq_range_rad_s.0.ln(),
                options.freq_range_rad_s.1.ln(),
            ),
        ];
        let step = [
            (bounds[0].1 - bounds[0].0) / (options.amplitude_points - 1) as f64,
            (bounds[1].1 - bounds[1].0) / (options.freq_points - 1) as f64,
        ];
        Self {
            l,
            n,
            options,
            bounds,
            step,
            grid: None,
            l_cache: HashMap::default(),
            memoise: true,
            l_takes_ln: false,
            n_takes_ln: false,
            last_gain: None,
        }
    }

    fn node(&self, i: usize, j: usize) -> Point {
        // Exact end points: the last node must not fall outside the region.
        let coord = |k: usize, idx: usize, count: usize| {
            if idx + 1 == count {
                self.bounds[k].1
            } else {
                self.bounds[k].0 + idx as f64 * self.step[k]
            }
        };
        [
            coord(0, i, self.options.amplitude_points),
            coord(1, j, self.options.freq_points),
        ]
    }

    fn at(&self, i: usize, j: usize) -> Option<c64> {
        self.grid.as_ref()?.at(i, j)
    }

    fn loop_tf(&mut self, w: f64) -> c64 {
        let takes_ln = self.l_takes_ln;
        let l = &mut self.l;
        let mut eval = || if takes_ln { l(w.ln()) } else { l(w) };
        if !self.memoise {
            return eval();
        }
        *self.l_cache.entry(w.to_bits()).or_insert_with(eval)
    }

    /// `L(jω)·N(a, ω)` at `x = (ln a, ln ω)`.
    fn loop_gain(&mut self, x: Point) -> Option<c64> {
        // The searches often ask again for the point they just evaluated (a curve point found
        // by a root search, then its objective).
        if let Some((at, g)) = self.last_gain {
            if at == x {
                return g;
            }
        }
        let g = self.eval_loop_gain(x);
        self.last_gain = Some((x, g));
        g
    }

    fn eval_loop_gain(&mut self, x: Point) -> Option<c64> {
        let l = if self.l_takes_ln && !self.memoise {
            (self.l)(x[1])
        } else {
            self.loop_tf(x[1].exp())
        };
        let n = if self.n_takes_ln {
            (self.n)(x[0], x[1])
        } else {
            (self.n)(x[0].exp(), x[1].exp())
        };
        let g = l * n;
        (g.re.is_finite() && g.im.is_finite()).then_some(g)
    }

    /// L at the scan columns, and the grid of `L·N` with N from `scan_df`.
    fn scan(&mut self, scan_df: &'o ScanDf) {
        self.scan_known(scan_df, &[], None);
    }

    /// [`scan`](Self::scan), with L taken from `known` (`(ω bits, L)` by column) where
    /// its frequency is the column's.
    fn scan_known(&mut self, scan_df: &'o ScanDf, known: &[(u64, c64)], flags: Option<&[u8]>) {
        let nw = self.options.freq_points;
        // A node's frequency depends on its column only.
        let l_values: Vec<c64> = (0..nw)
            .map(|j| {
                let w = self.node(0, j)[1].exp();
                match known.get(j) {
                    Some(&(bits, l)) if bits == w.to_bits() => l,
                    _ => self.loop_tf(w),
                }
            })
            .collect();
        self.grid = Some(Grid::new(scan_df, l_values, flags));
    }

    /// The nodes whose cell, node and edges may hold anything for `flag`, block by block.
    fn nodes_that_may_hold(&self, flag: u8) -> Vec<Node> {
        self.grid
            .as_ref()
            .map_or_else(Vec::new, |g| g.nodes_that_may_hold(flag))
    }

    fn in_region(&self, x: Point, slack: f64) -> bool {
        (0..2).all(|k| {
            let pad = slack * (self.bounds[k].1 - self.bounds[k].0);
            x[k] >= self.bounds[k].0 - pad && x[k] <= self.bounds[k].1 + pad
        })
    }

    /// `[∂/∂u, ∂/∂v]` of `1 + L·N` by central differences.
    fn jacobian(&mut self, x: Point) -> Option<[c64; 2]> {
        let mut d = [c64::new(0.0, 0.0); 2];
        for (k, dk) in d.iter_mut().enumerate() {
            let mut plus = x;
            let mut minus = x;
            plus[k] += FD_STEP;
            minus[k] -= FD_STEP;
            *dk = (self.loop_gain(plus)? - self.loop_gain(minus)?) / (2.0 * FD_STEP);
        }
        Some(d)
    }

    /// Damped Newton on `1 + L·N = 0` from `x0`; returns the root and the
    /// Jacobian there.
    fn newton(&mut self, x0: Point) -> Option<(Point, [c64; 2])> {
        let tol = self.options.residual_tol;
        let mut x = x0;
        let mut f = 1.0 + self.loop_gain(x)?;
        for _ in 0..self.options.max_newton_iterations {
            let jac = self.jacobian(x)?;
            if modulus(f) <= tol {
                return self.in_region(x, 1e-12).then_some((x, jac));
            }
            // [P_u P_v; Q_u Q_v]·Δ = −[P; Q]
            let det = jac[0].re * jac[1].im - jac[1].re * jac[0].im;
            if !(det.abs() > 0.0 && det.is_finite()) {
                return None;
            }
            let dx = [
                -(f.re * jac[1].im - jac[1].re * f.im) / det,
                -(jac[0].re * f.im - f.re * jac[0].im) / det,
            ];
            let mut lambda = 1.0;
            let mut accepted = false;
            while lambda >= 1.0 / 1024.0 {
                let xn = [x[0] + lambda * dx[0], x[1] + lambda * dx[1]];
                if self.in_region(xn, 0.1) {
                    if let Some(g) = self.loop_gain(xn) {
                        let fnew = 1.0 + g;
                        if modulus(fnew) < modulus(f) {
                            x = xn;
                            f = fnew;
                            accepted = true;
                            break;
                        }
                    }
                }
                lambda *= 0.5;
            }
            if !accepted {
                // Stagnation at the resolution of the function (e.g. a kink
                // of a tabulated DF): accept a small residual.
                return (modulus(f) <= tol.sqrt() && self.in_region(x, 1e-12))
                    .then(|| self.jacobian(x).map(|j| (x, j)))
                    .flatten();
            }
        }
        (modulus(f) <= tol.sqrt() && self.in_region(x, 1e-12))
            .then(|| self.jacobian(x).map(|j| (x, j)))
            .flatten()
    }

    fn solve_roots(&mut self) -> Vec<LimitCycle> {
        let starts = self.newton_starts();
        let roots = self.roots_from(&starts);
        cycles_of(roots)
    }

    /// The centre of cell (i, j) if both parts of `1 + L·N` change sign over its corners.
    fn cell_start(&self, i: usize, j: usize) -> Option<Point> {
        let g = [
            self.at(i, j)?,
            self.at(i + 1, j)?,
            self.at(i, j + 1)?,
            self.at(i + 1, j + 1)?,
        ];
        // Nodes where the DF vanishes (inside a dead zone) have Im(1 + L·N) = 0
        // identically; they say nothing about where Im changes sign and are left out.
        let mut f = [c64::new(0.0, 0.0); 4];
        let mut k = 0;
        for g in g {
            // |g| > 0 (g is finite).
            if g.re != 0.0 || g.im != 0.0 {
                f[k] = 1.0 + g;
                k += 1;
            }
        }
        if k < 2 {
            return None;
        }
        let f = &f[..k];
        // The values are finite: plain comparisons, not NaN-aware min/max.
        let spans = |part: fn(&c64) -> f64| {
            f.iter().any(|z| part(z) <= 0.0) && f.iter().any(|z| part(z) >= 0.0)
        };
        if !(spans(|z| z.re) && spans(|z| z.im)) {
            return None;
        }
        // Both parts changing sign is necessary for a root, not sufficient: across a lightly
        // damped pole of L between two columns, L·N turns half a circle at every amplitude.
        // A root inside makes 1 + L·N wind once round the cell (the argument principle; the
        // sampled winding is exact while 1 + L·N turns by less than π along each edge, the
        // resolution the sign test assumes as well); the pole's half turns along the lower
        // and upper edges cancel.
        let round = [g[0], g[1], g[3], g[2]].map(|g| 1.0 + g);
        let turn: f64 = (0..4)
            .map(|k| {
                let (p, q) = (round[k], round[(k + 1) % 4]);
                (q * p.conj()).arg()
            })
            .sum();
        let on_corner = round.iter().any(|z| z.re == 0.0 && z.im == 0.0);
        (on_corner || turn.abs() > PI).then(|| {
            let (p, q) = (self.node(i, j), self.node(i + 1, j + 1));
            [0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1])]
        })
    }

    /// Where Newton starts: cells where both parts of `1 + L·N` change sign, and grid
    /// nodes where `|1 + L·N|` has a small local minimum.
    fn newton_starts(&self) -> Vec<Point> {
        let (na, nw) = (self.options.amplitude_points, self.options.freq_points);
        // Found block by block, listed in row-major order.
        let mut cells: Vec<(Node, Point)> = Vec::new();
        let mut nodes: Vec<(Node, Point)> = Vec::new();
        for (i, j) in self.nodes_that_may_hold(BLOCK_STARTS) {
            if i + 1 < na && j + 1 < nw {
                if let Some(x) = self.cell_start(i, j) {
                    cells.push(((i, j), x));
                }
            }
            let Some(g) = self.at(i, j) else { continue };
            let z = 1.0 + g;
            // |z| ≥ max(|Re z|, |Im z|), also in floating point.
            if z.re.abs() >= NEAR_ZERO || z.im.abs() >= NEAR_ZERO {
                continue;
            }
            let r = modulus(z);
            if r >= NEAR_ZERO {
                continue;
            }
            let is_min = (i.saturating_sub(1)..=(i + 1).min(na - 1)).all(|ii| {
                (j.saturating_sub(1)..=(j + 1).min(nw - 1))
                    .all(|jj| self.at(ii, jj).is_none_or(|h| modulus(1.0 + h) >= r))
            });
            if is_min {
                nodes.push(((i, j), self.node(i, j)));
            }
        }
        // Cells first, then nodes, each in row-major order (Newton runs from them in turn).
        cells.sort_unstable_by_key(|c| c.0);
        nodes.sort_unstable_by_key(|c| c.0);
        cells.into_iter().chain(nodes).map(|c| c.1).collect()
    }

    /// Distinct roots (and the Jacobian there) found by Newton from `starts`.
    fn roots_from(&mut self, starts: &[Point]) -> Vec<(Point, [c64; 2])> {
        let mut roots: Vec<(Point, [c64; 2])> = Vec::new();
        for &s in starts {
            // A start in the cell of a known root would only find it again.
            if roots.iter().any(|(r, _)| {
                (r[0] - s[0]).abs() <= self.step[0] && (r[1] - s[1]).abs() <= self.step[1]
            }) {
                continue;
            }
            if let Some((x, jac)) = self.newton(s) {
                if !roots.iter().any(|(r, _)| {
                    (r[0] - x[0]).abs() < MERGE_TOL && (r[1] - x[1]).abs() < MERGE_TOL
                }) {
                    roots.push((x, jac));
                }
            }
        }
        roots
    }

    /// Root of `constraint(L·N)` on the segment `p → q` by Illinois regula
    /// falsi, given the constraint values at the ends (of opposite sign).
    fn segment_root(
        &mut self,
        p: Point,
        q: Point,
        mut cp: f64,
        mut cq: f64,
        constraint: fn(c64) -> f64,
    ) -> Option<Point> {
        let lerp = |t: f64| [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])];
        if cp == 0.0 {
            return Some(p);
        }
        if cq == 0.0 {
            return Some(q);
        }
        let (mut lo, mut hi) = (0.0f64, 1.0f64);
        let mut side = 0;
        for _ in 0..200 {
            let t = (lo * cq - hi * cp) / (cq - cp);
            let t = if t.is_finite() && t > lo && t < hi {
                t
            } else {
                0.5 * (lo + hi)
            };
            let ct = constraint(self.loop_gain(lerp(t))?);
            if !ct.is_finite() {
                return None;
            }
            if ct.abs() <= CURVE_TOL || hi - lo <= 1e-14 {
                return Some(lerp(t));
            }
            if (ct > 0.0) == (cp > 0.0) {
                lo = t;
                cp = ct;
                if side == -1 {
                    cq *= 0.5;
                }
                side = -1;
            } else {
                hi = t;
                cq = ct;
                if side == 1 {
                    cp *= 0.5;
                }
                side = 1;
            }
            if (hi - lo) <= 1e-13 {
                return Some(lerp(0.5 * (lo + hi)));
            }
        }
        Some(lerp(0.5 * (lo + hi)))
    }

    /// Smallest `objective(L·N)` on the curve `constraint(L·N) = 0` in the
    /// region; returns `L·N` at the minimiser.
    /// `sign` is a cheap, certain sign of `constraint` (0 where not certain), which lets the
    /// edge scan skip the edges without a crossing before evaluating `constraint`.
    fn margin(&mut self, curve: Curve) -> Option<c64> {
        self.margin_point(curve).map(|b| b.1)
    }

    /// [`margin`](Self::margin) with the minimiser `(ln a, ln ω)`.
    fn margin_point(&mut self, curve: Curve) -> Option<(Point, c64)> {
        let Curve {
            constraint,
            sign,
            objective,
            exceeds,
            block,
        } = curve;
        let (na, nw) = (self.options.amplitude_points, self.options.freq_points);
        // Edge crossings with an interpolated objective for ranking, in the order: by
        // estimate, ties in row-major order of the edges (each node's edge along the
        // amplitude first), whatever order the blocks were visited in.
        // (estimated objective, node, neighbouring node)
        let edge = |c: &(f64, Node, Node)| (c.1, c.2 .0 == c.1 .0);
        let order = |a: &(f64, Node, Node), b: &(f64, Node, Node)| {
            a.0.total_cmp(&b.0).then_with(|| edge(a).cmp(&edge(b)))
        };
        // Only the first `keep` are refined. The list is cut back to them whenever it grows to
        // four times that; the worst kept estimate then bounds what can still rank among
        // them. An estimate lies between its two ends' objectives (t ∈ [0, 1]), so an edge
        // whose ends both exceed the bound is skipped, which keeps the same first `keep`.
        // A visit of every node ([`ScanDf::visiting_every_node`]) ranks every crossing
        // instead: the reference the pruned ranking is tested against.
        let prune = self.grid.as_ref().is_some_and(|g| g.df.cull);
        let keep = 4 * MARGIN_CANDIDATES;
        let mut crossings: Vec<(f64, Node, Node)> = Vec::with_capacity(4 * keep);
        let mut bound: Option<ObjectiveBound> = None;
        let mut consider_edge = |gp: c64, cp: f64, gq: c64, p: Node, q: Node| {
            let cq = constraint(gq);
            if !(cp.is_finite() && cq.is_finite()) || cp * cq > 0.0 || (cp == 0.0 && cq == 0.0) {
                return;
            }
            if bound.is_some_and(|b| exceeds(gp, &b) && exceeds(gq, &b)) {
                return;
            }
            let t = if cp == cq { 0.5 } else { cp / (cp - cq) };
            let estimate = (1.0 - t) * objective(gp).min(1e300) + t * objective(gq).min(1e300);
            crossings.push((estimate, p, q));
            if prune && crossings.len() == 4 * keep {
                crossings.select_nth_unstable_by(keep - 1, order);
                crossings.truncate(keep);
                bound = Some(ObjectiveBound::new(crossings[keep - 1].0));
            }
        };
        // Each flagged block-column is walked down its rows, so that a node's value and sign,
        // computed for its edge from the node above, serve again for its own edges.
        if let Some(grid) = &self.grid {
            for (rows, j) in grid.flagged_block_columns(block) {
                let mut below: Option<(Option<c64>, i8)> = None;
                for i in rows {
                    let (here, sp) = below
                        .take()
                        .unwrap_or_else(|| grid.at(i, j).map_or((None, 0), |g| (Some(g), sign(g))));
                    let down = (i + 1 < na)
                        .then(|| grid.at(i + 1, j).map_or((None, 0), |g| (Some(g), sign(g))));
                    below = down;
                    let Some(gp) = here else { continue };
                    // Both constraints certainly of one sign: their product is positive.
                    let mut cp = None;
                    if let Some((Some(gq), sq)) = down {
                        if !(sp != 0 && sp == sq) {
                            let c = *cp.get_or_insert_with(|| constraint(gp));
                            consider_edge(gp, c, gq, (i, j), (i + 1, j));
                        }
                    }
                    if j + 1 < nw {
                        if let Some(gq) = grid.at(i, j + 1) {
                            if !(sp != 0 && sp == sign(gq)) {
                                let c = *cp.get_or_insert_with(|| constraint(gp));
                                consider_edge(gp, c, gq, (i, j), (i, j + 1));
                            }
                        }
                    }
                }
            }
        }
        crossings.sort_by(order);

        let mut best: Option<(f64, Point, c64)> = None;
        let consider = |value: f64, x: Point, g: c64, best: &mut Option<(f64, Point, c64)>| {
            if value.is_finite() && best.is_none_or(|b| value < b.0) {
                *best = Some((value, x, g));
            }
        };
        let mut refined: Vec<(f64, Point)> = Vec::new();
        for &(_, (i, j), (ii, jj)) in crossings.iter().take(keep) {
            let (p, q) = (self.node(i, j), self.node(ii, jj));
            let (Some(gp), Some(gq)) = (self.at(i, j), self.at(ii, jj)) else {
                continue;
            };
            let Some(x) = self.segment_root(p, q, constraint(gp), constraint(gq), constraint)
            else {
                continue;
            };
            let Some(g) = self.loop_gain(x) else { continue };
            let value = objective(g);
            consider(value, x, g, &mut best);
            if value.is_finite() {
                refined.push((value, x));
            }
        }
        refined.sort_by(|a, b| a.0.total_cmp(&b.0));
        // Neighbouring crossings of one curve lead to the same minimum:
        // refine a crossing only if it is not within the search span of a
        // start or result already refined.
        let mut visited: Vec<Point> = Vec::new();
        let near = |x: &Point, y: &Point, step: &[f64; 2]| {
            (x[0] - y[0]).abs() <= 2.0 * step[0] && (x[1] - y[1]).abs() <= 2.0 * step[1]
        };
        let mut refinements = 0;
        for &(_, x0) in &refined {
            if refinements == MARGIN_CANDIDATES {
                break;
            }
            if visited.iter().any(|v| near(v, &x0, &self.step)) {
                continue;
            }
            refinements += 1;
            visited.push(x0);
            let r = self.minimise_along_curve(x0, constraint, objective);
            if let Some((_, x, _)) = r {
                visited.push(x);
            }
            if let Some((value, x, g)) = r {
                consider(value, x, g, &mut best);
            }
        }
        best.map(|b| (b.1, b.2))
    }

    /// The point of the curve `constraint(L·N) = 0` nearest `x` along the coordinate the
    /// constraint varies fastest with, and `L·N` there: where a minimiser found on an
    /// approximate L moves to on this (exact) L. An interior minimum's value is stationary
    /// along the curve, so the projection's error in the margin is second order.
    fn project_on_curve(&mut self, x: Point, constraint: fn(c64) -> f64) -> Option<(Point, c64)> {
        let grad = self.constraint_gradient(x, constraint)?;
        // As in `minimise_along_curve`: solve along the coordinate of the larger gradient.
        let solve = if grad[0].abs() >= grad[1].abs() { 0 } else { 1 };
        let p = self.solve_on_line(x, solve, grad[solve], constraint)?;
        let g = self.loop_gain(p)?;
        self.in_region(p, 0.0).then_some((p, g))
    }

    /// Point of the curve `constraint(L·N) = 0` on the line through `guess`
    /// along coordinate `axis`, within ±2 cells: `guess` itself if it already
    /// satisfies the constraint (free when the curve is parallel to the other
    /// axis), else by secant steps, else the root of the nearest bracket.
    fn solve_on_line(
        &mut self,
        guess: Point,
        axis: usize,
        slope: f64,
        constraint: fn(c64) -> f64,
    ) -> Option<Point> {
        let c0 = constraint(self.loop_gain(guess)?);
        if !c0.is_finite() {
            return None;
        }
        if c0.abs() <= CURVE_TOL {
            return Some(guess);
        }
        let step = self.step[axis];
        let at = |r: f64| {
            let mut x = guess;
            x[axis] += r * step;
            x
        };
        // Secant from the guess, first step from the known slope (constraint
        // change per cell): successive curve points are close, so this
        // usually converges in two or three evaluations.
        if slope.is_finite() && slope != 0.0 {
            let (mut r0, mut f0) = (0.0f64, c0);
            let mut r1 = (-c0 / slope).clamp(-0.5, 0.5);
            for _ in 0..8 {
                let Some(g1) = self.loop_gain(at(r1)) else {
                    break;
                };
                let f1 = constraint(g1);
                if !f1.is_finite() {
                    break;
                }
                if f1.abs() <= CURVE_TOL {
                    return Some(at(r1));
                }
                if f1 == f0 {
                    break;
                }
                let r2 = r1 - f1 * (r1 - r0) / (f1 - f0);
                if !(r2.is_finite() && r2.abs() <= 2.0) {
                    break;
                }
                (r0, f0) = (r1, f1);
                r1 = r2;
            }
        }
        let mut inner = 0.0;
        for reach in [0.25, 0.5, 1.0, 2.0] {
            for side in [-1.0, 1.0] {
                let p = at(side * inner);
                let q = at(side * reach);
                let (Some(gp), Some(gq)) = (self.loop_gain(p), self.loop_gain(q)) else {
                    continue;
                };
                let (cp, cq) = (constraint(gp), constraint(gq));
                if cp.is_finite() && cq.is_finite() && cp * cq <= 0.0 {
                    return self.segment_root(p, q, cp, cq, constraint);
                }
            }
            inner = reach;
        }
        None
    }

    /// Gradient of the constraint at `x` in grid-cell units.
    fn constraint_gradient(&mut self, x: Point, constraint: fn(c64) -> f64) -> Option<[f64; 2]> {
        let h = 1e-4;
        let mut grad = [0.0; 2];
        for (k, gk) in grad.iter_mut().enumerate() {
            let mut plus = x;
            let mut minus = x;
            plus[k] += h * self.step[k];
            minus[k] -= h * self.step[k];
            *gk = (constraint(self.loop_gain(plus)?) - constraint(self.loop_gain(minus)?))
                / (2.0 * h);
        }
        (grad[0].is_finite() && grad[1].is_finite() && grad != [0.0, 0.0]).then_some(grad)
    }

    /// Minimises the objective along the curve through `x0`. The curve is
    /// parametrised by the coordinate it is least parallel to, so that each
    /// point is a simple root along the other: by `ln ω` (each point then
    /// costs one evaluation of `L`, the expensive part) when the constraint
    /// varies faster with `ln a`, else by `ln a`, solving for `ln ω` from the
    /// previous point (for an ω-independent DF the phase-crossing curve is
    /// `ω = const` and every point after the first reuses the cached `L`).
    /// Minima of the margins often sit where the curve turns (a DF maximum),
    /// so if the preferred parametrisation at the minimiser differs from the
    /// one used, the search is repeated there with the other.
    fn minimise_along_curve(
        &mut self,
        x0: Point,
        constraint: fn(c64) -> f64,
        objective: fn(c64) -> f64,
    ) -> Option<(f64, Point, c64)> {
        let preferred = |grad: [f64; 2]| if grad[0].abs() >= grad[1].abs() { 1 } else { 0 };
        let grad0 = self.constraint_gradient(x0, constraint)?;
        let param = preferred(grad0);
        let first = self.minimise_on_parametrised_curve(x0, param, grad0, constraint, objective);
        let (value, x1, g1) = first?;
        let Some(grad1) = self.constraint_gradient(x1, constraint) else {
            return first;
        };
        if preferred(grad1) == param {
            return first;
        }
        match self.minimise_on_parametrised_curve(x1, 1 - param, grad1, constraint, objective) {
            Some(second) if second.0 < value => Some(second),
            _ => Some((value, x1, g1)),
        }
    }

    /// Minimisation by Brent's method (±2 cells of coordinate `param` around
    /// `x0`) of the objective at the curve points found along the other
    /// coordinate; returns the best point evaluated.
    fn minimise_on_parametrised_curve(
        &mut self,
        x0: Point,
        param: usize,
        grad: [f64; 2],
        constraint: fn(c64) -> f64,
        objective: fn(c64) -> f64,
    ) -> Option<(f64, Point, c64)> {
        let solve = 1 - param;
        let slope = grad[solve];
        let mut last = x0;
        let mut eval = |s: f64, this: &mut Self| -> (f64, Option<(Point, c64)>) {
            let mut guess = last;
            guess[param] = x0[param] + s * this.step[param];
            let Some(x) = this.solve_on_line(guess, solve, slope, constraint) else {
                return (f64::INFINITY, None);
            };
            if !this.in_region(x, 0.0) {
                return (f64::INFINITY, None);
            }
            match this.loop_gain(x) {
                Some(g) => {
                    last = x;
                    (objective(g), Some((x, g)))
                }
                None => (f64::INFINITY, None),
            }
        };
        let mut best: Option<(f64, Point, c64)> = None;
        brent_minimise(-2.0, 2.0, BRENT_TOL, |s| {
            let (value, found) = eval(s, self);
            if let Some((x, g)) = found {
                if best.is_none_or(|b| value < b.0) {
                    best = Some((value, x, g));
                }
            }
            value
        });
        best
    }
}

/// Brent's minimiser: absolute tolerance on the abscissa (grid cells). The
/// objective along a margin curve is smooth, so locating an interior minimum
/// to 1e-6 cell gets the value to ~1e-12 relative; a minimum at the end of
/// the curve (region boundary, turning point) is found where the curve ends.
const BRENT_TOL: f64 = 1e-6;

/// Minimises `f` on `[lo, hi]` by Brent's method (golden section with
/// parabolic steps, R. P. Brent, *Algorithms for Minimization without
/// Derivatives*, 1973, ch. 5), starting from the midpoint. Infinite values
/// (points off the curve or outside the region) only ever take golden
/// steps. Returns the abscissa of the smallest value seen.
fn brent_minimise<F: FnMut(f64) -> f64>(lo: f64, hi: f64, tol: f64, mut f: F) -> f64 {
    const GOLD: f64 = 0.381_966_011_250_105;
    let (mut a, mut b) = (lo, hi);
    let mut x = 0.5 * (a + b);
    let (mut w, mut v) = (x, x);
    let mut fx = f(x);
    let (mut fw, mut fv) = (fx, fx);
    let (mut d, mut e) = (0.0f64, 0.0f64);
    for _ in 0..200 {
        let xm = 0.5 * (a + b);
        let tol1 = tol;
        let tol2 = 2.0 * tol1;
        if (x - xm).abs() <= tol2 - 0.5 * (b - a) {
            break;
        }
        let golden = |x: f64| if x >= xm { a - x } else { b - x };
        let mut parabolic = false;
        if e.abs() > tol1 && fx.is_finite() && fw.is_finite() && fv.is_finite() {
            let r = (x - w) * (fx - fv);
            let mut q = (x - v) * (fx - fw);
            let mut p = (x - v) * q - (x - w) * r;
            q = 2.0 * (q - r);
            if q > 0.0 {
                p = -p;
            }
            q = q.abs();
            let e_prev = e;
            if p.abs() < (0.5 * q * e_prev).abs() && p > q * (a - x) && p < q * (b - x) {
                e = d;
                d = p / q;
                let u = x + d;
                if u - a < tol2 || b - u < tol2 {
                    d = tol1.copysign(xm - x);
                }
                parabolic = true;
            }
        }
        if !parabolic {
            e = golden(x);
            d = GOLD * e;
        }
        let u = if d.abs() >= tol1 {
            x + d
        } else {
            x + tol1.copysign(d)
        };
        let fu = f(u);
        if fu <= fx {
            if u >= x {
                a = x;
            } else {
                b = x;
            }
            (v, fv) = (w, fw);
            (w, fw) = (x, fx);
            (x, fx) = (u, fu);
        } else {
            if u < x {
                a = u;
            } else {
                b = u;
            }
            if fu <= fw || w == x {
                (v, fv) = (w, fw);
                (w, fw) = (u, fu);
            } else if fu <= fv || v == x || v == w {
                (v, fv) = (u, fu);
            }
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::super::nonlinearity::{DeadZoneRelay, HysteresisRelay, Relay};
    use super::super::static_df::describing_function;
    use super::super::table::{log_spaced, DfTable};
    use super::*;

    /// K/(s(s+1)(s+10)) at s = jω.
    fn type1(k: f64) -> impl FnMut(f64) -> c64 {
        move |w| {
            let s = c64::new(0.0, w);
            c64::new(k, 0.0) / (s * (s + 1.0) * (s + 10.0))
        }
    }

    fn opts() -> LimitCycleOptions {
        LimitCycleOptions::new((1e-3, 10.0), (0.1, 100.0))
    }

    #[test]
    fn relay_with_type1_plant_has_one_stable_cycle_at_phase_crossover() {
        let relay = Relay::new(1.0).unwrap();
        let k = 10.0;
        let r =
            find_limit_cycles(type1(k), |a, _| describing_function(&relay, a), &opts()).unwrap();
        assert!(r.predicted);
        assert_eq!(r.cycles.len(), 1, "{:?}", r.cycles);
        let c = r.cycles[0];
        // |L(j√10)| = K/110, a = 4M|L|/π.
        let w0 = 10f64.sqrt();
        let a0 = 4.0 * k / (110.0 * PI);
        assert!((c.freq_rad_s / w0 - 1.0).abs() < 1e-9, "{c:?}");
        assert!((c.amplitude / a0 - 1.0).abs() < 1e-9, "{c:?}");
        assert!(c.stable_cycle);
        assert_eq!(r.df_gain_margin_db, None);
    }

    #[test]
    fn precomputed_scan_gives_the_same_result() {
        // A frequency-dependent tabulated DF, one case with cycles and one without.
        let nl = DeadZoneRelay::new(1.0, 0.1).unwrap();
        let amps = log_spaced(1e-3, 10.0, 40).unwrap();
        let freqs = log_spaced(0.1, 100.0, 9).unwrap();
        let table = DfTable::tabulate(amps, freqs, |a, w| {
            Ok(describing_function(&nl, a) * c64::new(1.0, -0.05 * w.ln()))
        })
        .unwrap();
        for k in [10.0, 40.0] {
            let o = opts();
            let (a, w) = scan_nodes(&o).unwrap();
            let scan = ScanDf::new(table.interpolate_grid(&a, &w), &o).unwrap();
            let direct = find_limit_cycles(type1(k), |a, w| table.interpolate(a, w), &o).unwrap();
            let scanned =
                find_limit_cycles_with_scan(type1(k), |a, w| table.interpolate(a, w), &scan, &o)
                    .unwrap();
            assert_eq!(direct, scanned, "K = {k}");
        }
        let o = opts();
        assert!(ScanDf::new(Vec::new(), &o).is_err());
        let mut other = opts();
        other.freq_points += 1;
        let (a, w) = scan_nodes(&other).unwrap();
        let scan = ScanDf::new(table.interpolate_grid(&a, &w), &other).unwrap();
        assert!(
            find_limit_cycles_with_scan(type1(1.0), |_, _| c64::new(1.0, 0.0), &scan, &o).is_err()
        );
    }

    /// The bounded scan visits only blocks that may hold a start or a margin-curve crossing;
    /// visiting every node must give exactly the same result. Loops with and without cycles,
    /// real and complex DFs, a dead zone (N = 0 rows), delays that wind L round the origin,
    /// and L so large or small that the products leave the unit circle everywhere.
    /// A dead-zone relay's N tabulated over 60 amplitudes and 12 frequencies, with a phase
    /// lag of `lag`·ln(1 + ω).
    fn dead_zone_table(lag: f64) -> DfTable {
        let dz = DeadZoneRelay::new(1.0, 0.1).unwrap();
        let amps = log_spaced(1e-3, 10.0, 60).unwrap();
        let freqs = log_spaced(0.1, 100.0, 12).unwrap();
        DfTable::tabulate(amps, freqs, |a, w| {
            Ok(describing_function(&dz, a) * c64::from_polar(1.0, -lag * (1.0 + w).ln()))
        })
        .unwrap()
    }

    #[test]
    fn bounded_scan_equals_a_visit_of_every_node() {
        let (real, lagging) = (dead_zone_table(0.0), dead_zone_table(0.3));
        let o = opts();
        let (a, w) = scan_nodes(&o).unwrap();
        let mut searched = 0;
        for table in [&real, &lagging] {
            let scan = ScanDf::new(table.interpolate_grid(&a, &w), &o).unwrap();
            let every = scan.clone().visiting_every_node();
            for k in [1e-6, 0.05, 1.0, 4.0, 11.0, 40.0, 300.0, 1e9] {
                for delay in [0.0, 0.05, 0.7] {
                    let l = |w: f64| type1(k)(w) * c64::from_polar(1.0, -w * delay);
                    let n = |a, w| table.interpolate(a, w);
                    let bounded = find_limit_cycles_with_scan(l, n, &scan, &o).unwrap();
                    let reference = find_limit_cycles_with_scan(l, n, &every, &o).unwrap();
                    assert_eq!(bounded, reference, "K = {k}, delay {delay}");
                    searched += usize::from(bounded.predicted);
                }
            }
        }
        // Both outcomes were exercised.
        assert!(
            searched > 5 && searched < 40,
            "{searched} of 48 predicted a cycle"
        );
    }

    #[test]
    fn exact_flags_are_within_the_bounds_and_give_the_same_result() {
        // The loci scan's exact flags (what the GPU computes) flag no block the bounds leave
        // out, and the polished search with them equals the search with the bounds and a
        // visit of every node.
        let lagging = dead_zone_table(0.3);
        let o = opts();
        let (a, w) = scan_nodes(&o).unwrap();
        let scan = ScanDf::new(lagging.interpolate_grid(&a, &w), &o).unwrap();
        let every = scan.clone().visiting_every_node();
        let (mut flagged, mut bounded_flagged) = (0, 0);
        for k in [1e-6, 0.05, 1.0, 4.0, 11.0, 40.0, 300.0, 1e9] {
            for delay in [0.0, 0.05, 0.7] {
                let l = |w: f64| type1(k)(w) * c64::from_polar(1.0, -w * delay);
                let lw: Vec<c64> = scan.freqs().iter().map(|&w| l(w)).collect();
                let exact = scan.exact_flags(&lw);
                let bounds = Grid::new(&scan, lw.clone(), None).flags;
                assert!(
                    exact.iter().zip(&bounds).all(|(e, b)| e & !b == 0),
                    "K = {k}"
                );
                flagged += exact.iter().filter(|&&f| f != 0).count();
                bounded_flagged += bounds.iter().filter(|&&f| f != 0).count();
                let n = |ln_a: f64, ln_w: f64| lagging.interpolate(ln_a.exp(), ln_w.exp());
                let approx = |ln_w: f64| l(ln_w.exp());
                let with_exact =
                    find_limit_cycles_polished(l, approx, n, &scan, Some(&exact), &o).unwrap();
                let with_bounds =
                    find_limit_cycles_polished(l, approx, n, &scan, None, &o).unwrap();
                let reference = find_limit_cycles_polished(l, approx, n, &every, None, &o).unwrap();
                assert_eq!(with_exact, with_bounds, "K = {k}, delay {delay}");
                assert_eq!(with_exact, reference, "K = {k}, delay {delay}");
            }
        }
        // The exact flags are the tighter, and not empty.
        assert!(
            flagged > 0 && flagged < bounded_flagged,
            "{flagged} vs {bounded_flagged}"
        );
    }

    /// A lightly damped pole of L between two scan columns turns L·N half a circle from one
    /// column to the next at every amplitude, so both parts of 1 + L·N change sign in every
    /// cell of that column pair; without a root, 1 + L·N does not wind round any of them,
    /// and none starts Newton. The same cells with the relay's gain scaled so that a cycle
    /// sits in one of them still start it, and the cycle is found.
    #[test]
    fn a_pole_between_scan_columns_starts_no_newton() {
        let relay = Relay::new(1.0).unwrap();
        let o = LimitCycleOptions::new((1e-2, 10.0), (0.1, 10.0));
        let (_, w) = scan_nodes(&o).unwrap();
        let wp = (w[20] * w[21]).sqrt();
        // K/(s + 1) · ωp²/(s² + 2ζωp s + ωp²): |L| ≫ 1 near ωp, and the phase passes −180°
        // at a frequency above the resonance, where the relay's cycle is.
        let pole = move |k: f64| {
            move |x: f64| {
                let s = c64::new(0.0, x);
                k / (s + 1.0) * (wp * wp) / (s * s + 2.0 * 0.002 * wp * s + wp * wp)
            }
        };
        let n = |a: f64, _: f64| describing_function(&relay, a);
        let mut solver = Solver::new(pole(5.0), n, &o);
        let values: Vec<c64> = (0..o.amplitude_points)
            .flat_map(|i| (0..o.freq_points).map(move |_| i))
            .map(|i| n(solver.node(i, 0)[0].exp(), 1.0))
            .collect();
        let scan = ScanDf::new(values, &o).unwrap();
        solver.scan(&scan);
        let spanning = (0..o.amplitude_points - 1)
            .filter(|&i| {
                let f = [(i, 20), (i + 1, 20), (i, 21), (i + 1, 21)]
                    .map(|(i, j)| 1.0 + solver.at(i, j).unwrap());
                let spans = |p: fn(&c64) -> f64| {
                    f.iter().any(|z| p(z) <= 0.0) && f.iter().any(|z| p(z) >= 0.0)
                };
                spans(|z| z.re) && spans(|z| z.im)
            })
            .count();
        assert!(
            spanning > 50,
            "{spanning} cells where both parts change sign"
        );
        let starts = (0..o.amplitude_points - 1)
            .filter(|&i| solver.cell_start(i, 20).is_some())
            .count();
        assert_eq!(starts, 0);
        // The rejected cells hid no root: the relay's cycles sit where L crosses the negative
        // real axis, at a = 4|L|/π, and a dense search puts every such amplitude outside the
        // scanned range, which the whole search agrees with.
        let l = pole(5.0);
        let ws = log_spaced(0.1, 10.0, 100_001).unwrap();
        let mut crossings = 0;
        for pair in ws.windows(2) {
            let (mut lo, mut hi) = (pair[0], pair[1]);
            if l(lo).im * l(hi).im >= 0.0 || l(lo).re >= 0.0 {
                continue;
            }
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if l(lo).im * l(mid).im <= 0.0 {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            let a = 4.0 * l(lo).norm() / PI;
            assert!(!(1e-2..=10.0).contains(&a), "cycle at ω = {lo}, a = {a}");
            crossings += 1;
        }
        assert!(crossings > 0);
        assert!(!find_limit_cycles(pole(5.0), n, &o).unwrap().predicted);
    }

    #[test]
    fn first_order_plant_never_cycles_and_has_infinite_gain_margin() {
        let relay = Relay::new(1.0).unwrap();
        let l = |w: f64| c64::new(1.0, 0.0) / (c64::new(0.0, w) + 1.0);
        let r = find_limit_cycles(
            l,
            |a, _| describing_function(&relay, a),
            &LimitCycleOptions::new((1e-4, 10.0), (0.1, 100.0)),
        )
        .unwrap();
        assert!(!r.predicted && r.cycles.is_empty());
        let gm = r.df_gain_margin_db.unwrap();
        assert!(gm > 0.0 && gm.is_infinite());
        // |L·N| = 1 for a = 4|L|/π, inside the amplitude range for all ω;
        // the phase 180° − atan ω is smallest at ω_max.
        let pm = r.df_phase_margin_deg.unwrap();
        let want = 180.0 - 100f64.atan().to_degrees();
        assert!((pm - want).abs() < 1e-6, "{pm} vs {want}");
    }

    /// Analytic amplitudes where (4M/πa)√(1−(δ/a)²) = 1/|L₁₈₀|.
    fn dead_zone_amplitudes(m: f64, delta: f64, crossing: f64) -> (f64, f64) {
        let c = PI * delta / (4.0 * m * crossing);
        let disc = (1.0 - 4.0 * c * c).sqrt();
        let x_big = ((1.0 + disc) / 2.0).sqrt();
        let x_small = ((1.0 - disc) / 2.0).sqrt();
        (delta / x_big, delta / x_small)
    }

    #[test]
    fn dead_zone_relay_below_threshold_reports_exact_gain_margin() {
        let nl = DeadZoneRelay::new(1.0, 0.1).unwrap();
        let k = 10.0;
        let r = find_limit_cycles(type1(k), |a, _| describing_function(&nl, a), &opts()).unwrap();
        assert!(!r.predicted);
        // Crossing |L| = K/110 versus 1/N_max = πδ/(2M).
        let want = 20.0 * ((PI * 0.1 / 2.0) / (k / 110.0)).log10();
        let gm = r.df_gain_margin_db.unwrap();
        assert!((gm - want).abs() < 1e-7, "{gm} vs {want}");
        assert!(r.df_phase_margin_deg.unwrap().is_finite());
    }

    #[test]
    fn dead_zone_relay_above_threshold_has_unstable_and_stable_cycles() {
        let nl = DeadZoneRelay::new(1.0, 0.1).unwrap();
        let k = 40.0;
        let r = find_limit_cycles(type1(k), |a, _| describing_function(&nl, a), &opts()).unwrap();
        assert!(r.predicted);
        assert_eq!(r.cycles.len(), 2, "{:?}", r.cycles);
        let (a_small, a_big) = dead_zone_amplitudes(1.0, 0.1, k / 110.0);
        let (lo, hi) = (r.cycles[0], r.cycles[1]);
        assert!(
            (lo.amplitude / a_small - 1.0).abs() < 1e-9,
            "{lo:?} vs {a_small}"
        );
        assert!(
            (hi.amplitude / a_big - 1.0).abs() < 1e-9,
            "{hi:?} vs {a_big}"
        );
        for c in [lo, hi] {
            assert!((c.freq_rad_s / 10f64.sqrt() - 1.0).abs() < 1e-9);
        }
        assert!(!lo.stable_cycle, "small cycle must be unstable");
        assert!(hi.stable_cycle, "large cycle must be stable");
    }

    #[test]
    fn hysteresis_relay_cycle_matches_independent_harmonic_balance() {
        // −1/N = −(π/4M)(√(a²−h²) + j·h): the cycle sits where
        // Im L(jω) = −πh/(4M), with a = √(h² + (4M·Re L/π)²).
        let (m, h, k) = (1.0, 0.05, 10.0);
        let nl = HysteresisRelay::new(m, h).unwrap();
        let mut l = type1(k);
        let target = -PI * h / (4.0 * m);
        let (mut lo, mut hi) = (0.5, 10f64.sqrt());
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            // Im L rises through the target on (0.5, √10).
            if l(mid).im < target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let w0 = 0.5 * (lo + hi);
        let a0 = (h * h + (4.0 * m * l(w0).re / PI).powi(2)).sqrt();
        let r = find_limit_cycles(type1(k), |a, _| describing_function(&nl, a), &opts()).unwrap();
        assert_eq!(r.cycles.len(), 1, "{:?}", r.cycles);
        let c = r.cycles[0];
        assert!((c.freq_rad_s / w0 - 1.0).abs() < 1e-9, "{c:?} vs {w0}");
        assert!((c.amplitude / a0 - 1.0).abs() < 1e-9, "{c:?} vs {a0}");
        assert!(c.stable_cycle);
    }

    #[test]
    fn frequency_dependent_df_relay_with_delay() {
        // N(a, ω) = (4M/πa)·e^{−jωτ}: balance where arg L(jω) − ωτ = −π.
        let tau = 0.05;
        let k = 10.0;
        let df = |a: f64, w: f64| c64::from_polar(4.0 / (PI * a), -w * tau);
        let mut l = type1(k);
        // arg L goes from −90° to −270°; find the crossing by bisection on
        // the unwrapped phase −π/2 − atan ω − atan(ω/10) − ωτ + π.
        let unwrapped = |w: f64| -PI / 2.0 - w.atan() - (w / 10.0).atan() - w * tau + PI;
        let (mut lo, mut hi) = (0.1, 10f64.sqrt());
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if unwrapped(mid) > 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let w0 = 0.5 * (lo + hi);
        let a0 = 4.0 * l(w0).norm() / PI;
        let r = find_limit_cycles(type1(k), df, &opts()).unwrap();
        assert_eq!(r.cycles.len(), 1, "{:?}", r.cycles);
        assert!((r.cycles[0].freq_rad_s / w0 - 1.0).abs() < 1e-9);
        assert!((r.cycles[0].amplitude / a0 - 1.0).abs() < 1e-9);
        assert!(r.cycles[0].stable_cycle);
    }

    #[test]
    fn tabulated_df_gives_cycle_within_interpolation_error() {
        let relay = Relay::new(1.0).unwrap();
        let table = DfTable::from_static(
            &relay,
            log_spaced(1e-3, 10.0, 161).unwrap(),
            &Default::default(),
        )
        .unwrap();
        let r = find_limit_cycles(type1(10.0), |a, w| table.interpolate(a, w), &opts()).unwrap();
        assert_eq!(r.cycles.len(), 1);
        let a0 = 40.0 / (110.0 * PI);
        // Table error ≤ h²/8 ≈ 4e-4 in N, hence in a.
        assert!((r.cycles[0].amplitude / a0 - 1.0).abs() < 5e-4);
        assert!((r.cycles[0].freq_rad_s / 10f64.sqrt() - 1.0).abs() < 1e-9);
    }

    /// The prepared bound tests of the margin-curve ranking are sound (a node said to exceed
    /// the bound does) and tight (a node exceeding it by 1e-6 is said to), over gains from
    /// 1e-200 to 1e200 at every angle and bounds from 0 to past where the tests switch off.
    #[test]
    fn objective_bound_tests_are_sound_and_tight() {
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        let mut uniform = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut tested = [0usize; 2];
        for n in 0..200_000 {
            // Bounds near the objectives that matter (0–3), and a few past the switch-offs.
            let bound = if uniform() < 0.9 {
                3.5 * uniform()
            } else {
                500.0 * uniform()
            };
            let b = ObjectiveBound::new(bound);
            // Gains anywhere, or (half of them) with one objective within 1e-3 of the bound.
            let near = bound + 2e-3 * (uniform() - 0.5);
            let side = if uniform() < 0.5 { -1.0 } else { 1.0 };
            let g = match n % 4 {
                0 | 1 => c64::from_polar(
                    10f64.powf(400.0 * uniform() - 200.0),
                    2.0 * PI * uniform() - PI,
                ),
                2 => -c64::from_polar((side * near).exp(), 0.5 * PI * (uniform() - 0.5)),
                _ => -c64::from_polar(10f64.powf(4.0 * uniform() - 2.0), side * near),
            };
            for (k, (objective, exceeds)) in [
                (
                    gain_objective as fn(c64) -> f64,
                    gain_objective_exceeds as fn(c64, &ObjectiveBound) -> bool,
                ),
                (phase_objective, phase_objective_exceeds),
            ]
            .into_iter()
            .enumerate()
            {
                let value = objective(g).min(1e300);
                let said = exceeds(g, &b);
                assert!(!said || value > bound, "{k}: g = {g}, bound {bound}");
                let usable = if k == 0 {
                    b.lo2 > 0.0 && b.hi2 < f64::INFINITY
                } else {
                    b.value < PI
                };
                if usable && value > bound + 1e-6 * (1.0 + bound) {
                    assert!(said, "{k}: g = {g} ({value}) not said to exceed {bound}");
                    tested[k] += 1;
                }
            }
        }
        assert!(tested.iter().all(|&t| t > 10_000), "{tested:?}");
    }

    #[test]
    fn phase_wrap_matches_linear_margin_convention() {
        assert_eq!(wrap_pi(PI), PI);
        assert_eq!(wrap_pi(-PI), PI);
        assert!((wrap_pi(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-15);
        assert!((wrap_pi(-0.25) + 0.25).abs() < 1e-15);
    }

    #[test]
    fn brent_finds_smooth_and_boundary_minima() {
        let mut calls = 0;
        let x = brent_minimise(-2.0, 2.0, 1e-7, |s| {
            calls += 1;
            (s - 0.3).powi(2) + 1.0
        });
        // A quadratic minimum is located to ~√ε relative to the value.
        assert!((x - 0.3).abs() < 1e-7 && calls < 15, "{x} in {calls}");
        // Infeasible beyond 0.7 (as past a turning point of a curve).
        let x = brent_minimise(
            -2.0,
            2.0,
            1e-7,
            |s| if s > 0.7 { f64::INFINITY } else { -s },
        );
        assert!((x - 0.7).abs() < 1e-6, "{x}");
    }

    #[test]
    fn rejects_bad_ranges() {
        let bad = LimitCycleOptions::new((1.0, 0.5), (0.1, 10.0));
        assert!(find_limit_cycles(type1(1.0), |_, _| c64::new(1.0, 0.0), &bad).is_err());
    }
}
