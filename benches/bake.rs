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
use bevy_splat_weather::demo::{DemoSceneOptions, build_demo_scene};
use bevy_splat_weather::dynamics::mlp::Mlp;
use bevy_splat_weather::effects::simulation::{SimulationSetup, WeatherSimulation, prepare_scene};
use bevy_splat_weather::effects::trajectory::{TrajectoryFileWriter, TrajectoryFlags, TrajectoryHeader, VERSION};
use bevy_splat_weather::effects::{EmissionRate, builtin_preset};
use bevy_splat_weather::glam::Vec3;
use bevy_splat_weather::mesh::CollisionMesh;
use bevy_splat_weather::rng::SplitMix64;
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
    let path = dir.join(format!("{}-snowfall-paper-{frames}-v{VERSION}.wtraj", scene.name));
    if path.is_file() {
        return path;
    }
    // The paper's load (1000 particles per batch), the bake's worst case.
    let mut preset = builtin_preset("snowfall").expect("preset");
    preset.emitter.rate = EmissionRate::PerBatch(1000);
    preset.frames = frames;
    let mut header = TrajectoryHeader::new(preset.clone(), scene.frame);
    header.scene_gaussians = scene.cloud.len() as u64;
    header.flags = TrajectoryFlags { has_wetness: false, collision_mesh: scene.mesh.is_some() };
    let mut sim = WeatherSimulation::new(SimulationSetup {
        preset: &preset,
        frame: scene.frame,
        stationary: &scene.stationary,
        mesh: scene.mesh.clone(),
        footprint: None,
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

/// The MLP layer's product written as a plain loop (the "hand-written" candidate):
/// out[r][o] = b[o] + Σ_i x[r][i] w[o][i], with w transposed so the inner loop runs over
/// contiguous outputs (auto-vectorised for the baseline x86-64 target).
fn naive_linear(x: &[f32], w: &[f32], b: &[f32], rows: usize, nin: usize, nout: usize, out: &mut [f32]) {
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

/// The machine's f32 FMA peak: ten independent 8-lane FMA chains per thread (enough to
/// hide the FMA latency on two pipes), on one thread and on all.
#[cfg(target_arch = "x86_64")]
fn fma_peak() -> Option<(f64, f64)> {
    use std::arch::x86_64::*;
    if !(std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")) {
        return None;
    }
    #[target_feature(enable = "avx2,fma")]
    fn chains(iters: usize) -> f32 {
        let mut a = [_mm256_set1_ps(1.0); 10];
        let (b, c) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
        for _ in 0..iters {
            for x in a.iter_mut() {
                *x = _mm256_fmadd_ps(*x, b, c);
            }
        }
        let mut s = [0.0f32; 8];
        let t = a.iter().fold(_mm256_setzero_ps(), |t, x| _mm256_add_ps(t, *x));
        // SAFETY: `s` holds 8 floats.
        unsafe { _mm256_storeu_ps(s.as_mut_ptr(), t) };
        s[0]
    }
    let iters = 100_000_000usize;
    let run = |threads: usize| {
        let t = Instant::now();
        let r: f32 = (0..threads)
            .into_par_iter()
            .map(|_| {
                // SAFETY: AVX2 and FMA checked above.
                unsafe { chains(iters) }
            })
            .sum();
        std::hint::black_box(r);
        threads as f64 * iters as f64 * 160.0 / t.elapsed().as_secs_f64() / 1e9
    };
    Some((run(1), run(rayon::current_num_threads())))
}

#[cfg(not(target_arch = "x86_64"))]
fn fma_peak() -> Option<(f64, f64)> {
    None
}

/// The two GEMM candidates on the MLP's dominant product (rows × 128 · 128 × 128, chunks of
/// 4096 rows in parallel as `Mlp` runs them) against the machine's FMA peak, then the whole
/// MLP forward and backward.
fn gemm_comparison() {
    let rows = env_or("BSW_BENCH_ROWS", 150_000usize);
    let chunk = bevy_splat_weather::dynamics::mlp::CHUNK_ROWS;
    let mut rng = SplitMix64::new(1);
    let x: Vec<f32> = (0..rows * 128).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let w: Vec<f32> = (0..128 * 128).map(|_| rng.range_f32(-0.1, 0.1)).collect();
    let bias = vec![0.01f32; 128];
    let mut out = vec![0.0f32; rows * 128];
    let best = |f: &mut dyn FnMut()| {
        (0..5)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min)
    };
    let flops = 2.0 * rows as f64 * 128.0 * 128.0;
    let crate_mm = best(&mut || {
        out.par_chunks_mut(chunk * 128).zip(x.par_chunks(chunk * 128)).for_each(|(o, xc)| {
            let n = xc.len() / 128;
            // SAFETY: n × 128 · 128 × 128 into n × 128, all inside the slices.
            unsafe {
                matrixmultiply::sgemm(
                    n,
                    128,
                    128,
                    1.0,
                    xc.as_ptr(),
                    128,
                    1,
                    w.as_ptr(),
                    1,
                    128,
                    0.0,
                    o.as_mut_ptr(),
                    128,
                    1,
                );
            }
        });
    });
    let naive = best(&mut || {
        out.par_chunks_mut(chunk * 128).zip(x.par_chunks(chunk * 128)).for_each(|(o, xc)| {
            naive_linear(xc, &w, &bias, xc.len() / 128, 128, 128, o);
        });
    });
    if let Some((one, all)) = fma_peak() {
        println!("f32 FMA peak: {one:.1} GFLOP/s on 1 thread, {all:.1} on {}", rayon::current_num_threads());
    }
    println!(
        "GEMM {rows}×128·128×128 ({chunk}-row chunks): matrixmultiply {:.0} ms = {:.1} GFLOP/s; plain loop {:.0} ms = {:.1} GFLOP/s ({:.2}× slower)",
        crate_mm * 1e3,
        flops / crate_mm / 1e9,
        naive * 1e3,
        flops / naive / 1e9,
        naive / crate_mm
    );
    let mut mlp = Mlp::new(47, 128, true, &mut rng);
    for t in mlp.tensors_mut() {
        t.iter_mut().for_each(|v| *v = rng.range_f32(-0.1, 0.1));
    }
    let input: Vec<f32> = (0..rows * 47).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let da: Vec<f32> = (0..rows * 7).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let dm: Vec<f32> = (0..rows * 6).map(|_| rng.range_f32(-1.0, 1.0)).collect();
    let forward = best(&mut || {
        std::hint::black_box(mlp.forward(input.clone(), rows));
    });
    let acts = mlp.forward(input.clone(), rows);
    let backward = best(&mut || {
        std::hint::black_box(mlp.backward(&acts, &da, &dm, false));
    });
    let mlp_flops = 2.0 * rows as f64 * (47.0 * 128.0 + 128.0 * 128.0 + 128.0 * 13.0);
    println!(
        "MLP 47→128→128→13 over {rows} rows: forward {:.0} ms ({:.1} GFLOP/s), backward {:.0} ms ({:.1} GFLOP/s for its ~2× FLOPs)",
        forward * 1e3,
        mlp_flops / forward / 1e9,
        backward * 1e3,
        (2.0 * mlp_flops - 2.0 * rows as f64 * 47.0 * 128.0) / backward / 1e9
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
    for name in scenes.split(',').filter(|n| !n.trim().is_empty()) {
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
