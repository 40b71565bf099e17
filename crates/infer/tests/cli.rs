#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The `infer` binary: JSON lines with ground truth on the synthetic camera and on a replayed
//! dataset, with each engine; a missing or corrupt run fails naming the file.

use std::process::Command;

use data::{CameraKind, PreprocessSpec, RoiSpec, SynthConfig, Task, write_synthetic};
use model::{ModelConfig, Variant};

fn infer() -> Command {
    Command::new(env!("CARGO_BIN_EXE_infer"))
}

fn tiny_run(dir: &std::path::Path) -> std::path::PathBuf {
    let run = dir.join("run");
    let model = ModelConfig::new(Variant::Late)
        .with_width(0.125)
        .with_input_size(32);
    let preprocess = PreprocessSpec {
        input_size: 32,
        roi: RoiSpec {
            x_frac: 0.5,
            y_frac: 0.5,
            size_frac: 0.4,
        },
        ..PreprocessSpec::default()
    };
    rundir::write_untrained(&run, &model, &preprocess, Task::MedicalPipe).unwrap();
    run
}

fn assert_success(out: &std::process::Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn json_lines(stdout: &[u8]) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn synthetic_camera_and_dataset_replay_print_one_line_per_frame() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    for engine in [
        ["--engine", "burn"],
        ["--kernel", "f32"],
        ["--engine", "native"],
        ["--engine", "auto"],
    ] {
        let out = infer()
            .args(["--run", run.to_str().unwrap(), "--frames", "3"])
            .args(engine)
            .output()
            .unwrap();
        assert_success(&out);
        let lines = json_lines(&out.stdout);
        assert_eq!(lines.len(), 3, "{engine:?}");
        for (i, line) in lines.iter().enumerate() {
            assert_eq!(line["frame"].as_u64(), Some(i as u64));
            let alpha = line["estimate"]["alpha_deg"].as_f64().unwrap();
            assert!((0.0..360.0).contains(&alpha), "{line}");
            assert!(line["truth"]["r_mm"].as_f64().is_some(), "{line}");
        }
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains("frames/s") && stderr.contains("p99"),
            "{stderr}"
        );
    }

    let mut synth = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
    synth.n = 4;
    synth.seed = 3;
    let ds = dir.path().join("ds");
    let dataset = write_synthetic(&synth, &ds, &|_, _| {}).unwrap();
    let out = infer()
        .args([
            "--run",
            run.to_str().unwrap(),
            "--dataset",
            ds.to_str().unwrap(),
        ])
        .args(["--rate", "100", "--engine", "burn"])
        .output()
        .unwrap();
    assert_success(&out);
    let lines = json_lines(&out.stdout);
    assert_eq!(lines.len(), 4);
    for (line, sample) in lines.iter().zip(dataset.samples()) {
        let truth = line["truth"]["alpha_deg"].as_f64().unwrap() as f32;
        assert!((truth - sample.alpha_deg).abs() < 1e-4);
    }
}

#[test]
fn missing_or_corrupt_model_fails_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let fails_naming_the_model = || {
        let out = infer()
            .args(["--run", run.to_str().unwrap(), "--frames", "1"])
            .output()
            .unwrap();
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("model.bpk"), "{stderr}");
    };
    std::fs::write(run.join("model.bpk"), b"not a model").unwrap();
    fails_naming_the_model();
    std::fs::remove_file(run.join("model.bpk")).unwrap();
    fails_naming_the_model();
}

#[test]
fn a_corrupt_png_in_a_replay_is_an_error_line_and_the_stream_goes_on() {
    // Regression: one unreadable frame aborted the whole replay.
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let mut synth = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
    synth.n = 3;
    let ds = dir.path().join("ds");
    let dataset = write_synthetic(&synth, &ds, &|_, _| {}).unwrap();
    let victim = ds.join(&dataset.samples()[1].rgb);
    std::fs::write(&victim, b"\x89PNG\r\n\x1a\n truncated").unwrap();
    let out = infer()
        .args([
            "--run",
            run.to_str().unwrap(),
            "--dataset",
            ds.to_str().unwrap(),
        ])
        .args(["--engine", "burn"])
        .output()
        .unwrap();
    assert_success(&out);
    let lines = json_lines(&out.stdout);
    assert_eq!(lines.len(), 3, "{lines:?}");
    assert!(lines[0]["estimate"].is_object() && lines[2]["estimate"].is_object());
    assert_eq!(lines[1]["frame"].as_u64(), Some(1));
    let error = lines[1]["error"].as_str().unwrap();
    let name = victim.file_name().unwrap().to_string_lossy();
    assert!(error.contains(name.as_ref()), "{error}");
}

#[test]
fn an_absurd_rate_is_a_clear_error() {
    // Regression: `--rate 1e-300` panicked in `Duration::from_secs_f64`.
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let out = infer()
        .args([
            "--run",
            run.to_str().unwrap(),
            "--frames",
            "1",
            "--rate",
            "1e-300",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("rate") && !stderr.contains("panicked"),
        "{stderr}"
    );
}
