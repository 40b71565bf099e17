//! RTDE client ↔ server sessions over loopback: handshake, NOT_FOUND / IN_USE, rates,
//! lock-step, a server that dies mid-stream.

// Test helpers outside `#[test]` functions panic on setup errors by design.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use ur::rtde::client::{ConnectOptions, RtdeClient};
use ur::rtde::fields::{FieldRegistry, PIH_OUTPUTS};
use ur::rtde::protocol::{
    Direction, FieldType, MessageLevel, Package, Recipe, Value, VariableType, decode,
};
use ur::rtde::server::{RtdeServer, ServerOptions, StreamMode};
use ur::rtde::{RecipeKind, RtdeError};

// ---- sessions over loopback -----------------------------------------------------------------

fn options(outputs: &[&str], inputs: &[&str], frequency_hz: f64) -> ConnectOptions {
    ConnectOptions {
        frequency_hz,
        outputs: outputs.iter().map(|s| (*s).to_owned()).collect(),
        inputs: inputs.iter().map(|s| (*s).to_owned()).collect(),
        timeout: Duration::from_millis(500),
    }
}

fn server(mode: StreamMode) -> RtdeServer {
    let options = ServerOptions {
        mode,
        ..ServerOptions::default()
    };
    RtdeServer::bind_with("127.0.0.1:0", FieldRegistry::ur_e_series(), options).unwrap()
}

fn wait_until(what: &str, mut condition: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(5);
    while !condition() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn handshake_and_data_with_the_pih_fields() {
    let server = server(StreamMode::FreeRunning);
    {
        let state = server.state();
        let mut s = state.lock().unwrap();
        s.set(
            "actual_TCP_pose",
            Value::Vector6d([0.4, 0.1, 0.3, 0.0, 3.1, 0.0]),
        )
        .unwrap();
        s.set("safety_status_bits", Value::Uint32(1 << 2 | 1))
            .unwrap();
        s.set("robot_status_bits", Value::Uint32(0b11)).unwrap();
        s.set("robot_mode", Value::Int32(7)).unwrap();
        s.set("output_double_register_3", Value::Double(2.5))
            .unwrap();
        // The table keeps types and names.
        assert!(matches!(
            s.set("robot_mode", Value::Double(1.0)),
            Err(RtdeError::FieldTypeMismatch {
                expected: FieldType::Int32,
                actual: FieldType::Double,
                ..
            })
        ));
        assert!(matches!(
            s.set("nope", Value::Bool(true)),
            Err(RtdeError::UnknownField { .. })
        ));
    }
    let mut client = RtdeClient::connect(
        server.local_addr(),
        ConnectOptions {
            timeout: Duration::from_millis(500),
            ..ConnectOptions::default()
        },
    )
    .unwrap();
    assert_eq!(client.controller_version().major, 5);
    assert_eq!(client.output_recipe().names.len(), PIH_OUTPUTS.len());
    assert!(client.output_recipe().id > 0);
    let state = client.receive().unwrap();
    assert_eq!(
        state.actual_tcp_pose(),
        Some([0.4, 0.1, 0.3, 0.0, 3.1, 0.0])
    );
    assert_eq!(state.get_vector6("actual_TCP_pose").unwrap()[2], 0.3);
    assert_eq!(state.robot_mode(), Some(7));
    assert_eq!(state.output_double_register(3), Some(2.5));
    let safety = state.safety_status().unwrap();
    assert!(safety.protective_stop && safety.normal_mode && !safety.emergency_stop);
    assert!(state.robot_status().unwrap().program_running);
    assert!(matches!(
        state.get_u32("actual_TCP_pose"),
        Err(RtdeError::FieldTypeMismatch {
            expected: FieldType::Uint32,
            actual: FieldType::Vector6d,
            ..
        })
    ));
    assert!(matches!(
        state.get_f64("joint_temperatures"),
        Err(RtdeError::UnknownField { .. })
    ));
}

#[test]
fn not_found_and_in_use_are_named() {
    let server = server(StreamMode::FreeRunning);
    let addr = server.local_addr();
    let e = RtdeClient::connect(
        addr,
        options(&["timestamp", "bogus_a", "actual_q", "bogus_b"], &[], 125.0),
    )
    .unwrap_err();
    assert!(
        matches!(&e, RtdeError::FieldsNotFound { recipe: RecipeKind::Output, names } if names == &["bogus_a", "bogus_b"]),
        "{e}"
    );
    assert!(e.to_string().contains("bogus_a, bogus_b"));
    let e = RtdeClient::connect(
        addr,
        options(&["timestamp"], &["input_double_register_99"], 125.0),
    )
    .unwrap_err();
    assert!(
        matches!(&e, RtdeError::FieldsNotFound { recipe: RecipeKind::Input, names } if names == &["input_double_register_99"]),
        "{e}"
    );

    let inputs = ["input_double_register_0", "input_int_register_1"];
    let owner = RtdeClient::connect(addr, options(&["timestamp"], &inputs, 125.0)).unwrap();
    let e = RtdeClient::connect(
        addr,
        options(
            &["timestamp"],
            &["input_int_register_1", "input_int_register_2"],
            125.0,
        ),
    )
    .unwrap_err();
    assert!(
        matches!(&e, RtdeError::FieldsInUse { names } if names == &["input_int_register_1"]),
        "{e}"
    );
    // The owner leaving frees its inputs.
    drop(owner);
    wait_until("inputs released", || {
        RtdeClient::connect(addr, options(&["timestamp"], &inputs, 125.0)).is_ok()
    });
}

#[test]
fn a_client_that_disconnects_frees_its_inputs_for_the_next_connection_at_once() {
    // No wait between the two: disconnect returns once the server has closed the session,
    // which it does after releasing the inputs (a dropped UrRobot closes this way; a rerun or
    // the next test connects straight after).
    let server = server(StreamMode::FreeRunning);
    let inputs = ["input_double_register_24", "input_int_register_24"];
    for round in 0..50 {
        let client =
            RtdeClient::connect(server.local_addr(), options(&["timestamp"], &inputs, 500.0))
                .unwrap_or_else(|e| panic!("round {round}: {e}"));
        assert!(client.disconnect(Duration::from_secs(2)), "round {round}");
    }
}

#[test]
fn connecting_after_release_waits_for_a_session_that_is_ending_and_not_for_one_that_stays() {
    let server = server(StreamMode::FreeRunning);
    let inputs = ["input_double_register_24"];
    let connect = |within_ms: u64| {
        RtdeClient::connect_after_release(
            server.local_addr(),
            options(&["timestamp"], &inputs, 125.0),
            Duration::from_millis(within_ms),
        )
    };
    // A holder that leaves 100 ms later (with no goodbye, its socket just shut): claimed once
    // the server has let go.
    let holder = connect(0).unwrap();
    let leaving = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(100));
        drop(holder);
    });
    let start = Instant::now();
    let claimed = connect(2000).unwrap();
    assert!(start.elapsed() >= Duration::from_millis(90));
    leaving.join().unwrap();
    // A holder that stays: IN_USE, named, once the window has passed.
    let start = Instant::now();
    let e = connect(200).unwrap_err();
    assert!(
        matches!(&e, RtdeError::FieldsInUse { names } if names == &["input_double_register_24"]),
        "{e}"
    );
    assert!(start.elapsed() >= Duration::from_millis(200));
    drop(claimed);
}

#[test]
fn data_streams_at_about_the_requested_frequency_capped_at_500_hz() {
    let server = server(StreamMode::FreeRunning);
    let mut client =
        RtdeClient::connect(server.local_addr(), options(&["timestamp"], &[], 100.0)).unwrap();
    client.receive().unwrap();
    let start = Instant::now();
    for _ in 0..50 {
        client.receive().unwrap();
    }
    let elapsed_s = start.elapsed().as_secs_f64();
    // Never faster than asked (a load on the machine can only slow the stream down); the
    // upper bound only catches a pacing an order of magnitude off (10 Hz would take 5 s), not
    // a busy machine's jitter, which a tight window (once 0.40-0.70 s) turned into flakes.
    assert!(
        (0.45..2.5).contains(&elapsed_s),
        "50 packages at 100 Hz took {elapsed_s} s"
    );

    let mut fast =
        RtdeClient::connect(server.local_addr(), options(&["timestamp"], &[], 2000.0)).unwrap();
    fast.receive().unwrap();
    let start = Instant::now();
    for _ in 0..100 {
        fast.receive().unwrap();
    }
    let elapsed_s = start.elapsed().as_secs_f64();
    assert!(
        elapsed_s > 0.18,
        "100 packages took {elapsed_s} s: faster than 500 Hz"
    );
}

#[test]
fn inputs_arrive_in_the_servers_table() {
    let server = server(StreamMode::FreeRunning);
    let inputs = [
        "input_double_register_3",
        "input_int_register_2",
        "input_bit_registers0_to_31",
    ];
    let mut client =
        RtdeClient::connect(server.local_addr(), options(&["timestamp"], &inputs, 125.0)).unwrap();
    assert_eq!(
        client.input_recipe().unwrap().types,
        [FieldType::Double, FieldType::Int32, FieldType::Uint32]
    );
    client
        .send(&[Value::Double(1.5), Value::Int32(-7), Value::Uint32(0b101)])
        .unwrap();
    let state = server.state();
    wait_until("inputs in the table", || {
        let s = state.lock().unwrap();
        s.get_f64("input_double_register_3") == Some(1.5)
            && s.get_i32("input_int_register_2") == Some(-7)
            && s.get_u32("input_bit_registers0_to_31") == Some(0b101)
    });
    // The inputs can be read back as outputs, like on the robot.
    let mut reader = RtdeClient::connect(
        server.local_addr(),
        options(&["input_double_register_3"], &[], 125.0),
    )
    .unwrap();
    assert_eq!(
        reader
            .receive()
            .unwrap()
            .get_f64("input_double_register_3")
            .unwrap(),
        1.5
    );
    // Wrong values are caught before they are sent.
    assert!(matches!(
        client.send(&[Value::Double(1.0)]),
        Err(RtdeError::ValueCount {
            expected: 3,
            actual: 1,
            ..
        })
    ));
    let mut no_inputs =
        RtdeClient::connect(server.local_addr(), options(&["timestamp"], &[], 125.0)).unwrap();
    assert!(matches!(no_inputs.send(&[]), Err(RtdeError::NoInputRecipe)));
}

#[test]
fn lock_step_watchdog_publish_pause_and_reconnect() {
    let server = server(StreamMode::LockStep);
    let mut client = RtdeClient::connect(
        server.local_addr(),
        ConnectOptions {
            timeout: Duration::from_millis(150),
            ..options(&["timestamp"], &["input_double_register_0"], 500.0)
        },
    )
    .unwrap();
    wait_until("client started", || server.started_client_count() == 1);
    // Nothing published: the watchdog fires.
    let start = Instant::now();
    assert!(matches!(client.receive(), Err(RtdeError::Timeout { .. })));
    assert!(start.elapsed() >= Duration::from_millis(140));
    // One package per publish, with the current table.
    for step in 1..=3 {
        server
            .state()
            .lock()
            .unwrap()
            .set("timestamp", Value::Double(0.002 * f64::from(step)))
            .unwrap();
        assert_eq!(server.publish(), 1);
        assert_eq!(
            client.receive().unwrap().timestamp_s(),
            Some(0.002 * f64::from(step))
        );
    }
    assert!(matches!(client.receive(), Err(RtdeError::Timeout { .. })));
    // Paused: publish reaches nobody.
    client.pause().unwrap();
    assert_eq!(server.publish(), 0);
    client.resume().unwrap();
    assert_eq!(server.publish(), 1);
    client.receive().unwrap();
    // Reconnect re-runs the handshake; the old connection's inputs are released first.
    for _ in 0..5 {
        client.reconnect().unwrap();
    }
    wait_until("reconnected client started", || {
        server.started_client_count() == 1
    });
    assert_eq!(server.publish(), 1);
    client.receive().unwrap();
    assert!(client.input_recipe().is_some());
}

#[test]
fn server_killed_mid_stream_gives_disconnected_or_timeout() {
    let mut server = server(StreamMode::FreeRunning);
    let mut client =
        RtdeClient::connect(server.local_addr(), options(PIH_OUTPUTS, &[], 500.0)).unwrap();
    for _ in 0..10 {
        client.receive().unwrap();
    }
    server.shutdown();
    let error = (0..10_000)
        .find_map(|_| client.receive().err())
        .expect("receive never failed");
    assert!(
        matches!(error, RtdeError::Disconnected | RtdeError::Timeout { .. }),
        "{error}"
    );
    // Reconnecting to a dead server fails with an error, not a panic.
    assert!(client.reconnect().is_err());
}

#[test]
fn refused_version_and_bad_options_are_errors() {
    // A fake server that refuses every protocol version.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let fake = std::thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        let mut buf = [0u8; 5];
        s.read_exact(&mut buf).unwrap();
        assert_eq!(buf, [0x00, 0x05, b'V', 0x00, 0x02]);
        s.write_all(&[0x00, 0x04, b'V', 0x00]).unwrap();
    });
    let e = RtdeClient::connect(addr, options(&["timestamp"], &[], 125.0)).unwrap_err();
    assert!(matches!(e, RtdeError::VersionRefused { version: 2 }), "{e}");
    fake.join().unwrap();

    assert!(matches!(
        RtdeClient::connect(addr, options(&["timestamp"], &[], f64::NAN)),
        Err(RtdeError::InvalidOption {
            name: "frequency_hz",
            ..
        })
    ));
    assert!(matches!(
        RtdeClient::connect(addr, options(&[], &[], 125.0)),
        Err(RtdeError::InvalidOption {
            name: "outputs",
            ..
        })
    ));
}

#[test]
fn garbage_from_a_client_gets_an_exception_message_and_a_hang_up() {
    let server = server(StreamMode::FreeRunning);
    let mut raw = TcpStream::connect(server.local_addr()).unwrap();
    raw.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    raw.write_all(&[0x00, 0x03, b'X']).unwrap();
    let mut bytes = Vec::new();
    raw.read_to_end(&mut bytes).unwrap(); // ends: the server hung up
    let (package, _) = decode(&bytes, Direction::ToClient).unwrap().unwrap();
    let Package::TextMessage(m) = package else {
        panic!("{package:?}")
    };
    assert_eq!(m.level, MessageLevel::Exception);
    assert!(
        m.message.contains("unknown package type 0x58"),
        "{}",
        m.message
    );
}

/// What ur_rtde's `RTDEReceiveInterface` sends, byte for byte (its `rtde.cpp`): `'V'` with
/// version 2, `'v'`, `'O'` at 500 Hz with its default variable list, each name followed by a
/// comma, then `'S'`. Our server must accept all of it and know every variable.
#[test]
fn ur_rtde_receive_interface_can_connect() {
    let server = server(StreamMode::FreeRunning);
    let mut raw = TcpStream::connect(server.local_addr()).unwrap();
    raw.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut buf = Vec::new();
    let mut read_reply = |raw: &mut TcpStream| -> Package {
        loop {
            if let Some((p, used)) = decode(&buf, Direction::ToClient).unwrap() {
                buf.drain(..used);
                return p;
            }
            let mut chunk = [0u8; 4096];
            let n = raw.read(&mut chunk).unwrap();
            assert!(n > 0, "server hung up");
            buf.extend_from_slice(&chunk[..n]);
        }
    };

    raw.write_all(&[0x00, 0x05, b'V', 0x00, 0x02]).unwrap();
    assert_eq!(
        read_reply(&mut raw),
        Package::ProtocolVersionReply { accepted: true }
    );
    raw.write_all(&[0x00, 0x03, b'v']).unwrap();
    let Package::UrControlVersion(v) = read_reply(&mut raw) else {
        panic!()
    };
    // ur_rtde: major > 3 → 500 Hz; 5.9+ adds ft_raw_wrench; 5.5.1+ payload, payload_cog;
    // 5.11+ payload_inertia; 3.4+ the lower-range output registers 2, 12–19.
    assert!(v.major == 5 && v.minor >= 11 && v.bugfix >= 1);
    let mut names: Vec<String> = [
        "timestamp",
        "target_q",
        "target_qd",
        "target_qdd",
        "target_current",
        "target_moment",
        "actual_q",
        "actual_qd",
        "actual_current",
        "joint_control_output",
        "actual_TCP_pose",
        "actual_TCP_speed",
        "actual_TCP_force",
        "target_TCP_pose",
        "target_TCP_speed",
        "actual_digital_input_bits",
        "joint_temperatures",
        "actual_execution_time",
        "robot_mode",
        "joint_mode",
        "safety_mode",
        "actual_tool_accelerometer",
        "speed_scaling",
        "target_speed_fraction",
        "actual_momentum",
        "actual_main_voltage",
        "actual_robot_voltage",
        "actual_robot_current",
        "actual_joint_voltage",
        "actual_digital_output_bits",
        "runtime_state",
        "standard_analog_input0",
        "standard_analog_input1",
        "standard_analog_output0",
        "standard_analog_output1",
        "robot_status_bits",
        "safety_status_bits",
        "ft_raw_wrench",
        "payload",
        "payload_cog",
        "payload_inertia",
        "output_int_register_2",
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    names.extend((12..=19).map(|i| format!("output_int_register_{i}")));
    names.extend((12..=19).map(|i| format!("output_double_register_{i}")));
    let mut payload = 500.0f64.to_be_bytes().to_vec();
    for n in &names {
        payload.extend_from_slice(n.as_bytes());
        payload.push(b',');
    }
    let mut package = ((payload.len() + 3) as u16).to_be_bytes().to_vec();
    package.push(b'O');
    package.extend_from_slice(&payload);
    raw.write_all(&package).unwrap();
    let Package::SetupOutputsReply(reply) = read_reply(&mut raw) else {
        panic!()
    };
    assert_eq!(reply.types.len(), names.len());
    assert!(reply.recipe_id > 0);
    let registry = FieldRegistry::ur_e_series();
    for (n, t) in names.iter().zip(&reply.types) {
        assert_eq!(
            *t,
            VariableType::Known(registry.output_type(n).unwrap()),
            "{n}"
        );
    }
    // The types ur_rtde's RobotState parses these as.
    let type_of = |name: &str| reply.types[names.iter().position(|n| n == name).unwrap()];
    assert_eq!(
        type_of("actual_tool_accelerometer"),
        VariableType::Known(FieldType::Vector3d)
    );
    assert_eq!(
        type_of("payload_cog"),
        VariableType::Known(FieldType::Vector3d)
    );
    assert_eq!(
        type_of("joint_mode"),
        VariableType::Known(FieldType::Vector6Int32)
    );
    assert_eq!(
        type_of("actual_digital_input_bits"),
        VariableType::Known(FieldType::Uint64)
    );
    assert_eq!(type_of("payload"), VariableType::Known(FieldType::Double));

    raw.write_all(&[0x00, 0x03, b'S']).unwrap();
    assert_eq!(read_reply(&mut raw), Package::StartReply { accepted: true });
    let Package::Data(data) = read_reply(&mut raw) else {
        panic!()
    };
    assert_eq!(data.recipe_id, reply.recipe_id);
    let types: Vec<FieldType> = reply
        .types
        .iter()
        .map(|t| match t {
            VariableType::Known(t) => *t,
            _ => unreachable!(),
        })
        .collect();
    let recipe = Recipe::new(reply.recipe_id, names, types).unwrap();
    assert_eq!(
        recipe.unpack_package(&data).unwrap().len(),
        recipe.names.len()
    );
}
