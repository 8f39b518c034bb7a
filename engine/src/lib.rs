//! Physics and linear analysis for disperse: vehicle files, plant building, and (in later
//! modules) controller synthesis, margins and describing functions.
//!
//! Pure computation: nothing here reads files, spawns threads or prints. Inputs arrive as
//! text or values; every user-facing error names the file, line and key
//! ([`input::InputError`]).
//!
//! ```
//! use disperse_engine::{plant, vehicle};
//! let (_, v) = vehicle::builtin("shuttle-entry")?;
//! let p = plant::build_plant(&v, &plant::PlantOptions::from_vehicle(&v))?;
//! assert_eq!(p.ss.inputs.len(), 11 + 5 + 1);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod analysis;
pub mod control;
pub mod describing;
pub mod fastresp;
#[doc(hidden)]
pub mod fuzz;
pub mod input;
pub mod limitcycle;
pub mod linalg;
pub mod margins;
pub mod modes;
pub mod plant;
pub mod riccati;
pub mod simulate;
pub mod ss;
pub mod tf;
pub mod vehicle;
pub mod zdomain;
