//! A moving particle's tumbling on the GPU (prefixed with `splitmix.wgsl`), shared by the look
//! kernel (`weather_look.wgsl`) and the baked recurrence (`dynamics_step.wgsl`). CPU twin:
//! `effects::look::Look::physical_rotation` with `particle_traits` — from the particle's
//! stream `key ^ (id << 32 | 0xFFFFFFFF)`: a tumbling axis (cos θ = U(−1, 1) from draw 3,
//! azimuth U(0, 2π) from draw 4), speed `spin · (0.5 + u₅)`, phase U(0, 2π) from draw 6, and
//! the rotation `R(axis, (phase + speed · time) mod 2π)` of the simulation's (identity) one.

const TAU: f32 = 6.28318530718;
const TRAITS_STREAM: u32 = 0xFFFFFFFFu;

/// The stream of particle `id`'s traits.
fn traits_stream(key: vec2<u32>, id: u32) -> vec2<u32> {
    return vec2<u32>(key.x ^ TRAITS_STREAM, key.y ^ id);
}

fn quat_axis_angle(axis: vec3<f32>, angle: f32) -> vec4<f32> {
    return vec4<f32>(axis * sin(0.5 * angle), cos(0.5 * angle));
}

/// The physical rotation (x, y, z, w) at `time` seconds of the particle with traits `stream`.
fn tumbling(stream: vec2<u32>, spin: f32, time: f32) -> vec4<f32> {
    if spin <= 0.0 {
        return vec4<f32>(0.0, 0.0, 0.0, 1.0);
    }
    let cos_t = -1.0 + 2.0 * unit_at(stream, 3u);
    let azimuth = TAU * unit_at(stream, 4u);
    let speed = spin * (0.5 + unit_at(stream, 5u));
    let phase = TAU * unit_at(stream, 6u);
    let sin_t = sqrt(max(1.0 - cos_t * cos_t, 0.0));
    let axis = vec3<f32>(sin_t * cos(azimuth), cos_t, sin_t * sin(azimuth));
    let angle = phase + speed * time;
    return normalize(quat_axis_angle(axis, angle - TAU * floor(angle / TAU)));
}
