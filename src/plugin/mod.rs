//! The Bevy integration (feature `plugin`, on by default).
//!
//! [`SplatWeatherPlugin`] is built from small plugins that can also be added one by one:
//!
//! | plugin | what it adds |
//! |---|---|
//! | [`SplatAssetPlugin`] | the [`SplatCloud`] asset and its loader for every readable splat format |
//! | [`WeatherPresetPlugin`] | the [`WeatherPreset`] and [`BakedWeather`] assets and their `.weather.ron` / `.baked.ron` loaders; the built-in presets embedded ([`builtin_preset_path`]) |
//! | [`SplatRenderPlugin`] | GPU splatting: every visible cloud drawn by every 3D camera, depth-sorted together |
//! | [`WeatherPlugin`] | live [`WeatherEffect`]s: the [`CollisionMeshAsset`] loader, fixed-tick simulation into [`DynamicSplats`] |

mod assets;
pub(crate) mod render;
mod splats;
mod weather;

use bevy::prelude::*;

pub use render::{
    DRAW_SPAN, GpuRadixSort, PROJECT_SORT_SPAN, RadixSortBuffers, SortMode, SplatRenderPlugin, SplatRenderSettings,
    bevy_camera_for, camera_from_bevy, camera_from_view_matrices,
};
pub use splats::{DynamicSplats, GpuResidentShading, GpuResidentSplats, SplatCloudInstance, SplatShading};
pub use weather::{
    CollisionMeshAsset, CollisionMeshLoader, CollisionMeshLoaderError, DEFAULT_BOX_FRAME, DEFAULT_PARTICLE_BUDGET,
    EndlessSettings, MOVING_SHARE_WHEN_ACCUMULATING, RECYCLE_SLACK_DIVISOR, SCENE_REFRESH_FRAMES, SIM_MS_SMOOTHING,
    STEPPED_IN_RENDER_WORLD, WeatherBackend, WeatherCollided, WeatherEffect, WeatherEffectState, WeatherParticles,
    WeatherPlugin, WeatherScene, WeatherSettings, WeatherStats, WeatherSystems,
};

pub use assets::{
    BakedLoaderError, BakedWeather, BakedWeatherLoader, PresetLoaderError, RonAssetError, SplatCloud, SplatCloudLoader,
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

/// Bevy's default plugins set up to render without a window — offline renders, servers,
/// tests: no primary window and no exit when none is open, pipelines compiled before the
/// first frame (so it is not blank), no pipelined rendering (a frame is done when `update`
/// returns), and neither Bevy's log subscriber nor its Ctrl-C handler (the host process owns
/// both). Add [`SplatWeatherPlugin`] after it.
pub fn headless_plugins() -> bevy::app::PluginGroupBuilder {
    use bevy::render::{RenderPlugin, pipelined_rendering::PipelinedRenderingPlugin};
    DefaultPlugins
        .set(WindowPlugin { primary_window: None, exit_condition: bevy::window::ExitCondition::DontExit, ..default() })
        .set(RenderPlugin { synchronous_pipeline_compilation: true, ..default() })
        .disable::<PipelinedRenderingPlugin>()
        .disable::<bevy::log::LogPlugin>()
        .disable::<bevy::app::TerminalCtrlCHandlerPlugin>()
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
/// `.baked.ron` loaders, and embeds the four built-in presets (the CLI's, from the same
/// files) so [`builtin_preset_path`] loads them from any working directory and in a shipped
/// game, without an `assets/effects` folder.
#[derive(Debug, Default)]
pub struct WeatherPresetPlugin;

impl Plugin for WeatherPresetPlugin {
    fn build(&self, app: &mut App) {
        app.init_asset::<WeatherPreset>()
            .register_asset_loader(WeatherPresetLoader)
            .init_asset::<BakedWeather>()
            .register_asset_loader(BakedWeatherLoader);
        let registry = app.world_mut().resource_mut::<bevy::asset::io::embedded::EmbeddedAssetRegistry>();
        for name in crate::effects::BUILTIN_PRESETS {
            if let Some(text) = crate::effects::builtin_preset_text(name) {
                let file = format!("{name}.weather.ron");
                // The file it was embedded from (watched with Bevy's `embedded_watcher`).
                let source = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/effects").join(&file);
                let path = std::path::Path::new(EMBEDDED_EFFECTS).join(&file);
                registry.insert_asset(source, &path, text.as_bytes());
            }
        }
    }
}

/// Folder of the embedded built-in presets inside Bevy's `embedded://` asset source.
const EMBEDDED_EFFECTS: &str = "bevy_splat_weather/effects";

/// The asset path of a built-in preset (`snowfall`, `rainfall`, `sandstorm`, `fog`) embedded
/// by [`WeatherPresetPlugin`] — `embedded://bevy_splat_weather/effects/NAME.weather.ron` — or
/// `None` for another name. `asset_server.load(builtin_preset_path("snowfall")?)` works
/// wherever the app runs; load `effects/NAME.weather.ron` from the asset folder instead to
/// edit a copy with hot reload.
pub fn builtin_preset_path(name: &str) -> Option<String> {
    crate::effects::builtin_preset_text(name).map(|_| format!("embedded://{EMBEDDED_EFFECTS}/{name}.weather.ron"))
}
