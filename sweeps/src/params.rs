//! Addressable parameters of a [`Vehicle`]: the paths a sweep spec may vary.
//!
//! A path names one number in the units of the vehicle file key it corresponds to
//! (see `engine/VEHICLE.md`): `aero.cm_alpha_per_deg` takes and returns per-degree values
//! and is stored per radian, `flight.alpha_deg` takes degrees, and so on.
//!
//! | path | notes |
//! |---|---|
//! | `flight.{mach, velocity_ft_s, qbar_psf, altitude_ft, alpha_deg, gamma_deg, gravity_ft_s2, density_gradient_slug_ft4}` | |
//! | `mass.{mass_slug, ixx_slug_ft2, iyy_slug_ft2, izz_slug_ft2, ixy_slug_ft2, ixz_slug_ft2, iyz_slug_ft2}` | products of inertia as in the file (they enter the tensor with a minus sign, both entries) |
//! | `geometry.{reference_area_ft2, mean_chord_ft, span_ft}` | |
//! | `aero.<every coefficient key>` | e.g. `aero.cn_beta_per_deg`, `aero.cm_q_per_rad`, `aero.ca0` |
//! | `flex.frequency_scale` | multiplies every modal frequency |
//! | `flex.damping_scale` | *relative*: multiplies every mode's damping of the vehicle it is applied to; its nominal is 1 |
//! | `flex.mode[k].{frequency_rad_s, damping, generalised_mass_slug}` | k is 1-based |
//! | `sensors.{gyro, accelerometer}.{delay_s, bandwidth_hz}`, `sensors.alpha_beta_delay_s`, `sensors.attitude_delay_s` | |
//! | `surface[NAME].{ca,cy,cz,cl,cm,cn}_delta_per_deg`, `surface[NAME].chm_{alpha,beta,delta}_per_deg` | by surface name |
//! | `actuator[NAME].<key>` | every numeric `[[actuator]]` key |
//! | `thruster[NAME].jet_thrust_lb` | |
//! | `sampling.{period_s, computational_delay_s, estimate_delay_samples}` | z domain only; the sample count must be a whole number |

use std::f64::consts::PI;

use disperse_engine::input::suggest;
use disperse_engine::vehicle::{Actuator, Surface, Thruster, Vehicle};

const DEG: f64 = PI / 180.0;

/// A path that does not exist, or a value that cannot be applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{path}: {message}")]
pub struct ParamError {
    /// The path as given.
    pub path: String,
    /// What is wrong.
    pub message: String,
}

fn err(path: &str, message: impl Into<String>) -> ParamError {
    ParamError {
        path: path.to_owned(),
        message: message.into(),
    }
}

/// How a path's value is stored, converted exactly as the vehicle parser converts it.
#[derive(Clone, Copy)]
enum Unit {
    /// Stored as given.
    Same,
    /// Degrees, stored in radians: x·(π/180).
    Deg,
    /// Per degree, stored per radian: x/(π/180).
    PerDeg,
}

impl Unit {
    fn store(self, x: f64) -> f64 {
        match self {
            Unit::Same => x,
            Unit::Deg => x * DEG,
            Unit::PerDeg => x / DEG,
        }
    }
    fn load(self, x: f64) -> f64 {
        match self {
            Unit::Same => x,
            Unit::Deg => x / DEG,
            Unit::PerDeg => x * DEG,
        }
    }
}

/// A field of the vehicle and the unit of its path.
struct Field<T> {
    key: &'static str,
    get: fn(&T) -> f64,
    set: fn(&mut T, f64),
    unit: Unit,
}

macro_rules! fields {
    ($t:ty; $( $key:literal => $($f:ident).+ , $conv:expr );* $(;)?) => {
        &[ $( Field::<$t> {
            key: $key,
            get: |v: &$t| v.$($f).+,
            set: |v: &mut $t, x: f64| v.$($f).+ = x,
            unit: $conv,
        } ),* ]
    };
}

use Unit::{Deg, PerDeg, Same};

static SCALARS: &[Field<Vehicle>] = fields![Vehicle;
    "flight.mach" => flight.mach, Same;
    "flight.velocity_ft_s" => flight.velocity_ft_s, Same;
    "flight.qbar_psf" => flight.qbar_psf, Same;
    "flight.altitude_ft" => flight.altitude_ft, Same;
    "flight.alpha_deg" => flight.alpha_rad, Deg;
    "flight.gamma_deg" => flight.gamma_rad, Deg;
    "flight.gravity_ft_s2" => flight.gravity_ft_s2, Same;
    "flight.density_gradient_slug_ft4" => flight.density_gradient_slug_ft4, Same;
    "mass.mass_slug" => mass.mass_slug, Same;
    "geometry.reference_area_ft2" => geometry.area_ft2, Same;
    "geometry.mean_chord_ft" => geometry.chord_ft, Same;
    "geometry.span_ft" => geometry.span_ft, Same;
    "aero.ca0" => aero.ca0, Same;
    "aero.ca_alpha_per_deg" => aero.ca_alpha, PerDeg;
    "aero.ca_v_per_ft_s" => aero.ca_v, Same;
    "aero.cy0" => aero.cy0, Same;
    "aero.cy_beta_per_deg" => aero.cy_beta, PerDeg;
    "aero.cy_p_per_rad" => aero.cy_p, Same;
    "aero.cy_r_per_rad" => aero.cy_r, Same;
    "aero.cz0" => aero.cz0, Same;
    "aero.cz_alpha_per_deg" => aero.cz_alpha, PerDeg;
    "aero.cz_q_per_rad" => aero.cz_q, Same;
    "aero.cz_v_per_ft_s" => aero.cz_v, Same;
    "aero.cm0" => aero.cm0, Same;
    "aero.cm_alpha_per_deg" => aero.cm_alpha, PerDeg;
    "aero.cm_alphadot_per_rad" => aero.cm_alphadot, Same;
    "aero.cm_q_per_rad" => aero.cm_q, Same;
    "aero.cl_beta_per_deg" => aero.cl_beta, PerDeg;
    "aero.cl_p_per_rad" => aero.cl_p, Same;
    "aero.cl_r_per_rad" => aero.cl_r, Same;
    "aero.cn_beta_per_deg" => aero.cn_beta, PerDeg;
    "aero.cn_p_per_rad" => aero.cn_p, Same;
    "aero.cn_r_per_rad" => aero.cn_r, Same;
    "flex.frequency_scale" => flex.frequency_scale, Same;
    "sensors.gyro.delay_s" => sensors.gyro.delay_s, Same;
    "sensors.gyro.bandwidth_hz" => sensors.gyro.bandwidth_hz, Same;
    "sensors.accelerometer.delay_s" => sensors.accelerometer.delay_s, Same;
    "sensors.accelerometer.bandwidth_hz" => sensors.accelerometer.bandwidth_hz, Same;
    "sensors.alpha_beta_delay_s" => sensors.alpha_beta_delay_s, Same;
    "sensors.attitude_delay_s" => sensors.attitude_delay_s, Same;
    "sampling.period_s" => sampling.period_s, Same;
    "sampling.computational_delay_s" => sampling.computational_delay_s, Same;
];

/// A whole number of samples, stored as an integer.
const ESTIMATE_SAMPLES: &str = "sampling.estimate_delay_samples";

/// Why the sampled-data (z-domain) analysis does not use the value at `path`, if it does not:
/// there the sensors' transport delays are replaced by the sampling's delays.
pub fn z_domain_ignores(path: &str) -> Option<&'static str> {
    (path.starts_with("sensors.") && path.ends_with("delay_s")).then_some(
        "the z-domain model replaces the sensors' transport delays by the computational delay and the estimate z^-1 of [sampling]",
    )
}

/// Why the continuous (s-domain) analysis does not use the value at `path`, if it does not.
pub fn s_domain_ignores(path: &str) -> Option<&'static str> {
    path.starts_with("sampling.").then_some(
        "the flight computer's sampling enters only the z-domain analysis: set domain = \"z\"",
    )
}

/// Why the rigid-body model (no flex, actuator or sensor dynamics; `PlantOptions::rigid`)
/// does not use the value at `path`, if it does not: sweeping it would vary nothing.
pub fn rigid_ignores(path: &str) -> Option<&'static str> {
    if path.starts_with("flex.") {
        Some("the rigid model has no flex modes")
    } else if path.starts_with("sensors.") {
        Some("the rigid model has no sensor dynamics or delays")
    } else if path.starts_with("actuator[") {
        Some("the rigid model has no actuator dynamics")
    } else {
        None
    }
}

/// Inertia tensor entries: (path, row, column, sign of the file value in the tensor).
const INERTIA: &[(&str, usize, usize, f64)] = &[
    ("mass.ixx_slug_ft2", 0, 0, 1.0),
    ("mass.iyy_slug_ft2", 1, 1, 1.0),
    ("mass.izz_slug_ft2", 2, 2, 1.0),
    ("mass.ixy_slug_ft2", 0, 1, -1.0),
    ("mass.ixz_slug_ft2", 0, 2, -1.0),
    ("mass.iyz_slug_ft2", 1, 2, -1.0),
];

const DAMPING_SCALE: &str = "flex.damping_scale";

const MODE_FIELDS: &[&str] = &["frequency_rad_s", "damping", "generalised_mass_slug"];

static SURFACE_FIELDS: &[Field<Surface>] = fields![Surface;
    "ca_delta_per_deg" => ca_delta, PerDeg;
    "cy_delta_per_deg" => cy_delta, PerDeg;
    "cz_delta_per_deg" => cz_delta, PerDeg;
    "cl_delta_per_deg" => cl_delta, PerDeg;
    "cm_delta_per_deg" => cm_delta, PerDeg;
    "cn_delta_per_deg" => cn_delta, PerDeg;
    "chm_alpha_per_deg" => chm_alpha, PerDeg;
    "chm_beta_per_deg" => chm_beta, PerDeg;
    "chm_delta_per_deg" => chm_delta, PerDeg;
];

static ACTUATOR_FIELDS: &[Field<Actuator>] = fields![Actuator;
    "kav_ftlb_per_rad" => kav_ftlb_rad, Same;
    "kact_ft_s_per_ftlb" => kact_ft_s_ftlb, Same;
    "kt_lb_per_ft" => kt_lb_ft, Same;
    "arm_ft" => arm_ft, Same;
    "load_inertia_slug_ft2" => load_inertia_slug_ft2, Same;
    "bearing_damping_ftlb_s" => bearing_damping_ftlb_s, Same;
    "bearing_spring_ftlb_per_rad" => bearing_spring_ftlb_rad, Same;
    "mount_stiffness_lb_per_ft" => mount_stiffness_lb_ft, Same;
    "dpf_time_constant_s" => dpf_time_constant_s, Same;
    "dpf_gain_ftlb_per_lb" => dpf_gain_ftlb_lb, Same;
    "feedback_gain_rad_per_ft" => feedback_gain_rad_ft, Same;
];

static THRUSTER_FIELDS: &[Field<Thruster>] = fields![Thruster;
    "jet_thrust_lb" => jet_thrust_lb, Same;
];

/// The kinds of indexed tables a path may address.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Table {
    Mode,
    Surface,
    Actuator,
    Thruster,
}

impl Table {
    const ALL: [Table; 4] = [
        Table::Mode,
        Table::Surface,
        Table::Actuator,
        Table::Thruster,
    ];

    fn prefix(self) -> &'static str {
        match self {
            Table::Mode => "flex.mode",
            Table::Surface => "surface",
            Table::Actuator => "actuator",
            Table::Thruster => "thruster",
        }
    }

    fn fields(self) -> Vec<&'static str> {
        match self {
            Table::Mode => MODE_FIELDS.to_vec(),
            Table::Surface => SURFACE_FIELDS.iter().map(|f| f.key).collect(),
            Table::Actuator => ACTUATOR_FIELDS.iter().map(|f| f.key).collect(),
            Table::Thruster => THRUSTER_FIELDS.iter().map(|f| f.key).collect(),
        }
    }

    /// The placeholder shown in the list of path forms.
    fn placeholder(self) -> &'static str {
        match self {
            Table::Mode => "1",
            _ => "NAME",
        }
    }
}

/// The syntactic form of a path, independent of any vehicle.
#[derive(Debug, Clone, PartialEq)]
enum Form {
    Scalar(usize),
    Inertia(usize),
    DampingScale,
    EstimateSamples,
    Indexed {
        table: Table,
        index: String,
        field: usize,
    },
}

/// A parsed parameter path (checked for form, not yet against a vehicle).
#[derive(Debug, Clone, PartialEq)]
pub struct ParamPath {
    text: String,
    form: Form,
}

/// A path resolved against one vehicle: applying it needs no look-ups.
#[derive(Debug, Clone, PartialEq)]
pub struct Resolved {
    text: String,
    target: Target,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Target {
    Scalar(usize),
    Inertia(usize),
    DampingScale,
    EstimateSamples,
    Mode(usize, usize),
    Surface(usize, usize),
    Actuator(usize, usize),
    Thruster(usize, usize),
}

/// Every path form, with `NAME` (or `1` for modes) standing for the table index.
pub fn path_forms() -> Vec<String> {
    let mut out: Vec<String> = SCALARS.iter().map(|f| f.key.to_owned()).collect();
    out.extend(INERTIA.iter().map(|i| i.0.to_owned()));
    out.push(DAMPING_SCALE.to_owned());
    out.push(ESTIMATE_SAMPLES.to_owned());
    for t in Table::ALL {
        for f in t.fields() {
            out.push(format!("{}[{}].{f}", t.prefix(), t.placeholder()));
        }
    }
    out.sort();
    out
}

/// Every concrete path of `vehicle` (modes and table names filled in), sorted.
pub fn paths(vehicle: &Vehicle) -> Vec<String> {
    let mut out: Vec<String> = SCALARS.iter().map(|f| f.key.to_owned()).collect();
    out.extend(INERTIA.iter().map(|i| i.0.to_owned()));
    out.push(DAMPING_SCALE.to_owned());
    out.push(ESTIMATE_SAMPLES.to_owned());
    for t in Table::ALL {
        let names: Vec<String> = match t {
            Table::Mode => (1..=vehicle.flex.modes.len())
                .map(|k| k.to_string())
                .collect(),
            Table::Surface => vehicle.surfaces.iter().map(|s| s.name.clone()).collect(),
            Table::Actuator => vehicle.actuators.iter().map(|s| s.name.clone()).collect(),
            Table::Thruster => vehicle.thrusters.iter().map(|s| s.name.clone()).collect(),
        };
        for n in &names {
            for f in t.fields() {
                out.push(format!("{}[{n}].{f}", t.prefix()));
            }
        }
    }
    out.sort();
    out
}

/// Splits `prefix[index].field`.
fn split_indexed(path: &str) -> Option<(&str, &str, &str)> {
    let open = path.find('[')?;
    let close = open + path[open..].find(']')?;
    let rest = path[close + 1..].strip_prefix('.')?;
    Some((&path[..open], &path[open + 1..close], rest))
}

impl ParamPath {
    /// Parses a path; an unknown one is an error with the nearest known form suggested.
    pub fn parse(path: &str) -> Result<ParamPath, ParamError> {
        let form = Self::form(path).ok_or_else(|| {
            let hint = Self::suggestion(path)
                .map(|s| format!(" (did you mean `{s}`?)"))
                .unwrap_or_default();
            err(path, format!("unknown parameter path{hint}"))
        })?;
        if let Form::Indexed {
            table: Table::Mode,
            index,
            ..
        } = &form
        {
            match index.parse::<usize>() {
                Ok(k) if k >= 1 => {}
                _ => {
                    return Err(err(
                        path,
                        format!(
                        "mode index `{index}` must be an integer ≥ 1 (modes are numbered from 1)"
                    ),
                    ))
                }
            }
        }
        Ok(ParamPath {
            text: path.to_owned(),
            form,
        })
    }

    fn form(path: &str) -> Option<Form> {
        if let Some(i) = SCALARS.iter().position(|f| f.key == path) {
            return Some(Form::Scalar(i));
        }
        if let Some(i) = INERTIA.iter().position(|f| f.0 == path) {
            return Some(Form::Inertia(i));
        }
        if path == DAMPING_SCALE {
            return Some(Form::DampingScale);
        }
        if path == ESTIMATE_SAMPLES {
            return Some(Form::EstimateSamples);
        }
        let (prefix, index, field) = split_indexed(path)?;
        let table = Table::ALL.into_iter().find(|t| t.prefix() == prefix)?;
        let field = table.fields().iter().position(|f| *f == field)?;
        if index.is_empty() {
            return None;
        }
        Some(Form::Indexed {
            table,
            index: index.to_owned(),
            field,
        })
    }

    /// The nearest known form, keeping the index the user wrote.
    fn suggestion(path: &str) -> Option<String> {
        let forms = path_forms();
        if let Some((prefix, index, field)) = split_indexed(path) {
            let mut templated = Vec::new();
            for t in Table::ALL {
                for f in t.fields() {
                    templated.push((format!("{}[].{f}", t.prefix()), t, f));
                }
            }
            let probe = format!("{prefix}[].{field}");
            let best = suggest(&probe, templated.iter().map(|(s, _, _)| s.as_str()))?;
            let (_, t, f) = templated.iter().find(|(s, _, _)| s == best)?;
            let index = if index.is_empty() {
                t.placeholder()
            } else {
                index
            };
            return Some(format!("{}[{index}].{f}", t.prefix()));
        }
        suggest(path, forms.iter().map(String::as_str))
            .or_else(|| {
                // A key given without its unit suffix, e.g. `aero.cn_beta`.
                let stem = format!("{path}_");
                forms
                    .iter()
                    .map(String::as_str)
                    .find(|f| f.starts_with(&stem))
            })
            .map(str::to_owned)
    }

    /// The path as written.
    pub fn as_str(&self) -> &str {
        &self.text
    }

    /// Checks the path against `vehicle` (mode count, surface/actuator/thruster names).
    pub fn resolve(&self, vehicle: &Vehicle) -> Result<Resolved, ParamError> {
        let target = match &self.form {
            Form::Scalar(i) => Target::Scalar(*i),
            Form::Inertia(i) => Target::Inertia(*i),
            Form::DampingScale => Target::DampingScale,
            Form::EstimateSamples => Target::EstimateSamples,
            Form::Indexed {
                table,
                index,
                field,
            } => {
                let find = |names: Vec<&str>, what: &str| {
                    names.iter().position(|n| n == index).ok_or_else(|| {
                        let hint = suggest(index, names.iter().copied())
                            .map(|s| format!(" (did you mean `{}[{s}]`?)", table.prefix()))
                            .unwrap_or_default();
                        err(
                            &self.text,
                            format!(
                                "the vehicle has no {what} named `{index}`{hint}; it has {}",
                                names.join(", ")
                            ),
                        )
                    })
                };
                match table {
                    Table::Mode => {
                        let k: usize = index.parse().expect("checked by parse");
                        let n = vehicle.flex.modes.len();
                        if k > n {
                            return Err(err(
                                &self.text,
                                format!("mode {k} does not exist: the vehicle has {n} flex modes"),
                            ));
                        }
                        Target::Mode(k - 1, *field)
                    }
                    Table::Surface => Target::Surface(
                        find(
                            vehicle.surfaces.iter().map(|s| s.name.as_str()).collect(),
                            "surface",
                        )?,
                        *field,
                    ),
                    Table::Actuator => Target::Actuator(
                        find(
                            vehicle.actuators.iter().map(|s| s.name.as_str()).collect(),
                            "actuator",
                        )?,
                        *field,
                    ),
                    Table::Thruster => Target::Thruster(
                        find(
                            vehicle.thrusters.iter().map(|s| s.name.as_str()).collect(),
                            "thruster",
                        )?,
                        *field,
                    ),
                }
            }
        };
        Ok(Resolved {
            text: self.text.clone(),
            target,
        })
    }
}

impl Resolved {
    /// The path as written.
    pub fn as_str(&self) -> &str {
        &self.text
    }

    /// Whether applying this path scales the vehicle it is applied to (`flex.damping_scale`)
    /// rather than setting a value: such paths are applied after all others.
    pub fn is_relative(&self) -> bool {
        self.target == Target::DampingScale
    }

    /// The current value in the path's units. The vehicle must be the one the path was
    /// resolved against (or have the same tables).
    pub fn nominal(&self, v: &Vehicle) -> f64 {
        match self.target {
            Target::Scalar(i) => SCALARS[i].unit.load((SCALARS[i].get)(v)),
            Target::Inertia(i) => {
                let (_, r, c, sign) = INERTIA[i];
                sign * v.mass.inertia[r][c]
            }
            Target::DampingScale => 1.0,
            Target::EstimateSamples => v.sampling.estimate_delay_samples as f64,
            Target::Mode(m, f) => {
                let mode = &v.flex.modes[m];
                [
                    mode.frequency_rad_s,
                    mode.damping,
                    mode.generalised_mass_slug,
                ][f]
            }
            Target::Surface(s, f) => {
                let fd = &SURFACE_FIELDS[f];
                fd.unit.load((fd.get)(&v.surfaces[s]))
            }
            Target::Actuator(s, f) => {
                let fd = &ACTUATOR_FIELDS[f];
                fd.unit.load((fd.get)(&v.actuators[s]))
            }
            Target::Thruster(s, f) => {
                let fd = &THRUSTER_FIELDS[f];
                fd.unit.load((fd.get)(&v.thrusters[s]))
            }
        }
    }

    /// Sets the value (in the path's units); a non-finite value is an error.
    pub fn apply(&self, v: &mut Vehicle, value: f64) -> Result<(), ParamError> {
        if !value.is_finite() {
            return Err(err(
                &self.text,
                format!("cannot apply the non-finite value {value}"),
            ));
        }
        match self.target {
            Target::Scalar(i) => (SCALARS[i].set)(v, SCALARS[i].unit.store(value)),
            Target::Inertia(i) => {
                let (_, r, c, sign) = INERTIA[i];
                v.mass.inertia[r][c] = sign * value;
                v.mass.inertia[c][r] = sign * value;
            }
            Target::DampingScale => {
                for m in &mut v.flex.modes {
                    m.damping *= value;
                }
            }
            Target::EstimateSamples => {
                if !(value >= 0.0 && value.fract() == 0.0 && value <= 50.0) {
                    return Err(err(
                        &self.text,
                        format!("expected a whole number of samples, 0 to 50, found {value}"),
                    ));
                }
                v.sampling.estimate_delay_samples = value as usize;
            }
            Target::Mode(m, f) => {
                let mode = &mut v.flex.modes[m];
                *[
                    &mut mode.frequency_rad_s,
                    &mut mode.damping,
                    &mut mode.generalised_mass_slug,
                ][f] = value;
            }
            Target::Surface(s, f) => {
                let fd = &SURFACE_FIELDS[f];
                (fd.set)(&mut v.surfaces[s], fd.unit.store(value))
            }
            Target::Actuator(s, f) => {
                let fd = &ACTUATOR_FIELDS[f];
                (fd.set)(&mut v.actuators[s], fd.unit.store(value))
            }
            Target::Thruster(s, f) => {
                let fd = &THRUSTER_FIELDS[f];
                (fd.set)(&mut v.thrusters[s], fd.unit.store(value))
            }
        }
        Ok(())
    }
}

/// The current value of `path` in its units (e.g. per degree for `aero.cm_alpha_per_deg`).
pub fn nominal(vehicle: &Vehicle, path: &str) -> Result<f64, ParamError> {
    Ok(ParamPath::parse(path)?.resolve(vehicle)?.nominal(vehicle))
}

/// Sets `path` to `value` (in the path's units). `flex.damping_scale` multiplies every
/// mode's damping of `vehicle` by `value`.
pub fn apply(vehicle: &mut Vehicle, path: &str, value: f64) -> Result<(), ParamError> {
    let r = ParamPath::parse(path)?.resolve(vehicle)?;
    r.apply(vehicle, value)
}

/// The values a parameter can physically take, as the vehicle parser requires them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Domain {
    /// Greater than 0: masses, moments of inertia, frequencies, bandwidths, dynamic
    /// pressure, speeds, lengths, areas, scale factors, time constants, sample periods.
    Positive,
    /// ≥ 0: delays, damping ratios, thrust.
    NonNegative,
}

impl Domain {
    pub fn contains(self, x: f64) -> bool {
        match self {
            Domain::Positive => x > 0.0,
            Domain::NonNegative => x >= 0.0,
        }
    }

    pub fn describe(self) -> &'static str {
        match self {
            Domain::Positive => "> 0",
            Domain::NonNegative => "≥ 0",
        }
    }
}

/// The physical domain of a parameter path, where it has one (aerodynamic coefficients,
/// angles and products of inertia take any sign).
pub fn domain(path: &str) -> Option<Domain> {
    let key = path.rsplit('.').next().unwrap_or(path);
    const POSITIVE: [&str; 18] = [
        "period_s",
        "mach",
        "velocity_ft_s",
        "qbar_psf",
        "gravity_ft_s2",
        "mass_slug",
        "ixx_slug_ft2",
        "iyy_slug_ft2",
        "izz_slug_ft2",
        "reference_area_ft2",
        "mean_chord_ft",
        "span_ft",
        "frequency_scale",
        "damping_scale",
        "frequency_rad_s",
        "generalised_mass_slug",
        "bandwidth_hz",
        "dpf_time_constant_s",
    ];
    const NON_NEGATIVE: [&str; 8] = [
        "computational_delay_s",
        "estimate_delay_samples",
        "delay_s",
        "alpha_beta_delay_s",
        "attitude_delay_s",
        "damping",
        "jet_thrust_lb",
        "altitude_ft",
    ];
    if POSITIVE.contains(&key) {
        Some(Domain::Positive)
    } else if NON_NEGATIVE.contains(&key) {
        Some(Domain::NonNegative)
    } else {
        None
    }
}
