//! Particle-substeps per second of the CPU MLS-MPM solver on the paper's snow at 64³:
//! ~125k particles falling through the box.
//!
//! The same run in emission order and with the particles sorted by grid block every frame
//! (`MpmSolver::sort_by_block`), in one process. `MPM_BENCH_RESOLUTION` sets the grid (64). `cargo bench --no-default-features --bench
//! mpm_throughput`. `MPM_BENCH_PARTICLES` and
//! `MPM_BENCH_FRAMES` shrink the workload (e.g. for callgrind). Results go into BENCHMARKS.md
//! by hand.

use std::time::Instant;

use bevy_splat_weather::glam::Vec3;
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::sim::{MaterialParams, MpmSolver, SolverConfig};

/// Particle-substeps per second of `frames` frames after a warm-up frame, the particles put
/// back into grid-block order after every frame when `sort` is set.
fn run(resolution: usize, count: usize, frames: usize, sort: bool) -> (f64, usize, u64, f64) {
    let config = SolverConfig {
        resolution,
        gravity: Vec3::new(0.0, -9.8, 0.0),
        ground_height: Some(0.05),
        walls: true,
        dispersed: false,
    };
    let mut solver = MpmSolver::new(config).expect("solver");
    let snow = solver.add_material(MaterialParams::paper_snow()).expect("snow");
    let mut rng = SplitMix64::new(1);
    let x: Vec<Vec3> = (0..count)
        .map(|_| Vec3::new(rng.range_f32(0.05, 0.95), rng.range_f32(0.1, 0.95), rng.range_f32(0.05, 0.95)))
        .collect();
    let v: Vec<Vec3> =
        x.iter().map(|_| Vec3::new(0.1 * rng.normal_f32(), -1.0 + 0.1 * rng.normal_f32(), 0.0)).collect();
    solver.add_particles(&x, &v, snow).expect("particles");
    solver.step_frame(4e-3).expect("warm-up frame");
    let start = Instant::now();
    let mut substeps = 0u64;
    for _ in 0..frames {
        if sort {
            solver.sort_by_block();
        }
        substeps += u64::from(solver.step_frame(4e-3).expect("frame").substeps);
    }
    let secs = start.elapsed().as_secs_f64();
    (substeps as f64 * solver.active_count() as f64 / secs, solver.active_count(), substeps, secs)
}

fn main() {
    let env = |name: &str, default: usize| std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default);
    let (count, frames) = (env("MPM_BENCH_PARTICLES", 125_000), env("MPM_BENCH_FRAMES", 5));
    let n = env("MPM_BENCH_RESOLUTION", 64);
    let mut rates = Vec::new();
    for (label, sort) in [("emission order", false), ("sorted by block every frame", true)] {
        let (rate, active, substeps, secs) = run(n, count, frames, sort);
        println!(
            "snow {n}³, {label}: {active} active particles, {substeps} substeps in {secs:.2} s: {:.2} M particle-substeps/s, {:.1} ms/substep, {} threads",
            rate / 1e6,
            secs * 1e3 / substeps as f64,
            rayon::current_num_threads()
        );
        rates.push(rate);
    }
    println!("sorted / emission order: {:.2}×", rates[1] / rates[0]);
}
