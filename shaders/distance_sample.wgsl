//! Sampling a collision mesh's signed-distance grid, shared by every kernel that reads the
//! mesh (`distance_grid.wgsl`, `weather_freeze.wgsl`); the includer declares the grid's
//! uniform `dist_info: GridInfo` and its values `dist_values: array<f32>`. The CPU twin is
//! `mesh::distance_grid::DistanceGrid::sample` (same operations in the same order).
//!
//! φ(p) is the trilinear interpolation of the 8 grid nodes around p — along x on the cell's
//! four x-edges, then y, then z, each `a + (b − a)·t` — and ∇φ(p) the trilinear patch's exact
//! derivative divided by the spacing (Bridson, *Fluid Simulation for Computer Graphics*,
//! §4.1). A point outside the grid gets φ = OUTSIDE and ∇φ = 0.

/// φ of a point outside the grid (f32::MAX; the Rust side maps it to `None`).
const OUTSIDE: f32 = 3.40282347e38;

struct GridInfo {
    origin: vec3<f32>,
    spacing: f32,
    dims: vec3<u32>,
    count: u32,
}

fn distance_node(i: u32, j: u32, k: u32) -> f32 {
    return dist_values[(k * dist_info.dims.y + j) * dist_info.dims.x + i];
}

fn lerp_distance(a: f32, b: f32, t: f32) -> f32 {
    return a + (b - a) * t;
}

/// (∇φ, φ) at `p`.
fn sample_distance(p: vec3<f32>) -> vec4<f32> {
    let g = (p - dist_info.origin) / dist_info.spacing;
    let last = vec3<f32>(dist_info.dims - vec3<u32>(1u));
    // NaN fails both comparisons.
    if !(all(g >= vec3<f32>(0.0)) && all(g <= last)) {
        return vec4<f32>(0.0, 0.0, 0.0, OUTSIDE);
    }
    let c = max(min(floor(g), last - vec3<f32>(1.0)), vec3<f32>(0.0));
    let i = u32(c.x);
    let j = u32(c.y);
    let k = u32(c.z);
    let t = g - c;
    let v000 = distance_node(i, j, k);
    let v100 = distance_node(i + 1u, j, k);
    let v010 = distance_node(i, j + 1u, k);
    let v110 = distance_node(i + 1u, j + 1u, k);
    let v001 = distance_node(i, j, k + 1u);
    let v101 = distance_node(i + 1u, j, k + 1u);
    let v011 = distance_node(i, j + 1u, k + 1u);
    let v111 = distance_node(i + 1u, j + 1u, k + 1u);
    let x00 = lerp_distance(v000, v100, t.x);
    let x10 = lerp_distance(v010, v110, t.x);
    let x01 = lerp_distance(v001, v101, t.x);
    let x11 = lerp_distance(v011, v111, t.x);
    let y0 = lerp_distance(x00, x10, t.y);
    let y1 = lerp_distance(x01, x11, t.y);
    let phi = lerp_distance(y0, y1, t.z);
    let dx = lerp_distance(lerp_distance(v100 - v000, v110 - v010, t.y), lerp_distance(v101 - v001, v111 - v011, t.y), t.z);
    let dy = lerp_distance(x10 - x00, x11 - x01, t.z);
    let dz = y1 - y0;
    return vec4<f32>(vec3<f32>(dx, dy, dz) / dist_info.spacing, phi);
}

