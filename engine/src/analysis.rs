//! One case, fully analysed: closed-loop eigenvalues per configuration and loop-at-a-time
//! margins of every loop in every configuration.
//!
//! One MIMO loop-transfer response L(jω) of the fully opened system serves every loop: the
//! loop-at-a-time response of loop i with the set S of the configuration's other loops closed
//! is the Schur complement L_ii − L_iS (I + L_SS)⁻¹ L_Si. L(jω) is computed once per frequency
//! (the grid and every refinement point) and shared by all 14 loop/configuration pairs.

use std::cell::{OnceCell, RefCell};
use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use faer::{c64, Mat};

use crate::control::{
    controller_ss, measured_part, Config, DemandSeries, Design, LoopId, MeasuredPart, CONFIGS,
};
use crate::fastresp::{BlockResponse, ResponseScratch};
use crate::limitcycle::RcsDescribing;
use crate::linalg::cabs1;
use crate::margins::{
    analysis_grid, densify_band, loop_margins, loop_margins_on_grid, refine_grid, GridResponse,
    LoopMargins, MarginOptions, FLEX_BAND_PER_DECADE,
};
use crate::modes::wn_zeta;
use crate::plant::{build_plant, DelayModel, Plant, PlantError, PlantOptions};
use crate::ss::StateSpace;
use crate::vehicle::Vehicle;

/// How to analyse.
#[derive(Debug, Clone, PartialEq)]
pub struct AnalysisOptions {
    pub w_min_rad_s: f64,
    pub w_max_rad_s: f64,
    /// Density of the log part of the base grid (see [`analysis_grid`]), which
    /// [`refine_grid`] then refines wherever a loop changes fast. The default, 10, finds the
    /// same crossovers as a base of 240 on the Shuttle's dispersed cases
    /// (`sweeps/tests/grid_density.rs`).
    pub per_decade: usize,
    /// Delay form for the margins: exact e^{−sτ} (default) or the Padé states of the model.
    pub margin_delays: DelayModel,
    /// Include the controller's flex filters.
    pub flex_filters: bool,
    /// Plant options (flex, actuators, sensors, …); `None` uses the vehicle file's.
    pub plant: Option<PlantOptions>,
    /// Keep each loop's response on the analysis grid (for plots).
    pub keep_responses: bool,
}

impl Default for AnalysisOptions {
    fn default() -> Self {
        AnalysisOptions {
            w_min_rad_s: 1e-3,
            w_max_rad_s: 10f64.powf(2.5),
            per_decade: 10,
            margin_delays: DelayModel::Exact,
            flex_filters: true,
            plant: None,
            keep_responses: false,
        }
    }
}

impl AnalysisOptions {
    /// The rigid-body analysis of `v`: its rigid plant (no flex modes, actuator or sensor
    /// dynamics; the vehicle's rate axes and turn coordination) without the controller's flex
    /// filters, otherwise the defaults.
    pub fn rigid(v: &Vehicle) -> AnalysisOptions {
        AnalysisOptions {
            plant: Some(PlantOptions::rigid(
                v.options.rate_axes,
                v.options.turn_coordination,
            )),
            flex_filters: false,
            ..AnalysisOptions::default()
        }
    }
}

/// Closed-loop eigenvalue summary of one configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct EigenSummary {
    pub config: Config,
    pub stable: bool,
    pub max_real: f64,
    /// Least damping ratio over the eigenvalues (excluding exact zeros) and its natural frequency.
    pub min_zeta: f64,
    pub min_zeta_wn_rad_s: f64,
    /// Eigenvalues of the closed loop without its neutral states (see [`neutral_states`]).
    pub eigenvalues: Vec<c64>,
    /// States that cannot influence the feedback core (see [`neutral_states`]) and their
    /// eigenvalues; `stable` also requires these to have Re ≤ 0.
    pub neutral_states: Vec<String>,
    pub neutral_eigenvalues: Vec<c64>,
}

/// States that cannot influence the feedback core of the closed loop, i.e. the largest
/// strongly connected set of states (j influences i when A[i, j] ≠ 0). Ordering them last makes
/// A block triangular, so the eigenvalues split into those of the core side and those of these
/// states. Here they are the heading ψ (no loop feeds it back: an exact zero eigenvalue that
/// no feedback can move), the delay states of its estimate, and integrators of signals that a
/// configuration leaves unused. They are left out of the stability test, which is then about
/// the dynamics the loops act on; they are listed by name in the summary.
pub fn neutral_states(a: &Mat<f64>) -> Vec<usize> {
    let n = a.nrows();
    let core = largest_scc(a);
    // Everything with a path into the core matters.
    let mut matters = vec![false; n];
    let mut stack: Vec<usize> = core;
    for &i in &stack {
        matters[i] = true;
    }
    while let Some(i) = stack.pop() {
        for j in 0..n {
            if !matters[j] && a[(i, j)] != 0.0 {
                matters[j] = true;
                stack.push(j);
            }
        }
    }
    (0..n).filter(|&j| !matters[j]).collect()
}

/// The largest strongly connected component of the influence graph (Kosaraju, iterative).
#[allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)] // parallel arrays indexed alike; negations that refuse NaN
fn largest_scc(a: &Mat<f64>) -> Vec<usize> {
    let n = a.nrows();
    let edge = |from: usize, to: usize| from != to && a[(to, from)] != 0.0;
    // First pass: finishing order on the forward graph.
    let mut seen = vec![false; n];
    let mut order = Vec::with_capacity(n);
    for s in 0..n {
        if seen[s] {
            continue;
        }
        seen[s] = true;
        let mut stack = vec![(s, 0usize)];
        while let Some(&mut (v, ref mut next)) = stack.last_mut() {
            if let Some(w) = (*next..n).find(|&w| edge(v, w) && !seen[w]) {
                *next = w + 1;
                seen[w] = true;
                stack.push((w, 0));
            } else {
                order.push(v);
                stack.pop();
            }
        }
    }
    // Second pass on the reversed graph, in reverse finishing order.
    let mut comp = vec![usize::MAX; n];
    let mut best: Vec<usize> = Vec::new();
    for &s in order.iter().rev() {
        if comp[s] != usize::MAX {
            continue;
        }
        let mut members = vec![s];
        comp[s] = s;
        let mut k = 0;
        while k < members.len() {
            let v = members[k];
            for w in 0..n {
                if comp[w] == usize::MAX && edge(w, v) {
                    comp[w] = s;
                    members.push(w);
                }
            }
            k += 1;
        }
        if members.len() > best.len() {
            best = members;
        }
    }
    best
}

/// Closed-loop eigenvalues with the neutral states split off (A is block triangular in them).
pub fn closed_loop_eigen(config: Config, cl: &StateSpace) -> Result<EigenSummary, AnalysisError> {
    closed_loop_matrix_eigen(config, &cl.a, &|j| cl.states[j].clone())
}

/// [`closed_loop_eigen`] of the closed-loop matrix `cl_a` alone; `state_name(j)` names state
/// j (asked only for the neutral states).
pub fn closed_loop_matrix_eigen(
    config: Config,
    cl_a: &Mat<f64>,
    state_name: &dyn Fn(usize) -> String,
) -> Result<EigenSummary, AnalysisError> {
    let problem = EigenProblem::new(config, cl_a, state_name);
    let core = crate::linalg::eigenvalues(problem.core.as_ref()).ok();
    problem.summary(core)
}

/// One configuration's closed-loop eigenvalue problem, split at its neutral states
/// ([`neutral_states`]): the core matrix, which a batched backend may solve together with
/// other cases' ([`ModelledCase::core_matrices`]), and the few neutral states, solved here.
pub struct EigenProblem {
    pub config: Config,
    /// The closed-loop matrix without the neutral states.
    pub core: Mat<f64>,
    neutral: Mat<f64>,
    neutral_states: Vec<String>,
}

impl EigenProblem {
    pub fn new(config: Config, cl_a: &Mat<f64>, state_name: &dyn Fn(usize) -> String) -> Self {
        let drop = neutral_states(cl_a);
        let keep: Vec<usize> = (0..cl_a.nrows()).filter(|j| !drop.contains(j)).collect();
        EigenProblem {
            config,
            core: Mat::from_fn(keep.len(), keep.len(), |i, j| cl_a[(keep[i], keep[j])]),
            neutral: Mat::from_fn(drop.len(), drop.len(), |i, j| cl_a[(drop[i], drop[j])]),
            neutral_states: drop.iter().map(|&j| state_name(j)).collect(),
        }
    }

    /// The summary from the eigenvalues of [`core`](Self::core) (`None`: they did not
    /// converge, an error) and those of the neutral states.
    pub fn summary(&self, core: Option<Vec<c64>>) -> Result<EigenSummary, AnalysisError> {
        let failed = || AnalysisError::Eigen(self.config.name());
        let mut s = summarise(self.config, core.ok_or_else(failed)?);
        if self.neutral.nrows() > 0 {
            s.neutral_eigenvalues =
                crate::linalg::eigenvalues(self.neutral.as_ref()).map_err(|_| failed())?;
            s.stable &= s.neutral_eigenvalues.iter().all(|z| z.re <= 0.0);
        }
        s.neutral_states = self.neutral_states.clone();
        Ok(s)
    }
}

/// Limit-cycle check of one RCS loop in one configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct LimitCycleRow {
    pub config: Config,
    pub lp: LoopId,
    pub result: crate::describing::LimitCycleResult,
    /// Jet levels (multiples of one jet) per unit demand at the most-loaded group.
    pub jet_levels_per_demand: f64,
}

/// Margins of one loop in one configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopResult {
    pub config: Config,
    pub lp: LoopId,
    pub margins: LoopMargins,
    /// (ω, L(jω)) on the analysis grid, when [`AnalysisOptions::keep_responses`] is set.
    pub response: Option<(Vec<f64>, Vec<c64>)>,
}

/// Everything computed for one case.
#[derive(Debug, Clone, PartialEq)]
pub struct CaseAnalysis {
    pub eigen: Vec<EigenSummary>,
    pub loops: Vec<LoopResult>,
    pub states: usize,
    /// Describing-function check of each RCS loop in `rcs_only` and `blended` (empty when the
    /// analysis ran without describing-function tables).
    pub limit_cycles: Vec<LimitCycleRow>,
    /// Number of distinct frequencies at which L(jω) was evaluated.
    pub frequency_points: usize,
    /// `None` for the continuous analysis; the sampling period T of a z-domain analysis
    /// ([`crate::zdomain::ZCaseAnalysis::into_case_analysis`]), whose eigenvalues are then z
    /// (with `max_real`, `min_zeta` of the equivalent s = ln z / T) and whose frequencies are
    /// the ω of z = e^{jωT}.
    pub sample_period_s: Option<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum AnalysisError {
    #[error(transparent)]
    Plant(#[from] PlantError),
    #[error("closed-loop eigenvalues of {0} did not converge")]
    Eigen(&'static str),
    #[error("describing-function check: {0}")]
    Describing(#[from] crate::describing::DescribingError),
}

/// Summary of a set of eigenvalues.
pub fn summarise(config: Config, eigenvalues: Vec<c64>) -> EigenSummary {
    let max_real = eigenvalues
        .iter()
        .map(|z| z.re)
        .fold(f64::NEG_INFINITY, f64::max);
    let (mut min_zeta, mut min_wn) = (f64::INFINITY, 0.0);
    for z in &eigenvalues {
        let (wn, zeta) = wn_zeta(*z);
        if wn > 0.0 && zeta < min_zeta {
            min_zeta = zeta;
            min_wn = wn;
        }
    }
    EigenSummary {
        config,
        stable: max_real < 0.0,
        max_real,
        min_zeta,
        min_zeta_wn_rad_s: min_wn,
        eigenvalues,
        neutral_states: Vec::new(),
        neutral_eigenvalues: Vec::new(),
    }
}

/// The pieces an analysis needs, built once per case.
pub struct CaseModel {
    pub plant_pade: Plant,
    pub plant_margin: Plant,
    pub controller: StateSpace,
    /// P_m(jω)·M (measured outputs × 7 demands) and K(jω), each by block forward
    /// substitution over the systems' strongly connected blocks (see `fastresp`).
    /// Built on first use where `series_resp` serves the CPU path (only a batched backend
    /// asks for them then).
    split_resp: OnceCell<(BlockResponse, BlockResponse)>,
    /// What `split_resp` is built from: `plant_margin` from the demands to the measured
    /// outputs.
    measured: MeasuredPart,
    /// `plant_pade` in series with the controller: the configurations' closed-loop matrices.
    pade_series: DemandSeries,
    /// Where no delay separates plant and controller: that series connection's response
    /// (7 demands in, 7 demands out), L = −(its response). One block solve instead of two
    /// responses and their product.
    series_resp: Option<BlockResponse>,
    /// Working memory reused across frequencies (one case is analysed on one thread).
    scratch: RefCell<Scratch>,
}

/// Plant and controller response scratch, P_m(jω)·M, K(jω) and K·P_m(jω)·M.
type Scratch = (
    ResponseScratch,
    ResponseScratch,
    Mat<c64>,
    Mat<c64>,
    Mat<c64>,
);

/// L(jω) of the seven loops, row-major.
pub type LoopMatrix = [[c64; 7]; 7];

impl CaseModel {
    pub fn new(
        v: &Vehicle,
        design: &Design,
        opts: &AnalysisOptions,
    ) -> Result<CaseModel, AnalysisError> {
        let mut po = opts
            .plant
            .clone()
            .unwrap_or_else(|| PlantOptions::from_vehicle(v));
        po.delays = DelayModel::Pade;
        let plant_pade = build_plant(v, &po)?;
        // Without sensor delays the two delay forms give the same plant.
        let exact = opts.margin_delays == DelayModel::Exact && loop_delay_bound_s(v, opts) > 0.0;
        let plant_margin = if exact {
            po.delays = DelayModel::Exact;
            build_plant(v, &po)?
        } else {
            plant_pade.clone()
        };
        let controller = controller_ss(design, opts.flex_filters);
        let measured = measured_part(&plant_margin, &controller);
        let pade_series = if exact {
            let pade = measured_part(&plant_pade, &controller);
            DemandSeries::new(plant_pade.ss.a.as_ref(), &pade, &controller)
        } else {
            DemandSeries::new(plant_pade.ss.a.as_ref(), &measured, &controller)
        };
        let delay_free = measured
            .delays_s
            .iter()
            .chain(&controller.output_delay_s)
            .all(|&t| t == 0.0);
        let series_resp = (delay_free && !exact).then(|| {
            let s = &pade_series;
            let no_delays = vec![0.0; s.c.nrows()];
            BlockResponse::new(
                s.a.as_ref(),
                s.b.as_ref(),
                s.c.as_ref(),
                s.d.as_ref(),
                &no_delays,
            )
        });
        let model = CaseModel {
            plant_pade,
            plant_margin,
            controller,
            split_resp: OnceCell::new(),
            measured,
            pade_series,
            series_resp,
            scratch: RefCell::new((
                ResponseScratch::default(),
                ResponseScratch::default(),
                Mat::zeros(0, 0),
                Mat::zeros(0, 0),
                Mat::zeros(7, 7),
            )),
        };
        if model.series_resp.is_none() {
            model.responses();
        }
        Ok(model)
    }

    /// L(jω) with every loop open (7×7): −K(jω)·P_m(jω)·M.
    pub fn loop_transfer(&self, w: f64) -> Mat<c64> {
        let l = self.loop_matrix(w);
        Mat::from_fn(7, 7, |i, j| l[i][j])
    }

    /// The two responses L(jω) is made of: P_m(jω)·M (measured outputs × 7 demands) and
    /// K(jω) (7 demands × measured outputs); L = −K·P_m·M. Batched evaluators (the GPU
    /// backend) work from these.
    pub fn responses(&self) -> (&BlockResponse, &BlockResponse) {
        let (plant, ctrl) = self.split_resp.get_or_init(|| {
            let (p, c) = (&self.plant_margin.ss, &self.controller);
            let m = &self.measured;
            let plant = BlockResponse::new(
                p.a.as_ref(),
                m.bm.as_ref(),
                m.cm.as_ref(),
                m.dm.as_ref(),
                &m.delays_s,
            );
            let ctrl = BlockResponse::new(
                c.a.as_ref(),
                c.b.as_ref(),
                c.c.as_ref(),
                c.d.as_ref(),
                &c.output_delay_s,
            );
            (plant, ctrl)
        });
        (plant, ctrl)
    }

    /// [`loop_transfer`](Self::loop_transfer) without allocating.
    pub fn loop_matrix(&self, w: f64) -> LoopMatrix {
        match &self.series_resp {
            Some(series) => {
                let mut guard = self.scratch.borrow_mut();
                let mut l = [[c64::new(0.0, 0.0); 7]; 7];
                series.eval_each(w, &mut guard.0, |i, j, z| l[i][j] = -z);
                l
            }
            None => self.loop_matrix_product(w),
        }
    }

    /// L(jω) as −K(jω)·(P_m(jω)·M), from the two responses.
    fn loop_matrix_product(&self, w: f64) -> LoopMatrix {
        let (plant, ctrl) = self.responses();
        let mut guard = self.scratch.borrow_mut();
        let (sp, sk, pm, k, kp) = &mut *guard;
        plant.eval_into(w, pm, sp);
        ctrl.eval_into(w, k, sk);
        // K·P into reused memory (the product `&K * &P` would allocate it).
        faer::linalg::matmul::matmul(
            kp.as_mut(),
            faer::Accum::Replace,
            k.as_ref(),
            pm.as_ref(),
            c64::new(1.0, 0.0),
            faer::get_global_parallelism(),
        );
        negated(kp)
    }
}

/// −G of a 7×7 response.
fn negated(g: &Mat<c64>) -> LoopMatrix {
    let mut l = [[c64::new(0.0, 0.0); 7]; 7];
    for (i, row) in l.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = -g[(i, j)];
        }
    }
    l
}

/// Hashes the bits of a frequency (keys are `f64::to_bits`, already well spread in their
/// high bits; a multiplicative mix moves them into the low bits the table uses).
#[derive(Default)]
pub(crate) struct FreqHasher(u64);

impl Hasher for FreqHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0.rotate_left(8) ^ u64::from(b)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        }
    }
    fn write_u64(&mut self, x: u64) {
        let h = (self.0 ^ x).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        self.0 = h ^ (h >> 29);
    }
}

/// L(jω) by frequency, each computed once (shared by every loop and configuration), with
/// the loop-at-a-time responses already derived from it (the limit-cycle check asks again
/// for those the margins used).
struct LoopCache<'m> {
    model: &'m CaseModel,
    index: HashMap<u64, usize, BuildHasherDefault<FreqHasher>>,
    values: Vec<CachedPoint>,
}

/// One frequency of a [`LoopCache`].
struct CachedPoint {
    l: LoopMatrix,
    /// `(key, value)` of the loop-at-a-time responses derived so far (see `loop_key`); there
    /// are 14 loop/configuration pairs, and any others are recomputed each time.
    derived: [(u16, c64); 14],
    n_derived: u8,
}

impl CachedPoint {
    fn new(l: LoopMatrix) -> Self {
        CachedPoint {
            l,
            derived: [(0, c64::new(0.0, 0.0)); 14],
            n_derived: 0,
        }
    }
}

/// Loop `i` and the set of loops closed around it, as one number.
fn loop_key(i: usize, closed: &[usize]) -> u16 {
    closed.iter().fold(i as u16, |key, &c| key | 1 << (3 + c))
}

impl LoopCache<'_> {
    /// The cached point of ω = `w`, L(jω) computed if it is new.
    fn point(&mut self, w: f64) -> usize {
        match self.index.get(&w.to_bits()) {
            Some(&k) => k,
            None => {
                self.values
                    .push(CachedPoint::new(self.model.loop_matrix(w)));
                self.index.insert(w.to_bits(), self.values.len() - 1);
                self.values.len() - 1
            }
        }
    }

    /// Every loop/configuration pair of `plan` (the 14 of [`CONFIGS`]) at cached point `k`,
    /// recorded for later requests and handed to `put` (pair index, value).
    fn derive_all(&mut self, k: usize, plan: &DerivePlan, mut put: impl FnMut(usize, c64)) {
        let point = &mut self.values[k];
        if point.n_derived != 0 || plan.pairs.len() > point.derived.len() {
            // Some already derived (or an unexpected pair list): one at a time.
            for (p, (_, lp, others)) in plan.pairs.iter().enumerate() {
                put(p, self.loop_at_point(k, lp.index(), others));
            }
            return;
        }
        let mut rounds = [[c64::new(0.0, 0.0); 7]; CONFIGS.len()];
        for (round, set) in rounds.iter_mut().zip(&plan.sets) {
            *round = closed_set_round(&point.l, set);
        }
        for (p, (slot, ((_, lp, others), source))) in point
            .derived
            .iter_mut()
            .zip(plan.pairs.iter().zip(&plan.source))
            .enumerate()
        {
            let i = lp.index();
            let v = match *source {
                Some((set, r)) => rounds[set][r],
                None => schur_loop(&point.l, i, others),
            };
            *slot = (loop_key(i, others), v);
            put(p, v);
        }
        point.n_derived = plan.pairs.len() as u8;
    }

    /// Loop-at-a-time response of loop `i` with the loops `closed` (not containing `i`)
    /// closed, at ω = `w`.
    fn loop_at(&mut self, w: f64, i: usize, closed: &[usize]) -> c64 {
        let k = self.point(w);
        self.loop_at_point(k, i, closed)
    }

    /// [`loop_at`](Self::loop_at) at cached point `k`.
    fn loop_at_point(&mut self, k: usize, i: usize, closed: &[usize]) -> c64 {
        let point = &mut self.values[k];
        let key = loop_key(i, closed);
        let n = usize::from(point.n_derived);
        if let Some(&(_, v)) = point.derived[..n].iter().find(|(k, _)| *k == key) {
            return v;
        }
        let v = schur_loop(&point.l, i, closed);
        if n < point.derived.len() {
            point.derived[n] = (key, v);
            point.n_derived += 1;
        }
        v
    }
}

/// How [`LoopCache::derive_all`] obtains each loop/configuration pair: the loops a
/// configuration closes, each with the others of that configuration closed, from one
/// [`closed_set_round`] of the configuration's set; any other pair by its own Schur complement.
struct DerivePlan {
    pairs: Vec<(Config, LoopId, Vec<usize>)>,
    /// The loop sets factorised once per point: one per configuration at most.
    sets: Vec<Vec<usize>>,
    /// Per pair: (index into `sets`, the loop's position in it), or `None`.
    source: Vec<Option<(usize, usize)>>,
}

impl DerivePlan {
    fn new(pairs: Vec<(Config, LoopId, Vec<usize>)>) -> DerivePlan {
        let mut sets: Vec<Vec<usize>> = Vec::new();
        let source = pairs
            .iter()
            .map(|(cfg, lp, others)| {
                let set: Vec<usize> = cfg.loops().into_iter().map(LoopId::index).collect();
                let mut with_lp = others.clone();
                with_lp.push(lp.index());
                with_lp.sort_unstable();
                with_lp.dedup();
                if with_lp.len() != others.len() + 1 || with_lp != set {
                    return None;
                }
                let s = sets.iter().position(|s| *s == set).unwrap_or_else(|| {
                    sets.push(set.clone());
                    sets.len() - 1
                });
                Some((s, set.iter().position(|&c| c == lp.index())?))
            })
            .collect();
        debug_assert!(sets.len() <= CONFIGS.len());
        DerivePlan {
            pairs,
            sets,
            source,
        }
    }
}

/// Loop-at-a-time response of `lp` with `closed` (not containing `lp`) closed, from L(jω).
pub fn loop_at_a_time(l: &Mat<c64>, lp: LoopId, closed: &[LoopId]) -> c64 {
    let i = lp.index();
    let mut s = [0usize; 7];
    let mut k = 0;
    for c in closed.iter().map(|c| c.index()).filter(|&c| c != i) {
        s[k] = c;
        k += 1;
    }
    let mut m = [[c64::new(0.0, 0.0); 7]; 7];
    for (a, row) in m.iter_mut().enumerate() {
        for (b, v) in row.iter_mut().enumerate() {
            *v = l[(a, b)];
        }
    }
    schur_loop(&m, i, &s[..k])
}

/// [`loop_at_a_time`] of loop `i` with the loops `s` (distinct, not `i`) closed.
pub fn schur_loop(l: &LoopMatrix, i: usize, s: &[usize]) -> c64 {
    // One copy per size, so that every loop below has a compile-time trip count.
    match s.len() {
        0 => l[i][i],
        1 => schur_loop_k::<1>(l, i, s),
        2 => schur_loop_k::<2>(l, i, s),
        3 => schur_loop_k::<3>(l, i, s),
        4 => schur_loop_k::<4>(l, i, s),
        5 => schur_loop_k::<5>(l, i, s),
        6 => schur_loop_k::<6>(l, i, s),
        k => panic!("{k} other loops closed: there are 7 loops"),
    }
}

#[allow(clippy::needless_range_loop)] // parallel arrays indexed alike
#[inline(always)]
fn schur_loop_k<const K: usize>(l: &LoopMatrix, i: usize, s: &[usize]) -> c64 {
    // Solve (I + L_SS) x = L_Si by Gaussian elimination with partial pivoting on the stack:
    // this runs for every loop at every frequency. Pivots are chosen by |Re| + |Im|, as
    // LAPACK's zgetrf does: as stable as the modulus, without a hypot.
    let s: &[usize; K] = s.try_into().expect("K loops");
    let zero = c64::new(0.0, 0.0);
    let mut m = [[zero; 7]; K];
    for a in 0..K {
        let row = &l[s[a]];
        for b in 0..K {
            m[a][b] = row[s[b]];
        }
        m[a][a].re += 1.0;
        m[a][K] = row[i];
    }
    for col in 0..K {
        let piv = pivot_row(&m, col);
        m.swap(col, piv);
        let inv = m[col][col].inv();
        for row in col + 1..K {
            let f = m[row][col] * inv;
            for c in col + 1..=K {
                let v = m[col][c];
                m[row][c] -= f * v;
            }
        }
    }
    let mut x = [zero; K];
    for row in (0..K).rev() {
        let mut acc = m[row][K];
        for c in row + 1..K {
            acc -= m[row][c] * x[c];
        }
        x[row] = acc / m[row][row];
    }
    let mut acc = l[i][i];
    for a in 0..K {
        acc -= l[i][s[a]] * x[a];
    }
    acc
}

/// The row of the largest `|Re| + |Im|` in column `col` from row `col` down (partial
/// pivoting as LAPACK's `zgetrf` chooses: as stable as the modulus, without a hypot).
#[allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)] // rows by index; a negation that takes NaN
#[inline(always)]
fn pivot_row<const R: usize>(rows: &[[c64; 7]; R], col: usize) -> usize {
    let mut piv = col;
    let mut best = cabs1(rows[col][col]);
    for r in col + 1..R {
        let v = cabs1(rows[r][col]);
        // `!(v <= best)` also moves a NaN to the pivot, so it propagates to the result.
        if !(v <= best) {
            piv = r;
            best = v;
        }
    }
    piv
}

/// [`pivot_row`] of rows held as split real and imaginary parts (`W` lanes each).
#[allow(clippy::neg_cmp_op_on_partial_ord)] // a negation that takes NaN
#[inline(always)]
fn split_pivot_row<const K: usize, const W: usize>(
    re: &[[f64; W]; K],
    im: &[[f64; W]; K],
    col: usize,
) -> usize {
    let mut piv = col;
    let mut best = re[col][col].abs() + im[col][col].abs();
    for r in col + 1..K {
        let v = re[r][col].abs() + im[r][col].abs();
        // `!(v <= best)` also moves a NaN to the pivot, so it propagates to the result.
        if !(v <= best) {
            piv = r;
            best = v;
        }
    }
    piv
}

/// The loop-at-a-time responses of all seven loops with the six others closed (the
/// `blended` configuration): [`closed_set_round`] of every loop.
pub fn all_loops_closed_round(l: &LoopMatrix) -> [c64; 7] {
    closed_set_round(l, &[0, 1, 2, 3, 4, 5, 6])
}

/// The loop-at-a-time responses of the loops `set` (distinct) each with the others of `set`
/// closed, as a configuration closes them: entry r is loop `set[r]`'s (entries from
/// `set.len()` on are zero). One inverse W = (I + L_SS)⁻¹ serves them all, instead of one
/// Schur complement each: the Schur complement gives 1/(1 + Lᵢ) = Wᵢᵢ, and L·W = I − W gives
/// Lᵢ = (L·W)ᵢᵢ / Wᵢᵢ without the cancellation of 1/Wᵢᵢ − 1 where Lᵢ is small. The results
/// agree with [`schur_loop`] to rounding (see the tests).
///
/// W comes from Gauss–Jordan inversion in place with partial pivoting (by |Re| + |Im|, as in
/// `schur_loop_k`), each row held as real and imaginary parts padded to a multiple of four:
/// every row operation is then the same four-wide vector operations on whole rows. The three
/// configurations' sets take about 5.0 k instructions per frequency (6.8 k on [I + L_SS | I],
/// whose rows are twice as wide; a scalar LU and its solves took about five times as many
/// for the seven blended loops), with fewer pivot branches to mispredict than their Schur
/// complements.
///
/// # Panics
/// If `set` is empty or longer than 7.
pub fn closed_set_round(l: &LoopMatrix, set: &[usize]) -> [c64; 7] {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above), the only requirement of
            // calling a function compiled with `target_feature(enable = "avx2")`.
            return unsafe { closed_set_round_avx2(l, set) };
        }
    }
    closed_set_round_sized(l, set)
}

/// [`closed_set_round_sized`] compiled for AVX2: the same operations in the same order
/// (no fused multiply-adds), so bitwise the same result.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn closed_set_round_avx2(l: &LoopMatrix, set: &[usize]) -> [c64; 7] {
    closed_set_round_sized(l, set)
}

/// One copy per set size, so that every loop has a compile-time trip count (`W`: the
/// padded width of a row of [I + L_SS | I]).
#[inline(always)]
fn closed_set_round_sized(l: &LoopMatrix, set: &[usize]) -> [c64; 7] {
    fn widen<const K: usize>(r: [c64; K]) -> [c64; 7] {
        let mut out = [c64::new(0.0, 0.0); 7];
        out[..K].copy_from_slice(&r);
        out
    }
    match set.len() {
        1 => widen(closed_set_round_impl::<1, 4>(l, set)),
        2 => widen(closed_set_round_impl::<2, 4>(l, set)),
        3 => widen(closed_set_round_impl::<3, 4>(l, set)),
        4 => widen(closed_set_round_impl::<4, 4>(l, set)),
        5 => widen(closed_set_round_impl::<5, 8>(l, set)),
        6 => widen(closed_set_round_impl::<6, 8>(l, set)),
        7 => widen(closed_set_round_impl::<7, 8>(l, set)),
        k => panic!("a set of {k} loops: there are 1 to 7"),
    }
}

/// Gauss–Jordan inversion in place: at each step the pivot column's own lanes take the
/// inverse's column (the pivot entry set to 1 before the row is scaled, the others' to 0
/// before they are eliminated), so a row is `K` lanes wide instead of the `2K` of [A | I], and
/// the row interchanges are undone on the columns at the end. Each entry of the inverse goes
/// through the same operations as in [A | I], so the result is the same to the bit for finite
/// inputs (see the tests).
#[allow(clippy::needless_range_loop)] // rows and lanes by index
#[inline(always)]
fn closed_set_round_impl<const K: usize, const W: usize>(
    l: &LoopMatrix,
    set: &[usize],
) -> [c64; K] {
    let set: &[usize; K] = set.try_into().expect("K loops");
    let mut re = [[0.0f64; W]; K];
    let mut im = [[0.0f64; W]; K];
    for r in 0..K {
        for c in 0..K {
            let v = l[set[r]][set[c]];
            re[r][c] = v.re;
            im[r][c] = v.im;
        }
        re[r][r] += 1.0;
    }
    let mut pivots = [0usize; K];
    for col in 0..K {
        let piv = split_pivot_row(&re, &im, col);
        pivots[col] = piv;
        re.swap(col, piv);
        im.swap(col, piv);
        let inv = c64::new(re[col][col], im[col][col]).inv();
        // The pivot column's lane is set (to 1 here, to 0 in the other rows) as the row is
        // read, by a select, not by a store to that lane: a vector load right after a narrow
        // store into it cannot take the stored value forwarded and waits for the cache (a
        // quarter of this function's time went there).
        // `keep` masks every lane but the pivot column's (bitwise, so it vectorises).
        let keep: [u64; W] = std::array::from_fn(|e| if e == col { 0 } else { u64::MAX });
        let one = 1.0f64.to_bits();
        let (pr, pi) = (re[col], im[col]);
        let (mut sr, mut si) = ([0.0; W], [0.0; W]);
        for e in 0..W {
            let xr = f64::from_bits((pr[e].to_bits() & keep[e]) | (one & !keep[e]));
            let xi = f64::from_bits(pi[e].to_bits() & keep[e]);
            sr[e] = inv.re * xr - inv.im * xi;
            si[e] = inv.re * xi + inv.im * xr;
        }
        re[col] = sr;
        im[col] = si;
        for r in (0..K).filter(|&r| r != col) {
            let (fr, fi) = (re[r][col], im[r][col]);
            for e in 0..W {
                let xr = f64::from_bits(re[r][e].to_bits() & keep[e]);
                let xi = f64::from_bits(im[r][e].to_bits() & keep[e]);
                re[r][e] = xr - (fr * sr[e] - fi * si[e]);
                im[r][e] = xi - (fr * si[e] + fi * sr[e]);
            }
        }
    }
    // Row interchange `col ↔ pivots[col]` of A is a column interchange of A⁻¹, last first.
    for col in (0..K).rev() {
        let p = pivots[col];
        if p != col {
            for r in 0..K {
                re[r].swap(col, p);
                im[r].swap(col, p);
            }
        }
    }
    // W = (I + L_SS)⁻¹: W[m][i] is at (re, im)[m][i].
    let mut out = [c64::new(0.0, 0.0); K];
    for i in 0..K {
        let mut num = c64::new(0.0, 0.0);
        for m in 0..K {
            num += l[set[i]][set[m]] * c64::new(re[m][i], im[m][i]);
        }
        out[i] = num / c64::new(re[i][i], im[i][i]);
    }
    out
}

/// Lightly damped poles closer than a tenth of their half-power bandwidth (ζω) share one
/// cluster of grid points: the same flex mode appears, barely moved, in the open loop and in
/// every configuration's closed loop.
pub(crate) fn merge_resonances(mut poles: Vec<c64>) -> Vec<c64> {
    poles.retain(|p| p.im > 0.0 && p.re.is_finite() && p.im.is_finite());
    poles.sort_by(|a, b| a.norm().total_cmp(&b.norm()));
    let mut out: Vec<c64> = Vec::with_capacity(poles.len());
    for p in poles {
        let (wn, zeta) = wn_zeta(p);
        if let Some(q) = out.last() {
            let (wq, zq) = wn_zeta(*q);
            let tol = 0.1 * zeta.abs().min(zq.abs()).max(1e-4) * wn;
            if (wn - wq).abs() < tol && (zeta - zq).abs() < 0.2 * zeta.abs().max(zq.abs()) {
                continue;
            }
        }
        out.push(p);
    }
    out
}

/// The full analysis of one case, without the describing-function check.
pub fn analyze_case(
    v: &Vehicle,
    design: &Design,
    opts: &AnalysisOptions,
) -> Result<CaseAnalysis, AnalysisError> {
    analyze_case_with_df(v, design, opts, None)
}

/// The full analysis of one case; with `df`, also the limit-cycle check of the RCS loops.
pub fn analyze_case_with_df(
    v: &Vehicle,
    design: &Design,
    opts: &AnalysisOptions,
    df: Option<&RcsDescribing>,
) -> Result<CaseAnalysis, AnalysisError> {
    prepare_case(v, design, opts)?.finish(None, df)
}

/// A case after the stages that precede its frequency responses: the model, the closed-loop
/// eigenvalues of every configuration and the frequency grid they place. A batched backend
/// evaluates L(jω) on [`grid`](Self::grid) for many prepared cases at once, and
/// [`finish`](Self::finish) completes each from those values.
pub struct PreparedCase {
    pub model: CaseModel,
    pub grid: Vec<f64>,
    eigen: Vec<EigenSummary>,
    mopts: MarginOptions,
    keep_responses: bool,
}

/// Every loop of every configuration (the 14 pairs the margins cover), in [`CONFIGS`] and
/// loop order, with the other loops of the configuration (closed around it).
pub(crate) fn loop_pairs() -> Vec<(Config, LoopId, Vec<usize>)> {
    CONFIGS
        .iter()
        .flat_map(|&cfg| {
            cfg.loops()
                .into_iter()
                .map(move |lp| (cfg, lp, cfg.others(lp)))
        })
        .collect()
}

/// The loop/configuration pairs the limit-cycle check searches, in its order: every RCS
/// loop of `rcs_only`, then of `blended`, with the other loops of the configuration (closed
/// around it). A batched loci scan lists its jobs in this order.
pub fn rcs_check_pairs() -> Vec<(Config, LoopId, Vec<usize>)> {
    [Config::RcsOnly, Config::Blended]
        .into_iter()
        .flat_map(|cfg| {
            cfg.loops()
                .into_iter()
                .filter(|l| l.is_rcs())
                .map(move |lp| (cfg, lp, cfg.others(lp)))
        })
        .collect()
}

/// The limit-cycle check of every RCS loop of `rcs_only` and `blended` (the continuous and
/// the sampled analyses alike): `loop_at(ω, i, closed)` is loop i's loop-at-a-time response
/// with the loops `closed` closed, already known on `grid` (the margins evaluated it there).
/// Each loop is searched on a spline of its L through the grid and the scan frequencies and
/// polished on the exact L ([`crate::limitcycle::check_loop_polished`]). `scan_flags`, when
/// given, holds each pair's scan block flags ([`rcs_check_pairs`] order; empty for none).
pub(crate) fn rcs_limit_cycles(
    df: &RcsDescribing,
    grid: &[f64],
    loop_at: &mut dyn FnMut(f64, usize, &[usize]) -> c64,
    scan_flags: Option<&[Vec<u8>]>,
) -> Result<Vec<LimitCycleRow>, crate::describing::DescribingError> {
    let knots = crate::limitcycle::spline_knots(df, grid)?;
    let mut rows = Vec::with_capacity(8);
    for (k, (cfg, lp, others)) in rcs_check_pairs().into_iter().enumerate() {
        let mut f = |w: f64| loop_at(w, lp.index(), &others);
        let axis = lp.index();
        let scan = crate::limitcycle::scan_values(df, axis);
        let flags = scan_flags
            .and_then(|f| f.get(k))
            .filter(|f| !f.is_empty())
            .map(Vec::as_slice);
        // An axis without a table (the jets never fire on it) needs no L at all.
        let spline = match (&df.tables[axis], scan) {
            (Some(_), Some(_)) => {
                crate::limitcycle::LogSpline::new(knots.iter().map(|&w| (w, f(w))).collect())
            }
            _ => None,
        };
        let result = match spline {
            Some(spline) => {
                crate::limitcycle::check_loop_polished(df, axis, scan, &mut f, &spline, flags)?
            }
            None => crate::limitcycle::check_loop_with_scan(df, axis, scan, &mut f)?,
        };
        rows.push(LimitCycleRow {
            config: cfg,
            lp,
            result,
            jet_levels_per_demand: df.jet_levels_per_demand[axis],
        });
    }
    Ok(rows)
}

/// A bound on the delay around any loop of the continuous analysis: the longest sensor
/// delay where the plant has sensor dynamics (exact or as Padé states), none otherwise.
pub(crate) fn loop_delay_bound_s(v: &Vehicle, opts: &AnalysisOptions) -> f64 {
    let sensors = opts.plant.as_ref().map_or(v.options.sensors, |p| p.sensors);
    if sensors {
        v.sensors.max_delay_s()
    } else {
        0.0
    }
}

/// The stages of [`analyze_case_with_df`] before any frequency response.
pub fn prepare_case(
    v: &Vehicle,
    design: &Design,
    opts: &AnalysisOptions,
) -> Result<PreparedCase, AnalysisError> {
    let modelled = model_case(v, design, opts)?;
    let core = modelled
        .core_matrices()
        .map(|a| crate::linalg::eigenvalues(a).ok())
        .collect();
    modelled.with_eigenvalues(core)
}

/// A case's model and its closed-loop eigenvalue problems: [`prepare_case`] up to the
/// eigenvalues, for a backend that solves the problems of many cases in one batch. Then
/// [`with_eigenvalues`](Self::with_eigenvalues) places the frequency grid.
pub struct ModelledCase {
    model: CaseModel,
    problems: Vec<EigenProblem>,
    /// Lightly damped poles the grid clusters at besides the closed-loop ones.
    other_resonances: Vec<c64>,
    w_range_rad_s: (f64, f64),
    per_decade: usize,
    delay_bound_s: f64,
    mopts: MarginOptions,
    keep_responses: bool,
}

/// [`prepare_case`]'s model and eigenvalue problems, one per configuration in [`CONFIGS`]
/// order.
pub fn model_case(
    v: &Vehicle,
    design: &Design,
    opts: &AnalysisOptions,
) -> Result<ModelledCase, AnalysisError> {
    let model = CaseModel::new(v, design, opts)?;
    let problems = CONFIGS
        .iter()
        .map(|&cfg| {
            let (plant, ctrl) = (&model.plant_pade, &model.controller);
            let a = model.pade_series.closed_state_matrix(&cfg.loops());
            let n = plant.ss.nx();
            let name = |j: usize| {
                if j < n {
                    plant.ss.states[j].clone()
                } else {
                    ctrl.states[j - n].clone()
                }
            };
            EigenProblem::new(cfg, &a, &name)
        })
        .collect();
    // Grid points cluster at every lightly damped pole: the closed-loop ones of every
    // configuration (once known), the open-loop flex modes (where the plant has them) and
    // the controller's filter poles.
    let flex = opts.plant.as_ref().map_or(v.options.flex, |p| p.flex);
    let mut other_resonances = Vec::new();
    for m in v.flex.modes.iter().filter(|_| flex) {
        let w = m.frequency_rad_s * v.flex.frequency_scale;
        other_resonances.push(c64::new(
            -m.damping * w,
            w * (1.0 - m.damping * m.damping).sqrt(),
        ));
    }
    if let Ok(p) = model.controller.poles() {
        other_resonances.extend(p);
    }
    // The notch zeros: where a loop's gain dips and its phase turns by up to 180° within a
    // few per cent of ω_n (a phase crossover at ~90 dB of gain margin was seen there).
    if opts.flex_filters {
        other_resonances.extend(design.filter.notch_zeros());
    }
    let flex_lo = v
        .flex
        .modes
        .first()
        .map(|m| 0.8 * m.frequency_rad_s * v.flex.frequency_scale);
    let mopts = MarginOptions {
        flex_band_rad_s: flex_lo.filter(|_| flex).map(|lo| (lo, opts.w_max_rad_s)),
        ..MarginOptions::default()
    };
    Ok(ModelledCase {
        model,
        problems,
        other_resonances,
        w_range_rad_s: (opts.w_min_rad_s, opts.w_max_rad_s),
        per_decade: opts.per_decade,
        delay_bound_s: loop_delay_bound_s(v, opts),
        mopts,
        keep_responses: opts.keep_responses,
    })
}

impl ModelledCase {
    /// The core matrix of each configuration's eigenvalue problem, in [`CONFIGS`] order.
    pub fn core_matrices(&self) -> impl Iterator<Item = faer::MatRef<'_, f64>> {
        self.problems.iter().map(|p| p.core.as_ref())
    }

    /// The prepared case, given the eigenvalues of each [`core_matrices`](Self::core_matrices)
    /// entry in order (`None` where they did not converge: the case fails).
    pub fn with_eigenvalues(
        self,
        core: Vec<Option<Vec<c64>>>,
    ) -> Result<PreparedCase, AnalysisError> {
        assert_eq!(
            core.len(),
            self.problems.len(),
            "one eigenvalue set per problem"
        );
        let eigen = self
            .problems
            .iter()
            .zip(core)
            .map(|(p, ev)| p.summary(ev))
            .collect::<Result<Vec<_>, _>>()?;
        let mut resonances: Vec<c64> = eigen
            .iter()
            .flat_map(|e| e.eigenvalues.iter().copied())
            .collect();
        resonances.extend_from_slice(&self.other_resonances);
        let (w_min, w_max) = self.w_range_rad_s;
        let mut grid = analysis_grid(
            w_min,
            w_max,
            self.per_decade,
            self.delay_bound_s,
            &merge_resonances(resonances),
        );
        if let Some(band) = self.mopts.flex_band_rad_s {
            densify_band(&mut grid, band, FLEX_BAND_PER_DECADE.max(self.per_decade));
        }
        Ok(PreparedCase {
            model: self.model,
            grid,
            eigen,
            mopts: self.mopts,
            keep_responses: self.keep_responses,
        })
    }
}

impl PreparedCase {
    /// Where a batched backend evaluates L(jω) for [`finish`](Self::finish): the analysis
    /// [`grid`](Self::grid), then, with the limit-cycle check, the frequencies of its scan
    /// ([`crate::limitcycle::scan_frequencies`]), where every RCS loop needs the exact L.
    pub fn response_frequencies(&self, df: Option<&RcsDescribing>) -> Vec<f64> {
        let mut w = self.grid.clone();
        if let Some(df) = df {
            // Tables that cannot be scanned fail the check itself, in `finish`.
            w.extend(crate::limitcycle::scan_frequencies(df).unwrap_or_default());
        }
        w
    }

    /// Margins (and, with `df`, the limit-cycle check) of a prepared case. `values`, when
    /// given, holds L(jω) at every frequency of [`response_frequencies`](Self::response_frequencies)
    /// (of the same `df`), in order, from a batched backend; any other frequency the searches
    /// need is evaluated here. Without it, everything is evaluated here. Values equal to
    /// [`CaseModel::loop_matrix`]'s give the same results either way (the GPU's differ from
    /// them at rounding level, and so do its results).
    pub fn finish(
        self,
        values: Option<Vec<LoopMatrix>>,
        df: Option<&RcsDescribing>,
    ) -> Result<CaseAnalysis, AnalysisError> {
        self.finish_with_scan_flags(values, df, None)
    }

    /// [`finish`](Self::finish) with the limit-cycle scan's block flags of every RCS loop
    /// from a batched loci scan ([`rcs_check_pairs`] order, each as
    /// [`ScanDf::exact_flags`](crate::describing::ScanDf::exact_flags) of the loop's L at
    /// the scan columns): the same result.
    pub fn finish_with_scan_flags(
        self,
        values: Option<Vec<LoopMatrix>>,
        df: Option<&RcsDescribing>,
        scan_flags: Option<Vec<Vec<u8>>>,
    ) -> Result<CaseAnalysis, AnalysisError> {
        let frequencies = values.as_ref().map(|_| self.response_frequencies(df));
        let PreparedCase {
            model,
            grid,
            eigen,
            mopts,
            keep_responses,
        } = self;
        let mut cache = LoopCache {
            model: &model,
            index: HashMap::with_capacity_and_hasher(grid.len() * 2, Default::default()),
            values: Vec::with_capacity(grid.len() * 2),
        };
        if let (Some(values), Some(frequencies)) = (values, frequencies) {
            assert_eq!(
                values.len(),
                frequencies.len(),
                "one L(jω) per response frequency"
            );
            for (&w, l) in frequencies.iter().zip(values) {
                if let std::collections::hash_map::Entry::Vacant(e) = cache.index.entry(w.to_bits())
                {
                    e.insert(cache.values.len());
                    cache.values.push(CachedPoint::new(l));
                }
            }
        }
        let limit_cycles = df.map(|df| (df, scan_flags.as_deref()));
        finish_case(
            &model,
            &grid,
            eigen,
            &mopts,
            keep_responses,
            cache,
            limit_cycles,
        )
    }
}

fn finish_case(
    model: &CaseModel,
    grid: &[f64],
    eigen: Vec<EigenSummary>,
    mopts: &MarginOptions,
    keep_responses: bool,
    mut cache: LoopCache<'_>,
    limit_cycles: Option<(&RcsDescribing, Option<&[Vec<u8>]>)>,
) -> Result<CaseAnalysis, AnalysisError> {
    let plan = DerivePlan::new(loop_pairs());
    let pairs = &plan.pairs;
    let mut loops = Vec::with_capacity(pairs.len());
    let mut grid_owned = Vec::new();
    let scan_ready = grid.first().is_some_and(|&w| w.is_finite() && w > 0.0)
        && grid.windows(2).all(|p| p[0] < p[1] && p[1].is_finite());
    if scan_ready {
        // Every loop of every configuration on the grid in one pass: L(jω) once per point,
        // each configuration's loops from one factorisation; each loop's scan then reads its
        // row (no lookup per loop and point).
        let width = pairs.len();
        let (refined, by_point) = refine_grid(grid, width, &mut |w, out| {
            let point = cache.point(w);
            cache.derive_all(point, &plan, |p, v| out[p] = v);
        });
        grid_owned = refined;
        let grid: &[f64] = &grid_owned;
        let n = grid.len();
        let ln_w: Vec<f64> = grid.iter().map(|w| w.ln()).collect();
        let mut values = vec![c64::new(0.0, 0.0); width * n];
        for (k, point) in by_point.chunks_exact(width).enumerate() {
            for (p, &v) in point.iter().enumerate() {
                values[p * n + k] = v;
            }
        }
        for (p, (cfg, lp, others)) in pairs.iter().enumerate() {
            let row = &values[p * n..(p + 1) * n];
            let mut f = |w: f64| cache.loop_at(w, lp.index(), others);
            let on_grid = GridResponse {
                w: grid,
                ln_w: &ln_w,
                l: row,
            };
            loops.push(LoopResult {
                config: *cfg,
                lp: *lp,
                margins: loop_margins_on_grid(on_grid, &mut f, mopts),
                response: keep_responses.then(|| (grid.to_vec(), row.to_vec())),
            });
        }
    } else {
        for (cfg, lp, others) in pairs {
            let mut f = |w: f64| cache.loop_at(w, lp.index(), others);
            let margins = loop_margins(&mut f, grid, mopts);
            let response =
                keep_responses.then(|| (grid.to_vec(), grid.iter().map(|&w| f(w)).collect()));
            loops.push(LoopResult {
                config: *cfg,
                lp: *lp,
                margins,
                response,
            });
        }
    }
    let grid: &[f64] = if scan_ready { &grid_owned } else { grid };
    let limit_cycles = match limit_cycles {
        Some((df, scan_flags)) => rcs_limit_cycles(
            df,
            grid,
            &mut |w, lp, others| cache.loop_at(w, lp, others),
            scan_flags,
        )?,
        None => Vec::new(),
    };
    let frequency_points = cache.values.len();
    Ok(CaseAnalysis {
        eigen,
        loops,
        states: model.plant_pade.ss.nx() + model.controller.nx(),
        frequency_points,
        limit_cycles,
        sample_period_s: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::linalg::solvers::Solve;

    /// A fixed pseudo-random L(jω) (an LCG: the test needs no generator crate).
    fn matrix(seed: u64) -> LoopMatrix {
        let mut x = seed;
        let mut next = || {
            x = x
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (x >> 11) as f64 / (1u64 << 53) as f64 * 4.0 - 2.0
        };
        let mut l = [[c64::new(0.0, 0.0); 7]; 7];
        for row in &mut l {
            for v in row.iter_mut() {
                *v = c64::new(next(), next());
            }
        }
        l
    }

    /// `L_ii − L_iS (I + L_SS)⁻¹ L_Si` by faer's LU, independently of the stack solve.
    fn reference(l: &LoopMatrix, i: usize, s: &[usize]) -> c64 {
        let k = s.len();
        let a = Mat::from_fn(k, k, |r, c| {
            l[s[r]][s[c]]
                + if r == c {
                    c64::new(1.0, 0.0)
                } else {
                    c64::new(0.0, 0.0)
                }
        });
        let rhs = Mat::from_fn(k, 1, |r, _| l[s[r]][i]);
        let x = a.partial_piv_lu().solve(&rhs);
        (0..k).fold(l[i][i], |acc, r| acc - l[i][s[r]] * x[(r, 0)])
    }

    #[test]
    fn schur_loop_equals_an_lu_solve() {
        let sets: [&[usize]; 4] = [&[1], &[0, 2], &[1, 2, 3], &[0, 1, 3, 4, 5, 6]];
        for seed in 0..200 {
            let mut l = matrix(seed);
            if seed % 2 == 1 {
                // A zero leading pivot of I + L_SS: only a row exchange gets past it.
                l[0][0] = c64::new(-1.0, 0.0);
            }
            for s in sets {
                for i in (0..7).filter(|i| !s.contains(i)) {
                    let (got, want) = (schur_loop(&l, i, s), reference(&l, i, s));
                    let rel = (got - want).norm() / want.norm();
                    assert!(
                        rel < 1e-11,
                        "seed {seed}, loop {i}, closed {s:?}: {got} vs {want}"
                    );
                }
            }
        }
        let l = matrix(7);
        assert_eq!(schur_loop(&l, 3, &[]), l[3][3]);
        let mut bad = l;
        bad[1][2] = c64::new(f64::NAN, 0.0);
        assert!(schur_loop(&bad, 0, &[1, 2]).re.is_nan());
    }

    #[test]
    fn closed_loop_matrices_from_the_demand_series_equal_the_interconnection() {
        // The eigenvalues come from A + B_S (I − D_SS)⁻¹ C_S of the series connection; the
        // exported closed loops (`closed_loop`) from the interconnection's products. Same
        // matrix, to rounding, in every configuration of both models.
        let (_, v) = crate::vehicle::builtin("shuttle-entry").unwrap();
        let d = crate::control::design(&v).unwrap();
        for opts in [AnalysisOptions::rigid(&v), AnalysisOptions::default()] {
            let model = CaseModel::new(&v, &d, &opts).unwrap();
            for cfg in CONFIGS {
                let loops = cfg.loops();
                let got = model.pade_series.closed_state_matrix(&loops);
                let want =
                    crate::control::closed_loop(&model.plant_pade, &model.controller, &loops).a;
                let (mut worst, mut scale) = (0.0f64, 0.0f64);
                for j in 0..want.ncols() {
                    for i in 0..want.nrows() {
                        worst = worst.max((got[(i, j)] - want[(i, j)]).abs());
                        scale = scale.max(want[(i, j)].abs());
                    }
                }
                assert!(
                    worst <= 1e-13 * scale,
                    "{}: {worst:e} of {scale:e}",
                    cfg.name()
                );
            }
        }
    }

    #[test]
    fn series_connection_gives_the_product_of_the_two_responses() {
        // The rigid model has no delays between plant and controller: L comes from their
        // series connection. It must equal −K·P·M from the two responses, which the GPU
        // backend evaluates, across the analysis range.
        let (_, v) = crate::vehicle::builtin("shuttle-entry").unwrap();
        let d = crate::control::design(&v).unwrap();
        let opts = AnalysisOptions::rigid(&v);
        let model = CaseModel::new(&v, &d, &opts).unwrap();
        assert!(model.series_resp.is_some());
        let mut worst = 0.0f64;
        for k in 0..=110 {
            let w = 10f64.powf(-3.0 + 5.5 * k as f64 / 110.0);
            let (a, b) = (model.loop_matrix(w), model.loop_matrix_product(w));
            let scale = b.iter().flatten().map(|z| z.norm()).fold(0.0, f64::max);
            for (x, y) in a.iter().flatten().zip(b.iter().flatten()) {
                worst = worst.max((x - y).norm() / scale);
            }
        }
        assert!(worst < 1e-13, "{worst:e}");
        // With delays (the flex model's sensors), the product is used.
        let full = CaseModel::new(&v, &d, &AnalysisOptions::default()).unwrap();
        assert!(full.series_resp.is_none());
    }

    #[test]
    fn response_frequencies_cover_the_limit_cycle_scan_and_change_nothing() {
        // A batched backend evaluates L at `response_frequencies`: the analysis grid and the
        // DF scan's columns. Every column is a frequency where the check needs the exact L,
        // and values supplied there give the same analysis as evaluating everything here.
        let (_, v) = crate::vehicle::builtin("shuttle-entry").unwrap();
        let d = crate::control::design(&v).unwrap();
        let opts = AnalysisOptions::rigid(&v);
        let mix = crate::plant::mixing(&v).unwrap();
        let df = crate::limitcycle::rcs_describing(&mix, &v.rcs, &Default::default()).unwrap();
        let p = prepare_case(&v, &d, &opts).unwrap();
        let scan = crate::limitcycle::scan_frequencies(&df).unwrap();
        let w = p.response_frequencies(Some(&df));
        assert_eq!(w.len(), p.grid.len() + scan.len());
        assert_eq!(&w[p.grid.len()..], &scan[..]);

        let mut asked: Vec<u64> = Vec::new();
        let mut loop_at = |w: f64, i: usize, closed: &[usize]| {
            asked.push(w.to_bits());
            schur_loop(&p.model.loop_matrix(w), i, closed)
        };
        rcs_limit_cycles(&df, &p.grid, &mut loop_at, None).unwrap();
        assert!(scan.iter().all(|w| asked.contains(&w.to_bits())));

        let values: Vec<LoopMatrix> = w.iter().map(|&w| p.model.loop_matrix(w)).collect();
        let supplied = p.finish(Some(values), Some(&df)).unwrap();
        let here = prepare_case(&v, &d, &opts)
            .unwrap()
            .finish(None, Some(&df))
            .unwrap();
        assert!(!supplied.limit_cycles.is_empty());
        assert_eq!(supplied, here);
    }

    /// The Gauss–Jordan elimination on [I + L_SS | I] that `closed_set_round` replaced.
    #[allow(clippy::needless_range_loop)] // rows and lanes by index
    fn augmented_round<const K: usize, const W: usize>(l: &LoopMatrix, set: &[usize]) -> [c64; K] {
        let set: &[usize; K] = set.try_into().expect("K loops");
        let mut re = [[0.0f64; W]; K];
        let mut im = [[0.0f64; W]; K];
        for r in 0..K {
            for c in 0..K {
                let v = l[set[r]][set[c]];
                re[r][c] = v.re;
                im[r][c] = v.im;
            }
            re[r][r] += 1.0;
            re[r][K + r] = 1.0;
        }
        for col in 0..K {
            let piv = split_pivot_row(&re, &im, col);
            re.swap(col, piv);
            im.swap(col, piv);
            let inv = c64::new(re[col][col], im[col][col]).inv();
            let (pr, pi) = (re[col], im[col]);
            let (mut sr, mut si) = ([0.0; W], [0.0; W]);
            for e in 0..W {
                sr[e] = inv.re * pr[e] - inv.im * pi[e];
                si[e] = inv.re * pi[e] + inv.im * pr[e];
            }
            re[col] = sr;
            im[col] = si;
            for r in (0..K).filter(|&r| r != col) {
                let (fr, fi) = (re[r][col], im[r][col]);
                for e in 0..W {
                    re[r][e] -= fr * sr[e] - fi * si[e];
                    im[r][e] -= fr * si[e] + fi * sr[e];
                }
            }
        }
        // W[m][i] is at (re, im)[m][K + i].
        let mut out = [c64::new(0.0, 0.0); K];
        for i in 0..K {
            let mut num = c64::new(0.0, 0.0);
            for m in 0..K {
                num += l[set[i]][set[m]] * c64::new(re[m][K + i], im[m][K + i]);
            }
            out[i] = num / c64::new(re[i][K + i], im[i][K + i]);
        }
        out
    }

    /// The loops of a set from one inverse equal their Schur complements by faer's LU (and,
    /// to the bit, the elimination on [A | I]), on random L (with zero leading pivots, so that
    /// rows must be exchanged) and on L with small loops (|L| ~ 1e-6, where 1/Wᵢᵢ − 1 would
    /// lose six digits).
    #[test]
    fn the_loops_of_a_set_from_one_inverse_equal_their_schur_complements() {
        // The configurations' sets (aero, RCS, all), and others: a scattered set, one loop.
        let sets: [&[usize]; 5] = [
            &[0, 1, 2],
            &[3, 4, 5, 6],
            &[0, 1, 2, 3, 4, 5, 6],
            &[1, 4, 6],
            &[2],
        ];
        let mut worst = 0.0f64;
        for seed in 0..300 {
            let mut l = matrix(seed);
            match seed % 3 {
                1 => {
                    // Zero leading pivots: only row exchanges get past them.
                    l[0][0] = c64::new(-1.0, 0.0);
                    l[3][3] = c64::new(-1.0, 0.0);
                }
                2 => {
                    for row in &mut l {
                        for v in row.iter_mut() {
                            *v *= 1e-6;
                        }
                    }
                }
                _ => {}
            }
            for set in sets {
                let got = closed_set_round(&l, set);
                assert!(got[set.len()..].iter().all(|z| *z == c64::new(0.0, 0.0)));
                for (r, &i) in set.iter().enumerate() {
                    let others: Vec<usize> = set.iter().copied().filter(|&c| c != i).collect();
                    let want = reference(&l, i, &others);
                    let rel = (got[r] - want).norm() / want.norm();
                    worst = worst.max(rel);
                    assert!(
                        rel < 1e-10,
                        "seed {seed}, set {set:?}, loop {i}: {} vs {want}",
                        got[r]
                    );
                }
            }
            assert_eq!(all_loops_closed_round(&l), closed_set_round(&l, sets[2]));
            // In place, the same operations on every entry as Gauss–Jordan on [A | I].
            let bits = |z: &[c64]| {
                z.iter()
                    .map(|z| (z.re.to_bits(), z.im.to_bits()))
                    .collect::<Vec<_>>()
            };
            let augmented = |set: &[usize]| match set.len() {
                1 => bits(&augmented_round::<1, 4>(&l, set)),
                3 => bits(&augmented_round::<3, 8>(&l, set)),
                4 => bits(&augmented_round::<4, 8>(&l, set)),
                7 => bits(&augmented_round::<7, 16>(&l, set)),
                k => unreachable!("{k}"),
            };
            for set in sets {
                assert_eq!(
                    bits(&closed_set_round(&l, set)[..set.len()]),
                    augmented(set),
                    "seed {seed}, set {set:?}"
                );
            }
        }
        // Random I + L are mildly ill-conditioned at worst; rounding stays far inside.
        assert!(worst > 0.0 && worst < 1e-10, "{worst:e}");
        let mut bad = matrix(3);
        bad[1][2] = c64::new(f64::NAN, 0.0);
        assert!(all_loops_closed_round(&bad).iter().all(|z| z.re.is_nan()));
        assert!(closed_set_round(&bad, &[1, 2, 5])
            .iter()
            .take(3)
            .all(|z| z.re.is_nan()));
    }
}
