//! Describing functions of the flight-control nonlinearities and the
//! describing-function limit-cycle solver.
//!
//! # Conventions
//!
//! * The nonlinearity is driven by `x(t) = b + a·sin(ωt)` (bias `b`, usually
//!   zero). Its output's fundamental is written `y₁(t) = b₁·sin(ωt) + a₁·cos(ωt)`
//!   and the describing function (DF) is the complex gain
//!   `N(a, ω) = (b₁ + j·a₁) / a`, i.e. the phasor of the fundamental relative to
//!   the phasor of the input sine. A positive imaginary part is phase lead; the
//!   relay with hysteresis lags, so its `N` has a negative imaginary part.
//! * The loop is a negative-feedback loop made of the nonlinearity and a linear
//!   part whose frequency response is `L(jω)`; a harmonic balance (predicted
//!   limit cycle) is a solution of `1 + L(jω)·N(a, ω) = 0`.
//!
//! # Contents
//!
//! * [`StaticNonlinearity`] and the built-in elements ([`Relay`],
//!   [`DeadZoneRelay`], [`HysteresisRelay`], [`Quantizer`], [`Saturation`],
//!   [`MultiLevelRelay`]); [`describing_function`] computes `N(a)` by adaptive
//!   Gauss–Kronrod integration of the Fourier integral split at every
//!   switching instant, so discontinuities never fall inside a quadrature
//!   panel.
//! * [`SampledElement`] — a dynamic element described by a simulator of its
//!   response one sample period at a time (piecewise-constant output);
//!   [`periodic_describing_function`] computes `N(a, ω)` from its periodic
//!   steady state. [`PulseWidthModulator`] is the RCS jet modulator.
//! * The RCS jet-selection logic of the source (`Pos_Thrust3`) in
//!   [`JetSelection`], the one-axis equivalent nonlinearity [`RcsAxis`] and its
//!   pulse-modulated form [`RcsAxisPwm`], and the one-group chain
//!   [`JetGroupPwm`].
//! * [`DfTable`]: `N(a, ω)` tabulated once per sweep, bilinear in
//!   `(ln a, ln ω)`.
//! * [`find_limit_cycles`]: all harmonic-balance solutions in a region, their
//!   stability (Loeb criterion), and — when there are none — the
//!   describing-function gain and phase margins.
//!
//! # Deviation from the source
//!
//! `Pos_Thrust3` splits a front group's doubled throttle `out` over its two
//! jets as `jet₂ = out − 0.5` for `0.5 < out ≤ 1` but writes `jet₂ = 1` for
//! `out > 1`, which after the ×2 jet scaling commands the second jet at 200 %.
//! This module implements the evident intent, `jet₂ = min(out − 0.5, 0.5)`,
//! so every jet command lies in `[0, 1]` (see [`split_group_demand`]).
//!
//! # Consequences of the source logic worth knowing
//!
//! * The activation gate tests `‖in(1:3)‖`, the rotational demands only, so
//!   a pure Nz demand never fires a jet: through the jets the Nz axis is
//!   identically zero ([`RcsAxis`] with axis 3).
//! * With proportional jets the level split is exact bookkeeping — a group's
//!   jets sum to `min(out, 1)` — so without modulation the jets act as a
//!   per-group saturation, not a quantiser. Levels appear when jets are
//!   on/off ([`JetModel::OnOff`]) or modulated: each jet's modulator dead
//!   band leaves a flat of width `0.1/n` in `out` at the start of every jet's
//!   slice.
//! * Positive-only firing at twice the demand has the same fundamental as
//!   the linear path (see [`RcsAxis`]), but groups that are not mirror
//!   images of each other put a DC term on the axis during an oscillation;
//!   [`biased_describing_function`] and [`PeriodicDfOptions::bias`] give the
//!   DF about such an operating point.
//! * The modulator DF includes the sample-and-hold of the demand at the
//!   frame rate (about half a period of lag); a loop model `L` that already
//!   contains the frame delay counts it twice.

mod jets;
mod limit_cycle;
mod nonlinearity;
mod pwm;
mod quadrature;
mod sampled;
mod static_df;
mod table;

pub use jets::{
    jets_in_group, split_group_demand, JetGroupPwm, JetModel, JetSelection, RcsAxis, RcsAxisPwm,
    AXIS_COUNT, DEFAULT_ACTIVATION_THRESHOLD, GROUP_COUNT, JET_THRUST_LBF, MAX_JETS_PER_GROUP,
    REAR_GROUP_COUNT,
};
pub use limit_cycle::{
    find_limit_cycles, find_limit_cycles_polished, find_limit_cycles_with_scan, scan_nodes,
    LimitCycle, LimitCycleOptions, LimitCycleResult, ScanDf, BLOCK_NEGATIVE_REAL, BLOCK_STARTS,
    BLOCK_UNIT_CIRCLE,
};
pub use nonlinearity::{
    DeadZoneRelay, HysteresisRelay, MultiLevelRelay, Quantizer, Relay, Saturation,
    StaticNonlinearity,
};
pub use pwm::{PulseWidthModulator, DEFAULT_MIN_ON_TIME_S, DEFAULT_PWM_PERIOD_S};
pub use sampled::{
    periodic_describing_function, PeriodicDfOptions, Pulse, SampledElement, SamplingPhase,
};
pub use static_df::{
    biased_describing_function, describing_function, try_describing_function,
    BiasedDescribingFunction, QuadratureOptions,
};
pub use table::{log_spaced, DfTable};

/// Errors of the describing-function computations.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DescribingError {
    /// A describing function needs a positive, finite input amplitude.
    #[error("input amplitude must be positive and finite, got {0}")]
    InvalidAmplitude(f64),
    /// A frequency-dependent describing function needs a positive, finite
    /// frequency.
    #[error("frequency must be positive and finite, got {0} rad/s")]
    InvalidFrequency(f64),
    /// A model or option parameter is out of its domain.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter {
        /// Parameter name as it appears in the API.
        name: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A matrix or table does not have the expected shape.
    #[error("{what}: expected {expected}, got {got}")]
    DimensionMismatch {
        /// Which input.
        what: &'static str,
        /// Expected shape.
        expected: String,
        /// Actual shape.
        got: String,
    },
    /// A nonlinearity, simulator or transfer function produced NaN or ±∞.
    #[error("non-finite value while {0}")]
    NonFinite(&'static str),
    /// The adaptive quadrature exhausted its panel budget before meeting the
    /// tolerance (a discontinuity missing from `switching_points`, or an
    /// unbounded integrand).
    #[error("quadrature did not converge (error estimate {error:e} > tolerance {tolerance:e})")]
    QuadratureNotConverged {
        /// Final error estimate.
        error: f64,
        /// Requested absolute tolerance.
        tolerance: f64,
    },
}

pub(crate) fn invalid(name: &'static str, reason: impl Into<String>) -> DescribingError {
    DescribingError::InvalidParameter {
        name,
        reason: reason.into(),
    }
}
