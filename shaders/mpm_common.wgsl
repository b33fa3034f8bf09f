// Shared by the MLS-MPM kernels (mpm_p2g, mpm_grid, mpm_g2p): the parameters, the material
// table, the particle flags and the quadratic B-spline stencil.
//
// Stencil (CPU twin: `sim::kernel::Stencil`, Hu et al. 2018, MLS-MPM): for a particle at x,
// base = floor(x/dx − 0.5), fx = x/dx − base ∈ [0.5, 1.5) per axis, and the weights of nodes
// base + o, o ∈ {0, 1, 2}:
//   w0 = ½(1.5 − fx)²,  w1 = ¾ − (fx − 1)²,  w2 = ½(fx − 0.5)²,  w_o = w_o,x · w_o,y · w_o,z.
// Node (i, j, k) is stored at (i·n + j)·n + k, as on the CPU.

struct Params {
    n: u32,
    count: u32,
    walls: u32,
    dispersed: u32,
    dx: f32,
    inv_dx: f32,
    dt: f32,
    // dt · V · 4/dx²: the factor of τ in the P2G affine term (`MpmSolver::stress_scale`).
    stress_scale: f32,
    // xyz: gravity, m/s²; w: the sticky ground plane's height (NO_GROUND: none).
    gravity: vec4<f32>,
    // Fixed-point units of P2G (kg and kg·m/s per integer step; see `sim::gpu::fixed`).
    mass_unit: f32,
    momentum_unit: f32,
    // Cells above the ground within which a particle is in contact (`CONTACT_CELLS`).
    contact_cells: f32,
    // Particle volume dx³, m³.
    p_vol: f32,
}

// One material (CPU twin: `MaterialParams`); `kind`: 0 snow, 1 water, 2 sand, 3 stationary.
struct Material {
    kind: u32,
    mu0: f32,
    lambda0: f32,
    density: f32,
    hardening: f32,
    critical_compression: f32,
    critical_stretch: f32,
    alpha: f32,
}

struct Materials {
    m: array<Material, 8>,
}

const NO_GROUND: f32 = -1.0e30;
const KIND_SNOW: u32 = 0u;
const KIND_WATER: u32 = 1u;
const KIND_SAND: u32 = 2u;
// Particle flags (the `meta` word): material index in the low 16 bits.
const FLAG_ACTIVE: u32 = 0x80000000u;
const FLAG_LEFT: u32 = 0x40000000u;
const MATERIAL_MASK: u32 = 0xffffu;
// status[0]: P2G or accumulation fixed-point overflow; status[1]: the frame's largest signal
// speed (f32 bits); status[2]: the particles the last compaction kept (`mpm_compact.wgsl`);
// status[3..6]: the last planned frame's substeps (0: skipped), whether a frame was skipped
// (sticky until the host replays it) and the speed it was planned for (`mpm_plan.wgsl`).
const STATUS_OVERFLOW: u32 = 0u;
const STATUS_MAX_SPEED: u32 = 1u;
const STATUS_LIVE: u32 = 2u;
const STATUS_SUBSTEPS: u32 = 3u;
const STATUS_SKIPPED: u32 = 4u;
const STATUS_PLANNED_SPEED: u32 = 5u;
const WORKGROUP: u32 = 64u;
// Largest |value / unit| a P2G term may have to become an i32 (below 2³¹ with margin for f32
// rounding); shared by the scatter and the gather.
const FIXED_LIMIT: f32 = 2147483000.0;

struct Stencil {
    base: vec3<i32>,
    fx: vec3<f32>,
    w0: vec3<f32>,
    w1: vec3<f32>,
    w2: vec3<f32>,
}

fn stencil(x: vec3<f32>, inv_dx: f32) -> Stencil {
    let xg = x * inv_dx;
    let b = floor(xg - vec3<f32>(0.5));
    let fx = xg - b;
    var s: Stencil;
    s.base = vec3<i32>(b);
    s.fx = fx;
    s.w0 = 0.5 * (vec3<f32>(1.5) - fx) * (vec3<f32>(1.5) - fx);
    s.w1 = vec3<f32>(0.75) - (fx - vec3<f32>(1.0)) * (fx - vec3<f32>(1.0));
    s.w2 = 0.5 * (fx - vec3<f32>(0.5)) * (fx - vec3<f32>(0.5));
    return s;
}

fn axis_weights(s: Stencil, o: u32) -> vec3<f32> {
    if o == 0u {
        return s.w0;
    }
    if o == 1u {
        return s.w1;
    }
    return s.w2;
}

fn weight(s: Stencil, o: vec3<u32>) -> f32 {
    return axis_weights(s, o.x).x * axis_weights(s, o.y).y * axis_weights(s, o.z).z;
}

fn node_index(ijk: vec3<i32>, n: u32) -> u32 {
    let u = vec3<u32>(ijk);
    return (u.x * n + u.y) * n + u.z;
}

// Whether the 3-node stencil of x lies on the grid (CPU twin: `stencil_inside`).
fn stencil_inside(x: vec3<f32>, inv_dx: f32, n: u32) -> bool {
    let g = x * inv_dx - vec3<f32>(0.5);
    let hi = f32(n) - 2.0;
    return all(g >= vec3<f32>(0.0)) && all(g < vec3<f32>(hi));
}

// Grid blocks of BLOCK³ nodes (CPU twin: `sim::blocks::BLOCK`): a particle belongs to the
// block of its stencil base node, clamped to the grid.
const BLOCK: u32 = 4u;

fn blocks_per_axis(n: u32) -> u32 {
    return (n + BLOCK - 1u) / BLOCK;
}

fn block_total(n: u32) -> u32 {
    let nb = blocks_per_axis(n);
    return nb * nb * nb;
}

fn block_of(x: vec3<f32>, inv_dx: f32, n: u32) -> u32 {
    let base = clamp(vec3<i32>(floor(x * inv_dx - vec3<f32>(0.5))), vec3<i32>(0), vec3<i32>(i32(n) - 1));
    let b = vec3<u32>(base) / BLOCK;
    let nb = blocks_per_axis(n);
    return (b.x * nb + b.y) * nb + b.z;
}

// The stream compaction's parameters (`mpm_compact.wgsl`, `mpm_compact_move.wgsl`): the
// particles, and the u32 words per element of the array a move pass carries; a particle with
// no destination is dropped.
struct CompactParams {
    count: u32,
    words: u32,
    pad0: u32,
    pad1: u32,
}

const NO_DEST: u32 = 0xffffffffu;
