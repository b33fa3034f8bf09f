//! The collision mesh as a Bevy asset: [`CollisionMeshAsset`] loads from glTF 2.0 (`.glb`,
//! `.gltf` with embedded buffers), PLY and OBJ files through [`CollisionMeshLoader`], or is
//! made from a Bevy [`Mesh`] already in memory ([`CollisionMeshAsset::from_mesh`]).
//!
//! The loader reads the bytes through the asset source and hands them to the same readers as
//! [`crate::mesh::load_collision_mesh`] (the CLI's `--mesh`), chosen by the extension the
//! `AssetServer` picked the loader by. A `.gltf` whose buffers live in separate files is
//! refused (the asset reader gives bytes, not a directory to resolve them in): pack it as
//! `.glb` or embed the buffers as data URIs.
//!
//! `.ply` is also the extension of splat files: Bevy picks the loader by the asset type a
//! handle asks for, so `load::<CollisionMeshAsset>("x.ply")` reads a mesh and
//! `load::<SplatCloud>("x.ply")` reads Gaussians.

use bevy::asset::io::Reader;
use bevy::asset::{AssetLoader, LoadContext};
use bevy::mesh::{Indices, PrimitiveTopology, VertexAttributeValues, VertexFormat};
use bevy::prelude::*;

use crate::mesh::gltf::parse_gltf;
use crate::mesh::ply_mesh::parse_ply_mesh;
use crate::mesh::{CollisionMesh, CollisionMeshError, TriangleMesh, parse_obj};

/// A scene's collision mesh (scene space, the same frame as the scene's Gaussians).
#[derive(Asset, TypePath, Debug, Clone)]
pub struct CollisionMeshAsset(pub CollisionMesh);

/// Loads `.glb`, `.gltf`, `.ply` and `.obj` collision meshes.
#[derive(Debug, Default, TypePath)]
pub struct CollisionMeshLoader;

/// Why a collision mesh asset failed to load or convert.
#[derive(Debug, thiserror::Error)]
pub enum CollisionMeshLoaderError {
    /// The asset source could not be read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// Asset path.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// An OBJ file is not UTF-8 text.
    #[error("{path}: OBJ: not UTF-8 text")]
    NotText {
        /// Asset path.
        path: String,
    },
    /// The file is invalid for its format or the mesh is unusable for collisions (the
    /// message names the file, element and value).
    #[error("{path}: {source}")]
    Mesh {
        /// Asset path (or the mesh's name).
        path: String,
        /// What is wrong.
        #[source]
        source: CollisionMeshError,
    },
    /// A Bevy mesh that cannot be read as triangles.
    #[error("{name}: {problem}")]
    UnsupportedMesh {
        /// Which mesh.
        name: String,
        /// What is wrong (topology, attribute format, index range).
        problem: String,
    },
}

impl AssetLoader for CollisionMeshLoader {
    type Asset = CollisionMeshAsset;
    type Settings = ();
    type Error = CollisionMeshLoaderError;

    async fn load(
        &self,
        reader: &mut dyn Reader,
        _settings: &(),
        load_context: &mut LoadContext<'_>,
    ) -> Result<CollisionMeshAsset, CollisionMeshLoaderError> {
        let path = load_context.path().to_string();
        let mut bytes = Vec::new();
        reader
            .read_to_end(&mut bytes)
            .await
            .map_err(|source| CollisionMeshLoaderError::Io { path: path.clone(), source })?;
        let ext = load_context.path().path().extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        let mesh_err = |source| CollisionMeshLoaderError::Mesh { path: path.clone(), source };
        let mesh = match ext.as_deref() {
            Some("obj") => {
                let text = std::str::from_utf8(&bytes)
                    .map_err(|_| CollisionMeshLoaderError::NotText { path: path.clone() })?;
                parse_obj(text, &path).map_err(|e| mesh_err(e.into()))?
            }
            Some("ply") => parse_ply_mesh(&bytes, &path).map_err(mesh_err)?,
            // glTF: binary or JSON, told apart by the content.
            _ => parse_gltf(&bytes, &path, None).map_err(mesh_err)?.mesh,
        };
        Ok(CollisionMeshAsset(CollisionMesh::new(mesh).map_err(mesh_err)?))
    }

    fn extensions(&self) -> &[&str] {
        &["glb", "gltf", "ply", "obj"]
    }
}

impl CollisionMeshAsset {
    /// The collision mesh of a Bevy triangle-list [`Mesh`] (its `POSITION` attribute, indexed
    /// or not), in the mesh's own coordinates. `name` labels errors. A mesh whose data has
    /// already been moved to the render world is refused with that reason.
    pub fn from_mesh(mesh: &Mesh, name: &str) -> Result<Self, CollisionMeshLoaderError> {
        let unsupported =
            |problem: String| CollisionMeshLoaderError::UnsupportedMesh { name: name.to_string(), problem };
        if mesh.primitive_topology() != PrimitiveTopology::TriangleList {
            return Err(unsupported(format!(
                "topology {:?}; only TriangleList has triangles",
                mesh.primitive_topology()
            )));
        }
        let positions = match mesh.try_attribute_option(Mesh::ATTRIBUTE_POSITION) {
            Ok(Some(VertexAttributeValues::Float32x3(p))) => p.iter().map(|&v| Vec3::from_array(v)).collect::<Vec<_>>(),
            Ok(Some(other)) => {
                return Err(unsupported(format!("POSITION is {:?}, not Float32x3", VertexFormat::from(other))));
            }
            Ok(None) => return Err(unsupported("no POSITION attribute".into())),
            Err(e) => return Err(unsupported(format!("cannot read POSITION: {e}"))),
        };
        let flat: Vec<u32> = match mesh.try_indices_option() {
            Ok(Some(Indices::U16(i))) => i.iter().map(|&v| u32::from(v)).collect(),
            Ok(Some(Indices::U32(i))) => i.clone(),
            Ok(None) => {
                (0..u32::try_from(positions.len()).map_err(|_| unsupported("too many vertices".into()))?).collect()
            }
            Err(e) => return Err(unsupported(format!("cannot read indices: {e}"))),
        };
        if !flat.len().is_multiple_of(3) {
            return Err(unsupported(format!("{} indices is not a whole number of triangles", flat.len())));
        }
        let indices = flat.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
        let triangles = TriangleMesh { positions, indices };
        let mesh = CollisionMesh::new(triangles)
            .map_err(|source| CollisionMeshLoaderError::Mesh { path: name.to_string(), source })?;
        Ok(Self(mesh))
    }
}
