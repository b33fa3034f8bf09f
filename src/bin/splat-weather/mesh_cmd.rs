//! `mesh`: extract a collision mesh from a splat scene (depth maps → sparse TSDF → marching
//! cubes, 2DGS's pipeline) and write it as `.glb` or `.ply`; and `--mesh auto` for the
//! commands that load a scene, which extracts once and reuses the mesh cached by content.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;

use bevy_splat_weather::extract::cache::{default_cache_dir, mesh_for_scene};
use bevy_splat_weather::extract::{
    DepthMode, ExtractOptions, ExtractReport, SceneKind, Stage, Units, extract_mesh, scene_bounds, scene_scale,
};
use bevy_splat_weather::glam::Vec3;
use bevy_splat_weather::mesh::CollisionMesh;
use bevy_splat_weather::mesh::export::{ExportFormat, write_mesh};
use bevy_splat_weather::scene::Camera;
use bevy_splat_weather::scene::camera::json::read_cameras;
use bevy_splat_weather::scene::ground::UpAxis;
use bevy_splat_weather::splat::{self, GaussianCloud, LoadOptions, NonFinitePolicy};

/// The `--mesh` value that asks for an extracted mesh.
pub const AUTO_MESH: &str = "auto";
/// `--mesh none`: no collision mesh; only the ground plane collides.
pub const NO_MESH: &str = "none";

/// Arguments of `mesh`.
#[derive(Args, Debug, Clone)]
pub struct MeshArgs {
    /// Scene splat file (.ply, .splat, .spz).
    #[arg(long)]
    pub scene: PathBuf,
    /// INRIA cameras.json with the training cameras; without it, generated rings and a
    /// sphere of views around the scene are used.
    #[arg(long)]
    pub cameras: Option<PathBuf>,
    /// Voxel edge, as a fraction of the scene's longest side (2DGS: 0.004; 1/1024 = mesh_res 1024).
    #[arg(long, default_value_t = 0.004)]
    pub voxel: f32,
    /// Truncation distance, same units (default: 5 voxels, 2DGS's sdf_trunc).
    #[arg(long)]
    pub trunc: Option<f32>,
    /// Take --voxel, --trunc and --depth-trunc in scene units instead of fractions of the scene.
    #[arg(long)]
    pub scene_units: bool,
    /// Depth to fuse: `expected`, `median`, a ratio in [0, 1] (2DGS depth_ratio), or `auto`
    /// (median for an object seen from outside, expected when cameras stand inside the scene).
    #[arg(long, default_value = "auto")]
    pub depth: String,
    /// Skip depths beyond this (default: 2DGS's 2 × the cameras' distance to their focus point).
    #[arg(long)]
    pub depth_trunc: Option<f32>,
    /// Pixels with accumulated alpha below this are skipped.
    #[arg(long, default_value_t = 0.5)]
    pub min_alpha: f32,
    /// Long side of the rendered depth maps, pixels (default: the cameras' own size; 512 for
    /// generated views).
    #[arg(long)]
    pub image_size: Option<u32>,
    /// Smallest connected component kept, triangles.
    #[arg(long, default_value_t = 50)]
    pub min_component: usize,
    /// Keep at most about this many largest components (2DGS num_cluster; 0 = all).
    #[arg(long, default_value_t = 50)]
    pub max_components: usize,
    /// The scene's up axis (+y, -z, ...), for the generated rings of views.
    #[arg(long, default_value = "+y")]
    pub up: String,
    /// Output mesh: .glb or .ply.
    #[arg(long, default_value = "out/scene.glb")]
    pub out: PathBuf,
}

fn parse_depth(text: &str) -> Result<Option<DepthMode>> {
    Ok(match text {
        "auto" => None,
        "expected" => Some(DepthMode::Expected),
        "median" => Some(DepthMode::Median),
        other => {
            let r: f32 =
                other.parse().ok().filter(|r: &f32| (0.0..=1.0).contains(r)).with_context(|| {
                    format!("--depth {other}: expected auto, expected, median or a ratio in [0, 1]")
                })?;
            Some(DepthMode::Ratio(r))
        }
    })
}

fn load_cloud(path: &Path) -> Result<GaussianCloud> {
    let loaded = splat::read_splat_file(path, LoadOptions { non_finite: NonFinitePolicy::Drop })?;
    if loaded.dropped > 0 {
        eprintln!("warning: dropped {} unusable Gaussians", loaded.dropped);
    }
    Ok(loaded.cloud)
}

/// A progress bar that follows the extraction stages.
fn progress_bar() -> (indicatif::ProgressBar, impl FnMut(Stage, usize, usize)) {
    let bar = indicatif::ProgressBar::new(1);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg:>12} {bar:30} {pos}/{len} ETA {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let handle = bar.clone();
    let update = move |stage: Stage, done: usize, total: usize| {
        handle.set_message(match stage {
            Stage::Fuse => "views",
            Stage::Surface => "surface",
            Stage::Clean => "clean-up",
        });
        handle.set_length(total as u64);
        handle.set_position(done as u64);
    };
    (bar, update)
}

fn print_summary(report: &ExtractReport, scene_scale: f32, out: &Path, secs: f64) {
    println!(
        "views:      {} ({} see the scene), {} depth, depths up to {:.4}",
        report.views, report.views_seeing, report.depth_mode, report.depth_trunc
    );
    println!(
        "grid:       voxel {:.5}, trunc {:.5} scene units (≈ {:.0}³ effective over the scene's longest side)",
        report.voxel,
        report.trunc,
        scene_scale / report.voxel
    );
    println!(
        "            {} blocks of 8³, {} voxels observed, {:.1} MiB",
        report.blocks,
        report.voxels,
        report.grid_bytes as f64 / (1 << 20) as f64
    );
    println!(
        "mesh:       {} vertices, {} triangles, {} components kept ({} dropped)",
        report.vertices, report.triangles, report.components_kept, report.components_dropped
    );
    let t = report.timings;
    println!(
        "time:       render {:.2} s, fuse {:.2} s, marching cubes {:.2} s, clean-up {:.2} s; {secs:.2} s in all",
        t.render.as_secs_f64(),
        t.integrate.as_secs_f64(),
        t.marching_cubes.as_secs_f64(),
        t.clean.as_secs_f64()
    );
    println!("wrote:      {}", out.display());
}

fn read_training_cameras(path: Option<&Path>) -> Result<Vec<Camera>> {
    let Some(path) = path else { return Ok(Vec::new()) };
    Ok(read_cameras(path)?.into_iter().map(|c| c.camera).collect())
}

/// The options the arguments ask for, with the automatic depth mode resolved for `cloud`
/// and `cameras`.
fn options(args: &MeshArgs, cloud: &GaussianCloud, cameras: &[Camera]) -> Result<ExtractOptions> {
    let up: UpAxis = args.up.parse().map_err(|e| anyhow::anyhow!("--up: {e}"))?;
    let bounds = scene_bounds(cloud).context("the scene has no Gaussians with finite positions")?;
    let kind = if cameras.is_empty() { SceneKind::Bounded } else { SceneKind::detect(bounds, cameras) };
    let defaults = ExtractOptions::for_scene(kind);
    Ok(ExtractOptions {
        voxel: args.voxel,
        trunc: args.trunc.unwrap_or(5.0 * args.voxel),
        units: if args.scene_units { Units::Scene } else { Units::Normalised },
        depth_mode: parse_depth(&args.depth)?.unwrap_or(defaults.depth_mode),
        min_alpha: args.min_alpha,
        depth_trunc: args.depth_trunc,
        min_component_triangles: args.min_component,
        max_components: (args.max_components > 0).then_some(args.max_components),
        image_size: args.image_size,
        up: up.vector(),
        ..defaults
    })
}

/// `mesh`: extract, write, read back, summarise.
pub fn run(args: &MeshArgs) -> Result<()> {
    let started = Instant::now();
    if ExportFormat::from_path(&args.out).is_none() {
        bail!("{}: output extension must be .glb or .ply", args.out.display());
    }
    let cloud = load_cloud(&args.scene)?;
    let cameras = read_training_cameras(args.cameras.as_deref())?;
    let opts = options(args, &cloud, &cameras)?;
    let bounds = scene_bounds(&cloud).context("the scene has no Gaussians with finite positions")?;
    println!(
        "scene:      {} ({} Gaussians, longest side {:.4}), {}",
        args.scene.display(),
        cloud.len(),
        scene_scale(bounds),
        if cameras.is_empty() { "generated views".to_string() } else { format!("{} training cameras", cameras.len()) }
    );
    let (bar, mut progress) = progress_bar();
    let report = extract_mesh(&cloud, &cameras, &opts, &mut progress);
    bar.finish_and_clear();
    let report = report?;
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create directory", dir.display()))?;
    }
    write_mesh(&args.out, &report.mesh, Some(&report.normals))?;
    let check = bevy_splat_weather::mesh::load_collision_mesh(&args.out).context("reading the written mesh back")?;
    if check.triangle_count() != report.triangles {
        bail!("{}: read back {} triangles, wrote {}", args.out.display(), check.triangle_count(), report.triangles);
    }
    print_summary(&report, scene_scale(bounds), &args.out, started.elapsed().as_secs_f64());
    Ok(())
}

/// `--mesh auto` for a scene file: the mesh cached for its content with the default
/// options (generated views, or the scene's training cameras when `cameras` is given), or
/// a fresh extraction stored in the cache.
pub fn auto_mesh(
    scene: &Path,
    cloud: &GaussianCloud,
    cameras: Option<&Path>,
    up: Option<Vec3>,
) -> Result<CollisionMesh> {
    let cams = read_training_cameras(cameras)?;
    let bounds = scene_bounds(cloud).context("the scene has no Gaussians with finite positions")?;
    let kind = if cams.is_empty() { SceneKind::Bounded } else { SceneKind::detect(bounds, &cams) };
    let opts = ExtractOptions { up: up.unwrap_or(Vec3::Y), ..ExtractOptions::for_scene(kind) };
    let dir = default_cache_dir();
    let (bar, mut progress) = progress_bar();
    let found = mesh_for_scene(scene, cloud, &cams, &opts, &dir, &mut progress);
    bar.finish_and_clear();
    let found = found.with_context(|| format!("{}: --mesh auto", scene.display()))?;
    match &found.report {
        None => println!("mesh:     reused {} ({} triangles)", found.path.display(), found.mesh.triangle_count()),
        Some(r) => println!(
            "mesh:     extracted {} ({} triangles, {} components, {:.1} s)",
            found.path.display(),
            r.triangles,
            r.components_kept,
            r.timings.total().as_secs_f64()
        ),
    }
    Ok(found.mesh)
}
