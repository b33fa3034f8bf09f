//! One freeze event of the GPU weather frame, written by `weather_freeze.wgsl` and read by
//! `weather_deposit.wgsl` (both prefixed with this); the host reads it as 16 `u32`
//! (`effects::simulation::gpu::EVENT_BYTES`).

struct Event {
    // The snapped position (scene) and the particle's id.
    scene: vec3<f32>,
    id: u32,
    // The snapped position (box) and 1 on the ground plane, else 0.
    sim: vec3<f32>,
    on_ground: u32,
    // xyz: the unit surface normal (scene).
    normal: vec4<f32>,
    // xyz: the surface point (scene).
    surface: vec4<f32>,
}

