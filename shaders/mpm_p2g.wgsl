// P2G scatter with fixed-point atomics (CPU twin: `MpmSolver::p2g_scatter` + gather).
//
// Node o of particle p receives (Hu et al. 2018, MLS-MPM eq. 29)
//   m_i  += w_o m_p
//   (mv)_i += w_o (m_p v_p + A (x_i − x_p)),  A = m_p C_p − dt V (4/dx²) τ_p,
// with x_i − x_p = (o − fx) dx. WGSL has no f32 atomics, so every term is rounded to the
// nearest multiple of its unit (`params.mass_unit`, `params.momentum_unit`) and added as an
// i32 with atomicAdd: order-independent and therefore deterministic. A term whose scaled value
// does not fit an i32, or an add that wraps, sets status[STATUS_OVERFLOW]; the host reports
// it instead of using the grid (see `sim::gpu::fixed` for the units and the error bound).

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<uniform> materials: Materials;
@group(0) @binding(2) var<storage, read> xs: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> vs: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> cs: array<mat3x3<f32>>;
@group(0) @binding(5) var<storage, read> taus: array<mat3x3<f32>>;
@group(0) @binding(6) var<storage, read> flags: array<u32>;
@group(0) @binding(7) var<storage, read_write> grid: array<atomic<i32>>;
@group(0) @binding(8) var<storage, read_write> status: array<atomic<u32>>;

fn add_fixed(i: u32, value: f32, unit: f32) {
    let scaled = value / unit;
    if !(abs(scaled) < FIXED_LIMIT) {
        atomicOr(&status[STATUS_OVERFLOW], 1u);
        return;
    }
    let d = i32(round(scaled));
    if d == 0 {
        return;
    }
    let old = atomicAdd(&grid[i], d);
    let sum = old + d;
    if (d > 0 && sum < old) || (d < 0 && sum > old) {
        atomicOr(&status[STATUS_OVERFLOW], 1u);
    }
}

@compute @workgroup_size(64)
fn p2g(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let stride = groups.x * WORKGROUP;
    for (var p = gid.x; p < params.count; p += stride) {
        let flag = flags[p];
        if (flag & FLAG_ACTIVE) == 0u {
            continue;
        }
        let mat = materials.m[flag & MATERIAL_MASK];
        let mass = mat.density * params.p_vol;
        let x = xs[p].xyz;
        let s = stencil(x, params.inv_dx);
        let a = (cs[p] * mass - taus[p] * params.stress_scale) * params.dx;
        let q0 = vs[p].xyz * mass - a * s.fx;
        for (var ox = 0u; ox < 3u; ox++) {
            for (var oy = 0u; oy < 3u; oy++) {
                for (var oz = 0u; oz < 3u; oz++) {
                    let o = vec3<u32>(ox, oy, oz);
                    let w = weight(s, o);
                    let q = w * (q0 + a * vec3<f32>(o));
                    let i = 4u * node_index(s.base + vec3<i32>(o), params.n);
                    add_fixed(i, q.x, params.momentum_unit);
                    add_fixed(i + 1u, q.y, params.momentum_unit);
                    add_fixed(i + 2u, q.z, params.momentum_unit);
                    add_fixed(i + 3u, w * mass, params.mass_unit);
                }
            }
        }
    }
}
