//! Surface shading benchmark: what a wetting or snowing effect costs per refresh of the
//! scene's shading (every `SCENE_REFRESH_FRAMES` simulated frames) in the Bevy plugin, on the
//! demo scene grown to `BSW_BENCH_GAUSSIANS` Gaussians (default 1,000,000) under the built-in
//! rain's 64³ wetness grid and snow's 64³ cover grid (`SurfaceShading::sample`).
//!
//! Peer, measured in the same run: the path the plugin took until this benchmark was written —
//! a weathered copy of the scene baked on the CPU (`SurfaceShading::apply`, what
//! `weather_scene` does) and re-uploaded whole (`GpuGaussian` + SH-DC bytes per Gaussian;
//! its packing is not timed here). Ours: the grids alone are copied and uploaded, and the
//! projection shades as it draws (`shaders/splat_project.wgsl`). Per-Gaussian GPU cost of the
//! shading (two trilinear lookups in the projection) is not measured here: no GPU.
//!
//! `cargo bench --no-default-features --bench scene_shading` (`BSW_BENCH_RUNS`, default 5).
//! Results go into BENCHMARKS.md by hand.

use std::time::Instant;

use bevy_splat_weather::demo::{DemoSceneOptions, build_demo_scene};
use bevy_splat_weather::effects::shading::SurfaceShading;
use bevy_splat_weather::splat::packed::GpuGaussian;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let env = |name: &str, default: usize| std::env::var(name).ok().and_then(|s| s.parse().ok()).unwrap_or(default);
    let runs = env("BSW_BENCH_RUNS", 5).max(1);
    let n = env("BSW_BENCH_GAUSSIANS", 1_000_000);
    let scene = build_demo_scene(&DemoSceneOptions { target_gaussians: n, ..DemoSceneOptions::default() }).cloud;
    let shading = SurfaceShading::sample(scene.bounds().expect("bounds"));
    let (mut baked_ms, mut ours_ms) = (Vec::new(), Vec::new());
    let mut checksum = 0.0f32;
    for _ in 0..runs {
        let t = Instant::now();
        let weathered = shading.apply(&scene);
        baked_ms.push(t.elapsed().as_secs_f64() * 1e3);
        checksum += weathered.sh_dc[weathered.len() / 2].x;
        let t = Instant::now();
        let sent = shading.clone();
        ours_ms.push(t.elapsed().as_secs_f64() * 1e3);
        checksum += sent.wetness.as_ref().map_or(0.0, |g| g.values[0]);
    }
    let grid_values: usize =
        [&shading.wetness, &shading.cover].iter().filter_map(|g| g.as_ref()).map(|g| g.values.len()).sum();
    let baked_bytes = scene.len() * (std::mem::size_of::<GpuGaussian>() + 12);
    let ours_bytes = grid_values * 4;
    let (b, o) = (median(baked_ms), median(ours_ms));
    println!("scene shading, {} Gaussians, {runs} runs (checksum {checksum:.3}):", scene.len());
    println!("  baked copy (peer): {b:.1} ms CPU + {:.1} MB upload per refresh", baked_bytes as f64 / 1e6);
    println!("  shaded in the projection: {o:.2} ms CPU + {:.2} MB upload per refresh", ours_bytes as f64 / 1e6);
    println!(
        "  ratio: {:.0}× less CPU time, {:.0}× fewer bytes",
        b / o.max(1e-6),
        baked_bytes as f64 / ours_bytes as f64
    );
}
