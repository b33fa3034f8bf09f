//! How the landed weather changes the scene's colours, as data a renderer applies per
//! Gaussian: [`SurfaceShading`] holds the surface grids (rain's wetness, snow's cover) and the
//! constants of the look. The CPU applies it to a copy of the scene
//! ([`SurfaceShading::apply`], what [`super::compose::weather_scene`] does); the GPU splat
//! projection applies the same per Gaussian as it evaluates the colour
//! (`shaders/splat_project.wgsl`, the plugin's `SplatShading`), so a weathered scene is
//! never re-packed or uploaded — only the small grids are.
//!
//! A Gaussian at `p` with colour `c = 0.5 + Σ_k sh_k Y_k` (any view direction) becomes
//! `c' = (1 − k)·f·c + k·s`, with the wet darkening `f = 1 − darkening · w(p)` and the snow
//! cover `k = strength · min(1, cover(p)) · facing(n)` towards the snow colour `s`; `n` is
//! the Gaussian's shortest axis ([`shortest_axis`]) and
//! `facing(n) = clamp((|n·up| − facing) / (1 − facing), 0, 1)` (see [`super::compose`]'s notes).

use glam::Vec3;
use rayon::prelude::*;

use super::builtin::builtin_preset;
use super::compose::Surfaces;
use super::look::Look;
use super::surface::{GridParams, SurfaceGrid};
use crate::splat::packed::shortest_axis;
use crate::splat::{Aabb, GaussianCloud, SH_C0};

/// `facing(n) = clamp((|n·up| − threshold) / (1 − threshold), 0, 1)`.
pub fn facing(n: Vec3, up: Vec3, threshold: f32) -> f32 {
    ((n.dot(up).abs() - threshold) / (1.0 - threshold)).clamp(0.0, 1.0)
}

/// The grids and constants that weather the scene (see the module notes).
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceShading {
    /// Rain's wetness grid (scene space).
    pub wetness: Option<SurfaceGrid>,
    /// Colour factor lost at full wetness.
    pub darkening: f32,
    /// Snow's cover grid (scene space).
    pub cover: Option<SurfaceGrid>,
    /// Blend towards the snow colour at full cover.
    pub cover_strength: f32,
    /// `|n·up|` below which a surface takes no cover.
    pub cover_facing: f32,
    /// The snow colour (linear RGB).
    pub cover_color: Vec3,
    /// The scene's up direction (unit).
    pub up: Vec3,
}

impl SurfaceShading {
    /// The shading of `surfaces` with `look`'s preset and frame.
    pub fn of(surfaces: &Surfaces, look: &Look) -> Self {
        let c = &look.preset.collision;
        Self {
            wetness: surfaces.wetness.clone(),
            darkening: c.wetness.as_ref().map_or(0.0, |w| w.darkening),
            cover: surfaces.cover.clone(),
            cover_strength: c.cover.as_ref().map_or(0.0, |c| c.strength),
            cover_facing: c.cover.as_ref().map_or(0.0, |c| c.facing),
            cover_color: c.cover.as_ref().map_or(Vec3::ZERO, |c| c.color),
            up: look.frame.up_in_scene(),
        }
    }

    /// The built-in rain's wetness grid and snow's cover grid over `bounds` (scene space)
    /// with the two presets' constants, filled with smooth made-up patterns (rising past
    /// saturation in places, 0 in others): a stand-in for a run's grids, for previews,
    /// tests and benchmarks of the shading.
    pub fn sample(bounds: Aabb) -> Self {
        let pattern = |mut g: SurfaceGrid, phase: f32| {
            let r = g.resolution as usize;
            for (i, v) in g.values.iter_mut().enumerate() {
                let (x, y, z) = ((i % r) as f32, ((i / r) % r) as f32, (i / (r * r)) as f32);
                let s = (0.31 * x + phase).sin() * (0.23 * z).cos() + 0.4 * (0.17 * y).sin();
                *v = (0.6 * s + 0.5).max(0.0);
            }
            g
        };
        let rain = builtin_preset("rainfall").ok();
        let snow = builtin_preset("snowfall").ok();
        let wet = rain.as_ref().and_then(|p| p.collision.wetness.clone());
        let cover = snow.as_ref().and_then(|p| p.collision.cover.clone());
        Self {
            wetness: wet.as_ref().map(|w| pattern(SurfaceGrid::new(bounds, &GridParams::from(w)), 0.0)),
            darkening: wet.as_ref().map_or(0.0, |w| w.darkening),
            cover: cover.as_ref().map(|c| pattern(SurfaceGrid::new(bounds, &GridParams::cover(c, bounds, 1.0)), 1.3)),
            cover_strength: cover.as_ref().map_or(0.0, |c| c.strength),
            cover_facing: cover.as_ref().map_or(0.0, |c| c.facing),
            cover_color: cover.as_ref().map_or(Vec3::ZERO, |c| c.color),
            up: Vec3::Y,
        }
    }

    /// Whether every grid is empty (the scene looks as captured).
    pub fn is_clear(&self) -> bool {
        let clear = |g: &Option<SurfaceGrid>| g.as_ref().is_none_or(|g| g.values.iter().all(|&v| v == 0.0));
        clear(&self.wetness) && clear(&self.cover)
    }

    /// `facing(n)` of a Gaussian's shortest axis `n` (0 without a cover, or without an axis).
    pub fn facing(&self, axis: Option<Vec3>) -> f32 {
        match (axis, &self.cover) {
            (Some(n), Some(_)) => facing(n, self.up, self.cover_facing),
            _ => 0.0,
        }
    }

    /// `(f, k)` of a Gaussian at `p` with shortest axis `axis`: its colour becomes
    /// `(1 − k)·f·c + k·s`.
    pub fn factors(&self, p: Vec3, axis: Option<Vec3>) -> (f32, f32) {
        let f = self.wetness.as_ref().map_or(1.0, |g| 1.0 - self.darkening * g.value_at(p));
        let k = match &self.cover {
            Some(g) => {
                let v = g.value_at(p);
                if v > 0.0 { self.cover_strength * v * self.facing(axis) } else { 0.0 }
            }
            None => 0.0,
        };
        (f, k)
    }

    /// A copy of `scene` with the shading baked into its SH coefficients:
    /// `sh_dc' = ((1 − k)·f·(0.5 + C0·sh_dc) + k·s − 0.5) / C0`, `sh_rest' = (1 − k)·f·sh_rest`,
    /// so every view direction evaluates to `c'`. A plain copy when every grid is empty.
    pub fn apply(&self, scene: &GaussianCloud) -> GaussianCloud {
        let mut out = scene.clone();
        if self.is_clear() {
            return out;
        }
        let factors: Vec<(f32, f32)> = (0..scene.len())
            .into_par_iter()
            .map(|i| self.factors(scene.positions[i], shortest_axis(scene.rotations[i], scene.log_scales[i])))
            .collect();
        let rest = scene.rest_coeffs();
        let half = Vec3::splat(0.5);
        for (i, &(f, k)) in factors.iter().enumerate().filter(|(_, fk)| **fk != (1.0, 0.0)) {
            let keep = (1.0 - k) * f;
            out.sh_dc[i] = (keep * (half + SH_C0 * scene.sh_dc[i]) + k * self.cover_color - half) / SH_C0;
            if let Some(coeffs) = out.sh_rest.get_mut(i * rest..(i + 1) * rest) {
                coeffs.iter_mut().for_each(|c| *c *= keep);
            }
        }
        out
    }
}
