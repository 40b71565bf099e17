//! The UR e-Series driver: RTDE for state and targets, pih's URScript program on the script
//! port for the servo, protective and emergency stops checked on every sample.
//!
//! # The link, as ur_rtde keeps it
//!
//! One I/O thread per robot owns the RTDE session. It reads every data package the controller
//! sends (500 Hz), keeps the newest as the robot's state, and keeps the servo program's RTDE
//! watchdog fed: when the caller has written nothing for [`KEEPALIVE`] it writes the current
//! command again (the last target, a hold or a stop), whatever the caller is doing — opening a
//! camera, writing PNGs, waiting for a network. The caller's own writes go out at once, from
//! its thread, so the loop's latency is unchanged. ([`UrOptions::keepalive`] `None` turns the
//! repeats off, for a lock-step simulator that must step on the caller's commands alone.)
//!
//! [`UrRobot::read`] returns the newest state, never a backlog: after a stall the caller gets
//! the package that came last, with the count of those it never saw
//! ([`RobotSample::packages_since_last_read`]) and the robot's own timestamp, so a control
//! loop can tell the time that passed and re-seed instead of replaying old samples.
//!
//! # Is pih's program the one running?
//!
//! Every upload carries a fresh session number that the program writes to its running
//! register, and the program echoes the driver's heartbeat (a counter in every input package)
//! each cycle. A sample counts as "program running" only when the register holds this upload's
//! session, the echo has caught up with every heartbeat written more than [`LIVENESS`] ago,
//! `runtime_state` says playing and the robot's
//! status bits say a program runs: a flag left over from an earlier program, one stopped by
//! the watchdog or by a protective stop, or another program started from the pendant, is
//! never read as pih's program running.
//!
//! Poses are UR's own pose vectors `[x, y, z, rx, ry, rz]` (m, rotation vector in rad, base
//! frame), so the crate needs no linear-algebra library; `control` converts them.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crate::registers::{Registers, ServoMode};
use crate::rtde::{
    ConnectOptions, RobotState, RobotStatus, RtdeClient, RtdeError, RtdeSender, SafetyStatus,
    TextMessage, Value,
};
use crate::{PortError, upload_script};

/// How long the caller may write nothing before the I/O thread writes the current command
/// again: well inside the program's 50 ms watchdog.
pub const KEEPALIVE: Duration = Duration::from_millis(20);

/// How long a heartbeat the driver wrote may go unechoed before the program counts as no
/// longer running (two watchdog periods). Measured from the write, so a driver that writes
/// nothing (a lock-step simulator waiting on a slow caller) never reads its program as dead.
pub const LIVENESS: Duration = Duration::from_millis(100);

/// How many of the controller's text messages the link keeps for the caller (oldest dropped).
pub const MESSAGES_KEPT: usize = 64;

/// How long closing a [`UrRobot`] waits for the controller to end the RTDE session after pih
/// stops writing (it then has released pih's input registers).
const DISCONNECT_WAIT: Duration = Duration::from_millis(500);

/// How long connecting retries registers that another session holds: one that has just
/// ended (a rerun straight after a stop) may not have released them yet.
const RELEASE_WAIT: Duration = Duration::from_millis(500);

/// UR's `runtime_state` while a program plays.
pub const RUNTIME_PLAYING: u32 = 2;

/// Errors of the robot connection.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RobotError {
    /// The RTDE link failed.
    #[error(transparent)]
    Rtde(#[from] RtdeError),
    /// The controller answered `IN_USE` for pih's input registers.
    #[error(
        "the robot's RTDE inputs {} are in use by another client: registers 0-23 belong to fieldbus \
         adapters (EtherNet/IP, PROFINET, MODBUS) and URCaps, and another RTDE client (a second pih, \
         ur_rtde, a URCap) may hold the rest; pih's table starts at register {offset}: pick a free \
         range with the register offset",
        .names.join(", ")
    )]
    RegistersInUse {
        /// The inputs the controller refused.
        names: Vec<String>,
        /// The table's first register.
        offset: u8,
    },
    /// The script port failed.
    #[error(transparent)]
    Port(#[from] PortError),
    /// The robot reports a protective or safeguard stop.
    #[error("the robot is in a protective stop ({0:?})")]
    ProtectiveStop(SafetyStatus),
    /// The robot reports an emergency stop, a violation or a fault.
    #[error("the robot is emergency-stopped or faulted ({0:?})")]
    EmergencyStop(SafetyStatus),
    /// A sample lacks a field the driver asked for.
    #[error("the robot's data package has no {0}")]
    MissingField(&'static str),
    /// pih's program did not report itself running within the timeout.
    #[error("pih's servo program did not start on the robot within {timeout_s} s")]
    ProgramNotRunning {
        /// How long the driver waited (s).
        timeout_s: f64,
    },
    /// pih's program stopped while the driver was using it: the RTDE watchdog, a stop from
    /// the dashboard or pendant, a protective stop or another program.
    #[error(
        "pih's servo program is no longer running on the robot (runtime_state {runtime_state}, \
         program bit {program_bit}, session {session_seen} of {session}, heartbeat unanswered for \
         {unanswered_ms:.0} ms): stopped by the RTDE watchdog, the dashboard or pendant, or \
         another program; the controller's last message: {controller_said}"
    )]
    ProgramStopped {
        /// `runtime_state` of the sample (2 = playing).
        runtime_state: u32,
        /// The "program running" bit of `robot_status_bits`.
        program_bit: bool,
        /// The session register's value.
        session_seen: i32,
        /// This upload's session.
        session: i32,
        /// How long the oldest heartbeat the program has not echoed was written ago (ms; 0 when
        /// it had echoed them all).
        unanswered_ms: f64,
        /// The newest text message the controller sent on the RTDE link since the upload
        /// (`"none"` if it sent none).
        controller_said: String,
    },
    /// The program was told to stop through a [`StopHandle`] (a Ctrl-C handler) and has
    /// stopped.
    #[error("pih's servo program was stopped on request (Ctrl-C or a stop handle)")]
    StoppedOnRequest,
    /// A target pose had a NaN or an infinity; the driver stopped the program instead.
    #[error("refused a non-finite target pose {0:?}; the servo program was told to stop")]
    NonFiniteTarget([f64; 6]),
    /// The link's I/O thread has ended after an error already returned, or could not start.
    #[error("the robot link is closed: {0}")]
    Closed(String),
}

/// Where the robot listens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotAddress {
    /// Host name or IP.
    pub host: String,
    /// RTDE (30004).
    pub rtde_port: u16,
    /// Secondary script port (30002).
    pub script_port: u16,
}

impl RobotAddress {
    /// The standard ports of a UR controller at `host`.
    pub fn ur(host: &str) -> Self {
        Self {
            host: host.to_owned(),
            rtde_port: 30004,
            script_port: 30002,
        }
    }
}

/// How the driver talks to the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct UrOptions {
    /// The register table of pih's program (registers 24–47 by default).
    pub registers: Registers,
    /// Timeout for connecting, each handshake reply, the program's start, and the longest
    /// gap between two data packages before the link counts as lost.
    pub timeout: Duration,
    /// RTDE output rate (Hz; UR e-Series: 500).
    pub frequency_hz: f64,
    /// How long the caller may write nothing before the I/O thread writes the current command
    /// again ([`KEEPALIVE`]). `None`: only the caller writes — for a lock-step simulator that
    /// must step on the caller's commands alone (its robot waits for the driver); a real
    /// robot's watchdog needs `Some`.
    pub keepalive: Option<Duration>,
}

impl UrOptions {
    /// The default table at 500 Hz, with `timeout`.
    pub fn with_timeout(timeout: Duration) -> Self {
        Self {
            registers: Registers::default(),
            timeout,
            frequency_hz: 500.0,
            keepalive: Some(KEEPALIVE),
        }
    }
}

/// One sample of the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotSample {
    /// Controller time (s).
    pub time_s: f64,
    /// TCP pose in the base frame, `[x, y, z, rx, ry, rz]`.
    pub tcp_pose: [f64; 6],
    /// Raw F/T reading in the sensor frame, `[fx, fy, fz, tx, ty, tz]` (N, N·m).
    pub ft_raw_wrench: [f64; 6],
    /// Robot status bits.
    pub robot: RobotStatus,
    /// Safety status bits.
    pub safety: SafetyStatus,
    /// `runtime_state` (2 = a program plays).
    pub runtime_state: u32,
    /// pih's program, this upload of it, runs and answers (see the module docs).
    pub program_running: bool,
    /// The trial a simulated cell has set up (0 on a robot).
    pub trial: i32,
    /// Data packages that arrived since the caller's previous read, this one included: 1 when
    /// the caller keeps up, more after a stall (the ones between were never returned).
    pub packages_since_last_read: u64,
    /// The TCP and payload the controller is set up with (pendant or `set_tcp`/`set_payload`).
    pub tool: ToolSetup,
}

/// The tool the controller believes it carries: what `actual_TCP_pose` refers to and what the
/// controller's own force and payload models assume. `ft_raw_wrench` is in the tool-flange
/// frame and not compensated for this payload.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ToolSetup {
    /// `tcp_offset`: the TCP in the tool-flange frame, `[x, y, z, rx, ry, rz]` (m, rad).
    pub tcp_offset: [f64; 6],
    /// `payload`: the payload's mass (kg).
    pub payload_kg: f64,
    /// `payload_cog`: the payload's centre of gravity in the tool-flange frame (m).
    pub payload_cog_m: [f64; 3],
}

/// What the program is told to do, written with every input package.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Command {
    mode: ServoMode,
    pose: [f64; 6],
}

/// The one writer of input packages, shared by the caller and the I/O thread.
#[derive(Debug)]
struct Writer {
    sender: RtdeSender,
    command: Command,
    heartbeat: i32,
    last_write: Instant,
    /// The last heartbeats written and when (at most [`HEARTBEATS_KEPT`], oldest first).
    written: std::collections::VecDeque<(i32, Instant)>,
}

/// How many written heartbeats the driver remembers for the liveness check (over 100 ms of
/// writes at 500 Hz).
const HEARTBEATS_KEPT: usize = 64;

impl Writer {
    /// When the oldest heartbeat the program has not echoed was written, given the echo in
    /// the newest package: `None` when it echoed the latest; else the write time of the one
    /// after the echoed one (the oldest remembered when the echo is none of them).
    fn unechoed_since(&self, echo: Option<i32>) -> Option<Instant> {
        if self.written.is_empty() || echo == Some(self.heartbeat) {
            return None;
        }
        let next = echo.map(|e| e.wrapping_add(1));
        self.written
            .iter()
            .find(|(hb, _)| Some(*hb) == next)
            .or(self.written.front())
            .map(|&(_, at)| at)
    }

    fn write(&mut self, command: Command) -> Result<(), RtdeError> {
        self.heartbeat = self.heartbeat.wrapping_add(1);
        let p = command.pose;
        // A fixed array in the input recipe's order (Registers::driver_inputs): no allocation.
        let values = [
            Value::Int32(command.mode.register()),
            Value::Int32(self.heartbeat),
            Value::Double(p[0]),
            Value::Double(p[1]),
            Value::Double(p[2]),
            Value::Double(p[3]),
            Value::Double(p[4]),
            Value::Double(p[5]),
        ];
        self.command = command;
        self.last_write = Instant::now();
        if self.written.len() == HEARTBEATS_KEPT {
            self.written.pop_front();
        }
        self.written.push_back((self.heartbeat, self.last_write));
        self.sender.send(&values)
    }
}

/// What the I/O thread knows, for the caller.
#[derive(Debug)]
struct LinkState {
    latest: Option<RobotSample>,
    received: u64,
    failure: Option<RobotError>,
    failed: bool,
    /// The session of the program last uploaded (none before the first upload).
    session: Option<i32>,
    /// The session register's value in the newest package.
    session_seen: i32,
    /// When the oldest heartbeat not yet echoed was written, as of the newest package.
    unechoed_since: Option<Instant>,
    /// The controller's text messages not yet taken by the caller (at most [`MESSAGES_KEPT`]).
    messages: std::collections::VecDeque<TextMessage>,
    /// The newest text message since the last upload, for [`RobotError::ProgramStopped`].
    last_message: Option<String>,
}

#[derive(Debug)]
struct Link {
    registers: Registers,
    writer: Mutex<Writer>,
    state: Mutex<LinkState>,
    fresh: Condvar,
    closing: AtomicBool,
    /// A [`StopHandle`] told the program to stop.
    stop_requested: AtomicBool,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic on the other side holding the lock leaves consistent data here (plain values).
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Link {
    fn fail(&self, error: RobotError) {
        let mut state = lock(&self.state);
        if !state.failed {
            state.failure = Some(error);
            state.failed = true;
        }
        drop(state);
        self.fresh.notify_all();
    }

    fn write(&self, mut command: Command) -> Result<(), RobotError> {
        // A stop asked through a StopHandle sticks: a servo or hold written after it (the
        // caller's loop has not seen it yet) must not overwrite it in the mode register.
        if self.stop_requested.load(Ordering::SeqCst) {
            command.mode = ServoMode::Stop;
        }
        lock(&self.writer).write(command).map_err(RobotError::from)
    }

    /// Keeps the controller's text messages for the caller, each logged as it arrives.
    fn keep_messages(&self, messages: Vec<TextMessage>) {
        if messages.is_empty() {
            return;
        }
        let mut state = lock(&self.state);
        for m in messages {
            log::log!(
                message_log_level(m.level),
                "controller ({}): {}",
                m.source,
                m.message
            );
            state.last_message = Some(format!("{} ({})", m.message, m.source));
            if state.messages.len() == MESSAGES_KEPT {
                state.messages.pop_front();
            }
            state.messages.push_back(m);
        }
    }

    /// Decodes a package and records it as the newest state.
    fn record(&self, s: &RobotState) -> Result<(), RobotError> {
        let r = &self.registers;
        let field = |name: &'static str| RobotError::MissingField(name);
        let safety = s.safety_status().ok_or(field("safety_status_bits"))?;
        let robot = s.robot_status().ok_or(field("robot_status_bits"))?;
        let runtime_state = s.runtime_state().ok_or(field("runtime_state"))?;
        let session_seen = s.get_i32(r.running_output()).ok();
        let echo = s.get_i32(r.heartbeat_output()).ok();
        // The writer first (never while holding the state: the order is writer, then state).
        let unechoed_since = {
            let writer = lock(&self.writer);
            writer.unechoed_since(echo)
        };
        let mut state = lock(&self.state);
        let now = Instant::now();
        state.unechoed_since = unechoed_since;
        let program_running = state.session.is_some()
            && session_seen == state.session
            && unechoed_since.is_none_or(|t| now.duration_since(t) <= LIVENESS)
            && runtime_state == RUNTIME_PLAYING
            && robot.program_running;
        let sample = RobotSample {
            time_s: s.timestamp_s().ok_or(field("timestamp"))?,
            tcp_pose: s.actual_tcp_pose().ok_or(field("actual_TCP_pose"))?,
            ft_raw_wrench: s.ft_raw_wrench().ok_or(field("ft_raw_wrench"))?,
            robot,
            safety,
            runtime_state,
            program_running,
            trial: s.get_i32(r.trial_output()).unwrap_or(0),
            packages_since_last_read: 0,
            tool: ToolSetup {
                tcp_offset: s
                    .get_vector6("tcp_offset")
                    .map_err(|_| field("tcp_offset"))?,
                payload_kg: s.get_f64("payload").map_err(|_| field("payload"))?,
                payload_cog_m: s
                    .get_vector3("payload_cog")
                    .map_err(|_| field("payload_cog"))?,
            },
        };
        state.latest = Some(sample);
        state.session_seen = session_seen.unwrap_or(0);
        state.received += 1;
        drop(state);
        self.fresh.notify_all();
        Ok(())
    }
}

/// The I/O thread: every package read and recorded, the watchdog fed, until closing or a
/// failure (which the caller's next call returns).
fn run_link(link: &Link, mut rtde: RtdeClient, timeout: Duration, keepalive: Option<Duration>) {
    let mut last_package = Instant::now();
    while !link.closing.load(Ordering::SeqCst) {
        let mut deadline = last_package + timeout;
        if let Some(keepalive) = keepalive {
            deadline = deadline.min(lock(&link.writer).last_write + keepalive);
        }
        match rtde.receive_until(deadline) {
            Ok(Some(state)) => {
                last_package = Instant::now();
                link.keep_messages(rtde.take_messages());
                if let Err(e) = link.record(&state) {
                    link.fail(e);
                    return;
                }
            }
            Ok(None) if last_package.elapsed() >= timeout => {
                link.fail(RtdeError::Timeout { timeout }.into());
                return;
            }
            Ok(None) => {}
            Err(e) => {
                link.fail(e.into());
                return;
            }
        }
        let Some(keepalive) = keepalive else {
            continue;
        };
        let mut writer = lock(&link.writer);
        if writer.last_write.elapsed() >= keepalive {
            let command = writer.command;
            if let Err(e) = writer.write(command) {
                drop(writer);
                link.fail(e.into());
                return;
            }
        }
    }
    // Closing: the controller frees pih's input registers when the session ends, so a new
    // connection (a rerun, the next test) can claim them at once.
    if !rtde.disconnect(DISCONNECT_WAIT) {
        log::warn!(
            "the controller did not close the RTDE session within {} ms of pih's goodbye",
            DISCONNECT_WAIT.as_millis()
        );
    }
}

/// Stops the servo program from any thread (a Ctrl-C handler): it writes the stop command at
/// once, and every package after it (the caller's, the I/O thread's) carries the stop too,
/// until [`UrRobot::start_program`] uploads the program again.
#[derive(Debug, Clone)]
pub struct StopHandle {
    link: Arc<Link>,
}

impl StopHandle {
    /// Tells the program to decelerate and exit.
    pub fn stop(&self) -> Result<(), RobotError> {
        self.link.stop_requested.store(true, Ordering::SeqCst);
        let pose = lock(&self.link.writer).command.pose;
        self.link.write(Command {
            mode: ServoMode::Stop,
            pose,
        })
    }
}

/// A connected robot running pih's servo program.
#[derive(Debug)]
pub struct UrRobot {
    link: Arc<Link>,
    io: Option<JoinHandle<()>>,
    seen: u64,
    last_pose: [f64; 6],
    script_addr: String,
    options: UrOptions,
    /// The caller started the program and has not told it to stop: a sample without it
    /// running is then an error.
    expect_running: bool,
}

impl UrRobot {
    /// Connects RTDE at 500 Hz with the default register table (24–47), uploads pih's servo
    /// program and waits until it runs.
    pub fn connect(addr: &RobotAddress, timeout: Duration) -> Result<Self, RobotError> {
        Self::connect_with(addr, UrOptions::with_timeout(timeout))
    }

    /// [`connect`](Self::connect) with other options (the register offset, the rate).
    pub fn connect_with(addr: &RobotAddress, options: UrOptions) -> Result<Self, RobotError> {
        let registers = options.registers.clone();
        let rtde = RtdeClient::connect_after_release(
            (addr.host.as_str(), addr.rtde_port),
            ConnectOptions {
                frequency_hz: options.frequency_hz,
                outputs: registers.driver_outputs(),
                inputs: registers.driver_inputs(),
                timeout: options.timeout,
            },
            RELEASE_WAIT,
        )
        .map_err(|e| match e {
            RtdeError::FieldsInUse { names } => RobotError::RegistersInUse {
                names,
                offset: registers.offset(),
            },
            e => e.into(),
        })?;
        let now = Instant::now();
        let link = Arc::new(Link {
            registers,
            writer: Mutex::new(Writer {
                sender: rtde.sender()?,
                command: Command {
                    mode: ServoMode::Hold,
                    pose: [0.0; 6],
                },
                heartbeat: 0,
                // Nothing is written before the first state is known (no pose to hold yet).
                last_write: now + Duration::from_secs(3600),
                written: std::collections::VecDeque::with_capacity(HEARTBEATS_KEPT),
            }),
            state: Mutex::new(LinkState {
                latest: None,
                received: 0,
                failure: None,
                failed: false,
                session: None,
                session_seen: 0,
                unechoed_since: None,
                messages: std::collections::VecDeque::new(),
                last_message: None,
            }),
            fresh: Condvar::new(),
            closing: AtomicBool::new(false),
            stop_requested: AtomicBool::new(false),
        });
        let io = {
            let link = Arc::clone(&link);
            let (timeout, keepalive) = (options.timeout, options.keepalive);
            std::thread::Builder::new()
                .name("ur-rtde-io".into())
                .spawn(move || run_link(&link, rtde, timeout, keepalive))
                .map_err(|e| RobotError::Closed(format!("cannot start the I/O thread: {e}")))?
        };
        let mut robot = Self {
            link,
            io: Some(io),
            seen: 0,
            last_pose: [0.0; 6],
            script_addr: format!("{}:{}", addr.host, addr.script_port),
            options,
            expect_running: false,
        };
        robot.start_program()?;
        Ok(robot)
    }

    /// The register table in use.
    pub fn registers(&self) -> &Registers {
        &self.link.registers
    }

    /// A handle that stops the program from another thread (e.g. a Ctrl-C handler).
    pub fn stop_handle(&self) -> StopHandle {
        StopHandle {
            link: Arc::clone(&self.link),
        }
    }

    /// Uploads pih's servo program (again) with a fresh session number, holding the arm where
    /// it is, and waits until that upload reports running.
    pub fn start_program(&mut self) -> Result<(), RobotError> {
        self.expect_running = false;
        self.link.stop_requested.store(false, Ordering::SeqCst);
        let first = self.read()?;
        self.last_pose = first.tcp_pose;
        self.hold()?;
        let session = {
            let mut state = lock(&self.link.state);
            // Neither the last upload's number nor the one the register holds now (a stale
            // value left by an earlier program).
            let session = fresh_session(&[state.session.unwrap_or(0), state.session_seen]);
            state.session = Some(session);
            state.last_message = None;
            session
        };
        let script = self.link.registers.script(session);
        upload_script(&self.script_addr, &script, self.options.timeout)?;
        let started = Instant::now();
        loop {
            let sample = self.read()?;
            self.hold()?;
            if sample.program_running {
                self.expect_running = true;
                return Ok(());
            }
            if started.elapsed() > self.options.timeout {
                return Err(RobotError::ProgramNotRunning {
                    timeout_s: self.options.timeout.as_secs_f64(),
                });
            }
        }
    }

    /// The newest sample, once one has arrived that the caller has not seen (blocks up to a
    /// period at 500 Hz). A protective or emergency stop is an error, and so is pih's program
    /// no longer running after it started and before the caller stopped it.
    pub fn read(&mut self) -> Result<RobotSample, RobotError> {
        let deadline = Instant::now() + self.options.timeout;
        let mut state = lock(&self.link.state);
        loop {
            if state.failed {
                return Err(state.failure.take().unwrap_or_else(|| {
                    RobotError::Closed("the I/O thread ended on an error returned before".into())
                }));
            }
            if state.received > self.seen
                && let Some(mut sample) = state.latest
            {
                sample.packages_since_last_read = state.received - self.seen;
                self.seen = state.received;
                let seen = Seen {
                    session: state.session.unwrap_or(0),
                    session_seen: state.session_seen,
                    unechoed_since: state.unechoed_since,
                    last_message: state.last_message.as_deref(),
                };
                let checked = self.check(sample, &seen);
                drop(state);
                return checked;
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(RtdeError::Timeout {
                    timeout: self.options.timeout,
                }
                .into());
            }
            state = self
                .link
                .fresh
                .wait_timeout(state, deadline - now)
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
    }

    /// The controller's text messages received since the last call (at most
    /// [`MESSAGES_KEPT`], oldest first); each is also logged (`log`) as it arrives.
    pub fn take_messages(&self) -> Vec<TextMessage> {
        lock(&self.link.state).messages.drain(..).collect()
    }

    fn check(&self, sample: RobotSample, seen: &Seen<'_>) -> Result<RobotSample, RobotError> {
        let safety = sample.safety;
        if safety.emergency_stop
            || safety.robot_emergency_stop
            || safety.system_emergency_stop
            || safety.violation
            || safety.fault
        {
            return Err(RobotError::EmergencyStop(safety));
        }
        if safety.protective_stop || safety.safeguard_stop {
            return Err(RobotError::ProtectiveStop(safety));
        }
        if self.expect_running && !sample.program_running {
            if self.link.stop_requested.load(Ordering::SeqCst) {
                return Err(RobotError::StoppedOnRequest);
            }
            return Err(RobotError::ProgramStopped {
                runtime_state: sample.runtime_state,
                program_bit: sample.robot.program_running,
                session_seen: seen.session_seen,
                session: seen.session,
                unanswered_ms: seen
                    .unechoed_since
                    .map_or(0.0, |t| t.elapsed().as_secs_f64() * 1e3),
                controller_said: seen.last_message.unwrap_or("none").to_owned(),
            });
        }
        Ok(sample)
    }

    /// Streams the target TCP pose `[x, y, z, rx, ry, rz]` to the servo program (written at
    /// once; the I/O thread repeats it while the caller writes nothing new). A non-finite pose
    /// is never sent: the program is told to stop and the call fails.
    pub fn servo(&mut self, tcp_pose: [f64; 6]) -> Result<(), RobotError> {
        if tcp_pose.iter().any(|v| !v.is_finite()) {
            self.stop()?;
            return Err(RobotError::NonFiniteTarget(tcp_pose));
        }
        self.last_pose = tcp_pose;
        self.link.write(Command {
            mode: ServoMode::Servo,
            pose: tcp_pose,
        })
    }

    /// Holds still: the program leaves servoj (`stopj`) and waits.
    pub fn hold(&mut self) -> Result<(), RobotError> {
        self.link.write(Command {
            mode: ServoMode::Hold,
            pose: self.last_pose,
        })
    }

    /// Stops the servo program (it decelerates and exits).
    pub fn stop(&mut self) -> Result<(), RobotError> {
        self.expect_running = false;
        self.link.write(Command {
            mode: ServoMode::Stop,
            pose: self.last_pose,
        })
    }
}

impl Drop for UrRobot {
    /// Tells a program still running to stop, then ends the I/O thread.
    fn drop(&mut self) {
        if self.expect_running {
            let _ = self.stop();
        }
        self.link.closing.store(true, Ordering::SeqCst);
        if let Some(io) = self.io.take() {
            let _ = io.join();
        }
        lock(&self.link.writer).sender.shutdown();
    }
}

/// What the link knew of the program when a sample was taken.
struct Seen<'a> {
    session: i32,
    session_seen: i32,
    unechoed_since: Option<Instant>,
    last_message: Option<&'a str>,
}

fn message_log_level(level: crate::rtde::MessageLevel) -> log::Level {
    use crate::rtde::MessageLevel as M;
    match level {
        M::Exception | M::Error => log::Level::Error,
        M::Warning => log::Level::Warn,
        M::Info | M::Other(_) => log::Level::Info,
    }
}

/// A session number for a new upload, from the clock: positive, and none of `avoid` (0, the
/// register's value after a clean exit, is never returned).
fn fresh_session(avoid: &[i32]) -> i32 {
    let nanos = SystemTime::now().duration_since(UNIX_EPOCH).map_or(1, |d| {
        d.subsec_nanos() ^ (d.as_secs() as u32).rotate_left(16)
    });
    let mut session = (nanos & 0x7fff_ffff) as i32;
    while session == 0 || avoid.contains(&session) {
        session = session.wrapping_add(1) & 0x7fff_ffff;
    }
    session
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fresh_session_is_never_zero_nor_the_previous_one() {
        for _ in 0..1000 {
            let a = fresh_session(&[]);
            assert!(a > 0);
            let b = fresh_session(&[a, a.wrapping_add(1), 0]);
            assert!(b > 0 && b != a && b != a.wrapping_add(1));
        }
    }
}
