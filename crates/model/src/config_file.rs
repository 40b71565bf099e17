//! Reading TOML config files with errors that name the file, the key and the line.

use std::fmt;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// A config file that could not be read or does not match its schema.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigFileError {
    /// The file could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The TOML is malformed or does not fit the schema.
    #[error("{location}: {message}")]
    Parse {
        /// Where: file, line and column, and the key when known.
        location: Location,
        /// What is wrong (toml's own explanation).
        message: String,
    },
}

/// A position in a config file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Location {
    /// The file.
    pub path: PathBuf,
    /// 1-based line, when known.
    pub line: Option<usize>,
    /// 1-based column, when known.
    pub column: Option<usize>,
    /// The key on that line, when one can be read off it.
    pub key: Option<String>,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.path.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
            if let Some(column) = self.column {
                write!(f, ":{column}")?;
            }
        }
        if let Some(key) = &self.key {
            write!(f, ": key `{key}`")?;
        }
        Ok(())
    }
}

/// Parses `text` (the contents of `path`) as `T`.
pub fn parse_toml<T: DeserializeOwned>(text: &str, path: &Path) -> Result<T, ConfigFileError> {
    toml::from_str(text).map_err(|error| {
        let (line, column, key) = match error.span() {
            Some(span) => {
                let start = span.start.min(text.len());
                let before = &text[..start];
                let line = before.matches('\n').count() + 1;
                let line_start = before.rfind('\n').map_or(0, |i| i + 1);
                let column = before[line_start..].chars().count() + 1;
                let line_text = text[line_start..].lines().next().unwrap_or_default();
                (Some(line), Some(column), key_of_line(line_text))
            }
            None => (None, None, None),
        };
        // toml's message starts with its own rendering of the location; keep the explanation.
        let message = error.message().to_owned();
        let key = key.or_else(|| quoted_field(&message));
        ConfigFileError::Parse {
            location: Location {
                path: path.to_path_buf(),
                line,
                column,
                key,
            },
            message,
        }
    })
}

/// Reads and parses the TOML file at `path` as `T`.
pub fn read_toml<T: DeserializeOwned>(path: &Path) -> Result<T, ConfigFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigFileError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_toml(&text, path)
}

/// The key of a `key = value` line (bare or quoted), if the line is one.
fn key_of_line(line: &str) -> Option<String> {
    let (key, _) = line.split_once('=')?;
    let key = key.trim().trim_matches('"').trim();
    (!key.is_empty() && !key.starts_with('[') && !key.starts_with('#')).then(|| key.to_owned())
}

/// The first back-quoted name in serde's messages, e.g. ``unknown field `foo` ``.
fn quoted_field(message: &str) -> Option<String> {
    let start = message.find('`')? + 1;
    let len = message[start..].find('`')?;
    Some(message[start..start + len].to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ModelConfig;

    #[test]
    fn unknown_key_names_file_key_and_line() {
        let text = "variant = \"rgb\"\n\nwidht = 0.5\n";
        let err = parse_toml::<ModelConfig>(text, Path::new("configs/x.toml")).unwrap_err();
        let shown = err.to_string();
        assert!(
            shown.starts_with("configs/x.toml:3:1: key `widht`"),
            "{shown}"
        );
        assert!(shown.contains("unknown field"), "{shown}");
    }

    #[test]
    fn wrong_type_names_file_key_and_line() {
        let text = "variant = \"rgb\"\ninput_size = \"big\"\n";
        let err = parse_toml::<ModelConfig>(text, Path::new("m.toml")).unwrap_err();
        let shown = err.to_string();
        assert!(shown.starts_with("m.toml:2:"), "{shown}");
        assert!(shown.contains("key `input_size`"), "{shown}");
        assert!(shown.contains("invalid type"), "{shown}");
    }

    #[test]
    fn unknown_variant_is_reported() {
        let text = "variant = \"rgbd\"\n";
        let err = parse_toml::<ModelConfig>(text, Path::new("m.toml")).unwrap_err();
        let shown = err.to_string();
        assert!(shown.starts_with("m.toml:1:"), "{shown}");
        assert!(shown.contains("key `variant`"), "{shown}");
    }
}
