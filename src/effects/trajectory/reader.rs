//! The streaming `.wtraj` reader, with checked lengths: a record's length is bounded by
//! [`MAX_RECORD_BYTES`] (else [`Kind::LengthTooLarge`]) and by the bytes left in the file when
//! its size is known (else [`Kind::Truncated`]) before any buffer is sized from it, the payload is read incrementally, and its checksum is verified
//! before it is parsed. A [`TrajectorySummary`] is accumulated as frames are read.

use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use super::codec::{Decoder, decode_frame, decode_header, record_checksum};
use super::compact::CompactState;
use super::error::{Location, TrajectoryError, TrajectoryErrorKind as Kind};
use super::summary::TrajectorySummary;
use super::{
    FrameRecord, MAGIC, MAX_RECORD_BYTES, OLDEST_READABLE_VERSION, TAG_FOOTER, TAG_FRAME, TAG_HEADER, TrajectoryHeader,
    VERSION,
};

/// Bytes a record has besides its payload: tag (4) + length (8) + checksum (8).
const RECORD_OVERHEAD: u64 = 4 + 8 + 8;
/// Initial payload buffer when the stream's size is unknown (1 MiB): the buffer then grows
/// with the data actually received, never to a length merely claimed.
const UNKNOWN_SIZE_INITIAL_BUFFER: u64 = 1 << 20;

/// Where the reader is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Reading,
    Done,
    Stopped,
}

/// A byte source that counts what it has consumed.
#[derive(Debug)]
struct Stream<R: Read> {
    input: R,
    size: Option<u64>,
    position: u64,
}

impl<R: Read> Stream<R> {
    /// Fills `buf` as far as the stream allows; returns the bytes read.
    fn fill(&mut self, buf: &mut [u8], location: Location, field: &'static str) -> Result<usize, TrajectoryError> {
        let mut got = 0;
        while got < buf.len() {
            match self.input.read(&mut buf[got..]) {
                Ok(0) => break,
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(TrajectoryError::new(location, field, Kind::Io(e))),
            }
        }
        self.position += got as u64;
        Ok(got)
    }

    fn exact<const N: usize>(&mut self, location: Location, field: &'static str) -> Result<[u8; N], TrajectoryError> {
        let mut buf = [0u8; N];
        let got = self.fill(&mut buf, location, field)?;
        if got < N {
            return Err(truncated(location, field, N as u64, got as u64));
        }
        Ok(buf)
    }

    /// Bytes left in the stream, when its size is known.
    fn left(&self) -> Option<u64> {
        self.size.map(|s| s.saturating_sub(self.position))
    }

    /// Reads one framed record and verifies its checksum; returns its tag and payload.
    fn record(&mut self, location: Location) -> Result<([u8; 4], Vec<u8>), TrajectoryError> {
        let mut tag = [0u8; 4];
        let got = self.fill(&mut tag, location, "record tag")?;
        if got < tag.len() {
            return Err(truncated(location, "record tag", RECORD_OVERHEAD, got as u64));
        }
        let length = u64::from_le_bytes(self.exact(location, "record length")?);
        if length > MAX_RECORD_BYTES {
            let kind = Kind::LengthTooLarge { length, limit: MAX_RECORD_BYTES };
            return Err(TrajectoryError::new(location, "record length", kind));
        }
        // With the size known, a length beyond the end of the file is a truncation, found
        // before any buffer is sized from it.
        if let Some(left) = self.left()
            && length.saturating_add(8) > left
        {
            return Err(truncated(location, "payload", length + 8, left));
        }
        let payload = self.payload(length, location)?;
        let stored = u64::from_le_bytes(self.exact(location, "checksum")?);
        let computed = record_checksum(tag, &payload);
        if stored != computed {
            return Err(TrajectoryError::new(location, "checksum", Kind::ChecksumMismatch { stored, computed }));
        }
        Ok((tag, payload))
    }

    /// Reads a payload of a bounded `length`.
    fn payload(&mut self, length: u64, location: Location) -> Result<Vec<u8>, TrajectoryError> {
        let initial = if self.size.is_some() { length } else { length.min(UNKNOWN_SIZE_INITIAL_BUFFER) };
        let mut payload = Vec::with_capacity(initial as usize);
        let got = (&mut self.input)
            .take(length)
            .read_to_end(&mut payload)
            .map_err(|e| TrajectoryError::new(location, "payload", Kind::Io(e)))?;
        self.position += got as u64;
        if (got as u64) < length {
            return Err(truncated(location, "payload", length, got as u64));
        }
        Ok(payload)
    }
}

fn truncated(location: Location, field: &'static str, needed: u64, available: u64) -> TrajectoryError {
    TrajectoryError::new(location, field, Kind::Truncated { needed, available })
}

/// Reads a trajectory frame by frame. Every error names the file (when known), the location
/// and the field; after an error, later calls fail with [`Kind::Stopped`].
#[derive(Debug)]
pub struct TrajectoryReader<R: Read> {
    stream: Stream<R>,
    path: Option<PathBuf>,
    header: TrajectoryHeader,
    frames: u64,
    state: State,
    summary: TrajectorySummary,
    /// The format version of the file.
    version: u32,
    /// Version 3's frame-to-frame coder state.
    compact: CompactState,
}

impl TrajectoryReader<BufReader<File>> {
    /// Opens a trajectory file and reads its header (lengths are bounded by the file size).
    pub fn open(path: impl AsRef<Path>) -> Result<Self, TrajectoryError> {
        let path = path.as_ref();
        let fail = |field, e| TrajectoryError::new(Location::Start, field, Kind::Io(e)).with_path(Some(path));
        let file = File::open(path).map_err(|e| fail("file", e))?;
        let size = file.metadata().map_err(|e| fail("file size", e))?.len();
        Self::with_source(BufReader::new(file), Some(path), Some(size))
    }
}

impl<R: Read> TrajectoryReader<R> {
    /// Reads the header of a stream of unknown size and name (lengths are bounded by
    /// [`MAX_RECORD_BYTES`]).
    pub fn new(reader: R) -> Result<Self, TrajectoryError> {
        Self::with_source(reader, None, None)
    }

    /// Reads the header of `reader`; `path` names it in errors, `size` (bytes) bounds lengths.
    pub fn with_source(reader: R, path: Option<&Path>, size: Option<u64>) -> Result<Self, TrajectoryError> {
        let mut stream = Stream { input: reader, size, position: 0 };
        let (version, header) = read_preamble(&mut stream).map_err(|e| e.with_path(path))?;
        let path = path.map(Path::to_path_buf);
        Ok(Self {
            stream,
            path,
            header,
            frames: 0,
            state: State::Reading,
            summary: TrajectorySummary::default(),
            version,
            compact: CompactState::default(),
        })
    }

    /// The header.
    pub fn header(&self) -> &TrajectoryHeader {
        &self.header
    }

    /// The file's format version (2 or 3).
    pub fn version(&self) -> u32 {
        self.version
    }

    /// The file, when known.
    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }

    /// Frame records read so far.
    pub fn frames_read(&self) -> u64 {
        self.frames
    }

    /// Statistics of the frames read so far.
    pub fn summary(&self) -> &TrajectorySummary {
        &self.summary
    }

    /// The next frame; `Ok(None)` after the footer has been read and verified.
    pub fn next_frame(&mut self) -> Result<Option<FrameRecord>, TrajectoryError> {
        match self.state {
            State::Done => return Ok(None),
            State::Stopped => {
                let location = Location::Frame(self.frames);
                return Err(TrajectoryError::new(location, "reader", Kind::Stopped).with_path(self.path.as_deref()));
            }
            State::Reading => {}
        }
        let result = self.read_next();
        self.state = match &result {
            Ok(Some(_)) => State::Reading,
            Ok(None) => State::Done,
            Err(_) => State::Stopped,
        };
        result.map_err(|e| e.with_path(self.path.as_deref()))
    }

    fn read_next(&mut self) -> Result<Option<FrameRecord>, TrajectoryError> {
        let location = Location::Frame(self.frames);
        let (tag, payload) = self.stream.record(location)?;
        match tag {
            TAG_FRAME => {
                let compact = (self.version >= 3).then_some((&self.header.frame, &mut self.compact));
                let frame = decode_frame(&payload, location, self.header.flags, compact)?;
                self.summary.add(&frame);
                self.frames += 1;
                Ok(Some(frame))
            }
            TAG_FOOTER => {
                self.check_footer(&payload)?;
                Ok(None)
            }
            other => Err(TrajectoryError::new(
                location,
                "record tag",
                Kind::UnexpectedRecord { found: other.to_vec(), expected: "frame (FRAM) or footer (FOOT)" },
            )),
        }
    }

    fn check_footer(&mut self, payload: &[u8]) -> Result<(), TrajectoryError> {
        let mut d = Decoder::new(payload, Location::Footer);
        let footer = d.footer_count()?;
        d.finish("frame_count")?;
        if footer != self.frames {
            let kind = Kind::FrameCountMismatch { footer, read: self.frames };
            return Err(TrajectoryError::new(Location::Footer, "frame_count", kind));
        }
        let mut probe = [0u8; 1];
        if self.stream.fill(&mut probe, Location::Footer, "end of file")? > 0 {
            let extra = self.stream.left().map_or(1, |left| left + 1);
            return Err(TrajectoryError::new(Location::Footer, "end of file", Kind::TrailingBytes { extra }));
        }
        Ok(())
    }
}

/// Reads and checks the magic, the version (2 or 3) and the header record.
fn read_preamble<R: Read>(stream: &mut Stream<R>) -> Result<(u32, TrajectoryHeader), TrajectoryError> {
    let mut magic = [0u8; 8];
    let got = stream.fill(&mut magic, Location::Start, "magic")?;
    if magic[..got] != MAGIC[..got] {
        return Err(TrajectoryError::new(Location::Start, "magic", Kind::BadMagic { found: magic[..got].to_vec() }));
    }
    if got < MAGIC.len() {
        return Err(truncated(Location::Start, "magic", MAGIC.len() as u64, got as u64));
    }
    let version = u32::from_le_bytes(stream.exact(Location::Start, "version")?);
    if !(OLDEST_READABLE_VERSION..=VERSION).contains(&version) {
        return Err(TrajectoryError::new(Location::Start, "version", Kind::UnsupportedVersion { found: version }));
    }
    let (tag, payload) = stream.record(Location::Header)?;
    if tag != TAG_HEADER {
        let kind = Kind::UnexpectedRecord { found: tag.to_vec(), expected: "header (HEAD)" };
        return Err(TrajectoryError::new(Location::Header, "record tag", kind));
    }
    Ok((version, decode_header(&payload)?))
}

/// Reads a whole trajectory file and returns its header and statistics (`sim-stats`).
pub fn summarize_trajectory(path: impl AsRef<Path>) -> Result<(TrajectoryHeader, TrajectorySummary), TrajectoryError> {
    let mut reader = TrajectoryReader::open(path)?;
    while reader.next_frame()?.is_some() {}
    let TrajectoryReader { header, summary, .. } = reader;
    Ok((header, summary))
}
