//! A frame's substeps chosen on the GPU, where the signal speed is (prefixed with
//! `mpm_common.wgsl`). CPU twin: `sim::solver::substeps_for` with `cfl_dt_for`, through the
//! table `sim::gpu::plan::SubstepTable` builds with them.
//!
//! The CPU rule is k(s) = max(⌈frame_dt / (CFL · dx / s)⌉, ⌊frame_dt / (0.02 dx)⌋ + 1) for the
//! largest signal speed s. It is monotone in s, so the CPU tabulates, for each k up to the
//! substeps the frame's encoder recorded (K), the largest f32 speed s_k with k(s) ≤ k, found by
//! bisection on the f32 bits with the CPU's own function, and the substep length
//! `frame_dt / k` with its stress factor. The kernel compares bits (non-negative f32 order like
//! their bits, and a NaN's bits lie above +∞'s), so it picks exactly the CPU's k with no float
//! arithmetic of its own: k = the smallest j ≥ k(0) with s ≤ s_j.
//!
//! s = max(status[STATUS_MAX_SPEED], the new batch's speed from the uniform). Substep i of the
//! K recorded runs its kernels from indirect arguments set here to its groups when i < k and
//! to zero otherwise. When k > K (or a frame before it in the queue already stopped, the
//! sticky `status[STATUS_SKIPPED]`) the frame is **skipped**: every argument zero, nothing
//! moves, and the host replays it with enough substeps recorded, knowing s from
//! `status[STATUS_PLANNED_SPEED]`.

struct FramePlan {
    // f32 bits of the largest signal speed of the particles emitted since the last reduction.
    emitted_speed: u32,
    // Substeps the encoder recorded (K); the table has entries 0 ..= K at least.
    recorded: u32,
    // k(0): the reference count, the fewest substeps of any frame.
    reference: u32,
    pad: u32,
    // Groups of one substep's dispatches: particles, grid nodes, one, grid blocks.
    substep: vec4<u32>,
    // Groups of the caller's FRAME_ARGS dispatches that run only when the frame is not
    // skipped (in whole vec4s).
    frame: array<vec4<u32>, 2>,
}

@group(0) @binding(0) var<uniform> plan: FramePlan;
// Entry k: (s_k bits, dt bits, stress-factor bits, 0).
@group(0) @binding(1) var<storage, read> table: array<vec4<u32>>;
@group(0) @binding(2) var<storage, read_write> status: array<u32>;
// The chosen substep's (dt, stress factor) bits, copied into the parameters after this pass.
@group(0) @binding(3) var<storage, read_write> planned: array<u32>;
// Indirect arguments (x, 1, 1): FRAME_ARGS for the caller's dispatches, then four a substep.
@group(0) @binding(4) var<storage, read_write> args: array<u32>;

const FRAME_ARGS: u32 = 5u;

fn set_args(slot: u32, groups: u32) {
    args[3u * slot] = groups;
    args[3u * slot + 1u] = 1u;
    args[3u * slot + 2u] = 1u;
}

@compute @workgroup_size(1)
fn plan_frame() {
    let speed = max(status[STATUS_MAX_SPEED], plan.emitted_speed);
    status[STATUS_PLANNED_SPEED] = speed;
    var k = 0u;
    if status[STATUS_SKIPPED] == 0u {
        for (var j = plan.reference; j <= plan.recorded; j++) {
            if speed <= table[j].x {
                k = j;
                break;
            }
        }
        if k == 0u {
            status[STATUS_SKIPPED] = 1u;
        }
    }
    status[STATUS_SUBSTEPS] = k;
    if k > 0u {
        planned[0] = table[k].y;
        planned[1] = table[k].z;
    }
    for (var c = 0u; c < FRAME_ARGS; c++) {
        set_args(c, select(0u, plan.frame[c / 4u][c % 4u], k > 0u));
    }
    for (var i = 0u; i < plan.recorded; i++) {
        for (var c = 0u; c < 4u; c++) {
            set_args(FRAME_ARGS + 4u * i + c, select(0u, plan.substep[c], i < k));
        }
    }
}
