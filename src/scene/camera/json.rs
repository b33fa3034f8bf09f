//! INRIA 3DGS `cameras.json`: the training cameras a trained model ships with
//! (`utils/camera_utils.py::camera_to_JSON`, see `splatting.md` §4).
//!
//! The file is a JSON list of `{id, img_name, width, height, position[3], rotation[3][3], fx,
//! fy}`: `position` is the camera centre in world space, `rotation` the camera-to-world
//! rotation **row-major** (its columns are the camera's x right, y down, z forward axes in
//! world coordinates, COLMAP convention), `fx`/`fy` focal lengths in pixels. The file has no
//! principal point: it is the image centre.
//!
//! Every camera is checked and a bad one is reported with the file, its index and the field:
//! missing or non-numeric values, NaN/Infinity (which Python's `json` writes as bare `NaN`
//! tokens, not valid JSON; they are recognised and reported), a rotation that is not
//! orthonormal (`max |RᵀR − I| > ORTHONORMAL_TOLERANCE`) or is a reflection (det < 0),
//! non-positive focal lengths and image sizes outside `1..=MAX_IMAGE_SIDE`.
//!
//! **Exact round trips.** A [`NamedCamera`] read from a file remembers the file's pose; as
//! long as its camera is unchanged, [`write_cameras`] writes those numbers back, so
//! read → write → read gives identical cameras and identical text (f32 values are written
//! with the shortest decimal that parses back to the same f32). A generated or modified
//! camera is written from its world-to-camera transform: rotation transposed (exact), centre
//! `−Rᵀ·t` evaluated in f64.

use std::path::{Path, PathBuf};

use glam::{Affine3A, DMat3, DVec3, Mat3, Vec3};
use serde::Serialize;
use serde_json::Value;

use super::Camera;

/// Largest image side accepted, pixels: 65,536 (a 64k × 64k image is beyond any capture;
/// anything larger is a corrupt file, and would overflow pixel buffers sized from it).
pub const MAX_IMAGE_SIDE: u64 = 65_536;
/// Largest `cameras.json` read, bytes: 64 MiB (a camera takes ~400 bytes, so ~160,000
/// cameras; COLMAP captures have hundreds to a few thousand).
pub const MAX_FILE_BYTES: u64 = 64 << 20;
/// Largest `max |RᵀR − I|` of a rotation: files round rotations to ~1e-16 (f64) or 1e-7
/// (f32); 1e-3 tolerates values printed with few digits while rejecting real shears.
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-3;

/// Errors reading or writing cameras, or building camera paths.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The file could not be read.
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is larger than [`MAX_FILE_BYTES`].
    #[error("{}: {size} bytes, more than the {MAX_FILE_BYTES} a cameras.json may have", path.display())]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its size, bytes.
        size: u64,
    },
    /// The file is not JSON.
    #[error("{}: not valid JSON: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: serde_json::Error,
    },
    /// The top-level value is not a list.
    #[error("{}: expected a list of cameras, found {found}", path.display())]
    NotAList {
        /// The file.
        path: PathBuf,
        /// What the top level is instead.
        found: &'static str,
    },
    /// The list is empty.
    #[error("{}: the camera list is empty", path.display())]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// A camera lacks a field.
    #[error("{}: camera {index}: missing field `{field}`", path.display())]
    MissingField {
        /// The file.
        path: PathBuf,
        /// The camera's position in the list.
        index: usize,
        /// The field.
        field: &'static str,
    },
    /// A field has a bad value.
    #[error("{}: camera {index}: field `{field}` is {value}, expected {expected}", path.display())]
    InvalidField {
        /// The file.
        path: PathBuf,
        /// The camera's position in the list.
        index: usize,
        /// The field.
        field: String,
        /// The value found.
        value: String,
        /// What was expected.
        expected: &'static str,
    },
    /// The file could not be written.
    #[error("{}: cannot write: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A camera path was given inconsistent keyframes.
    #[error("camera path: {0}")]
    InvalidPath(String),
}

/// One camera of a `cameras.json`, with its id and image name.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedCamera {
    /// The file's `id`.
    pub id: u32,
    /// The file's `img_name` (the training image, without extension).
    pub name: String,
    /// The camera (principal point at the image centre, default near/far).
    pub camera: Camera,
    /// The pose as read from a file, with the camera it produced (see the module notes).
    file_pose: Option<(Camera, Mat3, Vec3)>,
}

impl NamedCamera {
    /// A camera to be written to a `cameras.json`.
    pub fn new(id: u32, name: impl Into<String>, camera: Camera) -> Self {
        Self { id, name: name.into(), camera, file_pose: None }
    }

    /// Camera-to-world rotation and camera centre, as `cameras.json` stores them.
    pub fn pose(&self) -> (Mat3, Vec3) {
        match self.file_pose {
            Some((cam, r, c)) if cam == self.camera => (r, c),
            _ => {
                let m = Mat3::from(self.camera.world_to_camera.matrix3);
                let r = m.transpose();
                let t = DVec3::from(Vec3::from(self.camera.world_to_camera.translation));
                (r, (-(r.as_dmat3() * t)).as_vec3())
            }
        }
    }
}

/// Reads a `cameras.json` (see the module notes for what is checked).
pub fn read_cameras(path: impl AsRef<Path>) -> Result<Vec<NamedCamera>, CameraError> {
    let path = path.as_ref();
    let io = |source| CameraError::Io { path: path.to_path_buf(), source };
    let size = std::fs::metadata(path).map_err(io)?.len();
    if size > MAX_FILE_BYTES {
        return Err(CameraError::TooLarge { path: path.to_path_buf(), size });
    }
    let bytes = std::fs::read(path).map_err(io)?;
    parse_cameras(&bytes, path)
}

/// Parses `cameras.json` bytes; `path` names the source in errors.
pub fn parse_cameras(bytes: &[u8], path: &Path) -> Result<Vec<NamedCamera>, CameraError> {
    let text = quote_non_finite_tokens(bytes);
    let value: Value =
        serde_json::from_slice(&text).map_err(|source| CameraError::Json { path: path.to_path_buf(), source })?;
    let Value::Array(list) = value else {
        return Err(CameraError::NotAList { path: path.to_path_buf(), found: kind(&value) });
    };
    if list.is_empty() {
        return Err(CameraError::Empty { path: path.to_path_buf() });
    }
    list.iter().enumerate().map(|(index, v)| Entry { path, index, value: v }.camera()).collect()
}

/// The JSON text of `cameras` (INRIA's layout, one line).
pub fn cameras_to_json(cameras: &[NamedCamera]) -> String {
    #[derive(Serialize)]
    struct Out<'a> {
        id: u32,
        img_name: &'a str,
        width: u32,
        height: u32,
        position: [f32; 3],
        rotation: [[f32; 3]; 3],
        fy: f32,
        fx: f32,
    }
    let out: Vec<Out<'_>> = cameras
        .iter()
        .map(|c| {
            let (r, centre) = c.pose();
            Out {
                id: c.id,
                img_name: &c.name,
                width: c.camera.width,
                height: c.camera.height,
                position: centre.to_array(),
                // Row-major: row i is (R[i][0], R[i][1], R[i][2]), i.e. the columns of Rᵀ.
                rotation: r.transpose().to_cols_array_2d(),
                fy: c.camera.fy,
                fx: c.camera.fx,
            }
        })
        .collect();
    // Serialising plain numbers and strings cannot fail; keep the error path anyway.
    serde_json::to_string(&out).unwrap_or_else(|e| format!("serialisation failed: {e}"))
}

/// Writes `cameras` as a `cameras.json` at `path` (temporary file + rename).
pub fn write_cameras(path: impl AsRef<Path>, cameras: &[NamedCamera]) -> Result<(), CameraError> {
    let path = path.as_ref();
    crate::splat::write_atomically(path, cameras_to_json(cameras).as_bytes())
        .map_err(|source| CameraError::Write { path: path.to_path_buf(), source })
}

/// One list element being decoded.
struct Entry<'a> {
    path: &'a Path,
    index: usize,
    value: &'a Value,
}

impl Entry<'_> {
    fn invalid(&self, field: impl Into<String>, value: impl Into<String>, expected: &'static str) -> CameraError {
        let (field, value) = (field.into(), value.into());
        CameraError::InvalidField { path: self.path.to_path_buf(), index: self.index, field, value, expected }
    }

    fn field(&self, name: &'static str) -> Result<&Value, CameraError> {
        let Value::Object(map) = self.value else {
            return Err(self.invalid("(camera)", kind(self.value), "an object"));
        };
        map.get(name).ok_or(CameraError::MissingField { path: self.path.to_path_buf(), index: self.index, field: name })
    }

    fn integer(&self, name: &'static str, min: u64, max: u64, expected: &'static str) -> Result<u32, CameraError> {
        let v = self.field(name)?;
        match v.as_u64().filter(|n| (min..=max).contains(n)).and_then(|n| u32::try_from(n).ok()) {
            Some(n) => Ok(n),
            None => Err(self.invalid(name, show(v), expected)),
        }
    }

    fn number(&self, name: String, v: &Value) -> Result<f64, CameraError> {
        match v.as_f64() {
            Some(x) if x.is_finite() && (x as f32).is_finite() => Ok(x),
            _ => Err(self.invalid(name, show(v), "a finite number")),
        }
    }

    fn three(&self, name: &str, v: &Value) -> Result<[f64; 3], CameraError> {
        let items = v.as_array().filter(|a| a.len() == 3).ok_or_else(|| self.invalid(name, show(v), "a list of 3"))?;
        let mut out = [0.0; 3];
        for (k, item) in items.iter().enumerate() {
            out[k] = self.number(format!("{name}[{k}]"), item)?;
        }
        Ok(out)
    }

    fn camera(&self) -> Result<NamedCamera, CameraError> {
        let id = self.integer("id", 0, u64::from(u32::MAX), "an integer in 0..=4294967295")?;
        let name_value = self.field("img_name")?;
        let name = name_value.as_str().ok_or_else(|| self.invalid("img_name", show(name_value), "a string"))?;
        let size = |name| self.integer(name, 1, MAX_IMAGE_SIDE, "an integer in 1..=65536 (pixels)");
        let (width, height) = (size("width")?, size("height")?);
        let position = DVec3::from(self.three("position", self.field("position")?)?);
        let rows_value = self.field("rotation")?;
        let rows_list = rows_value
            .as_array()
            .filter(|a| a.len() == 3)
            .ok_or_else(|| self.invalid("rotation", show(rows_value), "a list of 3"))?;
        let mut r = [[0.0f64; 3]; 3];
        for (i, row) in rows_list.iter().enumerate() {
            r[i] = self.three(&format!("rotation[{i}]"), row)?;
        }
        // Row-major in the file; glam is column-major.
        let rot = DMat3::from_cols_array_2d(&r).transpose();
        let deviation =
            (rot.transpose() * rot - DMat3::IDENTITY).to_cols_array().iter().fold(0.0f64, |m, x| m.max(x.abs()));
        if deviation > ORTHONORMAL_TOLERANCE {
            return Err(self.invalid("rotation", format!("max |RᵀR − I| = {deviation:.3e}"), "an orthonormal matrix"));
        }
        let det = rot.determinant();
        if det < 0.0 {
            return Err(self.invalid("rotation", format!("a reflection (det {det:.4})"), "a rotation (det > 0)"));
        }
        let focal = |name: &'static str| -> Result<f32, CameraError> {
            let x = self.number(name.to_string(), self.field(name)?)?;
            if x > 0.0 {
                Ok(x as f32)
            } else {
                Err(self.invalid(name, x.to_string(), "a positive focal length (pixels)"))
            }
        };
        let (fx, fy) = (focal("fx")?, focal("fy")?);
        let (r32, c32) = (rot.as_mat3(), position.as_vec3());
        let camera = Camera::new(width, height, fx, fy, world_to_camera(r32, c32));
        Ok(NamedCamera { id, name: name.to_string(), camera, file_pose: Some((camera, r32, c32)) })
    }
}

/// World → camera of a camera-to-world rotation `r` (orthonormal) and centre `c`:
/// `[Rᵀ | −Rᵀc]`, the translation in f64.
fn world_to_camera(r: Mat3, c: Vec3) -> Affine3A {
    let rt = r.transpose();
    let t = -(rt.as_dmat3() * c.as_dvec3());
    Affine3A::from_mat3_translation(rt, t.as_vec3())
}

/// What a JSON value is, for messages.
fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "a list",
        Value::Object(_) => "an object",
    }
}

/// A value for messages, shortened.
fn show(v: &Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 40 { format!("{}…", s.chars().take(40).collect::<String>()) } else { s }
}

/// Python's `json` writes non-finite floats as bare `NaN`, `Infinity` and `-Infinity`, which
/// are not JSON. Outside strings they are turned into the strings `"NaN"` etc., so the
/// decoder reports them as a non-finite value of the field they are in.
fn quote_non_finite_tokens(bytes: &[u8]) -> Vec<u8> {
    const TOKENS: [&[u8]; 3] = [b"-Infinity", b"Infinity", b"NaN"];
    let mut out = Vec::with_capacity(bytes.len() + 16);
    let (mut i, mut in_string, mut escaped) = (0, false, false);
    while i < bytes.len() {
        let b = bytes[i];
        if in_string {
            in_string = escaped || b != b'"';
            escaped = !escaped && b == b'\\';
        } else if b == b'"' {
            in_string = true;
        } else if let Some(t) = TOKENS.iter().find(|t| bytes[i..].starts_with(t)) {
            out.push(b'"');
            out.extend_from_slice(t);
            out.push(b'"');
            i += t.len();
            continue;
        }
        out.push(b);
        i += 1;
    }
    out
}
