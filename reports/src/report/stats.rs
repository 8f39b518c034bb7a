//! Streaming accumulators of the report: fixed-bin histograms, extremes with the case they
//! come from, binned grids, bounded top-k lists. Every accumulator has a fixed size (it does
//! not grow with the number of cases) and merges with another of its kind, so batches can be
//! folded on several threads and combined in any order with the same result (ties between
//! equal values go to the smaller case id).

/// An extreme value and the case it comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Extreme {
    pub value: f64,
    pub case_id: u64,
}

/// Keeps the smallest (`max == false`) or largest value; equal values keep the smaller case.
pub fn keep(slot: &mut Option<Extreme>, value: f64, case_id: u64, max: bool) {
    if value.is_nan() {
        return;
    }
    let better = match slot {
        None => true,
        Some(w) => {
            let (a, b) = if max {
                (value, w.value)
            } else {
                (w.value, value)
            };
            a > b || (value == w.value && case_id < w.case_id)
        }
    };
    if better {
        *slot = Some(Extreme { value, case_id });
    }
}

/// Merges two extremes with the rule of [`keep`].
pub fn merge_extreme(a: &mut Option<Extreme>, b: Option<Extreme>, max: bool) {
    if let Some(b) = b {
        keep(a, b.value, b.case_id, max);
    }
}

/// How a histogram bins its values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scale {
    Linear,
    /// Bins of equal width in log10 of the value (values ≤ 0 fall below the range).
    Log10,
}

/// A histogram with fine fixed bins over a fixed range (in the scale's coordinate), plus
/// counts below and above it. The fine bins are merged into display bins afterwards, over
/// the range the data occupy: one pass, exact counts, no range to guess from a sample.
#[derive(Debug, Clone, PartialEq)]
pub struct FineHist {
    pub scale: Scale,
    /// Lower edge of bin 0 (in the scale's coordinate: the value, or log10 of it).
    pub lo: f64,
    /// Bin width in the same coordinate.
    pub width: f64,
    pub counts: Vec<u64>,
    pub below: u64,
    pub above: u64,
}

impl FineHist {
    pub fn new(scale: Scale, lo: f64, hi: f64, width: f64) -> FineHist {
        let n = ((hi - lo) / width).round().max(1.0) as usize;
        FineHist {
            scale,
            lo,
            width,
            counts: vec![0; n],
            below: 0,
            above: 0,
        }
    }

    /// The coordinate of a value on this histogram's scale (−∞ for a non-positive value on
    /// a log scale).
    pub fn coord(&self, v: f64) -> f64 {
        match self.scale {
            Scale::Linear => v,
            Scale::Log10 if v > 0.0 => v.log10(),
            Scale::Log10 => f64::NEG_INFINITY,
        }
    }

    /// Counts a finite value.
    pub fn add(&mut self, v: f64) {
        let t = (self.coord(v) - self.lo) / self.width;
        if t < 0.0 {
            self.below += 1;
        } else if t >= self.counts.len() as f64 {
            self.above += 1;
        } else {
            self.counts[t as usize] += 1;
        }
    }

    pub fn merge(&mut self, o: &FineHist) {
        for (a, b) in self.counts.iter_mut().zip(&o.counts) {
            *a += b;
        }
        self.below += o.below;
        self.above += o.above;
    }

    /// Display bins over the occupied fine bins: at most about `target` bins whose width is
    /// a 1-2-5 multiple of the fine width and whose edges fall on fine edges. Returns the
    /// bins as (lower edge, upper edge, count), edges in the scale's coordinate.
    pub fn display_bins(&self, target: usize) -> Vec<(f64, f64, u64)> {
        let Some(first) = self.counts.iter().position(|&c| c > 0) else {
            return Vec::new();
        };
        let last = self.counts.iter().rposition(|&c| c > 0).unwrap_or(first);
        let span = last + 1 - first;
        let mut group = 1usize;
        for k in 0.. {
            let base = 10usize.pow(k);
            let found = [1, 2, 5]
                .iter()
                .map(|m| m * base)
                .find(|&g| span.div_ceil(g) <= target);
            if let Some(g) = found {
                group = g;
                break;
            }
        }
        let start = first / group * group;
        let mut out = Vec::new();
        let mut i = start;
        while i <= last {
            let end = (i + group).min(self.counts.len());
            let c: u64 = self.counts[i..end].iter().sum();
            out.push((
                self.lo + i as f64 * self.width,
                self.lo + (i + group) as f64 * self.width,
                c,
            ));
            i += group;
        }
        out
    }
}

/// Everything the report keeps about one margin column of one loop.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricAgg {
    pub finite: u64,
    pub pos_inf: u64,
    pub neg_inf: u64,
    /// Null (and NaN, which the writer never produces) values.
    pub null: u64,
    pub min: Option<Extreme>,
    pub max: Option<Extreme>,
    pub hist: FineHist,
}

impl MetricAgg {
    pub fn new(def: &MetricDef) -> MetricAgg {
        MetricAgg {
            finite: 0,
            pos_inf: 0,
            neg_inf: 0,
            null: 0,
            min: None,
            max: None,
            hist: FineHist::new(def.scale, def.lo, def.hi, def.fine),
        }
    }

    pub fn add(&mut self, v: Option<f64>, case_id: u64) {
        match v {
            None => self.null += 1,
            Some(x) if x.is_nan() => self.null += 1,
            Some(x) if x == f64::INFINITY => self.pos_inf += 1,
            Some(x) if x == f64::NEG_INFINITY => self.neg_inf += 1,
            Some(x) => {
                self.finite += 1;
                keep(&mut self.min, x, case_id, false);
                keep(&mut self.max, x, case_id, true);
                self.hist.add(x);
            }
        }
    }

    pub fn merge(&mut self, o: &MetricAgg) {
        self.finite += o.finite;
        self.pos_inf += o.pos_inf;
        self.neg_inf += o.neg_inf;
        self.null += o.null;
        merge_extreme(&mut self.min, o.min, false);
        merge_extreme(&mut self.max, o.max, true);
        self.hist.merge(&o.hist);
    }

    /// The worst finite value under the metric's convention.
    pub fn worst(&self, def: &MetricDef) -> Option<Extreme> {
        if def.worst_is_max {
            self.max
        } else {
            self.min
        }
    }
}

/// A margin column of `margins` as the report shows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricDef {
    pub column: &'static str,
    pub label: &'static str,
    pub unit: &'static str,
    /// The worst value is the largest (`gm_low_db`: negative, worst closest to 0 dB).
    pub worst_is_max: bool,
    pub scale: Scale,
    /// Fine-bin range and width, in the scale's coordinate.
    pub lo: f64,
    pub hi: f64,
    pub fine: f64,
}

/// The margin columns with histograms. Fine ranges cover every physically meaningful value
/// (a phase margin is within ±180°; gain margins beyond ±200 dB and delay margins outside
/// 0.1 ms … 1000 s are counted below or above the range, never dropped).
pub const MARGIN_METRICS: [MetricDef; 5] = [
    MetricDef {
        column: "pm_deg",
        label: "phase margin",
        unit: "deg",
        worst_is_max: false,
        scale: Scale::Linear,
        lo: -180.0,
        hi: 180.0,
        fine: 0.02,
    },
    MetricDef {
        column: "gm_high_db",
        label: "upper gain margin",
        unit: "dB",
        worst_is_max: false,
        scale: Scale::Linear,
        lo: 0.0,
        hi: 200.0,
        fine: 0.02,
    },
    MetricDef {
        column: "gm_low_db",
        label: "lower gain margin",
        unit: "dB",
        worst_is_max: true,
        scale: Scale::Linear,
        lo: -200.0,
        hi: 0.0,
        fine: 0.02,
    },
    MetricDef {
        column: "dm_s",
        label: "delay margin",
        unit: "s",
        worst_is_max: false,
        scale: Scale::Log10,
        lo: -4.0,
        hi: 3.0,
        fine: 0.002,
    },
    MetricDef {
        column: "flex_gm_db",
        label: "flex gain margin",
        unit: "dB",
        worst_is_max: false,
        scale: Scale::Linear,
        lo: -100.0,
        hi: 200.0,
        fine: 0.05,
    },
];

/// A 2-D grid of counts over fixed ranges, with the counts outside it.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid2 {
    pub nx: usize,
    pub ny: usize,
    pub x: (f64, f64),
    pub y: (f64, f64),
    pub counts: Vec<u64>,
    pub outside: u64,
}

impl Grid2 {
    pub fn new(nx: usize, ny: usize, x: (f64, f64), y: (f64, f64)) -> Grid2 {
        Grid2 {
            nx,
            ny,
            x,
            y,
            counts: vec![0; nx * ny],
            outside: 0,
        }
    }

    /// The cell of (x, y), `None` outside (the top and right edges belong to the last cell).
    pub fn cell(&self, x: f64, y: f64) -> Option<usize> {
        let i = bin(x, self.x, self.nx)?;
        let j = bin(y, self.y, self.ny)?;
        Some(j * self.nx + i)
    }

    pub fn add(&mut self, x: f64, y: f64) {
        match self.cell(x, y) {
            Some(c) => self.counts[c] += 1,
            None => self.outside += 1,
        }
    }

    pub fn merge(&mut self, o: &Grid2) {
        for (a, b) in self.counts.iter_mut().zip(&o.counts) {
            *a += b;
        }
        self.outside += o.outside;
    }
}

/// Bins of equal width in a monotone coordinate u(v), found from their edges in v (no
/// transcendental function per value): a table indexed by the top 16 bits of the value's
/// order-preserving bit pattern (sign, exponent, 4 mantissa bits: 1/16 of an octave) gives
/// the first candidate bin, and a short forward scan over the edges finds the bin.
#[derive(Debug, Clone, PartialEq)]
pub struct Edges {
    /// n + 1 increasing edges in v.
    pub v: Vec<f64>,
    start: Vec<u16>,
}

/// A u64 that orders like the f64 (−0 just below +0; NaN is never asked for).
fn order_key(x: f64) -> u64 {
    let b = x.to_bits();
    if b >> 63 == 1 {
        !b
    } else {
        b | (1 << 63)
    }
}

impl Edges {
    /// `n` (< 65536) bins equal in u over [u0, u1]; `inverse` maps u back to v.
    pub fn new(u0: f64, u1: f64, n: usize, inverse: impl Fn(f64) -> f64) -> Edges {
        assert!(n > 0 && n < u16::MAX as usize, "bins must fit the table");
        let v: Vec<f64> = (0..=n)
            .map(|i| inverse(u0 + (u1 - u0) * i as f64 / n as f64))
            .collect();
        let start = (0..1u64 << 16)
            .map(|p| {
                // The smallest value whose key has this prefix.
                let key = p << 48;
                let bits = if key >> 63 == 1 {
                    key & !(1 << 63)
                } else {
                    !key
                };
                let x = f64::from_bits(bits);
                if x.is_nan() {
                    return 0;
                }
                v.partition_point(|&e| e <= x).saturating_sub(1).min(n - 1) as u16
            })
            .collect();
        Edges { v, start }
    }

    /// The bin of `x` (the top edge in the last bin), `None` outside or NaN.
    pub fn bin(&self, x: f64) -> Option<usize> {
        let n = self.v.len() - 1;
        if !(x >= self.v[0] && x <= self.v[n]) {
            return None;
        }
        let mut i = self.start[(order_key(x) >> 48) as usize] as usize;
        while i + 1 < n && self.v[i + 1] <= x {
            i += 1;
        }
        Some(i)
    }
}

/// The bin of `v` among `n` equal bins over `range` (the upper edge in the last bin); a
/// degenerate range puts everything in the middle bin.
pub fn bin(v: f64, range: (f64, f64), n: usize) -> Option<usize> {
    let (lo, hi) = range;
    if !v.is_finite() || v < lo || v > hi {
        return None;
    }
    if hi <= lo {
        return Some(n / 2);
    }
    Some(
        (((v - lo) / (hi - lo)) * n as f64)
            .floor()
            .min(n as f64 - 1.0) as usize,
    )
}

/// One cell of a parameter-pair grid (kept together: one cache line per update).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairCell {
    pub count: u32,
    /// The worst (smallest) value in the cell; +∞ when empty.
    pub min: f64,
    pub sum: f64,
    pub sum_sq: f64,
}

/// Per cell of a parameter-pair grid: cases, the worst (smallest) value of a per-case
/// metric, and the sums behind the cell means.
#[derive(Debug, Clone, PartialEq)]
pub struct PairGrid {
    pub cells: Vec<PairCell>,
}

impl PairGrid {
    pub fn new(cells: usize) -> PairGrid {
        PairGrid {
            cells: vec![
                PairCell {
                    count: 0,
                    min: f64::INFINITY,
                    sum: 0.0,
                    sum_sq: 0.0,
                };
                cells
            ],
        }
    }

    pub fn add(&mut self, cell: usize, v: f64) {
        let c = &mut self.cells[cell];
        c.count += 1;
        c.min = c.min.min(v);
        c.sum += v;
        c.sum_sq += v * v;
    }

    pub fn merge(&mut self, o: &PairGrid) {
        for (a, b) in self.cells.iter_mut().zip(&o.cells) {
            a.count += b.count;
            a.min = a.min.min(b.min);
            a.sum += b.sum;
            a.sum_sq += b.sum_sq;
        }
    }

    /// The correlation ratio η² adjusted for the number of occupied cells k among n cases,
    /// 1 − (1 − η²)(n − 1)/(n − k): the share of the variance of the metric that the cell
    /// means explain (0: the pair tells nothing about the metric, 1: everything), without
    /// the bias of sparse cells (n cases in n cells would give η² = 1).
    pub fn eta_squared_adjusted(&self) -> f64 {
        let n: f64 = self.cells.iter().map(|c| c.count as f64).sum();
        let k = self.cells.iter().filter(|c| c.count > 0).count() as f64;
        if n <= k {
            return 0.0;
        }
        (1.0 - (1.0 - self.eta_squared()) * (n - 1.0) / (n - k)).clamp(0.0, 1.0)
    }

    /// The correlation ratio η²: the share of the variance of the metric that the cell
    /// means explain.
    pub fn eta_squared(&self) -> f64 {
        let n: f64 = self.cells.iter().map(|c| c.count as f64).sum();
        if n < 2.0 {
            return 0.0;
        }
        let total: f64 = self.cells.iter().map(|c| c.sum).sum();
        let total_sq: f64 = self.cells.iter().map(|c| c.sum_sq).sum();
        let mean = total / n;
        let ss_total = total_sq - n * mean * mean;
        if ss_total <= 1e-12 * total_sq.abs().max(1e-300) {
            return 0.0;
        }
        let ss_between: f64 = self
            .cells
            .iter()
            .filter(|c| c.count > 0)
            .map(|c| {
                let m = c.sum / c.count as f64;
                c.count as f64 * (m - mean) * (m - mean)
            })
            .sum();
        (ss_between / ss_total).clamp(0.0, 1.0)
    }
}

/// Streaming Pearson correlation of two variables.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Corr {
    pub n: f64,
    pub sx: f64,
    pub sy: f64,
    pub sxx: f64,
    pub syy: f64,
    pub sxy: f64,
}

impl Corr {
    pub fn add(&mut self, x: f64, y: f64) {
        self.n += 1.0;
        self.sx += x;
        self.sy += y;
        self.sxx += x * x;
        self.syy += y * y;
        self.sxy += x * y;
    }

    pub fn merge(&mut self, o: &Corr) {
        self.n += o.n;
        self.sx += o.sx;
        self.sy += o.sy;
        self.sxx += o.sxx;
        self.syy += o.syy;
        self.sxy += o.sxy;
    }

    /// Pearson's r, `None` with fewer than 3 pairs or a constant variable.
    pub fn r(&self) -> Option<f64> {
        if self.n < 3.0 {
            return None;
        }
        let vx = self.sxx - self.sx * self.sx / self.n;
        let vy = self.syy - self.sy * self.sy / self.n;
        let cov = self.sxy - self.sx * self.sy / self.n;
        let tiny = 1e-12;
        if vx <= tiny * self.sxx.abs().max(1e-300) || vy <= tiny * self.syy.abs().max(1e-300) {
            return None;
        }
        Some((cov / (vx * vy).sqrt()).clamp(-1.0, 1.0))
    }
}

/// The `k` entries with the smallest keys (ties: smaller case id first).
#[derive(Debug, Clone, PartialEq)]
pub struct TopK<T> {
    pub k: usize,
    pub items: Vec<(f64, u64, T)>,
}

impl<T: Clone> TopK<T> {
    pub fn new(k: usize) -> TopK<T> {
        TopK {
            k,
            items: Vec::with_capacity(k + 1),
        }
    }

    fn before(a: (f64, u64), b: (f64, u64)) -> bool {
        a.0 < b.0 || (a.0 == b.0 && a.1 < b.1)
    }

    /// Whether an entry with this key would be kept (cheap test before building `T`).
    pub fn wants(&self, key: f64, case_id: u64) -> bool {
        self.items.len() < self.k
            || self
                .items
                .last()
                .is_some_and(|l| Self::before((key, case_id), (l.0, l.1)))
    }

    pub fn push(&mut self, key: f64, case_id: u64, item: T) {
        if key.is_nan() || !self.wants(key, case_id) {
            return;
        }
        let at = self
            .items
            .iter()
            .position(|e| Self::before((key, case_id), (e.0, e.1)))
            .unwrap_or(self.items.len());
        self.items.insert(at, (key, case_id, item));
        self.items.truncate(self.k);
    }

    pub fn merge(&mut self, o: &TopK<T>) {
        for (key, id, item) in &o.items {
            self.push(*key, *id, item.clone());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn display_bins_cover_the_occupied_range_on_fine_edges() {
        let mut h = FineHist::new(Scale::Linear, -180.0, 180.0, 0.1);
        for v in [40.05, 41.0, 55.3, 59.99] {
            h.add(v);
        }
        h.add(500.0);
        assert_eq!(h.above, 1);
        let bins = h.display_bins(30);
        assert!(bins.len() <= 30 && bins.len() >= 10, "{}", bins.len());
        assert_eq!(bins.iter().map(|b| b.2).sum::<u64>(), 4);
        assert!(bins[0].0 <= 40.05 && bins.last().unwrap().1 >= 59.99);
        // Edges are on multiples of the display width (1-2-5 times 0.1).
        let w = bins[0].1 - bins[0].0;
        assert!(((bins[0].0 / w) - (bins[0].0 / w).round()).abs() < 1e-6);
    }

    #[test]
    fn extremes_ties_go_to_the_smaller_case_in_any_order() {
        let mut a = None;
        keep(&mut a, 1.0, 7, false);
        keep(&mut a, 1.0, 3, false);
        keep(&mut a, 2.0, 1, false);
        assert_eq!(
            a,
            Some(Extreme {
                value: 1.0,
                case_id: 3
            })
        );
        let mut b = None;
        keep(&mut b, 1.0, 3, true);
        merge_extreme(
            &mut b,
            Some(Extreme {
                value: 1.0,
                case_id: 2,
            }),
            true,
        );
        assert_eq!(b.unwrap().case_id, 2);
    }

    #[test]
    fn top_k_keeps_the_smallest_and_merges() {
        let mut a = TopK::new(3);
        let mut b = TopK::new(3);
        for (i, v) in [5.0, 1.0, 4.0, 2.0, 3.0, 0.5].iter().enumerate() {
            if i % 2 == 0 {
                a.push(*v, i as u64, ());
            } else {
                b.push(*v, i as u64, ());
            }
        }
        a.merge(&b);
        let keys: Vec<f64> = a.items.iter().map(|e| e.0).collect();
        assert_eq!(keys, vec![0.5, 1.0, 2.0]);
    }

    #[test]
    fn edges_bin_like_the_coordinate_they_invert() {
        let (p, n) = (0.01f64, 480);
        let (u0, u1) = ((-1.0e4f64 / p).asinh(), (1.0e2f64 / p).asinh());
        let e = Edges::new(u0, u1, n, |u| u.sinh() * p);
        for x in [
            -9999.0, -123.4, -1.0, -0.0123, -0.0, 0.0, 1e-5, 0.5, 99.9, 100.0,
        ] {
            assert_eq!(e.bin(x), bin((x / p).asinh(), (u0, u1), n), "{x}");
        }
        // Every value between two edges falls in the bin they bound.
        for i in 0..n {
            let mid = 0.5 * (e.v[i] + e.v[i + 1]);
            assert_eq!(e.bin(mid), Some(i));
            assert_eq!(e.bin(e.v[i]), Some(i));
        }
        assert_eq!(e.bin(-2.0e4), None);
        assert_eq!(e.bin(f64::NAN), None);
    }

    #[test]
    fn correlation_and_eta_squared() {
        let mut c = Corr::default();
        let mut g = PairGrid::new(2);
        for i in 0..10 {
            let x = i as f64;
            c.add(x, 3.0 - 2.0 * x);
            g.add(usize::from(i >= 5), if i >= 5 { 10.0 } else { 0.0 });
        }
        assert!((c.r().unwrap() + 1.0).abs() < 1e-12);
        assert!((g.eta_squared() - 1.0).abs() < 1e-12);
        assert!((g.eta_squared_adjusted() - 1.0).abs() < 1e-12);
        // One case per cell explains nothing once adjusted.
        let mut sparse = PairGrid::new(10);
        for i in 0..10 {
            sparse.add(i, (i * 7 % 10) as f64);
        }
        assert!((sparse.eta_squared() - 1.0).abs() < 1e-12);
        assert_eq!(sparse.eta_squared_adjusted(), 0.0);
        let mut flat = PairGrid::new(2);
        for i in 0..10 {
            flat.add(i % 2, (i / 2) as f64);
        }
        assert!(flat.eta_squared() < 0.1);
    }
}
