//! Resumable runs: a run interrupted after a checkpoint and resumed writes the same bytes as
//! an uninterrupted run; a checkpoint of another run, a damaged checkpoint or a partial file
//! shorter than its checkpoint is refused by name; and a disk that fills up or a folder that
//! cannot be written gives an error and leaves no partial output at the destination.

mod common;

use std::io::Write;
use std::path::Path;

use bevy_splat_weather::effects::EffectPreset;
use bevy_splat_weather::effects::simulation::WeatherSimulation;
use bevy_splat_weather::effects::trajectory::checkpoint::{checkpoint_path, partial_path};
use bevy_splat_weather::effects::trajectory::{
    Checkpoint, Location, TrajectoryError, TrajectoryErrorKind as Kind, TrajectoryFileWriter, TrajectoryHeader,
    TrajectoryReader, TrajectoryWriter,
};
use common::weather::{block_simulation, small};

/// What the header does not hold (the caller's inputs key): any fixed number here.
const INPUTS: u64 = 0x5eed;

fn new_sim(preset: &EffectPreset, seed: u64) -> WeatherSimulation {
    block_simulation(preset, seed)
}

fn header(preset: &EffectPreset, seed: u64) -> TrajectoryHeader {
    common::weather::block_header(preset, preset.frames, seed)
}

/// Simulates `sim` from its current frame to `until`, checkpointing every `every` frames.
fn run(sim: &mut WeatherSimulation, writer: &mut TrajectoryFileWriter, until: u32, every: u32) {
    while sim.frame_index() < until {
        writer.write_frame(&sim.step().expect("step").record).expect("write");
        if sim.frame_index().is_multiple_of(every) {
            writer.checkpoint(sim).expect("checkpoint");
        }
    }
}

fn preset(name: &str, frames: u32) -> EffectPreset {
    let mut p = small(name, 40);
    p.frames = frames;
    p
}

/// The interrupted-and-resumed run of `name` against an uninterrupted one (and against a
/// run without checkpoints, which checkpointing must not change).
fn resume_is_identical(name: &str) {
    let (frames, seed, every) = (40, 7, 5);
    let p = preset(name, frames);
    let dir = tempfile::tempdir().expect("temp dir");

    let plain = dir.path().join("plain.wtraj");
    let mut sim = new_sim(&p, seed);
    let mut w = TrajectoryFileWriter::create(&plain, &header(&p, seed)).expect("create");
    for _ in 0..frames {
        w.write_frame(&sim.step().expect("step").record).expect("write");
    }
    w.finish().expect("finish");

    let whole = dir.path().join("whole.wtraj");
    let mut sim = new_sim(&p, seed);
    let mut w = TrajectoryFileWriter::create_resumable(&whole, &header(&p, seed), INPUTS).expect("create");
    run(&mut sim, &mut w, frames, every);
    w.finish().expect("finish");
    assert!(!checkpoint_path(&whole).exists() && !partial_path(&whole).exists(), "finish cleans up");

    // Killed at frame 27: the checkpoint is at frame 25, two frames after it are on disk.
    let out = dir.path().join("resumed.wtraj");
    let mut sim = new_sim(&p, seed);
    let mut w = TrajectoryFileWriter::create_resumable(&out, &header(&p, seed), INPUTS).expect("create");
    run(&mut sim, &mut w, 27, every);
    drop(w);
    let at = Checkpoint::read(&checkpoint_path(&out)).expect("the checkpoint");
    assert!(at.state.totals.collided > 0, "{name}: particles landed before the checkpoint (static mass, grids)");
    drop(sim);
    assert!(!out.exists(), "no file at the destination before the run finishes");
    let mut sim = new_sim(&p, seed);
    let mut w = TrajectoryFileWriter::resume(&out, &header(&p, seed), INPUTS, &mut sim).expect("resume");
    assert_eq!((sim.frame_index(), w.frames_written()), (25, 25));
    run(&mut sim, &mut w, frames, every);
    w.finish().expect("finish");

    let (a, b, c) = (read(&plain), read(&whole), read(&out));
    assert!(a.len() > 1000, "{name}: the run wrote something ({} bytes)", a.len());
    assert!(a == b, "{name}: checkpointing changed the trajectory");
    assert!(a == c, "{name}: the resumed trajectory differs from the uninterrupted one");
    let mut reader = TrajectoryReader::open(&out).expect("open");
    let mut n = 0;
    while reader.next_frame().expect("frame").is_some() {
        n += 1;
    }
    assert_eq!(n, frames);
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).expect("read")
}

/// The GPU backend resumes too: the state is restored on the CPU and uploaded after. Both
/// runs use the same fixed-point P2G, whose integer sums do not depend on the order; the
/// rain's wetness, deposited on the GPU, is read back into the checkpoint and uploaded again.
#[cfg(feature = "gpu")]
#[test]
fn a_resumed_gpu_run_is_byte_identical_to_an_uninterrupted_one() {
    use bevy_splat_weather::sim::gpu::GpuContext;
    let ctx = match GpuContext::headless() {
        Ok(c) => std::sync::Arc::new(c),
        Err(e) => {
            assert!(!common::in_ci(), "CI=true but {e}");
            eprintln!("skipping: no GPU adapter ({e})");
            return;
        }
    };
    for name in ["snowfall", "rainfall"] {
        let (frames, seed, every) = (60, 3, 10);
        let p = preset(name, frames);
        let dir = tempfile::tempdir().expect("temp dir");
        let go = |out: &Path, until: u32, resume: bool| {
            let mut sim = new_sim(&p, seed);
            let mut w = if resume {
                TrajectoryFileWriter::resume(out, &header(&p, seed), INPUTS, &mut sim).expect("resume")
            } else {
                TrajectoryFileWriter::create_resumable(out, &header(&p, seed), INPUTS).expect("create")
            };
            sim.use_gpu(ctx.clone()).expect("gpu");
            run(&mut sim, &mut w, until, every);
            if until == frames {
                w.finish().expect("finish");
            }
        };
        let (whole, killed) = (dir.path().join("whole.wtraj"), dir.path().join("killed.wtraj"));
        go(&whole, frames, false);
        go(&killed, 47, false);
        let at = Checkpoint::read(&checkpoint_path(&killed)).expect("the checkpoint");
        if name == "rainfall" {
            let wet = at.state.surface.as_ref().map_or(0.0, |s| s.values.iter().map(|&v| f64::from(v)).sum::<f64>());
            assert!(at.state.totals.collided > 0 && wet > 0.0, "the checkpoint holds the GPU's wetness: {wet}");
        }
        go(&killed, frames, true);
        assert!(read(&whole) == read(&killed), "{name}: the resumed GPU trajectory differs");
    }
}

#[test]
fn a_resumed_snowfall_is_byte_identical_to_an_uninterrupted_one() {
    resume_is_identical("snowfall");
}

#[test]
fn a_resumed_rainfall_with_its_wetness_grid_is_byte_identical() {
    resume_is_identical("rainfall");
}

/// A run of 8 frames with a checkpoint at 4, left unfinished.
fn interrupted(dir: &Path, p: &EffectPreset, seed: u64) -> std::path::PathBuf {
    let out = dir.join("run.wtraj");
    let mut sim = new_sim(p, seed);
    let mut w = TrajectoryFileWriter::create_resumable(&out, &header(p, seed), INPUTS).expect("create");
    run(&mut sim, &mut w, 6, 4);
    out
}

fn refused(result: Result<TrajectoryFileWriter, TrajectoryError>) -> TrajectoryError {
    match result {
        Ok(_) => panic!("the resume was accepted"),
        Err(e) => e,
    }
}

#[test]
fn a_checkpoint_of_another_run_is_refused() {
    let p = preset("snowfall", 8);
    let dir = tempfile::tempdir().expect("temp dir");
    let out = interrupted(dir.path(), &p, 1);
    let other_seed = refused(TrajectoryFileWriter::resume(&out, &header(&p, 2), INPUTS, &mut new_sim(&p, 2)));
    assert_eq!((other_seed.location, other_seed.field), (Location::Checkpoint, "run_key"));
    assert!(other_seed.to_string().contains("another run"), "{other_seed}");
    let other_inputs = refused(TrajectoryFileWriter::resume(&out, &header(&p, 1), INPUTS + 1, &mut new_sim(&p, 1)));
    assert_eq!(other_inputs.field, "run_key");
    // Still resumable with the right inputs.
    TrajectoryFileWriter::resume(&out, &header(&p, 1), INPUTS, &mut new_sim(&p, 1)).expect("resume");
}

#[test]
fn a_damaged_checkpoint_or_a_short_partial_file_is_refused_by_name() {
    let p = preset("snowfall", 8);
    let dir = tempfile::tempdir().expect("temp dir");
    let out = interrupted(dir.path(), &p, 1);
    let at = checkpoint_path(&out);
    let good = read(&at);
    let checkpoint = Checkpoint::decode(&good).expect("decode");
    assert_eq!((checkpoint.frames, checkpoint.state.frame_index), (4, 4));

    let mut flipped = good.clone();
    flipped[good.len() / 2] ^= 0x10;
    std::fs::write(&at, &flipped).expect("write");
    let e = refused(TrajectoryFileWriter::resume(&out, &header(&p, 1), INPUTS, &mut new_sim(&p, 1)));
    assert!(matches!(e.kind, Kind::ChecksumMismatch { .. }), "{e}");
    assert!(e.to_string().contains("run.wtraj.checkpoint"), "names the file: {e}");
    for cut in [0, 9, 30, good.len() / 3, good.len() - 1] {
        assert!(Checkpoint::decode(&good[..cut]).is_err(), "a checkpoint cut at {cut} bytes decodes");
    }
    // A lying count under a valid checksum: rebuilt with the particle count set absurdly high.
    let mut lying = good[..good.len() - 8].to_vec();
    let count_at = 8 + 4 + 8 + 8 + 8 + 4 + coder_bytes(&good);
    lying[count_at..count_at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    let sum = bevy_splat_weather::hash::fnv1a64(&lying);
    lying.extend_from_slice(&sum.to_le_bytes());
    let e = Checkpoint::decode(&lying).expect_err("a count past the end decodes");
    assert!(matches!(e.kind, Kind::CountMismatch { .. }) && e.field == "x", "{e}");

    std::fs::write(&at, &good).expect("write");
    let partial = partial_path(&out);
    let bytes = read(&partial);
    std::fs::write(&partial, &bytes[..(checkpoint.trajectory_bytes as usize) - 1]).expect("truncate");
    let e = refused(TrajectoryFileWriter::resume(&out, &header(&p, 1), INPUTS, &mut new_sim(&p, 1)));
    assert!(matches!(e.kind, Kind::Truncated { .. }) && e.to_string().contains("run.wtraj.partial"), "{e}");
    std::fs::remove_file(&at).expect("remove");
    let e = refused(TrajectoryFileWriter::resume(&out, &header(&p, 1), INPUTS, &mut new_sim(&p, 1)));
    assert!(matches!(e.kind, Kind::Io(_)) && e.to_string().contains("run.wtraj.checkpoint"), "{e}");
}

/// Bytes of the version-3 coder state at the start of a checkpoint's payload (after the
/// fixed fields): f64 time, u32 n, n × 28 bytes.
fn coder_bytes(file: &[u8]) -> usize {
    let at = 8 + 4 + 8 + 8 + 8 + 4 + 8;
    let n = u32::from_le_bytes(file[at..at + 4].try_into().expect("4 bytes")) as usize;
    8 + 4 + n * 28
}

/// A writer that accepts `room` bytes, then fails as a full disk does.
struct FullDisk {
    room: usize,
}

impl Write for FullDisk {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.room == 0 {
            return Err(std::io::Error::from_raw_os_error(28)); // ENOSPC
        }
        let n = buf.len().min(self.room);
        self.room -= n;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[test]
fn a_full_disk_stops_the_writer_with_an_error_naming_the_frame() {
    let p = preset("snowfall", 12);
    let mut sim = new_sim(&p, 3);
    let mut w = TrajectoryWriter::new(FullDisk { room: 4_000 }, &header(&p, 3)).expect("the header fits");
    let mut failed = None;
    for f in 0..12 {
        if let Err(e) = w.write_frame(&sim.step().expect("step").record) {
            failed = Some((f, e));
            break;
        }
    }
    let (f, e) = failed.expect("4 kB cannot hold 12 frames");
    assert!(matches!(e.kind, Kind::Io(_)) && e.location == Location::Frame(f), "{e}");
    let again = w.write_frame(&sim.step().expect("step").record).expect_err("stopped");
    assert!(matches!(again.kind, Kind::Stopped));
}

/// A tmpfs of `size` mounted at a fresh folder (root only; `None` where mounting is not
/// allowed). Unmounted on drop.
struct Tmpfs(tempfile::TempDir);

impl Tmpfs {
    fn mount(options: &str) -> Option<Self> {
        let dir = tempfile::tempdir().ok()?;
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", options, "tmpfs"])
            .arg(dir.path())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then_some(Self(dir))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(self.0.path()).status();
    }
}

fn entries(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .expect("list")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

#[test]
fn a_file_writer_on_a_full_disk_leaves_the_destination_untouched() {
    let Some(fs) = Tmpfs::mount("size=64k") else {
        eprintln!("skipped: cannot mount a tmpfs here (needs root); the in-memory full-disk test still runs");
        return;
    };
    let dir = fs.0.path();
    let out = dir.join("run.wtraj");
    std::fs::write(&out, b"an older run").expect("existing file");
    let p = preset("snowfall", 200);
    let mut sim = new_sim(&p, 5);
    let mut w = TrajectoryFileWriter::create(&out, &header(&p, 5)).expect("create");
    let error = (0..200).find_map(|_| w.write_frame(&sim.step().expect("step").record).err());
    let error = error.or_else(|| w.finish().err()).expect("64 kB cannot hold 200 frames");
    assert!(matches!(error.kind, Kind::Io(_)) && error.to_string().contains("run.wtraj"), "{error}");
    assert_eq!(read(&out), b"an older run", "the existing file is untouched");
    assert_eq!(entries(dir), ["run.wtraj"], "no temporary file is left behind");
}

#[test]
fn a_read_only_folder_is_refused_before_anything_is_simulated() {
    let Some(fs) = Tmpfs::mount("ro,size=64k") else {
        eprintln!("skipped: cannot mount a read-only tmpfs here (needs root)");
        return;
    };
    let p = preset("snowfall", 4);
    let out = fs.0.path().join("run.wtraj");
    let e = TrajectoryFileWriter::create(&out, &header(&p, 1)).expect_err("a read-only folder");
    assert!(matches!(e.kind, Kind::Io(_)) && e.to_string().contains("run.wtraj"), "{e}");
    let e = TrajectoryFileWriter::create_resumable(&out, &header(&p, 1), INPUTS).expect_err("a read-only folder");
    assert!(matches!(e.kind, Kind::Io(_)) && e.to_string().contains("run.wtraj.partial"), "{e}");
}
