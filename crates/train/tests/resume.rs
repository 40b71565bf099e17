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

/// On two data-parallel replicas (`train.replicas = 2`; the ten-kill test below runs on
/// one) and with a weight average (`train.ema_decay`, checkpointed beside the weights): the
/// kill, and the threads' timing in three processes, must not change what is learned.
#[test]
fn sigkilled_and_resumed_run_matches_an_uninterrupted_one() {
    let dir = tempfile::tempdir().unwrap();
    let epochs = 4;
    let config = common::tiny_config(dir.path(), "tiny", epochs);
    let text = std::fs::read_to_string(&config).unwrap();
    let two = text.replace(
        "batch_size = 8\n",
        "batch_size = 8\nreplicas = 2\nema_decay = 0.9\n",
    );
    assert_ne!(two, text);
    std::fs::write(&config, two).unwrap();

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

    let resolved = std::fs::read_to_string(dir.path().join("a/tiny/config.toml")).unwrap();
    assert!(resolved.contains("replicas = 2"), "{resolved}");
    assert!(resolved.contains("ema_decay = 0.9"), "{resolved}");
    // The run keeps the average: its model is the last checkpoint's average, not its weights.
    let a = dir.path().join("a/tiny");
    let last = a.join(format!("checkpoint/epoch-{epochs:04}"));
    let kept = std::fs::read(a.join("model.bpk")).unwrap();
    assert_eq!(kept, std::fs::read(last.with_extension("ema.bpk")).unwrap());
    assert_ne!(
        kept,
        std::fs::read(last.with_extension("model.bpk")).unwrap()
    );
    let (jsonl, _) = metrics(&a);
    assert_eq!(
        jsonl.matches("\"ema\":{\"val_loss\"").count(),
        epochs,
        "{jsonl}"
    );
    let report = std::fs::read_to_string(a.join("report.md")).unwrap();
    assert!(report.contains("moving average of the weights"), "{report}");
    // Wall-clock fields differ; everything learned must not.
    assert_eq!(
        learned(&dir.path().join("a/tiny")),
        learned(&runs.join("tiny"))
    );
}

/// Learned numbers of a run: metrics.jsonl without its wall-clock fields, and eval.json's
/// metrics.
fn learned(run: &Path) -> (Vec<serde_json::Value>, serde_json::Value) {
    let (jsonl, eval) = metrics(run);
    let lines = jsonl
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            for k in ["samples_per_s", "seconds", "data_wait_s"] {
                v.as_object_mut().unwrap().remove(k);
            }
            v
        })
        .collect();
    (lines, eval)
}

/// Ten kills at random points, each restart allowed to save at most one more epoch, so the
/// run cannot finish within the ten however fast the CPU is (a fixed time budget per restart
/// did let a fast machine finish after eight); then one more kill after the last epoch's
/// checkpoint, while the final model and report are written.
#[test]
fn killed_ten_times_at_random_points_the_resumed_run_matches_an_uninterrupted_one() {
    let dir = tempfile::tempdir().unwrap();
    let epochs: u64 = 16;
    let runs = dir.path().join("runs");
    // The reference run and the interrupted one share the runs folder, so the interrupted
    // one finds the synthetic data cached and every kill lands in start-up, training,
    // checkpointing or the final report.
    let reference = common::tiny_config(dir.path(), "reference", epochs as usize);
    let timed = Instant::now();
    let status = train_bin()
        .args([
            "--config",
            reference.to_str().unwrap(),
            "--no-progress",
            "--runs-dir",
        ])
        .arg(&runs)
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    // Kill windows scale with this machine's speed: up to a sixth of the uninterrupted run, at
    // least 1.5 s, so that restarts still reach checkpoints on a slow CPU or while the tests
    // beside this one load it (with at least 620 ms, ten restarts under the full suite once
    // all died in start-up). The shortest epoch bounds how long a restart may run on after
    // saving one, so a long window cannot let the run finish within the ten.
    let window = (timed.elapsed() / 6).max(Duration::from_millis(1500));
    let shortest_epoch = learned_seconds(&runs.join("reference"))
        .into_iter()
        .fold(f64::INFINITY, f64::min);
    assert!(shortest_epoch.is_finite() && shortest_epoch > 0.0);
    let after_save = Duration::from_secs_f64(shortest_epoch / 2.0);
    eprintln!(
        "uninterrupted run: {:?}, kill window {window:?}, at most {after_save:?} after a save",
        timed.elapsed()
    );

    let config = common::tiny_config(dir.path(), "tiny", epochs as usize);
    let run = runs.join("tiny");
    let state = run.join("checkpoint/state.json");
    let start = |resume: bool| {
        let mut cmd = train_bin();
        if resume {
            cmd.args(["--no-progress", "--resume"]).arg(&run);
        } else {
            cmd.args([
                "--config",
                config.to_str().unwrap(),
                "--no-progress",
                "--runs-dir",
            ])
            .arg(&runs);
        }
        cmd.stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let epoch_saved = || -> u64 {
        std::fs::read(&state)
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
            .and_then(|v| v["epoch"].as_u64())
            .unwrap_or(0)
    };
    // Kill points from a fixed LCG.
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut draw = |max: Duration| -> Duration {
        seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
        Duration::from_micros((seed >> 33) % (max.as_micros() as u64).max(1))
    };
    // Runs `child` until `delay` has passed or, once the saved epoch reaches `until`, for
    // `after` more; kills it then. Returns whether it finished by itself first.
    let run_then_kill =
        |mut child: std::process::Child, delay: Duration, until: u64, after: Duration| -> bool {
            let t = Instant::now();
            let mut saved_at: Option<Instant> = None;
            while child.try_wait().unwrap().is_none() {
                if t.elapsed() >= delay || saved_at.is_some_and(|s| s.elapsed() >= after) {
                    break;
                }
                if saved_at.is_none() && epoch_saved() >= until {
                    saved_at = Some(Instant::now());
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            if !out.status.success() {
                // Killed (no exit code), never a failure of its own.
                assert!(
                    out.status.code().is_none(),
                    "a run failed by itself: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            out.status.success()
        };

    let mut kills = Vec::new();
    while kills.len() < 10 {
        let before = epoch_saved();
        let delay = Duration::from_millis(20) + draw(window);
        let after = draw(after_save);
        let finished = run_then_kill(start(state.exists()), delay, before + 1, after);
        assert!(!finished, "the run finished after only {kills:?}");
        kills.push((delay, epoch_saved()));
    }
    eprintln!("kills (delay, epochs saved after it): {kills:?}");
    // The kills interrupted training itself, not only its start-up.
    let progressed = kills.last().map_or(0, |k| k.1);
    assert!(
        progressed >= 2,
        "no checkpoint between the kills: {kills:?}"
    );
    assert!(progressed < epochs, "{kills:?}");

    // Once more after the last epoch's checkpoint: the final model and report are being
    // written (the run may also finish first; both must resume to the same end).
    let finished = run_then_kill(start(true), Duration::MAX, epochs, draw(window));
    if !finished {
        let out = start(true).wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    assert_eq!(
        learned(&runs.join("reference")),
        learned(&run),
        "after {kills:?}"
    );
    assert!(!run.join("lock").exists());
}

/// Each epoch's wall-clock seconds from a run's metrics.jsonl.
fn learned_seconds(run: &Path) -> Vec<f64> {
    let (jsonl, _) = metrics(run);
    jsonl
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            v["seconds"].as_f64().unwrap()
        })
        .collect()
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

#[test]
fn disk_full_while_checkpointing_leaves_the_previous_checkpoint_intact() {
    // The second epoch's weights are written to /dev/full: `write_atomic` creates its
    // temporary file through a symlink planted at the name it will use, and every write to
    // /dev/full fails with ENOSPC, as on a full disk.
    let dir = tempfile::tempdir().unwrap();
    let config = common::tiny_config(dir.path(), "full", 2);
    let runs = dir.path().join("runs");
    let checkpoint = runs.join("full/checkpoint");
    std::fs::create_dir_all(&checkpoint).unwrap();
    let child = train_bin()
        .args([
            "--config",
            config.to_str().unwrap(),
            "--no-progress",
            "--runs-dir",
        ])
        .arg(&runs)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let trap = checkpoint.join(format!(".epoch-0002.model.bpk.tmp-{}", child.id()));
    std::os::unix::fs::symlink("/dev/full", &trap).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success(), "the run did not hit the full disk");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("epoch-0002.model.bpk") && err.contains("No space left"),
        "{err}"
    );

    // The previous checkpoint is whole and is the one the state points at.
    let state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(checkpoint.join("state.json")).unwrap()).unwrap();
    assert_eq!(state["epoch"].as_u64(), Some(1));
    assert!(!checkpoint.join("epoch-0002.model.bpk").exists());
    assert!(checkpoint.join("epoch-0001.model.bpk").exists());
    assert!(checkpoint.join("epoch-0001.optim.bin").exists());

    // Disk freed: the run resumes from it and finishes.
    let _ = std::fs::remove_file(&trap); // write_atomic already removed its temporary name
    let status = train_bin()
        .args(["--no-progress", "--resume"])
        .arg(runs.join("full"))
        .status()
        .unwrap();
    assert!(status.success());
    let metrics = std::fs::read_to_string(runs.join("full/metrics.jsonl")).unwrap();
    assert_eq!(metrics.lines().count(), 2);
}
