//! Training views when a scene comes without its `cameras.json`: cameras placed the way
//! captures are shot — two rings around the scene at a walking radius, slightly above it,
//! looking at its middle — so that the bake sees the weather from where a capture's
//! training views (and a player) would.
//!
//! The rings circle the simulation box's vertical axis through its centre at a third of its
//! height (where the scene's objects are), [`RING_RADIUS`] box widths out, at
//! [`RING_ELEVATIONS_DEG`] above the horizon, [`RING_CAMERAS`] cameras each (every 30°), with
//! a 50° vertical field of view — the view the CLI's orbit renders use.

use glam::Vec3;

use crate::scene::Camera;
use crate::scene::camera::path::orbit;
use crate::scene::frame::SimFrame;

/// Elevations of the rings, degrees.
pub const RING_ELEVATIONS_DEG: [f32; 2] = [15.0, 30.0];
/// Cameras per ring.
pub const RING_CAMERAS: usize = 12;
/// Ring radius, in simulation-box widths: the whole box is in view at 50°.
pub const RING_RADIUS: f32 = 1.45;
/// The rings' target, in simulation-box coordinates.
pub const RING_TARGET: Vec3 = Vec3::new(0.5, 0.3, 0.5);
/// Vertical field of view, radians (50°).
pub const RING_FOV_Y: f32 = 50.0 * std::f32::consts::PI / 180.0;

/// The generated training views of a scene in `frame` (see the module notes), or around
/// `orbit` = (target, radius) in scene space when the scene suggests one.
pub fn training_cameras(frame: &SimFrame, orbit_hint: Option<(Vec3, f32)>, width: u32, height: u32) -> Vec<Camera> {
    let (target, radius) =
        orbit_hint.unwrap_or_else(|| (frame.to_scene(RING_TARGET), frame.length_to_scene(RING_RADIUS)));
    let up = frame.up_in_scene();
    RING_ELEVATIONS_DEG
        .iter()
        .flat_map(|e| orbit(target, up, radius, e.to_radians(), RING_CAMERAS, width, height, RING_FOV_Y))
        .collect()
}
