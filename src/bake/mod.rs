//! The bake: training the neural dynamics of one effect on one scene against a guidance,
//! regularised toward the simulation (the paper's physics-guided score distillation, §3.3),
//! and the `.baked.ron` assets it writes.
//!
//! | file | what |
//! |---|---|
//! | [`run`] | the simulated run in memory ([`TrainingRun`]) |
//! | [`guidance`] | the [`Guidance`] trait; [`PhysicsOnly`], [`ReferenceClip`] |
//! | `clip` | one training clip forward (states → Gaussians → images) and backward |
//! | [`trainer`] | the loop: sampling, SDS-adaptive weighting, Adam, cosine schedule ([`Bake`]) |
//! | [`checkpoint`] | atomic checkpoints and bit-identical resume |
//! | [`asset`] | [`BakedEffect`], the `.baked.ron` file: preset + networks + metadata |
//! | [`cameras`] | training views when a scene has no `cameras.json` |
//! | [`report`] | loss curves, the physics-vs-baked frame strip, Avg. Drift |
//! | [`sds`] | Video-SDS with CogVideoX through ONNX Runtime (the ONNX parts: feature `onnx`) |
//!
//! The networks start with zero heads, so before any step a bake *is* the simulation; each
//! step can only move it as far as the guidance outweighs the regularisers.

pub mod asset;
pub mod cameras;
pub mod checkpoint;
mod clip;
pub mod guidance;
pub mod report;
pub mod run;
pub mod sds;
pub mod trainer;

pub use asset::{BAKED_EXTENSION, BakeMetadata, BakedEffect, BakedError};
pub use checkpoint::Checkpoint;
pub use guidance::{Guidance, GuidanceOutput, GuidanceStep, PhysicsOnly, ReferenceClip, RenderedClip};
pub use run::TrainingRun;
pub use trainer::{
    Bake, BakeInputs, BakeOptions, BakeState, ClipStart, Regularisers, StepRecord, StepTimings, Weighting,
};

use crate::effects::trajectory::TrajectoryError;
use crate::render::diff::DiffError;
use crate::scene::camera::CameraError;

/// Why a bake cannot start or go on.
#[derive(Debug, thiserror::Error)]
pub enum BakeError {
    /// The inputs do not fit together (named in the message).
    #[error("{0}")]
    Input(String),
    /// The trajectory could not be read.
    #[error(transparent)]
    Trajectory(#[from] TrajectoryError),
    /// A cameras.json could not be read.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// The rasteriser refused its input.
    #[error("rendering: {0}")]
    Render(#[from] DiffError),
    /// A checkpoint is unreadable or belongs to another bake.
    #[error("{0}")]
    Checkpoint(String),
    /// The guidance failed.
    #[error("guidance: {0}")]
    Guidance(String),
    /// A file could not be written.
    #[error("{path}: {action}: {source}", path = path.display())]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// What failed.
        action: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}
