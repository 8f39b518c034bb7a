//! `disperse report DIR --out report.html`: the dataset summarised by `disperse-reports`, plus
//! the loop responses of the nominal and the worst cases, recomputed here from the sweep in
//! the manifest (the dataset stores margins, not responses).

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use disperse_engine::analysis::CaseAnalysis;
use disperse_engine::control::{design, Design};
use disperse_reports::dataset::Dataset;
use disperse_reports::plots::Marker;
use disperse_reports::report::{self, Aggregate, Curve, NicholsChart, Recomputed};
use disperse_sweeps::runner::Sweep;

#[derive(clap::Args)]
pub struct ReportArgs {
    /// A results directory written by `disperse sweep` (all its shards, or some of them).
    pub dir: PathBuf,
    /// The HTML file to write (one self-contained page).
    #[arg(long, default_value = "report.html")]
    pub out: PathBuf,
    /// Threads reading the dataset and re-analysing cases (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Skip re-analysing the nominal and worst cases (no Nichols charts, no nominal
    /// eigenvalues on the eigenvalue maps).
    #[arg(long)]
    pub no_nichols: bool,
}

/// A results directory that cannot be read: exit code 2, with the path.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadDataset(pub disperse_reports::dataset::DatasetError);

/// Points kept per recomputed response on the page (uniform in index: the analysis grid is
/// already dense at the lightly damped poles, so their peaks keep their share of points).
const MAX_CURVE_POINTS: usize = 1200;

pub fn report(args: &ReportArgs) -> Result<()> {
    let t0 = Instant::now();
    let ds = Dataset::open(&args.dir).map_err(BadDataset)?;
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let agg = report::aggregate(&ds, threads).map_err(BadDataset)?;
    let read_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let rec = if args.no_nichols {
        Recomputed {
            notes: vec!["Loop responses not recomputed (--no-nichols).".into()],
            ..Default::default()
        }
    } else {
        recompute(&ds, &agg, threads)
    };
    let recompute_s = t1.elapsed().as_secs_f64();
    let html = report::render_html(&agg, &rec);
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    disperse_reports::results::write_atomic(&args.out, html.as_bytes())
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    eprintln!(
        "wrote {} ({:.1} kB): {} cases ({} failed), dataset read in {read_s:.2} s, {} charts recomputed in {recompute_s:.2} s",
        args.out.display(),
        html.len() as f64 / 1e3,
        agg.rows,
        agg.failed,
        rec.charts.len(),
    );
    for w in &rec.warnings {
        eprintln!("disperse: warning: {w}");
    }
    for g in &agg.gaps {
        eprintln!("disperse: incomplete: {g}");
    }
    Ok(())
}

/// Keeps at most `max` points, uniformly in index, the last one included.
fn thin<T: Copy>(v: &[T], max: usize) -> Vec<T> {
    if v.len() <= max {
        return v.to_vec();
    }
    let step = v.len().div_ceil(max);
    let mut out: Vec<T> = v.iter().step_by(step).copied().collect();
    if (v.len() - 1) % step != 0 {
        out.push(v[v.len() - 1]);
    }
    out
}

fn analyse(sweep: &Sweep, design: &Design, k: Option<u64>) -> Result<CaseAnalysis, String> {
    let v = match k {
        Some(k) => sweep.plan.vehicle(k),
        None => sweep.plan.base_vehicle().clone(),
    };
    let mut opts = sweep.analysis_options(&v);
    opts.keep_responses = true;
    sweep.analyse(&v, design, &opts, None)
}

type Response<'a> = (
    &'a disperse_engine::analysis::LoopResult,
    &'a (Vec<f64>, Vec<faer::c64>),
);

/// The kept response of one loop of an analysis.
fn response<'a>(a: &'a CaseAnalysis, l: &report::aggregate::LoopAgg) -> Option<Response<'a>> {
    a.loops
        .iter()
        .find(|r| r.config == l.config && r.lp == l.lp)
        .and_then(|r| r.response.as_ref().map(|resp| (r, resp)))
}

fn close(a: f64, b: f64) -> bool {
    a == b || (a - b).abs() <= 1e-6 * a.abs().max(b.abs()).max(1.0)
}

/// The nominal case and every loop's worst-PM and worst-GM cases, re-analysed from the
/// manifest's spec; what cannot be done becomes a warning on the page.
fn recompute(ds: &Dataset, agg: &Aggregate, threads: usize) -> Recomputed {
    let mut rec = Recomputed::default();
    let m = &ds.manifests[0].1;
    let sweep = match Sweep::load(&m.spec.file, &m.spec.text) {
        Ok(s) => s,
        Err(e) => {
            rec.warnings.push(format!(
                "Nichols charts not drawn: the sweep cannot be rebuilt from the manifest's spec ({}): {e}",
                m.spec.file
            ));
            return rec;
        }
    };
    if sweep.vehicle_sha256 != m.vehicle.sha256 {
        rec.warnings.push(format!(
            "Nichols charts not drawn: the vehicle file {} is not the one the sweep used (SHA-256 {} , manifest {})",
            m.vehicle.source, sweep.vehicle_sha256, m.vehicle.sha256
        ));
        return rec;
    }
    if sweep.param_names() != ds.params {
        rec.warnings.push(
            "Nichols charts not drawn: the manifest's spec does not name the dataset's parameters"
                .into(),
        );
        return rec;
    }
    if m.engine_version != env!("CARGO_PKG_VERSION") {
        rec.warnings.push(format!(
            "The results were computed by disperse {}; the Nichols charts by {}.",
            m.engine_version,
            env!("CARGO_PKG_VERSION")
        ));
    }
    let t0 = Instant::now();
    let nominal = sweep.plan.base_vehicle();
    let design = match design(nominal) {
        Ok(d) => d,
        Err(e) => {
            rec.warnings.push(format!(
                "Nichols charts not drawn: controller design at the nominal point failed: {e}"
            ));
            return rec;
        }
    };
    // Cases to re-analyse: per loop, the worst phase margin and the worst upper gain margin.
    let mut cases = BTreeSet::new();
    for l in &agg.loops {
        for w in [l.metrics[0].min, l.metrics[1].min].into_iter().flatten() {
            if w.case_id < sweep.plan.cases() {
                cases.insert(w.case_id);
            }
        }
    }
    let mut jobs: Vec<Option<u64>> = vec![None];
    jobs.extend(cases.iter().map(|&k| Some(k)));
    let results: Vec<(Option<u64>, Result<CaseAnalysis, String>)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads.min(jobs.len()))
            .map(|t| {
                let (jobs, sweep, design) = (&jobs, &sweep, &design);
                s.spawn(move || {
                    jobs.iter()
                        .skip(t)
                        .step_by(threads)
                        .map(|&k| (k, analyse(sweep, design, k)))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("an analysis thread panicked"))
            .collect()
    });
    let mut nominal_a = None;
    let mut by_case = std::collections::BTreeMap::new();
    for (k, r) in results {
        match (k, r) {
            (None, Ok(a)) => nominal_a = Some(a),
            (None, Err(e)) => rec.warnings.push(format!(
                "Nichols charts not drawn: the nominal case fails: {e}"
            )),
            (Some(k), Ok(a)) => {
                by_case.insert(k, a);
            }
            (Some(k), Err(e)) => rec
                .warnings
                .push(format!("case {k} could not be re-analysed: {e}")),
        }
    }
    let Some(nom) = nominal_a else {
        return rec;
    };
    let df = match sweep.describing_tables(nominal) {
        Ok(t) => Some(t),
        Err(e) => {
            rec.warnings.push(format!(
                "no −1/N(a) loci: describing functions of the nominal vehicle: {e}"
            ));
            None
        }
    };
    rec.nominal_eigen = nom
        .eigen
        .iter()
        .map(|e| {
            (
                e.config,
                // Drawn on the s-plane map: a z-domain eigenvalue as its s = ln z / T.
                e.eigenvalues
                    .iter()
                    .map(|z| match nom.sample_period_s {
                        Some(t) => disperse_engine::zdomain::s_equivalent(*z, t),
                        None => *z,
                    })
                    .map(|s| (s.re, s.im))
                    .collect(),
            )
        })
        .collect();
    let mut mismatches = 0usize;
    for l in &agg.loops {
        let Some((nr, (w, resp))) = response(&nom, l) else {
            continue;
        };
        let nm = &nr.margins;
        let mut markers = Vec::new();
        if let (Some(pm), Some(wc)) = (nm.pm_deg, nm.pm_freq_rad_s) {
            markers.push(Marker {
                freq_rad_s: wc,
                label: format!("PM {pm:.1}° @ {wc:.3} rad/s"),
            });
        }
        for (gm, wp) in [
            (nm.gm_high_db, nm.gm_high_freq_rad_s),
            (nm.gm_low_db, nm.gm_low_freq_rad_s),
        ] {
            if let (Some(gm), Some(wp)) = (gm, wp) {
                markers.push(Marker {
                    freq_rad_s: wp,
                    label: format!("GM {gm:.1} dB @ {wp:.3} rad/s"),
                });
            }
        }
        let mut curves = vec![Curve {
            label: "nominal".into(),
            freq_rad_s: thin(w, MAX_CURVE_POINTS),
            response: thin(resp, MAX_CURVE_POINTS)
                .iter()
                .map(|z| (z.re, z.im))
                .collect(),
            markers,
        }];
        let mut notes = Vec::new();
        let mut shown = BTreeSet::new();
        for (mi, what, unit) in [(0usize, "worst PM", "°"), (1, "worst GM↑", " dB")] {
            let Some(worst) = l.metrics[mi].min else {
                continue;
            };
            let k = worst.case_id;
            let Some(a) = by_case.get(&k) else {
                continue;
            };
            let Some((r, (w, resp))) = response(a, l) else {
                continue;
            };
            let again = if mi == 0 {
                r.margins.pm_deg
            } else {
                r.margins.gm_high_db
            };
            if !again.is_some_and(|v| close(v, worst.value)) {
                mismatches += 1;
                rec.warnings.push(format!(
                    "case {k}, {} {}: re-analysed {what} {} differs from the stored {}",
                    l.config.name(),
                    l.lp.name(),
                    again.map_or("none".into(), |v| format!("{v}")),
                    worst.value
                ));
            }
            notes.push(format!("{what} {:.2}{unit} at case {k}", worst.value));
            if !shown.insert(k) {
                continue;
            }
            curves.push(Curve {
                label: format!("case {k}: {what} {:.1}{unit}", worst.value),
                freq_rad_s: thin(w, MAX_CURVE_POINTS),
                response: thin(resp, MAX_CURVE_POINTS)
                    .iter()
                    .map(|z| (z.re, z.im))
                    .collect(),
                markers: Vec::new(),
            });
        }
        let mut locus = None;
        if let (Some(df), true) = (&df, l.lp.is_rcs()) {
            if let Some(t) = &df.tables[l.lp.index()] {
                let wl = nm
                    .pm_freq_rad_s
                    .unwrap_or(1.0)
                    .clamp(t.freqs()[0], t.freqs()[t.freqs().len() - 1]);
                let pts: Vec<(f64, f64)> = t
                    .amplitudes()
                    .iter()
                    .map(|&amp| -faer::c64::new(1.0, 0.0) / t.interpolate(amp, wl))
                    .filter(|z| z.re.is_finite() && z.im.is_finite())
                    .map(|z| (z.re, z.im))
                    .collect();
                locus = Some((format!("−1/N(a, {wl:.3} rad/s), jet logic + PWM"), pts));
            }
        }
        rec.charts.push(NicholsChart {
            config: l.config,
            lp: l.lp,
            curves,
            locus,
            note: Some(format!(
                "Nominal: PM {}, GM↑ {}. Dataset: {} (re-analysed).",
                nm.pm_deg.map_or("none".into(), |v| format!("{v:.2}°")),
                nm.gm_high_db.map_or("none".into(), |v| if v.is_infinite() {
                    "+∞".into()
                } else {
                    format!("{v:.2} dB")
                }),
                if notes.is_empty() {
                    "no finite worst margins".to_owned()
                } else {
                    notes.join("; ")
                }
            )),
        });
    }
    rec.notes.push(format!(
        "Re-analysed from the manifest's spec ({} model): the nominal case and {} worst cases, in {:.2} s{}.",
        sweep.spec.analysis.model.name(),
        by_case.len(),
        t0.elapsed().as_secs_f64(),
        if mismatches == 0 {
            "; every re-analysed worst margin equals the stored one"
        } else {
            "; some re-analysed margins differ from the stored ones (see the warnings)"
        }
    ));
    rec
}
