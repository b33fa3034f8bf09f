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

/// Why a preset asset failed to load.
#[derive(Debug, thiserror::Error)]
pub enum PresetLoaderError {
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
    /// Parsing or validation failed (the message names file, line/column or field).
    #[error(transparent)]
    Preset(#[from] PresetError),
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
        let path = load_context.path().to_string();
        let mut bytes = Vec::new();
        reader.read_to_end(&mut bytes).await.map_err(|source| PresetLoaderError::Io { path: path.clone(), source })?;
        let text = String::from_utf8(bytes).map_err(|_| PresetLoaderError::NotText { path: path.clone() })?;
        Ok(WeatherPreset(EffectPreset::from_ron_str(&text, &path)?))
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

/// Why a baked effect asset failed to load.
#[derive(Debug, thiserror::Error)]
pub enum BakedLoaderError {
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
    /// Parsing or validation failed (the message names the file, the field and the problem).
    #[error(transparent)]
    Baked(#[from] BakedError),
}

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
        let path = load_context.path().to_string();
        let mut bytes = Vec::new();
        reader.read_to_end(&mut bytes).await.map_err(|source| BakedLoaderError::Io { path: path.clone(), source })?;
        let text = String::from_utf8(bytes).map_err(|_| BakedLoaderError::NotText { path: path.clone() })?;
        Ok(BakedWeather(BakedEffect::from_ron_str(&text, &path)?))
    }

    fn extensions(&self) -> &[&str] {
        &[crate::bake::BAKED_EXTENSION]
    }
}
