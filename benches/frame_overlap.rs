//! What keeping one GPU weather frame in flight saves an app: a snowfall drawn in place
//! (nothing per moving particle read back, the freeze events kept on the GPU — the plugin's
//! GPU run), with `BSW_BENCH_APP_MS` milliseconds of work on the host per frame standing for
//! the app's other systems and its rendering (spun, not slept), timed two ways per frame:
//!
//! 1. **waiting**: `WeatherSimulation::step` (submit, then wait for the frame), then the app's
//!    work — the frame and the work one after the other;
//! 2. **overlapped** (`WeatherPlugin::overlap_gpu_frames`): `collect_step` of the frame the
//!    last one submitted, `submit_step` of the next, then the app's work — the device
//!    simulates while the host works.
//!
//! Both runs have the same seed and simulate the same frames (checked), in alternating blocks
//! of 10 frames (the overlapped run's frame in flight collected, untimed, at each switch).
//! Reported per frame: the wall time, and the host's time inside the simulation calls
//! (submitting, and any wait). `BSW_BENCH_BATCH` (2,000) flakes per frame,
//! `BSW_BENCH_APP_MS` (default 4), `BSW_BENCH_WARM_FRAMES` (30) and
//! `BSW_BENCH_TIMED_FRAMES` (40). On lavapipe a submission runs inside `queue.submit`, so
//! there is nothing to overlap: recorded, not judged; the figure that matters needs a real GPU
//! (`tools/gpu_device_check.sh`). Results go into BENCHMARKS.md by hand.
//!
//! `CARGO_TARGET_DIR=/tmp/trel cargo bench --no-default-features --features gpu --bench frame_overlap`

#[path = "common/gpu.rs"]
mod gpu;
use gpu::env;

use std::time::{Duration, Instant};

use bevy_splat_weather::effects::simulation::WeatherSimulation;

/// Frames per block before the runs swap.
const BLOCK: usize = 10;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// The app's work: `ms` of host time, spun.
fn app_work(ms: f64) {
    let start = Instant::now();
    let mut x = 1u64;
    while start.elapsed() < Duration::from_secs_f64(ms / 1e3) {
        x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
    }
}

fn main() {
    let Some(ctx) = gpu::context("frame_overlap") else { return };
    println!("adapter: {} (software: {})", ctx.adapter, ctx.software);
    let (batch, warm, timed) =
        (env("BSW_BENCH_BATCH", 2_000), env("BSW_BENCH_WARM_FRAMES", 30), env("BSW_BENCH_TIMED_FRAMES", 40));
    let app_ms = env("BSW_BENCH_APP_MS", 4) as f64;
    let mut runs: Vec<WeatherSimulation> = (0..2)
        .map(|_| {
            let mut sim = gpu::snowfall_on_gpu(&ctx, batch);
            sim.set_reads_events(false);
            sim
        })
        .collect();
    // [waiting, overlapped] × (wall, host in the simulation calls), per timed frame.
    let mut times: [[Vec<f64>; 2]; 2] = Default::default();
    let frames = warm + timed;
    let mut done = [0usize; 2];
    while done[0] < frames || done[1] < frames {
        for (k, sim) in runs.iter_mut().enumerate() {
            for _ in 0..BLOCK.min(frames - done[k]) {
                let start = Instant::now();
                if k == 0 {
                    sim.step().expect("step");
                } else {
                    if sim.step_in_flight() {
                        sim.collect_step().expect("collect");
                    }
                    sim.submit_step().expect("submit");
                }
                let host = start.elapsed().as_secs_f64() * 1e3;
                app_work(app_ms);
                let wall = start.elapsed().as_secs_f64() * 1e3;
                if done[k] >= warm {
                    times[k][0].push(wall);
                    times[k][1].push(host);
                }
                done[k] += 1;
            }
            if sim.step_in_flight() {
                sim.collect_step().expect("collect");
            }
        }
    }
    assert_eq!(runs[0].totals(), runs[1].totals(), "the same weather");
    let [[wait_wall, wait_host], [over_wall, over_host]] = times.map(|t| t.map(median));
    println!(
        "snowfall drawn in place, {batch} flakes per frame, {} moving at the end, {app_ms} ms of app work per frame:",
        runs[0].live()
    );
    println!("| | waiting | overlapped | waiting / overlapped |");
    println!("|---|---|---|---|");
    println!("| wall ms per frame | {wait_wall:.2} | {over_wall:.2} | {:.2}× |", wait_wall / over_wall);
    println!("| host ms in the simulation calls | {wait_host:.2} | {over_host:.2} | {:.2}× |", wait_host / over_host);
}
