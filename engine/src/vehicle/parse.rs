//! Vehicle file → [`Vehicle`], with every check that can be made before building a plant.

use super::*;
use crate::input::{Doc, InputError, Tbl};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// Parses and validates a vehicle file. `file` names it in errors.
pub fn parse_vehicle(file: &str, text: &str) -> Result<Vehicle, InputError> {
    parse_vehicle_doc(&Doc::parse(file, text)?)
}

/// Reads a vehicle from an already parsed document (whose provenance record it fills).
pub fn parse_vehicle_doc(doc: &Doc) -> Result<Vehicle, InputError> {
    let root = doc.root();

    let v = root.table("vehicle")?;
    let name = v.str("name")?.to_owned();
    let title = v.opt_str("title")?.unwrap_or(&name).to_owned();
    v.finish(&[])?;

    let flight = flight(&root.table("flight")?)?;
    let mass = mass(&root.table("mass")?)?;
    let geometry = geometry(&root.table("geometry")?)?;
    let aero = aero(&root.table("aero")?)?;

    let actuators = root
        .tables("actuator")?
        .iter()
        .map(actuator)
        .collect::<Result<Vec<_>, _>>()?;
    let flex_t = root.table("flex")?;
    let nodes = flex_nodes(&flex_t)?;

    let surfaces = root
        .tables("surface")?
        .iter()
        .map(|t| surface(t, &actuators, &nodes))
        .collect::<Result<Vec<_>, _>>()?;
    if surfaces.is_empty() {
        return Err(root.error("surface", "a vehicle needs at least one [[surface]]"));
    }
    let thrusters = root
        .tables("thruster")?
        .iter()
        .map(|t| thruster(t, &nodes))
        .collect::<Result<Vec<_>, _>>()?;
    unique_names(&root, "surface", surfaces.iter().map(|s| s.name.as_str()))?;
    unique_names(&root, "thruster", thrusters.iter().map(|s| s.name.as_str()))?;
    unique_names(&root, "actuator", actuators.iter().map(|s| s.name.as_str()))?;

    let sensors = sensors(&root.table("sensors")?, &nodes)?;
    let flex = flex(flex_t, nodes)?;
    let options = options(root.opt_table("options")?)?;
    let gust = match root.opt_table("gust")? {
        Some(g) => {
            let out = Gust {
                azimuth_rad: g.f64_or("azimuth_deg", 0.0)? * DEG,
                elevation_rad: g.f64_or("elevation_deg", 90.0)? * DEG,
            };
            g.finish(&[])?;
            out
        }
        None => Gust {
            azimuth_rad: 0.0,
            elevation_rad: 90.0 * DEG,
        },
    };
    let rcs = rcs(root.opt_table("rcs")?)?;
    let sampling = sampling(root.opt_table("sampling")?)?;
    let controller = controller(&root.table("controller")?)?;
    root.finish(&[])?;

    Ok(Vehicle {
        name,
        title,
        flight,
        mass,
        geometry,
        aero,
        surfaces,
        thrusters,
        sensors,
        actuators,
        flex,
        options,
        gust,
        rcs,
        sampling,
        controller,
    })
}

fn unique_names<'a>(
    root: &Tbl,
    what: &str,
    names: impl Iterator<Item = &'a str>,
) -> Result<(), InputError> {
    let mut seen = std::collections::BTreeSet::new();
    for n in names {
        if !seen.insert(n) {
            return Err(root.error(
                what,
                format!("two {what}s are named `{n}`; names must be unique"),
            ));
        }
    }
    Ok(())
}

fn positive(x: f64) -> bool {
    x > 0.0
}
fn non_negative(x: f64) -> bool {
    x >= 0.0
}

fn flight(t: &Tbl) -> Result<Flight, InputError> {
    let out = Flight {
        mach: t.f64_where("mach", "a Mach number > 0", positive)?,
        velocity_ft_s: t.f64_where("velocity_ft_s", "a speed > 0", positive)?,
        qbar_psf: t.f64_where("qbar_psf", "a dynamic pressure > 0", positive)?,
        altitude_ft: t.f64_where("altitude_ft", "an altitude ≥ 0", non_negative)?,
        alpha_rad: t.f64_where("alpha_deg", "an angle of attack in (-90, 90) deg", |a| {
            a.abs() < 90.0
        })? * DEG,
        beta_rad: t.f64_or_where("beta_deg", 0.0, "a sideslip in (-90, 90) deg", |a| {
            a.abs() < 90.0
        })? * DEG,
        gamma_rad: t.f64_where("gamma_deg", "a flight-path angle in (-90, 90) deg", |a| {
            a.abs() < 90.0
        })? * DEG,
        gravity_ft_s2: t.f64_where("gravity_ft_s2", "g > 0", positive)?,
        earth_radius_ft: t.f64_where("earth_radius_ft", "a radius > 0", positive)?,
        density_gradient_slug_ft4: t.f64_where(
            "density_gradient_slug_ft4",
            "a gradient ≤ 0 (density falls with altitude)",
            |x| x <= 0.0,
        )?,
    };
    if (out.alpha_rad + out.gamma_rad).cos() < 1e-3 {
        return Err(t.error(
            "gamma_deg",
            "θ₀ = α₀ + γ₀ must stay away from ±90 deg (Euler-angle singularity)",
        ));
    }
    t.finish(&[])?;
    Ok(out)
}

fn mass(t: &Tbl) -> Result<Mass, InputError> {
    let m = t.f64_where("mass_slug", "a mass > 0", positive)?;
    let ixx = t.f64_where("ixx_slug_ft2", "a moment of inertia > 0", positive)?;
    let iyy = t.f64_where("iyy_slug_ft2", "a moment of inertia > 0", positive)?;
    let izz = t.f64_where("izz_slug_ft2", "a moment of inertia > 0", positive)?;
    let ixy = t.f64_or("ixy_slug_ft2", 0.0)?;
    let ixz = t.f64_or("ixz_slug_ft2", 0.0)?;
    let iyz = t.f64_or("iyz_slug_ft2", 0.0)?;
    let inertia = [[ixx, -ixy, -ixz], [-ixy, iyy, -iyz], [-ixz, -iyz, izz]];
    // Positive definite iff all leading principal minors are positive (Sylvester).
    let m2 = ixx * iyy - ixy * ixy;
    let det = crate::linalg::det3(&inertia);
    if m2 <= 0.0 || det <= 0.0 {
        let key = if ixz != 0.0 {
            "ixz_slug_ft2"
        } else if ixy != 0.0 {
            "ixy_slug_ft2"
        } else {
            "iyz_slug_ft2"
        };
        return Err(t.error(key, "the inertia tensor is not positive definite (products of inertia too large for the moments)"));
    }
    let out = Mass {
        mass_slug: m,
        inertia,
        cg_ft: t.vec3("cg_ft")?,
    };
    t.finish(&[])?;
    Ok(out)
}

fn geometry(t: &Tbl) -> Result<Geometry, InputError> {
    let out = Geometry {
        area_ft2: t.f64_where("reference_area_ft2", "an area > 0", positive)?,
        chord_ft: t.f64_where("mean_chord_ft", "a chord > 0", positive)?,
        span_ft: t.f64_where("span_ft", "a span > 0", positive)?,
        moment_reference_ft: t.vec3("moment_reference_ft")?,
    };
    t.finish(&[])?;
    Ok(out)
}

fn aero(t: &Tbl) -> Result<Aero, InputError> {
    let deg = |k: &str| t.f64(k).map(|x| x / DEG);
    let or0 = |k: &str| t.f64_or(k, 0.0);
    let out = Aero {
        ca0: t.f64("ca0")?,
        ca_alpha: deg("ca_alpha_per_deg")?,
        ca_v: or0("ca_v_per_ft_s")?,
        cy0: or0("cy0")?,
        cy_beta: deg("cy_beta_per_deg")?,
        cy_p: or0("cy_p_per_rad")?,
        cy_r: or0("cy_r_per_rad")?,
        cz0: t.f64("cz0")?,
        cz_alpha: deg("cz_alpha_per_deg")?,
        cz_q: or0("cz_q_per_rad")?,
        cz_v: or0("cz_v_per_ft_s")?,
        cm0: or0("cm0")?,
        cm_alpha: deg("cm_alpha_per_deg")?,
        cm_alphadot: or0("cm_alphadot_per_rad")?,
        cm_q: or0("cm_q_per_rad")?,
        cl_beta: deg("cl_beta_per_deg")?,
        cl_p: or0("cl_p_per_rad")?,
        cl_r: or0("cl_r_per_rad")?,
        cn_beta: deg("cn_beta_per_deg")?,
        cn_p: or0("cn_p_per_rad")?,
        cn_r: or0("cn_r_per_rad")?,
    };
    t.finish(&[])?;
    Ok(out)
}

fn node_ref(t: &Tbl, nodes: &[Node]) -> Result<String, InputError> {
    let n = t.str("node")?;
    if nodes.iter().any(|x| x.name == n) {
        return Ok(n.to_owned());
    }
    let hint = crate::input::suggest(n, nodes.iter().map(|x| x.name.as_str()))
        .map(|s| format!(" (did you mean `{s}`?)"))
        .unwrap_or_default();
    Err(t.error("node", format!("no [[flex.node]] is named `{n}`{hint}")))
}

fn surface(t: &Tbl, actuators: &[Actuator], nodes: &[Node]) -> Result<Surface, InputError> {
    let act = t.str("actuator")?;
    let actuator = actuators
        .iter()
        .position(|a| a.name == act)
        .ok_or_else(|| {
            let hint = crate::input::suggest(act, actuators.iter().map(|a| a.name.as_str()))
                .map(|s| format!(" (did you mean `{s}`?)"))
                .unwrap_or_default();
            t.error(
                "actuator",
                format!("no [[actuator]] is named `{act}`{hint}"),
            )
        })?;
    let d = |k: &str| t.f64(k).map(|x| x * DEG);
    let per_deg = |k: &str| t.f64(k).map(|x| x / DEG);
    let per_deg_or0 = |k: &str| t.f64_or(k, 0.0).map(|x| x / DEG);
    let out = Surface {
        name: t.str("name")?.to_owned(),
        trim_rad: d("trim_deg")?,
        max_rad: d("max_deg")?,
        min_rad: d("min_deg")?,
        hinge_phi_rad: d("hinge_phi_deg")?,
        hinge_lambda_rad: t.f64_or("hinge_lambda_deg", 0.0)? * DEG,
        mass_slug: t.f64_where("mass_slug", "a mass > 0", positive)?,
        inertia_slug_ft2: t.f64_where("inertia_slug_ft2", "a hinge inertia > 0", positive)?,
        arm_ft: t.f64_where("arm_ft", "a distance ≥ 0", non_negative)?,
        chord_ft: t.f64_where("chord_ft", "a chord > 0", positive)?,
        area_ft2: t.f64_where("area_ft2", "an area > 0", positive)?,
        chm_alpha: per_deg_or0("chm_alpha_per_deg")?,
        chm_beta: per_deg_or0("chm_beta_per_deg")?,
        chm_delta: per_deg_or0("chm_delta_per_deg")?,
        hinge_ft: t.vec3("hinge_ft")?,
        ca_delta: per_deg_or0("ca_delta_per_deg")?,
        cy_delta: per_deg_or0("cy_delta_per_deg")?,
        cz_delta: per_deg_or0("cz_delta_per_deg")?,
        cl_delta: per_deg("cl_delta_per_deg")?,
        cm_delta: per_deg("cm_delta_per_deg")?,
        cn_delta: per_deg("cn_delta_per_deg")?,
        node: node_ref(t, nodes)?,
        actuator,
    };
    if out.max_rad <= 0.0 {
        return Err(t.error(
            "max_deg",
            "the largest positive deflection from trim must be > 0",
        ));
    }
    if out.min_rad >= 0.0 {
        return Err(t.error(
            "min_deg",
            "the largest negative deflection from trim must be < 0",
        ));
    }
    t.finish(&[])?;
    Ok(out)
}

fn thruster(t: &Tbl, nodes: &[Node]) -> Result<Thruster, InputError> {
    let jets = t.usize_or("jets", 0)?;
    if jets == 0 {
        return Err(t.error("jets", "expected the number of jets in the group (≥ 1)"));
    }
    let out = Thruster {
        name: t.str("name")?.to_owned(),
        jets,
        jet_thrust_lb: t.f64_where("jet_thrust_lb", "a thrust > 0", positive)?,
        elevation_rad: t.f64("elevation_deg")? * DEG,
        azimuth_rad: t.f64("azimuth_deg")? * DEG,
        location_ft: t.vec3("location_ft")?,
        node: node_ref(t, nodes)?,
    };
    t.finish(&[])?;
    Ok(out)
}

fn cluster(t: &Tbl, nodes: &[Node]) -> Result<SensorCluster, InputError> {
    let out = SensorCluster {
        location_ft: t.vec3("location_ft")?,
        node: node_ref(t, nodes)?,
        bandwidth_hz: t.f64_where("bandwidth_hz", "a bandwidth > 0", positive)?,
        delay_s: t.f64_where("delay_s", "a delay ≥ 0", non_negative)?,
    };
    t.finish(&[])?;
    Ok(out)
}

fn sensors(t: &Tbl, nodes: &[Node]) -> Result<Sensors, InputError> {
    let pade_order = t.usize_or("pade_order", 2)?;
    if pade_order > 8 {
        return Err(t.error(
            "pade_order",
            format!("expected a Padé order from 0 to 8, found {pade_order}"),
        ));
    }
    let out = Sensors {
        gyro: cluster(&t.table("gyro")?, nodes)?,
        accelerometer: cluster(&t.table("accelerometer")?, nodes)?,
        alpha_beta_delay_s: t.f64_where("alpha_beta_delay_s", "a delay ≥ 0", non_negative)?,
        attitude_delay_s: t.f64_where("attitude_delay_s", "a delay ≥ 0", non_negative)?,
        pade_order,
    };
    t.finish(&[])?;
    Ok(out)
}

fn actuator(t: &Tbl) -> Result<Actuator, InputError> {
    let p = |k: &str| t.f64_where(k, "a value > 0", positive);
    let nn = |k: &str| t.f64_where(k, "a value ≥ 0", non_negative);
    let out = Actuator {
        name: t.str("name")?.to_owned(),
        kav_ftlb_rad: p("kav_ftlb_per_rad")?,
        kact_ft_s_ftlb: p("kact_ft_s_per_ftlb")?,
        kt_lb_ft: p("kt_lb_per_ft")?,
        arm_ft: p("arm_ft")?,
        load_inertia_slug_ft2: p("load_inertia_slug_ft2")?,
        bearing_damping_ftlb_s: nn("bearing_damping_ftlb_s")?,
        bearing_spring_ftlb_rad: nn("bearing_spring_ftlb_per_rad")?,
        mount_stiffness_lb_ft: p("mount_stiffness_lb_per_ft")?,
        dpf_time_constant_s: p("dpf_time_constant_s")?,
        dpf_gain_ftlb_lb: nn("dpf_gain_ftlb_per_lb")?,
        feedback_gain_rad_ft: p("feedback_gain_rad_per_ft")?,
    };
    t.finish(&[])?;
    Ok(out)
}

fn flex_nodes(t: &Tbl) -> Result<Vec<Node>, InputError> {
    let mut nodes = Vec::new();
    for n in t.tables("node")? {
        let node = Node {
            name: n.str("name")?.to_owned(),
            location_ft: n.vec3("location_ft")?,
        };
        if nodes.iter().any(|x: &Node| x.name == node.name) {
            return Err(n.error("name", format!("two nodes are named `{}`", node.name)));
        }
        n.finish(&[])?;
        nodes.push(node);
    }
    Ok(nodes)
}

fn flex(t: Tbl, nodes: Vec<Node>) -> Result<Flex, InputError> {
    let frequency_scale = t.f64_or_where("frequency_scale", 1.0, "a scale > 0", positive)?;
    let default_damping = t.f64_or_where("damping", 0.005, "a damping ratio ≥ 0", non_negative)?;
    let default_mass = t.f64_or_where(
        "generalised_mass_slug",
        1.0,
        "a generalised mass > 0",
        positive,
    )?;
    let rule = t.choice_or("synthetic_shapes", &["scaled-mode-1", "none"], "none")?;
    let mut modes = Vec::new();
    for m in t.tables("mode")? {
        let frequency_rad_s = m.f64_where("frequency_rad_s", "a frequency > 0", positive)?;
        let damping = m.f64_or_where(
            "damping",
            default_damping,
            "a damping ratio ≥ 0",
            non_negative,
        )?;
        let generalised_mass_slug = m.f64_or_where(
            "generalised_mass_slug",
            default_mass,
            "a generalised mass > 0",
            positive,
        )?;
        let shape = match m.opt_table("shape")? {
            Some(s) => {
                let mut shape = vec![[0.0; 6]; nodes.len()];
                for key in s.keys() {
                    let Some(i) = nodes.iter().position(|n| n.name == key) else {
                        let hint =
                            crate::input::suggest(key, nodes.iter().map(|n| n.name.as_str()))
                                .map(|x| format!(" (did you mean `{x}`?)"))
                                .unwrap_or_default();
                        return Err(
                            s.error(key, format!("no [[flex.node]] is named `{key}`{hint}"))
                        );
                    };
                    let v = s.f64_array(key, Some(6))?;
                    shape[i].copy_from_slice(&v);
                }
                s.finish(&[])?;
                Some(shape)
            }
            None => None,
        };
        if let Some(f) = modes.last().map(|x: &Mode| x.frequency_rad_s) {
            if frequency_rad_s < f {
                return Err(m.error(
                    "frequency_rad_s",
                    format!("modes must be in ascending frequency; {frequency_rad_s} follows {f}"),
                ));
            }
        }
        let synthetic = shape.is_none();
        if synthetic && (rule == "none" || modes.is_empty()) {
            return Err(m.error(
                "shape",
                "missing mode shape; give [flex.mode.shape] or set flex.synthetic_shapes = \"scaled-mode-1\" (mode 1 must have a shape)",
            ));
        }
        m.finish(&[])?;
        modes.push(Mode {
            frequency_rad_s,
            damping,
            generalised_mass_slug,
            shape: shape.unwrap_or_default(),
            synthetic,
        });
    }
    t.finish(&["node"])?;
    synthesise_shapes(&nodes, &mut modes);
    Ok(Flex {
        nodes,
        modes,
        frequency_scale,
    })
}

/// Fills the shapes of modes that have none from mode 1, by a fixed deterministic rule
/// (documented in VEHICLE.md): amplitude √(ω₁/ω_k); a sign pattern cos(π(k−1)ξ) along the
/// fuselage (ξ = 0 at the most forward node, 1 at the most aft); odd k keep mode 1's
/// (symmetric) pattern, even k become antisymmetric: lateral displacement and roll/yaw
/// slopes taken from mode 1's vertical ones, vertical ones flipped with the side (sign of y).
pub(crate) fn synthesise_shapes(nodes: &[Node], modes: &mut [Mode]) {
    let Some(first) = modes.first().cloned() else {
        return;
    };
    let xs = nodes.iter().map(|n| n.location_ft[0]);
    let (xmin, xmax) = xs
        .clone()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
    let len = (xmax - xmin).max(1e-9);
    for (idx, mode) in modes.iter_mut().enumerate().skip(1) {
        if !mode.synthetic {
            continue;
        }
        let k = idx + 1;
        let amp = (first.frequency_rad_s / mode.frequency_rad_s).sqrt();
        mode.shape = nodes
            .iter()
            .zip(&first.shape)
            .map(|(n, s1)| {
                let xi = (xmax - n.location_ft[0]) / len;
                let c = amp * (std::f64::consts::PI * (k - 1) as f64 * xi).cos();
                let side = if n.location_ft[1].abs() < 1e-6 {
                    0.0
                } else {
                    n.location_ft[1].signum()
                };
                let [px, py, pz, sx, sy, sz] = *s1;
                if k % 2 == 1 {
                    [c * px, c * py, c * pz, c * sx, c * sy, c * sz]
                } else {
                    [0.0, c * pz, c * side * pz, c * sy, c * side * sy, c * sy]
                }
            })
            .collect();
    }
}

fn options(t: Option<Tbl>) -> Result<ModelOptions, InputError> {
    let mut o = ModelOptions {
        rate_axes: RateAxes::Body,
        turn_coordination: false,
        tail_wags_dog: true,
        flex: true,
        actuators: true,
        sensors: true,
    };
    if let Some(t) = t {
        o.rate_axes = match t.choice_or("rate_axes", &["body", "stability"], "body")? {
            "stability" => RateAxes::Stability,
            _ => RateAxes::Body,
        };
        o.turn_coordination = t.bool_or("turn_coordination", false)?;
        o.tail_wags_dog = t.bool_or("tail_wags_dog", true)?;
        o.flex = t.bool_or("flex", true)?;
        o.actuators = t.bool_or("actuators", true)?;
        o.sensors = t.bool_or("sensors", true)?;
        t.finish(&[])?;
    }
    Ok(o)
}

fn rcs(t: Option<Tbl>) -> Result<RcsLogic, InputError> {
    let mut r = RcsLogic {
        activation_threshold: 0.008,
        pwm_period_s: 0.1,
        pwm_min_on_time_s: 0.01,
    };
    if let Some(t) = t {
        r.activation_threshold = t.f64_or_where(
            "activation_threshold",
            r.activation_threshold,
            "a threshold ≥ 0",
            non_negative,
        )?;
        r.pwm_period_s =
            t.f64_or_where("pwm_period_s", r.pwm_period_s, "a period > 0", positive)?;
        r.pwm_min_on_time_s = t.f64_or_where(
            "pwm_min_on_time_s",
            r.pwm_min_on_time_s,
            "a minimum on-time ≥ 0",
            non_negative,
        )?;
        if r.pwm_min_on_time_s >= r.pwm_period_s {
            return Err(t.error(
                "pwm_min_on_time_s",
                "the minimum on-time must be shorter than the PWM period",
            ));
        }
        t.finish(&[])?;
    }
    Ok(r)
}

/// `[sampling]`; without it, the source's Section 3 values (T = 40 ms, 20 ms computational
/// delay, one extra z⁻¹ on the estimates). The z-domain model's own limits apply
/// (`disperse_engine::zdomain::SampledOptions::validate`).
fn sampling(t: Option<Tbl>) -> Result<Sampling, InputError> {
    let mut s = Sampling {
        period_s: 0.04,
        computational_delay_s: 0.02,
        estimate_delay_samples: 1,
    };
    if let Some(t) = t {
        s.period_s = t.f64_or_where("period_s", s.period_s, "a period in (0, 1] s", |x| {
            x > 0.0 && x <= 1.0
        })?;
        s.computational_delay_s = t.f64_or_where(
            "computational_delay_s",
            s.computational_delay_s,
            "a delay ≥ 0",
            non_negative,
        )?;
        if s.computational_delay_s > 50.0 * s.period_s {
            return Err(t.error(
                "computational_delay_s",
                "more than 50 sample periods: a units mistake?",
            ));
        }
        s.estimate_delay_samples = t.usize_or("estimate_delay_samples", 1)?;
        if s.estimate_delay_samples > 50 {
            return Err(t.error("estimate_delay_samples", "expected 0 to 50 samples"));
        }
        t.finish(&[])?;
    }
    Ok(s)
}

fn weights(t: &Tbl, key: &str, nq: usize, nr: usize) -> Result<LqrWeights, InputError> {
    let w = t.table(key)?;
    let q = w.f64_array("q", Some(nq))?;
    let r = w.f64_array("r", Some(nr))?;
    if q.iter().any(|&x| x < 0.0) {
        return Err(w.error("q", "state weights must be ≥ 0"));
    }
    if r.iter().any(|&x| x <= 0.0) {
        return Err(w.error("r", "control weights must be > 0"));
    }
    w.finish(&[])?;
    Ok(LqrWeights { q, r })
}

fn controller(t: &Tbl) -> Result<ControllerDesign, InputError> {
    let out = ControllerDesign {
        pitch_aero: weights(t, "pitch_aero", 4, 1)?,
        pitch_rcs: weights(t, "pitch_rcs", 4, 2)?,
        lateral_aero: weights(t, "lateral_aero", 5, 2)?,
        lateral_rcs: weights(t, "lateral_rcs", 5, 2)?,
        flex_lowpass_rad_s: t.f64_where("flex_lowpass_rad_s", "a frequency > 0", positive)?,
        flex_lowpass_damping: t.f64_where(
            "flex_lowpass_damping",
            "a damping ratio > 0",
            positive,
        )?,
        flex_notch_rad_s: t.f64_where("flex_notch_rad_s", "a frequency > 0", positive)?,
        flex_notch_width: t.f64_where("flex_notch_width", "a width > 0", positive)?,
        flex_notch_depth: t.f64_where("flex_notch_depth", "a depth in (0, 1]", |x| {
            x > 0.0 && x <= 1.0
        })?,
        nz_integral_gain_aero: t.f64_or("nz_integral_gain_aero", 0.0)?,
        nz_integral_gain_rcs: t.f64_or("nz_integral_gain_rcs", 0.0)?,
    };
    t.finish(&[])?;
    Ok(out)
}
