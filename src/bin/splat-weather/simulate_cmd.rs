//! `splat-weather simulate` and `sim-stats`: the weather physics on a scene, written as a
//! `.wtraj`, with checkpoints and `--resume`; per-frame statistics of a written trajectory.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;

use bevy_splat_weather::effects::EffectPreset;
use bevy_splat_weather::effects::simulation::{SimulationSetup, WeatherSimulation};
use bevy_splat_weather::effects::trajectory::checkpoint::checkpoint_path;
use bevy_splat_weather::effects::trajectory::{
    TrajectoryFileWriter, TrajectoryFlags, TrajectoryHeader, summarize_trajectory,
};
use bevy_splat_weather::hash::{FNV_OFFSET, fnv1a64_update};

use crate::{LoadedScene, MeshChoice, ensure_parent, load_preset_arg, load_scene};

/// `splat-weather simulate`.
#[derive(Args)]
pub struct SimulateArgs {
    /// Scene splat file (default: the embedded demo scene, with its exact collision mesh).
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Effect: snowfall, rainfall, sandstorm, fog, or a .weather.ron file.
    #[arg(long, default_value = "snowfall")]
    pub effect: String,
    /// Collision mesh (.glb, .gltf, .ply, .obj); `auto` (the default): extracted from the
    /// splats, cached by the scene's content (the demo scene: its exact mesh); `none`: only
    /// the ground plane collides (weather falls through the scene's objects).
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    /// Number of frames (default: the preset's, 500).
    #[arg(long)]
    pub frames: Option<u32>,
    /// Emitter seed: the same seed gives a bit-identical trajectory.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The scene's up axis (+y, -y, +z, ...). Default: the ground plane is searched at both
    /// ends of the file's y axis (COLMAP/INRIA captures are often y-down); z-up scenes such
    /// as fox.ply need `--up +z`.
    #[arg(long)]
    pub up: Option<String>,
    /// Output trajectory.
    #[arg(long, default_value = "out/simulation.wtraj")]
    pub out: PathBuf,
    /// Where the frames run: `cpu`, or `gpu` (a headless wgpu device: the particles stay on it
    /// and emission, the substeps, freezing, snapping, accumulation and compaction run as
    /// kernels). Both write the same kind of .wtraj.
    #[arg(long, default_value = "cpu")]
    pub backend: String,
    /// Write a checkpoint every N frames, so a killed run continues with `--resume`; 0: no
    /// checkpoints. Frames go to `<out>.partial` until the run finishes.
    #[arg(long, default_value_t = 50)]
    pub checkpoint_every: u32,
    /// Continue the run of `--out` from its last checkpoint (`<out>.checkpoint`), given the
    /// same scene, mesh, effect, frames, seed and backend: the finished file is identical to
    /// an uninterrupted run's.
    #[arg(long)]
    pub resume: bool,
}

/// The weather simulation of `preset` on a loaded scene.
pub fn new_simulation(scene: &LoadedScene, preset: &EffectPreset, seed: u64) -> Result<WeatherSimulation> {
    Ok(WeatherSimulation::new(SimulationSetup {
        preset,
        frame: scene.prepared.frame,
        stationary: &scene.prepared.stationary,
        mesh: scene.mesh.clone(),
        footprint: scene.prepared.footprint.clone(),
        seed,
    })?)
}

/// How many particles a run emits: the rate, the ground it falls on, the mean batch.
pub fn emission_line(preset: &EffectPreset, sim: &WeatherSimulation) -> String {
    let area = sim.volume().ground_area(sim.sim_frame());
    format!(
        "{:.0} particles/s per scene unit² over {area:.2} scene units² of ground: {:.2} per batch every {} frame(s)",
        preset.density(area),
        preset.mean_batch_size(area),
        preset.emitter.interval_frames
    )
}

/// The trajectory header of a run of `sim` on a loaded scene.
pub fn run_header(scene: &LoadedScene, sim: &WeatherSimulation, preset: &EffectPreset, seed: u64) -> TrajectoryHeader {
    let mut header = TrajectoryHeader::new(preset.clone(), *sim.sim_frame());
    header.seed = seed;
    header.scene_gaussians = scene.cloud.len() as u64;
    header.flags =
        TrajectoryFlags { has_wetness: preset.collision.wetness.is_some(), collision_mesh: scene.mesh.is_some() };
    header.volume = sim.volume().clone();
    header
}

/// `--backend cpu|gpu`: whether the MPM runs on the GPU.
fn parse_backend(text: &str) -> Result<bool> {
    match text {
        "cpu" => Ok(false),
        "gpu" if cfg!(feature = "gpu") => Ok(true),
        "gpu" => bail!("--backend gpu: this build has no GPU solver (build with the `gpu` feature)"),
        other => bail!("--backend {other}: expected cpu or gpu"),
    }
}

/// Moves `sim`'s MPM onto a headless GPU device; returns the adapter's name.
#[cfg(feature = "gpu")]
fn simulate_on_gpu(sim: &mut WeatherSimulation) -> Result<String> {
    let context = bevy_splat_weather::sim::gpu::GpuContext::headless()?;
    let name = context.adapter.clone();
    sim.use_gpu(std::sync::Arc::new(context))?;
    Ok(name)
}

#[cfg(not(feature = "gpu"))]
fn simulate_on_gpu(_: &mut WeatherSimulation) -> Result<String> {
    bail!("this build has no GPU solver")
}

/// `simulate`: load the scene and run the effect.
pub fn run(args: &SimulateArgs) -> Result<()> {
    let gpu = parse_backend(&args.backend)?;
    if args.resume && args.checkpoint_every == 0 {
        bail!("--resume needs checkpoints: drop --checkpoint-every 0");
    }
    let scene = load_scene(
        args.scene.as_deref(),
        &MeshChoice::from_arg(args.mesh.as_deref(), MeshChoice::Auto),
        args.up.as_deref(),
    )?;
    simulate(&scene, args, gpu)
}

/// What a checkpoint's run key must cover besides the trajectory header: the scene's and the
/// collision mesh's content and the backend (the GPU's fixed-point P2G rounds differently).
fn inputs_key(scene: &LoadedScene, gpu: bool) -> u64 {
    let mut h = fnv1a64_update(FNV_OFFSET, &scene.cloud.content_hash().to_le_bytes());
    if let Some(mesh) = &scene.mesh {
        let m = mesh.mesh();
        h = fnv1a64_update(h, bytemuck::cast_slice(&m.positions));
        h = fnv1a64_update(h, bytemuck::cast_slice(&m.indices));
    }
    fnv1a64_update(h, &[u8::from(gpu)])
}

/// Run the effect on a loaded scene and write the trajectory, checkpointing every
/// `--checkpoint-every` frames (or continuing from the last checkpoint with `--resume`).
fn simulate(scene: &LoadedScene, args: &SimulateArgs, gpu: bool) -> Result<()> {
    let (seed, out) = (args.seed, args.out.as_path());
    let started = Instant::now();
    let mut preset = load_preset_arg(&args.effect)?;
    if let Some(f) = args.frames {
        if f == 0 {
            bail!("--frames 0: must be at least 1");
        }
        preset.frames = f;
    }
    let prepared = &scene.prepared;
    let cloud = &scene.cloud;
    println!("scene:    {} ({} Gaussians, {} stationary)", scene.name, cloud.len(), prepared.stationary.len());
    println!("collider: {}", scene.mesh_source);
    println!("ground:   {}", prepared.ground);
    println!(
        "effect:   {} ({} frames × {} s, {}³ grid, seed {seed})",
        preset.name, preset.frames, preset.frame_dt, preset.grid_resolution
    );
    let mut sim = new_simulation(scene, &preset, seed)?;
    println!("emission: {}", emission_line(&preset, &sim));
    println!(
        "memory:   up to {} particles at once, within {}",
        bevy_splat_weather::limits::grouped(sim.max_particles() as u64),
        sim.memory_limit()
    );
    let header = run_header(scene, &sim, &preset, seed);
    ensure_parent(out)?;
    let inputs = inputs_key(scene, gpu);
    let every = args.checkpoint_every;
    let mut writer = if args.resume {
        let w = TrajectoryFileWriter::resume(out, &header, inputs, &mut sim).context("--resume")?;
        println!("resumed:  at frame {} of {} ({})", sim.frame_index(), preset.frames, checkpoint_path(out).display());
        w
    } else if every > 0 {
        TrajectoryFileWriter::create_resumable(out, &header, inputs)?
    } else {
        TrajectoryFileWriter::create(out, &header)?
    };
    if gpu {
        println!("backend:  MPM on the GPU: {}", simulate_on_gpu(&mut sim)?);
    }
    let first = sim.frame_index();
    let bar = indicatif::ProgressBar::new(u64::from(preset.frames));
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} frame {pos}/{len} {msg} ETA {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_position(u64::from(first));
    let sim_started = Instant::now();
    let mut checkpointed = (every > 0).then_some(first);
    let resumable = |e: anyhow::Error, at: Option<u32>| match at {
        Some(frame) if frame > 0 => anyhow::anyhow!("{e:#}; the run can continue from frame {frame} with --resume"),
        _ => e,
    };
    while sim.frame_index() < preset.frames {
        let t = Instant::now();
        let step = sim.step().map_err(anyhow::Error::from).and_then(|o| {
            writer.write_frame(&o.record)?;
            Ok(o)
        });
        let outcome = step.map_err(|e| resumable(e, checkpointed))?;
        let done = sim.frame_index();
        if every > 0 && done % every == 0 && done < preset.frames {
            writer.checkpoint(&mut sim).map_err(|e| resumable(e.into(), checkpointed))?;
            checkpointed = Some(done);
        }
        let totals = sim.totals();
        bar.set_message(format!(
            "live {:>6} collided {:>7} {:>2} substeps {:>6.1} ms/frame",
            sim.live(),
            totals.collided,
            outcome.substeps,
            t.elapsed().as_secs_f64() * 1e3
        ));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let sim_secs = sim_started.elapsed().as_secs_f64();
    writer.finish().map_err(|e| resumable(e.into(), checkpointed))?;
    let bytes = std::fs::metadata(out).map(|m| m.len()).unwrap_or(0);
    let t = sim.totals();
    let ran = preset.frames - first;
    let resumed = if first > 0 { format!(" (resumed at frame {first})") } else { String::new() };
    println!(
        "simulated {ran} frames{resumed} in {:.1} s ({:.1} ms/frame): {} emitted, {} collided with surfaces, {} left the box, {} still moving",
        sim_secs,
        sim_secs * 1e3 / f64::from(ran.max(1)),
        t.emitted,
        t.collided,
        t.removed,
        sim.live()
    );
    println!(
        "solver:   {} substeps, {:.2} M particle-substeps/s",
        t.substeps,
        t.particle_substeps as f64 / sim_secs.max(1e-9) / 1e6
    );
    if let Some(w) = sim.wetness() {
        println!("wetness:  {} wet cells (> 0.01), total {:.1}", w.cells_above(0.01), w.total());
    }
    println!(
        "wrote {} ({:.1} MB) in {:.1} s total",
        out.display(),
        bytes as f64 / 1e6,
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// `sim-stats`: per-frame counts and totals of a trajectory.
pub fn sim_stats(file: &Path, every: usize) -> Result<()> {
    let (header, summary) = summarize_trajectory(file)?;
    println!(
        "{}: {} ({} frames planned, seed {}, {}³ grid, {} scene Gaussians)",
        file.display(),
        header.preset.name,
        header.frames_planned,
        header.seed,
        header.grid_resolution,
        header.scene_gaussians
    );
    println!("{:>6} {:>8} {:>8} {:>8} {:>10} {:>10}", "frame", "time s", "live", "collided", "mean |v|", "max |v|");
    let every = every.max(1);
    for (k, f) in summary.frames.iter().enumerate() {
        if k % every == 0 || k + 1 == summary.frames.len() {
            println!(
                "{:>6} {:>8.3} {:>8} {:>8} {:>10.4} {:>10.4}",
                f.frame, f.time, f.live, f.collided_total, f.mean_speed, f.max_speed
            );
        }
    }
    println!(
        "totals: {} frames, {} collided, peak {} live, mean speed {:.4}, max speed {:.4} (scene units/s)",
        summary.frames.len(),
        summary.total_collided,
        summary.peak_live,
        summary.mean_speed,
        summary.max_speed
    );
    let bytes = std::fs::metadata(file).map(|m| m.len()).unwrap_or(0);
    let frames = summary.frames.len().max(1) as f64;
    let particle_frames: u64 = summary.frames.iter().map(|f| f.live).sum();
    println!(
        "size:   {:.1} MB, {:.1} kB per frame, {:.2} bytes per moving particle per frame",
        bytes as f64 / 1e6,
        bytes as f64 / frames / 1e3,
        bytes as f64 / particle_frames.max(1) as f64
    );
    Ok(())
}
