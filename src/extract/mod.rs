//! Collision meshes from splats: depth maps → sparse TSDF fusion → marching cubes → clean-up,
//! the mesh-extraction pipeline of 2D Gaussian Splatting (Huang et al. 2024, §5 and its
//! `render.py`/`mesh_utils.py`), which *Let it Snow!* uses for its collision mesh.
//!
//! | stage | where | what |
//! |---|---|---|
//! | views | [`crate::scene::camera::covering_cameras`] | the training cameras, or generated rings + a sphere of views |
//! | depth | [`depth::render_depth`] | expected / median depth of the splats; low-alpha pixels masked |
//! | conditioning | [`condition_depth`] | grazing-angle mask, silhouette erosion (3DGS depth artefacts) |
//! | fusion | [`tsdf`] | a hash map of 8³ blocks near the surface; Curless–Levoy running mean |
//! | surface | [`marching_cubes`], [`tables`] | indexed, crack-free marching cubes over observed cells |
//! | clean-up | [`postprocess`] | weld, drop degenerate triangles and small components, normals |
//! | files | [`crate::mesh::export`] | `.glb` and `.ply`; [`cache`] reuses a mesh per scene content |
//!
//! **Units.** 2DGS's `voxel_size 0.004`, `sdf_trunc 0.02` (`= 5·voxel`) and `mesh_res 1024`
//! are in a normalised scene. Here, with [`Units::Normalised`] (the default), `voxel`, `trunc`
//! and `depth_trunc` are fractions of the **scene scale** [`scene_scale`]: the longest side of
//! the box holding the splat centres between the 0.5 % and 99.5 % quantiles on each axis
//! (robust to a few floaters). That is the length the simulation box normalises to 1
//! ([`crate::scene::frame::SimFrame`] divides by the longest side), so `voxel = 1/N` is an
//! effective N³ grid over the scene: 0.004 ≈ 250³, and 2DGS's `mesh_res 1024` is
//! `voxel = 1/1024`. [`Units::Scene`] takes all three as scene units instead.
//!
//! **Defaults per scene kind** ([`SceneKind`]): a bounded, object-centric capture fuses the
//! median depth (2DGS `depth_ratio = 1`), an unbounded one the expected depth (`0`). Either
//! way `trunc = 5·voxel`, pixels with alpha < ½ are skipped, `depth_trunc` is 2DGS's
//! `2·radius` ([`depth::auto_depth_trunc`]), and components are filtered as 2DGS does with
//! `num_cluster = 50`.
//!
//! **Beyond 2DGS**, for depth rendered from 3DGS (centre depths, a 0.3 px² low-pass filter):
//! pixels seeing their surface at cos θ < 0.1 and pixels within 2 px of a silhouette are
//! skipped ([`condition_depth`]; both measured on the splat box and sphere of
//! `tests/mesh_extraction.rs`, where they took the Chamfer p95 of the splat box from 1.8 to 1.0
//! voxels and of the splat sphere from 1.0 to 0.55). Each view updates the blocks its own
//! points touch ([`IntegrationScope::Touched`], as Open3D's `VoxelBlockGrid`);
//! [`IntegrationScope::Frustum`] updates every allocated block in the frustum (Nießner et
//! al.'s voxel hashing), which carves more free space but costs 2–3× the fusion time on
//! fox.ply for the same accuracy on the test shapes.
//!
//! **Generated views** are a full sphere ([`covering_cameras`]): a closed object is only
//! closed if its underside is seen too.

pub mod cache;
pub mod depth;
pub mod marching_cubes;
pub mod postprocess;
pub mod tables;
pub mod tsdf;

use std::time::{Duration, Instant};

use glam::Vec3;

pub use depth::{DepthMap, DepthMode, render_depth};
pub use postprocess::{CleanOptions, clean_mesh};
pub use tsdf::{IntegrationScope, TsdfError, TsdfVolume};

use crate::mesh::TriangleMesh;
use crate::scene::Camera;
use crate::scene::camera::covering_cameras;
use crate::splat::{Aabb, GaussianCloud};

/// Quantile cut off at each end of each axis for [`scene_bounds`].
pub const BOUNDS_QUANTILE: f32 = 0.005;
/// 2DGS's default voxel (normalised units).
pub const DEFAULT_VOXEL: f32 = 0.004;
/// 2DGS's `sdf_trunc = 5 · voxel`.
pub const TRUNC_VOXELS: f32 = 5.0;
/// Alpha below which a pixel shows no surface: the median depth needs T ≤ ½ anyway, and
/// an expected depth over less than half the pixel's weight is mostly background.
pub const DEFAULT_MIN_ALPHA: f32 = 0.5;
/// Grazing-angle cut of [`depth::mask_grazing`]: cos 84° ≈ 0.1, past which 3DGS depth is
/// biased by several pixel footprints. Only the most grazing pixels go: masking also takes
/// free-space observations away from convex edges, which then bulge (the box test).
pub const DEFAULT_MIN_VIEW_COSINE: f32 = 0.1;
/// Silhouette erosion of [`depth::erode_silhouettes`], pixels: the alpha fringe of a splat
/// outline is one to two pixels wide (the rasteriser's 0.3 px² low-pass filter widens every
/// splat); 2 px took the splat box's edge error from 2.6 to 1.4 voxels (p95).
pub const DEFAULT_SILHOUETTE_EROSION: u32 = 2;
/// 2DGS's `num_cluster` (newer default) and its floor of 50 triangles per kept cluster.
pub const DEFAULT_MAX_COMPONENTS: usize = 50;
/// Smallest component kept, triangles (2DGS's floor).
pub const DEFAULT_MIN_COMPONENT_TRIANGLES: usize = 50;
/// Long side of generated views, pixels.
pub const DEFAULT_IMAGE_SIZE: u32 = 512;
/// Generated views per ring (4 rings) and on the sphere: 80 views.
pub const DEFAULT_RING_VIEWS: u32 = 12;
/// See [`DEFAULT_RING_VIEWS`].
pub const DEFAULT_SPHERE_VIEWS: u32 = 32;
/// Default memory ceiling of the grid: a third of the 24 GiB the project's machines have.
pub const DEFAULT_MAX_GRID_BYTES: usize = 8 << 30;

/// How `voxel`, `trunc` and `depth_trunc` are measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Units {
    /// Fractions of [`scene_scale`].
    #[default]
    Normalised,
    /// Scene units.
    Scene,
}

/// Whether the capture looks at an object from outside or stands inside a scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneKind {
    /// Object-centric (DTU-like): median depth.
    Bounded,
    /// Cameras inside the scene (Mip-NeRF 360-like): expected depth.
    Unbounded,
}

impl SceneKind {
    /// Bounded when every camera centre lies outside the splats' robust bounds
    /// ([`scene_bounds`]); generated views always are.
    pub fn detect(bounds: Aabb, cameras: &[Camera]) -> Self {
        let inside = |p: Vec3| p.cmpge(bounds.min).all() && p.cmple(bounds.max).all();
        if cameras.iter().any(|c| inside(c.center())) { Self::Unbounded } else { Self::Bounded }
    }
}

/// Options of [`extract_mesh`]; see the module notes for units and defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExtractOptions {
    /// Voxel edge (in `units`).
    pub voxel: f32,
    /// Truncation distance (in `units`), at least one voxel.
    pub trunc: f32,
    /// How `voxel`, `trunc` and `depth_trunc` are measured.
    pub units: Units,
    /// Which depth the splats give.
    pub depth_mode: DepthMode,
    /// Pixels with accumulated alpha below this are skipped.
    pub min_alpha: f32,
    /// Pixels whose surface is seen at a cosine below this are skipped
    /// ([`depth::mask_grazing`]); 0 keeps them all.
    pub min_view_cosine: f32,
    /// Pixels this close (pixels) to a silhouette or a depth jump are skipped ([`depth::erode_silhouettes`]); 0 keeps them.
    pub silhouette_erosion: u32,
    /// Depths beyond this are skipped (in `units`); `None`: 2DGS's `2·radius`.
    pub depth_trunc: Option<f32>,
    /// Smallest component kept, triangles.
    pub min_component_triangles: usize,
    /// Keep about this many largest components; `None`: all above the size.
    pub max_components: Option<usize>,
    /// Long image side, pixels: `None` renders training cameras at their own size and
    /// generated views at [`DEFAULT_IMAGE_SIZE`]; `Some(n)` scales every view to it.
    pub image_size: Option<u32>,
    /// Generated views per ring.
    pub ring_views: u32,
    /// Generated views on the Fibonacci sphere.
    pub sphere_views: u32,
    /// Scene up, for the generated rings.
    pub up: Vec3,
    /// Only surface points inside this box (scene units) are fused; `None`: all.
    pub region: Option<Aabb>,
    /// The grid may not grow beyond this many bytes of voxel data.
    pub max_grid_bytes: usize,
    /// Which blocks each view updates.
    pub scope: IntegrationScope,
}

impl Default for ExtractOptions {
    /// Bounded-scene defaults.
    fn default() -> Self {
        Self::for_scene(SceneKind::Bounded)
    }
}

impl ExtractOptions {
    /// 2DGS's defaults for a scene kind.
    pub fn for_scene(kind: SceneKind) -> Self {
        Self {
            voxel: DEFAULT_VOXEL,
            trunc: TRUNC_VOXELS * DEFAULT_VOXEL,
            units: Units::Normalised,
            depth_mode: match kind {
                SceneKind::Bounded => DepthMode::Median,
                SceneKind::Unbounded => DepthMode::Expected,
            },
            min_alpha: DEFAULT_MIN_ALPHA,
            min_view_cosine: DEFAULT_MIN_VIEW_COSINE,
            silhouette_erosion: DEFAULT_SILHOUETTE_EROSION,
            depth_trunc: None,
            min_component_triangles: DEFAULT_MIN_COMPONENT_TRIANGLES,
            max_components: Some(DEFAULT_MAX_COMPONENTS),
            image_size: None,
            ring_views: DEFAULT_RING_VIEWS,
            sphere_views: DEFAULT_SPHERE_VIEWS,
            up: Vec3::Y,
            region: None,
            max_grid_bytes: DEFAULT_MAX_GRID_BYTES,
            scope: IntegrationScope::Touched,
        }
    }

    /// These options at an effective `resolution`³ grid: `voxel = 1/resolution` normalised,
    /// `trunc = 5·voxel` (2DGS's `mesh_res`).
    pub fn with_resolution(self, resolution: u32) -> Self {
        let voxel = 1.0 / resolution.max(1) as f32;
        Self { voxel, trunc: TRUNC_VOXELS * voxel, units: Units::Normalised, ..self }
    }

    fn validate(&self) -> Result<(), ExtractError> {
        let bad = |field: &'static str, value: String, expected: &'static str| {
            Err(ExtractError::InvalidOption { field, value, expected })
        };
        if !(self.voxel > 0.0 && self.voxel.is_finite()) {
            return bad("voxel", self.voxel.to_string(), "a positive finite length");
        }
        if !(self.trunc >= self.voxel && self.trunc.is_finite()) {
            return bad("trunc", self.trunc.to_string(), "a finite length of at least one voxel");
        }
        if !(0.0..=1.0).contains(&self.min_alpha) {
            return bad("min_alpha", self.min_alpha.to_string(), "in [0, 1]");
        }
        if !(0.0..1.0).contains(&self.min_view_cosine) {
            return bad("min_view_cosine", self.min_view_cosine.to_string(), "in [0, 1)");
        }
        if let DepthMode::Ratio(r) = self.depth_mode
            && !(0.0..=1.0).contains(&r)
        {
            return bad("depth_mode", r.to_string(), "a ratio in [0, 1]");
        }
        if let Some(d) = self.depth_trunc
            && (d.is_nan() || d <= 0.0)
        {
            return bad("depth_trunc", d.to_string(), "a positive length");
        }
        if let Some(n) = self.image_size
            && !(8..=16384).contains(&n)
        {
            return bad("image_size", n.to_string(), "8 to 16384 pixels");
        }
        if !self.up.is_finite() || self.up == Vec3::ZERO {
            return bad("up", self.up.to_string(), "a finite non-zero vector");
        }
        Ok(())
    }
}

/// Errors of mesh extraction.
#[derive(Debug, thiserror::Error)]
pub enum ExtractError {
    /// An option is out of range.
    #[error("mesh extraction option `{field}` = {value}: expected {expected}")]
    InvalidOption {
        /// The option.
        field: &'static str,
        /// Its value.
        value: String,
        /// What is allowed.
        expected: &'static str,
    },
    /// The cloud has no finite Gaussians to place views around or to measure.
    #[error("the scene has no Gaussians with finite positions")]
    EmptyScene,
    /// No view had a pixel with a usable depth.
    #[error(
        "none of the {views} views sees any surface (every pixel has alpha below {min_alpha} or a depth beyond {depth_trunc}); check the cameras look at the splats"
    )]
    NothingSeen {
        /// Views tried.
        views: usize,
        /// The alpha threshold.
        min_alpha: f32,
        /// The depth truncation (scene units).
        depth_trunc: f32,
    },
    /// Fusion failed.
    #[error(transparent)]
    Tsdf(#[from] TsdfError),
    /// Fusion succeeded but no surface survived marching cubes and the clean-up.
    #[error(
        "no surface: {blocks} blocks fused, {raw_triangles} triangles extracted, {dropped} in components below the size threshold"
    )]
    NoSurface {
        /// Blocks allocated.
        blocks: usize,
        /// Triangles marching cubes produced.
        raw_triangles: usize,
        /// Triangles dropped in small components.
        dropped: usize,
    },
}

/// A pipeline stage, for progress reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Rendering depth and fusing it, one step per view.
    Fuse,
    /// Marching cubes.
    Surface,
    /// Clean-up.
    Clean,
}

/// Wall time per stage.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Timings {
    /// Rendering depth maps.
    pub render: Duration,
    /// TSDF allocation and integration.
    pub integrate: Duration,
    /// Marching cubes.
    pub marching_cubes: Duration,
    /// Clean-up.
    pub clean: Duration,
}

impl Timings {
    /// Sum of the stages.
    pub fn total(&self) -> Duration {
        self.render + self.integrate + self.marching_cubes + self.clean
    }
}

/// The extracted mesh and how it was made.
#[derive(Debug, Clone)]
pub struct ExtractReport {
    /// The mesh, scene units, wound counter-clockwise seen from outside.
    pub mesh: TriangleMesh,
    /// Unit vertex normals.
    pub normals: Vec<Vec3>,
    /// Vertex count.
    pub vertices: usize,
    /// Triangle count.
    pub triangles: usize,
    /// Connected components kept.
    pub components_kept: usize,
    /// Components dropped as too small.
    pub components_dropped: usize,
    /// Blocks allocated.
    pub blocks: usize,
    /// Voxels observed at least once.
    pub voxels: usize,
    /// Bytes the grid held at the end.
    pub grid_bytes: usize,
    /// Views fused.
    pub views: usize,
    /// Views with at least one valid pixel.
    pub views_seeing: usize,
    /// Voxel edge, scene units.
    pub voxel: f32,
    /// Truncation, scene units.
    pub trunc: f32,
    /// Depth truncation, scene units.
    pub depth_trunc: f32,
    /// Scene units per unit of the options: [`scene_scale`] for [`Units::Normalised`], 1 for
    /// [`Units::Scene`].
    pub scene_scale: f32,
    /// The depth used.
    pub depth_mode: DepthMode,
    /// Wall time per stage.
    pub timings: Timings,
}

/// The box of the splat centres between the [`BOUNDS_QUANTILE`] and `1 −` that quantile on
/// each axis; `None` for a cloud without finite positions.
pub fn scene_bounds(cloud: &GaussianCloud) -> Option<Aabb> {
    let finite: Vec<Vec3> = cloud.positions.iter().copied().filter(|p| p.is_finite()).collect();
    if finite.is_empty() {
        return None;
    }
    let n = finite.len();
    let lo_k = ((n as f32 * BOUNDS_QUANTILE) as usize).min(n - 1);
    let hi_k = (n - 1).saturating_sub(lo_k).max(lo_k);
    let mut axis = vec![0.0f32; n];
    let mut min = Vec3::ZERO;
    let mut max = Vec3::ZERO;
    for a in 0..3 {
        axis.iter_mut().zip(&finite).for_each(|(v, p)| *v = p[a]);
        let (_, lo, _) = axis.select_nth_unstable_by(lo_k, f32::total_cmp);
        min[a] = *lo;
        let (_, hi, _) = axis.select_nth_unstable_by(hi_k, f32::total_cmp);
        max[a] = *hi;
    }
    Some(Aabb { min, max })
}

/// The longest side of [`scene_bounds`]: the length the normalised units are fractions of.
pub fn scene_scale(bounds: Aabb) -> f32 {
    bounds.size().max_element().max(f32::MIN_POSITIVE)
}

/// Extracts a collision mesh from `cloud`, fusing its depth through `cameras`, or through
/// [`covering_cameras`] around its bounds when `cameras` is empty. `progress(stage, done,
/// total)` is called as the work advances.
pub fn extract_mesh(
    cloud: &GaussianCloud,
    cameras: &[Camera],
    opts: &ExtractOptions,
    progress: &mut dyn FnMut(Stage, usize, usize),
) -> Result<ExtractReport, ExtractError> {
    opts.validate()?;
    let bounds = scene_bounds(cloud).ok_or(ExtractError::EmptyScene)?;
    let views = views_for(bounds, cameras, opts);
    let mut render_time = Duration::ZERO;
    let mut depth_of = |i: usize| {
        let t = Instant::now();
        let map = render_depth(cloud, &views[i], opts.depth_mode, opts.min_alpha);
        render_time += t.elapsed();
        map
    };
    let mut report = fuse_views(&views, bounds, opts, &mut depth_of, progress)?;
    report.timings.render = render_time;
    Ok(report)
}

/// The views [`extract_mesh`] renders: `cameras` (resized when `image_size` is set) or the
/// generated ones.
pub fn views_for(bounds: Aabb, cameras: &[Camera], opts: &ExtractOptions) -> Vec<Camera> {
    if cameras.is_empty() {
        let n = opts.image_size.unwrap_or(DEFAULT_IMAGE_SIZE);
        return covering_cameras(bounds, opts.up, opts.ring_views, opts.sphere_views, n, n);
    }
    match opts.image_size {
        None => cameras.to_vec(),
        Some(n) => cameras
            .iter()
            .map(|c| {
                let s = n as f32 / c.width.max(c.height).max(1) as f32;
                let (w, h) =
                    (((c.width as f32 * s).round() as u32).max(1), ((c.height as f32 * s).round() as u32).max(1));
                c.resized(w, h)
            })
            .collect(),
    }
}

/// Fuses given depth maps (one per camera, each the camera's size) and extracts the mesh:
/// the same pipeline as [`extract_mesh`] after rendering. `bounds` is the scene's
/// [`scene_bounds`], which fixes the normalised units.
pub fn extract_mesh_from_depth_maps(
    views: &[(Camera, DepthMap)],
    bounds: Aabb,
    opts: &ExtractOptions,
    progress: &mut dyn FnMut(Stage, usize, usize),
) -> Result<ExtractReport, ExtractError> {
    opts.validate()?;
    let cameras: Vec<Camera> = views.iter().map(|(c, _)| *c).collect();
    fuse_views(&cameras, bounds, opts, &mut |i| views[i].1.clone(), progress)
}

/// Applies the grazing-angle mask and the silhouette erosion that `opts` ask for to a depth
/// map seen through `camera`; a depth jump of more than `trunc` (scene units) always counts
/// as a silhouette. [`extract_mesh`] and [`extract_mesh_from_depth_maps`] call it on every map.
pub fn condition_depth(map: &mut DepthMap, camera: &Camera, opts: &ExtractOptions, trunc: f32) {
    depth::mask_grazing(map, camera, opts.min_view_cosine);
    depth::erode_silhouettes(map, camera, opts.silhouette_erosion, trunc);
}

fn fuse_views(
    cameras: &[Camera],
    bounds: Aabb,
    opts: &ExtractOptions,
    depth_of: &mut dyn FnMut(usize) -> DepthMap,
    progress: &mut dyn FnMut(Stage, usize, usize),
) -> Result<ExtractReport, ExtractError> {
    let scale = match opts.units {
        Units::Normalised => scene_scale(bounds),
        Units::Scene => 1.0,
    };
    let (voxel, trunc) = (opts.voxel * scale, opts.trunc * scale);
    let depth_trunc = match opts.depth_trunc {
        Some(d) => d * scale,
        None => depth::auto_depth_trunc(cameras, bounds.center()),
    };
    let max_blocks = (opts.max_grid_bytes / tsdf::BLOCK_BYTES).max(1);
    let mut volume = TsdfVolume::new(voxel, trunc, opts.region, max_blocks).with_scope(opts.scope);
    let mut timings = Timings::default();
    let mut views_seeing = 0;
    progress(Stage::Fuse, 0, cameras.len());
    for (i, camera) in cameras.iter().enumerate() {
        let mut depth = depth_of(i);
        let t = Instant::now();
        condition_depth(&mut depth, camera, opts, trunc);
        let stats = volume.integrate(i, camera, &depth, depth_trunc)?;
        timings.integrate += t.elapsed();
        views_seeing += usize::from(stats.valid_pixels > 0);
        progress(Stage::Fuse, i + 1, cameras.len());
    }
    if views_seeing == 0 {
        return Err(ExtractError::NothingSeen { views: cameras.len(), min_alpha: opts.min_alpha, depth_trunc });
    }
    progress(Stage::Surface, 0, 1);
    let t = Instant::now();
    let raw = marching_cubes::marching_cubes(&volume, 0.0);
    timings.marching_cubes = t.elapsed();
    progress(Stage::Surface, 1, 1);
    progress(Stage::Clean, 0, 1);
    let t = Instant::now();
    let raw_triangles = raw.triangle_count();
    let clean_opts =
        CleanOptions { min_component_triangles: opts.min_component_triangles, max_components: opts.max_components };
    let cleaned = clean_mesh(raw, &clean_opts);
    timings.clean = t.elapsed();
    progress(Stage::Clean, 1, 1);
    if cleaned.mesh.indices.is_empty() {
        return Err(ExtractError::NoSurface {
            blocks: volume.block_count(),
            raw_triangles,
            dropped: cleaned.dropped_triangles,
        });
    }
    Ok(ExtractReport {
        vertices: cleaned.mesh.positions.len(),
        triangles: cleaned.mesh.triangle_count(),
        mesh: cleaned.mesh,
        normals: cleaned.normals,
        components_kept: cleaned.components_kept,
        components_dropped: cleaned.components_dropped,
        blocks: volume.block_count(),
        voxels: volume.observed_voxels(),
        grid_bytes: volume.memory_bytes(),
        views: cameras.len(),
        views_seeing,
        voxel,
        trunc,
        depth_trunc,
        scene_scale: scale,
        depth_mode: opts.depth_mode,
        timings,
    })
}
