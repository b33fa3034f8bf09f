//! Scene space ↔ the simulation box in WGSL (CPU twin: `scene::frame::SimFrame`, in f32):
//! box = s R (p − o) + t, scene = Rᵀ (p − t) / s + o; prefixed to the kernels that work in both
//! (`emit.wgsl`, `weather_freeze.wgsl`, `weather_look.wgsl`), whose uniforms embed a
//! `SceneFrame` (Rust: `effects::gpu_frame::SceneFrameUniform`).

struct SceneFrame {
    // Rows of R.
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
    // xyz: t; w: s.
    t: vec4<f32>,
    // xyz: o; w: 1 / s.
    o: vec4<f32>,
}

fn frame_to_sim(f: SceneFrame, p: vec3<f32>) -> vec3<f32> {
    let d = p - f.o.xyz;
    return f.t.w * vec3<f32>(dot(f.r0.xyz, d), dot(f.r1.xyz, d), dot(f.r2.xyz, d)) + f.t.xyz;
}

fn frame_to_scene(f: SceneFrame, p: vec3<f32>) -> vec3<f32> {
    let q = (p - f.t.xyz) * f.o.w;
    return f.r0.xyz * q.x + f.r1.xyz * q.y + f.r2.xyz * q.z + f.o.xyz;
}

fn frame_vector_to_scene(f: SceneFrame, v: vec3<f32>) -> vec3<f32> {
    return (f.r0.xyz * v.x + f.r1.xyz * v.y + f.r2.xyz * v.z) * f.o.w;
}
