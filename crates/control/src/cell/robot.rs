//! The UR5e driver: RTDE for state and targets, pih's URScript program on the script port
//! for the servo, protective and emergency stops checked on every sample.

use std::time::Duration;

use nalgebra::Isometry3;

use super::{CellError, PIH_SERVO_SCRIPT, pose_from_vector, pose_to_vector, upload_script};
use crate::Wrench;
use crate::rtde::{ConnectOptions, RobotStatus, RtdeClient, RtdeError, SafetyStatus, Value};

/// Errors of the robot connection.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RobotError {
    /// The RTDE link failed.
    #[error(transparent)]
    Rtde(#[from] RtdeError),
    /// The script port failed.
    #[error(transparent)]
    Cell(#[from] CellError),
    /// The robot reports a protective or safeguard stop.
    #[error("the robot is in a protective stop ({0:?})")]
    ProtectiveStop(SafetyStatus),
    /// The robot reports an emergency stop, a violation or a fault.
    #[error("the robot is emergency-stopped or faulted ({0:?})")]
    EmergencyStop(SafetyStatus),
    /// A sample lacks a field the driver asked for.
    #[error("the robot's data package has no {0}")]
    MissingField(&'static str),
    /// pih's program did not start within the timeout.
    #[error("pih's servo program is not running on the robot (output_int_register_0 = {0})")]
    ProgramNotRunning(i32),
}

/// Where the robot listens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotAddress {
    /// Host name or IP.
    pub host: String,
    /// RTDE (30004).
    pub rtde_port: u16,
    /// Secondary script port (30002).
    pub script_port: u16,
}

impl RobotAddress {
    /// The standard ports of a UR controller at `host`.
    pub fn ur(host: &str) -> Self {
        Self {
            host: host.to_owned(),
            rtde_port: 30004,
            script_port: 30002,
        }
    }
}

/// The outputs the driver reads.
pub const DRIVER_OUTPUTS: [&str; 7] = [
    "timestamp",
    "actual_TCP_pose",
    "ft_raw_wrench",
    "robot_status_bits",
    "safety_status_bits",
    "output_int_register_0",
    "output_int_register_1",
];

/// The inputs the driver writes: the mode register and the target pose.
pub const DRIVER_INPUTS: [&str; 7] = [
    "input_int_register_0",
    "input_double_register_0",
    "input_double_register_1",
    "input_double_register_2",
    "input_double_register_3",
    "input_double_register_4",
    "input_double_register_5",
];

/// One sample of the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotSample {
    /// Controller time (s).
    pub time_s: f64,
    /// TCP pose in the base frame.
    pub world_from_tip: Isometry3<f64>,
    /// Raw F/T reading in the sensor frame.
    pub wrench_sensor: Wrench,
    /// Robot status bits.
    pub robot: RobotStatus,
    /// Safety status bits.
    pub safety: SafetyStatus,
    /// pih's program reports itself running.
    pub program_running: bool,
    /// `output_int_register_1`: the trial a simulated cell has set up (0 on a robot).
    pub trial: i32,
}

/// A connected robot.
#[derive(Debug)]
pub struct UrRobot {
    rtde: RtdeClient,
    last_pose: [f64; 6],
    script_addr: String,
    timeout: Duration,
}

/// Servo-program modes (input_int_register_0), as in `urscript/pih_servo.script`.
const MODE_HOLD: i32 = 0;
const MODE_SERVO: i32 = 1;
const MODE_STOP: i32 = 2;

impl UrRobot {
    /// Connects RTDE at 500 Hz, uploads pih's servo program and waits until it runs.
    pub fn connect(addr: &RobotAddress, timeout: Duration) -> Result<Self, RobotError> {
        let rtde = RtdeClient::connect(
            (addr.host.as_str(), addr.rtde_port),
            ConnectOptions {
                frequency_hz: 500.0,
                outputs: DRIVER_OUTPUTS.iter().map(|s| (*s).to_owned()).collect(),
                inputs: DRIVER_INPUTS.iter().map(|s| (*s).to_owned()).collect(),
                timeout,
            },
        )?;
        let mut robot = Self {
            rtde,
            last_pose: [0.0; 6],
            script_addr: format!("{}:{}", addr.host, addr.script_port),
            timeout,
        };
        robot.start_program()?;
        Ok(robot)
    }

    /// Uploads pih's servo program (again) and waits, holding, until it reports running.
    pub fn start_program(&mut self) -> Result<(), RobotError> {
        let first = self.read()?;
        self.last_pose = pose_to_vector(&first.world_from_tip);
        self.write(MODE_HOLD, self.last_pose)?;
        upload_script(&self.script_addr, PIH_SERVO_SCRIPT, self.timeout)?;
        let started = std::time::Instant::now();
        loop {
            let sample = self.read()?;
            self.last_pose = pose_to_vector(&sample.world_from_tip);
            self.write(MODE_HOLD, self.last_pose)?;
            if sample.program_running {
                return Ok(());
            }
            if started.elapsed() > self.timeout {
                return Err(RobotError::ProgramNotRunning(0));
            }
        }
    }

    /// The next sample (blocks until the robot sends it); a protective or emergency stop is
    /// an error.
    pub fn read(&mut self) -> Result<RobotSample, RobotError> {
        let s = self.rtde.receive()?;
        let safety = s
            .safety_status()
            .ok_or(RobotError::MissingField("safety_status_bits"))?;
        if safety.emergency_stop
            || safety.robot_emergency_stop
            || safety.system_emergency_stop
            || safety.violation
            || safety.fault
        {
            return Err(RobotError::EmergencyStop(safety));
        }
        if safety.protective_stop || safety.safeguard_stop {
            return Err(RobotError::ProtectiveStop(safety));
        }
        let pose = s
            .actual_tcp_pose()
            .ok_or(RobotError::MissingField("actual_TCP_pose"))?;
        let wrench = s
            .ft_raw_wrench()
            .ok_or(RobotError::MissingField("ft_raw_wrench"))?;
        Ok(RobotSample {
            time_s: s
                .timestamp_s()
                .ok_or(RobotError::MissingField("timestamp"))?,
            world_from_tip: pose_from_vector(&pose),
            wrench_sensor: Wrench::from_array(wrench),
            robot: s
                .robot_status()
                .ok_or(RobotError::MissingField("robot_status_bits"))?,
            safety,
            program_running: s.output_int_register(0) == Some(1),
            trial: s.output_int_register(1).unwrap_or(0),
        })
    }

    fn write(&mut self, mode: i32, pose: [f64; 6]) -> Result<(), RobotError> {
        // Once per control tick: a fixed array, no allocation.
        let values = [
            Value::Int32(mode),
            Value::Double(pose[0]),
            Value::Double(pose[1]),
            Value::Double(pose[2]),
            Value::Double(pose[3]),
            Value::Double(pose[4]),
            Value::Double(pose[5]),
        ];
        self.rtde.send(&values)?;
        Ok(())
    }

    /// Streams `target` to the servo program.
    pub fn servo(&mut self, target: &Isometry3<f64>) -> Result<(), RobotError> {
        let pose = pose_to_vector(target);
        if pose.iter().any(|v| !v.is_finite()) {
            return self.stop();
        }
        self.last_pose = pose;
        self.write(MODE_SERVO, pose)
    }

    /// Holds the last target.
    pub fn hold(&mut self) -> Result<(), RobotError> {
        self.write(MODE_HOLD, self.last_pose)
    }

    /// Stops the servo program (it decelerates and exits).
    pub fn stop(&mut self) -> Result<(), RobotError> {
        self.write(MODE_STOP, self.last_pose)
    }
}
