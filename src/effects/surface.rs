//! Surface grids: weather that lands changes the scene where it lands — rain wets it (the
//! wetness grid, supplement §8.2, "Rainfall Collision Handling"), snow covers it (the snow
//! cover, the paper's "snow cover of the background over time"). One mechanism serves both.
//!
//! A coarse `res³` grid of values spans a box around the collision mesh (scene space). A
//! collided particle deposits `deposit` into the cells around its surface point with a
//! normalised Gaussian kernel
//!
//! ```text
//! K(d) = exp(−|d|² / (2σ²)) / Σ K,   d ∈ {−r..r}³ (cells),   σ = r / 2
//! ```
//!
//! (the reference's `WetnessGrid.add_wetness`). The grid decays by `decay_rate` every
//! `decay_interval_frames` frames — always (rain dries), or only once nothing has landed for
//! that long ([`Decay::WhenIdle`]: snow melts when the snowfall stops); a cell that decays
//! below [`TRACE`] is set to zero, so a dried or melted surface returns to exactly its
//! original colours in finite time instead of approaching them forever. Lookups interpolate
//! the grid trilinearly and clamp to [0, 1]; how a value changes the scene's colours is the
//! composer's ([`super::compose`]: rain darkens, snow whitens up-facing surfaces).
//!
//! Two deliberate departures from the reference code, which has this class only in
//! commented-out legacy code: (1) near the grid border the kernel is clipped to the cells
//! inside and renormalised, so every drop deposits exactly `deposit` (the reference skips
//! the whole block when any cell is outside, so drops near the border are lost); (2) the
//! lookup is trilinear as its docstring promises (the code does a nearest-cell lookup).

use super::preset::{CoverSettings, WetnessSettings};
use crate::splat::Aabb;
use glam::{UVec3, Vec3};

/// Cell value below which a decaying cell is cleared to zero. A value v changes a colour by
/// at most v·strength ≤ 1e-4, under a fortieth of one 8-bit level (1/255 ≈ 3.9e-3), so the
/// cut is invisible; without it geometric decay never reaches zero.
pub const TRACE: f32 = 1e-4;

/// When a surface grid decays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decay {
    /// Every `interval` frames (frame > 0): rain dries while it rains.
    Always,
    /// Every `interval` frames counted from the last frame anything landed: snow melts once
    /// the snowfall has stopped.
    WhenIdle,
}

/// The numbers of one surface grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridParams {
    /// Cells per side.
    pub resolution: u32,
    /// Amount one landed particle adds, spread by the kernel.
    pub deposit: f32,
    /// Kernel radius r, cells.
    pub kernel_radius: u32,
    /// Factor on every cell per decay, in (0, 1].
    pub decay_rate: f32,
    /// Frames per decay.
    pub decay_interval_frames: u32,
    /// When it decays.
    pub decay: Decay,
}

impl From<&WetnessSettings> for GridParams {
    fn from(w: &WetnessSettings) -> Self {
        Self {
            resolution: w.resolution,
            deposit: w.deposit,
            kernel_radius: w.kernel_radius,
            decay_rate: w.decay_rate,
            decay_interval_frames: w.decay_interval_frames,
            decay: Decay::Always,
        }
    }
}

impl GridParams {
    /// The snow cover's grid over `bounds` (the unpadded mesh bounds, as for
    /// [`SurfaceGrid::new`]) for particles landing at `flux` per second per scene unit² of
    /// horizontal surface: the deposit is set so that a horizontal surface reaches 1 after
    /// `full_seconds` of it (see [`SurfaceGrid::plane_response`]).
    pub fn cover(c: &CoverSettings, bounds: Aabb, flux: f64) -> Self {
        let mut params = Self {
            resolution: c.resolution,
            deposit: 1.0,
            kernel_radius: c.kernel_radius,
            decay_rate: c.melt_rate,
            decay_interval_frames: c.melt_interval_frames,
            decay: Decay::WhenIdle,
        };
        let grid = SurfaceGrid::new(bounds, &params);
        let cell = grid.cell_size();
        let landings = flux * f64::from(cell.x * cell.z) * f64::from(c.full_seconds);
        let per_landing = grid.plane_response() as f64 * landings;
        params.deposit = if per_landing > 0.0 && per_landing.is_finite() { (1.0 / per_landing) as f32 } else { 0.0 };
        params
    }
}

/// Relative padding of the grid box around the mesh bounds, so drops on the outermost
/// surfaces still deposit a full kernel (one cell at 64³ is 1.6 % of the box).
pub const BOX_PADDING: f32 = 0.05;

/// Values on a regular grid over a box in scene space (see the module notes).
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceGrid {
    /// Grid box (scene space).
    pub bounds: Aabb,
    /// Cells per axis.
    pub resolution: u32,
    /// `resolution³` values, x fastest, then y, then z. Unbounded above (a heavily wetted
    /// cell can exceed 1); lookups clamp to [0, 1].
    pub values: Vec<f32>,
    params: GridParams,
    kernel: Vec<(i32, i32, i32, f32)>,
    /// Frames since something last landed (for [`Decay::WhenIdle`]).
    idle_frames: u32,
    /// Whether something landed in the current frame.
    landed: bool,
}

impl SurfaceGrid {
    /// The grid's changing state, for checkpoints: (values, idle frames, whether something
    /// landed this frame).
    pub fn state(&self) -> (&[f32], u32, bool) {
        (&self.values, self.idle_frames, self.landed)
    }

    /// Continues from a [`state`](Self::state); `values` must have `resolution³` entries, each
    /// finite and not negative.
    pub fn restore_state(&mut self, values: Vec<f32>, idle_frames: u32, landed: bool) -> Result<(), String> {
        if values.len() != self.values.len() {
            return Err(format!(
                "{} surface-grid values, the {}³ grid has {}",
                values.len(),
                self.resolution,
                self.values.len()
            ));
        }
        if let Some(v) = values.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
            return Err(format!("surface-grid value {v} is not a finite amount ≥ 0"));
        }
        self.values = values;
        self.idle_frames = idle_frames;
        self.landed = landed;
        Ok(())
    }

    /// An empty grid over `mesh_bounds` (padded by [`BOX_PADDING`]).
    pub fn new(mesh_bounds: Aabb, params: &GridParams) -> Self {
        let pad = mesh_bounds.size().max_element().max(f32::EPSILON) * BOX_PADDING;
        let bounds = Aabb { min: mesh_bounds.min - Vec3::splat(pad), max: mesh_bounds.max + Vec3::splat(pad) };
        let res = params.resolution.max(2);
        let n = (res as usize).pow(3);
        Self {
            bounds,
            resolution: res,
            values: vec![0.0; n],
            params: *params,
            kernel: kernel(params.kernel_radius),
            idle_frames: 0,
            landed: false,
        }
    }

    /// The numbers the grid was built with.
    pub fn params(&self) -> &GridParams {
        &self.params
    }

    /// The deposit kernel: (dx, dy, dz) in cells and its normalised weight K, in the order
    /// [`deposit`](Self::deposit) sums them.
    pub fn kernel(&self) -> &[(i32, i32, i32, f32)] {
        &self.kernel
    }

    /// The value at a grid node on an infinite horizontal plane of nodes that received one
    /// unit of deposit per cell: Σ over the kernel's horizontal slice through its centre,
    /// `Σ_{dx,dz} K(dx, 0, dz)` (≈ 0.40 for r = 2). A plane receiving `n` landings per
    /// cell of `deposit` each reads `n · deposit · plane_response()`.
    pub fn plane_response(&self) -> f32 {
        self.kernel.iter().filter(|k| k.1 == 0).map(|k| k.3).sum()
    }

    /// Edge lengths of one cell, scene units.
    pub fn cell_size(&self) -> Vec3 {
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

    /// Deposits `weight · deposit` around the surface point `p` (scene space); the weight is
    /// the landed particle's side-wall fade (1 away from the walls), so the surfaces thin out
    /// towards the walls as the falling weather does. Points outside the grid box and
    /// weights ≤ 0 deposit nothing; returns the amount actually deposited.
    pub fn deposit(&mut self, p: Vec3, weight: f32) -> f32 {
        if weight.is_nan() || weight <= 0.0 {
            return 0.0;
        }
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
        let amount = self.params.deposit * weight.min(1.0);
        self.landed = true;
        for &(dx, dy, dz, w) in &self.kernel {
            let (x, y, z) = (c.x + dx, c.y + dy, c.z + dz);
            if inside(x, y, z) {
                let i = self.index(UVec3::new(x as u32, y as u32, z as u32));
                self.values[i] += amount * w / total;
            }
        }
        amount
    }

    /// Ends `frame`: with [`Decay::Always`] every `decay_interval_frames` frames (frame > 0),
    /// with [`Decay::WhenIdle`] every `decay_interval_frames` frames without a landing, every
    /// cell is multiplied by `decay_rate`. Returns whether it decayed.
    pub fn end_frame(&mut self, frame: u32) -> bool {
        let every = self.params.decay_interval_frames.max(1);
        self.idle_frames = if std::mem::take(&mut self.landed) { 0 } else { self.idle_frames.saturating_add(1) };
        let due = match self.params.decay {
            Decay::Always => frame > 0 && frame.is_multiple_of(every),
            Decay::WhenIdle => self.idle_frames > 0 && self.idle_frames.is_multiple_of(every),
        };
        if !due {
            return false;
        }
        let rate = self.params.decay_rate;
        self.values.iter_mut().for_each(|v| {
            *v *= rate;
            if *v < TRACE {
                *v = 0.0;
            }
        });
        true
    }

    /// Trilinear value at `p`, clamped to [0, 1]; 0 outside the grid box.
    pub fn value_at(&self, p: Vec3) -> f32 {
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

    /// Sum of all cell values (for conservation checks and summaries).
    pub fn total(&self) -> f64 {
        self.values.iter().map(|&v| f64::from(v)).sum()
    }

    /// Cells whose value is above `threshold`.
    pub fn cells_above(&self, threshold: f32) -> usize {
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

    fn params() -> GridParams {
        GridParams {
            resolution: 16,
            deposit: 0.5,
            kernel_radius: 2,
            decay_rate: 0.9,
            decay_interval_frames: 5,
            decay: Decay::Always,
        }
    }

    fn unit_grid() -> SurfaceGrid {
        SurfaceGrid::new(Aabb { min: Vec3::ZERO, max: Vec3::ONE }, &params())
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
            assert_eq!(g.deposit(p, 1.0), 0.5);
            assert_eq!(g.deposit(p, 0.5), 0.25, "a faded landing deposits its weight");
            assert_eq!(g.deposit(p, 0.0), 0.0);
            assert!((g.total() - before - 0.75).abs() < 1e-5, "at {p}");
        }
        assert_eq!(g.deposit(Vec3::splat(5.0), 1.0), 0.0, "outside the box deposits nothing");
        assert_eq!(g.deposit(Vec3::NAN, 1.0), 0.0);
        assert_eq!(g.deposit(Vec3::splat(0.5), f32::NAN), 0.0);
    }

    #[test]
    fn the_value_peaks_at_the_drop_and_is_clamped() {
        let mut g = unit_grid();
        for _ in 0..100 {
            g.deposit(Vec3::splat(0.5), 1.0);
        }
        let at = g.value_at(Vec3::splat(0.5));
        assert_eq!(at, 1.0, "clamped to 1 under heavy rain");
        assert!(g.value_at(Vec3::new(0.9, 0.5, 0.5)) < 0.2);
        assert_eq!(g.value_at(Vec3::splat(3.0)), 0.0, "outside: dry");
    }

    /// A plane of nodes, one deposit of 1 per cell, reads `plane_response` at its nodes.
    #[test]
    fn plane_response_is_the_value_of_a_uniformly_covered_plane() {
        let mut g =
            SurfaceGrid::new(Aabb { min: Vec3::ZERO, max: Vec3::ONE }, &GridParams { deposit: 1.0, ..params() });
        let cell = g.cell_size();
        let y = g.bounds.min.y + 8.0 * cell.y; // node layer 8
        for z in 0..16 {
            for x in 0..16 {
                g.deposit(g.bounds.min + Vec3::new(x as f32 * cell.x, y - g.bounds.min.y, z as f32 * cell.z), 1.0);
            }
        }
        let centre = Vec3::new(g.bounds.min.x + 8.0 * cell.x, y, g.bounds.min.z + 8.0 * cell.z);
        assert!(
            (g.value_at(centre) - g.plane_response()).abs() < 1e-4,
            "{} vs {}",
            g.value_at(centre),
            g.plane_response()
        );
        // r = 2, σ = 1: the slice holds 1 / Σ_k e^{−k²/2} of the 1-D kernel.
        let one_d: f32 = (-2..=2).map(|k: i32| (-(k * k) as f32 / 2.0).exp()).sum();
        assert!((g.plane_response() - 1.0 / one_d).abs() < 1e-5);
    }

    /// `WhenIdle` decays only after `interval` frames without a landing, then every interval.
    #[test]
    fn an_idle_grid_melts_and_a_fed_one_does_not() {
        let mut g = SurfaceGrid::new(
            Aabb { min: Vec3::ZERO, max: Vec3::ONE },
            &GridParams { decay: Decay::WhenIdle, ..params() },
        );
        let mut decays = Vec::new();
        for f in 0..30 {
            if f < 10 {
                g.deposit(Vec3::splat(0.5), 1.0);
            }
            if g.end_frame(f) {
                decays.push(f);
            }
        }
        // Landings in frames 0–9; idle from frame 10: decays at idle frames 5, 10, 15, 20.
        assert_eq!(decays, [14, 19, 24, 29]);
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
            assert!((g.value_at(p) - want).abs() < 1e-5, "{p}");
        }
    }

    #[test]
    fn surfaces_dry_by_the_decay_rate_every_interval() {
        let mut g = unit_grid();
        g.deposit(Vec3::splat(0.5), 1.0);
        let wet = g.values.clone();
        let decays = (1..=50).filter(|&f| g.end_frame(f)).count();
        assert!(matches!(g.params().decay, Decay::Always));
        assert_eq!(decays, 10);
        // Each decay multiplies by 0.9 and clears what falls below the trace.
        let mut cleared = 0;
        for (&before, &after) in wet.iter().zip(&g.values) {
            let mut want = before;
            for _ in 0..10 {
                want *= 0.9;
                if want < TRACE {
                    want = 0.0;
                }
            }
            cleared += usize::from(before > 0.0 && want == 0.0);
            assert!((after - want).abs() <= 1e-6 * before, "{before} -> {after}, want {want}");
        }
        assert!(cleared > 0 && g.values.iter().any(|&v| v > 0.0), "the kernel's tails go, its middle stays");
        assert!(!g.end_frame(0), "frame 0 never decays");
    }
}
