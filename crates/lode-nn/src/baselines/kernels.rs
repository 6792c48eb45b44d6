//! A fused CPU kernel for BACON's inference: one pass per layer instead of five.
//!
//! A filter layer `z_i = sin(Omega_i x + phi_i) * (W_i z_{i-1} + b_i)` from stock candle ops is
//! a (N, 3) x (3, width) GEMM, a phase add, a sine, a bias add and a product, each a pass over a
//! (N, width) tensor with its own allocation; predicting the 2,097,152 voxel centres of a
//! SemanticKITTI grid runs four such layers. Here the argument `Omega_i x + phi_i` (three FMAs
//! per element), its sine (the MLP's vectorised f32 sine) and the product with `m + b`
//! (`m = z_{i-1} W_i^T` from the GEMM) are one pass. Inference only: the ops have no backward
//! (training uses [`super::Bacon::fields`], whose graph candle differentiates).

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, DType, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use crate::mlp::{ROWS_PER_TASK, Real, contiguous, filled_vec, rows_cols};

simd_kernel! {
    /// Rows of `o = sin(x Omega^T + phi) * (m + b)` (or the sine alone when `m` is empty);
    /// `params` holds the rows Omega^T[0], Omega^T[1], Omega^T[2], phi and, with `m`, b.
    fn filter_rows<T>(o: &mut [std::mem::MaybeUninit<T>], x: &[T], m: &[T], params: &[T]) {
        let w = params.len() / if m.is_empty() { 4 } else { 5 };
        let (o0, rest) = params.split_at(w);
        let (o1, rest) = rest.split_at(w);
        let (o2, rest) = rest.split_at(w);
        let (phi, b) = rest.split_at(w);
        for (r, (o, x)) in o.chunks_exact_mut(w).zip(x.chunks_exact(3)).enumerate() {
            let (x0, x1, x2) = (x[0], x[1], x[2]);
            if m.is_empty() {
                for ((((o, &a0), &a1), &a2), &ph) in o.iter_mut().zip(o0).zip(o1).zip(o2).zip(phi) {
                    o.write((x0 * a0 + x1 * a1 + x2 * a2 + ph).sin_cos_fast().0);
                }
            } else {
                let m = &m[r * w..(r + 1) * w];
                for ((((((o, &a0), &a1), &a2), &ph), &b), &m) in
                    o.iter_mut().zip(o0).zip(o1).zip(o2).zip(phi).zip(b).zip(m)
                {
                    o.write((x0 * a0 + x1 * a1 + x2 * a2 + ph).sin_cos_fast().0 * (m + b));
                }
            }
        }
    }
}

/// `x` holds whole rows of 3, `params` 4 rows of `w` (5 with `m`), `m` is empty or `n` rows
/// of `w` (checked by [`run`]).
fn filter<T: Real>(x: &[T], m: &[T], params: &[T], w: usize) -> Vec<T> {
    let n = x.len() / 3;
    // SAFETY: the output's `n` rows are split into blocks of the same rows as `x` (and `m`);
    // `filter_rows` writes every element of each row, all its row inputs being `w` long.
    unsafe {
        filled_vec(n * w, |out| {
            let rows = ROWS_PER_TASK * w;
            out.par_chunks_mut(rows)
                .zip(x.par_chunks(ROWS_PER_TASK * 3))
                .enumerate()
                .for_each(|(t, (o, x))| {
                    let m = if m.is_empty() {
                        m
                    } else {
                        &m[t * rows..t * rows + o.len()]
                    };
                    filter_rows(o, x, m, params)
                })
        })
    }
}

/// `sin(x Omega^T + phi)` (N, width) from x (N, 3) and params (4, width).
#[derive(Clone, Copy, Debug)]
struct Filter;

/// `sin(x Omega^T + phi) * (m + b)` (N, width) from x (N, 3), m (N, width), params (5, width).
#[derive(Clone, Copy, Debug)]
struct FilterProduct;

fn run(
    x: (&CpuStorage, &Layout),
    m: Option<(&CpuStorage, &Layout)>,
    p: (&CpuStorage, &Layout),
) -> Result<(CpuStorage, Shape)> {
    let (n, three) = rows_cols(x.1)?;
    let (rows, w) = rows_cols(p.1)?;
    let want = if m.is_some() { 5 } else { 4 };
    if three != 3 || rows != want || m.is_some_and(|(_, l)| l.dims() != [n, w]) {
        candle_core::bail!(
            "BACON filter: points {:?}, params {:?}, product {:?}",
            x.1.dims(),
            p.1.dims(),
            m.map(|(_, l)| l.dims().to_vec())
        );
    }
    let out = float_storage!(x.0.dtype(), "BACON filter", |T| {
        let mv = m.map(|(s, l)| contiguous::<T>(s, l)).transpose()?.unwrap_or(&[]);
        filter(contiguous(x.0, x.1)?, mv, contiguous(p.0, p.1)?, w)
    });
    Ok((out, Shape::from((n, w))))
}

impl candle_core::CustomOp2 for Filter {
    fn name(&self) -> &'static str {
        "lode-bacon-filter"
    }

    cpu_fwd!(self, (s1, l1), (s2, l2), { run((s1, l1), None, (s2, l2)) });
}

impl candle_core::CustomOp3 for FilterProduct {
    fn name(&self) -> &'static str {
        "lode-bacon-filter-product"
    }

    cpu_fwd!(self, (s1, l1), (s2, l2), (s3, l3), {
        run((s1, l1), Some((s2, l2)), (s3, l3))
    });
}

/// Whether the fused inference kernel applies (CPU, f32 or f64).
pub(super) fn fusable(x: &Tensor) -> bool {
    x.device().is_cpu() && matches!(x.dtype(), DType::F32 | DType::F64)
}

/// `sin(x Omega^T + phi)`, `params` = [Omega^T; phi] (4, width). Not differentiable.
pub(super) fn filter_first(x: &Tensor, params: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op2_no_bwd(params, &Filter)
}

/// `sin(x Omega^T + phi) * (m + b)`, `params` = [Omega^T; phi; b] (5, width). Not
/// differentiable.
pub(super) fn filter_product(x: &Tensor, m: &Tensor, params: &Tensor) -> Result<Tensor> {
    x.contiguous()?
        .apply_op3_no_bwd(&m.contiguous()?, params, &FilterProduct)
}
