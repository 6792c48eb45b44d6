//! Shared helpers of the MLP integration tests (f64 finite differences, small models).
#![allow(dead_code)]

use candle_core::{DType, Device, Result, Tensor, Var};
use lode_nn::{
    InputGradMode, Mlp, MlpActivation, MlpConfig, MlpKernel, PositionalEncodingConfig, SdfLossWeights,
    sdf_losses,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A small MLP: embedding 4, PE with 3 levels (3 + 18 = 21 columns), width 24, 3 layers.
pub fn small_config(activation: MlpActivation, embed_dim: usize) -> MlpConfig {
    MlpConfig {
        embed_dim,
        pe: PositionalEncodingConfig {
            levels: 3,
            ..Default::default()
        },
        width: 24,
        hidden_layers: 3,
        omega: 30.0,
        activation,
    }
}

pub fn uniform(rng: &mut ChaCha8Rng, n: usize, lo: f64, hi: f64) -> Vec<f64> {
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

/// Deterministic test batch: points (N, 3) in [-1, 1], embedding (N, d_e), unit normals
/// (N, 3), on-surface mask (N,) (every other point).
pub struct Batch {
    pub x: Tensor,
    pub e: Option<Tensor>,
    pub normals: Tensor,
    pub on: Tensor,
}

pub fn batch(n: usize, d_e: usize, seed: u64, dtype: DType) -> Result<Batch> {
    let dev = Device::Cpu;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let x = Tensor::from_vec(uniform(&mut rng, n * 3, -1.0, 1.0), (n, 3), &dev)?.to_dtype(dtype)?;
    let e = if d_e > 0 {
        Some(Tensor::from_vec(uniform(&mut rng, n * d_e, -0.5, 0.5), (n, d_e), &dev)?.to_dtype(dtype)?)
    } else {
        None
    };
    let nr = Tensor::from_vec(uniform(&mut rng, n * 3, -1.0, 1.0), (n, 3), &dev)?;
    let normals = nr
        .broadcast_div(&nr.sqr()?.sum_keepdim(1)?.sqrt()?)?
        .to_dtype(dtype)?;
    let on: Vec<f64> = (0..n).map(|i| (i % 2 == 0) as u8 as f64).collect();
    let on = Tensor::from_vec(on, n, &dev)?.to_dtype(dtype)?;
    Ok(Batch { x, e, normals, on })
}

/// The embedding as an analytic function of x, for the exact mode: e(x) = tanh(x A + c)
/// (N, d_e), and its Jacobian de/dx (N, d_e, 3).
pub struct Embedding {
    pub a: Tensor, // (3, d_e)
    pub c: Tensor, // (d_e,)
}

impl Embedding {
    pub fn new(d_e: usize, seed: u64) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let dev = Device::Cpu;
        Ok(Self {
            a: Tensor::from_vec(uniform(&mut rng, 3 * d_e, -1.0, 1.0), (3, d_e), &dev)?,
            c: Tensor::from_vec(uniform(&mut rng, d_e, -0.3, 0.3), d_e, &dev)?,
        })
    }
    pub fn eval(&self, x: &Tensor) -> Result<Tensor> {
        x.matmul(&self.a)?.broadcast_add(&self.c)?.tanh()
    }
    pub fn jacobian(&self, x: &Tensor) -> Result<Tensor> {
        let t = self.eval(x)?; // (N, d_e)
        let s = t.sqr()?.affine(-1.0, 1.0)?; // 1 - tanh^2
        // de_c/dx_j = s_c A[j, c]
        s.unsqueeze(2)?.broadcast_mul(&self.a.t()?.unsqueeze(0)?)
    }
}

/// The loss of a batch: all four SDF terms (reference weights), grad_x f in `mode`; in the
/// exact mode the embedding is `emb(x)` and de/dx is added.
pub fn loss(mlp: &Mlp, b: &Batch, mode: InputGradMode, emb: Option<&Embedding>) -> Result<Tensor> {
    let e = match emb {
        Some(emb) => Some(emb.eval(&b.x)?),
        None => b.e.clone(),
    };
    let out = mlp.forward_with_input_grad(e.as_ref(), &b.x, mode)?;
    let g = match (mode, emb) {
        (InputGradMode::Exact, Some(emb)) => out.exact_grad_x(&emb.jacobian(&b.x)?)?,
        _ => out.grad_x.clone(),
    };
    Ok(sdf_losses(&out.f, &g, &b.normals, &b.on, &SdfLossWeights::default())?.total)
}

pub fn scalar(t: &Tensor) -> f64 {
    t.to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
}

/// Central finite differences of `f` with respect to entries `idx` of `var` (step h).
pub fn fd_var(var: &Var, idx: &[usize], h: f64, mut f: impl FnMut() -> f64) -> Vec<f64> {
    let shape = var.shape().clone();
    let base: Vec<f64> = var.flatten_all().unwrap().to_vec1().unwrap();
    let mut out = Vec::new();
    for &i in idx {
        let mut p = base.clone();
        p[i] = base[i] + h;
        var.set(&Tensor::from_vec(p.clone(), &shape, &Device::Cpu).unwrap())
            .unwrap();
        let fp = f();
        p[i] = base[i] - h;
        var.set(&Tensor::from_vec(p, &shape, &Device::Cpu).unwrap())
            .unwrap();
        let fm = f();
        out.push((fp - fm) / (2.0 * h));
    }
    var.set(&Tensor::from_vec(base, &shape, &Device::Cpu).unwrap())
        .unwrap();
    out
}

/// A few spread-out indices of a tensor with `n` elements.
pub fn probe_indices(n: usize, count: usize, seed: u64) -> Vec<usize> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut v: Vec<usize> = (0..count.min(n)).map(|_| rng.random_range(0..n)).collect();
    v.sort_unstable();
    v.dedup();
    v
}

pub fn kernels() -> [MlpKernel; 2] {
    [MlpKernel::Plain, MlpKernel::Fused]
}
