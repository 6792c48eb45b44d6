//! The generative MLP f([e(x), PE(x)]) with its input gradient grad_x f built explicitly.
//!
//! # Why explicit
//!
//! candle's `backward()` detaches the gradients it produces (candle-core 0.11), so a loss that
//! contains grad_x f obtained from a first `backward()` gets wrong parameter gradients. Here
//! grad_x f is itself a graph of tensor ops (a hand-written reverse pass through the MLP), so
//! ONE `loss.backward()` differentiates through it exactly.
//!
//! # Reverse, not forward mode
//!
//! The MLP has one scalar output. The reverse pass (a vector-Jacobian product from f down to
//! the input) costs one (N, width) x (width, width) GEMM per layer, the same as the forward
//! pass. Forward mode would carry a (N, width, 3) Jacobian through every layer: three GEMMs per
//! layer and three times the memory. The reverse pass also yields df/de (N, d_e) for free, which
//! is what the exact mode needs. In the reference mode only the 63 PE columns of the first
//! layer are back-propagated into, a (N, 256) x (256, 63) product instead of (256, 319).
//!
//! For a sine layer `h_i = sin(omega (W_i h_{i-1} + b_i))` the reverse pass is
//! `u_{i-1} = (u_i * omega cos(omega (W_i h_{i-1} + b_i))) W_i`, starting from `u = W_out`
//! (the output layer is linear), and ending with `df/dPE = v_0 W_0[:, PE columns]`,
//! `grad_x f = PE.vjp(x, df/dPE)`.
//!
//! # Kernels
//!
//! [`MlpKernel::Plain`] builds everything from stock candle ops (any device). On the CPU the
//! sine layers instead use two fused custom ops with hand-written first-order backward passes
//! ([`MlpKernel::Fused`], the default there): `sin(omega (p + b))` and
//! `u * omega cos(omega (p + b))` each in one pass, bias add included, sin and cos from one
//! range reduction, multithreaded. They replace about eight elementwise candle ops (each a
//! full pass over a (N, 256) tensor, plus an allocation and a gradient accumulation in
//! backward) per layer. Both kernels are tested against each other and against finite
//! differences. The kernels live in `mlp/kernels.rs`; this file holds the model.
//!
//! Beyond single ops, `mlp/engine.rs` runs a whole SDF training step of a SIREN (forward,
//! grad_x f, the losses and every gradient, reference mode) and the inference forward pass
//! ([`Mlp::predict`]) by tiles of points that stay in the caches, with no graph:
//! [`crate::sdf_backward`] and [`crate::Lode::step_gradients`] use it on the CPU.
//!
//! # Parameters
//!
//! Weights are (out, in) like PyTorch, biases (out,). [`Mlp::named_vars`] lists them in the
//! order `{prefix}.l0.weight, {prefix}.l0.bias, ..., {prefix}.l{L}.weight, {prefix}.l{L}.bias`
//! where `l0..l{L-1}` are the activated layers and `l{L}` is the linear output layer.

use crate::pe::{PositionalEncoding, PositionalEncodingConfig};
use candle_core::{DType, Device, Result, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

mod engine;
mod kernels;
mod laplacian;

use kernels::{ConstInputLinear, SineAct, SineVjp};
pub(crate) use kernels::{ROWS_PER_TASK, Real, contiguous, filled_vec, rows_cols, sin_cos_f32, sum_in_order};

/// The nonlinearity of the hidden layers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MlpActivation {
    /// SIREN: `sin(omega (W h + b))`, the reference.
    #[default]
    Sine,
    /// `relu(W h + b)`, the ablation.
    Relu,
}

/// Configuration of the generative MLP. The defaults are the reference code's (the paper's §IV-D).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MlpConfig {
    /// Size d_e of the shape embedding e(x) at the front of the input (256; 0 for a plain
    /// coordinate MLP like the SIREN baseline).
    pub embed_dim: usize,
    /// Positional encoding appended after e(x).
    pub pe: PositionalEncodingConfig,
    /// Width of the hidden layers (256).
    pub width: usize,
    /// Number of activated layers (4: in -> width, then 3 x width -> width).
    pub hidden_layers: usize,
    /// SIREN frequency factor omega (30).
    pub omega: f64,
    /// Hidden nonlinearity.
    pub activation: MlpActivation,
}

impl Default for MlpConfig {
    fn default() -> Self {
        Self {
            embed_dim: 256,
            pe: PositionalEncodingConfig::default(),
            width: 256,
            hidden_layers: 4,
            omega: 30.0,
            activation: MlpActivation::Sine,
        }
    }
}

impl MlpConfig {
    /// Input size: `embed_dim + pe.out_dim()` (319 for the reference).
    pub fn in_dim(&self) -> usize {
        self.embed_dim + PositionalEncoding::new(self.pe.clone()).out_dim()
    }
}

/// How grad_x f treats the shape embedding e(x).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum InputGradMode {
    /// The reference: grad_x f through the PE branch only, e(x) held fixed.
    #[default]
    Reference,
    /// Also return df/de so that the caller can add (df/de) de/dx (see [`SdfOutput`]).
    Exact,
}

/// Which implementation of the sine layers to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum MlpKernel {
    /// Fused custom ops on CPU (f32, f64), plain ops elsewhere.
    #[default]
    Auto,
    /// Stock candle ops only (any device).
    Plain,
    /// Fused CPU custom ops (errors on other devices).
    Fused,
}

/// The output of [`Mlp::forward_with_input_grad`].
///
/// # Exact-mode contract
///
/// `grad_x` is always the derivative of f through the PE branch, e held fixed. In
/// [`InputGradMode::Exact`], `df_de` is df/de (N, d_e), and the exact gradient is
///
/// ```text
/// grad_x f = grad_x + sum_c df_de[:, c] * de_c/dx        (N, 3)
/// ```
///
/// where de/dx (N, d_e, 3) comes from the sampler. [`SdfOutput::exact_grad_x`] does that sum
/// for a full Jacobian; a trilinear sampler can instead contract `df_de` with each corner's
/// embedding and add `sum_corners (df_de . V_corner) grad_x w_corner` via
/// [`SdfOutput::add_to_grad_x`]. Both `df_de` and the caller's de/dx must stay in the graph
/// (not detached) for one `backward()` to give exact gradients with respect to the MLP and
/// the embedding.
#[derive(Clone, Debug)]
pub struct SdfOutput {
    /// (N, 1) SDF values.
    pub f: Tensor,
    /// (N, 3) grad_x f through the PE branch.
    pub grad_x: Tensor,
    /// (N, d_e) df/de, only in the exact mode (and when d_e > 0).
    pub df_de: Option<Tensor>,
}

impl SdfOutput {
    /// `grad_x + sum_c df_de[:, c] de_dx[:, c, :]` for a (N, d_e, 3) Jacobian `de_dx`.
    pub fn exact_grad_x(&self, de_dx: &Tensor) -> Result<Tensor> {
        let Some(df_de) = &self.df_de else {
            candle_core::bail!("exact_grad_x needs df_de: call with InputGradMode::Exact")
        };
        let extra = df_de.unsqueeze(2)?.broadcast_mul(de_dx)?.sum(1)?;
        self.grad_x.add(&extra)
    }

    /// `grad_x + extra`, for a caller that computed the (N, 3) embedding term itself.
    pub fn add_to_grad_x(&self, extra: &Tensor) -> Result<Tensor> {
        self.grad_x.add(extra)
    }
}

#[derive(Clone, Debug)]
struct Linear {
    /// (out, in)
    weight: Var,
    /// (out,)
    bias: Var,
}

/// The generative MLP (SIREN or ReLU), see the module documentation.
#[derive(Clone, Debug)]
pub struct Mlp {
    config: MlpConfig,
    pe: PositionalEncoding,
    /// `hidden_layers` activated layers, then the linear output layer.
    layers: Vec<Linear>,
    prefix: String,
    kernel: MlpKernel,
}

impl Mlp {
    /// A freshly initialised MLP, parameters named `mlp.*`.
    ///
    /// Initialisation (reference SIREN): all weights `U(+-sqrt(6/fan_in)/omega)` (ReLU:
    /// `U(+-sqrt(6/fan_in))`), biases `U(+-1/sqrt(fan_in))`, drawn layer by layer (weight
    /// row-major, then bias) from ChaCha8(`seed`); then, for SIREN, the first layer's weight
    /// is re-drawn from `U(+-1/fan_in)`.
    pub fn new(config: MlpConfig, seed: u64, dtype: DType, device: &Device) -> Result<Self> {
        Self::with_prefix(config, seed, "mlp", dtype, device)
    }

    /// Like [`Mlp::new`] with another name prefix (for a second head).
    pub fn with_prefix(
        config: MlpConfig,
        seed: u64,
        prefix: &str,
        dtype: DType,
        device: &Device,
    ) -> Result<Self> {
        Self::with_outputs(config, seed, prefix, 1, dtype, device)
    }

    /// Like [`Mlp::with_prefix`] with `outputs` values per point (the semantic label head's
    /// class logits); [`Mlp::forward`] then returns `(N, outputs)`. The input-gradient paths
    /// are for the one-output SDF head.
    pub fn with_outputs(
        config: MlpConfig,
        seed: u64,
        prefix: &str,
        outputs: usize,
        dtype: DType,
        device: &Device,
    ) -> Result<Self> {
        if outputs == 0 {
            candle_core::bail!("the MLP needs at least one output");
        }
        if config.hidden_layers == 0 || config.width == 0 {
            candle_core::bail!("the MLP needs at least one hidden layer of non-zero width");
        }
        let pe = PositionalEncoding::new(config.pe.clone());
        let in_dim = config.embed_dim + pe.out_dim();
        if in_dim == 0 {
            candle_core::bail!("the MLP has no input (embed_dim 0 and an empty encoding)");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut uniform = |n: usize, bound: f64| -> Vec<f64> {
            (0..n)
                .map(|_| rng.random_range(-bound..bound))
                .collect::<Vec<_>>()
        };
        let sine = config.activation == MlpActivation::Sine;
        let mut shapes = Vec::with_capacity(config.hidden_layers + 1);
        let mut fan_in = in_dim;
        for _ in 0..config.hidden_layers {
            shapes.push((config.width, fan_in));
            fan_in = config.width;
        }
        shapes.push((outputs, config.width));
        let mut raw: Vec<(Vec<f64>, Vec<f64>)> = shapes
            .iter()
            .map(|&(out, fan_in)| {
                let w_bound = if sine {
                    (6.0 / fan_in as f64).sqrt() / config.omega
                } else {
                    (6.0 / fan_in as f64).sqrt()
                };
                let w = uniform(out * fan_in, w_bound);
                let b = uniform(out, 1.0 / (fan_in as f64).sqrt());
                (w, b)
            })
            .collect();
        if sine {
            let (out, fan_in) = shapes[0];
            raw[0].0 = uniform(out * fan_in, 1.0 / fan_in as f64);
        }
        let layers = raw
            .into_iter()
            .zip(&shapes)
            .map(|((w, b), &(out, fan_in))| {
                let weight = Tensor::from_vec(w, (out, fan_in), device)?.to_dtype(dtype)?;
                let bias = Tensor::from_vec(b, out, device)?.to_dtype(dtype)?;
                Ok(Linear {
                    weight: Var::from_tensor(&weight)?,
                    bias: Var::from_tensor(&bias)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            config,
            pe,
            layers,
            prefix: prefix.to_string(),
            kernel: MlpKernel::Auto,
        })
    }

    /// Selects the implementation of the sine layers (default [`MlpKernel::Auto`]).
    pub fn with_kernel(mut self, kernel: MlpKernel) -> Self {
        self.kernel = kernel;
        self
    }

    /// The configuration.
    pub fn config(&self) -> &MlpConfig {
        &self.config
    }

    /// The positional encoding.
    pub fn positional_encoding(&self) -> &PositionalEncoding {
        &self.pe
    }

    /// The parameters with their names, in the fixed order of the module documentation.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let mut out = Vec::with_capacity(2 * self.layers.len());
        for (i, l) in self.layers.iter().enumerate() {
            out.push((format!("{}.l{i}.weight", self.prefix), l.weight.clone()));
            out.push((format!("{}.l{i}.bias", self.prefix), l.bias.clone()));
        }
        out
    }

    /// The parameters in the order of [`Mlp::named_vars`].
    pub fn vars(&self) -> Vec<Var> {
        self.named_vars().into_iter().map(|(_, v)| v).collect()
    }

    /// Number of scalar parameters (about 0.28 M for the reference).
    pub fn num_parameters(&self) -> usize {
        self.layers
            .iter()
            .map(|l| l.weight.elem_count() + l.bias.elem_count())
            .sum()
    }

    /// The MLP input `[e, PE(x)]` (N, in_dim) from `e` (N, d_e) (None when d_e = 0) and
    /// `x` (N, 3).
    pub fn input(&self, e: Option<&Tensor>, x: &Tensor) -> Result<Tensor> {
        match (e, self.config.embed_dim) {
            (None, 0) => self.pe.encode(x),
            (Some(e), d) if e.dims() == [x.dim(0)?, d] => self.pe.encode_after(Some(e), x),
            (e, d) => candle_core::bail!(
                "MLP input: expected an embedding of shape ({}, {d}), got {:?}",
                x.dim(0)?,
                e.map(|e| e.dims().to_vec())
            ),
        }
    }

    fn use_fused(&self, t: &Tensor) -> Result<bool> {
        let cpu_float = t.device().is_cpu() && matches!(t.dtype(), DType::F32 | DType::F64);
        Ok(match (self.config.activation, self.kernel) {
            (MlpActivation::Relu, _) | (_, MlpKernel::Plain) => false,
            (MlpActivation::Sine, MlpKernel::Auto) => cpu_float,
            (MlpActivation::Sine, MlpKernel::Fused) => {
                if !cpu_float {
                    candle_core::bail!("the fused MLP kernel runs on CPU f32/f64 only")
                }
                true
            }
        })
    }

    /// Hidden layer `i` (`l`) of `h`: its pre-activation `p = h W^T` (bias not yet added)
    /// and its output `act(p + b)`.
    fn hidden_layer(&self, i: usize, l: &Linear, h: &Tensor, fused: bool) -> Result<(Tensor, Tensor)> {
        let omega = self.config.omega;
        let p = if i == 0 && fused && !h.track_op() {
            // The input is a constant: candle's matmul backward would still compute its
            // (N, 319) gradient, a GEMM as large as the layer's own; this op skips it.
            h.apply_op2(l.weight.as_tensor(), ConstInputLinear)?
        } else {
            h.matmul(&l.weight.t()?)?
        };
        let h = match self.config.activation {
            MlpActivation::Sine if fused => p.apply_op2(l.bias.as_tensor(), SineAct { omega })?,
            MlpActivation::Sine => (p.broadcast_add(l.bias.as_tensor())? * omega)?.sin()?,
            MlpActivation::Relu => p.broadcast_add(l.bias.as_tensor())?.relu()?,
        };
        Ok((p, h))
    }

    /// f (N, 1) of an input (N, in_dim), for inference.
    pub fn forward(&self, input: &Tensor) -> Result<Tensor> {
        let fused = self.use_fused(input)?;
        let mut h = input.clone();
        let (out, hidden) = self.layers.split_last().expect("at least one layer");
        for (i, l) in hidden.iter().enumerate() {
            h = self.hidden_layer(i, l, &h, fused)?.1;
        }
        h.matmul(&out.weight.t()?)?.broadcast_add(out.bias.as_tensor())
    }

    /// f and grad_x f as one differentiable graph, see [`SdfOutput`] for the contract.
    ///
    /// `e`: (N, d_e) shape embedding (None when d_e = 0), `x`: (N, 3) query points.
    pub fn forward_with_input_grad(
        &self,
        e: Option<&Tensor>,
        x: &Tensor,
        mode: InputGradMode,
    ) -> Result<SdfOutput> {
        let input = self.input(e, x)?;
        let fused = self.use_fused(&input)?;
        let omega = self.config.omega;
        let (out, hidden) = self.layers.split_last().expect("at least one layer");

        // Forward, keeping the pre-activations p_i = h_{i-1} W_i^T (bias not yet added).
        let mut pre = Vec::with_capacity(hidden.len());
        let mut h = input;
        for (i, l) in hidden.iter().enumerate() {
            let (p, next) = self.hidden_layer(i, l, &h, fused)?;
            h = next;
            pre.push(p);
        }
        let f = h.matmul(&out.weight.t()?)?.broadcast_add(out.bias.as_tensor())?;

        // Reverse pass: u = df/dh_i, v = df/dp_i, from u = W_out (1, width) down.
        let mut u = out.weight.as_tensor().clone();
        let mut v = u.clone();
        for (i, (l, p)) in hidden.iter().zip(&pre).enumerate().rev() {
            let b = l.bias.as_tensor();
            v = match self.config.activation {
                MlpActivation::Sine if fused => p.apply_op3(b, &u, SineVjp { omega })?,
                MlpActivation::Sine => {
                    let a = (p.broadcast_add(b)? * omega)?;
                    (a.cos()? * omega)?.broadcast_mul(&u)?
                }
                MlpActivation::Relu => {
                    let z = p.broadcast_add(b)?;
                    z.ge(0.0)?.to_dtype(z.dtype())?.broadcast_mul(&u)?
                }
            };
            if i > 0 {
                u = v.matmul(l.weight.as_tensor())?;
            }
        }
        // v = df/dp_0 (N, width); split the first layer's columns into e and PE.
        let w0 = hidden[0].weight.as_tensor();
        let d_e = self.config.embed_dim;
        let d_pe = self.pe.out_dim();
        let grad_x = if d_pe > 0 {
            let df_dpe = v.matmul(&w0.narrow(1, d_e, d_pe)?)?;
            self.pe.vjp(x, &df_dpe)?
        } else {
            x.zeros_like()?
        };
        let df_de = match mode {
            InputGradMode::Exact if d_e > 0 => Some(v.matmul(&w0.narrow(1, 0, d_e)?)?),
            _ => None,
        };
        Ok(SdfOutput { f, grad_x, df_de })
    }
}

/// `sin(omega (p + b))` for p (N, W) and b (W,): the fused CPU kernel for contiguous f32/f64
/// tensors on the CPU, stock candle ops otherwise; differentiable in `p` and `b` either way.
/// Shared with the BACON baseline, whose filters `sin(Omega x + phi)` are this with omega 1.
pub(crate) fn sine_affine(p: &Tensor, b: &Tensor, omega: f64) -> Result<Tensor> {
    if fusable(p) {
        p.apply_op2(b, SineAct { omega })
    } else {
        (p.broadcast_add(b)? * omega)?.sin()
    }
}

/// `u * omega cos(omega (p + b))` for p (N, W), b (W,) and u (N, W) or (1, W): the vector-Jacobian
/// product of [`sine_affine`], fused like it; differentiable in `p`, `b` and `u`.
pub(crate) fn sine_affine_vjp(p: &Tensor, b: &Tensor, u: &Tensor, omega: f64) -> Result<Tensor> {
    if fusable(p) && u.is_contiguous() {
        p.apply_op3(b, u, SineVjp { omega })
    } else {
        (((p.broadcast_add(b)? * omega)?.cos()? * omega)?).broadcast_mul(u)
    }
}

fn fusable(p: &Tensor) -> bool {
    p.device().is_cpu() && matches!(p.dtype(), DType::F32 | DType::F64) && p.is_contiguous()
}
