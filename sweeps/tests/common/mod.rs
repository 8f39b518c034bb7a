#![allow(dead_code)]
use disperse_engine::vehicle::{builtin, Vehicle};
use disperse_sweeps::{Plan, Spec};

pub fn shuttle() -> Vehicle {
    builtin("shuttle-entry").expect("builtin vehicle").1
}

/// A spec with `n` parameters `aero.*` each `range = {0,1}` (so values are the unit samples).
pub fn unit_spec(sampler: &str, seed: u64, cases: u64, dims: usize) -> Spec {
    const PATHS: [&str; 8] = [
        "aero.cn_beta_per_deg",
        "aero.cl_beta_per_deg",
        "aero.cm_alpha_per_deg",
        "aero.cy_beta_per_deg",
        "aero.cz_alpha_per_deg",
        "aero.ca0",
        "aero.cm_q_per_rad",
        "aero.cn_r_per_rad",
    ];
    let mut text = format!(
        "[sweep]\nname = \"t\"\nvehicle = \"builtin:shuttle-entry\"\nsampler = \"{sampler}\"\nseed = {seed}\ncases = {cases}\n"
    );
    for p in &PATHS[..dims] {
        text += &format!("[[param]]\npath = \"{p}\"\nrange = {{ from = 0.0, to = 1.0 }}\n");
    }
    Spec::parse("t.toml", &text).unwrap()
}

pub fn plan(spec: &Spec) -> Plan {
    spec.resolve(&shuttle()).unwrap()
}
