//! The live weather simulation in a Bevy app.
//!
//! Spawn a [`WeatherEffect`] (a preset handle, optionally the scene's splat cloud and its
//! collision mesh) and [`WeatherPlugin`] does the rest:
//!
//! 1. **build** (`Update`, [`WeatherSystems::Build`]): once the preset, scene and mesh
//!    assets are loaded, the scene is prepared ([`prepare_scene`]: ground plane, simulation
//!    box, stationary Gaussians — cached until the scene, mesh or up axis change) and a
//!    [`WeatherSimulation`] with its [`FrameComposer`] is built. `Time<Fixed>` is set to the
//!    preset's `frame_dt`, so one fixed tick is one simulated frame;
//! 2. **step** (`FixedUpdate`, [`WeatherSystems::Step`]): every effect simulates one frame
//!    per fixed tick, at most [`WeatherPlugin::max_steps_per_update`] per app update (a
//!    simulation slower than real time runs in slow motion instead of piling up ticks). An
//!    effect with a baked effect ([`WeatherEffect::baked`]) runs its networks' inference
//!    right after each step ([`crate::dynamics::BakedPlayback`] on the CPU, or
//!    [`crate::dynamics::GpuRecurrence`] when drawn in place), from the first frame on, as
//!    the paper renders;
//! 3. **publish** (`Update`, [`WeatherSystems::Publish`]): after a step, the composer's
//!    Gaussians go into the [`DynamicSplats`] of a child entity ([`WeatherParticles`]); the
//!    render side uploads them through change detection. [`WeatherStats`] on the effect
//!    entity reports live and collided particles, drawn Gaussians and the simulation's
//!    milliseconds per step.
//!
//! **On the GPU** ([`WeatherBackend`], feature `gpu`): the particles live in the GPU solver's
//! buffers from frame to frame. On Bevy's render device with the GPU sort, a run is also
//! *drawn in place* (a baked effect's recurrence then runs there too,
//! [`crate::dynamics::GpuRecurrence`]): look kernels write the moving weather into the
//! [`crate::plugin::GpuResidentSplats`] of the [`WeatherParticles`] child every frame, and
//! append each frame's collided Gaussians to those of a [`WeatherCollided`] child, which keep
//! the whole settled cover; the children's `DynamicSplats` stay empty, so no Gaussian is
//! uploaded or read back per frame (the stats end in "drawn in place"). Endless mode then
//! recycles the oldest collided Gaussians on the GPU, with their static mass. Such a run is
//! **stepped in the render world** (`render_step`; the stats end in
//! [`STEPPED_IN_RENDER_WORLD`]): the main world's fixed ticks only count, the render world
//! simulates the ticks owed in `Render` before the splats are laid out and draws exactly the
//! frame it collected last; with pipelined rendering the simulation's host work leaves the
//! main thread. Every GPU run keeps its frames in flight, an update's ticks submitting
//! theirs back to back, baked effects included ([`WeatherPlugin::overlap_gpu_frames`]).
//!
//! **Coordinates**: the scene's Gaussians, the mesh and the weather are in the effect
//! entity's local space (the scene's own coordinates); children inherit its `Transform`.
//! Without a scene, the weather falls in a unit box centred on the entity's origin with the
//! ground at y = 0 ([`DEFAULT_BOX_FRAME`]).
//!
//! **Hot reload**: a modified `.weather.ron` rebuilds the simulation with the new preset
//! (the prepared scene is kept). An edit that fails to load leaves the last good preset in
//! `Assets` and the effect running on it; the loader's error is logged and kept in
//! [`WeatherStats::last_error`] until a good edit loads.
//!
//! **Endless mode** ([`EndlessSettings`]): emission goes on past the preset's frame count
//! within a fixed budget of drawn Gaussians. Before each frame the batch is capped so the
//! moving particles' Gaussians (`per` = 1 + clones each) fill at most their share of the
//! budget ([`MOVING_SHARE_WHEN_ACCUMULATING`] when collided particles are drawn, all of it
//! otherwise) and, when
//! `per · (live + batch) + collided > budget`, the oldest collided particles are recycled
//! to `budget / `[`RECYCLE_SLACK_DIVISOR`] below what fits: dropped from the drawn set and
//! their static mass taken back out of the grid, so the pile they formed stops being an
//! obstacle. A frame can only lower the count (a freeze turns `per` moving Gaussians into at
//! most one collided one), so `drawn ≤ budget` after every frame. Without endless mode the
//! effect stops after the preset's `frames` and its last frame stays drawn.

mod mesh_asset;
mod publish;
mod render_step;
mod run;
mod step;
mod systems;

use bevy::prelude::*;

pub use mesh_asset::{CollisionMeshAsset, CollisionMeshLoader, CollisionMeshLoaderError};
pub use run::{MOVING_SHARE_WHEN_ACCUMULATING, RECYCLE_SLACK_DIVISOR};
pub use systems::{SCENE_REFRESH_FRAMES, STEPPED_IN_RENDER_WORLD};

use super::assets::{BakedWeather, SplatCloud, WeatherPreset};
use crate::scene::ground::UpAxis;
#[cfg(doc)]
use crate::{
    effects::compose::FrameComposer,
    effects::simulation::{WeatherSimulation, prepare_scene},
    plugin::DynamicSplats,
};

/// Drawn-Gaussian budget of [`EndlessSettings::default`]: a little below the 250k particles
/// of the reference's full 500-frame snowfall, a size the paper's renderer draws in real time.
pub const DEFAULT_PARTICLE_BUDGET: usize = 200_000;

/// The simulation frame of an effect without a scene (scene space = the unit simulation box
/// shifted so its ground, at box height [`crate::scene::frame::GROUND_HEIGHT`], is at y = 0
/// and its x/z centre at the origin): `(rotation, origin, scale, translation)` of
/// [`crate::scene::frame::SimFrame::from_parts`].
pub const DEFAULT_BOX_FRAME: (Quat, Vec3, f32, Vec3) =
    (Quat::IDENTITY, Vec3::ZERO, 1.0, Vec3::new(0.5, crate::scene::frame::GROUND_HEIGHT, 0.5));

/// A live weather effect on a scene.
#[derive(Component, Debug, Clone)]
#[require(Transform, Visibility, WeatherStats, WeatherEffectState)]
pub struct WeatherEffect {
    /// The effect (`.weather.ron`). Unused when `baked` is set: a baked effect brings its
    /// own preset.
    pub preset: Handle<WeatherPreset>,
    /// A baked effect (`.baked.ron` from `splat-weather bake`): its preset is simulated and
    /// its networks refine every frame right after the simulation step.
    pub baked: Option<Handle<BakedWeather>>,
    /// The scene's Gaussians: they give the ground plane and the simulation box, and those
    /// inside the mesh bounds are the stationary mass. `None`: an empty unit box.
    pub scene: Option<Handle<SplatCloud>>,
    /// The scene's collision mesh (scene space); `None`: only the ground plane collides.
    pub mesh: Option<Handle<CollisionMeshAsset>>,
    /// The scene's up axis when known (the ground fit finds it otherwise).
    pub up: Option<UpAxis>,
    /// Seed of the emitter (and of the clone offsets).
    pub seed: u64,
    /// Keep emitting past the preset's frames within a particle budget.
    pub endless: Option<EndlessSettings>,
    /// Factor on the preset's particles per batch (0 stops emission), applied live.
    pub intensity: f32,
    /// Wind added to every emitted particle's initial velocity, scene units per second,
    /// applied live (particles already in the air keep their velocity).
    pub wind: Vec3,
    /// Where the MPM substeps run (chosen when the effect is built; logged, and shown in
    /// [`WeatherStats::backend`]).
    pub backend: WeatherBackend,
    /// Also draw the scene: a child with the scene's [`SplatCloudInstance`](crate::plugin::SplatCloudInstance),
    /// plus, for an effect that wets or covers surfaces (rain, snow), the effect's
    /// [`SplatShading`](crate::plugin::SplatShading), with which the projection darkens and
    /// whitens the scene as it draws it. Leave it off when the scene is drawn by another
    /// entity (give that entity [`WeatherEffectState::shading`] to weather it).
    pub draw_scene: bool,
}

impl WeatherEffect {
    /// An effect with default settings: no scene or mesh, seed 0, finite, intensity 1, no wind.
    pub fn new(preset: Handle<WeatherPreset>) -> Self {
        Self {
            preset,
            baked: None,
            scene: None,
            mesh: None,
            up: None,
            seed: 0,
            endless: None,
            intensity: 1.0,
            wind: Vec3::ZERO,
            backend: WeatherBackend::Auto,
            draw_scene: false,
        }
    }
}

impl WeatherEffect {
    /// An effect playing a baked effect (its preset and networks), default settings otherwise.
    pub fn baked(baked: Handle<BakedWeather>) -> Self {
        Self { baked: Some(baked), ..Self::new(Handle::default()) }
    }
}

/// Where a [`WeatherEffect`]'s MPM substeps run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WeatherBackend {
    /// The GPU solver when a hardware adapter opens (the crate built with feature `gpu`),
    /// otherwise the CPU solver; a software adapter such as lavapipe is slower than the CPU
    /// solver and is not chosen.
    #[default]
    Auto,
    /// The CPU solver.
    Cpu,
    /// The GPU solver on any adapter, software ones included (the CPU solver, with a
    /// warning, when none opens).
    Gpu,
}

/// Endless mode's settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EndlessSettings {
    /// Most weather Gaussians drawn at once (moving particles, their clones and collided
    /// particles).
    pub particle_budget: usize,
}

impl Default for EndlessSettings {
    fn default() -> Self {
        Self { particle_budget: DEFAULT_PARTICLE_BUDGET }
    }
}

/// What a [`WeatherEffect`] is doing (on the effect entity).
#[derive(Component, Debug, Clone, Default, PartialEq)]
pub struct WeatherStats {
    /// Name of the preset running (empty before the first build).
    pub preset: String,
    /// The baked effect being played, as `steps, guidance` (None: physics only).
    pub baked: Option<String>,
    /// Whether a simulation is built and stepping.
    pub running: bool,
    /// A finite run has simulated all of its preset's frames.
    pub finished: bool,
    /// Times the simulation was (re)built: the first build, hot reloads, effect changes.
    pub builds: u32,
    /// Frames simulated since the last build.
    pub frame: u32,
    /// Particles moving now.
    pub live: usize,
    /// Particles that collided with a surface since the last build (drawn or recycled).
    pub collided_total: u64,
    /// Particles emitted since the last build.
    pub emitted: u64,
    /// Collided Gaussians drawn now.
    pub collided: usize,
    /// Collided particles recycled by endless mode since the last build.
    pub recycled: u64,
    /// Weather Gaussians drawn now: those of the [`WeatherParticles`] child (and of the
    /// [`WeatherCollided`] child when the weather is drawn on the GPU).
    pub particles_drawn: usize,
    /// Solver substeps of the last frame.
    pub substeps: u32,
    /// Where the MPM runs: `CPU`, or `GPU: <adapter>`, with the reason of an automatic choice.
    pub backend: String,
    /// Wall-clock milliseconds the app spent on the last simulated frame: the whole frame on
    /// the CPU; for overlapped GPU frames ([`WeatherSettings::overlap_gpu_frames`]), the tick
    /// that collected it and submitted the next (a wait included, if there was one).
    pub sim_ms: f32,
    /// Exponential moving average of `sim_ms` (weight [`SIM_MS_SMOOTHING`] on the newest).
    pub sim_ms_mean: f32,
    /// Fixed ticks skipped because the frame in flight, submitted in an earlier app update,
    /// was still on the device (overlapped GPU frames): the weather then runs slower than real
    /// time instead of the app waiting on the device.
    pub busy_ticks: u64,
    /// Times the app blocked on the device in the weather's ticks: reads that found the
    /// device still at work (the frame's status without overlapping; with it, only a frame
    /// the tick itself submitted that could not stay in flight, and the reads of a buffer
    /// growth). Another effect on the same device in the same tick is not counted here.
    pub device_waits: u64,
    /// GPU frames submitted and not yet collected after the last tick (overlapped frames:
    /// the ticks of one app update submit their frames back to back when the run allows it,
    /// and the next update collects them).
    pub frames_in_flight: usize,
    /// The last error: a preset edit that failed to load (the effect keeps its last good
    /// preset), a scene that could not be prepared, a solver failure. Cleared by the next
    /// successful build.
    pub last_error: Option<String>,
}

/// Weight of the newest frame in [`WeatherStats::sim_ms_mean`] (≈ a 10-frame average).
pub const SIM_MS_SMOOTHING: f32 = 0.1;

/// Marks the child entity whose [`DynamicSplats`] hold an effect's weather Gaussians.
#[derive(Component, Debug, Clone, Copy, Default)]
pub struct WeatherParticles;

/// Marks the child entity whose [`crate::plugin::GpuResidentSplats`] draw an effect's collided
/// weather when it runs and draws on the GPU (the settled snow and sand, written there by a
/// kernel; [`WeatherParticles`] then holds the moving weather's resident splats).
#[derive(Component, Debug, Clone, Copy, Default)]
pub struct WeatherCollided;

/// Marks the child entity that draws an effect's scene (with [`WeatherEffect::draw_scene`]).
#[derive(Component, Debug, Clone, Copy, Default)]
pub struct WeatherScene;

/// The running simulation of an effect (internal; read [`WeatherStats`]).
#[derive(Component, Default)]
pub struct WeatherEffectState(systems::EffectState);

impl WeatherEffectState {
    /// The surface shading of the effect's weather so far (wetness, snow cover), for an app
    /// that draws the scene with an entity of its own: put it there as a
    /// [`SplatShading`](crate::plugin::SplatShading). `None` before the run is built or for
    /// effects that change no colours (sand, fog). The grids of a run drawn on the GPU are
    /// read back from the device, and a run stepped in the render world is waited for while
    /// the render world steps it: call it when the shading is wanted (every
    /// [`SCENE_REFRESH_FRAMES`] frames is what the effect's own scene child gets), not every
    /// update.
    pub fn shading(&self) -> Option<crate::effects::shading::SurfaceShading> {
        self.0.shading()
    }
}

/// System sets of the live weather, to order other systems against.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum WeatherSystems {
    /// `Update`: reacts to effect and asset changes, builds simulations.
    Build,
    /// `FixedUpdate`: simulates one frame per effect.
    Step,
    /// `Update`, after `Build`: writes the new Gaussians into the children.
    Publish,
}

/// The live weather: [`CollisionMeshAsset`] and its loader, and the [`WeatherEffect`] systems.
#[derive(Debug, Clone)]
pub struct WeatherPlugin {
    /// Most simulated frames per app update (per rendered frame). At the presets' 4 ms
    /// frames, 4 keeps a 60 fps app in real time when a frame simulates in under ~4 ms;
    /// slower simulations run in slow motion.
    pub max_steps_per_update: u32,
    /// Set `Time<Fixed>`'s timestep to the preset's `frame_dt` when an effect is built.
    pub drive_fixed_timestep: bool,
    /// Keep GPU frames in flight: a fixed tick submits its frame and the next update's first
    /// tick collects what the last update submitted, so the device simulates while the app
    /// goes on; the ticks of one update submit their frames back to back where the run allows
    /// it (`step::tick`: no moving particles read back; a baked recurrence follows each frame
    /// on the device), else each tick
    /// collects the last one's. Frames the device has not finished by the next update skip
    /// the tick instead of stalling the app ([`WeatherStats::busy_ticks`]). What is drawn is
    /// the last frame collected, one update behind the frames in flight. Off: every tick
    /// submits its frame and waits for it. CPU runs are never overlapped.
    pub overlap_gpu_frames: bool,
    /// Step runs drawn in place on Bevy's render device in the render world (`render_step`;
    /// read when an effect is built). Off: in the main world's `FixedUpdate`, like every
    /// other run.
    pub step_in_render_world: bool,
}

impl Default for WeatherPlugin {
    fn default() -> Self {
        Self {
            max_steps_per_update: 4,
            drive_fixed_timestep: true,
            overlap_gpu_frames: true,
            step_in_render_world: true,
        }
    }
}

/// [`WeatherPlugin`]'s settings, as a resource (may be changed at run time).
#[derive(Resource, Debug, Clone)]
pub struct WeatherSettings {
    /// See [`WeatherPlugin::max_steps_per_update`].
    pub max_steps_per_update: u32,
    /// See [`WeatherPlugin::drive_fixed_timestep`].
    pub drive_fixed_timestep: bool,
    /// See [`WeatherPlugin::overlap_gpu_frames`].
    pub overlap_gpu_frames: bool,
    /// See [`WeatherPlugin::step_in_render_world`].
    pub step_in_render_world: bool,
}

impl Plugin for WeatherPlugin {
    fn build(&self, app: &mut App) {
        app.init_asset::<CollisionMeshAsset>()
            .register_asset_loader(CollisionMeshLoader)
            .insert_resource(WeatherSettings {
                max_steps_per_update: self.max_steps_per_update,
                drive_fixed_timestep: self.drive_fixed_timestep,
                overlap_gpu_frames: self.overlap_gpu_frames,
                step_in_render_world: self.step_in_render_world,
            })
            .init_resource::<step::StepsThisUpdate>()
            .configure_sets(Update, WeatherSystems::Publish.after(WeatherSystems::Build))
            .add_systems(First, step::reset_step_count)
            .add_systems(Update, (systems::track_changes, systems::build_effects).chain().in_set(WeatherSystems::Build))
            .add_systems(FixedUpdate, step::step_effects.in_set(WeatherSystems::Step))
            .add_systems(Update, publish::publish.in_set(WeatherSystems::Publish));
    }

    /// With a renderer, the runs drawn in place on its device are stepped in the render world
    /// (`render_step`).
    fn finish(&self, app: &mut App) {
        use bevy::render::{ExtractSchedule, Render, RenderApp, RenderSystems};
        let Some(render_app) = app.get_sub_app_mut(RenderApp) else { return };
        render_app
            .init_resource::<render_step::RenderRuns>()
            .add_systems(ExtractSchedule, render_step::extract_render_runs)
            .add_systems(Render, render_step::step_render_runs.in_set(RenderSystems::PrepareAssets));
        app.insert_resource(systems::RenderStepping);
    }
}
