//! The README's demo, measured from its rendered images: the embedded scene with the
//! snowfall preset, 250 frames, the demo's own camera (the last frame of its eye-height orbit).
//!
//! - Readability: rendering frame 250 with and without the falling flakes changes at most
//!   [`MAX_CHANGED_FRACTION`] of the pixels by more than [`CHANGE`] (the paper's sparse flakes
//!   through which the scene stays readable, not a white wall).
//! - No box: seen from far above the box, the falling snow's coverage (mean alpha
//!   of the weather alone over the last frames, in bands of [`BAND`] pixel columns and rows)
//!   changes by at most [`MAX_STEP`] from one band to the next, where the same particles
//!   without the side-wall fade show the box's walls as a step over 1.5 times as large. The
//!   demo's own camera is held to the same bound.
//!
//! One 250-frame run (≈ 25 s in release) is shared by the tests.

mod common;

use std::sync::OnceLock;

use bevy_splat_weather::effects::builtin_preset;
use bevy_splat_weather::effects::compose::FrameComposer;
use bevy_splat_weather::effects::look::{ActiveParticle, FrameParticles, Look, encode_splats};
use bevy_splat_weather::effects::trajectory::TrajectoryHeader;
use bevy_splat_weather::render::{RenderOptions, RenderOutput, render, rgba8_from_colors, write_png};
use bevy_splat_weather::scene::camera::{Camera, EyeOrbit};
use bevy_splat_weather::splat::GaussianCloud;
use glam::Vec3;

/// The demo's frames, views, orbit and image size (`splat-weather demo` defaults).
const FRAMES: u32 = 250;
const VIEWS: usize = 50;
const ORBIT_DEGREES: f32 = 60.0;
const SIZE: (u32, u32) = (480, 320);

/// A pixel counts as changed when a channel moves by more than this (25 of 255 levels).
const CHANGE: f32 = 0.1;
/// At most this fraction of the pixels may change (measured: 0.053 with the preset's 300
/// flakes per second per m² of ground).
const MAX_CHANGED_FRACTION: f64 = 0.08;
/// Largest step of the weather's coverage between neighbouring bands of columns or rows
/// (measured from above: 0.023 with the presets' fade; 0.052 without it, the box's walls).
const MAX_STEP: f64 = 0.03;

struct DemoRun {
    scene: GaussianCloud,
    composer: FrameComposer,
    /// The falling particles of the last [`RECENT`] rendered frames (every 5th, as the demo).
    recent: Vec<(u32, Vec<ActiveParticle>)>,
    eye: Camera,
    /// Far above the box looking straight down: the side walls are seen edge-on.
    above: Camera,
}

/// Frames whose coverage the wall test averages (the flakes' shot noise falls as 1/√n).
const RECENT: usize = 20;
/// Columns (rows) per band of the coverage profile.
const BAND: usize = 8;

fn demo() -> &'static DemoRun {
    static RUN: OnceLock<DemoRun> = OnceLock::new();
    RUN.get_or_init(|| {
        let mut preset = builtin_preset("snowfall").expect("preset");
        preset.frames = FRAMES;
        let (demo, mesh, mut sim) = common::weather::demo_simulation(&preset, 0);
        let mut header = TrajectoryHeader::new(preset.clone(), *sim.sim_frame());
        header.volume = sim.volume().clone();
        let mut composer = FrameComposer::new(Look::from_header(&header), Some(mesh.bounds()));
        let mut recent = Vec::new();
        for f in 0..FRAMES {
            composer.push(&sim.step().expect("step").record);
            if (f + 1) % 5 == 0 && f + 5 * RECENT as u32 >= FRAMES {
                recent.push((f, composer.active().to_vec()));
            }
        }
        let points: Vec<Vec3> =
            (0..demo.cloud.len()).filter(|&i| demo.cloud.is_usable_at(i)).map(|i| demo.cloud.positions[i]).collect();
        let frame = *sim.sim_frame();
        let orbit = EyeOrbit::new(&points, &frame, ORBIT_DEGREES).expect("eye orbit");
        let eye = orbit.cameras(VIEWS, ORBIT_DEGREES, SIZE.0, SIZE.1)[VIEWS - 1];
        // 30 box sides above the box's centre looking down, the field of view just the box:
        // nearly orthographic, so a side wall projects to a line, not a band.
        let centre = frame.to_scene(Vec3::new(0.5, 0.5, 0.5));
        let above = frame.to_scene(Vec3::new(0.5, 30.5, 0.5));
        let north = frame.to_scene(Vec3::new(0.5, 0.5, 0.0)) - centre;
        let above = Camera::look_at(above, centre, north.normalize(), SIZE.0, SIZE.1, 2.2f32.to_radians());
        DemoRun { scene: demo.cloud, composer, recent, eye, above }
    })
}

fn draw(cloud: &GaussianCloud, camera: &Camera) -> RenderOutput {
    render(cloud, camera, &RenderOptions::default())
}

/// With `DEMO_LOOK_IMAGES=DIR` the tests also write what they measured, as PNGs.
fn keep(name: &str, out: &RenderOutput) {
    if let Some(dir) = std::env::var_os("DEMO_LOOK_IMAGES") {
        let path = std::path::Path::new(&dir).join(format!("{name}.png"));
        let colors: Vec<Vec3> = if name.contains("coverage") {
            out.alpha.iter().map(|&a| Vec3::splat(a)).collect()
        } else {
            out.color.clone()
        };
        write_png(&path, out.width, out.height, &rgba8_from_colors(&colors)).expect("write png");
    }
}

#[test]
fn the_scene_stays_readable_through_the_falling_snow() {
    let run = demo();
    let c = &run.composer;
    let with = draw(&c.compose(&run.scene), &run.eye);
    let collided = encode_splats(c.collided().iter().copied(), c.collided_count());
    let without = draw(&c.compose_with(&run.scene, &collided), &run.eye);
    keep("readability-with", &with);
    keep("readability-without", &without);
    let changed =
        with.color.iter().zip(&without.color).filter(|(a, b)| (**a - **b).abs().max_element() > CHANGE).count();
    let fraction = changed as f64 / with.color.len() as f64;
    eprintln!(
        "frame {FRAMES}: {} falling flakes, {} collided; {:.2} % of the pixels changed by more than {CHANGE}",
        c.active().len(),
        c.collided_count(),
        100.0 * fraction
    );
    assert!(c.active().len() > 1000, "snow is falling: {} flakes", c.active().len());
    assert!(changed > 0, "the flakes are visible at all");
    assert!(fraction <= MAX_CHANGED_FRACTION, "{:.3} of the pixels changed", fraction);
}

/// Mean weather coverage (alpha) of `BAND`-wide bands of columns and of rows.
fn coverage_profiles(alpha: &[f64], w: usize, h: usize) -> (Vec<f64>, Vec<f64>) {
    let cols: Vec<f64> = (0..w / BAND)
        .map(|b| (0..h).flat_map(|y| (b * BAND..(b + 1) * BAND).map(move |x| alpha[y * w + x])).sum::<f64>())
        .map(|s| s / (h * BAND) as f64)
        .collect();
    let rows: Vec<f64> = (0..h / BAND)
        .map(|b| (b * BAND..(b + 1) * BAND).flat_map(|y| (0..w).map(move |x| alpha[y * w + x])).sum::<f64>())
        .map(|s| s / (w * BAND) as f64)
        .collect();
    (cols, rows)
}

fn largest_step(v: &[f64]) -> f64 {
    v.windows(2).map(|p| (p[1] - p[0]).abs()).fold(0.0, f64::max)
}

/// The coverage of the recent frames' falling particles under `look`, averaged.
fn mean_coverage(run: &DemoRun, look: &Look, camera: &Camera) -> Vec<f64> {
    let mut sum = vec![0.0; (camera.width * camera.height) as usize];
    for (t, active) in &run.recent {
        let weather = FrameParticles { look, t: *t, active, collided: &[] }.gaussians();
        for (s, a) in sum.iter_mut().zip(draw(&weather, camera).alpha) {
            *s += f64::from(a) / run.recent.len() as f64;
        }
    }
    sum
}

#[test]
fn the_weather_fades_out_at_the_box_walls() {
    let run = demo();
    let faded = run.composer.look().clone();
    let mut sharp = faded.clone();
    sharp.preset.appearance.edge_fade = 0.0;
    for (name, camera) in [("above", &run.above), ("eye", &run.eye)] {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let steps = |look: &Look, tag: &str| {
            let alpha = mean_coverage(run, look, camera);
            if std::env::var_os("DEMO_LOOK_IMAGES").is_some() {
                let out = RenderOutput {
                    width: w as u32,
                    height: h as u32,
                    alpha: alpha.iter().map(|&a| a as f32).collect(),
                    ..RenderOutput::default()
                };
                keep(&format!("coverage-{name}-{tag}"), &out);
            }
            let (cols, rows) = coverage_profiles(&alpha, w, h);
            (largest_step(&cols), largest_step(&rows))
        };
        let (fc, fr) = steps(&faded, "faded");
        let (sc, sr) = steps(&sharp, "unfaded");
        eprintln!(
            "{name}: largest coverage step between {BAND}-pixel bands, faded: {fc:.4} (columns) {fr:.4} (rows); unfaded: {sc:.4} {sr:.4}"
        );
        assert!(fc <= MAX_STEP && fr <= MAX_STEP, "{name}: coverage steps {fc:.4} / {fr:.4}");
        if name == "above" {
            assert!(sc.max(sr) > 1.5 * MAX_STEP, "the measure sees the walls without the fade: {sc} / {sr}");
        }
    }
}
