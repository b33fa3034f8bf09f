//! CPU reference rasteriser for 3D Gaussian splats (Kerbl et al. 2023, "3D Gaussian Splatting
//! for Real-Time Radiance Field Rendering"; constants as in INRIA's `diff-gaussian-rasterization`
//! and nerfstudio's gsplat), plus PNG / GIF output.
//!
//! The pipeline, one submodule per stage:
//!
//! | stage | where | what |
//! |---|---|---|
//! | project | [`project`] | EWA: 3D Gaussian → 2D mean, depth, conic, SH colour, opacity, radius; culling |
//! | sort + bin | [`raster`] | sort by (depth, index); bin to 16×16 tiles with a count / prefix-sum pass |
//! | composite | [`raster`] | per pixel, front to back: α = min(0.99, o·e^power), stop at T < 10⁻⁴ |
//! | write | [`image`] | atomic PNG and NeuQuant-quantised GIF |
//!
//! [`diff`] is the differentiable twin for the bake: the same forward over a fixed scene and
//! a changing set of weather Gaussians, and its exact backward for the weather.
//!
//! **Pixel convention.** Camera space is COLMAP's (x right, y down, z forward); a camera-space
//! point projects to the image point u = fx·x/z + cx, v = fy·y/z + cy, and pixel (i, j) (column i,
//! row j, top-left origin) samples the image point (i + ½, j + ½). INRIA evaluates at integer
//! pixel coordinates with means from `ndc2Pix` = ((ndc + 1)·W − 1)/2, which is our u − ½, so the
//! two agree exactly.
//!
//! **Outputs** ([`RenderOutput`]), with per-splat weights w_i = α_i T_i: colour C + T_final·bg;
//! alpha 1 − T_final; expected depth Σ w_i z_i / Σ w_i (0 where Σ w_i = 0; 2DGS's "expected depth"
//! Σ w z / α); median depth = camera z of the first splat after which T ≤ ½ (0 if T never gets
//! there). Depths are camera-space z, not ray lengths.
//!
//! The renderer is deterministic (the depth sort breaks ties by index) and parallel over tiles.
//! The GPU compute path mirrors [`project_gaussian`] and the compositing loop line by line;
//! this module is the truth its tests compare against.

pub mod diff;
pub mod image;
pub mod project;
pub mod raster;
pub mod size;

use glam::Vec3;
use rayon::prelude::*;

use crate::scene::Camera;
use crate::splat::GaussianCloud;

pub use image::{GifWriter, ImageError, write_png};
pub use project::{ProjectedGaussian, ProjectionView, project_gaussian};
pub use raster::{Footprint, MAX_ALPHA, TILE_SIZE, TRANSMITTANCE_THRESHOLD, TileBins, TileGrid};
pub use size::{ImageSizeError, MAX_SIZE_SIDE, parse_image_size};

/// Highest SH degree the renderer evaluates (INRIA 3DGS trains up to degree 3).
pub const MAX_SH_DEGREE: u8 = 3;

/// How to render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Colour behind everything, composited as `+ T_final · background`.
    pub background: Vec3,
    /// Highest SH degree to evaluate (capped by the cloud's own degree and by 3).
    pub max_sh_degree: u8,
}

impl Default for RenderOptions {
    /// Black background, full SH.
    fn default() -> Self {
        Self { background: Vec3::ZERO, max_sh_degree: MAX_SH_DEGREE }
    }
}

/// A rendered image and its depth maps, row-major, top row first, `width × height` entries each.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RenderOutput {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Linear colour as the splats store it (display-referred), composited over the background.
    pub color: Vec<Vec3>,
    /// Accumulated opacity 1 − T_final.
    pub alpha: Vec<f32>,
    /// Σ w z / Σ w, camera-space z; 0 where nothing was drawn.
    pub expected_depth: Vec<f32>,
    /// Camera z of the first splat after which T ≤ ½; 0 if T never drops to ½.
    pub median_depth: Vec<f32>,
}

impl RenderOutput {
    /// Index of pixel (x, y) in the row-major buffers.
    pub fn pixel_index(&self, x: u32, y: u32) -> usize {
        y as usize * self.width as usize + x as usize
    }

    /// 8-bit RGBA: 3DGS colours are display-referred already, so each channel is written as is,
    /// clamped to [0, 1], × 255, rounded; alpha is 255 (the colour is already composited).
    pub fn to_rgba8(&self) -> Vec<u8> {
        rgba8_from_colors(&self.color)
    }
}

/// 8-bit RGBA of display-referred colours: each channel clamped to [0, 1], × 255, rounded;
/// alpha 255.
pub fn rgba8_from_colors(colors: &[Vec3]) -> Vec<u8> {
    let to_u8 = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    colors.iter().flat_map(|c| [to_u8(c.x), to_u8(c.y), to_u8(c.z), 255]).collect()
}

/// Renders `cloud` through `camera`. Never fails: culled or invalid Gaussians are skipped, a
/// camera with zero width or height gives an empty output, and an inconsistent cloud (arrays of
/// different lengths) renders the Gaussians every array has.
pub fn render(cloud: &GaussianCloud, camera: &Camera, options: &RenderOptions) -> RenderOutput {
    let (width, height) = (camera.width, camera.height);
    if width == 0 || height == 0 {
        return RenderOutput { width, height, ..RenderOutput::default() };
    }
    let view = ProjectionView::new(camera, options.max_sh_degree);
    let count = complete_gaussians(cloud);

    // Project, then sort front to back; (depth, index) is a total order, so this is deterministic.
    let mut splats: Vec<ProjectedGaussian> =
        (0..count).into_par_iter().filter_map(|i| project_gaussian(cloud, i, &view)).collect();
    splats.par_sort_unstable_by(|a, b| a.depth.total_cmp(&b.depth).then(a.index.cmp(&b.index)));

    let grid = TileGrid::new(width, height);
    let bins = TileBins::new(&splats, &grid);
    let n = width as usize * height as usize;
    let mut out = RenderOutput {
        width,
        height,
        color: vec![Vec3::ZERO; n],
        alpha: vec![0.0; n],
        expected_depth: vec![0.0; n],
        median_depth: vec![0.0; n],
    };
    // One task per band of TILE_SIZE image rows: its tiles are composited in turn and copied
    // into the band, so no image-sized buffer of tiles is held beside the output.
    let band = width as usize * TILE_SIZE as usize;
    let bands = (
        out.color.par_chunks_mut(band),
        out.alpha.par_chunks_mut(band),
        out.expected_depth.par_chunks_mut(band),
        out.median_depth.par_chunks_mut(band),
    );
    bands.into_par_iter().enumerate().for_each(|(ty, (color, alpha, expected, median))| {
        let h = TILE_SIZE.min(height - ty as u32 * TILE_SIZE) as usize;
        for tx in 0..grid.tiles_x {
            let tile = raster::composite_tile(&grid, tx, ty as u32, &bins, &splats, options.background);
            let x0 = (tx * TILE_SIZE) as usize;
            let w = TILE_SIZE.min(width - tx * TILE_SIZE) as usize;
            for row in 0..h {
                let (dst, src) = (row * width as usize + x0, row * w);
                color[dst..dst + w].copy_from_slice(&tile.color[src..src + w]);
                alpha[dst..dst + w].copy_from_slice(&tile.alpha[src..src + w]);
                expected[dst..dst + w].copy_from_slice(&tile.expected_depth[src..src + w]);
                median[dst..dst + w].copy_from_slice(&tile.median_depth[src..src + w]);
            }
        }
    });
    out
}

/// Heap bytes per pixel of a [`render`]: the output's colour, alpha and two depths (24), with
/// a byte to spare (the tiles are composited band by band into it, one 16 × 16 tile per
/// thread at a time).
pub const BYTES_PER_PIXEL: u64 = 25;
/// Heap bytes per Gaussian of a [`render`]: its projection (48), footprint and tile rectangle
/// (60) and its tile-list entries (4 each), with room for ~12 tiles per splat — measured on the
/// demo scene at 4096² by `tests/resource_bounds.rs`; a view whose splats cover far more of the
/// image each (a close-up) needs more.
pub const BYTES_PER_GAUSSIAN: u64 = 160;

/// Estimated heap of a [`render`] of `gaussians` Gaussians at `width × height`.
pub fn estimate_bytes(gaussians: usize, width: u32, height: u32) -> u64 {
    let pixels = u64::from(width) * u64::from(height);
    pixels.saturating_mul(BYTES_PER_PIXEL).saturating_add((gaussians as u64).saturating_mul(BYTES_PER_GAUSSIAN))
}

/// Refuses, before anything is allocated, a render whose [`estimate_bytes`] exceeds `limit`.
pub fn plan_render(
    gaussians: usize,
    width: u32,
    height: u32,
    limit: crate::limits::MemoryLimit,
) -> Result<(), crate::limits::OverBudget> {
    let what = || format!("a {width} × {height} render of {} Gaussians", crate::limits::grouped(gaussians as u64));
    crate::limits::check(what, estimate_bytes(gaussians, width, height), limit)
}

/// How many leading Gaussians have an entry in every array of `cloud`.
pub(crate) fn complete_gaussians(cloud: &GaussianCloud) -> usize {
    let rest = cloud.rest_coeffs();
    let by_rest = cloud.sh_rest.len().checked_div(rest).unwrap_or(usize::MAX);
    [cloud.positions.len(), cloud.log_scales.len(), cloud.rotations.len(), cloud.opacity_logits.len()]
        .into_iter()
        .chain([cloud.sh_dc.len(), by_rest])
        .min()
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgba8_clamps_scales_and_rounds_each_channel() {
        let out = RenderOutput {
            width: 2,
            height: 1,
            color: vec![Vec3::new(0.5, -0.2, 1.7), Vec3::new(0.1, 0.999, f32::NAN)],
            ..RenderOutput::default()
        };
        // 0.5·255 = 127.5 → 128; 0.1·255 = 25.5 → 26; 0.999·255 = 254.7 → 255; NaN → 0.
        assert_eq!(out.to_rgba8(), vec![128, 0, 255, 255, 26, 255, 0, 255]);
    }

    #[test]
    fn an_inconsistent_cloud_renders_only_its_complete_gaussians() {
        let mut cloud = GaussianCloud::with_degree(1);
        cloud.push(Vec3::new(0.0, 0.0, 2.0), Vec3::splat(-1.0), glam::Quat::IDENTITY, 3.0, Vec3::ONE, &[Vec3::ZERO; 3]);
        cloud.positions.push(Vec3::new(0.0, 0.0, 1.0)); // no other arrays follow
        assert_eq!(complete_gaussians(&cloud), 1);
        let camera = Camera::new(9, 9, 10.0, 10.0, glam::Affine3A::IDENTITY);
        let out = render(&cloud, &camera, &RenderOptions::default());
        assert!(out.alpha[out.pixel_index(4, 4)] > 0.9);
    }
}
