//! Weather emission on the GPU: one thread per particle of a batch draws its spawn position
//! and initial velocity from the emitter's SplitMix64 stream (Steele, Lea & Flood 2014) and
//! writes a new particle into the MPM solver's buffers (the layout of `mpm_g2p.wgsl`) at
//! `offset + i`: `x` with the initial `Jp` in `w`, `v`, `C = 0`, `F = I`, `τ = 0` and the
//! plan's flags word (material and active bit), and the particle's id `first_id + i`.
//!
//! SplitMix64 is counter-based: draw `j` of a generator in state `s` is
//! `mix(s + (j + 1) γ)`, so particle `i` takes draws `6i … 6i + 5` (position x, y, z, then the
//! velocity variation's x, y, z) with no sequential state. WGSL has no 64-bit integers, so a
//! `u64` is a `vec2<u32>` (low, high) and the products are formed from 16-bit halves.
//! Uniform `f32` in [0, 1) = the top 24 bits × 2⁻²⁴ (exact), then `lo + (hi − lo) u`.
//!
//! CPU twin: `effects::emitter::BatchPlan::particle` (on `rng::draw_at`).

const GAMMA_LO: u32 = 0x7F4A7C15u;
const GAMMA_HI: u32 = 0x9E3779B9u;
const MIX1_LO: u32 = 0x1CE4E5B9u;
const MIX1_HI: u32 = 0xBF58476Du;
const MIX2_LO: u32 = 0x133111EBu;
const MIX2_HI: u32 = 0x94D049BBu;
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

/// The full 64-bit product of two `u32`, as (low, high).
fn mul_wide(a: u32, b: u32) -> vec2<u32> {
    let a0 = a & 0xFFFFu;
    let a1 = a >> 16u;
    let b0 = b & 0xFFFFu;
    let b1 = b >> 16u;
    let p00 = a0 * b0;
    let p01 = a0 * b1;
    let p10 = a1 * b0;
    let mid = (p00 >> 16u) + (p01 & 0xFFFFu) + (p10 & 0xFFFFu);
    return vec2<u32>((p00 & 0xFFFFu) | (mid << 16u), a1 * b1 + (p01 >> 16u) + (p10 >> 16u) + (mid >> 16u));
}

/// `a · b mod 2⁶⁴`.
fn mul64(a: vec2<u32>, b: vec2<u32>) -> vec2<u32> {
    let p = mul_wide(a.x, b.x);
    return vec2<u32>(p.x, p.y + a.x * b.y + a.y * b.x);
}

/// `a + b mod 2⁶⁴`.
fn add64(a: vec2<u32>, b: vec2<u32>) -> vec2<u32> {
    let lo = a.x + b.x;
    return vec2<u32>(lo, a.y + b.y + select(0u, 1u, lo < a.x));
}

/// `z ^ (z >> s)` for `0 < s < 32`.
fn xor_shift(z: vec2<u32>, s: u32) -> vec2<u32> {
    return vec2<u32>(z.x ^ ((z.x >> s) | (z.y << (32u - s))), z.y ^ (z.y >> s));
}

/// SplitMix64's output function.
fn mix(z0: vec2<u32>) -> vec2<u32> {
    var z = mul64(xor_shift(z0, 30u), vec2<u32>(MIX1_LO, MIX1_HI));
    z = mul64(xor_shift(z, 27u), vec2<u32>(MIX2_LO, MIX2_HI));
    return xor_shift(z, 31u);
}

/// Uniform in `[lo, hi)` from draw `j` of the plan's stream.
fn range(j: u32, lo: f32, hi: f32) -> f32 {
    let z = mix(add64(plan.rng_state, mul64(vec2<u32>(j + 1u, 0u), vec2<u32>(GAMMA_LO, GAMMA_HI))));
    return lo + (hi - lo) * (f32(z.y >> 8u) * (1.0 / 16777216.0));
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
