//! Finding and loading the onnxruntime library, once per process.
//!
//! The `ort` crate is built with `load-dynamic`: nothing is linked or downloaded at build
//! time, and the library is the one of the PyPI wheel `onnxruntime==1.31.1`
//! (`onnxruntime/capi/libonnxruntime.so.1.31.1`; `api-31` needs ≥ 1.31). [`find_onnxruntime`]
//! looks, in order, at:
//!
//! 1. `ORT_DYLIB_PATH` (the full file name: the wheel has no plain `libonnxruntime.so`);
//! 2. the `onnxruntime` package of `python3` (then `python`) on the `PATH`, i.e. of an active
//!    virtual environment: `<package>/capi/libonnxruntime.so*`.
//!
//! [`runtime`] loads it and creates the process's one ONNX Runtime environment (`ort` allows
//! a single environment per process, and a library once loaded stays loaded), so a failed
//! load is also remembered for the process. Sessions run on the CPU execution provider, and on
//! CUDA when the loaded build has it (the `onnxruntime-gpu` wheel): the CUDA provider is
//! registered, and if that or the session fails the session is made again on the CPU with a
//! note saying why. Intra-op spinning is off: the bake's rasteriser (rayon) runs between the
//! graph calls, and spinning ONNX threads would take its cores.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::environment::Environment;
use ort::ep::ExecutionProvider as _;
use ort::session::Session;

use super::VideoSdsError;

/// The environment variable naming the library file.
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";
/// The onnxruntime release the build is made for (`ort` 2.0.0-rc.15 with `api-31`).
pub const ONNXRUNTIME_VERSION: &str = "1.31.1";

/// Where a session runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExecutionProvider {
    /// ONNX Runtime's CPU provider.
    Cpu,
    /// The CUDA provider.
    Cuda,
}

impl std::fmt::Display for ExecutionProvider {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ExecutionProvider::Cpu => "CPU",
            ExecutionProvider::Cuda => "CUDA",
        })
    }
}

/// How sessions are made.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RuntimeOptions {
    /// Intra-op threads per session; 0: all cores.
    pub threads: usize,
    /// Try the CUDA provider when the library has it.
    pub cuda: bool,
}

impl Default for RuntimeOptions {
    fn default() -> Self {
        Self { threads: 0, cuda: true }
    }
}

impl RuntimeOptions {
    /// The thread count to use (0 resolved to the cores available).
    pub fn resolved_threads(&self) -> usize {
        if self.threads > 0 { self.threads } else { std::thread::available_parallelism().map_or(1, |n| n.get()) }
    }
}

/// The loaded library and the process's environment.
pub struct OrtRuntime {
    /// The library file.
    pub library: PathBuf,
    /// Its version, when the file name or build info tells.
    pub version: String,
    /// Whether the build has the CUDA provider.
    pub cuda_available: bool,
    env: Environment,
}

impl std::fmt::Debug for OrtRuntime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OrtRuntime")
            .field("library", &self.library)
            .field("version", &self.version)
            .field("cuda_available", &self.cuda_available)
            .finish_non_exhaustive()
    }
}

fn install_hint() -> String {
    format!(
        "install the onnxruntime wheel and point {ORT_DYLIB_ENV} at its library: \
         `python3 -m venv ~/.venvs/ort && ~/.venvs/ort/bin/pip install onnxruntime=={ONNXRUNTIME_VERSION}`, then \
         `export {ORT_DYLIB_ENV}=$(echo ~/.venvs/ort/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.{ONNXRUNTIME_VERSION})` \
         (onnxruntime-gpu=={ONNXRUNTIME_VERSION} instead for CUDA)"
    )
}

/// Whether a file name is the main onnxruntime library (not a provider plug-in).
fn is_library_name(name: &str) -> bool {
    name.starts_with("libonnxruntime.so")
        || (name.starts_with("libonnxruntime.") && name.ends_with(".dylib"))
        || name == "onnxruntime.dll"
}

/// The onnxruntime library to load (see the module notes); `Err` says how to install one.
pub fn find_onnxruntime() -> Result<PathBuf, VideoSdsError> {
    if let Some(value) = std::env::var_os(ORT_DYLIB_ENV).filter(|v| !v.is_empty()) {
        let path = PathBuf::from(value);
        if path.is_file() {
            return Ok(path);
        }
        return Err(VideoSdsError::Runtime(format!(
            "{ORT_DYLIB_ENV}={}: no such file (it must name the library file itself, e.g. \
             …/onnxruntime/capi/libonnxruntime.so.{ONNXRUNTIME_VERSION}); {}",
            path.display(),
            install_hint()
        )));
    }
    let probe = "import onnxruntime, os; print(os.path.dirname(onnxruntime.__file__))";
    for python in ["python3", "python"] {
        let Ok(out) = std::process::Command::new(python).args(["-c", probe]).output() else { continue };
        if !out.status.success() {
            continue;
        }
        let package = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
        if let Some(lib) = library_in(&package.join("capi")) {
            return Ok(lib);
        }
    }
    Err(VideoSdsError::Runtime(format!(
        "the onnxruntime library was not found ({ORT_DYLIB_ENV} is not set, and no python3 on the PATH has the \
         onnxruntime package); {}",
        install_hint()
    )))
}

/// The library file in a wheel's `capi/` folder (the versioned name when there are several).
fn library_in(dir: &Path) -> Option<PathBuf> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| is_library_name(n))
        .collect();
    names.sort_by_key(|n| std::cmp::Reverse(n.len()));
    names.first().map(|n| dir.join(n))
}

static RUNTIME: OnceLock<Result<OrtRuntime, String>> = OnceLock::new();

/// The process's runtime: the library found by [`find_onnxruntime`], loaded on first use.
pub fn runtime() -> Result<&'static OrtRuntime, VideoSdsError> {
    RUNTIME.get_or_init(|| load().map_err(|e| e.to_string())).as_ref().map_err(|e| VideoSdsError::Runtime(e.clone()))
}

fn load() -> Result<OrtRuntime, VideoSdsError> {
    let library = find_onnxruntime()?;
    let builder = ort::init_from(&library).map_err(|e| {
        VideoSdsError::Runtime(format!("{}: cannot load onnxruntime: {e}; {}", library.display(), install_hint()))
    })?;
    let env = builder.with_name("bevy_splat_weather").with_telemetry(false).build().map_err(|e| {
        VideoSdsError::Runtime(format!("{}: cannot create the ONNX Runtime environment: {e}", library.display()))
    })?;
    let name = library.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let version = name
        .split_once(".so.")
        .map(|(_, v)| v.to_owned())
        .or_else(|| ort::info().split("git-branch=rel-").nth(1).and_then(|s| s.split(',').next()).map(str::to_owned))
        .unwrap_or_else(|| "unknown".into());
    let cuda_available = ort::ep::CUDA::is_available().unwrap_or(false);
    Ok(OrtRuntime { library, version, cuda_available, env })
}

impl OrtRuntime {
    /// A session of the graph `path` (`role` names it in errors), on CUDA when asked and
    /// available, else the CPU; the note says why CUDA was not used when it was asked for.
    pub fn session(
        &self,
        role: &str,
        path: &Path,
        options: &RuntimeOptions,
    ) -> Result<(Session, ExecutionProvider, Option<String>), VideoSdsError> {
        let fail = |message: String| VideoSdsError::Session { graph: role.into(), path: path.to_path_buf(), message };
        let builder = || -> Result<_, VideoSdsError> {
            let b = Session::builder(&self.env).map_err(|e| fail(e.to_string()))?;
            let b = b.with_intra_threads(options.resolved_threads()).map_err(|e| fail(e.to_string()))?;
            b.with_intra_op_spinning(false).map_err(|e| fail(e.to_string()))
        };
        let mut note = None;
        if options.cuda {
            if self.cuda_available {
                let cuda = ort::ep::CUDA::default().build().error_on_failure();
                match builder()?.with_execution_providers([cuda]) {
                    Ok(mut b) => match b.commit_from_file(path) {
                        Ok(s) => return Ok((s, ExecutionProvider::Cuda, None)),
                        Err(e) => note = Some(format!("CUDA session failed ({e}); running {role} on the CPU")),
                    },
                    Err(e) => note = Some(format!("CUDA provider not registered ({e}); running {role} on the CPU")),
                }
            } else {
                note = Some(format!(
                    "{} has no CUDA provider: running on the CPU (onnxruntime-gpu=={ONNXRUNTIME_VERSION} has it)",
                    self.library.display()
                ));
            }
        }
        let session = builder()?.commit_from_file(path).map_err(|e| fail(e.to_string()))?;
        Ok((session, ExecutionProvider::Cpu, note))
    }
}
