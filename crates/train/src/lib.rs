#![doc = include_str!("../README.md")]

pub mod config;
pub mod datasets;
pub mod ema;
mod error;
pub mod eval;
pub mod generalise;
pub mod labels;
pub mod matrix;
pub mod plateau;
pub mod plots;
pub mod report;
pub mod reproduce;
pub mod trainer;

pub use config::{LoadedConfig, TrainConfig};
pub use error::TrainError;
pub use rundir::{RunDir, RunManifest, latest_run, write_untrained};
pub use trainer::{RunOptions, RunSummary, train};
