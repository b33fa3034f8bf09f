//! Soak: the demo scene's snowfall at ten times the preset's emission, frame after frame —
//! every particle finite, no particle inside the closed demo mesh (snapped ones every frame,
//! moving ones every 10th), every emitted
//! particle accounted for (moving + collided + removed), and the moving particles' momentum
//! changing by gravity plus contact impulses that push up, never pull down. Short here
//! (`BSW_SOAK_FRAMES`, default 100 frames, ~1,300 substeps); the recorded long run
//! (`BSW_SOAK_FRAMES=500 cargo test --release --test soak -- --nocapture`) is in BENCHMARKS.md.

mod common;

use std::collections::HashMap;

use bevy_splat_weather::effects::{EmissionRate, builtin_preset};
use bevy_splat_weather::glam::Vec3;

#[test]
fn ten_times_the_snowfall_on_the_demo_scene_stays_finite_outside_the_mesh_and_accounted_for() {
    let frames: u32 = std::env::var("BSW_SOAK_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(100);
    let mut preset = builtin_preset("snowfall").expect("snowfall");
    let EmissionRate::Density(rate) = preset.emitter.rate else { panic!("snowfall has a density") };
    preset.emitter.rate = EmissionRate::Density(10.0 * rate);
    let (_, mesh, mut sim) = common::weather::demo_simulation(&preset, 1);
    let g = sim.sim_frame().vector_to_scene(preset.gravity);
    let mut previous: HashMap<u32, Vec3> = HashMap::new();
    let (mut substeps, mut worst_pull, mut snapped) = (0u64, 0.0f32, 0usize);
    let (mut inside_moving, mut checked_moving) = (0usize, 0usize);
    for f in 0..frames {
        let out = sim.step().expect("step");
        substeps += u64::from(out.substeps);
        let r = &out.record;
        for (p, v) in r.positions.iter().zip(&r.velocities) {
            assert!(p.is_finite() && v.is_finite(), "frame {f}: a particle at {p} moving at {v}");
        }
        for e in &r.freezes {
            assert!(e.position.is_finite() && e.normal.is_finite(), "frame {f}: freeze {e:?}");
            assert!(
                !mesh.contains(e.position),
                "frame {f}: particle {} snapped inside the mesh at {}",
                e.id,
                e.position
            );
        }
        snapped += r.freezes.len();
        // Every 10th frame, the moving particles too (the scene's stationary mass keeps them out).
        if f % 10 == 9 {
            inside_moving += r.positions.iter().filter(|&&p| mesh.contains(p)).count();
            checked_moving += r.positions.len();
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
            let pull = (-contact.y / (n * g.length() * preset.frame_dt)).max(0.0);
            worst_pull = worst_pull.max(pull);
        }
        previous = now;
    }
    let t = sim.totals();
    eprintln!(
        "{frames} frames, {substeps} substeps: {} emitted, {} collided ({snapped} snapped outside the mesh), {} removed, {} moving ({inside_moving} of {checked_moving} checked inside the mesh); worst downward contact impulse {:.2e} of gravity's",
        t.emitted,
        t.collided,
        t.removed,
        sim.live(),
        worst_pull
    );
    assert!(t.emitted > 10_000 && t.collided > 0, "{t:?}");
    assert_eq!(inside_moving, 0, "moving particles inside the closed mesh");
    // Momentum exchanged with particles that froze or were born this frame is not in the
    // survivors' sum; it is small next to gravity's impulse.
    assert!(worst_pull < 0.02, "contacts pulled the moving particles down by {worst_pull} of gravity");
}
