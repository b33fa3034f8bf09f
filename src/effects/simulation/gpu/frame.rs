//! Resident frames, submitted and collected apart, several in flight at once.
//!
//! [`ResidentGpu::submit`] records a frame in one encoder — the plan of its substeps
//! (`sim::gpu::plan`), its batch's emission, the substeps, freeze rule, deposit, surface
//! grids, signal-speed reduction and compaction — submits it, and starts the read of the
//! status words, the events' counts and (when read) the guessed events
//! ([`crate::sim::gpu::PendingRead`]). [`ResidentGpu::collect`] takes the oldest frame's read —
//! blocking only if the device is still at work — and gives its counts and events.
//!
//! A frame that snapshots the wetness grid reads it with its status, as the frame left it.
//! A [`FrameFollower`] (a baked recurrence) is recorded after each frame, gated by it
//! (`follow`'s module notes).
//!
//! Nothing the host records depends on a frame in flight: the GPU picks the substeps, and a
//! frame runs over the slots of the frame before it plus its batch — a bound on the
//! particles, since the compaction unflags every slot past the survivors — so frames are
//! submitted back to back, up to [`MAX_FRAMES_IN_FLIGHT`], each with its own events buffer
//! (`events`). Each frame is the frame the same call would have made with none in flight,
//! bit for bit: the unflagged slots are no particle to any kernel, the fixed-point sums do not
//! depend on the order, and the compaction keeps the order. A frame that needs more substeps
//! than were recorded is skipped by the GPU with every frame after it (the sticky skip), and
//! collecting it replays them all. While frames are in flight the buffers are theirs: every
//! call that records other work on the particles or reads them refuses with
//! [`GpuError::Step`] until all are collected ([`ResidentGpu::settled`]).

use super::follow::{FrameFollower, FrameGate};
use super::{EVENT_BYTES, EVENTS_HEADER, GpuFreeze, MIN_EVENTS_READ, REFINE_WORDS, ResidentGpu, groups};
use crate::effects::emitter::BatchPlan;
use crate::effects::gpu_emit::{EmitMesh, GpuEmitter, ParticleBuffers};
use crate::effects::gpu_surface::SurfaceArgs;
use crate::effects::surface::SurfaceGrid;
use crate::sim::gpu::compact::STATUS_LIVE;
use crate::sim::gpu::plan::{
    FRAME_ARGS, Planned, STATUS_PLANNED_SPEED, STATUS_WORDS, frame_args_offset, substeps_to_record,
};
use crate::sim::gpu::{GpuError, GpuSolver, PendingRead};
use crate::sim::solver::substeps_for;

/// Frames in flight at most: the plugin's default of four frames per app update, twice.
pub const MAX_FRAMES_IN_FLIGHT: usize = 8;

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
    /// The wetness grid as the frame left it, when it was read with the frame
    /// ([`ResidentGpu::submit`]'s `snapshot`).
    pub wetness: Option<SurfaceGrid>,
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

/// Everything that makes a frame: what its recording needs again if it is replayed.
#[derive(Debug, Clone, Copy)]
struct FrameSpec {
    f: u32,
    substeps: Substeps,
    /// Its batch and the batch's first id.
    batch: Option<(BatchPlan, u64)>,
    /// Whether its read takes the wetness grid too.
    snapshot: bool,
    /// Whether a [`FrameFollower`] follows it.
    followed: bool,
}

/// A frame whose kernels and status read are submitted.
pub(in crate::effects::simulation) struct InFlight {
    spec: FrameSpec,
    /// Particles its batch emitted.
    emitted: usize,
    /// Its events buffer (`events`).
    slot: usize,
    /// Events read with the status.
    guess: usize,
    read: PendingRead,
}

impl InFlight {
    /// The events buffer it writes.
    pub(super) fn events_slot(&self) -> usize {
        self.slot
    }
}

/// Indirect-argument slots of a planned frame's conditional dispatches
/// (`sim::gpu::plan::frame_args_offset`): the freeze rule, the surface grids' idle count and
/// their decay, the batch's emission, the follower's gated dispatches.
const FREEZE_ARGS: usize = 0;
const SURFACE_TICK_ARGS: usize = 1;
const SURFACE_FOLD_ARGS: usize = 2;
const EMIT_ARGS: usize = 3;
const FOLLOW_ARGS: usize = 4;
const _: () = assert!(FOLLOW_ARGS < FRAME_ARGS);
/// The surface grids a wetness snapshot reads: the wetness, not the cover.
const WETNESS_ONLY: [bool; 2] = [true, false];
/// Replays of one frame before its substeps count as unstable: a replay records what the
/// skipped frame needed for the same speed, so one always suffices.
const MAX_REPLAYS: u32 = 2;

impl ResidentGpu {
    /// Submits frame `f` of `frame_dt` s: the plan of its substeps, its batch `plan` (emitted
    /// after the held particles, or after the slots of the frame in flight before it), the
    /// substeps, then the freeze rule, snapping, accumulation, the surface grids and
    /// compaction, and the read of its status (with the wetness grid as the frame leaves it,
    /// when `snapshot`). `emitted_speed` is the batch's largest signal
    /// speed (m/s; [`super::super::WeatherSimulation`] computes it from the plan): with the
    /// survivors' speed, left in the status by the frame before, the GPU picks the CPU rule's
    /// substeps (`shaders/mpm_plan.wgsl`), so nothing is waited for. The first frame on new
    /// buffers reduces the speed over its particles first. Frames already in flight are no
    /// obstacle, up to [`MAX_FRAMES_IN_FLIGHT`] ([`Self::can_submit`]). A `follower` (which
    /// needs the recurrence states, [`Self::refine`]) is recorded right after the frame, and
    /// the frame must be collected with it.
    pub fn submit(
        &mut self,
        f: u32,
        frame_dt: f32,
        plan: Option<&BatchPlan>,
        emitted_speed: f32,
        snapshot: bool,
        follower: Option<&mut (dyn FrameFollower + '_)>,
    ) -> Result<(), GpuError> {
        let n = plan.map_or(0, |p| p.count);
        if !self.can_submit(n) {
            return Err(GpuError::Step(format!(
                "a frame of {n} new particles after {} slots in buffers of {}, {} frames in flight: collect first",
                self.count,
                self.solver.capacity(),
                self.in_flight.len()
            )));
        }
        if follower.is_some() && self.refine.is_none() {
            return Err(GpuError::Step("a frame follower needs the particles' recurrence states (refine)".into()));
        }
        let reference =
            substeps_for(frame_dt, f32::INFINITY, self.solver.dx()).map_err(|e| GpuError::Step(e.to_string()))?;
        // A headroom for each frame since the last one collected.
        let rule = substeps_to_record(self.solver.last_substeps(), reference, self.in_flight.len());
        let recorded = self.recorded_next.take().unwrap_or(rule);
        let reduce_first = !self.speed_on_device;
        self.speed_on_device = true;
        let batch = plan.filter(|p| p.count > 0).map(|p| (*p, self.next_id));
        self.next_id += n as u64;
        let followed = follower.is_some();
        let substeps = Substeps::Planned { frame_dt, emitted_speed, recorded, reduce_first };
        self.record_frame(FrameSpec { f, substeps, batch, snapshot, followed }, follower)
    }

    /// Whether a frame emitting `more` particles can be submitted now: fewer than
    /// [`MAX_FRAMES_IN_FLIGHT`] in flight, and room in the buffers after the slots the frames
    /// in flight run over (growing them needs every frame collected).
    pub fn can_submit(&self, more: usize) -> bool {
        self.in_flight.len() < MAX_FRAMES_IN_FLIGHT && self.has_room_for(more)
    }

    /// Runs frame `f`'s `substeps` substeps of the length set last, then the end of the
    /// frame, and collects it (0 substeps: the end of a frame alone, for the tests).
    #[cfg(test)]
    pub fn end_frame(&mut self, f: u32, substeps: u32) -> Result<GpuFrame, GpuError> {
        self.settled()?;
        self.record_frame(
            FrameSpec {
                f,
                substeps: Substeps::Fixed { substeps, dt: 0.0 },
                batch: None,
                snapshot: false,
                followed: false,
            },
            None,
        )?;
        self.collect(None)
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

    /// Whether every frame in flight has finished on the device (the newest has: the queue
    /// runs them in order; polled once, without blocking); `true` when none is in flight.
    pub fn is_done(&mut self) -> Result<bool, GpuError> {
        let ctx = self.solver.context().clone();
        match self.in_flight.back_mut() {
            Some(frame) => frame.read.is_done(&ctx),
            None => Ok(true),
        }
    }

    /// `Err` while frames are in flight: the particle count and the buffers are theirs.
    pub(in crate::effects::simulation) fn settled(&self) -> Result<(), GpuError> {
        match self.in_flight.len() {
            0 => Ok(()),
            n => Err(GpuError::Step(format!("{n} frames in flight on the device: collect them first"))),
        }
    }

    fn record_frame(
        &mut self,
        spec: FrameSpec,
        follower: Option<&mut (dyn FrameFollower + '_)>,
    ) -> Result<(), GpuError> {
        let emitted = spec.batch.map_or(0, |(p, _)| p.count);
        let (base, slots) = (self.count, self.count + emitted);
        let slot = self.free_events_slot();
        let ctx = self.solver.context().clone();
        self.solver.set_len(slots)?;
        self.kept.freeze_uniform.count = slots as u32;
        ctx.queue.write_buffer(&self.freeze_buffer, 0, bytemuck::bytes_of(&self.kept.freeze_uniform));
        let events = self.events[slot].buffer.clone();
        ctx.queue.write_buffer(&events, 0, &[0u8; EVENTS_HEADER as usize]);
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        let groups = groups(slots);
        let planned = match spec.substeps {
            Substeps::Planned { frame_dt, emitted_speed, recorded, reduce_first } => {
                if reduce_first {
                    // Over the held particles (the batch's slots are still unflagged).
                    self.solver.record_max_speed(&mut encoder);
                }
                let mut frame_groups = [0; FRAME_ARGS];
                frame_groups[FREEZE_ARGS] = groups;
                frame_groups[SURFACE_TICK_ARGS] = 1;
                frame_groups[SURFACE_FOLD_ARGS] = self.surfaces.as_ref().map_or(0, |s| s.fold_groups());
                frame_groups[EMIT_ARGS] = GpuEmitter::workgroups(emitted);
                frame_groups[FOLLOW_ARGS] = follower.as_ref().map_or(0, |f| f.workgroups(slots));
                self.solver.record_planned_frame(&mut encoder, frame_dt, emitted_speed, recorded, frame_groups)?;
                true
            }
            Substeps::Fixed { .. } => false,
        };
        let args = if planned { self.solver.frame_args().cloned() } else { None };
        if let Some((plan, first_id)) = &spec.batch {
            self.record_emission(&mut encoder, plan, *first_id, base, args.as_ref())?;
        }
        match spec.substeps {
            Substeps::Planned { .. } => self.solver.record_planned_substeps(&mut encoder)?,
            Substeps::Fixed { substeps, .. } => self.solver.record_substeps(&mut encoder, substeps),
        }
        let freeze_group = &self.events[slot].freeze_group;
        match &args {
            Some(a) => self.freeze.dispatch_indirect(&mut encoder, freeze_group, a, frame_args_offset(FREEZE_ARGS)),
            None => self.freeze.dispatch(&mut encoder, freeze_group, groups),
        }
        if self.kept.accumulate {
            // A skipped frame has no events: the deposit adds nothing.
            self.record_deposit(&mut encoder, slot, groups);
        }
        if let Some(surfaces) = &mut self.surfaces {
            let planned = args.as_ref().map(|args| SurfaceArgs {
                args,
                tick: frame_args_offset(SURFACE_TICK_ARGS),
                fold: frame_args_offset(SURFACE_FOLD_ARGS),
            });
            surfaces.record(&mut encoder, &events, slots, self.solver.buffers().status, spec.f, planned);
        }
        // The survivors' signal speed (the freeze kernel has cleared the others' active
        // flags), for the next frame's substeps.
        self.solver.record_max_speed(&mut encoder);
        // A skipped frame's compaction keeps every particle in place (all held are active,
        // its batch was not emitted).
        self.compaction.record(&mut encoder, slots)?;
        // The survivors' positions are the next frame's previous positions.
        encoder.copy_buffer_to_buffer(self.solver.buffers().state.x, 0, &self.prev, 0, slots as u64 * 16);
        ctx.queue.submit([encoder.finish()]);
        // One read for the status, the events' counts and as many events as the last frame
        // collected had (twice, at least `MIN_EVENTS_READ`); a frame with more reads the rest
        // when collected. Without the events, the counts alone.
        let guess = if self.kept.reads_events {
            (2 * self.last_landed).max(MIN_EVENTS_READ).min(self.solver.capacity())
        } else {
            0
        };
        let status_bytes = (STATUS_WORDS * 4) as u64;
        let mut ranges = vec![
            (self.solver.buffers().status, 0, status_bytes),
            (&events, 0, EVENTS_HEADER + guess as u64 * EVENT_BYTES),
        ];
        if let (true, Some(surfaces)) = (spec.snapshot, &self.surfaces) {
            ranges.extend(surfaces.grid_ranges(WETNESS_ONLY));
        }
        let read = ctx.begin_read(&ranges);
        self.in_flight.push_back(InFlight { spec, emitted, slot, guess, read });
        self.count = slots;
        if let (Some(follower), Some(particles)) = (follower, self.particles()) {
            let gate = args.as_ref().map(|args| FrameGate { args, offset: frame_args_offset(FOLLOW_ARGS) });
            follower.follow(&particles, spec.f, gate)?;
        }
        Ok(())
    }

    /// Records the emission of `plan` (ids from `first_id`) into slots `offset …`, from the
    /// planned frame's arguments `args` when it has them.
    fn record_emission(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        plan: &BatchPlan,
        first_id: u64,
        offset: usize,
        args: Option<&wgpu::Buffer>,
    ) -> Result<(), GpuError> {
        let n = plan.count;
        let b = self.solver.buffers();
        let buffers = ParticleBuffers {
            state: b.state,
            ids: &self.ids,
            first_id: u32::try_from(first_id).unwrap_or(u32::MAX),
            mesh: self.kept.distance.as_deref().map(|grid| EmitMesh { grid, frame: &self.kept.frame }),
            capacity: self.solver.capacity(),
        };
        let indirect = args.map(|a| (a, frame_args_offset(EMIT_ARGS)));
        self.emitter.record(encoder, plan, &buffers, offset, self.kept.initial_jp, self.kept.flags_word, indirect)?;
        // A new particle's previous position is where it spawned (a skipped frame copies
        // slots that hold no particle).
        encoder.copy_buffer_to_buffer(b.state.x, offset as u64 * 16, &self.prev, offset as u64 * 16, n as u64 * 16);
        if let Some(r) = &self.refine {
            // Not yet seen by the recurrence.
            let words = u64::from(REFINE_WORDS) * 4;
            encoder.clear_buffer(&r.state, offset as u64 * words, Some(n as u64 * words));
        }
        Ok(())
    }

    /// Takes the oldest frame in flight's status and events (blocking only while the device
    /// is still at work on it). A frame the GPU skipped for want of recorded substeps is
    /// replayed here with as many as it needs, with the frames after it, and waited for —
    /// followed by `follower` again, which must be the follower they were submitted with
    /// (or none, as they were).
    pub fn collect(&mut self, mut follower: Option<&mut (dyn FrameFollower + '_)>) -> Result<GpuFrame, GpuError> {
        if let Some(frame) = self.in_flight.iter().find(|i| i.spec.followed != follower.is_some()) {
            let how = if frame.spec.followed { "with" } else { "without" };
            return Err(GpuError::Step(format!(
                "frame {} was submitted {how} a follower: collect it so",
                frame.spec.f
            )));
        }
        for _ in 0..=MAX_REPLAYS {
            if let Some(frame) = self.collect_once(follower.as_deref_mut())? {
                return Ok(frame);
            }
        }
        Err(GpuError::Step(format!("a frame was skipped {MAX_REPLAYS} times for want of substeps")))
    }

    /// [`Self::collect`] once: `None` when the frame was skipped and has been resubmitted.
    fn collect_once(&mut self, follower: Option<&mut (dyn FrameFollower + '_)>) -> Result<Option<GpuFrame>, GpuError> {
        let Some(InFlight { spec, emitted, slot, guess, read }) = self.in_flight.pop_front() else {
            return Err(GpuError::Step("no frame in flight to collect".into()));
        };
        let ctx = self.solver.context().clone();
        let parts = read.wait(&ctx)?;
        let words = |bytes: &[u8]| bytemuck::pod_collect_to_vec::<u8, u32>(bytes);
        let status_words = words(&parts[0]);
        let status = GpuSolver::check_status(&status_words)?;
        let (k, dt) = match spec.substeps {
            Substeps::Fixed { substeps, dt } => (substeps, dt),
            Substeps::Planned { frame_dt, emitted_speed, .. } => match self.solver.planned(&status_words, frame_dt)? {
                Planned::Ran { substeps, dt } => (substeps, dt),
                Planned::Skipped { needed } => {
                    let reference = self.solver.reference_substeps().unwrap_or(needed);
                    let recorded = substeps_to_record(needed, reference, 0);
                    let again = Substeps::Planned { frame_dt, emitted_speed, recorded, reduce_first: false };
                    self.replay(FrameSpec { substeps: again, ..spec }, status_words[STATUS_PLANNED_SPEED], follower)?;
                    return Ok(None);
                }
            },
        };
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
                &self.events[slot].buffer,
                offset,
                (landed - first) as u64 * EVENT_BYTES,
            )?);
        }
        self.last_landed = landed;
        self.collected_events = slot;
        let entering = self.live + emitted;
        self.live = status[STATUS_LIVE] as usize;
        if self.in_flight.is_empty() {
            self.count = self.live;
            self.solver.set_len(self.count)?;
        }
        let wetness = match (spec.snapshot, &self.surfaces) {
            (true, Some(surfaces)) => surfaces.parse_grids(WETNESS_ONLY, &parts[2..])?[0].take(),
            _ => None,
        };
        Ok(Some(GpuFrame { substeps: k, dt, entering, freezes: parse_events(&raw), landed, removed, wetness }))
    }

    /// Replays the skipped frame `first` (planned for the signal speed of f32 bits `speed`)
    /// and every frame submitted after it, which the sticky skip stopped too: none of them
    /// moved, emitted or landed anything — nor did `follower`'s gated work after them — so
    /// the device holds the state before `first`.
    fn replay(
        &mut self,
        first: FrameSpec,
        speed: u32,
        mut follower: Option<&mut (dyn FrameFollower + '_)>,
    ) -> Result<(), GpuError> {
        let ctx = self.solver.context().clone();
        let later: Vec<InFlight> = self.in_flight.drain(..).collect();
        let mut specs = vec![first];
        for frame in later {
            frame.read.wait(&ctx)?;
            specs.push(frame.spec);
        }
        self.solver.clear_skip(speed);
        self.replays += 1;
        self.count = self.live;
        for spec in specs {
            self.record_frame(spec, follower.as_deref_mut())?;
        }
        Ok(())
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
