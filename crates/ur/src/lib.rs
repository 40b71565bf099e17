#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

mod dashboard;
mod error;
pub mod registers;
mod robot;
pub mod rtde;
mod script;

pub use dashboard::{DashboardClient, GREETING};
pub use error::PortError;
pub use registers::{DRIVER_INPUTS, DRIVER_OUTPUTS, PIH_SERVO_SCRIPT, ServoMode};
pub use robot::{RobotAddress, RobotError, RobotSample, UrRobot};
pub use script::upload_script;
