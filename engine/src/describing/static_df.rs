//! First-harmonic (describing-function) gain of a static nonlinearity by
//! numerical Fourier integration split at the switching instants.

use super::nonlinearity::StaticNonlinearity;
use super::quadrature::integrate;
use super::{invalid, DescribingError};
use faer::c64;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// Mean and fundamental of a nonlinearity's response to `b + a·sin θ`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BiasedDescribingFunction {
    /// Mean (DC) value of the output.
    pub dc: f64,
    /// Describing function `(b₁ + j·a₁)/a` of the fundamental.
    pub gain: c64,
}

/// Tolerances of the Fourier integration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadratureOptions {
    /// Absolute tolerance relative to the output scale: each Fourier integral
    /// is computed to `rel_tol · max|f| · 2π`, so `N` is accurate to about
    /// `rel_tol` relative to `max|f|/a`.
    pub rel_tol: f64,
    /// Panel budget per smooth piece.
    pub max_panels: usize,
}

impl Default for QuadratureOptions {
    fn default() -> Self {
        Self {
            rel_tol: 1e-12,
            max_panels: 4000,
        }
    }
}

/// Describing function `N(a)` of `nl` at amplitude `a` with the default
/// tolerance (1e-12 relative to the output scale). For an odd memoryless
/// characteristic it is real; a relay with hysteresis gives a complex value.
///
/// This is the convenience form for analysis loops: an invalid amplitude
/// (`a ≤ 0`, NaN, ∞) or a failing integration yields NaN, which propagates
/// like any other float domain error. Use [`try_describing_function`] to get
/// the reason instead.
pub fn describing_function<N: StaticNonlinearity + ?Sized>(nl: &N, a: f64) -> c64 {
    match try_describing_function(nl, a, &QuadratureOptions::default()) {
        Ok(n) => n,
        Err(_) => c64::new(f64::NAN, f64::NAN),
    }
}

/// Describing function `N(a)` of `nl`, reporting why it cannot be computed.
pub fn try_describing_function<N: StaticNonlinearity + ?Sized>(
    nl: &N,
    a: f64,
    options: &QuadratureOptions,
) -> Result<c64, DescribingError> {
    biased_describing_function(nl, 0.0, a, options).map(|r| r.gain)
}

/// Mean and describing function of `nl` driven by `bias + a·sin θ` (the
/// dual-input describing function of an asymmetric operating point).
///
/// The period `[0, 2π]` is split at the quarter points and at every `θ`
/// where `bias + a·sin θ` equals one of `nl.switching_points`; each smooth
/// piece is integrated by adaptive Gauss–Kronrod to
/// `rel_tol · max|f| · (piece length)`, so the sum meets `rel_tol·max|f|·2π`.
pub fn biased_describing_function<N: StaticNonlinearity + ?Sized>(
    nl: &N,
    bias: f64,
    a: f64,
    options: &QuadratureOptions,
) -> Result<BiasedDescribingFunction, DescribingError> {
    if !(a.is_finite() && a > 0.0) {
        return Err(DescribingError::InvalidAmplitude(a));
    }
    if !bias.is_finite() {
        return Err(invalid("bias", format!("must be finite, got {bias}")));
    }
    if !(options.rel_tol.is_finite() && options.rel_tol > 0.0) {
        return Err(invalid(
            "rel_tol",
            format!("must be positive, got {}", options.rel_tol),
        ));
    }
    if let Some(r) = nl.memory_describing_function(bias, a) {
        return Ok(r);
    }

    let levels: Vec<f64> = {
        let mut l: Vec<f64> = nl
            .switching_points(bias.abs() + a)
            .into_iter()
            .filter(|s| s.is_finite() && (s - bias).abs() < a)
            .collect();
        l.sort_by(f64::total_cmp);
        l.dedup();
        l
    };

    // Break angles: quarter points plus both crossings of each level.
    let mut breaks = vec![0.0, FRAC_PI_2, PI, 1.5 * PI, TAU];
    for &s in &levels {
        let t = ((s - bias) / a).asin();
        breaks.push(if t < 0.0 { t + TAU } else { t });
        breaks.push(PI - t);
    }
    breaks.sort_by(f64::total_cmp);
    breaks.dedup_by(|x, y| (*x - *y).abs() <= 1e-15);

    // Output scale: the characteristic is smooth between levels, so its
    // magnitude over the swept range is bounded by its values at the range
    // ends and just inside each level.
    let mut scale: f64 = 0.0;
    let mut probe = |x: f64| scale = scale.max(nl.eval(x).abs());
    probe(bias - a);
    probe(bias + a);
    let mut edges = Vec::with_capacity(levels.len() + 2);
    edges.push(bias - a);
    edges.extend_from_slice(&levels);
    edges.push(bias + a);
    for w in edges.windows(2) {
        probe(0.5 * (w[0] + w[1]));
        probe(w[0] + 1e-9 * (w[1] - w[0]));
        probe(w[1] - 1e-9 * (w[1] - w[0]));
    }
    if !scale.is_finite() {
        return Err(DescribingError::NonFinite("evaluating the nonlinearity"));
    }
    let scale = scale.max(f64::MIN_POSITIVE);

    let mut non_finite = false;
    let mut integrand = |theta: f64| {
        let (s, c) = theta.sin_cos();
        let y = nl.eval(bias + a * s);
        if !y.is_finite() {
            non_finite = true;
        }
        [y * s, y * c, y]
    };
    let mut sums = [0.0; 3];
    let mut error = 0.0;
    let mut converged = true;
    for w in breaks.windows(2) {
        let q = integrate(
            &mut integrand,
            w[0],
            w[1],
            options.rel_tol * scale * (w[1] - w[0]),
            options.max_panels,
        );
        for (s, v) in sums.iter_mut().zip(q.value) {
            *s += v;
        }
        error += q.error;
        converged &= q.converged;
    }
    if non_finite {
        return Err(DescribingError::NonFinite("evaluating the nonlinearity"));
    }
    if !converged {
        return Err(DescribingError::QuadratureNotConverged {
            error,
            tolerance: options.rel_tol * scale * TAU,
        });
    }
    Ok(BiasedDescribingFunction {
        dc: sums[2] / TAU,
        gain: c64::new(sums[0], sums[1]) / (PI * a),
    })
}

#[cfg(test)]
mod tests {
    use super::super::nonlinearity::*;
    use super::*;

    fn rel_err(got: c64, want: c64) -> f64 {
        (got - want).norm() / want.norm().max(f64::MIN_POSITIVE)
    }

    fn dead_zone_df(m: f64, d: f64, a: f64) -> f64 {
        if a <= d {
            0.0
        } else {
            4.0 * m / (PI * a) * (1.0 - (d / a).powi(2)).sqrt()
        }
    }

    const AMPLITUDES: [f64; 9] = [0.013, 0.07, 0.2, 0.35, 0.5, 0.99, 1.7, 12.0, 400.0];

    #[test]
    fn ideal_relay_matches_4m_over_pi_a() {
        let relay = Relay::new(2.5).unwrap();
        for a in AMPLITUDES {
            let want = c64::new(4.0 * 2.5 / (PI * a), 0.0);
            let got = describing_function(&relay, a);
            assert!(rel_err(got, want) < 1e-10, "a={a}: {got} vs {want}");
            assert!(got.im.abs() < 1e-12 * got.re);
        }
    }

    #[test]
    fn dead_zone_relay_matches_analytic_and_vanishes_inside_dead_zone() {
        let nl = DeadZoneRelay::new(1.3, 0.3).unwrap();
        for a in AMPLITUDES {
            let want = dead_zone_df(1.3, 0.3, a);
            let got = describing_function(&nl, a);
            if want == 0.0 {
                assert_eq!(got.norm(), 0.0, "a={a}");
            } else {
                assert!(
                    rel_err(got, c64::new(want, 0.0)) < 1e-10,
                    "a={a}: {got} vs {want}"
                );
            }
        }
        // Maximum 2m/(πd) at a = √2·d.
        let peak = describing_function(&nl, 2f64.sqrt() * 0.3).re;
        assert!((peak / nl.max_gain() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn hysteresis_relay_real_and_imaginary_parts() {
        let nl = HysteresisRelay::new(0.8, 0.25).unwrap();
        for a in [0.2500001f64, 0.26, 0.4, 1.0, 7.0] {
            let r = 0.25 / a;
            let want = c64::new((1.0 - r * r).sqrt(), -r) * (4.0 * 0.8 / (PI * a));
            let got = describing_function(&nl, a);
            assert!(rel_err(got, want) < 1e-12, "a={a}: {got} vs {want}");
        }
        assert_eq!(describing_function(&nl, 0.2).norm(), 0.0);
    }

    #[test]
    fn hysteresis_switching_instants_agree_with_simulated_waveform() {
        // Independent check of the closed form: integrate the simulated
        // relay output (with its memory) sample by sample.
        let nl = HysteresisRelay::new(1.0, 0.3).unwrap();
        let (bias, a) = (0.1, 0.7);
        let n = 2_000_000;
        let mut state = -1.0;
        // Settle the memory over one period first.
        for k in 0..n {
            let th = TAU * k as f64 / n as f64;
            state = nl.next_output(bias + a * th.sin(), state);
        }
        let mut phasor = c64::new(0.0, 0.0);
        let mut mean = 0.0;
        for k in 0..n {
            let th = TAU * (k as f64 + 0.5) / n as f64;
            state = nl.next_output(bias + a * th.sin(), state);
            phasor += c64::new(th.sin(), th.cos()) * state;
            mean += state;
        }
        let dth = TAU / n as f64;
        let want_gain = phasor * dth / (PI * a);
        let got = biased_describing_function(&nl, bias, a, &QuadratureOptions::default()).unwrap();
        assert!(
            rel_err(got.gain, want_gain) < 1e-5,
            "{} vs {}",
            got.gain,
            want_gain
        );
        assert!((got.dc - mean / n as f64).abs() < 1e-5);
    }

    #[test]
    fn multi_level_relay_is_sum_of_dead_zone_relays() {
        let thresholds = vec![0.1, 0.45, 0.7];
        let levels = vec![1.0, 0.5, 2.0];
        let nl = MultiLevelRelay::new(thresholds.clone(), levels.clone()).unwrap();
        for a in AMPLITUDES {
            let want: f64 = thresholds
                .iter()
                .zip(&levels)
                .map(|(&d, &m)| dead_zone_df(m, d, a))
                .sum();
            let got = describing_function(&nl, a);
            if want == 0.0 {
                assert_eq!(got.norm(), 0.0);
            } else {
                assert!(rel_err(got, c64::new(want, 0.0)) < 1e-10, "a={a}");
            }
        }
    }

    #[test]
    fn quantizer_is_sum_over_levels_and_saturates() {
        let nl = Quantizer::new(0.1, 4).unwrap();
        for a in AMPLITUDES {
            let want: f64 = (1..=4)
                .map(|k| dead_zone_df(0.1, (k as f64 - 0.5) * 0.1, a))
                .sum();
            let got = describing_function(&nl, a);
            if want == 0.0 {
                assert_eq!(got.norm(), 0.0);
            } else {
                assert!(
                    rel_err(got, c64::new(want, 0.0)) < 1e-10,
                    "a={a}: {got} vs {want}"
                );
            }
        }
        assert!((nl.eval(10.0) - 0.4).abs() < 1e-15);
        assert!((nl.eval(-0.26) + 0.3).abs() < 1e-15);
        assert_eq!(nl.eval(0.049), 0.0);
    }

    #[test]
    fn saturation_matches_analytic_and_is_k_below_limit() {
        let (k, limit) = (2.0, 0.6);
        let nl = Saturation::new(k, limit).unwrap();
        let corner = limit / k;
        for a in AMPLITUDES {
            let want = if a <= corner {
                k
            } else {
                let r = corner / a;
                2.0 * k / PI * (r.asin() + r * (1.0 - r * r).sqrt())
            };
            let got = describing_function(&nl, a);
            assert!(
                rel_err(got, c64::new(want, 0.0)) < 1e-10,
                "a={a}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn biased_saturation_has_dc_and_reduced_gain() {
        // Linear range fully covered: DC = k·b exactly, gain = k.
        let nl = Saturation::new(1.0, 1.0).unwrap();
        let r = biased_describing_function(&nl, 0.3, 0.5, &QuadratureOptions::default()).unwrap();
        assert!((r.dc - 0.3).abs() < 1e-13);
        assert!((r.gain - c64::new(1.0, 0.0)).norm() < 1e-13);
    }

    #[test]
    fn invalid_amplitude_is_reported() {
        let relay = Relay::new(1.0).unwrap();
        assert!(describing_function(&relay, 0.0).re.is_nan());
        assert_eq!(
            try_describing_function(&relay, -1.0, &QuadratureOptions::default()),
            Err(DescribingError::InvalidAmplitude(-1.0))
        );
    }
}
