//! Errors of the splat readers and writers: every one names the file, the field and the
//! problem.

use std::fmt;
use std::path::PathBuf;

use super::SplatFormat;

/// A problem found while decoding bytes of a known (or suspected) format. It does not know
/// the file name; [`SplatError::Decode`] adds it.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodeError {
    /// The format being decoded.
    pub format: SplatFormat,
    /// The header field, property or stream concerned, when there is one.
    pub field: Option<String>,
    /// What is wrong, in words, with the offending value.
    pub problem: String,
}

impl DecodeError {
    /// An error about the file as a whole.
    pub fn new(format: SplatFormat, problem: impl Into<String>) -> Self {
        Self { format, field: None, problem: problem.into() }
    }

    /// An error about one field / property / stream.
    pub fn field(format: SplatFormat, field: impl Into<String>, problem: impl Into<String>) -> Self {
        Self { format, field: Some(field.into()), problem: problem.into() }
    }
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.field {
            Some(field) => write!(f, "{}: field `{}`: {}", self.format, field, self.problem),
            None => write!(f, "{}: {}", self.format, self.problem),
        }
    }
}

impl std::error::Error for DecodeError {}

/// Errors of the file-level readers and writers.
#[derive(Debug, thiserror::Error)]
pub enum SplatError {
    /// The file could not be opened, read or written.
    #[error("{path}: {action}: {source}", path = path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done ("cannot read", "cannot write", ...).
        action: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The content is not valid for its format.
    #[error("{path}: {source}", path = path.display())]
    Decode {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        #[source]
        source: DecodeError,
    },
    /// The content matches no supported format.
    #[error(
        "{path}: unrecognised splat file ({detail}); supported: INRIA PLY (ascii / binary), PlayCanvas compressed PLY, antimatter15 .splat, Niantic .spz (v2–v4)",
        path = path.display()
    )]
    UnknownFormat {
        /// The file.
        path: PathBuf,
        /// What was seen instead.
        detail: String,
    },
    /// The cloud cannot be written in the requested format.
    #[error("{path}: cannot write as {format}: {problem}", path = path.display())]
    Unwritable {
        /// The output file.
        path: PathBuf,
        /// The requested format.
        format: SplatFormat,
        /// Why.
        problem: String,
    },
}

impl SplatError {
    /// Attaches a path to a decode error.
    pub fn decode(path: impl Into<PathBuf>, source: DecodeError) -> Self {
        Self::Decode { path: path.into(), source }
    }
}
