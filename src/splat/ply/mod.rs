//! INRIA 3DGS PLY: the format `gaussian-splatting` trains into (Kerbl et al. 2023,
//! `scene/gaussian_model.py`).
//!
//! One `vertex` element with `x y z`, optional `nx ny nz`, `f_dc_0..2`, `f_rest_0..M`
//! (M + 1 ∈ {0, 9, 24, 45}, **channel-major**: `f_rest[c * R + k]` is coefficient k + 1 of
//! channel c, R = M / 3), `opacity` (logit), `scale_0..2` (log), `rot_0..3` (w, x, y, z,
//! not normalised). Property order is free, `float` or `double`, and unknown properties
//! (normals, SuperSplat extras) are ignored. Bodies may be ASCII or binary of either
//! endianness. Other elements may precede or follow the vertex element.
//!
//! The binary decoder checks the declared count against the file size before reserving
//! anything, then decodes rows in parallel chunks straight into the structure of arrays.

pub mod header;

mod ascii;
mod encode;

use glam::{Quat, Vec3};
use rayon::prelude::*;

pub use encode::{encode, encode_binary};
pub use header::{PlyElement, PlyEncoding, PlyHeader, PlyProperty, ScalarType, parse_header};

use super::sh::{degree_from_rest_coeffs, sh_rest_coeffs};
use super::{DecodeError, Decoded, GaussianCloud, SplatFormat};

const FORMAT: SplatFormat = SplatFormat::InriaPly;

/// The scalar properties every Gaussian needs, in the canonical column order used below.
pub const REQUIRED_PROPERTIES: [&str; 14] = [
    "x", "y", "z", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3", "opacity", "f_dc_0", "f_dc_1",
    "f_dc_2",
];

/// Rows decoded per parallel task: large enough to amortise scheduling (~250 KB of SH3
/// rows), small enough to balance two to sixteen cores on a 50k-Gaussian file.
const ROWS_PER_TASK: usize = 4096;

/// Where each canonical value sits in a row.
#[derive(Debug, Clone)]
struct ColumnMap {
    /// (index in the element's property list, type) for the 14 required values followed by
    /// the `3 * R` rest coefficients in file order (`f_rest_0..`).
    columns: Vec<(usize, ScalarType)>,
    degree: u8,
}

impl ColumnMap {
    fn for_element(vertex: &PlyElement) -> Result<Self, DecodeError> {
        if let Some(p) = vertex.properties.iter().find(|p| p.list_count.is_some()) {
            return Err(DecodeError::field(
                FORMAT,
                &p.name,
                "list property in element `vertex`: Gaussian PLYs have scalar properties only",
            ));
        }
        let lookup = |name: &str| -> Result<(usize, ScalarType), DecodeError> {
            let i = vertex
                .property_index(name)
                .ok_or_else(|| DecodeError::field(FORMAT, name, "missing required property in element `vertex`"))?;
            let ty = vertex.properties[i].ty;
            if !ty.is_float() {
                return Err(DecodeError::field(
                    FORMAT,
                    name,
                    format!("property has type `{}`; expected `float` or `double`", ty.keyword()),
                ));
            }
            Ok((i, ty))
        };
        let mut columns = REQUIRED_PROPERTIES.iter().map(|n| lookup(n)).collect::<Result<Vec<_>, _>>()?;
        let rest_total = vertex.properties.iter().filter(|p| p.name.starts_with("f_rest_")).count();
        let degree =
            (rest_total % 3 == 0).then(|| degree_from_rest_coeffs(rest_total / 3)).flatten().ok_or_else(|| {
                DecodeError::field(
                    FORMAT,
                    "f_rest",
                    format!("{rest_total} `f_rest_*` properties; expected 0, 9, 24 or 45 (SH degree 0–3)"),
                )
            })?;
        for k in 0..rest_total {
            columns.push(lookup(&format!("f_rest_{k}"))?);
        }
        Ok(Self { columns, degree })
    }

    fn rest(&self) -> usize {
        sh_rest_coeffs(self.degree)
    }
}

/// Decodes an INRIA PLY of any encoding.
pub fn decode(bytes: &[u8]) -> Result<Decoded, DecodeError> {
    let header = parse_header(bytes, FORMAT)?;
    let vertex_index = header
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| DecodeError::field(FORMAT, "element vertex", "the file has no `vertex` element"))?;
    let vertex = &header.elements[vertex_index];
    let map = ColumnMap::for_element(vertex)?;
    let cloud = match header.encoding {
        PlyEncoding::Ascii => ascii::decode_ascii(bytes, &header, vertex_index, &map)?,
        enc => {
            let ranges = header.binary_layout(bytes.len(), vertex_index, FORMAT)?;
            let body = &bytes[ranges[vertex_index].clone()];
            // The count is bounded by the file by now; the memory limit comes next.
            super::plan_cloud(FORMAT, map.degree, usize::try_from(vertex.count).unwrap_or(usize::MAX), 0)?;
            decode_binary(body, vertex, &map, enc == PlyEncoding::BinaryBigEndian)
        }
    };
    let detail = format!(
        "{}, {} properties per vertex, SH degree {}",
        header.encoding.keyword(),
        vertex.properties.len(),
        map.degree
    );
    Ok(Decoded { cloud, detail })
}

/// Reads one scalar at `off` as f32. `off + size` is within `row` by construction.
#[inline]
fn read_scalar(row: &[u8], off: usize, ty: ScalarType, big_endian: bool) -> f32 {
    macro_rules! get {
        ($t:ty, $n:expr) => {{
            let mut b = [0u8; $n];
            b.copy_from_slice(&row[off..off + $n]);
            if big_endian { <$t>::from_be_bytes(b) } else { <$t>::from_le_bytes(b) }
        }};
    }
    match ty {
        ScalarType::F32 => get!(f32, 4),
        ScalarType::F64 => get!(f64, 8) as f32,
        ScalarType::I8 => row[off] as i8 as f32,
        ScalarType::U8 => f32::from(row[off]),
        ScalarType::I16 => f32::from(get!(i16, 2)),
        ScalarType::U16 => f32::from(get!(u16, 2)),
        ScalarType::I32 => get!(i32, 4) as f32,
        ScalarType::U32 => get!(u32, 4) as f32,
    }
}

fn decode_binary(body: &[u8], vertex: &PlyElement, map: &ColumnMap, big_endian: bool) -> GaussianCloud {
    let row_size = vertex.row_size().unwrap_or(0);
    let n = body.len().checked_div(row_size).unwrap_or(0);
    // Byte offset of each property inside a row.
    let mut offsets = Vec::with_capacity(vertex.properties.len());
    let mut off = 0;
    for p in &vertex.properties {
        offsets.push(off);
        off += p.ty.size();
    }
    let cols: Vec<(usize, ScalarType)> = map.columns.iter().map(|&(i, ty)| (offsets[i], ty)).collect();
    let rest = map.rest();

    // Zeroed allocations come straight from the OS (no memset pass over ~250 MB for a 1M SH3
    // file); every element is overwritten below.
    let mut cloud = GaussianCloud {
        positions: zeroed_vec3(n),
        log_scales: zeroed_vec3(n),
        rotations: vec![Quat::IDENTITY; n], // 16-byte aligned: cannot reuse an f32 allocation
        opacity_logits: vec![0.0; n],
        sh_dc: zeroed_vec3(n),
        sh_rest: zeroed_vec3(n * rest),
        sh_degree: map.degree,
    };
    let tasks: Vec<_> = body
        .chunks(ROWS_PER_TASK * row_size.max(1))
        .zip(cloud.positions.chunks_mut(ROWS_PER_TASK))
        .zip(cloud.log_scales.chunks_mut(ROWS_PER_TASK))
        .zip(cloud.rotations.chunks_mut(ROWS_PER_TASK))
        .zip(cloud.opacity_logits.chunks_mut(ROWS_PER_TASK))
        .zip(cloud.sh_dc.chunks_mut(ROWS_PER_TASK))
        .zip(cloud.sh_rest.chunks_mut((ROWS_PER_TASK * rest).max(1)).map(Some).chain(std::iter::repeat_with(|| None)))
        .collect();
    tasks.into_par_iter().for_each(|((((((rows, pos), scl), rot), opa), dc), sh)| {
        let mut v = [0.0f32; 14 + 45];
        let mut sh = sh;
        for (r, row) in rows.chunks_exact(row_size).enumerate() {
            for (slot, &(o, ty)) in v.iter_mut().zip(&cols) {
                *slot = read_scalar(row, o, ty, big_endian);
            }
            pos[r] = Vec3::new(v[0], v[1], v[2]);
            scl[r] = Vec3::new(v[3], v[4], v[5]);
            rot[r] = Quat::from_xyzw(v[7], v[8], v[9], v[6]);
            opa[r] = v[10];
            dc[r] = Vec3::new(v[11], v[12], v[13]);
            if let Some(sh) = sh.as_deref_mut() {
                scatter_rest(&v[14..14 + 3 * rest], &mut sh[r * rest..(r + 1) * rest]);
            }
        }
    });
    cloud
}

/// `n` zero vectors, allocated zeroed (`Vec3` is three packed f32s, so the cast cannot fail;
/// the fallback only keeps this panic-free).
fn zeroed_vec3(n: usize) -> Vec<Vec3> {
    bytemuck::allocation::try_cast_vec(vec![0.0f32; 3 * n]).unwrap_or_else(|_| vec![Vec3::ZERO; n])
}

/// Channel-major `f_rest[c * R + k]` → `out[k] = (r, g, b)`.
fn scatter_rest(file_order: &[f32], out: &mut [Vec3]) {
    let r = out.len();
    for (k, o) in out.iter_mut().enumerate() {
        *o = Vec3::new(file_order[k], file_order[r + k], file_order[2 * r + k]);
    }
}

#[cfg(test)]
mod tests;
