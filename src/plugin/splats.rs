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
