//! The `.spz` writer (v2 / v3 gzip, v4 zstd streams): the inverse of the decoder in
//! [`super`], used by `convert` and by the tests that build valid and malformed files.

use glam::Quat;

use super::*;

pub(super) fn encode_smallest_three(q: Quat) -> u32 {
    let c = q.normalize().to_array();
    let largest = (0..4).fold(0, |best, i| if c[i].abs() > c[best].abs() { i } else { best });
    let sign = if c[largest] < 0.0 { -1.0 } else { 1.0 };
    let mut packed = largest as u32;
    for (i, v) in c.iter().enumerate() {
        if i != largest {
            let v = v * sign;
            let mag = (v.abs() / std::f32::consts::FRAC_1_SQRT_2 * V3_MAG_MASK as f32).round().min(V3_MAG_MASK as f32);
            packed = (packed << 10) | (u32::from(v < 0.0) << 9) | mag as u32;
        }
    }
    packed
}

/// The largest fractional-bit count (at most 12) at which every finite coordinate fits in
/// signed 24 bits.
pub(super) fn fractional_bits_for(cloud: &GaussianCloud) -> u8 {
    let m =
        cloud.positions.iter().flat_map(|p| p.to_array()).filter(|v| v.is_finite()).fold(0.0f32, |a, v| a.max(v.abs()));
    (0..=DEFAULT_FRACTIONAL_BITS).rev().find(|&fb| m * 2f32.powi(i32::from(fb)) <= FIXED24_MAX as f32).unwrap_or(0)
}

pub(super) fn to_byte(v: f32) -> u8 {
    v.round().clamp(0.0, 255.0) as u8
}

/// The six streams of a cloud, in file order.
pub(super) fn encode_streams(cloud: &GaussianCloud, fractional_bits: u8, rotations: Rotations) -> [Vec<u8>; 6] {
    let n = cloud.len();
    let mut s: [Vec<u8>; 6] = Default::default();
    let unit = 2f32.powi(i32::from(fractional_bits));
    for i in 0..n {
        for v in cloud.positions[i].to_array() {
            let fixed = ((v * unit).round() as i32).clamp(-FIXED24_MAX - 1, FIXED24_MAX);
            s[0].extend_from_slice(&fixed.to_le_bytes()[..3]);
        }
        s[1].push(to_byte(cloud.opacity(i) * 255.0));
        s[2].extend(cloud.sh_dc[i].to_array().map(|c| to_byte((c * COLOR_SCALE + 0.5) * 255.0)));
        s[3].extend(cloud.log_scales[i].to_array().map(|l| to_byte((l + LOG_SCALE_OFFSET) * LOG_SCALE_STEPS)));
        let q = cloud.rotation(i);
        match rotations {
            Rotations::XyzBytes => {
                let q = if q.w < 0.0 { -q } else { q };
                s[4].extend([q.x, q.y, q.z].map(|c| to_byte((c + 1.0) * V2_QUAT_HALF_RANGE)));
            }
            Rotations::SmallestThree => s[4].extend_from_slice(&encode_smallest_three(q).to_le_bytes()),
        }
        for coeff in cloud.rest(i) {
            s[5].extend(coeff.to_array().map(|c| to_byte(c * SH_CENTER + SH_CENTER)));
        }
    }
    s
}

/// Encodes a cloud as `.spz` (flags 0, no extensions). Positions use 12 fractional bits
/// unless the extent needs fewer; SH coefficients are quantised to 8 bits.
pub fn encode(cloud: &GaussianCloud, version: SpzVersion) -> Vec<u8> {
    // SPZ stores right-up-back axes (see the module docs).
    let mut rub = cloud.clone();
    rub.rotate_180_about_x();
    let cloud = &rub;
    let fb = fractional_bits_for(cloud);
    let points = u32::try_from(cloud.len()).unwrap_or(u32::MAX).to_le_bytes();
    let [d, f] = [cloud.sh_degree, fb];
    match version {
        SpzVersion::V2 | SpzVersion::V3 => {
            let (v, rot) =
                if version == SpzVersion::V2 { (2u32, Rotations::XyzBytes) } else { (3, Rotations::SmallestThree) };
            let mut raw = Vec::new();
            raw.extend_from_slice(&MAGIC.to_le_bytes());
            raw.extend_from_slice(&v.to_le_bytes());
            raw.extend_from_slice(&points);
            raw.extend_from_slice(&[d, f, 0, 0]);
            encode_streams(cloud, fb, rot).iter().for_each(|s| raw.extend_from_slice(s));
            gzip(raw)
        }
        SpzVersion::V4 => {
            let streams = encode_streams(cloud, fb, Rotations::SmallestThree);
            let present = if streams[5].is_empty() { 5 } else { 6 };
            let compressed: Vec<Vec<u8>> = streams[..present].iter().map(|s| zstd_compress(s)).collect();
            let mut out = Vec::new();
            out.extend_from_slice(&MAGIC.to_le_bytes());
            out.extend_from_slice(&4u32.to_le_bytes());
            out.extend_from_slice(&points);
            out.extend_from_slice(&[d, f, 0, present as u8]);
            out.extend_from_slice(&(V4_HEADER_BYTES as u32).to_le_bytes());
            out.resize(V4_HEADER_BYTES, 0);
            for (c, s) in compressed.iter().zip(&streams) {
                out.extend_from_slice(&(c.len() as u64).to_le_bytes());
                out.extend_from_slice(&(s.len() as u64).to_le_bytes());
            }
            compressed.iter().for_each(|c| out.extend_from_slice(c));
            out
        }
    }
}

/// gzip into memory. A `Vec` writer never fails and flate2 adds no errors of its own; were
/// it to fail anyway, the uncompressed ("raw") container is returned, which readers of
/// this format (this one, splat-transform) accept.
pub(super) fn gzip(raw: Vec<u8>) -> Vec<u8> {
    let mut enc = GzEncoder::new(Vec::with_capacity(raw.len() / 2 + 64), Compression::default());
    match enc.write_all(&raw).and_then(|()| enc.finish()) {
        Ok(out) => out,
        Err(_) => raw,
    }
}

/// zstd into memory, falling back to a stored (uncompressed) frame should the compressor
/// report an error: the output is always a valid zstd frame.
pub(super) fn zstd_compress(data: &[u8]) -> Vec<u8> {
    zstd::bulk::compress(data, ZSTD_LEVEL).unwrap_or_else(|_| stored_zstd_frame(data))
}

/// A zstd frame of raw blocks (RFC 8878 §3.1.1): magic, a frame header with no content
/// size and a 128 KiB window, then blocks of at most 128 KiB, the last one flagged.
pub(super) fn stored_zstd_frame(data: &[u8]) -> Vec<u8> {
    const FRAME_MAGIC: u32 = 0xFD2F_B528;
    /// Window_Descriptor exponent 7, mantissa 0: window 2^(10+7) = 128 KiB.
    const WINDOW_128K: u8 = 7 << 3;
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&FRAME_MAGIC.to_le_bytes());
    out.extend_from_slice(&[0x00, WINDOW_128K]);
    let mut blocks: Vec<&[u8]> = data.chunks(ZSTD_MAX_BLOCK).collect();
    if blocks.is_empty() {
        blocks.push(&[]);
    }
    let last = blocks.len() - 1;
    for (i, b) in blocks.iter().enumerate() {
        let header = ((b.len() as u32) << 3) | u32::from(i == last);
        out.extend_from_slice(&header.to_le_bytes()[..3]);
        out.extend_from_slice(b);
    }
    out
}
