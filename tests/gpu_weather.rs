//! Whole weather runs with the MPM substeps on the GPU (`WeatherSimulation::use_gpu`) against
//! the same runs on the CPU: snowfall, rainfall and a sandstorm over the block scene. The
//! emitter is shared, so the emitted counts are equal; collided and live counts, the centre of
//! mass of the live particles and the collided snow's depth map on the block agree within the
//! stated tolerances; no collided particle ends inside the closed block mesh. Without a GPU
//! adapter the tests skip with a message (they fail under `CI=true`; `.ci/run` installs
//! lavapipe).
#![cfg(feature = "gpu")]

mod common;

use std::sync::Arc;

use bevy_splat_weather::effects::simulation::{SimulationSetup, SimulationTotals, WeatherSimulation};
use bevy_splat_weather::effects::trajectory::FreezeEvent;
use bevy_splat_weather::sim::gpu::GpuContext;
use common::weather::{block, block_gaussians, frame, small};
use glam::Vec3;

fn context() -> Option<Arc<GpuContext>> {
    match GpuContext::headless() {
        Ok(c) => Some(Arc::new(c)),
        Err(e) => {
            assert!(!common::in_ci(), "CI=true but {e}");
            eprintln!("skipping: {e}");
            None
        }
    }
}

struct Run {
    totals: SimulationTotals,
    live_centre: Vec3,
    live: usize,
    freezes: Vec<FreezeEvent>,
}

fn run(name: &str, frames: u32, gpu: Option<Arc<GpuContext>>) -> Run {
    let preset = small(name, 40);
    let stationary = block_gaussians();
    let mut sim = WeatherSimulation::new(SimulationSetup {
        preset: &preset,
        frame: frame(),
        stationary: &stationary,
        mesh: Some(block()),
        footprint: None,
        seed: 11,
    })
    .expect("setup");
    if let Some(ctx) = gpu {
        sim.use_gpu(ctx).expect("gpu");
    }
    let mut freezes = Vec::new();
    let mut last = None;
    for _ in 0..frames {
        let r = sim.step().expect("step").record;
        freezes.extend(r.freezes.iter().copied());
        last = Some(r);
    }
    let r = last.expect("frames");
    let live = r.positions.len();
    let live_centre = r.positions.iter().copied().sum::<Vec3>() / live.max(1) as f32;
    Run { totals: sim.totals(), live_centre, live, freezes }
}

/// Collided particles per cell of a 8 × 8 map over the block's top (scene x, z ∈ [0.3, 0.7]).
fn depth_map(freezes: &[FreezeEvent]) -> Vec<f32> {
    let mut map = vec![0.0; 64];
    for e in freezes.iter().filter(|e| e.position.y > 0.15) {
        let (u, v) = ((e.position.x - 0.3) / 0.4, (e.position.z - 0.3) / 0.4);
        if (0.0..1.0).contains(&u) && (0.0..1.0).contains(&v) {
            map[(u * 8.0) as usize + 8 * (v * 8.0) as usize] += 1.0;
        }
    }
    map
}

#[test]
fn weather_on_the_gpu_follows_the_cpu_run() {
    let Some(ctx) = context() else { return };
    eprintln!("GPU: {}", ctx.adapter);
    for (name, frames) in [("snowfall", 120), ("rainfall", 100), ("sandstorm", 80)] {
        let cpu = run(name, frames, None);
        let gpu = run(name, frames, Some(ctx.clone()));
        let (c, g) = (&cpu.totals, &gpu.totals);
        eprintln!(
            "{name}: emitted {} / {}, collided {} / {}, removed {} / {}, live {} / {}, substeps {} / {}, live centre Δ {:e}",
            c.emitted,
            g.emitted,
            c.collided,
            g.collided,
            c.removed,
            g.removed,
            cpu.live,
            gpu.live,
            c.substeps,
            g.substeps,
            (cpu.live_centre - gpu.live_centre).length()
        );
        assert_eq!(c.emitted, g.emitted, "{name}: the same emitter");
        assert!(c.collided > 50, "{name}: something lands ({})", c.collided);
        let near = |a: u64, b: u64, rel: f64| (a as f64 - b as f64).abs() <= rel * a.max(b) as f64 + 2.0;
        assert!(near(c.collided, g.collided, 0.03), "{name}: collided {} vs {}", c.collided, g.collided);
        assert!(near(cpu.live as u64, gpu.live as u64, 0.03), "{name}: live {} vs {}", cpu.live, gpu.live);
        assert!((cpu.live_centre - gpu.live_centre).length() < 5e-3, "{name}: live centre");
        let (dc, dg) = (depth_map(&cpu.freezes), depth_map(&gpu.freezes));
        let total: f32 = dc.iter().sum();
        let diff: f32 = dc.iter().zip(&dg).map(|(a, b)| (a - b).abs()).sum();
        assert!(diff <= 0.05 * total + 4.0, "{name}: depth maps differ by {diff} of {total}");
        let mesh = block();
        assert!(gpu.freezes.iter().all(|e| !mesh.contains(e.position)), "{name}: a particle froze inside the block");
    }
}

/// A baked effect's inference on the GPU (`BakedPlayback::use_gpu`) draws what the CPU
/// inference draws: networks with every head non-zero, 40 frames of snowfall.
#[test]
fn baked_inference_on_the_gpu_draws_what_the_cpu_draws() {
    use bevy_splat_weather::dynamics::{BakedPlayback, DynamicsConfig, NeuralDynamics};
    use bevy_splat_weather::rng::SplitMix64;
    let Some(ctx) = context() else { return };
    let preset = small("snowfall", 40);
    let (header, records) = common::weather::simulate(&preset, 40, 3);
    let mut dynamics = NeuralDynamics::new(DynamicsConfig::default(), 5);
    let mut rng = SplitMix64::new(8);
    let mut randomise = |t: &mut [f32], a: f32| t.iter_mut().for_each(|w| *w = rng.range_f32(-a, a));
    for mlp in [&mut dynamics.active.mlp, &mut dynamics.collided.mlp] {
        randomise(&mut mlp.appearance_head.weight, 0.01);
        randomise(&mut mlp.appearance_head.bias, 0.01);
        if let Some(m) = mlp.motion_head.as_mut() {
            randomise(&mut m.weight, 0.01);
            randomise(&mut m.bias, 0.01);
        }
    }
    let bounds = Some(block().bounds());
    let mut composer = common::weather::composer(&preset, &header.frame, bounds, header.seed);
    let mut cpu = BakedPlayback::new(dynamics.clone(), &composer, header.frame);
    let mut gpu = BakedPlayback::new(dynamics, &composer, header.frame);
    gpu.use_gpu(ctx).expect("upload the networks");
    let mut worst = (0.0f32, 0.0f32);
    for r in &records {
        composer.push(r);
        cpu.advance(&composer);
        gpu.advance(&composer);
        let (a, b) = (cpu.weather_gaussians(&composer), gpu.weather_gaussians(&composer));
        assert_eq!(a.len(), b.len());
        for i in 0..a.len() {
            worst.0 = worst.0.max((a.positions[i] - b.positions[i]).abs().max_element());
            worst.1 = worst.1.max((a.opacity_logits[i] - b.opacity_logits[i]).abs());
        }
    }
    assert!(gpu.gpu_error().is_none(), "{:?}", gpu.gpu_error());
    eprintln!("40 frames: worst |Δx| {:e}, |Δ opacity logit| {:e}", worst.0, worst.1);
    assert!(worst.0 < 1e-5 && worst.1 < 1e-4, "{worst:?}");
    assert!(!cpu.is_physics(), "the networks changed the weather");
}
