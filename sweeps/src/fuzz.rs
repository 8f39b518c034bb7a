//! Entry point of the `sweep` fuzz target (`fuzz/`), shared with the corpus-replay test
//! (`tests/fuzz_corpus.rs`). An `Err` is the expected outcome for a bad spec; only a panic (or a
//! hang, or running out of memory) is a bug.

use std::sync::OnceLock;

use disperse_engine::vehicle::{builtin, Vehicle};

use crate::spec::Spec;

fn shuttle() -> &'static Vehicle {
    static SHUTTLE: OnceLock<Vehicle> = OnceLock::new();
    SHUTTLE.get_or_init(|| {
        builtin("shuttle-entry")
            .expect("the built-in vehicle parses")
            .1
    })
}

/// A sweep spec: parse it; resolve one that parses against the built-in shuttle; and for a
/// resolved plan, the values and the vehicle of its first and last case.
pub fn sweep(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let Ok(spec) = Spec::parse("fuzz.toml", &text) else {
        return;
    };
    let Ok(plan) = spec.resolve(shuttle()) else {
        return;
    };
    let last = plan.cases() - 1;
    for k in [0, last] {
        let _ = plan.values(k);
        let _ = plan.vehicle(k);
    }
}
