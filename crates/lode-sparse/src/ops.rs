//! Conversions between sparse and dense layouts.

use crate::coords::{Coord, CoordSet, check_coord, pack};
use crate::error::{Result, SparseError, check_len};

/// A dense box of voxels in one batch: `dims` cells of the set's stride starting at `origin`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DenseGrid {
    /// Number of batches `B`: batch indices `0..B`.
    pub batches: usize,
    /// Coordinate (in voxels) of cell (0, 0, 0).
    pub origin: [i32; 3],
    /// Number of cells along x, y, z (each cell is `stride` voxels wide).
    pub dims: [usize; 3],
}

impl DenseGrid {
    /// Number of cells per batch and channel.
    pub fn cells(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    fn cell_of(&self, c: Coord, stride: i32) -> Option<usize> {
        if c[0] < 0 || c[0] as usize >= self.batches {
            return None;
        }
        let mut idx = 0usize;
        for a in 0..3 {
            let v = c[a + 1] - self.origin[a];
            if v < 0 || v % stride != 0 || (v / stride) as usize >= self.dims[a] {
                return None;
            }
            idx = idx * self.dims[a] + (v / stride) as usize;
        }
        Some(idx)
    }
}

/// Scatters `(N, C)` features into a dense `(B, C, X, Y, Z)` row-major array (z fastest; cells
/// of the set's stride), zero where the set has no voxel. Every coordinate must lie in `grid`.
pub fn densify(set: &CoordSet, features: &[f32], channels: usize, grid: &DenseGrid) -> Result<Vec<f32>> {
    check_len("densify features (N x C)", set.len() * channels, features.len())?;
    let cells = grid.cells();
    let cell_rows = dense_cells(set, grid)?;
    let mut dense = vec![0.0f32; grid.batches * channels * cells];
    for (i, &(b, cell)) in cell_rows.iter().enumerate() {
        for c in 0..channels {
            dense[(b * channels + c) * cells + cell] = features[i * channels + c];
        }
    }
    Ok(dense)
}

/// The features of `set` read from a dense `(B, C, X, Y, Z)` array (the backward of
/// [`densify`], and its inverse on the set's voxels).
pub fn gather_dense(set: &CoordSet, dense: &[f32], channels: usize, grid: &DenseGrid) -> Result<Vec<f32>> {
    let cells = check_dense_len(dense, channels, grid)?;
    let cell_rows = dense_cells(set, grid)?;
    let mut out = vec![0.0f32; set.len() * channels];
    for (i, &(b, cell)) in cell_rows.iter().enumerate() {
        for c in 0..channels {
            out[i * channels + c] = dense[(b * channels + c) * cells + cell];
        }
    }
    Ok(out)
}

/// A sparse tensor from a dense `(B, C, X, Y, Z)` array: every cell where some channel is
/// non-zero becomes a voxel (coordinate `origin + cell * stride`), with its `C` features.
pub fn sparsify(
    dense: &[f32],
    channels: usize,
    grid: &DenseGrid,
    stride: i32,
) -> Result<(CoordSet, Vec<f32>)> {
    let cells = check_dense_len(dense, channels, grid)?;
    crate::coords::check_stride(stride)?;
    if grid.origin.iter().any(|o| o.rem_euclid(stride) != 0) {
        return Err(SparseError::InvalidParameter {
            name: "grid origin",
            reason: "must be a multiple of the stride",
        });
    }
    let mut keys = Vec::new();
    let mut feats = Vec::new();
    // Cells are visited in (b, x, y, z) order, which is the set order, so no sort is needed.
    for b in 0..grid.batches {
        for cell in 0..cells {
            if (0..channels).any(|c| dense[(b * channels + c) * cells + cell] != 0.0) {
                let z = cell % grid.dims[2];
                let y = (cell / grid.dims[2]) % grid.dims[1];
                let x = cell / (grid.dims[2] * grid.dims[1]);
                let c = [
                    b as i32,
                    grid.origin[0] + x as i32 * stride,
                    grid.origin[1] + y as i32 * stride,
                    grid.origin[2] + z as i32 * stride,
                ];
                check_coord(keys.len(), c)?;
                keys.push(pack(c));
                feats.extend((0..channels).map(|ch| dense[(b * channels + ch) * cells + cell]));
            }
        }
    }
    Ok((CoordSet::from_sorted_keys(keys, stride), feats))
}

/// Checks that `dense` is a `(B, C, X, Y, Z)` array of `grid`; returns the cells per batch and
/// channel.
fn check_dense_len(dense: &[f32], channels: usize, grid: &DenseGrid) -> Result<usize> {
    let cells = grid.cells();
    check_len(
        "dense array (B x C x X x Y x Z)",
        grid.batches * channels * cells,
        dense.len(),
    )?;
    Ok(cells)
}

/// For every voxel of `set`, its `(batch, cell)` in `grid` (cell: `(x X + y) Y + z`, z fastest),
/// the index a backend on another device scatters [`densify`] with; an error names the first
/// voxel outside the grid or off its cell lattice.
pub fn dense_cells(set: &CoordSet, grid: &DenseGrid) -> Result<Vec<(usize, usize)>> {
    set.iter()
        .enumerate()
        .map(|(i, c)| {
            grid.cell_of(c, set.stride())
                .map(|cell| (c[0] as usize, cell))
                .ok_or(SparseError::OutOfRange {
                    index: i,
                    coord: c,
                    reason: "outside the dense grid (or off its cell lattice)",
                })
        })
        .collect()
}
