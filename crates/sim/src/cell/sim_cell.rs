//! The simulated UR5e of the cell: the analytic contact model of [`crate::ContactSim`] behind a
//! low-level servo with a realistic lag, stepped at the robot's period, reporting what a UR
//! controller reports (TCP pose, raw and base-frame wrench, status).
//!
//! Why an analytic contact model and not a physics engine: the clearances of the tasks
//! (0.25–2 mm) are below rapier's default contact tolerances, the bore would have to be built
//! from convex pieces, and the controller only needs the quasi-static contact wrench of a
//! position-controlled arm against a rigid plate — which the signed-distance model of
//! [`crate::ContactSim`] computes exactly for a cylinder against a chamfered bore and is validated
//! against hand calculations in its tests (flat face, chamfer, bore wall, partial overlap).

use nalgebra::{Isometry3, Translation3, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::{ContactSim, SimTask, TaskErrors};
use control::ControlConfig;
use control::{Wrench, friction::alpha_rad};

/// One thesis case of Appendix D Tables II–III: the task and the radial error range of the
/// trials without and with vision (vision lets the robot start farther from the hole).
#[derive(Debug, Clone, PartialEq)]
pub struct TrialCase {
    /// The simulated task (geometry, contact, sensor).
    pub task: SimTask,
    /// Radial error range without vision (m).
    pub radial_error_without_vision_m: (f64, f64),
    /// Radial error range with vision (m).
    pub radial_error_with_vision_m: (f64, f64),
    /// The data crate's task whose camera renders this case.
    pub camera_task: &'static str,
    /// Peg and hole diameters for the camera (mm).
    pub camera_sizes_mm: (f32, f32),
}

impl TrialCase {
    /// The cases of Appendix D Tables II–III: `8/10`, `16/20`, `4.5/6` (rigid pegs) and
    /// `medical_tube` (8.5 mm tube; its bend displaces the tip by up to 2 mm from where the
    /// kinematics put it).
    pub fn named(name: &str) -> Option<TrialCase> {
        let mm = 1e-3;
        let rigid = |peg: f64, hole: f64, without: (f64, f64), with: (f64, f64)| {
            let mut task = SimTask::classic_pih();
            task.name = format!("{peg}/{hole} mm");
            task.peg_radius_m = peg / 2.0 * mm;
            task.hole_radius_m = hole / 2.0 * mm;
            task.radial_error_m = (without.0 * mm, without.1 * mm);
            TrialCase {
                task,
                radial_error_without_vision_m: (without.0 * mm, without.1 * mm),
                radial_error_with_vision_m: (with.0 * mm, with.1 * mm),
                camera_task: "classic_pih",
                camera_sizes_mm: (peg as f32, hole as f32),
            }
        };
        Some(match name {
            "8/10" => rigid(8.0, 10.0, (1.5, 3.5), (1.5, 10.0)),
            "16/20" => rigid(16.0, 20.0, (2.5, 8.0), (4.0, 14.0)),
            "4.5/6" => rigid(4.5, 6.0, (1.0, 2.5), (1.0, 3.0)),
            "medical_tube" => {
                // The spec's 8.5 mm tube into an 8.5 mm connector: the contact model needs a
                // clearance, so the bore is 8.6 mm (0.05 mm radial), and the connector's
                // compliance is the soft contact below.
                let mut case = rigid(8.5, 8.6, (1.5, 2.5), (2.0, 6.0));
                case.task.name = "medical tube 8.5 mm".into();
                // A soft tube into a soft connector: lower stiffness, more friction, and a
                // bend that moves the tip radially by up to 2 mm.
                case.task.contact_stiffness_n_per_m = 8.0e3;
                case.task.friction_coefficient = 0.5;
                case.task.radial_calibration_m = (0.0, 2.0 * mm);
                case.camera_task = "medical_pipe";
                case.camera_sizes_mm = (8.5, 8.5);
                case
            }
            _ => return None,
        })
    }

    /// [`TrialCase::named`], or an error that lists the cases.
    pub fn parse(name: &str) -> Result<TrialCase, String> {
        Self::named(name)
            .ok_or_else(|| format!("unknown case `{name}`: expected one of {:?}", Self::NAMES))
    }

    /// Every case, in the order of the thesis's table.
    pub const NAMES: [&'static str; 4] = ["8/10", "16/20", "4.5/6", "medical_tube"];

    /// The case's controller config in `configs/control/` (relative to the repository root):
    /// `8_10.toml`, `16_20.toml`, `4_5_6.toml`, `medical_tube.toml`.
    pub fn control_file(name: &str) -> String {
        format!("configs/control/{}.toml", name.replace(['/', '.'], "_"))
    }

    /// The camera model `trials` uses when given no `--run`: the README's names,
    /// `runs/trial_classic_pih` (8/10), `runs/trial_16_20`, `runs/trial_4_5_6`,
    /// `runs/trial_medical_pipe`.
    pub fn default_run(name: &str) -> String {
        match name {
            "8/10" => "runs/trial_classic_pih".into(),
            "medical_tube" => "runs/trial_medical_pipe".into(),
            other => format!("runs/trial_{}", other.replace(['/', '.'], "_")),
        }
    }

    /// The task's in/out threshold `R_hole − R_peg` (mm, Eq 5.3), for estimate sources that
    /// have no run.
    pub fn in_threshold_mm(&self) -> f64 {
        (self.task.hole_radius_m - self.task.peg_radius_m) * 1e3
    }

    /// The task with the radial error range for `vision`.
    pub fn task(&self, vision: bool) -> SimTask {
        let mut task = self.task.clone();
        task.radial_error_m = if vision {
            self.radial_error_with_vision_m
        } else {
            self.radial_error_without_vision_m
        };
        task
    }
}

/// What the simulated robot reports after a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimReading {
    /// Simulation time (s).
    pub time_s: f64,
    /// The robot's TCP (the calibrated tip) in the base frame.
    pub world_from_tip: Isometry3<f64>,
    /// The F/T sensor's raw reading in its own frame (environment on tool).
    pub wrench_sensor: Wrench,
}

/// The simulated robot and task of one trial.
#[derive(Debug, Clone)]
pub struct SimCell {
    sim: ContactSim,
    config: ControlConfig,
    /// Servo state: the pose the low-level servo has reached.
    servo_pose: Isometry3<f64>,
    /// First-order lag of the low-level servo (s).
    servo_lag_s: f64,
    time_s: f64,
    max_depth_m: f64,
    world_from_presumed_hole: Isometry3<f64>,
    errors: TaskErrors,
    last: Option<SimReading>,
}

/// Time constant of the simulated servo: UR's `servoj` with a 0.05 s lookahead and gain
/// 500 follows a streamed target with about this lag.
pub const SERVO_LAG_S: f64 = 0.008;

impl SimCell {
    /// A trial of `task` with errors drawn from `seed`, the tool at the task's start height
    /// above the presumed hole.
    pub fn new(task: &SimTask, config: &ControlConfig, seed: u64) -> SimCell {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let errors = TaskErrors::sample(task, &mut rng);
        let hole = SimTask::world_from_presumed_hole();
        let start = hole * Translation3::new(0.0, 0.0, -task.start_height_m);
        SimCell {
            sim: ContactSim::new(task, config, &hole, &errors, &start, seed ^ 0xce11),
            config: config.clone(),
            servo_pose: start,
            servo_lag_s: SERVO_LAG_S,
            time_s: 0.0,
            max_depth_m: f64::NEG_INFINITY,
            world_from_presumed_hole: hole,
            errors,
            last: None,
        }
    }

    /// The presumed hole pose (what the robot program is told).
    pub fn world_from_presumed_hole(&self) -> &Isometry3<f64> {
        &self.world_from_presumed_hole
    }

    /// The errors of this trial.
    pub fn errors(&self) -> &TaskErrors {
        &self.errors
    }

    /// The task.
    pub fn task(&self) -> &SimTask {
        self.sim.task()
    }

    /// One robot period: the servo moves toward `target` (None: holds), then the sensor is
    /// read.
    pub fn step(&mut self, target: Option<&Isometry3<f64>>) -> SimReading {
        let dt = self.config.timing.period_s;
        if let Some(target) = target
            && target.translation.vector.iter().all(|v| v.is_finite())
        {
            let a = 1.0 - (-dt / self.servo_lag_s).exp();
            let t = self.servo_pose.translation.vector
                + (target.translation.vector - self.servo_pose.translation.vector) * a;
            let r = self.servo_pose.rotation.slerp(&target.rotation, a);
            self.servo_pose = Isometry3::from_parts(Translation3::from(t), r);
        }
        self.sim.servo_to(&self.servo_pose);
        self.time_s += dt;
        let wrench_sensor = self.sim.measure();
        let depth = self.sim.true_hole_from_true_tip().translation.vector.z;
        self.max_depth_m = self.max_depth_m.max(depth);
        let reading = SimReading {
            time_s: self.time_s,
            world_from_tip: *self.sim.world_from_tip(),
            wrench_sensor,
        };
        self.last = Some(reading);
        reading
    }

    /// The true relative position of the tip to the hole, the label a camera frame of this
    /// instant would get: `(alpha (rad, [`frames`]' convention), r (m))`.
    pub fn truth(&self) -> (f64, f64) {
        let offset: Vector2<f64> = self.sim.true_offset_m();
        (alpha_rad(&offset), offset.norm())
    }

    /// Where the tool (carrying the camera) and the real peg tip are in the true hole frame:
    /// what the wrist camera renders.
    pub fn peg_state(&self) -> data::PegState {
        data::PegState {
            hole_from_tool: self.sim.true_hole_from_tool(),
            hole_from_tip: self.sim.true_hole_from_true_tip(),
        }
    }

    /// Whether the peg is really in the bore to at least half the insertion depth (the
    /// criterion of the in-process episodes).
    pub fn inserted(&self) -> bool {
        let task = self.sim.task();
        let tip = self.sim.true_hole_from_true_tip().translation.vector;
        tip.x.hypot(tip.y) + task.peg_radius_m <= task.hole_radius_m + 0.0002
            && tip.z >= task.chamfer_m + 0.5 * self.config.insertion.insertion_depth_m
    }

    /// Largest contact force so far (N).
    pub fn max_force_n(&self) -> f64 {
        self.sim.max_force_n()
    }

    /// Simulation time (s).
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// The last reading, if any step was made.
    pub fn last(&self) -> Option<&SimReading> {
        self.last.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_servo_lags_a_step_by_its_time_constant() {
        let case = TrialCase::named("8/10").unwrap_or_else(|| panic!("case"));
        let config = ControlConfig::default();
        let mut cell = SimCell::new(&case.task(false), &config, 3);
        let start = cell.step(None).world_from_tip;
        let target = start * Translation3::new(0.0, 0.0, -0.01); // 10 mm back, free air
        let steps = (SERVO_LAG_S / config.timing.period_s).round() as usize;
        let mut reading = cell.step(Some(&target));
        for _ in 1..steps {
            reading = cell.step(Some(&target));
        }
        // After one time constant: 1 - e^-1 ≈ 63 % of the way.
        let moved = (reading.world_from_tip.translation.vector - start.translation.vector).norm();
        assert!((moved / 0.01 - 0.632).abs() < 0.03, "{moved}");
        assert!(cell.max_force_n() == 0.0);
    }

    #[test]
    fn every_thesis_case_exists_and_vision_widens_the_range() {
        for name in TrialCase::NAMES {
            let case = TrialCase::named(name).unwrap_or_else(|| panic!("{name}"));
            assert!(case.radial_error_with_vision_m.1 > case.radial_error_without_vision_m.1);
            assert!(case.task.peg_radius_m < case.task.hole_radius_m);
        }
        assert!(TrialCase::named("9/11").is_none());
        // Each case has its own config and default camera model (16/20 is not 8/10's).
        let runs: Vec<String> = TrialCase::NAMES
            .iter()
            .map(|n| TrialCase::default_run(n))
            .collect();
        assert_eq!(
            runs,
            [
                "runs/trial_classic_pih",
                "runs/trial_16_20",
                "runs/trial_4_5_6",
                "runs/trial_medical_pipe"
            ]
        );
        assert_eq!(
            TrialCase::control_file("4.5/6"),
            "configs/control/4_5_6.toml"
        );
    }
}
