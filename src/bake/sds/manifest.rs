//! The export folder `tools/export_cogvideox.py` writes, read and validated before any
//! network is loaded.
//!
//! `manifest.json` (format `bevy_splat_weather.cogvideox`, version 1) gives the clip shape
//! (frames F = 1 + 4k, height H, width W), the latent shape (C channels, F' = 1 + (F − 1)/4
//! latent frames at H/8 × W/8: the VAE's 4× temporal and 8× spatial compression), the text
//! shape (L tokens × D), the VAE scaling k, the prompts, the scheduler config, four graphs
//! with their exact input and output names, shapes (−1: the transformer's dynamic batch) and
//! dtypes, the text-embedding `.npy` files, and `files`: bytes and sha256 of every file.
//!
//! [`CogVideoXExport::load`] checks all of it: every declared shape against the one the
//! clip and latent sizes imply, every file's presence and size, and the sha256 of every file
//! below [`HASH_LIMIT_BYTES`] (all of them with [`ExportCheck::verify_hashes`]; hashing the
//! 6.8 GB of transformer weights takes about half a minute). Every problem is a
//! [`VideoSdsError`] naming the file, the field, what was expected and what was found.
//! Loading writes nothing.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Component, Path, PathBuf};

use serde_json::Value;
use sha2::{Digest, Sha256};

use super::VideoSdsError;
use super::npy::read_npy;
use super::schedule::{NoiseSchedule, SchedulerConfig};

/// The manifest's `format`.
pub const EXPORT_FORMAT: &str = "bevy_splat_weather.cogvideox";
/// The `format_version` this build reads.
pub const EXPORT_VERSION: u64 = 1;
/// The manifest's file name inside an export folder.
pub const MANIFEST_FILE: &str = "manifest.json";
/// Files up to this size are always sha256-checked (text embeddings, graph protobufs without
/// their external weights): cheap, and it catches a swapped or half-copied file.
pub const HASH_LIMIT_BYTES: u64 = 64 << 20;
/// VAE compression: 4 pixel frames per latent frame (after the first), 8×8 pixels per latent.
const TEMPORAL_COMPRESSION: u32 = 4;
const SPATIAL_COMPRESSION: u32 = 8;

/// How thoroughly [`CogVideoXExport::load`] checks the files.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ExportCheck {
    /// Also hash the files above [`HASH_LIMIT_BYTES`] (their size is always checked).
    pub verify_hashes: bool,
}

/// A tensor element type of the graphs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TensorDtype {
    /// `float32`.
    Float32,
    /// `int64`.
    Int64,
}

impl TensorDtype {
    /// The manifest's name.
    pub fn as_str(self) -> &'static str {
        match self {
            TensorDtype::Float32 => "float32",
            TensorDtype::Int64 => "int64",
        }
    }
}

/// One graph input or output: name, shape (−1 for a dynamic dimension), dtype.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorSpec {
    /// The tensor's name in the graph.
    pub name: String,
    /// Its shape.
    pub shape: Vec<i64>,
    /// Its element type.
    pub dtype: TensorDtype,
}

impl TensorSpec {
    fn new(name: &str, shape: &[i64], dtype: TensorDtype) -> Self {
        Self { name: name.into(), shape: shape.to_vec(), dtype }
    }
}

/// One graph of the export.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GraphSpec {
    /// Its role: `vae_encoder`, `vae_encoder_vjp`, `transformer` or `vae_decoder`.
    pub role: &'static str,
    /// The `.onnx` file.
    pub path: PathBuf,
    /// Inputs in order.
    pub inputs: Vec<TensorSpec>,
    /// Outputs in order.
    pub outputs: Vec<TensorSpec>,
}

/// A validated export folder (see the module notes).
#[derive(Debug, Clone)]
pub struct CogVideoXExport {
    /// The folder.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: PathBuf,
    /// `tiny` (random-weight stand-ins) or `model` (a CogVideoX-2B download).
    pub source: String,
    /// Clip frames F.
    pub frames: u32,
    /// Clip height H, pixels.
    pub height: u32,
    /// Clip width W, pixels.
    pub width: u32,
    /// Latent channels C (16).
    pub latent_channels: u32,
    /// Latent frames F' = 1 + (F − 1)/4.
    pub latent_frames: u32,
    /// Latent height H/8.
    pub latent_height: u32,
    /// Latent width W/8.
    pub latent_width: u32,
    /// Text tokens L (226 for T5).
    pub text_length: u32,
    /// Text width D (4096 for T5-XXL).
    pub text_dim: u32,
    /// The VAE scaling factor k (1.15258426 for 2B).
    pub latent_scaling: f64,
    /// The positive prompt the embeddings were made from.
    pub prompt: String,
    /// The negative prompt.
    pub negative_prompt: String,
    /// The template the prompt was made from, when it was.
    pub prompt_template: Option<String>,
    /// The scene description put into the template, when it was.
    pub scene_description: Option<String>,
    /// The scheduler config.
    pub scheduler: SchedulerConfig,
    /// Its ᾱ table.
    pub schedule: NoiseSchedule,
    /// E: frames → (mean, logvar).
    pub encoder: GraphSpec,
    /// J_Eᵀ: (frames, cot_mean, cot_logvar) → (mean, logvar, grad_frames).
    pub encoder_vjp: GraphSpec,
    /// The DiT: (latents, timestep, text_embeds) → v_pred.
    pub transformer: GraphSpec,
    /// D: latents / k → frames.
    pub decoder: GraphSpec,
    /// e_pos [L, D].
    pub text_positive: Vec<f32>,
    /// e_neg [L, D].
    pub text_negative: Vec<f32>,
    /// e_null [L, D] (the empty prompt, for NFSD), when exported.
    pub text_null: Option<Vec<f32>>,
}

/// Field access with named errors.
struct Fields<'a> {
    path: &'a Path,
}

impl Fields<'_> {
    fn err(&self, field: &str, expected: impl Into<String>, found: impl Into<String>) -> VideoSdsError {
        VideoSdsError::Manifest {
            path: self.path.to_path_buf(),
            field: field.into(),
            expected: expected.into(),
            found: found.into(),
        }
    }

    fn get<'v>(&self, v: &'v Value, key: &str, field: &str) -> Result<&'v Value, VideoSdsError> {
        v.get(key).filter(|x| !x.is_null()).ok_or_else(|| self.err(field, "a value", "nothing (missing)"))
    }

    fn str<'v>(&self, v: &'v Value, key: &str, field: &str) -> Result<&'v str, VideoSdsError> {
        let x = self.get(v, key, field)?;
        x.as_str().ok_or_else(|| self.err(field, "a string", x.to_string()))
    }

    fn opt_str(&self, v: &Value, key: &str, field: &str) -> Result<Option<String>, VideoSdsError> {
        match v.get(key) {
            None | Some(Value::Null) => Ok(None),
            Some(x) => x.as_str().map(|s| Some(s.to_owned())).ok_or_else(|| self.err(field, "a string", x.to_string())),
        }
    }

    fn uint(&self, v: &Value, key: &str, field: &str) -> Result<u64, VideoSdsError> {
        let x = self.get(v, key, field)?;
        x.as_u64().ok_or_else(|| self.err(field, "a non-negative integer", x.to_string()))
    }

    fn dim(&self, v: &Value, key: &str) -> Result<u32, VideoSdsError> {
        let n = self.uint(v, key, key)?;
        u32::try_from(n).ok().filter(|&n| n > 0).ok_or_else(|| self.err(key, "an integer in 1..2^32", n.to_string()))
    }
}

fn shape_text(s: &[i64]) -> String {
    format!("{s:?}")
}

impl CogVideoXExport {
    /// Reads and validates `dir` (see the module notes).
    pub fn load(dir: &Path, check: &ExportCheck) -> Result<Self, VideoSdsError> {
        let manifest = dir.join(MANIFEST_FILE);
        if !dir.is_dir() {
            return Err(VideoSdsError::Input(format!(
                "{}: no such folder (expected a CogVideoX export of tools/export_cogvideox.py)",
                dir.display()
            )));
        }
        let text = std::fs::read_to_string(&manifest).map_err(|source| VideoSdsError::Io {
            path: manifest.clone(),
            action: "cannot read the export's manifest (is this a folder written by tools/export_cogvideox.py?)",
            source,
        })?;
        let f = Fields { path: &manifest };
        let root: Value = serde_json::from_str(&text).map_err(|e| f.err("(the whole file)", "JSON", e.to_string()))?;
        let format = f.str(&root, "format", "format")?;
        if format != EXPORT_FORMAT {
            return Err(f.err("format", format!("\"{EXPORT_FORMAT}\""), format!("\"{format}\"")));
        }
        let version = f.uint(&root, "format_version", "format_version")?;
        if version != EXPORT_VERSION {
            return Err(f.err("format_version", EXPORT_VERSION.to_string(), version.to_string()));
        }

        let frames = f.dim(&root, "frames")?;
        let height = f.dim(&root, "height")?;
        let width = f.dim(&root, "width")?;
        if (frames - 1) % TEMPORAL_COMPRESSION != 0 {
            return Err(f.err("frames", "1 + 4k (the VAE compresses 4 frames per latent frame)", frames.to_string()));
        }
        for (key, v) in [("height", height), ("width", width)] {
            if v % SPATIAL_COMPRESSION != 0 {
                return Err(f.err(key, "a multiple of 8 (the VAE's spatial compression)", v.to_string()));
            }
        }
        let implied = [
            ("latent_frames", 1 + (frames - 1) / TEMPORAL_COMPRESSION, "1 + (frames − 1)/4"),
            ("latent_height", height / SPATIAL_COMPRESSION, "height/8"),
            ("latent_width", width / SPATIAL_COMPRESSION, "width/8"),
        ];
        for (key, want, why) in implied {
            let found = f.dim(&root, key)?;
            if found != want {
                return Err(f.err(key, format!("{want} ({why})"), found.to_string()));
            }
        }
        let (latent_frames, latent_height, latent_width) = (implied[0].1, implied[1].1, implied[2].1);
        let latent_channels = f.dim(&root, "latent_channels")?;
        let text_length = f.dim(&root, "text_length")?;
        let text_dim = f.dim(&root, "text_dim")?;
        let k = f.get(&root, "latent_scaling", "latent_scaling")?;
        let latent_scaling = k
            .as_f64()
            .filter(|k| k.is_finite() && *k > 0.0)
            .ok_or_else(|| f.err("latent_scaling", "a finite number > 0", k.to_string()))?;

        let sched = f.get(&root, "scheduler", "scheduler")?;
        let scheduler: SchedulerConfig = serde_json::from_value(sched.clone())
            .map_err(|e| f.err("scheduler", "a diffusers scheduler config", e.to_string()))?;
        if scheduler.prediction_type != "v_prediction" {
            return Err(f.err(
                "scheduler.prediction_type",
                "\"v_prediction\" (CogVideoX's)",
                format!("\"{}\"", scheduler.prediction_type),
            ));
        }
        if scheduler.num_train_timesteps != 1000 {
            return Err(f.err("scheduler.num_train_timesteps", "1000", scheduler.num_train_timesteps.to_string()));
        }
        let schedule = NoiseSchedule::from_config(&scheduler).map_err(|e| f.err("scheduler", "a schedule", e))?;

        // The graphs, each exactly as the shapes above imply.
        let (c, fl, hl, wl) = (latent_channels, latent_frames, latent_height, latent_width);
        let [c, fl, hl, wl, fr, h, w, l, d] =
            [c, fl, hl, wl, frames, height, width, text_length, text_dim].map(i64::from);
        let vae_latent = [1, c, fl, hl, wl];
        let dit_latent = [-1, fl, c, hl, wl];
        let pixels = [1, 3, fr, h, w];
        use TensorDtype::{Float32 as F32, Int64 as I64};
        let t = TensorSpec::new;
        let expected = [
            (
                "vae_encoder",
                vec![t("frames", &pixels, F32)],
                vec![t("mean", &vae_latent, F32), t("logvar", &vae_latent, F32)],
            ),
            (
                "vae_encoder_vjp",
                vec![t("frames", &pixels, F32), t("cot_mean", &vae_latent, F32), t("cot_logvar", &vae_latent, F32)],
                vec![t("mean", &vae_latent, F32), t("logvar", &vae_latent, F32), t("grad_frames", &pixels, F32)],
            ),
            (
                "transformer",
                vec![t("latents", &dit_latent, F32), t("timestep", &[-1], I64), t("text_embeds", &[-1, l, d], F32)],
                vec![t("v_pred", &dit_latent, F32)],
            ),
            ("vae_decoder", vec![t("latents", &vae_latent, F32)], vec![t("frames", &pixels, F32)]),
        ];
        let graphs_v = f.get(&root, "graphs", "graphs")?;
        let mut graphs = Vec::new();
        let mut graph_files = Vec::new();
        for (role, inputs, outputs) in expected {
            let g = f.get(graphs_v, role, &format!("graphs.{role}"))?;
            let file = f.str(g, "file", &format!("graphs.{role}.file"))?;
            let path = dir.join(relative(&f, file, &format!("graphs.{role}.file"))?);
            graph_files.push((role, file));
            for (kind, want) in [("inputs", &inputs), ("outputs", &outputs)] {
                check_tensors(&f, g, role, kind, want)?;
            }
            if !path.is_file() {
                return Err(VideoSdsError::MissingFile { path, what: format!("graph {role}"), manifest });
            }
            graphs.push(GraphSpec { role, path, inputs, outputs });
        }

        let files = file_table(&f, &root)?;
        let listed = |name: &str, field: &str| -> Result<(), VideoSdsError> {
            if files.contains_key(name) {
                Ok(())
            } else {
                Err(f.err("files", format!("an entry for {name} ({field})"), "none"))
            }
        };
        for (role, name) in graph_files {
            listed(name, &format!("graphs.{role}.file"))?;
        }
        let emb = f.get(&root, "text_embeddings", "text_embeddings")?;
        let mut embedding_files = Vec::new();
        for (kind, required) in [("positive", true), ("negative", true), ("null", false)] {
            let field = format!("text_embeddings.{kind}");
            let Some(name) = f.opt_str(emb, kind, &field)? else {
                if required {
                    return Err(f.err(&field, "a .npy file name", "nothing (missing)"));
                }
                embedding_files.push(None);
                continue;
            };
            let path = dir.join(relative(&f, &name, &field)?);
            if !path.is_file() {
                return Err(VideoSdsError::MissingFile { path, what: format!("text embedding {kind}"), manifest });
            }
            listed(&name, &field)?;
            embedding_files.push(Some((kind, path)));
        }
        for (name, (bytes, sha)) in &files {
            let path = dir.join(relative(&f, name, &format!("files.{name}"))?);
            check_file(&path, name, *bytes, sha, check.verify_hashes, &manifest)?;
        }
        let mut texts = Vec::new();
        for entry in embedding_files {
            let Some((kind, path)) = entry else {
                texts.push(None);
                continue;
            };
            let a = read_npy(&path)?;
            let want = vec![text_length as usize, text_dim as usize];
            if a.shape != want || a.dtype() != "<f4" {
                return Err(VideoSdsError::Manifest {
                    path,
                    field: format!("text embedding {kind}"),
                    expected: format!("float32 {want:?} (text_length, text_dim)"),
                    found: format!("{} {:?}", a.dtype(), a.shape),
                });
            }
            texts.push(a.into_f32());
        }
        let mut texts = texts.into_iter();
        let (text_positive, text_negative, text_null) =
            (texts.next().flatten(), texts.next().flatten(), texts.next().flatten());
        let (Some(text_positive), Some(text_negative)) = (text_positive, text_negative) else {
            unreachable!("positive and negative are required above")
        };
        let mut graphs = graphs.into_iter();
        let mut next = || graphs.next().unwrap_or_else(|| unreachable!("four graphs"));
        Ok(Self {
            dir: dir.to_path_buf(),
            source: f.opt_str(&root, "source", "source")?.unwrap_or_default(),
            frames,
            height,
            width,
            latent_channels,
            latent_frames,
            latent_height,
            latent_width,
            text_length,
            text_dim,
            latent_scaling,
            prompt: f.str(&root, "prompt", "prompt")?.to_owned(),
            negative_prompt: f.str(&root, "negative_prompt", "negative_prompt")?.to_owned(),
            prompt_template: f.opt_str(&root, "prompt_template", "prompt_template")?,
            scene_description: f.opt_str(&root, "scene_description", "scene_description")?,
            scheduler,
            schedule,
            encoder: next(),
            encoder_vjp: next(),
            transformer: next(),
            decoder: next(),
            text_positive,
            text_negative,
            text_null,
            manifest,
        })
    }

    /// (frames, width, height) of the clips the graphs take.
    pub fn clip_shape(&self) -> (u32, u32, u32) {
        (self.frames, self.width, self.height)
    }

    /// The latent shape in the VAE layout, [1, C, F', h, w].
    pub fn latent_shape(&self) -> [usize; 5] {
        [1, self.latent_channels, self.latent_frames, self.latent_height, self.latent_width].map(|v| v as usize)
    }

    /// The clip tensor's shape, [1, 3, F, H, W].
    pub fn frames_shape(&self) -> [usize; 5] {
        [1, 3, self.frames, self.height, self.width].map(|v| v as usize)
    }

    /// Elements of one latent.
    pub fn latent_len(&self) -> usize {
        self.latent_shape().iter().product()
    }

    /// Elements of one clip tensor.
    pub fn frames_len(&self) -> usize {
        self.frames_shape().iter().product()
    }
}

/// A relative path inside the folder (no absolute paths, no `..`).
fn relative(f: &Fields<'_>, name: &str, field: &str) -> Result<PathBuf, VideoSdsError> {
    let p = Path::new(name);
    if name.is_empty() || !p.components().all(|c| matches!(c, Component::Normal(_))) {
        return Err(f.err(field, "a path relative to the export folder, without ..", format!("\"{name}\"")));
    }
    Ok(p.to_path_buf())
}

/// The manifest's declared inputs or outputs of `role` must equal `want`.
fn check_tensors(f: &Fields<'_>, g: &Value, role: &str, kind: &str, want: &[TensorSpec]) -> Result<(), VideoSdsError> {
    let field = format!("graphs.{role}.{kind}");
    let list = f.get(g, kind, &field)?;
    let list = list.as_array().ok_or_else(|| f.err(&field, "a list of tensors", list.to_string()))?;
    let names: Vec<&str> = list.iter().map(|t| t.get("name").and_then(Value::as_str).unwrap_or("?")).collect();
    let want_names: Vec<&str> = want.iter().map(|t| t.name.as_str()).collect();
    if names != want_names {
        return Err(f.err(&field, format!("tensors {want_names:?}"), format!("{names:?}")));
    }
    for (t, w) in list.iter().zip(want) {
        let tf = format!("{field}.{}", w.name);
        let shape = f.get(t, "shape", &format!("{tf}.shape"))?;
        let dims: Option<Vec<i64>> = shape.as_array().and_then(|a| a.iter().map(Value::as_i64).collect());
        let dims = dims.ok_or_else(|| f.err(&format!("{tf}.shape"), "a list of integers", shape.to_string()))?;
        if dims != w.shape {
            return Err(f.err(
                &format!("{tf}.shape"),
                format!("{} (from frames, height, width, latent_*, text_*)", shape_text(&w.shape)),
                shape_text(&dims),
            ));
        }
        let dtype = f.str(t, "dtype", &format!("{tf}.dtype"))?;
        if dtype != w.dtype.as_str() {
            return Err(f.err(&format!("{tf}.dtype"), w.dtype.as_str(), dtype));
        }
    }
    Ok(())
}

/// `files`: name → (bytes, sha256 hex).
fn file_table(f: &Fields<'_>, root: &Value) -> Result<BTreeMap<String, (u64, String)>, VideoSdsError> {
    let files = f.get(root, "files", "files")?;
    let files = files.as_object().ok_or_else(|| f.err("files", "an object of file entries", files.to_string()))?;
    let mut out = BTreeMap::new();
    for (name, entry) in files {
        let field = format!("files.{name}");
        let bytes = f.uint(entry, "bytes", &format!("{field}.bytes"))?;
        let sha = f.str(entry, "sha256", &format!("{field}.sha256"))?;
        if sha.len() != 64 || !sha.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(f.err(&format!("{field}.sha256"), "64 hex digits", sha));
        }
        out.insert(name.clone(), (bytes, sha.to_ascii_lowercase()));
    }
    Ok(out)
}

/// One listed file: present, of the listed size, and of the listed sha256 when hashed.
fn check_file(path: &Path, name: &str, bytes: u64, sha: &str, all: bool, manifest: &Path) -> Result<(), VideoSdsError> {
    let meta = match std::fs::metadata(path) {
        Ok(m) if m.is_file() => m,
        _ => {
            return Err(VideoSdsError::MissingFile {
                path: path.to_path_buf(),
                what: format!("file {name}"),
                manifest: manifest.to_path_buf(),
            });
        }
    };
    if meta.len() != bytes {
        return Err(VideoSdsError::FileMismatch {
            path: path.to_path_buf(),
            what: "size",
            expected: format!("{bytes} bytes"),
            found: format!("{} bytes", meta.len()),
        });
    }
    if bytes < HASH_LIMIT_BYTES || all {
        let found = sha256_file(path)?;
        if found != sha {
            return Err(VideoSdsError::FileMismatch {
                path: path.to_path_buf(),
                what: "sha256",
                expected: sha.to_owned(),
                found,
            });
        }
    }
    Ok(())
}

/// The sha256 of a file, hex, read in 1 MiB chunks.
pub fn sha256_file(path: &Path) -> Result<String, VideoSdsError> {
    let io = |source| VideoSdsError::Io { path: path.to_path_buf(), action: "cannot read", source };
    let mut file = std::fs::File::open(path).map_err(io)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file.read(&mut buf).map_err(io)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hasher.finalize().iter().map(|b| format!("{b:02x}")).collect())
}
