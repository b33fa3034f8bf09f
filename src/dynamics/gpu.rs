//! The neural-dynamics MLP on the GPU (feature `gpu`): `shaders/dynamics_mlp.wgsl`, the twin
//! of [`Mlp::forward`], tested against it. The weights of a network (e.g. from a `.baked.ron`)
//! are uploaded once; each call runs every row (one particle's features) in one dispatch.
//! The input rows can be built on the GPU too ([`super::gpu_encode`]), and the recurrence
//! around the network runs there as well ([`super::gpu_recurrence`]).

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

use super::mlp::{APPEARANCE_OUTPUTS, MOTION_OUTPUTS, Mlp};
use crate::sim::gpu::pipeline::{ComputeKernel, Slot, grid_stride_groups};
use crate::sim::gpu::{GpuContext, GpuError};

/// Threads per workgroup of the MLP kernel (`@workgroup_size` of `dynamics_mlp.wgsl`).
const MLP_WORKGROUP: usize = 64;

const SHADER: &str = include_str!("../../shaders/dynamics_mlp.wgsl");
/// `MAX_HIDDEN` of the WGSL: the widest hidden layer the kernel holds.
pub const MAX_HIDDEN: usize = 256;
/// The most multiply-adds of the backbone per row (`inputs · hidden + hidden²`) a network may
/// take on the GPU: the most verified against the CPU (47 inputs, 224 hidden). On lavapipe a
/// row of more (47 × 240 + 240², 128 × 224 + 224²) comes out wrong — zeros, for a reason not
/// found (a 150,000-float weight array reads back correctly) — so a network beyond it is
/// refused and runs on the CPU. The authors' networks take 24,000, the supplement's 27,000.
pub const MAX_ROW_WORK: usize = 47 * 224 + 224 * 224;
/// Outputs per row: appearance then motion.
pub const OUTPUTS: usize = APPEARANCE_OUTPUTS + MOTION_OUTPUTS;

/// `Shape` of the WGSL: sizes and the offsets of each tensor in the weight array.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct Shape {
    rows: u32,
    inputs: u32,
    hidden: u32,
    motion: u32,
    w1: u32,
    b1: u32,
    w2: u32,
    b2: u32,
    wa: u32,
    ba: u32,
    wm: u32,
    bm: u32,
}

/// A network's weights on the GPU and its inference pipeline.
pub struct GpuMlp {
    ctx: Arc<GpuContext>,
    shape: Shape,
    weights: wgpu::Buffer,
    kernel: ComputeKernel,
}

/// One forward pass's outputs, row-major: `rows × 7` and `rows × 6` (zeros without a motion
/// head).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GpuOutputs {
    /// Δσ̃, Δs̃ (3), Δc (3) per row.
    pub appearance: Vec<f32>,
    /// Δv (3), ω (3) per row.
    pub motion: Vec<f32>,
}

impl GpuMlp {
    /// Uploads `mlp`'s weights; a hidden layer wider than [`MAX_HIDDEN`], or a row of more work
    /// than [`MAX_ROW_WORK`], is refused.
    pub fn new(ctx: Arc<GpuContext>, mlp: &Mlp) -> Result<Self, GpuError> {
        if mlp.hidden() > MAX_HIDDEN {
            return Err(GpuError::Step(format!("hidden width {} > {MAX_HIDDEN}", mlp.hidden())));
        }
        let work = mlp.inputs() * mlp.hidden() + mlp.hidden() * mlp.hidden();
        if work > MAX_ROW_WORK {
            return Err(GpuError::Step(format!(
                "{} inputs and {} hidden units: {work} multiply-adds per row, more than the {MAX_ROW_WORK} verified on the GPU",
                mlp.inputs(),
                mlp.hidden()
            )));
        }
        let mut weights: Vec<f32> = Vec::new();
        let mut put = |t: &[f32]| {
            let at = weights.len() as u32;
            weights.extend_from_slice(t);
            at
        };
        let [l1, l2] = &mlp.backbone;
        let (w1, b1, w2, b2) = (put(&l1.weight), put(&l1.bias), put(&l2.weight), put(&l2.bias));
        let (wa, ba) = (put(&mlp.appearance_head.weight), put(&mlp.appearance_head.bias));
        let (wm, bm) = match &mlp.motion_head {
            Some(m) => (put(&m.weight), put(&m.bias)),
            None => (0, 0),
        };
        let shape = Shape {
            rows: 0,
            inputs: mlp.inputs() as u32,
            hidden: mlp.hidden() as u32,
            motion: u32::from(mlp.motion_head.is_some()),
            w1,
            b1,
            w2,
            b2,
            wa,
            ba,
            wm,
            bm,
        };
        let device = &ctx.device;
        let weights = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("dynamics weights"),
            contents: bytemuck::cast_slice(&weights),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let slots = [Slot::Uniform, Slot::Read, Slot::Read, Slot::Write];
        let kernel = ComputeKernel::new(&ctx, "dynamics_mlp", SHADER, "mlp", &slots)?;
        Ok(Self { ctx, shape, weights, kernel })
    }

    /// The network on `rows` rows of `features` (`rows × inputs`, row-major).
    pub fn forward(&self, features: &[f32], rows: usize) -> Result<GpuOutputs, GpuError> {
        let inputs = self.shape.inputs as usize;
        if features.len() != rows * inputs {
            return Err(GpuError::Step(format!("{} features for {rows} rows of {inputs}", features.len())));
        }
        if rows == 0 {
            return Ok(GpuOutputs::default());
        }
        let input = self.ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("dynamics features"),
            contents: bytemuck::cast_slice(features),
            usage: wgpu::BufferUsages::STORAGE,
        });
        self.run(&input, rows, |_| {})
    }

    /// A uniform for [`Self::write_rows`] and [`Self::bind`].
    pub(super) fn shape_uniform(&self) -> wgpu::Buffer {
        self.ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("dynamics shape"),
            contents: bytemuck::bytes_of(&self.shape),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        })
    }

    /// Sets the rows of the next dispatch through `uniform` (written at the next submit).
    pub(super) fn write_rows(&self, uniform: &wgpu::Buffer, rows: usize) {
        let shape = Shape { rows: rows as u32, ..self.shape };
        self.ctx.queue.write_buffer(uniform, 0, bytemuck::bytes_of(&shape));
    }

    /// The bind group of a network run from `input` (`rows × inputs`) into `output`
    /// (`rows × 13`: appearance, then motion).
    pub(super) fn bind(&self, uniform: &wgpu::Buffer, input: &wgpu::Buffer, output: &wgpu::Buffer) -> wgpu::BindGroup {
        self.kernel.bind(&self.ctx, &[uniform, &self.weights, input, output])
    }

    /// Records the network over `rows` rows with `bind_group`.
    pub(super) fn dispatch(&self, encoder: &mut wgpu::CommandEncoder, bind_group: &wgpu::BindGroup, rows: usize) {
        self.kernel.dispatch(encoder, bind_group, grid_stride_groups(rows, MLP_WORKGROUP));
    }

    /// Records `before` (e.g. the encoder writing `input`), then the network over `rows` rows
    /// of `input`, submits, and reads the outputs back.
    pub(super) fn run(
        &self,
        input: &wgpu::Buffer,
        rows: usize,
        before: impl FnOnce(&mut wgpu::CommandEncoder),
    ) -> Result<GpuOutputs, GpuError> {
        let device = &self.ctx.device;
        let shape = Shape { rows: rows as u32, ..self.shape };
        let uniform = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("dynamics shape"),
            contents: bytemuck::bytes_of(&shape),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let bytes = (rows * OUTPUTS * 4) as u64;
        let output = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("dynamics outputs"),
            size: bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let bind_group = self.kernel.bind(&self.ctx, &[&uniform, &self.weights, input, &output]);
        let mut encoder = device.create_command_encoder(&Default::default());
        before(&mut encoder);
        self.kernel.dispatch(&mut encoder, &bind_group, grid_stride_groups(rows, MLP_WORKGROUP));
        self.ctx.queue.submit([encoder.finish()]);
        let out: Vec<f32> = self.ctx.read_buffer(&output, bytes)?;
        let mut result = GpuOutputs {
            appearance: Vec::with_capacity(rows * APPEARANCE_OUTPUTS),
            motion: Vec::with_capacity(rows * MOTION_OUTPUTS),
        };
        for row in out.chunks_exact(OUTPUTS) {
            result.appearance.extend_from_slice(&row[..APPEARANCE_OUTPUTS]);
            result.motion.extend_from_slice(&row[APPEARANCE_OUTPUTS..]);
        }
        Ok(result)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// The WGSL forward equals `Mlp::forward` to 1e-5 (relative to the outputs' scale) for
    /// the active network (47 inputs, motion head), the collided one (35, none), the
    /// supplement's active one (83 inputs) and the most work per row allowed
    /// ([`MAX_ROW_WORK`]: 224 hidden), on a row count that is not a whole number of
    /// workgroups, with every head made non-zero so each output is exercised; a network
    /// beyond that work is refused.
    #[test]
    fn gpu_inference_equals_the_cpu_forward() {
        let Some(ctx) = crate::sim::gpu::tests::context() else { return };
        let mut rng = SplitMix64::new(3);
        // The authors' networks, the supplement's (24-wide embeddings: 83 inputs) and the most
        // work per row the kernel takes (47 × 224 + 224² multiply-adds).
        for (inputs, hidden, motion) in [(47, 128, true), (35, 128, false), (83, 128, true), (47, 224, true)] {
            let mut mlp = Mlp::new(inputs, hidden, motion, &mut rng);
            let mut randomise = |t: &mut [f32]| t.iter_mut().for_each(|w| *w = rng.range_f32(-0.2, 0.2));
            randomise(&mut mlp.appearance_head.weight);
            randomise(&mut mlp.appearance_head.bias);
            if let Some(m) = mlp.motion_head.as_mut() {
                randomise(&mut m.weight);
                randomise(&mut m.bias);
            }
            // Not a whole number of workgroups.
            let rows = 1003;
            let features: Vec<f32> = (0..rows * inputs).map(|_| rng.range_f32(-1.0, 1.0)).collect();
            let cpu = mlp.forward(features.clone(), rows);
            let gpu = GpuMlp::new(ctx.clone(), &mlp).expect("upload").forward(&features, rows).expect("forward");
            let scale = cpu.appearance.iter().chain(&cpu.motion).fold(0.0f32, |a, b| a.max(b.abs()));
            let worst = |a: &[f32], b: &[f32]| a.iter().zip(b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
            let wa = worst(&cpu.appearance, &gpu.appearance);
            assert!(wa <= 1e-5 * scale, "{inputs}: appearance off by {wa} (scale {scale})");
            if motion {
                let wm = worst(&cpu.motion, &gpu.motion);
                assert!(wm <= 1e-5 * scale, "{inputs}: motion off by {wm}");
            } else {
                assert!(gpu.motion.iter().all(|&m| m == 0.0));
            }
            assert!(GpuMlp::new(ctx.clone(), &mlp).expect("upload").forward(&features[1..], rows).is_err());
        }
        let beyond = Mlp::new(47, 240, true, &mut rng);
        assert!(GpuMlp::new(ctx.clone(), &beyond).is_err(), "more work per row than verified is refused");
    }

    #[test]
    fn the_mlp_shader_uses_the_rust_sizes() {
        use crate::dynamics::mlp::{APPEARANCE_OUTPUTS, MOTION_OUTPUTS};
        use crate::wgsl_consts::wgsl_constant;
        let mlp = include_str!("../../shaders/dynamics_mlp.wgsl");
        let value = |name: &str| wgsl_constant(mlp, name).unwrap_or_else(|| panic!("no const {name}"))[0] as usize;
        assert_eq!(value("MAX_HIDDEN"), super::MAX_HIDDEN);
        assert_eq!(value("APPEARANCE"), APPEARANCE_OUTPUTS);
        assert_eq!(value("MOTION"), MOTION_OUTPUTS);
        assert_eq!(value("OUT"), APPEARANCE_OUTPUTS + MOTION_OUTPUTS);
    }
}
