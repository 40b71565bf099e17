//! `run_insertion_observed`: the observer sees every control cycle once, in order, with what
//! the loop read and commanded; `run_insertion` is the same loop.

#![allow(clippy::unwrap_used)]

use control::{
    CommandKind, ControlConfig, FreeSpaceRobot, InsertionTick, NoVision, run_insertion,
    run_insertion_observed,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

#[test]
fn the_observer_sees_each_cycle_once_in_order_with_its_command() {
    let config = ControlConfig::default();
    let down = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
    let start = Isometry3::from_parts(Translation3::new(0.4, 0.0, 0.35), down);
    let hole = Isometry3::from_parts(Translation3::new(0.4, 0.0, 0.30), down);

    let robot = || FreeSpaceRobot::new(config.virtual_sensor.calibration(), start, 0.002).unwrap();
    let mut robot_a = robot();
    let mut seen: Vec<InsertionTick> = Vec::new();
    let run = run_insertion_observed(&mut robot_a, &config, &mut NoVision, &hole, 2.0, &mut |t| {
        seen.push(*t)
    })
    .unwrap();
    assert_eq!(seen.len() as u64, run.ticks);
    assert!(run.ticks > 100, "{}", run.ticks);
    // The robot was sent the observed commands (a stop is not a servo target), and is at the
    // last one.
    let sent: Vec<_> = seen
        .iter()
        .filter(|t| t.output.command.kind() != CommandKind::Stop)
        .map(|t| *t.output.command.world_from_tip())
        .collect();
    assert_eq!(sent.len() as u64, robot_a.servos());
    assert_eq!(sent.last(), Some(robot_a.pose()));
    for (i, t) in seen.iter().enumerate() {
        assert_eq!(t.tick, i as u64);
        // The sample the cycle read, on the loop's clock.
        assert!(t.estimate.is_none());
        if i > 0 {
            assert!(t.t_s > seen[i - 1].t_s);
            assert!((t.state.time_s - seen[i - 1].state.time_s - 0.002).abs() < 1e-9);
        }
    }
    assert_eq!(seen.last().map(|t| t.t_s), Some(run.time_s));
    assert_eq!(seen.last().map(|t| t.output.phase), Some(run.phase));

    // Without an observer: the same run.
    let mut robot_b = robot();
    let plain = run_insertion(&mut robot_b, &config, &mut NoVision, &hole, 2.0).unwrap();
    assert_eq!((plain.ticks, plain.phase), (run.ticks, run.phase));
    assert_eq!(robot_b.servos(), robot_a.servos());
    assert_eq!(robot_b.pose(), robot_a.pose());
}
