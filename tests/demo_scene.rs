//! The embedded demo scene through the public API: size, determinism, Gaussians exactly on
//! the returned mesh, well-formed parameters, and the mesh's OBJ round trip.

use std::sync::OnceLock;

use bevy_splat_weather::demo::{DemoScene, DemoSceneOptions, build_demo_scene};
use bevy_splat_weather::glam::Vec3;
use bevy_splat_weather::mesh::{TriangleMesh, parse_obj};
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::splat::GaussianCloud;

/// Gaussians checked against the mesh by brute force (each visits every triangle).
const ON_MESH_SAMPLE: usize = 500;
/// A centre counts as on the mesh within this distance, metres (f32 rounding of a
/// barycentric combination of coordinates of a few metres is ~1e-6).
const ON_MESH_TOLERANCE: f32 = 1e-4;

fn default_scene() -> &'static DemoScene {
    static SCENE: OnceLock<DemoScene> = OnceLock::new();
    SCENE.get_or_init(|| build_demo_scene(&DemoSceneOptions::default()))
}

fn cloud_bits(c: &GaussianCloud) -> Vec<u32> {
    let vecs = [&c.positions, &c.log_scales, &c.sh_dc, &c.sh_rest];
    let mut bits: Vec<u32> = vecs.iter().flat_map(|v| v.iter().flat_map(|p| p.to_array())).map(f32::to_bits).collect();
    bits.extend(c.rotations.iter().flat_map(|q| q.to_array()).map(f32::to_bits));
    bits.extend(c.opacity_logits.iter().map(|o| o.to_bits()));
    bits.push(u32::from(c.sh_degree));
    bits
}

fn mesh_bits(m: &TriangleMesh) -> (Vec<u32>, Vec<[u32; 3]>) {
    (m.positions.iter().flat_map(|p| p.to_array()).map(f32::to_bits).collect(), m.indices.clone())
}

#[test]
fn default_scene_has_between_30k_and_80k_gaussians_and_every_part_is_covered() {
    let scene = default_scene();
    let n = scene.cloud.len();
    assert!((30_000..=80_000).contains(&n), "{n} Gaussians");
    assert_eq!(n, DemoSceneOptions::default().target_gaussians);
    assert!(scene.cloud.is_consistent() && scene.cloud.sh_degree == 0);
    for part in &scene.parts {
        println!("{:>14}: {:>6} Gaussians, {:>5} triangles", part.name, part.gaussians.len(), part.triangles.len());
        assert!(part.gaussians.len() >= 2_500, "{} has {} Gaussians", part.name, part.gaussians.len());
    }
    assert_eq!(scene.parts.last().map(|p| p.gaussians.end), Some(n));
    assert_eq!(scene.parts.last().map(|p| p.triangles.end), Some(scene.mesh.triangle_count()));
}

#[test]
fn same_seed_gives_a_bit_identical_scene_and_another_seed_does_not() {
    let opts = DemoSceneOptions { seed: 7, target_gaussians: 30_000 };
    let (a, b) = (build_demo_scene(&opts), build_demo_scene(&opts));
    assert_eq!(cloud_bits(&a.cloud), cloud_bits(&b.cloud));
    assert_eq!(mesh_bits(&a.mesh), mesh_bits(&b.mesh));
    let c = build_demo_scene(&DemoSceneOptions { seed: 8, ..opts });
    assert_ne!(cloud_bits(&a.cloud), cloud_bits(&c.cloud));
    assert_ne!(mesh_bits(&a.mesh), mesh_bits(&c.mesh));
}

#[test]
fn gaussian_centres_lie_on_the_mesh() {
    let scene = default_scene();
    let mut rng = SplitMix64::new(11);
    let n = u32::try_from(scene.cloud.len()).expect("fits u32");
    let mut worst = 0.0f32;
    for _ in 0..ON_MESH_SAMPLE {
        let p = scene.cloud.positions[rng.below(n) as usize];
        let (_, d, _) = scene.mesh.closest_point(p).expect("non-empty mesh");
        worst = worst.max(d);
    }
    assert!(worst < ON_MESH_TOLERANCE, "farthest sampled centre is {worst} m from the mesh");
}

#[test]
fn gaussians_are_finite_unit_rotated_flat_discs_with_colours_in_unit_range() {
    let c = &default_scene().cloud;
    let stats = c.stats();
    assert_eq!((stats.non_finite, stats.zero_quaternions), (0, 0));
    for i in 0..c.len() {
        assert!((c.rotations[i].length() - 1.0).abs() < 1e-5, "|q| of {i}");
        let rgb = c.base_color(i);
        assert!(rgb.cmpge(Vec3::ZERO).all() && rgb.cmple(Vec3::ONE).all(), "colour {rgb} of {i}");
        let s = c.scale(i);
        assert!(s.z * 5.0 < s.x.min(s.y), "disc {i} is not flat: {s}");
        assert!((0.89..0.99).contains(&c.opacity(i)), "opacity of {i}");
    }
}

#[test]
fn the_ground_is_the_lowest_thing_in_the_cloud() {
    let scene = default_scene();
    let ground = scene.parts.iter().find(|p| p.name == "ground").expect("a ground part");
    let ground_min =
        ground.triangles.clone().flat_map(|t| scene.mesh.triangle(t)).map(|v| v.y).fold(f32::INFINITY, f32::min);
    let cloud_min = scene.cloud.bounds().expect("non-empty").min.y;
    assert!((cloud_min - ground_min).abs() < 0.01, "cloud min y {cloud_min}, ground min y {ground_min}");
    for part in scene.parts.iter().filter(|p| p.name != "ground") {
        let lowest = part.gaussians.clone().map(|i| scene.cloud.positions[i].y).fold(f32::INFINITY, f32::min);
        assert!(lowest >= ground_min, "{} reaches {lowest}, below the ground's {ground_min}", part.name);
    }
    let bounds = scene.mesh.bounds().expect("non-empty");
    assert!(bounds.size().x > 5.9 && bounds.size().z > 5.9 && bounds.max.y > 2.5, "{bounds:?}");
}

#[test]
fn closed_shapes_of_the_mesh_are_closed() {
    let scene = default_scene();
    for part in scene.parts.iter().filter(|p| p.name != "ground") {
        let sub = TriangleMesh {
            positions: scene.mesh.positions.clone(),
            indices: scene.mesh.indices[part.triangles.clone()].to_vec(),
        };
        assert!(sub.is_closed() && sub.has_consistent_winding(), "{} is not a closed surface", part.name);
        assert!(sub.signed_volume() > 0.0, "{} is wound inward", part.name);
    }
}

#[test]
fn demo_mesh_survives_an_obj_round_trip() {
    let mesh = &default_scene().mesh;
    let back = parse_obj(&mesh.to_obj_string(), "demo.obj").expect("own output parses");
    assert_eq!(mesh_bits(&back), mesh_bits(mesh));
}
