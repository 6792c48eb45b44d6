//! Positional encoding PE(x) of the query points (the paper's §IV-C) and its Jacobian.
//!
//! # Layout of the encoding
//!
//! For a point `x = (x0, x1, x2)`, `L` levels and frequencies `w_k = 2^k` (reference, no pi) or
//! `w_k = 2^k pi` (paper), the encoding is, in this exact column order,
//!
//! ```text
//! [x0, x1, x2,                                   (only with include_input)
//!  sin(w_0 x0), cos(w_0 x0), sin(w_0 x1), cos(w_0 x1), sin(w_0 x2), cos(w_0 x2),
//!  sin(w_1 x0), cos(w_1 x0), ...,
//!  ...,                                          sin(w_{L-1} x2), cos(w_{L-1} x2)]
//! ```
//!
//! that is column `o + 6k + 2j + s` holds `sin` (`s = 0`) or `cos` (`s = 1`) of `w_k x_j`, with
//! `o = 3` with the raw coordinates and `o = 0` without. This is the order of the reference's
//! `PosEncodingNeRF` (loop over levels outside, axes inside, sin before cos), so reference
//! weights keep their meaning. The default (L = 10, xyz included, no pi) has 63 columns.
//!
//! Every column depends on one coordinate only, so the Jacobian dPE/dx is a (D, 3) matrix per
//! point with one non-zero per row: [`PositionalEncoding::jacobian_factors`] returns those
//! non-zeros as an (N, D) tensor, and [`PositionalEncoding::vjp`] contracts a (N, D) cotangent
//! with it into (N, 3) — the form the MLP's input gradient needs. Both are plain tensor ops, so
//! autograd differentiates through them.

use candle_core::{D, DType, Result, Tensor, WithDType};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Which frequencies the encoding uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PeConvention {
    /// `w_k = 2^k`: what the reference code (AIR-DISCOVER/LODE) does.
    #[default]
    NoPi,
    /// `w_k = 2^k pi`: the paper's formula (and NeRF's).
    Pi,
}

/// Configuration of [`PositionalEncoding`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PositionalEncodingConfig {
    /// Number of frequency levels L (reference 10).
    pub levels: usize,
    /// Whether the raw coordinates come first (reference true).
    pub include_input: bool,
    /// Frequency convention (reference: no pi).
    pub convention: PeConvention,
}

impl Default for PositionalEncodingConfig {
    fn default() -> Self {
        Self {
            levels: 10,
            include_input: true,
            convention: PeConvention::NoPi,
        }
    }
}

/// The positional encoding of 3-D points, see the module documentation for the column order.
#[derive(Clone, Debug)]
pub struct PositionalEncoding {
    config: PositionalEncodingConfig,
    /// `w_k`, k = 0..L-1.
    frequencies: Vec<f64>,
}

impl PositionalEncoding {
    /// An encoding with the given configuration.
    pub fn new(config: PositionalEncodingConfig) -> Self {
        let scale = match config.convention {
            PeConvention::NoPi => 1.0,
            PeConvention::Pi => std::f64::consts::PI,
        };
        let frequencies = (0..config.levels).map(|k| scale * 2f64.powi(k as i32)).collect();
        Self { config, frequencies }
    }

    /// The configuration.
    pub fn config(&self) -> &PositionalEncodingConfig {
        &self.config
    }

    /// Number of output columns D = 3 (with the input) + 6 L.
    pub fn out_dim(&self) -> usize {
        self.offset() + 6 * self.config.levels
    }

    fn offset(&self) -> usize {
        if self.config.include_input { 3 } else { 0 }
    }

    /// The frequencies as a (1, L, 1) tensor of `x`'s dtype.
    fn frequency_tensor(&self, x: &Tensor) -> Result<Tensor> {
        Tensor::new(self.frequencies.as_slice(), x.device())?
            .to_dtype(x.dtype())?
            .reshape((1, self.config.levels, 1))
    }

    /// (N, L, 3, 2): `[sin(w_k x_j), cos(w_k x_j)]`, and with `derivative` the matching
    /// derivatives `[w_k cos(w_k x_j), -w_k sin(w_k x_j)]` instead.
    fn harmonics(&self, x: &Tensor, derivative: bool) -> Result<Tensor> {
        let n = x.dim(0)?;
        let w = self.frequency_tensor(x)?;
        let arg = x.unsqueeze(1)?.broadcast_mul(&w)?; // (N, L, 3)
        let (s, c) = (arg.sin()?, arg.cos()?);
        let pair = if derivative {
            Tensor::stack(&[c.broadcast_mul(&w)?, s.broadcast_mul(&w)?.neg()?], 3)?
        } else {
            Tensor::stack(&[s, c], 3)?
        };
        debug_assert_eq!(pair.dims(), &[n, self.config.levels, 3, 2]);
        Ok(pair)
    }

    /// PE(x): (N, 3) points -> (N, D) encoding, same dtype and device as `x`.
    pub fn encode(&self, x: &Tensor) -> Result<Tensor> {
        self.encode_after(None, x)
    }

    /// `[prefix, PE(x)]`: the (N, P) `prefix` (the MLP's embeddings) and the encoding side by
    /// side in one (N, P + D) tensor. On the CPU, when no gradient flows through `x`, it is
    /// written in one pass straight into one buffer (the prefix too, unless a gradient flows
    /// through it), with the same roundings as the tensor ops (`x * w_k`, then `sin` and
    /// `cos`): bitwise the same result.
    pub fn encode_after(&self, prefix: Option<&Tensor>, x: &Tensor) -> Result<Tensor> {
        check_points(x)?;
        let n = x.dim(0)?;
        if let Some(p) = prefix
            && (p.rank() != 2 || p.dim(0)? != n || p.dtype() != x.dtype())
        {
            candle_core::bail!(
                "positional encoding: a prefix of shape {:?} {:?} for {n} points of {:?}",
                p.dims(),
                p.dtype(),
                x.dtype()
            );
        }
        if x.device().is_cpu() && !x.track_op() {
            // A prefix that carries a gradient (training's embeddings) is concatenated by a
            // tensor op, so the gradient reaches it.
            let (fused, tracked) = match prefix {
                Some(p) if p.track_op() => (None, Some(p)),
                p => (p, None),
            };
            let pe = match x.dtype() {
                DType::F32 => self.fill_tensor::<f32>(fused, x, false)?,
                _ => self.fill_tensor::<f64>(fused, x, false)?,
            };
            return match tracked {
                Some(p) => Tensor::cat(&[p, &pe], 1),
                None => Ok(pe),
            };
        }
        let mut parts = Vec::with_capacity(3);
        if let Some(p) = prefix {
            parts.push(p.clone());
        }
        if self.config.include_input {
            parts.push(x.clone());
        }
        if self.config.levels > 0 {
            parts.push(self.harmonics(x, false)?.reshape((n, 6 * self.config.levels))?);
        }
        match parts.len() {
            0 => Tensor::zeros((n, 0), x.dtype(), x.device()),
            1 => Ok(parts.remove(0)),
            _ => Tensor::cat(&parts, 1),
        }
    }

    /// The one-pass CPU form of [`Self::encode_after`] (`derivative`: of
    /// [`Self::jacobian_factors`], no prefix).
    fn fill_tensor<T: PeFloat>(
        &self,
        prefix: Option<&Tensor>,
        x: &Tensor,
        derivative: bool,
    ) -> Result<Tensor> {
        let n = x.dim(0)?;
        let xs = x.flatten_all()?.to_vec1::<T>()?;
        let (pre, width) = match prefix {
            Some(p) => (Some(p.flatten_all()?.to_vec1::<T>()?), p.dim(1)?),
            None => (None, 0),
        };
        let d = self.out_dim();
        let stride = width + d;
        let mut out = vec![T::from_f64(0.0); n * stride];
        if stride > 0 {
            let w: Vec<T> = self.frequencies.iter().map(|&f| T::from_f64(f)).collect();
            let o = self.offset();
            out.par_chunks_mut(stride)
                .zip(xs.par_chunks(3))
                .enumerate()
                .for_each(|(q, (row, p))| {
                    if let Some(pre) = &pre {
                        row[..width].copy_from_slice(&pre[q * width..(q + 1) * width]);
                    }
                    let row = &mut row[width..];
                    if o == 3 {
                        for j in 0..3 {
                            row[j] = if derivative { T::from_f64(1.0) } else { p[j] };
                        }
                    }
                    for (k, &wk) in w.iter().enumerate() {
                        for j in 0..3 {
                            let a = p[j] * wk;
                            let (s, c) = (a.sin(), a.cos());
                            let i = o + 6 * k + 2 * j;
                            if derivative {
                                row[i] = c * wk;
                                row[i + 1] = -(s * wk);
                            } else {
                                row[i] = s;
                                row[i + 1] = c;
                            }
                        }
                    }
                });
        }
        Tensor::from_vec(out, (n, stride), x.device())
    }

    /// The non-zeros of the Jacobian: (N, D) with entry `[i, c]` = dPE_c / dx_{axis(c)} at
    /// point i, where `axis(c)` is [`Self::axis_of_column`].
    pub fn jacobian_factors(&self, x: &Tensor) -> Result<Tensor> {
        check_points(x)?;
        let n = x.dim(0)?;
        if x.device().is_cpu() && !x.track_op() {
            return match x.dtype() {
                DType::F32 => self.fill_tensor::<f32>(None, x, true),
                _ => self.fill_tensor::<f64>(None, x, true),
            };
        }
        let mut parts = Vec::with_capacity(2);
        if self.config.include_input {
            parts.push(x.ones_like()?);
        }
        if self.config.levels > 0 {
            parts.push(self.harmonics(x, true)?.reshape((n, 6 * self.config.levels))?);
        }
        if parts.is_empty() {
            return Tensor::zeros((n, 0), x.dtype(), x.device());
        }
        Tensor::cat(&parts, 1)
    }

    /// The coordinate (0, 1 or 2) that column `c` of the encoding depends on.
    pub fn axis_of_column(&self, c: usize) -> usize {
        let o = self.offset();
        if c < o { c } else { ((c - o) % 6) / 2 }
    }

    /// The full Jacobian dPE/dx as (N, D, 3) (mostly zeros; for tests and small N).
    pub fn jacobian(&self, x: &Tensor) -> Result<Tensor> {
        let factors = self.jacobian_factors(x)?; // (N, D)
        let mask = self.axis_mask(x)?; // (D, 3)
        factors.unsqueeze(2)?.broadcast_mul(&mask.unsqueeze(0)?)
    }

    /// (D, 3) one-hot matrix: row c has a 1 in column `axis_of_column(c)`.
    fn axis_mask(&self, x: &Tensor) -> Result<Tensor> {
        let d = self.out_dim();
        let mut m = vec![0f64; d * 3];
        for c in 0..d {
            m[c * 3 + self.axis_of_column(c)] = 1.0;
        }
        Tensor::from_vec(m, (d, 3), x.device())?.to_dtype(x.dtype())
    }

    /// Vector-Jacobian product: given a cotangent `dpe` (N, D) (for example df/dPE), returns
    /// `sum_c dpe[:, c] dPE_c/dx` (N, 3). Differentiable in `dpe` (x is treated as a constant).
    pub fn vjp(&self, x: &Tensor, dpe: &Tensor) -> Result<Tensor> {
        let n = x.dim(0)?;
        let prod = dpe.mul(&self.jacobian_factors(x)?)?; // (N, D)
        let mut g: Option<Tensor> = None;
        let o = self.offset();
        if o == 3 {
            g = Some(prod.narrow(1, 0, 3)?);
        }
        if self.config.levels > 0 {
            // (N, L, 3, 2) summed over levels and sin/cos.
            let h = prod
                .narrow(1, o, 6 * self.config.levels)?
                .reshape((n, self.config.levels, 3, 2))?
                .sum(D::Minus1)?
                .sum(1)?;
            g = Some(match g {
                Some(g) => g.add(&h)?,
                None => h,
            });
        }
        match g {
            Some(g) => Ok(g),
            None => Tensor::zeros((n, 3), x.dtype(), x.device()),
        }
    }
}

/// The float types of the one-pass encoding: the operations candle's tensor ops apply.
trait PeFloat: WithDType + std::ops::Mul<Output = Self> + std::ops::Neg<Output = Self> {
    fn sin(self) -> Self;
    fn cos(self) -> Self;
}

impl PeFloat for f32 {
    fn sin(self) -> Self {
        f32::sin(self)
    }
    fn cos(self) -> Self {
        f32::cos(self)
    }
}

impl PeFloat for f64 {
    fn sin(self) -> Self {
        f64::sin(self)
    }
    fn cos(self) -> Self {
        f64::cos(self)
    }
}

fn check_points(x: &Tensor) -> Result<()> {
    match x.dims() {
        [_, 3] if x.dtype() == DType::F32 || x.dtype() == DType::F64 => Ok(()),
        _ => candle_core::bail!(
            "positional encoding expects (N, 3) f32/f64 points, got {:?} {:?}",
            x.dims(),
            x.dtype()
        ),
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Var};

    use super::*;

    /// Points spread over the normalised grid, some beyond it and at exact zeros.
    fn points(dtype: DType) -> Tensor {
        let v: Vec<f64> = (0..3 * 517)
            .map(|i| ((i as f64 * 0.6180339887).fract() * 2.4 - 1.2) * if i % 11 == 0 { 0.0 } else { 1.0 })
            .collect();
        Tensor::from_vec(v, (517, 3), &Device::Cpu)
            .unwrap()
            .to_dtype(dtype)
            .unwrap()
    }

    fn bits(t: &Tensor) -> Vec<u64> {
        let t = t.to_dtype(DType::F64).unwrap().flatten_all().unwrap();
        t.to_vec1::<f64>()
            .unwrap()
            .into_iter()
            .map(f64::to_bits)
            .collect()
    }

    /// The one-pass CPU encoding, its Jacobian factors and the prefixed MLP input equal the
    /// tensor-op forms (taken when a gradient flows through `x`) bit for bit.
    #[test]
    fn one_pass_encoding_equals_the_tensor_ops_bitwise() {
        for dtype in [DType::F32, DType::F64] {
            for (levels, include_input, convention) in [
                (10, true, PeConvention::NoPi),
                (10, true, PeConvention::Pi),
                (4, false, PeConvention::NoPi),
                (0, true, PeConvention::NoPi),
            ] {
                let pe = PositionalEncoding::new(PositionalEncodingConfig {
                    levels,
                    include_input,
                    convention,
                });
                let x = points(dtype);
                let tracked = Var::from_tensor(&x).unwrap();
                assert!(!x.track_op() && tracked.track_op());
                let what = format!("{dtype:?} L{levels} {include_input} {convention:?}");
                let fast = pe.encode(&x).unwrap();
                assert_eq!(fast.dims(), &[517, pe.out_dim()], "{what}");
                assert_eq!(
                    bits(&fast),
                    bits(&pe.encode(tracked.as_tensor()).unwrap()),
                    "{what}"
                );
                assert_eq!(
                    bits(&pe.jacobian_factors(&x).unwrap()),
                    bits(&pe.jacobian_factors(tracked.as_tensor()).unwrap()),
                    "{what}"
                );
                let e = (points(dtype).narrow(1, 0, 2).unwrap() * 3.0).unwrap();
                let fused = pe.encode_after(Some(&e), &x).unwrap();
                let cat = Tensor::cat(&[&e, &pe.encode(tracked.as_tensor()).unwrap()], 1).unwrap();
                assert_eq!(fused.dims(), &[517, 2 + pe.out_dim()], "{what}");
                assert_eq!(bits(&fused), bits(&cat), "{what}");
                let e_var = Var::from_tensor(&e).unwrap();
                let with_grad = pe.encode_after(Some(e_var.as_tensor()), &x).unwrap();
                assert!(with_grad.track_op(), "{what}: the embeddings' gradient is cut");
                assert_eq!(bits(&with_grad), bits(&cat), "{what}");
            }
        }
        let pe = PositionalEncoding::new(PositionalEncodingConfig::default());
        let e = Tensor::zeros((4, 2), DType::F32, &Device::Cpu).unwrap();
        let err = pe
            .encode_after(Some(&e), &points(DType::F32))
            .unwrap_err()
            .to_string();
        assert!(err.contains("prefix of shape [4, 2]"), "{err}");
    }
}
