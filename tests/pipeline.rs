#![allow(clippy::unwrap_used, clippy::expect_used)]
//! End to end: synthesise data, train a tiny model for two epochs, evaluate it, and reload the
//! run directory into a model that gives the same estimates.

use std::sync::Arc;

use pih::data::{Dataset, Split};
use pih::model::Backend;
use pih::train::config::LoadedConfig;
use pih::train::{RunDir, RunOptions};

const CONFIG: &str = r#"
name = "e2e"
seed = 5
[data]
task = "medical_pipe"
workers = 2
[data.synth]
task = "medical_pipe"
camera = "lidar"
n = 80
seed = 2
[preprocess]
input_size = 32
roi = { x_frac = 0.5, y_frac = 0.5, size_frac = 0.4 }
[model]
variant = "late"
width = 0.125
input_size = 32
[train]
epochs = 2
batch_size = 8
lr = 2e-3
patches_per_scene = 2
"#;

#[test]
fn train_two_epochs_evaluate_and_reload() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("e2e.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let loaded = LoadedConfig::load(&config, &[]).unwrap();
    let options = RunOptions {
        runs_dir: dir.path().join("runs"),
        backend: Some(Backend::Flex),
        progress: false,
        verbose: false,
    };
    let summary = pih::train::train(&loaded, &options, false).unwrap();
    assert_eq!(summary.history.len(), 2);
    assert!(summary.history.iter().all(|m| m.train_loss.is_finite()));
    // medical_pipe radii lie in [1.5, 6] mm: even a barely trained model must be inside the
    // domain, and an untrained guess of the middle would be ~1.1 mm off on average.
    let test = summary.test;
    assert!(test.n > 0);
    assert!(test.radius_mae_mm < 4.5, "{test:?}");
    assert!(test.angle_mae_deg <= 180.0);

    let run = RunDir::at(&summary.dir);
    for file in [
        "run.json",
        "model.bpk",
        "config.toml",
        "metrics.jsonl",
        "report.md",
        "eval.json",
    ] {
        assert!(run.file(file).exists(), "{file} missing");
    }
    let report = std::fs::read_to_string(run.file("report.md")).unwrap();
    assert!(
        report.contains("angle MAE") && report.contains("Eq 5.1"),
        "{report}"
    );
    for plot in [
        "angle.svg",
        "radius.svg",
        "angle_error_vs_radius.svg",
        "plane.svg",
        "training.svg",
    ] {
        let svg = std::fs::read_to_string(run.plots_dir().join(plot)).unwrap();
        assert!(svg.contains("<svg"), "{plot}");
    }

    // Reload from the run directory alone and evaluate the test split again: same numbers.
    let device = Backend::Flex.device().unwrap();
    let (manifest, model) = run.load_model(&device).unwrap();
    assert_eq!(manifest.preprocess, loaded.config.preprocess);
    let dataset_dir = std::fs::read_dir(dir.path().join("runs/datasets"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.is_dir() && !p.file_name().unwrap().to_string_lossy().starts_with('.'))
        .unwrap();
    let dataset = Arc::new(Dataset::open(&dataset_dir).unwrap());
    let indices = dataset.split_indices(Split::Test);
    let records = pih::train::eval::predict(
        &model,
        dataset,
        indices,
        &manifest.preprocess,
        1,
        8,
        1,
        manifest.r_max_mm,
        manifest.eval.threshold,
        &device,
    )
    .unwrap();
    let again = pih::train::eval::metrics(&records, manifest.in_threshold_mm);
    assert_eq!(again.n, test.n);
    assert!((again.angle_mae_deg - test.angle_mae_deg).abs() < 1e-6);
    assert!((again.radius_mae_mm - test.radius_mae_mm).abs() < 1e-6);

    // A tampered preprocessing spec is refused.
    let manifest_path = run.file("run.json");
    let text = std::fs::read_to_string(&manifest_path).unwrap();
    std::fs::write(
        &manifest_path,
        text.replace("\"rotate_180\": true", "\"rotate_180\": false"),
    )
    .unwrap();
    let err = run.load_model(&device).unwrap_err().to_string();
    assert!(err.contains("hash mismatch"), "{err}");
}
