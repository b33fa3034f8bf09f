//! Components that put Gaussians into the world. Both are drawn by the GPU splatting
//! pipeline (`SplatRenderPlugin`): every cloud visible to a camera is projected and depth-sorted
//! together, so clouds interleave correctly.

use bevy::prelude::*;

use super::assets::SplatCloud;
use crate::splat::GaussianCloud;

/// A static splat asset placed in the world with this entity's `Transform` (the cloud's own
/// coordinates are the entity's local space).
#[derive(Component, Debug, Clone, Default)]
#[require(Transform, Visibility)]
pub struct SplatCloudInstance(pub Handle<SplatCloud>);

/// Gaussians owned by the entity that change from frame to frame (the weather particles).
/// Replace or mutate `cloud`; Bevy's change detection triggers the upload of the new Gaussians
/// for the next rendered frame. Coordinates are the entity's local space.
#[derive(Component, Debug, Clone, Default)]
#[require(Transform, Visibility)]
pub struct DynamicSplats {
    /// The Gaussians of the current frame.
    pub cloud: GaussianCloud,
}

/// Gaussians that already live in GPU buffers on Bevy's render device, in the projection
/// kernel's layout ([`crate::splat::packed::GpuGaussian`] and `3·(sh_degree + 1)²` SH floats
/// each) — written there by a kernel (the GPU weather's look, `effects::simulation`), so
/// nothing is uploaded or read back. Drawn with the GPU sort only (the CPU sort needs the
/// centres on the CPU; with [`crate::plugin::SortMode::Cpu`] these are skipped, with a warning).
/// Coordinates are the entity's local space.
#[derive(Component, Debug, Clone)]
#[require(Transform, Visibility)]
pub struct GpuResidentSplats {
    /// One `GpuGaussian` per slot.
    pub gaussians: bevy::render::render_resource::Buffer,
    /// The SH coefficients.
    pub sh: bevy::render::render_resource::Buffer,
    /// Slots to draw.
    pub count: u32,
    /// SH degree of `sh`.
    pub sh_degree: u32,
}

/// Surface shading of this entity's cloud (its [`SplatCloudInstance`] or [`DynamicSplats`]):
/// the landed weather's wetness and snow cover, applied by the splat projection to each
/// Gaussian's colour as it draws ([`crate::effects::shading::SurfaceShading`]), so a
/// weathered scene is drawn from its asset as loaded. Replace the value to update the grids
/// (they are uploaded on change; they are small next to the scene). Coordinates are the
/// entity's local space.
#[derive(Component, Debug, Clone)]
pub struct SplatShading(pub crate::effects::shading::SurfaceShading);

/// Surface shading whose grids' values are already on the GPU — the GPU weather's, which its
/// frames deposit there ([`crate::effects::gpu_surface`]) — for this entity's cloud: as
/// [`SplatShading`], but the projection reads `values` where it would read an upload of
/// `shading`'s grids, so nothing is uploaded as the values change. `shading` gives the
/// grids' boxes and resolutions and the shading constants (its grids' values are not read).
/// Give an entity this or [`SplatShading`], not both. Coordinates are the entity's local space.
#[derive(Component, Debug, Clone)]
pub struct GpuResidentShading {
    /// The wetness grid's `r³` values (f32, x fastest), then the cover grid's.
    pub values: bevy::render::render_resource::Buffer,
    /// What the values are.
    pub shading: crate::effects::shading::SurfaceShading,
}
