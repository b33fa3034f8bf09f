//! Image output: PNG stills and animated GIFs, both written atomically (temporary file beside
//! the target, renamed when complete), so a failure never leaves a partial image behind.
//!
//! Pixels are 8-bit RGBA, row-major, top row first ([`super::RenderOutput::to_rgba8`]). GIF frames
//! are quantised to 256 colours per frame with NeuQuant (`gif::Frame::from_rgba_speed`).

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use tempfile::NamedTempFile;
use thiserror::Error;

/// NeuQuant sampling speed for GIF frames, 1 (best) – 30 (fastest); the `gif` crate documents 10
/// as "a good compromise between speed and quality".
pub const GIF_QUANTISE_SPEED: i32 = 10;
/// GIF frame delays are whole centiseconds; a delay of 0 is shown by browsers as 10 cs, so the
/// shortest delay we write is 2 cs (50 fps), the smallest that viewers honour.
pub const MIN_GIF_DELAY_CS: u16 = 2;

/// Why an image could not be written.
#[derive(Debug, Error)]
pub enum ImageError {
    /// The pixel buffer does not hold `width × height × 4` bytes.
    #[error("{path}: pixel buffer has {actual} bytes, but a {width}×{height} RGBA image needs {expected}", path = path.display())]
    BufferSize {
        /// The output file.
        path: PathBuf,
        /// Image width.
        width: u32,
        /// Image height.
        height: u32,
        /// width × height × 4.
        expected: usize,
        /// What was passed.
        actual: usize,
    },
    /// The image size cannot be stored in the format.
    #[error("{path}: cannot write a {width}×{height} image: {problem}", path = path.display())]
    Dimensions {
        /// The output file.
        path: PathBuf,
        /// Image width.
        width: u32,
        /// Image height.
        height: u32,
        /// Why.
        problem: &'static str,
    },
    /// The frame rate is zero.
    #[error("{path}: frame rate {fps} is not a positive number of frames per second", path = path.display())]
    FrameRate {
        /// The output file.
        path: PathBuf,
        /// The rate given.
        fps: u32,
    },
    /// The PNG encoder failed.
    #[error("{path}: PNG encoding failed", path = path.display())]
    Png {
        /// The output file.
        path: PathBuf,
        /// The encoder's error.
        #[source]
        source: png::EncodingError,
    },
    /// The GIF encoder failed.
    #[error("{path}: GIF encoding failed", path = path.display())]
    Gif {
        /// The output file.
        path: PathBuf,
        /// The encoder's error.
        #[source]
        source: gif::EncodingError,
    },
    /// Reading or writing the file failed.
    #[error("{path}: {action}", path = path.display())]
    Io {
        /// The output file.
        path: PathBuf,
        /// What was being done.
        action: &'static str,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

fn check_buffer(path: &Path, width: u32, height: u32, rgba8: &[u8]) -> Result<(), ImageError> {
    let expected = width as usize * height as usize * 4;
    if rgba8.len() != expected {
        return Err(ImageError::BufferSize { path: path.into(), width, height, expected, actual: rgba8.len() });
    }
    Ok(())
}

fn io_error<'a>(path: &'a Path, action: &'static str) -> impl FnOnce(std::io::Error) -> ImageError + 'a {
    move |source| ImageError::Io { path: path.into(), action, source }
}

/// Writes an 8-bit RGBA PNG atomically.
pub fn write_png(path: &Path, width: u32, height: u32, rgba8: &[u8]) -> Result<(), ImageError> {
    check_buffer(path, width, height, rgba8)?;
    if width == 0 || height == 0 {
        return Err(ImageError::Dimensions { path: path.into(), width, height, problem: "PNG images cannot be empty" });
    }
    let mut bytes = Vec::new();
    let png_error = |source| ImageError::Png { path: path.into(), source };
    let mut encoder = png::Encoder::new(&mut bytes, width, height);
    encoder.set_color(png::ColorType::Rgba);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(png_error)?;
    writer.write_image_data(rgba8).map_err(png_error)?;
    writer.finish().map_err(png_error)?;
    crate::splat::write_atomically(path, &bytes).map_err(io_error(path, "cannot write"))
}

/// An animated GIF written frame by frame into a temporary file beside the target, which
/// [`GifWriter::finish`] renames into place. Dropping the writer without `finish` leaves no file.
pub struct GifWriter {
    path: PathBuf,
    width: u16,
    height: u16,
    delay_cs: u16,
    frames: usize,
    encoder: gif::Encoder<BufWriter<NamedTempFile>>,
}

impl std::fmt::Debug for GifWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GifWriter")
            .field("path", &self.path)
            .field("width", &self.width)
            .field("height", &self.height)
            .field("delay_cs", &self.delay_cs)
            .field("frames", &self.frames)
            .finish_non_exhaustive()
    }
}

impl GifWriter {
    /// Starts a looping GIF of `width × height` pixels (each at most 65 535) at `fps` frames per
    /// second; the delay is 100/fps rounded to whole centiseconds, at least [`MIN_GIF_DELAY_CS`].
    pub fn create(path: &Path, width: u32, height: u32, fps: u32) -> Result<Self, ImageError> {
        let dims = |problem| ImageError::Dimensions { path: path.into(), width, height, problem };
        let (Ok(w), Ok(h)) = (u16::try_from(width), u16::try_from(height)) else {
            return Err(dims("GIF sides are at most 65535 pixels"));
        };
        if w == 0 || h == 0 {
            return Err(dims("GIF images cannot be empty"));
        }
        if fps == 0 {
            return Err(ImageError::FrameRate { path: path.into(), fps });
        }
        // round(100 / fps) = ⌊(200 + fps) / (2 fps)⌋, in [0, 100] for fps ≥ 1.
        let fps64 = u64::from(fps);
        let delay_cs = (((200 + fps64) / (2 * fps64)) as u16).max(MIN_GIF_DELAY_CS);
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        let tmp = NamedTempFile::new_in(dir).map_err(io_error(path, "cannot create a temporary file beside"))?;
        let gif_error = |source| ImageError::Gif { path: path.into(), source };
        let mut encoder = gif::Encoder::new(BufWriter::new(tmp), w, h, &[]).map_err(gif_error)?;
        encoder.set_repeat(gif::Repeat::Infinite).map_err(gif_error)?;
        Ok(Self { path: path.into(), width: w, height: h, delay_cs, frames: 0, encoder })
    }

    /// Quantises and appends one RGBA frame (`width × height × 4` bytes).
    pub fn push_frame(&mut self, rgba8: &[u8]) -> Result<(), ImageError> {
        check_buffer(&self.path, u32::from(self.width), u32::from(self.height), rgba8)?;
        let mut pixels = rgba8.to_vec();
        let mut frame = gif::Frame::from_rgba_speed(self.width, self.height, &mut pixels, GIF_QUANTISE_SPEED);
        frame.delay = self.delay_cs;
        self.encoder.write_frame(&frame).map_err(|source| ImageError::Gif { path: self.path.clone(), source })?;
        self.frames += 1;
        Ok(())
    }

    /// Frames written so far.
    pub fn frame_count(&self) -> usize {
        self.frames
    }

    /// The delay between frames, centiseconds.
    pub fn delay_centiseconds(&self) -> u16 {
        self.delay_cs
    }

    /// Writes the trailer and renames the finished file into place.
    pub fn finish(self) -> Result<(), ImageError> {
        let path = self.path;
        let buffered = self.encoder.into_inner().map_err(|source| ImageError::Gif { path: path.clone(), source })?;
        let mut tmp = buffered.into_inner().map_err(|e| ImageError::Io {
            path: path.clone(),
            action: "cannot write",
            source: e.into_error(),
        })?;
        tmp.flush().map_err(io_error(&path, "cannot write"))?;
        tmp.as_file().sync_all().map_err(io_error(&path, "cannot write"))?;
        tmp.persist(&path).map_err(|e| ImageError::Io {
            path: path.clone(),
            action: "cannot rename into",
            source: e.error,
        })?;
        Ok(())
    }
}
