//! A weather Gaussian refined by its particle's baked-dynamics state (prefixed with
//! `splat_pack.wgsl`), used by the look kernel (`weather_look.wgsl`). CPU twin:
//! `dynamics::recurrence::Recurrence::draw` — moved by the offset d (box units, turned to the
//! scene), turned by the rotation correction q' (q = q' ⊗ q_phys), log-scale + Δs̃, opacity
//! `sigmoid(logit(σ) + Δσ̃)` (exactly σ for Δσ̃ = 0), colour `clamp(c + Δc, 0, 1)`.
//!
//! A particle's refinement is four `vec4`s of the state the recurrence kernel
//! (`dynamics_step.wgsl`) keeps: (d, seen), q', (Δσ̃, Δs̃), (Δc, 0); a particle not yet seen
//! by the recurrence (`seen` = 0) draws as the physics does.

/// `vec4`s of one particle's refinement (`REFINE_WORDS` / 4).
const REFINE_VEC4S: u32 = 4u;

struct Refinement {
    offset: vec3<f32>,
    spin: vec4<f32>,
    opacity_logit: f32,
    log_scale: vec3<f32>,
    color: vec3<f32>,
}

fn no_refinement() -> Refinement {
    return Refinement(vec3<f32>(0.0), vec4<f32>(0.0, 0.0, 0.0, 1.0), 0.0, vec3<f32>(0.0), vec3<f32>(0.0));
}

/// Hamilton product, (x, y, z, w). CPU twin: `dynamics::quat::mul`.
fn quat_mul(a: vec4<f32>, b: vec4<f32>) -> vec4<f32> {
    return vec4<f32>(
        a.w * b.x + a.x * b.w + (a.y * b.z - a.z * b.y),
        a.w * b.y + a.y * b.w + (a.z * b.x - a.x * b.z),
        a.w * b.z + a.z * b.w + (a.x * b.y - a.y * b.x),
        a.w * b.w - (a.x * b.x + a.y * b.y + a.z * b.z),
    );
}

/// CPU twin: `splat::logit` (clamped into (OPACITY_CLAMP, 1 − OPACITY_CLAMP)).
fn logit(p: f32) -> f32 {
    let q = clamp(p, OPACITY_CLAMP, 1.0 - OPACITY_CLAMP);
    return log(q / (1.0 - q));
}

/// CPU twin: `splat::sigmoid` (the stable branch on each side of 0).
fn sigmoid(x: f32) -> f32 {
    if x >= 0.0 {
        return 1.0 / (1.0 + exp(-x));
    }
    let e = exp(x);
    return e / (1.0 + e);
}

/// CPU twin: `opacity_of` of `dynamics::recurrence`.
fn opacity_of(base: f32, delta: f32) -> f32 {
    if delta == 0.0 {
        return base;
    }
    return sigmoid(logit(base) + delta);
}
