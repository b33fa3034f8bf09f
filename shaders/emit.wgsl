//! Weather emission on the GPU: one thread per particle of a batch draws its spawn position
//! and initial velocity from the emitter's SplitMix64 stream (Steele, Lea & Flood 2014) and
//! writes a new particle into the MPM solver's buffers (the layout of `mpm_g2p.wgsl`) at
//! `offset + i`: `x` with the initial `Jp` in `w`, `v`, `C = 0`, `F = I`, `τ = 0` and the
//! plan's flags word (material and active bit), and the particle's id `first_id + i`.
//!
//! SplitMix64 is counter-based: draw `j` of a generator in state `s` is
//! `mix(s + (j + 1) γ)`, so particle `i` takes draws `6i … 6i + 5` (position x, y, z, then the
//! velocity variation's x, y, z) with no sequential state (`splitmix.wgsl`, prefixed), each
//! `lo + (hi − lo) u`.
//!
//! With a collision mesh, a spawn point inside it (φ < 0 on the mesh's distance grid) is
//! re-drawn from the batch's re-draw stream, up to MAX_SPAWN_REDRAWS times (prefixed with
//! `distance_sample.wgsl` and `scene_frame.wgsl`).
//!
//! CPU twin: `effects::emitter::BatchPlan::particle` (on `rng::draw_at`) and
//! `BatchPlan::draw_outside`.

const DRAWS_PER_PARTICLE: u32 = 6u;
// `effects::emitter::MAX_SPAWN_REDRAWS`.
const MAX_SPAWN_REDRAWS: u32 = 8u;

struct Plan {
    rng_state: vec2<u32>,
    count: u32,
    offset: u32,
    lo: vec4<f32>,
    hi: vec4<f32>,
    variation: vec4<f32>,
    base_velocity: vec4<f32>,
    initial_jp: f32,
    flags: u32,
    first_id: u32,
    pad: u32,
    // The re-draws' stream (`rng_state ^ REDRAW_STREAM`) and whether there is a mesh.
    redraw_state: vec2<u32>,
    has_mesh: u32,
    pad2: u32,
    frame: SceneFrame,
}

@group(0) @binding(0) var<uniform> plan: Plan;
@group(0) @binding(1) var<storage, read_write> xs: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> vs: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> cs: array<mat3x3<f32>>;
@group(0) @binding(4) var<storage, read_write> fs: array<mat3x3<f32>>;
@group(0) @binding(5) var<storage, read_write> taus: array<mat3x3<f32>>;
@group(0) @binding(6) var<storage, read_write> flags: array<u32>;
@group(0) @binding(7) var<storage, read_write> ids: array<u32>;
@group(0) @binding(8) var<uniform> dist_info: GridInfo;
@group(0) @binding(9) var<storage, read> dist_values: array<f32>;

/// Whether a box point lies inside the collision mesh (φ < 0 on its distance grid; the CPU
/// tests the exact mesh, so points within a grid cell of the surface may differ).
fn inside_mesh(p: vec3<f32>) -> bool {
    let s = sample_distance(frame_to_scene(plan.frame, p));
    return s.w != OUTSIDE && s.w < 0.0;
}

/// Uniform in `[lo, hi)` from draw `j` of the plan's stream.
fn range(j: u32, lo: f32, hi: f32) -> f32 {
    return lo + (hi - lo) * unit_at(plan.rng_state, j);
}

@compute @workgroup_size(64)
fn emit(@builtin(global_invocation_id) id: vec3<u32>) {
    let i = id.x;
    if (i >= plan.count) {
        return;
    }
    let j = i * DRAWS_PER_PARTICLE;
    let lo = plan.lo;
    let hi = plan.hi;
    let var_ = plan.variation;
    var p = vec3<f32>(range(j, lo.x, hi.x), range(j + 1u, lo.y, hi.y), range(j + 2u, lo.z, hi.z));
    if plan.has_mesh != 0u {
        // CPU twin: `BatchPlan::draw_outside` with `BatchPlan::redraw`.
        for (var r = 0u; r < MAX_SPAWN_REDRAWS; r++) {
            if !inside_mesh(p) {
                break;
            }
            let jr = (i * MAX_SPAWN_REDRAWS + r) * 3u;
            let s = plan.redraw_state;
            p = vec3<f32>(
                lo.x + (hi.x - lo.x) * unit_at(s, jr),
                lo.y + (hi.y - lo.y) * unit_at(s, jr + 1u),
                lo.z + (hi.z - lo.z) * unit_at(s, jr + 2u),
            );
        }
    }
    let u = vec3<f32>(range(j + 3u, -var_.x, var_.x), range(j + 4u, -var_.y, var_.y), range(j + 5u, -var_.z, var_.z));
    let k = plan.offset + i;
    xs[k] = vec4<f32>(p, plan.initial_jp);
    vs[k] = vec4<f32>(plan.base_velocity.xyz + u, 0.0);
    let zero = mat3x3<f32>(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0));
    cs[k] = zero;
    fs[k] = mat3x3<f32>(vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(0.0, 0.0, 1.0));
    taus[k] = zero;
    flags[k] = plan.flags;
    ids[k] = plan.first_id + i;
}
