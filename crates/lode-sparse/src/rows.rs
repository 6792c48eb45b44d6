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
    check_row_indices(
        ("gather_rows features (N x C)", features.len()),
        ("gather_rows: row index beyond the feature rows", rows),
        channels,
    )?;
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
    check_row_indices(
        ("scatter_add_rows output (M x C)", out.len()),
        ("scatter_add_rows: row index beyond the output rows", rows),
        channels,
    )?;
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

/// Checks that `len` values (`data.1`) are whole rows of `channels > 0` values and that every
/// index in `rows` (`index.1`) names one of them; the errors say `data.0` and `index.0`.
fn check_row_indices(
    (what_data, len): (&'static str, usize),
    (what_index, rows): (&'static str, &[u32]),
    channels: usize,
) -> Result<()> {
    check_len(what_data, len / channels * channels, len)?;
    let n = len / channels;
    if let Some(pos) = rows.iter().position(|&r| r as usize >= n) {
        return Err(SparseError::LengthMismatch {
            what: what_index,
            expected: n,
            actual: rows[pos] as usize + 1,
        });
    }
    Ok(())
}
