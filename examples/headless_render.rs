//! Renders an orbit around a splat scene with the GPU splatting plugin, without a window, to
//! PNG files, and reports the wall time per frame (and Bevy's per-pass GPU times where the
//! device has timestamp queries).
//!
//! ```text
//! cargo run --release --example headless_render -- [SCENE.ply] [--frames 12] [--size 720x480]
//!     [--out headless_render] [--up y] [--sort gpu] [--timed 60]
//!     [--effect snowfall [--backend auto|cpu|gpu] [--pre-roll 60]]
//! ```
//!
//! `--effect` adds a built-in weather effect (`WeatherEffect` on the scene, one simulated 4 ms
//! frame per app update, `--pre-roll` frames before the first image) and `--backend` picks
//! where its MPM runs; the log of `WeatherStats` says which and how many particles.
//!
//! Without a file it renders the embedded demo scene. `--up` names the scene's up axis in the
//! CLI's syntax (`+y`, `+z`, `-y`, …; fox.ply is `+z`, INRIA captures are usually `-y`). The timing runs `--timed` frames
//! while the camera keeps orbiting, then waits for the GPU to finish, so it measures the
//! throughput of whole rendered frames (main world + extraction + GPU work).

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use bevy::asset::RenderAssetUsages;
use bevy::camera::{Hdr, RenderTarget};
use bevy::core_pipeline::tonemapping::{DebandDither, Tonemapping};
use bevy::diagnostic::DiagnosticsStore;
use bevy::prelude::*;
use bevy::render::RenderApp;
use bevy::render::diagnostic::RenderDiagnosticsPlugin;
use bevy::render::gpu_readback::{Readback, ReadbackComplete};
use bevy::render::render_resource::{Extent3d, PollType, TextureDimension, TextureFormat, TextureUsages};
use bevy::render::renderer::{RenderAdapterInfo, RenderDevice};
use bevy::render::view::Msaa;
use bevy::time::TimeUpdateStrategy;
use bevy_splat_weather::demo::{DemoSceneOptions, build_demo_scene};
use bevy_splat_weather::plugin::{
    DRAW_SPAN, PROJECT_SORT_SPAN, SortMode, SplatAssetPlugin, SplatCloud, SplatCloudInstance, SplatRenderPlugin,
    SplatRenderSettings, WeatherBackend, WeatherEffect, WeatherPlugin, WeatherPresetPlugin, WeatherStats,
    bevy_camera_for, builtin_preset_path,
};
use bevy_splat_weather::render::parse_image_size;
use bevy_splat_weather::render::write_png;
use bevy_splat_weather::scene::Camera as PinholeCamera;
use bevy_splat_weather::scene::ground::UpAxis;
use bevy_splat_weather::splat::{self, GaussianCloud, LoadOptions, SplatFormat};
use clap::Parser;

/// Frames after a camera move whose readback may still show the previous view.
const SETTLE_FRAMES: usize = 3;
/// Untimed frames before the timing starts (pipeline creation, first uploads).
const WARMUP_FRAMES: usize = 5;
/// Vertical field of view of the orbit camera, radians (≈ 52°).
const FOV_Y: f32 = 0.9;

#[derive(Parser, Debug)]
#[command(about = "Headless GPU splat rendering to PNGs, with frame timing")]
struct Args {
    /// Splat file (.ply, .splat, .spz); the embedded demo scene when absent.
    scene: Option<PathBuf>,
    /// PNG frames to write around the orbit.
    #[arg(long, default_value_t = 12)]
    frames: usize,
    /// Image size, WIDTHxHEIGHT.
    #[arg(long, default_value = "720x480")]
    size: String,
    /// Output folder.
    #[arg(long, default_value = "headless_render")]
    out: PathBuf,
    /// Up axis of the scene, as for the CLI: +y, -y, +z, … (`y` is `+y`).
    #[arg(long, default_value = "+y")]
    up: String,
    /// Depth sort: gpu or cpu.
    #[arg(long, default_value = "gpu")]
    sort: String,
    /// Frames in the timed run.
    #[arg(long, default_value_t = 60)]
    timed: usize,
    /// A built-in weather effect over the scene: snowfall, rainfall, sandstorm or fog.
    #[arg(long)]
    effect: Option<String>,
    /// Where the effect's MPM runs: auto, cpu or gpu.
    #[arg(long, default_value = "auto")]
    backend: String,
    /// Simulated frames before the first image.
    #[arg(long, default_value_t = 60)]
    pre_roll: usize,
}

fn parse_size(s: &str) -> anyhow::Result<UVec2> {
    let (w, h) = parse_image_size(s)?;
    Ok(UVec2::new(w, h))
}

/// `--up`, in the CLI's syntax (`+y`, `-y`, `+z`, …; `y` is `+y`).
fn up_axis(args: &Args) -> anyhow::Result<UpAxis> {
    args.up.parse::<UpAxis>().map_err(|e| anyhow::anyhow!("--up: {e}"))
}

/// The cloud, the point to orbit, the orbit radius and the up axis.
fn scene(args: &Args) -> anyhow::Result<(GaussianCloud, Vec3, f32, Vec3)> {
    let up = up_axis(args)?.vector();
    let Some(path) = &args.scene else {
        let demo = build_demo_scene(&DemoSceneOptions::default());
        return Ok((demo.cloud, demo.camera_target, demo.suggested_orbit_radius, up));
    };
    let cloud = splat::read_splat_file(path, LoadOptions::default())
        .with_context(|| format!("cannot load {}", path.display()))?
        .cloud;
    if cloud.is_empty() {
        bail!("{}: no Gaussians", path.display());
    }
    // Robust framing: per-axis median centre, four times the median distance from it.
    let (centre, median_distance) =
        cloud.median_center_and_distance().with_context(|| format!("{}: no finite centre", path.display()))?;
    let radius = 4.0 * median_distance;
    Ok((cloud, centre, radius.max(0.5), up))
}

fn orbit_camera(target: Vec3, radius: f32, up: Vec3, angle: f32, size: UVec2) -> PinholeCamera {
    let side = if up.z.abs() > 0.5 { Vec3::X } else { Vec3::Z };
    let other = up.cross(side);
    let eye = target + radius * (side * angle.cos() + other * angle.sin()) + up * (0.3 * radius);
    PinholeCamera::look_at(eye, target, up, size.x, size.y, FOV_Y)
}

fn unpad_rows(data: Vec<u8>, size: UVec2) -> Vec<u8> {
    let row = size.x as usize * 4;
    let padded = row.div_ceil(256) * 256;
    if padded == row {
        return data;
    }
    data.chunks(padded).flat_map(|r| r[..row.min(r.len())].to_vec()).collect()
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let size = parse_size(&args.size)?;
    let sort = match args.sort.as_str() {
        "gpu" => SortMode::Gpu,
        "cpu" => SortMode::Cpu,
        other => bail!("--sort {other:?}: expected gpu or cpu"),
    };
    let (cloud, target, radius, up) = scene(&args)?;
    let gaussians = cloud.len();
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;

    let mut app = App::new();
    app.add_plugins(bevy_splat_weather::plugin::headless_plugins())
        .add_plugins((SplatAssetPlugin, SplatRenderPlugin, RenderDiagnosticsPlugin))
        .insert_resource(SplatRenderSettings { sort, ..default() });
    let backend = match args.backend.as_str() {
        "auto" => WeatherBackend::Auto,
        "cpu" => WeatherBackend::Cpu,
        "gpu" => WeatherBackend::Gpu,
        other => bail!("--backend {other:?}: expected auto, cpu or gpu"),
    };
    let effect = match &args.effect {
        Some(name) => {
            let path = builtin_preset_path(name)
                .with_context(|| format!("--effect {name:?}: expected snowfall, rainfall, sandstorm or fog"))?;
            // One simulated frame (the presets' 4 ms) per app update, however long it takes.
            app.add_plugins((WeatherPresetPlugin, WeatherPlugin::default()))
                .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_millis(4)));
            Some(path)
        }
        None => None,
    };
    app.finish();
    app.cleanup();

    let mut image = Image::new_uninit(
        Extent3d { width: size.x, height: size.y, depth_or_array_layers: 1 },
        TextureDimension::D2,
        TextureFormat::Rgba8Unorm,
        RenderAssetUsages::RENDER_WORLD,
    );
    image.texture_descriptor.usage |= TextureUsages::RENDER_ATTACHMENT | TextureUsages::COPY_SRC;
    let world = app.world_mut();
    let image = world.resource_mut::<Assets<Image>>().add(image);
    let handle = world.resource_mut::<Assets<SplatCloud>>().add(SplatCloud { cloud, format: SplatFormat::InriaPly });
    world.spawn(SplatCloudInstance(handle.clone()));
    let weather = match effect {
        Some(path) => {
            let preset = world.resource::<AssetServer>().load(path);
            let signed = if args.up.starts_with(['+', '-']) { args.up.clone() } else { format!("+{}", args.up) };
            let up_axis = signed.parse::<UpAxis>().map_err(|e| anyhow::anyhow!("--up: {e}"))?;
            let effect = WeatherEffect {
                scene: Some(handle),
                up: Some(up_axis),
                seed: 1,
                backend,
                ..WeatherEffect::new(preset)
            };
            Some(world.spawn(effect).id())
        }
        None => None,
    };
    let camera = world
        .spawn((
            Camera3d::default(),
            Camera { clear_color: ClearColorConfig::Custom(Color::BLACK), ..default() },
            RenderTarget::Image(image.clone().into()),
            Hdr,
            Tonemapping::None,
            DebandDither::Disabled,
            Msaa::Off,
        ))
        .id();
    let latest = Arc::new(Mutex::new(None::<Vec<u8>>));
    let sink = latest.clone();
    world.spawn(Readback::texture(image)).observe(move |done: On<ReadbackComplete>| {
        *sink.lock().unwrap_or_else(|e| e.into_inner()) = Some(done.data.clone());
    });

    let adapter = app.sub_app(RenderApp).world().resource::<RenderAdapterInfo>().name.clone();
    println!("adapter: {adapter}; {gaussians} Gaussians; {}×{}; {sort:?} sort", size.x, size.y);

    let place = |app: &mut App, angle: f32| {
        let (transform, projection) = bevy_camera_for(&orbit_camera(target, radius, up, angle, size));
        app.world_mut().entity_mut(camera).insert((transform, Projection::Perspective(projection)));
    };
    if let Some(e) = weather {
        // Until the effect has simulated `pre_roll` frames: its build, and — stepped in the
        // render world — its reports take a few updates more than that.
        let stats = |app: &App| app.world().get::<WeatherStats>(e).cloned().unwrap_or_default();
        for _ in 0..args.pre_roll.saturating_mul(4) + 100 {
            let s = stats(&app);
            if s.frame as usize >= args.pre_roll || s.last_error.is_some() {
                break;
            }
            app.update();
        }
        let stats = stats(&app);
        if let Some(error) = &stats.last_error {
            bail!("the weather effect failed: {error}");
        }
        println!(
            "weather: {} on {}; {} frames simulated, {} moving, {} collided, {} drawn",
            stats.preset, stats.backend, stats.frame, stats.live, stats.collided_total, stats.particles_drawn
        );
    }
    let frames = args.frames.max(1);
    for k in 0..frames {
        place(&mut app, std::f32::consts::TAU * k as f32 / frames as f32);
        for _ in 0..=SETTLE_FRAMES {
            app.update();
        }
        let Some(data) = latest.lock().unwrap_or_else(|e| e.into_inner()).take() else {
            bail!("frame {k}: no image was read back");
        };
        let file = args.out.join(format!("frame_{k:03}.png"));
        write_png(Path::new(&file), size.x, size.y, &unpad_rows(data, size))?;
    }
    println!("wrote {frames} frames to {}", args.out.display());

    for k in 0..WARMUP_FRAMES {
        place(&mut app, 0.01 * k as f32);
        app.update();
    }
    let device = app.sub_app(RenderApp).world().resource::<RenderDevice>().clone();
    let timed = args.timed.max(1);
    let start = Instant::now();
    for k in 0..timed {
        place(&mut app, std::f32::consts::TAU * k as f32 / timed as f32);
        app.update();
    }
    device.poll(PollType::wait_indefinitely()).context("waiting for the GPU")?;
    let ms = start.elapsed().as_secs_f64() * 1e3 / timed as f64;
    println!("{ms:.1} ms/frame over {timed} frames ({:.1} fps)", 1e3 / ms);

    let store = app.world().resource::<DiagnosticsStore>();
    for span in [PROJECT_SORT_SPAN, DRAW_SPAN] {
        for clock in ["elapsed_gpu", "elapsed_cpu"] {
            let path = bevy::diagnostic::DiagnosticPath::from_components(["render", span, clock]);
            if let Some(avg) = store.get(&path).and_then(|d| d.average()) {
                println!("  {span} {clock}: {avg:.2} ms");
            }
        }
    }
    Ok(())
}
