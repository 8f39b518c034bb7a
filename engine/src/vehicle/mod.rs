//! The vehicle: every number that defines the plant, as read from a vehicle file.
//!
//! Units follow the source (feet, slugs, pounds, seconds). Angles and per-degree
//! coefficients are converted to radians once, when the file is read; nothing downstream
//! sees degrees. The file format is documented key by key in `engine/VEHICLE.md`.

mod builtin;
mod parse;

pub use builtin::{builtin, builtin_names, builtin_text, BUILTIN_SHUTTLE_ENTRY};
pub use parse::{parse_vehicle, parse_vehicle_doc};

/// Flight condition at the linearisation point.
#[derive(Debug, Clone, PartialEq)]
pub struct Flight {
    pub mach: f64,
    pub velocity_ft_s: f64,
    /// Dynamic pressure; it sets the aerodynamic forces (the altitude does not).
    pub qbar_psf: f64,
    pub altitude_ft: f64,
    pub alpha_rad: f64,
    pub beta_rad: f64,
    pub gamma_rad: f64,
    pub gravity_ft_s2: f64,
    pub earth_radius_ft: f64,
    /// ∂ρ/∂h, slug/ft⁴: how q̄ changes with altitude in the phugoid.
    pub density_gradient_slug_ft4: f64,
}

impl Flight {
    /// Pitch attitude θ₀ = α₀ + γ₀ (wings level, β₀ = 0).
    pub fn theta_rad(&self) -> f64 {
        self.alpha_rad + self.gamma_rad
    }
    /// Air density implied by q̄ and V (not by the altitude).
    pub fn density_slug_ft3(&self) -> f64 {
        2.0 * self.qbar_psf / (self.velocity_ft_s * self.velocity_ft_s)
    }
}

/// Mass properties.
#[derive(Debug, Clone, PartialEq)]
pub struct Mass {
    pub mass_slug: f64,
    /// Inertia tensor about the CG, slug·ft², with products of inertia as
    /// I_xz = ∫xz dm entering the tensor as −I_xz (the usual flight-mechanics sign).
    pub inertia: [[f64; 3]; 3],
    pub cg_ft: [f64; 3],
}

/// Aerodynamic reference geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    pub area_ft2: f64,
    pub chord_ft: f64,
    pub span_ft: f64,
    pub moment_reference_ft: [f64; 3],
}

/// Rigid-body aerodynamic coefficients; angle derivatives per radian, rate derivatives per
/// radian of normalised rate (p·b/2V, q·c/2V, r·b/2V), velocity derivatives per ft/s.
/// Axial force acts along −x (`ca`), normal force along +z (`cz`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Aero {
    pub ca0: f64,
    pub ca_alpha: f64,
    pub ca_v: f64,
    pub cy0: f64,
    pub cy_beta: f64,
    pub cy_p: f64,
    pub cy_r: f64,
    pub cz0: f64,
    pub cz_alpha: f64,
    pub cz_q: f64,
    pub cz_v: f64,
    pub cm0: f64,
    pub cm_alpha: f64,
    pub cm_alphadot: f64,
    pub cm_q: f64,
    pub cl_beta: f64,
    pub cl_p: f64,
    pub cl_r: f64,
    pub cn_beta: f64,
    pub cn_p: f64,
    pub cn_r: f64,
}

/// One aerodynamic control surface, its hinge and its aerodynamic effectiveness.
#[derive(Debug, Clone, PartialEq)]
pub struct Surface {
    pub name: String,
    pub trim_rad: f64,
    pub max_rad: f64,
    pub min_rad: f64,
    /// Hinge orientation: rotation about x (φ) and sweep (λ).
    pub hinge_phi_rad: f64,
    pub hinge_lambda_rad: f64,
    pub mass_slug: f64,
    pub inertia_slug_ft2: f64,
    /// Hinge line to surface CG distance.
    pub arm_ft: f64,
    pub chord_ft: f64,
    pub area_ft2: f64,
    pub chm_alpha: f64,
    pub chm_beta: f64,
    pub chm_delta: f64,
    pub hinge_ft: [f64; 3],
    /// Force and moment coefficient derivatives per radian of deflection (axial along −x).
    pub ca_delta: f64,
    pub cy_delta: f64,
    pub cz_delta: f64,
    pub cl_delta: f64,
    pub cm_delta: f64,
    pub cn_delta: f64,
    /// Structural node where the hinge force excites the flex modes.
    pub node: String,
    /// Index into [`Vehicle::actuators`].
    pub actuator: usize,
}

impl Surface {
    /// Unit vector of the hinge line in vehicle axes (x fwd, y right, z down):
    /// the y axis rotated by φ about x, then swept back by λ.
    pub fn hinge_axis(&self) -> [f64; 3] {
        let (sp, cp) = self.hinge_phi_rad.sin_cos();
        let (sl, cl) = self.hinge_lambda_rad.sin_cos();
        [-sl, cl * cp, -cl * sp]
    }
}

/// One RCS thruster group (several jets firing together in one direction).
#[derive(Debug, Clone, PartialEq)]
pub struct Thruster {
    pub name: String,
    pub jets: usize,
    pub jet_thrust_lb: f64,
    /// Mounting angles: elevation (pitch, Dyn) and azimuth (yaw, Dzn).
    pub elevation_rad: f64,
    pub azimuth_rad: f64,
    pub location_ft: [f64; 3],
    pub node: String,
}

impl Thruster {
    /// Full-throttle thrust of the group.
    pub fn max_thrust_lb(&self) -> f64 {
        self.jets as f64 * self.jet_thrust_lb
    }
    /// Thrust direction u = [cos e·cos a, cos e·sin a, −sin e] (e < 0 fires toward +z).
    pub fn direction(&self) -> [f64; 3] {
        let (se, ce) = self.elevation_rad.sin_cos();
        let (sa, ca) = self.azimuth_rad.sin_cos();
        [ce * ca, ce * sa, -se]
    }
}

/// A sensor cluster at one location (three gyros or three accelerometers).
#[derive(Debug, Clone, PartialEq)]
pub struct SensorCluster {
    pub location_ft: [f64; 3],
    pub node: String,
    /// First-order low-pass bandwidth.
    pub bandwidth_hz: f64,
    pub delay_s: f64,
}

/// All sensors.
#[derive(Debug, Clone, PartialEq)]
pub struct Sensors {
    pub gyro: SensorCluster,
    pub accelerometer: SensorCluster,
    /// Navigation estimate delays.
    pub alpha_beta_delay_s: f64,
    pub attitude_delay_s: f64,
    /// Padé order used to turn each delay into states (eigenvalue analyses).
    pub pade_order: usize,
}

impl Sensors {
    /// The longest sensor or estimate delay: a bound on the delay around any loop (each loop
    /// reads its measurements through one sensor chain).
    pub fn max_delay_s(&self) -> f64 {
        self.gyro
            .delay_s
            .max(self.accelerometer.delay_s)
            .max(self.alpha_beta_delay_s)
            .max(self.attitude_delay_s)
    }
}

/// "Hydraulic actuator model (B)": electro-hydraulic servo with ram compliance and
/// differential-pressure feedback. See `plant::actuator` for the equations.
#[derive(Debug, Clone, PartialEq)]
pub struct Actuator {
    pub name: String,
    pub kav_ftlb_rad: f64,
    pub kact_ft_s_ftlb: f64,
    pub kt_lb_ft: f64,
    pub arm_ft: f64,
    pub load_inertia_slug_ft2: f64,
    pub bearing_damping_ftlb_s: f64,
    pub bearing_spring_ftlb_rad: f64,
    pub mount_stiffness_lb_ft: f64,
    pub dpf_time_constant_s: f64,
    pub dpf_gain_ftlb_lb: f64,
    pub feedback_gain_rad_ft: f64,
}

/// A structural node (a place where mode shapes are known).
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    pub name: String,
    pub location_ft: [f64; 3],
}

/// One flexible mode; shape entries are [φx, φy, φz, σx, σy, σz] per node, in vehicle axes
/// (displacement per unit generalised coordinate, slopes in rad/ft).
#[derive(Debug, Clone, PartialEq)]
pub struct Mode {
    pub frequency_rad_s: f64,
    pub damping: f64,
    pub generalised_mass_slug: f64,
    /// One entry per node of [`Flex::nodes`], same order.
    pub shape: Vec<[f64; 6]>,
    /// True where the shape was generated by the synthetic rule, not given in the file.
    pub synthetic: bool,
}

/// Structural flexibility.
#[derive(Debug, Clone, PartialEq)]
pub struct Flex {
    pub nodes: Vec<Node>,
    pub modes: Vec<Mode>,
    /// Multiplies every modal frequency (a sweep parameter).
    pub frequency_scale: f64,
}

impl Flex {
    /// Index of a node by name.
    pub fn node_index(&self, name: &str) -> Option<usize> {
        self.nodes.iter().position(|n| n.name == name)
    }
}

/// Rate outputs: body axes, or stability axes (x along V₀) as used by the lateral design.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RateAxes {
    Body,
    Stability,
}

/// Switches of the plant builder (the flags line of the source's vehicle data).
#[derive(Debug, Clone, PartialEq)]
pub struct ModelOptions {
    pub rate_axes: RateAxes,
    pub turn_coordination: bool,
    pub tail_wags_dog: bool,
    pub flex: bool,
    pub actuators: bool,
    pub sensors: bool,
}

/// Gust direction: elevation from +x, azimuth in the y–z plane from +y toward +z.
#[derive(Debug, Clone, PartialEq)]
pub struct Gust {
    pub azimuth_rad: f64,
    pub elevation_rad: f64,
}

impl Gust {
    /// Unit vector of the gust (wind) velocity in body axes.
    pub fn direction(&self) -> [f64; 3] {
        let (se, ce) = self.elevation_rad.sin_cos();
        let (sa, ca) = self.azimuth_rad.sin_cos();
        [ce, se * ca, se * sa]
    }
}

/// Jet-selection logic and pulse-width modulators of the RCS.
#[derive(Debug, Clone, PartialEq)]
pub struct RcsLogic {
    /// RCS fires only while ‖(roll, pitch, yaw) demand‖ exceeds this.
    pub activation_threshold: f64,
    pub pwm_period_s: f64,
    pub pwm_min_on_time_s: f64,
}

/// Sampling of the flight computer: the discrete-time (z-domain) model of the control loop.
/// The continuous analysis does not use it (it models the same delays by the sensor delays).
#[derive(Debug, Clone, PartialEq)]
pub struct Sampling {
    /// Control sample period T, s.
    pub period_s: f64,
    /// Computational delay from a sample to the demands reaching the plant inputs, s.
    pub computational_delay_s: f64,
    /// Extra whole-sample delays (z⁻¹) on the α, β, φ, θ estimates.
    pub estimate_delay_samples: usize,
}

/// LQR weights for one design step: Q diagonal (per state) and R diagonal (per input).
#[derive(Debug, Clone, PartialEq)]
pub struct LqrWeights {
    pub q: Vec<f64>,
    pub r: Vec<f64>,
}

/// Controller design settings (the design itself lives in `control`).
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerDesign {
    pub pitch_aero: LqrWeights,
    pub pitch_rcs: LqrWeights,
    pub lateral_aero: LqrWeights,
    pub lateral_rcs: LqrWeights,
    /// Flex filter: second-order low-pass corner and damping, notch centre, width, depth.
    pub flex_lowpass_rad_s: f64,
    pub flex_lowpass_damping: f64,
    pub flex_notch_rad_s: f64,
    pub flex_notch_width: f64,
    pub flex_notch_depth: f64,
    /// ∫Nz feedback gains into the aero pitch and RCS a_z demands (phugoid damping).
    pub nz_integral_gain_aero: f64,
    pub nz_integral_gain_rcs: f64,
}

/// A complete vehicle description.
#[derive(Debug, Clone, PartialEq)]
pub struct Vehicle {
    pub name: String,
    pub title: String,
    pub flight: Flight,
    pub mass: Mass,
    pub geometry: Geometry,
    pub aero: Aero,
    pub surfaces: Vec<Surface>,
    pub thrusters: Vec<Thruster>,
    pub sensors: Sensors,
    pub actuators: Vec<Actuator>,
    pub flex: Flex,
    pub options: ModelOptions,
    pub gust: Gust,
    pub rcs: RcsLogic,
    pub sampling: Sampling,
    pub controller: ControllerDesign,
}
