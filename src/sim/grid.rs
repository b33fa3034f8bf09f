//! The dense background grid and the precomputed mass of the stationary scene.
//!
//! The simulation box is the unit cube `[0, 1]³` (metres) covered by `n³` nodes at
//! `x_i = i · dx`, `dx = 1/n` (default `n = 64`, the paper's resolution). Node `(i, j, k)` is
//! stored at `(i · n + j) · n + k` as a [`Vec4`]: after P2G `xyz` is the momentum `(mv)_i` and
//! `w` the mass `m_i`; after the grid update `xyz` is the velocity `v_i` (Hu et al. 2018).
//!
//! **Boundary conditions of the grid update** (as the reference solver, taichi_elements):
//! * a *sticky ground plane* at height `y = ground`: nodes with `j · dx < ground` get `v = 0`;
//! * an *open box*: nodes within [`BOUNDARY_CELLS`] of a face (`i < 3` or `i > n − 3` per axis)
//!   have the outward component of `v` zeroed (a separating slip wall: material can slide along
//!   it and move away from it, never through it). The walls can be switched off, and then
//!   particles leave the grid and are reported.
//!
//! **Stationary material** (the scene's Gaussians): the reference iterates stationary particles
//! every substep, but their state never changes (`v = 0`, `C = 0`, `F = I`, so `τ = 0`), so
//! their whole P2G contribution is `m_i += Σ_p w_ip m_p` with zero momentum. [`StaticMass`]
//! accumulates that once and the grid update adds it every substep: the same grid, without
//! iterating the scene.

use glam::{Vec3, Vec4};

use super::kernel::{STENCIL, Stencil, nearest_node};

/// Default grid resolution per axis (the paper's 64³).
pub const DEFAULT_RESOLUTION: usize = 64;
/// Width of the open box's wall layer, in cells (the reference's `padding = 3`, which also
/// keeps every particle's 3-node stencil clear of the grid edge while it is held by the wall).
pub const BOUNDARY_CELLS: usize = 3;

/// The MPM background grid.
#[derive(Debug, Clone)]
pub struct Grid {
    n: usize,
    dx: f32,
    /// `xyz`: momentum after P2G, velocity after the grid update; `w`: mass.
    pub(super) nodes: Vec<Vec4>,
}

impl Grid {
    /// An `n`³ grid of zero nodes.
    pub fn new(n: usize) -> Self {
        Self { n, dx: 1.0 / n as f32, nodes: vec![Vec4::ZERO; n * n * n] }
    }

    /// Nodes per axis.
    pub fn resolution(&self) -> usize {
        self.n
    }

    /// Node spacing `1/n`, metres.
    pub fn dx(&self) -> f32 {
        self.dx
    }

    /// Flat index of node `(i, j, k)`.
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (i * self.n + j) * self.n + k
    }

    /// Every node: `xyz` velocity (momentum between P2G and the grid update), `w` mass.
    pub fn nodes(&self) -> &[Vec4] {
        &self.nodes
    }
}

/// Boundary conditions applied to grid velocities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridBoundary {
    /// Height of the sticky ground plane, metres (`None`: no plane).
    pub ground: Option<f32>,
    /// Whether the open box's walls are on.
    pub walls: bool,
}

/// The grid update of one node: `v = (mv)/m + dt g` where the node has mass (including the
/// stationary mass `static_m`), then the boundary conditions of the module notes.
#[inline]
pub fn update_node(
    node: Vec4,
    static_m: f32,
    ijk: [usize; 3],
    n: usize,
    dx: f32,
    dt_g: Vec3,
    bc: GridBoundary,
) -> Vec4 {
    let m = node.w + static_m;
    if m <= 0.0 {
        return Vec4::ZERO;
    }
    let mut v = node.truncate() / m + dt_g;
    if let Some(ground) = bc.ground
        && (ijk[1] as f32) * dx < ground
    {
        v = Vec3::ZERO;
    }
    if bc.walls {
        for (axis, &i) in ijk.iter().enumerate() {
            if (i < BOUNDARY_CELLS && v[axis] < 0.0) || (i > n - BOUNDARY_CELLS && v[axis] > 0.0) {
                v[axis] = 0.0;
            }
        }
    }
    v.extend(m)
}

/// The grid mass of the stationary scene (module notes), built once, added every substep.
#[derive(Debug, Clone)]
pub struct StaticMass {
    n: usize,
    inv_dx: f32,
    mass: Vec<f32>,
    total: f64,
}

impl StaticMass {
    /// An empty field on an `n`³ grid.
    pub fn new(n: usize) -> Self {
        Self { n, inv_dx: n as f32, mass: vec![0.0; n * n * n], total: 0.0 }
    }

    /// The index of the node nearest to `x` (`round(x/dx)` per axis), or `None` off the grid.
    #[inline]
    fn nearest_index(&self, x: Vec3) -> Option<usize> {
        let g = x * self.inv_dx;
        // `g ≤ −0.5` rounds below node 0 (and NaN, ±∞ have no node).
        if !g.is_finite() || g.min_element() <= -0.5 {
            return None;
        }
        let r = nearest_node(x, self.inv_dx);
        if r.max_element() > (self.n - 1) as f32 {
            return None;
        }
        Some((r.x as usize * self.n + r.y as usize) * self.n + r.z as usize)
    }

    /// Adds the P2G mass of one stationary particle of mass `mass` at `x`:
    /// `m_i += w_ip · mass` on its 27 nodes. Nodes off the grid are skipped (they are never
    /// simulated); returns the mass that landed on the grid.
    pub fn add(&mut self, x: Vec3, mass: f32) -> f32 {
        if !(x.is_finite() && mass.is_finite()) {
            return 0.0;
        }
        let s = Stencil::new(x, self.inv_dx);
        let n = self.n as i32;
        let mut landed = 0.0;
        for ox in 0..STENCIL {
            let i = s.base[0] + ox as i32;
            for oy in 0..STENCIL {
                let j = s.base[1] + oy as i32;
                for oz in 0..STENCIL {
                    let k = s.base[2] + oz as i32;
                    if (0..n).contains(&i) && (0..n).contains(&j) && (0..n).contains(&k) {
                        let w = s.weight([ox, oy, oz]) * mass;
                        self.mass[((i * n + j) * n + k) as usize] += w;
                        landed += w;
                    }
                }
            }
        }
        self.total += f64::from(landed);
        landed
    }

    /// Replaces the field with `mass` (same layout and length) and its running `total`
    /// (a checkpoint's, [`crate::sim::snapshot`]).
    pub(super) fn replace(&mut self, mass: Vec<f32>, total: f64) {
        debug_assert_eq!(mass.len(), self.mass.len());
        self.mass = mass;
        self.total = total;
    }

    /// Mass per node, same layout as [`Grid::nodes`].
    pub fn mass(&self) -> &[f32] {
        &self.mass
    }

    /// Stationary mass at the grid node nearest to `x` (0 outside the grid), kg.
    #[inline]
    pub fn mass_near(&self, x: Vec3) -> f32 {
        self.nearest_index(x).map_or(0.0, |i| self.mass[i])
    }

    /// Total stationary mass on the grid, kg.
    pub fn total(&self) -> f64 {
        self.total
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// `mass_near` is the field at the nearest node (`f32::round` of `x/dx`, which it computes
    /// another way): after
    /// scattered additions, at random points in and out of the grid, and after `replace`.
    #[test]
    fn mass_near_is_the_nearest_nodes_mass() {
        let n = 30; // not a multiple of the block edge: partial regions at the far faces
        let mut rng = SplitMix64::new(5);
        let mut field = StaticMass::new(n);
        for k in 0..40 {
            let x = Vec3::new(rng.range_f32(0.0, 1.0), rng.range_f32(0.0, 0.3), rng.range_f32(0.6, 1.0));
            field.add(x, 2.0);
            if k % 10 == 0 {
                field.add(x, -2.0); // back to zero (or to rounding dust) on these nodes
            }
        }
        let nearest = |f: &StaticMass, x: Vec3| {
            let r = (x * n as f32).to_array().map(f32::round);
            if r.iter().any(|&c| c < 0.0 || c > (n - 1) as f32) {
                0.0
            } else {
                f.mass()[((r[0] as usize) * n + r[1] as usize) * n + r[2] as usize]
            }
        };
        let check = |f: &StaticMass| {
            let mut rng = SplitMix64::new(6);
            let mut nonzero = 0;
            for _ in 0..20_000 {
                let x = Vec3::new(rng.range_f32(-0.1, 1.1), rng.range_f32(-0.1, 1.1), rng.range_f32(-0.1, 1.1));
                let m = f.mass_near(x);
                assert_eq!(m.to_bits(), nearest(f, x).to_bits(), "at {x}");
                nonzero += usize::from(m != 0.0);
            }
            assert!(nonzero > 100, "{nonzero} points near mass");
        };
        check(&field);
        let mut restored = StaticMass::new(n);
        restored.replace(field.mass().to_vec(), field.total());
        check(&restored);
    }
}
