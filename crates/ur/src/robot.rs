//! The UR e-Series driver: RTDE for state and targets, pih's URScript program on the script
//! port for the servo, protective and emergency stops checked on every sample.
//!
//! Poses are UR's own pose vectors `[x, y, z, rx, ry, rz]` (m, rotation vector in rad, base
//! frame), so the crate needs no linear-algebra library; `control` converts them.

use std::time::{Duration, Instant};

use crate::registers::{
    DRIVER_INPUTS, DRIVER_OUTPUTS, PIH_SERVO_SCRIPT, RUNNING_OUTPUT, ServoMode, TRIAL_OUTPUT,
};
use crate::rtde::{ConnectOptions, RobotStatus, RtdeClient, RtdeError, SafetyStatus, Value};
use crate::{PortError, upload_script};

/// Errors of the robot connection.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RobotError {
    /// The RTDE link failed.
    #[error(transparent)]
    Rtde(#[from] RtdeError),
    /// The script port failed.
    #[error(transparent)]
    Port(#[from] PortError),
    /// The robot reports a protective or safeguard stop.
    #[error("the robot is in a protective stop ({0:?})")]
    ProtectiveStop(SafetyStatus),
    /// The robot reports an emergency stop, a violation or a fault.
    #[error("the robot is emergency-stopped or faulted ({0:?})")]
    EmergencyStop(SafetyStatus),
    /// A sample lacks a field the driver asked for.
    #[error("the robot's data package has no {0}")]
    MissingField(&'static str),
    /// pih's program did not report itself running within the timeout.
    #[error("pih's servo program did not start on the robot within {timeout_s} s")]
    ProgramNotRunning {
        /// How long the driver waited (s).
        timeout_s: f64,
    },
    /// A target pose had a NaN or an infinity; the driver stopped the program instead.
    #[error("refused a non-finite target pose {0:?}; the servo program was told to stop")]
    NonFiniteTarget([f64; 6]),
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

/// One sample of the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotSample {
    /// Controller time (s).
    pub time_s: f64,
    /// TCP pose in the base frame, `[x, y, z, rx, ry, rz]`.
    pub tcp_pose: [f64; 6],
    /// Raw F/T reading in the sensor frame, `[fx, fy, fz, tx, ty, tz]` (N, N·m).
    pub ft_raw_wrench: [f64; 6],
    /// Robot status bits.
    pub robot: RobotStatus,
    /// Safety status bits.
    pub safety: SafetyStatus,
    /// pih's program reports itself running.
    pub program_running: bool,
    /// The trial a simulated cell has set up (0 on a robot).
    pub trial: i32,
}

/// A connected robot running pih's servo program.
#[derive(Debug)]
pub struct UrRobot {
    rtde: RtdeClient,
    last_pose: [f64; 6],
    script_addr: String,
    timeout: Duration,
}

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
        self.last_pose = first.tcp_pose;
        self.write(ServoMode::Hold, self.last_pose)?;
        upload_script(&self.script_addr, PIH_SERVO_SCRIPT, self.timeout)?;
        let started = Instant::now();
        loop {
            let sample = self.read()?;
            self.last_pose = sample.tcp_pose;
            self.write(ServoMode::Hold, self.last_pose)?;
            if sample.program_running {
                return Ok(());
            }
            if started.elapsed() > self.timeout {
                return Err(RobotError::ProgramNotRunning {
                    timeout_s: self.timeout.as_secs_f64(),
                });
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
        Ok(RobotSample {
            time_s: s
                .timestamp_s()
                .ok_or(RobotError::MissingField("timestamp"))?,
            tcp_pose: s
                .actual_tcp_pose()
                .ok_or(RobotError::MissingField("actual_TCP_pose"))?,
            ft_raw_wrench: s
                .ft_raw_wrench()
                .ok_or(RobotError::MissingField("ft_raw_wrench"))?,
            robot: s
                .robot_status()
                .ok_or(RobotError::MissingField("robot_status_bits"))?,
            safety,
            // By the table's names: `output_int_register(n)` would format a name per tick.
            program_running: s.get_i32(RUNNING_OUTPUT).ok() == Some(1),
            trial: s.get_i32(TRIAL_OUTPUT).unwrap_or(0),
        })
    }

    fn write(&mut self, mode: ServoMode, pose: [f64; 6]) -> Result<(), RobotError> {
        // Once per control tick: a fixed array in DRIVER_INPUTS order, no allocation.
        let values = [
            Value::Int32(mode.register()),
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

    /// Streams the target TCP pose `[x, y, z, rx, ry, rz]` to the servo program. A
    /// non-finite pose is never sent: the program is told to stop and the call fails.
    pub fn servo(&mut self, tcp_pose: [f64; 6]) -> Result<(), RobotError> {
        if tcp_pose.iter().any(|v| !v.is_finite()) {
            self.stop()?;
            return Err(RobotError::NonFiniteTarget(tcp_pose));
        }
        self.last_pose = tcp_pose;
        self.write(ServoMode::Servo, tcp_pose)
    }

    /// Holds the last target.
    pub fn hold(&mut self) -> Result<(), RobotError> {
        self.write(ServoMode::Hold, self.last_pose)
    }

    /// Stops the servo program (it decelerates and exits).
    pub fn stop(&mut self) -> Result<(), RobotError> {
        self.write(ServoMode::Stop, self.last_pose)
    }
}
