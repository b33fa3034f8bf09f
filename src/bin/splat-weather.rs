//! `splat-weather`: the offline pipeline of bevy_splat_weather from the command line.
//!
//! Every subcommand exits 0 on success and non-zero with a one-line cause otherwise.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};

use bevy_splat_weather::effects;
use bevy_splat_weather::scene::demo::{DemoSceneOptions, build_demo_scene};
use bevy_splat_weather::splat::{self, CloudStats, LoadOptions, NonFinitePolicy, SplatFormat, Summary};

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
        Command::DemoScene { out, mesh_out, seed, gaussians } => demo_scene(&out, mesh_out.as_deref(), seed, gaussians),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line: the chain of causes joined.
            let msg: Vec<String> = e.chain().map(|c| c.to_string()).collect();
            eprintln!("error: {}", msg.join(": "));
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
        println!("{:<10} {:<8} {:>9} {:>9} {:>8}  description", "preset", "material", "E scale", "per batch", "every");
        for n in effects::BUILTIN_PRESETS {
            let p = effects::builtin_preset(n)?;
            println!(
                "{:<10} {:<8} {:>9} {:>9} {:>6} f  {}",
                n,
                format!("{:?}", p.material.kind).to_lowercase(),
                p.material.youngs_modulus_scale,
                p.emitter.particles_per_batch,
                p.emitter.interval_frames,
                p.description
            );
        }
        return Ok(());
    };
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

fn ensure_parent(path: &Path) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create directory", dir.display()))?;
    }
    Ok(())
}
