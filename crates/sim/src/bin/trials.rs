//! `cargo run --release -p sim --bin trials`: closed-loop insertion trials of a thesis case
//! in the simulated cell, over RTDE, with vision (synthetic wrist camera → estimator) and
//! without (virtual friction only); prints the Table 6.6-style rows.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use control::ControlConfig;
use infer::{Engine, Estimator};
use sim::trials::{TrialResult, TrialSettings, TrialSummary, run_trials_observed};
use sim::{CameraArgs, TrialCase};
use ur::rtde::StreamMode;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum VisionArg {
    /// Vision on and off, one set each.
    Both,
    /// Vision only.
    On,
    /// Virtual friction only.
    Off,
}

#[derive(Parser, Debug)]
#[command(
    name = "trials",
    version,
    about = "Closed-loop insertion trials in the simulated cell"
)]
struct Cli {
    /// Thesis case: 8/10, 16/20, 4.5/6 or medical_tube.
    #[arg(long, default_value = "8/10")]
    case: String,
    /// Trials per set.
    #[arg(long, default_value_t = 100)]
    trials: usize,
    /// Which sets to run.
    #[arg(long, value_enum, default_value_t = VisionArg::Both)]
    vision: VisionArg,
    /// The trained run for the camera (default: the case's, `runs/trial_classic_pih` for 8/10,
    /// `runs/trial_16_20`, `runs/trial_4_5_6`, `runs/trial_medical_pipe`).
    #[arg(long)]
    run: Option<PathBuf>,
    /// First trial seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The controller config (default: the case's, `configs/control/<case>.toml`). Its
    /// `insertion.in_threshold_mm`, when set, overrides the run's threshold.
    #[arg(long)]
    control: Option<PathBuf>,
    /// Skip the no-vision set on the with-vision (wider) radial error range, the baseline a
    /// vision row is compared with.
    #[arg(long)]
    no_wide_off: bool,
    /// The simulated camera (shift it away from the model's training camera).
    #[command(flatten)]
    camera: CameraArgs,
    /// Run in real time (free-running cell at 500 Hz) and report the loop's timing, instead
    /// of lock-step.
    #[arg(long)]
    real_time: bool,
    /// The idealised cell of before (no watchdog, no reach limit, a laboratory F/T sensor)
    /// instead of the controller as UR documents it with a UR5e's F/T sensor.
    #[arg(long)]
    idealised: bool,
    /// Write the record (the command, commit, CPU, controller config and camera model with
    /// their hashes) with every trial and the summaries as JSON here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Record every trial for the Rerun viewer to this `.rrd` file: the TCP path, the hole,
    /// the wrench, phase and gate per control cycle on the robot clock, each camera frame
    /// with its estimate against the simulator's truth (needs the `rerun` feature:
    /// `cargo run --release -p sim --features rerun --bin trials -- ...`).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Stream the recording to a running Rerun viewer as well (with --record; default
    /// address `rerun+http://127.0.0.1:9876/proxy`).
    #[arg(long, requires = "record", num_args = 0..=1, default_missing_value = "rerun+http://127.0.0.1:9876/proxy")]
    viewer: Option<String>,
}

/// Where the trials go besides their results: a Rerun recording (feature `rerun`), or nowhere.
#[cfg(feature = "rerun")]
type Observer = Option<sim::record::TrialRecording>;
#[cfg(not(feature = "rerun"))]
type Observer = Option<NoRecording>;

/// No recording: this build has no `rerun` feature ([`observer`] refuses `--record`).
#[cfg(not(feature = "rerun"))]
enum NoRecording {}

#[cfg(not(feature = "rerun"))]
impl sim::trials::TrialObserver for NoRecording {}

#[cfg(feature = "rerun")]
fn observer(cli: &Cli) -> Result<Observer> {
    let Some(path) = &cli.record else {
        return Ok(None);
    };
    let recorder = recording::Recorder::create("pih_trials", path, cli.viewer.as_deref())
        .with_context(|| format!("starting the recording {}", path.display()))?;
    Ok(Some(sim::record::TrialRecording::new(recorder, None)))
}

#[cfg(not(feature = "rerun"))]
fn observer(cli: &Cli) -> Result<Observer> {
    match &cli.record {
        Some(path) => anyhow::bail!(
            "--record {}: this `trials` was built without recordings; build it with the \
             `rerun` feature: cargo run --release -p sim --features rerun --bin trials -- ...",
            path.display()
        ),
        None => Ok(None),
    }
}

/// Prints each trial's result, and hands everything to the recording when there is one.
struct Progress<'a> {
    name: String,
    vision: bool,
    recording: &'a mut Observer,
}

impl sim::trials::TrialObserver for Progress<'_> {
    fn trial_started(&mut self, seed: u64, vision: bool, hole: &nalgebra::Isometry3<f64>) {
        if let Some(r) = self.recording.as_mut() {
            sim::trials::TrialObserver::trial_started(r, seed, vision, hole);
        }
    }

    fn tick(
        &mut self,
        seed: u64,
        tick: &control::InsertionTick,
        truth: &dyn Fn() -> Option<sim::trials::TickTruth>,
    ) {
        if let Some(r) = self.recording.as_mut() {
            sim::trials::TrialObserver::tick(r, seed, tick, truth);
        }
    }

    fn frame(&mut self, seed: u64, frame: &sim::trials::CapturedFrame<'_>) {
        if let Some(r) = self.recording.as_mut() {
            sim::trials::TrialObserver::frame(r, seed, frame);
        }
    }

    fn trial_finished(&mut self, t: &TrialResult) {
        if let Some(r) = self.recording.as_mut() {
            sim::trials::TrialObserver::trial_finished(r, t);
        }
        eprintln!(
            "trials: {} {} seed {}: {} in {:.2} s, peak {:.1} N, error {:.2} mm, start {:?}, {} estimates ({} failed, fresh on {:.0} % of the search)",
            self.name,
            if self.vision { "vision" } else { "no vision" },
            t.seed,
            if t.success { "inserted" } else { "FAILED" },
            t.time_s,
            t.peak_force_n,
            t.radial_error_mm,
            t.insert_trigger,
            t.estimates,
            t.estimator_failures,
            100.0 * t.fresh_search_fraction
        )
    }
}

/// What a trials JSON file records beside the trials: enough to rerun it and to know what ran.
#[derive(serde::Serialize)]
struct Record<'a> {
    /// The command line.
    command: String,
    /// `git rev-parse --short HEAD` of the working directory, `-dirty` when it has changes.
    commit: String,
    /// The CPU's model name, logical CPUs and AMX / AVX-512 / AVX2.
    cpu: String,
    /// `realistic` (UR's controller, a UR5e's F/T sensor) or `idealised`.
    controller: &'static str,
    /// The controller config and the SHA-256 of its bytes.
    control_config: String,
    control_config_sha256: String,
    /// The camera model's run and the SHA-256 of its `run.json` (which names its weights and
    /// preprocessing hashes), when vision ran.
    camera_run: Option<String>,
    camera_run_manifest_sha256: Option<String>,
    /// The SHA-256 of the camera model's weights (`model.bpk`), when vision ran.
    camera_run_model_sha256: Option<String>,
    summaries: &'a [sim::trials::TrialSummary],
}

fn sha256_of(path: &std::path::Path) -> Result<String> {
    use sha2::Digest;
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(format!("{:x}", sha2::Sha256::digest(&bytes)))
}

/// The observer of one set of trials: `wide` is the with-vision radial error range.
fn progress<'a>(
    case: &TrialCase,
    wide: bool,
    vision: bool,
    recording: &'a mut Observer,
) -> Progress<'a> {
    #[cfg(feature = "rerun")]
    if let Some(r) = recording.as_mut() {
        r.set(match (vision, wide) {
            (true, _) => "vision",
            (false, false) => "no_vision",
            (false, true) => "no_vision_wide",
        });
    }
    Progress {
        name: case.task(wide).name,
        vision,
        recording,
    }
}

fn row(s: &TrialSummary) -> String {
    let vision = if s.vision {
        format!(
            "on ({}; gate {} / fell in {}; fresh {:.0} %; {} failed frames)",
            s.camera,
            s.gate_inserts,
            s.fell_in_inserts,
            100.0 * s.mean_fresh_search_fraction,
            s.estimator_failures
        )
    } else {
        format!("off (fell in {})", s.fell_in_inserts)
    };
    format!(
        "| {} | {} | {:.1}–{:.1} mm | {} | {}/{} = {:.0} % [{:.0}, {:.0}] | {:.2} s | {:.1} N (max {:.1}) |",
        s.case,
        vision,
        s.radial_error_mm.0,
        s.radial_error_mm.1,
        s.n,
        s.successes,
        s.n,
        100.0 * s.successes as f64 / s.n.max(1) as f64,
        100.0 * s.wilson_95.0,
        100.0 * s.wilson_95.1,
        s.mean_time_s,
        s.mean_peak_force_n,
        s.max_peak_force_n
    )
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    let case = TrialCase::parse(&cli.case).map_err(anyhow::Error::msg)?;
    let control = cli
        .control
        .clone()
        .unwrap_or_else(|| PathBuf::from(TrialCase::control_file(&cli.case)));
    let config = ControlConfig::load(&control)
        .with_context(|| format!("loading the controller config of case {}", cli.case))?;
    let camera = cli.camera.settings();
    let mut settings = TrialSettings {
        n: cli.trials,
        first_seed: cli.seed,
        wide_range: false,
        mode: if cli.real_time {
            StreamMode::FreeRunning
        } else {
            StreamMode::LockStep
        },
        camera,
        realistic: !cli.idealised,
    };
    let mut recording = observer(&cli)?;
    let mut summaries = Vec::new();
    if matches!(cli.vision, VisionArg::Both | VisionArg::Off) {
        summaries.push(run_trials_observed(
            &case,
            &config,
            &settings,
            None,
            &mut progress(&case, false, false, &mut recording),
        )?);
        if !cli.no_wide_off {
            settings.wide_range = true;
            summaries.push(run_trials_observed(
                &case,
                &config,
                &settings,
                None,
                &mut progress(&case, true, false, &mut recording),
            )?);
            settings.wide_range = false;
        }
    }
    if matches!(cli.vision, VisionArg::Both | VisionArg::On) {
        let run = cli
            .run
            .clone()
            .unwrap_or_else(|| PathBuf::from(TrialCase::default_run(&cli.case)));
        let mut estimator = Estimator::from_run_with(&run, Engine::auto())
            .with_context(|| format!("loading the camera's model from {}", run.display()))?;
        eprintln!(
            "trials: camera model {} ({:?}), in/out threshold {} mm ({})",
            run.display(),
            estimator.engine(),
            config
                .insertion
                .in_threshold_mm
                .unwrap_or(f64::from(estimator.manifest().in_threshold_mm)),
            if config.insertion.in_threshold_mm.is_some() {
                "from the control config"
            } else {
                "from the run"
            }
        );
        #[cfg(feature = "rerun")]
        if let Some(r) = recording.as_mut() {
            r.set_preprocess(Some(estimator.manifest().preprocess.clone()));
        }
        summaries.push(run_trials_observed(
            &case,
            &config,
            &settings,
            Some(&mut estimator),
            &mut progress(&case, true, true, &mut recording),
        )?);
    }
    println!(
        "| case | vision | radial error | trials | success [Wilson 95 %] | mean time to insert | mean peak force |"
    );
    println!("|---|---|---|---|---|---|---|");
    for s in &summaries {
        println!("{}", row(s));
        let t = s.loop_timing;
        eprintln!(
            "trials: {} (vision {}) took {:.0} s of wall time; loop period p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms, {} of {} cycles missed",
            s.case, s.vision, s.wall_s, t.p50_ms, t.p99_ms, t.max_ms, t.missed, t.cycles
        );
        if let Some(v) = s.vision_errors {
            eprintln!(
                "trials: {} estimates against the simulator's truth: angle MAE {:.1}° (best \
                 constant {:.1}°), radius MAE {:.2} mm (median {:.2} mm) over {} frames",
                s.case,
                v.angle_mae_deg,
                v.constant_angle_mae_deg,
                v.radius_mae_mm,
                v.constant_radius_mae_mm,
                v.frames
            );
        }
    }
    if let Some(out) = &cli.out {
        let provenance = cpu::Provenance::now(&std::env::args().collect::<Vec<_>>().join(" "));
        let vision_run = matches!(cli.vision, VisionArg::Both | VisionArg::On).then(|| {
            cli.run
                .clone()
                .unwrap_or_else(|| PathBuf::from(TrialCase::default_run(&cli.case)))
        });
        let record = Record {
            command: provenance.command,
            commit: provenance.commit,
            cpu: provenance.cpu,
            controller: if cli.idealised {
                "idealised"
            } else {
                "realistic"
            },
            control_config: control.display().to_string(),
            control_config_sha256: sha256_of(&control)?,
            camera_run_manifest_sha256: vision_run
                .as_ref()
                .map(|r| sha256_of(&r.join(rundir::MANIFEST_FILE)))
                .transpose()?,
            camera_run_model_sha256: vision_run
                .as_ref()
                .map(|r| sha256_of(&r.join(rundir::MODEL_FILE)))
                .transpose()?,
            camera_run: vision_run.map(|r| r.display().to_string()),
            summaries: &summaries,
        };
        let json = serde_json::to_vec_pretty(&record)?;
        data::write_atomic(out, &json)?;
    }
    #[cfg(feature = "rerun")]
    if let Some(r) = recording {
        let finished = r.finish().context("writing the recording")?;
        if let Some(why) = &finished.viewer_error {
            eprintln!("trials: the viewer did not get everything: {why}");
        }
        let path = finished.path;
        eprintln!(
            "trials: recording {} (open it with `rerun {}`)",
            path.display(),
            path.display()
        );
    }
    Ok(())
}
