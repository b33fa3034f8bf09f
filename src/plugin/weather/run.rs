//! One live weather effect without the ECS: a [`WeatherSimulation`] stepped frame by frame,
//! a [`FrameComposer`] fed with every record, and — in endless mode — the particle budget.
//!
//! **Endless mode** keeps emitting past the preset's `frames` while the drawn set stays
//! within `particle_budget` Gaussians. Drawn per frame: `per` Gaussians per moving particle
//! (itself plus `clones.count_per_particle`) and one per visible collided particle. Before
//! each frame:
//! 1. the emitter's batch is capped so the moving particles' Gaussians stay within their
//!    share of the budget: [`MOVING_SHARE_WHEN_ACCUMULATING`] of it for effects whose collided
//!    particles are drawn (snow, sand), all of it otherwise (rain, fog): `live ≤ ⌊share /
//!    per⌋`;
//! 2. if `per · (live + batch) + collided > budget`, the oldest collided particles are
//!    recycled: dropped from the drawn set ([`FrameComposer::drop_oldest_collided`]) and
//!    their static mass is taken back out of the grid
//!    ([`WeatherSimulation::release_collided`]), so the pile they formed stops being an
//!    obstacle. A run whose collided weather is drawn on the GPU (feature `gpu`) does both
//!    there: `WeatherSimulation::recycle_collided_on_gpu` drops the oldest slots of the
//!    collided buffers and releases their mass where the deposit kernel added it. [`RECYCLE_SLACK_DIVISOR`] sets how far below the budget it recycles to.
//!
//! The frame then can only lower the count (a freeze turns `per` moving Gaussians into at
//! most one collided one, a particle leaving the box removes `per`), so after every frame
//! `drawn ≤ budget`.
//!
//! GPU frames submitted back to back ([`WeatherRun::submits_ahead`]) are drawn only once the
//! last of them is collected; the frames after the first of such a chain cap their batches
//! by the particles the frames before them may hold ([`WeatherSimulation::live_bound`]) and
//! recycle nothing (their buffers are the device's), and the recycling of step 2 runs when
//! the chain is collected, before the weather is drawn — so what is drawn is within the
//! budget still.

use std::collections::VecDeque;

use glam::Vec3;

use crate::dynamics::{BakedPlayback, NeuralDynamics};
use crate::effects::EffectPreset;
use crate::effects::compose::FrameComposer;
use crate::effects::look::Look;
use crate::effects::simulation::{FrameOutcome, SimulationError, SimulationSetup, SimulationTotals, WeatherSimulation};
use crate::effects::trajectory::FreezeEvent;
use crate::mesh::CollisionMesh;
use crate::splat::GaussianCloud;

/// Recycling frees `budget / RECYCLE_SLACK_DIVISOR` Gaussians more than it must: each
/// recycling rebuilds the composer's collided set (O(budget)), so this bounds rebuilds to one
/// per eighth of a budget of newly collided particles (at the reference snowfall's ~500
/// freezes per frame and a 200k budget: one every 50 frames).
pub const RECYCLE_SLACK_DIVISOR: usize = 8;

/// Share of the budget that moving particles may fill when collided ones are drawn too: half,
/// so a budget too small for the falling snow still leaves half of it to the collided snow
/// (with the reference snowfall — ~500 flakes per frame falling ~85 frames — the moving ones
/// need ~42k, below half of [`super::DEFAULT_PARTICLE_BUDGET`]).
pub const MOVING_SHARE_WHEN_ACCUMULATING: f32 = 0.5;

/// A running effect (see the module notes).
pub(super) struct WeatherRun {
    sim: WeatherSimulation,
    composer: FrameComposer,
    preset: EffectPreset,
    /// Endless mode's budget of drawn Gaussians; `None`: the preset's `frames`, then stop.
    budget: Option<usize>,
    /// Gaussians drawn per moving particle.
    per_active: usize,
    /// Visible collided particles, oldest first (endless mode only), in the composer's order.
    collided: VecDeque<FreezeEvent>,
    recycled: u64,
    /// The baked networks' inference, after every step (baked effects only).
    playback: Option<BakedPlayback>,
    /// The baked recurrence on the resident GPU particles, in the playback's place (after
    /// [`Self::draw_on_gpu`]).
    #[cfg(feature = "gpu")]
    gpu_recurrence: Option<crate::dynamics::GpuRecurrence>,
    /// Whether the weather is drawn by the GPU look kernels (`draw_on_gpu`, feature `gpu`).
    gpu_draw: bool,
    /// Whether the GPU frames deposit the composer's surface grids (`draw_on_gpu`).
    #[cfg(feature = "gpu")]
    gpu_shading: bool,
    /// Whether the freeze events stay on the GPU (`draw_on_gpu`): the composer then sees no
    /// landing, and [`Self::shading`] reads the GPU's grids.
    #[cfg(feature = "gpu")]
    events_on_gpu: bool,
    /// The device a baked effect's inference moves to at the next step (`use_gpu`).
    #[cfg(feature = "gpu")]
    playback_gpu: Option<std::sync::Arc<crate::sim::gpu::GpuContext>>,
    /// The moving weather's Gaussians written for the last frame collected (drawn on the GPU).
    #[cfg(feature = "gpu")]
    drawn: Option<DrawnSplats>,
}

/// The buffers the GPU look kernel wrote a frame's Gaussians into (handles: the kernel's
/// own buffers, kept so the frame stays drawn while the next one is in flight).
#[cfg(feature = "gpu")]
struct DrawnSplats {
    gaussians: wgpu::Buffer,
    sh: wgpu::Buffer,
    len: usize,
}

impl WeatherRun {
    /// Sets up the simulation and the composer for a setup's preset on its scene (frame,
    /// stationary Gaussians and footprint e.g. from
    /// [`crate::effects::simulation::prepare_scene`]); `budget` makes the run endless.
    pub fn new(
        setup: SimulationSetup<'_>,
        budget: Option<usize>,
        dynamics: Option<NeuralDynamics>,
    ) -> Result<Self, SimulationError> {
        let (preset, frame, seed) = (setup.preset, setup.frame, setup.seed);
        let surface_bounds = setup.mesh.as_ref().map(CollisionMesh::bounds);
        let sim = WeatherSimulation::new(setup)?;
        let look = Look::new(preset, frame, sim.volume().clone(), seed);
        let composer = FrameComposer::new(look, surface_bounds);
        let per_active = 1 + preset.appearance.clones.as_ref().map_or(0, |c| c.count_per_particle as usize);
        let playback = dynamics.map(|d| BakedPlayback::new(d, &composer, frame));
        Ok(Self {
            sim,
            composer,
            preset: preset.clone(),
            budget,
            per_active,
            collided: VecDeque::new(),
            recycled: 0,
            playback,
            #[cfg(feature = "gpu")]
            gpu_recurrence: None,
            gpu_draw: false,
            #[cfg(feature = "gpu")]
            gpu_shading: false,
            #[cfg(feature = "gpu")]
            events_on_gpu: false,
            #[cfg(feature = "gpu")]
            playback_gpu: None,
            #[cfg(feature = "gpu")]
            drawn: None,
        })
    }

    /// Runs the MPM substeps, and a baked effect's inference, on the GPU of `context` from the
    /// next frame on. Networks the GPU kernels do not take (`dynamics::gpu::MAX_ROW_WORK`)
    /// keep their inference on the CPU; the solver moves all the same (and
    /// [`Self::draw_on_gpu`] then says why the weather is read back).
    #[cfg(feature = "gpu")]
    pub fn use_gpu(&mut self, context: std::sync::Arc<crate::sim::gpu::GpuContext>) -> Result<(), SimulationError> {
        self.sim.use_gpu(context.clone())?;
        // Uploaded at the first step, unless `draw_on_gpu` moves the whole recurrence there.
        self.playback_gpu = self.playback.is_some().then_some(context);
        Ok(())
    }

    /// From the next frame on, the weather is drawn by the GPU look kernels and no longer read
    /// back: the moving particles by [`WeatherSimulation::draw_on_gpu`] ([`Self::gpu_splats`]),
    /// the collided ones by [`WeatherSimulation::draw_collided_on_gpu`]
    /// ([`Self::gpu_collided_splats`]); [`Self::weather_gaussians`] is then empty. Only for a
    /// run on the GPU (call it before the first frame). A baked effect's recurrence then runs
    /// there too ([`crate::dynamics::GpuRecurrence`]: the moving particles' states beside
    /// them, the collided slots' deltas beside those); returns why not when it cannot.
    #[cfg(feature = "gpu")]
    pub fn draw_on_gpu(&mut self) -> Result<(), String> {
        let Some(ctx) = self.sim.gpu_context().cloned() else { return Err("the frames do not run on the GPU".into()) };
        if self.playback.is_some() && self.sim.collided_on_gpu_len() > 0 {
            return Err("the collided weather was already written without its deltas".into());
        }
        let recurrence = match &self.playback {
            Some(p) => Some(
                crate::dynamics::GpuRecurrence::new(ctx, p.dynamics(), p.recurrence(), self.composer.look())
                    .map_err(|e| e.to_string())?,
            ),
            None => None,
        };
        if let Some(r) = &recurrence {
            self.sim.refine_on_gpu(r.refinement()).map_err(|e| e.to_string())?;
        }
        self.sim.set_reads_moving(false);
        let drew_collided = self.sim.draw_collided_on_gpu();
        if drew_collided {
            if let Some(r) = &recurrence
                && !self.sim.refine_collided_on_gpu(r.collided_refinement())
            {
                return Err("the collided weather was already written without its deltas".into());
            }
            self.composer.set_keeps_collided(false);
        }
        if recurrence.is_some() {
            self.playback_gpu = None;
        }
        self.gpu_recurrence = recurrence;
        self.gpu_draw = true;
        self.shade_on_gpu().map_err(|e| e.to_string())?;
        // Nothing on the CPU needs the freeze events any more: the collided weather is
        // drawn from the GPU's slots (or not at all) and the scene shaded from its grids.
        if self.gpu_shading && (drew_collided || !self.sim.accumulates_mass()) {
            self.events_on_gpu = self.sim.set_reads_events(false);
        }
        Ok(())
    }

    /// Has the GPU frames deposit the composer's surface grids too (the wetness, which the
    /// simulation deposits there already, and the snow cover), when the simulation's grids
    /// have the composer's layout.
    #[cfg(feature = "gpu")]
    fn shade_on_gpu(&mut self) -> Result<(), SimulationError> {
        let surfaces = self.composer.surfaces();
        let same = match (self.sim.wetness(), surfaces.wetness.as_ref()) {
            (Some(a), Some(b)) => a.bounds == b.bounds && a.resolution == b.resolution,
            (a, b) => a.is_none() == b.is_none(),
        };
        // Both grids on the GPU, or none there (the composer's own, uploaded when they change).
        self.gpu_shading = same
            && match surfaces.cover.as_ref() {
                Some(cover) => self.sim.shade_on_gpu(Some(cover))?,
                None => surfaces.wetness.is_none() || self.sim.gpu_surfaces().is_some(),
            };
        Ok(())
    }

    /// The values of the surface grids the GPU frames deposit (wetness, then cover: the
    /// layout of [`Self::shading`]'s grids) when drawn on the GPU; `None` otherwise.
    #[cfg(feature = "gpu")]
    pub fn gpu_shading(&self) -> Option<&wgpu::Buffer> {
        if !(self.gpu_draw && self.gpu_shading) {
            return None;
        }
        self.sim.gpu_surfaces().map(crate::effects::gpu_surface::GpuSurfaces::values)
    }

    /// Whether the weather is drawn on the GPU (`draw_on_gpu`, feature `gpu`).
    pub fn draws_on_gpu(&self) -> bool {
        self.gpu_draw
    }

    /// The moving weather's Gaussians of the last frame collected, written on the GPU then
    /// (after [`Self::draw_on_gpu`]); `None` otherwise or before the first frame.
    #[cfg(feature = "gpu")]
    pub fn gpu_splats(&self) -> Option<crate::effects::simulation::GpuWeatherSplats<'_>> {
        let d = self.drawn.as_ref().filter(|_| self.gpu_draw)?;
        Some(crate::effects::simulation::GpuWeatherSplats { gaussians: &d.gaussians, sh: &d.sh, len: d.len })
    }

    /// Every collided Gaussian drawn now, on the GPU (after [`Self::draw_on_gpu`], for effects
    /// that draw their collided particles); `None` otherwise.
    #[cfg(feature = "gpu")]
    pub fn gpu_collided_splats(&self) -> Option<crate::effects::simulation::GpuWeatherSplats<'_>> {
        if !self.gpu_draw {
            return None;
        }
        self.sim.collided_on_gpu()
    }

    /// Whether the collided Gaussians live on the GPU (not in the composer).
    fn collided_on_gpu(&self) -> bool {
        self.gpu_draw && self.sim.accumulates_mass()
    }

    /// Sets the emission intensity (factor on particles per batch) and the wind, scene units
    /// per second, both taking effect from the next batch.
    pub fn set_controls(&mut self, intensity: f32, wind_scene: Vec3) {
        let wind = self.sim.sim_frame().vector_to_sim(wind_scene);
        let emitter = self.sim.emitter_mut();
        emitter.intensity = if intensity.is_finite() { intensity.max(0.0) } else { 1.0 };
        emitter.wind = if wind.is_finite() { wind } else { Vec3::ZERO };
    }

    /// True once a finite run has simulated the preset's `frames` (never in endless mode).
    pub fn finished(&self) -> bool {
        self.budget.is_none() && self.sim.frame_index() >= self.preset.frames
    }

    /// Frames simulated so far.
    pub fn frames_done(&self) -> u32 {
        self.sim.frame_index()
    }

    /// Particles moving now.
    pub fn live(&self) -> usize {
        self.sim.live()
    }

    /// Totals of the simulation since it was built.
    pub fn totals(&self) -> SimulationTotals {
        self.sim.totals()
    }

    /// Collided Gaussians drawn now.
    pub fn collided_drawn(&self) -> usize {
        #[cfg(feature = "gpu")]
        if self.collided_on_gpu() {
            return self.sim.collided_on_gpu_len();
        }
        self.composer.collided_count()
    }

    /// Collided particles recycled since the start (endless mode).
    pub fn recycled(&self) -> u64 {
        self.recycled
    }

    /// Whether the effect changes the scene's colours (rain's wetness, snow's cover).
    pub fn changes_scene(&self) -> bool {
        self.composer.surfaces().any()
    }

    /// The weather's Gaussians of the current frame, scene space.
    pub fn weather_gaussians(&self) -> GaussianCloud {
        match &self.playback {
            Some(p) => p.weather_gaussians(&self.composer),
            None => self.composer.weather_gaussians(),
        }
    }

    /// The grids and constants through which the weather so far changes the scene's colours
    /// (wet, snow-covered), for the splat projection to apply. When the freeze events stay
    /// on the GPU the grids are read from there (one wait).
    pub fn shading(&self) -> crate::effects::shading::SurfaceShading {
        let shading = self.composer.shading();
        #[cfg(feature = "gpu")]
        if self.events_on_gpu {
            return match self.sim.gpu_surfaces().map(crate::effects::gpu_surface::GpuSurfaces::read) {
                Some(Ok([wetness, cover])) => crate::effects::shading::SurfaceShading { wetness, cover, ..shading },
                Some(Err(e)) => {
                    bevy::log::warn!("the surface grids were not read from the GPU: {e}");
                    shading
                }
                None => shading,
            };
        }
        shading
    }

    /// Simulates one frame ([`Self::submit`], then [`Self::collect`]).
    pub fn step(&mut self) -> Result<FrameOutcome, SimulationError> {
        self.submit()?;
        self.collect()
    }

    /// Begins the next frame (endless mode: within the budget, see the module notes): on the
    /// GPU its kernels are submitted and left running until [`Self::collect`]; on the CPU it
    /// is simulated whole.
    pub fn submit(&mut self) -> Result<(), SimulationError> {
        if let Some(budget) = self.budget {
            self.make_room(budget)?;
        }
        #[cfg(feature = "gpu")]
        if let Some(r) = self.gpu_recurrence.as_mut() {
            // Stepped after each frame on the device, only where the frame ran.
            return self.sim.submit_step_followed(r);
        }
        self.sim.submit_step()
    }

    /// Frames begun by [`Self::submit`] and not yet collected.
    pub fn frames_in_flight(&self) -> usize {
        self.sim.steps_in_flight()
    }

    /// Whether a frame begun by [`Self::submit`] awaits [`Self::collect`].
    pub fn in_flight(&self) -> bool {
        self.sim.step_in_flight()
    }

    /// Whether [`Self::collect`] would not block on the device (polled once).
    pub fn ready(&mut self) -> Result<bool, SimulationError> {
        self.sim.step_ready()
    }

    /// Whether another frame is to be submitted: always in endless mode, else until the
    /// preset's `frames` are simulated or in flight.
    pub fn submits_more(&self) -> bool {
        self.budget.is_some() || self.sim.frame_index() + (self.sim.steps_in_flight() as u32) < self.preset.frames
    }

    /// Whether the next frame may be submitted before the ones in flight are collected (GPU
    /// frames with nothing of theirs needed on the host in between,
    /// [`WeatherSimulation::can_submit_step`]; a baked recurrence on the GPU follows each
    /// frame on the device).
    pub fn submits_ahead(&self) -> bool {
        self.sim.step_in_flight() && self.submits_more() && self.sim.can_submit_step()
    }

    /// Whether the frames run on the GPU.
    pub fn on_gpu(&self) -> bool {
        #[cfg(feature = "gpu")]
        if self.sim.gpu_context().is_some() {
            return true;
        }
        false
    }

    /// Reads that blocked the host on the run's device so far (`GpuContext::blocked`; 0 on
    /// the CPU): its change over a tick is what the tick waited on the device.
    pub fn device_waits(&self) -> u64 {
        #[cfg(feature = "gpu")]
        if let Some(ctx) = self.sim.gpu_context() {
            return ctx.blocked();
        }
        0
    }

    /// Finishes the oldest frame begun by [`Self::submit`]: the composer takes its record, a
    /// baked effect's networks refine it, and — drawn on the GPU, once no later frame is in
    /// flight (in endless mode after the recycling that keeps it in budget) — its Gaussians
    /// are written ([`Self::gpu_splats`]), all before the next frame is submitted.
    pub fn collect(&mut self) -> Result<FrameOutcome, SimulationError> {
        #[cfg(feature = "gpu")]
        let outcome = match self.gpu_recurrence.as_mut() {
            Some(r) => self.sim.collect_step_followed(r)?,
            None => self.sim.collect_step()?,
        };
        #[cfg(not(feature = "gpu"))]
        let outcome = self.sim.collect_step()?;
        if self.budget.is_some() && self.sim.accumulates_mass() && !self.collided_on_gpu() {
            // The composer draws exactly the finite events of an accumulating, visible effect.
            let drawn = outcome.record.freezes.iter().filter(|e| e.position.is_finite() && e.normal.is_finite());
            self.collided.extend(drawn);
        }
        self.composer.push(&outcome.record);
        #[cfg(feature = "gpu")]
        if let Some(r) = self.gpu_recurrence.as_mut() {
            // The moving particles' states were stepped after the frame, on the device.
            let t = outcome.record.frame;
            if let Some(slots) = self.sim.gpu_collided_particles() {
                r.step_collided(&slots, t)?;
            }
            if !self.sim.step_in_flight() {
                // Drawn from the slots' bases and deltas as they are: once the chain is
                // collected, not once per frame of it.
                self.sim.redraw_collided_on_gpu();
            }
        }
        #[cfg(feature = "gpu")]
        if self.gpu_draw {
            if self.sim.step_in_flight() {
                // Later frames own the buffers: drawn when the last of them is collected.
                return Ok(outcome);
            }
            if let Some(budget) = self.budget {
                self.make_room(budget)?;
            }
            let t = outcome.record.frame;
            self.drawn = self.sim.draw_on_gpu(self.composer.look(), t)?.map(|s| DrawnSplats {
                gaussians: s.gaussians.clone(),
                sh: s.sh.clone(),
                len: s.len,
            });
            return Ok(outcome);
        }
        if let Some(p) = self.playback.as_mut() {
            #[cfg(feature = "gpu")]
            if let Some(ctx) = self.playback_gpu.take() {
                // An error here leaves the playback's inference on the CPU, as it was.
                let _ = p.use_gpu(ctx);
            }
            p.advance(&self.composer);
        }
        Ok(outcome)
    }

    /// Caps the coming batch and recycles collided particles so the frame stays in budget
    /// (with frames in flight, only caps it: see the module notes).
    fn make_room(&mut self, budget: usize) -> Result<(), SimulationError> {
        let f = self.sim.frame_index() + self.sim.steps_in_flight() as u32;
        let live = self.sim.live_bound();
        let share = if self.sim.accumulates_mass() { MOVING_SHARE_WHEN_ACCUMULATING } else { 1.0 };
        let max_live = (budget as f32 * share) as usize / self.per_active;
        let emitter = self.sim.emitter_mut();
        emitter.max_batch = Some(max_live.saturating_sub(live));
        let batch = if emitter.emits_at(f) { emitter.batch_size() } else { 0 };
        if self.sim.step_in_flight() {
            return Ok(());
        }
        let room = budget.saturating_sub((live + batch) * self.per_active);
        // The collided particles drawn: on the GPU's buffers, or the events kept here.
        let collided = if self.collided_on_gpu() { self.collided_drawn() } else { self.collided.len() };
        if collided <= room {
            return Ok(());
        }
        let keep = room.saturating_sub(budget / RECYCLE_SLACK_DIVISOR);
        #[cfg(feature = "gpu")]
        if self.collided_on_gpu() {
            self.sim.recycle_collided_on_gpu(collided - keep)?;
            self.recycled += (collided - keep) as u64;
            return Ok(());
        }
        let dropped: Vec<FreezeEvent> = self.collided.drain(..self.collided.len() - keep).collect();
        self.sim.release_collided(&dropped)?;
        self.recycled += dropped.len() as u64;
        self.composer.drop_oldest_collided(dropped.len());
        if let Some(p) = self.playback.as_mut() {
            p.drop_oldest_collided(dropped.len());
        }
        Ok(())
    }
}
