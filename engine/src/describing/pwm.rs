//! Pulse-width modulator of one RCS jet.

use super::nonlinearity::StaticNonlinearity;
use super::sampled::{Pulse, SampledElement};
use super::{invalid, DescribingError};

/// Default modulation period: one 25 Hz flight-control frame (0.04 s), the
/// rate at which the source evaluates the jet selection, so the modulator
/// reads a fresh jet command every frame and never holds a stale one.
pub const DEFAULT_PWM_PERIOD_S: f64 = 0.04;

/// Default minimum on-time: 0.004 s, a tenth of the period, so jet commands
/// below 0.1 produce no pulse. That is the dead band the source's modulator
/// shows ("inputs below about 0.1 give mostly zero average"); physically it
/// stands for the shortest pulse a jet valve can reproduce.
pub const DEFAULT_MIN_ON_TIME_S: f64 = 0.004;

/// Pulse-width modulator: at the start of each period it samples its input
/// `u ∈ [0, 1]` and switches the jet on for `u·T` (leading-edge pulse), or not
/// at all if that is shorter than the minimum on-time. Inputs are clamped to
/// `[0, 1]`, so `u ≥ 1` keeps the jet on continuously.
///
/// Its period-average characteristic is `ū(u) = u` for
/// `u ≥ min_on_time/period` and 0 below (the [`StaticNonlinearity`] impl).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PulseWidthModulator {
    /// Modulation period `T`, seconds.
    pub period_s: f64,
    /// Shortest pulse emitted, seconds (shorter demands give no pulse).
    pub min_on_time_s: f64,
}

impl Default for PulseWidthModulator {
    fn default() -> Self {
        Self {
            period_s: DEFAULT_PWM_PERIOD_S,
            min_on_time_s: DEFAULT_MIN_ON_TIME_S,
        }
    }
}

impl PulseWidthModulator {
    /// Modulator with period `period_s > 0` and minimum on-time
    /// `0 ≤ min_on_time_s ≤ period_s`.
    pub fn new(period_s: f64, min_on_time_s: f64) -> Result<Self, DescribingError> {
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(invalid(
                "period_s",
                format!("must be positive and finite, got {period_s}"),
            ));
        }
        if !(min_on_time_s.is_finite() && (0.0..=period_s).contains(&min_on_time_s)) {
            return Err(invalid(
                "min_on_time_s",
                format!("must lie in [0, period_s = {period_s}], got {min_on_time_s}"),
            ));
        }
        Ok(Self {
            period_s,
            min_on_time_s,
        })
    }

    /// Input below which no pulse is emitted, `min_on_time/period`.
    pub fn dead_band(&self) -> f64 {
        self.min_on_time_s / self.period_s
    }

    /// On-time for input `u` over one period, seconds.
    pub fn on_time_s(&self, u: f64) -> f64 {
        // NaN means "off".
        if u.is_nan() || u <= 0.0 {
            return 0.0;
        }
        let on = u.min(1.0) * self.period_s;
        if on < self.min_on_time_s {
            0.0
        } else {
            on
        }
    }

    /// Period-average output for a constant input `u`.
    pub fn average_output(&self, u: f64) -> f64 {
        self.on_time_s(u) / self.period_s
    }
}

impl StaticNonlinearity for PulseWidthModulator {
    fn eval(&self, x: f64) -> f64 {
        self.average_output(x)
    }
    fn switching_points(&self, _a: f64) -> Vec<f64> {
        vec![0.0, self.dead_band(), 1.0]
    }
}

impl SampledElement for PulseWidthModulator {
    fn sample_period_s(&self) -> f64 {
        self.period_s
    }
    fn is_stateless(&self) -> bool {
        true
    }
    fn step(&mut self, u: f64, pulses: &mut Vec<Pulse>) {
        let on = self.on_time_s(u);
        if on > 0.0 {
            pulses.push(Pulse {
                start_s: 0.0,
                duration_s: on,
                level: 1.0,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::sampled::{periodic_describing_function, PeriodicDfOptions};
    use super::super::static_df::{biased_describing_function, QuadratureOptions};
    use super::*;

    /// Average of the modulator output over `periods` periods for a constant
    /// input, from the emitted pulses.
    fn simulated_average(pwm: &mut PulseWidthModulator, u: f64, periods: usize) -> f64 {
        let mut pulses = Vec::new();
        let mut on = 0.0;
        for _ in 0..periods {
            pulses.clear();
            pwm.step(u, &mut pulses);
            on += pulses.iter().map(|p| p.duration_s * p.level).sum::<f64>();
        }
        on / (periods as f64 * pwm.period_s)
    }

    #[test]
    fn constant_input_gives_its_own_average_above_dead_band_and_zero_below() {
        let mut pwm = PulseWidthModulator::default();
        assert!((pwm.dead_band() - 0.1).abs() < 1e-15);
        for u in [0.1, 0.1000001, 0.25, 0.5, 0.93, 1.0] {
            assert!(
                (simulated_average(&mut pwm, u, 100) - u).abs() < 1e-12,
                "u={u}"
            );
        }
        for u in [-0.4, 0.0, 0.02, 0.0999] {
            assert_eq!(simulated_average(&mut pwm, u, 100), 0.0, "u={u}");
        }
        assert!((simulated_average(&mut pwm, 3.0, 100) - 1.0).abs() < 1e-12);
        assert_eq!(simulated_average(&mut pwm, f64::NAN, 10), 0.0);
    }

    #[test]
    fn slow_sine_response_tends_to_the_constant_input_average() {
        // ω → 0 limit through the frequency-response machinery: the mean of
        // the output for a tiny sine around a bias is the average
        // characteristic at the bias.
        let mut pwm = PulseWidthModulator::default();
        for bias in [0.05, 0.3, 0.8] {
            let opts = PeriodicDfOptions {
                bias,
                ..PeriodicDfOptions::default()
            };
            let r = periodic_describing_function(&mut pwm, 1e-6, 0.01, &opts).unwrap();
            assert!(
                (r.dc - pwm.average_output(bias)).abs() < 1e-6,
                "bias={bias}: {}",
                r.dc
            );
        }
    }

    #[test]
    fn low_frequency_df_approaches_df_of_average_characteristic() {
        let mut pwm = PulseWidthModulator::default();
        let (bias, a) = (0.5, 0.45); // sweeps 0.05…0.95, across the dead band
        let opts = PeriodicDfOptions {
            bias,
            ..PeriodicDfOptions::default()
        };
        let reference =
            biased_describing_function(&pwm, bias, a, &QuadratureOptions::default()).unwrap();
        let mut previous_error = f64::INFINITY;
        for omega in [1.0, 0.3, 0.1, 0.03] {
            let r = periodic_describing_function(&mut pwm, a, omega, &opts).unwrap();
            let error = (r.gain - reference.gain).norm() / reference.gain.norm();
            // Errors are O(ωT): sample-and-hold lag and the timing of the
            // dead-band crossings.
            assert!(
                error < 2.0 * omega * pwm.period_s,
                "ω={omega}: error {error}"
            );
            assert!((r.dc - reference.dc).abs() < 2.0 * omega * pwm.period_s);
            assert!(error < previous_error);
            previous_error = error;
        }
    }

    #[test]
    fn rejects_min_on_time_longer_than_period() {
        assert!(PulseWidthModulator::new(0.04, 0.05).is_err());
        assert!(PulseWidthModulator::new(0.0, 0.0).is_err());
        assert!(PulseWidthModulator::new(0.08, 0.008).is_ok());
    }
}
