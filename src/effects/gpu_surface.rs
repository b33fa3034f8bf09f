//! The surface grids on the GPU (feature `gpu`): the wetness and snow-cover grids of
//! [`super::surface`] deposited by a kernel straight from a frame's freeze events and
//! decayed at its end (`shaders/weather_surface.wgsl`; CPU twin [`SurfaceGrid::deposit`] and
//! [`SurfaceGrid::end_frame`]), so the values the splat projection shades the scene with are
//! written where it reads them. The values of both grids share one buffer in the layout of
//! the projection's shading binding: the wetness grid's `r³` values, then the cover grid's.
//!
//! Sums are fixed point (f32 has no atomic add and the events come in no fixed order): each
//! term is rounded to [`unit`] = deposit · 2⁻[`FRACTION_BITS`], so a cell's sum holds 2047
//! whole deposits per frame (2048 reach 2³¹⁻²⁰ · 2²⁰ = 2³¹) before the add overflows — which the kernel
//! reports in the solver's status word, never wraps.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

use super::surface::{Decay, SurfaceGrid, TRACE};
use super::volume::WeatherVolume;
use crate::sim::gpu::pipeline::{ComputeKernel, Slot, grid_stride_groups, storage_buffer};
use crate::sim::gpu::{GpuContext, GpuError};

const COMMON: &str = include_str!("../../shaders/mpm_common.wgsl");
const EVENT: &str = include_str!("../../shaders/weather_event.wgsl");
const PACK: &str = include_str!("../../shaders/splat_pack.wgsl");
const SURFACE: &str = include_str!("../../shaders/weather_surface.wgsl");

/// Fraction bits of a deposit in the fixed-point sums: the rounding of one term is at most
/// ½ · 2⁻²⁰ ≈ 4.8e-7 of a whole deposit (below f32's own ε of a cell value ≥ 0.25 deposit),
/// and one cell takes 2047 whole deposits per frame before its i32 sum overflows — at the demo's
/// heaviest rain (≈ 600 landings per frame over the whole scene, spread by the kernel) a
/// margin of thousands.
pub const FRACTION_BITS: i32 = 20;

/// Words of the state buffer per grid (`STATE_WORDS` in the WGSL): landed this frame, idle
/// frames, decays this frame, a pad.
const STATE_WORDS: usize = 4;
/// `Grid::decay` of a grid that decays every interval (`DECAY_ALWAYS` in the WGSL; 0 is no
/// grid).
const DECAY_ALWAYS: u32 = 1;
/// `Grid::decay` of a grid that decays every interval of idle frames (`DECAY_WHEN_IDLE`).
const DECAY_WHEN_IDLE: u32 = 2;
/// Threads per workgroup of the per-event and per-cell kernels (`WORKGROUP`).
const WORKGROUP: usize = 64;

/// The fixed-point unit of a grid that deposits `deposit` per landing (1 when it deposits
/// nothing, so the kernel never divides by zero).
pub fn unit(deposit: f32) -> f32 {
    if deposit > 0.0 && deposit.is_finite() { deposit * (-FRACTION_BITS as f32).exp2() } else { 1.0 }
}

/// The WGSL `Grid`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, Pod, Zeroable)]
struct GridUniform {
    min_deposit: [f32; 4],
    cell_unit: [f32; 4],
    res: u32,
    offset: u32,
    kernel_first: u32,
    kernel_len: u32,
    decay_rate: f32,
    interval: u32,
    decay: u32,
    pad: u32,
}

/// The WGSL `Surfaces`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, Pod, Zeroable)]
struct SurfacesUniform {
    grids: [GridUniform; 2],
    region_min: [f32; 4],
    region_max: [f32; 4],
    frame: u32,
    cells: u32,
    trace: f32,
    pad: u32,
}

/// The wetness and cover grids resident on the GPU (see the module notes).
pub struct GpuSurfaces {
    ctx: Arc<GpuContext>,
    deposit: ComputeKernel,
    tick: ComputeKernel,
    fold: ComputeKernel,
    params: SurfacesUniform,
    uniform: wgpu::Buffer,
    kernels: wgpu::Buffer,
    sums: wgpu::Buffer,
    values: wgpu::Buffer,
    state: wgpu::Buffer,
    /// The grids as built (their boxes and numbers), [wetness, cover].
    grids: [Option<SurfaceGrid>; 2],
}

/// Where a planned frame's end of the surface grids finds its indirect arguments
/// ([`GpuSurfaces::record`]).
#[derive(Clone, Copy)]
pub struct SurfaceArgs<'a> {
    /// The planned frame's arguments (`GpuSolver::frame_args`).
    pub args: &'a wgpu::Buffer,
    /// Offset of the idle count's (one workgroup).
    pub tick: u64,
    /// Offset of the decay's ([`GpuSurfaces::fold_groups`]).
    pub fold: u64,
}

impl GpuSurfaces {
    /// The kernels and buffers for `grids` ([wetness, cover]; either may be absent) holding
    /// their current state, in the weather volume `volume` whose side walls fade landings
    /// over `edge_fade` (box units). `None` when both are absent; [`GpuError::TooLarge`] when
    /// their values exceed the device's storage-binding limit.
    pub fn new(
        ctx: Arc<GpuContext>,
        grids: [Option<&SurfaceGrid>; 2],
        volume: &WeatherVolume,
        edge_fade: f32,
    ) -> Result<Option<Self>, GpuError> {
        if grids.iter().all(Option::is_none) {
            return Ok(None);
        }
        let mut params = SurfacesUniform {
            region_min: volume.region.min.extend(edge_fade).to_array(),
            region_max: volume.region.max.extend(0.0).to_array(),
            trace: TRACE,
            ..Default::default()
        };
        let mut kernels: Vec<[f32; 4]> = Vec::new();
        let mut cells = 0usize;
        for (slot, grid) in params.grids.iter_mut().zip(grids) {
            let Some(g) = grid else { continue };
            let p = g.params();
            let too_many =
                || GpuError::Step(format!("a {}³ surface grid does not fit the GPU's u32 indices", g.resolution));
            *slot = GridUniform {
                min_deposit: g.bounds.min.extend(p.deposit).to_array(),
                cell_unit: g.cell_size().extend(unit(p.deposit)).to_array(),
                res: g.resolution,
                offset: u32::try_from(cells).map_err(|_| too_many())?,
                kernel_first: kernels.len() as u32,
                kernel_len: g.kernel().len() as u32,
                decay_rate: p.decay_rate,
                interval: p.decay_interval_frames,
                decay: match p.decay {
                    Decay::Always => DECAY_ALWAYS,
                    Decay::WhenIdle => DECAY_WHEN_IDLE,
                },
                pad: 0,
            };
            kernels.extend(g.kernel().iter().map(|&(x, y, z, w)| [x as f32, y as f32, z as f32, w]));
            cells = cells.checked_add(g.values.len()).filter(|&n| u32::try_from(n).is_ok()).ok_or_else(too_many)?;
        }
        params.cells = cells as u32;
        let device = &ctx.device;
        let bytes = cells as u64 * 4;
        let limit = device.limits().max_storage_buffer_binding_size;
        if bytes > limit {
            return Err(GpuError::TooLarge { what: "surface grids", bytes, limit });
        }
        let uniform = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("surface grids"),
            contents: bytemuck::bytes_of(&params),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        let kernels = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("surface grid kernels"),
            contents: bytemuck::cast_slice(&kernels),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let sums = storage_buffer(device, "surface grid sums", bytes);
        let values = storage_buffer(device, "surface grid values", bytes);
        let state = storage_buffer(device, "surface grid state", (2 * STATE_WORDS * 4) as u64);
        let source = format!("{COMMON}\n{EVENT}\n{PACK}\n{SURFACE}");
        use Slot::{Read, Uniform, Write};
        let slots = [Uniform, Read, Read, Write, Write, Write, Write];
        let kernel =
            |entry: &str| ComputeKernel::new(&ctx, &format!("weather_surface {entry}"), &source, entry, &slots);
        let (deposit, tick, fold) = (kernel("deposit")?, kernel("tick")?, kernel("fold")?);
        let grids = grids.map(|g| g.cloned());
        let surfaces = Self { ctx, deposit, tick, fold, params, uniform, kernels, sums, values, state, grids };
        surfaces.upload();
        Ok(Some(surfaces))
    }

    /// Writes the grids' values and states ([`SurfaceGrid::state`]) to the GPU, with empty sums.
    fn upload(&self) {
        let queue = &self.ctx.queue;
        let mut values = Vec::with_capacity(self.params.cells as usize);
        let mut state = [0u32; 2 * STATE_WORDS];
        for (k, g) in self.grids.iter().enumerate() {
            let Some(g) = g else { continue };
            let (v, idle, landed) = g.state();
            values.extend_from_slice(v);
            state[k * STATE_WORDS] = u32::from(landed);
            state[k * STATE_WORDS + 1] = idle;
        }
        queue.write_buffer(&self.values, 0, bytemuck::cast_slice(&values));
        queue.write_buffer(&self.sums, 0, &vec![0u8; values.len() * 4]);
        queue.write_buffer(&self.state, 0, bytemuck::cast_slice(&state));
    }

    /// Records frame `frame`'s deposits from the freeze events in `events` (the layout of
    /// `weather_event.wgsl` after a 16-byte header whose first word counts them, at most
    /// `capacity`) and its end — idle counts, decay — into `encoder`. An overflowing sum sets
    /// word `STATUS_OVERFLOW` of `status` (the solver's status buffer). With `planned`, the
    /// frame's end runs from the indirect arguments of a planned frame
    /// (`GpuSolver::record_planned_frame`), so a skipped frame neither counts nor decays.
    pub fn record(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        events: &wgpu::Buffer,
        capacity: usize,
        status: &wgpu::Buffer,
        frame: u32,
        planned: Option<SurfaceArgs<'_>>,
    ) {
        self.params.frame = frame;
        let at = std::mem::offset_of!(SurfacesUniform, frame) as u64;
        self.ctx.queue.write_buffer(&self.uniform, at, bytemuck::bytes_of(&frame));
        let buffers = [&self.uniform, events, &self.kernels, &self.sums, &self.values, &self.state, status];
        let bind = |k: &ComputeKernel| k.bind(&self.ctx, &buffers);
        let groups = |n: usize| grid_stride_groups(n, WORKGROUP);
        self.deposit.dispatch(encoder, &bind(&self.deposit), groups(capacity));
        match planned {
            Some(a) => {
                self.tick.dispatch_indirect(encoder, &bind(&self.tick), a.args, a.tick);
                self.fold.dispatch_indirect(encoder, &bind(&self.fold), a.args, a.fold);
            }
            None => {
                self.tick.dispatch(encoder, &bind(&self.tick), 1);
                self.fold.dispatch(encoder, &bind(&self.fold), self.fold_groups());
            }
        }
    }

    /// Workgroups of the frame's end (the decay over every cell; the idle count is one).
    pub fn fold_groups(&self) -> u32 {
        grid_stride_groups(self.params.cells as usize, WORKGROUP)
    }

    /// The values of both grids (wetness first) in the projection's layout.
    pub fn values(&self) -> &wgpu::Buffer {
        &self.values
    }

    /// The first value of the cover grid in [`values`](Self::values).
    pub fn cover_offset(&self) -> u32 {
        if self.grids[1].is_some() { self.params.grids[1].offset } else { 0 }
    }

    /// The grids as they are now on the GPU ([wetness, cover]), read back in one wait.
    pub fn read(&self) -> Result<[Option<SurfaceGrid>; 2], GpuError> {
        self.read_grids([true, true])
    }

    /// The grids `wanted` ([wetness, cover]) as they are now on the GPU, read back in one wait
    /// (only their values); the others `None`.
    pub fn read_grids(&self, wanted: [bool; 2]) -> Result<[Option<SurfaceGrid>; 2], GpuError> {
        let parts = self.ctx.read_ranges(&self.grid_ranges(wanted))?;
        self.parse_grids(wanted, &parts)
    }

    /// The ranges a read of the grids `wanted` copies (the grids' state, then each one's
    /// values), for a caller that reads them with other ranges ([`Self::parse_grids`]).
    pub fn grid_ranges(&self, wanted: [bool; 2]) -> Vec<(&wgpu::Buffer, u64, u64)> {
        let state_bytes = (2 * STATE_WORDS * 4) as u64;
        let mut ranges = vec![(&self.state, 0, state_bytes)];
        for k in (0..2).filter(|&k| wanted[k]) {
            if let Some(g) = &self.grids[k] {
                ranges.push((&self.values, u64::from(self.params.grids[k].offset) * 4, g.values.len() as u64 * 4));
            }
        }
        ranges
    }

    /// The grids `wanted` from the bytes of the ranges of [`Self::grid_ranges`], in order.
    pub fn parse_grids(&self, wanted: [bool; 2], parts: &[Vec<u8>]) -> Result<[Option<SurfaceGrid>; 2], GpuError> {
        let read: Vec<usize> = (0..2).filter(|&k| wanted[k] && self.grids[k].is_some()).collect();
        if parts.len() != read.len() + 1 {
            return Err(GpuError::ReadBack(format!(
                "{} parts of the surface grids, expected {}",
                parts.len(),
                read.len() + 1
            )));
        }
        let state: Vec<u32> = bytemuck::pod_collect_to_vec(&parts[0]);
        let mut out = [None, None];
        for (&k, bytes) in read.iter().zip(&parts[1..]) {
            let Some(mut g) = self.grids[k].clone() else { continue };
            let values: Vec<f32> = bytemuck::pod_collect_to_vec(bytes);
            let word = |i: usize| state.get(k * STATE_WORDS + i).copied();
            let (Some(landed), Some(idle)) = (word(0), word(1)) else {
                return Err(GpuError::ReadBack("the surface grids' state came back short".into()));
            };
            g.restore_state(values, idle, landed != 0)
                .map_err(|why| GpuError::ReadBack(format!("surface grid: {why}")))?;
            out[k] = Some(g);
        }
        Ok(out)
    }
}

#[cfg(test)]
#[path = "gpu_surface_tests.rs"]
mod tests;
