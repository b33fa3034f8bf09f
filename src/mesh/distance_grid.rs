//! A collision mesh as a signed-distance grid: built once on the CPU from the BVH, sampled
//! trilinearly — here and, identically, in `shaders/distance_grid.wgsl` — where a GPU kernel
//! needs the mesh (the GPU solver's snapping of landed particles), since a BVH walk per
//! particle does not suit a shader.
//!
//! **Values.** Node `(i, j, k)` at `origin + h·(i, j, k)` holds `s · d`, `d` the exact distance
//! to the closest point of the surface ([`CollisionMesh::closest_point`]) and `s = −1` inside
//! the mesh ([`CollisionMesh::contains`], a majority of ray parities), `+1` outside; an open
//! mesh has no inside, so its grid is the unsigned distance. The grid spans the mesh bounds
//! plus [`PADDING_CELLS`] cells on every side.
//!
//! **Sampling** (Bridson, *Fluid Simulation for Computer Graphics*, §4.1): `φ(p)` is the
//! trilinear interpolation of the 8 nodes around `p` and `∇φ(p)` its exact derivative (the
//! gradient of the trilinear patch). For a distance field `|∇φ| ≈ 1`, so `n = ∇φ / |∇φ|` is the
//! surface normal direction and `p − φ(p) n` the closest surface point, to within the grid's
//! resolution: trilinear interpolation of a 1-Lipschitz field is off by at most `h` near the
//! surface (tested against the exact BVH distance in the tests below).

use glam::{UVec3, Vec3};
use rayon::prelude::*;

use super::CollisionMesh;

/// Cells of padding around the mesh bounds: a particle within two cells of the surface (the
/// snapping range of the weather, `MAX_SNAP_DISTANCE_CELLS` of the simulation at 64³) still
/// samples inside the grid.
pub const PADDING_CELLS: u32 = 4;
/// Steps of the closest-point iteration of [`DistanceGrid::snap`] at most.
pub const SNAP_ITERATIONS: u32 = 4;
/// [`DistanceGrid::snap`] stops when the point is this many cells from `offset` outside.
pub const SNAP_TOLERANCE: f32 = 0.05;

/// Cells of clearance a snapping kernel adds to its offset: the grid's zero level set can lie
/// up to ~0.1 cell off the exact surface near edges (where trilinear interpolation of the
/// distance blends two faces; measured on a box, `effects::simulation::gpu_tests`), so a
/// snap aimed a quarter cell further out lands outside the exact mesh.
pub const SNAP_CLEARANCE: f32 = 0.25;

/// The finest grid accepted along the longest axis: 512 cells (a cube's 520³ nodes with the
/// padding are 562 MB of f32; the memory limit is checked too).
pub const MAX_CELLS: u32 = 512;

/// Why a grid cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DistanceGridError {
    /// The resolution is 0 or above [`MAX_CELLS`].
    #[error("distance grid: {0} cells along the longest axis, expected 1 to {MAX_CELLS}")]
    Resolution(u32),
    /// The grid would not fit in the memory limit ([`crate::limits`]).
    #[error("{0}")]
    TooLarge(String),
    /// The mesh has no extent.
    #[error("distance grid: the mesh has no extent (bounds {0:?})")]
    Degenerate(String),
}

/// A signed-distance grid of a collision mesh (see the module notes).
#[derive(Debug, Clone, PartialEq)]
pub struct DistanceGrid {
    /// Position of node (0, 0, 0).
    pub origin: Vec3,
    /// Node spacing `h`.
    pub spacing: f32,
    /// Nodes per axis.
    pub dims: UVec3,
    /// Signed distances, x fastest, then y, then z.
    pub values: Vec<f32>,
}

impl DistanceGrid {
    /// Samples `mesh` with `cells` cells along its longest axis (plus [`PADDING_CELLS`]).
    pub fn build(mesh: &CollisionMesh, cells: u32) -> Result<Self, DistanceGridError> {
        Self::build_padded(mesh, cells, PADDING_CELLS)
    }

    /// [`build`](Self::build) with `padding` cells on every side instead (a caller that
    /// samples points up to some distance from the surface pads by at least that distance;
    /// at most [`MAX_CELLS`]).
    pub fn build_padded(mesh: &CollisionMesh, cells: u32, padding: u32) -> Result<Self, DistanceGridError> {
        if cells == 0 || cells > MAX_CELLS || padding > MAX_CELLS {
            return Err(DistanceGridError::Resolution(cells));
        }
        let b = mesh.bounds();
        let longest = b.size().max_element();
        if !(longest.is_finite() && longest > 0.0) {
            return Err(DistanceGridError::Degenerate(format!("{b:?}")));
        }
        let spacing = longest / cells as f32;
        let pad = padding as f32 * spacing;
        let origin = b.min - Vec3::splat(pad);
        let dims = ((b.size() + Vec3::splat(2.0 * pad)) / spacing).ceil().as_uvec3() + UVec3::ONE;
        let nodes = u64::from(dims.x) * u64::from(dims.y) * u64::from(dims.z);
        let limit = crate::limits::memory_limit();
        crate::limits::check(|| format!("a {} × {} × {} distance grid", dims.x, dims.y, dims.z), nodes * 4, limit)
            .map_err(|e| DistanceGridError::TooLarge(e.to_string()))?;
        // One x-row per task: the values are the only allocation.
        let mut values = vec![0.0f32; nodes as usize];
        values.par_chunks_mut(dims.x as usize).enumerate().for_each(|(row, out)| {
            let (j, k) = (row as u32 % dims.y, row as u32 / dims.y);
            for (i, v) in out.iter_mut().enumerate() {
                let p = origin + spacing * Vec3::new(i as f32, j as f32, k as f32);
                let d = mesh.closest_point(p).distance;
                *v = if mesh.contains(p) { -d } else { d };
            }
        });
        Ok(Self { origin, spacing, dims, values })
    }

    fn at(&self, i: u32, j: u32, k: u32) -> f32 {
        self.values[((k * self.dims.y + j) * self.dims.x + i) as usize]
    }

    /// `(φ(p), ∇φ(p))`, or `None` outside the grid (or for a non-finite `p`).
    pub fn sample(&self, p: Vec3) -> Option<(f32, Vec3)> {
        let g = (p - self.origin) / self.spacing;
        let last = (self.dims - UVec3::ONE).as_vec3();
        if !(g.is_finite() && g.cmpge(Vec3::ZERO).all() && g.cmple(last).all()) {
            return None;
        }
        // The cell's lower node, kept one below the last so the upper node exists.
        let c = g.floor().min(last - Vec3::ONE).max(Vec3::ZERO);
        let (i, j, k) = (c.x as u32, c.y as u32, c.z as u32);
        let t = g - c;
        let v = |a: u32, b: u32, cc: u32| self.at(i + a, j + b, k + cc);
        let lerp = |a: f32, b: f32, s: f32| a + (b - a) * s;
        // Along x on the cell's four x-edges, then y, then z.
        let (x00, x10) = (lerp(v(0, 0, 0), v(1, 0, 0), t.x), lerp(v(0, 1, 0), v(1, 1, 0), t.x));
        let (x01, x11) = (lerp(v(0, 0, 1), v(1, 0, 1), t.x), lerp(v(0, 1, 1), v(1, 1, 1), t.x));
        let (y0, y1) = (lerp(x00, x10, t.y), lerp(x01, x11, t.y));
        let phi = lerp(y0, y1, t.z);
        // The trilinear patch's derivative along each axis.
        let dx_at = |b: u32, cc: u32| v(1, b, cc) - v(0, b, cc);
        let dx = lerp(lerp(dx_at(0, 0), dx_at(1, 0), t.y), lerp(dx_at(0, 1), dx_at(1, 1), t.y), t.z);
        let dy = lerp(x10 - x00, x11 - x01, t.z);
        let dz = y1 - y0;
        Some((phi, Vec3::new(dx, dy, dz) / self.spacing))
    }

    /// The point `offset` outside the surface nearest `p`, by the closest-point iteration
    /// `q ← q − (φ(q) − offset) n(q)` (`n` the unit gradient) from `q = p`, at most
    /// [`SNAP_ITERATIONS`] times, stopping once `|φ(q) − offset|` is below
    /// [`SNAP_TOLERANCE`] cells; returns `(q, n)` of the last step. One step is exact for a
    /// plane; more settle points near edges and inside corners, where the trilinear gradient
    /// blends two faces' normals. `None` outside the grid or where the gradient vanishes at
    /// `p`. Its twin is the GPU's snapping (`shaders/weather_freeze.wgsl`).
    pub fn snap(&self, p: Vec3, offset: f32) -> Option<(Vec3, Vec3)> {
        let (phi, grad) = self.sample(p)?;
        let mut n = grad.try_normalize()?;
        let mut q = p - (phi - offset) * n;
        for _ in 1..SNAP_ITERATIONS {
            let Some((phi, grad)) = self.sample(q) else { break };
            if (phi - offset).abs() < SNAP_TOLERANCE * self.spacing {
                break;
            }
            let Some(m) = grad.try_normalize() else { break };
            n = m;
            q -= (phi - offset) * n;
        }
        Some((q, n))
    }

    /// Heap bytes of the values.
    pub fn bytes(&self) -> usize {
        self.values.len() * 4
    }
}

#[cfg(test)]
mod tests {
    use glam::Quat;

    use super::*;
    use crate::mesh::{box_mesh, ellipsoid};
    use crate::rng::SplitMix64;

    fn exact(mesh: &CollisionMesh, p: Vec3) -> f32 {
        let d = mesh.closest_point(p).distance;
        if mesh.contains(p) { -d } else { d }
    }

    #[test]
    fn the_grid_interpolates_the_exact_signed_distance_to_within_a_cell() {
        let shapes = [
            CollisionMesh::new(ellipsoid(Vec3::new(0.2, 0.1, -0.3), Vec3::new(1.0, 0.6, 0.8), 32, 48)).expect("mesh"),
            CollisionMesh::new(box_mesh(Vec3::ZERO, Vec3::new(0.5, 0.3, 0.8), Quat::from_rotation_y(0.4)))
                .expect("mesh"),
        ];
        let mut rng = SplitMix64::new(9);
        for mesh in &shapes {
            let grid = DistanceGrid::build(mesh, 48).expect("grid");
            let h = grid.spacing;
            let b = mesh.bounds();
            let (mut inside, mut normals) = (0, 0);
            for _ in 0..2000 {
                let p = b.min - Vec3::splat(2.0 * h)
                    + (b.size() + Vec3::splat(4.0 * h)) * Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
                let (phi, grad) = grid.sample(p).expect("inside the padded grid");
                let truth = exact(mesh, p);
                assert!((phi - truth).abs() <= h, "φ({p}) = {phi}, exact {truth}, h {h}");
                inside += usize::from(truth < -h);
                // Away from the surface's edges the unit gradient is the exact direction.
                if truth > 2.0 * h {
                    let hit = mesh.closest_point(p);
                    let want = (p - hit.point) / hit.distance;
                    normals += usize::from(grad.normalize().dot(want) > 0.95);
                }
            }
            assert!(inside > 100, "points inside the mesh were sampled ({inside})");
            assert!(normals > 500, "{normals} unit gradients agree with the exact direction");
        }
    }

    #[test]
    fn snapping_lands_on_the_surface_plus_the_offset() {
        let mesh = CollisionMesh::new(ellipsoid(Vec3::ZERO, Vec3::splat(1.0), 48, 64)).expect("sphere");
        let grid = DistanceGrid::build(&mesh, 64).expect("grid");
        for p in [Vec3::new(1.05, 0.0, 0.0), Vec3::new(0.0, 0.9, 0.1), Vec3::new(-0.6, -0.6, 0.62)] {
            let (snapped, _) = grid.snap(p, 0.01).expect("near the sphere");
            let r = snapped.length();
            assert!((r - 1.01).abs() < 0.02, "{p} snapped to radius {r}");
            assert!(snapped.normalize().dot(p.normalize()) > 0.999, "along the normal");
        }
        assert_eq!(grid.sample(Vec3::splat(5.0)), None, "outside the grid");
        assert_eq!(grid.sample(Vec3::NAN), None);
        assert!(matches!(DistanceGrid::build(&mesh, 0), Err(DistanceGridError::Resolution(0))));
        assert!(matches!(DistanceGrid::build(&mesh, MAX_CELLS + 1), Err(DistanceGridError::Resolution(_))));
    }
}
