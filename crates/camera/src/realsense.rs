//! A RealSense camera as a [`FrameSource`] (cargo feature `realsense`, off by default).
//!
//! Built on [realsense-rust](https://crates.io/crates/realsense-rust) 1.3, which links
//! librealsense2. librealsense2 is not packaged in Debian: install Intel's build (their apt
//! repository `https://librealsense.intel.com/Debian/apt-repo`, packages `librealsense2-dev`
//! and `librealsense2-utils`) or build it from source (`cmake -DCMAKE_BUILD_TYPE=Release ..
//! && make install` in a clone of IntelRealSense/librealsense), check the camera with
//! `realsense-viewer`, then `cargo run --release -p infer --features realsense -- --realsense`.
//!
//! The frames must be registered pixel for pixel, as the data crate's [`RgbdFrame`] is: the
//! D405 (the stereo camera of `docs/SPEC.md` §2) delivers colour from its left imager, registered with
//! depth by construction, so both streams are opened at the same resolution. A camera whose
//! streams come back at different sizes is refused with a typed error.
//!
//! This module was written against realsense-rust's documented API; no machine that builds
//! pih's CI has librealsense2, so it is compiled only where a user enables the feature.

use std::time::Duration;

use data::RgbdFrame;
use realsense_rust::config::Config;
use realsense_rust::context::Context;
use realsense_rust::frame::{ColorFrame, DepthFrame, PixelKind};
use realsense_rust::kind::{Rs2Format, Rs2StreamKind};
use realsense_rust::pipeline::{ActivePipeline, InactivePipeline};

use crate::{CameraError, FrameSource, SourceFrame};

/// Stream settings of a RealSense camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RealSenseConfig {
    /// Width of both streams, pixels (848 on a D405).
    pub width: usize,
    /// Height of both streams, pixels (480 on a D405).
    pub height: usize,
    /// Frames per second (30 is the thesis's rate).
    pub fps: usize,
    /// How long to wait for a frame before failing.
    pub timeout: Duration,
}

impl Default for RealSenseConfig {
    fn default() -> Self {
        Self {
            width: 848,
            height: 480,
            fps: 30,
            timeout: Duration::from_secs(5),
        }
    }
}

/// A live RealSense camera.
pub struct RealSense {
    pipeline: ActivePipeline,
    config: RealSenseConfig,
    next: u64,
}

fn camera_error(what: &str, e: impl std::fmt::Display) -> CameraError {
    CameraError::Device(format!("RealSense: {what}: {e}"))
}

impl RealSense {
    /// Opens the first RealSense camera with colour (RGB8) and depth (Z16) streams.
    pub fn open(config: RealSenseConfig) -> Result<Self, CameraError> {
        let context = Context::new().map_err(|e| camera_error("no librealsense2 context", e))?;
        let pipeline = InactivePipeline::try_from(&context)
            .map_err(|e| camera_error("cannot create a pipeline", e))?;
        let mut rs_config = Config::new();
        rs_config
            .enable_stream(
                Rs2StreamKind::Depth,
                None,
                config.width,
                config.height,
                Rs2Format::Z16,
                config.fps,
            )
            .map_err(|e| camera_error("cannot enable the depth stream", e))?
            .enable_stream(
                Rs2StreamKind::Color,
                None,
                config.width,
                config.height,
                Rs2Format::Rgb8,
                config.fps,
            )
            .map_err(|e| camera_error("cannot enable the colour stream", e))?;
        let pipeline = pipeline
            .start(Some(rs_config))
            .map_err(|e| camera_error("cannot start streaming (is a camera connected?)", e))?;
        Ok(Self {
            pipeline,
            config,
            next: 0,
        })
    }

    fn convert(depth: &DepthFrame, color: &ColorFrame) -> Result<RgbdFrame, CameraError> {
        let (w, h) = (depth.width(), depth.height());
        if (color.width(), color.height()) != (w, h) {
            return Err(CameraError::Device(format!(
                "RealSense: colour {}x{} and depth {w}x{h} are not registered pixel for pixel",
                color.width(),
                color.height()
            )));
        }
        let mut rgb = Vec::with_capacity(3 * w * h);
        let mut z = Vec::with_capacity(w * h);
        for row in 0..h {
            for col in 0..w {
                match color.get(col, row) {
                    Some(PixelKind::Rgb8 { r, g, b }) => rgb.extend_from_slice(&[*r, *g, *b]),
                    _ => {
                        return Err(CameraError::Device(
                            "RealSense: the colour stream is not RGB8".into(),
                        ));
                    }
                }
                match depth.get(col, row) {
                    Some(PixelKind::Z16 { depth }) => z.push(*depth),
                    _ => {
                        return Err(CameraError::Device(
                            "RealSense: the depth stream is not Z16".into(),
                        ));
                    }
                }
            }
        }
        let depth_scale_m = depth
            .depth_units()
            .map_err(|e| camera_error("no depth units", e))?;
        Ok(RgbdFrame {
            width: w as u32,
            height: h as u32,
            rgb,
            depth: Some(z),
            depth_scale_m,
        })
    }
}

impl FrameSource for RealSense {
    fn next_frame(&mut self) -> Result<Option<SourceFrame>, CameraError> {
        let frames = self
            .pipeline
            .wait(Some(self.config.timeout))
            .map_err(|e| camera_error("no frame", e))?;
        let depth = frames.frames_of_type::<DepthFrame>();
        let color = frames.frames_of_type::<ColorFrame>();
        let (Some(depth), Some(color)) = (depth.first(), color.first()) else {
            return Err(CameraError::Device(
                "RealSense: a frameset without both depth and colour".into(),
            ));
        };
        let frame = Self::convert(depth, color)?;
        let index = self.next;
        self.next += 1;
        Ok(Some(SourceFrame {
            index,
            frame,
            truth: None,
        }))
    }

    fn describe(&self) -> String {
        format!(
            "RealSense camera ({}x{} at {} frames/s)",
            self.config.width, self.config.height, self.config.fps
        )
    }
}
