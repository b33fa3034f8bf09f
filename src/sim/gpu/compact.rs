//! Stream compaction of the GPU's particles (`shaders/mpm_compact.wgsl`,
//! `shaders/mpm_compact_move.wgsl`): the active particles of every per-particle array moved
//! to the front, in index order, and their number written to the solver's status word
//! [`STATUS_LIVE`]. CPU twin: [`crate::sim::MpmSolver::remove_inactive`].
//!
//! The arrays are moved one at a time through one scratch buffer (element → scratch slot
//! `dest_i`, then scratch → array), so the extra memory is one array of the widest element
//! (48 bytes per particle for a `mat3x3`, 64 with a baked recurrence's refinement states), not
//! a second copy of the whole state.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

use super::pipeline::{ComputeKernel, MAX_WORKGROUPS, Slot, grid_stride_groups, storage_buffer};
use super::{GpuContext, GpuError};

const COMMON: &str = include_str!("../../../shaders/mpm_common.wgsl");
const SCAN_SHADER: &str = include_str!("../../../shaders/mpm_compact.wgsl");
const MOVE_SHADER: &str = include_str!("../../../shaders/mpm_compact_move.wgsl");
/// Particles per block of the scan (`SCAN_BLOCK` in the WGSL).
const BLOCK: usize = 256;
/// Threads per workgroup of the move (`WORKGROUP` in the WGSL).
const MOVE_WORKGROUP: usize = 64;
/// The status word the new particle count is written to (`STATUS_LIVE` in the WGSL).
pub const STATUS_LIVE: usize = 2;
/// The most particles one compaction takes: the scan's one workgroup per block of 256.
pub const MAX_PARTICLES: usize = BLOCK * MAX_WORKGROUPS;

/// `CompactParams` of the WGSL.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct CompactParams {
    count: u32,
    words: u32,
    pad: [u32; 2],
}

/// One array the compaction moves.
struct Move {
    array: wgpu::Buffer,
    words: u32,
    params: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
}

/// The compaction of a fixed set of per-particle arrays (see the module notes).
pub struct GpuCompaction {
    ctx: Arc<GpuContext>,
    capacity: usize,
    params: wgpu::Buffer,
    count: ComputeKernel,
    scan: ComputeKernel,
    place: ComputeKernel,
    clear: ComputeKernel,
    /// The bind groups of `count`, `scan`, `place` and `clear` (one per pipeline layout).
    scan_groups: [wgpu::BindGroup; 4],
    moves: Vec<Move>,
    scratch: wgpu::Buffer,
    mover: ComputeKernel,
}

impl GpuCompaction {
    /// The compaction of `arrays` (each a buffer with its element size in 4-byte words),
    /// keeping the particles whose `flags` word has the active bit, for up to `capacity`
    /// particles; the new count goes to word [`STATUS_LIVE`] of `status`.
    pub fn new(
        ctx: Arc<GpuContext>,
        flags: &wgpu::Buffer,
        status: &wgpu::Buffer,
        arrays: &[(&wgpu::Buffer, u32)],
        capacity: usize,
    ) -> Result<Self, GpuError> {
        if capacity > MAX_PARTICLES {
            return Err(GpuError::TooLarge {
                what: "particles to compact",
                bytes: capacity as u64,
                limit: MAX_PARTICLES as u64,
            });
        }
        let device = &ctx.device;
        let capacity = capacity.max(1);
        let buffer = |label: &str, size: u64| storage_buffer(device, label, size);
        let uniform = |label: &str, words: u32| {
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytemuck::bytes_of(&CompactParams { count: 0, words, pad: [0; 2] }),
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            })
        };
        let block_sums = buffer("compact block sums", (capacity.div_ceil(BLOCK) * 4) as u64);
        let dest = buffer("compact destinations", (capacity * 4) as u64);
        let widest = arrays.iter().map(|&(_, w)| w).max().unwrap_or(1);
        let scratch = buffer("compact scratch", capacity as u64 * u64::from(widest) * 4);
        let params = uniform("compact params", 0);
        let scan_slots = [Slot::Uniform, Slot::Write, Slot::Write, Slot::Write, Slot::Write];
        let scan_source = format!("{COMMON}\n{SCAN_SHADER}");
        let count = ComputeKernel::new(&ctx, "compact_count", &scan_source, "compact_count", &scan_slots)?;
        let scan = ComputeKernel::new(&ctx, "compact_scan", &scan_source, "compact_scan", &scan_slots)?;
        let place = ComputeKernel::new(&ctx, "compact_place", &scan_source, "compact_place", &scan_slots)?;
        let clear = ComputeKernel::new(&ctx, "compact_clear_tail", &scan_source, "compact_clear_tail", &scan_slots)?;
        let scan_buffers = [&params, flags, &block_sums, &dest, status];
        let scan_groups = [&count, &scan, &place, &clear].map(|k| k.bind(&ctx, &scan_buffers));
        let move_slots = [Slot::Uniform, Slot::Read, Slot::Read, Slot::Write];
        let move_source = format!("{COMMON}\n{MOVE_SHADER}");
        let mover = ComputeKernel::new(&ctx, "compact_move", &move_source, "compact_move", &move_slots)?;
        let moves = arrays
            .iter()
            .map(|&(array, words)| {
                let params = uniform("compact move params", words);
                let bind_group = mover.bind(&ctx, &[&params, &dest, array, &scratch]);
                Move { array: array.clone(), words, params, bind_group }
            })
            .collect();
        Ok(Self { ctx, capacity, params, count, scan, place, clear, scan_groups, moves, scratch, mover })
    }

    /// Records the compaction of the first `count` particles into `encoder` (the uniforms are
    /// written now, so they hold when the encoder is submitted).
    pub fn record(&self, encoder: &mut wgpu::CommandEncoder, count: usize) -> Result<(), GpuError> {
        if count > self.capacity {
            return Err(GpuError::Step(format!("compacting {count} particles in buffers of {}", self.capacity)));
        }
        let q = &self.ctx.queue;
        let n = count as u32;
        q.write_buffer(&self.params, 0, bytemuck::bytes_of(&CompactParams { count: n, words: 0, pad: [0; 2] }));
        let blocks = count.div_ceil(BLOCK).max(1) as u32;
        let [count_group, scan_group, place_group, clear_group] = &self.scan_groups;
        self.count.dispatch(encoder, count_group, blocks);
        self.scan.dispatch(encoder, scan_group, 1);
        self.place.dispatch(encoder, place_group, blocks);
        let groups = grid_stride_groups(count, MOVE_WORKGROUP);
        for m in &self.moves {
            q.write_buffer(&m.params, 0, bytemuck::bytes_of(&CompactParams { count: n, words: m.words, pad: [0; 2] }));
            self.mover.dispatch(encoder, &m.bind_group, groups);
            let bytes = u64::from(n) * u64::from(m.words) * 4;
            if bytes > 0 {
                encoder.copy_buffer_to_buffer(&self.scratch, 0, &m.array, 0, bytes);
            }
        }
        self.clear.dispatch(encoder, clear_group, grid_stride_groups(count, BLOCK));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use glam::Vec3;

    use super::*;
    use crate::rng::SplitMix64;
    use crate::sim::gpu::GpuSolver;
    use crate::sim::{MaterialKind, MaterialParams, MaterialSpec, MpmSolver, SolverConfig};

    /// A solver of `n` snow particles, a few substeps in (C, F, τ not trivial), with the
    /// particles `dead(i)` frozen.
    fn solver(n: usize, dead: impl Fn(usize) -> bool) -> MpmSolver {
        let config = SolverConfig {
            resolution: 32,
            gravity: Vec3::new(0.0, -9.8, 0.0),
            ground_height: Some(0.1),
            walls: true,
            dispersed: false,
        };
        let mut s = MpmSolver::new(config).expect("solver");
        let spec = MaterialSpec::new(MaterialKind::Snow, 0.14, 0.2, 400.0);
        let m = s.add_material(MaterialParams::new(&spec).expect("material")).expect("add");
        let mut rng = SplitMix64::new(n as u64);
        let xs: Vec<Vec3> = (0..n)
            .map(|_| Vec3::new(rng.range_f32(0.2, 0.8), rng.range_f32(0.2, 0.6), rng.range_f32(0.2, 0.8)))
            .collect();
        let vs: Vec<Vec3> = (0..n).map(|_| Vec3::new(rng.range_f32(-1.0, 1.0), -1.0, 0.0)).collect();
        s.add_particles(&xs, &vs, m).expect("particles");
        for _ in 0..2 {
            s.substep(2e-4);
        }
        for i in (0..n).filter(|&i| dead(i)) {
            s.freeze(i).expect("freeze");
        }
        s
    }

    type Case = (usize, Box<dyn Fn(usize) -> bool>);

    /// The GPU compaction keeps exactly the CPU's `remove_inactive` survivors, bit for bit and
    /// in order, across block edges, a multi-block scan run per thread, all-dead and all-live,
    /// and leaves every slot past them unflagged.
    #[test]
    fn compaction_keeps_the_cpu_survivors_in_order() {
        let Some(ctx) = crate::sim::gpu::tests::context() else { return };
        let mut rng = SplitMix64::new(9);
        let pattern: Vec<bool> = (0..70_001).map(|_| rng.next_f32() < 0.37).collect();
        let cases: [Case; 5] = [
            (1, Box::new(|_| false)),
            (257, Box::new(|i| i % 3 == 0)),
            (1000, Box::new(|_| true)),
            (70_001, Box::new(move |i| pattern[i])),
            (513, Box::new(|i| i < 256)),
        ];
        for (n, dead) in cases {
            let mut cpu = solver(n, dead);
            let gpu = GpuSolver::from_cpu(ctx.clone(), &cpu).expect("upload");
            let b = gpu.buffers();
            let st = b.state;
            let arrays = [(st.x, 4), (st.v, 4), (st.c, 12), (st.f, 12), (st.tau, 12), (st.flags, 1)];
            let compaction =
                GpuCompaction::new(ctx.clone(), st.flags, b.status, &arrays, gpu.capacity()).expect("build");
            let mut encoder = ctx.device.create_command_encoder(&Default::default());
            compaction.record(&mut encoder, n).expect("record");
            ctx.queue.submit([encoder.finish()]);
            let live = gpu.read_status().expect("status")[STATUS_LIVE] as usize;
            cpu.remove_inactive();
            assert_eq!(live, cpu.len(), "{n} particles: survivors");
            let got = gpu.particles().expect("read");
            let p = &cpu.particles;
            for i in 0..live {
                let same = got.x[i] == p.x[i]
                    && got.v[i] == p.v[i]
                    && got.c[i] == p.c[i]
                    && got.f[i] == p.f[i]
                    && got.tau[i] == p.tau[i]
                    && got.jp[i] == p.jp[i]
                    && got.active[i];
                assert!(same, "{n} particles: survivor {i} differs ({} vs {})", got.x[i], p.x[i]);
            }
            // The slots the survivors left hold no particle.
            let tail = (live..n).find(|&i| got.active[i] || got.left[i]);
            assert_eq!(tail, None, "{n} particles: a slot past the {live} survivors is flagged");
        }
    }

    #[test]
    fn the_shader_constants_are_the_rust_ones() {
        use crate::wgsl_consts::wgsl_constant;
        assert_eq!(wgsl_constant(SCAN_SHADER, "SCAN_BLOCK").map(|v| v[0] as usize), Some(BLOCK));
        assert_eq!(wgsl_constant(COMMON, "STATUS_LIVE").map(|v| v[0] as usize), Some(STATUS_LIVE));
        assert_eq!(wgsl_constant(COMMON, "WORKGROUP").map(|v| v[0] as usize), Some(MOVE_WORKGROUP));
    }
}
