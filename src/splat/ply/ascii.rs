//! ASCII PLY bodies: one row per line, whitespace-separated numbers.

use glam::{Quat, Vec3};

use super::{ColumnMap, FORMAT, PlyHeader, ScalarType, scatter_rest};
use crate::splat::{DecodeError, GaussianCloud};

/// Smallest possible ASCII row: one digit and one separator per property. Used to bound
/// the reservation by what the body can actually contain.
const MIN_ASCII_BYTES_PER_VALUE: usize = 2;

pub(super) fn decode_ascii(
    bytes: &[u8],
    header: &PlyHeader,
    vertex_index: usize,
    map: &ColumnMap,
) -> Result<GaussianCloud, DecodeError> {
    let body = std::str::from_utf8(&bytes[header.body_offset..])
        .map_err(|e| DecodeError::field(FORMAT, "body", format!("ASCII body is not valid text ({e})")))?;
    let mut lines = body.lines().filter(|l| !l.trim().is_empty());
    for e in &header.elements[..vertex_index] {
        for row in 0..e.count {
            lines.next().ok_or_else(|| {
                DecodeError::field(FORMAT, format!("element {}", e.name), format!("truncated body: row {row} missing"))
            })?;
        }
    }
    let vertex = &header.elements[vertex_index];
    let nprops = vertex.properties.len();
    let bound = body.len() / (MIN_ASCII_BYTES_PER_VALUE * nprops.max(1));
    let n = usize::try_from(vertex.count).unwrap_or(usize::MAX);
    if n > bound {
        return Err(DecodeError::field(
            FORMAT,
            "element vertex",
            format!("header declares {n} vertices but the {}-byte ASCII body can hold at most {bound}", body.len()),
        ));
    }
    crate::splat::plan_cloud(FORMAT, map.degree, n, 0)?;
    let rest = map.rest();
    let mut cloud = GaussianCloud::with_capacity(map.degree, n);
    let mut values = vec![0.0f32; nprops];
    let mut v = vec![0.0f32; map.columns.len()];
    let mut rest_buf = vec![Vec3::ZERO; rest];
    for row in 0..n {
        let line = lines.next().ok_or_else(|| {
            DecodeError::field(FORMAT, "element vertex", format!("truncated body: vertex {row} of {n} is missing"))
        })?;
        let mut words = line.split_ascii_whitespace();
        for (p, slot) in vertex.properties.iter().zip(values.iter_mut()) {
            let w = words.next().ok_or_else(|| {
                DecodeError::field(FORMAT, &p.name, format!("vertex {row}: the row ends before this property"))
            })?;
            // Parse at the declared precision so float values round-trip exactly.
            let parsed = if p.ty == ScalarType::F64 { w.parse::<f64>().map(|x| x as f32) } else { w.parse::<f32>() };
            *slot = parsed
                .map_err(|_| DecodeError::field(FORMAT, &p.name, format!("vertex {row}: `{w}` is not a number")))?;
        }
        for (dst, &(i, _)) in v.iter_mut().zip(&map.columns) {
            *dst = values[i];
        }
        scatter_rest(&v[14..], &mut rest_buf);
        cloud.push(
            Vec3::new(v[0], v[1], v[2]),
            Vec3::new(v[3], v[4], v[5]),
            Quat::from_xyzw(v[7], v[8], v[9], v[6]),
            v[10],
            Vec3::new(v[11], v[12], v[13]),
            &rest_buf,
        );
    }
    Ok(cloud)
}
