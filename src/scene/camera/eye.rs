//! The view of a scene that has no training cameras: an orbit *inside* the scene at eye
//! height, looking at its middle — where a visitor (or the capture's photographer) stands,
//! not a satellite outside the simulation box.
//!
//! From the scene points in the simulation box ([`SimFrame`]), robust bounds are taken
//! between the [`BOUNDS_QUANTILE`] and 1 − [`BOUNDS_QUANTILE`] quantiles per axis (floaters do
//! not count). With `H` the scene's height above the ground and `hx`, `hz` its horizontal
//! half-extents, the eye circles the bounds' vertical centre line at radius
//! [`RADIUS_FRACTION`]·min(hx, hz), at height max([`EYE_HEIGHT_FRACTION`]·H,
//! [`MIN_EYE_HEIGHT_FRACTION`]·max(hx, hz)) above the ground, looking at the centre line at
//! [`TARGET_HEIGHT_FRACTION`]·H. The arc starts where its eyes are clearest of the scene: of
//! 72 start angles, the one whose arc (sampled every 5°) has the fewest *blocking* scene points
//! at any eye — points within [`CLEARANCE_FRACTION`]·max(hx, hz) of it (it would pass through
//! a tree), or in the cone of half-angle [`OUTWARD_CONE_DEG`] behind it, out to max(hx, hz)
//! (it stands inside something), or within [`SIGHT_RADIUS_FRACTION`]·max(hx, hz) of the first
//! [`SIGHT_FRACTION`] of its line of sight to the target (something hides the middle of the
//! scene from it: an object capture's bounds are the object's, and an eye inside them stares
//! at the statue's side from a hand's width). When every arc at that radius is blocked, the orbit
//! widens ([`RADIUS_STEPS`], in max(hx, hz)) until one is clear: an object capture is then
//! seen from a ring around it, as it was shot, looking at its middle (half its height).
//! The near plane scales with the scene ([`NEAR_FRACTION`] of its longest extent), so flakes
//! right at the lens are not drawn as blots over the view.

use glam::Vec3;

use super::Camera;
use super::path::look_at_any;
use crate::scene::frame::SimFrame;

/// Quantile of the robust bounds on each side.
pub const BOUNDS_QUANTILE: f32 = 0.02;
/// Eye height, as a fraction of the scene's height: the middle of what stands on the ground
/// (1.65 m on the demo scene, whose tree is 3.3 m tall).
pub const EYE_HEIGHT_FRACTION: f32 = 0.5;
/// Lowest eye height, as a fraction of the larger horizontal half-extent (a flat scene is
/// still seen from above its ground).
pub const MIN_EYE_HEIGHT_FRACTION: f32 = 0.3;
/// Height of the point looked at, as a fraction of the scene's height (slightly below the
/// eye: the view tilts down onto the ground where the weather settles).
pub const TARGET_HEIGHT_FRACTION: f32 = 0.35;
/// Orbit radius, as a fraction of the smaller horizontal half-extent: inside the scene.
pub const RADIUS_FRACTION: f32 = 0.9;
/// An eye with scene points closer than this fraction of the larger half-extent is inside
/// geometry.
pub const CLEARANCE_FRACTION: f32 = 0.15;
/// Half-angle of the cone behind an eye that must be empty, degrees.
pub const OUTWARD_CONE_DEG: f32 = 25.0;
/// Part of the line of sight, from the eye, that must be free of the scene.
pub const SIGHT_FRACTION: f32 = 0.8;
/// Radius of the free cylinder around the line of sight, in units of the larger half-extent.
pub const SIGHT_RADIUS_FRACTION: f32 = 0.05;
/// Wider orbits tried when the first is blocked, in units of the larger half-extent.
pub const RADIUS_STEPS: [f32; 4] = [1.3, 1.8, 2.5, 3.5];
/// Blocking points (of the sampled ones) an arc may have and still count as clear.
const CLEAR_POINTS: usize = 2;
/// Near plane, as a fraction of the scene's longest horizontal extent.
pub const NEAR_FRACTION: f32 = 0.05;
/// Vertical field of view, radians (55°: a walking view, wider than the 50° outside orbit).
pub const EYE_FOV_Y: f32 = 55.0 * std::f32::consts::PI / 180.0;
/// Start angles tried, and the arc's sampling step, degrees.
const ANGLE_STEP_DEG: f32 = 5.0;
/// Scene points tested for clearance at most (every k-th point beyond).
const CLEARANCE_SAMPLE: usize = 20_000;

/// An orbit inside a scene (see the module notes), in box coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EyeOrbit {
    frame: SimFrame,
    /// Centre line of the orbit (x, z), box units.
    centre: (f32, f32),
    /// Radius, box units.
    pub radius: f32,
    /// Eye height, box units (absolute y in the box).
    pub eye_y: f32,
    /// Height looked at, box units.
    pub target_y: f32,
    /// Start angle, radians about +y from +x.
    pub start: f32,
    /// Near plane, scene units.
    pub near: f32,
}

impl EyeOrbit {
    /// The orbit for scene points `points` (scene space) placed in the box by `frame`, for an
    /// arc of `degrees`; `None` when fewer than 3 points are finite.
    pub fn new(points: &[Vec3], frame: &SimFrame, degrees: f32) -> Option<Self> {
        let sim: Vec<Vec3> = points.iter().filter(|p| p.is_finite()).map(|&p| frame.to_sim(p)).collect();
        if sim.len() < 3 {
            return None;
        }
        let q = |axis: usize| {
            let mut v: Vec<f32> = sim.iter().map(|p| p[axis]).collect();
            v.sort_by(f32::total_cmp);
            let at = |f: f32| v[((v.len() - 1) as f32 * f).round() as usize];
            (at(BOUNDS_QUANTILE), at(1.0 - BOUNDS_QUANTILE))
        };
        let ((x0, x1), (_, y1), (z0, z1)) = (q(0), q(1), q(2));
        let ground = frame.ground_height();
        let height = (y1.max(ground) - ground).max(1e-6);
        let (hx, hz) = (0.5 * (x1 - x0), 0.5 * (z1 - z0));
        let extent = hx.max(hz).max(1e-4);
        let eye_y = ground + (EYE_HEIGHT_FRACTION * height).max(MIN_EYE_HEIGHT_FRACTION * extent);
        let target_y = ground + TARGET_HEIGHT_FRACTION * height;
        let centre = (0.5 * (x0 + x1), 0.5 * (z0 + z1));
        let near = frame.length_to_scene(NEAR_FRACTION * 2.0 * extent);
        let step = sim.len().div_ceil(CLEARANCE_SAMPLE).max(1);
        let sample: Vec<Vec3> = sim.iter().step_by(step).copied().collect();
        let radii = std::iter::once((RADIUS_FRACTION * hx.min(hz)).max(1e-4)).chain(RADIUS_STEPS.map(|k| k * extent));
        let mut best: Option<(usize, Self)> = None;
        for radius in radii {
            // Seen from outside, an object is framed at its middle.
            let target_y = if radius > hx.min(hz) { ground + 0.5 * height } else { target_y };
            let mut orbit = Self { frame: *frame, centre, radius, eye_y, target_y, start: 0.0, near };
            let (start, blocked) = orbit.clearest_start(&sample, degrees, extent);
            orbit.start = start;
            if best.as_ref().is_none_or(|(b, _)| blocked < *b) {
                best = Some((blocked, orbit));
            }
            if blocked <= CLEAR_POINTS {
                break;
            }
        }
        best.map(|(_, orbit)| orbit)
    }

    fn eye_at(&self, angle: f32) -> Vec3 {
        Vec3::new(self.centre.0 + self.radius * angle.cos(), self.eye_y, self.centre.1 + self.radius * angle.sin())
    }

    /// The start angle whose arc of `degrees` keeps its eyes clearest of the scene, and the
    /// most points blocking one of its eyes.
    fn clearest_start(&self, sample: &[Vec3], degrees: f32, extent: f32) -> (f32, usize) {
        let clearance2 = (CLEARANCE_FRACTION * extent).powi(2);
        let sight2 = (SIGHT_RADIUS_FRACTION * extent).powi(2);
        let cone_cos = OUTWARD_CONE_DEG.to_radians().cos();
        let target = Vec3::new(self.centre.0, self.target_y, self.centre.1);
        let blocked = |angle: f32| {
            let eye = self.eye_at(angle);
            let out = Vec3::new(angle.cos(), 0.0, angle.sin());
            let sight = (target - eye) * SIGHT_FRACTION;
            let sight_len2 = sight.length_squared().max(f32::MIN_POSITIVE);
            sample
                .iter()
                .filter(|p| {
                    let d = **p - eye;
                    let r2 = d.length_squared();
                    let along = (d.dot(sight) / sight_len2).clamp(0.0, 1.0);
                    r2 < clearance2
                        || (r2 < extent * extent && d.dot(out) > cone_cos * r2.sqrt())
                        || (d - sight * along).length_squared() < sight2
                })
                .count()
        };
        let starts = (360.0 / ANGLE_STEP_DEG) as usize;
        let samples = (degrees.abs() / ANGLE_STEP_DEG).ceil() as usize + 1;
        let per_angle: Vec<usize> = (0..starts).map(|k| blocked((k as f32 * ANGLE_STEP_DEG).to_radians())).collect();
        let score = |s: usize| (0..samples).map(|j| per_angle[(s + j) % starts]).max().unwrap_or(0);
        // Ties go to the lowest angle: deterministic.
        let best = (0..starts).min_by_key(|&s| (score(s), s)).unwrap_or(0);
        ((best as f32 * ANGLE_STEP_DEG).to_radians(), score(best))
    }

    /// `count` cameras along the arc of `degrees` from the start angle.
    pub fn cameras(&self, count: usize, degrees: f32, width: u32, height: u32) -> Vec<Camera> {
        let up = self.frame.up_in_scene();
        let target = self.frame.to_scene(Vec3::new(self.centre.0, self.target_y, self.centre.1));
        (0..count)
            .map(|k| {
                let t = if count > 1 { k as f32 / (count - 1) as f32 } else { 0.0 };
                let eye = self.frame.to_scene(self.eye_at(self.start + (degrees * t).to_radians()));
                let mut camera = look_at_any(eye, target, up, width, height, EYE_FOV_Y);
                camera.near = self.near;
                camera
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Quat;

    /// A 6 × 6 ground with a 3-tall pillar at (2, 2): the orbit stays inside the ground's
    /// bounds at half the height and keeps clear of the pillar.
    #[test]
    fn the_eye_stays_inside_the_scene_and_clear_of_its_objects() {
        let mut pts = Vec::new();
        for i in 0..60 {
            for j in 0..60 {
                pts.push(Vec3::new(-3.0 + 0.1 * i as f32, 0.0, -3.0 + 0.1 * j as f32));
            }
        }
        for k in 0..3000 {
            let a = k as f32 * 0.37;
            pts.push(Vec3::new(2.0 + 0.4 * a.cos(), 3.0 * (k as f32 / 3000.0), 2.0 + 0.4 * a.sin()));
        }
        let frame = SimFrame::from_parts(Quat::IDENTITY, Vec3::ZERO, 0.125, Vec3::new(0.5, 0.05, 0.5)).expect("frame");
        let orbit = EyeOrbit::new(&pts, &frame, 60.0).expect("orbit");
        let cams = orbit.cameras(13, 60.0, 96, 64);
        for c in &cams {
            let eye = c.center();
            let r = Vec3::new(eye.x, 0.0, eye.z).length();
            // Robust half-extent ≈ 2.83 (the 2 % quantiles of [−3, 2.9]): radius ≈ 2.55.
            assert!((2.3..2.8).contains(&r), "eye {eye} at radius {r}");
            // Height ≈ 2.87 (the 98 % quantile of the pillar): the eye at half of it.
            assert!((1.3..1.55).contains(&eye.y), "eye height {}", eye.y);
            let pillar = Vec3::new(2.0, eye.y, 2.0);
            assert!(eye.distance(pillar) > 0.4 + 0.1, "eye {eye} passes through the pillar");
            assert!((0.25..0.31).contains(&c.near), "near {}", c.near);
        }
        assert!(EyeOrbit::new(&[Vec3::ZERO], &frame, 60.0).is_none());
    }

    /// An object capture — a hollow 1 × 2 × 1 box of surface points, nothing around it — is
    /// seen from a ring outside it, not from inside its walls.
    #[test]
    fn an_object_capture_is_seen_from_outside() {
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..80 {
                let (u, v) = (-0.5 + i as f32 / 39.0, 2.0 * j as f32 / 79.0);
                pts.extend([Vec3::new(u, v, -0.5), Vec3::new(u, v, 0.5), Vec3::new(-0.5, v, u), Vec3::new(0.5, v, u)]);
            }
        }
        let frame = SimFrame::from_parts(Quat::IDENTITY, Vec3::ZERO, 0.3, Vec3::new(0.5, 0.05, 0.5)).expect("frame");
        let orbit = EyeOrbit::new(&pts, &frame, 60.0).expect("orbit");
        for c in orbit.cameras(7, 60.0, 96, 64) {
            let e = c.center();
            assert!(e.x.abs().max(e.z.abs()) > 0.6, "eye {e} is inside the object");
        }
    }
}
