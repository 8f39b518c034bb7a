//! A linear functional of the plant's states and inputs: one row of [A B] or [C D].

use faer::Mat;

#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub x: Vec<f64>,
    pub u: Vec<f64>,
}

impl Row {
    pub fn zeros(n: usize, m: usize) -> Row {
        Row {
            x: vec![0.0; n],
            u: vec![0.0; m],
        }
    }

    /// self += k · other
    pub fn axpy(&mut self, k: f64, other: &Row) {
        if k == 0.0 {
            return;
        }
        for (a, b) in self.x.iter_mut().zip(&other.x) {
            *a += k * b;
        }
        for (a, b) in self.u.iter_mut().zip(&other.u) {
            *a += k * b;
        }
    }

    /// Writes this row as row `i` of (x-matrix, u-matrix).
    pub fn write(&self, xm: &mut Mat<f64>, um: &mut Mat<f64>, i: usize) {
        for (j, &v) in self.x.iter().enumerate() {
            if v != 0.0 {
                xm[(i, j)] = v;
            }
        }
        for (j, &v) in self.u.iter().enumerate() {
            if v != 0.0 {
                um[(i, j)] = v;
            }
        }
    }
}
