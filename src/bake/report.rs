//! The bake report: what a user looks at to judge a bake.
//!
//! - `loss.png` / `loss.csv`: |L_guid|, each weighted regulariser and the total, per step;
//! - `drift.png` / `drift.csv`: the paper's Avg. Drift (supplement Eq. 9) —
//!   `(1/T) Σ_t (1/N_t) Σ_i ‖x_i^drawn − x_i^sim‖` over the frames with moving particles —
//!   per frame and overall, with the networks played from frame 0 over the whole run as the
//!   paper renders;
//! - `strip.png`: the same frames from the same camera, physics only (top row) and baked
//!   (bottom row).

use std::fmt::Write as _;
use std::path::Path;

use glam::Vec3;
use plotters::prelude::*;

use super::BakeError;
use super::trainer::StepRecord;
use crate::dynamics::model::NeuralDynamics;
use crate::dynamics::playback::BakedPlayback;
use crate::effects::compose::FrameComposer;
use crate::effects::trajectory::TrajectoryReader;
use crate::render::{RenderOptions, render, rgba8_from_colors, write_png};
use crate::scene::Camera;
use crate::splat::{Aabb, GaussianCloud};

/// One plotted line: its legend, colour and (x, y) points.
type Line<'a> = (&'a str, RGBColor, Vec<(f64, f64)>);

/// Plot size, pixels.
const PLOT_SIZE: (u32, u32) = (960, 540);
/// Smallest value drawn on the log axes (zeros are drawn there).
const LOG_FLOOR: f64 = 1e-12;

/// Avg. Drift per frame and overall.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DriftSeries {
    /// (frame, mean drift of its moving particles in scene units, their count).
    pub per_frame: Vec<(u32, f64, usize)>,
    /// The mean over the frames with moving particles (Eq. 9).
    pub overall: f64,
}

/// One column of the strip: a frame rendered physics-only and baked.
#[derive(Debug, Clone)]
pub struct StripFrame {
    /// Simulation frame.
    pub frame: u32,
    /// Physics-only image.
    pub physics: Vec<Vec3>,
    /// Baked image.
    pub baked: Vec<Vec3>,
}

/// Plays `dynamics` over the trajectory at `trajectory` from frame 0, measuring the drift of
/// every frame and rendering `strip` frames from `camera` both ways.
pub fn play(
    trajectory: &Path,
    mesh_bounds: Option<Aabb>,
    dynamics: &NeuralDynamics,
    scene: &GaussianCloud,
    camera: &Camera,
    strip: &[u32],
    options: &RenderOptions,
) -> Result<(DriftSeries, Vec<StripFrame>), BakeError> {
    let mut reader = TrajectoryReader::open(trajectory)?;
    let header = reader.header().clone();
    let mut composer = FrameComposer::from_header(&header, mesh_bounds)
        .map_err(|e| BakeError::Input(format!("{}: {e}", trajectory.display())))?;
    let mut playback = BakedPlayback::new(dynamics.clone(), &composer, header.frame);
    let mut series = DriftSeries::default();
    let mut frames = Vec::new();
    while let Some(record) = reader.next_frame()? {
        composer.push(&record);
        playback.advance(&composer);
        let (drift, n) = playback.drift();
        if n > 0 {
            series.per_frame.push((record.frame, drift, n));
        }
        if strip.contains(&record.frame) {
            let physics = render(&composer.compose(scene), camera, options).color;
            let baked =
                render(&composer.compose_with(scene, &playback.weather_gaussians(&composer)), camera, options).color;
            frames.push(StripFrame { frame: record.frame, physics, baked });
        }
    }
    let n = series.per_frame.len().max(1) as f64;
    series.overall = series.per_frame.iter().map(|(_, d, _)| d).sum::<f64>() / n;
    Ok((series, frames))
}

fn plot_error(path: &Path, e: impl std::fmt::Display) -> BakeError {
    BakeError::Input(format!("{}: cannot draw the plot: {e}", path.display()))
}

/// Registers the font plotters draws text with (once per process).
fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font is a static, valid TrueType file; registration cannot fail for it.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, epaint_default_fonts::HACK_REGULAR);
    });
}

/// Draws `series` (name, colour, points) on a log-scale y axis into a PNG.
fn line_plot(path: &Path, title: &str, x_label: &str, y_label: &str, series: &[Line<'_>]) -> Result<(), BakeError> {
    register_font();
    let (w, h) = PLOT_SIZE;
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
        let points = series.iter().flat_map(|(_, _, p)| p.iter());
        let x_max = points.clone().map(|p| p.0).fold(1.0f64, f64::max);
        let ys = points.map(|p| p.1.max(LOG_FLOOR));
        let (y_min, y_max) = ys.fold((f64::INFINITY, 0.0f64), |(a, b), y| (a.min(y), b.max(y)));
        let (y_min, y_max) =
            if y_min.is_finite() { (y_min * 0.5, (y_max * 2.0).max(y_min * 10.0)) } else { (1e-3, 1.0) };
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(80)
            .build_cartesian_2d(0f64..x_max, (y_min..y_max).log_scale())
            .map_err(|e| plot_error(path, e))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()
            .map_err(|e| plot_error(path, e))?;
        for (name, color, pts) in series {
            let color = *color;
            chart
                .draw_series(LineSeries::new(pts.iter().map(|&(x, y)| (x, y.max(LOG_FLOOR))), color.stroke_width(2)))
                .map_err(|e| plot_error(path, e))?
                .label(*name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| plot_error(path, e))?;
        root.present().map_err(|e| plot_error(path, e))?;
    }
    let rgba: Vec<u8> = buf.chunks_exact(3).flat_map(|p| [p[0], p[1], p[2], 255]).collect();
    write_png(path, w, h, &rgba).map_err(|e| BakeError::Input(format!("{}: {e}", path.display())))
}

/// `loss.png` and `loss.csv` of a bake's history.
pub fn write_losses(
    dir: &Path,
    history: &[StepRecord],
    weights: &crate::effects::preset::RegularisationWeights,
) -> Result<(), BakeError> {
    let step = |r: &StepRecord| f64::from(r.step);
    let weighted =
        |f: &dyn Fn(&StepRecord) -> f64| history.iter().map(|r| (step(r), r.factor * f(r))).collect::<Vec<_>>();
    let w = weights.clone();
    let series: Vec<Line<'_>> = vec![
        ("|L_guid|", RGBColor(200, 30, 30), history.iter().map(|r| (step(r), r.guidance)).collect()),
        ("total", BLACK, history.iter().map(|r| (step(r), r.total)).collect()),
        ("λ L_xyz", RGBColor(30, 90, 200), weighted(&|r| f64::from(w.position) * r.active.position)),
        ("λ L_vel", RGBColor(30, 160, 200), weighted(&|r| f64::from(w.velocity) * r.active.velocity)),
        ("λ L_rot", RGBColor(120, 120, 120), weighted(&|r| f64::from(w.rotation) * r.active.rotation)),
        (
            "λ L_app active",
            RGBColor(40, 160, 60),
            weighted(&|r| {
                f64::from(w.active_opacity) * r.active.opacity
                    + f64::from(w.active_scale) * r.active.scale
                    + f64::from(w.active_color) * r.active.color
            }),
        ),
        (
            "λ L_app collided",
            RGBColor(200, 140, 20),
            weighted(&|r| {
                f64::from(w.collided_opacity) * r.collided.opacity
                    + f64::from(w.collided_scale) * r.collided.scale
                    + f64::from(w.collided_color) * r.collided.color
            }),
        ),
    ];
    line_plot(&dir.join("loss.png"), "bake losses", "step", "loss", &series)?;
    let mut csv = String::from(
        "step,view,first_frame,lr,guidance,factor,total,L_xyz,L_vel,L_rot,L_opacity_active,L_scale_active,L_color_active,\
         L_opacity_collided,L_scale_collided,L_color_collided,drift,seconds,scene_s,forward_networks_s,\
         forward_render_s,guidance_s,backward_render_s,backward_networks_s,adam_s\n",
    );
    for r in history {
        let _ = writeln!(
            csv,
            "{},{},{},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.4}",
            r.step,
            r.view,
            r.first_frame,
            r.learning_rate,
            r.guidance,
            r.factor,
            r.total,
            r.active.position,
            r.active.velocity,
            r.active.rotation,
            r.active.opacity,
            r.active.scale,
            r.active.color,
            r.collided.opacity,
            r.collided.scale,
            r.collided.color,
            r.drift,
            r.timings.total,
            r.timings.scene,
            r.timings.forward_networks,
            r.timings.forward_render,
            r.timings.guidance,
            r.timings.backward_render,
            r.timings.backward_networks,
            r.timings.adam
        );
    }
    write_text(&dir.join("loss.csv"), &csv)
}

/// `drift.png` and `drift.csv`.
pub fn write_drift(dir: &Path, series: &DriftSeries) -> Result<(), BakeError> {
    let pts: Vec<(f64, f64)> = series.per_frame.iter().map(|&(f, d, _)| (f64::from(f), d)).collect();
    let title = format!("Avg. Drift {:.3e} scene units (Eq. 9)", series.overall);
    line_plot(&dir.join("drift.png"), &title, "frame", "mean |x - x_sim|", &[("drift", RGBColor(30, 90, 200), pts)])?;
    let mut csv = String::from("frame,drift,moving\n");
    for (f, d, n) in &series.per_frame {
        let _ = writeln!(csv, "{f},{d:e},{n}");
    }
    let _ = writeln!(csv, "overall,{:e},", series.overall);
    write_text(&dir.join("drift.csv"), &csv)
}

/// `strip.png`: physics-only frames on top, baked below.
pub fn write_strip(dir: &Path, frames: &[StripFrame], width: u32, height: u32) -> Result<(), BakeError> {
    let n = frames.len().max(1) as u32;
    let (w, h) = (width * n, height * 2);
    let mut rgba = vec![0u8; (w * h * 4) as usize];
    for (k, f) in frames.iter().enumerate() {
        for (row, image) in [&f.physics, &f.baked].into_iter().enumerate() {
            let px = rgba8_from_colors(image);
            for y in 0..height {
                let src = &px[(y * width * 4) as usize..((y + 1) * width * 4) as usize];
                let dst = (((row as u32 * height + y) * w + k as u32 * width) * 4) as usize;
                rgba[dst..dst + src.len()].copy_from_slice(src);
            }
        }
    }
    let path = dir.join("strip.png");
    write_png(&path, w, h, &rgba).map_err(|e| BakeError::Input(format!("{}: {e}", path.display())))
}

fn write_text(path: &Path, text: &str) -> Result<(), BakeError> {
    crate::splat::write_atomically(path, text.as_bytes()).map_err(|source| BakeError::Io {
        path: path.into(),
        action: "cannot write",
        source,
    })
}
