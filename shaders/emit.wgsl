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
//! CPU twin: `effects::emitter::BatchPlan::particle` (on `rng::draw_at`).

const DRAWS_PER_PARTICLE: u32 = 6u;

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
}

@group(0) @binding(0) var<uniform> plan: Plan;
@group(0) @binding(1) var<storage, read_write> xs: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> vs: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> cs: array<mat3x3<f32>>;
@group(0) @binding(4) var<storage, read_write> fs: array<mat3x3<f32>>;
@group(0) @binding(5) var<storage, read_write> taus: array<mat3x3<f32>>;
@group(0) @binding(6) var<storage, read_write> flags: array<u32>;
@group(0) @binding(7) var<storage, read_write> ids: array<u32>;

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
    let p = vec3<f32>(range(j, lo.x, hi.x), range(j + 1u, lo.y, hi.y), range(j + 2u, lo.z, hi.z));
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
