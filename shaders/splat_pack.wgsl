//! One Gaussian packed in the layout the splat projection reads (`splat::packed::GpuGaussian`,
//! 48 bytes, plus three SH-DC floats), shared by the kernels that write weather Gaussians
//! (`weather_look.wgsl`, `weather_collided.wgsl`; both prefixed with this). CPU twin: the
//! packing of `plugin::render::gpu_cloud::pack_cloud` after `effects::look::encode_splats`:
//! covariance Σ = (R S)(R S)ᵀ of the normalised quaternion, opacity clamped as the logit is
//! (`LOGIT_CLAMP`), and the drawable flag (cov_b.z) of the view-independent culls —
//! non-finite centre or scale, a zero quaternion, opacity below 1/255.

// `splat::packed::ALPHA_THRESHOLD`, `splat::cloud::ZERO_QUAT_NORM2`, `LOGIT_CLAMP`, `SH_C0`.
const ALPHA_THRESHOLD: f32 = 0.003921569;
const MIN_QUAT_NORM2: f32 = 1e-12;
const OPACITY_CLAMP: f32 = 1e-6;
const SH_C0: f32 = 0.28209479177387814;
// f32::EPSILON: glam's `from_rotation_arc` branches within 2ε of (anti)parallel.
const F32_EPSILON: f32 = 1.1920929e-7;

struct Gaussian {
    position_opacity: vec4<f32>,
    cov_a: vec4<f32>,
    cov_b: vec4<f32>,
}

fn finite(x: f32) -> bool {
    return x == x && abs(x) <= 3.4028235e38;
}

fn rotation_matrix(q: vec4<f32>) -> mat3x3<f32> {
    let x = q.x;
    let y = q.y;
    let z = q.z;
    let w = q.w;
    return mat3x3<f32>(
        vec3<f32>(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        vec3<f32>(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        vec3<f32>(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    );
}

/// CPU twin: glam's `Quat::from_rotation_arc(a, b)` for unit vectors; `ortho` is
/// `a.any_orthonormal_vector()` (the axis of the half turn when `b` = −`a`).
fn rotation_arc(a: vec3<f32>, ortho: vec3<f32>, b: vec3<f32>) -> vec4<f32> {
    let d = dot(a, b);
    if d > 1.0 - 2.0 * F32_EPSILON {
        return vec4<f32>(0.0, 0.0, 0.0, 1.0);
    }
    if d < -1.0 + 2.0 * F32_EPSILON {
        return vec4<f32>(ortho, 0.0);
    }
    return normalize(vec4<f32>(cross(a, b), 1.0 + d));
}

/// The packed Gaussian at `p` with rotation `q_in` (any length), scale `s` and opacity `a`.
fn pack_gaussian(p: vec3<f32>, q_in: vec4<f32>, s: vec3<f32>, a: f32) -> Gaussian {
    let n2 = dot(q_in, q_in);
    let q = q_in / sqrt(max(n2, 1e-30));
    let l = rotation_matrix(q) * mat3x3<f32>(vec3<f32>(s.x, 0.0, 0.0), vec3<f32>(0.0, s.y, 0.0), vec3<f32>(0.0, 0.0, s.z));
    let c = l * transpose(l);
    let opacity = clamp(a, OPACITY_CLAMP, 1.0 - OPACITY_CLAMP);
    let ok = finite(p.x) && finite(p.y) && finite(p.z) && finite(s.x) && finite(s.y) && finite(s.z)
        && s.x > 0.0 && s.y > 0.0 && s.z > 0.0 && finite(n2) && n2 >= MIN_QUAT_NORM2 && opacity >= ALPHA_THRESHOLD;
    var g: Gaussian;
    if ok {
        g.position_opacity = vec4<f32>(p, opacity);
        g.cov_a = vec4<f32>(c[0].x, c[1].x, c[2].x, c[1].y);
        g.cov_b = vec4<f32>(c[2].y, c[2].z, 1.0, 0.0);
    } else {
        g.position_opacity = vec4<f32>(p, 0.0);
        g.cov_a = vec4<f32>(0.0);
        g.cov_b = vec4<f32>(0.0);
    }
    return g;
}

/// The SH-DC coefficients of linear colour `rgb` (`splat::rgb_to_sh_dc`).
fn sh_dc_of(rgb: vec3<f32>) -> vec3<f32> {
    return (rgb - vec3<f32>(0.5)) / SH_C0;
}

/// CPU twin: `effects::volume::smoothstep` (NaN: 0).
fn smoothstep01(u: f32) -> f32 {
    if u != u {
        return 0.0;
    }
    let t = clamp(u, 0.0, 1.0);
    return t * t * (3.0 - 2.0 * t);
}

/// CPU twin: `WeatherVolume::side_fade` at box point `p` of a region [`lo`, `hi`] with fade
/// width `width` (1 when it is 0).
fn side_fade(p: vec3<f32>, lo: vec3<f32>, hi: vec3<f32>, width: f32) -> f32 {
    if width <= 0.0 {
        return 1.0;
    }
    return smoothstep01(min(min(p.x - lo.x, hi.x - p.x), min(p.z - lo.z, hi.z - p.z)) / width);
}
