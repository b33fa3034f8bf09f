//! The Bevy asset loaders: presets and splat clouds load through the `AssetServer`, and
//! broken files fail with the loader's typed error instead of panicking.
#![cfg(feature = "plugin")]

use std::path::Path;

use bevy::asset::{AssetPlugin, LoadState};
use bevy::prelude::*;
use bevy_splat_weather::effects::builtin_preset;
use bevy_splat_weather::plugin::{SplatCloud, SplatWeatherPlugin, WeatherPreset};
use bevy_splat_weather::splat::{self, SplatFormat};

fn app_with_assets(root: &Path) -> App {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin { file_path: root.to_string_lossy().into_owned(), ..Default::default() },
        SplatWeatherPlugin,
    ));
    app.finish();
    app.cleanup();
    app
}

/// Runs the app until the handle is loaded or failed (bounded).
fn wait<A: Asset>(app: &mut App, handle: &Handle<A>) -> LoadState {
    for _ in 0..2_000 {
        app.update();
        let state = app.world().resource::<AssetServer>().load_state(handle);
        if matches!(state, LoadState::Loaded | LoadState::Failed(_)) {
            return state;
        }
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    panic!("asset did not finish loading");
}

#[test]
fn builtin_preset_files_load_as_assets_equal_to_the_embedded_presets() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    let mut app = app_with_assets(&root);
    for name in ["snowfall", "rainfall", "sandstorm", "fog"] {
        let handle: Handle<WeatherPreset> =
            app.world().resource::<AssetServer>().load(format!("effects/{name}.weather.ron"));
        assert!(matches!(wait(&mut app, &handle), LoadState::Loaded), "{name}");
        let assets = app.world().resource::<Assets<WeatherPreset>>();
        let loaded = assets.get(&handle).expect("loaded asset");
        assert_eq!(loaded.0, builtin_preset(name).expect("builtin"), "{name}");
    }
}

#[test]
fn broken_preset_and_splat_files_fail_with_a_named_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::write(dir.path().join("bad.weather.ron"), "(name: \"x\", nonsense: 3)").expect("write");
    std::fs::write(dir.path().join("bad.splat"), [1u8; 33]).expect("write");
    let mut app = app_with_assets(dir.path());
    let preset: Handle<WeatherPreset> = app.world().resource::<AssetServer>().load("bad.weather.ron");
    match wait(&mut app, &preset) {
        LoadState::Failed(e) => assert!(e.to_string().contains("bad.weather.ron"), "{e}"),
        other => panic!("expected failure, got {other:?}"),
    }
    let cloud: Handle<SplatCloud> = app.world().resource::<AssetServer>().load("bad.splat");
    match wait(&mut app, &cloud) {
        LoadState::Failed(e) => assert!(e.to_string().contains("bad.splat"), "{e}"),
        other => panic!("expected failure, got {other:?}"),
    }
}

#[test]
fn splat_files_load_as_assets_in_every_writable_format() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut cloud = splat::GaussianCloud::with_degree(0);
    for i in 0..10 {
        let p = glam::Vec3::new(i as f32, 0.5, -1.0);
        cloud.push(p, glam::Vec3::splat(-3.0), glam::Quat::IDENTITY, 1.0, glam::Vec3::new(0.2, 0.1, 0.0), &[]);
    }
    splat::write_splat_file(dir.path().join("c.ply"), &cloud, SplatFormat::InriaPly).expect("ply");
    splat::write_splat_file(dir.path().join("c.splat"), &cloud, SplatFormat::Splat).expect("splat");
    let mut app = app_with_assets(dir.path());
    for (file, format) in [("c.ply", SplatFormat::InriaPly), ("c.splat", SplatFormat::Splat)] {
        let handle: Handle<SplatCloud> = app.world().resource::<AssetServer>().load(file);
        assert!(matches!(wait(&mut app, &handle), LoadState::Loaded), "{file}");
        let assets = app.world().resource::<Assets<SplatCloud>>();
        let got = assets.get(&handle).expect("asset");
        assert_eq!(got.format, format);
        assert_eq!(got.cloud.positions, cloud.positions);
    }
}
