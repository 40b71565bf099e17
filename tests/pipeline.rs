#![allow(clippy::unwrap_used, clippy::expect_used)]
//! End to end: synthesise data, train a tiny model for six epochs, check that its angle beats
//! the best constant guess, evaluate it, and reload the run directory into a model that gives
//! the same estimates.

mod common;

use std::sync::Arc;

use common::Tiny;

use pih::data::{CameraKind, Dataset, Split, SynthConfig, Task, write_synthetic};
use pih::infer::native::Kernel;
use pih::infer::{DatasetReplay, Engine, Estimator, InsertGate};
use pih::model::Backend;
use pih::model::decode::circular_error_deg;
use pih::train::RunDir;
use pih::train::config::LoadedConfig;

#[test]
fn train_evaluate_beat_a_constant_guess_and_reload() {
    let dir = tempfile::tempdir().unwrap();
    let summary = Tiny {
        name: "e2e",
        seed: 5,
        task: "medical_pipe",
        camera: Some("lidar"),
        scenes: 240,
        synth_seed: 2,
        variant: "late",
        epochs: 6,
        batch_size: 8,
        lr: 2e-3,
        patches: 2,
    }
    .train(dir.path());
    assert_eq!(summary.history.len(), 6);
    assert!(summary.history.iter().all(|m| m.train_loss.is_finite()));
    let test = summary.test;
    assert!(test.n > 0);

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
        "inout.svg",
        "plane_angle.svg",
        "plane_radius.svg",
        "training.svg",
    ] {
        let svg = std::fs::read_to_string(run.plots_dir().join(plot)).unwrap();
        assert!(svg.contains("<svg"), "{plot}");
    }

    // Reload from the run directory alone and evaluate the test split again: same numbers.
    let device = Backend::Flex.device().unwrap();
    let (manifest, model) = run.load_model(&device).unwrap();
    let loaded = LoadedConfig::load(&dir.path().join("e2e.toml"), &[]).unwrap();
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
    // Regression: this test once accepted any angle MAE <= 180 deg and any radius in the
    // label range. Six epochs on 240 scenes teach a 1/8-width network the angle, not yet the
    // radius (the quick start's scale does: 0.31 mm). So the bound is on the angle, against
    // the best constant guess on this very split: what a model that ignores its input, or a
    // pipeline that scrambles labels, cannot beat.
    let circular = |a: f32, b: f32| pih::model::decode::circular_error_deg(a, b);
    let constant_mae = (0..360)
        .map(|guess| {
            records
                .iter()
                .map(|r| circular(guess as f32, r.alpha_true_deg))
                .sum::<f32>()
                / records.len() as f32
        })
        .fold(f32::INFINITY, f32::min);
    // The radius likewise, against the best constant radius (the median of the labels):
    // six epochs do not yet beat it clearly, but a decoder that scales or offsets the radius
    // wrongly (bins against the wrong r_max, the wrong unit) is far worse than it.
    let mut radii: Vec<f32> = records.iter().map(|r| r.r_true_mm).collect();
    radii.sort_by(f32::total_cmp);
    let median = radii[radii.len() / 2];
    let constant_radius = records
        .iter()
        .map(|r| f64::from((r.r_true_mm - median).abs()))
        .sum::<f64>()
        / records.len() as f64;
    eprintln!(
        "angle MAE {:.1} deg vs the best constant guess's {constant_mae:.1} deg; radius MAE \
         {:.3} mm vs the median's {constant_radius:.3} mm",
        test.angle_mae_deg, test.radius_mae_mm
    );
    assert!(
        test.radius_mae_mm < 1.5 * constant_radius,
        "radius MAE {} mm against the median's {constant_radius} mm",
        test.radius_mae_mm
    );
    assert!(
        test.angle_mae_deg < 0.8 * f64::from(constant_mae),
        "angle MAE {} deg does not clearly beat the constant guess ({constant_mae} deg)",
        test.angle_mae_deg
    );
    assert_eq!(again.n, test.n);
    assert!((again.angle_mae_deg - test.angle_mae_deg).abs() < 1e-6);
    assert!((again.radius_mae_mm - test.radius_mae_mm).abs() < 1e-6);

    // Replay new scenes through `infer`'s stream loop, on Burn and on the native engine: every
    // JSON line carries the estimate the training crate's evaluation gives for that frame,
    // with the frame's ground truth.
    let mut synth = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Lidar);
    synth.n = 12;
    synth.seed = 99;
    let replay_dir = dir.path().join("replay");
    let replay = Arc::new(write_synthetic(&synth, &replay_dir, &|_, _| {}).unwrap());
    let all: Vec<usize> = (0..replay.len()).collect();
    let expected = pih::train::eval::predict(
        &model,
        replay.clone(),
        all,
        &manifest.preprocess,
        1,
        4,
        1,
        manifest.r_max_mm,
        manifest.eval.threshold,
        &device,
    )
    .unwrap();
    for (engine, tol_deg, tol_mm) in [
        (Engine::Burn(Backend::Flex), 1e-3, 1e-4),
        (Engine::Native(Kernel::F32), 1e-2, 1e-3),
        (Engine::Native(Kernel::best()), 2.0, 0.1),
    ] {
        let mut estimator = Estimator::from_run_with(&summary.dir, engine).unwrap();
        let mut source = DatasetReplay::open(&replay_dir, None, None).unwrap();
        let mut gate = InsertGate::new(2);
        let mut out = Vec::new();
        let stream = pih::infer::stream::run(
            &mut estimator,
            &mut source,
            &mut gate,
            &mut out,
            None,
            false,
        )
        .unwrap();
        assert_eq!((stream.frames, stream.scored, stream.rejected), (12, 12, 0));
        let lines: Vec<serde_json::Value> = String::from_utf8(out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 12);
        let (mut angle, mut radius) = (0.0, 0.0);
        for (i, (line, want)) in lines.iter().zip(&expected).enumerate() {
            let get = |a: &str, b: &str| line[a][b].as_f64().unwrap() as f32;
            let sample = &replay.samples()[i];
            assert_eq!(line["frame"].as_u64(), Some(i as u64));
            assert!((get("truth", "alpha_deg") - sample.alpha_deg).abs() < 1e-4);
            assert!((get("truth", "r_mm") - sample.r_mm).abs() < 1e-4);
            let (a, r) = (get("estimate", "alpha_deg"), get("estimate", "r_mm"));
            let confidence = get("estimate", "confidence");
            // A barely trained model is often nearly uniform over the angle bins, where the
            // angle is undefined (resultant length ~0) and any rounding moves it: compare
            // the angle where the distribution has a direction (Burn and f32: always).
            let angle_defined = want.confidence >= 0.3 || tol_deg < 1.0;
            assert!(
                (!angle_defined || circular_error_deg(a, want.alpha_deg) <= tol_deg)
                    && (r - want.r_mm).abs() <= tol_mm
                    && (confidence - want.confidence).abs() <= 0.05,
                "{engine}: frame {i}: {line} vs {want:?}"
            );
            angle += f64::from(circular_error_deg(a, sample.alpha_deg)) / 12.0;
            radius += f64::from((r - sample.r_mm).abs()) / 12.0;
            assert!(line["estimate"]["latency"].as_f64().unwrap() > 0.0);
        }
        assert!((stream.angle_mae_deg - angle).abs() < 1e-3);
        assert!((stream.radius_mae_mm - radius).abs() < 1e-4);
        // The stream's figures are the evaluation's on these frames (checked above, frame by
        // frame); no separate bound on 12 frames.
    }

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
