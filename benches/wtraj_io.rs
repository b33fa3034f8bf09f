//! `.wtraj` size and read time, version 3 (compact particles) against version 2 (raw f32), on
//! a trajectory `splat-weather simulate` wrote.
//!
//! `BSW_WTRAJ=run.wtraj cargo bench --no-default-features --bench wtraj_io`: the file is
//! rewritten as version 2 beside itself (same frames, as read), then each file is read end to
//! end three times; sizes and the median read times are printed. Without `BSW_WTRAJ` it
//! prints how to run it and exits. Results go into BENCHMARKS.md by hand.

use std::path::PathBuf;
use std::time::Instant;

use bevy_splat_weather::effects::trajectory::{TrajectoryReader, TrajectoryWriter};

fn read_all(path: &std::path::Path) -> (f64, u64, u32) {
    let t = Instant::now();
    let mut reader = TrajectoryReader::open(path).expect("open");
    let version = reader.version();
    let mut particles = 0u64;
    while let Some(frame) = reader.next_frame().expect("frame") {
        particles += frame.ids.len() as u64;
    }
    (t.elapsed().as_secs_f64(), particles, version)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let Some(v3) = std::env::var_os("BSW_WTRAJ").map(PathBuf::from) else {
        println!("wtraj_io: set BSW_WTRAJ to a .wtraj file (e.g. from `splat-weather simulate`)");
        return;
    };
    let v2 = v3.with_extension("v2.wtraj");
    {
        let mut reader = TrajectoryReader::open(&v3).expect("open");
        let file = std::fs::File::create(&v2).expect("create");
        let mut writer =
            TrajectoryWriter::with_version(std::io::BufWriter::new(file), reader.header(), 2).expect("writer");
        while let Some(frame) = reader.next_frame().expect("frame") {
            writer.write_frame(&frame).expect("write");
        }
        writer.finish().expect("finish");
    }
    println!("{:>8} {:>12} {:>14} {:>14} {:>12}", "version", "MB", "B / particle", "read s (med)", "particles");
    for path in [&v2, &v3] {
        let bytes = std::fs::metadata(path).expect("size").len();
        let runs: Vec<(f64, u64, u32)> = (0..3).map(|_| read_all(path)).collect();
        let (particles, version) = (runs[0].1, runs[0].2);
        let secs = median(runs.iter().map(|r| r.0).collect());
        println!(
            "{version:>8} {:>12.1} {:>14.2} {secs:>14.2} {particles:>12}",
            bytes as f64 / 1e6,
            bytes as f64 / particles.max(1) as f64
        );
    }
    std::fs::remove_file(&v2).expect("remove the version-2 copy");
}
