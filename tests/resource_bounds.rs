//! Resource bounds (`crate::limits`): a big scene, a million live particles and a 4096² render
//! each work within the memory their estimate states — measured here with a counting
//! allocator — and a job over the limit is refused up front, naming the estimate and the
//! limit, before it allocates (the CLI tests run with a small `SPLAT_WEATHER_MEMORY_LIMIT`).

mod common;

#[path = "../benches/common/counting_alloc.rs"]
mod alloc;

use bevy_splat_weather::demo::{DemoSceneOptions, build_demo_scene};
use bevy_splat_weather::effects::simulation::WeatherSimulation;
use bevy_splat_weather::limits::{LimitSource, MemoryLimit};
use bevy_splat_weather::render::{self, RenderOptions};
use bevy_splat_weather::scene::Camera;
use bevy_splat_weather::sim::{BYTES_PER_NODE, BYTES_PER_PARTICLE, MaterialParams, MpmSolver, SolverConfig};
use bevy_splat_weather::splat::{self, GaussianCloud, LoadOptions, SplatFormat};
use glam::{Quat, Vec3};

/// Heap besides what the estimates count: thread pools, rayon's buffers, small tables.
const SLACK: usize = 8 << 20;

/// A cloud of `n` Gaussians of SH degree 3 on a jittered lattice.
fn cloud(n: usize) -> GaussianCloud {
    let mut c = GaussianCloud::with_capacity(3, n);
    let rest = [Vec3::splat(0.01); 15];
    for i in 0..n {
        let p = Vec3::new((i % 100) as f32, ((i / 100) % 100) as f32, (i / 10_000) as f32) * 0.01;
        c.push(p, Vec3::splat(-5.0), Quat::IDENTITY, 0.5, Vec3::splat(0.2), &rest);
    }
    c
}

#[test]
fn decoding_a_scene_stays_within_the_cloud_estimate() {
    let _one = alloc::serial();
    let n = 200_000;
    for format in [SplatFormat::InriaPly, SplatFormat::Splat] {
        let bytes = splat::encode(&cloud(n), format).expect("encode");
        let degree = if format == SplatFormat::Splat { 0 } else { 3 };
        let (loaded, peak) = alloc::peak_during(|| splat::decode_bytes(&bytes, None, LoadOptions::default()));
        let loaded = loaded.expect("decode");
        assert_eq!(loaded.cloud.len(), n);
        let estimate = GaussianCloud::bytes_for(degree, n) as usize;
        eprintln!(
            "{format}: {n} Gaussians decoded with a peak of {:.1} MiB (cloud estimate {:.1} MiB)",
            peak as f64 / 1048576.0,
            estimate as f64 / 1048576.0
        );
        assert!(peak <= estimate + SLACK, "{format}: {peak} bytes peak, estimate {estimate}");
    }
}

#[test]
fn a_million_live_particles_fit_their_per_particle_bound() {
    let _one = alloc::serial();
    // Just past a power of two: the arrays' capacity doubles, the worst case of their growth.
    let n = (1 << 20) + 1;
    let resolution = 64;
    let (solver, peak) = alloc::peak_during(|| {
        let mut s = MpmSolver::new(SolverConfig { resolution, ..SolverConfig::default() }).expect("solver");
        let snow = s.add_material(MaterialParams::paper_snow()).expect("snow");
        let xs: Vec<Vec3> = (0..n)
            .map(|i| Vec3::new(0.2 + 0.6 * ((i % 1000) as f32 / 1000.0), 0.3 + 0.4 * ((i / 1000) as f32 / 1000.0), 0.5))
            .collect();
        s.add_particles(&xs, &vec![Vec3::new(0.0, -1.0, 0.0); n], snow).expect("add");
        drop(xs);
        s.step_frame(1e-4).expect("a frame");
        s
    });
    assert_eq!(solver.active_count(), n);
    let estimate = (n as u64 * BYTES_PER_PARTICLE + (resolution as u64).pow(3) * BYTES_PER_NODE) as usize;
    eprintln!(
        "{n} particles on a {resolution}³ grid: peak {:.1} MiB ({:.0} bytes per particle), estimate {:.1} MiB",
        peak as f64 / 1048576.0,
        peak as f64 / n as f64,
        estimate as f64 / 1048576.0
    );
    assert!(peak <= estimate + SLACK, "peak {peak} bytes over the estimate {estimate}");
}

#[test]
fn a_4096_square_render_stays_within_its_estimate() {
    let _one = alloc::serial();
    let demo = build_demo_scene(&DemoSceneOptions { target_gaussians: 20_000, ..DemoSceneOptions::default() });
    let camera = Camera::look_at(Vec3::new(6.0, 3.0, 6.0), Vec3::new(0.0, 0.8, 0.0), Vec3::Y, 4096, 4096, 0.9);
    let (out, peak) = alloc::peak_during(|| render::render(&demo.cloud, &camera, &RenderOptions::default()));
    assert_eq!(out.color.len(), 4096 * 4096);
    assert!(out.alpha.iter().filter(|&&a| a > 0.5).count() > 4096 * 4096 / 10, "the scene fills the image");
    let estimate = render::estimate_bytes(demo.cloud.len(), 4096, 4096) as usize;
    eprintln!(
        "4096² render of {} Gaussians: peak {:.1} MiB, estimate {:.1} MiB",
        demo.cloud.len(),
        peak as f64 / 1048576.0,
        estimate as f64 / 1048576.0
    );
    assert!(peak <= estimate + SLACK, "peak {peak} bytes over the estimate {estimate}");
    drop(out);
}

#[test]
fn over_the_limit_is_refused_with_the_estimate_and_the_limit() {
    let limit = MemoryLimit { bytes: 1 << 20, source: LimitSource::Environment };
    let e = render::plan_render(20_000, 4096, 4096, limit).expect_err("a 4096² render in 1 MiB");
    let msg = e.to_string();
    assert!(msg.contains("4096 × 4096") && msg.contains("MiB") && msg.contains("limit of 1.0 MiB"), "{msg}");
    let e = WeatherSimulation::plan_particles(32, 1_000_000, limit).expect_err("a million particles in 1 MiB");
    assert!(e.to_string().contains("1,000,000 particles"), "{e}");
}
