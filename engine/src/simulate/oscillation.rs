//! Sustained-oscillation measurement on a sampled signal.
//!
//! Over a window (normally the last part of a run) the signal less its running mean over one
//! period (a phugoid hundreds of seconds long is a slow drift there) is cut into cycles at
//! its upward zero crossings, with hysteresis so that pulse-modulation ripple near zero does
//! not count as a crossing: a crossing is recorded only after the signal has been below
//! −30 % of its half peak-to-peak. Per cycle the half peak-to-peak is the amplitude (for a
//! jet-logic input the peak is what matters: it is what the activation gate sees); the
//! frequency comes from the mean period between the first and last crossing, and the
//! fundamental's amplitude from a Fourier integral over the whole cycles.

/// What was found.
#[derive(Debug, Clone, PartialEq)]
pub struct Oscillation {
    /// Complete cycles in the window.
    pub cycles: usize,
    /// Mean half peak-to-peak per cycle (or over the window when there are no cycles).
    pub amplitude: f64,
    /// Amplitude of the fundamental over the whole cycles (0 when there are none).
    pub fundamental_amplitude: f64,
    /// Mean of the signal over the window.
    pub bias: f64,
    pub freq_rad_s: Option<f64>,
    pub period_s: Option<f64>,
    /// Largest relative deviation of one cycle's period from the mean.
    pub period_spread: f64,
    /// Mean amplitude of the later half of the cycles over that of the earlier half.
    pub growth_ratio: f64,
    /// At least three cycles, regular (period spread < 35 %), not decaying (growth ratio
    /// ≥ 0.8) and larger than the floor.
    pub sustained: bool,
}

/// Hysteresis of the crossing detector, as a fraction of the half peak-to-peak.
const HYSTERESIS: f64 = 0.3;

/// Upward zero crossings of `r` (sample index after the crossing, interpolated time), each
/// counted only after `r` has been below `−band`.
fn up_crossings(t: &[f64], r: &[f64], band: f64) -> Vec<(usize, f64)> {
    let mut armed = false;
    let mut ups = Vec::new();
    for k in 1..r.len() {
        if r[k] < -band {
            armed = true;
        }
        if armed && r[k - 1] < 0.0 && r[k] >= 0.0 {
            let f = -r[k - 1] / (r[k] - r[k - 1]);
            ups.push((k, t[k - 1] + f * (t[k] - t[k - 1])));
            armed = false;
        }
    }
    ups
}

fn half_range(r: &[f64]) -> f64 {
    let (lo, hi) = r
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    0.5 * (hi - lo)
}

/// Measures the oscillation of `y(t)` over `t ≥ from_s`; amplitudes at or below `floor` are
/// not an oscillation.
///
/// Two passes: the first, on the signal less its least-squares line, finds the period
/// roughly; the second subtracts the running mean over exactly one period (by the
/// interpolated cumulative trapezoid integral, so it is exact to O(Δt²) for a periodic signal
/// and follows any drift much slower than the cycle) and measures on what is left, over the
/// part of the window where that mean exists.
pub fn measure(t: &[f64], y: &[f64], from_s: f64, floor: f64) -> Oscillation {
    let i0 = t.iter().position(|&s| s >= from_s).unwrap_or(t.len());
    let m = y.len().min(t.len());
    let (t, y) = (&t[i0.min(m)..m], &y[i0.min(m)..m]);
    let none = |amp: f64, bias: f64| Oscillation {
        cycles: 0,
        amplitude: amp,
        fundamental_amplitude: 0.0,
        bias,
        freq_rad_s: None,
        period_s: None,
        period_spread: 0.0,
        growth_ratio: 0.0,
        sustained: false,
    };
    let n = t.len();
    if n < 8 {
        return none(0.0, 0.0);
    }
    let nf = n as f64;
    let tm = t.iter().sum::<f64>() / nf;
    let ym = y.iter().sum::<f64>() / nf;
    let stt: f64 = t.iter().map(|s| (s - tm) * (s - tm)).sum();
    let sty: f64 = t.iter().zip(y).map(|(s, v)| (s - tm) * (v - ym)).sum();
    let slope = if stt > 0.0 { sty / stt } else { 0.0 };
    let r1: Vec<f64> = t
        .iter()
        .zip(y)
        .map(|(s, v)| v - ym - slope * (s - tm))
        .collect();
    let half1 = half_range(&r1);
    // Negated so that a NaN range takes the early return too.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    if !(half1 > floor) {
        return none(half1.max(0.0), ym);
    }
    let ups1 = up_crossings(t, &r1, HYSTERESIS * half1);
    if ups1.len() < 2 {
        return none(half1, ym);
    }
    let p0 = (ups1[ups1.len() - 1].1 - ups1[0].1) / (ups1.len() - 1) as f64;
    // Running mean over one period from the cumulative integral.
    let mut cum = vec![0.0; n];
    for k in 1..n {
        cum[k] = cum[k - 1] + 0.5 * (y[k] + y[k - 1]) * (t[k] - t[k - 1]);
    }
    let integral_at = |s: f64| -> Option<f64> {
        if s < t[0] || s > t[n - 1] {
            return None;
        }
        let k = t.partition_point(|&x| x <= s).clamp(1, n - 1);
        let (ta, tb) = (t[k - 1], t[k]);
        let f = if tb > ta { (s - ta) / (tb - ta) } else { 0.0 };
        // Exact integral of the linear interpolant up to s.
        let ys = y[k - 1] + f * (y[k] - y[k - 1]);
        Some(cum[k - 1] + 0.5 * (y[k - 1] + ys) * (s - ta))
    };
    let mut idx = Vec::new();
    let mut r = Vec::new();
    for k in 0..n {
        if let (Some(a), Some(b)) = (integral_at(t[k] - 0.5 * p0), integral_at(t[k] + 0.5 * p0)) {
            idx.push(k);
            r.push(y[k] - (b - a) / p0);
        }
    }
    if r.len() < 8 {
        return none(half1, ym);
    }
    let tt: Vec<f64> = idx.iter().map(|&k| t[k]).collect();
    let half = half_range(&r);
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    if !(half > floor) {
        return none(half.max(0.0), ym);
    }
    let ups = up_crossings(&tt, &r, HYSTERESIS * half);
    if ups.len() < 2 {
        return none(half, ym);
    }
    let cycles = ups.len() - 1;
    let amps: Vec<f64> = ups
        .windows(2)
        .map(|w| half_range(&r[w[0].0..w[1].0]))
        .collect();
    let periods: Vec<f64> = ups.windows(2).map(|w| w[1].1 - w[0].1).collect();
    let period = (ups[cycles].1 - ups[0].1) / cycles as f64;
    let spread = periods
        .iter()
        .map(|p| (p / period - 1.0).abs())
        .fold(0.0, f64::max);
    let amplitude = amps.iter().sum::<f64>() / cycles as f64;
    let growth = if cycles >= 2 {
        let h = cycles / 2;
        let early = amps[..h].iter().sum::<f64>() / h as f64;
        let late = amps[cycles - h..].iter().sum::<f64>() / h as f64;
        late / early
    } else {
        1.0
    };
    let w = 2.0 * std::f64::consts::PI / period;
    // Fundamental by the trapezoid rule over the whole cycles.
    let (k0, k1) = (ups[0].0, ups[cycles].0);
    let (mut c, mut s) = (0.0, 0.0);
    for k in k0..k1 {
        let dt = tt[k + 1] - tt[k];
        let f = |j: usize| (r[j] * (w * tt[j]).cos(), r[j] * (w * tt[j]).sin());
        let (c0, s0) = f(k);
        let (c1, s1) = f(k + 1);
        c += 0.5 * (c0 + c1) * dt;
        s += 0.5 * (s0 + s1) * dt;
    }
    let span = tt[k1] - tt[k0];
    let fundamental = 2.0 * (c * c + s * s).sqrt() / span;
    Oscillation {
        cycles,
        amplitude,
        fundamental_amplitude: fundamental,
        bias: ym,
        freq_rad_s: Some(w),
        period_s: Some(period),
        period_spread: spread,
        growth_ratio: growth,
        sustained: cycles >= 3 && spread < 0.35 && growth >= 0.8 && amplitude > floor,
    }
}

/// The last time `|y − target| > band` (plus one sample), i.e. the time from which the signal
/// stays inside the band; `Some(t[0])` if it never leaves, `None` if it ends outside.
pub fn settling_time(t: &[f64], y: &[f64], target: f64, band: f64) -> Option<f64> {
    let last_out = y.iter().rposition(|v| (v - target).abs() > band);
    match last_out {
        None => t.first().copied(),
        Some(k) if k + 1 < t.len() => Some(t[k + 1]),
        Some(_) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sine_on_a_ramp_with_ripple() {
        let (w, a) = (0.585, 0.008);
        let t: Vec<f64> = (0..20000).map(|k| k as f64 * 0.01).collect();
        let y: Vec<f64> = t
            .iter()
            .map(|&s| 0.001 + 1e-5 * s + a * (w * s).sin() + 2e-4 * (157.0 * s).sin())
            .collect();
        let o = measure(&t, &y, 50.0, 1e-6);
        assert!(o.sustained, "{o:?}");
        assert!((o.freq_rad_s.unwrap() / w - 1.0).abs() < 2e-3, "{o:?}");
        assert!((o.fundamental_amplitude / a - 1.0).abs() < 0.01, "{o:?}");
        assert!((o.amplitude / a - 1.0).abs() < 0.05, "{o:?}");
    }

    #[test]
    fn decaying_oscillation_is_not_sustained() {
        let t: Vec<f64> = (0..20000).map(|k| k as f64 * 0.01).collect();
        let y: Vec<f64> = t
            .iter()
            .map(|&s| (-0.02 * s).exp() * (1.0 * s).sin())
            .collect();
        let o = measure(&t, &y, 0.0, 1e-6);
        assert!(!o.sustained && o.growth_ratio < 0.8, "{o:?}");
        let o = measure(&t, &vec![0.3; t.len()], 0.0, 1e-6);
        assert!(!o.sustained && o.freq_rad_s.is_none());
    }

    #[test]
    fn settling() {
        let t: Vec<f64> = (0..1000).map(|k| k as f64 * 0.01).collect();
        let y: Vec<f64> = t.iter().map(|&s| 1.0 - (-s).exp()).collect();
        let ts = settling_time(&t, &y, 1.0, 0.05).unwrap();
        assert!((ts - 20f64.ln()).abs() < 0.02);
    }
}
