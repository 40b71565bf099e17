#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The `infer` binary: JSON lines with ground truth on the synthetic camera and on a replayed
//! dataset, with each engine; a missing or corrupt run fails naming the file; `--profile`
//! and the estimator's profile behind it.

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
            size_mm: None,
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

#[test]
fn int8_runs_on_the_calibration_it_writes_and_a_split_replays_alone() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let mut synth = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
    synth.n = 24;
    synth.seed = 5;
    let ds = dir.path().join("ds");
    let dataset = write_synthetic(&synth, &ds, &|_, _| {}).unwrap();
    let in_split = |split: data::Split| {
        dataset
            .samples()
            .iter()
            .filter(|s| s.effective_split() == split)
            .count()
    };
    let (run_s, ds_s) = (run.to_str().unwrap(), ds.to_str().unwrap());
    let int8 = || {
        infer()
            .args(["--run", run_s, "--dataset", ds_s, "--split", "test"])
            .args(["--kernel", "avx2-int8"])
            .output()
            .unwrap()
    };
    let stderr = |out: &std::process::Output| String::from_utf8_lossy(&out.stderr).into_owned();

    // Not calibrated yet: the error names the file and the command.
    let out = int8();
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("int8.json") && err.contains("--calibrate"),
        "{err}"
    );

    let out = infer()
        .args(["--run", run_s, "--dataset", ds_s, "--split", "train"])
        .arg("--calibrate")
        .output()
        .unwrap();
    if !infer::native::Kernel::Avx2Int8.is_available() {
        // Calibrating runs in f32 anywhere; running int8 needs AVX2.
        assert_success(&out);
        let out = int8();
        assert!(!out.status.success());
        assert!(stderr(&out).contains("not available"), "{}", stderr(&out));
        return;
    }
    assert_success(&out);
    assert!(
        stderr(&out).contains(&format!("{} frames", in_split(data::Split::Train))),
        "{}",
        stderr(&out)
    );
    let file: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("int8.json")).unwrap()).unwrap();
    assert_eq!(
        file["calibration"]["frames"].as_u64(),
        Some(in_split(data::Split::Train) as u64)
    );

    let out = int8();
    assert_success(&out);
    let lines = json_lines(&out.stdout);
    let test = in_split(data::Split::Test);
    assert!(test > 0);
    assert_eq!(lines.len(), test, "only the test split");
    assert!(lines.iter().all(|l| l["estimate"].is_object()), "{lines:?}");
    assert!(
        stderr(&out).contains("native/avx2-int8")
            && stderr(&out).contains("self-check: avx2-int8 agrees"),
        "{}",
        stderr(&out)
    );

    // A calibration with every range 10^4 times too wide quantises each activation to a few
    // levels: the load-time self-check sees the kernel disagree with the portable path, and
    // the stream runs on Burn instead, with every estimate.
    let mut wide = file.clone();
    for key in ["input_max", "input_abs_max"] {
        if let Some(ranges) = wide["calibration"][key].as_object_mut() {
            for v in ranges.values_mut() {
                *v = serde_json::json!(v.as_f64().unwrap() * 1e4);
            }
        }
    }
    std::fs::write(run.join("int8.json"), serde_json::to_vec(&wide).unwrap()).unwrap();
    let out = int8();
    assert_success(&out);
    let err = stderr(&out);
    assert!(
        err.contains("self-check: avx2-int8 failed on this CPU")
            && err.contains("running burn/flex instead")
            && err.contains("on burn/flex"),
        "{err}"
    );
    assert_eq!(json_lines(&out.stdout).len(), test, "every frame estimated");

    // A calibration of another training is refused.
    let mut stale = file.clone();
    stale["epochs"] = serde_json::json!(99);
    std::fs::write(run.join("int8.json"), serde_json::to_vec(&stale).unwrap()).unwrap();
    let out = int8();
    assert!(!out.status.success());
    assert!(stderr(&out).contains("after 99 epochs"), "{}", stderr(&out));
}

/// `--profile` prints each step's median time after the stream: the preprocessing, every
/// convolution and pool of the native engine (with what ran; `late`'s two streams), the
/// Burn network as one.
#[test]
fn profile_prints_each_step() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    for (engine, expected) in [
        (
            ["--kernel", "f32"],
            &[
                "preprocess",
                "net.rgb.conv1",
                "7x7/2",
                "net.depth.maxpool",
                "net.rgb.layer4.1.conv2",
                "portable",
            ][..],
        ),
        (
            ["--engine", "burn"],
            &["preprocess", "network", "burn/"][..],
        ),
    ] {
        let out = infer()
            .args(["--run", run.to_str().unwrap(), "--frames", "4", "--profile"])
            .args(engine)
            .output()
            .unwrap();
        assert_success(&out);
        assert_eq!(json_lines(&out.stdout).len(), 4, "{engine:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        let table = stderr
            .split("per step over the last 4 frame(s)")
            .nth(1)
            .unwrap_or_else(|| panic!("{engine:?}: no profile in {stderr}"));
        for word in expected {
            assert!(table.contains(word), "{engine:?}: no {word} in {table}");
        }
    }
    // Without the flag, no table.
    let out = infer()
        .args(["--run", run.to_str().unwrap(), "--frames", "1"])
        .output()
        .unwrap();
    assert_success(&out);
    assert!(!String::from_utf8_lossy(&out.stderr).contains("per step"));
}

/// The estimator's profile (what `--profile` prints) keeps the latest `PROFILE_FRAMES`
/// frames, every step's times among them; off, it is empty.
#[test]
fn the_estimators_profile_keeps_the_latest_frames() {
    use infer::{Engine, Estimator, PROFILE_FRAMES, native::Kernel};
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let cell =
        data::SyntheticCell::new(SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo))
            .unwrap();
    let frame = cell.scene(7).0;
    let mut plain = Estimator::from_run_with(&run, Engine::Native(Kernel::F32)).unwrap();
    plain.estimate(&frame).unwrap();
    assert!(plain.profile().is_empty());
    let mut estimator = Estimator::from_run_with(&run, Engine::Native(Kernel::F32))
        .unwrap()
        .with_profile(true);
    for _ in 0..PROFILE_FRAMES + 3 {
        estimator.estimate(&frame).unwrap();
    }
    let profile = estimator.profile();
    // The preprocessing, then 23 steps of each of late's two backbones.
    assert_eq!(profile.len(), 1 + 2 * 23);
    assert_eq!(profile[0].name, "preprocess");
    assert_eq!(profile[1].name, "net.rgb.input");
    for step in &profile {
        assert_eq!(step.frames, PROFILE_FRAMES, "{}", step.name);
        assert!(step.p50_ms >= 0.0 && step.mean_ms >= 0.0, "{step:?}");
    }
    assert!(profile.iter().any(|s| s.p50_ms > 0.0));
}

#[test]
fn kernels_lists_every_kernel_as_run_or_refused_with_the_reason() {
    let out = infer().arg("--kernels").output().unwrap();
    assert_success(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.starts_with("CPU: "), "{text}");
    for k in infer::native::Kernel::ALL
        .into_iter()
        .chain([infer::native::Kernel::Avx2Int8])
    {
        let line = text
            .lines()
            .find(|l| l.trim_start().starts_with(&format!("{} ", k.name())))
            .unwrap_or_else(|| panic!("no line for {}: {text}", k.name()));
        if k.is_available() {
            assert!(line.ends_with("runs here"), "{line}");
        } else {
            assert!(line.contains("refused here: "), "{line}");
        }
    }
    // As on a CPU without AMX: the AMX kernel is refused, naming why.
    let out = infer()
        .arg("--kernels")
        .env(infer::native::NO_AMX_ENV, "1")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.lines()
            .any(|l| l.contains("amx-bf16") && l.contains("refused here")),
        "{text}"
    );
}
