//! Publishing (`Update`, after the build): the newest Gaussians into the effect's children,
//! and the scene child kept in step with `draw_scene` and the effect's surface shading. A run
//! stepped in the main world is read directly; one stepped in the render world
//! (`super::render_step`) through the report the render world leaves after its ticks.

use bevy::prelude::*;

use super::render_step::Report;
use super::run::WeatherRun;
use super::systems::{EffectState, SceneDraw, particles_child};
use super::{SCENE_REFRESH_FRAMES, WeatherCollided, WeatherEffect, WeatherEffectState, WeatherScene, WeatherStats};
use crate::plugin::{DynamicSplats, GpuResidentShading, GpuResidentSplats, SplatCloudInstance, SplatShading};
use crate::splat::GaussianCloud;

/// Which of a GPU-drawn run's resident clouds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Resident {
    /// The moving weather, written each frame.
    Moving,
    /// Every collided Gaussian so far.
    Collided,
}

/// A resident cloud of a run that draws on the GPU, for a child; `None` when it has none.
#[cfg(feature = "gpu")]
pub(super) fn resident_splats(run: &WeatherRun, which: Resident) -> Option<GpuResidentSplats> {
    let splats = match which {
        Resident::Moving => run.gpu_splats(),
        Resident::Collided => run.gpu_collided_splats(),
    };
    splats.map(|s| GpuResidentSplats {
        gaussians: s.gaussians.clone().into(),
        sh: s.sh.clone().into(),
        count: u32::try_from(s.len).unwrap_or(u32::MAX),
        sh_degree: 0,
    })
}

/// Without the GPU solver nothing is drawn in place.
#[cfg(not(feature = "gpu"))]
pub(super) fn resident_splats(_: &WeatherRun, _: Resident) -> Option<GpuResidentSplats> {
    None
}

/// The values of the surface grids a run drawn on the GPU deposits there, for the scene child.
#[cfg(feature = "gpu")]
pub(super) fn resident_shading(run: &WeatherRun) -> Option<bevy::render::render_resource::Buffer> {
    run.gpu_shading().map(|b| b.clone().into())
}

/// Without the GPU solver the grids are uploaded from the CPU.
#[cfg(not(feature = "gpu"))]
pub(super) fn resident_shading(_: &WeatherRun) -> Option<bevy::render::render_resource::Buffer> {
    None
}

/// Puts a resident cloud on `child`, or takes it off; counts what it draws.
fn publish_resident(
    commands: &mut Commands,
    child: Entity,
    resident: Option<GpuResidentSplats>,
    stats: &mut WeatherStats,
) {
    let Ok(mut c) = commands.get_entity(child) else { return };
    match resident {
        Some(r) => {
            stats.particles_drawn += r.count as usize;
            c.insert(r);
        }
        None => {
            c.remove::<GpuResidentSplats>();
        }
    }
}

/// The collided child of a run drawn on the GPU: spawned when missing, despawned when the
/// run no longer draws there.
fn collided_child(commands: &mut Commands, parent: Entity, slot: &mut Option<Entity>, wanted: bool) -> Option<Entity> {
    if !wanted {
        if let Some(old) = slot.take()
            && let Ok(mut c) = commands.get_entity(old)
        {
            c.try_despawn();
        }
        return None;
    }
    if let Some(c) = *slot
        && commands.get_entity(c).is_ok()
    {
        return Some(c);
    }
    let c = commands.spawn((Name::new("weather collided"), WeatherCollided, ChildOf(parent))).id();
    *slot = Some(c);
    Some(c)
}

/// The particles child of `parent`, its CPU cloud set to `cloud` (left as it is when `None`
/// or when both are empty, so a cloud drawn on the GPU is never written again); spawned
/// again when it was despawned or lost its splats.
fn particles(
    commands: &mut Commands,
    parent: Entity,
    slot: &mut Option<Entity>,
    splats: &mut Query<&mut DynamicSplats>,
    cloud: GaussianCloud,
) -> Entity {
    match slot.map(|c| splats.get_mut(c).map(|s| (c, s))) {
        Some(Ok((c, mut s))) => {
            if !(cloud.is_empty() && s.cloud.is_empty()) {
                s.cloud = cloud;
            }
            c
        }
        _ => {
            if let Some(old) = *slot
                && let Ok(mut c) = commands.get_entity(old)
            {
                c.try_despawn();
            }
            let c = commands.spawn(particles_child(parent, cloud)).id();
            *slot = Some(c);
            c
        }
    }
}

/// Writes the newest Gaussians into the effect's children (and keeps the scene child in
/// step with `draw_scene` and the effect's wetness).
pub(super) fn publish(
    mut commands: Commands,
    mut effects: Query<(Entity, &WeatherEffect, &mut WeatherEffectState, &mut WeatherStats)>,
    mut splats: Query<&mut DynamicSplats>,
) {
    for (entity, effect, mut state, mut stats) in &mut effects {
        let state = &mut state.0;
        if let Some(shared) = &state.render {
            let report = shared.take_report();
            publish_report(&mut commands, entity, state, &mut stats, &mut splats, report);
        } else if let Some(run) = state.run.as_ref()
            && state.fresh
        {
            // Without a run (assets still loading, or a preset or mesh that failed, reported
            // in `WeatherStats::last_error`) the scene is still drawn, as it is.
            state.fresh = false;
            let on_gpu = run.draws_on_gpu();
            // Drawn on the GPU, the children's CPU clouds stay empty (set once, not per frame).
            let cloud = if on_gpu { GaussianCloud::default() } else { run.weather_gaussians() };
            stats.particles_drawn = cloud.len();
            let child = particles(&mut commands, entity, &mut state.particles, &mut splats, cloud);
            publish_resident(&mut commands, child, resident_splats(run, Resident::Moving), &mut stats);
            let collided = on_gpu && run.collided_drawn() > 0;
            if let Some(c) = collided_child(&mut commands, entity, &mut state.collided_child, collided) {
                publish_resident(&mut commands, c, resident_splats(run, Resident::Collided), &mut stats);
            }
        }
        publish_scene(&mut commands, entity, effect, state, stats.frame);
    }
}

/// What the render world's ticks of a run did since the last publish: the stats, and the
/// resident clouds of the last frame collected on the children. A failed run stops.
fn publish_report(
    commands: &mut Commands,
    entity: Entity,
    state: &mut EffectState,
    stats: &mut WeatherStats,
    splats: &mut Query<&mut DynamicSplats>,
    report: Report,
) {
    for frame in &report.frames {
        frame.apply(stats);
    }
    stats.busy_ticks += report.busy_ticks;
    stats.device_waits += report.device_waits;
    stats.frames_in_flight = report.in_flight;
    if let Some(e) = report.error {
        error!("weather effect {entity}: simulation failed: {e}");
        state.render = None;
        stats.running = false;
        stats.last_error = Some(format!("simulation failed: {e}"));
        return;
    }
    if report.frames.is_empty() {
        return;
    }
    stats.particles_drawn = 0;
    let child = particles(commands, entity, &mut state.particles, splats, GaussianCloud::default());
    let collided = report.collided.as_ref().is_some_and(|c| c.count > 0);
    publish_resident(commands, child, report.moving, stats);
    if let Some(c) = collided_child(commands, entity, &mut state.collided_child, collided) {
        publish_resident(commands, c, report.collided, stats);
    }
}

/// Keeps the scene child in step with `draw_scene` and, for an effect that weathers the
/// scene, gives it the surface shading (once, as the GPU frames' own grids, or re-sent every
/// [`SCENE_REFRESH_FRAMES`] frames); `frame` is the last frame simulated.
fn publish_scene(commands: &mut Commands, entity: Entity, effect: &WeatherEffect, state: &mut EffectState, frame: u32) {
    let weathered = state.changes_scene();
    let handle = effect.scene.as_ref().filter(|_| effect.draw_scene);
    let wanted = handle.map(|_| if weathered { SceneDraw::Weathered } else { SceneDraw::Instance });
    if state.scene_child.map(|(_, d)| d) != wanted {
        if let Some((child, _)) = state.scene_child.take()
            && let Ok(mut c) = commands.get_entity(child)
        {
            c.try_despawn();
        }
        if let (Some(h), Some(draw)) = (handle, wanted) {
            let child = commands.spawn((
                Name::new("weather scene"),
                WeatherScene,
                SplatCloudInstance(h.clone()),
                ChildOf(entity),
            ));
            state.scene_child = Some((child.id(), draw));
            state.scene_frame = None;
            state.scene_on_gpu = false;
        }
    }
    let Some((child, SceneDraw::Weathered)) = state.scene_child else { return };
    let due = state.scene_frame.is_none_or(|f| frame >= f + SCENE_REFRESH_FRAMES);
    let Ok(mut c) = commands.get_entity(child) else { return };
    match state.resident_shading_values() {
        // The GPU frames change the values in place: given once.
        Some(values) if !state.scene_on_gpu => {
            if let Some(shading) = state.current_shading() {
                c.remove::<SplatShading>().insert(GpuResidentShading { values, shading });
                state.scene_on_gpu = true;
                state.scene_frame = Some(frame);
            }
        }
        Some(_) => {}
        None if due => {
            if let Some(shading) = state.current_shading() {
                c.remove::<GpuResidentShading>().insert(SplatShading(shading));
                state.scene_on_gpu = false;
                state.scene_frame = Some(frame);
            }
        }
        None => {}
    }
}
