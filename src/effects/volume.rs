//! The weather volume: where in the simulation box a run's weather is emitted, where it is
//! visible, and under which columns the scene has something to land on.
//!
//! **Region.** The preset's emission region (box units) is clipped, in x and z, to the scene's
//! footprint bounds widened by [`VOLUME_MARGIN`]: a scene narrower than the box along one axis
//! gets no weather in the empty strips beside it, where flakes could only fall outside the
//! scene. The emitter draws positions in this region, and the emission rate per square metre
//! of ground ([`crate::effects::preset::EmissionRate::Density`]) is relative to its area.
//!
//! **Footprint.** A `resolution²` mask over the box's x–z square: a column is *covered* when a
//! scene point lies in it or in one of its 8 neighbours (one cell of dilation, so a flake that
//! lands at the scene's very edge still counts as on it). A particle that comes to rest on the
//! bare ground plane of an uncovered column has fallen past the scene and is removed
//! ([`super::simulation`]); an object capture with no ground of its own then gets no white
//! square around it.
//!
//! **Fade.** With width `w` (box units, the preset's `appearance.edge_fade`) a particle at `p`
//! is drawn with its opacity times
//!
//! ```text
//! f(p) = S(d_side / w) · S(d_top / w) · (1 − b(p) · (1 − S((p.y − ground) / w)))
//! S(u) = smoothstep(0, 1, u) = u²(3 − 2u) for u in [0, 1] (0 below, 1 above)
//! ```
//!
//! with `d_side` the distance to the nearest side face of the region, `d_top` the distance to
//! its top, and `b` the bilinear *bareness* (1 − covered) of the footprint under `p`: the
//! weather thins out smoothly towards the region's walls and top instead of ending at a line,
//! and over bare columns it fades out as it nears the ground it would vanish into. `w = 0`
//! turns the fade off (f = 1 everywhere), as the reference draws.

use glam::{Vec2, Vec3};

use super::preset::{EffectPreset, EmissionRegion};
use crate::scene::frame::SimFrame;

/// Box units the weather region extends beyond the scene's footprint bounds on each side:
/// half the frame's [`crate::scene::frame::SIDE_MARGIN`], so with the presets' 0.05 fade the
/// flakes are at full opacity over the whole scene.
pub const VOLUME_MARGIN: f32 = 0.05;

/// Cells per side of a footprint mask: the presets' MPM grid resolution (64), so a column is
/// one grid column.
pub const FOOTPRINT_RESOLUTION: u32 = 64;

/// The largest footprint resolution accepted from a file (4 MiB of mask).
pub const MAX_FOOTPRINT_RESOLUTION: u32 = 2048;

/// Which columns of the box lie under the scene (see the module notes).
#[derive(Debug, Clone, PartialEq)]
pub struct Footprint {
    resolution: u32,
    /// `resolution²` flags, x fastest.
    covered: Vec<bool>,
    /// Lower x–z corner of the scene points' bounds, box units.
    min: Vec2,
    /// Upper x–z corner.
    max: Vec2,
}

impl Footprint {
    /// The footprint of `points` (simulation units) on a `resolution²` mask; `None` when no
    /// point is finite.
    pub fn from_points(points: impl IntoIterator<Item = Vec3>, resolution: u32) -> Option<Self> {
        let res = resolution.clamp(1, MAX_FOOTPRINT_RESOLUTION);
        let mut hit = vec![false; (res as usize).pow(2)];
        let (mut min, mut max) = (Vec2::INFINITY, Vec2::NEG_INFINITY);
        for p in points.into_iter().filter(|p| p.is_finite()) {
            let xz = Vec2::new(p.x, p.z);
            (min, max) = (min.min(xz), max.max(xz));
            if let Some(i) = cell_of(res, xz) {
                hit[i] = true;
            }
        }
        if !min.is_finite() {
            return None;
        }
        let r = res as i64;
        let covered = (0..r * r)
            .map(|i| {
                let (x, z) = (i % r, i / r);
                (-1..=1).any(|dz| {
                    (-1..=1).any(|dx| {
                        let (cx, cz) = (x + dx, z + dz);
                        (0..r).contains(&cx) && (0..r).contains(&cz) && hit[(cx + r * cz) as usize]
                    })
                })
            })
            .collect();
        Some(Self { resolution: res, covered, min, max })
    }

    /// A footprint from stored parts; `None` when the mask's length is not `resolution²`, the
    /// resolution is out of range or the bounds are not finite and ordered.
    pub fn from_parts(resolution: u32, covered: Vec<bool>, min: Vec2, max: Vec2) -> Option<Self> {
        let ok = (1..=MAX_FOOTPRINT_RESOLUTION).contains(&resolution)
            && covered.len() == (resolution as usize).pow(2)
            && min.is_finite()
            && max.is_finite()
            && min.cmple(max).all();
        ok.then_some(Self { resolution, covered, min, max })
    }

    /// Cells per side.
    pub fn resolution(&self) -> u32 {
        self.resolution
    }

    /// The mask, x fastest.
    pub fn mask(&self) -> &[bool] {
        &self.covered
    }

    /// The scene points' x–z bounds, box units: (min, max).
    pub fn bounds(&self) -> (Vec2, Vec2) {
        (self.min, self.max)
    }

    /// Whether the column containing box point (x, z) is covered; outside the box: no.
    pub fn is_covered(&self, x: f32, z: f32) -> bool {
        cell_of(self.resolution, Vec2::new(x, z)).is_some_and(|i| self.covered[i])
    }

    /// Bilinear coverage at (x, z) between cell centres, in [0, 1]; 0 outside the box.
    pub fn coverage(&self, x: f32, z: f32) -> f32 {
        let r = self.resolution as f32;
        let g = Vec2::new(x, z) * r - 0.5;
        if !g.is_finite() || g.min_element() < -1.0 || g.max_element() > r {
            return 0.0;
        }
        let base = g.floor();
        let t = g - base;
        let at = |dx: f32, dz: f32| {
            let (cx, cz) = (base.x + dx, base.y + dz);
            let inside = cx >= 0.0 && cz >= 0.0 && cx < r && cz < r;
            if inside && self.covered[cx as usize + self.resolution as usize * cz as usize] { 1.0 } else { 0.0 }
        };
        let lo = at(0.0, 0.0) * (1.0 - t.x) + at(1.0, 0.0) * t.x;
        let hi = at(0.0, 1.0) * (1.0 - t.x) + at(1.0, 1.0) * t.x;
        lo * (1.0 - t.y) + hi * t.y
    }
}

fn cell_of(res: u32, xz: Vec2) -> Option<usize> {
    let g = xz * res as f32;
    let inside = g.is_finite() && g.min_element() >= 0.0 && g.max_element() < res as f32;
    inside.then(|| g.x as usize + res as usize * g.y as usize)
}

/// Where a run's weather lives in the box (see the module notes).
#[derive(Debug, Clone, PartialEq)]
pub struct WeatherVolume {
    /// Emission region, box units: the preset's, clipped to the footprint bounds ± margin.
    pub region: EmissionRegion,
    /// The scene's footprint; `None`: unknown, every column counts as covered.
    pub footprint: Option<Footprint>,
}

impl WeatherVolume {
    /// The preset's own region with no footprint (the reference's setup).
    pub fn of_preset(preset: &EffectPreset) -> Self {
        Self { region: preset.emitter.region, footprint: None }
    }

    /// The preset's region clipped in x and z to `footprint`'s bounds widened by
    /// [`VOLUME_MARGIN`] (unclipped where that would leave less than one grid cell).
    pub fn new(preset: &EffectPreset, footprint: Option<Footprint>) -> Self {
        let mut region = preset.emitter.region;
        if let Some(f) = &footprint {
            let cell = 1.0 / preset.grid_resolution.max(1) as f32;
            let (lo, hi) = f.bounds();
            for (axis, (l, h)) in [(0, (lo.x, hi.x)), (2, (lo.y, hi.y))] {
                let (a, b) = (region.min[axis].max(l - VOLUME_MARGIN), region.max[axis].min(h + VOLUME_MARGIN));
                if b - a >= cell {
                    (region.min[axis], region.max[axis]) = (a, b);
                }
            }
        }
        Self { region, footprint }
    }

    /// The region's ground area (its x–z rectangle) in scene units².
    pub fn ground_area(&self, frame: &SimFrame) -> f32 {
        let s = self.region.size();
        let per_unit = frame.length_to_scene(1.0);
        s.x * s.z * per_unit * per_unit
    }

    /// The side-wall factor `S(d_side / w)` at box point `p` (1 when `width` is 0).
    pub fn side_fade(&self, p: Vec3, width: f32) -> f32 {
        if width <= 0.0 {
            return 1.0;
        }
        let (lo, hi) = (self.region.min, self.region.max);
        let d = (p.x - lo.x).min(hi.x - p.x).min(p.z - lo.z).min(hi.z - p.z);
        smoothstep(d / width)
    }

    /// The whole fade factor `f(p)` of the module notes at box point `p`, for a ground plane
    /// at `ground_height` (1 when `width` is 0).
    pub fn fade(&self, p: Vec3, width: f32, ground_height: f32) -> f32 {
        if width <= 0.0 {
            return 1.0;
        }
        let top = smoothstep((self.region.max.y - p.y) / width);
        let bare = self.footprint.as_ref().map_or(0.0, |f| 1.0 - f.coverage(p.x, p.z));
        let ground = 1.0 - bare * (1.0 - smoothstep((p.y - ground_height) / width));
        self.side_fade(p, width) * top * ground
    }

    /// Whether a particle resting on the ground plane at box point `p` is on the scene (its
    /// column is covered, or there is no footprint).
    pub fn on_scene(&self, p: Vec3) -> bool {
        self.footprint.as_ref().is_none_or(|f| f.is_covered(p.x, p.z))
    }
}

/// `S(u)`: 0 for u ≤ 0, 1 for u ≥ 1, u²(3 − 2u) between (NaN: 0).
pub fn smoothstep(u: f32) -> f32 {
    if u.is_nan() {
        return 0.0;
    }
    let t = u.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::effects::builtin_preset;

    fn ring_points() -> Vec<Vec3> {
        // A 0.2 × 0.4 patch of points centred in the box.
        (0..400)
            .map(|i| Vec3::new(0.4 + 0.2 * (i % 20) as f32 / 19.0, 0.1, 0.3 + 0.4 * (i / 20) as f32 / 19.0))
            .collect()
    }

    #[test]
    fn footprint_covers_the_points_columns_and_one_cell_around() {
        let f = Footprint::from_points(ring_points(), 64).expect("points");
        assert!(f.is_covered(0.5, 0.5));
        assert!(f.is_covered(0.4 - 1.0 / 64.0, 0.5), "dilated by one cell");
        assert!(!f.is_covered(0.4 - 2.5 / 64.0, 0.5));
        assert!(!f.is_covered(1.5, 0.5) && !f.is_covered(f32::NAN, 0.5));
        assert_eq!(f.coverage(0.5, 0.5), 1.0);
        assert_eq!(f.coverage(0.1, 0.1), 0.0);
        // Across the edge the coverage falls continuously from 1 to 0 over one cell.
        let xs: Vec<f32> = (0..100).map(|k| 0.35 + 0.05 * k as f32 / 99.0).collect();
        let c: Vec<f32> = xs.iter().map(|&x| f.coverage(x, 0.5)).collect();
        assert!(c.windows(2).all(|w| w[1] >= w[0] - 1e-6 && (w[1] - w[0]).abs() <= 0.05), "{c:?}");
        assert!(Footprint::from_points([Vec3::NAN], 64).is_none());
    }

    #[test]
    fn the_region_is_clipped_to_the_footprint_and_the_area_follows() {
        let p = builtin_preset("snowfall").expect("snowfall");
        let v = WeatherVolume::new(&p, Footprint::from_points(ring_points(), 64));
        assert!((v.region.min.x - 0.35).abs() < 1e-6 && (v.region.max.x - 0.65).abs() < 1e-6, "{:?}", v.region);
        assert!((v.region.min.z - 0.25).abs() < 1e-6 && (v.region.max.z - 0.75).abs() < 1e-6, "{:?}", v.region);
        assert_eq!((v.region.min.y, v.region.max.y), (p.emitter.region.min.y, p.emitter.region.max.y));
        let frame = SimFrame::from_parts(glam::Quat::IDENTITY, Vec3::ZERO, 0.25, Vec3::ZERO).expect("frame");
        // 0.3 × 0.5 box units at 4 scene units per box unit.
        assert!((v.ground_area(&frame) - 0.15 * 16.0).abs() < 1e-4);
        assert_eq!(WeatherVolume::of_preset(&p).region, p.emitter.region);
    }

    #[test]
    fn the_fade_is_smooth_and_zero_at_the_walls_top_and_bare_ground() {
        let p = builtin_preset("snowfall").expect("snowfall");
        let v = WeatherVolume::new(&p, Footprint::from_points(ring_points(), 64));
        let w = 0.05;
        let inside = Vec3::new(0.5, 0.5, 0.5);
        assert_eq!(v.fade(inside, w, 0.05), 1.0);
        assert_eq!(v.fade(Vec3::new(v.region.min.x, 0.5, 0.5), w, 0.05), 0.0);
        assert_eq!(v.fade(Vec3::new(0.5, v.region.max.y, 0.5), w, 0.05), 0.0);
        // Over the covered patch the ground does not fade; over bare ground it does.
        assert_eq!(v.fade(Vec3::new(0.5, 0.051, 0.5), w, 0.05), 1.0);
        assert!(v.fade(Vec3::new(0.36, 0.051, 0.5), w, 0.05) < 0.01);
        // Walking towards a wall the factor falls monotonically and by small steps.
        let f: Vec<f32> =
            (0..200).map(|k| v.fade(Vec3::new(0.5 - 0.15 * k as f32 / 199.0, 0.5, 0.5), w, 0.05)).collect();
        assert!(f.windows(2).all(|s| s[1] <= s[0] + 1e-6 && s[0] - s[1] < 0.03), "{f:?}");
        assert_eq!(v.fade(Vec3::new(0.0, 0.0, 0.0), 0.0, 0.05), 1.0, "width 0: no fade");
        assert!(v.on_scene(Vec3::new(0.5, 0.05, 0.5)) && !v.on_scene(Vec3::new(0.1, 0.05, 0.1)));
    }
}
