//! `bake`: train the neural dynamics of a simulated effect against a guidance and write a
//! `.baked.ron`, with checkpoints, resume, Ctrl-C, a progress line and a report.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;

use bevy_splat_weather::bake::asset::{BakeMetadata, FinalLosses, utc_now};
use bevy_splat_weather::bake::cameras::training_cameras;
use bevy_splat_weather::bake::checkpoint::{Checkpoint, fingerprint};
use bevy_splat_weather::bake::report;
use bevy_splat_weather::bake::trainer::LossValues;
use bevy_splat_weather::bake::{
    Bake, BakeInputs, BakeOptions, BakedEffect, ClipStart, Guidance, PhysicsOnly, ReferenceClip, Regularisers,
    StepRecord, TrainingRun, Weighting,
};
use bevy_splat_weather::dynamics::DynamicsConfig;
use bevy_splat_weather::effects::trajectory::{TrajectoryHeader, TrajectoryReader};
use bevy_splat_weather::hash::hex;
use bevy_splat_weather::render::RenderOptions;
use bevy_splat_weather::scene::camera::json::read_cameras;

use crate::render_cmd::parse_size;
use crate::{LoadedScene, MeshChoice, ensure_parent, load_scene};

mod cogvideox;
pub use cogvideox::CogVideoXArgs;

/// Steps averaged for the final losses in the metadata and summary.
const FINAL_LOSS_STEPS: usize = 20;
/// Frames of the report's physics-vs-baked strip.
const STRIP_FRAMES: usize = 4;

/// Arguments of `bake`.
#[derive(Args, Debug, Clone)]
pub struct BakeArgs {
    /// Scene splat file (default: the embedded demo scene).
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// The trajectory to train on (`simulate --out`).
    #[arg(long)]
    pub traj: PathBuf,
    /// The collision mesh the trajectory was simulated with (rain's wetness needs its bounds):
    /// a file, `auto` or `none`. Default: `auto` when the trajectory collided with a mesh, else
    /// `none`.
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    /// The scene's up axis, as for `simulate`.
    #[arg(long)]
    pub up: Option<String>,
    /// Training cameras (INRIA cameras.json); default: generated capture-style rings.
    #[arg(long)]
    pub cameras: Option<PathBuf>,
    /// `none` (physics only), `reference:DIR` (frames to bake toward, from `render`), or
    /// `cogvideox:DIR` (Video-SDS with an export of tools/export_cogvideox.py).
    #[arg(long, default_value = "none")]
    pub guidance: String,
    /// Options of `--guidance cogvideox:DIR`.
    #[command(flatten)]
    pub cogvideox: CogVideoXArgs,
    /// Optimisation steps.
    #[arg(long, default_value_t = 1000)]
    pub steps: u32,
    /// Render size of the clips, WIDTHxHEIGHT.
    #[arg(long, default_value = "720x480")]
    pub size: String,
    /// Frames per clip.
    #[arg(long, default_value_t = 9)]
    pub clip_frames: u32,
    /// Seed of the networks and of the view / clip / noise draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Initial learning rate (cosine-annealed to 5 % of it).
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f32,
    /// `adaptive` (×|L_guid|, the paper's) or `constant:VALUE` (the constant-λ ablations).
    #[arg(long, default_value = "adaptive")]
    pub weighting: String,
    /// Regularisers to switch off: any of xyz, vel, rot, app (comma separated).
    #[arg(long, value_delimiter = ',')]
    pub without: Vec<String>,
    /// Appearance only, trajectories fixed to the simulation (the paper's w/o PG).
    #[arg(long)]
    pub no_motion: bool,
    /// No angular velocity (the fixed-rotation ablation).
    #[arg(long)]
    pub fixed_rotation: bool,
    /// One appearance per class instead of per particle (the fixed-appearance ablation).
    #[arg(long)]
    pub fixed_appearance: bool,
    /// Embedding widths: 12 (the authors' code) or 24 (the supplement).
    #[arg(long, default_value_t = 12)]
    pub embedding: usize,
    /// Back-propagate through the whole clip instead of detaching between frames.
    #[arg(long)]
    pub through_time: bool,
    /// Where a training clip starts: `simulation` (the simulated states, the authors' code)
    /// or `played[:REFRESH[:INTERVAL]]` (the networks' own playback from frame 0, replayed
    /// every REFRESH steps, default 25, kept every INTERVAL frames, default 10).
    #[arg(long, default_value = "simulation")]
    pub clip_start: String,
    /// Write a checkpoint every N steps (0: only on Ctrl-C and at the end).
    #[arg(long, default_value_t = 50)]
    pub checkpoint_every: u32,
    /// Continue from the checkpoint next to --out.
    #[arg(long)]
    pub resume: bool,
    /// Write the bake report (loss curves, drift, physics-vs-baked strip) into this folder.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// The baked effect to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// Where the checkpoint of `out` lives: `<out>.checkpoint.ron`.
pub fn checkpoint_path(out: &Path) -> PathBuf {
    let mut name = out.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".checkpoint.ron");
    out.with_file_name(name)
}

fn parse_weighting(s: &str) -> Result<Weighting> {
    match s.split_once(':') {
        None if s == "adaptive" => Ok(Weighting::Adaptive),
        Some(("constant", v)) => {
            let c: f64 = v.parse().with_context(|| format!("--weighting {s}: {v} is not a number"))?;
            if !(c.is_finite() && c >= 0.0) {
                bail!("--weighting {s}: the constant must be finite and ≥ 0");
            }
            Ok(Weighting::Constant(c))
        }
        _ => bail!("--weighting {s}: expected `adaptive` or `constant:VALUE`"),
    }
}

/// Replays of the whole run every this many steps by default (`--clip-start played`).
const DEFAULT_PLAYED_REFRESH: u32 = 25;
/// Frames between kept played states by default.
const DEFAULT_PLAYED_INTERVAL: u32 = 10;

fn parse_clip_start(s: &str) -> Result<ClipStart> {
    let mut parts = s.split(':');
    match parts.next() {
        Some("simulation") if parts.next().is_none() => Ok(ClipStart::Simulation),
        Some("played") => {
            let mut number = |name: &str, default: u32| -> Result<u32> {
                match parts.next() {
                    None => Ok(default),
                    Some(v) => match v.parse::<u32>() {
                        Ok(n) if n >= 1 => Ok(n),
                        _ => bail!("--clip-start {s}: {name} `{v}` must be a whole number ≥ 1"),
                    },
                }
            };
            let refresh = number("REFRESH", DEFAULT_PLAYED_REFRESH)?;
            let interval = number("INTERVAL", DEFAULT_PLAYED_INTERVAL)?;
            if parts.next().is_some() {
                bail!("--clip-start {s}: expected played[:REFRESH[:INTERVAL]]");
            }
            Ok(ClipStart::Played { refresh, interval })
        }
        _ => bail!("--clip-start {s}: expected `simulation` or `played[:REFRESH[:INTERVAL]]`"),
    }
}

fn parse_without(list: &[String]) -> Result<Regularisers> {
    let mut r = Regularisers::default();
    for w in list {
        match w.trim() {
            "xyz" => r.position = false,
            "vel" => r.velocity = false,
            "rot" => r.rotation = false,
            "app" => r.appearance = false,
            other => bail!("--without {other}: expected xyz, vel, rot or app"),
        }
    }
    Ok(r)
}

/// The options of `args` (everything but the inputs).
fn options(args: &BakeArgs) -> Result<BakeOptions> {
    let (width, height) = parse_size(&args.size)?;
    if args.clip_frames == 0 || args.steps == 0 {
        bail!("--steps and --clip-frames must be at least 1");
    }
    if ![12, 24].contains(&args.embedding) {
        bail!("--embedding {}: expected 12 (the authors' code) or 24 (the supplement)", args.embedding);
    }
    if !(args.lr.is_finite() && args.lr > 0.0) {
        bail!("--lr {}: must be finite and > 0", args.lr);
    }
    let e = args.embedding;
    let dynamics = DynamicsConfig {
        position_embedding: e,
        velocity_embedding: e,
        time_embedding: e,
        motion: !args.no_motion,
        rotation: !args.fixed_rotation,
        shared_appearance: args.fixed_appearance,
        ..DynamicsConfig::default()
    };
    Ok(BakeOptions {
        steps: args.steps,
        clip_frames: args.clip_frames,
        width,
        height,
        seed: args.seed,
        learning_rate: args.lr,
        weighting: parse_weighting(&args.weighting)?,
        regularisers: parse_without(&args.without)?,
        dynamics,
        through_time: args.through_time,
        clip_start: parse_clip_start(&args.clip_start)?,
        ..BakeOptions::default()
    })
}

/// The guidance of `--guidance`, and what of its settings goes into the checkpoint's
/// fingerprint besides its description.
fn guidance(args: &BakeArgs, header: &TrajectoryHeader, options: &BakeOptions) -> Result<(Box<dyn Guidance>, String)> {
    let spec = args.guidance.as_str();
    let cogvideox = spec.starts_with("cogvideox:");
    if !cogvideox && let Some(flag) = args.cogvideox.given_flag() {
        bail!("{flag} is an option of --guidance cogvideox:DIR (this bake uses --guidance {spec})");
    }
    match spec.split_once(':') {
        None if spec == "none" => Ok((Box::new(PhysicsOnly), String::new())),
        Some(("reference", dir)) => {
            Ok((Box::new(ReferenceClip::load(Path::new(dir), options.width, options.height)?), String::new()))
        }
        Some(("cogvideox", dir)) => cogvideox::guidance(Path::new(dir), &args.cogvideox, &header.preset, options),
        _ => bail!("--guidance {spec}: expected none, reference:DIR or cogvideox:DIR"),
    }
}

/// Mean of the last steps' losses.
fn final_losses(history: &[StepRecord]) -> FinalLosses {
    let tail = &history[history.len().saturating_sub(FINAL_LOSS_STEPS)..];
    let n = tail.len().max(1) as f64;
    let mean = |f: &dyn Fn(&StepRecord) -> f64| tail.iter().map(f).sum::<f64>() / n;
    let values = |f: &dyn Fn(&StepRecord) -> LossValues| LossValues {
        position: mean(&|r| f(r).position),
        velocity: mean(&|r| f(r).velocity),
        rotation: mean(&|r| f(r).rotation),
        opacity: mean(&|r| f(r).opacity),
        scale: mean(&|r| f(r).scale),
        color: mean(&|r| f(r).color),
    };
    FinalLosses {
        guidance: mean(&|r| r.guidance),
        total: mean(&|r| r.total),
        active: values(&|r| r.active),
        collided: values(&|r| r.collided),
        over_steps: tail.len() as u32,
    }
}

/// `bake`.
pub fn run(args: &BakeArgs) -> Result<()> {
    let started = Instant::now();
    let options = options(args)?;
    // Cheap checks before anything heavy: the trajectory's header, the guidance, the output.
    let header = TrajectoryReader::open(&args.traj)?.header().clone();
    let (guidance, guidance_settings) = guidance(args, &header, &options)?;
    ensure_parent(&args.out)?;
    let mesh = MeshChoice::from_arg(args.mesh.as_deref(), MeshChoice::default_for(&header));
    let scene: LoadedScene = load_scene(args.scene.as_deref(), &mesh, args.up.as_deref())?;
    if header.scene_gaussians != 0 && header.scene_gaussians != scene.cloud.len() as u64 {
        bail!(
            "{}: simulated on a scene of {} Gaussians, but {} has {}: pass the scene the trajectory was simulated on",
            args.traj.display(),
            header.scene_gaussians,
            scene.name,
            scene.cloud.len()
        );
    }
    let cameras = match &args.cameras {
        Some(path) => read_cameras(path)?.into_iter().map(|c| c.camera).collect(),
        None => training_cameras(&header.frame, scene.orbit, options.width, options.height),
    };
    println!("scene:     {} ({} Gaussians)", scene.name, scene.cloud.len());
    let load_started = Instant::now();
    let run = TrainingRun::load(&args.traj, scene.wetness_bounds)?;
    println!(
        "run:       {} — {} frames, up to {} moving and {} collided particles (read in {:.1} s)",
        args.traj.display(),
        run.len(),
        run.peak_active(),
        run.collided.len(),
        load_started.elapsed().as_secs_f64()
    );
    let scene_hash = scene.cloud.content_hash();
    let describe = guidance.describe();
    let mut bake = Bake::new(options.clone(), BakeInputs { scene: &scene.cloud, run: &run, cameras, guidance })?;
    // The guidance's gradient-changing settings belong to the fingerprint too (a resume with
    // another --sds or --guidance-scale is another bake); none and reference have none.
    let fingerprinted =
        if guidance_settings.is_empty() { describe.clone() } else { format!("{describe} ({guidance_settings})") };
    let print = fingerprint(&options, scene_hash, run.content_hash, &fingerprinted);
    let checkpoint = checkpoint_path(&args.out);
    if args.resume {
        if checkpoint.is_file() {
            let state = Checkpoint::load(&checkpoint)?.into_state(&print, bake.state(), &checkpoint)?;
            println!("resuming:  {} at step {}", checkpoint.display(), state.step);
            bake.restore(state);
        } else {
            println!("resuming:  no checkpoint at {}: starting from step 0", checkpoint.display());
        }
    }
    println!(
        "bake:      {} steps of {}-frame clips at {}×{}, {} views, guidance {describe}, {} parameters",
        options.steps,
        options.clip_frames,
        options.width,
        options.height,
        bake.cameras().len(),
        bake.state().dynamics.parameter_count()
    );

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // Without a handler (e.g. one is installed already) Ctrl-C simply ends the process;
        // the last periodic checkpoint remains.
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst));
    }
    let bar = indicatif::ProgressBar::new(u64::from(options.steps));
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:24} step {pos}/{len} {msg} ETA {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_position(u64::from(bake.state().step));
    let loop_started = Instant::now();
    let first_step = bake.state().step;
    while !bake.finished() {
        let r = bake.step()?;
        let stages: String = r.guidance_stages.iter().map(|(n, s)| format!(" {n} {s:.2}")).collect();
        let stages = if stages.is_empty() { stages } else { format!(" [{}]", stages.trim_start()) };
        bar.set_message(format!(
            "L_guid {:.3e} xyz {:.2e} vel {:.2e} app {:.2e}/{:.2e} drift {:.2e} | {:.2} s (render {:.2}+{:.2}, guid {:.2}{stages}, nets {:.2}+{:.2})",
            r.guidance,
            r.active.position,
            r.active.velocity,
            r.active.color,
            r.collided.color,
            r.drift,
            r.timings.total,
            r.timings.scene + r.timings.forward_render,
            r.timings.backward_render,
            r.timings.guidance,
            r.timings.forward_networks,
            r.timings.backward_networks
        ));
        bar.inc(1);
        let step = bake.state().step;
        let due = args.checkpoint_every > 0 && step % args.checkpoint_every == 0 && !bake.finished();
        if due || stop.load(Ordering::SeqCst) {
            Checkpoint::of(bake.state(), print.clone()).save(&checkpoint)?;
        }
        if stop.load(Ordering::SeqCst) {
            bar.abandon();
            println!(
                "interrupted at step {step}: checkpoint written to {}; continue with the same command and --resume",
                checkpoint.display()
            );
            std::process::exit(130);
        }
    }
    bar.finish_and_clear();
    let steps_done = bake.state().step - first_step;
    let secs = loop_started.elapsed().as_secs_f64();
    Checkpoint::of(bake.state(), print).save(&checkpoint)?;

    // Play the result from frame 0 for the Avg. Drift (and the report's strip).
    let camera = bake.cameras()[0];
    let strip: Vec<u32> = if args.report.is_some() {
        (1..=STRIP_FRAMES as u32).map(|k| k * (run.len() - 1) / STRIP_FRAMES as u32).collect()
    } else {
        Vec::new()
    };
    let render_options = RenderOptions { background: options.background, ..RenderOptions::default() };
    let (drift, strip_frames) = report::play(
        &args.traj,
        scene.wetness_bounds,
        &bake.state().dynamics,
        &scene.cloud,
        &camera,
        &strip,
        &render_options,
    )?;
    let history = &bake.state().history;
    let losses = final_losses(history);
    let metadata = BakeMetadata {
        scene_hash: hex(scene_hash),
        scene_gaussians: scene.cloud.len() as u64,
        trajectory_hash: hex(run.content_hash),
        trajectory_seed: run.header.seed,
        trajectory_frames: run.len(),
        steps: bake.state().step,
        guidance: describe,
        weighting: options.weighting,
        through_time: options.through_time,
        clip_frames: options.clip_frames,
        size: (options.width, options.height),
        seed: options.seed,
        final_losses: losses,
        avg_drift: Some(drift.overall),
        created: utc_now(),
        software: format!("bevy_splat_weather {}", env!("CARGO_PKG_VERSION")),
    };
    let baked = BakedEffect::new(bake.preset().clone(), bake.state().dynamics.clone(), metadata);
    baked.save(&args.out)?;
    if let Some(dir) = &args.report {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
        report::write_losses(dir, history, &bake.preset().bake.regularisation)?;
        report::write_drift(dir, &drift)?;
        report::write_strip(dir, &strip_frames, camera.width, camera.height)?;
        println!("report:    {}/ (loss.png, drift.png, strip.png, loss.csv, drift.csv)", dir.display());
    }
    let per_step = if steps_done > 0 { secs / f64::from(steps_done) } else { 0.0 };
    println!("== summary");
    println!("steps:     {} ({steps_done} this run, {per_step:.2} s/step)", bake.state().step);
    println!(
        "losses:    |L_guid| {:.4e}, total {:.4e}; active L_xyz {:.3e} L_vel {:.3e} L_rot {:.3e} L_app {:.3e}/{:.3e}/{:.3e}; collided L_app {:.3e}/{:.3e}/{:.3e} (mean of the last {} steps)",
        losses.guidance,
        losses.total,
        losses.active.position,
        losses.active.velocity,
        losses.active.rotation,
        losses.active.opacity,
        losses.active.scale,
        losses.active.color,
        losses.collided.opacity,
        losses.collided.scale,
        losses.collided.color,
        losses.over_steps
    );
    println!(
        "drift:     Avg. Drift {:.4e} scene units over {} frames (played from frame 0)",
        drift.overall,
        drift.per_frame.len()
    );
    println!("wrote:     {} (checkpoint {})", args.out.display(), checkpoint.display());
    println!("total:     {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clip_start_parses_both_forms_and_refuses_the_rest() {
        assert_eq!(parse_clip_start("simulation").ok(), Some(ClipStart::Simulation));
        let defaults = ClipStart::Played { refresh: DEFAULT_PLAYED_REFRESH, interval: DEFAULT_PLAYED_INTERVAL };
        assert_eq!(parse_clip_start("played").ok(), Some(defaults));
        assert_eq!(
            parse_clip_start("played:5").ok(),
            Some(ClipStart::Played { refresh: 5, interval: DEFAULT_PLAYED_INTERVAL })
        );
        assert_eq!(parse_clip_start("played:5:3").ok(), Some(ClipStart::Played { refresh: 5, interval: 3 }));
        for bad in ["played:0", "played:x", "played:1:2:3", "simulation:4", "replay", ""] {
            let err = parse_clip_start(bad).map(|_| ()).unwrap_err().to_string();
            assert!(err.contains("--clip-start"), "{bad}: {err}");
        }
    }
}
