// Eigenvalues of a batch of real n×n matrices (the closed-loop cores of many cases): one
// invocation per matrix, each running what `disperse_engine::linalg::eigenvalues_unblocked`
// runs on the CPU, in the same order of operations:
//   1. balancing by powers of 2 (`linalg::balance`, LAPACK `dgebal`'s scaling);
//   2. Householder reduction to upper Hessenberg form, one reflector at a time
//      (`linalg::hessenberg_unblocked`, LAPACK `dgehd2`);
//   3. the Francis double-shift QR of `linalg::hqr::hessenberg_eigenvalues` (LAPACK
//      `dlahqr` without Schur vectors), with `dlanv2`'s standardised 2×2 blocks.
// In f64 the results equal the CPU's bit for bit where the device neither contracts
// a·b + c into a fused multiply-add nor reorders.
//
// The work is resumable: each matrix carries its place in the algorithm in `state`, and a
// dispatch advances it by at most `units` units (a slice of `chunk` rows of a balancing
// round, of `chunk` columns of one reflector's update, or one QR iteration), so the host
// runs the batch to the end in as many dispatches as it needs. Mesa's software rasteriser
// (llvmpipe) stops every invocation after 65,535 loop iterations in all, counted over the
// whole invocation: a dispatch takes a unit only while the loop iterations it may cost (a
// bound from the matrix's state, `unit_cost`) fit the `budget` left, which the host sets
// below that limit there and unbounded on hardware adapters, with whole passes as units.
//
// Only arithmetic, comparisons, `abs` and `sqrt` are used in f64 (WGSL back ends have no
// reliable f64 transcendentals); the constants that LAPACK derives with logarithms are
// literals here, equal to the CPU's (tested).
//
// Every array is interleaved across the invocations of a dispatch (entry e of matrix b at
// e·count + b; the matrix column-major, entry (r, c) at e = c·n + r) so that invocations in
// step touch neighbouring addresses.

struct Params {
    n: u32,
    // Matrices in this dispatch: the interleaving stride.
    count: u32,
    // Rows or columns per unit of the balancing and the reduction.
    chunk: u32,
    // Units per dispatch, at most.
    units: u32,
    // Loop iterations per dispatch, at most (bounded by `unit_cost` before each unit).
    budget: u32,
}

// The matrices; overwritten.
@group(0) @binding(0) var<storage, read_write> a: array<f64>;
// 2n + 2 per matrix: the reflector v, the product A·v, τ and α of the reduction.
@group(0) @binding(1) var<storage, read_write> work: array<f64>;
// 2n + 1 per matrix: the real parts, the imaginary parts, then 1 where the QR converged.
@group(0) @binding(2) var<storage, read_write> out: array<f64>;
// STATE_LEN per matrix: the stage, then three counters whose meaning depends on it (below).
@group(0) @binding(3) var<storage, read_write> state: array<u32>;
@group(0) @binding(4) var<uniform> params: Params;

const STAGE_BALANCE: u32 = 0u;
const STAGE_REDUCE: u32 = 1u;
const STAGE_QR_START: u32 = 2u;
const STAGE_QR: u32 = 3u;
const STAGE_DONE: u32 = 4u;
const STAGE_FAILED: u32 = 5u;

// `dlamch('P')` and `dlamch('S')`.
const ULP: f64 = 2.220446049250313e-16;
const SAFMIN: f64 = 2.2250738585072014e-308;
const FMAX: f64 = 1.7976931348623157e308;
// dlanv2's scaling bounds 2^-485 and 2^485 (`hqr::SAFMN2`).
const SAFMN2: f64 = 1.0010415475915505e-146;
const SAFMX2: f64 = 9.989595361011175e145;
const KEXSH: u32 = 10u;

var<private> n: u32;
var<private> cnt: u32;
var<private> me: u32;

fn sget(f: u32) -> u32 {
    return state[f * cnt + me];
}
fn sset(f: u32, x: u32) {
    state[f * cnt + me] = x;
}

fn at(r: u32, c: u32) -> u32 {
    return (c * n + r) * cnt + me;
}
fn ld(r: u32, c: u32) -> f64 {
    return a[at(r, c)];
}
fn st(r: u32, c: u32, x: f64) {
    a[at(r, c)] = x;
}
fn ldw(e: u32) -> f64 {
    return work[e * cnt + me];
}
fn stw(e: u32, x: f64) {
    work[e * cnt + me] = x;
}

fn mx(x: f64, y: f64) -> f64 {
    // f64::max for the non-NaN values that reach it.
    return select(y, x, x > y);
}
fn mn(x: f64, y: f64) -> f64 {
    return select(y, x, x < y);
}
fn is_negative(x: f64) -> bool {
    // The sign bit, −0 included (1/−0 = −∞).
    return x < 0.0 || (x == 0.0 && f64(1.0) / x < 0.0);
}
// |x| with the sign of y (f64::copysign).
fn copysign(x: f64, y: f64) -> f64 {
    return select(abs(x), -abs(x), is_negative(y));
}
// sqrt(x² + y²) without destructive overflow or underflow (LAPACK `dlapy2`, `hqr::lapy2`).
fn lapy2(x: f64, y: f64) -> f64 {
    let xa = abs(x);
    let ya = abs(y);
    let w = mx(xa, ya);
    let z = mn(xa, ya);
    if z == 0.0 || w > FMAX {
        return w;
    }
    let q = z / w;
    return w * sqrt(f64(1.0) + q * q);
}

// Rows i .. i + chunk of a balancing round (state: round, next row, 1 while the round has
// scaled nothing).
fn balance_unit() {
    let radix = f64(2.0);
    let round = sget(1u);
    let i0 = sget(2u);
    let i1 = min(i0 + params.chunk, n);
    for (var i = i0; i < i1; i = i + 1u) {
        var c = f64(0.0);
        var r = f64(0.0);
        for (var j = 0u; j < n; j = j + 1u) {
            if j != i {
                c = c + abs(ld(j, i));
                r = r + abs(ld(i, j));
            }
        }
        if !(c > 0.0 && r > 0.0 && c <= FMAX && r <= FMAX) {
            continue;
        }
        let s = c + r;
        var f = f64(1.0);
        loop {
            if !(c < r / radix) {
                break;
            }
            f = f * radix;
            c = c * (radix * radix);
        }
        loop {
            if !(c > r * radix) {
                break;
            }
            f = f / radix;
            c = c / (radix * radix);
        }
        if (c + r) / f < 0.95 * s {
            sset(3u, 0u);
            for (var j = 0u; j < n; j = j + 1u) {
                st(i, j, ld(i, j) / f);
            }
            for (var j = 0u; j < n; j = j + 1u) {
                st(j, i, ld(j, i) * f);
            }
        }
    }
    sset(2u, i1);
    if i1 < n {
        return;
    }
    // A round that changes nothing ends it; 100 rounds bound it whatever the data.
    if sget(3u) == 1u || round + 1u == 100u {
        sset(0u, STAGE_REDUCE);
        sset(1u, 0u);
        sset(2u, 0u);
        sset(3u, 0u);
    } else {
        sset(1u, round + 1u);
        sset(2u, 0u);
        sset(3u, 1u);
    }
}

// One part of the reflector of column k (state: k, part, next row or column): 0 forms the
// reflector, 1 applies it from the left to `chunk` columns, 2 accumulates `chunk` columns of
// A·v, 3 applies it from the right to `chunk` columns.
fn reduce_unit() {
    let k = sget(1u);
    if n < 3u || k >= n - 2u {
        sset(0u, STAGE_QR_START);
        return;
    }
    let part = sget(2u);
    let pos = sget(3u);
    // x = A[k+1.., k], of length m.
    let m = n - k - 1u;
    let tau = ldw(2u * n);
    if part == 0u {
        // The reflector H = I − τ·v·vᵀ that maps x onto α·e₁.
        var scale = f64(0.0);
        var tail_zero = true;
        for (var i = 0u; i < m; i = i + 1u) {
            let x = ld(k + 1u + i, k);
            scale = mx(scale, abs(x));
            if i > 0u && x != 0.0 {
                tail_zero = false;
            }
        }
        if tail_zero {
            // Already reduced (otherwise an entry is nonzero, and scale > 0).
            sset(1u, k + 1u);
            return;
        }
        var ss = f64(0.0);
        for (var i = 0u; i < m; i = i + 1u) {
            let x = ld(k + 1u + i, k) / scale;
            ss = ss + x * x;
        }
        let norm = scale * sqrt(ss);
        let x0 = ld(k + 1u, k);
        let alpha = select(norm, -norm, x0 >= 0.0);
        for (var i = 0u; i < m; i = i + 1u) {
            stw(i, ld(k + 1u + i, k));
        }
        stw(0u, x0 - alpha);
        // τ = 2 / vᵀv, with vᵀv = 2α(α − x₀).
        stw(2u * n, f64(1.0) / (alpha * (alpha - x0)));
        // Column k becomes α·e₁ (the updates below do not read it).
        st(k + 1u, k, alpha);
        for (var i = k + 2u; i < n; i = i + 1u) {
            st(i, k, f64(0.0));
        }
        sset(2u, 1u);
        sset(3u, k + 1u);
    } else if part == 1u {
        // From the left, on rows k+1.. of columns pos .. pos + chunk (of k+1 .. n).
        let j1 = min(pos + params.chunk, n);
        for (var j = pos; j < j1; j = j + 1u) {
            var d = f64(0.0);
            for (var i = 0u; i < m; i = i + 1u) {
                d = d + ld(k + 1u + i, j) * ldw(i);
            }
            let s = tau * d;
            for (var i = 0u; i < m; i = i + 1u) {
                st(k + 1u + i, j, ld(k + 1u + i, j) - s * ldw(i));
            }
        }
        if j1 < n {
            sset(3u, j1);
        } else {
            for (var r = 0u; r < n; r = r + 1u) {
                stw(n + r, f64(0.0));
            }
            sset(2u, 2u);
            sset(3u, 0u);
        }
    } else if part == 2u {
        // w = A·v over columns k+1+i, i in pos .. pos + chunk (of 0 .. m), in order.
        let i1 = min(pos + params.chunk, m);
        for (var i = pos; i < i1; i = i + 1u) {
            let vi = ldw(i);
            for (var r = 0u; r < n; r = r + 1u) {
                stw(n + r, ldw(n + r) + vi * ld(r, k + 1u + i));
            }
        }
        if i1 < m {
            sset(3u, i1);
        } else {
            sset(2u, 3u);
            sset(3u, 0u);
        }
    } else {
        // From the right: A ← A − τ·w·vᵀ on columns k+1+i, i in pos .. pos + chunk.
        let i1 = min(pos + params.chunk, m);
        for (var i = pos; i < i1; i = i + 1u) {
            let f = tau * ldw(i);
            for (var r = 0u; r < n; r = r + 1u) {
                st(r, k + 1u + i, ld(r, k + 1u + i) - f * ldw(n + r));
            }
        }
        if i1 < m {
            sset(3u, i1);
        } else {
            sset(1u, k + 1u);
            sset(2u, 0u);
            sset(3u, 0u);
        }
    }
}

struct Reflector {
    v: vec3<f64>,
    tau: f64,
}

// `dlarfg` for nr ≤ 3 (`hqr::reflector`): v becomes (β, u₁, u₂) of I − τ·u·uᵀ.
fn reflector(nr: u32, v_in: vec3<f64>) -> Reflector {
    var v = v_in;
    if nr <= 1u {
        return Reflector(v, f64(0.0));
    }
    let tail = select(v.z, f64(0.0), nr == 2u);
    if v.y == 0.0 && tail == 0.0 {
        return Reflector(v, f64(0.0));
    }
    var alpha = v.x;
    let m = mx(mx(abs(alpha), abs(v.y)), abs(tail));
    var norm: f64;
    if m > 1e-150 && m < 1e150 {
        norm = sqrt(alpha * alpha + v.y * v.y + tail * tail);
    } else {
        norm = lapy2(alpha, lapy2(v.y, tail));
    }
    var beta = -copysign(norm, alpha);
    let safmin = SAFMIN / ULP;
    var knt = 0u;
    if abs(beta) < safmin {
        let rsafmn = f64(1.0) / safmin;
        loop {
            if !(abs(beta) < safmin && knt < 20u) {
                break;
            }
            knt = knt + 1u;
            v.y = v.y * rsafmn;
            if nr == 3u {
                v.z = v.z * rsafmn;
            }
            beta = beta * rsafmn;
            alpha = alpha * rsafmn;
        }
        let xnorm = select(lapy2(v.y, v.z), abs(v.y), nr == 2u);
        beta = -copysign(lapy2(alpha, xnorm), alpha);
    }
    let tau = (beta - alpha) / beta;
    let scal = f64(1.0) / (alpha - beta);
    v.y = v.y * scal;
    if nr == 3u {
        v.z = v.z * scal;
    }
    for (var i = 0u; i < knt; i = i + 1u) {
        beta = beta * safmin;
    }
    v.x = beta;
    return Reflector(v, tau);
}

fn sign1(x: f64) -> f64 {
    return copysign(f64(1.0), x);
}

// The eigenvalues (re₁, im₁, re₂, im₂) of [a b; c d] by `dlanv2` (`hqr::standardised_2x2`).
fn standardised_2x2(a_in: f64, b_in: f64, c_in: f64, d_in: f64) -> vec4<f64> {
    let multpl = f64(4.0);
    let eps = ULP;
    var a = a_in;
    var b = b_in;
    var c = c_in;
    var d = d_in;
    if c == 0.0 {
    } else if b == 0.0 {
        let t = a;
        a = d;
        d = t;
        b = -c;
        c = f64(0.0);
    } else if (a - d) == 0.0 && sign1(b) != sign1(c) {
    } else {
        let temp0 = a - d;
        var p = 0.5 * temp0;
        let bcmax = mx(abs(b), abs(c));
        let bcmis = mn(abs(b), abs(c)) * sign1(b) * sign1(c);
        let scale = mx(abs(p), bcmax);
        var z = (p / scale) * p + (bcmax / scale) * bcmis;
        if z >= multpl * eps {
            z = p + copysign(sqrt(scale) * sqrt(z), p);
            a = d + z;
            d = d - (bcmax / z) * bcmis;
            b = b - c;
            c = f64(0.0);
        } else {
            var count = 0u;
            var sigma = b + c;
            var temp = temp0;
            loop {
                count = count + 1u;
                let sc = mx(abs(temp), abs(sigma));
                if sc >= SAFMX2 && count <= 20u {
                    sigma = sigma * SAFMN2;
                    temp = temp * SAFMN2;
                    continue;
                }
                if sc <= SAFMN2 && count <= 20u {
                    sigma = sigma * SAFMX2;
                    temp = temp * SAFMX2;
                    continue;
                }
                break;
            }
            p = 0.5 * temp;
            let tau = lapy2(sigma, temp);
            let cs = sqrt(0.5 * (f64(1.0) + abs(sigma) / tau));
            let sn = -(p / (tau * cs)) * sign1(sigma);
            let aa = a * cs + b * sn;
            let bb = -a * sn + b * cs;
            let cc = c * cs + d * sn;
            let dd = -c * sn + d * cs;
            a = aa * cs + cc * sn;
            b = bb * cs + dd * sn;
            c = -aa * sn + cc * cs;
            let t = 0.5 * (a + (-bb * sn + dd * cs));
            a = t;
            d = t;
            if c != 0.0 {
                if b != 0.0 {
                    if sign1(b) == sign1(c) {
                        let sab = sqrt(abs(b));
                        let sac = sqrt(abs(c));
                        p = copysign(sab * sac, c);
                        a = t + p;
                        d = t - p;
                        c = f64(0.0);
                    }
                } else {
                    b = -c;
                    c = f64(0.0);
                }
            }
        }
    }
    if c == 0.0 {
        return vec4<f64>(a, f64(0.0), d, f64(0.0));
    }
    let im = sqrt(abs(b)) * sqrt(abs(c));
    return vec4<f64>(a, im, d, -im);
}

fn put(i: u32, re: f64, im: f64) {
    out[i * cnt + me] = re;
    out[(n + i) * cnt + me] = im;
}

// Before the QR: the reduction leaves zeros below the subdiagonal, and the QR relies on them.
fn qr_start() {
    if n == 1u {
        put(0u, ld(0u, 0u), f64(0.0));
        out[2u * n * cnt + me] = f64(1.0);
        sset(0u, STAGE_DONE);
        return;
    }
    if n >= 3u {
        for (var j = 0u; j + 3u < n; j = j + 1u) {
            st(j + 2u, j, f64(0.0));
            st(j + 3u, j, f64(0.0));
        }
        st(n - 1u, n - 3u, f64(0.0));
    }
    sset(0u, STAGE_QR);
    // The active block ends at row n − 1; it starts at row 0; no iteration yet.
    sset(1u, n);
    sset(2u, 0u);
    sset(3u, 0u);
    kdefl_set(0u);
}

// Iterations since the last split (exceptional shifts every KEXSH of them); kept in `work`'s
// last entry, which the reduction no longer needs.
fn kdefl_get() -> u32 {
    return u32(ldw(2u * n));
}
fn kdefl_set(k: u32) {
    stw(2u * n, f64(k));
}

// One iteration of `hqr::hessenberg_eigenvalues` (state: 1 + the last row of the active
// block, its first row l, the iterations spent on it): a split-off 1×1 or 2×2 block's
// eigenvalues, or a double-shift QR sweep over rows and columns l..=iu.
fn qr_unit() {
    let iu = sget(1u) - 1u;
    var l = sget(2u);
    let its = sget(3u);
    var kdefl = kdefl_get();
    let smlnum = SAFMIN * (f64(n) / ULP);
    let itmax = 30u * max(n, 10u);
    // Look for a single small subdiagonal element.
    var k = iu;
    loop {
        if k <= l {
            break;
        }
        let sub = abs(ld(k, k - 1u));
        if sub <= smlnum {
            break;
        }
        var tst = abs(ld(k - 1u, k - 1u)) + abs(ld(k, k));
        if tst == 0.0 {
            if k >= 2u {
                tst = tst + abs(ld(k - 1u, k - 2u));
            }
            if k + 1u < n {
                tst = tst + abs(ld(k + 1u, k));
            }
        }
        if sub <= ULP * tst {
            let up = abs(ld(k - 1u, k));
            let ab = mx(sub, up);
            let ba = mn(sub, up);
            let hkk = ld(k, k);
            let diff = abs(ld(k - 1u, k - 1u) - hkk);
            let aa = mx(abs(hkk), diff);
            let bb = mn(abs(hkk), diff);
            let s = aa + ab;
            if ba * (ab / s) <= mx(smlnum, ULP * (bb * (aa / s))) {
                break;
            }
        }
        k = k - 1u;
    }
    l = k;
    if l > 0u {
        st(l, l - 1u, f64(0.0));
    }
    if l + 1u >= iu {
        // A 1×1 or 2×2 block has split off.
        if l == iu {
            put(iu, ld(iu, iu), f64(0.0));
        } else {
            let e = standardised_2x2(ld(iu - 1u, iu - 1u), ld(iu - 1u, iu), ld(iu, iu - 1u), ld(iu, iu));
            put(iu - 1u, e.x, e.y);
            put(iu, e.z, e.w);
        }
        // The next block ends at row l − 1 (none: done).
        if l == 0u {
            sset(0u, STAGE_DONE);
            out[2u * n * cnt + me] = f64(1.0);
        }
        sset(1u, l);
        sset(2u, 0u);
        sset(3u, 0u);
        kdefl_set(0u);
        return;
    }
    if its >= itmax {
        // dlahqr's 30·max(10, n) iterations without a split: it gives up (`info > 0`).
        sset(0u, STAGE_FAILED);
        return;
    }
    kdefl = kdefl + 1u;

    // Shifts.
    var h11: f64;
    var h12: f64;
    var h21: f64;
    var h22: f64;
    if kdefl % (2u * KEXSH) == 0u {
        let s = abs(ld(iu, iu - 1u)) + abs(ld(iu - 1u, iu - 2u));
        h11 = 0.75 * s + ld(iu, iu);
        h12 = -0.4375 * s;
        h21 = s;
        h22 = h11;
    } else if kdefl % KEXSH == 0u {
        let s = abs(ld(l + 1u, l)) + abs(ld(l + 2u, l + 1u));
        h11 = 0.75 * s + ld(l, l);
        h12 = -0.4375 * s;
        h21 = s;
        h22 = h11;
    } else {
        h11 = ld(iu - 1u, iu - 1u);
        h21 = ld(iu, iu - 1u);
        h12 = ld(iu - 1u, iu);
        h22 = ld(iu, iu);
    }
    let s = abs(h11) + abs(h12) + abs(h21) + abs(h22);
    var rt1r = f64(0.0);
    var rt1i = f64(0.0);
    var rt2r = f64(0.0);
    var rt2i = f64(0.0);
    if s != 0.0 {
        h11 = h11 / s;
        h21 = h21 / s;
        h12 = h12 / s;
        h22 = h22 / s;
        let tr = (h11 + h22) / 2.0;
        let det = (h11 - tr) * (h22 - tr) - h12 * h21;
        let rtdisc = sqrt(abs(det));
        if det >= 0.0 {
            rt1r = tr * s;
            rt2r = rt1r;
            rt1i = rtdisc * s;
            rt2i = -rt1i;
        } else {
            let ra = tr + rtdisc;
            let rb = tr - rtdisc;
            let r = select(rb * s, ra * s, abs(ra - h22) <= abs(rb - h22));
            rt1r = r;
            rt2r = r;
        }
    }

    // Look for two consecutive small subdiagonal elements.
    var v = vec3<f64>(f64(0.0), f64(0.0), f64(0.0));
    var m = iu - 2u;
    loop {
        let h21s0 = ld(m + 1u, m);
        let hmm = ld(m, m);
        let s1 = abs(hmm - rt2r) + abs(rt2i) + abs(h21s0);
        let h21s = h21s0 / s1;
        v.x = h21s * ld(m, m + 1u) + (hmm - rt1r) * ((hmm - rt2r) / s1) - rt1i * (rt2i / s1);
        v.y = h21s * (hmm + ld(m + 1u, m + 1u) - rt1r - rt2r);
        v.z = h21s * ld(m + 2u, m + 1u);
        let s2 = abs(v.x) + abs(v.y) + abs(v.z);
        v = vec3<f64>(v.x / s2, v.y / s2, v.z / s2);
        if m == l {
            break;
        }
        let h00 = abs(ld(m, m - 1u)) * (abs(v.y) + abs(v.z));
        let h11m = abs(v.x) * (abs(ld(m - 1u, m - 1u)) + abs(hmm) + abs(ld(m + 1u, m + 1u)));
        if h00 <= ULP * h11m {
            break;
        }
        m = m - 1u;
    }

    // The double-shift QR sweep over rows and columns l..=iu.
    for (var kk = m; kk < iu; kk = kk + 1u) {
        let nr = min(3u, iu - kk + 1u);
        if kk > m {
            v.x = ld(kk, kk - 1u);
            v.y = ld(kk + 1u, kk - 1u);
            if nr == 3u {
                v.z = ld(kk + 2u, kk - 1u);
            }
        }
        let rf = reflector(nr, v);
        v = rf.v;
        let t1 = rf.tau;
        if kk > m {
            st(kk, kk - 1u, v.x);
            st(kk + 1u, kk - 1u, f64(0.0));
            if kk + 1u < iu {
                st(kk + 2u, kk - 1u, f64(0.0));
            }
        } else if m > l {
            st(kk, kk - 1u, ld(kk, kk - 1u) * (f64(1.0) - t1));
        }
        let v2 = v.y;
        let t2 = t1 * v2;
        if nr == 3u {
            let v3 = v.z;
            let t3 = t1 * v3;
            for (var j = kk; j <= iu; j = j + 1u) {
                let sum = ld(kk, j) + v2 * ld(kk + 1u, j) + v3 * ld(kk + 2u, j);
                st(kk, j, ld(kk, j) - sum * t1);
                st(kk + 1u, j, ld(kk + 1u, j) - sum * t2);
                st(kk + 2u, j, ld(kk + 2u, j) - sum * t3);
            }
            let end = min(kk + 3u, iu) + 1u;
            for (var r = l; r < end; r = r + 1u) {
                let sum = ld(r, kk) + v2 * ld(r, kk + 1u) + v3 * ld(r, kk + 2u);
                st(r, kk, ld(r, kk) - sum * t1);
                st(r, kk + 1u, ld(r, kk + 1u) - sum * t2);
                st(r, kk + 2u, ld(r, kk + 2u) - sum * t3);
            }
        } else if nr == 2u {
            for (var j = kk; j <= iu; j = j + 1u) {
                let sum = ld(kk, j) + v2 * ld(kk + 1u, j);
                st(kk, j, ld(kk, j) - sum * t1);
                st(kk + 1u, j, ld(kk + 1u, j) - sum * t2);
            }
            for (var r = l; r <= iu; r = r + 1u) {
                let sum = ld(r, kk) + v2 * ld(r, kk + 1u);
                st(r, kk, ld(r, kk) - sum * t1);
                st(r, kk + 1u, ld(r, kk + 1u) - sum * t2);
            }
        }
    }
    sset(2u, l);
    sset(3u, its + 1u);
    kdefl_set(kdefl);
}

// A bound on the loop iterations of the next unit, from the state: a balancing row costs its
// sums and scalings (3n) and at most ~1,100 doublings or halvings of its scale over the f64
// range; a reduction part its loops over the column slice; a QR iteration its two searches
// and a sweep of at most b − 2 bulge steps of at most b + 5 each over the active block of b
// rows, with the reflector's and the 2×2 block's short loops.
fn unit_cost() -> u32 {
    let stage = sget(0u);
    if stage == STAGE_BALANCE {
        return min(params.chunk, n - sget(2u)) * (3u * n + 1100u) + 8u;
    }
    if stage == STAGE_REDUCE {
        let k = sget(1u);
        if n < 3u || k >= n - 2u {
            return 1u;
        }
        let m = n - k - 1u;
        let part = sget(2u);
        if part == 0u {
            return 4u * n + 8u;
        }
        if part == 1u {
            return min(params.chunk, n - sget(3u)) * 2u * m + n + 8u;
        }
        return min(params.chunk, m - sget(3u)) * n + 8u;
    }
    if stage == STAGE_QR_START {
        return 2u * n + 8u;
    }
    if stage == STAGE_QR {
        let b = sget(1u) - sget(2u);
        return 2u * b + b * (b + 5u) + 100u;
    }
    return 0u;
}

fn step() -> bool {
    let stage = sget(0u);
    if stage == STAGE_BALANCE {
        balance_unit();
    } else if stage == STAGE_REDUCE {
        reduce_unit();
    } else if stage == STAGE_QR_START {
        qr_start();
    } else if stage == STAGE_QR {
        qr_unit();
    } else {
        return false;
    }
    return true;
}

@compute @workgroup_size(32)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    n = params.n;
    cnt = params.count;
    me = gid.x;
    if me >= cnt {
        return;
    }
    var spent = 0u;
    for (var u = 0u; u < params.units; u = u + 1u) {
        let cost = unit_cost();
        if cost > params.budget - spent {
            break;
        }
        if !step() {
            break;
        }
        spent = spent + cost;
    }
}
