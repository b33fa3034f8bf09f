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

pub mod obj;
pub mod shapes;
pub mod triangle;

pub use obj::{MeshError, ObjProblem, parse_obj, read_obj};
pub use shapes::{box_mesh, cylinder, ellipsoid, grid_patch};
pub use triangle::{TriangleMesh, closest_point_on_segment, closest_point_on_triangle};
