//! A baked effect's metadata as a real bake writes it, for the tests of `.baked.ron` files.

use bevy_splat_weather::bake::Weighting;
use bevy_splat_weather::bake::asset::{BakeMetadata, FinalLosses};

/// Metadata of a 1,000-step bake of a 500-frame snowfall on a 50,000-Gaussian scene.
pub fn metadata() -> BakeMetadata {
    BakeMetadata {
        scene_hash: "0123456789abcdef".into(),
        scene_gaussians: 50_000,
        trajectory_hash: "fedcba9876543210".into(),
        trajectory_seed: 3,
        trajectory_frames: 500,
        steps: 1000,
        guidance: "reference:frames".into(),
        weighting: Weighting::Adaptive,
        through_time: false,
        clip_frames: 9,
        size: (720, 480),
        seed: 0,
        final_losses: FinalLosses::default(),
        avg_drift: Some(0.24),
        created: "2026-12-16T00:00:00Z".into(),
        software: "test".into(),
    }
}
