//! What the GPU benches share: their device, and their numbers from the environment.

use std::sync::Arc;

use bevy_splat_weather::sim::gpu::GpuContext;

/// The best adapter wgpu finds (lavapipe on a machine without a GPU), or `None` after
/// printing why `bench` skips.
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
