//! The GPU pipelines: projection (compute), radix sort (compute, [`GpuRadixSort`]) and the
//! quad draw (render, one per target format × sample count).
//!
//! Pipelines are created directly on the [`RenderDevice`] from WGSL embedded with
//! `include_str!`, not through Bevy's asynchronous `PipelineCache`: the kernels have no
//! variants except the draw's colour format and sample count, and creating them synchronously
//! means a splat is never skipped for a frame while a pipeline compiles (which keeps headless
//! renders and tests deterministic).

use std::borrow::Cow;
use std::num::NonZeroU64;

use bevy::core_pipeline::core_3d::CORE_3D_DEPTH_FORMAT;
use bevy::platform::collections::HashMap;
use bevy::prelude::{FromWorld, Resource, World};
use bevy::render::render_resource::binding_types::{
    storage_buffer_read_only_sized, storage_buffer_sized, uniform_buffer_sized,
};
use bevy::render::render_resource::{
    BindGroupLayout, BindGroupLayoutEntries, BlendState, ColorTargetState, ColorWrites, CompareFunction,
    ComputePipeline, DepthStencilState, MultisampleState, PipelineLayout, PipelineLayoutDescriptor, PrimitiveState,
    PrimitiveTopology, RawComputePipelineDescriptor, RawFragmentState, RawRenderPipelineDescriptor, RawVertexState,
    RenderPipeline, ShaderModule, ShaderModuleDescriptor, ShaderSource, ShaderStages, TextureFormat,
};
use bevy::render::renderer::RenderDevice;

use super::radix::GpuRadixSort;
use super::view::{CloudParams, ViewParams};

const PROJECT_SHADER: &str =
    concat!(include_str!("../../../shaders/splat_common.wgsl"), include_str!("../../../shaders/splat_project.wgsl"));
const DRAW_SHADER: &str =
    concat!(include_str!("../../../shaders/splat_common.wgsl"), include_str!("../../../shaders/splat_draw.wgsl"));

/// Every pipeline and layout of the splat renderer (a render-world resource).
#[derive(Resource)]
pub struct SplatPipelines {
    /// Projection group 0: view uniform, splats, sort keys, sort values.
    pub project_view_layout: BindGroupLayout,
    /// Projection group 1: cloud uniform, Gaussians, SH, surface-shading grids.
    pub project_cloud_layout: BindGroupLayout,
    /// The projection kernel.
    pub project: ComputePipeline,
    /// The depth sort.
    pub sort: GpuRadixSort,
    /// Draw group 0: view uniform, splats, draw order.
    pub draw_layout: BindGroupLayout,
    draw_module: ShaderModule,
    draw_pipeline_layout: PipelineLayout,
    draw: HashMap<(TextureFormat, u32), RenderPipeline>,
}

fn uniform<T>() -> Option<NonZeroU64> {
    NonZeroU64::new(size_of::<T>() as u64)
}

impl FromWorld for SplatPipelines {
    fn from_world(world: &mut World) -> Self {
        Self::new(world.resource::<RenderDevice>())
    }
}

impl SplatPipelines {
    /// Compiles the kernels and creates the layouts.
    pub fn new(device: &RenderDevice) -> Self {
        let project_view_layout = device.create_bind_group_layout(
            "splat_project_view",
            &BindGroupLayoutEntries::sequential(
                ShaderStages::COMPUTE,
                (
                    uniform_buffer_sized(false, uniform::<ViewParams>()),
                    storage_buffer_sized(false, None),
                    storage_buffer_sized(false, None),
                    storage_buffer_sized(false, None),
                ),
            ),
        );
        let project_cloud_layout = device.create_bind_group_layout(
            "splat_project_cloud",
            &BindGroupLayoutEntries::sequential(
                ShaderStages::COMPUTE,
                (
                    uniform_buffer_sized(false, uniform::<CloudParams>()),
                    storage_buffer_read_only_sized(false, None),
                    storage_buffer_read_only_sized(false, None),
                    storage_buffer_read_only_sized(false, None),
                ),
            ),
        );
        let project_module = device.create_and_validate_shader_module(ShaderModuleDescriptor {
            label: Some("splat_project"),
            source: ShaderSource::Wgsl(Cow::Borrowed(PROJECT_SHADER)),
        });
        let project_layout = device.create_pipeline_layout(&PipelineLayoutDescriptor {
            label: Some("splat_project"),
            bind_group_layouts: &[Some(&project_view_layout), Some(&project_cloud_layout)],
            immediate_size: 0,
        });
        let project = device.create_compute_pipeline(&RawComputePipelineDescriptor {
            label: Some("splat_project"),
            layout: Some(&project_layout),
            module: &project_module,
            entry_point: Some("project"),
            compilation_options: Default::default(),
            cache: None,
        });
        let draw_layout = device.create_bind_group_layout(
            "splat_draw",
            &BindGroupLayoutEntries::sequential(
                ShaderStages::VERTEX_FRAGMENT,
                (
                    uniform_buffer_sized(false, uniform::<ViewParams>()),
                    storage_buffer_read_only_sized(false, None).visibility(ShaderStages::VERTEX),
                    storage_buffer_read_only_sized(false, None).visibility(ShaderStages::VERTEX),
                ),
            ),
        );
        let draw_module = device.create_and_validate_shader_module(ShaderModuleDescriptor {
            label: Some("splat_draw"),
            source: ShaderSource::Wgsl(Cow::Borrowed(DRAW_SHADER)),
        });
        let draw_pipeline_layout = device.create_pipeline_layout(&PipelineLayoutDescriptor {
            label: Some("splat_draw"),
            bind_group_layouts: &[Some(&draw_layout)],
            immediate_size: 0,
        });
        Self {
            project_view_layout,
            project_cloud_layout,
            project,
            sort: GpuRadixSort::new(device),
            draw_layout,
            draw_module,
            draw_pipeline_layout,
            draw: HashMap::default(),
        }
    }

    /// The quad pipeline for a view whose main texture has `format` and `samples` MSAA samples
    /// (created on first use): premultiplied-alpha "over" blending, depth test GreaterEqual
    /// against Bevy's reverse-z depth buffer, no depth write, no culling.
    pub fn draw_pipeline(&mut self, device: &RenderDevice, format: TextureFormat, samples: u32) -> RenderPipeline {
        let (module, layout) = (&self.draw_module, &self.draw_pipeline_layout);
        self.draw
            .entry((format, samples))
            .or_insert_with(|| {
                device.create_render_pipeline(&RawRenderPipelineDescriptor {
                    label: Some("splat_draw"),
                    layout: Some(layout),
                    vertex: RawVertexState {
                        module,
                        entry_point: Some("vertex"),
                        compilation_options: Default::default(),
                        buffers: &[],
                    },
                    primitive: PrimitiveState { topology: PrimitiveTopology::TriangleStrip, ..Default::default() },
                    depth_stencil: Some(DepthStencilState {
                        format: CORE_3D_DEPTH_FORMAT,
                        depth_write_enabled: Some(false),
                        depth_compare: Some(CompareFunction::GreaterEqual),
                        stencil: Default::default(),
                        bias: Default::default(),
                    }),
                    multisample: MultisampleState { count: samples, ..Default::default() },
                    fragment: Some(RawFragmentState {
                        module,
                        entry_point: Some("fragment"),
                        compilation_options: Default::default(),
                        targets: &[Some(ColorTargetState {
                            format,
                            blend: Some(BlendState::PREMULTIPLIED_ALPHA_BLENDING),
                            write_mask: ColorWrites::ALL,
                        })],
                    }),
                    multiview_mask: None,
                    cache: None,
                })
            })
            .clone()
    }
}
