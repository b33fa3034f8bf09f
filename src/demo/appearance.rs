//! Colours of the demo scene's materials: a base colour per material, modulated by smooth
//! seeded noise (patches, grain, furrows) and by a small per-splat jitter so a surface
//! reads as natural rather than flat. Every colour returned is clamped to [0, 1].

use glam::{Vec2, Vec3};

use crate::rng::SplitMix64;

/// A smooth, seeded, band-limited noise: a sum of plane waves with random directions and
/// phases, each octave at twice the frequency and half the amplitude of the previous.
/// Normalised by the amplitude sum, so it always lies in [−1, 1].
#[derive(Debug, Clone)]
pub(super) struct WaveNoise {
    waves: Vec<(Vec3, f32, f32)>,
    amplitude_sum: f32,
}

/// Plane waves per octave: enough that the pattern has no visible single direction.
const WAVES_PER_OCTAVE: usize = 3;

impl WaveNoise {
    /// Noise varying in all three directions; `wavelength` (metres) of the first octave.
    pub(super) fn spatial(rng: &mut SplitMix64, wavelength: f32, octaves: usize) -> Self {
        Self::new(rng, wavelength, octaves, |rng| Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32()))
    }

    /// Noise varying only over the xz plane (for a heightfield or ground colour).
    pub(super) fn planar(rng: &mut SplitMix64, wavelength: f32, octaves: usize) -> Self {
        Self::new(rng, wavelength, octaves, |rng| {
            let angle = rng.range_f32(0.0, std::f32::consts::TAU);
            Vec3::new(angle.cos(), 0.0, angle.sin())
        })
    }

    fn new(rng: &mut SplitMix64, wavelength: f32, octaves: usize, direction: impl Fn(&mut SplitMix64) -> Vec3) -> Self {
        let mut waves = Vec::with_capacity(octaves * WAVES_PER_OCTAVE);
        let mut amplitude_sum = 0.0;
        for octave in 0..octaves {
            let frequency = std::f32::consts::TAU / wavelength * (1u32 << octave) as f32;
            let amplitude = 0.5f32.powi(octave as i32);
            for _ in 0..WAVES_PER_OCTAVE {
                let d = direction(rng).normalize_or(Vec3::X);
                waves.push((d * frequency, rng.range_f32(0.0, std::f32::consts::TAU), amplitude));
                amplitude_sum += amplitude;
            }
        }
        Self { waves, amplitude_sum: amplitude_sum.max(f32::MIN_POSITIVE) }
    }

    /// The noise at `p`, in [−1, 1].
    pub(super) fn at(&self, p: Vec3) -> f32 {
        self.waves.iter().map(|&(k, phase, amp)| amp * (k.dot(p) + phase).sin()).sum::<f32>() / self.amplitude_sum
    }
}

/// What a surface is made of, which decides its colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Material {
    /// Grass and earth of the ground patch.
    Ground,
    /// Weathered bench slats; the grain runs along `grain_axis`.
    WeatheredWood { grain_axis: Vec3 },
    /// The bench's painted iron frame.
    DarkMetal,
    /// Tree bark with vertical furrows.
    Bark,
    /// One foliage cluster, in its own shade of green.
    Leaves { tint: Vec3 },
    /// Grey, weathered stone with lichen.
    Stone,
}

const GRASS: Vec3 = Vec3::new(0.27, 0.40, 0.15);
const DRY_GRASS: Vec3 = Vec3::new(0.47, 0.45, 0.26);
const EARTH: Vec3 = Vec3::new(0.38, 0.30, 0.20);
const WOOD: Vec3 = Vec3::new(0.55, 0.42, 0.29);
const WEATHERED_GREY: Vec3 = Vec3::new(0.56, 0.54, 0.50);
const IRON: Vec3 = Vec3::new(0.10, 0.10, 0.11);
const BARK: Vec3 = Vec3::new(0.31, 0.23, 0.16);
const SUNLIT_LEAF: Vec3 = Vec3::new(0.48, 0.56, 0.22);
const STONE: Vec3 = Vec3::new(0.49, 0.48, 0.46);
const LICHEN: Vec3 = Vec3::new(0.50, 0.52, 0.30);

/// Standard deviation of the per-splat brightness factor: ±5 % reads as texture, not noise.
const BRIGHTNESS_JITTER: f32 = 0.05;
/// Standard deviation of the per-channel jitter (absolute, in colour units).
const CHANNEL_JITTER: f32 = 0.012;
/// Leaves vary more from splat to splat than the other materials (individual leaves).
const LEAF_BRIGHTNESS_JITTER: f32 = 0.12;
/// Shade under the canopy: ground directly below the crown gets this fraction of the light.
const CANOPY_SHADE: f32 = 0.72;

/// Places the colour fields depend on, and the noise fields themselves.
#[derive(Debug, Clone)]
pub(super) struct Palette {
    patches: WaveNoise,
    fine: WaveNoise,
    /// Centre (xz) and radius of the tree crown's shadow on the ground.
    pub(super) canopy: (Vec2, f32),
    /// Centre (xz) and radius of the worn, earthy patch in front of the bench.
    pub(super) worn_ground: (Vec2, f32),
}

impl Palette {
    pub(super) fn new(rng: &mut SplitMix64, canopy: (Vec2, f32), worn_ground: (Vec2, f32)) -> Self {
        Self { patches: WaveNoise::spatial(rng, 1.6, 3), fine: WaveNoise::spatial(rng, 0.25, 3), canopy, worn_ground }
    }

    /// The colour of a splat of `material` at `p` with surface normal `n`, in [0, 1].
    pub(super) fn color(&self, material: Material, p: Vec3, n: Vec3, rng: &mut SplitMix64) -> Vec3 {
        let (base, brightness_jitter) = match material {
            Material::Ground => (self.ground(p), BRIGHTNESS_JITTER * 1.5),
            Material::WeatheredWood { grain_axis } => (self.wood(p, n, grain_axis), BRIGHTNESS_JITTER),
            Material::DarkMetal => (IRON * (1.0 + 0.15 * self.fine.at(p)), BRIGHTNESS_JITTER),
            Material::Bark => (BARK * (1.0 + 0.22 * self.fine.at(p * Vec3::new(3.0, 0.3, 3.0))), BRIGHTNESS_JITTER),
            Material::Leaves { tint } => (self.leaves(tint, n, rng), LEAF_BRIGHTNESS_JITTER),
            Material::Stone => (self.stone(p, n), BRIGHTNESS_JITTER),
        };
        let brightness = 1.0 + brightness_jitter * rng.normal_f32();
        let channels = CHANNEL_JITTER * Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32());
        (base * brightness + channels).clamp(Vec3::ZERO, Vec3::ONE)
    }

    fn ground(&self, p: Vec3) -> Vec3 {
        let dryness = smoothstep(-0.4, 0.6, self.patches.at(p));
        let mut c = GRASS.lerp(DRY_GRASS, dryness);
        let worn = falloff(p, self.worn_ground) * (0.55 + 0.45 * self.fine.at(p * 0.8));
        let bare = smoothstep(0.35, 0.75, self.fine.at(p * 0.5)).max(worn);
        c = c.lerp(EARTH, bare);
        c * (1.0 - (1.0 - CANOPY_SHADE) * falloff(p, self.canopy))
    }

    fn wood(&self, p: Vec3, n: Vec3, grain_axis: Vec3) -> Vec3 {
        let across = n.cross(grain_axis).normalize_or(n.any_orthonormal_vector());
        let grain = (90.0 * across.dot(p) + 2.0 * (7.0 * grain_axis.dot(p)).sin()).sin();
        let weathering = 0.45 * smoothstep(-0.5, 0.8, self.patches.at(p * 2.0));
        WOOD.lerp(WEATHERED_GREY, weathering) * (1.0 + 0.08 * grain)
    }

    fn leaves(&self, tint: Vec3, n: Vec3, rng: &mut SplitMix64) -> Vec3 {
        // Upward-facing leaves catch the sky; a few are sunlit and yellower.
        let skylight = 0.78 + 0.3 * (0.5 + 0.5 * n.y);
        tint.lerp(SUNLIT_LEAF, rng.range_f32(0.0, 0.3) * (0.5 + 0.5 * n.y)) * skylight
    }

    fn stone(&self, p: Vec3, n: Vec3) -> Vec3 {
        let mottling = 1.0 + 0.14 * self.patches.at(p * 3.0) + 0.06 * self.fine.at(p);
        let lichen = 0.55 * smoothstep(0.45, 0.8, self.fine.at(p * 0.6)) * smoothstep(-0.2, 0.6, n.y);
        let underside = 0.82 + 0.18 * smoothstep(-0.8, 0.2, n.y);
        STONE.lerp(LICHEN, lichen) * mottling * underside
    }
}

/// 1 at the centre of the xz disc `(centre, radius)`, easing to 0 at its rim.
fn falloff(p: Vec3, (center, radius): (Vec2, f32)) -> f32 {
    1.0 - smoothstep(0.5 * radius, radius, Vec2::new(p.x, p.z).distance(center))
}

/// Hermite step from 0 at `lo` to 1 at `hi`.
fn smoothstep(lo: f32, hi: f32, x: f32) -> f32 {
    let t = ((x - lo) / (hi - lo)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_bounded_and_seeded() {
        let a = WaveNoise::spatial(&mut SplitMix64::new(5), 1.0, 3);
        let b = WaveNoise::spatial(&mut SplitMix64::new(5), 1.0, 3);
        let mut rng = SplitMix64::new(9);
        for _ in 0..1000 {
            let p = 10.0 * Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32());
            assert!(a.at(p).abs() <= 1.0);
            assert_eq!(a.at(p).to_bits(), b.at(p).to_bits());
        }
    }
}
