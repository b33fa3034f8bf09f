//! A particle network on the GPU from its raw inputs: `shaders/dynamics_encode.wgsl` builds
//! the input rows (state, time features, Fourier features of position and velocity) — the
//! twin of [`ParticleNetwork::encode`] — straight into the buffer the MLP kernel reads, so a
//! step uploads 17 floats per particle instead of its whole row (47 for the authors' active
//! network) and the CPU computes no sines.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

use super::embedding::time_embedding;
use super::gpu::{GpuMlp, GpuOutputs, OUTPUTS};
use super::model::{ParticleInput, ParticleNetwork};
use crate::sim::gpu::pipeline::{ComputeKernel, Slot, storage_buffer};
use crate::sim::gpu::{GpuContext, GpuError};

const SHADER: &str = include_str!("../../shaders/dynamics_encode.wgsl");
/// Raw inputs per particle (`RAW` of the WGSL): σ̃, s̃ (3), c (3), q (4), position (3),
/// velocity (3).
pub const RAW_INPUTS: usize = 17;

/// `EncodeInfo` of the WGSL.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct EncodeInfo {
    rows: u32,
    width: u32,
    time_width: u32,
    position_freqs: u32,
    velocity_freqs: u32,
    position_scale: f32,
    velocity_scale: f32,
    pad: u32,
}

/// A [`ParticleNetwork`] on the GPU: the encoder and the MLP.
pub struct GpuNetwork {
    ctx: Arc<GpuContext>,
    mlp: GpuMlp,
    info: EncodeInfo,
    /// The Fourier frequencies, position then velocity.
    frequencies: Vec<f32>,
    kernel: ComputeKernel,
}

/// Rows one encoder dispatch takes (the kernel has no grid-stride loop).
pub(super) const MAX_ROWS: usize = crate::sim::gpu::pipeline::MAX_WORKGROUPS * 64;

/// A network's buffers for running over raw inputs that stay on the GPU
/// ([`GpuNetwork::resident_run`]), with room for `rows` rows.
pub(super) struct ResidentRun {
    info: wgpu::Buffer,
    table: wgpu::Buffer,
    shape: wgpu::Buffer,
    /// `rows × 13` outputs (appearance, then motion) of the last run.
    pub outputs: wgpu::Buffer,
    encode_group: wgpu::BindGroup,
    mlp_group: wgpu::BindGroup,
    /// Rows the buffers hold.
    pub rows: usize,
}

/// One particle's raw inputs in the kernel's order (the rotation as w, x, y, z).
fn raw(input: &ParticleInput) -> [f32; RAW_INPUTS] {
    let (s, c, q, x, v) = (input.log_scale, input.color, input.rotation, input.position, input.velocity);
    [input.opacity_logit, s.x, s.y, s.z, c.x, c.y, c.z, q.w, q.x, q.y, q.z, x.x, x.y, x.z, v.x, v.y, v.z]
}

impl GpuNetwork {
    /// Uploads `net`'s weights and builds its encoder.
    pub fn new(ctx: Arc<GpuContext>, net: &ParticleNetwork) -> Result<Self, GpuError> {
        let mlp = GpuMlp::new(ctx.clone(), &net.mlp)?;
        let width = net.input_width();
        if width != net.mlp.inputs() {
            return Err(GpuError::Step(format!("the rows are {width} wide, the network takes {}", net.mlp.inputs())));
        }
        let mut frequencies = net.position.frequencies.clone();
        let (velocity_freqs, velocity_scale) = match &net.velocity {
            Some(v) => {
                frequencies.extend_from_slice(&v.frequencies);
                (v.frequencies.len() as u32, v.input_scale)
            }
            None => (0, 0.0),
        };
        let info = EncodeInfo {
            rows: 0,
            width: width as u32,
            time_width: net.time_width as u32,
            position_freqs: net.position.frequencies.len() as u32,
            velocity_freqs,
            position_scale: net.position.input_scale,
            velocity_scale,
            pad: 0,
        };
        let slots = [Slot::Uniform, Slot::Read, Slot::Read, Slot::Write];
        let kernel = ComputeKernel::new(&ctx, "dynamics_encode", SHADER, "encode", &slots)?;
        Ok(Self { ctx, mlp, info, frequencies, kernel })
    }

    /// Floats per encoded row (the network's input width).
    pub(super) fn width(&self) -> usize {
        self.info.width as usize
    }

    /// Buffers for runs over the raw inputs in `raw` ([`RAW_INPUTS`] floats per row), for up
    /// to `rows` rows, with the outputs left on the GPU.
    pub(super) fn resident_run(&self, raw: &wgpu::Buffer, rows: usize) -> Result<ResidentRun, GpuError> {
        if rows > MAX_ROWS {
            return Err(GpuError::Step(format!("{rows} rows in one dispatch, at most {MAX_ROWS}")));
        }
        let device = &self.ctx.device;
        let rows = rows.max(1);
        let info = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("encode info"),
            contents: bytemuck::bytes_of(&self.info),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        let table = storage_buffer(
            device,
            "encode table",
            ((self.info.time_width as usize + self.frequencies.len()).max(1) * 4) as u64,
        );
        let features = storage_buffer(device, "encoded rows", (rows * self.info.width as usize * 4) as u64);
        let outputs = storage_buffer(device, "dynamics outputs", (rows * OUTPUTS * 4) as u64);
        let shape = self.mlp.shape_uniform();
        let encode_group = self.kernel.bind(&self.ctx, &[&info, &table, raw, &features]);
        let mlp_group = self.mlp.bind(&shape, &features, &outputs);
        Ok(ResidentRun { info, table, shape, outputs, encode_group, mlp_group, rows })
    }

    /// Records the encoder and the network over the first `rows` rows of `run` at frame `t`
    /// (the uniforms are written now, so they hold when the encoder is submitted).
    pub(super) fn record(
        &self,
        run: &ResidentRun,
        encoder: &mut wgpu::CommandEncoder,
        rows: usize,
        t: u32,
    ) -> Result<(), GpuError> {
        if rows > run.rows {
            return Err(GpuError::Step(format!("{rows} rows in buffers of {}", run.rows)));
        }
        if rows == 0 {
            return Ok(());
        }
        let mut table = vec![0.0f32; self.info.time_width as usize];
        time_embedding(t, table.len(), &mut table);
        table.extend_from_slice(&self.frequencies);
        let q = &self.ctx.queue;
        if !table.is_empty() {
            q.write_buffer(&run.table, 0, bytemuck::cast_slice(&table));
        }
        q.write_buffer(&run.info, 0, bytemuck::bytes_of(&EncodeInfo { rows: rows as u32, ..self.info }));
        self.mlp.write_rows(&run.shape, rows);
        self.kernel.dispatch(encoder, &run.encode_group, rows.div_ceil(64) as u32);
        self.mlp.dispatch(encoder, &run.mlp_group, rows);
        Ok(())
    }

    /// The network on the rows of `inputs` at frame `t`: [`ParticleNetwork::encode`] and
    /// [`super::mlp::Mlp::forward`] in one submission.
    pub fn forward_inputs(&self, inputs: &[ParticleInput], t: u32) -> Result<GpuOutputs, GpuError> {
        let rows = inputs.len();
        if rows == 0 {
            return Ok(GpuOutputs::default());
        }
        if rows > MAX_ROWS {
            return Err(GpuError::Step(format!("{rows} rows in one dispatch, at most {MAX_ROWS}")));
        }
        let device = &self.ctx.device;
        let info = EncodeInfo { rows: rows as u32, ..self.info };
        let mut table = vec![0.0f32; self.info.time_width as usize];
        time_embedding(t, table.len(), &mut table);
        table.extend_from_slice(&self.frequencies);
        let raw: Vec<[f32; RAW_INPUTS]> = inputs.iter().map(raw).collect();
        let buffer = |label, contents: &[u8], usage| {
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(label), contents, usage })
        };
        let uniform = buffer("encode info", bytemuck::bytes_of(&info), wgpu::BufferUsages::UNIFORM);
        let table = buffer("encode table", bytemuck::cast_slice(&table), wgpu::BufferUsages::STORAGE);
        let raw = buffer("encode raw", bytemuck::cast_slice(&raw), wgpu::BufferUsages::STORAGE);
        let features = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("encoded rows"),
            size: (rows * self.info.width as usize * 4) as u64,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        let bind_group = self.kernel.bind(&self.ctx, &[&uniform, &table, &raw, &features]);
        self.mlp.run(&features, rows, |encoder| self.kernel.dispatch(encoder, &bind_group, rows.div_ceil(64) as u32))
    }
}

#[cfg(test)]
mod tests {
    use glam::{Quat, Vec3};

    use super::*;
    use crate::dynamics::model::STATE_INPUTS;
    use crate::dynamics::model::{DynamicsConfig, ParticleClass};
    use crate::rng::SplitMix64;
    use crate::wgsl_consts::wgsl_constant;

    /// GPU rows and inference from raw inputs equal the CPU's encode + forward: the active
    /// network (motion, velocity features) and the collided one, at an early and a late frame.
    #[test]
    fn gpu_encoding_and_inference_equal_the_cpu() {
        let Some(ctx) = crate::sim::gpu::tests::context() else { return };
        let mut rng = SplitMix64::new(8);
        let config = DynamicsConfig::default();
        for class in [ParticleClass::Active, ParticleClass::Collided] {
            let mut net = ParticleNetwork::new(&config, class, &mut rng);
            let mut randomise = |t: &mut [f32]| t.iter_mut().for_each(|w| *w = rng.range_f32(-0.2, 0.2));
            randomise(&mut net.mlp.appearance_head.weight);
            if let Some(m) = net.mlp.motion_head.as_mut() {
                randomise(&mut m.weight);
            }
            let inputs: Vec<ParticleInput> = (0..777)
                .map(|_| ParticleInput {
                    opacity_logit: rng.range_f32(-3.0, 3.0),
                    log_scale: Vec3::new(rng.range_f32(-6.0, -2.0), rng.range_f32(-6.0, -2.0), -4.0),
                    color: Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()),
                    rotation: Quat::from_rotation_y(rng.range_f32(0.0, 6.0)),
                    position: Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()),
                    velocity: Vec3::new(rng.range_f32(-1.0, 1.0), rng.range_f32(-3.0, 0.0), rng.range_f32(-1.0, 1.0)),
                })
                .collect();
            let gpu = GpuNetwork::new(ctx.clone(), &net).expect("upload");
            for t in [0, 499] {
                let cpu = net.mlp.forward(net.encode_rows(&inputs, t), inputs.len());
                let got = gpu.forward_inputs(&inputs, t).expect("forward");
                let scale = cpu.appearance.iter().chain(&cpu.motion).fold(0.0f32, |a, b| a.max(b.abs()));
                let worst = |a: &[f32], b: &[f32]| a.iter().zip(b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
                let wa = worst(&cpu.appearance, &got.appearance);
                assert!(wa <= 1e-5 * scale, "{class:?} t {t}: appearance off by {wa} (scale {scale})");
                if class == ParticleClass::Active {
                    let wm = worst(&cpu.motion, &got.motion);
                    assert!(wm <= 1e-5 * scale, "{class:?} t {t}: motion off by {wm} (scale {scale})");
                }
            }
        }
    }

    #[test]
    fn the_encoder_shader_uses_the_rust_sizes() {
        let value = |name: &str| wgsl_constant(SHADER, name).unwrap_or_else(|| panic!("no const {name}"))[0] as usize;
        assert_eq!(value("RAW"), RAW_INPUTS);
        assert_eq!(value("STATE"), STATE_INPUTS);
    }
}
