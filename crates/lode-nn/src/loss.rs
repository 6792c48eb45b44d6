//! The four SDF loss terms of the reference (the paper's L_LODE, §III-B), each reported separately.
//!
//! | term | formula | points | weight |
//! |---|---|---|---|
//! | sdf | abs(f) | on-surface | 3000 |
//! | inter | exp(-100 abs(f)) | off-surface | 100 |
//! | normal | 1 - cos(g, n) | on-surface | 100 |
//! | eikonal | abs(norm(g) - 1) | all | 50 |
//!
//! Every mean runs over ALL N points of the batch, the points a term does not apply to counted
//! as zeros (the reference's `torch.where(mask, term, 0).mean()`), so a term's value depends on
//! the on/off ratio of the batch exactly as in the reference.

use candle_core::backprop::GradStore;
use candle_core::{D, Result, Tensor, Var};
use serde::{Deserialize, Serialize};

/// Weights of the SDF loss terms; the defaults are the reference's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SdfLossWeights {
    /// Weight of mean(abs(f) on-surface) (3000).
    pub sdf: f64,
    /// Weight of mean(exp(-inter_alpha abs(f)) off-surface) (100).
    pub inter: f64,
    /// Weight of mean(1 - cos(grad f, n) on-surface) (100).
    pub normal: f64,
    /// Weight of mean(abs(norm(grad f) - 1)) over all points (50).
    pub eikonal: f64,
    /// The factor inside the inter term's exponential (100).
    pub inter_alpha: f64,
}

impl Default for SdfLossWeights {
    fn default() -> Self {
        Self {
            sdf: 3000.0,
            inter: 100.0,
            normal: 100.0,
            eikonal: 50.0,
            inter_alpha: 100.0,
        }
    }
}

/// The loss terms as scalar tensors (still in the graph): unweighted means, and the weighted
/// total to call `backward()` on.
#[derive(Clone, Debug)]
pub struct SdfLosses {
    /// mean(abs(f) * on)
    pub sdf: Tensor,
    /// mean(exp(-alpha abs(f)) * off)
    pub inter: Tensor,
    /// mean((1 - cos(g, n)) * on)
    pub normal: Tensor,
    /// mean(abs(norm(g) - 1))
    pub eikonal: Tensor,
    /// sum of the weighted terms
    pub total: Tensor,
}

/// The loss values as numbers, for logs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct SdfLossValues {
    /// Unweighted sdf term.
    pub sdf: f64,
    /// Unweighted inter term.
    pub inter: f64,
    /// Unweighted normal term.
    pub normal: f64,
    /// Unweighted eikonal term.
    pub eikonal: f64,
    /// Weighted total.
    pub total: f64,
}

impl SdfLossValues {
    /// Adds `scale` times `v` to every term (the share of a chunk or of a scale).
    pub fn add_scaled(&mut self, v: &SdfLossValues, scale: f64) {
        self.sdf += scale * v.sdf;
        self.inter += scale * v.inter;
        self.normal += scale * v.normal;
        self.eikonal += scale * v.eikonal;
        self.total += scale * v.total;
    }
}

impl SdfLosses {
    /// Copies the five scalars to the host.
    pub fn values(&self) -> Result<SdfLossValues> {
        let v = |t: &Tensor| -> Result<f64> { t.to_dtype(candle_core::DType::F64)?.to_scalar() };
        Ok(SdfLossValues {
            sdf: v(&self.sdf)?,
            inter: v(&self.inter)?,
            normal: v(&self.normal)?,
            eikonal: v(&self.eikonal)?,
            total: v(&self.total)?,
        })
    }
}

/// Added under the square root of norm(g) so that its derivative stays finite at g = 0 (an
/// offset of 1e-10 in the norm).
pub(crate) const NORM_EPS_SQ: f64 = 1e-20;
/// Lower bound of the norms in cos(g, n), as PyTorch's `cosine_similarity` (eps 1e-8).
pub(crate) const COS_EPS: f64 = 1e-8;

/// The four SDF terms and their weighted total.
///
/// - `f`: (N, 1) SDF values,
/// - `grad_x`: (N, 3) grad_x f,
/// - `normals`: (N, 3) surface normals (any values where `on_surface` is 0),
/// - `on_surface`: (N,) or (N, 1), 1 for on-surface and 0 for off-surface points, same dtype.
pub fn sdf_losses(
    f: &Tensor,
    grad_x: &Tensor,
    normals: &Tensor,
    on_surface: &Tensor,
    weights: &SdfLossWeights,
) -> Result<SdfLosses> {
    let n = f.dim(0)?;
    let on = on_surface.reshape((n, 1))?;
    let off = on.affine(-1.0, 1.0)?;
    let f = f.reshape((n, 1))?;
    let abs_f = f.abs()?;

    let sdf = abs_f.mul(&on)?.mean_all()?;
    let inter = (abs_f * -weights.inter_alpha)?.exp()?.mul(&off)?.mean_all()?;

    let g_norm = (grad_x.sqr()?.sum_keepdim(D::Minus1)? + NORM_EPS_SQ)?.sqrt()?; // (N, 1)
    let n_norm = normals.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?;
    let dot = grad_x.mul(normals)?.sum_keepdim(D::Minus1)?;
    let cos = dot.div(&(g_norm.clamp(COS_EPS, f64::INFINITY)? * n_norm.clamp(COS_EPS, f64::INFINITY)?)?)?;
    let normal = cos.affine(-1.0, 1.0)?.mul(&on)?.mean_all()?;
    let eikonal = (g_norm - 1.0)?.abs()?.mean_all()?;

    let total = ((((&sdf * weights.sdf)? + (&inter * weights.inter)?)? + (&normal * weights.normal)?)?
        + (&eikonal * weights.eikonal)?)?;
    Ok(SdfLosses {
        sdf,
        inter,
        normal,
        eikonal,
        total,
    })
}

/// The SDF losses of a batch and the gradients of their weighted total with respect to the
/// MLP's parameters and to the embedding `e` (grad_x f in the reference mode, e held fixed), by
/// the fastest path this MLP and device allow: on the CPU, for a one-output SIREN in f32, the
/// fused engine (tiles of points through every pass while they are in the caches, no graph;
/// `mlp/engine.rs`); otherwise one candle graph over the whole batch. Both give the same
/// numbers to rounding (tested); the engine's do not depend on the thread count.
///
/// `e`: (N, d_e) or None, `x`, `normals`: (N, 3), `on_surface`: (N,) 0/1. The caller
/// back-propagates `d_loss_d_e` into the encoder (see [`ChunkedSdfBackward`]).
pub fn sdf_backward(
    mlp: &crate::Mlp,
    e: Option<&Tensor>,
    x: &Tensor,
    normals: &Tensor,
    on_surface: &Tensor,
    weights: &SdfLossWeights,
) -> Result<ChunkedSdfBackward> {
    if mlp.fused_step_applies(x) {
        mlp.sdf_step_fused(e, x, normals, on_surface, weights)
    } else {
        sdf_backward_chunked(mlp, e, x, normals, on_surface, weights, x.dim(0)?.max(1))
    }
}

/// What [`sdf_backward_chunked`] returns.
#[derive(Debug)]
pub struct ChunkedSdfBackward {
    /// The loss terms over the whole batch.
    pub values: SdfLossValues,
    /// Gradients of the weighted total with respect to the MLP's parameters.
    pub grads: GradStore,
    /// (N, d_e) gradient of the total with respect to the embedding, when one was given (the
    /// fused engine of [`sdf_backward`] leaves it out for an embedding that is a constant, in
    /// no graph): the caller back-propagates it into the encoder with
    /// `(e * d_loss_d_e).sum_all()?.backward()`.
    pub d_loss_d_e: Option<Tensor>,
}

/// The SDF losses of a batch and their gradients, computed `chunk` points at a time and
/// accumulated: exactly the gradient of one backward over the whole batch (every term is a sum
/// over points divided by N), with peak memory proportional to `chunk` instead of N. This is
/// for memory, not speed: at the reference size on the 2-core CPU it does the same work on one
/// thread (1.58 against 1.54 core-seconds per step with chunks of 8,000) and spins more on two
/// (2.4 against 1.9 CPU-s), as the products get shorter (`LODE_MLP_PROFILE=1 cargo bench -p
/// lode-nn --bench mlp_step`, docs/RESULTS.md). grad_x f is taken in the reference mode
/// (e held fixed); the exact mode needs the sampler's de/dx and goes through
/// [`crate::Mlp::forward_with_input_grad`].
///
/// `e`: (N, d_e) or None, `x`, `normals`: (N, 3), `on_surface`: (N,) 0/1.
pub fn sdf_backward_chunked(
    mlp: &crate::Mlp,
    e: Option<&Tensor>,
    x: &Tensor,
    normals: &Tensor,
    on_surface: &Tensor,
    weights: &SdfLossWeights,
    chunk: usize,
) -> Result<ChunkedSdfBackward> {
    let n = x.dim(0)?;
    if n == 0 || chunk == 0 {
        candle_core::bail!("sdf_backward_chunked: empty batch or chunk size 0");
    }
    let vars = mlp.vars();
    let mut grads: Option<GradStore> = None;
    let mut values = SdfLossValues::default();
    let mut de_parts = Vec::new();
    let on_surface = on_surface.reshape(n)?;
    let mut start = 0;
    while start < n {
        let len = chunk.min(n - start);
        let share = len as f64 / n as f64;
        let e_leaf = match e {
            Some(e) => Some(Var::from_tensor(
                &e.narrow(0, start, len)?.detach().contiguous()?,
            )?),
            None => None,
        };
        let xc = x.narrow(0, start, len)?;
        let out = mlp.forward_with_input_grad(
            e_leaf.as_ref().map(|v| v.as_tensor()),
            &xc,
            crate::InputGradMode::Reference,
        )?;
        let losses = sdf_losses(
            &out.f,
            &out.grad_x,
            &normals.narrow(0, start, len)?,
            &on_surface.narrow(0, start, len)?,
            weights,
        )?;
        values.add_scaled(&losses.values()?, share);
        let mut g = (losses.total * share)?.backward()?;
        if let Some(leaf) = &e_leaf {
            let ge = g.remove(leaf.as_tensor()).map_or_else(|| leaf.zeros_like(), Ok)?;
            de_parts.push(ge);
        }
        grads = Some(match grads {
            None => g,
            Some(mut acc) => {
                for v in &vars {
                    if let Some(new) = g.get(v.as_tensor()) {
                        let sum = match acc.get(v.as_tensor()) {
                            Some(old) => old.add(new)?,
                            None => new.clone(),
                        };
                        acc.insert(v.as_tensor(), sum);
                    }
                }
                acc
            }
        });
        start += len;
    }
    let d_loss_d_e = if de_parts.is_empty() {
        None
    } else {
        Some(Tensor::cat(&de_parts, 0)?)
    };
    Ok(ChunkedSdfBackward {
        values,
        grads: grads.expect("at least one chunk"),
        d_loss_d_e,
    })
}
