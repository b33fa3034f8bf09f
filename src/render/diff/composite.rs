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

/// Per-pixel compositing state of one tile: the transmittance, whether the pixel stopped,
/// and how far its cached scene stream has been blended.
struct PixelState {
    transmittance: [f32; TILE_PIXELS],
    done: [bool; TILE_PIXELS],
    cursor: [u32; TILE_PIXELS],
}

impl PixelState {
    fn new(cache: &TileCache, n: usize) -> Self {
        let mut cursor = [0u32; TILE_PIXELS];
        cursor[..n].copy_from_slice(&cache.offsets[..n]);
        Self { transmittance: [1.0; TILE_PIXELS], done: [false; TILE_PIXELS], cursor }
    }

    /// Blends pixel k's scene entries up to `depth` (all when infinite), calling
    /// `blend(alpha, colour, T before)` for each; stops the pixel where the rules say so.
    /// Returns false when the pixel is done.
    #[inline(always)]
    fn advance(
        &mut self,
        k: usize,
        depth: f32,
        cutoff: Cutoff,
        scene: &Layer,
        cache: &TileCache,
        mut blend: impl FnMut(f32, Vec3, f32),
    ) -> bool {
        let end = cache.offsets[k + 1];
        while self.cursor[k] < end {
            let e = cache.entries[self.cursor[k] as usize];
            if e.depth > depth {
                return true;
            }
            let t = self.transmittance[k];
            let test_t = t * (1.0 - e.alpha);
            if stops(cutoff, test_t) {
                self.done[k] = true;
                return false;
            }
            blend(e.alpha, scene.splats[e.splat as usize].color, t);
            self.transmittance[k] = test_t;
            self.cursor[k] += 1;
        }
        // The scene alone stops the pixel at its terminator; it lies at or in front of `depth`.
        if cache.terminator[k] != NO_TERMINATOR && cache.terminator_depth[k] <= depth {
            self.done[k] = true;
            return false;
        }
        true
    }
}

/// Pixels per tile.
const TILE_PIXELS: usize = (TILE_SIZE * TILE_SIZE) as usize;

/// A splat blended at a pixel, handed to [`walk_tile`]'s visitor.
#[derive(Clone, Copy)]
enum Blended<'a> {
    /// A cached scene contribution.
    Scene { alpha: f32, color: Vec3 },
    /// Weather splat `slot` of the tile's list.
    Weather { slot: usize, hit: &'a AlphaHit, color: Vec3 },
}

/// Walks one tile **splat-major**: for each of the tile's weather splats in depth order, for
/// each pixel of its footprint where it is drawn, the pixel's scene stream is first advanced
/// to the splat's depth (ties to the scene), then the splat is blended. Each pixel thus sees
/// exactly the reference's (depth, index) order — the same operations in the same order, so
/// the same bits — while every weather splat visits only its own footprint. `visit(k, splat,
/// T before it)` is called for every splat blended at local pixel k; returns the state after
/// the last splat (the scene streams run to their end).
#[inline(always)]
fn walk_tile(
    rect: &TileRect,
    cutoff: Cutoff,
    scene: &Layer,
    cache: &TileCache,
    weather: &Layer,
    list: &[u32],
    mut visit: impl FnMut(usize, Blended<'_>, f32),
) -> PixelState {
    let n = rect.w * rect.h;
    let mut st = PixelState::new(cache, n);
    for (slot, &s) in list.iter().enumerate() {
        let Some(f) = weather.bins.footprints[s as usize] else { continue };
        let g = &weather.splats[s as usize];
        let a = &weather.alpha[s as usize];
        let (x0, x1) = (f.x0.max(rect.x0), f.x1.min(rect.x0 + rect.w as u32 - 1));
        let (y0, y1) = (f.y0.max(rect.y0), f.y1.min(rect.y0 + rect.h as u32 - 1));
        if x0 > x1 || y0 > y1 {
            continue;
        }
        for y in y0..=y1 {
            for x in x0..=x1 {
                let k = (y - rect.y0) as usize * rect.w + (x - rect.x0) as usize;
                if st.done[k] {
                    continue;
                }
                let p = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                let Some(hit) = alpha_at(a, p, cutoff) else { continue };
                let scene_blend = |alpha, color, t| visit(k, Blended::Scene { alpha, color }, t);
                if !st.advance(k, g.depth, cutoff, scene, cache, scene_blend) {
                    continue;
                }
                let t = st.transmittance[k];
                let test_t = t * (1.0 - hit.alpha);
                if stops(cutoff, test_t) {
                    st.done[k] = true;
                    continue;
                }
                visit(k, Blended::Weather { slot, hit: &hit, color: g.color }, t);
                st.transmittance[k] = test_t;
            }
        }
    }
    for k in 0..n {
        if !st.done[k] {
            st.advance(k, f32::INFINITY, cutoff, scene, cache, |alpha, color, t| {
                visit(k, Blended::Scene { alpha, color }, t);
            });
        }
    }
    st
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
            let n = rect.w * rect.h;
            let mut c = [Vec3::ZERO; TILE_PIXELS];
            let st = walk_tile(&rect, cutoff, scene, &cache.tiles[t], weather, weather.bins.tile(t), |k, b, t| {
                let (alpha, col) = match b {
                    Blended::Scene { alpha, color } => (alpha, color),
                    Blended::Weather { hit, color, .. } => (hit.alpha, color),
                };
                let weight = alpha * t;
                c[k] += weight * col;
            });
            let color = (0..n).map(|k| c[k] + st.transmittance[k] * background).collect();
            let alpha = (0..n).map(|k| 1.0 - st.transmittance[k]).collect();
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
        let n = rect.w * rect.h;
        let mut g = [Vec3::ZERO; TILE_PIXELS];
        let mut c_out = [Vec3::ZERO; TILE_PIXELS];
        for k in 0..n {
            let (x, y) = rect.pixel(k);
            let idx = y as usize * grid.width as usize + x as usize;
            g[k] = grad[idx];
            c_out[k] = color_out[idx];
        }
        let mut acc = [Vec3::ZERO; TILE_PIXELS];
        let list = weather.bins.tile(t);
        walk_tile(&rect, cutoff, scene, &cache.tiles[t], weather, list, |k, b, t| match b {
            Blended::Scene { alpha, color } => {
                let weight = alpha * t;
                acc[k] += weight * color;
            }
            Blended::Weather { slot, hit, color } => {
                let weight = hit.alpha * t;
                acc[k] += weight * color;
                let gk = g[k];
                if gk == Vec3::ZERO {
                    return;
                }
                let sp = &weather.alpha[list[slot] as usize];
                let behind = c_out[k] - acc[k];
                let d_alpha = gk.dot(t * color - behind / (1.0 - hit.alpha));
                let d_raw = d_alpha * hit.dalpha_draw;
                let raw = sp.opacity * hit.gauss;
                let d_power = d_raw * raw;
                let Vec3 { x: ca, y: cb, z: cc } = sp.conic;
                let d = hit.d;
                let o = &mut out[slot];
                o.color += weight * gk;
                o.opacity += d_raw * hit.gauss;
                o.conic += Vec3::new(-0.5 * d.x * d.x, -d.x * d.y, -0.5 * d.y * d.y) * d_power;
                o.mean += Vec2::new(-(ca * d.x + cb * d.y), -(cc * d.y + cb * d.x)) * d_power;
            }
        });
    });
    let mut grads = vec![ScreenGrad::default(); weather.splats.len()];
    for (slot, &s) in slots.iter().zip(&weather.bins.entries) {
        grads[s as usize] += *slot;
    }
    grads
}
