//! Range checks of [`EffectPreset`]: every numeric field is checked, and the first problem is
//! reported with its dotted field path, the value and the allowed range.

use std::fmt;

use glam::Vec3;

use super::error::PresetError;
use super::preset::{
    AppearanceSettings, BakeSettings, CloneSettings, CollisionSettings, CoverSettings, EffectPreset, EmissionRate,
    EmitterSettings, MAX_PARTICLES_PER_BATCH, SCENE_DESCRIPTION_PLACEHOLDER, WetnessSettings,
};
use crate::sim::{MaterialKind, MaterialSpec};

/// Poisson ratio must stay below 1/2: λ = Eν/((1+ν)(1−2ν)) diverges at ν = 0.5.
const POISSON_RATIO_LIMIT: f32 = 0.5;
/// Smallest MPM grid: the quadratic B-spline stencil spans 3 cells and the solver keeps
/// 3 cells of padding per side, so below 8 cells no interior is left.
const MIN_GRID_RESOLUTION: u32 = 8;
/// Largest MPM grid: a dense 512³ grid of 4 f32 per node is already 2 GiB.
const MAX_GRID_RESOLUTION: u32 = 512;
/// Longest frame, seconds: 10 frames per second. Beyond it the per-frame freeze threshold
/// stops meaning "at rest" and one frame needs thousands of substeps.
const MAX_FRAME_DT: f32 = 0.1;
/// Largest emission density, particles / s / scene unit²: with the presets' 8 ms batches a
/// one-unit² scene then gets 8e6 particles per batch, near [`MAX_PARTICLES_PER_BATCH`].
const MAX_DENSITY: f32 = 1e9;
/// Largest per-particle size spread σ: exp(3σ) = 8100 at σ = 3, far beyond any look.
const MAX_SIZE_VARIATION: f32 = 3.0;
/// Fastest tumbling, radians per second: 1000 rad/s is 4 turns per 4 ms frame, beyond which
/// the rotation aliases at every frame rate.
const MAX_SPIN: f32 = 1000.0;
/// Longest streak exposure, frames: a streak over 100 frames is a line across the box.
const MAX_STREAK_FRAMES: f32 = 100.0;
/// Widest edge fade, box units: half the box.
const MAX_EDGE_FADE: f32 = 0.5;
/// Largest emission speed per axis, simulation units per second. The reference substep is
/// 2e-2·dx, so a particle at speed s crosses 0.02·s cells per substep whatever the grid; 25
/// units/s is a CFL number of 0.5, the usual stability limit of explicit MPM.
const MAX_EMISSION_SPEED: f32 = 25.0;
/// Most clones per moving particle: each clone adds a full copy of the moving set (250k
/// particles in the reference) to the splat count.
const MAX_CLONES_PER_PARTICLE: u32 = 8;
/// Friction angle limits, degrees: Drucker–Prager's α = √(2/3)·2 sinφ/(3 − sinφ) needs
/// 0 < φ < 90° to describe a frictional, non-degenerate cone.
const MAX_FRICTION_ANGLE_DEG: f32 = 90.0;

/// An interval of allowed values, printed as the user reads it ("in [0, 0.5)", "> 0").
#[derive(Debug, Clone, Copy)]
struct Allowed {
    lo: f32,
    lo_open: bool,
    hi: f32,
    hi_open: bool,
}

impl Allowed {
    const fn new(lo: f32, lo_open: bool, hi: f32, hi_open: bool) -> Self {
        Self { lo, lo_open, hi, hi_open }
    }
    /// [lo, hi]
    const fn closed(lo: f32, hi: f32) -> Self {
        Self::new(lo, false, hi, false)
    }
    /// (lo, hi)
    const fn open(lo: f32, hi: f32) -> Self {
        Self::new(lo, true, hi, true)
    }
    /// Finite and > 0.
    const POSITIVE: Self = Self::new(0.0, true, f32::INFINITY, true);
    /// Finite and ≥ 0.
    const NON_NEGATIVE: Self = Self::new(0.0, false, f32::INFINITY, true);
    /// Any finite number.
    const FINITE: Self = Self::new(f32::NEG_INFINITY, true, f32::INFINITY, true);
    /// [0, 1]: opacities, colour channels, fractions.
    const UNIT: Self = Self::closed(0.0, 1.0);

    fn contains(&self, v: f32) -> bool {
        // NaN fails every comparison; infinities fail the finiteness test.
        v.is_finite()
            && (if self.lo_open { v > self.lo } else { v >= self.lo })
            && (if self.hi_open { v < self.hi } else { v <= self.hi })
    }
}

impl fmt::Display for Allowed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.lo.is_finite(), self.hi.is_finite()) {
            (false, false) => f.write_str("a finite number"),
            (true, false) => write!(f, "finite and {} {}", if self.lo_open { ">" } else { "≥" }, self.lo),
            (false, true) => write!(f, "{} {}", if self.hi_open { "<" } else { "≤" }, self.hi),
            (true, true) => write!(
                f,
                "in {}{}, {}{}",
                if self.lo_open { "(" } else { "[" },
                self.lo,
                self.hi,
                if self.hi_open { ")" } else { "]" }
            ),
        }
    }
}

/// Reports problems against one source name.
struct Checker<'a> {
    source: &'a str,
}

type Check = Result<(), PresetError>;

impl Checker<'_> {
    fn out_of_range(&self, field: &str, value: impl fmt::Display, allowed: impl fmt::Display) -> PresetError {
        PresetError::OutOfRange {
            source_name: self.source.to_owned(),
            field: field.to_owned(),
            value: value.to_string(),
            allowed: allowed.to_string(),
        }
    }

    fn invalid(&self, field: &str, problem: impl Into<String>) -> PresetError {
        PresetError::Invalid { source_name: self.source.to_owned(), field: field.to_owned(), problem: problem.into() }
    }

    fn float(&self, field: &str, value: f32, allowed: Allowed) -> Check {
        if allowed.contains(value) { Ok(()) } else { Err(self.out_of_range(field, value, allowed)) }
    }

    /// Checks each component, reported as `field.x`, `field.y`, `field.z`.
    fn vec3(&self, field: &str, value: Vec3, allowed: Allowed) -> Check {
        for (axis, v) in ["x", "y", "z"].into_iter().zip(value.to_array()) {
            self.float(&format!("{field}.{axis}"), v, allowed)?;
        }
        Ok(())
    }

    fn int(&self, field: &str, value: u32, lo: u32, hi: u32) -> Check {
        if (lo..=hi).contains(&value) {
            Ok(())
        } else if hi == u32::MAX {
            Err(self.out_of_range(field, value, format_args!("≥ {lo}")))
        } else {
            Err(self.out_of_range(field, value, format_args!("in [{lo}, {hi}]")))
        }
    }

    fn preset(&self, p: &EffectPreset) -> Check {
        if p.name.trim().is_empty() {
            return Err(self.invalid("name", "must not be empty"));
        }
        self.material(&p.material)?;
        self.emitter(&p.emitter)?;
        self.vec3("gravity", p.gravity, Allowed::FINITE)?;
        self.int("grid_resolution", p.grid_resolution, MIN_GRID_RESOLUTION, MAX_GRID_RESOLUTION)?;
        self.int("frames", p.frames, 1, u32::MAX)?;
        self.float("frame_dt", p.frame_dt, Allowed::new(0.0, true, MAX_FRAME_DT, false))?;
        self.float("freeze.threshold", p.freeze.threshold, Allowed::open(0.0, 1.0))?;
        self.appearance(&p.appearance)?;
        self.collision(&p.collision)?;
        self.bake(&p.bake)
    }

    fn material(&self, m: &MaterialSpec) -> Check {
        if m.kind == MaterialKind::Stationary {
            let why = "a preset emits Snow, Water or Sand; Stationary is the scene's own material";
            return Err(self.invalid("material.kind", why));
        }
        self.float("material.youngs_modulus_scale", m.youngs_modulus_scale, Allowed::POSITIVE)?;
        self.float("material.poisson_ratio", m.poisson_ratio, Allowed::new(0.0, false, POISSON_RATIO_LIMIT, true))?;
        self.float("material.density", m.density, Allowed::POSITIVE)?;
        self.float("material.hardening", m.hardening, Allowed::NON_NEGATIVE)?;
        self.float("material.critical_compression", m.critical_compression, Allowed::open(0.0, 1.0))?;
        self.float("material.critical_stretch", m.critical_stretch, Allowed::open(0.0, 1.0))?;
        self.float("material.friction_angle_deg", m.friction_angle_deg, Allowed::open(0.0, MAX_FRICTION_ANGLE_DEG))
    }

    fn emitter(&self, e: &EmitterSettings) -> Check {
        self.vec3("emitter.region.min", e.region.min, Allowed::UNIT)?;
        self.vec3("emitter.region.max", e.region.max, Allowed::UNIT)?;
        for (axis, (lo, hi)) in
            ["x", "y", "z"].into_iter().zip(e.region.min.to_array().into_iter().zip(e.region.max.to_array()))
        {
            if lo >= hi {
                return Err(
                    self.invalid("emitter.region", format!("min.{axis} = {lo} must be less than max.{axis} = {hi}"))
                );
            }
        }
        match e.rate {
            EmissionRate::PerBatch(n) => self.int("emitter.rate.PerBatch", n, 1, MAX_PARTICLES_PER_BATCH)?,
            EmissionRate::Density(d) => {
                self.float("emitter.rate.Density", d, Allowed::new(0.0, true, MAX_DENSITY, false))?
            }
        }
        self.int("emitter.interval_frames", e.interval_frames, 1, u32::MAX)?;
        self.vec3("emitter.initial_velocity", e.initial_velocity, Allowed::FINITE)?;
        self.vec3("emitter.velocity_variation", e.velocity_variation, Allowed::NON_NEGATIVE)?;
        let fastest = e.initial_velocity.abs() + e.velocity_variation;
        for (axis, speed) in ["x", "y", "z"].into_iter().zip(fastest.to_array()) {
            if speed > MAX_EMISSION_SPEED {
                return Err(self.invalid(
                    &format!("emitter.initial_velocity.{axis}"),
                    format!(
                        "|initial_velocity.{axis}| + velocity_variation.{axis} = {speed} units/s must be ≤ \
                         {MAX_EMISSION_SPEED} (CFL 0.5 at the solver's substep of 2e-2·dx)"
                    ),
                ));
            }
        }
        Ok(())
    }

    fn appearance(&self, a: &AppearanceSettings) -> Check {
        self.vec3("appearance.active.scale", a.active.scale, Allowed::POSITIVE)?;
        self.float("appearance.active.opacity", a.active.opacity, Allowed::UNIT)?;
        self.vec3("appearance.active.color", a.active.color, Allowed::UNIT)?;
        self.float(
            "appearance.active.size_variation",
            a.active.size_variation,
            Allowed::closed(0.0, MAX_SIZE_VARIATION),
        )?;
        self.float("appearance.active.opacity_variation", a.active.opacity_variation, Allowed::UNIT)?;
        self.float("appearance.active.spin", a.active.spin, Allowed::closed(0.0, MAX_SPIN))?;
        self.float("appearance.active.streak", a.active.streak, Allowed::closed(0.0, MAX_STREAK_FRAMES))?;
        self.float("appearance.edge_fade", a.edge_fade, Allowed::closed(0.0, MAX_EDGE_FADE))?;
        self.vec3("appearance.collided.scale", a.collided.scale, Allowed::POSITIVE)?;
        self.float("appearance.collided.opacity", a.collided.opacity, Allowed::UNIT)?;
        self.vec3("appearance.collided.color", a.collided.color, Allowed::UNIT)?;
        self.float("appearance.collided.surface_offset", a.collided.surface_offset, Allowed::NON_NEGATIVE)?;
        self.float("appearance.collided.anisotropy", a.collided.anisotropy, Allowed::new(0.0, true, 1.0, false))?;
        match &a.clones {
            Some(clones) => self.clones(clones),
            None => Ok(()),
        }
    }

    fn clones(&self, c: &CloneSettings) -> Check {
        self.int("appearance.clones.count_per_particle", c.count_per_particle, 1, MAX_CLONES_PER_PARTICLE)?;
        self.float("appearance.clones.offset_min", c.offset_min, Allowed::NON_NEGATIVE)?;
        self.float("appearance.clones.offset_max", c.offset_max, Allowed::NON_NEGATIVE)?;
        if c.offset_max < c.offset_min {
            return Err(self.invalid(
                "appearance.clones.offset_max",
                format!("{} must be ≥ offset_min = {}", c.offset_max, c.offset_min),
            ));
        }
        self.vec3("appearance.clones.scale", c.scale, Allowed::POSITIVE)?;
        self.float("appearance.clones.opacity", c.opacity, Allowed::UNIT)
    }

    fn collision(&self, c: &CollisionSettings) -> Check {
        if let Some(wetness) = &c.wetness {
            self.wetness(wetness)?;
        }
        match &c.cover {
            Some(cover) => self.cover(cover),
            None => Ok(()),
        }
    }

    fn cover(&self, c: &CoverSettings) -> Check {
        self.int("collision.cover.resolution", c.resolution, 1, MAX_GRID_RESOLUTION)?;
        self.int("collision.cover.kernel_radius", c.kernel_radius, 0, c.resolution.saturating_sub(1) / 2)?;
        self.float("collision.cover.full_seconds", c.full_seconds, Allowed::POSITIVE)?;
        self.float("collision.cover.melt_rate", c.melt_rate, Allowed::new(0.0, true, 1.0, false))?;
        self.int("collision.cover.melt_interval_frames", c.melt_interval_frames, 1, u32::MAX)?;
        self.vec3("collision.cover.color", c.color, Allowed::UNIT)?;
        self.float("collision.cover.strength", c.strength, Allowed::UNIT)?;
        self.float("collision.cover.facing", c.facing, Allowed::new(0.0, false, 1.0, true))
    }

    fn wetness(&self, w: &WetnessSettings) -> Check {
        self.int("collision.wetness.resolution", w.resolution, 1, MAX_GRID_RESOLUTION)?;
        self.float("collision.wetness.deposit", w.deposit, Allowed::POSITIVE)?;
        // A kernel wider than the grid would spread each drop over the whole grid.
        let widest = w.resolution.saturating_sub(1) / 2;
        self.int("collision.wetness.kernel_radius", w.kernel_radius, 0, widest)?;
        self.float("collision.wetness.decay_rate", w.decay_rate, Allowed::new(0.0, true, 1.0, false))?;
        self.int("collision.wetness.decay_interval_frames", w.decay_interval_frames, 1, u32::MAX)?;
        self.float("collision.wetness.darkening", w.darkening, Allowed::UNIT)
    }

    fn bake(&self, b: &BakeSettings) -> Check {
        if !b.prompt_template.contains(SCENE_DESCRIPTION_PLACEHOLDER) {
            return Err(self.invalid(
                "bake.prompt_template",
                format!("must contain the placeholder `{SCENE_DESCRIPTION_PLACEHOLDER}`"),
            ));
        }
        let r = &b.regularisation;
        let weights = [
            ("position", r.position),
            ("velocity", r.velocity),
            ("rotation", r.rotation),
            ("active_opacity", r.active_opacity),
            ("active_scale", r.active_scale),
            ("active_color", r.active_color),
            ("collided_opacity", r.collided_opacity),
            ("collided_scale", r.collided_scale),
            ("collided_color", r.collided_color),
        ];
        for (name, weight) in weights {
            self.float(&format!("bake.regularisation.{name}"), weight, Allowed::NON_NEGATIVE)?;
        }
        Ok(())
    }
}

/// Checks every field of `preset`; errors name `source` as their origin.
pub(crate) fn validate_preset(preset: &EffectPreset, source: &str) -> Result<(), PresetError> {
    Checker { source }.preset(preset)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn allowed_ranges_print_as_intervals() {
        assert_eq!(Allowed::new(0.0, false, 0.5, true).to_string(), "in [0, 0.5)");
        assert_eq!(Allowed::open(0.0, 90.0).to_string(), "in (0, 90)");
        assert_eq!(Allowed::POSITIVE.to_string(), "finite and > 0");
        assert_eq!(Allowed::NON_NEGATIVE.to_string(), "finite and ≥ 0");
        assert_eq!(Allowed::FINITE.to_string(), "a finite number");
    }

    #[test]
    fn non_finite_values_are_outside_every_range() {
        for allowed in [Allowed::FINITE, Allowed::POSITIVE, Allowed::UNIT] {
            assert!(!allowed.contains(f32::NAN));
            assert!(!allowed.contains(f32::INFINITY));
            assert!(!allowed.contains(f32::NEG_INFINITY));
        }
    }

    #[test]
    fn interval_ends_respect_openness() {
        let nu = Allowed::new(0.0, false, POISSON_RATIO_LIMIT, true);
        assert!(nu.contains(0.0));
        assert!(nu.contains(0.499));
        assert!(!nu.contains(0.5));
        assert!(!Allowed::POSITIVE.contains(0.0));
    }

    #[test]
    fn cfl_speed_limit_matches_half_a_cell_per_substep() {
        // Substep 2e-2·dx: a speed s crosses 0.02·s cells per substep.
        const SUBSTEP_IN_CELL_TIMES: f32 = 2e-2;
        assert!((MAX_EMISSION_SPEED * SUBSTEP_IN_CELL_TIMES - 0.5).abs() < 1e-6);
    }
}
