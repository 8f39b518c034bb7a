//! `disperse report`: one self-contained HTML page summarising a results dataset.
//!
//! The page is static HTML with inline CSS and inline SVG (hand-written, in the style of
//! [`crate::plots`]; no JavaScript, no external resources, no fonts to fetch). Its size does
//! not depend on the number of cases: everything drawn is binned.
//!
//! * Summary tables: the dataset (cases planned, listed, analysed, failed; gaps), stability
//!   per configuration, the worst margins of every loop and configuration with the case
//!   they come from, limit-cycle predictions, the worst cases with their parameter values,
//!   and the parameters' correlation with the worst margins. Every number a test may check
//!   sits in a cell with `data-k` (a stable key, e.g. `m.blended.roll_aero.pm_deg.min`) and
//!   `data-v` (the exact value: a shortest round-trip decimal, `inf`, `-inf` or `null`).
//! * Margin histograms per loop and configuration (see [`stats::FineHist`]: fixed fine
//!   bins over physically meaningful ranges, merged into ≤ 30 display bins over the range
//!   the data occupy; values outside the range, +∞, −∞ and null get bars of their own).
//! * Heatmaps of the per-case worst phase margin and worst upper gain margin over pairs of
//!   swept parameters: [`aggregate::HEATMAP_BINS`]² cells over each parameter's observed
//!   range, colour = the worst case in the cell. Grids are kept for every pair of the first
//!   [`aggregate::MAX_HEATMAP_PARAMS`] parameters; the pairs shown are those whose cells
//!   explain most of the metric's variance (correlation ratio η²).
//! * Eigenvalue clouds per configuration as a density grid over asinh-scaled (Re, Im).
//! * Nichols charts of every loop: the nominal case and the cases with the worst phase and
//!   gain margins of that loop, recomputed by the caller (the dataset stores no responses;
//!   see [`Recomputed`]), with the −1/N(a) locus on the RCS loops.
//!
//! Memory: the accumulators have a fixed size (about 5 MB per thread for the histograms, a
//! few MB for the heatmap grids of 24 parameters); one batch's parts per thread are in
//! memory while they are folded.

pub mod aggregate;
pub mod charts;
pub mod stats;

use std::fmt::Write as _;

use disperse_engine::control::{Config, LoopId, CONFIGS};

pub use aggregate::{aggregate, loop_keys, Aggregate};
use aggregate::{CaseWorst, HEATMAP_BINS};
use stats::{Extreme, MARGIN_METRICS};

use crate::plots::{esc, nichols_overlay_svg, Curve as PlotCurve, LoopPlotData, Marker};

/// One recomputed response of a loop.
#[derive(Debug, Clone)]
pub struct Curve {
    /// e.g. `nominal`, `case 17: worst PM`.
    pub label: String,
    pub freq_rad_s: Vec<f64>,
    pub response: Vec<(f64, f64)>,
    /// Margin markers (drawn on the first curve of a chart only).
    pub markers: Vec<Marker>,
}

/// A Nichols chart of one loop: the first curve is the nominal case.
#[derive(Debug, Clone)]
pub struct NicholsChart {
    pub config: Config,
    pub lp: LoopId,
    pub curves: Vec<Curve>,
    /// The −1/N(a) locus (legend label, points in the L plane) of an RCS loop.
    pub locus: Option<(String, Vec<(f64, f64)>)>,
    /// A remark under the chart (e.g. recomputed versus stored margins).
    pub note: Option<String>,
}

/// What the caller recomputed from the dataset's manifest (spec and vehicle): the loop
/// responses of the nominal case and the worst cases, and the nominal eigenvalues.
#[derive(Debug, Clone, Default)]
pub struct Recomputed {
    pub charts: Vec<NicholsChart>,
    /// Nominal closed-loop eigenvalues per configuration (Im ≥ 0 and < 0 alike).
    pub nominal_eigen: Vec<(Config, Vec<(f64, f64)>)>,
    /// Problems worth showing at the top of the page (mismatches, what could not be
    /// recomputed and why).
    pub warnings: Vec<String>,
    /// Facts about the recomputation (model, cases, time).
    pub notes: Vec<String>,
}

fn plural(n: u64, what: &str) -> String {
    if n == 1 {
        format!("1 {what}")
    } else {
        format!("{n} {what}s")
    }
}

/// The exact value of a cell for `data-v`.
fn exact(v: Option<f64>) -> String {
    match v {
        None => "null".into(),
        Some(x) if x == f64::INFINITY => "inf".into(),
        Some(x) if x == f64::NEG_INFINITY => "-inf".into(),
        Some(x) => format!("{x:?}"),
    }
}

struct Page {
    o: String,
}

impl Page {
    fn num(&mut self, key: &str, v: Option<f64>) {
        let shown = v.map_or_else(|| "–".to_owned(), charts::short);
        let _ = write!(
            self.o,
            r#"<td class="n" data-k="{}" data-v="{}">{}</td>"#,
            esc(key),
            exact(v),
            esc(&shown)
        );
    }

    fn count(&mut self, key: &str, n: u64) {
        let _ = write!(
            self.o,
            r#"<td class="n" data-k="{}" data-v="{n}">{n}</td>"#,
            esc(key)
        );
    }

    fn case(&mut self, key: &str, e: Option<Extreme>) {
        match e {
            Some(e) => {
                let _ = write!(
                    self.o,
                    r#"<td class="n" data-k="{}" data-v="{}">{}</td>"#,
                    esc(key),
                    e.case_id,
                    e.case_id
                );
            }
            None => {
                let _ = write!(
                    self.o,
                    r#"<td class="n" data-k="{}" data-v="null">–</td>"#,
                    esc(key)
                );
            }
        }
    }

    fn td(&mut self, s: &str) {
        let _ = write!(self.o, "<td>{}</td>", esc(s));
    }

    fn th_row(&mut self, cols: &[&str]) {
        self.o.push_str("<tr>");
        for c in cols {
            let _ = write!(self.o, "<th>{}</th>", esc(c));
        }
        self.o.push_str("</tr>\n");
    }

    fn h2(&mut self, id: &str, title: &str) {
        let _ = writeln!(self.o, r#"<h2 id="{id}">{}</h2>"#, esc(title));
    }

    fn p(&mut self, s: &str) {
        let _ = writeln!(self.o, "<p>{}</p>", esc(s));
    }

    /// An SVG from `plots`, without its XML declaration.
    fn svg(&mut self, svg: &str) {
        let body = match svg.find("<svg") {
            Some(i) => &svg[i..],
            None => svg,
        };
        self.o.push_str(body);
    }
}

const CSS: &str = r#"
body{font-family:"DejaVu Sans",Arial,Helvetica,sans-serif;font-size:14px;color:#222;margin:24px auto;max-width:1500px;padding:0 16px;background:#fafafa}
h1{font-size:24px;margin:0 0 4px}
h2{font-size:19px;margin:32px 0 8px;border-bottom:1px solid #ccc;padding-bottom:4px}
h3{font-size:15px;margin:18px 0 6px}
table{border-collapse:collapse;margin:6px 0 12px;background:#fff}
th,td{border:1px solid #ccc;padding:3px 7px;text-align:left;vertical-align:top}
th{background:#eef1f5;font-weight:bold}
div.wide{overflow-x:auto;max-width:100%}
td.n{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
.alert{border:2px solid #d62728;background:#fdecea;padding:8px 14px;margin:12px 0}
.alert h2{border:none;margin:4px 0;color:#a11}
.ok{border:1px solid #2ca02c;background:#eef8ee;padding:6px 14px;margin:12px 0}
.grid{display:flex;flex-wrap:wrap;gap:8px;align-items:flex-start}
.grid figure{margin:0}
figure{margin:8px 0;background:#fff}
figcaption{font-size:12px;color:#555;max-width:720px;padding:2px 4px}
nav a{margin-right:12px}
.muted{color:#666;font-size:12px}
code{background:#eee;padding:0 3px}
svg{display:block}
"#;

fn config_index(c: Config) -> usize {
    CONFIGS.iter().position(|&x| x == c).unwrap_or(0)
}

/// The report page.
pub fn render_html(a: &Aggregate, r: &Recomputed) -> String {
    let mut pg = Page {
        o: String::with_capacity(1 << 20),
    };
    let title = format!("disperse report: {}", a.spec_name);
    let _ = writeln!(
        pg.o,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n<style>{CSS}</style>\n</head>\n<body>",
        esc(&title)
    );
    let _ = writeln!(pg.o, "<h1>{}</h1>", esc(&title));
    let _ = writeln!(
        pg.o,
        r#"<p class="muted">{} · vehicle {} · model {} · engine {} · {} manifest(s)</p>"#,
        esc(&a.dir.display().to_string()),
        esc(&a.vehicle),
        esc(a.analysis["model"].as_str().unwrap_or("?")),
        esc(&a.engine_version),
        a.manifests.len()
    );
    pg.o.push_str(
        "<nav><a href=\"#dataset\">Dataset</a><a href=\"#stability\">Stability</a><a href=\"#margins\">Worst margins</a><a href=\"#cycles\">Limit cycles</a><a href=\"#worst\">Worst cases</a><a href=\"#params\">Parameters</a><a href=\"#histograms\">Histograms</a><a href=\"#heatmaps\">Heatmaps</a><a href=\"#eigen\">Eigenvalues</a><a href=\"#nichols\">Nichols</a><a href=\"#method\">Method</a></nav>\n",
    );

    // Problems first.
    let unstable: u64 = a.configs.iter().map(|c| c.unstable).sum();
    let missing = a.cases_total.saturating_sub(a.rows);
    if !a.gaps.is_empty() || a.failed > 0 || missing > 0 || !r.warnings.is_empty() {
        pg.o.push_str(r#"<div class="alert" id="problems"><h2>Incomplete or failed</h2><ul>"#);
        if missing > 0 {
            let _ = write!(
                pg.o,
                "<li><b>{missing} of {} without results</b> (not run, or in shards not present).</li>",
                plural(a.cases_total, "case")
            );
        }
        for g in &a.gaps {
            let _ = write!(pg.o, r#"<li class="gap">{}</li>"#, esc(g));
        }
        if a.failed > 0 {
            let _ = write!(
                pg.o,
                r##"<li><b>{} failed</b> (no margins or eigenvalues; see <a href="#failures">the list</a>). They are left out of every statistic below except the counts.</li>"##,
                plural(a.failed, "case")
            );
        }
        for w in &r.warnings {
            let _ = write!(pg.o, r#"<li class="warning">{}</li>"#, esc(w));
        }
        pg.o.push_str("</ul></div>\n");
    } else {
        let _ = writeln!(
            pg.o,
            r#"<div class="ok">Complete: all {} cases analysed, none failed.</div>"#,
            a.cases_total
        );
    }
    if unstable > 0 {
        let _ = writeln!(
            pg.o,
            r##"<div class="alert"><b>Closed-loop unstable cases</b>: {} (case × configuration; see <a href="#stability">stability</a>).</div>"##,
            unstable
        );
    }

    // Dataset.
    pg.h2("dataset", "Dataset");
    pg.o.push_str("<table>");
    pg.th_row(&["quantity", "value"]);
    for (label, key, v) in [
        ("cases in the sweep", "cases.total", a.cases_total),
        (
            "cases listed by the manifests",
            "cases.listed",
            a.cases_listed,
        ),
        ("rows of `cases`", "cases.rows", a.rows),
        ("analysed (status ok)", "cases.ok", a.ok),
        ("failed", "cases.failed", a.failed),
        ("shards", "shards", a.shard_count),
    ] {
        pg.o.push_str("<tr>");
        pg.td(label);
        pg.count(key, v);
        pg.o.push_str("</tr>\n");
    }
    pg.o.push_str("</table>\n<table>");
    pg.th_row(&["manifest", "status"]);
    for (m, s) in &a.manifests {
        pg.o.push_str("<tr>");
        pg.td(m);
        pg.td(s);
        pg.o.push_str("</tr>");
    }
    pg.o.push_str("</table>\n");
    if a.failed > 0 {
        let _ = writeln!(
            pg.o,
            r#"<h3 id="failures">Failed cases (first {} of {} by case id)</h3>"#,
            a.failures.len(),
            a.failed
        );
        pg.o.push_str("<table>");
        pg.th_row(&["case_id", "error"]);
        for (i, (k, e)) in a.failures.iter().enumerate() {
            pg.o.push_str("<tr>");
            let _ = write!(
                pg.o,
                r#"<td class="n" data-k="failed.{i}.case" data-v="{k}">{k}</td>"#
            );
            pg.td(e);
            pg.o.push_str("</tr>\n");
        }
        pg.o.push_str("</table>\n");
    }

    // Stability.
    pg.h2("stability", "Closed-loop stability per configuration");
    pg.o.push_str("<table>");
    pg.th_row(&[
        "configuration",
        "stable",
        "unstable",
        "no value",
        "largest max_real (1/s)",
        "case",
        "smallest min_zeta",
        "case",
    ]);
    for c in &a.configs {
        let n = c.config.name();
        pg.o.push_str("<tr>");
        pg.td(n);
        pg.count(&format!("cfg.{n}.stable"), c.stable);
        pg.count(&format!("cfg.{n}.unstable"), c.unstable);
        pg.count(&format!("cfg.{n}.null"), c.null);
        pg.num(
            &format!("cfg.{n}.max_real.max"),
            c.max_real.map(|e| e.value),
        );
        pg.case(&format!("cfg.{n}.max_real.case"), c.max_real);
        pg.num(
            &format!("cfg.{n}.min_zeta.min"),
            c.min_zeta.map(|e| e.value),
        );
        pg.case(&format!("cfg.{n}.min_zeta.case"), c.min_zeta);
        pg.o.push_str("</tr>\n");
    }
    pg.o.push_str("</table>\n");

    // Worst margins.
    pg.h2("margins", "Worst margins per loop and configuration");
    pg.p("Loop at a time (the other loops of the configuration closed). Worst: smallest phase, upper gain, delay and flex margins; the lower gain margin closest to 0 dB. Counts of +∞ (no phase crossover with |L| ≤ 1) and null (the margin does not apply) are separate columns; they are not part of the minima.");
    pg.o.push_str("<table>");
    pg.th_row(&[
        "configuration",
        "loop",
        "rows",
        "PM min (deg)",
        "case",
        "PM null",
        "GM↑ min (dB)",
        "case",
        "GM↑ +∞",
        "GM↓ worst (dB)",
        "case",
        "DM min (s)",
        "case",
        "flex GM min (dB)",
        "case",
    ]);
    for l in &a.loops {
        let base = format!("m.{}.{}", l.config.name(), l.lp.name());
        pg.o.push_str("<tr>");
        pg.td(l.config.name());
        pg.td(l.lp.name());
        pg.count(&format!("{base}.rows"), l.rows);
        for (mi, def) in MARGIN_METRICS.iter().enumerate() {
            let m = &l.metrics[mi];
            let w = m.worst(def);
            let key = format!("{base}.{}", def.column);
            pg.num(
                &format!("{key}.{}", if def.worst_is_max { "max" } else { "min" }),
                w.map(|e| e.value),
            );
            pg.case(&format!("{key}.case"), w);
            if def.column == "pm_deg" {
                pg.count(&format!("{key}.null"), m.null);
            }
            if def.column == "gm_high_db" {
                pg.count(&format!("{key}.inf"), m.pos_inf);
            }
        }
        pg.o.push_str("</tr>\n");
    }
    pg.o.push_str("</table>\n");

    // Limit cycles.
    pg.h2(
        "cycles",
        "Describing-function limit cycles of the RCS loops",
    );
    if a.cycles.iter().all(|c| c.rows == 0) {
        pg.p("No limit-cycle rows: the sweep ran without the describing-function check ([analysis] describing_function = false).");
    } else {
        pg.o.push_str("<table>");
        pg.th_row(&[
            "configuration",
            "loop",
            "rows",
            "predicted",
            "stable cycles",
            "largest amplitude",
            "case",
            "smallest |DF gain margin| (dB), no cycle",
            "case",
            "DF GM +∞",
        ]);
        for c in &a.cycles {
            let base = format!("lc.{}.{}", c.config.name(), c.lp.name());
            pg.o.push_str("<tr>");
            pg.td(c.config.name());
            pg.td(c.lp.name());
            pg.count(&format!("{base}.rows"), c.rows);
            pg.count(&format!("{base}.predicted"), c.predicted);
            pg.count(&format!("{base}.stable"), c.stable);
            pg.num(
                &format!("{base}.amplitude.max"),
                c.max_amplitude.map(|e| e.value),
            );
            pg.case(&format!("{base}.amplitude.case"), c.max_amplitude);
            pg.num(&format!("{base}.df_gm.min"), c.min_df_gm.map(|e| e.value));
            pg.case(&format!("{base}.df_gm.case"), c.min_df_gm);
            pg.count(&format!("{base}.df_gm.inf"), c.df_gm_inf);
            pg.o.push_str("</tr>\n");
        }
        pg.o.push_str("</table>\n");
    }

    // Worst cases.
    pg.h2("worst", "Worst cases");
    let keys = loop_keys();
    let at = |li: usize| {
        keys.get(li).map_or("?".to_owned(), |(c, l)| {
            format!("{} {}", c.name(), l.name())
        })
    };
    for (name, label, list) in [
        (
            "pm",
            "smallest phase margin over all loops and configurations",
            &a.worst_pm,
        ),
        (
            "gm",
            "smallest finite upper gain margin over all loops and configurations",
            &a.worst_gm,
        ),
    ] {
        let _ = writeln!(pg.o, "<h3>By {}</h3>", esc(label));
        pg.o.push_str(r#"<div class="wide"><table>"#);
        let mut head: Vec<&str> = vec![
            "rank",
            "case_id",
            "worst PM (deg)",
            "at",
            "worst GM↑ (dB)",
            "at",
            "unstable",
            "limit cycles",
        ];
        head.extend(a.params.iter().map(|p| p.path.as_str()));
        pg.th_row(&head);
        for (rank, (_, k, w)) in list.items.iter().enumerate() {
            let w: &CaseWorst = w;
            pg.o.push_str("<tr>");
            let _ = write!(pg.o, r#"<td class="n">{}</td>"#, rank + 1);
            let _ = write!(
                pg.o,
                r#"<td class="n" data-k="worst.{name}.{rank}.case" data-v="{k}">{k}</td>"#
            );
            pg.num(&format!("worst.{name}.{rank}.pm"), w.pm.map(|p| p.0));
            pg.td(&w.pm.map_or("–".into(), |p| at(p.1)));
            pg.num(&format!("worst.{name}.{rank}.gm"), w.gm.map(|p| p.0));
            pg.td(&w.gm.map_or("–".into(), |p| at(p.1)));
            let u: Vec<&str> = CONFIGS
                .iter()
                .filter(|&&c| w.unstable[config_index(c)])
                .map(|c| c.name())
                .collect();
            pg.td(&if u.is_empty() {
                "–".to_owned()
            } else {
                u.join(", ")
            });
            let _ = write!(pg.o, r#"<td class="n">{}</td>"#, w.cycles);
            for (j, x) in w.params.iter().enumerate() {
                pg.num(&format!("worst.{name}.{rank}.p{j}"), Some(*x));
            }
            pg.o.push_str("</tr>\n");
        }
        pg.o.push_str("</table></div>\n");
    }
    let _ = writeln!(
        pg.o,
        r#"<p>Analysed cases with no phase margin in any loop: <span data-k="cases.no_pm" data-v="{0}">{0}</span>; with every upper gain margin +∞: <span data-k="cases.inf_gm" data-v="{1}">{1}</span> (not ranked above).</p>"#,
        a.no_pm_cases, a.inf_gm_cases
    );

    // Parameters.
    pg.h2("params", "Swept parameters");
    pg.o.push_str("<table>");
    pg.th_row(&[
        "parameter",
        "nominal",
        "min",
        "max",
        "r with worst PM",
        "r with worst GM↑",
    ]);
    for (j, p) in a.params.iter().enumerate() {
        pg.o.push_str("<tr>");
        let _ = write!(pg.o, "<td><code>{}</code></td>", esc(&p.path));
        pg.num(&format!("param.{j}.nominal"), Some(p.nominal));
        pg.num(
            &format!("param.{j}.min"),
            p.min.is_finite().then_some(p.min),
        );
        pg.num(
            &format!("param.{j}.max"),
            p.max.is_finite().then_some(p.max),
        );
        let r = |c: &stats::Corr| c.r().map_or("–".to_owned(), |r| format!("{r:+.3}"));
        pg.td(&r(&p.corr_pm));
        pg.td(&r(&p.corr_gm));
        pg.o.push_str("</tr>\n");
    }
    pg.o.push_str("</table>\n");
    pg.p("r: Pearson correlation over the analysed cases between the parameter and the case's worst margin (smallest over every loop and configuration).");

    // Histograms.
    pg.h2("histograms", "Margin histograms");
    pg.p("One histogram per loop and configuration; bins cover the range the values occupy (widths 1-2-5 × the fine bin). Orange bars at the right: values outside the fixed range, +∞, −∞ and null, counted apart from the finite values.");
    for (mi, def) in MARGIN_METRICS.iter().enumerate() {
        if a.loops
            .iter()
            .all(|l| l.metrics[mi].finite + l.metrics[mi].pos_inf + l.metrics[mi].neg_inf == 0)
        {
            let _ = writeln!(
                pg.o,
                "<h3>{} ({})</h3><p>No values in any loop (all null).</p>",
                esc(def.label),
                esc(def.column)
            );
            continue;
        }
        let _ = writeln!(
            pg.o,
            "<h3>{} (<code>{}</code>, {})</h3>",
            esc(def.label),
            esc(def.column),
            esc(def.unit)
        );
        for c in CONFIGS {
            pg.o.push_str(r#"<div class="grid">"#);
            for l in a.loops.iter().filter(|l| l.config == c) {
                let t = format!("{} · {}", l.lp.name(), c.name());
                pg.o.push_str("<figure>");
                pg.svg(&charts::histogram_svg(&t, def, &l.metrics[mi]));
                pg.o.push_str("</figure>");
            }
            pg.o.push_str("</div>\n");
        }
    }

    // Heatmaps.
    pg.h2("heatmaps", "Worst margins over pairs of parameters");
    let h = &a.heatmaps;
    if h.pairs.is_empty() {
        pg.p("Fewer than two swept parameters: no pairs to map.");
    } else {
        let _ = writeln!(
            pg.o,
            "<p>{}×{} cells over each parameter's range in the data; a cell's colour is the worst case in it. Shown: the {} pairs (of {} mapped{}) whose cells explain most of the variance of the metric (the correlation ratio η², adjusted for the number of occupied cells).</p>",
            HEATMAP_BINS,
            HEATMAP_BINS,
            HEATMAP_PAIRS_SHOWN.min(h.pairs.len()),
            h.pairs.len(),
            if h.params_used < a.params.len() {
                format!("; only the first {} of {} parameters are paired", h.params_used, a.params.len())
            } else {
                String::new()
            }
        );
        for (metric, label, unit, grids) in [
            ("pm", "worst phase margin", "deg", &h.pm),
            ("gm", "worst upper gain margin", "dB", &h.gm),
        ] {
            let mut order: Vec<(f64, usize)> = grids
                .iter()
                .enumerate()
                .filter(|(_, g)| g.cells.iter().any(|c| c.count > 0))
                .map(|(p, g)| (g.eta_squared_adjusted(), p))
                .collect();
            order.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
            let _ = writeln!(pg.o, "<h3>{} ({})</h3>", esc(label), unit);
            if order.is_empty() {
                pg.p("No analysed case has a finite value.");
                continue;
            }
            pg.o.push_str(r#"<div class="grid">"#);
            for &(eta, p) in order.iter().take(HEATMAP_PAIRS_SHOWN) {
                let (i, j) = h.pairs[p];
                let (pi, pj) = (&a.params[i], &a.params[j]);
                let t = format!("{label}: adj. η² = {eta:.2}");
                let _ = write!(pg.o, r#"<figure data-heatmap="{metric}.{i}.{j}">"#);
                pg.svg(&charts::heatmap_svg(
                    &t,
                    &pi.path,
                    &pj.path,
                    (pi.min, pi.max),
                    (pj.min, pj.max),
                    HEATMAP_BINS,
                    &grids[p],
                    &h.failed[p],
                    unit,
                ));
                pg.o.push_str("</figure>");
            }
            pg.o.push_str("</div>\n");
        }
    }

    // Eigenvalues.
    pg.h2("eigen", "Closed-loop eigenvalues");
    pg.o.push_str("<table>");
    pg.th_row(&[
        "configuration",
        "rows",
        "neutral (not drawn)",
        "outside the map",
        "rightmost Re λ (1/s)",
        "case",
    ]);
    for e in &a.eigen {
        let n = e.config.name();
        pg.o.push_str("<tr>");
        pg.td(n);
        pg.count(&format!("eig.{n}.rows"), e.rows);
        pg.count(&format!("eig.{n}.neutral"), e.neutral);
        pg.count(&format!("eig.{n}.outside"), e.grid.outside);
        pg.num(&format!("eig.{n}.max_re"), e.max_re.map(|x| x.value));
        pg.case(&format!("eig.{n}.max_re.case"), e.max_re);
        pg.o.push_str("</tr>\n");
    }
    pg.o.push_str("</table>\n");
    for e in &a.eigen {
        let pts: Vec<(f64, f64)> = r
            .nominal_eigen
            .iter()
            .find(|(c, _)| *c == e.config)
            .map(|(_, v)| v.iter().copied().filter(|p| p.1 >= 0.0).collect())
            .unwrap_or_default();
        let t = format!(
            "{}: {} eigenvalues of {} cases (Im ≥ 0)",
            e.config.name(),
            e.rows - e.neutral,
            a.ok
        );
        pg.o.push_str("<figure>");
        pg.svg(&charts::density_svg(&t, &e.grid, &pts));
        pg.o.push_str("</figure>\n");
    }

    // Nichols.
    pg.h2("nichols", "Nichols charts: nominal and worst cases");
    for n in &r.notes {
        pg.p(n);
    }
    if r.charts.is_empty() && r.notes.is_empty() {
        pg.p("No loop responses could be recomputed (see the warnings at the top).");
    }
    pg.o.push_str(r#"<div class="grid">"#);
    for ch in &r.charts {
        let Some(first) = ch.curves.first() else {
            continue;
        };
        let title = format!(
            "{} · {} (blue: {})",
            ch.lp.name(),
            ch.config.name(),
            first.label
        );
        let extra: Vec<(&str, Vec<(f64, f64)>)> = ch
            .locus
            .iter()
            .map(|(l, pts)| (l.as_str(), pts.clone()))
            .collect();
        let others: Vec<PlotCurve> = ch.curves[1..]
            .iter()
            .map(|c| PlotCurve {
                label: &c.label,
                freq_rad_s: &c.freq_rad_s,
                response: &c.response,
            })
            .collect();
        let d = LoopPlotData {
            title: &title,
            freq_rad_s: &first.freq_rad_s,
            response: &first.response,
            markers: &first.markers,
            extra: &extra,
        };
        let _ = write!(
            pg.o,
            r#"<figure data-nichols="{}.{}">"#,
            ch.config.name(),
            ch.lp.name()
        );
        pg.svg(&nichols_overlay_svg(&d, &others));
        if let Some(note) = &ch.note {
            let _ = write!(pg.o, "<figcaption>{}</figcaption>", esc(note));
        }
        pg.o.push_str("</figure>\n");
    }
    pg.o.push_str("</div>\n");

    // Method.
    pg.h2("method", "How this page is made");
    pg.o.push_str("<ul>");
    for s in [
        "Read with the dataset reader: every part is checked against its manifest (length, SHA-256, rows, columns) before use; only listed parts count.",
        "Histograms: fine fixed bins (phase margin 0.02° over ±180°; gain margins 0.02 dB over 0…200 dB and −200…0 dB; flex gain margin 0.05 dB over −100…200 dB; delay margin 0.002 decade over 0.1 ms…1000 s), merged for display over the occupied range. Minima in the tables are exact, not binned.",
        "Heatmaps: per case, the worst phase margin (smallest pm_deg over every loop and configuration) and the worst upper gain margin (smallest finite gm_high_db). Failed cases are crossed, not coloured.",
        "Eigenvalue maps: all stored eigenvalues (Im ≥ 0) except neutral ones, binned over asinh(Re/0.01) and asinh(Im/0.01) within Re ∈ [−10⁴, 10²], Im ∈ [0, 10⁴] 1/s; the count outside is in the table.",
        "Nichols charts: the dataset stores no responses, so the nominal case and each loop's worst-PM and worst-GM cases are re-analysed from the spec and vehicle in the manifest with the sweep's analysis options; the −1/N(a) locus of the RCS loops is the nominal jet logic's describing function at the nominal crossover frequency.",
    ] {
        let _ = write!(pg.o, "<li>{}</li>", esc(s));
    }
    pg.o.push_str("</ul>\n</body>\n</html>\n");
    pg.o
}

/// Heatmaps shown per metric.
pub const HEATMAP_PAIRS_SHOWN: usize = 6;
