//! RCS jet selection (the source's `Pos_Thrust3`) and the single-axis
//! equivalent nonlinearity of the jets seen from one control axis.
//!
//! # The source logic
//!
//! The four FCS demands `in = (roll, pitch, yaw acceleration, Nz)` are mixed
//! into eleven group throttles `thro = KJmix·in`. A group fires only if its
//! throttle is positive *and* the rotational demand is significant,
//! `‖in(1:3)‖ > 0.008`; it is then driven at twice its throttle,
//! `out = 2·thro`, which the level logic spreads over the group's jets —
//! three for the rear groups 1–6, two for the front groups 7–11 — each jet
//! command lying in `[0, 1]` and feeding its own pulse-width modulator. A jet
//! produces `command × 800 lbf` in the linear model, so a group's throttle
//! `q = Σ jets / n` is 1 when all its jets are on.
//!
//! Indices in this module are 0-based: groups `0..6` are the rear groups 1–6
//! and `6..11` the front groups 7–11; axes are 0 roll, 1 pitch, 2 yaw, 3 Nz.

use super::nonlinearity::StaticNonlinearity;
use super::pwm::PulseWidthModulator;
use super::sampled::{Pulse, SampledElement};
use super::{invalid, DescribingError};
use faer::MatRef;

/// Number of RCS thruster groups.
pub const GROUP_COUNT: usize = 11;
/// Number of FCS demand channels (roll, pitch, yaw, Nz).
pub const AXIS_COUNT: usize = 4;
/// Groups `0..REAR_GROUP_COUNT` are rear groups with three jets.
pub const REAR_GROUP_COUNT: usize = 6;
/// Jets in the largest group.
pub const MAX_JETS_PER_GROUP: usize = 3;
/// Thrust of one jet at command 1, lbf.
pub const JET_THRUST_LBF: f64 = 800.0;
/// Rotational-demand norm above which the source lets any jet fire.
pub const DEFAULT_ACTIVATION_THRESHOLD: f64 = 0.008;

/// Jets in group `group` (0-based): 3 for the rear groups, 2 for the front
/// groups, 0 for an index outside `0..GROUP_COUNT`.
pub fn jets_in_group(group: usize) -> usize {
    if group < REAR_GROUP_COUNT {
        3
    } else if group < GROUP_COUNT {
        2
    } else {
        0
    }
}

/// Level logic: spreads a group's doubled throttle `out` over `jets` jets
/// (at most [`MAX_JETS_PER_GROUP`]). Jet `k` takes the slice
/// `[k/n, (k+1)/n]` of `out`, scaled by `n` to a command in `[0, 1]`:
/// `cmd_k = n·clamp(out − k/n, 0, 1/n)`.
///
/// For `n = 3` this is exactly the source's rear-group code. For `n = 2` it
/// is the intent of the front-group code: the source sets the second jet to
/// `1` (command 2 after the ×2 scaling) when `out > 1`; here it saturates at
/// command 1. The sum of the commands divided by `n` is `min(out, 1)`.
pub fn split_group_demand(out: f64, jets: usize) -> [f64; MAX_JETS_PER_GROUP] {
    let mut commands = [0.0; MAX_JETS_PER_GROUP];
    let n = jets.min(MAX_JETS_PER_GROUP);
    // NaN fires nothing.
    if n == 0 || out.is_nan() || out <= 0.0 {
        return commands;
    }
    let slice = 1.0 / n as f64;
    for (k, cmd) in commands.iter_mut().enumerate().take(n) {
        *cmd = n as f64 * (out - k as f64 * slice).clamp(0.0, slice);
    }
    commands
}

/// The source's jet selection with the front-group fix.
#[derive(Debug, Clone, PartialEq)]
pub struct JetSelection {
    kjmix: [[f64; AXIS_COUNT]; GROUP_COUNT],
    activation_threshold: f64,
}

fn check_threshold(t: f64) -> Result<(), DescribingError> {
    if t.is_finite() && t >= 0.0 {
        Ok(())
    } else {
        Err(invalid(
            "activation_threshold",
            format!("must be non-negative and finite, got {t}"),
        ))
    }
}

fn kjmix_from_mat(
    kjmix: MatRef<'_, f64>,
) -> Result<[[f64; AXIS_COUNT]; GROUP_COUNT], DescribingError> {
    if kjmix.nrows() != GROUP_COUNT || kjmix.ncols() != AXIS_COUNT {
        return Err(DescribingError::DimensionMismatch {
            what: "KJmix",
            expected: format!("{GROUP_COUNT}×{AXIS_COUNT}"),
            got: format!("{}×{}", kjmix.nrows(), kjmix.ncols()),
        });
    }
    let mut m = [[0.0; AXIS_COUNT]; GROUP_COUNT];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = kjmix[(i, j)];
        }
    }
    Ok(m)
}

fn bj_from_mat(bj: MatRef<'_, f64>) -> Result<[[f64; GROUP_COUNT]; AXIS_COUNT], DescribingError> {
    if bj.nrows() != AXIS_COUNT || bj.ncols() != GROUP_COUNT {
        return Err(DescribingError::DimensionMismatch {
            what: "B_J",
            expected: format!("{AXIS_COUNT}×{GROUP_COUNT}"),
            got: format!("{}×{}", bj.nrows(), bj.ncols()),
        });
    }
    let mut m = [[0.0; GROUP_COUNT]; AXIS_COUNT];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = bj[(i, j)];
        }
    }
    Ok(m)
}

impl JetSelection {
    /// Jet selection with mixing matrix `kjmix` (row = group, column = axis)
    /// and activation threshold on `‖in(1:3)‖` (source: 0.008).
    pub fn new(
        kjmix: &[[f64; AXIS_COUNT]; GROUP_COUNT],
        activation_threshold: f64,
    ) -> Result<Self, DescribingError> {
        check_threshold(activation_threshold)?;
        if kjmix.iter().flatten().any(|v| !v.is_finite()) {
            return Err(DescribingError::NonFinite("reading KJmix"));
        }
        Ok(Self {
            kjmix: *kjmix,
            activation_threshold,
        })
    }

    /// As [`new`](Self::new), from an 11×4 faer matrix.
    pub fn from_mat(
        kjmix: MatRef<'_, f64>,
        activation_threshold: f64,
    ) -> Result<Self, DescribingError> {
        Self::new(&kjmix_from_mat(kjmix)?, activation_threshold)
    }

    /// The mixing matrix.
    pub fn kjmix(&self) -> &[[f64; AXIS_COUNT]; GROUP_COUNT] {
        &self.kjmix
    }

    /// The activation threshold on the rotational-demand norm.
    pub fn activation_threshold(&self) -> f64 {
        self.activation_threshold
    }

    /// Group throttles `KJmix·demand` (signed, before gating).
    pub fn throttles(&self, demand: &[f64; AXIS_COUNT]) -> [f64; GROUP_COUNT] {
        let mut t = [0.0; GROUP_COUNT];
        for (ti, row) in t.iter_mut().zip(&self.kjmix) {
            *ti = row.iter().zip(demand).map(|(k, d)| k * d).sum();
        }
        t
    }

    /// Whether any jet may fire: `‖demand(1:3)‖ > threshold` (the Nz demand
    /// does not count).
    pub fn is_active(&self, demand: &[f64; AXIS_COUNT]) -> bool {
        let erm = (demand[0] * demand[0] + demand[1] * demand[1] + demand[2] * demand[2]).sqrt();
        erm > self.activation_threshold
    }

    /// Doubled, positive-only group demands `out = 2·max(thro, 0)`, zero when
    /// the selection is inactive.
    pub fn group_outputs(&self, demand: &[f64; AXIS_COUNT]) -> [f64; GROUP_COUNT] {
        let mut out = [0.0; GROUP_COUNT];
        if self.is_active(demand) {
            for (o, t) in out.iter_mut().zip(self.throttles(demand)) {
                *o = 2.0 * t.max(0.0);
            }
        }
        out
    }

    /// Jet commands in `[0, 1]` per group (unused slots of the two-jet front
    /// groups are 0).
    pub fn jet_commands(
        &self,
        demand: &[f64; AXIS_COUNT],
    ) -> [[f64; MAX_JETS_PER_GROUP]; GROUP_COUNT] {
        let out = self.group_outputs(demand);
        let mut cmds = [[0.0; MAX_JETS_PER_GROUP]; GROUP_COUNT];
        for (g, c) in cmds.iter_mut().enumerate() {
            *c = split_group_demand(out[g], jets_in_group(g));
        }
        cmds
    }

    /// Group thrusts in the linear model, `Σ jet commands × 800 lbf`.
    pub fn group_thrusts_lbf(&self, demand: &[f64; AXIS_COUNT]) -> [f64; GROUP_COUNT] {
        let mut thrust = [0.0; GROUP_COUNT];
        for (t, c) in thrust.iter_mut().zip(self.jet_commands(demand)) {
            *t = c.iter().sum::<f64>() * JET_THRUST_LBF;
        }
        thrust
    }
}

/// How a jet turns its command into thrust when the jets are seen through
/// their period-average (static) behaviour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JetModel {
    /// The command is a continuous throttle (the source's linear model:
    /// thrust = command × 800 lbf). The group throttle is then `min(out, 1)`.
    Proportional,
    /// Each jet is fully on when its command exceeds `on_threshold`
    /// (0: the level logic acts as a ceiling quantiser with `n` levels;
    /// 0.5: a rounding quantiser).
    OnOff {
        /// Command above which the jet fires, in `[0, 1)`.
        on_threshold: f64,
    },
    /// Each jet is driven by its own modulator; statically the jet gives the
    /// modulator's period average (zero below its dead band). The dynamic
    /// behaviour is [`RcsAxisPwm`] / [`JetGroupPwm`].
    Pwm(PulseWidthModulator),
}

impl JetModel {
    fn validate(&self) -> Result<(), DescribingError> {
        match *self {
            JetModel::Proportional => Ok(()),
            JetModel::OnOff { on_threshold } => {
                if on_threshold.is_finite() && (0.0..1.0).contains(&on_threshold) {
                    Ok(())
                } else {
                    Err(invalid(
                        "on_threshold",
                        format!("must lie in [0, 1), got {on_threshold}"),
                    ))
                }
            }
            JetModel::Pwm(p) => PulseWidthModulator::new(p.period_s, p.min_on_time_s).map(|_| ()),
        }
    }

    /// Average thrust fraction of one jet with command `cmd ∈ [0, 1]`.
    fn jet_average(&self, cmd: f64) -> f64 {
        match *self {
            JetModel::Proportional => cmd,
            JetModel::OnOff { on_threshold } => {
                if cmd > on_threshold {
                    1.0
                } else {
                    0.0
                }
            }
            JetModel::Pwm(p) => p.average_output(cmd),
        }
    }

    /// Commands in `(0, 1)` where the jet average jumps or kinks.
    fn command_breakpoints(&self) -> Vec<f64> {
        match *self {
            JetModel::Proportional => vec![],
            JetModel::OnOff { on_threshold } => vec![on_threshold],
            JetModel::Pwm(p) => vec![p.dead_band()],
        }
    }

    /// Average group throttle `Σ jet averages / n` for a doubled demand `out`.
    fn group_average(&self, out: f64, jets: usize) -> f64 {
        if jets == 0 {
            return 0.0;
        }
        let cmds = split_group_demand(out, jets);
        cmds.iter()
            .take(jets)
            .map(|&c| self.jet_average(c))
            .sum::<f64>()
            / jets as f64
    }
}

/// Values of `out` in `(0, 1]` (plus 0) where a group's average throttle is
/// not smooth: jet slice starts/ends and each jet's own breakpoints.
fn group_breakpoints(model: &JetModel, jets: usize) -> Vec<f64> {
    let n = jets as f64;
    let mut points = vec![0.0];
    for k in 0..jets {
        let start = k as f64 / n;
        points.push(start);
        points.push((k as f64 + 1.0) / n);
        for b in model.command_breakpoints() {
            points.push(start + b / n);
        }
    }
    points
}

/// The jets as seen from one control axis: the single-input nonlinearity
/// `d ↦ e_axisᵀ·B_J·q(d·e_axis) / g_ideal`, where `q` is the vector of
/// group throttles the jet logic produces for the demand `d` on that axis
/// alone (gating, positive-only doubled firing, level logic, jet model).
///
/// # Normalisation
///
/// `B_J` (4×11) is the axis effect per unit group throttle, a group's
/// throttle 1 meaning all its jets on. The *ideal analog path* — no gating,
/// no levels, groups thrusting in both directions — maps `d` to
/// `g_ideal·d`, `g_ideal = e_axisᵀ·B_J·KJmix·e_axis`, which is 1 when
/// `B_J·KJmix = I`. The real path fires a group only while its throttle
/// `c·d` is positive, at `2·c·d`. Over a sine, `2·max(x, 0)` has exactly
/// the fundamental `x` (the rest is DC and even harmonics), so each group
/// contributes its linear share and the positive-only doubled path has the
/// same describing-function gain as the ideal path, whichever groups serve
/// which half-wave. Dividing by `g_ideal` makes that gain exactly 1 even when
/// the supplied maps are only approximately inverse, so `N(a)` reads directly
/// as the jets' loss of gain relative to the linear design.
///
/// For the Nz axis (3) the rotational-demand norm of a pure Nz demand is 0,
/// so the source's activation gate never opens and the characteristic is
/// identically zero.
#[derive(Debug, Clone, PartialEq)]
pub struct RcsAxis {
    axis: usize,
    activation_threshold: f64,
    /// `KJmix[:, axis]`.
    column: [f64; GROUP_COUNT],
    /// `B_J[axis, :] / g_ideal`.
    effect: [f64; GROUP_COUNT],
    ideal_gain: f64,
    model: JetModel,
}

impl RcsAxis {
    /// The axis nonlinearity for `axis` (0 roll, 1 pitch, 2 yaw, 3 Nz) with
    /// mixing matrix `kjmix` (11×4), effector map `bj` (4×11), activation
    /// threshold (source: 0.008) and jet model.
    pub fn new(
        kjmix: &[[f64; AXIS_COUNT]; GROUP_COUNT],
        bj: &[[f64; GROUP_COUNT]; AXIS_COUNT],
        axis: usize,
        activation_threshold: f64,
        model: JetModel,
    ) -> Result<Self, DescribingError> {
        if axis >= AXIS_COUNT {
            return Err(invalid(
                "axis",
                format!("must be 0..{AXIS_COUNT}, got {axis}"),
            ));
        }
        check_threshold(activation_threshold)?;
        model.validate()?;
        if kjmix
            .iter()
            .flatten()
            .chain(bj.iter().flatten())
            .any(|v| !v.is_finite())
        {
            return Err(DescribingError::NonFinite("reading KJmix or B_J"));
        }
        let mut column = [0.0; GROUP_COUNT];
        for (c, row) in column.iter_mut().zip(kjmix) {
            *c = row[axis];
        }
        let row = bj[axis];
        let ideal_gain: f64 = row.iter().zip(&column).map(|(b, c)| b * c).sum();
        let magnitude: f64 = row.iter().zip(&column).map(|(b, c)| (b * c).abs()).sum();
        if !(ideal_gain > 1e-9 * magnitude && ideal_gain > 0.0) {
            return Err(invalid(
                "B_J",
                format!(
                    "axis {axis}: ideal analog gain e'·B_J·KJmix·e = {ideal_gain} is not positive"
                ),
            ));
        }
        let mut effect = [0.0; GROUP_COUNT];
        for (e, b) in effect.iter_mut().zip(row) {
            *e = b / ideal_gain;
        }
        Ok(Self {
            axis,
            activation_threshold,
            column,
            effect,
            ideal_gain,
            model,
        })
    }

    /// As [`new`](Self::new), from faer matrices (`kjmix` 11×4, `bj` 4×11).
    pub fn from_mats(
        kjmix: MatRef<'_, f64>,
        bj: MatRef<'_, f64>,
        axis: usize,
        activation_threshold: f64,
        model: JetModel,
    ) -> Result<Self, DescribingError> {
        Self::new(
            &kjmix_from_mat(kjmix)?,
            &bj_from_mat(bj)?,
            axis,
            activation_threshold,
            model,
        )
    }

    /// Control axis (0 roll, 1 pitch, 2 yaw, 3 Nz).
    pub fn axis(&self) -> usize {
        self.axis
    }

    /// `e_axisᵀ·B_J·KJmix·e_axis` before normalisation (1 if `B_J·KJmix = I`).
    pub fn ideal_gain(&self) -> f64 {
        self.ideal_gain
    }

    /// Jet model used by the static characteristic.
    pub fn model(&self) -> JetModel {
        self.model
    }

    /// Whether the activation gate is open for demand `d` on this axis alone.
    fn gate_open(&self, d: f64) -> bool {
        self.axis < 3 && d.abs() > self.activation_threshold
    }

    /// Doubled positive-only demand of `group` for axis demand `d` (gated).
    fn group_out(&self, group: usize, d: f64) -> f64 {
        if self.gate_open(d) {
            2.0 * (self.column[group] * d).max(0.0)
        } else {
            0.0
        }
    }

    /// The pulse-modulated (dynamic) form of this axis if its jet model is
    /// [`JetModel::Pwm`].
    pub fn pwm(&self) -> Option<RcsAxisPwm> {
        match self.model {
            JetModel::Pwm(pwm) => Some(RcsAxisPwm::new(self.clone(), pwm)),
            _ => None,
        }
    }
}

impl StaticNonlinearity for RcsAxis {
    fn eval(&self, d: f64) -> f64 {
        if !self.gate_open(d) {
            return 0.0;
        }
        (0..GROUP_COUNT)
            .filter(|&g| self.effect[g] != 0.0)
            .map(|g| {
                self.effect[g]
                    * self
                        .model
                        .group_average(self.group_out(g, d), jets_in_group(g))
            })
            .sum()
    }

    fn switching_points(&self, _a: f64) -> Vec<f64> {
        let mut points = vec![0.0, -self.activation_threshold, self.activation_threshold];
        for g in 0..GROUP_COUNT {
            let c = self.column[g];
            if c == 0.0 || self.effect[g] == 0.0 {
                continue;
            }
            for out in group_breakpoints(&self.model, jets_in_group(g)) {
                points.push(out / (2.0 * c));
            }
        }
        points
    }
}

/// [`RcsAxis`] with each jet behind its own pulse-width modulator, as a
/// sampled element: the axis demand is sampled once per modulation period,
/// the jet logic runs on the sample, and every jet emits one leading-edge
/// pulse weighted by its share of the axis effect (`effect_g / n_g`).
#[derive(Debug, Clone, PartialEq)]
pub struct RcsAxisPwm {
    axis: RcsAxis,
    pwm: PulseWidthModulator,
    /// Groups that can contribute on this axis.
    active_groups: Vec<usize>,
}

impl RcsAxisPwm {
    /// Pulse-modulated axis; the static form (`axis()`) uses the same
    /// modulator's period average, so its DF is this element's `ω → 0` limit.
    pub fn new(axis: RcsAxis, pwm: PulseWidthModulator) -> Self {
        let mut axis = axis;
        axis.model = JetModel::Pwm(pwm);
        let active_groups = (0..GROUP_COUNT)
            .filter(|&g| axis.column[g] != 0.0 && axis.effect[g] != 0.0)
            .collect();
        Self {
            axis,
            pwm,
            active_groups,
        }
    }

    /// The static (period-average) characteristic.
    pub fn axis(&self) -> &RcsAxis {
        &self.axis
    }

    /// The jet modulator.
    pub fn modulator(&self) -> PulseWidthModulator {
        self.pwm
    }
}

impl SampledElement for RcsAxisPwm {
    fn sample_period_s(&self) -> f64 {
        self.pwm.period_s
    }
    fn is_stateless(&self) -> bool {
        true
    }
    fn step(&mut self, d: f64, pulses: &mut Vec<Pulse>) {
        if !self.axis.gate_open(d) {
            return;
        }
        // Jets on for the whole period are merged into one pulse: most jets
        // of a strongly driven group are saturated, and each pulse costs a
        // sin/cos in the Fourier sum.
        let mut full_on = 0.0;
        for &g in &self.active_groups {
            let jets = jets_in_group(g);
            let level = self.axis.effect[g] / jets as f64;
            for cmd in split_group_demand(self.axis.group_out(g, d), jets)
                .iter()
                .take(jets)
            {
                let on = self.pwm.on_time_s(*cmd);
                if on >= self.pwm.period_s {
                    full_on += level;
                } else if on > 0.0 {
                    pulses.push(Pulse {
                        start_s: 0.0,
                        duration_s: on,
                        level,
                    });
                }
            }
        }
        if full_on != 0.0 {
            pulses.push(Pulse {
                start_s: 0.0,
                duration_s: self.pwm.period_s,
                level: full_on,
            });
        }
    }
}

/// Jet logic plus modulators of one group: input the group throttle
/// `thro` (one row of `KJmix·in`, before gating), output the group's thrust
/// fraction `Σ jets / n`. As a [`StaticNonlinearity`] it is the period
/// average; as a [`SampledElement`] it emits the jets' pulses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JetGroupPwm {
    jets: usize,
    pwm: PulseWidthModulator,
}

impl JetGroupPwm {
    /// Chain of group `group` (0-based: `0..6` rear, `6..11` front).
    pub fn new(group: usize, pwm: PulseWidthModulator) -> Result<Self, DescribingError> {
        if group >= GROUP_COUNT {
            return Err(invalid(
                "group",
                format!("must be 0..{GROUP_COUNT}, got {group}"),
            ));
        }
        PulseWidthModulator::new(pwm.period_s, pwm.min_on_time_s)?;
        Ok(Self {
            jets: jets_in_group(group),
            pwm,
        })
    }

    /// Jets in the group.
    pub fn jets(&self) -> usize {
        self.jets
    }
}

impl StaticNonlinearity for JetGroupPwm {
    fn eval(&self, thro: f64) -> f64 {
        JetModel::Pwm(self.pwm).group_average(2.0 * thro.max(0.0), self.jets)
    }
    fn switching_points(&self, _a: f64) -> Vec<f64> {
        group_breakpoints(&JetModel::Pwm(self.pwm), self.jets)
            .into_iter()
            .map(|out| out / 2.0)
            .collect()
    }
}

impl SampledElement for JetGroupPwm {
    fn sample_period_s(&self) -> f64 {
        self.pwm.period_s
    }
    fn is_stateless(&self) -> bool {
        true
    }
    fn step(&mut self, thro: f64, pulses: &mut Vec<Pulse>) {
        let level = 1.0 / self.jets as f64;
        for cmd in split_group_demand(2.0 * thro.max(0.0), self.jets)
            .iter()
            .take(self.jets)
        {
            let on = self.pwm.on_time_s(*cmd);
            if on > 0.0 {
                pulses.push(Pulse {
                    start_s: 0.0,
                    duration_s: on,
                    level,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::nonlinearity::{MultiLevelRelay, Saturation};
    use super::super::sampled::{periodic_describing_function, PeriodicDfOptions};
    use super::super::static_df::describing_function;
    use super::*;
    use std::f64::consts::PI;

    /// Deterministic pseudo-random numbers in [-1, 1) (64-bit LCG).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        }
    }

    /// A Shuttle-like effector map (axis effect per unit group throttle):
    /// rear groups give roll/yaw pairs and pitch, front groups mainly yaw.
    fn effector_map() -> [[f64; GROUP_COUNT]; AXIS_COUNT] {
        [
            [0.9, -0.9, 0.6, -0.6, 0.2, -0.2, 0.05, -0.05, 0.0, 0.1, -0.1],
            [0.5, 0.5, -0.7, -0.7, 0.3, -0.3, 0.8, 0.6, -0.9, 0.0, 0.0],
            [0.2, -0.2, 0.4, -0.4, 0.9, -0.9, 0.3, -0.3, 0.0, 0.7, -0.7],
            [-0.3, -0.3, 0.3, 0.3, 0.0, 0.0, -0.4, -0.4, 0.5, 0.1, 0.1],
        ]
    }

    /// Right inverse `KJmix = B_Jᵀ (B_J B_Jᵀ)⁻¹`, so `B_J·KJmix = I`.
    fn mixing_for(bj: &[[f64; GROUP_COUNT]; AXIS_COUNT]) -> [[f64; AXIS_COUNT]; GROUP_COUNT] {
        let mut gram = [[0.0; AXIS_COUNT]; AXIS_COUNT];
        for i in 0..AXIS_COUNT {
            for j in 0..AXIS_COUNT {
                gram[i][j] = (0..GROUP_COUNT).map(|g| bj[i][g] * bj[j][g]).sum();
            }
        }
        // Gauss–Jordan inverse of the 4×4 Gram matrix.
        let mut inv = [[0.0; AXIS_COUNT]; AXIS_COUNT];
        for (i, row) in inv.iter_mut().enumerate() {
            row[i] = 1.0;
        }
        for col in 0..AXIS_COUNT {
            let pivot = (col..AXIS_COUNT)
                .max_by(|&a, &b| gram[a][col].abs().total_cmp(&gram[b][col].abs()))
                .unwrap();
            gram.swap(col, pivot);
            inv.swap(col, pivot);
            let p = gram[col][col];
            for j in 0..AXIS_COUNT {
                gram[col][j] /= p;
                inv[col][j] /= p;
            }
            for r in 0..AXIS_COUNT {
                if r != col {
                    let f = gram[r][col];
                    for j in 0..AXIS_COUNT {
                        gram[r][j] -= f * gram[col][j];
                        inv[r][j] -= f * inv[col][j];
                    }
                }
            }
        }
        let mut k = [[0.0; AXIS_COUNT]; GROUP_COUNT];
        for g in 0..GROUP_COUNT {
            for j in 0..AXIS_COUNT {
                k[g][j] = (0..AXIS_COUNT).map(|i| bj[i][g] * inv[i][j]).sum();
            }
        }
        k
    }

    #[allow(clippy::needless_range_loop)] // matrix algebra reads best indexed
    fn setup() -> (
        [[f64; AXIS_COUNT]; GROUP_COUNT],
        [[f64; GROUP_COUNT]; AXIS_COUNT],
    ) {
        let bj = effector_map();
        let kj = mixing_for(&bj);
        for i in 0..AXIS_COUNT {
            for j in 0..AXIS_COUNT {
                let v: f64 = (0..GROUP_COUNT).map(|g| bj[i][g] * kj[g][j]).sum();
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        (kj, bj)
    }

    fn rel(got: f64, want: f64) -> f64 {
        (got - want).abs() / want.abs()
    }

    #[test]
    fn faer_matrices_give_the_same_axis_and_shapes_are_checked() {
        let (kj, bj) = setup();
        let kj_mat = faer::Mat::<f64>::from_fn(GROUP_COUNT, AXIS_COUNT, |i, j| kj[i][j]);
        let bj_mat = faer::Mat::<f64>::from_fn(AXIS_COUNT, GROUP_COUNT, |i, j| bj[i][j]);
        let from_arrays = RcsAxis::new(&kj, &bj, 1, 0.008, JetModel::Proportional).unwrap();
        let from_mats = RcsAxis::from_mats(
            kj_mat.as_ref(),
            bj_mat.as_ref(),
            1,
            0.008,
            JetModel::Proportional,
        )
        .unwrap();
        assert_eq!(from_arrays, from_mats);
        let sel = JetSelection::from_mat(kj_mat.as_ref(), 0.008).unwrap();
        assert_eq!(sel.kjmix(), &kj);
        assert!(matches!(
            RcsAxis::from_mats(
                bj_mat.as_ref(),
                kj_mat.as_ref(),
                1,
                0.008,
                JetModel::Proportional
            ),
            Err(DescribingError::DimensionMismatch { .. })
        ));
        assert!(RcsAxis::new(&kj, &bj, 4, 0.008, JetModel::Proportional).is_err());
        // A map with no effect on the axis cannot be normalised.
        let mut dead = bj;
        dead[0] = [0.0; GROUP_COUNT];
        assert!(RcsAxis::new(&kj, &dead, 0, 0.008, JetModel::Proportional).is_err());
    }

    #[test]
    fn level_logic_matches_source_and_fixes_front_groups() {
        // Rear, source formulas: jet1 = min(out,1/3)·3, jet2 = min(out−1/3,1/3)·3, ...
        let r = split_group_demand(0.5, 3);
        assert!((r[0] - 1.0).abs() < 1e-15 && (r[1] - 0.5).abs() < 1e-15 && r[2] == 0.0);
        let r = split_group_demand(0.9, 3);
        assert!((r[2] - 0.7).abs() < 1e-12);
        assert_eq!(split_group_demand(5.0, 3), [1.0, 1.0, 1.0]);
        // Front: the source would give jet2 = 2 for out > 1.
        assert_eq!(split_group_demand(1.7, 2), [1.0, 1.0, 0.0]);
        let f = split_group_demand(0.8, 2);
        assert!((f[0] - 1.0).abs() < 1e-15 && (f[1] - 0.6).abs() < 1e-12);
        assert_eq!(split_group_demand(-0.3, 3), [0.0; 3]);
        assert_eq!(split_group_demand(f64::NAN, 2), [0.0; 3]);
    }

    #[test]
    fn jet_commands_never_exceed_one_and_sum_to_saturated_group_demand() {
        let (kj, _) = setup();
        let sel = JetSelection::new(&kj, DEFAULT_ACTIVATION_THRESHOLD).unwrap();
        let mut rng = Lcg(7);
        for trial in 0..20_000 {
            let scale = [1e-3, 0.05, 1.0, 30.0][trial % 4];
            let demand = [
                rng.next() * scale,
                rng.next() * scale,
                rng.next() * scale,
                rng.next() * scale,
            ];
            let cmds = sel.jet_commands(&demand);
            let out = sel.group_outputs(&demand);
            let thrust = sel.group_thrusts_lbf(&demand);
            for g in 0..GROUP_COUNT {
                let n = jets_in_group(g);
                for (k, &c) in cmds[g].iter().enumerate() {
                    assert!((0.0..=1.0).contains(&c), "group {g} jet {k}: {c}");
                    if k >= n {
                        assert_eq!(c, 0.0);
                    }
                }
                let q = cmds[g].iter().sum::<f64>() / n as f64;
                assert!((q - out[g].min(1.0)).abs() < 1e-12);
                assert!(thrust[g] <= n as f64 * JET_THRUST_LBF + 1e-9);
            }
            if !sel.is_active(&demand) {
                assert!(cmds.iter().flatten().all(|&c| c == 0.0));
            }
        }
    }

    #[test]
    fn ideal_path_has_unit_gain_without_gating_or_saturation() {
        let (kj, bj) = setup();
        for axis in 0..3 {
            let rcs = RcsAxis::new(&kj, &bj, axis, 0.0, JetModel::Proportional).unwrap();
            assert!((rcs.ideal_gain() - 1.0).abs() < 1e-12);
            let cmax = kj.iter().map(|r| r[axis].abs()).fold(0.0, f64::max);
            for a in [1e-3, 0.1 / cmax, 0.5 / cmax] {
                let n = describing_function(&rcs, a);
                assert!(
                    (n.re - 1.0).abs() < 1e-10 && n.im.abs() < 1e-12,
                    "axis {axis} a={a}: {n}"
                );
            }
        }
    }

    #[test]
    fn activation_gate_gives_gated_linear_describing_function() {
        // Gate δ, no saturation: y = d·[|d| > δ] on average, whose DF is
        // 1 − (2/π)(θ₀ − sin θ₀ cos θ₀), θ₀ = asin(δ/a).
        let (kj, bj) = setup();
        let delta = DEFAULT_ACTIVATION_THRESHOLD;
        let rcs = RcsAxis::new(&kj, &bj, 1, delta, JetModel::Proportional).unwrap();
        let cmax = kj.iter().map(|r| r[1].abs()).fold(0.0, f64::max);
        for a in [0.0081, 0.01, 0.03, 0.45 / cmax] {
            let t0 = (delta / a).asin();
            let want = 1.0 - 2.0 / PI * (t0 - t0.sin() * t0.cos());
            let got = describing_function(&rcs, a);
            assert!(rel(got.re, want) < 1e-9, "a={a}: {} vs {want}", got.re);
        }
        assert_eq!(describing_function(&rcs, 0.007).norm(), 0.0);
    }

    #[test]
    fn group_saturation_gives_sum_of_half_saturation_dfs() {
        // Each group: effect_g·min(2·max(c_g d, 0), 1) has half the DF of a
        // saturation with slope 2|c_g| and limit 1, signed by c_g.
        let (kj, bj) = setup();
        for axis in 0..3 {
            let rcs = RcsAxis::new(&kj, &bj, axis, 0.0, JetModel::Proportional).unwrap();
            for a in [0.3, 1.0, 4.0, 25.0] {
                let want: f64 = (0..GROUP_COUNT)
                    .filter(|&g| kj[g][axis] != 0.0)
                    .map(|g| {
                        let c = kj[g][axis];
                        let sat = Saturation::new(2.0 * c.abs(), 1.0).unwrap();
                        bj[axis][g] * c.signum() * describing_function(&sat, a).re / 2.0
                    })
                    .sum::<f64>()
                    / rcs.ideal_gain();
                let got = describing_function(&rcs, a).re;
                assert!(rel(got, want) < 1e-9, "axis {axis} a={a}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn on_off_jets_give_half_multilevel_relays() {
        let (kj, bj) = setup();
        let rcs = RcsAxis::new(&kj, &bj, 0, 0.0, JetModel::OnOff { on_threshold: 0.0 }).unwrap();
        for a in [0.05, 0.4, 2.0] {
            let want: f64 = (0..GROUP_COUNT)
                .filter(|&g| kj[g][0] != 0.0)
                .map(|g| {
                    let c = kj[g][0];
                    let n = jets_in_group(g);
                    // Jet k on when 2|c||d| > k/n.
                    let thresholds = (0..n)
                        .map(|k| k as f64 / (n as f64 * 2.0 * c.abs()))
                        .collect();
                    let relay = MultiLevelRelay::new(thresholds, vec![1.0 / n as f64; n]).unwrap();
                    bj[0][g] * c.signum() * describing_function(&relay, a).re / 2.0
                })
                .sum::<f64>()
                / rcs.ideal_gain();
            let got = describing_function(&rcs, a).re;
            assert!(rel(got, want) < 1e-9, "a={a}: {got} vs {want}");
        }
    }

    #[test]
    fn nz_axis_never_passes_the_rotational_gate() {
        let (kj, bj) = setup();
        let rcs = RcsAxis::new(
            &kj,
            &bj,
            3,
            DEFAULT_ACTIVATION_THRESHOLD,
            JetModel::Proportional,
        )
        .unwrap();
        assert_eq!(rcs.eval(5.0), 0.0);
        assert_eq!(describing_function(&rcs, 1.0).norm(), 0.0);
        // Even a zero threshold keeps the gate shut: ‖in(1:3)‖ = 0 is not > 0.
        let ungated = RcsAxis::new(&kj, &bj, 3, 0.0, JetModel::Proportional).unwrap();
        assert_eq!(ungated.eval(5.0), 0.0);
    }

    #[test]
    fn pwm_axis_low_frequency_df_approaches_static_average_df() {
        let (kj, bj) = setup();
        let rcs = RcsAxis::new(
            &kj,
            &bj,
            2,
            DEFAULT_ACTIVATION_THRESHOLD,
            JetModel::Pwm(PulseWidthModulator::default()),
        )
        .unwrap();
        let mut dynamic = rcs.pwm().unwrap();
        let opts = PeriodicDfOptions::default();
        // Below a ≈ 0.07 every jet command stays inside the modulator's dead
        // band and both describing functions vanish.
        let quiet = periodic_describing_function(&mut dynamic, 0.02, 0.05, &opts).unwrap();
        assert_eq!(quiet.gain.norm(), 0.0);
        assert_eq!(describing_function(&rcs, 0.02).norm(), 0.0);
        for a in [0.1, 0.3, 3.0] {
            let reference = describing_function(&rcs, a);
            assert!(reference.re > 0.1);
            let omega = 0.05;
            let got = periodic_describing_function(&mut dynamic, a, omega, &opts).unwrap();
            let err = (got.gain - reference).norm() / reference.norm();
            assert!(
                err < 2.0 * omega * dynamic.modulator().period_s,
                "a={a}: {} vs {reference}",
                got.gain
            );
        }
    }

    #[test]
    fn group_chain_constant_input_and_front_saturation() {
        let pwm = PulseWidthModulator::default();
        let mut front = JetGroupPwm::new(8, pwm).unwrap();
        assert_eq!(front.jets(), 2);
        let mut pulses = Vec::new();
        for thro in [0.0, 0.02, 0.04, 0.2, 0.3, 0.6, 2.0] {
            pulses.clear();
            front.step(thro, &mut pulses);
            let avg: f64 =
                pulses.iter().map(|p| p.duration_s * p.level).sum::<f64>() / pwm.period_s;
            assert!((avg - front.eval(thro)).abs() < 1e-12);
            assert!(avg <= 1.0 + 1e-12);
            assert!(pulses.iter().all(|p| p.duration_s <= pwm.period_s));
        }
        // out = 0.06 → jet command 0.12 (above the 0.1 dead band).
        assert!((front.eval(0.03) - 0.06).abs() < 1e-12);
        // out = 0.04 → command 0.08 is inside the dead band.
        assert_eq!(front.eval(0.02), 0.0);
        // out = 0.54 → second jet command 0.08 is dead: only the first jet.
        assert!((front.eval(0.27) - 0.5).abs() < 1e-12);
    }
}
