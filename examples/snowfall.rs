//! Live weather on a splat scene, in a window.
//!
//! ```text
//! cargo run --release --features window --example snowfall [-- [--backend auto|cpu|gpu] SCENE.ply [MESH.glb]]
//! ```
//!
//! `--backend` picks where the MPM runs (`WeatherBackend`; default `auto`: the GPU solver on
//! a hardware adapter, else the CPU); the panel shows which.
//!
//! Without arguments it snows on the embedded demo scene (a park corner) with its exact
//! collision mesh; with a splat file (`.ply`, `.splat`, `.spz`) and optionally a collision mesh
//! (`.glb`, `.gltf`, `.ply`, `.obj`) it snows on that. The effect runs in endless mode, so it
//! keeps snowing within a fixed particle budget.
//!
//! Controls: drag with the left mouse button to orbit, scroll to zoom, `R` toggles the
//! auto-rotation, `1`–`4` switch snowfall / rainfall / sandstorm / fog, `P` saves a screenshot
//! (`snowfall-N.png`). The panel sets the intensity and the wind and shows the particle
//! count, the simulation's and the frame's milliseconds. Editing `assets/effects/*.weather.ron`
//! while it runs hot-reloads the effect; a broken edit shows its error in the panel. Started
//! where there is no `assets/effects` folder (e.g. the built binary run from elsewhere), it
//! uses the presets embedded in the library.
//!
//! `SNOWFALL_SCREENSHOT=out.png` saves a screenshot after `SNOWFALL_SCREENSHOT_FRAMES`
//! (default 240) frames and exits — for checking it headlessly (e.g. under `xvfb-run`).

use std::path::{Path, PathBuf};

use bevy::core_pipeline::tonemapping::Tonemapping;
use bevy::input::mouse::{AccumulatedMouseMotion, AccumulatedMouseScroll, MouseScrollUnit};
use bevy::prelude::*;
use bevy::render::view::screenshot::{Screenshot, ScreenshotCaptured};
use bevy_egui::input::EguiWantsInput;
use bevy_egui::{EguiContexts, EguiPlugin, EguiPrimaryContextPass, egui};
use bevy_splat_weather::demo::{DemoSceneOptions, build_demo_scene};
use bevy_splat_weather::effects::BUILTIN_PRESETS;
use bevy_splat_weather::mesh::{CollisionMesh, load_collision_mesh};
use bevy_splat_weather::plugin::{
    CollisionMeshAsset, EndlessSettings, SplatCloud, SplatWeatherPlugin, WeatherBackend, WeatherEffect, WeatherPreset,
    WeatherSettings, WeatherStats, builtin_preset_path,
};
use bevy_splat_weather::scene::ground::UpAxis;
use bevy_splat_weather::splat::{Aabb, LoadOptions, NonFinitePolicy, SplatFormat, read_splat_file};

/// The four built-in effects, in key order (`1`–`4`).
const EFFECTS: [&str; 4] = BUILTIN_PRESETS;

/// The asset folder's copy of a built-in preset when there is one (edits hot-reload), else
/// the copy embedded in the library: the example works from any working directory.
fn preset_path(name: &str) -> String {
    let file = format!("effects/{name}.weather.ron");
    let folder = bevy::asset::io::file::FileAssetReader::get_base_path().join("assets");
    match builtin_preset_path(name) {
        Some(embedded) if !folder.join(&file).is_file() => {
            info!("{file} not found under {}: using the built-in preset", folder.display());
            embedded
        }
        _ => file,
    }
}
/// Orbit speed of the auto-rotation, radians per second (a turn in ~50 s).
const AUTO_ROTATE_SPEED: f32 = 0.125;
/// Radians of orbit per pixel of mouse drag.
const DRAG_SENSITIVITY: f32 = 0.005;
/// Zoom factor per scroll line.
const ZOOM_PER_LINE: f32 = 0.9;
/// Frames before the automatic screenshot by default (time to load, build and snow a little).
const DEFAULT_SCREENSHOT_FRAMES: u32 = 240;
/// Weight of the newest frame in the smoothed frame time.
const FRAME_MS_SMOOTHING: f32 = 0.05;
/// A progress line is logged every this many frames (for headless checks).
const LOG_EVERY_FRAMES: u32 = 30;

fn main() -> anyhow::Result<()> {
    let (backend, args) = backend_arg(std::env::args().skip(1).collect())?;
    let mut scene = Scene::from_args(args)?;
    scene.backend = backend;
    let mut app = App::new();
    app.add_plugins((
        DefaultPlugins.set(WindowPlugin {
            primary_window: Some(Window { title: "bevy_splat_weather: snowfall".into(), ..default() }),
            ..default()
        }),
        SplatWeatherPlugin,
        EguiPlugin::default(),
    ))
    // One simulated frame per rendered frame: the paper's 4 ms frames in slow motion, but
    // a steady frame rate whatever the simulation costs (a GPU frame stays in flight while
    // the app renders).
    .insert_resource(WeatherSettings {
        max_steps_per_update: 1,
        drive_fixed_timestep: true,
        overlap_gpu_frames: true,
        step_in_render_world: true,
    })
    .insert_resource(scene)
    .insert_resource(AutoScreenshot::from_env())
    .init_resource::<FrameTime>()
    .add_systems(Startup, setup)
    .add_systems(Update, (orbit_camera, switch_effect, screenshots, measure_frame))
    .add_systems(EguiPrimaryContextPass, panel);
    app.run();
    Ok(())
}

/// `--backend auto|cpu|gpu` out of the arguments, and the rest.
fn backend_arg(mut args: Vec<String>) -> anyhow::Result<(WeatherBackend, Vec<String>)> {
    let Some(at) = args.iter().position(|a| a == "--backend") else { return Ok((WeatherBackend::Auto, args)) };
    let value = args.get(at + 1).cloned().unwrap_or_default();
    let backend = match value.as_str() {
        "auto" => WeatherBackend::Auto,
        "cpu" => WeatherBackend::Cpu,
        "gpu" => WeatherBackend::Gpu,
        other => anyhow::bail!("--backend {other}: expected auto, cpu or gpu"),
    };
    args.drain(at..(at + 2).min(args.len()));
    Ok((backend, args))
}

/// The scene to snow on, read before the app starts.
#[derive(Resource)]
struct Scene {
    backend: WeatherBackend,
    cloud: SplatCloud,
    mesh: Option<CollisionMesh>,
    up: Option<UpAxis>,
    target: Vec3,
    radius: f32,
    name: String,
}

impl Scene {
    fn from_args(args: Vec<String>) -> anyhow::Result<Self> {
        let Some(path) = args.first() else {
            let demo = build_demo_scene(&DemoSceneOptions::default());
            return Ok(Self {
                backend: WeatherBackend::Auto,
                mesh: Some(CollisionMesh::new(demo.mesh)?),
                cloud: SplatCloud { cloud: demo.cloud, format: SplatFormat::InriaPly },
                up: Some(UpAxis::PosY),
                target: demo.camera_target,
                radius: demo.suggested_orbit_radius,
                name: "demo scene".into(),
            });
        };
        let loaded = read_splat_file(Path::new(path), LoadOptions { non_finite: NonFinitePolicy::Drop })?;
        let mesh = args.get(1).map(|m| load_collision_mesh(PathBuf::from(m))).transpose()?;
        let (target, radius) = match Aabb::from_points(&loaded.cloud.positions) {
            Some(b) => (b.center(), b.size().length().max(1e-3)),
            None => (Vec3::ZERO, 5.0),
        };
        Ok(Self {
            backend: WeatherBackend::Auto,
            cloud: SplatCloud { cloud: loaded.cloud, format: loaded.format },
            mesh,
            up: None,
            target,
            radius,
            name: path.clone(),
        })
    }
}

/// The effect entity and the four preset handles.
#[derive(Resource)]
struct Effects {
    entity: Entity,
    presets: Vec<Handle<WeatherPreset>>,
    current: usize,
}

#[derive(Component)]
struct Orbit {
    target: Vec3,
    radius: f32,
    yaw: f32,
    pitch: f32,
    auto_rotate: bool,
}

impl Orbit {
    fn transform(&self) -> Transform {
        let dir = Vec3::new(self.yaw.sin() * self.pitch.cos(), self.pitch.sin(), self.yaw.cos() * self.pitch.cos());
        Transform::from_translation(self.target + dir * self.radius).looking_at(self.target, Vec3::Y)
    }
}

#[derive(Resource, Default)]
struct FrameTime {
    ms: f32,
}

/// `SNOWFALL_SCREENSHOT`: where to save the automatic screenshot, and after how many frames.
#[derive(Resource)]
struct AutoScreenshot {
    path: Option<PathBuf>,
    after_frames: u32,
    frames: u32,
    manual: u32,
}

impl AutoScreenshot {
    fn from_env() -> Self {
        let path = std::env::var_os("SNOWFALL_SCREENSHOT").map(PathBuf::from);
        let after_frames = std::env::var("SNOWFALL_SCREENSHOT_FRAMES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(DEFAULT_SCREENSHOT_FRAMES);
        Self { path, after_frames, frames: 0, manual: 0 }
    }
}

fn setup(
    mut commands: Commands,
    scene: Res<Scene>,
    server: Res<AssetServer>,
    mut clouds: ResMut<Assets<SplatCloud>>,
    mut meshes: ResMut<Assets<CollisionMeshAsset>>,
) {
    let presets: Vec<Handle<WeatherPreset>> = EFFECTS.iter().map(|name| server.load(preset_path(name))).collect();
    let cloud = clouds.add(scene.cloud.clone());
    let mesh = scene.mesh.clone().map(|m| meshes.add(CollisionMeshAsset(m)));
    info!("{}: {} Gaussians, collision mesh: {}", scene.name, scene.cloud.cloud.len(), mesh.is_some());
    let entity = commands
        .spawn((
            Name::new("weather"),
            WeatherEffect {
                scene: Some(cloud),
                mesh,
                up: scene.up,
                seed: 1,
                endless: Some(EndlessSettings::default()),
                backend: scene.backend,
                draw_scene: true,
                ..WeatherEffect::new(presets[0].clone())
            },
        ))
        .id();
    commands.insert_resource(Effects { entity, presets, current: 0 });
    let orbit = Orbit { target: scene.target, radius: scene.radius, yaw: 0.6, pitch: 0.35, auto_rotate: true };
    // Splat colours are display-referred: no tonemapping (and no LUT feature needed).
    commands.spawn((Camera3d::default(), Tonemapping::None, orbit.transform(), orbit));
}

fn orbit_camera(
    time: Res<Time>,
    buttons: Res<ButtonInput<MouseButton>>,
    keys: Res<ButtonInput<KeyCode>>,
    motion: Res<AccumulatedMouseMotion>,
    scroll: Res<AccumulatedMouseScroll>,
    egui_input: Res<EguiWantsInput>,
    mut cameras: Query<(&mut Orbit, &mut Transform)>,
) {
    for (mut orbit, mut transform) in &mut cameras {
        if keys.just_pressed(KeyCode::KeyR) {
            orbit.auto_rotate = !orbit.auto_rotate;
        }
        let free = !egui_input.wants_pointer_input();
        if free && buttons.pressed(MouseButton::Left) {
            orbit.yaw -= motion.delta.x * DRAG_SENSITIVITY;
            orbit.pitch = (orbit.pitch + motion.delta.y * DRAG_SENSITIVITY).clamp(-0.2, 1.5);
        } else if orbit.auto_rotate {
            orbit.yaw += AUTO_ROTATE_SPEED * time.delta_secs();
        }
        if free && scroll.delta.y != 0.0 {
            let lines = match scroll.unit {
                MouseScrollUnit::Line => scroll.delta.y,
                MouseScrollUnit::Pixel => scroll.delta.y / 40.0,
            };
            orbit.radius = (orbit.radius * ZOOM_PER_LINE.powf(lines)).max(0.1);
        }
        *transform = orbit.transform();
    }
}

fn switch_effect(keys: Res<ButtonInput<KeyCode>>, mut effects: ResMut<Effects>, mut q: Query<&mut WeatherEffect>) {
    let digits = [KeyCode::Digit1, KeyCode::Digit2, KeyCode::Digit3, KeyCode::Digit4];
    let Some(i) = digits.iter().position(|k| keys.just_pressed(*k)) else { return };
    if let Ok(mut effect) = q.get_mut(effects.entity) {
        effect.preset = effects.presets[i].clone();
        effects.current = i;
    }
}

fn measure_frame(
    time: Res<Time<Real>>,
    mut frame: ResMut<FrameTime>,
    shot: Res<AutoScreenshot>,
    effects: Res<Effects>,
    stats: Query<&WeatherStats>,
) {
    let ms = time.delta_secs() * 1e3;
    frame.ms = if frame.ms == 0.0 { ms } else { frame.ms + FRAME_MS_SMOOTHING * (ms - frame.ms) };
    if shot.frames.is_multiple_of(LOG_EVERY_FRAMES)
        && let Ok(s) = stats.get(effects.entity)
    {
        info!(
            "frame {}: {} {} Gaussians drawn ({} moving, {} collided), sim {:.1} ms, frame {:.1} ms",
            shot.frames, s.preset, s.particles_drawn, s.live, s.collided, s.sim_ms_mean, frame.ms
        );
    }
}

fn panel(
    mut contexts: EguiContexts,
    mut effects: ResMut<Effects>,
    frame: Res<FrameTime>,
    mut q: Query<(&mut WeatherEffect, &WeatherStats)>,
) -> Result {
    let ctx = contexts.ctx_mut()?;
    let Ok((mut effect, stats)) = q.get_mut(effects.entity) else { return Ok(()) };
    egui::Window::new("Weather").default_width(260.0).show(ctx, |ui| {
        let mut chosen = effects.current;
        egui::ComboBox::from_label("effect").selected_text(EFFECTS[chosen]).show_ui(ui, |ui| {
            for (i, name) in EFFECTS.iter().enumerate() {
                ui.selectable_value(&mut chosen, i, *name);
            }
        });
        if chosen != effects.current {
            effects.current = chosen;
            effect.preset = effects.presets[chosen].clone();
        }
        let (mut intensity, mut wind) = (effect.intensity, effect.wind.x);
        ui.add(egui::Slider::new(&mut intensity, 0.0..=3.0).text("intensity"));
        ui.add(egui::Slider::new(&mut wind, -3.0..=3.0).text("wind (m/s)"));
        // Only write when changed, so change detection reflects the user's edits.
        if intensity != effect.intensity {
            effect.intensity = intensity;
        }
        if wind != effect.wind.x {
            effect.wind.x = wind;
        }
        ui.separator();
        ui.label(format!("preset: {}", if stats.preset.is_empty() { "loading…" } else { &stats.preset }));
        ui.label(format!("particles drawn: {}", stats.particles_drawn));
        ui.label(format!("moving: {}   collided: {}", stats.live, stats.collided));
        ui.label(format!("recycled: {}   frame: {}", stats.recycled, stats.frame));
        ui.label(format!("sim: {:.1} ms/frame ({} substeps)", stats.sim_ms_mean, stats.substeps));
        ui.label(format!("MPM: {}", stats.backend));
        if stats.busy_ticks > 0 {
            ui.label(format!("ticks skipped, GPU busy: {}", stats.busy_ticks));
        }
        ui.label(format!("render: {:.1} ms/frame ({:.1} fps)", frame.ms, 1e3 / frame.ms.max(1e-3)));
        if let Some(e) = &stats.last_error {
            ui.colored_label(egui::Color32::from_rgb(230, 80, 60), e);
        }
        ui.small("drag: orbit · wheel: zoom · R: auto-rotate · 1–4: effect · P: screenshot");
    });
    Ok(())
}

fn screenshots(mut commands: Commands, keys: Res<ButtonInput<KeyCode>>, mut shot: ResMut<AutoScreenshot>) {
    shot.frames += 1;
    if keys.just_pressed(KeyCode::KeyP) {
        shot.manual += 1;
        let path = PathBuf::from(format!("snowfall-{}.png", shot.manual));
        commands.spawn(Screenshot::primary_window()).observe(save_png(path, false));
    }
    if shot.frames == shot.after_frames
        && let Some(path) = shot.path.clone()
    {
        commands.spawn(Screenshot::primary_window()).observe(save_png(path, true));
    }
}

/// Saves a captured screenshot as PNG (atomically), then exits if `exit`.
fn save_png(path: PathBuf, exit: bool) -> impl FnMut(On<ScreenshotCaptured>, MessageWriter<AppExit>) {
    move |captured, mut exits| {
        let saved = captured.image.clone().try_into_dynamic().map_err(|e| e.to_string()).and_then(|img| {
            let rgba = img.to_rgba8();
            let (w, h) = (rgba.width(), rgba.height());
            bevy_splat_weather::render::write_png(&path, w, h, &rgba.into_raw()).map_err(|e| e.to_string())
        });
        match &saved {
            Ok(()) => info!("screenshot saved to {}", path.display()),
            Err(e) => error!("cannot save the screenshot to {}: {e}", path.display()),
        }
        if exit {
            exits.write(if saved.is_ok() { AppExit::Success } else { AppExit::error() });
        }
    }
}
