//! A baked recurrence following GPU frames submitted back to back
//! (`effects::simulation`'s `FrameFollower`) against the recurrence stepped after each frame
//! is collected — the path `gpu_recurrence`'s tests hold to the CPU playback. Bit for bit:
//! the follower steps the frame's slots (a bound on its particles) from the same positions,
//! and a frame the GPU skips steps nothing until it is replayed.

use glam::Vec3;

use super::gpu_recurrence::tests::random_dynamics;
use super::{BakedPlayback, DynamicsConfig, GpuRecurrence};
use crate::effects::builtin_preset;
use crate::effects::compose::FrameComposer;
use crate::effects::look::Look;
use crate::effects::simulation::gpu_chain_tests::onto_a_box_on_gpu;
use crate::effects::simulation::{FrameOutcome, MOTION_WORDS, REFINE_WORDS};

/// How the frames and the recurrence are stepped.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Stepping {
    /// One frame at a time, the recurrence stepped once the frame is collected.
    AfterCollect,
    /// Up to `depth` frames submitted before they are collected, each followed on the device;
    /// `skip`: from frame 8 on, the second frame of every chain is recorded with one
    /// substep (skipped and replayed).
    Followed { depth: usize, skip: bool },
}

/// One frame as compared: substeps, emitted, removed and the landings' ids.
type Seen = (u32, usize, usize, Vec<u32>);

fn seen(out: &FrameOutcome) -> Seen {
    (out.substeps, out.emitted, out.removed, out.record.freezes.iter().map(|e| e.id).collect())
}

/// A run's frames, its particles' recurrence states at the end (refinement and motion words,
/// as bits, for the particles held), the deepest chain, and the frames recorded too short and
/// the replays.
type Run = (Vec<Seen>, Vec<u32>, usize, (u64, u64));

/// A tumbling, moving baked snowfall at 32³ onto a box, 200 flakes a batch (`pass`: rows per
/// recurrence pass), `frames` frames stepped as `stepping` says.
fn run(stepping: Stepping, frames: u32, pass: Option<usize>) -> Option<Run> {
    let ctx = crate::sim::gpu::tests::context()?;
    let mut preset = builtin_preset("snowfall").expect("preset");
    preset.grid_resolution = 32;
    preset.appearance.active.spin = 2.0;
    preset.emitter.rate = crate::effects::preset::EmissionRate::PerBatch(200);
    preset.emitter.region.min = Vec3::new(0.2, 0.09, 0.2);
    preset.emitter.region.max = Vec3::new(0.8, 0.12, 0.8);
    let mut sim = onto_a_box_on_gpu(&ctx, &preset);
    let frame = *sim.sim_frame();
    let dynamics = random_dynamics(DynamicsConfig::default(), 23);
    let look = Look::new(&preset, frame, sim.volume().clone(), 5);
    let composer = FrameComposer::new(look.clone(), None);
    let playback = BakedPlayback::new(dynamics.clone(), &composer, frame);
    let mut gpu = GpuRecurrence::new(ctx.clone(), &dynamics, playback.recurrence(), &look).expect("upload");
    if let Some(rows) = pass {
        gpu.set_pass_rows(rows);
    }
    assert!(sim.refine_on_gpu(gpu.refinement()).expect("refine"));
    let (mut out, mut deepest, mut submitted, mut short) = (Vec::new(), 0, 0, 0);
    match stepping {
        Stepping::AfterCollect => {
            for _ in 0..frames {
                let outcome = sim.step().expect("step");
                gpu.step(&sim.gpu_particles().expect("particles"), outcome.record.frame).expect("recurrence");
                out.push(seen(&outcome));
            }
        }
        Stepping::Followed { depth, skip } => {
            while submitted < frames {
                let first = submitted;
                while submitted < frames && sim.steps_in_flight() < depth && sim.can_submit_step() {
                    if skip && submitted >= 8 && submitted == first + 1 {
                        sim.record_substeps_next_on_gpu(1);
                        short += 1;
                    }
                    sim.submit_step_followed(&mut gpu).expect("submit");
                    submitted += 1;
                }
                deepest = deepest.max(sim.steps_in_flight());
                while sim.step_in_flight() {
                    out.push(seen(&sim.collect_step_followed(&mut gpu).expect("collect")));
                }
            }
        }
    }
    let particles = sim.gpu_particles().expect("particles");
    let n = particles.count;
    assert_eq!(n, sim.live(), "the particles held are the live ones once collected");
    let refine: Vec<u32> = ctx.read_buffer(particles.refine, (n * REFINE_WORDS as usize * 4) as u64).expect("read");
    let motion: Vec<u32> = ctx.read_buffer(particles.motion, (n * MOTION_WORDS as usize * 4) as u64).expect("read");
    let states = refine.into_iter().chain(motion).collect();
    Some((out, states, deepest, (short, sim.gpu_replays())))
}

/// 24 frames of a baked snowfall submitted four at a time, the recurrence following each on
/// the device (in passes of 333 rows, which the frames' slots cross), are the frames stepped
/// one at a time with the recurrence stepped after each is collected: the same substeps,
/// batches, drops and landings, and at the end every particle's refinement and motion, bit
/// for bit. Then with the second frame of every chain recorded too short: skipped with the
/// frames after it (the recurrence's gated kernels run nothing) and replayed, the recurrence
/// stepped once per frame — still the same bits.
#[test]
fn a_baked_recurrence_following_chained_frames_steps_each_frame_once() {
    const PASS: usize = 333;
    let Some((want, want_states, _, _)) = run(Stepping::AfterCollect, 24, Some(PASS)) else { return };
    let landed: usize = want.iter().map(|s| s.3.len()).sum();
    assert!(landed > 300, "the snow lands ({landed})");
    let words = (REFINE_WORDS + MOTION_WORDS) as usize;
    assert!(want_states.len() > 2 * PASS * words, "the particles fill more than two passes");
    for skip in [false, true] {
        let label = format!("skips {skip}");
        let Some((got, got_states, deepest, (short, replays))) =
            run(Stepping::Followed { depth: 4, skip }, 24, Some(PASS))
        else {
            return;
        };
        assert_eq!(deepest, 4, "{label}: four frames in flight at once");
        assert_eq!(short >= 4, skip, "{label}: {short} frames recorded short");
        assert_eq!(replays, short, "{label}: one replay per frame recorded short");
        assert_eq!(want.len(), got.len(), "{label}");
        for (f, (a, b)) in want.iter().zip(&got).enumerate() {
            assert_eq!(a, b, "{label}, frame {f}");
        }
        assert_eq!(want_states.len(), got_states.len(), "{label}: particles");
        let differ = want_states.iter().zip(&got_states).filter(|(a, b)| a != b).count();
        assert_eq!(differ, 0, "{label}: {differ} state words differ");
    }
}
