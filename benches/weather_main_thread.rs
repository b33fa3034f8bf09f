//! What stepping in the render world takes off the main thread: a live GPU snowfall drawn in
//! place on Bevy's render device (a headless app: `plugin::headless_plugins()`, the splat
//! renderer, no camera), `BSW_BENCH_BATCH` flakes per frame, one frame per app update,
//! stepped two ways:
//!
//! 1. **render world** (`WeatherPlugin::step_in_render_world`, the default): the main world's
//!    fixed tick only counts, the render world simulates;
//! 2. **main world**: the fixed tick simulates (collect, submit) in `FixedUpdate`.
//!
//! Per update it records the main thread's milliseconds inside the weather's fixed-step set
//! (`WeatherSystems::Step`, timed by systems ordered around it), the whole `app.update()` and
//! `WeatherStats::sim_ms` (the tick that collected the frame, wherever it ran). The render
//! world's frames reach the stats one update later, so its timed updates simulate frames one
//! or two later than the main world's, with more snow in the air.
//! Pipelined rendering is off in `headless_plugins()`, so the update includes the render
//! world either way: the first figure is the one that changes, and with pipelined rendering
//! (a windowed app's default) it is the main thread's saving. Both runs have the same seed
//! and simulate the same frames (checked). `BSW_BENCH_BATCH` (2,000),
//! `BSW_BENCH_WARM_FRAMES` (10) and `BSW_BENCH_TIMED_FRAMES` (20); on lavapipe: recorded, not
//! judged. Results go into BENCHMARKS.md by hand.
//!
//! `cargo bench --profile dev --bench weather_main_thread` (the dev profile builds the
//! dependencies at opt-level 3; a release build of Bevy takes ~14 min here)

#[path = "common/gpu.rs"]
mod gpu;
use gpu::env;

use std::time::{Duration, Instant};

use bevy::prelude::*;
use bevy_splat_weather::effects::EmissionRate;
use bevy_splat_weather::plugin::{
    SplatAssetPlugin, SplatRenderPlugin, WeatherBackend, WeatherEffect, WeatherPlugin, WeatherPreset,
    WeatherPresetPlugin, WeatherStats, WeatherSystems,
};

/// Main-thread time inside the weather's fixed-step set this update.
#[derive(Resource, Default)]
struct StepTime {
    started: Option<Instant>,
    spent: Duration,
}

fn start(mut t: ResMut<StepTime>) {
    t.started = Some(Instant::now());
}

fn stop(mut t: ResMut<StepTime>) {
    if let Some(s) = t.started.take() {
        t.spent += s.elapsed();
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// What one way of stepping measured (medians over the timed updates).
struct Measured {
    /// Main-thread ms inside the step set.
    step_ms: f64,
    /// Ms per `app.update()`.
    update_ms: f64,
    /// `WeatherStats::sim_ms`: host ms of the tick that collected each frame, wherever it ran.
    sim_ms: f64,
    /// Emitted and collided at the end.
    totals: (u64, u64),
    backend: String,
}

/// One way of stepping; `None` when the GPU backend fell back to the CPU.
fn run(in_render_world: bool, batch: u32, warm: u32, timed: u32) -> Option<Measured> {
    let mut app = App::new();
    app.add_plugins(bevy_splat_weather::plugin::headless_plugins()).add_plugins((
        SplatAssetPlugin,
        SplatRenderPlugin,
        WeatherPresetPlugin,
        WeatherPlugin { max_steps_per_update: 1, step_in_render_world: in_render_world, ..default() },
    ));
    app.init_resource::<StepTime>()
        .add_systems(FixedUpdate, (start.before(WeatherSystems::Step), stop.after(WeatherSystems::Step)));
    app.finish();
    app.cleanup();
    app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(Duration::from_millis(4)));
    let mut preset = bevy_splat_weather::effects::builtin_preset("snowfall").expect("snowfall");
    preset.emitter.rate = EmissionRate::PerBatch(batch);
    preset.emitter.region.min.y = 0.1;
    preset.emitter.region.max.y = 0.3;
    let handle = app.world_mut().resource_mut::<Assets<WeatherPreset>>().add(WeatherPreset(preset));
    let effect = WeatherEffect { seed: 3, backend: WeatherBackend::Gpu, ..WeatherEffect::new(handle) };
    let e = app.world_mut().spawn(effect).id();
    let stats = |app: &App| app.world().get::<WeatherStats>(e).cloned().unwrap_or_default();
    let (mut step_ms, mut update_ms, mut sim_ms) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..10 * (warm + timed) + 100 {
        app.world_mut().resource_mut::<StepTime>().spent = Duration::ZERO;
        let started = Instant::now();
        app.update();
        let wall = started.elapsed().as_secs_f64() * 1e3;
        let s = stats(&app);
        if s.running && !s.backend.starts_with("GPU") {
            println!("weather_main_thread: skipped: {}", s.backend);
            return None;
        }
        if s.frame > warm {
            step_ms.push(app.world().resource::<StepTime>().spent.as_secs_f64() * 1e3);
            update_ms.push(wall);
            sim_ms.push(f64::from(s.sim_ms));
        }
        if s.frame >= warm + timed {
            return Some(Measured {
                step_ms: median(step_ms),
                update_ms: median(update_ms),
                sim_ms: median(sim_ms),
                totals: (s.emitted, s.collided_total),
                backend: s.backend,
            });
        }
    }
    panic!("the effect did not simulate {} frames", warm + timed);
}

fn main() {
    let batch = env("BSW_BENCH_BATCH", 2_000) as u32;
    let (warm, timed) = (env("BSW_BENCH_WARM_FRAMES", 10) as u32, env("BSW_BENCH_TIMED_FRAMES", 20) as u32);
    let Some(render) = run(true, batch, warm, timed) else { return };
    let Some(main) = run(false, batch, warm, timed) else { return };
    assert_eq!(render.totals, main.totals, "the same frames");
    println!("{}", render.backend);
    println!(
        "snowfall drawn in place, {batch} flakes per frame, {} emitted over {} frames:",
        render.totals.0,
        warm + timed
    );
    println!("| stepped in | main-thread ms in the step set | ms per update | sim_ms per frame |");
    println!("|---|---|---|---|");
    for (name, m) in [("the render world", &render), ("the main world", &main)] {
        println!("| {name} | {:.3} | {:.1} | {:.1} |", m.step_ms, m.update_ms, m.sim_ms);
    }
}
