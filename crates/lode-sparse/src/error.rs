//! The crate's one error type.

/// A `(batch, x, y, z)` coordinate ([`crate::Coord`]; spelled out here so that the error type
/// sits below every other module).
type Coord = [i32; 4];

/// Everything that can go wrong when building coordinate sets, maps or running kernels.
///
/// Each variant carries what a caller needs to find the offending input: the index of the
/// coordinate, the coordinate itself, or the expected and actual sizes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SparseError {
    /// Coordinates passed to [`CoordSet::new`](crate::CoordSet::new) must be strictly increasing
    /// in (batch, x, y, z) lexicographic order.
    #[error(
        "coordinate {index} {coord:?} is smaller than its predecessor {previous:?}; coordinates must be sorted by (batch, x, y, z)"
    )]
    Unsorted {
        index: usize,
        coord: Coord,
        previous: Coord,
    },
    /// The same coordinate appears twice.
    #[error("coordinate {index} {coord:?} is a duplicate of its predecessor")]
    Duplicate { index: usize, coord: Coord },
    /// A coordinate lies outside the representable range (see [`COORD_MIN`](crate::COORD_MIN),
    /// [`COORD_MAX`](crate::COORD_MAX), [`BATCH_MAX`](crate::BATCH_MAX)) or outside a dense grid.
    #[error("coordinate {index} {coord:?} is out of range: {reason}")]
    OutOfRange {
        index: usize,
        coord: Coord,
        reason: &'static str,
    },
    /// A coordinate is not a multiple of the tensor stride of its set.
    #[error("coordinate {index} {coord:?} is not a multiple of the tensor stride {stride}")]
    NotOnStride { index: usize, coord: Coord, stride: i32 },
    /// A slice has the wrong length.
    #[error("{what}: expected length {expected}, got {actual}")]
    LengthMismatch {
        what: &'static str,
        expected: usize,
        actual: usize,
    },
    /// Two coordinate sets that must share a tensor stride do not.
    #[error("tensor strides differ: expected {expected}, got {actual}")]
    StrideMismatch { expected: i32, actual: i32 },
    /// A tensor stride that is not in 1..=[`STRIDE_MAX`](crate::STRIDE_MAX).
    #[error("tensor stride {stride} is not in 1..={max}")]
    InvalidStride { stride: i32, max: i32 },
    /// A kernel shape that the requested map type does not support.
    #[error("unsupported kernel for {map}: kernel size {kernel}, {reason}")]
    UnsupportedKernel {
        map: &'static str,
        kernel: usize,
        reason: &'static str,
    },
    /// A kernel map was used with a coordinate set or feature matrix it was not built for.
    #[error("kernel map mismatch: {0}")]
    MapMismatch(&'static str),
    /// A voxel size, grid or pooling factor that makes no sense (zero, negative, not finite).
    #[error("invalid parameter {name}: {reason}")]
    InvalidParameter {
        name: &'static str,
        reason: &'static str,
    },
}

/// Shorthand for `Result<T, SparseError>`.
pub type Result<T, E = SparseError> = std::result::Result<T, E>;

pub(crate) fn check_len(what: &'static str, expected: usize, actual: usize) -> Result<()> {
    if expected == actual {
        Ok(())
    } else {
        Err(SparseError::LengthMismatch {
            what,
            expected,
            actual,
        })
    }
}
