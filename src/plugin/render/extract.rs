//! Main world → render world: which clouds are visible where, the Gaussians of changed
//! [`DynamicSplats`], the renderer settings and each camera's far plane.
//!
//! Asset clouds ([`SplatCloudInstance`]) reach the GPU through Bevy's render-asset machinery
//! ([`super::gpu_cloud::GpuSplatCloud`]: uploaded once per asset, again whenever the asset
//! changes, shared by every instance). Dynamic clouds are packed here when their component
//! changed (`Ref::is_changed`, which includes being added) and uploaded in `Render`.
//! [`GpuResidentSplats`] are already on the GPU: their buffer handles are passed on as they are.
//! Changed [`SplatShading`] grids are packed here too (`super::shading`); a
//! [`GpuResidentShading`]'s grids are on the GPU already: its buffer is passed on.

use bevy::camera::Projection;
use bevy::math::Affine3A;
use bevy::platform::collections::{HashMap, HashSet};
use bevy::prelude::*;
use bevy::render::Extract;
use bevy::render::renderer::RenderDevice;
use bevy::render::sync_world::RenderEntity;

use super::SplatRenderSettings;
use super::gpu_cloud::{GpuCloud, PackedCloud, pack_for_device};
use super::shading::{PackedShading, ShadingParams, pack_component, resident_component};
use crate::plugin::{
    DynamicSplats, GpuResidentShading, GpuResidentSplats, SplatCloud, SplatCloudInstance, SplatShading,
};

/// Where an instance's Gaussians live on the GPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CloudSource {
    /// A [`SplatCloud`] asset (the render asset of that id).
    Asset(AssetId<SplatCloud>),
    /// The [`DynamicSplats`] of this main-world entity.
    Dynamic(Entity),
    /// The [`GpuResidentSplats`] of this main-world entity.
    Resident(Entity),
}

/// One visible cloud this frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExtractedInstance {
    /// Its Gaussians.
    pub source: CloudSource,
    /// The entity's `GlobalTransform`: cloud-local → world.
    pub world_from_local: Affine3A,
    /// The main-world entity whose [`SplatShading`] shades it, if any.
    pub shading: Option<Entity>,
}

/// Everything the render world needs from the main world this frame.
#[derive(Resource, Debug, Default)]
pub struct ExtractedSplats {
    /// Visible clouds, in a stable order (by main-world entity) so the concatenated splat
    /// buffer, and with it the draw order of equal depths, does not change between frames.
    pub instances: Vec<ExtractedInstance>,
    /// Dynamic clouds whose component changed, packed for upload.
    pub dynamic_uploads: Vec<(Entity, PackedCloud)>,
    /// Every entity that has [`DynamicSplats`] (visible or not); GPU copies of others are freed.
    pub dynamic_live: HashSet<Entity>,
    /// Surface shadings whose component changed, packed for upload.
    pub shading_uploads: Vec<(Entity, PackedShading)>,
    /// [`GpuResidentShading`]s whose component changed: their buffers and uniform blocks.
    pub shading_resident: Vec<(Entity, bevy::render::render_resource::Buffer, ShadingParams)>,
    /// Every entity that has [`SplatShading`] or [`GpuResidentShading`]; GPU copies of
    /// others are freed.
    pub shading_live: HashSet<Entity>,
    /// The GPU-resident clouds of this frame, by main-world entity.
    pub resident: HashMap<Entity, GpuCloud>,
    /// The renderer settings.
    pub settings: SplatRenderSettings,
    /// Far plane of each perspective camera, by render-world entity.
    pub camera_far: HashMap<Entity, f32>,
}

impl ExtractedSplats {
    /// Points the resident cloud of main-world `entity`, when it is drawn this frame, at
    /// `gaussians` and `sh` with `count` Gaussians: for a cloud written in the render world
    /// after the extraction (the weather stepped there). A count of 0 takes it out of the frame.
    pub(crate) fn update_resident(
        &mut self,
        entity: Entity,
        gaussians: &bevy::render::render_resource::Buffer,
        sh: &bevy::render::render_resource::Buffer,
        count: u32,
    ) {
        if count == 0 {
            if self.resident.remove(&entity).is_some() {
                self.instances.retain(|i| i.source != CloudSource::Resident(entity));
            }
            return;
        }
        if let Some(cloud) = self.resident.get_mut(&entity) {
            cloud.gaussians = gaussians.clone();
            cloud.sh = sh.clone();
            cloud.count = count;
        }
    }
}

/// Copies this frame's splat state into the render world.
#[expect(clippy::type_complexity, clippy::too_many_arguments, reason = "a Bevy system's queries")]
pub fn extract_splats(
    mut out: ResMut<ExtractedSplats>,
    device: Res<RenderDevice>,
    settings: Extract<Option<Res<SplatRenderSettings>>>,
    instances: Extract<Query<(Entity, &SplatCloudInstance, &GlobalTransform, &InheritedVisibility)>>,
    dynamics: Extract<Query<(Entity, Ref<DynamicSplats>, &GlobalTransform, &InheritedVisibility)>>,
    shadings: Extract<Query<(Entity, Ref<SplatShading>)>>,
    resident_shadings: Extract<Query<(Entity, Ref<GpuResidentShading>)>>,
    residents: Extract<Query<(Entity, &GpuResidentSplats, &GlobalTransform, &InheritedVisibility)>>,
    cameras: Extract<Query<(RenderEntity, &Projection)>>,
) {
    let out = &mut *out;
    out.settings = settings.as_deref().copied().unwrap_or_default();
    out.instances.clear();
    out.dynamic_uploads.clear();
    out.dynamic_live.clear();
    out.resident.clear();
    out.camera_far.clear();
    out.shading_uploads.clear();
    out.shading_live.clear();
    for (entity, shading) in &shadings {
        if shading.is_changed()
            && let Some(packed) = pack_component(entity, &shading)
        {
            out.shading_uploads.push((entity, packed));
        }
        out.shading_live.insert(entity);
    }
    out.shading_resident.clear();
    for (entity, shading) in &resident_shadings {
        if shading.is_changed()
            && let Some((buffer, params)) = resident_component(entity, &shading)
        {
            out.shading_resident.push((entity, buffer, params));
        }
        out.shading_live.insert(entity);
    }
    let shaded = |e: Entity| out.shading_live.contains(&e).then_some(e);

    let mut visible: Vec<(Entity, ExtractedInstance)> = Vec::new();
    for (entity, instance, transform, visibility) in &instances {
        if visibility.get() {
            let source = CloudSource::Asset(instance.0.id());
            let shading = shaded(entity);
            visible.push((entity, ExtractedInstance { source, world_from_local: transform.affine(), shading }));
        }
    }
    for (entity, splats, transform, visibility) in &dynamics {
        out.dynamic_live.insert(entity);
        if splats.is_changed() {
            out.dynamic_uploads.push((entity, pack_for_device(&splats.cloud, &device)));
        }
        if visibility.get() {
            let source = CloudSource::Dynamic(entity);
            let shading = shaded(entity);
            visible.push((entity, ExtractedInstance { source, world_from_local: transform.affine(), shading }));
        }
    }
    for (entity, splats, transform, visibility) in &residents {
        if visibility.get() && splats.count > 0 {
            let gpu = GpuCloud {
                gaussians: splats.gaussians.clone(),
                sh: splats.sh.clone(),
                count: splats.count,
                sh_degree: splats.sh_degree,
                positions: std::sync::Arc::from(Vec::new()),
            };
            out.resident.insert(entity, gpu);
            let source = CloudSource::Resident(entity);
            let shading = shaded(entity);
            visible.push((entity, ExtractedInstance { source, world_from_local: transform.affine(), shading }));
        }
    }
    visible.sort_by_key(|(entity, _)| *entity);
    out.instances.extend(visible.into_iter().map(|(_, instance)| instance));

    for (render_entity, projection) in &cameras {
        if let Projection::Perspective(p) = projection {
            out.camera_far.insert(render_entity, p.far);
        }
    }
}
