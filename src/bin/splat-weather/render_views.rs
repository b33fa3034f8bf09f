//! `render --cameras cameras.json --views`: every camera of a 3DGS `cameras.json` rendered as
//! its own image, named by its `img_name`, at its own resolution — the render to set beside
//! the captured photo it was trained on.

use std::collections::HashSet;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};

use bevy_splat_weather::render::{RenderOptions, render, write_png};
use bevy_splat_weather::scene::camera::json::{read_cameras, write_cameras};
use bevy_splat_weather::splat::GaussianCloud;

use crate::render_cmd::RenderSummary;

/// Largest image a view may ask for: 8192² pixels (the CPU rasteriser holds ~16 bytes per
/// pixel, ~1 GiB), far above any capture's photos; a larger `width × height` in the file is
/// refused before anything is allocated.
pub const MAX_VIEW_PIXELS: u64 = 8192 * 8192;

/// Renders `cloud` (trajectory frame `frame`) from every camera of `cameras_file` into `out`
/// as `<img_name>.png`, and writes the cameras used as `out/cameras.json`.
pub fn render_views(
    cameras_file: &Path,
    cloud: &GaussianCloud,
    frame: u32,
    options: &RenderOptions,
    out: &Path,
    started: Instant,
) -> Result<RenderSummary> {
    let cameras = read_cameras(cameras_file)?;
    if cameras.is_empty() {
        bail!("{}: no cameras", cameras_file.display());
    }
    // Names become file names: no folders, no duplicates, nothing too large.
    let mut names = HashSet::new();
    for c in &cameras {
        let name = &c.name;
        let plain = !name.is_empty() && !name.contains(['/', '\\', '\0']) && name != "." && name != "..";
        if !plain {
            bail!("{}: camera {}: img_name {name:?} is not a plain file name", cameras_file.display(), c.id);
        }
        if !names.insert(name.as_str()) {
            bail!("{}: camera {}: img_name {name:?} appears twice", cameras_file.display(), c.id);
        }
        let pixels = u64::from(c.camera.width) * u64::from(c.camera.height);
        if pixels > MAX_VIEW_PIXELS {
            bail!(
                "{}: camera {} ({name}): {}×{} is over the {MAX_VIEW_PIXELS}-pixel limit of a view",
                cameras_file.display(),
                c.id,
                c.camera.width,
                c.camera.height
            );
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create directory", out.display()))?;
    let bar = indicatif::ProgressBar::new(cameras.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} view {pos}/{len} {msg} ETA {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut raster_secs = 0.0;
    let limit = bevy_splat_weather::limits::memory_limit();
    for c in &cameras {
        bevy_splat_weather::render::plan_render(cloud.len(), c.camera.width, c.camera.height, limit)?;
        let t = Instant::now();
        let image = render(cloud, &c.camera, options);
        raster_secs += t.elapsed().as_secs_f64();
        write_png(&out.join(format!("{}.png", c.name)), c.camera.width, c.camera.height, &image.to_rgba8())?;
        bar.set_message(c.name.clone());
        bar.inc(1);
    }
    bar.finish_and_clear();
    write_cameras(out.join("cameras.json"), &cameras)?;
    let mean_ms = raster_secs * 1e3 / cameras.len() as f64;
    println!(
        "rendered {} views of frame {frame} ({} Gaussians) at their cameras' resolutions in {:.1} s ({mean_ms:.0} ms/view) -> {}",
        cameras.len(),
        cloud.len(),
        started.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(RenderSummary { frames: cameras.len(), mean_ms, max_gaussians: cloud.len() })
}
