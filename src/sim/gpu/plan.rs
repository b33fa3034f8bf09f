//! A frame's substeps chosen on the GPU ([`GpuSolver::record_planned_frame`]): the plan kernel
//! (`shaders/mpm_plan.wgsl`, whose notes give the math) reads the largest signal speed where
//! the last frame left it, picks the CPU rule's substep count from a table the CPU built with
//! that rule ([`SubstepTable`]), and sets the indirect arguments of the substeps the encoder
//! recorded, so the host records a frame without knowing its speed. A frame that needs more
//! substeps than were recorded is skipped whole and replayed ([`Planned::Skipped`]).

use bytemuck::{Pod, Zeroable};

use super::pipeline::{ComputeKernel, Slot, storage_buffer};
use super::solver::{Kernel, WORKGROUP};
use super::{GpuError, GpuSolver, STATUS_MAX_SPEED};
use crate::sim::solver::{cfl_dt_for, substeps_for};

/// Status word: the substeps the last planned frame ran (0: skipped; `STATUS_SUBSTEPS` of
/// `mpm_common.wgsl`).
pub const STATUS_SUBSTEPS: usize = 3;
/// Status word: non-zero once a planned frame was skipped, until the host replays it.
pub const STATUS_SKIPPED: usize = 4;
/// Status word: the f32 bits of the signal speed the last frame was planned for.
pub const STATUS_PLANNED_SPEED: usize = 5;
/// Words of the solver's status buffer (the six above and the overflow, speed and live words,
/// rounded up to 32 bytes).
pub const STATUS_WORDS: usize = 8;
/// Indirect-argument slots for the caller's dispatches that run only in a frame that is not
/// skipped (`FRAME_ARGS` of the WGSL; [`frame_args_offset`]).
pub const FRAME_ARGS: usize = 5;
/// [`FRAME_ARGS`] rounded up to whole `vec4`s: the plan uniform's `frame` groups.
const FRAME_ARGS_WORDS: usize = FRAME_ARGS.next_multiple_of(4);
const _: () = assert!(FRAME_ARGS_WORDS == 8, "mpm_plan.wgsl's `frame: array<vec4<u32>, 2>`");
/// Bytes of one indirect dispatch's arguments (x, y, z workgroups).
const ARGS_BYTES: u64 = 12;
/// Substeps a frame records beyond those the last frame ran, at least: room for the signal
/// speed to grow by a quarter (or two substeps) before a frame is skipped and replayed.
pub const SUBSTEP_HEADROOM_MIN: u32 = 2;
/// The headroom as a fraction of the last frame's substeps (1/4).
pub const SUBSTEP_HEADROOM_DIVISOR: u32 = 4;

/// The byte offset, in [`GpuSolver::frame_args`], of the caller's conditional dispatch `slot`
/// (`< FRAME_ARGS`).
pub fn frame_args_offset(slot: usize) -> u64 {
    slot as u64 * ARGS_BYTES
}

/// The byte offset of substep `i`'s dispatch `c` (particles, nodes, one, blocks).
fn substep_args_offset(i: u32, c: u64) -> u64 {
    (FRAME_ARGS as u64 + 4 * u64::from(i) + c) * ARGS_BYTES
}

/// Substeps to record for a frame `ahead` frames after the one after the last frame
/// collected, which ran `last` (0: none yet, so at least the reference count `reference`):
/// `last` plus [`SUBSTEP_HEADROOM_MIN`] or a quarter of it for each frame from there. A
/// recorded substep the frame does not need costs an empty dispatch per kernel; one too few
/// costs a replay of the frame and of those after it.
pub fn substeps_to_record(last: u32, reference: u32, ahead: usize) -> u32 {
    let base = last.max(reference);
    let step = (base / SUBSTEP_HEADROOM_DIVISOR).max(SUBSTEP_HEADROOM_MIN);
    base.saturating_add(step.saturating_mul(u32::try_from(ahead).unwrap_or(u32::MAX).saturating_add(1)))
}

/// `FramePlan` of `mpm_plan.wgsl`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct PlanUniform {
    emitted_speed: u32,
    recorded: u32,
    reference: u32,
    pad: u32,
    substep: [u32; 4],
    frame: [u32; FRAME_ARGS_WORDS],
}

/// The CPU rule's substeps as a table over the signal speed (`mpm_plan.wgsl`'s notes): entry
/// `k` holds the largest f32 speed whose frame takes at most `k` substeps, bisected on the
/// f32 bits with [`substeps_for`] itself, and the substep's length and stress factor as
/// [`GpuSolver`] sets them. Entries below the reference count are never read.
#[derive(Debug, Clone, PartialEq)]
pub struct SubstepTable {
    /// The fewest substeps of any frame (at rest).
    pub reference: u32,
    /// The most substeps it covers.
    pub recorded: u32,
    /// `[s_k bits, dt bits, stress-factor bits, 0]` for `k = 0 ..= recorded` (below the
    /// reference count, none: a frame recorded with fewer always skips).
    pub entries: Vec<[u32; 4]>,
    /// The frame length's and grid spacing's bits it was built for.
    key: (u32, u32),
}

impl SubstepTable {
    /// The table of frames of `frame_dt` s on a grid of spacing `dx`, up to `recorded`
    /// substeps; `stress(dt)` is the stress factor of a substep of `dt`.
    pub fn build(frame_dt: f32, dx: f32, recorded: u32, stress: impl Fn(f32) -> f32) -> Result<Self, GpuError> {
        let substeps = |speed: f32| substeps_for(frame_dt, cfl_dt_for(speed, dx), dx).ok();
        let reference = substeps(0.0)
            .ok_or_else(|| GpuError::Step(format!("frames of {frame_dt} s need too many substeps at rest")))?;
        let mut entries = vec![[0u32; 4]; recorded as usize + 1];
        for k in reference..=recorded {
            let fits = |bits: u32| substeps(f32::from_bits(bits)).is_some_and(|n| n <= k);
            // fits(0) holds (k ≥ reference); fits(+∞) does not (a zero CFL step).
            let (mut lo, mut hi) = (0u32, f32::INFINITY.to_bits());
            while hi - lo > 1 {
                let mid = lo + (hi - lo) / 2;
                if fits(mid) { lo = mid } else { hi = mid }
            }
            let dt = frame_dt / k as f32;
            entries[k as usize] = [lo, dt.to_bits(), stress(dt).to_bits(), 0];
        }
        Ok(Self { reference, recorded, entries, key: (frame_dt.to_bits(), dx.to_bits()) })
    }

    /// The substeps the kernel picks for `speed` (m/s): the CPU rule's, or `None` beyond
    /// [`Self::recorded`] — the kernel's search, run on the CPU (tests).
    pub fn pick(&self, speed: f32) -> Option<u32> {
        let bits = speed.to_bits();
        (self.reference..=self.recorded).find(|&k| bits <= self.entries[k as usize][0])
    }
}

/// The plan kernel and its buffers (made on a solver's first planned frame).
pub(super) struct Planner {
    kernel: ComputeKernel,
    group: wgpu::BindGroup,
    uniform: wgpu::Buffer,
    table_buffer: wgpu::Buffer,
    planned: wgpu::Buffer,
    args: wgpu::Buffer,
    /// Substeps the table and argument buffers hold room for.
    room: u32,
    /// The table, built up to `room` for the frame length and grid spacing in use.
    table: Option<SubstepTable>,
    /// Substeps the last planned frame recorded.
    recorded: u32,
}

const SHADER: &str = include_str!("../../../shaders/mpm_plan.wgsl");
const COMMON: &str = include_str!("../../../shaders/mpm_common.wgsl");

impl Planner {
    fn new(solver: &GpuSolver, room: u32) -> Result<Self, GpuError> {
        let ctx = &solver.ctx;
        let device = &ctx.device;
        let source = format!("{COMMON}\n{SHADER}");
        use Slot::{Read, Uniform, Write};
        let kernel = ComputeKernel::new(ctx, "mpm_plan", &source, "plan_frame", &[Uniform, Read, Write, Write, Write])?;
        let uniform = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("mpm frame plan"),
            size: std::mem::size_of::<PlanUniform>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let table_buffer = storage_buffer(device, "mpm substep table", (u64::from(room) + 1) * 16);
        let planned = storage_buffer(device, "mpm planned substep", 8);
        let args = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("mpm frame arguments"),
            size: substep_args_offset(room, 0),
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::INDIRECT | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let group = kernel.bind(ctx, &[&uniform, &table_buffer, &solver.status, &planned, &args]);
        Ok(Self { kernel, group, uniform, table_buffer, planned, args, room, table: None, recorded: 0 })
    }
}

/// How a planned frame went ([`GpuSolver::planned`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Planned {
    /// It ran its substeps.
    Ran {
        /// How many.
        substeps: u32,
        /// Their length, s.
        dt: f32,
    },
    /// It needed more substeps than were recorded: nothing moved.
    Skipped {
        /// The substeps the CPU rule gives at the speed it was planned for.
        needed: u32,
    },
}

impl GpuSolver {
    /// Records the plan of a frame of `frame_dt` s whose substeps the GPU chooses: the plan
    /// kernel and the copy of the chosen length into the kernels' parameters; the caller then
    /// records its own work (e.g. the batch's emission, from [`frame_args`](Self::frame_args))
    /// and the `recorded` substeps with [`record_planned_substeps`](Self::record_planned_substeps).
    /// `emitted_speed` is the largest signal speed of particles emitted since the status's
    /// speed was reduced (m/s); `frame_groups` are the groups of the caller's dispatches that
    /// run from [`frame_args`](Self::frame_args) only when the frame is not skipped.
    pub fn record_planned_frame(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        frame_dt: f32,
        emitted_speed: f32,
        recorded: u32,
        frame_groups: [u32; FRAME_ARGS],
    ) -> Result<(), GpuError> {
        if !(frame_dt.is_finite() && frame_dt > 0.0) {
            return Err(GpuError::Step(format!("frame length {frame_dt} s: must be finite and positive")));
        }
        if self.planner.as_ref().is_none_or(|p| p.room < recorded) {
            let room = recorded.max(self.planner.as_ref().map_or(0, |p| 2 * p.room));
            self.planner = Some(Planner::new(self, room)?);
        }
        let key = (frame_dt.to_bits(), self.params.dx.to_bits());
        let (dx, p_vol, inv_dx) = (self.params.dx, self.params.p_vol, self.params.inv_dx);
        let groups = |items: usize| super::pipeline::grid_stride_groups(items, WORKGROUP as usize);
        let substep =
            [groups(self.len()), groups(self.nodes()), 1, self.blocks.min(super::pipeline::MAX_WORKGROUPS) as u32];
        let Some(planner) = self.planner.as_mut() else { return Err(GpuError::Step("no frame planner".into())) };
        let q = &self.ctx.queue;
        // Built once for every count the buffers hold room for: a frame's recorded count,
        // which changes with the depth of frames in flight, is only the kernel's search bound.
        if planner.table.as_ref().is_none_or(|t| t.key != key) {
            let table = SubstepTable::build(frame_dt, dx, planner.room, |dt| stress_factor(dt, p_vol, inv_dx))?;
            q.write_buffer(&planner.table_buffer, 0, bytemuck::cast_slice(&table.entries));
            planner.table = Some(table);
        }
        let reference = planner.table.as_ref().map_or(recorded, |t| t.reference);
        planner.recorded = recorded;
        let mut frame = [0; FRAME_ARGS_WORDS];
        frame[..FRAME_ARGS].copy_from_slice(&frame_groups);
        let uniform = PlanUniform {
            emitted_speed: emitted_speed.max(0.0).to_bits(),
            recorded,
            reference,
            pad: 0,
            substep,
            frame,
        };
        q.write_buffer(&planner.uniform, 0, bytemuck::bytes_of(&uniform));
        planner.kernel.dispatch(encoder, &planner.group, 1);
        let at = std::mem::offset_of!(super::setup::Params, dt) as u64;
        encoder.copy_buffer_to_buffer(&planner.planned, 0, &self.params_buf, at, 8);
        Ok(())
    }

    /// Records the substeps of the frame [`record_planned_frame`](Self::record_planned_frame)
    /// planned, as many as it was told were recorded, each run from its indirect arguments.
    pub fn record_planned_substeps(&self, encoder: &mut wgpu::CommandEncoder) -> Result<(), GpuError> {
        let Some(planner) = self.planner.as_ref() else { return Err(GpuError::Step("no frame planned".into())) };
        if self.p2g_method == super::P2gMethod::Scatter {
            // Every substep in one compute pass (WebGPU orders a dispatch's storage writes
            // before the next dispatch's reads within a pass): one pass a frame instead of
            // three a substep, most of them empty headroom. Later substeps find the grid
            // cleared by the grid update before them.
            encoder.clear_buffer(&self.grid, 0, None);
            let mut pass =
                encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes: None });
            for i in 0..planner.recorded {
                for (k, c) in [(&self.p2g, 0), (&self.grid_update, 1), (&self.g2p, 0)] {
                    pass.set_pipeline(&k.pipeline);
                    pass.set_bind_group(0, &k.bind_group, &[]);
                    pass.dispatch_workgroups_indirect(&planner.args, substep_args_offset(i, c));
                }
            }
            return Ok(());
        }
        for i in 0..planner.recorded {
            self.record_indirect_substep(encoder, &planner.args, i);
        }
        Ok(())
    }

    /// The indirect arguments of the last planned frame: the caller's conditional dispatches
    /// at [`frame_args_offset`] (`None` before the first planned frame).
    pub fn frame_args(&self) -> Option<&wgpu::Buffer> {
        self.planner.as_ref().map(|p| &p.args)
    }

    /// The reference substep count of the last planned frame's table.
    pub fn reference_substeps(&self) -> Option<u32> {
        self.planner.as_ref().and_then(|p| p.table.as_ref()).map(|t| t.reference)
    }

    /// Reads how the planned frame of `frame_dt` s went from its status words (read back with
    /// the frame), and keeps its substeps and length as the last frame's. A skipped frame's
    /// need is the CPU rule at the speed it was planned for; more than a frame may take is an
    /// error.
    pub fn planned(&mut self, status: &[u32], frame_dt: f32) -> Result<Planned, GpuError> {
        let word = |i: usize| {
            status.get(i).copied().ok_or_else(|| GpuError::ReadBack(format!("{} status words", status.len())))
        };
        let speed = f32::from_bits(word(STATUS_PLANNED_SPEED)?);
        let dt_cfl = cfl_dt_for(speed, self.params.dx);
        let k = word(STATUS_SUBSTEPS)?;
        if word(STATUS_SKIPPED)? != 0 || k == 0 {
            let needed = substeps_for(frame_dt, dt_cfl, self.params.dx).map_err(|e| GpuError::Step(e.to_string()))?;
            return Ok(Planned::Skipped { needed });
        }
        let dt = frame_dt / k as f32;
        self.params.dt = dt;
        self.params.stress_scale = stress_factor(dt, self.params.p_vol, self.params.inv_dx);
        self.last_substeps = k;
        self.last_dt_cfl = dt_cfl;
        Ok(Planned::Ran { substeps: k, dt })
    }

    /// Clears the skip of a planned frame so that it can be replayed, restoring the signal
    /// speed it was planned for (`speed_bits`, from its status) as the one the replay plans
    /// for; ordered before the next submission.
    pub fn clear_skip(&self, speed_bits: u32) {
        let q = &self.ctx.queue;
        q.write_buffer(&self.status, 4 * STATUS_MAX_SPEED as u64, bytemuck::bytes_of(&speed_bits));
        q.write_buffer(&self.status, 4 * STATUS_SKIPPED as u64, bytemuck::bytes_of(&0u32));
    }

    /// Records substep `i` of a planned frame from `args` with the gather P2G (its bin counts
    /// are cleared between substeps, outside a pass): binning, P2G, grid update, G2P.
    fn record_indirect_substep(&self, encoder: &mut wgpu::CommandEncoder, args: &wgpu::Buffer, i: u32) {
        let at = |c: u64| substep_args_offset(i, c);
        encoder.clear_buffer(&self.counts, 0, None);
        dispatch_indirect(encoder, &self.bin_count, args, at(0));
        dispatch_indirect(encoder, &self.bin_scan, args, at(2));
        dispatch_indirect(encoder, &self.bin_place, args, at(0));
        dispatch_indirect(encoder, &self.p2g_gather, args, at(3));
        dispatch_indirect(encoder, &self.grid_update, args, at(1));
        dispatch_indirect(encoder, &self.g2p, args, at(0));
    }
}

/// `dt · V · 4/dx²`: the factor of τ in P2G's affine term for a substep of `dt`
/// (`MpmSolver::stress_scale`), as every substep length is set.
pub(super) fn stress_factor(dt: f32, p_vol: f32, inv_dx: f32) -> f32 {
    dt * p_vol * 4.0 * inv_dx * inv_dx
}

fn dispatch_indirect(encoder: &mut wgpu::CommandEncoder, k: &Kernel, args: &wgpu::Buffer, offset: u64) {
    let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes: None });
    pass.set_pipeline(&k.pipeline);
    pass.set_bind_group(0, &k.bind_group, &[]);
    pass.dispatch_workgroups_indirect(args, offset);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wgsl_consts::wgsl_constant;

    /// The table gives exactly the CPU rule's substeps at speeds on both sides of every
    /// threshold and at random speeds, `None` past the recorded count, and the lengths
    /// `frame_dt / k` the CPU solver uses.
    #[test]
    fn the_substep_table_picks_the_cpu_rule_at_every_threshold() {
        let (frame_dt, dx) = (4.0e-3_f32, 1.0 / 64.0);
        let table = SubstepTable::build(frame_dt, dx, 40, |dt| dt * 2.0).expect("table");
        let rule = |s: f32| substeps_for(frame_dt, cfl_dt_for(s, dx), dx).expect("rule");
        assert_eq!(table.reference, rule(0.0));
        let mut rng = crate::rng::SplitMix64::new(7);
        let mut checked = 0;
        for k in table.reference..=table.recorded {
            let s = f32::from_bits(table.entries[k as usize][0]);
            for speed in [s, f32::from_bits(s.to_bits() + 1), f32::from_bits(s.to_bits().saturating_sub(1))] {
                let want = rule(speed);
                assert_eq!(table.pick(speed), (want <= table.recorded).then_some(want), "speed {speed}");
                checked += 1;
            }
            assert_eq!(f32::from_bits(table.entries[k as usize][1]), frame_dt / k as f32);
        }
        for _ in 0..2000 {
            let speed = rng.next_f32() * 40.0;
            let want = rule(speed);
            assert_eq!(table.pick(speed), (want <= table.recorded).then_some(want), "speed {speed}");
        }
        assert_eq!(checked, 3 * (table.recorded - table.reference + 1));
        let short = SubstepTable::build(frame_dt, dx, 3, |dt| dt).expect("short table");
        assert_eq!(short.pick(0.0), None, "fewer recorded than the reference: always skipped");
        assert_eq!(table.pick(f32::NAN), None);
        assert_eq!(table.pick(f32::INFINITY), None);
    }

    #[test]
    fn the_status_words_and_argument_slots_match_the_wgsl() {
        for (name, value) in [
            ("STATUS_SUBSTEPS", STATUS_SUBSTEPS),
            ("STATUS_SKIPPED", STATUS_SKIPPED),
            ("STATUS_PLANNED_SPEED", STATUS_PLANNED_SPEED),
        ] {
            assert_eq!(wgsl_constant(COMMON, name).map(|v| v[0] as usize), Some(value), "{name}");
        }
        assert_eq!(wgsl_constant(SHADER, "FRAME_ARGS").map(|v| v[0] as usize), Some(FRAME_ARGS));
        const { assert!(STATUS_PLANNED_SPEED < STATUS_WORDS) };
        assert_eq!(substeps_to_record(0, 13, 0), 16);
        assert_eq!(substeps_to_record(40, 13, 0), 50);
        assert_eq!(substeps_to_record(13, 13, 3), 25, "a headroom per frame ahead");
    }
}
