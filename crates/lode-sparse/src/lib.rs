//! Sparse 3D convolution on plain slices: voxel hashing, sorted coordinate sets, kernel maps,
//! and multithreaded convolution forward and backward kernels, with no tensor-library
//! dependency, so that any LiDAR project (completion, segmentation, detection) can use it.
//!
//! A sparse tensor is a [`CoordSet`] (sorted, unique `(batch, x, y, z)` coordinates with a
//! tensor stride) plus a row-major `(N, C)` `f32` feature matrix whose row `i` belongs to
//! coordinate `i`. A [`KernelMap`] lists which input row feeds which output row through which
//! kernel offset; [`conv_forward`] and [`conv_backward`] (or a [`Backend`]) run the
//! convolution over a map with weights of shape `(K, C_in, C_out)`:
//! `out[o] = sum over pairs (i, o, k) of in[i] · W[k]`.
//!
//! ```
//! use lode_sparse::{KernelMap, VoxelGrid, conv_forward, voxelize};
//!
//! // Four points (x, y, z in metres) on the 0.2 m SemanticKITTI grid; the first two share a
//! // voxel, (5, 128, 10) in voxel units.
//! let points = [1.1, 0.1, 0.1, 1.15, 0.12, 0.05, 1.3, 0.1, 0.1, 1.1, 0.3, 0.1];
//! let vox = voxelize(&points, &VoxelGrid::SEMANTIC_KITTI, 0)?;
//! assert_eq!(vox.set.len(), 3);
//! assert_eq!(vox.point_rows[0], vox.point_rows[1]);
//!
//! // A 3x3x3 submanifold convolution with 1 input and 2 output channels.
//! let map = KernelMap::submanifold(&vox.set, 3)?;
//! assert_eq!(map.kernel_volume(), 27);
//! let features = vec![1.0f32; vox.set.len()]; // (N, 1)
//! let mut weights = vec![0.0f32; 27 * 2]; // (27, 1, 2)
//! weights[13 * 2] = 1.0; // the centre offset copies the input to channel 0
//! weights.iter_mut().skip(1).step_by(2).for_each(|w| *w = 1.0); // channel 1 counts neighbours
//! let out = conv_forward(&map, &features, &weights, 1, 2)?; // (N, 2)
//! assert_eq!(out[0], 1.0);
//! // The three voxels are pairwise within one voxel of each other on every axis, so each one
//! // sees all three through the 3x3x3 kernel.
//! let counts: Vec<f32> = out.iter().skip(1).step_by(2).copied().collect();
//! assert_eq!(counts, [3.0, 3.0, 3.0]);
//! # Ok::<(), lode_sparse::SparseError>(())
//! ```
//!
//! # Map types
//!
//! Coordinates are in voxels of the finest resolution; a set at tensor stride `s` has every
//! spatial coordinate a multiple of `s` (MinkowskiEngine's convention). Kernel offsets `d_k`
//! are listed by [`kernel_offsets`]: odd kernels are centred (`-1..=1` for kernel 3), even
//! kernels start at 0 (`0..=1` for kernel 2), `k = (ix * n + iy) * n + iz`.
//!
//! - **Submanifold** ([`KernelMap::submanifold`], kernel 1 or 3): the outputs are the inputs;
//!   output `o` takes input `i` through offset `k` when `coord(i) = coord(o) + d_k * s`. No
//!   voxel is created, so sparsity is kept through deep stacks. On voxels 0, 1, 2 in a row
//!   along z at stride 1, kernel 3: output 1 takes inputs 0, 1, 2 through offsets 12, 13, 14.
//! - **Strided** ([`KernelMap::strided`], kernel 2 or 3, stride 2): the outputs are the input
//!   coordinates floored to stride `2 s`; output `o` takes input `i` through offset `k` when
//!   `coord(i) = coord(o) + d_k * s`. Inputs z = 0, 1, 3 at stride 1 give outputs z = 0, 2;
//!   with kernel 2, output 0 takes z = 0 (offset 0) and z = 1 (offset 1), output 2 takes z = 3
//!   (offset 1).
//! - **Generative transposed** ([`KernelMap::generative_transposed`], kernel 2, stride 2):
//!   every input `u` at stride `2 s` creates its 8 children `u + d * s`, `d` in `{0, 1}^3`, and
//!   child `u + d_k * s` takes `u` through offset `k`. One input at (0, 0, 0), stride 2, gives
//!   8 outputs (0..=1)^3 at stride 1, each with exactly one pair.
//! - **Transposed onto targets** ([`KernelMap::transposed_onto`], kernel 2 or 3, stride 2):
//!   from inputs at stride `2 s` to given targets at stride `s`; target `o` takes input `i`
//!   through offset `k` when `coord(o) = coord(i) + d_k * s`, i.e. the strided map from the
//!   targets with inputs and outputs swapped (its adjoint). Input z = 2 (stride 2) onto targets
//!   z = 1, 2, 5 with kernel 3: target 1 takes it through offset 12 (`d = -1`), target 2 through
//!   offset 13, target 5 gets nothing.
//! - **Average pooling** ([`PoolMap`], kernel = stride = `f`): outputs are the coordinates
//!   floored to stride `f * s`; each output is the mean of the input voxels in its cell (of
//!   those present, not of all `f^3`). Inputs z = 0, 1, 5 with `f = 4` give z = 0 (mean of two)
//!   and z = 4 (one).
//! - **Union** ([`CoordSet::union`] -> [`UnionMap`]): the sorted union of two sets at the same
//!   stride and, for each operand row, its union row; [`UnionMap::add`] adds with zero fill.
//!   {z = 0, 2} ∪ {z = 2, 3} = {0, 2, 3}, `a_rows = [0, 1]`, `b_rows = [1, 2]`.
//! - **Pruning** ([`CoordSet::prune`]): keeps the rows where a mask is true and returns them;
//!   [`gather_rows`] carries the features along. Mask [true, false, true] keeps rows [0, 2].
//! - **Dense** ([`densify`], [`gather_dense`], [`sparsify`]): between a set and a dense
//!   `(B, C, X, Y, Z)` array of cells of the set's stride over a [`DenseGrid`].
//!
//! Maps can be cached by coordinate-set identity and kernel shape with a [`KernelMapCache`].
//!
//! # Determinism and errors
//!
//! Hashing has no random state, and every reduction runs in a fixed order that does not depend
//! on the number of threads, so results are bitwise reproducible (see [`CpuBackend`]). Bad
//! input (unsorted or duplicate coordinates, mismatched lengths, out-of-range coordinates) is a
//! [`SparseError`], not a panic.

mod backend;
mod cache;
mod coords;
mod error;
mod gemm;
mod hash;
mod map;
mod ops;
mod rows;

pub use backend::{Backend, ConvGrads, ConvGradsMut, ConvOperands, CpuBackend, conv_backward, conv_forward};
pub use cache::KernelMapCache;
pub use coords::{
    BATCH_MAX, COORD_MAX, COORD_MIN, Coord, CoordSet, STRIDE_MAX, UnionMap, Voxelized, voxelize,
};
pub use error::{Result, SparseError};
pub use gemm::Isa;
/// The workspace's one voxel grid ([`voxelize`]'s), re-exported from lode-geom.
pub use lode_geom::VoxelGrid;
pub use map::{KernelMap, MapKind, PoolMap, kernel_offsets};
pub use ops::{DenseGrid, dense_cells, densify, gather_dense, sparsify};
pub use rows::{gather_rows, scatter_add_rows};

/// The README's example, compiled and run as a doctest.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
