//! Fuzzing every reader with structured mutants of real files (`FUZZING.md`).
//!
//! For each reader — INRIA PLY, compressed PLY, `.splat`, `.spz`, glTF/GLB, PLY and OBJ
//! meshes, `cameras.json`, `.weather.ron`, `.baked.ron`, `.wtraj` and the simulation
//! checkpoint — the harness feeds the regression inputs of `tests/fixtures/fuzz/<reader>/`,
//! then `FUZZ_ITERATIONS` mutants (default 1,500: the bounded run CI does) of its seeds
//! (`fuzz/seeds.rs`) and holds every input to three rules:
//!
//! - **no panic**: a reader answers `Ok` or a named error;
//! - **bounded memory**: the peak heap a parse adds is at most
//!   `ratio × input bytes + 16 MiB` ([`Target::ratio`]; the counting allocator of
//!   `benches/common/counting_alloc.rs`), so no header can make a reader allocate what the file does not hold;
//! - **bounded time**: no input takes longer than [`TIME_LIMIT`].
//!
//! A failing input is written to `$CARGO_TARGET_TMPDIR/fuzz-failures/` with its seed, to be
//! fixed and added to the regression folder. `FUZZ_SEED` picks another mutation sequence.

mod common;

#[path = "../benches/common/counting_alloc.rs"]
mod alloc;
#[path = "fuzz/mutate.rs"]
mod mutate;
#[path = "fuzz/seeds.rs"]
mod seeds;

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use bevy_splat_weather::bake::BakedEffect;
use bevy_splat_weather::effects::EffectPreset;
use bevy_splat_weather::effects::trajectory::{Checkpoint, TrajectoryReader};
use bevy_splat_weather::hash::{FNV_OFFSET, fnv1a64_update};
use bevy_splat_weather::mesh::gltf::parse_gltf;
use bevy_splat_weather::mesh::parse_obj;
use bevy_splat_weather::mesh::ply_mesh::parse_ply_mesh;
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::scene::camera::json::parse_cameras;
use bevy_splat_weather::splat::{LoadOptions, decode_bytes};

/// The longest any one input may take to be read (the dev profile, one core).
const TIME_LIMIT: Duration = Duration::from_secs(2);
/// Heap any parse may add besides `ratio × input bytes`: the readers' fixed buffers.
const SLACK: usize = 16 << 20;
/// Mutants per reader in the bounded run.
const DEFAULT_ITERATIONS: u64 = 1_500;

/// One reader under test.
struct Target {
    name: &'static str,
    /// Text format: token edits and insertions are more frequent, and the input is handed
    /// over as UTF-8 (invalid UTF-8 is a rejection, as the file loaders do).
    text: bool,
    /// Heap bound per input byte (see the module notes): what a valid file of the format
    /// expands to in memory at most (compressed formats by their decompression ratio).
    ratio: usize,
    /// Reads the input; true when it was accepted.
    read: fn(&[u8]) -> bool,
    /// Recomputes the checksums of a mutant (applied to three mutants in four), so the
    /// mutations reach the parsers behind them instead of stopping at the checksum.
    repair: Option<fn(&mut [u8])>,
}

/// `.wtraj`: every whole record's checksum, FNV-1a 64 of tag ‖ length ‖ payload.
fn repair_wtraj(b: &mut [u8]) {
    let mut at = 12;
    while at + 12 <= b.len() {
        let len = u64::from_le_bytes(b[at + 4..at + 12].try_into().expect("8 bytes"));
        let Some(end) = usize::try_from(len).ok().and_then(|l| (at + 12).checked_add(l)) else { break };
        if end + 8 > b.len() {
            break;
        }
        let sum = fnv1a64_update(FNV_OFFSET, &b[at..end]);
        b[end..end + 8].copy_from_slice(&sum.to_le_bytes());
        at = end + 8;
    }
}

/// The checkpoint: FNV-1a 64 of everything before its last 8 bytes.
fn repair_checkpoint(b: &mut [u8]) {
    if b.len() >= 8 {
        let body = b.len() - 8;
        let sum = fnv1a64_update(FNV_OFFSET, &b[..body]);
        b[body..].copy_from_slice(&sum.to_le_bytes());
    }
}

fn text(bytes: &[u8]) -> Option<&str> {
    std::str::from_utf8(bytes).ok()
}

fn read_splat(ext: &'static str) -> impl Fn(&[u8]) -> bool {
    move |b| decode_bytes(b, Some(ext), LoadOptions::default()).is_ok()
}

fn read_wtraj(b: &[u8]) -> bool {
    let Ok(mut reader) = TrajectoryReader::new(b) else { return false };
    loop {
        match reader.next_frame() {
            Ok(Some(_)) => {}
            Ok(None) => return true,
            Err(_) => return false,
        }
    }
}

const TARGETS: &[Target] = &[
    Target { name: "inria_ply", text: false, ratio: 4, read: |b| read_splat("ply")(b), repair: None },
    Target { name: "compressed_ply", text: false, ratio: 16, read: |b| read_splat("ply")(b), repair: None },
    Target { name: "dot_splat", text: false, ratio: 4, read: |b| read_splat("splat")(b), repair: None },
    Target { name: "spz", text: false, ratio: 1100, read: |b| read_splat("spz")(b), repair: None },
    Target { name: "gltf", text: false, ratio: 4, read: |b| parse_gltf(b, "fuzz.glb", None).is_ok(), repair: None },
    Target { name: "ply_mesh", text: false, ratio: 4, read: |b| parse_ply_mesh(b, "fuzz.ply").is_ok(), repair: None },
    Target {
        name: "obj",
        text: true,
        ratio: 8,
        read: |b| text(b).is_some_and(|t| parse_obj(t, "fuzz.obj").is_ok()),
        repair: None,
    },
    Target {
        name: "cameras_json",
        text: true,
        ratio: 8,
        read: |b| parse_cameras(b, Path::new("cameras.json")).is_ok(),
        repair: None,
    },
    Target {
        name: "weather_ron",
        text: true,
        ratio: 64,
        read: |b| text(b).is_some_and(|t| EffectPreset::from_ron_str(t, "fuzz.weather.ron").is_ok()),
        repair: None,
    },
    Target {
        name: "baked_ron",
        text: true,
        ratio: 16,
        read: |b| text(b).is_some_and(|t| BakedEffect::from_ron_str(t, "fuzz.baked.ron").is_ok()),
        repair: None,
    },
    Target { name: "wtraj", text: false, ratio: 64, read: read_wtraj, repair: Some(repair_wtraj) },
    Target {
        name: "checkpoint",
        text: false,
        ratio: 4,
        read: |b| Checkpoint::decode(b).is_ok(),
        repair: Some(repair_checkpoint),
    },
];

fn target(name: &str) -> &'static Target {
    TARGETS.iter().find(|t| t.name == name).expect("a target")
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// What one input did.
struct Outcome {
    accepted: bool,
    peak: usize,
    time: Duration,
}

/// Reads `input` with `t`, catching a panic (returned as its message).
fn one(t: &Target, input: &[u8]) -> Result<Outcome, String> {
    let started = Instant::now();
    let (result, peak) = alloc::peak_during(|| catch_unwind(AssertUnwindSafe(|| (t.read)(input))));
    let time = started.elapsed();
    let accepted = result.map_err(|p| {
        p.downcast_ref::<&str>()
            .map(|s| (*s).to_owned())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_default()
    })?;
    Ok(Outcome { accepted, peak, time })
}

fn regressions(name: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fuzz").join(name);
    let Ok(entries) = std::fs::read_dir(&dir) else { return Vec::new() };
    let mut files: Vec<PathBuf> = entries.map(|e| e.expect("entry").path()).collect();
    files.sort();
    files.into_iter().map(|p| (p.clone(), std::fs::read(&p).expect("read a regression input"))).collect()
}

fn fuzz(name: &str, seeds: fn() -> seeds::Seeds) {
    // One reader at a time, its seeds built under the lock too: the counters are global.
    let _one_at_a_time = alloc::serial();
    let Some(seeds) = seeds() else { return };
    let t = target(name);
    let iterations = env_u64("FUZZ_ITERATIONS", DEFAULT_ITERATIONS);
    let seed = env_u64("FUZZ_SEED", 0) ^ bevy_splat_weather::hash::fnv1a64(name.as_bytes());
    let mut rng = SplitMix64::new(seed);
    let failures_dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fuzz-failures");
    let mut failures = Vec::new();
    let (mut accepted, mut worst_ratio, mut slowest, mut peak_max) = (0u64, 0.0f64, Duration::ZERO, 0usize);
    let started = Instant::now();
    // Silence the panic messages of the inputs (each is reported below).
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let inputs = regressions(name).into_iter().map(|(p, b)| (p.display().to_string(), b));
    let mutants = (0..iterations).map(|i| {
        let mut m = mutate::mutant(&seeds, &mut rng, t.text);
        if let Some(repair) = t.repair
            && !rng.next_u64().is_multiple_of(4)
        {
            repair(&mut m);
        }
        (format!("mutant {i}"), m)
    });
    for (label, input) in seeds.iter().map(|s| ("seed".to_owned(), s.clone())).chain(inputs).chain(mutants) {
        let problem = match one(t, &input) {
            Err(panic) => Some(format!("panicked: {panic}")),
            Ok(o) => {
                accepted += u64::from(o.accepted);
                slowest = slowest.max(o.time);
                peak_max = peak_max.max(o.peak);
                if input.len() >= 4096 {
                    worst_ratio = worst_ratio.max(o.peak as f64 / input.len() as f64);
                }
                let bound = t.ratio * input.len() + SLACK;
                if o.peak > bound {
                    Some(format!("allocated {} bytes for {} input bytes (bound {bound})", o.peak, input.len()))
                } else if o.time > TIME_LIMIT {
                    Some(format!("took {:?} (limit {TIME_LIMIT:?})", o.time))
                } else {
                    None
                }
            }
        };
        if let Some(problem) = problem {
            std::fs::create_dir_all(&failures_dir).expect("failures folder");
            let file = failures_dir.join(format!("{name}-{seed:016x}-{}.bin", failures.len()));
            std::fs::write(&file, &input).expect("write the failing input");
            failures.push(format!("{label}: {problem} (input saved as {})", file.display()));
        }
    }
    std::panic::set_hook(hook);
    let total = iterations + seeds.len() as u64;
    eprintln!(
        "fuzz {name}: {total} inputs in {:.1} s, {accepted} accepted, peak heap {:.2} MiB (at most {worst_ratio:.1}× the bytes of an input of 4 KiB or more), slowest {:.2} ms",
        started.elapsed().as_secs_f64(),
        peak_max as f64 / (1 << 20) as f64,
        slowest.as_secs_f64() * 1e3
    );
    assert!(accepted > 0, "{name}: not even the seeds were accepted");
    assert!(failures.is_empty(), "{name}: {} failing inputs:\n{}", failures.len(), failures.join("\n"));
}

#[test]
fn inria_ply() {
    fuzz("inria_ply", seeds::inria_ply);
}

#[test]
fn compressed_ply() {
    fuzz("compressed_ply", seeds::compressed_ply);
}

#[test]
fn dot_splat() {
    fuzz("dot_splat", seeds::dot_splat);
}

#[test]
fn spz() {
    fuzz("spz", seeds::spz);
}

#[test]
fn gltf() {
    fuzz("gltf", seeds::gltf);
}

#[test]
fn ply_mesh() {
    fuzz("ply_mesh", seeds::ply_mesh);
}

#[test]
fn obj() {
    fuzz("obj", seeds::obj);
}

#[test]
fn cameras_json() {
    fuzz("cameras_json", seeds::cameras_json);
}

#[test]
fn weather_ron() {
    fuzz("weather_ron", seeds::weather_ron);
}

#[test]
fn baked_ron() {
    fuzz("baked_ron", seeds::baked_ron);
}

#[test]
fn wtraj() {
    fuzz("wtraj", seeds::wtraj);
}

#[test]
fn checkpoint() {
    fuzz("checkpoint", seeds::checkpoint);
}
