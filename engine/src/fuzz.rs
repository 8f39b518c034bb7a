//! Entry points of the fuzz targets (`fuzz/`) for the parsers this crate owns, shared with the
//! corpus-replay test (`tests/fuzz_corpus.rs`) so that both run the same code. Each takes the
//! raw bytes of one input; an `Err` from the parser is the expected outcome for a bad input,
//! and only a panic (or a hang, or running out of memory) is a bug.

use crate::plant::{build_plant, PlantOptions};
use crate::tf::TransferFunction;
use crate::vehicle::parse_vehicle;

/// The input as text, replacing invalid UTF-8 (the parsers take `&str`).
pub fn text(data: &[u8]) -> std::borrow::Cow<'_, str> {
    String::from_utf8_lossy(data)
}

/// A vehicle file: parse it, and build the plant of a vehicle that parses.
pub fn vehicle(data: &[u8]) {
    let text = text(data);
    if let Ok(v) = parse_vehicle("fuzz.toml", &text) {
        let _ = build_plant(&v, &PlantOptions::from_vehicle(&v));
    }
}

/// A transfer function in s (`disperse df --plant`): parse it, and evaluate one that parses
/// at a few frequencies (including 0, where a pole at the origin divides by zero).
pub fn tf(data: &[u8]) {
    let text = text(data);
    if let Ok(g) = TransferFunction::parse(&text) {
        for w in [0.0, 1e-3, 1.0, 10.0, 1e3] {
            let _ = g.eval(w);
        }
    }
}
