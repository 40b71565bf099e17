#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Run directories: one writer at a time, no silent overwrite, the manifest as the commit
//! point, and checkpoints verified before a resume.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn train(config: &Path, runs: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_train"))
        .args([
            "--config",
            config.to_str().unwrap(),
            "--no-progress",
            "--runs-dir",
        ])
        .arg(runs)
        .args(extra)
        .output()
        .unwrap()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn setup(name: &str, epochs: usize) -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let config = common::tiny_config(dir.path(), name, epochs);
    let runs = dir.path().join("runs");
    (dir, config, runs)
}

#[test]
fn a_finished_name_is_not_overwritten_without_force() {
    // Regression: training again under the same name silently overwrote the old run.
    let (_dir, config, runs) = setup("again", 1);
    assert!(train(&config, &runs, &[]).status.success());
    let manifest = std::fs::read(runs.join("again/run.json")).unwrap();
    let out = train(&config, &runs, &[]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("already exists (finished)") && err.contains("--force"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(runs.join("again/run.json")).unwrap(),
        manifest
    );
    let out = train(&config, &runs, &["--force"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(runs.join("again/run.json").exists() && !runs.join("again/lock").exists());
}

#[test]
fn a_run_being_written_refuses_a_second_writer_naming_it() {
    // Regression: two trainings with one name deleted each other's checkpoints.
    let (_dir, config, runs) = setup("busy", 1);
    let mut holder = Command::new("sleep").arg("30").spawn().unwrap();
    std::fs::create_dir_all(runs.join("busy")).unwrap();
    std::fs::write(runs.join("busy/lock"), format!("{}\n", holder.id())).unwrap();
    let out = train(&config, &runs, &[]);
    holder.kill().unwrap();
    let _ = holder.wait();
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains(&format!("being written by process {}", holder.id())),
        "{err}"
    );
    // The holder is gone: its lock is stale and the run goes ahead.
    let out = train(&config, &runs, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
}

#[test]
fn a_forced_run_killed_mid_training_leaves_no_stale_manifest() {
    // Regression: the final weights were written before run.json, and a new run left the
    // old run.json in place, so a crash could pair new weights with an old manifest.
    let (_dir, config, runs) = setup("commit", 3);
    assert!(train(&config, &runs, &[]).status.success());
    let mut child = Command::new(env!("CARGO_BIN_EXE_train"))
        .args([
            "--config",
            config.to_str().unwrap(),
            "--no-progress",
            "--force",
            "--runs-dir",
        ])
        .arg(&runs)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let state = runs.join("commit/checkpoint/state.json");
    let started = Instant::now();
    // The forced run clears the old checkpoint first; wait for its own first one.
    while !state.exists() || runs.join("commit/run.json").exists() {
        assert!(
            started.elapsed() < Duration::from_secs(300),
            "no new checkpoint"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "finished before the kill"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    let _ = child.wait();
    assert!(
        !runs.join("commit/run.json").exists(),
        "a manifest survived next to the new run's files"
    );
    assert!(rundir::RunDir::at(runs.join("commit")).manifest().is_err());
}

#[test]
fn a_truncated_checkpoint_is_named_on_resume() {
    // Regression: a checkpoint cut short was never tested; resume must say exactly what is
    // wrong. The run keeps a weight average, whose file is checked the same way.
    for file in ["model.bpk", "optim.bin", "ema.bpk"] {
        let (_dir, config, runs) = setup("cut", 2);
        let ema = ["--set", "train.ema_decay=0.9"];
        assert!(train(&config, &runs, &ema).status.success());
        // The last checkpoint stays after a run; cut one of its files in half.
        let target = runs.join(format!("cut/checkpoint/epoch-0002.{file}"));
        let bytes = std::fs::read(&target).unwrap();
        std::fs::write(&target, &bytes[..bytes.len() / 2]).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_train"))
            .args(["--no-progress", "--resume"])
            .arg(runs.join("cut"))
            .output()
            .unwrap();
        assert!(!out.status.success(), "resumed from a truncated {file}");
        let err = stderr(&out);
        assert!(
            err.contains(&format!("epoch-0002.{file}")) && err.contains("truncated or corrupt"),
            "{err}"
        );
    }
}
