//! Time-domain simulation of the closed loop with the real RCS jet logic.
//!
//! The linear plant ([`build_plant`] with Padé delays; flex, actuators and sensors as the
//! options say) and the controller ([`controller_ss`]) run with the surface path linear
//! (demands → KSmix → surface commands) and the RCS path through the source's jet selection
//! ([`JetSelection`]: activation gate on ‖roll, pitch, yaw demand‖, positive-only firing at
//! twice the throttle, 3-/2-level split) and one [`PulseWidthModulator`] per jet. A jet is on
//! or off; a group's throttle input to the plant is the number of its jets on divided by its
//! jet count, so the plant sees multiples of 800 lbf.
//!
//! # Integration
//!
//! Everything linear is advanced by its exact discretisation over the fixed step h (default
//! 1 ms): x⁺ = Φ x + Γ w with Φ = e^{Ah} and the zero-order-hold Γ, computed once from one
//! matrix exponential ([`zoh`]). That is exact for any stiffness (the 158-state plant has
//! actuator, sensor-filter and Padé poles far above 1/h), so h is chosen for the nonlinear
//! part only. The nonlinear inputs are the jet throttles: the modulators sample the demand at
//! the start of each PWM period (which must be a whole number of steps, so period starts fall
//! on step boundaries) and hold a leading-edge pulse of length u·T. Within a step, a throttle
//! that switches is replaced by its average over the step: the impulse delivered in every
//! step is exact and the only error is where in the step it lands (at most h/2 = 0.5 ms
//! against a 40 ms period; at the 0.585 rad/s pitch cycle that is a 3·10⁻⁴ rad phase error).
//! Commands and the gust are held over a step at their mid-step values.
//!
//! With [`SimOptions::sample_s`] the controller is a sampled system: every Ts it reads the
//! measured outputs, updates its state by its own exact discretisation (inputs held over the
//! sample), and holds its seven demands; the surface commands are held with them. Without it
//! the controller is continuous and part of the one linear system. Either way the jet logic
//! runs at the PWM period, as the describing function assumes.
//!
//! With [`SimOptions::sampled`] the loop is the z analysis's sampled-data model
//! ([`crate::zdomain`]) run in time: the plant without the sensor transport delays (exact
//! form, filters kept), the controller Tustin-discretised by the same pre-warped steps
//! ([`crate::zdomain::controller_steps`], [`crate::zdomain::discretise_controller`]) and
//! sampled every T; its inputs α, β, φ, θ estimates read through `estimate_delay_samples`
//! extra samples of delay; the seven demands computed at kT reach the plant (surfaces through
//! KSmix, the RCS through the jet logic) at kT + τ_c and are held until the next arrive, T
//! later. The step must divide T and the fraction of τ_c (τ_c mod T), so each new demand
//! lands on a step boundary. The PWMs keep their own period and sample the demand held at the
//! plant. With the RCS loops open this is linear and the sampled demands are those of
//! `DiscreteCaseModel::closed_loop` (`engine/tests/simulate.rs` checks it).
//!
//! # Commands
//!
//! The controller has no command inputs of its own; a command enters as the error the
//! designed state feedback regulates: α − α_c in place of α (the α feedback and the α
//! integrator) and μ − μ_c in place of μ = ∫p_s (roll about the velocity vector). The gust
//! enters through the plant's gust input (direction from the vehicle file).
//!
//! All signals are perturbations from the trim point.

pub(crate) mod discrete;
mod oscillation;
mod sampled;

pub use discrete::{expm, zoh, OutputMap, Stepper};
pub use oscillation::{measure, settling_time, Oscillation};

use faer::linalg::solvers::DenseSolveCore;
use faer::Mat;

use crate::control::{controller_ss, interconnect_parts, Config, Design, LoopId, ALL_LOOPS};
use crate::describing::{
    jets_in_group, DescribingError, JetSelection, PulseWidthModulator, GROUP_COUNT, JET_THRUST_LBF,
    MAX_JETS_PER_GROUP,
};
use crate::plant::{build_plant, DelayModel, PlantError, PlantOptions};
use crate::vehicle::Vehicle;
use crate::zdomain::SampledOptions;
use sampled::SampledController;

const DEG: f64 = std::f64::consts::PI / 180.0;

/// A scalar input signal of time.
#[derive(Debug, Clone, PartialEq)]
pub enum Signal {
    Zero,
    /// `value` from `at_s` on.
    Step {
        at_s: f64,
        value: f64,
    },
    /// A rectangular pulse of `amplitude` on [`start_s`, `start_s + duration_s`] through a
    /// first-order low-pass of time constant `time_constant_s` (the source's "smoothed" gust).
    SmoothedPulse {
        start_s: f64,
        duration_s: f64,
        amplitude: f64,
        time_constant_s: f64,
    },
}

impl Signal {
    pub fn at(&self, t: f64) -> f64 {
        match *self {
            Signal::Zero => 0.0,
            Signal::Step { at_s, value } => {
                if t >= at_s {
                    value
                } else {
                    0.0
                }
            }
            Signal::SmoothedPulse {
                start_s,
                duration_s,
                amplitude,
                time_constant_s,
            } => {
                let tau = time_constant_s.max(1e-12);
                if t < start_s {
                    0.0
                } else if t <= start_s + duration_s {
                    amplitude * (1.0 - (-(t - start_s) / tau).exp())
                } else {
                    amplitude
                        * (1.0 - (-duration_s / tau).exp())
                        * (-(t - start_s - duration_s) / tau).exp()
                }
            }
        }
    }
}

/// What happens in a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: String,
    /// Angle-of-attack command (rad, from trim).
    pub alpha_cmd_rad: Signal,
    /// Roll command about the velocity vector (rad).
    pub mu_cmd_rad: Signal,
    /// Gust velocity (ft/s) along the vehicle file's gust direction.
    pub gust_ft_s: Signal,
    /// Initial values of named plant states (all others start at trim).
    pub initial: Vec<(String, f64)>,
}

impl Scenario {
    /// The source's manoeuvre (seed L434): simultaneous 1° α step and 40° roll step about
    /// the velocity vector at t = 0, and a 50 ft/s gust pulse. The source shows the gust only
    /// in a figure (Fig. 9a, "smoothed by a low-pass filter"); here it is a 5 s pulse through a
    /// 1 s first-order lag, starting at t = 0.
    pub fn manoeuvre() -> Scenario {
        Scenario {
            name: "manoeuvre".into(),
            alpha_cmd_rad: Signal::Step {
                at_s: 0.0,
                value: 1.0 * DEG,
            },
            mu_cmd_rad: Signal::Step {
                at_s: 0.0,
                value: 40.0 * DEG,
            },
            gust_ft_s: Signal::SmoothedPulse {
                start_s: 0.0,
                duration_s: 5.0,
                amplitude: 50.0,
                time_constant_s: 1.0,
            },
            initial: Vec::new(),
        }
    }

    /// No command and no gust; a small initial pitch-rate perturbation (0.2°/s) from which
    /// the loops settle into whatever cycle they have. (A lateral perturbation, e.g.
    /// `r = 0.0035`, excites the coupled roll/yaw cycle described in `engine/VALIDATION.md`.)
    pub fn limit_cycle() -> Scenario {
        Scenario {
            name: "limit-cycle".into(),
            alpha_cmd_rad: Signal::Zero,
            mu_cmd_rad: Signal::Zero,
            gust_ft_s: Signal::Zero,
            initial: vec![("q".into(), 0.2 * DEG)],
        }
    }
}

/// How to simulate.
#[derive(Debug, Clone, PartialEq)]
pub struct SimOptions {
    pub config: Config,
    pub duration_s: f64,
    /// Integration step; must divide the PWM period (and the control sample period).
    pub dt_s: f64,
    /// Control sample period (`None`: continuous controller) of the simple sampled controller
    /// on the continuous plant (Padé sensor delays, no computational delay).
    pub sample_s: Option<f64>,
    /// The sampled-data loop exactly as the z analysis models it (see the module
    /// documentation); excludes `sample_s`.
    pub sampled: Option<SampledOptions>,
    /// With `sampled`: the jet modulators tied to the sampling — period T, each period
    /// starting when a sample's demands reach the plant (τ_c after the sample), as the z
    /// analysis's `modulators = "sampling"` assumes. Otherwise they run free at the vehicle's
    /// PWM period from t = 0.
    pub tied_modulators: bool,
    /// Logging interval (a whole number of steps).
    pub log_dt_s: f64,
    /// Plant options; `delays` is ignored: Padé states, or with `sampled` none (the z model's
    /// computational and estimate delays replace the sensor transport delays).
    pub plant: PlantOptions,
    /// The controller's flex filters.
    pub flex_filters: bool,
    /// Oscillations are measured from this time on.
    pub measure_from_s: f64,
}

impl SimOptions {
    /// The vehicle's full model, continuous controller, 1 ms step, 10 ms logging, the last
    /// 40 % of the run measured.
    pub fn new(v: &Vehicle, config: Config, duration_s: f64) -> SimOptions {
        SimOptions {
            config,
            duration_s,
            dt_s: 1e-3,
            sample_s: None,
            sampled: None,
            tied_modulators: false,
            log_dt_s: 0.01,
            plant: PlantOptions::from_vehicle(v),
            flex_filters: true,
            measure_from_s: 0.6 * duration_s,
        }
    }
}

/// Logged signals: `names[0]` is `time_s`; `columns[i]` is the history of `names[i]`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TimeHistory {
    pub names: Vec<String>,
    pub columns: Vec<Vec<f64>>,
}

impl TimeHistory {
    pub fn column(&self, name: &str) -> Option<&[f64]> {
        self.names
            .iter()
            .position(|n| n == name)
            .map(|i| self.columns[i].as_slice())
    }
    pub fn time(&self) -> &[f64] {
        &self.columns[0]
    }
}

/// Oscillation of one RCS loop's demand (at the jet-logic input).
#[derive(Debug, Clone, PartialEq)]
pub struct LoopOscillation {
    pub lp: LoopId,
    pub oscillation: Oscillation,
}

/// How much the jets fired.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RcsActivity {
    /// End of the last pulse of any jet (None: no jet ever fired).
    pub last_firing_s: Option<f64>,
    /// Σ on-time over all jets (jet·s).
    pub jet_seconds: f64,
    /// Total impulse, jet_seconds × 800 lbf.
    pub impulse_lbf_s: f64,
    /// PWM periods in which at least one jet fired.
    pub firing_periods: usize,
    /// Jet·s fired from `measure_from_s` on.
    pub jet_seconds_measured: f64,
}

/// Everything a run produced.
#[derive(Debug, Clone, PartialEq)]
pub struct SimResult {
    pub history: TimeHistory,
    /// The four RCS loops (roll, pitch, yaw, Nz), measured from `measure_from_s`.
    pub oscillations: Vec<LoopOscillation>,
    pub rcs: RcsActivity,
    /// States of the linear part (plant + truth μ integrator + controller).
    pub states: usize,
    pub steps: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Plant(#[from] PlantError),
    #[error("jet logic: {0}")]
    Describing(#[from] DescribingError),
    #[error("{0}")]
    Invalid(String),
}

fn whole_steps(what: &str, period: f64, dt: f64) -> Result<usize, SimError> {
    let k = (period / dt).round();
    // Negated so that a NaN period is refused too.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    let bad = !(k >= 1.0) || ((k * dt - period).abs() > 1e-9 * period.max(dt));
    if bad {
        return Err(SimError::Invalid(format!(
            "{what} ({period} s) must be a whole number of integration steps ({dt} s)"
        )));
    }
    Ok(k as usize)
}

/// The jets: selection, modulators and the pulses of the current PWM period.
struct Jets {
    sel: JetSelection,
    pwm: PulseWidthModulator,
    on_s: [[f64; MAX_JETS_PER_GROUP]; GROUP_COUNT],
    period_start: f64,
    activity: RcsActivity,
    measure_from_s: f64,
}

impl Jets {
    /// Starts a PWM period at `t` with the demand `d` (roll, pitch, yaw, Nz).
    #[allow(clippy::needless_range_loop)] // group × jet tables, indexed alike
    fn sample(&mut self, t: f64, d: &[f64; 4]) {
        let cmds = self.sel.jet_commands(d);
        let mut any = false;
        let mut longest: f64 = 0.0;
        for g in 0..GROUP_COUNT {
            for j in 0..MAX_JETS_PER_GROUP {
                let on = if j < jets_in_group(g) {
                    self.pwm.on_time_s(cmds[g][j])
                } else {
                    0.0
                };
                self.on_s[g][j] = on;
                if on > 0.0 {
                    any = true;
                    longest = longest.max(on);
                    self.activity.jet_seconds += on;
                    if t >= self.measure_from_s {
                        self.activity.jet_seconds_measured += on;
                    }
                }
            }
        }
        if any {
            self.activity.firing_periods += 1;
            self.activity.last_firing_s = Some(t + longest);
        }
        self.period_start = t;
    }

    /// Group throttles (jets on / jets in the group) averaged over [t, t + dt].
    fn throttles(&self, t: f64, dt: f64, out: &mut [f64]) {
        let s0 = t - self.period_start;
        for (g, out_g) in out.iter_mut().enumerate().take(GROUP_COUNT) {
            let n = jets_in_group(g);
            let on: f64 = self.on_s[g][..n]
                .iter()
                .map(|&e| (e - s0).clamp(0.0, dt))
                .sum();
            *out_g = on / (dt * n as f64);
        }
    }
}

/// Collects the logged rows.
struct Log {
    names: Vec<String>,
    columns: Vec<Vec<f64>>,
}

impl Log {
    fn push(&mut self, row: &[f64]) {
        debug_assert_eq!(row.len(), self.columns.len());
        for (c, &v) in self.columns.iter_mut().zip(row) {
            c.push(v);
        }
    }
}

/// How the controller runs.
enum Mode {
    /// Continuous, part of one linear system with the plant.
    Continuous,
    /// Sampled every this many steps by its own exact discretisation.
    Sampled(usize),
    /// The z analysis's sampled-data loop (boxed: it carries the controller's matrices).
    Z(Box<SampledController>),
}

/// Simulates `scenario` on vehicle `v` with controller `design`.
pub fn simulate(
    v: &Vehicle,
    design: &Design,
    scenario: &Scenario,
    opts: &SimOptions,
) -> Result<SimResult, SimError> {
    let dt = opts.dt_s;
    if !(dt > 0.0 && dt.is_finite() && opts.duration_s > 0.0 && opts.duration_s.is_finite()) {
        return Err(SimError::Invalid(format!(
            "need a positive step and duration, got dt = {dt} s, duration = {} s",
            opts.duration_s
        )));
    }
    if opts.tied_modulators && opts.sampled.is_none() {
        return Err(SimError::Invalid(
            "modulators tied to the sampling need the z-domain sampled-data loop".into(),
        ));
    }
    let pwm_period = match &opts.sampled {
        Some(z) if opts.tied_modulators => z.sample_period_s,
        _ => v.rcs.pwm_period_s,
    };
    let pwm = PulseWidthModulator::new(pwm_period, v.rcs.pwm_min_on_time_s)?;
    let pwm_what = if opts.tied_modulators {
        "the sampling period (the period of the modulators tied to it)"
    } else {
        "the PWM period"
    };
    let pwm_steps = whole_steps(pwm_what, pwm.period_s, dt)?;
    let log_steps = whole_steps("the logging interval", opts.log_dt_s, dt)?;
    let sample_steps = opts
        .sample_s
        .map(|ts| whole_steps("the control sample period", ts, dt))
        .transpose()?;
    if opts.sample_s.is_some() && opts.sampled.is_some() {
        return Err(SimError::Invalid(
            "give either the simple sampled controller (sample_s) or the z-domain sampled-data loop, not both".into(),
        ));
    }
    let mut popts = opts.plant.clone();
    // The z model has no sensor transport delays: its τ_c and estimate z⁻¹ stand in for them.
    popts.delays = if opts.sampled.is_some() {
        DelayModel::Exact
    } else {
        DelayModel::Pade
    };
    let plant = build_plant(v, &popts)?;
    let sel = JetSelection::from_mat(plant.mixing.kjmix.as_ref(), v.rcs.activation_threshold)?;
    for (g, t) in v.thrusters.iter().enumerate() {
        if t.jets != jets_in_group(g) {
            return Err(SimError::Invalid(format!(
                "thruster group {} has {} jets; the jet logic expects {}",
                t.name,
                t.jets,
                jets_in_group(g)
            )));
        }
    }
    let ctrl = controller_ss(design, opts.flex_filters);
    let (rows, mix) = interconnect_parts(&plant, &ctrl);
    let p = &plant.ss;
    let (n, nu, nc) = (p.nx(), p.nu(), ctrl.nx());
    let nj = v.thrusters.len();
    let ns = v.surfaces.len();
    let u_gust = p
        .input("gust_ft_s")
        .ok_or_else(|| SimError::Invalid("the plant has no gust input".into()))?;
    let out_row = |name: &str| {
        p.output(name)
            .ok_or_else(|| SimError::Invalid(format!("the plant has no output `{name}`")))
    };
    let ps_row = out_row("p_stab")?;
    let imu = ctrl
        .state("mu")
        .ok_or_else(|| SimError::Invalid("the controller has no μ state".into()))?;
    let i_alpha_in = 3; // CONTROLLER_INPUTS[3] = alpha_est

    // Plant augmented with the truth roll angle about V, μ = ∫p_stab.
    let nx = n + 1;
    let a_p = Mat::from_fn(nx, nx, |i, j| match (i < n, j < n) {
        (true, true) => p.a[(i, j)],
        (false, true) => p.c[(ps_row, j)],
        _ => 0.0,
    });
    let b_p = Mat::from_fn(
        nx,
        nu,
        |i, j| {
            if i < n {
                p.b[(i, j)]
            } else {
                p.d[(ps_row, j)]
            }
        },
    );
    let cm = Mat::from_fn(
        rows.len(),
        nx,
        |i, j| {
            if j < n {
                p.c[(rows[i], j)]
            } else {
                0.0
            }
        },
    );
    let dm = Mat::from_fn(rows.len(), nu, |i, j| p.d[(rows[i], j)]);
    // Closed aero loops only; the RCS columns are replaced by the jet logic.
    let aero_closed = matches!(opts.config, Config::AeroOnly | Config::Blended);
    let rcs_closed = matches!(opts.config, Config::RcsOnly | Config::Blended);
    let ms = Mat::from_fn(nu, 7, |i, j| {
        if j >= 4 && aero_closed {
            mix[(i, j)]
        } else {
            0.0
        }
    });
    // Command inputs of the controller: α_c (as −alpha_est) and μ_c (as −μ).
    let bk_r = Mat::from_fn(nc, 2, |i, j| {
        if j == 0 {
            -ctrl.b[(i, i_alpha_in)]
        } else {
            0.0
        }
    });
    let dk_r = Mat::from_fn(7, 2, |i, j| {
        if j == 0 {
            -ctrl.d[(i, i_alpha_in)]
        } else {
            -ctrl.c[(i, imu)]
        }
    });

    // Plant outputs logged (name, row, scale, column name).
    let mut plant_logs: Vec<(usize, f64, String)> = Vec::new();
    for (name, scale, col) in [
        ("alpha", 1.0 / DEG, "alpha_deg"),
        ("beta", 1.0 / DEG, "beta_deg"),
        ("p", 1.0 / DEG, "p_deg_s"),
        ("q", 1.0 / DEG, "q_deg_s"),
        ("r", 1.0 / DEG, "r_deg_s"),
        ("p_stab", 1.0 / DEG, "p_stab_deg_s"),
        ("r_stab", 1.0 / DEG, "r_stab_deg_s"),
        ("phi", 1.0 / DEG, "phi_deg"),
        ("theta", 1.0 / DEG, "theta_deg"),
        ("nz_g", 1.0, "nz_g"),
        ("v", 1.0, "v_ft_s"),
        ("h", 1.0, "h_ft"),
    ] {
        plant_logs.push((out_row(name)?, scale, col.to_string()));
    }
    for s in &v.surfaces {
        plant_logs.push((
            out_row(&format!("delta_{}", s.name))?,
            1.0 / DEG,
            format!("delta_{}_deg", s.name),
        ));
    }

    let mut names: Vec<String> = vec!["time_s".into()];
    names.extend(plant_logs.iter().map(|(_, _, c)| c.clone()));
    names.extend(
        [
            "mu_deg",
            "mu_ctrl_deg",
            "alpha_cmd_deg",
            "mu_cmd_deg",
            "gust_ft_s",
        ]
        .map(String::from),
    );
    names.extend(ALL_LOOPS.iter().map(|l| format!("demand_{}", l.name())));
    names.push("rcs_demand_norm".into());
    names.extend(v.thrusters.iter().map(|t| format!("jets_{}", t.name)));
    names.extend(["jets_rear", "jets_front", "jets_total"].map(String::from));
    names.extend(
        v.surfaces
            .iter()
            .map(|s| format!("delta_cmd_{}_deg", s.name)),
    );
    let mut log = Log {
        columns: vec![Vec::new(); names.len()],
        names,
    };

    let mut jets = Jets {
        sel,
        pwm,
        on_s: [[0.0; MAX_JETS_PER_GROUP]; GROUP_COUNT],
        period_start: 0.0,
        activity: RcsActivity::default(),
        measure_from_s: opts.measure_from_s,
    };
    let steps = (opts.duration_s / dt).round() as usize;
    let mut thr = vec![0.0; nj];
    let mut jet_acc = vec![0.0; nj];
    let mut acc_steps = 0usize;
    let mut row: Vec<f64> = Vec::with_capacity(log.columns.len());

    // Pushes one log row from the pieces every mode has.
    #[allow(clippy::too_many_arguments)]
    let emit = |log: &mut Log,
                row: &mut Vec<f64>,
                t: f64,
                plant_y: &[f64],
                mu_true: f64,
                mu_ctrl: f64,
                demands: &[f64],
                surf_cmd: &[f64],
                jet_levels: &[f64]| {
        row.clear();
        row.push(t);
        row.extend(plant_y.iter().zip(&plant_logs).map(|(y, (_, s, _))| y * s));
        row.push(mu_true / DEG);
        row.push(mu_ctrl / DEG);
        row.push(scenario.alpha_cmd_rad.at(t) / DEG);
        row.push(scenario.mu_cmd_rad.at(t) / DEG);
        row.push(scenario.gust_ft_s.at(t));
        row.extend_from_slice(&demands[..7]);
        row.push((demands[0].powi(2) + demands[1].powi(2) + demands[2].powi(2)).sqrt());
        row.extend_from_slice(jet_levels);
        let rear: f64 = jet_levels[..nj.min(6)].iter().sum();
        let total: f64 = jet_levels.iter().sum();
        row.extend([rear, total - rear, total]);
        row.extend(surf_cmd.iter().map(|d| d / DEG));
        log.push(row);
    };
    let jet_levels = |thr: &[f64], acc: &[f64], k: usize| -> Vec<f64> {
        (0..nj)
            .map(|g| {
                let n = jets_in_group(g) as f64;
                if k > 0 {
                    acc[g] / k as f64 * n
                } else {
                    thr[g] * n
                }
            })
            .collect()
    };

    let init = |x: &mut dyn FnMut(usize, f64)| -> Result<(), SimError> {
        for (name, val) in &scenario.initial {
            let i = p.state(name).ok_or_else(|| {
                SimError::Invalid(format!("the plant has no state `{name}` to initialise"))
            })?;
            x(i, *val);
        }
        Ok(())
    };

    let total_states;
    let mode = match (&opts.sampled, sample_steps) {
        (Some(z), _) => Mode::Z(Box::new(SampledController::new(&ctrl, design, z, dt)?)),
        (None, Some(k)) => Mode::Sampled(k),
        (None, None) => Mode::Continuous,
    };
    match mode {
        Mode::Continuous => {
            // One linear system: [x; μ_true; xc] driven by w = [throttles, gust, α_c, μ_c].
            let nw = nj + 3;
            let e = Mat::from_fn(nu, nw, |i, j| {
                if (j < nj && i == j) || (j == nj && i == u_gust) {
                    1.0
                } else {
                    0.0
                }
            });
            let rw = Mat::from_fn(2, nw, |i, j| if j == nj + 1 + i { 1.0 } else { 0.0 });
            let g = (Mat::<f64>::identity(nu, nu) - &ms * &ctrl.d * &dm)
                .partial_piv_lu()
                .inverse();
            let ux = &g * &ms * &ctrl.d * &cm;
            let uc = &g * &ms * &ctrl.c;
            let uw = &g * (&e + &ms * &dk_r * &rw);
            let yx = &cm + &dm * &ux;
            let yc = &dm * &uc;
            let yw = &dm * &uw;
            let nt = nx + nc;
            let top_x = &a_p + &b_p * &ux;
            let top_c = &b_p * &uc;
            let bot_x = &ctrl.b * &yx;
            let bot_c = &ctrl.a + &ctrl.b * &yc;
            let b_top = &b_p * &uw;
            let b_bot = &ctrl.b * &yw + &bk_r * &rw;
            let a = Mat::from_fn(nt, nt, |i, j| match (i < nx, j < nx) {
                (true, true) => top_x[(i, j)],
                (true, false) => top_c[(i, j - nx)],
                (false, true) => bot_x[(i - nx, j)],
                (false, false) => bot_c[(i - nx, j - nx)],
            });
            let b = Mat::from_fn(nt, nw, |i, j| {
                if i < nx {
                    b_top[(i, j)]
                } else {
                    b_bot[(i - nx, j)]
                }
            });
            // Outputs over [x; xc; w]: demands, logged plant outputs, surface commands.
            let dx = &ctrl.d * &yx;
            let dc = &ctrl.c + &ctrl.d * &yc;
            let dw = &ctrl.d * &yw + &dk_r * &rw;
            let nl = plant_logs.len();
            let mut om = Mat::<f64>::zeros(7 + nl + ns, nt + nw);
            for i in 0..7 {
                for j in 0..nx {
                    om[(i, j)] = dx[(i, j)];
                }
                for j in 0..nc {
                    om[(i, nx + j)] = dc[(i, j)];
                }
                for j in 0..nw {
                    om[(i, nt + j)] = dw[(i, j)];
                }
            }
            for (k, (r, _, _)) in plant_logs.iter().enumerate() {
                let i = 7 + k;
                // y = C x + D u, u = Ux x + Uc xc + Uw w
                for j in 0..nx {
                    let mut acc = if j < n { p.c[(*r, j)] } else { 0.0 };
                    for q in 0..nu {
                        acc += p.d[(*r, q)] * ux[(q, j)];
                    }
                    om[(i, j)] = acc;
                }
                for j in 0..nc {
                    om[(i, nx + j)] = (0..nu).map(|q| p.d[(*r, q)] * uc[(q, j)]).sum();
                }
                for j in 0..nw {
                    om[(i, nt + j)] = (0..nu).map(|q| p.d[(*r, q)] * uw[(q, j)]).sum();
                }
            }
            for k in 0..ns {
                let (i, q) = (7 + nl + k, nj + k);
                for j in 0..nx {
                    om[(i, j)] = ux[(q, j)];
                }
                for j in 0..nc {
                    om[(i, nx + j)] = uc[(q, j)];
                }
                for j in 0..nw {
                    om[(i, nt + j)] = uw[(q, j)];
                }
            }
            let mut st = Stepper::new(a.as_ref(), b.as_ref(), dt);
            let mut outs = OutputMap::new(om);
            init(&mut |i, x| st.set_x(i, x))?;
            total_states = nt;
            let mut w = vec![0.0; nw];
            for k in 0..=steps {
                let t = k as f64 * dt;
                if k % pwm_steps == 0 {
                    let y = outs.eval(&st);
                    let d = [y[0], y[1], y[2], y[3]];
                    if rcs_closed {
                        jets.sample(t, &d);
                    }
                }
                if rcs_closed {
                    jets.throttles(t, dt, &mut thr);
                }
                let tm = t + 0.5 * dt;
                w[..nj].copy_from_slice(&thr);
                w[nj] = scenario.gust_ft_s.at(tm);
                w[nj + 1] = scenario.alpha_cmd_rad.at(tm);
                w[nj + 2] = scenario.mu_cmd_rad.at(tm);
                st.set_u(&w);
                if k % log_steps == 0 {
                    let levels = jet_levels(&thr, &jet_acc, acc_steps);
                    let (mu_t, mu_c) = (st.x_at(n), st.x_at(nx + imu));
                    let y = outs.eval(&st).to_vec();
                    emit(
                        &mut log,
                        &mut row,
                        t,
                        &y[7..7 + nl],
                        mu_t,
                        mu_c,
                        &y[..7],
                        &y[7 + nl..],
                        &levels,
                    );
                    jet_acc.iter_mut().for_each(|a| *a = 0.0);
                    acc_steps = 0;
                }
                if k == steps {
                    break;
                }
                for g in 0..nj {
                    jet_acc[g] += thr[g];
                }
                acc_steps += 1;
                st.step();
            }
        }
        Mode::Sampled(ts_steps) => {
            let ts = ts_steps as f64 * dt;
            let mut st = Stepper::new(a_p.as_ref(), b_p.as_ref(), dt);
            let nl = plant_logs.len();
            // Outputs over [x; u]: measured signals, then logged ones.
            let nm = rows.len();
            let om = Mat::from_fn(nm + nl, nx + nu, |i, j| {
                let r = if i < nm {
                    rows[i]
                } else {
                    plant_logs[i - nm].0
                };
                if j < n {
                    p.c[(r, j)]
                } else if j < nx {
                    0.0
                } else {
                    p.d[(r, j - nx)]
                }
            });
            let mut outs = OutputMap::new(om);
            let bk_all = Mat::from_fn(nc, nm + 2, |i, j| {
                if j < nm {
                    ctrl.b[(i, j)]
                } else {
                    bk_r[(i, j - nm)]
                }
            });
            let mut ctl = Stepper::new(ctrl.a.as_ref(), bk_all.as_ref(), ts);
            init(&mut |i, x| st.set_x(i, x))?;
            total_states = nx + nc;
            let mut u = vec![0.0; nu];
            let mut d = vec![0.0; 7];
            let mut surf = vec![0.0; ns];
            let mut cin = vec![0.0; nm + 2];
            for k in 0..=steps {
                let t = k as f64 * dt;
                if k % ts_steps == 0 {
                    let y = outs.eval(&st);
                    cin[..nm].copy_from_slice(&y[..nm]);
                    cin[nm] = scenario.alpha_cmd_rad.at(t);
                    cin[nm + 1] = scenario.mu_cmd_rad.at(t);
                    for (i, di) in d.iter_mut().enumerate() {
                        let mut acc: f64 = (0..nc).map(|j| ctrl.c[(i, j)] * ctl.x_at(j)).sum();
                        acc += (0..nm).map(|j| ctrl.d[(i, j)] * cin[j]).sum::<f64>();
                        acc += dk_r[(i, 0)] * cin[nm] + dk_r[(i, 1)] * cin[nm + 1];
                        *di = acc;
                    }
                    for (s, cmd) in surf.iter_mut().enumerate() {
                        *cmd = (4..7).map(|j| ms[(nj + s, j)] * d[j]).sum();
                    }
                    ctl.set_u(&cin);
                    ctl.step();
                }
                if k % pwm_steps == 0 && rcs_closed {
                    jets.sample(t, &[d[0], d[1], d[2], d[3]]);
                }
                if rcs_closed {
                    jets.throttles(t, dt, &mut thr);
                }
                u[..nj].copy_from_slice(&thr);
                u[nj..nj + ns].copy_from_slice(&surf);
                u[u_gust] = scenario.gust_ft_s.at(t + 0.5 * dt);
                st.set_u(&u);
                if k % log_steps == 0 {
                    let levels = jet_levels(&thr, &jet_acc, acc_steps);
                    let mu_t = st.x_at(n);
                    let y = outs.eval(&st).to_vec();
                    emit(
                        &mut log,
                        &mut row,
                        t,
                        &y[nm..],
                        mu_t,
                        ctl.x_at(imu),
                        &d,
                        &surf,
                        &levels,
                    );
                    jet_acc.iter_mut().for_each(|a| *a = 0.0);
                    acc_steps = 0;
                }
                if k == steps {
                    break;
                }
                for g in 0..nj {
                    jet_acc[g] += thr[g];
                }
                acc_steps += 1;
                st.step();
            }
        }
        Mode::Z(mut zc) => {
            let ts_steps = zc.sample_steps;
            let delay0 = zc.delay_steps == 0;
            let mut st = Stepper::new(a_p.as_ref(), b_p.as_ref(), dt);
            let nl = plant_logs.len();
            let nm = rows.len();
            // With τ_c = 0 the demand computed from a sample reaches the plant at that very
            // instant: a direct feedthrough from a closed path back to a measured signal
            // would be an algebraic loop (through the jet logic too). The full model has none;
            // the rigid model's accel_z has one (surfaces and jets act on Nz directly).
            if delay0 {
                let mut worst: f64 = 0.0;
                for i in 0..nm {
                    if rcs_closed {
                        for j in 0..nj {
                            worst = worst.max(dm[(i, j)].abs());
                        }
                    }
                    for j in 0..7 {
                        let via: f64 = (0..nu).map(|q| dm[(i, q)] * ms[(q, j)]).sum();
                        worst = worst.max(via.abs());
                    }
                }
                if worst > 1e-9 {
                    return Err(SimError::Invalid(format!(
                        "a computational delay of 0 s with this plant's direct feedthrough (up to {worst:.3} from a closed loop's input to a measured signal) is an algebraic loop the sampled controller cannot compute; give a delay of at least one integration step ({dt} s)"
                    )));
                }
            }
            // Outputs over [x; u]: measured signals, then logged ones.
            let om = Mat::from_fn(nm + nl, nx + nu, |i, j| {
                let r = if i < nm {
                    rows[i]
                } else {
                    plant_logs[i - nm].0
                };
                if j < n {
                    p.c[(r, j)]
                } else if j < nx {
                    0.0
                } else {
                    p.d[(r, j - nx)]
                }
            });
            let mut outs = OutputMap::new(om);
            init(&mut |i, x| st.set_x(i, x))?;
            total_states = nx + zc.states();
            let mut u = vec![0.0; nu];
            // `computed`: the controller's latest demands; `applied`: those at the plant.
            let mut computed = [0.0; 7];
            let mut applied = [0.0; 7];
            let mut surf = vec![0.0; ns];
            let set_surf = |surf: &mut [f64], v: &[f64; 7]| {
                for (s, cmd) in surf.iter_mut().enumerate() {
                    *cmd = (4..7).map(|j| ms[(nj + s, j)] * v[j]).sum();
                }
            };
            for k in 0..=steps {
                let t = k as f64 * dt;
                let sample = k % ts_steps == 0;
                let mut arrived = false;
                if let Some(v) = zc.arrived(k) {
                    applied = v;
                    set_surf(&mut surf, &applied);
                    arrived = true;
                }
                let set_input = |u: &mut Vec<f64>, thr: &[f64], surf: &[f64]| {
                    u[..nj].copy_from_slice(thr);
                    u[nj..nj + ns].copy_from_slice(surf);
                    u[u_gust] = scenario.gust_ft_s.at(t + 0.5 * dt);
                };
                // The sample reads the input held at its instant. With τ_c = 0 that is the
                // demand it computes, which the closed paths do not feed through (checked
                // above), so read first and apply at once; otherwise the input is known.
                let take_sample =
                    |zc: &mut SampledController, st: &Stepper, outs: &mut OutputMap| {
                        let y = outs.eval(st);
                        zc.sample(
                            k,
                            &y[..nm],
                            scenario.alpha_cmd_rad.at(t),
                            scenario.mu_cmd_rad.at(t),
                        )
                    };
                if sample && delay0 {
                    set_input(&mut u, &thr, &surf);
                    st.set_u(&u);
                    computed = take_sample(&mut zc, &st, &mut outs);
                    if let Some(v) = zc.arrived(k) {
                        applied = v;
                        set_surf(&mut surf, &applied);
                        arrived = true;
                    }
                }
                // The PWMs sample the demand held at the plant at their period starts: when it
                // arrives (tied to the sampling; the first period starts at t = 0), or at their
                // own period.
                let period_start = if opts.tied_modulators {
                    arrived || k == 0
                } else {
                    k % pwm_steps == 0
                };
                if period_start && rcs_closed {
                    jets.sample(t, &[applied[0], applied[1], applied[2], applied[3]]);
                }
                if rcs_closed {
                    jets.throttles(t, dt, &mut thr);
                }
                set_input(&mut u, &thr, &surf);
                st.set_u(&u);
                if sample && !delay0 {
                    computed = take_sample(&mut zc, &st, &mut outs);
                }
                if k % log_steps == 0 {
                    let levels = jet_levels(&thr, &jet_acc, acc_steps);
                    let mu_t = st.x_at(n);
                    let y = outs.eval(&st).to_vec();
                    emit(
                        &mut log,
                        &mut row,
                        t,
                        &y[nm..],
                        mu_t,
                        zc.mu(),
                        &computed,
                        &surf,
                        &levels,
                    );
                    jet_acc.iter_mut().for_each(|a| *a = 0.0);
                    acc_steps = 0;
                }
                if k == steps {
                    break;
                }
                for g in 0..nj {
                    jet_acc[g] += thr[g];
                }
                acc_steps += 1;
                st.step();
            }
        }
    }
    let mut activity = jets.activity;
    activity.impulse_lbf_s = activity.jet_seconds * JET_THRUST_LBF;
    let history = TimeHistory {
        names: log.names,
        columns: log.columns,
    };
    let floor = 1e-3 * v.rcs.activation_threshold.max(1e-9);
    let oscillations = ALL_LOOPS
        .iter()
        .filter(|l| l.is_rcs())
        .map(|&lp| {
            let y = history
                .column(&format!("demand_{}", lp.name()))
                .expect("logged");
            LoopOscillation {
                lp,
                oscillation: measure(history.time(), y, opts.measure_from_s, floor),
            }
        })
        .collect();
    Ok(SimResult {
        history,
        oscillations,
        rcs: activity,
        states: total_states,
        steps,
    })
}
