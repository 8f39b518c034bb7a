//! `disperse df`: analytic describing functions, python-control's on the same functions, and
//! the classic relay limit cycle, through the command line.

mod common;
use common::*;
use serde_json::{json, Value};
use std::f64::consts::PI;

fn df_json(args: &[&str]) -> Value {
    let mut a = vec!["df", "--json"];
    a.extend_from_slice(args);
    let out = disperse(&a);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn values(v: &Value) -> Vec<(f64, f64, f64)> {
    v["df"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (
                r["a"].as_f64().unwrap(),
                r["n_re"].as_f64().unwrap(),
                r["n_im"].as_f64().unwrap(),
            )
        })
        .collect()
}

/// Closed forms, 1e-6 relative (the quadrature is error-controlled to ~1e-12).
#[test]
fn analytic_describing_functions() {
    let rel = |x: f64, y: f64| (x - y).abs() / y.abs().max(1e-300);
    for (a, n, _) in values(&df_json(&[
        "--nonlinearity",
        "relay:M=2",
        "--amplitudes",
        "0.1:10:9",
    ])) {
        assert!(rel(n, 8.0 / (PI * a)) < 1e-6, "relay a={a}");
    }
    for (a, n, _) in values(&df_json(&[
        "--nonlinearity",
        "deadzone-relay:M=1,d=0.5",
        "--amplitudes",
        "0.6:20:9",
    ])) {
        let e = 4.0 / (PI * a) * (1.0 - (0.5 / a).powi(2)).sqrt();
        assert!(rel(n, e) < 1e-6, "dead-zone relay a={a}: {n} vs {e}");
    }
    for (a, re, im) in values(&df_json(&[
        "--nonlinearity",
        "hysteresis-relay:M=1,h=0.2",
        "--amplitudes",
        "0.3:20:9",
    ])) {
        let e_re = 4.0 / (PI * a) * (1.0 - (0.2 / a).powi(2)).sqrt();
        let e_im = -4.0 / (PI * a) * (0.2 / a);
        assert!(
            rel(re, e_re) < 1e-6 && rel(im, e_im) < 1e-6,
            "hysteresis a={a}: {re} {im}"
        );
    }
    for (a, n, _) in values(&df_json(&[
        "--nonlinearity",
        "saturation:k=2,limit=1",
        "--amplitudes",
        "0.6:20:9",
    ])) {
        let r = 0.5 / a; // input level where saturation starts, over a
        let e = if r >= 1.0 {
            2.0
        } else {
            2.0 * 2.0 / PI * (r.asin() + r * (1.0 - r * r).sqrt())
        };
        assert!(rel(n, e) < 1e-6, "saturation a={a}: {n} vs {e}");
    }
    // Uniform mid-tread quantiser with 3 levels: sum of dead-zone relays at (k − ½)q.
    for (a, n, _) in values(&df_json(&[
        "--nonlinearity",
        "quantizer:q=0.5,levels=3",
        "--amplitudes",
        "0.3:10:9",
    ])) {
        let e: f64 = (1..=3)
            .map(|k| (k as f64 - 0.5) * 0.5)
            .filter(|&t| a > t)
            .map(|t| 4.0 * 0.5 / (PI * a) * (1.0 - (t / a).powi(2)).sqrt())
            .sum();
        assert!(rel(n, e) < 1e-6, "quantiser a={a}: {n} vs {e}");
    }
}

/// python-control's describing_function on the same functions. Its numerical path samples a
/// fixed grid (2000 points here), so discontinuous functions agree to ~1e-3; saturation and
/// the hysteresis relay use its analytic forms and agree to 1e-6.
#[test]
fn python_control_describing_functions_agree() {
    let amps: Vec<f64> = vec![0.7, 1.0, 2.0, 5.0];
    let spec = [
        (
            "saturation:k=2,limit=1",
            json!({"kind": "saturation", "k": 2.0, "limit": 1.0}),
            1e-6,
        ),
        ("relay:M=1.5", json!({"kind": "relay", "M": 1.5}), 2e-3),
        (
            "deadzone-relay:M=1,d=0.5",
            json!({"kind": "deadzone-relay", "M": 1.0, "d": 0.5}),
            2e-3,
        ),
        (
            "hysteresis-relay:M=1,h=0.2",
            json!({"kind": "hysteresis-relay", "M": 1.0, "h": 0.2}),
            1e-6,
        ),
    ];
    let cases: Vec<Value> = spec
        .iter()
        .map(|(_, c, _)| {
            let mut c = c.clone();
            c["a"] = json!(amps);
            c
        })
        .collect();
    let pc = run_oracle("describing.py", &json!({"cases": cases}));
    for (i, (nl, _, tol)) in spec.iter().enumerate() {
        for (k, &a) in amps.iter().enumerate() {
            let a_s = format!("{a}:{a}:1");
            let v = values(&df_json(&["--nonlinearity", nl, "--amplitudes", &a_s]))[0];
            let (re, im) = (
                pc["results"][i][k][0].as_f64().unwrap(),
                pc["results"][i][k][1].as_f64().unwrap(),
            );
            let err = ((v.1 - re).powi(2) + (v.2 - im).powi(2)).sqrt() / (re * re + im * im).sqrt();
            assert!(
                err < *tol,
                "{nl} at a={a}: ours ({}, {}) python-control ({re}, {im}), rel {err:e}",
                v.1,
                v.2
            );
        }
    }
}

/// Relay with K/(s(s+1)(s+10)): the cycle sits where the Nyquist plot crosses the negative
/// real axis, ω = √10, a = 4M|G(j√10)|/π, and is stable. A plant with no crossing reports none
/// with a positive gain margin.
#[test]
fn relay_limit_cycle_and_none() {
    let v = df_json(&[
        "--nonlinearity",
        "relay:M=1",
        "--amplitudes",
        "0.01:10:20",
        "--plant",
        "10/(s*(s+1)*(s+10))",
    ]);
    let cycles = v["limit_cycles"]["cycles"].as_array().unwrap();
    assert_eq!(cycles.len(), 1, "{v}");
    let w = 10f64.sqrt();
    let g = 10.0 / (w * (1.0 + w * w).sqrt() * (100.0 + w * w).sqrt());
    let a = 4.0 * g / PI;
    assert!((cycles[0]["freq_rad_s"].as_f64().unwrap() - w).abs() < 1e-6 * w);
    assert!((cycles[0]["amplitude"].as_f64().unwrap() - a).abs() < 1e-6 * a);
    assert_eq!(cycles[0]["stable_cycle"], true);
    // Dead-zone relay with a small gain: −1/N stays left of −πδ/(2M); no cycle, margin =
    // 20log10((πδ/2M) / |G(j√10)|) for K = 10: G = 10/110 at ω = √10.
    let v = df_json(&[
        "--nonlinearity",
        "deadzone-relay:M=1,d=0.5",
        "--amplitudes",
        "0.51:50:40",
        "--plant",
        "10/(s*(s+1)*(s+10))",
    ]);
    assert_eq!(v["limit_cycles"]["predicted"], false, "{v}");
    let expect = 20.0 * ((PI * 0.5 / 2.0) / (10.0 / 110.0)).log10();
    let got = v["limit_cycles"]["df_gain_margin_db"].as_f64().unwrap();
    assert!((got - expect).abs() < 1e-4, "{got} vs {expect}");
}

#[test]
fn bad_nonlinearity_and_plant_exit_2() {
    for args in [
        vec!["df", "--nonlinearity", "realy:M=1"],
        vec!["df", "--nonlinearity", "relay"],
        vec!["df", "--nonlinearity", "relay:M=x"],
        vec!["df", "--nonlinearity", "relay:M=1,Q=2"],
        vec!["df", "--nonlinearity", "relay:M=1", "--plant", "1/(s+"],
        vec!["df", "--nonlinearity", "relay:M=1", "--amplitudes", "1:2"],
        vec!["df", "--nonlinearity", "rcs:sideways"],
    ] {
        let out = disperse(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.starts_with("disperse: error: --"), "{args:?}: {err}");
        assert!(!err.contains("panicked"));
    }
}
