//! Bake benchmark: the cost of one bake step at the paper's 720×480×9, stage by stage, and
//! its peak heap, on the embedded demo scene and on fox.ply; and the measurement behind the
//! neural dynamics' GEMM choice (`matrixmultiply` against a hand-written loop).
//!
//! `cargo bench --no-default-features --bench bake`. Each scene's 500-frame snowfall is
//! simulated once and cached as a `.wtraj` under `target/bench-cache/`; the bake then runs
//! `BSW_BENCH_STEPS` steps (default 6) against a cheap stand-in guidance (an L2 pull toward
//! mid-grey, so every pixel has a gradient; the diffusion model's own cost is measured by
//! the `video_sds` benchmark), and prints the mean per stage over the steps after the
//! first. Env: `BSW_BENCH_FRAMES` (500), `BSW_BENCH_STEPS`, `BSW_BENCH_SIZE` (720x480),
//! `BSW_BENCH_SCENES` (`demo,fox`), `SPLAT_WEATHER_TESTDATA`. Results go into BENCHMARKS.md
//! by hand.

#[path = "common/counting_alloc.rs"]
mod counting_alloc;

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Instant;

use counting_alloc::{LIVE, PEAK};
use rayon::prelude::*;

use bevy_splat_weather::bake::cameras::training_cameras;
use bevy_splat_weather::bake::{
    Bake, BakeError, BakeInputs, BakeOptions, Guidance, GuidanceOutput, GuidanceStep, RenderedClip, StepTimings,
    TrainingRun,
};
use bevy_splat_weather::dynamics::mlp::Mlp;
use bevy_splat_weather::effects::builtin_preset;
use bevy_splat_weather::effects::simulation::{SimulationSetup, WeatherSimulation, prepare_scene};
use bevy_splat_weather::effects::trajectory::{TrajectoryFileWriter, TrajectoryFlags, TrajectoryHeader};
use bevy_splat_weather::glam::Vec3;
use bevy_splat_weather::mesh::CollisionMesh;
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::scene::demo::{DemoSceneOptions, build_demo_scene};
use bevy_splat_weather::scene::ground::{GroundOptions, UpAxis};
use bevy_splat_weather::splat::{self, GaussianCloud, LoadOptions, NonFinitePolicy};

fn env_or<T: std::str::FromStr>(key: &str, default: T) -> T {
    std::env::var(key).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// `½‖I − ½‖² / F`: a pixel gradient everywhere at negligible cost.
struct GreyPull;

impl Guidance for GreyPull {
    fn describe(&self) -> String {
        "grey-pull".into()
    }

    fn guide(&mut self, clip: &RenderedClip<'_>, _: &mut GuidanceStep<'_>) -> Result<GuidanceOutput, BakeError> {
        let f = clip.frames.len() as f32;
        let mut loss = 0.0f64;
        let grad = clip
            .frames
            .iter()
            .map(|img| {
                img.iter()
                    .map(|c| {
                        let d = *c - Vec3::splat(0.5);
                        loss += f64::from(d.length_squared());
                        d / f
                    })
                    .collect()
            })
            .collect();
        Ok(GuidanceOutput { grad, loss: 0.5 * loss / f64::from(f), timings: Vec::new() })
    }
}

/// A scene for the benchmark: its Gaussians, the run's setup, an orbit hint.
struct BenchScene {
    name: &'static str,
    cloud: GaussianCloud,
    mesh: Option<CollisionMesh>,
    stationary: Vec<Vec3>,
    frame: bevy_splat_weather::scene::SimFrame,
    orbit: Option<(Vec3, f32)>,
}

fn demo() -> BenchScene {
    let d = build_demo_scene(&DemoSceneOptions::default());
    let mesh = CollisionMesh::new(d.mesh).expect("demo mesh");
    let prepared =
        prepare_scene(&d.cloud, Some(&mesh), &GroundOptions { up: Some(UpAxis::PosY), ..Default::default() })
            .expect("prepare");
    BenchScene {
        name: "demo",
        stationary: prepared.stationary,
        frame: prepared.frame,
        cloud: d.cloud,
        mesh: Some(mesh),
        orbit: Some((d.camera_target, d.suggested_orbit_radius)),
    }
}

fn fox(root: &Path) -> Option<BenchScene> {
    let path = std::env::var("SPLAT_WEATHER_TESTDATA")
        .map(PathBuf::from)
        .unwrap_or_else(|_| root.join("../shared/testdata"))
        .join("splats/fox.ply");
    let cloud = splat::read_splat_file(&path, LoadOptions { non_finite: NonFinitePolicy::Drop }).ok()?.cloud;
    // As the snowfall benchmark: z-up, every Gaussian stationary mass, no mesh.
    let prepared =
        prepare_scene(&cloud, None, &GroundOptions { up: Some(UpAxis::PosZ), ..Default::default() }).expect("ground");
    Some(BenchScene {
        name: "fox",
        stationary: cloud.positions.clone(),
        frame: prepared.frame,
        cloud,
        mesh: None,
        orbit: None,
    })
}

/// The scene's snowfall of `frames` frames, simulated once and cached.
fn trajectory(root: &Path, scene: &BenchScene, frames: u32) -> PathBuf {
    let dir = root.join("target/bench-cache");
    std::fs::create_dir_all(&dir).expect("cache dir");
    let path = dir.join(format!("{}-snowfall-{frames}.wtraj", scene.name));
    if path.is_file() {
        return path;
    }
    let mut preset = builtin_preset("snowfall").expect("preset");
    preset.frames = frames;
    let mut header = TrajectoryHeader::new(preset.clone(), scene.frame);
    header.scene_gaussians = scene.cloud.len() as u64;
    header.flags = TrajectoryFlags { has_wetness: false, collision_mesh: scene.mesh.is_some() };
    let mut sim = WeatherSimulation::new(SimulationSetup {
        preset: &preset,
        frame: scene.frame,
        stationary: &scene.stationary,
        mesh: scene.mesh.clone(),
        seed: 0,
    })
    .expect("simulation");
    let mut writer = TrajectoryFileWriter::create(&path, &header).expect("writer");
    let started = Instant::now();
    for _ in 0..frames {
        writer.write_frame(&sim.step().expect("step").record).expect("write");
    }
    writer.finish().expect("finish");
    eprintln!(
        "{}: simulated {frames} frames in {:.0} s -> {}",
        scene.name,
        started.elapsed().as_secs_f64(),
        path.display()
    );
    path
}

fn mean_timings(steps: &[StepTimings]) -> StepTimings {
    let n = steps.len().max(1) as f64;
    let mut m = StepTimings::default();
    for t in steps {
        m.scene += t.scene / n;
        m.forward_networks += t.forward_networks / n;
        m.forward_render += t.forward_render / n;
        m.guidance += t.guidance / n;
        m.backward_render += t.backward_render / n;
        m.backward_networks += t.backward_networks / n;
        m.adam += t.adam / n;
        m.total += t.total / n;
    }
    m
}

fn bake_scene(root: &Path, scene: &BenchScene, frames: u32, steps: u32, width: u32, height: u32) {
    let traj = trajectory(root, scene, frames);
    let run = TrainingRun::load(&traj, scene.mesh.as_ref().map(CollisionMesh::bounds)).expect("run");
    let cameras = training_cameras(&run.header.frame, scene.orbit, width, height);
    let options = BakeOptions { steps, width, height, ..BakeOptions::default() };
    let mut bake =
        Bake::new(options, BakeInputs { scene: &scene.cloud, run: &run, cameras, guidance: Box::new(GreyPull) })
            .expect("bake");
    let before = LIVE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let mut timings = Vec::new();
    let mut particles = 0usize;
    let wall = Instant::now();
    while !bake.finished() {
        let r = bake.step().expect("step");
        let f = &run.frames[r.first_frame as usize];
        particles += f.ids.len() + f.collided;
        eprintln!(
            "  step {}: t0 {:3}, {:6} moving + {:6} collided, {:.2} s",
            r.step,
            r.first_frame,
            f.ids.len(),
            f.collided,
            r.timings.total
        );
        if r.step > 0 {
            timings.push(r.timings);
        }
    }
    let peak = PEAK.load(Ordering::Relaxed).saturating_sub(before);
    let m = mean_timings(&timings);
    let forward = m.scene + m.forward_render;
    println!(
        "{}: {} steps at {width}×{height}×9, mean {:.0} particles per clip start, {:.1} s wall",
        scene.name,
        steps,
        particles as f64 / f64::from(steps),
        wall.elapsed().as_secs_f64()
    );
    println!(
        "  per step (mean of steps 1..): total {:.2} s = scene cache {:.2} + render fwd {:.2} + networks fwd {:.2} + guidance {:.2} + render bwd {:.2} + networks bwd {:.2} + Adam {:.4}",
        m.total,
        m.scene,
        m.forward_render,
        m.forward_networks,
        m.guidance,
        m.backward_render,
        m.backward_networks,
        m.adam
    );
    println!(
        "  rasteriser backward / forward: {:.2} (forward incl. the scene cache: {:.2} s, without: {:.2} s)",
        m.backward_render / m.forward_render.max(1e-9),
        forward,
        m.forward_render
    );
    println!(
        "  peak heap of the bake steps {:.0} MiB (run in memory {:.0} MiB before)",
        peak as f64 / 1048576.0,
        before as f64 / 1048576.0
    );
}

/// The same MLP forward and backward as `Mlp`, written as plain loops (the "hand-written"
/// alternative the GEMM crate was measured against): per chunk of rows, out[r][o] = Σ_i x[r][i] w[o][i].
fn naive_linear(x: &[f32], w: &[f32], b: &[f32], rows: usize, nin: usize, nout: usize, out: &mut [f32]) {
    // [in][out] layout so the inner loop runs over contiguous outputs (auto-vectorised).
    let mut wt = vec![0.0f32; nin * nout];
    for o in 0..nout {
        for i in 0..nin {
            wt[i * nout + o] = w[o * nin + i];
        }
    }
    for r in 0..rows {
        let o = &mut out[r * nout..(r + 1) * nout];
        o.copy_from_slice(b);
        for i in 0..nin {
            let xv = x[r * nin + i];
            for (acc, wv) in o.iter_mut().zip(&wt[i * nout..(i + 1) * nout]) {
                *acc += xv * wv;
            }
        }
    }
}

fn gemm_comparison() {
    let rows = env_or("BSW_BENCH_ROWS", 150_000usize);
    let mut rng = SplitMix64::new(1);
    let mut mlp = Mlp::new(47, 128, true, &mut rng);
    for t in mlp.tensors_mut() {
        t.iter_mut().for_each(|v| *v = rng.range_f32(-0.1, 0.1));
    }
    let input: Vec<f32> = (0..rows * 47).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let da: Vec<f32> = (0..rows * 7).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let dm: Vec<f32> = (0..rows * 6).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let best = |f: &mut dyn FnMut()| {
        (0..3)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min)
    };
    let forward = best(&mut || {
        std::hint::black_box(mlp.forward(input.clone(), rows));
    });
    let acts = mlp.forward(input.clone(), rows);
    let backward = best(&mut || {
        std::hint::black_box(mlp.backward(&acts, &da, &dm, false));
    });
    let l = &mlp.backbone;
    let naive = best(&mut || {
        let chunk = 1024;
        input.par_chunks(chunk * 47).for_each(|x| {
            let n = x.len() / 47;
            let mut h1 = vec![0.0; n * 128];
            naive_linear(x, &l[0].weight, &l[0].bias, n, 47, 128, &mut h1);
            h1.iter_mut().for_each(|v| *v = v.max(0.0));
            let mut h2 = vec![0.0; n * 128];
            naive_linear(&h1, &l[1].weight, &l[1].bias, n, 128, 128, &mut h2);
            h2.iter_mut().for_each(|v| *v = v.max(0.0));
            let mut y = vec![0.0; n * 7];
            naive_linear(&h2, &mlp.appearance_head.weight, &mlp.appearance_head.bias, n, 128, 7, &mut y);
            std::hint::black_box(y);
        });
    });
    let flops = 2.0 * rows as f64 * (47.0 * 128.0 + 128.0 * 128.0 + 128.0 * 13.0);
    println!(
        "MLP 47→128→128→13 over {rows} rows: forward {:.0} ms ({:.1} GFLOP/s), backward (weights) {:.0} ms; \
         hand-written loop forward {:.0} ms ({:.1} GFLOP/s): matrixmultiply is {:.2}× faster",
        forward * 1e3,
        flops / forward / 1e9,
        backward * 1e3,
        naive * 1e3,
        flops / naive / 1e9,
        naive / forward
    );
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let frames = env_or("BSW_BENCH_FRAMES", 500u32);
    let steps = env_or("BSW_BENCH_STEPS", 6u32);
    let size: String = env_or("BSW_BENCH_SIZE", "720x480".to_string());
    let (w, h) = size.split_once('x').and_then(|(a, b)| Some((a.parse().ok()?, b.parse().ok()?))).unwrap_or((720, 480));
    let scenes: String = env_or("BSW_BENCH_SCENES", "demo,fox".to_string());
    println!("threads: {}", rayon::current_num_threads());
    gemm_comparison();
    for name in scenes.split(',') {
        let scene = match name.trim() {
            "demo" => Some(demo()),
            "fox" => fox(&root),
            other => panic!("BSW_BENCH_SCENES: unknown scene {other}"),
        };
        match scene {
            Some(s) => bake_scene(&root, &s, frames, steps, w, h),
            None => println!("fox: skipped (fox.ply not found in the test data)"),
        }
    }
}
