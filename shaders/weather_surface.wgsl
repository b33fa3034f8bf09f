//! The surface grids on the GPU — rain's wetness and snow's cover — deposited straight from
//! the frame's freeze events and decayed at the frame's end, so the grids the splat
//! projection reads never leave the device (prefixed with `mpm_common.wgsl`,
//! `weather_event.wgsl` and `splat_pack.wgsl`). CPU twin: `effects::surface::SurfaceGrid`
//! (`deposit`, `end_frame`), one `Grid` of the uniform per grid; the values of both sit in
//! one buffer, the wetness first, in the layout of the projection's shading binding
//! (`plugin::render::shading::pack_shading`).
//!
//! 1. `deposit`, per event: the side-wall fade `S(d_side / w)` at its box position, then per
//!    grid the CPU's `deposit` at its surface point — the kernel cell c = round(g) (half away
//!    from zero, as `f32::round`), the kernel clipped to the cells inside and renormalised
//!    by their sum `Σ K` taken in the CPU's order, each cell's term `d · min(S, 1) · K / Σ K`
//!    rounded to the grid's fixed-point unit and added with `atomicAdd` to the cell's `i32`
//!    sum (f32 has no atomic add, and the events come in no fixed order); a deposit marks
//!    its grid as landed. An add that leaves the i32 range sets `status[STATUS_OVERFLOW]`,
//!    as in P2G, and the host reports it.
//! 2. `tick`, one thread: per grid the idle count (0 after a landing, else + 1) and whether
//!    the grid decays this frame (`Decay::Always`: frame > 0 and a multiple of the interval;
//!    `Decay::WhenIdle`: idle frames > 0 and a multiple of it).
//! 3. `fold`, per cell: `v ← v + Σq · unit`, the sum cleared, then on a decay frame
//!    `v ← v · rate`, cut to 0 below the trace.
//!
//! The only difference from the CPU's f32 sums is the rounding of each term: at most ½ unit
//! (unit = deposit · 2⁻²⁰, so ±4.8e-7 of a whole deposit per term).

struct Grid {
    // The grid box's minimum corner (scene) and, in w, the deposit of one landing.
    min_deposit: vec4<f32>,
    // The cell's edge lengths and, in w, the fixed-point unit.
    cell_unit: vec4<f32>,
    res: u32,
    // The grid's first value in the values buffer.
    offset: u32,
    // Its kernel's first (dx, dy, dz, K) and their count.
    kernel_first: u32,
    kernel_len: u32,
    decay_rate: f32,
    interval: u32,
    // 0: no such grid, 1: `Decay::Always`, 2: `Decay::WhenIdle`.
    decay: u32,
    pad: u32,
}

struct Surfaces {
    grids: array<Grid, 2>,
    // The weather volume's region (xyz; box) and, in w, the side-fade width.
    region_min: vec4<f32>,
    region_max: vec4<f32>,
    frame: u32,
    // Values in both grids.
    cells: u32,
    // `effects::surface::TRACE`.
    trace: f32,
    pad: u32,
}

struct Events {
    landed: u32,
    removed: u32,
    pad0: u32,
    pad1: u32,
    items: array<Event>,
}

const DECAY_ALWAYS: u32 = 1u;
const DECAY_WHEN_IDLE: u32 = 2u;
// Words of the state buffer per grid: landed this frame, idle frames, decays this frame.
const STATE_WORDS: u32 = 4u;

@group(0) @binding(0) var<uniform> u: Surfaces;
@group(0) @binding(1) var<storage, read> events: Events;
@group(0) @binding(2) var<storage, read> kernels: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> sums: array<atomic<i32>>;
@group(0) @binding(4) var<storage, read_write> values: array<f32>;
@group(0) @binding(5) var<storage, read_write> state: array<atomic<u32>>;
@group(0) @binding(6) var<storage, read_write> status: array<atomic<u32>>;

/// `f32::round` per component: halves away from zero (WGSL's `round` takes them to even).
fn round_away(g: vec3<f32>) -> vec3<i32> {
    let a = abs(g);
    let f = floor(a);
    let r = select(f, f + vec3<f32>(1.0), a - f >= vec3<f32>(0.5));
    return vec3<i32>(sign(g) * r);
}

fn inside(c: vec3<i32>, r: i32) -> bool {
    return all(c >= vec3<i32>(0)) && all(c < vec3<i32>(r));
}

/// `SurfaceGrid::deposit(p, weight)` of grid `gi`, into the cells' fixed-point sums.
fn deposit_into(gi: u32, p: vec3<f32>, weight: f32) {
    let g = u.grids[gi];
    let r = i32(g.res);
    let gc = (p - g.min_deposit.xyz) / g.cell_unit.xyz;
    if !all(abs(gc) < vec3<f32>(3.0e38)) || min(gc.x, min(gc.y, gc.z)) < -0.5
        || max(gc.x, max(gc.y, gc.z)) > f32(r) - 0.5 {
        return;
    }
    let c = round_away(gc);
    var total = 0.0;
    for (var k = 0u; k < g.kernel_len; k++) {
        let e = kernels[g.kernel_first + k];
        if inside(c + vec3<i32>(e.xyz), r) {
            total += e.w;
        }
    }
    if total <= 0.0 {
        return;
    }
    let amount = g.min_deposit.w * min(weight, 1.0);
    atomicStore(&state[STATE_WORDS * gi], 1u);
    for (var k = 0u; k < g.kernel_len; k++) {
        let e = kernels[g.kernel_first + k];
        let cell = vec3<u32>(c + vec3<i32>(e.xyz));
        if !inside(vec3<i32>(cell), r) {
            continue;
        }
        let units = amount * e.w / total / g.cell_unit.w;
        if !(abs(units) < FIXED_LIMIT) {
            atomicOr(&status[STATUS_OVERFLOW], 1u);
            continue;
        }
        let q = i32(round(units));
        if q == 0 {
            continue;
        }
        let old = atomicAdd(&sums[g.offset + cell.x + g.res * (cell.y + g.res * cell.z)], q);
        if (q > 0 && old > 2147483647 - q) || (q < 0 && old < -2147483647 - q) {
            atomicOr(&status[STATUS_OVERFLOW], 1u);
        }
    }
}

@compute @workgroup_size(64)
fn deposit(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    for (var k = gid.x; k < events.landed; k += groups.x * WORKGROUP) {
        let e = events.items[k];
        let weight = side_fade(e.sim, u.region_min.xyz, u.region_max.xyz, u.region_min.w);
        if weight != weight || weight <= 0.0 {
            continue;
        }
        for (var gi = 0u; gi < 2u; gi++) {
            if u.grids[gi].decay != 0u {
                deposit_into(gi, e.surface.xyz, weight);
            }
        }
    }
}

@compute @workgroup_size(1)
fn tick() {
    for (var gi = 0u; gi < 2u; gi++) {
        let g = u.grids[gi];
        if g.decay == 0u {
            continue;
        }
        let at = STATE_WORDS * gi;
        let landed = atomicExchange(&state[at], 0u);
        var idle = atomicLoad(&state[at + 1u]);
        if landed != 0u {
            idle = 0u;
        } else if idle != 0xffffffffu {
            idle += 1u;
        }
        atomicStore(&state[at + 1u], idle);
        let every = max(g.interval, 1u);
        var due = false;
        if g.decay == DECAY_ALWAYS {
            due = u.frame > 0u && u.frame % every == 0u;
        } else {
            due = idle > 0u && idle % every == 0u;
        }
        atomicStore(&state[at + 2u], u32(due));
    }
}

@compute @workgroup_size(64)
fn fold(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    for (var i = gid.x; i < u.cells; i += groups.x * WORKGROUP) {
        let gi = select(0u, 1u, u.grids[1].decay != 0u && i >= u.grids[1].offset);
        let g = u.grids[gi];
        let q = atomicExchange(&sums[i], 0);
        var v = values[i] + f32(q) * g.cell_unit.w;
        if atomicLoad(&state[STATE_WORDS * gi + 2u]) != 0u {
            v *= g.decay_rate;
            if v < u.trace {
                v = 0.0;
            }
        }
        values[i] = v;
    }
}
