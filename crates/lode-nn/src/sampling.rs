//! Trilinear sampling of the shape-embedding grid `V_se` at query points, with gradients to
//! the embeddings and the exact spatial Jacobian (the paper's §IV-B).
//!
//! Index mapping (the reference's `grid_sample`, align_corners = false, border clamping):
//! a normalised coordinate `x` is the fine voxel position `i = (x + 1) * H - 0.5` (H = 128 on
//! SemanticKITTI, so voxel centres are `x = (i + 0.5) / 128 - 1`); at embedding scale `s` the
//! continuous coarse index is `u = (i - (s - 1) / 2) / s` (for s = 4: `(i - 1.5) / 4`, coarse
//! cell `j` centred on fine voxels `4j..4j+3`), clamped to `[0, size - 1]` per axis. The
//! value is the trilinear blend of the 8 cells around `u`; a cell with no embedding counts as
//! zero (the dense grid is zero there).
//!
//! Rather than materialising the dense `(B, C, X, Y, Z)` grid and gathering from it, the ops
//! gather straight from the sparse embedding rows through a per-cell row table; the result is
//! the same (the dense grid is zero off the sparse rows) without a 33 MB grid and its gradient.

use std::sync::{Arc, OnceLock};

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Device, DeviceLocation, Layout, Result, Shape, Tensor};
use lode_sparse::CoordSet;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::sparse::{cpu_f32, index_tensor, portable, to_vec};

/// How embeddings are read at a point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SampleMode {
    /// Trilinear blend of the 8 surrounding cells (the reference).
    #[default]
    Trilinear,
    /// The nearest cell (the paper's ablation); zero spatial derivative.
    Nearest,
}

const EMPTY: u32 = u32::MAX;

/// Where and how to sample: for each query point, its 8 corner rows in the embedding
/// features (or none), the blend weights, and their derivatives with respect to the
/// normalised point coordinates. Independent of the embedding values, so one plan serves the
/// forward pass, the backward pass and the Jacobian term.
#[derive(Debug, Clone)]
pub struct SamplingPlan {
    rows: Vec<[u32; 8]>,
    weights: Vec<[f32; 8]>,
    /// `d weight / d x` per corner and axis.
    dweights: Vec<[[f32; 3]; 8]>,
    embeddings: usize,
    /// The plan as tensors on the first device the portable path used it on.
    tensors: OnceLock<(DeviceLocation, PlanTensors)>,
}

/// A plan on a device: corner rows `(N 8,)` (an absent corner reads row `embeddings`, a zero
/// row appended to the embeddings), weights `(N, 8, 1)` and their derivatives `(N, 8, 3)`.
#[derive(Debug, Clone)]
struct PlanTensors {
    rows: Tensor,
    weights: Tensor,
    dweights: Tensor,
}

/// The embedding row of every coarse cell of every batch (`EMPTY` where there is none): what a
/// [`SamplingPlan`] looks corners up in. Built once, it serves any number of query points.
#[derive(Debug, Clone)]
pub struct CellTable {
    table: Vec<u32>,
    coarse_dims: [usize; 3],
    half_extent: f32,
    stride: f32,
    batches: usize,
    mode: SampleMode,
    embeddings: usize,
}

impl CellTable {
    /// The table of the embeddings at `coords` (tensor stride = `scale`, coordinates in fine
    /// voxels, cells `coarse_dims` per batch) for queries of at most `batches` batches (at
    /// least those of `coords`), read in `mode`; `half_extent` is H above (128 for
    /// SemanticKITTI).
    pub fn new(
        coords: &CoordSet,
        coarse_dims: [usize; 3],
        half_extent: f32,
        batches: usize,
        mode: SampleMode,
    ) -> Result<Self> {
        let s = coords.stride();
        let [dx, dy, dz] = coarse_dims;
        let batches = coords.batch_count().max(batches);
        let cells = dx * dy * dz;
        let mut table = vec![EMPTY; batches * cells];
        for (row, c) in coords.iter().enumerate() {
            let (b, x, y, z) = (c[0] as usize, c[1] / s, c[2] / s, c[3] / s);
            if x < 0 || y < 0 || z < 0 || x as usize >= dx || y as usize >= dy || z as usize >= dz {
                candle_core::bail!("sampling: embedding voxel {c:?} lies outside the {coarse_dims:?} grid");
            }
            table[b * cells + (x as usize * dy + y as usize) * dz + z as usize] = row as u32;
        }
        Ok(Self {
            table,
            coarse_dims,
            half_extent,
            stride: s as f32,
            batches,
            mode,
            embeddings: coords.len(),
        })
    }

    /// The corner rows of normalised point `p` of batch `b`, their blend weights and the
    /// weights' derivatives (a point of a batch beyond the table reads nothing).
    #[inline]
    fn corners(&self, p: [f32; 3], b: usize) -> ([u32; 8], [f32; 8], [[f32; 3]; 8]) {
        let mut r = [EMPTY; 8];
        let mut w = [0.0f32; 8];
        let mut dw = [[0.0f32; 3]; 8];
        if b >= self.batches {
            return (r, w, dw);
        }
        let [dx, dy, dz] = self.coarse_dims;
        let (sf, half_extent) = (self.stride, self.half_extent);
        let du_dx = half_extent / sf;
        let base = b * dx * dy * dz;
        let mut lo = [0usize; 3];
        let mut hi = [0usize; 3];
        let mut t = [0f32; 3];
        let mut dt = [0f32; 3];
        for a in 0..3 {
            let size = self.coarse_dims[a];
            let i = (p[a] + 1.0) * half_extent - 0.5;
            let u = (i - (sf - 1.0) / 2.0) / sf;
            let max = (size - 1) as f32;
            let (uc, inside) = if u <= 0.0 {
                (0.0, false)
            } else if u >= max {
                (max, false)
            } else {
                (u, true)
            };
            let f = uc.floor();
            lo[a] = f as usize;
            hi[a] = (lo[a] + 1).min(size - 1);
            t[a] = uc - f;
            dt[a] = if inside { du_dx } else { 0.0 };
        }
        match self.mode {
            SampleMode::Trilinear => {
                for c in 0..8 {
                    let bits = [(c >> 2) & 1, (c >> 1) & 1, c & 1];
                    let idx: [usize; 3] = std::array::from_fn(|a| if bits[a] == 1 { hi[a] } else { lo[a] });
                    let f: [f32; 3] = std::array::from_fn(|a| if bits[a] == 1 { t[a] } else { 1.0 - t[a] });
                    let df: [f32; 3] = std::array::from_fn(|a| if bits[a] == 1 { dt[a] } else { -dt[a] });
                    r[c] = self.table[base + (idx[0] * dy + idx[1]) * dz + idx[2]];
                    w[c] = f[0] * f[1] * f[2];
                    dw[c] = [df[0] * f[1] * f[2], f[0] * df[1] * f[2], f[0] * f[1] * df[2]];
                }
            }
            SampleMode::Nearest => {
                let idx: [usize; 3] = std::array::from_fn(|a| if t[a] >= 0.5 { hi[a] } else { lo[a] });
                r[0] = self.table[base + (idx[0] * dy + idx[1]) * dz + idx[2]];
                w[0] = 1.0;
            }
        }
        (r, w, dw)
    }

    /// Whether normalised point `p` of batch `b` reads any embedding (a corner row present
    /// with a non-zero weight): [`SamplingPlan::touches_embedding`] without the plan.
    pub fn touches(&self, p: [f32; 3], b: u32) -> bool {
        let (r, w, _) = self.corners(p, b as usize);
        r.iter().zip(&w).any(|(&r, &w)| r != EMPTY && w != 0.0)
    }
}

impl SamplingPlan {
    /// Plans sampling of the embeddings at `coords` (tensor stride = `scale`, coordinates in
    /// fine voxels, cells `coarse_dims` per batch) at `points` (normalised, `(N, 3)`) of
    /// batches `batch` (`(N,)`). `half_extent` is H above (128 for SemanticKITTI).
    pub fn new(
        coords: &CoordSet,
        coarse_dims: [usize; 3],
        half_extent: f32,
        points: &[[f32; 3]],
        batch: &[u32],
        mode: SampleMode,
    ) -> Result<Self> {
        let batches = batch.iter().map(|&b| b as usize + 1).max().unwrap_or(0);
        let table = CellTable::new(coords, coarse_dims, half_extent, batches, mode)?;
        Self::with_table(&table, points, batch)
    }

    /// [`Self::new`] with the cell table already built.
    pub fn with_table(table: &CellTable, points: &[[f32; 3]], batch: &[u32]) -> Result<Self> {
        if points.len() != batch.len() {
            candle_core::bail!(
                "sampling: {} points but {} batch indices",
                points.len(),
                batch.len()
            );
        }
        let n = points.len();
        let mut rows = vec![[EMPTY; 8]; n];
        let mut weights = vec![[0.0f32; 8]; n];
        let mut dweights = vec![[[0.0f32; 3]; 8]; n];
        rows.par_iter_mut()
            .zip(weights.par_iter_mut())
            .zip(dweights.par_iter_mut())
            .enumerate()
            .for_each(|(q, ((r, w), dw))| {
                (*r, *w, *dw) = table.corners(points[q], batch[q] as usize);
            });
        Ok(Self {
            rows,
            weights,
            dweights,
            embeddings: table.embeddings,
            tensors: OnceLock::new(),
        })
    }

    fn build_tensors(&self, device: &Device) -> Result<PlanTensors> {
        let n = self.rows.len();
        let zero = self.embeddings as u32;
        let rows: Vec<u32> = self
            .rows
            .iter()
            .flatten()
            .map(|&r| if r == EMPTY { zero } else { r })
            .collect();
        let w: Vec<f32> = self.weights.iter().flatten().copied().collect();
        let dw: Vec<f32> = self.dweights.iter().flatten().flatten().copied().collect();
        Ok(PlanTensors {
            rows: index_tensor(rows, device)?,
            weights: Tensor::from_vec(w, (n, 8, 1), device)?,
            dweights: Tensor::from_vec(dw, (n, 8, 3), device)?,
        })
    }

    fn tensors(&self, device: &Device) -> Result<PlanTensors> {
        if let Some((loc, t)) = self.tensors.get()
            && *loc == device.location()
        {
            return Ok(t.clone());
        }
        let t = self.build_tensors(device)?;
        let _ = self.tensors.set((device.location(), t.clone()));
        Ok(t)
    }

    /// `(N, 8, C)`: the embeddings at each point's 8 corners (zero where a corner has none).
    fn corners(&self, embeddings: &Tensor, t: &PlanTensors) -> Result<Tensor> {
        let (n_emb, c) = embeddings.dims2()?;
        if n_emb != self.embeddings {
            candle_core::bail!(
                "trilinear-sample: plan for {} embeddings, got {n_emb}",
                self.embeddings
            );
        }
        let padded = Tensor::cat(
            &[
                embeddings,
                &Tensor::zeros((1, c), embeddings.dtype(), embeddings.device())?,
            ],
            0,
        )?;
        padded.index_select(&t.rows, 0)?.reshape((self.len(), 8, c))
    }

    /// Whether point `q` reads any embedding (a corner row present with a non-zero weight);
    /// where it does not, the sampled e(x) is exactly zero.
    pub fn touches_embedding(&self, q: usize) -> bool {
        self.rows[q]
            .iter()
            .zip(&self.weights[q])
            .any(|(&r, &w)| r != EMPTY && w != 0.0)
    }

    /// Number of query points.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether there is no query point.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
}

/// Scatter-adds per-query contributions `coef(q, c) * vec(q)` into embedding rows, in a
/// fixed order (queries ascending), so the gradient is deterministic.
fn scatter_rows(plan: &SamplingPlan, c: usize, coef: impl Fn(usize, usize) -> f32, vec: &[f32]) -> Vec<f32> {
    let mut out = vec![0.0f32; plan.embeddings * c];
    for (q, rows) in plan.rows.iter().enumerate() {
        let v = &vec[q * c..(q + 1) * c];
        for (k, &r) in rows.iter().enumerate() {
            if r == EMPTY {
                continue;
            }
            let a = coef(q, k);
            if a == 0.0 {
                continue;
            }
            let o = &mut out[r as usize * c..(r as usize + 1) * c];
            o.iter_mut().zip(v).for_each(|(o, v)| *o += a * v);
        }
    }
    out
}

#[derive(Debug, Clone)]
struct SampleOp {
    plan: Arc<SamplingPlan>,
}

impl CustomOp1 for SampleOp {
    fn name(&self) -> &'static str {
        "trilinear-sample"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n_emb, c) = l.shape().dims2()?;
        if n_emb != self.plan.embeddings {
            candle_core::bail!(
                "trilinear-sample: plan for {} embeddings, got {n_emb}",
                self.plan.embeddings
            );
        }
        let v = cpu_f32(s, l, "embeddings")?;
        let n = self.plan.len();
        let mut out = vec![0.0f32; n * c];
        out.par_chunks_mut(c.max(1)).enumerate().for_each(|(q, o)| {
            for (k, &r) in self.plan.rows[q].iter().enumerate() {
                let w = self.plan.weights[q][k];
                if r != EMPTY && w != 0.0 {
                    let src = &v[r as usize * c..(r as usize + 1) * c];
                    o.iter_mut().zip(src).for_each(|(o, s)| *o += w * s);
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((n, c))))
    }

    fn bwd(&self, v: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (_, c) = v.dims2()?;
        let g = to_vec(grad)?;
        let plan = &self.plan;
        let out = scatter_rows(plan, c, |q, k| plan.weights[q][k], &g);
        Ok(Some(Tensor::from_vec(out, v.shape(), v.device())?))
    }
}

/// `e(x)`: the embeddings `(N_emb, C)` sampled at the plan's points -> `(N, C)`, with
/// gradient to the embeddings.
pub fn sample_embeddings(embeddings: &Tensor, plan: &Arc<SamplingPlan>) -> Result<Tensor> {
    if portable(embeddings) {
        let t = plan.tensors(embeddings.device())?;
        let w = t.weights.to_dtype(embeddings.dtype())?;
        return plan.corners(embeddings, &t)?.broadcast_mul(&w)?.sum(1);
    }
    embeddings
        .contiguous()?
        .apply_op1(SampleOp { plan: plan.clone() })
}

#[derive(Debug, Clone)]
struct JacobianTermOp {
    plan: Arc<SamplingPlan>,
}

impl CustomOp2 for JacobianTermOp {
    fn name(&self) -> &'static str {
        "trilinear-jacobian-term"
    }

    cpu_fwd!(self, (s1, l1), (s2, l2), {
        let (_, c) = l1.shape().dims2()?;
        let (n, c2) = l2.shape().dims2()?;
        if c != c2 || n != self.plan.len() {
            candle_core::bail!("trilinear-jacobian-term: shapes do not match the plan");
        }
        let v = cpu_f32(s1, l1, "embeddings")?;
        let h = cpu_f32(s2, l2, "df/de")?;
        let mut out = vec![0.0f32; n * 3];
        out.par_chunks_mut(3).enumerate().for_each(|(q, o)| {
            let hq = &h[q * c..(q + 1) * c];
            for (k, &r) in self.plan.rows[q].iter().enumerate() {
                if r == EMPTY {
                    continue;
                }
                let src = &v[r as usize * c..(r as usize + 1) * c];
                let dot: f32 = src.iter().zip(hq).map(|(a, b)| a * b).sum();
                let dw = self.plan.dweights[q][k];
                for a in 0..3 {
                    o[a] += dw[a] * dot;
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((n, 3))))
    });

    fn bwd(
        &self,
        v: &Tensor,
        h: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (_, c) = v.dims2()?;
        let g = to_vec(grad)?;
        let hv = to_vec(h)?;
        let vv = to_vec(v)?;
        let plan = &self.plan;
        // coef(q, k) = grad_out[q] . dw[q][k]
        let coef = |q: usize, k: usize| {
            let dw = plan.dweights[q][k];
            g[q * 3] * dw[0] + g[q * 3 + 1] * dw[1] + g[q * 3 + 2] * dw[2]
        };
        let gv = scatter_rows(plan, c, coef, &hv);
        let n = plan.len();
        let mut gh = vec![0.0f32; n * c];
        gh.par_chunks_mut(c.max(1)).enumerate().for_each(|(q, o)| {
            for (k, &r) in plan.rows[q].iter().enumerate() {
                let a = coef(q, k);
                if r != EMPTY && a != 0.0 {
                    let src = &vv[r as usize * c..(r as usize + 1) * c];
                    o.iter_mut().zip(src).for_each(|(o, s)| *o += a * s);
                }
            }
        });
        Ok((
            Some(Tensor::from_vec(gv, v.shape(), v.device())?),
            Some(Tensor::from_vec(gh, h.shape(), h.device())?),
        ))
    }
}

/// The embedding part of the exact input gradient: `(df/de) · (de/dx)` `(N, 3)`, given
/// `df_de` `(N, C)` (the MLP's gradient with respect to its embedding input). Add it to the
/// positional-encoding part of grad_x f to get the full gradient. Differentiable with
/// respect to both the embeddings and `df_de`.
pub fn embedding_jacobian_term(
    embeddings: &Tensor,
    df_de: &Tensor,
    plan: &Arc<SamplingPlan>,
) -> Result<Tensor> {
    if portable(embeddings) {
        let (n, c) = df_de.dims2()?;
        if n != plan.len() || c != embeddings.dim(1)? {
            candle_core::bail!("trilinear-jacobian-term: shapes do not match the plan");
        }
        let t = plan.tensors(embeddings.device())?;
        let dw = t.dweights.to_dtype(embeddings.dtype())?;
        // (N, 8): each corner's embedding . df/de, then weighted by d weight / dx per axis.
        let dots = plan
            .corners(embeddings, &t)?
            .broadcast_mul(&df_de.unsqueeze(1)?)?
            .sum_keepdim(2)?;
        return dots.broadcast_mul(&dw)?.sum(1);
    }
    embeddings
        .contiguous()?
        .apply_op2(&df_de.contiguous()?, JacobianTermOp { plan: plan.clone() })
}
