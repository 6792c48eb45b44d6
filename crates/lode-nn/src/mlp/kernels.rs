//! The fused CPU kernels of the sine layers: `sin(omega (p + b))`, its vector-Jacobian
//! product `u omega cos(omega (p + b))` and the backward passes of both, plus `input W^T` for
//! an input outside the graph. Each is a candle custom op over contiguous f32 or f64 rows,
//! multithreaded in fixed blocks of rows so sums do not depend on the thread count, with its
//! elementwise loops multiversioned by `simd_kernel!`. The BACON baseline's kernels and batch
//! norm's share the helpers ([`Real`], [`filled_vec`], [`sum_in_order`]).

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, DType, Layout, Result, Shape, Tensor};
use rayon::prelude::*;
use std::mem::MaybeUninit;

/// Rows per parallel task; fixed (not derived from the thread count) so that the bias-gradient
/// sums are added in the same order on every machine.
pub(crate) const ROWS_PER_TASK: usize = 64;

pub(crate) trait Real: candle_core::WithDType {
    fn sin_cos_fast(self) -> (Self, Self);
    fn lit(v: f64) -> Self;
}

impl Real for f64 {
    #[inline(always)]
    fn sin_cos_fast(self) -> (f64, f64) {
        self.sin_cos()
    }
    #[inline(always)]
    fn lit(v: f64) -> f64 {
        v
    }
}

impl Real for f32 {
    #[inline(always)]
    fn sin_cos_fast(self) -> (f32, f32) {
        sin_cos_f32(self)
    }
    #[inline(always)]
    fn lit(v: f64) -> f32 {
        v as f32
    }
}

/// sin and cos of one f32 from one range reduction, branch-free so that loops over it
/// vectorise. Cody-Waite reduction by pi/2 in three parts, then the cephes minimax
/// polynomials on [-pi/4, pi/4]; the quadrant comes from the low bits of the rounding sum, so
/// there is no float-to-int conversion in the loop. Absolute error below 5e-7 for
/// |x| < 3000 (tested against f64); the MLP's pre-activations are far below that.
#[inline(always)]
pub(crate) fn sin_cos_f32(x: f32) -> (f32, f32) {
    const FRAC_2_PI: f32 = std::f32::consts::FRAC_2_PI;
    const P1: f32 = 1.570_312_5;
    const P2: f32 = 4.837_513e-4;
    const P3: f32 = 7.549_79e-8;
    // Round to nearest with the 1.5 * 2^23 trick: the low mantissa bits of `k` are then q in
    // two's complement (for |q| < 2^22), and `k - MAGIC` is q as a float.
    const MAGIC: f32 = 12_582_912.0;
    let k = x * FRAC_2_PI + MAGIC;
    let q = k - MAGIC;
    let qb = k.to_bits();
    let r = ((x - q * P1) - q * P2) - q * P3;
    let r2 = r * r;
    let s = r + r * r2 * (-1.666_665_5e-1 + r2 * (8.332_161e-3 + r2 * -1.951_529_6e-4));
    let c = 1.0 - 0.5 * r2 + r2 * r2 * (4.166_664_6e-2 + r2 * (-1.388_731_6e-3 + r2 * 2.443_315_7e-5));
    let swap = (qb & 1) != 0;
    let (sb, cb) = if swap { (c, s) } else { (s, c) };
    let sin_sign = (qb & 2) << 30;
    let cos_sign = (qb.wrapping_add(1) & 2) << 30;
    (
        f32::from_bits(sb.to_bits() ^ sin_sign),
        f32::from_bits(cb.to_bits() ^ cos_sign),
    )
}

pub(crate) fn contiguous<'a, T: candle_core::WithDType>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [T]> {
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&s.as_slice::<T>()?[a..b]),
        None => candle_core::bail!("fused CPU op: non-contiguous input {:?}", l.shape()),
    }
}

pub(crate) fn rows_cols(l: &Layout) -> Result<(usize, usize)> {
    match l.dims() {
        [r, c] => Ok((*r, *c)),
        d => candle_core::bail!("fused MLP op: expected a matrix, got {d:?}"),
    }
}

simd_kernel! {
    /// Rows of `o = sin(om (p + b))`.
    fn act_rows<T>(o: &mut [MaybeUninit<T>], p: &[T], b: &[T], om: T) {
        for (o, p) in o.chunks_exact_mut(b.len()).zip(p.chunks_exact(b.len())) {
            for ((o, &p), &b) in o.iter_mut().zip(p).zip(b) {
                o.write((om * (p + b)).sin_cos_fast().0);
            }
        }
    }
}

simd_kernel! {
    /// Rows of `dp = g om cos(om (p + b))`, with `acc += dp` (column sums).
    fn act_bwd_rows<T>(dp: &mut [MaybeUninit<T>], acc: &mut [T], p: &[T], b: &[T], g: &[T], om: T) {
        let w = b.len();
        for ((dp, p), g) in dp.chunks_exact_mut(w).zip(p.chunks_exact(w)).zip(g.chunks_exact(w)) {
            for ((((dp, acc), &p), &b), &g) in dp.iter_mut().zip(acc.iter_mut()).zip(p).zip(b).zip(g) {
                let v = g * om * (om * (p + b)).sin_cos_fast().1;
                dp.write(v);
                *acc += v;
            }
        }
    }
}

simd_kernel! {
    /// Rows of `o = u om cos(om (p + b))`; `u` has as many rows as `p` or one row.
    fn vjp_rows<T>(o: &mut [MaybeUninit<T>], p: &[T], b: &[T], u: &[T], om: T) {
        let w = b.len();
        let broadcast = u.len() == w;
        for (r, (o, p)) in o.chunks_exact_mut(w).zip(p.chunks_exact(w)).enumerate() {
            let u = if broadcast { u } else { &u[r * w..(r + 1) * w] };
            for (((o, &p), &b), &u) in o.iter_mut().zip(p).zip(b).zip(u) {
                o.write(u * om * (om * (p + b)).sin_cos_fast().1);
            }
        }
    }
}

/// One row of the backward of [`vjp_rows`]: `dp = -om^2 sin(a) u g` (and `acc_b += dp`), and
/// `om cos(a) g` handed to `put` with its column of `du`.
#[inline(always)]
fn vjp_bwd_row<T: Real, D>(
    dp: &mut [MaybeUninit<T>],
    du: &mut [D],
    acc_b: &mut [T],
    p: &[T],
    b: &[T],
    u: &[T],
    g: &[T],
    om: T,
    om2: T,
    put: impl Fn(&mut D, T),
) {
    for ((((((dp, du), acc), &p), &b), &u), &g) in dp
        .iter_mut()
        .zip(du.iter_mut())
        .zip(acc_b.iter_mut())
        .zip(p)
        .zip(b)
        .zip(u)
        .zip(g)
    {
        let (s, c) = (om * (p + b)).sin_cos_fast();
        let v = om2 * s * u * g;
        dp.write(v);
        *acc += v;
        put(du, om * c * g);
    }
}

simd_kernel! {
    /// Rows of the backward of [`vjp_rows`] for a full `u`: `dp = -om^2 sin(a) u g` (and
    /// `acc_b += dp`), `du = om cos(a) g`.
    fn vjp_bwd_rows<T>(dp: &mut [MaybeUninit<T>], du: &mut [MaybeUninit<T>], acc_b: &mut [T], p: &[T], b: &[T], u: &[T], g: &[T], om: T, om2: T) {
        let w = b.len();
        for ((((dp, du), p), u), g) in dp
            .chunks_exact_mut(w)
            .zip(du.chunks_exact_mut(w))
            .zip(p.chunks_exact(w))
            .zip(u.chunks_exact(w))
            .zip(g.chunks_exact(w))
        {
            vjp_bwd_row(dp, du, acc_b, p, b, u, g, om, om2, |du, v| {
                du.write(v);
            });
        }
    }
}

simd_kernel! {
    /// [`vjp_bwd_rows`] for a one-row `u`: `du` is the column sum `acc_u`.
    fn vjp_bwd_rows_broadcast<T>(dp: &mut [MaybeUninit<T>], acc_u: &mut [T], acc_b: &mut [T], p: &[T], b: &[T], u: &[T], g: &[T], om: T, om2: T) {
        let w = b.len();
        for ((dp, p), g) in dp.chunks_exact_mut(w).zip(p.chunks_exact(w)).zip(g.chunks_exact(w)) {
            vjp_bwd_row(dp, acc_u, acc_b, p, b, u, g, om, om2, |du, v| *du += v);
        }
    }
}

/// Writes `rows` into the tail of `spare` (uninitialised output rows).
fn write_rows<T: Copy>(spare: &mut [MaybeUninit<T>], rows: &[T]) {
    for (o, &v) in spare.iter_mut().zip(rows) {
        o.write(v);
    }
}

/// A `len`-element output filled by `fill`; the buffer is never zeroed first (a full pass
/// over 33 MB per op at the reference size).
///
/// # Safety
///
/// `fill` must initialise every element of the `len`-element slice it is given: the elements
/// are read as `T` afterwards. The row kernels write one element per element of their input
/// rows, so a caller must have checked that every input has the shape the output's length
/// assumes (a short bias or cotangent would leave elements unwritten). If `fill` unwinds,
/// nothing is read.
pub(crate) unsafe fn filled_vec<T>(len: usize, fill: impl FnOnce(&mut [MaybeUninit<T>])) -> Vec<T> {
    let mut out = Vec::with_capacity(len);
    fill(&mut out.spare_capacity_mut()[..len]);
    // SAFETY: `fill` initialised all `len` elements (this function's contract).
    unsafe { out.set_len(len) };
    out
}

/// `input W^T` for an input that is not in the graph: (N, in) x (out, in) -> (N, out), whose
/// backward returns the weight gradient only.
#[derive(Clone, Copy, Debug)]
pub(super) struct ConstInputLinear;

impl candle_core::CustomOp2 for ConstInputLinear {
    fn name(&self) -> &'static str {
        "lode-const-input-linear"
    }

    cpu_fwd!(self, (s1, l1), (s2, l2), {
        let (m, k) = rows_cols(l1)?;
        let (n, k2) = rows_cols(l2)?;
        if k != k2 {
            candle_core::bail!("const-input linear: input ({m}, {k}) with weight ({n}, {k2})");
        }
        let out = s1.matmul(s2, (1, m, n, k), l1, &l2.transpose(0, 1)?)?;
        Ok((out, Shape::from((m, n))))
    });

    fn bwd(
        &self,
        input: &Tensor,
        _weight: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        Ok((None, Some(grad.t()?.matmul(input)?)))
    }
}

/// `h = sin(omega (p + b))`: p (N, W), b (W,) -> (N, W).
#[derive(Clone, Copy, Debug)]
pub(super) struct SineAct {
    pub(super) omega: f64,
}

/// `p` holds whole rows of width `w` and `b.len() == w` (checked by [`SineAct::cpu_fwd`]).
fn sine_act<T: Real>(p: &[T], b: &[T], w: usize, omega: f64) -> Vec<T> {
    debug_assert!(b.len() == w && p.len().is_multiple_of(w));
    let om = T::lit(omega);
    // SAFETY: the output has as many elements as `p` and is split into the same blocks of
    // whole rows; `act_rows` writes every element of each row (rows of `w` zipped with rows
    // of `p` and with `b`, all `w` long).
    unsafe {
        filled_vec(p.len(), |out| {
            out.par_chunks_mut(ROWS_PER_TASK * w)
                .zip(p.par_chunks(ROWS_PER_TASK * w))
                .for_each(|(o, p)| act_rows(o, p, b, om))
        })
    }
}

impl candle_core::CustomOp2 for SineAct {
    fn name(&self) -> &'static str {
        "lode-sine-act"
    }

    cpu_fwd!(self, (s1, l1), (s2, l2), {
        let (_, w) = rows_cols(l1)?;
        if l2.dims() != [w] {
            candle_core::bail!("sine act: bias {:?} for width {w}", l2.dims());
        }
        let out = float_storage!(s1.dtype(), "sine act", |T| {
            let (p, b) = (contiguous::<T>(s1, l1)?, contiguous::<T>(s2, l2)?);
            sine_act(p, b, w, self.omega)
        });
        Ok((out, l1.shape().clone()))
    });

    fn bwd(
        &self,
        p: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        // dp = grad * omega cos(omega (p + b)), db = column sums of dp, packed as (N + 1, W).
        let n = p.dim(0)?;
        let packed = p.apply_op3_no_bwd(b, &grad.contiguous()?, &SineActBwd { omega: self.omega })?;
        let dp = packed.narrow(0, 0, n)?;
        let db = packed.narrow(0, n, 1)?.reshape(b.dims())?;
        Ok((Some(dp), Some(db)))
    }
}

/// Backward of [`SineAct`]: (p, b, grad) -> (N + 1, W) = [dp; db].
#[derive(Clone, Copy, Debug)]
struct SineActBwd {
    omega: f64,
}

/// `p` and `g` hold the same whole rows of width `w` and `b.len() == w` (checked by
/// [`SineActBwd::cpu_fwd`]).
fn sine_act_bwd<T: Real>(p: &[T], b: &[T], g: &[T], w: usize, omega: f64) -> Vec<T> {
    debug_assert!(b.len() == w && g.len() == p.len() && p.len().is_multiple_of(w));
    let om = T::lit(omega);
    let n = p.len() / w;
    // SAFETY: the first `n` rows are split into the blocks of `p` and `g`, and
    // `act_bwd_rows` writes every element of each row (all its inputs are whole rows of
    // `w`, and `b` is `w` long); `write_rows` writes the last row from the `w` column sums.
    unsafe {
        filled_vec((n + 1) * w, |out| {
            let (dp, db) = out.split_at_mut(n * w);
            let partial: Vec<Vec<T>> = dp
                .par_chunks_mut(ROWS_PER_TASK * w)
                .zip(p.par_chunks(ROWS_PER_TASK * w))
                .zip(g.par_chunks(ROWS_PER_TASK * w))
                .map(|((dp, p), g)| {
                    let mut acc = vec![T::lit(0.0); w];
                    act_bwd_rows(dp, &mut acc, p, b, g, om);
                    acc
                })
                .collect();
            write_rows(db, &sum_in_order(partial, w));
        })
    }
}

/// Column sums of per-task partial sums, added in task order (deterministic).
pub(crate) fn sum_in_order<T: Real>(partial: Vec<Vec<T>>, w: usize) -> Vec<T> {
    let mut total = vec![T::lit(0.0); w];
    for acc in partial {
        for (t, a) in total.iter_mut().zip(acc) {
            *t += a;
        }
    }
    total
}

impl candle_core::CustomOp3 for SineActBwd {
    fn name(&self) -> &'static str {
        "lode-sine-act-bwd"
    }

    cpu_fwd!(self, (s1, l1), (s2, l2), (s3, l3), {
        let (n, w) = rows_cols(l1)?;
        if l2.dims() != [w] || l3.dims() != [n, w] {
            candle_core::bail!(
                "sine act bwd: bias {:?} and grad {:?} for ({n}, {w})",
                l2.dims(),
                l3.dims()
            );
        }
        let out = float_storage!(s1.dtype(), "sine act bwd", |T| {
            let (p, b, g) = (
                contiguous::<T>(s1, l1)?,
                contiguous::<T>(s2, l2)?,
                contiguous::<T>(s3, l3)?,
            );
            sine_act_bwd(p, b, g, w, self.omega)
        });
        Ok((out, Shape::from((n + 1, w))))
    });
}

/// `v = u * omega cos(omega (p + b))`: p (N, W), b (W,), u (N, W) or (1, W) -> (N, W).
#[derive(Clone, Copy, Debug)]
pub(super) struct SineVjp {
    pub(super) omega: f64,
}

/// `p` holds whole rows of width `w`, `b.len() == w` and `u` is one row or as many rows as
/// `p` (checked by [`SineVjp::cpu_fwd`]).
fn sine_vjp<T: Real>(p: &[T], b: &[T], u: &[T], w: usize, omega: f64) -> Vec<T> {
    debug_assert!(b.len() == w && (u.len() == w || u.len() == p.len()) && p.len().is_multiple_of(w));
    let om = T::lit(omega);
    let broadcast = u.len() == w;
    let chunk = ROWS_PER_TASK * w;
    // SAFETY: the output has as many elements as `p`, split into the same blocks of whole
    // rows; `vjp_rows` writes every element of each row (rows of `p`, `b` and the row of
    // `u` it reads are all `w` long).
    unsafe {
        filled_vec(p.len(), |out| {
            out.par_chunks_mut(chunk)
                .zip(p.par_chunks(chunk))
                .enumerate()
                .for_each(|(t, (o, p))| {
                    let u = if broadcast {
                        u
                    } else {
                        &u[t * chunk..t * chunk + p.len()]
                    };
                    vjp_rows(o, p, b, u, om)
                })
        })
    }
}

impl candle_core::CustomOp3 for SineVjp {
    fn name(&self) -> &'static str {
        "lode-sine-vjp"
    }

    cpu_fwd!(self, (s1, l1), (s2, l2), (s3, l3), {
        let (n, w) = rows_cols(l1)?;
        if l2.dims() != [w] || (l3.dims() != [n, w] && l3.dims() != [1, w]) {
            candle_core::bail!(
                "sine vjp: bias {:?} and cotangent {:?} for ({n}, {w})",
                l2.dims(),
                l3.dims()
            );
        }
        let out = float_storage!(s1.dtype(), "sine vjp", |T| {
            let (p, b, u) = (
                contiguous::<T>(s1, l1)?,
                contiguous::<T>(s2, l2)?,
                contiguous::<T>(s3, l3)?,
            );
            sine_vjp(p, b, u, w, self.omega)
        });
        Ok((out, l1.shape().clone()))
    });

    fn bwd(
        &self,
        p: &Tensor,
        b: &Tensor,
        u: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        // With a = omega (p + b): dp = -omega^2 sin(a) u grad, db = column sums of dp,
        // du = omega cos(a) grad (column sums of it when u is a broadcast row).
        let (n, w) = p.dims2()?;
        let bias: Vec<f64> = b.to_dtype(DType::F64)?.to_vec1()?;
        let packed = p.apply_op3_no_bwd(
            u,
            &grad.contiguous()?,
            &SineVjpBwd {
                omega: self.omega,
                bias,
            },
        )?;
        let dp = packed.narrow(0, 0, n)?;
        let db = packed.narrow(0, n, 1)?.reshape(w)?;
        let du = packed.narrow(0, n + 1, u.dim(0)?)?;
        Ok((Some(dp), Some(db), Some(du)))
    }
}

/// Backward of [`SineVjp`]: (p, u, grad) -> [dp (N rows); db (1 row); du (N or 1 rows)].
#[derive(Clone, Debug)]
struct SineVjpBwd {
    omega: f64,
    bias: Vec<f64>,
}

/// `p` and `g` hold the same whole rows of width `w`, `b.len() == w` and `u` is one row or
/// as many rows as `p` (checked by [`SineVjpBwd::cpu_fwd`]).
fn sine_vjp_bwd<T: Real>(p: &[T], b: &[T], u: &[T], g: &[T], w: usize, omega: f64) -> Vec<T> {
    debug_assert!(b.len() == w && g.len() == p.len() && (u.len() == w || u.len() == p.len()));
    let om = T::lit(omega);
    let om2 = T::lit(-omega * omega);
    let n = p.len() / w;
    let broadcast = u.len() == w;
    let u_rows = if broadcast { 1 } else { n };
    let chunk = ROWS_PER_TASK * w;
    // SAFETY: `dp` (n rows) is split into the blocks of `p` and `g` (and, for a full `u`,
    // `du` into those of `u`), and the row kernels write every element of each row, all
    // their inputs being whole rows of `w`; `write_rows` writes `db` and, for a one-row `u`,
    // `du` from `w` column sums.
    unsafe {
        filled_vec((n + 1 + u_rows) * w, |out| {
            let (dp, rest) = out.split_at_mut(n * w);
            let (db, du) = rest.split_at_mut(w);
            // Per task: partial sums of db (and of du when u is a broadcast row), added in task
            // order.
            if broadcast {
                let partial: Vec<(Vec<T>, Vec<T>)> = dp
                    .par_chunks_mut(chunk)
                    .zip(p.par_chunks(chunk))
                    .zip(g.par_chunks(chunk))
                    .map(|((dp, p), g)| {
                        let mut acc_b = vec![T::lit(0.0); w];
                        let mut acc_u = vec![T::lit(0.0); w];
                        vjp_bwd_rows_broadcast(dp, &mut acc_u, &mut acc_b, p, b, u, g, om, om2);
                        (acc_b, acc_u)
                    })
                    .collect();
                let (pb, pu): (Vec<Vec<T>>, Vec<Vec<T>>) = partial.into_iter().unzip();
                write_rows(db, &sum_in_order(pb, w));
                write_rows(du, &sum_in_order(pu, w));
            } else {
                let partial: Vec<Vec<T>> = dp
                    .par_chunks_mut(chunk)
                    .zip(du.par_chunks_mut(chunk))
                    .zip(p.par_chunks(chunk).zip(u.par_chunks(chunk)))
                    .zip(g.par_chunks(chunk))
                    .map(|(((dp, du), (p, u)), g)| {
                        let mut acc_b = vec![T::lit(0.0); w];
                        vjp_bwd_rows(dp, du, &mut acc_b, p, b, u, g, om, om2);
                        acc_b
                    })
                    .collect();
                write_rows(db, &sum_in_order(partial, w));
            }
        })
    }
}

impl candle_core::CustomOp3 for SineVjpBwd {
    fn name(&self) -> &'static str {
        "lode-sine-vjp-bwd"
    }

    cpu_fwd!(self, (s1, l1), (s2, l2), (s3, l3), {
        let (n, w) = rows_cols(l1)?;
        if (l2.dims() != [n, w] && l2.dims() != [1, w]) || l3.dims() != [n, w] || self.bias.len() != w {
            candle_core::bail!(
                "sine vjp bwd: bias ({},), cotangent {:?} and grad {:?} for ({n}, {w})",
                self.bias.len(),
                l2.dims(),
                l3.dims()
            );
        }
        let u_rows = l2.dims()[0];
        let out = float_storage!(s1.dtype(), "sine vjp bwd", |T| {
            let b: Vec<T> = self.bias.iter().map(|&b| T::lit(b)).collect();
            let (p, u, g) = (
                contiguous::<T>(s1, l1)?,
                contiguous::<T>(s2, l2)?,
                contiguous::<T>(s3, l3)?,
            );
            sine_vjp_bwd(p, &b, u, g, w, self.omega)
        });
        Ok((out, Shape::from((n + 1 + u_rows, w))))
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_sin_cos_matches_f64() {
        let mut worst = 0f64;
        let mut x = -3000.0f32;
        while x < 3000.0 {
            let (s, c) = sin_cos_f32(x);
            let (se, ce) = (x as f64).sin_cos();
            worst = worst.max((s as f64 - se).abs()).max((c as f64 - ce).abs());
            x += 0.0137;
        }
        assert!(worst < 5e-7, "worst abs error {worst}");
    }
}
