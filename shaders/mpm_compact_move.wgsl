//! The move pass of the stream compaction (`mpm_compact.wgsl`, whose notes give the method):
//! element i of an array of `words` u32 each goes to slot `dest_i`, or nowhere when
//! `dest_i = NO_DEST` (prefixed with `mpm_common.wgsl`). CPU twin:
//! `sim::particles::Particles::retain`.

@group(0) @binding(0) var<uniform> cp: CompactParams;
@group(0) @binding(1) var<storage, read> dest: array<u32>;
@group(0) @binding(2) var<storage, read> src: array<u32>;
@group(0) @binding(3) var<storage, read_write> dst: array<u32>;

@compute @workgroup_size(64)
fn compact_move(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let stride = groups.x * WORKGROUP;
    for (var i = gid.x; i < cp.count; i += stride) {
        let d = dest[i];
        if d == NO_DEST {
            continue;
        }
        for (var k = 0u; k < cp.words; k++) {
            dst[d * cp.words + k] = src[i * cp.words + k];
        }
    }
}
