//! A bounding-volume hierarchy over triangles: closest-point and ray-crossing queries.
//!
//! **Build** — top-down binned SAH (Wald, *On fast Construction of SAH-based Bounding
//! Volume Hierarchies*, IEEE RT 2007): at each node the triangle centroids are binned into
//! [`SAH_BINS`] buckets along each axis, the split plane minimising
//! `area(L)·|L| + area(R)·|R|` is taken, and a node becomes a leaf when it holds at most
//! [`MAX_LEAF_TRIANGLES`] triangles or no split beats not splitting. Nodes live in one flat
//! array (children of an interior node are adjacent), and the triangles are copied in leaf
//! order so a leaf's triangles are contiguous in memory.
//!
//! **Closest point** — depth-first, nearer child first, pruning every node whose box is
//! farther than the best distance found so far (Ericson, *Real-Time Collision Detection*,
//! 2005, §6.3 and §5.1.5 for the point–triangle test). Ties go to the lowest original
//! triangle index, so the answer equals the brute-force [`TriangleMesh::closest_point`].
//!
//! **Ray crossings** — the signed count of the triangles a ray crosses (Möller & Trumbore,
//! *Fast, Minimum Storage Ray/Triangle Intersection*, JGT 1997), +1 where the ray leaves
//! through a triangle's front side, −1 where it enters: the winding number of the ray's
//! origin for a closed mesh.
//!
//! [`TriangleMesh::closest_point`]: super::TriangleMesh::closest_point

use glam::Vec3;

use super::closest_point_on_triangle;

/// Centroid buckets per axis for the SAH sweep: Wald (2007) finds 8–16 bins within a few
/// per cent of the full sweep's quality; 12 is the usual middle.
pub const SAH_BINS: usize = 12;
/// Largest leaf: four triangles share one box test, the usual balance between box and
/// triangle tests for closest-point queries.
pub const MAX_LEAF_TRIANGLES: usize = 4;
/// Depth beyond which nodes are split at the median instead of by SAH, so the depth (and
/// the fixed traversal stack) stays bounded: a median split halves the count, so at most
/// 32 more levels follow for a `u32` triangle count.
const MAX_SAH_DEPTH: usize = 64;
/// Traversal stack size: depth-first traversal holds at most one entry per level plus one,
/// and the tree is at most `MAX_SAH_DEPTH + 32` deep.
const STACK_SIZE: usize = 128;
/// Relative slack on the pruning distance: a computed closest point may lie a rounding
/// error outside its triangle's box, so a box is pruned only when it is clearly farther.
const PRUNE_SLACK: f32 = 1.0 + 1e-5;

/// One node of the flat array: a leaf when `count > 0` (triangles `first..first + count`
/// in leaf order), else an interior node whose children are `first` and `first + 1`.
#[derive(Debug, Clone, Copy)]
struct Node {
    min: Vec3,
    max: Vec3,
    first: u32,
    count: u32,
}

/// A BVH over a fixed set of triangles.
#[derive(Debug, Clone)]
pub struct Bvh {
    nodes: Vec<Node>,
    /// Triangle corners in leaf order.
    triangles: Vec<[Vec3; 3]>,
    /// Original index of each triangle in leaf order.
    ids: Vec<u32>,
}

/// Where a closest-point query landed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BvhHit {
    /// The nearest point of the mesh.
    pub point: Vec3,
    /// Its squared distance from the query point.
    pub distance_squared: f32,
    /// Original index of the triangle it lies on.
    pub triangle: u32,
}

#[derive(Clone, Copy)]
struct Bin {
    min: Vec3,
    max: Vec3,
    count: usize,
}

impl Bin {
    const EMPTY: Bin = Bin { min: Vec3::INFINITY, max: Vec3::NEG_INFINITY, count: 0 };

    fn grow(&mut self, min: Vec3, max: Vec3) {
        self.min = self.min.min(min);
        self.max = self.max.max(max);
        self.count += 1;
    }

    fn merged(self, other: Bin) -> Bin {
        Bin { min: self.min.min(other.min), max: self.max.max(other.max), count: self.count + other.count }
    }

    fn cost(&self) -> f32 {
        if self.count == 0 { 0.0 } else { half_area(self.min, self.max) * self.count as f32 }
    }
}

fn half_area(min: Vec3, max: Vec3) -> f32 {
    let e = (max - min).max(Vec3::ZERO);
    e.x * e.y + e.y * e.z + e.z * e.x
}

/// Squared distance from `p` to the box (0 inside).
fn box_distance_squared(p: Vec3, min: Vec3, max: Vec3) -> f32 {
    let d = (min - p).max(p - max).max(Vec3::ZERO);
    d.length_squared()
}

impl Bvh {
    /// Builds the hierarchy. Triangle indices must fit in `u32` (the caller checks).
    pub fn build(triangles: &[[Vec3; 3]]) -> Bvh {
        let n = triangles.len();
        let boxes: Vec<(Vec3, Vec3)> =
            triangles.iter().map(|[a, b, c]| (a.min(*b).min(*c), a.max(*b).max(*c))).collect();
        let centroids: Vec<Vec3> = boxes.iter().map(|(lo, hi)| 0.5 * (*lo + *hi)).collect();
        let mut order: Vec<u32> = (0..n as u32).collect();
        let mut nodes = Vec::with_capacity((2 * n / MAX_LEAF_TRIANGLES).max(1) + 1);
        nodes.push(Node { min: Vec3::ZERO, max: Vec3::ZERO, first: 0, count: 0 });
        // (node index, range start, range end, depth)
        let mut work = vec![(0usize, 0usize, n, 0usize)];
        while let Some((node, start, end, depth)) = work.pop() {
            let (min, max) = order[start..end].iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), &t| {
                (lo.min(boxes[t as usize].0), hi.max(boxes[t as usize].1))
            });
            nodes[node].min = min;
            nodes[node].max = max;
            let count = end - start;
            let split = if count <= MAX_LEAF_TRIANGLES {
                None
            } else {
                split_range(&mut order[start..end], &boxes, &centroids, half_area(min, max), depth)
            };
            match split {
                None => {
                    nodes[node].first = start as u32;
                    nodes[node].count = count as u32;
                }
                Some(mid) => {
                    let left = nodes.len();
                    nodes.push(Node { min: Vec3::ZERO, max: Vec3::ZERO, first: 0, count: 0 });
                    nodes.push(Node { min: Vec3::ZERO, max: Vec3::ZERO, first: 0, count: 0 });
                    nodes[node].first = left as u32;
                    nodes[node].count = 0;
                    work.push((left, start, start + mid, depth + 1));
                    work.push((left + 1, start + mid, end, depth + 1));
                }
            }
        }
        let triangles = order.iter().map(|&t| triangles[t as usize]).collect();
        Bvh { nodes, triangles, ids: order }
    }

    /// Number of nodes (for reports).
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// The nearest point to `p` among the triangles nearer than `sqrt(max_distance_squared)`
    /// (`f32::INFINITY` for no limit); `None` when there is none, or `p` is not finite.
    pub fn closest(&self, p: Vec3, max_distance_squared: f32) -> Option<BvhHit> {
        if self.triangles.is_empty() {
            return None;
        }
        let mut best: Option<BvhHit> = None;
        let mut best_d2 = max_distance_squared;
        let mut stack = [(0u32, 0.0f32); STACK_SIZE];
        let mut top = 1;
        stack[0] = (0, box_distance_squared(p, self.nodes[0].min, self.nodes[0].max));
        while top > 0 {
            top -= 1;
            let (index, d2) = stack[top];
            if d2 > best_d2 * PRUNE_SLACK {
                continue;
            }
            let node = self.nodes[index as usize];
            if node.count > 0 {
                let range = node.first as usize..(node.first + node.count) as usize;
                for (tri, &id) in self.triangles[range.clone()].iter().zip(&self.ids[range]) {
                    let q = closest_point_on_triangle(p, *tri);
                    let d2 = q.distance_squared(p);
                    let better = d2 < best_d2 || (d2 == best_d2 && best.is_some_and(|b| id < b.triangle));
                    if better || (best.is_none() && d2 <= best_d2) {
                        best_d2 = d2;
                        best = Some(BvhHit { point: q, distance_squared: d2, triangle: id });
                    }
                }
                continue;
            }
            let (l, r) = (node.first, node.first + 1);
            let dl = box_distance_squared(p, self.nodes[l as usize].min, self.nodes[l as usize].max);
            let dr = box_distance_squared(p, self.nodes[r as usize].min, self.nodes[r as usize].max);
            let (near, far) = if dl <= dr { ((l, dl), (r, dr)) } else { ((r, dr), (l, dl)) };
            for entry in [far, near] {
                if entry.1 <= best_d2 * PRUNE_SLACK {
                    stack[top] = entry;
                    top += 1;
                }
            }
        }
        best
    }

    /// The winding number of `origin` seen along the ray `origin + t·dir`, t > 0: +1 for
    /// each triangle the ray leaves through its front (counter-clockwise) side, −1 for each
    /// it enters. `dir` must have no zero component (the slab test divides by it).
    pub fn ray_crossings(&self, origin: Vec3, dir: Vec3) -> i32 {
        if self.triangles.is_empty() {
            return 0;
        }
        let inv = dir.recip();
        let mut total = 0;
        let mut stack = [0u32; STACK_SIZE];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let node = self.nodes[stack[top] as usize];
            if !ray_hits_box(origin, inv, node.min, node.max) {
                continue;
            }
            if node.count > 0 {
                let range = node.first as usize..(node.first + node.count) as usize;
                total += self.triangles[range].iter().map(|tri| ray_crossing(origin, dir, *tri)).sum::<i32>();
            } else {
                stack[top] = node.first;
                stack[top + 1] = node.first + 1;
                top += 2;
            }
        }
        total
    }
}

/// Partitions `order` (the triangles of one node) and returns the size of the left part,
/// or `None` to make the node a leaf.
fn split_range(
    order: &mut [u32],
    boxes: &[(Vec3, Vec3)],
    centroids: &[Vec3],
    node_half_area: f32,
    depth: usize,
) -> Option<usize> {
    let count = order.len();
    let (cmin, cmax) = order.iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), &t| {
        (lo.min(centroids[t as usize]), hi.max(centroids[t as usize]))
    });
    let extent = cmax - cmin;
    let median = |order: &mut [u32]| {
        let axis = extent.max_position();
        order.select_nth_unstable_by(count / 2, |&a, &b| {
            centroids[a as usize][axis].total_cmp(&centroids[b as usize][axis])
        });
        Some(count / 2)
    };
    if depth >= MAX_SAH_DEPTH || extent.max_element() <= 0.0 {
        // Past the depth bound, or every centroid identical: halve by index order.
        return if extent.max_element() <= 0.0 { Some(count / 2) } else { median(order) };
    }
    let mut best: Option<(f32, usize, usize)> = None; // (cost, axis, bins on the left)
    for axis in 0..3 {
        if extent[axis] <= 0.0 {
            continue;
        }
        let scale = SAH_BINS as f32 / extent[axis];
        let bin_of = |t: u32| (((centroids[t as usize][axis] - cmin[axis]) * scale) as usize).min(SAH_BINS - 1);
        let mut bins = [Bin::EMPTY; SAH_BINS];
        for &t in order.iter() {
            bins[bin_of(t)].grow(boxes[t as usize].0, boxes[t as usize].1);
        }
        // Sweep from the right to get the cost of every right part, then from the left.
        let mut right_costs = [0.0f32; SAH_BINS];
        let mut acc = Bin::EMPTY;
        for split in (1..SAH_BINS).rev() {
            acc = acc.merged(bins[split]);
            right_costs[split] = acc.cost();
        }
        let mut left = Bin::EMPTY;
        for split in 1..SAH_BINS {
            left = left.merged(bins[split - 1]);
            if left.count == 0 || left.count == count {
                continue;
            }
            let cost = left.cost() + right_costs[split];
            if best.is_none_or(|(c, _, _)| cost < c) {
                best = Some((cost, axis, split));
            }
        }
    }
    let Some((cost, axis, split)) = best else { return median(order) };
    if count <= MAX_LEAF_TRIANGLES * 4 && cost >= node_half_area * count as f32 {
        return None; // splitting a small node would not pay for the extra box tests
    }
    let scale = SAH_BINS as f32 / extent[axis];
    let mut left = 0;
    for i in 0..count {
        let bin = (((centroids[order[i] as usize][axis] - cmin[axis]) * scale) as usize).min(SAH_BINS - 1);
        if bin < split {
            order.swap(i, left);
            left += 1;
        }
    }
    Some(left)
}

/// Slab test: does the ray (t ≥ 0) meet the box?
fn ray_hits_box(origin: Vec3, inv_dir: Vec3, min: Vec3, max: Vec3) -> bool {
    let t0 = (min - origin) * inv_dir;
    let t1 = (max - origin) * inv_dir;
    let near = t0.min(t1).max_element();
    let far = t0.max(t1).min_element();
    far >= near.max(0.0)
}

/// Möller–Trumbore: +1 when the ray leaves through the triangle's front side, −1 when it
/// enters, 0 when it misses (or runs parallel to the plane, or the hit is at t ≤ 0).
fn ray_crossing(origin: Vec3, dir: Vec3, [a, b, c]: [Vec3; 3]) -> i32 {
    let e1 = b - a;
    let e2 = c - a;
    let pvec = dir.cross(e2);
    let det = e1.dot(pvec); // = −dir · ((b − a) × (c − a))
    if det == 0.0 || !det.is_finite() {
        return 0;
    }
    let inv_det = 1.0 / det;
    let tvec = origin - a;
    let u = tvec.dot(pvec) * inv_det;
    if !(0.0..=1.0).contains(&u) {
        return 0;
    }
    let qvec = tvec.cross(e1);
    let v = dir.dot(qvec) * inv_det;
    if v < 0.0 || u + v > 1.0 {
        return 0;
    }
    let t = e2.dot(qvec) * inv_det;
    if t <= 0.0 {
        return 0;
    }
    if det < 0.0 { 1 } else { -1 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{TriangleMesh, box_mesh, ellipsoid};
    use crate::rng::SplitMix64;
    use glam::Quat;

    fn corners(mesh: &TriangleMesh) -> Vec<[Vec3; 3]> {
        (0..mesh.triangle_count()).map(|i| mesh.triangle(i)).collect()
    }

    #[test]
    fn every_triangle_is_in_exactly_one_leaf_and_boxes_nest() {
        let mesh = ellipsoid(Vec3::ZERO, Vec3::new(1.0, 0.5, 2.0), 12, 20);
        let bvh = Bvh::build(&corners(&mesh));
        let mut sorted = bvh.ids.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..mesh.triangle_count() as u32).collect::<Vec<_>>());
        for node in bvh.nodes.iter().filter(|n| n.count == 0) {
            for child in [node.first, node.first + 1].map(|c| bvh.nodes[c as usize]) {
                assert!(child.min.cmpge(node.min).all() && child.max.cmple(node.max).all());
            }
        }
        for leaf in bvh.nodes.iter().filter(|n| n.count > 0) {
            assert!(leaf.count as usize <= MAX_LEAF_TRIANGLES * 4);
            for tri in &bvh.triangles[leaf.first as usize..(leaf.first + leaf.count) as usize] {
                assert!(tri.iter().all(|v| v.cmpge(leaf.min).all() && v.cmple(leaf.max).all()));
            }
        }
    }

    #[test]
    fn closest_matches_brute_force_including_ties() {
        let mut mesh = box_mesh(Vec3::ZERO, Vec3::new(1.0, 0.5, 0.25), Quat::from_rotation_y(0.3));
        mesh.append(&ellipsoid(Vec3::new(2.0, 0.0, 0.0), Vec3::splat(0.7), 8, 12));
        let bvh = Bvh::build(&corners(&mesh));
        let mut rng = SplitMix64::new(11);
        for _ in 0..500 {
            let p = Vec3::new(rng.range_f32(-2.0, 4.0), rng.range_f32(-2.0, 2.0), rng.range_f32(-2.0, 2.0));
            let (q, d, t) = mesh.closest_point(p).expect("non-empty");
            let hit = bvh.closest(p, f32::INFINITY).expect("hit");
            assert_eq!((hit.point, hit.triangle as usize), (q, t), "query {p}");
            assert!((hit.distance_squared.sqrt() - d).abs() <= 1e-6 * d.max(1.0));
        }
        assert!(bvh.closest(Vec3::splat(10.0), 1.0).is_none(), "nothing within the limit");
        assert!(bvh.closest(Vec3::NAN, f32::INFINITY).is_none());
    }

    #[test]
    fn ray_crossings_count_the_winding_number_of_a_box() {
        let mesh = box_mesh(Vec3::ZERO, Vec3::ONE, Quat::IDENTITY);
        let bvh = Bvh::build(&corners(&mesh));
        let dir = Vec3::new(0.123, 1.0, 0.0457);
        assert_eq!(bvh.ray_crossings(Vec3::new(0.1, 0.2, 0.3), dir), 1);
        assert_eq!(bvh.ray_crossings(Vec3::new(0.1, -3.0, 0.3), dir), 0, "enters then leaves");
        assert_eq!(bvh.ray_crossings(Vec3::new(0.1, 3.0, 0.3), dir), 0, "points away");
        assert_eq!(bvh.ray_crossings(Vec3::new(0.1, -3.0, 0.3), -dir), 0, "misses entirely");
    }

    #[test]
    fn coincident_triangles_still_build() {
        let tri = [Vec3::ZERO, Vec3::X, Vec3::Y];
        let bvh = Bvh::build(&vec![tri; 50]);
        let hit = bvh.closest(Vec3::new(0.2, 0.2, 1.0), f32::INFINITY).expect("hit");
        assert_eq!(hit.triangle, 0, "ties go to the lowest index");
        assert!((hit.distance_squared - 1.0).abs() < 1e-6);
    }
}
