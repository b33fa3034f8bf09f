//! Streaming `.wtraj` writers: [`TrajectoryWriter`] over any `Write`, and
//! [`TrajectoryFileWriter`], which writes to a temporary file beside the destination and
//! renames it into place on [`TrajectoryFileWriter::finish`], so the final path never holds
//! a partial trajectory (a run that fails or is interrupted leaves nothing there).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use tempfile::TempPath;

use crate::scene::frame::SimFrame;

use super::codec::{check_frame, encode_frame, encode_header, record_checksum};
use super::compact::CompactState;
use super::error::{Location, TrajectoryError, TrajectoryErrorKind as Kind};
use super::{
    FrameRecord, MAGIC, MAX_RECORD_BYTES, OLDEST_READABLE_VERSION, TAG_FOOTER, TAG_FRAME, TAG_HEADER, TrajectoryFlags,
    TrajectoryHeader, VERSION,
};

/// Writes a trajectory to `W` as it is simulated: the header at [`TrajectoryWriter::new`], a
/// record per [`TrajectoryWriter::write_frame`], the footer at [`TrajectoryWriter::finish`].
/// After an error every later call fails with [`Kind::Stopped`].
#[derive(Debug)]
pub struct TrajectoryWriter<W: Write> {
    out: W,
    flags: TrajectoryFlags,
    frames: u64,
    stopped: bool,
    /// The run's scene ↔ box transform (positions are quantised in the box).
    frame: SimFrame,
    /// Version 3's frame-to-frame coder state (`None`: version 2).
    compact: Option<CompactState>,
}

fn io(location: Location, field: &'static str) -> impl FnOnce(std::io::Error) -> TrajectoryError {
    move |e| TrajectoryError::new(location, field, Kind::Io(e))
}

/// Writes one framed record: tag, length, payload, checksum.
fn write_record<W: Write>(
    out: &mut W,
    tag: [u8; 4],
    payload: &[u8],
    location: Location,
) -> Result<(), TrajectoryError> {
    let length = payload.len() as u64;
    if length > MAX_RECORD_BYTES {
        return Err(TrajectoryError::new(location, "length", Kind::LengthTooLarge { length, limit: MAX_RECORD_BYTES }));
    }
    out.write_all(&tag).map_err(io(location, "tag"))?;
    out.write_all(&length.to_le_bytes()).map_err(io(location, "length"))?;
    out.write_all(payload).map_err(io(location, "payload"))?;
    out.write_all(&record_checksum(tag, payload).to_le_bytes()).map_err(io(location, "checksum"))
}

impl<W: Write> TrajectoryWriter<W> {
    /// Starts a trajectory in the current [`VERSION`]: writes the magic, the version and the
    /// header.
    pub fn new(writer: W, header: &TrajectoryHeader) -> Result<Self, TrajectoryError> {
        Self::with_version(writer, header, VERSION)
    }

    /// Starts a trajectory in `version` (2, for readers built before version 3, or 3).
    pub fn with_version(mut writer: W, header: &TrajectoryHeader, version: u32) -> Result<Self, TrajectoryError> {
        if !(OLDEST_READABLE_VERSION..=VERSION).contains(&version) {
            return Err(TrajectoryError::new(Location::Start, "version", Kind::UnsupportedVersion { found: version }));
        }
        header
            .preset
            .validate()
            .map_err(|e| TrajectoryError::new(Location::Header, "preset", Kind::InvalidPreset(e.to_string())))?;
        writer.write_all(&MAGIC).map_err(io(Location::Start, "magic"))?;
        writer.write_all(&version.to_le_bytes()).map_err(io(Location::Start, "version"))?;
        write_record(&mut writer, TAG_HEADER, &encode_header(header)?, Location::Header)?;
        Ok(Self {
            out: writer,
            flags: header.flags,
            frames: 0,
            stopped: false,
            frame: header.frame,
            compact: (version >= 3).then(CompactState::default),
        })
    }

    /// Appends one frame. Its arrays must have equal lengths, and it may carry a wetness grid
    /// only if the header's flags say so.
    pub fn write_frame(&mut self, frame: &FrameRecord) -> Result<(), TrajectoryError> {
        let location = Location::Frame(self.frames);
        self.check_running(location)?;
        check_frame(frame, self.flags, location)?;
        let payload = encode_frame(frame, self.compact.as_mut().map(|c| (&self.frame, c)));
        let result = write_record(&mut self.out, TAG_FRAME, &payload, location);
        self.stopped = result.is_err();
        self.frames += u64::from(result.is_ok());
        result
    }

    /// Frame records written so far.
    pub fn frames_written(&self) -> u64 {
        self.frames
    }

    /// The underlying writer.
    pub fn get_ref(&self) -> &W {
        &self.out
    }

    /// Writes the footer, flushes, and returns the underlying writer.
    pub fn finish(mut self) -> Result<W, TrajectoryError> {
        self.check_running(Location::Footer)?;
        write_record(&mut self.out, TAG_FOOTER, &self.frames.to_le_bytes(), Location::Footer)?;
        self.out.flush().map_err(io(Location::Footer, "flush"))?;
        Ok(self.out)
    }

    fn check_running(&self, location: Location) -> Result<(), TrajectoryError> {
        if self.stopped { Err(TrajectoryError::new(location, "writer", Kind::Stopped)) } else { Ok(()) }
    }
}

/// A trajectory file written through a temporary file in the destination's directory and
/// renamed into place by [`TrajectoryFileWriter::finish`]. Dropped without `finish`, it
/// deletes the temporary file and leaves the destination untouched.
#[derive(Debug)]
pub struct TrajectoryFileWriter {
    inner: TrajectoryWriter<BufWriter<File>>,
    temp: TempPath,
    path: PathBuf,
}

impl TrajectoryFileWriter {
    /// Starts writing `path` (nothing appears there before `finish`).
    pub fn create(path: impl AsRef<Path>, header: &TrajectoryHeader) -> Result<Self, TrajectoryError> {
        let path = path.as_ref().to_path_buf();
        let named = |e: TrajectoryError| e.with_path(Some(&path));
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        let stem = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let temp = tempfile::Builder::new()
            .prefix(&format!(".{stem}."))
            .suffix(".tmp")
            .tempfile_in(dir)
            .map_err(io(Location::Start, "temporary file"))
            .map_err(named)?;
        let (file, temp) = temp.into_parts();
        let inner = TrajectoryWriter::new(BufWriter::new(file), header).map_err(named)?;
        Ok(Self { inner, temp, path })
    }

    /// Appends one frame (see [`TrajectoryWriter::write_frame`]).
    pub fn write_frame(&mut self, frame: &FrameRecord) -> Result<(), TrajectoryError> {
        self.inner.write_frame(frame).map_err(|e| e.with_path(Some(&self.path)))
    }

    /// Frame records written so far.
    pub fn frames_written(&self) -> u64 {
        self.inner.frames_written()
    }

    /// The destination.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes the footer, syncs, and renames the file into place; returns the frame count.
    pub fn finish(self) -> Result<u64, TrajectoryError> {
        let Self { inner, temp, path } = self;
        let named = |e: TrajectoryError| e.with_path(Some(&path));
        let frames = inner.frames_written();
        let buffered = inner.finish().map_err(named)?;
        let file = buffered.into_inner().map_err(|e| named(io(Location::Footer, "flush")(e.into_error())))?;
        file.sync_all().map_err(|e| named(io(Location::Footer, "sync")(e)))?;
        drop(file);
        temp.persist(&path).map_err(|e| named(io(Location::Footer, "rename")(e.error)))?;
        Ok(frames)
    }
}
