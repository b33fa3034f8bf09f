//! Mesh-extraction benchmark: sparse TSDF fusion + marching cubes on fox.ply at three
//! resolutions (≈ 256³, 512³, 1024³ effective), time and peak heap, side by side with Open3D's
//! tensor `VoxelBlockGrid` on the **same** depth maps.
//!
//! `cargo bench --no-default-features --bench tsdf` (the peer needs `pip install open3d`; it
//! is skipped when `python3 -c "import open3d"` fails). The depth maps are rendered once
//! (median depth, 80 generated views at 1024², the grazing mask and silhouette erosion of
//! the default options applied), written with the cameras to a folder, fused by us at each
//! resolution (conditioning off, since the maps are already conditioned) three ways (the
//! default touched-block scope, the frustum scope, and the default without the component
//! filter) and then by
//! `tools/bench_open3d_tsdf.py`, which also measures the mesh-to-mesh distances. Env:
//! `BSW_BENCH_DIR` (output folder), `BSW_BENCH_RESOLUTIONS` (`256,512,1024`),
//! `BSW_BENCH_IMAGE` (1024), `SPLAT_WEATHER_TESTDATA`. Results go into BENCHMARKS.md by hand.

use std::io::Write;
use std::path::PathBuf;
use std::process::Command;
use std::sync::atomic::Ordering;
use std::time::Instant;

use bevy_splat_weather::extract::{
    DepthMap, ExtractOptions, IntegrationScope, condition_depth, extract_mesh_from_depth_maps, render_depth,
    scene_bounds, scene_scale, views_for,
};
use bevy_splat_weather::mesh::export::write_mesh;
use bevy_splat_weather::scene::Camera;
use bevy_splat_weather::splat::{self, LoadOptions};

#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::{LIVE, PEAK};

fn env_or<T: std::str::FromStr>(key: &str, default: T) -> T {
    std::env::var(key).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn fox_path() -> PathBuf {
    let root = std::env::var_os("SPLAT_WEATHER_TESTDATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/testdata"));
    root.join("splats/fox.ply")
}

fn camera_json(c: &Camera) -> String {
    let m = c.world_to_camera.matrix3;
    let t = c.world_to_camera.translation;
    let rows = [
        [m.x_axis.x, m.y_axis.x, m.z_axis.x, t.x],
        [m.x_axis.y, m.y_axis.y, m.z_axis.y, t.y],
        [m.x_axis.z, m.y_axis.z, m.z_axis.z, t.z],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let w2c: Vec<String> = rows.iter().flatten().map(|v| format!("{v:e}")).collect();
    format!(
        "{{\"width\": {}, \"height\": {}, \"fx\": {:e}, \"fy\": {:e}, \"cx\": {:e}, \"cy\": {:e}, \"w2c\": [{}]}}",
        c.width,
        c.height,
        c.fx,
        c.fy,
        c.cx,
        c.cy,
        w2c.join(", ")
    )
}

fn main() {
    let path = fox_path();
    if !path.is_file() {
        eprintln!("skipping: {} not found (set SPLAT_WEATHER_TESTDATA)", path.display());
        return;
    }
    let dir = std::env::var_os("BSW_BENCH_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("bsw_tsdf_bench"));
    std::fs::create_dir_all(&dir).expect("bench folder");
    let resolutions: Vec<u32> = std::env::var("BSW_BENCH_RESOLUTIONS")
        .unwrap_or_else(|_| "256,512,1024".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    let image: u32 = env_or("BSW_BENCH_IMAGE", 1024);

    let cloud = splat::read_splat_file(&path, LoadOptions::default()).expect("fox.ply").cloud;
    let bounds = scene_bounds(&cloud).expect("bounds");
    let scale = scene_scale(bounds);
    let base = ExtractOptions { image_size: Some(image), ..ExtractOptions::default() };
    let cameras = views_for(bounds, &[], &base);
    // Condition once, with the mid resolution's truncation as the jump floor.
    let mid_trunc = base.with_resolution(512).trunc * scale;
    let t = Instant::now();
    let views: Vec<(Camera, DepthMap)> = cameras
        .iter()
        .map(|c| {
            let mut d = render_depth(&cloud, c, base.depth_mode, base.min_alpha);
            condition_depth(&mut d, c, &base, mid_trunc);
            (*c, d)
        })
        .collect();
    let render_s = t.elapsed().as_secs_f64();
    let valid: usize = views.iter().map(|(_, d)| d.valid_pixels()).sum();
    println!(
        "fox.ply: {} Gaussians, scene scale {scale:.4}; {} views of {image}² rendered + conditioned in {render_s:.2} s ({valid} valid pixels), {} threads",
        cloud.len(),
        views.len(),
        rayon::current_num_threads()
    );
    let mut cams_json = Vec::new();
    for (i, (c, d)) in views.iter().enumerate() {
        std::fs::write(dir.join(format!("depth_{i:03}.f32")), bytemuck::cast_slice::<f32, u8>(&d.depth))
            .expect("depth");
        cams_json.push(camera_json(c));
    }
    std::fs::write(dir.join("cameras.json"), format!("[\n{}\n]\n", cams_json.join(",\n"))).expect("cameras");

    let fuse_opts = ExtractOptions { min_view_cosine: 0.0, silhouette_erosion: 0, ..base };
    let mut runs = Vec::new();
    println!(
        "{:>6} {:>12} {:>9} {:>8} {:>9} {:>6} {:>8} {:>10} {:>8} {:>8}",
        "res", "variant", "voxel", "blocks", "triangles", "comps", "fuse s", "mc+clean s", "total s", "peak MiB"
    );
    // Per resolution: the default pipeline, the frustum scope, and the default scope without the
    // component filter (compared with Open3D's unfiltered mesh).
    let variants =
        [(IntegrationScope::Touched, true), (IntegrationScope::Frustum, true), (IntegrationScope::Touched, false)];
    for (&res, (scope, clean)) in resolutions.iter().flat_map(|r| variants.map(|v| (r, v))) {
        let mut opts = ExtractOptions { scope, ..fuse_opts.with_resolution(res) };
        if !clean {
            (opts.min_component_triangles, opts.max_components) = (1, None);
        }
        let before = LIVE.load(Ordering::Relaxed);
        PEAK.store(before, Ordering::Relaxed);
        let t = Instant::now();
        let report = extract_mesh_from_depth_maps(&views, bounds, &opts, &mut |_, _, _| {}).expect("extract");
        let total = t.elapsed().as_secs_f64();
        let peak = PEAK.load(Ordering::Relaxed) - before;
        let tm = report.timings;
        println!(
            "{res:>6} {:>8} {:>9.5} {:>8} {:>9} {:>6} {:>8.2} {:>10.2} {total:>8.2} {:>8.1}",
            format!("{scope:?}{}", if clean { "" } else { " raw" }),
            report.voxel,
            report.blocks,
            report.triangles,
            report.components_kept,
            tm.integrate.as_secs_f64(),
            (tm.marching_cubes + tm.clean).as_secs_f64(),
            peak as f64 / (1 << 20) as f64
        );
        let ply = dir.join(format!("ours_{scope:?}_{}_{res}.ply", if clean { "clean" } else { "raw" }).to_lowercase());
        write_mesh(&ply, &report.mesh, None).expect("write mesh");
        runs.push(format!(
            "{{\"scope\": \"{scope:?}\", \"clean\": {clean}, \"res\": {res}, \"voxel\": {:e}, \"trunc\": {:e}, \"depth_trunc\": {:e}, \"ours_ply\": \"{}\", \"ours_s\": {total}, \"ours_fuse_s\": {}, \"ours_peak_bytes\": {peak}, \"ours_blocks\": {}, \"ours_triangles\": {}}}",
            report.voxel,
            report.trunc,
            report.depth_trunc,
            ply.display(),
            tm.integrate.as_secs_f64(),
            report.blocks,
            report.triangles
        ));
    }
    let mut meta = std::fs::File::create(dir.join("runs.json")).expect("runs.json");
    writeln!(meta, "{{\"views\": {}, \"runs\": [{}]}}", views.len(), runs.join(", ")).expect("write runs");
    drop(meta);

    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tools/bench_open3d_tsdf.py");
    match Command::new("python3").arg(&script).arg(&dir).status() {
        Ok(s) if s.success() => {}
        Ok(s) => println!("Open3D peer failed ({s}); pip install open3d"),
        Err(e) => println!("Open3D peer not run: {e}"),
    }
}
