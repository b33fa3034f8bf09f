//! The static mass field's deposits from the GPU (`shaders/weather_deposit.wgsl`, CPU twin
//! `MpmSolver::add_static_mass_at`): each frame's freeze events deposited where they landed
//! (accumulation), and the mass of earlier collided particles taken back out — from box
//! positions on the host ([`ResidentGpu::release`]) or from the collided slots' positions on
//! the GPU ([`ResidentGpu::release_points`], endless mode's recycling) — each node losing what
//! the same rounding added.

use bytemuck::{Pod, Zeroable};
use glam::Vec3;
use wgpu::util::DeviceExt;

use super::{EVENT_BYTES, EVENTS_HEADER, ResidentGpu, groups};
use crate::sim::gpu::GpuError;

/// `Deposit` of `weather_deposit.wgsl`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub(super) struct DepositUniform {
    particle_mass: f32,
    first: u32,
    stride: u32,
    count: u32,
}

/// `COUNT_IN_HEADER` of `weather_deposit.wgsl`: the count is the buffer's first word.
pub(in crate::effects::simulation) const COUNT_IN_HEADER: u32 = u32::MAX;

impl DepositUniform {
    /// `mass` at the box position of each freeze event of the events buffer (the second
    /// `vec4` of each), as many as its header counts.
    pub(super) fn at_events(mass: f32) -> Self {
        Self {
            particle_mass: mass,
            first: (EVENTS_HEADER / 16 + 1) as u32,
            stride: (EVENT_BYTES / 16) as u32,
            count: COUNT_IN_HEADER,
        }
    }

    /// `mass` at each of the first `n` box positions of a `vec4` array.
    fn at_points(mass: f32, n: u32) -> Self {
        Self { particle_mass: mass, first: 0, stride: 1, count: n }
    }
}

impl ResidentGpu {
    /// Takes the mass of earlier collided particles (box positions `at`) back out of the
    /// static field: the deposit kernel run with the negative mass, so each node loses what
    /// the same rounding added. Returns the mass removed, kg.
    pub fn release(&mut self, at: &[Vec3]) -> Result<f32, GpuError> {
        if !self.kept.accumulate {
            return Ok(0.0);
        }
        Ok(-self.deposit_at(at, -self.kept.particle_mass)?)
    }

    /// Adds `mass` (kg, negative to take it away) at each of the box positions `at` into the
    /// static field, by the deposit kernel; returns the total asked for.
    pub fn deposit_at(&mut self, at: &[Vec3], mass: f32) -> Result<f32, GpuError> {
        self.settled()?;
        if at.is_empty() {
            return Ok(0.0);
        }
        let ctx = self.solver.context().clone();
        let capacity = self.solver.capacity();
        let mut total = 0.0;
        for chunk in at.chunks(capacity) {
            let mut bytes = Vec::with_capacity(EVENTS_HEADER as usize + chunk.len() * EVENT_BYTES as usize);
            bytes.extend_from_slice(bytemuck::cast_slice(&[chunk.len() as u32, 0, 0, 0]));
            for p in chunk {
                let zero = [0.0f32; 4];
                let words: [[f32; 4]; 4] = [zero, p.extend(0.0).to_array(), zero, zero];
                bytes.extend_from_slice(bytemuck::cast_slice(&words));
            }
            ctx.queue.write_buffer(&self.events[0].buffer, 0, &bytes);
            let asked = DepositUniform::at_events(mass);
            ctx.queue.write_buffer(&self.deposit_buffer, 0, bytemuck::bytes_of(&asked));
            let mut encoder = ctx.device.create_command_encoder(&Default::default());
            self.record_deposit(&mut encoder, 0, groups(chunk.len()));
            ctx.queue.submit([encoder.finish()]);
            let restore = DepositUniform::at_events(self.kept.particle_mass);
            ctx.queue.write_buffer(&self.deposit_buffer, 0, bytemuck::bytes_of(&restore));
            self.solver.read_status()?;
            total += chunk.len() as f32 * mass;
        }
        Ok(total)
    }

    /// Takes the mass of the particles at the first `n` box positions of `at` (a `vec4` per
    /// particle, the collided slots' positions on the GPU) back out of the static field: the
    /// deposit kernel run with the negative mass, nothing read or uploaded but a uniform.
    /// Returns the mass removed, kg.
    pub fn release_points(&mut self, at: &wgpu::Buffer, n: usize) -> Result<f32, GpuError> {
        self.settled()?;
        if !self.kept.accumulate || n == 0 {
            return Ok(0.0);
        }
        let ctx = self.solver.context().clone();
        let count = u32::try_from(n).map_err(|_| GpuError::Step(format!("{n} particles to release")))?;
        let asked = DepositUniform::at_points(-self.kept.particle_mass, count);
        let uniform = ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("weather release"),
            contents: bytemuck::bytes_of(&asked),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let b = self.solver.buffers();
        let buffers = [b.params, &uniform, at, b.grid, b.static_mass, b.status];
        let (deposit, fold) = (self.deposit.bind(&ctx, &buffers), self.fold.bind(&ctx, &buffers));
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        encoder.clear_buffer(b.grid, 0, None);
        self.deposit.dispatch(&mut encoder, &deposit, groups(n));
        self.fold.dispatch(&mut encoder, &fold, groups(n));
        ctx.queue.submit([encoder.finish()]);
        Ok(n as f32 * self.kept.particle_mass)
    }

    /// Records the deposit of the freeze events in events slot `slot` into the static field.
    pub(super) fn record_deposit(&self, encoder: &mut wgpu::CommandEncoder, slot: usize, groups: u32) {
        encoder.clear_buffer(self.solver.buffers().grid, 0, None);
        let [deposit_group, fold_group] = &self.events[slot].deposit_groups;
        self.deposit.dispatch(encoder, deposit_group, groups);
        self.fold.dispatch(encoder, fold_group, groups);
    }
}
