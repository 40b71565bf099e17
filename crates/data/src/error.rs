//! The crate's one error type.

use std::path::PathBuf;

/// Everything that can go wrong reading, writing, synthesising or preprocessing data.
///
/// Every variant says *what* was wrong and *where*: the dataset folder, the line of
/// `samples.csv` (1-based, the header is line 1), the file, or the configuration key.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DataError {
    /// A file or folder could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A TOML file (dataset.toml, a spec file) does not parse or does not match its schema.
    #[error("{path}:{line}:{col}: {message}")]
    Toml {
        /// The TOML file.
        path: PathBuf,
        /// 1-based line of the offending key or value (0 when unknown).
        line: usize,
        /// 1-based column (0 when unknown).
        col: usize,
        /// What the parser said (names the key).
        message: String,
    },
    /// A configuration value is out of its allowed range.
    #[error("{source_name}: `{key}` {message}")]
    Invalid {
        /// Where the value came from: a file path, or a struct name such as `PreprocessSpec`.
        source_name: String,
        /// The key, e.g. `depth_scale_m` or `roi.size_frac`.
        key: String,
        /// What is wrong with it.
        message: String,
    },
    /// `samples.csv` is malformed as a whole (missing header column, unknown column, unreadable).
    #[error("{dataset}: samples.csv line {line}: {message}")]
    Csv {
        /// The dataset folder.
        dataset: PathBuf,
        /// 1-based line in samples.csv.
        line: u64,
        /// What is wrong.
        message: String,
    },
    /// One field of one row of `samples.csv` is invalid (bad number, label out of range,
    /// duplicate id, bad split, wrong number of fields).
    #[error("{dataset}: samples.csv line {line} (id `{id}`), column `{column}`: {message}")]
    Row {
        /// The dataset folder.
        dataset: PathBuf,
        /// 1-based line in samples.csv.
        line: u64,
        /// The row's id (empty when the id itself is unreadable).
        id: String,
        /// The column, e.g. `r_mm`.
        column: String,
        /// What is wrong.
        message: String,
    },
    /// A problem with a file referenced by a row (missing, unreadable, wrong kind of PNG).
    #[error("{dataset}: samples.csv line {line} (id `{id}`): {error}")]
    InRow {
        /// The dataset folder.
        dataset: PathBuf,
        /// 1-based line in samples.csv.
        line: u64,
        /// The row's id.
        id: String,
        /// The underlying problem; it names the file.
        error: Box<DataError>,
    },
    /// A PNG file is missing, unreadable, truncated or not a PNG.
    #[error("{file}: {message}")]
    Png {
        /// The file.
        file: PathBuf,
        /// What the decoder said.
        message: String,
    },
    /// A depth image is not a 16-bit single-channel PNG.
    #[error("{file}: depth must be a 16-bit grayscale PNG of raw depth units, found {found}")]
    DepthNot16Bit {
        /// The file.
        file: PathBuf,
        /// The colour type found, e.g. `8-bit gray`.
        found: String,
    },
    /// The RGB and depth images of a row differ in size, or differ from dataset.toml's size.
    #[error(
        "size mismatch: {rgb} is {rgb_width}x{rgb_height} but {depth} is {depth_width}x{depth_height}"
    )]
    SizeMismatch {
        /// The RGB file (or `dataset.toml` when the expected size comes from there).
        rgb: PathBuf,
        /// Its width in pixels.
        rgb_width: u32,
        /// Its height in pixels.
        rgb_height: u32,
        /// The depth file.
        depth: PathBuf,
        /// Its width in pixels.
        depth_width: u32,
        /// Its height in pixels.
        depth_height: u32,
    },
    /// An in-memory frame is inconsistent (buffer lengths that do not match the size).
    #[error("invalid frame: {message}")]
    Frame {
        /// What is wrong.
        message: String,
    },
    /// A frame whose depth cannot give the metric window its scale (`roi.size_mm`): too few
    /// valid depths in the probe window, or no intrinsics to turn millimetres into pixels.
    #[error("no metric scale for the window: {reason}")]
    NoScale {
        /// Why, with the counts or the missing input.
        reason: String,
    },
    /// A sample index past the end of the dataset.
    #[error("sample index {index} out of range: the dataset has {len} samples")]
    Index {
        /// The index asked for.
        index: usize,
        /// The number of samples.
        len: usize,
    },
    /// A PNG could not be encoded.
    #[error("{file}: cannot encode PNG: {message}")]
    Encode {
        /// The file being written.
        file: PathBuf,
        /// What the encoder said.
        message: String,
    },
    /// A loader worker thread stopped without delivering its batch.
    #[error("loader worker {worker} stopped unexpectedly: {message}")]
    Worker {
        /// Index of the worker thread.
        worker: usize,
        /// What happened.
        message: String,
    },
}

impl DataError {
    /// Builds an [`DataError::Io`] for `path`.
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        DataError::Io {
            path: path.into(),
            source,
        }
    }

    /// Builds an [`DataError::Invalid`].
    pub(crate) fn invalid(
        source_name: impl Into<String>,
        key: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        DataError::Invalid {
            source_name: source_name.into(),
            key: key.into(),
            message: message.into(),
        }
    }

    /// Converts a `toml` deserialisation error into [`DataError::Toml`] with line and column.
    pub(crate) fn from_toml(path: impl Into<PathBuf>, text: &str, err: &toml::de::Error) -> Self {
        let (line, col) = match err.span() {
            Some(span) => line_col(text, span.start),
            None => (0, 0),
        };
        DataError::Toml {
            path: path.into(),
            line,
            col,
            message: err.message().to_string(),
        }
    }

    /// The innermost error: unwraps [`DataError::InRow`].
    pub fn root_cause(&self) -> &DataError {
        match self {
            DataError::InRow { error, .. } => error.root_cause(),
            other => other,
        }
    }
}

/// 1-based (line, column) of byte offset `offset` in `text`.
pub(crate) fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = text.get(..offset).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let col = before.rfind('\n').map_or(before.chars().count(), |nl| {
        before.get(nl + 1..).map_or(0, |s| s.chars().count())
    }) + 1;
    (line, col)
}

/// Whether `v` is a finite number > 0: the check behind every "must be > 0" of this crate.
pub(crate) fn is_positive(v: impl Into<f64>) -> bool {
    let v = v.into();
    v.is_finite() && v > 0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_col_counts_from_one() {
        let text = "a = 1\nbb = 2\n";
        assert_eq!(line_col(text, 0), (1, 1));
        assert_eq!(line_col(text, 6), (2, 1));
        assert_eq!(line_col(text, 9), (2, 4));
    }

    #[test]
    fn toml_error_names_file_line_and_key() {
        #[derive(serde::Deserialize, Debug)]
        #[serde(deny_unknown_fields)]
        #[allow(dead_code)]
        struct T {
            a: u32,
        }
        let text = "a = 1\nbogus = 2\n";
        let err = match toml::from_str::<T>(text) {
            Ok(_) => panic!("bogus key accepted"),
            Err(e) => DataError::from_toml("x.toml", text, &e),
        };
        let msg = err.to_string();
        assert!(msg.starts_with("x.toml:2:1:"), "{msg}");
        assert!(msg.contains("bogus"), "{msg}");
    }
}
