//! Niantic `.spz`: quantised Gaussian attributes, stream by stream.
//!
//! Reference: nianticlabs/spz (`src/cc/load-spz.cc`, `docs/SPZ_FORMAT.md`), as read by
//! PlayCanvas splat-transform (`src/lib/readers/read-spz.ts`).
//!
//! **Containers.**
//! - v2 / v3: a gzip stream (RFC 1952) of a 16-byte header — magic `NGSP` (u32 LE
//!   0x5053474e), version u32, numPoints u32, shDegree u8, fractionalBits u8, flags u8,
//!   reserved u8 — followed by the streams below, back to back.
//! - "raw": the same bytes without gzip (written by some tools; splat-transform reads it).
//! - v4: a plain 32-byte header — magic, version = 4, numPoints, shDegree, fractionalBits,
//!   flags (bit 0 antialiased, bit 1 extensions), numStreams u8 at byte 15, tocByteOffset
//!   u32 at byte 16, 12 reserved — then at tocByteOffset a table of numStreams ×
//!   (u64 compressedSize, u64 uncompressedSize), then the zstd-compressed streams in order.
//!
//! **Streams** (N = numPoints), in this order:
//!
//! | stream | bytes | decoded as |
//! |---|---|---|
//! | positions | 9N | 3 × 24-bit signed fixed point / 2^fractionalBits |
//! | alphas | N | opacity logit of `a/255` (clamped so 0 and 255 stay finite) |
//! | colours | 3N | `f_dc = (b/255 − 0.5) / 0.15` (SPZ's colour scale, not SH C0) |
//! | scales | 3N | log-scale `b/16 − 10` |
//! | rotations | 3N (v2) / 4N (v3, v4) | v2: xyz = `b/127.5 − 1`, w = √(1 − ‖xyz‖²); v3+: smallest-three in 32 bits |
//! | sh | N · 3 · ((d+1)² − 1) | `(b − 128)/128`, laid out `[point][coefficient][channel]` |
//!
//! **Axes.** SPZ stores right-up-back (RUB, OpenGL) axes; INRIA PLY, `.splat` and the rest
//! of this crate use COLMAP's right-down-front (RDF). Like Niantic's own loader asked for
//! RDF, this reader converts (a 180° rotation about x: y and z negated, rotations
//! conjugated, odd SH terms negated — [`GaussianCloud::rotate_180_about_x`]) and the
//! writer converts back. (splat-transform returns the stored values unconverted; its
//! hand-written v2 fixture was written the same way, so that fixture decodes with y and z
//! negated relative to its `.splat` twin, while the library-written v3/v4 fixtures match.)
//!
//! **Safety.** Nothing is allocated from the header: decompression goes through
//! `Read::take(expected + 1)` into vectors that grow with the data actually produced,
//! `expected` being what the header implies (checked arithmetic, at most [`MAX_POINTS`]).

use std::io::{Read, Write};

use flate2::Compression;
use flate2::read::MultiGzDecoder;
use flate2::write::GzEncoder;
use glam::{Quat, Vec3};

use super::sh::sh_rest_coeffs;
use super::{DecodeError, Decoded, GaussianCloud, SplatFormat, logit};

/// `NGSP` read as a little-endian u32.
pub const MAGIC: u32 = 0x5053_474e;
/// The first two bytes of every gzip member (RFC 1952 §2.3.1).
const GZIP_MAGIC: [u8; 2] = [0x1f, 0x8b];
/// Header size of the gzip-wrapped and raw containers (v2, v3).
const LEGACY_HEADER_BYTES: usize = 16;
/// Header size of the v4 container.
const V4_HEADER_BYTES: usize = 32;
/// One TOC entry: u64 compressed size + u64 uncompressed size.
const TOC_ENTRY_BYTES: usize = 16;
/// Largest accepted numPoints: 268M Gaussians (~17 GiB of SH3 payload) is far beyond any
/// capture, and bounds every size computed from the header.
pub const MAX_POINTS: u32 = 1 << 28;
/// Flag bit 0: trained with antialiasing (Mip-Splatting style); informational here.
const FLAG_ANTIALIASED: u8 = 0x1;
/// Flag bit 1: extension records follow (after the streams in v2/v3, before the TOC in v4).
const FLAG_EXTENSIONS: u8 = 0x2;
/// Extension bytes tolerated (and skipped) after the v2/v3 streams when the extensions flag
/// is set: they hold small metadata records, so 1 MiB is generous yet bounds the read.
const MAX_EXTENSION_BYTES: usize = 1 << 20;
/// SPZ quantises `f_dc · 0.15 + 0.5` rather than the rendered colour `f_dc · C0 + 0.5`.
const COLOR_SCALE: f32 = 0.15;
/// Log-scale quantisation: `b = (log + 10) · 16`, covering e^−10 … e^6 in steps of 1/16.
const LOG_SCALE_STEPS: f32 = 16.0;
/// See [`LOG_SCALE_STEPS`].
const LOG_SCALE_OFFSET: f32 = 10.0;
/// SH bytes: `(b − 128) / 128`.
const SH_CENTER: f32 = 128.0;
/// v2 quaternion bytes: `b / 127.5 − 1`.
const V2_QUAT_HALF_RANGE: f32 = 127.5;
/// v3 smallest-three: each of the three smaller components is a 9-bit magnitude of
/// |c| / √½ (they never exceed √½) plus a sign bit.
const V3_MAG_MASK: u32 = (1 << 9) - 1;
/// Fractional bits the encoder uses when positions allow (Niantic's default, 1/4096 unit).
const DEFAULT_FRACTIONAL_BITS: u8 = 12;
/// Signed 24-bit fixed-point limit.
const FIXED24_MAX: i32 = (1 << 23) - 1;
/// zstd level for v4 streams (zstd's default trade-off).
const ZSTD_LEVEL: i32 = 3;
/// Largest zstd block (RFC 8878 §3.1.1.2.4), used by the stored-frame fallback.
const ZSTD_MAX_BLOCK: usize = 1 << 17;

/// Which `.spz` container and rotation encoding [`encode`] writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SpzVersion {
    /// gzip, 3-byte rotations.
    V2,
    /// gzip, smallest-three 4-byte rotations.
    V3,
    /// zstd streams with a table of contents.
    V4,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Rotations {
    XyzBytes,
    SmallestThree,
}

#[derive(Debug, Clone, Copy)]
struct Header {
    version: u32,
    points: usize,
    sh_degree: u8,
    fractional_bits: u8,
    flags: u8,
}

/// Stream names (as errors name them) and sizes implied by a header.
#[derive(Debug, Clone, Copy)]
struct Layout {
    sizes: [(&'static str, usize); 6],
}

/// The six streams, each exactly as long as its [`Layout`] entry.
struct Streams<'a> {
    positions: &'a [u8],
    alphas: &'a [u8],
    colors: &'a [u8],
    scales: &'a [u8],
    rotations: &'a [u8],
    sh: &'a [u8],
}

impl<'a> Streams<'a> {
    fn from_parts([positions, alphas, colors, scales, rotations, sh]: [&'a [u8]; 6]) -> Self {
        Self { positions, alphas, colors, scales, rotations, sh }
    }
}

fn err(field: &str, problem: impl Into<String>) -> DecodeError {
    DecodeError::field(SplatFormat::Spz, field, problem)
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(*b.get(at..)?.first_chunk::<4>()?))
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(*b.get(at..)?.first_chunk::<8>()?))
}

/// True when the bytes start with the gzip magic or `NGSP`.
pub fn has_spz_magic(bytes: &[u8]) -> bool {
    bytes.starts_with(&GZIP_MAGIC) || u32_at(bytes, 0) == Some(MAGIC)
}

/// Decodes an `.spz` file (v2/v3 gzip, v2/v3 raw, or v4).
pub fn decode(bytes: &[u8]) -> Result<Decoded, DecodeError> {
    if bytes.starts_with(&GZIP_MAGIC) {
        return decode_gzip(bytes);
    }
    let head = bytes.first_chunk::<LEGACY_HEADER_BYTES>().ok_or_else(|| {
        err("header", format!("truncated: the file has {} bytes, fewer than the 16-byte header", bytes.len()))
    })?;
    check_magic(head)?;
    if u32_at(head, 4) == Some(4) {
        return decode_v4(bytes);
    }
    let header = parse_legacy_header(head, "raw")?;
    let layout = Layout::new(header.points, rotations_of(header.version), header.sh_degree)?;
    let payload = bytes.get(LEGACY_HEADER_BYTES..).unwrap_or_default();
    decode_legacy_payload(&header, &layout, payload, "raw, not gzipped")
}

fn check_magic(head: &[u8]) -> Result<(), DecodeError> {
    match u32_at(head, 0) {
        Some(MAGIC) => Ok(()),
        Some(m) => Err(err("magic", format!("expected `NGSP` (0x{MAGIC:08x}), found 0x{m:08x}: not an SPZ stream"))),
        None => Err(err("magic", "truncated before the magic number")),
    }
}

fn check_points(points: u32) -> Result<usize, DecodeError> {
    if points > MAX_POINTS {
        return Err(err("numPoints", format!("{points} Gaussians exceeds the supported maximum of {MAX_POINTS}")));
    }
    usize::try_from(points)
        .map_err(|_| err("numPoints", format!("{points} does not fit this platform's address space")))
}

fn check_sh_degree(d: u8) -> Result<u8, DecodeError> {
    if d > 3 {
        return Err(err("shDegree", format!("SH degree {d} is not supported (0–3)")));
    }
    Ok(d)
}

/// Parses the 16-byte v2/v3 header; `container` says where it came from, for errors.
fn parse_legacy_header(head: &[u8; LEGACY_HEADER_BYTES], container: &str) -> Result<Header, DecodeError> {
    check_magic(head)?;
    let version = u32_at(head, 4).unwrap_or_default();
    match version {
        2 | 3 => {}
        1 => return Err(err("version", "version 1 (float16 positions) is not supported; re-save as v2 or later")),
        4 => {
            return Err(err(
                "version",
                format!("version 4 inside a {container} container: v4 files are a plain NGSP header with zstd streams"),
            ));
        }
        v => return Err(err("version", format!("unsupported version {v} (supported: 2, 3 and 4)"))),
    }
    header_fields(head, version)
}

/// The fields v2, v3 and v4 headers share (bytes 8..15).
fn header_fields(head: &[u8; LEGACY_HEADER_BYTES], version: u32) -> Result<Header, DecodeError> {
    Ok(Header {
        version,
        points: check_points(u32_at(head, 8).unwrap_or_default())?,
        sh_degree: check_sh_degree(head[12])?,
        fractional_bits: head[13],
        flags: head[14],
    })
}

impl Layout {
    fn new(points: usize, rotations: Rotations, sh_degree: u8) -> Result<Self, DecodeError> {
        let rot_bytes = if rotations == Rotations::XyzBytes { 3 } else { 4 };
        let per = |k: usize| points.checked_mul(k);
        let sizes = (|| {
            Some([
                ("positions", per(9)?),
                ("alphas", points),
                ("colors", per(3)?),
                ("scales", per(3)?),
                ("rotations", per(rot_bytes)?),
                ("sh", per(3 * sh_rest_coeffs(sh_degree))?),
            ])
        })()
        .ok_or_else(|| err("numPoints", format!("{points} Gaussians overflow this platform's address space")))?;
        let layout = Self { sizes };
        // Beside the cloud the decoder holds the decompressed streams.
        let per_point = (layout.total()? / points.max(1)) as u64;
        crate::splat::plan_cloud(SplatFormat::Spz, sh_degree, points, per_point)?;
        Ok(layout)
    }

    fn total(&self) -> Result<usize, DecodeError> {
        self.sizes
            .iter()
            .try_fold(0usize, |acc, (_, n)| acc.checked_add(*n))
            .ok_or_else(|| err("numPoints", "payload size overflows this platform's address space"))
    }

    /// The streams present in a v4 file: the SH stream only when the degree is above 0.
    fn v4_streams(&self) -> &[(&'static str, usize)] {
        let present = if self.sizes[5].1 == 0 { 5 } else { 6 };
        &self.sizes[..present]
    }

    /// Splits a payload into the streams, naming the first one the data does not cover.
    fn split<'a>(&self, payload: &'a [u8]) -> Result<Streams<'a>, DecodeError> {
        let mut rest = payload;
        let mut parts: [&[u8]; 6] = [&[]; 6];
        for (slot, (name, len)) in parts.iter_mut().zip(self.sizes) {
            let (head, tail) = rest.split_at_checked(len).ok_or_else(|| {
                err(name, format!("truncated: the {name} stream needs {len} bytes but only {} remain", rest.len()))
            })?;
            *slot = head;
            rest = tail;
        }
        Ok(Streams::from_parts(parts))
    }
}

fn rotations_of(version: u32) -> Rotations {
    if version == 2 { Rotations::XyzBytes } else { Rotations::SmallestThree }
}

fn gzip_error(e: &std::io::Error, reading: &str) -> DecodeError {
    err("gzip", format!("corrupt or truncated gzip data while reading {reading}: {e}"))
}

fn decode_gzip(bytes: &[u8]) -> Result<Decoded, DecodeError> {
    let mut gz = MultiGzDecoder::new(bytes);
    let mut head = [0u8; LEGACY_HEADER_BYTES];
    gz.read_exact(&mut head).map_err(|e| gzip_error(&e, "the 16-byte header"))?;
    let header = parse_legacy_header(&head, "gzip")?;
    let layout = Layout::new(header.points, rotations_of(header.version), header.sh_degree)?;
    let allowed = layout.total()? + extension_allowance(header.flags);
    let limit = u64::try_from(allowed).unwrap_or(u64::MAX).saturating_add(1);
    let mut payload = Vec::new();
    gz.take(limit).read_to_end(&mut payload).map_err(|e| gzip_error(&e, "the streams"))?;
    if payload.len() > allowed {
        return Err(err(
            "gzip",
            format!(
                "decompressed size exceeds what the header implies: {} Gaussians at SH degree {} need {allowed} bytes after the header, but the gzip stream holds more",
                header.points, header.sh_degree
            ),
        ));
    }
    decode_legacy_payload(&header, &layout, &payload, "gzip")
}

fn extension_allowance(flags: u8) -> usize {
    if flags & FLAG_EXTENSIONS != 0 { MAX_EXTENSION_BYTES } else { 0 }
}

fn decode_legacy_payload(h: &Header, layout: &Layout, payload: &[u8], container: &str) -> Result<Decoded, DecodeError> {
    let streams = layout.split(payload)?;
    let extra = payload.len().saturating_sub(layout.total()?);
    if extra > extension_allowance(h.flags) {
        return Err(err(
            "payload",
            format!(
                "{extra} bytes follow the last stream that the header does not account for (the size exceeds what the header implies)"
            ),
        ));
    }
    let cloud = decode_streams(h, &streams, rotations_of(h.version));
    let mut detail = describe(h, container);
    if extra > 0 {
        detail.push_str(&format!(", {extra} extension bytes skipped"));
    }
    Ok(Decoded { cloud, detail })
}

fn describe(h: &Header, container: &str) -> String {
    let aa = if h.flags & FLAG_ANTIALIASED != 0 { ", antialiased" } else { "" };
    format!(".spz v{} ({container}), {} fractional bits, SH degree {}{aa}", h.version, h.fractional_bits, h.sh_degree)
}

fn decode_v4(bytes: &[u8]) -> Result<Decoded, DecodeError> {
    let head = bytes.first_chunk::<V4_HEADER_BYTES>().ok_or_else(|| {
        err("header", format!("truncated: the file has {} bytes, fewer than the 32-byte v4 header", bytes.len()))
    })?;
    let header = header_fields(head.first_chunk().unwrap_or(&[0; LEGACY_HEADER_BYTES]), 4)?;
    let layout = Layout::new(header.points, Rotations::SmallestThree, header.sh_degree)?;
    let wanted = layout.v4_streams();
    let num_streams = usize::from(head[15]);
    if num_streams != wanted.len() {
        return Err(err(
            "numStreams",
            format!("{num_streams} streams declared, but SH degree {} needs {}", header.sh_degree, wanted.len()),
        ));
    }
    let (toc, mut offset) = read_toc(bytes, u32_at(head, 16).unwrap_or_default(), num_streams)?;
    let mut parts: [Vec<u8>; 6] = Default::default();
    for (slot, ((name, expected), (compressed, uncompressed))) in parts.iter_mut().zip(wanted.iter().zip(toc)) {
        if uncompressed != *expected as u64 {
            return Err(err(
                name,
                format!("the TOC says {uncompressed} bytes uncompressed but the header implies {expected}"),
            ));
        }
        let end = usize::try_from(compressed).ok().and_then(|c| offset.checked_add(c));
        let slice = end.and_then(|e| bytes.get(offset..e)).ok_or_else(|| {
            err(
                name,
                format!(
                    "truncated: the {name} stream ({compressed} compressed bytes at offset {offset}) extends past the end of the {}-byte file",
                    bytes.len()
                ),
            )
        })?;
        *slot = unzstd_bounded(slice, *expected, name)?;
        offset += slice.len();
    }
    // Each part now has exactly its layout size (an absent SH stream has size 0).
    let streams = Streams::from_parts(parts.each_ref().map(Vec::as_slice));
    let cloud = decode_streams(&header, &streams, Rotations::SmallestThree);
    Ok(Decoded { cloud, detail: describe(&header, "zstd streams") })
}

/// Reads the v4 table of contents: (compressed, uncompressed) size per stream, and the
/// offset where the first stream starts (right after the table).
fn read_toc(bytes: &[u8], toc_offset: u32, entries: usize) -> Result<(Vec<(u64, u64)>, usize), DecodeError> {
    let start = usize::try_from(toc_offset).unwrap_or(usize::MAX);
    if start < V4_HEADER_BYTES {
        return Err(err("tocByteOffset", format!("{toc_offset} points inside the 32-byte header")));
    }
    let len = entries * TOC_ENTRY_BYTES;
    let table = start.checked_add(len).and_then(|end| bytes.get(start..end)).ok_or_else(|| {
        err(
            "tocByteOffset",
            format!(
                "the table of contents ({entries} entries, {len} bytes at offset {toc_offset}) extends past the end of the {}-byte file",
                bytes.len()
            ),
        )
    })?;
    let (rows, _) = table.as_chunks::<TOC_ENTRY_BYTES>();
    let toc = rows.iter().map(|e| (u64_at(e, 0).unwrap_or_default(), u64_at(e, 8).unwrap_or_default())).collect();
    Ok((toc, start + len))
}

/// Decompresses one zstd stream, reading at most one byte more than `expected`.
fn unzstd_bounded(compressed: &[u8], expected: usize, name: &str) -> Result<Vec<u8>, DecodeError> {
    let corrupt = |e: std::io::Error| err(name, format!("corrupt or truncated zstd data: {e}"));
    let decoder = zstd::stream::read::Decoder::with_buffer(compressed).map_err(corrupt)?;
    let limit = u64::try_from(expected).unwrap_or(u64::MAX).saturating_add(1);
    let mut out = Vec::new();
    decoder.take(limit).read_to_end(&mut out).map_err(corrupt)?;
    match out.len() {
        n if n > expected => Err(err(
            name,
            format!("decompressed size exceeds what the header implies ({expected} bytes for the {name} stream)"),
        )),
        n if n < expected => Err(err(
            name,
            format!("truncated: the {name} stream decompresses to {n} bytes, the header implies {expected}"),
        )),
        _ => Ok(out),
    }
}

/// Turns exactly-sized streams into a cloud.
fn decode_streams(h: &Header, s: &Streams<'_>, rotations: Rotations) -> GaussianCloud {
    let rest = sh_rest_coeffs(h.sh_degree);
    let mut cloud = GaussianCloud::with_capacity(h.sh_degree, h.points);
    let unit = 2f32.powi(-i32::from(h.fractional_bits));
    let rots: Box<dyn Iterator<Item = Quat>> = match rotations {
        Rotations::XyzBytes => Box::new(s.rotations.as_chunks::<3>().0.iter().map(decode_v2_rotation)),
        Rotations::SmallestThree => {
            Box::new(s.rotations.as_chunks::<4>().0.iter().map(|b| decode_smallest_three(u32::from_le_bytes(*b))))
        }
    };
    let sh: Box<dyn Iterator<Item = &[u8]>> =
        if rest == 0 { Box::new(std::iter::repeat(&[][..])) } else { Box::new(s.sh.chunks_exact(3 * rest)) };
    let fixed = s.positions.as_chunks::<9>().0.iter().zip(s.alphas).zip(s.colors.as_chunks::<3>().0);
    let mut rest_buf = Vec::with_capacity(rest);
    for ((((p, a), c), sc), (q, coeffs)) in fixed.zip(s.scales.as_chunks::<3>().0).zip(rots.zip(sh)) {
        rest_buf.clear();
        rest_buf.extend(coeffs.as_chunks::<3>().0.iter().map(|t| bytes_to_vec3(*t, sh_from_byte)));
        let opacity = logit(f32::from(*a) / 255.0);
        cloud.push(
            decode_position(p, unit),
            bytes_to_vec3(*sc, log_scale_from_byte),
            q,
            opacity,
            bytes_to_vec3(*c, color_from_byte),
            &rest_buf,
        );
    }
    debug_assert_eq!(cloud.len(), h.points);
    // Stored right-up-back; the crate works in right-down-front (see the module docs).
    cloud.rotate_180_about_x();
    cloud
}

fn bytes_to_vec3(b: [u8; 3], f: fn(u8) -> f32) -> Vec3 {
    Vec3::new(f(b[0]), f(b[1]), f(b[2]))
}

fn color_from_byte(b: u8) -> f32 {
    (f32::from(b) / 255.0 - 0.5) / COLOR_SCALE
}

fn log_scale_from_byte(b: u8) -> f32 {
    f32::from(b) / LOG_SCALE_STEPS - LOG_SCALE_OFFSET
}

fn sh_from_byte(b: u8) -> f32 {
    (f32::from(b) - SH_CENTER) / SH_CENTER
}

fn decode_position(p: &[u8; 9], unit: f32) -> Vec3 {
    let fixed = |o: usize| (i32::from_le_bytes([p[o], p[o + 1], p[o + 2], 0]) << 8) >> 8;
    Vec3::new(fixed(0) as f32 * unit, fixed(3) as f32 * unit, fixed(6) as f32 * unit)
}

fn decode_v2_rotation(b: &[u8; 3]) -> Quat {
    let xyz = bytes_to_vec3(*b, |v| f32::from(v) / V2_QUAT_HALF_RANGE - 1.0);
    let w = (1.0 - xyz.length_squared()).max(0.0).sqrt();
    Quat::from_xyzw(xyz.x, xyz.y, xyz.z, w)
}

/// v3 smallest-three: the top 2 bits index the largest component in (x, y, z, w) order;
/// the others, from index 3 down to 0, take 10 bits each from the low end (9-bit
/// magnitude, then a sign bit).
fn decode_smallest_three(packed: u32) -> Quat {
    let largest = (packed >> 30) as usize;
    let mut c = [0.0f32; 4];
    let mut bits = packed;
    let mut sum = 0.0;
    for (i, slot) in c.iter_mut().enumerate().rev() {
        if i == largest {
            continue;
        }
        let mag = (bits & V3_MAG_MASK) as f32 * std::f32::consts::FRAC_1_SQRT_2 / V3_MAG_MASK as f32;
        *slot = if (bits >> 9) & 1 == 1 { -mag } else { mag };
        sum += mag * mag;
        bits >>= 10;
    }
    if let Some(slot) = c.get_mut(largest) {
        *slot = (1.0 - sum).max(0.0).sqrt();
    }
    Quat::from_xyzw(c[0], c[1], c[2], c[3])
}

mod encode;

pub use encode::encode;
#[cfg(test)]
use encode::{encode_smallest_three, fractional_bits_for, stored_zstd_frame};

#[cfg(test)]
mod tests {
    use super::*;

    fn one_point(position: Vec3, rotation: Quat) -> GaussianCloud {
        let mut c = GaussianCloud::with_degree(0);
        c.push(position, Vec3::splat(-2.0), rotation, 0.5, Vec3::new(0.1, -0.2, 0.3), &[]);
        c
    }

    #[test]
    fn smallest_three_matches_the_reference_packing_and_round_trips() {
        // Identity (the fixtures' packing) and, by hand, 60° about z = (0, 0, ½, √¾): w is
        // largest (index 3), x = y = 0, z = round(0.5 / √½ · 511) = 361, positive.
        assert_eq!(decode_smallest_three(0xC000_0000), Quat::IDENTITY);
        let q = decode_smallest_three((3 << 30) | 361);
        let want = Quat::from_rotation_z(std::f32::consts::FRAC_PI_3);
        assert!(q.dot(want) > 0.99999 && (q.z - 0.5).abs() < 1e-3, "{q}");
        assert_eq!(encode_smallest_three(want), (3 << 30) | 361);
        assert_eq!(encode_smallest_three(Quat::IDENTITY), 0xC000_0000);
        for (i, axis) in [Vec3::X, Vec3::new(1.0, -2.0, 0.5), Vec3::new(-0.3, 0.1, -1.0)].into_iter().enumerate() {
            let q = Quat::from_axis_angle(axis.normalize(), 0.7 + 1.9 * i as f32);
            let back = decode_smallest_three(encode_smallest_three(q));
            assert!(back.dot(q).abs() > 0.99999, "{q} → {back}");
            assert!(back.dot(q) > 0.0 || back.dot(-q) > 0.0);
        }
    }

    #[test]
    fn positions_are_sign_extended_24_bit_fixed_point() {
        let p = [0x00, 0xf0, 0xff, 0x00, 0x10, 0x00, 0xff, 0xff, 0x7f];
        let v = decode_position(&p, 1.0 / 4096.0);
        assert_eq!(v, Vec3::new(-1.0, 1.0, FIXED24_MAX as f32 / 4096.0));
    }

    #[test]
    fn v2_rotation_rebuilds_a_non_negative_w() {
        let q = decode_v2_rotation(&[128, 128, 128]);
        assert!(q.w > 0.9999 && q.length() > 0.9999);
        let q = decode_v2_rotation(&[255, 255, 255]);
        assert_eq!(q.w, 0.0, "|xyz| > 1 clamps w to 0 instead of NaN");
    }

    #[test]
    fn fractional_bits_shrink_only_when_positions_need_it() {
        assert_eq!(fractional_bits_for(&one_point(Vec3::new(3.0, -100.0, 0.0), Quat::IDENTITY)), 12);
        assert_eq!(fractional_bits_for(&one_point(Vec3::new(0.0, 5000.0, 0.0), Quat::IDENTITY)), 10);
        let far = one_point(Vec3::new(-5000.25, 0.0, 1.0), Quat::IDENTITY);
        let d = decode(&encode(&far, SpzVersion::V3)).unwrap();
        assert!(d.detail.contains("10 fractional bits"), "{}", d.detail);
        assert_eq!(d.cloud.positions[0], far.positions[0]);
    }

    #[test]
    fn stored_zstd_frames_are_valid_zstd() {
        for len in [0usize, 5, ZSTD_MAX_BLOCK, 2 * ZSTD_MAX_BLOCK + 7] {
            let data: Vec<u8> = (0..len).map(|i| (i * 31 % 251) as u8).collect();
            let back = zstd::stream::decode_all(&stored_zstd_frame(&data)[..]).unwrap();
            assert_eq!(back, data, "{len} bytes");
        }
    }

    #[test]
    fn magic_sniffing_accepts_gzip_and_ngsp_only() {
        assert!(has_spz_magic(&encode(&one_point(Vec3::ZERO, Quat::IDENTITY), SpzVersion::V2)));
        assert!(has_spz_magic(b"NGSP\x04\0\0\0"));
        assert!(!has_spz_magic(b"NGS") && !has_spz_magic(b"ply\n") && !has_spz_magic(&[]));
    }

    #[test]
    fn extension_flag_allows_trailing_records_only_when_set() {
        let c = one_point(Vec3::ONE, Quat::from_rotation_x(0.4));
        let mut raw = Vec::new();
        MultiGzDecoder::new(&encode(&c, SpzVersion::V3)[..]).read_to_end(&mut raw).unwrap();
        raw.extend_from_slice(b"EXTBYTES");
        let e = decode(&raw).unwrap_err();
        assert!(e.problem.contains("8 bytes follow the last stream"), "{e}");
        raw[14] = FLAG_EXTENSIONS | FLAG_ANTIALIASED;
        let d = decode(&raw).unwrap();
        assert!(d.detail.contains("antialiased") && d.detail.contains("8 extension bytes skipped"), "{}", d.detail);
        assert_eq!(d.cloud.len(), 1);
    }
}
