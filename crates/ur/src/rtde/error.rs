//! The one error type of the RTDE module.

use std::fmt;
use std::time::Duration;

use super::protocol::{Direction, FieldType};

/// Which of a session's two recipes an error is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RecipeKind {
    /// The output recipe (robot → client), set up with an `'O'` package.
    Output,
    /// The input recipe (client → robot), set up with an `'I'` package.
    Input,
}

impl fmt::Display for RecipeKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Output => "output",
            Self::Input => "input",
        })
    }
}

/// Everything that can go wrong while encoding, decoding or running an RTDE session.
///
/// Decoding never panics: every malformed input maps to one of these variants, naming the
/// package type (as its ASCII letter) and the field that was wrong.
#[non_exhaustive]
#[derive(Debug, thiserror::Error)]
pub enum RtdeError {
    // ---- framing -------------------------------------------------------------------------
    /// The header's size field is below the 3-byte header itself.
    #[error("package header: size {size} is smaller than the 3-byte header")]
    PackageTooSmall {
        /// The size field as read.
        size: u16,
    },
    /// The header's size field (or a package to be encoded) is above [`MAX_PACKAGE_SIZE`](super::protocol::MAX_PACKAGE_SIZE).
    #[error("package size {size} exceeds the maximum of {max} bytes")]
    PackageTooLarge {
        /// The size, header included.
        size: usize,
        /// The limit.
        max: usize,
    },
    /// The type byte is none of the RTDE package types.
    #[error("unknown package type 0x{type_byte:02x}")]
    UnknownPackageType {
        /// The type byte as read.
        type_byte: u8,
    },
    /// A fixed-size payload has the wrong length.
    #[error("package '{package}' ({direction}): payload of {actual} bytes, expected {expected}")]
    PayloadLength {
        /// The package type letter.
        package: char,
        /// Which way the package was travelling.
        direction: Direction,
        /// The length the protocol defines.
        expected: usize,
        /// The length in the package.
        actual: usize,
    },
    /// A field runs past the end of the payload.
    #[error(
        "package '{package}': field `{field}` truncated: needs {needed} bytes, {available} left"
    )]
    Truncated {
        /// The package type letter.
        package: char,
        /// The field being read.
        field: &'static str,
        /// Bytes the field needs.
        needed: usize,
        /// Bytes left in the payload.
        available: usize,
    },
    /// Bytes are left over after the last field of a package.
    #[error("package '{package}': {extra} unexpected trailing bytes")]
    TrailingBytes {
        /// The package type letter.
        package: char,
        /// How many bytes were left over.
        extra: usize,
    },
    /// A text field is not valid UTF-8.
    #[error("package '{package}': field `{field}` is not valid UTF-8")]
    InvalidUtf8 {
        /// The package type letter.
        package: char,
        /// The text field.
        field: &'static str,
    },
    /// A boolean byte is neither 0 nor 1.
    #[error("package '{package}': field `{field}` = {value}, expected 0 or 1")]
    InvalidBool {
        /// The package type letter.
        package: char,
        /// The field (a variable name for data packages).
        field: String,
        /// The byte as read.
        value: u8,
    },
    /// A type name in a setup reply is none of the RTDE types (nor `NOT_FOUND`/`IN_USE`).
    #[error("unknown field type `{name}`")]
    UnknownFieldType {
        /// The name as read.
        name: String,
    },
    /// A variable name that cannot go into a comma-separated list (empty, or with a comma).
    #[error("variable name `{name}` cannot be sent (empty or contains a comma)")]
    InvalidName {
        /// The offending name.
        name: String,
    },
    /// A text-message field longer than its one-byte length prefix allows.
    #[error("text field `{field}` is {len} bytes; at most 255 fit")]
    TextTooLong {
        /// `message` or `source`.
        field: &'static str,
        /// Its length in bytes.
        len: usize,
    },

    // ---- recipes -------------------------------------------------------------------------
    /// A recipe with a different number of names and types.
    #[error("recipe {recipe_id}: {names} names but {types} types")]
    RecipeShape {
        /// The recipe id.
        recipe_id: u8,
        /// Number of names.
        names: usize,
        /// Number of types.
        types: usize,
    },
    /// `Recipe::pack` got the wrong number of values.
    #[error("recipe {recipe_id}: {actual} values given, the recipe has {expected} fields")]
    ValueCount {
        /// The recipe id.
        recipe_id: u8,
        /// Fields in the recipe.
        expected: usize,
        /// Values given.
        actual: usize,
    },
    /// `Recipe::pack` got a value of the wrong type.
    #[error("recipe {recipe_id}: field {index} `{name}` is {expected}, got a {actual} value")]
    ValueType {
        /// The recipe id.
        recipe_id: u8,
        /// 0-based position in the recipe.
        index: usize,
        /// The field's name.
        name: String,
        /// The recipe's type for it.
        expected: FieldType,
        /// The type of the value given.
        actual: FieldType,
    },
    /// A data payload whose length does not match its recipe.
    #[error("recipe {recipe_id}: data payload is {actual} bytes, the recipe needs {expected}")]
    DataLength {
        /// The recipe id.
        recipe_id: u8,
        /// Bytes the recipe's fields take.
        expected: usize,
        /// Bytes in the payload.
        actual: usize,
    },
    /// A data package for a recipe other than the one expected.
    #[error("data package for recipe {actual}, expected recipe {expected}")]
    RecipeMismatch {
        /// The recipe set up.
        expected: u8,
        /// The recipe id in the package.
        actual: u8,
    },

    // ---- sessions ------------------------------------------------------------------------
    /// A socket error.
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// The watchdog: nothing (or not the awaited reply) arrived in time.
    #[error("nothing received within {timeout:?}")]
    Timeout {
        /// The timeout that expired.
        timeout: Duration,
    },
    /// The peer closed the connection.
    #[error("the peer closed the connection")]
    Disconnected,
    /// The server refused the requested protocol version.
    #[error("server refused RTDE protocol version {version}")]
    VersionRefused {
        /// The version requested.
        version: u16,
    },
    /// The server refused `START`.
    #[error("server refused to start synchronisation")]
    StartRefused,
    /// The server refused `PAUSE`.
    #[error("server refused to pause synchronisation")]
    PauseRefused,
    /// The server does not know some of the requested variables (`NOT_FOUND`).
    #[error("{recipe} variables not found by the server: {}", .names.join(", "))]
    FieldsNotFound {
        /// Which recipe.
        recipe: RecipeKind,
        /// The variables it answered `NOT_FOUND` for.
        names: Vec<String>,
    },
    /// Some requested inputs are owned by another client (`IN_USE`).
    #[error("input variables already in use by another client: {}", .names.join(", "))]
    FieldsInUse {
        /// The variables it answered `IN_USE` for.
        names: Vec<String>,
    },
    /// The server answered recipe id 0 (failure) without naming a variable.
    #[error("server refused the {recipe} recipe (recipe id 0)")]
    SetupRefused {
        /// Which recipe.
        recipe: RecipeKind,
    },
    /// A setup reply with a different number of types than names requested.
    #[error("server returned {returned} types for {requested} {recipe} variables")]
    SetupTypeCount {
        /// Which recipe.
        recipe: RecipeKind,
        /// Names requested.
        requested: usize,
        /// Types returned.
        returned: usize,
    },
    /// A package other than the awaited reply.
    #[error("expected a '{expected}' reply, got a '{actual}' package")]
    UnexpectedPackage {
        /// Type letter of the awaited reply.
        expected: char,
        /// Type letter of what came.
        actual: char,
    },
    /// A client or server option that cannot work.
    #[error("invalid option `{name}`: {reason}")]
    InvalidOption {
        /// The option, with its unit.
        name: &'static str,
        /// Why.
        reason: String,
    },
    /// `send` without an input recipe.
    #[error("no input recipe was set up; nothing to send")]
    NoInputRecipe,
    /// A variable that is not in the recipe, registry or state table.
    #[error("unknown variable `{name}`")]
    UnknownField {
        /// The name asked for.
        name: String,
    },
    /// A variable read or written as the wrong type.
    #[error("variable `{name}` is {actual}, not {expected}")]
    FieldTypeMismatch {
        /// The variable.
        name: String,
        /// The type asked for / given.
        expected: FieldType,
        /// Its actual type.
        actual: FieldType,
    },
}
