//! Stepping in the render world. A run drawn in place on Bevy's render device (its particles,
//! look kernels and surface grids all on that device) is shared with the render world, which
//! simulates it: the main world's fixed ticks only count ([`RenderStepped::count_tick`], with
//! the live controls), the extraction hands the shared runs to the render world
//! ([`extract_render_runs`]), and in `Render`, before the splats are laid out,
//! [`step_render_runs`] runs the counted ticks (the same [`tick`] rule, one frame in flight),
//! then points this frame's extracted resident clouds at the buffers just written with their
//! counts — so the splats drawn are always exactly the frame last collected, written and
//! drawn in one order on the render thread — and leaves a [`Report`] that the main world's
//! publish turns into [`super::WeatherStats`] and the children's
//! [`GpuResidentSplats`](crate::plugin::GpuResidentSplats).
//!
//! With pipelined rendering the render world runs beside the main world's next update, so
//! the simulation's host work (planning, recording, submitting, collecting) leaves the main
//! thread entirely. The main world locks the run only to build it and when asked for its
//! surface shading; the mailbox's lock is held for a copy.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use bevy::prelude::*;
use bevy::render::Extract;

use super::publish::{Resident, resident_shading, resident_splats};
use super::run::WeatherRun;
use super::step::{FrameStats, Tick, tick};
use super::{WeatherEffectState, WeatherSettings};
use crate::plugin::GpuResidentSplats;
use crate::plugin::render::ExtractedSplats;

/// What a shared run is, fixed when it is built.
pub(super) struct RunFacts {
    /// Whether it changes the scene's colours.
    pub changes_scene: bool,
    /// The buffer of the surface grids its GPU frames deposit, when they do.
    pub shading_values: Option<bevy::render::render_resource::Buffer>,
}

/// What the two worlds exchange about a shared run.
#[derive(Default)]
struct Mailbox {
    /// Fixed ticks counted in the main world and not yet simulated.
    ticks: u32,
    /// The effect's intensity and wind at the last tick counted.
    intensity: f32,
    wind: Vec3,
    /// What the render world did since the main world last looked.
    report: Report,
    /// The render frame in which the frame in flight was submitted.
    submitted_in: Option<u64>,
    /// The run failed; it is stepped no more.
    failed: bool,
}

/// What the render world's ticks of a run did since the main world last looked.
#[derive(Default)]
pub(super) struct Report {
    /// Each frame collected, in order.
    pub frames: Vec<FrameStats>,
    pub busy_ticks: u64,
    pub device_waits: u64,
    /// Frames in flight after the last tick.
    pub in_flight: usize,
    /// Why the run stopped, if it failed.
    pub error: Option<String>,
    /// The resident clouds of the last frame collected.
    pub moving: Option<GpuResidentSplats>,
    pub collided: Option<GpuResidentSplats>,
}

/// A run shared with the render world, which steps it.
#[derive(Clone)]
pub(super) struct RenderStepped {
    run: Arc<Mutex<WeatherRun>>,
    mailbox: Arc<Mutex<Mailbox>>,
    facts: Arc<RunFacts>,
}

/// A lock, whether or not a panic elsewhere poisoned it (the data is plain numbers and handles).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl RenderStepped {
    /// Shares `run` (built, on Bevy's device) with the render world.
    pub fn new(run: WeatherRun) -> Self {
        let facts = RunFacts { changes_scene: run.changes_scene(), shading_values: resident_shading(&run) };
        let mailbox = Mailbox { intensity: 1.0, ..Mailbox::default() };
        Self { run: Arc::new(Mutex::new(run)), mailbox: Arc::new(Mutex::new(mailbox)), facts: Arc::new(facts) }
    }

    /// What the run is.
    pub fn facts(&self) -> &RunFacts {
        &self.facts
    }

    /// Main world: one fixed tick for the render world to simulate, at most `max_ticks` owed
    /// at once (a render world that falls behind does not pile them up), with the controls.
    pub fn count_tick(&self, intensity: f32, wind: Vec3, max_ticks: u32) {
        let mut m = lock(&self.mailbox);
        m.ticks = (m.ticks + 1).min(max_ticks);
        m.intensity = intensity;
        m.wind = wind;
    }

    /// Main world: the render world's news since the last call.
    pub fn take_report(&self) -> Report {
        std::mem::take(&mut lock(&self.mailbox).report)
    }

    /// `f` of the run, waiting while the render world steps it.
    pub fn with_run<R>(&self, f: impl FnOnce(&WeatherRun) -> R) -> R {
        f(&lock(&self.run))
    }

    /// `f` of the run, or `None` while the render world steps it.
    pub fn try_with_run<R>(&self, f: impl FnOnce(&WeatherRun) -> R) -> Option<R> {
        match self.run.try_lock() {
            Ok(run) => Some(f(&run)),
            Err(std::sync::TryLockError::Poisoned(p)) => Some(f(&p.into_inner())),
            Err(std::sync::TryLockError::WouldBlock) => None,
        }
    }
}

/// A shared run as the render world sees it this frame.
pub(super) struct RenderRun {
    shared: RenderStepped,
    /// The main-world children that draw its moving and collided weather.
    moving: Option<Entity>,
    collided: Option<Entity>,
}

/// Render world: the shared runs of this frame, and whether their frames overlap.
#[derive(Resource, Default)]
pub(super) struct RenderRuns {
    runs: Vec<RenderRun>,
    overlap: bool,
    /// Render frames so far (the overlap rule's clock).
    frame: u64,
}

/// `ExtractSchedule`: the shared runs and their children.
pub(super) fn extract_render_runs(
    mut out: ResMut<RenderRuns>,
    effects: Extract<Query<&WeatherEffectState>>,
    settings: Extract<Option<Res<WeatherSettings>>>,
) {
    out.runs.clear();
    out.overlap = settings.as_ref().is_none_or(|s| s.overlap_gpu_frames);
    for state in &effects {
        let s = &state.0;
        if let Some(shared) = &s.render {
            out.runs.push(RenderRun { shared: shared.clone(), moving: s.particles, collided: s.collided_child });
        }
    }
}

/// `Render`, before the splats are laid out: the ticks each shared run is owed, then this
/// frame's resident clouds pointed at what they wrote.
pub(super) fn step_render_runs(mut runs: ResMut<RenderRuns>, mut splats: Option<ResMut<ExtractedSplats>>) {
    runs.frame += 1;
    let (frame, overlap) = (runs.frame, runs.overlap);
    for r in &runs.runs {
        let (ticks, intensity, wind, mut submitted_in) = {
            let mut m = lock(&r.shared.mailbox);
            if m.failed {
                continue;
            }
            (std::mem::take(&mut m.ticks), m.intensity, m.wind, m.submitted_in)
        };
        if ticks == 0 {
            continue;
        }
        let mut run = lock(&r.shared.run);
        run.set_controls(intensity, wind);
        let mut report = Report::default();
        for _ in 0..ticks {
            if run.finished() {
                break;
            }
            let started = Instant::now();
            let waits = run.device_waits();
            let ticked = tick(&mut run, overlap, &mut submitted_in, frame);
            report.device_waits += run.device_waits().saturating_sub(waits);
            match ticked {
                Ok(Tick::Collected(step)) => {
                    report.frames.push(FrameStats::of(&run, &step, started.elapsed().as_secs_f32() * 1e3));
                }
                Ok(Tick::Submitted) => {}
                Ok(Tick::DeviceBusy) => report.busy_ticks += 1,
                Err(e) => {
                    report.error = Some(e);
                    break;
                }
            }
        }
        report.in_flight = run.frames_in_flight();
        if !report.frames.is_empty() {
            report.moving = resident_splats(&run, Resident::Moving);
            report.collided = resident_splats(&run, Resident::Collided);
            if let Some(splats) = splats.as_deref_mut() {
                for (child, cloud) in [(r.moving, &report.moving), (r.collided, &report.collided)] {
                    if let (Some(child), Some(c)) = (child, cloud) {
                        splats.update_resident(child, &c.gaussians, &c.sh, c.count);
                    }
                }
            }
        }
        drop(run);
        let mut m = lock(&r.shared.mailbox);
        m.submitted_in = submitted_in;
        m.failed = report.error.is_some();
        merge(&mut m.report, report);
    }
}

/// Adds `new` to a report the main world has not taken yet.
fn merge(into: &mut Report, new: Report) {
    if !new.frames.is_empty() {
        into.moving = new.moving;
        into.collided = new.collided;
    }
    into.frames.extend(new.frames);
    into.busy_ticks += new.busy_ticks;
    into.device_waits += new.device_waits;
    into.in_flight = new.in_flight;
    into.error = into.error.take().or(new.error);
}
