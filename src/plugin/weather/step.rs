//! Fixed-tick stepping: one simulated frame per `FixedUpdate` tick, at most
//! [`WeatherSettings::max_steps_per_update`] per app update, and the rule by which a GPU run
//! keeps its frames in flight ([`tick`], [`pace`]). Runs drawn in place on Bevy's render device
//! are stepped in the render world instead (`super::render_step`): for those, a tick here only
//! counts and passes on the controls.

use std::time::Instant;

use bevy::prelude::*;

use super::run::WeatherRun;
use super::{SIM_MS_SMOOTHING, WeatherEffect, WeatherEffectState, WeatherSettings, WeatherStats};
use crate::effects::simulation::{FrameOutcome, SimulationError};

/// Fixed ticks that have simulated this app update, and the updates so far.
#[derive(Resource, Debug, Default)]
pub(super) struct StepsThisUpdate {
    steps: u32,
    update: u64,
}

pub(super) fn reset_step_count(mut steps: ResMut<StepsThisUpdate>) {
    steps.steps = 0;
    steps.update += 1;
}

/// A collected frame's numbers, as [`WeatherStats`] shows them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct FrameStats {
    /// Host milliseconds of the tick that collected it.
    pub ms: f32,
    pub frame: u32,
    pub live: usize,
    pub collided_total: u64,
    pub emitted: u64,
    pub collided: usize,
    pub recycled: u64,
    pub substeps: u32,
    pub finished: bool,
}

impl FrameStats {
    /// The numbers of `run` after the tick (of `ms` host milliseconds) that collected `step`.
    pub fn of(run: &WeatherRun, step: &FrameOutcome, ms: f32) -> Self {
        let totals = run.totals();
        Self {
            ms,
            frame: run.frames_done(),
            live: run.live(),
            collided_total: totals.collided,
            emitted: totals.emitted,
            collided: run.collided_drawn(),
            recycled: run.recycled(),
            substeps: step.substeps,
            finished: run.finished(),
        }
    }

    /// Writes them into `stats` (and the smoothed milliseconds).
    pub fn apply(&self, stats: &mut WeatherStats) {
        let ms = self.ms;
        stats.sim_ms_mean =
            if stats.frame == 0 { ms } else { stats.sim_ms_mean + SIM_MS_SMOOTHING * (ms - stats.sim_ms_mean) };
        stats.sim_ms = ms;
        stats.frame = self.frame;
        stats.live = self.live;
        stats.collided_total = self.collided_total;
        stats.emitted = self.emitted;
        stats.collided = self.collided;
        stats.recycled = self.recycled;
        stats.substeps = self.substeps;
        stats.finished = self.finished;
    }
}

/// Simulates one frame of every running effect (at most `max_steps_per_update` per update);
/// a GPU run with [`WeatherSettings::overlap_gpu_frames`] keeps one frame in flight
/// ([`tick`]). A run stepped in the render world gets the tick counted for it there.
pub(super) fn step_effects(
    settings: Res<WeatherSettings>,
    mut steps: ResMut<StepsThisUpdate>,
    mut effects: Query<(Entity, &WeatherEffect, &mut WeatherEffectState, &mut WeatherStats)>,
) {
    if steps.steps >= settings.max_steps_per_update {
        return;
    }
    steps.steps += 1;
    for (entity, effect, mut state, mut stats) in &mut effects {
        let state = &mut state.0;
        if let Some(shared) = &state.render {
            if !stats.finished {
                shared.count_tick(effect.intensity, effect.wind, settings.max_steps_per_update);
            }
            continue;
        }
        let Some(run) = state.run.as_mut() else { continue };
        if run.finished() {
            stats.finished = true;
            continue;
        }
        run.set_controls(effect.intensity, effect.wind);
        let started = Instant::now();
        let overlap = settings.overlap_gpu_frames && run.on_gpu();
        let waits = run.device_waits();
        let ticked = tick(run, overlap, &mut state.submitted_in, steps.update);
        stats.device_waits += run.device_waits().saturating_sub(waits);
        stats.frames_in_flight = run.frames_in_flight();
        match ticked {
            Ok(Tick::Collected(step)) => {
                FrameStats::of(run, &step, started.elapsed().as_secs_f32() * 1e3).apply(&mut stats);
                state.fresh = true;
            }
            Ok(Tick::Submitted) => {}
            Ok(Tick::DeviceBusy) => stats.busy_ticks += 1,
            Err(e) => {
                error!("weather effect {entity}: simulation failed: {e}");
                state.run = None;
                state.submitted_in = None;
                stats.running = false;
                stats.last_error = Some(format!("simulation failed: {e}"));
            }
        }
    }
}

/// What one fixed tick did to a run.
#[derive(Debug)]
pub(super) enum Tick {
    /// Frames' outcomes arrived: the last of them.
    Collected(FrameOutcome),
    /// The first frame of an overlapped run was submitted; nothing to collect yet.
    Submitted,
    /// The frame in flight, submitted in an earlier app update, was still on the device: the
    /// tick was skipped instead of waited for.
    DeviceBusy,
}

/// One fixed tick of `run`. Without `overlap`, a whole frame. With it, frames stay in
/// flight: the tick collects what earlier ticks submitted, then submits the next frame, so
/// the device works on it while the app goes on. Frames submitted in an earlier update
/// (`submitted_in`, against this `update`) that the device has not finished are not waited
/// for — the tick is skipped and the weather runs slower than real time instead of the app
/// stalling. When the app asks for several frames in one update, a run that can submit
/// ahead ([`WeatherRun::submits_ahead`]) submits each tick's frame behind the ones in flight
/// and collects them all in the next update's first tick, waiting for none; one that cannot
/// waits for the frame the tick before submitted.
pub(super) fn tick(
    run: &mut WeatherRun,
    overlap: bool,
    submitted_in: &mut Option<u64>,
    update: u64,
) -> Result<Tick, String> {
    let err = |e: SimulationError| e.to_string();
    if !overlap {
        return run.step().map(Tick::Collected).map_err(err);
    }
    let mut outcome = Tick::Submitted;
    let in_flight = run.in_flight();
    let ahead = run.submits_ahead();
    match pace(in_flight, *submitted_in, update, ahead, || run.ready().map_err(err))? {
        Pace::Skip => return Ok(Tick::DeviceBusy),
        Pace::Collect => {
            let mut last = run.collect().map_err(err)?;
            while run.in_flight() {
                last = run.collect().map_err(err)?;
            }
            outcome = Tick::Collected(last);
            *submitted_in = None;
        }
        Pace::Submit => {}
    }
    if run.submits_more() {
        run.submit().map_err(err)?;
        *submitted_in = Some(update);
    }
    Ok(outcome)
}

/// What an overlapped tick does before submitting ([`pace`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pace {
    /// Nothing in flight, or frames that may stay in flight behind the next: submit.
    Submit,
    /// Collect every frame in flight (waiting if the device is still on them), then submit.
    Collect,
    /// Leave the frames in flight and skip the tick.
    Skip,
}

/// The pacing rule of [`tick`]: frames in flight submitted in an earlier update
/// (`submitted_in` < `update`) are collected only when `ready` (polled once) says the device
/// has finished them, else the tick is skipped; ones submitted in this update stay in flight
/// behind the next frame when the run can submit `ahead`, and are otherwise collected,
/// waited for if need be, without polling.
fn pace(
    in_flight: bool,
    submitted_in: Option<u64>,
    update: u64,
    ahead: bool,
    ready: impl FnOnce() -> Result<bool, String>,
) -> Result<Pace, String> {
    if !in_flight {
        return Ok(Pace::Submit);
    }
    let earlier = submitted_in.is_none_or(|u| u < update);
    if earlier {
        return Ok(if ready()? { Pace::Collect } else { Pace::Skip });
    }
    Ok(if ahead { Pace::Submit } else { Pace::Collect })
}

#[cfg(test)]
mod tests {
    use super::{Pace, pace};

    /// The pacing rule, case by case: nothing in flight submits without polling; frames from
    /// an earlier update are collected when the poll says they are done and skipped otherwise
    /// (a poll error is passed on), whether or not the run could submit ahead; ones from this
    /// update are collected without a poll, or submitted behind when the run can submit ahead.
    #[test]
    fn an_overlapped_tick_skips_only_a_busy_frame_from_an_earlier_update() {
        let never = || -> Result<bool, String> { panic!("polled") };
        for ahead in [false, true] {
            assert_eq!(pace(false, None, 7, ahead, never), Ok(Pace::Submit));
            assert_eq!(pace(false, Some(7), 7, ahead, never), Ok(Pace::Submit));
            assert_eq!(pace(true, Some(6), 7, ahead, || Ok(false)), Ok(Pace::Skip));
            assert_eq!(pace(true, Some(6), 7, ahead, || Ok(true)), Ok(Pace::Collect));
            assert_eq!(pace(true, None, 7, ahead, || Ok(false)), Ok(Pace::Skip), "unknown: treated as earlier");
            assert_eq!(pace(true, Some(6), 7, ahead, || Err("lost".into())), Err("lost".to_string()));
        }
        assert_eq!(pace(true, Some(7), 7, false, never), Ok(Pace::Collect));
        assert_eq!(pace(true, Some(7), 7, true, never), Ok(Pace::Submit), "submitted behind");
    }
}
