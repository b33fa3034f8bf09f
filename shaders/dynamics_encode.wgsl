//! The networks' input rows on the GPU; the CPU twin is
//! `dynamics::model::ParticleNetwork::encode`. Per particle, from its 17 raw inputs
//! (σ̃, s̃ (3), c (3), q as w x y z, position (3), velocity (3)):
//!   row = [σ̃, s̃, c, q_wxyz] ++ γ_t(t) ++ γ_x(x) ++ γ_v(v)
//! with γ(u) = [sin(f_ck s u_c)] ++ [cos(f_ck s u_c)] (Fourier features, `dynamics::embedding`)
//! and γ_t the frame's time features, the same for every row (computed once on the CPU and
//! passed in `table`). Arguments are reduced to [−π, π] first (`a − 2π·round(a / 2π)`, f32),
//! so the result does not rest on the device's sine outside that range, where Vulkan leaves
//! its precision unspecified; the reduction costs ~|a|·2⁻²⁴ of absolute error.

const RAW: u32 = 17u;
/// State inputs copied to the front of each row (`STATE_INPUTS`).
const STATE: u32 = 11u;
/// Where position and velocity sit among the raw inputs.
const RAW_POSITION: u32 = 11u;
const RAW_VELOCITY: u32 = 14u;
const TAU: f32 = 6.28318530717958647692;

struct EncodeInfo {
    rows: u32,
    width: u32,
    time_width: u32,
    position_freqs: u32,
    velocity_freqs: u32,
    position_scale: f32,
    velocity_scale: f32,
    pad: u32,
}

@group(0) @binding(0) var<uniform> info: EncodeInfo;
/// γ_t(t) (time_width values), then the position frequencies, then the velocity ones.
@group(0) @binding(1) var<storage, read> table: array<f32>;
@group(0) @binding(2) var<storage, read> raw: array<f32>;
@group(0) @binding(3) var<storage, read_write> rows: array<f32>;

fn reduced(a: f32) -> f32 {
    return a - TAU * round(a / TAU);
}

/// Writes γ of the raw vector at `at` with the `count` frequencies at `freqs` into `out`.
fn fourier(row: u32, at: u32, freqs: u32, count: u32, scale: f32, out: u32) {
    let per = max(count / 3u, 1u);
    for (var j = 0u; j < count; j = j + 1u) {
        let u = raw[row * RAW + at + j / per];
        let a = reduced(table[freqs + j] * scale * u);
        rows[out + j] = sin(a);
        rows[out + count + j] = cos(a);
    }
}

@compute @workgroup_size(64)
fn encode(@builtin(global_invocation_id) id: vec3<u32>) {
    let r = id.x;
    if r >= info.rows {
        return;
    }
    let out = r * info.width;
    for (var k = 0u; k < STATE; k = k + 1u) {
        rows[out + k] = raw[r * RAW + k];
    }
    for (var k = 0u; k < info.time_width; k = k + 1u) {
        rows[out + STATE + k] = table[k];
    }
    let at_x = out + STATE + info.time_width;
    fourier(r, RAW_POSITION, info.time_width, info.position_freqs, info.position_scale, at_x);
    if info.velocity_freqs > 0u {
        let at_v = at_x + 2u * info.position_freqs;
        fourier(r, RAW_VELOCITY, info.time_width + info.position_freqs, info.velocity_freqs, info.velocity_scale, at_v);
    }
}
