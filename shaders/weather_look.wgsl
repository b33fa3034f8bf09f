//! The moving weather's Gaussians written on the GPU, in the layout the splat projection reads
//! (`splat::packed::GpuGaussian`, SH degree 0), straight from the resident particles
//! (prefixed with `splitmix.wgsl`, `scene_frame.wgsl`, `weather_traits.wgsl` and
//! `splat_pack.wgsl`, whose packing it shares with `weather_collided.wgsl`). CPU twin: `effects::look::FrameParticles::splat`
//! for `WeatherSource::Active` and `WeatherSource::Clone`, then the packing of
//! `plugin::render::gpu_cloud`.
//!
//! Per particle (id, box position x, velocity v), at frame t of `frame_dt` seconds:
//! - traits from its stream `key ^ (id << 32 | 0xFFFFFFFF)`, draws 0–6 (`particle_traits`):
//!   size `exp(σ z)` with z Box–Muller of draws 0, 1; opacity `1 − v·u₂`; a tumbling axis
//!   (cos θ = U(−1, 1) from draw 3, azimuth U(0, 2π) from 4), speed `spin · (0.5 + u₅)`, phase
//!   U(0, 2π) from 6; rotation `R(axis, (phase + speed · t · frame_dt) mod 2π)`;
//! - streaks: local y along v, `σ_y² + L²/12`, L = streak · frame_dt · |v| (scene units);
//! - opacity × warm-up ramp × the weather volume's edge fade `f(x)` (`WeatherVolume::fade`);
//! - clone k of the particle (sand): at `p + U(offset_min, offset_max)³` from the stream
//!   `key ^ (id << 32 | k)`, the clone scale and opacity, the particle's physical rotation.
//!
//! - a baked effect's particle (and its clones, which share its state) refined by the
//!   recurrence's state (`weather_refine.wgsl`; CPU twin `dynamics::draw::draw_weather`).
//!
//! Slot i holds particle i's Gaussian, slots `count + i·clones + k` its clones.

struct LookParams {
    // Scene ↔ box (`scene_frame.wgsl`, prefixed).
    frame: SceneFrame,
    // The volume's region (xyz) and, in w, the fade width / the ground height.
    region_min: vec4<f32>,
    region_max: vec4<f32>,
    // The active colour (linear RGB) and, in w, the active opacity.
    color: vec4<f32>,
    // The active scale and, in w, size_variation.
    scale: vec4<f32>,
    // The clones' scale and, in w, their opacity.
    clone_scale: vec4<f32>,
    key: vec2<u32>,
    count: u32,
    clones: u32,
    // t · frame_dt, frame_dt, the warm-up ramp, spin.
    time: f32,
    frame_dt: f32,
    ramp: f32,
    spin: f32,
    opacity_variation: f32,
    streak: f32,
    offset_min: f32,
    offset_max: f32,
    footprint_resolution: u32,
    // 0: the physics' look; 1: refined by each particle's state (`weather_refine.wgsl`);
    // 2: refined by its offset and spin, with the shared deltas below (the *fixed
    // appearance* ablation).
    refine: u32,
    pad1: u32,
    pad2: u32,
    // The shared deltas (Δσ̃, Δs̃) and (Δc, 0) of `refine` = 2.
    shared_a: vec4<f32>,
    shared_c: vec4<f32>,
}

@group(0) @binding(0) var<uniform> lp: LookParams;
@group(0) @binding(1) var<storage, read> xs: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> vs: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> ids: array<u32>;
@group(0) @binding(4) var<storage, read> footprint: array<u32>;
@group(0) @binding(5) var<storage, read_write> gaussians: array<Gaussian>;
@group(0) @binding(6) var<storage, read_write> sh: array<f32>;
/// The baked recurrence's state, `REFINE_VEC4S` per particle (one placeholder without).
@group(0) @binding(7) var<storage, read> refine: array<vec4<f32>>;


fn covered(cx: f32, cz: f32) -> f32 {
    let r = f32(lp.footprint_resolution);
    if cx >= 0.0 && cz >= 0.0 && cx < r && cz < r && footprint[u32(cx) + lp.footprint_resolution * u32(cz)] != 0u {
        return 1.0;
    }
    return 0.0;
}

/// CPU twin: `Footprint::coverage` (bilinear between cell centres; 0 outside the box).
fn coverage(x: f32, z: f32) -> f32 {
    let r = f32(lp.footprint_resolution);
    let g = vec2<f32>(x, z) * r - vec2<f32>(0.5);
    if !(g.x >= -1.0 && g.y >= -1.0 && g.x <= r && g.y <= r) {
        return 0.0;
    }
    let b = floor(g);
    let t = g - b;
    let lo = covered(b.x, b.y) * (1.0 - t.x) + covered(b.x + 1.0, b.y) * t.x;
    let hi = covered(b.x, b.y + 1.0) * (1.0 - t.x) + covered(b.x + 1.0, b.y + 1.0) * t.x;
    return lo * (1.0 - t.y) + hi * t.y;
}

/// CPU twin: `WeatherVolume::fade` at box point p.
fn fade(p: vec3<f32>) -> f32 {
    let width = lp.region_min.w;
    if width <= 0.0 {
        return 1.0;
    }
    let lo = lp.region_min.xyz;
    let hi = lp.region_max.xyz;
    let top = smoothstep01((hi.y - p.y) / width);
    var bare = 0.0;
    if lp.footprint_resolution > 0u {
        bare = 1.0 - coverage(p.x, p.z);
    }
    let ground = 1.0 - bare * (1.0 - smoothstep01((p.y - lp.region_max.w) / width));
    return side_fade(p, lo, hi, width) * top * ground;
}

/// Particle `i`'s refinement (`weather_refine.wgsl`; none when `refine` is 0 or the
/// recurrence has not seen it).
fn refinement(i: u32) -> Refinement {
    let b = REFINE_VEC4S * i;
    if lp.refine == 0u || refine[b].w == 0.0 {
        return no_refinement();
    }
    var a = refine[b + 2u];
    var c = refine[b + 3u];
    if lp.refine == 2u {
        a = lp.shared_a;
        c = lp.shared_c;
    }
    return Refinement(refine[b].xyz, refine[b + 1u], a.x, a.yzw, c.xyz);
}

/// Writes slot `k`: the packed Gaussian at `p` with rotation `q`, scale `s` and opacity `a`,
/// in the active colour, refined by `r` (CPU twin: `Recurrence::draw`).
fn write(k: u32, p: vec3<f32>, q: vec4<f32>, s: vec3<f32>, a: f32, r: Refinement) {
    let at = p + frame_vector_to_scene(lp.frame, r.offset);
    gaussians[k] = pack_gaussian(at, quat_mul(r.spin, q), s * exp(r.log_scale), opacity_of(a, r.opacity_logit));
    let dc = sh_dc_of(clamp(lp.color.xyz + r.color, vec3<f32>(0.0), vec3<f32>(1.0)));
    sh[3u * k] = dc.x;
    sh[3u * k + 1u] = dc.y;
    sh[3u * k + 2u] = dc.z;
}

@compute @workgroup_size(64)
fn look(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let stride = groups.x * 64u;
    for (var i = gid.x; i < lp.count; i += stride) {
        let id = ids[i];
        let x = xs[i].xyz;
        let p = frame_to_scene(lp.frame, x);
        let v = frame_vector_to_scene(lp.frame, vs[i].xyz);
        let f = fade(x);
        let stream = traits_stream(lp.key, id);
        let z = sqrt(-2.0 * log(1.0 - unit_at(stream, 0u))) * cos(TAU * unit_at(stream, 1u));
        let size = exp(lp.scale.w * z);
        let opacity = 1.0 - lp.opacity_variation * unit_at(stream, 2u);
        // The physical rotation: the simulation's (identity) turned by the tumbling.
        let q = tumbling(stream, lp.spin, lp.time);
        var s = lp.scale.xyz * size;
        var qa = q;
        let speed = length(v);
        if lp.streak > 0.0 && finite(speed) && speed > 0.0 {
            let travel = lp.streak * lp.frame_dt * speed;
            s.y = sqrt(s.y * s.y + travel * travel / 12.0);
            // π about Y's `any_orthonormal_vector`, −z, when falling straight down.
            qa = rotation_arc(vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(0.0, 0.0, -1.0), v / speed);
        }
        let r = refinement(i);
        write(i, p, qa, s, lp.color.w * opacity * lp.ramp * f, r);
        for (var k = 0u; k < lp.clones; k++) {
            let cs = vec2<u32>(lp.key.x ^ k, lp.key.y ^ id);
            let span = lp.offset_max - lp.offset_min;
            let offset = vec3<f32>(
                lp.offset_min + span * unit_at(cs, 0u),
                lp.offset_min + span * unit_at(cs, 1u),
                lp.offset_min + span * unit_at(cs, 2u),
            );
            write(lp.count + i * lp.clones + k, p + offset, q, lp.clone_scale.xyz, lp.clone_scale.w * lp.ramp * f, r);
        }
    }
}
