//! Whole insertions of the controller in the in-process contact simulation, through the one
//! insertion loop (`control::run_insertion`).

// Test helpers outside `#[test]` functions panic on setup errors by design.
#![allow(clippy::unwrap_used)]

use control::ControlConfig;
use nalgebra::Vector2;
use sim::{SimTask, TaskErrors, run_episode, run_episode_with};

#[test]
fn simulated_insertions_succeed_with_the_shipped_config() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/control/classic_pih.toml"
    );
    let config = ControlConfig::load(std::path::Path::new(path)).unwrap();
    let task = SimTask::classic_pih();
    for vision in [false, true] {
        let n = 40;
        let successes = (0..n)
            .filter(|&seed| {
                run_episode(&config, &task, 9000 + seed, vision)
                    .unwrap()
                    .success
            })
            .count();
        let floor = if vision { 38 } else { 34 };
        assert!(successes >= floor, "vision {vision}: {successes}/{n}");
    }
}

#[test]
fn vision_rescues_a_peg_that_is_fully_on_the_plate() {
    // 10 mm radial error (Appendix D Table III with vision: up to 10 mm): the tip face lies
    // wholly on the plate, so the contact torque carries no direction and only vision helps.
    let config = ControlConfig::default();
    let task = SimTask::classic_pih();
    let mut errors = TaskErrors::none();
    errors.peg_from_hole_m = Vector2::new(-0.006, 0.008);
    let without = run_episode_with(&config, &task, &errors, 1, false).unwrap();
    let with = run_episode_with(&config, &task, &errors, 1, true).unwrap();
    assert!(!without.success, "{without:?}");
    assert!(with.success, "{with:?}");
    assert!(with.visual_ticks > 0);
}

#[test]
fn episodes_are_deterministic() {
    let config = ControlConfig::default();
    let task = SimTask::classic_pih();
    let a = run_episode(&config, &task, 77, true).unwrap();
    let b = run_episode(&config, &task, 77, true).unwrap();
    assert_eq!(a, b);
}
