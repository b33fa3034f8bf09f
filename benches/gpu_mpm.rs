//! The GPU MLS-MPM solver against the CPU solver in the same run: particle-substeps per
//! second for a block of falling snow on the 64³ grid (ground plane, dispersed airborne
//! phase, the presets' solver settings), with P2G as the atomic scatter and as the binned
//! gather, and the time of each GPU kernel (P2G of both methods; the gather's includes its
//! binning).
//!
//! Then the whole weather frame: the paper's snowfall over the demo scene on the CPU driver
//! and on the GPU-resident one (`WeatherSimulation::use_gpu`: emission, substeps, freezing,
//! snapping, accumulation and compaction as kernels, positions read back for the record),
//! after `BSW_BENCH_WARM_FRAMES` (default 60) frames, timed over `BSW_BENCH_WEATHER_FRAMES`
//! (20), with the GPU setup (distance grid, pipelines) timed apart.
//!
//! `cargo bench --bench gpu_mpm` (feature `gpu`, on by default). Env: `BSW_BENCH_PARTICLES`
//! (comma-separated counts, default `20000,100000`), `BSW_BENCH_FRAMES` (3). On a machine
//! without a GPU it runs on whatever adapter wgpu finds (lavapipe here): recorded, not judged.
//! Results go into BENCHMARKS.md by hand.

#[path = "common/gpu.rs"]
mod gpu;

use std::sync::Arc;
use std::time::Instant;

use bevy_splat_weather::demo::{DemoSceneOptions, build_demo_scene};
use bevy_splat_weather::effects::builtin_preset;
use bevy_splat_weather::effects::preset::EmissionRate;
use bevy_splat_weather::effects::simulation::{SimulationSetup, WeatherSimulation, prepare_scene};
use bevy_splat_weather::glam::Vec3;
use bevy_splat_weather::mesh::CollisionMesh;
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::scene::ground::{GroundOptions, UpAxis};
use bevy_splat_weather::sim::gpu::{GpuContext, GpuSolver, P2gMethod};
use bevy_splat_weather::sim::{MaterialParams, MpmSolver, SolverConfig};

fn env_list(key: &str, default: &str) -> Vec<usize> {
    std::env::var(key)
        .unwrap_or_else(|_| default.to_string())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect()
}

fn snow_block(n: usize) -> MpmSolver {
    let config = SolverConfig {
        resolution: 64,
        gravity: Vec3::new(0.0, -9.8, 0.0),
        ground_height: Some(0.05),
        walls: true,
        dispersed: true,
    };
    let mut s = MpmSolver::new(config).expect("solver");
    let snow = s.add_material(MaterialParams::paper_snow()).expect("snow");
    let mut rng = SplitMix64::new(1);
    let xs: Vec<Vec3> =
        (0..n).map(|_| Vec3::new(rng.range_f32(0.1, 0.9), rng.range_f32(0.3, 0.9), rng.range_f32(0.1, 0.9))).collect();
    let vs = vec![Vec3::new(0.0, -0.5, 0.0); n];
    s.add_particles(&xs, &vs, snow).expect("particles");
    s
}

fn main() {
    let Some(context) = gpu::context("gpu_mpm") else { return };
    let frames = env_list("BSW_BENCH_FRAMES", "3").first().copied().unwrap_or(3).max(1);
    println!("GPU MLS-MPM vs the CPU solver, 64³, snow, {frames} frames of 4 ms; adapter: {}", context.adapter);
    println!(
        "{:>9} {:>9} {:>11} {:>12} {:>11} {:>7} {:>11} {:>10} {:>8} {:>8}",
        "particles",
        "substeps",
        "CPU Mp·s/s",
        "GPU scatter",
        "GPU gather",
        "GPU/CPU",
        "P2G scat ms",
        "P2G gat ms",
        "grid ms",
        "G2P ms"
    );
    for n in env_list("BSW_BENCH_PARTICLES", "20000,100000") {
        let mut cpu = snow_block(n);
        let mut gpu = GpuSolver::from_cpu(context.clone(), &cpu).expect("upload");
        let mut gather = GpuSolver::from_cpu(context.clone(), &cpu).expect("upload");
        gather.set_p2g_method(P2gMethod::Gather);
        // Warm up (first dispatches compile pipelines in the driver).
        cpu.step_frame(4e-3).expect("cpu");
        gpu.step_frame(4e-3).expect("gpu");
        gather.step_frame(4e-3).expect("gpu");
        let t = Instant::now();
        let mut cpu_substeps = 0u64;
        for _ in 0..frames {
            cpu_substeps += u64::from(cpu.step_frame(4e-3).expect("cpu").substeps);
        }
        let cpu_rate = (n as f64 * cpu_substeps as f64) / t.elapsed().as_secs_f64();
        let rate = |g: &mut GpuSolver| {
            let t = Instant::now();
            let mut substeps = 0u64;
            for _ in 0..frames {
                substeps += u64::from(g.step_frame(4e-3).expect("gpu"));
            }
            g.finish().expect("finish");
            ((n as f64 * substeps as f64) / t.elapsed().as_secs_f64(), substeps)
        };
        let (gpu_rate, gpu_substeps) = rate(&mut gpu);
        let (gather_rate, _) = rate(&mut gather);
        let time = |f: &mut dyn FnMut()| {
            let reps = 5;
            let t = Instant::now();
            for _ in 0..reps {
                f();
            }
            t.elapsed().as_secs_f64() * 1e3 / f64::from(reps)
        };
        let dt = 3e-4;
        let p2g = time(&mut || gpu.p2g_only(dt).expect("p2g"));
        let p2g_gather = time(&mut || gather.p2g_only(dt).expect("p2g"));
        let grid = time(&mut || {
            gpu.grid_update_only(dt);
            gpu.finish().expect("finish");
        });
        let g2p = time(&mut || {
            gpu.g2p_only(dt);
            gpu.finish().expect("finish");
        });
        println!(
            "{n:>9} {gpu_substeps:>9} {:>11.2} {:>12.2} {:>11.2} {:>7.2} {p2g:>11.2} {p2g_gather:>10.2} {grid:>8.2} {g2p:>8.2}",
            cpu_rate / 1e6,
            gpu_rate / 1e6,
            gather_rate / 1e6,
            gpu_rate.max(gather_rate) / cpu_rate
        );
        // The solver-level round trip: the whole state goes up and comes back every frame.
        let mut host = snow_block(n);
        let t = Instant::now();
        for _ in 0..frames {
            gpu.run_frame(&mut host, 4e-3).expect("run_frame");
        }
        let round_trip = t.elapsed().as_secs_f64() * 1e3 / f64::from(frames as u32);
        println!("{:>9} GpuSolver::run_frame (the whole state up and back each frame): {round_trip:.1} ms/frame", "");
        println!(
            "{:>9} sustained at 60 frames/s × 13 substeps: CPU {:.0} particles, GPU {:.0} particles",
            "",
            cpu_rate / 780.0,
            gpu_rate / 780.0
        );
    }
    weather_frames(context);
}

/// The whole weather frame, CPU driver against the GPU-resident one (module notes).
fn weather_frames(context: Arc<GpuContext>) {
    let warm = env_list("BSW_BENCH_WARM_FRAMES", "60").first().copied().unwrap_or(60) as u32;
    let timed = env_list("BSW_BENCH_WEATHER_FRAMES", "20").first().copied().unwrap_or(20).max(1) as u32;
    let d = build_demo_scene(&DemoSceneOptions::default());
    let mesh = CollisionMesh::new(d.mesh).expect("demo mesh");
    let ground = GroundOptions { up: Some(UpAxis::PosY), ..Default::default() };
    let prepared = prepare_scene(&d.cloud, Some(&mesh), &ground).expect("prepare");
    // The paper's load: 1000 flakes per batch.
    let mut preset = builtin_preset("snowfall").expect("preset");
    preset.emitter.rate = EmissionRate::PerBatch(1000);
    let make = || {
        WeatherSimulation::new(SimulationSetup {
            preset: &preset,
            frame: prepared.frame,
            stationary: &prepared.stationary,
            mesh: Some(mesh.clone()),
            footprint: prepared.footprint.clone(),
            seed: 0,
        })
        .expect("simulation")
    };
    let mut cpu = make();
    let mut gpu = make();
    let t = Instant::now();
    gpu.use_gpu(context).expect("gpu");
    let setup_ms = t.elapsed().as_secs_f64() * 1e3;
    for _ in 0..warm {
        cpu.step().expect("cpu step");
        gpu.step().expect("gpu step");
    }
    let run = |sim: &mut WeatherSimulation| {
        let t = Instant::now();
        let mut substeps = 0u64;
        for _ in 0..timed {
            substeps += u64::from(sim.step().expect("step").substeps);
        }
        (t.elapsed().as_secs_f64() * 1e3 / f64::from(timed), substeps)
    };
    let (live_cpu, live_gpu) = (cpu.live(), gpu.live());
    let (cpu_ms, cpu_sub) = run(&mut cpu);
    let (gpu_ms, gpu_sub) = run(&mut gpu);
    println!();
    println!(
        "Weather frame, paper snowfall on the demo scene, frames {warm}..{}: GPU setup (distance grid, kernels) {setup_ms:.0} ms",
        warm + timed
    );
    println!("{:>10} {:>8} {:>12} {:>10} {:>18}", "driver", "live", "substeps/f", "ms/frame", "M particle-subst/s");
    for (name, live, ms, sub) in [("CPU", live_cpu, cpu_ms, cpu_sub), ("GPU", live_gpu, gpu_ms, gpu_sub)] {
        let per_frame = sub as f64 / f64::from(timed);
        println!("{name:>10} {live:>8} {per_frame:>12.1} {ms:>10.1} {:>18.2}", live as f64 * per_frame / ms / 1e3);
    }
    println!("{:>10} GPU / CPU time per frame: {:.2}", "", gpu_ms / cpu_ms);
}
