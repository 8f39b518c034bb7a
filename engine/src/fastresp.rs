//! Fast frequency responses G(jω) = C (jωI − A)⁻¹ B + D (with per-output delays) of large,
//! structured state-space systems, evaluated at many frequencies.
//!
//! A flight-control plant's A is block triangular in disguise: the rigid body and actuators
//! form one strongly coupled group, every flexible mode is a 2×2 block driven by that group
//! and feeding only sensor states and outputs, sensor filters are 1×1 blocks, and so on.
//! [`BlockResponse::new`] *detects* that structure (it assumes no state layout) and
//! precomputes everything that does not depend on ω; [`BlockResponse::eval_into`] then costs
//! about 10 µs per frequency for a 136-state, 7-input, 8-output plant (AVX2; about 19 µs on
//! the baseline x86-64 path) instead of the ~0.7 ms of a dense complex LU.
//!
//! # Method
//!
//! 1. **Orientation.** The solve propagates min(m, p) right-hand-side columns: (jωI − A)X = B
//!    when m ≤ p, otherwise the transposed problem Gᵀ = Bᵀ(jωI − Aᵀ)⁻¹Cᵀ + Dᵀ. Below, "B" and
//!    "C" mean the propagated and the collected side of whichever orientation was chosen.
//! 2. **Pruning.** A state that no input reaches has X = 0 at every frequency, and a state
//!    that reaches no output does not contribute to G; both are dropped (structurally, by
//!    exact zeros of A, B and C). Their poles are then absent from the result, as they are
//!    from the transfer function itself.
//! 3. **Block triangular form.** The influence graph (edge j → i iff A[i,j] ≠ 0) is split into
//!    strongly connected components by an iterative Tarjan search; a topological order of the
//!    condensation makes A block lower triangular, so X is found by block forward
//!    substitution X_k = (jωI − A_kk)⁻¹ (B_k + Σ_{j<k} A_kj X_j).
//! 4. **Diagonal blocks.** 1×1 and 2×2 blocks use the closed-form inverse (adjugate over
//!    determinant, valid for any 2×2 matrix, defective or not; the constant part of the
//!    determinant is computed with Kahan's compensated formula, because a lightly damped mode
//!    in a general basis has a11·a22 ≫ det and the cancellation would otherwise dominate the
//!    error near resonance, where Re det(jωI − A) = det − ω² cancels again). Blocks of size ≥ 3
//!    are reduced once to upper Hessenberg form H = T⁻¹ A_kk T with T = D·Q (D a power-of-two
//!    balancing diagonal, exact in floating point; Q a product of Householder reflections), so
//!    each frequency needs only an O(k²) Hessenberg elimination with adjacent-row partial
//!    pivoting plus an O(k²·m) back substitution.
//!
//!    *Why not an eigendecomposition A_kk = VΛV⁻¹?* It would make a block's solve O(k·m), but
//!    its error grows like cond(V)·ε, which is unbounded for the defective blocks such plants
//!    contain (rigid-body integrators in series, repeated actuator poles); a cond(V) < 1e6
//!    gate would already give up ~6 digits of the 1e-12 target, and it turns every real
//!    coupling into a complex one (twice the work where the couplings dominate). The
//!    Hessenberg route is backward stable for every block (orthogonal similarity plus
//!    Gaussian elimination whose growth factor is at most k), and for the ~30-state rigid
//!    body/actuator block it costs about as much as the couplings it feeds.
//! 5. **Couplings.** A_kj (and the C rows) are stored as one sparse (buffer row, value) list
//!    per destination row. For a Hessenberg block, values are kept in Hessenberg coordinates
//!    Y = T⁻¹X, and the transformation is either folded into the couplings (T⁻¹A_kj and
//!    A_jk·T, densified) or applied explicitly per frequency (a dense k×k product), whichever
//!    a per-block operation count says is cheaper, separately for the incoming and the
//!    outgoing side.
//! 6. **Delays.** Row i of G is multiplied by e^{−jωτᵢ}.
//!
//! Complex right-hand-side rows are stored split (real parts, then imaginary parts, each
//! padded to a multiple of four) so that the inner loops vectorize; the row loops are
//! specialised for the common widths (accumulators in registers) and, on x86-64 CPUs with
//! AVX2, run in a copy compiled for 256-bit vectors. That copy performs the same operations in
//! the same order (no fused multiply-adds), so results are bitwise identical on every CPU.
//!
//! Accuracy: against a refined reference, errors stay at a few 1e-14 relative, including
//! within 1e-4 of ζ = 0.005 resonances and near integrator chains at low ω — where a plain
//! dense LU of jωI − A loses up to 1e-5 (see the tests).
//!
//! Evaluation never panics: if ω coincides with an eigenvalue of a retained block, the
//! affected entries come out infinite or NaN.

use faer::{c64, Mat, MatRef};

/// Padding granule of the propagated columns (a SIMD-friendly group of f64 lanes).
const LANE: usize = 4;

/// A diagonal block's solver.
#[derive(Debug, Clone)]
enum Kind {
    /// 1×1: x = r / (jω − a).
    One { a: f64 },
    /// 2×2: closed-form inverse. `det_a` = a11·a22 − a12·a21, `tr` = a11 + a22.
    Two {
        a11: f64,
        a12: f64,
        a21: f64,
        a22: f64,
        det_a: f64,
        tr: f64,
    },
    /// k ≥ 3: H = T⁻¹ A_kk T upper Hessenberg (row-major k×k); `t` and `tinv` are T and T⁻¹.
    Hess {
        h: Vec<f64>,
        t: Vec<f64>,
        tinv: Vec<f64>,
    },
}

#[derive(Debug, Clone)]
struct Block {
    /// Size of the block.
    k: usize,
    /// Original state indices (of the solved orientation), in local order.
    states: Vec<usize>,
    /// First buffer row holding the block's solution in its solve coordinates (Y = T⁻¹X for a
    /// Hessenberg block, X itself otherwise).
    y: usize,
    /// First buffer row of an explicit copy X = T·Y (Hessenberg blocks whose consumers read
    /// original coordinates).
    x: Option<usize>,
    /// Index of the block's first row in the coupling CSR.
    row0: usize,
    /// Right-hand-side B part, k×w row-major real, in the coordinates the right-hand side is
    /// accumulated in. Empty when the block has no direct input.
    rhs_b: Vec<f64>,
    /// The right-hand side is accumulated in original coordinates and mapped through T⁻¹ per
    /// frequency (instead of folding T⁻¹ into the couplings).
    in_explicit: bool,
    kind: Kind,
}

/// Sparse rows: row r has entries `idx[ptr[r]..ptr[r+1]]` (buffer rows) with `val`.
#[derive(Debug, Clone, Default)]
struct Csr {
    ptr: Vec<usize>,
    idx: Vec<u32>,
    val: Vec<f64>,
}

impl Csr {
    fn new() -> Csr {
        Csr {
            ptr: vec![0],
            idx: Vec::new(),
            val: Vec::new(),
        }
    }
    /// Appends one row from a dense accumulator, keeping its nonzero entries.
    fn push_dense_row(&mut self, row: &[f64]) {
        for (j, &v) in row.iter().enumerate() {
            if v != 0.0 {
                self.idx.push(j as u32);
                self.val.push(v);
            }
        }
        self.ptr.push(self.idx.len());
    }
    fn row(&self, r: usize) -> (&[u32], &[f64]) {
        let (s, e) = (self.ptr[r], self.ptr[r + 1]);
        (&self.idx[s..e], &self.val[s..e])
    }
}

/// Precomputed, per system (once per analysed case), reused for many frequencies.
///
/// Immutable after construction (and so shareable across threads); per-thread working
/// memory lives in a [`ResponseScratch`].
#[derive(Debug, Clone)]
pub struct BlockResponse {
    /// Outputs and inputs of G.
    p: usize,
    m: usize,
    /// Solving the transposed problem (p < m).
    dual: bool,
    /// Propagated columns, padded width, collected rows.
    w: usize,
    wp: usize,
    q: usize,
    /// Number of original states, and how many were pruned.
    n: usize,
    n_pruned: usize,
    /// Rows of the solution buffer.
    buf_rows: usize,
    blocks: Vec<Block>,
    /// Coupling rows of all blocks, in block order (block b's rows start at `row0`).
    cpl: Csr,
    /// Collected rows (q) over buffer rows.
    out: Csr,
    /// Feedthrough in the solved orientation, q×w row-major.
    d_core: Vec<f64>,
    delays: Vec<f64>,
    max_k: usize,
}

/// Working memory for [`BlockResponse::eval_into`]; any scratch works with any
/// `BlockResponse` (it grows as needed), but reusing one avoids allocation.
#[derive(Debug, Clone, Default)]
pub struct ResponseScratch {
    buf: Vec<f64>,
    tmp: Vec<f64>,
    mre: Vec<f64>,
    mim: Vec<f64>,
    g: Vec<f64>,
    rot: Vec<c64>,
}

impl BlockResponse {
    /// Analyses the structure of the system and precomputes the per-frequency solvers.
    ///
    /// `a`: n×n, `b`: n×m, `c`: p×n (already the selected rows), `d`: p×m, `delays`: the p
    /// output delays in seconds.
    ///
    /// # Panics
    /// If the dimensions are inconsistent.
    pub fn new(
        a: MatRef<'_, f64>,
        b: MatRef<'_, f64>,
        c: MatRef<'_, f64>,
        d: MatRef<'_, f64>,
        delays: &[f64],
    ) -> BlockResponse {
        let n = a.nrows();
        let m = b.ncols();
        let p = c.nrows();
        assert_eq!(a.ncols(), n, "BlockResponse: A must be square");
        assert_eq!(b.nrows(), n, "BlockResponse: B must have as many rows as A");
        assert_eq!(
            c.ncols(),
            n,
            "BlockResponse: C must have as many columns as A"
        );
        assert!(
            d.nrows() == p && d.ncols() == m,
            "BlockResponse: D must be {p}×{m}"
        );
        assert_eq!(delays.len(), p, "BlockResponse: one delay per output");

        // The solved orientation: propagate w = min(m, p) columns, collect q rows.
        let dual = p < m;
        let (w, q) = if dual { (p, m) } else { (m, p) };
        let wp = w.div_ceil(LANE) * LANE;
        let ac: Vec<f64> = (0..n * n)
            .map(|e| {
                let (i, j) = (e / n, e % n);
                if dual {
                    a[(j, i)]
                } else {
                    a[(i, j)]
                }
            })
            .collect();
        let bc: Vec<f64> = (0..n * w)
            .map(|e| {
                let (i, k) = (e / w, e % w);
                if dual {
                    c[(k, i)]
                } else {
                    b[(i, k)]
                }
            })
            .collect();
        let cc: Vec<f64> = (0..q * n)
            .map(|e| {
                let (o, i) = (e / n, e % n);
                if dual {
                    b[(i, o)]
                } else {
                    c[(o, i)]
                }
            })
            .collect();
        let d_core: Vec<f64> = (0..q * w)
            .map(|e| {
                let (o, k) = (e / w, e % w);
                if dual {
                    d[(k, o)]
                } else {
                    d[(o, k)]
                }
            })
            .collect();

        // Influence graph without self loops. NaN entries count as edges.
        let mut succ: Vec<Vec<usize>> = vec![Vec::new(); n];
        let mut pred: Vec<Vec<usize>> = vec![Vec::new(); n];
        for i in 0..n {
            for j in 0..n {
                if i != j && ac[i * n + j] != 0.0 {
                    succ[j].push(i);
                    pred[i].push(j);
                }
            }
        }

        // Pruning: reachable from an input and reaching an output.
        let driven: Vec<bool> = (0..n)
            .map(|i| bc[i * w..(i + 1) * w].iter().any(|&v| v != 0.0))
            .collect();
        let observed: Vec<bool> = (0..n)
            .map(|i| (0..q).any(|o| cc[o * n + i] != 0.0))
            .collect();
        let from_in = reach(&driven, &succ);
        let to_out = reach(&observed, &pred);
        let kept: Vec<bool> = (0..n).map(|i| from_in[i] && to_out[i]).collect();
        let n_pruned = kept.iter().filter(|&&k| !k).count();

        // Strongly connected components, sources first.
        let comps = tarjan_topological(&kept, &succ);
        let mut blk_of = vec![usize::MAX; n];
        let mut loc_of = vec![usize::MAX; n];
        for (bi, comp) in comps.iter().enumerate() {
            for (li, &s) in comp.iter().enumerate() {
                blk_of[s] = bi;
                loc_of[s] = li;
            }
        }

        // First pass: block solvers, transformation choices and buffer layout.
        let mut blocks: Vec<Block> = Vec::with_capacity(comps.len());
        let mut cursor = 0usize;
        let mut row0 = 0usize;
        let mut max_k = 0usize;
        let mut mark_in = vec![usize::MAX; n];
        let mut mark_rd = vec![usize::MAX; n];
        let mut mark_out = vec![usize::MAX; q];
        for (bi, comp) in comps.iter().enumerate() {
            let k = comp.len();
            max_k = max_k.max(k);
            let local = |li: usize, lj: usize| ac[comp[li] * n + comp[lj]];
            let (kind, in_explicit, out_explicit) = match k {
                1 => (Kind::One { a: local(0, 0) }, false, false),
                2 => {
                    let (a11, a12, a21, a22) = (local(0, 0), local(0, 1), local(1, 0), local(1, 1));
                    (
                        Kind::Two {
                            a11,
                            a12,
                            a21,
                            a22,
                            det_a: det2(a11, a12, a21, a22),
                            tr: a11 + a22,
                        },
                        false,
                        false,
                    )
                }
                _ => {
                    let am: Vec<f64> = (0..k * k).map(|e| local(e / k, e % k)).collect();
                    let (h, t, tinv) = hessenberg(&am, k);
                    // Operation counts per propagated column and frequency.
                    // In: folding T⁻¹ makes each feeding state a dense k-vector; the explicit
                    // product costs k² on top of the original sparse couplings.
                    let (mut feeders, mut nnz_in) = (0usize, 0usize);
                    for &r in comp {
                        for &j in &pred[r] {
                            if kept[j] && blk_of[j] != bi {
                                nnz_in += 1;
                                if mark_in[j] != bi {
                                    mark_in[j] = bi;
                                    feeders += 1;
                                }
                            }
                        }
                    }
                    let in_explicit = feeders > 0 && k * k + nnz_in < k * feeders;
                    // Out: folding T makes each reading row dense over the block; the
                    // explicit copy X = T·Y costs k² and keeps the original sparsity.
                    let (mut readers, mut nnz_out) = (0usize, 0usize);
                    for &j in comp {
                        for &r in &succ[j] {
                            if kept[r] && blk_of[r] != bi {
                                nnz_out += 1;
                                if mark_rd[r] != bi {
                                    mark_rd[r] = bi;
                                    readers += 1;
                                }
                            }
                        }
                        for o in 0..q {
                            if cc[o * n + j] != 0.0 {
                                nnz_out += 1;
                                if mark_out[o] != bi {
                                    mark_out[o] = bi;
                                    readers += 1;
                                }
                            }
                        }
                    }
                    let out_explicit = k * k + nnz_out < k * readers;
                    (Kind::Hess { h, t, tinv }, in_explicit, out_explicit)
                }
            };
            let y = cursor;
            cursor += k;
            let x = if out_explicit {
                cursor += k;
                Some(y + k)
            } else {
                None
            };
            blocks.push(Block {
                k,
                states: comp.clone(),
                y,
                x,
                row0,
                rhs_b: Vec::new(),
                in_explicit,
                kind,
            });
            row0 += k;
        }
        let buf_rows = cursor;

        // Where the original-coordinate value of kept state j lives: `acc[row] += v·coef`.
        let expand = |blocks: &[Block], j: usize, v: f64, acc: &mut [f64]| {
            let blk = &blocks[blk_of[j]];
            let l = loc_of[j];
            match (&blk.kind, blk.x) {
                (Kind::Hess { t, .. }, None) => {
                    let k = blk.k;
                    for (dst, &tv) in acc[blk.y..blk.y + k].iter_mut().zip(&t[l * k..(l + 1) * k]) {
                        *dst += v * tv;
                    }
                }
                (_, Some(x)) => acc[x + l] += v,
                (_, None) => acc[blk.y + l] += v,
            }
        };

        // Second pass: couplings and input rows, in the coordinates each block accumulates in.
        let mut cpl = Csr::new();
        for bi in 0..blocks.len() {
            let (k, yb) = (blocks[bi].k, blocks[bi].y);
            let width = yb; // every source lives before this block's rows
            let mut orig = vec![0.0; k * width];
            let mut rb = vec![0.0; k * w];
            for (li, &r) in blocks[bi].states.iter().enumerate() {
                for &j in &pred[r] {
                    if kept[j] && blk_of[j] != bi {
                        debug_assert!(blk_of[j] < bi);
                        expand(
                            &blocks,
                            j,
                            ac[r * n + j],
                            &mut orig[li * width..(li + 1) * width],
                        );
                    }
                }
                rb[li * w..(li + 1) * w].copy_from_slice(&bc[r * w..(r + 1) * w]);
            }
            let fold = match &blocks[bi].kind {
                Kind::Hess { tinv, .. } if !blocks[bi].in_explicit => Some(tinv),
                _ => None,
            };
            let (rows, rb) = match fold {
                Some(tinv) => (dense_mul(tinv, k, &orig, width), dense_mul(tinv, k, &rb, w)),
                None => (orig, rb),
            };
            for li in 0..k {
                cpl.push_dense_row(&rows[li * width..(li + 1) * width]);
            }
            if rb.iter().any(|&v| v != 0.0) {
                blocks[bi].rhs_b = rb;
            }
        }

        // Collected rows.
        let mut out = Csr::new();
        let mut acc = vec![0.0; buf_rows];
        for o in 0..q {
            acc.iter_mut().for_each(|v| *v = 0.0);
            for j in 0..n {
                let v = cc[o * n + j];
                if v != 0.0 && kept[j] {
                    expand(&blocks, j, v, &mut acc);
                }
            }
            out.push_dense_row(&acc);
        }

        BlockResponse {
            p,
            m,
            dual,
            w,
            wp,
            q,
            n,
            n_pruned,
            buf_rows,
            blocks,
            cpl,
            out,
            d_core,
            delays: delays.to_vec(),
            max_k,
        }
    }

    /// Number of outputs p (rows of G).
    pub fn nrows(&self) -> usize {
        self.p
    }

    /// Number of inputs m (columns of G).
    pub fn ncols(&self) -> usize {
        self.m
    }

    /// Sizes of the diagonal blocks actually solved, in solve order (pruned states excluded).
    pub fn block_sizes(&self) -> Vec<usize> {
        self.blocks.iter().map(|b| b.k).collect()
    }

    /// Number of states dropped as unreachable from the inputs or unable to reach the outputs.
    pub fn n_pruned(&self) -> usize {
        self.n_pruned
    }

    /// Number of states of the system.
    pub fn n_states(&self) -> usize {
        self.n
    }

    /// Working memory sized for this system.
    pub fn scratch(&self) -> ResponseScratch {
        let stride = 2 * self.wp;
        ResponseScratch {
            buf: vec![0.0; self.buf_rows * stride],
            tmp: vec![0.0; self.max_k * stride],
            mre: vec![0.0; self.max_k * self.max_k],
            mim: vec![0.0; self.max_k * self.max_k],
            g: vec![0.0; self.q * stride],
            rot: Vec::with_capacity(self.p),
        }
    }

    /// G(jω) (p×m), with the output delays applied.
    pub fn eval(&self, w: f64) -> Mat<c64> {
        let mut out = Mat::zeros(self.p, self.m);
        let mut scratch = self.scratch();
        self.eval_into(w, &mut out, &mut scratch);
        out
    }

    /// G(jω) into `out` (resized to p×m if needed), using `scratch` as working memory.
    pub fn eval_into(&self, w: f64, out: &mut Mat<c64>, scratch: &mut ResponseScratch) {
        self.eval_with(w, out, scratch, true);
    }

    /// G(jω) entry by entry, delays applied: `put(i, j, G_ij)` once for every entry, for a
    /// caller that keeps the response in its own layout (no p×m matrix in between).
    pub fn eval_each(
        &self,
        w: f64,
        scratch: &mut ResponseScratch,
        put: impl FnMut(usize, usize, c64),
    ) {
        self.eval_each_with(w, scratch, true, put);
    }

    /// [`Self::eval_into`], optionally without the wider-vector code path (identical results).
    fn eval_with(&self, w: f64, out: &mut Mat<c64>, scratch: &mut ResponseScratch, simd: bool) {
        if out.nrows() != self.p || out.ncols() != self.m {
            *out = Mat::zeros(self.p, self.m);
        }
        self.eval_each_with(w, scratch, simd, |i, j, z| out[(i, j)] = z);
    }

    fn eval_each_with(
        &self,
        w: f64,
        scratch: &mut ResponseScratch,
        simd: bool,
        mut put: impl FnMut(usize, usize, c64),
    ) {
        if self.w == 0 {
            // G has no propagated columns: its entries (if any) are zero.
            for i in 0..self.p {
                for j in 0..self.m {
                    put(i, j, c64::new(0.0, 0.0));
                }
            }
            return;
        }
        let wp = self.wp;
        let stride = 2 * wp;
        let grow = |v: &mut Vec<f64>, len: usize| {
            if v.len() < len {
                v.resize(len, 0.0);
            }
        };
        grow(&mut scratch.buf, self.buf_rows * stride);
        grow(&mut scratch.tmp, self.max_k * stride);
        grow(&mut scratch.mre, self.max_k * self.max_k);
        grow(&mut scratch.mim, self.max_k * self.max_k);
        grow(&mut scratch.g, self.q * stride);
        let ResponseScratch {
            buf,
            tmp,
            mre,
            mim,
            g,
            rot,
        } = scratch;
        let work = Work {
            buf: &mut buf[..self.buf_rows * stride],
            tmp: &mut tmp[..self.max_k * stride],
            mre: &mut mre[..self.max_k * self.max_k],
            mim: &mut mim[..self.max_k * self.max_k],
            g: &mut g[..self.q * stride],
        };
        // Row widths the propagation is specialised for (accumulators held in registers);
        // anything else takes the generic path.
        match stride {
            8 => self.propagate_dispatch::<8>(w, work, simd),
            16 => self.propagate_dispatch::<16>(w, work, simd),
            24 => self.propagate_dispatch::<24>(w, work, simd),
            32 => self.propagate_dispatch::<32>(w, work, simd),
            _ => self.propagate_dispatch::<0>(w, work, simd),
        }
        // The output delays' e^{−jωτᵢ}, per output row i.
        let delayed = self.delays.iter().any(|&t| t != 0.0);
        if delayed {
            rot.clear();
            rot.extend(self.delays.iter().map(|&tau| {
                let (s, c) = (w * tau).sin_cos();
                c64::new(c, -s)
            }));
        }
        for o in 0..self.q {
            let row = &g[o * stride..(o + 1) * stride];
            for k in 0..self.w {
                let z = c64::new(row[k], row[wp + k]);
                let (i, j) = if self.dual { (k, o) } else { (o, k) };
                put(
                    i,
                    j,
                    if delayed && self.delays[i] != 0.0 {
                        z * rot[i]
                    } else {
                        z
                    },
                );
            }
        }
    }
}

/// A [`BlockResponse`] as two flat arrays, for evaluators outside this module (the GPU
/// kernel in `disperse-kernels`, WGSL `kernels/shaders/loop_response.wgsl`): the same blocks,
/// couplings and collected rows, in the same order, so such an evaluator performs the same
/// operations as [`BlockResponse::eval_into`].
///
/// `ints` layout (offsets are into `ints` unless they say `reals`):
///
/// | index | meaning |
/// |---|---|
/// | 0..=8 | p, m, dual (0/1), w, wp, q, buf_rows, max_k, number of blocks |
/// | 9 | offset of the block records (8 ints each, below) |
/// | 10, 11 | offsets of the coupling CSR's row pointers and entry indices |
/// | 12, 13 | the same for the collected rows |
/// | 14, 15 | number of delayed output rows, offset of their row indices |
/// | 16, 17 | reals offsets of the coupling and collected-row values |
/// | 18 | reals offset of the feedthrough (q×w row-major) |
///
/// A block record is k, y, x ([`FlatResponse::NONE`] if absent), row0, the reals offset of
/// `rhs_b` (or `NONE`), in_explicit (0/1), kind (1: 1×1, 2: 2×2, 3: Hessenberg) and the reals
/// offset of its values (a; a11, a12, a21, a22, det_a, tr; or H, T, T⁻¹, each k×k row-major).
/// CSR row pointers index entries of the same CSR (relative to its own index/value offsets).
/// Output delays are not applied by the arrays: the evaluator multiplies output row
/// `ints[ints[15] + i]` by e^{−jωτᵢ}, τᵢ = [`FlatResponse::delays_s`]`[i]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FlatResponse {
    pub ints: Vec<u32>,
    pub reals: Vec<f64>,
    /// τ of the delayed output rows, in the order of their row indices in `ints`.
    pub delays_s: Vec<f64>,
}

impl FlatResponse {
    /// Marks an absent offset.
    pub const NONE: u32 = u32::MAX;
    /// Length of the header.
    pub const HEADER: usize = 19;
    /// Ints per block record.
    pub const BLOCK: usize = 8;

    /// Outputs and inputs of G.
    pub fn shape(&self) -> (usize, usize) {
        (self.ints[0] as usize, self.ints[1] as usize)
    }

    /// f64 of working memory one evaluation needs: the solution buffer, the explicit
    /// right-hand side, the Hessenberg elimination matrix (real and imaginary) and the
    /// collected rows.
    pub fn scratch_len(&self) -> usize {
        let i = |k: usize| self.ints[k] as usize;
        let stride = 2 * i(4);
        let max_k = i(7);
        i(6) * stride + max_k * stride + 2 * max_k * max_k + i(5) * stride
    }
}

impl BlockResponse {
    /// This response in the flat layout of [`FlatResponse`].
    pub fn flatten(&self) -> FlatResponse {
        let to32 = |v: usize| u32::try_from(v).expect("BlockResponse too large to flatten");
        let mut ints = vec![0u32; FlatResponse::HEADER];
        let mut reals: Vec<f64> = Vec::new();
        let delayed: Vec<(usize, f64)> = self
            .delays
            .iter()
            .enumerate()
            .filter(|(_, &t)| t != 0.0)
            .map(|(i, &t)| (i, t))
            .collect();
        for (slot, v) in [
            self.p,
            self.m,
            usize::from(self.dual),
            self.w,
            self.wp,
            self.q,
            self.buf_rows,
            self.max_k,
            self.blocks.len(),
        ]
        .into_iter()
        .enumerate()
        {
            ints[slot] = to32(v);
        }
        ints[9] = to32(ints.len());
        let mut pending = Vec::with_capacity(self.blocks.len());
        for blk in &self.blocks {
            let rhs = if blk.rhs_b.is_empty() {
                FlatResponse::NONE
            } else {
                let o = to32(reals.len());
                reals.extend_from_slice(&blk.rhs_b);
                o
            };
            let vals = to32(reals.len());
            let kind = match &blk.kind {
                Kind::One { a } => {
                    reals.push(*a);
                    1
                }
                Kind::Two {
                    a11,
                    a12,
                    a21,
                    a22,
                    det_a,
                    tr,
                } => {
                    reals.extend_from_slice(&[*a11, *a12, *a21, *a22, *det_a, *tr]);
                    2
                }
                Kind::Hess { h, t, tinv } => {
                    reals.extend_from_slice(h);
                    reals.extend_from_slice(t);
                    reals.extend_from_slice(tinv);
                    3
                }
            };
            pending.push([
                to32(blk.k),
                to32(blk.y),
                blk.x.map_or(FlatResponse::NONE, to32),
                to32(blk.row0),
                rhs,
                u32::from(blk.in_explicit),
                kind,
                vals,
            ]);
        }
        for rec in pending {
            ints.extend_from_slice(&rec);
        }
        for (slot, csr) in [(10usize, &self.cpl), (12, &self.out)] {
            ints[slot] = to32(ints.len());
            ints.extend(csr.ptr.iter().map(|&v| to32(v)));
            ints[slot + 1] = to32(ints.len());
            ints.extend_from_slice(&csr.idx);
            ints[16 + (slot - 10) / 2] = to32(reals.len());
            reals.extend_from_slice(&csr.val);
        }
        ints[14] = to32(delayed.len());
        ints[15] = to32(ints.len());
        ints.extend(delayed.iter().map(|&(i, _)| to32(i)));
        ints[18] = to32(reals.len());
        reals.extend_from_slice(&self.d_core);
        FlatResponse {
            ints,
            reals,
            delays_s: delayed.iter().map(|&(_, t)| t).collect(),
        }
    }
}

/// Mutable working slices of one evaluation.
struct Work<'a> {
    buf: &'a mut [f64],
    tmp: &'a mut [f64],
    mre: &'a mut [f64],
    mim: &'a mut [f64],
    g: &'a mut [f64],
}

impl BlockResponse {
    fn propagate_dispatch<const S: usize>(&self, w: f64, work: Work<'_>, simd: bool) {
        let _ = simd; // only consulted where a wider path exists
        #[cfg(target_arch = "x86_64")]
        {
            if simd && std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2 (checked just above), the only requirement of
                // calling a function compiled with `target_feature(enable = "avx2")`.
                unsafe { self.propagate_avx2::<S>(w, work) };
                return;
            }
        }
        self.propagate::<S>(w, work);
    }

    /// [`Self::propagate`] compiled for AVX2 (wider vectors for the same operations: no FMA
    /// contraction, so the results are bitwise identical to the baseline path).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn propagate_avx2<const S: usize>(&self, w: f64, work: Work<'_>) {
        self.propagate::<S>(w, work);
    }

    /// Block forward substitution and the collected rows, into `work.g`. `S` is the row
    /// stride (2 × padded columns) when specialised, 0 for the generic path.
    #[inline(always)]
    fn propagate<const S: usize>(&self, w: f64, work: Work<'_>) {
        let Work {
            buf,
            tmp,
            mre,
            mim,
            g,
        } = work;
        let stride = 2 * self.wp;
        let wp = self.wp;
        for blk in &self.blocks {
            let k = blk.k;
            let (src, rest) = buf.split_at_mut(blk.y * stride);
            let (ys, xs) = rest.split_at_mut(k * stride);
            let target: &mut [f64] = if blk.in_explicit {
                &mut tmp[..k * stride]
            } else {
                &mut *ys
            };
            // Right-hand side: B part, then the couplings from earlier blocks.
            for (li, row) in target.chunks_exact_mut(stride).enumerate() {
                let init = if blk.rhs_b.is_empty() {
                    &[][..]
                } else {
                    &blk.rhs_b[li * self.w..(li + 1) * self.w]
                };
                let (idx, val) = self.cpl.row(blk.row0 + li);
                gather::<S>(row, init, idx, val, src, stride);
            }
            match &blk.kind {
                Kind::One { a } => {
                    let inv = recip(c64::new(-*a, w));
                    scale_cplx(ys, inv, wp);
                }
                Kind::Two {
                    a11,
                    a12,
                    a21,
                    a22,
                    det_a,
                    tr,
                } => {
                    let det = c64::new(det_a - w * w, -w * tr);
                    let inv = recip(det);
                    let c11 = c64::new(-a22, w) * inv;
                    let c12 = inv * *a12;
                    let c21 = inv * *a21;
                    let c22 = c64::new(-a11, w) * inv;
                    mix2(ys, [c11, c12, c21, c22], wp);
                }
                Kind::Hess { h, t, tinv } => {
                    if blk.in_explicit {
                        dense_apply(tinv, k, &tmp[..k * stride], ys, stride);
                    }
                    hess_solve::<S>(h, k, w, mre, mim, ys, wp);
                    if blk.x.is_some() {
                        dense_apply(t, k, ys, &mut xs[..k * stride], stride);
                    }
                }
            }
        }
        // Collected rows: D + C·X.
        let buf = &*buf;
        for (o, row) in g.chunks_exact_mut(stride).enumerate() {
            let init = &self.d_core[o * self.w..(o + 1) * self.w];
            let (idx, val) = self.out.row(o);
            gather::<S>(row, init, idx, val, buf, stride);
        }
    }
}

/// row = init + Σ val[e] · (src row idx[e]), rows of `stride` f64; `init` (at most `stride`
/// long) fills the leading entries (the real parts of a real right-hand side), the rest start
/// at zero. With `S` = stride > 0 the accumulators live in registers, in two interleaved sets
/// so that consecutive additions do not wait on each other.
#[inline(always)]
fn gather<const S: usize>(
    row: &mut [f64],
    init: &[f64],
    idx: &[u32],
    val: &[f64],
    src: &[f64],
    stride: usize,
) {
    if S == 0 {
        row.iter_mut().for_each(|v| *v = 0.0);
        row[..init.len()].copy_from_slice(init);
        for (&j, &v) in idx.iter().zip(val) {
            let j = j as usize * stride;
            axpy_real(row, v, &src[j..j + stride]);
        }
    } else {
        // Accumulate from zero and add `init` at the end: loading a partially written
        // accumulator back from memory would stall on store forwarding.
        let mut acc0 = [0.0f64; S];
        let mut acc1 = [0.0f64; S];
        let mut pairs_i = idx.chunks_exact(2);
        let mut pairs_v = val.chunks_exact(2);
        for (jj, vv) in (&mut pairs_i).zip(&mut pairs_v) {
            let (j0, j1) = (jj[0] as usize * S, jj[1] as usize * S);
            let (v0, v1) = (vv[0], vv[1]);
            let s0 = &src[j0..j0 + S];
            let s1 = &src[j1..j1 + S];
            for l in 0..S {
                acc0[l] += v0 * s0[l];
                acc1[l] += v1 * s1[l];
            }
        }
        for (&j, &v) in pairs_i.remainder().iter().zip(pairs_v.remainder()) {
            let j = j as usize * S;
            let s = &src[j..j + S];
            for l in 0..S {
                acc0[l] += v * s[l];
            }
        }
        for (r, (a0, a1)) in row[..S].iter_mut().zip(acc0.iter().zip(&acc1)) {
            *r = a0 + a1;
        }
        for (r, &b) in row.iter_mut().zip(init) {
            *r += b;
        }
    }
}

/// 1/z by Smith's method: no intermediate overflow or underflow for large or small |z|
/// (the textbook conj(z)/|z|² squares the magnitude). 1/0 is NaN.
#[inline(always)]
fn recip(z: c64) -> c64 {
    if z.re.abs() >= z.im.abs() {
        let r = z.im / z.re;
        let d = z.re + z.im * r;
        c64::new(1.0 / d, -r / d)
    } else {
        let r = z.re / z.im;
        let d = z.re * r + z.im;
        c64::new(r / d, -1.0 / d)
    }
}

/// a11·a22 − a12·a21 to within about one rounding (Kahan's algorithm with fused
/// multiply-adds). A lightly damped mode in a general basis has |a11·a22| ≫ |det|, and the
/// plain formula's cancellation error would then dominate the response near resonance, where
/// Re det(jωI − A) = det − ω² cancels again.
fn det2(a11: f64, a12: f64, a21: f64, a22: f64) -> f64 {
    let w = a12 * a21;
    let e = (-a12).mul_add(a21, w); // w − a12·a21, exactly
    let f = a11.mul_add(a22, -w);
    f + e
}

/// States reachable from the `seed` states along `adj`.
fn reach(seed: &[bool], adj: &[Vec<usize>]) -> Vec<bool> {
    let mut seen = seed.to_vec();
    let mut stack: Vec<usize> = (0..seed.len()).filter(|&i| seed[i]).collect();
    while let Some(v) = stack.pop() {
        for &u in &adj[v] {
            if !seen[u] {
                seen[u] = true;
                stack.push(u);
            }
        }
    }
    seen
}

/// Strongly connected components of the subgraph induced by `kept` (iterative Tarjan), in a
/// topological order of the condensation: if j → i crosses components, j's comes first.
/// States within a component are in increasing order.
fn tarjan_topological(kept: &[bool], succ: &[Vec<usize>]) -> Vec<Vec<usize>> {
    let n = kept.len();
    const UNSEEN: usize = usize::MAX;
    let mut index = vec![UNSEEN; n];
    let mut low = vec![0usize; n];
    let mut on_stack = vec![false; n];
    let mut stack: Vec<usize> = Vec::new();
    let mut call: Vec<(usize, usize)> = Vec::new();
    let mut comps: Vec<Vec<usize>> = Vec::new();
    let mut counter = 0usize;
    for root in 0..n {
        if !kept[root] || index[root] != UNSEEN {
            continue;
        }
        index[root] = counter;
        low[root] = counter;
        counter += 1;
        stack.push(root);
        on_stack[root] = true;
        call.push((root, 0));
        while let Some(&(v, ei)) = call.last() {
            if ei < succ[v].len() {
                if let Some(top) = call.last_mut() {
                    top.1 += 1;
                }
                let u = succ[v][ei];
                if !kept[u] {
                    continue;
                }
                if index[u] == UNSEEN {
                    index[u] = counter;
                    low[u] = counter;
                    counter += 1;
                    stack.push(u);
                    on_stack[u] = true;
                    call.push((u, 0));
                } else if on_stack[u] {
                    low[v] = low[v].min(index[u]);
                }
            } else {
                call.pop();
                if let Some(&(parent, _)) = call.last() {
                    low[parent] = low[parent].min(low[v]);
                }
                if low[v] == index[v] {
                    let mut comp = Vec::new();
                    while let Some(x) = stack.pop() {
                        on_stack[x] = false;
                        comp.push(x);
                        if x == v {
                            break;
                        }
                    }
                    comp.sort_unstable();
                    comps.push(comp);
                }
            }
        }
    }
    // Tarjan completes a component only after everything it reaches: reverse for sources first.
    comps.reverse();
    comps
}

/// Power-of-two diagonal balancing (the scaling part of LAPACK's gebal; an irreducible block
/// has nothing to permute). Returns D with the matrix overwritten by D⁻¹AD; exact in floating
/// point. Leaves non-finite matrices alone.
fn balance(a: &mut [f64], k: usize) -> Vec<f64> {
    let mut d = vec![1.0; k];
    if !a.iter().all(|v| v.is_finite()) {
        return d;
    }
    const RADIX: f64 = 2.0;
    // Keep the scaling within a range where powers of two stay exact and far from overflow.
    const FMAX: f64 = 1e100;
    for _sweep in 0..100 {
        let mut changed = false;
        for i in 0..k {
            let mut c = 0.0;
            let mut r = 0.0;
            for j in 0..k {
                if j != i {
                    c += a[j * k + i].abs();
                    r += a[i * k + j].abs();
                }
            }
            if c == 0.0 || r == 0.0 {
                continue;
            }
            let s = c + r;
            let mut f = 1.0;
            let mut cs = c;
            let g = r / RADIX;
            while cs < g && f * d[i] < FMAX {
                f *= RADIX;
                cs *= RADIX * RADIX;
            }
            let g = r * RADIX;
            while cs >= g && f * d[i] > 1.0 / FMAX {
                f /= RADIX;
                cs /= RADIX * RADIX;
            }
            if (cs + r) / f < 0.95 * s && f != 1.0 {
                changed = true;
                d[i] *= f;
                for j in 0..k {
                    a[i * k + j] /= f;
                    a[j * k + i] *= f;
                }
            }
        }
        if !changed {
            break;
        }
    }
    d
}

/// Reduces a k×k real matrix (row-major) to upper Hessenberg form: returns (H, T, T⁻¹) with
/// H = T⁻¹AT, T = D·Q, D the balancing scaling and Q orthogonal (Householder reflections).
fn hessenberg(a: &[f64], k: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut h = a.to_vec();
    let d = balance(&mut h, k);
    let mut q = vec![0.0; k * k];
    for i in 0..k {
        q[i * k + i] = 1.0;
    }
    let mut v = vec![0.0; k];
    for c in 0..k.saturating_sub(2) {
        // Reflector mapping h[c+1.., c] onto a multiple of e₁.
        let scale = (c + 1..k).map(|i| h[i * k + c].abs()).fold(0.0, f64::max);
        if scale == 0.0 || !scale.is_finite() {
            continue;
        }
        let mut sig = 0.0;
        for i in c + 1..k {
            v[i] = h[i * k + c] / scale;
            sig += v[i] * v[i];
        }
        let norm = sig.sqrt();
        let alpha = if v[c + 1] >= 0.0 { -norm } else { norm };
        v[c + 1] -= alpha;
        let vtv: f64 = (c + 1..k).map(|i| v[i] * v[i]).sum();
        if vtv == 0.0 {
            continue;
        }
        let beta = 2.0 / vtv;
        // Left: rows c+1.., columns c+1.. (column c is set exactly below).
        for j in c + 1..k {
            let s: f64 = (c + 1..k).map(|i| v[i] * h[i * k + j]).sum::<f64>() * beta;
            for i in c + 1..k {
                h[i * k + j] -= s * v[i];
            }
        }
        h[(c + 1) * k + c] = alpha * scale;
        for i in c + 2..k {
            h[i * k + c] = 0.0;
        }
        // Right: all rows, columns c+1..; and Q ← Q·P.
        for mat in [&mut h, &mut q] {
            for i in 0..k {
                let row = &mut mat[i * k..(i + 1) * k];
                let s: f64 = (c + 1..k).map(|j| row[j] * v[j]).sum::<f64>() * beta;
                for j in c + 1..k {
                    row[j] -= s * v[j];
                }
            }
        }
    }
    let t: Vec<f64> = (0..k * k).map(|e| d[e / k] * q[e]).collect();
    let tinv: Vec<f64> = (0..k * k)
        .map(|e| {
            let (i, j) = (e / k, e % k);
            q[j * k + i] / d[j]
        })
        .collect();
    (h, t, tinv)
}

/// (k×k) · (k×width), row-major real.
fn dense_mul(a: &[f64], k: usize, b: &[f64], width: usize) -> Vec<f64> {
    let mut out = vec![0.0; k * width];
    for i in 0..k {
        let orow = &mut out[i * width..(i + 1) * width];
        for l in 0..k {
            let v = a[i * k + l];
            if v != 0.0 {
                axpy_real(orow, v, &b[l * width..(l + 1) * width]);
            }
        }
    }
    out
}

/// dst rows = M · src rows, M real k×k, rows of `stride` f64 (split complex).
#[inline(always)]
fn dense_apply(mat: &[f64], k: usize, src: &[f64], dst: &mut [f64], stride: usize) {
    for (i, drow) in dst.chunks_exact_mut(stride).take(k).enumerate() {
        drow.iter_mut().for_each(|v| *v = 0.0);
        for (l, srow) in src.chunks_exact(stride).take(k).enumerate() {
            let v = mat[i * k + l];
            if v != 0.0 {
                axpy_real(drow, v, srow);
            }
        }
    }
}

/// dst += v·src (a real multiple of a split complex row: both halves scale alike).
#[inline(always)]
fn axpy_real(dst: &mut [f64], v: f64, src: &[f64]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d += v * s;
    }
}

/// dst −= c·src for split complex rows of width `wp`.
#[inline(always)]
fn axmy_cplx(dst: &mut [f64], c: c64, src: &[f64], wp: usize) {
    let (dr, di) = dst.split_at_mut(wp);
    let (sr, si) = src.split_at(wp);
    for (((dr, di), &sr), &si) in dr.iter_mut().zip(di.iter_mut()).zip(sr).zip(si) {
        *dr -= c.re * sr - c.im * si;
        *di -= c.re * si + c.im * sr;
    }
}

/// Every split complex row of `rows` times c.
#[inline(always)]
fn scale_cplx(rows: &mut [f64], c: c64, wp: usize) {
    for row in rows.chunks_exact_mut(2 * wp) {
        let (re, im) = row.split_at_mut(wp);
        for (r, i) in re.iter_mut().zip(im.iter_mut()) {
            let (x, y) = (*r, *i);
            *r = c.re * x - c.im * y;
            *i = c.re * y + c.im * x;
        }
    }
}

/// [r0; r1] ← [[c11, c12], [c21, c22]] · [r0; r1] for two split complex rows.
#[inline(always)]
fn mix2(rows: &mut [f64], cm: [c64; 4], wp: usize) {
    let [c11, c12, c21, c22] = cm;
    let (r0, r1) = rows.split_at_mut(2 * wp);
    let (r0re, r0im) = r0.split_at_mut(wp);
    let (r1re, r1im) = r1[..2 * wp].split_at_mut(wp);
    for (((ar, ai), br), bi) in r0re
        .iter_mut()
        .zip(r0im.iter_mut())
        .zip(r1re.iter_mut())
        .zip(r1im.iter_mut())
    {
        let (xr, xi, yr, yi) = (*ar, *ai, *br, *bi);
        *ar = c11.re * xr - c11.im * xi + c12.re * yr - c12.im * yi;
        *ai = c11.re * xi + c11.im * xr + c12.re * yi + c12.im * yr;
        *br = c21.re * xr - c21.im * xi + c22.re * yr - c22.im * yi;
        *bi = c21.re * xi + c21.im * xr + c22.re * yi + c22.im * yr;
    }
}

/// Solves (jωI − H) Y = R in place (R: k split complex rows of width `wp`), H upper Hessenberg
/// k×k row-major: Gaussian elimination with adjacent-row partial pivoting, then back
/// substitution. A singular matrix yields non-finite entries.
#[inline(always)]
fn hess_solve<const S: usize>(
    h: &[f64],
    k: usize,
    w: f64,
    mre: &mut [f64],
    mim: &mut [f64],
    y: &mut [f64],
    wp: usize,
) {
    let stride = 2 * wp;
    let mre = &mut mre[..k * k];
    let mim = &mut mim[..k * k];
    for i in 0..k {
        let j0 = i.saturating_sub(1);
        for j in j0..k {
            mre[i * k + j] = -h[i * k + j];
            mim[i * k + j] = 0.0;
        }
        mim[i * k + i] = w;
    }
    for i in 0..k.saturating_sub(1) {
        let a = (mre[i * k + i], mim[i * k + i]);
        let b = (mre[(i + 1) * k + i], mim[(i + 1) * k + i]);
        let (top, bot) = mre.split_at_mut((i + 1) * k);
        let (topi, boti) = mim.split_at_mut((i + 1) * k);
        let (rtop, rbot) = (&mut top[i * k..], &mut bot[..k]);
        let (itop, ibot) = (&mut topi[i * k..], &mut boti[..k]);
        let (ytop, ybot) = y.split_at_mut((i + 1) * stride);
        let (ytop, ybot) = (&mut ytop[i * stride..], &mut ybot[..stride]);
        if b.0.abs() + b.1.abs() > a.0.abs() + a.1.abs() {
            rtop[i..].swap_with_slice(&mut rbot[i..]);
            itop[i..].swap_with_slice(&mut ibot[i..]);
            ytop.swap_with_slice(ybot);
        }
        let piv = c64::new(rtop[i], itop[i]);
        let sub = c64::new(rbot[i], ibot[i]);
        // Nothing to eliminate. (If the whole pivot column is zero, the matrix is singular
        // and the zero pivot turns into NaN in the back substitution, as intended.)
        if sub.re == 0.0 && sub.im == 0.0 {
            continue;
        }
        let l = sub * recip(piv);
        rbot[i] = 0.0;
        ibot[i] = 0.0;
        for (((br, bi), &tr), &ti) in rbot[i + 1..]
            .iter_mut()
            .zip(ibot[i + 1..].iter_mut())
            .zip(&rtop[i + 1..])
            .zip(&itop[i + 1..])
        {
            *br -= l.re * tr - l.im * ti;
            *bi -= l.re * ti + l.im * tr;
        }
        axmy_cplx(ybot, l, ytop, wp);
    }
    for i in (0..k).rev() {
        let (head, tail) = y.split_at_mut((i + 1) * stride);
        let yi = &mut head[i * stride..];
        let (ur, ui) = (
            &mre[i * k + i + 1..(i + 1) * k],
            &mim[i * k + i + 1..(i + 1) * k],
        );
        if S == 0 {
            for ((yj, &cr), &ci) in tail.chunks_exact(stride).zip(ur).zip(ui) {
                axmy_cplx(yi, c64::new(cr, ci), yj, wp);
            }
        } else {
            let h = S / 2;
            let mut acc = [0.0f64; S];
            acc.copy_from_slice(&yi[..S]);
            for ((yj, &cr), &ci) in tail.chunks_exact(S).zip(ur).zip(ui) {
                for l in 0..h {
                    let (sr, si) = (yj[l], yj[h + l]);
                    acc[l] -= cr * sr - ci * si;
                    acc[h + l] -= cr * si + ci * sr;
                }
            }
            yi[..S].copy_from_slice(&acc);
        }
        let inv = recip(c64::new(mre[i * k + i], mim[i * k + i]));
        scale_cplx(&mut yi[..stride], inv, wp);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::prelude::*;

    /// Deterministic xorshift64* generator.
    struct Rng(u64);
    impl Rng {
        fn next_u64(&mut self) -> u64 {
            let mut x = self.0;
            x ^= x >> 12;
            x ^= x << 25;
            x ^= x >> 27;
            self.0 = x;
            x.wrapping_mul(0x2545_F491_4F6C_DD1D)
        }
        /// Uniform in [0, 1).
        fn unif(&mut self) -> f64 {
            (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
        }
        /// Uniform in [−1, 1).
        fn sym(&mut self) -> f64 {
            2.0 * self.unif() - 1.0
        }
        fn below(&mut self, n: usize) -> usize {
            (self.next_u64() % n as u64) as usize
        }
        fn permutation(&mut self, n: usize) -> Vec<usize> {
            let mut p: Vec<usize> = (0..n).collect();
            for i in (1..n).rev() {
                p.swap(i, self.below(i + 1));
            }
            p
        }
    }

    /// Error-free product: a·b = p + e.
    fn two_prod(a: f64, b: f64) -> (f64, f64) {
        let p = a * b;
        (p, a.mul_add(b, -p))
    }

    /// Error-free sum: a + b = s + e.
    fn two_sum(a: f64, b: f64) -> (f64, f64) {
        let s = a + b;
        let bb = s - a;
        (s, (a - (s - bb)) + (b - bb))
    }

    /// Σ xᵢ·yᵢ in doubled precision (Ogita–Rump–Oishi Dot2), rounded to f64.
    fn dot2(terms: impl Iterator<Item = (f64, f64)>) -> f64 {
        let (mut s, mut c) = (0.0, 0.0);
        for (x, y) in terms {
            let (p, ep) = two_prod(x, y);
            let (t, es) = two_sum(s, p);
            s = t;
            c += ep + es;
        }
        s + c
    }

    /// Independent reference: C (jωI − A)⁻¹ B + D by a dense complex partial-pivoting LU of
    /// jωI − A (faer), refined with residuals computed in doubled precision so that it stays
    /// accurate where jωI − A is ill conditioned (near integrator chains at low ω, where a
    /// plain LU loses cond·ε); delays applied.
    fn reference(
        a: &Mat<f64>,
        b: &Mat<f64>,
        c: &Mat<f64>,
        d: &Mat<f64>,
        delays: &[f64],
        w: f64,
    ) -> Mat<c64> {
        let n = a.nrows();
        let m = b.ncols();
        let mt = Mat::<c64>::from_fn(n, n, |i, j| {
            c64::new(-a[(i, j)], if i == j { w } else { 0.0 })
        });
        let lu = mt.partial_piv_lu();
        let bc = Mat::<c64>::from_fn(n, m, |i, j| c64::new(b[(i, j)], 0.0));
        let mut x = lu.solve(&bc);
        for _ in 0..3 {
            // r = B − (jωI − A)X, real and imaginary parts as doubled-precision dot products.
            let r = Mat::<c64>::from_fn(n, m, |i, j| {
                let re = dot2(
                    std::iter::once((b[(i, j)], 1.0))
                        .chain(std::iter::once((w, x[(i, j)].im)))
                        .chain((0..n).map(|l| (a[(i, l)], x[(l, j)].re))),
                );
                let im = dot2(
                    std::iter::once((-w, x[(i, j)].re))
                        .chain((0..n).map(|l| (a[(i, l)], x[(l, j)].im))),
                );
                c64::new(re, im)
            });
            let dx = lu.solve(&r);
            x += &dx;
        }
        Mat::<c64>::from_fn(c.nrows(), m, |i, j| {
            let re = dot2(
                std::iter::once((d[(i, j)], 1.0)).chain((0..n).map(|l| (c[(i, l)], x[(l, j)].re))),
            );
            let im = dot2((0..n).map(|l| (c[(i, l)], x[(l, j)].im)));
            let rot = c64::new((w * delays[i]).cos(), -(w * delays[i]).sin());
            c64::new(re, im) * rot
        })
    }

    /// The plain dense LU (what `StateSpace::freq_response_rows` does), for comparison.
    fn plain_lu(
        a: &Mat<f64>,
        b: &Mat<f64>,
        c: &Mat<f64>,
        d: &Mat<f64>,
        delays: &[f64],
        w: f64,
    ) -> Mat<c64> {
        let n = a.nrows();
        let mt = Mat::<c64>::from_fn(n, n, |i, j| {
            c64::new(-a[(i, j)], if i == j { w } else { 0.0 })
        });
        let bc = Mat::<c64>::from_fn(n, b.ncols(), |i, j| c64::new(b[(i, j)], 0.0));
        let x = mt.partial_piv_lu().solve(&bc);
        Mat::<c64>::from_fn(c.nrows(), b.ncols(), |i, j| {
            let mut acc = c64::new(d[(i, j)], 0.0);
            for k in 0..n {
                acc += x[(k, j)] * c[(i, k)];
            }
            let rot = c64::new((w * delays[i]).cos(), -(w * delays[i]).sin());
            acc * rot
        })
    }

    fn rel_err(g: &Mat<c64>, r: &Mat<c64>) -> f64 {
        let mut num = 0.0;
        let mut den = 0.0;
        for i in 0..r.nrows() {
            for j in 0..r.ncols() {
                num += (g[(i, j)] - r[(i, j)]).norm_sqr();
                den += r[(i, j)].norm_sqr();
            }
        }
        (num / den).sqrt()
    }

    /// A lightly damped 2×2 mode in a random real basis: eigenvalues −ζωₙ ± jωₙ√(1−ζ²).
    fn mode2(rng: &mut Rng, wn: f64, zeta: f64) -> [[f64; 2]; 2] {
        let base = [[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]];
        // Similarity by a random well-conditioned 2×2 S: S⁻¹·base·S.
        let s = [
            [1.0 + 0.3 * rng.sym(), 0.3 * rng.sym()],
            [0.3 * rng.sym(), 1.0 + 0.3 * rng.sym()],
        ];
        let det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
        let si = [
            [s[1][1] / det, -s[0][1] / det],
            [-s[1][0] / det, s[0][0] / det],
        ];
        let mut bs = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                bs[i][j] = (0..2).map(|l| base[i][l] * s[l][j]).sum();
            }
        }
        let mut out = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                out[i][j] = (0..2).map(|l| si[i][l] * bs[l][j]).sum();
            }
        }
        out
    }

    /// A system assembled from diagonal blocks in a hidden order (block lower triangular in
    /// that order), with random couplings, then permuted randomly.
    struct Built {
        a: Mat<f64>,
        b: Mat<f64>,
        c: Mat<f64>,
        d: Mat<f64>,
        /// Damped natural frequencies of the lightly damped modes.
        resonances: Vec<f64>,
    }

    /// `blocks[i]`: dense block matrix; `couple[i][j]` (j < i): density of A_ij.
    #[allow(clippy::too_many_arguments)]
    fn assemble(
        rng: &mut Rng,
        blocks: &[Vec<Vec<f64>>],
        density: &dyn Fn(usize, usize) -> f64,
        m: usize,
        p: usize,
        b_density: &dyn Fn(usize) -> f64,
        c_density: &dyn Fn(usize) -> f64,
        resonances: Vec<f64>,
    ) -> Built {
        let sizes: Vec<usize> = blocks.iter().map(|b| b.len()).collect();
        let n: usize = sizes.iter().sum();
        let starts: Vec<usize> = sizes
            .iter()
            .scan(0, |s, &k| {
                let v = *s;
                *s += k;
                Some(v)
            })
            .collect();
        let mut a0 = Mat::<f64>::zeros(n, n);
        for (bi, blk) in blocks.iter().enumerate() {
            for (i, row) in blk.iter().enumerate() {
                for (j, &v) in row.iter().enumerate() {
                    a0[(starts[bi] + i, starts[bi] + j)] = v;
                }
            }
            for bj in 0..bi {
                let dens = density(bi, bj);
                for i in 0..sizes[bi] {
                    for j in 0..sizes[bj] {
                        if rng.unif() < dens {
                            a0[(starts[bi] + i, starts[bj] + j)] = rng.sym();
                        }
                    }
                }
            }
        }
        let block_of = |s: usize| starts.iter().rposition(|&st| st <= s).unwrap();
        let b0 = Mat::<f64>::from_fn(n, m, |i, _| {
            if rng.unif() < b_density(block_of(i)) {
                rng.sym()
            } else {
                0.0
            }
        });
        let c0 = Mat::<f64>::from_fn(p, n, |_, j| {
            if rng.unif() < c_density(block_of(j)) {
                rng.sym()
            } else {
                0.0
            }
        });
        let d = Mat::<f64>::from_fn(p, m, |_, _| 0.1 * rng.sym());
        // Hide the structure: x_new[perm[i]] = x_old[i].
        let perm = rng.permutation(n);
        let mut a = Mat::<f64>::zeros(n, n);
        let mut b = Mat::<f64>::zeros(n, m);
        let mut c = Mat::<f64>::zeros(p, n);
        for i in 0..n {
            for j in 0..n {
                a[(perm[i], perm[j])] = a0[(i, j)];
            }
            for k in 0..m {
                b[(perm[i], k)] = b0[(i, k)];
            }
            for o in 0..p {
                c[(o, perm[i])] = c0[(o, i)];
            }
        }
        Built {
            a,
            b,
            c,
            d,
            resonances,
        }
    }

    fn to_vecs<const K: usize>(m: [[f64; K]; K]) -> Vec<Vec<f64>> {
        m.iter().map(|r| r.to_vec()).collect()
    }

    /// Blocks of sizes 1, 2, 3 and 30, an integrator chain (pure integrators in series), a
    /// defective companion block, lightly damped modes, and unreachable / unobserved blocks.
    fn mixed_system(rng: &mut Rng, m: usize, p: usize) -> Built {
        let mut blocks: Vec<Vec<Vec<f64>>> = Vec::new();
        let mut resonances = Vec::new();
        // 30-state strongly coupled block: stable-ish random dense part plus a cycle, with an
        // embedded double integrator (states 0 → 1 → 2 chain closed through the rest).
        let k = 30;
        let mut big = vec![vec![0.0; k]; k];
        for (i, row) in big.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                if rng.unif() < 0.2 {
                    *v = 2.0 * rng.sym();
                }
                if j == (i + 1) % k {
                    *v = 1.0 + rng.unif();
                }
            }
            row[i] -= 3.0 + 5.0 * rng.unif();
        }
        big[0][0] = 0.0;
        big[1][1] = 0.0;
        // Widely spread scales (actuator-like fast states).
        for row in big.iter_mut().skip(20) {
            for v in row.iter_mut() {
                *v *= 50.0;
            }
        }
        blocks.push(big);
        // Integrator chain ẋ₁ = x₂, ẋ₂ = x₃, ẋ₃ = u (three 1×1 blocks with a = 0).
        let chain0 = blocks.len();
        for _ in 0..3 {
            blocks.push(vec![vec![0.0]]);
        }
        // Defective 3×3: companion form of (s + 2)³ (a single Jordan block).
        blocks.push(to_vecs([
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [-8.0, -12.0, -6.0],
        ]));
        // A second defective 3×3, nilpotent: companion form of s³ would not be strongly
        // connected, so use a cycle with a triple eigenvalue at −1: (s+1)³ companion.
        blocks.push(to_vecs([
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [-1.0, -3.0, -3.0],
        ]));
        // Random 3×3 cycle.
        blocks.push(to_vecs([
            [-1.0, 2.0, 0.0],
            [0.0, -0.5, 1.5],
            [-3.0, 0.0, -2.0],
        ]));
        // Lightly damped modes, ζ = 0.005, ωₙ from 0.05 to 500.
        for &wn in &[0.05, 0.7, 3.0, 11.0, 47.0, 160.0, 500.0] {
            let zeta = 0.005;
            resonances.push(wn * (1.0f64 - zeta * zeta).sqrt());
            blocks.push(to_vecs(mode2(rng, wn, zeta)));
        }
        // A 2×2 defective block (double pole at −1, [[−1, 1], [0, −1]] rotated to be an SCC).
        blocks.push(to_vecs([[-2.0, 1.0], [-1.0, 0.0]]));
        // 1×1 filters.
        for _ in 0..5 {
            blocks.push(vec![vec![-(0.1 + 100.0 * rng.unif())]]);
        }
        let nb = blocks.len();
        // The last two blocks: one unreachable from the inputs, one unobserved.
        blocks.push(to_vecs(mode2(rng, 2.0, 0.1))); // nb
        blocks.push(vec![vec![-4.0]]); // nb + 1
                                       // Hidden order of the chain: chain0 is x₃ (driven by the inputs only), chain0 + 1 is
                                       // x₂ (driven by x₃ only), chain0 + 2 is x₁ (driven by x₂ only).
        let in_chain = move |bi: usize| bi >= chain0 && bi < chain0 + 3;
        let density = move |bi: usize, bj: usize| -> f64 {
            if in_chain(bi) {
                if bj >= chain0 && bj + 1 == bi {
                    1.0
                } else {
                    0.0
                }
            } else if bi == nb || bj == nb + 1 {
                0.0
            } else {
                0.3
            }
        };
        let b_density = move |bi: usize| -> f64 {
            if bi == nb || (in_chain(bi) && bi != chain0) {
                0.0
            } else {
                0.6
            }
        };
        let c_density = move |bi: usize| -> f64 {
            if bi == nb + 1 {
                0.0
            } else {
                0.5
            }
        };
        assemble(
            rng, &blocks, &density, m, p, &b_density, &c_density, resonances,
        )
    }

    fn frequencies(resonances: &[f64]) -> Vec<f64> {
        let mut ws: Vec<f64> = (0..50)
            .map(|i| 10f64.powf(-3.0 + 6.0 * i as f64 / 49.0))
            .collect();
        for &r in resonances {
            ws.push(r * (1.0 + 1e-4));
            ws.push(r * (1.0 - 0.7e-4));
            ws.push(r);
        }
        ws
    }

    /// Compares against the refined reference at every frequency; returns the worst relative
    /// errors of `BlockResponse` and (for information) of the plain dense LU.
    fn check(sys: &Built, delays: &[f64], ws: &[f64], tol: f64) -> (f64, f64) {
        let br = BlockResponse::new(
            sys.a.as_ref(),
            sys.b.as_ref(),
            sys.c.as_ref(),
            sys.d.as_ref(),
            delays,
        );
        let mut scratch = br.scratch();
        let mut out = Mat::zeros(0, 0);
        let (mut worst, mut worst_plain) = (0.0f64, 0.0f64);
        for &w in ws {
            let r = reference(&sys.a, &sys.b, &sys.c, &sys.d, delays, w);
            br.eval_into(w, &mut out, &mut scratch);
            let e = rel_err(&out, &r);
            let plain = rel_err(&plain_lu(&sys.a, &sys.b, &sys.c, &sys.d, delays, w), &r);
            worst_plain = worst_plain.max(plain);
            assert!(
                e < tol,
                "w = {w}: relative error {e:e} (plain LU {plain:e})"
            );
            // The allocating path agrees exactly.
            let g = br.eval(w);
            assert_eq!(g, out);
            worst = worst.max(e);
        }
        (worst, worst_plain)
    }

    #[test]
    fn hidden_block_structure_matches_dense_lu() {
        for (seed, m, p) in [(1u64, 7, 8), (2, 8, 7), (3, 3, 5), (4, 6, 2)] {
            let mut rng = Rng(0x9E37_79B9_7F4A_7C15 ^ seed);
            let sys = mixed_system(&mut rng, m, p);
            let br = BlockResponse::new(
                sys.a.as_ref(),
                sys.b.as_ref(),
                sys.c.as_ref(),
                sys.d.as_ref(),
                &vec![0.0; p],
            );
            let mut sizes = br.block_sizes();
            sizes.sort_unstable();
            // 30 + 3×3 + 8×2 + (3 + 5)×1, with one 2×2 and one 1×1 block pruned.
            let mut expect = vec![30, 3, 3, 3];
            expect.extend([2; 8]);
            expect.extend([1; 8]);
            expect.sort_unstable();
            assert_eq!(sizes, expect, "seed {seed}");
            assert_eq!(br.n_pruned(), 3);
            let ws = frequencies(&sys.resonances);
            let (worst, plain) = check(&sys, &vec![0.0; p], &ws, 1e-10);
            eprintln!(
                "seed {seed} (m={m}, p={p}): worst relative error {worst:.2e} (plain LU {plain:.2e})"
            );
        }
    }

    #[test]
    fn single_dense_scc_falls_back_to_one_block() {
        let mut rng = Rng(77);
        let n = 40;
        let a = Mat::<f64>::from_fn(n, n, |i, j| {
            rng.sym() * if i == j { 1.0 } else { 0.5 } - if i == j { 4.0 } else { 0.0 }
        });
        let b = Mat::<f64>::from_fn(n, 4, |_, _| rng.sym());
        let c = Mat::<f64>::from_fn(5, n, |_, _| rng.sym());
        let d = Mat::<f64>::from_fn(5, 4, |_, _| rng.sym());
        let sys = Built {
            a,
            b,
            c,
            d,
            resonances: vec![],
        };
        let br = BlockResponse::new(
            sys.a.as_ref(),
            sys.b.as_ref(),
            sys.c.as_ref(),
            sys.d.as_ref(),
            &[0.0; 5],
        );
        assert_eq!(br.block_sizes(), vec![n]);
        let (worst, plain) = check(&sys, &[0.0; 5], &frequencies(&[]), 1e-11);
        eprintln!("dense SCC: worst relative error {worst:.2e} (plain LU {plain:.2e})");
    }

    #[test]
    fn delays_rotate_rows() {
        let mut rng = Rng(5);
        for (m, p) in [(7, 8), (8, 3)] {
            let sys = mixed_system(&mut rng, m, p);
            let delays: Vec<f64> = (0..p)
                .map(|i| if i % 3 == 1 { 0.0 } else { 0.05 * rng.unif() })
                .collect();
            let ws = frequencies(&sys.resonances);
            let (worst, plain) = check(&sys, &delays, &ws, 1e-10);
            eprintln!(
                "delays (m={m}, p={p}): worst relative error {worst:.2e} (plain LU {plain:.2e})"
            );
            // Independently: the delayed response is the undelayed one times e^{−jωτᵢ} row by
            // row, so |G| is unchanged and the phase shifts by −ωτᵢ.
            let zero = vec![0.0; p];
            let br0 = BlockResponse::new(
                sys.a.as_ref(),
                sys.b.as_ref(),
                sys.c.as_ref(),
                sys.d.as_ref(),
                &zero,
            );
            let br = BlockResponse::new(
                sys.a.as_ref(),
                sys.b.as_ref(),
                sys.c.as_ref(),
                sys.d.as_ref(),
                &delays,
            );
            let w = 3.7;
            let (g0, g) = (br0.eval(w), br.eval(w));
            for i in 0..p {
                for j in 0..m {
                    let expect = g0[(i, j)] * c64::new(0.0, -w * delays[i]).exp();
                    assert!((g[(i, j)] - expect).norm() <= 1e-14 * (1.0 + g0[(i, j)].norm()));
                }
            }
        }
    }

    #[test]
    fn singular_frequency_gives_non_finite_without_panic() {
        // Integrator (1×1, pole 0) and undamped oscillator (2×2, poles ±2j) in series.
        let a = Mat::<f64>::from_fn(3, 3, |i, j| match (i, j) {
            (1, 2) => 1.0,
            (2, 1) => -4.0,
            (1, 0) => 1.0,
            _ => 0.0,
        });
        let b = Mat::<f64>::from_fn(3, 1, |i, _| if i == 0 { 1.0 } else { 0.0 });
        let c = Mat::<f64>::from_fn(1, 3, |_, j| if j == 1 { 1.0 } else { 0.0 });
        let d = Mat::<f64>::zeros(1, 1);
        let br = BlockResponse::new(a.as_ref(), b.as_ref(), c.as_ref(), d.as_ref(), &[0.0]);
        assert_eq!(br.block_sizes(), vec![1, 2]);
        assert!(!br.eval(0.0)[(0, 0)].is_finite());
        assert!(!br.eval(2.0)[(0, 0)].is_finite());
        assert!(br.eval(1.0)[(0, 0)].is_finite());
        // Hessenberg block with an exact eigenvalue 0 (circulant −I + P) and NaN inputs.
        let a = Mat::<f64>::from_fn(3, 3, |i, j| {
            if i == j {
                -1.0
            } else if j == (i + 1) % 3 {
                1.0
            } else {
                0.0
            }
        });
        let b = Mat::<f64>::from_fn(3, 2, |i, j| (i + j) as f64);
        let c = Mat::<f64>::from_fn(2, 3, |i, j| 1.0 + (i * j) as f64);
        let d = Mat::<f64>::zeros(2, 2);
        let br = BlockResponse::new(a.as_ref(), b.as_ref(), c.as_ref(), d.as_ref(), &[0.0; 2]);
        assert_eq!(br.block_sizes(), vec![3]);
        let _ = br.eval(0.0);
        let _ = br.eval(f64::NAN);
        let _ = br.eval(f64::INFINITY);
        let mut an = a.clone();
        an[(0, 1)] = f64::NAN;
        let brn = BlockResponse::new(an.as_ref(), b.as_ref(), c.as_ref(), d.as_ref(), &[0.0; 2]);
        assert!(!brn.eval(1.0)[(0, 0)].is_finite());
    }

    #[test]
    fn analytic_transfer_functions() {
        // Companion form of (s + 2)³ (one SCC, a single defective Jordan block) in series with
        // a pure integrator chain 1/s²: G(s) = e^{−sτ} / ((s + 2)³ s²), against the formula.
        let n = 5;
        let mut a = Mat::<f64>::zeros(n, n);
        a[(0, 1)] = 1.0;
        a[(1, 2)] = 1.0;
        a[(2, 0)] = -8.0;
        a[(2, 1)] = -12.0;
        a[(2, 2)] = -6.0;
        a[(3, 0)] = 1.0; // ẋ₃ = x₀
        a[(4, 3)] = 1.0; // ẋ₄ = x₃
        let b = Mat::<f64>::from_fn(n, 1, |i, _| if i == 2 { 1.0 } else { 0.0 });
        let c = Mat::<f64>::from_fn(2, n, |o, j| match (o, j) {
            (0, 4) => 1.0,
            (1, 0) => 1.0,
            _ => 0.0,
        });
        let d = Mat::<f64>::zeros(2, 1);
        let tau = 0.02;
        let br = BlockResponse::new(a.as_ref(), b.as_ref(), c.as_ref(), d.as_ref(), &[tau, 0.0]);
        assert_eq!(br.block_sizes(), vec![3, 1, 1]);
        for &w in &[1e-3, 0.1, 1.0, 2.0, 30.0, 1e3] {
            let s = c64::new(0.0, w);
            let p3 = (s + 2.0) * (s + 2.0) * (s + 2.0);
            let g = br.eval(w);
            let e0 = c64::new(0.0, -w * tau).exp() / (p3 * s * s);
            let e1 = c64::new(1.0, 0.0) / p3;
            assert!((g[(0, 0)] - e0).norm() <= 1e-13 * e0.norm(), "w={w}");
            assert!((g[(1, 0)] - e1).norm() <= 1e-13 * e1.norm(), "w={w}");
        }
    }

    #[test]
    fn degenerate_shapes() {
        // No states: G = D (delayed).
        let e = Mat::<f64>::zeros(0, 0);
        let b = Mat::<f64>::zeros(0, 2);
        let c = Mat::<f64>::zeros(3, 0);
        let d = Mat::<f64>::from_fn(3, 2, |i, j| (i * 2 + j) as f64);
        let br = BlockResponse::new(
            e.as_ref(),
            b.as_ref(),
            c.as_ref(),
            d.as_ref(),
            &[0.0, 0.1, 0.0],
        );
        let g = br.eval(2.0);
        assert_eq!(g[(2, 1)], c64::new(5.0, 0.0));
        assert!((g[(1, 0)] - c64::new(0.0, -0.2).exp() * 2.0).norm() < 1e-15);
        // No inputs.
        let a = Mat::<f64>::identity(2, 2);
        let br = BlockResponse::new(
            a.as_ref(),
            Mat::<f64>::zeros(2, 0).as_ref(),
            Mat::<f64>::zeros(1, 2).as_ref(),
            Mat::<f64>::zeros(1, 0).as_ref(),
            &[0.0],
        );
        assert_eq!(br.eval(1.0).ncols(), 0);
    }

    /// Renames the states of a system by a random permutation.
    fn permuted(rng: &mut Rng, a0: &Mat<f64>, b0: &Mat<f64>, c0: &Mat<f64>, d: Mat<f64>) -> Built {
        let n = a0.nrows();
        let perm = rng.permutation(n);
        let mut a = Mat::<f64>::zeros(n, n);
        let mut b = Mat::<f64>::zeros(n, b0.ncols());
        let mut c = Mat::<f64>::zeros(c0.nrows(), n);
        for i in 0..n {
            for j in 0..n {
                a[(perm[i], perm[j])] = a0[(i, j)];
            }
            for k in 0..b0.ncols() {
                b[(perm[i], k)] = b0[(i, k)];
            }
            for o in 0..c0.nrows() {
                c[(o, perm[i])] = c0[(o, i)];
            }
        }
        Built {
            a,
            b,
            c,
            d,
            resonances: vec![],
        }
    }

    #[test]
    fn explicit_transforms_for_sparsely_coupled_large_block() {
        // 30 driven 1×1 blocks, each feeding one state of a 20-state SCC, which feeds 40 1×1
        // blocks through one state each; only those are observed. Folding the Hessenberg
        // basis into these couplings would densify them, so both transforms are explicit.
        let mut rng = Rng(2024);
        let (ns, k, nr) = (30, 20, 40);
        let n = ns + k + nr;
        let mut a = Mat::<f64>::zeros(n, n);
        for i in 0..ns {
            a[(i, i)] = -(1.0 + 0.3 * i as f64);
            a[(ns + (i * 7) % k, i)] = rng.sym();
        }
        for i in 0..k {
            for j in 0..k {
                if rng.unif() < 0.3 {
                    a[(ns + i, ns + j)] = rng.sym();
                }
            }
            a[(ns + i, ns + (i + 1) % k)] = 1.0;
            a[(ns + i, ns + i)] -= 2.0;
        }
        for r in 0..nr {
            a[(ns + k + r, ns + k + r)] = -(2.0 + r as f64);
            a[(ns + k + r, ns + r % k)] = 1.0 + rng.unif();
        }
        for (m, p) in [(4, 6), (6, 4)] {
            let b = Mat::<f64>::from_fn(n, m, |i, _| if i < ns { rng.sym() } else { 0.0 });
            let c = Mat::<f64>::from_fn(p, n, |_, j| {
                if j >= ns + k && rng.unif() < 0.5 {
                    rng.sym()
                } else {
                    0.0
                }
            });
            let d = Mat::<f64>::from_fn(p, m, |_, _| rng.sym());
            let sys = permuted(&mut rng, &a, &b, &c, d);
            let br = BlockResponse::new(
                sys.a.as_ref(),
                sys.b.as_ref(),
                sys.c.as_ref(),
                sys.d.as_ref(),
                &vec![0.0; p],
            );
            let big: Vec<&Block> = br.blocks.iter().filter(|b| b.k == k).collect();
            assert_eq!(big.len(), 1);
            // In the transposed orientation (m > p) the roles of feeders and readers swap;
            // the counts are symmetric here, so both sides are explicit either way.
            assert!(big[0].in_explicit && big[0].x.is_some(), "m={m} p={p}");
            let (worst, plain) = check(&sys, &vec![0.0; p], &frequencies(&[]), 1e-11);
            eprintln!(
                "explicit transforms (m={m}, p={p}): worst {worst:.2e} (plain LU {plain:.2e})"
            );
        }
    }

    #[test]
    fn wide_systems_take_the_generic_path() {
        // 17 inputs, 18 outputs: 17 propagated columns, padded to 20, a row stride of 40
        // (beyond the specialised widths).
        let mut rng = Rng(17);
        let sys = mixed_system(&mut rng, 17, 18);
        let br = BlockResponse::new(
            sys.a.as_ref(),
            sys.b.as_ref(),
            sys.c.as_ref(),
            sys.d.as_ref(),
            &[0.0; 18],
        );
        assert_eq!(2 * br.wp, 40);
        let (worst, plain) = check(&sys, &[0.0; 18], &frequencies(&sys.resonances), 1e-10);
        eprintln!("generic width: worst {worst:.2e} (plain LU {plain:.2e})");
    }

    #[test]
    fn vector_and_baseline_paths_agree_bitwise() {
        let mut rng = Rng(99);
        for (m, p) in [(7, 8), (2, 3), (11, 12), (5, 30)] {
            let sys = mixed_system(&mut rng, m, p);
            let delays: Vec<f64> = (0..p).map(|i| 0.01 * i as f64).collect();
            let br = BlockResponse::new(
                sys.a.as_ref(),
                sys.b.as_ref(),
                sys.c.as_ref(),
                sys.d.as_ref(),
                &delays,
            );
            let mut scratch = ResponseScratch::default();
            let (mut g1, mut g2) = (Mat::zeros(0, 0), Mat::zeros(0, 0));
            for &w in &frequencies(&sys.resonances) {
                br.eval_with(w, &mut g1, &mut scratch, true);
                br.eval_with(w, &mut g2, &mut scratch, false);
                for i in 0..p {
                    for j in 0..m {
                        assert_eq!(g1[(i, j)].re.to_bits(), g2[(i, j)].re.to_bits());
                        assert_eq!(g1[(i, j)].im.to_bits(), g2[(i, j)].im.to_bits());
                    }
                }
            }
        }
    }

    /// The n = 136 plant shape: one 30-block (rigid body + actuators), fifty lightly damped
    /// 2×2 flex blocks densely driven by the 30-block and the inputs, six 1×1 sensor filters
    /// fed by everything; m = 7, p = 8.
    fn plant136(rng: &mut Rng) -> Built {
        let mut blocks: Vec<Vec<Vec<f64>>> = Vec::new();
        let k = 30;
        let mut big = vec![vec![0.0; k]; k];
        for (i, row) in big.iter_mut().enumerate() {
            for v in row.iter_mut() {
                if rng.unif() < 0.4 {
                    *v = rng.sym();
                }
            }
            row[(i + 1) % k] = 1.0;
            row[i] -= 2.0 + 3.0 * rng.unif();
        }
        for row in big.iter_mut().skip(10) {
            for v in row.iter_mut() {
                *v *= 40.0;
            }
        }
        blocks.push(big);
        let mut res = Vec::new();
        for i in 0..50 {
            let wn = 5.0 * 1.07f64.powi(i);
            res.push(wn);
            blocks.push(to_vecs(mode2(rng, wn, 0.005)));
        }
        for _ in 0..6 {
            blocks.push(vec![vec![-(50.0 + 200.0 * rng.unif())]]);
        }
        let density = |bi: usize, bj: usize| -> f64 {
            if bi >= 51 || bj == 0 {
                1.0
            } else {
                0.0
            }
        };
        let mut sys = assemble(rng, &blocks, &density, 7, 8, &|_| 1.0, &|_| 1.0, res);
        sys.resonances.truncate(5);
        sys
    }

    #[test]
    fn plant_shape_n136_matches_dense_lu() {
        let mut rng = Rng(136);
        let sys = plant136(&mut rng);
        let br = BlockResponse::new(
            sys.a.as_ref(),
            sys.b.as_ref(),
            sys.c.as_ref(),
            sys.d.as_ref(),
            &[0.01; 8],
        );
        let mut sizes = br.block_sizes();
        sizes.sort_unstable();
        let mut expect = vec![1; 6];
        expect.extend([2; 50]);
        expect.push(30);
        assert_eq!(sizes, expect);
        let (worst, plain) = check(&sys, &[0.01; 8], &frequencies(&sys.resonances), 1e-10);
        eprintln!("n=136 plant: worst relative error {worst:.2e} (plain LU {plain:.2e})");
    }
}
