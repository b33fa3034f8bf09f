//! Helpers shared by the integration tests.
//!
//! The real test files live outside the crate, in `../shared/testdata` (see its
//! README). Tests that need them call [`testdata`]: a missing folder skips the test with a
//! message on a developer machine, and fails it under CI (`CI=true`), where the data must
//! be present. `SPLAT_WEATHER_TESTDATA` may point at another copy of the folder. The ONNX
//! tests follow the same rule for the onnxruntime library ([`cogvideox::onnxruntime`]).

#![allow(dead_code)] // each test binary uses a subset

use std::path::{Component, Path, PathBuf};

pub mod baked;
pub mod cogvideox;
pub mod weather;

/// Environment variable that overrides the test-data folder.
pub const TESTDATA_ENV: &str = "SPLAT_WEATHER_TESTDATA";

/// The test-data folder: `$SPLAT_WEATHER_TESTDATA`, else `<crate>/../shared/testdata`.
pub fn testdata_root() -> PathBuf {
    match std::env::var_os(TESTDATA_ENV) {
        Some(dir) if !dir.is_empty() => PathBuf::from(dir),
        _ => Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("shared").join("testdata"),
    }
}

/// True when the tests run under CI (`CI` set to `true` or `1`, any case).
pub fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v.eq_ignore_ascii_case("true") || v == "1")
}

/// The path of a test-data file given relative to the test-data folder (`"splats/fox.ply"`),
/// or `None` — after printing why the calling test is skipped — when it is absent.
///
/// # Panics
/// When the file is absent under CI, or when `rel` is absolute or climbs out of the
/// folder with `..` (a bug in the test).
pub fn testdata(rel: &str) -> Option<PathBuf> {
    let rel_path = Path::new(rel);
    assert!(
        !rel.is_empty() && rel_path.components().all(|c| matches!(c, Component::Normal(_))),
        "testdata({rel:?}): give a plain relative path inside the test-data folder"
    );
    let path = testdata_root().join(rel_path);
    if path.is_file() {
        return Some(path);
    }
    let why = if testdata_root().is_dir() { "file not found" } else { "test-data folder not found" };
    assert!(!in_ci(), "CI=true but test data {} is missing ({why}); it is required under CI", path.display());
    eprintln!(
        "skipping: test data {} is missing ({why}); set {TESTDATA_ENV} to its folder to run this test",
        path.display()
    );
    None
}

/// The bytes of a test-data file, or `None` (skipped, as for [`testdata`]).
///
/// # Panics
/// As [`testdata`], and when the file exists but cannot be read.
pub fn testdata_bytes(rel: &str) -> Option<Vec<u8>> {
    let path = testdata(rel)?;
    match std::fs::read(&path) {
        Ok(bytes) => Some(bytes),
        Err(e) => panic!("cannot read test data {}: {e}", path.display()),
    }
}
