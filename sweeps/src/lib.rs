//! Sweep specs, parameter addressing into vehicles, samplers (grid, Latin hypercube,
//! Monte Carlo, Sobol) and deterministic sharding.
//!
//! ```text
//! Spec::parse(file, text)  →  Spec        (form errors, with file:line:key)
//! spec.resolve(&vehicle)   →  Plan        (paths checked against the vehicle)
//! plan.values(k)           →  Vec<f64>    (a pure function of (spec, k))
//! plan.vehicle(k)          →  Vehicle     (the nominal vehicle with case k applied)
//! "2/8".parse::<Shard>()   →  Shard       (cases k with k mod 8 = 2)
//! ```
//!
//! The spec format and the sampler algorithms (a stability contract) are in `sweeps/SPEC.md`.

#[doc(hidden)]
pub mod fuzz;
pub mod lock;
pub mod manifest;
pub mod normal;
pub mod params;
pub mod runner;
pub mod sampler;
pub mod shard;
pub mod spec;

pub use params::{apply, nominal, paths, ParamError, ParamPath};
pub use runner::{run, Progress, RunError, RunOptions, RunReport, Silent, Sweep};
pub use sampler::{Coord, Plan, Sampler};
pub use shard::{Shard, ShardError};
pub use spec::{AnalysisSpec, Dist, Model, Moments, Param, SamplerKind, Spec};
