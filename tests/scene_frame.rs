//! The scene frame through the public API: the RANSAC ground plane (accuracy under noise and
//! outliers, determinism, the sign of up) and the `SimFrame` similarity (exact inverse, ground
//! height, fit in the unit box, uniform scale), plus the ground of the real `fox.ply`.

mod common;

use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::scene::frame::{GROUND_HEIGHT, SCENE_TOP, SIDE_MARGIN, SimFrame, SimFrameOptions};
use bevy_splat_weather::scene::ground::{GroundOptions, GroundPlane, SceneError, UpAxis, UpSource, fit_ground_plane};
use bevy_splat_weather::splat::{Aabb, LoadOptions, read_splat_file};
use glam::{Quat, Vec3};

/// Half-width of the synthetic ground patch, scene units.
const HALF: f32 = 5.0;

/// A unit vector ⟂ `n` and a second one completing the basis.
fn basis(n: Vec3) -> (Vec3, Vec3) {
    let u = n.any_orthonormal_vector();
    (u, n.cross(u))
}

/// 7,000 points on the plane through `p0` with normal `n` (Gaussian noise `sigma` along
/// `n`), and 3,000 outliers (30 %) uniform in the 5-unit slab above it.
fn noisy_scene(n: Vec3, p0: Vec3, sigma: f32, seed: u64) -> Vec<Vec3> {
    let mut rng = SplitMix64::new(seed);
    let (u, v) = basis(n);
    let mut pts = Vec::with_capacity(10_000);
    for i in 0..10_000 {
        let (a, b) = (rng.range_f32(-HALF, HALF), rng.range_f32(-HALF, HALF));
        let h = if i < 7_000 { sigma * rng.normal_f32() } else { rng.range_f32(0.0, 5.0) };
        pts.push(p0 + a * u + b * v + h * n);
    }
    pts
}

fn tilted_normal() -> Vec3 {
    Quat::from_axis_angle(Vec3::new(1.0, 0.0, 1.0).normalize(), 20f32.to_radians()) * Vec3::Y
}

fn angle_deg(a: Vec3, b: Vec3) -> f32 {
    a.normalize().dot(b.normalize()).clamp(-1.0, 1.0).acos().to_degrees()
}

fn fit(points: &[Vec3], opts: &GroundOptions) -> GroundPlane {
    fit_ground_plane(points, opts).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn ransac_finds_a_tilted_plane_under_noise_and_outliers() {
    let (n, p0) = (tilted_normal(), Vec3::new(0.3, 1.0, -0.2));
    let pts = noisy_scene(n, p0, 0.01, 1);
    let plane = fit(&pts, &GroundOptions::default());
    println!("tilted plane: {plane}");
    assert!(angle_deg(plane.normal, n) < 1.0, "normal off by {}°", angle_deg(plane.normal, n));
    assert!(plane.signed_distance(p0).abs() < 0.005 * plane.scene_size, "{plane}");
    assert!(plane.inlier_fraction() > 0.5, "{plane}");
    assert_eq!(plane.up_source, UpSource::Bulk);
}

#[test]
fn same_seed_gives_the_same_plane_and_another_seed_a_close_one() {
    let pts = noisy_scene(tilted_normal(), Vec3::ZERO, 0.02, 2);
    let a = fit(&pts, &GroundOptions::default());
    assert_eq!(a, fit(&pts, &GroundOptions::default()));
    let b = fit(&pts, &GroundOptions { seed: 99, ..GroundOptions::default() });
    assert!(angle_deg(a.normal, b.normal) < 0.5, "{a} vs {b}");
}

#[test]
fn up_points_to_the_bulk_in_y_up_and_y_down_scenes() {
    let pts = noisy_scene(Vec3::Y, Vec3::ZERO, 0.005, 3);
    let plane = fit(&pts, &GroundOptions::default());
    assert!(plane.normal.y > 0.999 && plane.up_source == UpSource::Bulk, "{plane}");
    // The same scene stored y-down (COLMAP style): the −y end is the ground.
    let flipped: Vec<Vec3> = pts.iter().map(|p| Vec3::new(p.x, -p.y, -p.z)).collect();
    let plane = fit(&flipped, &GroundOptions::default());
    assert!(plane.normal.y < -0.999 && plane.up_source == UpSource::Bulk, "{plane}");
}

#[test]
fn cameras_decide_up_over_the_bulk() {
    let pts = noisy_scene(Vec3::Y, Vec3::ZERO, 0.005, 4);
    let below = vec![Vec3::new(3.0, -3.0, 0.0), Vec3::new(-3.0, -2.0, 1.0), Vec3::new(0.0, -4.0, -3.0)];
    let plane = fit(&pts, &GroundOptions { camera_centers: below, ..GroundOptions::default() });
    assert!(plane.normal.y < -0.999 && plane.up_source == UpSource::Cameras, "{plane}");
    let above = vec![Vec3::new(0.0, 2.0, 6.0), Vec3::splat(f32::NAN)];
    let plane = fit(&pts, &GroundOptions { camera_centers: above, ..GroundOptions::default() });
    assert!(plane.normal.y > 0.999 && plane.up_source == UpSource::Cameras, "{plane}");
}

#[test]
fn explicit_up_picks_the_axis_and_wins_over_cameras() {
    // A z-up scene: the ±y ends are not the ground, --up +z finds it.
    let pts = noisy_scene(Vec3::Z, Vec3::new(0.0, 0.0, 0.02), 0.005, 5);
    let cameras_below = vec![Vec3::new(0.0, 0.0, -5.0)];
    let opts = GroundOptions { up: Some(UpAxis::PosZ), camera_centers: cameras_below, ..GroundOptions::default() };
    let plane = fit(&pts, &opts);
    assert!(plane.normal.z > 0.999 && plane.up_source == UpSource::Override, "{plane}");
    assert!((plane.offset() - 0.02).abs() < 0.005 * plane.scene_size, "{plane}");
}

#[test]
fn degenerate_scenes_give_clear_errors() {
    let line: Vec<Vec3> = (0..50).map(|i| Vec3::splat(i as f32)).collect();
    let err = fit_ground_plane(&line, &GroundOptions::default()).unwrap_err();
    assert_eq!(err, SceneError::Collinear { count: 50 });
    assert!(err.to_string().contains("collinear"), "{err}");
    let err = fit_ground_plane(&[Vec3::ZERO, Vec3::NAN], &GroundOptions::default()).unwrap_err();
    assert!(err.to_string().contains("1 finite points, at least 3"), "{err}");
    assert!("sideways".parse::<UpAxis>().unwrap_err().to_string().contains("+x, -x, +y, -y, +z, -z"));
}

fn tilted_frame() -> (Vec<Vec3>, GroundPlane, SimFrame) {
    let pts = noisy_scene(tilted_normal(), Vec3::new(2.0, -1.0, 4.0), 0.01, 6);
    let plane = fit(&pts, &GroundOptions::default());
    let frame = SimFrame::from_scene(&pts, &plane, &SimFrameOptions::default()).unwrap_or_else(|e| panic!("{e}"));
    (pts, plane, frame)
}

#[test]
fn sim_frame_round_trip_is_exact_to_float_precision() {
    let (_, plane, frame) = tilted_frame();
    let mut rng = SplitMix64::new(7);
    let size = plane.scene_size;
    for _ in 0..2_000 {
        let p = Vec3::new(rng.range_f32(-50.0, 50.0), rng.range_f32(-50.0, 50.0), rng.range_f32(-50.0, 50.0));
        // Two f32 roundings, each ≤ ε/2 of the magnitude involved (scene and box).
        let tol = 4.0 * f32::EPSILON * (p.length() + frame.origin().length() + size * 4.0);
        assert!((frame.to_scene(frame.to_sim(p)) - p).length() <= tol, "{p}");
        assert!((frame.to_sim(frame.to_scene(p)) - p).length() <= tol, "{p}");
        assert!((frame.vector_to_scene(frame.vector_to_sim(p)) - p).length() <= tol, "{p}");
        let d = p.normalize();
        assert!((frame.direction_to_scene(frame.direction_to_sim(d)) - d).length() < 4.0 * f32::EPSILON);
        let l = p.length();
        assert!((frame.length_to_scene(frame.length_to_sim(l)) - l).abs() <= 2.0 * f32::EPSILON * l);
        let q = Quat::from_axis_angle(d, l);
        assert!(frame.rotation_to_scene(frame.rotation_to_sim(q)).dot(q).abs() > 1.0 - 1e-6);
    }
}

#[test]
fn sim_frame_maps_the_ground_to_its_height_and_the_normal_to_up() {
    let (pts, plane, frame) = tilted_frame();
    let (u, v) = basis(plane.normal);
    for (a, b) in [(0.0, 0.0), (3.0, -2.0), (-4.0, 4.5)] {
        let y = frame.to_sim(plane.point + a * u + b * v).y;
        assert!((y - GROUND_HEIGHT).abs() < 1e-6, "ground maps to {y}");
    }
    assert!((frame.direction_to_sim(plane.normal) - Vec3::Y).length() < 1e-6);
    assert!((frame.up_in_scene() - plane.normal).length() < 1e-6);
    assert_eq!(frame.ground_height(), GROUND_HEIGHT);
    // A Gaussian lying flat on the ground (its local y along the normal) is flat in the box.
    let flat = Quat::from_rotation_arc(Vec3::Y, plane.normal);
    assert!((frame.rotation_to_sim(flat) * Vec3::Y - Vec3::Y).length() < 1e-5);
    let well_below: usize = pts.iter().filter(|p| frame.to_sim(**p).y < GROUND_HEIGHT - 0.01).count();
    assert!(well_below < 100, "{well_below} points well below the ground");
}

#[test]
fn sim_frame_fits_the_scene_in_the_unit_box_with_the_longest_side_one_less_the_margins() {
    let (pts, _, frame) = tilted_frame();
    let sim: Vec<Vec3> = pts.iter().map(|p| frame.to_sim(*p)).collect();
    let mut b = Aabb::from_points(&sim).unwrap_or_else(|| panic!("no points"));
    b.min.y = b.min.y.min(GROUND_HEIGHT);
    let eps = 1e-5;
    // The longest side is 1 − 2·margin, unless the scene is tall: then its top sits at SCENE_TOP.
    let longest_fits = (b.size().max_element() - (1.0 - 2.0 * SIDE_MARGIN)).abs() < eps;
    let top_at_limit = (b.max.y - SCENE_TOP).abs() < eps;
    assert!(longest_fits || top_at_limit, "{b:?}");
    assert!(b.max.y <= SCENE_TOP + eps, "{b:?}");
    let (lo, hi) = (SIDE_MARGIN - eps, 1.0 - SIDE_MARGIN + eps);
    assert!(b.min.x >= lo && b.max.x <= hi && b.min.z >= lo && b.max.z <= hi, "{b:?}");
    assert!((b.center().x - 0.5).abs() < eps && (b.center().z - 0.5).abs() < eps, "{b:?}");
}

#[test]
fn a_tall_scene_is_shrunk_so_its_top_stays_below_the_emission_band() {
    // A 0.2 × 0.2 column, 2 units tall, on the y = 0 ground.
    let mut pts = Vec::new();
    for i in 0..2000 {
        let t = i as f32 / 2000.0;
        pts.push(Vec3::new(-0.1 + 0.2 * (t * 37.0).fract(), 0.0, -0.1 + 0.2 * (t * 91.0).fract()));
        pts.push(Vec3::new(0.1 * (t * 13.0).fract(), 2.0 * t, 0.1 * (t * 7.0).fract()));
    }
    pts.push(Vec3::new(0.0, 2.0, 0.0));
    let plane = fit(&pts, &GroundOptions { up: Some(UpAxis::PosY), ..GroundOptions::default() });
    let frame = SimFrame::from_scene(&pts, &plane, &SimFrameOptions::default()).unwrap_or_else(|e| panic!("{e}"));
    let top = pts.iter().map(|p| frame.to_sim(*p).y).fold(f32::MIN, f32::max);
    assert!((top - SCENE_TOP).abs() < 2e-3, "top {top}");
    for name in bevy_splat_weather::effects::BUILTIN_PRESETS {
        let p = bevy_splat_weather::effects::builtin_preset(name).unwrap_or_else(|e| panic!("{e}"));
        if p.emitter.mode == bevy_splat_weather::effects::preset::EmissionMode::Top {
            assert!(SCENE_TOP < p.emitter.region.min.y, "{name}: the top band starts above the scene");
        }
    }
}

#[test]
fn sim_frame_scale_is_uniform_in_every_direction() {
    let (_, _, frame) = tilted_frame();
    let s = frame.scale();
    for d in [Vec3::X, Vec3::Y, Vec3::Z, Vec3::new(1.0, 2.0, -3.0)] {
        let (a, b) = (Vec3::new(0.5, -0.5, 1.0), Vec3::new(0.5, -0.5, 1.0) + d);
        let ratio = (frame.to_sim(b) - frame.to_sim(a)).length() / d.length();
        assert!((ratio - s).abs() < 1e-5 * s, "direction {d}: {ratio} vs {s}");
    }
}

#[test]
fn sim_frame_region_keeps_only_points_inside() {
    let (mut pts, plane, frame) = tilted_frame();
    let tight = Aabb::from_points(&pts).unwrap_or_else(|| panic!("no points"));
    // Strictly inside, so the region is a little larger than the points' bounds.
    let region = Aabb { min: tight.min - 0.01, max: tight.max + 0.01 };
    pts.push(Vec3::splat(1e4)); // a floater far outside
    let opts = SimFrameOptions { region: Some(region), ..SimFrameOptions::default() };
    let with_region = SimFrame::from_scene(&pts, &plane, &opts).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(with_region, frame);
    let without = SimFrame::from_scene(&pts, &plane, &SimFrameOptions::default()).unwrap_or_else(|e| panic!("{e}"));
    assert!(without.scale() < 0.01 * frame.scale(), "the floater sets the size without a region");
}

#[test]
fn fox_has_a_ground_plane_and_a_sane_frame() {
    let Some(path) = common::testdata("splats/fox.ply") else { return };
    let cloud = read_splat_file(&path, LoadOptions::default()).unwrap_or_else(|e| panic!("{e}")).cloud;
    let default = fit(&cloud.positions, &GroundOptions::default());
    println!("fox, default (±y ends): {default}");
    let plane = fit(&cloud.positions, &GroundOptions { up: Some(UpAxis::PosZ), ..GroundOptions::default() });
    println!("fox, --up +z: {plane}");
    // fox.ply is z-up with z ∈ [0.02, 2.50] (testdata README): the fox stands on z ≈ 0.02.
    assert!(plane.normal.z > 0.95, "{plane}");
    assert!(plane.offset() > -0.1 && plane.offset() < 0.3, "{plane}");
    assert!(plane.inlier_fraction() > 0.2, "{plane}");
    let frame = SimFrame::from_cloud(&cloud, &plane, &SimFrameOptions::default()).unwrap_or_else(|e| panic!("{e}"));
    println!(
        "fox frame: rotation {:?}, origin {}, scale {}, translation {}",
        frame.rotation(),
        frame.origin(),
        frame.scale(),
        frame.translation()
    );
    let sim: Vec<Vec3> = cloud.positions.iter().map(|p| frame.to_sim(*p)).collect();
    let b = Aabb::from_points(&sim).unwrap_or_else(|| panic!("no points"));
    println!("fox in the box: min {} max {}", b.min, b.max);
    assert!(b.min.x >= -1e-5 && b.max.x <= 1.0 + 1e-5 && b.min.z >= -1e-5 && b.max.z <= 1.0 + 1e-5, "{b:?}");
    let below = sim.iter().filter(|p| p.y < GROUND_HEIGHT - 0.02).count();
    assert!(below < cloud.len() / 100, "{below} Gaussians more than 0.02 below the ground");
}
