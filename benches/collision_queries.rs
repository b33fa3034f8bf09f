//! Closest-point, inside and snap queries per second on the demo scene's collision mesh: the
//! BVH (one thread and rayon) against brute force over every triangle.
//!
//! `cargo bench --no-default-features --bench collision_queries`. Results go into
//! BENCHMARKS.md by hand.

use std::time::Instant;

use bevy_splat_weather::demo::{DemoSceneOptions, build_demo_scene};
use bevy_splat_weather::glam::Vec3;
use bevy_splat_weather::mesh::CollisionMesh;
use bevy_splat_weather::rng::SplitMix64;

fn main() {
    let mesh = build_demo_scene(&DemoSceneOptions { seed: 0, target_gaussians: 10_000 }).mesh;
    let build = Instant::now();
    let collision = CollisionMesh::new(mesh.clone()).expect("the demo mesh");
    let build_ms = build.elapsed().as_secs_f64() * 1e3;
    // Points at the mesh's vertices, jittered by up to 5 % of its size, and uniform in twice its bounds.
    let bounds = collision.bounds();
    let size = bounds.size().max_element();
    let mut rng = SplitMix64::new(9);
    let mut jitter = || Vec3::new(rng.range_f32(-1.0, 1.0), rng.range_f32(-1.0, 1.0), rng.range_f32(-1.0, 1.0));
    let points: Vec<Vec3> = (0..200_000)
        .map(|k| match k % 2 {
            0 => mesh.positions[k % mesh.positions.len()] + 0.05 * size * jitter(),
            _ => bounds.center() + bounds.size() * jitter(),
        })
        .collect();
    let rate = |n: usize, f: &dyn Fn(&[Vec3]) -> f32| {
        let start = Instant::now();
        let checksum = f(&points[..n]);
        (n as f64 / start.elapsed().as_secs_f64(), checksum)
    };
    let (bvh, a) = rate(points.len(), &|p| p.iter().map(|&q| collision.closest_point(q).distance).sum());
    let (parallel, b) = rate(points.len(), &|p| collision.closest_points(p).iter().map(|h| h.distance).sum());
    assert!((a - b).abs() <= 1e-3 * a.abs(), "the two BVH paths agree");
    let (brute, _) = rate(2_000, &|p| p.iter().map(|&q| mesh.closest_point(q).map_or(0.0, |h| h.1)).sum());
    let (inside, _) = rate(50_000, &|p| p.iter().filter(|&&q| collision.contains(q)).count() as f32);
    let (snap, _) =
        rate(50_000, &|p| p.iter().map(|&q| collision.nearest_surface_point_outside(q, 0.003).position.x).sum());
    println!(
        "demo mesh: {} triangles, {} BVH nodes, built in {build_ms:.1} ms",
        collision.triangle_count(),
        collision.bvh_node_count()
    );
    println!("closest point, BVH, 1 thread: {bvh:>12.0} queries/s");
    println!("closest point, BVH, rayon ({} threads): {parallel:>12.0} queries/s", rayon::current_num_threads());
    println!("closest point, brute force: {brute:>12.0} queries/s (BVH {:.0}× faster)", bvh / brute);
    println!("contains: {inside:>12.0} queries/s; nearest_surface_point_outside: {snap:>12.0} queries/s");
}
