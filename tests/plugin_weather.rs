//! The live weather plugin in a headless app: a `WeatherEffect` steps its simulation once per
//! fixed tick and draws exactly what the core simulation and composer give for the same
//! frames; intensity scales the batches and wind drifts new flakes by the ballistic amount;
//! hot reload swaps in good preset edits and survives broken ones; endless mode keeps snowing
//! within its particle budget; collision meshes load as assets; the built-in presets load
//! without an asset folder, and a preset or mesh that fails to load leaves the scene drawn.
#![cfg(feature = "plugin")]

mod common;

use std::path::Path;
use std::time::Duration;

use bevy::asset::AssetPlugin;
use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use bevy_splat_weather::effects::compose::FrameComposer;
use bevy_splat_weather::effects::look::Look;
use bevy_splat_weather::effects::simulation::{SimulationSetup, WeatherSimulation, prepare_scene};
use bevy_splat_weather::effects::{BUILTIN_PRESETS, EffectPreset, builtin_preset};
use bevy_splat_weather::mesh::{CollisionMesh, box_mesh};
use bevy_splat_weather::plugin::DynamicSplats;
use bevy_splat_weather::plugin::{
    CollisionMeshAsset, EndlessSettings, SplatAssetPlugin, SplatCloud, SplatCloudInstance, WeatherEffect,
    WeatherParticles, WeatherPlugin, WeatherPreset, WeatherPresetPlugin, WeatherScene, WeatherStats,
    builtin_preset_path,
};
use bevy_splat_weather::scene::ground::GroundOptions;
use bevy_splat_weather::splat::{GaussianCloud, SplatFormat, rgb_to_sh_dc};

/// Upper bound on app updates while waiting for something (a load, a reload, N frames).
const MAX_UPDATES: usize = 5_000;

/// A headless app with the asset, preset and weather plugins (no renderer), whose every
/// update advances time by one 4 ms preset frame, so each update runs one fixed tick.
fn app(root: &Path) -> App {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin {
            file_path: root.to_string_lossy().into_owned(),
            watch_for_changes_override: Some(false),
            ..Default::default()
        },
        SplatAssetPlugin,
        WeatherPresetPlugin,
        WeatherPlugin::default(),
    ));
    app.insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_millis(4)));
    app.finish();
    app.cleanup();
    app
}

/// Updates until `done` holds (sleeping briefly so asset tasks progress); panics after
/// [`MAX_UPDATES`].
fn run_until(app: &mut App, what: &str, mut done: impl FnMut(&mut App) -> bool) {
    for _ in 0..MAX_UPDATES {
        app.update();
        if done(app) {
            return;
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    panic!("gave up waiting for {what}");
}

fn stats(app: &App, e: Entity) -> WeatherStats {
    app.world().get::<WeatherStats>(e).expect("stats").clone()
}

/// The weather Gaussians drawn by `effect`'s particles child.
fn drawn(app: &mut App, effect: Entity) -> GaussianCloud {
    let world = app.world_mut();
    let mut q = world.query_filtered::<(&DynamicSplats, &ChildOf), With<WeatherParticles>>();
    let clouds: Vec<GaussianCloud> =
        q.iter(world).filter(|(_, c)| c.parent() == effect).map(|(s, _)| s.cloud.clone()).collect();
    assert_eq!(clouds.len(), 1, "one particles child");
    clouds.into_iter().next().expect("child")
}

/// Snowfall made small: 32³ grid, `per_batch` particles in a band at box height 0.30–0.35
/// over the middle of the box, `frames` frames.
fn small_snow(per_batch: u32, frames: u32) -> EffectPreset {
    let mut p = builtin_preset("snowfall").expect("snowfall");
    p.grid_resolution = 32;
    p.frames = frames;
    p.emitter.rate = bevy_splat_weather::effects::EmissionRate::PerBatch(per_batch);
    p.emitter.region.min = Vec3::new(0.3, 0.30, 0.3);
    p.emitter.region.max = Vec3::new(0.7, 0.35, 0.7);
    // Every moving flake drawn, so the counts compare (the side-wall fade would hide the
    // flakes that drift out of this narrow band; tests/weather_look.rs covers the fade).
    p.appearance.edge_fade = 0.0;
    p
}

/// A 1 m ground patch at y = 0 with a 0.4 × 0.2 × 0.4 block on it: Gaussians on both
/// surfaces, and the collision mesh of the block plus a thin ground slab. The mesh's block is
/// 5 mm taller than its Gaussians (as a mesh fitted to a capture is never exact), so the top's
/// Gaussians lie strictly inside the mesh bounds and become the stationary mass snow lands on.
fn block_scene() -> (GaussianCloud, CollisionMesh) {
    let mut cloud = GaussianCloud::with_degree(0);
    let mut add = |p: Vec3| cloud.push(p, Vec3::splat(-5.0), Quat::IDENTITY, 2.0, Vec3::new(0.1, 0.2, 0.0), &[]);
    let n = 64;
    for i in 1..n {
        for k in 1..n {
            let (x, z) = (i as f32 / n as f32, k as f32 / n as f32);
            let on_block = (0.3..=0.7).contains(&x) && (0.3..=0.7).contains(&z);
            add(Vec3::new(x, if on_block { 0.2 } else { 0.0 }, z));
        }
    }
    let mut mesh = box_mesh(Vec3::new(0.5, 0.1025, 0.5), Vec3::new(0.2, 0.1025, 0.2), Quat::IDENTITY);
    mesh.append(&box_mesh(Vec3::new(0.5, -0.01, 0.5), Vec3::new(0.5, 0.01, 0.5), Quat::IDENTITY));
    (cloud, CollisionMesh::new(mesh).expect("mesh"))
}

/// Spawns `effect` with `seed` over `cloud` and `mesh`, both added as assets.
fn spawn_on(app: &mut App, cloud: &GaussianCloud, mesh: &CollisionMesh, seed: u64, effect: WeatherEffect) -> Entity {
    let splats = SplatCloud { cloud: cloud.clone(), format: SplatFormat::InriaPly };
    let scene = app.world_mut().resource_mut::<Assets<SplatCloud>>().add(splats);
    let mesh = app.world_mut().resource_mut::<Assets<CollisionMeshAsset>>().add(CollisionMeshAsset(mesh.clone()));
    app.world_mut().spawn(WeatherEffect { scene: Some(scene), mesh: Some(mesh), seed, ..effect }).id()
}

fn mean_height(cloud: &GaussianCloud) -> f32 {
    cloud.positions.iter().map(|p| p.y).sum::<f32>() / cloud.len().max(1) as f32
}

#[test]
fn snow_effect_falls_and_draws_exactly_what_the_core_simulation_gives() {
    let dir = tempfile::tempdir().expect("tempdir");
    let preset = small_snow(40, 40);
    std::fs::write(dir.path().join("snow.weather.ron"), preset.to_ron_string()).expect("write");
    let (cloud, mesh) = block_scene();
    let mut app = app(dir.path());
    let preset_handle: Handle<WeatherPreset> = app.world().resource::<AssetServer>().load("snow.weather.ron");
    let seed = 11;
    let effect = spawn_on(&mut app, &cloud, &mesh, seed, WeatherEffect::new(preset_handle));

    // While it snows, the drawn weather grows and sinks.
    let mut history: Vec<(u32, usize, f32)> = Vec::new();
    run_until(&mut app, "the run to finish", |app| {
        let s = stats(app, effect);
        if s.frame > 0 && history.last().is_none_or(|&(f, ..)| f != s.frame) {
            let d = drawn(app, effect);
            history.push((s.frame, d.len(), mean_height(&d)));
        }
        s.finished
    });
    let s = stats(&app, effect);
    assert!(s.running && s.last_error.is_none(), "{s:?}");
    assert_eq!((s.frame, s.builds), (40, 1), "a finite effect stops after its preset's frames");
    assert!(s.collided_total > 0 && s.collided as u64 == s.collided_total, "{s:?}");
    let early = history.iter().find(|h| h.0 >= 5).expect("frame 5");
    let late = history.iter().find(|h| h.0 >= 25).expect("frame 25");
    assert!(late.1 > early.1, "the drawn count grows: {early:?} → {late:?}");
    assert!(late.2 < early.2 - 0.01, "the weather falls: mean height {early:?} → {late:?}");

    // The same frames straight from the core: prepare, simulate, compose.
    let prepared = prepare_scene(&cloud, Some(&mesh), &GroundOptions::default()).expect("prepare");
    let mut sim = WeatherSimulation::new(SimulationSetup {
        preset: &preset,
        frame: prepared.frame,
        stationary: &prepared.stationary,
        mesh: Some(mesh.clone()),
        footprint: prepared.footprint.clone(),
        seed,
    })
    .expect("sim");
    let look = Look::new(&preset, prepared.frame, sim.volume().clone(), seed);
    let mut composer = FrameComposer::new(look, Some(mesh.bounds()));
    for _ in 0..40 {
        composer.push(&sim.step().expect("step").record);
    }
    let want = composer.weather_gaussians();
    let got = drawn(&mut app, effect);
    assert_eq!(got.len(), s.particles_drawn);
    assert!(got == want, "the plugin drew {} Gaussians, the core gives {}", got.len(), want.len());
    assert_eq!(s.live, sim.live());
    assert!(s.sim_ms > 0.0 && s.sim_ms_mean > 0.0 && s.substeps > 0);
}

/// Loads the preset file `name`, spawns an effect on it (no scene) and runs `frames` frames.
fn start_effect(app: &mut App, name: &str, frames: u32) -> Entity {
    let handle: Handle<WeatherPreset> = app.world().resource::<AssetServer>().load(name.to_owned());
    let effect = app.world_mut().spawn(WeatherEffect { seed: 5, ..WeatherEffect::new(handle) }).id();
    run_until(app, "the first frames", |app| stats(app, effect).frame >= frames);
    effect
}

/// Every drawn Gaussian has the colour `rgb` (snowfall's active and collided colours agree).
fn all_coloured(cloud: &GaussianCloud, rgb: Vec3) -> bool {
    let want = rgb_to_sh_dc(rgb);
    !cloud.is_empty() && cloud.sh_dc.iter().all(|c| c.abs_diff_eq(want, 1e-5))
}

#[test]
fn a_broken_preset_edit_keeps_the_effect_running_on_the_last_good_preset() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("snow.weather.ron");
    let preset = small_snow(30, 1_000);
    std::fs::write(&path, preset.to_ron_string()).expect("write");
    let mut app = app(dir.path());
    let effect = start_effect(&mut app, "snow.weather.ron", 10);
    let colour = preset.appearance.active.color;
    assert!(all_coloured(&drawn(&mut app, effect), colour));

    let broken = preset.to_ron_string().replace("poisson_ratio: 0.2", "poisson_ratio: 0.7");
    std::fs::write(&path, broken).expect("write");
    app.world().resource::<AssetServer>().reload("snow.weather.ron");
    run_until(&mut app, "the reload to fail", |app| stats(app, effect).last_error.is_some());
    let before = stats(&app, effect);
    let error = before.last_error.clone().expect("error");
    assert!(error.contains("snow.weather.ron") && error.contains("material.poisson_ratio"), "{error}");

    run_until(&mut app, "more frames", |app| stats(app, effect).frame >= before.frame + 20);
    let after = stats(&app, effect);
    assert_eq!(after.builds, 1, "the broken edit did not rebuild the simulation");
    assert!(after.running && after.frame >= before.frame + 20 && after.emitted > before.emitted, "{after:?}");
    assert_eq!(after.last_error.as_deref(), Some(error.as_str()), "the error stays visible");
    assert!(!error.contains('\n'), "the loader's message, without Bevy's backtrace: {error}");
    assert!(all_coloured(&drawn(&mut app, effect), colour), "still drawn with the last good preset");
    let assets = app.world().resource::<Assets<WeatherPreset>>();
    assert_eq!(assets.iter().next().map(|(_, p)| &p.0), Some(&preset), "the last good preset stays loaded");
}

#[test]
fn a_valid_preset_edit_rebuilds_the_effect_with_the_new_parameters() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("snow.weather.ron");
    let mut preset = small_snow(30, 1_000);
    std::fs::write(&path, preset.to_ron_string()).expect("write");
    let mut app = app(dir.path());
    let effect = start_effect(&mut app, "snow.weather.ron", 30);
    assert!(all_coloured(&drawn(&mut app, effect), preset.appearance.active.color));

    preset.appearance.active.warmup_frames = 0;
    recolour_and_reload(&mut app, &path, &mut preset, effect);
}

/// Edits `preset` to red, writes it to `path` (`snow.weather.ron`) and reloads it; the
/// effect is rebuilt, restarts and draws red.
fn recolour_and_reload(app: &mut App, path: &Path, preset: &mut EffectPreset, effect: Entity) -> WeatherStats {
    let red = Vec3::new(0.9, 0.2, 0.1);
    preset.appearance.active.color = red;
    preset.appearance.collided.color = red;
    std::fs::write(path, preset.to_ron_string()).expect("write");
    app.world().resource::<AssetServer>().reload("snow.weather.ron");
    run_until(app, "the rebuild", |app| stats(app, effect).builds == 2);
    run_until(app, "frames of the new preset", |app| stats(app, effect).frame >= 5);
    let s = stats(app, effect);
    assert!(s.running && s.last_error.is_none() && s.frame < 30, "restarted: {s:?}");
    assert!(all_coloured(&drawn(app, effect), red), "drawn in the edited colour");
    s
}

/// Hot reload on the GPU backend, whose frames overlap the app (one always in flight between
/// ticks): the edit lands while a frame is on the device, the run is rebuilt (the frame in
/// flight dropped with the old one), the new run steps on the GPU from frame 0 and draws the
/// edited colour.
#[test]
fn a_preset_edit_rebuilds_a_gpu_effect_while_a_frame_is_in_flight() {
    use bevy_splat_weather::plugin::{WeatherBackend, WeatherSettings};
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("snow.weather.ron");
    let mut preset = small_snow(30, 1_000);
    std::fs::write(&path, preset.to_ron_string()).expect("write");
    let mut app = app(dir.path());
    assert!(app.world().resource::<WeatherSettings>().overlap_gpu_frames, "overlapped by default");
    let handle: Handle<WeatherPreset> = app.world().resource::<AssetServer>().load("snow.weather.ron");
    let effect = WeatherEffect { seed: 5, backend: WeatherBackend::Gpu, ..WeatherEffect::new(handle) };
    let effect = app.world_mut().spawn(effect).id();
    run_until(&mut app, "the first frames", |app| stats(app, effect).frame >= 10);
    let s = stats(&app, effect);
    if !s.backend.starts_with("GPU: ") {
        assert!(!common::in_ci(), "CI=true but the GPU backend fell back: {}", s.backend);
        eprintln!("skipping: {}", s.backend);
        return;
    }
    let s = recolour_and_reload(&mut app, &path, &mut preset, effect);
    assert!(s.backend.starts_with("GPU: "), "still on the GPU: {}", s.backend);
}

#[test]
fn intensity_scales_the_batches_and_wind_carries_new_flakes_ballistically() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut preset = small_snow(30, 1_000);
    preset.appearance.active.warmup_frames = 0;
    preset.emitter.velocity_variation = Vec3::ZERO;
    std::fs::write(dir.path().join("snow.weather.ron"), preset.to_ron_string()).expect("write");
    let mut app = app(dir.path());
    let handle: Handle<WeatherPreset> = app.world().resource::<AssetServer>().load("snow.weather.ron");
    // Two effects with the same seed (the same spawn points), one in a wind along +x.
    let wind = 2.0;
    let half = WeatherEffect { intensity: 0.5, seed: 3, ..WeatherEffect::new(handle) };
    let calm = app.world_mut().spawn(half.clone()).id();
    let windy = app.world_mut().spawn(WeatherEffect { wind: Vec3::new(wind, 0.0, 0.0), ..half }).id();
    run_until(&mut app, "12 frames", |app| stats(app, windy).frame >= 12);
    let s = stats(&app, windy);
    assert_eq!(stats(&app, calm).frame, s.frame, "both step on the same ticks");
    let batches = u64::from(s.frame.div_ceil(preset.emitter.interval_frames));
    assert_eq!(s.emitted, batches * 15, "half of 30 per batch: {s:?}");
    assert_eq!(s.collided_total, 0, "nothing has landed yet");
    // A flake emitted before frame e has drifted wind · (frame − e) · frame_dt by now.
    let dt = preset.frame_dt;
    let ages: Vec<f32> = (0..s.frame).step_by(2).map(|e| (s.frame - e) as f32 * dt).collect();
    let want = wind * ages.iter().sum::<f32>() / ages.len() as f32;
    let (a, b) = (drawn(&mut app, windy), drawn(&mut app, calm));
    assert_eq!(a.len(), b.len());
    let drift = a.positions.iter().zip(&b.positions).map(|(p, q)| p.x - q.x).sum::<f32>() / a.len() as f32;
    assert!((drift - want).abs() < 0.01 * want, "mean drift {drift}, ballistic {want}");
}

#[test]
fn endless_mode_keeps_snowing_within_its_particle_budget() {
    endless_run(bevy_splat_weather::plugin::WeatherBackend::Cpu, 200);
}

/// The same on the GPU backend, over 2,000 frames.
#[test]
fn endless_mode_on_the_gpu_keeps_within_its_budget_over_2000_frames() {
    endless_run(bevy_splat_weather::plugin::WeatherBackend::Gpu, 2_000);
}

/// Runs an endless snowfall within a 700-Gaussian budget for `frames` frames on `backend`
/// and checks the budget every frame (a GPU backend that cannot open skips, not under CI).
fn endless_run(backend: bevy_splat_weather::plugin::WeatherBackend, frames: u32) {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut preset = small_snow(60, 20);
    preset.appearance.active.warmup_frames = 0; // every moving flake is drawn from frame 0
    std::fs::write(dir.path().join("snow.weather.ron"), preset.to_ron_string()).expect("write");
    let mut app = app(dir.path());
    let handle: Handle<WeatherPreset> = app.world().resource::<AssetServer>().load("snow.weather.ron");
    let budget = 700;
    let effect = app
        .world_mut()
        .spawn(WeatherEffect {
            endless: Some(EndlessSettings { particle_budget: budget }),
            backend,
            ..WeatherEffect::new(handle)
        })
        .id();
    run_until(&mut app, "the build", |app| stats(app, effect).running);
    let on = stats(&app, effect).backend;
    if backend == bevy_splat_weather::plugin::WeatherBackend::Gpu && !on.starts_with("GPU") {
        assert!(!common::in_ci(), "CI=true but the GPU backend fell back: {on}");
        eprintln!("skipping: {on}");
        return;
    }
    let (mut max_drawn, mut max_live, mut last_frame, mut emitted_at_100) = (0, 0, 0, 0);
    let mut updates = 0;
    while stats(&app, effect).frame < frames {
        run_until(&mut app, "the next frame", |app| {
            let s = stats(app, effect);
            if s.frame != last_frame {
                last_frame = s.frame;
                let n = drawn(app, effect).len();
                assert_eq!(n, s.particles_drawn);
                assert!(n <= budget, "frame {}: {n} Gaussians drawn, budget {budget}", s.frame);
                assert_eq!(n, s.live + s.collided, "snow has no clones");
                max_drawn = max_drawn.max(n);
                max_live = max_live.max(s.live);
                if s.frame <= 100 {
                    emitted_at_100 = s.emitted;
                }
                return true;
            }
            false
        });
        updates += 1;
        assert!(updates <= 4 * frames, "the effect stopped stepping");
    }
    let s = stats(&app, effect);
    eprintln!("{on}: {} frames, {} emitted, {} recycled, at most {max_drawn} drawn", s.frame, s.emitted, s.recycled);
    assert!(!s.finished, "endless runs past the preset's {} frames", preset.frames);
    assert!(s.recycled > 0, "the oldest collided snow was recycled: {s:?}");
    assert!(s.emitted > emitted_at_100 + 600, "emission continues: {emitted_at_100} → {}", s.emitted);
    assert!(max_drawn > budget * 3 / 4, "the budget is used: at most {max_drawn} drawn");
    assert!(max_live <= budget / 2, "moving snow keeps to half the budget: {max_live}");
    assert!(s.collided > 0, "collided snow stays drawn");
    assert_eq!(s.collided_total, s.recycled + s.collided as u64, "drawn = collided − recycled (none left the box)");
}

#[test]
fn collision_meshes_load_from_files_and_from_bevy_meshes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let block = box_mesh(Vec3::new(0.0, 0.5, 0.0), Vec3::new(1.0, 0.5, 2.0), Quat::IDENTITY);
    block.write_obj(&dir.path().join("block.obj")).expect("obj");
    std::fs::write(dir.path().join("bad.obj"), "v 0 0 0\nv 1 0 0\nf 1 2 7\n").expect("write");
    let mut app = app(dir.path());
    let server = app.world().resource::<AssetServer>().clone();
    let good: Handle<CollisionMeshAsset> = server.load("block.obj");
    let bad: Handle<CollisionMeshAsset> = server.load("bad.obj");
    run_until(&mut app, "the meshes to load", |_| {
        server.is_loaded(&good) && matches!(server.load_state(&bad), bevy::asset::LoadState::Failed(_))
    });
    let meshes = app.world().resource::<Assets<CollisionMeshAsset>>();
    let loaded = meshes.get(&good).expect("loaded");
    assert_eq!(loaded.0.triangle_count(), 12);
    let b = loaded.0.bounds();
    assert!(b.min.abs_diff_eq(Vec3::new(-1.0, 0.0, -2.0), 1e-6) && b.max.abs_diff_eq(Vec3::new(1.0, 1.0, 2.0), 1e-6));
    let bevy::asset::LoadState::Failed(e) = server.load_state(&bad) else { unreachable!() };
    assert!(e.to_string().contains("bad.obj"), "{e}");

    let cuboid = Mesh::from(Cuboid::new(2.0, 1.0, 4.0));
    let from_bevy = CollisionMeshAsset::from_mesh(&cuboid, "cuboid").expect("bevy mesh");
    let b = from_bevy.0.bounds();
    assert!(b.min.abs_diff_eq(Vec3::new(-1.0, -0.5, -2.0), 1e-6) && b.max.abs_diff_eq(Vec3::new(1.0, 0.5, 2.0), 1e-6));
    assert!(from_bevy.0.contains(Vec3::ZERO) && !from_bevy.0.contains(Vec3::new(0.0, 0.6, 0.0)));
    let lines = Mesh::new(bevy::mesh::PrimitiveTopology::LineList, Default::default());
    let e = CollisionMeshAsset::from_mesh(&lines, "lines").expect_err("no triangles");
    assert!(e.to_string().contains("lines") && e.to_string().contains("TriangleList"), "{e}");
}

#[test]
fn a_baked_effect_plays_its_networks_after_every_step() {
    use bevy_splat_weather::bake::BakedEffect;
    use bevy_splat_weather::bake::asset::BakeMetadata;
    use bevy_splat_weather::dynamics::{BakedPlayback, DynamicsConfig, NeuralDynamics};
    use bevy_splat_weather::hash::hex;
    use bevy_splat_weather::plugin::BakedWeather;

    let dir = tempfile::tempdir().expect("tempdir");
    let preset = small_snow(40, 30);
    let (cloud, mesh) = block_scene();
    // Networks that visibly act: every flake drifts along +x and turns bluer each frame.
    let mut dynamics = NeuralDynamics::new(DynamicsConfig::default(), 3);
    dynamics.active.mlp.motion_head.as_mut().expect("motion head").bias[..3].copy_from_slice(&[0.3, 0.0, 0.0]);
    dynamics.active.mlp.appearance_head.bias[4..7].copy_from_slice(&[-0.01, -0.01, 0.0]);
    let metadata = BakeMetadata {
        scene_hash: hex(cloud.content_hash()),
        scene_gaussians: cloud.len() as u64,
        trajectory_hash: "0".into(),
        trajectory_seed: 0,
        trajectory_frames: 30,
        steps: 7,
        guidance: "test".into(),
        avg_drift: None,
        ..common::baked::metadata()
    };
    let baked = BakedEffect::new(preset.clone(), dynamics.clone(), metadata);
    baked.save(&dir.path().join("snow.baked.ron")).expect("save");

    let mut app = app(dir.path());
    let handle: Handle<BakedWeather> = app.world().resource::<AssetServer>().load("snow.baked.ron");
    let seed = 4;
    let effect = spawn_on(&mut app, &cloud, &mesh, seed, WeatherEffect::baked(handle));
    run_until(&mut app, "the baked run to finish", |app| stats(app, effect).finished);
    let s = stats(&app, effect);
    assert_eq!(s.baked.as_deref(), Some("7 steps, test"), "{s:?}");
    assert!(s.last_error.is_none(), "{s:?}");

    // The same frames from the core: simulate, compose, play the networks.
    let prepared = prepare_scene(&cloud, Some(&mesh), &GroundOptions::default()).expect("prepare");
    let mut sim = WeatherSimulation::new(SimulationSetup {
        preset: &preset,
        frame: prepared.frame,
        stationary: &prepared.stationary,
        mesh: Some(mesh.clone()),
        footprint: prepared.footprint.clone(),
        seed,
    })
    .expect("sim");
    let look = Look::new(&preset, prepared.frame, sim.volume().clone(), seed);
    let mut composer = FrameComposer::new(look, Some(mesh.bounds()));
    let mut playback = BakedPlayback::new(dynamics, &composer, prepared.frame);
    for _ in 0..30 {
        composer.push(&sim.step().expect("step").record);
        playback.advance(&composer);
    }
    let want = playback.weather_gaussians(&composer);
    let got = drawn(&mut app, effect);
    assert!(got == want, "the plugin drew {} Gaussians, the core's baked playback {}", got.len(), want.len());
    assert!(got != composer.weather_gaussians(), "the networks changed the weather");
}

/// `WeatherBackend::Gpu` runs the MPM on the GPU (lavapipe here) and follows the CPU effect
/// with the same seed, tick for tick (GPU frames not overlapped: an overlapped run is one
/// tick behind, `tests/gpu_render.rs` compares it frame by frame); `Auto` skips a software
/// adapter and says why.
#[test]
fn the_gpu_backend_runs_the_effect_and_auto_skips_software_adapters() {
    use bevy_splat_weather::plugin::{WeatherBackend, WeatherSettings};
    let dir = tempfile::tempdir().expect("tempdir");
    let mut preset = small_snow(30, 1_000);
    preset.appearance.active.warmup_frames = 0;
    std::fs::write(dir.path().join("snow.weather.ron"), preset.to_ron_string()).expect("write");
    let mut app = app(dir.path());
    app.world_mut().resource_mut::<WeatherSettings>().overlap_gpu_frames = false;
    let handle: Handle<WeatherPreset> = app.world().resource::<AssetServer>().load("snow.weather.ron");
    let spawn = |app: &mut App, backend| {
        app.world_mut().spawn(WeatherEffect { seed: 7, backend, ..WeatherEffect::new(handle.clone()) }).id()
    };
    let (cpu, gpu, auto) = (
        spawn(&mut app, WeatherBackend::Cpu),
        spawn(&mut app, WeatherBackend::Gpu),
        spawn(&mut app, WeatherBackend::Auto),
    );
    run_until(&mut app, "30 frames", |app| stats(app, gpu).frame >= 30 && stats(app, cpu).frame >= 30);
    let (c, g, a) = (stats(&app, cpu), stats(&app, gpu), stats(&app, auto));
    eprintln!("backends: {:?} / {:?} / {:?}", c.backend, g.backend, a.backend);
    assert_eq!(c.backend, "CPU");
    if !g.backend.starts_with("GPU: ") {
        assert!(!common::in_ci(), "CI=true but the GPU backend fell back: {}", g.backend);
        eprintln!("skipping the GPU comparison: {}", g.backend);
        return;
    }
    if g.backend.contains("llvmpipe") {
        assert!(a.backend.starts_with("CPU (") && a.backend.contains("software adapter"), "{}", a.backend);
    }
    // No renderer in this app: the solver opened a device of its own.
    assert!(g.backend.ends_with("its own headless device"), "{}", g.backend);
    assert_eq!(c.frame, g.frame, "both step on the same ticks");
    assert_eq!(c.emitted, g.emitted, "the same emitter");
    let near = |x: usize, y: usize| (x as f64 - y as f64).abs() <= 0.03 * x.max(y) as f64 + 2.0;
    assert!(near(c.live, g.live) && near(c.particles_drawn, g.particles_drawn), "{c:?} vs {g:?}");
    assert!(g.last_error.is_none() && g.running, "{g:?}");
}

#[test]
fn built_in_presets_load_from_the_library_without_an_asset_folder() {
    // An asset root that does not exist: only the embedded copies can load.
    let dir = tempfile::tempdir().expect("tempdir");
    let mut app = app(&dir.path().join("no-assets-here"));
    let server = app.world().resource::<AssetServer>().clone();
    let handles: Vec<Handle<WeatherPreset>> =
        BUILTIN_PRESETS.iter().map(|name| server.load(builtin_preset_path(name).expect("built-in"))).collect();
    run_until(&mut app, "the embedded presets", |app| {
        let assets = app.world().resource::<Assets<WeatherPreset>>();
        handles.iter().all(|h| assets.contains(h))
    });
    let assets = app.world().resource::<Assets<WeatherPreset>>();
    for (handle, name) in handles.iter().zip(BUILTIN_PRESETS) {
        let loaded = &assets.get(handle).expect("loaded").0;
        assert_eq!(loaded, &builtin_preset(name).expect("built-in"), "{name}: the CLI's preset, from the same file");
    }
    assert_eq!(builtin_preset_path("hail"), None);
    // An effect on the embedded snowfall snows.
    let effect = app.world_mut().spawn(WeatherEffect { seed: 2, ..WeatherEffect::new(handles[0].clone()) }).id();
    run_until(&mut app, "a few frames", |app| stats(app, effect).frame >= 2);
    let s = stats(&app, effect);
    assert!(s.running && s.emitted > 0 && s.last_error.is_none(), "{s:?}");
}

/// The scene children of `effect` that draw the scene as it is.
fn scene_instances(app: &mut App, effect: Entity) -> usize {
    let world = app.world_mut();
    let mut q = world.query_filtered::<&ChildOf, (With<WeatherScene>, With<SplatCloudInstance>)>();
    q.iter(world).filter(|c| c.parent() == effect).count()
}

#[test]
fn a_preset_or_mesh_that_fails_to_load_leaves_the_scene_drawn_and_says_why() {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::write(dir.path().join("broken.weather.ron"), "(name: \"snow\", frames: oops)").expect("write");
    std::fs::write(dir.path().join("broken.glb"), b"glTF\x02\x00\x00\x00").expect("write");
    let mut app = app(dir.path());
    let (cloud, _) = block_scene();
    let scene =
        app.world_mut().resource_mut::<Assets<SplatCloud>>().add(SplatCloud { cloud, format: SplatFormat::InriaPly });
    let server = app.world().resource::<AssetServer>().clone();
    let broken_preset = WeatherEffect {
        scene: Some(scene.clone()),
        draw_scene: true,
        ..WeatherEffect::new(server.load("broken.weather.ron"))
    };
    let broken_mesh = WeatherEffect {
        scene: Some(scene),
        mesh: Some(server.load("broken.glb")),
        draw_scene: true,
        ..WeatherEffect::new(server.load(builtin_preset_path("snowfall").expect("built-in")))
    };
    for (effect, file) in [(broken_preset, "broken.weather.ron"), (broken_mesh, "broken.glb")] {
        let e = app.world_mut().spawn(effect).id();
        run_until(&mut app, &format!("{file} to fail"), |app| stats(app, e).last_error.is_some());
        for _ in 0..5 {
            app.update();
        }
        let s = stats(&app, e);
        let error = s.last_error.clone().expect("error");
        assert!(error.contains(file), "the error names the file: {error}");
        assert!(!s.running && s.frame == 0, "{file}: nothing simulated: {s:?}");
        assert_eq!(scene_instances(&mut app, e), 1, "{file}: the scene is still drawn");
    }
}

/// Rain darkens the scene without re-uploading it: the scene child keeps drawing the scene
/// asset itself (`SplatCloudInstance`, no `DynamicSplats` copy) and carries the effect's
/// `SplatShading`, refreshed every `SCENE_REFRESH_FRAMES` frames, whose wetness grid follows
/// the landed drops — applied on the CPU it darkens the scene where the rain fell.
#[test]
fn rain_shades_the_scene_asset_instead_of_copying_it() {
    use bevy_splat_weather::plugin::{SCENE_REFRESH_FRAMES, SplatShading};
    let dir = tempfile::tempdir().expect("tempdir");
    let mut preset = builtin_preset("rainfall").expect("rainfall");
    preset.grid_resolution = 32;
    preset.emitter.rate = bevy_splat_weather::effects::EmissionRate::PerBatch(200);
    preset.emitter.region.min = Vec3::new(0.1, 0.30, 0.1);
    preset.emitter.region.max = Vec3::new(0.9, 0.35, 0.9);
    std::fs::write(dir.path().join("rain.weather.ron"), preset.to_ron_string()).expect("write");
    let mut app = app(dir.path());
    let (cloud, mesh) = block_scene();
    let handle: Handle<WeatherPreset> = app.world().resource::<AssetServer>().load("rain.weather.ron");
    let effect = spawn_on(&mut app, &cloud, &mesh, 5, WeatherEffect { draw_scene: true, ..WeatherEffect::new(handle) });
    let frames = 6 * SCENE_REFRESH_FRAMES;
    run_until(&mut app, "the rain to land", |app| stats(app, effect).frame >= frames);
    let s = stats(&app, effect);
    assert!(s.collided_total > 100 && s.last_error.is_none(), "{s:?}");
    let scene = app.world().get::<WeatherEffect>(effect).and_then(|e| e.scene.clone()).expect("scene");
    let world = app.world_mut();
    let mut q = world.query_filtered::<(&SplatCloudInstance, Option<&SplatShading>, Has<DynamicSplats>, &ChildOf), With<WeatherScene>>();
    let children: Vec<_> = q.iter(world).filter(|(.., c)| c.parent() == effect).collect();
    assert_eq!(children.len(), 1, "one scene child");
    let (instance, shading, copied, _) = children[0];
    assert!(!copied, "the scene is drawn from its asset, not a copy");
    assert_eq!(instance.0.id(), scene.id(), "the effect's own scene asset");
    let shading = shading.expect("the scene child carries the rain's shading").0.clone();
    let state = app.world().get::<bevy_splat_weather::plugin::WeatherEffectState>(effect).expect("state");
    let now = state.shading().expect("the effect's shading, for an app that draws the scene itself");
    assert!(now.wetness.as_ref().is_some_and(|w| w.total() > 0.0) && now.cover.is_none());
    let wetness = shading.wetness.as_ref().expect("rain wets");
    assert!(wetness.total() > 0.0 && shading.cover.is_none(), "the landed drops wet the grid");
    let dark = shading.apply(&cloud);
    let darker = (0..cloud.len())
        .filter(|&i| dark.base_color(i).max_element() < cloud.base_color(i).max_element() - 1e-4)
        .count();
    eprintln!("{} frames, {} drops landed; {darker} of {} Gaussians darker", s.frame, s.collided_total, cloud.len());
    assert!(darker > cloud.len() / 20, "the rain darkens the scene where it fell: {darker} Gaussians");
}
