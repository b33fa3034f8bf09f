//! Read-backs from the device: copies into a mappable staging buffer, then a map.
//!
//! [`GpuContext::read_ranges`] waits for its copies at once. [`GpuContext::begin_read`]
//! submits them and returns a [`PendingRead`] that a caller collects later: its
//! [`is_done`](PendingRead::is_done) polls the device without blocking, and
//! [`wait`](PendingRead::wait) blocks only when the device is still busy. That lets a frame's
//! status be read while the host does other work (the plugin's overlapped GPU frames).
//! Every read-back is counted ([`GpuContext::reads`]), and so is every one that had to block
//! the host ([`GpuContext::blocked`]).
//!
//! The staging buffers are pooled (`StagingPool`): a finished read gives its buffer back, and
//! the next read takes the smallest free one that holds it, so a run's per-frame reads —
//! each frame's status, events header and guessed events, ~100 bytes to a few KiB — allocate
//! nothing once the pool holds a buffer per frame in flight. New buffers are a power of two
//! of at least [`MIN_STAGING_BYTES`]; at most [`POOLED_STAGING`] buffers of at most
//! [`MAX_POOLED_STAGING_BYTES`] each are kept, larger reads (whole particle arrays) allocate
//! and free their own.

use std::sync::atomic::Ordering;
use std::sync::{Arc, Condvar, Mutex};

use super::{GpuContext, GpuError};

/// Smallest staging buffer made (bytes): a frame's status and events header fit in 64.
pub const MIN_STAGING_BYTES: u64 = 256;
/// Staging buffers the pool keeps: one per frame in flight (at most eight,
/// `effects::simulation::MAX_FRAMES_IN_FLIGHT`) for each of two runs on one device.
pub const POOLED_STAGING: usize = 16;
/// Largest staging buffer the pool keeps (bytes): a frame's guessed events (64 bytes each)
/// for ~16,000 landings a frame, 30× the reference snowfall's.
pub const MAX_POOLED_STAGING_BYTES: u64 = 1 << 20;

/// The free staging buffers (see the module notes).
#[derive(Default)]
pub(super) struct StagingPool {
    free: Mutex<Vec<wgpu::Buffer>>,
    /// Staging buffers made so far.
    made: std::sync::atomic::AtomicU64,
}

impl StagingPool {
    /// The smallest free buffer of at least `bytes`, else a new one.
    fn take(&self, device: &wgpu::Device, bytes: u64) -> wgpu::Buffer {
        let mut free = self.free.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let best = free.iter().enumerate().filter(|(_, b)| b.size() >= bytes).min_by_key(|(_, b)| b.size());
        if let Some((i, _)) = best {
            return free.swap_remove(i);
        }
        drop(free);
        self.made.fetch_add(1, Ordering::Relaxed);
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("read-back"),
            size: bytes.next_power_of_two().max(MIN_STAGING_BYTES),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// Keeps an unmapped `buffer` for a later read (dropped when too large or the pool full).
    fn give(&self, buffer: wgpu::Buffer) {
        let mut free = self.free.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if buffer.size() <= MAX_POOLED_STAGING_BYTES && free.len() < POOLED_STAGING {
            free.push(buffer);
        }
    }
}

/// A read-back whose copies are submitted and whose mapping is requested.
pub struct PendingRead {
    /// The staging buffer holding the ranges back to back from its start (`None`: nothing to
    /// read).
    staging: Option<wgpu::Buffer>,
    /// Bytes of the ranges together.
    total: u64,
    /// Bytes of each range, in order.
    sizes: Vec<u64>,
    /// The submission of the copies.
    submission: Option<wgpu::SubmissionIndex>,
    /// The map's completion, set by its callback. The callback runs inside *some* poll of the
    /// device — on a shared device (Bevy's, or the tests') possibly another thread's, which
    /// may still be about to call it when our own wait returns — hence the condition variable.
    mapped: Arc<Mapped>,
    /// Its outcome, once received.
    outcome: Option<Result<(), String>>,
}

impl GpuContext {
    /// Submits copies of each `(buffer, offset, bytes)` range (offsets and sizes multiples of
    /// 4; the buffers need `COPY_SRC`) into one staging buffer and requests its mapping.
    pub fn begin_read(&self, ranges: &[(&wgpu::Buffer, u64, u64)]) -> PendingRead {
        let sizes: Vec<u64> = ranges.iter().map(|r| r.2).collect();
        let total: u64 = sizes.iter().sum();
        if total == 0 {
            return PendingRead {
                staging: None,
                total,
                sizes,
                submission: None,
                mapped: Arc::default(),
                outcome: Some(Ok(())),
            };
        }
        let staging = self.staging.take(&self.device, total);
        let mut encoder = self.device.create_command_encoder(&Default::default());
        let mut at = 0;
        for &(buffer, offset, bytes) in ranges {
            if bytes > 0 {
                encoder.copy_buffer_to_buffer(buffer, offset, &staging, at, bytes);
            }
            at += bytes;
        }
        let submission = self.queue.submit([encoder.finish()]);
        let mapped = Arc::new(Mapped::default());
        let done = mapped.clone();
        staging.map_async(wgpu::MapMode::Read, ..total, move |r| done.set(r.map_err(|e| e.to_string())));
        self.reads.fetch_add(1, Ordering::Relaxed);
        PendingRead { staging: Some(staging), total, sizes, submission: Some(submission), mapped, outcome: None }
    }

    /// Copies each `(buffer, offset, bytes)` range (offsets and sizes multiples of 4) back to
    /// the host with one wait on the device: the ranges' bytes, in order.
    pub fn read_ranges(&self, ranges: &[(&wgpu::Buffer, u64, u64)]) -> Result<Vec<Vec<u8>>, GpuError> {
        self.begin_read(ranges).wait(self)
    }

    /// Copies the first `bytes` of `buffer` (which needs `COPY_SRC`) back to the host.
    pub fn read_buffer<T: bytemuck::Pod>(&self, buffer: &wgpu::Buffer, bytes: u64) -> Result<Vec<T>, GpuError> {
        self.read_buffer_range(buffer, 0, bytes)
    }

    /// Copies `bytes` of `buffer` from byte `offset` (multiples of 4) back to the host.
    pub fn read_buffer_range<T: bytemuck::Pod>(
        &self,
        buffer: &wgpu::Buffer,
        offset: u64,
        bytes: u64,
    ) -> Result<Vec<T>, GpuError> {
        let mut parts = self.read_ranges(&[(buffer, offset, bytes)])?;
        Ok(bytemuck::pod_collect_to_vec::<u8, T>(&parts.pop().unwrap_or_default()))
    }

    /// Read-backs so far, each one synchronisation with the device: what a frame costs in
    /// synchronisation, counted for the tests.
    pub fn reads(&self) -> u64 {
        self.reads.load(Ordering::Relaxed)
    }

    /// Read-backs collected while the device was still working on them, so that the host
    /// blocked ([`PendingRead::wait`]); a read collected after [`PendingRead::is_done`] said
    /// yes never blocks.
    pub fn blocked(&self) -> u64 {
        self.blocked.load(Ordering::Relaxed)
    }

    /// Staging buffers made for read-backs so far (the rest reused a pooled one).
    pub fn staging_buffers_made(&self) -> u64 {
        self.staging.made.load(Ordering::Relaxed)
    }
}

impl PendingRead {
    /// Whether the read has arrived, polling the device once without blocking.
    pub fn is_done(&mut self, ctx: &GpuContext) -> Result<bool, GpuError> {
        if self.outcome.is_none() {
            ctx.device.poll(wgpu::PollType::Poll).map_err(|e| GpuError::ReadBack(e.to_string()))?;
            self.outcome = self.mapped.get();
        }
        Ok(self.outcome.is_some())
    }

    /// The ranges' bytes, in order, blocking until the device has copied them when it has
    /// not yet (counted in [`GpuContext::blocked`]).
    pub fn wait(mut self, ctx: &GpuContext) -> Result<Vec<Vec<u8>>, GpuError> {
        if !self.is_done(ctx)? {
            ctx.blocked.fetch_add(1, Ordering::Relaxed);
            let submission_index = self.submission.clone();
            ctx.device
                .poll(wgpu::PollType::Wait { submission_index, timeout: None })
                .map_err(|e| GpuError::ReadBack(e.to_string()))?;
            self.outcome = Some(self.mapped.wait());
        }
        match self.outcome.take() {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(GpuError::ReadBack(e)),
            None => return Err(GpuError::ReadBack("the staging buffer was never mapped".into())),
        }
        let Some(staging) = self.staging.take() else { return Ok(self.sizes.iter().map(|_| Vec::new()).collect()) };
        let mapped = staging.get_mapped_range(..self.total);
        let mut out = Vec::with_capacity(self.sizes.len());
        let mut at = 0usize;
        for &bytes in &self.sizes {
            out.push(mapped[at..at + bytes as usize].to_vec());
            at += bytes as usize;
        }
        drop(mapped);
        staging.unmap();
        ctx.staging.give(staging);
        Ok(out)
    }
}

/// A map's outcome, once its callback has run.
#[derive(Default)]
struct Mapped {
    outcome: Mutex<Option<Result<(), String>>>,
    set: Condvar,
}

impl Mapped {
    fn set(&self, outcome: Result<(), String>) {
        *self.outcome.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = Some(outcome);
        self.set.notify_all();
    }

    /// The outcome, if the callback has run.
    fn get(&self) -> Option<Result<(), String>> {
        self.outcome.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone()
    }

    /// The outcome, waiting for the callback: only after the device has finished the copies,
    /// when the callback is run or about to be by whichever thread polled.
    fn wait(&self) -> Result<(), String> {
        let mut guard = self.outcome.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        loop {
            if let Some(outcome) = guard.as_ref() {
                return outcome.clone();
            }
            guard = self.set.wait(guard).unwrap_or_else(std::sync::PoisonError::into_inner);
        }
    }
}

#[cfg(test)]
mod tests {
    use wgpu::util::DeviceExt;

    use super::*;

    /// The pool hands out the smallest free buffer that holds a read, makes one (a power of
    /// two, at least [`MIN_STAGING_BYTES`]) only when none does, and keeps at most
    /// [`POOLED_STAGING`] buffers of at most [`MAX_POOLED_STAGING_BYTES`].
    #[test]
    fn the_staging_pool_reuses_the_smallest_buffer_that_fits() {
        let Some(ctx) = super::super::tests::context() else { return };
        let pool = StagingPool::default();
        let made = || pool.made.load(Ordering::Relaxed);
        let a = pool.take(&ctx.device, 100);
        assert_eq!((a.size(), made()), (MIN_STAGING_BYTES, 1));
        let b = pool.take(&ctx.device, 300);
        assert_eq!((b.size(), made()), (512, 2), "the first is still out");
        pool.give(b);
        pool.give(a);
        assert_eq!(pool.take(&ctx.device, 200).size(), 256, "the smallest that fits");
        assert_eq!(pool.take(&ctx.device, 257).size(), 512);
        assert_eq!(made(), 2, "both reused");
        pool.give(pool.take(&ctx.device, 2 * MAX_POOLED_STAGING_BYTES));
        let many: Vec<wgpu::Buffer> = (0..POOLED_STAGING + 3).map(|_| pool.take(&ctx.device, 8)).collect();
        many.into_iter().for_each(|b| pool.give(b));
        let free = pool.free.lock().expect("pool");
        assert_eq!(free.len(), POOLED_STAGING, "a full pool drops the rest");
        assert!(free.iter().all(|b| b.size() <= MAX_POOLED_STAGING_BYTES), "too large to keep");
    }

    /// Reads through pooled buffers give exactly their ranges' bytes: a small read into a
    /// buffer a larger one used before shows none of the older bytes, and ranges of two
    /// buffers come back in order.
    #[test]
    fn reads_through_reused_staging_buffers_give_exactly_their_bytes() {
        let Some(ctx) = super::super::tests::context() else { return };
        let buffer = |words: &[u32]| {
            ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: None,
                contents: bytemuck::cast_slice(words),
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            })
        };
        let big: Vec<u32> = (0..1000).collect();
        let small: Vec<u32> = (0..10).map(|i| 7_000 + i).collect();
        let (a, b) = (buffer(&big), buffer(&small));
        for _ in 0..3 {
            let got: Vec<u32> = ctx.read_buffer(&a, 4000).expect("big");
            assert_eq!(got, big);
            let got: Vec<u32> = ctx.read_buffer_range(&b, 8, 12).expect("small");
            assert_eq!(got, small[2..5]);
            let parts = ctx.read_ranges(&[(&b, 0, 8), (&a, 3992, 8)]).expect("two");
            let words: Vec<Vec<u32>> = parts.iter().map(|p| bytemuck::pod_collect_to_vec(p)).collect();
            assert_eq!(words, [vec![7_000, 7_001], vec![998, 999]]);
        }
    }
}
