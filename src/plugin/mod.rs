//! The Bevy integration (feature `plugin`, on by default).
//!
//! [`SplatWeatherPlugin`] is built from small plugins that can also be added one by one:
//!
//! | plugin | what it adds |
//! |---|---|
//! | [`SplatAssetPlugin`] | the [`SplatCloud`] asset and its loader for every readable splat format |
//! | [`WeatherPresetPlugin`] | the [`WeatherPreset`] asset and its `.weather.ron` loader |
//!
//! Later stages (GPU splatting, the live simulation) add their own plugins here.

mod assets;
mod splats;

use bevy::prelude::*;

pub use splats::{DynamicSplats, SplatCloudInstance};

pub use assets::{
    PresetLoaderError, SplatCloud, SplatCloudLoader, SplatLoaderError, WeatherPreset, WeatherPresetLoader,
};

/// Everything bevy_splat_weather adds to an app.
#[derive(Debug, Default)]
pub struct SplatWeatherPlugin;

impl Plugin for SplatWeatherPlugin {
    fn build(&self, app: &mut App) {
        app.add_plugins((SplatAssetPlugin, WeatherPresetPlugin));
    }
}

/// Registers [`SplatCloud`] and its loader (`.ply`, `.splat`, `.spz`).
#[derive(Debug, Default)]
pub struct SplatAssetPlugin;

impl Plugin for SplatAssetPlugin {
    fn build(&self, app: &mut App) {
        app.init_asset::<SplatCloud>().register_asset_loader(SplatCloudLoader);
    }
}

/// Registers [`WeatherPreset`] and its `.weather.ron` loader.
#[derive(Debug, Default)]
pub struct WeatherPresetPlugin;

impl Plugin for WeatherPresetPlugin {
    fn build(&self, app: &mut App) {
        app.init_asset::<WeatherPreset>().register_asset_loader(WeatherPresetLoader);
    }
}
