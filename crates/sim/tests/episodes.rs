//! Whole insertions of the controller in the in-process contact simulation, through the one
//! insertion loop (`control::run_insertion`). "Vision" here is `run_episode`'s `vision` flag:
//! a *noisy oracle* (the truth plus the task's Gaussian estimate errors, no camera and no
//! network), so these tests say what the controller makes of estimates of that quality; the
//! camera and the estimator are tested in `tests/closed_loop.rs` and `tests/real_cell.rs`.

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
        assert!(successes >= floor, "noisy oracle {vision}: {successes}/{n}");
    }
}

/// The tuning record in `configs/control/classic_pih.toml` says what the config does: on the
/// 400 episodes of `tune --evaluate --seed 2` (which the tuner never drew; the retune's record
/// in `docs/results/tune/` quotes them), the blind success rate's Wilson 95 % interval holds
/// the rate the tuner recorded on its own held-out episodes.
#[test]
fn the_classic_configs_tuning_record_holds_on_fresh_episodes() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/control/classic_pih.toml"
    );
    let config = ControlConfig::load(std::path::Path::new(path)).unwrap();
    let tuning = config.tuning.clone().unwrap();
    assert_eq!(
        (tuning.task.as_str(), tuning.vision),
        ("classic_pih", false)
    );
    let task = SimTask::classic_pih();
    let n = 400;
    let successes = sim::evaluation_seeds(2, n)
        .into_iter()
        .filter(|&s| run_episode(&config, &task, s, false).unwrap().success)
        .count();
    let (lo, hi) = sim::trials::wilson_95(successes, n as usize);
    eprintln!(
        "{successes}/{n} blind, Wilson 95 % [{lo:.3}, {hi:.3}]; recorded {}",
        tuning.success_rate
    );
    assert!(
        (lo..=hi).contains(&tuning.success_rate),
        "recorded {} outside [{lo:.3}, {hi:.3}] of {successes}/{n}",
        tuning.success_rate
    );
}

#[test]
fn a_noisy_oracle_rescues_a_peg_that_is_fully_on_the_plate() {
    // 10 mm radial error (Appendix D Table III with vision: up to 10 mm): the tip face lies
    // wholly on the plate, so the contact torque carries no direction and only an estimate helps.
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
