//! What the bake optimises toward: a [`Guidance`] takes a rendered clip (F frames, linear
//! RGB in [0, 1]) and returns ∂L_guid/∂(every pixel) and the scalar |L_guid| that scales the
//! regularisers (the SDS-adaptive weights).
//!
//! - [`PhysicsOnly`]: no guidance. The gradient and |L_guid| are zero, so with adaptive
//!   weights nothing moves: the bake is the simulation.
//! - [`ReferenceClip`]: frames a user (or a test) rendered of the weather they want, from a
//!   fixed camera: `L = ½ Σ_frames ‖I − target‖² / F`, ∂L/∂I = (I − target)/F.
//! - the Video-SDS guidance of a video diffusion model (`cogvideox`, feature `onnx`) fits the
//!   same trait: a clip in; a gradient, a scalar and per-stage timings out; the training
//!   progress for timestep annealing and a seeded generator for its noise.

use std::path::{Path, PathBuf};

use glam::Vec3;

use super::BakeError;
use crate::rng::SplitMix64;
use crate::scene::Camera;
use crate::scene::camera::json::read_cameras;

/// A rendered clip.
#[derive(Debug, Clone, Copy)]
pub struct RenderedClip<'a> {
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Simulation frame of the first image.
    pub first_frame: u32,
    /// Index of the training view the clip was rendered from.
    pub view: usize,
    /// The images, row-major linear RGB, `width × height` each.
    pub frames: &'a [Vec<Vec3>],
}

/// Per-step context of a guidance call.
#[derive(Debug)]
pub struct GuidanceStep<'a> {
    /// Training progress in [0, 1] (step / steps).
    pub progress: f32,
    /// The bake's generator (seeded, checkpointed): every random draw comes from it.
    pub rng: &'a mut SplitMix64,
}

/// What a guidance returns.
#[derive(Debug, Clone, Default)]
pub struct GuidanceOutput {
    /// ∂L_guid/∂pixel per frame (same shape as the clip).
    pub grad: Vec<Vec<Vec3>>,
    /// |L_guid| (the adaptive weights' scale).
    pub loss: f64,
    /// Named stage timings, seconds (e.g. encode, transformer, VJP).
    pub timings: Vec<(&'static str, f64)>,
}

/// The bake's objective (see the module notes).
pub trait Guidance {
    /// A short description, e.g. `reference:frames/` (written into the baked file).
    fn describe(&self) -> String;

    /// Cameras the guidance was made for (a reference clip's); `None`: any training view.
    fn views(&self) -> Option<Vec<Camera>> {
        None
    }

    /// Frames it can judge, `first..end` (end exclusive); clips must lie inside.
    fn frame_range(&self) -> Option<(u32, u32)> {
        None
    }

    /// The clip shape it takes, (frames, width, height), when fixed.
    fn clip_shape(&self) -> Option<(u32, u32, u32)> {
        None
    }

    /// Whether it looks at the images at all (physics-only does not: nothing is rendered).
    fn needs_images(&self) -> bool {
        true
    }

    /// The gradient and loss of one clip.
    fn guide(&mut self, clip: &RenderedClip<'_>, step: &mut GuidanceStep<'_>) -> Result<GuidanceOutput, BakeError>;
}

/// No guidance (see the module notes).
#[derive(Debug, Clone, Copy, Default)]
pub struct PhysicsOnly;

impl Guidance for PhysicsOnly {
    fn describe(&self) -> String {
        "none".into()
    }

    fn needs_images(&self) -> bool {
        false
    }

    fn guide(&mut self, clip: &RenderedClip<'_>, _step: &mut GuidanceStep<'_>) -> Result<GuidanceOutput, BakeError> {
        let n = (clip.width * clip.height) as usize;
        Ok(GuidanceOutput {
            grad: clip.frames.iter().map(|_| vec![Vec3::ZERO; n]).collect(),
            ..GuidanceOutput::default()
        })
    }
}

/// One static-camera view of a reference: its camera and its frames by simulation frame.
#[derive(Debug, Clone)]
struct ReferenceView {
    folder: PathBuf,
    camera: Camera,
    /// (simulation frame, image) sorted by frame, consecutive.
    first: u32,
    frames: Vec<Vec<Vec3>>,
}

/// Target frames to bake toward (see the module notes). A reference folder holds PNG
/// frames named `frame_NNNN.png` (NNNN = simulation frame, as `splat-weather render` writes
/// them) and a `cameras.json` whose cameras are all the same static camera; or it holds
/// several such folders, one per view.
#[derive(Debug, Clone)]
pub struct ReferenceClip {
    root: PathBuf,
    views: Vec<ReferenceView>,
}

impl ReferenceClip {
    /// Reads a reference folder; every frame must be `width × height`.
    pub fn load(root: &Path, width: u32, height: u32) -> Result<Self, BakeError> {
        let folders = if root.join("cameras.json").is_file() {
            vec![root.to_path_buf()]
        } else {
            let mut sub: Vec<PathBuf> = std::fs::read_dir(root)
                .map_err(|e| BakeError::Input(format!("{}: cannot read the reference folder: {e}", root.display())))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.join("cameras.json").is_file())
                .collect();
            sub.sort();
            sub
        };
        if folders.is_empty() {
            return Err(BakeError::Input(format!(
                "{}: not a reference clip: no cameras.json in it or in any of its folders (render one with \
                 `splat-weather render ... --out DIR`, which writes frame_NNNN.png and cameras.json)",
                root.display()
            )));
        }
        let views = folders.iter().map(|f| load_view(f, width, height)).collect::<Result<Vec<_>, _>>()?;
        Ok(Self { root: root.to_path_buf(), views })
    }

    /// The target image of view `view` at simulation frame `frame`.
    pub fn target(&self, view: usize, frame: u32) -> Option<&[Vec3]> {
        let v = self.views.get(view)?;
        v.frames.get(frame.checked_sub(v.first)? as usize).map(Vec::as_slice)
    }
}

fn load_view(folder: &Path, width: u32, height: u32) -> Result<ReferenceView, BakeError> {
    let cams_path = folder.join("cameras.json");
    let cams = read_cameras(&cams_path)?;
    let first = cams.first().ok_or_else(|| BakeError::Input(format!("{}: no cameras", cams_path.display())))?;
    let same = |c: &Camera| {
        let (a, b) = (c.world_to_camera, first.camera.world_to_camera);
        a.matrix3.abs_diff_eq(b.matrix3, 1e-5)
            && (a.translation - b.translation).abs().max_element() < 1e-4
            && (c.fx - first.camera.fx).abs() < 1e-3
    };
    if !cams.iter().all(|c| same(&c.camera)) {
        return Err(BakeError::Input(format!(
            "{}: the reference frames were rendered from a moving camera; a reference clip needs one \
             static camera per view (e.g. `render --orbit --orbit-degrees 0`)",
            cams_path.display()
        )));
    }
    let camera = first.camera.resized(width, height);
    let mut numbered: Vec<(u32, PathBuf)> = std::fs::read_dir(folder)
        .map_err(|e| BakeError::Input(format!("{}: cannot read: {e}", folder.display())))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter_map(|p| {
            let stem = p.file_name()?.to_str()?.strip_prefix("frame_")?.strip_suffix(".png")?.to_owned();
            Some((stem.parse().ok()?, p))
        })
        .collect();
    numbered.sort();
    let Some(&(first_frame, _)) = numbered.first() else {
        return Err(BakeError::Input(format!("{}: no frame_NNNN.png files", folder.display())));
    };
    for (k, (f, p)) in numbered.iter().enumerate() {
        if *f != first_frame + k as u32 {
            return Err(BakeError::Input(format!(
                "{}: frames must be consecutive: frame {} is missing",
                p.display(),
                first_frame + k as u32
            )));
        }
    }
    let frames = numbered.iter().map(|(_, p)| read_png_rgb(p, width, height)).collect::<Result<Vec<_>, _>>()?;
    Ok(ReferenceView { folder: folder.to_path_buf(), camera, first: first_frame, frames })
}

/// An 8-bit RGB(A) PNG as linear [0, 1] colours (3DGS colours are display-referred, stored
/// as they are: c = byte / 255).
pub fn read_png_rgb(path: &Path, width: u32, height: u32) -> Result<Vec<Vec3>, BakeError> {
    let bad = |what: String| BakeError::Input(format!("{}: {what}", path.display()));
    let file = std::fs::File::open(path).map_err(|e| bad(format!("cannot open: {e}")))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info().map_err(|e| bad(format!("not a PNG: {e}")))?;
    let info = reader.info();
    if (info.width, info.height) != (width, height) {
        return Err(bad(format!("is {}×{}, the bake renders {width}×{height} (--size)", info.width, info.height)));
    }
    let mut buf = vec![0u8; reader.output_buffer_size().ok_or_else(|| bad("image too large".into()))?];
    let frame = reader.next_frame(&mut buf).map_err(|e| bad(format!("cannot decode: {e}")))?;
    let channels = frame.color_type.samples();
    if channels < 3 {
        return Err(bad("is not an RGB image".into()));
    }
    let bytes = &buf[..frame.buffer_size()];
    Ok(bytes
        .chunks_exact(channels)
        .map(|p| Vec3::new(f32::from(p[0]), f32::from(p[1]), f32::from(p[2])) / 255.0)
        .collect())
}

impl Guidance for ReferenceClip {
    fn describe(&self) -> String {
        format!("reference:{}", self.root.display())
    }

    fn views(&self) -> Option<Vec<Camera>> {
        Some(self.views.iter().map(|v| v.camera).collect())
    }

    fn frame_range(&self) -> Option<(u32, u32)> {
        // Clips must fit every view: the intersection of their ranges.
        let first = self.views.iter().map(|v| v.first).max()?;
        let end = self.views.iter().map(|v| v.first + v.frames.len() as u32).min()?;
        Some((first, end.max(first)))
    }

    fn guide(&mut self, clip: &RenderedClip<'_>, _step: &mut GuidanceStep<'_>) -> Result<GuidanceOutput, BakeError> {
        let f = clip.frames.len().max(1) as f32;
        let mut loss = 0.0f64;
        let mut grad = Vec::with_capacity(clip.frames.len());
        for (k, image) in clip.frames.iter().enumerate() {
            let frame = clip.first_frame + k as u32;
            let target = self.target(clip.view, frame).ok_or_else(|| {
                BakeError::Input(format!(
                    "{}: no reference image for frame {frame}",
                    self.views[clip.view].folder.display()
                ))
            })?;
            let mut g = Vec::with_capacity(image.len());
            for (c, t) in image.iter().zip(target) {
                let d = *c - *t;
                loss += f64::from(d.length_squared());
                g.push(d / f);
            }
            grad.push(g);
        }
        Ok(GuidanceOutput { grad, loss: 0.5 * loss / f64::from(f), timings: Vec::new() })
    }
}
