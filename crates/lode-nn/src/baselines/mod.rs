//! The per-scene Eikonal baselines of the paper's Table I (§V-A): SIREN,
//! Fourier Features, BACON and DiGS. Each fits one network to the points of ONE scan, with no
//! learning across scenes, and is scored like LODE: f at the voxel centres, occupied where
//! `abs(f) < v_th`.
//!
//! - Inputs ([`ScanPoints`]): the scan's points in the reference normalised coordinates
//!   (`x_norm = position_in_voxels / 128 - 1`), PCA normals over 30 neighbours oriented
//!   towards the sensor by default (option: `n_z >= 0`, as the reference does for LODE).
//! - Each iteration: `on_surface` scan points drawn with replacement and `off_surface` points
//!   uniform in the grid's normalised box (redrawn every iteration); the losses of
//!   [`crate::sdf_losses`] with the reference weights 3000 / 100 / 100 / 50, Adam.
//! - DiGS: no normal term, plus `w(t) * mean(clamp(abs(Laplace f), 0.1, 50))` over the
//!   off-surface points, `w` = 100 annealed linearly to 0 between 20 % and 40 % of the
//!   iterations; the Laplacian comes from forward mode, by the fused engine on the CPU in f32
//!   and by the jets ([`jet`]) elsewhere, so that the parameter gradients are exact (candle's
//!   `backward()` detaches the gradients it makes).
//! - BACON: the same loss on every output scale, averaged; f and grad_x f of every scale from
//!   one forward and a hand-written reverse pass ([`Bacon::fields`]), not jets.
//!
//! Everything is deterministic for a seed: sampling and initialisation use ChaCha8.

mod eval;
mod jet;
mod kernels;
mod nets;

use std::fmt;
use std::str::FromStr;

use candle_core::{DType, Device, Result, Tensor, Var};
use lode_data::NormalOrient;
use lode_geom::{VoxelGrid, pca_normals};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub use eval::{BaselineEval, KeptSdf, evaluate_baseline};
pub use jet::{FieldDerivatives, Jet};
pub use nets::{Bacon, FourierNet, SineNet};

use crate::Adam;
use crate::error::{NnError, NnResult};
use crate::loss::{SdfLossValues, SdfLossWeights, sdf_losses};
use crate::optim::AdamConfig;

/// Which baseline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// SIREN (Sitzmann et al. 2020).
    #[default]
    Siren,
    /// Fourier Features (Tancik et al. 2020).
    Ff,
    /// BACON (Lindell et al. 2022).
    Bacon,
    /// DiGS (Ben-Shabat et al. 2022).
    Digs,
}

impl Method {
    /// Every method, in the paper's column order.
    pub const ALL: [Method; 4] = [Method::Siren, Method::Ff, Method::Bacon, Method::Digs];

    /// The name used in tables and chart legends.
    pub fn label(self) -> &'static str {
        match self {
            Method::Siren => "SIREN",
            Method::Ff => "Fourier Features",
            Method::Bacon => "BACON",
            Method::Digs => "DiGS",
        }
    }

    /// The name used on the command line and in files (`siren`, `ff`, `bacon`, `digs`).
    pub fn name(self) -> &'static str {
        match self {
            Method::Siren => "siren",
            Method::Ff => "ff",
            Method::Bacon => "bacon",
            Method::Digs => "digs",
        }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| format!("unknown method {s:?}: expected siren, ff, bacon or digs"))
    }
}

/// SIREN's network (also DiGS's). Defaults: the paper's 3 -> 256 x 3 -> 1, sine 30.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SirenConfig {
    /// Hidden width (256).
    pub width: usize,
    /// Hidden sine layers (3).
    pub hidden_layers: usize,
    /// Sine frequency factor omega (30).
    pub omega: f64,
}

impl Default for SirenConfig {
    fn default() -> Self {
        Self {
            width: 256,
            hidden_layers: 3,
            omega: 30.0,
        }
    }
}

/// The Fourier-feature network. Defaults: 256 Gaussian features of sigma 4 on [-1, 1], a
/// ReLU MLP 512 -> 256 x 3 -> 1.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FourierConfig {
    /// Number of Gaussian frequencies (the encoding has twice as many columns) (256).
    pub features: usize,
    /// Standard deviation of the frequencies, in cycles per normalised unit (4).
    pub sigma: f64,
    /// Hidden width (256).
    pub width: usize,
    /// Hidden ReLU layers (3).
    pub hidden_layers: usize,
}

impl Default for FourierConfig {
    fn default() -> Self {
        Self {
            features: 256,
            sigma: 4.0,
            width: 256,
            hidden_layers: 3,
        }
    }
}

/// BACON's network. Defaults: 4 filter layers of width 256, outputs after the last 3, band
/// limit 32 cycles per normalised unit (half the grid's Nyquist rate of 64).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BaconConfig {
    /// Width of every layer (256).
    pub width: usize,
    /// Number of filter layers (4).
    pub layers: usize,
    /// Outputs on the last `outputs` layers (3).
    pub outputs: usize,
    /// Band limit of the finest output, cycles per normalised unit (32).
    pub max_frequency: f64,
}

impl Default for BaconConfig {
    fn default() -> Self {
        Self {
            width: 256,
            layers: 4,
            outputs: 3,
            max_frequency: 32.0,
        }
    }
}

/// DiGS: a SIREN ([`SirenConfig`]) with the geometric initialisation, no normals, and the
/// annealed divergence term.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DigsConfig {
    /// The network.
    pub net: SirenConfig,
    /// DiGS's geometric initialisation (true) or SIREN's (false, an ablation).
    pub geometric_init: bool,
    /// Initial weight of the divergence term (100).
    pub divergence: f64,
    /// Clamp of abs(Laplace f) in the divergence term ([0.1, 50]).
    pub clamp: [f64; 2],
    /// Fractions of the iterations where the weight starts decaying and where it reaches 0
    /// ([0.2, 0.4]).
    pub anneal: [f64; 2],
}

impl Default for DigsConfig {
    fn default() -> Self {
        Self {
            net: SirenConfig::default(),
            geometric_init: true,
            divergence: 100.0,
            clamp: [0.1, 50.0],
            anneal: [0.2, 0.4],
        }
    }
}

impl DigsConfig {
    /// The divergence weight at iteration `it` of `iterations`.
    pub fn weight_at(&self, it: usize, iterations: usize) -> f64 {
        let t = it as f64 / iterations.max(1) as f64;
        let [a, b] = self.anneal;
        if t <= a {
            self.divergence
        } else if t >= b {
            0.0
        } else {
            self.divergence * (b - t) / (b - a)
        }
    }
}

/// The optimisation shared by all methods. The default budget (400 iterations of 2,048 +
/// 2,048 points) is set by time: a whole SIREN fit of one scan, prediction included, in about
/// 50 s on the 2-core development machine (release build, measured 13 Dec 2026).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FitConfig {
    /// Adam iterations.
    pub iterations: usize,
    /// Scan points per iteration (drawn with replacement).
    pub on_surface: usize,
    /// Uniform points in the grid's box per iteration.
    pub off_surface: usize,
    /// Adam learning rate (1e-4, the papers').
    pub lr: f64,
    /// Loss weights (the reference's 3000 / 100 / 100 / 50; DiGS ignores the normal weight).
    pub loss: SdfLossWeights,
    /// Neighbours of the PCA normals (30).
    pub normal_neighbours: usize,
    /// Orientation of the normals: `sensor` (default) or `positive-z`.
    pub normal_orient: NormalOrient,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            iterations: 400,
            on_surface: 2048,
            off_surface: 2048,
            lr: 1e-4,
            loss: SdfLossWeights::default(),
            normal_neighbours: 30,
            normal_orient: NormalOrient::Sensor,
        }
    }
}

/// A whole baseline configuration (the files in `configs/baselines/`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct BaselineConfig {
    /// The method.
    pub method: Method,
    /// Optimisation.
    pub fit: FitConfig,
    /// SIREN's network.
    pub siren: SirenConfig,
    /// The Fourier-feature network.
    pub ff: FourierConfig,
    /// BACON's network.
    pub bacon: BaconConfig,
    /// DiGS.
    pub digs: DigsConfig,
}

impl BaselineConfig {
    /// The defaults with `method`.
    pub fn for_method(method: Method) -> Self {
        Self {
            method,
            ..Self::default()
        }
    }

    /// Parses a TOML configuration; unknown keys are errors that name the key.
    pub fn from_toml(text: &str) -> std::result::Result<Self, toml::de::Error> {
        toml::from_str(text)
    }

    /// The configuration of `method`: the file at `path` (which must not name another
    /// method) or the built-in defaults, with `iters` overriding `fit.iterations`.
    pub fn load(method: Method, path: Option<&std::path::Path>, iters: Option<usize>) -> NnResult<Self> {
        let mut config = match path {
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|e| NnError::io(p, e))?;
                let config = Self::from_toml(&text)
                    .map_err(|e| NnError::config(p, format!("invalid baseline configuration: {e}")))?;
                let names_method = text
                    .parse::<toml::Table>()
                    .is_ok_and(|t| t.contains_key("method"));
                if names_method && config.method != method {
                    return Err(NnError::config(
                        p,
                        format!("configures method {} but --method is {method}", config.method),
                    ));
                }
                config
            }
            None => Self::for_method(method),
        };
        config.method = method;
        if let Some(n) = iters {
            config.fit.iterations = n;
        }
        if config.fit.iterations == 0 {
            return Err(NnError::Model(
                "--iters / fit.iterations must be at least 1".into(),
            ));
        }
        Ok(config)
    }
}

/// The points of one scan prepared for fitting.
#[derive(Clone, Debug)]
pub struct ScanPoints {
    /// (N, 3) points, normalised coordinates.
    pub points: Vec<[f32; 3]>,
    /// (N, 3) unit normals.
    pub normals: Vec<[f32; 3]>,
    /// Lower corner of the box of the off-surface points (normalised).
    pub lower: [f32; 3],
    /// Upper corner of that box.
    pub upper: [f32; 3],
}

/// Half the grid's x extent in voxels: one normalised unit (128 for SemanticKITTI).
fn half_extent(grid: &VoxelGrid) -> f32 {
    grid.dims[0] as f32 / 2.0
}

/// The normalised box of a grid: `[-1, 1] x [-1, 1] x [-1, dims_z / half - 1]`.
pub fn grid_box(grid: &VoxelGrid) -> ([f32; 3], [f32; 3]) {
    let h = half_extent(grid);
    let upper = grid.dims.map(|d| d as f32 / h - 1.0);
    ([-1.0; 3], upper)
}

/// The sensor (the lidar origin) in the normalised coordinates of `grid`.
pub fn sensor_position(grid: &VoxelGrid) -> [f32; 3] {
    let h = half_extent(grid);
    std::array::from_fn(|a| (-grid.origin[a] / grid.voxel_size) / h - 1.0)
}

impl ScanPoints {
    /// The centres of the occupied voxels of a volume (z fastest) on `grid`.
    pub fn from_voxels(occupied: &[bool], grid: &VoxelGrid, config: &FitConfig) -> Self {
        let h = half_extent(grid);
        let points: Vec<[f32; 3]> = occupied
            .iter()
            .enumerate()
            .filter(|(_, b)| **b)
            .map(|(k, _)| grid.unlinear(k).map(|i| (i as f32 + 0.5) / h - 1.0))
            .collect();
        Self::with_normals(points, grid, config)
    }

    /// The points (metres, lidar frame) of a raw scan that lie inside `grid`.
    pub fn from_scan(points_m: &[[f32; 3]], grid: &VoxelGrid, config: &FitConfig) -> Self {
        let h = half_extent(grid);
        let points: Vec<[f32; 3]> = points_m
            .iter()
            .filter(|p| grid.voxel_of(**p).is_some())
            .map(|p| std::array::from_fn(|a| ((p[a] - grid.origin[a]) / grid.voxel_size) / h - 1.0))
            .collect();
        Self::with_normals(points, grid, config)
    }

    /// PCA normals of normalised `points` (a uniform scaling leaves them unchanged).
    pub fn with_normals(points: Vec<[f32; 3]>, grid: &VoxelGrid, config: &FitConfig) -> Self {
        let orient = config.normal_orient.with_sensor_at(sensor_position(grid));
        let normals = pca_normals(&points, config.normal_neighbours, orient);
        let (lower, upper) = grid_box(grid);
        Self {
            points,
            normals,
            lower,
            upper,
        }
    }
}

/// A fitted (or fresh) network of one method.
#[derive(Clone, Debug)]
pub enum BaselineNet {
    /// SIREN.
    Siren(SineNet),
    /// Fourier Features.
    Ff(FourierNet),
    /// BACON.
    Bacon(Bacon),
    /// DiGS (a SIREN).
    Digs(SineNet),
}

impl BaselineNet {
    /// A freshly initialised network for `config.method`.
    pub fn new(config: &BaselineConfig, seed: u64, dtype: DType, device: &Device) -> Result<Self> {
        Ok(match config.method {
            Method::Siren => BaselineNet::Siren(SineNet::siren(&config.siren, seed, dtype, device)?),
            Method::Ff => BaselineNet::Ff(FourierNet::new(&config.ff, seed, dtype, device)?),
            Method::Bacon => BaselineNet::Bacon(Bacon::new(&config.bacon, seed, dtype, device)?),
            Method::Digs if config.digs.geometric_init => {
                BaselineNet::Digs(SineNet::digs(&config.digs.net, seed, dtype, device)?)
            }
            Method::Digs => BaselineNet::Digs(SineNet::siren(&config.digs.net, seed, dtype, device)?),
        })
    }

    /// The trainable parameters.
    pub fn vars(&self) -> Vec<Var> {
        match self {
            BaselineNet::Siren(n) | BaselineNet::Digs(n) => n.vars(),
            BaselineNet::Ff(n) => n.vars(),
            BaselineNet::Bacon(n) => n.vars(),
        }
    }

    /// Number of scalar parameters.
    pub fn num_parameters(&self) -> usize {
        self.vars().iter().map(|v| v.elem_count()).sum()
    }

    /// f (N, 1) at `x` (N, 3), no derivatives (inference).
    pub fn value(&self, x: &Tensor) -> Result<Tensor> {
        match self {
            BaselineNet::Siren(n) | BaselineNet::Digs(n) => n.value(x),
            BaselineNet::Ff(n) => n.value(x),
            BaselineNet::Bacon(n) => n.value(x),
        }
    }

    /// f (N, 1) at `x` (N, 3) outside the graph, for prediction: the MLPs by the fused
    /// forward pass ([`crate::Mlp::predict`]), BACON as [`BaselineNet::value`].
    pub fn predict(&self, x: &Tensor) -> Result<Tensor> {
        match self {
            BaselineNet::Siren(n) | BaselineNet::Digs(n) => n.predict(x),
            BaselineNet::Ff(n) => n.predict(x),
            other => Ok(other.value(x)?.detach()),
        }
    }

    /// The fields the loss looks at (one, or one per BACON output scale), with grad_x f and,
    /// with `laplacian`, Laplace f. Without a Laplacian every network uses its fast reverse
    /// pass; otherwise everything goes through jets.
    pub fn fields(&self, x: &Tensor, laplacian: bool) -> Result<Vec<FieldDerivatives>> {
        Ok(match (self, laplacian) {
            (BaselineNet::Siren(n) | BaselineNet::Digs(n), false) => vec![n.field(x)?],
            (BaselineNet::Siren(n) | BaselineNet::Digs(n), true) => vec![n.jet(x, true)?],
            (BaselineNet::Ff(n), false) => vec![n.field(x)?],
            (BaselineNet::Ff(n), true) => vec![n.jet(x, true)?],
            (BaselineNet::Bacon(n), false) => n.fields(x)?,
            (BaselineNet::Bacon(n), true) => n.jets(x, true)?,
        })
    }

    /// The fields by jets only (the reference the fast paths are tested against).
    pub fn jet_fields(&self, x: &Tensor, laplacian: bool) -> Result<Vec<FieldDerivatives>> {
        Ok(match self {
            BaselineNet::Siren(n) | BaselineNet::Digs(n) => vec![n.jet(x, laplacian)?],
            BaselineNet::Ff(n) => vec![n.jet(x, laplacian)?],
            BaselineNet::Bacon(n) => n.jets(x, laplacian)?,
        })
    }
}

/// One training batch: on-surface points first, then off-surface points.
#[derive(Clone, Debug)]
pub struct FitBatch {
    /// (N, 3) points.
    pub x: Tensor,
    /// (N, 3) normals (zero off the surface).
    pub normals: Tensor,
    /// (N,) 1 on the surface, 0 off it.
    pub on_surface: Tensor,
    /// Number of on-surface points (the first rows).
    pub on: usize,
}

impl FitBatch {
    /// Draws a batch: `config.on_surface` scan points with replacement and
    /// `config.off_surface` uniform points in the scan's box.
    pub fn draw(
        scan: &ScanPoints,
        config: &FitConfig,
        rng: &mut ChaCha8Rng,
        dtype: DType,
        device: &Device,
    ) -> Result<Self> {
        let (on, off) = (config.on_surface, config.off_surface);
        let mut x = Vec::with_capacity(3 * (on + off));
        let mut nrm = Vec::with_capacity(3 * (on + off));
        for _ in 0..on {
            let i = rng.random_range(0..scan.points.len());
            x.extend(scan.points[i]);
            nrm.extend(scan.normals[i]);
        }
        for _ in 0..off {
            for a in 0..3 {
                x.push(rng.random_range(scan.lower[a]..scan.upper[a]));
            }
            nrm.extend([0.0f32; 3]);
        }
        let mut mask = vec![1f32; on];
        mask.resize(on + off, 0.0);
        let t = |v: Vec<f32>, shape: (usize, usize)| -> Result<Tensor> {
            Tensor::from_vec(v, shape, device)?.to_dtype(dtype)
        };
        Ok(Self {
            x: t(x, (on + off, 3))?,
            normals: t(nrm, (on + off, 3))?,
            on_surface: t(mask, (on + off, 1))?.squeeze(1)?,
            on,
        })
    }
}

/// The loss of one batch, in the graph, and its parts.
#[derive(Clone, Debug)]
pub struct BaselineLoss {
    /// The weighted total to call `backward()` on.
    pub total: Tensor,
    /// The SDF terms (averaged over BACON's outputs).
    pub terms: SdfLossValues,
    /// mean(clamp(abs(Laplace f))) over the off-surface points (DiGS, while its weight > 0).
    pub divergence: Option<f64>,
}

/// The loss of `net` on `batch` for `config.method`, `divergence_weight` the DiGS weight of
/// this iteration (ignored by the other methods).
pub fn baseline_loss(
    net: &BaselineNet,
    batch: &FitBatch,
    config: &BaselineConfig,
    divergence_weight: f64,
) -> Result<BaselineLoss> {
    let weights = loss_weights(config);
    let laplacian = config.method == Method::Digs && divergence_weight > 0.0;
    let fields = net.fields(&batch.x, laplacian)?;
    fields_loss(&fields, batch, config, &weights, divergence_weight)
}

/// The SDF loss weights of `config.method` (DiGS has no normal term).
fn loss_weights(config: &BaselineConfig) -> SdfLossWeights {
    let mut weights = config.fit.loss.clone();
    if config.method == Method::Digs {
        weights.normal = 0.0;
    }
    weights
}

/// One fit iteration's parameter gradients and loss parts ([`fit_gradients`]).
#[derive(Debug)]
pub struct FitGradients {
    /// Gradients of the loss with respect to the network's parameters.
    pub grads: candle_core::backprop::GradStore,
    /// The SDF terms.
    pub terms: SdfLossValues,
    /// DiGS's divergence term, while it is on.
    pub divergence: Option<f64>,
}

/// One fit iteration's parameter gradients and loss parts: by the fused SDF step
/// ([`crate::sdf_backward`]) where the network is a SIREN and no Laplacian is needed (SIREN,
/// and DiGS once its divergence term is off), for Fourier Features
/// ([`FourierNet::sdf_step_fused`]) and for DiGS while its divergence term is on (the
/// forward-mode engine, `mlp/laplacian.rs`), by [`baseline_loss`] and one `backward()`
/// otherwise (BACON; other devices and dtypes).
pub fn fit_gradients(
    net: &BaselineNet,
    batch: &FitBatch,
    config: &BaselineConfig,
    divergence_weight: f64,
) -> Result<FitGradients> {
    if let BaselineNet::Ff(ff) = net
        && ff.mlp().dense_step_applies(&batch.x)
    {
        let r = ff.sdf_step_fused(&batch.x, &batch.normals, &batch.on_surface, &loss_weights(config))?;
        return Ok(FitGradients {
            grads: r.grads,
            terms: r.values,
            divergence: None,
        });
    }
    if let BaselineNet::Digs(s) = net
        && divergence_weight > 0.0
        && s.mlp().divergence_step_applies(&batch.x)
    {
        let r = s.mlp().sdf_divergence_step_fused(
            &batch.x,
            &batch.normals,
            &batch.on_surface,
            &loss_weights(config),
            divergence_weight,
            config.digs.clamp,
        )?;
        return Ok(FitGradients {
            grads: r.grads,
            terms: r.values,
            divergence: Some(r.divergence),
        });
    }
    let sine = match net {
        BaselineNet::Siren(s) => Some(s),
        BaselineNet::Digs(s) if divergence_weight <= 0.0 => Some(s),
        _ => None,
    };
    if let Some(s) = sine.filter(|s| s.mlp().fused_step_applies(&batch.x)) {
        let r = crate::sdf_backward(
            s.mlp(),
            None,
            &batch.x,
            &batch.normals,
            &batch.on_surface,
            &loss_weights(config),
        )?;
        return Ok(FitGradients {
            grads: r.grads,
            terms: r.values,
            divergence: None,
        });
    }
    let loss = baseline_loss(net, batch, config, divergence_weight)?;
    Ok(FitGradients {
        grads: loss.total.backward()?,
        terms: loss.terms,
        divergence: loss.divergence,
    })
}

/// The loss of [`baseline_loss`] on fields already computed (by the fast path or the jets).
fn fields_loss(
    fields: &[FieldDerivatives],
    batch: &FitBatch,
    config: &BaselineConfig,
    weights: &SdfLossWeights,
    divergence_weight: f64,
) -> Result<BaselineLoss> {
    let laplacian = config.method == Method::Digs && divergence_weight > 0.0;
    let scale = 1.0 / fields.len() as f64;
    let mut total: Option<Tensor> = None;
    let mut terms = SdfLossValues::default();
    let mut divergence = None;
    for field in fields {
        let losses = sdf_losses(
            &field.f,
            &field.grad_x,
            &batch.normals,
            &batch.on_surface,
            weights,
        )?;
        terms.add_scaled(&losses.values()?, scale);
        let mut t = (losses.total * scale)?;
        if let (true, Some(lap)) = (laplacian, &field.laplacian) {
            let n = lap.dim(0)?;
            let off = lap.narrow(0, batch.on, n - batch.on)?;
            let [lo, hi] = config.digs.clamp;
            let div = off.abs()?.clamp(lo, hi)?.mean_all()?;
            let dv = div.to_dtype(DType::F64)?.to_scalar::<f64>()?;
            divergence = Some(dv);
            terms.total += divergence_weight * dv;
            t = (t + (div * divergence_weight)?)?;
        }
        total = Some(match total {
            Some(acc) => (acc + t)?,
            None => t,
        });
    }
    Ok(BaselineLoss {
        total: total.expect("at least one field"),
        terms,
        divergence,
    })
}

/// Progress of a fit, passed to the callback after every iteration.
#[derive(Clone, Copy, Debug)]
pub struct FitProgress {
    /// Iterations done (1-based).
    pub iteration: usize,
    /// Iterations in all.
    pub iterations: usize,
    /// The loss terms of this iteration.
    pub terms: SdfLossValues,
    /// DiGS's divergence term, while it is on.
    pub divergence: Option<f64>,
}

/// Fits `config.method` to one scan, in f32 on `device`; deterministic for a `seed`.
pub fn fit_scan(
    scan: &ScanPoints,
    config: &BaselineConfig,
    seed: u64,
    device: &Device,
    mut progress: impl FnMut(&FitProgress),
) -> Result<BaselineNet> {
    if scan.points.is_empty() {
        candle_core::bail!("the scan has no points inside the grid: nothing to fit");
    }
    let dtype = DType::F32;
    let net = BaselineNet::new(config, seed, dtype, device)?;
    let mut adam = Adam::new(
        net.vars(),
        &AdamConfig {
            lr: config.fit.lr,
            ..AdamConfig::default()
        },
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(0x5EED));
    let iterations = config.fit.iterations;
    for it in 0..iterations {
        let batch = FitBatch::draw(scan, &config.fit, &mut rng, dtype, device)?;
        let FitGradients {
            grads,
            terms,
            divergence,
        } = fit_gradients(&net, &batch, config, config.digs.weight_at(it, iterations))?;
        adam.step(&grads)?;
        progress(&FitProgress {
            iteration: it + 1,
            iterations,
            terms,
            divergence,
        });
    }
    Ok(net)
}

/// Points per chunk of [`predict_grid`] in `lode fit` and `lode eval`: a (16,384, 256) f32
/// activation is 16 MiB, under the 32 MiB up to which `lode` has glibc serve blocks from its
/// heap, so the chunks reuse memory instead of faulting in fresh pages (65,536-point chunks,
/// 64 MiB each, spent a fifth of a BACON prediction in page faults; `perf`, 15 Dec 2026).
pub const PREDICT_CHUNK: usize = 16_384;

/// f at every voxel centre of `grid` (z fastest, the order of the voxel files), in
/// normalised coordinates, `chunk` points at a time (2,097,152 values for SemanticKITTI).
pub fn predict_grid(net: &BaselineNet, grid: &VoxelGrid, chunk: usize, device: &Device) -> Result<Vec<f32>> {
    let h = half_extent(grid);
    let total = grid.len();
    let chunk = chunk.max(1);
    let mut out = Vec::with_capacity(total);
    let mut start = 0;
    while start < total {
        let len = chunk.min(total - start);
        let mut x = Vec::with_capacity(3 * len);
        for k in start..start + len {
            x.extend(grid.unlinear(k).map(|i| (i as f32 + 0.5) / h - 1.0));
        }
        let xt = Tensor::from_vec(x, (len, 3), device)?;
        let f = net
            .predict(&xt)?
            .to_dtype(DType::F32)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        out.extend(f);
        start += len;
    }
    Ok(out)
}

#[cfg(test)]
mod tests;
