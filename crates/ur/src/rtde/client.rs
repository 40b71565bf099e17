//! A blocking RTDE client over `std::net::TcpStream`.

use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpStream, ToSocketAddrs};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::error::{RecipeKind, RtdeError};
use super::fields::{PIH_OUTPUTS, RobotStatus, SafetyStatus};
use super::protocol::Direction;
use super::protocol::{
    ControllerVersion, FieldType, MAX_PACKAGE_SIZE, PROTOCOL_VERSION, Package, Recipe, SetupReply,
    TextMessage, Value, VariableType, decode, encode, package_type,
};

/// Text messages kept by the client until [`RtdeClient::take_messages`] (oldest dropped first).
pub const MESSAGE_CAPACITY: usize = 64;

/// What to set up on connection.
#[derive(Debug, Clone, PartialEq)]
pub struct ConnectOptions {
    /// Output rate requested from the robot (Hz; UR e-Series: at most 500).
    pub frequency_hz: f64,
    /// Output variables, in recipe order (must not be empty).
    pub outputs: Vec<String>,
    /// Input variables, in recipe order (empty: no input recipe).
    pub inputs: Vec<String>,
    /// Timeout for connecting, for each handshake reply, and the watchdog on data packages.
    pub timeout: Duration,
}

impl Default for ConnectOptions {
    /// 500 Hz, [`PIH_OUTPUTS`], no inputs, 1 s timeout.
    fn default() -> Self {
        Self {
            frequency_hz: 500.0,
            outputs: PIH_OUTPUTS.iter().map(|s| (*s).to_owned()).collect(),
            inputs: Vec::new(),
            timeout: Duration::from_secs(1),
        }
    }
}

impl ConnectOptions {
    fn validate(&self) -> Result<(), RtdeError> {
        if !(self.frequency_hz.is_finite() && self.frequency_hz > 0.0) {
            return Err(RtdeError::InvalidOption {
                name: "frequency_hz",
                reason: format!("must be finite and > 0, got {}", self.frequency_hz),
            });
        }
        if self.outputs.is_empty() {
            return Err(RtdeError::InvalidOption {
                name: "outputs",
                reason: "at least one output variable is needed".into(),
            });
        }
        if self.timeout.is_zero() {
            return Err(RtdeError::InvalidOption {
                name: "timeout",
                reason: "must be > 0".into(),
            });
        }
        Ok(())
    }
}

/// One output data package, with named access.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotState {
    recipe: Arc<Recipe>,
    values: Vec<Value>,
    received_at: Instant,
}

macro_rules! typed_getter {
    ($(#[$doc:meta])* $name:ident, $variant:ident, $ty:ty) => {
        $(#[$doc])*
        pub fn $name(&self, name: &str) -> Result<$ty, RtdeError> {
            match self.value(name)? {
                Value::$variant(v) => Ok(*v),
                other => Err(RtdeError::FieldTypeMismatch {
                    name: name.to_owned(),
                    expected: FieldType::$variant,
                    actual: other.field_type(),
                }),
            }
        }
    };
}

impl RobotState {
    /// A state from a recipe and its unpacked values (what [`RtdeClient::receive`] builds).
    pub fn new(recipe: Arc<Recipe>, values: Vec<Value>) -> Self {
        Self {
            recipe,
            values,
            received_at: Instant::now(),
        }
    }

    /// The output recipe's names, in order.
    pub fn names(&self) -> &[String] {
        &self.recipe.names
    }

    /// The values, in recipe order.
    pub fn values(&self) -> &[Value] {
        &self.values
    }

    /// When the package was decoded.
    pub fn received_at(&self) -> Instant {
        self.received_at
    }

    /// A variable's value, if it is in the recipe.
    pub fn get(&self, name: &str) -> Option<&Value> {
        self.recipe.index_of(name).and_then(|i| self.values.get(i))
    }

    fn value(&self, name: &str) -> Result<&Value, RtdeError> {
        self.get(name).ok_or_else(|| RtdeError::UnknownField {
            name: name.to_owned(),
        })
    }

    typed_getter!(
        /// A `BOOL` variable.
        get_bool, Bool, bool);
    typed_getter!(
        /// A `UINT8` variable.
        get_u8, Uint8, u8);
    typed_getter!(
        /// A `UINT32` variable.
        get_u32, Uint32, u32);
    typed_getter!(
        /// A `UINT64` variable.
        get_u64, Uint64, u64);
    typed_getter!(
        /// An `INT32` variable.
        get_i32, Int32, i32);
    typed_getter!(
        /// A `DOUBLE` variable.
        get_f64, Double, f64);
    typed_getter!(
        /// A `VECTOR3D` variable.
        get_vector3, Vector3d, [f64; 3]);
    typed_getter!(
        /// A `VECTOR6D` variable.
        get_vector6, Vector6d, [f64; 6]);
    typed_getter!(
        /// A `VECTOR6INT32` variable.
        get_vector6_i32, Vector6Int32, [i32; 6]);
    typed_getter!(
        /// A `VECTOR6UINT32` variable.
        get_vector6_u32, Vector6Uint32, [u32; 6]);

    /// `timestamp`: seconds since the controller started.
    pub fn timestamp_s(&self) -> Option<f64> {
        self.get_f64("timestamp").ok()
    }

    /// `actual_TCP_pose`: `[x, y, z (m), rx, ry, rz (rotation vector, rad)]` in the base frame.
    pub fn actual_tcp_pose(&self) -> Option<[f64; 6]> {
        self.get_vector6("actual_TCP_pose").ok()
    }

    /// `actual_TCP_speed`: `[m/s ×3, rad/s ×3]`.
    pub fn actual_tcp_speed(&self) -> Option<[f64; 6]> {
        self.get_vector6("actual_TCP_speed").ok()
    }

    /// `actual_TCP_force`: the controller's wrench estimate `[N ×3, N·m ×3]`.
    pub fn actual_tcp_force(&self) -> Option<[f64; 6]> {
        self.get_vector6("actual_TCP_force").ok()
    }

    /// `ft_raw_wrench`: the tool flange F/T sensor, unfiltered `[N ×3, N·m ×3]`.
    pub fn ft_raw_wrench(&self) -> Option<[f64; 6]> {
        self.get_vector6("ft_raw_wrench").ok()
    }

    /// `target_TCP_pose`.
    pub fn target_tcp_pose(&self) -> Option<[f64; 6]> {
        self.get_vector6("target_TCP_pose").ok()
    }

    /// `actual_q`: joint positions (rad).
    pub fn actual_q_rad(&self) -> Option<[f64; 6]> {
        self.get_vector6("actual_q").ok()
    }

    /// `runtime_state`.
    pub fn runtime_state(&self) -> Option<u32> {
        self.get_u32("runtime_state").ok()
    }

    /// `robot_mode`.
    pub fn robot_mode(&self) -> Option<i32> {
        self.get_i32("robot_mode").ok()
    }

    /// `safety_mode`.
    pub fn safety_mode(&self) -> Option<i32> {
        self.get_i32("safety_mode").ok()
    }

    /// `speed_scaling` (0–1).
    pub fn speed_scaling(&self) -> Option<f64> {
        self.get_f64("speed_scaling").ok()
    }

    /// `robot_status_bits`, decoded.
    pub fn robot_status(&self) -> Option<RobotStatus> {
        self.get_u32("robot_status_bits")
            .ok()
            .map(RobotStatus::from_bits)
    }

    /// `safety_status_bits`, decoded.
    pub fn safety_status(&self) -> Option<SafetyStatus> {
        self.get_u32("safety_status_bits")
            .ok()
            .map(SafetyStatus::from_bits)
    }

    /// `output_int_register_<n>`.
    pub fn output_int_register(&self, n: usize) -> Option<i32> {
        self.get_i32(&format!("output_int_register_{n}")).ok()
    }

    /// `output_double_register_<n>`.
    pub fn output_double_register(&self, n: usize) -> Option<f64> {
        self.get_f64(&format!("output_double_register_{n}")).ok()
    }
}

/// A connected, started RTDE session.
///
/// The client does not spawn threads: [`receive`](Self::receive) reads the socket. Call it at
/// least as often as the requested frequency, or packages queue up (it returns them in order).
#[derive(Debug)]
pub struct RtdeClient {
    addr: SocketAddr,
    options: ConnectOptions,
    stream: TcpStream,
    buf: Vec<u8>,
    controller_version: ControllerVersion,
    output_recipe: Arc<Recipe>,
    input_recipe: Option<Recipe>,
    messages: VecDeque<TextMessage>,
    started: bool,
}

impl RtdeClient {
    /// Connects and runs the handshake: protocol version 2 (`'V'`), controller version
    /// (`'v'`), output setup (`'O'`), input setup (`'I'`, when inputs are given), start (`'S'`).
    ///
    /// Fails with [`RtdeError::FieldsNotFound`] / [`RtdeError::FieldsInUse`] naming the
    /// variables the server refused, [`RtdeError::VersionRefused`], [`RtdeError::StartRefused`],
    /// or [`RtdeError::Timeout`] when a reply does not come within `options.timeout`.
    pub fn connect<A: ToSocketAddrs>(addr: A, options: ConnectOptions) -> Result<Self, RtdeError> {
        options.validate()?;
        let mut last_error = None;
        for candidate in addr.to_socket_addrs()? {
            match TcpStream::connect_timeout(&candidate, options.timeout) {
                Ok(stream) => return Self::handshake(candidate, stream, options),
                Err(e) => last_error = Some(e),
            }
        }
        Err(last_error.map_or_else(
            || RtdeError::InvalidOption {
                name: "addr",
                reason: "resolved to no address".into(),
            },
            map_io,
        ))
    }

    /// Drops the connection and runs the whole handshake again with the same options.
    ///
    /// The server may not yet have noticed that the old connection is gone and still hold its
    /// inputs: an [`RtdeError::FieldsInUse`] answer is retried (every 10 ms) until
    /// `options.timeout` has passed. On failure the old session stays closed; call again to
    /// retry.
    pub fn reconnect(&mut self) -> Result<(), RtdeError> {
        let _ = self.stream.shutdown(Shutdown::Both);
        *self = Self::connect_after_release(self.addr, self.options.clone(), self.options.timeout)?;
        Ok(())
    }

    /// [`connect`](Self::connect), retrying an [`RtdeError::FieldsInUse`] answer (every 10 ms)
    /// for up to `within`: a session that has just ended may not have released its inputs yet,
    /// and UR's RTDE guide does not say whether a controller frees them before or after it
    /// closes the old connection. A client that keeps them past `within` is still an error.
    pub fn connect_after_release<A: ToSocketAddrs + Copy>(
        addr: A,
        options: ConnectOptions,
        within: Duration,
    ) -> Result<Self, RtdeError> {
        let deadline = Instant::now() + within;
        loop {
            match Self::connect(addr, options.clone()) {
                Err(RtdeError::FieldsInUse { .. }) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(10));
                }
                result => return result,
            }
        }
    }

    fn handshake(
        addr: SocketAddr,
        stream: TcpStream,
        options: ConnectOptions,
    ) -> Result<Self, RtdeError> {
        stream.set_nodelay(true)?;
        stream.set_write_timeout(Some(options.timeout))?;
        let mut client = Self {
            addr,
            stream,
            buf: Vec::with_capacity(2 * MAX_PACKAGE_SIZE),
            controller_version: ControllerVersion::default(),
            output_recipe: Arc::new(Recipe {
                id: 0,
                names: Vec::new(),
                types: Vec::new(),
            }),
            input_recipe: None,
            messages: VecDeque::new(),
            started: false,
            options,
        };

        client.write(&Package::RequestProtocolVersion {
            version: PROTOCOL_VERSION,
        })?;
        match client.await_reply(package_type::REQUEST_PROTOCOL_VERSION)? {
            Package::ProtocolVersionReply { accepted: true } => {}
            _ => {
                return Err(RtdeError::VersionRefused {
                    version: PROTOCOL_VERSION,
                });
            }
        }

        client.write(&Package::GetUrControlVersion)?;
        if let Package::UrControlVersion(v) =
            client.await_reply(package_type::GET_URCONTROL_VERSION)?
        {
            client.controller_version = v;
        }

        let names = client.options.outputs.clone();
        client.write(&Package::SetupOutputs {
            frequency_hz: client.options.frequency_hz,
            names: names.clone(),
        })?;
        let reply = match client.await_reply(package_type::SETUP_OUTPUTS)? {
            Package::SetupOutputsReply(reply) => reply,
            other => return Err(unexpected(package_type::SETUP_OUTPUTS, &other)),
        };
        client.output_recipe = Arc::new(recipe_from_reply(RecipeKind::Output, names, reply)?);

        if !client.options.inputs.is_empty() {
            let names = client.options.inputs.clone();
            client.write(&Package::SetupInputs {
                names: names.clone(),
            })?;
            let reply = match client.await_reply(package_type::SETUP_INPUTS)? {
                Package::SetupInputsReply(reply) => reply,
                other => return Err(unexpected(package_type::SETUP_INPUTS, &other)),
            };
            client.input_recipe = Some(recipe_from_reply(RecipeKind::Input, names, reply)?);
        }

        client.resume()?;
        Ok(client)
    }

    /// Sends `'S'` (start) and waits for the answer; the handshake already did this once.
    pub fn resume(&mut self) -> Result<(), RtdeError> {
        self.write(&Package::Start)?;
        match self.await_reply(package_type::START)? {
            Package::StartReply { accepted: true } => {
                self.started = true;
                Ok(())
            }
            _ => Err(RtdeError::StartRefused),
        }
    }

    /// Sends `'P'` (pause) and waits for the answer, dropping data packages that were already
    /// on their way.
    pub fn pause(&mut self) -> Result<(), RtdeError> {
        self.write(&Package::Pause)?;
        match self.await_reply(package_type::PAUSE)? {
            Package::PauseReply { accepted: true } => {
                self.started = false;
                Ok(())
            }
            _ => Err(RtdeError::PauseRefused),
        }
    }

    /// The next output data package, in arrival order. Text messages that come first are
    /// kept (see [`take_messages`](Self::take_messages)).
    ///
    /// The watchdog: [`RtdeError::Timeout`] when no data package arrives within
    /// `options.timeout`; [`RtdeError::Disconnected`] when the server closes the connection.
    /// Either way, [`reconnect`](Self::reconnect) starts over.
    pub fn receive(&mut self) -> Result<RobotState, RtdeError> {
        let deadline = Instant::now() + self.options.timeout;
        loop {
            match self.read_package(deadline)? {
                Package::Data(data) => {
                    let values = self.output_recipe.unpack_package(&data)?;
                    return Ok(RobotState::new(Arc::clone(&self.output_recipe), values));
                }
                Package::TextMessage(m) => self.keep_message(m),
                // Late replies (a start/pause answered twice...) carry nothing to act on.
                _ => {}
            }
        }
    }

    /// The next output data package, or `None` when none has arrived by `deadline`: for a
    /// loop that has other work due at a fixed time (the driver's I/O thread keeps the
    /// program's watchdog fed while it waits). Text messages are kept as by
    /// [`receive`](Self::receive).
    pub fn receive_until(&mut self, deadline: Instant) -> Result<Option<RobotState>, RtdeError> {
        loop {
            match self.read_package(deadline) {
                Ok(Package::Data(data)) => {
                    let values = self.output_recipe.unpack_package(&data)?;
                    return Ok(Some(RobotState::new(
                        Arc::clone(&self.output_recipe),
                        values,
                    )));
                }
                Ok(Package::TextMessage(m)) => self.keep_message(m),
                Ok(_) => {}
                Err(RtdeError::Timeout { .. }) if Instant::now() >= deadline => return Ok(None),
                Err(e) => return Err(e),
            }
        }
    }

    /// Ends the session as a controller expects it to end: no more packages from this side
    /// (the write half closed), then whatever the controller still sends read and dropped
    /// until it closes its end, by which time it has released the session's input variables,
    /// so a new connection made right after can set them up. Waits at most `within`; returns
    /// whether the controller closed its end in that time.
    pub fn disconnect(mut self, within: Duration) -> bool {
        let _ = self.stream.shutdown(Shutdown::Write);
        let deadline = Instant::now() + within;
        let closed = loop {
            match self.read_package(deadline) {
                Ok(_) => {}
                Err(RtdeError::Timeout { .. }) if Instant::now() >= deadline => break false,
                Err(RtdeError::Timeout { .. }) => {}
                // The end of the stream (or a broken one): nothing more will come.
                Err(_) => break true,
            }
        };
        let _ = self.stream.shutdown(Shutdown::Both);
        closed
    }

    /// A writer of input data packages that another thread can own: it shares this session's
    /// connection and input recipe. One package is written whole per call; callers that write
    /// from several threads share one sender behind a lock so packages never interleave.
    pub fn sender(&self) -> Result<RtdeSender, RtdeError> {
        let recipe = self.input_recipe.clone().ok_or(RtdeError::NoInputRecipe)?;
        let stream = self.stream.try_clone()?;
        Ok(RtdeSender {
            stream,
            recipe,
            timeout: self.options.timeout,
        })
    }

    /// Writes one input data package: one value per input variable, in recipe order.
    pub fn send(&mut self, values: &[Value]) -> Result<(), RtdeError> {
        let recipe = self.input_recipe.as_ref().ok_or(RtdeError::NoInputRecipe)?;
        let package = recipe.to_package(values)?;
        self.write(&package)
    }

    /// What the server answered to `'v'`.
    pub fn controller_version(&self) -> ControllerVersion {
        self.controller_version
    }

    /// The output recipe the server assigned.
    pub fn output_recipe(&self) -> &Recipe {
        &self.output_recipe
    }

    /// The input recipe, when inputs were requested.
    pub fn input_recipe(&self) -> Option<&Recipe> {
        self.input_recipe.as_ref()
    }

    /// Whether synchronisation is started (after the handshake or [`resume`](Self::resume)).
    pub fn is_started(&self) -> bool {
        self.started
    }

    /// The server's address.
    pub fn server_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The options the session was set up with.
    pub fn options(&self) -> &ConnectOptions {
        &self.options
    }

    /// Takes the text messages received so far (at most [`MESSAGE_CAPACITY`], oldest first).
    pub fn take_messages(&mut self) -> Vec<TextMessage> {
        self.messages.drain(..).collect()
    }

    fn keep_message(&mut self, message: TextMessage) {
        if self.messages.len() == MESSAGE_CAPACITY {
            self.messages.pop_front();
        }
        self.messages.push_back(message);
    }

    fn write(&mut self, package: &Package) -> Result<(), RtdeError> {
        let bytes = encode(package)?;
        self.stream.write_all(&bytes).map_err(|e| match e.kind() {
            ErrorKind::WouldBlock | ErrorKind::TimedOut => RtdeError::Timeout {
                timeout: self.options.timeout,
            },
            _ => map_io(e),
        })
    }

    /// Reads until the reply of type `type_byte`, keeping text messages and dropping data
    /// packages (which may still be streaming while a pause is under way).
    fn await_reply(&mut self, type_byte: u8) -> Result<Package, RtdeError> {
        let deadline = Instant::now() + self.options.timeout;
        loop {
            let package = self.read_package(deadline)?;
            if package.type_byte() == type_byte {
                return Ok(package);
            }
            match package {
                Package::TextMessage(m) => self.keep_message(m),
                Package::Data(_) => {}
                other => return Err(unexpected(type_byte, &other)),
            }
        }
    }

    fn read_package(&mut self, deadline: Instant) -> Result<Package, RtdeError> {
        let mut chunk = [0u8; MAX_PACKAGE_SIZE];
        loop {
            if let Some((package, used)) = decode(&self.buf, Direction::ToClient)? {
                self.buf.drain(..used);
                return Ok(package);
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(RtdeError::Timeout {
                    timeout: self.options.timeout,
                });
            }
            self.stream.set_read_timeout(Some(deadline - now))?;
            match self.stream.read(&mut chunk) {
                Ok(0) => return Err(RtdeError::Disconnected),
                Ok(n) => self
                    .buf
                    .extend_from_slice(chunk.get(..n).unwrap_or_default()),
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                    ) => {}
                Err(e) => return Err(map_io(e)),
            }
        }
    }
}

/// Writes input data packages of one session from a thread other than the reader's (see
/// [`RtdeClient::sender`]).
#[derive(Debug)]
pub struct RtdeSender {
    stream: TcpStream,
    recipe: Recipe,
    timeout: Duration,
}

impl RtdeSender {
    /// Writes one input data package: one value per input variable, in recipe order.
    pub fn send(&mut self, values: &[Value]) -> Result<(), RtdeError> {
        let bytes = encode(&self.recipe.to_package(values)?)?;
        self.stream.write_all(&bytes).map_err(|e| match e.kind() {
            ErrorKind::WouldBlock | ErrorKind::TimedOut => RtdeError::Timeout {
                timeout: self.timeout,
            },
            _ => map_io(e),
        })
    }

    /// Closes the connection both ways (the reader then sees it end).
    pub fn shutdown(&self) {
        let _ = self.stream.shutdown(Shutdown::Both);
    }
}

fn unexpected(expected: u8, got: &Package) -> RtdeError {
    RtdeError::UnexpectedPackage {
        expected: expected as char,
        actual: got.type_char(),
    }
}

/// Connection-loss kinds become [`RtdeError::Disconnected`]; the rest stay I/O errors.
fn map_io(e: std::io::Error) -> RtdeError {
    match e.kind() {
        ErrorKind::ConnectionReset
        | ErrorKind::ConnectionAborted
        | ErrorKind::BrokenPipe
        | ErrorKind::UnexpectedEof
        | ErrorKind::NotConnected => RtdeError::Disconnected,
        _ => RtdeError::Io(e),
    }
}

fn recipe_from_reply(
    kind: RecipeKind,
    names: Vec<String>,
    reply: SetupReply,
) -> Result<Recipe, RtdeError> {
    if reply.types.len() != names.len() {
        // A failed setup may come back with fewer types; name what can be named first.
        if reply.recipe_id == 0 && reply.types.is_empty() {
            return Err(RtdeError::SetupRefused { recipe: kind });
        }
        return Err(RtdeError::SetupTypeCount {
            recipe: kind,
            requested: names.len(),
            returned: reply.types.len(),
        });
    }
    let pick = |wanted: VariableType| -> Vec<String> {
        names
            .iter()
            .zip(&reply.types)
            .filter(|(_, t)| **t == wanted)
            .map(|(n, _)| n.clone())
            .collect()
    };
    let not_found = pick(VariableType::NotFound);
    if !not_found.is_empty() {
        return Err(RtdeError::FieldsNotFound {
            recipe: kind,
            names: not_found,
        });
    }
    let in_use = pick(VariableType::InUse);
    if !in_use.is_empty() {
        return Err(RtdeError::FieldsInUse { names: in_use });
    }
    if reply.recipe_id == 0 {
        return Err(RtdeError::SetupRefused { recipe: kind });
    }
    let types = reply
        .types
        .iter()
        .filter_map(|t| match t {
            VariableType::Known(t) => Some(*t),
            VariableType::NotFound | VariableType::InUse => None,
        })
        .collect();
    Recipe::new(reply.recipe_id, names, types)
}
