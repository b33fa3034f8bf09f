//! EWA projection of 3D Gaussians to 2D splats (Zwicker et al. 2002; Kerbl et al. 2023).
//!
//! One thread per Gaussian of one cloud; the GPU twin of `crate::render::project_gaussian`,
//! step for step (see that function's docs for the maths and the constants' sources):
//!
//! 1. cull the flagged Gaussians (view-independent culls are decided at upload), then anything
//!    with camera depth z ≤ near or z ≥ far;
//! 2. mean u = fx·x/z + cx, v = fy·y/z + cy;
//! 3. Σ2D = J (W M) Σ (W M)ᵀ Jᵀ, J evaluated at x/z, y/z clamped to the frustum widened by 30 %
//!    (W: world → camera, M: the entity's local → world linear map, Σ: local covariance);
//! 4. + 0.3 px² low-pass on the diagonal;
//! 5. conic = Σ2D⁻¹ (cull det ≤ 0);
//! 6. radius = ⌈3·√λ_max⌉ with INRIA's discriminant floor 0.1; cull if the square misses the image;
//! 7. colour = SH (degree ≤ min(cloud, view)) at the direction from the camera, in the cloud's
//!    local frame, + 0.5; for a cloud with surface shading (a weathered scene) it becomes
//!    `(1 − k)·f·c + k·s` (CPU twin `effects::shading::SurfaceShading::factors`: wet darkening
//!    f from the wetness grid, snow cover k from the cover grid and the Gaussian's shortest
//!    axis, decoded from `cov_b.w`, `splat::packed::decode_axis`); then clamped at 0.
//!
//! The quad drawn is at most the 3σ square, smaller for faint splats (see the `extent` comment):
//! it covers every pixel whose alpha can pass the 1/255 test, so the image is the same.
//!
//! Outputs per Gaussian (global index gi = cloud.base + i): `splats[gi]` (radius 0 = culled),
//! and the sort input at slot `total − 1 − gi`: key = !bits(depth) (so an ascending sort is
//! back to front; culled keys are 0xFFFFFFFF and go last) and value gi. Filling the slots in
//! reverse index order makes the stable sort place equal depths in *descending* index order,
//! so, drawn back to front, the lower index ends up in front — the CPU's (depth, index) order.


struct Cloud {
    world_from_local: mat4x4<f32>,
    // inverse of the linear part (maps world directions into the cloud's SH frame)
    local_from_world: mat4x4<f32>,
    base: u32,
    count: u32,
    sh_degree: u32,
    _pad: u32,
    // Surface shading (`plugin::render::view::ShadingParams`): each grid's box minimum and
    // cell size (xyz; scene = cloud-local space) and, in w, the darkening / the cover
    // strength / the facing threshold.
    wet_min: vec4<f32>,
    wet_cell: vec4<f32>,
    cover_min: vec4<f32>,
    cover_cell: vec4<f32>,
    // The snow colour (xyz) and the up direction (xyz, unit).
    cover_color: vec4<f32>,
    up: vec4<f32>,
    // The wetness grid's resolution (0: none), the cover grid's (0: none), the cover values'
    // offset in `surfaces`.
    wet_res: u32,
    cover_res: u32,
    cover_offset: u32,
    _pad2: u32,
}

struct Gaussian {
    position_opacity: vec4<f32>,
    // xx, xy, xz, yy
    cov_a: vec4<f32>,
    // yz, zz, drawable, the shortest axis (`encode_axis`)
    cov_b: vec4<f32>,
}


@group(0) @binding(0) var<uniform> view: View;
@group(0) @binding(1) var<storage, read_write> splats: array<Splat>;
@group(0) @binding(2) var<storage, read_write> keys: array<u32>;
@group(0) @binding(3) var<storage, read_write> values: array<u32>;

@group(1) @binding(0) var<uniform> cloud: Cloud;
@group(1) @binding(1) var<storage, read> gaussians: array<Gaussian>;
@group(1) @binding(2) var<storage, read> sh: array<f32>;
// The wetness grid's values, then the cover grid's (x fastest; one placeholder word when the
// cloud has no shading).
@group(1) @binding(3) var<storage, read> surfaces: array<f32>;

const LOW_PASS_VARIANCE: f32 = 0.3;
const RADIUS_SIGMAS: f32 = 3.0;
const EIGEN_DISCRIMINANT_FLOOR: f32 = 0.1;
const CULLED_KEY: u32 = 0xffffffffu;
const WORKGROUP: u32 = 256u;
const F32_MAX: f32 = 3.40282347e38;
// `splat::packed::AXIS_LEVELS`.
const AXIS_LEVELS: u32 = 4095u;

const SH_C0: f32 = 0.2820948;
const SH_C1: f32 = 0.48860252;
const SH_C2 = array<f32, 5>(1.0925485, -1.0925485, 0.31539157, -1.0925485, 0.54627424);
const SH_C3 = array<f32, 7>(-0.5900436, 2.8906114, -0.4570458, 0.37317633, -0.4570458, 1.4453057, -0.5900436);

fn is_finite(x: f32) -> bool {
    return abs(x) <= F32_MAX;
}

fn sh_coeff(first: u32, k: u32) -> vec3<f32> {
    let o = first + 3u * k;
    return vec3<f32>(sh[o], sh[o + 1u], sh[o + 2u]);
}

// `crate::splat::evaluate_sh` before its clamp: 0.5 + Σ c_k Y_k(d); d need not be unit length.
fn evaluate_sh(degree: u32, first: u32, dir_in: vec3<f32>) -> vec3<f32> {
    let len = length(dir_in);
    var d = vec3<f32>(0.0);
    if len > 0.0 && is_finite(1.0 / len) {
        d = dir_in / len;
    }
    let x = d.x;
    let y = d.y;
    let z = d.z;
    var c = SH_C0 * sh_coeff(first, 0u);
    if degree >= 1u {
        c += -SH_C1 * y * sh_coeff(first, 1u) + SH_C1 * z * sh_coeff(first, 2u) - SH_C1 * x * sh_coeff(first, 3u);
    }
    if degree >= 2u {
        let xx = x * x;
        let yy = y * y;
        let zz = z * z;
        c += SH_C2[0] * (x * y) * sh_coeff(first, 4u)
            + SH_C2[1] * (y * z) * sh_coeff(first, 5u)
            + SH_C2[2] * (2.0 * zz - xx - yy) * sh_coeff(first, 6u)
            + SH_C2[3] * (x * z) * sh_coeff(first, 7u)
            + SH_C2[4] * (xx - yy) * sh_coeff(first, 8u);
        if degree >= 3u {
            c += SH_C3[0] * y * (3.0 * xx - yy) * sh_coeff(first, 9u)
                + SH_C3[1] * (x * y) * z * sh_coeff(first, 10u)
                + SH_C3[2] * y * (4.0 * zz - xx - yy) * sh_coeff(first, 11u)
                + SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh_coeff(first, 12u)
                + SH_C3[4] * x * (4.0 * zz - xx - yy) * sh_coeff(first, 13u)
                + SH_C3[5] * z * (xx - yy) * sh_coeff(first, 14u)
                + SH_C3[6] * x * (xx - 3.0 * yy) * sh_coeff(first, 15u);
        }
    }
    return c + vec3<f32>(0.5);
}

// CPU twin: `splat::packed::decode_axis` (octahedral, `AXIS_LEVELS` per coordinate).
fn decode_axis(code: f32) -> vec3<f32> {
    let c = u32(code);
    let top = f32(AXIS_LEVELS - 1u);
    let e = vec2<f32>(f32(c / AXIS_LEVELS), f32(c % AXIS_LEVELS)) / top * 2.0 - vec2<f32>(1.0);
    var n = vec3<f32>(e.x, e.y, 1.0 - abs(e.x) - abs(e.y));
    let t = max(-n.z, 0.0);
    n.x += select(t, -t, n.x >= 0.0);
    n.y += select(t, -t, n.y >= 0.0);
    return normalize(n);
}

// CPU twin: `effects::surface::SurfaceGrid::value_at` — trilinear between nodes at
// lo + i·cell, clamped to [0, 1], 0 outside the box; the values from `offset` in `surfaces`.
fn grid_value(res: u32, offset: u32, lo: vec3<f32>, cell: vec3<f32>, p: vec3<f32>) -> f32 {
    let g = (p - lo) / cell;
    let last = f32(res - 1u);
    if !(is_finite(g.x) && is_finite(g.y) && is_finite(g.z)) || min(g.x, min(g.y, g.z)) < 0.0
        || max(g.x, max(g.y, g.z)) > last {
        return 0.0;
    }
    let base = max(min(floor(g), vec3<f32>(last - 1.0)), vec3<f32>(0.0));
    let t = g - base;
    let b = vec3<u32>(base);
    var w = 0.0;
    for (var corner = 0u; corner < 8u; corner++) {
        let o = vec3<u32>(corner & 1u, (corner >> 1u) & 1u, (corner >> 2u) & 1u);
        let f = select(vec3<f32>(1.0) - t, t, o == vec3<u32>(1u));
        let n = b + o;
        w += f.x * f.y * f.z * surfaces[offset + n.x + res * (n.y + res * n.z)];
    }
    return clamp(w, 0.0, 1.0);
}

// The colour `c` of Gaussian `g` under the cloud's surface shading: `(1 − k)·f·c + k·s`
// (CPU twin `SurfaceShading::factors`).
fn shade(c: vec3<f32>, g: Gaussian) -> vec3<f32> {
    let p = g.position_opacity.xyz;
    var f = 1.0;
    if cloud.wet_res > 1u {
        f = 1.0 - cloud.wet_min.w * grid_value(cloud.wet_res, 0u, cloud.wet_min.xyz, cloud.wet_cell.xyz, p);
    }
    var k = 0.0;
    if cloud.cover_res > 1u {
        let v = grid_value(cloud.cover_res, cloud.cover_offset, cloud.cover_min.xyz, cloud.cover_cell.xyz, p);
        if v > 0.0 {
            let n = decode_axis(g.cov_b.w);
            let threshold = cloud.cover_cell.w;
            let facing = clamp((abs(dot(n, cloud.up.xyz)) - threshold) / (1.0 - threshold), 0.0, 1.0);
            k = cloud.cover_min.w * v * facing;
        }
    }
    return (1.0 - k) * f * c + k * cloud.cover_color.xyz;
}

@compute @workgroup_size(256)
fn project(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = gid.x + gid.y * groups.x * WORKGROUP;
    if i >= cloud.count {
        return;
    }
    let gi = cloud.base + i;
    let slot = view.total - 1u - gi;
    splats[gi] = Splat(vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0));
    keys[slot] = CULLED_KEY;
    values[slot] = gi;

    // 1. Cull.
    let g = gaussians[i];
    if g.cov_b.z == 0.0 {
        return;
    }
    let world = (cloud.world_from_local * vec4<f32>(g.position_opacity.xyz, 1.0)).xyz;
    let p = (view.world_to_camera * vec4<f32>(world, 1.0)).xyz;
    let near = view.image.z;
    let far = view.image.w;
    if p.z <= near || p.z >= far {
        return;
    }

    // 2. Mean.
    let fx = view.focal.x;
    let fy = view.focal.y;
    let inv_z = 1.0 / p.z;
    let mean = vec2<f32>(fx * p.x * inv_z + view.focal.z, fy * p.y * inv_z + view.focal.w);

    // 3. Covariance: rows j0, j1 of J pulled back to local space, t_k = (W M)ᵀ j_k.
    let w = mat3x3<f32>(view.world_to_camera[0].xyz, view.world_to_camera[1].xyz, view.world_to_camera[2].xyz);
    let m = mat3x3<f32>(cloud.world_from_local[0].xyz, cloud.world_from_local[1].xyz, cloud.world_from_local[2].xyz);
    let x_over_z = clamp(p.x * inv_z, -view.limits.x, view.limits.y);
    let y_over_z = clamp(p.y * inv_z, -view.limits.z, view.limits.w);
    let j0 = vec3<f32>(fx * inv_z, 0.0, -fx * x_over_z * inv_z);
    let j1 = vec3<f32>(0.0, fy * inv_z, -fy * y_over_z * inv_z);
    let wm_t = transpose(w * m);
    let t0 = wm_t * j0;
    let t1 = wm_t * j1;
    let cov = mat3x3<f32>(
        vec3<f32>(g.cov_a.x, g.cov_a.y, g.cov_a.z),
        vec3<f32>(g.cov_a.y, g.cov_a.w, g.cov_b.x),
        vec3<f32>(g.cov_a.z, g.cov_b.x, g.cov_b.y),
    );

    // 4. Low-pass filter.
    let a = dot(t0, cov * t0) + LOW_PASS_VARIANCE;
    let b = dot(t0, cov * t1);
    let c = dot(t1, cov * t1) + LOW_PASS_VARIANCE;

    // 5. Conic.
    let det = a * c - b * b;
    if !(det > 0.0) || !is_finite(det) {
        return;
    }
    let conic = vec3<f32>(c / det, -b / det, a / det);

    // 6. Radius and on-screen test.
    let mid = 0.5 * (a + c);
    let lambda_max = mid + sqrt(max(mid * mid - det, EIGEN_DISCRIMINANT_FLOOR));
    let radius = ceil(RADIUS_SIGMAS * sqrt(lambda_max));
    if !is_finite(radius) || !is_finite(mean.x) || !is_finite(mean.y) {
        return;
    }
    let width = view.image.x;
    let height = view.image.y;
    if mean.x + radius < 0.0 || mean.x - radius >= width || mean.y + radius < 0.0 || mean.y - radius >= height {
        return;
    }

    // 7. Colour, with the viewing direction in the cloud's local frame.
    let degree = min(cloud.sh_degree, view.max_sh_degree);
    let per = (cloud.sh_degree + 1u) * (cloud.sh_degree + 1u);
    let dir_world = world - view.camera_center.xyz;
    let l = cloud.local_from_world;
    let dir = mat3x3<f32>(l[0].xyz, l[1].xyz, l[2].xyz) * dir_world;
    var color = evaluate_sh(degree, i * 3u * per, dir);
    if cloud.wet_res > 1u || cloud.cover_res > 1u {
        color = shade(color, g);
    }
    color = max(color, vec3<f32>(0.0));

    // Quad half-size: beyond Mahalanobis distance √(2 ln(o / ALPHA_THRESHOLD)) every pixel has
    // α = o·e^power < ALPHA_THRESHOLD and is discarded, and that ellipse fits in the square of
    // half-size √(2 ln(o / ALPHA_THRESHOLD) · λ_max); so the smaller square draws the same pixels
    // (gsplat shrinks faint splats' radii the same way).
    let opacity = g.position_opacity.w;
    let visible_sigmas2 = 2.0 * log(opacity / ALPHA_THRESHOLD);
    let extent = max(1.0, min(radius, ceil(sqrt(max(visible_sigmas2, 0.0) * lambda_max))));

    // Bevy view space is (x, −y, −z) of ours; reverse-z NDC depth for the depth test.
    let bevy_view = vec4<f32>(p.x, -p.y, -p.z, 1.0);
    let ndc_z = dot(view.clip_z, bevy_view) / dot(view.clip_w, bevy_view);

    splats[gi] = Splat(
        vec4<f32>(mean, extent, ndc_z),
        vec4<f32>(conic, opacity),
        vec4<f32>(color, 0.0),
    );
    keys[slot] = ~bitcast<u32>(p.z);
}
