//! Clean-up of an extracted mesh, after 2DGS's `post_process_mesh` (Open3D
//! `cluster_connected_triangles`, `remove_unreferenced_vertices`, `remove_degenerate_triangles`):
//!
//! 1. **weld** vertices at bit-identical positions (marching cubes puts the vertices of
//!    several edges on one voxel when a value is exactly 0);
//! 2. **drop degenerate triangles**: a repeated vertex index (after welding) or a zero
//!    cross product (three collinear vertices); these have no area and no normal;
//! 3. **connected components** by shared vertices (union–find with path halving and union
//!    by size, Tarjan 1975); keep a component when its triangle count is at least
//!    `max(min_component_triangles, the max_components-th largest count)` (2DGS keeps
//!    clusters of ≥ `max(sorted[-num_cluster], 50)` triangles, `num_cluster` 50 or 1000);
//! 4. **drop unreferenced vertices**, keeping the order of the rest;
//! 5. **vertex normals**: the area-weighted mean of the incident face normals, i.e. the
//!    normalised sum of the unnormalised cross products `(b − a) × (c − a)`.

use glam::Vec3;

use super::tsdf::FastMap;
use crate::mesh::TriangleMesh;

/// What to keep.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CleanOptions {
    /// Components with fewer triangles are dropped (2DGS: 50).
    pub min_component_triangles: usize,
    /// Keep at most about this many of the largest components (ties at the threshold are all
    /// kept, as in 2DGS); `None` keeps every component above the size.
    pub max_components: Option<usize>,
}

/// The cleaned mesh and what was removed.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CleanedMesh {
    /// The mesh.
    pub mesh: TriangleMesh,
    /// Unit vertex normals (zero for a vertex whose triangles have no area).
    pub normals: Vec<Vec3>,
    /// Vertices merged into another at the same position.
    pub welded_vertices: usize,
    /// Triangles removed as degenerate.
    pub degenerate_triangles: usize,
    /// Components kept.
    pub components_kept: usize,
    /// Components dropped as too small.
    pub components_dropped: usize,
    /// Triangles in the dropped components.
    pub dropped_triangles: usize,
}

/// Union–find over `n` elements.
struct DisjointSets {
    parent: Vec<u32>,
    size: Vec<u32>,
}

impl DisjointSets {
    fn new(n: usize) -> Self {
        Self { parent: (0..n as u32).collect(), size: vec![1; n] }
    }

    fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let grand = self.parent[self.parent[x as usize] as usize];
            self.parent[x as usize] = grand;
            x = grand;
        }
        x
    }

    fn union(&mut self, a: u32, b: u32) {
        let (mut a, mut b) = (self.find(a), self.find(b));
        if a == b {
            return;
        }
        if self.size[a as usize] < self.size[b as usize] {
            std::mem::swap(&mut a, &mut b);
        }
        self.parent[b as usize] = a;
        self.size[a as usize] += self.size[b as usize];
    }
}

/// Runs steps 1–5 of the module notes.
pub fn clean_mesh(mesh: TriangleMesh, opts: &CleanOptions) -> CleanedMesh {
    let TriangleMesh { positions, indices } = mesh;
    // 1. Weld (−0.0 + 0.0 = +0.0, so both zeros share a key).
    let mut first: FastMap<[u32; 3], u32> = FastMap::default();
    let weld: Vec<u32> = positions
        .iter()
        .enumerate()
        .map(|(i, p)| *first.entry((*p + Vec3::ZERO).to_array().map(f32::to_bits)).or_insert(i as u32))
        .collect();
    let welded_vertices = positions.len() - first.len();
    drop(first);
    // 2. Degenerate triangles.
    let before = indices.len();
    let triangles: Vec<[u32; 3]> = indices
        .into_iter()
        .map(|t| t.map(|i| weld[i as usize]))
        .filter(|&[a, b, c]| {
            let [pa, pb, pc] = [a, b, c].map(|i| positions[i as usize]);
            a != b && b != c && a != c && (pb - pa).cross(pc - pa) != Vec3::ZERO
        })
        .collect();
    let degenerate_triangles = before - triangles.len();
    // 3. Components.
    let mut sets = DisjointSets::new(positions.len());
    for &[a, b, c] in &triangles {
        sets.union(a, b);
        sets.union(a, c);
    }
    let roots: Vec<u32> = triangles.iter().map(|t| sets.find(t[0])).collect();
    let mut counts: FastMap<u32, usize> = FastMap::default();
    for &r in &roots {
        *counts.entry(r).or_default() += 1;
    }
    let mut sizes: Vec<usize> = counts.values().copied().collect();
    sizes.sort_unstable_by(|a, b| b.cmp(a));
    let nth_largest = opts.max_components.and_then(|k| sizes.get(k.max(1) - 1).copied()).unwrap_or(0);
    let threshold = opts.min_component_triangles.max(nth_largest);
    let components_kept = sizes.iter().filter(|&&s| s >= threshold).count();
    let components_dropped = sizes.len() - components_kept;
    let mut kept_tris = Vec::with_capacity(triangles.len());
    let mut dropped_triangles = 0;
    for (t, r) in triangles.into_iter().zip(roots) {
        if counts[&r] >= threshold { kept_tris.push(t) } else { dropped_triangles += 1 }
    }
    // 4. Unreferenced vertices.
    let mut new_index = vec![u32::MAX; positions.len()];
    kept_tris.iter().flatten().for_each(|&i| new_index[i as usize] = 0);
    let mut out = TriangleMesh::new();
    for (i, p) in positions.into_iter().enumerate() {
        if new_index[i] == 0 {
            new_index[i] = out.positions.len() as u32;
            out.positions.push(p);
        }
    }
    out.indices = kept_tris.into_iter().map(|t| t.map(|i| new_index[i as usize])).collect();
    let normals = out.vertex_normals();
    CleanedMesh {
        mesh: out,
        normals,
        welded_vertices,
        degenerate_triangles,
        components_kept,
        components_dropped,
        dropped_triangles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{box_mesh, ellipsoid};
    use glam::Quat;

    fn keep_all() -> CleanOptions {
        CleanOptions { min_component_triangles: 1, max_components: None }
    }

    #[test]
    fn small_components_are_dropped_and_the_rest_reindexed() {
        let big = ellipsoid(Vec3::ZERO, Vec3::ONE, 8, 12);
        let mut mesh = box_mesh(Vec3::new(5.0, 0.0, 0.0), Vec3::splat(0.1), Quat::IDENTITY); // 12 triangles
        mesh.append(&big);
        mesh.positions.push(Vec3::splat(9.0)); // unreferenced
        let out = clean_mesh(mesh.clone(), &CleanOptions { min_component_triangles: 13, max_components: None });
        assert_eq!((out.components_kept, out.components_dropped, out.dropped_triangles), (1, 1, 12));
        assert_eq!(out.mesh.triangle_count(), big.triangle_count());
        assert!(out.mesh.is_closed() && out.mesh.has_consistent_winding());
        assert!((out.mesh.signed_volume() - big.signed_volume()).abs() < 1e-5);
        assert_eq!(out.mesh.positions.len(), big.positions.len(), "the far box and the stray vertex are gone");
        // max_components = 1 keeps only the largest, even with a low size floor.
        let one = clean_mesh(mesh, &CleanOptions { min_component_triangles: 1, max_components: Some(1) });
        assert_eq!((one.components_kept, one.mesh.triangle_count()), (1, big.triangle_count()));
    }

    #[test]
    fn welding_and_degenerate_triangles() {
        // Two triangles sharing an edge through duplicated vertices, one zero-area sliver,
        // one triangle repeating a vertex.
        let mesh = TriangleMesh {
            positions: vec![
                Vec3::ZERO,
                Vec3::X,
                Vec3::Y,
                Vec3::X,
                Vec3::Y,
                Vec3::ONE,
                Vec3::new(2.0, 0.0, 0.0),
                Vec3::new(-0.0, 0.0, 0.0),
            ],
            indices: vec![[0, 1, 2], [3, 5, 4], [0, 1, 6], [7, 0, 2]],
        };
        let out = clean_mesh(mesh, &keep_all());
        assert_eq!(out.welded_vertices, 3, "X, Y and −0 duplicates");
        assert_eq!(out.degenerate_triangles, 2, "the collinear sliver and the repeated index");
        assert_eq!(out.mesh.triangle_count(), 2);
        assert_eq!(out.components_kept, 1, "welding joined the two triangles");
        assert_eq!(out.mesh.positions.len(), 4);
    }

    #[test]
    fn normals_of_a_box_point_out_along_the_corner_diagonals() {
        let out = clean_mesh(box_mesh(Vec3::ZERO, Vec3::ONE, Quat::IDENTITY), &keep_all());
        for (p, n) in out.mesh.positions.iter().zip(&out.normals) {
            assert!((n.length() - 1.0).abs() < 1e-5);
            assert!(n.dot(p.normalize()) > 0.5, "{p} {n}");
        }
    }
}
