//! Safety layers, as a wrapper every command passes through.
//!
//! (Over 700 lines with a reason: `SafeCommand`'s constructor is private to this module, so
//! every layer that builds one lives here; some 550 lines are code, the rest are the tests
//! that fire each layer.)
//!
//! A [`SafeCommand`] can only be built inside this module, by [`SafetyGuard`]; the controller's
//! tick returns nothing else. So whatever a caller does, a pose reaches the robot only after:
//!
//! 1. **Input check**: NaN/inf in the wrench, the pose, the clock or an estimate → `Stop` (latched).
//! 2. **Wrench limits**: `|F| > max_force_n`, `|T| > max_torque_nm` or `|dF/dt| >
//!    max_force_rate_n_per_s` → `Retreat` along the tool's −z (out of the hole) by
//!    `retreat_distance_m`, then `Stop` (latched).
//! 3. **Deviation box**: the admittance deviation is clamped to `±max_deviation_m` per axis and
//!    `±max_deviation_rad` per rotation axis (with anti-windup), see [`SafetyGuard::clamp_deviation`].
//! 4. **Workspace box**: the commanded position is clamped into a box around the start pose
//!    (start-frame axes, half extents `workspace_half_extent_m`).
//! 5. **Speed and acceleration**: the commanded TCP motion is limited to `max_speed_m_per_s`,
//!    `max_accel_m_per_s2`, `max_angular_speed_rad_per_s`, `max_angular_accel_rad_per_s2`
//!    (braking-aware: the speed toward a target never exceeds `√(2·a·distance)`).
//!
//! Vision staleness (`max_estimate_age_s`) is applied by the controller when it reads an
//! estimate, and [`SafetyGuard::reseed`] makes every (re)start begin from the actual pose.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::admittance::Admittance;
use crate::trajectory::is_finite_pose;
use crate::{ControlError, Wrench};

/// The safety limits. Typical values are those of `configs/control/classic_pih.toml`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyLimits {
    /// Largest tip force before retreating (N). Typical 30 N.
    pub max_force_n: f64,
    /// Largest tip torque before retreating (N·m). Typical 2 N·m.
    pub max_torque_nm: f64,
    /// Largest rate of change of the filtered tip force before retreating (N/s). Typical 1500 N/s.
    pub max_force_rate_n_per_s: f64,
    /// TCP speed limit (m/s). Typical 0.1 m/s.
    pub max_speed_m_per_s: f64,
    /// TCP acceleration limit (m/s²). Typical 1 m/s².
    pub max_accel_m_per_s2: f64,
    /// TCP angular speed limit (rad/s). Typical 0.5 rad/s.
    pub max_angular_speed_rad_per_s: f64,
    /// TCP angular acceleration limit (rad/s²). Typical 5 rad/s².
    pub max_angular_accel_rad_per_s2: f64,
    /// Half extents of the workspace box around the start pose, start-frame axes (m). Typical
    /// `[0.05, 0.05, 0.1]`.
    pub workspace_half_extent_m: [f64; 3],
    /// Largest admittance deviation per translation axis (m). Typical 0.015 m.
    pub max_deviation_m: f64,
    /// Largest admittance deviation per rotation axis (rad). Typical 0.1 rad.
    pub max_deviation_rad: f64,
    /// Vision estimates older than this are ignored (s). Typical 0.2 s (6 frames at 30 Hz).
    pub max_estimate_age_s: f64,
    /// Vision estimates below this confidence are ignored (in `[0, 1]`). Typical 0.5.
    pub min_estimate_confidence: f64,
    /// How far to back off along the tool's −z after a wrench fault (m). Typical 0.01 m.
    pub retreat_distance_m: f64,
    /// Speed of that retreat (m/s). Typical 0.02 m/s.
    pub retreat_speed_m_per_s: f64,
}

impl Default for SafetyLimits {
    fn default() -> Self {
        Self {
            max_force_n: 30.0,
            max_torque_nm: 2.0,
            max_force_rate_n_per_s: 1500.0,
            max_speed_m_per_s: 0.1,
            max_accel_m_per_s2: 1.0,
            max_angular_speed_rad_per_s: 0.5,
            max_angular_accel_rad_per_s2: 5.0,
            workspace_half_extent_m: [0.05, 0.05, 0.1],
            max_deviation_m: 0.015,
            max_deviation_rad: 0.1,
            max_estimate_age_s: 0.2,
            min_estimate_confidence: 0.5,
            retreat_distance_m: 0.01,
            retreat_speed_m_per_s: 0.02,
        }
    }
}

impl SafetyLimits {
    /// Checks every limit is finite and positive (confidence in `[0, 1]`).
    pub fn validate(&self) -> Result<(), ControlError> {
        let positive = [
            ("max_force_n", self.max_force_n),
            ("max_torque_nm", self.max_torque_nm),
            ("max_force_rate_n_per_s", self.max_force_rate_n_per_s),
            ("max_speed_m_per_s", self.max_speed_m_per_s),
            ("max_accel_m_per_s2", self.max_accel_m_per_s2),
            (
                "max_angular_speed_rad_per_s",
                self.max_angular_speed_rad_per_s,
            ),
            (
                "max_angular_accel_rad_per_s2",
                self.max_angular_accel_rad_per_s2,
            ),
            (
                "workspace_half_extent_m[0]",
                self.workspace_half_extent_m[0],
            ),
            (
                "workspace_half_extent_m[1]",
                self.workspace_half_extent_m[1],
            ),
            (
                "workspace_half_extent_m[2]",
                self.workspace_half_extent_m[2],
            ),
            ("max_deviation_m", self.max_deviation_m),
            ("max_deviation_rad", self.max_deviation_rad),
            ("max_estimate_age_s", self.max_estimate_age_s),
            ("retreat_distance_m", self.retreat_distance_m),
            ("retreat_speed_m_per_s", self.retreat_speed_m_per_s),
        ];
        for (name, value) in positive {
            crate::error::positive(name, value)?;
        }
        if !(0.0..=1.0).contains(&self.min_estimate_confidence) {
            return Err(ControlError::InvalidParameter {
                name: "min_estimate_confidence",
                value: self.min_estimate_confidence,
                reason: "must be in [0, 1]",
            });
        }
        Ok(())
    }
}

/// What a command asks of the robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CommandKind {
    /// Track the pose (normal operation).
    Move,
    /// Hold the pose (task finished).
    Hold,
    /// Backing off after a wrench fault; track the pose.
    Retreat,
    /// Stop now (protective stop); the pose is the last safe command, for reference only.
    Stop,
}

/// Which motion limits shaped a command.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LimitsApplied {
    /// The linear or angular speed limit was active.
    pub speed: bool,
    /// The linear or angular acceleration limit was active.
    pub acceleration: bool,
    /// The workspace box clipped the position.
    pub workspace: bool,
    /// The admittance deviation box clipped the deviation.
    pub deviation: bool,
}

/// A command for the robot that has passed every safety layer. Only [`SafetyGuard`] makes one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafeCommand {
    world_from_tip: Isometry3<f64>,
    kind: CommandKind,
    limits: LimitsApplied,
}

impl SafeCommand {
    /// The commanded pose of the tip (TCP) in the world frame.
    pub fn world_from_tip(&self) -> &Isometry3<f64> {
        &self.world_from_tip
    }

    /// What the robot should do with it.
    pub fn kind(&self) -> CommandKind {
        self.kind
    }

    /// Which limits shaped it.
    pub fn limits(&self) -> LimitsApplied {
        self.limits
    }
}

/// Why the guard tripped.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SafetyFault {
    /// `|F|` above the limit (N).
    ForceLimit {
        /// The measured force magnitude (N).
        force_n: f64,
    },
    /// `|T|` above the limit (N·m).
    TorqueLimit {
        /// The measured torque magnitude (N·m).
        torque_nm: f64,
    },
    /// `|dF/dt|` above the limit (N/s).
    ForceRateLimit {
        /// The measured rate (N/s).
        rate_n_per_s: f64,
    },
    /// NaN or infinity in an input.
    NonFiniteInput {
        /// Which input.
        what: &'static str,
    },
}

impl SafetyFault {
    /// Wrench faults retreat before stopping; the others stop at once.
    pub fn retreats(&self) -> bool {
        matches!(
            self,
            SafetyFault::ForceLimit { .. }
                | SafetyFault::TorqueLimit { .. }
                | SafetyFault::ForceRateLimit { .. }
        )
    }
}

/// The guard's mode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GuardMode {
    /// Commands pass (limited).
    Normal,
    /// Backing off toward `target`.
    Retreat {
        /// Where the retreat ends (world frame).
        target: Isometry3<f64>,
    },
    /// Latched stop until the next [`SafetyGuard::reseed`].
    Stopped,
}

/// The safety wrapper: owns the last command and the limits.
#[derive(Clone, Debug)]
pub struct SafetyGuard {
    limits: SafetyLimits,
    period_s: f64,
    mode: GuardMode,
    world_from_start: Isometry3<f64>,
    last: Isometry3<f64>,
    previous_target: Isometry3<f64>,
    linear_velocity_m_per_s: Vector3<f64>,
    angular_velocity_rad_per_s: Vector3<f64>,
    previous_force_n: Option<Vector3<f64>>,
    seeded: bool,
}

impl SafetyGuard {
    /// A guard with `limits` for a loop running every `period_s`. It stays stopped until
    /// [`SafetyGuard::reseed`].
    pub fn new(limits: SafetyLimits, period_s: f64) -> Result<Self, ControlError> {
        limits.validate()?;
        crate::error::positive("period_s", period_s)?;
        Ok(Self {
            limits,
            period_s,
            mode: GuardMode::Stopped,
            world_from_start: Isometry3::identity(),
            last: Isometry3::identity(),
            previous_target: Isometry3::identity(),
            linear_velocity_m_per_s: Vector3::zeros(),
            angular_velocity_rad_per_s: Vector3::zeros(),
            previous_force_n: None,
            seeded: false,
        })
    }

    /// The limits in force.
    pub fn limits(&self) -> &SafetyLimits {
        &self.limits
    }

    /// The current mode.
    pub fn mode(&self) -> GuardMode {
        self.mode
    }

    /// The start pose the workspace box is centred on.
    pub fn world_from_start(&self) -> &Isometry3<f64> {
        &self.world_from_start
    }

    /// Re-seeds from the actual pose: the box is re-centred on it, the last command becomes it,
    /// velocities and the force history are cleared, and a latched stop is released. Call on
    /// every (re)start so the arm never rushes back to an old target.
    pub fn reseed(&mut self, world_from_tip_actual: &Isometry3<f64>) -> Result<(), ControlError> {
        if !is_finite_pose(world_from_tip_actual) {
            return Err(ControlError::NonFinite {
                what: "actual pose at start",
            });
        }
        self.world_from_start = *world_from_tip_actual;
        self.last = *world_from_tip_actual;
        self.previous_target = *world_from_tip_actual;
        self.linear_velocity_m_per_s = Vector3::zeros();
        self.angular_velocity_rad_per_s = Vector3::zeros();
        self.previous_force_n = None;
        self.mode = GuardMode::Normal;
        self.seeded = true;
        Ok(())
    }

    /// Picks up from the actual pose after a gap in the samples (a stalled loop, a lost
    /// package): the last command becomes the measured pose and the velocities and force
    /// history are cleared, so the next command is one rate-limited step from where the arm
    /// is, never the steps of the missed periods at once. The workspace box and a latched
    /// stop stay as they are.
    pub fn resync(&mut self, world_from_tip_actual: &Isometry3<f64>) {
        if !is_finite_pose(world_from_tip_actual) {
            return;
        }
        self.last = *world_from_tip_actual;
        self.previous_target = *world_from_tip_actual;
        self.linear_velocity_m_per_s = Vector3::zeros();
        self.angular_velocity_rad_per_s = Vector3::zeros();
        self.previous_force_n = None;
    }

    /// Errors when `world_from_goal` lies outside the workspace box.
    pub fn check_inside_workspace(
        &self,
        world_from_goal: &Isometry3<f64>,
    ) -> Result<(), ControlError> {
        let p = self
            .world_from_start
            .inverse_transform_point(&world_from_goal.translation.vector.into());
        for (i, axis) in ['x', 'y', 'z'].into_iter().enumerate() {
            if p[i].abs() > self.limits.workspace_half_extent_m[i] {
                return Err(ControlError::GoalOutsideWorkspace {
                    axis,
                    offset_m: p[i],
                    half_extent_m: self.limits.workspace_half_extent_m[i],
                });
            }
        }
        Ok(())
    }

    /// Checks the tip wrench against the force, torque and force-rate limits (also records the
    /// force for the next rate check). Returns the first limit exceeded.
    pub fn check_wrench(&mut self, tip: &Wrench) -> Option<SafetyFault> {
        let previous = self.previous_force_n.replace(tip.force_n);
        let force_n = tip.force_n.norm();
        if force_n > self.limits.max_force_n {
            return Some(SafetyFault::ForceLimit { force_n });
        }
        let torque_nm = tip.torque_nm.norm();
        if torque_nm > self.limits.max_torque_nm {
            return Some(SafetyFault::TorqueLimit { torque_nm });
        }
        if let Some(previous) = previous {
            let rate_n_per_s = (tip.force_n - previous).norm() / self.period_s;
            if rate_n_per_s > self.limits.max_force_rate_n_per_s {
                return Some(SafetyFault::ForceRateLimit { rate_n_per_s });
            }
        }
        None
    }

    /// Trips the guard: wrench faults start a retreat, the others stop at once. A guard that is
    /// already retreating or stopped stays so (a retreat is never restarted from further away).
    pub fn trip(&mut self, fault: SafetyFault) {
        if fault.retreats() {
            self.retreat();
        } else {
            self.stop();
        }
    }

    /// Starts backing off `retreat_distance_m` along the tool's −z from the last command, then
    /// stops. No effect when already retreating or stopped.
    pub fn retreat(&mut self) {
        if self.mode == GuardMode::Normal {
            let back = self.last.rotation * Vector3::new(0.0, 0.0, -self.limits.retreat_distance_m);
            let target = Isometry3::from_parts(
                Translation3::from(self.last.translation.vector + back),
                self.last.rotation,
            );
            // The retreat target is static: no feed-forward from the jump to it.
            self.previous_target = target;
            self.mode = GuardMode::Retreat { target };
        }
    }

    /// Latches a stop.
    pub fn stop(&mut self) {
        self.mode = GuardMode::Stopped;
        self.linear_velocity_m_per_s = Vector3::zeros();
        self.angular_velocity_rad_per_s = Vector3::zeros();
    }

    /// Clamps the admittance deviation into the deviation box; true when it clipped.
    pub fn clamp_deviation(&self, admittance: &mut Admittance) -> bool {
        let (m, r) = (self.limits.max_deviation_m, self.limits.max_deviation_rad);
        admittance.clamp_deviation(&[m, m, m, r, r, r])
    }

    /// The one way to get a command: `target` (with `kind` `Move` or `Hold`) in normal mode, the
    /// retreat path while retreating, a stop when stopped. Every moving command is clipped to
    /// the workspace box and rate-limited.
    pub fn command(&mut self, target: &Isometry3<f64>, kind: CommandKind) -> SafeCommand {
        if !self.seeded {
            self.mode = GuardMode::Stopped;
        }
        match self.mode {
            GuardMode::Stopped => self.stop_command(),
            GuardMode::Retreat { target: retreat } => {
                let limits = self.limited_motion(
                    &retreat,
                    self.limits
                        .retreat_speed_m_per_s
                        .min(self.limits.max_speed_m_per_s),
                );
                let reached = (self.last.translation.vector - retreat.translation.vector).norm()
                    < 1e-5
                    && self.linear_velocity_m_per_s.norm() < 1e-4;
                if reached {
                    self.stop();
                }
                SafeCommand {
                    world_from_tip: self.last,
                    kind: if reached {
                        CommandKind::Stop
                    } else {
                        CommandKind::Retreat
                    },
                    limits,
                }
            }
            GuardMode::Normal => {
                if !is_finite_pose(target) {
                    self.stop();
                    return self.stop_command();
                }
                let kind = if kind == CommandKind::Hold {
                    CommandKind::Hold
                } else {
                    CommandKind::Move
                };
                let limits = self.limited_motion(target, self.limits.max_speed_m_per_s);
                SafeCommand {
                    world_from_tip: self.last,
                    kind,
                    limits,
                }
            }
        }
    }

    fn stop_command(&self) -> SafeCommand {
        SafeCommand {
            world_from_tip: self.last,
            kind: CommandKind::Stop,
            limits: LimitsApplied::default(),
        }
    }

    /// Moves `self.last` one period toward `target` within the box and the motion limits.
    fn limited_motion(&mut self, target: &Isometry3<f64>, max_speed_m_per_s: f64) -> LimitsApplied {
        let mut applied = LimitsApplied::default();
        let dt = self.period_s;
        // Workspace box, in the start frame.
        let mut p_start = self
            .world_from_start
            .inverse_transform_point(&target.translation.vector.into());
        for (p, h) in p_start
            .coords
            .iter_mut()
            .zip(self.limits.workspace_half_extent_m)
        {
            if p.abs() > h {
                *p = p.clamp(-h, h);
                applied.workspace = true;
            }
        }
        let p_target = (self.world_from_start * p_start).coords;

        // Linear: feed-forward the target's own velocity, brake on the remaining lag.
        let v_target = clamp_norm(
            (p_target - self.previous_target.translation.vector) / dt,
            max_speed_m_per_s,
        );
        let lag = p_target - self.last.translation.vector - v_target * dt;
        let (v, speed, accel) = limit_step(
            &v_target,
            &lag,
            &self.linear_velocity_m_per_s,
            max_speed_m_per_s,
            self.limits.max_accel_m_per_s2,
            dt,
        );
        // Angular, the same on rotation vectors (world frame).
        let w_target = clamp_norm(
            (target.rotation * self.previous_target.rotation.inverse()).scaled_axis() / dt,
            self.limits.max_angular_speed_rad_per_s,
        );
        let angular_lag =
            (target.rotation * self.last.rotation.inverse()).scaled_axis() - w_target * dt;
        let (w, a_speed, a_accel) = limit_step(
            &w_target,
            &angular_lag,
            &self.angular_velocity_rad_per_s,
            self.limits.max_angular_speed_rad_per_s,
            self.limits.max_angular_accel_rad_per_s2,
            dt,
        );
        applied.speed = speed || a_speed;
        applied.acceleration = accel || a_accel;
        self.linear_velocity_m_per_s = v;
        self.angular_velocity_rad_per_s = w;
        self.previous_target = Isometry3::from_parts(Translation3::from(p_target), target.rotation);
        self.last = Isometry3::from_parts(
            Translation3::from(self.last.translation.vector + v * dt),
            UnitQuaternion::from_scaled_axis(w * dt) * self.last.rotation,
        );
        applied
    }
}

/// `v` scaled down to norm `max` when longer.
fn clamp_norm(v: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n = v.norm();
    if n > max { v * (max / n) } else { v }
}

/// Fraction of the acceleration limit the braking profile plans with; the rest absorbs the
/// discretisation so a stop never overshoots.
const BRAKING_RESERVE: f64 = 0.8;

/// One period of a braking-aware rate limiter. The wanted velocity is the target's own
/// velocity plus the velocity that closes the remaining `lag` in one period, the latter capped
/// so the command can still stop within the lag at `BRAKING_RESERVE·a` (the discrete stopping
/// distance from `v` is `v²/2a + v·dt/2`); it is then limited in change (`a·dt`) and in
/// magnitude (`v_max`). Returns (velocity, speed limit hit, acceleration limit hit).
fn limit_step(
    v_target: &Vector3<f64>,
    lag: &Vector3<f64>,
    previous: &Vector3<f64>,
    v_max: f64,
    a_max: f64,
    dt: f64,
) -> (Vector3<f64>, bool, bool) {
    let a = BRAKING_RESERVE * a_max;
    let half_step = 0.5 * a * dt;
    let braking = (half_step * half_step + 2.0 * a * lag.norm()).sqrt() - half_step;
    let wanted = v_target + clamp_norm(lag / dt, braking);
    let mut dv = wanted - previous;
    let accel_hit = dv.norm() > a_max * dt * (1.0 + 1e-9);
    if accel_hit {
        dv *= a_max * dt / dv.norm();
    }
    let mut v = previous + dv;
    let speed_hit = v.norm() > v_max * (1.0 + 1e-9);
    if speed_hit {
        v *= v_max / v.norm();
    }
    (v, speed_hit, accel_hit)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn guard() -> SafetyGuard {
        let mut g = SafetyGuard::new(SafetyLimits::default(), 0.002).unwrap();
        g.reseed(&Isometry3::identity()).unwrap();
        g
    }

    fn at(x: f64, y: f64, z: f64) -> Isometry3<f64> {
        Isometry3::translation(x, y, z)
    }

    #[test]
    fn small_smooth_motion_passes_unchanged() {
        let mut g = guard();
        // 0.01 m/s ramping up slowly: below every limit.
        let mut x = 0.0;
        for k in 0..100 {
            x += 0.00002 * f64::from(k.min(10)) / 10.0;
            let c = g.command(&at(x, 0.0, 0.0), CommandKind::Move);
            assert_eq!(c.kind(), CommandKind::Move);
            assert_eq!(c.limits(), LimitsApplied::default(), "tick {k}");
            assert!((c.world_from_tip().translation.x - x).abs() < 1e-12);
        }
    }

    #[test]
    fn speed_and_acceleration_limits_fire() {
        let mut g = guard();
        // A far target: first the acceleration limit, then the speed limit.
        let c = g.command(&at(0.04, 0.0, 0.0), CommandKind::Move);
        assert!(c.limits().acceleration);
        let v1 = c.world_from_tip().translation.x / 0.002;
        assert!((v1 - 1.0 * 0.002).abs() < 1e-9, "v after one tick {v1}");
        let mut last = c;
        let mut speeds = Vec::new();
        let mut prev_x = last.world_from_tip().translation.x;
        for _ in 0..200 {
            last = g.command(&at(0.04, 0.0, 0.0), CommandKind::Move);
            let x = last.world_from_tip().translation.x;
            speeds.push((x - prev_x) / 0.002);
            prev_x = x;
        }
        assert!(speeds.iter().all(|&v| v <= 0.1 + 1e-12));
        assert!(
            speeds.iter().any(|&v| (v - 0.1).abs() < 1e-9),
            "speed limit reached"
        );
        for w in speeds.windows(2) {
            assert!((w[1] - w[0]).abs() <= 1.0 * 0.002 + 1e-9, "accel limit");
        }
        // It arrives without overshooting by more than a few micrometres.
        for _ in 0..2000 {
            last = g.command(&at(0.04, 0.0, 0.0), CommandKind::Move);
            assert!(last.world_from_tip().translation.x <= 0.04 + 1e-9);
        }
        assert!((last.world_from_tip().translation.x - 0.04).abs() < 1e-5);
    }

    #[test]
    fn angular_limits_fire() {
        let mut g = guard();
        let target = Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0),
        );
        let mut prev = 0.0;
        let mut hit_speed = false;
        for _ in 0..2000 {
            let c = g.command(&target, CommandKind::Move);
            let angle = c.world_from_tip().rotation.angle();
            assert!((angle - prev) / 0.002 <= 0.5 + 1e-9);
            hit_speed |= c.limits().speed;
            prev = angle;
        }
        assert!(hit_speed);
        assert!((prev - 1.0).abs() < 1e-4);
    }

    #[test]
    fn workspace_box_clips_the_target() {
        let mut g = guard();
        assert!(g.check_inside_workspace(&at(0.0, 0.0, 0.09)).is_ok());
        let err = g.check_inside_workspace(&at(0.0, 0.2, 0.0)).unwrap_err();
        assert!(
            matches!(err, ControlError::GoalOutsideWorkspace { axis: 'y', .. }),
            "{err}"
        );
        let mut last = None;
        for _ in 0..3000 {
            last = Some(g.command(&at(0.0, 0.2, 0.0), CommandKind::Move));
        }
        let c = last.unwrap();
        assert!(c.limits().workspace);
        assert!((c.world_from_tip().translation.y - 0.05).abs() < 1e-6);
    }

    #[test]
    fn force_limit_retreats_then_stops() {
        let mut g = guard();
        let z0 = g
            .command(&at(0.0, 0.0, 0.001), CommandKind::Move)
            .world_from_tip()
            .translation
            .z;
        let w = Wrench::new(Vector3::new(0.0, 0.0, -31.0), Vector3::zeros());
        let fault = g.check_wrench(&w).unwrap();
        assert!(
            matches!(fault, SafetyFault::ForceLimit { force_n } if (force_n - 31.0).abs() < 1e-12)
        );
        g.trip(fault);
        let start_z = g
            .command(&at(0.0, 0.0, 0.5), CommandKind::Move)
            .world_from_tip()
            .translation
            .z;
        let mut kinds = Vec::new();
        let mut z = start_z;
        for _ in 0..2000 {
            let c = g.command(&at(0.0, 0.0, 0.5), CommandKind::Move); // the target is ignored
            assert!(
                c.world_from_tip().translation.z <= z + 1e-12,
                "moves back only"
            );
            z = c.world_from_tip().translation.z;
            kinds.push(c.kind());
        }
        assert_eq!(kinds[0], CommandKind::Retreat);
        assert_eq!(*kinds.last().unwrap(), CommandKind::Stop);
        assert!(
            (z - (z0 - 0.01)).abs() < 1e-5,
            "retreated 10 mm from {z0}: z = {z}"
        );
        // Latched: a later normal target still stops.
        assert_eq!(
            g.command(&at(0.0, 0.0, 0.0), CommandKind::Move).kind(),
            CommandKind::Stop
        );
        // Re-seeding releases it, from the actual pose.
        g.reseed(&at(0.0, 0.0, z)).unwrap();
        let c = g.command(&at(0.0, 0.0, z), CommandKind::Move);
        assert_eq!(c.kind(), CommandKind::Move);
        assert!((c.world_from_tip().translation.z - z).abs() < 1e-15);
    }

    #[test]
    fn torque_and_force_rate_limits_fire() {
        let mut g = guard();
        let t = Wrench::new(Vector3::zeros(), Vector3::new(0.0, 2.5, 0.0));
        assert!(matches!(
            g.check_wrench(&t),
            Some(SafetyFault::TorqueLimit { .. })
        ));
        let mut g = guard();
        assert!(g.check_wrench(&Wrench::ZERO).is_none());
        // 5 N in one 2 ms tick = 2500 N/s > 1500 N/s.
        let step = Wrench::new(Vector3::new(0.0, 0.0, -5.0), Vector3::zeros());
        match g.check_wrench(&step) {
            Some(SafetyFault::ForceRateLimit { rate_n_per_s }) => {
                assert!((rate_n_per_s - 2500.0).abs() < 1e-9)
            }
            other => panic!("expected rate fault, got {other:?}"),
        }
        // The same force held is fine.
        assert!(g.check_wrench(&step).is_none());
    }

    #[test]
    fn non_finite_target_or_fault_stops_at_once() {
        let mut g = guard();
        let mut bad = at(0.0, 0.0, 0.0);
        bad.translation.vector.y = f64::NAN;
        assert_eq!(g.command(&bad, CommandKind::Move).kind(), CommandKind::Stop);
        let mut g = guard();
        g.trip(SafetyFault::NonFiniteInput { what: "wrench" });
        let c = g.command(&at(0.0, 0.0, 0.0), CommandKind::Move);
        assert_eq!(c.kind(), CommandKind::Stop);
        assert!(is_finite_pose(c.world_from_tip()));
    }

    #[test]
    fn unseeded_guard_only_stops_and_reseed_rejects_nan() {
        let mut g = SafetyGuard::new(SafetyLimits::default(), 0.002).unwrap();
        assert_eq!(
            g.command(&at(0.0, 0.0, 0.0), CommandKind::Move).kind(),
            CommandKind::Stop
        );
        let mut bad = at(0.0, 0.0, 0.0);
        bad.translation.vector.x = f64::INFINITY;
        assert!(g.reseed(&bad).is_err());
    }

    #[test]
    fn deviation_box_clamps_the_admittance() {
        let g = guard();
        let mut adm = Admittance::new(crate::AdmittanceParams::default(), 0.002).unwrap();
        for _ in 0..5000 {
            adm.step(&[10.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
            g.clamp_deviation(&mut adm);
        }
        let d = adm.deviation();
        assert!((d[0] - 0.015).abs() < 1e-12);
        assert!((d[5] - 0.1).abs() < 1e-12);
    }

    #[test]
    fn invalid_limits_are_rejected() {
        let l = SafetyLimits {
            max_speed_m_per_s: 0.0,
            ..SafetyLimits::default()
        };
        assert!(SafetyGuard::new(l, 0.002).is_err());
        let l = SafetyLimits {
            min_estimate_confidence: 1.5,
            ..SafetyLimits::default()
        };
        assert!(l.validate().is_err());
    }
}
