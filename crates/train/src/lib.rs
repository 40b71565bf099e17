#![doc = include_str!("../README.md")]

pub mod config;
mod error;
pub mod eval;
pub mod labels;
pub mod matrix;
pub mod plateau;
pub mod plots;
pub mod report;
pub mod run;
pub mod trainer;

pub use config::{LoadedConfig, TrainConfig};
pub use error::TrainError;
pub use run::{RunDir, RunManifest, latest_run, write_untrained};
pub use trainer::{RunOptions, RunSummary, train};
