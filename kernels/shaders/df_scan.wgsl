// The describing-function loci scan: for a batch of RCS loops (jobs), the node values
// g = L(jω_j)·N(a_i, ω_j) over the whole scan grid (1000 amplitudes × 64 frequencies on the
// Shuttle), reduced per (block of rows, column) to the searches the block may hold anything
// for. One invocation per (job, block) walks the block's rows at every column.
//
// It mirrors `ScanDf::exact_flags` (engine/src/describing/limit_cycle.rs) operation for
// operation: the box of Re g and Im g over the nodes with a nonzero N, the range of |g|² over
// the nodes with a finite N, the union of a column with the next, the widening by 1e-12 of the
// box's size, and the three tests (bits 1: Newton starts, 2: L·N crosses the negative real
// axis, 4: |L·N| = 1). Which nodes are skipped (N not finite), which count for the box (N
// nonzero), which columns are empty (L not finite) and which jobs could overflow are decided
// on the host, so that only arithmetic and comparisons run in f64 here.

struct Params {
    // Jobs × blocks invocations in all, of which this dispatch runs `count` from `task0`.
    task0: u32,
    count: u32,
    blocks: u32,
    rows_per_block: u32,
    amplitude_points: u32,
    freq_points: u32,
    // u32 words of flags per (job, block): four columns per word.
    words: u32,
    _pad: u32,
}

// N at the nodes of every table in the batch, amplitude-major, (re, im) pairs.
@group(0) @binding(0) var<storage, read> nvals: array<f64>;
// Per node of every table: 0 N not finite (skipped), 1 N = 0 (|g|² only), 2 N nonzero.
@group(0) @binding(1) var<storage, read> nkind: array<u32>;
// Per job: offset of its table in `nkind` (nodes; ×2 in `nvals`), offset of its L in
// `lvals` (columns; ×2 in f64), and 1 when the host could not rule out an overflow of g.
@group(0) @binding(2) var<storage, read> jobs: array<u32>;
// L of every job at the scan columns, (re, im) pairs.
@group(0) @binding(3) var<storage, read> lvals: array<f64>;
// Per job: 1 where L at the column is finite.
@group(0) @binding(4) var<storage, read> lkind: array<u32>;
@group(0) @binding(5) var<storage, read_write> out: array<u32>;
@group(0) @binding(6) var<uniform> params: Params;

const NEAR_ZERO: f64 = 0.25;
const WIDEN: f64 = 1e-12;
const BIG: f64 = 1e300;

struct NodeBox {
    re_lo: f64,
    re_hi: f64,
    im_lo: f64,
    im_hi: f64,
    a2_lo: f64,
    a2_hi: f64,
}

fn empty_box() -> NodeBox {
    // ±1e300 stand in for ±∞: every value that reaches the box is smaller (the host screens
    // out jobs whose products could be larger).
    return NodeBox(BIG, -BIG, BIG, -BIG, BIG, -BIG);
}

fn mn(a: f64, b: f64) -> f64 {
    return select(b, a, a < b);
}

fn mx(a: f64, b: f64) -> f64 {
    return select(b, a, a > b);
}

fn meets(lo: f64, hi: f64, a: f64, b: f64) -> bool {
    return !(lo > b) && !(hi < a);
}

// The box of column `j` of block rows [r0, r1] for the job whose table starts at node `t0`
// and whose L starts at column `l0`.
fn column_box(t0: u32, l0: u32, j: u32, r0: u32, r1: u32) -> NodeBox {
    var bx = empty_box();
    let nw = params.freq_points;
    if (j >= nw || lkind[l0 + j] == 0u) {
        return bx;
    }
    let l = vec2<f64>(lvals[2u * (l0 + j)], lvals[2u * (l0 + j) + 1u]);
    for (var i = r0; i <= r1; i = i + 1u) {
        let node = t0 + i * nw + j;
        let kind = nkind[node];
        if (kind == 0u) {
            continue;
        }
        let n = vec2<f64>(nvals[2u * node], nvals[2u * node + 1u]);
        let g = vec2<f64>(l.x * n.x - l.y * n.y, l.x * n.y + l.y * n.x);
        let m2 = g.x * g.x + g.y * g.y;
        bx.a2_lo = mn(bx.a2_lo, m2);
        bx.a2_hi = mx(bx.a2_hi, m2);
        if (kind == 2u) {
            bx.re_lo = mn(bx.re_lo, g.x);
            bx.re_hi = mx(bx.re_hi, g.x);
            bx.im_lo = mn(bx.im_lo, g.y);
            bx.im_hi = mx(bx.im_hi, g.y);
        }
    }
    return bx;
}

fn union_box(a: NodeBox, b: NodeBox) -> NodeBox {
    return NodeBox(
        mn(a.re_lo, b.re_lo), mx(a.re_hi, b.re_hi),
        mn(a.im_lo, b.im_lo), mx(a.im_hi, b.im_hi),
        mn(a.a2_lo, b.a2_lo), mx(a.a2_hi, b.a2_hi),
    );
}

fn magnitude(v: f64) -> f64 {
    // |v| of a bound; the empty box's ±1e300 count as no size.
    return select(abs(v), f64(0.0), abs(v) >= BIG);
}

fn box_flags(u: NodeBox) -> u32 {
    let size = mx(mx(magnitude(u.re_lo), magnitude(u.re_hi)), mx(magnitude(u.im_lo), magnitude(u.im_hi)));
    let by = WIDEN * size;
    let re_lo = u.re_lo - by;
    let re_hi = u.re_hi + by;
    let im_lo = u.im_lo - by;
    let im_hi = u.im_hi + by;
    let by2 = WIDEN * magnitude(u.a2_hi);
    let a2_lo = u.a2_lo - by2;
    let a2_hi = u.a2_hi + by2;
    let one = f64(1.0);
    let zero = f64(0.0);
    var f = 0u;
    if (meets(re_lo, re_hi, -one - NEAR_ZERO, -one + NEAR_ZERO) && meets(im_lo, im_hi, -NEAR_ZERO, NEAR_ZERO)) {
        f = f | 1u;
    }
    if (meets(im_lo, im_hi, zero, zero)) {
        f = f | 2u;
    }
    if (meets(a2_lo, a2_hi, one, one)) {
        f = f | 4u;
    }
    return f;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= params.count) {
        return;
    }
    let task = params.task0 + gid.x;
    let job = task / params.blocks;
    let b = task % params.blocks;
    let t0 = jobs[3u * job];
    let l0 = jobs[3u * job + 1u];
    let overflow = jobs[3u * job + 2u];
    let r0 = b * params.rows_per_block;
    let r1 = min((b + 1u) * params.rows_per_block, params.amplitude_points - 1u);
    let nw = params.freq_points;
    let base = gid.x * params.words;
    for (var k = 0u; k < params.words; k = k + 1u) {
        out[base + k] = 0u;
    }
    var here = column_box(t0, l0, 0u, r0, r1);
    for (var j = 0u; j < nw; j = j + 1u) {
        let next = column_box(t0, l0, j + 1u, r0, r1);
        var f = box_flags(union_box(here, next));
        if (overflow != 0u) {
            f = 7u;
        }
        out[base + j / 4u] = out[base + j / 4u] | (f << (8u * (j % 4u)));
        here = next;
    }
}
