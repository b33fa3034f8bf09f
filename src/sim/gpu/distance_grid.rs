//! A collision mesh's signed-distance grid on the GPU: the values uploaded once, sampled by
//! `shaders/distance_grid.wgsl` (φ and ∇φ, trilinear), whose CPU twin is
//! [`DistanceGrid::sample`]. The GPU snapping of landed particles reads the mesh through it.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use glam::Vec3;
use wgpu::util::DeviceExt;

use super::pipeline::{ComputeKernel, MAX_WORKGROUPS, Slot};
use super::{GpuContext, GpuError};
use crate::mesh::DistanceGrid;

/// The sampling function every kernel that reads the mesh shares.
pub(crate) const SAMPLE_SHADER: &str = include_str!("../../../shaders/distance_sample.wgsl");
const KERNEL_SHADER: &str = include_str!("../../../shaders/distance_grid.wgsl");
/// The WGSL's φ outside the grid.
const OUTSIDE: f32 = f32::MAX;
/// Threads per workgroup of the `sample` kernel.
const WORKGROUP: usize = 64;

/// `GridInfo` of the WGSL.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct GridInfo {
    origin: [f32; 3],
    spacing: f32,
    dims: [u32; 3],
    count: u32,
}

/// A [`DistanceGrid`] on the GPU.
pub struct GpuDistanceGrid {
    ctx: Arc<GpuContext>,
    info: GridInfo,
    /// `info` as a uniform, for the kernels that bind the grid.
    info_buffer: wgpu::Buffer,
    values: wgpu::Buffer,
    kernel: ComputeKernel,
}

impl GpuDistanceGrid {
    /// Uploads `grid`'s values.
    pub fn new(ctx: Arc<GpuContext>, grid: &DistanceGrid) -> Result<Self, GpuError> {
        let device = &ctx.device;
        let limit = device.limits().max_storage_buffer_binding_size;
        if grid.bytes() as u64 > limit {
            return Err(GpuError::Step(format!("a {} byte distance grid exceeds the device's {limit}", grid.bytes())));
        }
        let values = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("distance grid"),
            contents: bytemuck::cast_slice(&grid.values),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let slots = [Slot::Uniform, Slot::Read, Slot::Read, Slot::Write];
        let kernel =
            ComputeKernel::new(&ctx, "distance_grid", &format!("{SAMPLE_SHADER}\n{KERNEL_SHADER}"), "sample", &slots)?;
        let info =
            GridInfo { origin: grid.origin.to_array(), spacing: grid.spacing, dims: grid.dims.to_array(), count: 0 };
        let info_buffer = ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("distance grid info"),
            contents: bytemuck::bytes_of(&info),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        Ok(Self { ctx, info, info_buffer, values, kernel })
    }

    /// The grid's values (bound by the kernels that read the mesh).
    pub(crate) fn values(&self) -> &wgpu::Buffer {
        &self.values
    }

    /// A uniform holding the grid's `GridInfo` (`distance_sample.wgsl`).
    pub(crate) fn info_uniform(&self) -> &wgpu::Buffer {
        &self.info_buffer
    }

    /// `(φ, ∇φ)` at each point, `None` outside the grid: [`DistanceGrid::sample`] on the GPU.
    pub fn sample(&self, points: &[Vec3]) -> Result<Vec<Option<(f32, Vec3)>>, GpuError> {
        if points.is_empty() {
            return Ok(Vec::new());
        }
        let groups = u32::try_from(points.len().div_ceil(WORKGROUP)).ok().filter(|&g| g as usize <= MAX_WORKGROUPS);
        let Some(groups) = groups else {
            return Err(GpuError::Step(format!(
                "{} points in one dispatch, at most {}",
                points.len(),
                MAX_WORKGROUPS * WORKGROUP
            )));
        };
        let device = &self.ctx.device;
        let info = GridInfo { count: points.len() as u32, ..self.info };
        let uniform = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("distance grid info"),
            contents: bytemuck::bytes_of(&info),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let padded: Vec<[f32; 4]> = points.iter().map(|p| p.extend(0.0).to_array()).collect();
        let input = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("distance grid points"),
            contents: bytemuck::cast_slice(&padded),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let bytes = (points.len() * 16) as u64;
        let output = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("distance grid samples"),
            size: bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let bind_group = self.kernel.bind(&self.ctx, &[&uniform, &self.values, &input, &output]);
        let mut encoder = device.create_command_encoder(&Default::default());
        self.kernel.dispatch(&mut encoder, &bind_group, groups);
        self.ctx.queue.submit([encoder.finish()]);
        let out: Vec<[f32; 4]> = self.ctx.read_buffer(&output, bytes)?;
        Ok(out.into_iter().map(|[x, y, z, phi]| (phi != OUTSIDE).then_some((phi, Vec3::new(x, y, z)))).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{CollisionMesh, ellipsoid};
    use crate::rng::SplitMix64;
    use crate::wgsl_consts::wgsl_constant;

    /// The WGSL sampler equals the CPU twin: φ to 1e-5 of the grid's extent, ∇φ to 1e-4, and
    /// the same points outside.
    #[test]
    fn gpu_sampling_equals_the_cpu_twin() {
        let Some(ctx) = crate::sim::gpu::tests::context() else { return };
        let mesh =
            CollisionMesh::new(ellipsoid(Vec3::new(0.1, 0.0, -0.2), Vec3::new(1.0, 0.5, 0.7), 24, 32)).expect("mesh");
        let grid = DistanceGrid::build(&mesh, 40).expect("grid");
        let gpu = GpuDistanceGrid::new(ctx, &grid).expect("upload");
        let mut rng = SplitMix64::new(5);
        let b = mesh.bounds();
        let mut points: Vec<Vec3> = (0..5000)
            .map(|_| b.min - 0.5 + (b.size() + 1.0) * Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()))
            .collect();
        points.extend([Vec3::NAN, Vec3::splat(1e30), grid.origin]);
        let got = gpu.sample(&points).expect("sample");
        let scale = b.size().max_element();
        let (mut outside, mut inside) = (0, 0);
        for (p, (g, c)) in points.iter().zip(got.iter().zip(points.iter().map(|&p| grid.sample(p)))) {
            match (g, c) {
                (Some((gp, gg)), Some((cp, cg))) => {
                    inside += 1;
                    assert!((gp - cp).abs() <= 1e-5 * scale, "φ({p}): GPU {gp}, CPU {cp}");
                    assert!((*gg - cg).length() <= 1e-4 * cg.length().max(1.0), "∇φ({p}): GPU {gg}, CPU {cg}");
                }
                (None, None) => outside += 1,
                _ => panic!("{p}: GPU {g:?}, CPU {c:?}"),
            }
        }
        assert!(inside > 2000 && outside > 100, "{inside} inside, {outside} outside the grid");
    }

    #[test]
    fn the_shader_marks_outside_as_the_rust_side_reads_it() {
        assert_eq!(wgsl_constant(SAMPLE_SHADER, "OUTSIDE").map(|v| v[0] as f32), Some(OUTSIDE));
    }
}
