//! The real-cell workflow against the simulated cell, through the robot's own ports: teach by
//! search, labels against the simulator's truth, faults (protective stop, no depth, a failed
//! write, bad pose files), and the `cell collect` binary killed mid-run and resumed.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use camera::{CameraError, CellCamera, FrameSource};
use cell::collect::{CollectSettings, scene_target};
use cell::{CellError, teach_by_search};
use control::ControlConfig;
use data::{CameraKind, Task};
use frames::{PoseFile, PoseRecord};
use nalgebra::Vector2;
use sim::{CellOptions, CellServer, TrialCase};
use ur::rtde::StreamMode;
use ur::{DashboardClient, UrRobot};

/// TCP noise of the simulated robot in these tests (mm, per axis).
const TCP_NOISE_MM: f64 = 0.02;

fn start_cell(seed: u64) -> CellServer {
    let case = TrialCase::named("8/10").unwrap_or_else(|| panic!("case"));
    CellServer::start(CellOptions {
        tcp_noise_m: TCP_NOISE_MM * 1e-3,
        seed,
        ..CellOptions::ephemeral(case, StreamMode::LockStep)
    })
    .unwrap_or_else(|e| panic!("{e}"))
}

/// The driver on a lock-step cell, without keep-alive packages (each would step the cell in
/// wall time): the cell then steps on the routine's commands alone and every run is the same,
/// whatever the machine's load.
fn robot(cell: &CellServer) -> UrRobot {
    let options = ur::UrOptions {
        keepalive: None,
        ..ur::UrOptions::with_timeout(Duration::from_secs(10))
    };
    UrRobot::connect_with(&cell.addresses().robot(), options).unwrap_or_else(|e| panic!("{e}"))
}

/// The driver on a real-time cell, whose watchdog needs the keep-alive.
fn realtime_robot(cell: &CellServer) -> UrRobot {
    UrRobot::connect(&cell.addresses().robot(), Duration::from_secs(10))
        .unwrap_or_else(|e| panic!("{e}"))
}

fn camera_opener(
    cell: &CellServer,
) -> impl FnOnce() -> Result<Box<dyn FrameSource>, CameraError> + Send + 'static {
    let addr = cell.addresses().camera.to_string();
    move || {
        Ok(Box::new(CellCamera::connect(
            &addr,
            None,
            None,
            Duration::from_secs(10),
        )?) as Box<dyn FrameSource>)
    }
}

/// The real tip in the true hole frame now (mm), as the simulator knows it.
fn true_tip_mm(cell: &CellServer) -> [f64; 3] {
    cell.status()
        .lock()
        .ok()
        .and_then(|s| s.trial)
        .map(|t| t.tip_mm)
        .unwrap_or_else(|| panic!("no trial report"))
}

fn taught(robot: &mut UrRobot) -> PoseFile {
    let config = ControlConfig::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/control/8_10.toml"
    )))
    .unwrap_or_else(|e| panic!("{e}"));
    let report = teach_by_search(robot, &config, 0.03, None).unwrap_or_else(|e| panic!("{e}"));
    // The bore's play, wall to wall, is the hole's diameter minus the peg's (2 mm), less
    // what the peg's tilt in the gripper (up to 5°) takes, plus what each wall touch travels
    // past first contact: the 3 N threshold's compression (0.1 mm at 30 kN/m) and the 5 Hz
    // filter's lag at 2 mm/s (0.06 mm). The centring touched both walls.
    eprintln!("teach: {report:?}");
    for play in report.play_mm {
        assert!((1.0..2.6).contains(&play), "play {play} mm");
    }
    cell::teach::pose_file(&report.base_from_hole, None)
}

/// Collects into `out` from the cell's own camera.
fn collect_from(
    cell: &CellServer,
    robot: &mut UrRobot,
    poses: &PoseFile,
    out: &Path,
    settings: &CollectSettings,
    on_scene: &mut dyn FnMut(&cell::collect::Scene),
) -> Result<cell::CollectSummary, CellError> {
    cell::collect(
        robot,
        camera_opener(cell),
        poses,
        out,
        settings,
        None,
        on_scene,
    )
}

fn settings(n: usize) -> CollectSettings {
    CollectSettings::new(Task::ClassicPih, CameraKind::Stereo, n)
}

#[test]
fn labels_from_the_measured_tcp_match_the_simulators_truth() {
    let cell = start_cell(7);
    let mut robot = robot(&cell);
    let poses = taught(&mut robot);
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let out = dir.path().join("collected");
    let mut errors = Vec::new();
    let summary = collect_from(
        &cell,
        &mut robot,
        &poses,
        &out,
        &settings(12),
        &mut |scene| {
            // The arm still holds the scene: the simulator's truth of this instant.
            let tip = true_tip_mm(&cell);
            let truth = Vector2::new(tip[0], tip[1]);
            let a = f64::from(scene.sample.alpha_deg).to_radians();
            let label = Vector2::new(a.cos(), a.sin()) * f64::from(scene.sample.r_mm);
            errors.push((label - truth).norm());
        },
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((summary.resumed_from, summary.rows), (0, 12));
    let dataset = data::Dataset::open(&out).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(dataset.len(), 12);
    let problems = data::check(&out);
    assert!(problems.is_empty(), "{problems:?}");
    let max = errors.iter().copied().fold(0.0, f64::max);
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    eprintln!(
        "label vs truth over {} scenes: mean {mean:.4} mm, max {max:.4} mm (TCP noise {TCP_NOISE_MM} mm/axis)",
        errors.len()
    );
    // The label error is the teach's centring error plus the averaged TCP noise: a few
    // hundredths of a millimetre, against the 9 mm of the label range.
    assert!(max < 0.1, "label error up to {max} mm");
    // The labels spread over the task's range, as drawn.
    let rs: Vec<f32> = dataset.samples().iter().map(|s| s.r_mm).collect();
    assert!(
        rs.iter().any(|&r| r < 3.0) && rs.iter().any(|&r| r > 6.0),
        "{rs:?}"
    );
}

#[test]
fn collect_completes_on_the_realistic_controller_with_a_camera_that_opens_in_2_s() {
    // A real-time cell: the watchdog of pih's program is enforced (50 ms) and the camera takes
    // 2 s to open, as a RealSense does: the driver's I/O thread keeps the program fed while the caller waits for
    // the camera and writes each scene's PNGs. Before, the only thread that wrote the inputs
    // was the one opening the camera, and the program stopped before the first scene.
    let case = TrialCase::named("8/10").unwrap_or_else(|| panic!("case"));
    let cell = CellServer::start(CellOptions {
        tcp_noise_m: TCP_NOISE_MM * 1e-3,
        seed: 7,
        realistic: true,
        camera_open_ms: 2000,
        ..CellOptions::ephemeral(case, StreamMode::FreeRunning)
    })
    .unwrap_or_else(|e| panic!("{e}"));
    let mut robot = realtime_robot(&cell);
    let poses = taught(&mut robot);
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let out = dir.path().join("collected");
    let started = Instant::now();
    let summary = collect_from(&cell, &mut robot, &poses, &out, &settings(6), &mut |_| {})
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        started.elapsed() >= Duration::from_secs(2),
        "the camera's 2 s"
    );
    assert_eq!(summary.rows, 6);
    assert!(data::check(&out).is_empty());
    let status = cell
        .status()
        .lock()
        .map(|s| s.clone())
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(status.program_running, "{:?}", status.program_stopped_by);
    assert_eq!(status.program_stopped_by, None);
}

#[test]
fn faults_stop_the_arm_and_leave_a_valid_dataset() {
    let cell = start_cell(3);
    let mut robot = robot(&cell);
    let poses = taught(&mut robot);
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));

    // A protective stop once the third scene is committed: the error names it, three rows
    // stay.
    let out = dir.path().join("stopped");
    let mut dashboard = DashboardClient::connect(
        &cell.addresses().dashboard.to_string(),
        Duration::from_secs(5),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let err = collect_from(
        &cell,
        &mut robot,
        &poses,
        &out,
        &settings(6),
        &mut |scene| {
            if scene.index == 2 {
                dashboard
                    .command("pih protective-stop")
                    .unwrap_or_else(|e| panic!("{e}"));
            }
        },
    )
    .expect_err("a protective stop ends the collection");
    assert!(
        matches!(&err, CellError::Robot(m) if m.contains("protective stop")),
        "{err}"
    );
    assert_eq!(data::Dataset::open(&out).map(|d| d.len()).ok(), Some(3));
    // Unlocked, the same call resumes at scene 3.
    dashboard
        .command("unlock protective stop")
        .unwrap_or_else(|e| panic!("{e}"));
    // As a user reruns the command: a new connection (the old one still holds samples
    // stamped with the stop).
    drop(robot);
    let mut robot = self::robot(&cell);
    let done = collect_from(&cell, &mut robot, &poses, &out, &settings(6), &mut |_| {})
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((done.resumed_from, done.rows), (3, 6));

    // Ctrl-C (the interrupt flag) once scene 3 is committed: the arm stops, four rows stay.
    let ctrl_c = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let out_c = dir.path().join("interrupted");
    let flag = ctrl_c.clone();
    let err = cell::collect(
        &mut robot,
        camera_opener(&cell),
        &poses,
        &out_c,
        &settings(8),
        Some(ctrl_c),
        &mut |scene| {
            if scene.index == 3 {
                flag.store(true, std::sync::atomic::Ordering::SeqCst);
            }
        },
    )
    .expect_err("interrupted");
    assert!(matches!(err, CellError::Interrupted), "{err}");
    assert_eq!(data::Dataset::open(&out_c).map(|d| d.len()).ok(), Some(4));
    // The stopped program does not follow: a collection on this link refuses to record
    // scenes the arm never reached.
    let err = collect_from(&cell, &mut robot, &poses, &out_c, &settings(8), &mut |_| {})
        .expect_err("the program is stopped");
    assert!(matches!(err, CellError::NotReached { .. }), "{err}");
    assert_eq!(data::Dataset::open(&out_c).map(|d| d.len()).ok(), Some(4));
    // Rerun as a user would (a new connection restarts the program): it resumes at scene 4.
    drop(robot);
    let mut robot = self::robot(&cell);
    let done = collect_from(&cell, &mut robot, &poses, &out_c, &settings(8), &mut |_| {})
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((done.resumed_from, done.rows), (4, 8));

    // Another seed into the same folder is refused, naming what differs.
    let mut other = settings(6);
    other.seed = 9;
    let err = collect_from(&cell, &mut robot, &poses, &out, &other, &mut |_| {})
        .expect_err("another collection");
    assert!(err.to_string().contains("seed"), "{err}");

    // A folder with content but no collect.toml is refused before anything moves.
    let out = dir.path().join("taken");
    std::fs::create_dir_all(out.join("rgb")).unwrap_or_else(|e| panic!("{e}"));
    let err = collect_from(&cell, &mut robot, &poses, &out, &settings(4), &mut |_| {})
        .expect_err("not a collection");
    assert!(err.to_string().contains("is not a collection"), "{err}");
    // A write that fails at scene 2 (its PNG's path is taken by a folder, as a full disk
    // would fail it): the error names the file, two rows stay.
    let out = dir.path().join("unwritable");
    let blocker = std::sync::Mutex::new(Some(out.join("rgb/scene_00002.png")));
    let err = collect_from(
        &cell,
        &mut robot,
        &poses,
        &out,
        &settings(4),
        &mut |scene| {
            if scene.index == 1
                && let Some(p) = blocker.lock().ok().and_then(|mut b| b.take())
            {
                std::fs::create_dir_all(p).unwrap_or_else(|e| panic!("{e}"));
            }
        },
    )
    .expect_err("the write fails");
    assert!(
        matches!(&err, CellError::Data(_)) && err.to_string().contains("scene_00002"),
        "{err}"
    );
    assert_eq!(data::Dataset::open(&out).map(|d| d.len()).ok(), Some(2));

    // A camera whose depth is empty: refused before the arm moves, nothing collected.
    let out = dir.path().join("no_depth");
    let before = robot_pose(&mut robot);
    let err = cell::collect(
        &mut robot,
        move || {
            Ok(Box::new(CellCamera::connect(
                &fake_camera_without_depth(),
                None,
                None,
                Duration::from_secs(5),
            )?) as Box<dyn FrameSource>)
        },
        &poses,
        &out,
        &settings(4),
        None,
        &mut |_| {},
    )
    .expect_err("no depth");
    assert!(matches!(err, CellError::NoDepth { .. }), "{err}");
    assert!(
        err.to_string().contains("valid depth in only 0.0 %"),
        "{err}"
    );
    let after = robot_pose(&mut robot);
    let moved = (before - after).norm();
    assert!(moved < 1e-4, "the arm moved {:.4} mm", moved * 1e3);
    assert!(!out.join(data::SAMPLES_FILE).exists(), "no dataset yet");
    // With a camera that sees, the same folder collects (a rerun: a new connection restarts
    // the program the fault stopped).
    drop(robot);
    let mut robot = self::robot(&cell);
    let done = collect_from(&cell, &mut robot, &poses, &out, &settings(2), &mut |_| {})
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((done.resumed_from, done.rows), (0, 2));
}

/// The held arm's TCP position, the mean of `POSE_READS` samples: one sample carries the
/// simulator's TCP noise (`TCP_NOISE_MM` an axis), with which two single reads of a still arm
/// lie more than 0.1 mm apart about once in 175 pairs (it failed CI once); the mean's noise is
/// 0.0035 mm an axis.
fn robot_pose(robot: &mut UrRobot) -> nalgebra::Vector3<f64> {
    let mut sum = nalgebra::Vector3::zeros();
    for _ in 0..POSE_READS {
        robot.hold().unwrap_or_else(|e| panic!("{e}"));
        let s = robot.read().unwrap_or_else(|e| panic!("{e}"));
        sum += nalgebra::Vector3::new(s.tcp_pose[0], s.tcp_pose[1], s.tcp_pose[2]);
    }
    sum / POSE_READS as f64
}

/// Samples averaged by [`robot_pose`].
const POSE_READS: usize = 32;

/// A camera port whose frames have no depth (every pixel 0), with intrinsics.
fn fake_camera_without_depth() -> String {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap_or_else(|e| panic!("{e}"));
    let addr = listener
        .local_addr()
        .unwrap_or_else(|e| panic!("{e}"))
        .to_string();
    std::thread::spawn(move || {
        let Ok((stream, _)) = listener.accept() else {
            return;
        };
        let Ok(mut writer) = stream.try_clone() else {
            return;
        };
        let (w, h) = (8usize, 6usize);
        let mut reply = format!(
            "{{\"width\":{w},\"height\":{h},\"depth_scale_m\":0.0001,\"time_s\":0,\"fx\":5,\"fy\":5,\"cx\":4,\"cy\":3}}\n"
        )
        .into_bytes();
        reply.extend(std::iter::repeat_n(128u8, 3 * w * h));
        reply.extend(std::iter::repeat_n(0u8, 2 * w * h));
        for line in BufReader::new(stream).lines() {
            if line.is_err() || writer.write_all(&reply).is_err() {
                return;
            }
        }
    });
    addr
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cell"))
}

/// The robot and camera flags of the cell `cell`.
fn cell_flags(cell: &CellServer) -> Vec<String> {
    cell.addresses().flags()
}

fn rows(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join(data::SAMPLES_FILE))
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

#[test]
fn ctrl_c_during_teach_search_stops_the_program_at_once() {
    // Before, `teach --search` only looked at its Ctrl-C flag between search steps, up to
    // ~25 s later; now the signal's own thread tells the program to stop.
    let cell = start_cell(3);
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let mut child = bin()
        .args(["teach", "--search", "--out"])
        .arg(dir.path().join("cell.toml"))
        .args(&cell_flags(&cell)[..6])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{e}"));
    let running = || {
        cell.status()
            .lock()
            .map(|s| s.program_running)
            .unwrap_or(false)
    };
    let started = Instant::now();
    // Into the search: the program runs and the arm has moved for a while.
    while !(running()
        && cell
            .status()
            .lock()
            .ok()
            .and_then(|s| s.trial)
            .is_some_and(|t| t.time_s > 0.5))
    {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the search never started"
        );
        assert!(
            child.try_wait().ok().flatten().is_none(),
            "teach ended early"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(status.success());
    let sent = Instant::now();
    let sim_time = || {
        cell.status()
            .lock()
            .ok()
            .and_then(|s| s.trial)
            .map_or(0.0, |t| t.time_s)
    };
    let at_kill = sim_time();
    while running() {
        assert!(
            sent.elapsed() < Duration::from_secs(1),
            "the program still runs"
        );
        std::thread::sleep(Duration::from_micros(100));
    }
    let took = sent.elapsed();
    let out = child.wait_with_output().unwrap_or_else(|e| panic!("{e}"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!(
        "SIGINT to program stopped: {:.2} ms",
        took.as_secs_f64() * 1e3
    );
    let why = cell
        .status()
        .lock()
        .ok()
        .and_then(|s| s.program_stopped_by.clone());
    assert!(
        took < Duration::from_millis(10),
        "{took:?} (robot time {at_kill:.3} -> {:.3} s, {why:?}): {stderr}",
        sim_time()
    );
    assert!(!out.status.success(), "{stderr}");
    // A stop the program was told to make: a clean exit, not the watchdog.
    assert_eq!(
        cell.status()
            .lock()
            .ok()
            .and_then(|s| s.program_stopped_by.clone()),
        None
    );
}

#[test]
fn collect_killed_mid_run_resumes_to_exactly_n_valid_rows() {
    let cell = start_cell(11);
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let hole = dir.path().join("cell.toml");
    // Teach through the binary, by search.
    let out = bin()
        .args(["teach", "--search", "--out"])
        .arg(&hole)
        .args([
            "--control",
            concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../configs/control/8_10.toml"
            ),
        ])
        .args(&cell_flags(&cell)[..6])
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("found the hole"));
    cell::read_pose_file(&hole).unwrap_or_else(|e| panic!("{e}"));

    let data_dir = dir.path().join("collected");
    let n = 10;
    let collect = || {
        let mut c = bin();
        c.args([
            "collect",
            "--task",
            "classic_pih",
            "--n",
            &n.to_string(),
            "--out",
        ])
        .arg(&data_dir)
        .arg("--hole")
        .arg(&hole)
        .args(cell_flags(&cell));
        c
    };
    // Killed (SIGKILL: no chance to clean up) once 4 rows are on disk.
    let mut child = collect()
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("{e}"));
    let started = Instant::now();
    while rows(&data_dir) < 4 {
        assert!(started.elapsed() < Duration::from_secs(120), "no progress");
        assert!(
            child.try_wait().ok().flatten().is_none(),
            "collect ended early"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap_or_else(|e| panic!("{e}"));
    let _ = child.wait();
    let first = data::Dataset::open(&data_dir).unwrap_or_else(|e| panic!("{e}"));
    let k = first.len();
    assert!((4..n).contains(&k), "killed after {k} rows");

    // The robot's program stopped with the driver (its watchdog): start it again by running
    // the same command, which resumes at scene k.
    let out = collect().output().unwrap_or_else(|e| panic!("{e}"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains(&format!("{} new", n - k)), "{stderr}");
    let dataset = data::Dataset::open(&data_dir).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(dataset.len(), n);
    let ids: Vec<String> = dataset.samples().iter().map(|s| s.id.clone()).collect();
    let want: Vec<String> = (0..n).map(|i| format!("scene_{i:05}")).collect();
    assert_eq!(ids, want, "nothing lost or duplicated");
    assert_eq!(
        &dataset.samples()[..k],
        first.samples(),
        "the first run's rows are kept"
    );
    let problems = data::check(&data_dir);
    assert!(problems.is_empty(), "{problems:?}");
    // Each row is the scene drawn for its index (measured, so within the robot's tracking).
    for (i, s) in dataset.samples().iter().enumerate() {
        let (_, r, _) = scene_target(0, i, [0.05, 8.95], [0.3, 3.0]);
        assert!(
            (f64::from(s.r_mm) - r).abs() < 0.1,
            "scene {i}: {} vs {r}",
            s.r_mm
        );
    }
    let poses = std::fs::read_to_string(data_dir.join(cell::collect::POSES_FILE))
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(poses.lines().count(), n + 1);

    // Bad pose files and an unreachable robot: clear errors, nothing collected.
    let bad = dir.path().join("bad.toml");
    let mut record = PoseRecord::of(&nalgebra::Isometry3::identity());
    record.translation_m[1] = f64::NAN;
    let text = PoseFile {
        base_from_hole: record,
        tool_from_camera: None,
        ft_check: None,
    }
    .to_toml();
    std::fs::write(&bad, text).unwrap_or_else(|e| panic!("{e}"));
    let skew = dir.path().join("skew.toml");
    let mut record = PoseRecord::of(&nalgebra::Isometry3::identity());
    record.rotation[0][1] = 0.3;
    std::fs::write(
        &skew,
        PoseFile {
            base_from_hole: record,
            tool_from_camera: None,
            ft_check: None,
        }
        .to_toml(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    for (file, says) in [(&bad, "not finite"), (&skew, "not a rotation")] {
        let out = bin()
            .args(["collect", "--task", "classic_pih", "--n", "2", "--out"])
            .arg(dir.path().join("never"))
            .arg("--hole")
            .arg(file)
            .args(cell_flags(&cell))
            .output()
            .unwrap_or_else(|e| panic!("{e}"));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success());
        assert!(
            stderr.contains(says) && stderr.contains(&file.display().to_string()),
            "{stderr}"
        );
    }
    let closed = TcpListener::bind("127.0.0.1:0").unwrap_or_else(|e| panic!("{e}"));
    let port = closed
        .local_addr()
        .unwrap_or_else(|e| panic!("{e}"))
        .port()
        .to_string();
    drop(closed);
    let out = bin()
        .args(["collect", "--task", "classic_pih", "--n", "2", "--out"])
        .arg(dir.path().join("never"))
        .arg("--hole")
        .arg(&hole)
        .args(["--camera-port", "1", "--dashboard-port", &port])
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains(&format!("no robot dashboard at 127.0.0.1:{port}")),
        "{stderr}"
    );
    assert!(!dir.path().join("never").exists());
}

/// The mount check on a frame of the peg 15 mm above the hole, with the cell's camera mounted
/// `hand_eye_error_mm` off the nominal mount.
fn mount_check(hand_eye_error_mm: f32) -> cell::MountCheck {
    let case = TrialCase::named("8/10").unwrap_or_else(|| panic!("case"));
    let cell = CellServer::start(CellOptions {
        seed: 5,
        camera: sim::CameraSettings {
            hand_eye_error_mm,
            ..sim::CameraSettings::default()
        },
        ..CellOptions::ephemeral(case, StreamMode::LockStep)
    })
    .unwrap_or_else(|e| panic!("{e}"));
    let mut robot = robot(&cell);
    let poses = taught(&mut robot);
    let hole = poses
        .base_from_hole
        .pose("hole")
        .unwrap_or_else(|e| panic!("{e}"));
    let above = hole * nalgebra::Translation3::new(0.0, 0.0, -0.015);
    let mut mover = cell::Mover::new(&mut robot, control::SafetyLimits::default(), 0.002, None)
        .unwrap_or_else(|e| panic!("{e}"));
    mover
        .move_to(&above, &cell::Settle::default())
        .unwrap_or_else(|e| panic!("{e}"));
    let mut camera = CellCamera::connect(
        &cell.addresses().camera.to_string(),
        None,
        None,
        Duration::from_secs(5),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let frame = camera.frame().unwrap_or_else(|e| panic!("{e}"));
    let intrinsics = camera.intrinsics().unwrap_or_else(|| panic!("intrinsics"));
    let synth = data::SynthConfig::for_task(Task::ClassicPih, CameraKind::Stereo);
    let nominal = synth.nominal_hand_eye();
    let tool = mover.state().world_from_tip;
    cell::check_mount(&frame, &intrinsics, &nominal, &hole, &tool, 0.004)
        .unwrap_or_else(|| panic!("behind the camera"))
}

#[test]
fn the_mount_check_passes_the_nominal_mount_and_catches_a_wrong_one() {
    let good = mount_check(0.0);
    eprintln!("nominal mount: {good:?}");
    assert!(good.passed(), "{good:?}");
    let bad = mount_check(15.0);
    eprintln!("mount 15 mm off: {bad:?}");
    assert!(!bad.passed(), "{bad:?}");
}

#[test]
fn a_robot_whose_tcp_or_mode_differs_from_what_pih_needs_is_refused_before_it_moves() {
    let case = TrialCase::named("8/10").unwrap_or_else(|| panic!("case"));
    let config = ControlConfig::default().virtual_sensor;
    // The pendant's TCP 20 mm short of the config's tip.
    let mut tool = control::ur::tool_setup_of(&config);
    tool.tcp_offset[0] -= 0.02;
    let cell = CellServer::start(CellOptions {
        tool: Some(tool),
        ..CellOptions::ephemeral(case.clone(), StreamMode::LockStep)
    })
    .unwrap_or_else(|e| panic!("{e}"));
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let teach = |cell: &CellServer| {
        bin()
            .args(["teach", "--search", "--out"])
            .arg(dir.path().join("cell.toml"))
            .args(&cell_flags(cell)[..6])
            .output()
            .unwrap_or_else(|e| panic!("{e}"))
    };
    let out = teach(&cell);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    let t = config.tip_in_sensor_m;
    for want in [
        "TCP position".to_owned(),
        format!(
            "[{:.1}, {:.1}, {:.1}] mm",
            t[0] * 1e3 - 20.0,
            t[1] * 1e3,
            t[2] * 1e3
        ),
        format!(
            "[{:.1}, {:.1}, {:.1}] mm",
            t[0] * 1e3,
            t[1] * 1e3,
            t[2] * 1e3
        ),
    ] {
        assert!(err.contains(&want), "{err} lacks {want}");
    }
    // Refused before a move: the arm never left its start, no pose file written.
    let moved = cell
        .status()
        .lock()
        .ok()
        .and_then(|s| s.trial)
        .map_or(0.0, |t| t.time_s);
    assert!(!dir.path().join("cell.toml").exists());
    assert!(
        cell.status().lock().is_ok_and(|s| !s.program_running),
        "the program was told to stop"
    );
    eprintln!("refused after {moved:.3} s of robot time");
    // A pendant left in local control: named, with what to do.
    let local = CellServer::start(CellOptions {
        remote_control: false,
        ..CellOptions::ephemeral(case, StreamMode::LockStep)
    })
    .unwrap_or_else(|e| panic!("{e}"));
    let out = teach(&local);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("local control") && err.contains("Remote Control"),
        "{err}"
    );
}

/// A robot that records every target it is sent, for checking the path a routine takes.
struct Recording<'a> {
    inner: &'a mut UrRobot,
    targets: Vec<nalgebra::Isometry3<f64>>,
}

impl control::Robot for Recording<'_> {
    type Error = ur::RobotError;
    fn read(&mut self) -> Result<control::RobotState, Self::Error> {
        control::Robot::read(self.inner)
    }
    fn servo(&mut self, command: &control::SafeCommand) -> Result<(), Self::Error> {
        self.targets.push(*command.world_from_tip());
        control::Robot::servo(self.inner, command)
    }
    fn hold(&mut self) -> Result<(), Self::Error> {
        control::Robot::hold(self.inner)
    }
    fn stop(&mut self) -> Result<(), Self::Error> {
        control::Robot::stop(self.inner)
    }
}

#[test]
fn collect_moves_sideways_only_at_the_clearance_height() {
    // Before, `collect` went from scene to scene in a straight line 0.3-3 mm above the part at
    // 30 mm/s: sideways at the part's height.
    let cell = start_cell(11);
    let mut robot = robot(&cell);
    let poses = taught(&mut robot);
    let hole = poses
        .base_from_hole
        .pose("base_from_hole")
        .unwrap_or_else(|e| panic!("{e}"));
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let out = dir.path().join("collected");
    let mut recording = Recording {
        inner: &mut robot,
        targets: Vec::new(),
    };
    let s = settings(4);
    cell::collect(
        &mut recording,
        camera_opener(&cell),
        &poses,
        &out,
        &s,
        None,
        &mut |_| {},
    )
    .unwrap_or_else(|e| panic!("{e}"));
    // Every commanded step that moves sideways (in the hole frame's x-y) happens at or above
    // the clearance height; near the part the tip only goes straight up or down.
    let in_hole: Vec<nalgebra::Vector3<f64>> = recording
        .targets
        .iter()
        .map(|t| (hole.inverse() * t).translation.vector)
        .collect();
    let mut sideways = 0;
    for w in in_hole.windows(2) {
        // Sideways travel is 60 µm a period at 30 mm/s; what the guard's approach to a
        // waypoint leaves (under 1 µm) is not.
        let lateral = (w[1].xy() - w[0].xy()).norm();
        if lateral > 1e-5 {
            sideways += 1;
            let height_mm = -w[1].z.max(w[0].z) * 1e3;
            assert!(
                height_mm >= s.clearance_mm - 0.05,
                "moved {:.4} mm sideways {height_mm:.3} mm above the part",
                lateral * 1e3
            );
        }
    }
    assert!(
        sideways > 100,
        "{sideways} sideways steps: the scenes were not visited"
    );
    assert_eq!(rows(&out), 4);
}

#[test]
fn calibrate_confirms_the_ft_sign_and_records_it_and_refuses_a_flipped_sensor() {
    let cell = start_cell(5);
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let path = dir.path().join("cell.toml");
    {
        let mut robot = robot(&cell);
        let poses = taught(&mut robot);
        cell::write_pose_file(&path, &poses, "test").unwrap_or_else(|e| panic!("{e}"));
    }
    let calibrate = || {
        bin()
            .args(["calibrate", "--hole"])
            .arg(&path)
            .args(["--task", "classic_pih", "--record"])
            .args(cell_flags(&cell))
            .output()
            .unwrap_or_else(|e| panic!("{e}"))
    };
    let out = calibrate();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("F/T check passed"), "{err}");
    let file = cell::read_pose_file(&path).unwrap_or_else(|e| panic!("{e}"));
    let check = file
        .ft_check
        .unwrap_or_else(|| panic!("no F/T check recorded"));
    assert!(check.axial_n > 4.0 && check.alignment > 0.9, "{check:?}");
    // The taught surface is where the push met the part, within the tool calibration error.
    assert!(check.surface_mm.abs() < 1.0, "{check:?}");
    // A sensor with the opposite sign convention: refused, named, nothing recorded.
    cell.status()
        .lock()
        .unwrap_or_else(|e| panic!("{e}"))
        .ft_flipped = true;
    std::fs::remove_file(&path).unwrap_or_else(|e| panic!("{e}"));
    cell::write_pose_file(
        &path,
        &PoseFile {
            ft_check: None,
            ..file
        },
        "test",
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let out = calibrate();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("sign convention"), "{err}");
    let after = cell::read_pose_file(&path).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(after.ft_check, None);
}
