//! What the backend tests share.

use disperse_kernels::GpuBackend;

/// Any adapter with f64 shaders (Mesa lavapipe in CI); without one the test fails and says
/// what to install.
pub fn gpu() -> GpuBackend {
    GpuBackend::new(true).unwrap_or_else(|e| {
        panic!(
            "the GPU backend's tests need an adapter with f64 shaders ({e}); on a machine \
             without a GPU install Mesa's software Vulkan: apt-get install mesa-vulkan-drivers \
             libvulkan1"
        )
    })
}
