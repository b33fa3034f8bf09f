// Binning the particles by grid block for the P2G gather (mpm_p2g_gather.wgsl): a counting
// sort of the active particles by block, redone every substep (CPU twin: `sim::blocks`'
// binning, which orders the CPU's scatter the same way; slosh and Ziran bin likewise).
//
// A particle whose stencil base node is b (`stencil`, clamped to the grid) belongs to block
// ⌊b / 4⌋ per axis, of the n_b³ blocks, n_b = ⌈n / 4⌉. With c_β the particles of block β:
//   bin_count   c_β = #{p active : block(p) = β}              (atomic counters)
//   bin_scan    s_β = Σ_{γ<β} c_γ,  s_{n_b³} = Σ c,  c := 0     (one workgroup: a serial scan
//               per thread over ⌈n_b³/256⌉ blocks, then a Hillis–Steele scan of the 256
//               partial sums; Blelloch 1990, Harris et al. 2007 "Parallel prefix sum")
//   bin_place   sorted[s_β + (c_β++)] = p                       (atomic cursor)
// `bins` holds s (n_b³ + 1 words) and then the sorted particle indices. The order inside a
// block depends on thread timing; the gather's integer sums do not (see its notes).

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> xs: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> flags: array<u32>;
@group(0) @binding(3) var<storage, read_write> counts: array<atomic<u32>>;
@group(0) @binding(4) var<storage, read_write> bins: array<u32>;

const SCAN_THREADS: u32 = 256u;

var<workgroup> partial: array<u32, SCAN_THREADS>;

@compute @workgroup_size(64)
fn bin_count(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let stride = groups.x * WORKGROUP;
    for (var p = gid.x; p < params.count; p += stride) {
        if (flags[p] & FLAG_ACTIVE) != 0u {
            atomicAdd(&counts[block_of(xs[p].xyz, params.inv_dx, params.n)], 1u);
        }
    }
}

@compute @workgroup_size(256)
fn bin_scan(@builtin(local_invocation_index) t: u32) {
    let blocks = block_total(params.n);
    let per = (blocks + SCAN_THREADS - 1u) / SCAN_THREADS;
    let lo = min(t * per, blocks);
    let hi = min(lo + per, blocks);
    var sum = 0u;
    for (var b = lo; b < hi; b++) {
        sum += atomicLoad(&counts[b]);
    }
    partial[t] = sum;
    workgroupBarrier();
    for (var offset = 1u; offset < SCAN_THREADS; offset <<= 1u) {
        var add = 0u;
        if t >= offset {
            add = partial[t - offset];
        }
        workgroupBarrier();
        partial[t] += add;
        workgroupBarrier();
    }
    var run = partial[t] - sum;
    for (var b = lo; b < hi; b++) {
        let c = atomicLoad(&counts[b]);
        bins[b] = run;
        run += c;
        atomicStore(&counts[b], 0u);
    }
    if t == SCAN_THREADS - 1u {
        bins[blocks] = partial[t];
    }
}

@compute @workgroup_size(64)
fn bin_place(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let stride = groups.x * WORKGROUP;
    let first = block_total(params.n) + 1u;
    for (var p = gid.x; p < params.count; p += stride) {
        if (flags[p] & FLAG_ACTIVE) != 0u {
            let b = block_of(xs[p].xyz, params.inv_dx, params.n);
            bins[first + bins[b] + atomicAdd(&counts[b], 1u)] = p;
        }
    }
}
