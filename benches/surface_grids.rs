//! The surface grids' per-frame cost and what keeping the freeze events on the GPU saves:
//!
//! 1. **Deposit and decay**, one frame of `n` landings into the built-in 64³ wetness grid and
//!    64³ snow-cover grid: on the CPU (`SurfaceGrid::deposit` per landing and grid, then
//!    `end_frame`, one thread as the driver runs it) against the GPU kernels
//!    (`GpuSurfaces::record`: deposit, tick, fold over both grids' 524,288 cells), timed to a
//!    wait on a 16-byte status read; the events are written once, before the timing, as a GPU
//!    frame finds them in its buffer.
//! 2. **A whole GPU frame** of a snowfall drawn in place (collided slots and grids on the
//!    GPU, nothing per moving particle read back), with its freeze events read back (64 bytes
//!    per landing, the path every frame took before) against kept on the GPU
//!    (`set_reads_events(false)`: the status and the counts, 32 bytes); two runs of the same
//!    seed, interleaved per frame, each first every other frame.
//!
//! `BSW_BENCH_EVENTS` (default 600,6000) landings per frame for part 1; `BSW_BENCH_BATCH`
//! (2,000) flakes per frame, `BSW_BENCH_WARM_FRAMES` (30) untimed and
//! `BSW_BENCH_TIMED_FRAMES` (20) timed frames for part 2. On a machine without a GPU it runs
//! on whatever adapter wgpu finds (lavapipe here): recorded, not judged. Results go into
//! BENCHMARKS.md by hand.
//!
//! `CARGO_TARGET_DIR=/tmp/trel cargo bench --no-default-features --features gpu --bench surface_grids`

#[path = "common/gpu.rs"]
mod gpu;
use gpu::env;

use std::sync::Arc;
use std::time::Instant;

use bevy_splat_weather::effects::builtin_preset;
use bevy_splat_weather::effects::gpu_surface::GpuSurfaces;
use bevy_splat_weather::effects::simulation::WeatherSimulation;
use bevy_splat_weather::effects::surface::{GridParams, SurfaceGrid};
use bevy_splat_weather::effects::volume::WeatherVolume;
use bevy_splat_weather::glam::Vec3;
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::sim::gpu::GpuContext;
use bevy_splat_weather::splat::Aabb;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Part 1 for `n` landings per frame: (CPU ms, GPU ms), medians over `frames` frames.
fn deposit_and_decay(ctx: &Arc<GpuContext>, n: usize, frames: usize) -> (f64, f64) {
    let bounds = Aabb { min: Vec3::ZERO, max: Vec3::ONE };
    let rain = builtin_preset("rainfall").expect("rainfall");
    let snow = builtin_preset("snowfall").expect("snowfall");
    let wet = GridParams::from(rain.collision.wetness.as_ref().expect("wetness"));
    let cover = GridParams::cover(snow.collision.cover.as_ref().expect("cover"), bounds, 2e4);
    let mut cpu = [SurfaceGrid::new(bounds, &wet), SurfaceGrid::new(bounds, &cover)];
    let volume = WeatherVolume::of_preset(&rain);
    let fade = rain.appearance.edge_fade;
    let mut gpu =
        GpuSurfaces::new(ctx.clone(), [Some(&cpu[0]), Some(&cpu[1])], &volume, fade).expect("kernels").expect("grids");
    let mut rng = SplitMix64::new(2);
    let landings: Vec<(Vec3, Vec3)> = (0..n)
        .map(|_| {
            let (x, z) = (rng.range_f32(0.0, 1.0), rng.range_f32(0.0, 1.0));
            let y = if rng.next_f32() < 0.3 { 0.4 } else { 0.0 };
            (Vec3::new(x, y + 0.05, z), Vec3::new(x, y, z))
        })
        .collect();
    let mut words: Vec<u32> = vec![n as u32, 0, 0, 0];
    for (sim, surface) in &landings {
        let v = |p: Vec3| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits(), 0];
        words.extend(v(*surface).into_iter().chain(v(*sim)).chain(v(Vec3::Y)).chain(v(*surface)));
    }
    let usage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST;
    let init = |label: &str, bytes: &[u8]| {
        use wgpu::util::DeviceExt;
        ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(label), contents: bytes, usage })
    };
    let events = init("bench events", bytemuck::cast_slice(&words));
    let status = init("bench status", bytemuck::cast_slice(&[0u32; 4]));
    let (mut t_cpu, mut t_gpu) = (Vec::new(), Vec::new());
    for f in 0..frames as u32 + 3 {
        let start = Instant::now();
        for (sim, surface) in &landings {
            let weight = volume.side_fade(*sim, fade);
            for g in &mut cpu {
                g.deposit(*surface, weight);
            }
        }
        cpu.iter_mut().for_each(|g| {
            g.end_frame(f);
        });
        let cpu_ms = start.elapsed().as_secs_f64() * 1e3;
        let start = Instant::now();
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        gpu.record(&mut encoder, &events, n, &status, f, None);
        ctx.queue.submit([encoder.finish()]);
        let overflow = ctx.read_buffer::<u32>(&status, 16).expect("status")[0];
        let gpu_ms = start.elapsed().as_secs_f64() * 1e3;
        assert_eq!(overflow, 0, "no overflow");
        if f >= 3 {
            t_cpu.push(cpu_ms);
            t_gpu.push(gpu_ms);
        }
    }
    (median(t_cpu), median(t_gpu))
}

/// Part 2: (ms with the events read, ms with them kept, landings per frame), medians.
fn whole_frames(ctx: &Arc<GpuContext>, batch: usize, warm: usize, timed: usize) -> (f64, f64, f64) {
    let mut runs: Vec<WeatherSimulation> = (0..2).map(|_| gpu::snowfall_on_gpu(ctx, batch)).collect();
    runs[1].set_reads_events(false);
    let (mut read, mut kept, mut landed) = (Vec::new(), Vec::new(), Vec::new());
    for f in 0..warm + timed {
        let mut times = [0.0; 2];
        // Each goes first every other frame.
        let order = if f % 2 == 0 { [0, 1] } else { [1, 0] };
        for k in order {
            let sim = &mut runs[k];
            let start = Instant::now();
            let outcome = sim.step().expect("step");
            times[k] = start.elapsed().as_secs_f64() * 1e3;
            if k == 0 && f >= warm {
                landed.push(outcome.record.freezes.len() as f64);
            }
        }
        if f >= warm {
            read.push(times[0]);
            kept.push(times[1]);
        }
    }
    assert_eq!(runs[0].totals(), runs[1].totals(), "the same weather");
    (median(read), median(kept), median(landed))
}

fn main() {
    let Some(ctx) = gpu::context("surface_grids") else { return };
    println!("adapter: {} (software: {})", ctx.adapter, ctx.software);
    let events = std::env::var("BSW_BENCH_EVENTS").unwrap_or_else(|_| "600,6000".into());
    println!("| landings per frame | CPU deposit + decay | GPU kernels | CPU / GPU |");
    println!("|---|---|---|---|");
    for n in events.split(',').filter_map(|s| s.trim().parse::<usize>().ok()) {
        let (cpu, gpu) = deposit_and_decay(&ctx, n, 15);
        println!("| {n} | {cpu:.2} ms | {gpu:.2} ms | {:.2}× |", cpu / gpu);
    }
    let (batch, warm, timed) =
        (env("BSW_BENCH_BATCH", 2_000), env("BSW_BENCH_WARM_FRAMES", 30), env("BSW_BENCH_TIMED_FRAMES", 20));
    let (read, kept, landed) = whole_frames(&ctx, batch, warm, timed);
    println!();
    println!("snowfall drawn in place, {batch} flakes per frame, median {landed:.0} landings per frame:");
    println!("| events read back | events kept on the GPU | read / kept |");
    println!("|---|---|---|");
    println!("| {read:.1} ms | {kept:.1} ms | {:.2}× |", read / kept);
}
