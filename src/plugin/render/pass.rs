//! The per-view render work, a system in Bevy's `Core3d` schedule after the main transparent
//! pass: project every visible cloud into the view's splat buffer (one dispatch per cloud),
//! radix-sort (depth key, index) on the GPU unless the CPU already did, and draw the sorted
//! splats as instanced quads into the view's main colour texture, depth-tested against (but
//! not writing) the depth buffer that the opaque pass left.
//!
//! Diagnostics: the compute work and the draw are wrapped in the spans [`PROJECT_SORT_SPAN`] and
//! [`DRAW_SPAN`], which Bevy's `RenderDiagnosticsPlugin` reports as
//! `render/<span>/elapsed_cpu` and, where the GPU has timestamp queries, `render/<span>/elapsed_gpu`.

use bevy::prelude::*;
use bevy::render::diagnostic::RecordDiagnostics;
use bevy::render::render_resource::{ComputePassDescriptor, RenderPassDescriptor, StoreOp};
use bevy::render::renderer::{RenderContext, ViewQuery};
use bevy::render::view::{ViewDepthTexture, ViewTarget};

use super::SortMode;
use super::pipelines::SplatPipelines;
use super::radix::dispatch_size;
use super::view::{SplatFrame, SplatViews};

/// Diagnostic span of the projection and sort compute pass.
pub const PROJECT_SORT_SPAN: &str = "splat_project_sort";
/// Diagnostic span of the quad draw.
pub const DRAW_SPAN: &str = "splat_draw";

/// Threads per workgroup of the projection kernel.
pub const PROJECT_WORKGROUP: u32 = 256;

/// Projects, sorts and draws the splats of the current view.
pub fn draw_splats(
    view: ViewQuery<(&ViewTarget, &ViewDepthTexture)>,
    views: Res<SplatViews>,
    frame: Res<SplatFrame>,
    pipelines: Option<Res<SplatPipelines>>,
    mut ctx: RenderContext,
) {
    let Some(pipelines) = pipelines else { return };
    let Some(splats) = views.0.get(&view.entity()) else { return };
    if frame.total == 0 || splats.capacity < frame.total {
        return;
    }
    let (target, depth) = view.into_inner();
    let diagnostics = ctx.diagnostic_recorder();
    let diagnostics = diagnostics.as_deref();

    {
        let encoder = ctx.command_encoder();
        let span = diagnostics.time_span(encoder, PROJECT_SORT_SPAN);
        {
            let mut pass = encoder.begin_compute_pass(&ComputePassDescriptor {
                label: Some("splat_project_sort"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&pipelines.project);
            pass.set_bind_group(0, &splats.project_bind_group, &[]);
            for (cloud, group) in frame.clouds.iter().zip(&frame.cloud_bind_groups) {
                pass.set_bind_group(1, group, &[]);
                let (x, y) = dispatch_size(cloud.gpu.count.div_ceil(PROJECT_WORKGROUP));
                pass.dispatch_workgroups(x, y, 1);
            }
            if splats.sort_mode == SortMode::Gpu {
                pipelines.sort.encode(&mut pass, &splats.sort, frame.total);
            }
        }
        span.end(encoder);
    }

    let mut pass = ctx.begin_tracked_render_pass(RenderPassDescriptor {
        label: Some("splat_draw"),
        color_attachments: &[Some(target.get_color_attachment())],
        // Load the opaque pass's depth; the pipeline never writes it (Store keeps it for later passes).
        depth_stencil_attachment: Some(depth.get_attachment(StoreOp::Store)),
        timestamp_writes: None,
        occlusion_query_set: None,
        multiview_mask: None,
    });
    let span = diagnostics.pass_span(&mut pass, DRAW_SPAN);
    let v = splats.viewport.as_vec4();
    pass.set_viewport(v.x, v.y, v.z, v.w, 0.0, 1.0);
    pass.set_render_pipeline(&splats.draw_pipeline);
    pass.set_bind_group(0, &splats.draw_bind_group, &[]);
    pass.draw(0..4, 0..frame.total);
    span.end(&mut pass);
}
