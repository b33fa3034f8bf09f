//! How the physics draws a frame's weather: which Gaussians (the drawing order) and what
//! each looks like, from the frame's particles and the preset. The one source of the weather's
//! look for the physics-only frames ([`super::compose::FrameComposer`]), the bake's training
//! clips and the baked playback (which refine these Gaussians, [`crate::dynamics`]).
//!
//! Per frame `t` (`frame_dt` seconds each):
//! - **active** particles at their positions, with `appearance.active`'s scale, colour and
//!   opacity, each particle varied by its own seeded draws (below), times the warm-up ramp
//!   `min(1, t / warmup_frames)` (reference snow renderer, `WARMUP_FRAMES` = 250; none when
//!   0) and the weather volume's edge fade ([`super::volume`]);
//! - each active particle's `clones.count_per_particle` **clones** at `p + U(offset_min,
//!   offset_max)` per scene axis (reference sandstorm renderer), the offsets a function of
//!   (seed, particle id, clone index) so a clone travels rigidly with its particle (the
//!   reference redraws them every frame, which makes the dust flicker);
//! - every **collided** Gaussian so far as it was shaped when it landed
//!   ([`super::collision::collided_gaussian`]), faded by the side walls.
//!
//! Gaussians with zero opacity (fallen rain, snow at frame 0 of the warm-up, particles at a
//! wall) are not drawn.
//!
//! **Per-particle draws.** From a stream keyed by (the run's look key, particle id), in a
//! fixed order so that turning one variation on never changes another:
//! - size: scale × `exp(σ z)`, z ~ N(0, 1), σ = `size_variation` (log-normal, median 1;
//!   E[ln m] = 0, sd[ln m] = σ);
//! - opacity: × U(1 − v, 1), v = `opacity_variation` (mean 1 − v/2, variance v²/12);
//! - tumbling: an axis uniform on the sphere, a speed `spin · U(0.5, 1.5)` rad/s and a start
//!   angle U(0, 2π): the rotation at frame t is `R(axis, angle0 + speed·t·frame_dt) · q`,
//!   with `q` the rotation the simulation gave the particle — the physical rotation that the
//!   neural dynamics refine ([`Look::physical_rotation`]);
//! - streaks (`streak` > 0): a particle moving at v is drawn with its local y along v and
//!   σ_y² + L²/12, L = `streak · frame_dt · |v|` — a Gaussian convolved with a box of the
//!   length it travels while the shutter is open (motion blur).
//!
//! **Encoding** (INRIA 3DGS conventions): weather Gaussians have SH degree 0 with
//! `sh_dc = RGB2SH(c) = (c − 0.5) / C0`, log scales, and opacity logits of the opacity
//! clamped into (1e-6, 1 − 1e-6) ([`logit`]).

use std::f32::consts::TAU;

use glam::{Quat, Vec3};

use super::preset::{ActiveAppearance, CloneSettings, EffectPreset};
use super::trajectory::TrajectoryHeader;
use super::volume::WeatherVolume;
use crate::rng::SplitMix64;
use crate::scene::frame::SimFrame;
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
    /// Its physical rotation ([`Look::physical_rotation`]: tumbling included).
    pub rotation: Quat,
    /// Scene-space velocity, scene units per second (read for streaks only; zero otherwise).
    pub velocity: Vec3,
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

/// Everything a run's weather look depends on that is fixed for the run.
#[derive(Debug, Clone, PartialEq)]
pub struct Look {
    /// The effect.
    pub preset: EffectPreset,
    /// Scene ↔ simulation box.
    pub frame: SimFrame,
    /// Where the weather lives (its edge fade).
    pub volume: WeatherVolume,
    /// Key of the per-particle streams ([`look_key`] of the run's seed).
    pub key: u64,
}

/// One particle's own draws (see the module notes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParticleTraits {
    /// Factor on the scale.
    pub size: f32,
    /// Factor on the opacity.
    pub opacity: f32,
    /// Unit tumbling axis.
    pub axis: Vec3,
    /// Tumbling speed, radians per second.
    pub speed: f32,
    /// Start angle, radians.
    pub phase: f32,
}

impl Look {
    /// The look of a run with `seed`.
    pub fn new(preset: &EffectPreset, frame: SimFrame, volume: WeatherVolume, seed: u64) -> Self {
        Self { preset: preset.clone(), frame, volume, key: look_key(seed) }
    }

    /// The look of a trajectory's run.
    pub fn from_header(header: &TrajectoryHeader) -> Self {
        Self::new(&header.preset, header.frame, header.volume.clone(), header.seed)
    }

    /// Particle `id`'s draws.
    pub fn traits(&self, id: u32) -> ParticleTraits {
        particle_traits(self.key, &self.preset.appearance.active, id)
    }

    /// The rotation the physics gives particle `id` at frame `t`: the simulation's `rotation`
    /// turned by the particle's tumbling (unchanged when `spin` is 0).
    pub fn physical_rotation(&self, id: u32, t: u32, rotation: Quat) -> Quat {
        let a = &self.preset.appearance.active;
        if a.spin <= 0.0 {
            return rotation;
        }
        let tr = self.traits(id);
        let angle = tr.phase + tr.speed * t as f32 * self.preset.frame_dt;
        (Quat::from_axis_angle(tr.axis, angle.rem_euclid(TAU)) * rotation).normalize()
    }

    /// The edge-fade factor of a moving particle at scene point `p`.
    pub fn fade(&self, p: Vec3) -> f32 {
        let width = self.preset.appearance.edge_fade;
        self.volume.fade(self.frame.to_sim(p), width, self.frame.ground_height())
    }

    /// The side-wall factor of a collided particle at scene point `p`.
    pub fn side_fade(&self, p: Vec3) -> f32 {
        self.volume.side_fade(self.frame.to_sim(p), self.preset.appearance.edge_fade)
    }
}

/// The particles of one frame and everything their look depends on.
#[derive(Debug, Clone, Copy)]
pub struct FrameParticles<'a> {
    /// The run's look.
    pub look: &'a Look,
    /// Frame index.
    pub t: u32,
    /// Moving particles.
    pub active: &'a [ActiveParticle],
    /// Every collided Gaussian so far, oldest first.
    pub collided: &'a [WeatherSplat],
}

impl FrameParticles<'_> {
    /// The effect.
    pub fn preset(&self) -> &EffectPreset {
        &self.look.preset
    }

    /// The warm-up factor of the frame.
    pub fn ramp(&self) -> f32 {
        warmup_ramp(self.preset().appearance.active.warmup_frames, self.t)
    }

    /// The drawing order: the active particles whose opacity is above zero (warm-up and edge
    /// fade), then each one's clones (likewise), then every collided particle.
    pub fn sources(&self) -> Vec<WeatherSource> {
        let a = &self.preset().appearance;
        let ramp = self.ramp();
        let clones = a.clones.as_ref().filter(|c| c.opacity * ramp > 0.0).map_or(0, |c| c.count_per_particle);
        let visible: Vec<usize> = if a.active.opacity * ramp > 0.0 || clones > 0 {
            (0..self.active.len()).filter(|&i| self.look.fade(self.active[i].position) > 0.0).collect()
        } else {
            Vec::new()
        };
        let collided = self.collided.len();
        let mut out = Vec::with_capacity(visible.len() * (1 + clones as usize) + collided);
        if a.active.opacity * ramp > 0.0 {
            out.extend(visible.iter().map(|&i| WeatherSource::Active(i)));
        }
        for &i in &visible {
            out.extend((0..clones).map(|k| WeatherSource::Clone(i, k)));
        }
        out.extend((0..collided).map(WeatherSource::Collided));
        out
    }

    /// How the physics draws `source`.
    pub fn splat(&self, source: WeatherSource) -> WeatherSplat {
        let a = &self.preset().appearance;
        let ramp = self.ramp();
        match source {
            WeatherSource::Active(i) => {
                let p = &self.active[i];
                let tr = self.look.traits(p.id);
                let (rotation, scale) = streaked(&a.active, self.preset().frame_dt, p, a.active.scale * tr.size);
                WeatherSplat {
                    position: p.position,
                    log_scale: scale.ln(),
                    rotation,
                    opacity: a.active.opacity * tr.opacity * ramp * self.look.fade(p.position),
                    color: a.active.color,
                }
            }
            WeatherSource::Clone(i, k) => {
                let p = &self.active[i];
                // Clone sources exist only with clone settings; without, a clone draws as its particle.
                let (offset, scale, opacity) = match &a.clones {
                    Some(c) => (clone_offset(self.look.key, c, p.id, k), c.scale, c.opacity),
                    None => (Vec3::ZERO, a.active.scale, a.active.opacity),
                };
                WeatherSplat {
                    position: p.position + offset,
                    log_scale: scale.ln(),
                    rotation: p.rotation,
                    opacity: opacity * ramp * self.look.fade(p.position),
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

/// (rotation, scale) of a moving particle drawn with base `scale`: stretched along its
/// velocity when the preset streaks (see the module notes), else its own rotation.
fn streaked(active: &ActiveAppearance, frame_dt: f32, p: &ActiveParticle, scale: Vec3) -> (Quat, Vec3) {
    let speed = p.velocity.length();
    if active.streak <= 0.0 || !(speed.is_finite() && speed > 0.0) {
        return (p.rotation, scale);
    }
    let length = active.streak * frame_dt * speed;
    let along = (scale.y * scale.y + length * length / 12.0).sqrt();
    (Quat::from_rotation_arc(Vec3::Y, p.velocity / speed), Vec3::new(scale.x, along, scale.z))
}

/// The key of the per-particle streams of a run with `seed`.
pub fn look_key(seed: u64) -> u64 {
    SplitMix64::new(seed).next_u64()
}

/// The low word of a particle's traits stream (clone streams use the clone index there,
/// at most [`u32::MAX`] − 1).
const TRAITS_STREAM: u64 = 0xFFFF_FFFF;

/// Particle `id`'s draws (see the module notes).
pub fn particle_traits(key: u64, active: &ActiveAppearance, id: u32) -> ParticleTraits {
    let mut rng = SplitMix64::new(key ^ (u64::from(id) << 32 | TRAITS_STREAM));
    let z = rng.normal_f32();
    let u_opacity = rng.next_f32();
    let cos = rng.range_f32(-1.0, 1.0);
    let azimuth = rng.range_f32(0.0, TAU);
    let u_speed = rng.next_f32();
    let phase = rng.range_f32(0.0, TAU);
    let sin = (1.0 - cos * cos).max(0.0).sqrt();
    ParticleTraits {
        size: (active.size_variation * z).exp(),
        opacity: 1.0 - active.opacity_variation * u_opacity,
        axis: Vec3::new(sin * azimuth.cos(), cos, sin * azimuth.sin()),
        speed: active.spin * (0.5 + u_speed),
        phase,
    }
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
