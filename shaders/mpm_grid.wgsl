// Grid update (CPU twin: `sim::grid::update_node`): per node with mass m = m_P2G + m_static,
//   v = (mv)/m + dt g,
// then the sticky ground plane (nodes with j·dx < ground get v = 0) and the open box's
// separating walls (outward components zeroed within BOUNDARY_CELLS of a face). The node's
// static mass is kept in w, for G2P's contact test of the dispersed phase. The node's P2G
// sums are zeroed once read, so the next substep's P2G scatters into a clear grid without a
// clear pass of its own (and a recorded substep that does not run costs no clear).

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> grid: array<i32>;
@group(0) @binding(2) var<storage, read> static_mass: array<f32>;
@group(0) @binding(3) var<storage, read_write> grid_v: array<vec4<f32>>;

const BOUNDARY_CELLS: u32 = 3u;

@compute @workgroup_size(64)
fn grid_update(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let n = params.n;
    let total = n * n * n;
    let stride = groups.x * WORKGROUP;
    for (var i = gid.x; i < total; i += stride) {
        let sm = static_mass[i];
        let sums = vec4<i32>(grid[4u * i], grid[4u * i + 1u], grid[4u * i + 2u], grid[4u * i + 3u]);
        grid[4u * i] = 0;
        grid[4u * i + 1u] = 0;
        grid[4u * i + 2u] = 0;
        grid[4u * i + 3u] = 0;
        let m = f32(sums.w) * params.mass_unit + sm;
        if m <= 0.0 {
            grid_v[i] = vec4<f32>(0.0, 0.0, 0.0, sm);
            continue;
        }
        let momentum = vec3<f32>(f32(sums.x), f32(sums.y), f32(sums.z)) * params.momentum_unit;
        var v = momentum / m + params.dt * params.gravity.xyz;
        let ijk = vec3<u32>(i / (n * n), (i / n) % n, i % n);
        let ground = params.gravity.w;
        if ground > NO_GROUND && f32(ijk.y) * params.dx < ground {
            v = vec3<f32>(0.0);
        }
        if params.walls != 0u {
            for (var axis = 0u; axis < 3u; axis++) {
                if (ijk[axis] < BOUNDARY_CELLS && v[axis] < 0.0) || (ijk[axis] > n - BOUNDARY_CELLS && v[axis] > 0.0) {
                    v[axis] = 0.0;
                }
            }
        }
        grid_v[i] = vec4<f32>(v, sm);
    }
}
