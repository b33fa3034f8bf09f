//! The freeze events' buffers: one per frame in flight. A frame's freeze kernel appends its
//! collided particles to its own buffer, which its deposit and surface kernels read and its
//! status read copies; once the frame is collected, the collided look kernel reads it
//! ([`ResidentGpu::events`]). With several frames in flight (`frame`'s module notes), each
//! writes a buffer no other frame in flight uses, so a frame's events are still there when
//! it is collected after later frames were submitted. Buffers are made as the depth of frames
//! in flight first needs them.

use super::{EVENT_BYTES, EVENTS_HEADER, ResidentGpu};
use crate::sim::gpu::pipeline::storage_buffer;

/// One frame's freeze-events buffer and the bind groups of the kernels that write and read it.
pub(super) struct EventsSlot {
    /// A 16-byte header (landed, removed, two pad words), then the events.
    pub buffer: wgpu::Buffer,
    /// The freeze kernel's bind group, appending to `buffer`.
    pub freeze_group: wgpu::BindGroup,
    /// The deposit and fold kernels' bind groups, reading `buffer`.
    pub deposit_groups: [wgpu::BindGroup; 2],
}

impl ResidentGpu {
    /// A new events buffer with room for every particle the buffers hold, and its bind groups.
    pub(super) fn events_slot(&self) -> EventsSlot {
        let ctx = self.solver.context();
        let capacity = self.solver.capacity() as u64;
        let buffer = storage_buffer(&ctx.device, "weather freeze events", EVENTS_HEADER + capacity * EVENT_BYTES);
        let b = self.solver.buffers();
        let freeze_group = self.freeze.bind(
            ctx,
            &[
                b.params,
                &self.freeze_buffer,
                &self.distance_info,
                b.state.x,
                &self.prev,
                b.state.flags,
                &self.distance_values,
                &self.kept.footprint,
                b.static_mass,
                &buffer,
                &self.ids,
            ],
        );
        let deposit_buffers = [b.params, &self.deposit_buffer, &buffer, b.grid, b.static_mass, b.status];
        let deposit_groups = [self.deposit.bind(ctx, &deposit_buffers), self.fold.bind(ctx, &deposit_buffers)];
        EventsSlot { buffer, freeze_group, deposit_groups }
    }

    /// An events slot no frame in flight writes (made when all are taken).
    pub(super) fn free_events_slot(&mut self) -> usize {
        let taken = |i: usize| self.in_flight.iter().any(|f| f.events_slot() == i);
        if let Some(i) = (0..self.events.len()).find(|&i| !taken(i)) {
            return i;
        }
        let slot = self.events_slot();
        self.events.push(slot);
        self.events.len() - 1
    }
}
