//! Continuous-time state-space systems with named states, inputs and outputs.

use faer::prelude::*;
use faer::{c64, Mat};

/// Names of states, inputs or outputs, shared between systems of the same structure.
pub type Names = std::sync::Arc<Vec<String>>;

/// ẋ = A x + B u, y = C x + D u, with output i delayed by `output_delay_s[i]` (the exact-delay
/// form: frequency responses multiply row i by e^{−jωτᵢ}; a model for eigenvalues carries its
/// delays as Padé states instead and has all delays zero).
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    pub a: Mat<f64>,
    pub b: Mat<f64>,
    pub c: Mat<f64>,
    pub d: Mat<f64>,
    pub states: Names,
    pub inputs: Names,
    pub outputs: Names,
    pub output_delay_s: Vec<f64>,
}

impl StateSpace {
    pub fn nx(&self) -> usize {
        self.a.nrows()
    }
    pub fn nu(&self) -> usize {
        self.b.ncols()
    }
    pub fn ny(&self) -> usize {
        self.c.nrows()
    }

    /// Index of a named input.
    pub fn input(&self, name: &str) -> Option<usize> {
        self.inputs.iter().position(|n| n == name)
    }
    /// Index of a named output.
    pub fn output(&self, name: &str) -> Option<usize> {
        self.outputs.iter().position(|n| n == name)
    }
    /// Index of a named state.
    pub fn state(&self, name: &str) -> Option<usize> {
        self.states.iter().position(|n| n == name)
    }

    /// G(jω) = C (jωI − A)⁻¹ B + D, with the output delays applied. A dense complex LU per
    /// frequency: simple and accurate; batched analyses use structured paths.
    pub fn freq_response(&self, w: f64) -> Mat<c64> {
        let all: Vec<usize> = (0..self.ny()).collect();
        self.freq_response_rows(w, &all)
    }

    /// The rows `rows` of G(jω), computed as (C_rows (jωI − A)⁻¹) B: one solve with as many
    /// right-hand sides as selected outputs.
    pub fn freq_response_rows(&self, w: f64, rows: &[usize]) -> Mat<c64> {
        let n = self.nx();
        let nu = self.nu();
        let mut g = Mat::<c64>::from_fn(rows.len(), nu, |i, j| c64::new(self.d[(rows[i], j)], 0.0));
        if n > 0 {
            // (jωI − A)ᵀ Zᵀ = C_rowsᵀ
            let mt = Mat::<c64>::from_fn(n, n, |i, j| {
                c64::new(-self.a[(j, i)], if i == j { w } else { 0.0 })
            });
            let ct = Mat::<c64>::from_fn(n, rows.len(), |i, j| c64::new(self.c[(rows[j], i)], 0.0));
            let zt = mt.partial_piv_lu().solve(&ct);
            for r in 0..rows.len() {
                for j in 0..nu {
                    let mut acc = c64::new(0.0, 0.0);
                    for k in 0..n {
                        acc += zt[(k, r)] * self.b[(k, j)];
                    }
                    g[(r, j)] += acc;
                }
            }
        }
        for (r, &i) in rows.iter().enumerate() {
            let tau = self.output_delay_s[i];
            if tau != 0.0 {
                let rot = c64::new((w * tau).cos(), -(w * tau).sin());
                for j in 0..nu {
                    g[(r, j)] *= rot;
                }
            }
        }
        g
    }

    /// All eigenvalues of A.
    pub fn poles(&self) -> Result<Vec<c64>, faer::linalg::evd::EvdError> {
        if self.nx() == 0 {
            return Ok(Vec::new());
        }
        crate::linalg::eigenvalues(self.a.as_ref())
    }

    /// The system restricted to the named inputs and outputs (same states).
    pub fn select(&self, inputs: &[usize], outputs: &[usize]) -> StateSpace {
        StateSpace {
            a: self.a.clone(),
            b: Mat::from_fn(self.nx(), inputs.len(), |i, j| self.b[(i, inputs[j])]),
            c: Mat::from_fn(outputs.len(), self.nx(), |i, j| self.c[(outputs[i], j)]),
            d: Mat::from_fn(outputs.len(), inputs.len(), |i, j| {
                self.d[(outputs[i], inputs[j])]
            }),
            states: self.states.clone(),
            inputs: Names::new(inputs.iter().map(|&j| self.inputs[j].clone()).collect()),
            outputs: Names::new(outputs.iter().map(|&i| self.outputs[i].clone()).collect()),
            output_delay_s: outputs.iter().map(|&i| self.output_delay_s[i]).collect(),
        }
    }
}

/// Padé approximant of e^{−sτ} of order `n` as (A, B, C, D). Realised in scaled time s' = sτ
/// (where the coefficients are O(1)) and mapped back, so high orders stay well conditioned.
pub fn pade_delay(tau: f64, n: usize) -> (Mat<f64>, Vec<f64>, Vec<f64>, f64) {
    if n == 0 || tau == 0.0 {
        return (Mat::zeros(0, 0), Vec::new(), Vec::new(), 1.0);
    }
    // c_k = (2n−k)! n! / ((2n)! k! (n−k)!), denominator Σ c_k s'^k, numerator Σ c_k (−s')^k.
    let mut c = vec![1.0; n + 1];
    for k in 1..=n {
        c[k] = c[k - 1] * (n - k + 1) as f64 / (k as f64 * (2 * n - k + 1) as f64);
    }
    let lead = c[n];
    let den: Vec<f64> = c.iter().map(|x| x / lead).collect(); // monic
    let num: Vec<f64> = c
        .iter()
        .enumerate()
        .map(|(k, x)| x / lead * if k % 2 == 0 { 1.0 } else { -1.0 })
        .collect();
    let d = num[n]; // (−1)^n
                    // Controllable canonical form in s': x'_i' = x'_{i+1}, x'_n' = −Σ den_i x'_{i+1} + u.
    let a = Mat::from_fn(n, n, |i, j| {
        let v = if i + 1 < n {
            if j == i + 1 {
                1.0
            } else {
                0.0
            }
        } else {
            -den[j]
        };
        v / tau
    });
    let mut b = vec![0.0; n];
    b[n - 1] = 1.0 / tau;
    let cvec = (0..n).map(|i| num[i] - den[i] * d).collect();
    (a, b, cvec, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pade_matches_delay_at_low_frequency_and_is_allpass() {
        for n in 1..=6 {
            let tau = 0.06;
            let (a, b, c, d) = pade_delay(tau, n);
            let ss = StateSpace {
                a,
                b: Mat::from_fn(n, 1, |i, _| b[i]),
                c: Mat::from_fn(1, n, |_, j| c[j]),
                d: Mat::from_fn(1, 1, |_, _| d),
                states: Names::new(vec![String::new(); n]),
                inputs: Names::new(vec!["u".into()]),
                outputs: Names::new(vec!["y".into()]),
                output_delay_s: vec![0.0],
            };
            for &w in &[0.1, 1.0, 5.0] {
                let g = ss.freq_response(w)[(0, 0)];
                // All-pass to rounding; phase error of order (ωτ)^(2n+1), plus rounding.
                assert!((g.norm() - 1.0).abs() < 1e-12, "n={n} |G|={}", g.norm());
                let err = (g - c64::new((w * tau).cos(), -(w * tau).sin())).norm();
                assert!(
                    err < 2.0 * (w * tau).powi(2 * n as i32 + 1) + 1e-14,
                    "n={n} w={w} err={err}"
                );
            }
            assert!(ss.poles().unwrap().iter().all(|p| p.re < 0.0));
        }
    }
}
