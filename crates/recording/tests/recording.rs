//! Recordings written through the SDK and read back with its own decoder: the entities, rows
//! and timelines each kind of recording promises.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use control::{ControlConfig, FreeSpaceRobot, NoVision, run_insertion_observed};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use recording::{
    CameraFrame, Colour, Depth, EvalFrame, Polar, Projection, Recorder, RecordingError, Rect,
    Scene, Tick,
};

fn frame(width: u32, height: u32, seed: u8) -> (Vec<u8>, Vec<u16>) {
    let rgb = (0..3 * width * height)
        .map(|i| (i as u8).wrapping_mul(seed))
        .collect();
    let depth = (0..width * height).map(|i| 700 + (i % 50) as u16).collect();
    (rgb, depth)
}

#[test]
fn a_dataset_recording_holds_every_scene_with_its_label_drawn() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("data.rrd");
    let rec = Recorder::create("pih_data_view", &path, None).unwrap();
    let (w, h) = (32, 24);
    for i in 0..5u64 {
        let (rgb, depth) = frame(w, h, i as u8 + 1);
        let id = format!("s{i:05}");
        rec.scene(&Scene {
            index: i,
            id: &id,
            split: "test",
            camera: "stereo",
            colour: Colour {
                width: w,
                height: h,
                rgb: &rgb,
            },
            depth: Some(Depth {
                width: w,
                height: h,
                raw: &depth,
                scale_m: 1e-4,
            }),
            label: Polar {
                alpha_deg: 30.0 * i as f64,
                r_mm: 1.5,
            },
            projection: Some(Projection {
                hole_px: [16.0, 12.0],
                tip_px: [18.0, 12.0 + i as f32],
                hole_radius_px: 3.0,
            }),
            window: Some(Rect {
                x: 4.0,
                y: 0.0,
                width: 24.0,
                height: 24.0,
            }),
        })
        .unwrap();
    }
    // Nothing under the final name until the recording is finished.
    assert!(!path.exists());
    let finished = rec.finish().unwrap();
    assert_eq!((finished.path, finished.viewer_error), (path.clone(), None));
    assert!(path.exists() && !dir.path().join("data.rrd.partial").exists());

    let c = recording::read(&path).unwrap();
    assert_eq!(c.application.as_deref(), Some("pih_data_view"));
    for entity in [
        "dataset/rgb",
        "dataset/depth",
        "dataset/rgb/hole",
        "dataset/rgb/tip",
        "dataset/rgb/offset",
        "dataset/rgb/window",
        "dataset/label/alpha_deg",
        "dataset/label/r_mm",
        "dataset/scene",
    ] {
        assert_eq!(c.rows(entity), 5, "{entity}: {:?}", c.entities.get(entity));
        assert!(c.entities[entity].timelines.contains("scene"), "{entity}");
    }
    assert!(
        c.entities["dataset/rgb"]
            .components
            .contains("Image:buffer")
    );
    assert!(
        c.entities["dataset/depth"]
            .components
            .contains("DepthImage:buffer")
    );
}

#[test]
fn a_buffer_of_the_wrong_size_is_an_error_that_names_the_entity() {
    let dir = tempfile::tempdir().unwrap();
    let rec = Recorder::create("pih_test", &dir.path().join("x.rrd"), None).unwrap();
    let rgb = vec![0u8; 10];
    let err = rec
        .eval_frame(&EvalFrame {
            list: "worst_angle",
            rank: 0,
            id: "s1",
            colour: Colour {
                width: 4,
                height: 4,
                rgb: &rgb,
            },
            depth: None,
            window: None,
            label: Polar {
                alpha_deg: 0.0,
                r_mm: 1.0,
            },
            projection: None,
            estimate: (
                Polar {
                    alpha_deg: 90.0,
                    r_mm: 1.0,
                },
                0.5,
            ),
            error: (90.0, 0.0),
        })
        .unwrap_err();
    match err {
        RecordingError::ImageSize {
            entity,
            got,
            expected,
            ..
        } => {
            assert_eq!(entity, "eval/worst_angle/rgb");
            assert_eq!((got, expected), (10, 48));
        }
        other => panic!("{other}"),
    }
}

#[test]
fn a_file_that_is_not_a_recording_is_refused_with_its_path() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("not.rrd");
    std::fs::write(&path, b"this is not an rrd file").unwrap();
    match recording::read(&path) {
        Err(RecordingError::Decode { path: p, .. }) => assert_eq!(p, path),
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        recording::read(Path::new("/nonexistent/x.rrd")),
        Err(RecordingError::Io { .. })
    ));
}

#[test]
fn a_trial_recording_holds_every_control_cycle_and_camera_frame() {
    let config = ControlConfig::default();
    // The hole 5 cm below the start, its axis along the base's -z (tool pointing down).
    let down = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
    let start = Isometry3::from_parts(Translation3::new(0.4, 0.0, 0.35), down);
    let hole = Isometry3::from_parts(Translation3::new(0.4, 0.0, 0.30), down);
    let mut robot = FreeSpaceRobot::new(config.virtual_sensor.calibration(), start, 0.002).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("trial.rrd");
    let mut rec = Recorder::create("pih_trials", &path, None).unwrap();
    let axis = hole.rotation * Vector3::z();
    rec.trial_started(
        "7",
        [0.4, 0.0, 0.30],
        [axis.x, axis.y, axis.z],
        "free space",
    )
    .unwrap();
    let (w, h) = (16, 12);
    let (rgb, depth) = frame(w, h, 3);
    let (mut ticks, mut frames, mut transitions) = (0u64, 0usize, 0usize);
    let mut failure = None;
    let run = run_insertion_observed(&mut robot, &config, &mut NoVision, &hole, 30.0, &mut |t| {
        let tick = Tick::of_control(t, None, None);
        assert_eq!(tick.tick, ticks, "cycles arrive in order, none skipped");
        transitions += usize::from(tick.transition.is_some());
        ticks += 1;
        if let Err(e) = rec.tick("7", &tick) {
            failure.get_or_insert(e);
        }
        // A camera frame every 17 cycles (about 30 Hz at 500 Hz).
        if t.tick.is_multiple_of(17) {
            frames += 1;
            let f = CameraFrame {
                capture_s: t.t_s,
                colour: Colour {
                    width: w,
                    height: h,
                    rgb: &rgb,
                },
                depth: Some(Depth {
                    width: w,
                    height: h,
                    raw: &depth,
                    scale_m: 1e-4,
                }),
                window: Some(Rect {
                    x: 2.0,
                    y: 0.0,
                    width: 12.0,
                    height: 12.0,
                }),
                estimate: None,
                truth: Some(Polar {
                    alpha_deg: 10.0,
                    r_mm: 2.0,
                }),
            };
            if let Err(e) = rec.camera_frame("7", &f) {
                failure.get_or_insert(e);
            }
        }
    })
    .unwrap();
    assert!(failure.is_none(), "{failure:?}");
    rec.trial_finished("7", &format!("{:?}", run.phase))
        .unwrap();
    rec.finish().unwrap();
    assert_eq!(ticks, run.ticks);
    assert!(ticks > 100, "{ticks}");

    let c = recording::read(&path).unwrap();
    let n = ticks as usize;
    for part in ["force_n", "torque_nm"] {
        let e = &c.entities[&format!("trial/7/wrench/{part}")];
        // One row per cycle, and the static row naming the three lines.
        assert_eq!(e.rows, n + 1, "{part}");
        assert!(
            e.components.contains("SeriesLines:names"),
            "{part}: {:?}",
            e.components
        );
    }
    assert_eq!(c.rows("trial/7/world/tcp"), n);
    assert_eq!(c.rows("trial/7/gate_run"), n);
    assert_eq!(c.rows("trial/7/phase_index"), n);
    for t in ["robot_time", "tick"] {
        assert!(c.entities["trial/7/world/tcp"].timelines.contains(t), "{t}");
    }
    // The start's description, each transition (in free space the approach ends without
    // contact: Failed), the outcome.
    assert!(transitions >= 1, "{:?} after {ticks} cycles", run.phase);
    assert_eq!(c.rows("trial/7/phase"), 2 + transitions);
    assert_eq!(c.rows("trial/7/world/hole"), 1);
    assert_eq!(c.rows("trial/7/camera/rgb"), frames);
    assert_eq!(c.rows("trial/7/camera/depth"), frames);
    assert_eq!(c.rows("trial/7/camera/rgb/window"), frames);
    // No vision: no estimate rows; no simulator: no truth rows.
    assert_eq!(c.under("trial/7/estimate").count(), 0);
    assert_eq!(c.under("trial/7/truth").count(), 0);
    // One path point per PATH_EVERY cycles and per transition, then the whole path once more.
    let path_rows = c.rows("trial/7/world/path");
    assert!(
        path_rows >= n / recording::PATH_EVERY as usize && path_rows <= n / 10 + transitions + 2,
        "{path_rows} for {n} cycles"
    );
}

#[test]
fn the_file_is_written_when_the_viewer_to_stream_to_is_not_there() {
    // Nothing listens on port 1: the stream's viewer sink gives up; the file still holds all.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.rrd");
    let started = std::time::Instant::now();
    let rec = Recorder::create("pih_test", &path, Some("rerun+http://127.0.0.1:1/proxy")).unwrap();
    let (rgb, _) = frame(8, 6, 1);
    for i in 0..3 {
        rec.scene(&Scene {
            index: i,
            id: "s",
            split: "train",
            camera: "stereo",
            colour: Colour {
                width: 8,
                height: 6,
                rgb: &rgb,
            },
            depth: None,
            label: Polar {
                alpha_deg: 0.0,
                r_mm: 0.0,
            },
            projection: None,
            window: None,
        })
        .unwrap();
    }
    let finished = rec.finish().unwrap();
    assert!(started.elapsed() < std::time::Duration::from_secs(60));
    let why = finished.viewer_error.expect("the viewer never listened");
    assert!(why.contains("127.0.0.1:1"), "{why}");
    assert_eq!(recording::read(&path).unwrap().rows("dataset/rgb"), 3);
}

#[test]
fn a_viewer_address_that_is_not_a_proxy_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.rrd");
    match Recorder::create("pih_test", &path, Some("not a url")) {
        Err(RecordingError::Start { path: p, .. }) => assert_eq!(p, path),
        Err(e) => panic!("{e}"),
        Ok(_) => panic!("accepted"),
    }
}
