//! The discriminative model: a sparse generative U-Net with pruning heads and the
//! shape-embedding head (the paper's §IV-A), producing the dense grid of local shape
//! embeddings `V_se`.

use std::sync::Arc;

use candle_core::{Device, Result, Tensor};
use lode_sparse::{Coord, CoordSet, DenseGrid, KernelMapCache};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::NnError;
use crate::layers::{
    Activation, ConvBnAct, ConvKind, ConvSpec, Params, ResBlock, SparseConv, l2_normalize_rows,
};
use crate::sparse::{SparseTensor, densify, prune, sparse_avg_pool, union_add};

/// Configuration of the discriminative model. The defaults are the reference network
/// (about 62.7 M parameters).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UNetConfig {
    /// Input feature channels (1: occupancy).
    pub in_channels: usize,
    /// Channels per level, finest first; the number of levels is its length (strides
    /// 1, 2, 4, ... 2^(levels-1)).
    pub channels: Vec<usize>,
    /// Residual blocks per encoder and decoder level.
    pub res_blocks: usize,
    /// Pruning head per decoder level, coarsest first (strides 2^(levels-2) .. 1). The
    /// reference prunes all five; the paper's ablation prunes only the last few.
    pub prune: Vec<bool>,
    /// Channels of the shape-embedding head's hidden convolutions (one entry per hidden
    /// convolution; the reference has one of 128 before the output convolution).
    pub embedding_hidden: Vec<usize>,
    /// Shape-embedding size `d_se`.
    pub embedding_dim: usize,
    /// Shape-embedding scale: the average-pooling factor (the reference's 4).
    pub embedding_scale: i32,
    /// Seed of the weight initialisation.
    pub seed: u64,
}

impl Default for UNetConfig {
    fn default() -> Self {
        Self {
            in_channels: 1,
            channels: vec![16, 32, 64, 128, 256, 512],
            res_blocks: 2,
            prune: vec![true; 5],
            embedding_hidden: vec![128],
            embedding_dim: 256,
            embedding_scale: 4,
            seed: 0,
        }
    }
}

struct EncoderLevel {
    down: Option<ConvBnAct>,
    conv: ConvBnAct,
    blocks: Vec<ResBlock>,
}

struct DecoderLevel {
    up: ConvBnAct,
    conv: ConvBnAct,
    blocks: Vec<ResBlock>,
    prune_head: Option<SparseConv>,
}

/// One pruning head's output.
#[derive(Debug, Clone)]
pub struct PruneOutput {
    /// Tensor stride of the level.
    pub stride: i32,
    /// `(N, 1)` logits, one per voxel of the level before pruning.
    pub logits: Tensor,
    /// Ground-truth target of every voxel (1 if an occupied ground-truth voxel lies in its
    /// cell), when a ground truth was given.
    pub target: Option<Vec<bool>>,
    /// Whether each voxel's target is known, for a partial ground truth (see
    /// [`UNet::forward_known`]); `None`: every target counts.
    pub known: Option<Vec<bool>>,
}

/// What the discriminative model produces.
#[derive(Debug, Clone)]
pub struct UNetOutput {
    /// Sparse shape embeddings at stride `embedding_scale`, L2-normalised rows.
    pub embedding: SparseTensor,
    /// The stride-1 voxels kept by the last pruning (the completed occupancy of the sparse
    /// network).
    pub completed: Arc<CoordSet>,
    /// Every pruning head, coarsest first.
    pub prune: Vec<PruneOutput>,
    /// Extension A's coarse semantic completion: the SSC decoder's argmax class of every fine
    /// voxel (frame after frame, z fastest), set by [`crate::Lode::encode`]; `None` otherwise.
    pub ssc: Option<Arc<Vec<u8>>>,
}

/// The sparse generative U-Net with the shape-embedding head.
pub struct UNet {
    config: UNetConfig,
    params: Params,
    encoder: Vec<EncoderLevel>,
    decoder: Vec<DecoderLevel>,
    head: Vec<ConvBnAct>,
}

impl std::fmt::Debug for UNet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("UNet")
            .field("config", &self.config)
            .field("parameters", &self.params.count())
            .finish()
    }
}

fn err(e: lode_sparse::SparseError) -> candle_core::Error {
    NnError::Sparse(e).into()
}

impl UNet {
    /// Builds the model with weights drawn from `config.seed`.
    pub fn new(config: UNetConfig, device: &Device) -> Result<Self> {
        let levels = config.channels.len();
        if levels < 2 || config.prune.len() != levels - 1 {
            candle_core::bail!(
                "UNetConfig: {} levels need {} pruning flags, got {}",
                levels,
                levels.saturating_sub(1),
                config.prune.len()
            );
        }
        if config.embedding_scale < 1 || (config.embedding_scale & (config.embedding_scale - 1)) != 0 {
            candle_core::bail!(
                "UNetConfig: embedding_scale must be a power of two, got {}",
                config.embedding_scale
            );
        }
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let mut p = Params::new();
        let ch = &config.channels;
        let sub = ConvKind::Submanifold;
        let elu = Activation::Elu;
        let mut encoder = Vec::new();
        // A level's 3^3 convolution from `cin` to `c` channels and its residual blocks, in
        // this order of weight draws.
        let conv_and_blocks = |p: &mut Params, rng: &mut ChaCha8Rng, name: &str, cin: usize, c: usize| {
            let spec = ConvSpec {
                kind: sub,
                kernel: 3,
                cin,
                cout: c,
            };
            let conv = ConvBnAct::new(p, &format!("{name}.conv"), spec, elu, rng, device)?;
            let blocks = (0..config.res_blocks)
                .map(|b| ResBlock::new(p, &format!("{name}.res.{b}"), c, rng, device))
                .collect::<Result<Vec<_>>>()?;
            Ok::<_, candle_core::Error>((conv, blocks))
        };
        for (l, &c) in ch.iter().enumerate() {
            let name = format!("enc.{l}");
            let (down, cin) = if l == 0 {
                (None, config.in_channels)
            } else {
                let spec = ConvSpec {
                    kind: ConvKind::Strided,
                    kernel: 2,
                    cin: ch[l - 1],
                    cout: c,
                };
                let down = ConvBnAct::new(&mut p, &format!("{name}.down"), spec, elu, &mut rng, device)?;
                (Some(down), c)
            };
            let (conv, blocks) = conv_and_blocks(&mut p, &mut rng, &name, cin, c)?;
            encoder.push(EncoderLevel { down, conv, blocks });
        }
        let mut decoder = Vec::new();
        for (i, l) in (0..levels - 1).rev().enumerate() {
            let name = format!("dec.{l}");
            let c = ch[l];
            let spec = ConvSpec {
                kind: ConvKind::GenerativeTransposed,
                kernel: 2,
                cin: ch[l + 1],
                cout: c,
            };
            let up = ConvBnAct::new(&mut p, &format!("{name}.up"), spec, elu, &mut rng, device)?;
            let (conv, blocks) = conv_and_blocks(&mut p, &mut rng, &name, c, c)?;
            let prune_head = if config.prune[i] {
                let spec = ConvSpec {
                    kind: sub,
                    kernel: 1,
                    cin: c,
                    cout: 1,
                };
                Some(SparseConv::new(
                    &mut p,
                    &format!("{name}.prune"),
                    spec,
                    true,
                    &mut rng,
                    device,
                )?)
            } else {
                None
            };
            decoder.push(DecoderLevel {
                up,
                conv,
                blocks,
                prune_head,
            });
        }
        let mut head = Vec::new();
        let mut cin = ch[0];
        let leaky = Activation::LeakyRelu(0.01);
        for (i, &c) in config
            .embedding_hidden
            .iter()
            .chain([&config.embedding_dim])
            .enumerate()
        {
            let spec = ConvSpec {
                kind: sub,
                kernel: 3,
                cin,
                cout: c,
            };
            head.push(ConvBnAct::new(
                &mut p,
                &format!("se.{i}"),
                spec,
                leaky,
                &mut rng,
                device,
            )?);
            cin = c;
        }
        Ok(Self {
            config,
            params: p,
            encoder,
            decoder,
            head,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &UNetConfig {
        &self.config
    }

    /// Parameters and buffers in a deterministic order.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Runs the network on `input` (stride-1 voxels, `in_channels` features).
    ///
    /// `ground_truth`: the occupied ground-truth voxels (every non-zero label, 255 included)
    /// at stride 1, with the input's batch indices. With it, every pruning head gets its
    /// targets; in training (`train`) the kept set is OR-ed with the targets at every level
    /// but the last (teacher forcing), as the reference does.
    pub fn forward(
        &self,
        input: &SparseTensor,
        ground_truth: Option<&CoordSet>,
        train: bool,
    ) -> Result<UNetOutput> {
        self.forward_known(input, ground_truth, None, train)
    }

    /// [`UNet::forward`] with a partial ground truth: `known(c, s)` says whether the target of
    /// the stride-`s` voxel `c` is known; the pruning heads record it
    /// ([`PruneOutput::known`]) and [`prune_loss`] skips the others. Teacher forcing still
    /// keeps every occupied target.
    pub fn forward_known(
        &self,
        input: &SparseTensor,
        ground_truth: Option<&CoordSet>,
        known: Option<&(dyn Fn(Coord, i32) -> bool + Sync)>,
        train: bool,
    ) -> Result<UNetOutput> {
        crate::sparse::check_f32(&input.features, "U-Net input")?;
        if input.stride() != 1 {
            candle_core::bail!("U-Net input must be at stride 1, got {}", input.stride());
        }
        let cache = KernelMapCache::new();
        let mut x = input.clone();
        let mut skips = Vec::new();
        for lvl in &self.encoder {
            if let Some(down) = &lvl.down {
                x = down.forward(&x, &cache, train)?;
            }
            x = lvl.conv.forward(&x, &cache, train)?;
            for b in &lvl.blocks {
                x = b.forward(&x, &cache, train)?;
            }
            skips.push(x.clone());
        }
        skips.pop();
        let n_dec = self.decoder.len();
        let mut prune_out = Vec::new();
        for (i, lvl) in self.decoder.iter().enumerate() {
            let skip = skips.pop().expect("one skip per decoder level");
            x = lvl.up.forward(&x, &cache, train)?;
            x = lvl.conv.forward(&x, &cache, train)?;
            x = union_add(&x, &skip)?;
            for b in &lvl.blocks {
                x = b.forward(&x, &cache, train)?;
            }
            if let Some(head) = &lvl.prune_head {
                let logits = head.forward(&x, &cache)?.features;
                let target = match ground_truth {
                    Some(gt) => Some(prune_targets(&x.coords, gt)?),
                    None => None,
                };
                let mut keep: Vec<bool> = logits
                    .flatten_all()?
                    .to_vec1::<f32>()?
                    .iter()
                    .map(|&l| l > 0.0)
                    .collect();
                let last = i + 1 == n_dec;
                if train
                    && !last
                    && let Some(t) = &target
                {
                    keep.iter_mut().zip(t).for_each(|(k, &t)| *k |= t);
                }
                let s = x.stride();
                let known = known.map(|f| x.coords.iter().map(|c| f(c, s)).collect());
                prune_out.push(PruneOutput {
                    stride: s,
                    logits,
                    target,
                    known,
                });
                x = prune(&x, &keep)?;
            }
        }
        let completed = x.coords.clone();
        for h in &self.head {
            x = h.forward(&x, &cache, train)?;
        }
        let (pool_set, pool_map) = cache
            .avg_pool(&x.coords, self.config.embedding_scale)
            .map_err(err)?;
        let pooled = sparse_avg_pool(&pool_map, &x.features)?;
        let embedding = SparseTensor::new(pool_set, l2_normalize_rows(&pooled)?)?;
        Ok(UNetOutput {
            embedding,
            completed,
            prune: prune_out,
            ssc: None,
        })
    }

    /// The dense shape-embedding grid `V_se`, `(B, d_se, X / s, Y / s, Z / s)` for a fine grid
    /// of `dims` voxels (256 x 256 x 32 for SemanticKITTI), zero where no embedding exists.
    pub fn dense_embedding(&self, out: &UNetOutput, batches: usize, dims: [usize; 3]) -> Result<Tensor> {
        let s = self.config.embedding_scale as usize;
        let grid = DenseGrid {
            batches,
            origin: [0, 0, 0],
            dims: [dims[0].div_ceil(s), dims[1].div_ceil(s), dims[2].div_ceil(s)],
        };
        densify(&out.embedding, grid)
    }
}

/// Pruning targets of the voxels `coords` (stride s): 1 where an occupied ground-truth voxel
/// (stride 1) lies in the voxel's s-cell.
pub fn prune_targets(coords: &CoordSet, ground_truth: &CoordSet) -> Result<Vec<bool>> {
    let s = coords.stride();
    let gt_s = if s == ground_truth.stride() {
        ground_truth.clone()
    } else {
        ground_truth.downsample(s / ground_truth.stride()).map_err(err)?.0
    };
    Ok(coords.iter().map(|c| gt_s.find(c).is_some()).collect())
}

/// The pruning loss of the reference: the mean binary cross-entropy with logits of every
/// head, averaged over heads (the caller multiplies by the weight, 100). Heads without
/// targets are an error. A head with [`PruneOutput::known`] counts its unknown voxels as
/// zeros of the mean (the convention of every masked term).
pub fn prune_loss(prune: &[PruneOutput]) -> Result<Tensor> {
    if prune.is_empty() {
        candle_core::bail!("prune_loss: the model has no pruning head");
    }
    let mut total: Option<Tensor> = None;
    for p in prune {
        let Some(t) = &p.target else {
            candle_core::bail!(
                "prune_loss: stride-{} head has no targets (no ground truth given)",
                p.stride
            );
        };
        let n = t.len();
        let l = if n == 0 {
            Tensor::zeros((), p.logits.dtype(), p.logits.device())?
        } else {
            let column = |v: &[bool]| {
                Tensor::from_vec(
                    v.iter().map(|&b| b as u8 as f32).collect::<Vec<_>>(),
                    (n, 1),
                    p.logits.device(),
                )
            };
            let y = column(t)?;
            match &p.known {
                None => bce_with_logits(&p.logits, &y)?,
                Some(k) => {
                    let m = column(k)?;
                    (bce_terms(&p.logits, &y)? * m)?.mean_all()?
                }
            }
        };
        total = Some(match total {
            None => l,
            Some(a) => (a + l)?,
        });
    }
    total.expect("at least one head") / prune.len() as f64
}

/// Mean binary cross-entropy with logits, in the numerically stable form
/// `max(x, 0) - x y + log(1 + exp(-|x|))`.
pub fn bce_with_logits(logits: &Tensor, target: &Tensor) -> Result<Tensor> {
    bce_terms(logits, target)?.mean_all()
}

/// The binary cross-entropy with logits of every element (stable form).
fn bce_terms(logits: &Tensor, target: &Tensor) -> Result<Tensor> {
    let relu = logits.relu()?;
    let soft = (logits.abs()?.neg()?.exp()? + 1.0)?.log()?;
    (relu - (logits * target)?)? + soft
}
