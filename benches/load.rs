//! Load-throughput benchmark: our INRIA PLY reader vs Python `plyfile` + numpy on the same
//! ~1M-Gaussian SH-degree-3 file, in one run.
//!
//! `cargo bench --no-default-features --bench load` (needs `pip install plyfile numpy` for
//! the peer; without it only our figure is printed). `BSW_BENCH_GAUSSIANS` overrides the
//! count. Results go into BENCHMARKS.md by hand.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use bevy_splat_weather::glam::{Quat, Vec3};
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::splat::{self, GaussianCloud, LoadOptions, SplatFormat};

const DEFAULT_GAUSSIANS: usize = 1_000_000;
const RUNS: usize = 7;

fn synthetic_cloud(n: usize) -> GaussianCloud {
    let mut rng = SplitMix64::new(42);
    let mut c = GaussianCloud::with_capacity(3, n);
    let mut rest = [Vec3::ZERO; 15];
    for _ in 0..n {
        for r in rest.iter_mut() {
            *r = Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32()) * 0.1;
        }
        let q = Quat::from_xyzw(rng.normal_f32(), rng.normal_f32(), rng.normal_f32(), rng.normal_f32());
        c.push(
            Vec3::new(rng.range_f32(-5.0, 5.0), rng.range_f32(-5.0, 5.0), rng.range_f32(-5.0, 5.0)),
            Vec3::splat(rng.range_f32(-6.0, -2.0)),
            q,
            rng.normal_f32(),
            Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32()),
            &rest,
        );
    }
    c
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let n = std::env::var("BSW_BENCH_GAUSSIANS").ok().and_then(|s| s.parse().ok()).unwrap_or(DEFAULT_GAUSSIANS);
    let path = std::env::temp_dir().join(format!("bsw_bench_{n}_sh3.ply"));
    if !path.exists() {
        eprintln!("generating {} ...", path.display());
        splat::write_splat_file(&path, &synthetic_cloud(n), SplatFormat::InriaPly).expect("write benchmark file");
    }
    let mb = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0) as f64 / 1e6;
    let mut ours = Vec::new();
    for _ in 0..RUNS {
        let t = Instant::now();
        let loaded = splat::read_splat_file(&path, LoadOptions::default()).expect("load");
        ours.push(t.elapsed().as_secs_f64());
        assert_eq!(loaded.cloud.len(), n);
    }
    let ours = median(ours);
    println!("file: {} ({mb:.1} MB, {n} Gaussians, SH 3)", path.display());
    println!(
        "bevy_splat_weather: median {:.1} ms = {:.0} MB/s ({} threads)",
        ours * 1e3,
        mb / ours,
        rayon::current_num_threads()
    );
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tools/bench_plyfile.py");
    match Command::new("python3").arg(&script).arg(&path).arg(RUNS.to_string()).output() {
        Ok(out) if out.status.success() => {
            let text = String::from_utf8_lossy(&out.stdout);
            let peer = text
                .split("\"median_s\": ")
                .nth(1)
                .and_then(|s| s.split([',', '}']).next())
                .and_then(|s| s.trim().parse::<f64>().ok());
            match peer {
                Some(p) => {
                    println!("plyfile + numpy:    median {:.1} ms = {:.0} MB/s", p * 1e3, mb / p);
                    println!("ratio: {:.2}x faster than plyfile", p / ours);
                }
                None => println!("peer output not understood: {text}"),
            }
        }
        Ok(out) => println!("peer failed (pip install plyfile numpy?): {}", String::from_utf8_lossy(&out.stderr)),
        Err(e) => println!("peer not run: {e}"),
    }
}
