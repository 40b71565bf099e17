//! The whole simulated cell on loopback: RTDE, dashboard, script ports and a wrist camera
//! port around one [`SimCell`] stepped by its own thread.
//!
//! Stepping: [`StreamMode::FreeRunning`] steps every 2 ms of wall time (the real robot's
//! clock); [`StreamMode::LockStep`] steps once per input package the RTDE server receives
//! ([`ur::rtde::StateTable::inputs_received`]) and publishes one data package per step, so
//! trials run faster than real time. With no input for 50 ms, a lock-step cell republishes its state
//! (a heartbeat, without stepping) so a newly connected driver gets its first sample.
//!
//! The camera port (sim-only, newline protocol): `frame\n` answers one JSON header line
//! `{"width","height","depth_scale_m","time_s","fx","fy","cx","cy"}` followed by `3·w·h` RGB bytes and `w·h`
//! little-endian u16 depth values: the data crate's synthetic cell rendering the simulated
//! robot's state — the tool (which carries the camera) and the real peg tip, with its tilt,
//! calibration error, bend and contact — through the hand-eye transform. Each trial draws one
//! scene ([`data::SyntheticCell::trial_camera`]: part, light, materials, background, mount
//! error, hand-eye error) and keeps it; frames differ by the pose, sensor noise and exposure
//! flicker only. The camera never sees the label.

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use data::{Background, CameraKind, PegState, SynthConfig, SyntheticCell, Task, TrialCamera};

use super::{
    CellState, CellStatus, DashboardServer, PROTECTIVE_STOP_FORCE_N, PortError, ScriptServer,
    SimCell, TrialCase, TrialReport,
};
use crate::FtSensorModel;
use control::ControlConfig;
use control::ur::{pose_from_vector, pose_to_vector};
use ur::rtde::MessageLevel;
use ur::rtde::{
    FieldRegistry, RtdeServer, ServerOptions, SharedState, StreamMode, Value, fieldbus_inputs,
};
use ur::{Registers, RobotAddress, ServoMode, ServoProgram, ToolSetup};

/// Settings of a simulated cell.
#[derive(Debug, Clone)]
pub struct CellOptions {
    /// Host to bind (loopback).
    pub host: String,
    /// RTDE port (30004 on a robot; 0 picks a free one).
    pub rtde_port: u16,
    /// Dashboard port (29999).
    pub dashboard_port: u16,
    /// Secondary script port (30002).
    pub script_port: u16,
    /// Real-time script port (30003).
    pub realtime_port: u16,
    /// Wrist camera port (sim-only).
    pub camera_port: u16,
    /// Free-running (real time) or lock-step (as fast as the driver goes).
    pub mode: StreamMode,
    /// The thesis case simulated.
    pub case: TrialCase,
    /// Controller settings the simulated task uses (period, insertion depth).
    pub config: ControlConfig,
    /// The wrist camera.
    pub camera: CameraSettings,
    /// Standard deviation of the noise on the reported `actual_TCP_pose` position, per axis
    /// (m; 0: exact). A UR5e's is of the order of 0.01 mm.
    pub tcp_noise_m: f64,
    /// The trial the cell starts with (its seed draws the hole's error, the tool's
    /// calibration error and the camera's scene; `pih trial` changes it).
    pub seed: u64,
    /// The controller as UR documents it (the default): when the cell runs in real time
    /// ([`StreamMode::FreeRunning`]) the uploaded program's `rtde_set_watchdog` is enforced
    /// in wall time — no input package for 50 ms and the program stops, its status bits and
    /// `runtime_state` say so, its running register keeps its last value. A lock-step cell
    /// has no real-time clock (its robot waits for the driver's next package), so no
    /// watchdog applies there. `false`: the idealised cell of before, with no watchdog.
    pub realistic: bool,
    /// A fieldbus adapter or URCap holds the input registers 0–23: an RTDE client asking for
    /// them is answered `IN_USE`, as on a cell with a PLC.
    pub fieldbus: bool,
    /// The wrist camera answers its first frame request on each connection this late (ms), as
    /// a RealSense takes seconds to open its streams.
    pub camera_open_ms: u64,
    /// The pendant is in remote control (the default): programs sent to the script ports
    /// run. `false`: local control, as a pendant left in local mode — the dashboard's `is in
    /// remote control` answers `false` and uploaded programs are ignored.
    pub remote_control: bool,
    /// The TCP and payload set on the simulated pendant (`tcp_offset`, `payload`,
    /// `payload_cog`); `None`: the ones that match `config`'s `[virtual_sensor]`, as an
    /// integrator would set them. An uploaded program's `set_tcp` / `set_payload` change them.
    pub tool: Option<ToolSetup>,
    /// The F/T sensor reports the tool's wrench on the world (the opposite of UR's and pih's
    /// convention, as some external sensors and a mis-set driver do): what `cell calibrate`'s
    /// F/T check must catch.
    pub ft_flipped: bool,
}

/// The simulated wrist camera: the case's task and sizes seen through these settings, which a
/// trial can shift away from those the model trained on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraSettings {
    /// Depth camera model (the quick-start models train on stereo).
    pub camera: CameraKind,
    /// Background behind the part.
    pub background: Background,
    /// Hand-eye error: the camera sits this far off its nominal mount (mm), in a random
    /// direction drawn per trial.
    pub hand_eye_error_mm: f32,
    /// Hand-eye error: and turned by this angle about a random axis (degrees).
    pub hand_eye_error_deg: f32,
    /// Range of the key light's intensity (the training default is `[0.8, 1.3]`).
    pub light_intensity: [f32; 2],
    /// Every trial sees the scene (part, materials, light, background, mount) of this trial
    /// seed, as one physical cell does, instead of a scene of its own (`None`).
    pub scene_of: Option<u64>,
}

impl Default for CameraSettings {
    /// The camera the trial models train with: stereo, flat background, no hand-eye error,
    /// the generator's lighting.
    fn default() -> Self {
        let d = SynthConfig::default();
        Self {
            camera: CameraKind::Stereo,
            background: Background::Flat,
            hand_eye_error_mm: 0.0,
            hand_eye_error_deg: 0.0,
            light_intensity: d.light_intensity,
            scene_of: None,
        }
    }
}

/// The command-line flags of [`CameraSettings`], shared by `sim-cell` and `trials`.
#[derive(Debug, Clone, clap::Args)]
pub struct CameraArgs {
    /// Depth camera of the simulated cell (the trial models train on stereo).
    #[arg(long = "camera", value_enum, default_value_t = CameraKind::Stereo)]
    pub camera_kind: CameraKind,
    /// Background behind the part (the trial models train on flat).
    #[arg(long, value_enum, default_value_t = Background::Flat)]
    pub background: Background,
    /// Hand-eye error of the camera mount: offset (mm) in a random direction per trial.
    #[arg(long, default_value_t = 0.0)]
    pub hand_eye_mm: f32,
    /// Hand-eye error: rotation (degrees) about a random axis per trial.
    #[arg(long, default_value_t = 0.0)]
    pub hand_eye_deg: f32,
    /// Key-light intensity range `LOW,HIGH` (training: 0.8,1.3).
    #[arg(long, value_parser = parse_range)]
    pub light: Option<[f32; 2]>,
    /// Every trial sees the scene of this trial seed (one physical cell: the part, light and
    /// mount a dataset was collected with), instead of a scene of its own.
    #[arg(long)]
    pub scene_of: Option<u64>,
}

/// `LOW,HIGH`: two finite numbers, `LOW <= HIGH`.
fn parse_range(text: &str) -> Result<[f32; 2], String> {
    let bad = || format!("expected LOW,HIGH (two numbers, LOW <= HIGH), got `{text}`");
    let (lo, hi) = text.split_once(',').ok_or_else(bad)?;
    let (lo, hi): (f32, f32) = (
        lo.trim().parse().map_err(|_| bad())?,
        hi.trim().parse().map_err(|_| bad())?,
    );
    if lo.is_finite() && hi.is_finite() && lo <= hi {
        Ok([lo, hi])
    } else {
        Err(bad())
    }
}

impl CameraArgs {
    /// The settings these flags ask for.
    pub fn settings(&self) -> CameraSettings {
        let mut s = CameraSettings {
            camera: self.camera_kind,
            background: self.background,
            hand_eye_error_mm: self.hand_eye_mm,
            hand_eye_error_deg: self.hand_eye_deg,
            scene_of: self.scene_of,
            ..CameraSettings::default()
        };
        if let Some(light) = self.light {
            s.light_intensity = light;
        }
        s
    }
}

impl CameraSettings {
    /// What differs from the nominal camera, e.g. `lidar, hand-eye 2 mm 2°`; `nominal` if
    /// nothing does.
    pub fn describe(&self) -> String {
        let d = Self::default();
        let mut parts = Vec::new();
        if self.camera != d.camera {
            parts.push(format!("{}", self.camera));
        }
        if self.background != d.background {
            parts.push(format!("{} background", self.background));
        }
        if self.hand_eye_error_mm > 0.0 || self.hand_eye_error_deg > 0.0 {
            parts.push(format!(
                "hand-eye {} mm {}°",
                self.hand_eye_error_mm, self.hand_eye_error_deg
            ));
        }
        if self.light_intensity != d.light_intensity {
            parts.push(format!(
                "light {}–{}",
                self.light_intensity[0], self.light_intensity[1]
            ));
        }
        if let Some(seed) = self.scene_of {
            parts.push(format!("the scene of trial {seed}"));
        }
        if parts.is_empty() {
            "nominal".into()
        } else {
            parts.join(", ")
        }
    }
}

impl CellOptions {
    /// A cell on the robot's standard ports at `host`.
    pub fn standard(host: &str, case: TrialCase) -> Self {
        Self {
            host: host.to_owned(),
            rtde_port: 30004,
            dashboard_port: 29999,
            script_port: 30002,
            realtime_port: 30003,
            camera_port: 30010,
            mode: StreamMode::FreeRunning,
            case,
            config: ControlConfig::default(),
            camera: CameraSettings::default(),
            tcp_noise_m: 0.0,
            seed: 0,
            realistic: true,
            fieldbus: false,
            camera_open_ms: 0,
            remote_control: true,
            tool: None,
            ft_flipped: false,
        }
    }

    /// The same with every port 0 (tests, in-process trials).
    pub fn ephemeral(case: TrialCase, mode: StreamMode) -> Self {
        Self {
            rtde_port: 0,
            dashboard_port: 0,
            script_port: 0,
            realtime_port: 0,
            camera_port: 0,
            mode,
            ..Self::standard("127.0.0.1", case)
        }
    }
}

/// Where a running cell listens.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CellAddresses {
    /// RTDE.
    pub rtde: SocketAddr,
    /// Dashboard.
    pub dashboard: SocketAddr,
    /// Secondary script port.
    pub script: SocketAddr,
    /// Real-time script port.
    pub realtime: SocketAddr,
    /// Wrist camera.
    pub camera: SocketAddr,
}

impl CellAddresses {
    /// The command-line flags that point `cell`, `insert` and the trials at this cell, as
    /// `sim-cell` spells them: `--rtde-port`, `--dashboard-port`, `--script-port`,
    /// `--realtime-port`, then `--camera-port`, each followed by its port.
    pub fn flags(&self) -> Vec<String> {
        [
            ("--rtde-port", self.rtde.port()),
            ("--dashboard-port", self.dashboard.port()),
            ("--script-port", self.script.port()),
            ("--realtime-port", self.realtime.port()),
            ("--camera-port", self.camera.port()),
        ]
        .iter()
        .flat_map(|(k, v)| [(*k).to_owned(), v.to_string()])
        .collect()
    }

    /// Where the `ur` driver reaches this cell's robot (its RTDE and script ports).
    pub fn robot(&self) -> RobotAddress {
        RobotAddress {
            host: self.rtde.ip().to_string(),
            rtde_port: self.rtde.port(),
            script_port: self.script.port(),
        }
    }
}

/// A running simulated cell. Dropping it stops the simulator thread.
#[derive(Debug)]
pub struct CellServer {
    addresses: CellAddresses,
    status: CellStatus,
    stop: Arc<AtomicBool>,
    sim_thread: Option<JoinHandle<()>>,
    _rtde: Arc<RtdeServer>,
    _dashboard: DashboardServer,
    _script: ScriptServer,
    _realtime: ScriptServer,
}

/// What the camera thread needs of the simulator: the robot's state, not the label.
#[derive(Debug, Clone, Copy, Default)]
struct CameraView {
    /// `None` before the first step.
    state: Option<PegState>,
    /// The trial (its seed draws the trial's scene).
    seed: u64,
    time_s: f64,
    frame: u64,
}

impl CellServer {
    /// Starts the cell: binds every port and the simulator thread.
    pub fn start(options: CellOptions) -> Result<Self, PortError> {
        let host = options.host.clone();
        let io = |what: &'static str, source: std::io::Error| PortError::Io {
            what,
            addr: host.clone(),
            source,
        };
        let at = |port: u16| format!("{host}:{port}");
        let rtde = RtdeServer::bind_with(
            at(options.rtde_port),
            FieldRegistry::ur_e_series(),
            ServerOptions {
                mode: options.mode,
                reserved_inputs: if options.fieldbus {
                    fieldbus_inputs()
                } else {
                    Vec::new()
                },
                ..ServerOptions::default()
            },
        )
        .map_err(|e| PortError::Io {
            what: "cannot start RTDE on",
            addr: at(options.rtde_port),
            source: std::io::Error::other(e.to_string()),
        })?;
        let rtde = Arc::new(rtde);
        let status: CellStatus = Arc::new(Mutex::new(CellState {
            remote_control: options.remote_control,
            ft_flipped: options.ft_flipped,
            tool: options
                .tool
                .unwrap_or_else(|| control::ur::tool_setup_of(&options.config.virtual_sensor)),
            ..CellState::default()
        }));
        let dashboard = DashboardServer::bind(&at(options.dashboard_port), status.clone())?;
        let script = ScriptServer::bind(&at(options.script_port), status.clone())?;
        let realtime = ScriptServer::bind(&at(options.realtime_port), status.clone())?;
        let view = Arc::new(Mutex::new(CameraView::default()));
        let synth = camera_config(&options.case, &options.camera);
        let cell_camera = SyntheticCell::new(synth).map_err(|e| PortError::Io {
            what: "cannot build the camera of",
            addr: at(options.camera_port),
            source: std::io::Error::other(e.to_string()),
        })?;
        let camera_view = view.clone();
        let scene_of = options.camera.scene_of;
        let open = Duration::from_millis(options.camera_open_ms);
        let camera_addr = super::spawn_server(&at(options.camera_port), "cell-camera", move |s| {
            serve_camera(s, &camera_view, &cell_camera, scene_of, open)
        })?;
        let addresses = CellAddresses {
            rtde: rtde.local_addr(),
            dashboard: dashboard.local_addr(),
            script: script.local_addr(),
            realtime: realtime.local_addr(),
            camera: camera_addr,
        };
        let stop = Arc::new(AtomicBool::new(false));
        let sim_thread = {
            let (rtde, status, stop, view) = (rtde.clone(), status.clone(), stop.clone(), view);
            std::thread::Builder::new()
                .name("cell-sim".into())
                .spawn(move || simulate(&options, &rtde, &status, &stop, &view))
                .map_err(|e| io("cannot start the simulator of", e))?
        };
        Ok(Self {
            addresses,
            status,
            stop,
            sim_thread: Some(sim_thread),
            _rtde: rtde,
            _dashboard: dashboard,
            _script: script,
            _realtime: realtime,
        })
    }

    /// Where the cell listens.
    pub fn addresses(&self) -> &CellAddresses {
        &self.addresses
    }

    /// The shared robot state (mode, program, trial).
    pub fn status(&self) -> &CellStatus {
        &self.status
    }
}

impl Drop for CellServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.sim_thread.take() {
            let _ = t.join();
        }
    }
}

/// The synthetic-cell camera for a case: its task and sizes, through `settings`.
fn camera_config(case: &TrialCase, settings: &CameraSettings) -> SynthConfig {
    let task = match case.camera_task {
        "medical_pipe" => Task::MedicalPipe,
        "electric_wire" => Task::ElectricWire,
        _ => Task::ClassicPih,
    };
    let mut cfg = SynthConfig::for_task(task, settings.camera);
    if task == Task::ClassicPih {
        cfg.peg_diameter_mm = case.camera_sizes_mm.0;
        cfg.hole_diameter_mm = case.camera_sizes_mm.1;
    }
    cfg.background = settings.background;
    cfg.hand_eye_error_mm = settings.hand_eye_error_mm;
    cfg.hand_eye_error_deg = settings.hand_eye_error_deg;
    cfg.light_intensity = settings.light_intensity;
    cfg
}

/// The seed of a trial's scene: apart from the seed stream of its errors.
fn scene_seed(trial_seed: u64) -> u64 {
    trial_seed ^ 0x5ce0_e5ee_d000_0000
}

fn serve_camera(
    stream: TcpStream,
    view: &Mutex<CameraView>,
    camera: &SyntheticCell,
    scene_of: Option<u64>,
    open: Duration,
) {
    let Ok(mut writer) = stream.try_clone() else {
        return;
    };
    let mut trial: Option<(u64, TrialCamera)> = None;
    let intrinsics = camera.meta().intrinsics;
    let mut opened = open.is_zero();
    for line in BufReader::new(stream).lines() {
        let Ok(line) = line else { return };
        if !opened {
            std::thread::sleep(open);
            opened = true;
        }
        if line.trim() != "frame" {
            let _ = writeln!(writer, "{{\"error\":\"unknown request\"}}");
            continue;
        }
        let v = view.lock().map(|v| *v).unwrap_or_default();
        let Some(state) = v.state else {
            let _ = writeln!(writer, "{{\"error\":\"no robot state yet\"}}");
            continue;
        };
        if trial.as_ref().is_none_or(|(seed, _)| *seed != v.seed) {
            let scene = scene_of.unwrap_or(v.seed);
            trial = Some((v.seed, camera.trial_camera(scene_seed(scene))));
        }
        let Some((_, trial_camera)) = trial.as_ref() else {
            return;
        };
        let frame = trial_camera.render(&state, v.frame);
        let header = format!(
            "{{\"width\":{},\"height\":{},\"depth_scale_m\":{},\"time_s\":{},\"fx\":{},\"fy\":{},\"cx\":{},\"cy\":{}}}\n",
            frame.width,
            frame.height,
            frame.depth_scale_m,
            v.time_s,
            intrinsics.fx,
            intrinsics.fy,
            intrinsics.cx,
            intrinsics.cy
        );
        let depth: Vec<u8> = frame
            .depth
            .unwrap_or_default()
            .iter()
            .flat_map(|d| d.to_le_bytes())
            .collect();
        if writer.write_all(header.as_bytes()).is_err()
            || writer.write_all(&frame.rgb).is_err()
            || writer.write_all(&depth).is_err()
        {
            return;
        }
    }
}

fn set(table: &SharedState, values: &[(&str, Value)]) {
    if let Ok(mut t) = table.lock() {
        for (name, value) in values {
            let _ = t.set(name, *value);
        }
    }
}

/// Robot-mode and status values a running UR e-Series reports.
const ROBOT_MODE_RUNNING: i32 = 7;
const SAFETY_MODE_NORMAL: i32 = 1;
const SAFETY_MODE_PROTECTIVE_STOP: i32 = 3;
const RUNTIME_PLAYING: u32 = 2;
const RUNTIME_STOPPED: u32 = 1;

fn simulate(
    options: &CellOptions,
    rtde: &RtdeServer,
    status: &CellStatus,
    stop: &AtomicBool,
    view: &Mutex<CameraView>,
) {
    let table = rtde.state();
    let (case, config) = (&options.case, &options.config);
    let mut vision = false;
    let mut seed = options.seed;
    // The realistic cell's F/T sensor errs as a UR5e's does; the idealised one as before.
    let task_of = |vision: bool| {
        let task = case.task(vision);
        if options.realistic {
            task
        } else {
            task.with_sensor(FtSensorModel::IDEALISED)
        }
    };
    let mut cell = SimCell::new(&task_of(vision), config, seed);
    let mut last_seq = table.lock().map(|t| t.inputs_received()).unwrap_or(0);
    let period = Duration::from_secs_f64(config.timing.period_s);
    let mut next = Instant::now();
    let mut last_publish = Instant::now();
    let mut frame = 0u64;
    let radial_error = |c: &SimCell| c.errors().peg_from_hole_m.norm();
    let mut noise = TcpNoise::new(options.tcp_noise_m);
    let mut stopped_trial = false;
    // (input packages seen, when the count last changed, the program was running then).
    let mut watchdog = (last_seq, Instant::now(), false);
    let mut servo: Option<ServoProgram> = None;
    let mut registers = Registers::default();
    // The stop reason last sent to the RTDE clients as a text message.
    let mut said: Option<String> = None;
    while !stop.load(Ordering::SeqCst) {
        // A new trial?
        let request = status.lock().ok().and_then(|mut s| s.trial_request.take());
        if let Some((s, v)) = request {
            (seed, vision) = (s, v);
            cell = SimCell::new(&task_of(vision), config, seed);
            stopped_trial = false;
        }
        // The program's register table (the default one while no servo program is loaded),
        // copied only when another program is loaded: this loop polls every 20 µs.
        let running_now = match status.lock() {
            Ok(s) => {
                let key = |p: &ServoProgram| (p.registers.offset(), p.session);
                if s.servo.as_ref().map(key) != servo.as_ref().map(key) {
                    servo = s.servo.clone();
                    registers = servo
                        .as_ref()
                        .map_or_else(Registers::default, |p| p.registers.clone());
                }
                s.program_running
            }
            Err(_) => false,
        };
        // Wait for the step trigger.
        let (mode, target, heartbeat, seq) = {
            let t = match table.lock() {
                Ok(t) => t,
                Err(_) => return,
            };
            let target = registers
                .target_inputs()
                .each_ref()
                .map(|name| t.get_f64(name).unwrap_or(0.0));
            (
                ServoMode::from_register(t.get_i32(registers.mode_input()).unwrap_or(0)),
                target,
                t.get_i32(registers.heartbeat_input()).unwrap_or(0),
                t.inputs_received(),
            )
        };
        // The RTDE watchdog of the running program, in wall time as on a controller.
        if seq != watchdog.0 || (running_now && !watchdog.2) {
            watchdog.0 = seq;
            watchdog.1 = Instant::now();
        }
        watchdog.2 = running_now;
        if options.realistic
            && options.mode == StreamMode::FreeRunning
            && running_now
            && let Some(program) = &servo
            && watchdog.1.elapsed().as_secs_f64() > program.watchdog_period_s()
            && let Ok(mut s) = status.lock()
        {
            s.program_running = false;
            s.program_stopped_by = Some(format!(
                "RTDE input watchdog: no input package for {:.0} ms (the program allows {:.0} ms)",
                watchdog.1.elapsed().as_secs_f64() * 1e3,
                program.watchdog_period_s() * 1e3
            ));
            watchdog.2 = false;
        }
        let step = match options.mode {
            StreamMode::FreeRunning => {
                let now = Instant::now();
                if now < next {
                    std::thread::sleep(next - now);
                }
                next += period;
                true
            }
            StreamMode::LockStep => {
                if seq != last_seq || request.is_some() {
                    last_seq = seq;
                    true
                } else {
                    if last_publish.elapsed() > Duration::from_millis(50) {
                        let snap = Snapshot::take(status, rtde, &mut said);
                        publish(&table, &cell, &snap, seed, &registers, &mut noise);
                        rtde.publish();
                        last_publish = Instant::now();
                    }
                    std::thread::sleep(Duration::from_micros(20));
                    false
                }
            }
        };
        if !step {
            continue;
        }
        let running = status.lock().map(|s| s.program_running).unwrap_or(false);
        if running && let Some(program) = &servo {
            // pih's program, one cycle: its session while it runs and the heartbeat echoed;
            // a stop exits cleanly (the session register back to 0).
            let exits = mode == ServoMode::Stop;
            if exits && let Ok(mut s) = status.lock() {
                s.program_running = false;
            }
            set(
                &table,
                &[
                    (
                        registers.running_output(),
                        Value::Int32(if exits { 0 } else { program.session }),
                    ),
                    (registers.heartbeat_output(), Value::Int32(heartbeat)),
                ],
            );
        }
        let mut target = (running && servo.is_some() && mode == ServoMode::Servo)
            .then(|| pose_from_vector(&target));
        // servoj(get_inverse_kin(target)) on a pose the arm cannot reach: the controller
        // raises a runtime exception and the program stops; the arm stays where it was.
        if options.realistic
            && let Some(t) = target
            && let Ok(mut s) = status.lock()
            && let Err(why) = ur5e_reach(&t, &s.tool)
        {
            s.program_running = false;
            s.program_stopped_by = Some(format!(
                "runtime exception: get_inverse_kin() has no solution for p[{:.4}, {:.4}, {:.4}, ...]: {why}",
                t.translation.x, t.translation.y, t.translation.z
            ));
            target = None;
        }
        cell.step(target.as_ref());
        if let Ok(mut v) = view.lock() {
            frame += 1;
            *v = CameraView {
                state: Some(cell.peg_state()),
                seed,
                time_s: cell.time_s(),
                frame,
            };
        }
        if let Ok(mut s) = status.lock() {
            let tip = cell.peg_state().hole_from_tip.translation.vector * 1e3;
            s.trial = Some(TrialReport {
                seed,
                inserted: cell.inserted(),
                time_s: cell.time_s(),
                max_force_n: cell.max_force_n(),
                radial_error_m: radial_error(&cell),
                tip_mm: [tip.x, tip.y, tip.z],
            });
            if cell.max_force_n() > PROTECTIVE_STOP_FORCE_N && !stopped_trial {
                // Latched once per trial, as a robot's stop is until it is unlocked.
                s.protective_stop = true;
                s.program_running = false;
                s.program_stopped_by = Some(format!(
                    "protective stop: contact force over {PROTECTIVE_STOP_FORCE_N} N"
                ));
                stopped_trial = true;
            }
        }
        let snap = Snapshot::take(status, rtde, &mut said);
        publish(&table, &cell, &snap, seed, &registers, &mut noise);
        if options.mode == StreamMode::LockStep {
            rtde.publish();
        }
        last_publish = Instant::now();
    }
}

/// Gaussian noise on the reported TCP position (seeded: a cell's runs repeat).
struct TcpNoise {
    sigma_m: f64,
    rng: rand_chacha::ChaCha8Rng,
}

impl TcpNoise {
    fn new(sigma_m: f64) -> Self {
        use rand::SeedableRng;
        Self {
            sigma_m: if sigma_m.is_finite() {
                sigma_m.max(0.0)
            } else {
                0.0
            },
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(0x7c9_0153),
        }
    }

    fn apply(&mut self, pose: &mut [f64; 6]) {
        if self.sigma_m > 0.0 {
            use rand_distr::Distribution;
            let normal = rand_distr::StandardNormal;
            for v in pose.iter_mut().take(3) {
                let n: f64 = normal.sample(&mut self.rng);
                *v += self.sigma_m * n;
            }
        }
    }
}

/// What the outputs report of the controller's state, read once per package.
struct Snapshot {
    running: bool,
    protective: bool,
    tool: ToolSetup,
    ft_flipped: bool,
}

impl Snapshot {
    /// Reads the state; a stop reason not yet told (`said`) is sent to the RTDE clients as a
    /// text message first, so that it arrives before the package that shows the stop (a
    /// controller shows why on the pendant; pih logs RTDE's text messages).
    fn take(status: &CellStatus, rtde: &RtdeServer, said: &mut Option<String>) -> Self {
        let Ok(s) = status.lock() else {
            return Self {
                running: false,
                protective: false,
                tool: ToolSetup::default(),
                ft_flipped: false,
            };
        };
        if s.program_stopped_by != *said {
            said.clone_from(&s.program_stopped_by);
            if let Some(reason) = said.as_deref() {
                rtde.send_text(MessageLevel::Error, &format!("program stopped: {reason}"));
            }
        }
        Self {
            running: s.program_running,
            protective: s.protective_stop,
            tool: s.tool,
            ft_flipped: s.ft_flipped,
        }
    }
}

/// UR5e link lengths (UR's published DH parameters, m): shoulder height `d1`, upper arm `a2`,
/// forearm `a3`, wrist offsets `d4`, `d6`.
const UR5E_D1: f64 = 0.1625;
const UR5E_A2: f64 = 0.425;
const UR5E_A3: f64 = 0.3922;
const UR5E_D4: f64 = 0.1333;
const UR5E_D6: f64 = 0.0996;

/// Whether a UR5e can reach the TCP pose `world_from_tcp` with the tool `tool`, by the two
/// conditions under which UR's analytic inverse kinematics has no solution: the wrist centre
/// (the flange less `d6` along its axis) nearer the base axis than the shoulder offset `d4`,
/// or farther from the shoulder than the stretched arm `a2 + a3` (plus `d4` across). An
/// envelope, not the full solver: joints are not modelled (a UR5e's are ±360°, the elbow's
/// range is what the reach bounds).
fn ur5e_reach(world_from_tcp: &nalgebra::Isometry3<f64>, tool: &ToolSetup) -> Result<(), String> {
    let flange = world_from_tcp * pose_from_vector(&tool.tcp_offset).inverse();
    let axis = flange.rotation * nalgebra::Vector3::z();
    let wrist = flange.translation.vector - axis * UR5E_D6;
    let radial = wrist.x.hypot(wrist.y);
    if radial < UR5E_D4 {
        return Err(format!(
            "the wrist centre is {:.0} mm from the base axis, inside the shoulder offset of {:.0} mm",
            radial * 1e3,
            UR5E_D4 * 1e3
        ));
    }
    let planar = (radial * radial - UR5E_D4 * UR5E_D4).sqrt();
    let reach = planar.hypot(wrist.z - UR5E_D1);
    if reach > UR5E_A2 + UR5E_A3 {
        return Err(format!(
            "the wrist centre is {:.0} mm from the shoulder, beyond the arm's {:.0} mm",
            reach * 1e3,
            (UR5E_A2 + UR5E_A3) * 1e3
        ));
    }
    Ok(())
}

/// UR's `actual_TCP_force` from the raw reading, as the controller computes it from its own
/// tool setup: the flange-frame wrench less the set payload's weight (gravity −z in the base
/// frame), turned into the base frame, its torque taken about the TCP.
fn tcp_force(
    world_from_tcp: &nalgebra::Isometry3<f64>,
    raw: &control::Wrench,
    tool: &ToolSetup,
) -> [nalgebra::Vector3<f64>; 2] {
    use nalgebra::Vector3;
    let world_from_flange = world_from_tcp * pose_from_vector(&tool.tcp_offset).inverse();
    let r = world_from_flange.rotation;
    let weight = r.inverse_transform_vector(&Vector3::new(0.0, 0.0, -9.81)) * tool.payload_kg;
    let cog = Vector3::from(tool.payload_cog_m);
    let force = r * (raw.force_n - weight);
    let torque_flange = r * (raw.torque_nm - cog.cross(&weight));
    let lever = world_from_tcp.translation.vector - world_from_flange.translation.vector;
    [force, torque_flange - lever.cross(&force)]
}

/// Writes the robot's outputs for the current state.
fn publish(
    table: &SharedState,
    cell: &SimCell,
    snap: &Snapshot,
    seed: u64,
    registers: &Registers,
    noise: &mut TcpNoise,
) {
    let (running, protective, tool) = (snap.running, snap.protective, snap.tool);
    set(
        table,
        &[
            ("tcp_offset", Value::Vector6d(tool.tcp_offset)),
            ("payload", Value::Double(tool.payload_kg)),
            ("payload_cog", Value::Vector3d(tool.payload_cog_m)),
        ],
    );
    // UR's safety_status_bits: bit 0 normal, bit 2 protective stop.
    let safety = if protective { 1 << 2 } else { 1 };
    let Some(reading) = cell.last().copied() else {
        set(
            table,
            &[
                (registers.trial_output(), Value::Int32(seed as i32)),
                ("safety_status_bits", Value::Uint32(safety)),
                (
                    "robot_status_bits",
                    Value::Uint32(1 | (u32::from(running) << 1)),
                ),
                (
                    "runtime_state",
                    Value::Uint32(if running {
                        RUNTIME_PLAYING
                    } else {
                        RUNTIME_STOPPED
                    }),
                ),
            ],
        );
        return;
    };
    let exact = pose_to_vector(&reading.world_from_tip);
    let mut pose = exact;
    noise.apply(&mut pose);
    let sensed = if snap.ft_flipped {
        control::Wrench::from_array(reading.wrench_sensor.to_array().map(|v| -v))
    } else {
        reading.wrench_sensor
    };
    let raw = sensed.to_array();
    let [f, t] = tcp_force(&reading.world_from_tip, &sensed, &tool);
    set(
        table,
        &[
            ("timestamp", Value::Double(reading.time_s)),
            ("actual_TCP_pose", Value::Vector6d(pose)),
            ("target_TCP_pose", Value::Vector6d(exact)),
            ("ft_raw_wrench", Value::Vector6d(raw)),
            (
                "actual_TCP_force",
                Value::Vector6d([f.x, f.y, f.z, t.x, t.y, t.z]),
            ),
            ("robot_mode", Value::Int32(ROBOT_MODE_RUNNING)),
            (
                "safety_mode",
                Value::Int32(if protective {
                    SAFETY_MODE_PROTECTIVE_STOP
                } else {
                    SAFETY_MODE_NORMAL
                }),
            ),
            ("safety_status_bits", Value::Uint32(safety)),
            (
                "robot_status_bits",
                Value::Uint32(1 | (u32::from(running) << 1)),
            ),
            (
                "runtime_state",
                Value::Uint32(if running {
                    RUNTIME_PLAYING
                } else {
                    RUNTIME_STOPPED
                }),
            ),
            ("speed_scaling", Value::Double(1.0)),
            (registers.trial_output(), Value::Int32(seed as i32)),
        ],
    );
}

#[cfg(test)]
mod cli_tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        camera: CameraArgs,
    }

    #[test]
    fn camera_flags_parse_into_settings() {
        let cli = Cli::try_parse_from([
            "x",
            "--camera",
            "lidar",
            "--background",
            "cluttered",
            "--hand-eye-mm",
            "2",
            "--hand-eye-deg",
            "1.5",
            "--light",
            "0.4,0.7",
        ])
        .unwrap_or_else(|e| panic!("{e}"));
        let s = cli.camera.settings();
        assert_eq!(s.camera, CameraKind::Lidar);
        assert_eq!(s.light_intensity, [0.4, 0.7]);
        assert_eq!(
            s.describe(),
            "lidar, cluttered background, hand-eye 2 mm 1.5°, light 0.4–0.7"
        );
        assert_eq!(
            Cli::try_parse_from(["x"])
                .unwrap_or_else(|e| panic!("{e}"))
                .camera
                .settings()
                .describe(),
            "nominal"
        );
        let one_cell = Cli::try_parse_from(["x", "--scene-of", "21"])
            .unwrap_or_else(|e| panic!("{e}"))
            .camera
            .settings();
        assert_eq!(one_cell.scene_of, Some(21));
        assert_eq!(one_cell.describe(), "the scene of trial 21");
        for bad in ["0.7,0.4", "0.4", "a,b", "nan,1"] {
            let err = Cli::try_parse_from(["x", "--light", bad]).err();
            assert!(
                err.as_ref()
                    .is_some_and(|e| e.to_string().contains("LOW,HIGH")),
                "{bad}: {err:?}"
            );
        }
    }
}

#[cfg(test)]
mod tcp_force_tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

    #[test]
    fn actual_tcp_force_is_payload_compensated_in_the_base_frame_about_the_tcp() {
        let config = ControlConfig::default().virtual_sensor;
        let tool = control::ur::tool_setup_of(&config);
        let flange_from_tcp = pose_from_vector(&tool.tcp_offset);
        let world_from_flange = Isometry3::from_parts(
            Translation3::new(0.4, 0.1, 0.3),
            UnitQuaternion::from_euler_angles(0.3, 1.1, -0.4),
        );
        let world_from_tcp = world_from_flange * flange_from_tcp;
        let r = world_from_flange.rotation;
        // The payload alone, as the sensor reads it in the flange frame.
        let weight = r.inverse_transform_vector(&Vector3::new(0.0, 0.0, -9.81)) * tool.payload_kg;
        let cog = Vector3::from(tool.payload_cog_m);
        let hanging = control::Wrench::new(weight, cog.cross(&weight));
        let [f, t] = tcp_force(&world_from_tcp, &hanging, &tool);
        assert!(f.norm() < 1e-9 && t.norm() < 1e-9, "{f} {t}");
        // Plus 10 N pushing on the TCP along the base's +x: seen as +x at the TCP, no torque.
        let push_world = Vector3::new(10.0, 0.0, 0.0);
        let push = r.inverse_transform_vector(&push_world);
        let at = flange_from_tcp.translation.vector;
        let w = control::Wrench::new(weight + push, cog.cross(&weight) + at.cross(&push));
        let [f, t] = tcp_force(&world_from_tcp, &w, &tool);
        assert!((f - push_world).norm() < 1e-9, "{f}");
        assert!(t.norm() < 1e-9, "{t}");
    }
}

#[cfg(test)]
mod reach_tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    #[test]
    fn the_cells_hole_is_in_reach_and_the_envelope_s_edges_are_not() {
        let tool = control::ur::tool_setup_of(&ControlConfig::default().virtual_sensor);
        // The simulated part: the presumed hole, approached along +x.
        let hole = crate::SimTask::world_from_presumed_hole();
        for standoff in [0.0, -0.03, 0.01] {
            let tcp = hole * Translation3::new(0.0, 0.0, standoff);
            assert!(ur5e_reach(&tcp, &tool).is_ok(), "{standoff}");
        }
        // The TCP of a flange at (x, y, z), pointing down.
        let pose = |x: f64, y: f64, z: f64| {
            Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::identity())
                * pose_from_vector(&tool.tcp_offset)
        };
        let far = ur5e_reach(&pose(1.2, 0.0, 0.3), &tool).unwrap_err();
        assert!(far.contains("beyond the arm"), "{far}");
        let inside = ur5e_reach(&pose(0.02, 0.0, 0.5), &tool).unwrap_err();
        assert!(inside.contains("shoulder offset"), "{inside}");
    }
}
