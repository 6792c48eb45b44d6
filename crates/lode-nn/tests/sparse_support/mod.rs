//! Shared helpers of the sparse-layer integration tests (random coordinate sets).

use lode_sparse::CoordSet;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// `n` random voxels (duplicates merged) of `batches` batches in an `extent`-cell cube of
/// `stride`-voxel cells.
pub fn random_set(r: &mut ChaCha8Rng, n: usize, extent: i32, batches: i32, stride: i32) -> CoordSet {
    let coords: Vec<[i32; 4]> = (0..n)
        .map(|_| {
            [
                r.random_range(0..batches),
                r.random_range(0..extent) * stride,
                r.random_range(0..extent) * stride,
                r.random_range(0..extent) * stride,
            ]
        })
        .collect();
    CoordSet::from_unsorted(&coords, stride).unwrap()
}

/// `n` random cells (duplicates kept) of batches 0 and 1 in an 8 x 8 x 2 coarse grid of
/// `stride`-voxel cells: embeddings for the sampling tests.
pub fn random_cells(r: &mut ChaCha8Rng, n: usize, stride: i32) -> Vec<[i32; 4]> {
    (0..n)
        .map(|_| {
            [
                r.random_range(0..2),
                r.random_range(0..8) * stride,
                r.random_range(0..8) * stride,
                r.random_range(0..2) * stride,
            ]
        })
        .collect()
}
