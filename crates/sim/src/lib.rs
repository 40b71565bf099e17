#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

pub mod cell;
mod contact;
mod episode;
mod noise;
#[cfg(feature = "rerun")]
pub mod record;
pub mod trials;
pub mod tuning;

pub use cell::{
    CameraArgs, CameraSettings, CellAddresses, CellOptions, CellServer, PROTECTIVE_STOP_FORCE_N,
    SimCell, TrialCase, TrialReport,
};
pub use contact::{ContactSim, FtSensorModel, SimTask, TaskErrors};
pub use episode::{
    ContactRobot, EpisodeOutcome, OffsetEstimates, evaluation_seeds, run_episode, run_episode_with,
};
pub use noise::{EstimateNoise, NoisyEstimates};
