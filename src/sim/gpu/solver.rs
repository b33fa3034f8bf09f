//! The substep loop, synchronisation with a CPU solver and read-back of [`GpuSolver`] (see
//! the module notes of [`super`]; [`super::setup`] builds it).

use std::sync::Arc;

use bytemuck::Pod;
use glam::{Mat3, Vec3, Vec4};

use super::pipeline::{MAX_WORKGROUPS, grid_stride_groups};
use super::setup::Params;
use super::{GpuContext, GpuError, fixed};
use crate::sim::solver::{cfl_dt_for, substeps_for};
use crate::sim::{MpmSolver, SolverConfig};

/// Materials the kernels' uniform table holds.
pub const MAX_MATERIALS: usize = 8;
/// Threads per workgroup of every kernel (`WORKGROUP` in the WGSL).
pub(super) const WORKGROUP: u32 = 64;
/// `NO_GROUND` of the WGSL: the ground height when there is no plane.
pub(super) const NO_GROUND: f32 = -1.0e30;
/// Flags word: the particle is simulated (`FLAG_ACTIVE` in `mpm_common.wgsl`).
pub const FLAG_ACTIVE: u32 = 0x8000_0000;
/// Flags word: the particle left the grid (G2P deactivated it).
pub const FLAG_LEFT: u32 = 0x4000_0000;
/// Flags word: the material index bits.
pub const MATERIAL_MASK: u32 = 0xffff;
/// The status word holding the largest signal speed's f32 bits (`STATUS_MAX_SPEED` of
/// `mpm_common.wgsl`; [`GpuSolver::record_max_speed`]).
pub const STATUS_MAX_SPEED: usize = 1;

/// A `mat3x3<f32>` read from a storage buffer (three 16-byte columns) as a [`Mat3`].
pub(crate) fn mat_from_gpu(m: &[f32]) -> Mat3 {
    Mat3::from_cols(Vec3::new(m[0], m[1], m[2]), Vec3::new(m[4], m[5], m[6]), Vec3::new(m[8], m[9], m[10]))
}

/// How P2G sums the particles into the grid (both give the same fixed-point sums; module
/// notes of [`super`] for the measured choice).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum P2gMethod {
    /// Each particle adds its 27 terms with `i32` atomics (`shaders/mpm_p2g.wgsl`).
    #[default]
    Scatter,
    /// Particles binned by block every substep (`shaders/mpm_bin.wgsl`), each node summing
    /// the terms of the particles that reach it (`shaders/mpm_p2g_gather.wgsl`).
    Gather,
}

/// The particle state read back from the GPU (index order, as uploaded).
#[derive(Debug, Clone, Default)]
pub struct GpuParticles {
    /// Positions, m.
    pub x: Vec<Vec3>,
    /// Velocities, m/s.
    pub v: Vec<Vec3>,
    /// APIC affine velocities.
    pub c: Vec<Mat3>,
    /// Elastic deformation gradients.
    pub f: Vec<Mat3>,
    /// Plastic states.
    pub jp: Vec<f32>,
    /// Kirchhoff stresses of the last constitutive update.
    pub tau: Vec<Mat3>,
    /// Whether each particle is still simulated.
    pub active: Vec<bool>,
    /// Whether each particle left the grid.
    pub left: Vec<bool>,
}

/// The particle state's buffers in the kernels' layout (module notes of [`super`]).
#[derive(Clone, Copy)]
pub struct StateBuffers<'a> {
    /// Positions (`vec4`, `w` = Jp).
    pub x: &'a wgpu::Buffer,
    /// Velocities (`vec4`).
    pub v: &'a wgpu::Buffer,
    /// APIC affine velocities (`mat3x3`).
    pub c: &'a wgpu::Buffer,
    /// Deformation gradients (`mat3x3`).
    pub f: &'a wgpu::Buffer,
    /// Kirchhoff stresses (`mat3x3`).
    pub tau: &'a wgpu::Buffer,
    /// Flags words (material, active, left).
    pub flags: &'a wgpu::Buffer,
}

/// A [`GpuSolver`]'s buffers ([`GpuSolver::buffers`]).
pub struct SolverBuffers<'a> {
    /// The particles.
    pub state: StateBuffers<'a>,
    /// The kernels' `Params` uniform.
    pub params: &'a wgpu::Buffer,
    /// Static mass per node (`f32`).
    pub static_mass: &'a wgpu::Buffer,
    /// P2G sums (`4 × i32` per node; free between frames).
    pub grid: &'a wgpu::Buffer,
    /// Status words.
    pub status: &'a wgpu::Buffer,
}

/// The MLS-MPM solver on the GPU (module notes of [`super`]).
pub struct GpuSolver {
    pub(super) ctx: Arc<GpuContext>,
    /// Particles the buffers hold room for.
    pub(super) capacity: usize,
    pub(super) static_mass: wgpu::Buffer,
    pub(super) config: SolverConfig,
    pub(super) params: Params,
    pub(super) particle_mass: f32,
    pub(super) params_buf: wgpu::Buffer,
    pub(super) x: wgpu::Buffer,
    pub(super) v: wgpu::Buffer,
    pub(super) c: wgpu::Buffer,
    pub(super) f: wgpu::Buffer,
    pub(super) tau: wgpu::Buffer,
    pub(super) flags: wgpu::Buffer,
    pub(super) grid: wgpu::Buffer,
    pub(super) grid_v: wgpu::Buffer,
    pub(super) status: wgpu::Buffer,
    /// Particles per block (the binning's counters).
    pub(super) counts: wgpu::Buffer,
    /// Block starts, then the particle indices sorted by block (bound in the kernels' bind
    /// groups; read here only by the kernel tests).
    #[cfg_attr(not(test), allow(dead_code))]
    pub(super) bins: wgpu::Buffer,
    /// Blocks of the grid.
    pub(super) blocks: usize,
    pub(super) p2g_method: P2gMethod,
    pub(super) p2g: Kernel,
    pub(super) bin_count: Kernel,
    pub(super) bin_scan: Kernel,
    pub(super) bin_place: Kernel,
    pub(super) p2g_gather: Kernel,
    pub(super) grid_update: Kernel,
    pub(super) g2p: Kernel,
    pub(super) max_speed: Kernel,
    pub(super) svd_check: Kernel,
    pub(super) last_substeps: u32,
    pub(super) last_dt_cfl: f32,
    /// The plan kernel of [`GpuSolver::record_planned_frame`] (made on first use).
    pub(super) planner: Option<super::plan::Planner>,
}

/// One compute pipeline and the bind group it runs with.
pub(super) struct Kernel {
    pub(super) pipeline: wgpu::ComputePipeline,
    pub(super) bind_group: wgpu::BindGroup,
}

/// Workgroups for `items` threads (the kernels loop beyond [`MAX_WORKGROUPS`]).
fn groups(items: usize) -> u32 {
    grid_stride_groups(items, WORKGROUP as usize)
}

impl GpuSolver {
    /// Loads `cpu`'s current state (particles, static mass) into the buffers, growing them
    /// (to twice the particles) when they are too small.
    pub fn sync_from(&mut self, cpu: &MpmSolver) -> Result<(), GpuError> {
        let count = cpu.particles.len();
        if count > self.capacity {
            let method = self.p2g_method;
            *self = super::setup::upload(self.ctx.clone(), cpu, 2 * count)?;
            self.p2g_method = method;
            return Ok(());
        }
        let state = super::setup::ParticleArrays::of(cpu, count);
        let q = &self.ctx.queue;
        if count > 0 {
            q.write_buffer(&self.x, 0, bytemuck::cast_slice(&state.x));
            q.write_buffer(&self.v, 0, bytemuck::cast_slice(&state.v));
            q.write_buffer(&self.c, 0, bytemuck::cast_slice(&state.c));
            q.write_buffer(&self.f, 0, bytemuck::cast_slice(&state.f));
            q.write_buffer(&self.tau, 0, bytemuck::cast_slice(&state.tau));
            q.write_buffer(&self.flags, 0, bytemuck::cast_slice(&state.flags));
        }
        q.write_buffer(&self.static_mass, 0, bytemuck::cast_slice(cpu.static_mass().mass()));
        self.params.count = count as u32;
        q.write_buffer(&self.params_buf, 0, bytemuck::bytes_of(&self.params));
        Ok(())
    }

    /// Writes the GPU's particle state into `cpu`'s arrays; returns the indices of the
    /// particles that left the grid (now inactive).
    pub fn write_back(&self, cpu: &mut MpmSolver) -> Result<Vec<usize>, GpuError> {
        let g = self.particles()?;
        let p = &mut cpu.particles;
        let n = p.len().min(g.x.len());
        let left: Vec<usize> = (0..n).filter(|&i| g.left[i] && p.active[i]).collect();
        p.x[..n].copy_from_slice(&g.x[..n]);
        p.v[..n].copy_from_slice(&g.v[..n]);
        p.c[..n].copy_from_slice(&g.c[..n]);
        p.f[..n].copy_from_slice(&g.f[..n]);
        p.jp[..n].copy_from_slice(&g.jp[..n]);
        p.tau[..n].copy_from_slice(&g.tau[..n]);
        Ok(left)
    }

    /// One frame of `cpu` on the GPU: its state in, [`step_frame`](Self::step_frame), its
    /// state back, and the frame's report as [`MpmSolver::step_frame`] gives it — a solver-level
    /// round trip for tests and benchmarks (the weather driver keeps its particles on the GPU
    /// instead: `effects::simulation::gpu`).
    pub fn run_frame(&mut self, cpu: &mut MpmSolver, frame_dt: f32) -> Result<crate::sim::FrameReport, GpuError> {
        self.sync_from(cpu)?;
        let substeps = self.step_frame(frame_dt)?;
        let left = self.write_back(cpu)?;
        let dt = frame_dt / substeps as f32;
        cpu.finish_external_frame(&left, dt, substeps);
        Ok(crate::sim::FrameReport { substeps, dt, dt_cfl: self.last_dt_cfl, left })
    }

    /// Waits until the GPU has finished everything submitted (benchmarks).
    pub fn finish(&self) -> Result<(), GpuError> {
        self.ctx
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| GpuError::ReadBack(e.to_string()))
    }

    /// The buffers the layers above bind to work on the particles in place.
    pub fn buffers(&self) -> SolverBuffers<'_> {
        SolverBuffers {
            state: StateBuffers { x: &self.x, v: &self.v, c: &self.c, f: &self.f, tau: &self.tau, flags: &self.flags },
            params: &self.params_buf,
            static_mass: &self.static_mass,
            grid: &self.grid,
            status: &self.status,
        }
    }

    /// Particles the buffers hold room for.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Sets how many particles the kernels run over (after kernels of the layers above added
    /// or compacted particles in place).
    pub fn set_len(&mut self, count: usize) -> Result<(), GpuError> {
        if count > self.capacity {
            return Err(GpuError::Step(format!("{count} particles in buffers of {}", self.capacity)));
        }
        self.params.count = count as u32;
        self.ctx.queue.write_buffer(&self.params_buf, 0, bytemuck::bytes_of(&self.params));
        Ok(())
    }

    /// The device context.
    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    /// The static mass field (`n³` nodes, kg), read back.
    pub fn static_masses(&self) -> Result<Vec<f32>, GpuError> {
        self.read(&self.static_mass, (self.nodes() * 4) as u64)
    }

    /// The adapter this solver runs on.
    pub fn adapter(&self) -> &str {
        &self.ctx.adapter
    }

    /// Particles held (active or not).
    pub fn len(&self) -> usize {
        self.params.count as usize
    }

    /// Whether there are no particles.
    pub fn is_empty(&self) -> bool {
        self.params.count == 0
    }

    /// The grid spacing, box units.
    pub fn dx(&self) -> f32 {
        self.params.dx
    }

    /// Substeps of the last frame.
    pub fn last_substeps(&self) -> u32 {
        self.last_substeps
    }

    fn set_dt(&mut self, dt: f32) {
        self.params.dt = dt;
        self.params.stress_scale = super::plan::stress_factor(dt, self.params.p_vol, self.params.inv_dx);
        self.ctx.queue.write_buffer(&self.params_buf, 0, bytemuck::bytes_of(&self.params));
    }

    fn dispatch(&self, encoder: &mut wgpu::CommandEncoder, k: &Kernel, items: usize) {
        self.dispatch_groups(encoder, k, groups(items));
    }

    fn dispatch_groups(&self, encoder: &mut wgpu::CommandEncoder, k: &Kernel, workgroups: u32) {
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes: None });
        pass.set_pipeline(&k.pipeline);
        pass.set_bind_group(0, &k.bind_group, &[]);
        pass.dispatch_workgroups(workgroups, 1, 1);
    }

    /// Records commands with `record` and submits them.
    fn submit(&self, record: impl FnOnce(&mut wgpu::CommandEncoder)) {
        let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
        record(&mut encoder);
        self.ctx.queue.submit([encoder.finish()]);
    }

    pub(super) fn nodes(&self) -> usize {
        (self.params.n as usize).pow(3)
    }

    /// Records P2G by the chosen method; the scatter clears the grid first when `clear` (the
    /// first substep of a frame: the grid update zeroes the sums it reads, so later substeps
    /// find it clear).
    fn encode_p2g(&self, encoder: &mut wgpu::CommandEncoder, clear: bool) {
        let count = self.len();
        match self.p2g_method {
            P2gMethod::Scatter => {
                if clear {
                    encoder.clear_buffer(&self.grid, 0, None);
                }
                self.dispatch(encoder, &self.p2g, count);
            }
            P2gMethod::Gather => {
                encoder.clear_buffer(&self.counts, 0, None);
                self.dispatch(encoder, &self.bin_count, count);
                self.dispatch_groups(encoder, &self.bin_scan, 1);
                self.dispatch(encoder, &self.bin_place, count);
                self.dispatch_groups(encoder, &self.p2g_gather, self.blocks.min(MAX_WORKGROUPS) as u32);
            }
        }
    }

    /// Records one substep: P2G (into a cleared grid when `first`), grid update, G2P.
    fn encode_substep(&self, encoder: &mut wgpu::CommandEncoder, first: bool) {
        let count = self.len();
        self.encode_p2g(encoder, first);
        self.dispatch(encoder, &self.grid_update, self.nodes());
        self.dispatch(encoder, &self.g2p, count);
    }

    /// Runs `k` substeps of `dt` seconds; fails on a P2G fixed-point overflow.
    pub fn substeps(&mut self, k: u32, dt: f32) -> Result<(), GpuError> {
        self.set_dt(dt);
        self.submit(|e| self.record_substeps(e, k));
        self.check_overflow()
    }

    /// Records `k` substeps of the length the last [`plan_frame`](Self::plan_frame) chose.
    pub fn record_substeps(&self, encoder: &mut wgpu::CommandEncoder, k: u32) {
        (0..k).for_each(|i| self.encode_substep(encoder, i == 0));
    }

    /// The largest signal speed max(c(h(Jp)), |v|) of the active particles, m/s.
    pub fn max_speed(&mut self) -> Result<f32, GpuError> {
        self.submit(|e| self.record_max_speed(e));
        let status: Vec<u32> = self.read(&self.status, 16)?;
        Ok(f32::from_bits(status[STATUS_MAX_SPEED]))
    }

    /// Records the reduction of [`max_speed`](Self::max_speed) into `encoder` (the status word
    /// cleared first), for a caller that reads the status later anyway: the largest signal
    /// speed of the particles active when it runs, without a wait of its own.
    pub fn record_max_speed(&self, encoder: &mut wgpu::CommandEncoder) {
        let word = 4 * STATUS_MAX_SPEED as u64;
        encoder.clear_buffer(&self.status, word, Some(4));
        self.dispatch(encoder, &self.max_speed, self.len());
    }

    /// Chooses the frame's substeps by the CPU's rule (`MpmSolver::step_frame`):
    /// `max(⌈frame_dt / dt_cfl⌉, ⌊frame_dt / (0.02 dx)⌋ + 1)`, with the largest signal speed
    /// reduced on the GPU (a 16-byte read), and sets their length; returns their number.
    pub fn plan_frame(&mut self, frame_dt: f32) -> Result<u32, GpuError> {
        let speed = self.max_speed()?;
        self.plan_frame_at(frame_dt, speed)
    }

    /// [`plan_frame`](Self::plan_frame) for a largest signal speed already known (m/s; e.g.
    /// reduced at the end of the last frame with [`record_max_speed`](Self::record_max_speed)
    /// and maxed with the new particles'), with no wait on the device.
    pub fn plan_frame_at(&mut self, frame_dt: f32, speed: f32) -> Result<u32, GpuError> {
        if !(frame_dt.is_finite() && frame_dt > 0.0) {
            return Err(GpuError::Step(format!("frame length {frame_dt} s: must be finite and positive")));
        }
        let dt_cfl = cfl_dt_for(speed, self.params.dx);
        self.last_dt_cfl = dt_cfl;
        let k = substeps_for(frame_dt, dt_cfl, self.params.dx).map_err(|e| GpuError::Step(e.to_string()))?;
        self.set_dt(frame_dt / k as f32);
        self.last_substeps = k;
        Ok(k)
    }

    /// Advances one frame in CFL-bounded substeps ([`plan_frame`](Self::plan_frame)).
    pub fn step_frame(&mut self, frame_dt: f32) -> Result<u32, GpuError> {
        let k = self.plan_frame(frame_dt)?;
        self.submit(|e| self.record_substeps(e, k));
        self.check_overflow()?;
        Ok(k)
    }

    /// The status words (`[0]` fixed-point overflow, `[1]` the last signal speed's bits,
    /// `[2]` the particles a compaction kept), read back; fails on an overflow.
    pub fn read_status(&self) -> Result<[u32; 4], GpuError> {
        let status: Vec<u32> = self.read(&self.status, 16)?;
        Self::check_status(&status)
    }

    /// The status words as read back (by [`read_status`](Self::read_status) or with other
    /// ranges at once); fails on an overflow.
    pub fn check_status(words: &[u32]) -> Result<[u32; 4], GpuError> {
        let [a, b, c, d] = words
            .get(..4)
            .and_then(|w| <[u32; 4]>::try_from(w).ok())
            .ok_or_else(|| GpuError::ReadBack(format!("{} status words, expected 4", words.len())))?;
        if a != 0 {
            return Err(GpuError::Overflow { capacity: fixed::mass_capacity() });
        }
        Ok([a, b, c, d])
    }

    fn check_overflow(&self) -> Result<(), GpuError> {
        self.read_status().map(|_| ())
    }

    fn read<T: Pod>(&self, buffer: &wgpu::Buffer, bytes: u64) -> Result<Vec<T>, GpuError> {
        self.ctx.read_buffer(buffer, bytes)
    }

    /// The particle state, read back.
    pub fn particles(&self) -> Result<GpuParticles, GpuError> {
        let n = self.len();
        if n == 0 {
            return Ok(GpuParticles::default());
        }
        let vec4 = (n * 16) as u64;
        let mat = (n * 48) as u64;
        let x: Vec<[f32; 4]> = self.read(&self.x, vec4)?;
        let v: Vec<[f32; 4]> = self.read(&self.v, vec4)?;
        let mats = |b: &wgpu::Buffer| -> Result<Vec<Mat3>, GpuError> {
            Ok(self.read::<f32>(b, mat)?.chunks_exact(12).map(mat_from_gpu).collect())
        };
        let flags: Vec<u32> = self.read(&self.flags, (n * 4) as u64)?;
        Ok(GpuParticles {
            x: x.iter().map(|a| Vec3::new(a[0], a[1], a[2])).collect(),
            jp: x.iter().map(|a| a[3]).collect(),
            v: v.iter().map(|a| Vec3::new(a[0], a[1], a[2])).collect(),
            c: mats(&self.c)?,
            f: mats(&self.f)?,
            tau: mats(&self.tau)?,
            active: flags.iter().map(|&f| f & FLAG_ACTIVE != 0).collect(),
            left: flags.iter().map(|&f| f & FLAG_LEFT != 0).collect(),
        })
    }

    /// The grid after the last grid update: `xyz` velocity, `w` the node's static mass.
    pub fn grid_velocities(&self) -> Result<Vec<Vec4>, GpuError> {
        let raw: Vec<[f32; 4]> = self.read(&self.grid_v, (self.nodes() * 16) as u64)?;
        Ok(raw.into_iter().map(Vec4::from_array).collect())
    }

    /// The P2G sums of the last substep, converted from fixed point: `xyz` momentum, `w` mass.
    pub fn grid_sums(&self) -> Result<Vec<Vec4>, GpuError> {
        let raw: Vec<[i32; 4]> = self.read(&self.grid, (self.nodes() * 16) as u64)?;
        let (mu, qu) = (self.params.mass_unit, self.params.momentum_unit);
        Ok(raw
            .into_iter()
            .map(|[a, b, c, m]| Vec4::new(a as f32 * qu, b as f32 * qu, c as f32 * qu, m as f32 * mu))
            .collect())
    }

    /// The fixed-point units (mass, momentum) and the particle mass they were chosen for.
    pub fn units(&self) -> (f32, f32, f32) {
        (self.params.mass_unit, self.params.momentum_unit, self.particle_mass)
    }

    /// How P2G runs.
    pub fn p2g_method(&self) -> P2gMethod {
        self.p2g_method
    }

    /// Chooses how P2G runs (the sums are the same; the speed differs by device).
    pub fn set_p2g_method(&mut self, method: P2gMethod) {
        self.p2g_method = method;
    }

    /// The particle bins of the last gather P2G: each block's range in the sorted list, and
    /// the sorted particle indices (kernel tests).
    #[cfg(test)]
    pub(super) fn bins(&self) -> Result<(Vec<u32>, Vec<u32>), GpuError> {
        let starts: Vec<u32> = self.read(&self.bins, ((self.blocks + 1) * 4) as u64)?;
        let total = starts[self.blocks] as usize;
        let all: Vec<u32> = self.read(&self.bins, ((self.blocks + 1 + total) * 4) as u64)?;
        Ok((starts, all[self.blocks + 1..].to_vec()))
    }

    /// The settings this solver was built with.
    pub fn config(&self) -> &SolverConfig {
        &self.config
    }

    /// Replaces the grid velocities (`xyz`; `w` the static mass) with `nodes` (kernel tests:
    /// G2P on the CPU's grid).
    #[cfg(test)]
    pub(super) fn write_grid_velocities(&self, nodes: &[Vec4]) {
        self.ctx.queue.write_buffer(&self.grid_v, 0, bytemuck::cast_slice(nodes));
    }

    /// Runs only P2G for a substep of `dt` (kernel tests).
    pub fn p2g_only(&mut self, dt: f32) -> Result<(), GpuError> {
        self.set_dt(dt);
        self.submit(|e| self.encode_p2g(e, true));
        self.check_overflow()
    }

    /// Runs only the grid update on the current sums (kernel tests).
    pub fn grid_update_only(&mut self, dt: f32) {
        self.set_dt(dt);
        self.submit(|e| self.dispatch(e, &self.grid_update, self.nodes()));
    }

    /// Runs only G2P on the current grid velocities (kernel tests).
    pub fn g2p_only(&mut self, dt: f32) {
        self.set_dt(dt);
        self.submit(|e| self.dispatch(e, &self.g2p, self.len()));
    }

    /// The WGSL SVD of every particle's `F` (kernel tests): `(U, σ, V)` per particle. The
    /// particles' `C`, `τ` and `v` buffers are overwritten.
    pub fn svd_of_deformations(&mut self) -> Result<Vec<(Mat3, Vec3, Mat3)>, GpuError> {
        self.submit(|e| self.dispatch(e, &self.svd_check, self.len()));
        let p = self.particles()?;
        Ok((0..self.len()).map(|i| (p.c[i], p.v[i], p.tau[i])).collect())
    }
}
