//! The robot as the controller sees it: a state to read each period and a [`SafeCommand`] to
//! send. Only [`crate::SafetyGuard`] makes a `SafeCommand`, so whatever implements [`Robot`]
//! can be sure every motion it is asked for went through the safety layers.
//!
//! Implemented by the UR driver (`control::ur`, feature `ur`) and by the simulator crate's
//! in-process contact simulation; [`crate::run_insertion`] drives either.

use nalgebra::Isometry3;

use crate::{ControlError, SafeCommand, VirtualSensor, VirtualSensorCalibration, Wrench};

/// One sample of the robot's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// The robot's clock (s): monotonic, one control period between samples.
    pub time_s: f64,
    /// The measured TCP (the calibrated peg tip) in the world (robot base) frame.
    pub world_from_tip: Isometry3<f64>,
    /// The raw F/T reading in the sensor frame (N, N·m): bias, payload weight and noise
    /// included; the controller compensates it.
    pub wrench_sensor: Wrench,
}

/// A robot the insertion controller can drive, one control period at a time.
///
/// [`read`](Robot::read) blocks until the next sample (a real robot's 500 Hz clock, or one
/// simulation step). The other calls set what the robot does until the next sample.
pub trait Robot {
    /// Why the robot could not be read or commanded (a lost link, a protective stop, ...).
    type Error: std::error::Error + Send + Sync + 'static;

    /// The next state sample.
    fn read(&mut self) -> Result<RobotState, Self::Error>;

    /// Moves toward `command`'s target. A [`crate::CommandKind::Stop`] command stops the
    /// robot as [`stop`](Robot::stop) does.
    fn servo(&mut self, command: &SafeCommand) -> Result<(), Self::Error>;

    /// Holds the last target (no new motion).
    fn hold(&mut self) -> Result<(), Self::Error>;

    /// Stops: decelerate and leave servo control. Called on every fault.
    fn stop(&mut self) -> Result<(), Self::Error>;
}

/// A robot in free space that goes exactly where it is told, one period after each command,
/// and whose F/T sensor reads only its payload's weight (no contact, no noise): for tests,
/// examples and dry runs of a controller config. It cannot fail.
#[derive(Debug, Clone)]
pub struct FreeSpaceRobot {
    sensor: VirtualSensor,
    calibration: VirtualSensorCalibration,
    pose: Isometry3<f64>,
    period_s: f64,
    time_s: f64,
    servos: u64,
}

impl FreeSpaceRobot {
    /// A robot at `pose` with the payload and mount of `calibration`, sampled every
    /// `period_s`.
    pub fn new(
        calibration: VirtualSensorCalibration,
        pose: Isometry3<f64>,
        period_s: f64,
    ) -> Result<Self, ControlError> {
        Ok(Self {
            sensor: VirtualSensor::new(calibration)?,
            calibration,
            pose,
            period_s,
            time_s: 0.0,
            servos: 0,
        })
    }

    /// Where the TCP is.
    pub fn pose(&self) -> &Isometry3<f64> {
        &self.pose
    }

    /// The servo commands it was sent.
    pub fn servos(&self) -> u64 {
        self.servos
    }
}

impl Robot for FreeSpaceRobot {
    type Error = std::convert::Infallible;

    fn read(&mut self) -> Result<RobotState, Self::Error> {
        self.time_s += self.period_s;
        let world_from_sensor =
            self.pose.rotation * self.calibration.sensor_from_tip.rotation.inverse();
        Ok(RobotState {
            time_s: self.time_s,
            world_from_tip: self.pose,
            wrench_sensor: self.sensor.gravity_wrench(&world_from_sensor),
        })
    }

    fn servo(&mut self, command: &SafeCommand) -> Result<(), Self::Error> {
        self.pose = *command.world_from_tip();
        self.servos += 1;
        Ok(())
    }

    fn hold(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }

    fn stop(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}
