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
    //! `insert --record`: the insertion's cycles and camera frames as a Rerun recording.

    use std::sync::mpsc::Receiver;

    use insert::TappedFrame;
    use recording::{CameraFrame, Colour, Depth, Polar, Recorder, RecordingError, Rect, Tick};

    /// The recording of one insertion: its cycles, and the frames the vision thread tapped.
    pub struct InsertRecording {
        pub recorder: Recorder,
        pub frames: Option<Receiver<TappedFrame>>,
        pub error: Option<RecordingError>,
    }

    /// The trial's name in the recording.
    pub const NAME: &str = "insert";

    impl InsertRecording {
        fn keep(&mut self, r: Result<(), RecordingError>) {
            if let Err(e) = r {
                self.error.get_or_insert(e);
            }
        }

        /// Logs a cycle, and the frames that arrived since the last one.
        pub fn tick(&mut self, t: &control::InsertionTick) {
            let r = self.recorder.tick(NAME, &Tick::of_control(t, None, None));
            self.keep(r);
            let tapped: Vec<TappedFrame> = self
                .frames
                .as_ref()
                .map(|rx| rx.try_iter().collect())
                .unwrap_or_default();
            for f in tapped {
                let frame = &f.frame;
                let row = CameraFrame {
                    capture_s: f.stamp_s,
                    colour: Colour {
                        width: frame.width,
                        height: frame.height,
                        rgb: &frame.rgb,
                    },
                    depth: frame.depth.as_deref().map(|raw| Depth {
                        width: frame.width,
                        height: frame.height,
                        raw,
                        scale_m: frame.depth_scale_m,
                    }),
                    window: Some(Rect {
                        x: f.window.x0,
                        y: f.window.y0,
                        width: f.window.width,
                        height: f.window.height,
                    }),
                    estimate: f.estimate.map(|e| {
                        (
                            Polar {
                                alpha_deg: f64::from(e.alpha_deg),
                                r_mm: f64::from(e.r_mm),
                            },
                            f64::from(e.confidence),
                        )
                    }),
                    truth: None,
                };
                let r = self.recorder.camera_frame(NAME, &row);
                self.keep(r);
            }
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
            Some(record::InsertRecording {
                recorder,
                frames: frames.take(),
                error: None,
            })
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
            r.tick(t);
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
    if let Some(mut r) = recording {
        let outcome = match &run {
            Ok(run) => format!(
                "{:?} after {:.2} s ({:?})",
                run.phase, run.time_s, run.last_reason
            ),
            Err(e) => format!("stopped: {e}"),
        };
        let finished = r.recorder.trial_finished(record::NAME, &outcome);
        let written = match (r.error.take(), finished) {
            (Some(e), _) | (None, Err(e)) => Err(e),
            (None, Ok(())) => r.recorder.finish(),
        };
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
