//! What the GPU benches share: their device, and their numbers from the environment.

use std::sync::Arc;

use bevy_splat_weather::sim::gpu::GpuContext;

/// The best adapter wgpu finds (lavapipe on a machine without a GPU), or `None` after
/// printing why `bench` skips.
#[allow(dead_code, reason = "a bench on Bevy's device opens none of its own")]
pub fn context(bench: &str) -> Option<Arc<GpuContext>> {
    match GpuContext::headless() {
        Ok(c) => Some(Arc::new(c)),
        Err(e) => {
            println!("{bench}: skipped: no GPU adapter: {e}");
            None
        }
    }
}

/// The whole number in the environment variable `key`, or `default`.
#[allow(dead_code, reason = "not every bench that includes this reads numbers")]
pub fn env(key: &str, default: usize) -> usize {
    std::env::var(key).ok().and_then(|s| s.trim().parse().ok()).unwrap_or(default)
}

/// The run both whole-frame benches time: a snowfall of `batch` flakes per frame in a band
/// low in the unit box, on `ctx`, drawn in place as the plugin draws it (nothing per moving
/// particle read back, the collided weather on the GPU), seed 3.
#[allow(dead_code, reason = "not every bench that includes this times whole frames")]
pub fn snowfall_on_gpu(
    ctx: &Arc<GpuContext>,
    batch: usize,
) -> bevy_splat_weather::effects::simulation::WeatherSimulation {
    use bevy_splat_weather::effects::builtin_preset;
    use bevy_splat_weather::effects::preset::EmissionRate;
    use bevy_splat_weather::effects::simulation::{SimulationSetup, WeatherSimulation};
    use bevy_splat_weather::glam::{Quat, Vec3};
    use bevy_splat_weather::scene::frame::SimFrame;
    let mut preset = builtin_preset("snowfall").expect("snowfall");
    preset.emitter.rate = EmissionRate::PerBatch(batch as u32);
    preset.emitter.region.min.y = 0.1;
    preset.emitter.region.max.y = 0.3;
    let frame = SimFrame::from_parts(Quat::IDENTITY, Vec3::ZERO, 1.0, Vec3::ZERO).expect("frame");
    let setup = SimulationSetup { preset: &preset, frame, stationary: &[], mesh: None, footprint: None, seed: 3 };
    let mut sim = WeatherSimulation::new(setup).expect("simulation");
    sim.use_gpu(ctx.clone()).expect("gpu");
    sim.set_reads_moving(false);
    sim.draw_collided_on_gpu();
    sim
}
