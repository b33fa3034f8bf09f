//! Marching-cubes case tables (Lorensen & Cline 1987, "Marching Cubes: A High Resolution 3D
//! Surface Construction Algorithm", SIGGRAPH), in Bourke's numbering ("Polygonising a scalar
//! field", 1994): corner `c` sits at `CORNERS[c]`, edge `e` joins `EDGES[e]`, and bit `c` of a
//! cube's case index is set when corner `c` is **inside** (its value below the iso level).
//!
//! The 256 triangle lists are *derived* here once, at first use, rather than transcribed, so
//! no typo can hide in 4,096 numbers. For each case:
//! 1. on each of the six faces the crossed edges are paired into segments. A face with two
//!    crossings has one segment. A face with four (the ambiguous face: inside corners on a
//!    diagonal) pairs the two edges around each *inside* corner, so inside corners are
//!    separated and outside corners joined. The rule reads only the face's four corners,
//!    and both cubes that share the face see the same corners, so they cut it identically:
//!    no cracks, and a closed field gives a closed mesh (the property Bourke's table has
//!    and the original 15-case table with complementary symmetry lacks; Nielson & Hamann
//!    1991 describe the holes);
//! 2. each segment is directed so that, with `n` the face's outward normal and `g` pointing
//!    in the face from the inside corners to the outside ones, it runs along `g × n`. That is
//!    the direction in which the boundary of a surface whose normal points outward (towards
//!    larger values) runs counter-clockwise;
//! 3. the directed segments chain into closed loops (each crossed edge lies on two faces),
//!    and each loop is fan-triangulated from its first vertex, counter-clockwise seen from
//!    outside, the convention of [`crate::mesh::TriangleMesh`].
//!
//! The edge table (which edges a case crosses) is exactly Bourke's `edgeTable`; the tests
//! check it, and check the triangle lists against Bourke's single-corner cases.

use std::sync::OnceLock;

/// Corner offsets of the unit cube, Bourke's order.
pub const CORNERS: [[u8; 3]; 8] =
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]];

/// The 12 edges as corner pairs, Bourke's order: 0–3 the z = 0 square, 4–7 the z = 1 square,
/// 8–11 the vertical edges.
pub const EDGES: [[u8; 2]; 12] =
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]];

/// The six faces: corners in cyclic order around the face, and the face's outward normal.
const FACES: [([u8; 4], [i8; 3]); 6] = [
    ([0, 1, 2, 3], [0, 0, -1]),
    ([4, 5, 6, 7], [0, 0, 1]),
    ([0, 1, 5, 4], [0, -1, 0]),
    ([3, 2, 6, 7], [0, 1, 0]),
    ([0, 3, 7, 4], [-1, 0, 0]),
    ([1, 2, 6, 5], [1, 0, 0]),
];

/// Most triangles one case produces: 12 crossed edges in loops of at least three vertices
/// give at most 12 − 2 = 10 (one loop); the derivation asserts it.
pub const MAX_CASE_TRIANGLES: usize = 10;

/// The triangles of one case: `count` triangles of edge indices.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CaseTriangles {
    /// Number of triangles used.
    pub count: u8,
    /// Edge indices, three per triangle, counter-clockwise seen from outside.
    pub triangles: [[u8; 3]; MAX_CASE_TRIANGLES],
}

impl CaseTriangles {
    /// The triangles in use.
    pub fn as_slice(&self) -> &[[u8; 3]] {
        &self.triangles[..usize::from(self.count)]
    }
}

/// The derived tables.
#[derive(Debug)]
pub struct Tables {
    /// Bit `e` set when the case crosses edge `e` (Bourke's `edgeTable`).
    pub edges: [u16; 256],
    /// Triangles per case.
    pub triangles: [CaseTriangles; 256],
}

/// The tables, derived on first use.
pub fn tables() -> &'static Tables {
    static TABLES: OnceLock<Tables> = OnceLock::new();
    TABLES.get_or_init(derive_tables)
}

fn edge_between(a: u8, b: u8) -> u8 {
    let e = EDGES.iter().position(|&[p, q]| (p, q) == (a, b) || (p, q) == (b, a));
    e.expect("face corners are joined by a cube edge") as u8
}

fn corner_pos(c: u8) -> [f32; 3] {
    CORNERS[usize::from(c)].map(f32::from)
}

fn edge_mid(e: u8) -> [f32; 3] {
    let [a, b] = EDGES[usize::from(e)].map(corner_pos);
    [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), 0.5 * (a[2] + b[2])]
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn mean(points: impl Iterator<Item = [f32; 3]>) -> [f32; 3] {
    let (mut s, mut n) = ([0.0f32; 3], 0.0f32);
    for p in points {
        s = [s[0] + p[0], s[1] + p[1], s[2] + p[2]];
        n += 1.0;
    }
    s.map(|v| v / n)
}

/// Directed segments `(from edge, to edge)` of one face for one case (step 1 and 2 of the
/// module notes).
fn face_segments(case: u8, corners: [u8; 4], normal: [i8; 3]) -> Vec<(u8, u8)> {
    let inside = |c: u8| case & (1 << c) != 0;
    let n = normal.map(f32::from);
    // Crossed edges by their position i around the face (edge i joins corners i and i+1).
    let crossed: Vec<usize> = (0..4).filter(|&i| inside(corners[i]) != inside(corners[(i + 1) % 4])).collect();
    let pairs: Vec<(usize, usize)> = match crossed.len() {
        0 => Vec::new(),
        2 => vec![(crossed[0], crossed[1])],
        // Ambiguous face: the edges around each inside corner k are k−1 and k.
        4 => (0..4).filter(|&k| inside(corners[k])).map(|k| ((k + 3) % 4, k)).collect(),
        _ => unreachable!("a square's sign changes come in pairs"),
    };
    let edge_at = |i: usize| edge_between(corners[i], corners[(i + 1) % 4]);
    pairs
        .into_iter()
        .map(|(i, j)| {
            let (a, b) = (edge_at(i), edge_at(j));
            let mid = mean([edge_mid(a), edge_mid(b)].into_iter());
            let g = if (i + 1) % 4 == j || (j + 1) % 4 == i {
                // The segment cuts off the corner shared by edges i and j.
                let shared = if (i + 1) % 4 == j { corners[j] } else { corners[i] };
                let c = corner_pos(shared);
                if inside(shared) { sub(mid, c) } else { sub(c, mid) }
            } else {
                // Opposite edges: two inside corners on one side, two outside on the other.
                let outs = mean(corners.iter().filter(|&&c| !inside(c)).map(|&c| corner_pos(c)));
                let ins = mean(corners.iter().filter(|&&c| inside(c)).map(|&c| corner_pos(c)));
                sub(outs, ins)
            };
            let along = dot(sub(edge_mid(b), edge_mid(a)), cross(g, n));
            debug_assert!(along.abs() > 1e-6, "a segment lies across g × n");
            if along > 0.0 { (a, b) } else { (b, a) }
        })
        .collect()
}

fn derive_case(case: u8) -> CaseTriangles {
    let segments: Vec<(u8, u8)> = FACES.iter().flat_map(|&(corners, n)| face_segments(case, corners, n)).collect();
    let mut next = [u8::MAX; 12];
    for &(a, b) in &segments {
        assert_eq!(next[usize::from(a)], u8::MAX, "case {case}: edge {a} starts two segments");
        next[usize::from(a)] = b;
    }
    let mut used = [false; 12];
    let mut out = CaseTriangles { count: 0, triangles: [[0; 3]; MAX_CASE_TRIANGLES] };
    for &(start, _) in &segments {
        if used[usize::from(start)] {
            continue;
        }
        let mut lp = Vec::new();
        let mut e = start;
        while !used[usize::from(e)] {
            used[usize::from(e)] = true;
            lp.push(e);
            e = next[usize::from(e)];
            assert_ne!(e, u8::MAX, "case {case}: an open chain of segments");
        }
        assert_eq!(e, start, "case {case}: a chain that does not close on itself");
        for k in 1..lp.len() - 1 {
            out.triangles[usize::from(out.count)] = [lp[0], lp[k], lp[k + 1]];
            out.count += 1;
        }
    }
    out
}

fn derive_tables() -> Tables {
    let mut edges = [0u16; 256];
    let mut triangles = [CaseTriangles { count: 0, triangles: [[0; 3]; MAX_CASE_TRIANGLES] }; 256];
    for case in 0..=255u8 {
        for (e, &[a, b]) in EDGES.iter().enumerate() {
            if (case >> a) & 1 != (case >> b) & 1 {
                edges[usize::from(case)] |= 1 << e;
            }
        }
        triangles[usize::from(case)] = derive_case(case);
    }
    Tables { edges, triangles }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bourke's `edgeTable`, first row and a few later entries, typed from his page.
    #[test]
    fn edge_table_matches_bourke() {
        let t = tables();
        let first_row = [0x0, 0x109, 0x203, 0x30a, 0x406, 0x50f, 0x605, 0x70c];
        assert_eq!(&t.edges[..8], &first_row);
        assert_eq!(t.edges[8], 0x80c);
        assert_eq!(t.edges[15], 0xf00);
        assert_eq!(t.edges[255], 0);
        // Complementary cases cross the same edges.
        for c in 0..256 {
            assert_eq!(t.edges[c], t.edges[255 - c]);
        }
    }

    fn same_triangle(a: [u8; 3], b: [u8; 3]) -> bool {
        (0..3).any(|r| [a[r], a[(r + 1) % 3], a[(r + 2) % 3]] == b)
    }

    /// Bourke's single-corner cases list `{0, 8, 3}`, `{0, 1, 9}`, ...: the same corner cut
    /// with the opposite winding (his normals point at the inside corner).
    #[test]
    fn single_corner_cases_cut_that_corner_like_bourke() {
        let t = tables();
        let bourke = [[0, 8, 3], [0, 1, 9], [1, 2, 10], [3, 11, 2], [4, 7, 8], [9, 5, 4], [10, 6, 5], [7, 6, 11]];
        for (corner, tri) in bourke.into_iter().enumerate() {
            let got = t.triangles[1 << corner].as_slice();
            assert_eq!(got.len(), 1, "corner {corner}");
            assert!(same_triangle(got[0], [tri[0], tri[2], tri[1]]), "corner {corner}: {got:?} vs {tri:?}");
        }
    }

    #[test]
    fn every_case_uses_exactly_its_crossed_edges_and_closes_its_loops() {
        let t = tables();
        for case in 0..256 {
            let tris = t.triangles[case].as_slice();
            let mut seen = 0u16;
            tris.iter().flatten().for_each(|&e| seen |= 1 << e);
            assert_eq!(seen, t.edges[case], "case {case}");
            // Each loop of k crossed edges gives k − 2 triangles, so at most crossed − 2.
            let crossed = t.edges[case].count_ones() as usize;
            assert!(tris.len() <= crossed.saturating_sub(2), "case {case}: {} triangles", tris.len());
        }
        assert!(t.triangles[0].as_slice().is_empty() && t.triangles[255].as_slice().is_empty());
    }
}
