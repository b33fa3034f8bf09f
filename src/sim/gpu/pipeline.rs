//! Building blocks of the standalone compute kernels (the distance grid, the dynamics
//! encoder and MLP): a pipeline and its bind-group layout from a WGSL source and the kinds
//! of its bindings, and the bind group of one call's buffers. The MPM solver's kernels use
//! the same `Slot` layouts (`setup.rs`).

use super::{GpuContext, GpuError};

/// Binding kinds of a kernel's layout, in binding order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slot {
    /// A uniform buffer.
    Uniform,
    /// A read-only storage buffer.
    Read,
    /// A read-write storage buffer.
    Write,
}

/// Most workgroups along one dimension of a dispatch: WebGPU's default
/// `maxComputeWorkgroupsPerDimension`, which `GpuContext` and Bevy's device both keep.
pub const MAX_WORKGROUPS: usize = 65_535;

/// Workgroups of `workgroup` threads for a kernel over `items` that strides over whatever
/// [`MAX_WORKGROUPS`] workgroups do not reach (at least one, so an empty pass still runs).
pub fn grid_stride_groups(items: usize, workgroup: usize) -> u32 {
    items.div_ceil(workgroup).clamp(1, MAX_WORKGROUPS) as u32
}

/// Usage of every storage buffer the kernels share: bound as storage, copied from (read-backs,
/// compaction) and to (uploads, clears).
pub const STORAGE_USAGE: wgpu::BufferUsages =
    wgpu::BufferUsages::STORAGE.union(wgpu::BufferUsages::COPY_SRC).union(wgpu::BufferUsages::COPY_DST);

/// An uninitialised storage buffer of `bytes` with [`STORAGE_USAGE`].
pub fn storage_buffer(device: &wgpu::Device, label: &str, bytes: u64) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes,
        usage: STORAGE_USAGE,
        mapped_at_creation: false,
    })
}

/// The bind-group layout of `slots` (bindings 0, 1, … for compute).
pub fn bind_group_layout(device: &wgpu::Device, label: &str, slots: &[Slot]) -> wgpu::BindGroupLayout {
    let entries: Vec<wgpu::BindGroupLayoutEntry> = slots
        .iter()
        .enumerate()
        .map(|(i, slot)| wgpu::BindGroupLayoutEntry {
            binding: i as u32,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: match slot {
                    Slot::Uniform => wgpu::BufferBindingType::Uniform,
                    Slot::Read => wgpu::BufferBindingType::Storage { read_only: true },
                    Slot::Write => wgpu::BufferBindingType::Storage { read_only: false },
                },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        })
        .collect();
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(label), entries: &entries })
}

/// A compiled kernel: its pipeline and the layout its bind groups follow.
pub struct ComputeKernel {
    /// The pipeline.
    pub pipeline: wgpu::ComputePipeline,
    /// Its bind-group layout.
    pub layout: wgpu::BindGroupLayout,
}

impl ComputeKernel {
    /// Compiles `entry` of the WGSL `source` with bindings `slots`; a shader that does not
    /// validate is an error naming `label`.
    pub fn new(ctx: &GpuContext, label: &str, source: &str, entry: &str, slots: &[Slot]) -> Result<Self, GpuError> {
        let device = &ctx.device;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(label),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let layout = bind_group_layout(device, label, slots);
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(label),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(label),
            layout: Some(&pipeline_layout),
            module: &module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
        });
        if let Some(e) = futures_lite::future::block_on(scope.pop()) {
            return Err(GpuError::Device(format!("the {label} kernel does not build: {e}")));
        }
        Ok(Self { pipeline, layout })
    }

    /// The bind group of `buffers`, bound 0, 1, … in order.
    pub fn bind(&self, ctx: &GpuContext, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() })
            .collect();
        ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &self.layout,
            entries: &entries,
        })
    }

    /// Records one dispatch of `workgroups` groups with `bind_group`.
    pub fn dispatch(&self, encoder: &mut wgpu::CommandEncoder, bind_group: &wgpu::BindGroup, workgroups: u32) {
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes: None });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, bind_group, &[]);
        pass.dispatch_workgroups(workgroups, 1, 1);
    }

    /// Records one dispatch with `bind_group` whose workgroups are the indirect arguments at
    /// `offset` of `args` (written by an earlier pass: `plan::frame_args_offset`).
    pub fn dispatch_indirect(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        bind_group: &wgpu::BindGroup,
        args: &wgpu::Buffer,
        offset: u64,
    ) {
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes: None });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, bind_group, &[]);
        pass.dispatch_workgroups_indirect(args, offset);
    }
}
