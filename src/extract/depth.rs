//! Depth maps of the splats for fusion, the views that see every surface when a scene has
//! no training cameras, and 2DGS's automatic depth truncation.
//!
//! **Depth** (Huang et al. 2024, "2D Gaussian Splatting for Geometrically Accurate Radiance
//! Fields", `render.py` / `mesh_utils.py`): `surf = (1 − r)·expected + r·median` with
//! `expected = Σ w z / Σ w` and `median` the depth where transmittance first reaches ½, both
//! camera-space z from [`crate::render::render`]. 2DGS uses `r = 0` (expected) for unbounded
//! scenes and `r = 1` (median) for bounded ones. A pixel whose accumulated alpha is below
//! `min_alpha`, or whose needed depth is missing (0), gets depth 0, which fusion skips.
//!
//! **Generated views** come from [`crate::scene::camera::covering_cameras`].
//!
//! **Depth truncation** ([`auto_depth_trunc`]): 2DGS's newer default `2·radius`, where radius
//! is the least distance from a camera centre to the point nearest all optical axes
//! (`focus_point_fn` of Mip-NeRF 360, a least-squares intersection of lines).

use glam::{DMat3, DVec3, Vec3};

use crate::render::{RenderOptions, render};
use crate::scene::Camera;
use crate::splat::GaussianCloud;

/// A depth map: camera-space z per pixel, row-major, top row first; 0 where not valid.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DepthMap {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Depth per pixel (scene units, camera z); 0 = no surface.
    pub depth: Vec<f32>,
}

impl DepthMap {
    /// The depth at pixel `(x, y)` (which must be inside the map).
    #[inline]
    pub fn at(&self, x: u32, y: u32) -> f32 {
        self.depth[y as usize * self.width as usize + x as usize]
    }

    /// Pixels with a depth > 0.
    pub fn valid_pixels(&self) -> usize {
        self.depth.iter().filter(|&&d| d > 0.0).count()
    }
}

/// Which depth the splats give a pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DepthMode {
    /// Σ w z / Σ w (2DGS `depth_ratio = 0`, its choice for unbounded scenes).
    Expected,
    /// The depth where transmittance reaches ½ (2DGS `depth_ratio = 1`, bounded scenes).
    Median,
    /// `(1 − r)·expected + r·median`, r in [0, 1].
    Ratio(f32),
}

impl DepthMode {
    /// The 2DGS `depth_ratio` of this mode.
    pub fn ratio(self) -> f32 {
        match self {
            Self::Expected => 0.0,
            Self::Median => 1.0,
            Self::Ratio(r) => r,
        }
    }
}

impl std::fmt::Display for DepthMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Expected => f.write_str("expected"),
            Self::Median => f.write_str("median"),
            Self::Ratio(r) => write!(f, "ratio {r}"),
        }
    }
}

/// Renders the splats' depth through `camera` (see the module notes).
pub fn render_depth(cloud: &GaussianCloud, camera: &Camera, mode: DepthMode, min_alpha: f32) -> DepthMap {
    // Depth needs no colour: SH degree 0 as 2DGS's mesh extraction (`active_sh_degree = 0`).
    let out = render(cloud, camera, &RenderOptions { background: Vec3::ZERO, max_sh_degree: 0 });
    let r = mode.ratio();
    let depth = (0..out.alpha.len())
        .map(|i| {
            let (e, m) = (out.expected_depth[i], out.median_depth[i]);
            let needs_e = r < 1.0;
            let needs_m = r > 0.0;
            if out.alpha[i] < min_alpha || (needs_e && e <= 0.0) || (needs_m && m <= 0.0) {
                return 0.0;
            }
            let e = if needs_e { e } else { 0.0 };
            let m = if needs_m { m } else { 0.0 };
            (1.0 - r) * e + r * m
        })
        .collect();
    DepthMap { width: out.width, height: out.height, depth }
}

/// Masks (sets to 0) the pixels of `map` that see their surface at a grazing angle: where
/// the cosine between the viewing ray and the surface normal estimated from the depth map is
/// below `min_cosine`. The normal is the cross product of the one-sided differences of the
/// unprojected points towards the x and y neighbour whose depth is closer (so a silhouette's
/// jump is not differenced across); a pixel without a valid neighbour on an axis is kept.
///
/// 3DGS depth is the depth of Gaussian *centres*. At a grazing angle the footprint of a flat
/// Gaussian, widened by the rasteriser's 0.3 px² low-pass filter, reaches pixels up to
/// ~½ px / cos θ along the surface from its centre, so the depth there is biased towards the
/// camera by about that much. The angle test removes those pixels (2DGS avoids the bias with
/// ray–splat intersection depth, which a 3DGS scene does not have).
pub fn mask_grazing(map: &mut DepthMap, camera: &Camera, min_cosine: f32) {
    if min_cosine <= 0.0 {
        return;
    }
    let (w, h) = (map.width as i64, map.height as i64);
    let point = |x: i64, y: i64, d: f32| {
        Vec3::new((x as f32 + 0.5 - camera.cx) / camera.fx * d, (y as f32 + 0.5 - camera.cy) / camera.fy * d, d)
    };
    let depth = &map.depth;
    let at =
        |x: i64, y: i64| -> f32 { if x < 0 || y < 0 || x >= w || y >= h { 0.0 } else { depth[(y * w + x) as usize] } };
    let mask: Vec<bool> = (0..h * w)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let d = at(x, y);
            if d <= 0.0 {
                return false;
            }
            let p = point(x, y, d);
            let diff = |dx: i64, dy: i64| -> Option<Vec3> {
                let (a, b) = (at(x + dx, y + dy), at(x - dx, y - dy));
                let pick = match (a > 0.0, b > 0.0) {
                    (true, true) if (a - d).abs() <= (b - d).abs() => Some((dx, dy, a, 1.0)),
                    (true, true) | (false, true) => Some((-dx, -dy, b, -1.0)),
                    (true, false) => Some((dx, dy, a, 1.0)),
                    (false, false) => None,
                };
                pick.map(|(ox, oy, dn, sign)| (point(x + ox, y + oy, dn) - p) * sign)
            };
            let (Some(tx), Some(ty)) = (diff(1, 0), diff(0, 1)) else { return false };
            let n = tx.cross(ty);
            let cos = n.dot(p).abs() / (n.length() * p.length()).max(f32::MIN_POSITIVE);
            cos < min_cosine
        })
        .collect();
    for (d, m) in map.depth.iter_mut().zip(mask) {
        if m {
            *d = 0.0;
        }
    }
}

/// A depth step between neighbouring pixels larger than this many pixel footprints (`d/fx`)
/// is a discontinuity: a surface seen at cos θ = 0.1 (the default grazing cut) steps by
/// tan θ ≈ 10 footprints.
pub const JUMP_FOOTPRINTS: f32 = 10.0;

/// Masks the pixels within `radius` pixels (Chebyshev) of a silhouette: of a pixel without
/// depth, or of a neighbour whose depth differs by more than `max(min_jump,`
/// [`JUMP_FOOTPRINTS`]` · d / fx)` (a depth discontinuity: steeper than any surface the
/// grazing mask keeps).
///
/// A splat's silhouette is soft: past the true outline there is a fringe of pixels whose
/// alpha still reaches the threshold, with the depth of the Gaussians at the outline. Fused,
/// that fringe claims the space behind it, up to `trunc` deep, as inside; few other views
/// observe that space (their rays through it end in the background, which is skipped), so
/// the claim stands and grows fins one truncation long at every edge. Eroding the
/// silhouettes removes the fringe; the outline is seen face-on from other views.
pub fn erode_silhouettes(map: &mut DepthMap, camera: &Camera, radius: u32, min_jump: f32) {
    if radius == 0 {
        return;
    }
    let (w, h, r) = (map.width as i64, map.height as i64, i64::from(radius));
    let depth = &map.depth;
    let at =
        |x: i64, y: i64| -> f32 { if x < 0 || y < 0 || x >= w || y >= h { 0.0 } else { depth[(y * w + x) as usize] } };
    // A pixel is an edge when a 4-neighbour is empty or far in depth; then dilate the edges.
    let edge: Vec<bool> = (0..h * w)
        .map(|i| {
            let (x, y, d) = (i % w, i / w, depth[i as usize]);
            let max_jump = min_jump.max(JUMP_FOOTPRINTS * d / camera.fx.min(camera.fy));
            d > 0.0
                && [(1, 0), (-1, 0), (0, 1), (0, -1)].iter().any(|&(dx, dy)| {
                    let n = at(x + dx, y + dy);
                    n <= 0.0 || (n - d).abs() > max_jump
                })
        })
        .collect();
    let mut near_edge = vec![false; edge.len()];
    for (i, _) in edge.iter().enumerate().filter(|(_, e)| **e) {
        let (x, y) = (i as i64 % w, i as i64 / w);
        for yy in (y - r + 1).max(0)..=(y + r - 1).min(h - 1) {
            for xx in (x - r + 1).max(0)..=(x + r - 1).min(w - 1) {
                near_edge[(yy * w + xx) as usize] = true;
            }
        }
    }
    for (d, m) in map.depth.iter_mut().zip(near_edge) {
        if m {
            *d = 0.0;
        }
    }
}

/// The point nearest, in least squares, to every camera's optical axis (`focus_point_fn`);
/// `None` when the axes are (nearly) parallel or there are no cameras.
pub fn focus_point(cameras: &[Camera]) -> Option<Vec3> {
    let mut a = DMat3::ZERO;
    let mut b = DVec3::ZERO;
    for cam in cameras {
        let d = cam.forward().as_dvec3().normalize();
        let m = DMat3::IDENTITY - DMat3::from_cols(d * d.x, d * d.y, d * d.z);
        a += m;
        b += m * cam.center().as_dvec3();
    }
    let det = a.determinant();
    // The matrix is a sum of projections, each of norm 1: a determinant this small relative
    // to the count means the axes hardly constrain some direction.
    if cameras.is_empty() || det.abs() < 1e-9 * (cameras.len() as f64).powi(3) {
        return None;
    }
    let p = a.inverse() * b;
    p.is_finite().then(|| p.as_vec3())
}

/// 2DGS's default depth truncation: twice the least distance from a camera centre to the
/// focus point (or, when the axes meet nowhere, to `fallback_centre`).
pub fn auto_depth_trunc(cameras: &[Camera], fallback_centre: Vec3) -> f32 {
    let focus = focus_point(cameras).unwrap_or(fallback_centre);
    2.0 * cameras.iter().map(|c| c.center().distance(focus)).fold(f32::INFINITY, f32::min)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn focus_point_is_where_the_axes_meet() {
        let target = Vec3::new(0.3, -0.2, 1.0);
        let cams: Vec<Camera> = [Vec3::new(3.0, 0.0, 0.0), Vec3::new(0.0, 4.0, 1.0), Vec3::new(-1.0, 1.0, 5.0)]
            .into_iter()
            .map(|eye| Camera::look_at(eye, target, Vec3::Y, 32, 32, 1.0))
            .collect();
        let f = focus_point(&cams).expect("axes meet");
        assert!(f.distance(target) < 1e-4, "{f}");
        let nearest = cams.iter().map(|c| c.center().distance(target)).fold(f32::INFINITY, f32::min);
        assert!((auto_depth_trunc(&cams, Vec3::ZERO) - 2.0 * nearest).abs() < 1e-3);
        let parallel: Vec<Camera> = (0..3)
            .map(|k| Camera::look_at(Vec3::new(k as f32, 0.0, 0.0), Vec3::new(k as f32, 0.0, 1.0), Vec3::Y, 8, 8, 1.0))
            .collect();
        assert!(focus_point(&parallel).is_none());
    }
}
