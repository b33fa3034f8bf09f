//! Snowfall benchmark: the paper's snowfall (64³, 1,000 particles every 2 frames, E scale
//! 0.14) with `fox.ply` as the stationary scene, our MLS-MPM solver vs the same snow
//! algorithm on Taichi's CPU backend (`tools/bench_taichi_snow.py`), in one run.
//!
//! `cargo bench --no-default-features --bench snowfall` (needs `pip install taichi` for the
//! peer). Environment: `BSW_FRAMES` (ours, default 500), `BSW_TAICHI_FRAMES` (peer, default
//! 150 — its full 500 frames take many minutes), `BSW_FOX` (path of fox.ply, default
//! `../shared/testdata/splats/fox.ply`), `BSW_TAICHI_ITERATED=1` to also time the peer
//! iterating the stationary particles in every P2G as the reference code does.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use bevy_splat_weather::effects::simulation::{SimulationSetup, WeatherSimulation, prepare_scene};
use bevy_splat_weather::effects::{EmissionRate, builtin_preset};
use bevy_splat_weather::glam::Vec3;
use bevy_splat_weather::scene::ground::{GroundOptions, UpAxis};
use bevy_splat_weather::splat::{self, LoadOptions, NonFinitePolicy};

fn env_u32(name: &str, default: u32) -> u32 {
    std::env::var(name).ok().and_then(|s| s.parse().ok()).unwrap_or(default)
}

fn window_ms(ms: &[f64], end: usize) -> Option<f64> {
    (ms.len() >= end).then(|| ms[end.saturating_sub(10)..end].iter().sum::<f64>() / 10.0)
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let fox =
        std::env::var("BSW_FOX").map(PathBuf::from).unwrap_or_else(|_| root.join("../shared/testdata/splats/fox.ply"));
    let frames = env_u32("BSW_FRAMES", 500);
    let taichi_frames = env_u32("BSW_TAICHI_FRAMES", 150);
    let loaded = splat::read_splat_file(&fox, LoadOptions { non_finite: NonFinitePolicy::Drop }).expect("fox.ply");
    let cloud = loaded.cloud;
    // fox.ply is z-up; no collision mesh: every Gaussian is stationary mass.
    let prepared =
        prepare_scene(&cloud, None, &GroundOptions { up: Some(UpAxis::PosZ), ..Default::default() }).expect("ground");
    let stationary = cloud.positions.clone();
    // The paper's load, 1000 particles per batch, as the Taichi reference runs it.
    let mut preset = builtin_preset("snowfall").expect("preset");
    preset.emitter.rate = EmissionRate::PerBatch(1000);
    let mut sim = WeatherSimulation::new(SimulationSetup {
        preset: &preset,
        frame: prepared.frame,
        stationary: &stationary,
        mesh: None,
        footprint: None,
        seed: 0,
    })
    .expect("setup");

    let mut ms = Vec::new();
    let mut ps = Vec::new();
    let mut substeps = Vec::new();
    let started = Instant::now();
    for _ in 0..frames {
        let before = sim.totals().particle_substeps;
        let t = Instant::now();
        let out = sim.step().expect("step");
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        ps.push(sim.totals().particle_substeps - before);
        substeps.push(out.substeps);
    }
    let wall = started.elapsed().as_secs_f64();
    let rate = |range: std::ops::Range<usize>| {
        let p: u64 = ps[range.clone()].iter().sum();
        let s: f64 = ms[range].iter().sum::<f64>() / 1e3;
        p as f64 / s
    };
    let t = sim.totals();
    println!(
        "scene: {} ({} stationary Gaussians), {} frames, {} threads",
        fox.display(),
        stationary.len(),
        frames,
        rayon::current_num_threads()
    );
    println!(
        "ours: {wall:.1} s total, {:.2} M particle-substeps/s overall, {} substeps ({:.1}/frame), {} emitted, {} collided, {} live",
        rate(0..ms.len()) / 1e6,
        t.substeps,
        t.substeps as f64 / f64::from(frames),
        t.emitted,
        t.collided,
        sim.live()
    );
    for k in [100usize, 250, 500] {
        if let Some(w) = window_ms(&ms, k) {
            println!("ours: frame {k}: {w:.1} ms/frame (mean of frames {}..{k}), {} substeps", k - 9, substeps[k - 1]);
        }
    }
    let matched = (taichi_frames as usize).min(ms.len()).max(1);
    let ours_matched = rate(1..matched);
    println!("ours: frames 1..{matched}: {:.2} M particle-substeps/s", ours_matched / 1e6);

    // The same stationary points, in simulation-box coordinates, for the peer.
    let pts: Vec<u8> = stationary
        .iter()
        .flat_map(|&p| {
            let q: Vec3 = prepared.frame.to_sim(p);
            q.to_array().into_iter().flat_map(f32::to_le_bytes)
        })
        .collect();
    let pts_path = std::env::temp_dir().join("bsw_fox_stationary.f32");
    std::fs::write(&pts_path, pts).expect("write stationary points");
    let script = root.join("tools/bench_taichi_snow.py");
    let mut variants = vec![true];
    if std::env::var("BSW_TAICHI_ITERATED").is_ok_and(|v| v == "1") {
        variants.push(false);
    }
    for static_grid in variants {
        let mut cmd = Command::new("python3");
        cmd.arg(&script).arg("--stationary").arg(&pts_path).arg("--frames").arg(taichi_frames.to_string());
        cmd.arg("--ground").arg(prepared.frame.ground_height().to_string());
        if static_grid {
            cmd.arg("--static-grid");
        }
        match cmd.output() {
            Ok(out) if out.status.success() => {
                let text = String::from_utf8_lossy(&out.stdout);
                let line = text.lines().last().unwrap_or("");
                println!("taichi: {line}");
                let field = |name: &str| {
                    line.split(&format!("\"{name}\": "))
                        .nth(1)
                        .and_then(|s| s.split([',', '}']).next())
                        .and_then(|s| s.trim().parse::<f64>().ok())
                };
                let peer = field("particle_substeps_per_s");
                let what =
                    if static_grid { "both with a static-mass grid" } else { "Taichi iterating stationary particles" };
                if let Some(p) = peer {
                    println!(
                        "ratio ({what}): {:.2}x Taichi's particle-substeps/s (frames 1..{matched})",
                        ours_matched / p
                    );
                }
                // The measure: wall time for the same simulated frames (ours at its CFL
                // substeps, Taichi at its fixed 13).
                if let (Some(seconds), Some(frames)) = (field("seconds"), field("frames"))
                    && frames as usize == matched
                {
                    let ours_s = ms[1..matched].iter().sum::<f64>() / 1e3;
                    println!(
                        "ratio ({what}): {:.2}x Taichi's wall time for frames 1..{matched} ({ours_s:.1} s vs {seconds:.1} s)",
                        seconds / ours_s
                    );
                }
            }
            Ok(out) => println!("taichi peer failed (pip install taichi?): {}", String::from_utf8_lossy(&out.stderr)),
            Err(e) => println!("taichi peer not run: {e}"),
        }
    }
}
