//! The LODE model: the discriminative U-Net produces local shape embeddings, the generative
//! MLP conditioned on the trilinearly sampled embedding predicts the SDF, trained with the
//! pruning BCE and the Eikonal losses (the paper's §III-IV, arXiv 2302.14052).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Result, Tensor};
use lode_data::TrainingSample;
use lode_sparse::CoordSet;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::NnError;
use crate::layers::Params;
use crate::loss::{SdfLossWeights, SdfLosses, sdf_backward, sdf_losses};
use crate::mlp::{InputGradMode, Mlp, MlpConfig};
use crate::sampling::{CellTable, SampleMode, SamplingPlan, embedding_jacobian_term, sample_embeddings};
use crate::semantic_a::{ExtA, ExtAConfig, nearest_class};
use crate::sparse::SparseTensor;
use crate::unet::{UNet, UNetConfig, UNetOutput, prune_loss};

/// Configuration of the whole model; the defaults are the reference's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LodeConfig {
    /// The discriminative sparse U-Net.
    pub unet: UNetConfig,
    /// The generative MLP (`embed_dim` must equal `unet.embedding_dim`).
    pub mlp: MlpConfig,
    /// Seed of the MLP initialisation.
    pub mlp_seed: u64,
    /// Trilinear (reference) or nearest sampling of the embeddings.
    pub sample_mode: SampleMode,
    /// grad_x f through the PE branch only (reference) or exact (also through e(x)).
    pub grad_mode: InputGradMode,
    /// Weights of the SDF terms.
    pub losses: SdfLossWeights,
    /// Weight of the pruning BCE (100).
    pub prune_weight: f64,
    /// Fine grid size (256 x 256 x 32).
    pub grid_dims: [usize; 3],
    /// The semantic extension (`[model.semantic]`; absent: geometry only).
    #[serde(skip_serializing_if = "SemanticConfig::is_off")]
    pub semantic: SemanticConfig,
}

/// Which semantic extension of the paper (section III-D) a model has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SemanticMode {
    /// Geometry only: the SDF.
    #[default]
    None,
    /// Extension A: a sparse segmentation U-Net, a dense SSC decoder, LODE's U-Net fed with
    /// the segmentation, and nearest-neighbour labelling of the implicit surface
    /// (`[model.semantic.a]`, [`ExtAConfig`]).
    A,
    /// Extension B: a parallel implicit label head on the SDF head's input.
    B,
}

/// `[model.semantic]`: the semantic extension and its loss (the paper's §IV-E; the reference code's `main_ssc_a.py`, `main_ssc_b.py`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SemanticConfig {
    /// `"none"`, `"a"` or `"b"`.
    pub mode: SemanticMode,
    /// Learning classes, 0 = empty included (20 for SemanticKITTI, 12 for SemanticPOSS;
    /// `lode train` checks it against the dataset's label map).
    pub classes: usize,
    /// Weight of extension B's label cross-entropy in the total loss (the public config's
    /// 100); extension A's weights are `a.seg_weight` and `a.ssc_weight`.
    pub weight: f64,
    /// Per-class weights of the cross-entropies; empty: `lode train` computes the reference's
    /// (max_c f_c / f_c)^(1/3) from the training split's voxel counts.
    pub class_weights: Vec<f64>,
    /// Extension A's networks and losses (`[model.semantic.a]`; only with `mode = "a"`,
    /// which fills in the reference's when it is absent).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub a: Option<ExtAConfig>,
}

impl Default for SemanticConfig {
    fn default() -> Self {
        Self {
            mode: SemanticMode::None,
            classes: 20,
            weight: 100.0,
            class_weights: Vec::new(),
            a: None,
        }
    }
}

impl SemanticConfig {
    /// Geometry only (not serialised then, so geometry checkpoints keep their configuration).
    pub fn is_off(&self) -> bool {
        self.mode == SemanticMode::None
    }
}

/// The reference's class weights `(max_c f_c / f_c)^(1/3)` from per-class voxel counts (a class
/// never seen gets the largest weight of the seen ones).
pub fn class_weights_from_counts(counts: &[u64]) -> Vec<f64> {
    let max = counts.iter().copied().max().unwrap_or(0) as f64;
    let w: Vec<Option<f64>> = counts
        .iter()
        .map(|&c| (c > 0).then(|| (max / c as f64).cbrt()))
        .collect();
    let top = w.iter().flatten().copied().fold(1.0f64, f64::max);
    w.into_iter().map(|x| x.unwrap_or(top)).collect()
}

impl Default for LodeConfig {
    fn default() -> Self {
        Self {
            unet: UNetConfig::default(),
            mlp: MlpConfig::default(),
            mlp_seed: 1,
            sample_mode: SampleMode::Trilinear,
            grad_mode: InputGradMode::Reference,
            losses: SdfLossWeights::default(),
            prune_weight: 100.0,
            grid_dims: [256, 256, 32],
            semantic: SemanticConfig::default(),
        }
    }
}

impl LodeConfig {
    /// Half the x extent of the grid in voxels: one normalised unit (128 on SemanticKITTI).
    pub fn half_extent(&self) -> f32 {
        self.grid_dims[0] as f32 / 2.0
    }

    /// Checks `[model.semantic]` against the rest of the model (`TrainConfig::load` and
    /// [`Lode::new`] call it); the error names the offending key.
    pub fn check_semantic(&self) -> std::result::Result<(), String> {
        let sem = &self.semantic;
        if sem.mode == SemanticMode::None {
            if sem.a.is_some() {
                return Err("[model.semantic.a] is extension A's section: it needs mode = \"a\"".into());
            }
            return Ok(());
        }
        if sem.classes < 2 {
            return Err(format!(
                "[model.semantic] classes = {}: at least 2 (empty and one class)",
                sem.classes
            ));
        }
        if !sem.class_weights.is_empty() && sem.class_weights.len() != sem.classes {
            return Err(format!(
                "[model.semantic] class_weights: {} weights for {} classes",
                sem.class_weights.len(),
                sem.classes
            ));
        }
        if sem.class_weights.iter().any(|w| !(w.is_finite() && *w >= 0.0)) {
            return Err("[model.semantic] class_weights: must be finite and >= 0".into());
        }
        if !(sem.weight.is_finite() && sem.weight >= 0.0) {
            return Err(format!(
                "[model.semantic] weight = {}: must be finite and >= 0",
                sem.weight
            ));
        }
        match sem.mode {
            SemanticMode::A => {
                // D_shape reads D_seg's class scores instead of occupancy.
                if self.unet.in_channels != sem.classes {
                    return Err(format!(
                        "[model.unet] in_channels = {}: extension A (mode = \"a\") feeds LODE's U-Net with the segmentation's {} class scores, so in_channels must be {}",
                        self.unet.in_channels, sem.classes, sem.classes
                    ));
                }
                sem.a
                    .clone()
                    .unwrap_or_default()
                    .validate(sem.classes, self.grid_dims)
            }
            _ if sem.a.is_some() => {
                Err("[model.semantic.a] is extension A's section: it needs mode = \"a\", not \"b\"".into())
            }
            _ => Ok(()),
        }
    }

    /// The coarse (embedding) grid size.
    pub fn coarse_dims(&self) -> [usize; 3] {
        let s = self.unet.embedding_scale as usize;
        self.grid_dims.map(|d| d.div_ceil(s))
    }
}

/// A training batch: several frames' samples with batch indices.
#[derive(Debug, Clone)]
pub struct LodeBatch {
    /// Input voxels `(batch, x, y, z)` at stride 1, one feature (1.0) each.
    pub input: Arc<CoordSet>,
    /// Occupied ground-truth voxels `(batch, x, y, z)`.
    pub ground_truth: CoordSet,
    /// `(N, 3)` normalised query points.
    pub points: Vec<[f32; 3]>,
    /// `(N,)` batch index of each point.
    pub batch: Vec<u32>,
    /// `(N, 3)` normals.
    pub normals: Vec<[f32; 3]>,
    /// `(N,)` on-surface flags.
    pub on_surface: Vec<bool>,
    /// `(N,)` raw ground-truth label of each point (0 off the surface).
    pub labels: Vec<u16>,
    /// `(N,)` whether each point's voxel is `.invalid`.
    pub label_invalid: Vec<bool>,
    /// `(M, 3)` extra points of the label head alone
    /// ([`lode_data::SampleConfig::label_on_surface`]), normalised.
    pub label_points: Vec<[f32; 3]>,
    /// `(M,)` batch index of each extra label point.
    pub label_batch: Vec<u32>,
    /// `(M,)` raw ground-truth label of each extra label point.
    pub label_point_labels: Vec<u16>,
    /// `(M,)` whether each extra label point's voxel is `.invalid`.
    pub label_point_invalid: Vec<bool>,
    /// `(N + M,)` learning class targets of the label head (255: ignored): the points', then
    /// the extra label points', set by [`LodeBatch::set_classes`].
    pub classes: Option<Vec<u8>>,
    /// Each frame's raw label volume and `.invalid` mask (z fastest), for extension A's
    /// targets; empty for hand-made samples without them.
    pub volumes: Vec<(Vec<u16>, Vec<bool>)>,
    /// Extension A's segmentation targets: the learning class of each input voxel's
    /// ground-truth voxel, in `input`'s row order (255: ignored or `.invalid`), set by
    /// [`LodeBatch::set_classes`] when the batch has volumes.
    pub input_classes: Option<Vec<u8>>,
    /// Extension A's SSC targets: the learning class of every voxel of every frame (frame
    /// after frame, z fastest; 255: ignored or `.invalid`), set with `input_classes`.
    pub ssc_classes: Option<Vec<u8>>,
    /// For frames drawn with a partial ground truth
    /// ([`lode_data::SampleConfig::partial_ground_truth`]), which cells hold a valid voxel,
    /// one entry per frame (`None`: all known); empty when no frame is partial.
    pub known: Vec<Option<Arc<KnownCells>>>,
}

/// The cells of one frame whose occupancy is known, at every stride of the pruning heads: a
/// stride-`s` cell is known when one of its fine voxels is valid (not `.invalid`). Cells
/// outside the grid are known (empty).
#[derive(Debug, Clone)]
pub struct KnownCells {
    dims: [usize; 3],
    /// `(stride, known cell)` for strides 1, 2, 4, ..., z fastest.
    levels: Vec<(i32, Vec<bool>)>,
}

impl KnownCells {
    /// From a frame's `.invalid` mask on a grid of `dims` voxels (z fastest), for strides up
    /// to `max_stride` (a power of two).
    pub fn from_invalid(invalid: &[bool], dims: [usize; 3], max_stride: i32) -> Self {
        assert_eq!(invalid.len(), dims[0] * dims[1] * dims[2], "a mask of the grid");
        let mut levels = vec![(1, invalid.iter().map(|&i| !i).collect::<Vec<_>>())];
        let mut s = 1;
        while s < max_stride {
            let (fine_stride, fine) = levels.last().expect("stride 1");
            let fd = dims.map(|d| d.div_ceil(*fine_stride as usize));
            let cd = fd.map(|d| d.div_ceil(2));
            let mut coarse = vec![false; cd[0] * cd[1] * cd[2]];
            for x in 0..fd[0] {
                for y in 0..fd[1] {
                    for z in 0..fd[2] {
                        if fine[(x * fd[1] + y) * fd[2] + z] {
                            coarse[((x / 2) * cd[1] + y / 2) * cd[2] + z / 2] = true;
                        }
                    }
                }
            }
            s *= 2;
            levels.push((s, coarse));
        }
        Self { dims, levels }
    }

    /// Whether the stride-`stride` cell at fine coordinates `[x, y, z]` (multiples of the
    /// stride) is known; a stride above the pyramid's counts as known.
    pub fn known(&self, xyz: [i32; 3], stride: i32) -> bool {
        let Some((_, cells)) = self.levels.iter().find(|(s, _)| *s == stride) else {
            return true;
        };
        if xyz.iter().zip(self.dims).any(|(&c, d)| c < 0 || c as usize >= d) {
            return true;
        }
        let cd = self.dims.map(|d| d.div_ceil(stride as usize));
        let [x, y, z] = xyz.map(|c| c as usize / stride as usize);
        cells[(x * cd[1] + y) * cd[2] + z]
    }
}

fn sparse_err(e: lode_sparse::SparseError) -> candle_core::Error {
    NnError::Sparse(e).into()
}

impl LodeBatch {
    /// Stacks samples, sample `b` becoming batch `b`.
    pub fn from_samples(samples: &[TrainingSample]) -> Result<Self> {
        let mut input = Vec::new();
        let mut gt = Vec::new();
        let mut out = LodeBatch {
            input: Arc::new(CoordSet::empty(1).map_err(sparse_err)?),
            ground_truth: CoordSet::empty(1).map_err(sparse_err)?,
            points: Vec::new(),
            batch: Vec::new(),
            normals: Vec::new(),
            on_surface: Vec::new(),
            labels: Vec::new(),
            label_invalid: Vec::new(),
            label_points: Vec::new(),
            label_batch: Vec::new(),
            label_point_labels: Vec::new(),
            label_point_invalid: Vec::new(),
            classes: None,
            volumes: Vec::new(),
            input_classes: None,
            ssc_classes: None,
            known: Vec::new(),
        };
        if samples.iter().any(|s| s.partial) {
            let dims = lode_geom::VoxelGrid::SEMANTIC_KITTI.dims;
            out.known = samples
                .iter()
                .map(|s| {
                    if !s.partial {
                        return Ok(None);
                    }
                    if s.volume_invalid.len() != dims.iter().product::<usize>() {
                        candle_core::bail!(
                            "a sample drawn with partial_ground_truth has no .invalid mask of the grid"
                        );
                    }
                    Ok(Some(Arc::new(KnownCells::from_invalid(
                        &s.volume_invalid,
                        dims,
                        32,
                    ))))
                })
                .collect::<Result<_>>()?;
        }
        for (b, s) in samples.iter().enumerate() {
            let bi = b as i32;
            input.extend(s.input.iter().map(|v| [bi, v[0], v[1], v[2]]));
            gt.extend(s.ground_truth.iter().map(|v| [bi, v[0], v[1], v[2]]));
            out.points.extend_from_slice(&s.points);
            out.batch.extend(std::iter::repeat_n(b as u32, s.points.len()));
            out.normals.extend_from_slice(&s.normals);
            out.on_surface.extend_from_slice(&s.on_surface);
            // A sample made without labels (hand-built) labels its points empty.
            let n = s.points.len();
            out.labels
                .extend((0..n).map(|i| s.labels.get(i).copied().unwrap_or(0)));
            out.label_invalid
                .extend((0..n).map(|i| s.label_invalid.get(i).copied().unwrap_or(false)));
            let m = s.label_points.len();
            if s.label_point_labels.len() != m || s.label_point_invalid.len() != m {
                candle_core::bail!(
                    "sample {b}: {m} label points with {} labels and {} invalid flags",
                    s.label_point_labels.len(),
                    s.label_point_invalid.len()
                );
            }
            out.label_points.extend_from_slice(&s.label_points);
            out.label_batch.extend(std::iter::repeat_n(b as u32, m));
            out.label_point_labels.extend_from_slice(&s.label_point_labels);
            out.label_point_invalid.extend_from_slice(&s.label_point_invalid);
        }
        if samples.iter().all(|s| !s.volume_labels.is_empty()) {
            out.volumes = samples
                .iter()
                .map(|s| (s.volume_labels.clone(), s.volume_invalid.clone()))
                .collect();
        }
        out.input = Arc::new(CoordSet::from_unsorted(&input, 1).map_err(sparse_err)?);
        out.ground_truth = CoordSet::from_unsorted(&gt, 1).map_err(sparse_err)?;
        Ok(out)
    }

    /// The label head's targets: each point's raw label through the dataset's completion
    /// LUT, [`lode_data::IGNORED`] where its voxel is invalid.
    ///
    /// With the frames' volumes (a sample drawn from a frame), also extension A's targets
    /// (`ssc_classes`, `input_classes`) on SemanticKITTI's 256 x 256 x 32 grid; a volume of
    /// another size is an error (see [`LodeBatch::set_classes_on`]).
    pub fn set_classes(&mut self, lut: &lode_data::CompletionLut) -> Result<()> {
        self.set_classes_on(lut, lode_geom::VoxelGrid::SEMANTIC_KITTI.dims)
    }

    /// [`LodeBatch::set_classes`] for volumes on a grid of `dims`: the label head's targets,
    /// and with volumes `ssc_classes` from every voxel and `input_classes` from the input
    /// voxels' ground truth. A volume of another size, or an input voxel outside the grid, is
    /// an error (and leaves extension A's targets unset).
    pub fn set_classes_on(&mut self, lut: &lode_data::CompletionLut, dims: [usize; 3]) -> Result<()> {
        let class = |l: u16, inv: bool| if inv { lode_data::IGNORED } else { lut.map(l) };
        self.classes = Some(
            self.labels
                .iter()
                .zip(&self.label_invalid)
                .chain(self.label_point_labels.iter().zip(&self.label_point_invalid))
                .map(|(&l, &inv)| class(l, inv))
                .collect(),
        );
        self.input_classes = None;
        self.ssc_classes = None;
        if self.volumes.is_empty() {
            return Ok(());
        }
        let per: usize = dims.iter().product();
        if let Some((l, inv)) = self
            .volumes
            .iter()
            .find(|(l, inv)| l.len() != per || inv.len() != per)
        {
            candle_core::bail!(
                "label volume of {} voxels ({} invalid flags) for a grid of {dims:?}",
                l.len(),
                inv.len()
            );
        }
        let ssc: Vec<u8> = self
            .volumes
            .iter()
            .flat_map(|(l, inv)| l.iter().zip(inv).map(|(&l, &i)| class(l, i)))
            .collect();
        let [nx, ny, nz] = dims;
        let mut input = Vec::with_capacity(self.input.len());
        for c in self.input.iter() {
            if (1..4).any(|a| c[a] < 0) || c[1] as usize >= nx || c[2] as usize >= ny || c[3] as usize >= nz {
                candle_core::bail!("input voxel {c:?} outside the grid {dims:?}");
            }
            input.push(ssc[c[0] as usize * per + (c[1] as usize * ny + c[2] as usize) * nz + c[3] as usize]);
        }
        self.input_classes = Some(input);
        self.ssc_classes = Some(ssc);
        Ok(())
    }
}

/// The loss terms of one step, still in the graph.
#[derive(Debug, Clone)]
pub struct LodeLosses {
    /// Mean pruning BCE over the heads (unweighted).
    pub prune: Tensor,
    /// The four SDF terms and their weighted sum.
    pub sdf: SdfLosses,
    /// The label head's class-weighted cross-entropy (unweighted by `semantic.weight`), for
    /// an extension-B model.
    pub label: Option<Tensor>,
    /// Extension A's segmentation cross-entropy on the input voxels (unweighted).
    pub seg: Option<Tensor>,
    /// Extension A's SSC cross-entropy on the dense grid (unweighted).
    pub ssc: Option<Tensor>,
    /// `prune_weight * prune + sdf.total (+ semantic.weight * label, or seg_weight * seg +
    /// ssc_weight * ssc)`: call `backward()` on this.
    pub total: Tensor,
}

/// Which part of the model a training step trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrainStage {
    /// Everything, with every loss.
    Full,
    /// Extension A's first stage (`a.pretrain_steps`): `D_seg` and `D_ssc` with their two
    /// losses only; LODE is not run (its parameters get no gradient).
    SscPretrain,
}

/// Where inference queries the MLP.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QueryRegion {
    /// Every sample of the lattice, as the reference does (2,097,152 at resolution 1).
    FullGrid,
    /// Exactly the full grid's values, faster: the MLP with sampled embeddings only at samples
    /// whose trilinear blend reads a kept embedding; everywhere else e(x) = 0 and f is the
    /// model's background field `f([0, PE(x)])`, which does not depend on the scene and is
    /// computed once per model and resolution ([`Lode::background_field`]).
    Support,
    /// Only samples inside fine voxels within Chebyshev distance `radius` of a voxel that the
    /// last pruning head kept; the others are set to [`OUTSIDE_BAND`].
    Band {
        /// Dilation of the kept voxels, in fine voxels.
        radius: usize,
    },
}

impl QueryRegion {
    /// The default of `lode complete` and `lode eval`: a band of
    /// [`QueryRegion::DEFAULT_BAND_RADIUS`] voxels.
    pub const DEFAULT: QueryRegion = QueryRegion::Band {
        radius: Self::DEFAULT_BAND_RADIUS,
    };
    /// The band radius measured to give the full grid's prediction (docs/RESULTS.md).
    pub const DEFAULT_BAND_RADIUS: usize = 2;
}

/// The SDF value given to lattice samples outside the band: one normalised unit (25.6 m on
/// SemanticKITTI), farther from a surface than any occupancy threshold.
pub const OUTSIDE_BAND: f32 = 1.0;

/// The LODE model.
pub struct Lode {
    config: LodeConfig,
    unet: UNet,
    mlp: Mlp,
    /// Extension B's label head.
    label_head: Option<Mlp>,
    /// Extension A's segmentation and SSC networks.
    ext_a: Option<ExtA>,
    /// The label cross-entropy's class weights `(classes,)`.
    class_weights: Mutex<Option<Tensor>>,
    /// Extension B's per-class label biases, added to the label head's logits before the
    /// argmax ([`crate::calibrate`]); `None`: the reference's plain argmax.
    label_bias: Option<Vec<f32>>,
    /// Extension B's per-class v_th scales in (0, 1] ([`crate::LabelRule`]); `None`: v_th alone.
    label_scale: Option<Vec<f32>>,
    params: Params,
    device: Device,
    /// [`Lode::background_field`] per resolution.
    background: Mutex<HashMap<usize, Arc<Vec<f32>>>>,
}

impl std::fmt::Debug for Lode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Lode")
            .field("parameters", &self.params.count())
            .finish()
    }
}

/// Class-weighted cross-entropy of `logits` `(N, C)` against `targets` (255 ignored), with
/// PyTorch's weighted mean: `sum_i w[t_i] nll_i / sum_i w[t_i]` over the kept points (0 when
/// none is kept).
pub fn weighted_cross_entropy(logits: &Tensor, targets: &[u8], weights: Option<&Tensor>) -> Result<Tensor> {
    let (n, c) = logits.dims2()?;
    if targets.len() != n {
        candle_core::bail!("{} targets for {n} logits", targets.len());
    }
    if let Some(&bad) = targets
        .iter()
        .find(|&&t| t != lode_data::IGNORED && t as usize >= c)
    {
        candle_core::bail!("class target {bad} for {c} classes");
    }
    let device = logits.device();
    let keep: Vec<f32> = targets
        .iter()
        .map(|&t| if t == lode_data::IGNORED { 0.0 } else { 1.0 })
        .collect();
    let idx: Vec<u32> = targets
        .iter()
        .map(|&t| if t == lode_data::IGNORED { 0 } else { t as u32 })
        .collect();
    let idx = Tensor::from_vec(idx, (n, 1), device)?;
    let keep = Tensor::from_vec(keep, (n, 1), device)?.to_dtype(logits.dtype())?;
    let w = match weights {
        Some(w) => w
            .to_dtype(logits.dtype())?
            .reshape((c, 1))?
            .index_select(&idx.flatten_all()?, 0)?,
        None => Tensor::ones((n, 1), logits.dtype(), device)?,
    };
    let w = (w * &keep)?;
    let logp = candle_nn::ops::log_softmax(logits, 1)?;
    let nll = logp.gather(&idx, 1)?.neg()?;
    let den = w.sum_all()?;
    let num = (nll * &w)?.sum_all()?;
    if den.to_dtype(DType::F64)?.to_scalar::<f64>()? == 0.0 {
        return Tensor::zeros((), logits.dtype(), device);
    }
    num / den
}

fn flat3(v: &[[f32; 3]], device: &Device) -> Result<Tensor> {
    Tensor::from_vec(
        v.iter().flatten().copied().collect::<Vec<_>>(),
        (v.len(), 3),
        device,
    )
}

impl Lode {
    /// Builds the model.
    pub fn new(mut config: LodeConfig, device: &Device) -> Result<Self> {
        if config.mlp.embed_dim != config.unet.embedding_dim {
            candle_core::bail!(
                "LodeConfig: mlp.embed_dim ({}) must equal unet.embedding_dim ({})",
                config.mlp.embed_dim,
                config.unet.embedding_dim
            );
        }
        config.check_semantic().map_err(NnError::Model)?;
        if config.semantic.mode == SemanticMode::A {
            // Absent: the reference's networks (and the same configuration JSON either way).
            config.semantic.a.get_or_insert_with(ExtAConfig::default);
        }
        let unet = UNet::new(config.unet.clone(), device)?;
        let mlp = Mlp::new(config.mlp.clone(), config.mlp_seed, DType::F32, device)?;
        let sem = &config.semantic;
        let label_head = match sem.mode {
            SemanticMode::None | SemanticMode::A => None,
            SemanticMode::B => Some(Mlp::with_outputs(
                config.mlp.clone(),
                config.mlp_seed.wrapping_add(1),
                "label",
                sem.classes,
                DType::F32,
                device,
            )?),
        };
        let mut params = Params::new();
        params.extend(unet.params());
        for (name, v) in mlp.named_vars() {
            params.add(name, v);
        }
        if let Some(h) = &label_head {
            for (name, v) in h.named_vars() {
                params.add(name, v);
            }
        }
        let ext_a = match &sem.a {
            Some(a) => Some(ExtA::new(
                a.clone(),
                sem.classes,
                config.grid_dims,
                &mut params,
                device,
            )?),
            None => None,
        };
        let class_weights = if sem.class_weights.is_empty() {
            None
        } else {
            Some(Tensor::from_vec(
                sem.class_weights.iter().map(|&w| w as f32).collect::<Vec<_>>(),
                sem.classes,
                device,
            )?)
        };
        Ok(Self {
            config,
            unet,
            mlp,
            label_head,
            ext_a,
            class_weights: Mutex::new(class_weights),
            label_bias: None,
            label_scale: None,
            params,
            device: device.clone(),
            background: Mutex::new(HashMap::new()),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &LodeConfig {
        &self.config
    }

    /// Every parameter and buffer, U-Net first, in a deterministic order.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The configuration as JSON (embedded in checkpoints).
    pub fn config_json(&self) -> String {
        serde_json::to_string(&self.config).expect("LodeConfig serialises")
    }

    /// The discriminative part.
    pub fn unet(&self) -> &UNet {
        &self.unet
    }

    /// The generative part.
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// Extension B's label head, for a semantic model.
    pub fn label_head(&self) -> Option<&Mlp> {
        self.label_head.as_ref()
    }

    /// Whether the model predicts classes (extension A or B).
    pub fn is_semantic(&self) -> bool {
        self.label_head.is_some() || self.ext_a.is_some()
    }

    /// Extension B's per-class label biases (`None`: the reference's argmax).
    pub fn label_bias(&self) -> Option<&[f32]> {
        self.label_bias.as_deref()
    }

    /// Sets extension B's per-class label biases, one per class (`None`: the reference's
    /// plain argmax). An error for a model without a label head, or a wrong count.
    pub fn set_label_bias(&mut self, bias: Option<Vec<f32>>) -> Result<()> {
        if let Some(b) = &bias {
            self.check_per_class("label biases", b)?;
            if b.iter().any(|x| !x.is_finite()) {
                candle_core::bail!("label biases must be finite");
            }
        }
        self.label_bias = bias;
        Ok(())
    }

    /// What [`Self::set_label_bias`] and [`Self::set_label_scale`] both ask of their
    /// per-class numbers (`what`, e.g. "label biases"): a label head, and one per class.
    fn check_per_class(&self, what: &str, values: &[f32]) -> Result<()> {
        if self.label_head.is_none() {
            candle_core::bail!("{what} apply to extension B's label head; the model has none");
        }
        if values.len() != self.config.semantic.classes {
            candle_core::bail!(
                "{} {what} for {} classes",
                values.len(),
                self.config.semantic.classes
            );
        }
        Ok(())
    }

    /// Extension B's per-class v_th scales (`None`: every class kept at v_th).
    pub fn label_scale(&self) -> Option<&[f32]> {
        self.label_scale.as_deref()
    }

    /// Sets extension B's per-class v_th scales, one per class, each in (0, 1], class 0's 1
    /// (`None`: v_th alone). An error for a model without a label head, or a wrong count.
    pub fn set_label_scale(&mut self, scale: Option<Vec<f32>>) -> Result<()> {
        if let Some(s) = &scale {
            self.check_per_class("label scales", s)?;
            if s.iter().any(|&x| !(x > 0.0 && x <= 1.0)) || s[0] != 1.0 {
                candle_core::bail!("label scales must lie in (0, 1], class 0's at 1");
            }
        }
        self.label_scale = scale;
        Ok(())
    }

    /// Applies the per-class v_th scales to a field whose voxels carry `classes` (z fastest,
    /// as [`crate::volume_classes`] gives them): each voxel of class `c` gets `f / s_c`, so
    /// that `abs(f / s_c) < v_th`, the test every threshold sweep, prediction volume and mesh
    /// makes, keeps it exactly where `abs(f) < s_c v_th`. Nothing without scales.
    ///
    /// # Panics
    /// If `classes` is not as long as `sdf`, or holds a class the model lacks.
    pub fn apply_label_scale(&self, sdf: &mut [f32], classes: &[u8]) {
        let Some(scale) = &self.label_scale else {
            return;
        };
        assert_eq!(sdf.len(), classes.len(), "one class per SDF value");
        for (f, &c) in sdf.iter_mut().zip(classes) {
            let s = scale[c as usize];
            if s < 1.0 {
                *f /= s;
            }
        }
    }

    /// Extension A's first-stage length (`a.pretrain_steps`; 0 for other models).
    pub fn ssc_pretrain_steps(&self) -> usize {
        self.ext_a.as_ref().map_or(0, |a| a.config.pretrain_steps)
    }

    /// Checks that a semantic model's classes are those of a dataset's label map (a geometry
    /// model fits every map).
    pub fn check_classes(&self, map: &lode_data::LabelMap) -> Result<()> {
        let n = self.config.semantic.classes;
        if self.is_semantic() && n != map.num_classes() {
            candle_core::bail!(
                "the model predicts {n} classes, the {} label map {}",
                map.name,
                map.num_classes()
            );
        }
        Ok(())
    }

    /// Sets the class weights of the label cross-entropy (`lode train` computes them from the
    /// training split when the configuration gives none); uniform until set.
    pub fn set_class_weights(&self, weights: &[f64]) -> Result<()> {
        if weights.len() != self.config.semantic.classes {
            candle_core::bail!(
                "{} class weights for {} classes",
                weights.len(),
                self.config.semantic.classes
            );
        }
        let t = Tensor::from_vec(
            weights.iter().map(|&w| w as f32).collect::<Vec<_>>(),
            weights.len(),
            &self.device,
        )?;
        *self.class_weights.lock().expect("class weights lock") = Some(t);
        Ok(())
    }

    fn input_tensor(&self, input: &Arc<CoordSet>) -> Result<SparseTensor> {
        SparseTensor::new(
            input.clone(),
            Tensor::ones((input.len(), 1), DType::F32, &self.device)?,
        )
    }

    fn plan(&self, out: &UNetOutput, points: &[[f32; 3]], batch: &[u32]) -> Result<Arc<SamplingPlan>> {
        Ok(Arc::new(SamplingPlan::new(
            &out.embedding.coords,
            self.config.coarse_dims(),
            self.config.half_extent(),
            points,
            batch,
            self.config.sample_mode,
        )?))
    }

    /// The cell table of `out`'s embeddings for queries of batches below `batches`.
    fn cell_table(&self, out: &UNetOutput, batches: usize) -> Result<CellTable> {
        CellTable::new(
            &out.embedding.coords,
            self.config.coarse_dims(),
            self.config.half_extent(),
            batches,
            self.config.sample_mode,
        )
    }

    /// The training losses of a batch (`train`: batch norm in training mode and teacher
    /// forcing).
    pub fn losses(&self, batch: &LodeBatch, train: bool) -> Result<LodeLosses> {
        self.losses_stage(batch, train, TrainStage::Full)
    }

    /// The stage a training step `step` (0-based) is in: extension A's first
    /// `a.pretrain_steps` steps train `D_seg` and `D_ssc` alone.
    pub fn stage_at(&self, step: usize) -> TrainStage {
        if step < self.ssc_pretrain_steps() {
            TrainStage::SscPretrain
        } else {
            TrainStage::Full
        }
    }

    /// Extension A's two cross-entropies (unweighted) and `D_seg`'s output.
    fn ext_a_losses(
        &self,
        a: &ExtA,
        batch: &LodeBatch,
        train: bool,
    ) -> Result<(SparseTensor, Tensor, Tensor)> {
        let (Some(input_classes), Some(ssc_classes)) = (&batch.input_classes, &batch.ssc_classes) else {
            candle_core::bail!(
                "an extension-A model's batch needs segmentation and SSC targets: samples drawn from frames (with their label volumes) and LodeBatch::set_classes"
            );
        };
        let batches = batch.volumes.len();
        let per: usize = self.config.grid_dims.iter().product();
        if ssc_classes.len() != batches * per {
            candle_core::bail!(
                "{} SSC targets for {batches} frames of grid_dims {:?}",
                ssc_classes.len(),
                self.config.grid_dims
            );
        }
        let weights = self.class_weights.lock().expect("class weights lock").clone();
        let seg = a.segment(&batch.input, train)?;
        let seg_ce = weighted_cross_entropy(&seg.features, input_classes, weights.as_ref())?;
        let ssc_logits = a.ssc.forward(&seg, batches, train)?;
        let ssc_ce = weighted_cross_entropy(&ssc_logits, ssc_classes, weights.as_ref())?;
        Ok((seg, seg_ce, ssc_ce))
    }

    /// The training losses of a batch in a training stage ([`Lode::stage_at`]).
    pub fn losses_stage(&self, batch: &LodeBatch, train: bool, stage: TrainStage) -> Result<LodeLosses> {
        Ok(self.losses_with(batch, train, stage, false)?.0)
    }

    /// The losses of a training step in `stage` and the gradients of their total with respect
    /// to every parameter: what `lode train` runs. Where the MLP allows it (reference-mode
    /// grad_x f, a SIREN in f32 on the CPU) its SDF losses and gradients come from the fused
    /// step ([`crate::sdf_backward`]) and enter the graph through the embedding's gradient
    /// alone; the gradients equal those of `losses_stage(..).total.backward()` to rounding
    /// (tested), but the returned `sdf` terms are then constants, outside the graph, and
    /// `total` has the right value but carries only the encoder's share of the gradient.
    pub fn step_gradients(
        &self,
        batch: &LodeBatch,
        stage: TrainStage,
    ) -> Result<(LodeLosses, candle_core::backprop::GradStore)> {
        let (losses, mlp_grads) = self.losses_with(batch, true, stage, true)?;
        let mut grads = losses.total.backward()?;
        if let Some(extra) = mlp_grads {
            for v in self.mlp.vars() {
                let Some(g) = extra.get(v.as_tensor()) else {
                    continue;
                };
                let sum = match grads.get(v.as_tensor()) {
                    Some(old) => old.add(g)?,
                    None => g.clone(),
                };
                grads.insert(v.as_tensor(), sum);
            }
        }
        Ok((losses, grads))
    }

    /// [`Lode::losses_stage`], with the fused SDF step where `fused` and the MLP allow it; then
    /// also the MLP's gradients, which the returned graph does not carry.
    fn losses_with(
        &self,
        batch: &LodeBatch,
        train: bool,
        stage: TrainStage,
        fused: bool,
    ) -> Result<(LodeLosses, Option<candle_core::backprop::GradStore>)> {
        let mut a_terms = None;
        if let Some(a) = &self.ext_a {
            let (seg, seg_ce, ssc_ce) = self.ext_a_losses(a, batch, train)?;
            let weighted = ((&seg_ce * a.config.seg_weight)? + (&ssc_ce * a.config.ssc_weight)?)?;
            if stage == TrainStage::SscPretrain {
                let zero = Tensor::zeros((), DType::F32, &self.device)?;
                return Ok((
                    LodeLosses {
                        prune: zero.clone(),
                        sdf: SdfLosses {
                            sdf: zero.clone(),
                            inter: zero.clone(),
                            normal: zero.clone(),
                            eikonal: zero.clone(),
                            total: zero,
                        },
                        label: None,
                        seg: Some(seg_ce),
                        ssc: Some(ssc_ce),
                        total: weighted,
                    },
                    None,
                ));
            }
            a_terms = Some((seg, seg_ce, ssc_ce, weighted));
        }
        let x = match &a_terms {
            // D_shape reads the segmentation's class scores.
            Some((seg, ..)) => seg.clone(),
            None => self.input_tensor(&batch.input)?,
        };
        let out = if batch.known.iter().any(Option::is_some) {
            let known = |c: lode_sparse::Coord, s: i32| match batch.known.get(c[0] as usize) {
                Some(Some(k)) => k.known([c[1], c[2], c[3]], s),
                _ => true,
            };
            self.unet
                .forward_known(&x, Some(&batch.ground_truth), Some(&known), train)?
        } else {
            self.unet.forward(&x, Some(&batch.ground_truth), train)?
        };
        // A configuration without pruning heads (an ablation) has no pruning loss.
        let prune = if out.prune.is_empty() {
            Tensor::zeros((), DType::F32, &self.device)?
        } else {
            prune_loss(&out.prune)?
        };
        let plan = self.plan(&out, &batch.points, &batch.batch)?;
        let emb = &out.embedding.features;
        let e = sample_embeddings(emb, &plan)?;
        // The reference detaches the sampling coordinates: x only enters through PE.
        let xs = flat3(&batch.points, &self.device)?;
        let n = batch.points.len();
        let normals = flat3(&batch.normals, &self.device)?;
        let on = Tensor::from_vec(
            batch
                .on_surface
                .iter()
                .map(|&b| b as u8 as f32)
                .collect::<Vec<_>>(),
            (n, 1),
            &self.device,
        )?;
        let fused =
            fused && self.config.grad_mode == InputGradMode::Reference && self.mlp.fused_step_applies(&xs);
        let (sdf, sdf_in_graph, mlp_grads) = if fused {
            let r = sdf_backward(&self.mlp, Some(&e), &xs, &normals, &on, &self.config.losses)?;
            let constant = |v: f64| Tensor::new(v as f32, &self.device);
            let sdf = SdfLosses {
                sdf: constant(r.values.sdf)?,
                inter: constant(r.values.inter)?,
                normal: constant(r.values.normal)?,
                eikonal: constant(r.values.eikonal)?,
                total: constant(r.values.total)?,
            };
            // `s - s.detach()` is zero with the gradient dL/de with respect to e: the graph
            // carries the SDF total's value and its gradient into the encoder.
            let in_graph = match &r.d_loss_d_e {
                Some(de) => {
                    let s = (&e * de)?.sum_all()?;
                    ((&s - s.detach())? + &sdf.total)?
                }
                None => sdf.total.clone(),
            };
            (sdf, in_graph, Some(r.grads))
        } else {
            let sdf_out = self
                .mlp
                .forward_with_input_grad(Some(&e), &xs, self.config.grad_mode)?;
            let grad = match (&sdf_out.df_de, self.config.grad_mode) {
                (Some(df_de), InputGradMode::Exact) => {
                    sdf_out.add_to_grad_x(&embedding_jacobian_term(emb, df_de, &plan)?)?
                }
                _ => sdf_out.grad_x.clone(),
            };
            let sdf = sdf_losses(&sdf_out.f, &grad, &normals, &on, &self.config.losses)?;
            let in_graph = sdf.total.clone();
            (sdf, in_graph, None)
        };
        let mut total = ((&prune * self.config.prune_weight)? + &sdf_in_graph)?;
        let (mut seg_ce, mut ssc_ce) = (None, None);
        if let Some((_, seg, ssc, weighted)) = a_terms {
            total = (total + weighted)?;
            (seg_ce, ssc_ce) = (Some(seg), Some(ssc));
        }
        let label = match &self.label_head {
            None => None,
            Some(head) => {
                let Some(classes) = &batch.classes else {
                    candle_core::bail!(
                        "a semantic model's batch needs class targets (LodeBatch::set_classes)"
                    );
                };
                let mut input = self.mlp.input(Some(&e), &xs)?;
                if !batch.label_points.is_empty() {
                    // The extra label points: their own embeddings, the same input layout.
                    let plan = self.plan(&out, &batch.label_points, &batch.label_batch)?;
                    let e = sample_embeddings(emb, &plan)?;
                    let xs = flat3(&batch.label_points, &self.device)?;
                    input = Tensor::cat(&[&input, &self.mlp.input(Some(&e), &xs)?], 0)?;
                }
                let logits = head.forward(&input)?;
                let weights = self.class_weights.lock().expect("class weights lock").clone();
                let ce = weighted_cross_entropy(&logits, classes, weights.as_ref())?;
                total = (total + (&ce * self.config.semantic.weight)?)?;
                Some(ce)
            }
        };
        Ok((
            LodeLosses {
                prune,
                sdf,
                label,
                seg: seg_ce,
                ssc: ssc_ce,
                total,
            },
            mlp_grads,
        ))
    }

    /// The label head's class (argmax of its logits, plus the label biases when the model
    /// has them: [`Lode::set_label_bias`]) at normalised `points` of batches `batch`, for
    /// inference; `None` for a model without a label head.
    pub fn classes(
        &self,
        encoded: &UNetOutput,
        points: &[[f32; 3]],
        batch: &[u32],
        chunk: usize,
    ) -> Result<Option<Vec<u8>>> {
        let Some(head) = &self.label_head else {
            return Ok(None);
        };
        if let Some(bias) = &self.label_bias {
            let logits = self.label_logits(encoded, points, batch, chunk)?;
            return Ok(logits.map(|l| {
                l.chunks_exact(bias.len())
                    .map(|row| crate::calibrate::biased_argmax(row, bias))
                    .collect()
            }));
        }
        let mut out = Vec::with_capacity(points.len());
        self.for_mlp_inputs(encoded, points, batch, chunk, |input| {
            let arg = head.predict(input)?.argmax(1)?;
            out.extend(arg.to_vec1::<u32>()?.into_iter().map(|c| c as u8));
            Ok(())
        })?;
        Ok(Some(out))
    }

    /// The label head's logits (row-major `(points, classes)`, no bias) at normalised
    /// `points` of batches `batch`; `None` for a model without a label head.
    pub fn label_logits(
        &self,
        encoded: &UNetOutput,
        points: &[[f32; 3]],
        batch: &[u32],
        chunk: usize,
    ) -> Result<Option<Vec<f32>>> {
        let Some(head) = &self.label_head else {
            return Ok(None);
        };
        let mut out = Vec::with_capacity(points.len() * self.config.semantic.classes);
        self.for_mlp_inputs(encoded, points, batch, chunk, |input| {
            out.extend(head.predict(input)?.flatten_all()?.to_vec1::<f32>()?);
            Ok(())
        })?;
        Ok(Some(out))
    }

    /// The normalised centres of fine voxels `voxels` (linear indices, z fastest).
    fn voxel_centres(&self, voxels: &[u32]) -> Vec<[f32; 3]> {
        let d = self.config.grid_dims;
        let h = self.config.half_extent();
        voxels
            .iter()
            .map(|&k| {
                let k = k as usize;
                let v = [k / (d[1] * d[2]), (k / d[2]) % d[1], k % d[2]];
                v.map(|i| lode_data::normalise_index(i as f32, h))
            })
            .collect()
    }

    /// [`Lode::label_logits`] at the centres of fine voxels `voxels` (linear indices, z
    /// fastest) of one encoded frame.
    pub fn label_logits_at_voxels(&self, encoded: &UNetOutput, voxels: &[u32]) -> Result<Option<Vec<f32>>> {
        let points = self.voxel_centres(voxels);
        let batch = vec![0u32; points.len()];
        self.label_logits(encoded, &points, &batch, 65_536)
    }

    /// The class of fine voxels `voxels` (linear indices, z fastest) of one encoded frame:
    /// extension B's label head at their centres, or extension A's nearest non-empty voxel
    /// of the SSC ([`nearest_class`]); `None` for a geometry-only model.
    pub fn classes_at_voxels(&self, encoded: &UNetOutput, voxels: &[u32]) -> Result<Option<Vec<u8>>> {
        let d = self.config.grid_dims;
        if self.ext_a.is_some() {
            let Some(ssc) = &encoded.ssc else {
                candle_core::bail!("an extension-A model's classes need Lode::encode's SSC");
            };
            let per: usize = d.iter().product();
            return Ok(Some(nearest_class(&ssc[..per.min(ssc.len())], d, voxels)));
        }
        let points = self.voxel_centres(voxels);
        let batch = vec![0u32; points.len()];
        self.classes(encoded, &points, &batch, 65_536)
    }

    /// Runs the discriminative model on one or more frames' input voxels (evaluation mode);
    /// for extension A also `D_seg` (whose scores `D_shape` reads) and `D_ssc`, whose
    /// argmax of every fine voxel is kept in the output's `ssc`.
    pub fn encode(&self, input: &Arc<CoordSet>) -> Result<UNetOutput> {
        let Some(a) = &self.ext_a else {
            let x = self.input_tensor(input)?;
            return self.unet.forward(&x, None, false);
        };
        let seg = a.segment(input, false)?;
        let batches = input.iter().map(|c| c[0] as usize + 1).max().unwrap_or(1);
        let ssc = a.ssc.forward(&seg, batches, false)?.detach().argmax(1)?;
        let ssc: Vec<u8> = ssc.to_vec1::<u32>()?.into_iter().map(|c| c as u8).collect();
        let seg = seg.with_features(seg.features.detach())?;
        let mut out = self.unet.forward(&seg, None, false)?;
        out.ssc = Some(Arc::new(ssc));
        Ok(out)
    }

    /// Extension A's SSC class logits of every fine voxel, `(B X Y Z, classes)`, and
    /// `D_seg`'s logits on the input voxels (evaluation mode); `None` for other models.
    pub fn ssc_logits(&self, input: &Arc<CoordSet>) -> Result<Option<(SparseTensor, Tensor)>> {
        let Some(a) = &self.ext_a else {
            return Ok(None);
        };
        let seg = a.segment(input, false)?;
        let batches = input.iter().map(|c| c[0] as usize + 1).max().unwrap_or(1);
        let ssc = a.ssc.forward(&seg, batches, false)?;
        Ok(Some((seg, ssc)))
    }

    /// SDF values at normalised `points` of batches `batch`, for inference: no graph kept,
    /// chunks of `chunk` points.
    pub fn sdf(
        &self,
        encoded: &UNetOutput,
        points: &[[f32; 3]],
        batch: &[u32],
        chunk: usize,
    ) -> Result<Vec<f32>> {
        let mut out = Vec::with_capacity(points.len());
        self.for_mlp_inputs(encoded, points, batch, chunk, |input| {
            let f = self.mlp.predict(input)?;
            out.extend(f.flatten_all()?.to_vec1::<f32>()?);
            Ok(())
        })?;
        Ok(out)
    }

    /// Calls `f` with the MLP input `[e(x), PE(x)]` of every chunk of `chunk` points (in
    /// order), the embeddings sampled from `encoded` without gradient.
    fn for_mlp_inputs(
        &self,
        encoded: &UNetOutput,
        points: &[[f32; 3]],
        batch: &[u32],
        chunk: usize,
        mut f: impl FnMut(&Tensor) -> Result<()>,
    ) -> Result<()> {
        let emb = encoded.embedding.features.detach();
        let batches = batch.iter().map(|&b| b as usize + 1).max().unwrap_or(0);
        let table = self.cell_table(encoded, batches)?;
        for (p, b) in points.chunks(chunk.max(1)).zip(batch.chunks(chunk.max(1))) {
            let plan = Arc::new(SamplingPlan::with_table(&table, p, b)?);
            let e = sample_embeddings(&emb, &plan)?;
            let xs = flat3(p, &self.device)?;
            f(&self.mlp.input(Some(&e), &xs)?)?;
        }
        Ok(())
    }

    /// Completes one frame: the SDF at every voxel centre of the fine grid (z fastest, the
    /// SemanticKITTI order), for thresholding `abs(f) < v_th`.
    pub fn sdf_at_voxel_centres(&self, input: &Arc<CoordSet>) -> Result<Vec<f32>> {
        let encoded = self.encode(input)?;
        self.sdf_on_lattice(&encoded, 1)
    }

    /// The fine voxels (linear indices, z fastest, ascending) within Chebyshev distance
    /// `radius` of a voxel the last pruning kept (`encoded.completed`, batch 0).
    pub fn band_voxels(&self, encoded: &UNetOutput, radius: usize) -> Vec<u32> {
        let [nx, ny, nz] = self.config.grid_dims;
        let mut mask = vec![false; nx * ny * nz];
        let r = radius as i64;
        let clamp = |v: i64, n: usize| (v.max(0) as usize, (v + 1).min(n as i64).max(0) as usize);
        for c in encoded.completed.iter().filter(|c| c[0] == 0) {
            let (x, y, z) = (c[1] as i64, c[2] as i64, c[3] as i64);
            let (x0, x1) = (clamp(x - r, nx).0, clamp(x + r, nx).1);
            let (y0, y1) = (clamp(y - r, ny).0, clamp(y + r, ny).1);
            let (z0, z1) = (clamp(z - r, nz).0, clamp(z + r, nz).1);
            for i in x0..x1 {
                for j in y0..y1 {
                    mask[(i * ny + j) * nz + z0..(i * ny + j) * nz + z1].fill(true);
                }
            }
        }
        mask.iter()
            .enumerate()
            .filter(|&(_, &m)| m)
            .map(|(k, _)| k as u32)
            .collect()
    }

    /// The SDF on the lattice of `resolution` samples per voxel edge like
    /// [`Lode::sdf_on_lattice`], the MLP queried only where `region` says: samples outside
    /// the band get [`OUTSIDE_BAND`], farther from the surface than every threshold.
    pub fn sdf_on_lattice_in(
        &self,
        encoded: &UNetOutput,
        resolution: usize,
        region: QueryRegion,
    ) -> Result<Vec<f32>> {
        let radius = match region {
            QueryRegion::FullGrid => return self.sdf_on_lattice(encoded, resolution),
            QueryRegion::Support => return self.sdf_on_lattice_support(encoded, resolution),
            QueryRegion::Band { radius } => radius,
        };
        let r = resolution.max(1);
        let [gx, gy, gz] = self.config.grid_dims;
        let [ny, nz] = [gy * r, gz * r];
        let coord = |i: usize| self.lattice_coord(i, r);
        // Lattice samples in band voxels, in lattice order.
        let band = self.band_voxels(encoded, radius);
        let mut idx: Vec<usize> = Vec::with_capacity(band.len() * r * r * r);
        let mut pts: Vec<[f32; 3]> = Vec::with_capacity(band.len() * r * r * r);
        for &k in &band {
            let k = k as usize;
            let (vx, vy, vz) = (k / (gy * gz), (k / gz) % gy, k % gz);
            for a in 0..r {
                for b in 0..r {
                    for c in 0..r {
                        let (i, j, l) = (vx * r + a, vy * r + b, vz * r + c);
                        idx.push((i * ny + j) * nz + l);
                        pts.push([coord(i), coord(j), coord(l)]);
                    }
                }
            }
        }
        let mut out = vec![OUTSIDE_BAND; gx * r * ny * nz];
        let batch = vec![0u32; pts.len().min(65_536)];
        for (p, ix) in pts.chunks(65_536).zip(idx.chunks(65_536)) {
            let f = self.sdf(encoded, p, &batch[..p.len()], 65_536)?;
            for (&i, v) in ix.iter().zip(f) {
                out[i] = v;
            }
        }
        Ok(out)
    }

    /// The normalised coordinate of lattice index `i` at `resolution` `r` (fine voxel position
    /// `(i + 0.5) / r - 0.5`).
    fn lattice_coord(&self, i: usize, r: usize) -> f32 {
        lode_data::normalise_index((i as f32 + 0.5) / r as f32 - 0.5, self.config.half_extent())
    }

    /// The lattice positions of x-plane `x` at `resolution` (z fastest).
    fn lattice_plane(&self, x: usize, resolution: usize) -> Vec<[f32; 3]> {
        let r = resolution.max(1);
        let [_, ny, nz] = self.config.grid_dims.map(|d| d * r);
        let coord = |i: usize| self.lattice_coord(i, r);
        let mut pts = Vec::with_capacity(ny * nz);
        for y in 0..ny {
            for z in 0..nz {
                pts.push([coord(x), coord(y), coord(z)]);
            }
        }
        pts
    }

    /// The background field `f([0, PE(x)])` on the lattice of `resolution`: what the model
    /// predicts where no embedding is read. It depends on the parameters only, so it is
    /// computed on first use and kept (`resolution` 1: 8 MB); after changing the parameters
    /// call [`Lode::forget_background`].
    pub fn background_field(&self, resolution: usize) -> Result<Arc<Vec<f32>>> {
        let r = resolution.max(1);
        let mut cache = self.background.lock().expect("background cache lock");
        if let Some(b) = cache.get(&r) {
            return Ok(b.clone());
        }
        let nx = self.config.grid_dims[0] * r;
        let d_e = self.config.mlp.embed_dim;
        let mut out = Vec::new();
        for x in 0..nx {
            let pts = self.lattice_plane(x, r);
            for p in pts.chunks(65_536) {
                let e = Tensor::zeros((p.len(), d_e), DType::F32, &self.device)?;
                let input = self.mlp.input(Some(&e), &flat3(p, &self.device)?)?;
                out.extend(self.mlp.predict(&input)?.flatten_all()?.to_vec1::<f32>()?);
            }
        }
        let out = Arc::new(out);
        cache.insert(r, out.clone());
        Ok(out)
    }

    /// Installs a background field computed earlier (e.g. read from a cache file) for
    /// `resolution`; it must have one value per lattice sample.
    pub fn set_background_field(&self, resolution: usize, field: Vec<f32>) -> Result<()> {
        let r = resolution.max(1);
        let n: usize = self.config.grid_dims.iter().map(|d| d * r).product();
        if field.len() != n {
            candle_core::bail!(
                "background field for resolution {r}: {} values, the lattice has {n}",
                field.len()
            );
        }
        let mut cache = self.background.lock().expect("background cache lock");
        cache.insert(r, Arc::new(field));
        Ok(())
    }

    /// Drops the cached background fields (the parameters have changed).
    pub fn forget_background(&self) {
        self.background.lock().expect("background cache lock").clear();
    }

    fn sdf_on_lattice_support(&self, encoded: &UNetOutput, resolution: usize) -> Result<Vec<f32>> {
        let r = resolution.max(1);
        let mut out = self.background_field(r)?.as_ref().clone();
        let [nx, ny, nz] = self.config.grid_dims.map(|d| d * r);
        let table = self.cell_table(encoded, 1)?;
        let coord = |i: usize| self.lattice_coord(i, r);
        // The lattice samples that read a kept embedding, in lattice order (one x-plane per
        // task), a slab of x-planes of at most 2^21 samples at a time (the whole grid at
        // resolution 1) to bound the memory at finer resolutions; everywhere else the
        // background field is the model's answer.
        let slab = ((1usize << 21) / (ny * nz).max(1)).max(1);
        for x0 in (0..nx).step_by(slab) {
            let touched: Vec<(usize, [f32; 3])> = (x0..(x0 + slab).min(nx))
                .into_par_iter()
                .flat_map_iter(|x| {
                    let table = &table;
                    (0..ny).flat_map(move |y| {
                        (0..nz).filter_map(move |z| {
                            let p = [coord(x), coord(y), coord(z)];
                            table.touches(p, 0).then_some(((x * ny + y) * nz + z, p))
                        })
                    })
                })
                .collect();
            let points: Vec<[f32; 3]> = touched.iter().map(|&(_, p)| p).collect();
            let f = self.sdf(encoded, &points, &vec![0u32; points.len()], 65_536)?;
            for (&(k, _), v) in touched.iter().zip(f) {
                out[k] = v;
            }
        }
        Ok(out)
    }

    /// The SDF on the lattice of `resolution` samples per voxel edge (z fastest):
    /// `(256 R) x (256 R) x (32 R)` samples on SemanticKITTI, sample `[i, j, k]` at fine voxel
    /// position `(idx + 0.5) / R - 0.5`. The representation is continuous, so any resolution
    /// can be queried; resolution 1 is the voxel centres.
    pub fn sdf_on_lattice(&self, encoded: &UNetOutput, resolution: usize) -> Result<Vec<f32>> {
        let r = resolution.max(1);
        let [nx, ny, nz] = self.config.grid_dims.map(|d| d * r);
        let mut out = Vec::with_capacity(nx * ny * nz);
        // One x-plane of samples at a time keeps the sampling plans small.
        let batch = vec![0u32; ny * nz];
        for x in 0..nx {
            let pts = self.lattice_plane(x, r);
            out.extend(self.sdf(encoded, &pts, &batch, 65_536)?);
        }
        Ok(out)
    }
}
