//! A [`WeatherSimulation`] frame on the GPU, begun and finished apart
//! ([`WeatherSimulation::submit_step`], [`WeatherSimulation::collect_step`]): the CPU plans the
//! batch and the substeps and submits the kernels (`gpu`'s module notes); collecting takes
//! the frame's status and counts, appends its collided look, reads what the record needs and
//! adds the frame to the totals.

use glam::Quat;

use super::gpu::{FrameFollower, LiveParticles};
use super::{FrameOutcome, InFlightStep, SimulationError, WeatherSimulation};
use crate::effects::emitter::BatchPlan;
use crate::effects::trajectory::{FrameRecord, FreezeEvent};

impl WeatherSimulation {
    /// [`submit_step`](Self::submit_step) on the GPU with `follower` recorded after the frame,
    /// on the particles as it leaves them, and only if it runs (`gpu::follow`'s notes): a
    /// baked recurrence (`dynamics::GpuRecurrence`) that steps between frames without
    /// keeping frames from being submitted back to back. Needs
    /// [`refine_on_gpu`](Self::refine_on_gpu); collect the frame with
    /// [`collect_step_followed`](Self::collect_step_followed) and the same follower.
    pub fn submit_step_followed(&mut self, follower: &mut dyn FrameFollower) -> Result<(), SimulationError> {
        if !self.can_submit_step() {
            return Err(SimulationError::Sequence("a frame is in flight that must be collected first"));
        }
        if self.gpu.is_none() {
            return Err(SimulationError::Sequence("a frame follower needs the frames on the GPU"));
        }
        self.submit_on_gpu(Some(follower))
    }

    /// [`collect_step`](Self::collect_step) of a frame begun by
    /// [`submit_step_followed`](Self::submit_step_followed): a frame the GPU skipped is replayed
    /// with the frames after it, each followed by `follower` again.
    pub fn collect_step_followed(&mut self, follower: &mut dyn FrameFollower) -> Result<FrameOutcome, SimulationError> {
        match self.in_flight.pop_front() {
            Some(InFlightStep::Gpu { emitted }) => self.collect_on_gpu(emitted, Some(follower)),
            Some(other) => {
                self.in_flight.push_front(other);
                Err(SimulationError::Sequence("the frame in flight was not submitted with a follower"))
            }
            None => Err(SimulationError::Sequence("no frame in flight to collect")),
        }
    }

    /// Records only `recorded` substeps in the next frame submitted on the GPU (tests: a frame
    /// that needs more is skipped and replayed).
    #[cfg(test)]
    pub(crate) fn record_substeps_next_on_gpu(&mut self, recorded: u32) {
        if let Some(gpu) = self.gpu.as_mut() {
            gpu.record_substeps_next(recorded);
        }
    }

    /// Plans the next frame's batch, emits it on the GPU and submits the frame's kernels
    /// (then `follower`'s), in flight until collected.
    pub(super) fn submit_on_gpu(
        &mut self,
        follower: Option<&mut (dyn FrameFollower + '_)>,
    ) -> Result<(), SimulationError> {
        let f = self.next_submitted_frame();
        let ahead = !self.in_flight.is_empty();
        let plan = self.emitter.plan_batch(f).filter(|p| p.count > 0);
        let emitted = plan.as_ref().map_or(0, |p| p.count);
        let emitted_speed = plan.as_ref().map_or(0.0, |p| self.emitted_signal_speed(p));
        let snapshot = self.wetness.is_some() && self.snapshots_wetness(f);
        let Some(gpu) = self.gpu.as_mut() else {
            return Err(SimulationError::Sequence("the frames are not on the GPU"));
        };
        let holding = gpu.len() + emitted;
        if emitted > 0 && holding > self.max_particles {
            Self::plan_particles(self.preset.grid_resolution, holding, self.limit)?;
        }
        if !gpu.has_room_for(emitted) {
            if ahead {
                return Err(SimulationError::Sequence("the buffers must grow: collect the frames in flight first"));
            }
            gpu.grow(&mut self.solver, 2 * holding)?;
            self.gpu_look = None;
        }
        gpu.submit(f, self.preset.frame_dt, plan.as_ref(), emitted_speed, snapshot, follower)?;
        self.in_flight.push_back(InFlightStep::Gpu { emitted });
        Ok(())
    }

    /// The index of the next frame [`WeatherSimulation::submit_step`] begins.
    fn next_submitted_frame(&self) -> u32 {
        self.frame_index + self.in_flight.len() as u32
    }

    /// Whether frame `f` snapshots the wetness for the record: every
    /// [`super::WETNESS_SNAPSHOT_INTERVAL`] frames and on the last.
    pub(super) fn snapshots_wetness(&self, f: u32) -> bool {
        f.is_multiple_of(super::WETNESS_SNAPSHOT_INTERVAL) || f + 1 == self.preset.frames
    }

    /// [`WeatherSimulation::can_submit_step`] with frames in flight on the GPU: a frame is
    /// recorded before the ones in flight are collected only when nothing of theirs is needed
    /// on the host between them — no moving particles read for the record (a wetness
    /// snapshot is read with its frame) — and it fits the buffers as they are
    /// (`ResidentGpu::can_submit`).
    pub(super) fn can_submit_ahead_on_gpu(&self) -> bool {
        let Some(gpu) = &self.gpu else { return false };
        let f = self.next_submitted_frame();
        let batch = if self.emitter.emits_at(f) { self.emitter.batch_size() } else { 0 };
        !self.reads_moving
            && self.in_flight.iter().all(|s| matches!(s, super::InFlightStep::Gpu { .. }))
            && gpu.can_submit(batch)
    }

    /// Finishes the GPU frame in flight (which emitted `emitted` particles) into its outcome;
    /// `follower`: the one it was submitted with, for a replay.
    pub(super) fn collect_on_gpu(
        &mut self,
        emitted: usize,
        follower: Option<&mut (dyn FrameFollower + '_)>,
    ) -> Result<FrameOutcome, SimulationError> {
        let f = self.frame_index;
        let Some(gpu) = self.gpu.as_mut() else {
            return Err(SimulationError::Sequence("the frames are not on the GPU"));
        };
        let frame = gpu.collect(follower)?;
        let Some(gpu) = self.gpu.take() else { return Err(SimulationError::Sequence("the frames are not on the GPU")) };
        let appended = self.append_collided_on_gpu(&gpu, frame.landed);
        let live = match (&appended, self.reads_moving) {
            (Ok(()), true) => gpu.live_particles(),
            _ => Ok(LiveParticles::default()),
        };
        self.gpu = Some(gpu);
        appended?;
        let LiveParticles { x, v, ids } = live?;
        let freezes: Vec<FreezeEvent> = frame
            .freezes
            .iter()
            .map(|e| FreezeEvent { id: e.id, position: e.position, normal: e.normal, frame: f })
            .collect();
        // The wetness was deposited and dried by the frame's kernels (or, too large for the
        // device, is deposited on the CPU from the events).
        let wetness = self.end_wetness_frame_on_gpu(f, &freezes, frame.wetness)?;
        self.totals.emitted += emitted as u64;
        self.totals.collided += frame.landed as u64;
        self.totals.removed += frame.removed as u64;
        self.totals.substeps += u64::from(frame.substeps);
        self.totals.particle_substeps += frame.entering as u64 * u64::from(frame.substeps);
        self.frame_index += 1;
        let time = f64::from(self.frame_index) * f64::from(self.preset.frame_dt);
        let record = FrameRecord {
            frame: f,
            time,
            ids,
            positions: x.iter().map(|&p| self.frame.to_scene(p)).collect(),
            velocities: v.iter().map(|&u| self.frame.vector_to_scene(u)).collect(),
            rotations: vec![Quat::IDENTITY; x.len()],
            freezes,
            wetness,
        };
        Ok(FrameOutcome { record, substeps: frame.substeps, dt: frame.dt, emitted, removed: frame.removed })
    }

    /// The largest signal speed max(c(h(Jp)), |v|) of `plan`'s particles as emitted (m/s):
    /// the wave speed of the material at its initial plastic state, or the fastest initial
    /// velocity (the twin of the GPU's reduction over them, `mpm_g2p.wgsl`'s `max_speed`).
    fn emitted_signal_speed(&self, plan: &BatchPlan) -> f32 {
        let Some(m) = self.solver.materials().get(self.material.index()) else { return f32::INFINITY };
        let c = m.wave_speed(m.hardening_factor(m.initial_jp()));
        (0..plan.count).map(|i| plan.particle(i).1.length()).fold(c, f32::max)
    }
}
