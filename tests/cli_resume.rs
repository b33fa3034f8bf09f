//! `splat-weather simulate` survives interruption: a run killed with SIGKILL at a random
//! moment after its first checkpoint continues with `--resume` to a file byte-identical to an
//! uninterrupted run's; a resume of another run is refused; an existing output is replaced
//! atomically; an output folder that cannot be written is an error before any frame.
#![cfg(all(feature = "cli", unix))]

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use bevy_splat_weather::rng::SplitMix64;

const BIN: &str = env!("CARGO_BIN_EXE_splat-weather");

fn simulate(out: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(BIN);
    c.args(["simulate", "--frames", "80", "--checkpoint-every", "10", "--seed", "4", "--out"]).arg(out).args(extra);
    c
}

fn run_ok(mut c: Command) -> String {
    let out = c.output().expect("run splat-weather");
    let text = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "splat-weather failed:\n{text}");
    text
}

fn run_fails(mut c: Command) -> String {
    let out = c.output().expect("run splat-weather");
    assert!(!out.status.success(), "splat-weather succeeded");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn sibling(out: &Path, suffix: &str) -> std::path::PathBuf {
    out.with_file_name(format!("{}.{suffix}", out.file_name().expect("name").to_string_lossy()))
}

#[test]
fn a_run_killed_at_a_random_frame_resumes_to_an_identical_file() {
    let dir = tempfile::tempdir().expect("temp dir");
    let whole = dir.path().join("whole.wtraj");
    run_ok(simulate(&whole, &[]));

    let out = dir.path().join("killed.wtraj");
    let mut child = simulate(&out, &[]).stdout(Stdio::null()).stderr(Stdio::null()).spawn().expect("spawn");
    let checkpoint = sibling(&out, "checkpoint");
    let started = Instant::now();
    while !checkpoint.exists() {
        assert!(child.try_wait().expect("poll").is_none(), "the run ended before its first checkpoint");
        assert!(started.elapsed() < Duration::from_secs(120), "no checkpoint after 2 minutes");
        std::thread::sleep(Duration::from_millis(5));
    }
    // A random moment after the first checkpoint, printed so a failure can be replayed.
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
    let delay = SplitMix64::new(u64::from(nanos)).next_u64() % 1_500;
    eprintln!("killing the run {delay} ms after its first checkpoint");
    std::thread::sleep(Duration::from_millis(delay));
    assert!(child.try_wait().expect("poll").is_none(), "the run finished before the kill: make it longer");
    child.kill().expect("SIGKILL");
    child.wait().expect("reap");
    assert!(!out.exists(), "a killed run leaves nothing at the destination");
    assert!(sibling(&out, "partial").exists() && checkpoint.exists(), "the partial file and checkpoint stay");

    let text = run_ok(simulate(&out, &["--resume"]));
    assert!(text.contains("resumed:  at frame"), "{text}");
    let (a, b) = (std::fs::read(&whole).expect("read"), std::fs::read(&out).expect("read"));
    assert!(a.len() > 10_000, "the run wrote frames ({} bytes)", a.len());
    assert!(a == b, "the resumed file differs from the uninterrupted run's ({} vs {} bytes)", b.len(), a.len());
    assert!(!sibling(&out, "partial").exists() && !checkpoint.exists(), "a finished run cleans up");
}

#[test]
fn a_resume_of_another_run_or_of_nothing_is_refused() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("run.wtraj");
    let err = run_fails(simulate(&out, &["--resume"]));
    assert!(err.contains("run.wtraj.checkpoint"), "names the missing checkpoint: {err}");
    // A checkpoint of seed 4, resumed as seed 5: leave one behind by killing after it.
    let mut child = simulate(&out, &[]).stdout(Stdio::null()).stderr(Stdio::null()).spawn().expect("spawn");
    let checkpoint = sibling(&out, "checkpoint");
    let started = Instant::now();
    while !checkpoint.exists() && started.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().expect("SIGKILL");
    child.wait().expect("reap");
    let mut other = Command::new(BIN);
    other.args(["simulate", "--frames", "80", "--seed", "5", "--resume", "--out"]).arg(&out);
    let err = run_fails(other);
    assert!(err.contains("another run") && err.contains("run_key"), "{err}");
}

#[test]
fn an_existing_output_is_replaced_whole_and_an_unwritable_folder_is_an_error() {
    let dir = tempfile::tempdir().expect("temp dir");
    for every in ["0", "10"] {
        let out = dir.path().join(format!("run{every}.wtraj"));
        std::fs::write(&out, b"an older file").expect("write");
        let mut c = Command::new(BIN);
        c.args(["simulate", "--frames", "12", "--checkpoint-every", every, "--out"]).arg(&out);
        run_ok(c);
        let mut stats = Command::new(BIN);
        stats.arg("sim-stats").arg(&out);
        assert!(run_ok(stats).contains("totals: 12 frames"), "checkpoint-every {every}: a whole new trajectory");
    }
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .expect("list")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into())
        .collect();
    assert_eq!(names.len(), 2, "nothing but the two trajectories is left: {names:?}");

    // /proc takes no new files, even from root.
    for every in ["0", "10"] {
        let mut c = Command::new(BIN);
        c.args(["simulate", "--frames", "2", "--checkpoint-every", every, "--out", "/proc/run.wtraj"]);
        let err = run_fails(c);
        assert!(err.contains("/proc/run.wtraj") && !err.contains("simulated"), "{err}");
    }
}
