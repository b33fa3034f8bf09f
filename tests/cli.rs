//! The `splat-weather` binary: every subcommand succeeds on good input with exit code 0 and
//! fails on bad input with a non-zero exit code and a one-line cause naming the problem.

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
    let e = fails(&["effects", "hail"]);
    assert!(e.contains("hail") && e.contains("snowfall"), "{e}");
}

#[test]
fn simulate_writes_a_trajectory_that_sim_stats_reads() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run.wtraj");
    let out_s = out.to_string_lossy().into_owned();
    let text = ok(&["simulate", "--effect", "snowfall", "--frames", "3", "--seed", "1", "--out", &out_s]);
    assert!(text.contains("simulated 3 frames") && text.contains("2000 emitted"), "{text}");
    let stats = ok(&["sim-stats", &out_s]);
    assert!(stats.contains("totals: 3 frames") && stats.contains("snowfall"), "{stats}");
    let e = fails(&["simulate", "--frames", "0", "--out", &out_s]);
    assert!(e.contains("--frames"), "{e}");
    let bad = dir.path().join("bad.wtraj");
    std::fs::write(&bad, b"not a trajectory").expect("write");
    let e = fails(&["sim-stats", &bad.to_string_lossy()]);
    assert!(e.contains("bad.wtraj"), "{e}");
}
