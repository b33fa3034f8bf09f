//! Rasteriser benchmark: ms/frame of the CPU reference renderer at 720×480 for `fox.ply` and
//! the demo scene, beside an independent numpy reference (`tools/bench_reference_raster.py`)
//! rendering the same scene through the same camera, with the PSNR between the two images as a
//! check of the math (≥ 40 dB expected).
//!
//! `cargo bench --no-default-features --bench raster` (the peer needs `pip install numpy
//! plyfile`; without it only our figures are printed). `BSW_BENCH_RUNS` sets the timed runs
//! (default 10). Results go into BENCHMARKS.md by hand.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use bevy_splat_weather::demo::{DemoSceneOptions, build_demo_scene};
use bevy_splat_weather::glam::Vec3;
use bevy_splat_weather::render::{self, RenderOptions, RenderOutput};
use bevy_splat_weather::scene::Camera;
use bevy_splat_weather::splat::{self, GaussianCloud, LoadOptions, SplatFormat};

const WIDTH: u32 = 720;
const HEIGHT: u32 = 480;
const DEFAULT_RUNS: usize = 10;

struct Case {
    name: &'static str,
    cloud: GaussianCloud,
    ply: PathBuf,
    camera: Camera,
}

fn fox_case() -> Option<Case> {
    let root = std::env::var_os("SPLAT_WEATHER_TESTDATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/testdata"));
    let ply = root.join("splats/fox.ply");
    let cloud = match splat::read_splat_file(&ply, LoadOptions::default()) {
        Ok(loaded) => loaded.cloud,
        Err(e) => {
            eprintln!("skipping fox: {e}");
            return None;
        }
    };
    let target = cloud.bounds()?.center();
    // fox.ply is z-up; a camera 3 m away, slightly above, looking at the centre.
    let eye = target + Vec3::new(2.9, -0.6, 0.4).normalize() * 3.0;
    let camera = Camera::look_at(eye, target, Vec3::Z, WIDTH, HEIGHT, 0.9);
    Some(Case { name: "fox.ply", cloud, ply, camera })
}

fn demo_case(dir: &Path) -> Case {
    let scene = build_demo_scene(&DemoSceneOptions::default());
    // Orbit camera at the suggested radius: 30° azimuth, 20° elevation, y-up.
    let (az, el) = (30f32.to_radians(), 20f32.to_radians());
    let offset = Vec3::new(az.sin() * el.cos(), el.sin(), az.cos() * el.cos()) * scene.suggested_orbit_radius;
    let camera = Camera::look_at(scene.camera_target + offset, scene.camera_target, Vec3::Y, WIDTH, HEIGHT, 1.0);
    let ply = dir.join("demo_scene.ply");
    splat::write_splat_file(&ply, &scene.cloud, SplatFormat::InriaPly).expect("write the demo scene PLY");
    Case { name: "demo scene", cloud: scene.cloud, ply, camera }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn camera_json(c: &Camera, options: &RenderOptions) -> String {
    let m = c.world_to_camera.matrix3;
    let t = c.world_to_camera.translation;
    let rows: Vec<String> =
        (0..3).map(|i| format!("[{}, {}, {}, {}]", m.x_axis[i], m.y_axis[i], m.z_axis[i], t[i])).collect();
    let bg = options.background;
    format!(
        "{{\"width\": {}, \"height\": {}, \"fx\": {}, \"fy\": {}, \"cx\": {}, \"cy\": {}, \"near\": {}, \"far\": {}, \
         \"world_to_camera\": [{}], \"background\": [{}, {}, {}], \"max_sh_degree\": {}}}",
        c.width,
        c.height,
        c.fx,
        c.fy,
        c.cx,
        c.cy,
        c.near,
        c.far,
        rows.join(", "),
        bg.x,
        bg.y,
        bg.z,
        options.max_sh_degree
    )
}

struct Peer {
    ms: f64,
    psnr: f64,
    alpha_max_err: f32,
}

/// Runs the numpy reference on the same scene and camera and compares its image with ours.
fn run_peer(case: &Case, ours: &RenderOutput, options: &RenderOptions, dir: &Path) -> Result<Peer, String> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/bench_reference_raster.py");
    let raw = dir.join(format!("{}.f32", case.name.replace([' ', '.'], "_")));
    let out = Command::new("python3")
        .arg(&script)
        .arg(&case.ply)
        .arg(camera_json(&case.camera, options))
        .arg(&raw)
        .output()
        .map_err(|e| format!("cannot run python3: {e}"))?;
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr).trim().to_string());
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let ms = text
        .split("\"ms_per_frame\": ")
        .nth(1)
        .and_then(|s| s.split([',', '}']).next())
        .and_then(|s| s.trim().parse::<f64>().ok())
        .ok_or_else(|| format!("unexpected peer output: {text}"))?;
    let bytes = std::fs::read(&raw).map_err(|e| format!("cannot read {}: {e}", raw.display()))?;
    let n = ours.color.len();
    if bytes.len() != n * 16 {
        return Err(format!("peer image has {} bytes, expected {}", bytes.len(), n * 16));
    }
    let theirs: Vec<f32> =
        bytes.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().expect("4-byte chunk"))).collect();
    let (mut se, mut alpha_max_err) = (0.0f64, 0.0f32);
    for (k, c) in ours.color.iter().enumerate() {
        for ch in 0..3 {
            let d = f64::from(c[ch].clamp(0.0, 1.0) - theirs[4 * k + ch].clamp(0.0, 1.0));
            se += d * d;
        }
        alpha_max_err = alpha_max_err.max((ours.alpha[k] - theirs[4 * k + 3]).abs());
    }
    let mse = se / (3 * n) as f64;
    let psnr = if mse == 0.0 { f64::INFINITY } else { 10.0 * (1.0 / mse).log10() };
    Ok(Peer { ms, psnr, alpha_max_err })
}

fn main() {
    let runs = std::env::var("BSW_BENCH_RUNS").ok().and_then(|s| s.parse().ok()).unwrap_or(DEFAULT_RUNS).max(1);
    let dir = tempfile::tempdir().expect("temp dir");
    let options = RenderOptions::default();
    let mut cases: Vec<Case> = fox_case().into_iter().collect();
    cases.push(demo_case(dir.path()));

    println!(
        "CPU reference rasteriser, {WIDTH}×{HEIGHT}, {} threads, median of {runs} runs",
        rayon::current_num_threads()
    );
    println!(
        "| scene | Gaussians | covered px | ours ms/frame | numpy ms/frame | speed-up | PSNR vs numpy | max |Δalpha| |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for case in &cases {
        let image = render::render(&case.cloud, &case.camera, &options); // warm-up
        let times: Vec<f64> = (0..runs)
            .map(|_| {
                let t = Instant::now();
                let out = render::render(&case.cloud, &case.camera, &options);
                let dt = t.elapsed().as_secs_f64();
                assert_eq!(out, image, "the renderer is deterministic");
                dt
            })
            .collect();
        let ours = median(times) * 1e3;
        let covered = image.alpha.iter().filter(|&&a| a > 0.5).count();
        let peer = run_peer(case, &image, &options, dir.path());
        let (theirs, ratio, psnr, da) = match &peer {
            Ok(p) => (
                format!("{:.0}", p.ms),
                format!("{:.0}×", p.ms / ours),
                format!("{:.1} dB", p.psnr),
                format!("{:.1e}", p.alpha_max_err),
            ),
            Err(e) => {
                eprintln!("numpy reference failed for {}: {e}", case.name);
                ("–".into(), "–".into(), "–".into(), "–".into())
            }
        };
        println!(
            "| {} | {} | {:.1} % | {ours:.1} | {theirs} | {ratio} | {psnr} | {da} |",
            case.name,
            case.cloud.len(),
            100.0 * covered as f64 / image.alpha.len() as f64
        );
    }
}
