//! End-to-end behaviour of the controller: phases, the vision gate, the fallback from visual to
//! virtual friction when estimates go stale, the safety layers seen through `tick` and re-seeding
//! (whole simulated insertions are the simulator crate's `tests/episodes.rs`).

// Test helpers outside `#[test]` functions panic on setup errors by design.
#![allow(clippy::unwrap_used)]

use control::{
    CommandKind, ControlConfig, ControlError, InsertionController, LateralSource, Phase,
    SafetyFault, TickInput, TickOutput, TransitionReason, VirtualSensor, VisionEstimate, Wrench,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector2, Vector3};

const DT: f64 = 0.002;

/// A hand-driven loop: the robot follows the commands exactly and the test chooses the wrench
/// at the tip, converted back into what the real sensor would read (inverse of Eq 12 + payload).
struct Rig {
    controller: InsertionController,
    sensor: VirtualSensor,
    hole: Isometry3<f64>,
    pose: Isometry3<f64>,
    t: f64,
}

impl Rig {
    fn new(config: &ControlConfig) -> Self {
        let hole = Isometry3::from_parts(
            Translation3::new(0.4, 0.1, 0.2),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 0.8),
        );
        let pose = hole * Translation3::new(0.0, 0.0, -0.03);
        let mut controller = InsertionController::new(config).unwrap();
        controller.start(0.0, &pose, &hole).unwrap();
        Self {
            controller,
            sensor: VirtualSensor::new(config.virtual_sensor.calibration()).unwrap(),
            hole,
            pose,
            t: 0.0,
        }
    }

    fn sensor_reading(&self, tip: &Wrench) -> Wrench {
        let cal = self.sensor.calibration();
        let r = cal.sensor_from_tip.rotation;
        let f_s = r * tip.force_n;
        let p_v = cal.sensor_from_tip.translation.vector;
        // Eq 12 inverted: T_S = T_V − (P_S − P_V) × F_S = T_V + P_V × F_S with P_S = 0.
        let t_s = r * tip.torque_nm + p_v.cross(&f_s);
        let world_from_sensor = (self.pose * cal.sensor_from_tip.inverse()).rotation;
        Wrench::new(f_s, t_s) + self.sensor.gravity_wrench(&world_from_sensor)
    }

    fn tick(&mut self, tip: &Wrench, estimate: Option<VisionEstimate>) -> TickOutput {
        self.t += DT;
        let out = self.controller.tick(&TickInput {
            stamp_s: self.t,
            wrench_sensor: self.sensor_reading(tip),
            world_from_tip: self.pose,
            estimate,
        });
        if out.command.kind() != CommandKind::Stop {
            self.pose = *out.command.world_from_tip();
        }
        out
    }

    /// Tip position in the hole frame (m).
    fn in_hole(&self) -> Vector3<f64> {
        self.hole
            .inverse_transform_point(&self.pose.translation.vector.into())
            .coords
    }

    /// One tick on a flat plate at the hole frame's `z = 0` (stiffness 3·10⁴ N/m, the
    /// arm's compliance), its reaction acting at `(x, y)` (m) on the tip face.
    fn on_plate(&mut self, x: f64, y: f64, estimate: Option<VisionEstimate>) -> TickOutput {
        let axial_n = 3.0e4 * self.in_hole().z.max(0.0);
        self.tick(&contact(axial_n, x, y), estimate)
    }

    /// Descends onto the plate until the controller finds the surface.
    fn descend_to_search(&mut self) {
        loop {
            let out = self.on_plate(0.0, 0.0, None);
            if out.phase == Phase::Search {
                assert!(matches!(
                    out.transition.map(|e| e.reason),
                    Some(TransitionReason::SurfaceContact { .. })
                ));
                return;
            }
            assert_eq!(out.phase, Phase::Approach, "at t = {}", self.t);
            assert!(self.t < 10.0);
        }
    }
}

/// Tip wrench of an axial reaction `axial_n` (pushing the peg back) acting at `(x, y)` (m) on
/// the tip face.
fn contact(axial_n: f64, x: f64, y: f64) -> Wrench {
    let f = Vector3::new(0.0, 0.0, -axial_n);
    Wrench::new(f, Vector3::new(x, y, 0.0).cross(&f))
}

fn estimate(stamp_s: f64, r_mm: f64, alpha_deg: f64) -> VisionEstimate {
    VisionEstimate {
        stamp_s,
        alpha_rad: alpha_deg.to_radians(),
        r_mm,
        confidence: 0.9,
    }
}

#[test]
fn visual_friction_moves_the_peg_toward_the_hole_then_falls_back_to_virtual_when_stale() {
    for alpha_deg in [0.0, 90.0, 135.0, 180.0, 270.0, 359.0] {
        let mut rig = Rig::new(&ControlConfig::default());
        rig.descend_to_search();
        let a = f64::to_radians(alpha_deg);
        // The peg sits at alpha from the hole: the hole is toward −[cos α, sin α].
        let toward_hole = Vector2::new(-a.cos(), -a.sin());
        let before = rig.in_hole().xy();
        let stamp = rig.t;
        // Fresh for max_estimate_age_s = 0.2 s; no contact torque, so only vision steers.
        let mut last = None;
        while rig.t - stamp < 0.19 {
            let out = rig.on_plate(0.0, 0.0, Some(estimate(stamp, 3.0, alpha_deg)));
            assert_eq!(
                out.lateral_source,
                LateralSource::VisualFriction { alpha_rad: a }
            );
            last = Some(out);
        }
        let moved = rig.in_hole().xy() - before;
        assert!(moved.norm() > 1e-5, "alpha {alpha_deg}: moved {moved:?}");
        let cos = moved.dot(&toward_hole) / moved.norm();
        assert!(
            cos > 0.999,
            "alpha {alpha_deg}: moved {moved:?}, toward hole {toward_hole:?}"
        );
        assert_eq!(last.unwrap().phase, Phase::Search);
        // The same estimate, now older than the staleness limit: virtual friction takes over.
        while rig.t - stamp <= 0.2 + DT {
            rig.on_plate(0.0, 0.0, Some(estimate(stamp, 3.0, alpha_deg)));
        }
        let out = rig.on_plate(0.0, 0.0, Some(estimate(stamp, 3.0, alpha_deg)));
        assert_eq!(
            out.lateral_source,
            LateralSource::VirtualFriction,
            "alpha {alpha_deg}"
        );
    }
}

#[test]
fn without_vision_virtual_friction_steers_away_from_the_contact() {
    for contact_deg in [0.0_f64, 90.0, 180.0, 270.0, 359.0] {
        let mut rig = Rig::new(&ControlConfig::default());
        rig.descend_to_search();
        let a = contact_deg.to_radians();
        // The plate supports the peg 3 mm from its centre at angle a (the side away from the hole).
        let (x, y) = (0.003 * a.cos(), 0.003 * a.sin());
        let before = rig.in_hole().xy();
        for _ in 0..200 {
            let out = rig.on_plate(x, y, None);
            assert_eq!(out.lateral_source, LateralSource::VirtualFriction);
        }
        let moved = rig.in_hole().xy() - before;
        let expected = Vector2::new(-a.cos(), -a.sin());
        assert!(moved.norm() > 1e-5);
        assert!(
            moved.dot(&expected) / moved.norm() > 0.999,
            "{contact_deg}°: {moved:?}"
        );
    }
}

#[test]
fn low_confidence_and_future_estimates_are_ignored() {
    let mut rig = Rig::new(&ControlConfig::default());
    rig.descend_to_search();
    let mut e = estimate(rig.t, 3.0, 45.0);
    e.confidence = 0.2;
    assert_eq!(
        rig.on_plate(0.0, 0.0, Some(e)).lateral_source,
        LateralSource::VirtualFriction
    );
    let e = estimate(rig.t + 1.0, 3.0, 45.0);
    assert_eq!(
        rig.on_plate(0.0, 0.0, Some(e)).lateral_source,
        LateralSource::VirtualFriction
    );
    let e = estimate(rig.t, 3.0, 45.0);
    assert!(matches!(
        rig.on_plate(0.0, 0.0, Some(e)).lateral_source,
        LateralSource::VisualFriction { .. }
    ));
}

#[test]
fn gate_of_two_consecutive_in_estimates_starts_the_insertion() {
    // The 8/10 mm task's threshold, as its run would give it.
    let mut config = ControlConfig::default();
    config.insertion.in_threshold_mm = Some(1.0);
    let mut rig = Rig::new(&config);
    rig.descend_to_search();
    // One "in" estimate, repeated on many ticks, is still one.
    let first = estimate(rig.t, 0.6, 10.0);
    for _ in 0..10 {
        let out = rig.on_plate(0.0, 0.0, Some(first));
        assert_eq!(out.phase, Phase::Search);
        assert_eq!(
            out.lateral_source,
            LateralSource::Zero,
            "in: hold still, wait for the gate"
        );
    }
    assert_eq!(rig.controller.state_machine().gate_run(), 1);
    let second = estimate(rig.t, 0.8, 10.0);
    let out = rig.on_plate(0.0, 0.0, Some(second));
    assert_eq!(out.phase, Phase::Insert);
    assert_eq!(
        out.transition.map(|e| e.reason),
        Some(TransitionReason::VisionGate {
            consecutive: 2,
            r_mm: 0.8
        })
    );
    // The insertion then pushes along the hole axis, in free space, to depth: Done.
    let mut out = out;
    for _ in 0..5000 {
        out = rig.tick(&Wrench::ZERO, None);
        if out.phase == Phase::Done {
            break;
        }
    }
    assert_eq!(out.phase, Phase::Done);
    assert_eq!(out.command.kind(), CommandKind::Hold);
    let reasons: Vec<&str> = rig
        .controller
        .transitions()
        .iter()
        .map(|e| e.reason.label())
        .collect();
    assert_eq!(
        reasons,
        ["started", "surface_contact", "vision_gate", "depth_reached"]
    );
}

#[test]
fn non_finite_input_stops_and_restart_reseeds_from_the_actual_pose() {
    let mut rig = Rig::new(&ControlConfig::default());
    for _ in 0..300 {
        rig.tick(&Wrench::ZERO, None);
    }
    let mut bad = contact(1.0, 0.0, 0.0);
    bad.torque_nm.y = f64::NAN;
    let out = rig.tick(&bad, None);
    assert_eq!(out.command.kind(), CommandKind::Stop);
    assert_eq!(out.phase, Phase::Failed);
    assert_eq!(
        out.transition.map(|e| e.reason),
        Some(TransitionReason::Safety(SafetyFault::NonFiniteInput {
            what: "wrench_sensor"
        }))
    );
    // Latched.
    assert_eq!(
        rig.tick(&Wrench::ZERO, None).command.kind(),
        CommandKind::Stop
    );
    // A NaN estimate or pose stops as well.
    let mut rig2 = Rig::new(&ControlConfig::default());
    let mut e = estimate(0.0, 1.0, 0.0);
    e.alpha_rad = f64::INFINITY;
    assert_eq!(
        rig2.tick(&Wrench::ZERO, Some(e)).command.kind(),
        CommandKind::Stop
    );

    // The arm was moved by hand meanwhile; restarting re-seeds there, so the first command
    // stays at the actual pose instead of rushing to the old target.
    let moved = rig.pose * Translation3::new(0.02, -0.01, -0.01);
    rig.pose = moved;
    rig.controller.start(rig.t, &moved, &rig.hole).unwrap();
    let out = rig.tick(&Wrench::ZERO, None);
    assert_eq!(out.command.kind(), CommandKind::Move);
    let step = (out.command.world_from_tip().translation.vector - moved.translation.vector).norm();
    assert!(step < 1e-5, "first command after restart jumped {step} m");
    assert_eq!(rig.controller.transitions().len(), 1);
}

#[test]
fn force_limit_during_search_retreats_then_stops() {
    let mut rig = Rig::new(&ControlConfig::default());
    rig.descend_to_search();
    // A force ramp of 500 N/s (below the rate limit) on top of the plate's reaction.
    let mut out = rig.on_plate(0.0, 0.0, None);
    let mut extra_n = 0.0;
    while out.phase != Phase::Failed {
        extra_n += 1.0;
        let axial_n = 3.0e4 * rig.in_hole().z.max(0.0) + extra_n;
        out = rig.tick(&contact(axial_n, 0.0, 0.0), None);
        assert!(extra_n < 60.0 && out.phase == Phase::Search || out.phase == Phase::Failed);
    }
    let depth_at_fault = rig.in_hole().z;
    assert!(
        matches!(
            out.transition.map(|e| e.reason),
            Some(TransitionReason::Safety(SafetyFault::ForceLimit { .. }))
        ),
        "{:?}",
        out.transition
    );
    let mut kinds = vec![out.command.kind()];
    for _ in 0..3000 {
        kinds.push(rig.tick(&Wrench::ZERO, None).command.kind());
    }
    assert_eq!(kinds[1], CommandKind::Retreat);
    assert_eq!(*kinds.last().unwrap(), CommandKind::Stop);
    // Backed off out of the hole by the retreat distance (10 mm).
    let backed = depth_at_fault - rig.in_hole().z;
    assert!((backed - 0.01).abs() < 1e-3, "retreated {backed} m");
}

#[test]
fn force_rate_limit_fires_through_tick() {
    let mut config = ControlConfig::default();
    config.timing.wrench_cutoff_hz = 200.0; // little smoothing: a 10 N step is ~10 N in one tick
    let mut rig = Rig::new(&config);
    for _ in 0..10 {
        rig.tick(&Wrench::ZERO, None);
    }
    let out = rig.tick(&contact(10.0, 0.0, 0.0), None);
    assert!(matches!(
        out.transition.map(|e| e.reason),
        Some(TransitionReason::Safety(SafetyFault::ForceRateLimit { .. }))
    ));
}

#[test]
fn tick_before_start_stops_and_bad_goal_is_rejected() {
    let config = ControlConfig::default();
    let mut c = InsertionController::new(&config).unwrap();
    let out = c.tick(&TickInput {
        stamp_s: 0.0,
        wrench_sensor: Wrench::ZERO,
        world_from_tip: Isometry3::identity(),
        estimate: None,
    });
    assert_eq!(out.command.kind(), CommandKind::Stop);
    // A hole 0.3 m away is outside the 0.05 m workspace box around the start pose.
    let err = c
        .start(
            0.0,
            &Isometry3::identity(),
            &Isometry3::translation(0.3, 0.0, 0.0),
        )
        .unwrap_err();
    assert!(
        matches!(err, ControlError::GoalOutsideWorkspace { axis: 'x', .. }),
        "{err}"
    );
}

#[test]
fn speed_limit_shapes_the_approach() {
    let mut config = ControlConfig::default();
    config.insertion.approach_duration_s = 0.05; // far too fast for 0.1 m/s over 20 mm
    let mut rig = Rig::new(&config);
    let mut prev = rig.pose.translation.vector;
    let mut limited = false;
    for _ in 0..200 {
        let out = rig.tick(&Wrench::ZERO, None);
        let v = (rig.pose.translation.vector - prev).norm() / DT;
        assert!(v <= config.safety.max_speed_m_per_s + 1e-9, "{v} m/s");
        limited |= out.command.limits().speed;
        prev = rig.pose.translation.vector;
    }
    assert!(limited);
}

#[test]
fn a_gap_in_the_samples_picks_up_from_the_measured_pose() {
    // A stalled loop (40 ms, 20 periods) whose arm was pushed 1 mm off its last command in the
    // meantime: the next command is one rate-limited step from where the arm is, not from the
    // old command, and the tick says it saw a gap. Before, the guard stepped from its last
    // command as if one period had passed.
    let config = ControlConfig::default();
    let mut rig = Rig::new(&config);
    for _ in 0..100 {
        let out = rig.tick(&Wrench::ZERO, None);
        assert!(!out.sample_gap);
    }
    let pushed = Translation3::new(0.001, 0.0, 0.0) * rig.pose;
    rig.pose = pushed;
    rig.t += 20.0 * DT;
    let out = rig.tick(&Wrench::ZERO, None);
    assert!(out.sample_gap);
    let step = (out.command.world_from_tip().translation.vector - pushed.translation.vector).norm();
    let most = config.safety.max_speed_m_per_s * DT;
    assert!(
        step <= most + 1e-12,
        "{:.4} mm from the measured pose, at most {:.4} mm a period",
        step * 1e3,
        most * 1e3
    );
    // Back to one period a sample: no gap.
    assert!(!rig.tick(&Wrench::ZERO, None).sample_gap);
}

#[test]
fn a_stall_during_the_descent_pauses_the_plan_instead_of_ending_it() {
    // The loop stalls for 5 s with the tip 5 mm above the plate (a loaded PC; the driver's
    // I/O thread repeats the last target meanwhile, so the arm holds). The descent's plan
    // resumes where it paused: it finds the surface. Before, the plan ran on in robot time,
    // its end passed during the stall, and the first tick after it read "no contact" with the
    // tip still in the air.
    let config = ControlConfig::default();
    let mut rig = Rig::new(&config);
    while rig.in_hole().z < -0.005 {
        let out = rig.on_plate(0.0, 0.0, None);
        assert_eq!(out.phase, Phase::Approach, "at t = {}", rig.t);
        assert!(rig.t < 10.0);
    }
    rig.t += 5.0;
    let out = rig.on_plate(0.0, 0.0, None);
    assert!(out.sample_gap);
    assert_eq!(out.phase, Phase::Approach, "{:?}", out.transition);
    rig.descend_to_search();
    assert!(
        rig.in_hole().z.abs() < 0.001,
        "{} mm",
        rig.in_hole().z * 1e3
    );
}
