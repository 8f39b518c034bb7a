//! SVG plots of a SISO loop transfer function `L(jω)`: Bode, Nichols and Nyquist.
//!
//! Every plot is a standalone SVG 1.1 document written by hand (no plotting dependency):
//! `xmlns`, `viewBox`, explicit `width`/`height`, a white background, no scripts, no CSS,
//! no external references and no element ids, so several plots can be inlined into one
//! HTML page. Coordinates are rounded to 0.1 px and a curve keeps at most [`MAX_POINTS`]
//! samples (uniform decimation in index). Non-finite samples (and, on the Bode frequency
//! axis, non-positive frequencies) break the curve; curves are clipped to the plot box,
//! points absurdly far outside being clamped first, so no `NaN` or `inf` reaches the file.
//!
//! Conventions:
//! * phase is unwrapped continuously along the sample order (a step between neighbours is
//!   taken as the one in (−180°, 180°]), so the frequency grid must resolve the phase
//!   (less than 180° per step, e.g. for a pure delay). The starting branch follows the
//!   low-frequency slope of the gain: `n` integrators (−20·n dB/decade) start near −90·n°.
//! * markers are placed at their frequency by interpolation between the two samples that
//!   bracket it (gain in dB and unwrapped phase, linear in log ω).
//! * overlays ([`LoopPlotData::extra`], e.g. the −1/N(a) describing-function locus) are
//!   complex points in the L plane; Nichols shows them as gain 20·log10|z| dB against
//!   arg z, unwrapped along the list and drawn next to every critical point shown.

use std::f64::consts::LN_2;
use std::fmt::Write as _;

/// The most samples drawn for one curve; longer responses are decimated uniformly in index.
pub const MAX_POINTS: usize = 4000;

/// A frequency of interest (crossover, phase crossover, …) shown on every plot.
#[derive(Clone, Debug, PartialEq)]
pub struct Marker {
    pub freq_rad_s: f64,
    /// e.g. `"PM 49.5° @ 0.839 rad/s"`.
    pub label: String,
}

/// One loop response to plot.
#[derive(Clone, Copy, Debug)]
pub struct LoopPlotData<'a> {
    pub title: &'a str,
    /// Frequencies (rad/s), normally increasing; same length as `response` (the longer
    /// slice is cut to the shorter one).
    pub freq_rad_s: &'a [f64],
    /// `L(jω)` as `(re, im)` at each frequency.
    pub response: &'a [(f64, f64)],
    pub markers: &'a [Marker],
    /// Complex-plane overlays for Nyquist and Nichols (legend label, points `(re, im)`),
    /// e.g. the −1/N(a) locus of a describing function, ordered by increasing amplitude.
    pub extra: &'a [(&'a str, Vec<(f64, f64)>)],
}

type P = (f64, f64);

const C_LOOP: &str = "#1f77b4";
pub(crate) const C_CRIT: &str = "#d62728";
pub(crate) const C_FRAME: &str = "#333333";
pub(crate) const C_GRID: &str = "#dddddd";
const C_GRID_MINOR: &str = "#f0f0f0";
pub(crate) const C_TEXT_DIM: &str = "#555555";
const C_CONTOUR: &str = "#8c8c8c";
const MARKER_COLORS: [&str; 4] = ["#2ca02c", "#9467bd", "#8c564b", "#17becf"];
const EXTRA_COLORS: [&str; 4] = ["#ff7f0e", "#e377c2", "#bcbd22", "#7f7f7f"];

/// Gains beyond ±this many dB do not widen the axes (they are clipped at the plot box).
const DB_RANGE_LIMIT: f64 = 240.0;

// ---------------------------------------------------------------------------------------
// Public entry points
// ---------------------------------------------------------------------------------------

const BODE_W: f64 = 720.0;
const BODE_H: f64 = 560.0;
const BODE_MAG: Rect = Rect {
    x0: 80.0,
    y0: 48.0,
    x1: 700.0,
    y1: 268.0,
};
const BODE_PHASE: Rect = Rect {
    x0: 80.0,
    y0: 290.0,
    x1: 700.0,
    y1: 510.0,
};

/// Bode diagram: gain (dB) and unwrapped phase (deg) against log ω in two stacked panels,
/// with the 0 dB and −180° (+ k·360°) reference lines and the markers as labelled
/// vertical lines.
pub fn bode_svg(d: &LoopPlotData) -> String {
    let s = series(d);
    let lay = bode_layout_of(&s);
    let mut o = svg_open(BODE_W, BODE_H, title_or(d.title, "Bode diagram"));

    // Magnitude panel.
    let mb = BODE_MAG;
    log_x_grid(&mut o, &mb, &lay.freq, false);
    lin_y_grid(&mut o, &mb, &lay.mag, lay.mag_step);
    hline(&mut o, &mb, lay.mag.map(0.0), "#555555", 1.0, Some("6 3"));
    let mag_pts: Vec<Option<P>> = (0..s.w.len())
        .map(|i| {
            if s.w_ok(i) {
                px(lay.freq.map(s.w[i]), lay.mag.map(s.db[i]), &mb)
            } else {
                None
            }
        })
        .collect();
    curve(
        &mut o,
        &clip_path(&decimate(&mag_pts, MAX_POINTS), &mb),
        &format!(r#"class="mag" stroke="{C_LOOP}" stroke-width="1.6""#),
    );
    frame(&mut o, &mb);
    y_title(&mut o, &mb, "Magnitude (dB)");

    // Phase panel.
    let pb = BODE_PHASE;
    log_x_grid(&mut o, &pb, &lay.freq, true);
    lin_y_grid(&mut o, &pb, &lay.phase, lay.phase_step);
    // All critical lines when few, else −180° and the one the loop is judged against.
    let mut crits = critical_phases(lay.phase.lo, lay.phase.hi);
    if crits.len() > 6 {
        let primary = primary_critical(&s);
        crits.retain(|&c| c == -180.0 || c == primary);
    }
    for &c in &crits {
        hline(&mut o, &pb, lay.phase.map(c), C_CRIT, 0.9, Some("6 3"));
    }
    let ph_pts: Vec<Option<P>> = (0..s.w.len())
        .map(|i| {
            if s.w_ok(i) {
                px(lay.freq.map(s.w[i]), lay.phase.map(s.ph[i]), &pb)
            } else {
                None
            }
        })
        .collect();
    curve(
        &mut o,
        &clip_path(&decimate(&ph_pts, MAX_POINTS), &pb),
        &format!(r#"class="phase" stroke="{C_LOOP}" stroke-width="1.6""#),
    );
    frame(&mut o, &pb);
    y_title(&mut o, &pb, "Phase (deg)");
    x_title(&mut o, &pb, "Frequency ω (rad/s)");

    // Markers: vertical lines across both panels, labels beside the line.
    let mut taken: Vec<(usize, f64, f64)> = Vec::new();
    for (i, m) in d.markers.iter().enumerate() {
        if !(m.freq_rad_s.is_finite() && m.freq_rad_s > 0.0) {
            continue;
        }
        let x = lay.freq.map(m.freq_rad_s);
        if !(x >= mb.x0 - 0.05 && x <= mb.x1 + 0.05) {
            continue;
        }
        let color = MARKER_COLORS[i % MARKER_COLORS.len()];
        let _ = writeln!(
            o,
            r#"<line class="marker" x1="{x}" y1="{y0}" x2="{x}" y2="{y1}" stroke="{color}" stroke-width="1.2" stroke-dasharray="5 3"/>"#,
            x = c1(x),
            y0 = c1(mb.y0),
            y1 = c1(pb.y1),
        );
        // Candidates: (panel, side); the label occupies about 13 px beside the line.
        let mut choice = (0usize, x + 11.0, x + 2.0, x + 14.0);
        for (panel, right) in [(0usize, true), (0, false), (1, true), (1, false)] {
            let (ax, lo, hi) = if right {
                (x + 11.0, x + 2.0, x + 14.0)
            } else {
                (x - 3.0, x - 14.0, x - 2.0)
            };
            let inside = lo >= mb.x0 && hi <= mb.x1;
            let free = taken
                .iter()
                .all(|&(p, l, h)| p != panel || hi < l || lo > h);
            if inside && free {
                choice = (panel, ax, lo, hi);
                break;
            }
        }
        taken.push((choice.0, choice.2, choice.3));
        let top = if choice.0 == 0 { mb.y0 } else { pb.y0 } + 4.0;
        // Text reads upwards, ending 4 px below the panel top, on a translucent backing.
        let len = text_width(&m.label, 11.0);
        let _ = writeln!(
            o,
            r##"<g transform="translate({},{}) rotate(-90)"><rect x="{}" y="-9" width="{}" height="12" fill="#ffffff" fill-opacity="0.8"/><text class="marker-label" x="0" y="0" text-anchor="end" fill="{color}">{}</text></g>"##,
            c1(choice.1),
            c1(top),
            c1(-len - 2.0),
            c1(len + 4.0),
            esc(&m.label)
        );
    }
    if s.w.iter().enumerate().all(|(i, _)| !s.w_ok(i)) {
        no_data(&mut o, &mb);
    }
    o.push_str("</svg>\n");
    o
}

const NIC_W: f64 = 720.0;
const NIC_H: f64 = 480.0;
const NIC_BOX: Rect = Rect {
    x0: 70.0,
    y0: 45.0,
    x1: 505.0,
    y1: 425.0,
};

/// Nichols chart: open-loop gain (dB) against unwrapped phase (deg) over whole multiples
/// of 360°, with the critical points (−180° + k·360°, 0 dB), the closed-loop gain contours
/// |L/(1+L)| = 0, ±3, ±6 dB around them, the overlays, and the markers at their
/// (phase, gain).
pub fn nichols_svg(d: &LoopPlotData) -> String {
    nichols_with(d, &[])
}

/// Another response of the same loop drawn on a Nichols chart beside the main one (e.g. a
/// dispersed case next to the nominal), without markers.
#[derive(Clone, Copy, Debug)]
pub struct Curve<'a> {
    pub label: &'a str,
    pub freq_rad_s: &'a [f64],
    pub response: &'a [(f64, f64)],
}

const OTHER_COLORS: [&str; 4] = ["#9467bd", "#8c564b", "#e377c2", "#17becf"];

/// [`nichols_svg`] with further curves of the same loop: each is unwrapped like the main
/// one, then shifted by a whole number of turns to start on the main curve's branch; the
/// axes cover all of them.
pub fn nichols_overlay_svg(d: &LoopPlotData, others: &[Curve]) -> String {
    nichols_with(d, others)
}

fn nichols_with(d: &LoopPlotData, others: &[Curve]) -> String {
    let s = series(d);
    let n = s.db.len();
    let ok = |i: usize| s.db[i].is_finite() && s.ph[i].is_finite();
    let bx = NIC_BOX;
    let main_p0 = (0..n).find(|&i| ok(i)).map(|i| s.ph[i]);
    let other_pts: Vec<Vec<Option<P>>> = others
        .iter()
        .map(|c| {
            let o = series(&LoopPlotData {
                title: "",
                freq_rad_s: c.freq_rad_s,
                response: c.response,
                markers: &[],
                extra: &[],
            });
            let first = (0..o.db.len()).find(|&i| o.db[i].is_finite() && o.ph[i].is_finite());
            let shift = match (first, main_p0) {
                (Some(i), Some(p0)) => -360.0 * ((o.ph[i] - p0) / 360.0).round(),
                _ => 0.0,
            };
            (0..o.db.len())
                .map(|i| {
                    (o.db[i].is_finite() && o.ph[i].is_finite()).then(|| (o.ph[i] + shift, o.db[i]))
                })
                .collect()
        })
        .collect();

    // Phase range: whole multiples of 360°.
    let (mut plo, mut phi) = finite_min_max(
        (0..n)
            .filter(|&i| ok(i))
            .map(|i| s.ph[i])
            .chain(other_pts.iter().flatten().flatten().map(|p| p.0)),
    )
    .unwrap_or((-270.0, -90.0));
    plo = 360.0 * (plo / 360.0 + 1e-9).floor();
    phi = 360.0 * (phi / 360.0 - 1e-9).ceil();
    if phi - plo < 360.0 {
        phi = plo + 360.0;
    }
    let primary = primary_critical(&s).clamp(plo + 180.0, phi - 180.0);

    // Overlays as (phase, dB), shifted next to the primary critical point.
    let overlays: Vec<Vec<Option<P>>> = d
        .extra
        .iter()
        .map(|(_, pts)| {
            let ph = unwrap_list_deg(pts);
            let shift = ph
                .iter()
                .find(|v| v.is_finite())
                .map_or(0.0, |&p0| -360.0 * ((p0 - primary) / 360.0).round());
            pts.iter()
                .zip(&ph)
                .map(|(&(re, im), &p)| {
                    let g = gain_db(re, im);
                    (g.is_finite() && p.is_finite()).then_some((p + shift, g))
                })
                .collect()
        })
        .collect();

    // Gain range: the loop and overlays (within ±DB_RANGE_LIMIT), 0 dB, at least 40 dB.
    let gains = (0..n)
        .filter(|&i| ok(i))
        .map(|i| s.db[i])
        .chain(overlays.iter().flatten().flatten().map(|p| p.1))
        .chain(other_pts.iter().flatten().flatten().map(|p| p.1))
        .map(|g| g.clamp(-DB_RANGE_LIMIT, DB_RANGE_LIMIT));
    let (glo, ghi) = finite_min_max(gains).unwrap_or((-20.0, 20.0));
    let (glo, ghi) = widen(glo.min(0.0), ghi.max(0.0), 40.0);
    let (glo, ghi, gstep) = nice_range(glo, ghi, 10.0, nice125);
    let xa = LinAxis {
        lo: plo,
        hi: phi,
        p0: bx.x0,
        p1: bx.x1,
    };
    let ya = LinAxis {
        lo: glo,
        hi: ghi,
        p0: bx.y1,
        p1: bx.y0,
    };
    let pstep = phase_step((phi - plo) / 9.0);

    let mut o = svg_open(NIC_W, NIC_H, title_or(d.title, "Nichols chart"));
    lin_x_grid(&mut o, &bx, &xa, pstep);
    lin_y_grid(&mut o, &bx, &ya, gstep);
    hline(&mut o, &bx, ya.map(0.0), "#aaaaaa", 1.0, None);

    // Contours (and overlays) around the primary critical point and any other one the loop
    // comes near (within 180° and 20 dB), at most 6.
    let mut crits: Vec<f64> = critical_phases(plo, phi)
        .into_iter()
        .filter(|&c| {
            c == primary
                || (0..n).any(|i| ok(i) && (s.ph[i] - c).abs() <= 180.0 && s.db[i].abs() <= 20.0)
        })
        .collect();
    crits.sort_by(|a, b| (a - primary).abs().total_cmp(&(b - primary).abs()));
    crits.truncate(6);
    let mut labels = Placer::new(bx);
    for &cp in &crits {
        for m_db in M_CONTOURS_DB {
            let runs: Vec<Vec<P>> = m_contour_curves(m_db, cp)
                .iter()
                .flat_map(|c| {
                    let pts: Vec<Option<P>> = c
                        .iter()
                        .map(|&(p, g)| px(xa.map(p), ya.map(g), &bx))
                        .collect();
                    clip_path(&pts, &bx)
                })
                .collect();
            let style = if m_db == 0.0 {
                format!(r#"class="m-contour" stroke="{C_CONTOUR}" stroke-width="1""#)
            } else if m_db > 0.0 {
                format!(r#"class="m-contour" stroke="{C_CONTOUR}" stroke-width="0.8""#)
            } else {
                format!(
                    r#"class="m-contour" stroke="{C_CONTOUR}" stroke-width="0.8" stroke-dasharray="4 3""#
                )
            };
            curve(&mut o, &runs, &style);
        }
    }
    // Contour labels next to the primary critical point, where they fit.
    for m_db in M_CONTOURS_DB {
        let (u, anchor, dx, dy) = if m_db > 0.0 {
            (0.0, Anchor::Middle, 0.0, -3.0)
        } else if m_db == 0.0 {
            (60.0, Anchor::Start, 4.0, -3.0)
        } else {
            (120.0, Anchor::Start, 4.0, -3.0)
        };
        if let Some(&g) = m_contour_gains_db(m_db, primary + u).first() {
            let (x, y) = (xa.map(primary + u), ya.map(g));
            let label = format!("{} dB", fmt_signed(m_db));
            if let Some((x, y, a)) = labels.place(&[(x + dx, y + dy, anchor)], &label, 9.0) {
                let _ = writeln!(
                    o,
                    r#"<text x="{}" y="{}" text-anchor="{}" font-size="9" fill="{C_TEXT_DIM}">{}</text>"#,
                    c1(x),
                    c1(y),
                    a.svg(),
                    esc(&label)
                );
            }
        }
    }
    // Critical points (all of them unless absurdly many).
    let all_crits = critical_phases(plo, phi);
    for &cp in if all_crits.len() <= 100 {
        &all_crits
    } else {
        &crits
    } {
        let (x, y) = (xa.map(cp), ya.map(0.0));
        if bx.contains((x, y)) {
            cross(&mut o, x, y, 5.0, C_CRIT, 1.6);
        }
    }

    // Overlays, repeated next to every critical point drawn.
    for (k, ov) in overlays.iter().enumerate() {
        let color = EXTRA_COLORS[k % EXTRA_COLORS.len()];
        let mut runs = Vec::new();
        for &cp in &crits {
            let off = cp - primary;
            let pts: Vec<Option<P>> = ov
                .iter()
                .map(|p| p.and_then(|(ph, g)| px(xa.map(ph + off), ya.map(g), &bx)))
                .collect();
            runs.extend(clip_path(&decimate(&pts, MAX_POINTS), &bx));
        }
        curve(
            &mut o,
            &runs,
            &format!(r#"class="extra" stroke="{color}" stroke-width="1.8" stroke-dasharray="7 3""#),
        );
    }

    // Other responses of the loop, under the main one.
    for (k, op) in other_pts.iter().enumerate() {
        let color = OTHER_COLORS[k % OTHER_COLORS.len()];
        let pts: Vec<Option<P>> = op
            .iter()
            .map(|p| p.and_then(|(ph, g)| px(xa.map(ph), ya.map(g), &bx)))
            .collect();
        let runs = clip_path(&decimate(&pts, MAX_POINTS), &bx);
        curve(
            &mut o,
            &runs,
            &format!(r#"class="other" stroke="{color}" stroke-width="1.4""#),
        );
        arrowheads(&mut o, &runs, 2, color, &bx);
    }

    // The loop.
    let pts: Vec<Option<P>> = (0..n)
        .map(|i| {
            if ok(i) {
                px(xa.map(s.ph[i]), ya.map(s.db[i]), &bx)
            } else {
                None
            }
        })
        .collect();
    let runs = clip_path(&decimate(&pts, MAX_POINTS), &bx);
    curve(
        &mut o,
        &runs,
        &format!(r#"class="loop" stroke="{C_LOOP}" stroke-width="1.6""#),
    );
    arrowheads(&mut o, &runs, 3, C_LOOP, &bx);

    // Markers.
    let placed: Vec<Option<P>> = d
        .markers
        .iter()
        .map(|m| {
            interp_at(&s.w, &s.db, &s.ph, m.freq_rad_s)
                .and_then(|(g, p)| px(xa.map(p), ya.map(g), &bx))
                .filter(|&q| bx.contains(q))
        })
        .collect();
    draw_marker_dots(&mut o, &placed, &mut labels);

    frame(&mut o, &bx);
    x_title(&mut o, &bx, "Open-loop phase (deg)");
    y_title(&mut o, &bx, "Open-loop gain (dB)");
    if pts.iter().all(Option::is_none) {
        no_data(&mut o, &bx);
    }

    let mut lg = Legend::new(bx.x1 + 17.0, bx.y0 + 10.0, 25);
    lg.entry(
        &mut o,
        Sym::Line(C_LOOP, None),
        "L(jω) (arrows: increasing ω)",
    );
    lg.entry(
        &mut o,
        Sym::Cross(C_CRIT),
        "critical point (−180° + k·360°, 0 dB)",
    );
    lg.entry(
        &mut o,
        Sym::Line(C_CONTOUR, Some("4 3")),
        "closed-loop gain |L/(1+L)| contours 0, ±3, ±6 dB",
    );
    for (k, c) in others.iter().enumerate() {
        lg.entry(
            &mut o,
            Sym::Line(OTHER_COLORS[k % OTHER_COLORS.len()], None),
            c.label,
        );
    }
    legend_tail(&mut o, &mut lg, d, &placed);
    o.push_str("</svg>\n");
    o
}

const NYQ_W: f64 = 720.0;
const NYQ_H: f64 = 480.0;
const NYQ_BOX: Rect = Rect {
    x0: 70.0,
    y0: 45.0,
    x1: 455.0,
    y1: 430.0,
};

/// Nyquist diagram on a radially log-compressed plane (radius r ↦ log10(1 + r)/log10(2),
/// so |L| = 1 stays on the unit circle): the locus for ω > 0 with arrowheads along
/// increasing ω, its mirror for ω < 0 dashed, the −1 point, the unit circle, decade
/// circles of |L|, the overlays and the markers.
pub fn nyquist_svg(d: &LoopPlotData) -> String {
    let n = d.freq_rad_s.len().min(d.response.len());
    let s = series(d);
    let bx = NYQ_BOX;
    let loc: Vec<Option<P>> = d.response[..n]
        .iter()
        .map(|&(re, im)| (re.is_finite() && im.is_finite()).then(|| nyquist_map(re, im)))
        .collect();
    let extras: Vec<Vec<Option<P>>> = d
        .extra
        .iter()
        .map(|(_, pts)| {
            pts.iter()
                .map(|&(re, im)| (re.is_finite() && im.is_finite()).then(|| nyquist_map(re, im)))
                .collect()
        })
        .collect();

    // Square window holding the locus (mirror included; |L| ≤ 1e4) and at least ±1.25;
    // overlays are clipped to it, and only set it when there is no locus.
    let cap = |p: P| {
        let (r, rmax) = (p.0.hypot(p.1), compress_radius(1e4));
        if r > rmax {
            (p.0 * rmax / r, p.1 * rmax / r)
        } else {
            p
        }
    };
    let (mut x0, mut x1, mut y0, mut y1) = (-1.25f64, 1.25f64, -1.25f64, 1.25f64);
    let window_pts: Vec<P> = if loc.iter().any(Option::is_some) {
        loc.iter().flatten().copied().collect()
    } else {
        extras.iter().flatten().flatten().copied().collect()
    };
    for p in &window_pts {
        let (x, y) = cap(*p);
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y.min(-y));
        y1 = y1.max(y.max(-y));
    }
    let half = 0.5 * (x1 - x0).max(y1 - y0) * 1.06;
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let xa = LinAxis {
        lo: cx - half,
        hi: cx + half,
        p0: bx.x0,
        p1: bx.x1,
    };
    let ya = LinAxis {
        lo: cy - half,
        hi: cy + half,
        p0: bx.y1,
        p1: bx.y0,
    };
    let scale = (bx.x1 - bx.x0) / (2.0 * half);
    let to_px = |p: P| px(xa.map(p.0), ya.map(p.1), &bx);

    let mut o = svg_open(NYQ_W, NYQ_H, title_or(d.title, "Nyquist diagram"));
    let mut labels = Placer::new(bx);

    // Polar grid: radial lines every 30°, circles at decades of |L|.
    let reach = [
        (xa.lo, ya.lo),
        (xa.lo, ya.hi),
        (xa.hi, ya.lo),
        (xa.hi, ya.hi),
    ]
    .iter()
    .map(|&(x, y)| x.hypot(y))
    .fold(0.0, f64::max);
    let mut grid_runs = Vec::new();
    for k in 0..12 {
        let a = (k as f64 * 30.0).to_radians();
        let pts = [to_px((0.0, 0.0)), to_px((reach * a.cos(), reach * a.sin()))];
        grid_runs.extend(clip_path(&pts, &bx));
    }
    curve(
        &mut o,
        &grid_runs,
        &format!(r#"stroke="{C_GRID_MINOR}" stroke-width="1""#),
    );
    let decades: Vec<i32> = (1..=12)
        .take_while(|&k| compress_radius(10f64.powi(k)) <= reach)
        .collect();
    let dstep = decades.len().div_ceil(6).max(1);
    let mut circle_runs = Vec::new();
    for &k in decades.iter().filter(|&&k| (k as usize) % dstep == 0) {
        let rho = compress_radius(10f64.powi(k));
        let pts: Vec<Option<P>> = (0..=180)
            .map(|i| {
                let a = (i as f64 * 2.0).to_radians();
                to_px((rho * a.cos(), rho * a.sin()))
            })
            .collect();
        circle_runs.extend(clip_path(&pts, &bx));
        // Label where the circle crosses the 45° ray of a quadrant, the first that fits.
        let label = format!("|L|={}", decade_label(k));
        let cands: Vec<(f64, f64, Anchor)> = [
            (45.0, Anchor::Start),
            (135.0, Anchor::End),
            (-45.0, Anchor::Start),
            (-135.0, Anchor::End),
        ]
        .iter()
        .filter_map(|&(deg, anchor): &(f64, Anchor)| {
            let a = deg.to_radians();
            let (x, y) = to_px((rho * a.cos(), rho * a.sin()))?;
            let dx = if matches!(anchor, Anchor::Start) {
                2.0
            } else {
                -2.0
            };
            Some((x + dx, y - 2.0, anchor))
        })
        .collect();
        if let Some((x, y, a)) = labels.place(&cands, &label, 9.0) {
            let _ = writeln!(
                o,
                r#"<text x="{}" y="{}" text-anchor="{}" font-size="9" fill="{C_TEXT_DIM}">{}</text>"#,
                c1(x),
                c1(y),
                a.svg(),
                esc(&label)
            );
        }
    }
    curve(
        &mut o,
        &circle_runs,
        &format!(r#"stroke="{C_GRID}" stroke-width="1""#),
    );
    // Real and imaginary axes.
    let (ox, oy) = (xa.map(0.0), ya.map(0.0));
    hline(&mut o, &bx, oy, "#aaaaaa", 1.0, None);
    vline(&mut o, &bx, ox, "#aaaaaa", 1.0);
    // Unit circle (inside the window by construction) and the −1 point.
    let _ = writeln!(
        o,
        r#"<circle class="unit-circle" cx="{}" cy="{}" r="{}" fill="none" stroke="{C_CRIT}" stroke-width="1" stroke-opacity="0.7" stroke-dasharray="4 3"/>"#,
        c1(ox),
        c1(oy),
        c1(scale)
    );

    // Overlays.
    for (k, ov) in extras.iter().enumerate() {
        let color = EXTRA_COLORS[k % EXTRA_COLORS.len()];
        let pts: Vec<Option<P>> = ov.iter().map(|p| p.and_then(to_px)).collect();
        curve(
            &mut o,
            &clip_path(&decimate(&pts, MAX_POINTS), &bx),
            &format!(r#"class="extra" stroke="{color}" stroke-width="1.8" stroke-dasharray="7 3""#),
        );
    }
    // Mirror (ω < 0), then the locus (ω > 0) with arrowheads.
    let mirror: Vec<Option<P>> = loc
        .iter()
        .map(|p| p.and_then(|(x, y)| to_px((x, -y))))
        .collect();
    curve(
        &mut o,
        &clip_path(&decimate(&mirror, MAX_POINTS), &bx),
        &format!(
            r#"class="mirror" stroke="{C_LOOP}" stroke-width="1.2" stroke-opacity="0.6" stroke-dasharray="5 3""#
        ),
    );
    let pos: Vec<Option<P>> = loc.iter().map(|p| p.and_then(to_px)).collect();
    let runs = clip_path(&decimate(&pos, MAX_POINTS), &bx);
    curve(
        &mut o,
        &runs,
        &format!(r#"class="loop" stroke="{C_LOOP}" stroke-width="1.6""#),
    );
    arrowheads(&mut o, &runs, 4, C_LOOP, &bx);
    let minus_one = to_px((-1.0, 0.0));
    if let Some((x, y)) = minus_one {
        cross(&mut o, x, y, 5.0, C_CRIT, 1.8);
        labels.block(x - 5.0, y - 5.0, x + 5.0, y + 5.0);
    }

    // Markers.
    let placed: Vec<Option<P>> = d
        .markers
        .iter()
        .map(|m| {
            interp_at(&s.w, &s.db, &s.ph, m.freq_rad_s)
                .and_then(|(g, p)| {
                    let r = 10f64.powf(g / 20.0);
                    let a = p.to_radians();
                    r.is_finite().then(|| nyquist_map(r * a.cos(), r * a.sin()))
                })
                .and_then(to_px)
                .filter(|&q| bx.contains(q))
        })
        .collect();
    for &(x, y) in placed.iter().flatten() {
        labels.block(x - 4.0, y - 4.0, x + 4.0, y + 4.0);
    }
    if let Some((x, y)) = minus_one {
        let cands = [
            (x - 5.0, y + 14.0, Anchor::End),
            (x - 5.0, y - 6.0, Anchor::End),
            (x + 5.0, y + 14.0, Anchor::Start),
            (x + 5.0, y - 6.0, Anchor::Start),
        ];
        if let Some((x, y, a)) = labels.place(&cands, "−1", 10.0) {
            let _ = writeln!(
                o,
                r#"<text x="{}" y="{}" text-anchor="{}" font-size="10" fill="{C_CRIT}">−1</text>"#,
                c1(x),
                c1(y),
                a.svg()
            );
        }
    }
    draw_marker_dots(&mut o, &placed, &mut labels);

    frame(&mut o, &bx);
    // Ticks: values along the real / imaginary axis (0, ±1, ±10, …), at least 28 px apart.
    let ticks = |lo: f64, hi: f64, scale: f64| -> Vec<(f64, String)> {
        let mut kept: Vec<(f64, String)> = Vec::new();
        let mut cand = vec![(0.0, "0".to_string())];
        for k in 0..=12 {
            let c = compress_radius(10f64.powi(k));
            cand.push((c, decade_label(k)));
            cand.push((-c, format!("−{}", decade_label(k))));
        }
        for (v, l) in cand {
            if v >= lo && v <= hi && kept.iter().all(|(w, _)| (w - v).abs() * scale >= 28.0) {
                kept.push((v, l));
            }
        }
        kept
    };
    for (v, l) in ticks(xa.lo, xa.hi, scale) {
        let x = xa.map(v);
        let _ = writeln!(
            o,
            r#"<line x1="{x}" y1="{y0}" x2="{x}" y2="{y1}" stroke="{C_FRAME}" stroke-width="1"/><text x="{x}" y="{yt}" text-anchor="middle">{l}</text>"#,
            x = c1(x),
            y0 = c1(bx.y1),
            y1 = c1(bx.y1 + 4.0),
            yt = c1(bx.y1 + 16.0),
            l = esc(&l)
        );
    }
    for (v, l) in ticks(ya.lo, ya.hi, scale) {
        let y = ya.map(v);
        let _ = writeln!(
            o,
            r#"<line x1="{x0}" y1="{y}" x2="{x1}" y2="{y}" stroke="{C_FRAME}" stroke-width="1"/><text x="{xt}" y="{yt}" text-anchor="end">{l}</text>"#,
            x0 = c1(bx.x0 - 4.0),
            x1 = c1(bx.x0),
            y = c1(y),
            xt = c1(bx.x0 - 7.0),
            yt = c1(y + 4.0),
            l = esc(&l)
        );
    }
    x_title(
        &mut o,
        &bx,
        "Re L  (radius log-compressed: r′ = log10(1+|L|)/log10(2))",
    );
    y_title(&mut o, &bx, "Im L  (same compression)");
    if pos.iter().all(Option::is_none) {
        no_data(&mut o, &bx);
    }

    let mut lg = Legend::new(bx.x1 + 20.0, bx.y0 + 10.0, 31);
    lg.entry(
        &mut o,
        Sym::Line(C_LOOP, None),
        "L(jω), ω > 0 (arrows: increasing ω)",
    );
    lg.entry(&mut o, Sym::Line(C_LOOP, Some("5 3")), "mirror, ω < 0");
    lg.entry(&mut o, Sym::Cross(C_CRIT), "critical point −1");
    lg.entry(
        &mut o,
        Sym::Line(C_CRIT, Some("4 3")),
        "unit circle |L| = 1",
    );
    legend_tail(&mut o, &mut lg, d, &placed);
    o.push_str("</svg>\n");
    o
}

// ---------------------------------------------------------------------------------------
// Data preparation
// ---------------------------------------------------------------------------------------

/// Per-sample plot quantities; `NaN` where the sample cannot be shown.
struct Series {
    w: Vec<f64>,
    db: Vec<f64>,
    ph: Vec<f64>,
}

impl Series {
    /// Plottable against log ω.
    fn w_ok(&self, i: usize) -> bool {
        self.w[i].is_finite() && self.w[i] > 0.0 && self.db[i].is_finite() && self.ph[i].is_finite()
    }
}

fn series(d: &LoopPlotData) -> Series {
    let n = d.freq_rad_s.len().min(d.response.len());
    let resp = &d.response[..n];
    Series {
        w: d.freq_rad_s[..n].to_vec(),
        db: resp.iter().map(|&(re, im)| gain_db(re, im)).collect(),
        ph: unwrap_phase_deg(&d.freq_rad_s[..n], resp),
    }
}

/// 20·log10|z|; `NaN` for a non-finite or zero `z`.
fn gain_db(re: f64, im: f64) -> f64 {
    let r = re.hypot(im);
    if r.is_finite() && r > 0.0 {
        20.0 * r.log10()
    } else {
        f64::NAN
    }
}

fn wrap180(d: f64) -> f64 {
    d - 360.0 * (d / 360.0).round()
}

/// Phase (deg) of the complex points, unwrapped along the list from the principal value
/// of the first finite non-zero point; `NaN` elsewhere. Gaps keep the reference.
fn unwrap_list_deg(resp: &[(f64, f64)]) -> Vec<f64> {
    let mut out = vec![f64::NAN; resp.len()];
    let mut prev: Option<(f64, f64)> = None;
    for (i, &(re, im)) in resp.iter().enumerate() {
        if !(re.is_finite() && im.is_finite()) || (re == 0.0 && im == 0.0) {
            continue;
        }
        let p = im.atan2(re).to_degrees();
        let u = match prev {
            None => p,
            Some((pp, pu)) => pu + wrap180(p - pp),
        };
        out[i] = u;
        prev = Some((p, u));
    }
    out
}

/// Phase of `L(jω)` in degrees, unwrapped continuously along the samples (`NaN` where the
/// response is non-finite or zero). The whole curve is then moved by a multiple of 360° so
/// that it starts near −90·n°, where n = −(low-frequency gain slope)/(20 dB/decade) when
/// that slope is within 4 dB/decade of a whole number (n integrators, or −n
/// differentiators); otherwise it starts at the principal value in (−180°, 180°].
pub(crate) fn unwrap_phase_deg(freq: &[f64], resp: &[(f64, f64)]) -> Vec<f64> {
    let mut out = unwrap_list_deg(resp);
    let usable: Vec<usize> = (0..out.len().min(freq.len()))
        .filter(|&i| out[i].is_finite() && freq[i].is_finite() && freq[i] > 0.0)
        .take(2)
        .collect();
    if let [i, j] = usable[..] {
        let dl = freq[j].log10() - freq[i].log10();
        let slope = (gain_db(resp[j].0, resp[j].1) - gain_db(resp[i].0, resp[i].1)) / dl;
        if dl != 0.0 && slope.is_finite() {
            let n = (-slope / 20.0).round();
            if (slope + 20.0 * n).abs() <= 4.0 {
                let shift = 360.0 * ((-90.0 * n - out[i]) / 360.0).round();
                if shift != 0.0 {
                    out.iter_mut().for_each(|v| *v += shift);
                }
            }
        }
    }
    out
}

/// (gain dB, phase deg) at `f` by interpolation, linear in log ω, between two neighbouring
/// valid samples that bracket it (or at a sample equal to it).
fn interp_at(w: &[f64], db: &[f64], ph: &[f64], f: f64) -> Option<(f64, f64)> {
    if !(f.is_finite() && f > 0.0) {
        return None;
    }
    let ok = |i: usize| w[i].is_finite() && w[i] > 0.0 && db[i].is_finite() && ph[i].is_finite();
    for i in 1..w.len() {
        let (a, b) = (i - 1, i);
        if !(ok(a) && ok(b)) {
            continue;
        }
        let (wa, wb) = (w[a], w[b]);
        if (wa <= f && f <= wb) || (wb <= f && f <= wa) {
            let t = if wa == wb {
                0.0
            } else {
                (f.ln() - wa.ln()) / (wb.ln() - wa.ln())
            };
            return Some((db[a] + t * (db[b] - db[a]), ph[a] + t * (ph[b] - ph[a])));
        }
    }
    (0..w.len())
        .find(|&i| ok(i) && (w[i] / f).ln().abs() < 1e-9)
        .map(|i| (db[i], ph[i]))
}

fn finite_min_max(it: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    it.filter(|v| v.is_finite()).fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

/// Widen [lo, hi] symmetrically to at least `min_span`.
fn widen(lo: f64, hi: f64, min_span: f64) -> (f64, f64) {
    if hi - lo >= min_span {
        (lo, hi)
    } else {
        let c = 0.5 * (lo + hi);
        (c - 0.5 * min_span, c + 0.5 * min_span)
    }
}

/// The critical phases −180° + k·360° within [lo, hi].
fn critical_phases(lo: f64, hi: f64) -> Vec<f64> {
    let k0 = ((lo + 180.0) / 360.0 - 1e-9).ceil() as i64;
    let k1 = ((hi + 180.0) / 360.0 + 1e-9).floor() as i64;
    (k0..=k1.min(k0 + 10_000))
        .map(|k| -180.0 + 360.0 * k as f64)
        .collect()
}

/// The critical phase the loop is judged against: the one nearest the phase at the first
/// gain crossover (or, without one, at the gain closest to 0 dB); −180° without data.
fn primary_critical(s: &Series) -> f64 {
    let n = s.db.len();
    let ok = |i: usize| s.db[i].is_finite() && s.ph[i].is_finite();
    let mut at: Option<f64> = None;
    for i in 1..n {
        if ok(i - 1) && ok(i) && (s.db[i - 1] >= 0.0) != (s.db[i] >= 0.0) {
            let t = s.db[i - 1] / (s.db[i - 1] - s.db[i]);
            at = Some(s.ph[i - 1] + t * (s.ph[i] - s.ph[i - 1]));
            break;
        }
    }
    let at = at.or_else(|| {
        (0..n)
            .filter(|&i| ok(i))
            .min_by(|&a, &b| s.db[a].abs().total_cmp(&s.db[b].abs()))
            .map(|i| s.ph[i])
    });
    at.map_or(-180.0, |p| -180.0 + 360.0 * ((p + 180.0) / 360.0).round())
}

// ---------------------------------------------------------------------------------------
// Nichols contours and the Nyquist compression
// ---------------------------------------------------------------------------------------

const M_CONTOURS_DB: [f64; 5] = [6.0, 3.0, 0.0, -3.0, -6.0];

/// Positive roots r of |r·e^{jφ} / (1 + r·e^{jφ})|² = m2, largest first. With `clamp` a
/// slightly negative discriminant (rounding at the ends of a closed contour) counts as 0.
fn contour_radii(m2: f64, phase_deg: f64, clamp: bool) -> Vec<f64> {
    let cphi = phase_deg.to_radians().cos();
    // r²(1 − M²) − 2M²cos φ·r − M² = 0
    let (a, b, c) = (1.0 - m2, -2.0 * m2 * cphi, -m2);
    let mut r = Vec::with_capacity(2);
    if (m2 - 1.0).abs() < 1e-12 {
        if cphi < 0.0 {
            r.push(-1.0 / (2.0 * cphi));
        }
    } else {
        let mut disc = b * b - 4.0 * a * c;
        if clamp && disc < 0.0 && disc > -1e-9 * (b * b).max(1.0) {
            disc = 0.0;
        }
        if disc >= 0.0 {
            let sq = disc.sqrt();
            for root in [(-b + sq) / (2.0 * a), (-b - sq) / (2.0 * a)] {
                if root.is_finite() && root > 0.0 && !r.contains(&root) {
                    r.push(root);
                }
            }
        }
    }
    r.sort_by(|x, y| y.total_cmp(x));
    r
}

/// Open-loop gains (dB, largest first) where the closed-loop gain |L/(1+L)| equals `m_db`
/// at open-loop phase `phase_deg`: none, one or two.
pub(crate) fn m_contour_gains_db(m_db: f64, phase_deg: f64) -> Vec<f64> {
    contour_radii(10f64.powf(m_db / 10.0), phase_deg, false)
        .into_iter()
        .map(|r| 20.0 * r.log10())
        .collect()
}

/// The contour |L/(1+L)| = `m_db` as (phase, gain dB) curves in the 360° period centred
/// on the critical phase `crit`: an open curve across the period for M ≤ 1 (M = 1 rises
/// to +∞ at crit ± 90°), a closed loop around the critical point for M > 1.
fn m_contour_curves(m_db: f64, crit: f64) -> Vec<Vec<P>> {
    let m2 = 10f64.powf(m_db / 10.0);
    let db = |r: f64| 20.0 * r.log10();
    if (m2 - 1.0).abs() < 1e-12 {
        // r = 1/(2 cos u), u = φ − crit ∈ (−90°, 90°): uniform in u, then closing in on
        // ±90° geometrically (up to about +150 dB).
        let n = 140;
        let tail: Vec<f64> = (1..=12)
            .map(|k| 90.0 - 10f64.powf(-0.5 * k as f64))
            .collect();
        let us: Vec<f64> = tail
            .iter()
            .rev()
            .map(|u| -u)
            .chain((0..=n).map(|i| -89.5 + 179.0 * i as f64 / n as f64))
            .chain(tail.iter().copied())
            .collect();
        let pts = us
            .into_iter()
            .map(|u| (crit + u, db(1.0 / (2.0 * u.to_radians().cos()))))
            .collect();
        vec![pts]
    } else if m2 < 1.0 {
        let n = 144;
        let pts = (0..=n)
            .filter_map(|i| {
                let ph = crit - 180.0 + 360.0 * i as f64 / n as f64;
                contour_radii(m2, ph, true).first().map(|&r| (ph, db(r)))
            })
            .collect();
        vec![pts]
    } else {
        let u0 = (1.0 - 1.0 / m2).sqrt().acos().to_degrees();
        let n = 90;
        let mut upper = Vec::with_capacity(n + 1);
        let mut lower = Vec::with_capacity(n + 1);
        for i in 0..=n {
            let th = std::f64::consts::PI * i as f64 / n as f64;
            let ph = crit + u0 * th.cos();
            let r = contour_radii(m2, ph, true);
            if let (Some(&hi), Some(&lo)) = (r.first(), r.last()) {
                upper.push((ph, db(hi)));
                lower.push((ph, db(lo)));
            }
        }
        lower.reverse();
        upper.extend(lower);
        if let Some(&first) = upper.first() {
            upper.push(first);
        }
        vec![upper]
    }
}

/// The Nyquist radius compression r′ = log10(1 + r)/log10(2) = log2(1 + r): 0 ↦ 0,
/// 1 ↦ 1 (the unit circle stays the unit circle), monotone, ≈ 3.32 per decade far out.
pub(crate) fn compress_radius(r: f64) -> f64 {
    r.ln_1p() / LN_2
}

/// A point of the L plane on the compressed plane: same argument, radius [`compress_radius`].
pub(crate) fn nyquist_map(re: f64, im: f64) -> (f64, f64) {
    let r = re.hypot(im);
    if r == 0.0 {
        return (0.0, 0.0);
    }
    if !r.is_finite() {
        // Only reachable with finite but huge components: keep the direction.
        let s = re.abs().max(im.abs());
        let (ur, ui) = (re / s, im / s);
        let u = ur.hypot(ui);
        let rho = compress_radius(f64::MAX);
        return (rho * ur / u, rho * ui / u);
    }
    let k = compress_radius(r) / r;
    (re * k, im * k)
}

// ---------------------------------------------------------------------------------------
// Axes
// ---------------------------------------------------------------------------------------

#[derive(Clone, Copy, Debug)]
struct Rect {
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
}

impl Rect {
    fn contains(&self, (x, y): P) -> bool {
        x >= self.x0 - 1e-9 && x <= self.x1 + 1e-9 && y >= self.y0 - 1e-9 && y <= self.y1 + 1e-9
    }
}

/// A linear axis: value `lo` at pixel `p0`, `hi` at `p1` (p0 > p1 for upward y).
#[derive(Clone, Copy, Debug)]
pub(crate) struct LinAxis {
    pub(crate) lo: f64,
    pub(crate) hi: f64,
    pub(crate) p0: f64,
    pub(crate) p1: f64,
}

impl LinAxis {
    /// Pixel coordinate of `v` (not clamped).
    pub(crate) fn map(&self, v: f64) -> f64 {
        self.p0 + (v - self.lo) * (self.p1 - self.p0) / (self.hi - self.lo)
    }
}

/// A log10 axis over whole decades: 10^lo_dec at pixel `p0`, 10^hi_dec at `p1`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LogAxis {
    pub(crate) lo_dec: i32,
    pub(crate) hi_dec: i32,
    pub(crate) p0: f64,
    pub(crate) p1: f64,
}

impl LogAxis {
    /// Pixel coordinate of `w` > 0 (not clamped; `NaN`/−∞ for w ≤ 0).
    pub(crate) fn map(&self, w: f64) -> f64 {
        let (lo, hi) = (self.lo_dec as f64, self.hi_dec as f64);
        self.p0 + (w.log10() - lo) * (self.p1 - self.p0) / (hi - lo)
    }
}

/// The axes of [`bode_svg`].
#[derive(Clone, Copy, Debug)]
pub(crate) struct BodeLayout {
    pub(crate) freq: LogAxis,
    pub(crate) mag: LinAxis,
    pub(crate) phase: LinAxis,
    mag_step: f64,
    phase_step: f64,
}

/// The axes [`bode_svg`] uses for these data.
#[cfg(test)]
pub(crate) fn bode_layout(d: &LoopPlotData) -> BodeLayout {
    bode_layout_of(&series(d))
}

fn bode_layout_of(s: &Series) -> BodeLayout {
    let n = s.w.len();
    let valid: Vec<usize> = (0..n).filter(|&i| s.w_ok(i)).collect();
    let ws = finite_min_max(valid.iter().map(|&i| s.w[i]))
        .or_else(|| finite_min_max(s.w.iter().copied().filter(|&w| w > 0.0)));
    let (mut lo_dec, mut hi_dec) = ws.map_or((-1, 1), |(a, b)| {
        (
            (a.log10() + 1e-9).floor().clamp(-300.0, 300.0) as i32,
            (b.log10() - 1e-9).ceil().clamp(-300.0, 300.0) as i32,
        )
    });
    if hi_dec <= lo_dec {
        lo_dec -= 1;
        hi_dec += 1;
    }
    let freq = LogAxis {
        lo_dec,
        hi_dec,
        p0: BODE_MAG.x0,
        p1: BODE_MAG.x1,
    };

    let (glo, ghi) = finite_min_max(
        valid
            .iter()
            .map(|&i| s.db[i].clamp(-DB_RANGE_LIMIT, DB_RANGE_LIMIT)),
    )
    .unwrap_or((-20.0, 20.0));
    let (glo, ghi) = widen(glo.min(0.0), ghi.max(0.0), 40.0);
    let (glo, ghi, mag_step) = nice_range(glo, ghi, 10.0, nice125);

    let (mut plo, mut phi) =
        finite_min_max(valid.iter().map(|&i| s.ph[i])).unwrap_or((-270.0, -90.0));
    if critical_phases(plo, phi).is_empty() {
        let above = 360.0 * ((phi + 180.0) / 360.0).ceil() - 180.0;
        let below = 360.0 * ((plo + 180.0) / 360.0).floor() - 180.0;
        if above - phi <= plo - below {
            phi = above;
        } else {
            plo = below;
        }
    }
    let (plo, phi) = widen(plo, phi, 90.0);
    let (plo, phi, phase_step) = nice_range(plo, phi, 6.0, phase_step);
    BodeLayout {
        freq,
        mag: LinAxis {
            lo: glo,
            hi: ghi,
            p0: BODE_MAG.y1,
            p1: BODE_MAG.y0,
        },
        phase: LinAxis {
            lo: plo,
            hi: phi,
            p0: BODE_PHASE.y1,
            p1: BODE_PHASE.y0,
        },
        mag_step,
        phase_step,
    }
}

/// The smallest of 1, 2, 5 × 10^k not below `x`.
pub(crate) fn nice125(x: f64) -> f64 {
    if !(x.is_finite() && x > 0.0) {
        return 1.0;
    }
    let p = 10f64.powf(x.log10().floor());
    for f in [1.0, 2.0, 5.0, 10.0] {
        if f * p >= x * (1.0 - 1e-9) {
            return f * p;
        }
    }
    10.0 * p
}

/// A phase tick step not below `x`: 15, 30, 45, 90, 180, 360, then 360 × (1, 2, 5 × 10^k).
fn phase_step(x: f64) -> f64 {
    for s in [15.0, 30.0, 45.0, 90.0, 180.0, 360.0] {
        if s >= x {
            return s;
        }
    }
    360.0 * nice125(x / 360.0)
}

/// Round [lo, hi] out to whole steps, with at most about `max_intervals` intervals.
fn nice_range(lo: f64, hi: f64, max_intervals: f64, step_for: fn(f64) -> f64) -> (f64, f64, f64) {
    let mut want = (hi - lo) / max_intervals;
    let mut out = (lo, hi, 1.0);
    for _ in 0..8 {
        let step = step_for(want);
        let a = (lo / step + 1e-9).floor() * step;
        let mut b = (hi / step - 1e-9).ceil() * step;
        if b <= a {
            b = a + step;
        }
        out = (a, b, step);
        if (b - a) / step <= max_intervals + 1e-9 {
            break;
        }
        want = step * 1.01;
    }
    out
}

// ---------------------------------------------------------------------------------------
// Geometry: mapping, decimation, clipping
// ---------------------------------------------------------------------------------------

/// A pixel point, `None` if not a number; far-away coordinates are clamped to ten box
/// sizes around the box (clipping then cuts the curve at the box edge).
fn px(x: f64, y: f64, bx: &Rect) -> Option<P> {
    if x.is_nan() || y.is_nan() {
        return None;
    }
    let (w, h) = (bx.x1 - bx.x0, bx.y1 - bx.y0);
    Some((
        x.clamp(bx.x0 - 10.0 * w, bx.x1 + 10.0 * w),
        y.clamp(bx.y0 - 10.0 * h, bx.y1 + 10.0 * h),
    ))
}

/// At most about `max` of the points, uniformly in index (the first and last points of
/// every unbroken run kept too unless that alone exceeds the budget); a `None` stays
/// wherever skipped points included one, so breaks survive.
fn decimate(pts: &[Option<P>], max: usize) -> Vec<Option<P>> {
    let n = pts.len();
    if n <= max {
        return pts.to_vec();
    }
    let step = n.div_ceil(max.max(1));
    let edge = |i: usize| {
        pts[i].is_some() && (i == 0 || i + 1 == n || pts[i - 1].is_none() || pts[i + 1].is_none())
    };
    let mut keep: Vec<bool> = (0..n)
        .map(|i| i % step == 0 || i + 1 == n || edge(i))
        .collect();
    let kept = (0..n).filter(|&i| keep[i] && pts[i].is_some()).count();
    if kept > max + max / 4 {
        keep = (0..n).map(|i| i % step == 0 || i + 1 == n).collect();
    }
    let mut out = Vec::with_capacity(max + max / 4 + 2);
    let mut gap = false;
    for i in 0..n {
        match pts[i] {
            None => gap = true,
            Some(p) if keep[i] => {
                if gap {
                    out.push(None);
                    gap = false;
                }
                out.push(Some(p));
            }
            Some(_) => {}
        }
    }
    out
}

/// Liang–Barsky: the part of segment a–b inside the box, if any.
fn clip_segment(a: P, b: P, r: &Rect) -> Option<(P, P, bool, bool)> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, a.0 - r.x0),
        (dx, r.x1 - a.0),
        (-dy, a.1 - r.y0),
        (dy, r.y1 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                if t > t1 {
                    return None;
                }
                t0 = t0.max(t);
            } else {
                if t < t0 {
                    return None;
                }
                t1 = t1.min(t);
            }
        }
    }
    Some((
        (a.0 + t0 * dx, a.1 + t0 * dy),
        (a.0 + t1 * dx, a.1 + t1 * dy),
        t0 > 0.0,
        t1 < 1.0,
    ))
}

/// The polyline through the points (broken at `None`) clipped to the box, as runs.
fn clip_path(pts: &[Option<P>], r: &Rect) -> Vec<Vec<P>> {
    let mut runs: Vec<Vec<P>> = Vec::new();
    let mut cur: Vec<P> = Vec::new();
    let flush = |cur: &mut Vec<P>, runs: &mut Vec<Vec<P>>| {
        if cur.len() >= 2 {
            runs.push(std::mem::take(cur));
        } else {
            cur.clear();
        }
    };
    let mut prev: Option<P> = None;
    for &p in pts {
        match (prev, p) {
            (_, None) => flush(&mut cur, &mut runs),
            (None, Some(q)) => {
                if r.contains(q) {
                    cur.push(q);
                }
            }
            (Some(a), Some(b)) => match clip_segment(a, b, r) {
                None => flush(&mut cur, &mut runs),
                Some((c, e, entered, exited)) => {
                    if entered || cur.is_empty() {
                        flush(&mut cur, &mut runs);
                        cur.push(c);
                    }
                    cur.push(e);
                    if exited {
                        flush(&mut cur, &mut runs);
                    }
                }
            },
        }
        prev = p;
    }
    flush(&mut cur, &mut runs);
    runs
}

// ---------------------------------------------------------------------------------------
// SVG writing
// ---------------------------------------------------------------------------------------

/// XML-escaped text, without the characters XML 1.0 forbids.
pub(crate) fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            '\t' | '\n' | '\r' => o.push(' '),
            c if (c as u32) < 0x20 || c == '\u{FFFE}' || c == '\u{FFFF}' => {}
            c => o.push(c),
        }
    }
    o
}

/// A coordinate rounded to 0.1 px ("12", "12.3", never "-0").
pub(crate) fn c1(v: f64) -> String {
    tenths(if v.is_finite() {
        (v * 10.0).round() as i64
    } else {
        0
    })
}

fn tenths(t: i64) -> String {
    let a = t.unsigned_abs();
    let sign = if t < 0 { "-" } else { "" };
    if a % 10 == 0 {
        format!("{sign}{}", a / 10)
    } else {
        format!("{sign}{}.{}", a / 10, a % 10)
    }
}

/// A tick value: integer or up to 3 decimals, with a typographic minus.
pub(crate) fn fmt_num(v: f64) -> String {
    let v = if v.abs() < 1e-9 { 0.0 } else { v };
    let s = if (v - v.round()).abs() < 1e-9 {
        format!("{}", v.round() as i64)
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    };
    s.replace('-', "−")
}

fn fmt_signed(v: f64) -> String {
    if v > 0.0 {
        format!("+{}", fmt_num(v))
    } else {
        fmt_num(v)
    }
}

/// "0.01", "1", "100" for 10^k, k in −4..=5; "1e−7", "1e8" beyond.
fn decade_label(k: i32) -> String {
    match k {
        0..=5 => format!("1{}", "0".repeat(k as usize)),
        -4..=-1 => format!("0.{}1", "0".repeat((-k - 1) as usize)),
        _ => format!("1e{}", k).replace('-', "−"),
    }
}

fn title_or<'a>(t: &'a str, default: &'a str) -> &'a str {
    if t.trim().is_empty() {
        default
    } else {
        t
    }
}

fn svg_open(w: f64, h: f64, title: &str) -> String {
    let mut o = String::with_capacity(64 * 1024);
    let t = esc(title);
    let _ = writeln!(o, r#"<?xml version="1.0" encoding="UTF-8"?>"#);
    let _ = writeln!(
        o,
        r##"<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="DejaVu Sans, Arial, Helvetica, sans-serif" font-size="11" fill="#222222">"##,
        w = c1(w),
        h = c1(h)
    );
    let _ = writeln!(o, "<title>{t}</title>");
    let _ = writeln!(
        o,
        r##"<rect x="0" y="0" width="{}" height="{}" fill="#ffffff"/>"##,
        c1(w),
        c1(h)
    );
    let _ = writeln!(
        o,
        r#"<text class="title" x="{}" y="26" text-anchor="middle" font-size="15" font-weight="bold">{t}</text>"#,
        c1(w / 2.0)
    );
    o
}

/// One `<path>` holding all runs; nothing if no run has two distinct rounded points.
fn curve(o: &mut String, runs: &[Vec<P>], attrs: &str) {
    let mut d = String::new();
    for run in runs {
        let start = d.len();
        let mut last: Option<(i64, i64)> = None;
        let mut count = 0;
        for &(x, y) in run {
            if !(x.is_finite() && y.is_finite()) {
                continue;
            }
            let q = ((x * 10.0).round() as i64, (y * 10.0).round() as i64);
            if last == Some(q) {
                continue;
            }
            d.push_str(match count {
                0 => "M",
                1 => "L",
                _ => " ",
            });
            d.push_str(&tenths(q.0));
            d.push(' ');
            d.push_str(&tenths(q.1));
            last = Some(q);
            count += 1;
        }
        if count < 2 {
            d.truncate(start);
        }
    }
    if !d.is_empty() {
        let _ = writeln!(
            o,
            r#"<path {attrs} fill="none" stroke-linejoin="round" d="{d}"/>"#
        );
    }
}

fn frame(o: &mut String, b: &Rect) {
    let _ = writeln!(
        o,
        r#"<rect x="{}" y="{}" width="{}" height="{}" fill="none" stroke="{C_FRAME}" stroke-width="1"/>"#,
        c1(b.x0),
        c1(b.y0),
        c1(b.x1 - b.x0),
        c1(b.y1 - b.y0)
    );
}

fn hline(o: &mut String, b: &Rect, y: f64, color: &str, width: f64, dash: Option<&str>) {
    if !(y.is_finite() && y >= b.y0 - 1e-9 && y <= b.y1 + 1e-9) {
        return;
    }
    let dash = dash.map_or(String::new(), |d| format!(r#" stroke-dasharray="{d}""#));
    let _ = writeln!(
        o,
        r#"<line x1="{}" y1="{y}" x2="{}" y2="{y}" stroke="{color}" stroke-width="{}"{dash}/>"#,
        c1(b.x0),
        c1(b.x1),
        c1(width),
        y = c1(y)
    );
}

fn vline(o: &mut String, b: &Rect, x: f64, color: &str, width: f64) {
    if !(x.is_finite() && x >= b.x0 - 1e-9 && x <= b.x1 + 1e-9) {
        return;
    }
    let _ = writeln!(
        o,
        r#"<line x1="{x}" y1="{}" x2="{x}" y2="{}" stroke="{color}" stroke-width="{}"/>"#,
        c1(b.y0),
        c1(b.y1),
        c1(width),
        x = c1(x)
    );
}

/// Horizontal grid lines, ticks and labels at multiples of `step`.
fn lin_y_grid(o: &mut String, b: &Rect, a: &LinAxis, step: f64) {
    let (k0, k1) = (
        (a.lo / step - 1e-9).ceil() as i64,
        (a.hi / step + 1e-9).floor() as i64,
    );
    for k in k0..=k1.min(k0 + 100) {
        let v = k as f64 * step;
        let y = a.map(v);
        let _ = writeln!(
            o,
            r#"<line x1="{x0}" y1="{y}" x2="{x1}" y2="{y}" stroke="{C_GRID}" stroke-width="1"/><line x1="{xt}" y1="{y}" x2="{x0}" y2="{y}" stroke="{C_FRAME}" stroke-width="1"/><text x="{xl}" y="{yl}" text-anchor="end">{l}</text>"#,
            x0 = c1(b.x0),
            x1 = c1(b.x1),
            xt = c1(b.x0 - 4.0),
            xl = c1(b.x0 - 7.0),
            y = c1(y),
            yl = c1(y + 4.0),
            l = esc(&fmt_num(v))
        );
    }
}

/// Vertical grid lines, ticks and labels at multiples of `step`.
fn lin_x_grid(o: &mut String, b: &Rect, a: &LinAxis, step: f64) {
    let (k0, k1) = (
        (a.lo / step - 1e-9).ceil() as i64,
        (a.hi / step + 1e-9).floor() as i64,
    );
    for k in k0..=k1.min(k0 + 100) {
        let v = k as f64 * step;
        let x = a.map(v);
        let _ = writeln!(
            o,
            r#"<line x1="{x}" y1="{y0}" x2="{x}" y2="{y1}" stroke="{C_GRID}" stroke-width="1"/><line x1="{x}" y1="{y1}" x2="{x}" y2="{yt}" stroke="{C_FRAME}" stroke-width="1"/><text x="{x}" y="{yl}" text-anchor="middle">{l}</text>"#,
            x = c1(x),
            y0 = c1(b.y0),
            y1 = c1(b.y1),
            yt = c1(b.y1 + 4.0),
            yl = c1(b.y1 + 16.0),
            l = esc(&fmt_num(v))
        );
    }
}

/// Decade grid (minor lines at 2…9 × 10^k when there are at most 10 decades), with decade
/// labels below the box when `labels`.
fn log_x_grid(o: &mut String, b: &Rect, a: &LogAxis, labels: bool) {
    let ndec = (a.hi_dec - a.lo_dec) as usize;
    if ndec <= 10 {
        let mut minor = String::new();
        for k in a.lo_dec..a.hi_dec {
            for m in 2..=9 {
                let x = a.map(m as f64 * 10f64.powi(k));
                let _ = write!(minor, "M{} {}V{}", c1(x), c1(b.y0), c1(b.y1));
            }
        }
        if !minor.is_empty() {
            let _ = writeln!(
                o,
                r#"<path d="{minor}" stroke="{C_GRID_MINOR}" stroke-width="1" fill="none"/>"#
            );
        }
    }
    let label_step = if ndec <= 12 { 1 } else { ndec.div_ceil(10) };
    for k in a.lo_dec..=a.hi_dec {
        let x = c1(a.map(10f64.powi(k)));
        let _ = writeln!(
            o,
            r#"<line x1="{x}" y1="{}" x2="{x}" y2="{}" stroke="{C_GRID}" stroke-width="1"/>"#,
            c1(b.y0),
            c1(b.y1)
        );
        if labels && ((k - a.lo_dec) as usize) % label_step == 0 {
            let _ = writeln!(
                o,
                r#"<line x1="{x}" y1="{}" x2="{x}" y2="{}" stroke="{C_FRAME}" stroke-width="1"/><text x="{x}" y="{}" text-anchor="middle">{}</text>"#,
                c1(b.y1),
                c1(b.y1 + 4.0),
                c1(b.y1 + 16.0),
                esc(&decade_label(k))
            );
        }
    }
}

fn x_title(o: &mut String, b: &Rect, t: &str) {
    let _ = writeln!(
        o,
        r#"<text class="axis-title" x="{}" y="{}" text-anchor="middle" font-size="12">{}</text>"#,
        c1(0.5 * (b.x0 + b.x1)),
        c1(b.y1 + 36.0),
        esc(t)
    );
}

fn y_title(o: &mut String, b: &Rect, t: &str) {
    let _ = writeln!(
        o,
        r#"<text class="axis-title" transform="translate({},{}) rotate(-90)" text-anchor="middle" font-size="12">{}</text>"#,
        c1(b.x0 - 50.0),
        c1(0.5 * (b.y0 + b.y1)),
        esc(t)
    );
}

fn no_data(o: &mut String, b: &Rect) {
    let _ = writeln!(
        o,
        r#"<text x="{}" y="{}" text-anchor="middle" font-size="13" fill="{C_TEXT_DIM}">no finite data to plot</text>"#,
        c1(0.5 * (b.x0 + b.x1)),
        c1(0.5 * (b.y0 + b.y1))
    );
}

fn cross(o: &mut String, x: f64, y: f64, r: f64, color: &str, width: f64) {
    let _ = writeln!(
        o,
        r#"<path class="critical" d="M{} {}H{}M{} {}V{}" stroke="{color}" stroke-width="{}" fill="none"/>"#,
        c1(x - r),
        c1(y),
        c1(x + r),
        c1(x),
        c1(y - r),
        c1(y + r),
        c1(width)
    );
}

/// `count` arrowheads along the runs (evenly spaced in arc length), pointing forward.
fn arrowheads(o: &mut String, runs: &[Vec<P>], count: usize, color: &str, bx: &Rect) {
    let seg_len = |a: P, b: P| (b.0 - a.0).hypot(b.1 - a.1);
    let total: f64 = runs
        .iter()
        .flat_map(|r| r.windows(2))
        .map(|w| seg_len(w[0], w[1]))
        .sum();
    if total.is_nan() || total <= 60.0 {
        return;
    }
    let mut targets = (1..=count)
        .map(|k| total * k as f64 / (count + 1) as f64)
        .peekable();
    let mut acc = 0.0;
    for w in runs.iter().flat_map(|r| r.windows(2)) {
        let l = seg_len(w[0], w[1]);
        while let Some(&t) = targets.peek() {
            if t > acc + l {
                break;
            }
            targets.next();
            if l < 1e-6 {
                continue;
            }
            let f = (t - acc) / l;
            let tip = (
                w[0].0 + f * (w[1].0 - w[0].0),
                w[0].1 + f * (w[1].1 - w[0].1),
            );
            let (ux, uy) = ((w[1].0 - w[0].0) / l, (w[1].1 - w[0].1) / l);
            let base = (tip.0 - 9.0 * ux, tip.1 - 9.0 * uy);
            let a = (base.0 - 4.0 * uy, base.1 + 4.0 * ux);
            let b = (base.0 + 4.0 * uy, base.1 - 4.0 * ux);
            if [tip, a, b].iter().all(|&p| bx.contains(p)) {
                let _ = writeln!(
                    o,
                    r#"<polygon class="arrow" points="{},{} {},{} {},{}" fill="{color}"/>"#,
                    c1(tip.0),
                    c1(tip.1),
                    c1(a.0),
                    c1(a.1),
                    c1(b.0),
                    c1(b.1)
                );
            }
        }
        acc += l;
    }
}

/// Numbered dots at the markers' places (entries `None` are not drawn), each number put
/// beside its dot where it collides with no other label.
fn draw_marker_dots(o: &mut String, placed: &[Option<P>], labels: &mut Placer) {
    for &(x, y) in placed.iter().flatten() {
        labels.block(x - 4.0, y - 4.0, x + 4.0, y + 4.0);
    }
    for (i, p) in placed.iter().enumerate() {
        if let Some((x, y)) = *p {
            let color = MARKER_COLORS[i % MARKER_COLORS.len()];
            let _ = writeln!(
                o,
                r##"<circle class="marker" cx="{}" cy="{}" r="4" fill="{color}" stroke="#ffffff" stroke-width="1"/>"##,
                c1(x),
                c1(y)
            );
            let num = (i + 1).to_string();
            let cands = [
                (x + 5.0, y - 5.0, Anchor::Start),
                (x - 5.0, y - 5.0, Anchor::End),
                (x + 5.0, y + 13.0, Anchor::Start),
                (x - 5.0, y + 13.0, Anchor::End),
            ];
            let (tx, ty, a) = labels.place(&cands, &num, 10.0).unwrap_or(cands[0]);
            let _ = writeln!(
                o,
                r#"<text x="{}" y="{}" text-anchor="{}" font-size="10" font-weight="bold" fill="{color}">{num}</text>"#,
                c1(tx),
                c1(ty),
                a.svg()
            );
        }
    }
}

/// Estimated advance width of `s` in a sans-serif face at `size` px.
fn text_width(s: &str, size: f64) -> f64 {
    s.chars()
        .map(|c| match c {
            'i' | 'j' | 'l' | '.' | ',' | ':' | ';' | '\'' | '|' | '!' | ' ' => 0.32,
            'm' | 'w' | 'M' | 'W' | '@' | '%' => 0.9,
            c if c.is_ascii_uppercase() => 0.7,
            _ => 0.6,
        })
        .sum::<f64>()
        * size
}

#[derive(Clone, Copy)]
enum Anchor {
    Start,
    Middle,
    End,
}

impl Anchor {
    fn svg(self) -> &'static str {
        match self {
            Anchor::Start => "start",
            Anchor::Middle => "middle",
            Anchor::End => "end",
        }
    }
}

/// Keeps point labels inside the plot box and off each other.
struct Placer {
    bx: Rect,
    taken: Vec<Rect>,
}

impl Placer {
    fn new(bx: Rect) -> Self {
        Placer {
            bx,
            taken: Vec::new(),
        }
    }

    fn block(&mut self, x0: f64, y0: f64, x1: f64, y1: f64) {
        self.taken.push(Rect { x0, y0, x1, y1 });
    }

    /// The first candidate (x, baseline y, anchor) where the text fits; it is then taken.
    fn place(
        &mut self,
        cands: &[(f64, f64, Anchor)],
        text: &str,
        size: f64,
    ) -> Option<(f64, f64, Anchor)> {
        let w = text_width(text, size);
        for &(x, y, a) in cands {
            if !(x.is_finite() && y.is_finite()) {
                continue;
            }
            let x0 = match a {
                Anchor::Start => x,
                Anchor::Middle => x - 0.5 * w,
                Anchor::End => x - w,
            };
            let r = Rect {
                x0,
                y0: y - 0.8 * size,
                x1: x0 + w,
                y1: y + 0.2 * size,
            };
            let inside = r.x0 >= self.bx.x0 + 2.0
                && r.x1 <= self.bx.x1 - 2.0
                && r.y0 >= self.bx.y0 + 2.0
                && r.y1 <= self.bx.y1 - 2.0;
            let free = self
                .taken
                .iter()
                .all(|t| r.x1 < t.x0 || r.x0 > t.x1 || r.y1 < t.y0 || r.y0 > t.y1);
            if inside && free {
                self.taken.push(r);
                return Some((x, y, a));
            }
        }
        None
    }
}

enum Sym<'a> {
    Line(&'a str, Option<&'a str>),
    Cross(&'a str),
    Dot(&'a str, usize),
}

/// A legend column: symbol, then text word-wrapped at `wrap` characters.
struct Legend {
    x: f64,
    y: f64,
    wrap: usize,
}

impl Legend {
    fn new(x: f64, y: f64, wrap: usize) -> Self {
        Legend { x, y, wrap }
    }

    fn entry(&mut self, o: &mut String, sym: Sym, label: &str) {
        let (x, ym) = (self.x, self.y);
        match sym {
            Sym::Line(color, dash) => {
                let dash = dash.map_or(String::new(), |d| format!(r#" stroke-dasharray="{d}""#));
                let _ = writeln!(
                    o,
                    r#"<line x1="{}" y1="{y}" x2="{}" y2="{y}" stroke="{color}" stroke-width="2"{dash}/>"#,
                    c1(x),
                    c1(x + 24.0),
                    y = c1(ym)
                );
            }
            Sym::Cross(color) => cross(o, x + 12.0, ym, 5.0, color, 1.8),
            Sym::Dot(color, k) => {
                let _ = writeln!(
                    o,
                    r#"<circle cx="{}" cy="{}" r="4" fill="{color}"/><text x="{}" y="{}" font-size="10" font-weight="bold" fill="{color}">{k}</text>"#,
                    c1(x + 6.0),
                    c1(ym),
                    c1(x + 13.0),
                    c1(ym + 4.0)
                );
            }
        }
        let lines = wrap_words(label, self.wrap);
        for (i, line) in lines.iter().enumerate() {
            let _ = writeln!(
                o,
                r#"<text class="legend" x="{}" y="{}">{}</text>"#,
                c1(x + 30.0),
                c1(ym + 4.0 + 13.0 * i as f64),
                esc(line)
            );
        }
        self.y += 13.0 * lines.len().max(1) as f64 + 7.0;
    }
}

/// Overlay and marker entries shared by the Nichols and Nyquist legends.
fn legend_tail(o: &mut String, lg: &mut Legend, d: &LoopPlotData, placed: &[Option<P>]) {
    for (k, (label, _)) in d.extra.iter().enumerate() {
        let color = EXTRA_COLORS[k % EXTRA_COLORS.len()];
        lg.entry(o, Sym::Line(color, Some("7 3")), label);
    }
    for (i, m) in d.markers.iter().enumerate() {
        let color = MARKER_COLORS[i % MARKER_COLORS.len()];
        let label = if placed.get(i).is_some_and(Option::is_some) {
            m.label.clone()
        } else {
            format!("{} (not on the plot)", m.label)
        };
        lg.entry(o, Sym::Dot(color, i + 1), &label);
    }
}

fn wrap_words(s: &str, width: usize) -> Vec<String> {
    let mut lines = Vec::new();
    let mut cur = String::new();
    for word in s.split_whitespace() {
        if !cur.is_empty() && cur.chars().count() + 1 + word.chars().count() > width {
            lines.push(std::mem::take(&mut cur));
        }
        if !cur.is_empty() {
            cur.push(' ');
        }
        cur.push_str(word);
    }
    if !cur.is_empty() || lines.is_empty() {
        lines.push(cur);
    }
    lines
}

// ---------------------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;

    /// A minimal XML well-formedness check: prolog, one root `<svg>` with the SVG
    /// namespace, balanced and properly nested tags, quoted unique attributes, valid
    /// entity references, and numeric attributes that parse as finite numbers.
    fn check_well_formed(s: &str) {
        assert!(!s.contains("NaN"), "NaN in output");
        assert!(!s.contains("inf"), "inf in output");
        let b = s.as_bytes();
        let mut i = 0;
        let skip_ws = |i: &mut usize| {
            while *i < b.len() && b[*i].is_ascii_whitespace() {
                *i += 1;
            }
        };
        let check_entities = |text: &str| {
            let mut rest = text;
            while let Some(p) = rest.find('&') {
                let after = &rest[p + 1..];
                let end = after.find(';').expect("unterminated entity");
                let name = &after[..end];
                let ok = matches!(name, "amp" | "lt" | "gt" | "quot" | "apos")
                    || (name.starts_with("#x")
                        && name.len() > 2
                        && name[2..].chars().all(|c| c.is_ascii_hexdigit()))
                    || (name.starts_with('#')
                        && name.len() > 1
                        && name[1..].chars().all(|c| c.is_ascii_digit()));
                assert!(ok, "bad entity &{name};");
                rest = &after[end + 1..];
            }
            for ch in text.chars() {
                assert!(
                    (ch as u32) >= 0x20 || matches!(ch, '\t' | '\n' | '\r'),
                    "control character"
                );
            }
        };
        let name_at = |i: &mut usize| -> String {
            let st = *i;
            while *i < b.len()
                && (b[*i].is_ascii_alphanumeric() || matches!(b[*i], b'_' | b':' | b'-' | b'.'))
            {
                *i += 1;
            }
            assert!(*i > st, "expected a name at byte {st}");
            assert!(!b[st].is_ascii_digit() && b[st] != b'-', "bad name start");
            s[st..*i].to_string()
        };
        if s.starts_with("<?xml") {
            i = s.find("?>").expect("unterminated prolog") + 2;
        }
        let mut stack: Vec<String> = Vec::new();
        let mut roots = 0;
        while i < b.len() {
            if b[i] == b'<' {
                if s[i..].starts_with("<!--") {
                    i += s[i..].find("-->").expect("unterminated comment") + 3;
                    continue;
                }
                if b.get(i + 1) == Some(&b'/') {
                    i += 2;
                    let name = name_at(&mut i);
                    skip_ws(&mut i);
                    assert_eq!(b[i], b'>', "bad end tag");
                    i += 1;
                    assert_eq!(
                        stack.pop().as_deref(),
                        Some(name.as_str()),
                        "mismatched tag"
                    );
                    continue;
                }
                i += 1;
                let name = name_at(&mut i);
                if stack.is_empty() {
                    roots += 1;
                    assert_eq!(name, "svg", "root must be <svg>");
                }
                let mut attrs: Vec<(String, String)> = Vec::new();
                loop {
                    let had_ws = i < b.len() && b[i].is_ascii_whitespace();
                    skip_ws(&mut i);
                    if s[i..].starts_with("/>") {
                        i += 2;
                        break;
                    }
                    if b[i] == b'>' {
                        i += 1;
                        stack.push(name.clone());
                        break;
                    }
                    assert!(had_ws, "attributes must be separated by whitespace");
                    let an = name_at(&mut i);
                    assert_eq!(b[i], b'=', "attribute {an} without value");
                    i += 1;
                    let q = b[i];
                    assert!(q == b'"' || q == b'\'', "unquoted attribute {an}");
                    i += 1;
                    let end = i + s[i..].find(q as char).expect("unterminated attribute");
                    let v = &s[i..end];
                    assert!(!v.contains('<'), "< in attribute");
                    check_entities(v);
                    assert!(
                        attrs.iter().all(|(n, _)| *n != an),
                        "duplicate attribute {an}"
                    );
                    attrs.push((an, v.to_string()));
                    i = end + 1;
                }
                if name == "svg" && stack.len() <= 1 {
                    for need in ["xmlns", "viewBox", "width", "height"] {
                        assert!(attrs.iter().any(|(n, _)| n == need), "svg lacks {need}");
                    }
                    assert!(attrs
                        .iter()
                        .any(|(n, v)| n == "xmlns" && v == "http://www.w3.org/2000/svg"));
                }
                for (an, v) in &attrs {
                    let numeric = matches!(
                        an.as_str(),
                        "x" | "y"
                            | "x1"
                            | "y1"
                            | "x2"
                            | "y2"
                            | "cx"
                            | "cy"
                            | "r"
                            | "width"
                            | "height"
                            | "points"
                            | "d"
                            | "viewBox"
                            | "stroke-width"
                    );
                    if numeric {
                        for tok in v
                            .split(|c: char| c.is_ascii_alphabetic() || c == ',' || c == ' ')
                            .filter(|t| !t.is_empty())
                        {
                            let x: f64 = tok.parse().unwrap_or_else(|_| {
                                panic!("non-numeric token {tok:?} in {an}=\"{v}\"")
                            });
                            assert!(x.is_finite());
                        }
                    }
                }
            } else {
                let end = s[i..].find('<').map_or(b.len(), |p| i + p);
                let text = &s[i..end];
                if stack.is_empty() {
                    assert!(text.trim().is_empty(), "text outside the root element");
                }
                check_entities(text);
                i = end;
            }
        }
        assert!(stack.is_empty(), "unclosed tags: {stack:?}");
        assert_eq!(roots, 1, "exactly one root element");
    }

    fn logspace(a: f64, b: f64, n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| 10f64.powf(a + (b - a) * i as f64 / (n - 1) as f64))
            .collect()
    }

    fn cdiv(a: P, b: P) -> P {
        let d = b.0 * b.0 + b.1 * b.1;
        ((a.0 * b.0 + a.1 * b.1) / d, (a.1 * b.0 - a.0 * b.1) / d)
    }

    fn cmul(a: P, b: P) -> P {
        (a.0 * b.0 - a.1 * b.1, a.0 * b.1 + a.1 * b.0)
    }

    /// L(s) = 1/(s(s+1)).
    fn double_lag(w: &[f64]) -> Vec<P> {
        w.iter()
            .map(|&w| cdiv((1.0, 0.0), cmul((0.0, w), (1.0, w))))
            .collect()
    }

    /// L(s) = e^{-sτ}/s.
    fn delayed_integrator(w: &[f64], tau: f64) -> Vec<P> {
        w.iter()
            .map(|&w| cdiv(((w * tau).cos(), -(w * tau).sin()), (0.0, w)))
            .collect()
    }

    /// The subpaths of the `d` attribute of the `<path>` carrying `class="{class}"`.
    fn path_points(svg: &str, class: &str) -> Vec<Vec<P>> {
        let tag_start = svg
            .find(&format!(r#"<path class="{class}""#))
            .expect("path present");
        let tag = &svg[tag_start..tag_start + svg[tag_start..].find("/>").unwrap()];
        let d = &tag[tag.find(" d=\"").unwrap() + 4..];
        let d = &d[..d.find('"').unwrap()];
        let mut runs: Vec<Vec<P>> = Vec::new();
        for sub in d.split('M').filter(|s| !s.is_empty()) {
            let nums: Vec<f64> = sub
                .split(['L', ' '])
                .filter(|t| !t.is_empty())
                .map(|t| t.parse().unwrap())
                .collect();
            runs.push(nums.chunks(2).map(|c| (c[0], c[1])).collect());
        }
        runs
    }

    fn sample_markers() -> Vec<Marker> {
        vec![
            Marker {
                freq_rad_s: 0.786,
                label: "PM 51.8° @ 0.786 rad/s".into(),
            },
            Marker {
                freq_rad_s: 3.0,
                label: "GM <&> \"test\" @ 3 rad/s".into(),
            },
        ]
    }

    #[test]
    fn all_plots_are_well_formed_and_carry_markers_and_overlays() {
        let w = logspace(-2.0, 2.0, 400);
        let l = double_lag(&w);
        let markers = sample_markers();
        let extra = vec![(
            "−1/N(a) <sat> & co",
            (1..50)
                .map(|k| (-1.0 - 0.2 * k as f64, 0.0))
                .collect::<Vec<_>>(),
        )];
        let d = LoopPlotData {
            title: "L = 1/(s(s+1)) <test> & 'quotes'",
            freq_rad_s: &w,
            response: &l,
            markers: &markers,
            extra: &extra,
        };
        for (kind, svg) in [
            ("bode", bode_svg(&d)),
            ("nichols", nichols_svg(&d)),
            ("nyquist", nyquist_svg(&d)),
        ] {
            check_well_formed(&svg);
            assert!(
                svg.contains("&lt;test&gt; &amp; &apos;quotes&apos;"),
                "{kind}: title"
            );
            assert!(svg.contains("PM 51.8° @ 0.786 rad/s"), "{kind}: marker 1");
            assert!(
                svg.contains("GM &lt;&amp;&gt; &quot;test&quot; @ 3 rad/s"),
                "{kind}: marker 2"
            );
            assert!(svg.len() < 200_000, "{kind}: {} bytes", svg.len());
            if kind == "bode" {
                assert_eq!(svg.matches(r#"<line class="marker""#).count(), 2);
                assert!(svg.contains("Frequency ω (rad/s)") && svg.contains("Phase (deg)"));
                for lbl in ["0.01", "0.1", ">1<", "10", "100"] {
                    assert!(svg.contains(lbl), "decade label {lbl}");
                }
            } else {
                assert!(svg.contains("−1/N(a) &lt;sat&gt; &amp; co"), "{kind}");
                assert!(
                    svg.contains(r#"<path class="extra""#),
                    "{kind}: overlay drawn"
                );
                assert_eq!(
                    svg.matches(r#"<circle class="marker""#).count(),
                    2,
                    "{kind}"
                );
                assert!(
                    svg.contains(r#"class="critical""#),
                    "{kind}: critical point"
                );
            }
            if kind == "nichols" {
                assert!(svg.contains(r#"class="m-contour""#));
                assert!(svg.contains("+3 dB") && svg.contains("−6 dB"));
            }
            if kind == "nyquist" {
                assert!(svg.contains(r#"class="unit-circle""#));
                assert!(svg.contains(r#"class="mirror""#));
                assert!(svg.matches(r#"class="arrow""#).count() >= 2);
                assert!(svg.contains("log-compressed"));
            }
        }
    }

    #[test]
    fn bode_magnitude_crosses_0_db_at_the_analytic_crossover() {
        let w = logspace(-2.0, 2.0, 400);
        let l = double_lag(&w);
        let d = LoopPlotData {
            title: "double lag",
            freq_rad_s: &w,
            response: &l,
            markers: &[],
            extra: &[],
        };
        // |L| = 1 ⇔ ω²(1 + ω²) = 1 ⇔ ω² = (√5 − 1)/2.
        let wc = ((5f64.sqrt() - 1.0) / 2.0).sqrt();
        assert!((wc - 0.786).abs() < 1e-3);
        let lay = bode_layout(&d);
        let (xc, y0) = (lay.freq.map(wc), lay.mag.map(0.0));
        let svg = bode_svg(&d);
        check_well_formed(&svg);
        let mut crossings = Vec::new();
        for run in path_points(&svg, "mag") {
            for s in run.windows(2) {
                let ((xa, ya), (xb, yb)) = (s[0], s[1]);
                if (ya - y0) * (yb - y0) <= 0.0 && ya != yb {
                    crossings.push(xa + (y0 - ya) / (yb - ya) * (xb - xa));
                }
            }
        }
        assert_eq!(crossings.len(), 1, "{crossings:?}");
        assert!((crossings[0] - xc).abs() < 0.6, "{} vs {xc}", crossings[0]);
        // Axis sanity: decades at the box edges, 0 dB inside the panel.
        assert_eq!((lay.freq.lo_dec, lay.freq.hi_dec), (-2, 2));
        assert!((lay.freq.map(1.0) - 0.5 * (BODE_MAG.x0 + BODE_MAG.x1)).abs() < 1e-9);
        assert!(y0 > BODE_MAG.y0 && y0 < BODE_MAG.y1);
        // Phase starts near −90° (one integrator), ends near −180°.
        let ph = unwrap_phase_deg(&w, &l);
        assert!((ph[0] + 90.0).abs() < 1.0 && (ph[399] + 180.0).abs() < 1.0);
        assert!(lay.phase.lo <= -180.0 && lay.phase.hi >= -90.0);
    }

    #[test]
    fn delay_phase_unwraps_monotonically_below_minus_360() {
        let tau = 0.1;
        let w = logspace(-2.0, 2.5, 600);
        let l = delayed_integrator(&w, tau);
        let ph = unwrap_phase_deg(&w, &l);
        for (i, (&p, &wi)) in ph.iter().zip(&w).enumerate() {
            let exact = -90.0 - (wi * tau).to_degrees();
            assert!((p - exact).abs() < 1e-6, "sample {i}: {p} vs {exact}");
        }
        for s in ph.windows(2) {
            assert!(s[1] < s[0], "not decreasing: {s:?}");
            assert!(s[0] - s[1] < 180.0, "jump {s:?}");
        }
        assert!(*ph.last().unwrap() < -360.0 * 4.0);
        // The plots cope: the phase axis covers the range, no 360° jumps in the drawn path.
        let d = LoopPlotData {
            title: "delay",
            freq_rad_s: &w,
            response: &l,
            markers: &[],
            extra: &[],
        };
        let lay = bode_layout(&d);
        assert!(lay.phase.lo <= *ph.last().unwrap() && lay.phase.hi >= -90.0);
        let svg = bode_svg(&d);
        check_well_formed(&svg);
        let runs = path_points(&svg, "phase");
        assert_eq!(runs.len(), 1);
        let jump_px = (lay.phase.map(0.0) - lay.phase.map(360.0)).abs();
        for s in runs[0].windows(2) {
            assert!(s[1].1 >= s[0].1 - 0.1, "phase path goes up");
            assert!((s[1].1 - s[0].1) < 0.5 * jump_px);
        }
        check_well_formed(&nichols_svg(&d));
        check_well_formed(&nyquist_svg(&d));
    }

    #[test]
    fn phase_branch_follows_the_integrator_count() {
        let w = logspace(-3.0, 1.0, 200);
        // 1/(s²(s+1)): principal value near +179.9° at low frequency, shown near −180°.
        let l: Vec<P> = w
            .iter()
            .map(|&w| cdiv((1.0, 0.0), cmul((-w * w, 0.0), (1.0, w))))
            .collect();
        let ph = unwrap_phase_deg(&w, &l);
        assert!((ph[0] + 180.0).abs() < 1.0, "{}", ph[0]);
        assert!(ph.windows(2).all(|s| s[1] < s[0]));
        // (s + 1)/1: no integrator, starts near 0°.
        let l: Vec<P> = w.iter().map(|&w| (1.0, w)).collect();
        assert!(unwrap_phase_deg(&w, &l)[0].abs() < 1.0);
    }

    #[test]
    fn nyquist_compression_keeps_the_unit_circle() {
        assert_eq!(compress_radius(0.0), 0.0);
        assert!((compress_radius(1.0) - 1.0).abs() < 1e-15);
        // r′ = log10(1 + r)/log10(2).
        for r in [0.01, 0.5, 2.0, 10.0, 1e6] {
            let want = (1.0f64 + r).log10() / 2f64.log10();
            assert!((compress_radius(r) - want).abs() < 1e-12 * want.max(1.0));
        }
        let mut last = -1.0;
        for k in -40..=40 {
            let r = 10f64.powf(k as f64 / 4.0);
            let c = compress_radius(r);
            assert!(c > last);
            last = c;
        }
        for k in 0..36 {
            let a = (k as f64 * 10.0).to_radians();
            let (x, y) = nyquist_map(a.cos(), a.sin());
            assert!((x.hypot(y) - 1.0).abs() < 1e-12);
            assert!((y.atan2(x) - a.sin().atan2(a.cos())).abs() < 1e-12);
            let (x, y) = nyquist_map(1e5 * a.cos(), 1e5 * a.sin());
            assert!((x.hypot(y) - compress_radius(1e5)).abs() < 1e-9);
        }
        assert_eq!(nyquist_map(-1.0, 0.0), (-1.0, 0.0));
        let (x, y) = nyquist_map(1e308, -1e308);
        assert!(x.is_finite() && y.is_finite() && x > 0.0 && y < 0.0);
    }

    #[test]
    fn m_contours_have_the_stated_closed_loop_gain() {
        for m_db in M_CONTOURS_DB {
            let m = 10f64.powf(m_db / 20.0);
            for c in m_contour_curves(m_db, -180.0) {
                assert!(c.len() > 50);
                for (ph, g) in c {
                    let r = 10f64.powf(g / 20.0);
                    let l = (r * ph.to_radians().cos(), r * ph.to_radians().sin());
                    let t = cdiv(l, (1.0 + l.0, l.1));
                    let got = t.0.hypot(t.1);
                    assert!(
                        (got - m).abs() < 1e-6 * m,
                        "M {m_db} dB at ({ph}, {g}): {got}"
                    );
                }
            }
            for ph in [-170.0, -120.0, -60.0] {
                for g in m_contour_gains_db(m_db, ph) {
                    let r = 10f64.powf(g / 20.0);
                    let l = (r * ph.to_radians().cos(), r * ph.to_radians().sin());
                    let t = cdiv(l, (1.0 + l.0, l.1));
                    assert!((t.0.hypot(t.1) - m).abs() < 1e-9);
                }
            }
        }
        // Positive contours are closed loops around the critical point.
        let c = &m_contour_curves(3.0, -180.0)[0];
        assert_eq!(c.first(), c.last());
        assert!(c.iter().all(|&(ph, _)| ph > -270.0 && ph < -90.0));
        // Shifted copies sit next to the other critical points.
        let c = &m_contour_curves(3.0, -540.0)[0];
        assert!(c.iter().all(|&(ph, _)| ph > -630.0 && ph < -450.0));
    }

    #[test]
    fn non_finite_points_break_the_curves_and_never_reach_the_svg() {
        let mut w = logspace(-2.0, 2.0, 300);
        let mut l = double_lag(&w);
        l[10] = (f64::NAN, 0.0);
        l[11] = (f64::INFINITY, 1.0);
        l[150] = (0.0, f64::NEG_INFINITY);
        l[200] = (0.0, 0.0);
        l[250] = (1e300, 1e300); // absurd but finite: clipped at the box
        l[251] = (1e-300, 0.0);
        w[100] = f64::NAN;
        w[101] = 0.0;
        w[102] = -1.0;
        let markers = vec![
            Marker {
                freq_rad_s: f64::NAN,
                label: "bad".into(),
            },
            Marker {
                freq_rad_s: 1e9,
                label: "far".into(),
            },
        ];
        let extra = vec![(
            "overlay with holes",
            vec![
                (f64::NAN, 1.0),
                (-2.0, 0.0),
                (f64::INFINITY, 0.0),
                (-3.0, -0.1),
                (-4.0, -0.2),
            ],
        )];
        let d = LoopPlotData {
            title: "holes",
            freq_rad_s: &w,
            response: &l,
            markers: &markers,
            extra: &extra,
        };
        for svg in [bode_svg(&d), nichols_svg(&d), nyquist_svg(&d)] {
            check_well_formed(&svg);
            assert!(!svg.contains("NaN") && !svg.contains("inf"));
        }
        for svg in [nichols_svg(&d), nyquist_svg(&d)] {
            assert!(svg.contains("bad (not on the plot)"));
            assert!(svg.contains("far (not on the plot)"));
        }
        let svg = bode_svg(&d);
        let runs = path_points(&svg, "mag");
        assert!(runs.len() >= 4, "breaks at the bad samples: {}", runs.len());
        for p in runs.iter().flatten() {
            assert!(BODE_MAG.contains(*p), "{p:?} outside the box");
        }
        let runs = path_points(&nyquist_svg(&d), "loop");
        for p in runs.iter().flatten() {
            assert!(NYQ_BOX.contains(*p), "{p:?} outside the box");
        }
    }

    #[test]
    fn degenerate_inputs_still_give_valid_documents() {
        let nan = [(f64::NAN, f64::NAN); 3];
        let wn = [1.0, 2.0, 3.0];
        let one_w = [1.0];
        let one_l = [(0.5, -0.5)];
        let cases: [(&[f64], &[P]); 4] = [(&[], &[]), (&wn, &nan), (&one_w, &one_l), (&wn, &one_l)];
        for (w, l) in cases {
            let d = LoopPlotData {
                title: "",
                freq_rad_s: w,
                response: l,
                markers: &[],
                extra: &[],
            };
            for svg in [bode_svg(&d), nichols_svg(&d), nyquist_svg(&d)] {
                check_well_formed(&svg);
            }
        }
    }

    #[test]
    fn long_responses_are_decimated() {
        let w = logspace(-3.0, 3.0, 20_000);
        let l = double_lag(&w);
        let d = LoopPlotData {
            title: "long",
            freq_rad_s: &w,
            response: &l,
            markers: &[],
            extra: &[],
        };
        for (svg, class) in [
            (bode_svg(&d), "mag"),
            (bode_svg(&d), "phase"),
            (nichols_svg(&d), "loop"),
            (nyquist_svg(&d), "loop"),
        ] {
            check_well_formed(&svg);
            let n: usize = path_points(&svg, class).iter().map(Vec::len).sum();
            assert!(n <= MAX_POINTS + 2, "{class}: {n} points");
            assert!(svg.len() < 250_000, "{} bytes", svg.len());
        }
        // Decimation keeps breaks.
        let pts: Vec<Option<P>> = (0..10_000)
            .map(|i| (i != 5_000).then_some((i as f64, 0.0)))
            .collect();
        let dec = decimate(&pts, 1000);
        assert!(dec.len() <= 1004);
        assert_eq!(dec.iter().filter(|p| p.is_none()).count(), 1);
        assert!(dec.contains(&Some((4999.0, 0.0))) && dec.contains(&Some((5001.0, 0.0))));
    }

    #[test]
    fn clipping_and_formatting_helpers() {
        let r = Rect {
            x0: 0.0,
            y0: 0.0,
            x1: 10.0,
            y1: 10.0,
        };
        let runs = clip_path(
            &[Some((-5.0, 5.0)), Some((5.0, 5.0)), Some((15.0, 5.0))],
            &r,
        );
        assert_eq!(runs, vec![vec![(0.0, 5.0), (5.0, 5.0), (10.0, 5.0)]]);
        let runs = clip_path(
            &[
                Some((5.0, 5.0)),
                Some((5.0, 50.0)),
                Some((6.0, 5.0)),
                None,
                Some((7.0, 5.0)),
                Some((8.0, 5.0)),
            ],
            &r,
        );
        assert_eq!(runs.len(), 3);
        assert_eq!(c1(-0.04), "0");
        assert_eq!(c1(12.0), "12");
        assert_eq!(c1(-3.25), "-3.3");
        assert_eq!(decade_label(-2), "0.01");
        assert_eq!(decade_label(0), "1");
        assert_eq!(decade_label(2), "100");
        assert_eq!(decade_label(-7), "1e−7");
        assert_eq!(fmt_num(-180.0), "−180");
        assert_eq!(esc("a<b>&\"'\u{1}"), "a&lt;b&gt;&amp;&quot;&apos;");
        assert_eq!(nice125(13.0), 20.0);
        assert_eq!(phase_step(100.0), 180.0);
        assert_eq!(phase_step(500.0), 720.0);
        assert_eq!(wrap_words("a bb ccc dddd", 6), vec!["a bb", "ccc", "dddd"]);
    }
}
