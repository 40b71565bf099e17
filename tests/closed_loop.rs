#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The full stack in closed loop: a tiny estimator trained here sees the simulated cell's
//! wrist camera, `control` inserts the peg over RTDE in the lock-step simulated UR5e, and
//! the simulator confirms the peg is in the bore.

use pih::control::cell::TrialCase;
use pih::control::rtde::StreamMode;
use pih::infer::trials::{TrialSettings, run_trials};
use pih::infer::{Engine, Estimator};
use pih::model::Backend;
use pih::train::RunOptions;
use pih::train::config::LoadedConfig;

const CONFIG: &str = r#"
name = "loop"
seed = 1
[data]
task = "classic_pih"
workers = 2
[data.synth]
task = "classic_pih"
n = 120
seed = 4
[preprocess]
input_size = 32
roi = { x_frac = 0.5, y_frac = 0.5, size_frac = 0.4 }
[model]
variant = "late"
width = 0.125
input_size = 32
[train]
epochs = 3
batch_size = 16
lr = 3e-3
patches_per_scene = 2
"#;

#[test]
fn a_few_trials_with_vision_succeed() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("loop.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let loaded = LoadedConfig::load(&config, &[]).unwrap();
    let options = RunOptions {
        runs_dir: dir.path().join("runs"),
        backend: Some(Backend::Flex),
        progress: false,
        verbose: false,
        max_train_batches: None,
    };
    let summary = pih::train::train(&loaded, &options, false).unwrap();
    let mut estimator =
        Estimator::from_run_with(&summary.dir, Engine::Burn(Backend::Flex)).unwrap();
    let case = TrialCase::named("8/10").unwrap();
    let settings = TrialSettings {
        n: 3,
        first_seed: 11,
        wide_range: false,
        mode: StreamMode::LockStep,
        progress: true,
    };
    let result = run_trials(&case, &settings, Some(&mut estimator)).unwrap();
    assert_eq!(result.trials.len(), 3);
    assert!(result.trials.iter().all(|t| t.estimates > 10), "{result:?}");
    assert!(result.successes >= 2, "{result:#?}");
    assert!(result.trials.iter().all(|t| t.peak_force_n.is_finite()));
}
