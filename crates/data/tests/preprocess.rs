//! The one preprocessing path: the training loader (augmentation off) and inference's direct
//! call give byte-identical tensors, and a golden hash pins one preprocessed frame.
#![allow(clippy::expect_used)] // test helpers outside #[test] fns

use data::{
    AugmentSpec, CameraKind, DepthBand, Loader, LoaderConfig, Patch, PreprocessSpec, SynthConfig,
    SyntheticCell, Task, preprocess, preprocess_into, write_synthetic,
};
use sha2::{Digest, Sha256};
use std::sync::Arc;

fn sha(values: &[f32]) -> String {
    let mut h = Sha256::new();
    for v in values {
        h.update(v.to_le_bytes());
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn specs() -> Vec<PreprocessSpec> {
    let default = PreprocessSpec::default();
    let filtered = PreprocessSpec {
        background_filter: Some(DepthBand {
            near_m: 0.04,
            far_m: 0.11,
        }),
        rotate_180: false,
        input_size: 96,
        ..PreprocessSpec::default()
    };
    // A window larger than the output exercises the supersampling path.
    let mut zoomed = PreprocessSpec {
        input_size: 64,
        ..PreprocessSpec::default()
    };
    zoomed.roi.size_frac = 0.9;
    vec![default, filtered, zoomed]
}

#[test]
fn training_loader_and_inference_give_byte_identical_tensors() {
    let mut cfg = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Lidar);
    cfg.n = 10;
    let dir = tempfile::tempdir().expect("tmp");
    let ds = Arc::new(write_synthetic(&cfg, dir.path(), &|_, _| {}).expect("write"));
    let indices: Vec<usize> = (0..ds.len()).collect();
    for spec in specs() {
        for augment in [None, Some(AugmentSpec::none())] {
            for workers in [0, 2] {
                let mut lc = LoaderConfig::eval(4);
                lc.workers = workers;
                let loader = Loader::new(ds.clone(), indices.clone(), spec.clone(), augment, lc)
                    .expect("loader");
                let mut seen = 0;
                for batch in loader.epoch(0) {
                    let batch = batch.expect("batch");
                    for i in 0..batch.batch_size {
                        let idx = batch.indices[i];
                        // Inference: a camera frame (here from disk), the nominal patch.
                        let frame = ds.load_frame(idx).expect("frame");
                        let direct = preprocess(
                            &spec,
                            &frame,
                            &Patch::nominal(&spec, frame.width, frame.height),
                        )
                        .expect("preprocess");
                        let from_loader = batch.image(i).expect("image");
                        assert!(bits(&direct) == bits(from_loader), "sample {idx} differs");
                        assert_eq!(batch.alpha_deg[i], ds.samples()[idx].alpha_deg);
                        seen += 1;
                    }
                }
                assert_eq!(seen, ds.len());
            }
        }
    }
}

#[test]
fn preprocess_into_matches_preprocess_and_reuses_the_buffer() {
    let cell = SyntheticCell::new(SynthConfig::for_task(Task::ClassicPih, CameraKind::Stereo))
        .expect("cfg");
    let spec = PreprocessSpec::default();
    let mut buf = vec![f32::NAN; spec.tensor_len()];
    for i in 0..3 {
        let (frame, _) = cell.scene(i);
        let p = Patch::nominal(&spec, frame.width, frame.height);
        preprocess_into(&spec, &frame, &p, &mut buf).expect("into");
        assert!(bits(&buf) == bits(&preprocess(&spec, &frame, &p).expect("pp")));
        assert!(buf.iter().all(|v| v.is_finite()));
    }
}

/// Pins the preprocessing. If this fails, the tensors a saved model was trained on changed:
/// only update the constants deliberately, together with every model trained before.
/// (The frame hash also pins the renderer, whose `sin`/`cos`/`exp` come from the platform's
/// libm: the constants are for x86-64 Linux, the machine CI runs on.)
#[test]
fn golden_hash_of_one_preprocessed_synthetic_frame() {
    let cfg = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
    let cell = SyntheticCell::new(cfg).expect("cfg");
    let (frame, label) = cell.scene(0);
    assert_eq!(
        (label.alpha_deg, label.r_mm),
        (GOLDEN_LABEL.0, GOLDEN_LABEL.1)
    );
    let frame_hash = {
        let mut h = Sha256::new();
        h.update(&frame.rgb);
        for d in frame.depth.as_deref().unwrap_or(&[]) {
            h.update(d.to_le_bytes());
        }
        h.finalize()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect::<String>()
    };
    let spec = PreprocessSpec::default();
    let tensor = preprocess(
        &spec,
        &frame,
        &Patch::nominal(&spec, frame.width, frame.height),
    )
    .expect("pp");
    assert_eq!(spec.hash(), GOLDEN_SPEC);
    assert_eq!(
        frame_hash, GOLDEN_FRAME,
        "the synthetic cell's output changed"
    );
    assert_eq!(
        sha(&tensor),
        GOLDEN_TENSOR,
        "the preprocessing output changed"
    );
}

const GOLDEN_LABEL: (f32, f32) = (235.69096, 4.6908393);
const GOLDEN_SPEC: &str = "e2c386ca6cb861044109e7287b61244e94c818202692373515cb58323b1b6829";
const GOLDEN_FRAME: &str = "b1d5a7429730958d97b5a074cdacce1b027785594f75741cdb80db614ce7a0e7";
const GOLDEN_TENSOR: &str = "ba97a2655e8ad66bac1709ddefae45e57903023a2b028ac10c1c3c24455ec361";
