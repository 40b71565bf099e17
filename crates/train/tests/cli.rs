#![allow(clippy::unwrap_used, clippy::expect_used)]
//! `train eval` and `train matrix` on a tiny config, through the binary.

mod common;

use std::process::Command;

fn train_bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_train"))
}

#[test]
fn matrix_trains_skips_finished_runs_and_writes_a_table_then_eval_reads_any_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let config = common::tiny_config(dir.path(), "tiny", 1);
    let runs = dir.path().join("runs");
    let table = dir.path().join("table.md");
    let matrix = |expect_skip: bool| {
        let out = train_bin()
            .args(["matrix", "--no-progress", "--configs"])
            .arg(&config)
            .arg("--runs-dir")
            .arg(&runs)
            .arg("--out")
            .arg(&table)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(stdout.contains("done, skipped"), expect_skip, "{stdout}");
    };
    matrix(false);
    matrix(true);
    let text = std::fs::read_to_string(&table).unwrap();
    assert!(text.contains("| task | early |"), "{text}");
    assert!(
        text.contains("| ClassicPih |") && text.contains("° /"),
        "{text}"
    );

    let dataset = std::fs::read_dir(runs.join("datasets"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| !p.file_name().unwrap().to_string_lossy().starts_with('.'))
        .unwrap();
    let out = train_bin()
        .args(["eval", "--run"])
        .arg(runs.join("tiny"))
        .arg("--data")
        .arg(&dataset)
        .args(["--split", "test"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("angle MAE") && stdout.contains("radius MAE"),
        "{stdout}"
    );

    // A dataset of another task is refused, naming both.
    let other = dir.path().join("other");
    let cfg = data::SynthConfig {
        n: 5,
        ..data::SynthConfig::for_task(data::Task::MedicalPipe, data::CameraKind::Stereo)
    };
    data::write_synthetic(&cfg, &other, &|_, _| {}).unwrap();
    let out = train_bin()
        .args(["eval", "--run"])
        .arg(runs.join("tiny"))
        .arg("--data")
        .arg(&other)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("MedicalPipe") && stderr.contains("ClassicPih"),
        "{stderr}"
    );
}
