//! The layout in which a Gaussian reaches the GPU projection kernel
//! (`shaders/splat_project.wgsl`), shared by the plugin's uploads
//! (`plugin::render::gpu_cloud`) and the kernels that write weather Gaussians in place
//! (`shaders/weather_look.wgsl`), so both fill the same buffer; here, at the bottom of the
//! pipeline, so every layer can name it.

use bytemuck::{Pod, Zeroable};

use super::GaussianCloud;
use super::cloud::{ZERO_QUAT_NORM2, sigmoid};

/// Per-pixel alphas below this are skipped (gsplat `ALPHA_THRESHOLD = 1/255`: invisible in
/// an 8-bit image). A Gaussian whose opacity is below it can never contribute, so it is culled
/// — here, where the GPU layout marks it, and in `render::project`.
pub const ALPHA_THRESHOLD: f32 = 1.0 / 255.0;

/// One Gaussian as the projection kernel reads it (WGSL `Gaussian` in `splat_project.wgsl`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable)]
pub struct GpuGaussian {
    /// Centre in the cloud's local space.
    pub position: [f32; 3],
    /// sigmoid(opacity logit).
    pub opacity: f32,
    /// Σ_xx, Σ_xy, Σ_xz, Σ_yy of the local-space covariance.
    pub cov_a: [f32; 4],
    /// Σ_yz, Σ_zz, drawable (1 or 0), unused.
    pub cov_b: [f32; 4],
}

/// True when Gaussian `i` survives the view-independent culls of
/// [`crate::render::project_gaussian`] (step 1 without the depth test).
pub fn is_drawable(cloud: &GaussianCloud, i: usize) -> bool {
    let q = cloud.rotations[i];
    let o = cloud.opacity_logits[i];
    cloud.positions[i].is_finite()
        && cloud.log_scales[i].is_finite()
        && q.is_finite()
        && !o.is_nan()
        && cloud.sh_dc[i].is_finite()
        && cloud.rest(i).iter().all(|k| k.is_finite())
        && q.length_squared() >= ZERO_QUAT_NORM2
        && sigmoid(o) >= ALPHA_THRESHOLD
}
