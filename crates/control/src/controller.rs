//! The insertion controller: one call per control period turns the F/T reading, the robot pose
//! and the latest vision estimate into a [`SafeCommand`].
//!
//! Per tick: input check → gravity/bias compensation → low-pass → virtual sensor (Eq 12) →
//! wrench limits → estimate freshness → state machine → friction (Eq 13 or visual) → admittance
//! step → deviation box → desired ⊕ deviation → workspace box and rate limits. No heap
//! allocation happens on this path.

use nalgebra::{Isometry3, Translation3};

use crate::admittance::Admittance;
use crate::config::ControlConfig;
use crate::filter::LowPassFilter;
use crate::friction::virtual_friction;
use crate::safety::{CommandKind, SafeCommand, SafetyFault, SafetyGuard};
use crate::state_machine::{
    EstimateStatus, InsertionStateMachine, LateralSource, Phase, Signals, TransitionEvent,
    TransitionReason,
};
use crate::trajectory::{MinJerk, compliant_pose, is_finite_pose};
use crate::virtual_sensor::VirtualSensor;
use crate::vision::{EstimateSource, VisionEstimate};
use crate::{ControlError, Wrench};

/// One tick's inputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickInput {
    /// Time of the reading (s), same clock as the vision stamps.
    pub stamp_s: f64,
    /// Raw F/T reading in the sensor frame (environment on tool).
    pub wrench_sensor: Wrench,
    /// Measured pose of the tip (TCP set to the virtual sensor) in the world frame.
    pub world_from_tip: Isometry3<f64>,
    /// Latest vision estimate, if the loop has a camera.
    pub estimate: Option<VisionEstimate>,
}

/// One tick's outputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickOutput {
    /// The command for the robot: the only way out, built by the safety guard.
    pub command: SafeCommand,
    /// Phase after this tick.
    pub phase: Phase,
    /// The transition taken this tick, if any.
    pub transition: Option<TransitionEvent>,
    /// Where the lateral admittance input came from.
    pub lateral_source: LateralSource,
    /// Compensated, filtered wrench at the tip, tip frame (Eq 12).
    pub tip_wrench: Wrench,
    /// Admittance deviation after this tick `[p (m); o (rad)]`.
    pub deviation: [f64; 6],
    /// The tick had a fresh (not stale) vision estimate, trusted in angle or not.
    pub fresh_estimate: bool,
    /// The sample came more than 1.5 periods after the one before (robot clock): the guard
    /// picked up from the measured pose ([`SafetyGuard::resync`]) instead of stepping as if
    /// one period had passed.
    pub sample_gap: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Segment {
    /// Minimum-jerk to the stand-off pose.
    ToStandoff,
    /// Guarded descent along the hole axis.
    Descent,
    /// Minimum-jerk to the press pose (searching).
    Press,
    /// Minimum-jerk to depth.
    Insert,
    /// Holding.
    Hold,
}

/// The controller. Build once from a [`ControlConfig`], then `start` and `tick` at the period.
#[derive(Clone, Debug)]
pub struct InsertionController {
    config: ControlConfig,
    admittance: Admittance,
    filter: LowPassFilter,
    sensor: VirtualSensor,
    machine: InsertionStateMachine,
    guard: SafetyGuard,
    world_from_hole: Isometry3<f64>,
    trajectory: MinJerk,
    segment: Segment,
    segment_start_s: f64,
    start_stamp_s: f64,
    started: bool,
    last_estimate_stamp_s: f64,
    last_compliant: Isometry3<f64>,
    /// The previous tick's sample time (robot clock), for gaps.
    last_stamp_s: Option<f64>,
}

impl InsertionController {
    /// Builds every part from the config, validating it.
    pub fn new(config: &ControlConfig) -> Result<Self, ControlError> {
        config.validate("<in memory>")?;
        let period_s = config.timing.period_s;
        Ok(Self {
            admittance: Admittance::new(config.admittance, period_s)?,
            filter: LowPassFilter::new(config.timing.wrench_cutoff_hz, period_s)?,
            sensor: VirtualSensor::new(config.virtual_sensor.calibration())?,
            machine: InsertionStateMachine::new(config.insertion)?,
            guard: SafetyGuard::new(config.safety, period_s)?,
            config: config.clone(),
            world_from_hole: Isometry3::identity(),
            trajectory: MinJerk::hold(Isometry3::identity()),
            segment: Segment::Hold,
            segment_start_s: 0.0,
            start_stamp_s: 0.0,
            started: false,
            last_estimate_stamp_s: f64::NEG_INFINITY,
            last_compliant: Isometry3::identity(),
            last_stamp_s: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ControlConfig {
        &self.config
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.machine.phase()
    }

    /// Every transition since the last start, with its reason.
    pub fn transitions(&self) -> &[TransitionEvent] {
        self.machine.transitions()
    }

    /// The state machine (read-only).
    pub fn state_machine(&self) -> &InsertionStateMachine {
        &self.machine
    }

    /// The safety guard (read-only).
    pub fn guard(&self) -> &SafetyGuard {
        &self.guard
    }

    /// The admittance model (read-only).
    pub fn admittance(&self) -> &Admittance {
        &self.admittance
    }

    /// Pose of the real sensor in the world when the tip is at `world_from_tip`.
    fn world_from_sensor(&self, world_from_tip: &Isometry3<f64>) -> Isometry3<f64> {
        world_from_tip * self.sensor.calibration().sensor_from_tip.inverse()
    }

    /// Zeroes the F/T bias from a reading taken with no contact at pose `world_from_tip`.
    pub fn zero_sensor_bias(
        &mut self,
        raw: &Wrench,
        world_from_tip: &Isometry3<f64>,
    ) -> Result<(), ControlError> {
        if !raw.is_finite() || !is_finite_pose(world_from_tip) {
            return Err(ControlError::NonFinite {
                what: "bias reading or pose",
            });
        }
        let rotation = self.world_from_sensor(world_from_tip).rotation;
        self.sensor.zero_bias(raw, &rotation);
        Ok(())
    }

    /// (Re)starts an insertion into the hole at `world_from_hole` (z along the insertion
    /// direction, origin at the hole centre on the surface) from the **actual** pose: the
    /// reference, the safety guard, the admittance state and the filter are all re-seeded, so the
    /// arm never rushes back to an old target.
    pub fn start(
        &mut self,
        stamp_s: f64,
        world_from_tip_actual: &Isometry3<f64>,
        world_from_hole: &Isometry3<f64>,
    ) -> Result<(), ControlError> {
        if !stamp_s.is_finite() || !is_finite_pose(world_from_hole) {
            return Err(ControlError::NonFinite {
                what: "start stamp or hole pose",
            });
        }
        self.guard.reseed(world_from_tip_actual)?;
        let ins = self.config.insertion;
        // The surface can be as deep as surface_uncertainty_m; insertion goes insertion_depth_m further.
        let deepest = self.hole_point(
            world_from_hole,
            ins.surface_uncertainty_m + ins.insertion_depth_m,
        );
        self.guard
            .check_inside_workspace(&self.hole_point(world_from_hole, -ins.standoff_m))?;
        self.guard.check_inside_workspace(&deepest)?;
        self.world_from_hole = *world_from_hole;
        self.admittance.reset();
        self.filter.reset();
        self.start_stamp_s = stamp_s;
        self.last_stamp_s = None;
        self.last_estimate_stamp_s = f64::NEG_INFINITY;
        self.last_compliant = *world_from_tip_actual;
        self.machine.start(0.0);
        self.trajectory = MinJerk::new(
            *world_from_tip_actual,
            self.hole_point(world_from_hole, -ins.standoff_m),
            ins.approach_duration_s,
        )?;
        self.segment = Segment::ToStandoff;
        self.segment_start_s = 0.0;
        self.started = true;
        Ok(())
    }

    /// The pose on the hole axis at `depth_m` (+ into the hole), oriented like the hole frame.
    fn hole_point(&self, world_from_hole: &Isometry3<f64>, depth_m: f64) -> Isometry3<f64> {
        world_from_hole * Isometry3::translation(0.0, 0.0, depth_m)
    }

    /// Tip depth along the hole axis (m).
    fn depth_m(&self, world_from_tip: &Isometry3<f64>) -> f64 {
        self.world_from_hole
            .inverse_transform_point(&world_from_tip.translation.vector.into())
            .z
    }

    fn input_fault(input: &TickInput) -> Option<&'static str> {
        if !input.stamp_s.is_finite() {
            return Some("stamp_s");
        }
        if !input.wrench_sensor.is_finite() {
            return Some("wrench_sensor");
        }
        if !is_finite_pose(&input.world_from_tip) {
            return Some("world_from_tip");
        }
        if let Some(e) = &input.estimate
            && !e.is_finite()
        {
            return Some("estimate");
        }
        None
    }

    fn estimate_status(&mut self, input: &TickInput) -> EstimateStatus {
        let Some(estimate) = input.estimate else {
            return EstimateStatus::Unavailable;
        };
        let limits = self.guard.limits();
        let age_s = input.stamp_s - estimate.stamp_s;
        // A stamp from the future (beyond one period of clock skew) is as untrusted as a stale one.
        let fresh = age_s <= limits.max_estimate_age_s && age_s >= -self.config.timing.period_s;
        if !fresh {
            return EstimateStatus::Unavailable;
        }
        let new = estimate.stamp_s > self.last_estimate_stamp_s;
        if new {
            self.last_estimate_stamp_s = estimate.stamp_s;
        }
        EstimateStatus::Fresh {
            estimate,
            new,
            direction_trusted: estimate.confidence >= limits.min_estimate_confidence,
        }
    }

    /// Logs the fault and trips the guard (retreat for wrench faults, stop otherwise).
    fn fault(&mut self, time_s: f64, fault: SafetyFault) -> Option<TransitionEvent> {
        self.guard.trip(fault);
        self.machine.fail(time_s, TransitionReason::Safety(fault))
    }

    /// Re-plans the desired trajectory after a transition.
    fn on_transition(&mut self, time_s: f64, event: &TransitionEvent) -> Result<(), ControlError> {
        let ins = self.config.insertion;
        match event.to {
            Phase::Search => {
                // Press from wherever the desired pose is now, so the compliant pose is continuous.
                let desired = self.trajectory.pose_at(time_s - self.segment_start_s);
                let press =
                    self.on_axis_at(&desired, self.machine.contact_depth_m() + ins.press_depth_m);
                self.trajectory = MinJerk::new(desired, press, ins.press_duration_s)?;
                self.segment = Segment::Press;
            }
            Phase::Insert => {
                // Absorb the lateral deviation found by the search into the reference, so the
                // lateral spring does not pull the peg back against the hole wall.
                let here = self.last_compliant;
                let goal = self.on_axis_at(
                    &here,
                    self.machine.contact_depth_m() + ins.insertion_depth_m,
                );
                let goal = Isometry3::from_parts(goal.translation, self.world_from_hole.rotation);
                self.admittance.reset();
                self.trajectory = MinJerk::new(here, goal, ins.insert_duration_s)?;
                self.segment = Segment::Insert;
            }
            Phase::Done => {
                self.admittance.reset();
                self.trajectory = MinJerk::hold(self.last_compliant);
                self.segment = Segment::Hold;
            }
            Phase::Idle | Phase::Approach | Phase::Failed => {}
        }
        self.segment_start_s = time_s;
        Ok(())
    }

    /// `pose` moved along the hole axis so its depth is `depth_m` (lateral position kept).
    fn on_axis_at(&self, pose: &Isometry3<f64>, depth_m: f64) -> Isometry3<f64> {
        let mut p = self
            .world_from_hole
            .inverse_transform_point(&pose.translation.vector.into());
        p.z = depth_m;
        Isometry3::from_parts(
            Translation3::from((self.world_from_hole * p).coords),
            self.world_from_hole.rotation,
        )
    }

    /// One control period. Never fails: anything wrong becomes a `Stop` or `Retreat` command
    /// and a logged transition.
    pub fn tick(&mut self, input: &TickInput) -> TickOutput {
        let mut transition = None;
        if !self.started {
            let command = self.guard.command(&input.world_from_tip, CommandKind::Stop);
            return self.output(command, transition, LateralSource::Zero, Wrench::ZERO);
        }
        let time_s = input.stamp_s - self.start_stamp_s;
        if let Some(what) = Self::input_fault(input) {
            transition = self.fault(
                if time_s.is_finite() { time_s } else { 0.0 },
                SafetyFault::NonFiniteInput { what },
            );
            let command = self.guard.command(&self.last_compliant, CommandKind::Stop);
            return self.output(command, transition, LateralSource::Zero, Wrench::ZERO);
        }

        // A gap in the samples (a stalled loop; the driver held the last target meanwhile):
        // pick up from where the arm is, and resume the planned motion where it paused. Its
        // clock running on through the gap would make the arm rush to catch up and could end
        // a descent in the air ("no contact" with the tip short of the surface).
        let period_s = self.config.timing.period_s;
        let gap_s = self
            .last_stamp_s
            .map_or(0.0, |t| input.stamp_s - t)
            .max(0.0);
        let sample_gap = gap_s > 1.5 * period_s;
        self.last_stamp_s = Some(input.stamp_s);
        if sample_gap {
            self.guard.resync(&input.world_from_tip);
            self.segment_start_s += gap_s - period_s;
        }

        // Wrench: compensate, filter, move to the tip (Eq 12).
        let sensor_rotation = self.world_from_sensor(&input.world_from_tip).rotation;
        let compensated = self
            .sensor
            .compensate(&input.wrench_sensor, &sensor_rotation);
        let filtered = self.filter.apply(&compensated);
        let tip = self.sensor.to_tip(&filtered);

        if let Some(fault) = self.guard.check_wrench(&tip) {
            transition = self.fault(time_s, fault);
        }

        let estimate = self.estimate_status(input);
        let phase_before = self.machine.phase();
        if !phase_before.is_terminal() {
            let signals = Signals {
                time_s,
                depth_m: self.depth_m(&input.world_from_tip),
                axial_reaction_n: -tip.force_n.z,
                descent_finished: self.segment == Segment::Descent
                    && time_s - self.segment_start_s >= self.trajectory.duration_s(),
                estimate,
            };
            if let Some(event) = self.machine.update(&signals) {
                transition = Some(event);
                if event.to == Phase::Failed {
                    // The task gave up (timeout, no contact): back off, then stop.
                    self.guard.retreat();
                } else if self.on_transition(time_s, &event).is_err() {
                    // Only reachable with non-finite poses, which were rejected above.
                    transition =
                        self.fault(time_s, SafetyFault::NonFiniteInput { what: "trajectory" });
                }
            }
        }
        // The approach hands over to the guarded descent when its move ends.
        if self.segment == Segment::ToStandoff
            && time_s - self.segment_start_s >= self.trajectory.duration_s()
        {
            let ins = self.config.insertion;
            let from = *self.trajectory.goal();
            // Down to the deepest possible surface plus the insertion depth: without contact on the
            // way, this descent is the insertion.
            let end_m = ins.surface_uncertainty_m + ins.insertion_depth_m;
            let to = self.on_axis_at(&from, end_m);
            let distance_m = ins.standoff_m + end_m;
            // A minimum-jerk move peaks at 1.875× its mean speed.
            let duration_s = 1.875 * distance_m / ins.descent_speed_m_per_s;
            if let Ok(descent) = MinJerk::new(from, to, duration_s) {
                self.trajectory = descent;
                self.segment = Segment::Descent;
                self.segment_start_s = time_s;
            }
        }

        let phase = self.machine.phase();
        let lateral_source = self.machine.lateral_source(&estimate);
        let desired = self.trajectory.pose_at(time_s - self.segment_start_s);
        if !phase.is_terminal() {
            let gain = self.config.friction.gain_n;
            let lateral = match lateral_source {
                LateralSource::VirtualFriction => virtual_friction(&tip, &self.config.friction)
                    .map_or([0.0, 0.0], |f| [gain * f.x, gain * f.y]),
                LateralSource::VisualFriction { alpha_rad } => {
                    // alpha lives in the hole (insertion) frame; the admittance in the desired frame.
                    let in_world = frames::toward_hole_in_base(&self.world_from_hole, alpha_rad);
                    let in_desired = desired.rotation.inverse_transform_vector(&in_world);
                    [gain * in_desired.x, gain * in_desired.y]
                }
                LateralSource::Measured => [tip.force_n.x, tip.force_n.y],
                LateralSource::Zero => [0.0, 0.0],
            };
            let q = [
                lateral[0],
                lateral[1],
                tip.force_n.z,
                tip.torque_nm.x,
                tip.torque_nm.y,
                tip.torque_nm.z,
            ];
            self.admittance.step(&q);
            self.guard.clamp_deviation(&mut self.admittance);
        }
        let compliant = compliant_pose(&desired, &self.admittance.deviation());
        self.last_compliant = compliant;
        let kind = if phase == Phase::Done {
            CommandKind::Hold
        } else {
            CommandKind::Move
        };
        let command = self.guard.command(&compliant, kind);
        TickOutput {
            fresh_estimate: matches!(estimate, EstimateStatus::Fresh { .. }),
            sample_gap,
            ..self.output(command, transition, lateral_source, tip)
        }
    }

    /// Ticks with the estimate taken from `source`.
    pub fn tick_with_source(
        &mut self,
        stamp_s: f64,
        wrench_sensor: &Wrench,
        world_from_tip: &Isometry3<f64>,
        source: &mut dyn EstimateSource,
    ) -> TickOutput {
        let input = TickInput {
            stamp_s,
            wrench_sensor: *wrench_sensor,
            world_from_tip: *world_from_tip,
            estimate: source.latest(stamp_s),
        };
        self.tick(&input)
    }

    fn output(
        &self,
        command: SafeCommand,
        transition: Option<TransitionEvent>,
        lateral_source: LateralSource,
        tip_wrench: Wrench,
    ) -> TickOutput {
        TickOutput {
            command,
            phase: self.machine.phase(),
            transition,
            lateral_source,
            tip_wrench,
            deviation: self.admittance.deviation(),
            fresh_estimate: false,
            sample_gap: false,
        }
    }
}
