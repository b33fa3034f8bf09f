//! The Bevy integration (feature `plugin`, on by default).
//!
//! [`SplatWeatherPlugin`] is built from small plugins that can also be added one by one:
//!
//! | plugin | what it adds |
//! |---|---|
//! | [`SplatAssetPlugin`] | the [`SplatCloud`] asset and its loader for every readable splat format |
//! | [`WeatherPresetPlugin`] | the [`WeatherPreset`] and [`BakedWeather`] assets and their `.weather.ron` / `.baked.ron` loaders |
//! | [`SplatRenderPlugin`] | GPU splatting: every visible cloud drawn by every 3D camera, depth-sorted together |
//! | [`WeatherPlugin`] | live [`WeatherEffect`]s: the [`CollisionMeshAsset`] loader, fixed-tick simulation into [`DynamicSplats`] |
//!
//! Later stages (GPU splatting, the live simulation) add their own plugins here.

mod assets;
mod render;
mod splats;
mod weather;

use bevy::prelude::*;

pub use render::{
    DRAW_SPAN, GpuRadixSort, PROJECT_SORT_SPAN, RadixSortBuffers, SortMode, SplatRenderPlugin, SplatRenderSettings,
    bevy_camera_for, camera_from_bevy, camera_from_view_matrices,
};
pub use splats::{DynamicSplats, SplatCloudInstance};
pub use weather::{
    CollisionMeshAsset, CollisionMeshLoader, CollisionMeshLoaderError, DEFAULT_BOX_FRAME, DEFAULT_PARTICLE_BUDGET,
    EndlessSettings, MOVING_SHARE_WHEN_ACCUMULATING, RECYCLE_SLACK_DIVISOR, SCENE_REFRESH_FRAMES, SIM_MS_SMOOTHING,
    WeatherBackend, WeatherEffect, WeatherEffectState, WeatherParticles, WeatherPlugin, WeatherScene, WeatherSettings,
    WeatherStats, WeatherSystems,
};

pub use assets::{
    BakedLoaderError, BakedWeather, BakedWeatherLoader, PresetLoaderError, SplatCloud, SplatCloudLoader,
    SplatLoaderError, WeatherPreset, WeatherPresetLoader,
};

/// Everything bevy_splat_weather adds to an app.
#[derive(Debug, Default)]
pub struct SplatWeatherPlugin;

impl Plugin for SplatWeatherPlugin {
    fn build(&self, app: &mut App) {
        app.add_plugins((SplatAssetPlugin, WeatherPresetPlugin, WeatherPlugin::default(), SplatRenderPlugin));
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

/// Registers [`WeatherPreset`] and [`BakedWeather`] with their `.weather.ron` and
/// `.baked.ron` loaders.
#[derive(Debug, Default)]
pub struct WeatherPresetPlugin;

impl Plugin for WeatherPresetPlugin {
    fn build(&self, app: &mut App) {
        app.init_asset::<WeatherPreset>()
            .register_asset_loader(WeatherPresetLoader)
            .init_asset::<BakedWeather>()
            .register_asset_loader(BakedWeatherLoader);
    }
}
