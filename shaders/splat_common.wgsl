// Shared by splat_project.wgsl and splat_draw.wgsl: the Rust side prepends this file to each
// (`src/plugin/render/pipelines.rs`), so the per-view uniform and the 2D splat record have one
// definition. `View` mirrors `ViewParams` (src/plugin/render/view.rs); `Splat` is written by the
// projection and read by the draw only.

struct View {
    world_to_camera: mat4x4<f32>,
    camera_center: vec4<f32>,
    // fx, fy, cx, cy
    focal: vec4<f32>,
    // width, height, near, far
    image: vec4<f32>,
    // lim_x_neg, lim_x_pos, lim_y_neg, lim_y_pos
    limits: vec4<f32>,
    // rows 2 and 3 of Bevy's clip_from_view (reverse-z depth of the splat centre)
    clip_z: vec4<f32>,
    clip_w: vec4<f32>,
    // viewport origin in the target, pixels
    viewport: vec4<f32>,
    max_sh_degree: u32,
    total: u32,
    _pad0: u32,
    _pad1: u32,
}

struct Splat {
    // u, v, quad half-size in pixels (0 = culled), reverse-z NDC depth
    center_radius: vec4<f32>,
    // conic A, B, C, opacity
    conic_opacity: vec4<f32>,
    color: vec4<f32>,
}

// gsplat `Common.h`: alphas below 1/255 are invisible in 8 bits; one splat never reaches 1.
const ALPHA_THRESHOLD: f32 = 0.003921569;
const MAX_ALPHA: f32 = 0.99;

