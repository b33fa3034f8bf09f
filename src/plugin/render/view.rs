//! Per-frame and per-view GPU state, prepared in the `Render` schedule.
//!
//! - [`upload_dynamic_splats`]: changed [`crate::plugin::DynamicSplats`] → their GPU buffers.
//! - [`prepare_splat_frame`]: the visible clouds laid end to end — cloud k's Gaussians get the
//!   global indices `base_k .. base_k + count_k` of one concatenated splat buffer per view, so
//!   every cloud in a view is sorted together — plus a uniform block per cloud.
//! - [`prepare_splat_views`]: per camera, our pinhole model of Bevy's view
//!   ([`super::camera::camera_from_view_matrices`], then the CPU reference's
//!   [`ProjectionView`] for the clamp limits), buffers sized for the frame, bind groups, and with
//!   [`SortMode::Cpu`] the draw order computed here with rayon.

use bevy::math::{Affine3A, Mat3, Mat4, UVec2, UVec4, Vec3};
use bevy::platform::collections::HashMap;
use bevy::prelude::*;
use bevy::render::render_asset::RenderAssets;
use bevy::render::render_resource::{
    BindGroup, BindGroupEntries, Buffer, BufferBinding, BufferDescriptor, BufferUsages, RenderPipeline,
};
use bevy::render::renderer::{RenderDevice, RenderQueue};
use bevy::render::view::{ExtractedView, Msaa, ViewTarget};
use bytemuck::{Pod, Zeroable};
use rayon::prelude::*;

use super::camera::camera_from_view_matrices;
use super::extract::{CloudSource, ExtractedSplats};
use super::gpu_cloud::{GpuCloud, GpuSplatCloud};
use super::pipelines::SplatPipelines;
use super::radix::{RadixSortBuffers, UNIFORM_STRIDE};
use super::shading::{NoShading, ShadingBuffers, ShadingParams};
use super::{SortMode, SplatRenderSettings};
use crate::render::ProjectionView;
use crate::scene::camera::DEFAULT_FAR;

/// Key of a culled splat: sorts after every real depth key (`!bits(z)` for z > 0 is below it).
pub const CULLED_KEY: u32 = u32::MAX;

/// `View` in the shaders.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct ViewParams {
    world_to_camera: [[f32; 4]; 4],
    camera_center: [f32; 4],
    focal: [f32; 4],
    image: [f32; 4],
    limits: [f32; 4],
    clip_z: [f32; 4],
    clip_w: [f32; 4],
    viewport: [f32; 4],
    max_sh_degree: u32,
    total: u32,
    _pad: [u32; 2],
}

/// `Cloud` in the projection shader.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct CloudParams {
    world_from_local: [[f32; 4]; 4],
    local_from_world: [[f32; 4]; 4],
    base: u32,
    count: u32,
    sh_degree: u32,
    _pad: u32,
    shading: ShadingParams,
}

/// One cloud of this frame's concatenation.
#[derive(Debug, Clone)]
pub struct FrameCloud {
    /// Its GPU buffers.
    pub gpu: GpuCloud,
    /// Global index of its first Gaussian.
    pub base: u32,
    /// Cloud-local → world.
    pub world_from_local: Affine3A,
    /// Its surface shading's grids and uniform block, if it has one.
    pub shading: Option<(Buffer, ShadingParams)>,
}

/// GPU copies of the dynamic clouds, by main-world entity.
#[derive(Resource, Default)]
pub struct DynamicSplatBuffers(pub HashMap<Entity, GpuCloud>);

/// The visible clouds of this frame, laid end to end.
#[derive(Resource, Default)]
pub struct SplatFrame {
    /// The clouds, in extraction order.
    pub clouds: Vec<FrameCloud>,
    /// Projection group 1 of each cloud.
    pub cloud_bind_groups: Vec<BindGroup>,
    /// Σ Gaussians.
    pub total: u32,
    params: Option<Buffer>,
}

/// What one view needs to project, sort and draw.
pub struct ViewSplats {
    /// `ViewParams`.
    pub uniform: Buffer,
    /// Sort keys / values (the projection writes them, the radix sort sorts them).
    pub sort: RadixSortBuffers,
    /// Draw order computed on the CPU ([`SortMode::Cpu`]).
    pub cpu_order: Buffer,
    /// Gaussians the buffers hold.
    pub capacity: u32,
    /// Projection group 0.
    pub project_bind_group: BindGroup,
    /// Draw group 0 for this frame's sort mode.
    pub draw_bind_group: BindGroup,
    draw_bind_groups: [BindGroup; 2],
    /// The quad pipeline for this view's target.
    pub draw_pipeline: RenderPipeline,
    /// This frame's sort mode.
    pub sort_mode: SortMode,
    /// Viewport (x, y, width, height) in the target.
    pub viewport: UVec4,
}

/// Per-view state, by render-world view entity.
#[derive(Resource, Default)]
pub struct SplatViews(pub HashMap<Entity, ViewSplats>);

/// Bytes of one projected splat (three `vec4<f32>`).
const SPLAT_BYTES: u64 = 48;

fn mat4_cols(m: Mat4) -> [[f32; 4]; 4] {
    m.to_cols_array_2d()
}

/// Uploads the packed Gaussians of changed dynamic clouds and frees those of removed ones.
pub fn upload_dynamic_splats(
    mut extracted: ResMut<ExtractedSplats>,
    mut buffers: ResMut<DynamicSplatBuffers>,
    device: Res<RenderDevice>,
    queue: Res<RenderQueue>,
) {
    let live = &extracted.dynamic_live;
    buffers.0.retain(|entity, _| live.contains(entity));
    for (entity, packed) in std::mem::take(&mut extracted.dynamic_uploads) {
        match GpuCloud::upload(&device, &queue, &packed, buffers.0.get(&entity)) {
            Ok(gpu) => {
                buffers.0.insert(entity, gpu);
            }
            Err(why) => {
                warn!("dynamic splats of {entity} not uploaded: {why}");
                buffers.0.remove(&entity);
            }
        }
    }
}

/// Lays the visible clouds end to end and writes their uniform blocks.
#[expect(clippy::too_many_arguments, reason = "a Bevy system's resources")]
pub fn prepare_splat_frame(
    extracted: Res<ExtractedSplats>,
    assets: Res<RenderAssets<GpuSplatCloud>>,
    dynamic: Res<DynamicSplatBuffers>,
    shadings: Res<ShadingBuffers>,
    no_shading: Option<Res<NoShading>>,
    pipelines: Option<Res<SplatPipelines>>,
    mut frame: ResMut<SplatFrame>,
    device: Res<RenderDevice>,
    queue: Res<RenderQueue>,
) {
    frame.clouds.clear();
    frame.cloud_bind_groups.clear();
    frame.total = 0;
    let (Some(pipelines), Some(no_shading)) = (pipelines, no_shading) else { return };
    let mut total = 0u32;
    for instance in &extracted.instances {
        let gpu = match instance.source {
            CloudSource::Asset(id) => assets.get(id).map(|a| &a.0),
            CloudSource::Dynamic(entity) => dynamic.0.get(&entity),
            // The CPU sort needs every centre on the CPU, which resident clouds do not keep.
            CloudSource::Resident(_) if extracted.settings.sort == SortMode::Cpu => {
                warn_once!(
                    "GPU-resident splats (the GPU weather) are drawn with the GPU sort only; SortMode::Cpu skips them"
                );
                None
            }
            CloudSource::Resident(entity) => extracted.resident.get(&entity),
        };
        let Some(gpu) = gpu.filter(|g| g.count > 0) else { continue };
        let Some(next) = total.checked_add(gpu.count) else {
            warn_once!("more than 2³² visible Gaussians: the rest are not drawn");
            break;
        };
        let shading = instance.shading.and_then(|e| shadings.0.get(&e)).cloned();
        let world_from_local = instance.world_from_local;
        frame.clouds.push(FrameCloud { gpu: gpu.clone(), base: total, world_from_local, shading });
        total = next;
    }
    frame.total = total;
    if frame.clouds.is_empty() {
        return;
    }

    let needed = UNIFORM_STRIDE * frame.clouds.len() as u64;
    if frame.params.as_ref().is_none_or(|b| b.size() < needed) {
        frame.params = Some(device.create_buffer(&BufferDescriptor {
            label: Some("splat_cloud_params"),
            size: needed.next_power_of_two(),
            usage: BufferUsages::UNIFORM | BufferUsages::COPY_DST,
            mapped_at_creation: false,
        }));
    }
    let mut bytes = vec![0u8; needed as usize];
    for (k, cloud) in frame.clouds.iter().enumerate() {
        let world_from_local = Mat4::from(cloud.world_from_local);
        let linear = Mat3::from(cloud.world_from_local.matrix3);
        let params = CloudParams {
            world_from_local: mat4_cols(world_from_local),
            local_from_world: mat4_cols(Mat4::from_mat3(linear.inverse())),
            base: cloud.base,
            count: cloud.gpu.count,
            sh_degree: cloud.gpu.sh_degree,
            _pad: 0,
            shading: cloud.shading.as_ref().map(|(_, p)| *p).unwrap_or_default(),
        };
        let at = k * UNIFORM_STRIDE as usize;
        bytes[at..at + size_of::<CloudParams>()].copy_from_slice(bytemuck::bytes_of(&params));
    }
    let Some(params) = frame.params.clone() else { return };
    queue.write_buffer(&params, 0, &bytes);
    let groups: Vec<BindGroup> = frame
        .clouds
        .iter()
        .enumerate()
        .map(|(k, cloud)| {
            let binding = BufferBinding {
                buffer: &params,
                offset: UNIFORM_STRIDE * k as u64,
                size: std::num::NonZeroU64::new(size_of::<CloudParams>() as u64),
            };
            device.create_bind_group(
                "splat_cloud",
                &pipelines.project_cloud_layout,
                &BindGroupEntries::sequential((
                    binding,
                    cloud.gpu.gaussians.as_entire_binding(),
                    cloud.gpu.sh.as_entire_binding(),
                    cloud.shading.as_ref().map_or(&no_shading.0, |(b, _)| b).as_entire_binding(),
                )),
            )
        })
        .collect();
    frame.cloud_bind_groups = groups;
}

/// The view parameters for `view` rendering `total` splats, or `None` for a view that is not
/// a perspective projection (orthographic cameras are not supported).
fn view_params(view: &ExtractedView, far: f32, max_sh_degree: u8, total: u32) -> Option<ViewParams> {
    let p = view.clip_from_view;
    if p.w_axis.w != 0.0 {
        return None;
    }
    let size = UVec2::new(view.viewport.z, view.viewport.w);
    // Infinite reverse-z: clip.z = near, clip.w = −z_view, so P.w_axis.z is the near plane.
    let camera = camera_from_view_matrices(&view.world_from_view, &p, size, p.w_axis.z, far);
    let pv = ProjectionView::new(&camera, max_sh_degree);
    let w2c = Mat4::from_mat3_translation(pv.rotation, pv.translation);
    Some(ViewParams {
        world_to_camera: mat4_cols(w2c),
        camera_center: pv.camera_center.extend(1.0).to_array(),
        focal: [pv.fx, pv.fy, pv.cx, pv.cy],
        image: [pv.width, pv.height, pv.near, pv.far],
        limits: [pv.lim_x_neg, pv.lim_x_pos, pv.lim_y_neg, pv.lim_y_pos],
        clip_z: p.row(2).to_array(),
        clip_w: p.row(3).to_array(),
        viewport: [view.viewport.x as f32, view.viewport.y as f32, 0.0, 0.0],
        max_sh_degree: u32::from(max_sh_degree),
        total,
        _pad: [0; 2],
    })
}

/// The back-to-front draw order the GPU path produces, computed on the CPU: sort slots
/// s = total − 1 − gi by (key, s) with key = !bits(camera z) (or [`CULLED_KEY`] behind the near
/// plane), then map back to global indices gi. `clouds` are (base, local → world, local centres).
pub fn cpu_draw_order(
    clouds: &[(u32, Affine3A, &[Vec3])],
    total: u32,
    world_to_camera: Affine3A,
    near: f32,
) -> Vec<u32> {
    let mut keyed: Vec<u64> = Vec::with_capacity(total as usize);
    for &(base, world_from_local, positions) in clouds {
        let camera_from_local = world_to_camera * world_from_local;
        keyed.par_extend(positions.par_iter().enumerate().map(|(i, p)| {
            let z = camera_from_local.transform_point3(*p).z;
            let key = if z > near { !z.to_bits() } else { CULLED_KEY };
            let slot = total - 1 - (base + i as u32);
            (u64::from(key) << 32) | u64::from(slot)
        }));
    }
    keyed.par_sort_unstable();
    keyed.into_par_iter().map(|k| total - 1 - (k as u32)).collect()
}

fn storage(device: &RenderDevice, label: &'static str, bytes: u64) -> Buffer {
    device.create_buffer(&BufferDescriptor {
        label: Some(label),
        size: bytes.max(16),
        usage: BufferUsages::STORAGE | BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// Creates or resizes the buffers of each view, writes its uniform and (CPU sort) draw order.
pub fn prepare_splat_views(
    views: Query<(Entity, &ExtractedView, &ViewTarget, Option<&Msaa>), With<Camera3d>>,
    extracted: Res<ExtractedSplats>,
    frame: Res<SplatFrame>,
    pipelines: Option<ResMut<SplatPipelines>>,
    mut state: ResMut<SplatViews>,
    device: Res<RenderDevice>,
    queue: Res<RenderQueue>,
) {
    let Some(mut pipelines) = pipelines else { return };
    let settings: SplatRenderSettings = extracted.settings;
    let live: Vec<Entity> = views.iter().map(|(e, ..)| e).collect();
    state.0.retain(|e, _| live.contains(e));
    if frame.total == 0 {
        state.0.clear();
        return;
    }
    let total = frame.total;
    for (entity, view, target, msaa) in &views {
        let far = extracted.camera_far.get(&entity).copied().unwrap_or(DEFAULT_FAR);
        let Some(params) = view_params(view, far, settings.max_sh_degree.min(3), total) else {
            warn_once!("splats are drawn only by perspective 3D cameras; an orthographic one shows none");
            state.0.remove(&entity);
            continue;
        };
        let samples = msaa.map_or(1, Msaa::samples);
        let draw_pipeline = pipelines.draw_pipeline(&device, target.main_texture_format(), samples);
        let entry = state.0.get(&entity).filter(|v| v.capacity >= total);
        let mut view_splats = match entry {
            Some(_) => match state.0.remove(&entity) {
                Some(v) => v,
                None => continue,
            },
            None => {
                // Grow by half again so a slowly growing particle count does not reallocate every frame.
                let capacity = total.saturating_add(total / 2);
                new_view_splats(&device, &pipelines, capacity, draw_pipeline.clone())
            }
        };
        view_splats.draw_pipeline = draw_pipeline;
        view_splats.sort_mode = settings.sort;
        view_splats.viewport = view.viewport;
        queue.write_buffer(&view_splats.uniform, 0, bytemuck::bytes_of(&params));
        match settings.sort {
            SortMode::Gpu => {
                pipelines.sort.write_params(&queue, &view_splats.sort, total);
                view_splats.draw_bind_group = view_splats.draw_bind_groups[0].clone();
            }
            SortMode::Cpu => {
                let cols = params.world_to_camera;
                let w2c = Affine3A::from_mat4(Mat4::from_cols_array_2d(&cols));
                let clouds: Vec<(u32, Affine3A, &[Vec3])> =
                    frame.clouds.iter().map(|c| (c.base, c.world_from_local, &c.gpu.positions[..])).collect();
                let order = cpu_draw_order(&clouds, total, w2c, params.image[2]);
                queue.write_buffer(&view_splats.cpu_order, 0, bytemuck::cast_slice(&order));
                view_splats.draw_bind_group = view_splats.draw_bind_groups[1].clone();
            }
        }
        state.0.insert(entity, view_splats);
    }
}

fn new_view_splats(
    device: &RenderDevice,
    pipelines: &SplatPipelines,
    capacity: u32,
    draw_pipeline: RenderPipeline,
) -> ViewSplats {
    let n = u64::from(capacity);
    let uniform = device.create_buffer(&BufferDescriptor {
        label: Some("splat_view"),
        size: size_of::<ViewParams>() as u64,
        usage: BufferUsages::UNIFORM | BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let splats = storage(device, "splat_projected", n * SPLAT_BYTES);
    let cpu_order = storage(device, "splat_cpu_order", n * 4);
    let sort = pipelines.sort.buffers(device, capacity);
    let project_bind_group = device.create_bind_group(
        "splat_project_view",
        &pipelines.project_view_layout,
        &BindGroupEntries::sequential((
            uniform.as_entire_binding(),
            splats.as_entire_binding(),
            sort.keys.as_entire_binding(),
            sort.values.as_entire_binding(),
        )),
    );
    let draw = |order: &Buffer| {
        device.create_bind_group(
            "splat_draw",
            &pipelines.draw_layout,
            &BindGroupEntries::sequential((
                uniform.as_entire_binding(),
                splats.as_entire_binding(),
                order.as_entire_binding(),
            )),
        )
    };
    let draw_bind_groups = [draw(&sort.values), draw(&cpu_order)];
    ViewSplats {
        draw_bind_group: draw_bind_groups[0].clone(),
        draw_bind_groups,
        uniform,
        sort,
        cpu_order,
        capacity,
        project_bind_group,
        draw_pipeline,
        sort_mode: SortMode::Gpu,
        viewport: UVec4::ZERO,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn view_params_match_the_shader_layout() {
        // WGSL: mat4 (64) + 7 × vec4 (112) + 4 × u32 (16); the cloud block: 2 × mat4 + 4 × u32,
        // then the shading block.
        assert_eq!(size_of::<ViewParams>(), 192);
        assert_eq!(size_of::<CloudParams>(), 144 + size_of::<ShadingParams>());
        assert!(size_of::<CloudParams>() as u64 <= UNIFORM_STRIDE);
    }

    #[test]
    fn cpu_order_is_back_to_front_across_clouds_with_ties_drawn_higher_index_first() {
        // Camera at the origin looking down +z (COLMAP): depth is the z coordinate.
        let a = [Vec3::new(0.0, 0.0, 2.0), Vec3::new(1.0, 0.0, 5.0), Vec3::new(0.0, 0.0, -1.0)];
        // The second cloud is shifted 1 along z by its transform; its first centre ties with a[1].
        let b = [Vec3::new(0.0, 1.0, 4.0), Vec3::new(0.0, 0.0, 2.5)];
        let shift = Affine3A::from_translation(Vec3::Z);
        let clouds: Vec<(u32, Affine3A, &[Vec3])> = vec![(0, Affine3A::IDENTITY, &a), (3, shift, &b)];
        let order = cpu_draw_order(&clouds, 5, Affine3A::IDENTITY, 0.1);
        // Depths: 0 → 2, 1 → 5, 2 → behind, 3 → 5, 4 → 3.5. Farthest first; the tie 1/3 draws 3
        // first so the lower index ends in front (the CPU reference's (depth, index) order);
        // the culled splat goes last.
        assert_eq!(order, vec![3, 1, 4, 0, 2]);
    }
}
