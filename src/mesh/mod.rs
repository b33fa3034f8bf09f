//! Collision meshes: an indexed triangle mesh, the primitive shapes scenes are built from,
//! and Wavefront OBJ input/output.
//!
//! Conventions: y-up, metres, triangles wound counter-clockwise seen from outside, so the
//! face normal `(b − a) × (c − a)` points out of a closed shape.
//!
//! | submodule | what |
//! |---|---|
//! | [`triangle`] | [`TriangleMesh`] and the exact point–triangle distance that faster queries are tested against |
//! | [`shapes`] | boxes, cylinders, ellipsoids and heightfield patches as exact triangle meshes |
//! | [`obj`] | the OBJ writer and a strict reader whose errors name the file and line |
//! | [`collision`] | [`CollisionMesh`]: BVH closest-point, inside and snap queries; [`load_collision_mesh`] |
//! | [`bvh`] | the binned-SAH BVH behind it |
//! | [`distance_grid`] | the mesh as a signed-distance grid, sampled trilinearly (the GPU's view of it) |
//! | [`gltf`], [`ply_mesh`] | glTF 2.0 and PLY mesh readers used by the loader |
//! | [`export`] | `.glb` and `.ply` writers |

pub mod bvh;
pub mod collision;
pub mod distance_grid;
pub mod export;
pub mod gltf;
pub mod obj;
pub mod ply_mesh;
pub mod shapes;
pub mod triangle;

pub use collision::{
    ClosestHit, CollisionMesh, CollisionMeshError, LoadedMesh, MeshFormat, SurfaceSnap, load_collision_mesh,
    read_mesh_file,
};
pub use distance_grid::{DistanceGrid, DistanceGridError};
pub use obj::{MeshError, ObjProblem, parse_obj, read_obj};
pub use shapes::{box_mesh, cylinder, ellipsoid, grid_patch};
pub use triangle::{TriangleMesh, closest_point_on_segment, closest_point_on_triangle};
