//! `.baked.ron` files: a baked effect round-trips exactly, and every way a file can be wrong
//! — syntax, unknown or missing keys, another format or version, an out-of-range preset, a
//! layer of the wrong shape, a missing head, a non-finite weight — is a named error.

mod common;

use bevy_splat_weather::bake::{BakedEffect, BakedError};
use bevy_splat_weather::dynamics::{DynamicsConfig, NeuralDynamics};
use bevy_splat_weather::effects::builtin_preset;

fn baked(config: DynamicsConfig) -> BakedEffect {
    let mut d = NeuralDynamics::new(config, 7);
    // Trained-looking heads: arbitrary non-zero values, some tiny, some large.
    let mut x = 0.37f32;
    for t in d.tensors_mut() {
        for v in t.iter_mut() {
            x = (x * 3.7 + 0.11).fract();
            *v = (x - 0.5) * 1e-3_f32.powf(x);
        }
    }
    BakedEffect::new(builtin_preset("snowfall").expect("preset"), d, common::baked::metadata())
}

#[test]
fn a_baked_effect_round_trips_exactly() {
    for config in [
        DynamicsConfig::default(),
        DynamicsConfig::supplement(),
        DynamicsConfig { shared_appearance: true, motion: false, ..DynamicsConfig::default() },
    ] {
        let b = baked(config);
        let text = b.to_ron_string();
        let back = BakedEffect::from_ron_str(&text, "x.baked.ron").expect("loads");
        assert_eq!(back, b, "every weight read back to the same bits");
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("snow.baked.ron");
        b.save(&path).expect("save");
        assert_eq!(BakedEffect::load(&path).expect("load"), b);
        assert!(std::fs::read_dir(dir.path()).expect("dir").count() == 1, "no temporary file left");
    }
}

fn err(text: &str) -> String {
    BakedEffect::from_ron_str(text, "bad.baked.ron").expect_err("must be refused").to_string()
}

#[test]
fn malformed_files_name_the_field_and_the_problem() {
    let good = baked(DynamicsConfig::default());
    let text = good.to_ron_string();

    let e = err(&text[..text.len() / 2]);
    assert!(e.starts_with("bad.baked.ron:"), "truncated: {e}");

    let unknown = text.replacen("scene_gaussians:", "scene_gausians:", 1);
    let e = err(&unknown);
    assert!(e.contains("bad.baked.ron:") && e.contains("scene_gausians"), "unknown key: {e}");

    let e = err(&text.replacen("\"bevy_splat_weather.baked\"", "\"something.else\"", 1));
    assert!(e.contains("`format`") && e.contains("something.else"), "{e}");
    let e = err(&text.replacen("version: 1,", "version: 7,", 1));
    assert!(e.contains("`version` is 7"), "{e}");

    let mut p = good.clone();
    p.preset.material.poisson_ratio = 0.7;
    let e = err(&p.to_ron_string());
    assert!(e.contains("material.poisson_ratio"), "preset out of range: {e}");

    let mut short = good.clone();
    short.dynamics.active.mlp.backbone[0].weight.pop();
    let e = err(&short.to_ron_string());
    assert!(e.contains("dynamics.active.mlp.backbone[0].weight") && e.contains("6016"), "{e}");

    let mut wide = good.clone();
    wide.dynamics.collided.mlp.backbone[0].inputs = 47;
    let e = err(&wide.to_ron_string());
    assert!(e.contains("dynamics.collided.mlp.backbone[0].inputs") && e.contains("expected 35"), "{e}");

    let mut headless = good.clone();
    headless.dynamics.active.mlp.motion_head = None;
    let e = err(&headless.to_ron_string());
    assert!(e.contains("dynamics.active.mlp.motion_head"), "{e}");

    let mut nan = good.clone();
    nan.dynamics.active.mlp.appearance_head.bias[3] = f32::NAN;
    let e = err(&nan.to_ron_string());
    assert!(e.contains("dynamics.active.mlp.appearance_head.bias[3]") && e.contains("not finite"), "{e}");

    let mut freqs = good.clone();
    freqs.dynamics.active.position.frequencies.truncate(4);
    let e = err(&freqs.to_ron_string());
    assert!(e.contains("dynamics.active.position.frequencies"), "{e}");

    let mut huge = good.clone();
    huge.dynamics.config.hidden = 1 << 20;
    let e = err(&huge.to_ron_string());
    assert!(e.contains("dynamics.config.hidden"), "a huge network is refused before use: {e}");

    let e = BakedEffect::load(std::path::Path::new("/nonexistent/x.baked.ron")).expect_err("missing").to_string();
    assert!(e.contains("/nonexistent/x.baked.ron") && e.contains("cannot read"), "{e}");
    assert!(matches!(BakedEffect::from_ron_str("(", "x"), Err(BakedError::Syntax { .. })));
}
