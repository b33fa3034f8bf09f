//! Tile binning and front-to-back alpha compositing (Kerbl et al. 2023 §6, INRIA
//! `forward.cu::renderCUDA`; gsplat `RasterizeToPixels3DGSFwd.cu`), on the CPU.
//!
//! **Binning.** The image is cut into [`TILE_SIZE`]² tiles. A projected Gaussian goes to every
//! tile whose image rectangle [16·tx, 16·tx + 16) × [16·ty, 16·ty + 16) its square
//! [u ± r] × [v ± r] touches: tiles ⌊(u − r)/16⌋ ..= ⌊(u + r)/16⌋ (clamped to the grid), and
//! likewise in y. Within a tile only the pixels of the splat's *footprint* are visited: the
//! bounding box of the ellipse where opacity·e^power ≥ [`ALPHA_THRESHOLD`], i.e. Mahalanobis²
//! ≤ 2 ln(opacity / ALPHA_THRESHOLD) (gsplat uses the same bound to shrink faint splats' radii).
//! Every pixel outside it fails the alpha test anyway, so skipping it — and skipping tiles the
//! footprint misses — changes no output value; it is only faster.
//! The Gaussians are first sorted by (camera depth, cloud index) — a total order,
//! so the output is deterministic — and then scattered into one flat index array with a
//! count / exclusive-prefix-sum / fill pass, so each tile's list is already front to back.
//!
//! **Compositing** (per pixel, sample point p = (i + ½, j + ½), Gaussians front to back):
//!
//! ```text
//! d = μ₂ − p,  power = −½(A dx² + C dy²) − B dx dy        (conic [[A, B], [B, C]])
//! skip if power > 0                                       (numerical guard, INRIA)
//! α = min(MAX_ALPHA, opacity · exp(power));  skip if α < ALPHA_THRESHOLD
//! if T·(1 − α) < TRANSMITTANCE_THRESHOLD: stop            (INRIA breaks *before* blending)
//! C += α T c;  T ← T (1 − α)
//! ```
//!
//! and the pixel's colour is C + T·background. Alongside, with weights w = α T: alpha = 1 − T,
//! expected depth Σ w z / Σ w (0 when Σ w = 0), and median depth = z of the Gaussian that takes T
//! to ≤ ½ (0 if none does). Tiles are independent and run in parallel (rayon).

use glam::Vec3;
use rayon::prelude::*;

use super::project::{ALPHA_THRESHOLD, ProjectedGaussian};

/// Tile edge in pixels (INRIA `BLOCK_X = BLOCK_Y = 16`).
pub const TILE_SIZE: u32 = 16;
/// Pixels per tile.
const TILE_PIXELS: usize = (TILE_SIZE * TILE_SIZE) as usize;
/// Largest per-splat alpha (INRIA `min(0.99f, ...)`, gsplat `MAX_ALPHA`): a single splat never
/// makes a pixel fully opaque, which keeps the backward pass's division by 1 − α finite.
pub const MAX_ALPHA: f32 = 0.99;
/// A pixel stops compositing before the splat that would take its transmittance below this
/// (INRIA `test_T < 0.0001f`; gsplat: "= (1 − MAX_ALPHA)²", i.e. two maximal splats).
pub const TRANSMITTANCE_THRESHOLD: f32 = 1e-4;
/// The median depth is the depth at which the transmittance first reaches this value.
pub const MEDIAN_TRANSMITTANCE: f32 = 0.5;

/// The tile grid over a `width × height` image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TileGrid {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Tiles across: ⌈width / 16⌉.
    pub tiles_x: u32,
    /// Tiles down: ⌈height / 16⌉.
    pub tiles_y: u32,
}

impl TileGrid {
    /// The grid of an image.
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height, tiles_x: width.div_ceil(TILE_SIZE), tiles_y: height.div_ceil(TILE_SIZE) }
    }

    /// Number of tiles.
    pub fn tile_count(&self) -> usize {
        self.tiles_x as usize * self.tiles_y as usize
    }

    /// The inclusive tile ranges `(x_min, x_max, y_min, y_max)` that a projected Gaussian's
    /// square touches, or `None` when it misses the grid.
    pub fn tile_rect(&self, g: &ProjectedGaussian) -> Option<[u32; 4]> {
        if self.tiles_x == 0 || self.tiles_y == 0 {
            return None;
        }
        let r = g.radius as f32;
        let t = TILE_SIZE as f32;
        let span = |lo: f32, hi: f32, n: u32| -> Option<(u32, u32)> {
            let (a, b) = ((lo / t).floor(), (hi / t).floor());
            if b < 0.0 || a >= n as f32 {
                return None;
            }
            // Float → int casts saturate; both ends are then inside [0, n − 1].
            Some(((a.max(0.0) as u32).min(n - 1), (b as u32).min(n - 1)))
        };
        let (x0, x1) = span(g.mean.x - r, g.mean.x + r, self.tiles_x)?;
        let (y0, y1) = span(g.mean.y - r, g.mean.y + r, self.tiles_y)?;
        Some([x0, x1, y0, y1])
    }
}

/// Relative (and absolute, pixels) slack added to a footprint's half-widths, so that rounding in
/// the per-pixel `power` can never make a pixel outside the footprint pass the alpha test.
const FOOTPRINT_SLACK: f32 = 1e-3;

/// Margin (in units of `power`, i.e. a factor e^−0.001 on alpha) by which the cheap pre-test
/// `power < ln(1/(255·opacity))` is made conservative; float rounding of exp is ~10⁻⁷.
pub(crate) const POWER_SKIP_MARGIN: f32 = 1e-3;

/// Inclusive pixel ranges `x0..=x1`, `y0..=y1` (inside the image) outside which a splat's alpha
/// is below [`ALPHA_THRESHOLD`] everywhere.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Footprint {
    /// First column.
    pub x0: u32,
    /// Last column.
    pub x1: u32,
    /// First row.
    pub y0: u32,
    /// Last row.
    pub y1: u32,
}

impl TileGrid {
    /// The pixels where `g` can pass the alpha test, or `None` when there are none in the image.
    ///
    /// α ≥ 1/255 needs power ≥ −q/2 with q = 2 ln(opacity·255), i.e. dᵀΣ⁻¹d ≤ q, whose bounding
    /// box has half-widths √(q Σxx), √(q Σyy); pixel i is sampled at i + ½.
    pub fn footprint(&self, g: &ProjectedGaussian) -> Option<Footprint> {
        self.footprint_at(g, ALPHA_THRESHOLD)
    }

    /// The pixels where `opacity · e^power ≥ threshold` can hold (the footprint of
    /// [`TileGrid::footprint`] for another alpha threshold), or `None` when there are none.
    pub fn footprint_at(&self, g: &ProjectedGaussian, threshold: f32) -> Option<Footprint> {
        if self.width == 0 || self.height == 0 {
            return None;
        }
        let q = 2.0 * (g.opacity / threshold).ln().max(0.0);
        let Vec3 { x: a, y: b, z: c } = g.conic;
        let det = a * c - b * b;
        let half = |var: f32| (q * var).sqrt() * (1.0 + FOOTPRINT_SLACK) + FOOTPRINT_SLACK;
        let range = |centre: f32, half: f32, n: u32| -> Option<(u32, u32)> {
            let lo = (centre - half - 0.5).ceil();
            let hi = (centre + half - 0.5).floor();
            // Empty, NaN, or outside [0, n − 1].
            if lo.is_nan() || hi.is_nan() || lo > hi || hi < 0.0 || lo > (n - 1) as f32 {
                return None;
            }
            // Saturating casts of values already clamped into [0, n − 1].
            Some((lo.max(0.0) as u32, (hi.min((n - 1) as f32)) as u32))
        };
        let (x0, x1) = range(g.mean.x, half(c / det), self.width)?;
        let (y0, y1) = range(g.mean.y, half(a / det), self.height)?;
        Some(Footprint { x0, x1, y0, y1 })
    }
}

/// Per-tile lists of splat indices: tile `t`'s splats are `entries[offsets[t]..offsets[t + 1]]`,
/// in the order of the splat slice they were binned from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TileBins {
    /// Exclusive prefix sum of the per-tile counts; `tile_count() + 1` entries.
    pub offsets: Vec<usize>,
    /// Indices into the binned splat slice.
    pub entries: Vec<u32>,
    /// Each splat's [`Footprint`] (`None`: binned nowhere).
    pub footprints: Vec<Option<Footprint>>,
}

impl TileBins {
    /// Bins `splats` (already in front-to-back order) into `grid`'s tiles: those the square
    /// touches ([`TileGrid::tile_rect`]) that also meet the footprint.
    pub fn new(splats: &[ProjectedGaussian], grid: &TileGrid) -> Self {
        Self::build(splats, grid, |g| grid.footprint(g), |g| grid.tile_rect(g))
    }

    /// Bins `splats` into the tiles that their footprint at `threshold` touches, with no
    /// 3σ-square restriction: the binning of the differentiable renderer's smooth-cutoff mode,
    /// whose alpha falls to zero continuously at `threshold` ([`crate::render::diff`]).
    pub fn by_footprint(splats: &[ProjectedGaussian], grid: &TileGrid, threshold: f32) -> Self {
        let whole = [0, grid.tiles_x.saturating_sub(1), 0, grid.tiles_y.saturating_sub(1)];
        let any = grid.tile_count() > 0;
        Self::build(splats, grid, |g| grid.footprint_at(g, threshold), |_| any.then_some(whole))
    }

    /// Bins each splat into the tiles of `rect` (inclusive tile ranges) that its `footprint` meets.
    fn build(
        splats: &[ProjectedGaussian],
        grid: &TileGrid,
        footprint: impl Fn(&ProjectedGaussian) -> Option<Footprint> + Sync,
        rect: impl Fn(&ProjectedGaussian) -> Option<[u32; 4]> + Sync,
    ) -> Self {
        let footprints: Vec<Option<Footprint>> = splats.par_iter().map(&footprint).collect();
        let rects: Vec<Option<[u32; 4]>> = splats
            .par_iter()
            .zip(&footprints)
            .map(|(g, f)| {
                let [x0, x1, y0, y1] = rect(g)?;
                let f = (*f)?;
                let r = [
                    x0.max(f.x0 / TILE_SIZE),
                    x1.min(f.x1 / TILE_SIZE),
                    y0.max(f.y0 / TILE_SIZE),
                    y1.min(f.y1 / TILE_SIZE),
                ];
                (r[0] <= r[1] && r[2] <= r[3]).then_some(r)
            })
            .collect();
        let tiles_x = grid.tiles_x as usize;
        let mut offsets = vec![0usize; grid.tile_count() + 1];
        // Count: offsets[t + 1] = number of splats in tile t.
        for [x0, x1, y0, y1] in rects.iter().flatten() {
            for ty in *y0 as usize..=*y1 as usize {
                for count in &mut offsets[ty * tiles_x + *x0 as usize + 1..=ty * tiles_x + *x1 as usize + 1] {
                    *count += 1;
                }
            }
        }
        // Exclusive prefix sum.
        for t in 1..offsets.len() {
            offsets[t] += offsets[t - 1];
        }
        // Fill, in splat order, so each tile's list keeps the front-to-back order.
        let mut cursor = offsets.clone();
        let mut entries = vec![0u32; offsets[offsets.len() - 1]];
        for (k, rect) in rects.iter().enumerate() {
            let Some([x0, x1, y0, y1]) = *rect else { continue };
            for ty in y0 as usize..=y1 as usize {
                for tile in ty * tiles_x + x0 as usize..=ty * tiles_x + x1 as usize {
                    entries[cursor[tile]] = k as u32;
                    cursor[tile] += 1;
                }
            }
        }
        Self { offsets, entries, footprints }
    }

    /// The splats of tile `t`.
    pub fn tile(&self, t: usize) -> &[u32] {
        &self.entries[self.offsets[t]..self.offsets[t + 1]]
    }
}

/// The composited pixels of one tile, row-major within the tile (`w × h` of them used).
pub(crate) struct TilePixels {
    pub color: [Vec3; TILE_PIXELS],
    pub alpha: [f32; TILE_PIXELS],
    pub expected_depth: [f32; TILE_PIXELS],
    pub median_depth: [f32; TILE_PIXELS],
}

/// Composites tile `(tx, ty)` of `grid` from its front-to-back `list` of `splats`.
pub(crate) fn composite_tile(
    grid: &TileGrid,
    tx: u32,
    ty: u32,
    bins: &TileBins,
    splats: &[ProjectedGaussian],
    background: Vec3,
) -> TilePixels {
    let list = bins.tile((ty * grid.tiles_x + tx) as usize);
    let (x0, y0) = (tx * TILE_SIZE, ty * TILE_SIZE);
    let w = TILE_SIZE.min(grid.width - x0) as usize;
    let h = TILE_SIZE.min(grid.height - y0) as usize;
    let n = w * h;

    let mut px = [0.0f32; TILE_PIXELS];
    let mut py = [0.0f32; TILE_PIXELS];
    for k in 0..n {
        px[k] = (x0 as usize + k % w) as f32 + 0.5;
        py[k] = (y0 as usize + k / w) as f32 + 0.5;
    }
    let mut transmittance = [1.0f32; TILE_PIXELS];
    let mut color = [Vec3::ZERO; TILE_PIXELS];
    let mut weight_sum = [0.0f32; TILE_PIXELS];
    let mut depth_sum = [0.0f32; TILE_PIXELS];
    let mut median_depth = [0.0f32; TILE_PIXELS];
    let mut done = [false; TILE_PIXELS];
    let mut remaining = n;

    for &s in list {
        let g = &splats[s as usize];
        // Binned splats have a footprint, and it meets this tile.
        let Some(f) = bins.footprints[s as usize] else { continue };
        let Vec3 { x: ca, y: cb, z: cc } = g.conic;
        // α < 1/255 ⇔ power < ln(1 / (255·opacity)); below this bound (widened by a margin far
        // beyond rounding) the exp and the alpha test can be skipped without changing anything.
        let skip_below = (ALPHA_THRESHOLD / g.opacity).ln() - POWER_SKIP_MARGIN;
        let (fx0, fx1) = (f.x0.max(x0) - x0, f.x1.min(x0 + w as u32 - 1) - x0);
        let (fy0, fy1) = (f.y0.max(y0) - y0, f.y1.min(y0 + h as u32 - 1) - y0);
        for row in fy0 as usize..=fy1 as usize {
            for k in row * w + fx0 as usize..=row * w + fx1 as usize {
                if done[k] {
                    continue;
                }
                let dx = g.mean.x - px[k];
                let dy = g.mean.y - py[k];
                let power = -0.5 * (ca * dx * dx + cc * dy * dy) - cb * dx * dy;
                if power > 0.0 || power < skip_below {
                    continue;
                }
                let alpha = (g.opacity * power.exp()).min(MAX_ALPHA);
                if alpha < ALPHA_THRESHOLD {
                    continue;
                }
                let t = transmittance[k];
                let test_t = t * (1.0 - alpha);
                if test_t < TRANSMITTANCE_THRESHOLD {
                    done[k] = true;
                    remaining -= 1;
                    continue;
                }
                let weight = alpha * t;
                color[k] += weight * g.color;
                weight_sum[k] += weight;
                depth_sum[k] += weight * g.depth;
                if t > MEDIAN_TRANSMITTANCE && test_t <= MEDIAN_TRANSMITTANCE {
                    median_depth[k] = g.depth;
                }
                transmittance[k] = test_t;
            }
        }
        if remaining == 0 {
            break;
        }
    }

    let mut out = TilePixels {
        color: [Vec3::ZERO; TILE_PIXELS],
        alpha: [0.0; TILE_PIXELS],
        expected_depth: [0.0; TILE_PIXELS],
        median_depth,
    };
    for k in 0..n {
        out.color[k] = color[k] + transmittance[k] * background;
        out.alpha[k] = 1.0 - transmittance[k];
        out.expected_depth[k] = if weight_sum[k] > 0.0 { depth_sum[k] / weight_sum[k] } else { 0.0 };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::project::{ProjectionView, project_gaussian};
    use crate::render::{RenderOptions, render};
    use crate::rng::SplitMix64;
    use crate::scene::Camera;
    use crate::splat::GaussianCloud;
    use glam::{Affine3A, Quat};

    /// The slow, obvious twin of the tiled renderer: every pixel walks every splat in
    /// (depth, index) order, taking a splat when the pixel's tile rectangle meets the splat's
    /// square. No binning, no prefix sums, no per-tile state.
    fn brute_force(cloud: &GaussianCloud, camera: &Camera, bg: Vec3) -> Vec<(Vec3, f32, f32, f32)> {
        let view = ProjectionView::new(camera, 3);
        let mut splats: Vec<_> = (0..cloud.len()).filter_map(|i| project_gaussian(cloud, i, &view)).collect();
        splats.sort_by(|a, b| a.depth.partial_cmp(&b.depth).expect("finite").then(a.index.cmp(&b.index)));
        let t = TILE_SIZE as f32;
        let mut out = Vec::new();
        for y in 0..camera.height {
            for x in 0..camera.width {
                let (tx, ty) = ((x / TILE_SIZE) as f32, (y / TILE_SIZE) as f32);
                let (mut c, mut tr, mut ws, mut wz, mut median) = (Vec3::ZERO, 1.0f32, 0.0f32, 0.0f32, 0.0f32);
                for g in &splats {
                    let r = g.radius as f32;
                    let meets = g.mean.x - r < t * (tx + 1.0)
                        && g.mean.x + r >= t * tx
                        && g.mean.y - r < t * (ty + 1.0)
                        && g.mean.y + r >= t * ty;
                    if !meets {
                        continue;
                    }
                    let (dx, dy) = (g.mean.x - (x as f32 + 0.5), g.mean.y - (y as f32 + 0.5));
                    let power = -0.5 * (g.conic.x * dx * dx + g.conic.z * dy * dy) - g.conic.y * dx * dy;
                    if power > 0.0 {
                        continue;
                    }
                    let alpha = (g.opacity * power.exp()).min(MAX_ALPHA);
                    if alpha < ALPHA_THRESHOLD {
                        continue;
                    }
                    let next = tr * (1.0 - alpha);
                    if next < TRANSMITTANCE_THRESHOLD {
                        break;
                    }
                    c += alpha * tr * g.color;
                    ws += alpha * tr;
                    wz += alpha * tr * g.depth;
                    if tr > 0.5 && next <= 0.5 {
                        median = g.depth;
                    }
                    tr = next;
                }
                out.push((c + tr * bg, 1.0 - tr, if ws > 0.0 { wz / ws } else { 0.0 }, median));
            }
        }
        out
    }

    #[test]
    fn tiled_renderer_matches_the_per_pixel_twin() {
        let mut rng = SplitMix64::new(5);
        let mut cloud = GaussianCloud::with_degree(1);
        for _ in 0..400 {
            let p = Vec3::new(rng.range_f32(-1.5, 1.5), rng.range_f32(-1.2, 1.2), rng.range_f32(1.0, 4.0));
            let q = Quat::from_xyzw(rng.normal_f32(), rng.normal_f32(), rng.normal_f32(), rng.normal_f32());
            let s = Vec3::new(rng.range_f32(-4.5, -1.5), rng.range_f32(-4.5, -1.5), rng.range_f32(-4.5, -1.5));
            let rest = [Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32()) * 0.2; 3];
            let dc = Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32());
            cloud.push(p, s, q, rng.normal_f32() * 2.0, dc, &rest);
        }
        // Two Gaussians at the same depth: the tie is broken by index in both.
        cloud.push(Vec3::new(0.1, 0.0, 2.0), Vec3::splat(-2.0), Quat::IDENTITY, 1.0, Vec3::ONE, &[Vec3::ZERO; 3]);
        cloud.push(Vec3::new(0.1, 0.0, 2.0), Vec3::splat(-2.0), Quat::IDENTITY, 1.0, -Vec3::ONE, &[Vec3::ZERO; 3]);
        // An image whose sides are not multiples of the tile size.
        let camera = Camera::new(83, 57, 40.0, 42.0, Affine3A::IDENTITY);
        let bg = Vec3::new(0.1, 0.2, 0.3);
        let fast = render(&cloud, &camera, &RenderOptions { background: bg, ..Default::default() });
        let slow = brute_force(&cloud, &camera, bg);
        let mut lit = 0;
        for (k, (c, a, ed, md)) in slow.iter().enumerate() {
            lit += usize::from(*a > 0.1);
            assert!((fast.color[k] - *c).abs().max_element() < 1e-5, "pixel {k}: {} vs {c}", fast.color[k]);
            assert!((fast.alpha[k] - a).abs() < 1e-6);
            assert!((fast.expected_depth[k] - ed).abs() < 1e-5);
            assert_eq!(fast.median_depth[k], *md);
        }
        assert!(lit > slow.len() / 4, "the scene covers the image ({lit} pixels)");
    }

    #[test]
    fn tile_rect_covers_the_square_and_clamps_to_the_grid() {
        let grid = TileGrid::new(40, 20); // 3 × 2 tiles
        let g = |x: f32, y: f32, r: u32| ProjectedGaussian {
            index: 0,
            mean: glam::Vec2::new(x, y),
            depth: 1.0,
            conic: Vec3::new(1.0, 0.0, 1.0),
            color: Vec3::ONE,
            opacity: 1.0,
            radius: r,
        };
        assert_eq!(grid.tile_rect(&g(20.0, 10.0, 2)), Some([1, 1, 0, 0]));
        assert_eq!(grid.tile_rect(&g(16.0, 16.0, 1)), Some([0, 1, 0, 1]));
        assert_eq!(grid.tile_rect(&g(-5.0, 10.0, 100)), Some([0, 2, 0, 1]));
        assert_eq!(grid.tile_rect(&g(-5.0, 10.0, 4)), None);
        assert_eq!(grid.tile_rect(&g(53.0, 10.0, 4)), None);
        let bins = TileBins::new(&[g(20.0, 10.0, 2), g(16.0, 16.0, 1), g(70.0, 10.0, 1)], &grid);
        assert_eq!(bins.offsets, vec![0, 1, 3, 3, 4, 5, 5]);
        assert_eq!(bins.entries, vec![1, 0, 1, 1, 1]);
    }
}
