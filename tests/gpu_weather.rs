//! Whole weather runs with the MPM substeps on the GPU (`WeatherSimulation::use_gpu`) against
//! the same runs on the CPU: snowfall, rainfall and a sandstorm over the block scene. The
//! emitter is shared, so the emitted counts are equal; collided and live counts, the centre of
//! mass of the live particles and the collided snow's depth map on the block agree within the
//! stated tolerances; no collided particle ends inside the closed block mesh. Without a GPU
//! adapter the tests skip with a message (they fail under `CI=true`; `.ci/run` installs
//! lavapipe).
#![cfg(feature = "gpu")]

mod common;

use std::collections::HashSet;
use std::sync::Arc;

use bevy_splat_weather::effects::simulation::{SimulationTotals, WeatherSimulation};
use bevy_splat_weather::effects::surface::{GridParams, SurfaceGrid, TRACE};
use bevy_splat_weather::effects::trajectory::FreezeEvent;
use bevy_splat_weather::sim::gpu::GpuContext;
use common::weather::{block, block_simulation, frame, small};
use glam::Vec3;

fn context() -> Option<Arc<GpuContext>> {
    match GpuContext::headless() {
        Ok(c) => Some(Arc::new(c)),
        Err(e) => {
            assert!(!common::in_ci(), "CI=true but {e}");
            eprintln!("skipping: {e}");
            None
        }
    }
}

struct Run {
    totals: SimulationTotals,
    live_centre: Vec3,
    live: usize,
    freezes: Vec<FreezeEvent>,
}

fn run(name: &str, frames: u32, gpu: Option<Arc<GpuContext>>) -> Run {
    let preset = small(name, 40);
    let mut sim = block_simulation(&preset, 11);
    if let Some(ctx) = gpu {
        sim.use_gpu(ctx).expect("gpu");
    }
    let mut freezes = Vec::new();
    let mut last = None;
    for _ in 0..frames {
        let r = sim.step().expect("step").record;
        freezes.extend(r.freezes.iter().copied());
        last = Some(r);
    }
    let r = last.expect("frames");
    let live = r.positions.len();
    let live_centre = r.positions.iter().copied().sum::<Vec3>() / live.max(1) as f32;
    Run { totals: sim.totals(), live_centre, live, freezes }
}

/// Collided particles per cell of a 8 × 8 map over the block's top (scene x, z ∈ [0.3, 0.7]).
fn depth_map(freezes: &[FreezeEvent]) -> Vec<f32> {
    let mut map = vec![0.0; 64];
    for e in freezes.iter().filter(|e| e.position.y > 0.15) {
        let (u, v) = ((e.position.x - 0.3) / 0.4, (e.position.z - 0.3) / 0.4);
        if (0.0..1.0).contains(&u) && (0.0..1.0).contains(&v) {
            map[(u * 8.0) as usize + 8 * (v * 8.0) as usize] += 1.0;
        }
    }
    map
}

#[test]
fn weather_on_the_gpu_follows_the_cpu_run() {
    let Some(ctx) = context() else { return };
    eprintln!("GPU: {}", ctx.adapter);
    for (name, frames) in [("snowfall", 120), ("rainfall", 100), ("sandstorm", 80)] {
        let cpu = run(name, frames, None);
        let gpu = run(name, frames, Some(ctx.clone()));
        let (c, g) = (&cpu.totals, &gpu.totals);
        eprintln!(
            "{name}: emitted {} / {}, collided {} / {}, removed {} / {}, live {} / {}, substeps {} / {}, live centre Δ {:e}",
            c.emitted,
            g.emitted,
            c.collided,
            g.collided,
            c.removed,
            g.removed,
            cpu.live,
            gpu.live,
            c.substeps,
            g.substeps,
            (cpu.live_centre - gpu.live_centre).length()
        );
        assert_eq!(c.emitted, g.emitted, "{name}: the same emitter");
        assert!(c.collided > 50, "{name}: something lands ({})", c.collided);
        let near = |a: u64, b: u64, rel: f64| (a as f64 - b as f64).abs() <= rel * a.max(b) as f64 + 2.0;
        assert!(near(c.collided, g.collided, 0.03), "{name}: collided {} vs {}", c.collided, g.collided);
        assert!(near(cpu.live as u64, gpu.live as u64, 0.03), "{name}: live {} vs {}", cpu.live, gpu.live);
        assert!((cpu.live_centre - gpu.live_centre).length() < 5e-3, "{name}: live centre");
        let (dc, dg) = (depth_map(&cpu.freezes), depth_map(&gpu.freezes));
        let total: f32 = dc.iter().sum();
        let diff: f32 = dc.iter().zip(&dg).map(|(a, b)| (a - b).abs()).sum();
        assert!(diff <= 0.05 * total + 4.0, "{name}: depth maps differ by {diff} of {total}");
        let mesh = block();
        assert!(gpu.freezes.iter().all(|e| !mesh.contains(e.position)), "{name}: a particle froze inside the block");
    }
}

/// A baked effect's inference on the GPU (`BakedPlayback::use_gpu`) draws what the CPU
/// inference draws: networks with every head non-zero, 40 frames of snowfall.
#[test]
fn baked_inference_on_the_gpu_draws_what_the_cpu_draws() {
    use bevy_splat_weather::dynamics::{BakedPlayback, DynamicsConfig, NeuralDynamics};
    use bevy_splat_weather::rng::SplitMix64;
    let Some(ctx) = context() else { return };
    let preset = small("snowfall", 40);
    let (header, records) = common::weather::simulate(&preset, 40, 3);
    let mut dynamics = NeuralDynamics::new(DynamicsConfig::default(), 5);
    let mut rng = SplitMix64::new(8);
    let mut randomise = |t: &mut [f32], a: f32| t.iter_mut().for_each(|w| *w = rng.range_f32(-a, a));
    for mlp in [&mut dynamics.active.mlp, &mut dynamics.collided.mlp] {
        randomise(&mut mlp.appearance_head.weight, 0.01);
        randomise(&mut mlp.appearance_head.bias, 0.01);
        if let Some(m) = mlp.motion_head.as_mut() {
            randomise(&mut m.weight, 0.01);
            randomise(&mut m.bias, 0.01);
        }
    }
    let bounds = Some(block().bounds());
    let mut composer = common::weather::composer(&preset, &header.frame, bounds, header.seed);
    let mut cpu = BakedPlayback::new(dynamics.clone(), &composer, header.frame);
    let mut gpu = BakedPlayback::new(dynamics, &composer, header.frame);
    gpu.use_gpu(ctx).expect("upload the networks");
    let mut worst = (0.0f32, 0.0f32);
    for r in &records {
        composer.push(r);
        cpu.advance(&composer);
        gpu.advance(&composer);
        let (a, b) = (cpu.weather_gaussians(&composer), gpu.weather_gaussians(&composer));
        assert_eq!(a.len(), b.len());
        for i in 0..a.len() {
            worst.0 = worst.0.max((a.positions[i] - b.positions[i]).abs().max_element());
            worst.1 = worst.1.max((a.opacity_logits[i] - b.opacity_logits[i]).abs());
        }
    }
    assert!(gpu.gpu_error().is_none(), "{:?}", gpu.gpu_error());
    eprintln!("40 frames: worst |Δx| {:e}, |Δ opacity logit| {:e}", worst.0, worst.1);
    assert!(worst.0 < 1e-5 && worst.1 < 1e-4, "{worst:?}");
    assert!(!cpu.is_physics(), "the networks changed the weather");
}

/// Where a GPU grid may differ from its CPU twin: the rounding of its fixed-point terms (1e-5
/// of the largest value) and, in a cell that decays to within that rounding of the trace and
/// is cleared on one side only (the cut at `TRACE` turns a 1e-7 difference into 1e-4), a few
/// traces while that side holds it — invisible (a trace changes a colour by under a fortieth
/// of an 8-bit level). Returns the worst difference outside such cells.
fn compare_grids(what: &str, gpu: &[f32], cpu: &SurfaceGrid, cut_cells: &mut HashSet<usize>) -> f32 {
    let tolerance = 1e-5 * cpu.values.iter().fold(1.0f32, |m, &v| m.max(v));
    let mut worst = 0.0f32;
    for (i, (&g, &c)) in gpu.iter().zip(&cpu.values).enumerate() {
        let cut = |a: f32, b: f32| a == 0.0 && b > 0.0 && b <= TRACE / cpu.params().decay_rate + tolerance;
        if (g - c).abs() > tolerance && (cut(g, c) || cut(c, g)) {
            cut_cells.insert(i);
        }
        let allowed = tolerance + if cut_cells.contains(&i) { 3.0 * TRACE } else { 0.0 };
        worst = worst.max(if cut_cells.contains(&i) { 0.0 } else { (g - c).abs() });
        assert!((g - c).abs() <= allowed, "{what}, cell {i}: GPU {g} vs CPU {c}");
    }
    worst
}

/// The surface grids on the GPU (`shaders/weather_surface.wgsl`, deposited from the freeze
/// events in the frame's own encoder) are the CPU grids of the same landings: a GPU
/// rainfall's wetness snapshots (every `WETNESS_SNAPSHOT_INTERVAL` frames) and a GPU
/// snowfall's snow cover (`WeatherSimulation::shade_on_gpu`), against `SurfaceGrid`s fed the
/// runs' own freeze events, each decayed on the same frames.
#[test]
fn the_gpu_surface_grids_are_the_cpu_grids_of_the_same_landings() {
    let Some(ctx) = context() else { return };
    for name in ["rainfall", "snowfall"] {
        let preset = small(name, 60);
        let mut sim = block_simulation(&preset, 4);
        sim.use_gpu(ctx.clone()).expect("gpu");
        let bounds = block().bounds();
        let mut wetness = preset.collision.wetness.as_ref().map(|w| SurfaceGrid::new(bounds, &GridParams::from(w)));
        let mut cover =
            preset.collision.cover.as_ref().map(|c| SurfaceGrid::new(bounds, &GridParams::cover(c, bounds, 2e4)));
        assert!(sim.shade_on_gpu(cover.as_ref()).expect("cover"), "{name}: the frames run on the GPU");
        assert_eq!(sim.wetness().map(|w| w.bounds), wetness.as_ref().map(|w| w.bounds), "{name}: the same grid box");
        let (offset, fade) = (preset.appearance.collided.surface_offset, preset.appearance.edge_fade);
        let (mut snapshots, mut worst, mut landed) = (0, 0.0f32, 0);
        let mut cut_cells = HashSet::new();
        for _ in 0..60 {
            let r = sim.step().expect("step").record;
            for grid in [&mut wetness, &mut cover].into_iter().flatten() {
                for e in &r.freezes {
                    let weight = sim.volume().side_fade(frame().to_sim(e.position), fade);
                    grid.deposit(e.position - e.normal * offset, weight);
                }
                grid.end_frame(r.frame);
            }
            landed += r.freezes.len();
            if let (Some(snapshot), Some(grid)) = (&r.wetness, &wetness) {
                snapshots += 1;
                let what = format!("{name}, frame {}", r.frame);
                worst = worst.max(compare_grids(&what, &snapshot.to_dense(), grid, &mut cut_cells));
            }
        }
        let [gpu_wetness, gpu_cover] = sim.gpu_surfaces().expect("grids on the GPU").read().expect("read");
        for (what, gpu, cpu) in [("wetness", gpu_wetness, &wetness), ("cover", gpu_cover, &cover)] {
            assert_eq!(gpu.is_some(), cpu.is_some(), "{name}: the {what} grid");
            if let (Some(g), Some(c)) = (gpu, cpu) {
                worst =
                    worst.max(compare_grids(&format!("{name}, the {what} at the end"), &g.values, c, &mut cut_cells));
                assert!(c.total() > 1.0, "{name}: the landings raised the {what}: {}", c.total());
                eprintln!("{name}: {what} total {:.3} on the GPU, {:.3} on the CPU", g.total(), c.total());
            }
        }
        let touched = [&wetness, &cover].into_iter().flatten().map(|g| g.cells_above(0.0)).sum::<usize>();
        eprintln!(
            "{name}: {landed} landings, {snapshots} wetness snapshots: worst |GPU − CPU| {worst:.2e}; {} of {touched} cells cut at the trace on one side only",
            cut_cells.len()
        );
        assert!(landed > 500 && (wetness.is_none() || snapshots >= 6), "{name}: {landed} landings");
        assert!(cut_cells.len() * 100 <= touched, "{name}: few cells differ at the trace: {}", cut_cells.len());
    }
}

/// A GPU run that keeps its freeze events on the GPU (`set_reads_events(false)`: the collided
/// weather drawn from the GPU's slots, the grids deposited there, each frame reading its
/// status and the events' counts alone) simulates the same weather as one that reads them:
/// bit for bit the same moving particles and wetness snapshots every frame, the same totals
/// and collided slots — also after recycling the oldest collided particles from the slots'
/// own positions — and records without freeze events.
#[test]
fn a_gpu_run_that_keeps_its_events_on_the_gpu_simulates_the_same_weather() {
    let Some(ctx) = context() else { return };
    for name in ["snowfall", "rainfall"] {
        let preset = small(name, 60);
        let mut runs: Vec<WeatherSimulation> = (0..2)
            .map(|_| {
                let mut sim = block_simulation(&preset, 6);
                sim.use_gpu(ctx.clone()).expect("gpu");
                sim.draw_collided_on_gpu();
                sim
            })
            .collect();
        assert!(runs[1].set_reads_events(false), "{name}: the events can stay on the GPU");
        let mut landed = 0;
        for f in 0..50 {
            if f == 40 {
                for sim in &mut runs {
                    let n = sim.collided_on_gpu_len() / 2;
                    sim.recycle_collided_on_gpu(n).expect("recycle");
                }
            }
            let (a, b) = (runs[0].step().expect("step").record, runs[1].step().expect("step").record);
            assert!(b.freezes.is_empty(), "{name}, frame {f}: no events read");
            landed += a.freezes.len();
            assert_eq!(a.ids, b.ids, "{name}, frame {f}: the moving particles");
            assert!(a.positions == b.positions, "{name}, frame {f}: the positions differ");
            assert!(a.wetness == b.wetness, "{name}, frame {f}: the wetness snapshots differ");
            assert_eq!(runs[0].totals(), runs[1].totals(), "{name}, frame {f}: totals");
            assert_eq!(runs[0].collided_on_gpu_len(), runs[1].collided_on_gpu_len(), "{name}, frame {f}: slots");
        }
        eprintln!("{name}: {landed} landed, {} collided slots at the end", runs[1].collided_on_gpu_len());
        assert!(landed > 500, "{name}: {landed} landed");
    }
}

/// A wetness grid too large for the device's storage bindings (330³ floats, 144 MB, over the
/// default 128 MiB) stays on the CPU: the frames still run on the GPU, the grid is deposited
/// from the freeze events read back (which then cannot stay on the GPU), and the records'
/// wetness snapshots show the rain.
#[test]
fn a_wetness_grid_too_large_for_the_device_is_deposited_on_the_cpu() {
    let Some(ctx) = context() else { return };
    let mut preset = small("rainfall", 60);
    let wet = preset.collision.wetness.as_mut().expect("rain wets");
    wet.resolution = 330;
    let limit = ctx.device.limits().max_storage_buffer_binding_size;
    assert!(330u64.pow(3) * 4 > limit, "the grid exceeds the binding limit ({limit} bytes)");
    let mut sim = block_simulation(&preset, 4);
    sim.use_gpu(ctx).expect("the frames run on the GPU");
    assert!(sim.gpu_surfaces().is_none(), "the grid stays on the CPU");
    assert!(!sim.set_reads_events(false), "its deposits need the events");
    let (mut landed, mut wet_total) = (0, 0.0);
    for _ in 0..50 {
        let r = sim.step().expect("step").record;
        landed += r.freezes.len();
        if let Some(w) = &r.wetness {
            wet_total = w.cells.iter().map(|&(_, v)| f64::from(v)).sum();
        }
    }
    eprintln!("{landed} drops on a 330³ grid on the CPU: wetness total {wet_total:.2}");
    assert!(landed > 100 && wet_total > 0.1, "{landed} landed, wetness {wet_total}");
}

/// Moving a GPU run to a device again mid-run (`use_gpu` a second time) reads its particles and
/// its wetness back first: it goes on bit for bit as the run that stayed (the same particles,
/// totals and wetness snapshots), not from the state it had before its first GPU frame.
#[test]
fn a_gpu_run_moved_to_a_device_again_goes_on_where_it_was() {
    let Some(ctx) = context() else { return };
    let preset = small("rainfall", 60);
    let mut runs: Vec<WeatherSimulation> = (0..2)
        .map(|_| {
            let mut sim = block_simulation(&preset, 9);
            sim.use_gpu(ctx.clone()).expect("gpu");
            sim
        })
        .collect();
    let (mut last, mut wet) = (None, 0.0);
    for f in 0..60 {
        if f == 45 {
            runs[1].use_gpu(ctx.clone()).expect("the same device again");
        }
        let (a, b) = (runs[0].step().expect("step").record, runs[1].step().expect("step").record);
        assert_eq!(a.ids, b.ids, "frame {f}: the moving particles");
        assert!(a.positions == b.positions, "frame {f}: the positions differ");
        assert!(a.wetness == b.wetness, "frame {f}: the wetness snapshots differ");
        if let Some(w) = &b.wetness {
            wet = w.cells.iter().map(|&(_, v)| f64::from(v)).sum();
        }
        last = Some((runs[0].totals(), runs[1].totals()));
    }
    let (a, b) = last.expect("frames");
    eprintln!("moved at frame 45: totals {a:?} / {b:?}, wetness {wet:.2}");
    assert_eq!((a.emitted, a.collided, a.removed), (b.emitted, b.collided, b.removed));
    assert!(a.collided > 100 && wet > 0.1, "the rain landed and wetted the block");
}

/// A GPU frame can be submitted and collected apart (`submit_step`, `collect_step`), the host
/// free in between. Polled (`step_ready`) until its read has arrived, its collection does not
/// block (the context counts no blocked read) unless it reads more (events past the guess, a
/// wetness snapshot), and the run is the same weather, record for record, and at the end
/// its whole state bit for bit, as one stepped on the same device. While a frame is in
/// flight, a second submit when the first is to read its moving particles back, reading the
/// state and releasing collided mass are refused with an error instead of racing the device;
/// so is a collect with nothing in flight.
#[test]
fn a_gpu_frame_submitted_and_collected_apart_is_the_same_frame_and_fences_the_particles() {
    if context().is_none() {
        return;
    }
    // A device of its own: the shared one counts the blocked reads of the tests beside it.
    let ctx = Arc::new(GpuContext::headless().expect("a second device"));
    for name in ["snowfall", "rainfall"] {
        let preset = small(name, 60);
        let mut runs: Vec<WeatherSimulation> = (0..2)
            .map(|_| {
                let mut sim = block_simulation(&preset, 8);
                sim.use_gpu(ctx.clone()).expect("gpu");
                // No read of the moving particles per frame: compared at the end instead.
                sim.set_reads_moving(false);
                sim
            })
            .collect();
        assert!(runs[1].collect_step().is_err(), "{name}: nothing to collect");
        let (mut polls, mut landed, mut unblocked) = (0u32, 0, 0);
        for f in 0..40 {
            let a = runs[0].step().expect("step").record;
            let apart = &mut runs[1];
            apart.submit_step().expect("submit");
            assert!(apart.step_in_flight());
            // Frames may be chained (`WeatherSimulation::can_submit_step`; a rain frame's
            // wetness snapshot is read with it) — but not while the frame in flight is to read
            // its moving particles back.
            assert!(apart.can_submit_step(), "{name}, frame {f}: another frame may go in flight");
            apart.set_reads_moving(true);
            let err = apart.submit_step().expect_err("a second frame in flight");
            assert!(err.to_string().contains("in flight"), "{err}");
            apart.set_reads_moving(false);
            if f == 30 {
                let err = apart.state().expect_err("no state read while the frame runs");
                assert!(err.to_string().contains("in flight"), "{err}");
                if name == "snowfall" {
                    assert!(!a.freezes.is_empty(), "snow has landed by frame 30");
                    let err = apart.release_collided(&a.freezes).expect_err("no release while the frame runs");
                    assert!(err.to_string().contains("in flight"), "{err}");
                }
            }
            let started = std::time::Instant::now();
            while !apart.step_ready().expect("poll") {
                polls += 1;
                assert!(started.elapsed().as_secs() < 120, "{name}, frame {f}: the frame never finished");
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            let (blocked, reads) = (ctx.blocked(), ctx.reads());
            let b = apart.collect_step().expect("collect").record;
            if ctx.reads() == reads {
                assert_eq!(ctx.blocked(), blocked, "{name}, frame {f}: a collect after the poll said done blocked");
                unblocked += 1;
            }
            assert!(!apart.step_in_flight());
            landed += a.freezes.len();
            assert!(a == b, "{name}, frame {f}: the records differ");
            assert_eq!(runs[0].totals(), runs[1].totals(), "{name}, frame {f}: totals");
            assert_eq!(runs[0].live(), runs[1].live(), "{name}, frame {f}: live");
        }
        eprintln!(
            "{name}: {landed} landed; {polls} polls found a frame still running; {unblocked} of 40 collects read nothing more"
        );
        assert!(landed > 300, "{name}: {landed} landed");
        assert!(unblocked >= 20, "{name}: only {unblocked} collects read nothing more");
        let (a, b) = (runs[0].state().expect("state"), runs[1].state().expect("state"));
        assert!(a == b, "{name}: the final states differ");
    }
}
