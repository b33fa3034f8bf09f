//! Camera paths: orbits, keyframed paths and the paper's evaluation trajectories.
//!
//! **Interpolation** between keyframes `a` (time tᵢ) and `b` (tᵢ₊₁) at `s = (t − tᵢ)/(tᵢ₊₁ − tᵢ)`:
//! the camera-to-world rotation is the SLERP of the two unit quaternions along the shortest
//! arc (`q_b` negated when `q_a·q_b < 0`), `q(s) = sin((1−s)θ)/sinθ · q_a + sin(sθ)/sinθ · q_b`
//! (Shoemake, *Animating rotation with quaternion curves*, SIGGRAPH 1985), so the rotation
//! angle from `a` grows linearly in `s`; the camera centre and the intrinsics (fx, fy, cx,
//! cy) are interpolated linearly. This is the reference renderer's path (scipy `Slerp` on R,
//! linear T; `let_it_snow_code.md` §5), except that the reference interpolates the
//! world-to-camera translation `T`, which moves the centre `−RᵀT` along a curve; we
//! interpolate the centre, a straight line. Image size, near and far are the start key's
//! (the reference takes FoV and image from the start camera).
//!
//! **Evaluation protocol** (supplement, "we generate 15 camera trajectories per scene by
//! interpolating between randomly sampled pairs of training viewpoints"):
//! [`evaluation_trajectories`] draws `count` seeded pairs of distinct training cameras
//! (no unordered pair twice while enough pairs exist) and samples each SLERP/LERP path at
//! `frames` evenly spaced times, both ends included.

use glam::{Mat3, Quat, Vec3};

use super::Camera;
use super::json::CameraError;
use crate::rng::SplitMix64;
use crate::splat::Aabb;

/// Number of evaluation trajectories per scene (supplement: 15).
pub const EVALUATION_TRAJECTORIES: usize = 15;

/// [`covering_cameras`] stand this many bounding-sphere radii from the centre: near enough
/// that the object fills the image, far enough that the near plane clears it.
pub const COVERING_VIEW_DISTANCE: f32 = 2.5;
/// Elevations of [`covering_cameras`]'s rings, degrees above the horizon (below it too: a
/// closed object is only closed if its underside is seen).
pub const COVERING_RING_ELEVATIONS_DEG: [f32; 4] = [-30.0, 0.0, 30.0, 60.0];
/// Field-of-view margin over the angle the bounding sphere subtends.
const COVERING_FOV_MARGIN: f32 = 1.1;

/// A camera at `eye` looking at `target` with `up` up in the image; when the view is along
/// `up`, any horizontal direction serves as the image's up.
pub(crate) fn look_at_any(eye: Vec3, target: Vec3, up: Vec3, width: u32, height: u32, fov_y: f32) -> Camera {
    let forward = (target - eye).normalize_or_zero();
    let up = if forward.cross(up.normalize_or_zero()).length() < 1e-4 { up.any_orthonormal_vector() } else { up };
    Camera::look_at(eye, target, up, width, height, fov_y)
}

/// Two unit vectors spanning the plane perpendicular to `up`.
fn horizontal_basis(up: Vec3) -> (Vec3, Vec3, Vec3) {
    let up = up.normalize_or(Vec3::Y);
    let e1 = up.any_orthonormal_vector();
    (up, e1, up.cross(e1))
}

/// `frames` cameras on a full turn around `target` (angles 2πk/frames, the start not
/// repeated), at distance `radius`, `elevation` radians above the plane perpendicular to `up`,
/// each looking at `target` with `up` up in the image and vertical field of view `fov_y`.
#[allow(clippy::too_many_arguments)]
pub fn orbit(
    target: Vec3,
    up: Vec3,
    radius: f32,
    elevation: f32,
    frames: usize,
    width: u32,
    height: u32,
    fov_y: f32,
) -> Vec<Camera> {
    let (up, e1, e2) = horizontal_basis(up);
    (0..frames)
        .map(|k| {
            let a = std::f32::consts::TAU * k as f32 / frames as f32;
            let dir = (e1 * a.cos() + e2 * a.sin()) * elevation.cos() + up * elevation.sin();
            look_at_any(target + radius * dir, target, up, width, height, fov_y)
        })
        .collect()
}

/// Keyframed camera path (see the module notes for the interpolation).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraPath {
    keys: Vec<Camera>,
    times: Vec<f32>,
}

impl CameraPath {
    /// A path through `keys` at `times` (same length ≥ 1, finite, strictly increasing).
    pub fn new(keys: Vec<Camera>, times: Vec<f32>) -> Result<Self, CameraError> {
        if keys.is_empty() || keys.len() != times.len() {
            let msg = format!("{} keyframes and {} times: need the same number, at least one", keys.len(), times.len());
            return Err(CameraError::InvalidPath(msg));
        }
        if let Some(i) = (0..times.len()).find(|&i| !times[i].is_finite() || (i > 0 && times[i] <= times[i - 1])) {
            return Err(CameraError::InvalidPath(format!("time {i} ({}) is not finite and increasing", times[i])));
        }
        Ok(Self { keys, times })
    }

    /// Evenly timed keys: key `i` at time `i / (n − 1)` (0 for a single key).
    pub fn uniform(keys: Vec<Camera>) -> Result<Self, CameraError> {
        let n = keys.len();
        let times = (0..n).map(|i| if n > 1 { i as f32 / (n - 1) as f32 } else { 0.0 }).collect();
        Self::new(keys, times)
    }

    /// The keyframes.
    pub fn keys(&self) -> &[Camera] {
        &self.keys
    }

    /// The camera at time `t` (clamped to the key times; a key time gives that key exactly).
    pub fn at(&self, t: f32) -> Camera {
        let last = self.keys.len() - 1;
        if t.is_nan() || t <= self.times[0] {
            return self.keys[0];
        }
        if t >= self.times[last] {
            return self.keys[last];
        }
        let i = self.times.partition_point(|&k| k <= t) - 1;
        let s = (t - self.times[i]) / (self.times[i + 1] - self.times[i]);
        if s <= 0.0 { self.keys[i] } else { interpolate(&self.keys[i], &self.keys[i + 1], s) }
    }

    /// `frames` cameras at evenly spaced times from the first key to the last, both included.
    pub fn sample(&self, frames: usize) -> Vec<Camera> {
        let (t0, t1) = (self.times[0], self.times[self.times.len() - 1]);
        (0..frames)
            .map(|k| self.at(if frames > 1 { t0 + (t1 - t0) * k as f32 / (frames - 1) as f32 } else { t0 }))
            .collect()
    }
}

/// The camera-to-world rotation of `c` as a unit quaternion.
pub fn camera_rotation(c: &Camera) -> Quat {
    Quat::from_mat3(&c.rotation_c2w()).normalize()
}

/// SLERP rotation (shortest arc), LERP centre and intrinsics, start key's size and planes.
pub fn interpolate(a: &Camera, b: &Camera, s: f32) -> Camera {
    let (qa, mut qb) = (camera_rotation(a), camera_rotation(b));
    if qa.dot(qb) < 0.0 {
        qb = -qb;
    }
    let q = qa.slerp(qb, s).normalize();
    let b = b.resized(a.width, a.height);
    let lerp = |x: f32, y: f32| x + (y - x) * s;
    let centre = a.center().lerp(b.center(), s);
    let mut c =
        Camera::from_camera_to_world(a.width, a.height, lerp(a.fx, b.fx), lerp(a.fy, b.fy), Mat3::from_quat(q), centre);
    c.cx = lerp(a.cx, b.cx);
    c.cy = lerp(a.cy, b.cy);
    c.near = a.near;
    c.far = a.far;
    c
}

/// The paper's evaluation trajectories: `count` seeded pairs of distinct cameras, each path
/// sampled at `frames` times (see the module notes). Needs at least two cameras.
pub fn evaluation_trajectories(
    cameras: &[Camera],
    count: usize,
    frames: usize,
    seed: u64,
) -> Result<Vec<Vec<Camera>>, CameraError> {
    let n = cameras.len();
    if n < 2 {
        return Err(CameraError::InvalidPath(format!("evaluation trajectories need at least 2 cameras, got {n}")));
    }
    let n32 = u32::try_from(n).map_err(|_| CameraError::InvalidPath(format!("{n} cameras: too many")))?;
    let distinct_pairs = n as u128 * (n as u128 - 1) / 2;
    let mut rng = SplitMix64::new(seed);
    let mut used = std::collections::HashSet::new();
    let mut out = Vec::with_capacity(count);
    while out.len() < count {
        let i = rng.below(n32) as usize;
        let j = rng.below(n32 - 1) as usize;
        let j = if j >= i { j + 1 } else { j };
        if !used.insert((i.min(j), i.max(j))) && (used.len() as u128) < distinct_pairs {
            continue;
        }
        out.push(CameraPath::uniform(vec![cameras[i], cameras[j]])?.sample(frames));
    }
    Ok(out)
}

/// Generated cameras that together see every outward-facing surface of the box `bounds`
/// (mesh extraction when a scene has no `cameras.json`): `ring_views` per ring at
/// [`COVERING_RING_ELEVATIONS_DEG`] around `up`, plus `sphere_views` on a full Fibonacci
/// sphere (González 2010, "Measurement of areas on a sphere using Fibonacci and
/// latitude–longitude lattices"), each `width × height`, looking at the box centre from
/// [`COVERING_VIEW_DISTANCE`] bounding radii with a field of view that holds the bounding
/// sphere.
pub fn covering_cameras(
    bounds: Aabb,
    up: Vec3,
    ring_views: u32,
    sphere_views: u32,
    width: u32,
    height: u32,
) -> Vec<Camera> {
    let (up, side, front) = horizontal_basis(up);
    let centre = bounds.center();
    let radius = (0.5 * bounds.size().length()).max(f32::MIN_POSITIVE);
    let distance = COVERING_VIEW_DISTANCE * radius;
    // The sphere subtends asin(r / d) from the eye; the narrower image side must hold it.
    let half = (1.0 / COVERING_VIEW_DISTANCE).asin() * COVERING_FOV_MARGIN;
    let aspect = width as f32 / height.max(1) as f32;
    let fov_y = if aspect >= 1.0 { 2.0 * half } else { 2.0 * (half.tan() / aspect).atan() };
    let mut dirs = Vec::new();
    for elevation in COVERING_RING_ELEVATIONS_DEG.map(f32::to_radians) {
        for k in 0..ring_views {
            let a = std::f32::consts::TAU * k as f32 / ring_views as f32;
            dirs.push((side * a.cos() + front * a.sin()) * elevation.cos() + up * elevation.sin());
        }
    }
    // Heights 1 − 2(k + ½)/N, golden-angle azimuths.
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    for k in 0..sphere_views {
        let h = 1.0 - 2.0 * (k as f32 + 0.5) / sphere_views as f32;
        let r = (1.0 - h * h).max(0.0).sqrt();
        let a = golden * k as f32;
        dirs.push((side * a.cos() + front * a.sin()) * r + up * h);
    }
    dirs.into_iter()
        .map(|dir| {
            let mut cam = look_at_any(centre + dir * distance, centre, up, width, height, fov_y);
            cam.near = 0.5 * (distance - radius);
            cam
        })
        .collect()
}
