//! Conversion between a Bevy perspective camera and our COLMAP pinhole [`Camera`].
//!
//! Bevy's view space has x right, y up and looks down −z; its perspective projection is an
//! infinite reverse-z matrix `P` mapping view space to clip space, and NDC (x, y) ∈ [−1, 1]²
//! maps to pixels with y flipped (NDC +1 is the top row). COLMAP camera space has x right,
//! y down and z forward, so a Bevy view-space point (x, y, z) is the COLMAP point
//! (x, −y, −z) — a 180° rotation about x ([`BEVY_VIEW_TO_COLMAP`]).
//!
//! With p the COLMAP point and −z = p.z > 0, Bevy's pixel is
//!
//! ```text
//! u = (ndc_x + 1)·W/2 = (P₀₀·p.x/p.z − P₂₀ + 1)·W/2   ⇒ fx = P₀₀·W/2,  cx = (1 − P₂₀)·W/2
//! v = (1 − ndc_y)·H/2 = (P₁₁·p.y/p.z + P₂₁ + 1)·H/2   ⇒ fy = P₁₁·H/2,  cy = (1 + P₂₁)·H/2
//! ```
//!
//! (`Pᵢⱼ` is column i, row j, as glam stores it; P₂₀ = P₂₁ = 0 for an ordinary centred
//! projection, so cx = W/2 and cy = H/2.) The pixel conventions agree: both put pixel (i, j)'s
//! centre at (i + ½, j + ½).

use bevy::camera::{CameraProjection, PerspectiveProjection};
use bevy::math::{Affine3A, Mat3, Mat4, Quat, UVec2, Vec3, Vec4};
use bevy::transform::components::{GlobalTransform, Transform};

use crate::scene::Camera;

/// Bevy view space → COLMAP camera space: (x, y, z) ↦ (x, −y, −z). Its own inverse.
pub const BEVY_VIEW_TO_COLMAP: Mat3 = Mat3::from_cols(Vec3::X, Vec3::NEG_Y, Vec3::NEG_Z);

/// Our camera for a Bevy camera at `view` (its `GlobalTransform`) with a perspective
/// `projection`, rendering `size` pixels (the viewport size).
///
/// The aspect ratio is taken from `size` (Bevy's `camera_system` keeps
/// `projection.aspect_ratio` equal to the viewport's, but a freshly built projection still
/// holds the default 1.0). Near and far planes are the projection's. Any scale in `view` is
/// ignored: a camera transform is rigid.
pub fn camera_from_bevy(view: &GlobalTransform, projection: &PerspectiveProjection, size: UVec2) -> Camera {
    let mut projection = projection.clone();
    projection.aspect_ratio = size.x.max(1) as f32 / size.y.max(1) as f32;
    camera_from_view_matrices(view, &projection.get_clip_from_view(), size, projection.near, projection.far)
}

/// Our camera from Bevy's view matrices, as the render world has them (`ExtractedView`'s
/// `world_from_view` and `clip_from_view`), for a viewport of `size` pixels. Handles off-centre
/// (sub-view) perspective matrices through the principal point; `near`/`far` are the culling
/// planes of [`Camera`].
pub fn camera_from_view_matrices(
    world_from_view: &GlobalTransform,
    clip_from_view: &Mat4,
    size: UVec2,
    near: f32,
    far: f32,
) -> Camera {
    let (w, h) = (size.x as f32, size.y as f32);
    let (_, rotation, translation) = world_from_view.to_scale_rotation_translation();
    // Camera → world in COLMAP axes: first flip COLMAP → Bevy view axes, then Bevy's rotation.
    let c2w = Affine3A::from_mat3_translation(Mat3::from_quat(rotation) * BEVY_VIEW_TO_COLMAP, translation);
    let p = clip_from_view;
    Camera {
        width: size.x,
        height: size.y,
        fx: p.x_axis.x * w * 0.5,
        fy: p.y_axis.y * h * 0.5,
        cx: (1.0 - p.z_axis.x) * w * 0.5,
        cy: (1.0 + p.z_axis.y) * h * 0.5,
        world_to_camera: c2w.inverse(),
        near,
        far,
    }
}

/// A Bevy camera transform and perspective projection that see what `camera` sees.
///
/// Bevy's perspective model has square pixels and a centred principal point, so the result is
/// exact when `fx = fy`, `cx = width/2` and `cy = height/2` (every camera [`Camera::look_at`]
/// and [`Camera::new`] build); otherwise the field of view follows `fy` and the principal point
/// is taken as centred. Near and far planes are copied.
pub fn bevy_camera_for(camera: &Camera) -> (Transform, PerspectiveProjection) {
    let c2w = camera.camera_to_world();
    let rotation = Mat3::from(c2w.matrix3) * BEVY_VIEW_TO_COLMAP;
    let transform = Transform {
        translation: c2w.translation.into(),
        rotation: Quat::from_mat3(&rotation).normalize(),
        scale: Vec3::ONE,
    };
    let projection = PerspectiveProjection {
        fov: 2.0 * (camera.height as f32 * 0.5 / camera.fy).atan(),
        aspect_ratio: camera.width as f32 / camera.height as f32,
        near: camera.near,
        far: camera.far,
        near_clip_plane: Vec4::new(0.0, 0.0, -1.0, -camera.near),
    };
    (transform, projection)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bevy's own projection of a world point to a pixel: clip = P·V⁻¹·x, NDC → pixel with y down.
    fn bevy_pixel(view: &GlobalTransform, projection: &PerspectiveProjection, size: UVec2, world: Vec3) -> Vec3 {
        let clip = projection.get_clip_from_view() * view.to_matrix().inverse() * world.extend(1.0);
        let ndc = clip.truncate() / clip.w;
        Vec3::new((ndc.x + 1.0) * 0.5 * size.x as f32, (1.0 - ndc.y) * 0.5 * size.y as f32, clip.w)
    }

    fn points() -> Vec<Vec3> {
        let mut rng = crate::rng::SplitMix64::new(11);
        (0..50).map(|_| Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32()) * 0.8).collect()
    }

    #[test]
    fn a_world_point_lands_on_the_same_pixel_in_bevy_and_in_our_camera() {
        let size = UVec2::new(128, 96);
        let view =
            GlobalTransform::from(Transform::from_xyz(2.0, 1.5, 4.0).looking_at(Vec3::new(0.1, 0.2, 0.0), Vec3::Y));
        let projection = PerspectiveProjection {
            fov: 0.9,
            aspect_ratio: size.x as f32 / size.y as f32,
            near: 0.2,
            ..Default::default()
        };
        let camera = camera_from_bevy(&view, &projection, size);
        let mut seen = 0;
        for p in points() {
            let want = bevy_pixel(&view, &projection, size, p);
            let got = camera.project(p).expect("all points are in front of the camera");
            assert!((want.truncate() - got.truncate()).length() < 1e-3, "{p}: bevy {want} vs ours {got}");
            assert!((want.z - got.z).abs() < 1e-4, "depth: bevy w {} vs our z {}", want.z, got.z);
            seen += 1;
        }
        assert_eq!(seen, 50);
        assert_eq!((camera.cx, camera.cy), (64.0, 48.0));
        assert!((camera.fx - camera.fy).abs() < 1e-3);
        assert!((camera.fov_y() - 0.9).abs() < 1e-5);
    }

    #[test]
    fn the_aspect_ratio_comes_from_the_viewport_size() {
        let size = UVec2::new(200, 100);
        let view = GlobalTransform::from(Transform::from_xyz(0.0, 0.0, 5.0));
        // A stale aspect ratio (Bevy only updates it once the camera has rendered).
        let stale = PerspectiveProjection { aspect_ratio: 1.0, ..Default::default() };
        let fresh = PerspectiveProjection { aspect_ratio: 2.0, ..Default::default() };
        assert_eq!(camera_from_bevy(&view, &stale, size), camera_from_bevy(&view, &fresh, size));
    }

    #[test]
    fn our_camera_survives_the_round_trip_through_bevy() {
        let camera = Camera::look_at(Vec3::new(-3.0, 2.0, 1.0), Vec3::new(0.5, 0.0, -0.5), Vec3::Y, 160, 120, 1.1);
        let (transform, projection) = bevy_camera_for(&camera);
        let back = camera_from_bevy(&GlobalTransform::from(transform), &projection, UVec2::new(160, 120));
        for p in points() {
            let (a, b) = (camera.project(p).expect("in front"), back.project(p).expect("in front"));
            assert!((a - b).length() < 1e-3, "{p}: {a} vs {b}");
        }
        assert!((back.fx - camera.fx).abs() < 1e-3 && (back.fy - camera.fy).abs() < 1e-3);
        assert_eq!((back.near, back.far), (camera.near, camera.far));
        // Bevy looks down its local −z: that is our forward.
        assert!((transform.forward().as_vec3() - camera.forward()).length() < 1e-5);
    }

    #[test]
    fn an_off_centre_projection_moves_the_principal_point() {
        let size = UVec2::new(100, 80);
        let mut p = PerspectiveProjection { aspect_ratio: 1.25, ..Default::default() }.get_clip_from_view();
        // Shift NDC by (+0.2, −0.1): the image centre moves right and down.
        p.z_axis.x = -0.2;
        p.z_axis.y = -0.1;
        let view = GlobalTransform::from(Transform::from_xyz(0.3, -0.2, 3.0).looking_at(Vec3::ZERO, Vec3::Y));
        let camera = camera_from_view_matrices(&view, &p, size, 0.1, 100.0);
        for q in points() {
            let clip = p * view.to_matrix().inverse() * q.extend(1.0);
            let ndc = clip.truncate() / clip.w;
            let want = Vec3::new((ndc.x + 1.0) * 50.0, (1.0 - ndc.y) * 40.0, clip.w);
            let got = camera.project(q).expect("in front");
            assert!((want - got).length() < 1e-3, "{want} vs {got}");
        }
    }
}
