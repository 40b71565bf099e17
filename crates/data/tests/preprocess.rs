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
    // A window of 38 mm at each frame's measured distance.
    let mut metric = PreprocessSpec {
        input_size: 64,
        ..PreprocessSpec::default()
    };
    metric.roi.size_frac = 0.4;
    metric.roi.size_mm = Some(38.0);
    vec![default, filtered, zoomed, metric]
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
                        // Inference: a camera frame (here from disk), its window.
                        let frame = ds.load_frame(idx).expect("frame");
                        let window = Patch::window(&spec, &frame, Some(&ds.meta().intrinsics))
                            .expect("window");
                        let direct = preprocess(&spec, &frame, &window).expect("preprocess");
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

/// A window of `size_mm` (issue #39): its side follows the depth each frame measures and the
/// lens's focal length, so a millimetre at the part is the same number of input pixels at
/// any camera distance; without `size_mm` it is the frame's fixed window; a frame that gives
/// no scale is a typed error.
#[test]
fn a_metric_window_keeps_a_millimetre_the_same_size_at_any_distance_and_lens() {
    let mut spec = PreprocessSpec {
        input_size: 64,
        ..PreprocessSpec::default()
    };
    spec.roi.size_frac = 0.4;
    let side = |distance_mm: f32, focal: f32, spec: &PreprocessSpec| {
        let mut cfg = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
        cfg.camera_distance_mm = distance_mm;
        cfg.focal_scale = focal;
        cfg.pose_jitter_mm = 0.0;
        cfg.pose_jitter_deg = 0.0;
        let cell = SyntheticCell::new(cfg).expect("cfg");
        let intr = cell.meta().intrinsics;
        (0..4)
            .map(|i| {
                let (frame, _) = cell.scene(i);
                let w = Patch::window(spec, &frame, Some(&intr)).expect("window");
                let (cx, cy) = w.centre();
                assert_eq!(
                    (cx, cy),
                    (160.0, 120.0),
                    "centred where the nominal window is"
                );
                assert_eq!(w.width, w.height, "square pixels, a square window");
                w.width
            })
            .sum::<f32>()
            / 4.0
    };
    // The frame's window: 0.4 of 240 px whatever the camera.
    for (d, f) in [(75.0, 1.0), (100.0, 1.0), (88.0, 1.1)] {
        assert_eq!(side(d, f, &spec), 96.0);
    }
    spec.roi.size_mm = Some(38.0);
    // fx = 160 / 0.7163 = 223.4 px: 38 mm at 88 mm is about 96 px.
    let (near, nominal, far) = (
        side(75.0, 1.0, &spec),
        side(88.0, 1.0, &spec),
        side(100.0, 1.0, &spec),
    );
    assert!((85.0..105.0).contains(&nominal), "{nominal} px at 88 mm");
    // Side x distance is the same within 4 % (the median depth is the part's surface around
    // the tip, slightly farther than the tip itself, by the same amount at each distance).
    for (s, d) in [(near, 75.0), (far, 100.0)] {
        let ratio = s * d / (nominal * 88.0);
        assert!((ratio - 1.0).abs() < 0.04, "{s} px at {d} mm: x{ratio}");
    }
    // A 10 % longer lens: a 10 % larger window (fx x 1.1; the probe window, fixed in pixels,
    // sees a little less of the scene, so its median moves by up to 2 %).
    let long = side(88.0, 1.1, &spec);
    assert!(
        (long / nominal - 1.1).abs() < 0.02,
        "{long} against {nominal}"
    );

    // No scale, no window: without intrinsics, without depth, with too little depth.
    let cell = SyntheticCell::new(SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo))
        .expect("cfg");
    let intr = cell.meta().intrinsics;
    let (mut frame, _) = cell.scene(0);
    let no_scale = |r: Result<Patch, data::DataError>, what: &str| match r {
        Err(data::DataError::NoScale { reason }) => assert!(reason.contains(what), "{reason}"),
        other => panic!("{other:?}"),
    };
    no_scale(Patch::window(&spec, &frame, None), "intrinsics");
    let depth = frame.depth.clone();
    if let Some(d) = frame.depth.as_mut() {
        // Only the top rows keep their depth: none inside the probe window.
        d.iter_mut().skip(320 * 60).for_each(|v| *v = 0);
    }
    no_scale(
        Patch::window(&spec, &frame, Some(&intr)),
        "0 of the 9216 pixels",
    );
    frame.depth = None;
    no_scale(Patch::window(&spec, &frame, Some(&intr)), "no depth");
    frame.depth = depth;
    assert!(Patch::window(&spec, &frame, Some(&intr)).is_ok());
    // size_mm is checked, and a spec without it keeps its hash (runs trained before it).
    let mut bad = spec.clone();
    bad.roi.size_mm = Some(0.0);
    assert!(bad.validate().is_err());
    let mut plain = spec.clone();
    plain.roi.size_mm = None;
    assert!(!plain.to_toml().contains("size_mm"));
    assert_ne!(plain.hash(), spec.hash());
}
