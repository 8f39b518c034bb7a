//! Sweep specs, parameter addressing into vehicle files, samplers (grid, LHS, Monte Carlo,
//! Sobol), deterministic sharding and the resumable, streaming runner.
//!
//! Not built yet: this crate holds the place of the sweep engine in the workspace layout.
