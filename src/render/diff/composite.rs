//! Front-to-back compositing of the cached scene and the weather, forward and backward.
//!
//! **Scene cache.** Per camera, every pixel's scene contributions are found once: the scene
//! splats that pass the alpha test there, in order, with their alpha, until the scene alone
//! would stop the pixel (T·(1 − α) < [`TRANSMITTANCE_THRESHOLD`]); that splat is kept as the
//! pixel's *terminator*. With weather in front the transmittance only gets smaller, so the
//! merged pixel stops at the terminator at the latest: the cache is exact, and each frame
//! pays one multiply-add per cached scene contribution instead of an exp.
//!
//! **Merge.** Per pixel, the cached scene entries and the tile's weather splats are walked
//! together by depth, ties to the scene (its indices come first in the reference's composed
//! cloud), which is the reference's (depth, index) order.
//!
//! **Backward** (d = μ − p, a = o·e^power, g = ∂L/∂C of the pixel). With
//! C_out = Σ_j α_j T_j c_j + T_N·bg and S_i = C_out − Σ_{j≤i} α_j T_j c_j (what lies
//! behind splat i, background included):
//!
//! ```text
//! ∂C/∂c_i = α_i T_i                     ∂C/∂α_i = T_i c_i − S_i / (1 − α_i)
//! ∂α/∂o = (∂α/∂a)·e^power               ∂α/∂power = (∂α/∂a)·a
//! ∂power/∂A = −½dx²   ∂power/∂B = −dx·dy   ∂power/∂C = −½dy²
//! ∂power/∂μx = −(A dx + B dy)           ∂power/∂μy = −(C dy + B dx)
//! ```
//!
//! The backward walks the pixel **front to back again** with the forward's arithmetic, so
//! every T_i and partial sum is bit-identical to the forward's and S_i comes from the stored
//! C_out. This is the same exact gradient as gsplat's back-to-front replay from the final
//! transmittance (which recovers T_i = T_{i+1}/(1 − α_i) by division); walking forward needs
//! no division and stops at the same splat.
//!
//! **Determinism.** Tiles run in parallel; each writes its splats' gradients into its own
//! slots of one buffer aligned with the weather's tile bins, and the slots are summed per
//! splat in tile order afterwards, so the result has the same bits on any thread count.

use glam::{Vec2, Vec3};
use rayon::prelude::*;

use super::alpha::{AlphaHit, Cutoff, alpha_at};
use super::layer::Layer;
use crate::render::raster::{TILE_SIZE, TRANSMITTANCE_THRESHOLD, TileGrid};

/// Marks a pixel whose scene contributions run out without stopping it.
const NO_TERMINATOR: u32 = u32::MAX;

/// One scene splat's contribution to one pixel.
#[derive(Debug, Clone, Copy)]
pub(crate) struct CacheEntry {
    /// Index into the scene layer's splats.
    pub splat: u32,
    pub alpha: f32,
    pub depth: f32,
}

/// The scene contributions of one tile's pixels (row-major within the tile).
#[derive(Debug, Clone, Default)]
pub(crate) struct TileCache {
    offsets: Vec<u32>,
    entries: Vec<CacheEntry>,
    /// Per pixel: the scene splat that stops it when the scene alone is drawn, or
    /// [`NO_TERMINATOR`]; its depth in `terminator_depth`.
    terminator: Vec<u32>,
    terminator_depth: Vec<f32>,
}

/// Per-tile scene caches.
#[derive(Debug, Clone, Default)]
pub(crate) struct SceneCache {
    pub tiles: Vec<TileCache>,
}

impl SceneCache {
    /// Cached scene contributions in total (memory: 12 bytes each).
    pub fn entries(&self) -> usize {
        self.tiles.iter().map(|t| t.entries.len()).sum()
    }
}

/// A tile's pixel rectangle.
#[derive(Debug, Clone, Copy)]
struct TileRect {
    x0: u32,
    y0: u32,
    w: usize,
    h: usize,
}

impl TileRect {
    fn of(grid: &TileGrid, t: usize) -> Self {
        let (tx, ty) = (t as u32 % grid.tiles_x, t as u32 / grid.tiles_x);
        let (x0, y0) = (tx * TILE_SIZE, ty * TILE_SIZE);
        Self { x0, y0, w: TILE_SIZE.min(grid.width - x0) as usize, h: TILE_SIZE.min(grid.height - y0) as usize }
    }

    /// Image coordinates (column, row) of local pixel k.
    fn pixel(&self, k: usize) -> (u32, u32) {
        (self.x0 + (k % self.w) as u32, self.y0 + (k / self.w) as u32)
    }

    /// Sample point of local pixel k.
    fn sample(&self, k: usize) -> Vec2 {
        let (x, y) = self.pixel(k);
        Vec2::new(x as f32 + 0.5, y as f32 + 0.5)
    }
}

/// The hard rule's stop test; the smooth rule never stops.
#[inline(always)]
fn stops(cutoff: Cutoff, test_t: f32) -> bool {
    cutoff == Cutoff::Hard && test_t < TRANSMITTANCE_THRESHOLD
}

/// Builds the scene cache of `scene` (see the module notes).
pub(crate) fn build_scene_cache(scene: &Layer, grid: &TileGrid, cutoff: Cutoff) -> SceneCache {
    let tiles = (0..grid.tile_count())
        .into_par_iter()
        .map(|t| {
            let rect = TileRect::of(grid, t);
            let list = scene.bins.tile(t);
            let n = rect.w * rect.h;
            let mut cache = TileCache {
                offsets: Vec::with_capacity(n + 1),
                entries: Vec::new(),
                terminator: vec![NO_TERMINATOR; n],
                terminator_depth: vec![0.0; n],
            };
            cache.offsets.push(0);
            for k in 0..n {
                let (x, y) = rect.pixel(k);
                let p = rect.sample(k);
                let mut transmittance = 1.0f32;
                for &s in list {
                    let Some(f) = scene.bins.footprints[s as usize] else { continue };
                    if x < f.x0 || x > f.x1 || y < f.y0 || y > f.y1 {
                        continue;
                    }
                    let Some(hit) = alpha_at(&scene.alpha[s as usize], p, cutoff) else { continue };
                    let test_t = transmittance * (1.0 - hit.alpha);
                    let depth = scene.splats[s as usize].depth;
                    if stops(cutoff, test_t) {
                        cache.terminator[k] = s;
                        cache.terminator_depth[k] = depth;
                        break;
                    }
                    cache.entries.push(CacheEntry { splat: s, alpha: hit.alpha, depth });
                    transmittance = test_t;
                }
                cache.offsets.push(cache.entries.len() as u32);
            }
            cache
        })
        .collect();
    SceneCache { tiles }
}

/// What the merged walk hands its visitor.
#[derive(Debug, Clone, Copy)]
enum Hit {
    /// A cached scene contribution.
    Scene { alpha: f32, color: Vec3 },
    /// Weather splat `slot` of the tile list, with its colour.
    Weather { slot: usize, hit: AlphaHit, color: Vec3 },
}

/// Everything a tile's walk reads.
struct TileInputs<'a> {
    cutoff: Cutoff,
    scene: &'a Layer,
    cache: &'a TileCache,
    weather: &'a Layer,
    weather_list: &'a [u32],
}

impl TileInputs<'_> {
    /// The next weather splat from `cursor` on that is drawn at pixel (x, y).
    #[inline(always)]
    fn next_weather(&self, cursor: &mut usize, x: u32, y: u32, p: Vec2) -> Option<(Hit, f32, f32)> {
        while *cursor < self.weather_list.len() {
            let slot = *cursor;
            *cursor += 1;
            let s = self.weather_list[slot] as usize;
            let Some(f) = self.weather.bins.footprints[s] else { continue };
            if x < f.x0 || x > f.x1 || y < f.y0 || y > f.y1 {
                continue;
            }
            if let Some(hit) = alpha_at(&self.weather.alpha[s], p, self.cutoff) {
                let g = &self.weather.splats[s];
                return Some((Hit::Weather { slot, hit, color: g.color }, hit.alpha, g.depth));
            }
        }
        None
    }

    /// Walks local pixel k front to back, calling `visit(hit, T before it)` for every splat
    /// blended; returns the final transmittance.
    #[inline(always)]
    fn walk(&self, rect: &TileRect, k: usize, mut visit: impl FnMut(Hit, f32)) -> f32 {
        let (x, y) = rect.pixel(k);
        let p = rect.sample(k);
        let entries = &self.cache.entries[self.cache.offsets[k] as usize..self.cache.offsets[k + 1] as usize];
        let mut cursor = 0usize;
        let mut pending = self.next_weather(&mut cursor, x, y, p);
        let mut transmittance = 1.0f32;
        // Blends one splat; false when the pixel stops before it.
        let mut blend = |hit: Hit, alpha: f32, transmittance: &mut f32| -> bool {
            let test_t = *transmittance * (1.0 - alpha);
            if stops(self.cutoff, test_t) {
                return false;
            }
            visit(hit, *transmittance);
            *transmittance = test_t;
            true
        };
        for e in entries {
            while let Some((hit, alpha, depth)) = pending {
                if depth >= e.depth {
                    break;
                }
                if !blend(hit, alpha, &mut transmittance) {
                    return transmittance;
                }
                pending = self.next_weather(&mut cursor, x, y, p);
            }
            let color = self.scene.splats[e.splat as usize].color;
            if !blend(Hit::Scene { alpha: e.alpha, color }, e.alpha, &mut transmittance) {
                return transmittance;
            }
        }
        let stop_depth = match self.cache.terminator[k] {
            NO_TERMINATOR => f32::INFINITY,
            _ => self.cache.terminator_depth[k],
        };
        while let Some((hit, alpha, depth)) = pending {
            if depth >= stop_depth {
                break;
            }
            if !blend(hit, alpha, &mut transmittance) {
                return transmittance;
            }
            pending = self.next_weather(&mut cursor, x, y, p);
        }
        transmittance
    }
}

/// Composites every tile: colour (C + T·bg) and alpha (1 − T), row-major over the image.
pub(crate) fn forward(
    grid: &TileGrid,
    cutoff: Cutoff,
    scene: &Layer,
    cache: &SceneCache,
    weather: &Layer,
    background: Vec3,
) -> (Vec<Vec3>, Vec<f32>) {
    let tiles: Vec<(Vec<Vec3>, Vec<f32>)> = (0..grid.tile_count())
        .into_par_iter()
        .map(|t| {
            let rect = TileRect::of(grid, t);
            let inputs =
                TileInputs { cutoff, scene, cache: &cache.tiles[t], weather, weather_list: weather.bins.tile(t) };
            let n = rect.w * rect.h;
            let (mut color, mut alpha) = (Vec::with_capacity(n), Vec::with_capacity(n));
            for k in 0..n {
                let mut c = Vec3::ZERO;
                let t_final = inputs.walk(&rect, k, |hit, t| {
                    let (a, col) = match hit {
                        Hit::Scene { alpha, color } => (alpha, color),
                        Hit::Weather { hit, color, .. } => (hit.alpha, color),
                    };
                    let weight = a * t;
                    c += weight * col;
                });
                color.push(c + t_final * background);
                alpha.push(1.0 - t_final);
            }
            (color, alpha)
        })
        .collect();
    let n = grid.width as usize * grid.height as usize;
    let (mut color, mut alpha) = (vec![Vec3::ZERO; n], vec![0.0f32; n]);
    for (t, (c, a)) in tiles.iter().enumerate() {
        let rect = TileRect::of(grid, t);
        for row in 0..rect.h {
            let dst = (rect.y0 as usize + row) * grid.width as usize + rect.x0 as usize;
            color[dst..dst + rect.w].copy_from_slice(&c[row * rect.w..(row + 1) * rect.w]);
            alpha[dst..dst + rect.w].copy_from_slice(&a[row * rect.w..(row + 1) * rect.w]);
        }
    }
    (color, alpha)
}

/// Screen-space gradient of one weather splat: ∂L/∂(mean, conic, colour, opacity).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct ScreenGrad {
    pub mean: Vec2,
    /// (∂L/∂A, ∂L/∂B, ∂L/∂C) of the conic [[A, B], [B, C]].
    pub conic: Vec3,
    pub color: Vec3,
    pub opacity: f32,
}

impl std::ops::AddAssign for ScreenGrad {
    fn add_assign(&mut self, o: Self) {
        self.mean += o.mean;
        self.conic += o.conic;
        self.color += o.color;
        self.opacity += o.opacity;
    }
}

/// Screen-space gradients of every weather splat (indexed like `weather.splats`) for the
/// colour gradient `grad` (one per pixel, row-major) of the image whose composited colours
/// are `color_out`.
pub(crate) fn backward(
    grid: &TileGrid,
    cutoff: Cutoff,
    scene: &Layer,
    cache: &SceneCache,
    weather: &Layer,
    color_out: &[Vec3],
    grad: &[Vec3],
) -> Vec<ScreenGrad> {
    let entries = weather.bins.entries.len();
    let mut slots = vec![ScreenGrad::default(); entries];
    // Disjoint per-tile slices of `slots`, in tile order.
    let mut chunks: Vec<(usize, &mut [ScreenGrad])> = Vec::with_capacity(grid.tile_count());
    let mut rest = slots.as_mut_slice();
    for t in 0..grid.tile_count() {
        let len = weather.bins.offsets[t + 1] - weather.bins.offsets[t];
        let (head, tail) = rest.split_at_mut(len);
        chunks.push((t, head));
        rest = tail;
    }
    chunks.into_par_iter().for_each(|(t, out)| {
        if out.is_empty() {
            return;
        }
        let rect = TileRect::of(grid, t);
        let inputs = TileInputs { cutoff, scene, cache: &cache.tiles[t], weather, weather_list: weather.bins.tile(t) };
        for k in 0..rect.w * rect.h {
            let (x, y) = rect.pixel(k);
            let idx = y as usize * grid.width as usize + x as usize;
            let g = grad[idx];
            if g == Vec3::ZERO {
                continue;
            }
            let c_out = color_out[idx];
            let mut acc = Vec3::ZERO;
            inputs.walk(&rect, k, |hit, t| match hit {
                Hit::Scene { alpha, color } => {
                    let weight = alpha * t;
                    acc += weight * color;
                }
                Hit::Weather { slot, hit, color } => {
                    let sp = &weather.alpha[inputs.weather_list[slot] as usize];
                    let weight = hit.alpha * t;
                    acc += weight * color;
                    let behind = c_out - acc;
                    let d_alpha = g.dot(t * color - behind / (1.0 - hit.alpha));
                    let d_raw = d_alpha * hit.dalpha_draw;
                    let raw = sp.opacity * hit.gauss;
                    let d_power = d_raw * raw;
                    let Vec3 { x: ca, y: cb, z: cc } = sp.conic;
                    let d = hit.d;
                    let o = &mut out[slot];
                    o.color += weight * g;
                    o.opacity += d_raw * hit.gauss;
                    o.conic += Vec3::new(-0.5 * d.x * d.x, -d.x * d.y, -0.5 * d.y * d.y) * d_power;
                    o.mean += Vec2::new(-(ca * d.x + cb * d.y), -(cc * d.y + cb * d.x)) * d_power;
                }
            });
        }
    });
    let mut grads = vec![ScreenGrad::default(); weather.splats.len()];
    for (slot, &s) in slots.iter().zip(&weather.bins.entries) {
        grads[s as usize] += *slot;
    }
    grads
}
