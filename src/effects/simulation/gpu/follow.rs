//! Work recorded after every resident frame, on the particles as the frame leaves them, that
//! runs only where the frame ran: a baked recurrence (`dynamics::GpuRecurrence`, which
//! implements [`FrameFollower`]) steps each particle's state from the frame's positions.
//!
//! [`super::ResidentGpu::submit`] calls the follower right after submitting the frame, so the
//! queue runs it between that frame and the next — the recurrence of frame t then sees frame
//! t's particles even with later frames already recorded. A frame the GPU skips (too few
//! substeps recorded, `sim::gpu::plan`) must not step the states either: it did not move the
//! particles, and a recurrence step cannot be undone by the replay. So the follower's
//! state-writing dispatches run from the frame's indirect arguments ([`FrameGate`]), which
//! the plan kernel sets to the follower's workgroups when the frame runs and to zero when it
//! is skipped; the replay of a skipped frame calls the follower again after each frame it
//! records. Over the frame's slots — a bound on its particles; the rows past the survivors
//! hold no particle and are stepped harmlessly, each row being independent of the others.

use super::GpuParticles;
use crate::sim::gpu::GpuError;

/// Where a follower's state-writing dispatches read their workgroups: the frame's indirect
/// arguments, [`FrameFollower::workgroups`] when the frame runs, zero when it is skipped.
#[derive(Debug, Clone, Copy)]
pub struct FrameGate<'a> {
    /// The indirect-arguments buffer (x, y, z workgroups at `offset`).
    pub args: &'a wgpu::Buffer,
    /// Byte offset of the follower's arguments.
    pub offset: u64,
}

/// Work that follows every resident frame (see the module notes).
pub trait FrameFollower {
    /// Workgroups of its gated dispatches for a frame over `slots` particle slots (their
    /// kernels must loop over their rows for any non-zero count: passes reuse the count).
    fn workgroups(&self, slots: usize) -> u32;

    /// Records and submits its work on `particles` after frame `f`; the dispatches that write
    /// state run from `gate` when given (a planned frame), directly otherwise.
    fn follow(&mut self, particles: &GpuParticles<'_>, f: u32, gate: Option<FrameGate<'_>>) -> Result<(), GpuError>;
}
