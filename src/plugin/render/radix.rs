//! GPU radix sort of (u32 key, u32 value) pairs: eight stable 4-bit passes, each a
//! histogram / exclusive-scan / scatter triple of compute dispatches (the kernels and their
//! design are documented in `shaders/splat_radix_sort.wgsl`).
//!
//! The splat renderer sorts (depth key, splat index) with it every frame; [`GpuRadixSort::sort_blocking`]
//! runs one sort on its own and reads the result back (used by the tests, handy for tools).

use std::borrow::Cow;
use std::num::NonZeroU64;

use bevy::render::render_resource::binding_types::{
    storage_buffer_read_only_sized, storage_buffer_sized, uniform_buffer_sized,
};
use bevy::render::render_resource::{
    BindGroup, BindGroupEntries, BindGroupLayout, BindGroupLayoutEntries, Buffer, BufferBinding, BufferDescriptor,
    BufferUsages, CommandEncoderDescriptor, ComputePass, ComputePassDescriptor, ComputePipeline, MapMode,
    PipelineLayoutDescriptor, PollType, RawComputePipelineDescriptor, ShaderModuleDescriptor, ShaderSource,
    ShaderStages,
};
use bevy::render::renderer::{RenderDevice, RenderQueue};
use bytemuck::{Pod, Zeroable};

/// Elements per workgroup (one per thread).
pub const RADIX_BLOCK: u32 = 256;
/// Key bits sorted per pass: 16 digits, whose one-hot counters pack into a `vec4<u32>`.
pub const RADIX_BITS_PER_PASS: u32 = 4;
/// Passes for a full 32-bit key.
pub const RADIX_PASSES: u32 = u32::BITS / RADIX_BITS_PER_PASS;
/// Digits per pass.
const DIGITS: u64 = 1 << RADIX_BITS_PER_PASS;
/// Byte stride between the per-pass parameter blocks: 256 is the largest
/// `min_uniform_buffer_offset_alignment` wgpu allows, so it is valid on every device.
pub const UNIFORM_STRIDE: u64 = 256;
/// Most workgroups a dispatch may have along one dimension (wgpu's default limit).
pub const MAX_GROUPS_PER_DIMENSION: u32 = 65_535;

const SHADER: &str = include_str!("../../../shaders/splat_radix_sort.wgsl");

/// `Params` in the shader.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct RadixParams {
    count: u32,
    shift: u32,
    num_blocks: u32,
    _pad: u32,
}

/// A 1D workload of `groups` workgroups as a 2D dispatch within the per-dimension limit; the
/// kernels recover the linear index as `x + y · groups_x`.
pub fn dispatch_size(groups: u32) -> (u32, u32) {
    if groups <= MAX_GROUPS_PER_DIMENSION {
        (groups.max(1), 1)
    } else {
        (MAX_GROUPS_PER_DIMENSION, groups.div_ceil(MAX_GROUPS_PER_DIMENSION))
    }
}

/// The three compute pipelines of the sort.
#[derive(Debug, Clone)]
pub struct GpuRadixSort {
    layout: BindGroupLayout,
    histogram: ComputePipeline,
    scan: ComputePipeline,
    scatter: ComputePipeline,
}

/// Ping-pong buffers for sorting up to `capacity` pairs. The input goes into (and the sorted
/// output comes out of) [`Self::keys`] / [`Self::values`].
#[derive(Debug, Clone)]
pub struct RadixSortBuffers {
    /// Keys to sort; sorted after [`GpuRadixSort::encode`].
    pub keys: Buffer,
    /// Values carried with the keys.
    pub values: Buffer,
    params: Buffer,
    bind_groups: [BindGroup; 2],
    /// Largest number of pairs these buffers hold.
    pub capacity: u32,
}

fn storage(device: &RenderDevice, label: &'static str, bytes: u64, extra: BufferUsages) -> Buffer {
    device.create_buffer(&BufferDescriptor {
        label: Some(label),
        size: bytes.max(16),
        usage: BufferUsages::STORAGE | BufferUsages::COPY_DST | extra,
        mapped_at_creation: false,
    })
}

impl GpuRadixSort {
    /// Compiles the kernels.
    pub fn new(device: &RenderDevice) -> Self {
        let module = device.create_and_validate_shader_module(ShaderModuleDescriptor {
            label: Some("splat_radix_sort"),
            source: ShaderSource::Wgsl(Cow::Borrowed(SHADER)),
        });
        let layout = device.create_bind_group_layout(
            "splat_radix_sort_layout",
            &BindGroupLayoutEntries::sequential(
                ShaderStages::COMPUTE,
                (
                    uniform_buffer_sized(true, NonZeroU64::new(size_of::<RadixParams>() as u64)),
                    storage_buffer_read_only_sized(false, None),
                    storage_buffer_read_only_sized(false, None),
                    storage_buffer_sized(false, None),
                    storage_buffer_sized(false, None),
                    storage_buffer_sized(false, None),
                ),
            ),
        );
        let pipeline_layout = device.create_pipeline_layout(&PipelineLayoutDescriptor {
            label: Some("splat_radix_sort"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = |entry: &str| {
            device.create_compute_pipeline(&RawComputePipelineDescriptor {
                label: Some("splat_radix_sort"),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        Self { histogram: pipeline("histogram"), scan: pipeline("scan"), scatter: pipeline("scatter"), layout }
    }

    /// Buffers for sorting up to `capacity` pairs.
    pub fn buffers(&self, device: &RenderDevice, capacity: u32) -> RadixSortBuffers {
        let n = u64::from(capacity.max(1));
        let blocks = u64::from(capacity.max(1).div_ceil(RADIX_BLOCK));
        let keys = storage(device, "splat_sort_keys", n * 4, BufferUsages::COPY_SRC);
        let values = storage(device, "splat_sort_values", n * 4, BufferUsages::COPY_SRC);
        let keys_tmp = storage(device, "splat_sort_keys_tmp", n * 4, BufferUsages::empty());
        let values_tmp = storage(device, "splat_sort_values_tmp", n * 4, BufferUsages::empty());
        let hist = storage(device, "splat_sort_histogram", blocks * DIGITS * 4, BufferUsages::empty());
        let params = device.create_buffer(&BufferDescriptor {
            label: Some("splat_sort_params"),
            size: UNIFORM_STRIDE * u64::from(RADIX_PASSES),
            usage: BufferUsages::UNIFORM | BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let params_binding =
            BufferBinding { buffer: &params, offset: 0, size: NonZeroU64::new(size_of::<RadixParams>() as u64) };
        let group = |label, ki: &Buffer, vi: &Buffer, ko: &Buffer, vo: &Buffer| {
            device.create_bind_group(
                label,
                &self.layout,
                &BindGroupEntries::sequential((
                    params_binding.clone(),
                    ki.as_entire_binding(),
                    vi.as_entire_binding(),
                    ko.as_entire_binding(),
                    vo.as_entire_binding(),
                    hist.as_entire_binding(),
                )),
            )
        };
        let bind_groups = [
            group("splat_sort_a_to_b", &keys, &values, &keys_tmp, &values_tmp),
            group("splat_sort_b_to_a", &keys_tmp, &values_tmp, &keys, &values),
        ];
        RadixSortBuffers { keys, values, params, bind_groups, capacity }
    }

    /// Writes the per-pass parameters for sorting `count` pairs (before the encoded commands run).
    pub fn write_params(&self, queue: &RenderQueue, buffers: &RadixSortBuffers, count: u32) {
        let num_blocks = count.div_ceil(RADIX_BLOCK);
        let mut bytes = vec![0u8; (UNIFORM_STRIDE * u64::from(RADIX_PASSES)) as usize];
        for pass in 0..RADIX_PASSES {
            let p = RadixParams { count, shift: pass * RADIX_BITS_PER_PASS, num_blocks, _pad: 0 };
            let at = (UNIFORM_STRIDE * u64::from(pass)) as usize;
            bytes[at..at + size_of::<RadixParams>()].copy_from_slice(bytemuck::bytes_of(&p));
        }
        queue.write_buffer(&buffers.params, 0, &bytes);
    }

    /// Records the sort of the first `count` pairs of `buffers` (at most its capacity) into a
    /// compute pass; [`Self::write_params`] must have been called with the same `count`.
    pub fn encode(&self, pass: &mut ComputePass<'_>, buffers: &RadixSortBuffers, count: u32) {
        let count = count.min(buffers.capacity);
        if count < 2 {
            return;
        }
        let (gx, gy) = dispatch_size(count.div_ceil(RADIX_BLOCK));
        for k in 0..RADIX_PASSES {
            let group = &buffers.bind_groups[(k % 2) as usize];
            let offset = (UNIFORM_STRIDE * u64::from(k)) as u32;
            pass.set_bind_group(0, group, &[offset]);
            pass.set_pipeline(&self.histogram);
            pass.dispatch_workgroups(gx, gy, 1);
            pass.set_pipeline(&self.scan);
            pass.dispatch_workgroups(1, 1, 1);
            pass.set_pipeline(&self.scatter);
            pass.dispatch_workgroups(gx, gy, 1);
        }
    }

    /// Sorts `keys` (carrying `values`, which must be as long) on the GPU, stably, and waits for
    /// the result.
    pub fn sort_blocking(
        &self,
        device: &RenderDevice,
        queue: &RenderQueue,
        keys: &[u32],
        values: &[u32],
    ) -> Result<(Vec<u32>, Vec<u32>), String> {
        if keys.len() != values.len() {
            return Err(format!("{} keys but {} values", keys.len(), values.len()));
        }
        let count = u32::try_from(keys.len()).map_err(|_| "more than 2³² keys".to_owned())?;
        let buffers = self.buffers(device, count);
        queue.write_buffer(&buffers.keys, 0, bytemuck::cast_slice(keys));
        queue.write_buffer(&buffers.values, 0, bytemuck::cast_slice(values));
        self.write_params(queue, &buffers, count);
        let bytes = u64::from(count) * 4;
        let readback = device.create_buffer(&BufferDescriptor {
            label: Some("splat_sort_readback"),
            size: (2 * bytes).max(16),
            usage: BufferUsages::MAP_READ | BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = device.create_command_encoder(&CommandEncoderDescriptor { label: Some("splat_sort") });
        {
            let mut pass = encoder
                .begin_compute_pass(&ComputePassDescriptor { label: Some("splat_sort"), timestamp_writes: None });
            self.encode(&mut pass, &buffers, count);
        }
        if bytes > 0 {
            encoder.copy_buffer_to_buffer(&buffers.keys, 0, &readback, 0, bytes);
            encoder.copy_buffer_to_buffer(&buffers.values, 0, &readback, bytes, bytes);
        }
        queue.submit([encoder.finish()]);
        let slice = readback.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        device.poll(PollType::wait_indefinitely()).map_err(|e| format!("GPU poll failed: {e}"))?;
        rx.recv().map_err(|e| e.to_string())?.map_err(|e| format!("readback failed: {e}"))?;
        let data = slice.get_mapped_range();
        let all: &[u32] = bytemuck::cast_slice(&data);
        let out = (all[..keys.len()].to_vec(), all[keys.len()..2 * keys.len()].to_vec());
        drop(data);
        readback.unmap();
        Ok(out)
    }
}
