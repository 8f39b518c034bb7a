//! Tabulated describing functions `N(a, ω)`, built once per sweep.

use super::nonlinearity::StaticNonlinearity;
use super::sampled::{periodic_describing_function, PeriodicDfOptions, SampledElement};
use super::static_df::{try_describing_function, QuadratureOptions};
use super::{invalid, DescribingError};
use faer::c64;

/// `n` points from `min` to `max` (inclusive) equally spaced in `ln`.
pub fn log_spaced(min: f64, max: f64, n: usize) -> Result<Vec<f64>, DescribingError> {
    if !(min.is_finite() && max.is_finite() && min > 0.0 && max > min) {
        return Err(invalid(
            "range",
            format!("need 0 < min < max < ∞, got [{min}, {max}]"),
        ));
    }
    if n < 2 {
        return Err(invalid("n", format!("need at least 2 points, got {n}")));
    }
    let (lo, hi) = (min.ln(), max.ln());
    let mut v: Vec<f64> = (0..n)
        .map(|i| (lo + (hi - lo) * i as f64 / (n - 1) as f64).exp())
        .collect();
    // Hit the end points exactly despite exp(ln(x)) rounding.
    v[0] = min;
    v[n - 1] = max;
    Ok(v)
}

/// A describing function tabulated on a grid of amplitudes × frequencies and
/// interpolated bilinearly in `(ln a, ln ω)` — the DF of a sampled element
/// costs milliseconds per point, so a sweep builds the table once and every
/// case interpolates it.
///
/// `values[i·freqs.len() + j]` is `N(amplitudes[i], freqs[j])`. A table with a
/// single frequency describes an ω-independent DF. Outside the grid the value
/// at the nearest edge is used, so a limit-cycle search should stay inside the
/// tabulated range.
#[derive(Debug, Clone, PartialEq)]
pub struct DfTable {
    /// Amplitudes, strictly increasing, positive.
    amplitudes: Vec<f64>,
    /// Frequencies in rad/s, strictly increasing, positive.
    freqs: Vec<f64>,
    /// Row-major values, amplitude-major.
    values: Vec<c64>,
    /// `ln` of the two axes: the interpolation is in `(ln a, ln ω)`, and a search calls it
    /// at every step.
    ln_amplitudes: LnAxis,
    ln_freqs: LnAxis,
}

/// One axis of a [`DfTable`] in `ln`, with a bucket index over it: a point's bracket is read
/// from its bucket and corrected by a step or two, not searched for (the searches call the
/// interpolation at every step).
#[derive(Debug, Clone, PartialEq)]
struct LnAxis {
    ln: Vec<f64>,
    /// `BUCKETS_PER_INTERVAL · (n − 1)` equal buckets over `[ln[0], ln[n − 1]]` per unit of
    /// `ln`.
    inv_width: f64,
    /// Per bucket, the last node at or below the bucket's start.
    bucket: Vec<u32>,
}

/// Buckets per interval of the axis: with nodes clustered where N changes fast (the RCS
/// amplitude axis is dense at the thresholds), a few nodes share a bucket.
const BUCKETS_PER_INTERVAL: usize = 4;

impl LnAxis {
    fn new(v: &[f64]) -> LnAxis {
        let ln: Vec<f64> = v.iter().map(|x| x.ln()).collect();
        let n = ln.len();
        let (mut inv_width, mut bucket) = (0.0, Vec::new());
        let span = if n >= 2 { ln[n - 1] - ln[0] } else { 0.0 };
        // An axis that is not increasing has no buckets; validation rejects it anyway.
        if span > 0.0 && span.is_finite() {
            let m = BUCKETS_PER_INTERVAL * (n - 1);
            inv_width = m as f64 / span;
            bucket = (0..m)
                .map(|b| {
                    let x = ln[0] + b as f64 / inv_width;
                    ln.partition_point(|&g| g <= x).clamp(1, n - 1) as u32 - 1
                })
                .collect();
        }
        LnAxis {
            ln,
            inv_width,
            bucket,
        }
    }

    /// Bracketing index and weight of `lx` (clamped to the axis); `lx` must not be NaN.
    /// The bracket is the one a binary search gives (the last node at or below `lx`), whatever
    /// the rounding of the bucket arithmetic: the bucket's node is only a first guess.
    fn locate(&self, lx: f64) -> (usize, f64) {
        let g = &self.ln;
        let n = g.len();
        if n == 1 || lx <= g[0] {
            return (0, 0.0);
        }
        if lx >= g[n - 1] {
            return (n - 2, 1.0);
        }
        // Here g[0] < lx < g[n − 1]: the bracket k has g[k] ≤ lx < g[k + 1], k ≤ n − 2.
        let b = ((lx - g[0]) * self.inv_width) as usize;
        let mut k = match self.bucket.get(b.min(self.bucket.len().saturating_sub(1))) {
            Some(&k) => k as usize,
            None => g.partition_point(|&x| x <= lx) - 1,
        };
        while k + 2 < n && g[k + 1] <= lx {
            k += 1;
        }
        while g[k] > lx {
            k -= 1;
        }
        let (lo, hi) = (g[k], g[k + 1]);
        (k, (lx - lo) / (hi - lo))
    }
}

fn check_axis(what: &'static str, v: &[f64]) -> Result<(), DescribingError> {
    if v.is_empty() {
        return Err(invalid(what, "must not be empty"));
    }
    if v.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
        return Err(invalid(what, "entries must be positive and finite"));
    }
    if v.windows(2).any(|w| w[1] <= w[0]) {
        return Err(invalid(what, "must be strictly increasing"));
    }
    Ok(())
}

impl DfTable {
    /// Table from explicit values (validated).
    pub fn new(
        amplitudes: Vec<f64>,
        freqs: Vec<f64>,
        values: Vec<c64>,
    ) -> Result<Self, DescribingError> {
        let t = Self {
            ln_amplitudes: LnAxis::new(&amplitudes),
            ln_freqs: LnAxis::new(&freqs),
            amplitudes,
            freqs,
            values,
        };
        t.validate()?;
        Ok(t)
    }

    /// Amplitudes of the grid, strictly increasing, positive.
    pub fn amplitudes(&self) -> &[f64] {
        &self.amplitudes
    }

    /// Frequencies of the grid in rad/s, strictly increasing, positive.
    pub fn freqs(&self) -> &[f64] {
        &self.freqs
    }

    /// The values, amplitude-major: `values()[i·freqs().len() + j]` is N at
    /// `(amplitudes()[i], freqs()[j])`.
    pub fn values(&self) -> &[c64] {
        &self.values
    }

    /// Checks the grid and the value count.
    fn validate(&self) -> Result<(), DescribingError> {
        check_axis("amplitudes", &self.amplitudes)?;
        check_axis("freqs", &self.freqs)?;
        let expected = self.amplitudes.len() * self.freqs.len();
        if self.values.len() != expected {
            return Err(DescribingError::DimensionMismatch {
                what: "DF table values",
                expected: expected.to_string(),
                got: self.values.len().to_string(),
            });
        }
        if self
            .values
            .iter()
            .any(|v| !(v.re.is_finite() && v.im.is_finite()))
        {
            return Err(DescribingError::NonFinite(
                "tabulating the describing function",
            ));
        }
        Ok(())
    }

    /// Tabulates `f(a, ω)` on the grid.
    pub fn tabulate<F>(
        amplitudes: Vec<f64>,
        freqs: Vec<f64>,
        mut f: F,
    ) -> Result<Self, DescribingError>
    where
        F: FnMut(f64, f64) -> Result<c64, DescribingError>,
    {
        check_axis("amplitudes", &amplitudes)?;
        check_axis("freqs", &freqs)?;
        let mut values = Vec::with_capacity(amplitudes.len() * freqs.len());
        for &a in &amplitudes {
            for &w in &freqs {
                values.push(f(a, w)?);
            }
        }
        Self::new(amplitudes, freqs, values)
    }

    /// ω-independent table of a static nonlinearity's DF (a single frequency
    /// column at 1 rad/s).
    pub fn from_static<N: StaticNonlinearity + ?Sized>(
        nl: &N,
        amplitudes: Vec<f64>,
        options: &QuadratureOptions,
    ) -> Result<Self, DescribingError> {
        Self::tabulate(amplitudes, vec![1.0], |a, _| {
            try_describing_function(nl, a, options)
        })
    }

    /// Table of a sampled element's frequency-dependent DF.
    pub fn from_sampled<E: SampledElement + ?Sized>(
        element: &mut E,
        amplitudes: Vec<f64>,
        freqs: Vec<f64>,
        options: &PeriodicDfOptions,
    ) -> Result<Self, DescribingError> {
        Self::tabulate(amplitudes, freqs, |a, w| {
            periodic_describing_function(element, a, w, options).map(|r| r.gain)
        })
    }

    /// [`from_sampled`](Self::from_sampled) with the rows shared out over the cores: each
    /// thread simulates its own element from `element` (every DF evaluation starts from a
    /// reset element, so the values are the same as one element's). The tables are built once
    /// per sweep, before any case can run, so this is the serial part of a sweep.
    pub fn from_sampled_parallel<E, M>(
        element: M,
        amplitudes: Vec<f64>,
        freqs: Vec<f64>,
        options: &PeriodicDfOptions,
    ) -> Result<Self, DescribingError>
    where
        E: SampledElement,
        M: Fn() -> E + Sync,
    {
        check_axis("amplitudes", &amplitudes)?;
        check_axis("freqs", &freqs)?;
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(amplitudes.len());
        let rows: Vec<Result<Vec<c64>, DescribingError>> = std::thread::scope(|s| {
            let workers: Vec<_> = (0..threads)
                .map(|t| {
                    let (element, amplitudes, freqs) = (&element, &amplitudes, &freqs);
                    s.spawn(move || {
                        let mut e = element();
                        // Rows t, t + threads, …: neighbouring rows cost alike.
                        (t..amplitudes.len())
                            .step_by(threads)
                            .map(|i| {
                                freqs
                                    .iter()
                                    .map(|&w| {
                                        periodic_describing_function(
                                            &mut e,
                                            amplitudes[i],
                                            w,
                                            options,
                                        )
                                        .map(|r| r.gain)
                                    })
                                    .collect::<Result<Vec<c64>, _>>()
                            })
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            let mut per_thread: Vec<std::vec::IntoIter<_>> = workers
                .into_iter()
                .map(|w| {
                    w.join()
                        .expect("describing-function worker panicked")
                        .into_iter()
                })
                .collect();
            (0..amplitudes.len())
                .map(|i| per_thread[i % threads].next().expect("one result per row"))
                .collect()
        });
        let mut values = Vec::with_capacity(amplitudes.len() * freqs.len());
        for row in rows {
            values.extend(row?);
        }
        Self::new(amplitudes, freqs, values)
    }

    /// Value at grid node `(i, j)`, if it exists.
    pub fn value(&self, i: usize, j: usize) -> Option<c64> {
        if i < self.amplitudes.len() && j < self.freqs.len() {
            self.values.get(i * self.freqs.len() + j).copied()
        } else {
            None
        }
    }

    /// Bilinear interpolation in `(ln a, ln ω)`, clamped to the grid; NaN at a NaN
    /// amplitude or frequency.
    pub fn interpolate(&self, a: f64, omega: f64) -> c64 {
        self.interpolate_ln(a.ln(), omega.ln())
    }

    /// [`interpolate`](Self::interpolate) at `(ln a, ln ω)`, for searches that work in those
    /// coordinates (no `exp`/`ln` round trip per call).
    pub fn interpolate_ln(&self, ln_a: f64, ln_omega: f64) -> c64 {
        let nw = self.freqs.len();
        if ln_a.is_nan() || ln_omega.is_nan() {
            return c64::new(f64::NAN, f64::NAN);
        }
        let (i, s) = self.ln_amplitudes.locate(ln_a);
        let (j, t) = self.ln_freqs.locate(ln_omega);
        let at = |i: usize, j: usize| self.values[i * nw + j];
        let i1 = (i + 1).min(self.amplitudes.len() - 1);
        let j1 = (j + 1).min(nw - 1);
        at(i, j) * ((1.0 - s) * (1.0 - t))
            + at(i1, j) * (s * (1.0 - t))
            + at(i, j1) * ((1.0 - s) * t)
            + at(i1, j1) * (s * t)
    }

    /// [`interpolate`](Self::interpolate) at every node of the grid `amplitudes × freqs`,
    /// amplitude-major (`out[i·freqs.len() + j]` at `(amplitudes[i], freqs[j])`), bitwise equal
    /// to the pointwise values: the brackets and weights of each axis are found once.
    pub fn interpolate_grid(&self, amplitudes: &[f64], freqs: &[f64]) -> Vec<c64> {
        let nw = self.freqs.len();
        let nan = c64::new(f64::NAN, f64::NAN);
        let cols: Vec<Option<(usize, usize, f64)>> = freqs
            .iter()
            .map(|&w| {
                (!w.is_nan()).then(|| {
                    let (j, t) = self.ln_freqs.locate(w.ln());
                    (j, (j + 1).min(nw - 1), t)
                })
            })
            .collect();
        let mut out = Vec::with_capacity(amplitudes.len() * freqs.len());
        for &a in amplitudes {
            if a.is_nan() {
                out.extend(std::iter::repeat_n(nan, freqs.len()));
                continue;
            }
            let (i, s) = self.ln_amplitudes.locate(a.ln());
            let i1 = (i + 1).min(self.amplitudes.len() - 1);
            let (r0, r1) = (&self.values[i * nw..], &self.values[i1 * nw..]);
            out.extend(cols.iter().map(|c| match *c {
                None => nan,
                Some((j, j1, t)) => {
                    r0[j] * ((1.0 - s) * (1.0 - t))
                        + r1[j] * (s * (1.0 - t))
                        + r0[j1] * ((1.0 - s) * t)
                        + r1[j1] * (s * t)
                }
            }));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::super::nonlinearity::Relay;
    use super::super::pwm::PulseWidthModulator;
    use super::*;
    use std::f64::consts::PI;

    /// The bucketed bracket is the binary search's, at nodes, next to them (one ulp either
    /// side), between them and outside the axis, on equally and unequally spaced axes.
    #[test]
    fn computed_bracket_equals_the_binary_search() {
        let search = |ln: &[f64], lx: f64| -> (usize, f64) {
            let n = ln.len();
            if n == 1 || lx <= ln[0] {
                return (0, 0.0);
            }
            if lx >= ln[n - 1] {
                return (n - 2, 1.0);
            }
            let k = ln.partition_point(|&g| g <= lx) - 1;
            (k, (lx - ln[k]) / (ln[k + 1] - ln[k]))
        };
        let uneven: Vec<f64> = (0..40).map(|i| 0.01 * 1.3f64.powi(i * i / 7 + i)).collect();
        // The RCS amplitude axis: a cluster 1e-3 wide (relative) at a threshold, then
        // log-spaced.
        let mut clustered: Vec<f64> = (0..8)
            .map(|k| 0.008 * (1.0 + 10f64.powf(-3.0 + 3.0 * k as f64 / 7.0)))
            .collect();
        clustered.extend(log_spaced(0.02, 30.0, 60).unwrap());
        for v in [
            log_spaced(2e-3, 1.0, 1000).unwrap(),
            log_spaced(0.02, 12.0, 64).unwrap(),
            log_spaced(0.5, 2.0, 2).unwrap(),
            uneven,
            clustered,
        ] {
            let axis = LnAxis::new(&v);
            assert_eq!(axis.bucket.len(), BUCKETS_PER_INTERVAL * (v.len() - 1));
            let mut probes = vec![f64::NEG_INFINITY, f64::INFINITY, axis.ln[0] - 1.0];
            for (k, &g) in axis.ln.iter().enumerate() {
                probes.extend([g, g.next_down(), g.next_up()]);
                if let Some(&h) = axis.ln.get(k + 1) {
                    probes.extend([0.5 * (g + h), g + 0.999 * (h - g)]);
                }
            }
            for lx in probes {
                let (got, want) = (axis.locate(lx), search(&axis.ln, lx));
                assert_eq!(got.0, want.0, "bracket of {lx}");
                assert_eq!(got.1.to_bits(), want.1.to_bits(), "weight at {lx}");
            }
        }
    }

    #[test]
    fn reproduces_functions_bilinear_in_log_coordinates() {
        let amplitudes = log_spaced(0.01, 10.0, 7).unwrap();
        let freqs = log_spaced(0.1, 100.0, 5).unwrap();
        let f = |a: f64, w: f64| c64::new(a.ln() + 2.0 * w.ln() + 0.5 * a.ln() * w.ln(), -a.ln());
        let table = DfTable::tabulate(amplitudes, freqs, |a, w| Ok(f(a, w))).unwrap();
        for (a, w) in [
            (0.01, 0.1),
            (0.0333, 7.7),
            (2.2, 99.0),
            (10.0, 100.0),
            (0.5, 1.0),
        ] {
            assert!(
                (table.interpolate(a, w) - f(a, w)).norm() < 1e-12,
                "({a}, {w})"
            );
        }
        // Clamped outside the grid.
        assert!((table.interpolate(1e-5, 1e4) - f(0.01, 100.0)).norm() < 1e-12);
    }

    #[test]
    fn grid_interpolation_equals_pointwise_bitwise() {
        let amplitudes = log_spaced(0.01, 10.0, 7).unwrap();
        let freqs = log_spaced(0.1, 100.0, 5).unwrap();
        let f = |a: f64, w: f64| c64::new(a.sin() + w.ln() * a, (a * w).cos());
        let table = DfTable::tabulate(amplitudes, freqs, |a, w| Ok(f(a, w))).unwrap();
        // Nodes, interior points, both ends and beyond them, and NaN.
        let amps = [1e-4, 0.01, 0.0333, 0.5, 2.2, 10.0, 30.0, f64::NAN];
        let ws = [0.01, 0.1, 0.77, 7.7, 99.0, 100.0, 1e3, f64::NAN];
        let grid = table.interpolate_grid(&amps, &ws);
        assert_eq!(grid.len(), amps.len() * ws.len());
        for (i, &a) in amps.iter().enumerate() {
            for (j, &w) in ws.iter().enumerate() {
                let (g, p) = (grid[i * ws.len() + j], table.interpolate(a, w));
                let same =
                    |x: f64, y: f64| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan());
                assert!(
                    same(g.re, p.re) && same(g.im, p.im),
                    "({a}, {w}): {g} vs {p}"
                );
            }
        }
    }

    #[test]
    fn static_table_interpolates_relay_df_to_second_order() {
        let relay = Relay::new(1.0).unwrap();
        let exact = |a: f64| 4.0 / (PI * a);
        for n in [41, 161] {
            // 1/a is exp(−u) in u = ln a: linear interpolation between nodes
            // a cell h apart errs (relatively) by ((1−t) + t·e^{−h})·e^{th} − 1,
            // ≈ h²/8 at its maximum.
            let h = (10.0f64 / 1e-3).ln() / (n - 1) as f64;
            let tol = (0..=10_000)
                .map(|k| k as f64 / 10_000.0)
                .map(|t| ((1.0 - t) + t * (-h).exp()) * (t * h).exp() - 1.0)
                .fold(0.0, f64::max)
                + 1e-12;
            let table = DfTable::from_static(
                &relay,
                log_spaced(1e-3, 10.0, n).unwrap(),
                &QuadratureOptions::default(),
            )
            .unwrap();
            let worst = (0..997)
                .map(|k| 1e-3 * 10f64.powf(4.0 * (k as f64 + 0.5) / 997.0))
                .map(|a| (table.interpolate(a, 3.0).re / exact(a) - 1.0).abs())
                .fold(0.0, f64::max);
            assert!(worst <= tol && worst > 0.9 * tol, "n={n}: {worst} vs {tol}");
        }
    }

    #[test]
    fn sampled_table_matches_direct_evaluation_at_nodes() {
        let mut pwm = PulseWidthModulator::default();
        let amplitudes = log_spaced(0.2, 2.0, 3).unwrap();
        let freqs = log_spaced(0.5, 20.0, 3).unwrap();
        let opts = PeriodicDfOptions {
            bias: 0.3,
            ..PeriodicDfOptions::default()
        };
        let table =
            DfTable::from_sampled(&mut pwm, amplitudes.clone(), freqs.clone(), &opts).unwrap();
        let direct =
            periodic_describing_function(&mut pwm, amplitudes[1], freqs[2], &opts).unwrap();
        assert_eq!(table.interpolate(amplitudes[1], freqs[2]), direct.gain);
        assert_eq!(table.value(1, 2), Some(direct.gain));
        assert_eq!(table.value(3, 0), None);
    }

    #[test]
    fn parallel_sampled_table_equals_the_serial_one() {
        // More rows than threads, and a row count that does not divide evenly.
        let amplitudes = log_spaced(0.05, 3.0, 11).unwrap();
        let freqs = log_spaced(0.5, 20.0, 4).unwrap();
        let opts = PeriodicDfOptions {
            bias: 0.1,
            ..PeriodicDfOptions::default()
        };
        let mut pwm = PulseWidthModulator::default();
        let serial =
            DfTable::from_sampled(&mut pwm, amplitudes.clone(), freqs.clone(), &opts).unwrap();
        let parallel =
            DfTable::from_sampled_parallel(PulseWidthModulator::default, amplitudes, freqs, &opts)
                .unwrap();
        assert_eq!(serial, parallel);
        assert!(DfTable::from_sampled_parallel(
            PulseWidthModulator::default,
            vec![2.0, 1.0],
            vec![1.0],
            &opts
        )
        .is_err());
    }

    #[test]
    fn rejects_inconsistent_tables() {
        assert!(DfTable::new(vec![1.0, 2.0], vec![1.0], vec![c64::new(1.0, 0.0)]).is_err());
        assert!(DfTable::new(vec![2.0, 1.0], vec![1.0], vec![c64::new(1.0, 0.0); 2]).is_err());
        assert!(DfTable::new(vec![1.0, 2.0], vec![], vec![]).is_err());
        let t = DfTable::new(vec![1.0, 2.0], vec![1.0], vec![c64::new(1.0, 0.0); 2]).unwrap();
        assert!(t.interpolate(f64::NAN, 1.0).re.is_nan());
        assert!(t.interpolate(1.5, f64::NAN).im.is_nan());
    }
}
