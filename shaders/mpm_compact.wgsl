//! Stream compaction of the live particles (CPU twin: `MpmSolver::remove_inactive`, which
//! keeps the active particles in index order): a stable prefix-sum compaction in three
//! passes (Blelloch 1990, *Prefix sums and their applications*; Harris, Sengupta & Owens,
//! GPU Gems 3 ch. 39), then one move per particle array.
//!
//! With `a_i = 1` for an active particle (FLAG_ACTIVE in its flags word), 0 otherwise:
//! 1. `compact_count`: block b of SCAN_BLOCK particles writes `s_b = Σ_{i ∈ b} a_i`;
//! 2. `compact_scan`: one workgroup turns `s` into exclusive prefixes `S_b = Σ_{c < b} s_c` and
//!    writes the total (the new particle count) to `status[STATUS_LIVE]`;
//! 3. `compact_place`: particle i of block b gets `dest_i = S_b + Σ_{j ∈ b, j < i} a_j`, the
//!    in-block part by a Hillis–Steele scan in workgroup memory, or NO_DEST when inactive;
//! 4. `compact_move` (per array, `words` u32 per element): `dst[dest_i] = src[i]`;
//! 5. `compact_clear_tail`: the flags of the slots the survivors left, `[live, count)`, are
//!    zeroed, so every slot past the live particles is inactive (and not `FLAG_LEFT`): a
//!    frame may then run over more slots than are live (frames recorded before the last one's
//!    count is known, `effects::simulation::gpu`), the slots beyond being no particle.
//!
//! `dest` is increasing over the active particles, so their order is kept: the same order as
//! the CPU's `retain`, which is what lets a GPU run be compared particle by particle.

const SCAN_BLOCK: u32 = 256u;

@group(0) @binding(0) var<uniform> cp: CompactParams;
@group(0) @binding(1) var<storage, read_write> flags: array<u32>;
@group(0) @binding(2) var<storage, read_write> block_sums: array<u32>;
@group(0) @binding(3) var<storage, read_write> dest: array<u32>;
@group(0) @binding(4) var<storage, read_write> status: array<u32>;

var<workgroup> scratch: array<u32, SCAN_BLOCK>;

fn alive(i: u32) -> u32 {
    if i < cp.count && (flags[i] & FLAG_ACTIVE) != 0u {
        return 1u;
    }
    return 0u;
}

/// Inclusive Hillis–Steele scan of `scratch` (every thread of the workgroup calls it).
fn scan_scratch(t: u32) {
    for (var offset = 1u; offset < SCAN_BLOCK; offset <<= 1u) {
        workgroupBarrier();
        var add = 0u;
        if t >= offset {
            add = scratch[t - offset];
        }
        workgroupBarrier();
        scratch[t] += add;
    }
    workgroupBarrier();
}

@compute @workgroup_size(256)
fn compact_count(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let t = lid.x;
    scratch[t] = alive(wg.x * SCAN_BLOCK + t);
    scan_scratch(t);
    if t == SCAN_BLOCK - 1u {
        block_sums[wg.x] = scratch[t];
    }
}

@compute @workgroup_size(256)
fn compact_scan(@builtin(local_invocation_id) lid: vec3<u32>) {
    let t = lid.x;
    let blocks = (cp.count + SCAN_BLOCK - 1u) / SCAN_BLOCK;
    // Each thread owns a contiguous run of `per` block sums.
    let per = (blocks + SCAN_BLOCK - 1u) / SCAN_BLOCK;
    let first = min(t * per, blocks);
    let last = min(first + per, blocks);
    var own = 0u;
    for (var b = first; b < last; b++) {
        own += block_sums[b];
    }
    scratch[t] = own;
    scan_scratch(t);
    var running = scratch[t] - own;
    for (var b = first; b < last; b++) {
        let s = block_sums[b];
        block_sums[b] = running;
        running += s;
    }
    if t == SCAN_BLOCK - 1u {
        status[STATUS_LIVE] = scratch[t];
    }
}

@compute @workgroup_size(256)
fn compact_place(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let t = lid.x;
    let i = wg.x * SCAN_BLOCK + t;
    let a = alive(i);
    scratch[t] = a;
    scan_scratch(t);
    if i < cp.count {
        if a == 1u {
            dest[i] = block_sums[wg.x] + scratch[t] - 1u;
        } else {
            dest[i] = NO_DEST;
        }
    }
}

@compute @workgroup_size(256)
fn compact_clear_tail(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let live = status[STATUS_LIVE];
    let stride = groups.x * SCAN_BLOCK;
    for (var i = live + gid.x; i < cp.count; i += stride) {
        flags[i] = 0u;
    }
}
