//! Inserting the peg on a robot cell with vision: [`ThreadedVision`] runs the camera and the
//! estimator on a thread of their own, beside the robot's 500 Hz control loop (a frame's
//! 12–18 ms through the network is several control periods), and hands the controller its
//! latest estimate, stamped with the robot time at which its frame was asked for. The
//! `insert` binary joins it to `control::run_insertion` on a UR5e over RTDE, toward the hole of
//! the cell's pose file (`cell teach`).
//!
//! In a lock-step simulated cell the robot's clock runs faster than the wall clock the camera
//! thread keeps, so its estimates would arrive stale; use a free-running cell (`sim-cell`
//! without `--lockstep`), as a robot is. The simulator's own trials (`sim::trials`) run the
//! estimator inline instead, in robot time.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use camera::{CameraError, FrameSource};
use control::{EstimateSource, VisionEstimate};
use infer::{Estimator, InferError};

/// What the vision thread did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct VisionStats {
    /// Estimates made.
    pub estimates: usize,
    /// Frames the camera or the estimator failed on.
    pub failures: usize,
    /// Mean frame-to-estimate time (ms).
    pub mean_latency_ms: f64,
}

#[derive(Default)]
struct Shared {
    latest: Option<VisionEstimate>,
    stats: VisionStats,
    last_error: Option<String>,
}

/// Camera and estimator on their own thread (see the crate docs).
pub struct ThreadedVision {
    shared: Arc<Mutex<Shared>>,
    clock_bits: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    in_threshold_mm: f64,
    thread: Option<JoinHandle<()>>,
}

impl ThreadedVision {
    /// Starts the thread: `open_camera` and `open_estimator` run on it (so neither needs to
    /// be `Send`), then a frame is taken and estimated every `1 / rate_hz` s of wall time.
    /// Fails when either cannot be opened.
    pub fn start<C, E>(open_camera: C, open_estimator: E, rate_hz: f64) -> Result<Self, InferError>
    where
        C: FnOnce() -> Result<Box<dyn FrameSource>, CameraError> + Send + 'static,
        E: FnOnce() -> Result<Estimator, InferError> + Send + 'static,
    {
        if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 1000.0) {
            return Err(CameraError::InvalidSetting {
                name: "rate",
                value: rate_hz.to_string(),
                reason: "must be in (0, 1000] frames/s",
            }
            .into());
        }
        let period = Duration::from_secs_f64(1.0 / rate_hz);
        let shared = Arc::new(Mutex::new(Shared::default()));
        let clock_bits = Arc::new(AtomicU64::new(0f64.to_bits()));
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<f64, InferError>>();
        let thread = {
            let (shared, clock_bits, stop) = (shared.clone(), clock_bits.clone(), stop.clone());
            std::thread::Builder::new()
                .name("insert-vision".into())
                .spawn(move || {
                    let opened = open_camera()
                        .map_err(InferError::from)
                        .and_then(|c| open_estimator().map(|e| (c, e)));
                    let (mut camera, mut estimator) = match opened {
                        Ok(pair) => pair,
                        Err(e) => {
                            let _ = ready_tx.send(Err(e));
                            return;
                        }
                    };
                    let _ = ready_tx.send(Ok(f64::from(estimator.manifest().in_threshold_mm)));
                    let mut next = Instant::now();
                    let mut latency_sum_ms = 0.0;
                    while !stop.load(Ordering::SeqCst) {
                        let stamp_s = f64::from_bits(clock_bits.load(Ordering::SeqCst));
                        let result = match camera.next_frame() {
                            Ok(Some(f)) => estimator.estimate(&f.frame),
                            Ok(None) => Err(InferError::from(CameraError::Device(format!(
                                "{} ended its stream",
                                camera.describe()
                            )))),
                            Err(e) => Err(e.into()),
                        };
                        if let Ok(mut s) = shared.lock() {
                            match result {
                                Ok(e) => {
                                    s.stats.estimates += 1;
                                    latency_sum_ms += e.latency.as_secs_f64() * 1e3;
                                    s.stats.mean_latency_ms =
                                        latency_sum_ms / s.stats.estimates as f64;
                                    s.latest = Some(VisionEstimate {
                                        stamp_s,
                                        alpha_rad: f64::from(e.alpha_deg).to_radians(),
                                        r_mm: f64::from(e.r_mm),
                                        confidence: f64::from(e.confidence),
                                    });
                                }
                                Err(e) => {
                                    s.stats.failures += 1;
                                    s.last_error = Some(e.to_string());
                                }
                            }
                        }
                        next += period;
                        match next.checked_duration_since(Instant::now()) {
                            Some(wait) => std::thread::sleep(wait),
                            None => next = Instant::now(),
                        }
                    }
                })
                .map_err(|e| CameraError::Device(format!("no vision thread: {e}")))?
        };
        let in_threshold_mm = ready_rx
            .recv()
            .map_err(|_| CameraError::Device("the vision thread died while opening".into()))??;
        Ok(Self {
            shared,
            clock_bits,
            stop,
            in_threshold_mm,
            thread: Some(thread),
        })
    }

    /// What the thread has done so far, and its last error.
    pub fn stats(&self) -> (VisionStats, Option<String>) {
        self.shared
            .lock()
            .map(|s| (s.stats, s.last_error.clone()))
            .unwrap_or_default()
    }
}

impl EstimateSource for ThreadedVision {
    fn latest(&mut self, now_s: f64) -> Option<VisionEstimate> {
        self.clock_bits.store(now_s.to_bits(), Ordering::SeqCst);
        self.shared.lock().ok().and_then(|s| s.latest)
    }

    fn in_threshold_mm(&self) -> Option<f64> {
        Some(self.in_threshold_mm)
    }
}

impl Drop for ThreadedVision {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
