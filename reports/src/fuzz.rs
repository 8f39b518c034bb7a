//! Entry points of the `gate` and `manifest` fuzz targets (`fuzz/`), shared with the
//! corpus-replay test (`tests/fuzz_corpus.rs`). An `Err` is the expected outcome for a bad
//! input; only a panic (or a hang, or running out of memory) is a bug.

use crate::gate::thresholds::Thresholds;

/// A gate thresholds file.
pub fn gate(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let _ = Thresholds::parse("fuzz.toml", &text);
}

/// A results manifest (`manifest.json`), from bytes to a checked [`crate::manifest::Manifest`].
pub fn manifest(data: &[u8]) {
    let _ = crate::manifest::parse(data);
}
