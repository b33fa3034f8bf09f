//! PlayCanvas compressed PLY (SuperSplat / splat-transform, `*.compressed.ply`).
//!
//! Reference: playcanvas/splat-transform `src/lib/readers/decompress-ply.ts` and the
//! PlayCanvas engine's `ply` loader. A binary little-endian PLY with:
//!
//! - `element chunk`: one row per 256 Gaussians (so the count must be ⌈n/256⌉), 12 float
//!   properties `min_x min_y min_z max_x max_y max_z min_scale_x … max_scale_z`, and
//!   optionally 6 more `min_r min_g min_b max_r max_g max_b`;
//! - `element vertex`: four uint32 per Gaussian:
//!   - `packed_position`: 11-10-11 bit unorm (x in the top bits), lerped in the chunk's
//!     bounds;
//!   - `packed_rotation`: smallest-three — the top 2 bits index the largest component
//!     of (rot_0, rot_1, rot_2, rot_3) = (w, x, y, z), then three 10-bit values
//!     `(v − 0.5)·√2` for the others in order;
//!   - `packed_scale`: 11-10-11 bit unorm lerp of the log-scales;
//!   - `packed_color`: 8-8-8-8 RGBA (R in the top byte); RGB lerped in the chunk's colour
//!     range when present, `f_dc = (c − 0.5)/C0`; `opacity = logit(a)`, with `a` clamped
//!     to [1e-6, 1 − 1e-6] so `a = 0` and `a = 1` give finite logits;
//! - optional `element sh`: `f_rest_0 … f_rest_{N−1}` uchar, N ∈ {9, 24, 45}, channel-major
//!   like INRIA PLY (`f_rest[c·R + k]`); byte v maps to n = 0 (v = 0), 1 (v = 255) or
//!   (v + 0.5)/256, and `f_rest = (n − 0.5)·8`.
//!
//! Every element's size is checked against the file length before anything is allocated.

use std::ops::Range;

use glam::{Quat, Vec3};

use super::ply::header::{PlyElement, PlyEncoding, PlyHeader, ScalarType, parse_header};
use super::sh::degree_from_rest_coeffs;
use super::{DecodeError, Decoded, GaussianCloud, SH_C0, SplatFormat, logit};

/// Gaussians per chunk row (fixed by the format).
pub const CHUNK_SIZE: usize = 256;

/// The chunk properties every file has: position bounds, then log-scale bounds.
const CHUNK_BOUNDS: [&str; 12] = [
    "min_x",
    "min_y",
    "min_z",
    "max_x",
    "max_y",
    "max_z",
    "min_scale_x",
    "min_scale_y",
    "min_scale_z",
    "max_scale_x",
    "max_scale_y",
    "max_scale_z",
];

/// The optional per-chunk colour range.
const CHUNK_COLORS: [&str; 6] = ["min_r", "min_g", "min_b", "max_r", "max_g", "max_b"];

/// The packed vertex properties, in the order [`Packed`] holds them.
const VERTEX_PACKED: [&str; 4] = ["packed_position", "packed_rotation", "packed_scale", "packed_color"];

/// Dequantised SH values are `(n − 0.5) · SH_RANGE`, i.e. they span [−4, 4].
const SH_RANGE: f32 = 8.0;

/// `1 / (√2 · 0.5)`: the three stored quaternion components lie in [−√½, √½].
const ROTATION_NORM: f32 = std::f32::consts::SQRT_2;

const FORMAT: SplatFormat = SplatFormat::CompressedPly;

/// True when a PLY header declares the compressed layout: an `element chunk` and a
/// `vertex` element with `packed_position`.
pub fn looks_compressed(bytes: &[u8]) -> bool {
    parse_header(bytes, FORMAT).is_ok_and(|h| {
        h.element("chunk").is_some()
            && h.element("vertex").is_some_and(|v| v.property_index("packed_position").is_some())
    })
}

/// Per-chunk dequantisation ranges.
#[derive(Debug, Clone, Copy)]
struct Chunk {
    pos_min: Vec3,
    pos_max: Vec3,
    scale_min: Vec3,
    scale_max: Vec3,
    color: Option<(Vec3, Vec3)>,
}

/// Where the element rows are and where each needed property sits in its row.
struct Plan<'a> {
    chunk_rows: &'a [u8],
    chunk_row: usize,
    bounds_at: [usize; 12],
    colors_at: Option<[usize; 6]>,
    vertex_rows: &'a [u8],
    vertex_row: usize,
    packed_at: [usize; 4],
    sh: Option<ShPlan<'a>>,
    count: usize,
}

struct ShPlan<'a> {
    rows: &'a [u8],
    row: usize,
    /// `at[j]` is the byte offset of `f_rest_j`.
    at: Vec<usize>,
    degree: u8,
}

/// Decodes a compressed PLY.
pub fn decode(bytes: &[u8]) -> Result<Decoded, DecodeError> {
    let header = parse_header(bytes, FORMAT)?;
    if header.encoding != PlyEncoding::BinaryLittleEndian {
        return Err(DecodeError::field(
            FORMAT,
            "header",
            format!(
                "encoding `{}` is not supported (compressed PLY is binary_little_endian)",
                header.encoding.keyword()
            ),
        ));
    }
    let plan = plan(bytes, &header)?;
    super::plan_cloud(FORMAT, plan.sh.as_ref().map_or(0, |s| s.degree), plan.count, 0)?;
    let chunks = read_chunks(&plan);
    let cloud = decode_vertices(&plan, &chunks);
    let detail = format!(
        "compressed PLY (PlayCanvas), {} chunks of {CHUNK_SIZE}, {}, SH degree {}",
        chunks.len(),
        if plan.colors_at.is_some() { "per-chunk colour ranges" } else { "no chunk colour ranges" },
        cloud.sh_degree
    );
    Ok(Decoded { cloud, detail })
}

fn element_index(header: &PlyHeader, name: &str) -> Option<usize> {
    header.elements.iter().position(|e| e.name == name)
}

fn required_element<'h>(header: &'h PlyHeader, name: &str) -> Result<(usize, &'h PlyElement), DecodeError> {
    let i = element_index(header, name)
        .ok_or_else(|| DecodeError::field(FORMAT, format!("element {name}"), "required element is missing"))?;
    Ok((i, &header.elements[i]))
}

/// Byte offsets of named properties, each required to have type `ty`.
fn offsets<const N: usize>(e: &PlyElement, names: [&str; N], ty: ScalarType) -> Result<[usize; N], DecodeError> {
    let mut out = [0usize; N];
    for (slot, name) in out.iter_mut().zip(names) {
        *slot = offset_of(e, name, ty)?;
    }
    Ok(out)
}

fn offset_of(e: &PlyElement, name: &str, ty: ScalarType) -> Result<usize, DecodeError> {
    let field = || format!("{}.{name}", e.name);
    match e.binary_offset(name) {
        Some((off, t)) if t == ty => Ok(off),
        Some((_, t)) => {
            Err(DecodeError::field(FORMAT, field(), format!("has type `{}`, expected `{}`", t.keyword(), ty.keyword())))
        }
        None if e.property_index(name).is_some() => {
            Err(DecodeError::field(FORMAT, field(), "is a list property; a scalar is expected"))
        }
        None => Err(DecodeError::field(FORMAT, field(), "required property is missing")),
    }
}

fn rows<'a>(bytes: &'a [u8], ranges: &[Range<usize>], i: usize) -> &'a [u8] {
    ranges.get(i).and_then(|r| bytes.get(r.clone())).unwrap_or_default()
}

fn plan<'a>(bytes: &'a [u8], header: &PlyHeader) -> Result<Plan<'a>, DecodeError> {
    let (ci, chunk) = required_element(header, "chunk")?;
    let (vi, vertex) = required_element(header, "vertex")?;
    let bounds_at = offsets(chunk, CHUNK_BOUNDS, ScalarType::F32)?;
    let colors_at = if chunk.property_index("min_r").is_some() {
        Some(offsets(chunk, CHUNK_COLORS, ScalarType::F32)?)
    } else {
        None
    };
    let packed_at = offsets(vertex, VERTEX_PACKED, ScalarType::U32)?;
    let sh_index = element_index(header, "sh");
    let upto = [Some(ci), Some(vi), sh_index].into_iter().flatten().max().unwrap_or(vi);
    let ranges = header.binary_layout(bytes.len(), upto, FORMAT)?;
    let count = usize::try_from(vertex.count).unwrap_or(usize::MAX);
    let needed_chunks = count.div_ceil(CHUNK_SIZE);
    if usize::try_from(chunk.count).ok() != Some(needed_chunks) {
        return Err(DecodeError::field(
            FORMAT,
            "element chunk",
            format!(
                "declares {} chunks, but {count} vertices in chunks of {CHUNK_SIZE} need ceil({count}/{CHUNK_SIZE}) = {needed_chunks}",
                chunk.count
            ),
        ));
    }
    let sh = match sh_index {
        Some(si) => Some(plan_sh(&header.elements[si], rows(bytes, &ranges, si), count)?),
        None => None,
    };
    Ok(Plan {
        chunk_rows: rows(bytes, &ranges, ci),
        chunk_row: chunk.row_size().unwrap_or_default(),
        bounds_at,
        colors_at,
        vertex_rows: rows(bytes, &ranges, vi),
        vertex_row: vertex.row_size().unwrap_or_default(),
        packed_at,
        sh,
        count,
    })
}

fn plan_sh<'a>(sh: &PlyElement, rows: &'a [u8], count: usize) -> Result<ShPlan<'a>, DecodeError> {
    let n = sh.properties.iter().filter(|p| p.name.starts_with("f_rest_")).count();
    let degree =
        (n % 3 == 0).then(|| degree_from_rest_coeffs(n / 3)).flatten().filter(|&d| d > 0).ok_or_else(|| {
            DecodeError::field(FORMAT, "element sh", format!("has {n} f_rest properties; expected 9, 24 or 45"))
        })?;
    if usize::try_from(sh.count).ok() != Some(count) {
        return Err(DecodeError::field(
            FORMAT,
            "element sh",
            format!("has {} rows but there are {count} vertices", sh.count),
        ));
    }
    let at = (0..n).map(|j| offset_of(sh, &format!("f_rest_{j}"), ScalarType::U8)).collect::<Result<_, _>>()?;
    Ok(ShPlan { rows, row: sh.row_size().unwrap_or_default(), at, degree })
}

/// Little-endian u32 at `off` in `row`; offsets come from the header's own layout, so they
/// are always inside the row (0 otherwise, never a panic).
fn u32_at(row: &[u8], off: usize) -> u32 {
    row.get(off..).and_then(|s| s.first_chunk::<4>()).map_or(0, |b| u32::from_le_bytes(*b))
}

fn f32_at(row: &[u8], off: usize) -> f32 {
    f32::from_bits(u32_at(row, off))
}

fn vec3_at(row: &[u8], at: &[usize]) -> Vec3 {
    match at {
        [a, b, c, ..] => Vec3::new(f32_at(row, *a), f32_at(row, *b), f32_at(row, *c)),
        _ => Vec3::ZERO,
    }
}

fn read_chunks(plan: &Plan<'_>) -> Vec<Chunk> {
    let b = &plan.bounds_at;
    plan.chunk_rows
        .chunks_exact(plan.chunk_row.max(1))
        .map(|row| Chunk {
            pos_min: vec3_at(row, &b[0..3]),
            pos_max: vec3_at(row, &b[3..6]),
            scale_min: vec3_at(row, &b[6..9]),
            scale_max: vec3_at(row, &b[9..12]),
            color: plan.colors_at.map(|c| (vec3_at(row, &c[0..3]), vec3_at(row, &c[3..6]))),
        })
        .collect()
}

fn unorm(value: u32, shift: u32, bits: u32) -> f32 {
    let max = (1u32 << bits) - 1;
    ((value >> shift) & max) as f32 / max as f32
}

/// 11-10-11 bit unorm triple, x in the top 11 bits.
fn unpack_111011(v: u32) -> Vec3 {
    Vec3::new(unorm(v, 21, 11), unorm(v, 11, 10), unorm(v, 0, 11))
}

fn lerp3(min: Vec3, max: Vec3, t: Vec3) -> Vec3 {
    min * (Vec3::ONE - t) + max * t
}

/// Smallest-three rotation; components are (rot_0..rot_3) = (w, x, y, z).
fn unpack_rotation(v: u32) -> Quat {
    let small = [20, 10, 0].map(|shift| (unorm(v, shift, 10) - 0.5) * ROTATION_NORM);
    let largest = (1.0 - small.iter().map(|c| c * c).sum::<f32>()).max(0.0).sqrt();
    let which = (v >> 30) as usize;
    let mut r = [0.0f32; 4];
    let mut it = small.into_iter();
    for (i, slot) in r.iter_mut().enumerate() {
        *slot = if i == which { largest } else { it.next().unwrap_or(0.0) };
    }
    Quat::from_xyzw(r[1], r[2], r[3], r[0])
}

fn sh_value(v: u8) -> f32 {
    let n = match v {
        0 => 0.0,
        255 => 1.0,
        _ => (f32::from(v) + 0.5) / 256.0,
    };
    (n - 0.5) * SH_RANGE
}

fn decode_vertices(plan: &Plan<'_>, chunks: &[Chunk]) -> GaussianCloud {
    let degree = plan.sh.as_ref().map_or(0, |s| s.degree);
    let mut cloud = GaussianCloud::with_capacity(degree, plan.count);
    let rest = cloud.rest_coeffs();
    let mut rest_buf = vec![Vec3::ZERO; rest];
    let [p_at, r_at, s_at, c_at] = plan.packed_at;
    let vertex_rows = plan.vertex_rows.chunks_exact(plan.vertex_row.max(1));
    for (i, (row, chunk)) in vertex_rows.zip(chunks.iter().flat_map(|c| std::iter::repeat_n(c, CHUNK_SIZE))).enumerate()
    {
        let position = lerp3(chunk.pos_min, chunk.pos_max, unpack_111011(u32_at(row, p_at)));
        let log_scale = lerp3(chunk.scale_min, chunk.scale_max, unpack_111011(u32_at(row, s_at)));
        let color = u32_at(row, c_at);
        let rgb = Vec3::new(unorm(color, 24, 8), unorm(color, 16, 8), unorm(color, 8, 8));
        let rgb = chunk.color.map_or(rgb, |(lo, hi)| lerp3(lo, hi, rgb));
        let dc = (rgb - Vec3::splat(0.5)) / SH_C0;
        if let Some(sh) = &plan.sh {
            fill_rest(sh, i, &mut rest_buf);
        }
        let rotation = unpack_rotation(u32_at(row, r_at));
        cloud.push(position, log_scale, rotation, logit(unorm(color, 0, 8)), dc, &rest_buf);
    }
    cloud
}

/// Channel-major `f_rest[c·R + k]` → coefficient k as (r, g, b).
fn fill_rest(sh: &ShPlan<'_>, i: usize, out: &mut [Vec3]) {
    let row = i.checked_mul(sh.row).and_then(|s| sh.rows.get(s..s + sh.row)).unwrap_or_default();
    let r = out.len();
    for (k, coeff) in out.iter_mut().enumerate() {
        let byte = |c: usize| sh.at.get(c * r + k).and_then(|&o| row.get(o)).copied().map_or(0.0, sh_value);
        *coeff = Vec3::new(byte(0), byte(1), byte(2));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Builds a compressed PLY from raw rows; `sh` is `(property count, bytes per vertex)`.
    fn build(chunks: &[[f32; 18]], vertices: &[[u32; 4]], with_color: bool, sh: Option<(usize, &[u8])>) -> Vec<u8> {
        let mut h = String::from("ply\nformat binary_little_endian 1.0\n");
        h += &format!("element chunk {}\n", chunks.len());
        let names: Vec<&str> =
            CHUNK_BOUNDS.iter().chain(if with_color { &CHUNK_COLORS[..] } else { &[] }).copied().collect();
        names.iter().for_each(|n| h += &format!("property float {n}\n"));
        h += &format!("element vertex {}\n", vertices.len());
        VERTEX_PACKED.iter().for_each(|n| h += &format!("property uint {n}\n"));
        if let Some((n, _)) = sh {
            h += &format!("element sh {}\n", vertices.len());
            (0..n).for_each(|j| h += &format!("property uchar f_rest_{j}\n"));
        }
        h += "end_header\n";
        let mut out = h.into_bytes();
        for c in chunks {
            c.iter().take(names.len()).for_each(|v| out.extend_from_slice(&v.to_le_bytes()));
        }
        vertices.iter().flatten().for_each(|v| out.extend_from_slice(&v.to_le_bytes()));
        if let Some((_, bytes)) = sh {
            out.extend_from_slice(bytes);
        }
        out
    }

    const UNIT_CHUNK: [f32; 18] = [0., 0., 0., 1., 2., 4., -4., -4., -4., 0., 0., 0., 0., 0., 0., 1., 1., 1.];

    fn pack_111011(x: u32, y: u32, z: u32) -> u32 {
        (x << 21) | (y << 11) | z
    }

    #[test]
    fn packed_fields_dequantise_in_chunk_ranges() {
        // Max position, mid scale, identity rotation (largest = w at index 0, others 0.5),
        // RGBA = (255, 0, 128, 255).
        let rot = 512u32; // (512/1023 − 0.5)·√2 ≈ 0.0007
        let v =
            [pack_111011(2047, 1023, 2047), (rot << 20) | (rot << 10) | rot, pack_111011(0, 1023, 2047), 0xFF00_80FF];
        let bytes = build(&[UNIT_CHUNK], &[v], true, None);
        assert!(looks_compressed(&bytes));
        let d = decode(&bytes).unwrap().cloud;
        assert_eq!(d.len(), 1);
        assert!((d.positions[0] - Vec3::new(1.0, 2.0, 4.0)).abs().max_element() < 1e-6);
        assert!((d.log_scales[0] - Vec3::new(-4.0, 0.0, 0.0)).abs().max_element() < 1e-6);
        assert!(d.rotations[0].w > 0.9999 && (d.rotations[0].length() - 1.0).abs() < 1e-3);
        let rgb = d.base_color(0);
        assert!((rgb - Vec3::new(1.0, 0.0, 128.0 / 255.0)).abs().max_element() < 1e-5, "{rgb}");
        assert!(d.opacity_logits[0].is_finite() && d.opacity(0) > 0.9999);
    }

    #[test]
    fn rotation_index_selects_the_largest_component() {
        // which = 3 → rot_3 = z is the reconstructed one: a 180° turn about z.
        let mid = 512u32;
        let q = unpack_rotation((3 << 30) | (mid << 20) | (mid << 10) | mid);
        assert!(q.z > 0.9999, "{q}");
    }

    #[test]
    fn sh_element_is_channel_major() {
        // 9 properties (degree 1): f_rest_{c*3+k}; give each a distinct byte.
        let sh: Vec<u8> = (0..9).map(|j| [0u8, 255, 64][j % 3].wrapping_add((j / 3) as u8)).collect();
        let v = [0, 0, 0, 0x8080_80FF];
        let bytes = build(&[UNIT_CHUNK], &[v], false, Some((9, &sh)));
        let d = decode(&bytes).unwrap().cloud;
        assert_eq!(d.sh_degree, 1);
        let rest = d.rest(0);
        // Coefficient 0 (f_rest_0, f_rest_3, f_rest_6) = bytes (0, 1, 2).
        assert!((rest[0] - Vec3::new(-4.0, sh_value(1), sh_value(2))).abs().max_element() < 1e-6);
        // Coefficient 1, red = f_rest_1 = 255 → +4.
        assert_eq!(rest[1].x, 4.0);
    }

    #[test]
    fn chunk_count_mismatch_names_the_chunk_element() {
        let v = [0u32; 4];
        let bytes = build(&[UNIT_CHUNK, UNIT_CHUNK], &[v; 3], true, None);
        let e = decode(&bytes).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("element chunk"));
        assert!(e.problem.contains("declares 2 chunks") && e.problem.contains("= 1"), "{e}");
    }

    #[test]
    fn truncated_body_and_wrong_types_are_reported() {
        let bytes = build(&[UNIT_CHUNK], &[[0u32; 4]; 2], true, None);
        let e = decode(&bytes[..bytes.len() - 3]).unwrap_err().to_string();
        assert!(e.contains("element vertex") && e.contains("remain"), "{e}");
        let mut bytes = bytes;
        let at = bytes.windows(17).position(|w| w == b"uint packed_scale").unwrap();
        bytes[at..at + 4].copy_from_slice(b" int");
        let e = decode(&bytes).unwrap_err().to_string();
        assert!(e.contains("vertex.packed_scale") && e.contains("`int`"), "{e}");
    }
}
