//! The estimator: one frame in, one relative-position estimate out.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use burn::prelude::*;
use data::{Patch, PreprocessSpec, RgbdFrame, preprocess_into};
use model::decode::{AngleDecoder, decode_prediction};
use model::{Backend, PihModel};
use serde::Serialize;
use train::{RunDir, RunManifest};

/// Errors of the estimator.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum InferError {
    /// The run directory could not be loaded.
    #[error(transparent)]
    Run(#[from] train::TrainError),
    /// The backend or the network failed.
    #[error(transparent)]
    Model(#[from] model::ModelError),
    /// The frame is unusable (wrong size, no depth, ...).
    #[error("frame rejected: {0}")]
    Frame(#[from] data::DataError),
    /// The frame's depth has no valid pixel.
    #[error("frame rejected: its depth image has no valid pixel")]
    NoDepth,
}

/// One estimate of the peg's position relative to the hole (SPEC §1 conventions).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    /// Angle from the insertion frame's +x axis, counter-clockwise, degrees in `[0, 360)`.
    pub alpha_deg: f32,
    /// Radial distance, mm.
    pub r_mm: f32,
    /// `r_mm` at or below the task's in/out threshold.
    pub inside: bool,
    /// Resultant length of the angle distribution, `[0, 1]`.
    pub confidence: f32,
    /// Frame-to-estimate time, preprocessing included.
    #[serde(serialize_with = "as_ms")]
    pub latency: Duration,
}

fn as_ms<S: serde::Serializer>(d: &Duration, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_f64(d.as_secs_f64() * 1e3)
}

/// A trained network with its preprocessing, ready for frames.
pub struct Estimator {
    model: PihModel,
    manifest: RunManifest,
    device: Device,
    dir: PathBuf,
    input: Vec<f32>,
}

impl Estimator {
    /// Loads the run in `dir` (manifest, spec hash check, weights) onto `backend`.
    pub fn from_run(dir: &Path, backend: Backend) -> Result<Self, InferError> {
        let device = backend.device()?;
        let (manifest, model) = RunDir::at(dir).load_model(&device)?;
        let len = manifest.preprocess.tensor_len();
        Ok(Self {
            model: model.valid(),
            manifest,
            device,
            dir: dir.to_path_buf(),
            input: vec![0.0; len],
        })
    }

    /// The run's manifest (task, thresholds, preprocessing).
    pub fn manifest(&self) -> &RunManifest {
        &self.manifest
    }

    /// The run directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The preprocessing the run was trained with.
    pub fn spec(&self) -> &PreprocessSpec {
        &self.manifest.preprocess
    }

    /// Estimates the relative position from one frame.
    pub fn estimate(&mut self, frame: &RgbdFrame) -> Result<Estimate, InferError> {
        let started = Instant::now();
        match &frame.depth {
            Some(depth) if depth.iter().any(|&d| d > 0) => {}
            _ => return Err(InferError::NoDepth),
        }
        let spec = &self.manifest.preprocess;
        let patch = Patch::nominal(spec, frame.width, frame.height);
        preprocess_into(spec, frame, &patch, &mut self.input)?;
        let s = spec.input_size as usize;
        let x = Tensor::<4>::from_data(
            TensorData::new(self.input.clone(), [1, 4, s, s]),
            &self.device,
        );
        let decoded = decode_prediction(
            self.model.forward(x)?,
            self.manifest.r_max_mm,
            self.manifest.eval.threshold,
        )?;
        let d = decoded
            .first()
            .copied()
            .ok_or_else(|| model::ModelError::InputShape {
                found: vec![1, 4, s, s],
                reason: "the network returned no estimate".into(),
            })?;
        let alpha_deg = match self.manifest.eval.angle_decoder {
            AngleDecoder::Circular => d.alpha_deg,
            AngleDecoder::Eq51 => d.alpha_eq51_deg,
        };
        Ok(Estimate {
            alpha_deg,
            r_mm: d.r_mm,
            inside: d.r_mm <= self.manifest.in_threshold_mm,
            confidence: d.confidence,
            latency: started.elapsed(),
        })
    }
}
