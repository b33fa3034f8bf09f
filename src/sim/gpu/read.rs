//! Read-backs from the device: copies into a mappable staging buffer, then a map.
//!
//! [`GpuContext::read_ranges`] waits for its copies at once. [`GpuContext::begin_read`]
//! submits them and returns a [`PendingRead`] that a caller collects later: its
//! [`is_done`](PendingRead::is_done) polls the device without blocking, and
//! [`wait`](PendingRead::wait) blocks only when the device is still busy. That lets a frame's
//! status be read while the host does other work (the plugin's overlapped GPU frames).
//! Every read-back is counted ([`GpuContext::reads`]), and so is every one that had to block
//! the host ([`GpuContext::blocked`]).

use std::sync::atomic::Ordering;
use std::sync::{Arc, Condvar, Mutex};

use super::{GpuContext, GpuError};

/// A read-back whose copies are submitted and whose mapping is requested.
pub struct PendingRead {
    /// The staging buffer holding the ranges back to back (`None`: nothing to read).
    staging: Option<wgpu::Buffer>,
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
                sizes,
                submission: None,
                mapped: Arc::default(),
                outcome: Some(Ok(())),
            };
        }
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("read-back"),
            size: total,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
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
        staging.map_async(wgpu::MapMode::Read, .., move |r| done.set(r.map_err(|e| e.to_string())));
        self.reads.fetch_add(1, Ordering::Relaxed);
        PendingRead { staging: Some(staging), sizes, submission: Some(submission), mapped, outcome: None }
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
        let mapped = staging.get_mapped_range(..);
        let mut out = Vec::with_capacity(self.sizes.len());
        let mut at = 0usize;
        for &bytes in &self.sizes {
            out.push(mapped[at..at + bytes as usize].to_vec());
            at += bytes as usize;
        }
        drop(mapped);
        staging.unmap();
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
