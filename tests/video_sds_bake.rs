//! Baking with the CogVideoX guidance through onnxruntime, on the tiny export (96×64, 9
//! frames): the same seed gives bit-identical networks, they move away from the physics, the
//! `.baked.ron` plays; the CLI bakes and plays the same way and refuses, before any work and
//! without writing anything, a missing folder, a broken export, another clip shape, another
//! prompt, and a missing onnxruntime library (the library loads once per process, so that case
//! runs the CLI with `ORT_DYLIB_PATH` pointing nowhere).

#![cfg(feature = "onnx")]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use bevy_splat_weather::bake::asset::{BakeMetadata, FinalLosses};
use bevy_splat_weather::bake::sds::{VideoSds, VideoSdsOptions};
use bevy_splat_weather::bake::{Bake, BakeInputs, BakeOptions, BakedEffect, TrainingRun, Weighting};
use bevy_splat_weather::dynamics::{BakedPlayback, NeuralDynamics};
use bevy_splat_weather::effects::{EffectPreset, builtin_preset};
use bevy_splat_weather::scene::Camera;
use common::cogvideox::{fixture, onnxruntime, scratch_copy};
use common::weather::{block, block_scene_cloud, composer, simulate, small};
use glam::Vec3;

const W: u32 = 96;
const H: u32 = 64;
const CLIP: u32 = 9;
const FRAMES: u32 = 14;
const STEPS: u32 = 3;

fn snow_preset() -> EffectPreset {
    let mut p = small("snowfall", 60);
    p.frames = FRAMES;
    p.appearance.active.warmup_frames = 0;
    p.appearance.active.scale = Vec3::splat(0.012);
    p.appearance.active.opacity = 0.9;
    p
}

fn bits(d: &NeuralDynamics) -> Vec<u32> {
    d.tensors().iter().flat_map(|t| t.iter().map(|v| v.to_bits())).collect()
}

#[test]
fn a_bake_with_cogvideox_is_reproducible_moves_the_networks_and_plays() {
    if !onnxruntime() {
        return;
    }
    let preset = snow_preset();
    let scene = block_scene_cloud();
    let (mut header, records) = simulate(&preset, FRAMES, 3);
    header.scene_gaussians = scene.len() as u64;
    let run = TrainingRun::from_records(header.clone(), &records, Some(block().bounds())).expect("run");
    let camera = Camera::look_at(Vec3::new(0.5, 0.42, -0.25), Vec3::new(0.5, 0.2, 0.5), Vec3::Y, W, H, 0.9);
    let options =
        BakeOptions { steps: STEPS, clip_frames: CLIP, width: W, height: H, seed: 11, ..BakeOptions::default() };
    let bake = || {
        let sds = VideoSds::open(&fixture(), VideoSdsOptions::default()).expect("guidance");
        let inputs = BakeInputs { scene: &scene, run: &run, cameras: vec![camera], guidance: Box::new(sds) };
        let mut b = Bake::new(options.clone(), inputs).expect("bake");
        let mut history = Vec::new();
        while !b.finished() {
            history.push(b.step().expect("step"));
        }
        (b.state().dynamics.clone(), history)
    };
    let (first, history) = bake();
    let (second, _) = bake();
    assert_eq!(bits(&first), bits(&second), "same seed, same networks, bit for bit");
    let untrained = NeuralDynamics::new(options.dynamics.clone(), options.seed);
    assert_ne!(bits(&first), bits(&untrained), "the guidance moved the networks");
    for r in &history {
        assert!(r.guidance.is_finite() && r.guidance > 0.0, "step {}: |L_SDS| {}", r.step, r.guidance);
        let stages: Vec<&str> = r.guidance_stages.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(stages, ["encode", "transformer", "vjp", "algebra"]);
    }

    let metadata = BakeMetadata {
        scene_hash: "0".into(),
        scene_gaussians: scene.len() as u64,
        trajectory_hash: "0".into(),
        trajectory_seed: 3,
        trajectory_frames: FRAMES,
        steps: STEPS,
        guidance: format!("cogvideox:{}", fixture().display()),
        weighting: Weighting::Adaptive,
        through_time: false,
        clip_frames: CLIP,
        size: (W, H),
        seed: 11,
        final_losses: FinalLosses::default(),
        avg_drift: None,
        created: "2026-12-16T00:00:00Z".into(),
        software: "test".into(),
    };
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("snow.baked.ron");
    BakedEffect::new(preset.clone(), first.clone(), metadata).save(&path).expect("save");
    let loaded = BakedEffect::load(&path).expect("load");
    assert_eq!(bits(&loaded.dynamics), bits(&first));
    let mut composer = composer(&loaded.preset, &header.frame, Some(block().bounds()), header.seed);
    let mut playback = BakedPlayback::new(loaded.dynamics, &composer, header.frame);
    let mut drawn = 0;
    for r in &records {
        composer.push(r);
        playback.advance(&composer);
        let w = playback.weather_gaussians(&composer);
        assert!((0..w.len()).all(|i| w.is_finite_at(i)), "frame {}: finite Gaussians", r.frame);
        drawn += w.len();
    }
    assert!(drawn > 0 && !playback.is_physics());
}

#[cfg(feature = "cli")]
fn cli(args: &[String], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_splat-weather"));
    c.args(args).env("SOURCE_DATE_EPOCH", "1800000000");
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("run splat-weather")
}

#[cfg(feature = "cli")]
fn ok(args: &[String]) -> String {
    let out = cli(args, &[]);
    assert!(out.status.success(), "{args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs a command that must fail with a one-line cause; returns it.
#[cfg(feature = "cli")]
fn fails(args: &[String], env: &[(&str, &str)]) -> String {
    let out = cli(args, env);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{args:?} should fail; stdout: {}", String::from_utf8_lossy(&out.stdout));
    assert_eq!(err.trim().lines().count(), 1, "one-line cause expected, got: {err}");
    err
}

#[cfg(feature = "cli")]
fn s(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

/// A demo scene and a 14-frame small snowfall over it, as `simulate` writes them.
#[cfg(feature = "cli")]
fn setup(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let scene = dir.join("scene.ply");
    let mesh = dir.join("scene.obj");
    let a = |v: &[&str]| v.iter().map(|x| (*x).to_owned()).collect::<Vec<_>>();
    ok(&a(&["demo-scene", "--out", &s(&scene), "--mesh-out", &s(&mesh), "--gaussians", "3000"]));
    let mut p = builtin_preset("snowfall").expect("preset");
    p.grid_resolution = 32;
    p.emitter.rate = bevy_splat_weather::effects::EmissionRate::PerBatch(80);
    p.emitter.region.min.y = 0.55;
    p.emitter.region.max.y = 0.6;
    p.appearance.active.warmup_frames = 0;
    p.appearance.active.scale = Vec3::splat(0.05);
    let preset = dir.join("small.weather.ron");
    std::fs::write(&preset, p.to_ron_string()).expect("preset");
    let traj = dir.join("run.wtraj");
    ok(&a(&[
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
        &FRAMES.to_string(),
        "--out",
        &s(&traj),
    ]));
    (scene, mesh, traj)
}

#[cfg(feature = "cli")]
#[test]
fn the_cli_bakes_with_cogvideox_and_refuses_bad_setups_before_any_work() {
    if !onnxruntime() {
        return;
    }
    let tmp = tempfile::tempdir().expect("tmp");
    let (scene, mesh, traj) = setup(tmp.path());
    let out = tmp.path().join("snow.baked.ron");
    let bake = |guidance: &str, extra: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = [
            "bake",
            "--scene",
            &s(&scene),
            "--mesh",
            &s(&mesh),
            "--up",
            "+y",
            "--traj",
            &s(&traj),
            "--size",
            "96x64",
            "--clip-frames",
            "9",
            "--steps",
            "2",
            "--guidance",
            guidance,
            "--out",
            &s(&out),
        ]
        .iter()
        .map(|x| (*x).to_owned())
        .collect();
        a.extend(extra.iter().map(|x| (*x).to_owned()));
        a
    };
    let g = format!("cogvideox:{}", s(&fixture()));

    // Refusals first: each must leave no output and no checkpoint behind.
    let nothing_written = |what: &str| {
        let names: Vec<String> = std::fs::read_dir(tmp.path())
            .expect("dir")
            .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
            .filter(|n| n.starts_with("snow.baked"))
            .collect();
        assert!(names.is_empty(), "{what}: wrote {names:?}");
    };
    let e = fails(&bake("cogvideox:/nonexistent/export", &[]), &[]);
    assert!(e.contains("/nonexistent/export: no such folder"), "{e}");
    let (_copy, broken) = scratch_copy();
    std::fs::remove_file(broken.join("vae_encoder_vjp.onnx")).expect("rm");
    let e = fails(&bake(&format!("cogvideox:{}", s(&broken)), &[]), &[]);
    assert!(e.contains("vae_encoder_vjp.onnx: missing (graph vae_encoder_vjp"), "{e}");
    let mut other_size = bake(&g, &[]);
    let at = other_size.iter().position(|a| a == "96x64").expect("size");
    other_size[at] = "48x32".into();
    let e = fails(&other_size, &[]);
    assert!(e.contains("takes clips of 9 frames at 96×64") && e.contains("renders 9 frames at 48×32"), "{e}");
    let e = fails(&bake(&g, &["--scene-description", "a stone fox statue on a pedestal"]), &[]);
    assert!(e.contains("a stone fox statue on a pedestal") && e.contains("tools/export_cogvideox.py"), "{e}");
    assert!(e.contains("was exported for \"Fluffy snowflakes are falling in a garden"), "{e}");
    let e = fails(&bake(&g, &[]), &[("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so.1.31.1")]);
    assert!(e.contains("ORT_DYLIB_PATH=/nonexistent/libonnxruntime.so.1.31.1: no such file"), "{e}");
    assert!(e.contains("pip install onnxruntime==1.31.1"), "{e}");
    let e = fails(&bake("none", &["--sds", "image"]), &[]);
    assert!(e.contains("--sds is an option of --guidance cogvideox:DIR"), "{e}");
    let e = fails(&bake(&g, &["--sds", "pixel"]), &[]);
    assert!(e.contains("--sds pixel: expected latent, image or nfsd"), "{e}");
    nothing_written("refusals");

    // The bake itself, with the matching description, and the result played.
    let stdout = ok(&bake(&g, &["--scene-description", "garden", "--ort-threads", "1"]));
    assert!(
        stdout.contains("guidance:  CogVideoX (tiny export)") && stdout.contains("sds latent, s 100, posterior latent"),
        "{stdout}"
    );
    assert!(stdout.contains("onnxruntime 1.31.1") && stdout.contains("on CPU, 1 threads"), "{stdout}");
    let baked = BakedEffect::load(&out).expect("baked");
    assert_eq!((baked.metadata.steps, baked.metadata.guidance.as_str()), (2, g.as_str()));
    assert!(baked.metadata.final_losses.guidance > 0.0);
    let frames = tmp.path().join("frames");
    let r = ok(&[
        "render",
        "--scene",
        &s(&scene),
        "--mesh",
        &s(&mesh),
        "--up",
        "+y",
        "--traj",
        &s(&traj),
        "--baked",
        &s(&out),
        "--size",
        "48x32",
        "--every",
        "6",
        "--out",
        &s(&frames),
    ]
    .iter()
    .map(|x| (*x).to_owned())
    .collect::<Vec<_>>());
    assert!(r.contains("baked:") && frames.join("frame_0012.png").is_file(), "{r}");
}
