//! Cost of one 3×3 SVD (`svd::svd3`) of a near-identity deformation, as MPM produces.
//!
//! `cargo bench --no-default-features --bench svd`. Results go into BENCHMARKS.md by hand.

use std::time::Instant;

use bevy_splat_weather::glam::Mat3;
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::svd::svd3;

fn main() {
    let mut rng = SplitMix64::new(1);
    let fs: Vec<Mat3> = (0..100_000)
        .map(|_| Mat3::IDENTITY + 0.01 * Mat3::from_cols_array(&std::array::from_fn(|_| rng.range_f32(-1.0, 1.0))))
        .collect();
    let start = Instant::now();
    let mut checksum = 0.0;
    for _ in 0..5 {
        for f in &fs {
            checksum += svd3(*f).sigma.x;
        }
    }
    println!("svd3: {:.1} ns/call (checksum {checksum})", start.elapsed().as_secs_f64() * 1e9 / 5e5);
}
