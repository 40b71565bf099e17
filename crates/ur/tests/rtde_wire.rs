//! RTDE wire format: hand-written bytes of every package type, malformed input, and the
//! fuzz corpus.

// Test helpers outside `#[test]` functions panic on setup errors by design.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use ur::rtde::RtdeError;
use ur::rtde::protocol::{
    ControllerVersion, DataPackage, Direction, FieldType, MAX_PACKAGE_SIZE, MessageLevel, Package,
    Recipe, SetupReply, TextMessage, Value, VariableType, decode, encode,
};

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
