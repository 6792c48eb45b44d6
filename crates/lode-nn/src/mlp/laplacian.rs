//! The fused training step of DiGS's loss: the SDF terms plus the divergence term
//! `w mean_off(clamp(abs(Laplace f), lo, hi))`, with exact gradients with respect to every
//! parameter of a SIREN on the raw coordinates, in one pass over tiles of points with no
//! tensor graph (the same design as [`super::engine`], whose GEMM, loss and block helpers it
//! uses).
//!
//! # The passes
//!
//! Forward mode carries, per point, the value `z`, the three first derivatives `J^k = dz/dx_k`
//! and the Laplacian `L = sum_k d^2 z / dx_k^2` of every layer as one (5 t, width) stack, so
//! that a layer is ONE GEMM of 5 t rows (`Z5 = A5 W^T`, the bias on the value rows only):
//!
//! ```text
//! a = sin(om z)             J_a^k = om c J_z^k          L_a = om c L_z - om^2 s sum_k (J_z^k)^2
//! ```
//!
//! with `s = sin(om z)`, `c = cos(om z)`; the input stack is `[x; e_0; e_1; e_2; 0]`, and the
//! output `[f; grad_x f; Laplace f] = A5 w_o^T`. The loss gives the adjoints of the five output
//! rows, and the adjoint pass runs the same stack downwards, with per layer
//!
//! ```text
//! J̄_z^k = om c J̄_a^k - 2 om^2 s L̄_a J_z^k           L̄_z = om c L̄_a
//! z̄ = om c ā - om^2 s sum_k J̄_a^k J_z^k - L̄_a (om^2 s L_z + om^3 c sum_k (J_z^k)^2)
//! dW += Z̄5^T A5_prev,  db += sum z̄,  Ā5_prev = Z̄5 W
//! ```
//!
//! Three GEMMs of 5 t rows per layer, the work of candle's jets ([`crate::baselines::Jet`])
//! without their graph, allocations and elementwise passes. Tested against the jets' graph
//! (values and every gradient) and against finite differences.

use super::engine::{Acc, Act, Params, View, block_len, matmul, point_loss, sum_blocks};
use super::kernels::sin_cos_f32;
use super::{Mlp, MlpActivation};
use crate::loss::{SdfLossValues, SdfLossWeights};
use candle_core::{DType, Result, Tensor, backprop::GradStore};

/// Points per tile: ten (TILE, width) arrays per layer stay in the caches.
const TILE: usize = 128;

/// What [`Mlp::sdf_divergence_step_fused`] returns.
#[derive(Debug)]
pub(crate) struct DivergenceStep {
    /// The SDF terms; `total` includes the weighted divergence term.
    pub(crate) values: SdfLossValues,
    /// mean(clamp(abs(Laplace f), lo, hi)) over the off-surface points.
    pub(crate) divergence: f64,
    /// Gradients of the total with respect to the MLP's parameters.
    pub(crate) grads: GradStore,
}

/// The divergence term's settings.
struct Divergence {
    weight: f64,
    clamp: [f64; 2],
    /// 1 / (number of off-surface points).
    inv_off: f64,
}

/// Work arrays of one tile, per hidden layer `l`: `a5[l]` (5 t, w) = [s; J_a^0..2; L_a],
/// `c[l]` (t, w), `jz[l]` (3 t, w), `lz[l]` (t, w); the input stack and the adjoints.
struct Scratch {
    a5: Vec<Vec<f32>>,
    c: Vec<Vec<f32>>,
    jz: Vec<Vec<f32>>,
    lz: Vec<Vec<f32>>,
    in5: Vec<f32>,
    zbar: Vec<f32>,
    abar: Vec<f32>,
    out5: Vec<f32>,
    obar: Vec<f32>,
}

impl Scratch {
    fn new(p: &Params) -> Self {
        let hidden = &p.dims[..p.dims.len() - 1];
        let per = |rows: usize| hidden.iter().map(|&(w, _)| vec![0.0; rows * TILE * w]).collect();
        let widest = p.dims.iter().map(|&(o, i)| o.max(i)).max().unwrap_or(0);
        Self {
            a5: per(5),
            c: per(1),
            jz: per(3),
            lz: per(1),
            in5: vec![0.0; 5 * TILE * 3],
            zbar: vec![0.0; 5 * TILE * widest],
            abar: vec![0.0; 5 * TILE * widest],
            out5: vec![0.0; 5 * TILE],
            obar: vec![0.0; 5 * TILE],
        }
    }
}

simd_kernel! {
    /// One layer's activation on the stack `a5` (5 n) = [z; J_z^0..2; L_z] (bias not yet in z):
    /// `a5` becomes [s; J_a^0..2; L_a], with `c`, `jz` (3 n) and `lz` keeping what the adjoint
    /// needs; rows of `b.len()`.
    fn jet_forward_rows(a5: &mut [f32], c: &mut [f32], jz: &mut [f32], lz: &mut [f32], b: &[f32], om: f32) {
        let (n, w) = (c.len(), b.len());
        let (z, rest) = a5.split_at_mut(n);
        let (j0, rest) = rest.split_at_mut(n);
        let (j1, rest) = rest.split_at_mut(n);
        let (j2, l) = rest.split_at_mut(n);
        let (jz0, rest) = jz.split_at_mut(n);
        let (jz1, jz2) = rest.split_at_mut(n);
        let om2 = om * om;
        for o in (0..n).step_by(w) {
            let r = o..o + w;
            let (z, c, l, lz) = (&mut z[r.clone()], &mut c[r.clone()], &mut l[r.clone()], &mut lz[r.clone()]);
            let (j0, j1, j2) = (&mut j0[r.clone()], &mut j1[r.clone()], &mut j2[r.clone()]);
            let (jz0, jz1, jz2) = (&mut jz0[r.clone()], &mut jz1[r.clone()], &mut jz2[r]);
            let b = &b[..w];
            for k in 0..w {
                let (sv, cv) = sin_cos_f32(om * (z[k] + b[k]));
                let (oc, o2s) = (om * cv, om2 * sv);
                z[k] = sv;
                c[k] = cv;
                let (a0, a1, a2) = (j0[k], j1[k], j2[k]);
                jz0[k] = a0;
                jz1[k] = a1;
                jz2[k] = a2;
                j0[k] = oc * a0;
                j1[k] = oc * a1;
                j2[k] = oc * a2;
                lz[k] = l[k];
                l[k] = oc * l[k] - o2s * (a0 * a0 + a1 * a1 + a2 * a2);
            }
        }
    }
}

simd_kernel! {
    /// One layer's adjoint: `zbar` (5 n) = [z̄; J̄_z^0..2; L̄_z] from `abar` (5 n) = [ā; J̄_a^0..2;
    /// L̄_a] and the forward's `s`, `c`, `jz` (3 n), `lz`; `db += sum of the rows of z̄`.
    fn jet_backward_rows(zbar: &mut [f32], db: &mut [f32], abar: &[f32], s: &[f32], c: &[f32], jz: &[f32], lz: &[f32], om: f32) {
        let (n, w) = (c.len(), db.len());
        let (zb, rest) = zbar.split_at_mut(n);
        let (zj0, rest) = rest.split_at_mut(n);
        let (zj1, rest) = rest.split_at_mut(n);
        let (zj2, zl) = rest.split_at_mut(n);
        let (ab, aj0, aj1, aj2, al) = (&abar[..n], &abar[n..2 * n], &abar[2 * n..3 * n], &abar[3 * n..4 * n], &abar[4 * n..5 * n]);
        let (jz0, jz1, jz2) = (&jz[..n], &jz[n..2 * n], &jz[2 * n..3 * n]);
        let om2 = om * om;
        for o in (0..n).step_by(w) {
            let r = o..o + w;
            let (zb, zj0, zj1, zj2, zl) = (&mut zb[r.clone()], &mut zj0[r.clone()], &mut zj1[r.clone()], &mut zj2[r.clone()], &mut zl[r.clone()]);
            let (ab, aj0, aj1, aj2, al) = (&ab[r.clone()], &aj0[r.clone()], &aj1[r.clone()], &aj2[r.clone()], &al[r.clone()]);
            let (s, c, lz) = (&s[r.clone()], &c[r.clone()], &lz[r.clone()]);
            let (jz0, jz1, jz2) = (&jz0[r.clone()], &jz1[r.clone()], &jz2[r]);
            let db = &mut db[..w];
            for k in 0..w {
                let (oc, o2s) = (om * c[k], om2 * s[k]);
                let (g0, g1, g2) = (jz0[k], jz1[k], jz2[k]);
                let la = al[k];
                zj0[k] = oc * aj0[k] - 2.0 * o2s * la * g0;
                zj1[k] = oc * aj1[k] - 2.0 * o2s * la * g1;
                zj2[k] = oc * aj2[k] - 2.0 * o2s * la * g2;
                zl[k] = oc * la;
                let v = oc * ab[k] - o2s * (aj0[k] * g0 + aj1[k] * g1 + aj2[k] * g2)
                    - la * (o2s * lz[k] + om2 * oc * (g0 * g0 + g1 * g1 + g2 * g2));
                zb[k] = v;
                db[k] += v;
            }
        }
    }
}

/// One tile of `t` points `x` (t, 3), `normals` (t, 3), `on` (t,).
#[allow(clippy::too_many_arguments)]
fn tile(
    p: &Params,
    om: f32,
    weights: &SdfLossWeights,
    div: &Divergence,
    inv_n: f64,
    sc: &mut Scratch,
    acc: &mut Acc,
    t: usize,
    x: &[f32],
    normals: &[f32],
    on: &[f32],
) {
    let h = p.dims.len() - 1;
    let (w_out, b_out) = (&p.weights[h], p.biases[h][0]);
    // The input stack [x; e_0; e_1; e_2; 0].
    let in5 = &mut sc.in5[..5 * t * 3];
    in5.fill(0.0);
    in5[..t * 3].copy_from_slice(x);
    for k in 0..3 {
        for i in 0..t {
            in5[(1 + k) * t * 3 + i * 3 + k] = 1.0;
        }
    }

    // Forward.
    for l in 0..h {
        let (w, k) = p.dims[l];
        let (done, rest) = sc.a5.split_at_mut(l);
        let prev: &[f32] = if l == 0 { &sc.in5 } else { &done[l - 1] };
        let a5 = &mut rest[0][..5 * t * w];
        matmul(
            a5,
            w,
            false,
            View::rows(prev, 5 * t, k),
            View::rows(&p.weights[l], w, k).t(),
        );
        jet_forward_rows(
            a5,
            &mut sc.c[l][..t * w],
            &mut sc.jz[l][..3 * t * w],
            &mut sc.lz[l][..t * w],
            &p.biases[l],
            om,
        );
    }
    let last = p.dims[h - 1].0;
    matmul(
        &mut sc.out5[..5 * t],
        1,
        false,
        View::rows(&sc.a5[h - 1], 5 * t, last),
        View::rows(w_out, 1, last).t(),
    );

    // Losses and the adjoints of [f; grad_x f; Laplace f].
    let [lo, hi] = div.clamp;
    for i in 0..t {
        let o = &sc.out5;
        let g = [o[t + i] as f64, o[2 * t + i] as f64, o[3 * t + i] as f64];
        let lap = o[4 * t + i] as f64;
        let nrm = [normals[3 * i], normals[3 * i + 1], normals[3 * i + 2]];
        let (fbar, gbar) = point_loss(
            o[i] as f64 + b_out as f64,
            g,
            nrm,
            on[i],
            weights,
            inv_n,
            &mut acc.terms,
        );
        let mut lbar = 0.0;
        if on[i] == 0.0 {
            let a = lap.abs();
            acc.terms[4] += a.clamp(lo, hi);
            if a > lo && a < hi {
                lbar = div.weight * div.inv_off * lap.signum();
            }
        }
        let ob = &mut sc.obar;
        ob[i] = fbar;
        for k in 0..3 {
            ob[(1 + k) * t + i] = gbar[k] as f32;
        }
        ob[4 * t + i] = lbar as f32;
    }

    // Adjoint, downwards.
    matmul(
        &mut acc.dw[h],
        last,
        true,
        View::rows(&sc.obar, 5 * t, 1).t(),
        View::rows(&sc.a5[h - 1], 5 * t, last),
    );
    acc.db[h][0] += sc.obar[..t].iter().sum::<f32>();
    for (r, &o) in sc.abar[..5 * t * last]
        .chunks_exact_mut(last)
        .zip(&sc.obar[..5 * t])
    {
        r.iter_mut().zip(w_out).for_each(|(a, &wv)| *a = o * wv);
    }
    for l in (0..h).rev() {
        let (w, k) = p.dims[l];
        jet_backward_rows(
            &mut sc.zbar[..5 * t * w],
            &mut acc.db[l],
            &sc.abar[..5 * t * w],
            &sc.a5[l][..t * w],
            &sc.c[l][..t * w],
            &sc.jz[l][..3 * t * w],
            &sc.lz[l][..t * w],
            om,
        );
        let zbar = View::rows(&sc.zbar, 5 * t, w);
        let prev: &[f32] = if l == 0 { &sc.in5 } else { &sc.a5[l - 1] };
        matmul(&mut acc.dw[l], k, true, zbar.t(), View::rows(prev, 5 * t, k));
        if l > 0 {
            matmul(
                &mut sc.abar[..5 * t * k],
                k,
                false,
                zbar,
                View::rows(&p.weights[l], w, k),
            );
        }
    }
}

impl Mlp {
    /// Whether [`Mlp::sdf_divergence_step_fused`] runs for this MLP on `x`: a one-output
    /// SIREN on the raw coordinates (no embedding, no harmonics), f32 on the CPU.
    pub(crate) fn divergence_step_applies(&self, x: &Tensor) -> bool {
        self.dense_step_applies(x)
            && self.config.activation == MlpActivation::Sine
            && self.config.embed_dim == 0
            && self.config.pe.levels == 0
            && self.pe.out_dim() == 3
    }

    /// DiGS's loss of a batch, the SDF terms of `weights` plus `divergence_weight *
    /// mean_off(clamp(abs(Laplace f), clamp[0], clamp[1]))` over the points with `on_surface`
    /// 0, and its exact gradients with respect to every parameter, by the fused forward-mode
    /// engine of this module. Deterministic for every thread count.
    pub(crate) fn sdf_divergence_step_fused(
        &self,
        x: &Tensor,
        normals: &Tensor,
        on_surface: &Tensor,
        weights: &SdfLossWeights,
        divergence_weight: f64,
        clamp: [f64; 2],
    ) -> Result<DivergenceStep> {
        if !self.divergence_step_applies(x) {
            candle_core::bail!(
                "the fused divergence step needs a one-output SIREN on raw f32 coordinates on the CPU"
            );
        }
        let n = x.dim(0)?;
        let host = |t: &Tensor| -> Result<Vec<f32>> { t.to_dtype(DType::F32)?.flatten_all()?.to_vec1() };
        let xs = host(&x.reshape((n, 3))?)?;
        let normals = host(&normals.reshape((n, 3))?)?;
        let on = host(&on_surface.reshape(n)?)?;
        let n_off = on.iter().filter(|&&v| v == 0.0).count();
        if n == 0 || n_off == 0 {
            candle_core::bail!(
                "the fused divergence step needs off-surface points (got {n} points, {n_off} off the surface)"
            );
        }
        let params = Params::of(self)?;
        let Act::Sine(om) = self.act() else {
            candle_core::bail!("the fused divergence step needs a SIREN");
        };
        let div = Divergence {
            weight: divergence_weight,
            clamp,
            inv_off: 1.0 / n_off as f64,
        };
        let inv_n = 1.0 / n as f64;
        let block = block_len(n);
        let outs: Vec<&mut [f32]> = (0..n.div_ceil(block)).map(|_| &mut [][..]).collect();
        let total = sum_blocks(outs, |b, _| {
            let mut acc = Acc::zeros(&params);
            let mut sc = Scratch::new(&params);
            let end = ((b + 1) * block).min(n);
            let mut start = b * block;
            while start < end {
                let t = TILE.min(end - start);
                tile(
                    &params,
                    om,
                    weights,
                    &div,
                    inv_n,
                    &mut sc,
                    &mut acc,
                    t,
                    &xs[3 * start..3 * (start + t)],
                    &normals[3 * start..3 * (start + t)],
                    &on[start..start + t],
                );
                start += t;
            }
            acc
        });
        let [sdf, inter, normal, eikonal, _] = total.terms.map(|s| s * inv_n);
        let divergence = total.terms[4] * div.inv_off;
        let values = SdfLossValues {
            sdf,
            inter,
            normal,
            eikonal,
            total: weights.sdf * sdf
                + weights.inter * inter
                + weights.normal * normal
                + weights.eikonal * eikonal
                + divergence_weight * divergence,
        };
        let grads = self.grad_store(total.dw, total.db, x.device())?;
        Ok(DivergenceStep {
            values,
            divergence,
            grads,
        })
    }
}
