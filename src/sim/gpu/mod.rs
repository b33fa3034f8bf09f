//! The MLS-MPM solver on the GPU (feature `gpu`, `wgpu` 29 — the same as Bevy 0.19's): the
//! particle state in storage buffers, the substep as three WGSL kernels, each the twin of a
//! CPU pass that is its reference in the tests (`sim::gpu::tests`):
//!
//! | kernel | WGSL | CPU twin |
//! |---|---|---|
//! | P2G scatter | `shaders/mpm_p2g.wgsl` | `MpmSolver::p2g_scatter` + gather |
//! | binning by block (for the gather) | `shaders/mpm_bin.wgsl` | `sim::blocks::BlockBins::bin` |
//! | P2G gather | `shaders/mpm_p2g_gather.wgsl` | `MpmSolver::p2g_scatter` + gather |
//! | grid update | `shaders/mpm_grid.wgsl` | `sim::grid::update_node` |
//! | G2P + constitutive | `shaders/mpm_g2p.wgsl` | `MpmSolver::g2p`, `sim::constitutive`, `svd` |
//! | signal speed (CFL) | `shaders/mpm_g2p.wgsl` `max_speed` | `MpmSolver::cfl_dt` |
//! | a frame's substeps ([`plan`]) | `shaders/mpm_plan.wgsl` | `sim::solver::substeps_for` |
//! | collision-mesh distance (φ, ∇φ) | `shaders/distance_grid.wgsl` | `mesh::DistanceGrid::sample` |
//!
//! A [`GpuSolver`] starts from a CPU [`MpmSolver`] (its particles, materials, static scene
//! mass and settings), so one setup feeds both and the GPU run is compared with the CPU run.
//! Particle state, structure of arrays: `x` (xyz, w = Jp), `v`, `C`, `F`, `τ` (3×3, 48-byte
//! stride), and a flag word (material index, active, left). Eight storage buffers per kernel
//! at most, wgpu's default limit.
//!
//! **P2G: fixed-point atomics, chosen over a sorted gather by measurement.** WGSL has no
//! `f32` atomics, so each P2G term is rounded to a multiple of a unit and summed as an `i32`
//! ([`fixed`]). Both methods are built ([`P2gMethod`]) and give the same integer sums (up to
//! ±1 unit where the two shaders' compiled f32 arithmetic rounds a term differently):
//! - **scatter** (default): each particle adds its 27 terms with `atomicAdd`;
//! - **gather** (dimforge's slosh, Gao et al. 2018): the particles are counting-sorted by
//!   4³-node block every substep, and each node sums, without atomics, the terms of the
//!   particles binned in the eight blocks that can reach it.
//!
//! On lavapipe (`cargo bench --bench gpu_mpm`, BENCHMARKS.md) the gather's P2G is 68–81×
//! slower than the scatter's (1,444 ms vs 21 ms at 20k particles, 6,125 vs 75 at 100k):
//! every particle is evaluated by the 64 nodes of each of eight blocks (512 evaluations for
//! its 27 terms), while the scatter's atomics are cheap at weather densities (~1 particle
//! per cell: little contention). The gather's advantage on real GPUs is dense piles, where
//! many particles hit one node; no GPU was lent to measure it there, so the scatter stays
//! the default and the benchmark compares both wherever it runs.
//!
//! Substeps: [`GpuSolver::step_frame`] takes the CPU's rule (`max(⌈frame_dt / dt_cfl⌉, the
//! reference count)`) with the largest signal speed reduced on the GPU (one 4-byte read per
//! frame); [`GpuSolver::record_planned_frame`] ([`plan`]) has the GPU pick the same count
//! itself from a table of the rule, so a frame is recorded without any read.

pub mod compact;
pub mod distance_grid;
pub mod fixed;
pub mod pipeline;
pub mod plan;
mod read;
mod setup;
mod solver;
#[cfg(test)]
pub(crate) mod tests;

pub use distance_grid::GpuDistanceGrid;
pub use read::PendingRead;
pub(crate) use solver::mat_from_gpu;
pub use solver::{
    FLAG_ACTIVE, FLAG_LEFT, GpuParticles, GpuSolver, MATERIAL_MASK, P2gMethod, STATUS_MAX_SPEED, SolverBuffers,
    StateBuffers,
};

use super::MpmSolver;

/// Errors of the GPU solver.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No adapter (GPU or software Vulkan) could be opened.
    #[error("no GPU adapter: {0}")]
    NoAdapter(String),
    /// The adapter refused the device.
    #[error("GPU device: {0}")]
    Device(String),
    /// More materials than the kernels' table holds.
    #[error("{0} materials: the GPU solver holds at most {max}", max = solver::MAX_MATERIALS)]
    TooManyMaterials(usize),
    /// A buffer would exceed the device's binding limit.
    #[error("{what}: {bytes} bytes exceed the device's storage-binding limit of {limit} bytes")]
    TooLarge {
        /// Which buffer.
        what: &'static str,
        /// Its size.
        bytes: u64,
        /// The device limit.
        limit: u64,
    },
    /// A P2G sum did not fit its fixed-point range; the substep's grid is unusable.
    #[error("P2G fixed-point overflow (a node held more than {capacity} particle masses or momentum units)")]
    Overflow {
        /// The range that overflowed, in particle masses.
        capacity: f64,
    },
    /// Reading a buffer back failed.
    #[error("GPU read-back: {0}")]
    ReadBack(String),
    /// The frame length or substep count is unusable.
    #[error("GPU solver: {0}")]
    Step(String),
}

/// A headless `wgpu` device and queue.
pub struct GpuContext {
    /// The device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    /// The adapter's name and backend, for logs.
    pub adapter: String,
    /// Whether the adapter is a software rasteriser on the CPU (e.g. lavapipe): correct, but
    /// slower than the CPU solver, so automatic backend choices skip it.
    pub software: bool,
    /// Read-backs so far ([`Self::reads`]).
    reads: std::sync::atomic::AtomicU64,
    /// Read-backs that found the device still busy and blocked the host ([`Self::blocked`]).
    blocked: std::sync::atomic::AtomicU64,
    /// Staging buffers of finished read-backs, for the next ones (`read`'s module notes).
    staging: read::StagingPool,
}

impl GpuContext {
    /// Opens the best adapter there is (a GPU, or software Vulkan such as lavapipe) with the
    /// default limits.
    pub fn headless() -> Result<Self, GpuError> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let options = wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        };
        let adapter = futures_lite::future::block_on(instance.request_adapter(&options))
            .map_err(|e| GpuError::NoAdapter(e.to_string()))?;
        let info = adapter.get_info();
        let descriptor = wgpu::DeviceDescriptor {
            label: Some("bevy_splat_weather MPM"),
            required_limits: wgpu::Limits::default(),
            ..Default::default()
        };
        let (device, queue) = futures_lite::future::block_on(adapter.request_device(&descriptor))
            .map_err(|e| GpuError::Device(e.to_string()))?;
        Ok(Self::from_device(device, queue, &info))
    }

    /// A context on a device that is already open — Bevy's render device, so the solver's
    /// buffers live beside the renderer's — described by its adapter's `info`.
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue, info: &wgpu::AdapterInfo) -> Self {
        let software = info.device_type == wgpu::DeviceType::Cpu;
        let adapter = format!("{} ({:?})", info.name, info.backend);
        Self {
            device,
            queue,
            adapter,
            software,
            reads: Default::default(),
            blocked: Default::default(),
            staging: Default::default(),
        }
    }
}

impl GpuSolver {
    /// A GPU solver holding a copy of `cpu`'s state (particles, materials, static mass,
    /// settings) on `context`'s device.
    pub fn from_cpu(context: std::sync::Arc<GpuContext>, cpu: &MpmSolver) -> Result<Self, GpuError> {
        setup::upload(context, cpu, cpu.len())
    }

    /// A GPU solver holding a copy of `cpu`'s state with room for `capacity` particles.
    pub fn with_capacity(
        context: std::sync::Arc<GpuContext>,
        cpu: &MpmSolver,
        capacity: usize,
    ) -> Result<Self, GpuError> {
        setup::upload(context, cpu, capacity)
    }
}
