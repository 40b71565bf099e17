#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Every shipped config parses and validates; bad configs fail naming file, key and line.

mod common;

use std::path::{Path, PathBuf};

use train::config::LoadedConfig;

fn shipped_configs() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
    let mut found = Vec::new();
    let mut stack = vec![root];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                // Control configs belong to the control crate, which tests them.
                if !path.ends_with("control") {
                    stack.push(path);
                }
            } else if path.extension().is_some_and(|e| e == "toml") {
                found.push(path);
            }
        }
    }
    found.sort();
    found
}

#[test]
fn every_shipped_training_config_parses_and_validates() {
    let configs = shipped_configs();
    assert!(configs.iter().any(|p| p.ends_with("quickstart.toml")));
    for path in &configs {
        let loaded = LoadedConfig::load(path, &[]).unwrap_or_else(|e| panic!("{e}"));
        let stem = path.file_stem().unwrap().to_string_lossy();
        assert_eq!(
            loaded.config.name,
            stem,
            "{}: name must match the file",
            path.display()
        );
    }
}

/// `finetune.toml` repeats the quick start's network, preprocessing and augmentation (a run
/// whose network or preprocessing differ from `init`'s is refused): they must not drift apart.
/// Its own additions: the mirror, and frozen stages.
#[test]
fn the_fine_tuning_config_keeps_the_quick_starts_network_and_preprocessing() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
    let qs = LoadedConfig::load(&root.join("quickstart.toml"), &[]).unwrap();
    let ft = LoadedConfig::load(&root.join("finetune.toml"), &[]).unwrap();
    assert_eq!(ft.config.model, qs.config.model);
    assert_eq!(ft.config.preprocess, qs.config.preprocess);
    let (a, b) = (&ft.config.augment, &qs.config.augment);
    assert_eq!(a.enabled, b.enabled);
    assert_eq!(
        data::AugmentSpec {
            mirror_prob: b.spec.mirror_prob,
            ..a.spec
        },
        b.spec,
        "only the mirror differs"
    );
    assert!(a.spec.mirror_prob > 0.0);
    assert!(!ft.config.train.freeze.is_empty());
    assert_eq!(ft.config.train.replicas, qs.config.train.replicas);
    // It rehearses the init run's own training data (no set of its own named).
    let rehearse = ft.config.data.rehearse.as_ref().unwrap();
    assert!(rehearse.path.is_none() && rehearse.synth.is_none());
    assert!(ft.config.init.is_some());
}

fn write(dir: &Path, text: &str) -> PathBuf {
    let path = dir.join("bad.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn base() -> String {
    std::fs::read_to_string(common::tiny_config(
        tempfile::tempdir().unwrap().path(),
        "bad",
        1,
    ))
    .unwrap()
}

#[test]
fn unknown_key_names_file_key_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let text = base().replace("lr = 2e-3", "lr = 2e-3\nlearning_rate = 1.0");
    let path = write(dir.path(), &text);
    let err = LoadedConfig::load(&path, &[]).unwrap_err().to_string();
    let line = text
        .lines()
        .position(|l| l.starts_with("learning_rate"))
        .unwrap()
        + 1;
    assert!(err.contains(&format!("bad.toml:{line}:")), "{err}");
    assert!(err.contains("learning_rate"), "{err}");
}

#[test]
fn wrong_type_names_file_key_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let text = base().replace("batch_size = 8", "batch_size = \"eight\"");
    let path = write(dir.path(), &text);
    let err = LoadedConfig::load(&path, &[]).unwrap_err().to_string();
    let line = text
        .lines()
        .position(|l| l.starts_with("batch_size"))
        .unwrap()
        + 1;
    assert!(err.contains(&format!("bad.toml:{line}:")), "{err}");
    assert!(err.contains("batch_size"), "{err}");
}

#[test]
fn out_of_range_values_fail_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    for (from, to, key) in [
        ("lr = 2e-3", "lr = -1e-3", "train.lr"),
        ("epochs = 1", "epochs = 0", "train.epochs"),
        (
            "width = 0.125",
            "width = 0.125\nangle_bins = 0",
            "model.angle_bins",
        ),
        (
            "input_size = 32\n[train]",
            "input_size = 48\n[train]",
            "model.input_size",
        ),
        (
            "batch_size = 8",
            "batch_size = 8\nreplicas = 0",
            "train.replicas",
        ),
        // Batch norm needs two samples a shard: at most 4 replicas of 8.
        (
            "batch_size = 8",
            "batch_size = 8\nreplicas = 5",
            "train.replicas",
        ),
        // A decay of 1 would keep the initial weights for ever.
        (
            "batch_size = 8",
            "batch_size = 8\nema_decay = 1.0",
            "train.ema_decay",
        ),
        (
            "batch_size = 8",
            "batch_size = 8\nema_decay = -0.5",
            "train.ema_decay",
        ),
    ] {
        let text = base().replacen(from, to, 1);
        assert_ne!(text, base(), "{from}");
        let path = write(dir.path(), &text);
        let err = LoadedConfig::load(&path, &[]).unwrap_err().to_string();
        assert!(err.contains("bad.toml"), "{err}");
        assert!(err.contains(key), "{key}: {err}");
    }
}

#[test]
fn set_overrides_apply_and_are_validated() {
    let dir = tempfile::tempdir().unwrap();
    let path = common::tiny_config(dir.path(), "tiny", 1);
    let loaded = LoadedConfig::load(
        &path,
        &["train.epochs=4".into(), "model.variant=late".into()],
    )
    .unwrap();
    assert_eq!(loaded.config.train.epochs, 4);
    assert_eq!(loaded.config.model.variant, model::Variant::Late);
    let err = LoadedConfig::load(&path, &["train.lr=0".into()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("train.lr"), "{err}");
}

#[test]
fn batch_larger_than_the_data_fails_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = common::tiny_config(dir.path(), "tiny", 1);
    let loaded = LoadedConfig::load(&path, &["train.batch_size=4096".into()]).unwrap();
    let options = train::RunOptions {
        runs_dir: dir.path().join("runs"),
        backend: None,
        progress: false,
        verbose: false,
        max_train_batches: None,
        force: false,
    };
    let err = train::train(&loaded, &options, false)
        .unwrap_err()
        .to_string();
    assert!(err.contains("train.batch_size"), "{err}");
    assert!(err.contains("tiny.toml"), "{err}");
}

#[test]
fn dataset_of_another_task_fails_naming_both() {
    let dir = tempfile::tempdir().unwrap();
    let path = common::tiny_config(dir.path(), "tiny", 1);
    let text = std::fs::read_to_string(&path).unwrap().replacen(
        "task = \"classic_pih\"\nworkers",
        "task = \"medical_pipe\"\nworkers",
        1,
    );
    std::fs::write(&path, text).unwrap();
    let err = LoadedConfig::load(&path, &[]).unwrap_err().to_string();
    assert!(err.contains("data.synth.task"), "{err}");
    assert!(
        err.contains("MedicalPipe") && err.contains("ClassicPih"),
        "{err}"
    );
}
