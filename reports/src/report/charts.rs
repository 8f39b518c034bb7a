//! The report's statistical charts as inline SVG, in the style of [`crate::plots`]: margin
//! histograms, parameter-pair heatmaps and eigenvalue density maps. Each chart's size is
//! fixed by its bins, never by the number of cases. Cells of one colour are drawn as one
//! `<path>` of rectangles, which keeps dense grids small.

use std::fmt::Write as _;

use super::aggregate::{slog, EIG_IM, EIG_PIVOT, EIG_RE};
use super::stats::{FineHist, Grid2, MetricAgg, MetricDef, PairGrid, Scale};
use crate::plots::{c1, esc, fmt_num, nice125, C_CRIT, C_FRAME, C_GRID, C_TEXT_DIM};

/// Viridis at nine stops: dark (low) to yellow (high).
const VIRIDIS: [(u8, u8, u8); 9] = [
    (0x44, 0x01, 0x54),
    (0x47, 0x2d, 0x7b),
    (0x3b, 0x52, 0x8b),
    (0x2c, 0x72, 0x8e),
    (0x21, 0x91, 0x8c),
    (0x28, 0xae, 0x80),
    (0x5e, 0xc9, 0x62),
    (0xad, 0xdc, 0x30),
    (0xfd, 0xe7, 0x25),
];

/// Colour levels of the heatmaps and density maps.
pub const LEVELS: usize = 16;

/// The colour of level `i` of `n` (0: darkest).
pub fn level_color(i: usize, n: usize) -> String {
    let t = if n <= 1 {
        0.0
    } else {
        i as f64 / (n - 1) as f64
    };
    let x = t * (VIRIDIS.len() - 1) as f64;
    let k = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - k as f64;
    let (a, b) = (VIRIDIS[k], VIRIDIS[k + 1]);
    let mix = |p: u8, q: u8| (p as f64 + f * (q as f64 - p as f64)).round() as u8;
    format!(
        "#{:02x}{:02x}{:02x}",
        mix(a.0, b.0),
        mix(a.1, b.1),
        mix(a.2, b.2)
    )
}

const C_BAR: &str = "#1f77b4";
const C_SPECIAL: &str = "#ff7f0e";
const FONT: &str = "DejaVu Sans, Arial, Helvetica, sans-serif";

fn open(o: &mut String, w: f64, h: f64, title: &str, class: &str) {
    let _ = writeln!(
        o,
        r##"<svg class="{class}" xmlns="http://www.w3.org/2000/svg" version="1.1" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="{FONT}" font-size="10" fill="#222222" role="img"><title>{t}</title><rect x="0" y="0" width="{w}" height="{h}" fill="#ffffff"/>"##,
        w = c1(w),
        h = c1(h),
        t = esc(title)
    );
}

fn text(o: &mut String, x: f64, y: f64, anchor: &str, size: f64, s: &str) {
    let _ = writeln!(
        o,
        r#"<text x="{}" y="{}" text-anchor="{anchor}" font-size="{}">{}</text>"#,
        c1(x),
        c1(y),
        c1(size),
        esc(s)
    );
}

fn frame(o: &mut String, x0: f64, y0: f64, x1: f64, y1: f64) {
    let _ = writeln!(
        o,
        r#"<rect x="{}" y="{}" width="{}" height="{}" fill="none" stroke="{C_FRAME}" stroke-width="1"/>"#,
        c1(x0),
        c1(y0),
        c1(x1 - x0),
        c1(y1 - y0)
    );
}

/// Rectangles as `M x y h w v h h -w z` sub-paths of one path.
fn rect_path(d: &mut String, x: f64, y: f64, w: f64, h: f64) {
    let _ = write!(d, "M{} {}h{}v{}h{}z", c1(x), c1(y), c1(w), c1(h), c1(-w));
}

/// Tick values at a 1-2-5 step over [lo, hi], about `n` of them.
fn ticks(lo: f64, hi: f64, n: f64) -> Vec<f64> {
    if hi.is_nan() || lo.is_nan() || hi <= lo {
        return vec![lo];
    }
    let step = nice125((hi - lo) / n);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + 1e-9 * step && out.len() < 50 {
        out.push(if t.abs() < 1e-12 * step { 0.0 } else { t });
        t += step;
    }
    out
}

/// A count axis label: 750, 20k, 1.5M.
fn count_label(v: f64) -> String {
    let (x, unit) = if v >= 1e6 {
        (v / 1e6, "M")
    } else if v >= 1e4 {
        (v / 1e3, "k")
    } else {
        (v, "")
    };
    format!("{}{unit}", fmt_num((x * 100.0).round() / 100.0))
}

/// A short number: 3 significant digits, scientific outside 1e-3..1e5.
pub fn short(v: f64) -> String {
    if v == f64::INFINITY {
        return "+∞".into();
    }
    if v == f64::NEG_INFINITY {
        return "−∞".into();
    }
    if !v.is_finite() {
        return "–".into();
    }
    let a = v.abs();
    let s = if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{v:.2e}")
    } else if a >= 100.0 {
        format!("{v:.1}")
    } else if a >= 1.0 {
        format!("{v:.3}")
    } else {
        format!("{v:.4}")
    };
    let s = if s.contains('.') && !s.contains('e') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    s.replace('-', "−")
}

/// Ticks of a log10 axis over [lo, hi] (in decades): 1-2-5 × 10^k, thinned to whole
/// decades when there are many, the ends labelled when none falls inside.
fn log_ticks(lo: f64, hi: f64) -> Vec<(f64, String)> {
    let mut all = Vec::new();
    for k in (lo.floor() as i32)..=(hi.ceil() as i32) {
        for m in [1.0, 2.0, 5.0] {
            let v: f64 = m * 10f64.powi(k);
            let t = v.log10();
            if t >= lo - 1e-9 && t <= hi + 1e-9 {
                all.push((t, m == 1.0, short(v)));
            }
        }
    }
    let decades: Vec<_> = all.iter().filter(|t| t.1).cloned().collect();
    let pick = if all.len() > 6 && decades.len() >= 2 {
        decades
    } else {
        all
    };
    let mut v: Vec<(f64, String)> = pick.into_iter().map(|t| (t.0, t.2)).collect();
    if v.len() > 6 {
        let step = v.len().div_ceil(6);
        v = v.into_iter().step_by(step).collect();
    }
    if v.len() < 2 {
        v = vec![(lo, short(10f64.powf(lo))), (hi, short(10f64.powf(hi)))];
    }
    v
}

const H_W: f64 = 330.0;
const H_H: f64 = 180.0;
const H_X0: f64 = 42.0;
const H_X1: f64 = 240.0;
const H_Y0: f64 = 26.0;
const H_Y1: f64 = 140.0;

/// A histogram of one margin of one loop: the display bins over the occupied range, then
/// separate bars for the values outside the fine range, +∞, −∞ and null (only those that
/// occur), all on one count axis.
pub fn histogram_svg(title: &str, def: &MetricDef, m: &MetricAgg) -> String {
    let mut o = String::with_capacity(4096);
    open(&mut o, H_W, H_H, title, "hist");
    text(&mut o, H_W / 2.0, 15.0, "middle", 11.0, title);
    let bins = m.hist.display_bins(30);
    let h: &FineHist = &m.hist;
    let extras: Vec<(&str, u64)> = [
        ("below", h.below),
        ("above", h.above),
        ("+∞", m.pos_inf),
        ("−∞", m.neg_inf),
        ("null", m.null),
    ]
    .into_iter()
    .filter(|e| e.1 > 0)
    .collect();
    let peak = bins
        .iter()
        .map(|b| b.2)
        .chain(extras.iter().map(|e| e.1))
        .max()
        .unwrap_or(0)
        .max(1);
    let ytop = nice125(peak as f64).max(1.0);
    let ymap = |c: f64| H_Y1 - c / ytop * (H_Y1 - H_Y0);
    for t in ticks(0.0, ytop, 3.0)
        .into_iter()
        .filter(|t| t.fract() == 0.0)
    {
        let y = ymap(t);
        let _ = writeln!(
            o,
            r#"<line x1="{}" y1="{}" x2="{}" y2="{}" stroke="{C_GRID}" stroke-width="1"/>"#,
            c1(H_X0),
            c1(y),
            c1(H_X1),
            c1(y)
        );
        text(&mut o, H_X0 - 4.0, y + 3.0, "end", 9.0, &count_label(t));
    }
    if let (Some(first), Some(last)) = (bins.first(), bins.last()) {
        let (lo, hi) = (first.0, last.1);
        let xmap = |v: f64| H_X0 + (v - lo) / (hi - lo) * (H_X1 - H_X0);
        let mut d = String::new();
        for &(a, b, c) in &bins {
            if c > 0 {
                rect_path(
                    &mut d,
                    xmap(a),
                    ymap(c as f64),
                    xmap(b) - xmap(a),
                    ymap(0.0) - ymap(c as f64),
                );
            }
        }
        let _ = writeln!(o, r#"<path fill="{C_BAR}" stroke="none" d="{d}"/>"#);
        let tick_values: Vec<(f64, String)> = match def.scale {
            Scale::Linear => ticks(lo, hi, 4.0)
                .into_iter()
                .map(|t| (t, fmt_num(t)))
                .collect(),
            Scale::Log10 => log_ticks(lo, hi),
        };
        for (t, label) in tick_values {
            let x = xmap(t);
            let _ = writeln!(
                o,
                r#"<line x1="{}" y1="{}" x2="{}" y2="{}" stroke="{C_FRAME}" stroke-width="1"/>"#,
                c1(x),
                c1(H_Y1),
                c1(x),
                c1(H_Y1 + 4.0)
            );
            text(&mut o, x, H_Y1 + 14.0, "middle", 9.0, &label);
        }
    } else {
        text(
            &mut o,
            (H_X0 + H_X1) / 2.0,
            (H_Y0 + H_Y1) / 2.0,
            "middle",
            10.0,
            "no finite values",
        );
    }
    frame(&mut o, H_X0, H_Y0, H_X1, H_Y1);
    text(
        &mut o,
        (H_X0 + H_X1) / 2.0,
        H_Y1 + 28.0,
        "middle",
        9.0,
        &format!("{} ({})", def.label, def.unit),
    );
    // Separate bars for values without a place on the axis.
    let bw = 14.0;
    for (i, (label, c)) in extras.iter().enumerate() {
        let x = H_X1 + 12.0 + i as f64 * (bw + 8.0);
        let _ = writeln!(
            o,
            r#"<rect class="special" x="{}" y="{}" width="{}" height="{}" fill="{C_SPECIAL}"><title>{}: {c}</title></rect>"#,
            c1(x),
            c1(ymap(*c as f64)),
            c1(bw),
            c1(ymap(0.0) - ymap(*c as f64)),
            esc(label)
        );
        text(&mut o, x + bw / 2.0, H_Y1 + 12.0, "middle", 8.0, label);
    }
    let _ = writeln!(
        o,
        r#"<text x="{}" y="{}" text-anchor="end" font-size="9" fill="{C_TEXT_DIM}">n = {}</text>"#,
        c1(H_W - 6.0),
        c1(H_Y0 - 4.0),
        m.finite + m.pos_inf + m.neg_inf + m.null
    );
    o.push_str("</svg>\n");
    o
}

const M_W: f64 = 330.0;
const M_H: f64 = 300.0;
const M_X0: f64 = 58.0;
const M_X1: f64 = 258.0;
const M_Y0: f64 = 30.0;
const M_Y1: f64 = 230.0;

/// A heatmap of the worst (smallest) per-case value in each cell of a parameter pair, with
/// a colour bar; empty cells are left blank and cells holding failed cases are crossed.
#[allow(clippy::too_many_arguments)]
pub fn heatmap_svg(
    title: &str,
    x_name: &str,
    y_name: &str,
    x_range: (f64, f64),
    y_range: (f64, f64),
    n: usize,
    g: &PairGrid,
    failed: &[u32],
    unit: &str,
) -> String {
    let mut o = String::with_capacity(8192);
    open(&mut o, M_W, M_H, title, "heat");
    text(&mut o, M_W / 2.0, 16.0, "middle", 11.0, title);
    let vals: Vec<f64> = g
        .cells
        .iter()
        .filter(|c| c.count > 0)
        .map(|c| c.min)
        .collect();
    let vlo = vals.iter().copied().fold(f64::INFINITY, f64::min);
    let vhi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (cw, ch) = ((M_X1 - M_X0) / n as f64, (M_Y1 - M_Y0) / n as f64);
    let level = |v: f64| -> usize {
        if vhi > vlo {
            (((v - vlo) / (vhi - vlo)) * (LEVELS as f64 - 1.0)).round() as usize
        } else {
            LEVELS / 2
        }
    };
    let mut paths = vec![String::new(); LEVELS];
    let mut crosses = String::new();
    for j in 0..n {
        for i in 0..n {
            let cell = j * n + i;
            let (x, y) = (M_X0 + i as f64 * cw, M_Y1 - (j + 1) as f64 * ch);
            if g.cells[cell].count > 0 {
                rect_path(
                    &mut paths[level(g.cells[cell].min).min(LEVELS - 1)],
                    x,
                    y,
                    cw,
                    ch,
                );
            }
            if failed.get(cell).is_some_and(|&f| f > 0) {
                let _ = write!(
                    crosses,
                    "M{} {}l{} {}M{} {}l{} {}",
                    c1(x + 2.0),
                    c1(y + 2.0),
                    c1(cw - 4.0),
                    c1(ch - 4.0),
                    c1(x + cw - 2.0),
                    c1(y + 2.0),
                    c1(-(cw - 4.0)),
                    c1(ch - 4.0)
                );
            }
        }
    }
    for (k, d) in paths.iter().enumerate() {
        if !d.is_empty() {
            let _ = writeln!(o, r#"<path fill="{}" d="{d}"/>"#, level_color(k, LEVELS));
        }
    }
    if !crosses.is_empty() {
        let _ = writeln!(
            o,
            r#"<path class="failed" stroke="{C_CRIT}" stroke-width="1.4" fill="none" d="{crosses}"/>"#
        );
    }
    frame(&mut o, M_X0, M_Y0, M_X1, M_Y1);
    // Axis ends and middle.
    for (k, v) in [x_range.0, 0.5 * (x_range.0 + x_range.1), x_range.1]
        .iter()
        .enumerate()
    {
        let x = M_X0 + k as f64 * 0.5 * (M_X1 - M_X0);
        text(&mut o, x, M_Y1 + 12.0, "middle", 9.0, &short(*v));
    }
    for (k, v) in [y_range.0, 0.5 * (y_range.0 + y_range.1), y_range.1]
        .iter()
        .enumerate()
    {
        let y = M_Y1 - k as f64 * 0.5 * (M_Y1 - M_Y0);
        text(&mut o, M_X0 - 4.0, y + 3.0, "end", 9.0, &short(*v));
    }
    text(
        &mut o,
        (M_X0 + M_X1) / 2.0,
        M_Y1 + 26.0,
        "middle",
        10.0,
        x_name,
    );
    let _ = writeln!(
        o,
        r#"<text x="14" y="{}" text-anchor="middle" font-size="10" transform="rotate(-90 14 {})">{}</text>"#,
        c1((M_Y0 + M_Y1) / 2.0),
        c1((M_Y0 + M_Y1) / 2.0),
        esc(y_name)
    );
    // Colour bar.
    let (bx, bw) = (M_X1 + 14.0, 12.0);
    let lh = (M_Y1 - M_Y0) / LEVELS as f64;
    for k in 0..LEVELS {
        let _ = writeln!(
            o,
            r#"<rect x="{}" y="{}" width="{}" height="{}" fill="{}"/>"#,
            c1(bx),
            c1(M_Y1 - (k + 1) as f64 * lh),
            c1(bw),
            c1(lh + 0.3),
            level_color(k, LEVELS)
        );
    }
    frame(&mut o, bx, M_Y0, bx + bw, M_Y1);
    if !vals.is_empty() {
        text(&mut o, bx + bw + 3.0, M_Y1, "start", 9.0, &short(vlo));
        text(&mut o, bx + bw + 3.0, M_Y0 + 8.0, "start", 9.0, &short(vhi));
    }
    text(
        &mut o,
        bx + bw + 3.0,
        (M_Y0 + M_Y1) / 2.0,
        "start",
        9.0,
        unit,
    );
    let _ = writeln!(
        o,
        r#"<text x="{}" y="{}" font-size="9" fill="{C_TEXT_DIM}">cell colour: worst case in the cell; × failed case; blank: no case</text>"#,
        c1(M_X0 - 40.0),
        c1(M_H - 10.0)
    );
    o.push_str("</svg>\n");
    o
}

/// The occupied part of a density grid (always with the column of `zero_x` and the bottom
/// row), padded by three cells, its cells merged by whole factors into at most
/// `max_nx` × `max_ny`.
pub fn crop(g: &Grid2, zero_x: f64, max_nx: usize, max_ny: usize) -> Grid2 {
    let mut i0 = super::stats::bin(zero_x, g.x, g.nx).unwrap_or(0);
    let mut i1 = i0;
    let mut j1 = 0;
    for j in 0..g.ny {
        for i in 0..g.nx {
            if g.counts[j * g.nx + i] > 0 {
                i0 = i0.min(i);
                i1 = i1.max(i);
                j1 = j1.max(j);
            }
        }
    }
    let (i0, i1, j1) = (
        i0.saturating_sub(3),
        (i1 + 3).min(g.nx - 1),
        (j1 + 3).min(g.ny - 1),
    );
    let fx = (i1 - i0 + 1).div_ceil(max_nx);
    let fy = (j1 + 1).div_ceil(max_ny);
    let nx = (i1 - i0 + 1).div_ceil(fx);
    let ny = (j1 + 1).div_ceil(fy);
    let (wx, wy) = ((g.x.1 - g.x.0) / g.nx as f64, (g.y.1 - g.y.0) / g.ny as f64);
    let mut out = Grid2::new(
        nx,
        ny,
        (g.x.0 + i0 as f64 * wx, g.x.0 + (i0 + nx * fx) as f64 * wx),
        (g.y.0, g.y.0 + (ny * fy) as f64 * wy),
    );
    out.outside = g.outside;
    for j in 0..=j1 {
        for i in i0..=i1 {
            out.counts[(j / fy) * nx + (i - i0) / fx] += g.counts[j * g.nx + i];
        }
    }
    out
}

const D_W: f64 = 720.0;
const D_H: f64 = 380.0;
const D_X0: f64 = 64.0;
const D_X1: f64 = 650.0;
const D_Y0: f64 = 30.0;
const D_Y1: f64 = 320.0;

/// Density of eigenvalues over (Re, Im ≥ 0) on asinh axes ([`EIG_PIVOT`]): colour levels
/// on log10(count), the imaginary axis marked, and optional points (the nominal case's
/// eigenvalues) drawn over the cloud.
pub fn density_svg(title: &str, full: &Grid2, points: &[(f64, f64)]) -> String {
    let g = &crop(full, slog(0.0), 120, 60);
    let mut o = String::with_capacity(16384);
    open(&mut o, D_W, D_H, title, "density");
    text(&mut o, D_W / 2.0, 16.0, "middle", 11.0, title);
    let xmap = |u: f64| D_X0 + (u - g.x.0) / (g.x.1 - g.x.0) * (D_X1 - D_X0);
    let ymap = |u: f64| D_Y1 - (u - g.y.0) / (g.y.1 - g.y.0) * (D_Y1 - D_Y0);
    let peak = g.counts.iter().copied().max().unwrap_or(0);
    let lpeak = (peak.max(1) as f64).log10();
    let (cw, ch) = ((D_X1 - D_X0) / g.nx as f64, (D_Y1 - D_Y0) / g.ny as f64);
    let mut paths = vec![String::new(); LEVELS];
    for j in 0..g.ny {
        for i in 0..g.nx {
            let c = g.counts[j * g.nx + i];
            if c == 0 {
                continue;
            }
            let t = if lpeak > 0.0 {
                (c as f64).log10() / lpeak
            } else {
                1.0
            };
            let k = (t * (LEVELS as f64 - 1.0)).round() as usize;
            rect_path(
                &mut paths[k.min(LEVELS - 1)],
                D_X0 + i as f64 * cw,
                D_Y1 - (j + 1) as f64 * ch,
                cw,
                ch,
            );
        }
    }
    for (k, d) in paths.iter().enumerate() {
        if !d.is_empty() {
            let _ = writeln!(o, r#"<path fill="{}" d="{d}"/>"#, level_color(k, LEVELS));
        }
    }
    // Ticks at 0 and ±10^k inside the shown range; ±(2, 5)·10^k too when few decades show.
    let inside = |u: f64, r: (f64, f64)| u >= r.0 - 1e-9 && u <= r.1 + 1e-9;
    let decades = |lo: f64, hi: f64, shown: (f64, f64)| -> Vec<f64> {
        let pick = |ms: &[f64]| {
            let mut v = vec![0.0];
            for k in -2..=5 {
                for &m in ms {
                    let x = m * 10f64.powi(k);
                    if x > EIG_PIVOT * 5.0 {
                        if x <= hi {
                            v.push(x);
                        }
                        if -x >= lo {
                            v.push(-x);
                        }
                    }
                }
            }
            v.retain(|&x| inside(slog(x), shown));
            v
        };
        let v = pick(&[1.0]);
        if v.len() >= 4 {
            v
        } else {
            pick(&[1.0, 2.0, 5.0])
        }
    };
    for v in decades(EIG_RE.0, EIG_RE.1, g.x) {
        let x = xmap(slog(v));
        let _ = writeln!(
            o,
            r#"<line x1="{}" y1="{}" x2="{}" y2="{}" stroke="{C_GRID}" stroke-width="0.6"/>"#,
            c1(x),
            c1(D_Y0),
            c1(x),
            c1(D_Y1)
        );
        text(&mut o, x, D_Y1 + 13.0, "middle", 9.0, &short(v));
    }
    for v in decades(EIG_IM.0, EIG_IM.1, g.y) {
        let y = ymap(slog(v));
        let _ = writeln!(
            o,
            r#"<line x1="{}" y1="{}" x2="{}" y2="{}" stroke="{C_GRID}" stroke-width="0.6"/>"#,
            c1(D_X0),
            c1(y),
            c1(D_X1),
            c1(y)
        );
        text(&mut o, D_X0 - 4.0, y + 3.0, "end", 9.0, &short(v));
    }
    let x0 = xmap(slog(0.0));
    let _ = writeln!(
        o,
        r#"<line class="stability" x1="{}" y1="{}" x2="{}" y2="{}" stroke="{C_CRIT}" stroke-width="1.2" stroke-dasharray="5 3"/>"#,
        c1(x0),
        c1(D_Y0),
        c1(x0),
        c1(D_Y1)
    );
    let mut d = String::new();
    for &(re, im) in points {
        let (x, y) = (xmap(slog(re)), ymap(slog(im.abs())));
        if (D_X0..=D_X1).contains(&x) && (D_Y0..=D_Y1).contains(&y) {
            let _ = write!(
                d,
                "M{} {}m-2.5 0a2.5 2.5 0 1 0 5 0a2.5 2.5 0 1 0 -5 0",
                c1(x),
                c1(y)
            );
        }
    }
    if !d.is_empty() {
        let _ = writeln!(
            o,
            r##"<path class="nominal" fill="none" stroke="#d62728" stroke-width="1" d="{d}"/>"##
        );
    }
    frame(&mut o, D_X0, D_Y0, D_X1, D_Y1);
    text(
        &mut o,
        (D_X0 + D_X1) / 2.0,
        D_Y1 + 28.0,
        "middle",
        10.0,
        "Re λ (1/s), asinh scale",
    );
    let _ = writeln!(
        o,
        r#"<text x="16" y="{}" text-anchor="middle" font-size="10" transform="rotate(-90 16 {})">Im λ (rad/s), asinh scale</text>"#,
        c1((D_Y0 + D_Y1) / 2.0),
        c1((D_Y0 + D_Y1) / 2.0)
    );
    let (bx, bw) = (D_X1 + 14.0, 12.0);
    let lh = (D_Y1 - D_Y0) / LEVELS as f64;
    for k in 0..LEVELS {
        let _ = writeln!(
            o,
            r#"<rect x="{}" y="{}" width="{}" height="{}" fill="{}"/>"#,
            c1(bx),
            c1(D_Y1 - (k + 1) as f64 * lh),
            c1(bw),
            c1(lh + 0.3),
            level_color(k, LEVELS)
        );
    }
    frame(&mut o, bx, D_Y0, bx + bw, D_Y1);
    text(&mut o, bx + bw + 3.0, D_Y1, "start", 9.0, "1");
    text(
        &mut o,
        bx + bw + 3.0,
        D_Y0 + 8.0,
        "start",
        9.0,
        &peak.to_string(),
    );
    text(&mut o, bx, D_Y1 + 28.0, "start", 9.0, "count (log)");
    let _ = writeln!(
        o,
        r#"<text x="{}" y="{}" font-size="9" fill="{C_TEXT_DIM}">○ nominal case   dashed: Re λ = 0</text>"#,
        c1(D_X0),
        c1(D_H - 8.0)
    );
    o.push_str("</svg>\n");
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::stats::MARGIN_METRICS;

    #[test]
    fn histogram_shows_infinite_and_null_counts_as_their_own_bars() {
        let def = &MARGIN_METRICS[1];
        let mut m = MetricAgg::new(def);
        for v in [3.0, 4.0, 5.5] {
            m.add(Some(v), 1);
        }
        m.add(Some(f64::INFINITY), 2);
        m.add(None, 3);
        let svg = histogram_svg("t", def, &m);
        assert_eq!(svg.matches(r#"class="special""#).count(), 2);
        assert!(svg.contains("+∞: 1") && svg.contains("null: 1"));
        assert!(!svg.contains("NaN") && !svg.contains("inf"));
    }

    #[test]
    fn crop_keeps_every_count_and_the_imaginary_axis() {
        let mut g = Grid2::new(480, 240, (-10.0, 5.0), (0.0, 8.0));
        g.add(-3.0, 1.0);
        g.add(-2.9, 1.2);
        g.add(-9.9, 7.9);
        let c = crop(&g, 0.0, 120, 60);
        assert_eq!(c.counts.iter().sum::<u64>(), 3);
        assert!(c.nx <= 120 && c.ny <= 60);
        assert!(c.x.0 <= -9.9 && c.x.1 >= 0.0 && c.y.1 >= 7.9);
        let mut near = Grid2::new(480, 240, (-10.0, 5.0), (0.0, 8.0));
        near.add(-1.0, 0.5);
        let c = crop(&near, 0.0, 120, 60);
        assert!(
            c.x.0 <= -1.0 && c.x.1 >= 0.0 && c.x.1 - c.x.0 < 2.0,
            "{:?}",
            c.x
        );
    }

    #[test]
    fn colours_run_from_dark_to_yellow() {
        assert_eq!(level_color(0, LEVELS), "#440154");
        assert_eq!(level_color(LEVELS - 1, LEVELS), "#fde725");
    }
}
