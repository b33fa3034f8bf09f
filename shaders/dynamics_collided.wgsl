//! The baked recurrence of the collided weather on the GPU, around the network kernels
//! (prefixed with `scene_frame.wgsl`). CPU twin: `dynamics::recurrence::Recurrence::
//! step_collided_with` (via `BakedPlayback::advance`): a collided particle keeps its snapped
//! position and rotation, and only its appearance deltas step,
//!
//! ```text
//! input = [σ̃ + Δσ̃, s̃ + Δs̃ + ln s_box, c + Δc, q (w x y z), to_box(p), 0]
//! Δ    += MLP(encode(input, t))_app               (unless the appearance is shared)
//! ```
//!
//! over the slots that were collided before this frame (the frame's new ones start at zero
//! deltas). The slots' bases and deltas (`effects::simulation::gpu_collided`, two `vec4`s
//! each) are what `weather_collided.wgsl`'s `refined` redraws from.

const RAW: u32 = 17u;
/// Outputs per row of `dynamics_mlp.wgsl`.
const OUT: u32 = 13u;

struct CollidedStep {
    frame: SceneFrame,
    // `count` slots from `first` in this pass (row j is slot `first + j`).
    count: u32,
    shared_appearance: u32,
    first: u32,
    pad1: u32,
    // logit(σ) of the preset's collided look in x; its colour in yzw.
    base: vec4<f32>,
    // Its log-scale (scene units) in xyz, ln(box units per scene unit) in w.
    log_scale: vec4<f32>,
}

@group(0) @binding(0) var<uniform> cs: CollidedStep;
@group(0) @binding(1) var<storage, read> bases: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> deltas: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> raw: array<f32>;
@group(0) @binding(4) var<storage, read> outputs: array<f32>;

@compute @workgroup_size(64)
fn inputs(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let stride = groups.x * 64u;
    for (var j = gid.x; j < cs.count; j += stride) {
        let k = cs.first + j;
        let a = deltas[2u * k];
        let c = deltas[2u * k + 1u];
        let s = (cs.log_scale.xyz + a.yzw) + cs.log_scale.w;
        let q = bases[2u * k + 1u];
        let x = frame_to_sim(cs.frame, bases[2u * k].xyz);
        let row = array<f32, 17>(
            cs.base.x + a.x, s.x, s.y, s.z,
            cs.base.y + c.x, cs.base.z + c.y, cs.base.w + c.z,
            q.w, q.x, q.y, q.z,
            x.x, x.y, x.z, 0.0, 0.0, 0.0,
        );
        let r = RAW * j;
        for (var c = 0u; c < RAW; c++) {
            raw[r + c] = row[c];
        }
    }
}

@compute @workgroup_size(64)
fn apply(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let stride = groups.x * 64u;
    if cs.shared_appearance != 0u {
        return;
    }
    for (var j = gid.x; j < cs.count; j += stride) {
        let k = cs.first + j;
        let o = OUT * j;
        deltas[2u * k] += vec4<f32>(outputs[o], outputs[o + 1u], outputs[o + 2u], outputs[o + 3u]);
        deltas[2u * k + 1u] += vec4<f32>(outputs[o + 4u], outputs[o + 5u], outputs[o + 6u], 0.0);
    }
}
