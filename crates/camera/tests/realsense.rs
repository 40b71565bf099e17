//! The RealSense frame source against the real librealsense2 (feature `realsense`).
//!
//! With a camera attached, it streams a frame and checks its size, depth and intrinsics. Without
//! one (CI, which links the library from the pyrealsense2 wheel: `scripts/realsense-from-wheel`),
//! it checks the typed error of `open` and, through realsense-rust directly, that librealsense2
//! really loaded and answered that no device is attached, so that the test cannot pass merely
//! because the library failed to load (`Context::new` also refuses a library whose API version
//! does not fit the bindings').
//!
//! `eval "$(scripts/realsense-from-wheel --env)" && cargo test --release -p camera --features
//! realsense --test realsense`
#![cfg(feature = "realsense")] // (after the docs, which a build without the feature still needs)
#![allow(clippy::expect_used)] // test helpers outside #[test] fns

use std::collections::HashSet;

use camera::realsense::{RealSense, RealSenseConfig};
use camera::{CameraError, FrameSource};
use realsense_rust::context::Context;

/// The devices librealsense2 sees, asked through realsense-rust directly.
fn attached_devices() -> usize {
    let context = Context::new().expect("librealsense2 loads and creates a context");
    context.query_devices(HashSet::new()).len()
}

#[test]
fn opens_the_camera_or_says_that_none_is_attached() {
    let config = RealSenseConfig::default();
    let devices = attached_devices();
    match RealSense::open(config) {
        Ok(mut camera) => {
            assert!(
                devices > 0,
                "opened a camera that query_devices does not list"
            );
            assert!(
                camera.describe().contains("848x480"),
                "{}",
                camera.describe()
            );
            let (w, h) = (config.width, config.height);
            let k = camera.intrinsics().expect("the colour stream's intrinsics");
            assert!(k.fx > 0.0 && k.fy > 0.0, "{k:?}");
            assert!(k.cx > 0.0 && k.cx < w as f32, "{k:?}");
            assert!(k.cy > 0.0 && k.cy < h as f32, "{k:?}");
            // The first frames may come before the depth pipeline has settled: allow a second.
            let mut depth_seen = false;
            for expected_index in 0..30 {
                let frame = camera
                    .next_frame()
                    .expect("a frame within the timeout")
                    .expect("a camera stream does not end");
                assert_eq!(frame.index, expected_index);
                let f = &frame.frame;
                assert_eq!((f.width, f.height), (w as u32, h as u32));
                assert_eq!(f.rgb.len(), 3 * w * h);
                let depth = f.depth.as_ref().expect("a depth image");
                assert_eq!(depth.len(), w * h);
                assert!(f.depth_scale_m > 0.0, "depth scale {}", f.depth_scale_m);
                if depth.iter().any(|&z| z > 0) {
                    depth_seen = true;
                    break;
                }
            }
            assert!(depth_seen, "30 frames without a nonzero depth pixel");
        }
        Err(e) => {
            assert_eq!(
                devices, 0,
                "{devices} camera(s) attached, but open failed: {e}"
            );
            let CameraError::Device(msg) = &e else {
                panic!("expected CameraError::Device, got {e:?}");
            };
            assert!(msg.starts_with("RealSense: "), "{msg}");
            assert!(
                msg.contains("cannot start streaming (is a camera connected?)"),
                "{msg}"
            );
            // librealsense's own words when no device can serve the requested streams.
            assert!(
                msg.contains("Config cannot be resolved by any active devices"),
                "{msg}"
            );
        }
    }
}
