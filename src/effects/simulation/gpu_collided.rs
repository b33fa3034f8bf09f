//! The collided weather drawn on the GPU (`shaders/weather_collided.wgsl`): every frame's
//! freeze events become Gaussians appended to buffers that hold all the run's collided
//! Gaussians, in the projection kernel's layout ([`GpuGaussian`] and SH degree 0), so a
//! settled snow cover of a million flakes is neither uploaded nor read back per frame. The
//! CPU twin is the collided Gaussian of [`FrameComposer::push`](crate::effects::compose::FrameComposer::push),
//! then the plugin's packing.
//!
//! Slots follow the events buffer's order (threads append events in no fixed order); each
//! slot also keeps its particle's box position on the GPU, so endless mode's recycling
//! ([`GpuCollided::recycle`]) takes the dropped particles' static mass back out where it lies
//! without any position crossing the bus. A drop
//! copies the surviving slots to the front of a second pair of buffers and swaps the pairs
//! (a buffer cannot be copied onto itself where the ranges overlap); recycling drops an
//! eighth of the budget at once (`RECYCLE_SLACK_DIVISOR`), so this copy is rare. The buffers
//! double when a frame's events do not fit, keeping their slots (a GPU-side copy).

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

use super::gpu::ResidentGpu;
use super::gpu_look::{GpuWeatherSplats, LookRefinement, REFINE_SHADER};
use crate::effects::preset::EffectPreset;
use crate::effects::volume::WeatherVolume;
use crate::sim::gpu::pipeline::{ComputeKernel, Slot, grid_stride_groups, storage_buffer};
use crate::sim::gpu::{GpuContext, GpuError};
use crate::splat::packed::GpuGaussian;

pub(super) const COLLIDED: &str = include_str!("../../../shaders/weather_collided.wgsl");
const EVENT: &str = include_str!("../../../shaders/weather_event.wgsl");
const WORKGROUP: usize = 64;
/// Slots of the first buffers (they double from here).
const MIN_SLOTS: usize = 4096;
/// Bytes of one slot's SH (three DC floats).
const SH_BYTES: u64 = 12;
/// Bytes of one slot's box position (a `vec4`).
const AT_BYTES: u64 = 16;
const GAUSSIAN_BYTES: u64 = std::mem::size_of::<GpuGaussian>() as u64;

/// `CollidedParams` of the WGSL.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct CollidedUniform {
    region_min: [f32; 4],
    region_max: [f32; 4],
    scale: [f32; 4],
    color: [f32; 4],
    base: u32,
    count: u32,
    flatten: u32,
    refine: u32,
    shared_a: [f32; 4],
    shared_c: [f32; 4],
}

/// One set of slot buffers: the drawn Gaussians and, for a baked effect, each slot's base and
/// appearance deltas ([`REFINE_BYTES`] each).
struct Slots {
    gaussians: wgpu::Buffer,
    sh: wgpu::Buffer,
    /// (scene position, opacity), rotation.
    bases: wgpu::Buffer,
    /// (Δσ̃, Δs̃), (Δc, 0).
    deltas: wgpu::Buffer,
    /// The particle's box position (xyz).
    at: wgpu::Buffer,
    refined: bool,
}

/// Bytes of one slot's base, and of its deltas (two `vec4`s each).
pub const REFINE_BYTES: u64 = 32;

impl Slots {
    fn new(ctx: &GpuContext, slots: usize, refined: bool) -> Result<Self, GpuError> {
        let bytes = slots as u64 * GAUSSIAN_BYTES;
        let limit = ctx.device.limits().max_storage_buffer_binding_size;
        if bytes > limit {
            return Err(GpuError::TooLarge { what: "collided weather Gaussians", bytes, limit });
        }
        // Without refinement the base and delta bindings get one-slot placeholders.
        let per = if refined { slots as u64 } else { 1 };
        Ok(Self {
            gaussians: storage_buffer(&ctx.device, "collided weather gaussians", bytes),
            sh: storage_buffer(&ctx.device, "collided weather sh", slots as u64 * SH_BYTES),
            bases: storage_buffer(&ctx.device, "collided weather bases", per * REFINE_BYTES),
            deltas: storage_buffer(&ctx.device, "collided weather deltas", per * REFINE_BYTES),
            at: storage_buffer(&ctx.device, "collided weather positions", slots as u64 * AT_BYTES),
            refined,
        })
    }

    /// Slots the buffers hold.
    fn slots(&self) -> usize {
        (self.gaussians.size() / GAUSSIAN_BYTES) as usize
    }

    /// Records a copy of slots `from..from + n` of `self` to slots `0..n` of `to`.
    fn copy_to(&self, encoder: &mut wgpu::CommandEncoder, to: &Slots, from: usize, n: usize) {
        if n == 0 {
            return;
        }
        let (from, n) = (from as u64, n as u64);
        encoder.copy_buffer_to_buffer(&self.gaussians, from * GAUSSIAN_BYTES, &to.gaussians, 0, n * GAUSSIAN_BYTES);
        encoder.copy_buffer_to_buffer(&self.sh, from * SH_BYTES, &to.sh, 0, n * SH_BYTES);
        encoder.copy_buffer_to_buffer(&self.at, from * AT_BYTES, &to.at, 0, n * AT_BYTES);
        if self.refined && to.refined {
            let r = REFINE_BYTES;
            encoder.copy_buffer_to_buffer(&self.bases, from * r, &to.bases, 0, n * r);
            encoder.copy_buffer_to_buffer(&self.deltas, from * r, &to.deltas, 0, n * r);
        }
    }

    fn bind(
        &self,
        kernel: &ComputeKernel,
        ctx: &GpuContext,
        uniform: &wgpu::Buffer,
        events: &wgpu::Buffer,
    ) -> wgpu::BindGroup {
        kernel.bind(ctx, &[uniform, events, &self.gaussians, &self.sh, &self.bases, &self.deltas, &self.at])
    }
}

/// The collided Gaussians of a run on the GPU (see the module notes).
pub(super) struct GpuCollided {
    ctx: Arc<GpuContext>,
    kernel: ComputeKernel,
    /// The redraw of every slot from its base and deltas (baked effects).
    redraw: ComputeKernel,
    uniform: wgpu::Buffer,
    /// Every collided Gaussian so far, oldest first.
    front: Slots,
    /// The other pair (made on the first drop), as large as `front`.
    back: Option<Slots>,
    /// Slots held.
    len: usize,
    params: CollidedUniform,
    /// Slots appended by the last frame (the last ones; a baked recurrence starts them).
    appended: usize,
}

/// The collided slots a baked recurrence on the GPU steps
/// ([`super::WeatherSimulation::gpu_collided_particles`]).
pub struct GpuCollidedParticles<'a> {
    /// The device.
    pub context: &'a Arc<GpuContext>,
    /// (scene position, opacity), rotation per slot.
    pub bases: &'a wgpu::Buffer,
    /// (Δσ̃, Δs̃), (Δc, 0) per slot, which the recurrence steps.
    pub deltas: &'a wgpu::Buffer,
    /// Slots held before the last frame's: those the recurrence steps (the last frame's start
    /// with zero deltas).
    pub stepped: usize,
}

impl GpuCollided {
    /// The kernel and empty buffers for `preset`'s collided look in `volume`.
    /// `refine`: whether slots keep their bases and deltas for a baked recurrence, and how the
    /// redraw applies them.
    pub fn new(
        ctx: Arc<GpuContext>,
        preset: &EffectPreset,
        volume: &WeatherVolume,
        refine: LookRefinement,
    ) -> Result<Self, GpuError> {
        let c = &preset.appearance.collided;
        let anisotropy = if preset.collision.flatten { c.anisotropy } else { 1.0 };
        let params = CollidedUniform {
            region_min: volume.region.min.extend(preset.appearance.edge_fade).to_array(),
            region_max: volume.region.max.extend(0.0).to_array(),
            scale: c.scale.extend(anisotropy).to_array(),
            color: c.color.extend(c.opacity).to_array(),
            base: 0,
            count: 0,
            flatten: u32::from(preset.collision.flatten),
            refine: 0,
            shared_a: [0.0; 4],
            shared_c: [0.0; 4],
        };
        let (refine, shared_a, shared_c) = refine.uniform_words();
        let params = CollidedUniform { refine, shared_a, shared_c, ..params };
        let uniform = ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("collided weather"),
            contents: bytemuck::bytes_of(&params),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        let source = format!("{EVENT}\n{REFINE_SHADER}\n{COLLIDED}");
        use Slot::{Read, Uniform, Write};
        let slots = [Uniform, Read, Write, Write, Write, Read, Write];
        let kernel = ComputeKernel::new(&ctx, "weather_collided", &source, "collided", &slots)?;
        let redraw = ComputeKernel::new(&ctx, "weather_collided_refined", &source, "refined", &slots)?;
        let front = Slots::new(&ctx, MIN_SLOTS, params.refine != 0)?;
        Ok(Self { ctx, kernel, redraw, uniform, front, back: None, len: 0, params, appended: 0 })
    }

    fn refined(&self) -> bool {
        self.params.refine != 0
    }

    /// The slots a baked recurrence steps (with refinement).
    pub fn particles(&self) -> Option<GpuCollidedParticles<'_>> {
        self.refined().then(|| GpuCollidedParticles {
            context: &self.ctx,
            bases: &self.front.bases,
            deltas: &self.front.deltas,
            stepped: self.len() - self.appended.min(self.len()),
        })
    }

    /// Redraws every slot from its base and deltas (with refinement; after the recurrence
    /// stepped them).
    pub fn redraw(&mut self) {
        let n = self.len();
        if !self.refined() || n == 0 {
            return;
        }
        let params = CollidedUniform { base: 0, count: n as u32, ..self.params };
        self.ctx.queue.write_buffer(&self.uniform, 0, bytemuck::bytes_of(&params));
        // The events binding is not read by the redraw; any storage buffer of the layout fits.
        let bind = self.front.bind(&self.redraw, &self.ctx, &self.uniform, &self.front.deltas);
        let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
        self.redraw.dispatch(&mut encoder, &bind, grid_stride_groups(n, WORKGROUP));
        self.ctx.queue.submit([encoder.finish()]);
    }

    /// Collided Gaussians held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// The box position of each slot's particle (a `vec4` per slot, slot order).
    #[cfg(test)]
    pub fn positions(&self) -> &wgpu::Buffer {
        &self.front.at
    }

    /// Appends the Gaussians of the frame's `n` freeze events, still in `resident`'s events
    /// buffer (`n` as its header counts them; nothing of the events is read back).
    pub fn append(&mut self, resident: &ResidentGpu, n: usize) -> Result<(), GpuError> {
        self.appended = n;
        if n == 0 {
            return Ok(());
        }
        let base = self.len();
        let needed = base.checked_add(n).ok_or(GpuError::Step("collided slots overflow".into()))?;
        let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
        if needed > self.front.slots() {
            let grown = Slots::new(&self.ctx, needed.next_power_of_two(), self.refined())?;
            self.front.copy_to(&mut encoder, &grown, 0, base);
            self.front = grown;
            self.back = None;
        }
        self.params.base = u32::try_from(base).map_err(|_| GpuError::Step("collided slots overflow".into()))?;
        self.params.count = n as u32;
        self.ctx.queue.write_buffer(&self.uniform, 0, bytemuck::bytes_of(&self.params));
        if self.refined() {
            // New slots start with zero deltas.
            let r = REFINE_BYTES;
            encoder.clear_buffer(&self.front.deltas, base as u64 * r, Some(n as u64 * r));
        }
        let bind = self.front.bind(&self.kernel, &self.ctx, &self.uniform, resident.events());
        self.kernel.dispatch(&mut encoder, &bind, grid_stride_groups(n, WORKGROUP));
        self.ctx.queue.submit([encoder.finish()]);
        self.len = needed;
        Ok(())
    }

    /// Drops the `n` oldest collided Gaussians and takes their particles' static mass back
    /// out of `resident`'s field, at the box positions the slots keep. Returns the mass
    /// removed, kg.
    pub fn recycle(&mut self, n: usize, resident: &mut ResidentGpu) -> Result<f32, GpuError> {
        let n = n.min(self.len());
        let released = resident.release_points(&self.front.at, n)?;
        self.drop_oldest(n)?;
        Ok(released)
    }

    /// Drops the `n` oldest collided Gaussians (the rest move to the front, in order).
    pub fn drop_oldest(&mut self, n: usize) -> Result<(), GpuError> {
        let n = n.min(self.len());
        if n == 0 {
            return Ok(());
        }
        self.len -= n;
        let back = match self.back.take() {
            Some(b) => b,
            None => Slots::new(&self.ctx, self.front.slots(), self.refined())?,
        };
        let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
        self.front.copy_to(&mut encoder, &back, n, self.len());
        self.ctx.queue.submit([encoder.finish()]);
        self.back = Some(std::mem::replace(&mut self.front, back));
        Ok(())
    }

    /// The buffers and the slots they hold.
    pub fn splats(&self) -> GpuWeatherSplats<'_> {
        GpuWeatherSplats { gaussians: &self.front.gaussians, sh: &self.front.sh, len: self.len() }
    }
}

impl super::WeatherSimulation {
    /// From the next frame on, each GPU frame also writes its collided Gaussians into buffers
    /// on the GPU that keep every collided Gaussian of the run ([`Self::collided_on_gpu`];
    /// the module notes): an app that draws them from there needs no CPU copy of the settled
    /// weather. Only for effects that draw their collided particles
    /// ([`Self::accumulates_mass`]); returns whether it took effect.
    pub fn draw_collided_on_gpu(&mut self) -> bool {
        self.draws_collided = self.gpu.is_some() && self.accumulates_mass();
        self.draws_collided
    }

    /// The collided Gaussians on the GPU (after [`Self::draw_collided_on_gpu`]), oldest
    /// first; `None` before the first frame that wrote them.
    pub fn collided_on_gpu(&self) -> Option<GpuWeatherSplats<'_>> {
        self.gpu_collided.as_ref().map(GpuCollided::splats)
    }

    /// From the next frame on (before any collided Gaussian is written on the GPU), the
    /// collided slots also keep their bases and appearance deltas for a baked recurrence
    /// ([`Self::gpu_collided_particles`], stepped e.g. by `dynamics::GpuRecurrence`), and
    /// [`Self::redraw_collided_on_gpu`] redraws them refined as `refinement` says. Returns
    /// whether it took effect: after [`Self::draw_collided_on_gpu`], before the first slot.
    pub fn refine_collided_on_gpu(&mut self, refinement: LookRefinement) -> bool {
        if !self.draws_collided || self.collided_on_gpu_len() > 0 {
            return false;
        }
        self.collided_refinement = refinement;
        self.gpu_collided = None;
        true
    }

    /// The collided slots with their bases and deltas (after [`Self::refine_collided_on_gpu`]
    /// and a first frame).
    pub fn gpu_collided_particles(&self) -> Option<GpuCollidedParticles<'_>> {
        self.gpu_collided.as_ref().and_then(GpuCollided::particles)
    }

    /// Redraws every collided slot from its base and the deltas the recurrence stepped.
    pub fn redraw_collided_on_gpu(&mut self) {
        if let Some(c) = self.gpu_collided.as_mut() {
            c.redraw();
        }
    }

    /// Collided Gaussians held on the GPU.
    pub fn collided_on_gpu_len(&self) -> usize {
        self.gpu_collided.as_ref().map_or(0, GpuCollided::len)
    }

    /// Drops the `n` oldest collided Gaussians on the GPU and takes their particles' static
    /// mass back out of the grid, at the box positions where the deposit kernel added it
    /// (the GPU twin of [`Self::release_collided`]). Returns the mass removed, kg.
    pub fn recycle_collided_on_gpu(&mut self, n: usize) -> Result<f32, super::SimulationError> {
        let (Some(collided), Some(gpu)) = (self.gpu_collided.as_mut(), self.gpu.as_mut()) else { return Ok(0.0) };
        Ok(collided.recycle(n, gpu)?)
    }

    /// The collided look of a GPU frame's `landed` freeze events (when on), still in `gpu`'s
    /// events buffer.
    pub(super) fn append_collided_on_gpu(
        &mut self,
        gpu: &ResidentGpu,
        landed: usize,
    ) -> Result<(), super::SimulationError> {
        if !self.draws_collided {
            return Ok(());
        }
        let collided = match &mut self.gpu_collided {
            Some(c) => c,
            None => self.gpu_collided.insert(GpuCollided::new(
                gpu.context().clone(),
                &self.preset,
                &self.volume,
                self.collided_refinement,
            )?),
        };
        Ok(collided.append(gpu, landed)?)
    }
}
