//! Reading and writing `.weather.ron` preset files: parse, then validate, with errors that
//! carry the file name, line and column.

use std::path::Path;

use ron::ser::PrettyConfig;

use super::error::PresetError;
use super::preset::EffectPreset;
use super::validate::validate_preset;

/// Extension of preset files, without the leading dot.
pub const PRESET_EXTENSION: &str = "weather.ron";

impl EffectPreset {
    /// Parses a preset from RON text and validates it. `source` names the text in errors
    /// (usually the file name).
    pub fn from_ron_str(text: &str, source: &str) -> Result<EffectPreset, PresetError> {
        let preset: EffectPreset = ron::from_str(text).map_err(|err| PresetError::from_ron(err, source))?;
        validate_preset(&preset, source)?;
        Ok(preset)
    }

    /// Checks every field against its allowed range. Errors name the preset as
    /// `preset NAME`; [`EffectPreset::from_ron_str`] and [`load_preset`] name the file instead.
    pub fn validate(&self) -> Result<(), PresetError> {
        validate_preset(self, &format!("preset {}", self.name))
    }

    /// The preset as pretty-printed RON, readable by [`EffectPreset::from_ron_str`].
    pub fn to_ron_string(&self) -> String {
        let config = PrettyConfig::new().indentor("    ");
        // Serialising plain structs, enums, numbers, strings and vectors cannot fail in RON;
        // the fallback keeps this infallible without a panic path.
        ron::ser::to_string_pretty(self, config).unwrap_or_else(|err| format!("// cannot serialise preset: {err}\n"))
    }
}

/// Reads, parses and validates a preset file; errors name the file.
pub fn load_preset(path: &Path) -> Result<EffectPreset, PresetError> {
    let text = std::fs::read_to_string(path).map_err(|source| PresetError::Io { path: path.to_owned(), source })?;
    EffectPreset::from_ron_str(&text, &path.display().to_string())
}

/// Writes a preset as pretty RON; errors name the file.
pub fn save_preset(preset: &EffectPreset, path: &Path) -> Result<(), PresetError> {
    std::fs::write(path, preset.to_ron_string()).map_err(|source| PresetError::Io { path: path.to_owned(), source })
}
