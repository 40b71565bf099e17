#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

mod admittance;
mod config;
mod controller;
mod error;
mod expm;
mod filter;
pub mod friction;
mod insertion;
mod robot;
mod safety;
mod state_machine;
mod trajectory;
#[cfg(feature = "ur")]
pub mod ur;
mod virtual_sensor;
mod vision;
mod wrench;

pub use admittance::{Admittance, AdmittanceParams, Axis, AxisModel, DEFAULT_PERIOD_S};
pub use config::{ControlConfig, TimingConfig, TuningRecord, VirtualSensorConfig};
pub use controller::{InsertionController, TickInput, TickOutput};
pub use error::ControlError;
pub use filter::LowPassFilter;
pub use friction::FrictionConfig;
pub use insertion::{
    BIAS_SAMPLES, InsertionError, InsertionRun, InsertionTick, run_insertion,
    run_insertion_observed,
};
pub use robot::{FreeSpaceRobot, Robot, RobotState};
pub use safety::{
    CommandKind, GuardMode, LimitsApplied, SafeCommand, SafetyFault, SafetyGuard, SafetyLimits,
};
pub use state_machine::{
    EstimateStatus, InsertLateral, InsertionConfig, InsertionStateMachine, LateralSource, Phase,
    Signals, TRANSITION_LOG_CAPACITY, TransitionEvent, TransitionReason,
};
pub use trajectory::{
    MinJerk, compliant_pose, deviation_between, is_finite_pose, min_jerk_scaling,
};
pub use virtual_sensor::{VirtualSensor, VirtualSensorCalibration};
pub use vision::{EstimateSource, NoVision, VisionEstimate};
pub use wrench::Wrench;
