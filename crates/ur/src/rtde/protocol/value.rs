//! RTDE field types and the values they carry.

use std::fmt;
use std::str::FromStr;

use super::Reader;
use crate::rtde::error::RtdeError;

/// An RTDE variable type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FieldType {
    /// `BOOL`: one byte, 0 or 1.
    Bool,
    /// `UINT8`.
    Uint8,
    /// `UINT32`.
    Uint32,
    /// `UINT64`.
    Uint64,
    /// `INT32`.
    Int32,
    /// `DOUBLE`: IEEE 754 binary64.
    Double,
    /// `VECTOR3D`: three doubles.
    Vector3d,
    /// `VECTOR6D`: six doubles.
    Vector6d,
    /// `VECTOR6INT32`: six `INT32`.
    Vector6Int32,
    /// `VECTOR6UINT32`: six `UINT32`.
    Vector6Uint32,
}

impl FieldType {
    /// Every type, in a fixed order.
    pub const ALL: [FieldType; 10] = [
        Self::Bool,
        Self::Uint8,
        Self::Uint32,
        Self::Uint64,
        Self::Int32,
        Self::Double,
        Self::Vector3d,
        Self::Vector6d,
        Self::Vector6Int32,
        Self::Vector6Uint32,
    ];

    /// Bytes the type takes in a data package.
    pub const fn size(self) -> usize {
        match self {
            Self::Bool | Self::Uint8 => 1,
            Self::Uint32 | Self::Int32 => 4,
            Self::Uint64 | Self::Double => 8,
            Self::Vector3d | Self::Vector6Int32 | Self::Vector6Uint32 => 24,
            Self::Vector6d => 48,
        }
    }

    /// The protocol's name for the type (`"VECTOR6D"`...).
    pub const fn name(self) -> &'static str {
        match self {
            Self::Bool => "BOOL",
            Self::Uint8 => "UINT8",
            Self::Uint32 => "UINT32",
            Self::Uint64 => "UINT64",
            Self::Int32 => "INT32",
            Self::Double => "DOUBLE",
            Self::Vector3d => "VECTOR3D",
            Self::Vector6d => "VECTOR6D",
            Self::Vector6Int32 => "VECTOR6INT32",
            Self::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    /// The type with this protocol name, if any (case-sensitive, as on the wire).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == name)
    }
}

impl fmt::Display for FieldType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for FieldType {
    type Err = RtdeError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::from_name(s).ok_or_else(|| RtdeError::UnknownFieldType { name: s.to_owned() })
    }
}

/// One variable's value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    /// `BOOL`.
    Bool(bool),
    /// `UINT8`.
    Uint8(u8),
    /// `UINT32`.
    Uint32(u32),
    /// `UINT64`.
    Uint64(u64),
    /// `INT32`.
    Int32(i32),
    /// `DOUBLE`.
    Double(f64),
    /// `VECTOR3D`.
    Vector3d([f64; 3]),
    /// `VECTOR6D`.
    Vector6d([f64; 6]),
    /// `VECTOR6INT32`.
    Vector6Int32([i32; 6]),
    /// `VECTOR6UINT32`.
    Vector6Uint32([u32; 6]),
}

impl Value {
    /// The value's type.
    pub const fn field_type(&self) -> FieldType {
        match self {
            Self::Bool(_) => FieldType::Bool,
            Self::Uint8(_) => FieldType::Uint8,
            Self::Uint32(_) => FieldType::Uint32,
            Self::Uint64(_) => FieldType::Uint64,
            Self::Int32(_) => FieldType::Int32,
            Self::Double(_) => FieldType::Double,
            Self::Vector3d(_) => FieldType::Vector3d,
            Self::Vector6d(_) => FieldType::Vector6d,
            Self::Vector6Int32(_) => FieldType::Vector6Int32,
            Self::Vector6Uint32(_) => FieldType::Vector6Uint32,
        }
    }

    /// The zero (false) value of a type.
    pub const fn zero(field_type: FieldType) -> Self {
        match field_type {
            FieldType::Bool => Self::Bool(false),
            FieldType::Uint8 => Self::Uint8(0),
            FieldType::Uint32 => Self::Uint32(0),
            FieldType::Uint64 => Self::Uint64(0),
            FieldType::Int32 => Self::Int32(0),
            FieldType::Double => Self::Double(0.0),
            FieldType::Vector3d => Self::Vector3d([0.0; 3]),
            FieldType::Vector6d => Self::Vector6d([0.0; 6]),
            FieldType::Vector6Int32 => Self::Vector6Int32([0; 6]),
            FieldType::Vector6Uint32 => Self::Vector6Uint32([0; 6]),
        }
    }

    /// Appends the value, big-endian.
    pub fn encode_into(&self, out: &mut Vec<u8>) {
        match self {
            Self::Bool(v) => out.push(u8::from(*v)),
            Self::Uint8(v) => out.push(*v),
            Self::Uint32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Uint64(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Int32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Double(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Vector3d(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Self::Vector6d(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Self::Vector6Int32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Self::Vector6Uint32(v) => {
                v.iter()
                    .for_each(|x| out.extend_from_slice(&x.to_be_bytes()));
            }
        }
    }

    /// Reads a value of `field_type` from the front of `reader`.
    pub(crate) fn read(
        field_type: FieldType,
        reader: &mut Reader<'_>,
        name: &str,
    ) -> Result<Self, RtdeError> {
        Ok(match field_type {
            FieldType::Bool => {
                let byte = reader.u8("bool")?;
                match byte {
                    0 => Self::Bool(false),
                    1 => Self::Bool(true),
                    value => {
                        return Err(RtdeError::InvalidBool {
                            package: reader.package,
                            field: name.to_owned(),
                            value,
                        });
                    }
                }
            }
            FieldType::Uint8 => Self::Uint8(reader.u8("uint8")?),
            FieldType::Uint32 => Self::Uint32(reader.u32("uint32")?),
            FieldType::Uint64 => Self::Uint64(u64::from_be_bytes(reader.array("uint64")?)),
            FieldType::Int32 => Self::Int32(i32::from_be_bytes(reader.array("int32")?)),
            FieldType::Double => Self::Double(reader.f64("double")?),
            FieldType::Vector3d => {
                let mut v = [0.0; 3];
                for x in &mut v {
                    *x = reader.f64("vector3d")?;
                }
                Self::Vector3d(v)
            }
            FieldType::Vector6d => {
                let mut v = [0.0; 6];
                for x in &mut v {
                    *x = reader.f64("vector6d")?;
                }
                Self::Vector6d(v)
            }
            FieldType::Vector6Int32 => {
                let mut v = [0; 6];
                for x in &mut v {
                    *x = i32::from_be_bytes(reader.array("vector6int32")?);
                }
                Self::Vector6Int32(v)
            }
            FieldType::Vector6Uint32 => {
                let mut v = [0; 6];
                for x in &mut v {
                    *x = reader.u32("vector6uint32")?;
                }
                Self::Vector6Uint32(v)
            }
        })
    }

    /// The value as `bool`, if it is a `BOOL`.
    pub const fn as_bool(&self) -> Option<bool> {
        if let Self::Bool(v) = self {
            Some(*v)
        } else {
            None
        }
    }

    /// The value as `f64`, if it is a `DOUBLE`.
    pub const fn as_f64(&self) -> Option<f64> {
        if let Self::Double(v) = self {
            Some(*v)
        } else {
            None
        }
    }

    /// The value as `i32`, if it is an `INT32`.
    pub const fn as_i32(&self) -> Option<i32> {
        if let Self::Int32(v) = self {
            Some(*v)
        } else {
            None
        }
    }

    /// The value as `u32`, if it is a `UINT32`.
    pub const fn as_u32(&self) -> Option<u32> {
        if let Self::Uint32(v) = self {
            Some(*v)
        } else {
            None
        }
    }

    /// The value as `[f64; 6]`, if it is a `VECTOR6D`.
    pub const fn as_vector6(&self) -> Option<[f64; 6]> {
        if let Self::Vector6d(v) = self {
            Some(*v)
        } else {
            None
        }
    }
}
