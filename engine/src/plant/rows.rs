//! A linear functional of the plant's states and inputs: one row of [A B] or [C D].
//!
//! Rows are sparse (sorted (column, value) pairs over the n states followed by the m inputs):
//! a plant row touches a handful of states, and rebuilding the plant for every case of a sweep
//! must not pay for dense rows of ~175 entries each.

use faer::Mat;

#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    n: usize,
    e: Vec<(u32, f64)>,
}

impl Row {
    pub fn zeros(n: usize, _m: usize) -> Row {
        Row { n, e: Vec::new() }
    }

    fn add_key(&mut self, key: usize, v: f64) {
        if v == 0.0 {
            return;
        }
        let key = key as u32;
        match self.e.binary_search_by_key(&key, |&(k, _)| k) {
            Ok(i) => self.e[i].1 += v,
            Err(i) => self.e.insert(i, (key, v)),
        }
    }

    fn set_key(&mut self, key: usize, v: f64) {
        let key = key as u32;
        match self.e.binary_search_by_key(&key, |&(k, _)| k) {
            Ok(i) => self.e[i].1 = v,
            Err(i) => self.e.insert(i, (key, v)),
        }
    }

    /// Adds `v` to the coefficient of state `i`.
    pub fn add_x(&mut self, i: usize, v: f64) {
        self.add_key(i, v);
    }
    /// Adds `v` to the coefficient of input `j`.
    pub fn add_u(&mut self, j: usize, v: f64) {
        self.add_key(self.n + j, v);
    }
    /// Sets the coefficient of state `i`.
    pub fn set_x(&mut self, i: usize, v: f64) {
        self.set_key(i, v);
    }
    /// Sets the coefficient of input `j`.
    pub fn set_u(&mut self, j: usize, v: f64) {
        self.set_key(self.n + j, v);
    }

    /// self += k · other
    pub fn axpy(&mut self, k: f64, other: &Row) {
        if k == 0.0 || other.e.is_empty() {
            return;
        }
        if self.e.is_empty() {
            self.e = other.e.iter().map(|&(c, v)| (c, k * v)).collect();
            return;
        }
        // Short rows (a deflection, an air-relative angle) are added in place: no new vector.
        if other.e.len() <= 4 {
            for &(c, v) in &other.e {
                self.add_key(c as usize, k * v);
            }
            return;
        }
        let mut out = Vec::with_capacity(self.e.len() + other.e.len());
        let (mut i, mut j) = (0, 0);
        while i < self.e.len() || j < other.e.len() {
            let a = self.e.get(i).map(|x| x.0).unwrap_or(u32::MAX);
            let b = other.e.get(j).map(|x| x.0).unwrap_or(u32::MAX);
            if a < b {
                out.push(self.e[i]);
                i += 1;
            } else if b < a {
                out.push((b, k * other.e[j].1));
                j += 1;
            } else {
                out.push((a, self.e[i].1 + k * other.e[j].1));
                i += 1;
                j += 1;
            }
        }
        self.e = out;
    }

    /// dense += k · self, over the concatenated (states, inputs) index.
    pub fn add_to_dense(&self, k: f64, dense: &mut [f64]) {
        for &(c, v) in &self.e {
            dense[c as usize] += k * v;
        }
    }

    /// The row holding the non-zeros of `dense` (states then inputs).
    pub fn from_dense(n: usize, dense: &[f64]) -> Row {
        Row {
            n,
            e: dense
                .iter()
                .enumerate()
                .filter(|(_, v)| **v != 0.0)
                .map(|(c, &v)| (c as u32, v))
                .collect(),
        }
    }

    /// Writes this row as row `i` of (x-matrix, u-matrix).
    pub fn write(&self, xm: &mut Mat<f64>, um: &mut Mat<f64>, i: usize) {
        for &(c, v) in &self.e {
            let c = c as usize;
            if c < self.n {
                xm[(i, c)] = v;
            } else {
                um[(i, c - self.n)] = v;
            }
        }
    }
}
