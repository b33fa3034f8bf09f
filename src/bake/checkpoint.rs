//! Bake checkpoints: everything a bake's future depends on — the networks, Adam's moments,
//! the generator's state, the step and the history — written atomically as RON, so that a
//! resumed bake continues the same computation and ends with the same bytes as one that
//! never stopped.
//!
//! A checkpoint also records a fingerprint of what the bake was set up with (its options,
//! the scene, the run and the guidance); resuming with anything else is refused, since the
//! continued steps would not be the ones the checkpoint's history came from. (RON writes an
//! `f32`/`f64` with the shortest digits that read back to the same bits, so the text form
//! loses nothing.)

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::BakeError;
use super::trainer::{BakeOptions, BakeState, StepRecord};
use crate::dynamics::model::NeuralDynamics;
use crate::dynamics::optim::Adam;
use crate::hash::fnv1a64;
use crate::rng::SplitMix64;

/// The `format` of every checkpoint.
pub const CHECKPOINT_FORMAT: &str = "bevy_splat_weather.bake-checkpoint";
/// The version this build writes and reads.
pub const CHECKPOINT_VERSION: u32 = 1;

/// A bake's state on disk (see the module notes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Checkpoint {
    /// [`CHECKPOINT_FORMAT`].
    pub format: String,
    /// [`CHECKPOINT_VERSION`].
    pub version: u32,
    /// Hash of the bake's options and inputs, hex.
    pub fingerprint: String,
    /// Steps done.
    pub step: u32,
    /// The generator's state.
    pub rng_state: u64,
    /// The networks.
    pub dynamics: NeuralDynamics,
    /// Adam's step count.
    pub adam_steps: u64,
    /// Adam's first moments, per tensor.
    pub adam_m: Vec<Vec<f32>>,
    /// Adam's second moments, per tensor.
    pub adam_v: Vec<Vec<f32>>,
    /// One record per step done.
    pub history: Vec<StepRecord>,
    /// The networks of the last replay, with its step (played clip starts only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub played_networks: Option<(u32, NeuralDynamics)>,
}

/// The fingerprint of a bake: its options and its inputs' hashes.
pub fn fingerprint(options: &BakeOptions, scene_hash: u64, run_hash: u64, guidance: &str) -> String {
    let options = ron::to_string(options).unwrap_or_default();
    let text = format!("{options}|scene {scene_hash:016x}|run {run_hash:016x}|guidance {guidance}");
    crate::hash::hex(fnv1a64(text.as_bytes()))
}

impl Checkpoint {
    /// A checkpoint of `state` with `fingerprint`.
    pub fn of(state: &BakeState, fingerprint: String) -> Self {
        Self {
            format: CHECKPOINT_FORMAT.into(),
            version: CHECKPOINT_VERSION,
            fingerprint,
            step: state.step,
            rng_state: state.rng.state(),
            dynamics: state.dynamics.clone(),
            adam_steps: state.adam.steps,
            adam_m: state.adam.m.clone(),
            adam_v: state.adam.v.clone(),
            history: state.history.clone(),
            played_networks: state.played_networks.clone(),
        }
    }

    /// Writes the checkpoint atomically.
    pub fn save(&self, path: &Path) -> Result<(), BakeError> {
        let text = ron::ser::to_string_pretty(self, ron::ser::PrettyConfig::new().compact_arrays(true))
            .map_err(|e| BakeError::Checkpoint(format!("{}: cannot serialise: {e}", path.display())))?;
        crate::splat::write_atomically(path, text.as_bytes()).map_err(|source| BakeError::Io {
            path: path.into(),
            action: "cannot write checkpoint",
            source,
        })
    }

    /// Reads a checkpoint.
    pub fn load(path: &Path) -> Result<Self, BakeError> {
        let text = std::fs::read_to_string(path).map_err(|source| BakeError::Io {
            path: path.into(),
            action: "cannot read checkpoint",
            source,
        })?;
        let c: Checkpoint = ron::from_str(&text).map_err(|e| {
            BakeError::Checkpoint(format!("{}:{}:{}: {}", path.display(), e.span.start.line, e.span.start.col, e.code))
        })?;
        if c.format != CHECKPOINT_FORMAT || c.version != CHECKPOINT_VERSION {
            return Err(BakeError::Checkpoint(format!(
                "{}: not a version-{CHECKPOINT_VERSION} bake checkpoint (format {:?}, version {})",
                path.display(),
                c.format,
                c.version
            )));
        }
        Ok(c)
    }

    /// The state to resume, after checking that it belongs to a bake with `fingerprint` and
    /// the shapes of `fresh` (the bake's own initial state).
    pub fn into_state(self, fingerprint: &str, fresh: &BakeState, path: &Path) -> Result<BakeState, BakeError> {
        if self.fingerprint != fingerprint {
            return Err(BakeError::Checkpoint(format!(
                "{}: the checkpoint belongs to another bake (fingerprint {}, this bake {fingerprint}): the options, \
                 scene, trajectory or guidance differ; resume with the same ones or start over",
                path.display(),
                self.fingerprint
            )));
        }
        let lengths: Vec<usize> = fresh.dynamics.tensors().iter().map(|t| t.len()).collect();
        let ours: Vec<usize> = self.dynamics.tensors().iter().map(|t| t.len()).collect();
        let moments = |m: &[Vec<f32>]| m.iter().map(Vec::len).collect::<Vec<_>>();
        if ours != lengths || moments(&self.adam_m) != lengths || moments(&self.adam_v) != lengths {
            return Err(BakeError::Checkpoint(format!(
                "{}: tensor shapes do not match the bake's networks",
                path.display()
            )));
        }
        if self.history.len() != self.step as usize {
            return Err(BakeError::Checkpoint(format!(
                "{}: {} history records for {} steps",
                path.display(),
                self.history.len(),
                self.step
            )));
        }
        Ok(BakeState {
            dynamics: self.dynamics,
            adam: Adam { settings: fresh.adam.settings, steps: self.adam_steps, m: self.adam_m, v: self.adam_v },
            rng: SplitMix64::new(self.rng_state),
            step: self.step,
            history: self.history,
            played_networks: self.played_networks,
        })
    }
}
