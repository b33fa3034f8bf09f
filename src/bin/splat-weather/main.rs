//! `splat-weather`: the offline pipeline of bevy_splat_weather from the command line.
//!
//! Every subcommand exits 0 on success and non-zero with a one-line cause otherwise.

mod bake_cmd;
mod demo_cmd;
mod mesh_cmd;
mod render_cmd;
mod render_views;
mod simulate_cmd;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};

use bevy_splat_weather::demo::{DemoSceneOptions, build_demo_scene};
use bevy_splat_weather::effects::{
    self, EffectPreset, EmissionRate,
    simulation::{PreparedScene, prepare_scene},
    trajectory::TrajectoryHeader,
};
use bevy_splat_weather::glam::Vec3;
use bevy_splat_weather::mesh::{CollisionMesh, load_collision_mesh};
use bevy_splat_weather::scene::ground::{GroundOptions, UpAxis};
use bevy_splat_weather::splat::{
    self, Aabb, CloudStats, GaussianCloud, LoadOptions, NonFinitePolicy, SplatFormat, Summary,
};

#[derive(Parser)]
#[command(name = "splat-weather", version, about = "Physically simulated weather for 3D Gaussian Splatting scenes")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print a splat file's format, count, SH degree, bounds and statistics.
    Info {
        /// A .ply (INRIA or compressed), .splat or .spz file (default: the embedded demo scene).
        file: Option<PathBuf>,
    },
    /// Convert any readable splat file to INRIA PLY or .splat (chosen by OUT's extension).
    Convert {
        /// Input splat file (any readable format).
        input: PathBuf,
        /// Output file: `.ply` or `.splat`.
        output: PathBuf,
        /// Drop Gaussians with NaN/Inf parameters or zero quaternions instead of failing.
        #[arg(long)]
        drop_non_finite: bool,
    },
    /// List the weather presets, or show one preset's key values.
    Effects {
        /// A built-in preset name (snowfall, rainfall, sandstorm, fog) or a .weather.ron file.
        name: Option<String>,
        /// Print the full preset as RON.
        #[arg(long)]
        ron: bool,
    },
    /// Simulate a weather effect on a scene (MLS-MPM) and write a .wtraj trajectory.
    Simulate(simulate_cmd::SimulateArgs),
    /// Extract a collision mesh from a splat scene (depth maps → sparse TSDF → marching cubes)
    /// and write it as .glb or .ply.
    Mesh(mesh_cmd::MeshArgs),
    /// Print per-frame counts, collided totals and speeds of a .wtraj trajectory.
    SimStats {
        /// The trajectory file.
        file: PathBuf,
        /// Print one line every N frames (the totals always cover all frames).
        #[arg(long, default_value_t = 25)]
        every: usize,
    },
    /// Render a scene (and optionally a weather trajectory) to PNG frames, a GIF and an MP4
    /// with the CPU reference rasteriser.
    Render(render_cmd::RenderArgs),
    /// The main job: simulate a weather effect on the demo scene (or --scene) and render an
    /// orbit to `out/demo/<effect>.gif` plus PNG frames.
    Demo(demo_cmd::DemoArgs),
    /// Train the neural dynamics of a simulated effect (a .wtraj) against a guidance and write
    /// a .baked.ron, with checkpoints, --resume, a progress line and a report.
    Bake(Box<bake_cmd::BakeArgs>),
    /// Build the embedded demo scene (ground, bench, tree, rock) as a splat PLY.
    DemoScene {
        /// Output splat file (.ply or .splat).
        #[arg(long, default_value = "out/demo/scene.ply")]
        out: PathBuf,
        /// Also write the scene's exact triangle mesh (the collision mesh) as OBJ.
        #[arg(long)]
        mesh_out: Option<PathBuf>,
        /// Random seed (the same seed gives the same scene, bit for bit).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Approximate number of Gaussians.
        #[arg(long, default_value_t = 50_000)]
        gaussians: usize,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info { file: Some(file) } => info(&file),
        Command::Info { file: None } => info_demo(),
        Command::Convert { input, output, drop_non_finite } => convert(&input, &output, drop_non_finite),
        Command::Effects { name, ron } => show_effects(name.as_deref(), ron),
        Command::Simulate(args) => simulate_cmd::run(&args),
        Command::Render(args) => render_cmd::run(&args).map(|_| ()),
        Command::Demo(args) => demo_cmd::run(&args),
        Command::Bake(args) => bake_cmd::run(&args),
        Command::Mesh(args) => mesh_cmd::run(&args),
        Command::SimStats { file, every } => simulate_cmd::sim_stats(&file, every),
        Command::DemoScene { out, mesh_out, seed, gaussians } => demo_scene(&out, mesh_out.as_deref(), seed, gaussians),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", one_line(&e));
            ExitCode::FAILURE
        }
    }
}

fn fmt_summary(s: Option<Summary>) -> String {
    s.map_or_else(|| "n/a".into(), |s| format!("min {:.4e}  mean {:.4e}  max {:.4e}", s.min, s.mean, s.max))
}

fn print_stats(stats: &CloudStats) {
    println!("count:        {}", stats.count);
    println!("SH degree:    {}", stats.sh_degree);
    match stats.bounds {
        Some(b) => {
            println!("bounds min:   ({:.4}, {:.4}, {:.4})", b.min.x, b.min.y, b.min.z);
            println!("bounds max:   ({:.4}, {:.4}, {:.4})", b.max.x, b.max.y, b.max.z);
        }
        None => println!("bounds:       n/a"),
    }
    println!("opacity:      {}", fmt_summary(stats.opacity));
    println!("scale:        {}", fmt_summary(stats.scale));
    println!("|quaternion|: {}", fmt_summary(stats.quat_norm));
    println!(
        "DC colour:    {}  ({:.1} % of channels in [0, 1])",
        fmt_summary(stats.dc_color),
        100.0 * stats.dc_color_in_unit
    );
    println!(
        "non-finite:   {} Gaussians ({} only a saturated ±inf opacity logit, kept)",
        stats.non_finite, stats.saturated_opacity
    );
    println!("zero quats:   {}", stats.zero_quaternions);
    println!("unusable:     {} (NaN, ±inf outside the opacity, or a zero quaternion)", stats.unusable);
}

fn info(file: &Path) -> Result<()> {
    let started = Instant::now();
    let loaded = splat::read_splat_file(file, LoadOptions { non_finite: NonFinitePolicy::Keep })?;
    let bytes = std::fs::metadata(file).map(|m| m.len()).unwrap_or(0);
    println!("file:         {}", file.display());
    println!("format:       {} ({})", loaded.format, loaded.detail);
    println!("size:         {:.2} MB, loaded in {:.1} ms", bytes as f64 / 1e6, started.elapsed().as_secs_f64() * 1e3);
    print_stats(&loaded.cloud.stats());
    Ok(())
}

fn info_demo() -> Result<()> {
    let started = Instant::now();
    let scene = build_demo_scene(&DemoSceneOptions::default());
    println!("file:         (embedded demo scene: ground, bench, tree, rock; `demo-scene` writes it)");
    println!("built in:     {:.1} ms", started.elapsed().as_secs_f64() * 1e3);
    println!("mesh:         {} triangles (the exact collision mesh)", scene.mesh.triangle_count());
    print_stats(&scene.cloud.stats());
    Ok(())
}

fn convert(input: &Path, output: &Path, drop_non_finite: bool) -> Result<()> {
    let format = SplatFormat::from_output_extension(output)
        .with_context(|| format!("{}: output extension must be .ply or .splat", output.display()))?;
    let policy = if drop_non_finite { NonFinitePolicy::Drop } else { NonFinitePolicy::Reject };
    let loaded = splat::read_splat_file(input, LoadOptions { non_finite: policy })?;
    if loaded.dropped > 0 {
        eprintln!("warning: dropped {} Gaussians with non-finite values or zero quaternions", loaded.dropped);
    }
    ensure_parent(output)?;
    splat::write_splat_file(output, &loaded.cloud, format)?;
    println!(
        "{} ({}, {} Gaussians) -> {} ({format})",
        input.display(),
        loaded.format,
        loaded.cloud.len(),
        output.display()
    );
    Ok(())
}

fn show_effects(name: Option<&str>, ron: bool) -> Result<()> {
    let Some(name) = name else {
        println!("{:<10} {:<8} {:>9} {:>16}  description", "preset", "material", "E scale", "emission");
        for n in effects::BUILTIN_PRESETS {
            let p = effects::builtin_preset(n)?;
            let rate = match p.emitter.rate {
                EmissionRate::Density(d) => format!("{d} /s/unit²"),
                EmissionRate::PerBatch(b) => format!("{b} /batch"),
            };
            println!(
                "{:<10} {:<8} {:>9} {:>16}  {}",
                n,
                format!("{:?}", p.material.kind).to_lowercase(),
                p.material.youngs_modulus_scale,
                rate,
                p.description
            );
        }
        return Ok(());
    };
    // A built-in preset's own file, with the units and sources of every value in comments.
    if ron && let Some(text) = effects::builtin_preset_text(name) {
        print!("{text}");
        return Ok(());
    }
    let preset =
        if name.ends_with(".ron") { effects::load_preset(Path::new(name))? } else { effects::builtin_preset(name)? };
    if ron {
        print!("{}", preset.to_ron_string());
        return Ok(());
    }
    println!("{}: {}", preset.name, preset.description);
    for (k, v) in preset.key_values() {
        println!("  {k:<30} {v}");
    }
    Ok(())
}

fn demo_scene(out: &Path, mesh_out: Option<&Path>, seed: u64, gaussians: usize) -> Result<()> {
    if !(1_000..=5_000_000).contains(&gaussians) {
        bail!("--gaussians {gaussians}: must be between 1000 and 5000000");
    }
    let format = SplatFormat::from_output_extension(out)
        .with_context(|| format!("{}: output extension must be .ply or .splat", out.display()))?;
    let started = Instant::now();
    let scene = build_demo_scene(&DemoSceneOptions { seed, target_gaussians: gaussians });
    ensure_parent(out)?;
    splat::write_splat_file(out, &scene.cloud, format)?;
    println!("wrote {} ({} Gaussians, {format})", out.display(), scene.cloud.len());
    if let Some(mesh_path) = mesh_out {
        ensure_parent(mesh_path)?;
        scene.mesh.write_obj(mesh_path)?;
        println!(
            "wrote {} ({} vertices, {} triangles)",
            mesh_path.display(),
            scene.mesh.positions.len(),
            scene.mesh.indices.len()
        );
    }
    println!("done in {:.2} s", started.elapsed().as_secs_f64());
    Ok(())
}

/// `--effect`: a built-in preset by name, or a `.weather.ron` file.
pub fn load_preset_arg(name: &str) -> Result<EffectPreset> {
    Ok(if name.ends_with(".ron") { effects::load_preset(Path::new(name))? } else { effects::builtin_preset(name)? })
}

/// A scene loaded for simulation and rendering.
pub struct LoadedScene {
    /// The scene's Gaussians.
    pub cloud: GaussianCloud,
    /// The collision mesh, when there is one.
    pub mesh: Option<CollisionMesh>,
    /// Where the mesh came from, for the summary (`auto …`, a file, `none …`).
    pub mesh_source: String,
    /// For messages.
    pub name: String,
    /// Ground plane, simulation frame and stationary Gaussians.
    pub prepared: PreparedScene,
    /// A good orbit (target, radius) when the scene knows one (the demo scene): the rings of
    /// the bake's generated training views.
    pub orbit: Option<(Vec3, f32)>,
    /// Bounds of the surface grids, rain's wetness and snow's cover (the collision mesh's, as
    /// the simulator uses).
    pub wetness_bounds: Option<Aabb>,
    /// The scene's training cameras: a `cameras.json` beside the scene file, or in the
    /// folder one or two levels up (INRIA's `model/point_cloud/iteration_N/` layout).
    pub cameras: Option<PathBuf>,
}

/// The `cameras.json` of an INRIA-style output folder holding `scene`, if there is one.
fn cameras_beside(scene: &Path) -> Option<PathBuf> {
    scene.ancestors().skip(1).take(3).map(|dir| dir.join("cameras.json")).find(|p| p.is_file())
}

/// Which collision mesh a command runs with (`--mesh`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MeshChoice {
    /// `auto`: extracted from the splats and cached by the scene's content; the embedded demo
    /// scene's exact mesh.
    Auto,
    /// `none`: only the ground plane collides.
    Ground,
    /// A mesh file (.glb, .gltf, .ply, .obj).
    File(PathBuf),
}

impl MeshChoice {
    /// `--mesh` as given (`auto`, `none` or a file), or `default` when it is absent.
    pub fn from_arg(arg: Option<&Path>, default: MeshChoice) -> Self {
        match arg {
            None => default,
            Some(p) if p == Path::new(mesh_cmd::AUTO_MESH) => Self::Auto,
            Some(p) if p == Path::new(mesh_cmd::NO_MESH) => Self::Ground,
            Some(p) => Self::File(p.to_path_buf()),
        }
    }

    /// What a command reading `header`'s trajectory defaults to: the automatic mesh when the
    /// run collided with a mesh, else none.
    pub fn default_for(header: &TrajectoryHeader) -> Self {
        if header.flags.collision_mesh { Self::Auto } else { Self::Ground }
    }
}

/// Load a scene file (or the embedded demo scene), its collision mesh as `mesh` chooses, fit
/// its ground and build the simulation frame.
pub fn load_scene(scene: Option<&Path>, mesh: &MeshChoice, up: Option<&str>) -> Result<LoadedScene> {
    let mut up_axis = up.map(|u| u.parse::<UpAxis>()).transpose().map_err(|e| anyhow::anyhow!("--up: {e}"))?;
    let (cloud, mesh, name, orbit, mesh_source) = match scene {
        Some(path) => {
            let loaded = splat::read_splat_file(path, LoadOptions { non_finite: NonFinitePolicy::Drop })?;
            if loaded.dropped > 0 {
                eprintln!("warning: dropped {} unusable Gaussians", loaded.dropped);
            }
            let (mesh, source) = match mesh {
                MeshChoice::Auto => (
                    Some(mesh_cmd::auto_mesh(path, &loaded.cloud, None, up_axis.map(UpAxis::vector))?),
                    "auto (extracted from the splats, cached)".to_string(),
                ),
                MeshChoice::Ground => (None, "none (only the ground plane collides)".to_string()),
                MeshChoice::File(m) => (Some(load_collision_mesh(m)?), m.display().to_string()),
            };
            (loaded.cloud, mesh, path.display().to_string(), None, source)
        }
        None => {
            let demo = build_demo_scene(&DemoSceneOptions::default());
            up_axis = up_axis.or(Some(UpAxis::PosY));
            let (mesh, source) = match mesh {
                MeshChoice::Auto => (
                    Some(CollisionMesh::new(demo.mesh).context("demo scene mesh")?),
                    "the demo scene's exact mesh".to_string(),
                ),
                MeshChoice::Ground => (None, "none (only the ground plane collides)".to_string()),
                MeshChoice::File(m) => (Some(load_collision_mesh(m)?), m.display().to_string()),
            };
            let orbit = Some((demo.camera_target, demo.suggested_orbit_radius));
            (demo.cloud, mesh, "embedded demo scene".to_string(), orbit, source)
        }
    };
    let ground_options = GroundOptions { up: up_axis, ..GroundOptions::default() };
    let prepared = prepare_scene(&cloud, mesh.as_ref(), &ground_options).context("ground plane / simulation box")?;
    let wetness_bounds = mesh.as_ref().map(CollisionMesh::bounds);
    let cameras = scene.and_then(cameras_beside);
    Ok(LoadedScene { cloud, mesh, mesh_source, name, prepared, orbit, wetness_bounds, cameras })
}

/// An error and its causes on one line, joined by `: `; a cause whose text its error's
/// message already holds (an error that prints its source) is not repeated.
fn one_line(e: &anyhow::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    for cause in e.chain().map(|c| c.to_string()) {
        if !parts.last().is_some_and(|last| last.contains(&cause)) {
            parts.push(cause);
        }
    }
    parts.join(": ")
}

/// Creates the folder an output file goes into.
pub fn ensure_parent(path: &Path) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create directory", dir.display()))?;
    }
    Ok(())
}
