//! antimatter15 `.splat`: a headerless array of 32-byte records.
//!
//! Layout of one record (little-endian; antimatter15/splat `main.js`, *"XYZ - Position
//! (Float32), XYZ - Scale (Float32), RGBA - colors (uint8), IJKL - quaternion/rot
//! (uint8)"*):
//!
//! | bytes | field | decoded as |
//! |---|---|---|
//! | 0..12 | position, 3 × f32 | as is |
//! | 12..24 | scale, 3 × f32, **linear** | `ln(s)` (our clouds store log-scales) |
//! | 24..28 | R, G, B, A, u8 | `f_dc = (c/255 − 0.5)/C0`, `opacity = logit(a/255)` (clamped, so 0 and 255 stay finite) |
//! | 28..32 | quaternion (w, x, y, z), u8 | `(b − 128)/128` |
//!
//! The format carries only the DC colour (no higher SH bands) and has no magic number,
//! so [`looks_like_splat`] sniffs plausibility. antimatter15's converter sorts records by
//! `size · opacity` (largest first) so a streaming viewer shows the important splats
//! first; the order carries no meaning for rendering, so [`encode`] keeps the cloud's
//! order.

use glam::{Quat, Vec3};

use super::{DecodeError, Decoded, GaussianCloud, SH_C0, SplatFormat, logit};

/// Bytes per record.
pub const BYTES_PER_SPLAT: usize = 32;

/// Records inspected by [`looks_like_splat`] when the extension does not say `.splat`:
/// enough to make random data very unlikely to pass (each record must have 3 finite
/// coordinates and 3 positive finite scales), cheap enough to be free.
const SNIFF_RECORDS: usize = 8;

/// A plausible centre is within this distance of the origin on every axis (1000 km in
/// metres): real captures are far inside it, while random bytes read as f32 mostly are not.
const MAX_PLAUSIBLE_COORD: f32 = 1.0e6;

/// A plausible linear scale is below this (same reasoning as [`MAX_PLAUSIBLE_COORD`]).
const MAX_PLAUSIBLE_SCALE: f32 = 1.0e6;

/// Quaternion bytes are offset by this and divided by it: `q = (b − 128) / 128`.
const QUAT_CENTER: f32 = 128.0;

/// Largest u8 value as f32, for colour and alpha normalisation.
const U8_MAX: f32 = 255.0;

/// True when the bytes plausibly are a `.splat` file.
///
/// With the `.splat` extension any non-empty file is taken as one, so that [`decode`] can
/// say precisely what is wrong with a bad length (a truncated `.splat` would otherwise be
/// "unrecognised"). Without it the file must be a whole number of records whose first
/// few have finite, moderate positions and positive, finite scales.
pub fn looks_like_splat(bytes: &[u8], ext_is_splat: bool) -> bool {
    if ext_is_splat || bytes.is_empty() {
        return !bytes.is_empty();
    }
    if !bytes.len().is_multiple_of(BYTES_PER_SPLAT) {
        return false;
    }
    let (records, _) = bytes.as_chunks::<BYTES_PER_SPLAT>();
    records.iter().take(SNIFF_RECORDS).all(record_is_plausible)
}

fn record_is_plausible(r: &[u8; BYTES_PER_SPLAT]) -> bool {
    let (p, s) = (position(r), linear_scale(r));
    p.is_finite()
        && p.abs().max_element() < MAX_PLAUSIBLE_COORD
        && s.is_finite()
        && s.min_element() > 0.0
        && s.max_element() < MAX_PLAUSIBLE_SCALE
}

/// Decodes a `.splat` file.
pub fn decode(bytes: &[u8]) -> Result<Decoded, DecodeError> {
    check_length(bytes.len())?;
    let (records, _) = bytes.as_chunks::<BYTES_PER_SPLAT>();
    super::plan_cloud(SplatFormat::Splat, 0, records.len(), 0)?;
    let mut cloud = GaussianCloud::with_capacity(0, records.len());
    for r in records {
        let dc = Vec3::new(color_to_dc(r[24]), color_to_dc(r[25]), color_to_dc(r[26]));
        let opacity = logit(f32::from(r[27]) / U8_MAX);
        cloud.push(position(r), linear_scale(r).map(f32::ln), rotation(r), opacity, dc, &[]);
    }
    let detail = format!(".splat (antimatter15), {} records of {BYTES_PER_SPLAT} bytes, DC colour only", records.len());
    Ok(Decoded { cloud, detail })
}

fn check_length(len: usize) -> Result<(), DecodeError> {
    if len == 0 {
        return Err(DecodeError::new(
            SplatFormat::Splat,
            "the file is empty (a .splat file holds at least one record)",
        ));
    }
    let trailing = len % BYTES_PER_SPLAT;
    if trailing != 0 {
        return Err(DecodeError::new(
            SplatFormat::Splat,
            format!(
                "file size {len} bytes is not a multiple of the {BYTES_PER_SPLAT}-byte record: {} whole records and {trailing} trailing bytes (truncated or not a .splat file)",
                len / BYTES_PER_SPLAT
            ),
        ));
    }
    Ok(())
}

fn f32_at(r: &[u8; BYTES_PER_SPLAT], i: usize) -> f32 {
    let o = 4 * i;
    f32::from_le_bytes([r[o], r[o + 1], r[o + 2], r[o + 3]])
}

fn position(r: &[u8; BYTES_PER_SPLAT]) -> Vec3 {
    Vec3::new(f32_at(r, 0), f32_at(r, 1), f32_at(r, 2))
}

fn linear_scale(r: &[u8; BYTES_PER_SPLAT]) -> Vec3 {
    Vec3::new(f32_at(r, 3), f32_at(r, 4), f32_at(r, 5))
}

fn rotation(r: &[u8; BYTES_PER_SPLAT]) -> Quat {
    let q = |b: u8| (f32::from(b) - QUAT_CENTER) / QUAT_CENTER;
    Quat::from_xyzw(q(r[29]), q(r[30]), q(r[31]), q(r[28]))
}

fn color_to_dc(c: u8) -> f32 {
    (f32::from(c) / U8_MAX - 0.5) / SH_C0
}

/// Quantises a value in [0, 1] to a byte with rounding (NaN becomes 0).
fn unit_to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * U8_MAX).round() as u8
}

/// Quantises a quaternion component in [−1, 1] to `round(q·128 + 128)`, clamped to a byte.
fn quat_to_u8(v: f32) -> u8 {
    (v * QUAT_CENTER + QUAT_CENTER).round().clamp(0.0, U8_MAX) as u8
}

/// Encodes a cloud as `.splat`: DC colour only (higher SH bands are dropped), the
/// normalised rotation, linear scales; records in the cloud's order (see the module note
/// on sorting).
pub fn encode(cloud: &GaussianCloud) -> Vec<u8> {
    let mut out = Vec::with_capacity(cloud.len() * BYTES_PER_SPLAT);
    for i in 0..cloud.len() {
        for v in cloud.positions[i].to_array().into_iter().chain(cloud.scale(i).to_array()) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        let rgb = cloud.base_color(i);
        out.extend_from_slice(&[unit_to_u8(rgb.x), unit_to_u8(rgb.y), unit_to_u8(rgb.z), unit_to_u8(cloud.opacity(i))]);
        let q = cloud.rotation(i);
        out.extend_from_slice(&[quat_to_u8(q.w), quat_to_u8(q.x), quat_to_u8(q.y), quat_to_u8(q.z)]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::splat::sigmoid;

    fn sample() -> GaussianCloud {
        let mut c = GaussianCloud::with_degree(0);
        let q = Quat::from_rotation_y(0.8) * Quat::from_rotation_x(-0.3);
        c.push(Vec3::new(1.0, -2.0, 3.5), Vec3::new(-2.0, -3.0, -1.0), q * 2.0, 1.2, Vec3::new(0.3, -0.4, 1.0), &[]);
        c.push(Vec3::ZERO, Vec3::splat(-4.5), Quat::IDENTITY, -3.0, Vec3::ZERO, &[]);
        c
    }

    #[test]
    fn encode_then_decode_is_within_u8_precision() {
        let c = sample();
        let bytes = encode(&c);
        assert_eq!(bytes.len(), 2 * BYTES_PER_SPLAT);
        assert!(looks_like_splat(&bytes, false));
        let d = decode(&bytes).unwrap().cloud;
        assert_eq!(d.len(), 2);
        for i in 0..2 {
            assert_eq!(d.positions[i], c.positions[i], "positions are stored as f32");
            assert!((d.log_scales[i] - c.log_scales[i]).abs().max_element() < 1e-5);
            assert!((d.base_color(i) - c.base_color(i)).abs().max_element() <= 0.5 / 255.0 + 1e-6);
            assert!((d.opacity(i) - c.opacity(i)).abs() <= 0.5 / 255.0 + 1e-6);
            let dot = d.rotation(i).dot(c.rotation(i)).abs();
            assert!(dot > 0.9999, "rotation {i}: |dot| = {dot}");
        }
    }

    #[test]
    fn length_not_a_multiple_of_32_is_a_precise_error() {
        let mut bytes = encode(&sample());
        bytes.truncate(45);
        let e = decode(&bytes).unwrap_err().to_string();
        assert!(e.contains("45 bytes") && e.contains("1 whole records and 13 trailing bytes"), "{e}");
        assert!(decode(&[]).unwrap_err().to_string().contains("empty"));
    }

    #[test]
    fn sniffing_needs_plausible_content_without_the_extension() {
        let good = encode(&sample());
        assert!(looks_like_splat(&good, false));
        let zeros = vec![0u8; 64];
        assert!(!looks_like_splat(&zeros, false), "zero scales are implausible");
        assert!(looks_like_splat(&zeros, true), "the extension is trusted");
        assert!(looks_like_splat(&good[..31], true), "so that decode can explain the bad length");
        assert!(!looks_like_splat(&good[..31], false));
        assert!(!looks_like_splat(&[], true));
    }

    #[test]
    fn extreme_alpha_and_zero_scale_decode_without_panicking() {
        let mut bytes = encode(&sample());
        bytes[27] = 0;
        bytes[12..16].copy_from_slice(&0f32.to_le_bytes());
        let d = decode(&bytes).unwrap().cloud;
        assert!(d.opacity_logits[0].is_finite(), "a = 0 is clamped to a finite logit");
        assert_eq!(d.log_scales[0].x, f32::NEG_INFINITY, "left to the non-finite policy");
        assert!(sigmoid(d.opacity_logits[0]) < 1e-5);
    }
}
