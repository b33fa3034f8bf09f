//! How the physics draws a frame's weather: which Gaussians (the drawing order) and what
//! each looks like, from the frame's particles and the preset. The one source of the weather's
//! look for the physics-only frames ([`super::compose::FrameComposer`]), the bake's training
//! clips and the baked playback (which refine these Gaussians, [`crate::dynamics`]).
//!
//! Per frame `t`:
//! - **active** particles at their positions with their rotations, `appearance.active.scale`
//!   and colour, and opacity `opacity · min(1, t / warmup_frames)` (reference snow renderer,
//!   `WARMUP_FRAMES` = 250; no ramp when `warmup_frames` = 0);
//! - each active particle's `clones.count_per_particle` **clones** at `p + U(offset_min,
//!   offset_max)` per scene axis (reference sandstorm renderer), the offsets a function of
//!   (seed, particle id, clone index) so a clone travels rigidly with its particle (the
//!   reference redraws them every frame, which makes the dust flicker);
//! - every **collided** Gaussian so far as it was shaped when it landed
//!   ([`super::collision::collided_gaussian`]).
//!
//! Gaussians with zero opacity (fallen rain, snow at frame 0 of the warm-up) are not drawn.
//!
//! **Encoding** (INRIA 3DGS conventions): weather Gaussians have SH degree 0 with
//! `sh_dc = RGB2SH(c) = (c − 0.5) / C0`, log scales, and opacity logits of the opacity
//! clamped into (1e-6, 1 − 1e-6) ([`logit`]).

use glam::{Quat, Vec3};

use super::preset::{CloneSettings, EffectPreset};
use crate::rng::SplitMix64;
use crate::splat::{GaussianCloud, logit, rgb_to_sh_dc};

/// One weather Gaussian in activated form.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WeatherSplat {
    /// Scene-space centre.
    pub position: Vec3,
    /// Natural-log standard deviations, scene units.
    pub log_scale: Vec3,
    /// Orientation.
    pub rotation: Quat,
    /// Opacity in [0, 1] (warm-up included).
    pub opacity: f32,
    /// Linear RGB in [0, 1].
    pub color: Vec3,
}

/// A moving particle of a frame, as the simulation gives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActiveParticle {
    /// Emission-order id.
    pub id: u32,
    /// Scene-space position.
    pub position: Vec3,
    /// Orientation.
    pub rotation: Quat,
}

/// Which particle a drawn weather Gaussian shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeatherSource {
    /// Active particle `i` of the frame.
    Active(usize),
    /// Clone `k` of active particle `i`.
    Clone(usize, u32),
    /// Collided particle `j` (in landing order).
    Collided(usize),
}

/// The particles of one frame and everything their look depends on.
#[derive(Debug, Clone, Copy)]
pub struct FrameParticles<'a> {
    /// The effect.
    pub preset: &'a EffectPreset,
    /// Frame index.
    pub frame: u32,
    /// Key of the clone offsets ([`clone_key`] of the run's seed).
    pub clone_key: u64,
    /// Moving particles.
    pub active: &'a [ActiveParticle],
    /// Every collided Gaussian so far, oldest first.
    pub collided: &'a [WeatherSplat],
}

impl FrameParticles<'_> {
    /// The warm-up factor of the frame.
    pub fn ramp(&self) -> f32 {
        warmup_ramp(self.preset.appearance.active.warmup_frames, self.frame)
    }

    /// The drawing order: the active particles (when their warmed-up opacity is above
    /// zero), then each one's clones (likewise), then every collided particle.
    pub fn sources(&self) -> Vec<WeatherSource> {
        let a = &self.preset.appearance;
        let ramp = self.ramp();
        let clones = a.clones.as_ref().filter(|c| c.opacity * ramp > 0.0).map_or(0, |c| c.count_per_particle);
        let (active, collided) = (self.active.len(), self.collided.len());
        let mut out = Vec::with_capacity(active * (1 + clones as usize) + collided);
        if a.active.opacity * ramp > 0.0 {
            out.extend((0..active).map(WeatherSource::Active));
        }
        for i in 0..active {
            out.extend((0..clones).map(|k| WeatherSource::Clone(i, k)));
        }
        out.extend((0..collided).map(WeatherSource::Collided));
        out
    }

    /// How the physics draws `source`.
    pub fn splat(&self, source: WeatherSource) -> WeatherSplat {
        let a = &self.preset.appearance;
        let ramp = self.ramp();
        match source {
            WeatherSource::Active(i) => {
                let p = &self.active[i];
                WeatherSplat {
                    position: p.position,
                    log_scale: a.active.scale.ln(),
                    rotation: p.rotation,
                    opacity: a.active.opacity * ramp,
                    color: a.active.color,
                }
            }
            WeatherSource::Clone(i, k) => {
                let p = &self.active[i];
                // Clone sources exist only with clone settings; without, a clone draws as its particle.
                let (offset, scale, opacity) = match &a.clones {
                    Some(c) => (clone_offset(self.clone_key, c, p.id, k), c.scale, c.opacity),
                    None => (Vec3::ZERO, a.active.scale, a.active.opacity),
                };
                WeatherSplat {
                    position: p.position + offset,
                    log_scale: scale.ln(),
                    rotation: p.rotation,
                    opacity: opacity * ramp,
                    color: a.active.color,
                }
            }
            WeatherSource::Collided(j) => self.collided[j],
        }
    }

    /// The frame's weather Gaussians as the physics draws them.
    pub fn gaussians(&self) -> GaussianCloud {
        let sources = self.sources();
        let n = sources.len();
        encode_splats(sources.into_iter().map(|s| self.splat(s)), n)
    }
}

/// The key of the clone-offset streams of a run with `seed`.
pub fn clone_key(seed: u64) -> u64 {
    SplitMix64::new(seed).next_u64()
}

/// Scene-space offset of clone `k` of particle `id`: `U(offset_min, offset_max)` per axis from
/// a stream keyed by (`key`, id, k), so a clone travels rigidly with its particle.
pub fn clone_offset(key: u64, settings: &CloneSettings, id: u32, k: u32) -> Vec3 {
    let mut rng = SplitMix64::new(key ^ (u64::from(id) << 32 | u64::from(k)));
    Vec3::new(
        rng.range_f32(settings.offset_min, settings.offset_max),
        rng.range_f32(settings.offset_min, settings.offset_max),
        rng.range_f32(settings.offset_min, settings.offset_max),
    )
}

/// The opacity factor `min(1, frame / warmup)` (1 when `warmup` is 0).
pub fn warmup_ramp(warmup: u32, frame: u32) -> f32 {
    match warmup {
        0 => 1.0,
        w => (frame as f32 / w as f32).min(1.0),
    }
}

/// Encodes splats as an SH-degree-0 cloud (see the module notes).
pub fn encode_splats(splats: impl IntoIterator<Item = WeatherSplat>, capacity: usize) -> GaussianCloud {
    let mut cloud = GaussianCloud::with_capacity(0, capacity);
    for s in splats {
        cloud.positions.push(s.position);
        cloud.log_scales.push(s.log_scale);
        cloud.rotations.push(s.rotation);
        cloud.opacity_logits.push(logit(s.opacity));
        cloud.sh_dc.push(rgb_to_sh_dc(s.color));
    }
    cloud
}
