//! The bake end to end on a small simulated snowfall: untrained networks are the physics bit
//! for bit, physics-only guidance changes nothing, reference clips with a known change to the
//! weather (tinted, half-opaque snow; an extra drift velocity) are recovered, the adaptive
//! weighting is the paper's, ablations do what they say, and a resumed bake is the
//! uninterrupted one.

mod common;

use std::path::Path;

use bevy_splat_weather::bake::checkpoint::Checkpoint;
use bevy_splat_weather::bake::{
    Bake, BakeError, BakeInputs, BakeOptions, ClipStart, Guidance, GuidanceOutput, GuidanceStep, PhysicsOnly,
    ReferenceClip, RenderedClip, TrainingRun, Weighting,
};
use bevy_splat_weather::dynamics::{BakedPlayback, DynamicsConfig, NeuralDynamics};
use bevy_splat_weather::effects::EffectPreset;
use bevy_splat_weather::effects::trajectory::{FrameRecord, TrajectoryHeader};
use bevy_splat_weather::render::{RenderOptions, render, rgba8_from_colors, write_png};
use bevy_splat_weather::scene::Camera;
use bevy_splat_weather::scene::camera::json::{NamedCamera, write_cameras};
use bevy_splat_weather::splat::GaussianCloud;
use common::weather::{block, block_scene_cloud, composer, simulate, small};
use glam::Vec3;

const W: u32 = 96;
const H: u32 = 64;
const FRAMES: u32 = 36;

struct Scenario {
    scene: GaussianCloud,
    header: TrajectoryHeader,
    records: Vec<FrameRecord>,
    run: TrainingRun,
    camera: Camera,
}

/// A short snowfall over the block with flakes big enough to cover a few pixels.
fn snow_preset() -> EffectPreset {
    let mut p = small("snowfall", 60);
    p.frames = FRAMES;
    p.appearance.active.warmup_frames = 0;
    p.appearance.active.scale = Vec3::splat(0.012);
    p.appearance.active.opacity = 0.9;
    p.appearance.collided.scale = Vec3::splat(0.012);
    // The emission band is only 0.3 box units wide: the preset's 0.15 side-wall fade would
    // dim nearly every flake; a narrow one keeps the look's fade in the bake's path.
    p.appearance.edge_fade = 0.05;
    p
}

fn scenario(preset: &EffectPreset) -> Scenario {
    let scene = block_scene_cloud();
    let (mut header, records) = simulate(preset, FRAMES, 3);
    header.scene_gaussians = scene.len() as u64;
    let run = TrainingRun::from_records(header.clone(), &records, Some(block().bounds())).expect("run");
    let camera = Camera::look_at(Vec3::new(0.5, 0.42, -0.25), Vec3::new(0.5, 0.2, 0.5), Vec3::Y, W, H, 0.9);
    Scenario { scene, header, records, run, camera }
}

fn options(steps: u32) -> BakeOptions {
    BakeOptions { steps, clip_frames: 4, width: W, height: H, seed: 9, ..BakeOptions::default() }
}

fn bake<'a>(s: &'a Scenario, options: BakeOptions, guidance: Box<dyn Guidance + 'a>) -> Bake<'a> {
    Bake::new(options, BakeInputs { scene: &s.scene, run: &s.run, cameras: vec![s.camera], guidance }).expect("bake")
}

/// The frames of `dynamics` (`None`: the physics) played from frame 0 with `preset`'s look,
/// rendered at the frames in `at`.
fn play(s: &Scenario, preset: &EffectPreset, dynamics: Option<&NeuralDynamics>, at: &[u32]) -> Vec<Vec<Vec3>> {
    let mut composer = composer(preset, &s.header.frame, Some(block().bounds()), s.header.seed);
    let mut playback = dynamics.map(|d| BakedPlayback::new(d.clone(), &composer, s.header.frame));
    let mut out = Vec::new();
    for r in &s.records {
        composer.push(r);
        if let Some(p) = playback.as_mut() {
            p.advance(&composer);
        }
        if at.contains(&r.frame) {
            let cloud = match &playback {
                Some(p) => composer.compose_with(&s.scene, &p.weather_gaussians(&composer)),
                None => composer.compose(&s.scene),
            };
            out.push(render(&cloud, &s.camera, &RenderOptions::default()).color);
        }
    }
    out
}

/// Writes `frames` (frame 1 on) as a reference clip folder, as `splat-weather render` does.
fn write_reference(dir: &Path, camera: &Camera, frames: &[Vec<Vec3>]) {
    let mut cams = Vec::new();
    for (k, image) in frames.iter().enumerate() {
        let name = format!("frame_{:04}", k + 1);
        write_png(&dir.join(format!("{name}.png")), W, H, &rgba8_from_colors(image)).expect("png");
        cams.push(NamedCamera::new(k as u32, name, *camera));
    }
    write_cameras(dir.join("cameras.json"), &cams).expect("cameras");
}

fn psnr(a: &[Vec<Vec3>], b: &[Vec<Vec3>]) -> f64 {
    let (mut se, mut n) = (0.0f64, 0usize);
    for (x, y) in a.iter().zip(b) {
        for (p, q) in x.iter().zip(y) {
            let d = (*p - *q).clamp(Vec3::splat(-1.0), Vec3::splat(1.0));
            se += f64::from(d.length_squared());
            n += 3;
        }
    }
    10.0 * (n as f64 / se.max(1e-12)).log10()
}

/// Mean drawn colour and opacity of the active particles at `frame` of a playback.
fn active_look(s: &Scenario, preset: &EffectPreset, dynamics: &NeuralDynamics, frame: u32) -> (Vec3, f32) {
    let mut composer = composer(preset, &s.header.frame, Some(block().bounds()), s.header.seed);
    let mut playback = BakedPlayback::new(dynamics.clone(), &composer, s.header.frame);
    for r in s.records.iter().take(frame as usize + 1) {
        composer.push(r);
        playback.advance(&composer);
    }
    let w = playback.weather_gaussians(&composer);
    let n = composer.active().len();
    assert!(n > 20, "{n} active particles at frame {frame}");
    let color = (0..n).map(|i| w.base_color(i)).sum::<Vec3>() / n as f32;
    let opacity = (0..n).map(|i| w.opacity(i)).sum::<f32>() / n as f32;
    (color, opacity)
}

/// A guidance that records what it is shown and returns a fixed loss and no gradient.
struct Recorder {
    loss: f64,
    clips: Vec<(u32, Vec<Vec<Vec3>>)>,
}

impl Guidance for Recorder {
    fn describe(&self) -> String {
        "recorder".into()
    }

    fn guide(&mut self, clip: &RenderedClip<'_>, _step: &mut GuidanceStep<'_>) -> Result<GuidanceOutput, BakeError> {
        self.clips.push((clip.first_frame, clip.frames.to_vec()));
        let n = (clip.width * clip.height) as usize;
        Ok(GuidanceOutput {
            grad: clip.frames.iter().map(|_| vec![Vec3::ZERO; n]).collect(),
            loss: self.loss,
            timings: vec![],
        })
    }
}

#[test]
fn untrained_networks_play_exactly_the_physics() {
    for (name, per_batch) in [("snowfall", 60), ("sandstorm", 60), ("rainfall", 60)] {
        let mut p = small(name, per_batch);
        p.frames = 30;
        let (header, records) = simulate(&p, 30, 2);
        let mut composer = composer(&p, &header.frame, Some(block().bounds()), 2);
        let dynamics = NeuralDynamics::new(DynamicsConfig::default(), 1);
        let mut playback = BakedPlayback::new(dynamics, &composer, header.frame);
        let mut drawn = 0;
        for r in &records {
            composer.push(r);
            playback.advance(&composer);
            let physics = composer.weather_gaussians();
            assert!(playback.weather_gaussians(&composer) == physics, "{name} frame {}", r.frame);
            drawn += physics.len();
        }
        assert!(playback.is_physics());
        assert!(drawn > 500, "{name}: {drawn} Gaussians drawn in all");
    }
}

#[test]
fn an_untrained_bake_renders_the_physics_and_physics_only_guidance_changes_nothing() {
    let preset = snow_preset();
    let s = scenario(&preset);
    let mut recorder = Recorder { loss: 0.0, clips: Vec::new() };
    {
        let mut b = bake(&s, options(2), Box::new(&mut recorder));
        b.step().expect("step");
        b.step().expect("step");
        assert_eq!(b.state().dynamics, NeuralDynamics::new(DynamicsConfig::default(), 9), "zero loss: nothing moves");
    }
    for (first, frames) in &recorder.clips {
        let at: Vec<u32> = (*first..*first + 4).collect();
        let physics = play(&s, &preset, None, &at);
        assert_eq!(frames, &physics, "clip from {first}: the bake's render is the physics render");
    }
    let mut b = bake(&s, options(3), Box::new(PhysicsOnly));
    while !b.finished() {
        let r = b.step().expect("step");
        assert_eq!((r.guidance, r.total, r.drift), (0.0, 0.0, 0.0));
    }
    assert_eq!(b.state().dynamics, NeuralDynamics::new(DynamicsConfig::default(), 9));
}

impl Guidance for &mut Recorder {
    fn describe(&self) -> String {
        (**self).describe()
    }

    fn guide(&mut self, clip: &RenderedClip<'_>, step: &mut GuidanceStep<'_>) -> Result<GuidanceOutput, BakeError> {
        (**self).guide(clip, step)
    }
}

/// Mean flake coverage (opacity × scale²) of the active particles at `frame` of a playback.
fn coverage(s: &Scenario, preset: &EffectPreset, dynamics: &NeuralDynamics, frame: u32) -> f32 {
    let mut composer = composer(preset, &s.header.frame, Some(block().bounds()), s.header.seed);
    let mut playback = BakedPlayback::new(dynamics.clone(), &composer, s.header.frame);
    for r in s.records.iter().take(frame as usize + 1) {
        composer.push(r);
        playback.advance(&composer);
    }
    let w = playback.weather_gaussians(&composer);
    let n = composer.active().len();
    (0..n).map(|i| w.opacity(i) * (w.log_scales[i].x + w.log_scales[i].y).exp()).sum::<f32>() / n as f32
}

/// Fraction of the way from `from` to `to` that the blue and green channels of the mean
/// active colour have moved, averaged over frames 12, 20, 28 of a playback.
fn tint_recovered(s: &Scenario, preset: &EffectPreset, dynamics: &NeuralDynamics, to: Vec3) -> f32 {
    let from = preset.appearance.active.color;
    let frames = [12, 20, 28];
    let total: f32 = frames
        .iter()
        .map(|&f| {
            let (c, _) = active_look(s, preset, dynamics, f);
            0.5 * ((c.y - from.y) / (to.y - from.y) + (c.z - from.z) / (to.z - from.z))
        })
        .sum();
    total / frames.len() as f32
}

#[test]
fn a_reference_bake_recovers_tinted_half_opaque_snow() {
    let preset = snow_preset();
    let s = scenario(&preset);
    let mut tinted = preset.clone();
    tinted.appearance.active.color = Vec3::new(0.95, 0.55, 0.3);
    tinted.appearance.active.opacity = 0.45;
    let all: Vec<u32> = (1..FRAMES).collect();
    let dir = tempfile::tempdir().expect("tempdir");
    write_reference(dir.path(), &s.camera, &play(&s, &tinted, None, &all));
    let check = [8, 16, 24, 32];
    let target = play(&s, &tinted, None, &check);
    let before = psnr(&play(&s, &preset, None, &check), &target);
    let base_coverage = coverage(&s, &preset, &NeuralDynamics::new(DynamicsConfig::default(), 9), 20);
    // The paper's adaptive weights hold each step's change back (λ_C = 35 × |L_guid|), so
    // the tint is approached over a particle's life; the constant-λ = 1 ablation lets it
    // jump. Both must move the played-back weather toward the reference.
    for (weighting, psnr_gain, tint) in [(Weighting::Adaptive, 2.0, 0.15), (Weighting::Constant(1.0), 5.0, 0.6)] {
        let reference = ReferenceClip::load(dir.path(), W, H).expect("reference");
        let mut b = bake(&s, BakeOptions { learning_rate: 3e-3, weighting, ..options(100) }, Box::new(reference));
        while !b.finished() {
            b.step().expect("step");
        }
        let d = &b.state().dynamics;
        let after = psnr(&play(&s, &preset, Some(d), &check), &target);
        let recovered = tint_recovered(&s, &preset, d, tinted.appearance.active.color);
        let cover = coverage(&s, &preset, d, 20) / base_coverage;
        eprintln!(
            "{weighting:?}: PSNR {before:.2} → {after:.2} dB, tint {recovered:.2} recovered, coverage ×{cover:.2}"
        );
        assert!(
            after > before + psnr_gain,
            "{weighting:?}: PSNR to the target rises by ≥ {psnr_gain} dB: {before:.2} → {after:.2}"
        );
        assert!(recovered > tint, "{weighting:?}: ≥ {tint} of the tint recovered, got {recovered:.2}");
        // Half the opacity halves a flake's ink: the bake reaches it by opacity or size.
        assert!(cover < 0.85, "{weighting:?}: flakes cover less (×{cover:.2} of the physics)");
    }
}

#[test]
fn a_reference_bake_recovers_the_direction_of_an_extra_drift() {
    let preset = snow_preset();
    let s = scenario(&preset);
    // The known change: every particle drifts an extra 0.5 box units per second along +x.
    let drift = Vec3::new(0.5, 0.0, 0.0);
    let mut moved = NeuralDynamics::new(DynamicsConfig::default(), 4);
    moved.active.mlp.motion_head.as_mut().expect("motion head").bias[..3].copy_from_slice(&drift.to_array());
    let all: Vec<u32> = (1..FRAMES).collect();
    let dir = tempfile::tempdir().expect("tempdir");
    write_reference(dir.path(), &s.camera, &play(&s, &preset, Some(&moved), &all));
    let reference = ReferenceClip::load(dir.path(), W, H).expect("reference");
    let mut b = bake(&s, BakeOptions { learning_rate: 3e-3, ..options(60) }, Box::new(reference));
    while !b.finished() {
        b.step().expect("step");
    }
    // In the clips it trains on (each restarts from the simulation, as the authors' do) the
    // reference is matched better and better.
    let h = &b.state().history;
    let mean = |r: &[bevy_splat_weather::bake::StepRecord]| r.iter().map(|r| r.guidance).sum::<f64>() / r.len() as f64;
    let (early, late) = (mean(&h[..10]), mean(&h[h.len() - 10..]));
    assert!(late < 0.8 * early, "the clips' loss falls: {early:.3} → {late:.3}");
    // The learned drift: the mean offset of the played particles from the simulation.
    let mut composer = composer(&preset, &s.header.frame, Some(block().bounds()), s.header.seed);
    let mut playback = BakedPlayback::new(b.state().dynamics.clone(), &composer, s.header.frame);
    for r in s.records.iter().take(25) {
        composer.push(r);
        playback.advance(&composer);
    }
    let n = composer.active().len();
    let learned: Vec3 = (0..n).map(|k| playback.active_state(k).expect("state").offset).sum::<Vec3>() / n as f32;
    let mut target_playback = BakedPlayback::new(moved.clone(), &composer, s.header.frame);
    let mut c2 = common::weather::composer(&preset, &s.header.frame, Some(block().bounds()), s.header.seed);
    for r in s.records.iter().take(25) {
        c2.push(r);
        target_playback.advance(&c2);
    }
    let wanted: Vec3 = (0..n).map(|k| target_playback.active_state(k).expect("state").offset).sum::<Vec3>() / n as f32;
    let cos = learned.normalize_or_zero().dot(drift.normalize());
    eprintln!("mean learned offset {learned}, the reference's {wanted} (cos {cos:.3})");
    assert!(cos > 0.8, "the learned offsets point along the extra drift: {learned}");
    let ratio = learned.length() / wanted.length();
    assert!((0.2..5.0).contains(&ratio), "and are of its size: ×{ratio:.2}");
}

#[test]
fn adaptive_weights_are_the_guidance_loss_and_constant_weights_replace_it() {
    let preset = snow_preset();
    let s = scenario(&preset);
    // Moved networks, so the regularisers are not zero.
    let c = 37.5;
    let run = |weighting: Weighting, loss: f64| {
        let mut recorder = Recorder { loss, clips: Vec::new() };
        let mut b = bake(
            &s,
            BakeOptions { weighting, dynamics: DynamicsConfig::default(), ..options(3) },
            Box::new(&mut recorder),
        );
        let mut state = b.state().clone();
        let mut rng = bevy_splat_weather::rng::SplitMix64::new(1);
        for t in state.dynamics.tensors_mut().into_iter().skip(4) {
            t.iter_mut().for_each(|v| *v = rng.range_f32(-0.02, 0.02));
        }
        b.restore(state);
        let records: Vec<_> = (0..3).map(|_| b.step().expect("step")).collect();
        (records, b.state().dynamics.clone())
    };
    let (adaptive, a) = run(Weighting::Adaptive, c);
    let (constant, k) = run(Weighting::Constant(c), 0.0);
    assert_eq!(a, k, "adaptive with |L_guid| = c is constant c with no guidance");
    let w = &preset.bake.regularisation;
    for r in &adaptive {
        assert_eq!(r.factor, c);
        let sum = f64::from(w.position) * r.active.position
            + f64::from(w.velocity) * r.active.velocity
            + f64::from(w.rotation) * r.active.rotation
            + f64::from(w.active_opacity) * r.active.opacity
            + f64::from(w.active_scale) * r.active.scale
            + f64::from(w.active_color) * r.active.color
            + f64::from(w.collided_opacity) * r.collided.opacity
            + f64::from(w.collided_scale) * r.collided.scale
            + f64::from(w.collided_color) * r.collided.color;
        assert!(sum > 0.0);
        assert!((r.total - (c + c * sum)).abs() <= 1e-9 * r.total.abs(), "{} vs {}", r.total, c + c * sum);
    }
    assert!(constant.iter().all(|r| r.factor == c && r.guidance == 0.0));
}

#[test]
fn without_motion_trajectories_stay_the_simulation_and_fixed_rotation_never_spins() {
    let preset = snow_preset();
    let s = scenario(&preset);
    let mut moved = NeuralDynamics::new(DynamicsConfig::default(), 4);
    moved.active.mlp.motion_head.as_mut().expect("motion head").bias[..6]
        .copy_from_slice(&[0.5, 0.0, 0.0, 0.1, 0.2, 0.0]);
    let dir = tempfile::tempdir().expect("tempdir");
    write_reference(dir.path(), &s.camera, &play(&s, &preset, Some(&moved), &(1..FRAMES).collect::<Vec<_>>()));
    for config in [
        DynamicsConfig { motion: false, ..DynamicsConfig::default() },
        DynamicsConfig { rotation: false, ..DynamicsConfig::default() },
        DynamicsConfig { shared_appearance: true, ..DynamicsConfig::default() },
    ] {
        let reference = ReferenceClip::load(dir.path(), W, H).expect("reference");
        let mut b =
            bake(&s, BakeOptions { learning_rate: 3e-3, dynamics: config.clone(), ..options(8) }, Box::new(reference));
        while !b.finished() {
            b.step().expect("step");
        }
        let d = &b.state().dynamics;
        let mut composer = composer(&preset, &s.header.frame, Some(block().bounds()), s.header.seed);
        let mut playback = BakedPlayback::new(d.clone(), &composer, s.header.frame);
        for r in &s.records {
            composer.push(r);
            playback.advance(&composer);
            for k in 0..composer.active().len() {
                let st = playback.active_state(k).expect("state");
                if !config.motion {
                    assert_eq!(st.offset, Vec3::ZERO, "w/o PG: positions are the simulation's");
                }
                if !config.rotation || !config.motion {
                    assert_eq!(st.spin, glam::Vec4::W, "no rotation correction");
                }
            }
        }
        if config.shared_appearance {
            let w = playback.weather_gaussians(&composer);
            let n = composer.active().len();
            // One delta for all flakes (their own opacities still differ by their seeded
            // variation): the same colour, the same appearance delta.
            let deltas: Vec<_> = (0..n).map(|k| playback.active_state(k).expect("state").delta).collect();
            // The drawn active flakes come first (those the side-wall fade hides are not drawn).
            let drawn = w.len() - composer.collided_count();
            assert!(drawn > 0 && (1..drawn).all(|i| w.sh_dc[i] == w.sh_dc[0]));
            assert!((1..n).all(|i| deltas[i] == deltas[0]));
            assert_ne!(d.shared.as_ref().expect("shared")[0].delta, [0.0; 7], "the shared appearance was trained");
        }
    }
}

#[test]
fn a_resumed_bake_is_the_uninterrupted_one() {
    let preset = snow_preset();
    let s = scenario(&preset);
    let mut tinted = preset.clone();
    tinted.appearance.active.color = Vec3::new(0.9, 0.5, 0.4);
    let dir = tempfile::tempdir().expect("tempdir");
    write_reference(dir.path(), &s.camera, &play(&s, &tinted, None, &(1..FRAMES).collect::<Vec<_>>()));
    let reference = || Box::new(ReferenceClip::load(dir.path(), W, H).expect("reference"));
    let played = ClipStart::Played { refresh: 2, interval: 5 };
    for (through_time, clip_start) in [(false, ClipStart::Simulation), (true, ClipStart::Simulation), (false, played)] {
        let opts = BakeOptions { through_time, clip_start, learning_rate: 3e-3, ..options(6) };
        let mut whole = bake(&s, opts.clone(), reference());
        while !whole.finished() {
            whole.step().expect("step");
        }
        let mut first = bake(&s, opts.clone(), reference());
        for _ in 0..3 {
            first.step().expect("step");
        }
        let path = dir.path().join("bake.checkpoint.ron");
        Checkpoint::of(first.state(), "fp".into()).save(&path).expect("save");
        drop(first);
        let mut resumed = bake(&s, opts, reference());
        let state = Checkpoint::load(&path).expect("load").into_state("fp", resumed.state(), &path).expect("state");
        resumed.restore(state);
        while !resumed.finished() {
            resumed.step().expect("step");
        }
        let (a, b) = (whole.state(), resumed.state());
        assert_eq!(a.dynamics, b.dynamics, "through_time {through_time}, {clip_start:?}: same weights");
        assert_eq!((&a.adam, a.rng.state(), a.step), (&b.adam, b.rng.state(), b.step));
        let strip = |h: &[bevy_splat_weather::bake::StepRecord]| {
            h.iter().map(|r| (r.first_frame, r.guidance.to_bits(), r.total.to_bits())).collect::<Vec<_>>()
        };
        assert_eq!(strip(&a.history), strip(&b.history));
        assert_ne!(a.dynamics, NeuralDynamics::new(DynamicsConfig::default(), 9), "the bake moved");
        assert!(
            Checkpoint::load(&path).expect("load").into_state("other", resumed.state(), &path).is_err(),
            "a checkpoint of another bake is refused"
        );
    }
}

#[test]
fn invalid_combinations_are_refused_before_any_work() {
    let preset = snow_preset();
    let s = scenario(&preset);
    let err = |options: BakeOptions, scene: &GaussianCloud, guidance: Box<dyn Guidance>| {
        Bake::new(options, BakeInputs { scene, run: &s.run, cameras: vec![s.camera], guidance })
            .err()
            .expect("refused")
            .to_string()
    };
    let long = err(BakeOptions { clip_frames: FRAMES, ..options(1) }, &s.scene, Box::new(PhysicsOnly));
    assert!(long.contains("does not fit"), "{long}");
    let mut other = s.scene.clone();
    other.retain_indices(|i| i % 2 == 0);
    let scene = err(options(1), &other, Box::new(PhysicsOnly));
    assert!(scene.contains("Gaussians"), "{scene}");
    struct Fixed;
    impl Guidance for Fixed {
        fn describe(&self) -> String {
            "fixed-shape".into()
        }
        fn clip_shape(&self) -> Option<(u32, u32, u32)> {
            Some((9, 720, 480))
        }
        fn guide(&mut self, _: &RenderedClip<'_>, _: &mut GuidanceStep<'_>) -> Result<GuidanceOutput, BakeError> {
            unreachable!("refused before")
        }
    }
    let shape = err(options(1), &s.scene, Box::new(Fixed));
    assert!(shape.contains("9 frames at 720×480") && shape.contains("4 frames at 96×64"), "{shape}");
    let dir = tempfile::tempdir().expect("tempdir");
    write_reference(dir.path(), &s.camera, &play(&s, &preset, None, &[1, 2, 3]));
    let short = ReferenceClip::load(dir.path(), W, H).expect("reference");
    let few = err(options(1), &s.scene, Box::new(short));
    assert!(few.contains("guidance covers frames 1..4"), "{few}");
    let wrong_size = ReferenceClip::load(dir.path(), 48, 32).expect_err("refused").to_string();
    assert!(wrong_size.contains("96×64") && wrong_size.contains("frame_0001.png"), "{wrong_size}");
}

/// Clips that start where the networks' own playback is (instead of the simulation, as the
/// authors') train what a player sees: on the tint reference the played-back weather ends
/// closer to the target.
#[test]
fn played_clip_starts_bring_the_playback_closer_to_the_reference() {
    let preset = snow_preset();
    let s = scenario(&preset);
    let mut tinted = preset.clone();
    tinted.appearance.active.color = Vec3::new(0.95, 0.55, 0.3);
    let all: Vec<u32> = (1..FRAMES).collect();
    let dir = tempfile::tempdir().expect("tempdir");
    write_reference(dir.path(), &s.camera, &play(&s, &tinted, None, &all));
    let check = [8, 16, 24, 32];
    let target = play(&s, &tinted, None, &check);
    let psnr_of = |clip_start| {
        let reference = ReferenceClip::load(dir.path(), W, H).expect("reference");
        let mut b = bake(&s, BakeOptions { learning_rate: 3e-3, clip_start, ..options(100) }, Box::new(reference));
        while !b.finished() {
            let r = b.step().expect("step");
            assert_eq!(r.timings.played > 0.0, clip_start != ClipStart::Simulation);
        }
        psnr(&play(&s, &preset, Some(&b.state().dynamics), &check), &target)
    };
    let simulation = psnr_of(ClipStart::Simulation);
    let played = psnr_of(ClipStart::Played { refresh: 10, interval: 5 });
    eprintln!("playback PSNR to the reference: simulation starts {simulation:.2} dB, played starts {played:.2} dB");
    assert!(played > simulation + 1.0, "played starts: {played:.2} dB vs {simulation:.2} dB");
}
