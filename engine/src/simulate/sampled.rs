//! The sampled-data controller of the z-domain model, run in time.
//!
//! Everything here is the z analysis's model ([`crate::zdomain`]) taken literally: every T the
//! controller reads the plant's outputs (the estimate rows through `estimate_delay_samples`
//! z⁻¹), advances its Tustin discretisation ([`controller_steps`], [`discretise_controller`],
//! the same matrices as [`crate::zdomain::DiscreteCaseModel`]) and computes its seven demands;
//! a demand computed at kT reaches the plant at kT + τ_c and is held there until the next one
//! arrives, T later. The plant and the jets are advanced by the caller's fine step h, which
//! must divide T and the fraction of τ_c, so the demand changes on a step boundary.

use std::collections::VecDeque;

use faer::linalg::solvers::DenseSolveCore;
use faer::Mat;

use super::discrete::Stepper;
use super::SimError;
use crate::control::Design;
use crate::ss::StateSpace;
use crate::zdomain::{controller_steps, discretise_controller, SampledOptions, ESTIMATED_SIGNALS};

/// Demands of one sample: roll, pitch, yaw, Nz (RCS), roll, pitch, yaw (aero).
pub(crate) type Demands = [f64; 7];

/// The sampled controller, its estimate delays and the computational-delay line.
pub(crate) struct SampledController {
    /// Tustin state update w⁺ = A_d w + B_d u.
    update: Stepper,
    /// Demand equation v = C_d w + D_d u − C[:, μ]·μ_c.
    cd: Mat<f64>,
    dd: Mat<f64>,
    mu_cmd: Vec<f64>,
    /// The controller's input index of alpha_est (α − α_c replaces α).
    alpha_in: usize,
    /// Per estimated input: its index and the raw samples of the last n samples (oldest first).
    estimates: Vec<(usize, VecDeque<f64>)>,
    /// Row μ of E⁻¹ and of ½E⁻¹HB: the Tustin state's trapezoidal estimate of the continuous
    /// μ, ξ̂ = E⁻¹(w + ½HB u), logged as the controller's μ.
    mu_w: Vec<f64>,
    mu_u: Vec<f64>,
    mu_hat: f64,
    /// Demands computed but not yet at the plant: (step at which they arrive, demands).
    pending: VecDeque<(usize, Demands)>,
    /// Steps per sample and from computation to arrival (τ_c / h).
    pub sample_steps: usize,
    pub delay_steps: usize,
    u: Vec<f64>,
}

impl SampledController {
    /// `ctrl` discretised as the z analysis does it, for a plant stepped every `dt`.
    pub fn new(
        ctrl: &StateSpace,
        design: &Design,
        z: &SampledOptions,
        dt: f64,
    ) -> Result<SampledController, SimError> {
        let invalid = |e: crate::zdomain::ZError| SimError::Invalid(e.to_string());
        z.validate().map_err(invalid)?;
        let t = z.sample_period_s;
        let sample_steps = super::whole_steps("the sampling period T", t, dt)?;
        // τ_c = d·T + f: the whole samples are whole steps already; the fraction must be too,
        // or the demand would change inside a step.
        let (d, f) = z.input_delay_split();
        let f_steps = if f > 0.0 {
            let k = (f / dt).round();
            if (k * dt - f).abs() > 1e-9 * f.max(dt) {
                return Err(SimError::Invalid(format!(
                    "the computational delay τ_c = {} s is {d} whole samples of T = {t} s and a fractional part f = {f:.9} s, which must be a whole number of integration steps ({dt} s) so that the demand changes on a step boundary",
                    z.input_delay_s
                )));
            }
            k as usize
        } else {
            0
        };
        let h = controller_steps(ctrl, design.filter.notch_rad_s, t).map_err(invalid)?;
        let k = discretise_controller(ctrl, &h, t).ss;
        let imu = ctrl
            .state("mu")
            .ok_or_else(|| SimError::Invalid("the controller has no μ state".into()))?;
        let alpha_in = ctrl
            .inputs
            .iter()
            .position(|n| n == "alpha_est")
            .ok_or_else(|| SimError::Invalid("the controller reads no alpha_est".into()))?;
        let estimates = ctrl
            .inputs
            .iter()
            .enumerate()
            .filter(|(_, n)| ESTIMATED_SIGNALS.contains(&n.as_str()))
            .map(|(i, _)| (i, VecDeque::from(vec![0.0; z.estimate_delay_samples])))
            .collect();
        let nc = ctrl.nx();
        let e = Mat::from_fn(nc, nc, |i, j| {
            f64::from(u8::from(i == j)) - 0.5 * h[i] * ctrl.a[(i, j)]
        });
        let e_inv = e.partial_piv_lu().inverse();
        let mu_w: Vec<f64> = (0..nc).map(|j| e_inv[(imu, j)]).collect();
        let mu_u: Vec<f64> = (0..ctrl.nu())
            .map(|j| {
                (0..nc)
                    .map(|i| 0.5 * e_inv[(imu, i)] * h[i] * ctrl.b[(i, j)])
                    .sum()
            })
            .collect();
        Ok(SampledController {
            update: Stepper::from_discrete(k.a.as_ref(), k.b.as_ref()),
            mu_cmd: (0..7).map(|i| -ctrl.c[(i, imu)]).collect(),
            cd: k.c,
            dd: k.d,
            alpha_in,
            estimates,
            mu_w,
            mu_u,
            mu_hat: 0.0,
            pending: VecDeque::new(),
            sample_steps,
            delay_steps: d * sample_steps + f_steps,
            u: vec![0.0; ctrl.nu()],
        })
    }

    /// The sample at step `k`: `measured` is the plant's outputs the controller reads at that
    /// instant; returns the demands computed, which reach the plant at step k + delay_steps.
    pub fn sample(&mut self, k: usize, measured: &[f64], alpha_cmd: f64, mu_cmd: f64) -> Demands {
        self.u.copy_from_slice(measured);
        // Each estimate is read through its n-sample delay line (oldest out, newest in).
        for (i, line) in &mut self.estimates {
            if let Some(old) = line.pop_front() {
                line.push_back(self.u[*i]);
                self.u[*i] = old;
            }
        }
        // The command is the controller's, not a measurement: it is not delayed.
        self.u[self.alpha_in] -= alpha_cmd;
        let mut v = [0.0; 7];
        for (i, vi) in v.iter_mut().enumerate() {
            let w: f64 = (0..self.cd.ncols())
                .map(|j| self.cd[(i, j)] * self.update.x_at(j))
                .sum();
            let u: f64 = (0..self.dd.ncols())
                .map(|j| self.dd[(i, j)] * self.u[j])
                .sum();
            *vi = w + u + self.mu_cmd[i] * mu_cmd;
        }
        self.mu_hat = (0..self.mu_w.len())
            .map(|j| self.mu_w[j] * self.update.x_at(j))
            .sum::<f64>()
            + (0..self.u.len())
                .map(|j| self.mu_u[j] * self.u[j])
                .sum::<f64>();
        self.update.set_u(&self.u);
        self.update.step();
        self.pending.push_back((k + self.delay_steps, v));
        v
    }

    /// The latest demands that have reached the plant by step `k` (None: no new arrival).
    pub fn arrived(&mut self, k: usize) -> Option<Demands> {
        let mut last = None;
        while self.pending.front().is_some_and(|(at, _)| *at <= k) {
            last = self.pending.pop_front().map(|(_, v)| v);
        }
        last
    }

    /// The controller's μ (its trapezoidal state estimate at the last sample).
    pub fn mu(&self) -> f64 {
        self.mu_hat
    }

    pub fn states(&self) -> usize {
        self.update.states()
    }
}
