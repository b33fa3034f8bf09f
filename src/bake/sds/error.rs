//! Why a CogVideoX export cannot be used: every error names the file (and graph, tensor or
//! field) and what was expected against what was found.

use std::path::PathBuf;

use crate::bake::BakeError;

/// An error of the Video-SDS guidance (see the module notes).
#[derive(Debug, thiserror::Error)]
pub enum VideoSdsError {
    /// A file could not be read.
    #[error("{path}: {action}: {source}", path = path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        action: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A file the manifest lists is not there.
    #[error("{path}: missing ({what}, listed in {manifest})", path = path.display(), manifest = manifest.display())]
    MissingFile {
        /// The file that should be there.
        path: PathBuf,
        /// What it is (e.g. "graph vae_encoder").
        what: String,
        /// The manifest that lists it.
        manifest: PathBuf,
    },
    /// A `.npy` file this reader refuses.
    #[error("{path}: not a .npy array this reader takes: {reason}", path = path.display())]
    Npy {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A manifest field with the wrong value.
    #[error("{path}: {field}: expected {expected}, found {found}", path = path.display())]
    Manifest {
        /// The manifest (or the file the field describes).
        path: PathBuf,
        /// The field, e.g. `graphs.vae_encoder.inputs[0].shape`.
        field: String,
        /// What it should be.
        expected: String,
        /// What it is.
        found: String,
    },
    /// A file whose size or sha256 differs from the manifest's.
    #[error(
        "{path}: {what} is {found}, the manifest lists {expected}: the file is truncated, corrupt or from another export (re-export the folder)",
        path = path.display()
    )]
    FileMismatch {
        /// The file.
        path: PathBuf,
        /// `size` or `sha256`.
        what: &'static str,
        /// The manifest's value.
        expected: String,
        /// The file's.
        found: String,
    },
    /// The onnxruntime library is missing or unusable (the message says how to install it).
    #[error("{0}")]
    Runtime(String),
    /// onnxruntime refused a graph file.
    #[error("graph {graph} ({path}): onnxruntime cannot load it: {message}", path = path.display())]
    Session {
        /// The graph's role, e.g. `vae_encoder`.
        graph: String,
        /// Its file.
        path: PathBuf,
        /// onnxruntime's message.
        message: String,
    },
    /// A graph's real inputs or outputs differ from what the manifest declares.
    #[error(
        "graph {graph} ({path}): {tensor}: the graph has {found}, the manifest declares {expected} (the file does not belong to this manifest: re-export the folder)",
        path = path.display()
    )]
    GraphIo {
        /// The graph's role.
        graph: String,
        /// Its file.
        path: PathBuf,
        /// The tensor (e.g. `input frames`), or `inputs` / `outputs` for the name lists.
        tensor: String,
        /// The manifest's declaration.
        expected: String,
        /// The graph's.
        found: String,
    },
    /// A graph failed while running or returned something unexpected.
    #[error("graph {graph}: {message}")]
    Run {
        /// The graph's role.
        graph: String,
        /// What went wrong.
        message: String,
    },
    /// The inputs of a guidance call do not fit the export (named in the message).
    #[error("{0}")]
    Input(String),
}

impl From<VideoSdsError> for BakeError {
    fn from(e: VideoSdsError) -> Self {
        BakeError::Guidance(e.to_string())
    }
}
