//! SplitMix64 (Steele, Lea & Flood 2014) in WGSL, shared by the kernels that draw the CPU's
//! random streams (`emit.wgsl`, `weather_look.wgsl`); CPU twin: `crate::rng`. WGSL has no
//! 64-bit integers, so a `u64` is a `vec2<u32>` (low, high) and the products are formed from
//! 16-bit halves. The generator is counter-based: draw `j` of a generator in state `s` is
//! `mix(s + (j + 1) γ)` (`rng::draw_at`), and a uniform `f32` in [0, 1) is the top 24 bits ×
//! 2⁻²⁴ (exact, `rng::unit_f32`).

const GAMMA_LO: u32 = 0x7F4A7C15u;
const GAMMA_HI: u32 = 0x9E3779B9u;
const MIX1_LO: u32 = 0x1CE4E5B9u;
const MIX1_HI: u32 = 0xBF58476Du;
const MIX2_LO: u32 = 0x133111EBu;
const MIX2_HI: u32 = 0x94D049BBu;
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

/// Draw `j` of the generator in `state`.
fn draw_at(state: vec2<u32>, j: u32) -> vec2<u32> {
    return mix(add64(state, mul64(vec2<u32>(j + 1u, 0u), vec2<u32>(GAMMA_LO, GAMMA_HI))));
}

/// Draw `j` as a uniform `f32` in [0, 1).
fn unit_at(state: vec2<u32>, j: u32) -> f32 {
    return f32(draw_at(state, j).y >> 8u) * (1.0 / 16777216.0);
}
