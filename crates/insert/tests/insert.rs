#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The vision thread beside the control loop, and the `insert` binary against a free-running
//! simulated cell (real time, as a robot), with the hole from a pose file.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use camera::{FrameSource, SyntheticCamera};
use control::EstimateSource;
use data::{CameraKind, PreprocessSpec, RoiSpec, SynthConfig, Task};
use frames::{PoseFile, PoseRecord};
use infer::{Engine, Estimator};
use insert::ThreadedVision;
use model::{Backend, ModelConfig, Variant};
use sim::{CellOptions, CellServer, SimTask, TrialCase};
use ur::rtde::StreamMode;

/// An untrained tiny late-fusion run for the 8/10 task (the plumbing, not the accuracy).
fn tiny_run(dir: &Path) -> std::path::PathBuf {
    let run = dir.join("run");
    let model = ModelConfig::new(Variant::Late)
        .with_width(0.125)
        .with_input_size(32);
    let preprocess = PreprocessSpec {
        input_size: 32,
        roi: RoiSpec {
            x_frac: 0.5,
            y_frac: 0.5,
            size_frac: 0.4,
            size_mm: None,
        },
        ..PreprocessSpec::default()
    };
    rundir::write_untrained(&run, &model, &preprocess, Task::ClassicPih).unwrap();
    run
}

/// A free-running 8/10 mm cell (trial seed 4) and, in `dir`, the pose file of the hole as
/// taught on an earlier part: this trial's part sits 1.5-3.5 mm off it.
fn cell_and_hole(dir: &Path) -> (CellServer, std::path::PathBuf) {
    let case = TrialCase::named("8/10").unwrap();
    let cell = CellServer::start(CellOptions {
        seed: 4,
        ..CellOptions::ephemeral(case, StreamMode::FreeRunning)
    })
    .unwrap();
    let hole = dir.join("cell.toml");
    std::fs::write(
        &hole,
        PoseFile {
            base_from_hole: PoseRecord::of(&SimTask::world_from_presumed_hole()),
            tool_from_camera: None,
            ft_check: None,
        }
        .to_toml(),
    )
    .unwrap();
    (cell, hole)
}

const CONTROL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../configs/control/8_10.toml"
);

#[test]
fn estimates_arrive_from_the_thread_stamped_with_the_robots_clock() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let mut config = SynthConfig::for_task(Task::ClassicPih, CameraKind::Stereo);
    config.width = 64;
    config.height = 48;
    let mut vision = ThreadedVision::start(
        move || Ok(Box::new(SyntheticCamera::new(config, None, None)?) as Box<dyn FrameSource>),
        move || Estimator::from_run_with(&run, Engine::Burn(Backend::Flex)),
        50.0,
    )
    .unwrap();
    // 1.0 mm: 8/10's R_hole - R_peg, from the run's manifest.
    assert_eq!(vision.in_threshold_mm(), Some(1.0));
    // A robot clock running at 10x wall time: each estimate carries the robot time at which
    // its frame was asked for, never a time from the future.
    let started = Instant::now();
    let mut stamps = Vec::new();
    // Until five distinct estimates (not a fixed time: a loaded CI machine is slower).
    while stamps.len() < 5 {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "five estimates did not come in 120 s: {stamps:?}"
        );
        let now = 10.0 * started.elapsed().as_secs_f64();
        if let Some(e) = vision.latest(now) {
            assert!(e.stamp_s <= now && e.r_mm.is_finite(), "{e:?} at {now}");
            if stamps.last() != Some(&e.stamp_s) {
                stamps.push(e.stamp_s);
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let (stats, error) = vision.stats();
    assert_eq!((stats.failures, error), (0, None));
    assert!(stats.estimates >= 5, "{stats:?}");
    assert!(
        stamps.len() >= 5 && stamps.windows(2).all(|w| w[0] < w[1]),
        "{stamps:?}"
    );
    drop(vision); // joins the thread
    // A camera that cannot open fails the start, naming it.
    let err = ThreadedVision::start(
        || {
            Ok(Box::new(camera::CellCamera::connect(
                "127.0.0.1:1",
                None,
                None,
                Duration::from_secs(1),
            )?) as Box<dyn FrameSource>)
        },
        || Err(infer::InferError::NoDepth),
        30.0,
    )
    .err()
    .expect("no camera");
    assert!(err.to_string().contains("127.0.0.1:1"), "{err}");
}

#[test]
fn insert_runs_one_insertion_toward_the_pose_files_hole() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let (cell, hole) = cell_and_hole(dir.path());
    let control = CONTROL;
    let out = Command::new(env!("CARGO_BIN_EXE_insert"))
        .arg("--hole")
        .arg(&hole)
        .arg("--run")
        .arg(&run)
        .args(["--control", control])
        .args(cell.addresses().flags())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let line: serde_json::Value =
        serde_json::from_slice(out.stdout.trim_ascii()).unwrap_or_else(|e| panic!("{e}: {stderr}"));
    eprintln!("insert: {line}");
    assert_eq!(line["in_threshold_mm"], 1.0, "the run's threshold");
    let phase = line["phase"].as_str().unwrap();
    assert!(["Done", "Failed"].contains(&phase), "{line}");
    // The simulator's truth: the tip went toward the hole — at least halfway from the trial's
    // initial radial error to the axis, down at the part's surface or in the bore (z into the
    // part) — and is in the bore when insert says it is done.
    let trial = cell.status().lock().unwrap().trial.unwrap();
    let (after, start_mm) = (trial.tip_mm, trial.radial_error_m * 1e3);
    let lateral = after[0].hypot(after[1]);
    eprintln!(
        "tip at {after:?} mm ({lateral:.2} mm off the axis; started {start_mm:.2} mm off), \
         inserted {}",
        trial.inserted
    );
    assert!(
        lateral < 0.5 * start_mm && after[2] > -1.0,
        "tip at {after:?} mm, started {start_mm:.2} mm off the axis: not toward the hole"
    );
    assert_eq!(phase == "Done", trial.inserted, "{line}");
    // The robot went for the pose file's hole: the search ran in contact there, with the
    // camera thread's estimates fresh on most of its ticks.
    let (search, fresh) = (
        line["search_ticks"].as_u64().unwrap(),
        line["fresh_search_ticks"].as_u64().unwrap(),
    );
    if search > 0 {
        assert!(fresh * 2 > search, "{line}");
    }
    // A missing pose file is named.
    let out = Command::new(env!("CARGO_BIN_EXE_insert"))
        .args([
            "--hole",
            "/nonexistent/cell.toml",
            "--no-vision",
            "--control",
            control,
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/cell.toml"));
}

#[test]
fn sigint_during_insert_stops_the_program_at_once() {
    // Before, `insert` had no Ctrl-C handler: the arm stopped only when the watchdog noticed
    // the dead process. Now the signal's own thread tells the program to stop.
    let dir = tempfile::tempdir().unwrap();
    let (cell, hole) = cell_and_hole(dir.path());
    let mut child = Command::new(env!("CARGO_BIN_EXE_insert"))
        .arg("--hole")
        .arg(&hole)
        .args(["--no-vision", "--control", CONTROL])
        .args(&cell.addresses().flags()[..8])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let running = || {
        cell.status()
            .lock()
            .map(|s| s.program_running)
            .unwrap_or(false)
    };
    let started = Instant::now();
    // Half a second into the insertion (the bias takes 0.2 s).
    let mut since = None;
    loop {
        assert!(started.elapsed() < Duration::from_secs(30), "never started");
        assert!(child.try_wait().unwrap().is_none(), "insert ended early");
        if running() {
            let at = *since.get_or_insert_with(Instant::now);
            if at.elapsed() > Duration::from_millis(500) {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(
        Command::new("kill")
            .args(["-INT", &child.id().to_string()])
            .status()
            .unwrap()
            .success()
    );
    let sent = Instant::now();
    while running() {
        assert!(sent.elapsed() < Duration::from_secs(1), "still running");
        std::thread::sleep(Duration::from_micros(100));
    }
    let took = sent.elapsed();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!(
        "SIGINT to program stopped: {:.2} ms",
        took.as_secs_f64() * 1e3
    );
    assert!(took < Duration::from_millis(10), "{took:?}");
    assert!(!out.status.success());
    assert!(stderr.contains("stopped on request"), "{stderr}");
}

/// `insert --record` (feature `rerun`): the insertion's every control cycle and the camera
/// frames of the vision thread, recorded on a thread of their own, read back with the SDK's
/// decoder.
#[cfg(feature = "rerun")]
#[test]
fn insert_records_its_cycles_and_camera_frames() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let (cell, hole) = cell_and_hole(dir.path());
    let rrd = dir.path().join("insert.rrd");
    let out = Command::new(env!("CARGO_BIN_EXE_insert"))
        .arg("--hole")
        .arg(&hole)
        .arg("--run")
        .arg(&run)
        .args(["--control", CONTROL])
        .args(cell.addresses().flags())
        .arg("--record")
        .arg(&rrd)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let line: serde_json::Value = serde_json::from_slice(out.stdout.trim_ascii()).unwrap();
    let c = recording::read(&rrd).unwrap();
    assert_eq!(c.application.as_deref(), Some("pih_insert"));
    // Every cycle, unless the recording fell behind (then insert says how many it left out).
    let ticks = line["ticks"].as_u64().unwrap() as usize;
    let left_out = stderr
        .lines()
        .find_map(|l| l.split("left out ").nth(1))
        .and_then(|r| r.split_whitespace().next())
        .map_or(0, |n| n.parse::<usize>().unwrap());
    assert_eq!(
        c.rows("trial/insert/world/tcp") + left_out,
        ticks,
        "{stderr}"
    );
    assert!(ticks > 100, "{ticks}");
    // Frames from the vision thread, each with the network's window; no simulator truth.
    let frames = c.rows("trial/insert/camera/rgb");
    assert!(frames > 5, "{frames} frames");
    assert_eq!(c.rows("trial/insert/camera/rgb/window"), frames);
    assert_eq!(c.under("trial/insert/truth").count(), 0);
    assert!(c.rows("trial/insert/estimate/r_mm") > 0);
}
