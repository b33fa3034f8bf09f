//! The ECS side of [`WeatherEffect`]: change tracking, building, fixed-tick stepping and
//! publishing into the children's splats (see the module notes of `plugin::weather`).

use std::time::Duration;

use bevy::asset::{AssetLoadError, AssetLoadFailedEvent, LoadState, UntypedAssetId};
use bevy::ecs::system::SystemParam;
use bevy::prelude::*;

use super::publish::resident_shading;
use super::render_step::RenderStepped;
use super::run::WeatherRun;
use super::{
    CollisionMeshAsset, CollisionMeshLoaderError, DEFAULT_BOX_FRAME, WeatherBackend, WeatherEffect, WeatherEffectState,
    WeatherParticles, WeatherSettings, WeatherStats,
};
use crate::effects::simulation::{SimulationSetup, WETNESS_SNAPSHOT_INTERVAL, prepare_scene};
use crate::effects::volume::Footprint;
use crate::mesh::CollisionMesh;
use crate::plugin::{
    BakedLoaderError, BakedWeather, DynamicSplats, PresetLoaderError, SplatCloud, SplatLoaderError, WeatherPreset,
};
use crate::scene::frame::SimFrame;
use crate::scene::ground::{GroundOptions, SceneError, UpAxis};
use crate::splat::GaussianCloud;

/// The surface shading of a wetting or snowing effect's scene (its grids) is re-sent every
/// this many simulated frames: the wetness changes slowly (it is snapshotted at the same
/// interval). The scene itself is never re-uploaded: the projection shades it as it draws.
pub const SCENE_REFRESH_FRAMES: u32 = WETNESS_SNAPSHOT_INTERVAL;

/// What a run was built from; a change of any of it rebuilds.
#[derive(Debug, Clone, PartialEq)]
struct BuildKey {
    preset: AssetId<WeatherPreset>,
    baked: Option<AssetId<BakedWeather>>,
    scene: SceneKey,
    seed: u64,
    budget: Option<usize>,
    backend: WeatherBackend,
}

/// What the prepared scene depends on.
#[derive(Debug, Clone, Copy, PartialEq)]
struct SceneKey {
    scene: Option<AssetId<SplatCloud>>,
    mesh: Option<AssetId<CollisionMeshAsset>>,
    up: Option<UpAxis>,
}

impl BuildKey {
    fn of(effect: &WeatherEffect) -> Self {
        Self {
            preset: effect.preset.id(),
            baked: effect.baked.as_ref().map(Handle::id),
            scene: SceneKey {
                scene: effect.scene.as_ref().map(Handle::id),
                mesh: effect.mesh.as_ref().map(Handle::id),
                up: effect.up,
            },
            seed: effect.seed,
            budget: effect.endless.map(|e| e.particle_budget),
            backend: effect.backend,
        }
    }
}

/// How the scene child draws the scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum SceneDraw {
    /// The asset as it is.
    Instance,
    /// The asset with the effect's surface shading (effects that wet or cover the scene).
    Weathered,
}

/// A scene made ready for simulation (cached across preset changes).
struct Prepared {
    key: SceneKey,
    frame: SimFrame,
    stationary: Vec<Vec3>,
    footprint: Option<Footprint>,
    mesh: Option<CollisionMesh>,
}

/// The internal state behind [`WeatherEffectState`].
#[derive(Default)]
pub(super) struct EffectState {
    /// The run, stepped in the main world's `FixedUpdate`.
    pub(super) run: Option<WeatherRun>,
    /// Or the run shared with the render world, which steps it (drawn in place on Bevy's
    /// render device, `super::render_step`).
    pub(super) render: Option<RenderStepped>,
    /// Key of the run, or of the build that failed (not retried until something changes).
    built: Option<BuildKey>,
    prepared: Option<Prepared>,
    /// The preset asset changed (hot reload): build again.
    pub(super) rebuild: bool,
    /// The scene or mesh asset changed: prepare and build again.
    pub(super) reprepare: bool,
    pub(super) particles: Option<Entity>,
    /// The child that draws the collided weather from the GPU (a run drawn on the GPU).
    pub(super) collided_child: Option<Entity>,
    pub(super) scene_child: Option<(Entity, SceneDraw)>,
    /// Stepped (or built) since the last publish.
    pub(super) fresh: bool,
    /// Frame at which the scene's surface shading was last written.
    pub(super) scene_frame: Option<u32>,
    /// Whether the scene child is shaded from the GPU frames' own grids
    /// ([`crate::plugin::GpuResidentShading`], given once per run).
    pub(super) scene_on_gpu: bool,
    /// The app update in which the run's frame in flight was submitted (overlapped GPU frames).
    pub(super) submitted_in: Option<u64>,
}

impl EffectState {
    /// See [`super::WeatherEffectState::shading`].
    pub(super) fn shading(&self) -> Option<crate::effects::shading::SurfaceShading> {
        if let Some(r) = &self.render {
            return r.facts().changes_scene.then(|| r.with_run(WeatherRun::shading));
        }
        self.run.as_ref().filter(|r| r.changes_scene()).map(WeatherRun::shading)
    }

    /// Whether a run is built (and has not failed).
    pub(super) fn running(&self) -> bool {
        self.run.is_some() || self.render.is_some()
    }

    /// Whether the run changes the scene's colours (rain's wetness, snow's cover).
    pub(super) fn changes_scene(&self) -> bool {
        match (&self.render, &self.run) {
            (Some(r), _) => r.facts().changes_scene,
            (None, Some(run)) => run.changes_scene(),
            (None, None) => false,
        }
    }

    /// The buffer of the surface grids the run's GPU frames deposit in place, if they do.
    pub(super) fn resident_shading_values(&self) -> Option<bevy::render::render_resource::Buffer> {
        match (&self.render, &self.run) {
            (Some(r), _) => r.facts().shading_values.clone(),
            (None, Some(run)) => resident_shading(run),
            (None, None) => None,
        }
    }

    /// The run's surface shading now (`None` without a run, or while the render world is
    /// stepping a shared one: asked again at the next publish).
    pub(super) fn current_shading(&self) -> Option<crate::effects::shading::SurfaceShading> {
        match (&self.render, &self.run) {
            (Some(r), _) => r.try_with_run(WeatherRun::shading),
            (None, Some(run)) => Some(run.shading()),
            (None, None) => None,
        }
    }
}

/// The asset messages [`track_changes`] reacts to.
#[derive(SystemParam)]
pub(super) struct AssetMessages<'w, 's> {
    presets: MessageReader<'w, 's, AssetEvent<WeatherPreset>>,
    preset_failures: MessageReader<'w, 's, AssetLoadFailedEvent<WeatherPreset>>,
    baked: MessageReader<'w, 's, AssetEvent<BakedWeather>>,
    baked_failures: MessageReader<'w, 's, AssetLoadFailedEvent<BakedWeather>>,
    scenes: MessageReader<'w, 's, AssetEvent<SplatCloud>>,
    scene_failures: MessageReader<'w, 's, AssetLoadFailedEvent<SplatCloud>>,
    meshes: MessageReader<'w, 's, AssetEvent<CollisionMeshAsset>>,
    mesh_failures: MessageReader<'w, 's, AssetLoadFailedEvent<CollisionMeshAsset>>,
}

/// Marks effects for rebuilding on asset changes, surfaces load failures, and cleans up
/// after removed effects.
pub(super) fn track_changes(
    mut commands: Commands,
    mut effects: Query<(Entity, &WeatherEffect, &mut WeatherEffectState, &mut WeatherStats)>,
    mut messages: AssetMessages,
    mut removed: RemovedComponents<WeatherEffect>,
    orphans: Query<&WeatherEffectState, Without<WeatherEffect>>,
) {
    let AssetMessages {
        presets,
        preset_failures,
        baked,
        baked_failures,
        scenes,
        scene_failures,
        meshes,
        mesh_failures,
    } = &mut messages;
    for event in presets.read() {
        if let AssetEvent::Modified { id } = event {
            effects.iter_mut().filter(|(_, e, ..)| e.preset.id() == *id).for_each(|(.., mut s, _)| s.0.rebuild = true);
        }
    }
    for event in baked.read() {
        if let AssetEvent::Modified { id } = event {
            let uses = |e: &WeatherEffect| e.baked.as_ref().is_some_and(|h| h.id() == *id);
            effects.iter_mut().filter(|(_, e, ..)| uses(e)).for_each(|(.., mut s, _)| s.0.rebuild = true);
        }
    }
    for failure in baked_failures.read() {
        let uses = |e: &WeatherEffect| e.baked.as_ref().is_some_and(|h| h.id() == failure.id);
        for (entity, _, state, mut stats) in effects.iter_mut().filter(|(_, e, ..)| uses(e)) {
            let keeps = if state.0.running() { "; it keeps running with the last good one" } else { "" };
            let message = describe_load_error(&failure.error);
            warn!("weather effect {entity}: baked effect failed to load{keeps}: {message}");
            stats.last_error = Some(message);
        }
    }
    for event in scenes.read() {
        if let AssetEvent::Modified { id } = event {
            let uses = |e: &WeatherEffect| e.scene.as_ref().is_some_and(|h| h.id() == *id);
            effects.iter_mut().filter(|(_, e, ..)| uses(e)).for_each(|(.., mut s, _)| s.0.reprepare = true);
        }
    }
    for event in meshes.read() {
        if let AssetEvent::Modified { id } = event {
            let uses = |e: &WeatherEffect| e.mesh.as_ref().is_some_and(|h| h.id() == *id);
            effects.iter_mut().filter(|(_, e, ..)| uses(e)).for_each(|(.., mut s, _)| s.0.reprepare = true);
        }
    }
    for failure in preset_failures.read() {
        for (entity, _, state, mut stats) in effects.iter_mut().filter(|(_, e, ..)| e.preset.id() == failure.id) {
            let keeps = if state.0.running() { "; it keeps running with the last good preset" } else { "" };
            let message = describe_load_error(&failure.error);
            warn!("weather effect {entity}: preset failed to load{keeps}: {message}");
            stats.last_error = Some(message);
        }
    }
    let scene_or_mesh_failures = scene_failures
        .read()
        .map(|f| (f.id.untyped(), describe_load_error(&f.error)))
        .chain(mesh_failures.read().map(|f| (f.id.untyped(), describe_load_error(&f.error))));
    for (id, error) in scene_or_mesh_failures {
        for (entity, effect, _, mut stats) in effects.iter_mut() {
            let scene = effect.scene.as_ref().is_some_and(|h| h.id().untyped() == id);
            let mesh = effect.mesh.as_ref().is_some_and(|h| h.id().untyped() == id);
            if scene || mesh {
                warn!("weather effect {entity}: {error}");
                stats.last_error = Some(error.clone());
            }
        }
    }
    for entity in removed.read() {
        let Ok(state) = orphans.get(entity) else { continue };
        let s = &state.0;
        let children = s.particles.into_iter().chain(s.collided_child).chain(s.scene_child.map(|(e, _)| e));
        for child in children {
            if let Ok(mut c) = commands.get_entity(child) {
                c.try_despawn();
            }
        }
        if let Ok(mut e) = commands.get_entity(entity) {
            e.try_remove::<WeatherEffectState>();
        }
    }
}

/// The message of a failed load: our loaders' own errors (which name the file, field and
/// problem) without Bevy's wrapping and backtrace; other failures as Bevy words them.
fn describe_load_error(error: &AssetLoadError) -> String {
    if let AssetLoadError::AssetLoaderError(e) = error {
        let inner = e.error();
        let ours = (inner.downcast_ref::<PresetLoaderError>().map(ToString::to_string))
            .or_else(|| inner.downcast_ref::<BakedLoaderError>().map(ToString::to_string))
            .or_else(|| inner.downcast_ref::<SplatLoaderError>().map(ToString::to_string))
            .or_else(|| inner.downcast_ref::<CollisionMeshLoaderError>().map(ToString::to_string));
        if let Some(message) = ours {
            return message;
        }
    }
    error.to_string()
}

/// The assets an effect is built from.
#[derive(SystemParam)]
pub(super) struct EffectAssets<'w> {
    presets: Res<'w, Assets<WeatherPreset>>,
    baked: Res<'w, Assets<BakedWeather>>,
    scenes: Res<'w, Assets<SplatCloud>>,
    meshes: Res<'w, Assets<CollisionMeshAsset>>,
    server: Res<'w, AssetServer>,
}

/// Records in `stats` why the asset `id` an effect waits for failed to load, if it did. The
/// failure message reaches `track_changes` only once, so an effect spawned after it (or
/// given the handle later) learns of it here.
fn report_failed_load(entity: Entity, server: &AssetServer, id: UntypedAssetId, stats: &mut WeatherStats) {
    if let Some(LoadState::Failed(error)) = server.get_load_state(id) {
        let message = describe_load_error(&error);
        if stats.last_error.as_ref() != Some(&message) {
            warn!("weather effect {entity}: {message}");
            stats.last_error = Some(message);
        }
    }
}

/// Builds (or rebuilds) the simulation of every effect whose inputs changed and are loaded.
pub(super) fn build_effects(
    mut commands: Commands,
    settings: Res<WeatherSettings>,
    mut fixed: ResMut<Time<Fixed>>,
    assets: EffectAssets,
    mut effects: Query<(Entity, &WeatherEffect, &mut WeatherEffectState, &mut WeatherStats)>,
    mut gpu: Local<GpuSlot>,
    bevy_device: BevyDevice,
) {
    let EffectAssets { presets, baked, scenes, meshes, server } = &assets;
    for (entity, effect, mut state, mut stats) in &mut effects {
        let state = &mut state.0;
        let key = BuildKey::of(effect);
        if state.built.as_ref() == Some(&key) && !state.rebuild && !state.reprepare {
            continue;
        }
        // Wait for every asset; one that failed says why in the stats.
        let mut waiting = |id: UntypedAssetId| report_failed_load(entity, server, id, &mut stats);
        let baked_effect = match &effect.baked {
            Some(h) => match baked.get(h) {
                Some(b) => Some(&b.0),
                None => {
                    waiting(h.id().untyped());
                    continue;
                }
            },
            None => None,
        };
        let preset = match baked_effect {
            Some(b) => &b.preset,
            None => match presets.get(&effect.preset) {
                Some(p) => &p.0,
                None => {
                    waiting(effect.preset.id().untyped());
                    continue;
                }
            },
        };
        let scene = match &effect.scene {
            Some(h) => match scenes.get(h) {
                Some(s) => Some(s),
                None => {
                    waiting(h.id().untyped());
                    continue;
                }
            },
            None => None,
        };
        let mesh = match &effect.mesh {
            Some(h) => match meshes.get(h) {
                Some(m) => Some(&m.0),
                None => {
                    waiting(h.id().untyped());
                    continue;
                }
            },
            None => None,
        };
        state.rebuild = false;
        if std::mem::take(&mut state.reprepare) || state.prepared.as_ref().is_none_or(|p| p.key != key.scene) {
            state.prepared = match prepare(key.scene, scene, mesh, effect.up) {
                Ok(p) => Some(p),
                Err(e) => {
                    fail(entity, state, &mut stats, key, format!("cannot prepare the scene: {e}"));
                    continue;
                }
            };
        }
        let Some(prepared) = &state.prepared else { continue };
        if let (Some(b), Some(scene)) = (baked_effect, scene) {
            let hash = crate::hash::hex(scene.cloud.content_hash());
            if hash != b.metadata.scene_hash {
                warn!(
                    "weather effect {entity}: the baked effect was baked on another scene (content hash {}, this one {hash}); \
                     playing it anyway",
                    b.metadata.scene_hash
                );
            }
        }
        let setup = SimulationSetup {
            preset,
            frame: prepared.frame,
            stationary: &prepared.stationary,
            mesh: prepared.mesh.clone(),
            footprint: prepared.footprint.clone(),
            seed: effect.seed,
        };
        match WeatherRun::new(setup, key.budget, baked_effect.map(|b| b.dynamics.clone())) {
            Ok(mut run) => {
                let backend = choose_backend(entity, effect.backend, &mut gpu, &bevy_device, &mut run);
                info!(
                    "weather effect {entity}: {} on a {}³ grid, {} stationary Gaussians{}",
                    preset.name,
                    preset.grid_resolution,
                    prepared.stationary.len(),
                    key.budget.map(|b| format!(", endless within {b} Gaussians")).unwrap_or_default()
                );
                if settings.drive_fixed_timestep && preset.frame_dt.is_finite() && preset.frame_dt > 0.0 {
                    fixed.set_timestep(Duration::from_secs_f32(preset.frame_dt));
                }
                *stats = WeatherStats {
                    preset: preset.name.clone(),
                    baked: baked_effect.map(|b| format!("{} steps, {}", b.metadata.steps, b.metadata.guidance)),
                    running: true,
                    backend,
                    builds: stats.builds + 1,
                    particles_drawn: stats.particles_drawn,
                    ..WeatherStats::default()
                };
                // Drawn in place on Bevy's device, the render world steps it.
                if settings.step_in_render_world && bevy_device.steps_in_render_world() && run.draws_on_gpu() {
                    stats.backend.push_str(STEPPED_IN_RENDER_WORLD);
                    state.render = Some(RenderStepped::new(run));
                    state.run = None;
                } else {
                    state.run = Some(run);
                    state.render = None;
                }
                state.submitted_in = None;
                state.built = Some(key);
                state.fresh = true;
                state.scene_frame = None;
                state.scene_on_gpu = false;
                if state.particles.is_none() {
                    state.particles = Some(commands.spawn(particles_child(entity, default())).id());
                }
            }
            Err(e) => fail(entity, state, &mut stats, key, format!("cannot build the simulation: {e}")),
        }
    }
}

/// The GPU device the effects share, taken on first need: Bevy's render device when the app
/// renders, else a headless device of its own (`Err` inside: none opened). The text says which.
#[derive(Default)]
pub(super) struct GpuSlot {
    #[cfg(feature = "gpu")]
    opened: Option<Result<(std::sync::Arc<crate::sim::gpu::GpuContext>, &'static str), String>>,
}

/// How [`WeatherStats::backend`] ends for a run stepped in the render world.
pub const STEPPED_IN_RENDER_WORLD: &str = ", stepped in the render world";

/// Marks an app whose render world steps the runs drawn in place on its device
/// ([`super::WeatherPlugin`] adds it when the app renders).
#[derive(Resource, Debug, Clone, Copy)]
pub(super) struct RenderStepping;

/// Bevy's render device, when the app has a renderer (its main world holds these too).
#[derive(SystemParam)]
pub(super) struct BevyDevice<'w> {
    /// Present when the render world steps the runs drawn on its device.
    stepping: Option<Res<'w, RenderStepping>>,
    #[cfg(feature = "gpu")]
    device: Option<Res<'w, bevy::render::renderer::RenderDevice>>,
    #[cfg(feature = "gpu")]
    queue: Option<Res<'w, bevy::render::renderer::RenderQueue>>,
    #[cfg(feature = "gpu")]
    info: Option<Res<'w, bevy::render::renderer::RenderAdapterInfo>>,
    /// The renderer's settings: the GPU weather is drawn in place with the GPU sort only.
    #[cfg(feature = "gpu")]
    settings: Option<Res<'w, crate::plugin::render::SplatRenderSettings>>,
    #[cfg(not(feature = "gpu"))]
    _none: std::marker::PhantomData<&'w ()>,
}

impl BevyDevice<'_> {
    /// Whether a run drawn in place on Bevy's device is stepped in the render world.
    fn steps_in_render_world(&self) -> bool {
        self.stepping.is_some()
    }

    /// A solver context on Bevy's render device, if the app has one.
    #[cfg(feature = "gpu")]
    fn context(&self) -> Option<crate::sim::gpu::GpuContext> {
        let (device, queue, info) = (self.device.as_ref()?, self.queue.as_ref()?, self.info.as_ref()?);
        let queue: &wgpu::Queue = &queue.0;
        Some(crate::sim::gpu::GpuContext::from_device(device.wgpu_device().clone(), queue.clone(), &info.0))
    }
}

/// Where a [`GpuSlot`]'s device came from, for the log and the stats.
#[cfg(feature = "gpu")]
const ON_BEVY_DEVICE: &str = "Bevy's render device";
#[cfg(feature = "gpu")]
const ON_OWN_DEVICE: &str = "its own headless device";

/// Moves `run` onto the GPU when `wanted` asks for it and a suitable adapter opens; returns
/// the [`WeatherStats::backend`] text and logs the choice with its reason.
fn choose_backend(
    entity: Entity,
    wanted: WeatherBackend,
    slot: &mut GpuSlot,
    bevy: &BevyDevice,
    run: &mut WeatherRun,
) -> String {
    if wanted == WeatherBackend::Cpu {
        return "CPU".to_string();
    }
    #[cfg(feature = "gpu")]
    {
        let opened = slot.opened.get_or_insert_with(|| match bevy.context() {
            Some(ctx) => Ok((std::sync::Arc::new(ctx), ON_BEVY_DEVICE)),
            None => crate::sim::gpu::GpuContext::headless()
                .map(|c| (std::sync::Arc::new(c), ON_OWN_DEVICE))
                .map_err(|e| e.to_string()),
        });
        let chosen = match opened {
            Err(e) => Err(format!("no GPU: {e}")),
            Ok((ctx, _)) if wanted == WeatherBackend::Auto && ctx.software => {
                Err(format!("{} is a software adapter, slower than the CPU solver", ctx.adapter))
            }
            Ok((ctx, on)) => run.use_gpu(ctx.clone()).map_err(|e| e.to_string()).map(|()| {
                // On Bevy's device the look kernel's buffers are the renderer's to bind.
                let gpu_sort = bevy.settings.as_ref().is_none_or(|s| s.sort == crate::plugin::render::SortMode::Gpu);
                // On a device of its own the weather is read back to be drawn: no reason given.
                let drawn = if *on != ON_BEVY_DEVICE {
                    None
                } else if !gpu_sort {
                    Some(Err("the splats are sorted on the CPU".to_string()))
                } else {
                    Some(run.draw_on_gpu())
                };
                match drawn {
                    None => format!("{}, {on}", ctx.adapter),
                    Some(Ok(())) => format!("{}, {on}, drawn in place", ctx.adapter),
                    Some(Err(why)) => format!("{}, {on}, read back: {why}", ctx.adapter),
                }
            }),
        };
        match chosen {
            Ok(adapter) => {
                info!("weather effect {entity}: MPM on the GPU ({adapter})");
                format!("GPU: {adapter}")
            }
            Err(why) => {
                if wanted == WeatherBackend::Gpu {
                    warn!("weather effect {entity}: GPU backend asked for, running on the CPU: {why}");
                } else {
                    info!("weather effect {entity}: MPM on the CPU ({why})");
                }
                format!("CPU ({why})")
            }
        }
    }
    #[cfg(not(feature = "gpu"))]
    {
        let _ = (slot, bevy, run);
        let why = "built without the `gpu` feature";
        if wanted == WeatherBackend::Gpu {
            warn!("weather effect {entity}: GPU backend asked for, running on the CPU: {why}");
        }
        format!("CPU ({why})")
    }
}

/// Records a failed build: no run until the effect or its assets change.
fn fail(entity: Entity, state: &mut EffectState, stats: &mut WeatherStats, key: BuildKey, message: String) {
    error!("weather effect {entity}: {message}");
    state.run = None;
    state.render = None;
    state.submitted_in = None;
    state.built = Some(key);
    stats.running = false;
    stats.last_error = Some(message);
}

/// The simulation frame and stationary Gaussians of a scene (ground fit, box, the Gaussians
/// inside the mesh bounds); without a scene, the unit box of [`DEFAULT_BOX_FRAME`] with the
/// mesh (if any) as it is.
fn prepare(
    key: SceneKey,
    scene: Option<&SplatCloud>,
    mesh: Option<&CollisionMesh>,
    up: Option<UpAxis>,
) -> Result<Prepared, SceneError> {
    let (frame, stationary, footprint) = match scene {
        Some(scene) => {
            let p = prepare_scene(&scene.cloud, mesh, &GroundOptions { up, ..GroundOptions::default() })?;
            (p.frame, p.stationary, p.footprint)
        }
        None => {
            let (rotation, origin, scale, translation) = DEFAULT_BOX_FRAME;
            (SimFrame::from_parts(rotation, origin, scale, translation)?, Vec::new(), None)
        }
    };
    Ok(Prepared { key, frame, stationary, footprint, mesh: mesh.cloned() })
}

/// The components of an effect's particles child.
pub(super) fn particles_child(parent: Entity, cloud: GaussianCloud) -> impl Bundle {
    (Name::new("weather particles"), WeatherParticles, DynamicSplats { cloud }, ChildOf(parent))
}
