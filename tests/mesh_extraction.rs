//! Collision-mesh extraction (depth → sparse TSDF → marching cubes → clean-up) against
//! analytic truth: ray-cast depth maps of a sphere and a box, splat scenes of dense small
//! Gaussians on those surfaces rendered by our rasteriser, and the real fox.ply.

mod common;

use bevy_splat_weather::extract::cache::mesh_for_scene;
use bevy_splat_weather::extract::{
    DepthMap, ExtractError, ExtractOptions, ExtractReport, Units, extract_mesh, extract_mesh_from_depth_maps,
    scene_bounds,
};
use bevy_splat_weather::glam::{Quat, Vec3};
use bevy_splat_weather::mesh::{CollisionMesh, load_collision_mesh};
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::scene::Camera;
use bevy_splat_weather::scene::camera::covering_cameras;
use bevy_splat_weather::splat::{self, Aabb, GaussianCloud, LoadOptions, SplatFormat, logit};

/// The accuracy bound: Chamfer p95 within 1.5 voxels of the analytic surface.
const CHAMFER_P95_VOXELS: f32 = 1.5;

fn no_progress() -> impl FnMut(bevy_splat_weather::extract::Stage, usize, usize) {
    |_, _, _| {}
}

fn percentile(mut v: Vec<f32>, q: f32) -> f32 {
    v.sort_by(f32::total_cmp);
    v[((v.len() - 1) as f32 * q).round() as usize]
}

/// An analytic shape: signed distance and ray intersection (nearest t > 0).
#[derive(Clone, Copy)]
enum Shape {
    Sphere { centre: Vec3, radius: f32 },
    Box { min: Vec3, max: Vec3 },
}

impl Shape {
    fn sdf(self, p: Vec3) -> f32 {
        match self {
            Shape::Sphere { centre, radius } => (p - centre).length() - radius,
            Shape::Box { min, max } => {
                let (c, h) = (0.5 * (min + max), 0.5 * (max - min));
                let q = (p - c).abs() - h;
                q.max(Vec3::ZERO).length() + q.max_element().min(0.0)
            }
        }
    }

    fn hit(self, o: Vec3, d: Vec3) -> Option<f32> {
        match self {
            Shape::Sphere { centre, radius } => {
                let oc = o - centre;
                let b = oc.dot(d);
                let disc = b * b - (oc.length_squared() - radius * radius);
                (disc >= 0.0).then(|| -b - disc.sqrt()).filter(|&t| t > 0.0)
            }
            Shape::Box { min, max } => {
                let inv = d.recip();
                let (t0, t1) = ((min - o) * inv, (max - o) * inv);
                let (near, far) = (t0.min(t1).max_element(), t0.max(t1).min_element());
                (near <= far && near > 0.0).then_some(near)
            }
        }
    }

    /// Ray-cast depth (camera z) through every pixel centre.
    fn depth_map(self, cam: &Camera) -> DepthMap {
        let (o, fwd) = (cam.center(), cam.forward());
        let mut depth = Vec::with_capacity((cam.width * cam.height) as usize);
        for y in 0..cam.height {
            for x in 0..cam.width {
                let d = cam.ray_direction(x as f32 + 0.5, y as f32 + 0.5);
                depth.push(self.hit(o, d).map_or(0.0, |t| t * d.dot(fwd)));
            }
        }
        DepthMap { width: cam.width, height: cam.height, depth }
    }

    fn bounds(self) -> Aabb {
        match self {
            Shape::Sphere { centre, radius } => Aabb { min: centre - radius, max: centre + radius },
            Shape::Box { min, max } => Aabb { min, max },
        }
    }

    /// Points spread over the surface.
    fn surface_samples(self, n: usize) -> Vec<Vec3> {
        let mut rng = SplitMix64::new(17);
        let dir = |rng: &mut SplitMix64| Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32()).normalize();
        match self {
            Shape::Sphere { centre, radius } => (0..n).map(|_| centre + radius * dir(&mut rng)).collect(),
            Shape::Box { .. } => {
                // Project random points of a big sphere onto the box along the ray to its centre.
                let c = self.bounds().center();
                (0..n)
                    .map(|_| {
                        let d = dir(&mut rng);
                        let t = self.hit(c + 100.0 * d, -d).expect("ray at the centre hits");
                        c + 100.0 * d - t * d
                    })
                    .collect()
            }
        }
    }
}

/// (p95 of mesh vertex → surface, p95 of surface → mesh), scene units.
fn chamfer_p95(mesh: &CollisionMesh, shape: Shape) -> (f32, f32) {
    let to_surface: Vec<f32> = mesh.mesh().positions.iter().map(|&p| shape.sdf(p).abs()).collect();
    let samples = shape.surface_samples(4000);
    let to_mesh: Vec<f32> = mesh.closest_points(&samples).iter().map(|h| h.distance).collect();
    (percentile(to_surface, 0.95), percentile(to_mesh, 0.95))
}

fn views(shape: Shape, rings: u32, sphere: u32, size: u32) -> Vec<(Camera, DepthMap)> {
    covering_cameras(shape.bounds(), Vec3::Y, rings, sphere, size, size)
        .into_iter()
        .map(|c| {
            let d = shape.depth_map(&c);
            (c, d)
        })
        .collect()
}

fn options(resolution: u32) -> ExtractOptions {
    ExtractOptions { image_size: Some(128), ring_views: 6, sphere_views: 14, ..ExtractOptions::default() }
        .with_resolution(resolution)
}

fn check_accuracy(report: &ExtractReport, shape: Shape, what: &str) -> CollisionMesh {
    let mesh = CollisionMesh::new(report.mesh.clone()).expect("usable mesh");
    let (a, b) = chamfer_p95(&mesh, shape);
    let bound = CHAMFER_P95_VOXELS * report.voxel;
    eprintln!(
        "{what}: {} triangles, Chamfer p95 {a:.4} / {b:.4} (bound {bound:.4}, voxel {:.4})",
        report.triangles, report.voxel
    );
    assert!(a <= bound && b <= bound, "{what}: Chamfer p95 mesh→surface {a}, surface→mesh {b}, bound {bound}");
    mesh
}

#[test]
fn ray_cast_sphere_fuses_to_a_watertight_sphere_within_1_5_voxels() {
    let shape = Shape::Sphere { centre: Vec3::new(0.1, -0.2, 0.3), radius: 1.0 };
    let report =
        extract_mesh_from_depth_maps(&views(shape, 6, 14, 128), shape.bounds(), &options(64), &mut no_progress())
            .expect("extract");
    check_accuracy(&report, shape, "ray-cast sphere");
    assert!(report.mesh.is_closed() && report.mesh.has_consistent_winding(), "watertight");
    assert_eq!(report.components_kept, 1);
    assert!(report.mesh.signed_volume() > 0.0, "outward normals");
    // Vertex normals point away from the centre.
    let Shape::Sphere { centre, .. } = shape else { unreachable!() };
    let aligned =
        report.mesh.positions.iter().zip(&report.normals).filter(|(p, n)| n.dot((**p - centre).normalize()) > 0.9);
    assert!(aligned.count() as f32 > 0.99 * report.vertices as f32);
}

#[test]
fn ray_cast_box_fuses_within_1_5_voxels() {
    let shape = Shape::Box { min: Vec3::new(-1.0, -0.6, -0.8), max: Vec3::new(1.0, 0.6, 0.8) };
    let report =
        extract_mesh_from_depth_maps(&views(shape, 6, 14, 128), shape.bounds(), &options(64), &mut no_progress())
            .expect("extract");
    check_accuracy(&report, shape, "ray-cast box");
    assert!(report.mesh.is_closed());
}

/// Dense small flat Gaussians tangent to a surface: `points` with their normals.
fn splat_surface(points: &[(Vec3, Vec3)], tangent_sigma: f32) -> GaussianCloud {
    let mut cloud = GaussianCloud::with_degree(0);
    let log_scale = Vec3::new(tangent_sigma.ln(), tangent_sigma.ln(), (0.1 * tangent_sigma).ln());
    for &(p, n) in points {
        cloud.push(p, log_scale, Quat::from_rotation_arc(Vec3::Z, n), logit(0.95), Vec3::splat(0.5), &[]);
    }
    cloud
}

fn splat_sphere(centre: Vec3, radius: f32, n: usize) -> GaussianCloud {
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    let points: Vec<(Vec3, Vec3)> = (0..n)
        .map(|k| {
            let h = 1.0 - 2.0 * (k as f32 + 0.5) / n as f32;
            let r = (1.0 - h * h).sqrt();
            let a = golden * k as f32;
            let d = Vec3::new(r * a.cos(), h, r * a.sin());
            (centre + radius * d, d)
        })
        .collect();
    let spacing = (4.0 * std::f32::consts::PI / n as f32).sqrt() * radius;
    splat_surface(&points, 0.7 * spacing)
}

fn splat_box(min: Vec3, max: Vec3, spacing: f32) -> GaussianCloud {
    let mut points = Vec::new();
    for axis in 0..3 {
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        let (nu, nv) = (((max[u] - min[u]) / spacing) as usize, ((max[v] - min[v]) / spacing) as usize);
        for side in [min[axis], max[axis]] {
            let mut normal = Vec3::ZERO;
            normal[axis] = if side == min[axis] { -1.0 } else { 1.0 };
            for i in 0..=nu {
                for j in 0..=nv {
                    let mut p = Vec3::ZERO;
                    p[axis] = side;
                    p[u] = min[u] + (max[u] - min[u]) * i as f32 / nu as f32;
                    p[v] = min[v] + (max[v] - min[v]) * j as f32 / nv as f32;
                    points.push((p, normal));
                }
            }
        }
    }
    splat_surface(&points, 0.7 * spacing)
}

#[test]
fn splat_sphere_gives_a_watertight_mesh_within_1_5_voxels() {
    let shape = Shape::Sphere { centre: Vec3::ZERO, radius: 1.0 };
    let cloud = splat_sphere(Vec3::ZERO, 1.0, 20_000);
    let report = extract_mesh(&cloud, &[], &options(48), &mut no_progress()).expect("extract");
    check_accuracy(&report, shape, "splat sphere");
    assert!(report.mesh.is_closed(), "watertight");
    assert_eq!(report.views, 4 * 6 + 14);
}

#[test]
fn splat_box_gives_a_mesh_within_1_5_voxels() {
    let (min, max) = (Vec3::new(-1.0, -0.6, -0.8), Vec3::new(1.0, 0.6, 0.8));
    let cloud = splat_box(min, max, 0.025);
    let report = extract_mesh(&cloud, &[], &options(48), &mut no_progress()).expect("extract");
    check_accuracy(&report, Shape::Box { min, max }, "splat box");
}

#[test]
fn fox_gives_a_non_empty_mesh_inside_the_splat_bounds() {
    let Some(path) = common::testdata("splats/fox.ply") else { return };
    let cloud = splat::read_splat_file(&path, LoadOptions::default()).expect("fox.ply").cloud;
    let report = extract_mesh(&cloud, &[], &options(96), &mut no_progress()).expect("extract");
    assert!(report.triangles > 5_000 && report.components_kept >= 1, "{} triangles", report.triangles);
    let b = cloud.bounds().expect("bounds");
    let pad = Vec3::splat(report.trunc + report.voxel);
    let outside = report.mesh.positions.iter().filter(|p| (p.cmplt(b.min - pad) | p.cmpgt(b.max + pad)).any()).count();
    assert_eq!(outside, 0, "vertices outside the splat centres' bounds {b:?} padded by {pad}");
    // The surface is where the splats are: most vertices lie near an opaque Gaussian centre.
    let cell = 2.0 * report.voxel;
    let key = |p: Vec3| (p / cell).floor().as_ivec3();
    let mut grid = std::collections::HashSet::new();
    for i in (0..cloud.len()).filter(|&i| cloud.opacity(i) > 0.3) {
        grid.insert(key(cloud.positions[i]));
    }
    let near = report.mesh.positions.iter().filter(|&&p| {
        let k = key(p);
        (-1..=1).any(|x| {
            (-1..=1).any(|y| (-1..=1).any(|z| grid.contains(&(k + bevy_splat_weather::glam::IVec3::new(x, y, z)))))
        })
    });
    let share = near.count() as f32 / report.vertices as f32;
    assert!(share > 0.9, "only {:.1} % of vertices within ~2 voxels of an opaque splat", 100.0 * share);
}

#[test]
fn views_that_see_nothing_are_a_clear_error() {
    let cloud = splat_sphere(Vec3::ZERO, 1.0, 2_000);
    // Cameras 10 units out, looking further away from the sphere.
    let cams: Vec<Camera> = (0..5)
        .map(|k| {
            let dir = Vec3::new((k as f32).cos(), 0.3, (k as f32).sin()).normalize();
            Camera::look_at(10.0 * dir, 20.0 * dir, Vec3::Y, 32, 32, 1.0)
        })
        .collect();
    let err = extract_mesh(&cloud, &cams, &options(32), &mut no_progress()).expect_err("nothing seen");
    assert!(matches!(err, ExtractError::NothingSeen { views: 5, .. }), "{err:?}");
    assert!(err.to_string().contains("none of the 5 views sees any surface"), "{err}");
    // Depth maps without a single valid pixel: the same error.
    let shape = Shape::Sphere { centre: Vec3::ZERO, radius: 1.0 };
    let empty: Vec<(Camera, DepthMap)> = views(shape, 2, 3, 16)
        .into_iter()
        .map(|(c, d)| (c, DepthMap { depth: vec![0.0; d.depth.len()], ..d }))
        .collect();
    let err =
        extract_mesh_from_depth_maps(&empty, shape.bounds(), &options(32), &mut no_progress()).expect_err("empty");
    assert!(err.to_string().contains(&format!("none of the {} views", empty.len())), "{err}");
}

#[test]
fn a_4096_cubed_grid_allocates_only_blocks_near_the_surface() {
    let (centre, radius) = (Vec3::new(0.2, 0.1, -0.3), 0.5);
    let shape = Shape::Sphere { centre, radius };
    let fused = views(shape, 1, 3, 24); // 7 views of 24² pixels
    // voxel = 1/4096 of the scene (4096³ ≈ 6.9e10 voxels dense, 550 GB at 8 bytes), trunc 2 voxels.
    let opts = ExtractOptions {
        trunc: 2.0 / 4096.0,
        min_component_triangles: 1,
        max_components: None,
        silhouette_erosion: 0,
        ..options(4096)
    };
    let report = extract_mesh_from_depth_maps(&fused, shape.bounds(), &opts, &mut no_progress()).expect("extract");
    let dense_blocks = (4096u64 / 8).pow(3);
    assert!((report.blocks as u64) < dense_blocks / 10_000, "{} blocks of {dense_blocks}", report.blocks);
    assert!(report.grid_bytes < 256 << 20, "{} bytes", report.grid_bytes);
    // Each valid pixel allocates the few blocks around its point: bounded by pixels × 8.
    let pixels: usize = fused.iter().map(|(_, d)| d.valid_pixels()).sum();
    assert!(report.blocks <= 8 * pixels, "{} blocks for {pixels} pixels", report.blocks);
    assert!(report.triangles > 0);
}

#[test]
fn grid_memory_grows_with_the_surface_not_the_volume() {
    let shape = Shape::Sphere { centre: Vec3::ZERO, radius: 1.0 };
    let fused = views(shape, 4, 10, 160);
    let blocks = |res: u32| {
        extract_mesh_from_depth_maps(&fused, shape.bounds(), &options(res), &mut no_progress()).expect("extract").blocks
    };
    let (coarse, fine) = (blocks(32), blocks(64));
    let ratio = fine as f32 / coarse as f32;
    // Halving the voxel: a surface needs ~4× the blocks, a dense volume 8×.
    assert!((3.0..5.5).contains(&ratio), "{coarse} → {fine} blocks, ×{ratio}");
}

#[test]
fn the_grid_refuses_to_outgrow_its_memory_limit() {
    let shape = Shape::Sphere { centre: Vec3::ZERO, radius: 1.0 };
    let opts = ExtractOptions { max_grid_bytes: 64 << 10, ..options(64) }; // 16 blocks
    let err = extract_mesh_from_depth_maps(&views(shape, 2, 2, 64), shape.bounds(), &opts, &mut no_progress())
        .expect_err("limit");
    assert!(err.to_string().contains("more than 16 blocks"), "{err}");
}

#[test]
fn bad_options_are_rejected_by_name() {
    let shape = Shape::Sphere { centre: Vec3::ZERO, radius: 1.0 };
    let fused = views(shape, 1, 1, 16);
    for (opts, field) in [
        (ExtractOptions { voxel: 0.0, ..options(32) }, "voxel"),
        (ExtractOptions { trunc: 0.001, ..options(32) }, "trunc"),
        (ExtractOptions { min_alpha: 1.5, ..options(32) }, "min_alpha"),
        (ExtractOptions { depth_trunc: Some(-1.0), ..options(32) }, "depth_trunc"),
    ] {
        let err = extract_mesh_from_depth_maps(&fused, shape.bounds(), &opts, &mut no_progress()).expect_err(field);
        assert!(err.to_string().contains(&format!("`{field}`")), "{err}");
    }
}

#[test]
fn scene_units_take_the_voxel_as_given() {
    let shape = Shape::Sphere { centre: Vec3::ZERO, radius: 1.0 };
    let opts = ExtractOptions { voxel: 0.05, trunc: 0.2, units: Units::Scene, ..options(32) };
    let report = extract_mesh_from_depth_maps(&views(shape, 3, 6, 96), shape.bounds(), &opts, &mut no_progress())
        .expect("extract");
    assert_eq!((report.voxel, report.trunc), (0.05, 0.2));
    let normalised =
        extract_mesh_from_depth_maps(&views(shape, 3, 6, 96), shape.bounds(), &options(40), &mut no_progress())
            .expect("extract");
    assert!((normalised.voxel - 2.0 / 40.0).abs() < 1e-6, "1/40 of the 2-unit scene");
}

#[test]
fn the_cache_reuses_a_mesh_for_the_same_scene_and_options() {
    let dir = tempfile::tempdir().expect("temp dir");
    let scene = dir.path().join("ball.ply");
    let cloud = splat_sphere(Vec3::new(0.0, 1.0, 0.0), 0.5, 4_000);
    splat::write_splat_file(&scene, &cloud, SplatFormat::InriaPly).expect("write scene");
    let cloud = splat::read_splat_file(&scene, LoadOptions::default()).expect("read scene").cloud;
    let cache = dir.path().join("cache");
    let opts = options(32);
    let first = mesh_for_scene(&scene, &cloud, &[], &opts, &cache, &mut no_progress()).expect("extract");
    assert!(!first.reused && first.report.is_some() && first.path.starts_with(&cache));
    let second = mesh_for_scene(&scene, &cloud, &[], &opts, &cache, &mut no_progress()).expect("reuse");
    assert!(second.reused && second.report.is_none());
    assert_eq!(second.path, first.path);
    assert_eq!(second.mesh.mesh(), first.mesh.mesh(), "the cached file holds the same mesh");
    let other = mesh_for_scene(&scene, &cloud, &[], &options(24), &cache, &mut no_progress()).expect("new options");
    assert!(!other.reused && other.path != first.path);
    // A damaged cache file is rebuilt rather than trusted.
    std::fs::write(&first.path, b"glTF junk").expect("damage");
    let rebuilt = mesh_for_scene(&scene, &cloud, &[], &opts, &cache, &mut no_progress()).expect("rebuild");
    assert!(!rebuilt.reused && load_collision_mesh(&rebuilt.path).is_ok());
}

#[cfg(feature = "cli")]
fn cli(args: &[&str], cache: &std::path::Path) -> (bool, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_splat-weather"))
        .args(args)
        .env("SPLAT_WEATHER_CACHE", cache)
        .output()
        .expect("run splat-weather");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out.status.success(), text)
}

#[cfg(feature = "cli")]
#[test]
fn cli_mesh_writes_a_loadable_mesh_and_simulate_reuses_the_auto_mesh() {
    let dir = tempfile::tempdir().expect("temp dir");
    let scene = dir.path().join("ball.ply");
    splat::write_splat_file(&scene, &splat_sphere(Vec3::new(0.0, 0.6, 0.0), 0.5, 3_000), SplatFormat::InriaPly)
        .expect("write scene");
    let cache = dir.path().join("cache");
    let scene_arg = scene.to_str().expect("utf-8 path");
    for ext in ["glb", "ply"] {
        let out = dir.path().join(format!("ball-mesh.{ext}"));
        let (ok, text) = cli(
            &[
                "mesh",
                "--scene",
                scene_arg,
                "--voxel",
                "0.03",
                "--image-size",
                "64",
                "--out",
                out.to_str().expect("utf-8"),
            ],
            &cache,
        );
        assert!(ok, "{text}");
        assert!(text.contains("vertices") && text.contains("components kept") && text.contains("time:"), "{text}");
        let mesh = load_collision_mesh(&out).expect("written mesh loads");
        assert!(mesh.triangle_count() > 100);
    }
    let (ok, text) = cli(&["mesh", "--scene", scene_arg, "--out", "x.stl"], &cache);
    assert!(!ok && text.contains(".glb or .ply"), "{text}");
    let traj = dir.path().join("t.wtraj");
    let traj_arg = traj.to_str().expect("utf-8");
    // Without --mesh, simulate extracts (and caches) the automatic mesh.
    let sim = ["simulate", "--scene", scene_arg, "--frames", "2", "--out", traj_arg];
    let (ok, first) = cli(&sim, &cache);
    assert!(ok && first.contains("mesh:     extracted"), "{first}");
    assert!(first.contains("collider: auto (extracted from the splats, cached)"), "{first}");
    let (ok, second) = cli(&[&sim[..], &["--mesh", "auto"]].concat(), &cache);
    assert!(ok && second.contains("mesh:     reused"), "{second}");
    // `render` of that run takes the same cached mesh by default.
    let frames = dir.path().join("frames");
    let render = ["render", "--scene", scene_arg, "--traj", traj_arg, "--size", "32x24", "--out"];
    let (ok, text) = cli(&[&render[..], &[frames.to_str().expect("utf-8")]].concat(), &cache);
    assert!(ok && text.contains("mesh:     reused"), "{text}");
    // `--mesh none`: only the ground, said so, nothing extracted.
    let (ok, ground) = cli(&[&sim[..], &["--mesh", "none"]].concat(), &cache);
    assert!(ok && ground.contains("collider: none (only the ground plane collides)"), "{ground}");
    assert!(!ground.contains("mesh:     "), "{ground}");
}

#[test]
fn a_few_floaters_do_not_set_the_normalised_units() {
    let mut cloud = splat_sphere(Vec3::ZERO, 1.0, 2_000);
    for k in 0..5 {
        cloud.push(Vec3::splat(1000.0 + k as f32), Vec3::splat(-4.0), Quat::IDENTITY, 0.0, Vec3::ZERO, &[]);
    }
    let b = scene_bounds(&cloud).expect("bounds");
    assert!(b.min.cmpge(Vec3::splat(-1.0)).all() && b.max.cmple(Vec3::splat(1.0)).all(), "{b:?}");
    assert!(b.size().min_element() > 1.9, "{b:?}: the 0.5 % quantiles still span the sphere");
}

/// Snow falling over a splat block lands on the block's top with the extracted mesh (the
/// purpose of `--mesh auto`), and falls through it to the ground without a mesh (the scene's
/// Gaussians are stationary mass only inside a mesh's bounds).
#[test]
fn snow_settles_on_the_extracted_mesh_of_a_splat_block() {
    use bevy_splat_weather::effects::builtin_preset;
    use bevy_splat_weather::effects::simulation::{SimulationSetup, WeatherSimulation, prepare_scene};
    use bevy_splat_weather::scene::ground::{GroundOptions, UpAxis};

    let top = 0.4;
    let mut cloud = splat_box(Vec3::new(-0.3, 0.0, -0.3), Vec3::new(0.3, top, 0.3), 0.025);
    let ground: Vec<(Vec3, Vec3)> = (0..=80)
        .flat_map(|i| {
            (0..=80).map(move |j| (Vec3::new(-1.0 + i as f32 * 0.025, 0.0, -1.0 + j as f32 * 0.025), Vec3::Y))
        })
        .collect();
    let ground = splat_surface(&ground, 0.02);
    for i in 0..ground.len() {
        cloud.push(
            ground.positions[i],
            ground.log_scales[i],
            ground.rotations[i],
            ground.opacity_logits[i],
            ground.sh_dc[i],
            &[],
        );
    }
    let report = extract_mesh(&cloud, &[], &options(64), &mut no_progress()).expect("extract");
    let mesh = CollisionMesh::new(report.mesh).expect("collision mesh");

    let mut preset = builtin_preset("snowfall").expect("preset");
    preset.grid_resolution = 32;
    preset.emitter.rate = bevy_splat_weather::effects::EmissionRate::PerBatch(100);
    // Above the block's footprint (x, z in [-0.3, 0.3] map to about [0.35, 0.65] in the box).
    preset.emitter.region.min = Vec3::new(0.42, 0.42, 0.42);
    preset.emitter.region.max = Vec3::new(0.58, 0.47, 0.58);
    let ground_options = GroundOptions { up: Some(UpAxis::PosY), ..GroundOptions::default() };
    let freezes_with = |mesh: Option<&CollisionMesh>, frames: u32| {
        let prepared = prepare_scene(&cloud, mesh, &ground_options).expect("prepare");
        let mut sim = WeatherSimulation::new(SimulationSetup {
            preset: &preset,
            frame: prepared.frame,
            stationary: &prepared.stationary,
            mesh: mesh.cloned(),
            footprint: None,
            seed: 3,
        })
        .expect("simulation");
        let mut heights = Vec::new();
        for _ in 0..frames {
            heights.extend(sim.step().expect("step").record.freezes.iter().map(|e| e.position.y));
        }
        heights
    };
    let on_mesh = freezes_with(Some(&mesh), 70);
    assert!(on_mesh.len() > 100, "only {} froze", on_mesh.len());
    let on_top = on_mesh.iter().filter(|&&y| (y - top).abs() < 0.06).count();
    assert!(on_top * 10 >= on_mesh.len() * 9, "{on_top} of {} landed on the block top", on_mesh.len());
    // Without the mesh the snow has twice as far to fall.
    let no_mesh = freezes_with(None, 130);
    assert!(!no_mesh.is_empty());
    assert!(no_mesh.iter().all(|&y| y < 0.05), "without a mesh the snow reaches the ground");
}
