//! What keeping GPU weather frames in flight saves an app: a snowfall drawn in place
//! (nothing per moving particle read back, the freeze events kept on the GPU — the plugin's
//! GPU run), stepped in app updates of `BSW_BENCH_FRAMES_PER_UPDATE` (4: the presets' 4 ms
//! frames at 60 updates a second) frames each, with `BSW_BENCH_APP_MS` milliseconds of work on
//! the host per update standing for the app's other systems and its rendering (spun, not
//! slept), timed three ways per update:
//!
//! 1. **waiting**: `WeatherSimulation::step` (submit, then wait) for each frame, then the app's
//!    work — the frames and the work one after the other;
//! 2. **one in flight** (the plugin's rule before frames could be chained): each frame
//!    `collect_step` of the one before, then `submit_step` — the first frame of an update
//!    collects the last update's, the others wait for the frame just submitted; the last
//!    stays in flight through the app's work;
//! 3. **chained** (`WeatherPlugin::overlap_gpu_frames` now): `collect_step` of every frame the
//!    last update submitted, then the update's frames submitted back to back
//!    (`can_submit_step`), all in flight through the app's work.
//!
//! All three runs have the same seed and simulate the same frames (checked), in alternating
//! blocks of 5 updates (a run's frames in flight collected, untimed, at each switch).
//! Reported per update: the wall time, and the host's time inside the simulation calls
//! (submitting, collecting, any wait). `BSW_BENCH_BATCH` (2,000) flakes per frame,
//! `BSW_BENCH_APP_MS` (default 4), `BSW_BENCH_WARM_UPDATES` (5) and `BSW_BENCH_TIMED_UPDATES`
//! (10). On lavapipe a submission runs inside `queue.submit`, so there is nothing to overlap:
//! recorded, not judged; the figure that matters needs a real GPU
//! (`tools/gpu_device_check.sh`). Results go into BENCHMARKS.md by hand.
//!
//! `CARGO_TARGET_DIR=/tmp/trel cargo bench --no-default-features --features gpu --bench frame_overlap`

#[path = "common/gpu.rs"]
mod gpu;
use gpu::env;

use std::time::{Duration, Instant};

use bevy_splat_weather::effects::simulation::WeatherSimulation;

/// Updates per block before the runs swap.
const BLOCK: usize = 5;
/// The ways of stepping, in the order of the table.
const MODES: [&str; 3] = ["waiting", "one in flight", "chained"];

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

/// One update of `frames` frames of `sim` stepped the way of mode `k`.
fn update(sim: &mut WeatherSimulation, k: usize, frames: usize) {
    match k {
        0 => (0..frames).for_each(|_| drop(sim.step().expect("step"))),
        1 => {
            for _ in 0..frames {
                if sim.step_in_flight() {
                    sim.collect_step().expect("collect");
                }
                sim.submit_step().expect("submit");
            }
        }
        _ => {
            while sim.step_in_flight() {
                sim.collect_step().expect("collect");
            }
            for _ in 0..frames {
                if sim.step_in_flight() && !sim.can_submit_step() {
                    sim.collect_step().expect("collect");
                }
                sim.submit_step().expect("submit");
            }
        }
    }
}

fn main() {
    let Some(ctx) = gpu::context("frame_overlap") else { return };
    println!("adapter: {} (software: {})", ctx.adapter, ctx.software);
    let (batch, warm, timed) =
        (env("BSW_BENCH_BATCH", 2_000), env("BSW_BENCH_WARM_UPDATES", 5), env("BSW_BENCH_TIMED_UPDATES", 10));
    let per_update = env("BSW_BENCH_FRAMES_PER_UPDATE", 4);
    let app_ms = env("BSW_BENCH_APP_MS", 4) as f64;
    let mut runs: Vec<WeatherSimulation> = MODES
        .iter()
        .map(|_| {
            let mut sim = gpu::snowfall_on_gpu(&ctx, batch);
            sim.set_reads_events(false);
            sim
        })
        .collect();
    // Per mode: (wall, host in the simulation calls) per timed update.
    let mut times: [[Vec<f64>; 2]; 3] = Default::default();
    let updates = warm + timed;
    let mut done = [0usize; 3];
    while done.iter().any(|&d| d < updates) {
        for (k, sim) in runs.iter_mut().enumerate() {
            for _ in 0..BLOCK.min(updates - done[k]) {
                let start = Instant::now();
                update(sim, k, per_update);
                let host = start.elapsed().as_secs_f64() * 1e3;
                app_work(app_ms);
                let wall = start.elapsed().as_secs_f64() * 1e3;
                if done[k] >= warm {
                    times[k][0].push(wall);
                    times[k][1].push(host);
                }
                done[k] += 1;
            }
            while sim.step_in_flight() {
                sim.collect_step().expect("collect");
            }
        }
    }
    for sim in &runs[1..] {
        assert_eq!(runs[0].totals(), sim.totals(), "the same weather");
    }
    let [wall, host] = [0, 1].map(|i| times.iter().map(|t| median(t[i].clone())).collect::<Vec<_>>());
    println!(
        "snowfall drawn in place, {batch} flakes per frame, {per_update} frames per update, {} moving at the end, {app_ms} ms of app work per update:",
        runs[0].live()
    );
    println!("| per update | {} | waiting / chained |", MODES.join(" | "));
    println!("|---|---|---|---|---|");
    for (name, v) in [("wall ms", &wall), ("host ms in the simulation calls", &host)] {
        println!("| {name} | {:.1} | {:.1} | {:.1} | {:.2}× |", v[0], v[1], v[2], v[0] / v[2]);
    }
    let frames = MODES.len() * updates * per_update;
    println!(
        "read-backs {}, staging buffers made {} (pooled), for {frames} frames",
        ctx.reads(),
        ctx.staging_buffers_made()
    );
}
