//! The moving weather drawn on the GPU (`shaders/weather_look.wgsl`): each resident
//! particle's Gaussian (and its clones) written by a kernel into storage buffers in the
//! projection kernel's layout ([`GpuGaussian`] and SH degree 0), with the per-particle size,
//! opacity and spin variation, streaks, warm-up and edge fade of [`Look`]. The CPU twin is
//! [`FrameParticles::splat`](crate::effects::look::FrameParticles::splat) for the active and
//! clone sources, then the plugin's packing; a particle the CPU would not draw (zero fade or
//! opacity) gets the `drawable` flag 0 in its slot, which the projection skips.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use glam::Vec3;
use wgpu::util::DeviceExt;

use super::gpu::ResidentGpu;
use crate::effects::gpu_emit::SPLITMIX_SHADER;
use crate::effects::gpu_frame::{SCENE_FRAME_SHADER, SceneFrameUniform};
use crate::effects::look::{Look, warmup_ramp};
use crate::sim::gpu::pipeline::{ComputeKernel, Slot, grid_stride_groups, storage_buffer};
use crate::sim::gpu::{GpuContext, GpuError};
use crate::splat::packed::GpuGaussian;

pub(super) const LOOK: &str = include_str!("../../../shaders/weather_look.wgsl");
/// The packing of one Gaussian, shared with the collided look (`shaders/splat_pack.wgsl`).
pub(super) const PACK: &str = include_str!("../../../shaders/splat_pack.wgsl");
/// A moving particle's tumbling (`shaders/weather_traits.wgsl`, prefixed with
/// `splitmix.wgsl`), shared with the baked recurrence.
pub const TRAITS_SHADER: &str = include_str!("../../../shaders/weather_traits.wgsl");
/// A Gaussian refined by a recurrence state (`shaders/weather_refine.wgsl`, prefixed with
/// [`PACK`]).
pub(super) const REFINE: &str = include_str!("../../../shaders/weather_refine.wgsl");
/// `splat_pack.wgsl` then `weather_refine.wgsl`: the refinement's functions for other
/// kernels (the baked recurrence).
pub const REFINE_SHADER: &str = concat!(
    include_str!("../../../shaders/splat_pack.wgsl"),
    "\n",
    include_str!("../../../shaders/weather_refine.wgsl")
);
const WORKGROUP: usize = 64;

/// `LookParams` of the WGSL.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct LookUniform {
    frame: SceneFrameUniform,
    region_min: [f32; 4],
    region_max: [f32; 4],
    color: [f32; 4],
    scale: [f32; 4],
    clone_scale: [f32; 4],
    key: [u32; 2],
    count: u32,
    clones: u32,
    time: f32,
    frame_dt: f32,
    ramp: f32,
    spin: f32,
    opacity_variation: f32,
    streak: f32,
    offset_min: f32,
    offset_max: f32,
    footprint_resolution: u32,
    refine: u32,
    pad: [u32; 2],
    shared_a: [f32; 4],
    shared_c: [f32; 4],
}

/// How the look kernel refines the moving weather by the baked recurrence's states
/// (`shaders/weather_refine.wgsl`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum LookRefinement {
    /// The physics' look.
    #[default]
    None,
    /// Each particle by its own state.
    PerParticle,
    /// By each particle's offset and spin, with one shared appearance delta (Δσ̃, Δs̃, Δc: the
    /// *fixed appearance* ablation).
    Shared([f32; 7]),
}

impl LookRefinement {
    /// The kernels' `refine` mode (0 none, 1 per particle, 2 shared) and the shared deltas as
    /// (Δσ̃, Δs̃), (Δc, 0): how `weather_look.wgsl` and `weather_collided.wgsl` take it.
    pub(super) fn uniform_words(self) -> (u32, [f32; 4], [f32; 4]) {
        match self {
            LookRefinement::None => (0, [0.0; 4], [0.0; 4]),
            LookRefinement::PerParticle => (1, [0.0; 4], [0.0; 4]),
            LookRefinement::Shared(d) => (2, [d[0], d[1], d[2], d[3]], [d[4], d[5], d[6], 0.0]),
        }
    }
}

/// The weather's Gaussians on the GPU: `len` slots of the two buffers (particles first, then
/// their clones), in the layout the splat projection binds.
pub struct GpuWeatherSplats<'a> {
    /// One [`GpuGaussian`] per slot.
    pub gaussians: &'a wgpu::Buffer,
    /// Three SH-DC floats per slot.
    pub sh: &'a wgpu::Buffer,
    /// Slots written.
    pub len: usize,
}

/// The look kernel and the buffers it writes.
pub(super) struct GpuLook {
    ctx: Arc<GpuContext>,
    kernel: ComputeKernel,
    uniform: wgpu::Buffer,
    gaussians: wgpu::Buffer,
    sh: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    /// Slots the buffers hold.
    slots: usize,
    clones: u32,
    len: usize,
    /// Whether the bound refinement buffer holds states (not the placeholder).
    refined: bool,
}

impl GpuLook {
    /// Buffers for the particles `resident` can hold, with `look`'s clones each.
    pub fn new(resident: &ResidentGpu, look: &Look) -> Result<Self, GpuError> {
        let ctx = resident.context().clone();
        let clones = look.preset.appearance.clones.as_ref().map_or(0, |c| c.count_per_particle);
        let slots = resident.capacity().saturating_mul(1 + clones as usize).max(1);
        let bytes = slots as u64 * std::mem::size_of::<GpuGaussian>() as u64;
        let limit = ctx.device.limits().max_storage_buffer_binding_size;
        if bytes > limit {
            return Err(GpuError::TooLarge { what: "weather Gaussians", bytes, limit });
        }
        let gaussians = storage_buffer(&ctx.device, "weather gaussians", bytes);
        let sh = storage_buffer(&ctx.device, "weather sh", slots as u64 * 12);
        let uniform = ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("weather look"),
            contents: bytemuck::bytes_of(&LookUniform::zeroed()),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        let source = format!("{SPLITMIX_SHADER}\n{SCENE_FRAME_SHADER}\n{TRAITS_SHADER}\n{PACK}\n{REFINE}\n{LOOK}");
        use Slot::{Read, Uniform, Write};
        let slots_kinds = [Uniform, Read, Read, Read, Read, Write, Write, Read];
        let kernel = ComputeKernel::new(&ctx, "weather_look", &source, "look", &slots_kinds)?;
        let b = resident.look_inputs();
        let bind_group = kernel.bind(&ctx, &[&uniform, b.x, b.v, b.ids, b.footprint, &gaussians, &sh, b.refine]);
        let refined = resident.particles().is_some();
        Ok(Self { ctx, kernel, uniform, gaussians, sh, bind_group, slots, clones, len: 0, refined })
    }

    /// Whether these buffers were made for `resident`'s current buffers and `look`.
    pub fn fits(&self, resident: &ResidentGpu, look: &Look) -> bool {
        let clones = look.preset.appearance.clones.as_ref().map_or(0, |c| c.count_per_particle);
        clones == self.clones
            && resident.capacity() * (1 + clones as usize) <= self.slots
            && self.refined == resident.particles().is_some()
    }

    /// Writes frame `t`'s Gaussians of `resident`'s `count` particles, refined as `refine`
    /// says (when `resident` holds recurrence states).
    pub fn draw(&mut self, resident: &ResidentGpu, look: &Look, t: u32, refine: LookRefinement) {
        let count = resident.len();
        let a = &look.preset.appearance;
        let f = &look.frame;
        let region = look.volume.region;
        let (clone_scale, clone_opacity, offset_min, offset_max) = match &a.clones {
            Some(c) => (c.scale, c.opacity, c.offset_min, c.offset_max),
            None => (Vec3::ZERO, 0.0, 0.0, 0.0),
        };
        let uniform = LookUniform {
            frame: SceneFrameUniform::of(f),
            region_min: region.min.extend(a.edge_fade).to_array(),
            region_max: region.max.extend(f.ground_height()).to_array(),
            color: a.active.color.extend(a.active.opacity).to_array(),
            scale: a.active.scale.extend(a.active.size_variation).to_array(),
            clone_scale: clone_scale.extend(clone_opacity).to_array(),
            key: [look.key as u32, (look.key >> 32) as u32],
            count: count as u32,
            clones: self.clones,
            time: t as f32 * look.preset.frame_dt,
            frame_dt: look.preset.frame_dt,
            ramp: warmup_ramp(a.active.warmup_frames, t),
            spin: a.active.spin,
            opacity_variation: a.active.opacity_variation,
            streak: a.active.streak,
            offset_min,
            offset_max,
            footprint_resolution: look.volume.footprint.as_ref().map_or(0, |fp| fp.resolution()),
            refine: 0,
            pad: [0; 2],
            shared_a: [0.0; 4],
            shared_c: [0.0; 4],
        };
        let refine = if self.refined { refine } else { LookRefinement::None };
        let (mode, shared_a, shared_c) = refine.uniform_words();
        let uniform = LookUniform { refine: mode, shared_a, shared_c, ..uniform };
        self.ctx.queue.write_buffer(&self.uniform, 0, bytemuck::bytes_of(&uniform));
        let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
        let groups = grid_stride_groups(count, WORKGROUP);
        self.kernel.dispatch(&mut encoder, &self.bind_group, groups);
        self.ctx.queue.submit([encoder.finish()]);
        self.len = count * (1 + self.clones as usize);
    }

    /// The buffers and how many slots the last [`draw`](Self::draw) wrote.
    pub fn splats(&self) -> GpuWeatherSplats<'_> {
        GpuWeatherSplats { gaussians: &self.gaussians, sh: &self.sh, len: self.len }
    }
}
