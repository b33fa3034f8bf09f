//! Accumulation on the GPU: the mass of each particle that collided this frame added to the
//! static mass field at its snapped position with the P2G weights, so later particles pile
//! up on it (prefixed with `mpm_common.wgsl`). CPU twin: `MpmSolver::add_static_mass_at`
//! (`StaticMass::add`): `m_i += w_ip · m_p` on the 27 nodes of the quadratic B-spline
//! stencil that lie on the grid.
//!
//! The field is `f32`, which has no atomic add, and the events arrive in no fixed order, so
//! the terms are summed exactly and then added once per node, which makes the result the
//! same on every run:
//! 1. `deposit`: each term `w_ip m_p` rounded to the nearest multiple of the P2G mass unit
//!    (`sim::gpu::fixed`, ±½ unit = ±1.2e-7 m_p) and added with `atomicAdd` to the (cleared)
//!    mass word of the P2G grid, which is free between frames; an add that leaves the i32
//!    range sets the overflow status, as in P2G;
//! 2. `fold`: per event again, each of its nodes takes the node's sum with `atomicExchange`
//!    (so exactly one thread gets it) and adds it to the field.
//!
//! The only difference from the CPU's f32 sums is the rounding: at most ½ unit per term.
//!
//! The positions are `vec4`s read with a stride: a frame's freeze events (the box position
//! is the second `vec4` of each 64-byte event after the 16-byte header, whose first word
//! counts them), or the box positions the collided slots keep (`weather_collided.wgsl`), when
//! endless mode takes the oldest slots' mass back out (`particle_mass` < 0).

struct Deposit {
    particle_mass: f32,
    // The first position's index, the stride between positions (both in `vec4`s), and how
    // many (`COUNT_IN_HEADER`: the first word of the buffer).
    first: u32,
    stride: u32,
    count: u32,
}

const COUNT_IN_HEADER: u32 = 0xffffffffu;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<uniform> dep: Deposit;
@group(0) @binding(2) var<storage, read> points: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> sums: array<atomic<i32>>;
@group(0) @binding(4) var<storage, read_write> static_mass: array<f32>;
@group(0) @binding(5) var<storage, read_write> status: array<atomic<u32>>;

/// The grid node of stencil offset `o` around `s`, or -1 off the grid.
fn stencil_node(s: Stencil, o: vec3<u32>) -> i32 {
    let ijk = s.base + vec3<i32>(o);
    let n = i32(params.n);
    if any(ijk < vec3<i32>(0)) || any(ijk >= vec3<i32>(n)) {
        return -1;
    }
    return i32(node_index(ijk, params.n));
}

/// Adds event `k`'s term to each of its stencil nodes' sums (`folding` false), or moves each
/// node's sum into the field (`folding` true).
fn visit_event(k: u32, folding: bool) {
    let x = points[dep.first + k * dep.stride].xyz;
    if !all(abs(x) < vec3<f32>(3.0e38)) {
        return;
    }
    let s = stencil(x, params.inv_dx);
    for (var o = 0u; o < 27u; o++) {
        let off = vec3<u32>(o / 9u, (o / 3u) % 3u, o % 3u);
        let node = stencil_node(s, off);
        if node < 0 {
            continue;
        }
        let word = 4u * u32(node) + 3u;
        if folding {
            let q = atomicExchange(&sums[word], 0);
            if q != 0 {
                static_mass[u32(node)] += f32(q) * params.mass_unit;
            }
            continue;
        }
        let units = weight(s, off) * dep.particle_mass / params.mass_unit;
        if !(abs(units) < FIXED_LIMIT) {
            atomicOr(&status[STATUS_OVERFLOW], 1u);
            continue;
        }
        let q = i32(round(units));
        let old = atomicAdd(&sums[word], q);
        if (q > 0 && old > 2147483647 - q) || (q < 0 && old < -2147483647 - q) {
            atomicOr(&status[STATUS_OVERFLOW], 1u);
        }
    }
}

fn count() -> u32 {
    if dep.count == COUNT_IN_HEADER {
        return bitcast<u32>(points[0].x);
    }
    return dep.count;
}

@compute @workgroup_size(64)
fn deposit(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let n = count();
    for (var k = gid.x; k < n; k += groups.x * WORKGROUP) {
        visit_event(k, false);
    }
}

@compute @workgroup_size(64)
fn fold(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let n = count();
    for (var k = gid.x; k < n; k += groups.x * WORKGROUP) {
        visit_event(k, true);
    }
}
