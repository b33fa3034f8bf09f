//! Wavefront OBJ for triangle meshes: a writer and a strict reader.
//!
//! The writer emits `v x y z` lines (Rust's shortest round-trip float formatting, so
//! write → parse is bit-exact) and 1-based `f a b c` lines. The reader takes `v` and `f`
//! lines and ignores every other kind (`vt`, `vn`, `o`, `g`, `s`, `usemtl`, `mtllib`, ...)
//! and `#` comments. Faces accept the `v`, `v/vt`, `v/vt/vn` and `v//vn` forms and
//! negative (relative) indices; polygons are fan-triangulated from their first vertex.
//! Indices refer to the vertices defined *before* the face, as the format intends; an index
//! outside them, a coordinate that is not a number, or a non-finite coordinate is an error
//! naming the file and line.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use glam::Vec3;

use super::TriangleMesh;
use crate::splat::write_atomically;

/// What is wrong with one line of an OBJ file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObjProblem {
    /// A `v` line with fewer than three coordinates.
    #[error("a vertex needs 3 coordinates, found {found}")]
    MissingCoordinates {
        /// Coordinates present.
        found: usize,
    },
    /// A coordinate that does not parse as a number.
    #[error("coordinate `{token}` is not a number")]
    NotANumber {
        /// The offending text.
        token: String,
    },
    /// A coordinate that parses but is NaN or infinite.
    #[error("coordinate `{token}` is not finite")]
    NonFinite {
        /// The offending text.
        token: String,
    },
    /// A face entry whose vertex index is not an integer.
    #[error("face entry `{token}` has no integer vertex index")]
    NotAnIndex {
        /// The offending face entry.
        token: String,
    },
    /// Vertex index 0 (OBJ counts from 1).
    #[error("vertex index 0 is invalid (OBJ indices start at 1)")]
    ZeroIndex,
    /// A vertex index outside the vertices defined so far.
    #[error("vertex index {index} is out of range: {defined} vertices are defined before this face")]
    IndexOutOfRange {
        /// The index as written.
        index: i64,
        /// Vertices defined before the face.
        defined: usize,
    },
    /// A face with fewer than three vertices.
    #[error("a face needs at least 3 vertices, found {found}")]
    TooFewFaceVertices {
        /// Vertices present.
        found: usize,
    },
}

/// Errors of OBJ input and output.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    /// A line of the file is malformed.
    #[error("{file}:{line}: {problem}")]
    Obj {
        /// The file (or the name the text was given).
        file: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        #[source]
        problem: ObjProblem,
    },
    /// The file could not be read or written.
    #[error("{path}: {action}: {source}", path = path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// "cannot read" or "cannot write".
        action: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}

impl TriangleMesh {
    /// The mesh as OBJ text: a comment header, `v` lines, then 1-based `f` lines.
    pub fn to_obj_string(&self) -> String {
        let mut out = String::with_capacity(32 * (self.positions.len() + self.indices.len()) + 64);
        // Writing to a String cannot fail; the results are ignored for that reason.
        let _ = writeln!(
            out,
            "# bevy_splat_weather TriangleMesh: {} vertices, {} triangles",
            self.positions.len(),
            self.indices.len()
        );
        for p in &self.positions {
            let _ = writeln!(out, "v {} {} {}", p.x, p.y, p.z);
        }
        for [a, b, c] in &self.indices {
            let _ = writeln!(out, "f {} {} {}", u64::from(*a) + 1, u64::from(*b) + 1, u64::from(*c) + 1);
        }
        out
    }

    /// Writes the mesh as OBJ, atomically (a temporary file, then a rename).
    pub fn write_obj(&self, path: &Path) -> Result<(), MeshError> {
        write_atomically(path, self.to_obj_string().as_bytes()).map_err(|source| MeshError::Io {
            path: path.to_path_buf(),
            action: "cannot write",
            source,
        })
    }
}

/// Reads an OBJ file; see [`parse_obj`].
pub fn read_obj(path: &Path) -> Result<TriangleMesh, MeshError> {
    let text = std::fs::read_to_string(path).map_err(|source| MeshError::Io {
        path: path.to_path_buf(),
        action: "cannot read",
        source,
    })?;
    parse_obj(&text, &path.display().to_string())
}

/// Parses OBJ text into a triangle mesh; `source_name` names the text in errors.
pub fn parse_obj(text: &str, source_name: &str) -> Result<TriangleMesh, MeshError> {
    let mut mesh = TriangleMesh::new();
    for (number, raw) in text.lines().enumerate() {
        let content = raw.split('#').next().unwrap_or_default();
        let mut tokens = content.split_whitespace();
        let result = match tokens.next() {
            Some("v") => parse_vertex(tokens).map(|v| {
                mesh.positions.push(v);
            }),
            Some("f") => parse_face(tokens, mesh.positions.len()).map(|polygon| fan_triangulate(&mut mesh, &polygon)),
            _ => Ok(()),
        };
        result.map_err(|problem| MeshError::Obj { file: source_name.to_string(), line: number + 1, problem })?;
    }
    Ok(mesh)
}

/// The x, y, z of a `v` line (a fourth `w` or trailing vertex colours are ignored).
fn parse_vertex<'a>(tokens: impl Iterator<Item = &'a str>) -> Result<Vec3, ObjProblem> {
    let coords: Vec<&str> = tokens.take(3).collect();
    if coords.len() < 3 {
        return Err(ObjProblem::MissingCoordinates { found: coords.len() });
    }
    let mut xyz = [0.0f32; 3];
    for (slot, token) in xyz.iter_mut().zip(&coords) {
        *slot = parse_coordinate(token)?;
    }
    Ok(Vec3::from_array(xyz))
}

fn parse_coordinate(token: &str) -> Result<f32, ObjProblem> {
    let value: f32 = token.parse().map_err(|_| ObjProblem::NotANumber { token: token.to_string() })?;
    if value.is_finite() { Ok(value) } else { Err(ObjProblem::NonFinite { token: token.to_string() }) }
}

/// The 0-based vertex indices of an `f` line, given `defined` vertices so far.
fn parse_face<'a>(tokens: impl Iterator<Item = &'a str>, defined: usize) -> Result<Vec<u32>, ObjProblem> {
    let polygon = tokens.map(|token| parse_face_vertex(token, defined)).collect::<Result<Vec<u32>, _>>()?;
    if polygon.len() < 3 {
        return Err(ObjProblem::TooFewFaceVertices { found: polygon.len() });
    }
    Ok(polygon)
}

/// One face entry (`v`, `v/vt`, `v/vt/vn` or `v//vn`): its resolved 0-based vertex index.
fn parse_face_vertex(token: &str, defined: usize) -> Result<u32, ObjProblem> {
    let vertex = token.split('/').next().unwrap_or_default();
    let index: i64 = vertex.parse().map_err(|_| ObjProblem::NotAnIndex { token: token.to_string() })?;
    let out_of_range = || ObjProblem::IndexOutOfRange { index, defined };
    let zero_based = match index {
        0 => return Err(ObjProblem::ZeroIndex),
        i if i > 0 => i - 1,
        i => i64::try_from(defined).map_err(|_| out_of_range())? + i,
    };
    if zero_based < 0 || zero_based >= i64::try_from(defined).unwrap_or(i64::MAX) {
        return Err(out_of_range());
    }
    u32::try_from(zero_based).map_err(|_| out_of_range())
}

fn fan_triangulate(mesh: &mut TriangleMesh, polygon: &[u32]) {
    for pair in polygon[1..].windows(2) {
        mesh.indices.push([polygon[0], pair[0], pair[1]]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::ellipsoid;

    fn obj_error(text: &str) -> (usize, ObjProblem, String) {
        match parse_obj(text, "bad.obj") {
            Err(e @ MeshError::Obj { .. }) => {
                let message = e.to_string();
                let MeshError::Obj { line, problem, .. } = e else { unreachable!() };
                (line, problem, message)
            }
            other => panic!("expected an OBJ error, got {other:?}"),
        }
    }

    #[test]
    fn write_then_parse_gives_the_same_triangles_bit_for_bit() {
        let mesh = ellipsoid(Vec3::new(0.1, -2.5, 1e-3), Vec3::new(0.7, 0.3, 1.3), 7, 11);
        let back = parse_obj(&mesh.to_obj_string(), "mem").expect("own output parses");
        assert_eq!(back.indices, mesh.indices);
        let bits =
            |m: &TriangleMesh| m.positions.iter().flat_map(|p| p.to_array().map(f32::to_bits)).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&mesh));
    }

    #[test]
    fn write_obj_then_read_obj_round_trips_through_a_file() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("mesh.obj");
        let mesh = ellipsoid(Vec3::ONE, Vec3::splat(0.5), 4, 6);
        mesh.write_obj(&path).expect("write");
        assert_eq!(read_obj(&path).expect("read"), mesh);
        let missing = read_obj(&dir.path().join("missing.obj")).expect_err("no such file");
        assert!(missing.to_string().contains("missing.obj"), "{missing}");
    }

    #[test]
    fn face_forms_negative_indices_and_polygons_are_understood() {
        let text = "# a unit quad and a triangle\nmtllib x.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0 1.0\nv 0 1 0 0.5 0.5 0.5\n\
                    vt 0 0\nvn 0 0 1\ng quad\nf 1/1/1 2/1/1 3/1/1 4/1/1\ns off\nf -4//1 -3//1 -1//1 # comment\nf 1/1 2/1 3/1\r\n";
        let mesh = parse_obj(text, "ok.obj").expect("valid");
        assert_eq!(mesh.positions.len(), 4);
        assert_eq!(mesh.indices, vec![[0, 1, 2], [0, 2, 3], [0, 1, 3], [0, 1, 2]]);
    }

    #[test]
    fn an_out_of_range_index_names_the_line() {
        let (line, problem, message) = obj_error("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n");
        assert_eq!((line, problem), (4, ObjProblem::IndexOutOfRange { index: 4, defined: 3 }));
        assert!(message.starts_with("bad.obj:4: vertex index 4 is out of range"), "{message}");
        assert_eq!(obj_error("v 0 0 0\nf -1 -2 -1").1, ObjProblem::IndexOutOfRange { index: -2, defined: 1 });
        assert_eq!(obj_error("v 0 0 0\nf 0 1 1").1, ObjProblem::ZeroIndex);
        assert_eq!(obj_error("v 0 0 0\nf 1 x/1 1").1, ObjProblem::NotAnIndex { token: "x/1".into() });
        assert_eq!(obj_error("v 0 0 0\n\nf 1 1").0, 3);
    }

    #[test]
    fn a_non_number_or_nan_coordinate_names_the_line() {
        let (line, problem, message) = obj_error("v 0 0 0\nv 1 zero 0\n");
        assert_eq!((line, problem), (2, ObjProblem::NotANumber { token: "zero".into() }));
        assert!(message.starts_with("bad.obj:2:"), "{message}");
        let (line, problem, _) = obj_error("# header\nv 0 0 0\nv NaN 0 0\n");
        assert_eq!((line, problem), (3, ObjProblem::NonFinite { token: "NaN".into() }));
        assert_eq!(obj_error("v 1 inf 0").1, ObjProblem::NonFinite { token: "inf".into() });
        assert_eq!(obj_error("v 1 2").1, ObjProblem::MissingCoordinates { found: 2 });
    }
}
