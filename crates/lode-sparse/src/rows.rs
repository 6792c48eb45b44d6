//! Row gathers and scatters of `(N, C)` row-major features: the pruning and union-add
//! building blocks (below the coordinate sets, which use them, and the ops).

use rayon::prelude::*;

use crate::error::{Result, SparseError, check_len};

/// `(rows.len(), C)` features: row `r` is row `rows[r]` of the `(N, C)` `features` (pruning:
/// keep the features of the rows that [`CoordSet::prune`](crate::CoordSet::prune) kept).
pub fn gather_rows(features: &[f32], rows: &[u32], channels: usize) -> Result<Vec<f32>> {
    if channels == 0 {
        return Ok(Vec::new());
    }
    check_len(
        "gather_rows features (N x C)",
        features.len() / channels * channels,
        features.len(),
    )?;
    let n = features.len() / channels;
    if let Some(pos) = rows.iter().position(|&r| r as usize >= n) {
        return Err(SparseError::LengthMismatch {
            what: "gather_rows: row index beyond the feature rows",
            expected: n,
            actual: rows[pos] as usize + 1,
        });
    }
    let mut out = vec![0.0f32; rows.len() * channels];
    out.par_chunks_mut(channels)
        .zip(rows.par_iter())
        .for_each(|(dst, &r)| dst.copy_from_slice(&features[r as usize * channels..][..channels]));
    Ok(out)
}

/// `out[rows[r]] += features[r]` for every row `r` (the backward of [`gather_rows`]); `out`
/// is `(M, C)`, `features` is `(rows.len(), C)`. Repeated rows accumulate in row order.
pub fn scatter_add_rows(features: &[f32], rows: &[u32], channels: usize, out: &mut [f32]) -> Result<()> {
    check_len(
        "scatter_add_rows features (rows x C)",
        rows.len() * channels,
        features.len(),
    )?;
    if channels == 0 {
        return Ok(());
    }
    check_len(
        "scatter_add_rows output (M x C)",
        out.len() / channels * channels,
        out.len(),
    )?;
    let m = out.len() / channels;
    if let Some(pos) = rows.iter().position(|&r| r as usize >= m) {
        return Err(SparseError::LengthMismatch {
            what: "scatter_add_rows: row index beyond the output rows",
            expected: m,
            actual: rows[pos] as usize + 1,
        });
    }
    scatter_add_rows_unchecked(features, rows, channels, out);
    Ok(())
}

/// [`scatter_add_rows`] for callers that built `rows` themselves (panics on a bad row).
pub(crate) fn scatter_add_rows_unchecked(features: &[f32], rows: &[u32], channels: usize, out: &mut [f32]) {
    for (r, &dst) in rows.iter().enumerate() {
        let d = &mut out[dst as usize * channels..][..channels];
        let s = &features[r * channels..][..channels];
        d.iter_mut().zip(s).for_each(|(a, b)| *a += b);
    }
}
