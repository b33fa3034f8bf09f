//! The weather frame resident on the GPU (feature `gpu`): the particles stay in the solver's
//! storage buffers from frame to frame, and every per-frame step of the CPU driver
//! ([`super`]'s module notes) has its kernel, each tested against that CPU step:
//!
//! | step | kernel | CPU twin |
//! |---|---|---|
//! | emission (+ ids, re-draws out of the mesh) | `shaders/emit.wgsl` | `BatchPlan::draw_outside` |
//! | the frame's substeps | `shaders/mpm_plan.wgsl` (`sim::gpu::plan`) | `sim::solver::substeps_for` |
//! | substeps | `shaders/mpm_*.wgsl` | `MpmSolver::step_frame` |
//! | freeze rule, snapping, drops | `shaders/weather_freeze.wgsl` | `freeze_and_snap`, `snap` |
//! | accumulation, and releasing it (`deposit`) | `shaders/weather_deposit.wgsl` | `MpmSolver::add_static_mass_at` |
//! | wetness and snow cover | `shaders/weather_surface.wgsl` | `SurfaceGrid::deposit`, `end_frame` |
//! | compaction | `shaders/mpm_compact*.wgsl` | `MpmSolver::remove_inactive` |
//! | the moving weather's Gaussians | `shaders/weather_look.wgsl` (`super::gpu_look`) | `FrameParticles::splat` |
//! | the collided weather's Gaussians | `shaders/weather_collided.wgsl` (`super::gpu_collided`) | `FrameComposer::push` |
//! | a baked recurrence's states (moved with the particles; stepped after each frame, gated by it: `follow`) | `dynamics::GpuRecurrence` | `BakedPlayback::advance` |
//!
//! What crosses the bus per frame: the batch plan (a 192-byte uniform) and one read after the
//! frame's kernels, started with them and collected apart (`frame`'s module notes: the host
//! waits only when the device has not finished the frame by then): the status words, the events' counts and
//! the freeze events (64 bytes per collided particle; the read takes twice as many as the
//! last frame landed, at least [`MIN_EVENTS_READ`], and a frame with more reads the rest in a
//! second wait) — or, for an app that needs no freeze event on the CPU
//! ([`ResidentGpu::set_reads_events`]: the collided weather drawn from the GPU's slots, which
//! keep their particles' box positions for endless mode's recycling, and the scene shaded from
//! the GPU's grids), the status and the counts alone, 48 bytes. The substeps are chosen on
//! the GPU by the CPU's rule (`sim::gpu::plan`) from the survivors' largest signal speed,
//! reduced before the last frame's compaction and left in the status, maxed with the batch's
//! (computed from its plan on the CPU; the first frame on new buffers reduces it over all its
//! particles first), so no frame waits to be recorded — and, when the caller wants a
//! trajectory record, the live particles'
//! positions, velocities and ids (36 bytes each;
//! [`super::WeatherSimulation::set_reads_moving`] turns that off). Every wait is counted
//! ([`GpuContext::reads`]).
//! Nothing is uploaded per particle. The surface grids — rain's wetness, and the snow cover
//! an app asks for ([`super::WeatherSimulation::shade_on_gpu`]) — are deposited from the
//! events and decayed by `shaders/weather_surface.wgsl` (CPU twin `SurfaceGrid`;
//! [`crate::effects::gpu_surface`]) in the frame's encoder, and read back only when a
//! trajectory record snapshots the wetness (every `WETNESS_SNAPSHOT_INTERVAL` frames).
//!
//! Differences from the CPU run, all bounded in the tests (`tests/gpu_weather.rs`):
//! - the collision mesh is its signed-distance grid ([`DISTANCE_CELLS_PER_CELL`] grid
//!   cells per MPM cell), not the exact BVH: snaps are within one distance-grid cell of
//!   the exact closest point;
//! - spawn points inside the mesh are re-drawn where φ < 0 on the grid, not by the exact
//!   inside test: the same re-draws (`BatchPlan::redraw`), except for points within a grid
//!   cell of the surface;
//! - P2G and accumulation round each term to the fixed-point unit (`sim::gpu::fixed`).

use std::collections::VecDeque;
use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use glam::{Mat3, Vec3};
use wgpu::util::DeviceExt;

use super::{MAX_SNAP_DISTANCE_CELLS, RESTING_STATIC_MASS_FRACTION};
use crate::effects::gpu_emit::GpuEmitter;
use crate::effects::gpu_frame::{SCENE_FRAME_SHADER, SceneFrameUniform};
use crate::effects::gpu_surface::GpuSurfaces;
use crate::effects::preset::{EffectPreset, FreezeRule};
use crate::effects::volume::WeatherVolume;
use crate::mesh::{CollisionMesh, DistanceGrid};
use crate::scene::frame::SimFrame;
use crate::sim::gpu::compact::GpuCompaction;
use crate::sim::gpu::distance_grid::SAMPLE_SHADER;
use crate::sim::gpu::pipeline::{ComputeKernel, Slot, grid_stride_groups, storage_buffer};
use crate::sim::gpu::{FLAG_ACTIVE, GpuContext, GpuDistanceGrid, GpuError, GpuSolver, MATERIAL_MASK};
use crate::sim::{MaterialId, MpmSolver, SolverState};

mod deposit;
mod events;
mod follow;
mod frame;
mod refine;

#[cfg(test)]
pub(super) use deposit::COUNT_IN_HEADER;
use deposit::DepositUniform;
use events::EventsSlot;
pub use follow::{FrameFollower, FrameGate};
use frame::InFlight;
pub use refine::{GpuParticles, MOTION_WORDS, REFINE_WORDS};
use refine::{Refine, compaction};

const COMMON: &str = include_str!("../../../shaders/mpm_common.wgsl");
pub(super) const FREEZE: &str = include_str!("../../../shaders/weather_freeze.wgsl");
const EVENT: &str = include_str!("../../../shaders/weather_event.wgsl");
pub(super) const DEPOSIT: &str = include_str!("../../../shaders/weather_deposit.wgsl");
/// Threads per workgroup of the freeze and deposit kernels (`WORKGROUP` of the WGSL).
const WORKGROUP: usize = 64;
/// Bytes of one freeze event (`Event` of the WGSL: position and id, box position and ground
/// flag, normal, surface point; 16 bytes each).
const EVENT_BYTES: u64 = 64;
/// Bytes of the events' header (landed and removed counts, two pad words).
const EVENTS_HEADER: u64 = 16;
/// Distance-grid cells per MPM cell: twice the solver's resolution, so a snap lands within
/// half an MPM cell of the exact closest point (the CPU's), below the 1-cell contact band.
pub const DISTANCE_CELLS_PER_CELL: f32 = 4.0;
/// Room for this many particles at least when the buffers are first made (they double
/// when a batch does not fit).
const MIN_CAPACITY: usize = 4096;
/// Freeze events read with the status at least (4 KiB): a frame reads twice as many as the
/// last one landed, so a steady effect reads its events in the same wait as the status.
const MIN_EVENTS_READ: usize = 64;

/// `Freeze` of `weather_freeze.wgsl`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct FreezeUniform {
    frame: SceneFrameUniform,
    up: [f32; 4],
    count: u32,
    rule: u32,
    has_mesh: u32,
    footprint_resolution: u32,
    threshold: f32,
    max_snap: f32,
    offset: f32,
    resting_mass: f32,
}

/// `GridInfo` of `distance_sample.wgsl` for a run without a mesh (never read).
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct NoGridInfo {
    words: [u32; 8],
}

/// A particle that collided on the GPU this frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct GpuFreeze {
    /// The particle's id.
    pub id: u32,
    /// The event's index in the events buffer (this frame's order of appending).
    pub slot: u32,
    /// Snapped position, scene space.
    pub position: Vec3,
    /// Unit surface normal, scene space.
    pub normal: Vec3,
    /// The snapped position, simulation units.
    pub sim: Vec3,
}

/// The moving particles, read back for a trajectory record (box units).
#[derive(Debug, Default)]
pub(super) struct LiveParticles {
    pub x: Vec<Vec3>,
    pub v: Vec<Vec3>,
    pub ids: Vec<u32>,
}

/// The resident buffers the look kernel (`super::gpu_look`) reads.
pub(super) struct LookInputs<'a> {
    pub x: &'a wgpu::Buffer,
    pub v: &'a wgpu::Buffer,
    pub ids: &'a wgpu::Buffer,
    pub footprint: &'a wgpu::Buffer,
    /// The refinement states ([`REFINE_WORDS`] per particle), or a placeholder without.
    pub refine: &'a wgpu::Buffer,
}

/// What the resident state is built from.
pub(super) struct ResidentSetup<'a> {
    pub preset: &'a EffectPreset,
    pub frame: &'a SimFrame,
    pub volume: &'a WeatherVolume,
    pub mesh: Option<&'a CollisionMesh>,
    pub material: MaterialId,
    pub particle_mass: f32,
    pub accumulate: bool,
}

/// What a rebuild at a larger capacity keeps: the run's fixed inputs, made once.
#[derive(Clone)]
struct Kept {
    /// Scene ↔ box (the emission's mesh test).
    frame: SimFrame,
    distance: Option<Arc<GpuDistanceGrid>>,
    footprint: Arc<wgpu::Buffer>,
    freeze_uniform: FreezeUniform,
    flags_word: u32,
    initial_jp: f32,
    particle_mass: f32,
    accumulate: bool,
    /// Whether the particles carry a baked recurrence's state ([`ResidentGpu::refine`]).
    refined: bool,
    /// Whether a frame reads its freeze events back ([`ResidentGpu::set_reads_events`]).
    reads_events: bool,
}

/// The particles and kernels of a weather run on the GPU (see the module notes).
pub(super) struct ResidentGpu {
    solver: GpuSolver,
    emitter: GpuEmitter,
    ids: wgpu::Buffer,
    prev: wgpu::Buffer,
    /// One freeze-events buffer per frame in flight (`events`'s module notes).
    events: Vec<EventsSlot>,
    /// The slot of the frame collected last ([`ResidentGpu::events`]).
    collected_events: usize,
    freeze_buffer: wgpu::Buffer,
    freeze: ComputeKernel,
    /// The distance grid's info and values the freeze kernel samples (placeholders without).
    distance_info: wgpu::Buffer,
    distance_values: wgpu::Buffer,
    deposit_buffer: wgpu::Buffer,
    deposit: ComputeKernel,
    fold: ComputeKernel,
    compaction: GpuCompaction,
    /// The baked recurrence's states (after [`ResidentGpu::refine`]).
    refine: Option<Refine>,
    /// Bound in their place without.
    no_refine: wgpu::Buffer,
    /// The surface grids deposited from the events ([`ResidentGpu::shade`]).
    surfaces: Option<GpuSurfaces>,
    /// The run's fixed inputs (kept for rebuilding at a larger capacity).
    kept: Kept,
    /// Slots the next frame's batch goes after: the particles held when no frame is in
    /// flight, else the slots the last submitted frame ran over (a bound on its survivors,
    /// the slots past them unflagged).
    count: usize,
    /// Particles moving at the end of the frame collected last.
    live: usize,
    next_id: u64,
    /// Particles that landed in the last frame (sizes the next frame's events read).
    last_landed: usize,
    /// Whether the status holds the signal speed of the particles (from a frame submitted on
    /// these buffers); the first frame reduces it before planning.
    speed_on_device: bool,
    /// The frames submitted and not yet collected, oldest first ([`ResidentGpu::submit`]).
    in_flight: VecDeque<InFlight>,
    /// Substeps the next frame records instead of the rule's (tests).
    recorded_next: Option<u32>,
    /// Frames skipped for want of substeps and replayed.
    replays: u64,
}

impl ResidentGpu {
    /// Uploads `cpu`'s particles (with their previous positions `prev`) and builds the
    /// kernels, with room for at least `capacity` particles.
    pub fn new(
        ctx: Arc<GpuContext>,
        cpu: &MpmSolver,
        prev: &[Vec3],
        setup: &ResidentSetup<'_>,
        capacity: usize,
    ) -> Result<Self, GpuError> {
        let distance = match setup.mesh {
            Some(mesh) => {
                let cells = distance_cells(mesh, setup.frame, setup.preset.grid_resolution);
                let grid = DistanceGrid::build_padded(mesh, cells, distance_padding())
                    .map_err(|e| GpuError::Step(e.to_string()))?;
                Some(Arc::new(GpuDistanceGrid::new(ctx.clone(), &grid)?))
            }
            None => None,
        };
        let params = cpu.materials().get(setup.material.index()).copied();
        let kept = Kept {
            frame: *setup.frame,
            footprint: Arc::new(footprint_buffer(&ctx, setup.volume)),
            freeze_uniform: freeze_uniform(setup, distance.is_some()),
            distance,
            flags_word: (u32::from(setup.material.index() as u16) & MATERIAL_MASK) | FLAG_ACTIVE,
            initial_jp: params.map_or(1.0, |m| m.initial_jp()),
            particle_mass: setup.particle_mass,
            accumulate: setup.accumulate,
            refined: false,
            reads_events: true,
        };
        Self::build(ctx, cpu, prev, capacity, kept)
    }

    fn build(
        ctx: Arc<GpuContext>,
        cpu: &MpmSolver,
        prev: &[Vec3],
        capacity: usize,
        kept: Kept,
    ) -> Result<Self, GpuError> {
        let count = cpu.len();
        if prev.len() != count {
            return Err(GpuError::Step(format!("{} previous positions for {count} particles", prev.len())));
        }
        let capacity = capacity.max(count).max(MIN_CAPACITY);
        let solver = GpuSolver::with_capacity(ctx.clone(), cpu, capacity)?;
        let device = &ctx.device;
        let sized = |label: &str, size: u64| storage_buffer(device, label, size);
        let ids = sized("weather ids", capacity as u64 * 4);
        let prevs = sized("weather previous positions", capacity as u64 * 16);
        let q = &ctx.queue;
        if count > 0 {
            // Trajectory ids are u32 (`trajectory_id` saturates likewise).
            let id_words: Vec<u32> = cpu.ids().iter().map(|&id| u32::try_from(id).unwrap_or(u32::MAX)).collect();
            q.write_buffer(&ids, 0, bytemuck::cast_slice(&id_words));
            let p4: Vec<[f32; 4]> = prev.iter().map(|p| p.extend(0.0).to_array()).collect();
            q.write_buffer(&prevs, 0, bytemuck::cast_slice(&p4));
        }
        let uniform = |label: &str, bytes: &[u8]| {
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytes,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            })
        };
        let freeze_buffer = uniform("weather freeze", bytemuck::bytes_of(&kept.freeze_uniform));
        let deposit_buffer =
            uniform("weather deposit", bytemuck::bytes_of(&DepositUniform::at_events(kept.particle_mass)));
        let placeholder = sized("no distance grid", 16);
        let no_info = uniform("no distance grid info", bytemuck::bytes_of(&NoGridInfo { words: [0; 8] }));
        let (info, values) = match &kept.distance {
            Some(d) => (d.info_uniform().clone(), d.values().clone()),
            None => (no_info, placeholder),
        };
        use Slot::{Read, Uniform, Write};
        let freeze_source = format!("{COMMON}\n{SAMPLE_SHADER}\n{SCENE_FRAME_SHADER}\n{EVENT}\n{FREEZE}");
        let freeze_slots = [Uniform, Uniform, Uniform, Read, Read, Write, Read, Read, Read, Write, Read];
        let freeze = ComputeKernel::new(&ctx, "weather_freeze", &freeze_source, "freeze", &freeze_slots)?;
        let deposit_source = format!("{COMMON}\n{DEPOSIT}");
        let deposit_slots = [Uniform, Uniform, Read, Write, Write, Write];
        let deposit = ComputeKernel::new(&ctx, "weather_deposit", &deposit_source, "deposit", &deposit_slots)?;
        let fold = ComputeKernel::new(&ctx, "weather_fold", &deposit_source, "fold", &deposit_slots)?;
        let refine = kept.refined.then(|| Refine::new(device, capacity));
        let compaction = compaction(&ctx, &solver, &ids, refine.as_ref(), capacity)?;
        let emitter = GpuEmitter::new(ctx.clone())?;
        let mut resident = Self {
            solver,
            emitter,
            ids,
            prev: prevs,
            events: Vec::new(),
            collected_events: 0,
            freeze_buffer,
            freeze,
            distance_info: info,
            distance_values: values,
            deposit_buffer,
            deposit,
            fold,
            compaction,
            refine,
            no_refine: sized("no refinement", 16 * 4),
            surfaces: None,
            kept,
            count,
            live: count,
            next_id: cpu.next_id(),
            last_landed: 0,
            speed_on_device: false,
            in_flight: VecDeque::new(),
            recorded_next: None,
            replays: 0,
        };
        let slot = resident.events_slot();
        resident.events.push(slot);
        Ok(resident)
    }

    /// Particles held (all moving: every frame ends with a compaction) when no frame is in
    /// flight; while frames are, the slots the next frame's batch goes after.
    pub fn len(&self) -> usize {
        self.count
    }

    /// Particles moving at the end of the frame collected last.
    pub fn live(&self) -> usize {
        self.live
    }

    /// Whether `more` particles fit the buffers.
    pub fn has_room_for(&self, more: usize) -> bool {
        self.count.checked_add(more).is_some_and(|n| n <= self.solver.capacity())
    }

    /// Rebuilds the buffers with room for `capacity` particles, keeping the state: read back
    /// into `cpu` (which must be the solver this was built from), then uploaded again.
    pub fn grow(&mut self, cpu: &mut MpmSolver, capacity: usize) -> Result<(), GpuError> {
        self.settled()?;
        let prev = self.read_into(cpu)?;
        let ctx = self.solver.context().clone();
        let old = self.refine.take();
        let surfaces = self.surfaces.take();
        *self = Self::build(ctx.clone(), cpu, &prev, capacity, self.kept.clone())?;
        self.surfaces = surfaces;
        if let (Some(old), Some(new)) = (old, self.refine.as_ref()) {
            let mut encoder = ctx.device.create_command_encoder(&Default::default());
            old.copy_to(&mut encoder, new, self.count);
            ctx.queue.submit([encoder.finish()]);
        }
        Ok(())
    }

    /// Whether each frame reads its freeze events back (the default): an app that needs
    /// none on the CPU — the weather drawn in place, its surface grids on the GPU — turns it
    /// off, and a frame then reads the status and the events' counts alone.
    pub fn set_reads_events(&mut self, reads: bool) {
        self.kept.reads_events = reads;
    }

    /// The live particles' positions, velocities (box units) and ids, read back.
    pub fn live_particles(&self) -> Result<LiveParticles, GpuError> {
        self.settled()?;
        if self.count == 0 {
            return Ok(LiveParticles::default());
        }
        let ctx = self.solver.context();
        let b = self.solver.buffers();
        let bytes = self.count as u64 * 16;
        let x: Vec<[f32; 4]> = ctx.read_buffer(b.state.x, bytes)?;
        let v: Vec<[f32; 4]> = ctx.read_buffer(b.state.v, bytes)?;
        let ids: Vec<u32> = ctx.read_buffer(&self.ids, self.count as u64 * 4)?;
        let v3 = |a: &[f32; 4]| Vec3::new(a[0], a[1], a[2]);
        Ok(LiveParticles { x: x.iter().map(v3).collect(), v: v.iter().map(v3).collect(), ids })
    }

    /// Writes the whole GPU state into `cpu` (particles, ids, static mass) and returns the
    /// particles' previous positions. The GPU keeps no SVD warm start, so `cpu`'s is reset
    /// to the identity (a CPU solver continuing from it converges to the same SVD).
    pub fn read_into(&self, cpu: &mut MpmSolver) -> Result<Vec<Vec3>, GpuError> {
        self.settled()?;
        let n = self.count;
        let ctx = self.solver.context();
        let p = self.solver.particles()?;
        let ids: Vec<u32> = if n > 0 { ctx.read_buffer(&self.ids, n as u64 * 4)? } else { Vec::new() };
        let prev: Vec<[f32; 4]> = if n > 0 { ctx.read_buffer(&self.prev, n as u64 * 16)? } else { Vec::new() };
        let flags: Vec<u32> =
            if n > 0 { ctx.read_buffer(self.solver.buffers().state.flags, n as u64 * 4)? } else { Vec::new() };
        let static_mass = self.solver.static_masses()?;
        let static_total = static_mass.iter().map(|&m| f64::from(m)).sum();
        let state = SolverState {
            x: p.x,
            v: p.v,
            c: p.c,
            f: p.f,
            jp: p.jp,
            tau: p.tau,
            svd_v: vec![Mat3::IDENTITY; n],
            material: flags.iter().map(|&f| (f & MATERIAL_MASK) as u16).collect(),
            active: p.active,
            id: ids.iter().map(|&id| u64::from(id)).collect(),
            next_id: self.next_id,
            static_mass,
            static_total,
            last_dt: cpu.last_dt(),
            last_substeps: self.solver.last_substeps(),
        };
        cpu.restore(state).map_err(|e| GpuError::ReadBack(e.to_string()))?;
        Ok(prev.iter().map(|a| Vec3::new(a[0], a[1], a[2])).collect())
    }

    /// The device context.
    pub fn context(&self) -> &Arc<GpuContext> {
        self.solver.context()
    }

    /// Particles the buffers hold room for.
    pub fn capacity(&self) -> usize {
        self.solver.capacity()
    }

    /// Deposits `surfaces` from every later frame's events (`None`: no grids on the GPU).
    pub fn shade(&mut self, surfaces: Option<GpuSurfaces>) {
        self.surfaces = surfaces;
    }

    /// The surface grids deposited on the GPU, if any.
    pub fn surfaces(&self) -> Option<&GpuSurfaces> {
        self.surfaces.as_ref()
    }

    /// The freeze events of the frame collected last (`weather_event.wgsl`'s layout after a
    /// 16-byte header), which the collided look kernel (`super::gpu_collided`) reads; frames
    /// still in flight write theirs elsewhere.
    pub fn events(&self) -> &wgpu::Buffer {
        &self.events[self.collected_events].buffer
    }

    /// The buffers the look kernel reads.
    pub fn look_inputs(&self) -> LookInputs<'_> {
        let b = self.solver.buffers();
        let refine = self.refine.as_ref().map_or(&self.no_refine, |r| &r.state);
        LookInputs { x: b.state.x, v: b.state.v, ids: &self.ids, footprint: &self.kept.footprint, refine }
    }

    /// The signal speed the last frame left in the status for the next one's plan (`None`
    /// before a frame ran on these buffers), and the same reduced afresh over the particles
    /// held now (tests).
    #[cfg(test)]
    pub fn speeds(&mut self) -> Result<(Option<f32>, f32), GpuError> {
        let left =
            self.speed_on_device.then(|| self.solver.read_status().map(|s| s[crate::sim::gpu::STATUS_MAX_SPEED]));
        let left = left.transpose()?.map(f32::from_bits);
        Ok((left, self.solver.max_speed()?))
    }

    /// The static mass field, read back.
    #[cfg(test)]
    pub fn static_masses(&self) -> Result<Vec<f32>, GpuError> {
        self.solver.static_masses()
    }

    /// The adapter.
    pub fn adapter(&self) -> &str {
        self.solver.adapter()
    }
}

/// Workgroups for `items` threads of the freeze and deposit kernels.
fn groups(items: usize) -> u32 {
    grid_stride_groups(items, WORKGROUP)
}

/// The distance grid's cells along the mesh's longest axis for [`DISTANCE_CELLS_PER_CELL`].
fn distance_cells(mesh: &CollisionMesh, frame: &SimFrame, resolution: u32) -> u32 {
    let longest = frame.length_to_sim(mesh.bounds().size().max_element());
    let cells = (longest * resolution as f32 * DISTANCE_CELLS_PER_CELL).ceil();
    (cells as u32).clamp(8, crate::mesh::distance_grid::MAX_CELLS)
}

/// Distance-grid cells of padding around the mesh: a particle within
/// [`MAX_SNAP_DISTANCE_CELLS`] MPM cells of the mesh must sample inside the grid (outside it,
/// the mesh counts as out of reach), plus two cells for the trilinear stencil.
fn distance_padding() -> u32 {
    (MAX_SNAP_DISTANCE_CELLS * DISTANCE_CELLS_PER_CELL).ceil() as u32 + 2
}

/// The footprint mask as one `u32` per cell (a one-word placeholder without a footprint).
fn footprint_buffer(ctx: &GpuContext, volume: &WeatherVolume) -> wgpu::Buffer {
    let words: Vec<u32> = match &volume.footprint {
        Some(f) => f.mask().iter().map(|&c| u32::from(c)).collect(),
        None => vec![0],
    };
    ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("weather footprint"),
        contents: bytemuck::cast_slice(&words),
        usage: wgpu::BufferUsages::STORAGE,
    })
}

fn freeze_uniform(setup: &ResidentSetup<'_>, has_mesh: bool) -> FreezeUniform {
    let f = setup.frame;
    let rule = match setup.preset.freeze.rule {
        FreezeRule::VerticalDisplacement => 0,
        FreezeRule::Displacement => 1,
        FreezeRule::LeaveBoxOnly => 2,
    };
    FreezeUniform {
        frame: SceneFrameUniform::of(f),
        up: f.up_in_scene().extend(f.ground_height()).to_array(),
        count: 0,
        rule,
        has_mesh: u32::from(has_mesh),
        footprint_resolution: setup.volume.footprint.as_ref().map_or(0, |fp| fp.resolution()),
        threshold: setup.preset.freeze.threshold,
        max_snap: MAX_SNAP_DISTANCE_CELLS / setup.preset.grid_resolution as f32,
        offset: setup.preset.appearance.collided.surface_offset,
        resting_mass: RESTING_STATIC_MASS_FRACTION * setup.particle_mass,
    }
}
