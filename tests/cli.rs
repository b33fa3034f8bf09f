//! The `splat-weather` binary: every subcommand succeeds on good input with exit code 0 and
//! fails on bad input with a non-zero exit code and a one-line cause naming the problem.

#![cfg(feature = "cli")]

mod common;

use std::path::Path;
use std::process::{Command, Output};

fn cli(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_splat-weather")).args(args).output().expect("run splat-weather")
}

fn ok(args: &[&str]) -> String {
    let out = cli(args);
    assert!(out.status.success(), "{args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn fails(args: &[&str]) -> String {
    let out = cli(args);
    assert!(!out.status.success(), "{args:?} should fail");
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(err.trim().lines().count(), 1, "one-line cause expected, got: {err}");
    err
}

#[test]
fn info_describes_the_demo_scene_and_real_files() {
    let demo = ok(&["info"]);
    assert!(demo.contains("embedded demo scene") && demo.contains("count:"), "{demo}");
    if let Some(fox) = common::testdata("splats/fox.ply") {
        let text = ok(&["info", &fox.to_string_lossy()]);
        assert!(text.contains("count:        50000") && text.contains("INRIA PLY"), "{text}");
        assert!(text.contains("37 only a saturated"), "{text}");
    }
    let e = fails(&["info", "/nonexistent/x.ply"]);
    assert!(e.contains("/nonexistent/x.ply") && e.contains("cannot read"), "{e}");
}

#[test]
fn demo_scene_and_convert_round_trip_through_splat() {
    let dir = tempfile::tempdir().expect("tempdir");
    let ply = dir.path().join("scene.ply");
    let obj = dir.path().join("scene.obj");
    let s = |p: &Path| p.to_string_lossy().into_owned();
    ok(&["demo-scene", "--out", &s(&ply), "--mesh-out", &s(&obj), "--gaussians", "5000"]);
    assert!(ply.is_file() && obj.is_file());
    let splat = dir.path().join("scene.splat");
    let text = ok(&["convert", &s(&ply), &s(&splat)]);
    assert!(text.contains("-> ") && text.contains("5000 Gaussians"), "{text}");
    assert_eq!(std::fs::metadata(&splat).expect("splat").len(), 32 * 5000);
    let e = fails(&["convert", &s(&ply), &s(&dir.path().join("out.xyz"))]);
    assert!(e.contains("out.xyz") && e.contains(".ply or .splat"), "{e}");
    assert!(!dir.path().join("out.xyz").exists(), "no partial output");
}

#[test]
fn effects_lists_presets_and_rejects_unknown_names() {
    let list = ok(&["effects"]);
    for name in ["snowfall", "rainfall", "sandstorm", "fog"] {
        assert!(list.contains(name), "{list}");
    }
    let snow = ok(&["effects", "snowfall"]);
    assert!(snow.contains("youngs_modulus_scale") && snow.contains("0.14"), "{snow}");
    assert!(snow.contains("300 particles per second per scene unit² of ground"), "{snow}");
    // --ron prints the preset file itself: the look's fields, with their units.
    let ron = ok(&["effects", "snowfall", "--ron"]);
    for field in
        ["rate: Density(300.0)", "per m²", "size_variation:", "spin:", "edge_fade:", "cover: Some(", "melt_rate:"]
    {
        assert!(ron.contains(field), "`{field}` missing from\n{ron}");
    }
    let parsed = bevy_splat_weather::effects::EffectPreset::from_ron_str(&ron, "effects --ron").expect("parses");
    assert_eq!(parsed, bevy_splat_weather::effects::builtin_preset("snowfall").expect("preset"));
    let e = fails(&["effects", "hail"]);
    assert!(e.contains("hail") && e.contains("snowfall"), "{e}");
}

/// `simulate --backend gpu` writes a trajectory that `sim-stats` reads, with the same
/// emission as the CPU run; an unknown backend is refused.
#[test]
fn simulate_on_the_gpu_backend_writes_the_same_kind_of_trajectory() {
    let dir = tempfile::tempdir().expect("tempdir");
    let s = |p: &Path| p.to_string_lossy().into_owned();
    let e = fails(&["simulate", "--backend", "tpu", "--frames", "1", "--out", &s(&dir.path().join("x.wtraj"))]);
    assert!(e.contains("--backend tpu") && e.contains("cpu or gpu"), "{e}");
    if !cfg!(feature = "gpu") {
        return;
    }
    let mut emitted = Vec::new();
    for backend in ["cpu", "gpu"] {
        let out = dir.path().join(format!("{backend}.wtraj"));
        let args = ["simulate", "--frames", "6", "--seed", "2", "--backend", backend, "--out", &s(&out)];
        let run = cli(&args);
        let text = String::from_utf8_lossy(&run.stdout).into_owned();
        if backend == "gpu" && !run.status.success() {
            let err = String::from_utf8_lossy(&run.stderr);
            assert!(!common::in_ci() && err.contains("no GPU adapter"), "{err}");
            eprintln!("skipping the GPU run: {err}");
            return;
        }
        assert!(run.status.success(), "{backend}: {}", String::from_utf8_lossy(&run.stderr));
        assert_eq!(backend == "gpu", text.contains("backend:  MPM on the GPU"), "{text}");
        let stats = ok(&["sim-stats", &s(&out)]);
        assert!(stats.contains("totals: 6 frames"), "{stats}");
        let at = text.find(" emitted").expect("emitted");
        emitted.push(text[..at].rsplit(' ').next().unwrap_or_default().to_string());
    }
    assert_eq!(emitted[0], emitted[1], "the same emitter on both backends");
}

/// A scene with a `cameras.json` beside it is seen from its training cameras' ring.
#[test]
fn demo_uses_the_cameras_json_beside_the_scene() {
    use bevy_splat_weather::scene::Camera;
    use bevy_splat_weather::scene::camera::{NamedCamera, write_cameras};
    let dir = tempfile::tempdir().expect("tempdir");
    let scene_dir = dir.path().join("capture");
    std::fs::create_dir_all(scene_dir.join("point_cloud")).expect("dirs");
    let ply = scene_dir.join("point_cloud/scene.ply");
    let s = |p: &Path| p.to_string_lossy().into_owned();
    ok(&["demo-scene", "--out", &s(&ply), "--gaussians", "5000"]);
    let (scene_arg, out_arg) = (s(&ply), s(&dir.path().join("out")));
    let demo = || {
        let args =
            ["--scene", &scene_arg, "--mesh", "none", "--up", "+y", "--frames", "2", "--every", "2", "--size", "64x48"];
        ok(&[&["demo"], &args[..], &["--out", &out_arg]].concat())
    };
    let eye_text = demo();
    assert!(eye_text.contains("views:      an orbit at eye height inside the scene"), "{eye_text}");
    let cams: Vec<NamedCamera> = (0..4)
        .map(|i| {
            let a = i as f32 * 0.4;
            let eye = glam::Vec3::new(4.0 * a.cos(), 1.5, 4.0 * a.sin());
            NamedCamera::new(
                i,
                format!("view{i}"),
                Camera::look_at(eye, glam::Vec3::ZERO, glam::Vec3::NEG_Y, 320, 240, 0.9),
            )
        })
        .collect();
    write_cameras(scene_dir.join("cameras.json"), &cams).expect("cameras.json");
    let text = demo();
    assert!(
        text.contains("views:      the ring of the training cameras in") && text.contains("cameras.json"),
        "{text}"
    );
    assert!(dir.path().join("out/snowfall/frame_0001.png").is_file());
}

#[test]
fn simulate_writes_a_trajectory_that_sim_stats_reads() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run.wtraj");
    let out_s = out.to_string_lossy().into_owned();
    let text = ok(&["simulate", "--effect", "snowfall", "--frames", "3", "--seed", "1", "--out", &out_s]);
    // Frames 0 and 2 emit (every 2 frames): twice the mean batch, give or take the fractions
    // the emitter carries from batch to batch.
    let number_before = |s: &str, tail: &str| -> f64 {
        let end = s.find(tail).unwrap_or_else(|| panic!("no `{tail}` in {s}"));
        let start = s[..end].trim_end().rfind(' ').map_or(0, |i| i + 1);
        s[start..end].trim().parse().unwrap_or_else(|e| panic!("`{}`: {e}", &s[start..end]))
    };
    let per_batch = number_before(&text, " per batch");
    let emitted = number_before(&text, " emitted");
    assert!(text.contains("simulated 3 frames") && (emitted - 2.0 * per_batch).abs() <= 1.0, "{text}");
    assert!(text.contains("300 particles/s per scene unit²"), "{text}");
    assert!(text.contains("collider: the demo scene's exact mesh"), "{text}");
    let stats = ok(&["sim-stats", &out_s]);
    assert!(stats.contains("totals: 3 frames") && stats.contains("snowfall"), "{stats}");
    let e = fails(&["simulate", "--frames", "0", "--out", &out_s]);
    assert!(e.contains("--frames"), "{e}");
    let bad = dir.path().join("bad.wtraj");
    std::fs::write(&bad, b"not a trajectory").expect("write");
    let e = fails(&["sim-stats", &bad.to_string_lossy()]);
    assert!(e.contains("bad.wtraj"), "{e}");
}

/// Decode every frame of a GIF to RGBA.
fn gif_frames(path: &Path) -> (u16, u16, Vec<Vec<u8>>) {
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let file = std::fs::File::open(path).expect("open gif");
    let mut decoder = options.read_info(file).expect("gif header");
    let (w, h) = (decoder.width(), decoder.height());
    let mut frames = Vec::new();
    while let Some(frame) = decoder.read_next_frame().expect("gif frame") {
        frames.push(frame.buffer.to_vec());
    }
    (w, h, frames)
}

fn mean_abs_difference(a: &[u8], b: &[u8]) -> f64 {
    a.iter().zip(b).map(|(x, y)| f64::from(x.abs_diff(*y))).sum::<f64>() / a.len() as f64
}

#[test]
fn demo_writes_a_gif_whose_frames_show_falling_snow() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().to_string_lossy().into_owned();
    let text = ok(&["demo", "--frames", "120", "--every", "40", "--size", "96x64", "--out", &out]);
    assert!(text.contains("== summary") && text.contains("GIF:"), "{text}");
    let gif_path = dir.path().join("snowfall.gif");
    let (w, h, frames) = gif_frames(&gif_path);
    assert_eq!((w, h), (96, 64));
    assert_eq!(frames.len(), 3, "frames 39, 79, 119");
    for f in [39, 79, 119] {
        assert!(dir.path().join(format!("snowfall/frame_{f:04}.png")).is_file(), "PNG of frame {f}");
    }
    // Snow enters the picture: consecutive frames differ visibly (the camera also orbits), and
    // the last frame is brighter than the first (white flakes over a dark background).
    assert!(mean_abs_difference(&frames[0], &frames[2]) > 2.0);
    let brightness = |f: &[u8]| f.chunks(4).map(|p| f64::from(p[0]) + f64::from(p[1]) + f64::from(p[2])).sum::<f64>();
    assert!(brightness(&frames[2]) > 1.05 * brightness(&frames[0]), "snow should brighten the picture");
    let e = fails(&["demo", "--size", "0x10", "--out", &out]);
    assert!(e.contains("--size"), "{e}");
}

#[test]
fn render_writes_frames_of_a_trajectory_and_rejects_bad_ranges() {
    let dir = tempfile::tempdir().expect("tempdir");
    let traj = dir.path().join("run.wtraj");
    let traj_s = traj.to_string_lossy().into_owned();
    ok(&["simulate", "--effect", "rainfall", "--frames", "12", "--out", &traj_s]);
    let frames_dir = dir.path().join("frames").to_string_lossy().into_owned();
    let gif = dir.path().join("rain.gif").to_string_lossy().into_owned();
    let text = ok(&[
        "render",
        "--traj",
        &traj_s,
        "--frames",
        "0..12",
        "--every",
        "4",
        "--size",
        "64x48",
        "--out",
        &frames_dir,
        "--gif",
        &gif,
    ]);
    assert!(text.contains("rendered 3 frames"), "{text}");
    let (_, _, frames) = gif_frames(Path::new(&gif));
    assert_eq!(frames.len(), 3);
    let e = fails(&["render", "--traj", &traj_s, "--frames", "5..2", "--out", &frames_dir]);
    assert!(e.contains("--frames 5..2"), "{e}");
    let e = fails(&["render", "--traj", &traj_s, "--frames", "0..40", "--out", &frames_dir]);
    assert!(e.contains("trajectory ends before frame 12"), "{e}");
}

/// `render --cameras --views`: one image per camera, named by its `img_name`, at the
/// camera's own size, of one trajectory frame; unsafe or duplicate names and absurd sizes
/// are refused by camera.
#[test]
fn render_views_writes_one_image_per_camera_named_by_img_name() {
    use bevy_splat_weather::scene::Camera;
    use bevy_splat_weather::scene::camera::{NamedCamera, read_cameras, write_cameras};
    let dir = tempfile::tempdir().expect("tempdir");
    let s = |p: &Path| p.to_string_lossy().into_owned();
    let traj = dir.path().join("run.wtraj");
    ok(&["simulate", "--frames", "4", "--out", &s(&traj)]);
    let camera = |i: u32, name: &str, w: u32, h: u32| {
        let eye = glam::Vec3::new(3.0 + i as f32, 1.5, 2.0);
        NamedCamera::new(i, name.to_string(), Camera::look_at(eye, glam::Vec3::ZERO, glam::Vec3::NEG_Y, w, h, 0.9))
    };
    let cams = [camera(0, "DSC_0001", 40, 30), camera(1, "DSC_0002", 48, 36), camera(2, "DSC_0003", 32, 32)];
    let file = dir.path().join("cameras.json");
    write_cameras(&file, &cams).expect("cameras.json");
    let out = dir.path().join("views");
    let render = |cameras: &Path, extra: &[&str]| {
        let base = ["render", "--traj", &s(&traj), "--cameras", &s(cameras), "--views", "--out", &s(&out)];
        [&base[..], extra].concat().iter().map(|a| a.to_string()).collect::<Vec<String>>()
    };
    let args = render(&file, &["--frames", "2..3"]);
    let text = ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(text.contains("rendered 3 views of frame 2"), "{text}");
    for c in &cams {
        let png = std::fs::read(out.join(format!("{}.png", c.name))).expect("the view's image");
        let size = |at: usize| u32::from_be_bytes([png[at], png[at + 1], png[at + 2], png[at + 3]]);
        assert_eq!((size(16), size(20)), (c.camera.width, c.camera.height), "{}: the camera's own size", c.name);
    }
    let written = read_cameras(out.join("cameras.json")).expect("cameras.json of the views");
    assert_eq!(written.iter().map(|c| c.name.as_str()).collect::<Vec<_>>(), ["DSC_0001", "DSC_0002", "DSC_0003"]);
    // Without --frames: the last simulated frame.
    let args = render(&file, &[]);
    assert!(ok(&args.iter().map(String::as_str).collect::<Vec<_>>()).contains("views of frame 3"));
    for (bad, why) in [
        (camera(0, "../escape", 8, 8), "is not a plain file name"),
        (camera(0, "DSC_0001", 20_000, 20_000), "pixel limit"),
    ] {
        let f = dir.path().join("bad.json");
        write_cameras(&f, &[bad, camera(1, "DSC_0001", 8, 8)]).expect("write");
        let args = render(&f, &[]);
        let e = fails(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(e.contains(why) && e.contains("camera 0"), "{e}");
    }
    let f = dir.path().join("twice.json");
    write_cameras(&f, &[camera(0, "A", 8, 8), camera(1, "A", 8, 8)]).expect("write");
    let args = render(&f, &[]);
    assert!(fails(&args.iter().map(String::as_str).collect::<Vec<_>>()).contains("appears twice"));
}

fn with_limit(limit: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_splat-weather"))
        .env("SPLAT_WEATHER_MEMORY_LIMIT", limit)
        .args(args)
        .output()
        .expect("run splat-weather")
}

#[test]
fn jobs_over_the_memory_limit_are_refused_with_the_estimate_and_the_limit() {
    // A render: refused before its first frame.
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("frames");
    let r = with_limit("64M", &["render", "--size", "4096x4096", "--out", out.to_str().expect("utf-8")]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success(), "a 4096² render ran in 64 MiB");
    assert!(
        err.contains("4096 × 4096 render")
            && err.contains("over the limit of 64.0 MiB (from SPLAT_WEATHER_MEMORY_LIMIT)"),
        "{err}"
    );
    assert!(!out.join("frame_0000.png").exists(), "nothing was rendered");
    // A simulation: refused at the frame whose emission would pass the limit.
    let traj = dir.path().join("run.wtraj");
    let r = with_limit("8M", &["simulate", "--frames", "120", "--out", traj.to_str().expect("utf-8")]);
    let (out_text, err) = (String::from_utf8_lossy(&r.stdout), String::from_utf8_lossy(&r.stderr));
    assert!(!r.status.success(), "the run fit in 8 MiB: {out_text}");
    assert!(out_text.contains("memory:   up to"), "{out_text}");
    assert!(err.contains("particles on a 64³ grid needs about") && err.contains("limit of 8.0 MiB"), "{err}");
    assert!(!traj.exists(), "no trajectory at the destination");
    // A scene: refused before its Gaussians are allocated.
    if let Some(fox) = common::testdata("splats/fox.ply") {
        let r = with_limit("1M", &["info", fox.to_str().expect("utf-8")]);
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success());
        assert!(
            err.contains("fox.ply") && err.contains("50,000 Gaussians of SH degree 0 needs about 2.7 MiB"),
            "{err}"
        );
    }
}
