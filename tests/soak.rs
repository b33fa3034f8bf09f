//! Soak: ten times the preset's snowfall, frame after frame, on the demo scene and on
//! fox.ply with the mesh extracted from its splats — every particle finite, every emitted
//! particle accounted for (moving + collided + removed), the moving particles' momentum
//! changing by gravity plus contact impulses that push up, never pull down, and the
//! process's memory flat after the warm-up (growing by at most what the added moving
//! particles need). On the closed demo mesh no particle is inside it (collided ones every
//! frame, moving ones every 10th). Short here (`BSW_SOAK_FRAMES`, default 100 frames on the
//! demo, 40 on the fox); the recorded long runs
//! (`BSW_SOAK_FRAMES=750 cargo test --release --no-default-features --test soak -- --nocapture`)
//! are in BENCHMARKS.md.

mod common;

use std::collections::HashMap;
use std::sync::Mutex;

use bevy_splat_weather::effects::simulation::{
    DRIVER_BYTES_PER_PARTICLE, SimulationSetup, WeatherSimulation, prepare_scene,
};
use bevy_splat_weather::effects::{EffectPreset, EmissionRate, builtin_preset};
use bevy_splat_weather::extract::{ExtractOptions, extract_mesh};
use bevy_splat_weather::glam::Vec3;
use bevy_splat_weather::mesh::CollisionMesh;
use bevy_splat_weather::scene::ground::{GroundOptions, UpAxis};
use bevy_splat_weather::sim::BYTES_PER_PARTICLE;
use bevy_splat_weather::splat::{LoadOptions, read_splat_file};

/// The soaks measure the process's memory: one at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());
/// Memory growth after the warm-up allowed besides the added moving particles' bytes: the
/// allocator's arenas and the frame records' spare capacity.
const RSS_SLACK: u64 = 48 << 20;

fn frames(default: u32) -> u32 {
    std::env::var("BSW_SOAK_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// The snowfall preset at ten times its emission.
fn heavy_snowfall() -> EffectPreset {
    let mut preset = builtin_preset("snowfall").expect("snowfall");
    let EmissionRate::Density(rate) = preset.emitter.rate else { panic!("snowfall has a density") };
    preset.emitter.rate = EmissionRate::Density(10.0 * rate);
    preset
}

/// Resident set size of this process, bytes (`/proc/self/statm`; `None` elsewhere).
fn rss() -> Option<u64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4096)
}

/// What a soak saw.
struct Soak {
    substeps: u64,
    snapped: usize,
    inside_moving: usize,
    checked_moving: usize,
    worst_pull: f32,
    /// (frame, resident bytes, moving particles) after the warm-up and at the end.
    memory: Vec<(u32, u64, usize)>,
}

/// Runs `frames` frames of `sim`, checking every frame; `closed` is a closed mesh no particle
/// may be inside.
fn soak(sim: &mut WeatherSimulation, preset: &EffectPreset, frames: u32, closed: Option<&CollisionMesh>) -> Soak {
    let g = sim.sim_frame().vector_to_scene(preset.gravity);
    let mut previous: HashMap<u32, Vec3> = HashMap::new();
    let mut s =
        Soak { substeps: 0, snapped: 0, inside_moving: 0, checked_moving: 0, worst_pull: 0.0, memory: Vec::new() };
    let warm_up = frames / 3;
    for f in 0..frames {
        let out = sim.step().expect("step");
        s.substeps += u64::from(out.substeps);
        let r = &out.record;
        for (p, v) in r.positions.iter().zip(&r.velocities) {
            assert!(p.is_finite() && v.is_finite(), "frame {f}: a particle at {p} moving at {v}");
        }
        for e in &r.freezes {
            assert!(e.position.is_finite() && e.normal.is_finite(), "frame {f}: freeze {e:?}");
            if let Some(mesh) = closed {
                assert!(
                    !mesh.contains(e.position),
                    "frame {f}: particle {} snapped inside the mesh at {}",
                    e.id,
                    e.position
                );
            }
        }
        s.snapped += r.freezes.len();
        // Every 10th frame, the moving particles too (the scene's stationary mass keeps them out).
        if let Some(mesh) = closed
            && f % 10 == 9
        {
            s.inside_moving += r.positions.iter().filter(|&&p| mesh.contains(p)).count();
            s.checked_moving += r.positions.len();
        }
        let t = sim.totals();
        assert_eq!(t.emitted, (sim.live() as u64) + t.collided + t.removed, "frame {f}: every particle accounted for");
        // The particles moving at both ends of the frame: their momentum changed by gravity
        // and by contacts (ground, walls, scene, piles), which only push them up or stop them.
        let now: HashMap<u32, Vec3> = r.ids.iter().copied().zip(r.velocities.iter().copied()).collect();
        let survivors: Vec<(Vec3, Vec3)> =
            previous.iter().filter_map(|(id, v0)| now.get(id).map(|v1| (*v0, *v1))).collect();
        if !survivors.is_empty() {
            let n = survivors.len() as f32;
            let change: Vec3 = survivors.iter().map(|(a, b)| *b - *a).sum();
            let contact = change - g * (preset.frame_dt * n);
            // Along the scene's up (−gravity): z for fox.ply, y for the demo.
            let up = -g.normalize();
            let pull = (-contact.dot(up) / (n * g.length() * preset.frame_dt)).max(0.0);
            s.worst_pull = s.worst_pull.max(pull);
        }
        previous = now;
        if (f + 1 == warm_up || f + 1 == frames)
            && let Some(bytes) = rss()
        {
            s.memory.push((f + 1, bytes, sim.live()));
        }
    }
    s
}

/// After the warm-up the process grows by at most what its added moving particles need.
fn memory_is_flat(s: &Soak, what: &str) {
    let [(f0, r0, n0), (f1, r1, n1)] = s.memory[..] else {
        eprintln!("{what}: no /proc/self/statm here, memory not checked");
        return;
    };
    let allowed = (n1.saturating_sub(n0) as u64) * (BYTES_PER_PARTICLE + DRIVER_BYTES_PER_PARTICLE) + RSS_SLACK;
    let mib = |b: u64| b as f64 / 1048576.0;
    eprintln!(
        "{what}: resident {:.0} MiB at frame {f0} ({n0} moving), {:.0} MiB at frame {f1} ({n1} moving); allowed growth {:.0} MiB",
        mib(r0),
        mib(r1),
        mib(allowed)
    );
    assert!(
        r1 <= r0 + allowed,
        "{what}: memory grew {:.0} MiB after the warm-up, allowed {:.0} MiB",
        mib(r1.saturating_sub(r0)),
        mib(allowed)
    );
}

#[test]
fn ten_times_the_snowfall_on_the_demo_scene_stays_finite_outside_the_mesh_and_accounted_for() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let frames = frames(100);
    let preset = heavy_snowfall();
    let (_, mesh, mut sim) = common::weather::demo_simulation(&preset, 1);
    let s = soak(&mut sim, &preset, frames, Some(&mesh));
    let t = sim.totals();
    eprintln!(
        "demo: {frames} frames, {} substeps: {} emitted, {} collided ({} snapped outside the mesh), {} removed, {} moving ({} of {} checked inside the mesh); worst downward contact impulse {:.2e} of gravity's",
        s.substeps,
        t.emitted,
        t.collided,
        s.snapped,
        t.removed,
        sim.live(),
        s.inside_moving,
        s.checked_moving,
        s.worst_pull
    );
    assert!(t.emitted > 10_000 && t.collided > 0, "{t:?}");
    assert_eq!(s.inside_moving, 0, "moving particles inside the closed mesh");
    // Momentum exchanged with particles that collided or were born this frame is not in the
    // survivors' sum; it is small next to gravity's impulse.
    assert!(s.worst_pull < 0.02, "contacts pulled the moving particles down by {} of gravity", s.worst_pull);
    memory_is_flat(&s, "demo");
}

#[test]
fn ten_times_the_snowfall_on_fox_with_its_extracted_mesh_stays_finite_and_accounted_for() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let Some(path) = common::testdata("splats/fox.ply") else { return };
    let cloud = read_splat_file(&path, LoadOptions::default()).expect("fox.ply").cloud;
    // The extraction `splat-weather mesh` runs, at a coarser 128-pixel depth and 20 views.
    let options = ExtractOptions {
        image_size: Some(128),
        ring_views: 6,
        sphere_views: 14,
        up: Vec3::Z,
        ..ExtractOptions::default()
    };
    let report = extract_mesh(&cloud, &[], &options, &mut |_, _, _| {}).expect("extract");
    let mesh = CollisionMesh::new(report.mesh).expect("the extracted mesh");
    let up = GroundOptions { up: Some(UpAxis::PosZ), ..GroundOptions::default() };
    let prepared = prepare_scene(&cloud, Some(&mesh), &up).expect("prepare fox.ply");
    let preset = heavy_snowfall();
    let mut sim = WeatherSimulation::new(SimulationSetup {
        preset: &preset,
        frame: prepared.frame,
        stationary: &prepared.stationary,
        mesh: Some(mesh.clone()),
        footprint: prepared.footprint,
        seed: 1,
    })
    .expect("setup");
    let frames = frames(40);
    let s = soak(&mut sim, &preset, frames, None);
    let t = sim.totals();
    eprintln!(
        "fox.ply ({} triangles): {frames} frames, {} substeps: {} emitted, {} collided, {} removed, {} moving; worst downward contact impulse {:.2e} of gravity's",
        mesh.triangle_count(),
        s.substeps,
        t.emitted,
        t.collided,
        t.removed,
        sim.live(),
        s.worst_pull
    );
    assert!(t.emitted > 1_000, "{t:?}");
    assert!(s.worst_pull < 0.02, "contacts pulled the moving particles down by {} of gravity", s.worst_pull);
    memory_is_flat(&s, "fox.ply");
}
