//! Exact discretisation of a linear system over a fixed step, and the stepper that applies it.
//!
//! Over one step of length h with the input held constant, ẋ = A x + B u integrates exactly to
//! x⁺ = Φ x + Γ u, Φ = e^{Ah}, Γ = ∫₀ʰ e^{As} ds B (zero-order hold). Both come from one matrix
//! exponential of the augmented matrix [[A, B], [0, 0]]·h. The stepper then costs one dense
//! matrix–vector product per step, whatever the stiffness of A: a 1 ms step on a plant with
//! kilo-radian-per-second actuator and Padé poles is as exact as on a slow one.

use faer::linalg::matmul::matmul;
use faer::prelude::*;
use faer::{Accum, Mat, MatRef, Par};

/// Coefficients of the [13/13] Padé approximant of e^x (Higham 2005).
const PADE13: [f64; 14] = [
    64764752532480000.0,
    32382376266240000.0,
    7771770303897600.0,
    1187353796428800.0,
    129060195264000.0,
    10559470521600.0,
    670442572800.0,
    33522128640.0,
    1323241920.0,
    40840800.0,
    960960.0,
    16380.0,
    182.0,
    1.0,
];
/// ‖A‖₁ below which the [13/13] approximant is accurate to double precision (Higham 2005).
const THETA13: f64 = 5.371920351148152;

fn norm1(a: MatRef<'_, f64>) -> f64 {
    (0..a.ncols())
        .map(|j| (0..a.nrows()).map(|i| a[(i, j)].abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

/// e^A by scaling and squaring with the [13/13] Padé approximant (Higham 2005, without the
/// lower-degree shortcuts: every matrix here is small enough for the fixed cost not to matter).
pub fn expm(a: MatRef<'_, f64>) -> Mat<f64> {
    let n = a.nrows();
    assert_eq!(n, a.ncols(), "expm of a non-square matrix");
    let nrm = norm1(a);
    assert!(nrm.is_finite(), "expm of a matrix with non-finite entries");
    let s = if nrm > THETA13 {
        (nrm / THETA13).log2().ceil() as i32
    } else {
        0
    };
    let scale = 0.5f64.powi(s);
    let a1 = Mat::from_fn(n, n, |i, j| a[(i, j)] * scale);
    let id = Mat::<f64>::identity(n, n);
    let a2 = &a1 * &a1;
    let a4 = &a2 * &a2;
    let a6 = &a4 * &a2;
    let b = PADE13;
    let lin = |c6: f64, c4: f64, c2: f64, c0: f64| -> Mat<f64> {
        Mat::from_fn(n, n, |i, j| {
            c6 * a6[(i, j)] + c4 * a4[(i, j)] + c2 * a2[(i, j)] + c0 * id[(i, j)]
        })
    };
    let u_inner = &a6 * lin(b[13], b[11], b[9], 0.0) + lin(b[7], b[5], b[3], b[1]);
    let u = &a1 * &u_inner;
    let v = &a6 * lin(b[12], b[10], b[8], 0.0) + lin(b[6], b[4], b[2], b[0]);
    let p = &v + &u;
    let q = &v - &u;
    let mut r = q.partial_piv_lu().solve(&p);
    for _ in 0..s {
        r = &r * &r;
    }
    r
}

/// (Φ, Γ) of ẋ = A x + B u over a step h with u held (zero-order hold).
pub fn zoh(a: MatRef<'_, f64>, b: MatRef<'_, f64>, h: f64) -> (Mat<f64>, Mat<f64>) {
    let (n, m) = (a.nrows(), b.ncols());
    let aug = Mat::from_fn(n + m, n + m, |i, j| {
        if i >= n {
            0.0
        } else if j < n {
            a[(i, j)] * h
        } else {
            b[(i, j - n)] * h
        }
    });
    let e = expm(aug.as_ref());
    (
        Mat::from_fn(n, n, |i, j| e[(i, j)]),
        Mat::from_fn(n, m, |i, j| e[(i, n + j)]),
    )
}

/// x⁺ = Φ x + Γ u, applied as one product of [Φ Γ] with [x; u].
#[derive(Debug, Clone)]
pub struct Stepper {
    m: Mat<f64>,
    z: Mat<f64>,
    next: Mat<f64>,
    n: usize,
}

impl Stepper {
    /// The exact stepper of (A, B) over `h`.
    pub fn new(a: MatRef<'_, f64>, b: MatRef<'_, f64>, h: f64) -> Stepper {
        let (phi, gamma) = zoh(a, b, h);
        Stepper::from_discrete(phi.as_ref(), gamma.as_ref())
    }

    /// A stepper from an already discrete (Φ, Γ).
    pub fn from_discrete(phi: MatRef<'_, f64>, gamma: MatRef<'_, f64>) -> Stepper {
        let (n, m) = (phi.nrows(), gamma.ncols());
        let mm = Mat::from_fn(n, n + m, |i, j| {
            if j < n {
                phi[(i, j)]
            } else {
                gamma[(i, j - n)]
            }
        });
        Stepper {
            m: mm,
            z: Mat::zeros(n + m, 1),
            next: Mat::zeros(n, 1),
            n,
        }
    }

    pub fn states(&self) -> usize {
        self.n
    }
    pub fn inputs(&self) -> usize {
        self.z.nrows() - self.n
    }
    /// The state, x.
    pub fn x(&self) -> impl Iterator<Item = f64> + '_ {
        (0..self.n).map(|i| self.z[(i, 0)])
    }
    pub fn x_at(&self, i: usize) -> f64 {
        self.z[(i, 0)]
    }
    pub fn set_x(&mut self, i: usize, v: f64) {
        self.z[(i, 0)] = v;
    }
    /// Sets the input held over the next step.
    pub fn set_u(&mut self, u: &[f64]) {
        assert_eq!(u.len(), self.inputs());
        for (k, &v) in u.iter().enumerate() {
            self.z[(self.n + k, 0)] = v;
        }
    }
    /// [x; u] as a column (for output maps written over both).
    pub fn xu(&self) -> MatRef<'_, f64> {
        self.z.as_ref()
    }
    /// Advances one step.
    pub fn step(&mut self) {
        matmul(
            self.next.as_mut(),
            Accum::Replace,
            self.m.as_ref(),
            self.z.as_ref(),
            1.0,
            Par::Seq,
        );
        for i in 0..self.n {
            self.z[(i, 0)] = self.next[(i, 0)];
        }
    }
}

/// y = M·[x; u] for an output map M over the stepper's state and input.
#[derive(Debug, Clone)]
pub struct OutputMap {
    m: Mat<f64>,
    y: Mat<f64>,
}

impl OutputMap {
    pub fn new(m: Mat<f64>) -> OutputMap {
        let y = Mat::zeros(m.nrows(), 1);
        OutputMap { m, y }
    }
    pub fn rows(&self) -> usize {
        self.m.nrows()
    }
    /// Evaluates the outputs at the stepper's current state and held input.
    pub fn eval(&mut self, s: &Stepper) -> &[f64] {
        matmul(
            self.y.as_mut(),
            Accum::Replace,
            self.m.as_ref(),
            s.xu(),
            1.0,
            Par::Seq,
        );
        self.y.col_as_slice(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expm_of_rotation_and_of_stiff_diagonal() {
        let w = 3.0;
        let a = Mat::from_fn(2, 2, |i, j| match (i, j) {
            (0, 1) => w,
            (1, 0) => -w,
            _ => 0.0,
        });
        let e = expm(a.as_ref());
        assert!((e[(0, 0)] - w.cos()).abs() < 1e-14);
        assert!((e[(0, 1)] - w.sin()).abs() < 1e-14);
        let d = Mat::from_fn(3, 3, |i, j| if i == j { [-1e4, -1.0, 0.5][i] } else { 0.0 });
        let e = expm(d.as_ref());
        assert!(e[(0, 0)].abs() < 1e-300 || e[(0, 0)] < 1e-100);
        // Scaling by 2^-11 for the −1e4 entry and squaring back costs the slow entries about
        // 2^11 rounding errors each.
        assert!((e[(1, 1)] / (-1f64).exp() - 1.0).abs() < 1e-11);
        assert!((e[(2, 2)] / 0.5f64.exp() - 1.0).abs() < 1e-11);
    }

    #[test]
    fn zoh_of_first_order_lag_and_integrator() {
        // ẋ = −p x + u: Φ = e^{−ph}, Γ = (1 − e^{−ph})/p; ẋ = u: Φ = 1, Γ = h.
        let (p, h) = (7.0, 0.013);
        let a = Mat::from_fn(2, 2, |i, j| if i == 0 && j == 0 { -p } else { 0.0 });
        let b = Mat::from_fn(2, 1, |_, _| 1.0);
        let (phi, gamma) = zoh(a.as_ref(), b.as_ref(), h);
        assert!((phi[(0, 0)] - (-p * h).exp()).abs() < 1e-15);
        assert!((gamma[(0, 0)] - (1.0 - (-p * h).exp()) / p).abs() < 1e-15);
        assert!((phi[(1, 1)] - 1.0).abs() < 1e-15);
        assert!((gamma[(1, 0)] - h).abs() < 1e-15);
        let mut s = Stepper::new(a.as_ref(), b.as_ref(), h);
        s.set_u(&[1.0]);
        for _ in 0..100 {
            s.step();
        }
        let t = 100.0 * h;
        assert!((s.x_at(0) - (1.0 - (-p * t).exp()) / p).abs() < 1e-13);
        assert!((s.x_at(1) - t).abs() < 1e-12);
    }
}
