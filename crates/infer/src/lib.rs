#![doc = include_str!("../README.md")]
//!
//! pih inference: a trained run directory turned into relative-position estimates.
//!
//! [`Estimator::from_run`] rebuilds the network and the preprocessing from what `train` saved
//! (refusing a run whose preprocessing hash does not match its spec) and
//! [`Estimator::estimate`] maps one RGB-D frame to `(alpha, r)` through the data crate's one
//! `preprocess` function. [`InsertGate`] opens after N consecutive "in" estimates (`docs/SPEC.md` §7).

mod estimator;
mod gate;
pub mod native;
pub mod publish;
pub mod stream;

pub use estimator::{
    CALIBRATION_FILE, Engine, Estimate, Estimator, InferError, PROFILE_FRAMES, SelfCheck, StepTime,
};
pub use gate::InsertGate;
pub use publish::Publisher;
// The frame sources live in the Burn-free `camera` crate (shared with `cell collect`).
#[cfg(feature = "realsense")]
pub use camera::realsense;
pub use camera::{
    CameraError, CellCamera, DatasetReplay, FrameSource, SourceFrame, SyntheticCamera, Truth,
};
