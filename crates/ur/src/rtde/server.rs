//! A small RTDE server for the simulator.

use std::collections::HashMap;
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::error::RtdeError;
use super::fields::FieldRegistry;
use super::protocol::{
    ControllerVersion, DataPackage, Direction, FieldType, MAX_PACKAGE_SIZE, MessageLevel,
    PROTOCOL_VERSION, Package, Recipe, SetupReply, TextMessage, Value, VariableType, decode,
    encode,
};

/// The highest output rate the server streams at; faster requests are capped (UR e-Series).
pub const MAX_FREQUENCY_HZ: f64 = 500.0;

/// How often blocked server threads look at the stop flag.
const POLL: Duration = Duration::from_millis(20);

/// The current value of every variable the server knows, which the simulator updates and
/// the server reads (outputs) and writes (inputs received from clients).
///
/// Every variable of the registry is present from the start (zero) and keeps its type:
/// [`set`](Self::set) rejects unknown names and values of the wrong type, so packing an
/// output recipe can never fail.
#[derive(Debug, Clone, PartialEq)]
pub struct StateTable {
    values: HashMap<String, Value>,
    inputs_received: u64,
}

impl StateTable {
    /// Every variable of the registry, at zero.
    pub fn new(registry: &FieldRegistry) -> Self {
        let values = registry
            .iter()
            .map(|(n, t)| (n.to_owned(), Value::zero(t)))
            .collect();
        Self {
            values,
            inputs_received: 0,
        }
    }

    /// Input data packages written into the table so far: a lock-step simulator steps once
    /// each time this grows.
    pub fn inputs_received(&self) -> u64 {
        self.inputs_received
    }

    /// A variable's current value.
    pub fn get(&self, name: &str) -> Option<Value> {
        self.values.get(name).copied()
    }

    /// Sets a variable, checking that it exists and keeps its type.
    pub fn set(&mut self, name: &str, value: Value) -> Result<(), RtdeError> {
        let slot = self
            .values
            .get_mut(name)
            .ok_or_else(|| RtdeError::UnknownField {
                name: name.to_owned(),
            })?;
        if slot.field_type() != value.field_type() {
            return Err(RtdeError::FieldTypeMismatch {
                name: name.to_owned(),
                expected: slot.field_type(),
                actual: value.field_type(),
            });
        }
        *slot = value;
        Ok(())
    }

    /// A `DOUBLE` variable (e.g. `input_double_register_0`).
    pub fn get_f64(&self, name: &str) -> Option<f64> {
        self.get(name).and_then(|v| v.as_f64())
    }

    /// An `INT32` variable.
    pub fn get_i32(&self, name: &str) -> Option<i32> {
        self.get(name).and_then(|v| v.as_i32())
    }

    /// A `UINT32` variable.
    pub fn get_u32(&self, name: &str) -> Option<u32> {
        self.get(name).and_then(|v| v.as_u32())
    }

    fn values_for(&self, recipe: &Recipe) -> Vec<Value> {
        recipe
            .names
            .iter()
            .zip(&recipe.types)
            .map(|(n, &t)| match self.values.get(n) {
                Some(v) if v.field_type() == t => *v,
                _ => Value::zero(t),
            })
            .collect()
    }
}

/// The table as shared between the simulator and the server.
pub type SharedState = Arc<Mutex<StateTable>>;

/// When data packages go out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamMode {
    /// Each started client gets packages from its own timer thread, at the frequency it
    /// asked for (capped at [`MAX_FREQUENCY_HZ`]).
    FreeRunning,
    /// Packages go out only when the simulator calls [`RtdeServer::publish`] (one per
    /// simulation step); the requested frequency is recorded but not used.
    LockStep,
}

/// Server settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ServerOptions {
    /// What `'v'` answers. ur_rtde picks 500 Hz for major > 3 and asks for `ft_raw_wrench`,
    /// `payload*` depending on the minor version.
    pub controller_version: ControllerVersion,
    /// Free-running or lock-step.
    pub mode: StreamMode,
    /// A client that does not take a package within this time is dropped.
    pub write_timeout: Duration,
    /// Inputs no client can claim (`IN_USE` to every setup), as a controller whose fieldbus
    /// adapter or URCap holds them answers: see [`fieldbus_inputs`].
    pub reserved_inputs: Vec<String>,
}

/// The input registers a UR controller's fieldbus adapters (EtherNet/IP, PROFINET, MODBUS)
/// and URCaps use: the integer and double registers 0–23. A cell with a PLC attached answers
/// `IN_USE` for them.
pub fn fieldbus_inputs() -> Vec<String> {
    (0..24)
        .flat_map(|i| {
            [
                format!("input_int_register_{i}"),
                format!("input_double_register_{i}"),
            ]
        })
        .collect()
}

/// The owner id of reserved inputs (connections count from 1).
const RESERVED_OWNER: u64 = 0;

impl Default for ServerOptions {
    /// PolyScope 5.12.1, free-running, 1 s write timeout, no reserved inputs.
    fn default() -> Self {
        Self {
            controller_version: ControllerVersion {
                major: 5,
                minor: 12,
                bugfix: 1,
                build: 0,
            },
            mode: StreamMode::FreeRunning,
            write_timeout: Duration::from_secs(1),
            reserved_inputs: Vec::new(),
        }
    }
}

/// A running RTDE server: one accept thread, one thread per client (plus one streaming
/// thread per client in [`StreamMode::FreeRunning`]). Dropping it (or [`shutdown`](Self::shutdown))
/// closes every connection and joins the threads.
#[derive(Debug)]
pub struct RtdeServer {
    shared: Arc<Shared>,
    local_addr: SocketAddr,
    accept_thread: Option<JoinHandle<()>>,
}

#[derive(Debug)]
struct Shared {
    registry: FieldRegistry,
    state: SharedState,
    options: ServerOptions,
    stop: AtomicBool,
    conns: Mutex<Vec<Arc<Conn>>>,
    /// Input variable → id of the connection that owns it.
    input_owners: Mutex<HashMap<String, u64>>,
    threads: Mutex<Vec<JoinHandle<()>>>,
    next_conn_id: AtomicU64,
}

#[derive(Debug)]
struct Conn {
    id: u64,
    /// Every write goes through this lock, so packages never interleave.
    writer: Mutex<TcpStream>,
    /// A handle for `shutdown` that needs no lock (a write may be blocked holding `writer`).
    socket: TcpStream,
    control: Mutex<StreamControl>,
    wake: Condvar,
    closed: AtomicBool,
}

#[derive(Debug, Default)]
struct StreamControl {
    output: Option<(Arc<Recipe>, f64)>,
    inputs: HashMap<u8, Recipe>,
    started: bool,
    next_recipe_id: u8,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl RtdeServer {
    /// Binds and starts accepting, free-running, with [`ServerOptions::default`].
    pub fn bind<A: ToSocketAddrs>(addr: A, registry: FieldRegistry) -> Result<Self, RtdeError> {
        Self::bind_with(addr, registry, ServerOptions::default())
    }

    /// Binds and starts accepting with the given options.
    pub fn bind_with<A: ToSocketAddrs>(
        addr: A,
        registry: FieldRegistry,
        options: ServerOptions,
    ) -> Result<Self, RtdeError> {
        if options.write_timeout.is_zero() {
            return Err(RtdeError::InvalidOption {
                name: "write_timeout",
                reason: "must be > 0".into(),
            });
        }
        let listener = TcpListener::bind(addr)?;
        listener.set_nonblocking(true)?;
        let local_addr = listener.local_addr()?;
        let state = Arc::new(Mutex::new(StateTable::new(&registry)));
        let reserved = options
            .reserved_inputs
            .iter()
            .map(|n| (n.clone(), RESERVED_OWNER))
            .collect();
        let shared = Arc::new(Shared {
            registry,
            state,
            options,
            stop: AtomicBool::new(false),
            conns: Mutex::new(Vec::new()),
            input_owners: Mutex::new(reserved),
            threads: Mutex::new(Vec::new()),
            next_conn_id: AtomicU64::new(1),
        });
        let accept_shared = Arc::clone(&shared);
        let accept_thread = std::thread::Builder::new()
            .name("rtde-accept".into())
            .spawn(move || accept_loop(&accept_shared, &listener))?;
        Ok(Self {
            shared,
            local_addr,
            accept_thread: Some(accept_thread),
        })
    }

    /// The bound address (useful after binding port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The table the simulator writes outputs into and reads inputs from.
    pub fn state(&self) -> SharedState {
        Arc::clone(&self.shared.state)
    }

    /// Sends one data package with the table's current values to every started client;
    /// returns how many got one. The lock-step API (one call per simulation step), but it
    /// works in free-running mode too (an extra package). A client whose socket fails is
    /// dropped.
    pub fn publish(&self) -> usize {
        let conns: Vec<Arc<Conn>> = lock(&self.shared.conns).clone();
        conns
            .iter()
            .filter(|c| send_data(&self.shared, c, None))
            .count()
    }

    /// Sends a text message (`'M'`, source `"RTDE"`) to every connected client, as a
    /// controller tells its clients what happened.
    pub fn send_text(&self, level: MessageLevel, message: &str) {
        let conns: Vec<Arc<Conn>> = lock(&self.shared.conns).clone();
        for conn in conns.iter().filter(|c| !c.closed.load(Ordering::SeqCst)) {
            send_text(conn, level, message);
        }
    }

    /// Connected clients.
    pub fn client_count(&self) -> usize {
        lock(&self.shared.conns)
            .iter()
            .filter(|c| !c.closed.load(Ordering::SeqCst))
            .count()
    }

    /// Clients that have sent `'S'` (and not `'P'`) with an output recipe.
    pub fn started_client_count(&self) -> usize {
        lock(&self.shared.conns)
            .iter()
            .filter(|c| {
                let ctl = lock(&c.control);
                !c.closed.load(Ordering::SeqCst) && ctl.started && ctl.output.is_some()
            })
            .count()
    }

    /// Stops accepting, closes every connection and joins every thread. Idempotent.
    pub fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        for conn in lock(&self.shared.conns).iter() {
            conn.close();
        }
        if let Some(t) = self.accept_thread.take() {
            let _ = t.join();
        }
        let threads: Vec<JoinHandle<()>> = lock(&self.shared.threads).drain(..).collect();
        for t in threads {
            let _ = t.join();
        }
    }
}

impl Drop for RtdeServer {
    fn drop(&mut self) {
        self.shutdown();
    }
}

impl Conn {
    fn close(&self) {
        self.closed.store(true, Ordering::SeqCst);
        let _ = self.socket.shutdown(Shutdown::Both);
        self.wake.notify_all();
    }

    fn write(&self, package: &Package) -> bool {
        let Ok(bytes) = encode(package) else {
            return false;
        };
        let ok = lock(&self.writer).write_all(&bytes).is_ok();
        if !ok {
            self.close();
        }
        ok
    }
}

fn accept_loop(shared: &Arc<Shared>, listener: &TcpListener) {
    while !shared.stop.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((stream, _)) => {
                if let Err(_e) = start_connection(shared, stream) {
                    // The connection could not be set up (socket options, thread spawn); drop it.
                }
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(5))
            }
            Err(_) => std::thread::sleep(POLL),
        }
    }
}

fn start_connection(shared: &Arc<Shared>, stream: TcpStream) -> std::io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_nodelay(true)?;
    stream.set_read_timeout(Some(POLL))?;
    stream.set_write_timeout(Some(shared.options.write_timeout))?;
    let reader = stream.try_clone()?;
    let socket = stream.try_clone()?;
    let conn = Arc::new(Conn {
        id: shared.next_conn_id.fetch_add(1, Ordering::SeqCst),
        writer: Mutex::new(stream),
        socket,
        control: Mutex::new(StreamControl {
            next_recipe_id: 1,
            ..StreamControl::default()
        }),
        wake: Condvar::new(),
        closed: AtomicBool::new(false),
    });
    lock(&shared.conns).push(Arc::clone(&conn));
    let mut handles = Vec::new();
    {
        let (shared, conn) = (Arc::clone(shared), Arc::clone(&conn));
        handles.push(
            std::thread::Builder::new()
                .name(format!("rtde-conn-{}", conn.id))
                .spawn(move || serve(&shared, &conn, reader))?,
        );
    }
    if shared.options.mode == StreamMode::FreeRunning {
        let (shared, conn) = (Arc::clone(shared), Arc::clone(&conn));
        handles.push(
            std::thread::Builder::new()
                .name(format!("rtde-stream-{}", conn.id))
                .spawn(move || stream_loop(&shared, &conn))?,
        );
    }
    let mut threads = lock(&shared.threads);
    threads.retain(|t| !t.is_finished());
    threads.extend(handles);
    Ok(())
}

/// Reads and answers one client's packages until it disconnects or the server stops.
fn serve(shared: &Shared, conn: &Conn, mut stream: TcpStream) {
    let mut buf = Vec::with_capacity(2 * MAX_PACKAGE_SIZE);
    let mut chunk = [0u8; MAX_PACKAGE_SIZE];
    'outer: while !shared.stop.load(Ordering::SeqCst) && !conn.closed.load(Ordering::SeqCst) {
        match stream.read(&mut chunk) {
            Ok(0) => break,
            Ok(n) => buf.extend_from_slice(chunk.get(..n).unwrap_or_default()),
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) =>
            {
                continue;
            }
            Err(_) => break,
        }
        loop {
            match decode(&buf, Direction::ToServer) {
                Ok(None) => break,
                Ok(Some((package, used))) => {
                    buf.drain(..used);
                    handle(shared, conn, package);
                }
                Err(e) => {
                    // The stream is out of step: say why, then hang up.
                    send_text(conn, MessageLevel::Exception, &e.to_string());
                    break 'outer;
                }
            }
        }
    }
    // The session's inputs are free before its socket closes: a client that waits for the
    // close (RtdeClient::disconnect) may claim them again at once.
    lock(&shared.input_owners).retain(|_, owner| *owner != conn.id);
    conn.close();
    lock(&shared.conns).retain(|c| c.id != conn.id);
}

fn send_text(conn: &Conn, level: MessageLevel, message: &str) {
    let mut message = message.to_owned();
    while message.len() > 255 {
        message.pop();
    }
    conn.write(&Package::TextMessage(TextMessage {
        message,
        source: "RTDE".into(),
        level,
    }));
}

fn handle(shared: &Shared, conn: &Conn, package: Package) {
    match package {
        Package::RequestProtocolVersion { version } => {
            conn.write(&Package::ProtocolVersionReply {
                accepted: version == PROTOCOL_VERSION,
            });
        }
        Package::GetUrControlVersion => {
            conn.write(&Package::UrControlVersion(
                shared.options.controller_version,
            ));
        }
        Package::SetupOutputs {
            frequency_hz,
            names,
        } => {
            let types: Vec<VariableType> = names
                .iter()
                .map(|n| {
                    shared
                        .registry
                        .output_type(n)
                        .map_or(VariableType::NotFound, VariableType::Known)
                })
                .collect();
            let known = known_types(&types);
            let size: usize = known.iter().flatten().map(|t| t.size()).sum();
            let usable = !names.is_empty()
                && frequency_hz.is_finite()
                && frequency_hz > 0.0
                && size + 4 <= MAX_PACKAGE_SIZE;
            let mut ctl = lock(&conn.control);
            let recipe_id = match (known, usable) {
                (Some(known), true) => match new_recipe_id(&mut ctl) {
                    Some(id) => {
                        let recipe = Recipe {
                            id,
                            names,
                            types: known,
                        };
                        ctl.output = Some((Arc::new(recipe), frequency_hz.min(MAX_FREQUENCY_HZ)));
                        id
                    }
                    None => 0,
                },
                _ => 0,
            };
            drop(ctl);
            conn.wake.notify_all();
            conn.write(&Package::SetupOutputsReply(SetupReply { recipe_id, types }));
        }
        Package::SetupInputs { names } => {
            let reply = setup_inputs(shared, conn, names);
            conn.write(&Package::SetupInputsReply(reply));
        }
        Package::Start => {
            // Hold the writer while flipping the flag, so the reply precedes any data package.
            let mut writer = lock(&conn.writer);
            let mut ctl = lock(&conn.control);
            let accepted = ctl.output.is_some() || !ctl.inputs.is_empty();
            ctl.started = accepted;
            drop(ctl);
            let ok = encode(&Package::StartReply { accepted })
                .is_ok_and(|b| writer.write_all(&b).is_ok());
            drop(writer);
            if ok {
                conn.wake.notify_all();
            } else {
                conn.close();
            }
        }
        Package::Pause => {
            // Same lock order as streaming: no data package can follow the reply.
            let mut writer = lock(&conn.writer);
            lock(&conn.control).started = false;
            let ok = encode(&Package::PauseReply { accepted: true })
                .is_ok_and(|b| writer.write_all(&b).is_ok());
            drop(writer);
            if !ok {
                conn.close();
            }
        }
        Package::Data(data) => receive_inputs(shared, conn, &data),
        Package::TextMessage(_) => {}
        // Replies never decode in the client-to-server direction.
        Package::ProtocolVersionReply { .. }
        | Package::UrControlVersion(_)
        | Package::SetupOutputsReply(_)
        | Package::SetupInputsReply(_)
        | Package::StartReply { .. }
        | Package::PauseReply { .. } => {}
    }
}

/// The types, if every one is known.
fn known_types(types: &[VariableType]) -> Option<Vec<FieldType>> {
    types
        .iter()
        .map(|t| match t {
            VariableType::Known(t) => Some(*t),
            VariableType::NotFound | VariableType::InUse => None,
        })
        .collect()
}

fn new_recipe_id(ctl: &mut StreamControl) -> Option<u8> {
    let id = ctl.next_recipe_id;
    ctl.next_recipe_id = id.checked_add(1)?;
    Some(id)
}

fn setup_inputs(shared: &Shared, conn: &Conn, names: Vec<String>) -> SetupReply {
    // Check and claim under one lock, so two clients cannot both get the same input.
    let mut owners = lock(&shared.input_owners);
    let types: Vec<VariableType> = names
        .iter()
        .map(|n| match shared.registry.input_type(n) {
            None => VariableType::NotFound,
            Some(_) if owners.get(n).is_some_and(|&o| o != conn.id) => VariableType::InUse,
            Some(t) => VariableType::Known(t),
        })
        .collect();
    let Some(known) = known_types(&types).filter(|_| !names.is_empty()) else {
        return SetupReply {
            recipe_id: 0,
            types,
        };
    };
    let mut ctl = lock(&conn.control);
    let Some(recipe_id) = new_recipe_id(&mut ctl) else {
        return SetupReply {
            recipe_id: 0,
            types,
        };
    };
    for n in &names {
        owners.insert(n.clone(), conn.id);
    }
    ctl.inputs.insert(
        recipe_id,
        Recipe {
            id: recipe_id,
            names,
            types: known,
        },
    );
    SetupReply { recipe_id, types }
}

fn receive_inputs(shared: &Shared, conn: &Conn, data: &DataPackage) {
    let unpacked = {
        let ctl = lock(&conn.control);
        match ctl.inputs.get(&data.recipe_id) {
            None => Err(format!(
                "data package for unknown input recipe {}",
                data.recipe_id
            )),
            Some(recipe) => recipe
                .unpack(&data.payload)
                .map(|values| (recipe.names.clone(), values))
                .map_err(|e| e.to_string()),
        }
    };
    match unpacked {
        Ok((names, values)) => {
            let mut state = lock(&shared.state);
            for (name, value) in names.iter().zip(values) {
                // Cannot fail: the recipe's types come from the registry the table was built from.
                let _ = state.set(name, value);
            }
            state.inputs_received += 1;
        }
        Err(message) => send_text(conn, MessageLevel::Error, &message),
    }
}

/// Sends one data package to `conn` if it is started with an output recipe. With
/// `only_recipe`, only if that recipe is still the current one (the streaming thread's
/// snapshot). Returns whether a package went out.
fn send_data(shared: &Shared, conn: &Conn, only_recipe: Option<&Arc<Recipe>>) -> bool {
    if conn.closed.load(Ordering::SeqCst) {
        return false;
    }
    let Some(recipe) = lock(&conn.control)
        .output
        .as_ref()
        .map(|(r, _)| Arc::clone(r))
    else {
        return false;
    };
    let values = lock(&shared.state).values_for(&recipe);
    let Ok(package) = recipe.to_package(&values) else {
        return false;
    };
    let Ok(bytes) = encode(&package) else {
        return false;
    };
    let mut writer = lock(&conn.writer);
    {
        let ctl = lock(&conn.control);
        let current = ctl.output.as_ref().is_some_and(|(r, _)| {
            Arc::ptr_eq(r, &recipe) && only_recipe.is_none_or(|o| Arc::ptr_eq(o, r))
        });
        if !(ctl.started && current) {
            return false;
        }
    }
    let ok = writer.write_all(&bytes).is_ok();
    drop(writer);
    if !ok {
        conn.close();
    }
    ok
}

/// The free-running timer of one client: a package every `1 / frequency` while started.
fn stream_loop(shared: &Shared, conn: &Conn) {
    let mut next: Option<Instant> = None;
    while !shared.stop.load(Ordering::SeqCst) && !conn.closed.load(Ordering::SeqCst) {
        let snapshot = {
            let ctl = lock(&conn.control);
            match (&ctl.output, ctl.started) {
                (Some((recipe, hz)), true) => Some((Arc::clone(recipe), *hz)),
                _ => {
                    next = None;
                    let _ = conn.wake.wait_timeout(ctl, POLL);
                    None
                }
            }
        };
        let Some((recipe, frequency_hz)) = snapshot else {
            continue;
        };
        let period = Duration::from_secs_f64(1.0 / frequency_hz);
        let now = Instant::now();
        // Keep an absolute schedule; after a stall of more than a period, restart it.
        let due = match next {
            Some(t) if now.saturating_duration_since(t) < period => t,
            _ => now,
        };
        if due > now {
            std::thread::sleep(due - now);
        }
        send_data(shared, conn, Some(&recipe));
        next = Some(due + period);
    }
}
