//! The wire format: framing and package types here, field types and values in `value`,
//! recipes in `recipe`.
//!
//! Everything here is pure (no I/O) and never panics, whatever the input. (Over 700 lines
//! with a reason: every package type's encoder and decoder side by side, some 600 lines, then
//! their unit tests.)

use std::fmt;

use super::error::RtdeError;

mod recipe;
mod value;

pub use recipe::Recipe;
pub use value::{FieldType, Value};

/// The RTDE TCP port on a UR controller.
pub const RTDE_PORT: u16 = 30004;
/// The protocol version this module speaks.
pub const PROTOCOL_VERSION: u16 = 2;
/// Bytes in a package header: `u16` size + `u8` type.
pub const HEADER_SIZE: usize = 3;
/// The largest package the decoder accepts (and the encoder produces), header included.
pub const MAX_PACKAGE_SIZE: usize = 4096;
/// The type name a server answers for a variable it does not know.
pub const NOT_FOUND: &str = "NOT_FOUND";
/// The type name a server answers for an input another client owns.
pub const IN_USE: &str = "IN_USE";

/// The package type bytes (ASCII letters).
pub mod package_type {
    /// `RTDE_REQUEST_PROTOCOL_VERSION`.
    pub const REQUEST_PROTOCOL_VERSION: u8 = b'V';
    /// `RTDE_GET_URCONTROL_VERSION`.
    pub const GET_URCONTROL_VERSION: u8 = b'v';
    /// `RTDE_TEXT_MESSAGE`.
    pub const TEXT_MESSAGE: u8 = b'M';
    /// `RTDE_DATA_PACKAGE`.
    pub const DATA_PACKAGE: u8 = b'U';
    /// `RTDE_CONTROL_PACKAGE_SETUP_OUTPUTS`.
    pub const SETUP_OUTPUTS: u8 = b'O';
    /// `RTDE_CONTROL_PACKAGE_SETUP_INPUTS`.
    pub const SETUP_INPUTS: u8 = b'I';
    /// `RTDE_CONTROL_PACKAGE_START`.
    pub const START: u8 = b'S';
    /// `RTDE_CONTROL_PACKAGE_PAUSE`.
    pub const PAUSE: u8 = b'P';
}

/// Which way a package travels. The same type letter has different payloads each way
/// (`'V'` carries a `u16` version to the server and a `u8` answer back), so decoding needs it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// Client → server (requests, input data).
    ToServer,
    /// Server → client (replies, output data).
    ToClient,
}

impl fmt::Display for Direction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::ToServer => "client to server",
            Self::ToClient => "server to client",
        })
    }
}

/// The controller's software version (`'v'` reply).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct ControllerVersion {
    /// Major version (3 = CB3, 5 = e-Series).
    pub major: u32,
    /// Minor version.
    pub minor: u32,
    /// Bug-fix version.
    pub bugfix: u32,
    /// Build number.
    pub build: u32,
}

impl fmt::Display for ControllerVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}.{}.{}.{}",
            self.major, self.minor, self.bugfix, self.build
        )
    }
}

/// A text message's warning level.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MessageLevel {
    /// 0.
    Exception,
    /// 1.
    Error,
    /// 2.
    Warning,
    /// 3.
    Info,
    /// Any other byte, kept as received.
    Other(u8),
}

impl MessageLevel {
    /// From the wire byte.
    pub const fn from_u8(byte: u8) -> Self {
        match byte {
            0 => Self::Exception,
            1 => Self::Error,
            2 => Self::Warning,
            3 => Self::Info,
            other => Self::Other(other),
        }
    }

    /// To the wire byte.
    pub const fn to_u8(self) -> u8 {
        match self {
            Self::Exception => 0,
            Self::Error => 1,
            Self::Warning => 2,
            Self::Info => 3,
            Self::Other(other) => other,
        }
    }
}

/// An `'M'` package (protocol v2 layout, both directions).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TextMessage {
    /// The message (at most 255 bytes).
    pub message: String,
    /// Who sent it (at most 255 bytes).
    pub source: String,
    /// Its warning level.
    pub level: MessageLevel,
}

/// One entry of a setup reply's type list.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum VariableType {
    /// The variable exists and has this type.
    Known(FieldType),
    /// `NOT_FOUND`: the server does not know the name.
    NotFound,
    /// `IN_USE`: another client owns the input.
    InUse,
}

impl VariableType {
    /// The wire name.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Known(t) => t.name(),
            Self::NotFound => NOT_FOUND,
            Self::InUse => IN_USE,
        }
    }

    /// Parses a wire name.
    pub fn from_name(name: &str) -> Result<Self, RtdeError> {
        match name {
            NOT_FOUND => Ok(Self::NotFound),
            IN_USE => Ok(Self::InUse),
            other => other.parse().map(Self::Known),
        }
    }
}

/// The reply to `'O'` or `'I'`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SetupReply {
    /// The new recipe's id; 0 means the setup failed.
    pub recipe_id: u8,
    /// One type per requested name, in order.
    pub types: Vec<VariableType>,
}

/// A `'U'` package: a recipe id and the recipe's fields, still packed (see [`Recipe::unpack`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DataPackage {
    /// The recipe the payload follows.
    pub recipe_id: u8,
    /// The packed fields (after the recipe id byte).
    pub payload: Vec<u8>,
}

/// Every RTDE package, in both directions. The doc of each variant gives its direction.
#[derive(Debug, Clone, PartialEq)]
pub enum Package {
    /// `'V'`, client → server: the protocol version wanted.
    RequestProtocolVersion {
        /// Usually [`PROTOCOL_VERSION`].
        version: u16,
    },
    /// `'V'`, server → client.
    ProtocolVersionReply {
        /// Whether the version was accepted.
        accepted: bool,
    },
    /// `'v'`, client → server (empty).
    GetUrControlVersion,
    /// `'v'`, server → client.
    UrControlVersion(ControllerVersion),
    /// `'M'`, either direction.
    TextMessage(TextMessage),
    /// `'O'`, client → server.
    SetupOutputs {
        /// Requested output rate (Hz).
        frequency_hz: f64,
        /// Variable names, in recipe order.
        names: Vec<String>,
    },
    /// `'O'`, server → client.
    SetupOutputsReply(SetupReply),
    /// `'I'`, client → server.
    SetupInputs {
        /// Variable names, in recipe order.
        names: Vec<String>,
    },
    /// `'I'`, server → client.
    SetupInputsReply(SetupReply),
    /// `'S'`, client → server (empty).
    Start,
    /// `'S'`, server → client.
    StartReply {
        /// Whether synchronisation started.
        accepted: bool,
    },
    /// `'P'`, client → server (empty).
    Pause,
    /// `'P'`, server → client.
    PauseReply {
        /// Whether synchronisation paused.
        accepted: bool,
    },
    /// `'U'`, either direction (outputs to the client, inputs to the server).
    Data(DataPackage),
}

impl Package {
    /// The package's type byte.
    pub const fn type_byte(&self) -> u8 {
        use package_type as t;
        match self {
            Self::RequestProtocolVersion { .. } | Self::ProtocolVersionReply { .. } => {
                t::REQUEST_PROTOCOL_VERSION
            }
            Self::GetUrControlVersion | Self::UrControlVersion(_) => t::GET_URCONTROL_VERSION,
            Self::TextMessage(_) => t::TEXT_MESSAGE,
            Self::SetupOutputs { .. } | Self::SetupOutputsReply(_) => t::SETUP_OUTPUTS,
            Self::SetupInputs { .. } | Self::SetupInputsReply(_) => t::SETUP_INPUTS,
            Self::Start | Self::StartReply { .. } => t::START,
            Self::Pause | Self::PauseReply { .. } => t::PAUSE,
            Self::Data(_) => t::DATA_PACKAGE,
        }
    }

    /// The package's type letter (`'V'`, `'U'`...).
    pub const fn type_char(&self) -> char {
        self.type_byte() as char
    }
}

/// Encodes a package, header included.
///
/// Fails for what the wire cannot carry: a variable name that is empty or contains a comma,
/// a text field over 255 bytes, or a package over [`MAX_PACKAGE_SIZE`].
pub fn encode(package: &Package) -> Result<Vec<u8>, RtdeError> {
    let mut out = vec![0, 0, package.type_byte()];
    match package {
        Package::RequestProtocolVersion { version } => {
            out.extend_from_slice(&version.to_be_bytes())
        }
        Package::ProtocolVersionReply { accepted }
        | Package::StartReply { accepted }
        | Package::PauseReply { accepted } => out.push(u8::from(*accepted)),
        Package::GetUrControlVersion | Package::Start | Package::Pause => {}
        Package::UrControlVersion(v) => {
            for x in [v.major, v.minor, v.bugfix, v.build] {
                out.extend_from_slice(&x.to_be_bytes());
            }
        }
        Package::TextMessage(m) => {
            push_short_text(&mut out, "message", &m.message)?;
            push_short_text(&mut out, "source", &m.source)?;
            out.push(m.level.to_u8());
        }
        Package::SetupOutputs {
            frequency_hz,
            names,
        } => {
            out.extend_from_slice(&frequency_hz.to_be_bytes());
            push_names(&mut out, names)?;
        }
        Package::SetupInputs { names } => push_names(&mut out, names)?,
        Package::SetupOutputsReply(reply) | Package::SetupInputsReply(reply) => {
            out.push(reply.recipe_id);
            let list: Vec<&str> = reply.types.iter().map(|t| t.name()).collect();
            out.extend_from_slice(list.join(",").as_bytes());
        }
        Package::Data(data) => {
            out.push(data.recipe_id);
            out.extend_from_slice(&data.payload);
        }
    }
    let size = out.len();
    if size > MAX_PACKAGE_SIZE {
        return Err(RtdeError::PackageTooLarge {
            size,
            max: MAX_PACKAGE_SIZE,
        });
    }
    // MAX_PACKAGE_SIZE < u16::MAX, so this cannot fail; map it anyway rather than panic.
    let size16 = u16::try_from(size).map_err(|_| RtdeError::PackageTooLarge {
        size,
        max: MAX_PACKAGE_SIZE,
    })?;
    out[..2].copy_from_slice(&size16.to_be_bytes());
    Ok(out)
}

fn push_short_text(out: &mut Vec<u8>, field: &'static str, text: &str) -> Result<(), RtdeError> {
    let len = u8::try_from(text.len()).map_err(|_| RtdeError::TextTooLong {
        field,
        len: text.len(),
    })?;
    out.push(len);
    out.extend_from_slice(text.as_bytes());
    Ok(())
}

fn push_names(out: &mut Vec<u8>, names: &[String]) -> Result<(), RtdeError> {
    for (i, name) in names.iter().enumerate() {
        if name.is_empty() || name.contains(',') {
            return Err(RtdeError::InvalidName { name: name.clone() });
        }
        if i > 0 {
            out.push(b',');
        }
        out.extend_from_slice(name.as_bytes());
    }
    Ok(())
}

/// Decodes one package from the front of a byte stream.
///
/// Returns `Ok(None)` while `buf` holds less than one whole package (read more and call
/// again), `Ok(Some((package, bytes_used)))` once it holds one, and an error as soon as the
/// bytes cannot be the start of a valid package: a size below 3 or above
/// [`MAX_PACKAGE_SIZE`] (checked from the first two bytes), an unknown type byte (checked
/// from the third), then, once the payload is complete, a payload that does not fit its
/// type. After an error the stream is out of step and the connection should be dropped.
pub fn decode(buf: &[u8], direction: Direction) -> Result<Option<(Package, usize)>, RtdeError> {
    let [s0, s1, rest @ ..] = buf else {
        return Ok(None);
    };
    let size16 = u16::from_be_bytes([*s0, *s1]);
    let size = usize::from(size16);
    if size < HEADER_SIZE {
        return Err(RtdeError::PackageTooSmall { size: size16 });
    }
    if size > MAX_PACKAGE_SIZE {
        return Err(RtdeError::PackageTooLarge {
            size,
            max: MAX_PACKAGE_SIZE,
        });
    }
    let Some(&type_byte) = rest.first() else {
        return Ok(None);
    };
    if !is_known_type(type_byte) {
        return Err(RtdeError::UnknownPackageType { type_byte });
    }
    let Some(payload) = buf.get(HEADER_SIZE..size) else {
        return Ok(None);
    };
    let package = decode_payload(type_byte, payload, direction)?;
    Ok(Some((package, size)))
}

const fn is_known_type(byte: u8) -> bool {
    use package_type as t;
    matches!(
        byte,
        t::REQUEST_PROTOCOL_VERSION
            | t::GET_URCONTROL_VERSION
            | t::TEXT_MESSAGE
            | t::DATA_PACKAGE
            | t::SETUP_OUTPUTS
            | t::SETUP_INPUTS
            | t::START
            | t::PAUSE
    )
}

fn decode_payload(
    type_byte: u8,
    payload: &[u8],
    direction: Direction,
) -> Result<Package, RtdeError> {
    use package_type as t;
    let package = type_byte as char;
    let mut r = Reader {
        bytes: payload,
        package,
    };
    let fixed = |expected: usize| -> Result<(), RtdeError> {
        if payload.len() == expected {
            Ok(())
        } else {
            Err(RtdeError::PayloadLength {
                package,
                direction,
                expected,
                actual: payload.len(),
            })
        }
    };
    let out = match (type_byte, direction) {
        (t::REQUEST_PROTOCOL_VERSION, Direction::ToServer) => {
            fixed(2)?;
            Package::RequestProtocolVersion {
                version: u16::from_be_bytes(r.array("protocol_version")?),
            }
        }
        (t::REQUEST_PROTOCOL_VERSION, Direction::ToClient) => {
            fixed(1)?;
            Package::ProtocolVersionReply {
                accepted: r.bool("accepted")?,
            }
        }
        (t::GET_URCONTROL_VERSION, Direction::ToServer) => {
            fixed(0)?;
            Package::GetUrControlVersion
        }
        (t::GET_URCONTROL_VERSION, Direction::ToClient) => {
            fixed(16)?;
            Package::UrControlVersion(ControllerVersion {
                major: r.u32("major")?,
                minor: r.u32("minor")?,
                bugfix: r.u32("bugfix")?,
                build: r.u32("build")?,
            })
        }
        (t::TEXT_MESSAGE, _) => {
            let len = usize::from(r.u8("message_length")?);
            let message = r.text(len, "message")?;
            let len = usize::from(r.u8("source_length")?);
            let source = r.text(len, "source")?;
            let level = MessageLevel::from_u8(r.u8("warning_level")?);
            Package::TextMessage(TextMessage {
                message,
                source,
                level,
            })
        }
        (t::SETUP_OUTPUTS, Direction::ToServer) => {
            let frequency_hz = r.f64("output_frequency")?;
            let names = split_list(&r.rest_text("variable_names")?);
            Package::SetupOutputs {
                frequency_hz,
                names,
            }
        }
        (t::SETUP_INPUTS, Direction::ToServer) => Package::SetupInputs {
            names: split_list(&r.rest_text("variable_names")?),
        },
        (t::SETUP_OUTPUTS | t::SETUP_INPUTS, Direction::ToClient) => {
            let recipe_id = r.u8("recipe_id")?;
            let types = split_list(&r.rest_text("variable_types")?)
                .iter()
                .map(|name| VariableType::from_name(name))
                .collect::<Result<Vec<_>, _>>()?;
            let reply = SetupReply { recipe_id, types };
            if type_byte == t::SETUP_OUTPUTS {
                Package::SetupOutputsReply(reply)
            } else {
                Package::SetupInputsReply(reply)
            }
        }
        (t::START, Direction::ToServer) => {
            fixed(0)?;
            Package::Start
        }
        (t::START, Direction::ToClient) => {
            fixed(1)?;
            Package::StartReply {
                accepted: r.bool("accepted")?,
            }
        }
        (t::PAUSE, Direction::ToServer) => {
            fixed(0)?;
            Package::Pause
        }
        (t::PAUSE, Direction::ToClient) => {
            fixed(1)?;
            Package::PauseReply {
                accepted: r.bool("accepted")?,
            }
        }
        (t::DATA_PACKAGE, _) => {
            let recipe_id = r.u8("recipe_id")?;
            let payload = r.bytes.to_vec();
            r.bytes = &[];
            Package::Data(DataPackage { recipe_id, payload })
        }
        _ => return Err(RtdeError::UnknownPackageType { type_byte }),
    };
    r.finish()?;
    Ok(out)
}

/// Splits a comma-separated list. An empty string is an empty list, and one trailing comma
/// is tolerated (ur_rtde ends its name lists with one).
fn split_list(text: &str) -> Vec<String> {
    if text.is_empty() {
        return Vec::new();
    }
    let text = text.strip_suffix(',').unwrap_or(text);
    text.split(',').map(str::to_owned).collect()
}

/// A cursor over a payload that reports truncation as typed errors.
pub(crate) struct Reader<'a> {
    bytes: &'a [u8],
    package: char,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], RtdeError> {
        if self.bytes.len() < n {
            return Err(RtdeError::Truncated {
                package: self.package,
                field,
                needed: n,
                available: self.bytes.len(),
            });
        }
        let (head, tail) = self.bytes.split_at(n);
        self.bytes = tail;
        Ok(head)
    }

    fn array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], RtdeError> {
        let mut out = [0; N];
        out.copy_from_slice(self.take(N, field)?);
        Ok(out)
    }

    fn u8(&mut self, field: &'static str) -> Result<u8, RtdeError> {
        Ok(self.array::<1>(field)?[0])
    }

    fn u32(&mut self, field: &'static str) -> Result<u32, RtdeError> {
        Ok(u32::from_be_bytes(self.array(field)?))
    }

    fn f64(&mut self, field: &'static str) -> Result<f64, RtdeError> {
        Ok(f64::from_be_bytes(self.array(field)?))
    }

    fn bool(&mut self, field: &'static str) -> Result<bool, RtdeError> {
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(RtdeError::InvalidBool {
                package: self.package,
                field: field.to_owned(),
                value,
            }),
        }
    }

    fn text(&mut self, len: usize, field: &'static str) -> Result<String, RtdeError> {
        let bytes = self.take(len, field)?;
        String::from_utf8(bytes.to_vec()).map_err(|_| RtdeError::InvalidUtf8 {
            package: self.package,
            field,
        })
    }

    fn rest_text(&mut self, field: &'static str) -> Result<String, RtdeError> {
        let len = self.bytes.len();
        self.text(len, field)
    }

    fn finish(self) -> Result<(), RtdeError> {
        if self.bytes.is_empty() {
            Ok(())
        } else {
            Err(RtdeError::TrailingBytes {
                package: self.package,
                extra: self.bytes.len(),
            })
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn sizes_and_names_match_the_protocol() {
        let expected = [
            ("BOOL", 1),
            ("UINT8", 1),
            ("UINT32", 4),
            ("UINT64", 8),
            ("INT32", 4),
            ("DOUBLE", 8),
            ("VECTOR3D", 24),
            ("VECTOR6D", 48),
            ("VECTOR6INT32", 24),
            ("VECTOR6UINT32", 24),
        ];
        for (t, (name, size)) in FieldType::ALL.into_iter().zip(expected) {
            assert_eq!(t.name(), name);
            assert_eq!(t.size(), size);
            assert_eq!(name.parse::<FieldType>().unwrap(), t);
            assert_eq!(Value::zero(t).field_type(), t);
            let mut bytes = Vec::new();
            Value::zero(t).encode_into(&mut bytes);
            assert_eq!(bytes.len(), size);
        }
        assert!(matches!(
            "vector6d".parse::<FieldType>(),
            Err(RtdeError::UnknownFieldType { name }) if name == "vector6d"
        ));
    }

    #[test]
    fn split_list_tolerates_one_trailing_comma() {
        assert_eq!(split_list(""), Vec::<String>::new());
        assert_eq!(split_list("a,b,"), vec!["a", "b"]);
        assert_eq!(split_list("a,,b"), vec!["a", "", "b"]);
        assert_eq!(split_list(","), vec![""]);
    }

    #[test]
    fn encode_rejects_what_the_wire_cannot_carry() {
        let bad = Package::SetupInputs {
            names: vec!["a,b".into()],
        };
        assert!(matches!(encode(&bad), Err(RtdeError::InvalidName { name }) if name == "a,b"));
        let bad = Package::SetupInputs {
            names: vec![String::new()],
        };
        assert!(matches!(encode(&bad), Err(RtdeError::InvalidName { .. })));
        let long = "x".repeat(256);
        let bad = Package::TextMessage(TextMessage {
            message: long,
            source: String::new(),
            level: MessageLevel::Info,
        });
        assert!(matches!(
            encode(&bad),
            Err(RtdeError::TextTooLong {
                field: "message",
                len: 256
            })
        ));
        let bad = Package::Data(DataPackage {
            recipe_id: 1,
            payload: vec![0; MAX_PACKAGE_SIZE],
        });
        assert!(matches!(
            encode(&bad),
            Err(RtdeError::PackageTooLarge { .. })
        ));
    }

    #[test]
    fn streaming_decode_waits_for_whole_packages() {
        let bytes = encode(&Package::RequestProtocolVersion { version: 2 }).unwrap();
        for n in 0..bytes.len() {
            assert!(
                decode(&bytes[..n], Direction::ToServer).unwrap().is_none(),
                "prefix {n}"
            );
        }
        let mut two = bytes.clone();
        two.extend_from_slice(&encode(&Package::Start).unwrap());
        let (first, used) = decode(&two, Direction::ToServer).unwrap().unwrap();
        assert_eq!(first, Package::RequestProtocolVersion { version: 2 });
        let (second, _) = decode(&two[used..], Direction::ToServer).unwrap().unwrap();
        assert_eq!(second, Package::Start);
    }

    #[test]
    fn recipe_checks_counts_types_and_lengths() {
        let recipe = Recipe::new(
            3,
            vec!["a".into(), "b".into()],
            vec![FieldType::Bool, FieldType::Vector6Int32],
        )
        .unwrap();
        assert!(matches!(
            Recipe::new(1, vec!["a".into()], vec![]),
            Err(RtdeError::RecipeShape {
                recipe_id: 1,
                names: 1,
                types: 0
            })
        ));
        assert!(matches!(
            recipe.pack(&[Value::Bool(true)]),
            Err(RtdeError::ValueCount {
                expected: 2,
                actual: 1,
                ..
            })
        ));
        assert!(matches!(
            recipe.pack(&[Value::Bool(true), Value::Vector6d([0.0; 6])]),
            Err(RtdeError::ValueType {
                index: 1,
                expected: FieldType::Vector6Int32,
                actual: FieldType::Vector6d,
                ..
            })
        ));
        let values = [
            Value::Bool(true),
            Value::Vector6Int32([1, -2, 3, -4, 5, i32::MIN]),
        ];
        let packed = recipe.pack(&values).unwrap();
        assert_eq!(packed.len(), 25);
        assert_eq!(recipe.unpack(&packed).unwrap(), values);
        assert!(matches!(
            recipe.unpack(&packed[..24]),
            Err(RtdeError::DataLength {
                recipe_id: 3,
                expected: 25,
                actual: 24
            })
        ));
        let mut bad_bool = packed.clone();
        bad_bool[0] = 2;
        assert!(matches!(
            recipe.unpack(&bad_bool),
            Err(RtdeError::InvalidBool { field, value: 2, .. }) if field == "a"
        ));
        let other = DataPackage {
            recipe_id: 4,
            payload: packed,
        };
        assert!(matches!(
            recipe.unpack_package(&other),
            Err(RtdeError::RecipeMismatch {
                expected: 3,
                actual: 4
            })
        ));
    }
}
