#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The full stack in closed loop: a tiny estimator trained here sees the simulated cell's
//! wrist camera, `control` inserts the peg over RTDE in the lock-step simulated UR5e, and
//! the simulator confirms the peg is in the bore.

mod common;

use common::Tiny;
use pih::infer::{Engine, Estimator};
use pih::model::Backend;
use pih::sim::TrialCase;
use pih::sim::trials::{TrialSettings, run_trials};
use pih::ur::rtde::StreamMode;

#[test]
fn a_few_trials_with_vision_succeed() {
    let dir = tempfile::tempdir().unwrap();
    let summary = Tiny {
        name: "loop",
        seed: 1,
        task: "classic_pih",
        camera: None,
        scenes: 120,
        synth_seed: 4,
        variant: "late",
        epochs: 3,
        batch_size: 16,
        lr: 3e-3,
        patches: 2,
    }
    .train(dir.path());
    let mut estimator =
        Estimator::from_run_with(&summary.dir, Engine::Burn(Backend::Flex)).unwrap();
    let case = TrialCase::named("8/10").unwrap();
    let settings = TrialSettings {
        n: 3,
        first_seed: 11,
        wide_range: false,
        mode: StreamMode::LockStep,
    };
    let mut log = |t: &pih::sim::trials::TrialResult| eprintln!("trial {t:?}");
    let result = run_trials(&case, &settings, Some(&mut estimator), &mut log).unwrap();
    assert_eq!(result.trials.len(), 3);
    assert!(result.trials.iter().all(|t| t.estimates > 10), "{result:?}");
    assert!(result.successes >= 2, "{result:#?}");
    assert!(result.trials.iter().all(|t| t.peak_force_n.is_finite()));
}
