//! The shipped weather presets against the paper (supplement §8.1–8.4) and the reference
//! configs, plus the precision of load errors, through the public `effects` API only.

use std::path::{Path, PathBuf};

use bevy_splat_weather::effects::{
    BUILTIN_PRESETS, EffectPreset, EmissionMode, EmissionRate, FreezeRule, PRESET_EXTENSION, PresetError,
    builtin_preset, builtin_preset_text, load_preset, save_preset,
};
use bevy_splat_weather::sim::MaterialKind;
use glam::Vec3;

fn asset_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/effects").join(format!("{name}.{PRESET_EXTENSION}"))
}

fn preset(name: &str) -> EffectPreset {
    builtin_preset(name).unwrap_or_else(|err| panic!("{err}"))
}

#[test]
fn all_four_builtin_presets_parse_and_validate() {
    assert_eq!(BUILTIN_PRESETS, ["snowfall", "rainfall", "sandstorm", "fog"]);
    for name in BUILTIN_PRESETS {
        let p = preset(name);
        p.validate().unwrap_or_else(|err| panic!("{err}"));
        assert_eq!(p.name, name);
        assert!(!p.description.is_empty());
    }
}

#[test]
fn every_preset_file_on_disk_equals_the_builtin() {
    for name in BUILTIN_PRESETS {
        let path = asset_path(name);
        let from_disk = load_preset(&path).unwrap_or_else(|err| panic!("{err}"));
        assert_eq!(from_disk, preset(name), "{}", path.display());
        let text = std::fs::read_to_string(&path).unwrap_or_else(|err| panic!("{}: {err}", path.display()));
        assert_eq!(Some(text.as_str()), builtin_preset_text(name));
    }
}

#[test]
fn asset_folder_holds_exactly_the_builtin_presets() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/effects");
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap_or_else(|err| panic!("{}: {err}", dir.display()))
        .filter_map(|entry| entry.ok()?.file_name().into_string().ok())
        .filter_map(|file| file.strip_suffix(&format!(".{PRESET_EXTENSION}")).map(str::to_owned))
        .collect();
    names.sort();
    let mut expected: Vec<String> = BUILTIN_PRESETS.iter().map(|s| s.to_string()).collect();
    expected.sort();
    assert_eq!(names, expected);
}

/// Values shared by all four effects: supplement §8.1 and the reference configs.
#[test]
fn shared_simulation_values_match_the_paper() {
    for name in BUILTIN_PRESETS {
        let p = preset(name);
        assert_eq!(p.grid_resolution, 64, "{name}: 64³ grid");
        assert_eq!(p.frames, 500, "{name}: 500 steps");
        assert_eq!(p.frame_dt, 4e-3, "{name}: mpm_step_size");
        assert_eq!(p.freeze.threshold, 1e-3, "{name}: active threshold");
        assert_eq!(p.emitter.interval_frames, 2, "{name}: every 2 frames");
        assert_eq!(p.material.density, 1000.0, "{name}: p_rho");
        assert_eq!(p.bake.regularisation.position, 0.1, "{name}: λ_xyz");
        assert_eq!(p.bake.regularisation.active_color, 35.0, "{name}: λ_C^active");
        assert!(p.bake.prompt_template.ends_with("Photorealistic, high detail"), "{name}");
    }
}

#[test]
fn snowfall_matches_supplement_8_3() {
    let p = preset("snowfall");
    assert_eq!(p.material.kind, MaterialKind::Snow);
    assert_eq!(p.material.youngs_modulus_scale, 0.14);
    assert_eq!(p.material.poisson_ratio, 0.2);
    assert_eq!(p.material.hardening, 10.0);
    assert_eq!(p.material.critical_compression, 2.5e-2);
    assert_eq!(p.material.critical_stretch, 4.5e-3);
    assert_eq!(p.emitter.mode, EmissionMode::Top);
    // The paper's 1000 per batch is reachable as PerBatch(1000); our default is a density.
    assert!(matches!(p.emitter.rate, EmissionRate::Density(d) if d > 0.0));
    let mut paper = p.clone();
    paper.emitter.rate = EmissionRate::PerBatch(1000);
    assert_eq!(paper.mean_batch_size(123.0), 1000.0);
    // On a box of side 7.5 (0.81 of it emits): 1000 / (2 · 4 ms · 45.56) = 2743 per s per unit².
    assert!((paper.density(0.81 * 7.5 * 7.5) - 2743.5).abs() < 1.0);
    assert_eq!(p.emitter.initial_velocity, Vec3::new(0.0, -0.5, 0.0));
    assert_eq!(p.emitter.velocity_variation, Vec3::new(0.1, 0.0, 0.1));
    assert_eq!(p.emitter.region.min, Vec3::new(0.05, 0.8, 0.05));
    assert_eq!(p.gravity, Vec3::new(0.0, -9.8, 0.0));
    assert_eq!(p.freeze.rule, FreezeRule::VerticalDisplacement);
    assert_eq!(p.appearance.active.opacity, 0.8);
    assert_eq!(p.appearance.active.color, Vec3::new(0.95, 0.95, 0.97));
    assert_eq!(p.appearance.active.warmup_frames, 250);
    assert_eq!(p.appearance.collided.opacity, 1.0);
    assert!(p.collision.accumulate && !p.collision.flatten && p.collision.wetness.is_none());
    assert_eq!(
        p.bake.prompt("table with a vase on it in a garden"),
        "Fluffy snowflakes are falling in a table with a vase on it in a garden, accumulating on surfaces. \
         Photorealistic, high detail"
    );
}

#[test]
fn rainfall_matches_supplement_8_2_and_8_3() {
    let p = preset("rainfall");
    assert_eq!(p.material.kind, MaterialKind::Water);
    assert_eq!(p.material.youngs_modulus_scale, 0.08);
    assert_eq!(p.material.poisson_ratio, 0.45);
    assert!(matches!(p.emitter.rate, EmissionRate::Density(d) if d > 0.0));
    assert_eq!(p.emitter.initial_velocity, Vec3::new(0.0, -0.5, 0.0));
    assert_eq!(p.gravity, Vec3::new(0.0, -9.8, 0.0));
    let streak = p.appearance.active.scale;
    assert!(streak.y > streak.x && streak.y > streak.z, "rain drops are elongated along y");
    assert!(p.appearance.active.streak > 0.0, "rain draws as streaks along its velocity");
    assert_eq!(p.appearance.active.color, Vec3::new(0.7, 0.75, 0.85));
    assert_eq!(p.appearance.collided.opacity, 0.0, "§8.2: collided rain is invisible");
    let wetness = p.collision.wetness.as_ref().expect("rain wets surfaces");
    assert_eq!((wetness.resolution, wetness.kernel_radius), (64, 2));
    assert_eq!((wetness.deposit, wetness.decay_rate, wetness.darkening), (0.5, 0.95, 0.2));
    assert!(p.bake.prompt_template.starts_with("Rain falling in a {scene_description}, wetting the surfaces."));
}

#[test]
fn sandstorm_matches_supplement_8_2_and_8_3() {
    let p = preset("sandstorm");
    assert_eq!(p.material.kind, MaterialKind::Sand);
    assert_eq!(p.material.youngs_modulus_scale, 0.08);
    assert_eq!(p.material.poisson_ratio, 0.3);
    assert_eq!(p.material.friction_angle_deg, 45.0);
    // The paper's 1000 grains per batch on a box of side 7.5 (the demo scene's).
    assert!((p.mean_batch_size(0.81 * 7.5 * 7.5) - 1000.0).abs() < 1.0);
    assert_eq!(p.emitter.initial_velocity.x, 1.0);
    // "strong horizontal velocity (0.8-1.2) and minor vertical variation (-0.2 to 0.2)"
    let v = p.emitter.initial_velocity;
    let dv = p.emitter.velocity_variation;
    assert!(((v.x - dv.x) - 0.8).abs() < 1e-6 && ((v.x + dv.x) - 1.2).abs() < 1e-6);
    assert_eq!((v.y - dv.y, v.y + dv.y), (-0.2, 0.2));
    assert_eq!(p.gravity, Vec3::new(0.0, -9.8, 0.0));
    assert_eq!(p.freeze.rule, FreezeRule::Displacement);
    assert_eq!(p.appearance.active.color, Vec3::new(0.76, 0.6, 0.42));
    assert!(p.collision.flatten && p.appearance.collided.anisotropy < 1.0, "§8.2: thin, flat accumulations");
    let clones = p.appearance.clones.as_ref().expect("sand has clones");
    assert_eq!((clones.count_per_particle, clones.offset_min, clones.offset_max), (1, 0.001, 0.005));
}

#[test]
fn fog_matches_supplement_8_3() {
    let p = preset("fog");
    assert_eq!(p.material.kind, MaterialKind::Water);
    assert_eq!(p.material.youngs_modulus_scale, 0.08);
    assert_eq!(p.emitter.mode, EmissionMode::Volumetric);
    assert!((p.mean_batch_size(0.81 * 7.5 * 7.5) - 5000.0).abs() < 1.0, "the paper's 5000 on a 7.5 box");
    assert_eq!(p.emitter.initial_velocity, Vec3::new(0.5, 0.0, 0.0));
    assert_eq!(p.emitter.velocity_variation, Vec3::splat(0.1));
    assert_eq!(p.gravity, Vec3::new(0.5, -0.1, 0.0));
    assert_eq!(p.freeze.rule, FreezeRule::LeaveBoxOnly);
    assert_eq!(p.appearance.active.opacity, 0.3);
    assert_eq!(p.appearance.active.scale, Vec3::splat(0.01));
    assert!(!p.collision.accumulate);
    let emitted = p.emitted_particle_count(0.81 * 7.5 * 7.5);
    assert!((emitted - 1.25e6).abs() < 300.0, "reference: fog emits 1.25M particles, here {emitted}");
}

#[test]
fn ron_round_trip_reproduces_every_preset() {
    for name in BUILTIN_PRESETS {
        let p = preset(name);
        let text = p.to_ron_string();
        let back = EffectPreset::from_ron_str(&text, "round-trip.weather.ron").unwrap_or_else(|err| panic!("{err}"));
        assert_eq!(back, p, "{name}");
    }
}

#[test]
fn saved_preset_loads_back_equal() {
    let dir = tempfile::tempdir().unwrap_or_else(|err| panic!("{err}"));
    let path = dir.path().join("custom.weather.ron");
    let mut p = preset("rainfall");
    p.name = "drizzle".into();
    p.emitter.rate = EmissionRate::PerBatch(200);
    save_preset(&p, &path).unwrap_or_else(|err| panic!("{err}"));
    assert_eq!(load_preset(&path).unwrap_or_else(|err| panic!("{err}")), p);
}

#[test]
fn unknown_key_names_file_line_column_and_the_expected_keys() {
    let text = preset("snowfall").to_ron_string();
    let line = text.lines().position(|l| l.trim_start().starts_with("interval_frames")).unwrap_or(0) + 1;
    let text = text.replacen("interval_frames", "interval_frame", 1);
    let err = EffectPreset::from_ron_str(&text, "snow-edit.weather.ron").unwrap_err();
    assert!(matches!(err, PresetError::UnknownField { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.starts_with(&format!("snow-edit.weather.ron:{line}:9: ")), "{msg}");
    assert!(msg.contains("unknown key `emitter.interval_frame`"), "{msg}");
    assert!(msg.contains("expected one of") && msg.contains("`interval_frames`"), "{msg}");
}

#[test]
fn out_of_range_value_names_file_field_value_and_range() {
    let text = preset("rainfall").to_ron_string().replacen("poisson_ratio: 0.45", "poisson_ratio: 0.55", 1);
    let err = EffectPreset::from_ron_str(&text, "rain-edit.weather.ron").unwrap_err();
    match &err {
        PresetError::OutOfRange { source_name, field, value, allowed } => {
            assert_eq!(source_name, "rain-edit.weather.ron");
            assert_eq!(field, "material.poisson_ratio");
            assert_eq!(value, "0.55");
            assert_eq!(allowed, "in [0, 0.5)");
        }
        other => panic!("expected OutOfRange, got {other:?}"),
    }
    assert_eq!(
        err.to_string(),
        "rain-edit.weather.ron: `material.poisson_ratio` = 0.55 is out of range: must be in [0, 0.5)"
    );
}

#[test]
fn the_stationary_material_is_refused_in_a_preset() {
    let text = preset("snowfall").to_ron_string().replacen("kind: Snow", "kind: Stationary", 1);
    assert!(text.contains("kind: Stationary"), "the edit applied");
    let err = EffectPreset::from_ron_str(&text, "edit.weather.ron").unwrap_err();
    match &err {
        PresetError::Invalid { field, problem, .. } => {
            assert_eq!(field, "material.kind");
            assert!(problem.contains("Snow, Water or Sand"), "{problem}");
        }
        other => panic!("expected Invalid, got {other:?}"),
    }
    // And an unknown key inside the solver's material type is still named by its section.
    let text = preset("snowfall").to_ron_string().replacen("hardening:", "hardenin:", 1);
    let msg = EffectPreset::from_ron_str(&text, "edit.weather.ron").unwrap_err().to_string();
    assert!(msg.contains("unknown key `material.hardenin`"), "{msg}");
}

#[test]
fn syntax_error_names_file_line_and_column() {
    // Line 3 lacks the comma after the description; RON reports the next key's position.
    let text = "(\n    name: \"x\",\n    description: \"y\"\n    material: (),\n)\n";
    let err = EffectPreset::from_ron_str(text, "broken.weather.ron").unwrap_err();
    match &err {
        PresetError::Syntax { source_name, line, column, message } => {
            assert_eq!(source_name, "broken.weather.ron");
            assert_eq!((*line, *column), (4, 5));
            assert!(message.to_lowercase().contains("comma"), "{message}");
        }
        other => panic!("expected Syntax, got {other:?}"),
    }
    assert!(err.to_string().starts_with("broken.weather.ron:4:5: "), "{err}");
}

#[test]
fn missing_file_error_names_the_file() {
    let path = Path::new("/definitely/not/here.weather.ron");
    let err = load_preset(path).unwrap_err();
    assert!(matches!(err, PresetError::Io { .. }));
    assert!(err.to_string().starts_with("/definitely/not/here.weather.ron: "), "{err}");
}

#[test]
fn unknown_builtin_preset_lists_the_known_names() {
    let err = builtin_preset("hailstorm").unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("`hailstorm`"), "{msg}");
    for name in BUILTIN_PRESETS {
        assert!(msg.contains(name), "{msg}");
    }
}

#[test]
fn key_values_cover_what_a_user_tunes() {
    let kv = preset("fog").key_values();
    let keys: Vec<&str> = kv.iter().map(|(k, _)| k.as_str()).collect();
    for key in [
        "material.kind",
        "material.youngs_modulus_scale",
        "material.poisson_ratio",
        "emitter.rate",
        "emitter.interval_frames",
        "emitter.initial_velocity",
        "emitter.velocity_variation",
        "gravity",
        "grid_resolution",
        "frames",
        "freeze",
        "appearance.active",
        "collision",
    ] {
        assert!(keys.contains(&key), "missing {key} in {keys:?}");
    }
    let value = |key: &str| kv.iter().find(|(k, _)| k == key).map(|(_, v)| v.clone()).unwrap_or_default();
    assert!(value("emitter.rate").contains("13717 particles per second per scene unit² of ground"), "{kv:?}");
    assert_eq!(value("gravity"), "(0.5, -0.1, 0) units/s²");
}
