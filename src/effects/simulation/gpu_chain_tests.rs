//! Resident GPU frames submitted back to back (`gpu::frame`'s module notes) against the
//! same frames submitted one at a time: each frame is recorded before the ones in flight are
//! collected, over a bound on their particles, so these tests hold the chained run to the
//! unchained one bit for bit, with and without frames the GPU skips and replays.

use glam::{Quat, Vec3};

use super::*;
use crate::effects::builtin_preset;
use crate::mesh::box_mesh;

/// The built-in preset `name` (snowfall: collisions, snapping and accumulation; rainfall: the
/// wetness grid, deposited and dried on the GPU and snapshot every 10 frames) at 32³ onto a
/// box on the ground, landing every frame from frame ~10 on, 300 particles a batch, the
/// moving particles not read back.
fn weather(ctx: &std::sync::Arc<crate::sim::gpu::GpuContext>, name: &str) -> WeatherSimulation {
    let mut preset = builtin_preset(name).expect("preset");
    preset.grid_resolution = 32;
    preset.emitter.rate = crate::effects::preset::EmissionRate::PerBatch(300);
    preset.emitter.region.min = Vec3::new(0.2, 0.12, 0.2);
    preset.emitter.region.max = Vec3::new(0.8, 0.16, 0.8);
    onto_a_box_on_gpu(ctx, &preset)
}

/// `preset` in the unit box over the ground, onto a box mesh in its middle, on `ctx`'s GPU,
/// the moving particles not read back (seed 5).
pub(crate) fn onto_a_box_on_gpu(
    ctx: &std::sync::Arc<crate::sim::gpu::GpuContext>,
    preset: &EffectPreset,
) -> WeatherSimulation {
    let frame = SimFrame::from_parts(Quat::IDENTITY, Vec3::ZERO, 1.0, Vec3::ZERO).expect("frame");
    let mesh = box_mesh(Vec3::new(0.5, 0.04, 0.5), Vec3::new(0.15, 0.04, 0.1), Quat::IDENTITY);
    let mesh = CollisionMesh::new(mesh).expect("mesh");
    let setup = SimulationSetup { preset, frame, stationary: &[], mesh: Some(mesh), footprint: None, seed: 5 };
    let mut sim = WeatherSimulation::new(setup).expect("setup");
    sim.use_gpu(ctx.clone()).expect("gpu");
    sim.set_reads_moving(false);
    sim
}

/// One frame's outcome in comparable form: substeps, emitted, removed, the landings' ids,
/// positions and normals as bits, and the wetness snapshot's cells as bits.
type Seen = (u32, usize, usize, Vec<(u32, [u32; 3], [u32; 3])>, Option<Vec<(u32, u32)>>);

fn seen(out: &FrameOutcome) -> Seen {
    let bits = |v: Vec3| v.to_array().map(f32::to_bits);
    let freezes = out.record.freezes.iter().map(|e| (e.id, bits(e.position), bits(e.normal))).collect();
    let wetness = out.record.wetness.as_ref().map(|w| w.cells.iter().map(|&(c, v)| (c, v.to_bits())).collect());
    (out.substeps, out.emitted, out.removed, freezes, wetness)
}

/// The particles at the end, as bits, in order (positions and velocities, ids) and the static
/// mass field.
type EndState = (Vec<u32>, Vec<u64>, Vec<u32>);

/// A run as [`run`] gives it: each frame, the end, the deepest chain and the replays.
type Run = (Vec<Seen>, EndState, usize, u64);

fn end_state(sim: &mut WeatherSimulation) -> EndState {
    let state = sim.state().expect("state");
    let s = &state.solver;
    let particles = s.x.iter().chain(&s.v).flat_map(|p| p.to_array().map(f32::to_bits)).collect();
    let mass = s.static_mass.iter().map(|m| m.to_bits()).collect();
    (particles, s.id.clone(), mass)
}

/// Runs `frames` frames, submitting up to `depth` before collecting them all; `force(f)`
/// records frame `f` with a single substep (skipped and replayed). Returns each frame as
/// seen, the end state, the deepest chain and the replays.
fn run(name: &str, depth: usize, frames: u32, force: impl Fn(u32) -> bool) -> Option<Run> {
    let ctx = crate::sim::gpu::tests::context()?;
    let mut sim = weather(&ctx, name);
    let (mut out, mut deepest, mut submitted) = (Vec::new(), 0, 0);
    while submitted < frames {
        while submitted < frames && sim.steps_in_flight() < depth && sim.can_submit_step() {
            if force(submitted) {
                sim.gpu.as_mut().expect("on the GPU").record_substeps_next(1);
            }
            sim.submit_step().expect("submit");
            submitted += 1;
        }
        deepest = deepest.max(sim.steps_in_flight());
        while sim.step_in_flight() {
            out.push(seen(&sim.collect_step().expect("collect")));
        }
    }
    let replays = sim.gpu_replays();
    Some((out, end_state(&mut sim), deepest, replays))
}

/// 48 frames submitted four at a time before any is collected are, frame for frame, the
/// frames submitted and collected one at a time: the same substeps, batches, drops and
/// landings (ids, snapped positions and normals bit for bit), the same wetness snapshots
/// (rain: each read with its frame, though frames after it are in flight), and at the end the
/// same particles in the same order and the same static mass, bit for bit. A frame that
/// cannot be submitted ahead (the buffers must grow) waits for the chain to drain.
#[test]
fn frames_submitted_back_to_back_are_the_frames_submitted_one_at_a_time() {
    for name in ["snowfall", "rainfall"] {
        let Some((want, want_end, _, _)) = run(name, 1, 48, |_| false) else { return };
        let Some((got, got_end, deepest, replays)) = run(name, 4, 48, |_| false) else { return };
        assert_eq!(deepest, 4, "{name}: four frames were in flight at once");
        assert_eq!(replays, 0, "{name}");
        let landed: usize = want.iter().map(|s| s.3.len()).sum();
        assert!(landed > 500, "{name}: the weather lands on the box and the ground ({landed})");
        let wet = want.iter().filter_map(|s| s.4.as_ref()).filter(|w| !w.is_empty()).count();
        assert_eq!(wet >= 2, name == "rainfall", "{name}: {wet} wet snapshots");
        assert_eq!(want.len(), got.len());
        for (f, (a, b)) in want.iter().zip(&got).enumerate() {
            assert_eq!(a, b, "{name}, frame {f}");
        }
        assert!(want_end == got_end, "{name}: the end states differ");
    }
}

/// A frame recorded with too few substeps in the middle of a chain is skipped with the frames
/// after it (the sticky skip: none of them moves, emits or lands anything), and collecting it
/// replays them all: the run is still, frame for frame and at the end, the unchained run.
#[test]
fn a_skip_inside_a_chain_replays_the_chain_to_the_same_frames() {
    let Some((want, want_end, _, _)) = run("snowfall", 1, 36, |_| false) else { return };
    // The second frame of every chain of four from frame 8 on.
    let Some((got, got_end, _, replays)) = run("snowfall", 4, 36, |f| f >= 8 && f % 4 == 1) else { return };
    assert_eq!(replays, 7, "one replay per forced frame");
    for (f, (a, b)) in want.iter().zip(&got).enumerate() {
        assert_eq!(a, b, "frame {f}");
    }
    assert!(want_end == got_end, "the end states differ");
}
