//! The controller design and the nominal Shuttle analysis against independent references:
//! scipy's CARE on the four Shuttle design steps, the loop-at-a-time identity (Schur
//! complement of L(jω) = the broken-loop state-space), and the source document's statements.

mod common;
use common::{json_mat, mat_json, run_oracle};
use disperse_engine::analysis::{analyze_case, loop_at_a_time, AnalysisOptions, CaseModel};
use disperse_engine::control::{
    controller_ss, design, design_models, open_loop_ss, Config, LoopId, CONFIGS,
};
use disperse_engine::plant::DelayModel;
use disperse_engine::vehicle::{builtin, Vehicle};
use faer::Mat;
use serde_json::json;

fn shuttle() -> Vehicle {
    builtin("shuttle-entry").unwrap().1
}

fn diag(v: &[f64]) -> Mat<f64> {
    Mat::from_fn(v.len(), v.len(), |i, j| if i == j { v[i] } else { 0.0 })
}

/// K of each design step equals R⁻¹BᵀX with scipy's X (refined), to 1e-8 relative.
#[test]
fn shuttle_lqr_gains_match_scipy() {
    let v = shuttle();
    let d = design(&v).unwrap();
    let (pm, lm, _) = design_models(&v).unwrap();
    let c = &v.controller;
    let a_p2 = &pm.a - &pm.b_aero * &d.k_pitch_aero;
    let a_l2 = &lm.a - &lm.b_aero * &d.k_lateral_aero;
    let steps = [
        (&pm.a, &pm.b_aero, &c.pitch_aero, &d.k_pitch_aero),
        (&a_p2, &pm.b_rcs, &c.pitch_rcs, &d.k_pitch_rcs),
        (&lm.a, &lm.b_aero, &c.lateral_aero, &d.k_lateral_aero),
        (&a_l2, &lm.b_rcs, &c.lateral_rcs, &d.k_lateral_rcs),
    ];
    let cases: Vec<_> = steps
        .iter()
        .map(|(a, b, w, _)| {
            json!({"a": mat_json(a.as_ref()), "b": mat_json(b.as_ref()),
                   "q": mat_json(diag(&w.q).as_ref()), "r": mat_json(diag(&w.r).as_ref())})
        })
        .collect();
    let out = run_oracle("care.py", &json!({ "cases": cases }));
    for (i, (_, _, _, k)) in steps.iter().enumerate() {
        let r = &out["results"][i];
        assert!(r.get("error").is_none(), "scipy failed on step {i}: {r}");
        let ks = json_mat(&r["k"]);
        let err = (*k - &ks).norm_l2() / ks.norm_l2();
        assert!(err < 1e-8, "design step {i}: |K - K_scipy|/|K| = {err:e}");
        // The design closed loop is stable.
        assert!(r["poles_re"]
            .as_array()
            .unwrap()
            .iter()
            .all(|x| x.as_f64().unwrap() < 0.0));
    }
}

/// The loop-at-a-time response from the Schur complement of the all-open L(jω) equals the
/// frequency response of the broken-loop state-space with the other loops closed (two
/// independent constructions), to 1e-7 relative: at 0.003 rad/s the closed-loop solve passes
/// near the integrators and the phugoid, cond(jωI − A) ≈ 1e7, so rounding alone reaches 1e-9.
#[test]
fn schur_complement_equals_broken_loop_state_space() {
    let v = shuttle();
    let d = design(&v).unwrap();
    let opts = AnalysisOptions {
        margin_delays: DelayModel::Pade,
        ..AnalysisOptions::default()
    };
    let model = CaseModel::new(&v, &d, &opts).unwrap();
    for cfg in CONFIGS {
        for lp in cfg.loops() {
            let others: Vec<LoopId> = cfg.loops().into_iter().filter(|&l| l != lp).collect();
            let ss = open_loop_ss(&model.plant_pade, &model.controller, &others, lp);
            for &w in &[0.003, 0.05, 0.8, 4.0, 9.25, 30.0] {
                let a = loop_at_a_time(&model.loop_transfer(w), lp, &others);
                let b = ss.freq_response(w)[(0, 0)];
                let rel = (a - b).norm() / b.norm().max(1e-300);
                assert!(
                    rel < 1e-7,
                    "{}/{} at {w}: {a} vs {b} ({rel:e})",
                    cfg.name(),
                    lp.name()
                );
            }
        }
    }
}

fn margins_of(
    a: &disperse_engine::analysis::CaseAnalysis,
    cfg: Config,
    lp: LoopId,
) -> &disperse_engine::margins::LoopMargins {
    &a.loops
        .iter()
        .find(|l| l.config == cfg && l.lp == lp)
        .unwrap()
        .margins
}

/// RCS-only and blended closed loops are stable (aero-only is not: the phugoid, VALIDATION.md).
fn assert_rcs_and_blended_stable(a: &disperse_engine::analysis::CaseAnalysis) {
    for e in a.eigen.iter().filter(|e| e.config != Config::AeroOnly) {
        assert!(
            e.stable,
            "{} unstable: max Re {}",
            e.config.name(),
            e.max_real
        );
    }
}

/// The rebuilt Shuttle against the source's statements (engine/VALIDATION.md explains the
/// differences): rigid pitch aero-only phase margin ≈ 69° (Fig. 12; ±8° here, the pitch
/// weights being a gap), an infinite gain margin on the pitch RCS loop with the aero loop
/// closed (Fig. 14), and the RCS-only and blended configurations stable.
#[test]
fn nominal_rigid_shuttle_against_the_source() {
    let v = shuttle();
    let d = design(&v).unwrap();
    let opts = AnalysisOptions::rigid(&v);
    let a = analyze_case(&v, &d, &opts).unwrap();
    let pm = margins_of(&a, Config::AeroOnly, LoopId::PitchAero)
        .pm_deg
        .unwrap();
    assert!((pm - 69.0).abs() < 8.0, "rigid pitch aero-only PM {pm}");
    let rcs = margins_of(&a, Config::Blended, LoopId::PitchRcs);
    assert!(
        rcs.gm_high_db.is_none() && rcs.gm_low_db.is_none(),
        "pitch RCS gain margin is infinite: {rcs:?}"
    );
    assert_rcs_and_blended_stable(&a);
}

/// Full model (50 modes, actuators, sensors, delays, flex filters): RCS-only and blended
/// stable, every flex mode gain-stabilised by at least the 6 dB the source designs for, and
/// a positive phase margin on every loop that has a gain crossover below the flex band.
#[test]
fn nominal_flex_shuttle_is_gain_stabilised() {
    let v = shuttle();
    let d = design(&v).unwrap();
    let a = analyze_case(&v, &d, &AnalysisOptions::default()).unwrap();
    assert_rcs_and_blended_stable(&a);
    for l in &a.loops {
        let m = &l.margins;
        let f = m.flex_gm_db.unwrap();
        assert!(
            f >= 6.0,
            "{}/{}: flex gain margin {f} dB",
            l.config.name(),
            l.lp.name()
        );
    }
    let pm = margins_of(&a, Config::AeroOnly, LoopId::PitchAero)
        .pm_deg
        .unwrap();
    assert!(pm > 20.0, "flex pitch aero-only PM {pm}");
    // The controller with filters has 12 filter states and 4 integrators.
    assert_eq!(controller_ss(&d, true).nx(), 16);
}
