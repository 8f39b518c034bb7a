//! Plant + mixing + controller, broken or closed at the seven demand break points.
//!
//! Sign convention: the loop transfer matrix is L(s) = −K(s)·P(s)·M, from demands injected
//! at the break points to the demands the controller computes, so that closing a loop
//! (injection = computed demand) is negative feedback through L: det(I + L) = 0.

use faer::linalg::solvers::DenseSolveCore;
use faer::Mat;

use crate::plant::Plant;
use crate::ss::{Names, StateSpace};

/// A break point: one controller demand before the mixing logic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum LoopId {
    RollRcs,
    PitchRcs,
    YawRcs,
    NzRcs,
    RollAero,
    PitchAero,
    YawAero,
}

/// The break points in controller-output order.
pub const ALL_LOOPS: [LoopId; 7] = [
    LoopId::RollRcs,
    LoopId::PitchRcs,
    LoopId::YawRcs,
    LoopId::NzRcs,
    LoopId::RollAero,
    LoopId::PitchAero,
    LoopId::YawAero,
];

impl LoopId {
    pub fn name(self) -> &'static str {
        match self {
            LoopId::RollRcs => "roll_rcs",
            LoopId::PitchRcs => "pitch_rcs",
            LoopId::YawRcs => "yaw_rcs",
            LoopId::NzRcs => "nz_rcs",
            LoopId::RollAero => "roll_aero",
            LoopId::PitchAero => "pitch_aero",
            LoopId::YawAero => "yaw_aero",
        }
    }
    pub fn index(self) -> usize {
        ALL_LOOPS.iter().position(|&l| l == self).expect("listed")
    }
    pub fn from_name(s: &str) -> Option<LoopId> {
        ALL_LOOPS.into_iter().find(|l| l.name() == s)
    }
    pub fn is_rcs(self) -> bool {
        self.index() < 4
    }
}

/// Which loops are closed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Config {
    /// Surfaces only (RCS loops open).
    AeroOnly,
    /// RCS only (surface loops open).
    RcsOnly,
    /// Everything closed.
    Blended,
}

pub const CONFIGS: [Config; 3] = [Config::AeroOnly, Config::RcsOnly, Config::Blended];

impl Config {
    pub fn name(self) -> &'static str {
        match self {
            Config::AeroOnly => "aero_only",
            Config::RcsOnly => "rcs_only",
            Config::Blended => "blended",
        }
    }
    pub fn from_name(s: &str) -> Option<Config> {
        CONFIGS.into_iter().find(|c| c.name() == s)
    }
    /// The loops this configuration closes.
    pub fn loops(self) -> Vec<LoopId> {
        ALL_LOOPS
            .into_iter()
            .filter(|l| match self {
                Config::AeroOnly => !l.is_rcs(),
                Config::RcsOnly => l.is_rcs(),
                Config::Blended => true,
            })
            .collect()
    }
    /// Indices of the loops this configuration closes other than `lp`: those closed round it
    /// when it is opened, loop at a time.
    pub fn others(self, lp: LoopId) -> Vec<usize> {
        self.loops()
            .into_iter()
            .filter(|&c| c != lp)
            .map(LoopId::index)
            .collect()
    }
}

/// Mixing from the seven demands to the plant inputs (throttles, surface commands; gust 0).
pub fn demand_mixing(plant: &Plant) -> Mat<f64> {
    let nu = plant.ss.nu();
    let (nj, ns) = (plant.mixing.kjmix.nrows(), plant.mixing.ksmix.nrows());
    Mat::from_fn(nu, 7, |i, j| {
        if i < nj && j < 4 {
            plant.mixing.kjmix[(i, j)]
        } else if i >= nj && i < nj + ns && j >= 4 {
            plant.mixing.ksmix[(i - nj, j - 4)]
        } else {
            0.0
        }
    })
}

/// The measured rows and the demand mixing, computed once per case for L(jω)
/// (`analysis::CaseModel::loop_transfer`).
pub fn interconnect_parts(plant: &Plant, ctrl: &StateSpace) -> (Vec<usize>, Mat<f64>) {
    (measured_rows(plant, ctrl), demand_mixing(plant))
}

/// Rows of the plant outputs the controller reads.
pub fn measured_rows(plant: &Plant, ctrl: &StateSpace) -> Vec<usize> {
    ctrl.inputs
        .iter()
        .map(|n| {
            plant
                .ss
                .output(n)
                .unwrap_or_else(|| panic!("plant lacks controller input {n}"))
        })
        .collect()
}

/// The closed loop with the loops in `closed` closed, as a system from the seven demand
/// injections to the seven controller demands (states: plant, then controller). Its A is the
/// closed-loop matrix; for loop-at-a-time analysis take input i and output i, negated.
pub fn closed_loop(
    plant: &Plant,
    ctrl: &StateSpace,
    closed: &[crate::control::LoopId],
) -> StateSpace {
    let p = &plant.ss;
    let t = Feedback::new(plant, ctrl, closed);
    let (n, nc) = (p.nx(), ctrl.nx());
    let a = t.state_matrix(p, ctrl);
    let u_d = &t.g * &t.mix;
    let y_d = &t.dm * &u_d;
    let nt = n + nc;
    let mut b = Mat::zeros(nt, 7);
    let mut c = Mat::zeros(7, nt);
    let b_top = &p.b * &u_d;
    let b_bot = &ctrl.b * &y_d;
    let c_x = &ctrl.d * &t.y_x;
    let c_xc = &ctrl.c + &ctrl.d * &t.y_xc;
    let d = &ctrl.d * &y_d;
    for j in 0..7 {
        for i in 0..n {
            b[(i, j)] = b_top[(i, j)];
        }
        for i in 0..nc {
            b[(n + i, j)] = b_bot[(i, j)];
        }
    }
    for i in 0..7 {
        for j in 0..n {
            c[(i, j)] = c_x[(i, j)];
        }
        for j in 0..nc {
            c[(i, n + j)] = c_xc[(i, j)];
        }
    }
    let names: Vec<String> = crate::control::ALL_LOOPS
        .iter()
        .map(|l| l.name().to_string())
        .collect();
    StateSpace {
        a,
        b,
        c,
        d,
        states: Names::new(p.states.iter().chain(ctrl.states.iter()).cloned().collect()),
        inputs: Names::new(names.iter().map(|n| format!("{n}_injected")).collect()),
        outputs: Names::new(names),
        output_delay_s: vec![0.0; 7],
    }
}

/// The plant (inputs mixed from the seven demands, the outputs the controller reads) in
/// series with the controller, broken at the seven demands: from the demands injected to the
/// demands the controller computes, states [plant; controller]:
/// A = [[A_p, 0], [B_k·C_m, A_k]], B = [B_p·M; B_k·D_m·M], C = [D_k·C_m, C_k], D = D_k·D_m·M.
/// Output delays are not part of it. Where no delay separates plant and controller, the loop
/// transfer matrix is L = −(its transfer); closing the loops S (injection = computed demand)
/// gives the closed-loop matrix A + B_S (I − D_SS)⁻¹ C_S, the A of [`closed_loop`].
#[derive(Debug, Clone)]
pub struct DemandSeries {
    pub a: Mat<f64>,
    pub b: Mat<f64>,
    pub c: Mat<f64>,
    pub d: Mat<f64>,
}

impl DemandSeries {
    /// From the plant's A and its measured part ([`measured_part`]) and the controller.
    pub fn new(
        a_p: faer::MatRef<'_, f64>,
        measured: &MeasuredPart,
        ctrl: &StateSpace,
    ) -> DemandSeries {
        let (bm, cm, dm) = (&measured.bm, &measured.cm, &measured.dm);
        let (np, nk) = (a_p.nrows(), ctrl.nx());
        let n = np + nk;
        let bk_cm = &ctrl.b * cm;
        let bk_dm = &ctrl.b * dm;
        let dk_cm = &ctrl.d * cm;
        let a = Mat::from_fn(n, n, |i, j| match (i < np, j < np) {
            (true, true) => a_p[(i, j)],
            (true, false) => 0.0,
            (false, true) => bk_cm[(i - np, j)],
            (false, false) => ctrl.a[(i - np, j - np)],
        });
        let b = Mat::from_fn(n, bm.ncols(), |i, j| {
            if i < np {
                bm[(i, j)]
            } else {
                bk_dm[(i - np, j)]
            }
        });
        let c = Mat::from_fn(ctrl.ny(), n, |i, j| {
            if j < np {
                dk_cm[(i, j)]
            } else {
                ctrl.c[(i, j - np)]
            }
        });
        let d = &ctrl.d * dm;
        DemandSeries { a, b, c, d }
    }

    /// The closed-loop state matrix with the loops `closed` closed: A + B_S (I − D_SS)⁻¹ C_S
    /// (the same matrix as [`closed_loop`]'s, from a rank-|S| update instead of the
    /// interconnection's products).
    pub fn closed_state_matrix(&self, closed: &[crate::control::LoopId]) -> Mat<f64> {
        let s: Vec<usize> = closed.iter().map(|l| l.index()).collect();
        let (n, k) = (self.a.nrows(), s.len());
        let mut wc = Mat::from_fn(k, n, |r, j| self.c[(s[r], j)]);
        if s.iter().any(|&r| s.iter().any(|&c| self.d[(r, c)] != 0.0)) {
            let i_dss = Mat::from_fn(k, k, |r, c| f64::from(r == c) - self.d[(s[r], s[c])]);
            wc = faer::linalg::solvers::Solve::solve(&i_dss.partial_piv_lu(), &wc);
        }
        let mut a = self.a.clone();
        for j in 0..n {
            let col = a.col_as_slice_mut(j);
            for (r, &loop_index) in s.iter().enumerate() {
                let f = wc[(r, j)];
                if f != 0.0 {
                    let b = self.b.col_as_slice(loop_index);
                    col.iter_mut().zip(b).for_each(|(a, b)| *a += b * f);
                }
            }
        }
        a
    }
}

/// The plant from the seven demands to the outputs the controller reads: B_p·M, C_m, D_m·M
/// and those outputs' delays.
#[derive(Debug, Clone)]
pub struct MeasuredPart {
    pub bm: Mat<f64>,
    pub cm: Mat<f64>,
    pub dm: Mat<f64>,
    pub delays_s: Vec<f64>,
}

/// [`MeasuredPart`] of `plant` for the controller `ctrl`.
pub fn measured_part(plant: &Plant, ctrl: &StateSpace) -> MeasuredPart {
    let (rows, mix) = interconnect_parts(plant, ctrl);
    let p = &plant.ss;
    MeasuredPart {
        bm: &p.b * &mix,
        cm: Mat::from_fn(rows.len(), p.nx(), |i, j| p.c[(rows[i], j)]),
        dm: Mat::from_fn(rows.len(), p.nu(), |i, j| p.d[(rows[i], j)]) * &mix,
        delays_s: rows.iter().map(|&i| p.output_delay_s[i]).collect(),
    }
}

/// What closing the loops `closed` makes of the plant input u and the measured outputs y:
/// u = G M d + G M S (Ck xc + Dk Cm x) with G = (I − M S Dk Dm)⁻¹ (identity when Dm = 0),
/// M the demand mixing and S the selection of the closed loops; u = u_x x + u_xc xc + G M d,
/// y = y_x x + y_xc xc + Dm G M d.
struct Feedback {
    dm: Mat<f64>,
    mix: Mat<f64>,
    g: Mat<f64>,
    u_x: Mat<f64>,
    u_xc: Mat<f64>,
    y_x: Mat<f64>,
    y_xc: Mat<f64>,
}

impl Feedback {
    fn new(plant: &Plant, ctrl: &StateSpace, closed: &[crate::control::LoopId]) -> Feedback {
        let p = &plant.ss;
        let rows = measured_rows(plant, ctrl);
        let (n, nu) = (p.nx(), p.nu());
        let cm = Mat::from_fn(rows.len(), n, |i, j| p.c[(rows[i], j)]);
        let dm = Mat::from_fn(rows.len(), nu, |i, j| p.d[(rows[i], j)]);
        let mix = demand_mixing(plant);
        let mut ms = mix.clone(); // M·S: only closed loops feed back
        for l in crate::control::ALL_LOOPS {
            if !closed.contains(&l) {
                for i in 0..nu {
                    ms[(i, l.index())] = 0.0;
                }
            }
        }
        let g = (Mat::<f64>::identity(nu, nu) - &ms * &ctrl.d * &dm)
            .partial_piv_lu()
            .inverse();
        let u_x = &g * &ms * &ctrl.d * &cm;
        let u_xc = &g * &ms * &ctrl.c;
        let y_x = &cm + &dm * &u_x;
        let y_xc = &dm * &u_xc;
        Feedback {
            dm,
            mix,
            g,
            u_x,
            u_xc,
            y_x,
            y_xc,
        }
    }

    /// [[A_p + B_p u_x, B_p u_xc], [B_k y_x, A_k + B_k y_xc]].
    fn state_matrix(&self, p: &StateSpace, ctrl: &StateSpace) -> Mat<f64> {
        let (n, nc) = (p.nx(), ctrl.nx());
        let top_x = &p.a + &p.b * &self.u_x;
        let top_xc = &p.b * &self.u_xc;
        let bot_x = &ctrl.b * &self.y_x;
        let bot_xc = &ctrl.a + &ctrl.b * &self.y_xc;
        Mat::from_fn(n + nc, n + nc, |i, j| match (i < n, j < n) {
            (true, true) => top_x[(i, j)],
            (true, false) => top_xc[(i, j - n)],
            (false, true) => bot_x[(i - n, j)],
            (false, false) => bot_xc[(i - n, j - n)],
        })
    }
}

/// The broken loop of `lp` with the loops of `closed` (not containing `lp`) closed, as a SISO
/// system whose transfer is L(s) (negative-feedback convention).
pub fn open_loop_ss(
    plant: &Plant,
    ctrl: &StateSpace,
    closed: &[crate::control::LoopId],
    lp: crate::control::LoopId,
) -> StateSpace {
    let cl = closed_loop(plant, ctrl, closed);
    let i = lp.index();
    let mut ss = cl.select(&[i], &[i]);
    ss.c = -&ss.c;
    ss.d = -&ss.d;
    ss.inputs = Names::new(vec![format!("{}_injected", lp.name())]);
    ss.outputs = Names::new(vec![format!("minus_{}_computed", lp.name())]);
    ss
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::linalg::solvers::Solve;

    #[test]
    fn closing_a_series_with_feedthrough_solves_the_algebraic_loop() {
        // The Shuttle's series connections have D = 0; a made-up one with D ≠ 0 checks the
        // (I − D_SS)⁻¹ of the update against the closed loop written with the selection S
        // as a 7×7 diagonal: d = S·c, c = C·x + D·d, so A_cl = A + B (I − S·D)⁻¹ S·C.
        let mut x = 0x5eedu64;
        let mut next = || {
            x = x
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let n = 9;
        let series = DemandSeries {
            a: Mat::from_fn(n, n, |_, _| next()),
            b: Mat::from_fn(n, 7, |_, _| next()),
            c: Mat::from_fn(7, n, |_, _| next()),
            d: Mat::from_fn(7, 7, |_, _| 0.3 * next()),
        };
        for cfg in CONFIGS {
            let loops = cfg.loops();
            let sel = Mat::from_fn(7, 7, |i, j| {
                f64::from(i == j && loops.iter().any(|l| l.index() == i))
            });
            let i_sd = Mat::<f64>::identity(7, 7) - &sel * &series.d;
            let want = &series.a + &series.b * i_sd.partial_piv_lu().solve(&sel * &series.c);
            let got = series.closed_state_matrix(&loops);
            for j in 0..n {
                for i in 0..n {
                    let err = (got[(i, j)] - want[(i, j)]).abs();
                    assert!(err < 1e-13, "{}: ({i}, {j}) off by {err:e}", cfg.name());
                }
            }
        }
    }
}
