//! The committed tiny CogVideoX export (`tests/fixtures/cogvideox_tiny`, written by
//! `tools/export_cogvideox.py --tiny`) and its references: paths, a scratch copy to corrupt,
//! the closed-form inputs, the reference arrays, and the onnxruntime library check.

use std::path::{Path, PathBuf};

use bevy_splat_weather::bake::sds::npy::{NpyData, read_npy};
use serde_json::Value;

/// The fixture folder (never modified: tests corrupt a [`scratch_copy`]).
pub fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/cogvideox_tiny")
}

/// A copy of the fixture in a fresh temporary folder: (guard, the copy).
pub fn scratch_copy() -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dst = tmp.path().join("export");
    copy_dir(&fixture(), &dst);
    (tmp, dst)
}

fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).expect("mkdir");
    for entry in std::fs::read_dir(src).expect("read fixture") {
        let entry = entry.expect("entry");
        let to = dst.join(entry.file_name());
        if entry.path().is_dir() {
            copy_dir(&entry.path(), &to);
        } else {
            std::fs::copy(entry.path(), &to).expect("copy");
        }
    }
}

/// `x.flat[i] = offset + scale·sin(a·i + b)` in f64, cast to f32 (the references' inputs).
pub fn closed_form(n: usize, offset: f64, scale: f64, a: f64, b: f64) -> Vec<f32> {
    (0..n).map(|i| (offset + scale * (a * i as f64 + b).sin()) as f32).collect()
}

/// The reference manifest.
pub struct Reference {
    /// Its JSON.
    pub json: Value,
    /// Its folder.
    pub dir: PathBuf,
}

impl Reference {
    /// Reads `reference/manifest.json` of the fixture.
    pub fn load() -> Self {
        let dir = fixture().join("reference");
        let text = std::fs::read_to_string(dir.join("manifest.json")).expect("reference manifest");
        Self { json: serde_json::from_str(&text).expect("json"), dir }
    }

    /// A closed-form input given by its spec object (offset, scale, a, b, shape).
    pub fn closed(spec: &Value) -> Vec<f32> {
        let f = |k: &str| spec[k].as_f64().expect("closed-form parameter");
        let n: usize =
            spec["shape"].as_array().expect("shape").iter().map(|d| d.as_u64().expect("dim") as usize).product();
        closed_form(n, f("offset"), f("scale"), f("a"), f("b"))
    }

    /// The closed-form input `inputs.<name>`.
    pub fn input(&self, name: &str) -> Vec<f32> {
        Self::closed(&self.json["inputs"][name])
    }

    /// A reference array by its `arrays` key, as f32, with its max_abs and flat stride.
    pub fn array(&self, key: &str) -> (Vec<f32>, f64, usize) {
        let entry = &self.json["arrays"][key];
        let file = entry["file"].as_str().unwrap_or_else(|| panic!("no array {key}"));
        let a = read_npy(&self.dir.join(file)).expect("reference npy");
        let NpyData::F32(v) = a.data else { panic!("{file}: not f32") };
        let stride = entry["subsample"]["flat_stride"].as_u64().unwrap_or(1) as usize;
        (v, entry["max_abs"].as_f64().expect("max_abs"), stride)
    }

    /// The case of timestep `t`.
    pub fn case(&self, t: u32) -> &Value {
        self.json["cases"].as_array().expect("cases").iter().find(|c| c["t"] == t).expect("case")
    }

    /// An array of the case of timestep `t` by its role (`g_mean`, `v_pos`, …).
    pub fn case_array(&self, t: u32, role: &str) -> (Vec<f32>, f64, usize) {
        let key = self.case(t)["arrays"][role].as_str().expect("case array").to_owned();
        self.array(&key)
    }

    /// A scalar of the case of timestep `t`.
    pub fn scalar(&self, t: u32, name: &str) -> f64 {
        self.case(t)[name].as_f64().unwrap_or_else(|| panic!("no {name}"))
    }
}

/// max |a_i − b_i| over `b` (of any length), with `a` read at stride `stride`.
pub fn max_diff<A: Copy + Into<f64>, B: Copy + Into<f64>>(a: &[A], b: &[B], stride: usize) -> f64 {
    assert!(a.len().div_ceil(stride) >= b.len(), "{} values at stride {stride} vs {}", a.len(), b.len());
    b.iter().enumerate().map(|(j, &v)| (a[j * stride].into() - v.into()).abs()).fold(0.0, f64::max)
}

/// Whether the onnxruntime library can be found; otherwise prints why the calling test is
/// skipped and returns `false` (and panics under CI, where `.ci/run` installs it).
#[cfg(feature = "onnx")]
pub fn onnxruntime() -> bool {
    match bevy_splat_weather::bake::sds::find_onnxruntime() {
        Ok(_) => true,
        Err(e) => {
            assert!(!super::in_ci(), "CI=true but the onnxruntime library is missing: {e}");
            eprintln!("skipping: {e}");
            false
        }
    }
}
