//! The four effects of the paper, embedded from `assets/effects/*.weather.ron` so the library
//! and the CLI work without the asset folder. The files are the single source of truth; the
//! values and their provenance are commented there.

use super::error::PresetError;
use super::preset::EffectPreset;

/// Names of the built-in presets, in the paper's order.
pub const BUILTIN_PRESETS: [&str; 4] = ["snowfall", "rainfall", "sandstorm", "fog"];

/// The RON text of a built-in preset, or `None` for an unknown name.
pub fn builtin_preset_text(name: &str) -> Option<&'static str> {
    Some(match name {
        "snowfall" => include_str!("../../assets/effects/snowfall.weather.ron"),
        "rainfall" => include_str!("../../assets/effects/rainfall.weather.ron"),
        "sandstorm" => include_str!("../../assets/effects/sandstorm.weather.ron"),
        "fog" => include_str!("../../assets/effects/fog.weather.ron"),
        _ => return None,
    })
}

/// A built-in preset by name (see [`BUILTIN_PRESETS`]), parsed and validated. An unknown name
/// gives [`PresetError::UnknownPreset`], which lists the known ones.
pub fn builtin_preset(name: &str) -> Result<EffectPreset, PresetError> {
    let text = builtin_preset_text(name).ok_or_else(|| PresetError::UnknownPreset {
        name: name.to_owned(),
        known: BUILTIN_PRESETS.iter().map(|s| (*s).to_owned()).collect(),
    })?;
    EffectPreset::from_ron_str(text, &format!("builtin:{name}"))
}

/// All built-in presets, in [`BUILTIN_PRESETS`] order.
pub fn builtin_presets() -> Result<Vec<EffectPreset>, PresetError> {
    BUILTIN_PRESETS.iter().map(|name| builtin_preset(name)).collect()
}
