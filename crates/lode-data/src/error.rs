//! The error type of every reader and writer in this crate.

use std::io;
use std::path::{Path, PathBuf};

/// Everything that can go wrong reading or writing a dataset file. Every variant names the
/// file, and says what was expected and what was found, so a user can fix the input.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file or directory does not exist.
    #[error("{path}: missing {what}")]
    Missing {
        /// The path that was looked for.
        path: PathBuf,
        /// What the file was supposed to hold ("voxel labels", "poses", ...).
        what: &'static str,
    },
    /// An I/O error other than "not found".
    #[error("{path}: {source}")]
    Io {
        /// The file being read or written.
        path: PathBuf,
        /// The underlying error.
        source: io::Error,
    },
    /// The file has the wrong number of bytes for its format.
    #[error("{path}: wrong size for {what}: expected {expected}, found {found} bytes")]
    WrongSize {
        /// The file.
        path: PathBuf,
        /// The format ("a voxel bit mask", "a velodyne scan").
        what: &'static str,
        /// What the format requires, in words ("262144 bytes", "a multiple of 16 bytes").
        expected: String,
        /// The file's actual size.
        found: u64,
    },
    /// A line of a text file could not be parsed.
    #[error("{path}:{line}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What was wrong, with the offending text.
        message: String,
    },
    /// The file is well-formed but its content is unusable (an empty scan, labels that do not
    /// match the scan, a prediction with an ignored class).
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A configuration file is malformed or misses a key.
    #[error("{path}: invalid configuration: {message}")]
    Config {
        /// The configuration file (or `<built-in>` for an embedded one).
        path: PathBuf,
        /// What is wrong, as the TOML parser or our validation said it.
        message: String,
    },
}

/// Result alias of this crate.
pub type Result<T, E = DataError> = std::result::Result<T, E>;

impl DataError {
    /// Wraps an I/O error, turning "not found" into [`DataError::Missing`].
    pub(crate) fn io(path: &Path, what: &'static str, source: io::Error) -> Self {
        if source.kind() == io::ErrorKind::NotFound {
            DataError::Missing {
                path: path.to_path_buf(),
                what,
            }
        } else {
            DataError::Io {
                path: path.to_path_buf(),
                source,
            }
        }
    }

    /// A content error.
    pub(crate) fn invalid(path: &Path, message: impl Into<String>) -> Self {
        DataError::Invalid {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}
