//! Continuous-time algebraic Riccati equation (CARE) and the LQR state-feedback gain.
//!
//! [`solve_care`] returns the *stabilising* solution `X = Xᵀ` of
//!
//! ```text
//! AᵀX + XA − XBR⁻¹BᵀX + Q = 0,      A − BR⁻¹BᵀX Hurwitz,
//! ```
//!
//! and [`lqr`] the optimal state feedback `u = −Kx`, `K = R⁻¹BᵀX`, that minimises
//! `∫ xᵀQx + uᵀRu dt` for `ẋ = Ax + Bu`.
//!
//! # Method
//!
//! The solver runs once per controller design, so it favours robustness over speed; it only
//! needs LU, QR, Cholesky and eigenvalues because faer's real Schur form and its reordering
//! (the building blocks of the classical Laub/Arnold–Laub method used by SciPy and SLICOT)
//! are not public.
//!
//! 1. **Validation.** Shapes, finiteness, `R` symmetric positive definite (by its
//!    eigenvalues, so a numerically singular `R` is refused rather than inverted) and `Q`
//!    symmetric. `G = BR⁻¹Bᵀ` is formed as `B̂B̂ᵀ` with `B̂ = BL⁻ᵀ`, `R = LLᵀ`, so it is
//!    symmetric positive semidefinite by construction.
//! 2. **Symplectic balancing.** A state scaling `x = Dx̃` by powers of two (exact in floating
//!    point) maps the problem to `(D⁻¹AD, D⁻¹B, DQD)` and the solution to `DXD`. `D` is chosen
//!    by Osborne-style coordinate descent on the Frobenius norm of the Hamiltonian (Benner,
//!    *Symplectic balancing of Hamiltonian matrices*, 2001). Flight-vehicle models mix units
//!    (metres of altitude next to radians of incidence) and this scaling is what keeps the
//!    sign iteration's LU factorisations accurate on them.
//! 3. **Imaginary-axis screening.** Eigenvalues of the Hamiltonian on the imaginary axis (no
//!    stabilising solution exists) come, for `Q ⪰ 0`, from modes of `A` on the axis that are
//!    uncontrollable or not weighted by `Q`. Such modes are found with the Hautus tests on the
//!    eigenvalues of `A` near the axis and reported as [`RiccatiError::NotStabilizable`] or
//!    [`RiccatiError::NotDetectable`], which tells a designer what to fix (e.g. an integrator
//!    state left out of `Q`). Only near-axis modes are tested because unstable uncontrollable
//!    modes off the axis are caught more cheaply by the closed-loop checks below. Should a
//!    later stage fail, the tests are repeated with looser tolerances to name the cause: the
//!    computed eigenvalues of a chain of k integrators are off by about `ε^{1/k}`.
//! 4. **Matrix sign function** of `H = [[A, −G], [−Q, −Aᵀ]]` by Newton's iteration with
//!    determinant scaling, in Byers' symmetric form: `W = JH` is symmetric, and iterating on
//!    `W` keeps the Hamiltonian structure exactly (eigenvalues stay in `±λ` pairs).
//! 5. **Initial solution** `X₀` from the stable invariant subspace `ker(sign(H) + I)`, which is
//!    spanned by `[I; X]`: the overdetermined `2n × n` system of Byers / Roberts is solved in
//!    the least-squares sense by Householder QR.
//! 6. **Newton–Kleinman refinement.** Each step solves the Lyapunov equation
//!    `(A − BK)ᵀX⁺ + X⁺(A − BK) + Q + KᵀRK = 0`, in its algebraically identical
//!    defect-correction form `A_cᵀΔ + ΔA_c = −𝓡(X)`, `X⁺ = X + Δ`, where `𝓡` is the CARE
//!    residual. In that form an inexact Lyapunov solve only slows convergence down (like
//!    iterative refinement), so the attainable residual is set by how accurately `𝓡(X)` can be
//!    evaluated (see [`CareSolution::residual`]), not by the accuracy of the Lyapunov solver. The
//!    Lyapunov equations are solved with the sign function of `[[A_cᵀ, W], [0, −A_c]]`
//!    (Roberts' iteration). Bartels–Stewart on a real Schur form would be more accurate but
//!    faer's Schur form is private; the complex eigenvector variant needs `A_c` diagonalisable
//!    with well-conditioned eigenvectors, which LQR closed loops (often close to defective)
//!    do not guarantee. The sign iteration needs only inverses, its relative error grows with
//!    the conditioning of `A_c` (about 1e-9 at κ(A_c) = 1e7) but the refinement only needs it
//!    below 1, and as a by-product it proves `A_c` Hurwitz, since it converges to `−I` only
//!    then.
//! 7. **Checks.** The result is unscaled, symmetrised, its relative residual evaluated in the
//!    caller's coordinates, and the closed-loop poles computed; a closed loop that is not
//!    Hurwitz is [`RiccatiError::NotStabilizable`].

use std::fmt;

use faer::linalg::solvers::{DenseSolveCore, Llt, Solve, SolveLstsq};
use faer::{c64, Mat, MatRef, Side};

/// Largest relative asymmetry `‖M − Mᵀ‖_F / ‖M‖_F` accepted in `Q` and `R`. Matrices built as
/// `CᵀC` or read from text are symmetric only to rounding; anything beyond this is a
/// modelling error, not noise.
const SYMMETRY_TOL: f64 = 1e-10;

/// `R` counts as positive definite when `λ_min(R) > R_CONDITION_TOL · λ_max(R)`: beyond that
/// `R⁻¹` is meaningless in double precision.
const R_CONDITION_TOL: f64 = 1e3 * f64::EPSILON;

/// A mode `λ` of the (balanced) `A` is "on the imaginary axis" when
/// `|Re λ| ≤ AXIS_TOL · ‖A‖_F`. The tolerance sits above the error of computed eigenvalues of
/// exact double integrators (`√ε · ‖A‖`) and well below the damping of the lightly damped
/// structural and aerodynamic modes that must keep working (`ζ = 0.005`).
const AXIS_TOL: f64 = 1e-7;

/// A Hautus matrix `[A − λI, B̂]` or `[A − λI; Q̂]` (with `B̂` columns and `Q̂` rows normalised to
/// `‖A‖_F`) is rank deficient when its smallest singular value is below
/// `RANK_TOL · ‖A‖_F`.
const RANK_TOL: f64 = 1e-7;

/// Axis and rank tolerances of the second screening, run only after the sign iteration has
/// failed, to name the cause. A Jordan block of size k at 0 (a chain of k integrators) has
/// computed eigenvalues off by about `ε^{1/k}·‖A‖`, beyond [`AXIS_TOL`] for k ≥ 3; once the
/// iteration has failed a false alarm costs nothing, so these cover chains of four.
const DIAGNOSIS_TOL: f64 = 1e-3;

/// Iteration cap of both sign-function iterations. With determinant scaling they need about
/// `log₂` of the spread of the eigenvalue magnitudes plus a handful of quadratic steps; a
/// hundred is reached only when eigenvalues sit on the imaginary axis.
const MAX_SIGN_ITERATIONS: usize = 100;

/// Scaling is switched off once the relative change of a sign iterate falls below this, so the
/// last steps are pure Newton steps and converge quadratically (Byers 1987, Higham 2008 §5.5).
const SIGN_UNSCALED_BELOW: f64 = 1e-2;

/// After a relative change below this the next (quadratic) step is already at rounding level,
/// so one more step is taken and the iteration stops.
const SIGN_LAST_STEP_BELOW: f64 = 1e-9;

/// A sign iteration whose relative change stops decreasing below this level has reached its
/// rounding floor and is accepted; above it a stall means eigenvalues on the axis.
const SIGN_STALL_BELOW: f64 = 1e-6;

/// Cap on Newton–Kleinman steps. From the sign-function start two or three are used; the cap
/// only matters when the start is poor.
const MAX_NEWTON_STEPS: usize = 40;

/// Once the relative residual is below this, a step that does not reduce it means the rounding
/// floor has been reached.
const NEWTON_FLOOR_BELOW: f64 = 1e-8;

/// Above [`NEWTON_FLOOR_BELOW`], this many consecutive steps without a new best residual end
/// the refinement: the Lyapunov solves are too inexact to contract (closed loops conditioned
/// beyond about 1e8), and more steps would only cost time.
const NEWTON_MAX_NON_IMPROVING: usize = 5;

/// Largest relative residual (see [`CareSolution::residual`]) returned as a solution, about
/// `√ε`: anything larger is reported as [`RiccatiError::NoConvergence`].
const ACCEPT_RESIDUAL: f64 = 1.5e-8;

/// A closed-loop pole `λ` counts as stable when `Re λ < −HURWITZ_MARGIN · ‖A − BK‖_F`, i.e.
/// clearly left of the axis given the rounding error of the computed eigenvalues.
const HURWITZ_MARGIN: f64 = 100.0 * f64::EPSILON;

/// The stabilising solution of a CARE.
#[derive(Debug, Clone)]
pub struct CareSolution {
    /// The stabilising solution `X = Xᵀ` (exactly symmetric).
    pub x: Mat<f64>,
    /// Relative residual
    /// `‖AᵀX + XA − XGX + Q‖_F / (‖Q‖_F + 2‖AᵀX‖_F + ‖XGX‖_F)` with `G = BR⁻¹Bᵀ`, evaluated in
    /// the caller's coordinates (0 when numerator and denominator are both 0).
    ///
    /// The denominator is the size of the terms actually summed, so the measure is relative and
    /// independent of the units of `A`, `B`, `Q` and `R` (a `max(1, …)` floor would make it
    /// absolute and hide errors on problems with small weights). A solution exact to rounding
    /// gives about 1e-16 … 1e-13; `XGX` is evaluated as `FFᵀ`, `F = XBL⁻ᵀ`, `R = LLᵀ`.
    pub residual: f64,
    /// Newton–Kleinman steps that led to the returned `X` after the sign-function start.
    pub newton_steps: usize,
}

/// A linear-quadratic regulator design.
#[derive(Debug, Clone)]
pub struct Lqr {
    /// State-feedback gain, `m × n`: the control law is `u = −Kx`, `K = R⁻¹BᵀX`.
    pub k: Mat<f64>,
    /// Stabilising solution of the CARE, `n × n`.
    pub x: Mat<f64>,
    /// Eigenvalues of `A − BK`, sorted by increasing real part, then imaginary part. All have
    /// strictly negative real parts.
    pub closed_loop_poles: Vec<c64>,
    /// Relative CARE residual, as in [`CareSolution::residual`].
    pub residual: f64,
}

/// The iterative stage of the solver that failed to converge.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Matrix sign function of the Hamiltonian.
    HamiltonianSign,
    /// Newton–Kleinman refinement.
    Newton,
    /// An eigenvalue or singular value computation (QR algorithm).
    Eigenvalues,
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Stage::HamiltonianSign => "the sign function of the Hamiltonian",
            Stage::Newton => "the Newton-Kleinman refinement",
            Stage::Eigenvalues => "an eigenvalue computation",
        })
    }
}

/// Why no stabilising CARE solution was returned.
#[derive(Debug, Clone, thiserror::Error)]
pub enum RiccatiError {
    /// An input matrix has the wrong shape for `A: n×n, B: n×m, Q: n×n, R: m×m`.
    #[error("{what} is {}x{}, expected {}x{}", .found.0, .found.1, .expected.0, .expected.1)]
    DimensionMismatch {
        /// Which argument (`"A"`, `"B"`, `"Q"` or `"R"`).
        what: &'static str,
        /// Shape required by the other arguments.
        expected: (usize, usize),
        /// Shape received.
        found: (usize, usize),
    },
    /// An input matrix holds a NaN or an infinity.
    #[error("the state-space or weighting matrices contain NaN or infinite entries")]
    NonFinite,
    /// `R` is not symmetric positive definite (or is numerically singular).
    #[error("the control weighting R is not symmetric positive definite")]
    RNotPositiveDefinite,
    /// `Q` is not symmetric.
    #[error("the state weighting Q is not symmetric")]
    QNotSymmetric,
    /// `(A, B)` is not stabilisable: a mode of `A` with non-negative real part cannot be moved
    /// by the inputs, so no feedback makes the closed loop Hurwitz.
    #[error(
        "(A, B) is not stabilizable: a mode on or right of the imaginary axis is uncontrollable"
    )]
    NotStabilizable,
    /// `(Q, A)` has a mode on the imaginary axis that `Q` does not weight (typically an
    /// integrator state with a zero weight). The Hamiltonian then has eigenvalues on the
    /// imaginary axis and no stabilising solution exists: the optimal control would leave that
    /// mode marginally stable.
    #[error("(Q, A) is not detectable: a mode on the imaginary axis is not weighted by Q")]
    NotDetectable,
    /// An iteration did not converge.
    #[error("{stage} did not converge after {iterations} iterations (last relative change or residual {residual:e})")]
    NoConvergence {
        /// The stage that failed.
        stage: Stage,
        /// Iterations performed.
        iterations: usize,
        /// Last relative change (sign function) or relative residual (Newton).
        residual: f64,
    },
}

/// Solves the CARE `AᵀX + XA − XBR⁻¹BᵀX + Q = 0` for its stabilising solution.
///
/// `A` is `n×n`, `B` is `n×m`, `Q = Qᵀ` is `n×n` (normally positive semidefinite) and
/// `R = Rᵀ ≻ 0` is `m×m`. Numerical failures and ill-posed problems are returned as errors,
/// never panics; see [`RiccatiError`].
pub fn solve_care(
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    q: MatRef<'_, f64>,
    r: MatRef<'_, f64>,
) -> Result<CareSolution, RiccatiError> {
    let design = solve(a, b, q, r)?;
    Ok(CareSolution {
        x: design.x,
        residual: design.residual,
        newton_steps: design.newton_steps,
    })
}

/// Designs the LQR state feedback `u = −Kx` minimising `∫ xᵀQx + uᵀRu dt` for `ẋ = Ax + Bu`.
///
/// Same arguments and errors as [`solve_care`].
pub fn lqr(
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    q: MatRef<'_, f64>,
    r: MatRef<'_, f64>,
) -> Result<Lqr, RiccatiError> {
    let design = solve(a, b, q, r)?;
    Ok(Lqr {
        k: design.k,
        x: design.x,
        closed_loop_poles: design.closed_loop_poles,
        residual: design.residual,
    })
}

/// Everything the solver computes; [`solve_care`] and [`lqr`] return parts of it.
struct Design {
    x: Mat<f64>,
    k: Mat<f64>,
    closed_loop_poles: Vec<c64>,
    residual: f64,
    newton_steps: usize,
}

/// Validated problem data in the caller's coordinates.
struct Problem {
    a: Mat<f64>,
    b: Mat<f64>,
    /// Symmetrised `Q`.
    q: Mat<f64>,
    /// Cholesky factor of the symmetrised `R` (`None` when `m = 0`).
    r_llt: Option<Llt<f64>>,
    /// `B̂ = BL⁻ᵀ`, so that `G = B̂B̂ᵀ = BR⁻¹Bᵀ`.
    b_hat: Mat<f64>,
    /// `G = BR⁻¹Bᵀ`, exactly symmetric.
    g: Mat<f64>,
}

fn solve(
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    q: MatRef<'_, f64>,
    r: MatRef<'_, f64>,
) -> Result<Design, RiccatiError> {
    let p = Problem::new(a, b, q, r)?;
    let bal = Balanced::new(&p);
    let open_loop = eigenvalues(bal.a.as_ref())?;
    let screen = |axis_tol, rank_tol| {
        screen_imaginary_axis_modes(
            bal.a.as_ref(),
            bal.b_hat.as_ref(),
            bal.q.as_ref(),
            &open_loop,
            axis_tol,
            rank_tol,
        )
    };
    screen(AXIS_TOL, RANK_TOL)?;
    // A numerical failure after a clean first screening is most often a defective mode on the
    // axis (a chain of integrators) whose computed eigenvalues the first screening missed, so
    // the looser screening gets to name the cause before the failure is reported as such.
    design(&p, &bal, &open_loop).map_err(|failure| match screen(DIAGNOSIS_TOL, DIAGNOSIS_TOL) {
        Err(cause) => cause,
        Ok(()) => failure,
    })
}

/// The problem in the balanced coordinates `x = Dx̃` of [`symplectic_balance`].
struct Balanced {
    /// Diagonal of `D` (powers of two).
    d: Vec<f64>,
    /// `D⁻¹AD`.
    a: Mat<f64>,
    /// `D⁻¹GD⁻¹`.
    g: Mat<f64>,
    /// `DQD`.
    q: Mat<f64>,
    /// `D⁻¹B̂`.
    b_hat: Mat<f64>,
}

impl Balanced {
    fn new(p: &Problem) -> Self {
        let n = p.a.nrows();
        let d = symplectic_balance(p.a.as_ref(), p.g.as_ref(), p.q.as_ref());
        Self {
            a: Mat::from_fn(n, n, |i, j| p.a[(i, j)] * d[j] / d[i]),
            g: Mat::from_fn(n, n, |i, j| p.g[(i, j)] / (d[i] * d[j])),
            q: Mat::from_fn(n, n, |i, j| p.q[(i, j)] * d[i] * d[j]),
            b_hat: Mat::from_fn(n, p.b_hat.ncols(), |i, j| p.b_hat[(i, j)] / d[i]),
            d,
        }
    }
}

/// The numerical phase: sign function, refinement, unscaling and closed-loop checks.
fn design(p: &Problem, bal: &Balanced, open_loop: &[c64]) -> Result<Design, RiccatiError> {
    let n = p.a.nrows();
    let d = &bal.d;

    // Q = 0 with A Hurwitz: X = 0 exactly. Handled apart because every iterate would be pure
    // rounding noise whose relative residual is O(1).
    let hurwitz_margin = HURWITZ_MARGIN * bal.a.norm_l2();
    let q_is_zero = (0..n).all(|j| (0..n).all(|i| p.q[(i, j)] == 0.0));
    let (xb, newton_steps) = if q_is_zero && open_loop.iter().all(|l| l.re < -hurwitz_margin) {
        (Mat::zeros(n, n), 0)
    } else {
        let w = hamiltonian_sign(bal.a.as_ref(), bal.g.as_ref(), bal.q.as_ref())
            .map_err(|f| f.into_error(Stage::HamiltonianSign))?;
        let x0 = stable_subspace_solution(w.as_ref())?;
        let refined = newton_kleinman(bal.a.as_ref(), bal.b_hat.as_ref(), bal.q.as_ref(), x0)?;
        (refined.x, refined.steps)
    };

    // Back to the caller's coordinates: X = D⁻¹ X̃ D⁻¹ (exact, D holds powers of two).
    let x = Mat::from_fn(n, n, |i, j| xb[(i, j)] / (d[i] * d[j]));
    if !all_finite(x.as_ref()) {
        return Err(RiccatiError::NoConvergence {
            stage: Stage::Newton,
            iterations: newton_steps,
            residual: f64::NAN,
        });
    }
    // Acceptance was decided in the balanced coordinates, where the iteration ran; in the
    // caller's units the same X can show a larger residual that is only rounding in the
    // evaluation (the normwise measure is not scaling invariant), so it is reported, not judged.
    let (_, residual) = care_residual(p.a.as_ref(), p.b_hat.as_ref(), p.q.as_ref(), x.as_ref());

    let k = p.gain(x.as_ref());
    let bk = &p.b * &k;
    // The poles are computed from the balanced closed loop D⁻¹(A − BK)D (an exact
    // similarity): faer's eigensolver does not balance, and badly scaled plants need it.
    let closed_loop = Mat::from_fn(n, n, |i, j| (p.a[(i, j)] - bk[(i, j)]) * d[j] / d[i]);
    let mut closed_loop_poles = eigenvalues(closed_loop.as_ref())?;
    let margin = HURWITZ_MARGIN * closed_loop.norm_l2();
    if closed_loop_poles
        .iter()
        .any(|l| l.re.is_nan() || l.re >= -margin)
    {
        return Err(RiccatiError::NotStabilizable);
    }
    closed_loop_poles.sort_by(|l, r| l.re.total_cmp(&r.re).then(l.im.total_cmp(&r.im)));

    Ok(Design {
        x,
        k,
        closed_loop_poles,
        residual,
        newton_steps,
    })
}

impl Problem {
    fn new(
        a: MatRef<'_, f64>,
        b: MatRef<'_, f64>,
        q: MatRef<'_, f64>,
        r: MatRef<'_, f64>,
    ) -> Result<Self, RiccatiError> {
        let n = a.nrows();
        let m = b.ncols();
        check_shape("A", a, (n, n))?;
        check_shape("B", b, (n, m))?;
        check_shape("Q", q, (n, n))?;
        check_shape("R", r, (m, m))?;
        if ![a, b, q, r].iter().all(|mat| all_finite(*mat)) {
            return Err(RiccatiError::NonFinite);
        }
        if !is_symmetric(q) {
            return Err(RiccatiError::QNotSymmetric);
        }
        if !is_symmetric(r) {
            return Err(RiccatiError::RNotPositiveDefinite);
        }
        let q = symmetrised(q);
        let r = symmetrised(r);

        let (r_llt, b_hat) = if m == 0 {
            (None, Mat::zeros(n, 0))
        } else {
            let spectrum = r
                .self_adjoint_eigenvalues(Side::Lower)
                .map_err(|_| eigen_failure())?;
            let (lo, hi) = (spectrum[0], spectrum[m - 1]);
            if !(hi > 0.0 && lo > R_CONDITION_TOL * hi) {
                return Err(RiccatiError::RNotPositiveDefinite);
            }
            let llt = r
                .llt(Side::Lower)
                .map_err(|_| RiccatiError::RNotPositiveDefinite)?;
            // Y = L⁻¹Bᵀ, B̂ = Yᵀ.
            let mut y = b.transpose().to_owned();
            llt.L().solve_lower_triangular_in_place(y.as_mut());
            (Some(llt), y.transpose().to_owned())
        };
        let g = symmetrised((&b_hat * b_hat.transpose()).as_ref());
        Ok(Self {
            a: a.to_owned(),
            b: b.to_owned(),
            q,
            r_llt,
            b_hat,
            g,
        })
    }

    /// `K = R⁻¹BᵀX`.
    fn gain(&self, x: MatRef<'_, f64>) -> Mat<f64> {
        let btx = self.b.transpose() * x;
        match &self.r_llt {
            Some(llt) => llt.solve(&btx),
            None => btx,
        }
    }
}

fn check_shape(
    what: &'static str,
    m: MatRef<'_, f64>,
    expected: (usize, usize),
) -> Result<(), RiccatiError> {
    let found = (m.nrows(), m.ncols());
    if found == expected {
        Ok(())
    } else {
        Err(RiccatiError::DimensionMismatch {
            what,
            expected,
            found,
        })
    }
}

fn all_finite(m: MatRef<'_, f64>) -> bool {
    (0..m.ncols()).all(|j| (0..m.nrows()).all(|i| m[(i, j)].is_finite()))
}

fn is_symmetric(m: MatRef<'_, f64>) -> bool {
    let n = m.nrows();
    let mut skew = 0.0;
    for j in 0..n {
        for i in 0..j {
            let d = m[(i, j)] - m[(j, i)];
            skew += 2.0 * d * d;
        }
    }
    skew.sqrt() <= SYMMETRY_TOL * m.norm_l2()
}

fn symmetrised(m: MatRef<'_, f64>) -> Mat<f64> {
    Mat::from_fn(m.nrows(), m.ncols(), |i, j| 0.5 * (m[(i, j)] + m[(j, i)]))
}

fn symmetrise_in_place(m: &mut Mat<f64>) {
    for j in 0..m.ncols() {
        for i in 0..j {
            let s = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = s;
            m[(j, i)] = s;
        }
    }
}

fn eigen_failure() -> RiccatiError {
    RiccatiError::NoConvergence {
        stage: Stage::Eigenvalues,
        iterations: 0,
        residual: f64::NAN,
    }
}

fn eigenvalues(m: MatRef<'_, f64>) -> Result<Vec<c64>, RiccatiError> {
    if m.nrows() == 0 {
        return Ok(Vec::new());
    }
    let values = crate::linalg::eigenvalues(m.as_ref()).map_err(|_| eigen_failure())?;
    if values.iter().all(|l| l.re.is_finite() && l.im.is_finite()) {
        Ok(values)
    } else {
        Err(eigen_failure())
    }
}

/// Powers of two `d` such that the state scaling `x = diag(d)·x̃`, i.e. the symplectic
/// similarity `T = diag(D, D⁻¹)` of the Hamiltonian, locally minimises `‖T⁻¹HT‖_F`.
///
/// Scaling state `i` by `f` multiplies the off-diagonal entries of column `i` of `A` and of `Q`
/// by `f`, those of row `i` of `A` and of `G` by `1/f`, `Q_ii` by `f²` and `G_ii` by `1/f²`;
/// each off-diagonal entry occurs twice in `H`. Coordinate descent over `f ∈ 2^ℤ` decreases the
/// norm monotonically, so the sweeps terminate.
fn symplectic_balance(a: MatRef<'_, f64>, g: MatRef<'_, f64>, q: MatRef<'_, f64>) -> Vec<f64> {
    const MAX_SWEEPS: usize = 100;
    /// Each accepted rescaling must shrink the Hamiltonian's squared norm by this factor, so
    /// the descent does not creep (the same rule as LAPACK's `dgebal`).
    const SUFFICIENT_DECREASE: f64 = 0.95;
    /// Bound on `|log₂ d_i|`, far beyond any physical unit mismatch, against overflow.
    const MAX_EXPONENT: i32 = 200;

    let n = a.nrows();
    let mut d = vec![1.0f64; n];
    let mut exponent = vec![0i32; n];
    for _ in 0..MAX_SWEEPS {
        let mut changed = false;
        for i in 0..n {
            let (mut col, mut row) = (0.0, 0.0);
            for j in (0..n).filter(|&j| j != i) {
                let aji = a[(j, i)] * d[i] / d[j];
                let aij = a[(i, j)] * d[j] / d[i];
                let qji = q[(j, i)] * d[j] * d[i];
                let gij = g[(i, j)] / (d[i] * d[j]);
                col += aji * aji + qji * qji;
                row += aij * aij + gij * gij;
            }
            let q_diag = (q[(i, i)] * d[i] * d[i]).powi(2);
            let g_diag = (g[(i, i)] / (d[i] * d[i])).powi(2);
            if col + q_diag == 0.0 || row + g_diag == 0.0 {
                // The norm decreases without bound in one direction: the state is decoupled
                // on one side and scaling it carries no information.
                continue;
            }
            let cost = |f: f64| {
                let f2 = f * f;
                2.0 * (col * f2 + row / f2) + q_diag * f2 * f2 + g_diag / (f2 * f2)
            };
            let base = cost(1.0);
            let mut e = 0i32;
            while exponent[i] + e < MAX_EXPONENT && cost(pow2(e + 1)) < cost(pow2(e)) {
                e += 1;
            }
            if e == 0 {
                while exponent[i] + e > -MAX_EXPONENT && cost(pow2(e - 1)) < cost(pow2(e)) {
                    e -= 1;
                }
            }
            if e != 0 && cost(pow2(e)) < SUFFICIENT_DECREASE * base {
                exponent[i] += e;
                d[i] = pow2(exponent[i]);
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    d
}

fn pow2(e: i32) -> f64 {
    2.0f64.powi(e)
}

/// Hautus tests on the modes of `A` within `axis_tol·‖A‖_F` of the imaginary axis, with rank
/// threshold `rank_tol·‖A‖_F` (see [`AXIS_TOL`], [`RANK_TOL`]): an
/// uncontrollable one means `(A, B)` is not stabilisable, one not seen by `Q` means the
/// Hamiltonian has eigenvalues on the axis. Both make the stabilising solution nonexistent and
/// the sign iteration chaotic, so they are diagnosed before it runs. `b_hat` is `BL⁻ᵀ` (same
/// range as `B`).
fn screen_imaginary_axis_modes(
    a: MatRef<'_, f64>,
    b_hat: MatRef<'_, f64>,
    q: MatRef<'_, f64>,
    modes: &[c64],
    axis_tol: f64,
    rank_tol: f64,
) -> Result<(), RiccatiError> {
    let n = a.nrows();
    let m = b_hat.ncols();
    let scale = match a.norm_l2() {
        s if s > 0.0 => s,
        _ => 1.0,
    };
    // Normalising each input column and each weight row to the size of A makes the rank test
    // independent of the units of inputs and outputs; rank is unchanged by such scalings.
    let col_norm: Vec<f64> = (0..m)
        .map(|j| (0..n).map(|i| b_hat[(i, j)].powi(2)).sum::<f64>().sqrt())
        .collect();
    let b_n = Mat::from_fn(n, m, |i, j| match col_norm[j] {
        c if c > 0.0 => b_hat[(i, j)] * scale / c,
        _ => 0.0,
    });
    let row_norm: Vec<f64> = (0..n)
        .map(|i| (0..n).map(|j| q[(i, j)].powi(2)).sum::<f64>().sqrt())
        .collect();
    let q_n = Mat::from_fn(n, n, |i, j| match row_norm[i] {
        c if c > 0.0 => q[(i, j)] * scale / c,
        _ => 0.0,
    });

    // Conjugate pairs give conjugate Hautus matrices with the same singular values.
    let axis_modes: Vec<c64> = modes
        .iter()
        .copied()
        .filter(|l| l.re.abs() <= axis_tol * scale && l.im >= 0.0)
        .collect();
    let shifted = |i: usize, j: usize, lambda: c64| {
        let aij = c64::new(a[(i, j)], 0.0);
        if i == j {
            aij - lambda
        } else {
            aij
        }
    };
    for &lambda in &axis_modes {
        let hautus = Mat::<c64>::from_fn(n, n + m, |i, j| {
            if j < n {
                shifted(i, j, lambda)
            } else {
                c64::new(b_n[(i, j - n)], 0.0)
            }
        });
        if smallest_singular_value(hautus.as_ref())? <= rank_tol * scale {
            return Err(RiccatiError::NotStabilizable);
        }
    }
    for &lambda in &axis_modes {
        let hautus = Mat::<c64>::from_fn(2 * n, n, |i, j| {
            if i < n {
                shifted(i, j, lambda)
            } else {
                c64::new(q_n[(i - n, j)], 0.0)
            }
        });
        if smallest_singular_value(hautus.as_ref())? <= rank_tol * scale {
            return Err(RiccatiError::NotDetectable);
        }
    }
    Ok(())
}

fn smallest_singular_value(m: MatRef<'_, c64>) -> Result<f64, RiccatiError> {
    let values = m.singular_values().map_err(|_| eigen_failure())?;
    Ok(values.last().copied().unwrap_or(0.0))
}

/// A sign iteration that did not converge.
struct SignFailure {
    iterations: usize,
    change: f64,
}

impl SignFailure {
    fn into_error(self, stage: Stage) -> RiccatiError {
        RiccatiError::NoConvergence {
            stage,
            iterations: self.iterations,
            residual: self.change,
        }
    }
}

/// Stopping rule shared by the two Newton sign iterations (Higham, *Functions of Matrices*,
/// §5.8): determinant scaling while far from convergence, then unscaled quadratic steps; stop
/// one step after the change drops below [`SIGN_LAST_STEP_BELOW`] or when it stalls near
/// rounding level.
struct SignControl {
    scaled: bool,
    last_step: bool,
    previous_change: f64,
}

enum SignStep {
    Continue,
    Converged,
}

impl SignControl {
    fn new() -> Self {
        Self {
            scaled: true,
            last_step: false,
            previous_change: f64::INFINITY,
        }
    }

    /// Scaling factor `μ = |det Z|^{-1/N}` from `ln|det Z|`, or 1 once scaling is off.
    fn scaling(&self, log_abs_det: f64, dimension: usize) -> f64 {
        if self.scaled {
            let mu = (-log_abs_det / dimension as f64).exp();
            if mu.is_finite() && mu > 0.0 {
                return mu;
            }
        }
        1.0
    }

    fn after_step(&mut self, change: f64) -> SignStep {
        if self.last_step || change <= 4.0 * f64::EPSILON {
            return SignStep::Converged;
        }
        if change < SIGN_STALL_BELOW
            && self.previous_change < SIGN_STALL_BELOW
            && change >= self.previous_change
        {
            return SignStep::Converged;
        }
        if change < SIGN_UNSCALED_BELOW {
            self.scaled = false;
        }
        if change < SIGN_LAST_STEP_BELOW {
            self.last_step = true;
        }
        self.previous_change = change;
        SignStep::Continue
    }
}

/// LU inverse of a square matrix with `ln|det|`, or `None` when it is singular to working
/// precision or the inverse overflows.
fn inverse_and_log_det(m: MatRef<'_, f64>) -> Option<(Mat<f64>, f64)> {
    let lu = m.partial_piv_lu();
    let u = lu.U();
    let mut log_abs_det = 0.0;
    for i in 0..u.nrows() {
        let pivot = u[(i, i)].abs();
        if pivot == 0.0 || !pivot.is_finite() {
            return None;
        }
        log_abs_det += pivot.ln();
    }
    let inverse = lu.inverse();
    all_finite(inverse.as_ref()).then_some((inverse, log_abs_det))
}

fn relative_change(new: MatRef<'_, f64>, old: MatRef<'_, f64>) -> f64 {
    let mut diff = 0.0;
    for j in 0..new.ncols() {
        for i in 0..new.nrows() {
            diff += (new[(i, j)] - old[(i, j)]).powi(2);
        }
    }
    diff.sqrt() / new.norm_l2()
}

/// `W = J·sign(H)` for the Hamiltonian `H = [[A, −G], [−Q, −Aᵀ]]`, `J = [[0, I], [−I, 0]]`.
///
/// Byers' form of the scaled Newton iteration `Z ← (μZ + (μZ)⁻¹)/2`: with `W = JZ`,
/// `JZ⁻¹ = JW⁻¹J`, so `W ← (μW + JW⁻¹J/μ)/2` keeps `W` symmetric (it is re-symmetrised every
/// step to stop rounding from breaking the Hamiltonian eigenvalue pairing). `det J = 1`, so
/// `|det W| = |det Z|` gives the determinant scaling.
fn hamiltonian_sign(
    a: MatRef<'_, f64>,
    g: MatRef<'_, f64>,
    q: MatRef<'_, f64>,
) -> Result<Mat<f64>, SignFailure> {
    let n = a.nrows();
    let n2 = 2 * n;
    // JH = [[−Q, −Aᵀ], [−A, G]].
    let mut w = Mat::from_fn(n2, n2, |i, j| match (i < n, j < n) {
        (true, true) => -q[(i, j)],
        (true, false) => -a[(j - n, i)],
        (false, true) => -a[(i - n, j)],
        (false, false) => g[(i - n, j - n)],
    });
    // (JVJ)_ij = s_i t_j V_{p(i), p(j)} with p the block swap, s = (+, −), t = (−, +).
    let partner = |i: usize| if i < n { i + n } else { i - n };
    let s = |i: usize| if i < n { 1.0 } else { -1.0 };
    let t = |j: usize| if j < n { -1.0 } else { 1.0 };

    let mut control = SignControl::new();
    let mut change = f64::INFINITY;
    for iteration in 1..=MAX_SIGN_ITERATIONS {
        let failure = SignFailure {
            iterations: iteration,
            change,
        };
        let Some((v, log_abs_det)) = inverse_and_log_det(w.as_ref()) else {
            return Err(failure);
        };
        let mu = control.scaling(log_abs_det, n2);
        let mut next = Mat::from_fn(n2, n2, |i, j| {
            0.5 * (mu * w[(i, j)] + s(i) * t(j) * v[(partner(i), partner(j))] / mu)
        });
        symmetrise_in_place(&mut next);
        change = relative_change(next.as_ref(), w.as_ref());
        w = next;
        if !change.is_finite() {
            return Err(SignFailure {
                iterations: iteration,
                change,
            });
        }
        if let SignStep::Converged = control.after_step(change) {
            return Ok(w);
        }
    }
    Err(SignFailure {
        iterations: MAX_SIGN_ITERATIONS,
        change,
    })
}

/// `X₀` from `W = J·sign(H)`: the stable invariant subspace `ker(S + I)`, `S = −JW`, is spanned
/// by `[I; X]`, i.e. `[W₂₂; W₁₂ + I]·X = [I − W₂₁; −W₁₁]`, solved by least squares (QR).
fn stable_subspace_solution(w: MatRef<'_, f64>) -> Result<Mat<f64>, RiccatiError> {
    let n = w.nrows() / 2;
    let delta = |i: usize, j: usize| if i == j { 1.0 } else { 0.0 };
    let lhs = Mat::from_fn(2 * n, n, |i, j| {
        if i < n {
            w[(n + i, n + j)]
        } else {
            w[(i - n, n + j)] + delta(i - n, j)
        }
    });
    let rhs = Mat::from_fn(2 * n, n, |i, j| {
        if i < n {
            delta(i, j) - w[(n + i, j)]
        } else {
            -w[(i - n, j)]
        }
    });
    let mut x = lhs.qr().solve_lstsq(&rhs);
    if !all_finite(x.as_ref()) {
        // The stable subspace is not a graph [I; X] (its top block is singular): for Q ⪰ 0
        // that happens exactly when an unstable mode cannot be reached by the inputs.
        return Err(RiccatiError::NotStabilizable);
    }
    symmetrise_in_place(&mut x);
    Ok(x)
}

/// The CARE residual `𝓡(X) = AᵀX + XA − XGX + Q` (symmetrised) and its relative size (see
/// [`CareSolution::residual`]). `X` must be symmetric, so `XA = (AᵀX)ᵀ`.
///
/// `XGX` is evaluated as `FFᵀ` with `F = XB̂`, never as `X·(GX)`: the rounding error of the
/// latter grows like `ε‖X‖²‖G‖`, which exceeds `ε‖XGX‖` by orders of magnitude when `X` is
/// large in directions the inputs barely reach (weak control authority), and it would set the
/// floor of the Newton refinement.
fn care_residual(
    a: MatRef<'_, f64>,
    b_hat: MatRef<'_, f64>,
    q: MatRef<'_, f64>,
    x: MatRef<'_, f64>,
) -> (Mat<f64>, f64) {
    let n = a.nrows();
    let atx = a.transpose() * x;
    let f = x * b_hat;
    let xgx = &f * f.transpose();
    let mut res = Mat::from_fn(n, n, |i, j| {
        atx[(i, j)] + atx[(j, i)] - xgx[(i, j)] + q[(i, j)]
    });
    symmetrise_in_place(&mut res);
    let scale = q.norm_l2() + 2.0 * atx.norm_l2() + xgx.norm_l2();
    let numerator = res.norm_l2();
    let relative = if scale > 0.0 {
        numerator / scale
    } else if numerator == 0.0 {
        0.0
    } else {
        f64::INFINITY
    };
    (res, relative)
}

struct Refined {
    x: Mat<f64>,
    steps: usize,
}

/// Newton–Kleinman iteration in defect-correction form from a (presumed) stabilising `x0`.
///
/// Keeps the iterate with the smallest residual. Stops at the rounding floor (no decrease once
/// below [`NEWTON_FLOOR_BELOW`]), on a negligible step, after
/// [`NEWTON_MAX_NON_IMPROVING`] steps without progress, or when a later closed loop stops being
/// Hurwitz (possible only with indefinite `Q`). A non-Hurwitz closed loop at the start means the
/// stable subspace has no graph form `[I; X]`: `(A, B)` is not stabilisable.
fn newton_kleinman(
    a: MatRef<'_, f64>,
    b_hat: MatRef<'_, f64>,
    q: MatRef<'_, f64>,
    x0: Mat<f64>,
) -> Result<Refined, RiccatiError> {
    let n = a.nrows();
    let (mut res, mut rho) = care_residual(a, b_hat, q, x0.as_ref());
    let mut x = x0;
    let mut best = (x.clone(), rho, 0usize);
    let mut non_improving = 0;
    for step in 1..=MAX_NEWTON_STEPS {
        if rho == 0.0 {
            break;
        }
        // A − BK = A − B̂(B̂ᵀX).
        let bk = b_hat * (b_hat.transpose() * &x);
        let closed_loop = Mat::from_fn(n, n, |i, j| a[(i, j)] - bk[(i, j)]);
        let delta = match lyapunov(closed_loop.as_ref(), res.as_ref()) {
            Ok(delta) => delta,
            // The start comes from the stable invariant subspace, so its closed loop is Hurwitz
            // unless that subspace is not a graph [I; X], i.e. (A, B) is not stabilisable.
            Err(_) if step == 1 => return Err(RiccatiError::NotStabilizable),
            Err(_) => break,
        };
        let mut next = &x + &delta;
        symmetrise_in_place(&mut next);
        let negligible = delta.norm_l2() <= f64::EPSILON * next.norm_l2();
        let (next_res, next_rho) = care_residual(a, b_hat, q, next.as_ref());
        if !next_rho.is_finite() {
            break;
        }
        let improved = next_rho < best.1;
        if improved {
            best = (next.clone(), next_rho, step);
            non_improving = 0;
        } else {
            non_improving += 1;
        }
        if negligible
            || (!improved && best.1 < NEWTON_FLOOR_BELOW)
            || non_improving >= NEWTON_MAX_NON_IMPROVING
        {
            break;
        }
        x = next;
        res = next_res;
        rho = next_rho;
    }
    let (x, rho, steps) = best;
    if rho.is_nan() || rho > ACCEPT_RESIDUAL {
        return Err(RiccatiError::NoConvergence {
            stage: Stage::Newton,
            iterations: steps,
            residual: rho,
        });
    }
    Ok(Refined { x, steps })
}

#[derive(Debug, PartialEq, Eq)]
enum LyapunovFailure {
    /// The sign iteration converged to something other than `−I`: `A` has eigenvalues in the
    /// right half-plane.
    NotHurwitz,
    /// No convergence (eigenvalues on or very near the imaginary axis) or a singular iterate.
    NoConvergence,
}

/// Solves `AᵀY + YA + W = 0` for Hurwitz `A` and symmetric `W` with Roberts' sign iteration.
///
/// `sign([[Aᵀ, W], [0, −A]]) = [[−I, 2Y], [0, I]]`, and the Newton iteration on that block
/// triangular matrix reduces to `A ← (μA + A⁻¹/μ)/2`, `E ← (μE + A⁻ᵀEA⁻¹/μ)/2` with `E₀ = W`,
/// `Y = E∞/2`. `A∞ = sign(A)` is `−I` exactly when `A` is Hurwitz; otherwise it has an
/// eigenvalue `+1` and `‖A∞ + I‖_F ≥ 2`.
fn lyapunov(a: MatRef<'_, f64>, w: MatRef<'_, f64>) -> Result<Mat<f64>, LyapunovFailure> {
    let n = a.nrows();
    let mut ak = a.to_owned();
    let mut ek = w.to_owned();
    let mut control = SignControl::new();
    for _ in 0..MAX_SIGN_ITERATIONS {
        let (inv, log_abs_det) =
            inverse_and_log_det(ak.as_ref()).ok_or(LyapunovFailure::NoConvergence)?;
        let mu = control.scaling(log_abs_det, n);
        let congruence = inv.transpose() * (&ek * &inv);
        let mut e_next = Mat::from_fn(n, n, |i, j| {
            0.5 * (mu * ek[(i, j)] + congruence[(i, j)] / mu)
        });
        symmetrise_in_place(&mut e_next);
        let a_next = Mat::from_fn(n, n, |i, j| 0.5 * (mu * ak[(i, j)] + inv[(i, j)] / mu));
        let change = relative_change(a_next.as_ref(), ak.as_ref());
        ak = a_next;
        ek = e_next;
        if !change.is_finite() {
            return Err(LyapunovFailure::NoConvergence);
        }
        if let SignStep::Converged = control.after_step(change) {
            let distance_from_minus_identity =
                Mat::from_fn(n, n, |i, j| ak[(i, j)] + if i == j { 1.0 } else { 0.0 }).norm_l2();
            if distance_from_minus_identity.is_nan() || distance_from_minus_identity >= 1.0 {
                return Err(LyapunovFailure::NotHurwitz);
            }
            return Ok(Mat::from_fn(n, n, |i, j| 0.5 * ek[(i, j)]));
        }
    }
    Err(LyapunovFailure::NoConvergence)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mat(rows: &[&[f64]]) -> Mat<f64> {
        Mat::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
    }

    fn rel_diff(x: MatRef<'_, f64>, y: MatRef<'_, f64>) -> f64 {
        (x - y).norm_l2() / y.norm_l2()
    }

    /// Deterministic pseudo-random numbers (SplitMix64) for test matrices.
    struct SplitMix(u64);

    impl SplitMix {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            (z >> 11) as f64 / (1u64 << 53) as f64
        }

        fn symmetric(&mut self) -> f64 {
            2.0 * self.uniform() - 1.0
        }

        fn matrix(&mut self, rows: usize, cols: usize) -> Mat<f64> {
            Mat::from_fn(rows, cols, |_, _| self.symmetric())
        }
    }

    /// The CARE residual written out independently of the solver's helper.
    fn absolute_residual(
        a: &Mat<f64>,
        b: &Mat<f64>,
        q: &Mat<f64>,
        r: &Mat<f64>,
        x: &Mat<f64>,
    ) -> f64 {
        let rinv = r.partial_piv_lu().inverse();
        let res = a.transpose() * x + x * a - x * b * &rinv * b.transpose() * x + q;
        res.norm_l2()
    }

    #[test]
    fn scalar_matches_closed_form() {
        // a x·2 − b²x²/r + q = 0 → x = (a r + √(a²r² + b²qr)) / b².
        let cases = [
            (1.0f64, 1.0f64, 1.0f64, 1.0f64),
            (-2.0, 0.5, 3.0, 0.1),
            (0.0, 2.0, 5.0, 3.0),
            (3.0, 1e-3, 1e2, 1e-4),
            (1e3, 1e2, 1e-5, 1e-2),
            (1.0, 1.0, 0.0, 1.0),
            (-0.3, 4.0, 0.0, 2.0),
            // Indefinite Q with a stabilising solution (x < 0).
            (-1.0, 1.0, -0.5, 1.0),
        ];
        for (a, b, q, r) in cases {
            let x_exact = (a * r + (a * a * r * r + b * b * q * r).sqrt()) / (b * b);
            let m = |v: f64| mat(&[&[v]]);
            let design = lqr(m(a).as_ref(), m(b).as_ref(), m(q).as_ref(), m(r).as_ref())
                .unwrap_or_else(|e| panic!("a={a} b={b} q={q} r={r}: {e}"));
            let x = design.x[(0, 0)];
            let err = (x - x_exact).abs() / x_exact.abs().max(f64::MIN_POSITIVE);
            assert!(
                err < 1e-12 || (x_exact == 0.0 && x.abs() < 1e-300),
                "a={a} b={b} q={q} r={r}: x={x} exact={x_exact}"
            );
            let k_exact = b * x_exact / r;
            assert!((design.k[(0, 0)] - k_exact).abs() <= 1e-12 * k_exact.abs().max(1e-300));
            let pole = a - b * k_exact;
            assert!((design.closed_loop_poles[0].re - pole).abs() <= 1e-12 * pole.abs());
            assert_eq!(design.closed_loop_poles[0].im, 0.0);
            assert!(design.residual < 1e-14, "residual {}", design.residual);
        }
    }

    #[test]
    fn double_integrator_matches_analytic_lqr() {
        let a = mat(&[&[0.0, 1.0], &[0.0, 0.0]]);
        let b = mat(&[&[0.0], &[1.0]]);
        let q = Mat::<f64>::identity(2, 2);
        let r = mat(&[&[1.0]]);
        let design = lqr(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap();
        let s3 = 3.0f64.sqrt();
        assert!(rel_diff(design.k.as_ref(), mat(&[&[1.0, s3]]).as_ref()) < 1e-14);
        assert!(rel_diff(design.x.as_ref(), mat(&[&[s3, 1.0], &[1.0, s3]]).as_ref()) < 1e-14);
        // s² + √3 s + 1 = 0.
        let poles = &design.closed_loop_poles;
        assert_eq!(poles.len(), 2);
        assert!((poles[0] - c64::new(-s3 / 2.0, -0.5)).norm() < 1e-14);
        assert!((poles[1] - c64::new(-s3 / 2.0, 0.5)).norm() < 1e-14);
        assert!(design.residual < 1e-15);
    }

    #[test]
    fn pure_integrators_give_identity() {
        // A = 0, B = Q = R = I: −X² + I = 0, stabilising root X = I.
        let n = 3;
        let zero = Mat::<f64>::zeros(n, n);
        let eye = Mat::<f64>::identity(n, n);
        let sol = solve_care(zero.as_ref(), eye.as_ref(), eye.as_ref(), eye.as_ref()).unwrap();
        assert!(rel_diff(sol.x.as_ref(), eye.as_ref()) < 1e-15);
    }

    #[test]
    fn random_system_residual_and_kleinman_identity() {
        let mut rng = SplitMix(7);
        for &(n, m) in &[(6, 2), (12, 3), (25, 3)] {
            let a = rng.matrix(n, n);
            let b = rng.matrix(n, m);
            let c = rng.matrix(n.div_ceil(2), n);
            let q = c.transpose() * &c;
            let nr = rng.matrix(m, m);
            let r = &nr * nr.transpose() + Mat::<f64>::identity(m, m);
            let design = lqr(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap();
            assert!(
                design.residual < 1e-13,
                "n={n}: residual {}",
                design.residual
            );
            let x = &design.x;
            assert_eq!(x.as_ref(), x.transpose(), "X must be exactly symmetric");
            let scale = q.norm_l2() + 2.0 * (a.transpose() * x).norm_l2();
            assert!(absolute_residual(&a, &b, &q, &r, x) < 1e-12 * scale);
            // Kleinman's form: (A − BK)ᵀX + X(A − BK) + Q + KᵀRK = 0 and K = R⁻¹BᵀX.
            let k = &design.k;
            let ac = &a - &b * k;
            let lyap = ac.transpose() * x + x * &ac + &q + k.transpose() * &r * k;
            assert!(lyap.norm_l2() < 1e-12 * scale);
            assert!((&r * k - b.transpose() * x).norm_l2() < 1e-12 * (b.transpose() * x).norm_l2());
            assert!(design.closed_loop_poles.iter().all(|p| p.re < 0.0));
            // X ⪰ 0 for Q ⪰ 0.
            let spectrum = x.self_adjoint_eigenvalues(Side::Lower).unwrap();
            assert!(spectrum[0] > -1e-12 * spectrum[n - 1]);
        }
    }

    #[test]
    fn weakly_controllable_single_input_plant() {
        // One input driving 25 random states: controllability Gramian conditioned beyond 1e12,
        // ‖X‖ ≈ 1e10 and a closed loop conditioned about 1e11. The refinement's Lyapunov
        // solves are then inexact, yet the residual must stay small.
        let mut rng = SplitMix(7);
        let n = 25;
        let a = rng.matrix(n, n);
        let b = rng.matrix(n, 1);
        let c = rng.matrix(13, n);
        let q = c.transpose() * &c;
        let r = mat(&[&[2.0]]);
        let design = lqr(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap();
        assert!(design.x.norm_l2() > 1e8);
        assert!(design.residual < 1e-10, "residual {}", design.residual);
        assert!(design.closed_loop_poles.iter().all(|p| p.re < 0.0));
    }

    #[test]
    fn solution_transforms_with_state_scaling() {
        // x = T x̃ maps (A, B, Q) to (T⁻¹AT, T⁻¹B, TQT) and X to TXT.
        let mut rng = SplitMix(11);
        let n = 8;
        let a = rng.matrix(n, n);
        let b = rng.matrix(n, 2);
        let q = Mat::<f64>::identity(n, n);
        let r = Mat::<f64>::identity(2, 2);
        let t: Vec<f64> = (0..n).map(|i| 10f64.powf(-4.0 + i as f64)).collect();
        let at = Mat::from_fn(n, n, |i, j| a[(i, j)] * t[j] / t[i]);
        let bt = Mat::from_fn(n, 2, |i, j| b[(i, j)] / t[i]);
        let qt = Mat::from_fn(n, n, |i, j| q[(i, j)] * t[i] * t[j]);
        let x = solve_care(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref())
            .unwrap()
            .x;
        let sol = solve_care(at.as_ref(), bt.as_ref(), qt.as_ref(), r.as_ref()).unwrap();
        let back = Mat::from_fn(n, n, |i, j| sol.x[(i, j)] / (t[i] * t[j]));
        assert!(rel_diff(back.as_ref(), x.as_ref()) < 1e-12);
        assert!(sol.residual < 1e-13, "residual {}", sol.residual);
    }

    #[test]
    fn unweighted_lightly_damped_mode_is_left_alone() {
        // Rigid double integrator plus a ζ = 0.005 bending mode that Q does not weight: the
        // mode is stable, so the stabilising solution exists and leaves it where it is.
        let (zeta, omega) = (0.005, 10.0);
        let mut a = Mat::<f64>::zeros(4, 4);
        a[(0, 1)] = 1.0;
        a[(2, 3)] = 1.0;
        a[(3, 2)] = -omega * omega;
        a[(3, 3)] = -2.0 * zeta * omega;
        let b = mat(&[&[0.0], &[1.0], &[0.0], &[0.7]]);
        let mut q = Mat::<f64>::zeros(4, 4);
        q[(0, 0)] = 1.0;
        q[(1, 1)] = 1.0;
        let r = mat(&[&[1.0]]);
        let design = lqr(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap();
        let s3 = 3.0f64.sqrt();
        assert!((design.k[(0, 0)] - 1.0).abs() < 1e-12);
        assert!((design.k[(0, 1)] - s3).abs() < 1e-12);
        assert!(design.k[(0, 2)].abs() < 1e-12 && design.k[(0, 3)].abs() < 1e-12);
        let damped = c64::new(-zeta * omega, omega * (1.0 - zeta * zeta).sqrt());
        for target in [damped, damped.conj()] {
            let nearest = design
                .closed_loop_poles
                .iter()
                .map(|p| (p - target).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(nearest < 1e-10, "bending pole moved by {nearest}");
        }
        assert!(design.residual < 1e-13);
    }

    #[test]
    fn weighted_lightly_damped_modes_are_damped() {
        let zeta = 0.005;
        let omegas = [0.5, 3.0, 40.0];
        let n = 2 * omegas.len();
        let mut a = Mat::<f64>::zeros(n, n);
        for (k, w) in omegas.iter().enumerate() {
            a[(2 * k, 2 * k + 1)] = 1.0;
            a[(2 * k + 1, 2 * k)] = -w * w;
            a[(2 * k + 1, 2 * k + 1)] = -2.0 * zeta * w;
        }
        let b = Mat::from_fn(n, 2, |i, j| if (i + j) % 2 == 1 { 1.0 } else { 0.1 });
        let q = Mat::<f64>::identity(n, n);
        let r = Mat::<f64>::identity(2, 2);
        let design = lqr(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap();
        assert!(design.residual < 1e-13);
        let slowest = design.closed_loop_poles.last().unwrap().re;
        assert!(
            slowest < -zeta * omegas[0],
            "closed loop not better damped: {slowest}"
        );
    }

    #[test]
    fn zero_weight_on_stable_plant_gives_zero() {
        let a = mat(&[&[-1.0, 2.0], &[0.0, -3.0]]);
        let b = mat(&[&[1.0], &[1.0]]);
        let q = Mat::<f64>::zeros(2, 2);
        let r = mat(&[&[1.0]]);
        let sol = solve_care(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap();
        assert_eq!(sol.x, Mat::<f64>::zeros(2, 2));
        assert_eq!(sol.residual, 0.0);
    }

    #[test]
    fn zero_weight_on_unstable_plant_mirrors_poles() {
        // Q = 0: the optimal loop mirrors the unstable pole at +2 to −2 (minimum energy).
        let a = mat(&[&[2.0, 0.0], &[1.0, -1.0]]);
        let b = mat(&[&[1.0], &[0.0]]);
        let q = Mat::<f64>::zeros(2, 2);
        let r = mat(&[&[1.0]]);
        let design = lqr(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap();
        let poles = &design.closed_loop_poles;
        assert!((poles[0].re + 2.0).abs() < 1e-12 && (poles[1].re + 1.0).abs() < 1e-12);
        assert!(design.residual < 1e-14);
    }

    #[test]
    fn no_inputs_reduces_to_lyapunov() {
        // m = 0: AᵀX + XA + Q = 0; for A = −I, X = Q/2.
        let a = Mat::from_fn(3, 3, |i, j| if i == j { -1.0 } else { 0.0 });
        let b = Mat::<f64>::zeros(3, 0);
        let q = mat(&[&[2.0, 1.0, 0.0], &[1.0, 2.0, 0.5], &[0.0, 0.5, 1.0]]);
        let r = Mat::<f64>::zeros(0, 0);
        let design = lqr(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap();
        assert!(rel_diff(design.x.as_ref(), (&q * faer::Scale(0.5)).as_ref()) < 1e-14);
        assert_eq!(design.k.nrows(), 0);
        assert_eq!(design.k.ncols(), 3);
        // An unstable plant without inputs cannot be stabilised.
        let unstable = Mat::<f64>::identity(3, 3);
        let err = solve_care(unstable.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap_err();
        assert!(matches!(err, RiccatiError::NotStabilizable), "{err:?}");
    }

    #[test]
    fn empty_system() {
        let e = Mat::<f64>::zeros(0, 0);
        let b = Mat::<f64>::zeros(0, 1);
        let r = mat(&[&[1.0]]);
        let design = lqr(e.as_ref(), b.as_ref(), e.as_ref(), r.as_ref()).unwrap();
        assert_eq!((design.k.nrows(), design.k.ncols()), (1, 0));
        assert!(design.closed_loop_poles.is_empty());
    }

    #[test]
    fn uncontrollable_unstable_mode_is_not_stabilizable() {
        let a = mat(&[&[1.0, 0.0], &[0.0, 2.0]]);
        let b = mat(&[&[1.0], &[0.0]]);
        let q = Mat::<f64>::identity(2, 2);
        let r = mat(&[&[1.0]]);
        let err = solve_care(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap_err();
        assert!(matches!(err, RiccatiError::NotStabilizable), "{err:?}");
        // Coupled rather than diagonal: the mode at +0.5 is still unreachable.
        let a = mat(&[&[-1.0, 1.0, 0.0], &[0.0, 0.5, 0.0], &[1.0, 3.0, -2.0]]);
        let b = mat(&[&[1.0], &[0.0], &[0.0]]);
        let q = Mat::<f64>::identity(3, 3);
        let err = solve_care(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap_err();
        assert!(matches!(err, RiccatiError::NotStabilizable), "{err:?}");
    }

    #[test]
    fn uncontrollable_integrator_is_not_stabilizable() {
        let a = mat(&[&[0.0, 0.0], &[0.0, -1.0]]);
        let b = mat(&[&[0.0], &[1.0]]);
        let q = Mat::<f64>::identity(2, 2);
        let r = mat(&[&[1.0]]);
        let err = solve_care(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap_err();
        assert!(matches!(err, RiccatiError::NotStabilizable), "{err:?}");
        // Undamped oscillator that the input cannot reach.
        let a = mat(&[&[0.0, 1.0, 0.0], &[-4.0, 0.0, 0.0], &[0.0, 0.0, -1.0]]);
        let b = mat(&[&[0.0], &[0.0], &[1.0]]);
        let q = Mat::<f64>::identity(3, 3);
        let err = solve_care(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap_err();
        assert!(matches!(err, RiccatiError::NotStabilizable), "{err:?}");
    }

    #[test]
    fn unweighted_integrator_is_not_detectable() {
        // Position of a double integrator left out of Q.
        let a = mat(&[&[0.0, 1.0], &[0.0, 0.0]]);
        let b = mat(&[&[0.0], &[1.0]]);
        let q = mat(&[&[0.0, 0.0], &[0.0, 1.0]]);
        let r = mat(&[&[1.0]]);
        let err = solve_care(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap_err();
        assert!(matches!(err, RiccatiError::NotDetectable), "{err:?}");
        // Q = 0 on a plant with an integrator.
        let a = mat(&[&[0.0, 1.0], &[0.0, -1.0]]);
        let q = Mat::<f64>::zeros(2, 2);
        let err = solve_care(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap_err();
        assert!(matches!(err, RiccatiError::NotDetectable), "{err:?}");
        // Triple integrator in mixed coordinates, position unweighted: the computed eigenvalues
        // of the Jordan block are off by ~ε^{1/3}, beyond the first screening; the sign
        // iteration fails and the second, looser screening names the cause.
        let chain = mat(&[&[0.0, 1.0, 0.0], &[0.0, 0.0, 1.0], &[0.0, 0.0, 0.0]]);
        let t = mat(&[&[1.0, 0.2, -0.1], &[0.3, 1.0, 0.1], &[-0.2, 0.1, 1.0]]);
        let t_inv = t.partial_piv_lu().inverse();
        let a = &t * &chain * &t_inv;
        let b = &t * mat(&[&[0.0], &[0.0], &[1.0]]);
        let q_modal = mat(&[&[0.0, 0.0, 0.0], &[0.0, 1.0, 0.0], &[0.0, 0.0, 1.0]]);
        let q = symmetrised((t_inv.transpose() * &q_modal * &t_inv).as_ref());
        let err = solve_care(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap_err();
        assert!(matches!(err, RiccatiError::NotDetectable), "{err:?}");
    }

    #[test]
    fn hamiltonian_with_imaginary_eigenvalues_is_an_error() {
        // a = b = r = 1, q = −2: a²r² + b²qr < 0, the Hamiltonian's eigenvalues are ±i and no
        // real solution exists; the sign iteration cannot converge.
        let m = |v: f64| mat(&[&[v]]);
        let err = solve_care(
            m(1.0).as_ref(),
            m(1.0).as_ref(),
            m(-2.0).as_ref(),
            m(1.0).as_ref(),
        )
        .unwrap_err();
        assert!(
            matches!(
                err,
                RiccatiError::NoConvergence {
                    stage: Stage::HamiltonianSign,
                    ..
                }
            ),
            "{err:?}"
        );
    }

    #[test]
    fn bad_control_weights_are_rejected() {
        let a = mat(&[&[0.0, 1.0], &[0.0, 0.0]]);
        let b = mat(&[&[0.0, 1.0], &[1.0, 0.0]]);
        let q = Mat::<f64>::identity(2, 2);
        for r in [
            mat(&[&[1.0, 0.0], &[0.0, -1.0]]),
            mat(&[&[1.0, 0.0], &[0.0, 0.0]]),
            mat(&[&[1.0, 2.0], &[2.0, 1.0]]),
            mat(&[&[1.0, 0.5], &[0.0, 1.0]]),
            mat(&[&[1.0, 0.0], &[0.0, 1e-17]]),
            mat(&[&[-1.0, 0.0], &[0.0, -1.0]]),
        ] {
            let err = solve_care(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap_err();
            assert!(
                matches!(err, RiccatiError::RNotPositiveDefinite),
                "{r:?}: {err:?}"
            );
        }
    }

    #[test]
    fn non_finite_and_malformed_inputs_are_rejected() {
        let a = mat(&[&[0.0, 1.0], &[0.0, 0.0]]);
        let b = mat(&[&[0.0], &[1.0]]);
        let q = Mat::<f64>::identity(2, 2);
        let r = mat(&[&[1.0]]);
        let mut bad = a.clone();
        bad[(1, 0)] = f64::NAN;
        let err = solve_care(bad.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap_err();
        assert!(matches!(err, RiccatiError::NonFinite), "{err:?}");
        let mut bad = q.clone();
        bad[(0, 0)] = f64::INFINITY;
        let err = solve_care(a.as_ref(), b.as_ref(), bad.as_ref(), r.as_ref()).unwrap_err();
        assert!(matches!(err, RiccatiError::NonFinite), "{err:?}");
        let err = solve_care(
            a.as_ref(),
            b.as_ref(),
            q.as_ref(),
            mat(&[&[f64::NAN]]).as_ref(),
        )
        .unwrap_err();
        assert!(matches!(err, RiccatiError::NonFinite), "{err:?}");

        let skew = mat(&[&[1.0, 0.1], &[0.0, 1.0]]);
        let err = solve_care(a.as_ref(), b.as_ref(), skew.as_ref(), r.as_ref()).unwrap_err();
        assert!(matches!(err, RiccatiError::QNotSymmetric), "{err:?}");

        let b3 = Mat::<f64>::zeros(3, 1);
        let err = solve_care(a.as_ref(), b3.as_ref(), q.as_ref(), r.as_ref()).unwrap_err();
        assert!(
            matches!(
                err,
                RiccatiError::DimensionMismatch {
                    what: "B",
                    expected: (2, 1),
                    found: (3, 1)
                }
            ),
            "{err:?}"
        );
        let r2 = Mat::<f64>::identity(2, 2);
        let err = solve_care(a.as_ref(), b.as_ref(), q.as_ref(), r2.as_ref()).unwrap_err();
        assert!(
            matches!(err, RiccatiError::DimensionMismatch { what: "R", .. }),
            "{err:?}"
        );
        let wide = Mat::<f64>::zeros(2, 3);
        let err = solve_care(wide.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap_err();
        assert!(
            matches!(err, RiccatiError::DimensionMismatch { what: "A", .. }),
            "{err:?}"
        );
        assert_eq!(err.to_string(), "A is 2x3, expected 2x2");
    }

    #[test]
    fn lyapunov_solver_solves_and_detects_instability() {
        let mut rng = SplitMix(3);
        let n = 10;
        // Hurwitz by diagonal dominance.
        let a = Mat::from_fn(n, n, |i, j| {
            let v = rng.symmetric();
            if i == j {
                -(n as f64) - v.abs()
            } else {
                v
            }
        });
        let c = rng.matrix(n, n);
        let w = &c + c.transpose();
        let y = lyapunov(a.as_ref(), w.as_ref()).unwrap();
        let res = a.transpose() * &y + &y * &a + &w;
        assert!(res.norm_l2() < 1e-13 * (w.norm_l2() + 2.0 * (a.transpose() * &y).norm_l2()));
        let flipped = Mat::from_fn(n, n, |i, j| {
            if i == 0 && j == 0 {
                -a[(i, j)]
            } else {
                a[(i, j)]
            }
        });
        // a[0][0] > 0 with the rest dominant keeps one eigenvalue in the right half-plane.
        let result = lyapunov(flipped.as_ref(), w.as_ref());
        assert_eq!(result.unwrap_err(), LyapunovFailure::NotHurwitz);
    }

    #[test]
    fn balancing_is_exact_and_reduces_the_hamiltonian_norm() {
        let mut rng = SplitMix(5);
        let n = 6;
        let t: Vec<f64> = (0..n).map(|i| 10f64.powi(i as i32 - 3)).collect();
        let a0 = rng.matrix(n, n);
        let a = Mat::from_fn(n, n, |i, j| a0[(i, j)] * t[j] / t[i]);
        let b = Mat::from_fn(n, 1, |i, _| 1.0 / t[i]);
        let g = &b * b.transpose();
        let q = Mat::from_fn(n, n, |i, j| if i == j { t[i] * t[i] } else { 0.0 });
        let d = symplectic_balance(a.as_ref(), g.as_ref(), q.as_ref());
        assert!(
            d.iter().all(|v| v.log2().fract() == 0.0),
            "not powers of two: {d:?}"
        );
        let norm = |d: &[f64]| {
            let ab = Mat::from_fn(n, n, |i, j| a[(i, j)] * d[j] / d[i]);
            let gb = Mat::from_fn(n, n, |i, j| g[(i, j)] / (d[i] * d[j]));
            let qb = Mat::from_fn(n, n, |i, j| q[(i, j)] * d[i] * d[j]);
            (2.0 * ab.squared_norm_l2() + gb.squared_norm_l2() + qb.squared_norm_l2()).sqrt()
        };
        assert!(norm(&d) < 1e-3 * norm(&vec![1.0; n]));
    }
}
