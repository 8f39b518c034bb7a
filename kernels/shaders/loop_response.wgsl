// L(jω) = −K(jω)·P(jω) of a batch of cases at many frequencies: one invocation per
// (case, frequency) task.
//
// P and K are each evaluated from a flattened `disperse_engine::fastresp::BlockResponse`
// (layout in `FlatResponse`'s documentation): block forward substitution over the strongly
// connected blocks of the state matrix, closed-form 1×1 and 2×2 inverses, Hessenberg
// elimination with adjacent-row pivoting for larger blocks, then the collected rows. Every
// operation mirrors `BlockResponse::eval_into` in the same order, so in f64 the result is the
// CPU's to within rounding of the final 7×7 product (and bit for bit where the device neither
// contracts a·b + c into a fused multiply-add nor reorders).
//
// Only arithmetic, comparisons and `abs` are used in f64: the delay factors e^{−jωτ} come
// from the host (f64 `sin`/`cos` are not reliable in WGSL back ends).
//
// Working memory is interleaved across invocations (element e of invocation t at
// e·nthreads + t) so that neighbouring invocations touch neighbouring addresses.

struct Params {
    ntasks: u32,
    // f64 of working memory per invocation.
    scratch_len: u32,
    // f64 per task in `taskf`: ω, then (cos ωτ, −sin ωτ) per delayed row of P, then of K.
    taskf_stride: u32,
    // Invocations this dispatch (the interleaving stride of `scratch`).
    nthreads: u32,
    // Task index of this dispatch's first invocation.
    task0: u32,
}

@group(0) @binding(0) var<storage, read> ints: array<u32>;
@group(0) @binding(1) var<storage, read> reals: array<f64>;
// Per case: P's ints base, P's reals base, K's ints base, K's reals base.
@group(0) @binding(2) var<storage, read> cases: array<u32>;
// Per task: its case.
@group(0) @binding(3) var<storage, read> task_case: array<u32>;
@group(0) @binding(4) var<storage, read> taskf: array<f64>;
// Per task (relative to task0): 7×7 complex, row-major, (re, im) pairs.
@group(0) @binding(5) var<storage, read_write> out: array<f64>;
@group(0) @binding(6) var<storage, read_write> scratch: array<f64>;
@group(0) @binding(7) var<uniform> params: Params;

const NONE: u32 = 0xffffffffu;

var<private> tid: u32;

fn ld(e: u32) -> f64 {
    return scratch[e * params.nthreads + tid];
}

fn st(e: u32, v: f64) {
    scratch[e * params.nthreads + tid] = v;
}

fn cmul(a: vec2<f64>, b: vec2<f64>) -> vec2<f64> {
    return vec2<f64>(a.x * b.x - a.y * b.y, a.x * b.y + a.y * b.x);
}

// 1/z by Smith's method (as the CPU's `recip`).
fn recip(z: vec2<f64>) -> vec2<f64> {
    let one = f64(1.0);
    if abs(z.x) >= abs(z.y) {
        let r = z.y / z.x;
        let d = z.x + z.y * r;
        return vec2<f64>(one / d, -r / d);
    }
    let r = z.x / z.y;
    let d = z.x * r + z.y;
    return vec2<f64>(r / d, -one / d);
}

// row(dst) = Σ val·row(src + idx·stride) over CSR row `r`, in two interleaved accumulators
// (even and odd entries of each pair, a lone last entry into the first), then + init on the
// first `w` lanes when `init` ≠ NONE: the order of the CPU's specialised gather.
fn gather(dst: u32, stride: u32, init: u32, w: u32, rowptr: u32, r: u32, idx: u32, val: u32, src: u32) {
    let s = ints[rowptr + r];
    let e = ints[rowptr + r + 1u];
    let npairs = (e - s) / 2u;
    for (var l = 0u; l < stride; l++) {
        var acc0 = f64(0.0);
        var acc1 = f64(0.0);
        for (var q = 0u; q < npairs; q++) {
            let e0 = s + 2u * q;
            acc0 = acc0 + reals[val + e0] * ld(src + ints[idx + e0] * stride + l);
            acc1 = acc1 + reals[val + e0 + 1u] * ld(src + ints[idx + e0 + 1u] * stride + l);
        }
        if ((e - s) & 1u) == 1u {
            let e0 = e - 1u;
            acc0 = acc0 + reals[val + e0] * ld(src + ints[idx + e0] * stride + l);
        }
        var v = acc0 + acc1;
        if init != NONE && l < w {
            v = v + reals[init + l];
        }
        st(dst + l, v);
    }
}

// Every complex row (re lanes 0..wp, im lanes wp..2wp) of rows [r0, r0 + k) times c.
fn scale_rows(r0: u32, k: u32, c: vec2<f64>, wp: u32) {
    let stride = 2u * wp;
    for (var i = 0u; i < k; i++) {
        let base = r0 + i * stride;
        for (var l = 0u; l < wp; l++) {
            let x = ld(base + l);
            let y = ld(base + wp + l);
            st(base + l, c.x * x - c.y * y);
            st(base + wp + l, c.x * y + c.y * x);
        }
    }
}

// dst rows = M · src rows, M real k×k row-major at reals[m].
fn dense_apply(m: u32, k: u32, src: u32, dst: u32, stride: u32) {
    for (var i = 0u; i < k; i++) {
        for (var l = 0u; l < stride; l++) {
            var acc = f64(0.0);
            for (var j = 0u; j < k; j++) {
                let v = reals[m + i * k + j];
                if v != f64(0.0) {
                    acc = acc + v * ld(src + j * stride + l);
                }
            }
            st(dst + i * stride + l, acc);
        }
    }
}

// Solves (jωI − H) Y = Y in place, H upper Hessenberg k×k at reals[h]; mre/mim: k×k work.
fn hess_solve(h: u32, k: u32, w: f64, mre: u32, mim: u32, y: u32, wp: u32) {
    let stride = 2u * wp;
    for (var i = 0u; i < k; i++) {
        var j0 = 0u;
        if i > 0u {
            j0 = i - 1u;
        }
        for (var j = j0; j < k; j++) {
            st(mre + i * k + j, -reals[h + i * k + j]);
            st(mim + i * k + j, f64(0.0));
        }
        st(mim + i * k + i, w);
    }
    for (var i = 0u; i + 1u < k; i++) {
        let top = i * k;
        let bot = (i + 1u) * k;
        let a = vec2<f64>(ld(mre + top + i), ld(mim + top + i));
        let b = vec2<f64>(ld(mre + bot + i), ld(mim + bot + i));
        if abs(b.x) + abs(b.y) > abs(a.x) + abs(a.y) {
            for (var j = i; j < k; j++) {
                let tr = ld(mre + top + j);
                st(mre + top + j, ld(mre + bot + j));
                st(mre + bot + j, tr);
                let ti = ld(mim + top + j);
                st(mim + top + j, ld(mim + bot + j));
                st(mim + bot + j, ti);
            }
            for (var l = 0u; l < stride; l++) {
                let t = ld(y + i * stride + l);
                st(y + i * stride + l, ld(y + (i + 1u) * stride + l));
                st(y + (i + 1u) * stride + l, t);
            }
        }
        let piv = vec2<f64>(ld(mre + top + i), ld(mim + top + i));
        let sub = vec2<f64>(ld(mre + bot + i), ld(mim + bot + i));
        if sub.x == f64(0.0) && sub.y == f64(0.0) {
            continue;
        }
        let lf = cmul(sub, recip(piv));
        st(mre + bot + i, f64(0.0));
        st(mim + bot + i, f64(0.0));
        for (var j = i + 1u; j < k; j++) {
            let tr = ld(mre + top + j);
            let ti = ld(mim + top + j);
            st(mre + bot + j, ld(mre + bot + j) - (lf.x * tr - lf.y * ti));
            st(mim + bot + j, ld(mim + bot + j) - (lf.x * ti + lf.y * tr));
        }
        let yt = y + i * stride;
        let yb = y + (i + 1u) * stride;
        for (var l = 0u; l < wp; l++) {
            let sr = ld(yt + l);
            let si = ld(yt + wp + l);
            st(yb + l, ld(yb + l) - (lf.x * sr - lf.y * si));
            st(yb + wp + l, ld(yb + wp + l) - (lf.x * si + lf.y * sr));
        }
    }
    for (var ii = 0u; ii < k; ii++) {
        let i = k - 1u - ii;
        let yi = y + i * stride;
        for (var l = 0u; l < wp; l++) {
            var ar = ld(yi + l);
            var ai = ld(yi + wp + l);
            for (var j = i + 1u; j < k; j++) {
                let cr = ld(mre + i * k + j);
                let ci = ld(mim + i * k + j);
                let sr = ld(y + j * stride + l);
                let si = ld(y + j * stride + wp + l);
                ar = ar - (cr * sr - ci * si);
                ai = ai - (cr * si + ci * sr);
            }
            st(yi + l, ar);
            st(yi + wp + l, ai);
        }
        let inv = recip(vec2<f64>(ld(mre + i * k + i), ld(mim + i * k + i)));
        scale_rows(yi, 1u, inv, wp);
    }
}

// G(jω) of the flattened response at ints[ib..], reals[rb..] into scratch elements
// [g_out, g_out + 2·p·m) (row-major complex), using scratch [0, scratch_len) as work.
// `rot` indexes taskf: (cos ωτ, −sin ωτ) of each delayed output row.
fn eval_response(ib: u32, rb: u32, w: f64, g_out: u32, rot: u32) {
    let p = ints[ib + 0u];
    let m = ints[ib + 1u];
    let dual = ints[ib + 2u];
    let wc = ints[ib + 3u];
    let wp = ints[ib + 4u];
    let q = ints[ib + 5u];
    let buf_rows = ints[ib + 6u];
    let max_k = ints[ib + 7u];
    let nblocks = ints[ib + 8u];
    for (var e = 0u; e < 2u * p * m; e++) {
        st(g_out + e, f64(0.0));
    }
    if wc == 0u {
        return;
    }
    let stride = 2u * wp;
    let buf = 0u;
    let tmp = buf_rows * stride;
    let mre = tmp + max_k * stride;
    let mim = mre + max_k * max_k;
    let g = mim + max_k * max_k;
    let cpl_ptr = ib + ints[ib + 10u];
    let cpl_idx = ib + ints[ib + 11u];
    let cpl_val = rb + ints[ib + 16u];
    for (var b = 0u; b < nblocks; b++) {
        let rec = ib + ints[ib + 9u] + 8u * b;
        let k = ints[rec];
        let y = ints[rec + 1u];
        let x = ints[rec + 2u];
        let row0 = ints[rec + 3u];
        let rhs = ints[rec + 4u];
        let in_explicit = ints[rec + 5u];
        let kind = ints[rec + 6u];
        let vals = rb + ints[rec + 7u];
        let ys = buf + y * stride;
        var dst_rows = ys;
        if in_explicit == 1u {
            dst_rows = tmp;
        }
        for (var li = 0u; li < k; li++) {
            var init = NONE;
            if rhs != NONE {
                init = rb + rhs + li * wc;
            }
            gather(dst_rows + li * stride, stride, init, wc, cpl_ptr, row0 + li, cpl_idx, cpl_val, buf);
        }
        if kind == 1u {
            let a = reals[vals];
            scale_rows(ys, 1u, recip(vec2<f64>(-a, w)), wp);
        } else if kind == 2u {
            let a11 = reals[vals];
            let a12 = reals[vals + 1u];
            let a21 = reals[vals + 2u];
            let a22 = reals[vals + 3u];
            let det_a = reals[vals + 4u];
            let tr = reals[vals + 5u];
            let inv = recip(vec2<f64>(det_a - w * w, -w * tr));
            let c11 = cmul(vec2<f64>(-a22, w), inv);
            let c12 = inv * a12;
            let c21 = inv * a21;
            let c22 = cmul(vec2<f64>(-a11, w), inv);
            let r1 = ys + stride;
            for (var l = 0u; l < wp; l++) {
                let xr = ld(ys + l);
                let xi = ld(ys + wp + l);
                let yr = ld(r1 + l);
                let yi = ld(r1 + wp + l);
                st(ys + l, c11.x * xr - c11.y * xi + c12.x * yr - c12.y * yi);
                st(ys + wp + l, c11.x * xi + c11.y * xr + c12.x * yi + c12.y * yr);
                st(r1 + l, c21.x * xr - c21.y * xi + c22.x * yr - c22.y * yi);
                st(r1 + wp + l, c21.x * xi + c21.y * xr + c22.x * yi + c22.y * yr);
            }
        } else {
            let kk = k * k;
            if in_explicit == 1u {
                dense_apply(vals + 2u * kk, k, tmp, ys, stride);
            }
            hess_solve(vals, k, w, mre, mim, ys, wp);
            if x != NONE {
                dense_apply(vals + kk, k, ys, buf + x * stride, stride);
            }
        }
    }
    // Collected rows: D + C·X.
    let out_ptr = ib + ints[ib + 12u];
    let out_idx = ib + ints[ib + 13u];
    let out_val = rb + ints[ib + 17u];
    let d_core = rb + ints[ib + 18u];
    for (var o = 0u; o < q; o++) {
        gather(g + o * stride, stride, d_core + o * wc, wc, out_ptr, o, out_idx, out_val, buf);
    }
    for (var o = 0u; o < q; o++) {
        for (var c = 0u; c < wc; c++) {
            let re = ld(g + o * stride + c);
            let im = ld(g + o * stride + wp + c);
            var e = o * m + c;
            if dual == 1u {
                e = c * m + o;
            }
            st(g_out + 2u * e, re);
            st(g_out + 2u * e + 1u, im);
        }
    }
    let ndel = ints[ib + 14u];
    let del_rows = ib + ints[ib + 15u];
    for (var d = 0u; d < ndel; d++) {
        let row = ints[del_rows + d];
        let r = vec2<f64>(taskf[rot + 2u * d], taskf[rot + 2u * d + 1u]);
        for (var j = 0u; j < m; j++) {
            let e = g_out + 2u * (row * m + j);
            let z = cmul(vec2<f64>(ld(e), ld(e + 1u)), r);
            st(e, z.x);
            st(e + 1u, z.y);
        }
    }
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    tid = gid.x;
    if tid >= params.nthreads {
        return;
    }
    let task = params.task0 + tid;
    if task >= params.ntasks {
        return;
    }
    let c = task_case[task];
    let pib = cases[4u * c];
    let prb = cases[4u * c + 1u];
    let kib = cases[4u * c + 2u];
    let krb = cases[4u * c + 3u];
    let tf = task * params.taskf_stride;
    let w = taskf[tf];
    // Work area first (shared by the two evaluations), then P, then K.
    let pp = ints[pib];
    let pm = ints[pib + 1u];
    let kp = ints[kib];
    let km = ints[kib + 1u];
    let g_k = params.scratch_len - 2u * kp * km;
    let g_p = g_k - 2u * pp * pm;
    eval_response(pib, prb, w, g_p, tf + 1u);
    eval_response(kib, krb, w, g_k, tf + 1u + 2u * ints[pib + 14u]);
    // L = −K·P (7×7; K is 7×pp, P is pp×7).
    let o = 98u * tid;
    for (var i = 0u; i < kp; i++) {
        for (var j = 0u; j < pm; j++) {
            var acc = vec2<f64>(f64(0.0), f64(0.0));
            for (var r = 0u; r < km; r++) {
                let kv = vec2<f64>(ld(g_k + 2u * (i * km + r)), ld(g_k + 2u * (i * km + r) + 1u));
                let pv = vec2<f64>(ld(g_p + 2u * (r * pm + j)), ld(g_p + 2u * (r * pm + j) + 1u));
                acc = acc + cmul(kv, pv);
            }
            out[o + 2u * (i * 7u + j)] = -acc.x;
            out[o + 2u * (i * 7u + j) + 1u] = -acc.y;
        }
    }
}
