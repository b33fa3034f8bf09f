//! The baked recurrence of the moving weather on the GPU, around the network kernels
//! (prefixed with `splitmix.wgsl`, `weather_traits.wgsl` and `weather_refine.wgsl`'s
//! quaternion product). CPU twin: `dynamics::recurrence::Recurrence::step_active_with` and
//! `BakedPlayback::advance` for the active particles; the math is in that module's notes:
//!
//! ```text
//! input  = [σ̃ + Δσ̃, s̃ + Δs̃ + ln s_box, c + Δc, q' ⊗ q^sim_{t−1} (w x y z), p_{t−1} + d, v / dt]
//! h      = MLP(encode(input, t))                 (dynamics_encode.wgsl, dynamics_mlp.wgsl)
//! v^sim  = p_t − p_{t−1}                          (box units per frame)
//! Δ     += h_app                                  (unless the appearance is shared)
//! d     += Δv·dt,  v = v^sim + Δv·dt,  q' = normalize(dq(ω) ⊗ q')   (with motion, rotation)
//! ```
//!
//! A pass takes `count` particles from `first` (row j is particle `first + j`), so the rows'
//! buffers stay within the device's binding limit however many particles there are.
//! `inputs` writes each particle's 17 raw inputs (`RAW` of `dynamics_encode.wgsl`) from the
//! state it had at t − 1; `apply` steps the state to t from the network's outputs, or — for
//! a particle not yet seen (emitted this frame) — starts it as simulated with the preset's
//! appearance (zero offset and velocity, identity correction, zero deltas). The state lives
//! beside the particles (`effects::simulation::REFINE_WORDS`, `MOTION_WORDS`), moved with
//! them by the compaction, and the look kernel draws it (`weather_refine.wgsl`).

const RAW: u32 = 17u;
/// Outputs per row of `dynamics_mlp.wgsl` (7 appearance, 6 motion).
const OUT: u32 = 13u;
const APPEARANCE: u32 = 7u;
/// θ below which dq uses its series (`dynamics::quat::SMALL_ANGLE`).
const SMALL_ANGLE: f32 = 1e-2;

struct StepParams {
    count: u32,
    // Whether Δv (and ω) are applied; whether ω is; whether the appearance is shared.
    motion: u32,
    rotation: u32,
    shared_appearance: u32,
    key: vec2<u32>,
    spin: f32,
    frame_dt: f32,
    // (t − 1) · frame_dt: the tumbling of the states' frame.
    time_prev: f32,
    // The first particle of this pass (`count` rows from it).
    first: u32,
    pad1: u32,
    pad2: u32,
    // logit(σ) of the preset in x; the colour in yzw.
    base: vec4<f32>,
    // The preset's log-scale (scene units) in xyz, ln(box units per scene unit) in w.
    log_scale: vec4<f32>,
}

@group(0) @binding(0) var<uniform> sp: StepParams;
@group(0) @binding(1) var<storage, read_write> refine: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> motion: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> xs: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> ids: array<u32>;
@group(0) @binding(5) var<storage, read_write> raw: array<f32>;
@group(0) @binding(6) var<storage, read> outputs: array<f32>;

/// dq(ω), (x, y, z, w). CPU twin: `dynamics::quat::from_axis_angle`.
fn dq(omega: vec3<f32>) -> vec4<f32> {
    let theta = length(omega);
    var k = 0.5 - theta * theta / 48.0;
    if theta >= SMALL_ANGLE {
        k = sin(0.5 * theta) / theta;
    }
    return vec4<f32>(omega * k, cos(0.5 * theta));
}

@compute @workgroup_size(64)
fn inputs(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let stride = groups.x * 64u;
    for (var j = gid.x; j < sp.count; j += stride) {
        let i = sp.first + j;
        let b = REFINE_VEC4S * i;
        let r = RAW * j;
        if refine[b].w == 0.0 {
            for (var k = 0u; k < RAW; k++) {
                raw[r + k] = 0.0;
            }
            continue;
        }
        let a = refine[b + 2u];
        let c = refine[b + 3u];
        let s = (sp.log_scale.xyz + a.yzw) + sp.log_scale.w;
        let q = quat_mul(refine[b + 1u], tumbling(traits_stream(sp.key, ids[i]), sp.spin, sp.time_prev));
        let x = motion[2u * i].xyz + refine[b].xyz;
        let v = motion[2u * i + 1u].xyz / sp.frame_dt;
        let row = array<f32, 17>(
            sp.base.x + a.x, s.x, s.y, s.z,
            sp.base.y + c.x, sp.base.z + c.y, sp.base.w + c.z,
            q.w, q.x, q.y, q.z,
            x.x, x.y, x.z, v.x, v.y, v.z,
        );
        for (var k = 0u; k < RAW; k++) {
            raw[r + k] = row[k];
        }
    }
}

@compute @workgroup_size(64)
fn apply(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let stride = groups.x * 64u;
    for (var j = gid.x; j < sp.count; j += stride) {
        let i = sp.first + j;
        let b = REFINE_VEC4S * i;
        let x = xs[i].xyz;
        if refine[b].w == 0.0 {
            refine[b] = vec4<f32>(0.0, 0.0, 0.0, 1.0);
            refine[b + 1u] = vec4<f32>(0.0, 0.0, 0.0, 1.0);
            refine[b + 2u] = vec4<f32>(0.0);
            refine[b + 3u] = vec4<f32>(0.0);
            motion[2u * i] = vec4<f32>(x, 0.0);
            motion[2u * i + 1u] = vec4<f32>(0.0);
            continue;
        }
        let o = OUT * j;
        let v_sim = x - motion[2u * i].xyz;
        if sp.shared_appearance == 0u {
            refine[b + 2u] += vec4<f32>(outputs[o], outputs[o + 1u], outputs[o + 2u], outputs[o + 3u]);
            refine[b + 3u] += vec4<f32>(outputs[o + 4u], outputs[o + 5u], outputs[o + 6u], 0.0);
        }
        var v = v_sim;
        if sp.motion != 0u {
            let m = o + APPEARANCE;
            let dv = vec3<f32>(outputs[m], outputs[m + 1u], outputs[m + 2u]) * sp.frame_dt;
            refine[b] = vec4<f32>(refine[b].xyz + dv, 1.0);
            v = v_sim + dv;
            if sp.rotation != 0u {
                let omega = vec3<f32>(outputs[m + 3u], outputs[m + 4u], outputs[m + 5u]);
                refine[b + 1u] = normalize(quat_mul(dq(omega), refine[b + 1u]));
            }
        }
        motion[2u * i] = vec4<f32>(x, 0.0);
        motion[2u * i + 1u] = vec4<f32>(v, 0.0);
    }
}
