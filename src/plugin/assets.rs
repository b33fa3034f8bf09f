//! Bevy assets wrapping the core types, with loaders whose errors are typed and name the
//! asset path.

use bevy::asset::io::Reader;
use bevy::asset::{AssetLoader, LoadContext};
use bevy::prelude::*;

use crate::bake::{BakedEffect, BakedError};
use crate::effects::{EffectPreset, PresetError};
use crate::splat::{DecodeError, DecodeOrUnknown, GaussianCloud, LoadOptions, SplatFormat, decode_bytes};

/// A Gaussian splat cloud loaded as a Bevy asset.
#[derive(Asset, TypePath, Debug, Clone)]
pub struct SplatCloud {
    /// The Gaussians.
    pub cloud: GaussianCloud,
    /// The format the file was in.
    pub format: SplatFormat,
}

/// Loads `.ply` (INRIA or compressed), `.splat` and `.spz` files; the format is detected
/// from the content.
#[derive(Debug, Default, TypePath)]
pub struct SplatCloudLoader;

/// Why a splat asset failed to load.
#[derive(Debug, thiserror::Error)]
pub enum SplatLoaderError {
    /// The asset source could not be read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// Asset path.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The bytes are not a valid splat file.
    #[error("{path}: {source}")]
    Decode {
        /// Asset path.
        path: String,
        /// What is wrong.
        #[source]
        source: DecodeError,
    },
    /// No supported format matched.
    #[error("{path}: unrecognised splat file ({detail})")]
    UnknownFormat {
        /// Asset path.
        path: String,
        /// What the bytes look like.
        detail: String,
    },
}

impl AssetLoader for SplatCloudLoader {
    type Asset = SplatCloud;
    type Settings = ();
    type Error = SplatLoaderError;

    async fn load(
        &self,
        reader: &mut dyn Reader,
        _settings: &(),
        load_context: &mut LoadContext<'_>,
    ) -> Result<SplatCloud, SplatLoaderError> {
        let path = load_context.path().to_string();
        let mut bytes = Vec::new();
        reader.read_to_end(&mut bytes).await.map_err(|source| SplatLoaderError::Io { path: path.clone(), source })?;
        let ext = load_context.path().path().extension().and_then(|e| e.to_str()).map(str::to_owned);
        let loaded = decode_bytes(&bytes, ext.as_deref(), LoadOptions::default()).map_err(|e| match e {
            DecodeOrUnknown::Decode(source) => SplatLoaderError::Decode { path: path.clone(), source },
            DecodeOrUnknown::Unknown(detail) => SplatLoaderError::UnknownFormat { path: path.clone(), detail },
        })?;
        Ok(SplatCloud { cloud: loaded.cloud, format: loaded.format })
    }

    fn extensions(&self) -> &[&str] {
        &["ply", "splat", "spz"]
    }
}

/// A weather effect preset loaded from a `.weather.ron` asset.
#[derive(Asset, TypePath, Debug, Clone, PartialEq)]
pub struct WeatherPreset(pub EffectPreset);

/// Loads and validates `.weather.ron` presets.
#[derive(Debug, Default, TypePath)]
pub struct WeatherPresetLoader;

/// Why a RON asset (a preset or a baked effect) failed to load: `E` is its parser's error.
#[derive(Debug, thiserror::Error)]
pub enum RonAssetError<E: std::error::Error + 'static> {
    /// The asset source could not be read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// Asset path.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not UTF-8.
    #[error("{path}: not UTF-8 text")]
    NotText {
        /// Asset path.
        path: String,
    },
    /// Parsing or validation failed (the message names the file, the line or field, and the
    /// problem).
    #[error(transparent)]
    Parse(E),
}

/// Why a preset asset failed to load.
pub type PresetLoaderError = RonAssetError<PresetError>;
/// Why a baked effect asset failed to load.
pub type BakedLoaderError = RonAssetError<BakedError>;

/// Reads a RON asset's text and parses it with `parse(text, path)`.
async fn load_ron<T, E: std::error::Error + 'static>(
    reader: &mut dyn Reader,
    load_context: &LoadContext<'_>,
    parse: impl FnOnce(&str, &str) -> Result<T, E>,
) -> Result<T, RonAssetError<E>> {
    let path = load_context.path().to_string();
    let mut bytes = Vec::new();
    reader.read_to_end(&mut bytes).await.map_err(|source| RonAssetError::Io { path: path.clone(), source })?;
    let text = String::from_utf8(bytes).map_err(|_| RonAssetError::NotText { path: path.clone() })?;
    parse(&text, &path).map_err(RonAssetError::Parse)
}

impl AssetLoader for WeatherPresetLoader {
    type Asset = WeatherPreset;
    type Settings = ();
    type Error = PresetLoaderError;

    async fn load(
        &self,
        reader: &mut dyn Reader,
        _settings: &(),
        load_context: &mut LoadContext<'_>,
    ) -> Result<WeatherPreset, PresetLoaderError> {
        load_ron(reader, load_context, EffectPreset::from_ron_str).await.map(WeatherPreset)
    }

    fn extensions(&self) -> &[&str] {
        &["weather.ron"]
    }
}

/// A baked effect (preset + trained networks) loaded from a `.baked.ron` asset.
#[derive(Asset, TypePath, Debug, Clone, PartialEq)]
pub struct BakedWeather(pub BakedEffect);

/// Loads and validates `.baked.ron` baked effects.
#[derive(Debug, Default, TypePath)]
pub struct BakedWeatherLoader;

impl AssetLoader for BakedWeatherLoader {
    type Asset = BakedWeather;
    type Settings = ();
    type Error = BakedLoaderError;

    async fn load(
        &self,
        reader: &mut dyn Reader,
        _settings: &(),
        load_context: &mut LoadContext<'_>,
    ) -> Result<BakedWeather, BakedLoaderError> {
        load_ron(reader, load_context, BakedEffect::from_ron_str).await.map(BakedWeather)
    }

    fn extensions(&self) -> &[&str] {
        &[crate::bake::BAKED_EXTENSION]
    }
}
