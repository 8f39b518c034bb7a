//! Adaptive Gauss–Kronrod (G7/K15) quadrature of small vector integrands.
//!
//! The Fourier integrals of a describing function are split at the switching
//! instants, so every piece handed to this routine is smooth (a constant or
//! polynomial characteristic times `sin θ`/`cos θ`). On such pieces the
//! 15-point Kronrod rule is accurate to rounding on the first panel and the
//! embedded 7-point Gauss rule gives a (pessimistic) error estimate; the
//! bisection only does work when a user-defined characteristic hides a kink
//! or jump from `switching_points`.

// The nodes and weights are quoted with QUADPACK's published digits.
/// Kronrod abscissae on [-1, 1] (positive half, descending; last is 0).
#[allow(clippy::excessive_precision)]
const XGK: [f64; 8] = [
    0.991_455_371_120_812_639_206_854_697_526_329,
    0.949_107_912_342_758_524_526_189_684_047_851,
    0.864_864_423_359_769_072_789_712_788_640_926,
    0.741_531_185_599_394_439_863_864_773_280_788,
    0.586_087_235_467_691_130_294_144_845_693_013,
    0.405_845_151_377_397_166_906_606_412_076_961,
    0.207_784_955_007_898_467_600_689_403_773_245,
    0.0,
];

/// Kronrod weights matching [`XGK`].
#[allow(clippy::excessive_precision)]
const WGK: [f64; 8] = [
    0.022_935_322_010_529_224_963_732_008_058_970,
    0.063_092_092_629_978_553_290_700_663_189_204,
    0.104_790_010_322_250_183_839_876_322_541_518,
    0.140_653_259_715_525_918_745_189_590_510_238,
    0.169_004_726_639_267_902_826_583_426_598_550,
    0.190_350_578_064_785_409_913_256_402_421_014,
    0.204_432_940_075_298_892_414_161_999_234_649,
    0.209_482_141_084_727_828_012_999_174_891_714,
];

/// Gauss weights for the abscissae `XGK[1], XGK[3], XGK[5]` and the centre.
#[allow(clippy::excessive_precision)]
const WG: [f64; 4] = [
    0.129_484_966_168_869_693_270_611_432_679_082,
    0.279_705_391_489_276_667_901_467_771_423_780,
    0.381_830_050_505_118_944_950_369_775_488_975,
    0.417_959_183_673_469_387_755_102_040_816_327,
];

/// Outcome of [`integrate`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct Quadrature<const N: usize> {
    pub value: [f64; N],
    /// Sum of the accepted panels' |K15 − G7| estimates (Euclidean norm over
    /// the components).
    pub error: f64,
    /// Whether every panel met its share of the tolerance.
    pub converged: bool,
}

/// One G7/K15 panel: returns the Kronrod estimate and |K15 − G7|.
fn panel<const N: usize, F: FnMut(f64) -> [f64; N]>(f: &mut F, a: f64, b: f64) -> ([f64; N], f64) {
    let centre = 0.5 * (a + b);
    let half = 0.5 * (b - a);
    let fc = f(centre);
    let mut kronrod = [0.0; N];
    let mut gauss = [0.0; N];
    for c in 0..N {
        kronrod[c] = WGK[7] * fc[c];
        gauss[c] = WG[3] * fc[c];
    }
    for (j, (&x, &w)) in XGK.iter().zip(WGK.iter()).take(7).enumerate() {
        let dx = half * x;
        let f1 = f(centre - dx);
        let f2 = f(centre + dx);
        for c in 0..N {
            let s = f1[c] + f2[c];
            kronrod[c] += w * s;
            if j % 2 == 1 {
                gauss[c] += WG[j / 2] * s;
            }
        }
    }
    let mut err2 = 0.0;
    for c in 0..N {
        kronrod[c] *= half;
        let d = kronrod[c] - gauss[c] * half;
        err2 += d * d;
    }
    (kronrod, err2.sqrt())
}

/// Integrates `f` over `[a, b]` to the absolute tolerance `abs_tol` by
/// bisection of the panels whose error estimate exceeds their length-share of
/// the tolerance. At most `max_panels` panels are evaluated; if the budget runs
/// out the best estimate is returned with `converged = false`.
pub(crate) fn integrate<const N: usize, F: FnMut(f64) -> [f64; N]>(
    f: &mut F,
    a: f64,
    b: f64,
    abs_tol: f64,
    max_panels: usize,
) -> Quadrature<N> {
    let mut value = [0.0; N];
    let mut error = 0.0;
    let mut converged = true;
    let total = b - a;
    if total <= 0.0 {
        return Quadrature {
            value,
            error,
            converged,
        };
    }
    // Panels narrower than this are accepted as they are: bisecting further
    // cannot help in double precision.
    let min_width = total * 1e-14;
    let mut evaluated = 1;
    let mut stack = vec![(a, b, panel(f, a, b))];
    while let Some((lo, hi, (est, err))) = stack.pop() {
        let width = hi - lo;
        let share = abs_tol * width / total;
        let budget_left = evaluated + 2 <= max_panels;
        if err <= share || width <= min_width || !budget_left {
            if err > share && width > min_width {
                converged = false;
            }
            for c in 0..N {
                value[c] += est[c];
            }
            error += err;
            continue;
        }
        let mid = 0.5 * (lo + hi);
        let left = panel(f, lo, mid);
        let right = panel(f, mid, hi);
        evaluated += 2;
        stack.push((lo, mid, left));
        stack.push((mid, hi, right));
    }
    Quadrature {
        value,
        error,
        converged,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smooth_integrands_converge_to_rounding_on_one_panel() {
        let mut calls = 0;
        let q = integrate(
            &mut |x: f64| {
                calls += 1;
                [x.sin(), x.cos(), x.exp()]
            },
            0.0,
            1.0,
            1e-14,
            100,
        );
        assert!(q.converged);
        assert!((q.value[0] - (1.0 - 1f64.cos())).abs() < 1e-15);
        assert!((q.value[1] - 1f64.sin()).abs() < 1e-15);
        assert!((q.value[2] - (1f64.exp() - 1.0)).abs() < 1e-15);
        assert_eq!(calls, 15);
    }

    #[test]
    fn hidden_jump_is_resolved_by_bisection() {
        // A step at an irrational point not aligned with any bisection.
        let jump = 1.0 / 3f64.sqrt();
        let q = integrate(
            &mut |x: f64| [if x > jump { 1.0 } else { 0.0 }],
            0.0,
            1.0,
            1e-12,
            10_000,
        );
        assert!(q.converged);
        assert!((q.value[0] - (1.0 - jump)).abs() < 1e-12);
    }
}
