//! The wetness grid of the rainfall effect: rain that hits the scene wets it, wet surfaces
//! darken, and they dry over time (supplement §8.2, "Rainfall Collision Handling").
//!
//! A coarse `res³` grid of wetness values spans a box around the collision mesh (scene
//! space). A collided raindrop deposits `deposit` into the cells around its surface point
//! with a normalised Gaussian kernel
//!
//! ```text
//! K(d) = exp(−|d|² / (2σ²)) / Σ K,   d ∈ {−r..r}³ (cells),   σ = r / 2
//! ```
//!
//! (the reference's `WetnessGrid.add_wetness`). Every `decay_interval_frames` frames all
//! cells are multiplied by `decay_rate` (drying). A scene Gaussian at `p` is darkened to
//! `colour · (1 − k · w(p))` with `w(p)` the trilinear interpolation of the grid, clamped
//! to [0, 1], and k = `darkening` (0.2: wet surfaces are at most 20 % darker).
//!
//! Two deliberate departures from the reference code, which has this class only in
//! commented-out legacy code: (1) near the grid border the kernel is clipped to the cells
//! inside and renormalised, so every drop deposits exactly `deposit` (the reference skips
//! the whole block when any cell is outside, so drops near the border are lost); (2) the
//! lookup is trilinear as its docstring promises (the code does a nearest-cell lookup).

use super::preset::WetnessSettings;
use crate::splat::Aabb;
use glam::{UVec3, Vec3};

/// Relative padding of the grid box around the mesh bounds, so drops on the outermost
/// surfaces still deposit a full kernel (one cell at 64³ is 1.6 % of the box).
pub const BOX_PADDING: f32 = 0.05;

/// Wetness values on a regular grid over a box in scene space.
#[derive(Debug, Clone, PartialEq)]
pub struct WetnessGrid {
    /// Grid box (scene space).
    pub bounds: Aabb,
    /// Cells per axis.
    pub resolution: u32,
    /// `resolution³` values, x fastest, then y, then z. Unbounded above (a heavily wetted
    /// cell can exceed 1); lookups clamp to [0, 1].
    pub values: Vec<f32>,
    settings: WetnessSettings,
    kernel: Vec<(i32, i32, i32, f32)>,
}

impl WetnessGrid {
    /// A dry grid over `mesh_bounds` (padded by [`BOX_PADDING`]).
    pub fn new(mesh_bounds: Aabb, settings: &WetnessSettings) -> Self {
        let pad = mesh_bounds.size().max_element().max(f32::EPSILON) * BOX_PADDING;
        let bounds = Aabb { min: mesh_bounds.min - Vec3::splat(pad), max: mesh_bounds.max + Vec3::splat(pad) };
        let res = settings.resolution.max(2);
        let n = (res as usize).pow(3);
        Self {
            bounds,
            resolution: res,
            values: vec![0.0; n],
            settings: settings.clone(),
            kernel: kernel(settings.kernel_radius),
        }
    }

    /// The settings the grid was built with.
    pub fn settings(&self) -> &WetnessSettings {
        &self.settings
    }

    fn cell_size(&self) -> Vec3 {
        self.bounds.size() / (self.resolution - 1) as f32
    }

    fn index(&self, c: UVec3) -> usize {
        let r = self.resolution as usize;
        c.x as usize + r * (c.y as usize + r * c.z as usize)
    }

    /// Grid coordinates (in cells, node-centred: node i sits at min + i·cell) of a point.
    fn grid_coords(&self, p: Vec3) -> Vec3 {
        (p - self.bounds.min) / self.cell_size()
    }

    /// Deposits `deposit` wetness around the surface point `p` (scene space). Points outside
    /// the grid box are ignored; returns the amount actually deposited.
    pub fn deposit(&mut self, p: Vec3) -> f32 {
        let g = self.grid_coords(p);
        let r = self.resolution as i32;
        if !g.is_finite() || g.min_element() < -0.5 || g.max_element() > r as f32 - 0.5 {
            return 0.0;
        }
        let c = g.round().as_ivec3();
        let inside = |x: i32, y: i32, z: i32| (0..r).contains(&x) && (0..r).contains(&y) && (0..r).contains(&z);
        let total: f32 =
            self.kernel.iter().filter(|(dx, dy, dz, _)| inside(c.x + dx, c.y + dy, c.z + dz)).map(|k| k.3).sum();
        if total <= 0.0 {
            return 0.0;
        }
        let amount = self.settings.deposit;
        for &(dx, dy, dz, w) in &self.kernel {
            let (x, y, z) = (c.x + dx, c.y + dy, c.z + dz);
            if inside(x, y, z) {
                let i = self.index(UVec3::new(x as u32, y as u32, z as u32));
                self.values[i] += amount * w / total;
            }
        }
        amount
    }

    /// Applies drying for `frame`: every `decay_interval_frames` frames (frame > 0), every
    /// cell is multiplied by `decay_rate`. Returns whether it decayed.
    pub fn end_frame(&mut self, frame: u32) -> bool {
        let every = self.settings.decay_interval_frames.max(1);
        if frame == 0 || !frame.is_multiple_of(every) {
            return false;
        }
        let rate = self.settings.decay_rate;
        self.values.iter_mut().for_each(|v| *v *= rate);
        true
    }

    /// Trilinear wetness at `p`, clamped to [0, 1]; 0 outside the grid box.
    pub fn wetness_at(&self, p: Vec3) -> f32 {
        let g = self.grid_coords(p);
        let last = (self.resolution - 1) as f32;
        if !g.is_finite() || g.min_element() < 0.0 || g.max_element() > last {
            return 0.0;
        }
        let base = g.floor().min(Vec3::splat(last - 1.0)).max(Vec3::ZERO);
        let t = g - base;
        let b = base.as_uvec3();
        let mut w = 0.0;
        for corner in 0..8u32 {
            let o = UVec3::new(corner & 1, (corner >> 1) & 1, (corner >> 2) & 1);
            let f = |axis: usize| if o[axis] == 1 { t[axis] } else { 1.0 - t[axis] };
            w += f(0) * f(1) * f(2) * self.values[self.index(b + o)];
        }
        w.clamp(0.0, 1.0)
    }

    /// Colour multiplier of a scene Gaussian at `p`: `1 − darkening · wetness(p)`.
    pub fn darkening_factor(&self, p: Vec3) -> f32 {
        1.0 - self.settings.darkening * self.wetness_at(p)
    }

    /// Sum of all cell values (for conservation checks and summaries).
    pub fn total(&self) -> f64 {
        self.values.iter().map(|&v| f64::from(v)).sum()
    }

    /// Cells whose wetness is above `threshold`.
    pub fn wet_cells(&self, threshold: f32) -> usize {
        self.values.iter().filter(|&&v| v > threshold).count()
    }
}

/// The normalised (2r+1)³ Gaussian kernel with σ = r/2 (r ≥ 1; r = 0 is a single cell).
fn kernel(radius: u32) -> Vec<(i32, i32, i32, f32)> {
    let r = radius as i32;
    let sigma = (radius as f32 / 2.0).max(0.5);
    let mut k = Vec::with_capacity(((2 * r + 1) as usize).pow(3));
    for z in -r..=r {
        for y in -r..=r {
            for x in -r..=r {
                let d2 = (x * x + y * y + z * z) as f32;
                k.push((x, y, z, (-d2 / (2.0 * sigma * sigma)).exp()));
            }
        }
    }
    let sum: f32 = k.iter().map(|e| e.3).sum();
    k.iter_mut().for_each(|e| e.3 /= sum);
    k
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> WetnessSettings {
        WetnessSettings {
            resolution: 16,
            deposit: 0.5,
            kernel_radius: 2,
            decay_rate: 0.9,
            decay_interval_frames: 5,
            darkening: 0.2,
        }
    }

    fn unit_grid() -> WetnessGrid {
        WetnessGrid::new(Aabb { min: Vec3::ZERO, max: Vec3::ONE }, &settings())
    }

    #[test]
    fn kernel_is_normalised_gaussian_with_sigma_half_radius() {
        let k = kernel(2);
        assert_eq!(k.len(), 125);
        assert!((k.iter().map(|e| e.3).sum::<f32>() - 1.0).abs() < 1e-6);
        let centre = k.iter().find(|e| (e.0, e.1, e.2) == (0, 0, 0)).map(|e| e.3).unwrap_or(0.0);
        let face = k.iter().find(|e| (e.0, e.1, e.2) == (1, 0, 0)).map(|e| e.3).unwrap_or(0.0);
        // σ = 1: K(1)/K(0) = e^{-1/2}.
        assert!((face / centre - (-0.5f32).exp()).abs() < 1e-6);
    }

    #[test]
    fn every_drop_deposits_exactly_its_amount_even_at_the_border() {
        let mut g = unit_grid();
        for p in [Vec3::splat(0.5), Vec3::new(-0.04, 0.0, 1.04), Vec3::new(0.01, 0.99, 0.5)] {
            let before = g.total();
            assert_eq!(g.deposit(p), 0.5);
            assert!((g.total() - before - 0.5).abs() < 1e-5, "at {p}");
        }
        assert_eq!(g.deposit(Vec3::splat(5.0)), 0.0, "outside the box deposits nothing");
        assert_eq!(g.deposit(Vec3::NAN), 0.0);
    }

    #[test]
    fn wetness_peaks_at_the_drop_and_darkening_is_bounded() {
        let mut g = unit_grid();
        for _ in 0..100 {
            g.deposit(Vec3::splat(0.5));
        }
        let at = g.wetness_at(Vec3::splat(0.5));
        assert_eq!(at, 1.0, "clamped to 1 under heavy rain");
        assert!(g.wetness_at(Vec3::new(0.9, 0.5, 0.5)) < 0.2);
        assert!((g.darkening_factor(Vec3::splat(0.5)) - 0.8).abs() < 1e-6);
        assert_eq!(g.darkening_factor(Vec3::splat(3.0)), 1.0, "outside: dry");
    }

    #[test]
    fn lookup_is_trilinear_exact_for_a_linear_field() {
        let mut g = unit_grid();
        let r = g.resolution as usize;
        for z in 0..r {
            for y in 0..r {
                for x in 0..r {
                    g.values[x + r * (y + r * z)] = 0.01 * x as f32 + 0.02 * y as f32 + 0.015 * z as f32;
                }
            }
        }
        let mut rng = crate::rng::SplitMix64::new(9);
        for _ in 0..200 {
            let p = g.bounds.min + g.bounds.size() * Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 0.999;
            let c = g.grid_coords(p);
            let want = (0.01 * c.x + 0.02 * c.y + 0.015 * c.z).clamp(0.0, 1.0);
            assert!((g.wetness_at(p) - want).abs() < 1e-5, "{p}");
        }
    }

    #[test]
    fn surfaces_dry_by_the_decay_rate_every_interval() {
        let mut g = unit_grid();
        g.deposit(Vec3::splat(0.5));
        let wet = g.total();
        let decays = (1..=50).filter(|&f| g.end_frame(f)).count();
        assert_eq!(decays, 10);
        assert!((g.total() - wet * 0.9f64.powi(10)).abs() < 1e-6);
        assert!(!g.end_frame(0), "frame 0 never decays");
    }
}
