//! Inserting the peg on a robot cell with vision: [`ThreadedVision`] runs the camera and the
//! estimator on a thread of their own, beside the robot's 500 Hz control loop (a frame's
//! 12–18 ms through the network is several control periods), and hands the controller its
//! latest estimate, stamped with the robot time at which its frame was captured: the
//! camera's own capture instant ([`camera::SourceFrame::captured`]) put on the robot's clock through the
//! host instant of the controller's latest tick, or, for a source without stamps, the robot
//! time at which the frame was asked for. The
//! `insert` binary joins it to `control::run_insertion` on a UR5e over RTDE, toward the hole of
//! the cell's pose file (`cell teach`).
//!
//! In a lock-step simulated cell the robot's clock runs faster than the wall clock the camera
//! thread keeps, so its estimates would arrive stale; use a free-running cell (`sim-cell`
//! without `--lockstep`), as a robot is. The simulator's own trials (`sim::trials`) run the
//! estimator inline instead, in robot time.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use camera::{CameraError, FrameSource};
use control::{EstimateSource, VisionEstimate};
use data::{Patch, RgbdFrame};
use infer::{Estimate, Estimator, InferError};

/// A frame the vision thread took, with its estimate, for a recording
/// ([`ThreadedVision::start_tapped`]).
#[derive(Debug, Clone)]
pub struct TappedFrame {
    /// Its capture time on the robot's clock (s), as its estimate is stamped.
    pub stamp_s: f64,
    /// The frame.
    pub frame: RgbdFrame,
    /// Its estimate (`None`: the estimator rejected it).
    pub estimate: Option<Estimate>,
    /// The network's window on it.
    pub window: Patch,
}

/// Frames the tap holds before it drops new ones: the vision thread never waits for a
/// recording.
pub const TAP_FRAMES: usize = 8;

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

/// The robot time of a frame captured at the host instant `captured`, given the controller's
/// latest tick `(robot time s, host instant)` (`None` before the first) and `asked_s`, the
/// robot time at which the frame was asked for (the stamp of a source that keeps no capture
/// time).
pub fn capture_stamp_s(
    captured: Option<Instant>,
    tick: Option<(f64, Instant)>,
    asked_s: f64,
) -> f64 {
    match (captured, tick) {
        (Some(at), Some((robot_s, tick_at))) => {
            // Signed: a frame captured after the tick lies ahead of its robot time.
            let ahead_s = at.saturating_duration_since(tick_at).as_secs_f64()
                - tick_at.saturating_duration_since(at).as_secs_f64();
            robot_s + ahead_s
        }
        _ => asked_s,
    }
}

/// Camera and estimator on their own thread (see the crate docs).
pub struct ThreadedVision {
    shared: Arc<Mutex<Shared>>,
    /// The controller's latest tick: its robot time and the host instant it was read.
    tick: Arc<Mutex<Option<(f64, Instant)>>>,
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
        Self::start_with(open_camera, open_estimator, rate_hz, None)
    }

    /// [`start`](Self::start), and every frame with its estimate goes to the returned
    /// receiver as well (for a recording; up to [`TAP_FRAMES`] wait there, later ones are
    /// dropped while it is full).
    pub fn start_tapped<C, E>(
        open_camera: C,
        open_estimator: E,
        rate_hz: f64,
    ) -> Result<(Self, Receiver<TappedFrame>), InferError>
    where
        C: FnOnce() -> Result<Box<dyn FrameSource>, CameraError> + Send + 'static,
        E: FnOnce() -> Result<Estimator, InferError> + Send + 'static,
    {
        let (tx, rx) = std::sync::mpsc::sync_channel(TAP_FRAMES);
        Ok((
            Self::start_with(open_camera, open_estimator, rate_hz, Some(tx))?,
            rx,
        ))
    }

    fn start_with<C, E>(
        open_camera: C,
        open_estimator: E,
        rate_hz: f64,
        tap: Option<SyncSender<TappedFrame>>,
    ) -> Result<Self, InferError>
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
        let tick = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<f64, InferError>>();
        let thread = {
            let (shared, tick, stop) = (shared.clone(), tick.clone(), stop.clone());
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
                        let latest_tick = || tick.lock().ok().and_then(|t| *t);
                        let asked_s = latest_tick().map_or(0.0, |(robot_s, _)| robot_s);
                        let mut stamp_s = asked_s;
                        let result = match camera.next_frame() {
                            Ok(Some(f)) => {
                                stamp_s = capture_stamp_s(f.captured, latest_tick(), asked_s);
                                estimator.set_intrinsics(camera.intrinsics());
                                let estimate = estimator.estimate(&f.frame);
                                if let Some(tx) = &tap {
                                    let window = estimator.window(&f.frame);
                                    let tapped = TappedFrame {
                                        stamp_s,
                                        estimate: estimate.as_ref().ok().copied(),
                                        frame: f.frame,
                                        window,
                                    };
                                    // Full: dropped. Gone: the recording ended; go on.
                                    match tx.try_send(tapped) {
                                        Ok(()) | Err(TrySendError::Full(_)) => {}
                                        Err(TrySendError::Disconnected(_)) => {}
                                    }
                                }
                                estimate
                            }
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
            tick,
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
        if let Ok(mut t) = self.tick.lock() {
            *t = Some((now_s, Instant::now()));
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_is_stamped_with_the_robot_time_of_its_capture() {
        let tick_at = Instant::now();
        let tick = Some((12.0, tick_at));
        // 40 ms before the tick: 40 ms before its robot time, not when it was asked for.
        let before = tick_at.checked_sub(Duration::from_millis(40)).unwrap();
        let s = capture_stamp_s(Some(before), tick, 11.9);
        assert!((s - 11.96).abs() < 1e-9, "{s}");
        let after = tick_at + Duration::from_millis(5);
        let s = capture_stamp_s(Some(after), tick, 11.9);
        assert!((s - 12.005).abs() < 1e-9, "{s}");
        // Without a stamp, or before the first tick: when it was asked for.
        assert_eq!(capture_stamp_s(None, tick, 11.9), 11.9);
        assert_eq!(capture_stamp_s(Some(before), None, 11.9), 11.9);
    }
}
