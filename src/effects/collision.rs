//! What happens when a weather particle stops: the per-effect freeze rules and the
//! appearance of the collided Gaussian it becomes (supplement §8.2; the authors' code §1.6
//! and §2).
//!
//! **Freeze rules.** After each frame every active particle is tested against its position
//! one frame earlier, in simulation units:
//!
//! | rule | freezes when | used by |
//! |---|---|---|
//! | `VerticalDisplacement` | \|Δy\| < threshold, or it left the box | snow, rain |
//! | `Displacement` | ‖Δx‖ < threshold, or it left the box | sand |
//! | `LeaveBoxOnly` | it left the box | fog |
//!
//! The reference applies the snow rule to every effect (`update_active_snow_particles`),
//! which freezes sand (moving sideways, Δy ≈ 0) and fog (v_y ≈ 0) in their first frame —
//! a bug we do not copy. "Left the box" is x or z outside [0, 1] or y below 0, as in the
//! reference (particles may rise above the top of the box).
//!
//! **Collided appearance.** A collided particle is snapped to the closest collision-mesh
//! point plus normal × `surface_offset` and becomes a static Gaussian with the preset's
//! collided scale, opacity and colour. Snow keeps an isotropic (or per-axis) scale; sand is
//! **flattened along the surface normal**: its rotation takes the local z axis to the
//! normal and z is scaled by `anisotropy`, so a thin layer lies on tilted surfaces too (the
//! reference leaves the rotation at identity and so always flattens world z); rain gets
//! opacity 0 and instead wets the surface (see [`super::wetness`]).

use glam::{Quat, Vec3};

use super::preset::{CollidedAppearance, EffectPreset, FreezeRule};

/// Why a particle stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FreezeReason {
    /// It stopped moving by the effect's rule: it landed on something.
    Landed,
    /// It left the simulation box.
    LeftBox,
}

/// True when a position (simulation units) is outside the box the reference keeps
/// particles in: x or z outside [0, 1], or y below 0.
pub fn left_box(p: Vec3) -> bool {
    !p.is_finite() || p.x < 0.0 || p.x > 1.0 || p.z < 0.0 || p.z > 1.0 || p.y < 0.0
}

/// Applies the freeze rule to a particle that moved from `prev` to `now` over one frame.
pub fn freeze_test(rule: FreezeRule, threshold: f32, prev: Vec3, now: Vec3) -> Option<FreezeReason> {
    if left_box(now) {
        return Some(FreezeReason::LeftBox);
    }
    let settled = match rule {
        FreezeRule::VerticalDisplacement => (now.y - prev.y).abs() < threshold,
        FreezeRule::Displacement => now.distance(prev) < threshold,
        FreezeRule::LeaveBoxOnly => false,
    };
    settled.then_some(FreezeReason::Landed)
}

/// A collided (static) weather Gaussian, in scene space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollidedGaussian {
    /// Snapped position: closest surface point + normal × offset.
    pub position: Vec3,
    /// Standard deviations along the local axes.
    pub scale: Vec3,
    /// Orientation (local z along the surface normal when flattened).
    pub rotation: Quat,
    /// Opacity in [0, 1].
    pub opacity: f32,
    /// Linear RGB.
    pub color: Vec3,
}

/// The rotation taking local +z to `normal` (shortest arc; identity for a zero normal).
pub fn align_z_to(normal: Vec3) -> Quat {
    let n = normal.normalize_or_zero();
    if n == Vec3::ZERO { Quat::IDENTITY } else { Quat::from_rotation_arc(Vec3::Z, n) }
}

/// The collided Gaussian for a particle snapped to `surface_point` with surface `normal`
/// (scene space). `scene_scale` converts the preset's lengths (scene units already, so 1.0
/// unless the caller rescales).
pub fn collided_gaussian(preset: &EffectPreset, surface_point: Vec3, normal: Vec3) -> CollidedGaussian {
    let c: &CollidedAppearance = &preset.appearance.collided;
    let n = normal.normalize_or_zero();
    let position = surface_point + n * c.surface_offset;
    let (scale, rotation) = if preset.collision.flatten {
        (c.scale * Vec3::new(1.0, 1.0, c.anisotropy), align_z_to(n))
    } else {
        (c.scale, Quat::IDENTITY)
    };
    CollidedGaussian { position, scale, rotation, opacity: c.opacity, color: c.color }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::effects::builtin_preset;

    #[test]
    fn each_effect_freezes_by_its_own_rule() {
        let t = 0.001;
        let falling = (Vec3::new(0.5, 0.5, 0.5), Vec3::new(0.5, 0.497, 0.5));
        let landed = (Vec3::new(0.5, 0.2, 0.5), Vec3::new(0.5005, 0.2, 0.5));
        let blowing = (Vec3::new(0.3, 0.5, 0.5), Vec3::new(0.304, 0.5, 0.5));
        let snow = FreezeRule::VerticalDisplacement;
        assert_eq!(freeze_test(snow, t, falling.0, falling.1), None);
        assert_eq!(freeze_test(snow, t, landed.0, landed.1), Some(FreezeReason::Landed));
        // The reference's single rule would freeze blowing sand at once; the sand rule does not.
        assert_eq!(freeze_test(snow, t, blowing.0, blowing.1), Some(FreezeReason::Landed));
        assert_eq!(freeze_test(FreezeRule::Displacement, t, blowing.0, blowing.1), None);
        assert_eq!(freeze_test(FreezeRule::Displacement, t, landed.0, landed.1), Some(FreezeReason::Landed));
        // Fog never freezes on contact, only on leaving the box.
        assert_eq!(freeze_test(FreezeRule::LeaveBoxOnly, t, landed.0, landed.0), None);
        let out = Vec3::new(1.01, 0.5, 0.5);
        assert_eq!(freeze_test(FreezeRule::LeaveBoxOnly, t, landed.0, out), Some(FreezeReason::LeftBox));
        assert_eq!(freeze_test(snow, t, landed.0, Vec3::new(0.5, -0.01, 0.5)), Some(FreezeReason::LeftBox));
        assert_eq!(freeze_test(snow, t, landed.0, Vec3::NAN), Some(FreezeReason::LeftBox));
    }

    #[test]
    fn sand_is_flattened_along_the_surface_normal_and_snow_is_not() {
        let sand = builtin_preset("sandstorm").expect("sandstorm");
        let normal = Vec3::new(1.0, 1.0, 0.0).normalize();
        let g = collided_gaussian(&sand, Vec3::ZERO, normal);
        // The thin local axis (z) points along the normal.
        assert!((g.rotation * Vec3::Z - normal).length() < 1e-6);
        assert!(g.scale.z < g.scale.x && (g.scale.z / g.scale.x - sand.appearance.collided.anisotropy).abs() < 1e-6);
        assert!((g.position - normal * sand.appearance.collided.surface_offset).length() < 1e-7);
        let snow = builtin_preset("snowfall").expect("snowfall");
        let s = collided_gaussian(&snow, Vec3::ONE, Vec3::Y);
        assert_eq!((s.rotation, s.opacity), (Quat::IDENTITY, 1.0));
        let rain = builtin_preset("rainfall").expect("rainfall");
        assert_eq!(collided_gaussian(&rain, Vec3::ONE, Vec3::Y).opacity, 0.0, "fallen rain is invisible");
    }

    #[test]
    fn align_z_handles_opposite_and_zero_normals() {
        assert!((align_z_to(-Vec3::Z) * Vec3::Z + Vec3::Z).length() < 1e-6);
        assert_eq!(align_z_to(Vec3::ZERO), Quat::IDENTITY);
    }
}
