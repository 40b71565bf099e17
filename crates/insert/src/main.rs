//! `cargo run --release -p insert`: one insertion on a robot cell (a UR5e, or `sim-cell`
//! free-running), toward the hole of the cell's pose file, with the trained estimator's
//! estimates from the wrist camera steering the admittance controller; prints the outcome
//! as one JSON line.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use cell::cli::{CameraArgs, RobotArgs};
use clap::Parser;
use control::{ControlConfig, EstimateSource, NoVision, run_insertion_observed};
use infer::{Engine, Estimator};
use insert::ThreadedVision;

#[derive(Parser, Debug)]
#[command(
    name = "insert",
    version,
    about = "Insert the peg on a robot cell, steered by the trained estimator"
)]
struct Cli {
    #[command(flatten)]
    robot: RobotArgs,
    #[command(flatten)]
    camera: CameraArgs,
    /// The cell's pose file (`cell teach`): the hole the controller goes for.
    #[arg(long)]
    hole: PathBuf,
    /// The trained run of the camera model (`train`).
    #[arg(long, required_unless_present = "no_vision")]
    run: Option<PathBuf>,
    /// Insert blind (virtual friction only), as a baseline.
    #[arg(long)]
    no_vision: bool,
    /// The controller config (the task's `configs/control/*.toml`).
    #[arg(long)]
    control: PathBuf,
    /// Camera frames per second.
    #[arg(long, default_value_t = 30.0)]
    rate: f64,
    /// Longest insertion, robot time (s).
    #[arg(long, default_value_t = 30.0)]
    timeout_s: f64,
    /// Record the insertion for the Rerun viewer to this `.rrd` file: the TCP path, the hole,
    /// the wrench, phase and gate per control cycle on the robot clock, and each camera frame
    /// at its capture time with its estimate (needs the `rerun` feature:
    /// `cargo run --release -p insert --features rerun -- ...`).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Stream the recording to a running Rerun viewer as well [default address:
    /// `rerun+http://127.0.0.1:9876/proxy`].
    #[arg(long, requires = "record", num_args = 0..=1, default_missing_value = "rerun+http://127.0.0.1:9876/proxy")]
    viewer: Option<String>,
}

#[cfg(feature = "rerun")]
mod record {
    //! `insert --record`: the insertion's cycles and camera frames as a Rerun recording, made
    //! on a thread of its own: the 500 Hz loop only hands each cycle over (a copy into a
    //! bounded channel), so recording never costs the robot a deadline.

    use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
    use std::thread::JoinHandle;
    use std::time::Duration;

    use insert::TappedFrame;
    use recording::{CameraFrame, Finished, Polar, Recorder, RecordingError, Rect, Tick};

    /// The trial's name in the recording.
    pub const NAME: &str = "insert";

    /// Cycles the channel holds (2 s at 500 Hz) before the loop drops new ones.
    const QUEUED_CYCLES: usize = 1000;

    // The cycle is nearly every message: boxing it would allocate in the 500 Hz loop.
    #[allow(clippy::large_enum_variant)]
    enum Message {
        Cycle(control::InsertionTick),
        End(String),
    }

    /// The recording thread: [`cycle`](Self::cycle) from the control loop, then
    /// [`finish`](Self::finish).
    pub struct RecordingThread {
        tx: SyncSender<Message>,
        dropped: u64,
        thread: JoinHandle<Result<Finished, RecordingError>>,
    }

    fn log_frame(recorder: &Recorder, f: &TappedFrame) -> Result<(), RecordingError> {
        let frame = &f.frame;
        let (colour, depth) = recording::rgbd(
            frame.width,
            frame.height,
            &frame.rgb,
            frame.depth.as_deref(),
            frame.depth_scale_m,
        );
        recorder.camera_frame(
            NAME,
            &CameraFrame {
                capture_s: f.stamp_s,
                colour,
                depth,
                window: Some(Rect {
                    x: f.window.x0,
                    y: f.window.y0,
                    width: f.window.width,
                    height: f.window.height,
                }),
                estimate: f
                    .estimate
                    .map(|e| (Polar::of(e.alpha_deg, e.r_mm), f64::from(e.confidence))),
                truth: None,
            },
        )
    }

    impl RecordingThread {
        /// Starts recording to `recorder` the cycles [`cycle`](Self::cycle) hands over and the
        /// frames of `frames`.
        pub fn start(
            mut recorder: Recorder,
            frames: Option<Receiver<TappedFrame>>,
        ) -> std::io::Result<Self> {
            let (tx, rx) = std::sync::mpsc::sync_channel(QUEUED_CYCLES);
            let thread = std::thread::Builder::new()
                .name("insert-recording".into())
                .spawn(move || {
                    let drain_frames = |recorder: &Recorder| -> Result<(), RecordingError> {
                        for f in frames.iter().flat_map(|rx| rx.try_iter()) {
                            log_frame(recorder, &f)?;
                        }
                        Ok(())
                    };
                    let outcome = loop {
                        match rx.recv_timeout(Duration::from_millis(20)) {
                            Ok(Message::Cycle(t)) => {
                                recorder.tick(NAME, &Tick::of_control(&t, None, None))?;
                            }
                            Ok(Message::End(outcome)) => break outcome,
                            Err(RecvTimeoutError::Timeout) => {}
                            Err(RecvTimeoutError::Disconnected) => {
                                break "the insertion ended without an outcome".to_owned();
                            }
                        }
                        drain_frames(&recorder)?;
                    };
                    drain_frames(&recorder)?;
                    recorder.trial_finished(NAME, &outcome)?;
                    recorder.finish()
                })?;
            Ok(Self {
                tx,
                dropped: 0,
                thread,
            })
        }

        /// Hands one cycle over; never waits (a full queue drops it, counted).
        pub fn cycle(&mut self, t: &control::InsertionTick) {
            match self.tx.try_send(Message::Cycle(*t)) {
                Ok(()) => {}
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => self.dropped += 1,
            }
        }

        /// Ends the recording with `outcome`; the file, and the cycles the queue dropped.
        pub fn finish(self, outcome: String) -> (Result<Finished, RecordingError>, u64) {
            // Blocking here is fine: the insertion is over.
            let _ = self.tx.send(Message::End(outcome));
            drop(self.tx);
            let result = self.thread.join().unwrap_or_else(|_| {
                Err(RecordingError::Flush {
                    path: std::path::PathBuf::new(),
                    message: "the recording thread panicked".into(),
                })
            });
            (result, self.dropped)
        }
    }
}

fn main() -> Result<()> {
    cell::cli::init_logging();
    let cli = Cli::parse();
    let poses = cell::read_pose_file(&cli.hole)?;
    let hole = poses.base_from_hole.pose("base_from_hole")?;
    let config = ControlConfig::load(&cli.control)?;
    // The F/T check `cell calibrate --record` made must have read the wrench as this config
    // does: a sign or frame confirmed for another calibration says nothing of this one.
    let v = &config.virtual_sensor;
    match &poses.ft_check {
        Some(check) if !check.made_with(&v.tip_in_sensor_m, &v.tip_rpy_in_sensor_deg) => bail!(
            "{}: its F/T check was made with tip_in_sensor_m {:?}, tip_rpy_in_sensor_deg {:?}, \
             but {} says {:?}, {:?}: run `cell calibrate --record` with this config",
            cli.hole.display(),
            check.tip_in_sensor_m,
            check.tip_rpy_in_sensor_deg,
            cli.control.display(),
            v.tip_in_sensor_m,
            v.tip_rpy_in_sensor_deg
        ),
        Some(_) => {}
        None => eprintln!(
            "insert: {} records no F/T check: the wrench's sign and frame are unconfirmed \
             (`cell calibrate --record` makes one)",
            cli.hole.display()
        ),
    }
    #[cfg(not(feature = "rerun"))]
    if let Some(path) = &cli.record {
        bail!(
            "--record {}: this `insert` was built without recordings; build it with the `rerun` \
             feature: cargo run --release -p insert --features rerun -- ...",
            path.display()
        );
    }
    let mut frames = None;
    let mut threaded = if cli.no_vision {
        None
    } else {
        let run = cli.run.clone().unwrap_or_default();
        let open = cli.camera.opener(&cli.robot.host)?;
        let engine = Engine::auto();
        let open_estimator = move || Estimator::from_run_with(&run, engine);
        let started = if cli.record.is_some() {
            ThreadedVision::start_tapped(open, open_estimator, cli.rate).map(|(v, rx)| {
                frames = Some(rx);
                v
            })
        } else {
            ThreadedVision::start(open, open_estimator, cli.rate)
        };
        Some(started.with_context(|| "starting the camera and the estimator")?)
    };
    #[cfg(feature = "rerun")]
    let mut recording = match &cli.record {
        Some(path) => {
            let mut recorder =
                recording::Recorder::create("pih_insert", path, cli.viewer.as_deref())
                    .with_context(|| format!("starting the recording {}", path.display()))?;
            let p = hole.translation.vector;
            let axis = hole.rotation * nalgebra::Vector3::z();
            recorder.trial_started(
                record::NAME,
                [p.x, p.y, p.z],
                [axis.x, axis.y, axis.z],
                &format!("insertion toward {}", cli.hole.display()),
            )?;
            Some(
                record::RecordingThread::start(recorder, frames.take())
                    .context("starting the recording thread")?,
            )
        }
        None => None,
    };
    #[cfg(not(feature = "rerun"))]
    let _ = (frames, &cli.viewer);
    let mut blind = NoVision;
    let vision: &mut dyn EstimateSource = match threaded.as_mut() {
        Some(v) => v,
        None => &mut blind,
    };
    let mut robot = cli.robot.connect(&config.virtual_sensor)?;
    // Ctrl-C or SIGTERM stops the arm at once, from the signal's thread; the loop then ends on
    // the program no longer running.
    let _interrupted = cell::cli::stop_on_interrupt(&robot)?;
    #[cfg(feature = "rerun")]
    let mut on_tick = |t: &control::InsertionTick| {
        if let Some(r) = recording.as_mut() {
            r.cycle(t);
        }
    };
    #[cfg(not(feature = "rerun"))]
    let mut on_tick = |_: &control::InsertionTick| {};
    let run = run_insertion_observed(
        &mut robot,
        &config,
        vision,
        &hole,
        cli.timeout_s,
        &mut on_tick,
    );
    #[cfg(feature = "rerun")]
    if let Some(r) = recording {
        let outcome = match &run {
            Ok(run) => format!(
                "{:?} after {:.2} s ({:?})",
                run.phase, run.time_s, run.last_reason
            ),
            Err(e) => format!("stopped: {e}"),
        };
        let (written, dropped) = r.finish(outcome);
        if dropped > 0 {
            eprintln!("insert: the recording fell behind and left out {dropped} control cycles");
        }
        match written {
            Ok(f) => {
                if let Some(why) = &f.viewer_error {
                    eprintln!("insert: the viewer did not get everything: {why}");
                }
                eprintln!(
                    "insert: recording {} (open it with `rerun {}`)",
                    f.path.display(),
                    f.path.display()
                );
            }
            Err(e) => eprintln!("insert: the recording failed: {e}"),
        }
    }
    let run = match run {
        Ok(r) => r,
        Err(e) => {
            cli.robot.emergency_stopl();
            return Err(anyhow::Error::new(e).context("the insertion stopped; the arm was stopped"));
        }
    };
    let mut periods = run.periods_s.clone();
    periods.sort_by(f64::total_cmp);
    let pct = |p: f64| infer::stream::percentile(&periods, p) * 1e3;
    let period_s = config.timing.period_s;
    let (stats, error) = match &threaded {
        Some(v) => {
            let (s, e) = v.stats();
            (Some(s), e)
        }
        None => (None, None),
    };
    let line = serde_json::json!({
        "phase": format!("{:?}", run.phase),
        "last_reason": run.last_reason.map(|r| r.label()),
        "insert_reason": run.insert_reason.map(|r| r.label()),
        "time_s": run.time_s,
        "ticks": run.ticks,
        "visual_ticks": run.visual_ticks,
        "search_ticks": run.search_ticks,
        "fresh_search_ticks": run.fresh_search_ticks,
        "in_threshold_mm": run.in_threshold_mm,
        "estimates": stats.map(|s| s.estimates),
        "estimator_failures": stats.map(|s| s.failures),
        "estimator_mean_latency_ms": stats.map(|s| s.mean_latency_ms),
        "estimator_last_error": error,
        "period_p50_ms": pct(0.5),
        "period_p99_ms": pct(0.99),
        "period_max_ms": pct(1.0),
        "missed_periods": periods.iter().filter(|&&p| p > 1.5 * period_s).count(),
    });
    println!("{line}");
    Ok(())
}
