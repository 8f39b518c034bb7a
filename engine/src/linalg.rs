//! Small dense helpers shared by the model builders (3-vectors, 3×3 matrices, pseudo-inverse)
//! and the eigenvalue solver of the analyses.

use faer::{c64, Mat};

pub mod hqr;

/// `|Re z| + |Im z|`, the pivot size of LAPACK's complex LU: as good a pivot choice as the
/// modulus, without a hypot.
pub(crate) fn cabs1(z: c64) -> f64 {
    z.re.abs() + z.im.abs()
}

pub type V3 = [f64; 3];
pub type M3 = [[f64; 3]; 3];

pub fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub fn scale(k: f64, a: V3) -> V3 {
    [k * a[0], k * a[1], k * a[2]]
}

pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub fn mat_vec(m: &M3, v: V3) -> V3 {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

pub fn det3(m: &M3) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// Inverse by the adjugate; the caller guarantees a well-conditioned matrix (an inertia tensor
/// that passed the positive-definiteness check).
pub fn inv3(m: &M3) -> M3 {
    let d = det3(m);
    let c =
        |r0: usize, c0: usize, r1: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
    [
        [c(1, 1, 2, 2) / d, -c(0, 1, 2, 2) / d, c(0, 1, 1, 2) / d],
        [-c(1, 0, 2, 2) / d, c(0, 0, 2, 2) / d, -c(0, 0, 1, 2) / d],
        [c(1, 0, 2, 1) / d, -c(0, 0, 2, 1) / d, c(0, 0, 1, 1) / d],
    ]
}

/// Moore–Penrose pseudo-inverse of a full-row-rank wide matrix, B⁺ = Bᵀ(BBᵀ)⁻¹: the
/// minimum-norm effector command that produces a demanded effect. Returns `None` when BBᵀ
/// is singular (an axis no effector can reach).
pub fn right_pseudo_inverse(b: &Mat<f64>) -> Option<Mat<f64>> {
    let (r, c) = (b.nrows(), b.ncols());
    // BBᵀ is tiny (3×3 or 4×4 for mixing): Gauss–Jordan with partial pivoting on [BBᵀ | I],
    // stored flat (one allocation; this runs for every case of a sweep).
    let w = 2 * r;
    let mut g = vec![0.0; r * w];
    for i in 0..r {
        for j in 0..r {
            g[i * w + j] = (0..c).map(|k| b[(i, k)] * b[(j, k)]).sum();
        }
        g[i * w + r + i] = 1.0;
    }
    let scale = (0..r).map(|i| g[i * w + i].abs()).fold(0.0, f64::max);
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    for col in 0..r {
        let piv =
            (col..r).max_by(|&x, &y| g[x * w + col].abs().total_cmp(&g[y * w + col].abs()))?;
        // A pivot below 1e-12 of the largest diagonal entry: an axis no effector can reach.
        if g[piv * w + col].abs() <= 1e-12 * scale {
            return None;
        }
        if piv != col {
            for j in 0..w {
                g.swap(col * w + j, piv * w + j);
            }
        }
        let p = g[col * w + col];
        for j in 0..w {
            g[col * w + j] /= p;
        }
        for i in 0..r {
            if i != col {
                let f = g[i * w + col];
                if f != 0.0 {
                    for j in 0..w {
                        g[i * w + j] -= f * g[col * w + j];
                    }
                }
            }
        }
    }
    Some(Mat::from_fn(c, r, |i, j| {
        (0..r).map(|k| b[(k, i)] * g[k * w + r + j]).sum()
    }))
}

/// Balances `a` in place by a diagonal similarity D⁻¹AD with powers of 2 (exact in floating
/// point; B. N. Parlett and C. Reinsch, "Balancing a matrix for calculation of eigenvalues and
/// eigenvectors", Numer. Math. 13, 1969; LAPACK `dgebal`'s scaling, as numpy's `eigvals` does
/// it): each state's row and column norms are brought within a factor 2 of each other. The
/// model mixes states of very different scale (rigid-body angles, flex coordinates, actuator
/// and Padé states), and QR then converges in fewer sweeps and to a smaller backward error.
pub fn balance(a: &mut Mat<f64>) {
    let n = a.nrows();
    const RADIX: f64 = 2.0;
    // A pass that changes nothing ends it; 100 passes bound it whatever the data.
    for _ in 0..100 {
        let mut done = true;
        for i in 0..n {
            let (mut c, mut r) = (0.0f64, 0.0f64);
            for j in 0..n {
                if j != i {
                    c += a[(j, i)].abs();
                    r += a[(i, j)].abs();
                }
            }
            if !(c > 0.0 && r > 0.0 && c.is_finite() && r.is_finite()) {
                continue;
            }
            let s = c + r;
            let mut f = 1.0;
            while c < r / RADIX {
                f *= RADIX;
                c *= RADIX * RADIX;
            }
            while c > r * RADIX {
                f /= RADIX;
                c /= RADIX * RADIX;
            }
            if (c + r) / f < 0.95 * s {
                done = false;
                for j in 0..n {
                    a[(i, j)] /= f;
                }
                for j in 0..n {
                    a[(j, i)] *= f;
                }
            }
        }
        if done {
            break;
        }
    }
}

/// Up to this size [`eigenvalues`] reduces to Hessenberg form itself ([`hessenberg_unblocked`]):
/// the closed loops of the rigid-body model (~14 states) are too small for a blocked
/// reduction's set-up to pay.
const SMALL_HESSENBERG: usize = 32;

/// Upper Hessenberg form of the column-major n×n `a`, in place, by Householder reflections
/// applied one at a time from both sides (LAPACK's unblocked `dgehd2`; backward stable, like
/// the blocked form). Entries below the subdiagonal are left zero.
fn hessenberg_unblocked(a: &mut [f64], n: usize) {
    debug_assert_eq!(a.len(), n * n);
    let mut v = vec![0.0; n];
    let mut w = vec![0.0; n];
    for k in 0..n.saturating_sub(2) {
        // The reflector H = I − τ·v·vᵀ that maps x = a[k+1.., k] onto α·e₁.
        let x = &a[k * n + k + 1..(k + 1) * n];
        let m = x.len();
        let scale = x.iter().fold(0.0f64, |s, v| s.max(v.abs()));
        if x[1..].iter().all(|&v| v == 0.0) {
            continue; // already reduced (otherwise an entry is nonzero, and scale > 0)
        }
        let norm = scale
            * x.iter()
                .map(|&v| (v / scale) * (v / scale))
                .sum::<f64>()
                .sqrt();
        let x0 = x[0];
        let alpha = if x0 >= 0.0 { -norm } else { norm };
        let v = &mut v[..m];
        v.copy_from_slice(x);
        v[0] = x0 - alpha;
        // τ = 2 / vᵀv, with vᵀv = 2α(α − x₀).
        let tau = 1.0 / (alpha * (alpha - x0));
        // From the left, on rows k+1.. of the columns right of k (column k becomes α·e₁).
        a[k * n + k + 1] = alpha;
        a[k * n + k + 2..(k + 1) * n]
            .iter_mut()
            .for_each(|e| *e = 0.0);
        for j in k + 1..n {
            let col = &mut a[j * n + k + 1..(j + 1) * n];
            let s = tau * col.iter().zip(v.iter()).map(|(c, v)| c * v).sum::<f64>();
            col.iter_mut().zip(v.iter()).for_each(|(c, v)| *c -= s * v);
        }
        // From the right, on every row of columns k+1..: A ← A − τ·(A·v)·vᵀ.
        w.iter_mut().for_each(|e| *e = 0.0);
        for (i, &vi) in v.iter().enumerate() {
            let col = &a[(k + 1 + i) * n..(k + 2 + i) * n];
            w.iter_mut().zip(col).for_each(|(w, c)| *w += vi * c);
        }
        for (i, &vi) in v.iter().enumerate() {
            let f = tau * vi;
            let col = &mut a[(k + 1 + i) * n..(k + 2 + i) * n];
            col.iter_mut().zip(w.iter()).for_each(|(c, w)| *c -= f * w);
        }
    }
}

/// Eigenvalues of a real square matrix by balancing ([`balance`]), Hessenberg reduction
/// (faer's, or [`hessenberg_unblocked`] up to 32 states) and the unblocked Francis
/// double-shift QR of LAPACK's `dlahqr` ([`hqr::hessenberg_eigenvalues`]), which gives up with
/// `NoConvergence` after 30·max(10, n) iterations. faer's default path for n ≥ 75 uses
/// aggressive early deflation, whose eigenvalue-ordering loop was seen to cycle forever on
/// dispersed closed loops of this model; a sweep must never hang on one case, so every
/// eigenvalue problem of the engine goes through here. Non-finite entries are rejected up front.
pub fn eigenvalues(
    a: faer::MatRef<'_, f64>,
) -> Result<Vec<faer::c64>, faer::linalg::evd::EvdError> {
    eigenvalues_reducing(a, SMALL_HESSENBERG)
}

/// [`eigenvalues`] with the unblocked Hessenberg reduction at every size: the operations, in
/// order, of the GPU's kernel (`kernels/shaders/eigenvalues.wgsl`), for checking it. Above
/// 32 states it costs more than faer's blocked reduction (357 M instructions per full flex
/// case against 309 M), so the CPU path does not use it there.
pub fn eigenvalues_unblocked(
    a: faer::MatRef<'_, f64>,
) -> Result<Vec<faer::c64>, faer::linalg::evd::EvdError> {
    eigenvalues_reducing(a, usize::MAX)
}

/// [`eigenvalues`], reducing to Hessenberg form with [`hessenberg_unblocked`] up to
/// `unblocked_up_to` states and with faer's blocked reduction above.
fn eigenvalues_reducing(
    a: faer::MatRef<'_, f64>,
    unblocked_up_to: usize,
) -> Result<Vec<faer::c64>, faer::linalg::evd::EvdError> {
    use faer::dyn_stack::{MemBuffer, MemStack};
    use faer::linalg::evd::{hessenberg, EvdError};
    use faer::{Par, Spec};
    let n = a.nrows();
    assert_eq!(n, a.ncols(), "eigenvalues of a non-square matrix");
    if n == 0 {
        return Ok(Vec::new());
    }
    for j in 0..n {
        for i in 0..n {
            if !a[(i, j)].is_finite() {
                return Err(EvdError::NoConvergence);
            }
        }
    }
    let mut h = a.to_owned();
    balance(&mut h);
    if n > unblocked_up_to {
        let bs = faer::linalg::qr::no_pivoting::factor::recommended_block_size::<f64>(n - 1, n - 1);
        let mut householder = Mat::<f64>::zeros(bs, n - 1);
        let params: hessenberg::HessenbergParams = faer::Auto::<f64>::auto();
        let params = Spec::new(params);
        let req = hessenberg::hessenberg_in_place_scratch::<f64>(n, bs, Par::Seq, params);
        hessenberg::hessenberg_in_place(
            h.as_mut(),
            householder.as_mut(),
            Par::Seq,
            MemStack::new(&mut MemBuffer::new(req)),
            params,
        );
    }
    // Column-major, contiguous (entries below the subdiagonal hold the reflectors, which
    // the QR ignores).
    let mut flat = Vec::with_capacity(n * n);
    for j in 0..n {
        flat.extend((0..n).map(|i| h[(i, j)]));
    }
    if n <= unblocked_up_to {
        hessenberg_unblocked(&mut flat, n);
    }
    let ev = hqr::hessenberg_eigenvalues(&mut flat, n).ok_or(EvdError::NoConvergence)?;
    Ok(ev
        .into_iter()
        .map(|(re, im)| faer::c64::new(re, im))
        .collect())
}
