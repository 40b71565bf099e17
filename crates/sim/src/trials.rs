//! Closed-loop insertion trials with the full stack: the simulated cell's wrist camera →
//! [`Estimator`] → `control`'s insertion controller → RTDE → the simulated UR5e
//! (`docs/SPEC.md` §9, Appendix D Tables II–III).
//!
//! The camera renders the simulated robot's state (never the label) with one scene per trial,
//! optionally shifted away from what the model trained on ([`CameraSettings`]); the gate's
//! threshold comes from the estimator's run unless the case's control config sets one; each
//! trial reports what happened (estimates, failures, fresh-estimate coverage of the search,
//! what started the insertion) and, against the simulator's truth at each frame, how far the
//! estimates were from where the peg really was ([`VisionErrors`]), beside the best constant
//! guess on the same frames: a model that ignores its camera cannot beat that.

use std::time::{Duration, Instant};

use control::{
    ControlConfig, EstimateSource, InsertionError, InsertionRun, InsertionTick, NoVision, Phase,
    TransitionReason, VisionEstimate, run_insertion_observed,
};
use data::RgbdFrame;
use infer::{CellCamera, Estimate, Estimator, FrameSource, InferError};
use nalgebra::Isometry3;
use serde::Serialize;
use ur::rtde::StreamMode;
use ur::{DashboardClient, PortError, RobotError, UrRobot};

use crate::cell::CellStatus;
use crate::{CameraSettings, CellOptions, CellServer, SimTask, TrialCase};

/// When frames are captured and their estimates delivered, in robot time: a frame every
/// `period_s` while the estimator is free, its estimate delivered `latency` after the
/// capture; a frame that arrives while the estimator is still busy is dropped (as a real
/// camera's would be), so an estimator slower than the camera delivers every `latency`
/// instead of never.
#[derive(Debug, Clone)]
struct FrameClock {
    period_s: f64,
    next_capture_s: f64,
    pending: Option<(f64, VisionEstimate)>,
    latest: Option<VisionEstimate>,
}

impl FrameClock {
    fn new(rate_hz: f64) -> Self {
        Self {
            period_s: 1.0 / rate_hz.max(1e-3),
            next_capture_s: 0.0,
            pending: None,
            latest: None,
        }
    }

    /// Delivers the pending estimate if it is ready at `now_s`; whether a frame is captured
    /// now (the estimator free and the camera's next frame due).
    fn tick(&mut self, now_s: f64) -> bool {
        if let Some((ready, e)) = self.pending
            && now_s >= ready
        {
            self.latest = Some(e);
            self.pending = None;
        }
        if self.pending.is_none() && now_s >= self.next_capture_s {
            self.next_capture_s = now_s + self.period_s;
            return true;
        }
        false
    }

    /// The estimate of the frame captured at `now_s`, ready `latency_s` later.
    fn submit(&mut self, now_s: f64, latency_s: f64, estimate: VisionEstimate) {
        self.pending = Some((now_s + latency_s, estimate));
    }
}

/// Vision for the controller: a camera frame every `period_s` of robot time through the
/// estimator, delivered after the estimator's measured latency (robot clock), as the real
/// cell would see it; a frame that arrives while the estimator is busy is dropped.
pub struct CameraVision<'a> {
    camera: CellCamera,
    estimator: &'a mut Estimator,
    clock: FrameClock,
    truth: Option<CellStatus>,
    /// Estimates made.
    pub estimates: usize,
    /// Estimator failures (frames rejected).
    pub failures: usize,
    /// Each estimate beside the simulator's truth at its frame (with [`Self::with_truth`]).
    pub checked: Vec<FrameCheck>,
    on_frame: Option<&'a mut dyn FnMut(&CapturedFrame<'_>)>,
}

/// A camera frame of a trial as [`CameraVision`] captured it, for an observer
/// ([`TrialObserver::frame`]).
#[derive(Debug, Clone, Copy)]
pub struct CapturedFrame<'f> {
    /// When it was captured: robot time since the insertion started (s).
    pub capture_s: f64,
    /// The frame.
    pub frame: &'f RgbdFrame,
    /// The estimator's estimate of it (`None`: the estimator rejected it).
    pub estimate: Option<&'f Estimate>,
    /// The simulator's truth of the frame's instant: alpha (deg) and r (mm) of the real tip
    /// to the hole (with [`CameraVision::with_truth`]).
    pub truth: Option<(f64, f64)>,
    /// The window of the frame the network saw ([`Estimator::window`]).
    pub window: data::Patch,
}

/// One estimate beside the truth of its frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameCheck {
    /// The label the frame would have: alpha (deg) and r (mm) of the real tip to the hole.
    pub truth: (f64, f64),
    /// The estimator's alpha (deg) and r (mm).
    pub estimate: (f64, f64),
}

/// The absolute difference of two angles in degrees, in [0, 180]: the metric of every angle
/// MAE in pih ([`model::decode::circular_error_deg`]).
fn circular_deg(a: f64, b: f64) -> f64 {
    f64::from(model::decode::circular_error_deg(a as f32, b as f32))
}

/// How far estimates were from the truth of their frames, and how far the best constant
/// guess on the same frames is (the angle that minimises the mean circular error, on a 1°
/// grid; the median radius).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct VisionErrors {
    /// Frames compared.
    pub frames: usize,
    /// Mean circular angle error of the estimates (deg).
    pub angle_mae_deg: f64,
    /// Mean radius error of the estimates (mm).
    pub radius_mae_mm: f64,
    /// The best constant angle's mean error on the same frames (deg).
    pub constant_angle_mae_deg: f64,
    /// The best constant radius's (the median's) mean error on the same frames (mm).
    pub constant_radius_mae_mm: f64,
}

impl VisionErrors {
    /// The errors of `checks`; `None` for none.
    pub fn of(checks: &[FrameCheck]) -> Option<Self> {
        if checks.is_empty() {
            return None;
        }
        let n = checks.len() as f64;
        let mean = |f: &dyn Fn(&FrameCheck) -> f64| checks.iter().map(f).sum::<f64>() / n;
        let constant_angle_mae_deg = (0..360)
            .map(|g| mean(&|c| circular_deg(f64::from(g), c.truth.0)))
            .fold(f64::INFINITY, f64::min);
        let mut radii: Vec<f64> = checks.iter().map(|c| c.truth.1).collect();
        radii.sort_by(f64::total_cmp);
        let median = radii[radii.len() / 2];
        Some(Self {
            frames: checks.len(),
            angle_mae_deg: mean(&|c| circular_deg(c.estimate.0, c.truth.0)),
            radius_mae_mm: mean(&|c| (c.estimate.1 - c.truth.1).abs()),
            constant_angle_mae_deg,
            constant_radius_mae_mm: mean(&|c| (median - c.truth.1).abs()),
        })
    }
}

impl<'a> CameraVision<'a> {
    /// Vision from `camera` through `estimator` at `rate_hz`.
    pub fn new(camera: CellCamera, estimator: &'a mut Estimator, rate_hz: f64) -> Self {
        Self {
            camera,
            estimator,
            clock: FrameClock::new(rate_hz),
            truth: None,
            estimates: 0,
            failures: 0,
            checked: Vec::new(),
            on_frame: None,
        }
    }

    /// Shows every captured frame, its estimate and its truth to `on_frame` (called inline,
    /// before the estimate is delivered).
    pub fn on_frame(mut self, on_frame: &'a mut dyn FnMut(&CapturedFrame<'_>)) -> Self {
        self.on_frame = Some(on_frame);
        self
    }

    /// Compares every estimate with the truth of its frame, read from the cell's status as
    /// soon as the frame has arrived (exact on a lock-step cell, which does not move while it
    /// waits for the controller; on a free-running one, within the frame's transfer time).
    pub fn with_truth(mut self, status: CellStatus) -> Self {
        self.truth = Some(status);
        self
    }

    fn frame_truth(&self) -> Option<(f64, f64)> {
        let status = self.truth.as_ref()?.lock().ok()?;
        let tip = status.trial?.tip_mm;
        let offset = nalgebra::Vector2::new(tip[0], tip[1]);
        Some((
            control::friction::alpha_rad(&offset).to_degrees(),
            offset.norm(),
        ))
    }
}

impl EstimateSource for CameraVision<'_> {
    fn latest(&mut self, now_s: f64) -> Option<VisionEstimate> {
        if self.clock.tick(now_s) {
            let started = Instant::now();
            let frame = self.camera.frame().map_err(InferError::from);
            // The truth of the frame's instant: read before the estimator runs, while a
            // free-running cell has not yet moved on.
            let truth = self.frame_truth();
            let (frame, estimate) = match frame {
                Ok(frame) => {
                    self.estimator.set_intrinsics(self.camera.intrinsics());
                    let estimate = self.estimator.estimate(&frame);
                    (Some(frame), estimate)
                }
                Err(e) => (None, Err(e)),
            };
            if let (Some(on_frame), Some(frame)) = (self.on_frame.as_mut(), frame.as_ref()) {
                on_frame(&CapturedFrame {
                    capture_s: now_s,
                    frame,
                    estimate: estimate.as_ref().ok(),
                    truth,
                    window: self.estimator.window(frame),
                });
            }
            match estimate {
                Ok(e) => {
                    self.estimates += 1;
                    if let Some(truth) = truth {
                        self.checked.push(FrameCheck {
                            truth,
                            estimate: (f64::from(e.alpha_deg), f64::from(e.r_mm)),
                        });
                    }
                    let latency = started.elapsed().as_secs_f64();
                    self.clock.submit(
                        now_s,
                        latency,
                        VisionEstimate {
                            stamp_s: now_s,
                            alpha_rad: f64::from(e.alpha_deg).to_radians(),
                            r_mm: f64::from(e.r_mm),
                            confidence: f64::from(e.confidence),
                        },
                    );
                }
                Err(_) => self.failures += 1,
            }
        }
        self.clock.latest
    }

    fn in_threshold_mm(&self) -> Option<f64> {
        Some(f64::from(self.estimator.manifest().in_threshold_mm))
    }
}

/// What started the insertion of a trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum InsertTrigger {
    /// The vision gate: consecutive "in" estimates.
    Gate,
    /// The peg found the hole by itself (it dropped in while searching or descending).
    FellIn,
    /// The insertion never started.
    Never,
}

impl InsertTrigger {
    fn of(run: &InsertionRun) -> Self {
        match run.insert_reason {
            Some(TransitionReason::VisionGate { .. }) => Self::Gate,
            Some(_) => Self::FellIn,
            None => Self::Never,
        }
    }
}

/// One trial's result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrialResult {
    /// Seed of the trial's errors.
    pub seed: u64,
    /// Controller reached `Done` and the simulator confirms the peg is in the bore.
    pub success: bool,
    /// Robot time from start to the end of the insertion (s).
    pub time_s: f64,
    /// Largest contact force (N).
    pub peak_force_n: f64,
    /// Initial radial error (mm).
    pub radial_error_mm: f64,
    /// Vision estimates made.
    pub estimates: usize,
    /// Frames the camera or the estimator failed on.
    pub estimator_failures: usize,
    /// Share of the search's control ticks that had a fresh estimate (NaN: no search).
    pub fresh_search_fraction: f64,
    /// What started the insertion.
    pub insert_trigger: InsertTrigger,
    /// The estimates against the simulator's truth of their frames (`None` without vision).
    pub vision_errors: Option<VisionErrors>,
}

/// A set of trials, summarised as the thesis's Table 6.6.
#[derive(Debug, Clone, Serialize)]
pub struct TrialSummary {
    /// The case.
    pub case: String,
    /// Vision on.
    pub vision: bool,
    /// The camera: `nominal`, or how it was shifted from what the model trained on.
    pub camera: String,
    /// The in/out threshold the gate used (mm; `None` without vision).
    pub in_threshold_mm: Option<f64>,
    /// Radial error range (mm).
    pub radial_error_mm: (f64, f64),
    /// Trials run.
    pub n: usize,
    /// Successes.
    pub successes: usize,
    /// Wilson 95 % interval of the success rate.
    pub wilson_95: (f64, f64),
    /// Mean time to insert over the successes (s).
    pub mean_time_s: f64,
    /// Mean of the trials' peak forces (N).
    pub mean_peak_force_n: f64,
    /// Largest peak force (N).
    pub max_peak_force_n: f64,
    /// Estimates made, over all trials.
    pub estimates: usize,
    /// Frames the camera or estimator failed on, over all trials.
    pub estimator_failures: usize,
    /// Mean over the trials of the share of search ticks with a fresh estimate.
    pub mean_fresh_search_fraction: f64,
    /// Every trial's estimates against the truth of their frames, pooled (`None` without
    /// vision).
    pub vision_errors: Option<VisionErrors>,
    /// Insertions started by the vision gate.
    pub gate_inserts: usize,
    /// Insertions started by the peg dropping in.
    pub fell_in_inserts: usize,
    /// Wall time of the whole set (s).
    pub wall_s: f64,
    /// Period between consecutive robot samples seen by the control loop (wall clock;
    /// meaningful in free-running mode).
    pub loop_timing: LoopTiming,
    /// Every trial.
    pub trials: Vec<TrialResult>,
}

/// Wall-clock periods of the control loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LoopTiming {
    /// Cycles measured.
    pub cycles: usize,
    /// Median period (ms).
    pub p50_ms: f64,
    /// 99th percentile (ms).
    pub p99_ms: f64,
    /// Longest (ms).
    pub max_ms: f64,
    /// Periods longer than 1.5 robot periods (a missed cycle).
    pub missed: usize,
}

/// The Wilson score interval of `k` successes in `n` trials at 95 %.
pub fn wilson_95(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (z, n, p) = (1.959_964, n as f64, k as f64 / n as f64);
    let denominator = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denominator;
    let half = z / denominator * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// Errors of a trial set.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrialError {
    /// The simulated cell could not start, or its dashboard link failed.
    #[error(transparent)]
    Port(#[from] PortError),
    /// The robot failed.
    #[error(transparent)]
    Robot(#[from] RobotError),
    /// The insertion failed to run.
    #[error(transparent)]
    Insertion(#[from] InsertionError<RobotError>),
    /// The estimator or camera failed.
    #[error(transparent)]
    Infer(#[from] InferError),
    /// The simulator did not answer as expected.
    #[error("simulated cell: {0}")]
    Simulator(String),
    /// The settings ask for something impossible.
    #[error("trial settings: {0}")]
    Settings(String),
}

/// How a set of trials runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialSettings {
    /// Trials.
    pub n: usize,
    /// Seed of the first trial (the others follow).
    pub first_seed: u64,
    /// Draw the radial errors from the with-vision range (wider) even without vision.
    pub wide_range: bool,
    /// Lock-step (faster than real time) or free-running (real time, for loop timing).
    pub mode: StreamMode,
    /// The wrist camera.
    pub camera: CameraSettings,
    /// The controller as UR documents it, with a UR5e's F/T sensor
    /// ([`CellOptions::realistic`]); `false`: the idealised cell of before.
    pub realistic: bool,
}

/// What the simulator knows of a control cycle: where the real tip is in the true hole's
/// frame (mm; z into the part), read from the cell as the cycle's sample arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickTruth {
    /// The real tip in the true hole's frame (mm).
    pub tip_in_hole_mm: [f64; 3],
}

/// Sees a trial set as it runs ([`run_trials_observed`]): for recordings and progress output.
/// Every method has an empty default; all run on the trials' thread, inside the control loop
/// for [`tick`](Self::tick) and [`frame`](Self::frame), so they must return quickly.
pub trait TrialObserver {
    /// Trial `seed` starts; the controller goes for `world_from_presumed_hole`.
    fn trial_started(
        &mut self,
        seed: u64,
        vision: bool,
        world_from_presumed_hole: &Isometry3<f64>,
    ) {
        let _ = (seed, vision, world_from_presumed_hole);
    }
    /// One control cycle of trial `seed`; `truth` reads the simulator's truth of it (a lock
    /// of the cell's state: called only by an observer that wants it).
    fn tick(&mut self, seed: u64, tick: &InsertionTick, truth: &dyn Fn() -> Option<TickTruth>) {
        let _ = (seed, tick, truth);
    }
    /// A camera frame of trial `seed` and its estimate (vision only).
    fn frame(&mut self, seed: u64, frame: &CapturedFrame<'_>) {
        let _ = (seed, frame);
    }
    /// Trial `result.seed` ended.
    fn trial_finished(&mut self, result: &TrialResult) {
        let _ = result;
    }
}

/// A closure that sees each trial's result: the observer of [`run_trials`].
struct OnTrial<'f>(&'f mut dyn FnMut(&TrialResult));

impl TrialObserver for OnTrial<'_> {
    fn trial_finished(&mut self, result: &TrialResult) {
        (self.0)(result);
    }
}

/// Runs `settings.n` trials of `case` with the controller `config` in a simulated cell
/// started here, with vision from `estimator` or without (virtual friction only); `on_trial`
/// sees each result as it comes.
pub fn run_trials(
    case: &TrialCase,
    config: &ControlConfig,
    settings: &TrialSettings,
    estimator: Option<&mut Estimator>,
    on_trial: &mut dyn FnMut(&TrialResult),
) -> Result<TrialSummary, TrialError> {
    run_trials_observed(case, config, settings, estimator, &mut OnTrial(on_trial))
}

/// [`run_trials`] with an observer that sees every trial's start, control cycles, camera
/// frames and result ([`TrialObserver`]).
pub fn run_trials_observed(
    case: &TrialCase,
    config: &ControlConfig,
    settings: &TrialSettings,
    mut estimator: Option<&mut Estimator>,
    observer: &mut dyn TrialObserver,
) -> Result<TrialSummary, TrialError> {
    let TrialSettings {
        n,
        first_seed,
        wide_range,
        mode,
        camera,
        realistic,
    } = *settings;
    let end_seed = u64::try_from(n)
        .ok()
        .and_then(|n| first_seed.checked_add(n))
        .ok_or_else(|| {
            TrialError::Settings(format!(
                "{n} trials from seed {first_seed} run past the largest seed ({})",
                u64::MAX
            ))
        })?;
    let started = Instant::now();
    let vision = estimator.is_some();
    let range_vision = vision || wide_range;
    let cell = CellServer::start(CellOptions {
        config: config.clone(),
        camera,
        realistic,
        ..CellOptions::ephemeral(case.clone(), mode)
    })?;
    let a = *cell.addresses();
    let timeout = Duration::from_secs(10);
    // Lock-step trials model the estimator's latency in robot time (CameraVision runs it
    // inline and delivers its estimate that much later), so the cell must step on the
    // controller's commands alone: no keep-alive packages from the driver while it waits.
    let options = ur::UrOptions {
        keepalive: (mode == StreamMode::FreeRunning).then_some(ur::KEEPALIVE),
        ..ur::UrOptions::with_timeout(timeout)
    };
    let mut robot = UrRobot::connect_with(&a.robot(), options)?;
    let mut dashboard = DashboardClient::connect(&a.dashboard.to_string(), timeout)?;
    let task = case.task(range_vision);
    let mut in_threshold_mm = None;
    let mut periods = Vec::new();
    let mut trials = Vec::with_capacity(n);
    let mut all_checked = Vec::new();
    for seed in first_seed..end_seed {
        dashboard.command(&format!("pih trial {seed} {}", u8::from(range_vision)))?;
        let mut ready = false;
        for _ in 0..50_000 {
            let s = UrRobot::read(&mut robot)?;
            UrRobot::hold(&mut robot)?;
            if s.trial == seed as i32 && s.time_s < 0.1 {
                ready = true;
                break;
            }
        }
        if !ready {
            return Err(TrialError::Simulator(format!("trial {seed} never started")));
        }
        let hole = SimTask::world_from_presumed_hole();
        observer.trial_started(seed, vision, &hole);
        // The observer's two callbacks share it: the frame hook lives in the estimate source
        // while the tick hook runs in the control loop, never at the same time.
        let shared = std::cell::RefCell::new(&mut *observer);
        let status = cell.status().clone();
        let truth = || {
            status.lock().ok().and_then(|s| s.trial).map(|t| TickTruth {
                tip_in_hole_mm: t.tip_mm,
            })
        };
        let mut on_tick = |tick: &InsertionTick| shared.borrow_mut().tick(seed, tick, &truth);
        let (run, estimates, estimator_failures, checked) = match estimator.as_deref_mut() {
            Some(est) => {
                let camera =
                    CellCamera::connect(&a.camera.to_string(), None, None, Duration::from_secs(10))
                        .map_err(InferError::from)?;
                let mut on_frame = |f: &CapturedFrame<'_>| shared.borrow_mut().frame(seed, f);
                let mut source = CameraVision::new(camera, est, 30.0)
                    .with_truth(cell.status().clone())
                    .on_frame(&mut on_frame);
                let run = run_insertion_observed(
                    &mut robot,
                    config,
                    &mut source,
                    &hole,
                    task.episode_timeout_s,
                    &mut on_tick,
                )?;
                (run, source.estimates, source.failures, source.checked)
            }
            None => (
                run_insertion_observed(
                    &mut robot,
                    config,
                    &mut NoVision,
                    &hole,
                    task.episode_timeout_s,
                    &mut on_tick,
                )?,
                0,
                0,
                Vec::new(),
            ),
        };
        if vision {
            in_threshold_mm = run.in_threshold_mm;
        }
        periods.extend_from_slice(&run.periods_s);
        let outcome = dashboard.command("pih outcome")?;
        let field = |key: &str| -> Option<String> {
            outcome
                .split_whitespace()
                .find_map(|w| w.strip_prefix(&format!("{key}=")).map(str::to_owned))
        };
        let inserted = field("inserted").is_some_and(|v| v == "true");
        let result = TrialResult {
            seed,
            success: run.phase == Phase::Done && inserted,
            time_s: run.time_s,
            peak_force_n: field("max_force_n")
                .and_then(|v| v.parse().ok())
                .unwrap_or(f64::NAN),
            radial_error_mm: field("radial_error_mm")
                .and_then(|v| v.parse().ok())
                .unwrap_or(f64::NAN),
            estimates,
            estimator_failures,
            fresh_search_fraction: if run.search_ticks == 0 {
                f64::NAN
            } else {
                run.fresh_search_ticks as f64 / run.search_ticks as f64
            },
            insert_trigger: InsertTrigger::of(&run),
            vision_errors: VisionErrors::of(&checked),
        };
        all_checked.extend_from_slice(&checked);
        observer.trial_finished(&result);
        if !robot_program_running(&mut robot)? {
            robot.start_program()?;
        }
        trials.push(result);
    }
    let successes = trials.iter().filter(|t| t.success).count();
    let times: Vec<f64> = trials
        .iter()
        .filter(|t| t.success)
        .map(|t| t.time_s)
        .collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let peaks: Vec<f64> = trials.iter().map(|t| t.peak_force_n).collect();
    let range = task.radial_error_m;
    periods.sort_by(f64::total_cmp);
    let pct = |p: f64| infer::stream::percentile(&periods, p) * 1e3;
    let period_s = config.timing.period_s;
    Ok(TrialSummary {
        loop_timing: LoopTiming {
            cycles: periods.len(),
            p50_ms: pct(0.5),
            p99_ms: pct(0.99),
            max_ms: pct(1.0),
            missed: periods.iter().filter(|&&p| p > 1.5 * period_s).count(),
        },
        case: task.name.clone(),
        vision,
        camera: if vision {
            camera.describe()
        } else {
            "none".into()
        },
        in_threshold_mm,
        radial_error_mm: (range.0 * 1e3, range.1 * 1e3),
        n,
        successes,
        wilson_95: wilson_95(successes, n),
        mean_time_s: mean(&times),
        mean_peak_force_n: mean(&peaks),
        max_peak_force_n: peaks.iter().copied().fold(0.0, f64::max),
        estimates: trials.iter().map(|t| t.estimates).sum(),
        estimator_failures: trials.iter().map(|t| t.estimator_failures).sum(),
        mean_fresh_search_fraction: {
            let f: Vec<f64> = trials
                .iter()
                .map(|t| t.fresh_search_fraction)
                .filter(|f| f.is_finite())
                .collect();
            if f.is_empty() { f64::NAN } else { mean(&f) }
        },
        vision_errors: VisionErrors::of(&all_checked),
        gate_inserts: trials
            .iter()
            .filter(|t| t.insert_trigger == InsertTrigger::Gate)
            .count(),
        fell_in_inserts: trials
            .iter()
            .filter(|t| t.insert_trigger == InsertTrigger::FellIn)
            .count(),
        wall_s: started.elapsed().as_secs_f64(),
        trials,
    })
}

fn robot_program_running(robot: &mut UrRobot) -> Result<bool, TrialError> {
    let s = UrRobot::read(robot)?;
    UrRobot::hold(robot)?;
    Ok(s.program_running)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One second of a 500 Hz control loop against a 30 Hz camera whose estimator takes
    /// `latency_s`: how many estimates arrive, and the oldest estimate the loop held after
    /// the first one arrived.
    fn deliveries(latency_s: f64) -> (usize, f64) {
        let mut clock = FrameClock::new(30.0);
        let (mut delivered, mut oldest, mut last_stamp) = (0, 0.0f64, f64::NAN);
        for i in 0..500 {
            let now = f64::from(i) * 0.002;
            if clock.tick(now) {
                let e = VisionEstimate {
                    stamp_s: now,
                    alpha_rad: 0.0,
                    r_mm: 1.0,
                    confidence: 1.0,
                };
                clock.submit(now, latency_s, e);
            }
            if let Some(e) = clock.latest {
                if e.stamp_s != last_stamp {
                    delivered += 1;
                    last_stamp = e.stamp_s;
                }
                oldest = oldest.max(now - e.stamp_s);
            }
        }
        (delivered, oldest)
    }

    #[test]
    fn a_busy_estimator_drops_frames_instead_of_never_delivering() {
        // Faster than the camera: every frame, each held until the next (≤ 33 ms + latency).
        let (n, oldest) = deliveries(0.010);
        assert!((29..=31).contains(&n), "{n}");
        assert!(oldest < 1.0 / 30.0 + 0.010 + 0.004, "{oldest}");
        // Slower than the camera (50 ms): an estimate every ~50 ms, none older than ~100 ms —
        // not one frame restarted before its estimate is out, which delivered nothing.
        let (n, oldest) = deliveries(0.050);
        assert!((18..=20).contains(&n), "{n}");
        assert!(oldest < 0.050 + 0.050 + 0.004, "{oldest}");
    }

    #[test]
    fn seeds_past_u64_max_are_refused_before_any_trial() {
        // Regression: `first_seed + n` wrapped to an empty range, reported as 0/n.
        let case = TrialCase::named("8/10").unwrap_or_else(|| panic!("case"));
        let settings = TrialSettings {
            n: 3,
            first_seed: u64::MAX - 1,
            wide_range: false,
            mode: StreamMode::LockStep,
            camera: CameraSettings::default(),
            realistic: true,
        };
        match run_trials(
            &case,
            &ControlConfig::default(),
            &settings,
            None,
            &mut |_| {},
        ) {
            Err(TrialError::Settings(msg)) => assert!(msg.contains("largest seed"), "{msg}"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn wilson_interval_by_hand() {
        // 83/100: p = 0.83, the textbook interval [0.744, 0.891].
        let (lo, hi) = wilson_95(83, 100);
        assert!(
            (lo - 0.7437).abs() < 1e-3 && (hi - 0.8908).abs() < 1e-3,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson_95(10, 10);
        assert!(
            (lo - 0.7225).abs() < 1e-3 && (hi - 1.0).abs() < 1e-9,
            "{lo} {hi}"
        );
        assert_eq!(wilson_95(0, 0), (0.0, 1.0));
    }
}
