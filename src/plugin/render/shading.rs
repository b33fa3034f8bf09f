//! Surface shading on the GPU: a cloud entity with [`SplatShading`] (the weathered scene of a
//! wetting or snowing effect) has its wetness and cover grids uploaded when the component
//! changes, and the projection kernel darkens and whitens each Gaussian's colour as it
//! evaluates it (`shaders/splat_project.wgsl`, step 7; CPU twin
//! [`crate::effects::shading::SurfaceShading`]). Neither the scene's Gaussians nor a copy of
//! them is re-packed: a grid of `r³` floats (r = the preset's grid resolution) replaces an
//! upload of the whole capture.

use bevy::platform::collections::HashMap;
use bevy::prelude::*;
use bevy::render::render_resource::{Buffer, BufferDescriptor, BufferUsages};
use bevy::render::renderer::{RenderDevice, RenderQueue};
use bytemuck::{Pod, Zeroable};

use super::extract::ExtractedSplats;
use super::gpu_cloud::upload;
use crate::effects::shading::SurfaceShading;
use crate::effects::surface::SurfaceGrid;
use crate::plugin::{GpuResidentShading, SplatShading};

/// The shading part of the projection's `Cloud` uniform (`wet_min` … `_pad2` in the WGSL);
/// all zero for a cloud without shading.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct ShadingParams {
    wet_min: [f32; 4],
    wet_cell: [f32; 4],
    cover_min: [f32; 4],
    cover_cell: [f32; 4],
    cover_color: [f32; 4],
    up: [f32; 4],
    wet_res: u32,
    cover_res: u32,
    cover_offset: u32,
    _pad: u32,
}

/// A [`SplatShading`] converted for the GPU, still on the CPU.
#[derive(Debug, Clone, PartialEq)]
pub struct PackedShading {
    /// The uniform's shading block.
    pub params: ShadingParams,
    /// The wetness grid's values, then the cover grid's.
    pub values: Vec<f32>,
}

/// Packs `shading`; an error names what does not fit (more than 2³² values).
pub fn pack_shading(shading: &SurfaceShading) -> Result<PackedShading, String> {
    let (params, cells) = shading_params(shading)?;
    let mut values = Vec::with_capacity(cells.max(1));
    for g in [&shading.wetness, &shading.cover].into_iter().flatten() {
        if g.values.len() != (g.resolution as usize).pow(3) {
            return Err(format!("a {}³ surface grid with {} values", g.resolution, g.values.len()));
        }
        values.extend_from_slice(&g.values);
    }
    if values.is_empty() {
        values.push(0.0);
    }
    Ok(PackedShading { params, values })
}

/// The uniform block of `shading` and the values its grids take (the wetness grid's `r³`,
/// then the cover grid's), from the grids' boxes and resolutions alone; an error names what
/// does not fit (more than 2³² values).
pub fn shading_params(shading: &SurfaceShading) -> Result<(ShadingParams, usize), String> {
    let mut cells = 0usize;
    let mut grid = |g: &Option<SurfaceGrid>| -> Result<([f32; 3], [f32; 3], u32, u32), String> {
        let Some(g) = g else { return Ok(([0.0; 3], [0.0; 3], 0, 0)) };
        let too_many = || "surface grids over 2³² values".to_owned();
        let offset = u32::try_from(cells).map_err(|_| too_many())?;
        let n = (g.resolution as usize).checked_pow(3).ok_or_else(too_many)?;
        cells = cells.checked_add(n).filter(|&c| u32::try_from(c).is_ok()).ok_or_else(too_many)?;
        Ok((g.bounds.min.to_array(), g.cell_size().to_array(), g.resolution, offset))
    };
    let (wet_min, wet_cell, wet_res, _) = grid(&shading.wetness)?;
    let (cover_min, cover_cell, cover_res, cover_offset) = grid(&shading.cover)?;
    let with = |v: [f32; 3], w: f32| [v[0], v[1], v[2], w];
    let params = ShadingParams {
        wet_min: with(wet_min, shading.darkening),
        wet_cell: with(wet_cell, 0.0),
        cover_min: with(cover_min, shading.cover_strength),
        cover_cell: with(cover_cell, shading.cover_facing),
        cover_color: shading.cover_color.extend(0.0).to_array(),
        up: shading.up.extend(0.0).to_array(),
        wet_res,
        cover_res,
        cover_offset,
        _pad: 0,
    };
    Ok((params, cells))
}

/// The GPU copies of the shaded clouds' grids, by main-world entity.
#[derive(Resource, Default)]
pub struct ShadingBuffers(pub HashMap<Entity, (Buffer, ShadingParams)>);

/// A one-word buffer bound where a cloud has no shading (the binding may not be empty).
#[derive(Resource)]
pub struct NoShading(pub Buffer);

impl FromWorld for NoShading {
    fn from_world(world: &mut World) -> Self {
        let device = world.resource::<RenderDevice>();
        Self(device.create_buffer(&BufferDescriptor {
            label: Some("splat_no_shading"),
            size: 16,
            usage: BufferUsages::STORAGE,
            mapped_at_creation: false,
        }))
    }
}

/// Uploads the grids of changed [`SplatShading`], takes the buffers of changed
/// [`GpuResidentShading`] as they are, and frees those of removed ones.
pub fn upload_shading(
    mut extracted: ResMut<ExtractedSplats>,
    mut buffers: ResMut<ShadingBuffers>,
    device: Res<RenderDevice>,
    queue: Res<RenderQueue>,
) {
    let live = &extracted.shading_live;
    buffers.0.retain(|entity, _| live.contains(entity));
    for (entity, packed) in std::mem::take(&mut extracted.shading_uploads) {
        let existing = buffers.0.get(&entity).map(|(b, _)| b);
        let buffer = upload(&device, &queue, existing, bytemuck::cast_slice(&packed.values), "splat_shading");
        buffers.0.insert(entity, (buffer, packed.params));
    }
    for (entity, buffer, params) in std::mem::take(&mut extracted.shading_resident) {
        buffers.0.insert(entity, (buffer, params));
    }
}

/// The packed shading of `shading`, or `None` with a warning naming `entity`.
pub fn pack_component(entity: Entity, shading: &SplatShading) -> Option<PackedShading> {
    pack_shading(&shading.0).map_err(|why| warn!("surface shading of {entity} not uploaded: {why}")).ok()
}

/// The buffer and uniform block of a [`GpuResidentShading`], or `None` with a warning naming
/// `entity` when its buffer is smaller than its grids.
pub fn resident_component(entity: Entity, shading: &GpuResidentShading) -> Option<(Buffer, ShadingParams)> {
    let checked = shading_params(&shading.shading).and_then(|(params, cells)| {
        let size = shading.values.size();
        if size < cells as u64 * 4 {
            return Err(format!("a {size}-byte buffer for {cells} values"));
        }
        Ok((shading.values.clone(), params))
    });
    checked.map_err(|why| warn!("resident surface shading of {entity} not drawn: {why}")).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The uniform block from the grids' shapes alone is the packed one, and the values follow
    /// it: the wetness grid's first, the cover's from its offset; a grid whose values do not
    /// fill its resolution is refused by name.
    #[test]
    fn the_params_of_a_shading_need_no_values_and_match_its_packing() {
        use crate::splat::Aabb;
        let shading = SurfaceShading::sample(Aabb { min: glam::Vec3::ZERO, max: glam::Vec3::ONE });
        let (wet, cover) = (shading.wetness.as_ref().expect("wetness"), shading.cover.as_ref().expect("cover"));
        let packed = pack_shading(&shading).expect("pack");
        let (params, cells) = shading_params(&shading).expect("params");
        assert_eq!(params, packed.params);
        assert_eq!(cells, wet.values.len() + cover.values.len());
        assert_eq!(packed.values.len(), cells);
        assert_eq!(params.cover_offset as usize, wet.values.len());
        assert_eq!(&packed.values[wet.values.len()..], &cover.values[..]);
        let mut short = shading.clone();
        short.cover.as_mut().expect("cover").values.pop();
        assert!(shading_params(&short).is_ok(), "the params do not read the values");
        let e = pack_shading(&short).expect_err("a short grid");
        assert!(e.contains("surface grid with"), "{e}");
    }

    #[test]
    fn shading_params_match_the_shader_layout() {
        // WGSL: 6 × vec4 + 4 × u32 after the cloud block's 2 × mat4 + 4 × u32.
        assert_eq!(size_of::<ShadingParams>(), 112);
    }
}
