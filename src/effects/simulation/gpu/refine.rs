//! A baked recurrence's per-particle state beside the resident particles (feature `gpu`):
//! [`REFINE_WORDS`] of refinement — which the look kernel draws (`shaders/weather_refine.wgsl`)
//! — and [`MOTION_WORDS`] of the recurrence's own motion per particle, moved with the
//! particles by the stream compaction, cleared ("unseen") for each emitted particle, copied
//! when the buffers grow. The recurrence kernels that step it live above this layer
//! (`dynamics::GpuRecurrence`, CPU twin `BakedPlayback::advance`).

use std::sync::Arc;

use super::ResidentGpu;
use crate::effects::simulation::{LookRefinement, SimulationError, WeatherSimulation};
use crate::sim::gpu::compact::GpuCompaction;
use crate::sim::gpu::pipeline::storage_buffer;
use crate::sim::gpu::{GpuContext, GpuError, GpuSolver};

/// 4-byte words of one particle's refinement state (`weather_refine.wgsl`): (d, seen), q',
/// (Δσ̃, Δs̃), (Δc, 0).
pub const REFINE_WORDS: u32 = 16;
/// 4-byte words of one particle's recurrence motion (`dynamics_step.wgsl`): the box position
/// it was last seen at, and its velocity (box units per frame).
pub const MOTION_WORDS: u32 = 8;

/// A baked recurrence's per-particle state, moved with the particles by the compaction.
pub(super) struct Refine {
    pub(super) state: wgpu::Buffer,
    pub(super) motion: wgpu::Buffer,
}

impl Refine {
    pub(super) fn new(device: &wgpu::Device, capacity: usize) -> Self {
        // wgpu zero-fills new buffers: every particle starts unseen.
        Self {
            state: storage_buffer(device, "refinement states", capacity as u64 * u64::from(REFINE_WORDS) * 4),
            motion: storage_buffer(device, "recurrence motion", capacity as u64 * u64::from(MOTION_WORDS) * 4),
        }
    }

    /// Records a copy of the first `n` particles' states into `to`.
    pub(super) fn copy_to(&self, encoder: &mut wgpu::CommandEncoder, to: &Refine, n: usize) {
        if n > 0 {
            encoder.copy_buffer_to_buffer(&self.state, 0, &to.state, 0, n as u64 * u64::from(REFINE_WORDS) * 4);
            encoder.copy_buffer_to_buffer(&self.motion, 0, &to.motion, 0, n as u64 * u64::from(MOTION_WORDS) * 4);
        }
    }
}

/// The resident particles a baked recurrence on the GPU reads and refines
/// ([`WeatherSimulation::gpu_particles`]).
pub struct GpuParticles<'a> {
    /// The device.
    pub context: &'a Arc<GpuContext>,
    /// Box positions (`vec4`, w unused) after the last frame.
    pub x: &'a wgpu::Buffer,
    /// Emission-order ids.
    pub ids: &'a wgpu::Buffer,
    /// [`REFINE_WORDS`] per particle, which the look kernel applies.
    pub refine: &'a wgpu::Buffer,
    /// [`MOTION_WORDS`] per particle, the recurrence's own.
    pub motion: &'a wgpu::Buffer,
    /// Particles held.
    pub count: usize,
}

impl ResidentGpu {
    /// From now on the particles carry a baked recurrence's state ([`REFINE_WORDS`] and
    /// [`MOTION_WORDS`] per particle, zero — unseen — for every particle held or emitted),
    /// moved with them by the compaction and kept when the buffers grow.
    pub fn refine(&mut self) -> Result<(), GpuError> {
        if self.refine.is_some() {
            return Ok(());
        }
        let ctx = self.solver.context().clone();
        let refine = Refine::new(&ctx.device, self.solver.capacity());
        self.compaction = compaction(&ctx, &self.solver, &self.ids, Some(&refine), self.solver.capacity())?;
        self.refine = Some(refine);
        self.kept.refined = true;
        Ok(())
    }

    /// The particles and their recurrence states (after [`Self::refine`]).
    pub fn particles(&self) -> Option<GpuParticles<'_>> {
        let r = self.refine.as_ref()?;
        Some(GpuParticles {
            context: self.solver.context(),
            x: self.solver.buffers().state.x,
            ids: &self.ids,
            refine: &r.state,
            motion: &r.motion,
            count: self.count,
        })
    }
}

/// The compaction of the solver's per-particle arrays, the ids and (when held) the
/// recurrence states.
pub(super) fn compaction(
    ctx: &Arc<GpuContext>,
    solver: &GpuSolver,
    ids: &wgpu::Buffer,
    refine: Option<&Refine>,
    capacity: usize,
) -> Result<GpuCompaction, GpuError> {
    let b = solver.buffers();
    let st = b.state;
    let mut arrays = vec![(st.x, 4), (st.v, 4), (st.c, 12), (st.f, 12), (st.tau, 12), (st.flags, 1), (ids, 1)];
    if let Some(r) = refine {
        arrays.extend([(&r.state, REFINE_WORDS), (&r.motion, MOTION_WORDS)]);
    }
    GpuCompaction::new(ctx.clone(), st.flags, b.status, &arrays, capacity)
}

impl WeatherSimulation {
    /// From now on the particles on the GPU carry a baked recurrence's state, which a
    /// recurrence kernel steps between frames ([`Self::gpu_particles`]; e.g.
    /// `dynamics::GpuRecurrence`), and [`draw_on_gpu`](Self::draw_on_gpu) draws the moving
    /// weather refined by it as `refinement` says. Returns whether it took effect (the frames
    /// run on the GPU).
    pub fn refine_on_gpu(&mut self, refinement: LookRefinement) -> Result<bool, SimulationError> {
        let Some(gpu) = self.gpu.as_mut() else { return Ok(false) };
        gpu.refine()?;
        self.refinement = refinement;
        self.gpu_look = None;
        Ok(true)
    }

    /// The particles on the GPU with their recurrence states (after
    /// [`Self::refine_on_gpu`]), as the last frame left them.
    pub fn gpu_particles(&self) -> Option<GpuParticles<'_>> {
        self.gpu.as_ref().and_then(ResidentGpu::particles)
    }
}
