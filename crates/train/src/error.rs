//! The train crate's error type.

use std::path::PathBuf;

/// Everything that can stop a training run, an evaluation or a matrix.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// A config file could not be read or parsed.
    #[error(transparent)]
    ConfigFile(#[from] model::config_file::ConfigFileError),
    /// A config value is out of range; names the file and the key.
    #[error("{}: `{key}` {reason}", path.display())]
    InvalidConfig {
        /// The config file.
        path: PathBuf,
        /// The dotted key.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// The dataset does not match the config.
    #[error("dataset {} does not match config {}: {reason}", dataset.display(), config.display())]
    Mismatch {
        /// The dataset folder.
        dataset: PathBuf,
        /// The config file (or run directory).
        config: PathBuf,
        /// What differs, naming both values.
        reason: String,
    },
    /// A data-crate error (dataset, synthesis, loader).
    #[error(transparent)]
    Data(#[from] data::DataError),
    /// A model-crate error (network, backend, weights).
    #[error(transparent)]
    Model(#[from] model::ModelError),
    /// A run of this name already has results, and neither `--resume` nor `--force` was
    /// given.
    #[error(
        "run {} already exists ({}): resume it with --resume {}, overwrite it with --force, or \
         choose another name (--set name=...)",
        dir.display(),
        if *finished { "finished" } else { "a partial run with a checkpoint" },
        dir.display()
    )]
    RunExists {
        /// The run directory.
        dir: PathBuf,
        /// It has a manifest (it finished), not only a checkpoint.
        finished: bool,
    },
    /// Reading or writing the run directory failed.
    #[error(transparent)]
    RunDir(#[from] rundir::RunError),
    /// A run directory is missing something or is inconsistent.
    #[error("run {}: {reason}", dir.display())]
    Run {
        /// The run directory.
        dir: PathBuf,
        /// What is wrong.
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
    /// The training loss became NaN or infinite: the run diverged (a learning rate too
    /// high, bad labels). Nothing of the diverged step was saved.
    #[error(
        "training diverged: loss {value} at epoch {epoch}, batch {batch}; nothing was saved \
         from this epoch (lower train.lr, or check the labels)"
    )]
    NonFiniteLoss {
        /// The epoch (from 1).
        epoch: usize,
        /// The batch within the epoch (from 1).
        batch: usize,
        /// The loss.
        value: f64,
    },
    /// The weight average (`train.ema_decay`) and the model it follows disagree.
    #[error("weight average (train.ema_decay): {reason}")]
    Ema {
        /// What differs.
        reason: String,
    },
    /// Writing a plot failed.
    #[error("plot {}: {reason}", path.display())]
    Plot {
        /// The plot file.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
}

impl TrainError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        TrainError::Io {
            path: path.into(),
            source,
        }
    }
}
