//! Sparse layers with parameters: convolution, batch norm, activations, and the parameter
//! registry that gives every model a deterministic, named parameter order.

use std::sync::{Arc, Mutex};

use candle_core::{D, Device, Result, Tensor, Var};
use lode_sparse::{CoordSet, KernelMap, KernelMapCache};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

pub use crate::bn::Activation;
use crate::bn::{BnAffine, bn_act};
use crate::error::NnError;
use crate::sparse::{SparseTensor, sparse_conv};

/// The parameters and buffers of a model, in construction order (deterministic), by name.
///
/// Trainable parameters are candle [`Var`]s; buffers (batch-norm running statistics) are
/// shared tensors that checkpoints save but optimisers never see.
#[derive(Debug, Default, Clone)]
pub struct Params {
    vars: Vec<(String, Var)>,
    buffers: Vec<(String, Arc<Mutex<Tensor>>)>,
}

impl Params {
    /// An empty registry.
    pub fn new() -> Self {
        Self::default()
    }

    /// Registers a trainable parameter.
    pub fn add(&mut self, name: String, var: Var) -> Var {
        debug_assert!(
            !self.vars.iter().any(|(n, _)| *n == name),
            "duplicate parameter {name}"
        );
        self.vars.push((name, var.clone()));
        var
    }

    /// Registers a buffer (saved, not trained).
    pub fn add_buffer(&mut self, name: String, t: Tensor) -> Arc<Mutex<Tensor>> {
        let b = Arc::new(Mutex::new(t));
        self.buffers.push((name, b.clone()));
        b
    }

    /// Trainable parameters in registration order.
    pub fn vars(&self) -> &[(String, Var)] {
        &self.vars
    }

    /// Buffers in registration order.
    pub fn buffers(&self) -> &[(String, Arc<Mutex<Tensor>>)] {
        &self.buffers
    }

    /// Number of trainable scalars.
    pub fn count(&self) -> usize {
        self.vars.iter().map(|(_, v)| v.elem_count()).sum()
    }

    /// Appends another registry's entries (a sub-model's).
    pub fn extend(&mut self, other: &Params) {
        self.vars.extend(other.vars.iter().cloned());
        self.buffers.extend(other.buffers.iter().cloned());
    }
}

/// A uniform `U(-bound, bound)` f32 tensor from a seeded RNG.
pub fn uniform(rng: &mut ChaCha8Rng, shape: &[usize], bound: f64, device: &Device) -> Result<Tensor> {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| rng.random_range(-bound..=bound) as f32).collect();
    Tensor::from_vec(v, shape, device)
}

/// Which kernel map a convolution uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConvKind {
    /// Submanifold, output coordinates = input coordinates (kernel 1 or 3).
    Submanifold,
    /// Stride-2 downsampling (kernel 2 or 3).
    Strided,
    /// Generative transposed convolution kernel 2 stride 2: every voxel creates its 8 children.
    GenerativeTransposed,
    /// Dilated submanifold convolution (kernel 3), taps `dilation` voxels apart: on a set of
    /// every voxel of a grid, the dense dilated convolution with zero padding.
    Dilated(usize),
}

/// What a convolution is apart from its weights: its kernel map, kernel size and channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvSpec {
    /// Which kernel map.
    pub kind: ConvKind,
    /// Kernel size along each axis.
    pub kernel: usize,
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
}

/// A sparse convolution without bias (the reference's convolutions), optional bias for the
/// 1x1 classifier heads. Weights `(K, C_in, C_out)`, initialised `U(+-1/sqrt(C_in * K))`.
#[derive(Debug, Clone)]
pub struct SparseConv {
    kind: ConvKind,
    kernel: usize,
    weight: Var,
    bias: Option<Var>,
}

/// The `name.weight` of `dims` (the last is the output channels) and, with `bias`, the
/// `name.bias`, registered in `params` and drawn in this order from U(-b, b) with
/// b = 1 / sqrt(fan-in), the fan-in being the product of the other dims (PyTorch's default).
pub(crate) fn weight_and_bias(
    params: &mut Params,
    name: &str,
    dims: &[usize],
    bias: bool,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Result<(Var, Option<Var>)> {
    let (&cout, fan_in) = dims.split_last().expect("weight dims");
    let bound = 1.0 / (fan_in.iter().product::<usize>() as f64).sqrt();
    let weight = params.add(
        format!("{name}.weight"),
        Var::from_tensor(&uniform(rng, dims, bound, device)?)?,
    );
    let bias = if bias {
        Some(params.add(
            format!("{name}.bias"),
            Var::from_tensor(&uniform(rng, &[cout], bound, device)?)?,
        ))
    } else {
        None
    };
    Ok((weight, bias))
}

impl SparseConv {
    /// A convolution registered in `params` under `name`.
    pub fn new(
        params: &mut Params,
        name: &str,
        spec: ConvSpec,
        bias: bool,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Result<Self> {
        let ConvSpec {
            kind,
            kernel,
            cin,
            cout,
        } = spec;
        let k = kernel * kernel * kernel;
        let (weight, bias) = weight_and_bias(params, name, &[k, cin, cout], bias, rng, device)?;
        Ok(Self {
            kind,
            kernel,
            weight,
            bias,
        })
    }

    /// Applies the convolution; kernel maps come from (and go into) `cache`.
    pub fn forward(&self, x: &SparseTensor, cache: &KernelMapCache) -> Result<SparseTensor> {
        let err = NnError::Sparse;
        let (coords, map): (Arc<CoordSet>, Arc<KernelMap>) = match self.kind {
            ConvKind::Submanifold => (
                x.coords.clone(),
                cache.submanifold(&x.coords, self.kernel).map_err(err)?,
            ),
            ConvKind::Strided => cache.strided(&x.coords, self.kernel).map_err(err)?,
            ConvKind::GenerativeTransposed => cache.generative_transposed(&x.coords).map_err(err)?,
            ConvKind::Dilated(d) => (
                x.coords.clone(),
                cache
                    .submanifold_dilated(&x.coords, self.kernel, d)
                    .map_err(err)?,
            ),
        };
        let mut f = sparse_conv(&map, &x.features, self.weight.as_tensor())?;
        if let Some(b) = &self.bias {
            f = f.broadcast_add(b.as_tensor())?;
        }
        SparseTensor::new(coords, f)
    }
}

/// Batch normalisation over the rows of sparse features (eps 1e-5, momentum 0.1, as
/// PyTorch's `BatchNorm1d`): training mode normalises with the batch statistics (biased
/// variance) and updates the running mean and the running unbiased variance; evaluation mode
/// uses the running statistics.
#[derive(Debug, Clone)]
pub struct BatchNorm {
    weight: Var,
    bias: Var,
    running_mean: Arc<Mutex<Tensor>>,
    running_var: Arc<Mutex<Tensor>>,
    eps: f64,
    momentum: f64,
}

impl BatchNorm {
    /// A batch norm over `c` channels registered under `name`.
    pub fn new(params: &mut Params, name: &str, c: usize, device: &Device) -> Result<Self> {
        Ok(Self {
            weight: params.add(
                format!("{name}.weight"),
                Var::ones(c, candle_core::DType::F32, device)?,
            ),
            bias: params.add(
                format!("{name}.bias"),
                Var::zeros(c, candle_core::DType::F32, device)?,
            ),
            running_mean: params.add_buffer(
                format!("{name}.running_mean"),
                Tensor::zeros(c, candle_core::DType::F32, device)?,
            ),
            running_var: params.add_buffer(
                format!("{name}.running_var"),
                Tensor::ones(c, candle_core::DType::F32, device)?,
            ),
            eps: 1e-5,
            momentum: 0.1,
        })
    }

    /// Normalises `(N, C)` features.
    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        self.forward_act(x, train, None)
    }

    /// `act(norm(x))` of `(N, C)` features in one fused pass on the CPU (module `bn`), with
    /// the batch statistics in training (and the running averages updated), the running ones
    /// otherwise.
    pub fn forward_act(&self, x: &Tensor, train: bool, act: Option<Activation>) -> Result<Tensor> {
        let (n, _) = x.dims2()?;
        let affine = BnAffine {
            weight: self.weight.as_tensor(),
            bias: self.bias.as_tensor(),
            eps: self.eps,
            act,
        };
        if train && n > 0 {
            let (y, stats) = bn_act(x, None, affine)?;
            let (mean, var) = stats.expect("batch statistics in training");
            let m = self.momentum;
            let unbiased = if n > 1 { (n as f64) / (n as f64 - 1.0) } else { 1.0 };
            let mut rm = self.running_mean.lock().expect("running mean lock");
            *rm = ((&*rm * (1.0 - m))? + (mean * m)?)?;
            let mut rv = self.running_var.lock().expect("running var lock");
            *rv = ((&*rv * (1.0 - m))? + (var * (m * unbiased))?)?;
            Ok(y)
        } else {
            let rm = self.running_mean.lock().expect("running mean lock").clone();
            let rv = self.running_var.lock().expect("running var lock").clone();
            Ok(bn_act(x, Some((&rm, &rv)), affine)?.0)
        }
    }
}

/// Convolution, batch norm, activation.
#[derive(Debug, Clone)]
pub struct ConvBnAct {
    conv: SparseConv,
    bn: BatchNorm,
    act: Activation,
}

impl ConvBnAct {
    /// `name.conv`, `name.bn`.
    pub fn new(
        params: &mut Params,
        name: &str,
        spec: ConvSpec,
        act: Activation,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Result<Self> {
        Ok(Self {
            conv: SparseConv::new(params, &format!("{name}.conv"), spec, false, rng, device)?,
            bn: BatchNorm::new(params, &format!("{name}.bn"), spec.cout, device)?,
            act,
        })
    }

    /// Applies the three.
    pub fn forward(&self, x: &SparseTensor, cache: &KernelMapCache, train: bool) -> Result<SparseTensor> {
        let y = self.conv.forward(x, cache)?;
        let f = self.bn.forward_act(&y.features, train, Some(self.act))?;
        y.with_features(f)
    }
}

/// The reference residual block: (conv k3, BN, ELU, conv k3, BN, ELU), added to its input.
#[derive(Debug, Clone)]
pub struct ResBlock {
    a: ConvBnAct,
    b: ConvBnAct,
}

impl ResBlock {
    /// A block over `c` channels.
    pub fn new(
        params: &mut Params,
        name: &str,
        c: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Result<Self> {
        let mk = |params: &mut Params, n: &str, rng: &mut ChaCha8Rng| {
            let spec = ConvSpec {
                kind: ConvKind::Submanifold,
                kernel: 3,
                cin: c,
                cout: c,
            };
            ConvBnAct::new(params, &format!("{name}.{n}"), spec, Activation::Elu, rng, device)
        };
        Ok(Self {
            a: mk(params, "a", rng)?,
            b: mk(params, "b", rng)?,
        })
    }

    /// `x + block(x)`.
    pub fn forward(&self, x: &SparseTensor, cache: &KernelMapCache, train: bool) -> Result<SparseTensor> {
        let y = self.b.forward(&self.a.forward(x, cache, train)?, cache, train)?;
        x.with_features((&x.features + &y.features)?)
    }
}

/// L2-normalises every row of `(N, C)` features; all-zero rows stay zero.
pub fn l2_normalize_rows(x: &Tensor) -> Result<Tensor> {
    let norm = x.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?;
    // max(norm, 1e-12) as F.normalize does: a zero row divides by 1e-12 and stays zero.
    x.broadcast_div(&norm.maximum(1e-12)?)
}
