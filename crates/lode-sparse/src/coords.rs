//! Coordinates, their 64-bit packed keys, and sorted unique coordinate sets.

use std::fmt;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

use lode_geom::VoxelGrid;
use rayon::prelude::*;

use crate::error::{Result, SparseError};
use crate::hash::CoordHash;

/// A voxel coordinate `(batch, x, y, z)`, in voxels of the finest resolution (a tensor at
/// stride `s` has every `x`, `y`, `z` a multiple of `s`, as in MinkowskiEngine).
pub type Coord = [i32; 4];

/// Smallest representable `x`, `y` or `z`.
pub const COORD_MIN: i32 = -(1 << 16);
/// Largest representable `x`, `y` or `z`.
pub const COORD_MAX: i32 = (1 << 16) - 1;
/// Largest batch index (batch indices start at 0).
pub const BATCH_MAX: i32 = (1 << 10) - 1;
/// Largest tensor stride.
pub const STRIDE_MAX: i32 = 1 << 14;

// Key layout: batch in bits 54..64, then x, y, z in 18-bit fields biased by 2^17. Coordinates
// are limited to 17 bits (|c| <= 2^16) so that a neighbour query `c + d * s` with |d| <= 1 and
// s <= 2^14 stays inside its field: adding a signed delta to the packed key then never borrows
// from or carries into the next field, and key order equals (batch, x, y, z) order.
const AXIS_BITS: u32 = 18;
const AXIS_BIAS: i64 = 1 << 17;
const AXIS_MASK: u64 = (1 << AXIS_BITS) - 1;

#[inline]
pub(crate) fn pack(c: Coord) -> u64 {
    ((c[0] as u64) << (3 * AXIS_BITS))
        | (((c[1] as i64 + AXIS_BIAS) as u64) << (2 * AXIS_BITS))
        | (((c[2] as i64 + AXIS_BIAS) as u64) << AXIS_BITS)
        | ((c[3] as i64 + AXIS_BIAS) as u64)
}

#[inline]
pub(crate) fn unpack(k: u64) -> Coord {
    [
        (k >> (3 * AXIS_BITS)) as i32,
        (((k >> (2 * AXIS_BITS)) & AXIS_MASK) as i64 - AXIS_BIAS) as i32,
        (((k >> AXIS_BITS) & AXIS_MASK) as i64 - AXIS_BIAS) as i32,
        ((k & AXIS_MASK) as i64 - AXIS_BIAS) as i32,
    ]
}

/// The key-space delta of a spatial offset `(dx, dy, dz)` (in voxels): `pack(c + d) ==
/// pack(c).wrapping_add(key_delta(d))` whenever both coordinates are in range.
#[inline]
pub(crate) fn key_delta(d: [i32; 3]) -> u64 {
    (((d[0] as i64) << (2 * AXIS_BITS)) + ((d[1] as i64) << AXIS_BITS) + d[2] as i64) as u64
}

pub(crate) fn check_coord(index: usize, c: Coord) -> Result<()> {
    if !(0..=BATCH_MAX).contains(&c[0]) {
        return Err(SparseError::OutOfRange {
            index,
            coord: c,
            reason: "batch index must be in 0..=1023",
        });
    }
    if c[1..].iter().any(|v| !(COORD_MIN..=COORD_MAX).contains(v)) {
        return Err(SparseError::OutOfRange {
            index,
            coord: c,
            reason: "x, y, z must be in -65536..=65535",
        });
    }
    Ok(())
}

pub(crate) fn check_stride(stride: i32) -> Result<()> {
    if (1..=STRIDE_MAX).contains(&stride) {
        Ok(())
    } else {
        Err(SparseError::InvalidStride {
            stride,
            max: STRIDE_MAX,
        })
    }
}

static NEXT_ID: AtomicU64 = AtomicU64::new(1);

fn fresh_id() -> u64 {
    NEXT_ID.fetch_add(1, Ordering::Relaxed)
}

/// A sorted, duplicate-free set of voxel coordinates with a tensor stride.
///
/// Coordinates are kept in `(batch, x, y, z)` lexicographic order (z fastest), which is also
/// the row order of every feature matrix that belongs to the set: row `i` of an `(N, C)`
/// feature matrix is the feature of coordinate `i`.
///
/// Each set has an identity ([`CoordSet::id`]) that kernel-map caches key on. A set is
/// immutable, so a clone keeps the identity of its original; every operation that makes a new
/// set gives it a new identity.
#[derive(Clone)]
pub struct CoordSet {
    keys: Vec<u64>,
    stride: i32,
    id: u64,
    hash: OnceLock<CoordHash>,
    columns: OnceLock<Columns>,
}

/// The set's rows grouped by `(batch, x, y)` column. Rows of a column are contiguous because
/// z varies fastest in set order; kernel maps look up a whole column once instead of every
/// voxel of it.
#[derive(Clone)]
pub(crate) struct Columns {
    /// Column key (the packed key with z = 0 in its field) of every column, ascending.
    pub(crate) keys: Vec<u64>,
    /// Column `c` holds rows `starts[c]..starts[c + 1]`.
    pub(crate) starts: Vec<u32>,
}

/// The column key of a packed key: z field cleared (never `u64::MAX`, the hash's empty mark).
#[inline]
pub(crate) fn column_key(k: u64) -> u64 {
    k & !AXIS_MASK
}

/// The biased z field of a packed key (order-preserving).
#[inline]
pub(crate) fn z_field(k: u64) -> i64 {
    (k & AXIS_MASK) as i64
}

impl fmt::Debug for CoordSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("CoordSet")
            .field("len", &self.keys.len())
            .field("stride", &self.stride)
            .field("id", &self.id)
            .finish()
    }
}

impl PartialEq for CoordSet {
    /// Two sets are equal when they hold the same coordinates at the same stride, whatever
    /// their identities.
    fn eq(&self, other: &Self) -> bool {
        self.stride == other.stride && self.keys == other.keys
    }
}

impl CoordSet {
    /// A set from coordinates that are already sorted and unique.
    ///
    /// Errors: [`SparseError::Unsorted`], [`SparseError::Duplicate`],
    /// [`SparseError::OutOfRange`], [`SparseError::NotOnStride`], [`SparseError::InvalidStride`].
    pub fn new(coords: &[Coord], stride: i32) -> Result<Self> {
        check_stride(stride)?;
        let mut keys = Vec::with_capacity(coords.len());
        for (index, &c) in coords.iter().enumerate() {
            check_coord(index, c)?;
            check_on_stride(index, c, stride)?;
            let k = pack(c);
            if let Some(&prev) = keys.last() {
                if k == prev {
                    return Err(SparseError::Duplicate { index, coord: c });
                }
                if k < prev {
                    return Err(SparseError::Unsorted {
                        index,
                        coord: c,
                        previous: unpack(prev),
                    });
                }
            }
            keys.push(k);
        }
        Ok(Self::from_sorted_keys(keys, stride))
    }

    /// A set from coordinates in any order, duplicates allowed (they are merged).
    pub fn from_unsorted(coords: &[Coord], stride: i32) -> Result<Self> {
        check_stride(stride)?;
        let mut keys = Vec::with_capacity(coords.len());
        for (index, &c) in coords.iter().enumerate() {
            check_coord(index, c)?;
            check_on_stride(index, c, stride)?;
            keys.push(pack(c));
        }
        keys.par_sort_unstable();
        keys.dedup();
        Ok(Self::from_sorted_keys(keys, stride))
    }

    /// The empty set at a stride.
    pub fn empty(stride: i32) -> Result<Self> {
        check_stride(stride)?;
        Ok(Self::from_sorted_keys(Vec::new(), stride))
    }

    pub(crate) fn from_sorted_keys(keys: Vec<u64>, stride: i32) -> Self {
        debug_assert!(keys.windows(2).all(|w| w[0] < w[1]));
        Self {
            keys,
            stride,
            id: fresh_id(),
            hash: OnceLock::new(),
            columns: OnceLock::new(),
        }
    }

    /// Builds a set from keys in any order (sorted and deduplicated here).
    pub(crate) fn from_keys_unsorted(mut keys: Vec<u64>, stride: i32) -> Self {
        keys.par_sort_unstable();
        keys.dedup();
        Self::from_sorted_keys(keys, stride)
    }

    /// Number of coordinates.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// The tensor stride: every spatial coordinate is a multiple of it.
    pub fn stride(&self) -> i32 {
        self.stride
    }

    /// The identity that kernel-map caches key on (unique per constructed set, shared by clones).
    pub fn id(&self) -> u64 {
        self.id
    }

    /// Coordinate `i`. Panics if `i >= len()`.
    pub fn coord(&self, i: usize) -> Coord {
        unpack(self.keys[i])
    }

    /// All coordinates, in set order.
    pub fn coords(&self) -> Vec<Coord> {
        self.keys.iter().map(|&k| unpack(k)).collect()
    }

    /// Iterates over the coordinates in set order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = Coord> + '_ {
        self.keys.iter().map(|&k| unpack(k))
    }

    /// The row of coordinate `c`, if present (hash lookup; the hash table is built on first use).
    pub fn find(&self, c: Coord) -> Option<usize> {
        check_coord(0, c).ok()?;
        self.hash().get(pack(c)).map(|v| v as usize)
    }

    pub(crate) fn keys(&self) -> &[u64] {
        &self.keys
    }

    /// The coordinate hash table of this set, built once on first use.
    pub(crate) fn hash(&self) -> &CoordHash {
        self.hash.get_or_init(|| CoordHash::build(&self.keys))
    }

    /// The column index of this set, built once on first use.
    pub(crate) fn columns(&self) -> &Columns {
        self.columns.get_or_init(|| {
            let mut keys = Vec::new();
            let mut starts = Vec::new();
            for (row, &k) in self.keys.iter().enumerate() {
                let c = column_key(k);
                if keys.last() != Some(&c) {
                    keys.push(c);
                    starts.push(row as u32);
                }
            }
            starts.push(self.keys.len() as u32);
            Columns { keys, starts }
        })
    }

    /// Number of distinct batch indices present.
    pub fn batch_count(&self) -> usize {
        let mut n = 0;
        let mut last = None;
        for &k in &self.keys {
            let b = k >> (3 * AXIS_BITS);
            if last != Some(b) {
                n += 1;
                last = Some(b);
            }
        }
        n
    }

    /// The set with coordinates floored to a coarser stride `stride * factor` (each coordinate
    /// `c` goes to `floor(c / (stride * factor)) * stride * factor`), and for every input row
    /// the row of its cell in the coarse set.
    pub fn downsample(&self, factor: i32) -> Result<(CoordSet, Vec<u32>)> {
        if factor < 1 {
            return Err(SparseError::InvalidParameter {
                name: "factor",
                reason: "must be at least 1",
            });
        }
        let new_stride = self
            .stride
            .checked_mul(factor)
            .ok_or(SparseError::InvalidStride {
                stride: i32::MAX,
                max: STRIDE_MAX,
            })?;
        check_stride(new_stride)?;
        let floored: Vec<u64> = self
            .keys
            .par_iter()
            .map(|&k| pack(floor_coord(unpack(k), new_stride)))
            .collect();
        let coarse = CoordSet::from_keys_unsorted(floored.clone(), new_stride);
        let parent: Vec<u32> = floored
            .par_iter()
            .map(|&k| {
                coarse
                    .keys
                    .binary_search(&k)
                    .expect("floored key is in the coarse set") as u32
            })
            .collect();
        Ok((coarse, parent))
    }

    /// The union of two sets at the same stride, with the row of every coordinate of `self`
    /// and of `other` in the union (for skip additions with zero fill, see [`UnionMap`]).
    ///
    /// ```
    /// # use lode_sparse::CoordSet;
    /// let a = CoordSet::new(&[[0, 0, 0, 0], [0, 0, 0, 2]], 1)?;
    /// let b = CoordSet::new(&[[0, 0, 0, 2], [0, 0, 0, 3]], 1)?;
    /// let u = a.union(&b)?;
    /// assert_eq!(u.set.len(), 3);
    /// assert_eq!((u.a_rows.as_slice(), u.b_rows.as_slice()), ([0, 1].as_slice(), [1, 2].as_slice()));
    /// assert_eq!(u.add(&[1.0, 2.0], &[10.0, 20.0], 1)?, [1.0, 12.0, 20.0]);
    /// # Ok::<(), lode_sparse::SparseError>(())
    /// ```
    pub fn union(&self, other: &CoordSet) -> Result<UnionMap> {
        if self.stride != other.stride {
            return Err(SparseError::StrideMismatch {
                expected: self.stride,
                actual: other.stride,
            });
        }
        let (a, b) = (&self.keys, &other.keys);
        let mut keys = Vec::with_capacity(a.len().max(b.len()));
        let mut a_rows = Vec::with_capacity(a.len());
        let mut b_rows = Vec::with_capacity(b.len());
        let (mut i, mut j) = (0, 0);
        // A sorted merge: O(|a| + |b|) and naturally ordered.
        while i < a.len() || j < b.len() {
            let row = keys.len() as u32;
            if j == b.len() || (i < a.len() && a[i] < b[j]) {
                keys.push(a[i]);
                a_rows.push(row);
                i += 1;
            } else if i == a.len() || b[j] < a[i] {
                keys.push(b[j]);
                b_rows.push(row);
                j += 1;
            } else {
                keys.push(a[i]);
                a_rows.push(row);
                b_rows.push(row);
                i += 1;
                j += 1;
            }
        }
        Ok(UnionMap {
            set: CoordSet::from_sorted_keys(keys, self.stride),
            a_rows,
            b_rows,
        })
    }

    /// The subset of rows where `keep[i]` is true, with the kept rows (ascending) so that
    /// features can follow with [`gather_rows`](crate::gather_rows).
    ///
    /// ```
    /// # use lode_sparse::{CoordSet, gather_rows};
    /// let set = CoordSet::new(&[[0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 2]], 1)?;
    /// let (kept, rows) = set.prune(&[true, false, true])?;
    /// assert_eq!(rows, [0, 2]);
    /// assert_eq!(kept.coords(), [[0, 0, 0, 0], [0, 0, 0, 2]]);
    /// assert_eq!(gather_rows(&[5.0, 6.0, 7.0], &rows, 1)?, [5.0, 7.0]);
    /// # Ok::<(), lode_sparse::SparseError>(())
    /// ```
    pub fn prune(&self, keep: &[bool]) -> Result<(CoordSet, Vec<u32>)> {
        crate::error::check_len("prune keep mask", self.len(), keep.len())?;
        let rows: Vec<u32> = (0..self.len() as u32).filter(|&i| keep[i as usize]).collect();
        let keys = rows.iter().map(|&i| self.keys[i as usize]).collect();
        Ok((CoordSet::from_sorted_keys(keys, self.stride), rows))
    }
}

fn check_on_stride(index: usize, c: Coord, stride: i32) -> Result<()> {
    if stride > 1 && c[1..].iter().any(|v| v.rem_euclid(stride) != 0) {
        Err(SparseError::NotOnStride {
            index,
            coord: c,
            stride,
        })
    } else {
        Ok(())
    }
}

#[inline]
pub(crate) fn floor_coord(c: Coord, stride: i32) -> Coord {
    [
        c[0],
        c[1].div_euclid(stride) * stride,
        c[2].div_euclid(stride) * stride,
        c[3].div_euclid(stride) * stride,
    ]
}

/// The union of two coordinate sets, with the union row of every row of each operand.
///
/// `a_rows[i]` is the row of `a`'s coordinate `i` in [`UnionMap::set`]; likewise `b_rows`.
/// A skip addition `a + b` with zero fill is [`UnionMap::add`].
#[derive(Debug, Clone)]
pub struct UnionMap {
    /// The union, sorted and unique, at the operands' stride.
    pub set: CoordSet,
    /// For every row of the first operand, its row in `set`.
    pub a_rows: Vec<u32>,
    /// For every row of the second operand, its row in `set`.
    pub b_rows: Vec<u32>,
}

impl UnionMap {
    /// `(len(set), C)` features: `a` and `b` (each `(N, C)` row-major) scattered onto the union
    /// and added, zero where an operand has no voxel.
    pub fn add(&self, a: &[f32], b: &[f32], channels: usize) -> Result<Vec<f32>> {
        crate::error::check_len("union add: a features", self.a_rows.len() * channels, a.len())?;
        crate::error::check_len("union add: b features", self.b_rows.len() * channels, b.len())?;
        let mut out = vec![0.0f32; self.set.len() * channels];
        crate::rows::scatter_add_rows_unchecked(a, &self.a_rows, channels, &mut out);
        crate::rows::scatter_add_rows_unchecked(b, &self.b_rows, channels, &mut out);
        Ok(out)
    }

    /// The backward of [`UnionMap::add`]: the gradients of `a` and `b` are the rows of the
    /// union gradient at `a_rows` and `b_rows`.
    pub fn add_backward(&self, grad: &[f32], channels: usize) -> Result<(Vec<f32>, Vec<f32>)> {
        crate::error::check_len(
            "union add backward: gradient",
            self.set.len() * channels,
            grad.len(),
        )?;
        Ok((
            crate::rows::gather_rows(grad, &self.a_rows, channels)?,
            crate::rows::gather_rows(grad, &self.b_rows, channels)?,
        ))
    }
}

/// Points voxelised onto a grid: the occupied voxels and, for every point, its row.
#[derive(Debug, Clone)]
pub struct Voxelized {
    /// The occupied voxels (stride 1), coordinates in voxels from the grid origin.
    pub set: CoordSet,
    /// For every input point, its row in `set`, or `u32::MAX` if it fell outside the grid.
    pub point_rows: Vec<u32>,
}

/// Voxelises `(N, 3)` row-major points (metres) into batch `batch` of a grid: each point goes
/// to [`VoxelGrid::voxel_of`]'s voxel (the rule of the whole workspace, SemanticKITTI's
/// voxelizer's); points outside the grid and non-finite points are dropped.
pub fn voxelize(points_xyz: &[f32], grid: &VoxelGrid, batch: i32) -> Result<Voxelized> {
    if !points_xyz.len().is_multiple_of(3) {
        return Err(SparseError::LengthMismatch {
            what: "voxelize points (N x 3)",
            expected: points_xyz.len() / 3 * 3,
            actual: points_xyz.len(),
        });
    }
    if !(grid.voxel_size.is_finite() && grid.voxel_size > 0.0) {
        return Err(SparseError::InvalidParameter {
            name: "voxel_size",
            reason: "must be finite and positive",
        });
    }
    check_coord(0, [batch, 0, 0, 0])?;
    let too_large = || SparseError::OutOfRange {
        index: 0,
        coord: [batch; 4],
        reason: "grid dims must be in 1..=65536",
    };
    for &d in &grid.dims {
        if d < 1 {
            return Err(SparseError::InvalidParameter {
                name: "dims",
                reason: "every axis needs at least one voxel",
            });
        }
        let last = i32::try_from(d - 1).map_err(|_| too_large())?;
        check_coord(0, [batch, last, 0, 0]).map_err(|_| too_large())?;
    }
    let point_keys: Vec<u64> = points_xyz
        .par_chunks_exact(3)
        .map(|p| match grid.voxel_of([p[0], p[1], p[2]]) {
            Some(v) => pack([batch, v[0] as i32, v[1] as i32, v[2] as i32]),
            None => u64::MAX,
        })
        .collect();
    let mut keys: Vec<u64> = point_keys.iter().copied().filter(|&k| k != u64::MAX).collect();
    keys.par_sort_unstable();
    keys.dedup();
    let set = CoordSet::from_sorted_keys(keys, 1);
    let point_rows = point_keys
        .par_iter()
        .map(|&k| {
            if k == u64::MAX {
                u32::MAX
            } else {
                set.keys.binary_search(&k).expect("voxel of a kept point") as u32
            }
        })
        .collect();
    Ok(Voxelized { set, point_rows })
}
