//! The networks of the baselines: SIREN (also DiGS's, with another initialisation), a
//! Fourier-feature ReLU MLP, and BACON's band-limited multiplicative filter network.
//!
//! Each network gives f(x) alone (inference), f with grad_x f (training), and the jet of f
//! with grad_x f and Laplace f ([`super::jet`]); the first two are checked against the jet and
//! all three against finite differences in the tests.

use candle_core::{DType, Device, Result, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::jet::{FieldDerivatives, Jet};
use super::kernels;
use super::{BaconConfig, FourierConfig, SirenConfig};
use crate::mlp::{InputGradMode, Mlp, MlpActivation, MlpConfig, sine_affine, sine_affine_vjp};
use crate::pe::PositionalEncodingConfig;

/// A standard normal draw by Box-Muller (the workspace's `rand_distr` is not a dependency of
/// this crate, and one function is all the baselines need).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn tensor(
    v: Vec<f64>,
    shape: impl Into<candle_core::Shape>,
    dtype: DType,
    device: &Device,
) -> Result<Tensor> {
    Tensor::from_vec(v, shape, device)?.to_dtype(dtype)
}

/// The (weight, bias) pairs of an [`Mlp`] in layer order; the last pair is the linear output.
fn mlp_layers(mlp: &Mlp) -> Vec<(Var, Var)> {
    let vars = mlp.vars();
    vars.chunks_exact(2)
        .map(|p| (p[0].clone(), p[1].clone()))
        .collect()
}

/// The jet of an MLP's hidden layers and output on an input jet.
fn mlp_jet(mlp: &Mlp, input: Jet) -> Result<Jet> {
    let layers = mlp_layers(mlp);
    let omega = mlp.config().omega;
    let activation = mlp.config().activation;
    let last = layers.len() - 1;
    let mut j = input;
    for (i, (w, b)) in layers.iter().enumerate() {
        j = j.linear(w.as_tensor(), Some(b.as_tensor()))?;
        if i < last {
            j = match activation {
                MlpActivation::Sine => j.sine(omega, 0.0)?,
                MlpActivation::Relu => j.relu()?,
            };
        }
    }
    Ok(j)
}

/// SIREN, `3 -> width x hidden_layers -> 1` with `sin(omega (W h + b))`, on the workspace's
/// [`Mlp`] (no embedding, the raw coordinates as the only input), so training uses its fused
/// CPU kernels and hand-written reverse pass for grad_x f.
#[derive(Clone, Debug)]
pub struct SineNet {
    mlp: Mlp,
}

impl SineNet {
    /// SIREN with its own initialisation ([`Mlp::new`]: first layer `U(+-1/3)`, the others
    /// `U(+-sqrt(6/fan_in)/omega)`).
    pub fn siren(config: &SirenConfig, seed: u64, dtype: DType, device: &Device) -> Result<Self> {
        let mlp_config = MlpConfig {
            embed_dim: 0,
            pe: PositionalEncodingConfig {
                levels: 0,
                include_input: true,
                ..Default::default()
            },
            width: config.width,
            hidden_layers: config.hidden_layers,
            omega: config.omega,
            activation: MlpActivation::Sine,
        };
        Ok(Self {
            mlp: Mlp::with_prefix(mlp_config, seed, "siren", dtype, device)?,
        })
    }

    /// SIREN with DiGS's geometric initialisation, which starts the network close to a
    /// radially symmetric bowl around the origin instead of a noisy field (DiGS, Ben-Shabat
    /// et al. 2022, "geometric sine initialisation"). With `omega` the sine factor:
    /// - every layer but the last two: weight `U(+-sqrt(3/fan_out)) / omega`, bias
    ///   `U(+-1/(1000 fan_out)) / omega`, so the sines start in their linear range;
    /// - the last sine layer (needs `hidden_layers >= 2`): weight `(pi/2 I + 0.001 N) / omega`,
    ///   bias `(pi/2 + 0.001 N) / omega`, so it computes about `cos(pi/2 h)`;
    /// - the linear output: weight `-1 + 1e-5 N`, bias `width`, so that
    ///   `f = sum_j (1 - cos(pi/2 h_j)) ~ sum_j (pi h_j)^2 / 8`, a bowl with its minimum at 0.
    pub fn digs(config: &SirenConfig, seed: u64, dtype: DType, device: &Device) -> Result<Self> {
        if config.hidden_layers < 2 {
            candle_core::bail!("DiGS's geometric initialisation needs at least 2 hidden layers");
        }
        let net = Self::siren(config, seed, dtype, device)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xD165_0000);
        let om = config.omega;
        let layers = mlp_layers(&net.mlp);
        let last = layers.len() - 1;
        for (i, (w, b)) in layers.iter().enumerate() {
            let (out, fan_in) = w.as_tensor().dims2()?;
            let (wv, bv): (Vec<f64>, Vec<f64>) = if i == last {
                (
                    (0..out * fan_in)
                        .map(|_| -1.0 + 1e-5 * normal(&mut rng))
                        .collect(),
                    vec![fan_in as f64; out],
                )
            } else if i == last - 1 {
                let half_pi = std::f64::consts::FRAC_PI_2;
                (
                    (0..out * fan_in)
                        .map(|k| {
                            let eye = if k / fan_in == k % fan_in { half_pi } else { 0.0 };
                            (eye + 0.001 * normal(&mut rng)) / om
                        })
                        .collect(),
                    (0..out)
                        .map(|_| (half_pi + 0.001 * normal(&mut rng)) / om)
                        .collect(),
                )
            } else {
                let wb = (3.0 / out as f64).sqrt();
                let bb = 1.0 / (out as f64 * 1000.0);
                (
                    (0..out * fan_in)
                        .map(|_| rng.random_range(-wb..wb) / om)
                        .collect(),
                    (0..out).map(|_| rng.random_range(-bb..bb) / om).collect(),
                )
            };
            w.set(&tensor(wv, (out, fan_in), dtype, device)?)?;
            b.set(&tensor(bv, out, dtype, device)?)?;
        }
        Ok(net)
    }

    /// The parameters.
    pub fn vars(&self) -> Vec<Var> {
        self.mlp.vars()
    }

    /// The MLP (for the fused training step).
    pub(crate) fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// f (N, 1) at `x` (N, 3).
    pub fn value(&self, x: &Tensor) -> Result<Tensor> {
        self.mlp.forward(&self.mlp.input(None, x)?)
    }

    /// f (N, 1) at `x` (N, 3) outside the graph, for prediction ([`Mlp::predict`]).
    pub fn predict(&self, x: &Tensor) -> Result<Tensor> {
        self.mlp.predict(&self.mlp.input(None, x)?)
    }

    /// f and grad_x f by the MLP's reverse pass (fast; no Laplacian).
    pub fn field(&self, x: &Tensor) -> Result<FieldDerivatives> {
        let out = self
            .mlp
            .forward_with_input_grad(None, x, InputGradMode::Reference)?;
        Ok(FieldDerivatives {
            f: out.f,
            grad_x: out.grad_x,
            laplacian: None,
        })
    }

    /// f, grad_x f and (with `laplacian`) Laplace f by forward-mode jets.
    pub fn jet(&self, x: &Tensor, laplacian: bool) -> Result<FieldDerivatives> {
        mlp_jet(&self.mlp, Jet::input(x, laplacian)?)?.into_field()
    }
}

/// Fourier features `gamma(x) = [sin(2 pi B x), cos(2 pi B x)]` with `B ~ N(0, sigma^2)`
/// (frozen, `features` rows), then a ReLU MLP (Tancik et al. 2020).
#[derive(Clone, Debug)]
pub struct FourierNet {
    /// (features, 3) `2 pi B`.
    two_pi_b: Tensor,
    mlp: Mlp,
}

impl FourierNet {
    /// A fresh network: B from ChaCha8(`seed`), the MLP from [`Mlp::new`]'s ReLU
    /// initialisation.
    pub fn new(config: &FourierConfig, seed: u64, dtype: DType, device: &Device) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xFF00_0000);
        let b: Vec<f64> = (0..config.features * 3)
            .map(|_| std::f64::consts::TAU * config.sigma * normal(&mut rng))
            .collect();
        let mlp_config = MlpConfig {
            embed_dim: 2 * config.features,
            pe: PositionalEncodingConfig {
                levels: 0,
                include_input: false,
                ..Default::default()
            },
            width: config.width,
            hidden_layers: config.hidden_layers,
            omega: 1.0,
            activation: MlpActivation::Relu,
        };
        Ok(Self {
            two_pi_b: tensor(b, (config.features, 3), dtype, device)?,
            mlp: Mlp::with_prefix(mlp_config, seed, "ff", dtype, device)?,
        })
    }

    /// The trainable parameters (B is frozen).
    pub fn vars(&self) -> Vec<Var> {
        self.mlp.vars()
    }

    /// (N, 2F) features and the (N, F) argument `2 pi B x`.
    fn features(&self, x: &Tensor) -> Result<(Tensor, Tensor, Tensor)> {
        let z = x.matmul(&self.two_pi_b.t()?)?;
        let (s, c) = (z.sin()?, z.cos()?);
        Ok((Tensor::cat(&[&s, &c], 1)?, s, c))
    }

    /// f (N, 1) at `x` (N, 3).
    pub fn value(&self, x: &Tensor) -> Result<Tensor> {
        self.mlp.forward(&self.features(x)?.0)
    }

    /// f (N, 1) at `x` (N, 3) outside the graph, for prediction ([`Mlp::predict`]; the
    /// features by [`FourierNet::host_features`] where the MLP runs on the engine).
    pub fn predict(&self, x: &Tensor) -> Result<Tensor> {
        if !self.mlp.dense_step_applies(x) {
            return self.mlp.predict(&self.features(x)?.0);
        }
        let n = x.dim(0)?;
        let (gamma, _) = self.host_features(x, false)?;
        self.mlp.predict(&Tensor::from_vec(
            gamma,
            (n, 2 * self.two_pi_b.dim(0)?),
            x.device(),
        )?)
    }

    /// The features `[sin z, cos z]` (N, 2F) of `x` (N, 3) as host arrays, in parallel with the
    /// engine's vectorised sine, and with `jacobian` their x-Jacobian factors `[cos z, -sin z]`
    /// (the direction of column c is `2 pi b_(c mod F)`).
    fn host_features(&self, x: &Tensor, jacobian: bool) -> Result<(Vec<f32>, Vec<f32>)> {
        let n = x.dim(0)?;
        let host = |t: &Tensor| -> Result<Vec<f32>> { t.to_dtype(DType::F32)?.flatten_all()?.to_vec1() };
        let xs = host(x)?;
        let b = host(&self.two_pi_b)?;
        let nf = self.two_pi_b.dim(0)?;
        let mut input = vec![0f32; n * 2 * nf];
        let mut jac = vec![0f32; if jacobian { n * 2 * nf } else { 0 }];
        let fill = |p: &[f32], row: &mut [f32], jrow: Option<&mut [f32]>| {
            let mut jrow = jrow;
            for (c, bc) in b.chunks_exact(3).enumerate() {
                let z = p[0] * bc[0] + p[1] * bc[1] + p[2] * bc[2];
                let (s, co) = crate::mlp::sin_cos_f32(z);
                row[c] = s;
                row[nf + c] = co;
                if let Some(j) = jrow.as_deref_mut() {
                    j[c] = co;
                    j[nf + c] = -s;
                }
            }
        };
        if jacobian {
            xs.par_chunks(3)
                .zip(input.par_chunks_mut(2 * nf))
                .zip(jac.par_chunks_mut(2 * nf))
                .for_each(|((p, row), j)| fill(p, row, Some(j)));
        } else {
            xs.par_chunks(3)
                .zip(input.par_chunks_mut(2 * nf))
                .for_each(|(p, row)| fill(p, row, None));
        }
        Ok((input, jac))
    }

    /// The MLP (for the fused training step's applicability test).
    pub(crate) fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// The SDF losses of a batch and their parameter gradients by the fused engine
    /// ([`Mlp::sdf_step_fused_dense`]): the features `[sin z, cos z]`, `z = 2 pi B x`, are the
    /// MLP's whole input, with `d sin z_c / dx = cos z_c 2 pi b_c` and `d cos z_c / dx =
    /// -sin z_c 2 pi b_c`, so grad_x f is exact.
    pub(crate) fn sdf_step_fused(
        &self,
        x: &Tensor,
        normals: &Tensor,
        on_surface: &Tensor,
        weights: &crate::SdfLossWeights,
    ) -> Result<crate::loss::ChunkedSdfBackward> {
        let (input, jac) = self.host_features(x, true)?;
        let b: Vec<f32> = self.two_pi_b.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
        let dirs: Vec<[f64; 3]> = b
            .chunks_exact(3)
            .map(|bc| [bc[0] as f64, bc[1] as f64, bc[2] as f64])
            .collect();
        let dirs = [dirs.clone(), dirs].concat();
        self.mlp
            .sdf_step_fused_dense(input, jac, dirs, x, normals, on_surface, weights)
    }

    /// f and grad_x f: the MLP's reverse pass gives df/dgamma, and
    /// `grad_x f = (df/dsin * cos - df/dcos * sin) 2 pi B`.
    pub fn field(&self, x: &Tensor) -> Result<FieldDerivatives> {
        let (gamma, s, c) = self.features(x)?;
        let out = self
            .mlp
            .forward_with_input_grad(Some(&gamma), x, InputGradMode::Exact)?;
        let Some(df) = out.df_de else {
            candle_core::bail!("the Fourier-feature MLP returned no df/dgamma");
        };
        let nf = self.two_pi_b.dim(0)?;
        let dz = (df.narrow(1, 0, nf)?.mul(&c)? - df.narrow(1, nf, nf)?.mul(&s)?)?;
        Ok(FieldDerivatives {
            f: out.f,
            grad_x: dz.matmul(&self.two_pi_b)?,
            laplacian: None,
        })
    }

    /// f, grad_x f and (with `laplacian`) Laplace f by forward-mode jets.
    pub fn jet(&self, x: &Tensor, laplacian: bool) -> Result<FieldDerivatives> {
        let z = Jet::input(x, laplacian)?.linear(&self.two_pi_b, None)?;
        let gamma = Jet::cat(&[z.sine(1.0, 0.0)?, z.sine(1.0, std::f64::consts::FRAC_PI_2)?])?;
        mlp_jet(&self.mlp, gamma)?.into_field()
    }
}

/// BACON (Lindell et al. 2022): a multiplicative filter network with band-limited sine
/// filters and outputs at several depths,
///
/// ```text
/// g_i(x) = sin(Omega_i x + phi_i)          Omega_i frozen, phi_i trained
/// z_0 = g_0(x),   z_i = g_i(x) * (W_i z_{i-1} + b_i)
/// y_i = W^out_i z_i + b^out_i              for the last `outputs` layers
/// ```
///
/// Every entry of Omega_i is an integer multiple of `2 pi / 2` (whole periods on the
/// normalised box [-1, 1]), drawn uniformly with at most `max_frequency / layers` cycles per
/// unit, so that the output after layer i is band-limited to `(i + 1) max_frequency / layers`
/// cycles per unit (the frequencies of a product of sines add up). Phases `U(-pi, pi)`;
/// weights `U(+-sqrt(6/fan_in))`, which keeps the variance of `z_i` constant with depth
/// (`E[g^2] = 1/2`), biases `U(+-1/sqrt(fan_in))`.
#[derive(Clone, Debug)]
pub struct Bacon {
    /// (width, 3) frozen filter frequencies, one per layer.
    omegas: Vec<Tensor>,
    /// (width,) filter phases.
    phases: Vec<Var>,
    /// `layers - 1` (weight (width, width), bias (width,)).
    hidden: Vec<(Var, Var)>,
    /// (layer index, weight (1, width), bias (1,)) of each output.
    outputs: Vec<(usize, Var, Var)>,
}

impl Bacon {
    /// A fresh network from ChaCha8(`seed`).
    pub fn new(config: &BaconConfig, seed: u64, dtype: DType, device: &Device) -> Result<Self> {
        let (w, layers) = (config.width, config.layers);
        if layers == 0 || w == 0 || config.outputs == 0 || config.outputs > layers {
            candle_core::bail!("BACON needs layers >= outputs >= 1 and a non-zero width");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xBAC0_0000);
        let k_max = (2.0 * config.max_frequency / layers as f64).floor().max(1.0) as i64;
        let mut omegas = Vec::with_capacity(layers);
        let mut phases = Vec::with_capacity(layers);
        for _ in 0..layers {
            let om: Vec<f64> = (0..w * 3)
                .map(|_| std::f64::consts::PI * rng.random_range(-k_max..=k_max) as f64)
                .collect();
            omegas.push(tensor(om, (w, 3), dtype, device)?);
            let ph: Vec<f64> = (0..w)
                .map(|_| rng.random_range(-std::f64::consts::PI..std::f64::consts::PI))
                .collect();
            phases.push(Var::from_tensor(&tensor(ph, w, dtype, device)?)?);
        }
        let mut linear = |out: usize, fan_in: usize| -> Result<(Var, Var)> {
            let wb = (6.0 / fan_in as f64).sqrt();
            let bb = 1.0 / (fan_in as f64).sqrt();
            let wv: Vec<f64> = (0..out * fan_in).map(|_| rng.random_range(-wb..wb)).collect();
            let bv: Vec<f64> = (0..out).map(|_| rng.random_range(-bb..bb)).collect();
            Ok((
                Var::from_tensor(&tensor(wv, (out, fan_in), dtype, device)?)?,
                Var::from_tensor(&tensor(bv, out, dtype, device)?)?,
            ))
        };
        let hidden = (1..layers).map(|_| linear(w, w)).collect::<Result<Vec<_>>>()?;
        let outputs = (layers - config.outputs..layers)
            .map(|i| {
                let (wv, bv) = linear(1, w)?;
                Ok((i, wv, bv))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            omegas,
            phases,
            hidden,
            outputs,
        })
    }

    /// The trainable parameters (phases, hidden layers, outputs).
    pub fn vars(&self) -> Vec<Var> {
        let mut v: Vec<Var> = self.phases.clone();
        for (w, b) in &self.hidden {
            v.push(w.clone());
            v.push(b.clone());
        }
        for (_, w, b) in &self.outputs {
            v.push(w.clone());
            v.push(b.clone());
        }
        v
    }

    /// The filter `g_i(x) = sin(Omega_i x + phi_i)` (N, width) of layer `i` and its argument
    /// without the phase, `p_i = x Omega_i^T` (the fused kernels add the phase themselves).
    fn filter(&self, x: &Tensor, i: usize) -> Result<(Tensor, Tensor)> {
        let p = x.matmul(&self.omegas[i].t()?)?;
        let g = sine_affine(&p, self.phases[i].as_tensor(), 1.0)?;
        Ok((p, g))
    }

    /// f (N, 1) of the finest output at `x` (N, 3), for inference: on the CPU each layer is
    /// one fused pass ([`super::kernels`]), which has no backward; elsewhere stock ops.
    pub fn value(&self, x: &Tensor) -> Result<Tensor> {
        let (_, w_out, b_out) = self.outputs.last().expect("at least one output");
        let mut z = if kernels::fusable(x) {
            // [Omega_i^T; phi_i] (4, width), with b_i below it (5, width) for i > 0.
            let params = |i: usize, bias: Option<&Var>| -> Result<Tensor> {
                let mut rows = vec![
                    self.omegas[i].t()?,
                    self.phases[i].as_tensor().detach().unsqueeze(0)?,
                ];
                if let Some(b) = bias {
                    rows.push(b.as_tensor().detach().unsqueeze(0)?);
                }
                Tensor::cat(&rows, 0)?.contiguous()
            };
            let mut z = kernels::filter_first(x, &params(0, None)?)?;
            for (i, (w, b)) in self.hidden.iter().enumerate() {
                let m = z.matmul(&w.as_tensor().detach().t()?)?;
                z = kernels::filter_product(x, &m, &params(i + 1, Some(b))?)?;
            }
            z
        } else {
            let mut z = self.filter(x, 0)?.1;
            for (i, (w, b)) in self.hidden.iter().enumerate() {
                let u = z.matmul(&w.as_tensor().t()?)?.broadcast_add(b.as_tensor())?;
                z = self.filter(x, i + 1)?.1.mul(&u)?;
            }
            z
        };
        z = z.matmul(&w_out.as_tensor().t()?)?;
        z.broadcast_add(b_out.as_tensor())
    }

    /// Every output (coarse to fine) with grad_x f by a hand-written reverse pass, all in the
    /// graph (no Laplacian; [`Bacon::jets`] is the reference it is tested against). With
    /// `a_i = Omega_i x + phi_i`, `u_i = W_i z_{i-1} + b_i` and `s = dy/dz_i` (starting from
    /// `s = W^out` at the output's layer):
    ///
    /// ```text
    /// z_i = sin(a_i) u_i:   dy/da_i = s q_i,   q_i = u_i cos(a_i),   dy/dz_{i-1} = (s sin(a_i)) W_i
    /// z_0 = sin(a_0):       dy/da_0 = s q_0,   q_0 = cos(a_0)
    /// grad_x y = sum_i (dy/da_i) Omega_i
    /// ```
    ///
    /// `q_i` does not depend on the output, so it is made once (one fused pass, [`crate::mlp`]'s
    /// kernel with omega 1) and shared by every output's reverse pass. An output after layer L
    /// costs L (N, width) x (width, width) GEMMs here, where the jets carry three derivative
    /// columns through every layer (3 GEMMs per layer).
    pub fn fields(&self, x: &Tensor) -> Result<Vec<FieldDerivatives>> {
        let last = self.outputs.last().map_or(0, |o| o.0);
        // Forward, keeping g_i = sin(a_i) and q_i.
        let mut filters = Vec::with_capacity(last + 1);
        let mut slopes = Vec::with_capacity(last + 1);
        let mut zs: Vec<Tensor> = Vec::with_capacity(last + 1);
        for i in 0..=last {
            let (p, g) = self.filter(x, i)?;
            let phase = self.phases[i].as_tensor();
            let (z, q) = if i == 0 {
                let ones = Tensor::ones((1, g.dim(1)?), g.dtype(), g.device())?;
                (g.clone(), sine_affine_vjp(&p, phase, &ones, 1.0)?)
            } else {
                let (w, b) = &self.hidden[i - 1];
                let u = zs[i - 1]
                    .matmul(&w.as_tensor().t()?)?
                    .broadcast_add(b.as_tensor())?;
                (g.mul(&u)?, sine_affine_vjp(&p, phase, &u, 1.0)?)
            };
            filters.push(g);
            slopes.push(q);
            zs.push(z);
        }
        let mut fields = Vec::with_capacity(self.outputs.len());
        for (layer, w_out, b_out) in &self.outputs {
            let f = zs[*layer]
                .matmul(&w_out.as_tensor().t()?)?
                .broadcast_add(b_out.as_tensor())?;
            // Reverse pass from dy/dz_layer = W^out (1, width).
            let mut s = w_out.as_tensor().clone();
            let mut grad_x: Option<Tensor> = None;
            for i in (0..=*layer).rev() {
                let term = s.broadcast_mul(&slopes[i])?.matmul(&self.omegas[i])?;
                grad_x = Some(match grad_x {
                    Some(acc) => (acc + term)?,
                    None => term,
                });
                if i > 0 {
                    let (w, _) = &self.hidden[i - 1];
                    s = s.broadcast_mul(&filters[i])?.matmul(w.as_tensor())?;
                }
            }
            fields.push(FieldDerivatives {
                f,
                grad_x: grad_x.expect("at least one layer"),
                laplacian: None,
            });
        }
        Ok(fields)
    }

    /// Every output (coarse to fine) with grad_x f and (with `laplacian`) Laplace f.
    pub fn jets(&self, x: &Tensor, laplacian: bool) -> Result<Vec<FieldDerivatives>> {
        let input = Jet::input(x, laplacian)?;
        let filter = |i: usize| -> Result<Jet> {
            input
                .linear(&self.omegas[i], Some(self.phases[i].as_tensor()))?
                .sine(1.0, 0.0)
        };
        let mut fields = Vec::with_capacity(self.outputs.len());
        let mut z = filter(0)?;
        for i in 0..self.omegas.len() {
            if i > 0 {
                let (w, b) = &self.hidden[i - 1];
                z = filter(i)?.mul(&z.linear(w.as_tensor(), Some(b.as_tensor()))?)?;
            }
            for (layer, w, b) in &self.outputs {
                if *layer == i {
                    fields.push(z.linear(w.as_tensor(), Some(b.as_tensor()))?.into_field()?);
                }
            }
        }
        Ok(fields)
    }
}
