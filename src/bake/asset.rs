//! `.baked.ron`: a baked effect — the effect preset, both networks (weights, embedding
//! frequencies and widths) and what they were trained on — as one RON file.
//!
//! ```text
//! (
//!     format: "bevy_splat_weather.baked",
//!     version: 1,
//!     preset: ( ... the EffectPreset, as in a .weather.ron ... ),
//!     dynamics: (
//!         config: (hidden: 128, position_embedding: 12, ...),
//!         active: (mlp: (backbone: [(outputs: 128, inputs: 47, weight: [...], bias: [...]), ...],
//!                        appearance_head: (...), motion_head: Some((...))),
//!                  position: (frequencies: [...], input_scale: 10.0), velocity: Some((...)), time_width: 12),
//!         collided: ( ... ),
//!     ),
//!     metadata: (scene_hash: "…", trajectory_hash: "…", steps: 1000, guidance: "…", ...),
//! )
//! ```
//!
//! Loading checks everything a player relies on and names the field that is wrong: unknown
//! keys and syntax (with line and column), the format and version, the preset's ranges, and
//! every layer's shape against the configuration (`dynamics.active.mlp.backbone[0].weight`:
//! expected 6016 values, found 6000), and that every weight is finite. Files are written to
//! a temporary file and renamed, so a failed write never leaves a partial asset.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::trainer::{LossValues, Weighting};
use crate::dynamics::mlp::{APPEARANCE_OUTPUTS, Linear, MOTION_OUTPUTS};
use crate::dynamics::model::{DynamicsConfig, NeuralDynamics, ParticleClass, ParticleNetwork};
use crate::effects::{EffectPreset, PresetError};

/// Extension of baked effects, without the leading dot.
pub const BAKED_EXTENSION: &str = "baked.ron";
/// The `format` value of every baked effect.
pub const BAKED_FORMAT: &str = "bevy_splat_weather.baked";
/// The version this build writes and reads.
pub const BAKED_VERSION: u32 = 1;
/// Largest hidden width accepted (the paper's is 128): bounds the allocation a file can ask for.
pub const MAX_HIDDEN: usize = 4096;
/// Largest embedding width accepted.
pub const MAX_EMBEDDING: usize = 384;

/// A baked effect (see the module notes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BakedEffect {
    /// Always [`BAKED_FORMAT`].
    pub format: String,
    /// [`BAKED_VERSION`].
    pub version: u32,
    /// The effect that was simulated and baked.
    pub preset: EffectPreset,
    /// The trained networks.
    pub dynamics: NeuralDynamics,
    /// What they were trained on.
    pub metadata: BakeMetadata,
}

/// The losses at the end of a bake (means over its last steps).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FinalLosses {
    /// |L_guid|.
    pub guidance: f64,
    /// The whole objective.
    pub total: f64,
    /// Regularisers of the active particles.
    pub active: LossValues,
    /// Regularisers of the collided particles.
    pub collided: LossValues,
    /// Steps averaged.
    pub over_steps: u32,
}

/// Provenance of a baked effect.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BakeMetadata {
    /// Content hash of the scene's Gaussians ([`GaussianCloud::content_hash`](crate::splat::GaussianCloud::content_hash)), hex.
    pub scene_hash: String,
    /// Gaussians of the scene.
    pub scene_gaussians: u64,
    /// Content hash of the simulated run ([`super::TrainingRun::content_hash`]), hex.
    pub trajectory_hash: String,
    /// The run's emitter seed.
    pub trajectory_seed: u64,
    /// Frames of the run.
    pub trajectory_frames: u32,
    /// Optimisation steps done.
    pub steps: u32,
    /// The guidance, e.g. `none`, `reference:DIR`, `cogvideox:DIR`.
    pub guidance: String,
    /// How the regularisers were scaled.
    pub weighting: Weighting,
    /// Whether gradients went through the whole clip.
    pub through_time: bool,
    /// Frames per clip.
    pub clip_frames: u32,
    /// Render size (width, height).
    pub size: (u32, u32),
    /// The bake's seed.
    pub seed: u64,
    /// Losses at the end.
    pub final_losses: FinalLosses,
    /// The paper's Avg. Drift over the whole run played from frame 0, scene units.
    pub avg_drift: Option<f64>,
    /// When it was written (UTC, ISO 8601).
    pub created: String,
    /// This crate's version.
    pub software: String,
}

/// Why a baked effect cannot be loaded or saved.
#[derive(Debug, thiserror::Error)]
pub enum BakedError {
    /// The file could not be read or written.
    #[error("{path}: {action}: {source}", path = path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        action: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// Not valid RON, an unknown or missing key, or a value of the wrong type.
    #[error("{source_name}:{line}:{column}: {message}")]
    Syntax {
        /// The file.
        source_name: String,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What is wrong (names the key).
        message: String,
    },
    /// Another format or version.
    #[error("{source_name}: `{field}` is {found}, expected {expected}")]
    Format {
        /// The file.
        source_name: String,
        /// `format` or `version`.
        field: &'static str,
        /// What the file says.
        found: String,
        /// What this build reads.
        expected: String,
    },
    /// The embedded preset is out of range.
    #[error("{source_name}: preset: {source}")]
    Preset {
        /// The file.
        source_name: String,
        /// The preset's error.
        #[source]
        source: PresetError,
    },
    /// A tensor's size does not match the configuration.
    #[error("{source_name}: `{field}`: expected {expected}, found {found}")]
    Shape {
        /// The file.
        source_name: String,
        /// Dotted path, e.g. `dynamics.active.mlp.backbone[0].weight`.
        field: String,
        /// What the configuration implies.
        expected: String,
        /// What the file holds.
        found: String,
    },
    /// A weight is NaN or infinite.
    #[error("{source_name}: `{field}[{index}]` is not finite ({value})")]
    NonFinite {
        /// The file.
        source_name: String,
        /// Dotted path.
        field: String,
        /// Index of the value.
        index: usize,
        /// The value.
        value: f32,
    },
    /// A configuration value out of range.
    #[error("{source_name}: `{field}` = {value}: {problem}")]
    Config {
        /// The file.
        source_name: String,
        /// Dotted path.
        field: String,
        /// The value.
        value: String,
        /// What is allowed.
        problem: String,
    },
}

impl BakedEffect {
    /// A baked effect of `preset` with `dynamics` and `metadata`.
    pub fn new(preset: EffectPreset, dynamics: NeuralDynamics, metadata: BakeMetadata) -> Self {
        Self { format: BAKED_FORMAT.into(), version: BAKED_VERSION, preset, dynamics, metadata }
    }

    /// Parses and checks a baked effect; `source` names the text in errors.
    pub fn from_ron_str(text: &str, source: &str) -> Result<Self, BakedError> {
        let baked: BakedEffect = ron::from_str(text).map_err(|e| BakedError::Syntax {
            source_name: source.into(),
            line: e.span.start.line,
            column: e.span.start.col,
            message: e.code.to_string(),
        })?;
        baked.validate(source)?;
        Ok(baked)
    }

    /// Checks the format, the preset and every tensor (see the module notes).
    pub fn validate(&self, source: &str) -> Result<(), BakedError> {
        if self.format != BAKED_FORMAT {
            return Err(BakedError::Format {
                source_name: source.into(),
                field: "format",
                found: format!("{:?}", self.format),
                expected: format!("{BAKED_FORMAT:?}"),
            });
        }
        if self.version != BAKED_VERSION {
            return Err(BakedError::Format {
                source_name: source.into(),
                field: "version",
                found: self.version.to_string(),
                expected: BAKED_VERSION.to_string(),
            });
        }
        self.preset.validate().map_err(|e| BakedError::Preset { source_name: source.into(), source: e })?;
        validate_dynamics(&self.dynamics, source)
    }

    /// Reads a `.baked.ron` file.
    pub fn load(path: &Path) -> Result<Self, BakedError> {
        let text = std::fs::read_to_string(path).map_err(|source| BakedError::Io {
            path: path.into(),
            action: "cannot read",
            source,
        })?;
        Self::from_ron_str(&text, &path.display().to_string())
    }

    /// The effect as RON.
    pub fn to_ron_string(&self) -> String {
        let config = ron::ser::PrettyConfig::new().indentor(" ").compact_arrays(true);
        ron::ser::to_string_pretty(self, config).unwrap_or_else(|e| format!("// cannot serialise: {e}\n"))
    }

    /// Writes the file atomically (temporary file, then rename).
    pub fn save(&self, path: &Path) -> Result<(), BakedError> {
        crate::splat::write_atomically(path, self.to_ron_string().as_bytes()).map_err(|source| BakedError::Io {
            path: path.into(),
            action: "cannot write",
            source,
        })
    }
}

fn shape(source: &str, field: String, expected: usize, found: usize) -> Result<(), BakedError> {
    if expected == found {
        return Ok(());
    }
    Err(BakedError::Shape {
        source_name: source.into(),
        field,
        expected: format!("{expected} values"),
        found: format!("{found}"),
    })
}

fn finite(source: &str, field: &str, values: &[f32]) -> Result<(), BakedError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => {
            Err(BakedError::NonFinite { source_name: source.into(), field: field.into(), index, value: values[index] })
        }
    }
}

fn linear(source: &str, field: &str, l: &Linear, inputs: usize, outputs: usize) -> Result<(), BakedError> {
    let dims = |what: &str, e: usize, f: usize| {
        if e == f {
            Ok(())
        } else {
            Err(BakedError::Shape {
                source_name: source.into(),
                field: format!("{field}.{what}"),
                expected: e.to_string(),
                found: f.to_string(),
            })
        }
    };
    dims("inputs", inputs, l.inputs)?;
    dims("outputs", outputs, l.outputs)?;
    shape(source, format!("{field}.weight"), inputs * outputs, l.weight.len())?;
    shape(source, format!("{field}.bias"), outputs, l.bias.len())?;
    finite(source, &format!("{field}.weight"), &l.weight)?;
    finite(source, &format!("{field}.bias"), &l.bias)
}

fn config_value(source: &str, field: &str, value: impl ToString, ok: bool, problem: &str) -> Result<(), BakedError> {
    if ok {
        return Ok(());
    }
    Err(BakedError::Config {
        source_name: source.into(),
        field: field.into(),
        value: value.to_string(),
        problem: problem.into(),
    })
}

fn validate_config(c: &DynamicsConfig, source: &str) -> Result<(), BakedError> {
    let f = "dynamics.config";
    config_value(
        source,
        &format!("{f}.hidden"),
        c.hidden,
        (1..=MAX_HIDDEN).contains(&c.hidden),
        &format!("must be in 1..={MAX_HIDDEN}"),
    )?;
    for (name, w, step) in [
        ("position_embedding", c.position_embedding, 6),
        ("velocity_embedding", c.velocity_embedding, 6),
        ("time_embedding", c.time_embedding, 2),
    ] {
        let ok = w >= step && w <= MAX_EMBEDDING && w % step == 0;
        config_value(
            source,
            &format!("{f}.{name}"),
            w,
            ok,
            &format!("must be a positive multiple of {step} up to {MAX_EMBEDDING}"),
        )?;
    }
    for (name, v) in [("position_scale", c.position_scale), ("velocity_scale", c.velocity_scale)] {
        config_value(source, &format!("{f}.{name}"), v, v.is_finite() && v > 0.0, "must be finite and > 0")?;
    }
    Ok(())
}

fn validate_network(
    n: &ParticleNetwork,
    c: &DynamicsConfig,
    class: ParticleClass,
    source: &str,
) -> Result<(), BakedError> {
    let f = format!("dynamics.{}", class.label());
    let inputs = c.input_width(class);
    linear(source, &format!("{f}.mlp.backbone[0]"), &n.mlp.backbone[0], inputs, c.hidden)?;
    linear(source, &format!("{f}.mlp.backbone[1]"), &n.mlp.backbone[1], c.hidden, c.hidden)?;
    linear(source, &format!("{f}.mlp.appearance_head"), &n.mlp.appearance_head, c.hidden, APPEARANCE_OUTPUTS)?;
    let motion = class == ParticleClass::Active && c.motion;
    match (&n.mlp.motion_head, motion) {
        (Some(h), true) => linear(source, &format!("{f}.mlp.motion_head"), h, c.hidden, MOTION_OUTPUTS)?,
        (None, false) => {}
        (found, _) => {
            return Err(BakedError::Shape {
                source_name: source.into(),
                field: format!("{f}.mlp.motion_head"),
                expected: if motion { "Some(..) (config.motion is true)".into() } else { "None".into() },
                found: if found.is_some() { "Some(..)".into() } else { "None".into() },
            });
        }
    }
    shape(source, format!("{f}.position.frequencies"), c.position_embedding / 2, n.position.frequencies.len())?;
    finite(source, &format!("{f}.position.frequencies"), &n.position.frequencies)?;
    match (&n.velocity, motion) {
        (Some(v), true) => {
            shape(source, format!("{f}.velocity.frequencies"), c.velocity_embedding / 2, v.frequencies.len())?;
            finite(source, &format!("{f}.velocity.frequencies"), &v.frequencies)?;
        }
        (None, false) => {}
        (found, _) => {
            return Err(BakedError::Shape {
                source_name: source.into(),
                field: format!("{f}.velocity"),
                expected: if motion { "Some(..)".into() } else { "None".into() },
                found: if found.is_some() { "Some(..)".into() } else { "None".into() },
            });
        }
    }
    shape(source, format!("{f}.time_width"), c.time_embedding, n.time_width)
}

fn validate_dynamics(d: &NeuralDynamics, source: &str) -> Result<(), BakedError> {
    validate_config(&d.config, source)?;
    validate_network(&d.active, &d.config, ParticleClass::Active, source)?;
    validate_network(&d.collided, &d.config, ParticleClass::Collided, source)?;
    match (&d.shared, d.config.shared_appearance) {
        (Some(s), true) => {
            for (k, a) in s.iter().enumerate() {
                finite(source, &format!("dynamics.shared[{k}].delta"), &a.delta)?;
            }
            Ok(())
        }
        (None, false) => Ok(()),
        (found, want) => Err(BakedError::Shape {
            source_name: source.into(),
            field: "dynamics.shared".into(),
            expected: if want { "Some(..) (config.shared_appearance)".into() } else { "None".into() },
            found: if found.is_some() { "Some(..)".into() } else { "None".into() },
        }),
    }
}

/// The current time as UTC ISO 8601 (`2026-12-16T09:30:00Z`), or the time in
/// `SOURCE_DATE_EPOCH` (seconds since 1970, the reproducible-builds convention) when it is
/// set, so that the same bake can be made to write the same bytes.
pub fn utc_now() -> String {
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let secs = std::env::var("SOURCE_DATE_EPOCH").ok().and_then(|s| s.trim().parse::<u64>().ok()).unwrap_or(now);
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Howard Hinnant's civil-from-days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", rem / 3600, rem % 3600 / 60, rem % 60)
}
