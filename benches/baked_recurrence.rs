//! A baked effect's per-frame network work, three ways on the same frames of one GPU
//! snowfall (the authors' network sizes: 128 hidden, 12-wide embeddings):
//!
//! - **CPU**: `BakedPlayback::advance` with the CPU MLP (rayon), fed the positions read back;
//! - **CPU + GPU inference**: the same with `BakedPlayback::use_gpu` (the rows encoded and
//!   run on the GPU: 17 floats up and 13 back per particle, a wait per class), the path a
//!   baked effect took before its recurrence moved to the GPU;
//! - **GPU resident**: `GpuRecurrence::step` and `step_collided` on the resident particles
//!   (nothing per particle crosses the bus), then the collided redraw; timed to a wait on
//!   its last buffer.
//!
//! The moving flakes are emitted `BSW_BENCH_BATCH` (default 2,000) per frame above the ground;
//! `BSW_BENCH_WARM_FRAMES` (10) untimed, then `BSW_BENCH_TIMED_FRAMES` (8) timed, the three
//! paths interleaved per frame. On a machine without a GPU it runs on whatever adapter wgpu
//! finds (lavapipe here): recorded, not judged. Results go into BENCHMARKS.md by hand.
//!
//! `CARGO_TARGET_DIR=/tmp/trel cargo bench --no-default-features --features gpu --bench baked_recurrence`

#[path = "common/gpu.rs"]
mod gpu;
use gpu::env;

use std::time::Instant;

use bevy_splat_weather::dynamics::{BakedPlayback, DynamicsConfig, GpuRecurrence, NeuralDynamics};
use bevy_splat_weather::effects::builtin_preset;
use bevy_splat_weather::effects::compose::FrameComposer;
use bevy_splat_weather::effects::look::Look;
use bevy_splat_weather::effects::preset::EmissionRate;
use bevy_splat_weather::effects::simulation::{SimulationSetup, WeatherSimulation};
use bevy_splat_weather::glam::{Quat, Vec3};
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::scene::frame::SimFrame;

/// Networks whose heads act (small random weights), as a trained bake's do.
fn dynamics() -> NeuralDynamics {
    let mut d = NeuralDynamics::new(DynamicsConfig::default(), 7);
    let mut rng = SplitMix64::new(8);
    let mut randomise = |t: &mut [f32]| t.iter_mut().for_each(|w| *w = rng.range_f32(-0.003, 0.003));
    randomise(&mut d.active.mlp.appearance_head.weight);
    randomise(&mut d.collided.mlp.appearance_head.weight);
    if let Some(m) = d.active.mlp.motion_head.as_mut() {
        randomise(&mut m.weight);
    }
    d
}

fn main() {
    let Some(ctx) = gpu::context("baked_recurrence") else { return };
    let (batch, warm, timed) =
        (env("BSW_BENCH_BATCH", 2_000), env("BSW_BENCH_WARM_FRAMES", 10), env("BSW_BENCH_TIMED_FRAMES", 8));
    println!("adapter: {} (software: {})", ctx.adapter, ctx.software);
    let mut preset = builtin_preset("snowfall").expect("snowfall");
    preset.emitter.rate = EmissionRate::PerBatch(batch as u32);
    let frame = SimFrame::from_parts(Quat::IDENTITY, Vec3::ZERO, 1.0, Vec3::ZERO).expect("frame");
    let setup = SimulationSetup { preset: &preset, frame, stationary: &[], mesh: None, footprint: None, seed: 3 };
    let mut sim = WeatherSimulation::new(setup).expect("simulation");
    sim.use_gpu(ctx.clone()).expect("gpu");
    let dynamics = dynamics();
    let look = Look::new(&preset, frame, sim.volume().clone(), 3);
    let mut composer = FrameComposer::new(look.clone(), None);
    let mut cpu = BakedPlayback::new(dynamics.clone(), &composer, frame);
    let mut inference = cpu.clone();
    inference.use_gpu(ctx.clone()).expect("gpu inference");
    let mut resident = GpuRecurrence::new(ctx.clone(), &dynamics, cpu.recurrence(), &look).expect("recurrence");
    sim.refine_on_gpu(resident.refinement()).expect("refine");
    sim.draw_collided_on_gpu();
    sim.refine_collided_on_gpu(resident.collided_refinement());
    let (mut t_cpu, mut t_inference, mut t_resident, mut live) = (0.0, 0.0, 0.0, 0usize);
    for f in 0..warm + timed {
        let record = sim.step().expect("step").record;
        let t = record.frame;
        composer.push(&record);
        let clock = Instant::now();
        cpu.advance(&composer);
        let a = clock.elapsed().as_secs_f64();
        let clock = Instant::now();
        inference.advance(&composer);
        let b = clock.elapsed().as_secs_f64();
        let clock = Instant::now();
        let particles = sim.gpu_particles().expect("particles");
        resident.step(&particles, t).expect("step");
        if let Some(slots) = sim.gpu_collided_particles() {
            resident.step_collided(&slots, t).expect("collided step");
        }
        sim.redraw_collided_on_gpu();
        let particles = sim.gpu_particles().expect("particles");
        let _: Vec<u32> = ctx.read_buffer(particles.refine, 16).expect("wait");
        let c = clock.elapsed().as_secs_f64();
        if f >= warm {
            t_cpu += a;
            t_inference += b;
            t_resident += c;
            live += particles.count;
        }
    }
    if let Some(e) = inference.gpu_error() {
        println!("GPU inference fell back to the CPU: {e}");
    }
    let n = timed.max(1) as f64;
    let per = |s: f64| 1e3 * s / n;
    println!("mean live particles {:.0}, collided {} at the end", live as f64 / n, sim.collided_on_gpu_len());
    println!("| path | ms/frame | ratio to CPU |");
    println!("|---|---|---|");
    for (name, s) in [("CPU", t_cpu), ("CPU + GPU inference", t_inference), ("GPU resident", t_resident)] {
        println!("| {name} | {:.1} | {:.2} |", per(s), t_cpu / s.max(1e-12));
    }
}
