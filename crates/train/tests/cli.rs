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
    let run_matrix = |config: &std::path::Path| {
        train_bin()
            .args(["matrix", "--no-progress", "--configs"])
            .arg(config)
            .arg("--runs-dir")
            .arg(&runs)
            .arg("--out")
            .arg(&table)
            .output()
            .unwrap()
    };
    let matrix = |expect_skip: bool| {
        let out = run_matrix(&config);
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
    // The same name with a changed config is not "done": refused without --force.
    // (Regression: a finished run counted as done whatever config it was trained with.)
    let changed = dir.path().join("changed");
    std::fs::create_dir_all(&changed).unwrap();
    let text = std::fs::read_to_string(&config)
        .unwrap()
        .replace("lr = 2e-3", "lr = 1e-3");
    let changed = changed.join("tiny.toml");
    std::fs::write(&changed, text).unwrap();
    let out = run_matrix(&changed);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("another config") && stderr.contains("--force"),
        "{stderr}"
    );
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
        .args(["--split", "test", "--estimates"])
        .arg(dir.path().join("estimates.csv"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Regression: this once only looked for the words. The test split of the training data,
    // evaluated again through `eval`, must give the numbers the run's report recorded.
    let eval: serde_json::Value =
        serde_json::from_slice(&std::fs::read(runs.join("tiny/eval.json")).unwrap()).unwrap();
    let m = &eval["metrics"];
    let number_before = |unit: &str| -> f64 {
        let i = stdout
            .find(unit)
            .unwrap_or_else(|| panic!("no {unit:?} in {stdout}"));
        stdout[..i]
            .split_whitespace()
            .last()
            .unwrap()
            .parse()
            .unwrap()
    };
    let samples = stdout
        .split('(')
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap();
    assert_eq!(
        samples.parse::<u64>().unwrap(),
        m["n"].as_u64().unwrap(),
        "{stdout}"
    );
    let angle = number_before("deg (circular)");
    let radius = number_before("mm, in/out");
    assert!(
        (angle - m["angle_mae_deg"].as_f64().unwrap()).abs() < 0.006,
        "{stdout} vs {m}"
    );
    assert!(
        (radius - m["radius_mae_mm"].as_f64().unwrap()).abs() < 6e-4,
        "{stdout} vs {m}"
    );
    // `--estimates`: a file the runs' own reader takes (header checked there), one row per
    // sample, whose errors average to the printed figures.
    let rows = train::report::read_estimates(&dir.path().join("estimates.csv")).unwrap();
    assert_eq!(rows.len() as u64, m["n"].as_u64().unwrap());
    let n = rows.len() as f64;
    let angle_rows = rows
        .iter()
        .map(|r| {
            let d = f64::from(r.alpha_deg - r.alpha_true_deg).rem_euclid(360.0);
            d.min(360.0 - d)
        })
        .sum::<f64>()
        / n;
    let radius_rows = rows
        .iter()
        .map(|r| f64::from(r.r_mm - r.r_true_mm).abs())
        .sum::<f64>()
        / n;
    assert!(
        (angle_rows - angle).abs() < 0.006,
        "{angle_rows} vs {angle}"
    );
    assert!(
        (radius_rows - radius).abs() < 6e-4,
        "{radius_rows} vs {radius}"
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

/// Without the `rerun` feature, `eval --record` says how to get it, before loading anything.
#[cfg(not(feature = "rerun"))]
#[test]
fn eval_record_without_the_rerun_feature_says_how_to_build_it() {
    let out = train_bin()
        .args([
            "eval",
            "--run",
            "/nonexistent/run",
            "--data",
            "/nonexistent/data",
        ])
        .args(["--record", "eval.rrd"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--features rerun"), "{stderr}");
}

/// `eval --record` (feature `rerun`): the worst frames of both lists, read back with the
/// SDK's decoder.
#[cfg(feature = "rerun")]
#[test]
fn eval_records_the_worst_frames_by_angle_and_by_radius() {
    let dir = tempfile::tempdir().unwrap();
    let config = common::tiny_config(dir.path(), "tiny", 1);
    let runs = dir.path().join("runs");
    let trained = train_bin()
        .args(["--no-progress", "--config"])
        .arg(&config)
        .arg("--runs-dir")
        .arg(&runs)
        .output()
        .unwrap();
    assert!(
        trained.status.success(),
        "{}",
        String::from_utf8_lossy(&trained.stderr)
    );
    let dataset = std::fs::read_dir(runs.join("datasets"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| !p.file_name().unwrap().to_string_lossy().starts_with('.'))
        .unwrap();
    let rrd = dir.path().join("eval.rrd");
    let out = train_bin()
        .args(["eval", "--run"])
        .arg(runs.join("tiny"))
        .arg("--data")
        .arg(&dataset)
        .args(["--split", "test", "--worst", "3", "--record"])
        .arg(&rrd)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let c = recording::read(&rrd).unwrap();
    assert_eq!(c.application.as_deref(), Some("pih_eval"));
    for list in ["worst_angle", "worst_radius"] {
        for e in [
            "rgb",
            "depth",
            "rgb/window",
            "rgb/hole",
            "error/angle_deg",
            "frame",
        ] {
            assert_eq!(c.rows(&format!("eval/{list}/{e}")), 3, "{list}/{e}");
        }
    }
}
