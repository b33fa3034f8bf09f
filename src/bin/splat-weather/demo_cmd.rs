//! `demo`, the README's main job: simulate an effect on the embedded demo scene (or a given
//! scene) and render an orbit of it to a GIF and PNG frames.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use clap::Args;

use bevy_splat_weather::bake::BakedEffect;
use bevy_splat_weather::dynamics::BakedPlayback;
use bevy_splat_weather::effects::compose::FrameComposer;
use bevy_splat_weather::effects::look::Look;
use bevy_splat_weather::effects::trajectory::TrajectoryFileWriter;
use bevy_splat_weather::render::RenderOptions;

use crate::render_cmd::{FrameSink, load_baked, parse_size, scene_views, views_line};
use crate::simulate_cmd::{emission_line, new_simulation, run_header};
use crate::{MeshChoice, ensure_parent, load_preset_arg, load_scene};

/// Simulated frames of the default demo: 250 frames × 4 ms = 1 s of weather, long enough for
/// snow emitted at the top of the box to fall (≈ 90 frames) and build up on the bench, and
/// short enough for the whole job to take a couple of minutes on 2 cores.
const DEMO_FRAMES: u32 = 250;

/// Arguments of `demo`.
#[derive(Args, Debug, Clone)]
pub struct DemoArgs {
    /// Effect: snowfall, rainfall, sandstorm, fog, or a .weather.ron file.
    #[arg(long, default_value = "snowfall")]
    pub effect: String,
    /// Scene splat file (default: the embedded demo scene with its exact collision mesh).
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Collision mesh (.glb, .gltf, .ply, .obj); `auto` (the default): extracted from the
    /// splats and cached (the demo scene: its exact mesh); `none`: only the ground collides.
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    /// The scene's up axis (+y, -y, +z, ...).
    #[arg(long)]
    pub up: Option<String>,
    /// Simulated frames (default 250, or the preset's count when smaller).
    #[arg(long)]
    pub frames: Option<u32>,
    /// Render every N-th simulated frame.
    #[arg(long, default_value_t = 5)]
    pub every: u32,
    /// Image size, WIDTHxHEIGHT.
    #[arg(long, default_value = "480x320")]
    pub size: String,
    /// Degrees the camera orbits over the clip (inside the scene at eye height, or along the
    /// ring of the cameras.json beside the scene).
    #[arg(long, default_value_t = 60.0)]
    pub orbit_degrees: f32,
    /// The scene's training cameras (INRIA cameras.json): the clip follows their ring
    /// (default: a cameras.json beside the scene file, if any).
    #[arg(long)]
    pub cameras: Option<PathBuf>,
    /// Emitter seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder: `<out>/<effect>.gif` and `<out>/<effect>/frame_*.png`.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Also write the simulated trajectory (.wtraj; large: every particle of every frame).
    #[arg(long)]
    pub traj: Option<PathBuf>,
    /// GIF frames per second.
    #[arg(long, default_value_t = 12)]
    pub fps: u32,
    /// Play a baked effect (.baked.ron from `bake`; its preset replaces --effect).
    #[arg(long)]
    pub baked: Option<PathBuf>,
    /// Play the baked effect even on another scene than the one it was baked on.
    #[arg(long)]
    pub allow_other_scene: bool,
}

/// Run the demo: one pass that steps the simulation, composes each selected frame and
/// rasterises it (no trajectory file unless `--traj` is given: a 250-frame snowfall
/// trajectory is over a gigabyte).
pub fn run(args: &DemoArgs) -> Result<()> {
    let started = Instant::now();
    let (width, height) = parse_size(&args.size)?;
    if args.every == 0 {
        bail!("--every 0: must be at least 1");
    }
    let mut preset = match &args.baked {
        Some(path) => BakedEffect::load(path)?.preset,
        None => load_preset_arg(&args.effect)?,
    };
    let frames = args.frames.unwrap_or(DEMO_FRAMES.min(preset.frames));
    if frames == 0 {
        bail!("--frames 0: must be at least 1");
    }
    preset.frames = frames;
    let stem = if args.baked.is_some() { format!("{}-baked", preset.name) } else { preset.name.clone() };
    let mesh = MeshChoice::from_arg(args.mesh.as_deref(), MeshChoice::Auto);
    let mut scene = load_scene(args.scene.as_deref(), &mesh, args.up.as_deref())?;
    if args.cameras.is_some() {
        scene.cameras.clone_from(&args.cameras);
    }
    println!(
        "scene:      {} ({} Gaussians, {} stationary)",
        scene.name,
        scene.cloud.len(),
        scene.prepared.stationary.len()
    );
    println!(
        "effect:     {stem} ({frames} frames × {} s, {}³ grid, seed {}), rendering every {} frame(s) at {width}×{height}",
        preset.frame_dt, preset.grid_resolution, args.seed, args.every
    );
    let mut sim = new_simulation(&scene, &preset, args.seed)?;
    println!("emission:   {}", emission_line(&preset, &sim));
    let frame = scene.prepared.frame;
    let header = run_header(&scene, &sim, &preset, args.seed);
    let mut composer = FrameComposer::new(Look::from_header(&header), scene.wetness_bounds);
    let mut playback = match &args.baked {
        Some(path) => {
            let baked = load_baked(path, &header, &scene.cloud, args.allow_other_scene)?;
            Some(BakedPlayback::new(baked.dynamics, &composer, frame))
        }
        None => None,
    };
    let mut writer = match &args.traj {
        Some(path) => {
            ensure_parent(path)?;
            Some(TrajectoryFileWriter::create(path, &header)?)
        }
        None => None,
    };
    // Render the last frame of every group of `every`, so the clip ends on the final frame.
    let rendered: Vec<u32> = (0..frames).filter(|f| (f + 1) % args.every == 0 || f + 1 == frames).collect();
    let cameras = scene_views(&scene, &frame, rendered.len(), args.orbit_degrees, width, height)?;
    println!("views:      {}", views_line(&scene));
    let out_dir = args.out.join(&stem);
    let gif = args.out.join(format!("{stem}.gif"));
    let options = RenderOptions::default();
    let mut sink = FrameSink::create(&out_dir, Some(&gif), width, height, args.fps, options, rendered.len())?;
    let mut sim_secs = 0.0;
    let mut next = 0;
    for f in 0..frames {
        let t = Instant::now();
        let outcome = sim.step()?;
        sim_secs += t.elapsed().as_secs_f64();
        if let Some(w) = writer.as_mut() {
            w.write_frame(&outcome.record)?;
        }
        composer.push(&outcome.record);
        if let Some(p) = playback.as_mut() {
            p.advance(&composer);
        }
        sink.bar().set_message(format!(
            "sim frame {}/{frames}, {} live, {} collided",
            f + 1,
            sim.live(),
            sim.totals().collided
        ));
        if rendered.get(next) == Some(&f) {
            let cloud = match &playback {
                Some(p) => composer.compose_with(&scene.cloud, &p.weather_gaussians(&composer)),
                None => composer.compose(&scene.cloud),
            };
            sink.render_frame(&cloud, &cameras[next], f)?;
            next += 1;
        }
    }
    let summary = sink.finish()?;
    if let Some(w) = writer {
        w.finish()?;
    }
    let totals = sim.totals();
    println!("== summary");
    println!("effect:     {stem} on {}", scene.name);
    println!(
        "simulation: {frames} frames in {sim_secs:.1} s ({:.0} ms/frame): {} emitted, {} collided with surfaces, {} still falling, {} left the box",
        sim_secs * 1e3 / f64::from(frames),
        totals.emitted,
        totals.collided,
        sim.live(),
        totals.removed
    );
    if let Some(cover) = composer.cover() {
        println!("snow cover: {} of {} cells above 0.5", cover.cells_above(0.5), cover.values.len());
    }
    println!(
        "rendering:  {} frames at {width}×{height}, {:.0} ms/frame (CPU rasteriser), up to {} Gaussians -> {}/",
        summary.frames,
        summary.mean_ms,
        summary.max_gaussians,
        out_dir.display()
    );
    if let Some(p) = &args.traj {
        println!("trajectory: {}", p.display());
    }
    println!("GIF:        {}", gif.display());
    println!("total:      {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}
