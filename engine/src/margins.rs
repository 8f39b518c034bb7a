//! Loop-at-a-time stability margins of a SISO loop from its frequency response.
//!
//! # Convention
//!
//! The loop is closed with **negative** feedback through the loop transfer `L(s)`, so the
//! closed loop is critically stable where `L(jω) = −1`. The caller supplies `L` as a closure
//! `ω [rad/s] → L(jω)`; for the analysed vehicle one evaluation is a solve of a 175-state
//! system, so this module is built around spending as few evaluations as possible: the
//! caller's sorted frequency grid is scanned exactly once and only the brackets that contain
//! (or may hide) a crossing are refined.
//!
//! # Definitions
//!
//! * **Gain crossover**: a frequency where `|L(jω)| = 1`. Its margin is the phase margin
//!   `PM = 180° + arg L(jω)`, wrapped to `(−180°, 180°]`. A negative PM is reported as such
//!   (the Nyquist locus passes the unit circle on the wrong side of `−1`).
//! * **Phase crossover**: a frequency where `L(jω)` crosses the negative real axis, i.e.
//!   `Im L` changes sign while `Re L < 0`. No phase unwrapping is involved: the test uses the
//!   real and imaginary parts only. Its margin is the gain margin `GM = −20·log10|L(jω)|` dB:
//!   the gain factor (in dB) that would put the locus through `−1` at that frequency. A
//!   positive GM is a gain *increase* that destabilises; a negative GM is a gain *reduction*
//!   that destabilises (conditionally stable loops, where the locus crosses the negative real
//!   axis outside the unit circle).
//! * **Delay margin**: for each gain crossover `i`, the pure delay that rotates the locus
//!   through `−1` there is `τ_i = PM_i / ω_i`, with `PM_i` taken in `[0°, 360°)` (a delay only
//!   adds phase lag) and converted to radians. The delay margin is the smallest `τ_i`.
//! * **Flex gain margin**: `−(peak |L| in dB)` over a caller-given flex band, i.e. how far the
//!   structural-mode peaks stay below 0 dB (gain stabilisation). Negative when a peak pokes
//!   above 0 dB.
//!
//! # Missing margins
//!
//! A margin that does not exist is `None`. The Parquet layer maps these as appropriate for the
//! column: no phase crossover with `|L| ≤ 1` means an infinite upper gain margin (`+∞`; a
//! crossover with `|L| = 1` exactly counts as an upper margin of 0 dB), no phase crossover with
//! `|L| > 1` means there is no lower gain margin (`null` — the loop is not conditionally
//! stable; `−∞` if a column needs a number), no gain crossover means no phase or delay margin
//! (`null`: the loop gain never reaches 1 on the grid), and no flex band, or none that could be
//! evaluated, means a `null` flex margin.
//!
//! # Algorithm
//!
//! 1. Scan the grid once. Grid frequencies that are not finite and positive, and grid points
//!    where `L(jω)` is not finite (a pole on the imaginary axis), are skipped; neighbouring
//!    valid points then form the bracket.
//! 2. A crossing that falls exactly on a grid point (`|L| == 1` or `Im L == 0` with `Re L < 0`
//!    to the last bit) is reported at that point; a run of consecutive exact hits is reported
//!    once.
//! 3. Each bracket `[ω_k, ω_{k+1}]` where `ln|L|` changes sign (gain) or `Im L` changes sign
//!    with `Re L < 0` at one of its ends (phase) is refined with Brent's method (inverse
//!    quadratic interpolation / secant, safeguarded by bisection) in `ln ω`, to `rel_tol`
//!    relative in frequency, started from the inverse cubic through the grid samples around
//!    the bracket. Phase roots are sought on `sin arg(−L) = −Im L/|L|`, which is smooth across
//!    the whole real axis; a root is accepted only if the residual there is small and
//!    `Re L < 0`, which rejects positive-axis crossings and sign flips through an axis pole;
//!    once both ends of the bracket lie right of the imaginary axis, less than a quarter turn
//!    apart, it is a positive-axis crossing and is given up there.
//! 4. **Close pairs that the grid misses.** Two crossings between the same two grid points do
//!    not change the sign at the grid, e.g. a lightly damped resonance whose peak barely
//!    exceeds 0 dB between grid points, or a locus grazing the negative real axis. At every
//!    interior grid local maximum of `|L|` below 0 dB (local minimum above 0 dB), and every
//!    grid local minimum of the angle `|arg(−L)|` with `Re L < 0` and no sign change, the
//!    extremum is located by Brent's golden-section/parabolic search over the two adjacent
//!    grid intervals. The search stops as soon as one evaluation crosses; the two
//!    sub-brackets on either side are then refined as in step 3. Only extrema within
//!    [`MarginOptions::extremum_window_db`] / [`MarginOptions::extremum_window_deg`] of
//!    crossing are searched, to bound the cost on loops with many structural modes, and of
//!    those only the ones a local model does not clear: a constant plus one pole through the
//!    extremum's sample and its neighbours, checked against the samples next out, whose own
//!    extremum stays 0.05 (neper or radian) plus four times that error from crossing is not
//!    searched (see `LocalModel`).
//!    This cannot find a peak the grid does not come near at all; use [`analysis_grid`] to
//!    cluster points around lightly damped poles and zeros so that it always does.
//! 5. Flex band peak: the largest `|L|` over the grid points inside the band and at both band
//!    edges, with the largest few local maxima refined by the same golden/parabolic search
//!    (reusing the searches of step 4 where they coincide, and skipping a maximum whose local
//!    model bounds it below the best peak found).
//!
//! Cost, on top of one evaluation per valid grid point: typically 2–4 evaluations per refined
//! crossing (Brent converges superlinearly from the interpolated start, and stops when the
//! secant through its last two iterates puts the root within `rel_tol` of the latest, or
//! where that secant's own root is within `rel_tol` by its error bound), 6–8 per searched
//! extremum, two for the flex band edges, and up to ~30 for a bracket that straddles an axis
//! pole and is rejected (bisection onto the discontinuity). For example, a 389-point grid of a loop with twelve lightly damped
//! structural dipoles and 17 crossings takes 81 extra evaluations
//! (`many_mode_loop_matches_brute_force`).

use faer::c64;

use crate::linalg::cabs1;

/// Iteration cap for a bracketed root refinement. Brent's method never needs more than
/// about `log2(bracket / tol)²` steps; this only guards against pathological data.
const MAX_ROOT_ITERATIONS: usize = 100;

/// Iteration cap for an extremum search.
const MAX_EXTREMUM_ITERATIONS: usize = 60;

/// The hidden-pair screen (see [`LocalModel`]): a candidate extremum is not searched when its
/// local model keeps the objective above `SCREEN_CLEARANCE + SCREEN_ERROR_FACTOR · e` over
/// both grid intervals around it, `e` the model's relative error at the samples next out
/// (the objective is ln|L| or an angle in radians, so 0.05 is 0.43 dB or 2.9°), and only when
/// `e ≤ SCREEN_MAX_ERROR`.
const SCREEN_CLEARANCE: f64 = 0.05;
const SCREEN_ERROR_FACTOR: f64 = 4.0;
const SCREEN_MAX_ERROR: f64 = 0.05;
/// Samples of the model across the two intervals (before a golden-section polish).
const SCREEN_POINTS: usize = 64;
/// Golden-section steps that polish the best of those samples.
const SCREEN_POLISH_STEPS: usize = 24;

/// Location tolerance of an extremum search in `ln ω`. What the searches need is the
/// extremum's *value*, which is accurate to `½·f''·tol²`: about a resonance peak of damping ζ,
/// `ln|L| ≈ −½·ln(1 + (x − x₀)²/ζ²)` has `f'' = 1/ζ²`, so at ζ = 5·10⁻⁴ (a tenth of the
/// lightest flex damping) the peak is off by 2·10⁻⁶ neper (2·10⁻⁵ dB), far inside the
/// margins' 0.05 dB, and a peak hiding a crossing pair is missed only if it rises above
/// 0 dB by less than that. A tighter tolerance would cost 2–3 more evaluations per search.
const EXTREMUM_LN_W_TOL: f64 = 1e-6;

/// Largest residual (`ln|L|`, or the angle from the negative real axis in radians) at which a
/// converged bracket is accepted as a genuine root. A true root has a residual of order
/// slope × `rel_tol`; a sign flip through a discontinuity (an axis pole, or the `±π` jump of
/// `arg(−L)` on the positive real axis) leaves a residual of order one.
const ROOT_ACCEPT_RESIDUAL: f64 = 1e-2;

/// Longest step, in `ln ω`, over which [`refine_root`] trusts the secant through its last two
/// iterates to estimate the distance to the root (see there). The secant slope's relative
/// error is about `|f''/2f'|·step`; even at a ζ = 0.005 resonance, where `|f''/f'|` reaches
/// ~1/ζ = 200, that is 1 % at this span, and the estimate is used only to decide whether the
/// remaining error is below a tolerance of 1e-9.
const SECANT_ACCEPT_SPAN: f64 = 1e-4;

/// Bound on the residual's `|f''/2f'|` (in `ln ω`) that [`refine_root`] assumes when it takes
/// the secant's root without evaluating L there: a ζ = 0.005 resonance reaches about 1/ζ = 200
/// in `|f''/f'|` (see [`SECANT_ACCEPT_SPAN`]), so the secant's root is accepted only where
/// even that curvature would keep its error within the tolerance.
const SECANT_MAX_CURVATURE: f64 = 100.0;

/// `(3 − √5) / 2`, the golden-section fraction.
const GOLDEN_FRACTION: f64 = 0.381_966_011_250_105_1;

/// Damping ratio below which [`analysis_grid`] clusters points around a pole or zero. Above
/// it the resonance is broad enough for the log-spaced part of the grid.
pub const LIGHT_DAMPING_LIMIT: f64 = 0.1;

/// Floor on the damping ratio used to space clustered points, so that an undamped (axis)
/// pole still gets distinct points around it rather than many copies of `ωn`.
const MIN_CLUSTER_DAMPING: f64 = 1e-6;

/// Offsets, in units of `ζ·ωn`, of the points [`analysis_grid`] places on each side of a
/// lightly damped pole or zero. For a second-order mode, `|H| ≈ 1/(2ζ·√(1+u²))` with
/// `ω = ωn·(1 + u·ζ)`, so these cover the peak, the half-power points (`u = ±1`) and the
/// skirt out to where the log grid takes over, with at most ~18° of mode phase between
/// neighbouring points. A peak exceeding 0 dB by as little as ~0.3% (crossings at
/// `|u| ≈ 0.08`, i.e. 0.1% apart in frequency for ζ = 0.005) has its crossings on either side
/// of the point at `ωn` itself; smaller excursions are found by the extremum search.
const CLUSTER_OFFSETS: [f64; 6] = [0.25, 0.5, 1.0, 2.0, 4.0, 8.0];

/// Which kind of crossing a [`Crossover`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CrossoverKind {
    /// `|L(jω)| = 1`; the margin is a phase margin in degrees.
    Gain,
    /// `L(jω)` crosses the negative real axis; the margin is a gain margin in dB.
    Phase,
}

/// One gain or phase crossover of the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crossover {
    /// Gain or phase crossover; decides what `margin` means.
    pub kind: CrossoverKind,
    /// Crossover frequency, rad/s.
    pub freq_rad_s: f64,
    /// For [`CrossoverKind::Gain`]: the phase margin in degrees at that crossover,
    /// `180° + arg L` wrapped to `(−180°, 180°]`. For [`CrossoverKind::Phase`]: the gain
    /// margin in dB, `−20·log10|L|`.
    pub margin: f64,
}

/// Loop-at-a-time margins of one loop. See the module documentation for the definitions and
/// for how `None` is to be read.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LoopMargins {
    /// The negative-dB gain margin closest to 0 dB: the smallest gain *reduction* that
    /// destabilises (phase crossovers with `|L| > 1`). `None` unless conditionally stable.
    pub gm_low_db: Option<f64>,
    /// Frequency of the phase crossover giving `gm_low_db`, rad/s.
    pub gm_low_freq_rad_s: Option<f64>,
    /// The smallest non-negative gain margin (phase crossovers with `|L| ≤ 1`). `None` means
    /// infinite: no gain increase makes the locus pass through −1.
    pub gm_high_db: Option<f64>,
    /// Frequency of the phase crossover giving `gm_high_db`, rad/s.
    pub gm_high_freq_rad_s: Option<f64>,
    /// The phase margin of smallest magnitude over all gain crossovers, with its sign.
    pub pm_deg: Option<f64>,
    /// Frequency of the gain crossover giving `pm_deg`, rad/s.
    pub pm_freq_rad_s: Option<f64>,
    /// Delay margin in seconds: the smallest `PM_i (in [0°, 360°), as radians) / ω_i`.
    pub dm_s: Option<f64>,
    /// `−(peak |L| in dB)` over the flex band, if a band was given.
    pub flex_gm_db: Option<f64>,
    /// Frequency of that flex-band peak.
    pub flex_peak_freq_rad_s: Option<f64>,
    /// Every gain and phase crossover found, sorted by frequency.
    pub crossovers: Vec<Crossover>,
    /// Number of times `L` was evaluated, grid scan included.
    pub evaluations: usize,
}

/// Tuning of [`loop_margins`].
#[derive(Debug, Clone, PartialEq)]
pub struct MarginOptions {
    /// `(ω_low, ω_high)` in rad/s over which to report the flex peak; `None` for no flex
    /// margin.
    pub flex_band_rad_s: Option<(f64, f64)>,
    /// Relative tolerance on crossover frequencies (default 1e-9).
    pub rel_tol: f64,
    /// Grid local maxima of `|L|` below 0 dB (minima above 0 dB) are searched for a hidden
    /// pair of gain crossovers only if they are within this many dB of 0 dB (default 20).
    /// `f64::INFINITY` searches every extremum; `0` disables the search.
    pub extremum_window_db: f64,
    /// Grid local minima of the angle between `L` and the negative real axis are searched for
    /// a hidden pair of phase crossovers only if that angle is at most this many degrees
    /// (default 45). `0` disables the search.
    pub extremum_window_deg: f64,
    /// How many of the largest grid local maxima inside the flex band are refined (default 3).
    pub flex_refine_count: usize,
}

impl Default for MarginOptions {
    fn default() -> Self {
        Self {
            flex_band_rad_s: None,
            rel_tol: 1e-9,
            extremum_window_db: 20.0,
            extremum_window_deg: 45.0,
            flex_refine_count: 3,
        }
    }
}

/// One evaluated frequency point. `x = ln ω` is the coordinate every refinement works in:
/// loop responses are close to polynomial in `ln ω` between break frequencies, and a tolerance
/// on `x` is a relative tolerance on `ω`.
#[derive(Debug, Clone, Copy)]
struct Point {
    x: f64,
    w: f64,
    l: c64,
}

impl Point {
    /// `ln|L|`, clamped so that an exact zero of `L` stays a (very small) finite gain rather
    /// than poisoning the interpolation with `−∞`.
    fn log_mag(&self) -> f64 {
        // ½·ln|L|² where |L|² can neither overflow nor underflow: no `hypot` (the searches
        // take this at every sample they look at).
        let m2 = self.l.norm_sqr();
        if m2 > 1e-290 && m2 < 1e290 {
            0.5 * m2.ln()
        } else {
            self.l.norm().max(f64::MIN_POSITIVE).ln()
        }
    }

    /// `arg(−L)` in `(−π, π]`: the angle of the locus from the negative real axis. Zero exactly
    /// at a phase crossover, signed like `−Im L`, continuous across the negative real axis.
    fn angle_from_negative_axis(&self) -> f64 {
        (-self.l.im).atan2(-self.l.re)
    }

    /// `180° + arg L`, wrapped to `(−180°, 180°]`.
    fn phase_margin_deg(&self) -> f64 {
        let pm = 180.0 + self.l.im.atan2(self.l.re).to_degrees();
        if pm > 180.0 {
            pm - 360.0
        } else {
            pm
        }
    }

    fn gain_margin_db(&self) -> f64 {
        -20.0 * self.l.norm().log10()
    }
}

/// The expensive loop transfer, with an evaluation counter.
struct Probe<'a> {
    l: &'a mut dyn FnMut(f64) -> c64,
    evaluations: usize,
}

impl Probe<'_> {
    /// `L` at `ω = e^x`, or `None` where it is not finite (or `ω` is not a usable frequency).
    fn at_ln(&mut self, x: f64) -> Option<Point> {
        self.eval(x, x.exp())
    }

    /// `L` at grid frequency `w`, evaluated at `w` exactly (not at `exp(ln w)`).
    fn at(&mut self, w: f64) -> Option<Point> {
        self.eval(w.ln(), w)
    }

    fn eval(&mut self, x: f64, w: f64) -> Option<Point> {
        if !(w.is_finite() && w > 0.0) {
            return None;
        }
        self.evaluations += 1;
        let l = (self.l)(w);
        (l.re.is_finite() && l.im.is_finite()).then_some(Point { x, w, l })
    }
}

/// The crossing condition being refined.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Criterion {
    /// Root of `ln|L|`.
    Gain,
    /// Root of `arg(−L)`.
    Phase,
}

impl Criterion {
    fn kind(self) -> CrossoverKind {
        match self {
            Criterion::Gain => CrossoverKind::Gain,
            Criterion::Phase => CrossoverKind::Phase,
        }
    }

    /// What a crossing of this kind zeroes: `ln|L|`, or `sin arg(−L) = −Im L/|L|`. The sine
    /// is zero on the whole real axis and smooth across it, so a bracket whose end points lie
    /// either side of the *positive* real axis converges (to a root that
    /// [`accepts`](Self::accepts) then rejects) as fast as a genuine one, where `arg(−L)`
    /// itself would jump there by 2π and leave the search to bisect down to the jump.
    fn residual(self, p: &Point) -> f64 {
        match self {
            Criterion::Gain => p.log_mag(),
            Criterion::Phase => -p.l.im / p.l.norm(),
        }
    }

    /// Whether a converged point is a genuine crossing of this kind (see
    /// [`ROOT_ACCEPT_RESIDUAL`]).
    fn accepts(self, p: &Point) -> bool {
        let small = self.residual(p).abs() <= ROOT_ACCEPT_RESIDUAL;
        match self {
            Criterion::Gain => small,
            Criterion::Phase => small && p.l.re < 0.0,
        }
    }

    fn crossover(self, p: &Point) -> Crossover {
        let margin = match self {
            Criterion::Gain => p.phase_margin_deg(),
            Criterion::Phase => p.gain_margin_db(),
        };
        Crossover {
            kind: self.kind(),
            freq_rad_s: p.w,
            margin,
        }
    }
}

/// Computes the loop-at-a-time margins of `l` (see the module documentation).
///
/// `grid` should be sorted ascending (an unsorted grid is sorted first, at no evaluation
/// cost); non-finite or non-positive entries are ignored. Never panics: degenerate input
/// (empty grid, `L` non-finite everywhere) gives all-`None` margins.
pub fn loop_margins(
    l: &mut dyn FnMut(f64) -> c64,
    grid: &[f64],
    opts: &MarginOptions,
) -> LoopMargins {
    let mut probe = Probe { l, evaluations: 0 };
    let mut freqs: Vec<f64> = grid
        .iter()
        .copied()
        .filter(|w| w.is_finite() && *w > 0.0)
        .collect();
    if freqs.windows(2).any(|pair| pair[0] > pair[1]) {
        freqs.sort_by(f64::total_cmp);
    }
    freqs.dedup();
    // Sized up front: a filtered collect would grow (and copy) the vector ten times over.
    let mut samples: Vec<Point> = Vec::with_capacity(freqs.len());
    samples.extend(freqs.iter().filter_map(|&w| probe.at(w)));
    margins_from_samples(probe, &samples, opts)
}

/// L(jω) of one loop on a frequency grid, already evaluated: `w` strictly ascending, finite
/// and positive, `ln_w[k] = ln w[k]`, `l[k] = L(j·w[k])`. The caller that analyses many loops
/// on one grid evaluates them together and shares `w` and `ln_w`.
#[derive(Debug, Clone, Copy)]
pub struct GridResponse<'a> {
    pub w: &'a [f64],
    pub ln_w: &'a [f64],
    pub l: &'a [c64],
}

/// [`loop_margins`] with the grid scan already evaluated (`grid`), `l` called only for the
/// refinements. The same result as `loop_margins(l, grid.w, opts)` when `l` agrees with
/// `grid.l`; `evaluations` counts the grid points as evaluations. A grid that is not strictly
/// ascending, finite and positive is rejected (panics): it is the caller's contract.
pub fn loop_margins_on_grid(
    grid: GridResponse<'_>,
    l: &mut dyn FnMut(f64) -> c64,
    opts: &MarginOptions,
) -> LoopMargins {
    let GridResponse { w, ln_w, l: values } = grid;
    assert!(
        w.len() == ln_w.len() && w.len() == values.len(),
        "one ln ω and one L per grid frequency"
    );
    assert!(
        w.first().is_none_or(|&w0| w0.is_finite() && w0 > 0.0)
            && w.windows(2).all(|p| p[0] < p[1] && p[1].is_finite()),
        "grid frequencies strictly ascending, finite and positive"
    );
    let mut samples: Vec<Point> = Vec::with_capacity(w.len());
    samples.extend(
        (w.iter().zip(ln_w).zip(values))
            .filter(|(_, l)| l.re.is_finite() && l.im.is_finite())
            .map(|((&w, &x), &l)| Point { x, w, l }),
    );
    let probe = Probe {
        l,
        evaluations: w.len(),
    };
    margins_from_samples(probe, &samples, opts)
}

/// The margins from the valid grid samples (ascending): the scan, the refinements and the
/// flex-band peak.
fn margins_from_samples(
    mut probe: Probe<'_>,
    samples: &[Point],
    opts: &MarginOptions,
) -> LoopMargins {
    let ln_w_tol = if opts.rel_tol.is_finite() && opts.rel_tol > 0.0 {
        opts.rel_tol.max(4.0 * f64::EPSILON)
    } else {
        MarginOptions::default().rel_tol
    };
    let mag2: Vec<f64> = samples.iter().map(|p| p.l.norm_sqr()).collect();
    let mut scan = Scan {
        probe: &mut probe,
        samples,
        magnitude: MagnitudeKeys::of(samples, &mag2),
        ln_w_tol,
        crossovers: Vec::new(),
        gain_peaks: Vec::new(),
    };
    scan.gain_crossovers(opts.extremum_window_db);
    scan.phase_crossovers(opts.extremum_window_deg);
    let Scan {
        mut crossovers,
        gain_peaks,
        magnitude,
        ..
    } = scan;

    let flex_peak = opts.flex_band_rad_s.and_then(|band| {
        flex_band_peak(
            &mut probe,
            samples,
            &magnitude,
            band,
            opts.flex_refine_count,
            &gain_peaks,
        )
    });

    crossovers.sort_by(|a, b| a.freq_rad_s.total_cmp(&b.freq_rad_s));
    summarise(crossovers, flex_peak, probe.evaluations)
}

/// Per-sample keys that order the samples as `ln|L|` does, compared with `unit` (the key of
/// `|L| = 1`), without a logarithm per sample: `|L|²` when every sample's square is a normal
/// number (always, for a loop gain between 1e-145 and 1e145), else `ln|L|` itself.
struct MagnitudeKeys {
    keys: Vec<f64>,
    /// `true`: the keys are `|L|²`.
    squared: bool,
}

impl MagnitudeKeys {
    fn of(samples: &[Point], mag2: &[f64]) -> MagnitudeKeys {
        if mag2.iter().all(|&m| (1e-290..1e290).contains(&m)) {
            MagnitudeKeys {
                keys: mag2.to_vec(),
                squared: true,
            }
        } else {
            MagnitudeKeys {
                keys: samples.iter().map(Point::log_mag).collect(),
                squared: false,
            }
        }
    }

    /// The key of `|L| = 1`.
    fn unit(&self) -> f64 {
        if self.squared {
            1.0
        } else {
            0.0
        }
    }

    /// The key of `ln|L| = x`.
    fn of_ln(&self, x: f64) -> f64 {
        if self.squared {
            (2.0 * x).exp()
        } else {
            x
        }
    }
}

/// A local model of the loop around a grid sample: a constant plus one pole,
/// L(jω) ≈ (a₀ + a₁·s)/(1 + b₁·s) with s = jω/ω_k, through the sample and its two
/// neighbours. Near a lightly damped resonance this is the loop's own form (the mode's pole
/// and a slowly varying rest), so it interpolates the two intervals closely; its error at the
/// next samples out measures how far it can be trusted. The hidden-pair search uses it to
/// skip candidates that cannot reach a crossing: 71 of the 77 of the nominal Shuttle (rigid
/// and full models), whose exact searches had moved the grid's extremum by at most 0.25° or
/// 0.03 dB, while the model's extremum was within 0.002 (ln|L| or radians) of theirs. The
/// flex-band peak uses it, with the same margin, to skip maxima that cannot be the peak.
#[derive(Debug, Clone, Copy)]
struct LocalModel {
    wk: f64,
    a0: c64,
    a1: c64,
    b1: c64,
}

impl LocalModel {
    /// The model through three samples (`None` if they do not determine one).
    fn through(p: [&Point; 3], wk: f64) -> Option<LocalModel> {
        let one = c64::new(1.0, 0.0);
        // Rows [1, s, −s·L | L] of a₀ + a₁·s − b₁·s·L = L; Gauss–Jordan, partial pivoting.
        let mut m = [[c64::new(0.0, 0.0); 4]; 3];
        for (row, q) in m.iter_mut().zip(p) {
            let s = c64::new(0.0, q.w / wk);
            *row = [one, s, -s * q.l, q.l];
        }
        for col in 0..3 {
            let pivot = (col..3).max_by(|&a, &b| cabs1(m[a][col]).total_cmp(&cabs1(m[b][col])))?;
            m.swap(col, pivot);
            let d = m[col][col];
            if !(cabs1(d) > 0.0 && cabs1(d).is_finite()) {
                return None;
            }
            let pivot_row = m[col];
            for (_, row) in m.iter_mut().enumerate().filter(|(r, _)| *r != col) {
                let f = row[col] / d;
                for (x, &v) in row.iter_mut().zip(&pivot_row).skip(col) {
                    *x -= f * v;
                }
            }
        }
        let [a0, a1, b1] = [0, 1, 2].map(|r| m[r][3] / m[r][r]);
        [a0, a1, b1]
            .iter()
            .all(|z| z.re.is_finite() && z.im.is_finite())
            .then_some(LocalModel { wk, a0, a1, b1 })
    }

    fn at(&self, w: f64) -> c64 {
        let s = c64::new(0.0, w / self.wk);
        (self.a0 + self.a1 * s) / (c64::new(1.0, 0.0) + self.b1 * s)
    }

    /// The smallest `objective` of the model over `ln ω ∈ [xa, xb]`: sampled, at the model's
    /// pole frequency (where a sharp peak could fall between samples), then polished by golden
    /// section around the best point. On the jω axis the model traces one circle, so the
    /// objective has one minimum there. NaN counts as −∞ (nothing is screened out).
    fn lowest(&self, xa: f64, xb: f64, objective: &dyn Fn(&Point) -> f64) -> f64 {
        let value = |x: f64| {
            let w = x.exp();
            let v = objective(&Point {
                x,
                w,
                l: self.at(w),
            });
            if v.is_nan() {
                f64::NEG_INFINITY
            } else {
                v
            }
        };
        let step = (xb - xa) / SCREEN_POINTS as f64;
        let mut best = (xa, value(xa));
        let consider = |x: f64, best: &mut (f64, f64)| {
            let v = value(x);
            if v < best.1 {
                *best = (x, v);
            }
        };
        for i in 1..=SCREEN_POINTS {
            consider(xa + step * i as f64, &mut best);
        }
        let pole_w = (-1.0 / self.b1).im * self.wk;
        if pole_w > 0.0 && (pole_w.ln() - 0.5 * (xa + xb)).abs() < 0.5 * (xb - xa) {
            consider(pole_w.ln(), &mut best);
        }
        // Golden section on [a, b] with interior points u < v: keep the side of the lower
        // one, whose point is then an interior point of the new bracket (one evaluation per
        // step). 24 steps narrow the bracket of two sample steps to ~1e-5 of it.
        let (mut a, mut b) = ((best.0 - step).max(xa), (best.0 + step).min(xb));
        let (mut u, mut v) = (a + GOLDEN_FRACTION * (b - a), b - GOLDEN_FRACTION * (b - a));
        let (mut fu, mut fv) = (value(u), value(v));
        for _ in 0..SCREEN_POLISH_STEPS {
            if fu < fv {
                (b, v, fv) = (v, u, fu);
                u = a + GOLDEN_FRACTION * (b - a);
                fu = value(u);
            } else {
                (a, u, fu) = (u, v, fv);
                v = b - GOLDEN_FRACTION * (b - a);
                fv = value(v);
            }
        }
        best.1.min(fu).min(fv)
    }
}

/// A lower bound, by the local model around interior sample k (see [`LocalModel`]), on
/// `objective` over the two grid intervals around k: the model's smallest value less
/// `SCREEN_ERROR_FACTOR` times its relative error at the samples next out. `None` where the
/// model cannot be built or validated, or its error exceeds `SCREEN_MAX_ERROR`.
fn lowest_by_model(samples: &[Point], k: usize, objective: &dyn Fn(&Point) -> f64) -> Option<f64> {
    let (left, mid, right) = (&samples[k - 1], &samples[k], &samples[k + 1]);
    let model = LocalModel::through([left, mid, right], mid.w)?;
    let mut error = f64::NEG_INFINITY;
    for q in [k.checked_sub(2), Some(k + 2)]
        .into_iter()
        .flatten()
        .filter_map(|j| samples.get(j))
    {
        error = error.max((model.at(q.w) - q.l).norm() / q.l.norm());
    }
    // No validation sample, or a NaN error: no bound.
    (0.0..=SCREEN_MAX_ERROR)
        .contains(&error)
        .then(|| model.lowest(left.x, right.x, objective) - SCREEN_ERROR_FACTOR * error)
}

/// State of one pass over the scanned grid.
struct Scan<'p, 'l, 's> {
    probe: &'p mut Probe<'l>,
    samples: &'s [Point],
    magnitude: MagnitudeKeys,
    ln_w_tol: f64,
    crossovers: Vec<Crossover>,
    /// Converged `|L|` maxima found while looking for hidden gain crossovers, keyed by the
    /// grid sample index they were searched around; the flex-band peak reuses them.
    gain_peaks: Vec<(usize, Point)>,
}

impl Scan<'_, '_, '_> {
    fn gain_crossovers(&mut self, window_db: f64) {
        let samples = self.samples;
        // The scan compares keys ordered as ln|L| (see `MagnitudeKeys`); the logarithm itself
        // is taken only around a bracket, for its root estimate.
        let f = std::mem::take(&mut self.magnitude.keys);
        let unit = self.magnitude.unit();
        self.exact_hits(Criterion::Gain, |k| f[k] == unit);
        for k in 1..samples.len() {
            if (f[k - 1] < unit && f[k] > unit) || (f[k - 1] > unit && f[k] < unit) {
                let guess = grid_root_estimate(|m| samples[m].log_mag(), samples, k);
                self.refine(Criterion::Gain, samples[k - 1], samples[k], guess);
            }
        }

        // Hidden pairs: a resonance peak (or notch) that crosses 0 dB and back between grid
        // points leaves no sign change at the grid.
        let window = if window_db.is_nan() {
            0.0
        } else {
            window_db * std::f64::consts::LN_10 / 20.0
        };
        let (peak_floor, dip_ceiling) =
            (self.magnitude.of_ln(-window), self.magnitude.of_ln(window));
        for k in 1..samples.len().saturating_sub(1) {
            let (before, here, after) = (f[k - 1], f[k], f[k + 1]);
            let peak_below = here < unit && here > before && here >= after && here >= peak_floor;
            let dip_above = here > unit && here < before && here <= after && here <= dip_ceiling;
            if !(peak_below || dip_above) {
                continue;
            }
            // Minimise −ln|L| for a peak, ln|L| for a dip; in both cases the objective is
            // positive at the grid and a non-positive value means the crossing was reached.
            let sign = if peak_below { -1.0 } else { 1.0 };
            let objective = move |p: &Point| sign * p.log_mag();
            let converged = self.hidden_pair(Criterion::Gain, k, &objective);
            if let (true, Some(peak)) = (peak_below, converged) {
                self.gain_peaks.push((k, peak));
            }
        }
        self.magnitude.keys = f;
    }

    fn phase_crossovers(&mut self, window_deg: f64) {
        let samples = self.samples;
        let on_negative_axis = |p: &Point| p.l.im == 0.0 && p.l.re < 0.0;
        self.exact_hits(Criterion::Phase, |k| on_negative_axis(&samples[k]));
        for k in 1..samples.len() {
            let (a, b) = (&samples[k - 1], &samples[k]);
            if a.l.im * b.l.im < 0.0 && (a.l.re < 0.0 || b.l.re < 0.0) {
                let residual = |m: usize| Criterion::Phase.residual(&samples[m]);
                let guess = grid_root_estimate(residual, samples, k);
                self.refine(Criterion::Phase, *a, *b, guess);
            }
        }

        // Hidden pairs: the locus grazing the negative real axis, crossing it twice between
        // grid points, shows as a local minimum of its angle from the axis.
        let window = if window_deg.is_nan() {
            0.0
        } else {
            window_deg.to_radians()
        };
        // |arg(−L)| is compared through tan(|arg(−L)|/2) = |Im L|/(|L| − Re L), which is
        // monotone in it on [0, π) and free of cancellation where Re L < 0 (the only samples
        // that can start a search): no arctangent per sample.
        let window_key = if window >= std::f64::consts::PI {
            f64::INFINITY
        } else {
            (0.5 * window).tan()
        };
        let magnitude = &self.magnitude;
        let half_angle: Vec<f64> = samples
            .iter()
            .zip(&magnitude.keys)
            .map(|(p, &key)| {
                let norm = if magnitude.squared {
                    key.sqrt()
                } else {
                    p.l.norm()
                };
                // (|L| − Re)(|L| + Re) = Im²: the form without cancellation on each side.
                if p.l.re <= 0.0 {
                    p.l.im.abs() / (norm - p.l.re)
                } else {
                    (norm + p.l.re) / p.l.im.abs()
                }
            })
            .collect();
        for k in 1..samples.len().saturating_sub(1) {
            let same_side = {
                let s = samples[k].l.im.signum();
                samples[k].l.im != 0.0
                    && samples[k - 1].l.im.signum() == s
                    && samples[k + 1].l.im.signum() == s
                    && samples[k - 1].l.im != 0.0
                    && samples[k + 1].l.im != 0.0
            };
            let here = half_angle[k];
            let closest = here < half_angle[k - 1] && here <= half_angle[k + 1];
            if !(same_side && closest && samples[k].l.re < 0.0 && here <= window_key) {
                continue;
            }
            // Drive the angle towards (and through) zero from the side the grid is on (arg(−L)
            // has the sign of −Im L). Points in the right half plane are never a phase
            // crossover: give them a large value so the search moves away from them.
            let sign = -samples[k].l.im.signum();
            let objective = move |p: &Point| {
                if p.l.re < 0.0 {
                    sign * p.angle_from_negative_axis()
                } else {
                    std::f64::consts::FRAC_PI_2
                }
            };
            self.hidden_pair(Criterion::Phase, k, &objective);
        }
    }

    /// Reports grid points that satisfy a crossing condition exactly; a run of consecutive
    /// such points (a degenerate, constant loop) is reported once.
    fn exact_hits(&mut self, criterion: Criterion, hit: impl Fn(usize) -> bool) {
        let mut in_run = false;
        for k in 0..self.samples.len() {
            let is_hit = hit(k);
            if is_hit && !in_run {
                self.crossovers.push(criterion.crossover(&self.samples[k]));
            }
            in_run = is_hit;
        }
    }

    fn refine(&mut self, criterion: Criterion, a: Point, b: Point, guess: Option<f64>) {
        if let Some(root) = refine_root(self.probe, criterion, a, b, guess, self.ln_w_tol) {
            self.crossovers.push(criterion.crossover(&root));
        }
    }

    /// Whether the local model around sample k keeps `objective` clear of zero over both
    /// intervals around k, by a margin that covers the model's error (see [`LocalModel`]).
    fn screened_out(&self, k: usize, objective: &dyn Fn(&Point) -> f64) -> bool {
        lowest_by_model(self.samples, k, objective).is_some_and(|lowest| lowest > SCREEN_CLEARANCE)
    }

    /// Searches the two grid intervals around sample `k` for a point where `objective`
    /// (positive at the grid) becomes non-positive, i.e. a crossing pair the grid missed, and
    /// refines both crossings if found, unless the local model screens the candidate out.
    /// Returns the converged extremum of a search that found no crossing.
    fn hidden_pair(
        &mut self,
        criterion: Criterion,
        k: usize,
        objective: &dyn Fn(&Point) -> f64,
    ) -> Option<Point> {
        if self.screened_out(k, objective) {
            return None;
        }
        let (left, mid, right) = (self.samples[k - 1], self.samples[k], self.samples[k + 1]);
        let crossed =
            |p: &Point, value: f64| value <= 0.0 && (criterion == Criterion::Gain || p.l.re < 0.0);
        let search = minimise(
            self.probe,
            left.x,
            right.x,
            Some((mid, objective(&mid))),
            objective,
            &crossed,
        )?;
        if !search.crossed {
            return Some(search.best);
        }
        if search.value == 0.0 {
            // Exact tangency: a single (double) crossing.
            self.crossovers.push(criterion.crossover(&search.best));
        } else {
            self.refine(criterion, left, search.best, None);
            self.refine(criterion, search.best, right, None);
        }
        None
    }
}

/// A first estimate, in `ln ω`, of the root of the residual (`residual(m)` at sample m) that
/// changes sign between samples k − 1 and k: the inverse cubic through samples k − 2 … k + 1 (x as a
/// polynomial in f, at f = 0), or the inverse quadratic or secant through the samples that
/// exist, whichever uses the most samples over which f is strictly monotone. The residuals
/// are close to polynomial in `ln ω` between break frequencies, so this starts Brent's search
/// at an error of O(h⁴) instead of the secant's O(h²) (h the grid step), which saves it one
/// or two evaluations of L per crossing. `None` if the estimate is not inside the bracket;
/// the search then starts from the bracket alone.
fn grid_root_estimate(residual: impl Fn(usize) -> f64, samples: &[Point], k: usize) -> Option<f64> {
    let lo = k.saturating_sub(2);
    let hi = (k + 1).min(samples.len() - 1);
    // The residuals of samples lo..=hi: f(m) is sample m's.
    let mut at = [0.0; 4];
    for (v, m) in at.iter_mut().zip(lo..=hi) {
        *v = residual(m);
    }
    let f = |m: usize| at[m - lo];
    let rising = f(k) > f(k - 1);
    let monotone = |i: usize, j: usize| (i..j).all(|m| (f(m + 1) > f(m)) == rising);
    // The widest window around the bracket over which f is strictly monotone.
    let (mut i, mut j) = (k - 1, k);
    if lo < i && monotone(lo, j) && f(lo).is_finite() {
        i = lo;
    }
    if hi > j && monotone(i, hi) && f(hi).is_finite() {
        j = hi;
    }
    // Neville's scheme for x(f) at f = 0.
    let mut x: [f64; 4] = [0.0; 4];
    let n = j - i + 1;
    for m in 0..n {
        x[m] = samples[i + m].x;
    }
    for step in 1..n {
        for m in 0..n - step {
            let (fl, fr) = (f(i + m), f(i + m + step));
            x[m] = (fr * x[m] - fl * x[m + 1]) / (fr - fl);
        }
    }
    let (a, b) = (samples[k - 1].x, samples[k].x);
    (x[0] > a && x[0] < b).then_some(x[0])
}

/// Brent's root finder (inverse quadratic interpolation and secant steps, safeguarded by
/// bisection) on `criterion.residual` in `ln ω`, for a bracket whose residuals have opposite
/// signs, started from `guess` (in `ln ω`, inside the bracket) when one is given. Converges
/// to `ln_w_tol` in `ln ω`, i.e. relative in frequency: it stops when the bracket is that
/// narrow, or as soon as the secant through its last two iterates, less than
/// [`SECANT_ACCEPT_SPAN`] apart, puts the root within half of it of the latest. The second
/// test ends the usual search one evaluation earlier: from a start off by ~1e-6, one
/// interpolation step lands within ~1e-11 of the root, and Brent's method alone would spend
/// a step of the tolerance's size on the far side just to shrink the bracket. Where the
/// latest iterate is farther than that but the secant's own root is within tolerance by the
/// secant's error bound, that root is taken, with L interpolated along the secant, instead of
/// evaluating there. Returns `None` if the bracket does not hold a genuine root of this kind
/// (see [`Criterion::accepts`]; a phase bracket both of whose ends are right of the imaginary
/// axis, less than a quarter turn apart, is given up at once) or `L` cannot be evaluated
/// inside it.
fn refine_root(
    probe: &mut Probe<'_>,
    criterion: Criterion,
    lo: Point,
    hi: Point,
    guess: Option<f64>,
    ln_w_tol: f64,
) -> Option<Point> {
    let (mut a, mut fa) = (lo, criterion.residual(&lo));
    let (mut b, mut fb) = (hi, criterion.residual(&hi));
    if fa == 0.0 {
        return criterion.accepts(&a).then_some(a);
    }
    if fb == 0.0 {
        return criterion.accepts(&b).then_some(b);
    }
    if (fa > 0.0) == (fb > 0.0) {
        return None;
    }
    // Invariant: the root lies between b (best estimate) and c; a is the previous b.
    let (mut c, mut fc) = (a, fa);
    // A guess replaces the bracket end of its own sign, which becomes the previous iterate:
    // the first step then interpolates through three points.
    if let Some(p) = guess.and_then(|x| probe.at_ln(x)) {
        let fp = criterion.residual(&p);
        if fp == 0.0 {
            return criterion.accepts(&p).then_some(p);
        }
        if (fp > 0.0) == (fb > 0.0) {
            (a, fa) = (b, fb);
        } else {
            (c, fc) = (b, fb);
        }
        (b, fb) = (p, fp);
    }
    let mut d = b.x - a.x;
    let mut e = d;
    for _ in 0..MAX_ROOT_ITERATIONS {
        if (fb > 0.0) == (fc > 0.0) {
            c = a;
            fc = fa;
            d = b.x - a.x;
            e = d;
        }
        if fc.abs() < fb.abs() {
            a = b;
            b = c;
            c = a;
            fa = fb;
            fb = fc;
            fc = fa;
        }
        // Both ends of the bracket (b, c) right of the imaginary axis and less than a quarter
        // turn apart: the sign change is the positive real axis (the sine residual's other
        // root), never a phase crossover; give up on it without converging there.
        if criterion == Criterion::Phase && b.l.re > 0.0 && c.l.re > 0.0 {
            let (p, q) = (b.l, c.l);
            if p.re * q.re + p.im * q.im > 0.0 {
                return None;
            }
        }
        let tol = 2.0 * f64::EPSILON * b.x.abs() + 0.5 * ln_w_tol;
        let half = 0.5 * (c.x - b.x);
        if half.abs() <= tol || fb == 0.0 {
            return criterion.accepts(&b).then_some(b);
        }
        if e.abs() >= tol && fa.abs() > fb.abs() {
            let s = fb / fa;
            let (mut p, mut q) = if a.x == c.x {
                (2.0 * half * s, 1.0 - s)
            } else {
                let qa = fa / fc;
                let r = fb / fc;
                (
                    s * (2.0 * half * qa * (qa - r) - (b.x - a.x) * (r - 1.0)),
                    (qa - 1.0) * (r - 1.0) * (s - 1.0),
                )
            };
            if p > 0.0 {
                q = -q;
            } else {
                p = -p;
            }
            let interpolation_ok = 2.0 * p < (3.0 * half * q - (tol * q).abs()).min((e * q).abs());
            if interpolation_ok {
                e = d;
                d = p / q;
            } else {
                d = half;
                e = d;
            }
        } else {
            d = half;
            e = d;
        }
        a = b;
        fa = fb;
        let x_next = if d.abs() > tol {
            b.x + d
        } else {
            b.x + tol.copysign(half)
        };
        // A non-finite value inside the bracket (an axis pole between grid points): fall back
        // to bisection, and give up on the bracket if that is not finite either.
        b = match probe.at_ln(x_next) {
            Some(p) => p,
            None => probe.at_ln(0.5 * (a.x + c.x))?,
        };
        fb = criterion.residual(&b);
        // The secant through the last two iterates: over a step this short its slope is the
        // residual's own to many digits, so it places the root `|s|` from b to first order.
        // Within tolerance, b is the root: no further evaluation to shrink the bracket.
        let s = fb * (b.x - a.x) / (fb - fa);
        let span = (b.x - a.x).abs();
        if span <= SECANT_ACCEPT_SPAN {
            if s.abs() <= tol {
                return criterion.accepts(&b).then_some(b);
            }
            // Farther, the secant's own root b − s is off by about |f''/2f'|·|s|·span (the
            // secant method's error). Where that is within tolerance, it is the root, with L
            // interpolated along the secant (off by as little, relatively), instead of a last
            // evaluation there. |f''/2f'| is taken as the larger of SECANT_MAX_CURVATURE and
            // four times its estimate over the bracket (the divided differences through a, b
            // and the far end c), which a resonance inside the bracket raises.
            let slope = (fb - fa) / (b.x - a.x);
            let far_slope = (fc - fb) / (c.x - b.x);
            let curvature = ((far_slope - slope) / (c.x - a.x) / slope).abs();
            // Not three distinct points (c = a): no estimate, no shortcut.
            let bound = if curvature.is_finite() {
                SECANT_MAX_CURVATURE.max(4.0 * curvature)
            } else {
                f64::INFINITY
            };
            if s.abs() * span * bound <= tol {
                let x = b.x - s;
                let t = (x - b.x) / (a.x - b.x);
                let root = Point {
                    x,
                    w: x.exp(),
                    l: b.l + (a.l - b.l) * t,
                };
                return criterion.accepts(&root).then_some(root);
            }
        }
    }
    criterion.accepts(&b).then_some(b)
}

/// Outcome of [`minimise`].
struct Extremum {
    /// Best point found, or the point that triggered the early stop.
    best: Point,
    /// Objective value at `best`.
    value: f64,
    /// Whether the search stopped early because `stop` held.
    crossed: bool,
}

/// Brent's derivative-free minimiser (golden section with parabolic interpolation) of
/// `objective` over `ln ω ∈ [xa, xb]`, optionally started from a known interior point whose
/// value is at most that at both ends (a grid local extremum: no evaluation spent on it).
/// Stops as soon as an evaluated point satisfies `stop`. Points where `L` is not finite count
/// as `+∞`. Returns `None` only if no finite starting point exists.
fn minimise(
    probe: &mut Probe<'_>,
    xa: f64,
    xb: f64,
    start: Option<(Point, f64)>,
    objective: &dyn Fn(&Point) -> f64,
    stop: &dyn Fn(&Point, f64) -> bool,
) -> Option<Extremum> {
    let value_of = |p: &Point| {
        let v = objective(p);
        if v.is_nan() {
            f64::INFINITY
        } else {
            v
        }
    };
    let (mut a, mut b) = (xa.min(xb), xa.max(xb));
    let (mut best, mut fx) = match start {
        Some((p, v)) => (p, v),
        None => {
            let p = probe.at_ln(a + GOLDEN_FRACTION * (b - a))?;
            let v = value_of(&p);
            if stop(&p, v) {
                return Some(Extremum {
                    best: p,
                    value: v,
                    crossed: true,
                });
            }
            (p, v)
        }
    };
    let mut x = best.x;
    let (mut w, mut v) = (x, x);
    let (mut fw, mut fv) = (fx, fx);
    let (mut d, mut e) = (0.0_f64, 0.0_f64);
    for _ in 0..MAX_EXTREMUM_ITERATIONS {
        let mid = 0.5 * (a + b);
        let tol = EXTREMUM_LN_W_TOL;
        let tol2 = 2.0 * tol;
        if (x - mid).abs() <= tol2 - 0.5 * (b - a) {
            break;
        }
        let mut golden = true;
        if e.abs() > tol {
            let r = (x - w) * (fx - fv);
            let mut q = (x - v) * (fx - fw);
            let mut p = (x - v) * q - (x - w) * r;
            q = 2.0 * (q - r);
            if q > 0.0 {
                p = -p;
            } else {
                q = -q;
            }
            let e_prev = e;
            e = d;
            if p.abs() < (0.5 * q * e_prev).abs() && p > q * (a - x) && p < q * (b - x) {
                d = p / q;
                let u = x + d;
                if u - a < tol2 || b - u < tol2 {
                    d = tol.copysign(mid - x);
                }
                golden = false;
            }
        }
        if golden {
            e = if x < mid { b - x } else { a - x };
            d = GOLDEN_FRACTION * e;
        }
        let u = if d.abs() >= tol {
            x + d
        } else {
            x + tol.copysign(d)
        };
        let trial = probe.at_ln(u);
        let fu = trial.as_ref().map_or(f64::INFINITY, value_of);
        if let Some(p) = trial {
            if stop(&p, fu) {
                return Some(Extremum {
                    best: p,
                    value: fu,
                    crossed: true,
                });
            }
        }
        match trial {
            Some(p) if fu <= fx => {
                if u < x {
                    b = x;
                } else {
                    a = x;
                }
                v = w;
                fv = fw;
                w = x;
                fw = fx;
                x = u;
                fx = fu;
                best = p;
            }
            _ => {
                if u < x {
                    a = u;
                } else {
                    b = u;
                }
                if fu <= fw || w == x {
                    v = w;
                    fv = fw;
                    w = u;
                    fw = fu;
                } else if fu <= fv || v == x || v == w {
                    v = u;
                    fv = fu;
                }
            }
        }
    }
    Some(Extremum {
        best,
        value: fx,
        crossed: false,
    })
}

/// One candidate point of the flex-band peak search.
#[derive(Clone, Copy)]
struct BandPoint {
    point: Point,
    /// Index into the grid samples, `None` for a band edge.
    grid_index: Option<usize>,
}

/// The largest `|L|` over the closed band `[lo, hi]`: band edges and in-band grid points,
/// with the `refine_count` largest local maxima refined by golden/parabolic search. Returns
/// the peak point, or `None` if the band is unusable or `L` could not be evaluated in it.
fn flex_band_peak(
    probe: &mut Probe<'_>,
    samples: &[Point],
    magnitude: &MagnitudeKeys,
    band: (f64, f64),
    refine_count: usize,
    gain_peaks: &[(usize, Point)],
) -> Option<Point> {
    // Checked before ordering: `f64::min` would silently discard a NaN edge.
    if !(band.0.is_finite() && band.1.is_finite()) {
        return None;
    }
    let (lo, hi) = (band.0.min(band.1), band.0.max(band.1));
    if lo <= 0.0 {
        return None;
    }
    let edge = |probe: &mut Probe<'_>, w: f64| {
        probe.at(w).map(|point| BandPoint {
            point,
            grid_index: None,
        })
    };
    let mut list: Vec<BandPoint> = Vec::new();
    list.extend(edge(probe, lo));
    list.extend(
        samples
            .iter()
            .enumerate()
            .filter(|(_, p)| p.w > lo && p.w < hi)
            .map(|(k, &point)| BandPoint {
                point,
                grid_index: Some(k),
            }),
    );
    if hi > lo {
        list.extend(edge(probe, hi));
    }

    // Ordered as ln|L| (see `MagnitudeKeys`).
    let key = |b: &BandPoint| match b.grid_index {
        Some(k) => magnitude.keys[k],
        None if magnitude.squared => b.point.l.norm_sqr(),
        None => b.point.log_mag(),
    };
    let f: Vec<f64> = list.iter().map(key).collect();
    let mut peak = *list
        .iter()
        .zip(&f)
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(b, _)| &b.point)?;

    // Local maxima of the band list. A band edge that beats its inner neighbour is one only if
    // the grid just outside the band is lower still: then `|L|` peaks near the edge and the
    // peak may lie between the edge and the first grid point inside. If the grid keeps rising
    // outside, `|L|` is simply falling into the band and the edge value is the band maximum;
    // searching there would only walk towards the edge at golden-section speed.
    let outside_lo = samples
        .iter()
        .rposition(|p| p.w < lo)
        .map(|k| magnitude.keys[k]);
    let outside_hi = samples
        .iter()
        .position(|p| p.w > hi)
        .map(|k| magnitude.keys[k]);
    let n = list.len();
    let is_edge = |j: usize| list[j].grid_index.is_none();
    let mut maxima: Vec<usize> = (0..n)
        .filter(|&j| {
            if n < 2 {
                return false;
            }
            if j == 0 {
                is_edge(0) && f[0] > f[1] && outside_lo.is_some_and(|o| o < f[0])
            } else if j + 1 == n {
                is_edge(j) && f[j] >= f[j - 1] && outside_hi.is_some_and(|o| o < f[j])
            } else {
                f[j] > f[j - 1] && f[j] >= f[j + 1]
            }
        })
        .collect();
    maxima.sort_by(|&a, &b| f[b].total_cmp(&f[a]));
    maxima.truncate(refine_count);

    let objective = |p: &Point| -p.log_mag();
    let never = |_: &Point, _: f64| false;
    for j in maxima {
        let interior = j > 0 && j + 1 < n;
        let reused =
            if interior && list[j - 1].grid_index.is_some() && list[j + 1].grid_index.is_some() {
                list[j]
                    .grid_index
                    .and_then(|k| gain_peaks.iter().find(|(i, _)| *i == k).map(|(_, p)| *p))
            } else {
                None
            };
        // A maximum whose local model bounds it below the best peak so far (by the screen's
        // clearance, as for hidden pairs) cannot be the band's peak: not refined.
        let bounded_below = || {
            interior
                && list[j - 1].grid_index.is_some()
                && list[j + 1].grid_index.is_some()
                && list[j].grid_index.is_some_and(|k| {
                    lowest_by_model(samples, k, &objective)
                        .is_some_and(|lowest| -lowest + SCREEN_CLEARANCE < peak.log_mag())
                })
        };
        let refined = match reused {
            Some(p) => Some(p),
            None if bounded_below() => None,
            None => {
                let (left, right) = (j.saturating_sub(1), (j + 1).min(n - 1));
                let start = interior.then(|| (list[j].point, -list[j].point.log_mag()));
                minimise(
                    probe,
                    list[left].point.x,
                    list[right].point.x,
                    start,
                    &objective,
                    &never,
                )
                .map(|r| r.best)
            }
        };
        if let Some(p) = refined {
            if p.log_mag() > peak.log_mag() {
                peak = p;
            }
        }
    }
    Some(peak)
}

/// Reduces the crossover list to the summary margins.
fn summarise(
    crossovers: Vec<Crossover>,
    flex_peak: Option<Point>,
    evaluations: usize,
) -> LoopMargins {
    let gain = || crossovers.iter().filter(|c| c.kind == CrossoverKind::Gain);
    let phase = || crossovers.iter().filter(|c| c.kind == CrossoverKind::Phase);

    let pm = gain().min_by(|a, b| a.margin.abs().total_cmp(&b.margin.abs()));
    let dm_s = gain()
        .map(|c| (c.margin.rem_euclid(360.0) + 0.0).to_radians() / c.freq_rad_s)
        .min_by(f64::total_cmp);
    let gm_low = phase()
        .filter(|c| c.margin < 0.0)
        .max_by(|a, b| a.margin.total_cmp(&b.margin));
    let gm_high = phase()
        .filter(|c| c.margin >= 0.0)
        .min_by(|a, b| a.margin.total_cmp(&b.margin));

    LoopMargins {
        gm_low_db: gm_low.map(|c| c.margin),
        gm_low_freq_rad_s: gm_low.map(|c| c.freq_rad_s),
        gm_high_db: gm_high.map(|c| c.margin),
        gm_high_freq_rad_s: gm_high.map(|c| c.freq_rad_s),
        pm_deg: pm.map(|c| c.margin),
        pm_freq_rad_s: pm.map(|c| c.freq_rad_s),
        dm_s,
        flex_gm_db: flex_peak.map(|p| -20.0 * p.l.norm().log10()),
        flex_peak_freq_rad_s: flex_peak.map(|p| p.w),
        crossovers,
        evaluations,
    }
}

/// Log density of the base grid inside the flex band (see [`densify_band`]).
pub const FLEX_BAND_PER_DECADE: usize = 30;

/// Adds log-spaced points at `per_decade` over `band` to a sorted grid (keeping it sorted and
/// free of duplicates). The flex-band peak is a maximum, not a crossing: the limits of
/// [`refine_grid`] bound how far a loop turns and swings between points, not how far a broad
/// hump between two modes rises above them, and the peak search starts from the grid's local
/// maxima. On the 10-per-decade base alone, one of 400 dispersed cases reported the lower of
/// two nearly equal humps (0.0018 dB off).
pub fn densify_band(grid: &mut Vec<f64>, band: (f64, f64), per_decade: usize) {
    let (lo, hi) = band;
    if !(lo > 0.0 && hi > lo && hi.is_finite()) || per_decade == 0 {
        return;
    }
    let n = ((hi / lo).log10() * per_decade as f64).ceil().max(1.0) as usize;
    let (ln_lo, ln_hi) = (lo.ln(), hi.ln());
    grid.extend((1..n).map(|i| (ln_lo + (ln_hi - ln_lo) * i as f64 / n as f64).exp()));
    grid.sort_by(f64::total_cmp);
    grid.dedup_by(|later, earlier| (*later - *earlier).abs() <= 1e-12 * earlier.abs());
}

/// [`refine_grid`] halves an interval while some response turns by more than this between its
/// end points (radians; 0.25 rad is 14°). It bounds how far the locus can wind between two
/// points (the delays' winding included) and puts points where a phase crossover's bracket
/// is narrow enough for the root estimate from the grid to start close.
pub const GRID_MAX_TURN_RAD: f64 = 0.25;

/// [`refine_grid`] halves an interval while some response's `ln|L|` changes by more than
/// this between its end points (1 neper, 8.7 dB): a backstop for swings of the gain that come
/// without a turn of the phase.
pub const GRID_MAX_LN_GAIN_STEP: f64 = 1.0;

/// [`refine_grid`] leaves intervals narrower than this in `ln ω` as they are (120 points per
/// decade). It bounds the work near a discontinuity (an axis pole), and it leaves alone the
/// clusters [`analysis_grid`] puts at lightly damped poles, whose steps are finer.
pub const GRID_MIN_LN_STEP: f64 = std::f64::consts::LN_10 / 120.0;

/// Adds points to a sorted grid until every response of a family (`width` loop responses
/// per frequency, from `eval(ω, out)`) changes smoothly between neighbouring points: by at
/// most [`GRID_MAX_TURN_RAD`] in angle and [`GRID_MAX_LN_GAIN_STEP`] in `ln|L|`. An interval
/// that changes more is halved in `ln ω`, again and again, down to [`GRID_MIN_LN_STEP`].
/// Returns the grid and its values, point-major (`values[k·width + p]`).
///
/// The scans find crossings by sign changes between neighbours and hidden pairs by local
/// extrema, so what a grid must not do is let a response wind or swing between two points.
/// Refining where the loops change, from a coarse base grid, puts the points there instead
/// of everywhere: most of a rigid-body loop's band is smooth. Non-finite or zero values never
/// ask for a split (there is nothing to compare).
pub fn refine_grid(
    base: &[f64],
    width: usize,
    eval: &mut dyn FnMut(f64, &mut [c64]),
) -> (Vec<f64>, Vec<c64>) {
    let zero = c64::new(0.0, 0.0);
    let mut w = base.to_vec();
    let mut v = vec![zero; base.len() * width];
    for (k, &wk) in base.iter().enumerate() {
        eval(wk, &mut v[k * width..(k + 1) * width]);
    }
    let cos_turn = GRID_MAX_TURN_RAD.cos();
    // |ln|b| − ln|a|| > step ⇔ |b|²/|a|² outside [e^(−2·step), e^(2·step)]: no logarithm per
    // interval and response.
    let (ratio_lo, ratio_hi) = (
        (-2.0 * GRID_MAX_LN_GAIN_STEP).exp(),
        (2.0 * GRID_MAX_LN_GAIN_STEP).exp(),
    );
    let too_coarse = |a: &[c64], b: &[c64]| {
        a.iter().zip(b).any(|(a, b)| {
            let (ma, mb) = (a.norm_sqr(), b.norm_sqr());
            if !(ma > 0.0 && mb > 0.0 && ma.is_finite() && mb.is_finite()) {
                return false;
            }
            // Re(b·conj a) = |a||b|·cos(turn).
            let dot = b.re * a.re + b.im * a.im;
            let ratio = mb / ma;
            dot < cos_turn * (ma * mb).sqrt() || ratio > ratio_hi || ratio < ratio_lo
        })
    };
    // `open[k]`: the interval ending at point k has yet to be checked.
    let mut open = vec![true; w.len()];
    loop {
        let mut split = false;
        let mut nw = Vec::with_capacity(w.len() + w.len() / 2);
        let mut nv = Vec::with_capacity(nw.capacity() * width);
        let mut nopen = Vec::with_capacity(nw.capacity());
        for k in 0..w.len() {
            if k > 0 && open[k] {
                let (wa, wb) = (w[k - 1], w[k]);
                let (a, b) = (
                    &v[(k - 1) * width..k * width],
                    &v[k * width..(k + 1) * width],
                );
                if (wb / wa).ln() > 2.0 * GRID_MIN_LN_STEP && too_coarse(a, b) {
                    let mid = (wa * wb).sqrt();
                    nw.push(mid);
                    let at = nv.len();
                    nv.resize(at + width, zero);
                    eval(mid, &mut nv[at..]);
                    nopen.push(true);
                    split = true;
                }
            }
            nw.push(w[k]);
            nv.extend_from_slice(&v[k * width..(k + 1) * width]);
            // The interval ending here is new (and to be checked) only if it was just split.
            nopen.push(k > 0 && open[k] && nw.len() >= 2 && nw[nw.len() - 2] != w[k - 1]);
        }
        w = nw;
        v = nv;
        open = nopen;
        if !split {
            return (w, v);
        }
    }
}

/// Largest phase, in radians, that the loop's delays may add between neighbouring points of
/// [`analysis_grid`]. A delay τ turns the phase by ω·τ per unit of ln ω, so above
/// `ω = DELAY_PHASE_STEP_RAD / (τ·h)` (h the log grid's step in ln ω) a log grid would let the
/// locus wind by more than this between points and a pair of phase crossings could pass
/// unseen; there the grid is spaced uniformly in ω instead, at `DELAY_PHASE_STEP_RAD / τ`.
/// 0.3 rad (17°) is what 60 points per decade give at 200 rad/s with τ = 0.04 s, where
/// coarser log grids were seen to miss phase crossovers of the Shuttle's RCS loops.
pub const DELAY_PHASE_STEP_RAD: f64 = 0.3;

/// A grid from `w_min` to `w_max` (both included), log-spaced with `per_decade` points per
/// decade up to where the delays of the loop (at most `delay_s` seconds around any loop) turn
/// the phase faster than that spacing resolves, and from there uniform in ω at
/// [`DELAY_PHASE_STEP_RAD`]` / delay_s`; merged with points clustered around every lightly
/// damped pole or zero.
///
/// `resonances` are s-plane poles and/or zeros (conjugates may be given or not; duplicates
/// are merged). For each with damping `ζ = −Re p / |p| < LIGHT_DAMPING_LIMIT` and natural
/// frequency `ωn = |p|`, points are put at `ωn` and at `ωn·(1 ± u·ζ)` for
/// `u ∈ {0.25, 0.5, 1, 2, 4, 8}`, so that a ζ = 0.005 resonance peak and both of its
/// `|L| = 1` crossings are bracketed even when the peak exceeds 0 dB by a fraction of a
/// percent. Where a cluster's widest gap is no wider than the grid's local step, the grid's
/// own points strictly inside the cluster's span `ωn·(1 ± 8ζ)` add nothing and are left out
/// (the range ends are always kept): no gap anywhere is then wider than the grid's step or
/// a cluster's own. Points outside `[w_min, w_max]` are dropped. Returns an empty grid if
/// `0 < w_min ≤ w_max < ∞` does not hold.
pub fn analysis_grid(
    w_min: f64,
    w_max: f64,
    per_decade: usize,
    delay_s: f64,
    resonances: &[c64],
) -> Vec<f64> {
    if !(w_min.is_finite() && w_max.is_finite() && w_min > 0.0 && w_max >= w_min) {
        return Vec::new();
    }
    let log_step = std::f64::consts::LN_10 / per_decade.max(1) as f64;
    // Where the delay's phase step over one log step reaches the limit, and the ω step beyond.
    let (w_turn, w_step) = if delay_s > 0.0 && delay_s.is_finite() {
        let w_step = DELAY_PHASE_STEP_RAD / delay_s;
        ((w_step / log_step).clamp(w_min, w_max), w_step)
    } else {
        (w_max, f64::INFINITY)
    };
    let (ln_min, ln_turn) = (w_min.ln(), w_turn.ln());
    // `as usize` saturates; the grid is sized by the caller's own range and density.
    let intervals = (((ln_turn - ln_min) / log_step).ceil() as usize).max(1);
    let mut grid: Vec<f64> = (0..=intervals)
        .map(|i| match i {
            0 => w_min,
            i if i == intervals => w_turn,
            i => (ln_min + (ln_turn - ln_min) * i as f64 / intervals as f64).exp(),
        })
        .collect();
    if w_turn < w_max {
        let steps = (((w_max - w_turn) / w_step).ceil() as usize).max(1);
        grid.extend((1..=steps).map(|i| match i {
            i if i == steps => w_max,
            i => w_turn + (w_max - w_turn) * i as f64 / steps as f64,
        }));
    }
    // The grid's step in ln ω about ω.
    let step_at = |w: f64| {
        let h = if ln_turn > ln_min {
            (ln_turn - ln_min) / intervals as f64
        } else {
            log_step
        };
        if w <= w_turn {
            h
        } else {
            h.min(w_step / w)
        }
    };

    // The spans of the clusters that are finer than the grid about them.
    let mut fine_spans: Vec<(f64, f64)> = Vec::new();
    let (outer, inner) = (CLUSTER_OFFSETS[5], CLUSTER_OFFSETS[4]);
    let mut clusters: Vec<f64> = Vec::new();
    for p in resonances {
        let wn = p.norm();
        if !(wn.is_finite() && wn > 0.0) {
            continue;
        }
        let zeta = -p.re / wn;
        if zeta.abs() >= LIGHT_DAMPING_LIMIT {
            continue;
        }
        let spacing = zeta.abs().max(MIN_CLUSTER_DAMPING);
        clusters.push(wn);
        for u in CLUSTER_OFFSETS {
            clusters.push(wn * (1.0 - u * spacing));
            clusters.push(wn * (1.0 + u * spacing));
        }
        // The widest gap of the cluster: between its two outermost points below ωn.
        if ((1.0 - inner * spacing) / (1.0 - outer * spacing)).ln() <= step_at(wn) {
            fine_spans.push((wn * (1.0 - outer * spacing), wn * (1.0 + outer * spacing)));
        }
    }
    let last = grid.len() - 1;
    let mut index = 0;
    grid.retain(|&w| {
        let keep =
            index == 0 || index == last || !fine_spans.iter().any(|&(lo, hi)| w > lo && w < hi);
        index += 1;
        keep
    });
    grid.extend(clusters);

    grid.retain(|w| *w >= w_min && *w <= w_max);
    grid.sort_by(f64::total_cmp);
    grid.dedup_by(|later, earlier| (*later - *earlier).abs() <= 1e-12 * earlier.abs());
    grid
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn jw(w: f64) -> c64 {
        c64::new(0.0, w)
    }

    fn logspace(a: f64, b: f64, n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| (a.ln() + (b.ln() - a.ln()) * i as f64 / (n - 1) as f64).exp())
            .collect()
    }

    /// Bisection to full precision on a sign change of `g` in `[a, b]`.
    fn bisect(g: &dyn Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
        let mut ga = g(a);
        for _ in 0..200 {
            let m = 0.5 * (a + b);
            if m <= a || m >= b {
                break;
            }
            let gm = g(m);
            if gm == 0.0 {
                return m;
            }
            if (gm > 0.0) == (ga > 0.0) {
                a = m;
                ga = gm;
            } else {
                b = m;
            }
        }
        0.5 * (a + b)
    }

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs().max(1e-300)
    }

    fn assert_rel(what: &str, got: f64, want: f64, tol: f64) {
        assert!(
            rel(got, want) <= tol,
            "{what}: got {got:.15e}, want {want:.15e} (rel err {:.2e})",
            rel(got, want)
        );
    }

    fn assert_abs(what: &str, got: f64, want: f64, tol: f64) {
        assert!(
            (got - want).abs() <= tol,
            "{what}: got {got:.15e}, want {want:.15e} (abs err {:.2e})",
            (got - want).abs()
        );
    }

    fn of_kind(m: &LoopMargins, kind: CrossoverKind) -> Vec<Crossover> {
        m.crossovers
            .iter()
            .filter(|c| c.kind == kind)
            .copied()
            .collect()
    }

    /// Brute-force reference: every crossing found on a very dense log grid, each refined by
    /// bisection in ω. Independent of the module's search logic.
    fn dense_crossings(
        l: &dyn Fn(f64) -> c64,
        w_a: f64,
        w_b: f64,
        n: usize,
    ) -> Vec<(CrossoverKind, f64)> {
        let ws = logspace(w_a, w_b, n);
        let vals: Vec<c64> = ws.iter().map(|&w| l(w)).collect();
        let mut out = Vec::new();
        for i in 1..n {
            let (la, lb) = (vals[i - 1], vals[i]);
            if !(la.re.is_finite() && la.im.is_finite() && lb.re.is_finite() && lb.im.is_finite()) {
                continue;
            }
            if (la.norm() - 1.0) * (lb.norm() - 1.0) < 0.0 {
                let w = bisect(&|w| l(w).norm() - 1.0, ws[i - 1], ws[i]);
                out.push((CrossoverKind::Gain, w));
            }
            if la.im * lb.im < 0.0 && la.re < 0.0 && lb.re < 0.0 {
                let w = bisect(&|w| l(w).im, ws[i - 1], ws[i]);
                out.push((CrossoverKind::Phase, w));
            }
        }
        out
    }

    fn pm_of(l: c64) -> f64 {
        let pm = 180.0 + l.arg().to_degrees();
        if pm > 180.0 {
            pm - 360.0
        } else {
            pm
        }
    }

    /// Peak of |l| on [a, b]: dense scan, then golden-section refinement around the best.
    fn dense_peak(l: &dyn Fn(f64) -> c64, a: f64, b: f64) -> (f64, f64) {
        let ws = logspace(a, b, 400_001);
        let (i, _) = ws
            .iter()
            .map(|&w| l(w).norm())
            .enumerate()
            .max_by(|x, y| x.1.total_cmp(&y.1))
            .unwrap();
        let (mut lo, mut hi) = (ws[i.saturating_sub(1)], ws[(i + 1).min(ws.len() - 1)]);
        let g = (5f64.sqrt() - 1.0) / 2.0;
        for _ in 0..200 {
            let c = hi - g * (hi - lo);
            let d = lo + g * (hi - lo);
            if l(c).norm() > l(d).norm() {
                hi = d;
            } else {
                lo = c;
            }
        }
        let w = 0.5 * (lo + hi);
        (w, l(w).norm())
    }

    /// L = K / (s (s+1) (s+2)).
    fn third_order(k: f64) -> impl Fn(f64) -> c64 {
        move |w| {
            let s = jw(w);
            c64::new(k, 0.0) / (s * (s + 1.0) * (s + 2.0))
        }
    }

    #[test]
    fn third_order_loop_matches_analytic_margins() {
        let grid = logspace(0.01, 100.0, 81);
        for k in [0.5, 1.0, 2.0, 3.0, 5.0, 10.0] {
            let l = third_order(k);
            let mut evaluations = 0usize;
            let m = loop_margins(
                &mut |w| {
                    evaluations += 1;
                    l(w)
                },
                &grid,
                &MarginOptions::default(),
            );
            assert_eq!(evaluations, m.evaluations);

            // Phase crossover at ω = √2, where L = −K/6.
            let gm = 20.0 * (6.0 / k).log10();
            let phase = of_kind(&m, CrossoverKind::Phase);
            assert_eq!(phase.len(), 1, "K = {k}: {:?}", m.crossovers);
            assert_rel("phase crossover", phase[0].freq_rad_s, 2f64.sqrt(), 1e-9);
            assert_abs("GM", phase[0].margin, gm, 1e-9);
            if gm >= 0.0 {
                assert_abs("gm_high", m.gm_high_db.unwrap(), gm, 1e-9);
                assert_eq!(m.gm_low_db, None);
            } else {
                assert_abs("gm_low", m.gm_low_db.unwrap(), gm, 1e-9);
                assert_rel(
                    "gm_low freq",
                    m.gm_low_freq_rad_s.unwrap(),
                    2f64.sqrt(),
                    1e-9,
                );
                assert_eq!(m.gm_high_db, None);
            }

            // Gain crossover: y = ω² solves y³ + 5y² + 4y − K² = 0 (one positive root).
            let y = bisect(
                &|y| y * y * y + 5.0 * y * y + 4.0 * y - k * k,
                0.0,
                k.powf(2.0 / 3.0) + 1.0,
            );
            let wc = y.sqrt();
            let pm = 90.0 - wc.atan().to_degrees() - (wc / 2.0).atan().to_degrees();
            let gain = of_kind(&m, CrossoverKind::Gain);
            assert_eq!(gain.len(), 1);
            assert_rel("gain crossover", m.pm_freq_rad_s.unwrap(), wc, 1e-9);
            assert_abs("PM", m.pm_deg.unwrap(), pm, 1e-7);
            let dm = pm.rem_euclid(360.0).to_radians() / wc;
            assert_rel("DM", m.dm_s.unwrap(), dm, 1e-8);

            let extra = m.evaluations - grid.len();
            assert!(extra <= 2 * 15, "K = {k}: {extra} refinement evaluations");
        }
    }

    #[test]
    fn delay_loop_matches_analytic_margins() {
        // L = k e^{−sτ} / s: |L| = k/ω, arg L = −90° − ωτ.
        for (k, tau) in [(1.0, 0.5), (2.0, 0.3), (4.0, 0.5)] {
            let l = move |w: f64| c64::from_polar(k / w, -PI / 2.0 - w * tau);
            let w_max = 40.0;
            let grid = logspace(0.01, w_max, 300);
            let m = loop_margins(&mut |w| l(w), &grid, &MarginOptions::default());

            let pm = 90.0 - (k * tau).to_degrees();
            let gain = of_kind(&m, CrossoverKind::Gain);
            assert_eq!(gain.len(), 1);
            assert_rel("gain crossover", gain[0].freq_rad_s, k, 1e-9);
            assert_abs("PM", m.pm_deg.unwrap(), pm, 1e-7);
            let dm = pm.rem_euclid(360.0).to_radians() / k;
            assert_rel("DM", m.dm_s.unwrap(), dm, 1e-8);
            if pm > 0.0 {
                assert_rel(
                    "DM = π/(2k) − τ",
                    m.dm_s.unwrap(),
                    PI / (2.0 * k) - tau,
                    1e-8,
                );
            }

            // Phase crossovers at ωτ = π/2 + 2πn, GM = 20 log10(ω/k).
            let expected: Vec<f64> = (0..)
                .map(|n| (PI / 2.0 + 2.0 * PI * n as f64) / tau)
                .take_while(|w| *w < w_max)
                .collect();
            let phase = of_kind(&m, CrossoverKind::Phase);
            assert_eq!(phase.len(), expected.len(), "k = {k}, τ = {tau}");
            for (c, w) in phase.iter().zip(&expected) {
                assert_rel("phase crossover", c.freq_rad_s, *w, 1e-9);
                assert_abs("GM", c.margin, 20.0 * (w / k).log10(), 1e-8);
            }
            let first_gm = 20.0 * (expected[0] / k).log10();
            if first_gm >= 0.0 {
                assert_abs("gm_high", m.gm_high_db.unwrap(), first_gm, 1e-8);
                assert_eq!(m.gm_low_db, None);
            } else {
                // k = 4, τ = 0.5: the first crossing is outside the unit circle, the second
                // inside.
                assert_abs("gm_low", m.gm_low_db.unwrap(), first_gm, 1e-8);
                let second = 20.0 * (expected[1] / k).log10();
                assert_abs("gm_high", m.gm_high_db.unwrap(), second, 1e-8);
            }
        }
    }

    #[test]
    fn conditionally_stable_loop_has_lower_and_upper_gain_margins() {
        // L = K (s+1)² / (s³ (1 + s/p)²). Phase = −270° + 2(atan ω − atan(ω/p)) crosses −180°
        // where atan ω − atan(ω/p) = 45°, i.e. ω² − (p−1)ω + p = 0.
        let p = 100.0;
        for k in [10.0, 5.0] {
            let l = move |w: f64| {
                let s = jw(w);
                let lead = s + 1.0;
                let lag = s / p + 1.0;
                c64::new(k, 0.0) * lead * lead / (s * s * s * lag * lag)
            };
            let mag = move |w: f64| k * (1.0 + w * w) / (w.powi(3) * (1.0 + w * w / (p * p)));
            let disc = ((p - 1.0) * (p - 1.0) - 4.0 * p).sqrt();
            let (w1, w2) = (((p - 1.0) - disc) / 2.0, ((p - 1.0) + disc) / 2.0);
            let grid = logspace(0.01, 1000.0, 101);
            let m = loop_margins(&mut |w| l(w), &grid, &MarginOptions::default());

            let phase = of_kind(&m, CrossoverKind::Phase);
            assert_eq!(phase.len(), 2);
            assert_rel("lower phase crossover", phase[0].freq_rad_s, w1, 1e-9);
            assert_rel("upper phase crossover", phase[1].freq_rad_s, w2, 1e-9);
            let gm_low = -20.0 * mag(w1).log10();
            let gm_high = -20.0 * mag(w2).log10();
            assert!(gm_low < 0.0 && gm_high > 0.0);
            assert_abs("gm_low", m.gm_low_db.unwrap(), gm_low, 1e-8);
            assert_rel("gm_low freq", m.gm_low_freq_rad_s.unwrap(), w1, 1e-9);
            assert_abs("gm_high", m.gm_high_db.unwrap(), gm_high, 1e-8);
            assert_rel("gm_high freq", m.gm_high_freq_rad_s.unwrap(), w2, 1e-9);

            // |L| is monotone: one gain crossover (at exactly ω = 10 for K = 10).
            let wc = bisect(&|w| mag(w) - 1.0, 0.5, 200.0);
            if k == 10.0 {
                assert_rel("K = 10 crossover", wc, 10.0, 1e-13);
            }
            let pm = -90.0 + 2.0 * (wc.atan() - (wc / p).atan()).to_degrees();
            assert_rel("gain crossover", m.pm_freq_rad_s.unwrap(), wc, 1e-9);
            assert_abs("PM", m.pm_deg.unwrap(), pm, 1e-7);
        }
    }

    #[test]
    fn triple_integrator_lead_has_only_a_lower_gain_margin() {
        // L = K (s+1)² / s³: Re L = −2K/ω², Im L = K(1−ω²)/ω³, so the only phase crossover is
        // at ω = 1 with |L| = 2K; the loop is stable for K > 1/2 only.
        let k = 2.0;
        let l = move |w: f64| {
            let s = jw(w);
            c64::new(k, 0.0) * (s + 1.0) * (s + 1.0) / (s * s * s)
        };
        let m = loop_margins(
            &mut |w| l(w),
            &logspace(0.01, 100.0, 81),
            &Default::default(),
        );
        assert_abs("gm_low", m.gm_low_db.unwrap(), -20.0 * 4f64.log10(), 1e-9);
        assert_rel("gm_low freq", m.gm_low_freq_rad_s.unwrap(), 1.0, 1e-9);
        assert_eq!(m.gm_high_db, None);
        let wc = bisect(&|w| k * (1.0 + w * w) / w.powi(3) - 1.0, 0.5, 100.0);
        assert_rel("gain crossover", m.pm_freq_rad_s.unwrap(), wc, 1e-9);
        assert_abs(
            "PM",
            m.pm_deg.unwrap(),
            -90.0 + 2.0 * wc.atan().to_degrees(),
            1e-7,
        );
    }

    /// L = k/(s(s+1)) · ωf²/(s² + 2ζωf s + ωf²).
    fn flexible_loop(k: f64, zeta: f64, wf: f64) -> impl Fn(f64) -> c64 {
        move |w| {
            let s = jw(w);
            c64::new(k * wf * wf, 0.0) / (s * (s + 1.0) * (s * s + 2.0 * zeta * wf * s + wf * wf))
        }
    }

    fn flex_poles(zeta: f64, wf: f64) -> [c64; 2] {
        let wd = wf * (1.0 - zeta * zeta).sqrt();
        [c64::new(-zeta * wf, wd), c64::new(-zeta * wf, -wd)]
    }

    const ZETA: f64 = 0.005;
    const WF: f64 = 9.1779;

    /// Gain that puts the resonance peak at `peak` (|L| units).
    fn gain_for_peak(peak: f64) -> f64 {
        let unit = flexible_loop(1.0, ZETA, WF);
        let (_, p) = dense_peak(&unit, 0.95 * WF, 1.05 * WF);
        peak / p
    }

    #[test]
    fn resonance_barely_above_zero_db_is_bracketed_by_analysis_grid() {
        // Peak 1.005 (+0.043 dB): crossings ≈ ωn(1 ± ζ·0.1), 0.1% apart.
        let k = gain_for_peak(1.005);
        let l = flexible_loop(k, ZETA, WF);
        let grid = analysis_grid(0.01, 100.0, 20, 0.0, &flex_poles(ZETA, WF));
        let mut evaluations = 0usize;
        let m = loop_margins(
            &mut |w| {
                evaluations += 1;
                l(w)
            },
            &grid,
            &MarginOptions::default(),
        );
        assert_eq!(evaluations, m.evaluations);

        let reference = dense_crossings(&l, 0.01, 100.0, 2_000_000);
        let resonant: Vec<f64> = reference
            .iter()
            .filter(|(kind, w)| *kind == CrossoverKind::Gain && *w > 5.0)
            .map(|(_, w)| *w)
            .collect();
        assert_eq!(resonant.len(), 2, "{reference:?}");
        let separation = (resonant[1] - resonant[0]) / resonant[0];
        assert!((0.0008..0.0012).contains(&separation), "{separation}");
        // The grid itself brackets both: a grid point between them and one on either side.
        assert!(grid.iter().any(|&w| w > resonant[0] && w < resonant[1]));

        assert_eq!(m.crossovers.len(), reference.len(), "{:?}", m.crossovers);
        for (c, (kind, w)) in m.crossovers.iter().zip(&reference) {
            assert_eq!(c.kind, *kind);
            assert_rel("crossover", c.freq_rad_s, *w, 1e-9);
            let want = match kind {
                CrossoverKind::Gain => pm_of(l(*w)),
                CrossoverKind::Phase => -20.0 * l(*w).norm().log10(),
            };
            // PM is ~200°/unit ln ω steep at the resonance: compare at the reference root.
            assert_abs("margin", c.margin, want, 1e-5);
        }
        // The resonant crossings have PM ≈ −77° and −89° (the mode adds −90° ± 6° there); the
        // summary picks the rigid-body crossover's PM, and the delay margin the smallest
        // PM mod 360° / ω over all three.
        let gains = || {
            reference
                .iter()
                .filter(|(kind, _)| *kind == CrossoverKind::Gain)
        };
        let (_, w_pm) = gains()
            .min_by(|a, b| pm_of(l(a.1)).abs().total_cmp(&pm_of(l(b.1)).abs()))
            .unwrap();
        assert!(*w_pm < 1.0);
        assert_rel("pm freq", m.pm_freq_rad_s.unwrap(), *w_pm, 1e-9);
        assert_abs("pm", m.pm_deg.unwrap(), pm_of(l(*w_pm)), 1e-7);
        let dm = gains()
            .map(|(_, w)| pm_of(l(*w)).rem_euclid(360.0).to_radians() / w)
            .fold(f64::INFINITY, f64::min);
        assert_rel("dm", m.dm_s.unwrap(), dm, 1e-7);

        let extra = m.evaluations - grid.len();
        println!(
            "resonance: grid {} points, {} crossovers, {extra} extra evaluations",
            grid.len(),
            m.crossovers.len()
        );
        assert!(extra < 60 * m.crossovers.len());
        assert!(extra <= 15 * m.crossovers.len());
    }

    #[test]
    fn hidden_resonance_pair_between_grid_points_is_found() {
        // A coarse grid with the two points nearest the peak both below 0 dB: no sign change,
        // the extremum search must find the pair.
        let k = gain_for_peak(1.005);
        let l = flexible_loop(k, ZETA, WF);
        let (w_peak, peak) = dense_peak(&l, 0.95 * WF, 1.05 * WF);
        let mut grid = logspace(0.01, 100.0, 81);
        grid.push(w_peak * (1.0 - 0.6 * ZETA));
        grid.push(w_peak * (1.0 + 0.5 * ZETA));
        grid.sort_by(f64::total_cmp);
        assert!(grid.iter().all(|&w| l(w).norm() < 1.0 || w < 2.0));
        assert!(peak > 1.0);

        let reference = dense_crossings(&l, 0.01, 100.0, 2_000_000);
        let m = loop_margins(&mut |w| l(w), &grid, &MarginOptions::default());
        let gain = of_kind(&m, CrossoverKind::Gain);
        let ref_gain: Vec<f64> = reference
            .iter()
            .filter(|(kind, _)| *kind == CrossoverKind::Gain)
            .map(|(_, w)| *w)
            .collect();
        assert_eq!(gain.len(), 3, "{:?}", m.crossovers);
        for (c, w) in gain.iter().zip(&ref_gain) {
            assert_rel("gain crossover", c.freq_rad_s, *w, 1e-9);
            assert_abs("PM", c.margin, pm_of(l(*w)), 1e-5);
        }

        // With the search disabled the pair is (as expected) missed.
        let blind = MarginOptions {
            extremum_window_db: 0.0,
            ..Default::default()
        };
        let m_blind = loop_margins(&mut |w| l(w), &grid, &blind);
        assert_eq!(of_kind(&m_blind, CrossoverKind::Gain).len(), 1);
        println!(
            "hidden pair: {} extra evaluations with search, {} without",
            m.evaluations - grid.len(),
            m_blind.evaluations - grid.len()
        );
        assert!(m.evaluations - m_blind.evaluations < 60 * 2);
    }

    #[test]
    fn local_model_lowest_finds_the_minimum_between_its_samples() {
        // A lightly damped one-pole model, L = a₀/(1 + b₁s): near the pole the locus sweeps
        // half a circle, and the angle of −L from the negative real axis passes through 0
        // where the locus crosses it, away from the pole frequency and between the screen's
        // samples. The screen's minimum must find that zero, far closer than the samples do.
        let wk = 2.0;
        let model = LocalModel {
            wk,
            a0: c64::new(-1.0, -0.3),
            a1: c64::new(0.0, 0.0),
            // Pole at s = −1/b₁ = (−0.004 + 1.0137j): ω ≈ 2.027 rad/s, ζ ≈ 0.004; the locus
            // crosses the axis at ω ≈ 2.001 rad/s.
            b1: -c64::new(1.0, 0.0) / c64::new(-0.004, 1.0137),
        };
        let objective = |p: &Point| p.angle_from_negative_axis().abs();
        let at = |x: f64| {
            let w = x.exp();
            objective(&Point {
                x,
                w,
                l: model.at(w),
            })
        };
        let (xa, xb) = (1.5f64.ln(), 3.0f64.ln());
        let n = 2_000_000;
        let dense = (0..=n)
            .map(|i| at(xa + (xb - xa) * i as f64 / n as f64))
            .fold(f64::INFINITY, f64::min);
        let sampled = (0..=SCREEN_POINTS)
            .map(|i| at(xa + (xb - xa) * i as f64 / SCREEN_POINTS as f64))
            .fold(f64::INFINITY, f64::min);
        let lowest = model.lowest(xa, xb, &objective);
        assert!(dense < 1e-4, "the locus crosses the axis: {dense}");
        assert!(sampled > 1e-2, "between samples: {sampled}");
        assert!(
            lowest >= 0.0 && lowest <= dense + 1e-6,
            "lowest {lowest}, dense {dense}"
        );
    }

    #[test]
    fn local_model_screen_keeps_every_hidden_pair_and_skips_clear_peaks() {
        let blind = MarginOptions {
            extremum_window_db: 0.0,
            ..Default::default()
        };
        let extra = |l: &dyn Fn(f64) -> c64, grid: &[f64]| {
            let m = loop_margins(&mut |w| l(w), grid, &MarginOptions::default());
            let m_blind = loop_margins(&mut |w| l(w), grid, &blind);
            (m.clone(), m.evaluations - m_blind.evaluations)
        };
        for zeta in [0.002, 0.005, 0.02, 0.05] {
            let unit = flexible_loop(1.0, zeta, WF);
            let (w_peak, p1) = dense_peak(&unit, 0.9 * WF, 1.1 * WF);
            for peak in [0.5, 0.8, 0.97, 1.002, 1.02, 1.2] {
                let l = flexible_loop(peak / p1, zeta, WF);
                // On the analysis grid, which clusters points at the mode: a peak 6.0 or
                // 1.9 dB below 0 dB is clear of the screen's 0.43 dB (plus the model's error)
                // and costs nothing beyond the grid; one 0.26 dB below is still searched.
                let grid = analysis_grid(0.01, 100.0, 60, 0.0, &flex_poles(zeta, WF));
                let hidden = dense_crossings(&l, 0.9 * WF, 1.1 * WF, 400_000)
                    .into_iter()
                    .filter(|(kind, _)| *kind == CrossoverKind::Gain)
                    .count();
                assert_eq!(
                    hidden,
                    if peak > 1.0 { 2 } else { 0 },
                    "ζ {zeta}, peak {peak}"
                );
                let (m, cost) = extra(&l, &grid);
                let resonant = |m: &LoopMargins| {
                    of_kind(m, CrossoverKind::Gain)
                        .iter()
                        .filter(|c| c.freq_rad_s > 0.9 * WF)
                        .count()
                };
                assert_eq!(
                    resonant(&m),
                    hidden,
                    "ζ {zeta}, peak {peak}: {:?}",
                    m.crossovers
                );
                if peak <= 0.8 {
                    assert_eq!(cost, 0, "ζ {zeta}, peak {peak}: searched");
                } else if peak < 1.0 {
                    assert!(cost > 0, "ζ {zeta}, peak {peak}: screened out");
                }
                // A coarse grid with two points either side of the peak, both below 0 dB
                // whenever the peak is above: every pair the dense reference finds is found.
                let u = 1.05 * (peak * peak - 1.0).max(0.0).sqrt() + 0.05;
                for (below, above) in [(u, 1.3 * u), (1.7 * u, u)] {
                    let mut grid = logspace(0.01, 100.0, 81);
                    grid.push(w_peak * (1.0 - below * zeta));
                    grid.push(w_peak * (1.0 + above * zeta));
                    grid.sort_by(f64::total_cmp);
                    let what = format!("ζ {zeta}, peak {peak}, offsets −{below:.3}ζ/+{above:.3}ζ");
                    let (m, _) = extra(&l, &grid);
                    assert_eq!(resonant(&m), hidden, "{what}: {:?}", m.crossovers);
                }
            }
        }
    }

    /// [`loop_margins_on_grid`] on `l` sampled at `grid`.
    fn margins_on_grid(l: &dyn Fn(f64) -> c64, grid: &[f64], opts: &MarginOptions) -> LoopMargins {
        let ln_w: Vec<f64> = grid.iter().map(|w| w.ln()).collect();
        let values: Vec<c64> = grid.iter().map(|&w| l(w)).collect();
        let on_grid = GridResponse {
            w: grid,
            ln_w: &ln_w,
            l: &values,
        };
        loop_margins_on_grid(on_grid, &mut |w| l(w), opts)
    }

    #[test]
    fn presampled_grid_gives_the_same_margins() {
        // Crossovers, hidden pairs and a flex-band peak, with and without an axis pole on
        // the grid (a non-finite sample is skipped either way).
        let flex = MarginOptions {
            flex_band_rad_s: Some((5.0, 20.0)),
            ..Default::default()
        };
        let grid = analysis_grid(0.01, 100.0, 20, 0.0, &flex_poles(ZETA, WF));
        type Case = (Box<dyn Fn(f64) -> c64>, Vec<f64>, MarginOptions);
        let cases: Vec<Case> = vec![
            (
                Box::new(third_order(3.0)),
                logspace(0.01, 100.0, 81),
                MarginOptions::default(),
            ),
            (
                Box::new(flexible_loop(gain_for_peak(1.004), ZETA, WF)),
                grid.clone(),
                flex.clone(),
            ),
            (
                Box::new(flexible_loop(gain_for_peak(0.5), ZETA, WF)),
                grid,
                flex,
            ),
            (
                Box::new(|w: f64| c64::new(1.0, 0.0) / (jw(w) * (jw(w) * jw(w) + 1.0))),
                logspace(0.1, 10.0, 41),
                MarginOptions::default(),
            ),
        ];
        for (l, grid, opts) in &cases {
            let a = loop_margins(&mut |w| l(w), grid, opts);
            assert!(!a.crossovers.is_empty());
            assert_eq!(margins_on_grid(l, grid, opts), a);
        }
    }

    #[test]
    fn loop_gains_beyond_the_squared_range_give_the_same_crossover() {
        // k/(jω)³ reaches |L| = 1e180 at ω = 1e-60, where |L|² overflows: the scan then
        // orders the samples by ln|L| itself and finds the same crossover, ω = k^{1/3}, with
        // PM = −90°.
        let k = 8.0;
        let l = move |w: f64| c64::new(k, 0.0) / (jw(w) * jw(w) * jw(w));
        let wide = logspace(1e-60, 1e3, 400);
        let m = margins_on_grid(&l, &wide, &MarginOptions::default());
        assert_rel("crossover", m.pm_freq_rad_s.unwrap(), 2.0, 1e-9);
        assert_abs("PM", m.pm_deg.unwrap(), -90.0, 1e-9);
        assert_eq!(
            m,
            loop_margins(&mut |w| l(w), &wide, &MarginOptions::default())
        );
    }

    #[test]
    fn flex_margin_is_the_band_peak() {
        // Peak at −6.02 dB: the flex margin is +6.02 dB.
        let k = gain_for_peak(0.5);
        let l = flexible_loop(k, ZETA, WF);
        let (w_peak, peak) = dense_peak(&l, 5.0, 20.0);
        assert_rel("set-up", peak, 0.5, 1e-9);
        let opts = MarginOptions {
            flex_band_rad_s: Some((5.0, 20.0)),
            ..Default::default()
        };
        for grid in [
            analysis_grid(0.01, 100.0, 20, 0.0, &flex_poles(ZETA, WF)),
            logspace(0.01, 100.0, 81),
        ] {
            // Both resolve the peak: the plain grid through the extremum search around its
            // nearest point.
            let m = loop_margins(&mut |w| l(w), &grid, &opts);
            // The peak search stops at 1e-6 in ln ω: the value is off by ½·tol²/ζ² neper at
            // most (2·10⁻⁷ dB at this ζ; see EXTREMUM_LN_W_TOL).
            assert_abs("flex gm", m.flex_gm_db.unwrap(), -20.0 * peak.log10(), 2e-7);
            assert_rel(
                "flex peak freq",
                m.flex_peak_freq_rad_s.unwrap(),
                w_peak,
                1e-6,
            );
            // The resonance no longer crosses: only the rigid-body crossover and the phase
            // crossover near the resonance remain.
            assert_eq!(of_kind(&m, CrossoverKind::Gain).len(), 1);
            println!(
                "flex: {} extra evaluations (edges + reused peak search)",
                m.evaluations - grid.len()
            );
        }

        // A band without a resonance: the peak is at its lower edge.
        let rigid = flexible_loop(1.0, ZETA, 1000.0);
        let opts = MarginOptions {
            flex_band_rad_s: Some((3.0, 30.0)),
            ..Default::default()
        };
        let m = loop_margins(&mut |w| rigid(w), &logspace(0.01, 100.0, 81), &opts);
        assert_rel(
            "edge peak",
            m.flex_gm_db.unwrap(),
            -20.0 * rigid(3.0).norm().log10(),
            1e-12,
        );
        assert_eq!(m.flex_peak_freq_rad_s, Some(3.0));
    }

    #[test]
    fn flex_peaks_bounded_below_the_best_are_not_refined() {
        // Two modes in the band. The lower one's peak is the band's; the other, 9 dB lower
        // (far beyond the model's 0.43 dB clearance), is not refined, so the search costs what
        // refining the single largest maximum costs. With the second peak 0.1 dB lower it is
        // refined too.
        let w2 = 14.3;
        let two_modes = |k: f64, beta: f64| {
            move |w: f64| {
                let s = jw(w);
                let mode =
                    |wf: f64| c64::new(wf * wf, 0.0) / (s * s + 2.0 * ZETA * wf * s + wf * wf);
                (mode(WF) + mode(w2) * beta) * k / (s * (s + 1.0))
            }
        };
        let grid = analysis_grid(
            0.01,
            100.0,
            20,
            0.0,
            &[flex_poles(ZETA, WF), flex_poles(ZETA, w2)].concat(),
        );
        let opts = MarginOptions {
            flex_band_rad_s: Some((5.0, 20.0)),
            ..Default::default()
        };
        let single = MarginOptions {
            flex_refine_count: 1,
            ..opts.clone()
        };
        let unit = two_modes(1.0, 1.0);
        let (_, p1) = dense_peak(&unit, 0.95 * WF, 1.05 * WF);
        let (_, p2) = dense_peak(&unit, 0.95 * w2, 1.05 * w2);
        for (below_db, refined_too) in [(9.0, false), (0.1, true)] {
            // Peak 1 at −6 dB, peak 2 `below_db` lower (the modes barely overlap).
            let k = 0.5 / p1;
            let beta = p1 / p2 * 10f64.powf(-below_db / 20.0);
            let l = two_modes(k, beta);
            let (_, peak) = dense_peak(&l, 5.0, 20.0);
            let (_, second) = dense_peak(&l, 0.95 * w2, 1.05 * w2);
            assert!((20.0 * (peak / second).log10() - below_db).abs() < 0.05);
            let m = loop_margins(&mut |w| l(w), &grid, &opts);
            assert_abs("flex gm", m.flex_gm_db.unwrap(), -20.0 * peak.log10(), 2e-7);
            let m1 = loop_margins(&mut |w| l(w), &grid, &single);
            assert_eq!(
                m.evaluations > m1.evaluations,
                refined_too,
                "{below_db} dB: {} evaluations, {} refining one maximum",
                m.evaluations,
                m1.evaluations
            );
        }
    }

    #[test]
    fn low_gain_loops_have_no_gain_crossover() {
        // 0.01/((s+1)(s+2)): phase never reaches −180°, |L| < 1: no crossovers at all.
        let l = |w: f64| {
            let s = jw(w);
            c64::new(0.01, 0.0) / ((s + 1.0) * (s + 2.0))
        };
        let m = loop_margins(
            &mut |w| l(w),
            &logspace(0.01, 100.0, 81),
            &Default::default(),
        );
        assert!(m.crossovers.is_empty(), "{:?}", m.crossovers);
        assert_eq!(
            (m.pm_deg, m.dm_s, m.gm_high_db, m.gm_low_db),
            (None, None, None, None)
        );
        assert_eq!(m.evaluations, 81);

        // 0.01/(s+1)³: phase crossover at √3 with |L| = 0.01/8, GM = 20 log10(800).
        let l = |w: f64| {
            let s = jw(w) + 1.0;
            c64::new(0.01, 0.0) / (s * s * s)
        };
        let m = loop_margins(
            &mut |w| l(w),
            &logspace(0.01, 100.0, 81),
            &Default::default(),
        );
        assert_eq!(m.pm_deg, None);
        assert_eq!(m.dm_s, None);
        assert_abs(
            "gm_high",
            m.gm_high_db.unwrap(),
            20.0 * 800f64.log10(),
            1e-9,
        );
        assert_rel(
            "gm_high freq",
            m.gm_high_freq_rad_s.unwrap(),
            3f64.sqrt(),
            1e-9,
        );
    }

    #[test]
    fn positive_axis_bracket_is_rejected_quickly() {
        // A locus turning from 100° to −30° between two grid points: Im L changes sign with
        // Re L < 0 at one end, but it crosses the real axis on the positive side. The sine
        // residual converges there like at a genuine root (and the root is rejected); arg(−L)
        // would jump by 2π there and cost a bisection to the jump (28 evaluations here).
        let l = |w: f64| {
            let turn = (100.0 - 130.0 * (w.ln() / 0.1)).to_radians();
            c64::from_polar(0.5, turn)
        };
        let m = loop_margins(&mut |w| l(w), &[1.0, 0.1f64.exp()], &Default::default());
        assert!(m.crossovers.is_empty(), "{:?}", m.crossovers);
        assert!(m.evaluations <= 2 + 8, "{} evaluations", m.evaluations);
    }

    #[test]
    fn axis_pole_is_skipped_and_not_mistaken_for_a_crossing() {
        // L = (s+1)/(s(s²+4)): infinite at ω = 2 (a grid point). Im L flips sign through the
        // pole with Re L < 0 just above it, which must not be reported as a phase crossover.
        // Gain crossovers: y = ω² solves y³ − 8y² + 15y − 1 = 0.
        let l = |w: f64| {
            let s = jw(w);
            (s + 1.0) / (s * (s * s + 4.0))
        };
        let mut grid = logspace(0.01, 100.0, 81);
        grid.push(2.0);
        grid.sort_by(f64::total_cmp);
        assert!(!l(2.0).re.is_finite() || !l(2.0).im.is_finite());
        let m = loop_margins(&mut |w| l(w), &grid, &Default::default());
        assert!(
            of_kind(&m, CrossoverKind::Phase).is_empty(),
            "{:?}",
            m.crossovers
        );
        let cubic = |y: f64| y * y * y - 8.0 * y * y + 15.0 * y - 1.0;
        let roots = [
            bisect(&cubic, 0.0, 1.0),
            bisect(&cubic, 2.0, 3.0),
            bisect(&cubic, 5.0, 6.0),
        ];
        let gain = of_kind(&m, CrossoverKind::Gain);
        assert_eq!(gain.len(), 3, "{:?}", m.crossovers);
        for (c, y) in gain.iter().zip(roots) {
            assert_rel("gain crossover", c.freq_rad_s, y.sqrt(), 1e-9);
            assert_abs("PM", c.margin, pm_of(l(y.sqrt())), 1e-6);
        }
    }

    #[test]
    fn crossings_exactly_on_grid_points_are_reported_once() {
        // 2/s: |L| = 1 exactly at ω = 2, PM = 90°.
        let mut grid = logspace(0.1, 10.0, 21);
        grid.push(2.0);
        grid.sort_by(f64::total_cmp);
        let mut integrator = |w: f64| c64::new(0.0, -2.0 / w);
        let m = loop_margins(&mut integrator, &grid, &Default::default());
        assert_eq!(m.crossovers.len(), 1);
        assert_eq!(m.pm_freq_rad_s, Some(2.0));
        assert_eq!(m.pm_deg, Some(90.0));
        assert_rel("DM", m.dm_s.unwrap(), PI / 4.0, 1e-15);
        assert_eq!(m.evaluations, grid.len());

        // Synthetic locus crossing the negative real axis exactly at the grid point ω = 2.
        let mut synthetic = |w: f64| c64::new(-0.5, w - 2.0);
        let m = loop_margins(&mut synthetic, &grid, &Default::default());
        let phase = of_kind(&m, CrossoverKind::Phase);
        assert_eq!(phase.len(), 1);
        assert_eq!(phase[0].freq_rad_s, 2.0);
        assert_abs("gm", m.gm_high_db.unwrap(), 20.0 * 2f64.log10(), 1e-12);

        // A constant loop on the negative real axis is degenerate: reported once.
        let m = loop_margins(&mut |_| c64::new(-0.5, 0.0), &grid, &Default::default());
        assert_eq!(of_kind(&m, CrossoverKind::Phase).len(), 1);
    }

    #[test]
    fn grazing_pairs_are_found_by_extremum_search() {
        let grid = logspace(0.1, 10.0, 41);
        let step = grid[1].ln() - grid[0].ln();
        // Midway between two grid points, so both are outside the pair.
        let x0 = grid[26].ln() + 0.5 * step;
        let eps: f64 = 1e-4;
        let roots = [(x0 - eps.sqrt()).exp(), (x0 + eps.sqrt()).exp()];
        let bump = move |w: f64| 0.1 * ((w.ln() - x0).powi(2) - eps);

        // Phase: L = −0.5·e^{jθ}, θ dipping just below zero: two phase crossovers, GM 6.02 dB.
        let mut grazing_phase = |w: f64| c64::from_polar(0.5, bump(w)) * -1.0;
        let m = loop_margins(&mut grazing_phase, &grid, &Default::default());
        let phase = of_kind(&m, CrossoverKind::Phase);
        assert_eq!(phase.len(), 2, "{:?}", m.crossovers);
        for (c, w) in phase.iter().zip(roots) {
            assert_rel("phase crossover", c.freq_rad_s, w, 1e-9);
            assert_abs("GM", c.margin, 20.0 * 2f64.log10(), 1e-9);
        }
        let extra = m.evaluations - grid.len();
        println!("grazing phase pair: {extra} extra evaluations");
        assert!(extra < 60 * 2);

        // Gain: |L| = e^{bump}, dipping just below 1, phase −90°: two gain crossovers, PM 90°.
        let mut grazing_gain = |w: f64| c64::new(0.0, -bump(w).exp());
        let m = loop_margins(&mut grazing_gain, &grid, &Default::default());
        let gain = of_kind(&m, CrossoverKind::Gain);
        assert_eq!(gain.len(), 2, "{:?}", m.crossovers);
        for (c, w) in gain.iter().zip(roots) {
            assert_rel("gain crossover", c.freq_rad_s, w, 1e-9);
            assert_abs("PM", c.margin, 90.0, 1e-9);
        }
        assert!(m.evaluations - grid.len() < 60 * 2);
    }

    #[test]
    fn degenerate_input_never_panics() {
        let opts = MarginOptions {
            flex_band_rad_s: Some((1.0, 10.0)),
            ..Default::default()
        };
        let l = third_order(1.0);
        let empty = loop_margins(&mut |w| l(w), &[], &opts);
        assert!(empty.crossovers.is_empty());
        assert_eq!(empty.pm_deg, None);

        let nan = loop_margins(
            &mut |_| c64::new(f64::NAN, 0.0),
            &logspace(0.1, 10.0, 11),
            &opts,
        );
        assert!(nan.crossovers.is_empty());
        assert_eq!(nan.flex_gm_db, None);

        // Junk grid entries are ignored; an unsorted grid gives the sorted grid's answer.
        let clean = logspace(0.01, 100.0, 81);
        let mut junk = clean.clone();
        junk.reverse();
        junk.extend([0.0, -1.0, f64::NAN, f64::INFINITY]);
        let a = loop_margins(&mut |w| l(w), &clean, &Default::default());
        let b = loop_margins(&mut |w| l(w), &junk, &Default::default());
        assert_eq!(a.crossovers, b.crossovers);

        // Bad tolerance falls back to the default rather than looping or panicking.
        let weird = MarginOptions {
            rel_tol: f64::NAN,
            extremum_window_db: f64::NAN,
            extremum_window_deg: f64::NAN,
            flex_band_rad_s: Some((f64::NAN, 2.0)),
            ..Default::default()
        };
        let c = loop_margins(&mut |w| l(w), &clean, &weird);
        assert_eq!(a.crossovers, c.crossovers);
        assert_eq!(c.flex_gm_db, None);
    }

    #[test]
    fn many_mode_loop_matches_brute_force() {
        // A rigid loop with twelve lightly damped pole/zero dipoles (structural modes seen
        // through a sensor slightly off their node lines): many peaks, notches and 360° phase
        // swings, several peaks crossing 0 dB, phase crossovers inside the modes.
        let modes: Vec<(f64, f64, f64, f64)> = (0..12)
            .map(|i| {
                let wp = 3.0 * 1.3f64.powi(i);
                let zp = 0.004 + 0.0015 * (i % 4) as f64;
                let wz = wp * if i % 2 == 0 { 1.04 } else { 0.95 };
                (wp, zp, wz, 0.6 * zp)
            })
            .collect();
        let loop_tf = {
            let modes = modes.clone();
            move |w: f64| {
                let s = jw(w);
                let mut l = c64::new(2.0, 0.0) / (s * (s * 0.5 + 1.0));
                for &(wp, zp, wz, zz) in &modes {
                    let num = (s * s + s * (2.0 * zz * wz) + wz * wz) / (wz * wz);
                    let den = (s * s + s * (2.0 * zp * wp) + wp * wp) / (wp * wp);
                    l *= num / den;
                }
                l
            }
        };
        let mut roots = Vec::new();
        for &(wp, zp, wz, zz) in &modes {
            roots.extend(flex_poles(zp, wp));
            roots.extend(flex_poles(zz, wz));
        }
        let grid = analysis_grid(0.01, 300.0, 20, 0.0, &roots);
        let m = loop_margins(&mut |w| loop_tf(w), &grid, &MarginOptions::default());
        let reference = dense_crossings(&loop_tf, 0.01, 300.0, 4_000_000);
        let gains = reference
            .iter()
            .filter(|c| c.0 == CrossoverKind::Gain)
            .count();
        assert!(gains >= 5, "{reference:?}");
        assert_eq!(
            m.crossovers.len(),
            reference.len(),
            "{:?}\n{reference:?}",
            m.crossovers
        );
        for (c, (kind, w)) in m.crossovers.iter().zip(&reference) {
            assert_eq!(c.kind, *kind);
            assert_rel("crossover", c.freq_rad_s, *w, 1e-9);
        }
        let extra = m.evaluations - grid.len();
        println!(
            "many modes: grid {} points, {} crossovers, {extra} extra evaluations",
            grid.len(),
            m.crossovers.len()
        );
        assert!(extra < 60 * m.crossovers.len());
    }

    /// Margins on a grid refined by [`refine_grid`], from the loop's values on it.
    fn margins_on_refined(l: &dyn Fn(f64) -> c64, base: &[f64]) -> (LoopMargins, Vec<f64>) {
        let (grid, values) = refine_grid(base, 1, &mut |w, out| out[0] = l(w));
        let ln_w: Vec<f64> = grid.iter().map(|w| w.ln()).collect();
        let on_grid = GridResponse {
            w: &grid,
            ln_w: &ln_w,
            l: &values,
        };
        let m = loop_margins_on_grid(on_grid, &mut |w| l(w), &MarginOptions::default());
        (m, grid)
    }

    #[test]
    fn a_refined_coarse_grid_finds_the_crossings_a_mode_hides_from_it() {
        // Rigid loops through a moderately damped mode (ζ = 0.11 and 0.15, too damped for the
        // grid's clusters) and a nearby zero pair: a pair of gain crossings, or of phase
        // crossings, falls between two points of a 5-per-decade grid. Refined, the grid
        // brackets every crossing that a 2-million-point scan finds, the margins have them to
        // 1e-9, and the refinement stays local.
        for (k, wp, zp, wz, zz) in [(5.0, 2.0, 0.11, 1.6, 0.055), (2.0, 2.0, 0.15, 2.2, 0.075)] {
            let l = move |w: f64| {
                let s = jw(w);
                let num = s * s / (wz * wz) + s * (2.0 * zz / wz) + 1.0;
                let den = s * s / (wp * wp) + s * (2.0 * zp / wp) + 1.0;
                c64::new(k, 0.0) / (s * (s * 0.5 + 1.0)) * num / den
            };
            let base = analysis_grid(0.01, 300.0, 5, 0.0, &[]);
            let reference = dense_crossings(&l, 0.01, 300.0, 2_000_000);
            assert!(reference.len() >= 3, "{reference:?}");
            let signs = |grid: &[f64]| {
                let v: Vec<c64> = grid.iter().map(|&w| l(w)).collect();
                v.windows(2)
                    .filter(|p| {
                        (p[0].norm() - 1.0) * (p[1].norm() - 1.0) < 0.0
                            || (p[0].im * p[1].im < 0.0 && (p[0].re < 0.0 || p[1].re < 0.0))
                    })
                    .count()
            };
            assert!(
                signs(&base) < reference.len(),
                "the base grid brackets them all"
            );
            let (m, grid) = margins_on_refined(&l, &base);
            assert_eq!(signs(&grid), reference.len(), "ωz = {wz}: {reference:?}");
            assert_eq!(m.crossovers.len(), reference.len(), "{:?}", m.crossovers);
            for (c, (kind, w)) in m.crossovers.iter().zip(&reference) {
                assert_eq!(c.kind, *kind);
                assert_rel("crossover", c.freq_rad_s, *w, 1e-9);
            }
            assert!(
                grid.len() < 2 * base.len(),
                "{} of {}",
                grid.len(),
                base.len()
            );
        }
    }

    #[test]
    fn refine_grid_leaves_no_interval_that_turns_or_swings_too_far() {
        // Two responses, one smooth and one through a ζ = 0.05 resonance and a delay: after
        // refinement, every interval either changes by at most the limits in both or is at the
        // finest step; the smooth one alone asks for nothing.
        let smooth = |w: f64| c64::new(1.0, 0.0) / (jw(w) + 1.0);
        let sharp = |w: f64| {
            let s = jw(w);
            let delay = c64::new((0.05 * w).cos(), -(0.05 * w).sin());
            delay * 100.0 / (s * s + s * (2.0 * 0.05 * 10.0) + 100.0)
        };
        let base = analysis_grid(0.1, 100.0, 10, 0.0, &[]);
        let (grid, _) = refine_grid(&base, 1, &mut |w, out| out[0] = smooth(w));
        assert_eq!(grid, base);
        let (grid, values) = refine_grid(&base, 2, &mut |w, out| {
            out[0] = smooth(w);
            out[1] = sharp(w);
        });
        assert!(grid.len() > base.len());
        assert!(base.iter().all(|w| grid.contains(w)));
        for k in 1..grid.len() {
            assert!(grid[k] > grid[k - 1]);
            let step = (grid[k] / grid[k - 1]).ln();
            for p in 0..2 {
                let (a, b) = (values[(k - 1) * 2 + p], values[k * 2 + p]);
                let want = if p == 0 {
                    smooth(grid[k])
                } else {
                    sharp(grid[k])
                };
                assert_eq!(b, want, "values belong to their frequencies");
                let turn = (b / a).arg().abs();
                let swing = (b.norm() / a.norm()).ln().abs();
                assert!(
                    (turn <= GRID_MAX_TURN_RAD && swing <= GRID_MAX_LN_GAIN_STEP)
                        || step <= 2.0 * GRID_MIN_LN_STEP * (1.0 + 1e-9),
                    "interval {k}: turn {turn}, swing {swing}, step {step}"
                );
            }
        }
    }

    #[test]
    fn analysis_grid_clusters_points_at_light_resonances() {
        let poles = flex_poles(ZETA, WF);
        let grid = analysis_grid(0.01, 100.0, 20, 0.0, &poles);
        assert_eq!(grid.first(), Some(&0.01));
        assert_eq!(grid.last(), Some(&100.0));
        assert!(grid.windows(2).all(|p| p[0] < p[1]));
        let wn = poles[0].norm();
        assert!(grid.contains(&wn));
        // 81 log points + ωn + 12 offsets (conjugate deduplicated), less the log point
        // 10^0.95 = 8.913 inside the span ωn·(1 ± 8ζ) = [8.81, 9.55]: the cluster's widest gap
        // (4ζ = 2 %) is finer than the log step (12 %).
        assert_eq!(grid.len(), 81 + 13 - 1);
        assert!(!grid.iter().any(|g| rel(*g, 10f64.powf(0.95)) < 1e-12));
        for u in CLUSTER_OFFSETS {
            for sign in [-1.0, 1.0] {
                let w = wn * (1.0 + sign * u * ZETA);
                assert!(grid.iter().any(|g| rel(*g, w) < 1e-12), "{w}");
            }
        }
        // No gap is wider than the log step.
        let step = 10f64.ln() / 20.0;
        assert!(grid
            .windows(2)
            .all(|p| (p[1] / p[0]).ln() <= step * (1.0 + 1e-12)));
        // A cluster coarser than the log grid (ζ = 0.05: widest gap ln(0.8/0.6) = 0.29)
        // keeps the log points inside it.
        assert_eq!(
            analysis_grid(0.01, 100.0, 20, 0.0, &flex_poles(0.05, WF)).len(),
            81 + 13
        );
        // Well damped poles and points outside the range add nothing.
        let plain = analysis_grid(
            0.01,
            100.0,
            20,
            0.0,
            &[c64::new(-1.0, 1.0), c64::new(-0.01, 500.0)],
        );
        assert_eq!(plain.len(), 81);
        assert!(analysis_grid(0.0, 100.0, 20, 0.0, &poles).is_empty());

        // With a delay: log-spaced up to where τ turns the phase by DELAY_PHASE_STEP_RAD per
        // log step, uniform in ω above it, and nothing changes below that point.
        let (tau, log_step) = (0.05, 10f64.ln() / 20.0);
        let w_turn = DELAY_PHASE_STEP_RAD / (tau * log_step);
        let delayed = analysis_grid(0.01, 300.0, 20, tau, &[]);
        assert_eq!((delayed[0], *delayed.last().unwrap()), (0.01, 300.0));
        for p in delayed.windows(2) {
            let (ln_gap, phase_gap) = ((p[1] / p[0]).ln(), (p[1] - p[0]) * tau);
            assert!(ln_gap <= log_step * (1.0 + 1e-12), "{p:?}");
            assert!(p[0] < w_turn * 0.999 || phase_gap <= DELAY_PHASE_STEP_RAD * (1.0 + 1e-12));
        }
        let below = |g: &[f64]| g.iter().filter(|&&w| w < w_turn * 0.999).count();
        let plain = analysis_grid(0.01, 300.0, 20, 0.0, &[]);
        assert_eq!(below(&delayed), below(&plain));
        let above = delayed.len() - below(&delayed);
        let expected = ((300.0 - w_turn) * tau / DELAY_PHASE_STEP_RAD).ceil() as usize;
        assert!(
            (expected..=expected + 1).contains(&above),
            "{above} vs {expected}"
        );
        assert!(analysis_grid(10.0, 1.0, 20, 0.0, &poles).is_empty());
        assert_eq!(analysis_grid(1.0, 1.0, 20, 0.0, &[]), vec![1.0]);
    }
}
