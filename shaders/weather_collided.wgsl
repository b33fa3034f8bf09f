//! The collided weather's Gaussians written on the GPU, straight from the frame's freeze
//! events (prefixed with `weather_event.wgsl` and `splat_pack.wgsl`): event j of this frame
//! becomes slot `base + j` of the collided buffers, which keep every collided Gaussian of the
//! run (endless mode drops the oldest by a copy, `effects::simulation::gpu_collided`). CPU twin:
//! the collided Gaussian of `effects::compose::FrameComposer::push`
//! (`effects::collision::collided_gaussian`), then the packing of `plugin::render::gpu_cloud`:
//! - at the event's snapped position (the surface point plus normal × `surface_offset`);
//! - scale `c.scale`; flattened effects (sand) take `c.scale × (1, 1, anisotropy)` with the
//!   local z axis turned onto the unit normal n (`align_z_to`: `rotation_arc(z, n)`; a zero
//!   normal keeps the identity), others the identity;
//! - opacity `c.opacity × S(d_side / w)`, the weather volume's side-wall fade at the event's
//!   box position (`WeatherVolume::side_fade`);
//! - the collided colour.
//!
//! A baked effect (`refine` ≠ 0) also keeps each slot's base — (scene position, opacity) and
//! rotation, 2 `vec4`s — and the recurrence's appearance deltas — (Δσ̃, Δs̃), (Δc, 0), zero for
//! a new slot, stepped by `dynamics_collided.wgsl` — and `refined` redraws every slot from
//! them (CPU twin: `dynamics::recurrence::Recurrence::draw` with zero offset and spin):
//! scale × exp(Δs̃), opacity `sigmoid(logit(σ) + Δσ̃)`, colour `clamp(c + Δc, 0, 1)`; `refine`
//! = 2 takes the shared deltas of the uniform instead (the *fixed appearance* ablation).

struct CollidedParams {
    // The volume's region (xyz) and, in w, the fade width.
    region_min: vec4<f32>,
    region_max: vec4<f32>,
    // The collided scale (xyz) and, in w, the flattening anisotropy (1: none).
    scale: vec4<f32>,
    // The collided colour (linear RGB) and, in w, its opacity.
    color: vec4<f32>,
    base: u32,
    count: u32,
    flatten: u32,
    refine: u32,
    shared_a: vec4<f32>,
    shared_c: vec4<f32>,
}

struct FrameEvents {
    landed: u32,
    removed: u32,
    pad0: u32,
    pad1: u32,
    items: array<Event>,
}

@group(0) @binding(0) var<uniform> cp: CollidedParams;
@group(0) @binding(1) var<storage, read> events: FrameEvents;
@group(0) @binding(2) var<storage, read_write> gaussians: array<Gaussian>;
@group(0) @binding(3) var<storage, read_write> sh: array<f32>;
/// (scene position, opacity), rotation per slot (with `refine` only).
@group(0) @binding(4) var<storage, read_write> bases: array<vec4<f32>>;
/// (Δσ̃, Δs̃), (Δc, 0) per slot (with `refine` only).
@group(0) @binding(5) var<storage, read> deltas: array<vec4<f32>>;
/// The particle's box position per slot (xyz), where endless mode's recycling takes its
/// static mass back out (`weather_deposit.wgsl` with a negative mass).
@group(0) @binding(6) var<storage, read_write> at: array<vec4<f32>>;

/// The collided scale (flattened along the local z for sand).
fn collided_scale() -> vec3<f32> {
    var s = cp.scale.xyz;
    if cp.flatten != 0u {
        s.z *= cp.scale.w;
    }
    return s;
}

fn write_sh(k: u32, rgb: vec3<f32>) {
    let dc = sh_dc_of(rgb);
    sh[3u * k] = dc.x;
    sh[3u * k + 1u] = dc.y;
    sh[3u * k + 2u] = dc.z;
}

@compute @workgroup_size(64)
fn collided(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let stride = groups.x * 64u;
    for (var j = gid.x; j < cp.count; j += stride) {
        let e = events.items[j];
        var q = vec4<f32>(0.0, 0.0, 0.0, 1.0);
        let s = collided_scale();
        if cp.flatten != 0u {
            let n2 = dot(e.normal.xyz, e.normal.xyz);
            if n2 > 0.0 && finite(n2) {
                // Z's `any_orthonormal_vector` is +y: the half turn for n = −z.
                q = rotation_arc(vec3<f32>(0.0, 0.0, 1.0), vec3<f32>(0.0, 1.0, 0.0), e.normal.xyz / sqrt(n2));
            }
        }
        let a = cp.color.w * side_fade(e.sim, cp.region_min.xyz, cp.region_max.xyz, cp.region_min.w);
        let k = cp.base + j;
        gaussians[k] = pack_gaussian(e.scene, q, s, a);
        write_sh(k, cp.color.xyz);
        at[k] = vec4<f32>(e.sim, 0.0);
        if cp.refine != 0u {
            bases[2u * k] = vec4<f32>(e.scene, a);
            bases[2u * k + 1u] = q;
        }
    }
}

@compute @workgroup_size(64)
fn refined(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let stride = groups.x * 64u;
    for (var k = gid.x; k < cp.count; k += stride) {
        var a = deltas[2u * k];
        var c = deltas[2u * k + 1u];
        if cp.refine == 2u {
            a = cp.shared_a;
            c = cp.shared_c;
        }
        let base = bases[2u * k];
        let s = collided_scale() * exp(a.yzw);
        gaussians[k] = pack_gaussian(base.xyz, bases[2u * k + 1u], s, opacity_of(base.w, a.x));
        write_sh(k, clamp(cp.color.xyz + c.xyz, vec3<f32>(0.0), vec3<f32>(1.0)));
    }
}
