//! Unit tests of the effects module: built-in values, error precision, round trips.

use glam::Vec3;

use super::*;
use crate::sim::MaterialKind;

fn snow() -> EffectPreset {
    builtin_preset("snowfall").expect("built-in snowfall preset is valid")
}

/// Parses `text` and returns the error message it must produce.
fn error_of(text: &str) -> String {
    match EffectPreset::from_ron_str(text, "test.weather.ron") {
        Ok(_) => panic!("expected an error"),
        Err(err) => err.to_string(),
    }
}

#[test]
fn every_builtin_preset_parses_validates_and_keeps_its_name() {
    for name in BUILTIN_PRESETS {
        let preset = builtin_preset(name).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(preset.name, name);
        assert_eq!(preset.grid_resolution, 64);
        assert_eq!(preset.frames, 500);
        assert_eq!(preset.frame_dt, 4e-3);
        assert_eq!(preset.emitter.interval_frames, 2);
        assert_eq!(preset.freeze.threshold, 1e-3);
        assert_eq!(preset.material.density, 1000.0);
    }
}

#[test]
fn builtin_presets_match_the_paper() {
    let snow = snow();
    assert_eq!(snow.material.kind, MaterialKind::Snow);
    assert_eq!((snow.material.youngs_modulus_scale, snow.material.poisson_ratio), (0.14, 0.2));
    assert_eq!(snow.appearance.active.warmup_frames, 250);

    let rain = builtin_preset("rainfall").unwrap();
    assert_eq!((rain.material.kind, rain.material.poisson_ratio), (MaterialKind::Water, 0.45));
    assert_eq!(rain.appearance.collided.opacity, 0.0);
    assert!(rain.collision.wetness.is_some());

    let sand = builtin_preset("sandstorm").unwrap();
    assert_eq!(sand.emitter.initial_velocity, Vec3::new(1.0, 0.0, 0.0));
    assert_eq!(sand.freeze.rule, FreezeRule::Displacement);
    assert!(sand.collision.flatten && sand.appearance.clones.is_some());

    let fog = builtin_preset("fog").unwrap();
    assert_eq!(fog.gravity, Vec3::new(0.5, -0.1, 0.0));
}

#[test]
fn unknown_builtin_name_lists_the_known_ones() {
    let msg = builtin_preset("hail").unwrap_err().to_string();
    assert!(msg.contains("`hail`") && msg.contains("snowfall, rainfall, sandstorm, fog"), "{msg}");
}

#[test]
fn ron_round_trip_is_lossless() {
    for preset in builtin_presets().unwrap() {
        let text = preset.to_ron_string();
        assert_eq!(EffectPreset::from_ron_str(&text, "round-trip").unwrap(), preset);
    }
}

#[test]
fn unknown_key_in_a_nested_section_is_named_with_its_path_and_position() {
    let text = snow().to_ron_string();
    let text = text.replacen("warmup_frames:", "warmup_framez: 3,\n            warmup_frames:", 1);
    let msg = error_of(&text);
    assert!(msg.starts_with("test.weather.ron:"), "{msg}");
    assert!(msg.contains("unknown key `appearance.active.warmup_framez`"), "{msg}");
    assert!(msg.contains("`warmup_frames`"), "{msg}");
}

#[test]
fn unknown_key_position_is_the_key_line_and_column() {
    let text = snow().to_ron_string();
    let line = text.lines().position(|l| l.contains("poisson_ratio")).unwrap() + 1;
    let text = text.replacen("poisson_ratio", "poisson", 1);
    match EffectPreset::from_ron_str(&text, "p.ron") {
        Err(PresetError::UnknownField { line: l, column, field, expected, .. }) => {
            assert_eq!(field, "material.poisson");
            assert_eq!(l, line);
            assert_eq!(column, 9, "indented by two levels of four spaces");
            assert!(expected.iter().any(|e| e == "poisson_ratio"));
        }
        other => panic!("expected UnknownField, got {other:?}"),
    }
}

#[test]
fn missing_key_is_named_with_its_path() {
    let text = snow().to_ron_string().replacen("frames: 500,", "", 1);
    assert!(error_of(&text).contains("missing key `frames`"));
}

#[test]
fn unknown_enum_value_lists_the_choices() {
    let text = snow().to_ron_string().replacen("kind: Snow", "kind: Slush", 1);
    let msg = error_of(&text);
    assert!(msg.contains("`Slush`") && msg.contains("`Snow`, `Water`, `Sand`"), "{msg}");
}

/// A change applied to a valid preset.
type Edit = fn(&mut EffectPreset);

#[test]
fn out_of_range_values_name_field_value_and_range() {
    let cases: [(Edit, &str); 8] = [
        (|p| p.material.poisson_ratio = 0.5, "`material.poisson_ratio` = 0.5 is out of range: must be in [0, 0.5)"),
        (|p| p.material.youngs_modulus_scale = 0.0, "`material.youngs_modulus_scale` = 0"),
        (|p| p.material.friction_angle_deg = 90.0, "must be in (0, 90)"),
        (|p| p.grid_resolution = 4, "`grid_resolution` = 4 is out of range: must be in [8, 512]"),
        (|p| p.frame_dt = f32::NAN, "`frame_dt` = NaN"),
        (|p| p.emitter.region.max.y = 1.5, "`emitter.region.max.y` = 1.5"),
        (|p| p.appearance.active.color.z = 1.2, "`appearance.active.color.z` = 1.2"),
        (|p| p.appearance.collided.scale.x = -1.0, "`appearance.collided.scale.x` = -1"),
    ];
    for (edit, expected) in cases {
        let mut preset = snow();
        edit(&mut preset);
        let msg = preset.validate().unwrap_err().to_string();
        assert!(msg.starts_with("preset snowfall: "), "{msg}");
        assert!(msg.contains(expected), "{msg} should contain {expected}");
    }
}

#[test]
fn empty_emitter_region_is_rejected() {
    let mut preset = snow();
    preset.emitter.region.min.y = preset.emitter.region.max.y;
    let msg = preset.validate().unwrap_err().to_string();
    assert!(msg.contains("`emitter.region`") && msg.contains("min.y = 0.95 must be less than max.y"), "{msg}");
}

#[test]
fn emission_faster_than_the_cfl_limit_is_rejected() {
    let mut preset = snow();
    preset.emitter.initial_velocity.y = -30.0;
    let msg = preset.validate().unwrap_err().to_string();
    assert!(msg.contains("emitter.initial_velocity.y") && msg.contains("≤ 25"), "{msg}");
}

#[test]
fn prompt_without_placeholder_is_rejected() {
    let mut preset = snow();
    preset.bake.prompt_template = "Snow everywhere".into();
    assert!(preset.validate().unwrap_err().to_string().contains("`{scene_description}`"));
    assert_eq!(
        snow().bake.prompt("garden"),
        "Fluffy snowflakes are falling in a garden, accumulating on surfaces. Photorealistic, high detail"
    );
}

#[test]
fn wetness_kernel_wider_than_its_grid_is_rejected() {
    let mut rain = builtin_preset("rainfall").unwrap();
    if let Some(w) = rain.collision.wetness.as_mut() {
        w.resolution = 4;
    }
    assert!(rain.validate().unwrap_err().to_string().contains("collision.wetness.kernel_radius"));
}

#[test]
fn key_values_show_the_physics_and_the_look() {
    let kv = snow().key_values();
    let get = |key: &str| kv.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str()).unwrap_or("");
    assert_eq!(get("material.kind"), "snow");
    assert!(get("material.youngs_modulus_scale").contains("1.4e5 Pa"), "{kv:?}");
    assert!(get("emitter.rate").contains("per scene unit² of ground"), "{kv:?}");
    assert!(get("emitter.interval_frames").contains("250 batches"));
    assert!(get("gravity").contains("-9.8"));
    assert!(get("freeze").contains("0.001"));
    assert!(get("appearance.active").contains("opacity 0.8"));
    assert!(get("collision").contains("accumulated"));
    let fog = builtin_preset("fog").unwrap().key_values();
    assert!(!fog.iter().any(|(k, _)| k == "appearance.collided"), "fog has no collided set");
}
