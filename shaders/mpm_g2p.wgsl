// G2P and the constitutive update (CPU twins: `MpmSolver::g2p_gather`, `g2p_constitutive`,
// `sim::constitutive`, `sim::svd`).
//
// Gather (Hu et al. 2018): v_p = Σ w v_i, C_p = (4/dx²) Σ w v_i (x_i − x_p)ᵀ, x_p += dt v_p,
// F_trial = (I + dt C_p) F_p. A particle whose stencil leaves the grid is flagged LEFT and
// deactivated. Then, as on the CPU: an airborne particle of the dispersed phase (no static
// mass at its nearest node, more than `contact_cells` above the ground) gets F = I, τ = 0;
// otherwise snow (fixed-corotated + Stomakhin plasticity and hardening), water (J only) or
// sand (Drucker–Prager in Hencky strain) projects F_trial and writes τ for the next P2G.
//
// The SVD F = U Σ Vᵀ (conventions of `sim::svd`: det U = det V = 1, σ₀ ≥ σ₁ ≥ |σ₂|, the sign
// of det F on σ₂) solves FᵀF = V Σ² Vᵀ by cyclic Jacobi rotations (Golub & Van Loan §8.5) in
// f32 — the CPU uses f64 — and builds U column by column from F V.

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<uniform> materials: Materials;
@group(0) @binding(2) var<storage, read_write> xs: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> vs: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> cs: array<mat3x3<f32>>;
@group(0) @binding(5) var<storage, read_write> fs: array<mat3x3<f32>>;
@group(0) @binding(6) var<storage, read_write> taus: array<mat3x3<f32>>;
@group(0) @binding(7) var<storage, read_write> flags: array<u32>;
@group(0) @binding(8) var<storage, read> grid_v: array<vec4<f32>>;
@group(0) @binding(9) var<storage, read_write> status: array<atomic<u32>>;

// Snow's plastic volume ratio clamp (CPU: `constitutive::JP_MIN`, `JP_MAX`).
const JP_MIN: f32 = 0.9;
const JP_MAX: f32 = 20.0;
// Sand: smallest |σ| whose logarithm is taken, and the guard on ‖ε̂‖ (CPU constants).
const SAND_MIN_SIGMA: f32 = 1.0e-4;
const SAND_NORM_EPS: f32 = 1.0e-20;
// Jacobi sweeps at most, and the relative off-diagonal mass that counts as diagonal in f32.
const MAX_SWEEPS: u32 = 12u;
const OFF_DIAGONAL_TOLERANCE: f32 = 1.0e-14;
// A singular value below this fraction of σ₀ counts as zero when building U.
const RANK_TOLERANCE: f32 = 1.0e-6;

struct Svd {
    u: mat3x3<f32>,
    sigma: vec3<f32>,
    v: mat3x3<f32>,
}

const IDENTITY: mat3x3<f32> = mat3x3<f32>(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);

// One Jacobi rotation zeroing a[p][q] of the symmetric a; v accumulates the rotations.
fn rotate(a: ptr<function, mat3x3<f32>>, v: ptr<function, mat3x3<f32>>, p: u32, q: u32) {
    let apq = (*a)[q][p];
    if apq == 0.0 {
        return;
    }
    let theta = ((*a)[q][q] - (*a)[p][p]) / (2.0 * apq);
    let sgn = select(1.0, -1.0, theta < 0.0);
    let t = sgn / (abs(theta) + sqrt(theta * theta + 1.0));
    let c = inverseSqrt(t * t + 1.0);
    let s = t * c;
    var j = IDENTITY;
    j[p][p] = c;
    j[q][q] = c;
    j[q][p] = s;
    j[p][q] = -s;
    *a = transpose(j) * (*a) * j;
    *v = (*v) * j;
}

// Any unit vector perpendicular to the unit vector u.
fn perpendicular(u: vec3<f32>) -> vec3<f32> {
    let other = select(vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), abs(u.x) > 0.9);
    return normalize(cross(u, other));
}

fn svd3(f: mat3x3<f32>) -> Svd {
    var a = transpose(f) * f;
    var v = IDENTITY;
    let norm2 = dot(a[0], a[0]) + dot(a[1], a[1]) + dot(a[2], a[2]);
    for (var sweep = 0u; sweep < MAX_SWEEPS; sweep++) {
        let off = a[1][0] * a[1][0] + a[2][0] * a[2][0] + a[2][1] * a[2][1];
        if !(off > OFF_DIAGONAL_TOLERANCE * norm2) {
            break;
        }
        rotate(&a, &v, 0u, 1u);
        rotate(&a, &v, 0u, 2u);
        rotate(&a, &v, 1u, 2u);
    }
    // Sort by decreasing eigenvalue, then make V a rotation.
    var lambda = vec3<f32>(a[0][0], a[1][1], a[2][2]);
    for (var step = 0u; step < 3u; step++) {
        let i = select(0u, 1u, step == 1u);
        let j = i + 1u;
        if lambda[i] < lambda[j] {
            let l = lambda[i];
            lambda[i] = lambda[j];
            lambda[j] = l;
            let col = v[i];
            v[i] = v[j];
            v[j] = col;
        }
    }
    if determinant(v) < 0.0 {
        v[2] = -v[2];
    }
    let fv0 = f * v[0];
    let fv1 = f * v[1];
    let fv2 = f * v[2];
    let s0 = length(fv0);
    let scale = max(sqrt(max(lambda.x, 0.0)), s0);
    var u0 = vec3<f32>(1.0, 0.0, 0.0);
    if s0 > RANK_TOLERANCE * scale && scale > 0.0 {
        u0 = fv0 / s0;
    }
    let r1 = fv1 - u0 * dot(u0, fv1);
    let l1 = length(r1);
    var u1 = perpendicular(u0);
    if l1 > RANK_TOLERANCE * scale && scale > 0.0 {
        u1 = r1 / l1;
    }
    let u2 = cross(u0, u1);
    var out: Svd;
    out.u = mat3x3<f32>(u0, u1, u2);
    out.sigma = vec3<f32>(dot(u0, fv0), dot(u1, fv1), dot(u2, fv2));
    out.v = v;
    return out;
}

// U diag(d) Uᵀ.
fn rotate_diagonal(u: mat3x3<f32>, d: vec3<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(u[0] * d.x, u[1] * d.y, u[2] * d.z) * transpose(u);
}

fn compose(s: Svd, sigma: vec3<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(s.u[0] * sigma.x, s.u[1] * sigma.y, s.u[2] * sigma.z) * transpose(s.v);
}

fn diagonal(d: f32) -> mat3x3<f32> {
    return mat3x3<f32>(d, 0.0, 0.0, 0.0, d, 0.0, 0.0, 0.0, d);
}

struct Elastic {
    f: mat3x3<f32>,
    jp: f32,
    tau: mat3x3<f32>,
}

fn snow(m: Material, f_trial: mat3x3<f32>, jp_in: f32) -> Elastic {
    let s = svd3(f_trial);
    let h = exp(m.hardening * (1.0 - jp_in));
    let mu = m.mu0 * h;
    let lambda = m.lambda0 * h;
    let clamped = clamp(s.sigma, vec3<f32>(1.0 - m.critical_compression), vec3<f32>(1.0 + m.critical_stretch));
    let ratio = s.sigma / clamped;
    var e: Elastic;
    e.jp = clamp(jp_in * ratio.x * ratio.y * ratio.z, JP_MIN, JP_MAX);
    let j = clamped.x * clamped.y * clamped.z;
    e.f = compose(s, clamped);
    e.tau = rotate_diagonal(s.u, 2.0 * mu * (clamped - vec3<f32>(1.0)) * clamped) + diagonal(lambda * j * (j - 1.0));
    return e;
}

fn water(m: Material, f_trial: mat3x3<f32>) -> Elastic {
    let j = determinant(f_trial);
    var e: Elastic;
    e.f = mat3x3<f32>(j, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
    e.jp = j;
    e.tau = diagonal(m.lambda0 * j * (j - 1.0));
    return e;
}

fn sand(m: Material, f_trial: mat3x3<f32>, jp_in: f32) -> Elastic {
    let s = svd3(f_trial);
    let clamped = max(abs(s.sigma), vec3<f32>(SAND_MIN_SIGMA));
    let eps0 = log(clamped);
    let tr0 = eps0.x + eps0.y + eps0.z + jp_in;
    let hat = eps0 - vec3<f32>(tr0 / 3.0);
    let norm = length(hat) + SAND_NORM_EPS;
    var sigma = vec3<f32>(1.0);
    var jp = tr0;
    if tr0 < 0.0 {
        let delta_gamma = norm + (3.0 * m.lambda0 + 2.0 * m.mu0) / (2.0 * m.mu0) * tr0 * m.alpha;
        sigma = exp(eps0 - (max(delta_gamma, 0.0) / norm) * hat);
        jp = 0.0;
    }
    var e: Elastic;
    e.f = compose(s, sigma);
    e.jp = jp;
    let eps = log(sigma);
    let tr = eps.x + eps.y + eps.z;
    e.tau = rotate_diagonal(s.u, 2.0 * m.mu0 * eps + vec3<f32>(m.lambda0 * tr));
    return e;
}

fn airborne(x: vec3<f32>) -> bool {
    if params.dispersed == 0u {
        return false;
    }
    let r = round(x * params.inv_dx);
    let last = f32(params.n) - 1.0;
    var static_m = 0.0;
    if all(r >= vec3<f32>(0.0)) && all(r <= vec3<f32>(last)) {
        static_m = grid_v[node_index(vec3<i32>(r), params.n)].w;
    }
    let ground = params.gravity.w;
    let above = ground <= NO_GROUND || x.y - ground > params.contact_cells * params.dx;
    return static_m == 0.0 && above;
}

@compute @workgroup_size(64)
fn g2p(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let stride = groups.x * WORKGROUP;
    for (var p = gid.x; p < params.count; p += stride) {
        let flag = flags[p];
        if (flag & FLAG_ACTIVE) == 0u {
            continue;
        }
        let x0 = xs[p];
        let s = stencil(x0.xyz, params.inv_dx);
        var vp = vec3<f32>(0.0);
        var b = mat3x3<f32>(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0));
        for (var ox = 0u; ox < 3u; ox++) {
            for (var oy = 0u; oy < 3u; oy++) {
                for (var oz = 0u; oz < 3u; oz++) {
                    let o = vec3<u32>(ox, oy, oz);
                    let w = weight(s, o);
                    let vi = grid_v[node_index(s.base + vec3<i32>(o), params.n)].xyz;
                    let d = vec3<f32>(o) - s.fx;
                    vp += w * vi;
                    b += mat3x3<f32>(vi * (w * d.x), vi * (w * d.y), vi * (w * d.z));
                }
            }
        }
        let c = b * (4.0 * params.inv_dx);
        let x = x0.xyz + params.dt * vp;
        let f_trial = (IDENTITY + params.dt * c) * fs[p];
        vs[p] = vec4<f32>(vp, 0.0);
        cs[p] = c;
        let m = materials.m[flag & MATERIAL_MASK];
        var e: Elastic;
        e.jp = x0.w;
        if airborne(x) {
            e.f = IDENTITY;
            e.tau = mat3x3<f32>(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0));
        } else if m.kind == KIND_SNOW {
            e = snow(m, f_trial, x0.w);
        } else if m.kind == KIND_WATER {
            e = water(m, f_trial);
        } else if m.kind == KIND_SAND {
            e = sand(m, f_trial, x0.w);
        } else {
            e.f = IDENTITY;
            e.tau = mat3x3<f32>(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0));
        }
        xs[p] = vec4<f32>(x, e.jp);
        fs[p] = e.f;
        taus[p] = e.tau;
        if !stencil_inside(x, params.inv_dx, params.n) {
            flags[p] = (flag & ~FLAG_ACTIVE) | FLAG_LEFT;
        }
    }
}

// The frame's largest signal speed max(c(h(Jp)), |v|) over active particles, into
// status[STATUS_MAX_SPEED] as f32 bits (non-negative floats order like their bits). CPU twin:
// `MpmSolver::cfl_dt`.
@compute @workgroup_size(64)
fn max_speed(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let stride = groups.x * WORKGROUP;
    for (var p = gid.x; p < params.count; p += stride) {
        let flag = flags[p];
        if (flag & FLAG_ACTIVE) == 0u {
            continue;
        }
        let m = materials.m[flag & MATERIAL_MASK];
        var h = 1.0;
        if m.kind == KIND_SNOW {
            h = exp(m.hardening * (1.0 - xs[p].w));
        }
        var mu = m.mu0;
        if m.kind == KIND_WATER || m.kind > KIND_SAND {
            mu = 0.0;
        }
        let c = sqrt((m.lambda0 + 2.0 * mu) * h / m.density);
        let speed = max(c, length(vs[p].xyz));
        atomicMax(&status[STATUS_MAX_SPEED], bitcast<u32>(speed));
    }
}

// Test entry: the SVD of fs[p] into cs[p] (U), taus[p] (V) and vs[p].xyz (σ).
@compute @workgroup_size(64)
fn svd_check(@builtin(global_invocation_id) gid: vec3<u32>) {
    let p = gid.x;
    if p >= params.count {
        return;
    }
    let s = svd3(fs[p]);
    cs[p] = s.u;
    taus[p] = s.v;
    vs[p] = vec4<f32>(s.sigma, 0.0);
}
