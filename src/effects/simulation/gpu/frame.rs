//! The end of a resident frame, submitted and collected apart.
//!
//! [`ResidentGpu::submit`] records the frame's substeps, freeze rule, deposit, surface grids,
//! signal-speed reduction and compaction in one encoder, submits it, and starts the read of
//! the status words, the events' counts and (when read) the guessed events
//! ([`crate::sim::gpu::PendingRead`]). [`ResidentGpu::collect`] takes that read — blocking only
//! if the device is still at work — and gives the frame's counts and events. Between the two,
//! the host is free and the buffers belong to the frame: every call that records work on the
//! particles or reads them refuses with [`GpuError::Step`] until the frame is collected
//! ([`ResidentGpu::settled`]).

use super::{EVENT_BYTES, EVENTS_HEADER, GpuFreeze, MIN_EVENTS_READ, ResidentGpu, groups};
use crate::effects::gpu_surface::SurfaceArgs;
use crate::sim::gpu::compact::STATUS_LIVE;
use crate::sim::gpu::plan::{
    FRAME_ARGS, Planned, STATUS_PLANNED_SPEED, STATUS_WORDS, frame_args_offset, substeps_to_record,
};
use crate::sim::gpu::{GpuError, GpuSolver, PendingRead, STATUS_MAX_SPEED};
use crate::sim::solver::substeps_for;

/// What one GPU frame did.
pub(in crate::effects::simulation) struct GpuFrame {
    pub substeps: u32,
    pub dt: f32,
    /// Particles moving when the substeps began.
    pub entering: usize,
    /// Collided particles, by id (none when the events are not read,
    /// [`ResidentGpu::set_reads_events`]).
    pub freezes: Vec<GpuFreeze>,
    /// How many collided (as the events' header counts).
    pub landed: usize,
    /// Particles dropped (left the grid or the box, or fell past the scene).
    pub removed: usize,
}

/// How a frame's substeps are set.
#[derive(Debug, Clone, Copy)]
enum Substeps {
    /// Chosen on the GPU ([`GpuSolver::record_planned_frame`]) for a frame of `frame_dt` s,
    /// `recorded` of them recorded; `reduce_first`: the status holds no signal speed yet, so
    /// the frame reduces it over the particles before planning.
    Planned { frame_dt: f32, emitted_speed: f32, recorded: u32, reduce_first: bool },
    /// `substeps` of the length set last (the tests' frames).
    #[cfg_attr(not(test), allow(dead_code))]
    Fixed { substeps: u32, dt: f32 },
}

/// A frame whose kernels and status read are submitted.
pub(in crate::effects::simulation) struct InFlight {
    f: u32,
    substeps: Substeps,
    entering: usize,
    /// Events read with the status.
    guess: usize,
    read: PendingRead,
}

/// Indirect-argument slots of a planned frame's conditional dispatches
/// (`sim::gpu::plan::frame_args_offset`): the freeze rule, the surface grids' idle count and
/// their decay.
const FREEZE_ARGS: usize = 0;
const SURFACE_TICK_ARGS: usize = 1;
const SURFACE_FOLD_ARGS: usize = 2;
/// Replays of one frame before its substeps count as unstable: a replay records what the
/// skipped frame needed for the same speed, so one always suffices.
const MAX_REPLAYS: u32 = 2;

impl ResidentGpu {
    /// Submits frame `f`: the plan of its substeps, the substeps, then the freeze rule,
    /// snapping, accumulation, the surface grids and compaction, and the read of its status.
    /// `emitted_speed` is the largest signal speed of the particles emitted since the last
    /// frame (m/s; [`super::super::WeatherSimulation`] computes it from the batch plan): with
    /// the survivors' speed, left in the status by the last frame's end, the GPU picks the
    /// CPU rule's substeps (`shaders/mpm_plan.wgsl`), so nothing is waited for. The first
    /// frame on new buffers reduces the speed over all its particles first.
    pub fn submit(&mut self, f: u32, frame_dt: f32, emitted_speed: f32) -> Result<(), GpuError> {
        self.settled()?;
        let reference =
            substeps_for(frame_dt, f32::INFINITY, self.solver.dx()).map_err(|e| GpuError::Step(e.to_string()))?;
        let recorded =
            self.recorded_next.take().unwrap_or_else(|| substeps_to_record(self.solver.last_substeps(), reference));
        let reduce_first = self.carried_speed.is_none();
        self.record_end_frame(f, Substeps::Planned { frame_dt, emitted_speed, recorded, reduce_first })
    }

    /// Runs frame `f`'s `substeps` substeps of the length set last, then the end of the
    /// frame, and collects it (0 substeps: the end of a frame alone, for the tests).
    #[cfg(test)]
    pub fn end_frame(&mut self, f: u32, substeps: u32) -> Result<GpuFrame, GpuError> {
        self.settled()?;
        self.record_end_frame(f, Substeps::Fixed { substeps, dt: 0.0 })?;
        self.collect()
    }

    /// Records only `recorded` substeps in the next submitted frame (tests: a frame that
    /// needs more is skipped and replayed).
    #[cfg(test)]
    pub fn record_substeps_next(&mut self, recorded: u32) {
        self.recorded_next = Some(recorded);
    }

    /// Frames skipped on the device for want of recorded substeps and replayed.
    pub fn replays(&self) -> u64 {
        self.replays
    }

    /// Whether the frame in flight has finished on the device (polled once, without
    /// blocking); `true` when none is in flight.
    pub fn is_done(&mut self) -> Result<bool, GpuError> {
        let ctx = self.solver.context().clone();
        match self.in_flight.as_mut() {
            Some(frame) => frame.read.is_done(&ctx),
            None => Ok(true),
        }
    }

    /// `Err` while a frame is in flight: the particle count and the buffers are the frame's.
    pub(in crate::effects::simulation) fn settled(&self) -> Result<(), GpuError> {
        match self.in_flight {
            Some(_) => Err(GpuError::Step("a frame is in flight on the device: collect it first".into())),
            None => Ok(()),
        }
    }

    fn record_end_frame(&mut self, f: u32, substeps: Substeps) -> Result<(), GpuError> {
        let entering = self.count;
        let ctx = self.solver.context().clone();
        self.kept.freeze_uniform.count = self.count as u32;
        ctx.queue.write_buffer(&self.freeze_buffer, 0, bytemuck::bytes_of(&self.kept.freeze_uniform));
        ctx.queue.write_buffer(&self.events, 0, &[0u8; EVENTS_HEADER as usize]);
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        let groups = groups(self.count);
        let planned = match substeps {
            Substeps::Planned { frame_dt, emitted_speed, recorded, reduce_first } => {
                if reduce_first {
                    self.solver.record_max_speed(&mut encoder);
                }
                let fold = self.surfaces.as_ref().map_or(0, |s| s.fold_groups());
                let mut frame_groups = [0; FRAME_ARGS];
                frame_groups[FREEZE_ARGS] = groups;
                frame_groups[SURFACE_TICK_ARGS] = 1;
                frame_groups[SURFACE_FOLD_ARGS] = fold;
                self.solver.record_planned_frame(&mut encoder, frame_dt, emitted_speed, recorded, frame_groups)?;
                true
            }
            Substeps::Fixed { substeps, .. } => {
                self.solver.record_substeps(&mut encoder, substeps);
                false
            }
        };
        let args = if planned { self.solver.frame_args() } else { None };
        match args {
            Some(a) => {
                self.freeze.dispatch_indirect(&mut encoder, &self.freeze_group, a, frame_args_offset(FREEZE_ARGS))
            }
            None => self.freeze.dispatch(&mut encoder, &self.freeze_group, groups),
        }
        if self.kept.accumulate {
            // A skipped frame has no events: the deposit adds nothing.
            self.record_deposit(&mut encoder, groups);
        }
        if let Some(surfaces) = &mut self.surfaces {
            let planned = args.map(|args| SurfaceArgs {
                args,
                tick: frame_args_offset(SURFACE_TICK_ARGS),
                fold: frame_args_offset(SURFACE_FOLD_ARGS),
            });
            surfaces.record(&mut encoder, &self.events, self.count, self.solver.buffers().status, f, planned);
        }
        // The survivors' signal speed (the freeze kernel has cleared the others' active
        // flags), for the next frame's substeps.
        self.solver.record_max_speed(&mut encoder);
        // A skipped frame's compaction keeps every particle in place (all are active).
        self.compaction.record(&mut encoder, self.count)?;
        // The survivors' positions are the next frame's previous positions.
        encoder.copy_buffer_to_buffer(self.solver.buffers().state.x, 0, &self.prev, 0, self.count as u64 * 16);
        ctx.queue.submit([encoder.finish()]);
        // One read for the status, the events' counts and as many events as the last frame
        // had (twice, at least `MIN_EVENTS_READ`); a frame with more reads the rest after.
        // Without the events, the counts alone.
        let guess = if self.kept.reads_events {
            (2 * self.last_landed).max(MIN_EVENTS_READ).min(self.solver.capacity())
        } else {
            0
        };
        let status_buffer = self.solver.buffers().status;
        let status_bytes = (STATUS_WORDS * 4) as u64;
        let read = ctx.begin_read(&[
            (status_buffer, 0, status_bytes),
            (&self.events, 0, EVENTS_HEADER + guess as u64 * EVENT_BYTES),
        ]);
        self.in_flight = Some(InFlight { f, substeps, entering, guess, read });
        Ok(())
    }

    /// Takes the frame in flight's status and events (blocking only while the device is
    /// still at work on it). A frame the GPU skipped for want of recorded substeps is replayed
    /// here with as many as it needs, and waited for.
    pub fn collect(&mut self) -> Result<GpuFrame, GpuError> {
        for _ in 0..=MAX_REPLAYS {
            if let Some(frame) = self.collect_once()? {
                return Ok(frame);
            }
        }
        Err(GpuError::Step(format!("a frame was skipped {MAX_REPLAYS} times for want of substeps")))
    }

    /// [`Self::collect`] once: `None` when the frame was skipped and has been resubmitted.
    fn collect_once(&mut self) -> Result<Option<GpuFrame>, GpuError> {
        let Some(InFlight { f, substeps, entering, guess, read }) = self.in_flight.take() else {
            return Err(GpuError::Step("no frame in flight to collect".into()));
        };
        let ctx = self.solver.context().clone();
        let parts = read.wait(&ctx)?;
        let words = |bytes: &[u8]| bytemuck::pod_collect_to_vec::<u8, u32>(bytes);
        let status_words = words(&parts[0]);
        let status = GpuSolver::check_status(&status_words)?;
        let (k, dt) = match substeps {
            Substeps::Fixed { substeps, dt } => (substeps, dt),
            Substeps::Planned { frame_dt, emitted_speed, .. } => {
                match self.solver.planned(&status_words, frame_dt)? {
                    Planned::Ran { substeps, dt } => (substeps, dt),
                    Planned::Skipped { needed } => {
                        // Nothing moved: plan the same frame again at the speed it was planned
                        // for, with room for what it needs.
                        self.solver.clear_skip(status_words[STATUS_PLANNED_SPEED]);
                        self.replays += 1;
                        let reference = self.solver.reference_substeps().unwrap_or(needed);
                        let recorded = substeps_to_record(needed, reference);
                        let again = Substeps::Planned { frame_dt, emitted_speed, recorded, reduce_first: false };
                        self.record_end_frame(f, again)?;
                        return Ok(None);
                    }
                }
            }
        };
        self.carried_speed = Some(f32::from_bits(status[STATUS_MAX_SPEED]));
        let events = words(&parts[1]);
        let (landed, removed) = (events[0] as usize, events[1] as usize);
        let first = landed.min(guess);
        let mut raw: Vec<[u32; 16]> = events[EVENTS_HEADER as usize / 4..]
            .chunks_exact(16)
            .take(first)
            .map(|c| <[u32; 16]>::try_from(c).unwrap_or([0; 16]))
            .collect();
        if landed > first && self.kept.reads_events {
            let offset = EVENTS_HEADER + first as u64 * EVENT_BYTES;
            raw.extend(ctx.read_buffer_range::<[u32; 16]>(
                &self.events,
                offset,
                (landed - first) as u64 * EVENT_BYTES,
            )?);
        }
        self.last_landed = landed;
        let freezes = parse_events(&raw);
        self.count = status[STATUS_LIVE] as usize;
        self.solver.set_len(self.count)?;
        Ok(Some(GpuFrame { substeps: k, dt, entering, freezes, landed, removed }))
    }
}

/// Freeze events of `raw` (16 words each, the events buffer's order), sorted by id.
fn parse_events(raw: &[[u32; 16]]) -> Vec<GpuFreeze> {
    let v3 = |w: &[u32]| glam::Vec3::new(f32::from_bits(w[0]), f32::from_bits(w[1]), f32::from_bits(w[2]));
    let mut freezes: Vec<GpuFreeze> = raw
        .iter()
        .enumerate()
        .map(|(slot, e)| GpuFreeze {
            id: e[3],
            slot: slot as u32,
            position: v3(&e[0..3]),
            sim: v3(&e[4..7]),
            normal: v3(&e[8..11]),
        })
        .collect();
    // Threads append in no fixed order; ids grow with the particle index (the CPU's order).
    freezes.sort_unstable_by_key(|f| f.id);
    freezes
}
