//! Batched numeric kernels behind one `Backend` trait: a rayon CPU backend and a wgpu GPU
//! backend (WGSL in `kernels/shaders/`), same inputs, same outputs.
//!
//! Not built yet: this crate holds the place of the batched stages in the workspace layout.
//! Until it lands, every analysis runs through the single-case paths in `disperse-engine`.
