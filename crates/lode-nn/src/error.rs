//! lode-nn's error type.
//!
//! Functions that build or run candle graphs return `candle_core::Result`, as candle's own
//! modules do; a fault of ours inside them (a sparse-map error, a bad frame, an inconsistent
//! model configuration) travels as an [`NnError`] wrapped in `candle_core::Error::Wrapped`
//! (the `From<NnError>` conversion below), its message whole. The crate's entry
//! points (configuration loading, [`crate::train`], [`crate::load_model`], evaluation) return
//! [`NnError`] directly.

use std::path::PathBuf;

/// What went wrong in lode-nn.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NnError {
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// A sparse coordinate set or kernel map could not be built.
    #[error(transparent)]
    Sparse(#[from] lode_sparse::SparseError),
    /// A dataset file could not be read.
    #[error(transparent)]
    Data(#[from] lode_data::DataError),
    /// The inputs of the completion metric disagree in size.
    #[error(transparent)]
    Metric(#[from] lode_data::MetricInputError),
    /// A mesh could not be made or written.
    #[error(transparent)]
    Geom(#[from] lode_geom::GeomError),
    /// A checkpoint could not be read or written.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// JSON (a checkpoint's configuration, a metrics line) could not be written.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// A configuration file (or a checkpoint's embedded configuration) is invalid.
    #[error("{}: {message}", path.display())]
    Config {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The `[real_validation]` dataset cannot be opened (`key` "data") or lacks the named
    /// sequences (`key` "sequences").
    #[error("real_validation.{key}: {source}")]
    RealValidation {
        /// The configuration key at fault.
        key: &'static str,
        /// The dataset's error.
        source: lode_data::DataError,
    },
    /// The model configuration contradicts itself.
    #[error("model configuration: {0}")]
    Model(String),
    /// A dataset cannot serve what was asked of it (no labelled frames, wrong class count).
    #[error("{}: {message}", path.display())]
    Dataset {
        /// The dataset root or sequence directory.
        path: PathBuf,
        /// What is missing or wrong.
        message: String,
    },
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A dense grid too large for 32-bit cell indices.
    #[error("{what}: the dense grid has {cells} cells, more than 2^32")]
    GridTooLarge {
        /// The operation.
        what: &'static str,
        /// Its cell count.
        cells: u64,
    },
    /// The training data worker thread ended before the training loop.
    #[error("the batch producer stopped: {0}")]
    Worker(String),
}

/// Why a checkpoint could not be written or loaded.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Reading or writing the file failed.
    #[error("{path}: {message}")]
    Io {
        /// The checkpoint file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
    /// Not a LODE-rs checkpoint (or a corrupt one).
    #[error("{path}: not a LODE-rs checkpoint: {message}")]
    Format {
        /// The checkpoint file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The checkpoint was saved from a model with another configuration.
    #[error(
        "{path}: the checkpoint's model configuration does not match this model's\n  checkpoint: {found}\n  model:      {expected}"
    )]
    ConfigMismatch {
        /// The checkpoint file.
        path: PathBuf,
        /// The model's configuration (JSON).
        expected: String,
        /// The checkpoint's configuration (JSON).
        found: String,
    },
    /// A metadata entry is missing or unreadable.
    #[error("{path}: metadata {message}")]
    Metadata {
        /// The checkpoint file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A tensor is missing or has the wrong shape.
    #[error("{path}: tensor {name}: {message}")]
    Tensor {
        /// The checkpoint file.
        path: PathBuf,
        /// The tensor's name.
        name: String,
        /// What is wrong.
        message: String,
    },
}

/// lode-nn's result type.
pub type NnResult<T> = std::result::Result<T, NnError>;

impl NnError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    /// A configuration error in `path`.
    pub fn config(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Config {
            path: path.into(),
            message: message.into(),
        }
    }

    /// A dataset that cannot serve a request.
    pub fn dataset(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Dataset {
            path: path.into(),
            message: message.into(),
        }
    }
}

impl From<NnError> for candle_core::Error {
    fn from(e: NnError) -> Self {
        match e {
            NnError::Candle(c) => c,
            other => candle_core::Error::wrap(other),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wrapped_error_keeps_its_type_and_message() {
        let e = NnError::dataset("/data/x", "the training split has no frames");
        let c: candle_core::Error = e.into();
        // (With RUST_BACKTRACE set, candle appends a backtrace.)
        assert!(
            c.to_string()
                .starts_with("/data/x: the training split has no frames"),
            "{c}"
        );
        // A candle error round-trips unchanged.
        let c = candle_core::Error::UnexpectedNumberOfDims {
            expected: 2,
            got: 3,
            shape: candle_core::Shape::from((1, 2, 3)),
        };
        let msg = c.to_string();
        let back: candle_core::Error = NnError::from(c).into();
        assert_eq!(back.to_string(), msg);
        assert!(matches!(back, candle_core::Error::UnexpectedNumberOfDims { .. }));
    }
}
