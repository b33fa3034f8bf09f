//! `CollisionMesh`: a triangle mesh with a BVH, for the closest-point, inside and snapping
//! queries of the weather simulation, and the loader that reads glTF, PLY and OBJ meshes.
//!
//! **Closest point** follows Open3D's `RaycastingScene.compute_closest_points`, which the
//! reference implementation snaps collided particles with: the nearest point of the surface and
//! the *face normal of the triangle it lies on*, `(b − a) × (c − a)` normalised, with no
//! orientation fix (for a closed, outward-wound mesh it points out; for a badly wound mesh it
//! may point in). Ties between equidistant triangles go to the lowest triangle index, so a
//! query gives exactly what the brute-force [`TriangleMesh::closest_point`] gives.
//!
//! **Inside** ([`CollisionMesh::contains`]) casts [`INSIDE_RAY_DIRECTIONS`] rays and counts
//! signed crossings (+1 leaving through a front face, −1 entering): the winding number, an
//! integer for a closed mesh and additive over a union of closed meshes, so overlapping
//! closed parts (a bench made of intersecting boxes) are handled, and both windings count
//! (a non-zero winding number is inside). Each ray votes, the majority wins: a ray that
//! grazes an edge or a vertex exactly may miscount, three independent rays almost never all
//! do. The rays point up (+y), so an open heightfield ground counts as solid below its surface.
//!
//! **Snapping** ([`CollisionMesh::nearest_surface_point_outside`]) is the reference's
//! `closest + normal·offset`, checked with `contains`: where that lands inside (an inward
//! normal, a concave corner, a part thinner than the offset, a query point that had already
//! sunk in) the other directions are tried, then a march outward, so no snapped point of a
//! closed mesh ends up inside it.

use std::path::{Path, PathBuf};

use glam::{Affine3A, Vec3};
use rayon::prelude::*;

use super::bvh::Bvh;
use super::{MeshError, TriangleMesh, read_obj};
use crate::splat::Aabb;

/// Directions of the inside-test rays: upward (see the module notes), tilted by different
/// irrational-looking amounts so none is parallel to an axis-aligned face or edge, and no
/// component is zero (the slab test divides by each).
pub const INSIDE_RAY_DIRECTIONS: [Vec3; 3] =
    [Vec3::new(0.1387, 0.9732, 0.1831), Vec3::new(-0.2113, 0.9571, 0.1984), Vec3::new(0.1597, 0.9663, -0.2017)];
/// Halvings of the offset tried in a slot narrower than it: 2^-20 of a 1 cm offset is
/// 10 nm, below which f32 positions of a metre-sized scene no longer resolve.
const SHRINK_HALVINGS: u32 = 20;
/// Doublings of the outward march, the last resort: the march starts at the offset (or
/// ε·size) and 2^40 of that leaves any mesh's bounds.
const MAX_MARCH_DOUBLINGS: u32 = 40;
/// Bisection steps between an inside and an outside point of a snap direction: the result
/// is within 1/256 of the interval of the inside–outside boundary.
const BISECTIONS: u32 = 8;

/// Supported collision-mesh file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshFormat {
    /// glTF 2.0 binary (`.glb`).
    Glb,
    /// glTF 2.0 JSON (`.gltf`).
    Gltf,
    /// Stanford PLY with `vertex` and `face` elements.
    Ply,
    /// Wavefront OBJ.
    Obj,
}

impl std::fmt::Display for MeshFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Glb => "glTF binary",
            Self::Gltf => "glTF",
            Self::Ply => "PLY mesh",
            Self::Obj => "OBJ",
        })
    }
}

/// Errors of loading and building collision meshes; each names the file (or mesh) and the problem.
#[derive(Debug, thiserror::Error)]
pub enum CollisionMeshError {
    /// The file (or a buffer it refers to) could not be read.
    #[error("{path}: cannot read: {source}", path = path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The content is invalid for its format.
    #[error("{file}: {format}: {problem}")]
    Invalid {
        /// The file (or the name the bytes were given).
        file: String,
        /// The format being read.
        format: MeshFormat,
        /// What is wrong, with the offending element and value.
        problem: String,
    },
    /// The file needs a glTF extension this reader does not implement.
    #[error(
        "{file}: glTF: requires extension `{extension}`, which is not supported; decompress the file first (e.g. `gltf-transform copy in.glb out.glb`, which writes plain accessors)"
    )]
    UnsupportedExtension {
        /// The file.
        file: String,
        /// The required extension (`KHR_draco_mesh_compression`, `EXT_meshopt_compression`, ...).
        extension: String,
    },
    /// The content matches no supported format.
    #[error("{file}: unrecognised mesh file ({detail}); supported: glTF 2.0 (.glb, .gltf), PLY, OBJ")]
    UnknownFormat {
        /// The file.
        file: String,
        /// What the bytes look like instead.
        detail: String,
    },
    /// An OBJ reading error.
    #[error(transparent)]
    Obj(#[from] MeshError),
    /// The mesh cannot be used for collisions (no triangles, non-finite vertices, ...).
    #[error("{name}: {problem}")]
    Unusable {
        /// The file or mesh.
        name: String,
        /// What is wrong.
        problem: String,
    },
}

impl CollisionMeshError {
    /// An [`CollisionMeshError::Invalid`] error.
    pub fn invalid(file: &str, format: MeshFormat, problem: impl Into<String>) -> Self {
        Self::Invalid { file: file.to_string(), format, problem: problem.into() }
    }
}

/// A mesh file as read: its triangles, its format, and notes on what was skipped.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedMesh {
    /// The triangles (for glTF, in scene space: node transforms applied).
    pub mesh: TriangleMesh,
    /// The format found.
    pub format: MeshFormat,
    /// What was skipped or converted (point and line primitives, degenerate strip triangles, ...).
    pub notes: Vec<String>,
}

/// The answer of a closest-point query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosestHit {
    /// The nearest point of the surface.
    pub point: Vec3,
    /// Its distance from the query point (NaN for a non-finite query).
    pub distance: f32,
    /// Index of the triangle it lies on, in the [`TriangleMesh`] the mesh was built from.
    pub triangle: usize,
    /// That triangle's unit face normal (Open3D's `primitive_normals`; zero for a
    /// degenerate triangle).
    pub normal: Vec3,
}

/// A snapped point and the direction it was pushed from the surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceSnap {
    /// The snapped position: outside the mesh, `offset` (or, in a tight spot, the least
    /// found distance) from the surface point.
    pub position: Vec3,
    /// Unit direction from `hit.point` towards `position`: the face normal in the usual
    /// case (use it to orient surface-aligned Gaussians).
    pub normal: Vec3,
    /// The closest-point query it started from.
    pub hit: ClosestHit,
    /// True when the reference's snap (`hit.point + hit.normal·offset`) was inside and
    /// another direction or a smaller offset was used.
    pub fallback: bool,
}

/// Triangles plus a BVH: closest-point, inside and snapping queries.
#[derive(Debug, Clone)]
pub struct CollisionMesh {
    mesh: TriangleMesh,
    normals: Vec<Vec3>,
    bvh: Bvh,
    bounds: Aabb,
}

impl CollisionMesh {
    /// Builds the BVH. Errors when the mesh has no triangles, a non-finite vertex or an
    /// index outside its vertices.
    pub fn new(mesh: TriangleMesh) -> Result<Self, CollisionMeshError> {
        Self::named(mesh, "collision mesh")
    }

    fn named(mesh: TriangleMesh, name: &str) -> Result<Self, CollisionMeshError> {
        let unusable = |problem: String| CollisionMeshError::Unusable { name: name.to_string(), problem };
        if mesh.indices.is_empty() {
            return Err(unusable("the mesh has no triangles".into()));
        }
        if u32::try_from(mesh.indices.len()).is_err() {
            return Err(unusable(format!("{} triangles is more than a u32 can index", mesh.indices.len())));
        }
        if let Some(i) = mesh.positions.iter().position(|p| !p.is_finite()) {
            return Err(unusable(format!("vertex {i} is not finite ({})", mesh.positions[i])));
        }
        let n = mesh.positions.len();
        if let Some(t) = mesh.indices.iter().position(|tri| tri.iter().any(|&i| i as usize >= n)) {
            return Err(unusable(format!("triangle {t} {:?} indexes past the {n} vertices", mesh.indices[t])));
        }
        let corners: Vec<[Vec3; 3]> = (0..mesh.triangle_count()).map(|i| mesh.triangle(i)).collect();
        let normals = (0..mesh.triangle_count()).map(|i| mesh.face_normal(i)).collect();
        let bounds = mesh.bounds().ok_or_else(|| unusable("the mesh has no vertices".into()))?;
        Ok(Self { bvh: Bvh::build(&corners), mesh, normals, bounds })
    }

    /// The triangles the mesh was built from.
    pub fn mesh(&self) -> &TriangleMesh {
        &self.mesh
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.mesh.triangle_count()
    }

    /// Number of BVH nodes.
    pub fn bvh_node_count(&self) -> usize {
        self.bvh.node_count()
    }

    /// Bounds of the vertices.
    pub fn bounds(&self) -> Aabb {
        self.bounds
    }

    /// The mesh mapped by `affine` (e.g. scene → simulation space), with a new BVH; a
    /// mirroring transform flips the winding so outward faces stay outward.
    pub fn transformed(&self, affine: Affine3A) -> Result<Self, CollisionMeshError> {
        Self::new(self.mesh.transformed(affine))
    }

    /// The nearest surface point to `p` and its triangle's face normal (see the module notes).
    /// A non-finite `p` gets a NaN point and distance on triangle 0.
    pub fn closest_point(&self, p: Vec3) -> ClosestHit {
        match self.bvh.closest(p, f32::INFINITY) {
            Some(hit) => self.hit(hit.point, hit.distance_squared.sqrt(), hit.triangle as usize),
            None => self.hit(Vec3::NAN, f32::NAN, 0),
        }
    }

    /// As [`Self::closest_point`], but only surface points within `max_distance`; `None` when
    /// there are none (cheaper than an unlimited query far from the mesh).
    pub fn closest_point_within(&self, p: Vec3, max_distance: f32) -> Option<ClosestHit> {
        let hit = self.bvh.closest(p, max_distance * max_distance)?;
        Some(self.hit(hit.point, hit.distance_squared.sqrt(), hit.triangle as usize))
    }

    fn hit(&self, point: Vec3, distance: f32, triangle: usize) -> ClosestHit {
        ClosestHit { point, distance, triangle, normal: self.normals[triangle] }
    }

    /// Closest points of many queries, in parallel (rayon); the same as mapping
    /// [`Self::closest_point`].
    pub fn closest_points(&self, points: &[Vec3]) -> Vec<ClosestHit> {
        points.par_iter().map(|&p| self.closest_point(p)).collect()
    }

    /// True when `p` is inside the (closed, or union of closed) mesh: a non-zero winding
    /// number by the majority of the [`INSIDE_RAY_DIRECTIONS`] rays. For an open mesh the
    /// answer is that of upward rays (below an open ground is inside).
    pub fn contains(&self, p: Vec3) -> bool {
        if !p.is_finite() {
            return false;
        }
        let votes = INSIDE_RAY_DIRECTIONS.iter().filter(|&&dir| self.bvh.ray_crossings(p, dir) != 0).count();
        2 * votes > INSIDE_RAY_DIRECTIONS.len()
    }

    /// The reference's snap, `closest + normal·offset`, guaranteed outside a closed mesh.
    ///
    /// Directions tried: the face normal; from the surface towards `p`; against the normal
    /// (an inward-wound triangle); away from `p` (a point that had sunk in). Stages, the
    /// first point not [`contains`](Self::contains)ed wins:
    /// 1. each direction at the full `offset` (the first direction is the reference's snap);
    /// 2. each direction at halved offsets (a concave corner or slot narrower than the
    ///    offset: the point stays in the free space next to the surface point rather than
    ///    tunnelling through the opposite wall), grown back by bisection;
    /// 3. all directions marched outward together by doubling steps, the first to get out
    ///    refined by bisection.
    ///
    /// Inside a union of overlapping closed parts (foliage clusters, the boxes of a bench)
    /// the closest triangle may be an internal face; a point deep inside is then marched out
    /// of the union, farther than `offset`. Particles freezing on contact come from outside
    /// and are snapped at stage 1.
    ///
    /// `offset` is clamped at 0. Only an open or inconsistent mesh can fail all three; the
    /// reference's snap is returned then.
    pub fn nearest_surface_point_outside(&self, p: Vec3, offset: f32) -> SurfaceSnap {
        let hit = self.closest_point(p);
        let offset = offset.max(0.0);
        let towards_p = (p - hit.point).normalize_or_zero();
        let directions = [hit.normal, towards_p, -hit.normal, -towards_p];
        let directions = directions.into_iter().filter(|d| *d != Vec3::ZERO);
        let outside = |dir: Vec3, t: f32| !self.contains(hit.point + dir * t);
        let snap = |dir: Vec3, t: f32, fallback: bool| SurfaceSnap {
            position: hit.point + dir * t,
            normal: dir,
            hit,
            fallback,
        };
        if let Some(dir) = directions.clone().find(|&dir| outside(dir, offset)) {
            return snap(dir, offset, dir != hit.normal);
        }
        for dir in directions.clone() {
            let mut t = offset;
            for _ in 0..SHRINK_HALVINGS {
                t *= 0.5;
                if outside(dir, t) {
                    return snap(dir, self.bisect(hit.point, dir, 2.0 * t, t), true);
                }
            }
        }
        let step = offset.max(self.bounds.size().max_element() * f32::EPSILON).max(f32::MIN_POSITIVE);
        for k in 1..=MAX_MARCH_DOUBLINGS {
            let t = step * (1u64 << k) as f32;
            if let Some(dir) = directions.clone().find(|&dir| outside(dir, t)) {
                return snap(dir, self.bisect(hit.point, dir, 0.5 * t, t), true);
            }
        }
        snap(hit.normal, offset, true)
    }

    /// Narrows `[inside_t, outside_t]` (either order) along `origin + dir·t` by
    /// [`BISECTIONS`] halvings and returns the outside end.
    fn bisect(&self, origin: Vec3, dir: Vec3, mut inside_t: f32, mut outside_t: f32) -> f32 {
        for _ in 0..BISECTIONS {
            let mid = 0.5 * (inside_t + outside_t);
            if self.contains(origin + dir * mid) { inside_t = mid } else { outside_t = mid }
        }
        outside_t
    }
}

/// Reads a mesh file: glTF 2.0 (`.glb`, `.gltf`), PLY or OBJ, found from the content
/// (the `glTF` and `ply` magics) and then the extension.
pub fn read_mesh_file(path: &Path) -> Result<LoadedMesh, CollisionMeshError> {
    let bytes = std::fs::read(path).map_err(|source| CollisionMeshError::Io { path: path.to_path_buf(), source })?;
    let file = path.display().to_string();
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let first = bytes.iter().find(|b| !b.is_ascii_whitespace()).copied();
    let is_ply = bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n");
    // The magic decides; failing that a known extension sends the bytes to its reader,
    // whose error then says what is wrong (a bad GLB magic, a missing `ply` line).
    match ext.as_deref() {
        _ if bytes.starts_with(b"glTF") || first == Some(b'{') => super::gltf::parse_gltf(&bytes, &file, path.parent()),
        _ if is_ply => ply(&bytes, &file),
        Some("gltf" | "glb") => super::gltf::parse_gltf(&bytes, &file, path.parent()),
        Some("ply") => ply(&bytes, &file),
        Some("obj") => {
            let mesh = read_obj(path)?;
            Ok(LoadedMesh { mesh, format: MeshFormat::Obj, notes: Vec::new() })
        }
        _ => Err(CollisionMeshError::UnknownFormat { file, detail: describe_bytes(&bytes) }),
    }
}

/// Reads a mesh file (see [`read_mesh_file`]) and builds its [`CollisionMesh`]; the notes
/// on skipped primitives are dropped (call [`read_mesh_file`] to show them).
pub fn load_collision_mesh(path: impl AsRef<Path>) -> Result<CollisionMesh, CollisionMeshError> {
    let path = path.as_ref();
    let loaded = read_mesh_file(path)?;
    CollisionMesh::named(loaded.mesh, &path.display().to_string())
}

fn ply(bytes: &[u8], file: &str) -> Result<LoadedMesh, CollisionMeshError> {
    let mesh = super::ply_mesh::parse_ply_mesh(bytes, file)?;
    Ok(LoadedMesh { mesh, format: MeshFormat::Ply, notes: Vec::new() })
}

fn describe_bytes(bytes: &[u8]) -> String {
    if bytes.is_empty() {
        return "the file is empty".into();
    }
    let head: Vec<String> = bytes.iter().take(8).map(|b| format!("{b:02x}")).collect();
    format!("{} bytes starting with {}", bytes.len(), head.join(" "))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{box_mesh, ellipsoid};
    use crate::rng::SplitMix64;
    use glam::Quat;

    fn unit_box() -> CollisionMesh {
        CollisionMesh::new(box_mesh(Vec3::ZERO, Vec3::splat(0.5), Quat::IDENTITY)).expect("box")
    }

    #[test]
    fn closest_point_reports_the_face_normal_of_its_triangle() {
        let mesh = unit_box();
        let hit = mesh.closest_point(Vec3::new(0.1, 2.0, -0.2));
        assert!(hit.point.distance(Vec3::new(0.1, 0.5, -0.2)) < 1e-6);
        assert!((hit.distance - 1.5).abs() < 1e-6);
        assert!(hit.normal.distance(Vec3::Y) < 1e-6);
        let inside = mesh.closest_point(Vec3::new(0.45, 0.0, 0.0));
        assert!(inside.normal.distance(Vec3::X) < 1e-6, "outward even from inside: {}", inside.normal);
        assert!(mesh.closest_point(Vec3::NAN).distance.is_nan());
        assert!(mesh.closest_point_within(Vec3::splat(5.0), 1.0).is_none());
    }

    #[test]
    fn unusable_meshes_are_rejected_with_the_reason() {
        let e = CollisionMesh::new(TriangleMesh::new()).expect_err("empty");
        assert!(e.to_string().contains("no triangles"), "{e}");
        let mut bad = box_mesh(Vec3::ZERO, Vec3::ONE, Quat::IDENTITY);
        bad.positions[3].y = f32::NAN;
        assert!(CollisionMesh::new(bad).expect_err("nan").to_string().contains("vertex 3 is not finite"));
        let mut bad = box_mesh(Vec3::ZERO, Vec3::ONE, Quat::IDENTITY);
        bad.indices[5][1] = 8;
        assert!(CollisionMesh::new(bad).expect_err("index").to_string().contains("triangle 5"));
    }

    #[test]
    fn contains_handles_both_windings_and_overlapping_parts() {
        let mut union = box_mesh(Vec3::ZERO, Vec3::splat(0.5), Quat::IDENTITY);
        union.append(&box_mesh(Vec3::new(0.5, 0.0, 0.0), Vec3::splat(0.5), Quat::IDENTITY));
        let union = CollisionMesh::new(union).expect("union");
        for (p, want) in [(Vec3::ZERO, true), (Vec3::new(0.25, 0.1, 0.0), true), (Vec3::new(0.9, 0.0, 0.0), true)] {
            assert_eq!(union.contains(p), want, "{p}");
        }
        assert!(!union.contains(Vec3::new(1.1, 0.0, 0.0)) && !union.contains(Vec3::new(0.0, 0.7, 0.0)));
        let flipped = unit_box().transformed(Affine3A::from_scale(Vec3::new(-1.0, 1.0, 1.0))).expect("mirror");
        let mut inward = flipped.mesh().clone();
        inward.indices.iter_mut().for_each(|t| t.swap(1, 2));
        let inward = CollisionMesh::new(inward).expect("inward");
        assert!(inward.contains(Vec3::splat(0.1)) && !inward.contains(Vec3::splat(0.6)));
    }

    #[test]
    fn snapping_into_a_tight_concave_corner_still_ends_outside() {
        // A 20°-wide wedge-shaped slot between two boxes, its apex near the origin: the
        // face-normal snap with an offset wider than the slot crosses the opposite wall.
        let mut mesh = box_mesh(Vec3::new(-0.5, 0.0, 0.0), Vec3::splat(0.5), Quat::IDENTITY);
        let tilt = Quat::from_rotation_z(-0.35);
        mesh.append(&box_mesh(Vec3::new(0.5, 0.0, 0.0) + tilt * Vec3::new(0.05, 0.0, 0.0), Vec3::splat(0.5), tilt));
        let mesh = CollisionMesh::new(mesh).expect("slot");
        let mut rng = SplitMix64::new(5);
        let mut pushed = 0;
        for _ in 0..300 {
            let p = Vec3::new(rng.range_f32(-0.05, 0.1), rng.range_f32(-0.05, 0.3), rng.range_f32(-0.4, 0.4));
            let offset = rng.range_f32(0.01, 0.1);
            let snap = mesh.nearest_surface_point_outside(p, offset);
            assert!(!mesh.contains(snap.position), "{p} snapped into the mesh at {}", snap.position);
            assert!((snap.normal.length() - 1.0).abs() < 1e-5);
            assert!(snap.position.distance(snap.hit.point) <= offset * 1.0001, "no tunnelling through the slot");
            pushed += usize::from(snap.fallback);
        }
        assert!(pushed > 10, "the slot exercises the fallbacks ({pushed} of 300 needed them)");
    }

    #[test]
    fn sphere_snaps_land_at_the_offset_along_the_outward_normal() {
        let mesh = CollisionMesh::new(ellipsoid(Vec3::ZERO, Vec3::ONE, 16, 32)).expect("sphere");
        let p = Vec3::new(0.3, 2.0, 0.1);
        let snap = mesh.nearest_surface_point_outside(p, 0.01);
        assert!(!snap.fallback && snap.normal == snap.hit.normal, "the usual case is the reference's snap");
        assert!((snap.position - snap.hit.point).length() - 0.01 < 1e-6);
        let sunk = mesh.nearest_surface_point_outside(Vec3::new(0.0, 0.95, 0.0), 0.005);
        assert!(!mesh.contains(sunk.position) && sunk.position.y > 0.95);
    }
}
