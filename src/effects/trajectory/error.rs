//! Errors of reading and writing `.wtraj` files. Every error names the file (when known),
//! where in it — the start, the header, frame record N (0-based, in file order) or the
//! footer — the field, and what is wrong:
//!
//! ```text
//! run.wtraj: frame 12: field `positions`: count 5000 needs 60000 bytes but the record has 812 left
//! ```

use std::fmt;
use std::path::{Path, PathBuf};

use super::VERSION;

/// Where in a trajectory an error is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Location {
    /// The magic number and version.
    Start,
    /// The header record.
    Header,
    /// The record after N frame records: frame record N (0-based, in file order), or the
    /// footer when the damage comes before its tag could be checked.
    Frame(u64),
    /// The footer record.
    Footer,
    /// A checkpoint file of a resumable run ([`super::checkpoint`]).
    Checkpoint,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Start => f.write_str("file start"),
            Self::Header => f.write_str("header"),
            Self::Frame(i) => write!(f, "frame {i}"),
            Self::Footer => f.write_str("footer"),
            Self::Checkpoint => f.write_str("checkpoint"),
        }
    }
}

/// What is wrong.
#[derive(Debug, thiserror::Error)]
pub enum TrajectoryErrorKind {
    /// Reading or writing failed.
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// The file does not start with `WTRAJ\0\0\0`.
    #[error("not a .wtraj file: starts with {}, expected \"WTRAJ\\0\\0\\0\"", hex(found))]
    BadMagic {
        /// The first bytes.
        found: Vec<u8>,
    },
    /// A version this build cannot read.
    #[error("version {found}, this build reads {VERSION}")]
    UnsupportedVersion {
        /// The file's version.
        found: u32,
    },
    /// The file ends inside a record or before the footer.
    #[error("truncated: {needed} more bytes needed, only {available} left")]
    Truncated {
        /// Bytes the field needs.
        needed: u64,
        /// Bytes that were there.
        available: u64,
    },
    /// A record's length exceeds the hard cap (`MAX_RECORD_BYTES`): a corrupt length.
    #[error("record length {length} exceeds the limit of {limit} bytes (corrupt length)")]
    LengthTooLarge {
        /// The stored length.
        length: u64,
        /// The cap.
        limit: u64,
    },
    /// The stored checksum differs from the content's (corruption).
    #[error("checksum mismatch: stored {stored:#018x}, computed {computed:#018x} (the record is corrupt)")]
    ChecksumMismatch {
        /// Stored.
        stored: u64,
        /// Computed over the record.
        computed: u64,
    },
    /// A count needs more bytes than the record has left.
    #[error("count {count} needs {needed} bytes but the record has {remaining} left")]
    CountMismatch {
        /// The stored count.
        count: u64,
        /// Bytes it implies.
        needed: u64,
        /// Bytes left in the record.
        remaining: u64,
    },
    /// Bytes after the last field of a record, or after the footer.
    #[error("{extra} unexpected bytes after the last field")]
    TrailingBytes {
        /// How many.
        extra: u64,
    },
    /// A record of the wrong kind.
    #[error("expected a {expected} record, found tag {}", hex(found))]
    UnexpectedRecord {
        /// The tag found.
        found: Vec<u8>,
        /// What was expected.
        expected: &'static str,
    },
    /// The preset text is not UTF-8.
    #[error("preset text is not UTF-8 ({0})")]
    InvalidUtf8(std::str::Utf8Error),
    /// The preset text does not parse or validate.
    #[error("invalid preset: {0}")]
    InvalidPreset(String),
    /// A value out of range (non-finite frame, unknown flags, bad wetness cell, …).
    #[error("invalid value: {0}")]
    InvalidValue(String),
    /// The footer's frame count differs from the frames read.
    #[error("footer says {footer} frames, the file has {read}")]
    FrameCountMismatch {
        /// Stored in the footer.
        footer: u64,
        /// Frame records present.
        read: u64,
    },
    /// An earlier error stopped this reader or writer.
    #[error("stopped by an earlier error")]
    Stopped,
}

fn hex(bytes: &[u8]) -> String {
    let body: Vec<String> = bytes.iter().map(|b| format!("{b:02x}")).collect();
    format!("[{}]", body.join(" "))
}

/// An error with its place: file, location, field.
#[derive(Debug, thiserror::Error)]
#[error("{}: {location}: field `{field}`: {kind}", FileName(path.as_deref()))]
pub struct TrajectoryError {
    /// The file, when known.
    pub path: Option<PathBuf>,
    /// Where in the file.
    pub location: Location,
    /// The field being read or written (`magic`, `version`, `positions`, …).
    pub field: &'static str,
    /// What is wrong.
    pub kind: TrajectoryErrorKind,
}

struct FileName<'a>(Option<&'a Path>);

impl fmt::Display for FileName<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(p) => write!(f, "{}", p.display()),
            None => f.write_str("<trajectory stream>"),
        }
    }
}

impl TrajectoryError {
    /// An error at `location` in field `field`, file not yet known.
    pub fn new(location: Location, field: &'static str, kind: TrajectoryErrorKind) -> Self {
        Self { path: None, location, field, kind }
    }

    /// The same error, naming `path` (unless it already names a file).
    pub fn with_path(mut self, path: Option<&Path>) -> Self {
        if self.path.is_none() {
            self.path = path.map(Path::to_path_buf);
        }
        self
    }
}
