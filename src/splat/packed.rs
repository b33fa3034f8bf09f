//! The layout in which a Gaussian reaches the GPU projection kernel
//! (`shaders/splat_project.wgsl`), shared by the plugin's uploads
//! (`plugin::render::gpu_cloud`) and the kernels that write weather Gaussians in place
//! (`shaders/weather_look.wgsl`), so both fill the same buffer; here, at the bottom of the
//! pipeline, so every layer can name it.

use bytemuck::{Pod, Zeroable};
use glam::{Quat, Vec2, Vec3};

use super::GaussianCloud;
use super::cloud::{ZERO_QUAT_NORM2, sigmoid};

/// Per-pixel alphas below this are skipped (gsplat `ALPHA_THRESHOLD = 1/255`: invisible in
/// an 8-bit image). A Gaussian whose opacity is below it can never contribute, so it is culled
/// — here, where the GPU layout marks it, and in `render::project`.
pub const ALPHA_THRESHOLD: f32 = 1.0 / 255.0;

/// One Gaussian as the projection kernel reads it (WGSL `Gaussian` in `splat_project.wgsl`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable)]
pub struct GpuGaussian {
    /// Centre in the cloud's local space.
    pub position: [f32; 3],
    /// sigmoid(opacity logit).
    pub opacity: f32,
    /// Σ_xx, Σ_xy, Σ_xz, Σ_yy of the local-space covariance.
    pub cov_a: [f32; 4],
    /// Σ_yz, Σ_zz, drawable (1 or 0), and the shortest axis ([`shortest_axis`]) as
    /// [`encode_axis`] writes it (what weathered scenes' snow cover reads as the normal).
    pub cov_b: [f32; 4],
}

/// Levels per coordinate of [`encode_axis`]'s octahedral code: 12 bits each, so the code
/// (< 2²⁴) is an exact integer in an `f32` — never a NaN pattern, whatever the driver does
/// with the float it loads — and a direction is kept to ~1e-3 rad. Odd, so the map's 0 is a
/// level and the coordinate axes come back exactly.
pub const AXIS_LEVELS: u32 = 4095;

/// The shortest axis of a Gaussian with `rotation` and log scales `log_scale` — the normal of
/// a flat splat, the convention of normal-from-splat methods (ties: x before y before z);
/// `None` for a non-finite or zero rotation or non-finite scales.
pub fn shortest_axis(rotation: Quat, log_scale: Vec3) -> Option<Vec3> {
    if !(rotation.is_finite() && log_scale.is_finite()) || rotation.length_squared() == 0.0 {
        return None;
    }
    let axis = match (log_scale.x <= log_scale.y, log_scale.x <= log_scale.z, log_scale.y <= log_scale.z) {
        (true, true, _) => Vec3::X,
        (false, _, true) => Vec3::Y,
        _ => Vec3::Z,
    };
    Some(rotation.normalize() * axis)
}

/// A direction as one `f32`: its octahedral map (Meyer et al. 2010, "On floating-point
/// normal vectors") quantised to [`AXIS_LEVELS`] per coordinate, `u·AXIS_LEVELS + v`. The
/// zero or a non-finite vector encode as +z. WGSL twin: `decode_axis` of `splat_project.wgsl`.
pub fn encode_axis(n: Vec3) -> f32 {
    let l1 = n.x.abs() + n.y.abs() + n.z.abs();
    if !(l1.is_finite() && l1 > 0.0) {
        return encode_axis(Vec3::Z);
    }
    let p = n / l1;
    let sign = |x: f32| if x >= 0.0 { 1.0 } else { -1.0 };
    let e = if p.z >= 0.0 {
        Vec2::new(p.x, p.y)
    } else {
        Vec2::new((1.0 - p.y.abs()) * sign(p.x), (1.0 - p.x.abs()) * sign(p.y))
    };
    let top = (AXIS_LEVELS - 1) as f32;
    let q = ((e * 0.5 + 0.5) * top).round().clamp(Vec2::ZERO, Vec2::splat(top));
    (q.x as u32 * AXIS_LEVELS + q.y as u32) as f32
}

/// The unit direction of an [`encode_axis`] code.
pub fn decode_axis(code: f32) -> Vec3 {
    let c = code as u32;
    let top = (AXIS_LEVELS - 1) as f32;
    let e = Vec2::new((c / AXIS_LEVELS) as f32, (c % AXIS_LEVELS) as f32) / top * 2.0 - 1.0;
    let mut n = Vec3::new(e.x, e.y, 1.0 - e.x.abs() - e.y.abs());
    let t = (-n.z).max(0.0);
    n.x += if n.x >= 0.0 { -t } else { t };
    n.y += if n.y >= 0.0 { -t } else { t };
    n.normalize()
}

/// True when Gaussian `i` survives the view-independent culls of
/// [`crate::render::project_gaussian`] (step 1 without the depth test).
pub fn is_drawable(cloud: &GaussianCloud, i: usize) -> bool {
    let q = cloud.rotations[i];
    let o = cloud.opacity_logits[i];
    cloud.positions[i].is_finite()
        && cloud.log_scales[i].is_finite()
        && q.is_finite()
        && !o.is_nan()
        && cloud.sh_dc[i].is_finite()
        && cloud.rest(i).iter().all(|k| k.is_finite())
        && q.length_squared() >= ZERO_QUAT_NORM2
        && sigmoid(o) >= ALPHA_THRESHOLD
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// Every direction comes back within the quantisation's ~1e-3 rad (the octahedral map's
    /// worst cell at 4,095 levels is 2·√2/4094 wide in the map, ≤ ~1.4e-3 rad on the sphere),
    /// the axes exactly, and the code is an integer an f32 holds exactly.
    #[test]
    fn axes_survive_the_octahedral_code() {
        let mut rng = SplitMix64::new(9);
        let mut worst = 0.0f32;
        let fixed = [Vec3::X, Vec3::Y, Vec3::Z, -Vec3::X, -Vec3::Y, -Vec3::Z, Vec3::new(1.0, -1.0, -1.0)];
        let random = (0..20_000).map(|_| {
            Vec3::new(rng.range_f32(-1.0, 1.0), rng.range_f32(-1.0, 1.0), rng.range_f32(-1.0, 1.0)).normalize()
        });
        for n in fixed.into_iter().map(Vec3::normalize).chain(random) {
            let code = encode_axis(n);
            assert_eq!(code.fract(), 0.0);
            assert!(code >= 0.0 && code < (AXIS_LEVELS * AXIS_LEVELS) as f32);
            let back = decode_axis(code);
            worst = worst.max(back.angle_between(n));
        }
        assert!(worst < 1.5e-3, "worst angle {worst}");
        for axis in [Vec3::X, Vec3::Y, Vec3::Z, -Vec3::Z] {
            assert!(decode_axis(encode_axis(axis)).distance(axis) < 1e-6, "{axis}");
        }
        assert_eq!(decode_axis(encode_axis(Vec3::ZERO)), Vec3::Z);
        assert_eq!(decode_axis(encode_axis(Vec3::NAN)), Vec3::Z);
    }

    #[test]
    fn the_shortest_axis_is_the_rotated_axis_of_the_smallest_scale() {
        let q = Quat::from_rotation_x(std::f32::consts::FRAC_PI_2);
        assert_eq!(shortest_axis(Quat::IDENTITY, Vec3::new(0.0, -3.0, 0.0)), Some(Vec3::Y));
        let n = shortest_axis(q, Vec3::new(0.0, 0.0, -3.0)).expect("axis");
        assert!(n.distance(Vec3::new(0.0, -1.0, 0.0)) < 1e-6, "{n}");
        assert_eq!(shortest_axis(Quat::from_xyzw(0.0, 0.0, 0.0, 0.0), Vec3::ZERO), None);
        assert_eq!(shortest_axis(Quat::IDENTITY, Vec3::new(f32::NAN, 0.0, 0.0)), None);
    }
}
