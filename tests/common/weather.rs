//! A small weather scene shared by the simulation, composition and bake tests: a 0.4 × 0.2
//! × 0.4 block on the ground of the unit box, its Gaussians (the stationary mass, and a
//! scene to render), and presets made small enough for debug-build tests.

use bevy_splat_weather::effects::compose::FrameComposer;
use bevy_splat_weather::effects::look::Look;
use bevy_splat_weather::effects::simulation::{SimulationSetup, WeatherSimulation};
use bevy_splat_weather::effects::trajectory::{FrameRecord, TrajectoryFlags, TrajectoryHeader};
use bevy_splat_weather::effects::volume::WeatherVolume;
use bevy_splat_weather::effects::{EffectPreset, EmissionRate, builtin_preset};
use bevy_splat_weather::mesh::{CollisionMesh, box_mesh};
use bevy_splat_weather::scene::frame::SimFrame;
use bevy_splat_weather::splat::{Aabb, GaussianCloud, logit, rgb_to_sh_dc};
use glam::{Quat, Vec3};

/// Scene space is simulation space shifted down by 0.05: the scene's ground y = 0 sits at the
/// box's ground height 0.05.
pub fn frame() -> SimFrame {
    SimFrame::from_parts(Quat::IDENTITY, Vec3::ZERO, 1.0, Vec3::new(0.0, 0.05, 0.0)).expect("frame")
}

/// A preset made small: 32³ grid, a low emission band right above the block, few particles.
pub fn small(name: &str, per_batch: u32) -> EffectPreset {
    let mut p = builtin_preset(name).expect("preset");
    p.grid_resolution = 32;
    p.emitter.rate = EmissionRate::PerBatch(per_batch);
    p.emitter.region.min = Vec3::new(0.35, 0.33, 0.35);
    p.emitter.region.max = Vec3::new(0.65, 0.38, 0.65);
    p
}

/// `p` with the per-flake variations, tumbling, streaks and the side-wall fade off: every
/// active particle then looks exactly as the preset's `active` appearance says.
pub fn plain(p: &EffectPreset) -> EffectPreset {
    let mut p = p.clone();
    let a = &mut p.appearance.active;
    (a.size_variation, a.opacity_variation, a.spin, a.streak) = (0.0, 0.0, 0.0, 0.0);
    p.appearance.edge_fade = 0.0;
    p
}

/// A box standing on the scene's ground: top face at scene y = 0.2 (box y = 0.25); the
/// emission band (box y 0.33–0.38) lies above it.
pub fn block() -> CollisionMesh {
    CollisionMesh::new(box_mesh(Vec3::new(0.5, 0.1, 0.5), Vec3::new(0.2, 0.1, 0.2), Quat::IDENTITY)).expect("mesh")
}

/// The scene's Gaussians on the block's surface (as a capture would have them), spaced a
/// quarter cell apart at 32³: they become the stationary mass that stops the weather.
pub fn block_gaussians() -> Vec<Vec3> {
    let step = 1.0 / 128.0;
    let mut pts = Vec::new();
    let n = (0.4 / step) as i32;
    for a in 0..=n {
        for b in 0..=n {
            let (u, v) = (0.3 + a as f32 * step, b as f32 * step);
            pts.push(Vec3::new(u, 0.2, 0.3 + v * 2.0)); // top
            if v <= 0.2 {
                pts.push(Vec3::new(u, v, 0.3));
                pts.push(Vec3::new(u, v, 0.7));
                pts.push(Vec3::new(0.3, v, u));
                pts.push(Vec3::new(0.7, v, u));
            }
        }
    }
    pts
}

/// A scene to render: the block's Gaussians (slate blue) and a ground patch (dark green),
/// small opaque splats.
pub fn block_scene_cloud() -> GaussianCloud {
    let mut cloud = GaussianCloud::with_degree(0);
    let mut add = |p: Vec3, rgb: Vec3| {
        cloud.push(p, Vec3::splat(0.006f32.ln()), Quat::IDENTITY, logit(0.95), rgb_to_sh_dc(rgb), &[])
    };
    for p in block_gaussians().into_iter().step_by(3) {
        add(p, Vec3::new(0.25, 0.3, 0.45));
    }
    let n = 80;
    for i in 0..=n {
        for k in 0..=n {
            add(Vec3::new(i as f32 / n as f32, 0.0, k as f32 / n as f32), Vec3::new(0.15, 0.3, 0.12));
        }
    }
    cloud
}

/// The simulation of `preset` over the block, its emitter seeded with `seed`.
pub fn block_simulation(preset: &EffectPreset, seed: u64) -> WeatherSimulation {
    let stationary = block_gaussians();
    WeatherSimulation::new(SimulationSetup {
        preset,
        frame: frame(),
        stationary: &stationary,
        mesh: Some(block()),
        footprint: None,
        seed,
    })
    .expect("setup")
}

/// `frames` frames of `preset` over the block, as a trajectory header and its records.
pub fn simulate(preset: &EffectPreset, frames: u32, seed: u64) -> (TrajectoryHeader, Vec<FrameRecord>) {
    let mut sim = block_simulation(preset, seed);
    let records = (0..frames).map(|_| sim.step().expect("step").record).collect();
    (block_header(preset, frames, seed), records)
}

/// The trajectory header of a run of `frames` frames of `preset` over the block.
pub fn block_header(preset: &EffectPreset, frames: u32, seed: u64) -> TrajectoryHeader {
    let mut header = TrajectoryHeader::new(preset.clone(), frame());
    header.seed = seed;
    header.frames_planned = frames;
    header.flags = TrajectoryFlags { has_wetness: preset.collision.wetness.is_some(), collision_mesh: true };
    header
}

/// A composer for `preset` in `frame` with the preset's own region and no footprint (the
/// runs of [`simulate`]), its per-particle draws keyed by `seed`.
#[allow(dead_code)]
pub fn composer(preset: &EffectPreset, frame: &SimFrame, bounds: Option<Aabb>, seed: u64) -> FrameComposer {
    FrameComposer::new(Look::new(preset, *frame, WeatherVolume::of_preset(preset), seed), bounds)
}

/// The embedded demo scene (50,000 Gaussians, y up) prepared for `preset` with its exact
/// collision mesh: the scene, the mesh, and the simulation seeded with `seed`.
pub fn demo_simulation(
    preset: &EffectPreset,
    seed: u64,
) -> (bevy_splat_weather::demo::DemoScene, CollisionMesh, WeatherSimulation) {
    use bevy_splat_weather::demo::{DemoSceneOptions, build_demo_scene};
    use bevy_splat_weather::effects::simulation::prepare_scene;
    use bevy_splat_weather::scene::ground::{GroundOptions, UpAxis};
    let demo = build_demo_scene(&DemoSceneOptions::default());
    let mesh = CollisionMesh::new(demo.mesh.clone()).expect("the demo mesh");
    let up = GroundOptions { up: Some(UpAxis::PosY), ..GroundOptions::default() };
    let prepared = prepare_scene(&demo.cloud, Some(&mesh), &up).expect("prepare the demo scene");
    let sim = WeatherSimulation::new(SimulationSetup {
        preset,
        frame: prepared.frame,
        stationary: &prepared.stationary,
        mesh: Some(mesh.clone()),
        footprint: prepared.footprint,
        seed,
    })
    .expect("setup");
    (demo, mesh, sim)
}
