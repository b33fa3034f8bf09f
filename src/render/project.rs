//! EWA projection of one 3D Gaussian to a 2D screen-space Gaussian (Zwicker et al. 2002,
//! "EWA Splatting"; as used by Kerbl et al. 2023 and gsplat).
//!
//! For Gaussian *i* with centre μ (world), log-scale s, quaternion q, opacity logit o and SH
//! coefficients, seen by a camera with world→camera rotation W, translation t and pinhole
//! intrinsics (fx, fy, cx, cy):
//!
//! 1. **Cull** anything non-finite (a ±∞ opacity logit is a valid saturated opacity), a zero
//!    quaternion, and an opacity below [`ALPHA_THRESHOLD`] (it can never pass the per-pixel
//!    alpha test). p = W μ + t is the camera-space centre; cull when p.z ≤ near or p.z ≥ far
//!    (INRIA `in_frustum` culls z ≤ 0.2, our default near).
//! 2. **Mean**: u = fx·p.x/p.z + cx, v = fy·p.y/p.z + cy (image points; pixel (i, j) samples
//!    the point (i + ½, j + ½), see [`super`]).
//! 3. **Covariance**: R = rotation of q/|q| (INRIA normalises), S = diag(exp s), L = W R S
//!    (camera-space factor, Σ_cam = L Lᵀ). The Jacobian of the perspective map at p is
//!    `J = [[fx/z, 0, −fx·x/z²], [0, fy/z, −fy·y/z²]]`, with x/z and y/z first clamped to the
//!    view frustum widened by 30 % ([`FRUSTUM_GUARD`]), which keeps splats far outside the
//!    image from growing without bound (INRIA `forward.cu::computeCov2D`: `limx = 1.3·tan_fovx`;
//!    gsplat `persp_proj` generalises it to an off-centre principal point as
//!    `lim_x_pos = (W − cx)/fx + 0.3·tan_fovx`, `lim_x_neg = cx/fx + 0.3·tan_fovx`, which is what
//!    we use; the two agree when cx = W/2). Only J sees the clamped point; the mean does not.
//!    Σ2D = (J L)(J L)ᵀ = J W Σ Wᵀ Jᵀ.
//! 4. **Low-pass**: add [`LOW_PASS_VARIANCE`] = 0.3 px² to both diagonal entries (INRIA; gsplat
//!    `add_blur(eps2d = 0.3)`), so every splat covers at least about a pixel.
//! 5. **Conic**: det = a·c − b²; cull when det ≤ 0 (or non-finite); conic = Σ2D⁻¹ =
//!    (c, −b, a)/det, stored as (A, B, C) of `[[A, B], [B, C]]`.
//! 6. **Radius**: λ_max = mid + √max(0.1, mid² − det), mid = (a + c)/2 (INRIA's eigenvalue with
//!    its floor [`EIGEN_DISCRIMINANT_FLOOR`]); radius = ⌈3·√λ_max⌉ pixels (3σ). Cull when the
//!    square [u ± r] × [v ± r] misses the image rectangle [0, W) × [0, H).
//! 7. **Colour**: real SH up to min(cloud degree, `max_sh_degree`) at the unit direction
//!    d = normalise(μ − camera centre) (world space), plus 0.5, clamped at 0
//!    ([`crate::splat::evaluate_sh`]).
//!
//! The GPU compute shader is a line-by-line twin of [`project_gaussian`]; keep both simple.

use glam::{Mat3, Vec2, Vec3};

use crate::scene::Camera;
use crate::splat::{GaussianCloud, evaluate_sh, sigmoid};

/// Variance added to both diagonal entries of the 2D covariance, px² (INRIA `cov[0][0] += 0.3f`;
/// gsplat `eps2d = 0.3`): an anti-aliasing low-pass filter of about a pixel.
pub const LOW_PASS_VARIANCE: f32 = 0.3;
/// The Jacobian is evaluated at x/z, y/z clamped to the frustum widened by this fraction of
/// tan(fov/2) on each side (INRIA `1.3f * tan_fovx`; gsplat `0.3f * tan_fovx` margin).
pub const FRUSTUM_GUARD: f32 = 0.3;
/// Splat extent in standard deviations: the radius is ⌈3·√λ_max⌉ (INRIA `ceil(3.f * sqrt(...))`).
pub const RADIUS_SIGMAS: f32 = 3.0;
/// Floor on the discriminant `mid² − det` in INRIA's eigenvalue computation
/// (`sqrt(max(0.1f, mid * mid - det))`): keeps a near-isotropic splat's radius well defined.
pub const EIGEN_DISCRIMINANT_FLOOR: f32 = 0.1;
pub use crate::splat::packed::ALPHA_THRESHOLD;
/// A stored quaternion with |q|² below this has no rotation; such a Gaussian is culled.
pub const MIN_QUAT_NORM2: f32 = crate::splat::cloud::ZERO_QUAT_NORM2;

/// Everything per camera that [`project_gaussian`] needs, computed once per frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProjectionView {
    /// World → camera rotation W.
    pub rotation: Mat3,
    /// World → camera translation t.
    pub translation: Vec3,
    /// Camera centre in world space (for the SH viewing direction).
    pub camera_center: Vec3,
    /// Focal lengths, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point, pixels.
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
    /// Image size, pixels.
    pub width: f32,
    /// Image height, pixels.
    pub height: f32,
    /// Near plane (camera z).
    pub near: f32,
    /// Far plane (camera z).
    pub far: f32,
    /// Clamp of x/z towards −x: cx/fx + 0.3·tan(fov_x/2).
    pub lim_x_neg: f32,
    /// Clamp of x/z towards +x: (W − cx)/fx + 0.3·tan(fov_x/2).
    pub lim_x_pos: f32,
    /// Clamp of y/z towards −y: cy/fy + 0.3·tan(fov_y/2).
    pub lim_y_neg: f32,
    /// Clamp of y/z towards +y: (H − cy)/fy + 0.3·tan(fov_y/2).
    pub lim_y_pos: f32,
    /// Highest SH degree to evaluate (further capped by the cloud's own degree).
    pub max_sh_degree: u8,
}

impl ProjectionView {
    /// The view of `camera`, evaluating SH up to `max_sh_degree`.
    pub fn new(camera: &Camera, max_sh_degree: u8) -> Self {
        let (w, h) = (camera.width as f32, camera.height as f32);
        // tan(fov/2) = (W/2)/fx, as INRIA's `tan_fovx` (the image half-width over the focal length).
        let tan_half_x = 0.5 * w / camera.fx;
        let tan_half_y = 0.5 * h / camera.fy;
        Self {
            rotation: Mat3::from(camera.world_to_camera.matrix3),
            translation: camera.world_to_camera.translation.into(),
            camera_center: camera.center(),
            fx: camera.fx,
            fy: camera.fy,
            cx: camera.cx,
            cy: camera.cy,
            width: w,
            height: h,
            near: camera.near,
            far: camera.far,
            lim_x_neg: camera.cx / camera.fx + FRUSTUM_GUARD * tan_half_x,
            lim_x_pos: (w - camera.cx) / camera.fx + FRUSTUM_GUARD * tan_half_x,
            lim_y_neg: camera.cy / camera.fy + FRUSTUM_GUARD * tan_half_y,
            lim_y_pos: (h - camera.cy) / camera.fy + FRUSTUM_GUARD * tan_half_y,
            max_sh_degree,
        }
    }
}

/// One Gaussian on screen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProjectedGaussian {
    /// Index in the cloud.
    pub index: u32,
    /// Projected centre (u, v), image points in pixels (pixel (i, j) is centred at (i + ½, j + ½)).
    pub mean: Vec2,
    /// Camera-space depth z of the centre (the sort key).
    pub depth: f32,
    /// Inverse of the 2D covariance (low-pass included): (A, B, C) of `[[A, B], [B, C]]`.
    pub conic: Vec3,
    /// View-dependent colour (SH + 0.5, clamped at 0).
    pub color: Vec3,
    /// Activated opacity sigmoid(logit), in [ALPHA_THRESHOLD, 1].
    pub opacity: f32,
    /// Extent in pixels: the splat is drawn inside the square mean ± radius.
    pub radius: u32,
}

impl ProjectedGaussian {
    /// The 2D covariance (inverse of the conic), low-pass included.
    pub fn covariance(&self) -> [[f32; 2]; 2] {
        let Vec3 { x: a, y: b, z: c } = self.conic;
        let det = a * c - b * b;
        [[c / det, -b / det], [-b / det, a / det]]
    }
}

/// Projects Gaussian `index` of `cloud` for `view` (steps 1–7 of the module docs), or `None`
/// when it is culled. `index` must be below `cloud.len()`.
pub fn project_gaussian(cloud: &GaussianCloud, index: usize, view: &ProjectionView) -> Option<ProjectedGaussian> {
    let i = index;
    let position = cloud.positions[i];
    let log_scale = cloud.log_scales[i];
    let q = cloud.rotations[i];
    let opacity_logit = cloud.opacity_logits[i];

    // 1. Cull.
    if !(position.is_finite() && log_scale.is_finite() && q.is_finite()) || opacity_logit.is_nan() {
        return None;
    }
    if !(cloud.sh_dc[i].is_finite() && cloud.rest(i).iter().all(|k| k.is_finite())) {
        return None;
    }
    if q.length_squared() < MIN_QUAT_NORM2 {
        return None;
    }
    let opacity = sigmoid(opacity_logit);
    if opacity < ALPHA_THRESHOLD {
        return None;
    }
    let p = view.rotation * position + view.translation;
    if p.z <= view.near || p.z >= view.far {
        return None;
    }

    // 2. Mean.
    let inv_z = 1.0 / p.z;
    let mean = Vec2::new(view.fx * p.x * inv_z + view.cx, view.fy * p.y * inv_z + view.cy);

    // 3. Covariance Σ2D = (J L)(J L)ᵀ with L = W R S.
    let r = Mat3::from_quat(q.normalize());
    let l = view.rotation * r * Mat3::from_diagonal(log_scale.exp());
    let x_over_z = (p.x * inv_z).clamp(-view.lim_x_neg, view.lim_x_pos);
    let y_over_z = (p.y * inv_z).clamp(-view.lim_y_neg, view.lim_y_pos);
    // Rows of J: (fx/z, 0, −fx·(x/z)/z) and (0, fy/z, −fy·(y/z)/z).
    let j0 = Vec3::new(view.fx * inv_z, 0.0, -view.fx * x_over_z * inv_z);
    let j1 = Vec3::new(0.0, view.fy * inv_z, -view.fy * y_over_z * inv_z);
    // Rows of J L: row_k(J L) = Lᵀ row_k(J).
    let lt = l.transpose();
    let m0 = lt * j0;
    let m1 = lt * j1;

    // 4. Low-pass filter.
    let a = m0.dot(m0) + LOW_PASS_VARIANCE;
    let b = m0.dot(m1);
    let c = m1.dot(m1) + LOW_PASS_VARIANCE;

    // 5. Conic.
    let det = a * c - b * b;
    // det ≤ 0, NaN or ∞: degenerate.
    if det.is_nan() || det <= 0.0 || det.is_infinite() {
        return None;
    }
    let conic = Vec3::new(c / det, -b / det, a / det);

    // 6. Radius and on-screen test.
    let mid = 0.5 * (a + c);
    let lambda_max = mid + (mid * mid - det).max(EIGEN_DISCRIMINANT_FLOOR).sqrt();
    let radius = (RADIUS_SIGMAS * lambda_max.sqrt()).ceil();
    if !radius.is_finite() || !mean.is_finite() {
        return None;
    }
    if mean.x + radius < 0.0 || mean.x - radius >= view.width || mean.y + radius < 0.0 || mean.y - radius >= view.height
    {
        return None;
    }

    // 7. Colour.
    let degree = cloud.sh_degree.min(view.max_sh_degree).min(super::MAX_SH_DEGREE);
    let color = evaluate_sh(degree, cloud.sh_dc[i], cloud.rest(i), position - view.camera_center);

    Some(ProjectedGaussian {
        index: index as u32,
        mean,
        depth: p.z,
        conic,
        color,
        opacity,
        // Saturating float → int cast; radii beyond u32 are clamped to the image later anyway.
        radius: radius as u32,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;
    use glam::Quat;

    fn cloud_with(position: Vec3, scale: Vec3, rotation: Quat) -> GaussianCloud {
        let mut c = GaussianCloud::with_degree(0);
        c.push(position, scale.map(f32::ln), rotation, 2.0, Vec3::ZERO, &[]);
        c
    }

    /// The EWA covariance is the first-order (Jacobian) push-forward of the 3D Gaussian; for a
    /// Gaussian small compared to its depth it must match the sample covariance of projected
    /// 3D samples, off-axis too (a Monte-Carlo truth that shares no code with the projection).
    #[test]
    fn ewa_covariance_matches_projected_samples() {
        let camera = Camera::look_at(Vec3::new(0.4, -0.3, -5.0), Vec3::ZERO, Vec3::Y, 640, 480, 0.9);
        let rotation = Quat::from_xyzw(0.3, -0.5, 0.2, 0.9); // not unit length
        let scale = Vec3::new(0.02, 0.005, 0.01);
        let centre = Vec3::new(0.8, 0.5, -0.3);
        let cloud = cloud_with(centre, scale, rotation);
        let projected = project_gaussian(&cloud, 0, &ProjectionView::new(&camera, 3)).expect("visible");
        let cov = projected.covariance();

        let r = Mat3::from_quat(rotation.normalize());
        let mut rng = SplitMix64::new(7);
        let n = 40_000;
        let (mut s, mut sxx, mut sxy, mut syy) = (glam::DVec2::ZERO, 0.0f64, 0.0f64, 0.0f64);
        let mut pts = Vec::with_capacity(n);
        for _ in 0..n {
            let z = Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32());
            let p = camera.project(centre + r * (scale * z)).expect("in front");
            let p = glam::DVec2::new(f64::from(p.x), f64::from(p.y));
            s += p;
            pts.push(p);
        }
        let m = s / n as f64;
        for p in &pts {
            let d = *p - m;
            sxx += d.x * d.x;
            sxy += d.x * d.y;
            syy += d.y * d.y;
        }
        let k = 1.0 / (n as f64 - 1.0);
        let low = f64::from(LOW_PASS_VARIANCE);
        let want = [sxx * k, sxy * k, syy * k];
        let got = [f64::from(cov[0][0]) - low, f64::from(cov[0][1]), f64::from(cov[1][1]) - low];
        let norm = want[0].max(want[2]);
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 0.03 * norm, "EWA covariance {got:?} vs sampled {want:?}");
        }
        let mean = camera.project(centre).expect("in front");
        assert!((projected.mean - mean.truncate()).length() < 1e-3);
        assert!((projected.depth - mean.z).abs() < 1e-5);
    }

    #[test]
    fn culls_behind_near_plane_non_finite_and_faint() {
        let camera = Camera::look_at(Vec3::ZERO, Vec3::Z, Vec3::NEG_Y, 64, 64, 1.0);
        let view = ProjectionView::new(&camera, 3);
        let ok = cloud_with(Vec3::new(0.0, 0.0, 2.0), Vec3::splat(0.1), Quat::IDENTITY);
        assert!(project_gaussian(&ok, 0, &view).is_some());
        let near = cloud_with(Vec3::new(0.0, 0.0, 0.15), Vec3::splat(0.1), Quat::IDENTITY);
        assert!(project_gaussian(&near, 0, &view).is_none(), "z below the near plane");
        let behind = cloud_with(Vec3::new(0.0, 0.0, -2.0), Vec3::splat(0.1), Quat::IDENTITY);
        assert!(project_gaussian(&behind, 0, &view).is_none());
        let nan = cloud_with(Vec3::new(0.0, f32::NAN, 2.0), Vec3::splat(0.1), Quat::IDENTITY);
        assert!(project_gaussian(&nan, 0, &view).is_none());
        let zero_q = cloud_with(Vec3::new(0.0, 0.0, 2.0), Vec3::splat(0.1), Quat::from_xyzw(0.0, 0.0, 0.0, 0.0));
        assert!(project_gaussian(&zero_q, 0, &view).is_none());
        let mut faint = ok.clone();
        faint.opacity_logits[0] = crate::splat::logit(0.5 * ALPHA_THRESHOLD);
        assert!(project_gaussian(&faint, 0, &view).is_none(), "opacity below 1/255 can never show");
        let mut saturated = ok.clone();
        saturated.opacity_logits[0] = f32::INFINITY;
        assert_eq!(project_gaussian(&saturated, 0, &view).map(|g| g.opacity), Some(1.0));
        let off_screen = cloud_with(Vec3::new(50.0, 0.0, 2.0), Vec3::splat(0.01), Quat::IDENTITY);
        assert!(project_gaussian(&off_screen, 0, &view).is_none());
    }

    #[test]
    fn radius_is_three_sigma_of_the_major_axis() {
        let camera = Camera::look_at(Vec3::ZERO, Vec3::Z, Vec3::NEG_Y, 200, 200, 1.0);
        let view = ProjectionView::new(&camera, 3);
        let cloud = cloud_with(Vec3::new(0.0, 0.0, 4.0), Vec3::new(0.3, 0.05, 0.05), Quat::IDENTITY);
        let g = project_gaussian(&cloud, 0, &view).expect("visible");
        let sigma_x = (view.fx * 0.3 / 4.0).hypot(LOW_PASS_VARIANCE.sqrt());
        assert_eq!(g.radius, (3.0 * sigma_x).ceil() as u32);
    }

    use crate::wgsl_consts::wgsl_constant;

    const PROJECT: &str = include_str!("../../shaders/splat_project.wgsl");
    const COMMON: &str = include_str!("../../shaders/splat_common.wgsl");

    /// The shader's f32 constant is the Rust one, to the bit.
    fn same_f32(source: &str, name: &str, rust: &[f32]) {
        let wgsl = wgsl_constant(source, name).unwrap_or_else(|| panic!("no const {name} in the shader"));
        let wgsl: Vec<f32> = wgsl.iter().map(|&v| v as f32).collect();
        assert_eq!(wgsl, rust, "{name}: the shader's value differs from the Rust constant");
    }

    #[test]
    fn the_splatting_shaders_use_the_cpu_rasterisers_constants() {
        use crate::render::project::{ALPHA_THRESHOLD, EIGEN_DISCRIMINANT_FLOOR, LOW_PASS_VARIANCE, RADIUS_SIGMAS};
        use crate::splat::sh::{SH_C0, SH_C1, SH_C2, SH_C3};
        same_f32(PROJECT, "LOW_PASS_VARIANCE", &[LOW_PASS_VARIANCE]);
        same_f32(PROJECT, "RADIUS_SIGMAS", &[RADIUS_SIGMAS]);
        same_f32(PROJECT, "EIGEN_DISCRIMINANT_FLOOR", &[EIGEN_DISCRIMINANT_FLOOR]);
        same_f32(PROJECT, "SH_C0", &[SH_C0]);
        same_f32(PROJECT, "SH_C1", &[SH_C1]);
        same_f32(PROJECT, "SH_C2", &SH_C2);
        same_f32(PROJECT, "SH_C3", &SH_C3);
        same_f32(COMMON, "ALPHA_THRESHOLD", &[ALPHA_THRESHOLD]);
        same_f32(COMMON, "MAX_ALPHA", &[crate::render::raster::MAX_ALPHA]);
        same_f32(PROJECT, "F32_MAX", &[f32::MAX]);
    }
}
