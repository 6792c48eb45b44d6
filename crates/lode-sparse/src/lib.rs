//! Sparse 3D convolution on plain slices, with no tensor-library dependency.
//!
//! The kernels land with issue 4 (voxel hashing, kernel maps, gather-GEMM-scatter
//! convolution forward and backward); this crate exists now so that the workspace layout and
//! its dependency invariants (no candle below `lode-nn`) are fixed from the first commit.
