//! Pinhole cameras in the COLMAP / OpenCV convention used by INRIA's 3DGS: camera x right,
//! y down, z forward (the viewing direction); pixel (0, 0) is the top-left corner of the image
//! and pixel centres lie at half-integers, so a camera-space point p projects to
//! `u = fx·p.x/p.z + cx`, `v = fy·p.y/p.z + cy`.
//!
//! Submodules: [`json`] (INRIA `cameras.json`), [`path`] (orbits, keyframed paths, the paper's
//! evaluation trajectories), [`eye`] (the walk-in view of a scene without cameras).

pub mod eye;
pub mod json;
pub mod path;

pub use eye::EyeOrbit;
pub use json::{CameraError, NamedCamera, read_cameras, write_cameras};
pub use path::{CameraPath, EVALUATION_TRAJECTORIES, covering_cameras, evaluation_trajectories, orbit};

use glam::{Affine3A, Mat3, Vec3};

/// Default near plane (metres, camera-space z): INRIA's rasteriser culls Gaussians with
/// z ≤ 0.2 (`in_frustum`); we use the same value.
pub const DEFAULT_NEAR: f32 = 0.2;
/// Default far plane: effectively unbounded.
pub const DEFAULT_FAR: f32 = 1.0e6;

/// A pinhole camera: intrinsics in pixels and a rigid world-to-camera transform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels (usually `width / 2`).
    pub cx: f32,
    /// Principal point y, pixels (usually `height / 2`).
    pub cy: f32,
    /// World → camera (rotation + translation, no scale), COLMAP axes.
    pub world_to_camera: Affine3A,
    /// Near plane: Gaussians whose centre has camera z ≤ near are culled.
    pub near: f32,
    /// Far plane: Gaussians whose centre has camera z ≥ far are culled.
    pub far: f32,
}

impl Camera {
    /// A camera from intrinsics and a world-to-camera transform, with the principal point at
    /// the image centre and the default near/far planes.
    pub fn new(width: u32, height: u32, fx: f32, fy: f32, world_to_camera: Affine3A) -> Self {
        Self {
            width,
            height,
            fx,
            fy,
            cx: width as f32 * 0.5,
            cy: height as f32 * 0.5,
            world_to_camera,
            near: DEFAULT_NEAR,
            far: DEFAULT_FAR,
        }
    }

    /// A camera at `eye` looking at `target`, with `up` (world) pointing up in the image, and a
    /// vertical field of view `fov_y` (radians). Square pixels (fx = fy).
    /// `up` must not be parallel to `target - eye`.
    pub fn look_at(eye: Vec3, target: Vec3, up: Vec3, width: u32, height: u32, fov_y: f32) -> Self {
        let forward = (target - eye).normalize();
        let right = forward.cross(up).normalize();
        // Camera y points down in the image.
        let down = forward.cross(right);
        let rotation_c2w = Mat3::from_cols(right, down, forward);
        let fy = height as f32 * 0.5 / (fov_y * 0.5).tan();
        Self::from_camera_to_world(width, height, fy, fy, rotation_c2w, eye)
    }

    /// A camera from its camera-to-world rotation (columns: camera x, y, z axes in world
    /// coordinates) and its centre, as INRIA's `cameras.json` stores them.
    pub fn from_camera_to_world(width: u32, height: u32, fx: f32, fy: f32, rotation: Mat3, center: Vec3) -> Self {
        let c2w = Affine3A::from_mat3_translation(rotation, center);
        Self::new(width, height, fx, fy, c2w.inverse())
    }

    /// Camera → world transform.
    pub fn camera_to_world(&self) -> Affine3A {
        self.world_to_camera.inverse()
    }

    /// The camera centre in world coordinates.
    pub fn center(&self) -> Vec3 {
        self.camera_to_world().translation.into()
    }

    /// The viewing direction (camera +z) in world coordinates.
    pub fn forward(&self) -> Vec3 {
        self.camera_to_world().matrix3.z_axis.into()
    }

    /// Camera-to-world rotation (columns are the camera axes in world coordinates).
    pub fn rotation_c2w(&self) -> Mat3 {
        Mat3::from(self.camera_to_world().matrix3)
    }

    /// World point → camera space.
    pub fn to_camera(&self, world: Vec3) -> Vec3 {
        self.world_to_camera.transform_point3(world)
    }

    /// World point → (pixel x, pixel y, camera depth z), or `None` when the point is not in
    /// front of the near plane.
    pub fn project(&self, world: Vec3) -> Option<Vec3> {
        let p = self.to_camera(world);
        if p.z <= self.near {
            return None;
        }
        Some(Vec3::new(self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy, p.z))
    }

    /// Horizontal field of view, radians.
    pub fn fov_x(&self) -> f32 {
        2.0 * (self.width as f32 * 0.5 / self.fx).atan()
    }

    /// Vertical field of view, radians.
    pub fn fov_y(&self) -> f32 {
        2.0 * (self.height as f32 * 0.5 / self.fy).atan()
    }

    /// The same camera at another image size, intrinsics scaled so the view is unchanged.
    pub fn resized(&self, width: u32, height: u32) -> Self {
        let sx = width as f32 / self.width as f32;
        let sy = height as f32 / self.height as f32;
        Self { width, height, fx: self.fx * sx, fy: self.fy * sy, cx: self.cx * sx, cy: self.cy * sy, ..*self }
    }

    /// World-space direction of the ray through pixel (x, y) (pixel centres at +0.5).
    pub fn ray_direction(&self, x: f32, y: f32) -> Vec3 {
        let d = Vec3::new((x - self.cx) / self.fx, (y - self.cy) / self.fy, 1.0);
        self.camera_to_world().transform_vector3(d).normalize()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_projects_the_target_to_the_principal_point() {
        let cam = Camera::look_at(Vec3::new(3.0, 2.0, -4.0), Vec3::new(0.5, 0.2, 0.1), Vec3::Y, 640, 480, 0.8);
        let p = cam.project(Vec3::new(0.5, 0.2, 0.1)).expect("target in front");
        assert!((p.x - 320.0).abs() < 1e-3 && (p.y - 240.0).abs() < 1e-3, "{p}");
        // World up appears upward in the image (smaller pixel y).
        let above = cam.project(Vec3::new(0.5, 0.7, 0.1)).expect("in front");
        assert!(above.y < p.y);
        assert!((cam.fov_y() - 0.8).abs() < 1e-5);
        assert!((cam.center() - Vec3::new(3.0, 2.0, -4.0)).length() < 1e-5);
    }

    #[test]
    fn behind_the_near_plane_is_not_projected() {
        let cam = Camera::look_at(Vec3::ZERO, Vec3::Z, Vec3::Y, 64, 64, 1.0);
        assert!(cam.project(Vec3::new(0.0, 0.0, -1.0)).is_none());
        assert!(cam.project(Vec3::new(0.0, 0.0, 0.1)).is_none());
        assert!(cam.project(Vec3::new(0.0, 0.0, 0.3)).is_some());
    }
}
