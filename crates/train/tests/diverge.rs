#![allow(clippy::unwrap_used, clippy::expect_used)]
//! A run whose loss becomes NaN or infinite stops with an error naming the epoch and batch,
//! and saves no weights of the diverged step.

mod common;

use std::process::Command;

#[test]
fn a_diverging_run_stops_and_saves_no_nan_weights() {
    // Regression: a NaN loss was never detected; NaN weights were checkpointed and became
    // the final model.
    let dir = tempfile::tempdir().unwrap();
    let config = common::tiny_config(dir.path(), "diverge", 2);
    let runs = dir.path().join("runs");
    let out = Command::new(env!("CARGO_BIN_EXE_train"))
        .args(["--config", config.to_str().unwrap(), "--no-progress"])
        .args(["--set", "train.lr=1e38", "--runs-dir"])
        .arg(&runs)
        .output()
        .unwrap();
    assert!(!out.status.success(), "a run at lr 1e38 finished");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("diverged") && err.contains("epoch 1"), "{err}");
    let run = runs.join("diverge");
    assert!(!run.join("model.bpk").exists());
    assert!(!run.join("run.json").exists());
    let checkpoints: Vec<_> = std::fs::read_dir(run.join("checkpoint"))
        .map(|d| d.flatten().map(|e| e.file_name()).collect())
        .unwrap_or_default();
    assert!(checkpoints.is_empty(), "{checkpoints:?}");
}
