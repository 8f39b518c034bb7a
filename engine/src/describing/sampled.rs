//! Frequency-dependent describing functions of sampled elements (modulators,
//! jet logic) computed from their simulated periodic steady state.

use super::static_df::BiasedDescribingFunction;
use super::{invalid, DescribingError};
use faer::c64;
use std::f64::consts::TAU;

/// A rectangular output pulse, relative to the sample instant that produced
/// it. An element's output over a sample period is the sum of its pulses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pulse {
    /// Start, seconds after the sample instant.
    pub start_s: f64,
    /// Duration, seconds.
    pub duration_s: f64,
    /// Output level while the pulse is on.
    pub level: f64,
}

/// A dynamic element that reads its input once per sample period and
/// produces a piecewise-constant output (a sum of rectangular pulses).
///
/// That is the structure of the RCS path: the flight software samples the
/// demand each frame, the jet logic is evaluated on the sample and each jet's
/// modulator emits one pulse per period. Piecewise-constant outputs have
/// exact Fourier integrals, so the describing function of such an element has
/// no quadrature error — only the averaging choices of [`PeriodicDfOptions`].
pub trait SampledElement {
    /// Interval between input samples, seconds.
    fn sample_period_s(&self) -> f64;

    /// Clears internal state before a new simulation.
    fn reset(&mut self) {}

    /// True if the output over a period depends on the current sample only
    /// (no warm-up or periodicity check needed). Defaults to `false`.
    fn is_stateless(&self) -> bool {
        false
    }

    /// Reads the input sample `u` and appends the pulses it produces to
    /// `pulses` (which the caller clears).
    fn step(&mut self, u: f64, pulses: &mut Vec<Pulse>);
}

impl<T: SampledElement + ?Sized> SampledElement for &mut T {
    fn sample_period_s(&self) -> f64 {
        (**self).sample_period_s()
    }
    fn reset(&mut self) {
        (**self).reset()
    }
    fn is_stateless(&self) -> bool {
        (**self).is_stateless()
    }
    fn step(&mut self, u: f64, pulses: &mut Vec<Pulse>) {
        (**self).step(u, pulses)
    }
}

/// Where the sample instants fall relative to the input sine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SamplingPhase {
    /// Average the fundamental over sampling-grid offsets spread uniformly
    /// over the spacing of the distinct sample phases of the common window,
    /// raising the count so that at least `min_samples` phases are covered.
    /// This is the describing function of an oscillation whose phase is
    /// unrelated to the sampling clock; it makes the result a smooth function
    /// of `ω` across commensurate and incommensurate frequencies.
    Averaged {
        /// Least number of offsets (≥ 1).
        offsets: usize,
    },
    /// The first sample at `offset_s` seconds after an upward zero crossing
    /// of the input sine.
    Fixed {
        /// Offset, seconds.
        offset_s: f64,
    },
}

/// Options of [`periodic_describing_function`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeriodicDfOptions {
    /// Input bias `b` in `b + a·sin(ωt)`.
    pub bias: f64,
    /// Sampling-phase treatment.
    pub phase: SamplingPhase,
    /// Phase resolution: the offset average covers at least this many
    /// distinct sample phases per input cycle, and periods whose sample
    /// phases drift by less than half of `1/min_samples` cycle over a common
    /// window are treated as commensurate.
    pub min_samples: usize,
    /// Largest common window, in samples. At least `2·min_samples`
    /// guarantees a common window for every input period up to
    /// `max_common_samples` sample periods; inputs without one are averaged
    /// over whole input periods holding `min_samples` samples.
    pub max_common_samples: u64,
    /// Stateful elements: samples simulated before the first window.
    pub warmup_samples: usize,
    /// Stateful elements: consecutive windows whose fundamentals agree to this
    /// relative tolerance are taken as the periodic steady state.
    pub periodicity_rel_tol: f64,
    /// Stateful elements: most windows simulated while waiting for
    /// periodicity; the last window is used if it is not reached.
    pub max_windows: usize,
}

impl Default for PeriodicDfOptions {
    fn default() -> Self {
        Self {
            bias: 0.0,
            phase: SamplingPhase::Averaged { offsets: 1 },
            min_samples: 4096,
            max_common_samples: 8192,
            warmup_samples: 256,
            periodicity_rel_tol: 1e-9,
            max_windows: 16,
        }
    }
}

/// The first continued-fraction convergent `p/q` of `ratio` (with `p ≥ 1`,
/// `q ≤ max_den`) whose drift `q·|ratio − p/q|` is at most `drift_tol`.
fn common_window(ratio: f64, max_den: u64, drift_tol: f64) -> Option<(u64, u64)> {
    let (mut h_prev, mut h) = (1u64, ratio.floor() as u64);
    let (mut k_prev, mut k) = (0u64, 1u64);
    let mut x = ratio;
    loop {
        if k > max_den {
            return None;
        }
        if h > 0 && k as f64 * (ratio - h as f64 / k as f64).abs() <= drift_tol {
            return Some((h, k));
        }
        let frac = x - x.floor();
        if frac <= f64::EPSILON * x.max(1.0) {
            // `ratio` is (numerically) h/k itself, which was just rejected:
            // only possible with a negative tolerance.
            return None;
        }
        x = 1.0 / frac;
        let digit = x.floor() as u64;
        let (h_next, k_next) = (
            digit.checked_mul(h)?.checked_add(h_prev)?,
            digit.checked_mul(k)?.checked_add(k_prev)?,
        );
        h_prev = h;
        k_prev = k;
        h = h_next;
        k = k_next;
    }
}

/// Fundamental phasor and mean integral of the pulses of one simulated span.
struct Accumulator {
    omega: f64,
    window: (f64, f64),
    phasor: c64,
    area: f64,
}

impl Accumulator {
    /// Adds the pulses of the sample at `t_sample`, `(s, c)` = (sin, cos) of ω·t_sample.
    fn add(&mut self, t_sample: f64, (s, c): (f64, f64), pulses: &[Pulse]) {
        for p in pulses {
            let t0 = (t_sample + p.start_s).max(self.window.0);
            let t1 = (t_sample + p.start_s + p.duration_s).min(self.window.1);
            if t1 <= t0 || p.level == 0.0 {
                continue;
            }
            // ∫ j·e^{−jωt} dt over [t0, t1] = j·d·sinc(ωd/2)·e^{−jω t_mid}:
            // the reference sin(ωt) has phasor 1 in this convention, and the
            // sinc form avoids cancellation for short pulses.
            let d = t1 - t0;
            let half = 0.5 * self.omega * d;
            // φ = ω·t_mid. A pulse from the sample instant itself (every pulse of a PWM,
            // unless the window cuts it) has φ = ω·t_sample + ωd/2: the sample's phase turned
            // by `half`, one `sin_cos` for both the turn and the sinc.
            let (sin_half, (sin_mid, cos_mid)) = if t0 == t_sample {
                let (sh, ch) = half.sin_cos();
                (sh, (s * ch + c * sh, c * ch - s * sh))
            } else {
                (half.sin(), (self.omega * 0.5 * (t0 + t1)).sin_cos())
            };
            let sinc = if half.abs() < 1e-4 {
                1.0 - half * half / 6.0
            } else {
                sin_half / half
            };
            // j·e^{−jφ} = sin φ + j cos φ
            self.phasor += c64::new(sin_mid, cos_mid) * (p.level * d * sinc);
            self.area += p.level * d;
        }
    }
}

/// Frequency-dependent describing function `N(a, ω)` (and output mean) of a
/// sampled element driven by `bias + a·sin(ωt)`, from its periodic steady
/// state.
///
/// With sample instants `t_k = φ + kT`, the sample phases on the input cycle
/// are `φ/P + k·r (mod 1)`, `P = 2π/ω`, `r = T/P`. The first continued-fraction
/// convergent `p/q` of `r` whose drift over `q` samples, `q·|r − p/q|`
/// cycles, is at most half the phase resolution `1/min_samples` defines the
/// common window: the response repeats — exactly when the periods are
/// commensurate, else up to that drift — every `p` input periods (`q`
/// samples), and the window's `q` sample phases are `1/q` cycle apart. The
/// fundamental of the pulses is integrated exactly over the window and, for
/// [`SamplingPhase::Averaged`], averaged over `max(offsets, ⌈min_samples/q⌉)`
/// grid offsets spread over `P/q`, i.e. over at least `min_samples` phases:
/// the DF of an oscillation unrelated to the sampling clock. Since
/// `q_j·|r − p_j/q_j| < 1/q_{j+1}`, a window with `q < 2·min_samples` exists
/// whenever `P ≤ max_common_samples·T`; slower inputs are averaged over the
/// smallest whole number of input periods holding `min_samples` samples (one
/// period already holds more). Cost: about `max(offsets·q, min_samples)`
/// element steps for a common window, `max(min_samples, P/T)·offsets`
/// otherwise.
///
/// Stateful elements are warmed up and simulated window after window until
/// the fundamental repeats to `periodicity_rel_tol`.
pub fn periodic_describing_function<E: SampledElement + ?Sized>(
    element: &mut E,
    a: f64,
    omega: f64,
    options: &PeriodicDfOptions,
) -> Result<BiasedDescribingFunction, DescribingError> {
    if !(a.is_finite() && a > 0.0) {
        return Err(DescribingError::InvalidAmplitude(a));
    }
    if !(omega.is_finite() && omega > 0.0) {
        return Err(DescribingError::InvalidFrequency(omega));
    }
    let period = element.sample_period_s();
    if !(period.is_finite() && period > 0.0) {
        return Err(invalid(
            "sample_period_s",
            format!("must be positive and finite, got {period}"),
        ));
    }
    if !options.bias.is_finite() {
        return Err(invalid(
            "bias",
            format!("must be finite, got {}", options.bias),
        ));
    }
    let input_period = TAU / omega;
    let ratio = period / input_period;

    let drift_tol = 0.5 / options.min_samples.max(1) as f64;
    // (window length, offset span, samples per window, response periodic)
    let (window, phase_span, samples_per_window, periodic) =
        match common_window(ratio, options.max_common_samples, drift_tol) {
            Some((p, q)) => (
                p as f64 * input_period,
                input_period / q as f64,
                q as usize,
                true,
            ),
            None => {
                let samples_per_input_period = input_period / period;
                let periods = (options.min_samples.max(1) as f64 / samples_per_input_period)
                    .ceil()
                    .max(1.0);
                let samples = (periods * samples_per_input_period).round().max(1.0) as usize;
                (periods * input_period, period, samples, false)
            }
        };

    let offsets: Vec<f64> = match options.phase {
        SamplingPhase::Averaged { offsets } => {
            if offsets == 0 {
                return Err(invalid("offsets", "must be at least 1"));
            }
            let count = offsets.max(options.min_samples.div_ceil(samples_per_window.max(1)));
            (0..count)
                .map(|j| phase_span * (j as f64 + 0.5) / count as f64)
                .collect()
        }
        SamplingPhase::Fixed { offset_s } => {
            if !offset_s.is_finite() {
                return Err(invalid("offset_s", "must be finite"));
            }
            vec![offset_s.rem_euclid(period)]
        }
    };

    let stateless = element.is_stateless();
    let mut pulses = Vec::new();
    let mut phasor = c64::new(0.0, 0.0);
    let mut area = 0.0;
    for &offset in &offsets {
        element.reset();
        let (p, ar) = if stateless {
            simulate_window(
                element,
                a,
                omega,
                options.bias,
                period,
                offset,
                0.0,
                window,
                &mut pulses,
            )
        } else {
            simulate_steady_state(
                element,
                a,
                omega,
                period,
                offset,
                window,
                periodic,
                options,
                &mut pulses,
            )
        };
        phasor += p;
        area += ar;
    }
    let count = offsets.len() as f64;
    let gain = phasor * (2.0 / (window * count * a));
    let dc = area / (window * count);
    if !(gain.re.is_finite() && gain.im.is_finite() && dc.is_finite()) {
        return Err(DescribingError::NonFinite("simulating the sampled element"));
    }
    Ok(BiasedDescribingFunction { dc, gain })
}

/// Simulates a stateful element from `warmup_samples` before the first
/// window, then window after window. Over a common window the response is
/// periodic once the state has settled, so the run stops when two
/// consecutive windows give the same fundamental; with a residual phase
/// drift that may never happen, and the last of `max_windows` windows is
/// used. Without a common window only the first window after the warm-up is
/// used. Pulses may spill into the next window (they are clipped to each);
/// they must not be longer than one window.
#[allow(clippy::too_many_arguments)]
fn simulate_steady_state<E: SampledElement + ?Sized>(
    element: &mut E,
    a: f64,
    omega: f64,
    period: f64,
    offset: f64,
    window: f64,
    periodic: bool,
    options: &PeriodicDfOptions,
    pulses: &mut Vec<Pulse>,
) -> (c64, f64) {
    let first_sample = offset - options.warmup_samples as f64 * period;
    // The warm-up samples are those before t = 0, so with the same offset
    // the measured window sees the same sample instants as the stateless path.
    let first_window = 0.0;
    let max_windows = if periodic {
        options.max_windows.max(1)
    } else {
        1
    };
    let new_acc = |from: f64| Accumulator {
        omega,
        window: (from, from + window),
        phasor: c64::new(0.0, 0.0),
        area: 0.0,
    };
    let mut current = new_acc(first_window);
    let mut next = new_acc(first_window + window);
    let mut previous: Option<(c64, f64)> = None;
    let mut windows_done = 0;
    let mut k = 0u64;
    loop {
        let t = first_sample + k as f64 * period;
        if t >= current.window.1 {
            let result = (current.phasor, current.area);
            windows_done += 1;
            let repeated = previous.is_some_and(|(p, ar)| {
                (result.0 - p).norm() + (result.1 - ar).abs()
                    <= options.periodicity_rel_tol
                        * (result.0.norm() + result.1.abs() + f64::MIN_POSITIVE)
            });
            if repeated || windows_done >= max_windows {
                return result;
            }
            previous = Some(result);
            let following = next.window.1;
            current = std::mem::replace(&mut next, new_acc(following));
            continue;
        }
        pulses.clear();
        let phase = (omega * t).sin_cos();
        element.step(options.bias + a * phase.0, pulses);
        current.add(t, phase, pulses);
        next.add(t, phase, pulses);
        k += 1;
    }
}

/// Simulates a stateless element over `[from, to]` with the sample grid
/// `offset + kT`, including the sample before `from` whose pulses may reach
/// into the window.
#[allow(clippy::too_many_arguments)]
fn simulate_window<E: SampledElement + ?Sized>(
    element: &mut E,
    a: f64,
    omega: f64,
    bias: f64,
    period: f64,
    offset: f64,
    from: f64,
    to: f64,
    pulses: &mut Vec<Pulse>,
) -> (c64, f64) {
    let mut acc = Accumulator {
        omega,
        window: (from, to),
        phasor: c64::new(0.0, 0.0),
        area: 0.0,
    };
    let mut k = ((from - offset) / period).floor() as i64 - 1;
    loop {
        let t = offset + k as f64 * period;
        if t >= to {
            break;
        }
        pulses.clear();
        let phase = (omega * t).sin_cos();
        element.step(bias + a * phase.0, pulses);
        acc.add(t, phase, pulses);
        k += 1;
    }
    (acc.phasor, acc.area)
}

#[cfg(test)]
mod tests {
    use super::super::nonlinearity::HysteresisRelay;
    use super::super::static_df::describing_function;
    use super::*;

    /// Ideal sample-and-hold: one full-period pulse at the sampled value.
    struct Hold(f64);
    impl SampledElement for Hold {
        fn sample_period_s(&self) -> f64 {
            self.0
        }
        fn is_stateless(&self) -> bool {
            true
        }
        fn step(&mut self, u: f64, pulses: &mut Vec<Pulse>) {
            pulses.push(Pulse {
                start_s: 0.0,
                duration_s: self.0,
                level: u,
            });
        }
    }

    /// The same hold, declared stateful, to exercise the warm-up path.
    struct StatefulHold(Hold);
    impl SampledElement for StatefulHold {
        fn sample_period_s(&self) -> f64 {
            self.0 .0
        }
        fn step(&mut self, u: f64, pulses: &mut Vec<Pulse>) {
            self.0.step(u, pulses)
        }
    }

    #[test]
    fn continued_fraction_finds_common_windows() {
        assert_eq!(common_window(0.25, 100, 1e-12), Some((1, 4)));
        assert_eq!(common_window(3.0 / 7.0, 100, 1e-12), Some((3, 7)));
        assert_eq!(common_window(2.0, 100, 1e-12), Some((2, 1)));
        assert_eq!(common_window(1.0 / 2f64.sqrt(), 1000, 1e-12), None);
        // 1/√2 = [0; 1, 2, 2, 2, …]: convergents 1/1, 2/3, 5/7, 12/17, …
        assert_eq!(common_window(1.0 / 2f64.sqrt(), 1000, 0.1), Some((5, 7)));
        // Nearly a quarter: accepted once the drift is below tolerance.
        let r = 0.25 + 1e-7;
        assert_eq!(common_window(r, 8192, 1e-6), Some((1, 4)));
        assert_ne!(common_window(r, 8192, 1e-7), Some((1, 4)));
        // With max_den ≥ 2/drift_tol a window exists whenever r ≥ 1/max_den.
        for k in 0..500 {
            let r = 1.0 / 8192.0 * 1.0173f64.powi(k);
            let (p, q) = common_window(r, 8192, 0.5 / 4096.0).unwrap();
            assert!(q as f64 * (r - p as f64 / q as f64).abs() <= 0.5 / 4096.0);
        }
    }

    /// A sample-and-hold is linear: the component of its output at the input
    /// frequency is `(1/T)·H_zoh(jω) = e^{−jωT/2}·sinc(ωT/2)` times the input
    /// phasor; the aliased image of the negative-frequency component lands on
    /// `ω` only at `ω = kπ/T`, and averaging over the sampling offset removes
    /// it there too.
    #[test]
    fn sample_and_hold_matches_linear_theory() {
        let period = 0.04;
        for omega in [
            0.5,
            3.0,
            10.0 * 2f64.sqrt(),
            std::f64::consts::PI / (2.0 * period),
            std::f64::consts::PI / period,
        ] {
            let x = omega * period / 2.0;
            let sinc = x.sin() / x;
            let want = c64::new(0.0, -x).exp() * sinc;
            let opts = PeriodicDfOptions {
                min_samples: 1 << 16,
                max_common_samples: 1 << 17,
                ..PeriodicDfOptions::default()
            };
            let got = periodic_describing_function(&mut Hold(period), 0.7, omega, &opts).unwrap();
            assert!(
                (got.gain - want).norm() < 2e-4,
                "ω={omega}: {} vs {want}",
                got.gain
            );
            assert!(got.dc.abs() < 1e-4);
        }
    }

    #[test]
    fn stateful_path_agrees_with_stateless_path() {
        let opts = PeriodicDfOptions::default();
        let commensurate = 2.0 * std::f64::consts::PI / (8.0 * 0.04);
        for (omega, tol) in [(commensurate, 1e-12), (1.3, 1e-9)] {
            let a = periodic_describing_function(&mut Hold(0.04), 1.0, omega, &opts).unwrap();
            let b = periodic_describing_function(&mut StatefulHold(Hold(0.04)), 1.0, omega, &opts)
                .unwrap();
            // Exactly commensurate: the same samples. Otherwise the stateful
            // run ends on a later window whose sample phases have drifted
            // (by at most ½/min_samples cycle per window).
            assert!((a.gain - b.gain).norm() < tol, "{} vs {}", a.gain, b.gain);
            assert!((a.dc - b.dc).abs() < tol);
        }
    }

    /// A relay with hysteresis evaluated once per sample and held: a true
    /// stateful element.
    struct SampledHysteresis {
        relay: HysteresisRelay,
        period: f64,
        state: f64,
    }
    impl SampledElement for SampledHysteresis {
        fn sample_period_s(&self) -> f64 {
            self.period
        }
        fn reset(&mut self) {
            self.state = -self.relay.m;
        }
        fn step(&mut self, u: f64, pulses: &mut Vec<Pulse>) {
            self.state = self.relay.next_output(u, self.state);
            pulses.push(Pulse {
                start_s: 0.0,
                duration_s: self.period,
                level: self.state,
            });
        }
    }

    #[test]
    fn sampled_hysteresis_relay_tends_to_analytic_df_with_half_sample_lag() {
        // Switching happens at the first sample after the threshold
        // crossing (mean delay T/2) and is held: N ≈ N_analytic·e^{−jωT/2},
        // with O((ωT)²) error.
        let relay = HysteresisRelay::new(1.0, 0.2).unwrap();
        let mut element = SampledHysteresis {
            relay,
            period: 0.04,
            state: -1.0,
        };
        let opts = PeriodicDfOptions {
            warmup_samples: 4096,
            ..PeriodicDfOptions::default()
        };
        for (a, omega) in [(0.5, 0.5), (1.3, 2.0), (0.25, 1.0)] {
            let got = periodic_describing_function(&mut element, a, omega, &opts).unwrap();
            let exact = describing_function(&relay, a) * c64::new(0.0, -omega * 0.04 / 2.0).exp();
            let err = (got.gain - exact).norm() / exact.norm();
            assert!(
                err < 1e-3,
                "a={a} ω={omega}: {} vs {exact} ({err:e})",
                got.gain
            );
            assert!(got.dc.abs() < 1e-3);
        }
    }
}
