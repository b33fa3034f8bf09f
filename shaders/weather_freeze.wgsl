//! The end of a weather frame on the GPU: each active particle's freeze rule, its snap onto
//! the nearest surface, and the particles to drop (prefixed with `mpm_common.wgsl`,
//! `distance_sample.wgsl`, `scene_frame.wgsl` and `weather_event.wgsl`). CPU twin: `WeatherSimulation::freeze_and_snap` and `snap`
//! (`effects/simulation.rs`), with `effects::collision::freeze_test`.
//!
//! Per particle, against its position one frame earlier (simulation units):
//! - inactive with the LEFT bit (G2P moved it off the grid this frame): removed;
//! - outside the reference's box (x or z outside [0, 1], y < 0, or not finite): removed;
//! - the effect's rule fires (|Δy| < threshold, ‖Δx‖ < threshold, or never): a landing
//!   candidate, snapped to the nearer of
//!   * the collision mesh: φ and ∇φ of its signed-distance grid at the scene point p
//!     (distance |φ|), then the closest-point iteration `q ← q − (φ(q) − offset) n(q)` from p
//!     (n = ∇φ / |∇φ|, pointing out of a closed mesh, towards p for an open one; CPU twin
//!     `DistanceGrid::snap`, aimed SNAP_CLEARANCE of a cell further out), the snap `q` and
//!     the surface point `q − offset · n` — where the CPU finds the exact closest BVH point,
//!     this is within one grid cell of it, and outside the mesh;
//!   * the ground plane: the point below it, + offset along the scene's up;
//!
//!   the mesh winning when it is no farther than the ground and its snap stays above the
//!   ground. Neither within MAX_SNAP_DISTANCE_CELLS cells: it has not landed, unless the static
//!   mass at its nearest node is at least RESTING_STATIC_MASS_FRACTION of a particle (it rests
//!   on the scene's Gaussians: collided where it is). Snapped to the ground outside the
//!   scene's footprint: removed (it fell past an object capture).
//!
//! A collided or removed particle loses its active bit (the compaction then drops it); a
//! collided one appends an event with its id (the slot by `atomicAdd`, so the events come in
//! the order threads arrive: the host sorts them by id, which grows with the particle index,
//! the CPU's order; `Event` is in `weather_event.wgsl`, prefixed).

struct Freeze {
    // Scene ↔ box (`scene_frame.wgsl`, prefixed).
    frame: SceneFrame,
    // xyz: the scene's up; w: the ground height in the box.
    up: vec4<f32>,
    count: u32,
    // 0 VerticalDisplacement, 1 Displacement, 2 LeaveBoxOnly.
    rule: u32,
    has_mesh: u32,
    // Footprint cells per side (0: no footprint, every column on the scene).
    footprint_resolution: u32,
    threshold: f32,
    // MAX_SNAP_DISTANCE_CELLS · dx, box units.
    max_snap: f32,
    // surface_offset, scene units.
    offset: f32,
    // RESTING_STATIC_MASS_FRACTION · particle mass, kg.
    resting_mass: f32,
}

struct Events {
    landed: atomic<u32>,
    removed: atomic<u32>,
    pad0: u32,
    pad1: u32,
    items: array<Event>,
}

// `mesh::distance_grid::SNAP_ITERATIONS`, `SNAP_TOLERANCE` and `SNAP_CLEARANCE`.
const SNAP_ITERATIONS: u32 = 4u;
const SNAP_TOLERANCE: f32 = 0.05;
const SNAP_CLEARANCE: f32 = 0.25;
const RULE_VERTICAL: u32 = 0u;
const RULE_DISPLACEMENT: u32 = 1u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<uniform> fz: Freeze;
@group(0) @binding(2) var<uniform> dist_info: GridInfo;
@group(0) @binding(3) var<storage, read> xs: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> prevs: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> flags: array<u32>;
@group(0) @binding(6) var<storage, read> dist_values: array<f32>;
@group(0) @binding(7) var<storage, read> footprint: array<u32>;
@group(0) @binding(8) var<storage, read> static_mass: array<f32>;
@group(0) @binding(9) var<storage, read_write> events: Events;
@group(0) @binding(10) var<storage, read> ids: array<u32>;

fn to_sim(p: vec3<f32>) -> vec3<f32> {
    return frame_to_sim(fz.frame, p);
}

fn to_scene(p: vec3<f32>) -> vec3<f32> {
    return frame_to_scene(fz.frame, p);
}

/// CPU twin: `effects::collision::left_box` (NaN fails every comparison, so it is outside).
fn left_box(p: vec3<f32>) -> bool {
    return !(p.x >= 0.0 && p.x <= 1.0 && p.z >= 0.0 && p.z <= 1.0 && p.y >= 0.0);
}

fn settled(now: vec3<f32>, before: vec3<f32>) -> bool {
    if fz.rule == RULE_VERTICAL {
        return abs(now.y - before.y) < fz.threshold;
    }
    if fz.rule == RULE_DISPLACEMENT {
        return distance(now, before) < fz.threshold;
    }
    return false;
}

/// CPU twin: `Footprint::is_covered` (outside the box: not covered).
fn on_scene(p: vec3<f32>) -> bool {
    let res = fz.footprint_resolution;
    if res == 0u {
        return true;
    }
    let g = vec2<f32>(p.x, p.z) * f32(res);
    if !(g.x >= 0.0 && g.y >= 0.0 && g.x < f32(res) && g.y < f32(res)) {
        return false;
    }
    return footprint[u32(g.x) + res * u32(g.y)] != 0u;
}

/// CPU twin: `StaticMass::mass_near` (the nearest node, `sim::kernel::nearest_node`).
fn mass_near(x: vec3<f32>) -> f32 {
    let g = x * params.inv_dx;
    if !(all(g > vec3<f32>(-0.5)) && all(g < vec3<f32>(3.0e38))) {
        return 0.0;
    }
    let r = floor(g - vec3<f32>(0.5)) + vec3<f32>(1.0);
    if any(r > vec3<f32>(f32(params.n - 1u))) {
        return 0.0;
    }
    return static_mass[node_index(vec3<i32>(r), params.n)];
}

@compute @workgroup_size(64)
fn freeze(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let stride = groups.x * WORKGROUP;
    for (var i = gid.x; i < fz.count; i += stride) {
        let fl = flags[i];
        if (fl & FLAG_ACTIVE) == 0u {
            if (fl & FLAG_LEFT) != 0u {
                atomicAdd(&events.removed, 1u);
            }
            continue;
        }
        let now = xs[i].xyz;
        if left_box(now) {
            flags[i] = fl & ~FLAG_ACTIVE;
            atomicAdd(&events.removed, 1u);
            continue;
        }
        if !settled(now, prevs[i].xyz) {
            continue;
        }
        let ground_h = fz.up.w;
        let ground_distance = max(now.y - ground_h, 0.0);
        var snapped = false;
        var on_ground = false;
        var surface = vec3<f32>(0.0);
        var position = vec3<f32>(0.0);
        var normal = fz.up.xyz;
        var mesh_nearer = false;
        if fz.has_mesh != 0u {
            let p = to_scene(now);
            let s = sample_distance(p);
            let g = length(s.xyz);
            if s.w != OUTSIDE && g > 0.0 {
                let d = abs(s.w) * fz.frame.t.w;
                // The closest-point iteration of `DistanceGrid::snap`, aimed SNAP_CLEARANCE
                // cells beyond the offset (the grid's surface is that close to the mesh's).
                let aim = fz.offset + SNAP_CLEARANCE * dist_info.spacing;
                var n = s.xyz / g;
                var at = p - (s.w - aim) * n;
                for (var it = 1u; it < SNAP_ITERATIONS; it++) {
                    let r = sample_distance(at);
                    let rg = length(r.xyz);
                    if r.w == OUTSIDE || abs(r.w - aim) < SNAP_TOLERANCE * dist_info.spacing || rg == 0.0 {
                        break;
                    }
                    n = r.xyz / rg;
                    at = at - (r.w - aim) * n;
                }
                let foot = at - aim * n;
                if d <= ground_distance && to_sim(at).y >= ground_h {
                    mesh_nearer = true;
                    if d <= fz.max_snap {
                        snapped = true;
                        surface = foot;
                        position = at;
                        normal = n;
                    }
                }
            }
        }
        if !mesh_nearer && ground_distance <= fz.max_snap {
            snapped = true;
            on_ground = true;
            surface = to_scene(vec3<f32>(now.x, ground_h, now.z));
            position = surface + fz.up.xyz * fz.offset;
            normal = fz.up.xyz;
        }
        if !snapped && mass_near(now) >= fz.resting_mass {
            snapped = true;
            surface = to_scene(now);
            position = surface;
            normal = fz.up.xyz;
        }
        if !snapped {
            continue;
        }
        flags[i] = fl & ~FLAG_ACTIVE;
        if on_ground && !on_scene(now) {
            atomicAdd(&events.removed, 1u);
            continue;
        }
        let k = atomicAdd(&events.landed, 1u);
        var e: Event;
        e.scene = position;
        e.id = ids[i];
        e.sim = to_sim(position);
        e.on_ground = select(0u, 1u, on_ground);
        e.normal = vec4<f32>(normal, 0.0);
        e.surface = vec4<f32>(surface, 0.0);
        events.items[k] = e;
    }
}
