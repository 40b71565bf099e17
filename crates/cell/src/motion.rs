//! Guarded free-space motion for the cell's own routines (teach, calibrate, collect): every
//! pose goes through `control`'s [`SafetyGuard`] (speed and acceleration limits, the workspace
//! box around the start, force limits), the arm is stopped on any fault, and a Ctrl-C flag is
//! honoured on every tick.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use control::{
    CommandKind, LowPassFilter, Robot, RobotState, SafetyGuard, SafetyLimits, VirtualSensor,
    VirtualSensorCalibration, Wrench,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::CellError;

/// How far from its goal a settled move may end (m): more means the arm did not follow (its
/// program stopped, a collision).
const REACH_TOLERANCE_M: f64 = 0.001;

/// Readings averaged for the F/T bias while the arm stands still (0.1 s at 500 Hz).
const BIAS_SAMPLES: usize = 50;

/// Cutoff of the low-pass filter on the wrench the guarded moves watch (Hz): the simulator's
/// model of a UR5e's raw F/T noise (1.75 N per sample, `sim::FtSensorModel::UR5E`) comes out
/// at about 0.3 N, still a 32 ms response for moves of a few mm/s.
pub const WRENCH_CUTOFF_HZ: f64 = 5.0;

/// When the arm counts as settled: the mean measured TCP position of the last half of
/// `window_s` is less than `speed_m_per_s × window_s / 2` from that of the first half (means,
/// so the robot's measurement noise does not read as motion).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settle {
    /// Speed below which the arm is still (m/s).
    pub speed_m_per_s: f64,
    /// Window the speed is measured over (s).
    pub window_s: f64,
    /// Longest wait (s) before [`CellError::NotSettled`].
    pub timeout_s: f64,
}

impl Default for Settle {
    fn default() -> Self {
        Self {
            speed_m_per_s: 0.0005,
            window_s: 0.2,
            timeout_s: 5.0,
        }
    }
}

/// A robot driven through a [`SafetyGuard`], one control period per tick.
pub struct Mover<'r, R: Robot + ?Sized> {
    robot: &'r mut R,
    guard: SafetyGuard,
    period_s: f64,
    state: RobotState,
    bias: Wrench,
    interrupt: Option<Arc<AtomicBool>>,
    /// Measured TCP positions of the recent ticks (settle window).
    recent: Vec<Vector3<f64>>,
    /// The low-pass filter on the raw wrench ([`WRENCH_CUTOFF_HZ`]) and its output.
    filter: LowPassFilter,
    filtered: Wrench,
    /// `control`'s sensor model when the payload's weight is compensated: its bias is
    /// `bias` less the payload's weight where `bias` was taken.
    payload: Option<VirtualSensor>,
}

impl<'r, R: Robot + ?Sized> Mover<'r, R> {
    /// Takes over `robot`: holds it still for the F/T bias, and re-seeds the guard (its
    /// workspace box is centred on the pose now) with `limits` at the robot's `period_s`.
    pub fn new(
        robot: &'r mut R,
        limits: SafetyLimits,
        period_s: f64,
        interrupt: Option<Arc<AtomicBool>>,
    ) -> Result<Self, CellError> {
        let guard = SafetyGuard::new(limits, period_s)?;
        let filter = LowPassFilter::new(WRENCH_CUTOFF_HZ, period_s)?;
        let state = robot.read().map_err(CellError::robot)?;
        let mut mover = Self {
            robot,
            guard,
            period_s,
            state,
            bias: Wrench::ZERO,
            interrupt,
            recent: Vec::new(),
            filter,
            filtered: Wrench::ZERO,
            payload: None,
        };
        mover.rebias()?;
        mover.guard.reseed(&mover.state.world_from_tip)?;
        Ok(mover)
    }

    /// Takes the payload's weight out of the wrench at every orientation (gravity
    /// compensation, `control::VirtualSensor`'s): without it a turned tool reads its
    /// payload's weight moving between the sensor's axes as a contact force. `cal` is the
    /// control config's (sensor pose in the tool, payload mass and centre of mass, gravity).
    pub fn compensate_payload(&mut self, cal: VirtualSensorCalibration) -> Result<(), CellError> {
        let mut sensor = VirtualSensor::new(cal)?;
        sensor.zero_bias(&self.bias, &self.world_from_sensor(&sensor));
        self.payload = Some(sensor);
        Ok(())
    }

    /// The sensor's orientation now, by the calibration's sensor pose in the tool.
    fn world_from_sensor(&self, sensor: &VirtualSensor) -> UnitQuaternion<f64> {
        self.state.world_from_tip.rotation * sensor.calibration().sensor_from_tip.rotation.inverse()
    }

    /// The last sample.
    pub fn state(&self) -> &RobotState {
        &self.state
    }

    /// The F/T reading, low-pass filtered ([`WRENCH_CUTOFF_HZ`]), minus the bias taken at the
    /// start (sensor frame); with [`compensate_payload`](Self::compensate_payload), minus the
    /// change of the payload's weight since the bias too.
    pub fn wrench_change(&self) -> Wrench {
        match &self.payload {
            Some(sensor) => sensor.compensate(&self.filtered, &self.world_from_sensor(sensor)),
            None => self.filtered - self.bias,
        }
    }

    /// The F/T bias taken at the start (sensor frame).
    pub fn bias(&self) -> Wrench {
        self.bias
    }

    /// Measures the F/T bias again where the arm holds now (out of contact), averaging
    /// 50 readings (0.1 s): a strain-gauge sensor's bias drifts (about half a newton over ten
    /// seconds in the simulator's UR5e model, whose drift time is an assumption), so a guarded
    /// move that follows others re-zeroes first.
    pub fn rebias(&mut self) -> Result<Wrench, CellError> {
        let mut sum = [0.0; 6];
        for _ in 0..BIAS_SAMPLES {
            self.check_interrupt()?;
            self.robot.hold().map_err(CellError::robot)?;
            self.state = self.robot.read().map_err(|e| {
                self.stop_quietly();
                CellError::robot(e)
            })?;
            for (s, v) in sum.iter_mut().zip(self.state.wrench_sensor.to_array()) {
                *s += v;
            }
        }
        self.bias = Wrench::from_array(sum.map(|s| s / BIAS_SAMPLES as f64));
        // The filter starts again at the bias: the next ticks read no spurious change.
        self.filter.reset();
        self.filtered = self.filter.apply(&self.bias);
        self.rezero_payload();
        Ok(self.bias)
    }

    /// Replaces the F/T bias, e.g. with one measured out of contact before the peg went into
    /// a hole (the tool's orientation, and so the payload's weight in the sensor, unchanged).
    pub fn set_bias(&mut self, bias: Wrench) {
        self.bias = bias;
        self.rezero_payload();
    }

    /// The payload model's bias from `bias`, at the orientation now.
    fn rezero_payload(&mut self) {
        if let Some(mut sensor) = self.payload.take() {
            sensor.zero_bias(&self.bias, &self.world_from_sensor(&sensor));
            self.payload = Some(sensor);
        }
    }

    /// Gives the robot back.
    pub fn into_robot(self) -> &'r mut R {
        self.robot
    }

    /// Errors when `goal` lies outside the guard's workspace box (around the start pose).
    pub fn check_reachable(&self, goal: &Isometry3<f64>) -> Result<(), CellError> {
        Ok(self.guard.check_inside_workspace(goal)?)
    }

    /// Stops the arm and fails with [`CellError::Interrupted`] once the Ctrl-C flag is raised.
    fn check_interrupt(&mut self) -> Result<(), CellError> {
        if self
            .interrupt
            .as_ref()
            .is_some_and(|f| f.load(Ordering::SeqCst))
        {
            self.stop();
            return Err(CellError::Interrupted);
        }
        Ok(())
    }

    /// Stops the arm (best effort: the link may be what failed).
    pub fn stop(&mut self) {
        let _ = self.robot.stop();
    }

    /// One control period toward `target`; returns whether the guard's command has reached it.
    pub fn tick(&mut self, target: &Isometry3<f64>) -> Result<bool, CellError> {
        self.check_interrupt()?;
        let command = self.guard.command(target, CommandKind::Move);
        if command.kind() == CommandKind::Stop {
            self.stop();
            return Err(CellError::Safety("the safety guard stopped the arm".into()));
        }
        self.robot.servo(&command).map_err(|e| {
            self.stop_quietly();
            CellError::robot(e)
        })?;
        self.state = self.robot.read().map_err(|e| {
            self.stop_quietly();
            CellError::robot(e)
        })?;
        self.filtered = self.filter.apply(&self.state.wrench_sensor);
        let change = self.wrench_change();
        if let Some(fault) = self.guard.check_wrench(&change) {
            self.stop();
            return Err(CellError::Safety(format!(
                "{fault:?} at TCP {:?} (m)",
                self.state.world_from_tip.translation.vector.as_slice()
            )));
        }
        let p = self.state.world_from_tip.translation.vector;
        self.recent.push(p);
        let window = ((1.0 / self.period_s).ceil() as usize).max(2);
        if self.recent.len() > 4 * window {
            self.recent.drain(..self.recent.len() - window);
        }
        let commanded = command.world_from_tip();
        Ok(
            (commanded.translation.vector - target.translation.vector).norm() < 1e-6
                && commanded.rotation.angle_to(&target.rotation) < 1e-6,
        )
    }

    fn stop_quietly(&mut self) {
        let _ = self.robot.stop();
    }

    /// Moves through `target` (a waypoint): ticks until the guard's command has reached it,
    /// without waiting for the arm to settle there.
    pub fn travel_to(&mut self, target: &Isometry3<f64>) -> Result<(), CellError> {
        self.check_reachable(target)?;
        let distance =
            (self.state.world_from_tip.translation.vector - target.translation.vector).norm();
        let limits = self.guard.limits();
        let travel_s = distance / limits.max_speed_m_per_s
            + 2.0 * limits.max_speed_m_per_s / limits.max_accel_m_per_s2
            + 1.0;
        let max_ticks = (travel_s / self.period_s).ceil() as usize;
        for _ in 0..max_ticks {
            if self.tick(target)? {
                return Ok(());
            }
        }
        self.stop();
        Err(CellError::NotSettled {
            timeout_s: travel_s,
            speed_mm_s: f64::NAN,
        })
    }

    /// Moves to `target` in a straight line (speed- and acceleration-limited by the guard),
    /// then waits until the arm is still ([`Settle`]); returns the settled sample.
    pub fn move_to(
        &mut self,
        target: &Isometry3<f64>,
        settle: &Settle,
    ) -> Result<RobotState, CellError> {
        self.check_reachable(target)?;
        let distance = (self.state.world_from_tip.translation.vector - target.translation.vector)
            .norm()
            + self
                .state
                .world_from_tip
                .rotation
                .angle_to(&target.rotation)
                * 0.1;
        // Generous: the guard's speed limit plus its acceleration ramps, then the settle time.
        let limits = self.guard.limits();
        let travel_s = distance / limits.max_speed_m_per_s
            + 2.0 * limits.max_speed_m_per_s / limits.max_accel_m_per_s2
            + 1.0;
        let mut ticks = 0usize;
        let max_ticks = ((travel_s + settle.timeout_s) / self.period_s).ceil() as usize;
        while !self.tick(target)? {
            ticks += 1;
            if ticks > max_ticks {
                self.stop();
                return Err(CellError::NotSettled {
                    timeout_s: travel_s + settle.timeout_s,
                    speed_mm_s: f64::NAN,
                });
            }
        }
        let settled = self.settle(target, settle)?;
        let off_m = (settled.world_from_tip.translation.vector - target.translation.vector).norm();
        if off_m > REACH_TOLERANCE_M {
            self.stop();
            return Err(CellError::NotReached {
                off_mm: off_m * 1e3,
            });
        }
        Ok(settled)
    }

    /// Holds `target` until the measured TCP moved less than the settle speed over the
    /// window.
    pub fn settle(
        &mut self,
        target: &Isometry3<f64>,
        settle: &Settle,
    ) -> Result<RobotState, CellError> {
        let window = ((settle.window_s / self.period_s).ceil() as usize).max(2);
        self.recent.clear();
        let max_ticks = (settle.timeout_s / self.period_s).ceil() as usize;
        let mut speed = f64::NAN;
        for _ in 0..max_ticks.max(window + 1) {
            self.tick(target)?;
            if self.recent.len() >= window {
                let last = &self.recent[self.recent.len() - window..];
                let half = window / 2;
                let mean = |ps: &[Vector3<f64>]| {
                    ps.iter().fold(Vector3::zeros(), |a, p| a + p) / ps.len() as f64
                };
                let moved = (mean(&last[half..]) - mean(&last[..half])).norm();
                speed = moved / (half as f64 * self.period_s);
                if speed < settle.speed_m_per_s {
                    return Ok(self.state);
                }
            }
        }
        self.stop();
        Err(CellError::NotSettled {
            timeout_s: settle.timeout_s,
            speed_mm_s: speed * 1e3,
        })
    }

    /// The mean measured TCP position over `samples` ticks holding `target` (the rotation of
    /// the last sample): a still arm's pose with its measurement noise averaged down.
    pub fn mean_pose(
        &mut self,
        target: &Isometry3<f64>,
        samples: usize,
    ) -> Result<Isometry3<f64>, CellError> {
        let mut sum = Vector3::zeros();
        let n = samples.max(1);
        for _ in 0..n {
            self.tick(target)?;
            sum += self.state.world_from_tip.translation.vector;
        }
        Ok(Isometry3::from_parts(
            Translation3::from(sum / n as f64),
            self.state.world_from_tip.rotation,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use control::ControlConfig;

    #[test]
    fn a_turned_tool_reads_no_contact_once_the_payload_is_compensated() {
        let cal = ControlConfig::default().virtual_sensor.calibration();
        let start = Isometry3::translation(0.4, 0.0, 0.3);
        // 20° about the base's x: the 0.8 kg payload's weight moves between the sensor's axes.
        let turned = Isometry3::from_parts(
            start.translation,
            UnitQuaternion::from_euler_angles(20f64.to_radians(), 0.0, 0.0),
        );
        let change_after_turn = |compensate: bool| {
            let mut robot = control::FreeSpaceRobot::new(cal, start, 0.002).unwrap();
            let limits = SafetyLimits::default();
            let mut mover = Mover::new(&mut robot, limits, 0.002, None).unwrap();
            if compensate {
                mover.compensate_payload(cal).unwrap();
            }
            mover.move_to(&turned, &Settle::default()).unwrap();
            // Let the filter settle on the last reading.
            for _ in 0..500 {
                mover.tick(&turned).unwrap();
            }
            mover.wrench_change().force_n.norm()
        };
        let raw = change_after_turn(false);
        let compensated = change_after_turn(true);
        // 0.8 kg × 9.81 m/s² × 2 sin(10°) ≈ 2.7 N of apparent force without compensation.
        assert!(raw > 2.0, "uncompensated {raw} N");
        assert!(compensated < 1e-6, "compensated {compensated} N");
    }
}
