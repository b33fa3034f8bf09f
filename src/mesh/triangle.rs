//! `TriangleMesh`: an indexed triangle mesh — a scene's collision mesh — and the exact
//! point–triangle distance.
//!
//! [`TriangleMesh::closest_point`] is deliberately brute force: it visits every triangle
//! and runs Ericson's exact closest-point test (*Real-Time Collision Detection*, §5.1.5).
//! It is the slow, obvious twin that acceleration structures (BVH, distance grids) are
//! tested against, so it favours being obviously right over being fast.

use std::collections::HashMap;

use glam::{Affine3A, Vec3};

use crate::splat::Aabb;

/// Triangles indexing a shared vertex array. Every index is `< positions.len()`; builders
/// and [`crate::mesh::parse_obj`] guarantee it, and the accessors panic otherwise.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriangleMesh {
    /// Vertex positions, metres.
    pub positions: Vec<Vec3>,
    /// Vertex indices, three per triangle, counter-clockwise seen from outside.
    pub indices: Vec<[u32; 3]>,
}

impl TriangleMesh {
    /// Area-weighted vertex normals: the normalised sum of the unnormalised face normals
    /// `(b − a) × (c − a)` of the triangles around each vertex (zero for a vertex no
    /// triangle uses).
    pub fn vertex_normals(&self) -> Vec<Vec3> {
        let mut n = vec![Vec3::ZERO; self.positions.len()];
        for &[a, b, c] in &self.indices {
            let [pa, pb, pc] = [a, b, c].map(|i| self.positions[i as usize]);
            let face = (pb - pa).cross(pc - pa);
            for i in [a, b, c] {
                n[i as usize] += face;
            }
        }
        n.into_iter().map(Vec3::normalize_or_zero).collect()
    }

    /// An empty mesh.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a vertex and returns its index.
    ///
    /// # Panics
    /// When the mesh already holds `u32::MAX` vertices (more than a `u32` index can address).
    pub fn push_vertex(&mut self, position: Vec3) -> u32 {
        let index = u32::try_from(self.positions.len()).expect("a TriangleMesh holds at most u32::MAX vertices");
        self.positions.push(position);
        index
    }

    /// Adds a triangle of existing vertices.
    pub fn push_triangle(&mut self, triangle: [u32; 3]) {
        debug_assert!(triangle.iter().all(|&i| (i as usize) < self.positions.len()));
        self.indices.push(triangle);
    }

    /// Appends `other`'s vertices and triangles, re-indexing its triangles.
    ///
    /// # Panics
    /// When the combined vertex count exceeds what `u32` indices can address.
    pub fn append(&mut self, other: &TriangleMesh) {
        let offset = u32::try_from(self.positions.len()).expect("a TriangleMesh holds at most u32::MAX vertices");
        assert!(
            u32::try_from(self.positions.len() + other.positions.len()).is_ok(),
            "a TriangleMesh holds at most u32::MAX vertices"
        );
        self.positions.extend_from_slice(&other.positions);
        self.indices.extend(other.indices.iter().map(|t| t.map(|i| i + offset)));
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.indices.len()
    }

    /// The corners of triangle `i`.
    pub fn triangle(&self, i: usize) -> [Vec3; 3] {
        self.indices[i].map(|v| self.positions[v as usize])
    }

    /// Area of triangle `i`, m².
    pub fn triangle_area(&self, i: usize) -> f32 {
        let [a, b, c] = self.triangle(i);
        0.5 * (b - a).cross(c - a).length()
    }

    /// Total surface area, m² (accumulated in f64).
    pub fn area(&self) -> f32 {
        (0..self.triangle_count()).map(|i| f64::from(self.triangle_area(i))).sum::<f64>() as f32
    }

    /// Volume enclosed by a closed, outward-wound mesh, m³ (negative when wound inward);
    /// the divergence theorem summed over tetrahedra from the origin, in f64.
    pub fn signed_volume(&self) -> f32 {
        let six_v: f64 = (0..self.triangle_count())
            .map(|i| {
                let [a, b, c] = self.triangle(i);
                f64::from(a.dot(b.cross(c)))
            })
            .sum();
        (six_v / 6.0) as f32
    }

    /// Bounds of the vertices; `None` for a mesh without (finite) vertices.
    pub fn bounds(&self) -> Option<Aabb> {
        Aabb::from_points(&self.positions)
    }

    /// Unit normal of triangle `i` (zero for a degenerate triangle).
    pub fn face_normal(&self, i: usize) -> Vec3 {
        let [a, b, c] = self.triangle(i);
        (b - a).cross(c - a).normalize_or_zero()
    }

    /// The mesh with every vertex mapped by `affine`. A mirroring transform (negative
    /// determinant) also flips the winding, so outward faces stay outward.
    pub fn transformed(&self, affine: Affine3A) -> TriangleMesh {
        let mirrors = affine.matrix3.determinant() < 0.0;
        TriangleMesh {
            positions: self.positions.iter().map(|&p| affine.transform_point3(p)).collect(),
            indices: self.indices.iter().map(|&[a, b, c]| if mirrors { [a, c, b] } else { [a, b, c] }).collect(),
        }
    }

    /// True when every undirected edge is shared by exactly two triangles (a watertight
    /// surface). A mesh without triangles bounds nothing and is not closed.
    pub fn is_closed(&self) -> bool {
        let mut uses: HashMap<(u32, u32), u32> = HashMap::with_capacity(3 * self.indices.len());
        for (a, b) in self.directed_edges() {
            *uses.entry((a.min(b), a.max(b))).or_default() += 1;
        }
        !self.indices.is_empty() && uses.values().all(|&n| n == 2)
    }

    /// True when no directed edge is used twice, i.e. neighbouring triangles agree on the
    /// winding (for a closed mesh: all face out, or all face in).
    pub fn has_consistent_winding(&self) -> bool {
        let mut seen = std::collections::HashSet::with_capacity(3 * self.indices.len());
        self.directed_edges().all(|edge| seen.insert(edge))
    }

    fn directed_edges(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        self.indices.iter().flat_map(|&[a, b, c]| [(a, b), (b, c), (c, a)])
    }

    /// The point of the mesh nearest to `p`, its distance and the triangle it lies on, by
    /// visiting every triangle (ties go to the lowest triangle index). `None` for a mesh
    /// without triangles.
    pub fn closest_point(&self, p: Vec3) -> Option<(Vec3, f32, usize)> {
        let mut best: Option<(Vec3, f32, usize)> = None;
        for i in 0..self.triangle_count() {
            let q = closest_point_on_triangle(p, self.triangle(i));
            let d2 = q.distance_squared(p);
            if best.is_none_or(|(_, best_d2, _)| d2 < best_d2) {
                best = Some((q, d2, i));
            }
        }
        best.map(|(q, d2, i)| (q, d2.sqrt(), i))
    }
}

/// The point of segment `ab` nearest to `p` (`a` for a zero-length segment).
pub fn closest_point_on_segment(p: Vec3, a: Vec3, b: Vec3) -> Vec3 {
    let ab = b - a;
    let len2 = ab.length_squared();
    if len2 <= 0.0 {
        return a;
    }
    a + ab * ((p - a).dot(ab) / len2).clamp(0.0, 1.0)
}

/// The point of triangle `abc` nearest to `p`: Ericson, *Real-Time Collision Detection*
/// §5.1.5, which finds the Voronoi region (vertex, edge or face) of `p` from six dot
/// products. A degenerate (zero-area) triangle falls back to the nearest of its edges.
pub fn closest_point_on_triangle(p: Vec3, [a, b, c]: [Vec3; 3]) -> Vec3 {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a; // vertex region A
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b; // vertex region B
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3)); // edge region AB
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c; // vertex region C
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6)); // edge region AC
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6))); // edge region BC
    }
    let sum = va + vb + vc;
    if sum <= 0.0 || !sum.is_finite() {
        return nearest_of(
            [closest_point_on_segment(p, a, b), closest_point_on_segment(p, b, c), closest_point_on_segment(p, c, a)],
            p,
        );
    }
    a + ab * (vb / sum) + ac * (vc / sum) // face region: barycentric (u, v, w) = (va, vb, vc) / sum
}

fn nearest_of(candidates: [Vec3; 3], p: Vec3) -> Vec3 {
    candidates
        .into_iter()
        .fold(candidates[0], |best, q| if q.distance_squared(p) < best.distance_squared(p) { q } else { best })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    const A: Vec3 = Vec3::ZERO;
    const B: Vec3 = Vec3::X;
    const C: Vec3 = Vec3::Y;

    fn assert_near(got: Vec3, want: Vec3) {
        assert!(got.distance(want) < 1e-6, "got {got}, want {want}");
    }

    #[test]
    fn closest_point_in_vertex_regions_is_the_vertex() {
        assert_near(closest_point_on_triangle(Vec3::new(-1.0, -1.0, 0.5), [A, B, C]), A);
        assert_near(closest_point_on_triangle(Vec3::new(2.0, -0.5, -1.0), [A, B, C]), B);
        assert_near(closest_point_on_triangle(Vec3::new(0.0, 2.0, 0.0), [A, B, C]), C);
    }

    #[test]
    fn closest_point_in_edge_regions_is_the_projection_on_the_edge() {
        assert_near(closest_point_on_triangle(Vec3::new(0.5, -1.0, 0.3), [A, B, C]), Vec3::new(0.5, 0.0, 0.0));
        assert_near(closest_point_on_triangle(Vec3::new(-0.5, 0.25, 0.0), [A, B, C]), Vec3::new(0.0, 0.25, 0.0));
        assert_near(closest_point_on_triangle(Vec3::new(0.6, 0.6, 2.0), [A, B, C]), Vec3::new(0.5, 0.5, 0.0));
    }

    #[test]
    fn closest_point_in_the_face_region_is_the_orthogonal_projection() {
        assert_near(closest_point_on_triangle(Vec3::new(0.2, 0.3, 2.0), [A, B, C]), Vec3::new(0.2, 0.3, 0.0));
        assert_near(closest_point_on_triangle(Vec3::new(0.1, 0.1, -0.5), [A, B, C]), Vec3::new(0.1, 0.1, 0.0));
    }

    #[test]
    fn degenerate_triangles_fall_back_to_their_edges() {
        let p = Vec3::new(1.5, 1.0, 0.0);
        let collinear = [Vec3::ZERO, Vec3::X, 2.0 * Vec3::X];
        assert_near(closest_point_on_triangle(p, collinear), Vec3::new(1.5, 0.0, 0.0));
        assert_near(closest_point_on_triangle(p, [Vec3::ONE; 3]), Vec3::ONE);
    }

    /// Independent check: no point of a dense barycentric lattice is nearer than the answer.
    #[test]
    fn closest_point_is_never_beaten_by_points_of_the_triangle() {
        let mut rng = SplitMix64::new(3);
        for _ in 0..200 {
            let tri = [(); 3].map(|_| Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32()));
            let p = 2.0 * Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32());
            let best = closest_point_on_triangle(p, tri).distance(p);
            let steps = 40;
            for i in 0..=steps {
                for j in 0..=(steps - i) {
                    let (u, v) = (i as f32 / steps as f32, j as f32 / steps as f32);
                    let q = tri[0] + u * (tri[1] - tri[0]) + v * (tri[2] - tri[0]);
                    assert!(best <= q.distance(p) + 1e-5, "lattice point {q} beats {best}");
                }
            }
        }
    }

    fn two_triangles() -> TriangleMesh {
        TriangleMesh {
            positions: vec![A, B, C, Vec3::new(0.0, 0.0, 5.0), Vec3::new(1.0, 0.0, 5.0), Vec3::new(0.0, 1.0, 5.0)],
            indices: vec![[0, 1, 2], [3, 4, 5]],
        }
    }

    #[test]
    fn mesh_closest_point_reports_the_nearest_triangle() {
        let mesh = two_triangles();
        let (q, d, t) = mesh.closest_point(Vec3::new(0.25, 0.25, 4.0)).expect("non-empty mesh");
        assert_eq!(t, 1);
        assert_near(q, Vec3::new(0.25, 0.25, 5.0));
        assert!((d - 1.0).abs() < 1e-6);
        assert_eq!(TriangleMesh::new().closest_point(Vec3::ZERO), None);
    }

    #[test]
    fn append_reindexes_and_transformed_keeps_outward_winding() {
        let mut mesh = two_triangles();
        mesh.append(&two_triangles());
        assert_eq!(mesh.indices[3], [9, 10, 11]);
        assert_eq!(mesh.triangle(2), two_triangles().triangle(0));
        let mirrored = mesh.transformed(Affine3A::from_scale(Vec3::new(-1.0, 1.0, 1.0)));
        assert_near(mirrored.face_normal(0), Vec3::Z);
        assert!((mesh.area() - 2.0).abs() < 1e-6);
        let bounds = mesh.bounds().expect("vertices");
        assert_eq!((bounds.min, bounds.max), (Vec3::ZERO, Vec3::new(1.0, 1.0, 5.0)));
    }

    #[test]
    fn an_open_or_empty_mesh_is_not_closed() {
        assert!(!two_triangles().is_closed());
        assert!(!TriangleMesh::new().is_closed());
        let tetra = TriangleMesh {
            positions: vec![A, B, C, Vec3::Z],
            indices: vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]],
        };
        assert!(tetra.is_closed() && tetra.has_consistent_winding());
        assert!((tetra.signed_volume() - 1.0 / 6.0).abs() < 1e-7);
    }
}
