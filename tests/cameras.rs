//! Cameras: INRIA `cameras.json` in and out (the real Mip-NeRF 360 *bicycle* cameras),
//! orbits, keyframed SLERP/LERP paths, the paper's evaluation trajectories and the generated
//! cameras that cover a scene.

mod common;

use std::path::Path;

use bevy_splat_weather::scene::Camera;
use bevy_splat_weather::scene::camera::json::{CameraError, NamedCamera, parse_cameras, read_cameras, write_cameras};
use bevy_splat_weather::scene::camera::path::{
    COVERING_VIEW_DISTANCE, CameraPath, camera_rotation, covering_cameras, evaluation_trajectories, orbit,
};
use bevy_splat_weather::splat::Aabb;
use glam::{DMat3, DVec3, Vec3};
use serde_json::Value;

/// The bicycle cameras, and the file parsed independently as f64 JSON.
fn bicycle() -> Option<(Vec<NamedCamera>, Vec<Value>)> {
    let path = common::testdata("cameras/bicycle_cameras.json")?;
    let cams = read_cameras(&path).expect("bicycle cameras");
    let raw: Value = serde_json::from_slice(&std::fs::read(&path).expect("read")).expect("json");
    Some((cams, raw.as_array().expect("list").clone()))
}

fn vec3(v: &Value) -> DVec3 {
    let a: Vec<f64> = v.as_array().expect("list").iter().map(|x| x.as_f64().expect("number")).collect();
    DVec3::new(a[0], a[1], a[2])
}

#[test]
fn bicycle_cameras_match_the_file() {
    let Some((cams, raw)) = bicycle() else { return };
    assert_eq!(cams.len(), 193);
    for (c, r) in cams.iter().zip(&raw) {
        let cam = &c.camera;
        assert_eq!((cam.width, cam.height), (616, 409));
        assert!((cam.fx - 581.54).abs() < 0.01 && (cam.fy - 578.56).abs() < 0.01, "{} {}", cam.fx, cam.fy);
        assert_eq!((cam.cx, cam.cy), (308.0, 204.5));
        assert_eq!(c.name, r["img_name"].as_str().expect("name"));
        // The file's rotation is camera-to-world, row-major: row i = rotation[i].
        let rows: Vec<DVec3> = r["rotation"].as_array().expect("rows").iter().map(vec3).collect();
        let file_r = DMat3::from_cols(rows[0], rows[1], rows[2]).transpose();
        let ours = cam.rotation_c2w().as_dmat3();
        assert!((ours - file_r).to_cols_array().iter().all(|d| d.abs() < 1e-6), "{}: rotation", c.name);
        let centre = vec3(&r["position"]);
        assert!((cam.center().as_dvec3() - centre).length() < 1e-5, "{}: centre", c.name);
        // The centre maps to the camera origin and forward is the third column.
        assert!(cam.to_camera(centre.as_vec3()).length() < 1e-5);
        assert!((cam.forward().as_dvec3() - file_r.z_axis).length() < 1e-6);
        let (pr, pc) = c.pose();
        assert!((pr.as_dmat3() - file_r).to_cols_array().iter().all(|d| d.abs() < 1e-7));
        assert!((pc.as_dvec3() - centre).length() < 1e-6);
    }
}

#[test]
fn bicycle_cameras_ring_the_scene_and_look_at_its_centre() {
    let Some((cams, _)) = bicycle() else { return };
    let centres: Vec<Vec3> = cams.iter().map(|c| c.camera.center()).collect();
    let mid = centres.iter().copied().sum::<Vec3>() / centres.len() as f32;
    let dist: Vec<f32> = centres.iter().map(|c| c.distance(mid)).collect();
    let mean = dist.iter().sum::<f32>() / dist.len() as f32;
    assert!((mean - 3.76).abs() < 0.01, "ring radius {mean}");
    assert!(dist.iter().all(|&d| (2.2..4.6).contains(&d)));
    // forward · unit(centre − position): measured min 0.929, mean 0.972.
    let cos: Vec<f32> =
        cams.iter().zip(&centres).map(|(c, p)| c.camera.forward().dot((mid - *p).normalize())).collect();
    assert!(cos.iter().all(|&x| x > 0.92), "min {}", cos.iter().copied().fold(1.0, f32::min));
    assert!(cos.iter().sum::<f32>() / cos.len() as f32 > 0.96);
}

#[test]
fn writing_and_reading_back_is_exact() {
    let Some((cams, _)) = bicycle() else { return };
    let dir = tempfile::tempdir().expect("tempdir");
    let a = dir.path().join("a.json");
    write_cameras(&a, &cams).expect("write");
    let back = read_cameras(&a).expect("read back");
    assert_eq!(back, cams);
    let b = dir.path().join("b.json");
    write_cameras(&b, &back).expect("write again");
    assert_eq!(std::fs::read(&a).expect("a"), std::fs::read(&b).expect("b"));

    // A generated camera goes through its world-to-camera transform.
    let cam = Camera::look_at(Vec3::new(1.0, -2.0, 3.0), Vec3::new(0.2, 0.1, -0.3), Vec3::Y, 800, 600, 0.9);
    write_cameras(&a, &[NamedCamera::new(7, "generated", cam)]).expect("write");
    let back = read_cameras(&a).expect("read");
    assert_eq!((back[0].id, back[0].name.as_str()), (7, "generated"));
    let got = back[0].camera;
    assert!((got.center() - cam.center()).length() < 1e-5);
    assert!((got.rotation_c2w() - cam.rotation_c2w()).abs().to_cols_array().iter().all(|d| *d < 1e-6));
    let p = Vec3::new(0.4, 0.3, 0.0);
    assert!((got.project(p).expect("in view") - cam.project(p).expect("in view")).length() < 1e-3);
}

/// A valid two-camera file, as JSON values.
fn two_cameras() -> Value {
    let one = |id: u32| {
        serde_json::json!({"id": id, "img_name": format!("img{id}"), "width": 64, "height": 48,
            "position": [1.0, 2.0, 3.0], "rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            "fx": 50.0, "fy": 50.0})
    };
    Value::Array(vec![one(0), one(1)])
}

fn parse(text: &str) -> Result<Vec<NamedCamera>, CameraError> {
    parse_cameras(text.as_bytes(), Path::new("bad.json"))
}

fn with(field: &str, value: Value) -> String {
    let mut v = two_cameras();
    v[1][field] = value;
    v.to_string()
}

/// The error is an `InvalidField` of camera `index`, field `field`, and says so.
fn assert_invalid(r: Result<Vec<NamedCamera>, CameraError>, index: usize, field: &str) {
    let e = r.expect_err("must be rejected");
    let msg = e.to_string();
    assert!(msg.contains("bad.json") && msg.contains(&format!("camera {index}")) && msg.contains(field), "{msg}");
    assert!(matches!(&e, CameraError::InvalidField { index: i, field: f, .. } if *i == index && f == field), "{e:?}");
}

#[test]
fn malformed_camera_files_name_the_camera_and_the_field() {
    assert_eq!(parse(&two_cameras().to_string()).expect("valid").len(), 2);
    assert!(matches!(parse("{\"id\": 0}"), Err(CameraError::NotAList { found: "an object", .. })));
    assert!(matches!(parse("[]"), Err(CameraError::Empty { .. })));
    assert!(matches!(parse("[{\"id\": 0,"), Err(CameraError::Json { .. })));
    let mut v = two_cameras();
    v[1].as_object_mut().expect("object").remove("fx");
    let e = parse(&v.to_string()).expect_err("missing fx");
    assert!(matches!(e, CameraError::MissingField { index: 1, field: "fx", .. }), "{e:?}");
    assert!(e.to_string().contains("camera 1") && e.to_string().contains("`fx`"));

    // Python's json writes NaN as a bare token.
    let nan = two_cameras().to_string().replacen("[1.0,2.0,3.0]", "[1.0,NaN,3.0]", 1);
    assert_invalid(parse(&nan), 0, "position[1]");
    let inf = two_cameras().to_string().replacen("\"fy\":50.0", "\"fy\":-Infinity", 2);
    assert_invalid(parse(&inf), 0, "fy");
    let sheared = serde_json::json!([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    assert_invalid(parse(&with("rotation", sheared)), 1, "rotation");
    let mirrored = serde_json::json!([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    assert_invalid(parse(&with("rotation", mirrored)), 1, "rotation");
    assert_invalid(parse(&with("rotation", serde_json::json!([[1.0, 0.0, 0.0]]))), 1, "rotation");
    assert_invalid(
        parse(&with("rotation", serde_json::json!([[1.0, 0.0, 0.0], [0.0, 1.0], [0.0, 0.0, 1.0]]))),
        1,
        "rotation[1]",
    );
    assert_invalid(parse(&with("fy", serde_json::json!(0.0))), 1, "fy");
    assert_invalid(parse(&with("fx", serde_json::json!(-3.0))), 1, "fx");
    assert_invalid(parse(&with("width", serde_json::json!(100_000))), 1, "width");
    assert_invalid(parse(&with("height", serde_json::json!(0))), 1, "height");
    assert_invalid(parse(&with("height", serde_json::json!(48.5))), 1, "height");
    assert_invalid(parse(&with("img_name", serde_json::json!(3))), 1, "img_name");
    assert_invalid(parse(&with("id", serde_json::json!(-1))), 1, "id");
    assert_invalid(parse(&with("position", serde_json::json!("here"))), 1, "position");
    assert_invalid(parse("[1, 2]"), 0, "(camera)");
    // A string containing the token is data, not a number.
    let named = with("img_name", serde_json::json!("NaN and Infinity"));
    assert_eq!(parse(&named).expect("valid")[1].name, "NaN and Infinity");
    let missing = read_cameras("/nonexistent/cameras.json").expect_err("no file");
    assert!(matches!(missing, CameraError::Io { .. }) && missing.to_string().contains("/nonexistent/cameras.json"));
}

#[test]
fn orbit_cameras_look_at_the_target_from_the_radius() {
    let target = Vec3::new(1.0, 2.0, -0.5);
    let up = Vec3::new(0.1, -1.0, 0.2).normalize(); // a COLMAP-like, tilted up
    let (radius, elevation) = (2.5, 0.4f32);
    let cams = orbit(target, up, radius, elevation, 24, 320, 240, 0.9);
    assert_eq!(cams.len(), 24);
    let horizontal = |c: &Camera| {
        let d = c.center() - target;
        (d - up * d.dot(up)).normalize()
    };
    for (k, c) in cams.iter().enumerate() {
        let p = c.project(target).expect("target in front");
        assert!((p.x - 160.0).abs() < 1e-3 && (p.y - 120.0).abs() < 1e-3, "{k}: {p}");
        assert!((c.center().distance(target) - radius).abs() < 1e-5);
        assert!(((c.center() - target).dot(up) / radius - elevation.sin()).abs() < 1e-5, "elevation");
        assert!(c.project(target + up * 0.1).expect("in front").y < p.y, "up is up in the image");
        assert!((c.fov_y() - 0.9).abs() < 1e-5);
        // Evenly spaced: 15° between neighbours, a full turn.
        let next = &cams[(k + 1) % cams.len()];
        let step = horizontal(c).angle_between(horizontal(next));
        assert!((step - std::f32::consts::TAU / 24.0).abs() < 1e-4, "step {step}");
    }
}

fn two_keys() -> (Camera, Camera) {
    let a = Camera::look_at(Vec3::new(3.0, 1.0, 0.0), Vec3::ZERO, Vec3::Y, 400, 300, 0.8);
    let mut b = Camera::look_at(Vec3::new(-1.0, 2.0, 3.0), Vec3::new(0.3, 0.0, 0.2), Vec3::Y, 400, 300, 0.6);
    b.cx = 210.0;
    (a, b)
}

#[test]
fn path_interpolates_rotation_by_slerp_and_centre_linearly() {
    let (a, b) = two_keys();
    let path = CameraPath::new(vec![a, b], vec![0.0, 1.0]).expect("path");
    assert_eq!(path.at(0.0), a);
    assert_eq!(path.at(1.0), b);
    assert_eq!(path.at(-2.0), a);
    assert_eq!(path.at(7.0), b);
    let (qa, qb) = (camera_rotation(&a), camera_rotation(&b));
    let total = qa.angle_between(qb);
    assert!(total > 0.5, "the keys differ by {total} rad");
    for s in [0.1f32, 0.25, 0.5, 0.8] {
        let c = path.at(s);
        let q = camera_rotation(&c);
        assert!((qa.angle_between(q) - s * total).abs() < 1e-4, "angle from a at {s}");
        assert!((q.angle_between(qb) - (1.0 - s) * total).abs() < 1e-4, "angle to b at {s}");
        assert!((c.center() - a.center().lerp(b.center(), s)).length() < 1e-5);
        assert!((c.fy - (a.fy + s * (b.fy - a.fy))).abs() < 1e-3 && (c.cx - (200.0 + 10.0 * s)).abs() < 1e-4);
    }
    // More keys, uneven times: t = 2 is halfway between the keys at 1 and 3.
    let c = Camera::look_at(Vec3::new(0.0, 4.0, -3.0), Vec3::ZERO, Vec3::Y, 400, 300, 0.8);
    let path = CameraPath::new(vec![a, b, c], vec![0.0, 1.0, 3.0]).expect("path");
    assert_eq!(path.at(1.0), b);
    let mid = path.at(2.0);
    assert!((mid.center() - 0.5 * (b.center() + c.center())).length() < 1e-5);
    let (q1, qm, q2) = (camera_rotation(&b), camera_rotation(&mid), camera_rotation(&c));
    assert!((q1.angle_between(qm) - q2.angle_between(qm)).abs() < 1e-4);
    assert!(CameraPath::new(vec![a, b], vec![0.0, 0.0]).is_err());
    assert!(CameraPath::new(vec![a], vec![0.0, 1.0]).is_err());
    assert!(CameraPath::new(Vec::new(), Vec::new()).is_err());
}

#[test]
fn evaluation_trajectories_join_seeded_pairs_of_distinct_training_views() {
    let Some((named, _)) = bicycle() else { return };
    let cams: Vec<Camera> = named.iter().map(|c| c.camera).collect();
    let index_of = |c: &Camera| cams.iter().position(|k| k == c).expect("an endpoint is a training view");
    let runs = evaluation_trajectories(&cams, 15, 50, 42).expect("trajectories");
    assert_eq!(runs.len(), 15);
    let mut pairs = std::collections::HashSet::new();
    for run in &runs {
        assert_eq!(run.len(), 50);
        let (i, j) = (index_of(&run[0]), index_of(&run[49]));
        assert_ne!(i, j, "distinct endpoints");
        assert!(pairs.insert((i.min(j), i.max(j))), "pair repeated");
        // Centres move along the straight line between the two views, evenly.
        for (k, c) in run.iter().enumerate() {
            let want = cams[i].center().lerp(cams[j].center(), k as f32 / 49.0);
            assert!((c.center() - want).length() < 1e-4);
        }
    }
    assert_eq!(evaluation_trajectories(&cams, 15, 50, 42).expect("again"), runs, "deterministic per seed");
    assert_ne!(evaluation_trajectories(&cams, 15, 50, 43).expect("other seed"), runs);
    assert!(evaluation_trajectories(&cams[..1], 15, 50, 42).is_err());
    // Two cameras: the only pair, repeated.
    assert_eq!(evaluation_trajectories(&cams[..2], 3, 5, 1).expect("two").len(), 3);
}

#[test]
fn covering_cameras_hold_the_box_and_see_every_surface_from_all_sides() {
    let bounds = Aabb { min: Vec3::new(-1.0, 0.0, -2.0), max: Vec3::new(1.0, 1.5, 2.0) };
    let (lo, hi, centre) = (bounds.min, bounds.max, bounds.center());
    let cams = covering_cameras(bounds, Vec3::Y, 12, 32, 320, 240);
    assert_eq!(cams.len(), 4 * 12 + 32);
    let r = 0.5 * bounds.size().length();
    for c in &cams {
        let p = c.project(centre).expect("centre in front");
        assert!((p.x - 160.0).abs() < 1e-2 && (p.y - 120.0).abs() < 1e-2, "the centre is not centred: {p}");
        for k in 0..8 {
            let corner = Vec3::new([lo.x, hi.x][k & 1], [lo.y, hi.y][(k >> 1) & 1], [lo.z, hi.z][(k >> 2) & 1]);
            let p = c.project(corner).expect("corner in front of the near plane");
            assert!((0.0..320.0).contains(&p.x) && (0.0..240.0).contains(&p.y), "corner outside the image: {p}");
        }
        assert!(((c.center() - centre).length() - COVERING_VIEW_DISTANCE * r).abs() < 1e-3);
    }
    // Points on a sphere inside the box: each one, underside included, faces at least three
    // cameras head-on (cos > 0.5), which for a convex body means seen.
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    for k in 0..400 {
        let h = 1.0 - 2.0 * (k as f32 + 0.5) / 400.0;
        let n = Vec3::new(
            (1.0 - h * h).sqrt() * (golden * k as f32).cos(),
            h,
            (1.0 - h * h).sqrt() * (golden * k as f32).sin(),
        );
        let p = centre + 0.7 * n;
        let seeing =
            cams.iter().filter(|c| n.dot((c.center() - p).normalize()) > 0.5 && c.project(p).is_some()).count();
        assert!(seeing >= 3, "normal {n} seen by {seeing}");
    }
}
