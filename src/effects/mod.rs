//! Weather effects as data: the paper's four effects — snowfall, rainfall, sandstorm and fog —
//! as [`EffectPreset`]s read from `.weather.ron` files.
//!
//! A preset holds every parameter of one effect (supplement §8.1–8.4 and the reference
//! configs): the MPM material, the emitter, the solver frame, the freeze rule, the
//! appearance of active and collided particles, the collision handling and the bake prompt.
//! The four built-in presets are embedded from `assets/effects/` ([`builtin_preset`]); user
//! files load with [`load_preset`]. Loading always validates, and every error names the
//! file, the dotted key path and the allowed range:
//!
//! ```
//! use bevy_splat_weather::effects::{builtin_preset, EffectPreset};
//!
//! let snow = builtin_preset("snowfall").unwrap();
//! assert_eq!(snow.material.youngs_modulus_scale, 0.14);
//!
//! let text = snow.to_ron_string().replace("poisson_ratio: 0.2", "poisson_ratio: 0.7");
//! let err = EffectPreset::from_ron_str(&text, "my.weather.ron").unwrap_err();
//! assert!(err.to_string().contains("material.poisson_ratio"));
//! ```
//!
//! Files: [`preset`] (the data model and units), `validate` (range checks), [`format`](mod@format)
//! (RON in and out), [`builtin`] (the embedded presets), [`summary`] (key values for the
//! CLI), [`error`]. The run: [`emitter`] (and `gpu_emit`, its batches drawn on the GPU, feature
//! `gpu`), [`simulation`], [`collision`], [`volume`] (where
//! weather lives and fades), [`surface`] (wetness and snow cover), [`shading`] (how they
//! change the scene's colours), [`look`] (how particles are drawn), [`compose`] (frames to
//! Gaussians), [`trajectory`] (`.wtraj`).

pub mod builtin;
pub mod collision;
pub mod compose;
pub mod emitter;
pub mod error;
pub mod format;
#[cfg(feature = "gpu")]
pub mod gpu_emit;
#[cfg(feature = "gpu")]
pub(crate) mod gpu_frame;
#[cfg(feature = "gpu")]
pub mod gpu_surface;
pub mod look;
pub mod preset;
pub mod shading;
pub mod simulation;
pub mod summary;
pub mod surface;
pub mod trajectory;
mod validate;
pub mod volume;

#[cfg(test)]
mod tests;

pub use builtin::{BUILTIN_PRESETS, builtin_preset, builtin_preset_text, builtin_presets};
pub use error::PresetError;
pub use format::{PRESET_EXTENSION, load_preset, save_preset};
pub use preset::{
    ActiveAppearance, AppearanceSettings, BakeSettings, CloneSettings, CollidedAppearance, CollisionSettings,
    CoverSettings, EffectPreset, EmissionMode, EmissionRate, EmissionRegion, EmitterSettings, FreezeRule,
    FreezeSettings, RegularisationWeights, SCENE_DESCRIPTION_PLACEHOLDER, WetnessSettings,
};
