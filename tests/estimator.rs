#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Train a tiny model, then estimate frames of its test split through `Estimator`: the
//! estimates equal the training crate's evaluation of the same frames (one preprocessing path).

mod common;

use std::sync::Arc;

use common::Tiny;

use burn::module::Module;
use pih::data::{Dataset, Split};
use pih::infer::{Estimator, InferError};
use pih::model::Backend;
use pih::train;

/// The synthetic dataset the tiny run under `dir` trained on, and its test split.
fn trained_dataset(dir: &std::path::Path) -> (Arc<Dataset>, Vec<usize>) {
    let ds_dir = std::fs::read_dir(dir.join("runs/datasets"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| !p.file_name().unwrap().to_string_lossy().starts_with('.'))
        .unwrap();
    let dataset = Arc::new(Dataset::open(&ds_dir).unwrap());
    let test = dataset.split_indices(Split::Test);
    (dataset, test)
}

/// The training crate's evaluation of the frames `test` of `dataset` by the run in `run`.
fn evaluation(
    run: &std::path::Path,
    dataset: &Arc<Dataset>,
    test: &[usize],
    manifest: &pih::rundir::RunManifest,
) -> Vec<train::eval::Record> {
    train::eval::predict(
        &train::RunDir::at(run)
            .load_model(&Backend::Flex.device().unwrap())
            .unwrap()
            .1
            .valid(),
        dataset.clone(),
        test.to_vec(),
        &manifest.preprocess,
        1,
        4,
        1,
        manifest.r_max_mm,
        manifest.eval.threshold,
        &Backend::Flex.device().unwrap(),
    )
    .unwrap()
}

#[test]
fn estimator_matches_training_evaluation_and_rejects_bad_frames() {
    let dir = tempfile::tempdir().unwrap();
    let summary = Tiny {
        name: "inf",
        seed: 0,
        task: "medical_pipe",
        camera: None,
        scenes: 60,
        synth_seed: 0,
        variant: "rgb",
        epochs: 1,
        batch_size: 8,
        lr: 1e-3,
        patches: 1,
    }
    .train(dir.path());
    let mut estimator = Estimator::from_run(&summary.dir, Backend::Flex).unwrap();

    let (dataset, test) = trained_dataset(dir.path());
    assert!(
        test.len() >= 4,
        "a test split to compare on: {} frames",
        test.len()
    );
    let manifest = estimator.manifest().clone();
    let records = evaluation(&summary.dir, &dataset, &test, &manifest);
    assert_eq!(records.len(), test.len(), "one record a test frame");
    for (record, &index) in records.iter().zip(&test) {
        let e = estimator
            .estimate(&dataset.load_frame(index).unwrap())
            .unwrap();
        assert!(
            (e.alpha_deg - record.alpha_deg).abs() < 1e-3,
            "{e:?} vs {record:?}"
        );
        assert!((e.r_mm - record.r_mm).abs() < 1e-4);
        assert_eq!(e.inside, e.r_mm <= manifest.in_threshold_mm);
        assert!((0.0..=1.0).contains(&e.confidence));
    }

    // Bad frames are typed errors, not panics.
    let mut frame = dataset.load_frame(0).unwrap();
    frame.depth = None;
    assert!(matches!(
        estimator.estimate(&frame),
        Err(InferError::NoDepth)
    ));
    let mut frame = dataset.load_frame(0).unwrap();
    frame.depth = Some(vec![0; (frame.width * frame.height) as usize]);
    assert!(matches!(
        estimator.estimate(&frame),
        Err(InferError::NoDepth)
    ));
    let mut frame = dataset.load_frame(0).unwrap();
    frame.rgb.truncate(10);
    assert!(estimator.estimate(&frame).is_err());
}

/// A run whose window is sized in millimetres at each frame's measured distance
/// (`roi.size_mm`, issue #39) needs the camera's intrinsics: without them a frame is a typed
/// error; with them the estimates are the training crate's evaluation of the same frames.
#[test]
fn a_metric_window_needs_the_cameras_intrinsics_and_matches_training_evaluation() {
    let dir = tempfile::tempdir().unwrap();
    let tiny = Tiny {
        name: "metric",
        seed: 0,
        task: "medical_pipe",
        camera: None,
        scenes: 40,
        synth_seed: 3,
        variant: "late",
        epochs: 1,
        batch_size: 8,
        lr: 1e-3,
        patches: 2,
    };
    let text = tiny
        .toml()
        .replace("size_frac = 0.4 }", "size_frac = 0.4, size_mm = 38.0 }");
    assert!(text.contains("size_mm"));
    let summary = tiny.train_text(dir.path(), &text);
    let mut estimator = Estimator::from_run(&summary.dir, Backend::Flex).unwrap();
    assert!(estimator.needs_intrinsics());
    assert_eq!(estimator.spec().roi.size_mm, Some(38.0));

    let (dataset, test) = trained_dataset(dir.path());
    let frame = dataset.load_frame(test[0]).unwrap();
    match estimator.estimate(&frame) {
        Err(InferError::Frame(pih::data::DataError::NoScale { reason })) => {
            assert!(reason.contains("intrinsics"), "{reason}")
        }
        other => panic!("{other:?}"),
    }
    estimator.set_intrinsics(Some(dataset.meta().intrinsics));
    let manifest = estimator.manifest().clone();
    let records = evaluation(&summary.dir, &dataset, &test, &manifest);
    assert_eq!(records.len(), test.len());
    for (record, &index) in records.iter().zip(&test) {
        let frame = dataset.load_frame(index).unwrap();
        let e = estimator.estimate(&frame).unwrap();
        assert!(
            (e.alpha_deg - record.alpha_deg).abs() < 1e-3,
            "{e:?} vs {record:?}"
        );
        assert!((e.r_mm - record.r_mm).abs() < 1e-4);
        // The window drawn is the one the network saw: sized from the frame's depth.
        let w = estimator.window(&frame);
        let nominal = pih::data::Patch::nominal(estimator.spec(), frame.width, frame.height);
        assert_ne!(w, nominal);
    }
}

/// Every native kernel this CPU runs is compared with the portable path when an estimator
/// loads it, agrees within its tested tolerance, and keeps running; the portable kernel and
/// Burn have nothing to compare with. Kernels this CPU lacks are refused at load (not skipped).
#[test]
fn every_native_kernel_passes_its_self_check_at_load() {
    use pih::infer::Engine;
    use pih::infer::native::Kernel;

    let dir = tempfile::tempdir().unwrap();
    let summary = Tiny {
        name: "check",
        seed: 1,
        task: "medical_pipe",
        camera: None,
        scenes: 40,
        synth_seed: 2,
        variant: "late",
        epochs: 1,
        batch_size: 8,
        lr: 1e-3,
        patches: 1,
    }
    .train(dir.path());
    let burn = Estimator::from_run_with(&summary.dir, Engine::Burn(Backend::Flex)).unwrap();
    assert!(burn.self_check().is_none());
    for kernel in Kernel::ALL {
        let loaded = Estimator::from_run_with(&summary.dir, Engine::Native(kernel));
        if !kernel.is_available() {
            assert!(loaded.is_err(), "{kernel:?} refused on this CPU");
            continue;
        }
        let estimator = loaded.unwrap();
        assert_eq!(estimator.engine(), Engine::Native(kernel));
        match kernel {
            Kernel::F32 => assert!(estimator.self_check().is_none()),
            _ => {
                let check = estimator.self_check().expect("a SIMD kernel is checked");
                eprintln!("{kernel:?}: {check:?}");
                assert!(check.passed(), "{check:?}");
                assert_eq!(check.tolerance, kernel.tolerance());
            }
        }
    }
}
