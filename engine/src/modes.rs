//! Naming the open-loop poles of a plant: short period, phugoid, roll, Dutch roll, spiral,
//! heading, flex, actuator, sensor.
//!
//! Each eigenvalue is assigned to the group of states with the largest participation factor
//! p_ki = |v_ki·w_ik| (right eigenvector v, left eigenvector w = row of V⁻¹), which, unlike the
//! eigenvector alone, does not depend on the states' units.

use faer::c64;
use faer::linalg::solvers::DenseSolveCore;

use crate::plant::{idx, Plant};

/// What a pole belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum ModeKind {
    ShortPeriod,
    Phugoid,
    Roll,
    DutchRoll,
    Spiral,
    Heading,
    Flex,
    Actuator,
    Sensor,
}

impl ModeKind {
    pub fn name(self) -> &'static str {
        match self {
            ModeKind::ShortPeriod => "short_period",
            ModeKind::Phugoid => "phugoid",
            ModeKind::Roll => "roll",
            ModeKind::DutchRoll => "dutch_roll",
            ModeKind::Spiral => "spiral",
            ModeKind::Heading => "heading",
            ModeKind::Flex => "flex",
            ModeKind::Actuator => "actuator",
            ModeKind::Sensor => "sensor",
        }
    }
}

/// One classified pole (complex pairs are listed once, with Im ≥ 0).
#[derive(Debug, Clone, PartialEq)]
pub struct NamedPole {
    pub kind: ModeKind,
    pub pole: c64,
    pub wn_rad_s: f64,
    pub zeta: f64,
}

/// Natural frequency and damping ratio of a pole (ζ = 1 for a stable real pole, −1 unstable).
pub fn wn_zeta(p: c64) -> (f64, f64) {
    let wn = p.norm();
    if wn == 0.0 {
        (0.0, 1.0)
    } else {
        (wn, -p.re / wn)
    }
}

/// Classifies every pole of the plant.
pub fn classify_poles(plant: &Plant) -> Result<Vec<NamedPole>, faer::linalg::evd::EvdError> {
    let a = &plant.ss.a;
    let n = a.nrows();
    let evd = a.eigen()?;
    let u = evd.U();
    let s = evd.S();
    let w = u.to_owned().partial_piv_lu().inverse();
    let lay = &plant.layout;
    let mut out = Vec::new();
    for k in 0..n {
        let lam = s[k];
        if lam.im < 0.0 {
            continue;
        }
        let part = |i: usize| (u[(i, k)] * w[(k, i)]).norm();
        let sum = |r: std::ops::Range<usize>| r.map(part).sum::<f64>();
        // Short period: α and q move, θ follows; phugoid: θ, V and h trade energy at nearly
        // constant α (at low q̄ the altitude–density coupling dominates it).
        let lon = part(idx::Q) + part(idx::ALPHA);
        let phug = part(idx::THETA) + part(idx::V) + part(idx::H);
        let lat = [idx::P, idx::R, idx::PHI, idx::BETA]
            .iter()
            .map(|&i| part(i))
            .sum::<f64>();
        let psi = part(idx::PSI);
        let groups = [
            (lon + phug + lat + psi, None),
            (sum(lay.flex.clone()), Some(ModeKind::Flex)),
            (sum(lay.actuators.clone()), Some(ModeKind::Actuator)),
            (sum(lay.sensors.clone()), Some(ModeKind::Sensor)),
        ];
        let best = groups
            .iter()
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .expect("non-empty");
        let kind = match best.1 {
            Some(k) => k,
            None => {
                let m = [lon, phug, lat, psi].into_iter().fold(0.0, f64::max);
                if m == psi {
                    ModeKind::Heading
                } else if m == lon {
                    ModeKind::ShortPeriod
                } else if m == phug {
                    ModeKind::Phugoid
                } else if lam.im > 0.0 {
                    ModeKind::DutchRoll
                } else {
                    // Real lateral pole: roll subsidence if roll rate dominates, else spiral.
                    if part(idx::P) >= part(idx::PHI) {
                        ModeKind::Roll
                    } else {
                        ModeKind::Spiral
                    }
                }
            }
        };
        let (wn, zeta) = wn_zeta(lam);
        out.push(NamedPole {
            kind,
            pole: lam,
            wn_rad_s: wn,
            zeta,
        });
    }
    out.sort_by(|a, b| a.kind.cmp(&b.kind).then(a.wn_rad_s.total_cmp(&b.wn_rad_s)));
    Ok(out)
}
