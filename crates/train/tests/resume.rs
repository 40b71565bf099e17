#![allow(clippy::unwrap_used, clippy::expect_used)]
//! A run killed with SIGKILL mid-training and resumed ends with the same metrics as an
//! uninterrupted run with the same seed.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

fn train_bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_train"))
}

fn metrics(run: &Path) -> (String, serde_json::Value) {
    let eval: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("eval.json")).unwrap()).unwrap();
    (
        std::fs::read_to_string(run.join("metrics.jsonl")).unwrap(),
        // The dataset path differs between the two runs folders; the numbers must not.
        serde_json::json!({ "metrics": eval["metrics"], "gate": eval["gate"] }),
    )
}

#[test]
fn sigkilled_and_resumed_run_matches_an_uninterrupted_one() {
    let dir = tempfile::tempdir().unwrap();
    let epochs = 4;
    let config = common::tiny_config(dir.path(), "tiny", epochs);

    // Uninterrupted reference.
    let status = train_bin()
        .args([
            "--config",
            config.to_str().unwrap(),
            "--no-progress",
            "--runs-dir",
        ])
        .arg(dir.path().join("a"))
        .status()
        .unwrap();
    assert!(status.success());

    // Interrupted: kill as soon as the first checkpoint is complete.
    let runs = dir.path().join("b");
    let mut child = train_bin()
        .args([
            "--config",
            config.to_str().unwrap(),
            "--no-progress",
            "--runs-dir",
        ])
        .arg(&runs)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let state = runs.join("tiny/checkpoint/state.json");
    let started = Instant::now();
    while !state.exists() {
        assert!(
            started.elapsed() < Duration::from_secs(300),
            "no checkpoint appeared"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "training ended before the kill"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL on Unix
    let status = child.wait().unwrap();
    assert!(!status.success(), "the run finished before it was killed");
    assert!(
        !runs.join("tiny/model.bpk").exists(),
        "the run was killed after it finished"
    );
    let saved: serde_json::Value = serde_json::from_slice(&std::fs::read(&state).unwrap()).unwrap();
    assert!(saved["epoch"].as_u64().unwrap() < epochs as u64);

    let status = train_bin()
        .args(["--no-progress", "--resume"])
        .arg(runs.join("tiny"))
        .status()
        .unwrap();
    assert!(status.success());

    let (a_metrics, a_eval) = metrics(&dir.path().join("a/tiny"));
    let (b_metrics, b_eval) = metrics(&runs.join("tiny"));
    // Wall-clock fields differ; everything learned must not.
    let strip = |jsonl: &str| -> Vec<serde_json::Value> {
        jsonl
            .lines()
            .map(|l| {
                let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
                for k in ["samples_per_s", "seconds", "data_wait_s"] {
                    v.as_object_mut().unwrap().remove(k);
                }
                v
            })
            .collect()
    };
    assert_eq!(strip(&a_metrics), strip(&b_metrics));
    assert_eq!(a_eval, b_eval);
}

#[test]
fn resume_refuses_a_missing_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("runs/none");
    std::fs::create_dir_all(&run).unwrap();
    let out = train_bin()
        .args(["--no-progress", "--resume"])
        .arg(&run)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("config.toml"), "{err}");
}
