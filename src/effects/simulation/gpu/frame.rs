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
use crate::sim::gpu::compact::STATUS_LIVE;
use crate::sim::gpu::{GpuError, GpuSolver, PendingRead, STATUS_MAX_SPEED};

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

/// A frame whose kernels and status read are submitted.
pub(in crate::effects::simulation) struct InFlight {
    substeps: u32,
    dt: f32,
    entering: usize,
    /// Events read with the status.
    guess: usize,
    read: PendingRead,
}

impl ResidentGpu {
    /// Submits frame `f`: its substeps, then the freeze rule, snapping, accumulation, the
    /// surface grids and compaction, and the read of its status. `emitted_speed` is the
    /// largest signal speed of the particles emitted since the last frame (m/s;
    /// [`super::super::WeatherSimulation`] computes it from the batch plan): with the
    /// survivors' speed carried from the last frame it gives the substeps without a wait;
    /// the first frame on new buffers reduces it on the GPU and waits.
    pub fn submit(&mut self, f: u32, frame_dt: f32, emitted_speed: f32) -> Result<(), GpuError> {
        self.settled()?;
        let substeps = match self.carried_speed {
            Some(carried) => self.solver.plan_frame_at(frame_dt, carried.max(emitted_speed))?,
            None => self.solver.plan_frame(frame_dt)?,
        };
        self.record_end_frame(f, substeps, frame_dt / substeps as f32)
    }

    /// Runs frame `f`'s `substeps` substeps of the length set last, then the end of the
    /// frame, and collects it (0 substeps: the end of a frame alone, for the tests).
    #[cfg(test)]
    pub fn end_frame(&mut self, f: u32, substeps: u32) -> Result<GpuFrame, GpuError> {
        self.settled()?;
        self.record_end_frame(f, substeps, 0.0)?;
        self.collect()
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

    fn record_end_frame(&mut self, f: u32, substeps: u32, dt: f32) -> Result<(), GpuError> {
        let entering = self.count;
        let ctx = self.solver.context().clone();
        self.kept.freeze_uniform.count = self.count as u32;
        ctx.queue.write_buffer(&self.freeze_buffer, 0, bytemuck::bytes_of(&self.kept.freeze_uniform));
        ctx.queue.write_buffer(&self.events, 0, &[0u8; EVENTS_HEADER as usize]);
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        self.solver.record_substeps(&mut encoder, substeps);
        let groups = groups(self.count);
        self.freeze.dispatch(&mut encoder, &self.freeze_group, groups);
        if self.kept.accumulate {
            self.record_deposit(&mut encoder, groups);
        }
        if let Some(surfaces) = &mut self.surfaces {
            surfaces.record(&mut encoder, &self.events, self.count, self.solver.buffers().status, f);
        }
        // The survivors' signal speed (the freeze kernel has cleared the others' active
        // flags), for the next frame's substeps.
        self.solver.record_max_speed(&mut encoder);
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
        let read =
            ctx.begin_read(&[(status_buffer, 0, 16), (&self.events, 0, EVENTS_HEADER + guess as u64 * EVENT_BYTES)]);
        self.in_flight = Some(InFlight { substeps, dt, entering, guess, read });
        Ok(())
    }

    /// Takes the frame in flight's status and events (blocking only while the device is
    /// still at work on it).
    pub fn collect(&mut self) -> Result<GpuFrame, GpuError> {
        let Some(InFlight { substeps, dt, entering, guess, read }) = self.in_flight.take() else {
            return Err(GpuError::Step("no frame in flight to collect".into()));
        };
        let ctx = self.solver.context().clone();
        let parts = read.wait(&ctx)?;
        let words = |bytes: &[u8]| bytemuck::pod_collect_to_vec::<u8, u32>(bytes);
        let status = GpuSolver::check_status(&words(&parts[0]))?;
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
        Ok(GpuFrame { substeps, dt, entering, freezes, landed, removed })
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
