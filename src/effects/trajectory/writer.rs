//! Streaming `.wtraj` writers: [`TrajectoryWriter`] over any `Write`, and
//! [`TrajectoryFileWriter`], which writes to a temporary file beside the destination and
//! renames it into place on [`TrajectoryFileWriter::finish`], so the final path never holds
//! a partial trajectory (a run that fails or is interrupted leaves nothing there). A
//! resumable file writer keeps its frames in `<out>.partial` and checkpoints the run, so a
//! killed run continues ([`super::checkpoint`]).

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use tempfile::TempPath;

use crate::effects::simulation::WeatherSimulation;
use crate::scene::frame::SimFrame;

use super::checkpoint::{Checkpoint, checkpoint_path, partial_path, run_key};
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

    /// A writer continuing a stream that already holds the header and `frames` frame
    /// records of `header`'s run, with the frame coder's state after them (`None`: version 2).
    pub(crate) fn continuing(out: W, header: &TrajectoryHeader, frames: u64, coder: Option<CompactState>) -> Self {
        Self { out, flags: header.flags, frames, stopped: false, frame: header.frame, compact: coder }
    }

    /// The format version being written.
    pub fn version(&self) -> u32 {
        if self.compact.is_some() { VERSION } else { 2 }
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

/// Where a file writer's bytes go before the rename.
#[derive(Debug)]
enum Staging {
    /// A temporary file, deleted when the writer is dropped unfinished.
    Temp(TempPath),
    /// `<out>.partial`, kept for [`TrajectoryFileWriter::resume`]; checkpoints carry the key.
    Resumable {
        /// The partial file.
        partial: PathBuf,
        /// The run's key ([`run_key`]).
        key: u64,
    },
}

/// A trajectory file written through a temporary file in the destination's directory and
/// renamed into place by [`TrajectoryFileWriter::finish`]. Dropped without `finish`, it
/// deletes the temporary file and leaves the destination untouched — unless it is
/// resumable ([`create_resumable`](Self::create_resumable)), when it keeps `<out>.partial`
/// and the last checkpoint for [`resume`](Self::resume).
#[derive(Debug)]
pub struct TrajectoryFileWriter {
    inner: TrajectoryWriter<BufWriter<File>>,
    staging: Staging,
    path: PathBuf,
}

fn named_io(path: &Path, location: Location, field: &'static str) -> impl FnOnce(std::io::Error) -> TrajectoryError {
    move |e| io(location, field)(e).with_path(Some(path))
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
        Ok(Self { inner, staging: Staging::Temp(temp), path })
    }

    /// Starts a resumable run of `path`: frames go to `<path>.partial` (an older partial file
    /// and checkpoint are replaced), and [`checkpoint`](Self::checkpoint) makes it resumable
    /// with the caller's `inputs` key (what the header does not hold: scene and mesh content,
    /// backend; see [`super::checkpoint`]).
    pub fn create_resumable(
        path: impl AsRef<Path>,
        header: &TrajectoryHeader,
        inputs: u64,
    ) -> Result<Self, TrajectoryError> {
        let path = path.as_ref().to_path_buf();
        let partial = partial_path(&path);
        let key = run_key(header, inputs).map_err(|e| e.with_path(Some(&path)))?;
        let file = File::create(&partial).map_err(named_io(&partial, Location::Start, "partial file"))?;
        let stale = checkpoint_path(&path);
        remove_if_present(&stale).map_err(named_io(&stale, Location::Checkpoint, "stale checkpoint"))?;
        let inner = TrajectoryWriter::new(BufWriter::new(file), header).map_err(|e| e.with_path(Some(&partial)))?;
        Ok(Self { inner, staging: Staging::Resumable { partial, key }, path })
    }

    /// Continues the resumable run of `path` from its last checkpoint: checks that the
    /// checkpoint belongs to this run (`header` and `inputs`, as given to
    /// [`create_resumable`](Self::create_resumable)), restores `sim` (built from the same
    /// inputs, not yet stepped) and truncates `<path>.partial` to the checkpointed frames.
    /// Returns the writer; `sim.frame_index()` is the next frame to simulate.
    pub fn resume(
        path: impl AsRef<Path>,
        header: &TrajectoryHeader,
        inputs: u64,
        sim: &mut WeatherSimulation,
    ) -> Result<Self, TrajectoryError> {
        let path = path.as_ref().to_path_buf();
        let (partial, at) = (partial_path(&path), checkpoint_path(&path));
        let refuse = |field, problem: String| {
            TrajectoryError::new(Location::Checkpoint, field, Kind::InvalidValue(problem)).with_path(Some(&at))
        };
        let checkpoint = Checkpoint::read(&at)?;
        let key = run_key(header, inputs).map_err(|e| e.with_path(Some(&path)))?;
        if checkpoint.run_key != key {
            let problem = format!(
                "written for another run (run key {:016x}, this run's is {key:016x}: scene, mesh, effect, seed, frames or backend differ)",
                checkpoint.run_key
            );
            return Err(refuse("run_key", problem));
        }
        if u64::from(checkpoint.state.frame_index) != checkpoint.frames {
            let problem = format!(
                "{} frames written but the state is at frame {}",
                checkpoint.frames, checkpoint.state.frame_index
            );
            return Err(refuse("frames", problem));
        }
        let mut file = OpenOptions::new().read(true).write(true).open(&partial).map_err(named_io(
            &partial,
            Location::Start,
            "partial file",
        ))?;
        let len = file.metadata().map_err(named_io(&partial, Location::Start, "partial file"))?.len();
        if len < checkpoint.trajectory_bytes {
            let kind = Kind::Truncated { needed: checkpoint.trajectory_bytes, available: len };
            return Err(TrajectoryError::new(Location::Start, "partial file", kind).with_path(Some(&partial)));
        }
        sim.restore(checkpoint.state).map_err(|e| refuse("state", e.to_string()))?;
        file.set_len(checkpoint.trajectory_bytes).map_err(named_io(&partial, Location::Start, "truncate"))?;
        file.seek(SeekFrom::End(0)).map_err(named_io(&partial, Location::Start, "seek"))?;
        let inner = TrajectoryWriter::continuing(BufWriter::new(file), header, checkpoint.frames, checkpoint.coder);
        Ok(Self { inner, staging: Staging::Resumable { partial, key }, path })
    }

    /// Makes the frames written so far durable and records `sim`'s state after them in
    /// `<path>.checkpoint` (atomically), so a killed run resumes here. Only for resumable
    /// writers.
    pub fn checkpoint(&mut self, sim: &mut WeatherSimulation) -> Result<(), TrajectoryError> {
        let Staging::Resumable { partial, key } = &self.staging else {
            let kind = Kind::InvalidValue("this writer is not resumable (create_resumable)".into());
            return Err(TrajectoryError::new(Location::Checkpoint, "writer", kind).with_path(Some(&self.path)));
        };
        let out = &mut self.inner.out;
        out.flush().map_err(named_io(partial, Location::Frame(self.inner.frames), "flush"))?;
        let file = out.get_ref();
        file.sync_data().map_err(named_io(partial, Location::Frame(self.inner.frames), "sync"))?;
        let trajectory_bytes = file.metadata().map_err(named_io(partial, Location::Checkpoint, "partial size"))?.len();
        let checkpoint = Checkpoint {
            run_key: *key,
            frames: self.inner.frames,
            trajectory_bytes,
            trajectory_version: self.inner.version(),
            coder: self.inner.compact.clone(),
            state: sim.state().map_err(|e| {
                TrajectoryError::new(Location::Checkpoint, "state", Kind::InvalidValue(e.to_string()))
                    .with_path(Some(&self.path))
            })?,
        };
        checkpoint.write_atomically(&checkpoint_path(&self.path))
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

    /// Writes the footer, syncs, and renames the file into place (a resumable run's
    /// checkpoint is deleted then); returns the frame count.
    pub fn finish(self) -> Result<u64, TrajectoryError> {
        let Self { inner, staging, path } = self;
        let named = |e: TrajectoryError| e.with_path(Some(&path));
        let frames = inner.frames_written();
        let buffered = inner.finish().map_err(named)?;
        let file = buffered.into_inner().map_err(|e| named(io(Location::Footer, "flush")(e.into_error())))?;
        file.sync_all().map_err(|e| named(io(Location::Footer, "sync")(e)))?;
        drop(file);
        match staging {
            Staging::Temp(temp) => temp.persist(&path).map_err(|e| named(io(Location::Footer, "rename")(e.error)))?,
            Staging::Resumable { partial, .. } => {
                std::fs::rename(&partial, &path).map_err(|e| named(io(Location::Footer, "rename")(e)))?;
                remove_if_present(&checkpoint_path(&path)).map_err(|e| named(io(Location::Checkpoint, "remove")(e)))?;
            }
        }
        Ok(frames)
    }
}

fn remove_if_present(path: &Path) -> std::io::Result<()> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
        _ => Ok(()),
    }
}
