//! Material constants of the MPM solver.
//!
//! Lamé parameters from Young's modulus `E` and Poisson's ratio `ν` (isotropic linear
//! elasticity): `μ₀ = E / (2(1 + ν))`, `λ₀ = E ν / ((1 + ν)(1 − 2ν))`. As in the paper's
//! solver (taichi_elements, `E = 1e6 · E_scale`), `E` is given as a scale of 1e6 Pa, so the
//! paper's snow "E = 0.14" is Stomakhin et al. 2013's reference snow, `E₀ = 1.4e5` Pa.
//! Sand's Drucker–Prager cone uses `α = √(2/3) · 2 sin φ / (3 − sin φ)` (Klár et al. 2016,
//! eq. 27), `φ` the friction angle.
//!
//! Every particle has volume `dx³` and mass `ρ dx³`, whatever its material (the reference code
//! does the same: `p_vol = dx³`, `p_mass = p_vol · p_rho`, independent of particles per cell),
//! so `ρ` here is the density of one particle per cell.

use serde::{Deserialize, Serialize};

use super::SimError;

/// Reference snow hardening coefficient ξ (Stomakhin et al. 2013, Table 2; taichi_elements).
pub const SNOW_HARDENING: f32 = 10.0;
/// Reference snow critical compression θc (Stomakhin et al. 2013; taichi_elements).
pub const SNOW_CRITICAL_COMPRESSION: f32 = 2.5e-2;
/// Reference snow critical stretch θs: taichi_elements' 4.5e-3 (Stomakhin 2013 uses 7.5e-3),
/// the value of the paper's pipeline.
pub const SNOW_CRITICAL_STRETCH: f32 = 4.5e-3;
/// One "E scale" unit, in pascals.
pub const PASCALS_PER_E_SCALE: f32 = 1e6;

/// Constitutive model of a material. A weather preset emits snow, water or sand; the scene's
/// particles are always [`MaterialKind::Stationary`] (reference §1.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum MaterialKind {
    /// Stomakhin et al. 2013 snow: fixed-corotated elasticity with clamped singular values and
    /// hardening (reference material id 2).
    Snow,
    /// Weakly compressible fluid: only the volume ratio `J` is kept (`F = diag(J, 1, 1)`),
    /// `μ = 0` (reference id 0).
    Water,
    /// Drucker–Prager sand with Hencky strain, Klár et al. 2016 return mapping (reference id 3).
    Sand,
    /// The scene's Gaussians: mass with zero momentum, never moved (see `StaticMass`).
    Stationary,
}

impl MaterialKind {
    /// Lower-case name for messages and listings.
    pub fn label(self) -> &'static str {
        match self {
            MaterialKind::Snow => "snow",
            MaterialKind::Water => "water",
            MaterialKind::Sand => "sand",
            MaterialKind::Stationary => "stationary",
        }
    }
}

/// A material as presets (the `material` section of a `.weather.ron`) and the solver take it;
/// [`MaterialParams`] derives the solver's constants from it.
///
/// The snow- and sand-specific constants are present in every preset, as in the reference
/// solver where they are global constants; each is read only for its own material kind, so
/// switching `kind` needs no other edit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialSpec {
    /// Constitutive model (reference configs `material_type`; fog is water).
    pub kind: MaterialKind,
    /// Young's modulus E as a scale of 1e6 Pa: E = 1e6 · this (reference `E_scale`,
    /// configs `youngs_modulus`; supplement §8.3: 0.14 snow, 0.08 rain, sand and fog).
    pub youngs_modulus_scale: f32,
    /// Poisson ratio ν ∈ [0, 0.5), dimensionless (supplement §8.3: 0.2 snow, 0.45 rain, 0.3
    /// sand and fog).
    pub poisson_ratio: f32,
    /// Rest density in kg/m³ (simulation units treated as metres). The reference gives every
    /// particle the mass `p_rho · dx³` with `p_rho = 1000`, whatever the material.
    pub density: f32,
    /// Snow hardening coefficient ξ, dimensionless: the Lamé parameters are scaled by
    /// exp(ξ(1 − Jp)) (reference solver constant 10, as Stomakhin 2013). Read only for snow.
    pub hardening: f32,
    /// Snow critical compression θc ∈ (0, 1): singular values of the elastic deformation are
    /// clamped below at 1 − θc (reference 2.5e-2). Read only for snow.
    pub critical_compression: f32,
    /// Snow critical stretch θs > 0: singular values are clamped above at 1 + θs (reference
    /// 4.5e-3, taichi_elements' value; Stomakhin 2013 uses 7.5e-3). Read only for snow.
    pub critical_stretch: f32,
    /// Drucker–Prager friction angle φ in degrees, in (0, 90) (reference hard-codes 45°,
    /// giving α = √(2/3)·2 sinφ/(3 − sinφ) ≈ 0.5036). Read only for sand.
    pub friction_angle_deg: f32,
}

impl MaterialSpec {
    /// A spec with the reference snow plasticity constants and a 45° friction angle (the
    /// reference's hard-coded sand value); set the fields of other kinds as needed.
    pub fn new(kind: MaterialKind, youngs_modulus_scale: f32, poisson_ratio: f32, density: f32) -> Self {
        Self {
            kind,
            youngs_modulus_scale,
            poisson_ratio,
            density,
            hardening: SNOW_HARDENING,
            critical_compression: SNOW_CRITICAL_COMPRESSION,
            critical_stretch: SNOW_CRITICAL_STRETCH,
            friction_angle_deg: 45.0,
        }
    }
}

/// Material constants in solver units (SI: the unit box is 1 m, E in Pa, ρ in kg/m³).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MaterialParams {
    /// Constitutive model.
    pub kind: MaterialKind,
    /// Shear modulus μ₀, Pa.
    pub mu0: f32,
    /// First Lamé parameter λ₀, Pa.
    pub lambda0: f32,
    /// Rest density ρ, kg/m³.
    pub density: f32,
    /// Snow hardening ξ.
    pub hardening: f32,
    /// Snow critical compression θc.
    pub critical_compression: f32,
    /// Snow critical stretch θs.
    pub critical_stretch: f32,
    /// Drucker–Prager α = √(2/3) · 2 sin φ / (3 − sin φ) (sand only).
    pub alpha: f32,
}

impl MaterialParams {
    /// Checks `spec` and derives the Lamé parameters and the Drucker–Prager α.
    pub fn new(spec: &MaterialSpec) -> Result<Self, SimError> {
        let bad = |field: &'static str, value: f32, expected: &'static str| {
            Err(SimError::InvalidMaterial { field, value, expected })
        };
        let nu = spec.poisson_ratio;
        if !(spec.density.is_finite() && spec.density > 0.0) {
            return bad("density", spec.density, "a positive density in kg/m³");
        }
        if spec.kind != MaterialKind::Stationary {
            let e = spec.youngs_modulus_scale;
            if !(e.is_finite() && e > 0.0) {
                return bad("youngs_modulus_scale", e, "a positive scale of 1e6 Pa");
            }
            if !(0.0..0.5).contains(&nu) {
                return bad("poisson_ratio", nu, "a ratio in [0, 0.5)");
            }
        }
        if spec.kind == MaterialKind::Snow {
            if !(spec.hardening.is_finite() && spec.hardening >= 0.0) {
                return bad("hardening", spec.hardening, "a non-negative coefficient");
            }
            if !(spec.critical_compression > 0.0 && spec.critical_compression < 1.0) {
                return bad("critical_compression", spec.critical_compression, "a value in (0, 1)");
            }
            if !(spec.critical_stretch.is_finite() && spec.critical_stretch > 0.0) {
                return bad("critical_stretch", spec.critical_stretch, "a positive value");
            }
        }
        if spec.kind == MaterialKind::Sand && !(spec.friction_angle_deg > 0.0 && spec.friction_angle_deg < 90.0) {
            return bad("friction_angle_deg", spec.friction_angle_deg, "an angle in (0°, 90°)");
        }
        let e = PASCALS_PER_E_SCALE * spec.youngs_modulus_scale;
        let (mu0, lambda0) = if spec.kind == MaterialKind::Stationary {
            (0.0, 0.0)
        } else {
            (e / (2.0 * (1.0 + nu)), e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)))
        };
        let sin_phi = spec.friction_angle_deg.to_radians().sin();
        Ok(Self {
            kind: spec.kind,
            mu0,
            lambda0,
            density: spec.density,
            hardening: spec.hardening,
            critical_compression: spec.critical_compression,
            critical_stretch: spec.critical_stretch,
            alpha: (2.0f32 / 3.0).sqrt() * 2.0 * sin_phi / (3.0 - sin_phi),
        })
    }

    /// The paper's snow: E scale 0.14, ν 0.2, ρ 1000, ξ 10, θc 2.5e-2, θs 4.5e-3.
    pub fn paper_snow() -> Self {
        Self::from_valid(MaterialSpec::new(MaterialKind::Snow, 0.14, 0.2, 1000.0))
    }

    /// The paper's rain: water with E scale 0.08, ν 0.45, ρ 1000.
    pub fn paper_rain() -> Self {
        Self::from_valid(MaterialSpec::new(MaterialKind::Water, 0.08, 0.45, 1000.0))
    }

    /// Sand with E scale 0.08, ν 0.3, ρ 1000 and friction angle `friction_angle_deg` ∈ (0, 90).
    pub fn sand(friction_angle_deg: f32) -> Result<Self, SimError> {
        Self::new(&MaterialSpec { friction_angle_deg, ..MaterialSpec::new(MaterialKind::Sand, 0.08, 0.3, 1000.0) })
    }

    /// The stationary scene material of density `density` (the reference's 1000).
    pub fn stationary(density: f32) -> Result<Self, SimError> {
        Self::new(&MaterialSpec::new(MaterialKind::Stationary, 0.0, 0.0, density))
    }

    fn from_valid(spec: MaterialSpec) -> Self {
        match Self::new(&spec) {
            Ok(p) => p,
            Err(e) => unreachable!("built-in material is valid: {e}"),
        }
    }

    /// Shear modulus used in the stress: 0 for water (and stationary), μ₀ otherwise.
    pub fn effective_mu(&self) -> f32 {
        match self.kind {
            MaterialKind::Water | MaterialKind::Stationary => 0.0,
            MaterialKind::Snow | MaterialKind::Sand => self.mu0,
        }
    }

    /// The Lamé multiplier `h` for the plastic volume ratio `jp`: `exp(ξ(1 − Jp))` for snow
    /// (Stomakhin et al. 2013, eq. 8), 1 for every other material.
    pub fn hardening_factor(&self, jp: f32) -> f32 {
        match self.kind {
            MaterialKind::Snow => (self.hardening * (1.0 - jp)).exp(),
            _ => 1.0,
        }
    }

    /// P-wave speed `c = √((λ + 2μ) h / ρ)`, m/s, the fastest elastic signal of a particle
    /// whose hardening factor is `h` (this is what the CFL bound is taken against).
    pub fn wave_speed(&self, h: f32) -> f32 {
        ((self.lambda0 + 2.0 * self.effective_mu()) * h / self.density).sqrt()
    }

    /// Initial plastic state: `Jp = 1` (volume ratio), except sand, whose `Jp` slot holds the
    /// log-volume correction of Tampubolon et al. 2017 and starts at 0.
    pub fn initial_jp(&self) -> f32 {
        match self.kind {
            MaterialKind::Sand => 0.0,
            _ => 1.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_snow_has_stomakhin_lame_parameters_and_12_5_m_per_s_wave_speed() {
        let s = MaterialParams::paper_snow();
        assert!((s.mu0 - 1.4e5 / 2.4).abs() < 1.0);
        assert!((s.lambda0 - 1.4e5 * 0.2 / (1.2 * 0.6)).abs() < 1.0);
        assert!((s.wave_speed(1.0) - 12.47).abs() < 0.01, "c = {}", s.wave_speed(1.0));
        assert!((s.hardening_factor(0.9) - 1.0f32.exp()).abs() < 1e-5);
    }

    #[test]
    fn drucker_prager_alpha_matches_the_reference_45_degrees() {
        let spec = MaterialSpec::new(MaterialKind::Sand, 0.08, 0.3, 1000.0);
        let s = MaterialParams::new(&spec).unwrap();
        assert!((s.alpha - 0.5036).abs() < 1e-3, "α = {}", s.alpha);
    }

    #[test]
    fn invalid_constants_are_rejected_with_the_field_name() {
        let spec = MaterialSpec::new(MaterialKind::Snow, 0.14, 0.5, 1000.0);
        let err = MaterialParams::new(&spec).unwrap_err();
        assert!(err.to_string().contains("poisson_ratio"), "{err}");
        assert!(MaterialParams::sand(90.0).is_err());
        assert!(MaterialParams::stationary(-1.0).is_err());
        let snow = MaterialSpec { critical_compression: 0.0, ..MaterialSpec::new(MaterialKind::Snow, 0.1, 0.2, 1.0) };
        assert!(MaterialParams::new(&snow).is_err());
    }
}
