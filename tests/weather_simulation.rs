//! The weather driver end to end on small scenes: particles fall, land on the collision
//! mesh and the ground, freeze by their effect's rule, snap outside the mesh, wet the
//! surfaces (rain), and the run is a deterministic function of its seed.

mod common;

use common::weather::{block, block_gaussians, frame, small};

use bevy_splat_weather::effects::EffectPreset;
use bevy_splat_weather::effects::simulation::{SimulationSetup, WeatherSimulation};
use bevy_splat_weather::effects::trajectory::FrameRecord;
use bevy_splat_weather::mesh::CollisionMesh;
use glam::Vec3;

fn run(
    preset: &EffectPreset,
    mesh: Option<CollisionMesh>,
    frames: u32,
    seed: u64,
) -> (Vec<FrameRecord>, WeatherSimulation) {
    let stationary = if mesh.is_some() { block_gaussians() } else { Vec::new() };
    let mut sim = WeatherSimulation::new(SimulationSetup {
        preset,
        frame: frame(),
        stationary: &stationary,
        mesh,
        footprint: None,
        seed,
    })
    .expect("setup");
    let records = (0..frames).map(|_| sim.step().expect("step").record).collect();
    (records, sim)
}

#[test]
fn snow_lands_on_the_block_top_and_is_snapped_outside_it() {
    let preset = small("snowfall", 150);
    let mesh = block();
    let (records, sim) = run(&preset, Some(mesh.clone()), 70, 1);
    let freezes: Vec<_> = records.iter().flat_map(|r| r.freezes.iter()).collect();
    assert!(freezes.len() > 100, "only {} froze", freezes.len());
    let top = 0.2;
    for e in &freezes {
        assert!(!mesh.contains(e.position), "snapped inside the block at {}", e.position);
        // Emitted above the block's top face, they land on it (within a cell or two).
        assert!((e.position.y - top).abs() < 0.05, "froze at {}", e.position);
        assert!(e.normal.y > 0.9, "normal {}", e.normal);
        let offset = preset.appearance.collided.surface_offset;
        assert!((e.position.y - top - offset).abs() < 2.0 / 32.0);
    }
    assert_eq!(sim.totals().collided, freezes.len() as u64);
    let t = sim.totals();
    assert_eq!(t.emitted, t.collided + t.removed + sim.live() as u64, "every particle is accounted for");
}

#[test]
fn without_a_mesh_snow_falls_to_the_ground_plane() {
    let preset = small("snowfall", 100);
    let (records, _) = run(&preset, None, 90, 2);
    let freezes: Vec<_> = records.iter().flat_map(|r| r.freezes.iter()).collect();
    assert!(!freezes.is_empty());
    for e in &freezes {
        let want = preset.appearance.collided.surface_offset; // scene ground y = 0
        assert!((e.position.y - want).abs() < 1e-5 && e.normal == Vec3::Y, "{e:?}");
    }
}

#[test]
fn without_a_mesh_snow_resting_on_the_scene_gaussians_freezes_in_place() {
    let preset = small("snowfall", 150);
    let stationary = block_gaussians();
    let mut sim = WeatherSimulation::new(SimulationSetup {
        preset: &preset,
        frame: frame(),
        stationary: &stationary,
        mesh: None,
        footprint: None,
        seed: 9,
    })
    .expect("setup");
    let freezes: Vec<_> = (0..70).flat_map(|_| sim.step().expect("step").record.freezes).collect();
    let on_block = freezes.iter().filter(|e| (e.position.y - 0.2).abs() < 0.06).count();
    assert!(on_block > 50, "{on_block} of {} froze on the block's Gaussians", freezes.len());
}

#[test]
fn the_same_seed_gives_identical_frames_and_another_seed_does_not() {
    let preset = small("snowfall", 80);
    let a = run(&preset, Some(block()), 30, 7).0;
    let b = run(&preset, Some(block()), 30, 7).0;
    assert!(a == b, "same seed, different trajectory");
    let c = run(&preset, Some(block()), 30, 8).0;
    assert!(a != c);
}

#[test]
fn blowing_sand_is_not_frozen_by_the_snow_rule_and_fog_never_freezes_on_contact() {
    let mut sand = small("sandstorm", 150);
    sand.emitter.region.min = Vec3::new(0.1, 0.5, 0.3);
    sand.emitter.region.max = Vec3::new(0.3, 0.7, 0.7);
    let (records, _) = run(&sand, None, 5, 3);
    let landed: usize = records.iter().map(|r| r.freezes.len()).sum();
    assert_eq!(landed, 0, "sand moving at ~1 unit/s landed in its first frames");
    assert_eq!(records[4].ids.len(), 3 * 150);

    let mut fog = small("fog", 200);
    fog.emitter.region.min = Vec3::new(0.2, 0.06, 0.2);
    fog.emitter.region.max = Vec3::new(0.8, 0.4, 0.8);
    let (records, sim) = run(&fog, Some(block()), 40, 4);
    let landed: usize = records.iter().map(|r| r.freezes.len()).sum();
    assert_eq!(landed, 0, "fog landed on contact");
    assert!(sim.live() > 0);
}

#[test]
fn rain_is_invisible_when_it_lands_but_wets_the_surface_it_hits() {
    let preset = small("rainfall", 150);
    let (records, sim) = run(&preset, Some(block()), 70, 5);
    let freezes: usize = records.iter().map(|r| r.freezes.len()).sum();
    assert!(freezes > 100);
    let w = sim.wetness().expect("rain has a wetness grid");
    let on_top = w.value_at(Vec3::new(0.5, 0.2, 0.5));
    let far = w.value_at(Vec3::new(0.3, 0.0, 0.3));
    assert!(on_top > 0.0 && on_top > far, "top {on_top}, far {far}");
    assert!(records.iter().any(|r| r.wetness.is_some()), "wetness snapshots are recorded");
}
