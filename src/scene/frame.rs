//! `SimFrame`: the similarity transform between scene space and the unit simulation box.
//!
//! `p_sim = s · R · (p − o) + t`, where
//! - `R` rotates the ground normal to +y (the shortest arc),
//! - `o` is a point on the ground plane (the centroid of its inliers),
//! - `s = (1 − 2m) / L` is **uniform**: `L` is the longest side of the ground-aligned bounds of
//!   the chosen points, the ground (aligned y = 0) included — as the reference (§1.2) does with
//!   m = 0; our default margin m = [`SIDE_MARGIN`] leaves room around the scene's sides,
//! - `t` centres the bounds on x = z = 0.5 and puts the ground at `ground_height`
//!   ([`GROUND_HEIGHT`] by default),
//! - and, unlike the reference, `s` is reduced for tall scenes so their top stays at
//!   [`SCENE_TOP`] (0.75), below the emission band of falling weather (y 0.80–0.95).
//!
//! **Not copied from the reference:** after the uniform scale, simulate.py stretches y alone
//! so the scene spans y ∈ [0, 1]. That non-uniform stretch makes the simulation anisotropic
//! in scene terms — gravity, particle densities, the CFL bound and the elastic response
//! differ between the vertical and the horizontal — and the stretched scene no longer
//! matches the collision mesh's true shape. Here the transform is a similarity, so physics
//! in the box is physics in the scene, uniformly rescaled. The price: a scene taller than it
//! is wide is shrunk until its top is at `scene_top`.
//!
//! **A margin at the sides.** The reference maps the longest side onto the whole box, so its
//! emission band (x, z ∈ [0.05, 0.95]) stops short of the scene's own edges and the walls of
//! the box cut through the view. With m = 0.1 the scene spans [0.1, 0.9] on its longest side:
//! weather falls over all of it and beyond, and fades out in the margin
//! ([`crate::effects::volume`]). The price is resolution: the scene's longest side covers 80 %
//! of the grid's cells (51 of 64).
//!
//! **Centring on the bounds, not the mean.** The reference centres x and z on the mean of
//! the points, so a lopsided scene pokes outside [0, 1] and its Gaussians there are collided
//! or dropped at once. Centring the bounds' midpoint on 0.5 guarantees the chosen points lie
//! in [0, 1] in x and z (their extent is at most `L`).
//!
//! The inverse is exact up to f32 rounding: the transform is evaluated in f64 with an
//! orthonormal matrix built from the normalised quaternion, and `to_scene` uses its
//! transpose. Points, displacement vectors (velocities), unit directions (normals), lengths
//! and orientations (quaternions) each have a pair of maps.

use glam::{DMat3, DQuat, DVec3, Quat, Vec3};
use serde::{Deserialize, Serialize};

use super::ground::{GroundPlane, SceneError};
use crate::splat::{Aabb, GaussianCloud};

/// Height of the ground plane in the simulation box (the reference's `GROUND_Y` = 0.05).
/// It sits just above the solver's open-box wall layer, 3 cells = 0.047 at the default 64³
/// grid, so particles resting on the ground are never inside the wall layer and their
/// quadratic B-spline stencil stays inside the grid.
pub const GROUND_HEIGHT: f32 = 0.05;
/// Where the scene's bounds are centred in x and z: the middle of the unit box.
pub const BOX_CENTER: f32 = 0.5;
/// Box units left free on each side of the scene's longest horizontal extent, so weather is
/// emitted beyond the scene's edges and fades out before the walls (the presets emit in
/// x, z ∈ [0.05, 0.95] and fade over 0.05: the scene, in [0.1, 0.9], sees full weather).
pub const SIDE_MARGIN: f32 = 0.1;
/// How far a stored quaternion's norm may be from 1 and still be a rotation (f32 rounding
/// of a normalised quaternion stays within ~1e-7; 1e-3 tolerates files written by others).
const UNIT_TOLERANCE: f32 = 1e-3;

/// Highest point of the scene in the box by default: the presets' top emission band starts at
/// y = 0.80, so a scene whose top stays at or below 0.75 has weather falling onto it from
/// above rather than spawning inside it (the reference normalises tall scenes into the
/// band, noted as a flaw in its own notes).
pub const SCENE_TOP: f32 = 0.75;

/// How to place the scene in the simulation box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimFrameOptions {
    /// Height of the ground plane in the box, simulation units, in [0, 1).
    pub ground_height: f32,
    /// The scene's top must not rise above this height: the uniform scale is reduced (never
    /// increased) until `ground_height + s·height ≤ scene_top`. In (ground_height, 1 + ground_height].
    pub scene_top: f32,
    /// Only points strictly inside this scene-space box count (the reference uses the
    /// collision mesh's bounds); `None`: all finite points.
    pub region: Option<Aabb>,
    /// Box units kept free on each side of the longest horizontal extent, in [0, 0.5): the
    /// longest side maps to `1 − 2·side_margin` (the reference: 0).
    pub side_margin: f32,
}

impl Default for SimFrameOptions {
    fn default() -> Self {
        Self { ground_height: GROUND_HEIGHT, scene_top: SCENE_TOP, region: None, side_margin: SIDE_MARGIN }
    }
}

/// The four numbers of a `SimFrame` as stored (serde form).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct SimFrameParts {
    rotation: Quat,
    origin: Vec3,
    scale: f32,
    translation: Vec3,
}

/// The similarity transform scene ↔ simulation box (see the module notes).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "SimFrameParts", into = "SimFrameParts")]
pub struct SimFrame {
    parts: SimFrameParts,
    r: DMat3,
    o: DVec3,
    s: f64,
    t: DVec3,
}

impl TryFrom<SimFrameParts> for SimFrame {
    type Error = SceneError;

    fn try_from(p: SimFrameParts) -> Result<Self, SceneError> {
        SimFrame::from_parts(p.rotation, p.origin, p.scale, p.translation)
    }
}

impl From<SimFrame> for SimFrameParts {
    fn from(f: SimFrame) -> Self {
        f.parts
    }
}

fn invalid(field: &'static str, value: impl std::fmt::Debug, expected: &'static str) -> SceneError {
    SceneError::InvalidFrame { field, value: format!("{value:?}"), expected }
}

impl SimFrame {
    /// The frame that fits `points` (scene space) above `ground` in the unit box.
    pub fn from_scene(points: &[Vec3], ground: &GroundPlane, opts: &SimFrameOptions) -> Result<Self, SceneError> {
        let h = opts.ground_height;
        if !(0.0..1.0).contains(&h) {
            return Err(SceneError::InvalidOption { field: "ground_height", value: h.to_string(), expected: "[0, 1)" });
        }
        let normal = ground.normal.as_dvec3().normalize_or_zero();
        if normal == DVec3::ZERO || !normal.is_finite() || !ground.point.is_finite() {
            return Err(invalid("ground.normal", ground.normal, "a finite non-zero vector"));
        }
        let rotation = DQuat::from_rotation_arc(normal, DVec3::Y);
        let r = DMat3::from_quat(rotation);
        let o = ground.point.as_dvec3();
        let inside = |p: &&Vec3| p.is_finite() && opts.region.is_none_or(|b| strictly_inside(&b, **p));
        let (lo, hi) = points
            .iter()
            .filter(inside)
            .map(|p| r * (p.as_dvec3() - o))
            .fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), q| (lo.min(q), hi.max(q)));
        if !lo.is_finite() {
            return Err(SceneError::EmptyRegion { total: points.len() });
        }
        // The ground (aligned y = 0) is part of the bounds, as in the reference.
        let (lo, hi) = (DVec3::new(lo.x, lo.y.min(0.0), lo.z), DVec3::new(hi.x, hi.y.max(0.0), hi.z));
        let longest = (hi - lo).max_element();
        if !(longest.is_finite() && longest > 0.0) {
            return Err(invalid("longest side", longest, "finite and positive: the points span a region"));
        }
        let m = opts.side_margin;
        if !(0.0..0.5).contains(&m) {
            return Err(SceneError::InvalidOption { field: "side_margin", value: m.to_string(), expected: "[0, 0.5)" });
        }
        let top = f64::from(opts.scene_top) - f64::from(h);
        if !(top > 0.0 && top <= 1.0) {
            return Err(SceneError::InvalidOption {
                field: "scene_top",
                value: opts.scene_top.to_string(),
                expected: "above ground_height, at most ground_height + 1",
            });
        }
        // Uniform scale by the longest side (less the margins), reduced if needed so the top
        // stays at scene_top.
        let s = ((1.0 - 2.0 * f64::from(m)) / longest).min(top / hi.y.max(f64::MIN_POSITIVE));
        let c = 0.5 * (lo + hi);
        let centre = f64::from(BOX_CENTER);
        let t = DVec3::new(centre - s * c.x, f64::from(h), centre - s * c.z);
        Self::from_parts(rotation.as_quat(), ground.point, s as f32, t.as_vec3())
    }

    /// [`SimFrame::from_scene`] on a cloud's Gaussian centres.
    pub fn from_cloud(cloud: &GaussianCloud, ground: &GroundPlane, opts: &SimFrameOptions) -> Result<Self, SceneError> {
        Self::from_scene(&cloud.positions, ground, opts)
    }

    /// A frame from its stored numbers: `rotation` (unit quaternion, normalised here),
    /// `origin`, `scale` (> 0) and `translation`, all finite.
    pub fn from_parts(rotation: Quat, origin: Vec3, scale: f32, translation: Vec3) -> Result<Self, SceneError> {
        if !rotation.is_finite() || (rotation.length() - 1.0).abs() > UNIT_TOLERANCE {
            return Err(invalid("rotation", rotation, "a finite unit quaternion"));
        }
        if !origin.is_finite() {
            return Err(invalid("origin", origin, "finite"));
        }
        if !(scale.is_finite() && scale > 0.0) {
            return Err(invalid("scale", scale, "finite and > 0"));
        }
        if !translation.is_finite() {
            return Err(invalid("translation", translation, "finite"));
        }
        let q = rotation.as_dquat().normalize();
        let parts = SimFrameParts { rotation, origin, scale, translation };
        Ok(Self { parts, r: DMat3::from_quat(q), o: origin.as_dvec3(), s: f64::from(scale), t: translation.as_dvec3() })
    }

    /// The identity frame (scene space is simulation space).
    pub fn identity() -> Self {
        let parts = SimFrameParts { rotation: Quat::IDENTITY, origin: Vec3::ZERO, scale: 1.0, translation: Vec3::ZERO };
        Self { parts, r: DMat3::IDENTITY, o: DVec3::ZERO, s: 1.0, t: DVec3::ZERO }
    }

    /// `R`: scene → ground-aligned rotation, as stored.
    pub fn rotation(&self) -> Quat {
        self.parts.rotation
    }

    /// `o`: the scene-space point on the ground that the transform pivots about.
    pub fn origin(&self) -> Vec3 {
        self.parts.origin
    }

    /// `s`: simulation units per scene unit.
    pub fn scale(&self) -> f32 {
        self.parts.scale
    }

    /// `t`: where `o` lands in the box.
    pub fn translation(&self) -> Vec3 {
        self.parts.translation
    }

    /// Height of the ground plane in the box (`t.y`, since `o` lies on the ground).
    pub fn ground_height(&self) -> f32 {
        self.parts.translation.y
    }

    /// The scene-space up direction (the ground normal): the image of +y.
    pub fn up_in_scene(&self) -> Vec3 {
        self.direction_to_scene(Vec3::Y)
    }

    /// Scene point → simulation point.
    pub fn to_sim(&self, p: Vec3) -> Vec3 {
        (self.s * (self.r * (p.as_dvec3() - self.o)) + self.t).as_vec3()
    }

    /// Simulation point → scene point (the exact inverse of [`SimFrame::to_sim`]).
    pub fn to_scene(&self, p: Vec3) -> Vec3 {
        (self.r.transpose() * ((p.as_dvec3() - self.t) / self.s) + self.o).as_vec3()
    }

    /// Scene displacement or velocity (scene units [per second]) → simulation units.
    pub fn vector_to_sim(&self, v: Vec3) -> Vec3 {
        (self.s * (self.r * v.as_dvec3())).as_vec3()
    }

    /// Simulation displacement or velocity → scene units.
    pub fn vector_to_scene(&self, v: Vec3) -> Vec3 {
        (self.r.transpose() * v.as_dvec3() / self.s).as_vec3()
    }

    /// Scene unit direction (a normal) → simulation direction (rotation only).
    pub fn direction_to_sim(&self, d: Vec3) -> Vec3 {
        (self.r * d.as_dvec3()).as_vec3()
    }

    /// Simulation unit direction → scene direction.
    pub fn direction_to_scene(&self, d: Vec3) -> Vec3 {
        (self.r.transpose() * d.as_dvec3()).as_vec3()
    }

    /// Scene length (a Gaussian scale, an offset) → simulation units.
    pub fn length_to_sim(&self, l: f32) -> f32 {
        (self.s * f64::from(l)) as f32
    }

    /// Simulation length → scene units.
    pub fn length_to_scene(&self, l: f32) -> f32 {
        (f64::from(l) / self.s) as f32
    }

    /// A Gaussian's scene orientation → its orientation in the box (`R · q`).
    pub fn rotation_to_sim(&self, q: Quat) -> Quat {
        (self.dquat() * q.as_dquat()).as_quat()
    }

    /// A box orientation → scene orientation (`R⁻¹ · q`).
    pub fn rotation_to_scene(&self, q: Quat) -> Quat {
        (self.dquat().conjugate() * q.as_dquat()).as_quat()
    }

    fn dquat(&self) -> DQuat {
        self.parts.rotation.as_dquat().normalize()
    }
}

impl Default for SimFrame {
    fn default() -> Self {
        Self::identity()
    }
}

fn strictly_inside(b: &Aabb, p: Vec3) -> bool {
    p.cmpgt(b.min).all() && p.cmplt(b.max).all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::ground::UpSource;

    fn flat_ground(normal: Vec3, point: Vec3) -> GroundPlane {
        GroundPlane {
            normal,
            point,
            inliers: 0,
            candidates: 0,
            threshold: 0.0,
            scene_size: 1.0,
            up_source: UpSource::Bulk,
        }
    }

    #[test]
    fn box_of_two_by_one_maps_to_the_unit_box() {
        let pts = [Vec3::new(-1.0, 0.0, 0.0), Vec3::new(1.0, 1.0, 0.5)];
        let opts = SimFrameOptions { side_margin: 0.0, ..SimFrameOptions::default() };
        let frame = SimFrame::from_scene(&pts, &flat_ground(Vec3::Y, Vec3::ZERO), &opts).unwrap();
        assert_eq!(frame.scale(), 0.5);
        assert!((frame.to_sim(pts[0]) - Vec3::new(0.0, 0.05, 0.375)).length() < 1e-6);
        assert!((frame.to_sim(pts[1]) - Vec3::new(1.0, 0.55, 0.625)).length() < 1e-6);
        // The default margin: the longest side spans [0.1, 0.9].
        let frame = SimFrame::from_scene(&pts, &flat_ground(Vec3::Y, Vec3::ZERO), &SimFrameOptions::default()).unwrap();
        assert!((frame.scale() - 0.4).abs() < 1e-7);
        assert!((frame.to_sim(pts[0]) - Vec3::new(0.1, 0.05, 0.4)).length() < 1e-6);
        assert!((frame.to_sim(pts[1]) - Vec3::new(0.9, 0.45, 0.6)).length() < 1e-6);
    }

    #[test]
    fn invalid_parts_and_options_are_rejected() {
        assert!(SimFrame::from_parts(Quat::from_xyzw(0.0, 0.0, 0.0, 2.0), Vec3::ZERO, 1.0, Vec3::ZERO).is_err());
        assert!(SimFrame::from_parts(Quat::IDENTITY, Vec3::ZERO, 0.0, Vec3::ZERO).is_err());
        assert!(SimFrame::from_parts(Quat::IDENTITY, Vec3::NAN, 1.0, Vec3::ZERO).is_err());
        let g = flat_ground(Vec3::Y, Vec3::ZERO);
        let pts = [Vec3::ZERO, Vec3::ONE];
        let opts = SimFrameOptions { ground_height: 1.5, ..SimFrameOptions::default() };
        assert!(matches!(SimFrame::from_scene(&pts, &g, &opts), Err(SceneError::InvalidOption { .. })));
        let region = Some(Aabb { min: Vec3::splat(5.0), max: Vec3::splat(6.0) });
        let far = SimFrameOptions { region, ..SimFrameOptions::default() };
        assert!(matches!(SimFrame::from_scene(&pts, &g, &far), Err(SceneError::EmptyRegion { total: 2 })));
    }

    #[test]
    fn serde_round_trip_keeps_the_numbers() {
        let f =
            SimFrame::from_parts(Quat::from_rotation_x(0.3), Vec3::new(1.0, 2.0, 3.0), 0.25, Vec3::splat(0.5)).unwrap();
        let text = ron::to_string(&f).unwrap();
        let back: SimFrame = ron::from_str(&text).unwrap();
        assert_eq!(back, f);
        assert!(ron::from_str::<SimFrame>(&text.replace("scale:0.25", "scale:-1.0")).is_err(), "{text}");
    }
}
