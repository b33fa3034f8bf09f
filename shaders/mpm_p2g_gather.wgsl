// P2G as a gather over particles binned by block, without atomics on the grid (CPU twin:
// `MpmSolver::p2g_scatter` + gather; the same sums as mpm_p2g.wgsl's scatter). The pattern is
// dimforge's slosh (and Gao et al. 2018, "GPU optimization of material point methods").
//
// One workgroup per 4³-node block β, one thread per node i of it. Node i receives the terms
//   m_i  += w_o m_p,   (mv)_i += w_o (m_p v_p + A (x_i − x_p)),  o = i − base_p ∈ {0,1,2}³
// (Hu et al. 2018, MLS-MPM eq. 29) of the particles whose stencil base is in i − {0,1,2}³,
// which are binned (mpm_bin.wgsl) in blocks β + {−1, 0}³. The workgroup walks those eight
// bins as one list, loads 64 particles at a time into workgroup memory (stencil,
// q0 = m v − A fx, A), and every thread adds the terms that reach its node: 2 + 2⌈N/64⌉
// barriers for the N particles around a block. Each term is rounded to the scatter's
// fixed-point unit and summed as an i32 (`sim::gpu::fixed`): integer sums do not depend on
// the order of the particles in a bin, so the grid equals the scatter's exactly when both
// evaluate the terms with the same f32 operations. A term that does not fit or a sum that
// wraps sets status[STATUS_OVERFLOW], as in the scatter. Every node is written (empty ones
// with zeros), so the sums need no clearing first.

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<uniform> materials: Materials;
@group(0) @binding(2) var<storage, read> xs: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> vs: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> cs: array<mat3x3<f32>>;
@group(0) @binding(5) var<storage, read> taus: array<mat3x3<f32>>;
@group(0) @binding(6) var<storage, read> flags: array<u32>;
@group(0) @binding(7) var<storage, read_write> grid: array<i32>;
@group(0) @binding(8) var<storage, read_write> status: array<atomic<u32>>;
@group(0) @binding(9) var<storage, read> bins: array<u32>;

struct Loaded {
    base: vec3<i32>,
    mass: f32,
    w0: vec3<f32>,
    w1: vec3<f32>,
    w2: vec3<f32>,
    q0: vec3<f32>,
    a: mat3x3<f32>,
}

var<workgroup> chunk: array<Loaded, WORKGROUP>;
// The eight source bins of the block: (start, end) in the sorted list, (0, 0) off the grid.
var<workgroup> sources: array<vec2<u32>, 8>;

// Adds round(value / unit) to *sum; false when the term does not fit or the sum wraps.
fn add_fixed(sum: ptr<function, i32>, value: f32, unit: f32) -> bool {
    let scaled = value / unit;
    if !(abs(scaled) < FIXED_LIMIT) {
        return false;
    }
    let d = i32(round(scaled));
    let old = *sum;
    *sum = old + d;
    return !((d > 0 && *sum < old) || (d < 0 && *sum > old));
}

fn load(p: u32) -> Loaded {
    let mat = materials.m[flags[p] & MATERIAL_MASK];
    let mass = mat.density * params.p_vol;
    let s = stencil(xs[p].xyz, params.inv_dx);
    let a = (cs[p] * mass - taus[p] * params.stress_scale) * params.dx;
    var l: Loaded;
    l.base = s.base;
    l.mass = mass;
    l.w0 = s.w0;
    l.w1 = s.w1;
    l.w2 = s.w2;
    l.q0 = vs[p].xyz * mass - a * s.fx;
    l.a = a;
    return l;
}

fn loaded_weight(l: Loaded, o: vec3<u32>) -> f32 {
    var s: Stencil;
    s.w0 = l.w0;
    s.w1 = l.w1;
    s.w2 = l.w2;
    return weight(s, o);
}

@compute @workgroup_size(64)
fn p2g_gather(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) t: u32,
) {
    let n = params.n;
    let nb = blocks_per_axis(n);
    let blocks = nb * nb * nb;
    let first = blocks + 1u;
    for (var b = wg.x; b < blocks; b += groups.x) {
        let bijk = vec3<u32>(b / (nb * nb), (b / nb) % nb, b % nb);
        let node = vec3<i32>(bijk * BLOCK + vec3<u32>(t / 16u, (t / 4u) % 4u, t % 4u));
        if t < 8u {
            let neighbour = vec3<i32>(bijk) - vec3<i32>(i32((t >> 2u) & 1u), i32((t >> 1u) & 1u), i32(t & 1u));
            var range = vec2<u32>(0u);
            if all(neighbour >= vec3<i32>(0)) {
                let src = (u32(neighbour.x) * nb + u32(neighbour.y)) * nb + u32(neighbour.z);
                range = vec2<u32>(bins[src], bins[src + 1u]);
            }
            sources[t] = range;
        }
        // One barrier for the eight ranges; the chunks then walk them as one list.
        let ranges = workgroupUniformLoad(&sources);
        var total = 0u;
        for (var d = 0u; d < 8u; d++) {
            total += ranges[d].y - ranges[d].x;
        }
        var qx = 0i;
        var qy = 0i;
        var qz = 0i;
        var m = 0i;
        var fits = true;
        for (var start = 0u; start < total; start += WORKGROUP) {
            // Entry k of the concatenated list: find its bin.
            var k = start + t;
            if k < total {
                for (var d = 0u; d < 8u; d++) {
                    let len = ranges[d].y - ranges[d].x;
                    if k < len {
                        chunk[t] = load(bins[first + ranges[d].x + k]);
                        break;
                    }
                    k -= len;
                }
            }
            workgroupBarrier();
            let len = min(WORKGROUP, total - start);
            for (var j = 0u; j < len; j++) {
                let l = chunk[j];
                let oi = node - l.base;
                if all(oi >= vec3<i32>(0)) && all(oi <= vec3<i32>(2)) {
                    let o = vec3<u32>(oi);
                    let w = loaded_weight(l, o);
                    let q = w * (l.q0 + l.a * vec3<f32>(o));
                    fits = add_fixed(&qx, q.x, params.momentum_unit) && fits;
                    fits = add_fixed(&qy, q.y, params.momentum_unit) && fits;
                    fits = add_fixed(&qz, q.z, params.momentum_unit) && fits;
                    fits = add_fixed(&m, w * l.mass, params.mass_unit) && fits;
                }
            }
            workgroupBarrier();
        }
        if all(node < vec3<i32>(i32(n))) {
            let i = 4u * node_index(node, n);
            grid[i] = qx;
            grid[i + 1u] = qy;
            grid[i + 2u] = qz;
            grid[i + 3u] = m;
        }
        if !fits {
            atomicOr(&status[STATUS_OVERFLOW], 1u);
        }
        // Nobody rewrites `sources` before every thread has read it.
        workgroupBarrier();
    }
}
