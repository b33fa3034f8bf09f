//! The weather simulation driver: one [`WeatherSimulation`] turns a preset, a scene frame,
//! the scene's stationary Gaussians and an optional collision mesh into frames of moving
//! particles and freeze events (the paper's §3.2 physics prior, supplement §8.1–8.3).
//!
//! Per frame (`preset.frame_dt` of simulated time):
//! 1. the emitter releases its batch (every `interval_frames` frames) into the run's
//!    [`WeatherVolume`] — the preset's region clipped to the scene's footprint; with a
//!    collision mesh, spawn points inside the mesh are re-drawn from the batch's own re-draw
//!    stream (`BatchPlan::draw_outside`; the reference spawns inside tall geometry);
//! 2. the MLS-MPM solver steps the frame (CFL substeps; the scene is static grid mass);
//! 3. every active particle is tested against its position one frame earlier by the
//!    effect's freeze rule ([`super::collision::freeze_test`]);
//!    - a particle that **left the box** is removed. (The reference snaps it onto the mesh
//!      like a landed one, which piles snow along whatever mesh edge is nearest to where it
//!      flew out; we drop it instead.)
//!    - a particle that **landed** (the freeze rule fired) is snapped to the nearer of the
//!      collision mesh (closest point, pushed outside a closed mesh, + normal ×
//!      `surface_offset`) and the ground plane,
//!      collided, and reported as a [`FreezeEvent`]. A particle that satisfies the rule but is
//!      farther than [`MAX_SNAP_DISTANCE_CELLS`] cells from every surface has not landed (it
//!      hovers at the apex of a gust) and stays active — unless it rests on the scene's
//!      stationary Gaussians (static mass at its node, e.g. a scene simulated without a mesh),
//!      where it freezes in place. A particle that came to rest on the bare ground plane
//!      outside the scene's footprint has fallen past the scene (an object capture has no
//!      ground of its own there) and is removed, not accumulated. Accumulating effects (snow,
//!      sand) add the collided particle's mass to the static grid, so later flakes pile up on
//!      earlier ones; rain deposits into the wetness [`SurfaceGrid`] instead.
//! 4. the wetness grid dries.
//!
//! Output positions, velocities and normals are in **scene space**: the simulation box is
//! only an internal frame ([`SimFrame`]).

mod budget;
mod cpu_step;
#[cfg(feature = "gpu")]
mod gpu;
#[cfg(all(test, feature = "gpu"))]
pub(crate) mod gpu_chain_tests;
#[cfg(feature = "gpu")]
mod gpu_collided;
#[cfg(feature = "gpu")]
mod gpu_look;
#[cfg(feature = "gpu")]
mod gpu_shade;
#[cfg(feature = "gpu")]
mod gpu_step;
#[cfg(all(test, feature = "gpu"))]
mod gpu_tests;
mod snapshot;

pub use budget::DRIVER_BYTES_PER_PARTICLE;
#[cfg(feature = "gpu")]
pub use gpu::{FrameFollower, FrameGate, GpuParticles, MOTION_WORDS, REFINE_WORDS};
#[cfg(feature = "gpu")]
pub use gpu_collided::{GpuCollidedParticles, REFINE_BYTES};
#[cfg(feature = "gpu")]
pub use gpu_look::{GpuWeatherSplats, LookRefinement, REFINE_SHADER, TRAITS_SHADER};
pub use snapshot::{EmitterState, SimulationState, SurfaceState};

use glam::Vec3;

use super::emitter::Emitter;
#[cfg(feature = "gpu")]
use super::look::Look;
use super::preset::EffectPreset;
use super::surface::{GridParams, SurfaceGrid};
use super::trajectory::{FrameRecord, FreezeEvent};
use super::volume::{FOOTPRINT_RESOLUTION, Footprint, WeatherVolume};
use crate::mesh::CollisionMesh;
use crate::scene::frame::{SimFrame, SimFrameOptions};
use crate::scene::ground::{GroundOptions, GroundPlane, SceneError, fit_ground_plane};
use crate::sim::{MaterialId, MaterialParams, MpmSolver, SimError, SolverConfig};
use crate::splat::Aabb;
use crate::splat::GaussianCloud;

/// A particle that meets its freeze rule farther than this many grid cells from every
/// surface is still in the air (e.g. at the top of an upward gust) and is not collided. Four
/// cells is beyond the 3-cell reach of the quadratic B-spline stencil through which the
/// scene's static mass slows particles, so anything stopped *by* a surface is within it.
pub const MAX_SNAP_DISTANCE_CELLS: f32 = 4.0;

/// A landed particle with no mesh or ground surface nearby counts as resting on the scene's
/// Gaussians when the static mass at its grid node is at least this fraction of its own mass
/// (one stationary Gaussian puts 0.125–0.42 of its mass on its nearest node, so this needs a
/// few scene Gaussians around the particle: a surface, not a lone floater).
pub const RESTING_STATIC_MASS_FRACTION: f32 = 0.5;

/// The wetness state is written into the trajectory every this many frames (and on the
/// last frame); in between a reader replays the rain freeze events, which are deterministic.
pub const WETNESS_SNAPSHOT_INTERVAL: u32 = 10;

/// Errors of the driver.
#[derive(Debug, thiserror::Error)]
pub enum SimulationError {
    /// The solver rejected the setup or failed to step.
    #[error("simulation: {0}")]
    Solver(#[from] SimError),
    /// The setup is inconsistent.
    #[error("simulation setup: {0}")]
    Setup(String),
    /// The run would need more memory than the limit ([`crate::limits`]).
    #[error(transparent)]
    OverBudget(#[from] crate::limits::OverBudget),
    /// The GPU solver failed.
    #[cfg(feature = "gpu")]
    #[error("{0}")]
    Gpu(#[from] crate::sim::gpu::GpuError),
    /// A frame was begun while another was in flight, or collected when none was
    /// ([`WeatherSimulation::submit_step`]).
    #[error("simulation frames: {0}")]
    Sequence(&'static str),
}

/// A frame begun by [`WeatherSimulation::submit_step`] and not yet collected.
enum InFlightStep {
    /// Simulated whole on the CPU: its outcome.
    Done(Box<FrameOutcome>),
    /// Submitted to the GPU (the oldest is frame [`WeatherSimulation::frame_index`], which
    /// counts a frame only once collected), with `emitted` particles emitted.
    #[cfg(feature = "gpu")]
    Gpu { emitted: usize },
}

/// What the driver needs.
pub struct SimulationSetup<'a> {
    /// The effect.
    pub preset: &'a EffectPreset,
    /// Scene space ↔ simulation box.
    pub frame: SimFrame,
    /// Scene-space centres of the Gaussians that act as stationary mass (the reference: all
    /// Gaussians strictly inside the collision mesh's bounds).
    pub stationary: &'a [Vec3],
    /// Scene-space collision mesh; `None`: only the ground plane collides.
    pub mesh: Option<CollisionMesh>,
    /// The scene's footprint in the box ([`PreparedScene::footprint`]); `None`: the preset's
    /// whole region, every column on the scene (the reference's setup).
    pub footprint: Option<Footprint>,
    /// Seed of the emitter (the whole run is a function of it).
    pub seed: u64,
}

/// The scene prepared for simulation.
#[derive(Debug, Clone)]
pub struct PreparedScene {
    /// The fitted ground plane (scene space).
    pub ground: GroundPlane,
    /// Scene ↔ box.
    pub frame: SimFrame,
    /// Scene-space centres of the stationary Gaussians (inside the mesh bounds; none
    /// without a mesh, when only the ground plane collides).
    pub stationary: Vec<Vec3>,
    /// Which columns of the box lie under the scene: of the stationary Gaussians with a mesh,
    /// of every usable Gaussian without.
    pub footprint: Option<Footprint>,
}

/// Finds the ground, builds the [`SimFrame`] (over the mesh bounds when there is a mesh, as
/// the reference does), selects the stationary Gaussians — every usable Gaussian strictly
/// inside the collision mesh's bounds — and maps the scene's footprint.
pub fn prepare_scene(
    cloud: &GaussianCloud,
    mesh: Option<&CollisionMesh>,
    ground_options: &GroundOptions,
) -> Result<PreparedScene, SceneError> {
    let points: Vec<Vec3> = (0..cloud.len()).filter(|&i| cloud.is_usable_at(i)).map(|i| cloud.positions[i]).collect();
    let ground = fit_ground_plane(&points, ground_options)?;
    let region = mesh.map(CollisionMesh::bounds);
    let frame = SimFrame::from_scene(&points, &ground, &SimFrameOptions { region, ..SimFrameOptions::default() })?;
    let stationary: Vec<Vec3> = match region {
        Some(b) => points.iter().copied().filter(|p| p.cmpgt(b.min).all() && p.cmplt(b.max).all()).collect(),
        None => Vec::new(),
    };
    let on_scene = if region.is_some() { &stationary } else { &points };
    let footprint = Footprint::from_points(on_scene.iter().map(|&p| frame.to_sim(p)), FOOTPRINT_RESOLUTION);
    Ok(PreparedScene { ground, frame, stationary, footprint })
}

/// What one frame did.
#[derive(Debug, Clone)]
pub struct FrameOutcome {
    /// The trajectory record (scene space).
    pub record: FrameRecord,
    /// Solver substeps this frame.
    pub substeps: u32,
    /// Their dt, seconds.
    pub dt: f32,
    /// Particles emitted this frame.
    pub emitted: usize,
    /// Particles that left the box this frame (removed).
    pub removed: usize,
}

/// Totals since the start.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SimulationTotals {
    /// Particles emitted.
    pub emitted: u64,
    /// Particles that have collided: landed on a surface (freeze events so far).
    pub collided: u64,
    /// Particles that left the box.
    pub removed: u64,
    /// Particle-substeps simulated (particles active when a frame starts × its substeps).
    pub particle_substeps: u64,
    /// Substeps simulated.
    pub substeps: u64,
}

/// A running weather simulation.
pub struct WeatherSimulation {
    preset: EffectPreset,
    frame: SimFrame,
    solver: MpmSolver,
    material: MaterialId,
    particle_mass: f32,
    emitter: Emitter,
    volume: WeatherVolume,
    mesh: Option<CollisionMesh>,
    wetness: Option<SurfaceGrid>,
    /// Position of each solver particle at the end of the previous frame (or its spawn).
    prev: Vec<Vec3>,
    frame_index: u32,
    totals: SimulationTotals,
    /// The most particles the memory limit allows the solver to hold ([`Self::plan_particles`]).
    max_particles: usize,
    /// The limit it was computed from.
    limit: crate::limits::MemoryLimit,
    /// The frame begun by [`submit_step`](Self::submit_step) and not yet collected.
    /// Frames begun and not yet collected, oldest first (several only on the GPU,
    /// [`WeatherSimulation::can_submit_step`]).
    in_flight: std::collections::VecDeque<InFlightStep>,
    /// The particles and kernels when the frames run on the GPU ([`WeatherSimulation::use_gpu`]).
    #[cfg(feature = "gpu")]
    gpu: Option<gpu::ResidentGpu>,
    /// The look kernel's buffers, made at the first [`draw_on_gpu`](Self::draw_on_gpu).
    #[cfg(feature = "gpu")]
    gpu_look: Option<gpu_look::GpuLook>,
    /// Whether a GPU frame reads the moving particles back into its record.
    #[cfg(feature = "gpu")]
    reads_moving: bool,
    /// The collided Gaussians written on the GPU, from the frame after
    /// [`draw_collided_on_gpu`](Self::draw_collided_on_gpu).
    #[cfg(feature = "gpu")]
    gpu_collided: Option<gpu_collided::GpuCollided>,
    /// Whether GPU frames write their collided Gaussians ([`Self::draw_collided_on_gpu`]).
    #[cfg(feature = "gpu")]
    draws_collided: bool,
    /// How [`draw_on_gpu`](Self::draw_on_gpu) refines the moving weather
    /// ([`Self::refine_on_gpu`]).
    #[cfg(feature = "gpu")]
    refinement: LookRefinement,
    /// How the collided slots are refined ([`Self::refine_collided_on_gpu`]).
    #[cfg(feature = "gpu")]
    collided_refinement: LookRefinement,
}

impl WeatherSimulation {
    /// Sets up the solver (materials, static scene mass, ground plane) and the emitter.
    pub fn new(setup: SimulationSetup<'_>) -> Result<Self, SimulationError> {
        let preset = setup.preset.clone();
        let frame = setup.frame;
        let limit = crate::limits::memory_limit();
        Self::plan_particles(preset.grid_resolution, 0, limit)?;
        if let Some(w) = &preset.collision.wetness {
            let cells = u64::from(w.resolution).pow(3);
            crate::limits::check(|| format!("a {}³ surface grid", w.resolution), cells * 4, limit)?;
        }
        let per = crate::sim::BYTES_PER_PARTICLE + DRIVER_BYTES_PER_PARTICLE;
        let grid = crate::sim::solver_bytes(preset.grid_resolution as usize, 0);
        let max_particles = usize::try_from(limit.bytes.saturating_sub(grid) / per).unwrap_or(usize::MAX);
        let config = SolverConfig {
            resolution: preset.grid_resolution as usize,
            gravity: preset.gravity,
            ground_height: Some(frame.ground_height()),
            walls: true,
            // Falling weather is a dispersed phase, not a continuum (SolverConfig::dispersed).
            dispersed: true,
        };
        let mut solver = MpmSolver::new(config)?;
        let material = solver.add_material(MaterialParams::new(&preset.material)?)?;
        let particle_mass = solver.particle_mass(material)?;
        if !setup.stationary.is_empty() {
            let stationary = solver.add_material(MaterialParams::stationary(preset.material.density)?)?;
            let sim_points: Vec<Vec3> = setup.stationary.iter().map(|&p| frame.to_sim(p)).collect();
            solver.add_stationary_particles(&sim_points, stationary)?;
        }
        let wetness = preset.collision.wetness.as_ref().map(|w| {
            let bounds = setup.mesh.as_ref().map(CollisionMesh::bounds).unwrap_or_else(|| scene_box(&frame));
            SurfaceGrid::new(bounds, &GridParams::from(w))
        });
        let volume = WeatherVolume::new(&preset, setup.footprint);
        Ok(Self {
            emitter: Emitter::new(&preset, &volume, &frame, setup.seed),
            volume,
            preset,
            frame,
            solver,
            material,
            particle_mass,
            mesh: setup.mesh,
            wetness,
            prev: Vec::new(),
            frame_index: 0,
            totals: SimulationTotals::default(),
            max_particles,
            limit,
            in_flight: std::collections::VecDeque::new(),
            #[cfg(feature = "gpu")]
            gpu: None,
            #[cfg(feature = "gpu")]
            gpu_look: None,
            #[cfg(feature = "gpu")]
            reads_moving: true,
            #[cfg(feature = "gpu")]
            gpu_collided: None,
            #[cfg(feature = "gpu")]
            draws_collided: false,
            #[cfg(feature = "gpu")]
            refinement: LookRefinement::None,
            #[cfg(feature = "gpu")]
            collided_refinement: LookRefinement::None,
        })
    }

    /// Runs every following frame on the GPU of `context`: the particles move into its
    /// buffers and stay there; emission, the substeps, freezing, snapping, accumulation and
    /// compaction run as kernels ([`gpu`]'s module notes). Call it after
    /// [`restore`](Self::restore) when resuming. Reading the state ([`state`](Self::state))
    /// reads it back. Called again (another device, say), it first reads the particles and the
    /// wetness back from the old one; what was drawn there (`draw_on_gpu` and the collided
    /// slots) starts again empty.
    #[cfg(feature = "gpu")]
    pub fn use_gpu(&mut self, context: std::sync::Arc<crate::sim::gpu::GpuContext>) -> Result<(), SimulationError> {
        if let Some(old) = &self.gpu {
            self.prev = old.read_into(&mut self.solver)?;
        }
        self.read_wetness_from_gpu()?;
        let capacity = 2 * (self.solver.len() + self.emitter.mean_batch().ceil() as usize);
        let setup = gpu::ResidentSetup {
            preset: &self.preset,
            frame: &self.frame,
            volume: &self.volume,
            mesh: self.mesh.as_ref(),
            material: self.material,
            particle_mass: self.particle_mass,
            accumulate: self.accumulates_mass(),
        };
        let mut resident = gpu::ResidentGpu::new(context.clone(), &self.solver, &self.prev, &setup, capacity)?;
        resident.shade(self.gpu_surfaces_of(&context, None)?);
        self.gpu = Some(resident);
        self.gpu_look = None;
        self.gpu_collided = None;
        self.refinement = LookRefinement::None;
        self.collided_refinement = LookRefinement::None;
        Ok(())
    }

    /// Writes the moving weather's Gaussians of frame `t` (the frame just stepped) into GPU
    /// buffers in the splat projection's layout, by `look`, without reading anything back
    /// (`gpu_look`'s module notes); `None` when the frames do not run on the GPU.
    #[cfg(feature = "gpu")]
    pub fn draw_on_gpu(&mut self, look: &Look, t: u32) -> Result<Option<GpuWeatherSplats<'_>>, SimulationError> {
        let Some(gpu) = &self.gpu else { return Ok(None) };
        if !self.gpu_look.as_ref().is_some_and(|l| l.fits(gpu, look)) {
            self.gpu_look = Some(gpu_look::GpuLook::new(gpu, look)?);
        }
        let Some(drawer) = self.gpu_look.as_mut() else { return Ok(None) };
        drawer.draw(gpu, look, t, self.refinement);
        Ok(Some(drawer.splats()))
    }

    /// Whether the frames on the GPU read the moving particles back into their records (the
    /// default). An app that draws them with [`draw_on_gpu`](Self::draw_on_gpu) turns it
    /// off: its records then hold only the freeze events (and wetness), and nothing per
    /// moving particle crosses the bus.
    #[cfg(feature = "gpu")]
    pub fn set_reads_moving(&mut self, reads: bool) {
        self.reads_moving = reads;
    }

    /// The device the frames run on, when they run on the GPU.
    #[cfg(feature = "gpu")]
    pub fn gpu_context(&self) -> Option<&std::sync::Arc<crate::sim::gpu::GpuContext>> {
        self.gpu.as_ref().map(gpu::ResidentGpu::context)
    }

    /// The adapter the frames run on, when they run on the GPU.
    #[cfg(feature = "gpu")]
    pub fn gpu_adapter(&self) -> Option<&str> {
        self.gpu.as_ref().map(|g| g.adapter())
    }

    /// Frames the GPU skipped for want of recorded substeps and replayed with enough (their
    /// signal speed outgrew the last frame's substeps by more than the headroom,
    /// `sim::gpu::plan::substeps_to_record`); 0 on the CPU.
    #[cfg(feature = "gpu")]
    pub fn gpu_replays(&self) -> u64 {
        self.gpu.as_ref().map_or(0, |g| g.replays())
    }

    /// The next frame's index.
    pub fn frame_index(&self) -> u32 {
        self.frame_index
    }

    /// The scene ↔ box transform.
    pub fn sim_frame(&self) -> &SimFrame {
        &self.frame
    }

    /// Totals so far.
    pub fn totals(&self) -> SimulationTotals {
        self.totals
    }

    /// Particles moving at the end of the last frame collected (a frame in flight's batch is
    /// not counted until it is collected).
    pub fn live(&self) -> usize {
        #[cfg(feature = "gpu")]
        if let Some(gpu) = &self.gpu {
            return gpu.live();
        }
        self.solver.active_count()
    }

    /// At least the particles moving at the end of the last frame submitted: [`Self::live`]
    /// with no frame in flight, else the slots the frames in flight run over (the particles
    /// held when the oldest began and every batch since).
    pub fn live_bound(&self) -> usize {
        #[cfg(feature = "gpu")]
        if let Some(gpu) = &self.gpu {
            return gpu.len();
        }
        self.live()
    }

    /// The wetness grid, for effects that have one (when the frames run on the GPU, as of the
    /// last wetness snapshot or [`state`](Self::state)).
    pub fn wetness(&self) -> Option<&SurfaceGrid> {
        self.wetness.as_ref()
    }

    /// Where the run's weather lives (written into trajectory headers for the look).
    pub fn volume(&self) -> &WeatherVolume {
        &self.volume
    }

    /// The emitter (its intensity and wind may be changed between frames).
    pub fn emitter_mut(&mut self) -> &mut Emitter {
        &mut self.emitter
    }

    /// Whether collided particles of this effect stay in the static grid as obstacles
    /// (accumulating effects whose collided particles are visible: snow, sand).
    pub fn accumulates_mass(&self) -> bool {
        self.preset.collision.accumulate && self.preset.appearance.collided.opacity > 0.0
    }

    /// Takes the static mass of earlier collided particles back out of the grid (endless mode
    /// recycles the oldest collided particles): the exact P2G weights that added each one at
    /// its snapped position are subtracted again, so the pile they formed stops being an
    /// obstacle. Events of effects that do not accumulate added no mass and remove none.
    /// Returns the mass removed, kg. The f32 sums leave a residue of the order of one ulp of
    /// the node masses (a few 1e-7 of them); the grid update treats a node whose total mass is
    /// not positive as empty.
    pub fn release_collided(&mut self, events: &[FreezeEvent]) -> Result<f32, SimulationError> {
        if !self.accumulates_mass() {
            return Ok(0.0);
        }
        let frame = self.frame;
        #[cfg(feature = "gpu")]
        if let Some(gpu) = &mut self.gpu {
            let at: Vec<Vec3> = events.iter().map(|e| frame.to_sim(e.position)).collect();
            return Ok(gpu.release(&at)?);
        }
        let mass = self.particle_mass;
        Ok(-events.iter().map(|e| self.solver.add_static_mass_at(frame.to_sim(e.position), -mass)).sum::<f32>())
    }

    /// The CPU solver (read-only), e.g. for tests and diagnostics. When the frames run on the
    /// GPU it holds the state of the last [`state`](Self::state) call (or of `use_gpu`).
    pub fn solver(&self) -> &MpmSolver {
        &self.solver
    }

    /// Simulates one frame ([`submit_step`](Self::submit_step), then
    /// [`collect_step`](Self::collect_step)).
    pub fn step(&mut self) -> Result<FrameOutcome, SimulationError> {
        self.submit_step()?;
        self.collect_step()
    }

    /// Begins the next frame: on the GPU its kernels are submitted and left running (the
    /// host is free until [`collect_step`](Self::collect_step); in between, calls that touch
    /// the particles on the GPU fail with a `GpuError`); on the CPU it is simulated whole.
    /// [`frame_index`](Self::frame_index) and [`totals`](Self::totals) count a GPU frame once
    /// collected. Frames may be begun while others are in flight when
    /// [`can_submit_step`](Self::can_submit_step) says so; they are collected in order.
    pub fn submit_step(&mut self) -> Result<(), SimulationError> {
        if !self.can_submit_step() {
            return Err(SimulationError::Sequence("a frame is in flight that must be collected first"));
        }
        #[cfg(feature = "gpu")]
        if self.gpu.is_some() {
            return self.submit_on_gpu(None);
        }
        let outcome = self.step_on_cpu()?;
        self.in_flight.push_back(InFlightStep::Done(Box::new(outcome)));
        Ok(())
    }

    /// Whether [`submit_step`](Self::submit_step) may begin a frame now: with none in flight,
    /// always; with frames in flight, only on the GPU (`gpu_step`'s module notes), and not
    /// when each frame reads its moving particles or the one before is a wetness snapshot's.
    pub fn can_submit_step(&self) -> bool {
        if self.in_flight.is_empty() {
            return true;
        }
        #[cfg(feature = "gpu")]
        if self.gpu.is_some() {
            return self.can_submit_ahead_on_gpu();
        }
        false
    }

    /// Whether a frame begun by [`submit_step`](Self::submit_step) awaits collecting.
    pub fn step_in_flight(&self) -> bool {
        !self.in_flight.is_empty()
    }

    /// Frames begun by [`submit_step`](Self::submit_step) and not yet collected.
    pub fn steps_in_flight(&self) -> usize {
        self.in_flight.len()
    }

    /// Whether [`collect_step`](Self::collect_step) would return without blocking on the
    /// device for every frame in flight (polls it once); `true` for a CPU frame or none in
    /// flight.
    pub fn step_ready(&mut self) -> Result<bool, SimulationError> {
        #[cfg(feature = "gpu")]
        if let (Some(InFlightStep::Gpu { .. }), Some(gpu)) = (self.in_flight.front(), self.gpu.as_mut()) {
            return Ok(gpu.is_done()?);
        }
        Ok(true)
    }

    /// The outcome of the oldest frame begun by [`submit_step`](Self::submit_step) (blocking
    /// only while the device is still at work on it).
    pub fn collect_step(&mut self) -> Result<FrameOutcome, SimulationError> {
        match self.in_flight.pop_front() {
            None => Err(SimulationError::Sequence("no frame in flight to collect")),
            Some(InFlightStep::Done(outcome)) => Ok(*outcome),
            #[cfg(feature = "gpu")]
            Some(InFlightStep::Gpu { emitted }) => self.collect_on_gpu(emitted, None),
        }
    }
}

/// The scene-space box that the unit simulation box covers (the bounds of its eight
/// corners). Without a collision mesh, the wetness grid spans it.
pub fn scene_box(frame: &SimFrame) -> Aabb {
    let corners =
        (0..8).map(|c| frame.to_scene(Vec3::new((c & 1) as f32, ((c >> 1) & 1) as f32, ((c >> 2) & 1) as f32)));
    let pts: Vec<Vec3> = corners.collect();
    Aabb::from_points(&pts).unwrap_or(Aabb { min: Vec3::ZERO, max: Vec3::ONE })
}

/// Trajectory ids are u32 (4 G particles per run, ~17 000× the paper's snowfall); the
/// solver counts in u64. Saturates rather than wrapping.
fn trajectory_id(id: u64) -> u32 {
    u32::try_from(id).unwrap_or(u32::MAX)
}
