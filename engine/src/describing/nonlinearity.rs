//! Static (and one hysteretic) odd nonlinearities with their switching points.

use super::static_df::BiasedDescribingFunction;
use super::{invalid, DescribingError};
use faer::c64;
use std::f64::consts::PI;

/// A nonlinearity `y = f(x)` whose describing function is computed by
/// integrating `f(b + a·sin θ)` against `sin θ`, `cos θ` over one period.
///
/// The integrator splits the period at every instant where the input crosses
/// one of [`switching_points`](Self::switching_points), so each piece is
/// smooth and the Gauss–Kronrod rule converges at once; a kink or jump that is
/// not declared still integrates correctly, only more slowly.
///
/// Elements with memory cannot be written as `y = f(x)`: they override
/// [`memory_describing_function`](Self::memory_describing_function) and
/// `eval` then documents which branch it returns.
pub trait StaticNonlinearity {
    /// Output for input `x`.
    fn eval(&self, x: f64) -> f64;

    /// Input levels where `f` jumps or its slope changes, for inputs of
    /// magnitude up to `a` (levels outside `[-a, a]` may be returned; they
    /// are ignored).
    fn switching_points(&self, a: f64) -> Vec<f64>;

    /// The describing function of an element with memory, from its switching
    /// instants, for the input `bias + a·sin θ`. Memoryless elements return
    /// `None` (the default) and are integrated through [`eval`](Self::eval).
    fn memory_describing_function(&self, _bias: f64, _a: f64) -> Option<BiasedDescribingFunction> {
        None
    }
}

impl<T: StaticNonlinearity + ?Sized> StaticNonlinearity for &T {
    fn eval(&self, x: f64) -> f64 {
        (**self).eval(x)
    }
    fn switching_points(&self, a: f64) -> Vec<f64> {
        (**self).switching_points(a)
    }
    fn memory_describing_function(&self, bias: f64, a: f64) -> Option<BiasedDescribingFunction> {
        (**self).memory_describing_function(bias, a)
    }
}

impl<T: StaticNonlinearity + ?Sized> StaticNonlinearity for Box<T> {
    fn eval(&self, x: f64) -> f64 {
        (**self).eval(x)
    }
    fn switching_points(&self, a: f64) -> Vec<f64> {
        (**self).switching_points(a)
    }
    fn memory_describing_function(&self, bias: f64, a: f64) -> Option<BiasedDescribingFunction> {
        (**self).memory_describing_function(bias, a)
    }
}

fn check_positive(name: &'static str, v: f64) -> Result<(), DescribingError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            name,
            format!("must be positive and finite, got {v}"),
        ))
    }
}

fn check_non_negative(name: &'static str, v: f64) -> Result<(), DescribingError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(
            name,
            format!("must be non-negative and finite, got {v}"),
        ))
    }
}

fn signum0(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// Ideal relay `y = m·sign(x)`. Analytic DF `4m/(πa)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Relay {
    /// Output level.
    pub m: f64,
}

impl Relay {
    /// Relay with output level `m > 0`.
    pub fn new(m: f64) -> Result<Self, DescribingError> {
        check_positive("m", m)?;
        Ok(Self { m })
    }
}

impl StaticNonlinearity for Relay {
    fn eval(&self, x: f64) -> f64 {
        self.m * signum0(x)
    }
    fn switching_points(&self, _a: f64) -> Vec<f64> {
        vec![0.0]
    }
}

/// Relay with dead zone: `y = m·sign(x)` for `|x| > d`, else 0 (`d` is the
/// dead-zone half width). Analytic DF `(4m/πa)·√(1 − (d/a)²)` for `a > d`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeadZoneRelay {
    /// Output level.
    pub m: f64,
    /// Dead-zone half width.
    pub d: f64,
}

impl DeadZoneRelay {
    /// Dead-zone relay with level `m > 0` and half width `d ≥ 0`.
    pub fn new(m: f64, d: f64) -> Result<Self, DescribingError> {
        check_positive("m", m)?;
        check_non_negative("d", d)?;
        Ok(Self { m, d })
    }

    /// Largest DF value, `2m/(πd)`, reached at `a = √2·d`.
    pub fn max_gain(&self) -> f64 {
        2.0 * self.m / (PI * self.d)
    }
}

impl StaticNonlinearity for DeadZoneRelay {
    fn eval(&self, x: f64) -> f64 {
        if x.abs() > self.d {
            self.m * signum0(x)
        } else {
            0.0
        }
    }
    fn switching_points(&self, _a: f64) -> Vec<f64> {
        vec![-self.d, self.d]
    }
}

/// Relay with hysteresis: switches to `+m` when the input rises through `+h`
/// and to `−m` when it falls through `−h`.
///
/// Its sinusoidal response is determined by the two switching instants, so
/// the DF is computed from them in closed form (it is complex: the switching
/// lags the input). [`eval`](StaticNonlinearity::eval) returns the *ascending*
/// branch (`+m` for `x ≥ h`, else `−m`); use [`next_output`](Self::next_output)
/// to simulate it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HysteresisRelay {
    /// Output level.
    pub m: f64,
    /// Hysteresis half width (switching thresholds are `±h`).
    pub h: f64,
}

impl HysteresisRelay {
    /// Hysteresis relay with level `m > 0` and half width `h ≥ 0`.
    pub fn new(m: f64, h: f64) -> Result<Self, DescribingError> {
        check_positive("m", m)?;
        check_non_negative("h", h)?;
        Ok(Self { m, h })
    }

    /// Output after reading input `x` when the previous output was
    /// `previous` (the relay's memory).
    pub fn next_output(&self, x: f64, previous: f64) -> f64 {
        if x >= self.h {
            self.m
        } else if x <= -self.h {
            -self.m
        } else {
            previous
        }
    }
}

/// Fourier coefficients of a piecewise-constant waveform over one period:
/// `segments` are `(level, θ_start, θ_end)` covering a span of 2π.
pub(crate) fn piecewise_constant_df(
    a: f64,
    segments: &[(f64, f64, f64)],
) -> BiasedDescribingFunction {
    // ∫ y·(sin θ + j cos θ) dθ over [α, β] for constant y = v.
    let mut phasor = c64::new(0.0, 0.0);
    let mut mean = 0.0;
    for &(v, alpha, beta) in segments {
        phasor += c64::new(alpha.cos() - beta.cos(), beta.sin() - alpha.sin()) * v;
        mean += v * (beta - alpha);
    }
    BiasedDescribingFunction {
        dc: mean / (2.0 * PI),
        gain: phasor / (PI * a),
    }
}

impl StaticNonlinearity for HysteresisRelay {
    fn eval(&self, x: f64) -> f64 {
        if x >= self.h {
            self.m
        } else {
            -self.m
        }
    }

    fn switching_points(&self, _a: f64) -> Vec<f64> {
        vec![-self.h, self.h]
    }

    /// Switching instants of `x = b + a·sin θ`: up at
    /// `θ↑ = asin((h − b)/a)` (rising through `+h`), down at
    /// `θ↓ = π + asin((h + b)/a)` (falling through `−h`). The output is `+m`
    /// on `[θ↑, θ↓)` and `−m` on the rest of the period; for `b = 0` this
    /// gives `N = (4m/πa)(√(1 − (h/a)²) − j·h/a)`. If the input reaches only
    /// one threshold the relay latches (DC `±m`, zero fundamental); if it
    /// reaches neither, the held state is undetermined and the DC term is
    /// reported as the mean of the two states, 0.
    fn memory_describing_function(&self, bias: f64, a: f64) -> Option<BiasedDescribingFunction> {
        let reaches_up = bias + a > self.h;
        let reaches_down = bias - a < -self.h;
        let latched = |dc: f64| BiasedDescribingFunction {
            dc,
            gain: c64::new(0.0, 0.0),
        };
        Some(match (reaches_up, reaches_down) {
            (true, true) => {
                let up = ((self.h - bias) / a).clamp(-1.0, 1.0).asin();
                let down = PI + ((self.h + bias) / a).clamp(-1.0, 1.0).asin();
                piecewise_constant_df(a, &[(self.m, up, down), (-self.m, down, up + 2.0 * PI)])
            }
            (true, false) => latched(self.m),
            (false, true) => latched(-self.m),
            (false, false) => latched(0.0),
        })
    }
}

/// Uniform mid-tread quantiser with step `q` and `levels` positive output
/// steps, saturating at `±levels·q`: `y = q·round(x/q)` clipped. It is the sum
/// of `levels` dead-zone relays of height `q` at thresholds `(k − ½)q`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quantizer {
    /// Quantisation step.
    pub q: f64,
    /// Number of positive output levels (saturation at `levels·q`).
    pub levels: usize,
}

impl Quantizer {
    /// Quantiser with step `q > 0` and `levels ≥ 1`.
    pub fn new(q: f64, levels: usize) -> Result<Self, DescribingError> {
        check_positive("q", q)?;
        if levels == 0 {
            return Err(invalid("levels", "must be at least 1"));
        }
        Ok(Self { q, levels })
    }
}

impl StaticNonlinearity for Quantizer {
    fn eval(&self, x: f64) -> f64 {
        let steps = (x.abs() / self.q + 0.5).floor().min(self.levels as f64);
        signum0(x) * steps * self.q
    }
    fn switching_points(&self, a: f64) -> Vec<f64> {
        // Only the thresholds the input can reach: `levels` may be huge.
        let reachable = ((a / self.q + 0.5).ceil().max(0.0) as usize).min(self.levels);
        (1..=reachable)
            .flat_map(|k| {
                let t = (k as f64 - 0.5) * self.q;
                [-t, t]
            })
            .collect()
    }
}

/// Saturation `y = clamp(k·x, −limit, limit)`. Analytic DF `k` for
/// `a ≤ L = limit/k`, else `(2k/π)(asin(L/a) + (L/a)√(1 − (L/a)²))`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Saturation {
    /// Linear-range slope.
    pub k: f64,
    /// Output limit.
    pub limit: f64,
}

impl Saturation {
    /// Saturation with slope `k > 0` and output limit `limit > 0`.
    pub fn new(k: f64, limit: f64) -> Result<Self, DescribingError> {
        check_positive("k", k)?;
        check_positive("limit", limit)?;
        Ok(Self { k, limit })
    }
}

impl StaticNonlinearity for Saturation {
    fn eval(&self, x: f64) -> f64 {
        (self.k * x).clamp(-self.limit, self.limit)
    }
    fn switching_points(&self, _a: f64) -> Vec<f64> {
        let corner = self.limit / self.k;
        vec![-corner, corner]
    }
}

/// Multi-level relay: the sum of dead-zone relays, `levels[i]` being the
/// output *step* added when `|x|` exceeds `thresholds[i]`:
/// `y = sign(x)·Σᵢ levels[i]·[|x| > thresholds[i]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct MultiLevelRelay {
    /// Switching thresholds (non-negative; any order).
    pub thresholds: Vec<f64>,
    /// Output step at each threshold.
    pub levels: Vec<f64>,
}

impl MultiLevelRelay {
    /// Multi-level relay; `thresholds` and `levels` must have equal lengths.
    pub fn new(thresholds: Vec<f64>, levels: Vec<f64>) -> Result<Self, DescribingError> {
        if thresholds.len() != levels.len() {
            return Err(DescribingError::DimensionMismatch {
                what: "multi-level relay levels",
                expected: format!("{} (one per threshold)", thresholds.len()),
                got: levels.len().to_string(),
            });
        }
        for &t in &thresholds {
            check_non_negative("thresholds", t)?;
        }
        if let Some(&l) = levels.iter().find(|l| !l.is_finite()) {
            return Err(invalid("levels", format!("must be finite, got {l}")));
        }
        Ok(Self { thresholds, levels })
    }
}

impl StaticNonlinearity for MultiLevelRelay {
    fn eval(&self, x: f64) -> f64 {
        let magnitude: f64 = self
            .thresholds
            .iter()
            .zip(&self.levels)
            .filter(|(t, _)| x.abs() > **t)
            .map(|(_, l)| *l)
            .sum();
        signum0(x) * magnitude
    }
    fn switching_points(&self, _a: f64) -> Vec<f64> {
        self.thresholds.iter().flat_map(|&t| [-t, t]).collect()
    }
}
