//! Batch norm and its activation in one CPU pass, with a hand-written backward.
//!
//! The U-Net applies `act(gamma (x - mean) / sqrt(var + eps) + beta)` to the (N, C) features of
//! every convolution. Built from stock candle ops that is about eight elementwise passes over
//! the features forward (two of them reductions over rows, which candle runs column-strided)
//! and, in backward, a reduction for every broadcast plus a gradient accumulation per node:
//! measured, the largest share of the shipped CPU model's training step after the sparse
//! convolutions (`cargo bench -p lode-nn --bench model -- train_step`, docs/RESULTS.md).
//!
//! Here the batch statistics take two read passes (the mean, then the centred squares: no
//! cancellation), the normalised and activated output one pass, and the backward two: the
//! column sums `sum g` and `sum g xhat`, then `dx = gamma / sigma (g - sum g / N - xhat
//! sum(g xhat) / N)` with `g = dy act'(z)`. Column sums are accumulated in f64 per fixed block
//! of rows and added in block order, so the result does not depend on the thread count.
//!
//! [`bn_act`] is used on the CPU for f32; [`bn_act_plain`] is the same function from stock
//! candle ops (any device), and the tests hold the two against each other and against finite
//! differences.

use candle_core::{CpuStorage, DType, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use crate::mlp::{contiguous, sum_in_order};

/// Activation functions of the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Activation {
    /// ELU with alpha 1 (the U-Net).
    Elu,
    /// LeakyReLU with the given negative slope (the shape-embedding head: 0.01; 0 is the
    /// ReLU of extension A's networks, [`Activation::RELU`]).
    LeakyRelu(f64),
}

impl Activation {
    /// ReLU, as a leaky ReLU of slope 0 (one fused kernel for both).
    pub const RELU: Activation = Activation::LeakyRelu(0.0);
}

impl Activation {
    /// Applies the activation elementwise.
    pub fn apply(self, x: &Tensor) -> Result<Tensor> {
        match self {
            Activation::Elu => x.elu(1.0),
            Activation::LeakyRelu(s) => x.maximum(&(x * s)?),
        }
    }
}

/// Rows per parallel block; fixed so that column sums are added in the same order everywhere.
const BLOCK_ROWS: usize = 2048;

/// The activation after the norm, as the fused kernels see it.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Act {
    Identity,
    Elu,
    Leaky(f32),
}

impl Act {
    fn of(a: Option<Activation>) -> Act {
        match a {
            None => Act::Identity,
            Some(Activation::Elu) => Act::Elu,
            Some(Activation::LeakyRelu(s)) => Act::Leaky(s as f32),
        }
    }

    /// The activation as a const code (0 identity, 1 ELU, 2 leaky) and the leaky slope.
    fn code(self) -> (u8, f32) {
        match self {
            Act::Identity => (0, 0.0),
            Act::Elu => (1, 0.0),
            Act::Leaky(s) => (2, s),
        }
    }
}

/// (act(z), act'(z)) for the activation code `A` ([`Act::code`]), branch-free so that loops
/// over it vectorise.
#[inline(always)]
fn value_slope<const A: u8>(z: f32, leaky: f32) -> (f32, f32) {
    match A {
        0 => (z, 1.0),
        1 => {
            let e = exp_neg(z.min(0.0));
            let pos = z > 0.0;
            (if pos { z } else { e - 1.0 }, if pos { 1.0 } else { e })
        }
        _ => {
            let pos = z > 0.0;
            (if pos { z } else { z * leaky }, if pos { 1.0 } else { leaky })
        }
    }
}

/// e^x for x <= 0 (inputs below -87 give 0), branch-free: x = n ln 2 + r with |r| <= ln 2 / 2
/// (Cody-Waite in two parts), e^r by its degree-6 Taylor polynomial (relative error below
/// 2e-7 on that interval), 2^n from the exponent bits.
#[inline(always)]
pub(crate) fn exp_neg(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const MAGIC: f32 = 12_582_912.0;
    let x = x.max(-87.0);
    let k = x * LOG2E + MAGIC;
    let n = k - MAGIC;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // n is in [-126, 0]: the low bits of k hold it in two's complement.
    let n_int = (k.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
    p * f32::from_bits(((n_int + 127) as u32) << 23)
}

/// Calls `$f::<A>(.., leaky)` with the activation code `A` of `$act` as a constant.
macro_rules! with_act {
    ($act:expr, $f:ident($($arg:expr),*)) => {
        match $act.code() {
            (0, s) => $f::<0>($($arg,)* s),
            (1, s) => $f::<1>($($arg,)* s),
            (_, s) => $f::<2>($($arg,)* s),
        }
    };
}

simd_kernel! {
    /// Column sums of rows of `x` into `acc`.
    fn sum_rows(acc: &mut [f64], x: &[f32]) {
        for row in x.chunks_exact(acc.len()) {
            for (a, &v) in acc.iter_mut().zip(row) {
                *a += v as f64;
            }
        }
    }
}

simd_kernel! {
    /// Column sums of `(x - mean)^2` into `acc`.
    fn sq_dev_rows(acc: &mut [f64], x: &[f32], mean: &[f64]) {
        for row in x.chunks_exact(acc.len()) {
            for ((a, &v), &m) in acc.iter_mut().zip(row).zip(mean) {
                let d = v as f64 - m;
                *a += d * d;
            }
        }
    }
}

/// The four parameter rows [mean; inv; gamma; beta] of a (4, C) slice.
#[inline(always)]
fn rows4(p: &[f32]) -> (&[f32], &[f32], &[f32], &[f32]) {
    let c = p.len() / 4;
    (&p[..c], &p[c..2 * c], &p[2 * c..3 * c], &p[3 * c..])
}

// The loops below zip equal-length slices (no bounds checks) so that they vectorise.

#[inline(always)]
fn fwd_impl<const A: u8>(o: &mut [f32], x: &[f32], p: &[f32], leaky: f32) {
    let (mean, inv, gamma, beta) = rows4(p);
    for (o, x) in o.chunks_exact_mut(mean.len()).zip(x.chunks_exact(mean.len())) {
        for ((((o, &x), &m), &i), (&g, &b)) in
            o.iter_mut().zip(x).zip(mean).zip(inv).zip(gamma.iter().zip(beta))
        {
            *o = value_slope::<A>(g * (x - m) * i + b, leaky).0;
        }
    }
}

simd_kernel! {
    /// Rows of `o = act(gamma (x - mean) inv + beta)`, `p` = [mean; inv; gamma; beta].
    fn fwd_rows(o: &mut [f32], x: &[f32], p: &[f32], act: Act) {
        with_act!(act, fwd_impl(o, x, p))
    }
}

#[inline(always)]
fn bwd1_impl<const A: u8>(
    g: &mut [f32],
    sg: &mut [f64],
    sgx: &mut [f64],
    x: &[f32],
    dy: &[f32],
    p: &[f32],
    leaky: f32,
) {
    let (mean, inv, gamma, beta) = rows4(p);
    let c = mean.len();
    for ((g, x), dy) in g
        .chunks_exact_mut(c)
        .zip(x.chunks_exact(c))
        .zip(dy.chunks_exact(c))
    {
        for ((((g, &x), &dy), (&m, &i)), ((&ga, &b), (sg, sgx))) in g
            .iter_mut()
            .zip(x)
            .zip(dy)
            .zip(mean.iter().zip(inv))
            .zip(gamma.iter().zip(beta).zip(sg.iter_mut().zip(sgx.iter_mut())))
        {
            let xh = (x - m) * i;
            let gj = dy * value_slope::<A>(ga * xh + b, leaky).1;
            *g = gj;
            *sg += gj as f64;
            *sgx += (gj * xh) as f64;
        }
    }
}

simd_kernel! {
    /// Rows of `g = dy act'(z)`, with the column sums of `g` and `g xhat`.
    fn bwd1_rows(g: &mut [f32], sg: &mut [f64], sgx: &mut [f64], x: &[f32], dy: &[f32], p: &[f32], act: Act) {
        with_act!(act, bwd1_impl(g, sg, sgx, x, dy, p))
    }
}

simd_kernel! {
    /// Rows of `g = scale (g - mean_g - xhat mean_gx)` in place.
    fn bwd2_rows(g: &mut [f32], x: &[f32], p: &[f32], scale: &[f32], mean_g: &[f32], mean_gx: &[f32]) {
        let (mean, inv, _, _) = rows4(p);
        let c = mean.len();
        for (g, x) in g.chunks_exact_mut(c).zip(x.chunks_exact(c)) {
            for (((g, &x), (&m, &i)), (&s, (&mg, &mgx))) in g
                .iter_mut()
                .zip(x)
                .zip(mean.iter().zip(inv))
                .zip(scale.iter().zip(mean_g.iter().zip(mean_gx)))
            {
                *g = s * (*g - mg - (x - m) * i * mgx);
            }
        }
    }
}

/// The batch statistics of (N, C) features: (2, C) = [mean; biased variance].
struct BnStats;

impl candle_core::CustomOp1 for BnStats {
    fn name(&self) -> &'static str {
        "lode-bn-stats"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, c) = l.shape().dims2()?;
        let x = contiguous::<f32>(s, l)?;
        let inv_n = 1.0 / n.max(1) as f64;
        let block = |f: &(dyn Fn(&mut [f64], &[f32]) + Sync)| -> Vec<f64> {
            let partial = x
                .par_chunks(BLOCK_ROWS * c)
                .map(|x| {
                    let mut acc = vec![0f64; c];
                    f(&mut acc, x);
                    acc
                })
                .collect();
            sum_in_order(partial, c).iter().map(|s| s * inv_n).collect()
        };
        let mean = block(&|acc, x| sum_rows(acc, x));
        let var = block(&|acc, x| sq_dev_rows(acc, x, &mean));
        let out: Vec<f32> = mean.iter().chain(&var).map(|&v| v as f32).collect();
        Ok((CpuStorage::F32(out), Shape::from((2, c))))
    }
}

/// `act(gamma (x - mean) inv + beta)` of x (N, C) and params (4, C) = [mean; inv; gamma; beta],
/// where `inv = 1 / sqrt(var + eps)`. With `batch_stats`, mean and inv are x's own statistics
/// and the backward differentiates through them (training); otherwise they are constants.
#[derive(Clone, Copy, Debug)]
struct BnAct {
    act: Act,
    batch_stats: bool,
}

impl candle_core::CustomOp2 for BnAct {
    fn name(&self) -> &'static str {
        "lode-bn-act"
    }

    cpu_fwd!(self, (s1, l1), (s2, l2), {
        let (_, c) = l1.shape().dims2()?;
        let (x, p) = (contiguous::<f32>(s1, l1)?, contiguous::<f32>(s2, l2)?);
        if p.len() != 4 * c {
            candle_core::bail!("fused batch norm: parameters {:?} for {c} channels", l2.dims());
        }
        let act = self.act;
        let mut out = vec![0f32; x.len()];
        out.par_chunks_mut(BLOCK_ROWS * c)
            .zip(x.par_chunks(BLOCK_ROWS * c))
            .for_each(|(o, x)| fwd_rows(o, x, p, act));
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    });

    fn bwd(
        &self,
        x: &Tensor,
        params: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let n = x.dim(0)?;
        let packed = x.apply_op3_no_bwd(params, &grad.contiguous()?, &BnActBwd(*self))?;
        let dx = packed.narrow(0, 0, n)?;
        // (4, C): no gradient for the statistics rows (they are recomputed from x, or buffers).
        let dgb = packed.narrow(0, n, 2)?;
        let dparams = Tensor::cat(&[&dgb.zeros_like()?, &dgb], 0)?;
        Ok((Some(dx), Some(dparams)))
    }
}

/// Backward of [`BnAct`]: (x, params, dy) -> (N + 2, C) = [dx; dgamma; dbeta].
struct BnActBwd(BnAct);

impl candle_core::CustomOp3 for BnActBwd {
    fn name(&self) -> &'static str {
        "lode-bn-act-bwd"
    }

    cpu_fwd!(self, (s1, l1), (s2, l2), (s3, l3), {
        let (n, c) = l1.shape().dims2()?;
        let (x, p, dy) = (
            contiguous::<f32>(s1, l1)?,
            contiguous::<f32>(s2, l2)?,
            contiguous::<f32>(s3, l3)?,
        );
        if dy.len() != x.len() || p.len() != 4 * c {
            candle_core::bail!("fused batch norm backward: mismatched inputs");
        }
        let act = self.0.act;
        let mut out = vec![0f32; (n + 2) * c];
        let (dx, tail) = out.split_at_mut(n * c);
        // Pass 1: g = dy act'(z) into dx, with the column sums of g and g xhat per block.
        let partial: Vec<(Vec<f64>, Vec<f64>)> = dx
            .par_chunks_mut(BLOCK_ROWS * c)
            .zip(x.par_chunks(BLOCK_ROWS * c))
            .zip(dy.par_chunks(BLOCK_ROWS * c))
            .map(|((g, x), dy)| {
                let (mut sg, mut sgx) = (vec![0f64; c], vec![0f64; c]);
                bwd1_rows(g, &mut sg, &mut sgx, x, dy, p, act);
                (sg, sgx)
            })
            .collect();
        let (sg, sgx): (Vec<_>, Vec<_>) = partial.into_iter().unzip();
        let (sum_g, sum_gx) = (sum_in_order(sg, c), sum_in_order(sgx, c));
        // Pass 2: dx = gamma inv (g - mean g - xhat mean(g xhat)) in training, gamma inv g
        // with constant statistics.
        let inv_n = if self.0.batch_stats {
            1.0 / n.max(1) as f64
        } else {
            0.0
        };
        let mean_g: Vec<f32> = sum_g.iter().map(|s| (s * inv_n) as f32).collect();
        let mean_gx: Vec<f32> = sum_gx.iter().map(|s| (s * inv_n) as f32).collect();
        let scale: Vec<f32> = (0..c).map(|j| p[2 * c + j] * p[c + j]).collect();
        dx.par_chunks_mut(BLOCK_ROWS * c)
            .zip(x.par_chunks(BLOCK_ROWS * c))
            .for_each(|(g, x)| bwd2_rows(g, x, p, &scale, &mean_g, &mean_gx));
        for (t, v) in tail.iter_mut().zip(sum_gx.iter().chain(&sum_g)) {
            *t = *v as f32;
        }
        Ok((CpuStorage::F32(out), Shape::from((n + 2, c))))
    });
}

/// Whether [`bn_act`] runs fused for this input.
fn fused(x: &Tensor) -> bool {
    x.device().is_cpu() && x.dtype() == DType::F32 && x.rank() == 2
}

/// What [`bn_act`] applies after normalising: `act(weight xhat + bias)`, with `eps` added to
/// the variance.
#[derive(Debug, Clone, Copy)]
pub(crate) struct BnAffine<'a> {
    /// (C,).
    pub(crate) weight: &'a Tensor,
    /// (C,).
    pub(crate) bias: &'a Tensor,
    pub(crate) eps: f64,
    pub(crate) act: Option<Activation>,
}

/// `act(batch_norm(x))` for (N, C) features. `stats`: Some((mean, var)) (C,) constants (the
/// running statistics, evaluation), or None for the batch's own (training; then also returns
/// them, detached, for the running averages).
pub(crate) fn bn_act(
    x: &Tensor,
    stats: Option<(&Tensor, &Tensor)>,
    affine: BnAffine<'_>,
) -> Result<(Tensor, Option<(Tensor, Tensor)>)> {
    if !fused(x) {
        return bn_act_plain(x, stats, affine);
    }
    let x = x.contiguous()?;
    let (mean, var, batch) = match stats {
        Some((m, v)) => (m.clone(), v.clone(), None),
        None => {
            let s = x.apply_op1_no_bwd(&BnStats)?;
            let (m, v) = (s.get(0)?, s.get(1)?);
            (m.clone(), v.clone(), Some((m, v)))
        }
    };
    let inv = (var + affine.eps)?.sqrt()?.recip()?;
    let params = Tensor::stack(&[&mean.detach(), &inv.detach(), affine.weight, affine.bias], 0)?;
    let op = BnAct {
        act: Act::of(affine.act),
        batch_stats: batch.is_some(),
    };
    Ok((x.apply_op2(&params, op)?, batch))
}

/// [`bn_act`] from stock candle ops (any device, any float dtype).
pub(crate) fn bn_act_plain(
    x: &Tensor,
    stats: Option<(&Tensor, &Tensor)>,
    affine: BnAffine<'_>,
) -> Result<(Tensor, Option<(Tensor, Tensor)>)> {
    let (mean, var, batch) = match stats {
        Some((m, v)) => (m.unsqueeze(0)?, v.unsqueeze(0)?, None),
        None => {
            let mean = x.mean_keepdim(0)?;
            let var = x.broadcast_sub(&mean)?.sqr()?.mean_keepdim(0)?;
            let b = (mean.detach().squeeze(0)?, var.detach().squeeze(0)?);
            (mean, var, Some(b))
        }
    };
    let inv = (var + affine.eps)?.sqrt()?.recip()?;
    let y = x
        .broadcast_sub(&mean)?
        .broadcast_mul(&inv)?
        .broadcast_mul(&affine.weight.unsqueeze(0)?)?
        .broadcast_add(&affine.bias.unsqueeze(0)?)?;
    let y = match affine.act {
        Some(a) => a.apply(&y)?,
        None => y,
    };
    Ok((y, batch))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn inputs(n: usize, c: usize, seed: u64) -> (Tensor, Var, Var) {
        let dev = Device::Cpu;
        let x = (Tensor::randn(0.3f32, 1.7, (n, c), &dev).unwrap() * (1.0 + seed as f64)).unwrap();
        let w = Var::from_tensor(&Tensor::randn(1f32, 0.3, c, &dev).unwrap()).unwrap();
        let b = Var::from_tensor(&Tensor::randn(0f32, 0.5, c, &dev).unwrap()).unwrap();
        (x, w, b)
    }

    /// The parameters `w`, `b` with eps 1e-5 and `act`.
    fn affine<'a>(w: &'a Var, b: &'a Var, act: Option<Activation>) -> BnAffine<'a> {
        BnAffine {
            weight: w.as_tensor(),
            bias: b.as_tensor(),
            eps: 1e-5,
            act,
        }
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar()
            .unwrap()
    }

    /// The fused op equals the stock-op version in value, batch statistics and every gradient
    /// (input, weight, bias), in training and evaluation, for each activation, with blocks
    /// that do not divide N.
    #[test]
    fn fused_matches_plain_ops() {
        let acts = [None, Some(Activation::Elu), Some(Activation::LeakyRelu(0.01))];
        for (k, act) in acts.into_iter().enumerate() {
            for train in [true, false] {
                // Draws (unseeded) whose pre-activation lies within 1e-5 of the leaky ReLU's
                // kink are drawn again: there the two ops' roundings may fall on either side,
                // and the slopes 1 and 0.01 differ (a spurious failure, seen once).
                let (x, w, b, rm, rv) = (0..100)
                    .map(|_| {
                        let (x, w, b) = inputs(BLOCK_ROWS * 2 + 37, 24, k as u64);
                        let rm = Tensor::randn(0f32, 0.5, 24, &Device::Cpu).unwrap();
                        let rv = Tensor::rand(0.5f32, 2.0, 24, &Device::Cpu).unwrap();
                        (x, w, b, rm, rv)
                    })
                    .find(|(x, w, b, rm, rv)| {
                        if act != Some(Activation::LeakyRelu(0.01)) {
                            return true;
                        }
                        let stats = (!train).then_some((rm, rv));
                        let (pre, _) = bn_act_plain(x, stats, affine(w, b, None)).unwrap();
                        let near: f32 = pre
                            .abs()
                            .unwrap()
                            .flatten_all()
                            .unwrap()
                            .min(0)
                            .unwrap()
                            .to_scalar()
                            .unwrap();
                        near > 1e-5
                    })
                    .expect("a draw away from the kink");
                let x = Var::from_tensor(&x).unwrap();
                let stats = (!train).then_some((&rm, &rv));
                // A weighted sum as the loss so that the output gradient is not uniform.
                let coef = Tensor::randn(0f32, 1.0, x.shape(), &Device::Cpu).unwrap();
                let run = |f: &dyn Fn() -> (Tensor, Option<(Tensor, Tensor)>)| {
                    let (y, s) = f();
                    let g = (&y * &coef).unwrap().sum_all().unwrap().backward().unwrap();
                    let grads =
                        [x.as_tensor(), w.as_tensor(), b.as_tensor()].map(|v| g.get(v).unwrap().clone());
                    (y, s, grads)
                };
                let (yf, sf, gf) = run(&|| bn_act(x.as_tensor(), stats, affine(&w, &b, act)).unwrap());
                let (yp, sp, gp) = run(&|| bn_act_plain(x.as_tensor(), stats, affine(&w, &b, act)).unwrap());
                assert!(max_diff(&yf, &yp) < 2e-5, "{act:?} train {train}: value");
                assert_eq!(sf.is_some(), train);
                if let (Some(f), Some(p)) = (sf, sp) {
                    assert!(max_diff(&f.0, &p.0) < 1e-5 && max_diff(&f.1, &p.1) < 1e-4);
                }
                for (i, (f, p)) in gf.iter().zip(&gp).enumerate() {
                    let scale = p
                        .abs()
                        .unwrap()
                        .flatten_all()
                        .unwrap()
                        .max(0)
                        .unwrap()
                        .to_scalar::<f32>()
                        .unwrap();
                    let d = max_diff(f, p);
                    assert!(
                        d <= 1e-4 * scale.max(1.0),
                        "{act:?} train {train}: gradient {i} off by {d} (scale {scale})"
                    );
                }
            }
        }
    }

    /// Finite differences in f64 arithmetic on the f32 op: the training-mode input gradient
    /// includes the dependence of the batch statistics on x.
    #[test]
    fn input_gradient_matches_finite_differences() {
        let (n, c) = (40, 3);
        let (x, w, b) = inputs(n, c, 3);
        let coef = Tensor::randn(0f32, 1.0, (n, c), &Device::Cpu).unwrap();
        let loss = |x: &Tensor| -> f64 {
            let (y, _) = bn_act(x, None, affine(&w, &b, Some(Activation::Elu))).unwrap();
            (&y * &coef)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap() as f64
        };
        let xv = Var::from_tensor(&x).unwrap();
        let (y, _) = bn_act(xv.as_tensor(), None, affine(&w, &b, Some(Activation::Elu))).unwrap();
        let g = (&y * &coef).unwrap().sum_all().unwrap().backward().unwrap();
        let analytic: Vec<f32> = g
            .get(xv.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let base: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
        let h = 1e-2f32;
        for k in [0, 7, 31, 64, 119] {
            let mut p = base.clone();
            p[k] += h;
            let mut m = base.clone();
            m[k] -= h;
            let t = |v: Vec<f32>| Tensor::from_vec(v, (n, c), &Device::Cpu).unwrap();
            let fd = (loss(&t(p)) - loss(&t(m))) / (2.0 * h as f64);
            let a = analytic[k] as f64;
            assert!(
                (fd - a).abs() < 2e-2 * a.abs().max(1.0),
                "element {k}: analytic {a}, differences {fd}"
            );
        }
    }

    /// The vectorisable exponential against f64's over the ELU's negative range.
    #[test]
    fn exp_neg_is_accurate() {
        let mut worst = 0f64;
        for k in 0..=870_000 {
            let x = -(k as f32) * 1e-4;
            let exact = (x as f64).exp();
            let rel = ((exp_neg(x) as f64) - exact).abs() / exact;
            worst = worst.max(rel);
        }
        assert!(worst < 5e-7, "relative error {worst}");
        assert_eq!(exp_neg(0.0), 1.0);
        assert_eq!(exp_neg(-1e6), exp_neg(-87.0));
    }

    /// The same output for 1 and 2 threads (block order, not thread count, fixes the sums).
    #[test]
    fn deterministic_across_thread_counts() {
        let (x, w, b) = inputs(BLOCK_ROWS * 3 + 5, 16, 1);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let xv = Var::from_tensor(&x).unwrap();
                let (y, s) = bn_act(xv.as_tensor(), None, affine(&w, &b, Some(Activation::Elu))).unwrap();
                let g = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
                let gx: Vec<f32> = g
                    .get(xv.as_tensor())
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1()
                    .unwrap();
                let yv: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
                let sv: Vec<f32> = s.unwrap().1.to_vec1().unwrap();
                (yv, sv, gx)
            })
        };
        assert_eq!(run(1), run(2));
    }
}
