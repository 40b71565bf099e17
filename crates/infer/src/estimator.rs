//! The estimator: one frame in, one relative-position estimate out.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use burn::prelude::*;
use data::{
    CameraKind, Intrinsics, Patch, PreprocessSpec, RgbdFrame, SynthConfig, SyntheticCell,
    preprocess_into_split,
};
use model::decode::{AngleDecoder, Decoded, decode_prediction};
use model::{Backend, PihModel};

use crate::native::{Calibration, Kernel, NativeError, NativeModel};
use rundir::{RunDir, RunManifest};
use serde::Serialize;

/// Errors of the estimator.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum InferError {
    /// The run directory could not be loaded.
    #[error(transparent)]
    Run(#[from] rundir::RunError),
    /// The backend or the network failed.
    #[error(transparent)]
    Model(#[from] model::ModelError),
    /// The frame is unusable (wrong size, no depth, ...).
    #[error("frame rejected: {0}")]
    Frame(#[from] data::DataError),
    /// The native engine could not be built or run.
    #[error(transparent)]
    Native(#[from] NativeError),
    /// The network's output is not finite (e.g. a frame of NaN after preprocessing).
    #[error("estimate rejected: the network output is not finite")]
    NotFinite,
    /// The frame source failed (camera, dataset, settings).
    #[error(transparent)]
    Source(#[from] camera::CameraError),
    /// Writing the output stream failed.
    #[error("writing the output: {0}")]
    Output(std::io::Error),
    /// The frame's depth has no valid pixel.
    #[error("frame rejected: its depth image has no valid pixel")]
    NoDepth,
    /// The run's int8 calibration is missing, unreadable or of another training.
    #[error("{}: {reason}", path.display())]
    Calibration {
        /// The calibration file.
        path: PathBuf,
        /// What is wrong, and what to run.
        reason: String,
    },
}

/// The int8 calibration of a run, in its directory ([`Estimator::calibrate`] writes it).
pub const CALIBRATION_FILE: &str = "int8.json";

/// [`CALIBRATION_FILE`]: the calibration and the training it belongs to.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
struct CalibrationFile {
    /// The run's name and its epochs when calibrated: a run trained further needs a new one.
    run: String,
    epochs: usize,
    calibration: Calibration,
}

/// One estimate of the peg's position relative to the hole (`docs/SPEC.md` §1 conventions).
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

/// Where the network of an [`Estimator`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Engine {
    /// The training-time Burn model on a backend.
    Burn(Backend),
    /// The [native engine](crate::native) on a kernel.
    Native(Kernel),
}

impl Engine {
    /// The fastest engine this machine runs, by its CPU's features: the native engine on
    /// its best kernel ([`Kernel::best`]: AMX, else AVX-512, else AVX2), else (no SIMD
    /// kernel) Burn on flex, faster than the native engine's portable loops. Logs the
    /// choice and the CPU at `info`.
    pub fn auto() -> Engine {
        let engine = match Kernel::best() {
            Kernel::F32 => Engine::Burn(Backend::Flex),
            kernel => Engine::Native(kernel),
        };
        log::info!(
            "engine: {engine} (CPU: {})",
            crate::native::CpuInfo::detect()
        );
        engine
    }
}

impl std::fmt::Display for Engine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Engine::Burn(b) => write!(f, "burn/{b}"),
            Engine::Native(k) => write!(f, "native/{}", k.name()),
        }
    }
}

enum Runner {
    Burn {
        model: Box<PihModel>,
        device: Device,
    },
    Native(Box<NativeModel>),
}

/// What an [`Estimator`] found when it compared its native kernel with the portable path at
/// load ([`Estimator::self_check`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SelfCheck {
    /// The kernel checked.
    pub kernel: Kernel,
    /// Largest |difference| of the two paths' outputs (log-probabilities or values).
    pub max_diff: f32,
    /// Largest |value| of the portable path's outputs (at least 1): the tolerance's scale.
    pub scale: f32,
    /// The kernel's [`Kernel::tolerance`], relative to `scale`.
    pub tolerance: f32,
    /// Why the check failed, when it did: the difference, or the kernel's error.
    pub failure: Option<String>,
}

impl SelfCheck {
    /// Compares the kernel's outputs with the portable path's on the same input.
    pub fn compare(
        kernel: Kernel,
        candidate: &crate::native::NativeOutput,
        portable: &crate::native::NativeOutput,
    ) -> SelfCheck {
        let pairs = || {
            candidate
                .angle
                .iter()
                .zip(&portable.angle)
                .chain(candidate.radius.iter().zip(&portable.radius))
        };
        let same_shape = candidate.angle.len() == portable.angle.len()
            && candidate.radius.len() == portable.radius.len();
        // NaN counts as infinitely far.
        let max_diff = pairs()
            .map(|(a, b)| {
                let d = (a - b).abs();
                if d.is_nan() { f32::INFINITY } else { d }
            })
            .fold(0.0f32, f32::max);
        let scale = portable
            .angle
            .iter()
            .chain(&portable.radius)
            .fold(1.0f32, |m, v| m.max(v.abs()));
        let tolerance = kernel.tolerance();
        let failure = if !same_shape {
            Some("the kernel's outputs have another shape than the portable path's".to_owned())
        } else if max_diff > tolerance * scale {
            Some(format!(
                "its outputs differ from the portable path's by {max_diff:.3e}, more than the \
                 tested {tolerance:.0e} x {scale:.2}"
            ))
        } else {
            None
        };
        SelfCheck {
            kernel,
            max_diff,
            scale,
            tolerance,
            failure,
        }
    }

    /// Whether the kernel agreed with the portable path.
    pub fn passed(&self) -> bool {
        self.failure.is_none()
    }
}

/// A trained network with its preprocessing, ready for frames.
pub struct Estimator {
    runner: Runner,
    engine: Engine,
    self_check: Option<SelfCheck>,
    manifest: RunManifest,
    dir: PathBuf,
    input: Vec<f32>,
    /// While profiling ([`Estimator::with_profile`]): each step's times, ms, over the last
    /// [`PROFILE_FRAMES`] frames.
    profile: Option<Vec<Step>>,
    /// The camera's intrinsics, for a run whose window is metric (`roi.size_mm`).
    intrinsics: Option<Intrinsics>,
}

/// Frames a profile keeps (the latest), so a long stream does not grow it without bound.
pub const PROFILE_FRAMES: usize = 1000;

/// One step's times in a profile.
struct Step {
    name: String,
    what: String,
    ms: std::collections::VecDeque<f64>,
}

/// One step of an [`Estimator`]'s frames and its time over the profiled frames
/// ([`Estimator::profile`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepTime {
    /// `preprocess`, `network` (the Burn engine) or a native backbone's step, e.g.
    /// `net.rgb.layer4.1.conv2`.
    pub name: String,
    /// What ran, e.g. `3x3/1 512->512 at 8x8, winograd F(2x2,3x3), filters streamed`.
    pub what: String,
    /// Median over the frames, ms.
    pub p50_ms: f64,
    /// Mean over the frames, ms.
    pub mean_ms: f64,
    /// Frames measured (at most [`PROFILE_FRAMES`], the latest).
    pub frames: usize,
}

impl Estimator {
    /// Loads the run in `dir` (manifest, spec hash check, weights) onto Burn's `backend`.
    pub fn from_run(dir: &Path, backend: Backend) -> Result<Self, InferError> {
        Self::from_run_with(dir, Engine::Burn(backend))
    }

    /// Loads the run in `dir` for `engine`.
    ///
    /// A native engine on any kernel but the portable one is checked first: one frame of the
    /// run's task, rendered by the synthetic cell, goes through the kernel and through the
    /// portable path, and if their outputs differ by more than the kernel's tested tolerance
    /// ([`Kernel::tolerance`]) — or the kernel fails — the estimator runs Burn on flex instead
    /// and logs why at `warn`: a kernel never run on this kind of CPU does not steer a robot
    /// unchecked. [`Estimator::self_check`] tells what was found, [`Estimator::engine`] what runs.
    pub fn from_run_with(dir: &Path, engine: Engine) -> Result<Self, InferError> {
        let backend = match engine {
            Engine::Burn(b) => b,
            Engine::Native(_) => Backend::Flex,
        };
        let device = backend.device()?;
        let (manifest, model) = RunDir::at(dir).load_model(&device)?;
        let model = model.valid();
        let mut engine = engine;
        let mut self_check = None;
        let runner = match engine {
            Engine::Burn(_) => Runner::Burn {
                model: Box::new(model),
                device,
            },
            Engine::Native(kernel) => {
                let native = match kernel {
                    Kernel::Avx2Int8 => {
                        let calibration = load_calibration(dir, &manifest)?;
                        NativeModel::quantized(&model, &calibration)?
                    }
                    kernel => NativeModel::new(&model, kernel)?,
                };
                let (native, check) = checked(native, &model, &manifest)?;
                let passed = check.as_ref().is_none_or(SelfCheck::passed);
                if let Some(check) = &check {
                    match &check.failure {
                        None => log::info!(
                            "self-check: {} agrees with the portable path ({:.1e} <= {:.0e} x {:.2})",
                            kernel.name(),
                            check.max_diff,
                            check.tolerance,
                            check.scale
                        ),
                        Some(why) => log::warn!(
                            "self-check: {} on this CPU ({}): {why}; running burn/flex instead",
                            kernel.name(),
                            crate::native::CpuInfo::detect()
                        ),
                    }
                }
                self_check = check;
                if passed {
                    Runner::Native(Box::new(native))
                } else {
                    engine = Engine::Burn(Backend::Flex);
                    Runner::Burn {
                        model: Box::new(model),
                        device,
                    }
                }
            }
        };
        let len = manifest.preprocess.tensor_len();
        Ok(Self {
            runner,
            engine,
            self_check,
            manifest,
            dir: dir.to_path_buf(),
            input: vec![0.0; len],
            profile: None,
            intrinsics: None,
        })
    }

    /// The intrinsics of the camera whose frames [`Estimator::estimate`] gets
    /// ([`camera::FrameSource::intrinsics`]). A run whose window is sized in millimetres
    /// (`roi.size_mm`) needs them to turn the millimetres into pixels at each frame's
    /// measured distance; without them its every frame is [`data::DataError::NoScale`]. A
    /// run with a window of the frame ignores them.
    pub fn with_intrinsics(mut self, intrinsics: Option<Intrinsics>) -> Self {
        self.intrinsics = intrinsics;
        self
    }

    /// [`Estimator::with_intrinsics`] on a running estimator: a camera that tells its
    /// intrinsics with its frames (the cell's camera port) gives them as they come.
    pub fn set_intrinsics(&mut self, intrinsics: Option<Intrinsics>) {
        self.intrinsics = intrinsics;
    }

    /// The window of `frame` the network sees ([`Patch::window`] with the intrinsics given),
    /// or the nominal one where the frame gives no scale (for drawing it; the estimate of
    /// such a frame is an error).
    pub fn window(&self, frame: &RgbdFrame) -> Patch {
        let spec = &self.manifest.preprocess;
        Patch::window(spec, frame, self.intrinsics.as_ref())
            .unwrap_or_else(|_| Patch::nominal(spec, frame.width, frame.height))
    }

    /// Whether the run's window is sized from each frame's depth (`roi.size_mm`), so that
    /// [`Estimator::with_intrinsics`] must be given.
    pub fn needs_intrinsics(&self) -> bool {
        self.manifest.preprocess.roi.size_mm.is_some()
    }

    /// Times each step of every frame from now on (`true`) or none (`false`, the default):
    /// the preprocessing, then each step of the native engine's backbones
    /// ([`NativeModel::with_profile`]; `late`'s and `parallel`'s two streams run side by side,
    /// so their steps overlap) or the Burn network as one. See [`Estimator::profile`].
    pub fn with_profile(mut self, on: bool) -> Self {
        if let Runner::Native(net) = &mut self.runner {
            net.set_profile(on);
        }
        self.profile = on.then(Vec::new);
        self
    }

    /// Each step's median and mean time over the profiled frames (the latest
    /// [`PROFILE_FRAMES`]), in the order a frame runs them; empty unless
    /// [`Estimator::with_profile`] turned it on or before the first frame.
    pub fn profile(&self) -> Vec<StepTime> {
        let Some(steps) = &self.profile else {
            return Vec::new();
        };
        steps
            .iter()
            .map(|s| {
                let mut sorted: Vec<f64> = s.ms.iter().copied().collect();
                sorted.sort_by(f64::total_cmp);
                let frames = sorted.len();
                StepTime {
                    name: s.name.clone(),
                    what: s.what.clone(),
                    p50_ms: sorted.get(frames / 2).copied().unwrap_or(0.0),
                    mean_ms: sorted.iter().sum::<f64>() / frames.max(1) as f64,
                    frames,
                }
            })
            .collect()
    }

    /// Adds one frame's step times to the profile, when there is one.
    fn record(&mut self, preprocess: Duration, network: Duration) {
        let Some(steps) = &mut self.profile else {
            return;
        };
        let mut times = vec![(
            "preprocess".to_owned(),
            "frame to network input".to_owned(),
            preprocess,
        )];
        match &mut self.runner {
            Runner::Native(net) => {
                times.extend(net.profile().into_iter().map(|l| (l.name, l.what, l.time)));
            }
            Runner::Burn { .. } => {
                times.push(("network".to_owned(), format!("{}", self.engine), network));
            }
        }
        if steps.len() != times.len() || steps.iter().zip(&times).any(|(s, t)| s.name != t.0) {
            *steps = times
                .iter()
                .map(|(name, what, _)| Step {
                    name: name.clone(),
                    what: what.clone(),
                    ms: Default::default(),
                })
                .collect();
        }
        for (step, (_, _, time)) in steps.iter_mut().zip(times) {
            if step.ms.len() == PROFILE_FRAMES {
                step.ms.pop_front();
            }
            step.ms.push_back(time.as_secs_f64() * 1e3);
        }
    }

    /// Measures the int8 activation ranges of the run in `dir` on up to `limit` frames of
    /// `source` (frames without depth skipped; use frames like the training data, e.g. its
    /// training split) and writes them to `dir/`[`CALIBRATION_FILE`], atomically.
    pub fn calibrate(
        dir: &Path,
        source: &mut dyn camera::FrameSource,
        limit: usize,
    ) -> Result<Calibration, InferError> {
        let device = Backend::Flex.device()?;
        let (manifest, model) = RunDir::at(dir).load_model(&device)?;
        let model = model.valid();
        let spec = &manifest.preprocess;
        let mut inputs = Vec::new();
        while inputs.len() < limit {
            let Some(f) = source.next_frame()? else {
                break;
            };
            let mut input = vec![0.0; spec.tensor_len()];
            match prepare(spec, &f.frame, source.intrinsics().as_ref(), &mut input, 1) {
                Ok(()) => inputs.push(input),
                Err(InferError::NoDepth) => {}
                Err(e) => return Err(e),
            }
        }
        let calibration = NativeModel::calibrate(&model, inputs.iter().map(Vec::as_slice))?;
        let path = dir.join(CALIBRATION_FILE);
        let file = CalibrationFile {
            run: manifest.name.clone(),
            epochs: manifest.epochs,
            calibration,
        };
        let json = serde_json::to_vec_pretty(&file).map_err(|e| InferError::Calibration {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        data::write_atomic(&path, &json).map_err(|e| InferError::Calibration {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        Ok(file.calibration)
    }

    /// Where the network runs (Burn on flex when a native kernel failed its self-check).
    pub fn engine(&self) -> Engine {
        self.engine
    }

    /// The load-time comparison of the native kernel with the portable path; `None` for Burn
    /// and for the portable kernel itself.
    pub fn self_check(&self) -> Option<&SelfCheck> {
        self.self_check.as_ref()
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
        // The preprocessing on as many threads as the network (the same bits for any).
        let parts = match &self.runner {
            Runner::Native(net) => net.threads(),
            Runner::Burn { .. } => crate::native::DEFAULT_THREADS,
        };
        prepare(
            &self.manifest.preprocess,
            frame,
            self.intrinsics.as_ref(),
            &mut self.input,
            parts,
        )?;
        let prepared = Instant::now();
        let d = self.run_network()?;
        if self.profile.is_some() {
            self.record(prepared - started, prepared.elapsed());
        }
        if !(d.alpha_deg.is_finite() && d.r_mm.is_finite() && d.confidence.is_finite()) {
            return Err(InferError::NotFinite);
        }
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

    /// The network on the preprocessed input in `self.input`, decoded.
    fn run_network(&mut self) -> Result<Decoded, InferError> {
        let (r_max, threshold) = (self.manifest.r_max_mm, self.manifest.eval.threshold);
        let s = self.manifest.preprocess.input_size as usize;
        match &mut self.runner {
            Runner::Native(net) => Ok(net.forward(&self.input)?.decode(r_max, threshold)),
            Runner::Burn { model, device } => {
                let x = Tensor::<4>::from_data(
                    TensorData::new(self.input.clone(), [1, 4, s, s]),
                    &*device,
                );
                decode_prediction(model.forward(x)?, r_max, threshold)?
                    .first()
                    .copied()
                    .ok_or_else(|| {
                        model::ModelError::InputShape {
                            found: vec![1, 4, s, s],
                            reason: "the network returned no estimate".into(),
                        }
                        .into()
                    })
            }
        }
    }
}

/// `native` checked against the portable path on one frame of the run's task (no check for the
/// portable kernel itself). A kernel that fails to run the frame fails the check.
fn checked(
    mut native: NativeModel,
    model: &PihModel,
    manifest: &RunManifest,
) -> Result<(NativeModel, Option<SelfCheck>), InferError> {
    let kernel = native.kernel();
    if kernel == Kernel::F32 {
        return Ok((native, None));
    }
    let spec = &manifest.preprocess;
    // A frame like the training data's (so the int8 kernel's calibrated ranges hold): the
    // task's synthetic cell, the peg 2 mm out at 30°.
    let cell = SyntheticCell::new(SynthConfig::for_task(manifest.task, CameraKind::Stereo))?;
    let frame = cell.render_at(30.0, 2.0, 0);
    let mut input = vec![0.0; spec.tensor_len()];
    prepare(spec, &frame, Some(&cell.meta().intrinsics), &mut input, 1)?;
    let portable = NativeModel::new(model, Kernel::F32)?.forward(&input)?;
    let check = match native.forward(&input) {
        Ok(out) => SelfCheck::compare(kernel, &out, &portable),
        Err(e) => SelfCheck {
            kernel,
            max_diff: f32::INFINITY,
            scale: 1.0,
            tolerance: kernel.tolerance(),
            failure: Some(format!("the kernel failed on the check frame: {e}")),
        },
    };
    Ok((native, Some(check)))
}

/// The network's input from one frame, as in training: the frame's window
/// ([`Patch::window`]), preprocessed into `input` in `parts` bands of rows; a frame whose depth
/// has no valid pixel is [`InferError::NoDepth`].
fn prepare(
    spec: &PreprocessSpec,
    frame: &RgbdFrame,
    intrinsics: Option<&Intrinsics>,
    input: &mut [f32],
    parts: usize,
) -> Result<(), InferError> {
    match &frame.depth {
        Some(depth) if depth.iter().any(|&d| d > 0) => {}
        _ => return Err(InferError::NoDepth),
    }
    let patch = Patch::window(spec, frame, intrinsics)?;
    preprocess_into_split(spec, frame, &patch, input, parts)?;
    Ok(())
}

/// The run's [`CALIBRATION_FILE`], checked to belong to its training.
fn load_calibration(dir: &Path, manifest: &RunManifest) -> Result<Calibration, InferError> {
    let path = dir.join(CALIBRATION_FILE);
    let fail = |reason: String| InferError::Calibration {
        path: path.clone(),
        reason,
    };
    let how = format!(
        "run `infer --run {} --dataset DATA --split train --calibrate` (frames like the \
         training data)",
        dir.display()
    );
    let bytes =
        std::fs::read(&path).map_err(|e| fail(format!("{e}: the int8 kernel needs it; {how}")))?;
    let file: CalibrationFile = serde_json::from_slice(&bytes)
        .map_err(|e| fail(format!("not a calibration ({e}); {how}")))?;
    if file.run != manifest.name || file.epochs != manifest.epochs {
        return Err(fail(format!(
            "measured on run {} after {} epochs, but the run is {} after {}; {how}",
            file.run, file.epochs, manifest.name, manifest.epochs
        )));
    }
    Ok(file.calibration)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::native::NativeOutput;
    use model::Objective;

    fn output(angle: &[f32], radius: &[f32]) -> NativeOutput {
        NativeOutput {
            angle: angle.to_vec(),
            radius: radius.to_vec(),
            objective: Objective::Classification,
        }
    }

    #[test]
    fn the_self_check_passes_within_tolerance_and_fails_beyond_it() {
        let portable = output(&[-2.0, -0.5, -8.0], &[-1.0, -3.0]);
        // Scale 8: the AVX2 f32 kernel may differ by 2e-4 x 8 = 1.6e-3.
        let near = output(&[-2.001, -0.5, -8.0], &[-1.0, -3.0]);
        let check = SelfCheck::compare(Kernel::Avx2F32, &near, &portable);
        assert!(check.passed(), "{check:?}");
        assert_eq!(check.scale, 8.0);
        let far = output(&[-2.01, -0.5, -8.0], &[-1.0, -3.0]);
        let check = SelfCheck::compare(Kernel::Avx2F32, &far, &portable);
        assert!(!check.passed());
        assert!(
            check
                .failure
                .as_deref()
                .is_some_and(|f| f.contains("differ")),
            "{check:?}"
        );
        // The same difference is within bf16's tolerance.
        assert!(SelfCheck::compare(Kernel::AmxBf16, &far, &portable).passed());
    }

    #[test]
    fn a_nan_or_a_shape_mismatch_fails_the_self_check() {
        let portable = output(&[-2.0, -0.5], &[-1.0]);
        let nan = output(&[f32::NAN, -0.5], &[-1.0]);
        let check = SelfCheck::compare(Kernel::AmxBf16, &nan, &portable);
        assert!(!check.passed() && check.max_diff.is_infinite(), "{check:?}");
        let short = output(&[-2.0], &[-1.0]);
        let check = SelfCheck::compare(Kernel::Avx512F32, &short, &portable);
        assert!(
            check
                .failure
                .as_deref()
                .is_some_and(|f| f.contains("shape")),
            "{check:?}"
        );
    }
}
