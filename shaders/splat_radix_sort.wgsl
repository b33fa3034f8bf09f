//! Stable LSD radix sort of (u32 key, u32 value) pairs, 4 bits per pass (Satish, Harris &
//! Garland 2009, "Designing efficient sorting algorithms for manycore GPUs", §4: per-block
//! digit histograms, a global exclusive scan in digit-major order, then a stable scatter).
//!
//! Each pass over `count` pairs, in blocks of `BLOCK` = 256 (one element per thread):
//!
//! - `histogram`: block b counts its digits d = (key >> shift) & 15 and writes
//!   `hist[d · num_blocks + b]`.
//! - `scan`: one workgroup turns `hist` into its exclusive prefix sum, so `hist[d · nb + b]` is
//!   where block b's first element with digit d goes. Digit-major order keeps the sort stable:
//!   all smaller digits first, then the same digit from earlier blocks.
//! - `scatter`: an element goes to `hist[d · nb + b]` plus its rank, the number of the block's
//!   earlier elements with the same digit. The block is cut into 16 segments of 16; thread
//!   (d, s) counts digit d in segment s, one thread per digit turns those 16 counts into an
//!   exclusive scan, and each element adds the matches before it in its own segment. Three
//!   barriers and ≤ 48 shared-memory reads per thread (a Hillis–Steele scan needed 16
//!   barriers, which dominated on CPU Vulkan drivers).
//!
//! Eight passes (shift 0, 4, …, 28) sort the full 32-bit key; they ping-pong between two
//! buffer pairs and end in the one they started from.

struct Params {
    count: u32,
    shift: u32,
    num_blocks: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> keys_in: array<u32>;
@group(0) @binding(2) var<storage, read> values_in: array<u32>;
@group(0) @binding(3) var<storage, read_write> keys_out: array<u32>;
@group(0) @binding(4) var<storage, read_write> values_out: array<u32>;
@group(0) @binding(5) var<storage, read_write> hist: array<u32>;

const BLOCK: u32 = 256u;
const DIGITS: u32 = 16u;
const DIGIT_MASK: u32 = 15u;
// Elements each scan thread owns per chunk.
const SCAN_ITEMS: u32 = 4u;
// The scatter ranks a block as 16 segments of 16 elements: BLOCK = DIGITS · SEGMENT, so each
// of the 256 threads owns one (digit, segment) pair.
const SEGMENT: u32 = 16u;

var<workgroup> digit_counts: array<atomic<u32>, 16>;
var<workgroup> sums: array<u32, 256>;
var<workgroup> digits: array<u32, 256>;
var<workgroup> segment_counts: array<u32, 256>;

fn block_index(wid: vec3<u32>, groups: vec3<u32>) -> u32 {
    return wid.x + wid.y * groups.x;
}

@compute @workgroup_size(256)
fn histogram(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
) {
    let block = block_index(wid, groups);
    if block >= params.num_blocks {
        return;
    }
    if lid < DIGITS {
        atomicStore(&digit_counts[lid], 0u);
    }
    workgroupBarrier();
    let i = block * BLOCK + lid;
    if i < params.count {
        atomicAdd(&digit_counts[(keys_in[i] >> params.shift) & DIGIT_MASK], 1u);
    }
    workgroupBarrier();
    if lid < DIGITS {
        hist[lid * params.num_blocks + block] = atomicLoad(&digit_counts[lid]);
    }
}

@compute @workgroup_size(256)
fn scan(@builtin(local_invocation_index) lid: u32) {
    let total = params.num_blocks * DIGITS;
    var carry = 0u;
    for (var base = 0u; base < total; base += BLOCK * SCAN_ITEMS) {
        let first = base + lid * SCAN_ITEMS;
        var v = array<u32, 4>(0u, 0u, 0u, 0u);
        var own = 0u;
        for (var k = 0u; k < SCAN_ITEMS; k++) {
            if first + k < total {
                v[k] = hist[first + k];
            }
            own += v[k];
        }
        // Inclusive Hillis–Steele scan of the per-thread sums.
        sums[lid] = own;
        workgroupBarrier();
        for (var offset = 1u; offset < BLOCK; offset <<= 1u) {
            var add = 0u;
            if lid >= offset {
                add = sums[lid - offset];
            }
            workgroupBarrier();
            sums[lid] += add;
            workgroupBarrier();
        }
        var running = carry + sums[lid] - own;
        for (var k = 0u; k < SCAN_ITEMS; k++) {
            if first + k < total {
                hist[first + k] = running;
            }
            running += v[k];
        }
        carry += sums[BLOCK - 1u];
        workgroupBarrier();
    }
}

@compute @workgroup_size(256)
fn scatter(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
) {
    let block = block_index(wid, groups);
    if block >= params.num_blocks {
        return;
    }
    let i = block * BLOCK + lid;
    let valid = i < params.count;
    var key = 0u;
    var value = 0u;
    // Out-of-range threads get digit 16, which matches no real digit.
    var digit = DIGITS;
    if valid {
        key = keys_in[i];
        value = values_in[i];
        digit = (key >> params.shift) & DIGIT_MASK;
    }
    digits[lid] = digit;
    workgroupBarrier();

    // Thread (d, s) = (lid / 16, lid % 16) counts digit d in segment s (elements 16s .. 16s + 15).
    let d = lid / SEGMENT;
    let s = lid % SEGMENT;
    var count = 0u;
    for (var k = 0u; k < SEGMENT; k++) {
        count += select(0u, 1u, digits[s * SEGMENT + k] == d);
    }
    segment_counts[lid] = count;
    workgroupBarrier();
    // Exclusive scan over the 16 segments of each digit.
    if s == 0u {
        var running = 0u;
        for (var k = 0u; k < SEGMENT; k++) {
            let c = segment_counts[d * SEGMENT + k];
            segment_counts[d * SEGMENT + k] = running;
            running += c;
        }
    }
    workgroupBarrier();

    if valid {
        // Rank = same-digit elements in earlier segments + earlier in this element's segment.
        let own_segment = lid / SEGMENT;
        var rank = segment_counts[digit * SEGMENT + own_segment];
        for (var k = own_segment * SEGMENT; k < lid; k++) {
            rank += select(0u, 1u, digits[k] == digit);
        }
        let dst = hist[digit * params.num_blocks + block] + rank;
        keys_out[dst] = key;
        values_out[dst] = value;
    }
}
