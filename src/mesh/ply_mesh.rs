//! PLY polygon meshes (Turk 1994, "The PLY Polygon File Format") as collision geometry:
//! the `x`, `y`, `z` of `element vertex` and the `vertex_indices` (or `vertex_index`) list
//! of `element face`, in ascii, binary little- or big-endian.
//!
//! The header is parsed by the splat reader's [`parse_header`]. The body is read element by
//! element in file order; other elements (edges, materials) and other properties (normals,
//! colours, texture coordinates) are read past and ignored. Polygons are fan-triangulated
//! from their first vertex (the winding is kept); every index is checked against the vertex
//! count, every coordinate must be finite. Nothing is reserved from a declared count beyond
//! what the bytes left could hold, so a lying header cannot exhaust memory.

use glam::Vec3;

use super::TriangleMesh;
use super::collision::{CollisionMeshError, MeshFormat};
use crate::splat::SplatFormat;
use crate::splat::ply::{PlyElement, PlyEncoding, ScalarType, parse_header};

/// Fewest bytes one value takes in an ascii body: one digit and one separator.
const MIN_ASCII_VALUE_BYTES: usize = 2;
/// Names the face list goes by: `vertex_indices` (Turk's) and `vertex_index` (Blender, Open3D).
const FACE_LIST_NAMES: [&str; 2] = ["vertex_indices", "vertex_index"];

/// Parses a PLY mesh; `file` names it in errors.
pub fn parse_ply_mesh(bytes: &[u8], file: &str) -> Result<TriangleMesh, CollisionMeshError> {
    let err = |problem: String| CollisionMeshError::invalid(file, MeshFormat::Ply, problem);
    let header = parse_header(bytes, SplatFormat::InriaPly).map_err(|e| match e.field {
        Some(field) => err(format!("{field}: {}", e.problem)),
        None => err(e.problem),
    })?;
    let vertex = header.element("vertex").ok_or_else(|| err("no `element vertex`".into()))?;
    let xyz =
        ["x", "y", "z"].map(|name| vertex.properties.iter().position(|p| p.name == name && p.list_count.is_none()));
    let [Some(ix), Some(iy), Some(iz)] = xyz else {
        return Err(err("element `vertex` needs scalar properties x, y and z".into()));
    };
    let face = header.element("face").ok_or_else(|| err("no `element face` (a point cloud is not a mesh)".into()))?;
    let list = face
        .properties
        .iter()
        .position(|p| FACE_LIST_NAMES.contains(&p.name.as_str()) && p.list_count.is_some())
        .ok_or_else(|| err("element `face` has no `vertex_indices` (or `vertex_index`) list property".into()))?;
    if face.properties[list].ty.is_float() {
        return Err(err(format!(
            "face list `{}` holds {} values, not integers",
            face.properties[list].name,
            face.properties[list].ty.keyword()
        )));
    }

    let body = &bytes[header.body_offset..];
    let mut reader = match header.encoding {
        PlyEncoding::Ascii => {
            let text = std::str::from_utf8(body).map_err(|e| err(format!("ascii body is not text: {e}")))?;
            let first_line = bytes[..header.body_offset].iter().filter(|&&b| b == b'\n').count() + 1;
            let tokens = text
                .lines()
                .enumerate()
                .flat_map(move |(n, l)| l.split_ascii_whitespace().map(move |t| (first_line + n, t)));
            Body::Ascii { tokens: Box::new(tokens), line: first_line }
        }
        PlyEncoding::BinaryLittleEndian => Body::Binary { bytes: body, at: 0, big_endian: false },
        PlyEncoding::BinaryBigEndian => Body::Binary { bytes: body, at: 0, big_endian: true },
    };

    let mut mesh = TriangleMesh::new();
    let mut polygons: Vec<u32> = Vec::new(); // triangles, three entries each
    let mut row_values = Vec::new();
    for element in &header.elements {
        let at = |row: u64, reader: &Body, p: String| {
            err(format!("element `{}` row {row}{}: {p}", element.name, reader.location()))
        };
        let capacity = usize::try_from(element.count)
            .unwrap_or(usize::MAX)
            .min(body.len() / min_row_bytes(element, header.encoding));
        let is_vertex = element.name == "vertex" && std::ptr::eq(element, vertex);
        let is_face = element.name == "face" && std::ptr::eq(element, face);
        if is_vertex {
            mesh.positions.reserve(capacity);
        }
        for row in 0..element.count {
            let mut xyz = [0.0f64; 3];
            for (k, property) in element.properties.iter().enumerate() {
                row_values.clear();
                if let Some(count_ty) = property.list_count {
                    let n = reader.read(count_ty).map_err(|p| at(row, &reader, p))?;
                    if n < 0.0 {
                        return Err(at(row, &reader, format!("list `{}` has length {n}", property.name)));
                    }
                    for _ in 0..n as u64 {
                        row_values.push(reader.read(property.ty).map_err(|p| at(row, &reader, p))?);
                    }
                } else {
                    row_values.push(reader.read(property.ty).map_err(|p| at(row, &reader, p))?);
                }
                if let Some(axis) = [ix, iy, iz].iter().position(|&i| i == k).filter(|_| is_vertex) {
                    if !row_values[0].is_finite() {
                        return Err(at(row, &reader, format!("{} = {} is not finite", property.name, row_values[0])));
                    }
                    xyz[axis] = row_values[0];
                } else if is_face && k == list {
                    fan(&row_values, &mut polygons).map_err(|p| at(row, &reader, p))?;
                }
            }
            if is_vertex {
                mesh.positions.push(Vec3::new(xyz[0] as f32, xyz[1] as f32, xyz[2] as f32));
            }
        }
    }
    let n = mesh.positions.len();
    if let Some(k) = polygons.iter().position(|&i| i as usize >= n) {
        return Err(err(format!("face index {} (triangle {}) is out of range: {n} vertices", polygons[k], k / 3)));
    }
    mesh.indices = polygons.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
    Ok(mesh)
}

/// Appends the fan triangles of one polygon.
fn fan(values: &[f64], out: &mut Vec<u32>) -> Result<(), String> {
    if values.len() < 3 {
        return Err(format!("a face needs at least 3 vertices, found {}", values.len()));
    }
    let mut indices = Vec::with_capacity(values.len());
    for &v in values {
        if v < 0.0 || v.fract() != 0.0 || v > f64::from(u32::MAX) {
            return Err(format!("vertex index {v} is not a valid index"));
        }
        indices.push(v as u32);
    }
    for pair in indices[1..].windows(2) {
        out.extend_from_slice(&[indices[0], pair[0], pair[1]]);
    }
    Ok(())
}

/// Fewest bytes one row of `element` can take, so a declared count can be bounded.
fn min_row_bytes(element: &PlyElement, encoding: PlyEncoding) -> usize {
    let bytes = match encoding {
        PlyEncoding::Ascii => MIN_ASCII_VALUE_BYTES * element.properties.len(),
        _ => element.properties.iter().map(|p| p.list_count.unwrap_or(p.ty).size()).sum(),
    };
    bytes.max(1)
}

/// The body being read.
enum Body<'a> {
    /// Tokens of an ascii body with their 1-based line numbers.
    Ascii {
        /// The tokens still to read.
        tokens: Box<dyn Iterator<Item = (usize, &'a str)> + 'a>,
        /// Line of the last token read.
        line: usize,
    },
    /// A binary body and the read position.
    Binary { bytes: &'a [u8], at: usize, big_endian: bool },
}

impl Body<'_> {
    /// The next value, widened to f64 (exact for every PLY type).
    fn read(&mut self, ty: ScalarType) -> Result<f64, String> {
        match self {
            Body::Ascii { tokens, line } => {
                let (token_line, token) =
                    tokens.next().ok_or("the body ends early (truncated file or lying header)")?;
                *line = token_line;
                let v: f64 = token.parse().map_err(|_| format!("`{token}` is not a number"))?;
                if !ty.is_float() && v.fract() != 0.0 {
                    return Err(format!("`{token}` is not an integer ({} expected)", ty.keyword()));
                }
                Ok(v)
            }
            Body::Binary { bytes, at, big_endian } => {
                let size = ty.size();
                let raw = bytes.get(*at..*at + size).ok_or_else(|| {
                    format!("the body ends early at byte {} of {} (truncated file or lying header)", *at, bytes.len())
                })?;
                *at += size;
                let mut b = [0u8; 8];
                b[..size].copy_from_slice(raw);
                if *big_endian {
                    b[..size].reverse();
                }
                Ok(match ty {
                    ScalarType::I8 => f64::from(b[0] as i8),
                    ScalarType::U8 => f64::from(b[0]),
                    ScalarType::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
                    ScalarType::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
                    ScalarType::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                    ScalarType::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                    ScalarType::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                    ScalarType::F64 => f64::from_le_bytes(b),
                })
            }
        }
    }

    fn location(&self) -> String {
        match self {
            Body::Ascii { line, .. } => format!(" (line {line})"),
            Body::Binary { at, .. } => format!(" (body byte {at})"),
        }
    }
}
