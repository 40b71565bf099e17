//! The model crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong building, loading or saving a network.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// Writing a file failed (named in the error).
    #[error(transparent)]
    Write(#[from] data::DataError),
    /// A config value is out of range.
    #[error("invalid model config: `{key}` {reason}")]
    InvalidConfig {
        /// The config key.
        key: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The input tensor has the wrong shape.
    #[error("input of shape {found:?} does not fit: {reason}")]
    InputShape {
        /// The shape that was passed.
        found: Vec<usize>,
        /// What was expected.
        reason: String,
    },
    /// The requested backend was not compiled into this build.
    #[error("backend `{backend}` is not in this build: rebuild with `--features {feature}`")]
    BackendUnavailable {
        /// The backend asked for.
        backend: &'static str,
        /// The cargo feature that enables it.
        feature: &'static str,
    },
    /// Reading or writing a weights file failed.
    #[error("{}: {reason}", path.display())]
    Record {
        /// The file.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
    /// A state dict lacks tensors the network needs.
    #[error("{}: missing tensor(s) {}", path.display(), names.join(", "))]
    MissingTensors {
        /// The state-dict file.
        path: PathBuf,
        /// Network paths with no source tensor.
        names: Vec<String>,
    },
    /// A state-dict tensor does not fit the network.
    #[error("{}: tensor `{name}`: {reason}", path.display())]
    BadTensor {
        /// The state-dict file.
        path: PathBuf,
        /// The tensor's path in the network.
        name: String,
        /// Shape mismatch or other reason.
        reason: String,
    },
    /// The config is not one whose backbone torchvision weights fit.
    #[error("torchvision import needs the `rgb` variant at width 1.0: {reason}")]
    ImportUnsupported {
        /// Why the config does not fit.
        reason: String,
    },
    /// An I/O error on a file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
}

impl ModelError {
    /// A record error of in-memory bytes, now naming the file they came from or go to.
    pub(crate) fn at(self, path: &std::path::Path) -> Self {
        match self {
            ModelError::Record { reason, .. } => ModelError::Record {
                path: path.to_path_buf(),
                reason,
            },
            other => other,
        }
    }
}
