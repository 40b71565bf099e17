//! RTDE: the wire format against hand-written bytes, malformed input, the fuzz corpus, and
//! client ↔ server sessions over loopback.

// Test helpers outside `#[test]` functions panic on setup errors by design.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::time::{Duration, Instant};

use control::rtde::client::{ConnectOptions, RtdeClient};
use control::rtde::fields::{FieldRegistry, PIH_OUTPUTS};
use control::rtde::protocol::{
    ControllerVersion, DataPackage, Direction, FieldType, MAX_PACKAGE_SIZE, MessageLevel, Package,
    Recipe, SetupReply, TextMessage, Value, VariableType, decode, encode,
};
use control::rtde::server::{RtdeServer, ServerOptions, StreamMode};
use control::rtde::{RecipeKind, RtdeError};

// ---- wire format ----------------------------------------------------------------------------

fn cat(parts: &[&[u8]]) -> Vec<u8> {
    parts.concat()
}

/// `(direction, package, its bytes written out by hand from the spec)`.
fn recorded() -> Vec<(Direction, Package, Vec<u8>)> {
    use Direction::{ToClient, ToServer};
    vec![
        (
            ToServer,
            Package::RequestProtocolVersion { version: 2 },
            vec![0x00, 0x05, b'V', 0x00, 0x02],
        ),
        (
            ToClient,
            Package::ProtocolVersionReply { accepted: true },
            vec![0x00, 0x04, b'V', 0x01],
        ),
        (
            ToClient,
            Package::ProtocolVersionReply { accepted: false },
            vec![0x00, 0x04, b'V', 0x00],
        ),
        (
            ToServer,
            Package::GetUrControlVersion,
            vec![0x00, 0x03, b'v'],
        ),
        (
            ToClient,
            Package::UrControlVersion(ControllerVersion {
                major: 5,
                minor: 12,
                bugfix: 1,
                build: 12345,
            }),
            vec![
                0x00, 0x13, b'v', //
                0x00, 0x00, 0x00, 0x05, //
                0x00, 0x00, 0x00, 0x0c, //
                0x00, 0x00, 0x00, 0x01, //
                0x00, 0x00, 0x30, 0x39,
            ],
        ),
        (
            ToClient,
            Package::TextMessage(TextMessage {
                message: "hi".into(),
                source: "sim".into(),
                level: MessageLevel::Warning,
            }),
            vec![
                0x00, 0x0b, b'M', 0x02, b'h', b'i', 0x03, b's', b'i', b'm', 0x02,
            ],
        ),
        (
            ToServer,
            Package::TextMessage(TextMessage {
                message: String::new(),
                source: "c".into(),
                level: MessageLevel::Exception,
            }),
            vec![0x00, 0x07, b'M', 0x00, 0x01, b'c', 0x00],
        ),
        (
            ToServer,
            Package::SetupOutputs {
                frequency_hz: 500.0,
                names: vec!["timestamp".into(), "actual_q".into()],
            },
            cat(&[
                &[0x00, 0x1d, b'O'],
                &[0x40, 0x7f, 0x40, 0x00, 0x00, 0x00, 0x00, 0x00], // 500.0
                b"timestamp,actual_q",
            ]),
        ),
        (
            ToClient,
            Package::SetupOutputsReply(SetupReply {
                recipe_id: 1,
                types: vec![
                    VariableType::Known(FieldType::Double),
                    VariableType::Known(FieldType::Vector6d),
                ],
            }),
            cat(&[&[0x00, 0x13, b'O', 0x01], b"DOUBLE,VECTOR6D"]),
        ),
        (
            ToClient,
            Package::SetupOutputsReply(SetupReply {
                recipe_id: 0,
                types: vec![
                    VariableType::Known(FieldType::Double),
                    VariableType::NotFound,
                ],
            }),
            cat(&[&[0x00, 0x14, b'O', 0x00], b"DOUBLE,NOT_FOUND"]),
        ),
        (
            ToServer,
            Package::SetupInputs {
                names: vec!["input_int_register_0".into()],
            },
            cat(&[&[0x00, 0x17, b'I'], b"input_int_register_0"]),
        ),
        (
            ToClient,
            Package::SetupInputsReply(SetupReply {
                recipe_id: 2,
                types: vec![VariableType::Known(FieldType::Int32)],
            }),
            cat(&[&[0x00, 0x09, b'I', 0x02], b"INT32"]),
        ),
        (
            ToClient,
            Package::SetupInputsReply(SetupReply {
                recipe_id: 0,
                types: vec![VariableType::InUse],
            }),
            cat(&[&[0x00, 0x0a, b'I', 0x00], b"IN_USE"]),
        ),
        (ToServer, Package::Start, vec![0x00, 0x03, b'S']),
        (
            ToClient,
            Package::StartReply { accepted: true },
            vec![0x00, 0x04, b'S', 0x01],
        ),
        (ToServer, Package::Pause, vec![0x00, 0x03, b'P']),
        (
            ToClient,
            Package::PauseReply { accepted: true },
            vec![0x00, 0x04, b'P', 0x01],
        ),
        (
            ToClient,
            Package::Data(DataPackage {
                recipe_id: 1,
                payload: vec![
                    0x3f, 0xf0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // 1.0
                    0xff, 0xff, 0xff, 0xfe, // -2
                ],
            }),
            vec![
                0x00, 0x10, b'U', 0x01, //
                0x3f, 0xf0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, //
                0xff, 0xff, 0xff, 0xfe,
            ],
        ),
        (
            ToServer,
            Package::Data(DataPackage {
                recipe_id: 7,
                payload: vec![0x01],
            }),
            vec![0x00, 0x05, b'U', 0x07, 0x01],
        ),
    ]
}

#[test]
fn recorded_bytes_decode_and_encode_exactly() {
    for (direction, package, bytes) in recorded() {
        assert_eq!(encode(&package).unwrap(), bytes, "encode {package:?}");
        let (decoded, used) = decode(&bytes, direction).unwrap().unwrap();
        assert_eq!(decoded, package);
        assert_eq!(used, bytes.len());
    }
}

#[test]
fn every_package_type_round_trips_in_both_directions() {
    let mut seen = std::collections::HashSet::new();
    for (direction, package, _) in recorded() {
        seen.insert((direction, package.type_char()));
        let bytes = encode(&package).unwrap();
        // Streamed one byte at a time, the decoder waits, then yields the package.
        for n in 0..bytes.len() {
            assert!(decode(&bytes[..n], direction).unwrap().is_none());
        }
        assert_eq!(decode(&bytes, direction).unwrap().unwrap().0, package);
    }
    for direction in [Direction::ToServer, Direction::ToClient] {
        for t in ['V', 'v', 'M', 'O', 'I', 'S', 'P', 'U'] {
            assert!(
                seen.contains(&(direction, t)),
                "no round trip of '{t}' {direction}"
            );
        }
    }
}

#[test]
fn recipe_round_trips_every_field_type() {
    let values = [
        Value::Bool(true),
        Value::Uint8(200),
        Value::Uint32(u32::MAX),
        Value::Uint64(u64::MAX - 1),
        Value::Int32(i32::MIN),
        Value::Double(-0.125),
        Value::Vector3d([1.0, -2.0, 3.5]),
        Value::Vector6d([0.1, 0.2, 0.3, -0.4, 0.5, 6.0]),
        Value::Vector6Int32([-1, 2, -3, 4, -5, 6]),
        Value::Vector6Uint32([1, 2, 3, 4, 5, u32::MAX]),
    ];
    let types: Vec<FieldType> = values.iter().map(Value::field_type).collect();
    assert_eq!(types, FieldType::ALL);
    let names = types.iter().map(|t| t.name().to_lowercase()).collect();
    let recipe = Recipe::new(9, names, types).unwrap();
    let Package::Data(data) = recipe.to_package(&values).unwrap() else {
        panic!()
    };
    assert_eq!(
        data.payload.len(),
        1 + 1 + 4 + 8 + 4 + 8 + 24 + 48 + 24 + 24
    );
    let bytes = encode(&Package::Data(data)).unwrap();
    let (Package::Data(back), _) = decode(&bytes, Direction::ToClient).unwrap().unwrap() else {
        panic!()
    };
    assert_eq!(recipe.unpack_package(&back).unwrap(), values);
}

#[test]
fn malformed_input_gives_the_right_typed_errors() {
    use Direction::{ToClient, ToServer};
    let err = |bytes: &[u8], d| decode(bytes, d).unwrap_err();

    assert!(matches!(
        err(&[0x00, 0x02, b'V'], ToServer),
        RtdeError::PackageTooSmall { size: 2 }
    ));
    assert!(matches!(
        err(&[0x00, 0x00], ToServer),
        RtdeError::PackageTooSmall { size: 0 }
    ));
    // Oversized: rejected from the size bytes alone, without waiting for the payload.
    assert!(matches!(
        err(&[0x10, 0x01], ToClient),
        RtdeError::PackageTooLarge {
            size: 4097,
            max: MAX_PACKAGE_SIZE
        }
    ));
    assert!(matches!(
        err(&[0xff, 0xff, b'U'], ToClient),
        RtdeError::PackageTooLarge { size: 65535, .. }
    ));
    // Unknown type: rejected from the header alone.
    assert!(matches!(
        err(&[0x00, 0x10, b'X'], ToServer),
        RtdeError::UnknownPackageType { type_byte: b'X' }
    ));
    assert!(matches!(
        err(&[0x00, 0x03, 0x00], ToClient),
        RtdeError::UnknownPackageType { type_byte: 0 }
    ));
    // Fixed-size payloads.
    assert!(matches!(
        err(&[0x00, 0x04, b'V', 0x02], ToServer),
        RtdeError::PayloadLength {
            package: 'V',
            direction: ToServer,
            expected: 2,
            actual: 1
        }
    ));
    assert!(matches!(
        err(&[0x00, 0x05, b'V', 0x00, 0x02], ToClient),
        RtdeError::PayloadLength {
            package: 'V',
            direction: ToClient,
            expected: 1,
            actual: 2
        }
    ));
    assert!(matches!(
        err(&[0x00, 0x04, b'v', 0x00], ToClient),
        RtdeError::PayloadLength {
            package: 'v',
            expected: 16,
            actual: 1,
            ..
        }
    ));
    assert!(matches!(
        err(&[0x00, 0x04, b'S', 0x01], ToServer),
        RtdeError::PayloadLength { package: 'S', .. }
    ));
    assert!(matches!(
        err(&[0x00, 0x03, b'P'], ToClient),
        RtdeError::PayloadLength { package: 'P', .. }
    ));
    assert!(matches!(
        err(&[0x00, 0x03, b'U'], ToClient),
        RtdeError::Truncated {
            package: 'U',
            field: "recipe_id",
            ..
        }
    ));
    assert!(matches!(
        err(&[0x00, 0x04, b'S', 0x02], ToClient),
        RtdeError::InvalidBool {
            package: 'S',
            value: 2,
            ..
        }
    ));
    // Truncated and trailing fields inside a payload.
    assert!(matches!(
        err(&[0x00, 0x06, b'M', 0x05, b'h', b'i'], ToClient),
        RtdeError::Truncated {
            package: 'M',
            field: "message",
            needed: 5,
            available: 2
        }
    ));
    assert!(matches!(
        err(&[0x00, 0x07, b'M', 0x00, 0x00, 0x01, 0x09], ToClient),
        RtdeError::TrailingBytes {
            package: 'M',
            extra: 1
        }
    ));
    assert!(matches!(
        err(&[0x00, 0x05, b'M', 0x00, 0x00], ToClient),
        RtdeError::Truncated {
            package: 'M',
            field: "warning_level",
            ..
        }
    ));
    assert!(matches!(
        err(&[0x00, 0x07, b'O', 0x40, 0x7f, 0x40, 0x00], ToServer),
        RtdeError::Truncated {
            package: 'O',
            field: "output_frequency",
            needed: 8,
            available: 4
        }
    ));
    // Bad UTF-8 and bad type names.
    assert!(matches!(
        err(&[0x00, 0x08, b'M', 0x02, 0xff, 0xfe, 0x00, 0x02], ToClient),
        RtdeError::InvalidUtf8 {
            package: 'M',
            field: "message"
        }
    ));
    assert!(matches!(
        err(&[0x00, 0x05, b'I', 0xc3, 0x28], ToServer),
        RtdeError::InvalidUtf8 {
            package: 'I',
            field: "variable_names"
        }
    ));
    let bytes = cat(&[&[0x00, 0x10, b'O', 0x01], b"DOUBLE,FLOAT"]);
    assert!(
        matches!(err(&bytes, ToClient), RtdeError::UnknownFieldType { name } if name == "FLOAT")
    );
    // Messages name what was wrong.
    let text = err(&[0x00, 0x06, b'M', 0x05, b'h', b'i'], ToClient).to_string();
    assert!(text.contains("'M'") && text.contains("message"), "{text}");
}

/// A tiny deterministic PRNG (xorshift64*), so the test needs no extra crate.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
}

#[test]
fn decoder_never_panics_on_garbage_truncations_or_mutations() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let directions = [Direction::ToServer, Direction::ToClient];
    let recipe = Recipe::new(
        1,
        vec!["a".into(), "b".into(), "c".into()],
        vec![FieldType::Bool, FieldType::Vector6d, FieldType::Uint64],
    )
    .unwrap();
    for _ in 0..20_000 {
        let len = (rng.next() % 64) as usize;
        let mut bytes: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
        // Half the time, make the header plausible so the payload parsers get exercised.
        if len >= 3 && rng.next().is_multiple_of(2) {
            bytes[0] = 0;
            bytes[1] = len as u8;
            bytes[2] = b"VvMOISPU"[(rng.next() % 8) as usize];
        }
        for d in directions {
            let _ = decode(&bytes, d);
        }
        let _ = recipe.unpack(&bytes);
    }
    for (_, package, bytes) in recorded() {
        for d in directions {
            for n in 0..=bytes.len() {
                let _ = decode(&bytes[..n], d);
            }
            for i in 0..bytes.len() {
                let mut mutated = bytes.clone();
                mutated[i] ^= 1 << (rng.next() % 8);
                let _ = decode(&mutated, d);
            }
        }
        let _ = package;
    }
}

#[test]
fn fuzz_corpus_decodes_as_its_file_names_say() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus/rtde_decode");
    let mut count = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let bytes = std::fs::read(&path).unwrap();
        count += 1;
        // Decode the file as a stream of packages, each direction.
        let stream = |d: Direction| -> Result<Option<usize>, RtdeError> {
            let mut rest = &bytes[..];
            let mut packages = 0;
            while !rest.is_empty() {
                match decode(rest, d)? {
                    None => return Ok(None),
                    Some((_, used)) => {
                        rest = &rest[used..];
                        packages += 1;
                    }
                }
            }
            Ok(Some(packages))
        };
        let (to_server, to_client) = (stream(Direction::ToServer), stream(Direction::ToClient));
        if name.starts_with("valid_to_server_") {
            assert!(
                matches!(to_server, Ok(Some(n)) if n > 0),
                "{name}: {to_server:?}"
            );
        } else if name.starts_with("valid_to_client_") {
            assert!(
                matches!(to_client, Ok(Some(n)) if n > 0),
                "{name}: {to_client:?}"
            );
        } else if name.starts_with("valid_") {
            assert!(
                matches!(to_server, Ok(Some(n)) if n > 0),
                "{name}: {to_server:?}"
            );
            assert!(
                matches!(to_client, Ok(Some(n)) if n > 0),
                "{name}: {to_client:?}"
            );
        } else if name.starts_with("bad_") {
            assert!(
                to_server.is_err() && to_client.is_err(),
                "{name}: {to_server:?} {to_client:?}"
            );
        } else if name.starts_with("partial_") {
            assert!(
                matches!(to_server, Ok(None)) && matches!(to_client, Ok(None)),
                "{name}"
            );
        }
    }
    assert!(count >= 20, "corpus has only {count} files");
}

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
    assert!(
        (0.40..0.70).contains(&elapsed_s),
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
