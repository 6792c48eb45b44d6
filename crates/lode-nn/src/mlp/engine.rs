//! The fused SDF training step of an MLP (SIREN, or ReLU layers as Fourier Features' network):
//! f, grad_x f (reference mode: through the positional encoding, e held fixed; or through any
//! input whose columns have a known x-Jacobian, [`Mlp::sdf_step_fused_dense`]), the four SDF
//! losses and the exact gradients of their weighted total with respect to every parameter and
//! to the embedding, in one pass over tiles of points with no tensor graph.
//!
//! # Why
//!
//! Through candle, one step of the reference MLP is about 30 GEMMs over (N, 256) tensors and
//! some 60 elementwise passes, each a trip through memory with an allocation, plus the graph's
//! gradient accumulation; the GEMMs are about 60 % of the time. Here the points are cut into
//! tiles of [`TILE`] rows, and each tile runs the forward pass, the reverse pass that gives
//! grad_x f, the losses, the adjoint of the reverse pass and the adjoint of the forward pass
//! while its activations are still in the caches; the elementwise work is fused into the
//! passes that need it (sin and cos from one range reduction).
//!
//! # The passes (hidden layers l = 0..H-1, z_l = a_{l-1} W_l^T + b_l, a_l = s_l = sin(om z_l),
//! c_l = cos(om z_l), f = a_{H-1} w_o + b_o)
//!
//! - reverse: `u_{H-1} = w_o`, `g_l = u_l * om c_l`, `u_{l-1} = g_l W_l`, and
//!   `q = g_0 W_0[:, PE]`, `grad_x f = PE.vjp(q)`;
//! - the loss gives `f̄ = dL/df` and `ḡx = dL/d grad_x f`, so `q̄ = J_PE ḡx`;
//! - adjoint of the reverse pass, upwards: `ḡ_0 = q̄ W_0[:, PE]^T`, `dW_0[:, PE] += g_0^T q̄`;
//!   at layer l `ū_l = ḡ_l * om c_l` and `z̄_l = -om^2 ḡ_l * u_l * s_l`, then
//!   `ḡ_{l+1} = ū_l W_{l+1}^T`, `dW_{l+1} += g_{l+1}^T ū_l` (at the top `dw_o += sum ū_{H-1}`);
//! - adjoint of the forward pass, downwards: `ā_{H-1} = f̄ w_o`, `z̄_l += ā_l * om c_l`,
//!   `db_l += sum z̄_l`, `dW_l += z̄_l^T a_{l-1}`, `ā_{l-1} = z̄_l W_l`, and at the bottom
//!   `dL/de = z̄_0 W_0[:, e]`.
//!
//! Six GEMMs per hidden layer, the same count as candle's graph, run by the `gemm` crate's
//! AVX-512 kernels on one thread per block.
//!
//! # Determinism
//!
//! The points are split into blocks whose size depends on N only ([`block_len`]); each block
//! accumulates its own gradients tile by tile, and the blocks are summed in order, so the
//! result is the same for every thread count.
//!
//! Tested against the candle graph of [`Mlp::forward_with_input_grad`] + [`crate::sdf_losses`]
//! (values, every parameter gradient and dL/de) and against finite differences.

use super::kernels::sin_cos_f32;
use super::{Mlp, MlpActivation, MlpKernel};
use crate::loss::{COS_EPS, ChunkedSdfBackward, NORM_EPS_SQ, SdfLossValues, SdfLossWeights};
use candle_core::{DType, Result, Tensor};
use rayon::prelude::*;

/// Points per tile: the activations of one tile (four (TILE, width) arrays per layer) stay
/// in the caches while it runs through all passes.
const TILE: usize = 256;
/// At most this many points per block (one block's gradients are one task's accumulators).
const MAX_BLOCK: usize = 4096;
/// At least this many blocks when N allows, so that two or more threads share the work.
const MIN_BLOCKS: usize = 16;

/// Points per block for a batch of `n`: a multiple of [`TILE`] between TILE and
/// [`MAX_BLOCK`], a function of `n` alone.
pub(super) fn block_len(n: usize) -> usize {
    n.div_ceil(MIN_BLOCKS).div_ceil(TILE).clamp(1, MAX_BLOCK / TILE) * TILE
}

/// A matrix view into a slice: element (i, j) at `i * rs + j * cs`.
#[derive(Clone, Copy)]
pub(super) struct View<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> View<'a> {
    /// The first `rows * cols` elements of `data` as a row-major matrix.
    pub(super) fn rows(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            rs: cols,
            cs: 1,
        }
    }

    pub(super) fn t(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }

    /// Columns `c0..c0 + n`.
    fn columns(self, c0: usize, n: usize) -> Self {
        assert!(c0 + n <= self.cols, "columns {c0}..{} of {}", c0 + n, self.cols);
        Self {
            data: &self.data[(c0 * self.cs).min(self.data.len())..],
            cols: n,
            ..self
        }
    }

    /// Panics unless every element lies in `data`.
    fn check(&self) {
        if self.rows > 0 && self.cols > 0 {
            assert!(
                (self.rows - 1) * self.rs + (self.cols - 1) * self.cs < self.data.len(),
                "matrix view out of its slice"
            );
        }
    }
}

/// `dst = a b` (or `dst += a b` with `accumulate`), `dst` row-major with row stride `ld`.
pub(super) fn matmul(dst: &mut [f32], ld: usize, accumulate: bool, a: View<'_>, b: View<'_>) {
    assert_eq!(a.cols, b.rows, "inner dimensions");
    let (m, n, k) = (a.rows, b.cols, a.cols);
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        n <= ld && (m - 1) * ld + n <= dst.len(),
        "destination out of its slice"
    );
    if k == 0 {
        if !accumulate {
            dst.chunks_mut(ld).take(m).for_each(|r| r[..n].fill(0.0));
        }
        return;
    }
    a.check();
    b.check();
    // SAFETY: every element of `a`, `b` (checked above) and of the m x n destination with row
    // stride `ld` (asserted above) lies in its slice; `dst` is borrowed mutably, so it overlaps
    // neither operand.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            ld as isize,
            accumulate,
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

simd_kernel! {
    /// `s = sin(om (s + b))`, `c = cos(om (s + b))` over rows of `b.len()`.
    fn sine_rows(s: &mut [f32], c: &mut [f32], b: &[f32], om: f32) {
        for (s, c) in s.chunks_exact_mut(b.len()).zip(c.chunks_exact_mut(b.len())) {
            for ((s, c), &b) in s.iter_mut().zip(c.iter_mut()).zip(b) {
                let (sv, cv) = sin_cos_f32(om * (*s + b));
                *s = sv;
                *c = cv;
            }
        }
    }
}

simd_kernel! {
    /// `s = max(s + b, 0)`, `c = 1` where `s + b > 0` and 0 elsewhere, over rows of `b.len()`.
    fn relu_rows(s: &mut [f32], c: &mut [f32], b: &[f32]) {
        for (s, c) in s.chunks_exact_mut(b.len()).zip(c.chunks_exact_mut(b.len())) {
            for ((s, c), &b) in s.iter_mut().zip(c.iter_mut()).zip(b) {
                let z = *s + b;
                *s = z.max(0.0);
                *c = if z > 0.0 { 1.0 } else { 0.0 };
            }
        }
    }
}

/// The activation of the hidden layers as the engine runs it. Both keep `s = act(z)` and
/// `c = act'(z) / om` per unit: `sin(om z)` and `cos(om z)`, or `max(z, 0)` and the step
/// (om = 1), whose second derivative is zero.
#[derive(Clone, Copy, Debug)]
pub(super) enum Act {
    Sine(f32),
    Relu,
}

impl Act {
    /// The factor of `c` in the derivative (omega, or 1 for ReLU).
    pub(super) fn om(self) -> f32 {
        match self {
            Act::Sine(om) => om,
            Act::Relu => 1.0,
        }
    }

    /// `s = act(s + b)`, `c = act'(s + b) / om` over rows of `b.len()`.
    fn rows(self, s: &mut [f32], c: &mut [f32], b: &[f32]) {
        match self {
            Act::Sine(om) => sine_rows(s, c, b, om),
            Act::Relu => relu_rows(s, c, b),
        }
    }

    /// The adjoint of the gate `g = u om c` at one layer: `ū = ḡ om c`, and `u` replaced by
    /// the reverse pass's share of `z̄` (`-om^2 ḡ u s` for the sine, 0 for ReLU).
    fn reverse_adjoint(self, ubar: &mut [f32], u_to_zbar: &mut [f32], gbar: &[f32], s: &[f32], c: &[f32]) {
        match self {
            Act::Sine(om) => reverse_adjoint_rows(ubar, u_to_zbar, gbar, s, c, om),
            Act::Relu => {
                gate_rows(ubar, gbar, c, 1.0);
                u_to_zbar.fill(0.0);
            }
        }
    }
}

simd_kernel! {
    /// `g = u om c`.
    fn gate_rows(g: &mut [f32], u: &[f32], c: &[f32], om: f32) {
        for ((g, &u), &c) in g.iter_mut().zip(u).zip(c) {
            *g = u * om * c;
        }
    }
}

simd_kernel! {
    /// The adjoint of `g = u om cos(om z)` at one layer: `ū = ḡ om c`, and `u` is replaced by
    /// the reverse pass's share of `z̄`, `-om^2 ḡ u s`.
    fn reverse_adjoint_rows(ubar: &mut [f32], u_to_zbar: &mut [f32], gbar: &[f32], s: &[f32], c: &[f32], om: f32) {
        let om2 = om * om;
        for ((((ub, u), &gb), &s), &c) in ubar.iter_mut().zip(u_to_zbar.iter_mut()).zip(gbar).zip(s).zip(c) {
            *ub = gb * om * c;
            *u = -om2 * gb * *u * s;
        }
    }
}

simd_kernel! {
    /// `z̄ += ā om c` over rows of `acc.len()`, and `acc += sum of the rows of z̄`.
    fn forward_adjoint_rows(zbar: &mut [f32], acc: &mut [f32], abar: &[f32], c: &[f32], om: f32) {
        let w = acc.len();
        for ((z, a), c) in zbar.chunks_exact_mut(w).zip(abar.chunks_exact(w)).zip(c.chunks_exact(w)) {
            for (((z, acc), &a), &c) in z.iter_mut().zip(acc.iter_mut()).zip(a).zip(c) {
                *z += a * om * c;
                *acc += *z;
            }
        }
    }
}

simd_kernel! {
    /// `acc += sum of the rows of m` (rows of `acc.len()`).
    fn column_sums(acc: &mut [f32], m: &[f32]) {
        for r in m.chunks_exact(acc.len()) {
            for (a, &v) in acc.iter_mut().zip(r) {
                *a += v;
            }
        }
    }
}

/// The MLP's parameters as host slices: layer `l` has `weights[l]` (out, in) row-major and
/// `biases[l]` (out,); the last layer is the linear output layer of one output.
pub(super) struct Params {
    pub(super) weights: Vec<Vec<f32>>,
    pub(super) biases: Vec<Vec<f32>>,
    /// (out, in) of each layer.
    pub(super) dims: Vec<(usize, usize)>,
}

impl Params {
    /// Host copies of `mlp`'s parameters (f32).
    pub(super) fn of(mlp: &Mlp) -> Result<Self> {
        let host = |t: &Tensor| -> Result<Vec<f32>> { t.to_dtype(DType::F32)?.flatten_all()?.to_vec1() };
        let mut p = Params {
            weights: Vec::with_capacity(mlp.layers.len()),
            biases: Vec::with_capacity(mlp.layers.len()),
            dims: Vec::with_capacity(mlp.layers.len()),
        };
        for l in &mlp.layers {
            p.weights.push(host(l.weight.as_tensor())?);
            p.biases.push(host(l.bias.as_tensor())?);
            p.dims.push((l.weight.dims()[0], l.weight.dims()[1]));
        }
        Ok(p)
    }
}

/// Everything a tile needs besides its points.
struct Ctx<'a> {
    params: &'a Params,
    act: Act,
    d_e: usize,
    d_pe: usize,
    /// `dirs[c]`: d(input column d_e + c)/dx = `jac[c] dirs[c]` (for the positional encoding a
    /// unit vector along the one coordinate the column depends on).
    dirs: Vec<[f64; 3]>,
    weights: &'a SdfLossWeights,
    inv_n: f64,
}

/// Per-block accumulators: gradients of every layer's weight and bias, and the loss sums.
pub(super) struct Acc {
    pub(super) dw: Vec<Vec<f32>>,
    pub(super) db: Vec<Vec<f32>>,
    /// Sums over points of the unweighted terms (sdf, inter, normal, eikonal, and DiGS's
    /// clamped abs(Laplace f) over the off-surface points).
    pub(super) terms: [f64; 5],
}

impl Acc {
    pub(super) fn zeros(p: &Params) -> Self {
        Self {
            dw: p.weights.iter().map(|w| vec![0.0; w.len()]).collect(),
            db: p.biases.iter().map(|b| vec![0.0; b.len()]).collect(),
            terms: [0.0; 5],
        }
    }

    fn add(&mut self, o: &Acc) {
        for (a, b) in self.dw.iter_mut().zip(&o.dw).chain(self.db.iter_mut().zip(&o.db)) {
            a.iter_mut().zip(b).for_each(|(a, b)| *a += b);
        }
        for (a, b) in self.terms.iter_mut().zip(o.terms) {
            *a += b;
        }
    }
}

/// Work arrays of one tile: per hidden layer `s`, `c`, `u` (then `z̄`) and `g`, each
/// (TILE, width); and the adjoints that flow between layers.
struct Scratch {
    s: Vec<Vec<f32>>,
    c: Vec<Vec<f32>>,
    u: Vec<Vec<f32>>,
    g: Vec<Vec<f32>>,
    gbar: Vec<f32>,
    ubar: Vec<f32>,
    abar: Vec<f32>,
    q: Vec<f32>,
    f: Vec<f32>,
    fbar: Vec<f32>,
}

impl Scratch {
    fn new(ctx: &Ctx<'_>) -> Self {
        let hidden = &ctx.params.dims[..ctx.params.dims.len() - 1];
        let per_layer = || {
            hidden
                .iter()
                .map(|&(w, _)| vec![0.0; TILE * w])
                .collect::<Vec<_>>()
        };
        let widest = ctx.params.dims.iter().map(|&(o, i)| o.max(i)).max().unwrap_or(0);
        Self {
            s: per_layer(),
            c: per_layer(),
            u: per_layer(),
            g: per_layer(),
            gbar: vec![0.0; TILE * widest],
            ubar: vec![0.0; TILE * widest],
            abar: vec![0.0; TILE * widest],
            q: vec![0.0; TILE * ctx.d_pe],
            f: vec![0.0; TILE],
            fbar: vec![0.0; TILE],
        }
    }
}

/// The SDF loss terms of one point (added to `terms`: sdf, inter, normal, eikonal, each
/// unweighted) and the derivatives of the weighted mean over `1 / inv_n` points with respect
/// to its f and grad_x f, in f64.
pub(super) fn point_loss(
    f: f64,
    g: [f64; 3],
    normal: [f32; 3],
    on: f32,
    wt: &SdfLossWeights,
    inv_n: f64,
    terms: &mut [f64; 5],
) -> (f32, [f64; 3]) {
    let on_i = on as f64;
    let off_i = 1.0 - on_i;
    let sign_f = if f >= 0.0 { 1.0 } else { -1.0 };
    let abs_f = f.abs();
    let ex = (-wt.inter_alpha * abs_f).exp();
    let nrm = normal.map(f64::from);
    let g2 = g[0] * g[0] + g[1] * g[1] + g[2] * g[2];
    let gn = (g2 + NORM_EPS_SQ).sqrt();
    let nn = (nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2]).sqrt();
    let (gc, nc) = (gn.max(COS_EPS), nn.max(COS_EPS));
    let dot = g[0] * nrm[0] + g[1] * nrm[1] + g[2] * nrm[2];
    let cos = dot / (gc * nc);
    terms[0] += on_i * abs_f;
    terms[1] += off_i * ex;
    terms[2] += on_i * (1.0 - cos);
    terms[3] += (gn - 1.0).abs();

    let fbar = (inv_n * sign_f * (wt.sdf * on_i - wt.inter * wt.inter_alpha * off_i * ex)) as f32;
    // d(-cos)/dg, with dG/dg = g / gn where the clamp does not bind.
    let dgc = if gn > COS_EPS { 1.0 / gn } else { 0.0 };
    let eik = if gn - 1.0 >= 0.0 { 1.0 } else { -1.0 };
    let mut gbar = [0f64; 3];
    for j in 0..3 {
        let dcos = nrm[j] / (gc * nc) - dot / (gc * gc * nc) * g[j] * dgc;
        gbar[j] = inv_n * (-wt.normal * on_i * dcos + wt.eikonal * eik * g[j] / gn);
    }
    (fbar, gbar)
}

/// Runs `run(b, outs[b])` for every block `b` (one per entry of `outs`), [`MIN_BLOCKS`] blocks
/// at a time in parallel, so that the gradient buffers held at once do not grow with N, and
/// adds their accumulators in block order: the same sum for every thread count.
pub(super) fn sum_blocks(outs: Vec<&mut [f32]>, run: impl Fn(usize, &mut [f32]) -> Acc + Sync) -> Acc {
    let mut pending: Vec<(usize, &mut [f32])> = outs.into_iter().enumerate().collect();
    let mut total: Option<Acc> = None;
    while !pending.is_empty() {
        let rest = pending.split_off(pending.len().min(MIN_BLOCKS));
        let group = std::mem::replace(&mut pending, rest);
        let parts: Vec<Acc> = group.into_par_iter().map(|(b, o)| run(b, o)).collect();
        for p in parts {
            match &mut total {
                None => total = Some(p),
                Some(t) => t.add(&p),
            }
        }
    }
    total.expect("at least one block")
}

/// One tile of `t` points: `input` (t, in), `jac` (t, d_pe), `normals` (t, 3), `on` (t,);
/// adds to `acc` and writes dL/de into `de` (t, d_e) when it is not empty.
#[allow(clippy::too_many_arguments)]
fn tile(
    ctx: &Ctx<'_>,
    sc: &mut Scratch,
    acc: &mut Acc,
    t: usize,
    input: &[f32],
    jac: &[f32],
    normals: &[f32],
    on: &[f32],
    de: &mut [f32],
) {
    let p = ctx.params;
    let h = p.dims.len() - 1;
    let act = ctx.act;
    let om = act.om();
    let (d_e, d_pe) = (ctx.d_e, ctx.d_pe);
    let (w_out, b_out) = (&p.weights[h], p.biases[h][0]);
    let (k0, w0) = (p.dims[0].1, p.dims[0].0);

    // Forward.
    for l in 0..h {
        let (w, k) = p.dims[l];
        let (done, rest) = sc.s.split_at_mut(l);
        let a_prev: &[f32] = if l == 0 { input } else { &done[l - 1] };
        let s = &mut rest[0][..t * w];
        matmul(
            s,
            w,
            false,
            View::rows(a_prev, t, k),
            View::rows(&p.weights[l], w, k).t(),
        );
        act.rows(s, &mut sc.c[l][..t * w], &p.biases[l]);
    }
    let last = p.dims[h - 1].0;
    matmul(
        &mut sc.f[..t],
        1,
        false,
        View::rows(&sc.s[h - 1], t, last),
        View::rows(w_out, 1, last).t(),
    );

    // Reverse pass: u_l, g_l, then q = df/dPE.
    for r in sc.u[h - 1][..t * last].chunks_exact_mut(last) {
        r.copy_from_slice(w_out);
    }
    for l in (0..h).rev() {
        let (w, k) = p.dims[l];
        gate_rows(&mut sc.g[l][..t * w], &sc.u[l][..t * w], &sc.c[l][..t * w], om);
        if l > 0 {
            matmul(
                &mut sc.u[l - 1][..t * k],
                k,
                false,
                View::rows(&sc.g[l], t, w),
                View::rows(&p.weights[l], w, k),
            );
        }
    }
    let w0v = View::rows(&p.weights[0], w0, k0);
    matmul(
        &mut sc.q[..t * d_pe],
        d_pe,
        false,
        View::rows(&sc.g[0], t, w0),
        w0v.columns(d_e, d_pe),
    );

    // Losses, dL/df and q̄ = J_PE dL/d(grad_x f) (into q).
    let wt = ctx.weights;
    let inv_n = ctx.inv_n;
    for i in 0..t {
        let q = &mut sc.q[i * d_pe..(i + 1) * d_pe];
        let jr = &jac[i * d_pe..(i + 1) * d_pe];
        let mut g = [0f64; 3];
        for ((&qv, &jv), d) in q.iter().zip(jr).zip(&ctx.dirs) {
            let v = qv as f64 * jv as f64;
            for a in 0..3 {
                g[a] += v * d[a];
            }
        }
        let nrm = [normals[3 * i], normals[3 * i + 1], normals[3 * i + 2]];
        let (fbar, gbar) = point_loss(
            sc.f[i] as f64 + b_out as f64,
            g,
            nrm,
            on[i],
            wt,
            inv_n,
            &mut acc.terms,
        );
        sc.fbar[i] = fbar;
        for ((qv, &jv), d) in q.iter_mut().zip(jr).zip(&ctx.dirs) {
            *qv = ((gbar[0] * d[0] + gbar[1] * d[1] + gbar[2] * d[2]) * jv as f64) as f32;
        }
    }

    // Adjoint of the reverse pass, upwards.
    let qbar = View::rows(&sc.q, t, d_pe);
    matmul(
        &mut sc.gbar[..t * w0],
        w0,
        false,
        qbar,
        w0v.columns(d_e, d_pe).t(),
    );
    matmul(
        &mut acc.dw[0][d_e..],
        k0,
        true,
        View::rows(&sc.g[0], t, w0).t(),
        qbar,
    );
    for l in 0..h {
        let w = p.dims[l].0;
        act.reverse_adjoint(
            &mut sc.ubar[..t * w],
            &mut sc.u[l][..t * w],
            &sc.gbar[..t * w],
            &sc.s[l][..t * w],
            &sc.c[l][..t * w],
        );
        let ubar = View::rows(&sc.ubar, t, w);
        if l + 1 < h {
            let (w1, k1) = p.dims[l + 1];
            matmul(
                &mut sc.gbar[..t * w1],
                w1,
                false,
                ubar,
                View::rows(&p.weights[l + 1], w1, k1).t(),
            );
            matmul(
                &mut acc.dw[l + 1],
                k1,
                true,
                View::rows(&sc.g[l + 1], t, w1).t(),
                ubar,
            );
        } else {
            column_sums(&mut acc.dw[h], &sc.ubar[..t * w]);
        }
    }

    // Adjoint of the forward pass, downwards (z̄_l accumulates in u_l).
    for (a, &fb) in sc.abar[..t * last].chunks_exact_mut(last).zip(&sc.fbar[..t]) {
        a.iter_mut().zip(w_out).for_each(|(a, &wv)| *a = fb * wv);
    }
    matmul(
        &mut acc.dw[h],
        last,
        true,
        View::rows(&sc.fbar, t, 1).t(),
        View::rows(&sc.s[h - 1], t, last),
    );
    acc.db[h][0] += sc.fbar[..t].iter().sum::<f32>();
    for l in (0..h).rev() {
        let (w, k) = p.dims[l];
        forward_adjoint_rows(
            &mut sc.u[l][..t * w],
            &mut acc.db[l],
            &sc.abar[..t * w],
            &sc.c[l][..t * w],
            om,
        );
        let zbar = View::rows(&sc.u[l], t, w);
        let a_prev: &[f32] = if l == 0 { input } else { &sc.s[l - 1] };
        matmul(&mut acc.dw[l], k, true, zbar.t(), View::rows(a_prev, t, k));
        if l > 0 {
            matmul(
                &mut sc.abar[..t * k],
                k,
                false,
                zbar,
                View::rows(&p.weights[l], w, k),
            );
        } else if !de.is_empty() {
            matmul(&mut de[..t * d_e], d_e, false, zbar, w0v.columns(0, d_e));
        }
    }
}

/// The outputs (t, outputs) of one tile of `t` inputs (t, in) through every layer.
fn forward_tile(
    params: &Params,
    act: Act,
    s: &mut [Vec<f32>],
    c: &mut [f32],
    t: usize,
    input: &[f32],
    out: &mut [f32],
) {
    let h = params.dims.len() - 1;
    for l in 0..h {
        let (w, k) = params.dims[l];
        let (done, rest) = s.split_at_mut(l);
        let a_prev: &[f32] = if l == 0 { input } else { &done[l - 1] };
        let cur = &mut rest[0][..t * w];
        matmul(
            cur,
            w,
            false,
            View::rows(a_prev, t, k),
            View::rows(&params.weights[l], w, k).t(),
        );
        act.rows(cur, &mut c[..t * w], &params.biases[l]);
    }
    let (o, k) = params.dims[h];
    matmul(
        &mut out[..t * o],
        o,
        false,
        View::rows(&s[h - 1], t, k),
        View::rows(&params.weights[h], o, k).t(),
    );
    for r in out[..t * o].chunks_exact_mut(o) {
        r.iter_mut().zip(&params.biases[h]).for_each(|(v, &b)| *v += b);
    }
}

impl Mlp {
    /// Whether [`Mlp::sdf_step_fused`] runs for this MLP on `x`: one output, a positional
    /// encoding to take grad_x f through, and [`Mlp::engine_runs_on`].
    pub(crate) fn fused_step_applies(&self, x: &Tensor) -> bool {
        self.dense_step_applies(x) && self.pe.out_dim() > 0
    }

    /// Whether [`Mlp::sdf_step_fused_dense`] runs for this MLP on `x`: one output and
    /// [`Mlp::engine_runs_on`].
    pub(crate) fn dense_step_applies(&self, x: &Tensor) -> bool {
        self.engine_runs_on(x) && self.layers.last().is_some_and(|l| l.weight.dims()[0] == 1)
    }

    /// Whether this module's tiled passes can run for this MLP on `t`: sine or ReLU hidden
    /// layers with the fused kernels allowed, f32 on the CPU.
    pub(super) fn engine_runs_on(&self, t: &Tensor) -> bool {
        self.kernel != MlpKernel::Plain
            && t.device().is_cpu()
            && t.dtype() == DType::F32
            && self.layers[0].weight.dtype() == DType::F32
    }

    /// A gradient store holding `dw[l]`, `db[l]` for every layer's weight and bias.
    pub(super) fn grad_store(
        &self,
        dw: Vec<Vec<f32>>,
        db: Vec<Vec<f32>>,
        dev: &candle_core::Device,
    ) -> Result<candle_core::backprop::GradStore> {
        // candle has no public constructor of an empty GradStore: take the one of a constant.
        let scalar = Tensor::zeros((), DType::F32, dev)?;
        let mut grads = scalar.backward()?;
        grads.remove(&scalar);
        for ((l, dw), db) in self.layers.iter().zip(dw).zip(db) {
            let (o, i) = (l.weight.dims()[0], l.weight.dims()[1]);
            grads.insert(l.weight.as_tensor(), Tensor::from_vec(dw, (o, i), dev)?);
            grads.insert(l.bias.as_tensor(), Tensor::from_vec(db, o, dev)?);
        }
        Ok(grads)
    }

    /// The activation as the engine runs it.
    pub(super) fn act(&self) -> Act {
        match self.config.activation {
            MlpActivation::Sine => Act::Sine(self.config.omega as f32),
            MlpActivation::Relu => Act::Relu,
        }
    }

    /// The MLP's outputs (N, outputs) for an input (N, in), for inference: no graph, tiles
    /// of [`TILE`] points through every layer while they are in the caches (f32 on the CPU;
    /// otherwise [`Mlp::forward`], detached). The same values as `forward` to rounding
    /// (tested), whatever the thread count.
    pub fn predict(&self, input: &Tensor) -> Result<Tensor> {
        if !self.engine_runs_on(input) {
            return Ok(self.forward(input)?.detach());
        }
        let (n, k0) = input.dims2()?;
        if k0 != self.layers[0].weight.dims()[1] {
            candle_core::bail!(
                "MLP input of {k0} columns for a first layer of {}",
                self.layers[0].weight.dims()[1]
            );
        }
        let params = Params::of(self)?;
        let outputs = params.dims[params.dims.len() - 1].0;
        let widest = params.dims.iter().map(|&(o, _)| o).max().unwrap_or(0);
        let act = self.act();
        let input = input.contiguous()?;
        let (storage, layout) = input.storage_and_layout();
        let candle_core::Storage::Cpu(cpu) = &*storage else {
            candle_core::bail!("MLP predict: the input is not on the CPU")
        };
        let x = super::kernels::contiguous::<f32>(cpu, layout)?;
        let mut out = vec![0f32; n * outputs];
        out.par_chunks_mut(TILE * outputs)
            .zip(x.par_chunks(TILE * k0))
            .for_each_init(
                || {
                    let hidden = &params.dims[..params.dims.len() - 1];
                    let s: Vec<Vec<f32>> = hidden.iter().map(|&(w, _)| vec![0.0; TILE * w]).collect();
                    (s, vec![0f32; TILE * widest])
                },
                |(s, c), (o, x)| forward_tile(&params, act, s, c, x.len() / k0, x, o),
            );
        drop(storage);
        Tensor::from_vec(out, (n, outputs), input.device())
    }

    /// The SDF losses of a batch and their gradients (reference mode), by the fused engine
    /// of this module; the same contract as [`crate::sdf_backward_chunked`].
    pub(crate) fn sdf_step_fused(
        &self,
        e: Option<&Tensor>,
        x: &Tensor,
        normals: &Tensor,
        on_surface: &Tensor,
        weights: &SdfLossWeights,
    ) -> Result<ChunkedSdfBackward> {
        if !self.fused_step_applies(x) {
            candle_core::bail!("the fused SDF step needs a one-output MLP with f32 points on the CPU");
        }
        let host = |t: &Tensor| -> Result<Vec<f32>> { t.to_dtype(DType::F32)?.flatten_all()?.to_vec1() };
        let d_e = self.config.embed_dim;
        let d_pe = self.pe.out_dim();
        let dirs = (0..d_pe)
            .map(|c| {
                let mut d = [0.0; 3];
                d[self.pe.axis_of_column(c)] = 1.0;
                d
            })
            .collect();
        // dL/de only where e is in a graph (a constant embedding needs none).
        let want_de = d_e > 0 && e.is_some_and(|e| e.track_op());
        self.run_sdf_step(
            host(&self.input(e, x)?)?,
            (d_e, d_pe),
            host(&self.pe.jacobian_factors(x)?)?,
            dirs,
            x,
            normals,
            on_surface,
            weights,
            want_de,
        )
    }

    /// The SDF losses of a batch and their gradients when the whole MLP input depends on x
    /// densely: `input` (N, in) with d input[:, c] / dx = `jac[:, c] dirs[c]` (`jac` (N, in)),
    /// e.g. Fourier features, whose column `sin(2 pi b_c . x)` has `jac = cos(2 pi b_c . x)`
    /// and `dirs[c] = 2 pi b_c`. grad_x f is exact (the whole input's Jacobian). The same
    /// engine as [`Mlp::sdf_step_fused`]; no gradient of the input is returned.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn sdf_step_fused_dense(
        &self,
        input: Vec<f32>,
        jac: Vec<f32>,
        dirs: Vec<[f64; 3]>,
        x: &Tensor,
        normals: &Tensor,
        on_surface: &Tensor,
        weights: &SdfLossWeights,
    ) -> Result<ChunkedSdfBackward> {
        if !self.dense_step_applies(x) {
            candle_core::bail!("the fused SDF step needs a one-output MLP with f32 points on the CPU");
        }
        let k0 = self.layers[0].weight.dims()[1];
        self.run_sdf_step(input, (0, k0), jac, dirs, x, normals, on_surface, weights, false)
    }

    /// The engine on host arrays: `input` (N, d_e + d_pe) with `e` in its first `d_e` columns,
    /// `jac` (N, d_pe) and `dirs` (d_pe) the x-Jacobian of the other columns.
    #[allow(clippy::too_many_arguments)]
    fn run_sdf_step(
        &self,
        input: Vec<f32>,
        (d_e, d_pe): (usize, usize),
        jac: Vec<f32>,
        dirs: Vec<[f64; 3]>,
        x: &Tensor,
        normals: &Tensor,
        on_surface: &Tensor,
        weights: &SdfLossWeights,
        want_de: bool,
    ) -> Result<ChunkedSdfBackward> {
        let n = x.dim(0)?;
        if n == 0 {
            candle_core::bail!("the fused SDF step got an empty batch");
        }
        let k0 = d_e + d_pe;
        if k0 != self.layers[0].weight.dims()[1]
            || input.len() != n * k0
            || jac.len() != n * d_pe
            || dirs.len() != d_pe
        {
            candle_core::bail!(
                "fused SDF step: an input of {} values and a Jacobian of {} for {n} points of {k0} columns",
                input.len(),
                jac.len()
            );
        }
        let host = |t: &Tensor| -> Result<Vec<f32>> { t.to_dtype(DType::F32)?.flatten_all()?.to_vec1() };
        let normals = host(&normals.reshape((n, 3))?)?;
        let on = host(&on_surface.reshape(n)?)?;
        let params = Params::of(self)?;
        let ctx = Ctx {
            params: &params,
            act: self.act(),
            d_e,
            d_pe,
            dirs,
            weights,
            inv_n: 1.0 / n as f64,
        };
        let mut de = vec![0f32; if want_de { n * d_e } else { 0 }];
        let block = block_len(n);
        let de_block = if want_de { block * d_e } else { 1 };
        let mut de_chunks: Vec<&mut [f32]> = de.chunks_mut(de_block).collect();
        de_chunks.resize_with(n.div_ceil(block), || &mut []);
        let run_block = |b: usize, de: &mut [f32]| {
            let mut acc = Acc::zeros(&params);
            let mut sc = Scratch::new(&ctx);
            let end = ((b + 1) * block).min(n);
            let mut start = b * block;
            let mut de = de;
            while start < end {
                let t = TILE.min(end - start);
                let (de_tile, rest) = std::mem::take(&mut de).split_at_mut(if want_de { t * d_e } else { 0 });
                de = rest;
                tile(
                    &ctx,
                    &mut sc,
                    &mut acc,
                    t,
                    &input[start * k0..(start + t) * k0],
                    &jac[start * d_pe..(start + t) * d_pe],
                    &normals[3 * start..3 * (start + t)],
                    &on[start..start + t],
                    de_tile,
                );
                start += t;
            }
            acc
        };
        let total = sum_blocks(de_chunks, run_block);

        let [sdf, inter, normal, eikonal, _] = total.terms.map(|s| s * ctx.inv_n);
        let values = SdfLossValues {
            sdf,
            inter,
            normal,
            eikonal,
            total: weights.sdf * sdf
                + weights.inter * inter
                + weights.normal * normal
                + weights.eikonal * eikonal,
        };
        let dev = x.device();
        let grads = self.grad_store(total.dw, total.db, dev)?;
        let d_loss_d_e = if want_de {
            Some(Tensor::from_vec(de, (n, d_e), dev)?)
        } else {
            None
        };
        Ok(ChunkedSdfBackward {
            values,
            grads,
            d_loss_d_e,
        })
    }
}

#[cfg(test)]
mod tests {
    use crate::{MlpConfig, PositionalEncodingConfig, SdfLossWeights, sdf_backward_chunked};
    use candle_core::{DType, Device, Result, Tensor};

    use super::Mlp;

    struct Batch {
        e: Tensor,
        x: Tensor,
        normals: Tensor,
        on: Tensor,
    }

    /// `len` values uniform in [-1, 1) from ChaCha8(`seed`), as a tensor of `shape`.
    fn uniform(shape: &[usize], seed: u64) -> Result<Tensor> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let len = shape.iter().product();
        let v: Vec<f32> = (0..len).map(|_| rng.random_range(-1f32..1.0)).collect();
        Tensor::from_vec(v, shape, &Device::Cpu)
    }

    /// `n` points like a training batch: unit-norm embeddings, points in the normalised box,
    /// unit normals, the first `n / 2` on the surface.
    fn batch(n: usize, d_e: usize, seed: u64) -> Result<Batch> {
        let unit = |t: Tensor| t.broadcast_div(&t.sqr()?.sum_keepdim(1)?.sqrt()?);
        let e = unit(uniform(&[n, d_e], seed)?)?;
        // A variable, as the encoder's output would be: the step returns dL/de.
        let e = candle_core::Var::from_tensor(&e)?.as_tensor().clone();
        let x = uniform(&[n, 3], seed + 1)?;
        let normals = unit(uniform(&[n, 3], seed + 2)?)?;
        let on: Vec<f32> = (0..n).map(|i| (i < n / 2) as u8 as f32).collect();
        let on = Tensor::from_vec(on, n, &Device::Cpu)?;
        Ok(Batch { e, x, normals, on })
    }

    fn small_mlp(d_e: usize, seed: u64) -> Result<Mlp> {
        small_mlp_with(d_e, seed, crate::MlpActivation::Sine)
    }

    fn small_mlp_with(d_e: usize, seed: u64, activation: crate::MlpActivation) -> Result<Mlp> {
        let config = MlpConfig {
            embed_dim: d_e,
            width: 48,
            hidden_layers: 3,
            pe: PositionalEncodingConfig {
                levels: 6,
                ..Default::default()
            },
            activation,
            ..Default::default()
        };
        Mlp::new(config, seed, DType::F32, &Device::Cpu)
    }

    fn max_abs(t: &Tensor) -> Result<f32> {
        t.abs()?.flatten_all()?.max(0)?.to_scalar()
    }

    /// max |a - b| / max |b|.
    fn rel_diff(a: &Tensor, b: &Tensor) -> Result<f32> {
        Ok(max_abs(&(a - b)?)? / max_abs(b)?.max(1e-30))
    }

    #[test]
    fn the_fused_step_equals_the_candle_graph() -> Result<()> {
        // 700 points: several blocks, and a last tile shorter than the others.
        use crate::MlpActivation::{Relu, Sine};
        for (d_e, seed, act) in [(12, 3, Sine), (0, 4, Sine), (12, 6, Relu)] {
            let mlp = small_mlp_with(d_e, seed, act)?;
            let b = batch(700, d_e, seed)?;
            let e = (d_e > 0).then_some(&b.e);
            let w = SdfLossWeights::default();
            assert!(mlp.fused_step_applies(&b.x));
            let fused = mlp.sdf_step_fused(e, &b.x, &b.normals, &b.on, &w)?;
            let graph = sdf_backward_chunked(&mlp, e, &b.x, &b.normals, &b.on, &w, 700)?;
            let (fv, gv) = (fused.values, graph.values);
            for (a, b, name) in [
                (fv.sdf, gv.sdf, "sdf"),
                (fv.inter, gv.inter, "inter"),
                (fv.normal, gv.normal, "normal"),
                (fv.eikonal, gv.eikonal, "eikonal"),
                (fv.total, gv.total, "total"),
            ] {
                assert!(
                    (a - b).abs() <= 1e-4 * b.abs().max(1e-3),
                    "{name}: fused {a}, graph {b}"
                );
            }
            for (name, v) in mlp.named_vars() {
                let a = fused.grads.get(v.as_tensor()).expect("fused gradient");
                let g = graph.grads.get(v.as_tensor()).expect("graph gradient");
                let r = rel_diff(a, g)?;
                assert!(r < 2e-4, "{name}: relative difference {r}");
            }
            match (&fused.d_loss_d_e, &graph.d_loss_d_e) {
                (Some(a), Some(g)) => {
                    let r = rel_diff(a, g)?;
                    assert!(r < 2e-4, "dL/de: relative difference {r}");
                }
                (None, None) => assert_eq!(d_e, 0),
                _ => panic!("dL/de given by one path only"),
            }
        }
        Ok(())
    }

    /// A copy of `m` with its own variables, converted to `dtype`.
    fn copied(m: &Mlp, dtype: DType) -> Result<Mlp> {
        let var =
            |v: &candle_core::Var| candle_core::Var::from_tensor(&v.as_tensor().to_dtype(dtype)?.copy()?);
        let layers = m
            .layers
            .iter()
            .map(|l| -> Result<super::super::Linear> {
                Ok(super::super::Linear {
                    weight: var(&l.weight)?,
                    bias: var(&l.bias)?,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Mlp { layers, ..m.clone() })
    }

    #[test]
    fn the_fused_step_matches_finite_differences() -> Result<()> {
        // The f32 engine's gradient along a random direction of all parameters against central
        // differences of the loss evaluated in f64 (the candle graph), where rounding is far
        // below the step.
        let mlp = small_mlp(8, 7)?;
        let b = batch(300, 8, 7)?;
        let w = SdfLossWeights::default();
        let fused = mlp.sdf_step_fused(Some(&b.e), &b.x, &b.normals, &b.on, &w)?;
        let dirs: Vec<Tensor> = mlp
            .vars()
            .iter()
            .enumerate()
            .map(|(i, v)| uniform(v.dims(), 100 + i as u64))
            .collect::<Result<_>>()?;
        let mut analytic = 0f64;
        for (v, d) in mlp.vars().iter().zip(&dirs) {
            let g = fused.grads.get(v.as_tensor()).expect("gradient");
            analytic += g.mul(d)?.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        }
        let f64s = |t: &Tensor| t.to_dtype(DType::F64);
        let (e, x, normals, on) = (f64s(&b.e)?, f64s(&b.x)?, f64s(&b.normals)?, f64s(&b.on)?);
        let eps = 1e-6;
        let loss = |sign: f64| -> Result<f64> {
            let m = copied(&mlp, DType::F64)?;
            for (v, d) in m.vars().iter().zip(&dirs) {
                v.set(&(v.as_tensor() + (d.to_dtype(DType::F64)? * (sign * eps))?)?)?;
            }
            Ok(sdf_backward_chunked(&m, Some(&e), &x, &normals, &on, &w, 300)?
                .values
                .total)
        };
        let numeric = (loss(1.0)? - loss(-1.0)?) / (2.0 * eps);
        let rel = (numeric - analytic).abs() / analytic.abs();
        assert!(
            rel < 1e-3,
            "directional derivative: fused {analytic}, finite differences {numeric}"
        );
        Ok(())
    }

    #[test]
    fn the_fused_step_does_not_depend_on_the_thread_count() -> Result<()> {
        // More blocks than one group of MIN_BLOCKS (70,000 points: 18 blocks of 4,096).
        let n: usize = 70_000;
        assert!(n.div_ceil(super::block_len(n)) > super::MIN_BLOCKS);
        let mlp = small_mlp(12, 5)?;
        let b = batch(n, 12, 5)?;
        let w = SdfLossWeights::default();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            pool.install(|| mlp.sdf_step_fused(Some(&b.e), &b.x, &b.normals, &b.on, &w))
        };
        let (one, three) = (run(1)?, run(3)?);
        assert_eq!(one.values.total.to_bits(), three.values.total.to_bits());
        // Every group of blocks counted: the graph's loss and one weight's gradient.
        let graph = sdf_backward_chunked(&mlp, Some(&b.e), &b.x, &b.normals, &b.on, &w, 8192)?;
        let (a, g) = (one.values.total, graph.values.total);
        assert!((a - g).abs() <= 1e-4 * g.abs(), "total: fused {a}, graph {g}");
        let v = &mlp.vars()[2];
        let r = rel_diff(
            one.grads.get(v.as_tensor()).expect("g"),
            graph.grads.get(v.as_tensor()).expect("g"),
        )?;
        assert!(r < 1e-3, "l1 weight gradient: relative difference {r}");
        for v in mlp.vars() {
            let a: Vec<f32> = one
                .grads
                .get(v.as_tensor())
                .expect("g")
                .flatten_all()?
                .to_vec1()?;
            let c: Vec<f32> = three
                .grads
                .get(v.as_tensor())
                .expect("g")
                .flatten_all()?
                .to_vec1()?;
            assert!(a.iter().zip(&c).all(|(a, c)| a.to_bits() == c.to_bits()));
        }
        let a: Vec<f32> = one.d_loss_d_e.expect("de").flatten_all()?.to_vec1()?;
        let c: Vec<f32> = three.d_loss_d_e.expect("de").flatten_all()?.to_vec1()?;
        assert!(a.iter().zip(&c).all(|(a, c)| a.to_bits() == c.to_bits()));
        Ok(())
    }

    #[test]
    fn predict_equals_forward() -> Result<()> {
        use crate::MlpActivation::{Relu, Sine};
        for (d_e, outputs, act) in [(12, 1, Sine), (0, 5, Sine), (12, 3, Relu)] {
            let config = small_mlp_with(d_e, 1, act)?.config().clone();
            let mlp = Mlp::with_outputs(config, 2, "mlp", outputs, DType::F32, &Device::Cpu)?;
            let b = batch(700, d_e, 9)?;
            let input = mlp.input((d_e > 0).then_some(&b.e), &b.x)?;
            let fast = mlp.predict(&input)?;
            let graph = mlp.forward(&input)?;
            assert_eq!(fast.dims(), graph.dims());
            let r = rel_diff(&fast, &graph)?;
            assert!(r < 1e-5, "{act:?}, outputs {outputs}: relative difference {r}");
        }
        Ok(())
    }

    #[test]
    fn blocks_depend_on_the_batch_size_only() {
        use super::{MAX_BLOCK, TILE, block_len};
        for n in [1, 127, 128, 129, 4000, 32_000, 100_000] {
            let b = block_len(n);
            assert!(
                b.is_multiple_of(TILE) && (TILE..=MAX_BLOCK).contains(&b),
                "n {n}: block {b}"
            );
            assert!(
                n.div_ceil(b) >= super::MIN_BLOCKS.min(n.div_ceil(TILE)),
                "n {n}: {} blocks",
                n.div_ceil(b)
            );
        }
    }
}
