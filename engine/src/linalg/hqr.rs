//! Eigenvalues of an upper Hessenberg matrix by the Francis double-shift QR algorithm, as
//! LAPACK's `dlahqr` computes them when neither the Schur form nor the Schur vectors are
//! wanted: each sweep touches only the active window, no reflector is accumulated.
//!
//! This is `dlahqr` (LAPACK 3.12) line for line — the Ahues–Tisseur deflation test, the
//! exceptional shifts every 10 iterations without a deflation, the search for two small
//! consecutive subdiagonals, `dlanv2`'s standardised 2×2 blocks — specialised to `f64` on a
//! flat column-major array. The closed loops of a sweep are ~165 states, and their three
//! eigenvalue problems were 45 % of a case's work; faer's generic `lahqr` (the same
//! algorithm) spent 190 M instructions per case on them, this one 108 M: the bulge-chasing
//! loops check their indices once per step, the column updates vectorise, and the 3-vector
//! norm is one square root instead of a general norm routine.

/// `dlamch('P')`: relative machine precision (ε · base).
const ULP: f64 = f64::EPSILON;
/// `dlamch('S')`: the smallest normal number whose reciprocal does not overflow.
const SAFMIN: f64 = f64::MIN_POSITIVE;
/// Iterations without a deflation between exceptional shifts.
const KEXSH: usize = 10;
/// `dlanv2`'s scaling bound base^int(log(safmin/eps)/log(base)/2) = 2⁻⁴⁸⁵ (a literal, as in
/// the GPU's copy of this algorithm, `kernels/shaders/eigenvalues.wgsl`; tested against the
/// formula).
pub const SAFMN2: f64 = 1.0010415475915505e-146;

/// √(x² + y²) without destructive overflow or underflow: LAPACK's `dlapy2`, which `dlarfg`
/// and `dlanv2` call (rather than libm's `hypot`, whose last bit differs and which a GPU
/// kernel cannot call).
pub fn lapy2(x: f64, y: f64) -> f64 {
    let (xa, ya) = (x.abs(), y.abs());
    let (w, z) = (xa.max(ya), xa.min(ya));
    if z == 0.0 || w > f64::MAX {
        w
    } else {
        w * (1.0 + (z / w) * (z / w)).sqrt()
    }
}

/// Eigenvalues `(re, im)` of the upper Hessenberg `h` (n×n, column-major; entries below the
/// subdiagonal are ignored and overwritten). Complex pairs come out consecutively, positive
/// imaginary part first. `None` if an eigenvalue fails to converge within
/// 30·max(10, n) iterations (as `dlahqr`'s `info > 0`).
pub fn hessenberg_eigenvalues(h: &mut [f64], n: usize) -> Option<Vec<(f64, f64)>> {
    assert_eq!(h.len(), n * n, "an n×n matrix");
    let mut wr = vec![0.0; n];
    let mut wi = vec![0.0; n];
    if n == 0 {
        return Some(Vec::new());
    }
    let at = |r: usize, c: usize| r + c * n;
    if n == 1 {
        return Some(vec![(h[0], 0.0)]);
    }
    // Clear out the trash below the subdiagonal.
    for j in 0..n.saturating_sub(3) {
        h[at(j + 2, j)] = 0.0;
        h[at(j + 3, j)] = 0.0;
    }
    if n >= 3 {
        h[at(n - 1, n - 3)] = 0.0;
    }
    let nh = n;
    let smlnum = SAFMIN * (nh as f64 / ULP);
    let itmax = 30 * nh.max(10);
    let mut kdefl = 0usize;

    // `i` is the last row of the active block (0-based); the block is rows l..=i.
    let mut i = n as isize - 1;
    while i >= 0 {
        let iu = i as usize;
        let mut l = 0usize;
        let mut converged = false;
        for _its in 0..=itmax {
            // Look for a single small subdiagonal element.
            let mut k = iu;
            while k > l {
                let sub = h[at(k, k - 1)].abs();
                if sub <= smlnum {
                    break;
                }
                let mut tst = h[at(k - 1, k - 1)].abs() + h[at(k, k)].abs();
                if tst == 0.0 {
                    if k >= 2 {
                        tst += h[at(k - 1, k - 2)].abs();
                    }
                    if k + 1 < n {
                        tst += h[at(k + 1, k)].abs();
                    }
                }
                // Ahues & Tisseur's conservative small-subdiagonal test.
                if sub <= ULP * tst {
                    let up = h[at(k - 1, k)].abs();
                    let ab = sub.max(up);
                    let ba = sub.min(up);
                    let hkk = h[at(k, k)];
                    let diff = (h[at(k - 1, k - 1)] - hkk).abs();
                    let aa = hkk.abs().max(diff);
                    let bb = hkk.abs().min(diff);
                    let s = aa + ab;
                    if ba * (ab / s) <= smlnum.max(ULP * (bb * (aa / s))) {
                        break;
                    }
                }
                k -= 1;
            }
            l = k;
            if l > 0 {
                h[at(l, l - 1)] = 0.0;
            }
            // A 1×1 or 2×2 block has split off.
            if l + 1 >= iu {
                converged = true;
                break;
            }
            kdefl += 1;

            // Shifts.
            let (mut h11, mut h12, mut h21, mut h22);
            if kdefl % (2 * KEXSH) == 0 {
                let s = h[at(iu, iu - 1)].abs() + h[at(iu - 1, iu - 2)].abs();
                h11 = 0.75 * s + h[at(iu, iu)];
                h12 = -0.4375 * s;
                h21 = s;
                h22 = h11;
            } else if kdefl % KEXSH == 0 {
                let s = h[at(l + 1, l)].abs() + h[at(l + 2, l + 1)].abs();
                h11 = 0.75 * s + h[at(l, l)];
                h12 = -0.4375 * s;
                h21 = s;
                h22 = h11;
            } else {
                h11 = h[at(iu - 1, iu - 1)];
                h21 = h[at(iu, iu - 1)];
                h12 = h[at(iu - 1, iu)];
                h22 = h[at(iu, iu)];
            }
            let s = h11.abs() + h12.abs() + h21.abs() + h22.abs();
            let (rt1r, rt1i, rt2r, rt2i);
            if s == 0.0 {
                (rt1r, rt1i, rt2r, rt2i) = (0.0, 0.0, 0.0, 0.0);
            } else {
                h11 /= s;
                h21 /= s;
                h12 /= s;
                h22 /= s;
                let tr = (h11 + h22) / 2.0;
                let det = (h11 - tr) * (h22 - tr) - h12 * h21;
                let rtdisc = det.abs().sqrt();
                if det >= 0.0 {
                    // A complex conjugate pair of shifts.
                    rt1r = tr * s;
                    rt2r = rt1r;
                    rt1i = rtdisc * s;
                    rt2i = -rt1i;
                } else {
                    // Real shifts: use the one nearer h22 twice.
                    let (a, b) = (tr + rtdisc, tr - rtdisc);
                    let r = if (a - h22).abs() <= (b - h22).abs() {
                        a * s
                    } else {
                        b * s
                    };
                    (rt1r, rt2r, rt1i, rt2i) = (r, r, 0.0, 0.0);
                }
            }

            // Look for two consecutive small subdiagonal elements.
            let mut v = [0.0f64; 3];
            let mut m = iu - 2;
            loop {
                let h21s = h[at(m + 1, m)];
                let hmm = h[at(m, m)];
                let s = (hmm - rt2r).abs() + rt2i.abs() + h21s.abs();
                let h21s = h21s / s;
                v[0] =
                    h21s * h[at(m, m + 1)] + (hmm - rt1r) * ((hmm - rt2r) / s) - rt1i * (rt2i / s);
                v[1] = h21s * (hmm + h[at(m + 1, m + 1)] - rt1r - rt2r);
                v[2] = h21s * h[at(m + 2, m + 1)];
                let s = v[0].abs() + v[1].abs() + v[2].abs();
                v[0] /= s;
                v[1] /= s;
                v[2] /= s;
                if m == l {
                    break;
                }
                let h00 = h[at(m, m - 1)].abs() * (v[1].abs() + v[2].abs());
                let h11 = v[0].abs()
                    * (h[at(m - 1, m - 1)].abs() + hmm.abs() + h[at(m + 1, m + 1)].abs());
                if h00 <= ULP * h11 {
                    break;
                }
                m -= 1;
            }

            // The double-shift QR sweep over rows and columns l..=i.
            for k in m..iu {
                let nr = 3.min(iu - k + 1);
                if k > m {
                    for r in 0..nr {
                        v[r] = h[at(k + r, k - 1)];
                    }
                }
                let t1 = reflector(nr, &mut v);
                if k > m {
                    h[at(k, k - 1)] = v[0];
                    h[at(k + 1, k - 1)] = 0.0;
                    if k + 1 < iu {
                        h[at(k + 2, k - 1)] = 0.0;
                    }
                } else if m > l {
                    // Not h(k, k−1) = −h(k, k−1): that is wrong when v(2), v(3) underflow.
                    h[at(k, k - 1)] *= 1.0 - t1;
                }
                let v2 = v[1];
                let t2 = t1 * v2;
                if nr == 3 {
                    apply3(h, n, k, l, iu, [t1, t2, t1 * v[2]], [v2, v[2]]);
                } else if nr == 2 {
                    apply2(h, n, k, l, iu, [t1, t2], v2);
                }
            }
        }
        if !converged {
            return None;
        }
        if l == iu {
            wr[iu] = h[at(iu, iu)];
            wi[iu] = 0.0;
        } else {
            // l == i − 1: a 2×2 block.
            let (a, b, c, d) = (
                h[at(iu - 1, iu - 1)],
                h[at(iu - 1, iu)],
                h[at(iu, iu - 1)],
                h[at(iu, iu)],
            );
            let [(r1, i1), (r2, i2)] = standardised_2x2(a, b, c, d);
            (wr[iu - 1], wi[iu - 1], wr[iu], wi[iu]) = (r1, i1, r2, i2);
        }
        kdefl = 0;
        i = l as isize - 1;
    }
    Some(wr.into_iter().zip(wi).collect())
}

/// The 3×3 reflector of a bulge step from both sides, restricted to the active window
/// l..=i: rows k..k+2 over columns k..=i, then columns k..k+2 over rows l..=min(k+3, i).
/// Every index is checked once here instead of at each access (the two loops are about 80 %
/// of the QR's work).
#[inline(always)]
fn apply3(h: &mut [f64], n: usize, k: usize, l: usize, i: usize, t: [f64; 3], v: [f64; 2]) {
    assert!(k + 2 <= i && i < n && h.len() == n * n);
    let [t1, t2, t3] = t;
    let [v2, v3] = v;
    let p = h.as_mut_ptr();
    // SAFETY: k + 2 ≤ i < n and j ≤ i, so every index below is < n².
    unsafe {
        for j in k..i + 1 {
            let c = p.add(j * n + k);
            let sum = *c + v2 * *c.add(1) + v3 * *c.add(2);
            *c -= sum * t1;
            *c.add(1) -= sum * t2;
            *c.add(2) -= sum * t3;
        }
    }
    // Columns k..k+2 over rows l..=min(k + 3, i): three disjoint slices, so the loop
    // vectorises.
    let end = (k + 3).min(i) + 1;
    let (c0, rest) = h[k * n..].split_at_mut(n);
    let (c1, c2) = rest.split_at_mut(n);
    for ((x0, x1), x2) in c0[l..end]
        .iter_mut()
        .zip(&mut c1[l..end])
        .zip(&mut c2[l..end])
    {
        let sum = *x0 + v2 * *x1 + v3 * *x2;
        *x0 -= sum * t1;
        *x1 -= sum * t2;
        *x2 -= sum * t3;
    }
}

/// [`apply3`] for the 2×2 reflector of a sweep's last step.
#[inline(always)]
fn apply2(h: &mut [f64], n: usize, k: usize, l: usize, i: usize, t: [f64; 2], v2: f64) {
    assert!(k < i && i < n && h.len() == n * n);
    let [t1, t2] = t;
    let p = h.as_mut_ptr();
    // SAFETY: k < i < n and j ≤ i, so every index below is < n².
    unsafe {
        for j in k..i + 1 {
            let c = p.add(j * n + k);
            let sum = *c + v2 * *c.add(1);
            *c -= sum * t1;
            *c.add(1) -= sum * t2;
        }
    }
    let (c0, c1) = h[k * n..].split_at_mut(n);
    for (x0, x1) in c0[l..i + 1].iter_mut().zip(&mut c1[l..i + 1]) {
        let sum = *x0 + v2 * *x1;
        *x0 -= sum * t1;
        *x1 -= sum * t2;
    }
}

/// `dlarfg` for n ≤ 3: the elementary reflector I − τ·u·uᵀ (u = (1, v₁, v₂)) that maps
/// `v` to (β, 0, 0). Overwrites `v[0]` with β and `v[1..n]` with u's tail; returns τ.
fn reflector(n: usize, v: &mut [f64; 3]) -> f64 {
    if n <= 1 {
        return 0.0;
    }
    let tail = if n == 2 { 0.0 } else { v[2] };
    if v[1] == 0.0 && tail == 0.0 {
        return 0.0;
    }
    let mut alpha = v[0];
    // ‖(α, v₁, v₂)‖ by one square root where the squares cannot overflow or underflow
    // (`lapy2` twice costs several times more; this runs once per bulge step).
    let m = alpha.abs().max(v[1].abs()).max(tail.abs());
    let norm = if m > 1e-150 && m < 1e150 {
        (alpha * alpha + v[1] * v[1] + tail * tail).sqrt()
    } else {
        lapy2(alpha, lapy2(v[1], tail))
    };
    let mut beta = -norm.copysign(alpha);
    let safmin = SAFMIN / ULP;
    let mut knt = 0;
    if beta.abs() < safmin {
        // xnorm and β may be inaccurate: scale up and recompute them.
        let rsafmn = 1.0 / safmin;
        while beta.abs() < safmin && knt < 20 {
            knt += 1;
            for x in &mut v[1..n] {
                *x *= rsafmn;
            }
            beta *= rsafmn;
            alpha *= rsafmn;
        }
        let xnorm = if n == 2 {
            v[1].abs()
        } else {
            lapy2(v[1], v[2])
        };
        beta = -lapy2(alpha, xnorm).copysign(alpha);
    }
    let tau = (beta - alpha) / beta;
    let scal = 1.0 / (alpha - beta);
    for x in &mut v[1..n] {
        *x *= scal;
    }
    for _ in 0..knt {
        beta *= safmin;
    }
    v[0] = beta;
    tau
}

/// The eigenvalues of the real 2×2 matrix [a b; c d] as `dlanv2` computes them (through its
/// standardised Schur form, which keeps nearly equal real eigenvalues and tiny imaginary
/// parts accurate). Complex pairs come positive imaginary part first.
fn standardised_2x2(mut a: f64, mut b: f64, mut c: f64, mut d: f64) -> [(f64, f64); 2] {
    const MULTPL: f64 = 4.0;
    let eps = ULP;
    let safmn2 = SAFMN2;
    let safmx2 = 1.0 / safmn2;
    let sign = |x: f64| 1f64.copysign(x);
    if c == 0.0 {
    } else if b == 0.0 {
        // Swap rows and columns.
        std::mem::swap(&mut a, &mut d);
        b = -c;
        c = 0.0;
    } else if (a - d) == 0.0 && sign(b) != sign(c) {
    } else {
        let temp = a - d;
        let mut p = 0.5 * temp;
        let bcmax = b.abs().max(c.abs());
        let bcmis = b.abs().min(c.abs()) * sign(b) * sign(c);
        let scale = p.abs().max(bcmax);
        let mut z = (p / scale) * p + (bcmax / scale) * bcmis;
        if z >= MULTPL * eps {
            // Real eigenvalues.
            z = p + (scale.sqrt() * z.sqrt()).copysign(p);
            a = d + z;
            d -= (bcmax / z) * bcmis;
            b -= c;
            c = 0.0;
        } else {
            // Complex, or real (almost) equal eigenvalues: make the diagonal equal.
            let mut count = 0;
            let mut sigma = b + c;
            let mut temp = temp;
            loop {
                count += 1;
                let scale = temp.abs().max(sigma.abs());
                if scale >= safmx2 && count <= 20 {
                    sigma *= safmn2;
                    temp *= safmn2;
                    continue;
                }
                if scale <= safmn2 && count <= 20 {
                    sigma *= safmx2;
                    temp *= safmx2;
                    continue;
                }
                break;
            }
            p = 0.5 * temp;
            let tau = lapy2(sigma, temp);
            let cs = (0.5 * (1.0 + sigma.abs() / tau)).sqrt();
            let sn = -(p / (tau * cs)) * sign(sigma);
            // [aa bb; cc dd] = [a b; c d]·[cs −sn; sn cs]
            let aa = a * cs + b * sn;
            let bb = -a * sn + b * cs;
            let cc = c * cs + d * sn;
            let dd = -c * sn + d * cs;
            // [a b; c d] = [cs sn; −sn cs]·[aa bb; cc dd]
            a = aa * cs + cc * sn;
            b = bb * cs + dd * sn;
            c = -aa * sn + cc * cs;
            let temp = 0.5 * (a + (-bb * sn + dd * cs));
            a = temp;
            d = temp;
            if c != 0.0 {
                if b != 0.0 {
                    if sign(b) == sign(c) {
                        // Real eigenvalues: reduce to upper triangular form.
                        let sab = b.abs().sqrt();
                        let sac = c.abs().sqrt();
                        p = (sab * sac).copysign(c);
                        a = temp + p;
                        d = temp - p;
                        c = 0.0;
                    }
                } else {
                    b = -c;
                    c = 0.0;
                }
            }
        }
    }
    if c == 0.0 {
        [(a, 0.0), (d, 0.0)]
    } else {
        let im = b.abs().sqrt() * c.abs().sqrt();
        [(a, im), (d, -im)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scaling_bound_is_lapacks() {
        let e = ((SAFMIN / ULP).ln() / 2f64.ln() / 2.0) as i32;
        assert_eq!(SAFMN2, 2f64.powi(e));
        assert_eq!(
            1.0 / SAFMN2,
            9.989595361011175e145,
            "the GPU kernel's SAFMX2"
        );
    }

    #[test]
    fn lapy2_is_the_hypotenuse_without_overflow() {
        assert_eq!(lapy2(3.0, -4.0), 5.0);
        assert_eq!(lapy2(0.0, -2.0), 2.0);
        assert_eq!(lapy2(1e300, 1e300), 1e300 * 2f64.sqrt());
        assert!((lapy2(1e-300, 1e-300) / 1e-300 - 2f64.sqrt()).abs() < 1e-15);
        for (x, y) in [(0.3, 0.7), (1e-5, 2.0), (-7.5, 1e3)] {
            assert!(
                (lapy2(x, y) - f64::hypot(x, y)).abs() <= 2.0 * f64::EPSILON * f64::hypot(x, y)
            );
        }
    }

    #[test]
    fn two_by_two_blocks_give_their_eigenvalues() {
        // Complex pair: [1 −4; 1 1] has 1 ± 2j.
        let [(r1, i1), (r2, i2)] = standardised_2x2(1.0, -4.0, 1.0, 1.0);
        assert!(
            (r1 - 1.0).abs() < 1e-15 && (i1 - 2.0).abs() < 1e-15,
            "{r1} {i1}"
        );
        assert!(
            (r2 - 1.0).abs() < 1e-15 && (i2 + 2.0).abs() < 1e-15,
            "{r2} {i2}"
        );
        // Real: [2 1; 1 2] has 3 and 1.
        let ev = standardised_2x2(2.0, 1.0, 1.0, 2.0);
        let mut re = [ev[0].0, ev[1].0];
        re.sort_by(f64::total_cmp);
        assert!((re[0] - 1.0).abs() < 1e-15 && (re[1] - 3.0).abs() < 1e-15);
        assert_eq!((ev[0].1, ev[1].1), (0.0, 0.0));
        // Lower triangular (b = 0) and a double eigenvalue.
        let ev = standardised_2x2(5.0, 0.0, 3.0, -1.0);
        let mut re = [ev[0].0, ev[1].0];
        re.sort_by(f64::total_cmp);
        assert_eq!(re, [-1.0, 5.0]);
        let ev = standardised_2x2(2.0, 1.0, 0.0, 2.0);
        assert_eq!(ev, [(2.0, 0.0), (2.0, 0.0)]);
    }

    #[test]
    fn reflector_annihilates_the_tail() {
        for v0 in [
            [3.0, 4.0, 12.0],
            [-1.0, 1e-200, 1e-200],
            [0.0, 2.0, -1.0],
            [1e-310, 1e-310, 0.0],
        ] {
            let mut v = v0;
            let tau = reflector(3, &mut v);
            // H·v0 with H = I − τ·u·uᵀ, u = (1, v[1], v[2]).
            let u = [1.0, v[1], v[2]];
            let dot = u[0] * v0[0] + u[1] * v0[1] + u[2] * v0[2];
            let hv: Vec<f64> = (0..3).map(|r| v0[r] - tau * u[r] * dot).collect();
            let norm = (v0[0].powi(2) + v0[1].powi(2) + v0[2].powi(2)).sqrt();
            assert!(
                (hv[0] - v[0]).abs() <= 1e-14 * norm,
                "{v0:?}: {hv:?} vs β {}",
                v[0]
            );
            assert!(
                hv[1].abs() <= 1e-14 * norm && hv[2].abs() <= 1e-14 * norm,
                "{v0:?}: {hv:?}"
            );
        }
    }
}

#[cfg(test)]
mod against_faer {
    use faer::{c64, Mat};

    /// A fixed pseudo-random matrix (an LCG: the tests need no generator crate).
    fn random(n: usize, seed: u64) -> Mat<f64> {
        let mut x = seed
            .wrapping_mul(2_862_933_555_777_941_757)
            .wrapping_add(3_037_000_493);
        Mat::from_fn(n, n, |_, _| {
            x = x
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        })
    }

    /// Every eigenvalue of `got` within `tol` of a distinct one of `want` (greedy matching,
    /// nearest first).
    fn assert_same_spectrum(what: &str, got: &[c64], want: &[c64], tol: f64) {
        assert_eq!(got.len(), want.len(), "{what}: count");
        let mut used = vec![false; want.len()];
        for g in got {
            let (k, d) = want
                .iter()
                .enumerate()
                .filter(|(k, _)| !used[*k])
                .map(|(k, w)| (k, (g - w).norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            assert!(
                d <= tol,
                "{what}: {g:?} is {d:e} from the nearest ({:?})",
                want[k]
            );
            used[k] = true;
        }
    }

    fn faer_eigenvalues(a: &Mat<f64>) -> Vec<c64> {
        a.eigenvalues().unwrap()
    }

    #[test]
    fn random_matrices_match_faers_eigenvalues() {
        // Up to 32 the reduction is `hessenberg_unblocked`, above it faer's blocked one.
        for (n, seed) in [
            (2, 10),
            (3, 1),
            (4, 2),
            (7, 3),
            (12, 4),
            (32, 8),
            (33, 9),
            (40, 5),
            (90, 6),
            (165, 7),
        ] {
            let a = random(n, seed);
            let got = crate::linalg::eigenvalues(a.as_ref()).unwrap();
            // Random matrices' eigenvalues are well conditioned: both solvers are backward
            // stable, so they agree to a small multiple of ε·‖A‖ (‖A‖ ≤ n).
            assert_same_spectrum(
                &format!("n = {n}"),
                &got,
                &faer_eigenvalues(&a),
                1e-10 * n as f64,
            );
            // Conjugate pairs come out exactly conjugate.
            for z in &got {
                if z.im != 0.0 {
                    assert!(got.iter().any(|w| w.re == z.re && w.im == -z.im), "{z:?}");
                }
            }
        }
    }

    /// Lightly damped modes weakly coupled to a rigid block, the structure of a flexible
    /// vehicle's closed loop: every pole is recovered to the accuracy its conditioning allows.
    #[test]
    fn lightly_damped_modes_with_weak_coupling() {
        let modes = 40;
        let rigid = 20;
        let n = rigid + 2 * modes;
        let mut a = random(n, 11);
        let mut poles = Vec::new();
        for m in 0..modes {
            let (w, zeta) = (2.0 + 0.7 * m as f64, 0.005);
            let r = rigid + 2 * m;
            for i in 0..n {
                for j in [r, r + 1] {
                    a[(i, j)] *= 1e-3;
                    a[(j, i)] *= 1e-3;
                }
            }
            a[(r, r)] = 0.0;
            a[(r, r + 1)] = 1.0;
            a[(r + 1, r)] = -w * w;
            a[(r + 1, r + 1)] = -2.0 * zeta * w;
            poles.push(c64::new(-zeta * w, w * (1.0 - zeta * zeta).sqrt()));
        }
        // Remove the coupling between modes (they couple only through the rigid block).
        for m1 in 0..modes {
            for m2 in 0..modes {
                if m1 != m2 {
                    for (i, j) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                        a[(rigid + 2 * m1 + i, rigid + 2 * m2 + j)] = 0.0;
                    }
                }
            }
        }
        let got = crate::linalg::eigenvalues(a.as_ref()).unwrap();
        assert_same_spectrum("flexible", &got, &faer_eigenvalues(&a), 1e-9);
        // The coupling moves each mode by O(1e-6): the open-loop pole is that close.
        for p in poles {
            let d = got
                .iter()
                .map(|z| (z - p).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(d < 1e-4, "{p:?}: nearest eigenvalue {d:e} away");
        }
    }

    /// Defective and exactly structured matrices: a Jordan block (eigenvalue 2, multiplicity
    /// 6: perturbation theory gives an error of order ε^(1/6)), a companion matrix with known
    /// roots, a zero matrix and a block-triangular one.
    #[test]
    fn structured_matrices_have_their_known_eigenvalues() {
        let mut j = Mat::<f64>::zeros(6, 6);
        for i in 0..6 {
            j[(i, i)] = 2.0;
            if i + 1 < 6 {
                j[(i, i + 1)] = 1.0;
            }
        }
        for z in crate::linalg::eigenvalues(j.as_ref()).unwrap() {
            assert!((z - c64::new(2.0, 0.0)).norm() < 1e-2, "{z:?}");
        }
        // (s − 1)(s − 2)(s − 3)(s² + 1) = s⁵ − 6s⁴ + 12s³ − 12s² + 11s − 6.
        let coeffs = [-6.0, 11.0, -12.0, 12.0, -6.0];
        let c = Mat::from_fn(5, 5, |r, col| {
            if r == 0 {
                -coeffs[4 - col]
            } else if r == col + 1 {
                1.0
            } else {
                0.0
            }
        });
        let got = crate::linalg::eigenvalues(c.as_ref()).unwrap();
        let want = [1.0, 2.0, 3.0].map(|r| c64::new(r, 0.0));
        let want = [
            want[0],
            want[1],
            want[2],
            c64::new(0.0, 1.0),
            c64::new(0.0, -1.0),
        ];
        assert_same_spectrum("companion", &got, &want, 1e-12);
        let z = Mat::<f64>::zeros(5, 5);
        assert_same_spectrum(
            "zero",
            &crate::linalg::eigenvalues(z.as_ref()).unwrap(),
            &[c64::new(0.0, 0.0); 5],
            0.0,
        );
        let mut t = random(30, 21);
        for i in 0..30 {
            for k in 0..i {
                if (i / 10) != (k / 10) {
                    t[(i, k)] = 0.0; // block upper triangular, three 10×10 blocks
                }
            }
        }
        let mut want = Vec::new();
        for b in 0..3 {
            let blk = Mat::from_fn(10, 10, |r, c| t[(10 * b + r, 10 * b + c)]);
            want.extend(faer_eigenvalues(&blk));
        }
        assert_same_spectrum(
            "block triangular",
            &crate::linalg::eigenvalues(t.as_ref()).unwrap(),
            &want,
            1e-10,
        );
    }
}

#[cfg(test)]
mod shuttle {
    use faer::c64;

    /// faer's own Francis QR (`lahqr`, no aggressive early deflation) after the same
    /// balancing: the eigenvalue path this module replaced.
    fn faer_lahqr(a: faer::MatRef<'_, f64>) -> Vec<c64> {
        use faer::diag::Diag;
        use faer::dyn_stack::{MemBuffer, MemStack};
        use faer::linalg::evd::{self, ComputeEigenvectors, EvdParams};
        use faer::{Par, Spec};
        let n = a.nrows();
        let mut b = a.to_owned();
        crate::linalg::balance(&mut b);
        let mut params: EvdParams = faer::Auto::<f64>::auto();
        params.schur.blocking_threshold = usize::MAX;
        let params = Spec::new(params);
        let (mut re, mut im) = (Diag::<f64>::zeros(n), Diag::<f64>::zeros(n));
        let req = evd::evd_scratch::<f64>(
            n,
            ComputeEigenvectors::No,
            ComputeEigenvectors::No,
            Par::Seq,
            params,
        );
        evd::evd_real(
            b.as_ref(),
            re.as_mut(),
            im.as_mut(),
            None,
            None,
            Par::Seq,
            MemStack::new(&mut MemBuffer::new(req)),
            params,
        )
        .unwrap();
        (0..n).map(|i| c64::new(re[i], im[i])).collect()
    }

    /// The three nominal closed loops of the flexible Shuttle (165 states each, 50 flex
    /// modes at ζ ≈ 0.005–0.02): every eigenvalue within 1e-9·max(1, |λ|) of faer's. The
    /// lightest flex pairs are the worst conditioned; both solvers are backward stable, and
    /// the largest difference seen is 8.5e-13 (`aero_only`).
    #[test]
    fn shuttle_closed_loops_match_faers_qr() {
        use crate::analysis::{neutral_states, AnalysisOptions, CaseModel};
        use crate::control::{closed_loop, CONFIGS};
        let (_, v) = crate::vehicle::builtin("shuttle-entry").unwrap();
        let d = crate::control::design(&v).unwrap();
        let m = CaseModel::new(&v, &d, &AnalysisOptions::default()).unwrap();
        for cfg in CONFIGS {
            let cl = closed_loop(&m.plant_pade, &m.controller, &cfg.loops());
            let drop = neutral_states(&cl.a);
            let keep: Vec<usize> = (0..cl.nx()).filter(|j| !drop.contains(j)).collect();
            let a = faer::Mat::from_fn(keep.len(), keep.len(), |i, j| cl.a[(keep[i], keep[j])]);
            let got = crate::linalg::eigenvalues(a.as_ref()).unwrap();
            let want = faer_lahqr(a.as_ref());
            assert_eq!(got.len(), want.len());
            let mut used = vec![false; want.len()];
            let mut worst = 0.0f64;
            for g in &got {
                let (k, d) = (0..want.len())
                    .filter(|&k| !used[k])
                    .map(|k| (k, (g - want[k]).norm() / g.norm().max(1.0)))
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .unwrap();
                used[k] = true;
                worst = worst.max(d);
            }
            assert!(
                worst < 1e-9,
                "{cfg:?}: eigenvalues differ by {worst:e} (relative)"
            );
        }
    }
}
