//! `splat-weather bake` and `render --baked` as a user runs them: a bake writes a loadable
//! `.baked.ron`, a report and a checkpoint; Ctrl-C leaves a checkpoint that `--resume`
//! continues to the same bytes as an uninterrupted bake; bad combinations are refused before
//! any work with a one-line cause; `render --baked` plays the result and refuses another scene.

#![cfg(feature = "cli")]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use bevy_splat_weather::bake::BakedEffect;
use bevy_splat_weather::effects::builtin_preset;
use bevy_splat_weather::glam::Vec3;

fn cli(args: &[String]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_splat-weather"))
        .args(args)
        .env("SOURCE_DATE_EPOCH", "1800000000")
        .output()
        .expect("run splat-weather")
}

fn ok(args: &[String]) -> String {
    let out = cli(args);
    assert!(out.status.success(), "{args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn fails(args: &[String]) -> String {
    let out = cli(args);
    assert!(!out.status.success(), "{args:?} should fail");
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(err.trim().lines().count(), 1, "one-line cause expected, got: {err}");
    err
}

fn args(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| (*s).to_owned()).collect()
}

fn s(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

/// A small scene, its mesh, a small snowfall preset and a 14-frame trajectory.
struct Setup {
    dir: tempfile::TempDir,
    scene: PathBuf,
    mesh: PathBuf,
    traj: PathBuf,
}

fn setup() -> Setup {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = dir.path().join("scene.ply");
    let mesh = dir.path().join("scene.obj");
    ok(&args(&["demo-scene", "--out", &s(&scene), "--mesh-out", &s(&mesh), "--gaussians", "4000"]));
    let mut p = builtin_preset("snowfall").expect("preset");
    p.grid_resolution = 32;
    p.emitter.rate = bevy_splat_weather::effects::EmissionRate::PerBatch(80);
    p.emitter.region.min.y = 0.55;
    p.emitter.region.max.y = 0.6;
    p.appearance.active.warmup_frames = 0;
    p.appearance.active.scale = Vec3::splat(0.05);
    let preset = dir.path().join("small.weather.ron");
    std::fs::write(&preset, p.to_ron_string()).expect("preset");
    let traj = dir.path().join("run.wtraj");
    ok(&args(&[
        "simulate",
        "--scene",
        &s(&scene),
        "--mesh",
        &s(&mesh),
        "--up",
        "+y",
        "--effect",
        &s(&preset),
        "--frames",
        "14",
        "--out",
        &s(&traj),
    ]));
    Setup { dir, scene, mesh, traj }
}

impl Setup {
    /// `command` on `scene` (default: the setup's) with the setup's mesh, up axis and
    /// trajectory at 48×32, then `rest`.
    fn on_scene(&self, command: &str, scene: Option<&Path>, rest: &[&str]) -> Vec<String> {
        let scene = s(scene.unwrap_or(&self.scene));
        let (mesh, traj) = (s(&self.mesh), s(&self.traj));
        let mut a =
            args(&[command, "--scene", &scene, "--mesh", &mesh, "--up", "+y", "--traj", &traj, "--size", "48x32"]);
        a.extend(rest.iter().map(|e| (*e).to_owned()));
        a
    }

    fn bake(&self, extra: &[&str], out: &Path) -> Vec<String> {
        let mut a = self.on_scene("bake", None, &["--clip-frames", "3", "--lr", "3e-3", "--out", &s(out)]);
        a.extend(extra.iter().map(|e| (*e).to_owned()));
        a
    }
}

#[test]
fn bake_writes_an_effect_a_report_and_render_plays_it() {
    let st = setup();
    // A reference to bake toward: the physics frames from one static camera.
    let reference = st.dir.path().join("reference");
    ok(&st.on_scene("render", None, &["--orbit", "--orbit-degrees", "0", "--out", &s(&reference)]));
    assert!(reference.join("cameras.json").is_file() && reference.join("frame_0013.png").is_file());
    let out = st.dir.path().join("snow.baked.ron");
    let report = st.dir.path().join("report");
    let text = ok(&st
        .bake(&["--steps", "4", "--guidance", &format!("reference:{}", s(&reference)), "--report", &s(&report)], &out));
    for needle in ["== summary", "steps:     4", "Avg. Drift", "|L_guid|"] {
        assert!(text.contains(needle), "summary lacks {needle:?}: {text}");
    }
    let baked = BakedEffect::load(&out).expect("the baked effect loads");
    assert_eq!(baked.metadata.steps, 4);
    assert_eq!(baked.metadata.size, (48, 32));
    assert!(baked.metadata.guidance.starts_with("reference:"));
    for f in ["loss.png", "drift.png", "strip.png", "loss.csv", "drift.csv"] {
        assert!(report.join(f).is_file(), "report lacks {f}");
    }
    assert_eq!(std::fs::read_to_string(report.join("loss.csv")).expect("csv").lines().count(), 5);

    let frames = st.dir.path().join("baked-frames");
    let r = ok(&st.on_scene("render", None, &["--baked", &s(&out), "--every", "4", "--out", &s(&frames)]));
    assert!(r.contains("baked:") && frames.join("frame_0012.png").is_file(), "{r}");

    // Another scene is refused unless asked for.
    let other = st.dir.path().join("other.ply");
    ok(&args(&["demo-scene", "--out", &s(&other), "--gaussians", "4000", "--seed", "5"]));
    let e = fails(&st.on_scene("render", Some(&other), &["--baked", &s(&out), "--out", &s(&frames)]));
    assert!(e.contains("baked on another scene") && e.contains("--allow-other-scene"), "{e}");
}

#[test]
fn a_bake_interrupted_by_ctrl_c_resumes_to_the_same_bytes() {
    let st = setup();
    let whole = st.dir.path().join("whole.baked.ron");
    ok(&st.bake(&["--steps", "12", "--checkpoint-every", "2"], &whole));

    let cut = st.dir.path().join("cut.baked.ron");
    let checkpoint = st.dir.path().join("cut.baked.ron.checkpoint.ron");
    let mut child = Command::new(env!("CARGO_BIN_EXE_splat-weather"))
        .args(st.bake(&["--steps", "12", "--checkpoint-every", "2"], &cut))
        .env("SOURCE_DATE_EPOCH", "1800000000")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    let started = Instant::now();
    while !checkpoint.exists() && started.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(checkpoint.exists(), "a checkpoint appears within two minutes");
    let killed = Command::new("kill").args(["-INT", &child.id().to_string()]).status().expect("kill");
    assert!(killed.success());
    let status = child.wait().expect("wait");
    if status.success() {
        // The bake finished before the signal arrived: nothing was interrupted to test.
        eprintln!("note: the bake finished before Ctrl-C arrived");
    } else {
        assert_eq!(status.code(), Some(130), "Ctrl-C exits with 130 after writing a checkpoint");
        assert!(!cut.exists(), "no partial baked effect");
    }
    let text = ok(&st.bake(&["--steps", "12", "--checkpoint-every", "2", "--resume"], &cut));
    assert!(text.contains("resuming:"), "{text}");
    assert_eq!(std::fs::read(&cut).expect("cut"), std::fs::read(&whole).expect("whole"), "the same bytes");
}

/// `a` with the value of option `name` replaced.
fn with(mut a: Vec<String>, name: &str, value: &str) -> Vec<String> {
    let i = a.iter().position(|x| x == name).expect("option present") + 1;
    a[i] = value.into();
    a
}

#[test]
fn bad_bakes_are_refused_before_any_work() {
    let st = setup();
    let out = st.dir.path().join("x.baked.ron");
    let e = fails(&with(st.bake(&[], &out), "--clip-frames", "40"));
    assert!(e.contains("does not fit") && e.contains("14 frames"), "{e}");
    let e = fails(&st.bake(&["--guidance", "reference:/nonexistent/frames"], &out));
    assert!(e.contains("/nonexistent/frames"), "{e}");
    let e = fails(&st.bake(&["--guidance", "magic"], &out));
    assert!(e.contains("--guidance magic"), "{e}");
    let e = fails(&st.bake(&["--weighting", "constant:x"], &out));
    assert!(e.contains("--weighting"), "{e}");
    let e = fails(&st.bake(&["--without", "colour"], &out));
    assert!(e.contains("--without colour"), "{e}");
    let e = fails(&with(st.bake(&[], &out), "--traj", "/nonexistent/run.wtraj"));
    assert!(e.contains("/nonexistent/run.wtraj"), "{e}");
    let other = st.dir.path().join("other.ply");
    ok(&args(&["demo-scene", "--out", &s(&other), "--gaussians", "2000"]));
    let e = fails(&with(st.bake(&[], &out), "--scene", &s(&other)));
    assert!(e.contains("Gaussians") && e.contains("simulated on"), "{e}");
    assert!(!out.exists(), "nothing written");
}
