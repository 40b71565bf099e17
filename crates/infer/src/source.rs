//! Frame sources behind one trait: a dataset folder replayed at a rate or as fast as
//! possible, the synthetic cell camera, and (feature `realsense`) a RealSense camera.

use std::path::Path;
use std::time::{Duration, Instant};

use data::{Dataset, RgbdFrame, SynthConfig, SyntheticCell};
use serde::Serialize;

use crate::InferError;

/// The true relative position of a frame, when the source knows it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Truth {
    /// Degrees in `[0, 360)`.
    pub alpha_deg: f32,
    /// mm.
    pub r_mm: f32,
}

/// One frame of a source.
#[derive(Debug, Clone)]
pub struct SourceFrame {
    /// Position in the stream, from 0.
    pub index: u64,
    /// The RGB-D frame.
    pub frame: RgbdFrame,
    /// Ground truth, for sources that have it (synthetic scenes, labelled datasets).
    pub truth: Option<Truth>,
}

/// A stream of RGB-D frames.
pub trait FrameSource {
    /// The next frame, or `Ok(None)` when the stream has ended.
    fn next_frame(&mut self) -> Result<Option<SourceFrame>, InferError>;

    /// A short description for logs.
    fn describe(&self) -> String;
}

/// Paces a stream at `rate` frames per second (no pacing when `None`).
#[derive(Debug, Clone, Copy)]
struct Pacer {
    period: Option<Duration>,
    started: Option<Instant>,
}

impl Pacer {
    /// A pacer at `rate_hz`: finite, > 0 and at least one frame a day (1/86400 Hz), so that
    /// the period is a representable duration.
    fn new(rate_hz: Option<f64>) -> Result<Self, InferError> {
        let period = match rate_hz {
            None => None,
            Some(r) => Some(
                (r.is_finite() && r >= 1.0 / 86_400.0)
                    .then(|| Duration::try_from_secs_f64(1.0 / r).ok())
                    .flatten()
                    .ok_or(InferError::InvalidSetting {
                        name: "rate",
                        value: r.to_string(),
                        reason: "must be a finite number of frames/s, at least one a day",
                    })?,
            ),
        };
        Ok(Self {
            period,
            started: None,
        })
    }

    /// Sleeps until frame `index` is due.
    fn wait(&mut self, index: u64) {
        let Some(period) = self.period else { return };
        let started = *self.started.get_or_insert_with(Instant::now);
        let due = started + period.mul_f64(index as f64);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
}

/// Replays a dataset folder in the data crate's format, in `samples.csv` order.
#[derive(Debug)]
pub struct DatasetReplay {
    dataset: Dataset,
    next: usize,
    end: usize,
    pacer: Pacer,
}

impl DatasetReplay {
    /// Opens `dir`; plays at most `frames` frames at `rate_hz` frames/s (`None`: as fast as
    /// the consumer takes them).
    pub fn open(
        dir: &Path,
        frames: Option<usize>,
        rate_hz: Option<f64>,
    ) -> Result<Self, InferError> {
        let dataset = Dataset::open(dir)?;
        let end = frames.unwrap_or(dataset.len()).min(dataset.len());
        Ok(Self {
            dataset,
            next: 0,
            end,
            pacer: Pacer::new(rate_hz)?,
        })
    }

    /// The dataset replayed.
    pub fn dataset(&self) -> &Dataset {
        &self.dataset
    }
}

impl FrameSource for DatasetReplay {
    fn next_frame(&mut self) -> Result<Option<SourceFrame>, InferError> {
        if self.next >= self.end {
            return Ok(None);
        }
        let i = self.next;
        self.next += 1;
        self.pacer.wait(i as u64);
        let frame = self
            .dataset
            .load_frame(i)
            .map_err(|e| InferError::UnreadableFrame {
                index: i as u64,
                reason: e.to_string(),
            })?;
        let truth = self.dataset.samples().get(i).map(|s| Truth {
            alpha_deg: s.alpha_deg,
            r_mm: s.r_mm,
        });
        Ok(Some(SourceFrame {
            index: i as u64,
            frame,
            truth,
        }))
    }

    fn describe(&self) -> String {
        format!(
            "dataset {} ({} frames)",
            self.dataset.root().display(),
            self.end
        )
    }
}

/// Live scenes of the data crate's synthetic cell, with ground truth.
#[derive(Debug)]
pub struct SyntheticCamera {
    cell: SyntheticCell,
    next: u64,
    frames: Option<u64>,
    pacer: Pacer,
    describe: String,
}

impl SyntheticCamera {
    /// A camera on the cell `config` (its `seed` picks the scenes); `frames` = `None` streams
    /// forever.
    pub fn new(
        config: SynthConfig,
        frames: Option<u64>,
        rate_hz: Option<f64>,
    ) -> Result<Self, InferError> {
        let describe = format!(
            "synthetic cell ({:?}, {:?} camera, seed {})",
            config.task, config.camera, config.seed
        );
        Ok(Self {
            cell: SyntheticCell::new(config)?,
            next: 0,
            frames,
            pacer: Pacer::new(rate_hz)?,
            describe,
        })
    }
}

impl FrameSource for SyntheticCamera {
    fn next_frame(&mut self) -> Result<Option<SourceFrame>, InferError> {
        if self.frames.is_some_and(|n| self.next >= n) {
            return Ok(None);
        }
        let index = self.next;
        self.next += 1;
        self.pacer.wait(index);
        let (frame, label) = self.cell.scene(index);
        Ok(Some(SourceFrame {
            index,
            frame,
            truth: Some(Truth {
                alpha_deg: label.alpha_deg,
                r_mm: label.r_mm,
            }),
        }))
    }

    fn describe(&self) -> String {
        self.describe.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use data::{CameraKind, Task};

    #[test]
    fn synthetic_camera_ends_after_its_frames_and_is_deterministic() {
        let mut config = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
        config.width = 64;
        config.height = 48;
        let mut a =
            SyntheticCamera::new(config.clone(), Some(3), None).unwrap_or_else(|e| panic!("{e}"));
        let mut b = SyntheticCamera::new(config, Some(3), None).unwrap_or_else(|e| panic!("{e}"));
        let mut n = 0;
        while let Some(fa) = a.next_frame().unwrap_or_else(|e| panic!("{e}")) {
            let fb = b
                .next_frame()
                .unwrap_or_else(|e| panic!("{e}"))
                .unwrap_or_else(|| panic!("b ended first"));
            assert_eq!(fa.index, n);
            assert_eq!(fa.frame.rgb, fb.frame.rgb);
            assert!(fa.truth.is_some());
            n += 1;
        }
        assert_eq!(n, 3);
    }

    #[test]
    fn absurd_rates_are_errors_not_panics() {
        // Regression: `--rate 1e-300` panicked in `Duration::from_secs_f64`.
        for rate in [1e-300, 0.0, -5.0, f64::NAN, f64::INFINITY] {
            match Pacer::new(Some(rate)) {
                Err(InferError::InvalidSetting { name: "rate", .. }) => {}
                other => panic!("rate {rate}: {other:?}"),
            }
        }
        assert!(Pacer::new(None).unwrap().period.is_none());
        assert!(Pacer::new(Some(1e9)).unwrap().period.is_some());
    }

    #[test]
    fn pacer_holds_the_rate() {
        let mut pacer = Pacer::new(Some(200.0)).unwrap();
        let t = Instant::now();
        for i in 0..5 {
            pacer.wait(i);
        }
        // Frames 0..4 at 200 Hz: frame 4 is due 20 ms after frame 0.
        assert!(
            t.elapsed() >= Duration::from_millis(19),
            "{:?}",
            t.elapsed()
        );
    }
}
