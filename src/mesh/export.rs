//! Writing collision meshes: glTF 2.0 binary (`.glb`) and binary little-endian PLY, both
//! read back by [`crate::mesh::load_collision_mesh`]; written atomically (temporary file in
//! the same folder, then a rename), so a reader never sees half a file.
//!
//! **GLB** (Khronos glTF 2.0 §4.4): a 12-byte header (`glTF`, version 2, total length), a
//! JSON chunk padded with spaces to 4 bytes and a BIN chunk padded with zeros. The JSON is
//! built and serialised with `gltf-json`. One buffer holds `POSITION` (f32 VEC3, with the
//! `min`/`max` the specification requires), optionally `NORMAL` (f32 VEC3), then u32
//! indices; one mesh with one TRIANGLES primitive, one node, one scene.
//!
//! **PLY** (Turk 1994): `format binary_little_endian 1.0`, `element vertex` with float
//! `x y z` (and `nx ny nz`), `element face` with a `uchar`-counted `int` list
//! `vertex_indices`, the layout Open3D and 2DGS write (`fuse_post.ply`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use glam::Vec3;
use gltf_json as json;
use json::validation::{Checked, USize64};

use crate::mesh::TriangleMesh;
use crate::splat::write_atomically;

/// Errors of writing a mesh file.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The file could not be written.
    #[error("{path}: cannot write: {source}", path = path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The extension names no format we write.
    #[error("{path}: unknown mesh extension; write .glb or .ply", path = path.display())]
    UnknownExtension {
        /// The file.
        path: PathBuf,
    },
    /// The mesh cannot be stored as given.
    #[error("cannot export the mesh: {problem}")]
    Unwritable {
        /// What is wrong.
        problem: String,
    },
}

/// Formats [`write_mesh`] picks by extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExportFormat {
    /// glTF 2.0 binary.
    Glb,
    /// Binary PLY.
    Ply,
}

impl ExportFormat {
    /// The format of `path`'s extension (`glb`, `ply`, any case).
    pub fn from_path(path: &Path) -> Option<Self> {
        match path.extension()?.to_str()?.to_ascii_lowercase().as_str() {
            "glb" => Some(Self::Glb),
            "ply" => Some(Self::Ply),
            _ => None,
        }
    }
}

fn check(mesh: &TriangleMesh, normals: Option<&[Vec3]>) -> Result<(), ExportError> {
    let unwritable = |problem: String| Err(ExportError::Unwritable { problem });
    if let Some(n) = normals
        && n.len() != mesh.positions.len()
    {
        return unwritable(format!("{} normals for {} vertices", n.len(), mesh.positions.len()));
    }
    let count = mesh.positions.len();
    if let Some(t) = mesh.indices.iter().position(|t| t.iter().any(|&i| i as usize >= count)) {
        return unwritable(format!("triangle {t} {:?} indexes past the {count} vertices", mesh.indices[t]));
    }
    if let Some(v) = mesh.positions.iter().position(|p| !p.is_finite()) {
        return unwritable(format!("vertex {v} is not finite ({})", mesh.positions[v]));
    }
    Ok(())
}

/// Writes `mesh` (and its vertex normals, when given) as `.glb` or `.ply`, chosen by
/// `path`'s extension.
pub fn write_mesh(path: &Path, mesh: &TriangleMesh, normals: Option<&[Vec3]>) -> Result<(), ExportError> {
    let bytes = match ExportFormat::from_path(path) {
        Some(ExportFormat::Glb) => glb_bytes(mesh, normals)?,
        Some(ExportFormat::Ply) => ply_bytes(mesh, normals)?,
        None => return Err(ExportError::UnknownExtension { path: path.to_path_buf() }),
    };
    write_atomically(path, &bytes).map_err(|source| ExportError::Io { path: path.to_path_buf(), source })
}

fn push_vec3s(bin: &mut Vec<u8>, values: &[Vec3]) {
    bin.reserve(12 * values.len());
    for v in values {
        bin.extend_from_slice(bytemuck::bytes_of(&v.to_array()));
    }
}

fn vec3_accessor(view: json::Index<json::buffer::View>, count: usize, bounds: Option<(Vec3, Vec3)>) -> json::Accessor {
    let to_value = |v: Vec3| json::Value::from(v.to_array().to_vec());
    json::Accessor {
        buffer_view: Some(view),
        byte_offset: None,
        count: USize64::from(count),
        component_type: Checked::Valid(json::accessor::GenericComponentType(json::accessor::ComponentType::F32)),
        extensions: None,
        extras: Default::default(),
        type_: Checked::Valid(json::accessor::Type::Vec3),
        min: bounds.map(|(lo, _)| to_value(lo)),
        max: bounds.map(|(_, hi)| to_value(hi)),
        name: None,
        normalized: false,
        sparse: None,
    }
}

fn view(
    buffer: json::Index<json::Buffer>,
    offset: usize,
    length: usize,
    target: json::buffer::Target,
) -> json::buffer::View {
    json::buffer::View {
        buffer,
        byte_length: USize64::from(length),
        byte_offset: Some(USize64::from(offset)),
        byte_stride: None,
        name: None,
        target: Some(Checked::Valid(target)),
        extensions: None,
        extras: Default::default(),
    }
}

/// The `.glb` bytes of `mesh` (see the module notes).
pub fn glb_bytes(mesh: &TriangleMesh, normals: Option<&[Vec3]>) -> Result<Vec<u8>, ExportError> {
    check(mesh, normals)?;
    let mut bin = Vec::new();
    push_vec3s(&mut bin, &mesh.positions);
    let normals_at = bin.len();
    if let Some(n) = normals {
        push_vec3s(&mut bin, n);
    }
    let indices_at = bin.len();
    bin.reserve(12 * mesh.indices.len());
    for t in &mesh.indices {
        bin.extend_from_slice(bytemuck::bytes_of(t));
    }
    let bin_len = bin.len();

    let mut root = json::Root {
        asset: json::Asset {
            generator: Some(format!("bevy_splat_weather {}", env!("CARGO_PKG_VERSION"))),
            ..Default::default()
        },
        ..Default::default()
    };
    let buffer = root.push(json::Buffer {
        byte_length: USize64::from(bin_len),
        name: None,
        uri: None,
        extensions: None,
        extras: Default::default(),
    });
    let bounds = mesh.bounds().map(|b| (b.min, b.max));
    let positions_view = root.push(view(buffer, 0, 12 * mesh.positions.len(), json::buffer::Target::ArrayBuffer));
    let positions = root.push(vec3_accessor(positions_view, mesh.positions.len(), bounds));
    let mut attributes = BTreeMap::new();
    attributes.insert(Checked::Valid(json::mesh::Semantic::Positions), positions);
    if let Some(n) = normals {
        let v = root.push(view(buffer, normals_at, 12 * n.len(), json::buffer::Target::ArrayBuffer));
        let normals = root.push(vec3_accessor(v, n.len(), None));
        attributes.insert(Checked::Valid(json::mesh::Semantic::Normals), normals);
    }
    let indices_view =
        root.push(view(buffer, indices_at, 12 * mesh.indices.len(), json::buffer::Target::ElementArrayBuffer));
    let indices = root.push(json::Accessor {
        buffer_view: Some(indices_view),
        byte_offset: None,
        count: USize64::from(3 * mesh.indices.len()),
        component_type: Checked::Valid(json::accessor::GenericComponentType(json::accessor::ComponentType::U32)),
        extensions: None,
        extras: Default::default(),
        type_: Checked::Valid(json::accessor::Type::Scalar),
        min: None,
        max: None,
        name: None,
        normalized: false,
        sparse: None,
    });
    let primitive = json::mesh::Primitive {
        attributes,
        extensions: None,
        extras: Default::default(),
        indices: Some(indices),
        material: None,
        mode: Checked::Valid(json::mesh::Mode::Triangles),
        targets: None,
    };
    let mesh_index = root.push(json::Mesh {
        extensions: None,
        extras: Default::default(),
        name: Some("collision".into()),
        primitives: vec![primitive],
        weights: None,
    });
    let node = root.push(json::Node { mesh: Some(mesh_index), name: Some("collision".into()), ..Default::default() });
    let scene = root.push(json::Scene { extensions: None, extras: Default::default(), name: None, nodes: vec![node] });
    root.scene = Some(scene);

    let mut text = root.to_vec().map_err(|e| ExportError::Unwritable { problem: format!("glTF JSON: {e}") })?;
    text.resize(text.len().next_multiple_of(4), b' ');
    bin.resize(bin.len().next_multiple_of(4), 0);
    let total = 12 + 8 + text.len() + 8 + bin.len();
    let total32 = u32::try_from(total).map_err(|_| ExportError::Unwritable {
        problem: format!("{total} bytes is more than a GLB's 32-bit length field can hold"),
    })?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total32.to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&text);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    Ok(out)
}

/// The binary PLY bytes of `mesh` (see the module notes).
pub fn ply_bytes(mesh: &TriangleMesh, normals: Option<&[Vec3]>) -> Result<Vec<u8>, ExportError> {
    check(mesh, normals)?;
    let mut header = String::from("ply\nformat binary_little_endian 1.0\ncomment bevy_splat_weather collision mesh\n");
    header +=
        &format!("element vertex {}\nproperty float x\nproperty float y\nproperty float z\n", mesh.positions.len());
    if normals.is_some() {
        header += "property float nx\nproperty float ny\nproperty float nz\n";
    }
    header += &format!("element face {}\nproperty list uchar int vertex_indices\nend_header\n", mesh.indices.len());
    let per_vertex = if normals.is_some() { 24 } else { 12 };
    let mut out = Vec::with_capacity(header.len() + per_vertex * mesh.positions.len() + 13 * mesh.indices.len());
    out.extend_from_slice(header.as_bytes());
    for (i, p) in mesh.positions.iter().enumerate() {
        out.extend_from_slice(bytemuck::bytes_of(&p.to_array()));
        if let Some(n) = normals {
            out.extend_from_slice(bytemuck::bytes_of(&n[i].to_array()));
        }
    }
    for t in &mesh.indices {
        out.push(3);
        for &i in t {
            let i = i32::try_from(i)
                .map_err(|_| ExportError::Unwritable { problem: format!("vertex index {i} does not fit PLY's int") })?;
            out.extend_from_slice(&i.to_le_bytes());
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{box_mesh, ellipsoid, load_collision_mesh, read_mesh_file};
    use glam::Quat;

    #[test]
    fn glb_and_ply_round_trip_through_the_loader() {
        let mesh = ellipsoid(Vec3::new(0.5, -1.0, 2.0), Vec3::new(1.0, 0.5, 0.25), 8, 12);
        let normals = mesh.vertex_normals();
        let dir = tempfile::tempdir().expect("temp dir");
        for (name, with_normals) in [("m.glb", true), ("m.ply", true), ("n.glb", false), ("n.ply", false)] {
            let path = dir.path().join(name);
            write_mesh(&path, &mesh, with_normals.then_some(normals.as_slice())).expect("write");
            let loaded = read_mesh_file(&path).expect("read back");
            assert_eq!(loaded.mesh, mesh, "{name}: positions and triangles exactly as written");
            let collision = load_collision_mesh(&path).expect("collision mesh");
            assert_eq!(collision.triangle_count(), mesh.triangle_count());
        }
        let glb = glb_bytes(&mesh, None).expect("glb");
        assert_eq!(glb.len() % 4, 0);
        assert_eq!(u32::from_le_bytes([glb[8], glb[9], glb[10], glb[11]]) as usize, glb.len());
    }

    #[test]
    fn bad_meshes_and_extensions_are_refused() {
        let dir = tempfile::tempdir().expect("temp dir");
        let mesh = box_mesh(Vec3::ZERO, Vec3::ONE, Quat::IDENTITY);
        let e = write_mesh(&dir.path().join("m.stl"), &mesh, None).expect_err("stl");
        assert!(e.to_string().contains("unknown mesh extension"), "{e}");
        let e = glb_bytes(&mesh, Some(&[Vec3::Z])).expect_err("normal count");
        assert!(e.to_string().contains("1 normals for 8 vertices"), "{e}");
        let mut bad = mesh.clone();
        bad.indices[2][0] = 99;
        assert!(ply_bytes(&bad, None).expect_err("index").to_string().contains("triangle 2"));
        assert!(!dir.path().join("m.stl").exists());
    }
}
