//! Extension A of semantic LODE (the paper's §IV-E; the reference code's `main_ssc_a.py`): segment the input, complete it
//! coarsely, label the implicit surface by nearest neighbour.
//!
//! - `D_seg` ([`SegNet`]): a sparse ReLU U-Net on the input voxels that predicts class scores
//!   per input voxel.
//! - `D_ssc` ([`SscDecoder`]): `D_seg`'s scores densified onto the whole fine grid, then an
//!   SSCNet-style dense decoder (strided to half resolution, residual blocks, four dilated
//!   pairs concatenated, 1x1 heads) upsampled back by a 1x1 convolution and a 3D pixel shuffle
//!   ([`pixel_shuffle_3d`]): class logits for every fine voxel.
//! - `D_shape`: LODE's own U-Net fed with `D_seg`'s scores instead of occupancy (in
//!   `lode.rs`).
//! - Inference: every voxel the implicit field keeps takes the class of its nearest non-empty
//!   voxel of the SSC argmax ([`nearest_class`]).
//!
//! candle has no 3D convolution, so the dense decoder runs through `lode-sparse` on a
//! coordinate set that holds every voxel of the grid (a sparse convolution on a full set is
//! the dense convolution with zero padding; dilated taps come from
//! [`lode_sparse::KernelMap::submanifold_dilated`]). The sets and their kernel maps depend
//! only on the batch size, so they are built once and kept (docs/RESULTS.md has the timing).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Result, Tensor, Var};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use lode_sparse::{CoordSet, KernelMapCache};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::NnError;
use crate::layers::{Activation, BatchNorm, ConvBnAct, ConvKind, ConvSpec, Params, uniform, weight_and_bias};
use crate::sparse::{SparseTensor, sparse_conv};

/// `[model.semantic.a]`: extension A's networks and losses; the defaults are the reference's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExtAConfig {
    /// `D_seg`'s channels per level, finest first (the reference's [32, 64, 128, 256, 512]).
    pub seg_channels: Vec<usize>,
    /// `D_seg`'s residual blocks per encoder and decoder level (2).
    pub seg_res_blocks: usize,
    /// `D_ssc`'s first three convolutions' channels (16).
    pub ssc_stem: usize,
    /// `D_ssc`'s residual and dilated blocks' channels (32).
    pub ssc_width: usize,
    /// `D_ssc`'s residual blocks after the first (widening) one (3).
    pub ssc_res_blocks: usize,
    /// Dilations of `D_ssc`'s dilated pairs ([1, 2, 4, 8]); their outputs are concatenated.
    pub dilations: Vec<usize>,
    /// Channels of `D_ssc`'s 1x1 fusion convolution after the concatenation (64).
    pub ssc_head: usize,
    /// Weight of the segmentation cross-entropy on the input voxels (100).
    pub seg_weight: f64,
    /// Weight of the SSC cross-entropy on the dense grid (100).
    pub ssc_weight: f64,
    /// Steps of the first stage, in which only `D_seg` and `D_ssc` are trained (their two
    /// losses); the reference's `ssc_pretrain`. 0: everything from the start.
    pub pretrain_steps: usize,
    /// Seed of `D_seg`'s and `D_ssc`'s initialisation.
    pub seed: u64,
}

impl Default for ExtAConfig {
    fn default() -> Self {
        Self {
            seg_channels: vec![32, 64, 128, 256, 512],
            seg_res_blocks: 2,
            ssc_stem: 16,
            ssc_width: 32,
            ssc_res_blocks: 3,
            dilations: vec![1, 2, 4, 8],
            ssc_head: 64,
            seg_weight: 100.0,
            ssc_weight: 100.0,
            pretrain_steps: 0,
            seed: 2,
        }
    }
}

impl ExtAConfig {
    /// Checks the configuration for `classes` learning classes on a fine grid of `dims`; the
    /// error names the key.
    pub fn validate(&self, classes: usize, dims: [usize; 3]) -> std::result::Result<(), String> {
        let key = |k: &str, why: String| -> std::result::Result<(), String> {
            Err(format!("[model.semantic.a] {k}: {why}"))
        };
        if self.seg_channels.len() < 2 || self.seg_channels.contains(&0) {
            key(
                "seg_channels",
                format!("{:?}: at least two levels, none of 0 channels", self.seg_channels),
            )?;
        }
        for (k, v) in [
            ("ssc_stem", self.ssc_stem),
            ("ssc_width", self.ssc_width),
            ("ssc_head", self.ssc_head),
        ] {
            if v == 0 {
                key(k, "must be at least 1".into())?;
            }
        }
        if self.dilations.is_empty() || self.dilations.iter().any(|&d| d == 0 || d > 255) {
            key(
                "dilations",
                format!("{:?}: at least one, each 1..=255", self.dilations),
            )?;
        }
        for (k, w) in [("seg_weight", self.seg_weight), ("ssc_weight", self.ssc_weight)] {
            if !(w.is_finite() && w >= 0.0) {
                key(k, format!("{w}: must be finite and >= 0"))?;
            }
        }
        if dims.iter().any(|d| d % 2 != 0 || *d == 0) {
            return Err(format!(
                "[model] grid_dims = {dims:?}: extension A's decoder halves and doubles the grid, so every size must be even"
            ));
        }
        if classes < 2 {
            return Err(format!(
                "[model.semantic] classes = {classes}: at least 2 (empty and one class)"
            ));
        }
        Ok(())
    }
}

/// A 1x1 convolution on `(N, C_in)` rows: `x W (+ b)`, `W` `(C_in, C_out)` initialised
/// `U(+-1/sqrt(C_in))` (a plain matmul: no kernel map needed).
#[derive(Debug, Clone)]
struct Linear {
    weight: Var,
    bias: Option<Var>,
}

impl Linear {
    #[allow(clippy::too_many_arguments)]
    fn new(
        p: &mut Params,
        name: &str,
        cin: usize,
        cout: usize,
        bias: bool,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Result<Self> {
        let (weight, bias) = weight_and_bias(p, name, &[cin, cout], bias, rng, device)?;
        Ok(Self { weight, bias })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.matmul(self.weight.as_tensor())?;
        match &self.bias {
            Some(b) => y.broadcast_add(b.as_tensor()),
            None => Ok(y),
        }
    }
}

/// Conv 3x3x3 (or 2x2x2 strided) + BN + ReLU.
#[allow(clippy::too_many_arguments)]
fn cbr(
    p: &mut Params,
    name: &str,
    kind: ConvKind,
    kernel: usize,
    cin: usize,
    cout: usize,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Result<ConvBnAct> {
    let spec = ConvSpec {
        kind,
        kernel,
        cin,
        cout,
    };
    ConvBnAct::new(p, name, spec, Activation::RELU, rng, device)
}

/// A ReLU residual block: `skip(x) + cbr(cbr(x))`, the skip a 1x1 projection when the channel
/// count changes (the decoder's 16 -> 32 block), the identity otherwise.
#[derive(Debug, Clone)]
struct Residual {
    a: ConvBnAct,
    b: ConvBnAct,
    proj: Option<Linear>,
}

impl Residual {
    fn new(
        p: &mut Params,
        name: &str,
        cin: usize,
        cout: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Result<Self> {
        let sub = ConvKind::Submanifold;
        Ok(Self {
            a: cbr(p, &format!("{name}.a"), sub, 3, cin, cout, rng, device)?,
            b: cbr(p, &format!("{name}.b"), sub, 3, cout, cout, rng, device)?,
            proj: if cin == cout {
                None
            } else {
                Some(Linear::new(
                    p,
                    &format!("{name}.proj"),
                    cin,
                    cout,
                    false,
                    rng,
                    device,
                )?)
            },
        })
    }

    fn forward(&self, x: &SparseTensor, cache: &KernelMapCache, train: bool) -> Result<SparseTensor> {
        let y = self.b.forward(&self.a.forward(x, cache, train)?, cache, train)?;
        let skip = match &self.proj {
            Some(p) => p.forward(&x.features)?,
            None => x.features.clone(),
        };
        y.with_features((&y.features + skip)?)
    }
}

/// A convolution onto given output coordinates + BN + ReLU: transposed kernel 2 stride 2 onto
/// the encoder's voxels (`D_seg`'s decoder, so the segmentation keeps exactly the input voxels),
/// or kernel 3 at one stride from the input voxels onto the full grid (`D_ssc`'s first
/// convolution: the dense convolution of the densified scores, at the cost of the input's
/// pairs).
#[derive(Debug, Clone)]
struct OntoCbr {
    weight: Var,
    bn: BatchNorm,
    transposed: bool,
}

impl OntoCbr {
    #[allow(clippy::too_many_arguments)]
    fn new(
        p: &mut Params,
        name: &str,
        transposed: bool,
        cin: usize,
        cout: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Result<Self> {
        let k = if transposed { 8 } else { 27 };
        let bound = 1.0 / ((cin * k) as f64).sqrt();
        let weight = p.add(
            format!("{name}.conv.weight"),
            Var::from_tensor(&uniform(rng, &[k, cin, cout], bound, device)?)?,
        );
        let bn = BatchNorm::new(p, &format!("{name}.bn"), cout, device)?;
        Ok(Self {
            weight,
            bn,
            transposed,
        })
    }

    fn forward(
        &self,
        x: &SparseTensor,
        targets: &Arc<CoordSet>,
        cache: &KernelMapCache,
        train: bool,
    ) -> Result<SparseTensor> {
        let map = if self.transposed {
            cache.transposed_onto(&x.coords, targets, 2)
        } else {
            cache.onto(&x.coords, targets, 3)
        }
        .map_err(NnError::Sparse)?;
        let f = sparse_conv(&map, &x.features, self.weight.as_tensor())?;
        let f = self.bn.forward_act(&f, train, Some(Activation::RELU))?;
        SparseTensor::new(targets.clone(), f)
    }
}

struct SegLevel {
    down: Option<ConvBnAct>,
    blocks: Vec<Residual>,
}

struct SegUp {
    up: OntoCbr,
    blocks: Vec<Residual>,
}

/// `D_seg`: the sparse segmentation U-Net on the input voxels. A stem of two 3x3x3
/// conv+BN+ReLU, per level `seg_res_blocks` residual blocks, strided k2 convolutions down and
/// transposed k2 convolutions up onto the encoder's coordinates with additive skips, then a
/// 3x3x3 conv+BN+ReLU to the classes and a 1x1 convolution to the class logits.
pub struct SegNet {
    stem: [ConvBnAct; 2],
    encoder: Vec<SegLevel>,
    decoder: Vec<SegUp>,
    head: ConvBnAct,
    logits: Linear,
}

impl std::fmt::Debug for SegNet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SegNet")
            .field("levels", &self.encoder.len())
            .finish()
    }
}

impl SegNet {
    /// Builds `D_seg` for `classes` classes, its parameters registered under `seg.`.
    pub fn new(
        config: &ExtAConfig,
        classes: usize,
        p: &mut Params,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Result<Self> {
        let ch = &config.seg_channels;
        let sub = ConvKind::Submanifold;
        let stem = [
            cbr(p, "seg.stem.0", sub, 3, 1, ch[0], rng, device)?,
            cbr(p, "seg.stem.1", sub, 3, ch[0], ch[0], rng, device)?,
        ];
        let blocks = |p: &mut Params, name: &str, c: usize, rng: &mut ChaCha8Rng| {
            (0..config.seg_res_blocks)
                .map(|b| Residual::new(p, &format!("{name}.res.{b}"), c, c, rng, device))
                .collect::<Result<Vec<_>>>()
        };
        let mut encoder = Vec::new();
        for (l, &c) in ch.iter().enumerate() {
            let name = format!("seg.enc.{l}");
            let down = if l == 0 {
                None
            } else {
                Some(cbr(
                    p,
                    &format!("{name}.down"),
                    ConvKind::Strided,
                    2,
                    ch[l - 1],
                    c,
                    rng,
                    device,
                )?)
            };
            encoder.push(SegLevel {
                down,
                blocks: blocks(p, &name, c, rng)?,
            });
        }
        let mut decoder = Vec::new();
        for l in (0..ch.len() - 1).rev() {
            let name = format!("seg.dec.{l}");
            decoder.push(SegUp {
                up: OntoCbr::new(p, &format!("{name}.up"), true, ch[l + 1], ch[l], rng, device)?,
                blocks: blocks(p, &name, ch[l], rng)?,
            });
        }
        let head = cbr(p, "seg.head", sub, 3, ch[0], classes, rng, device)?;
        let logits = Linear::new(p, "seg.logits", classes, classes, true, rng, device)?;
        Ok(Self {
            stem,
            encoder,
            decoder,
            head,
            logits,
        })
    }

    /// `(N, classes)` class logits of the input voxels `input` (stride 1, one feature each),
    /// row `i` for coordinate `i`.
    pub fn forward(&self, input: &SparseTensor, cache: &KernelMapCache, train: bool) -> Result<SparseTensor> {
        let mut x = self.stem[1].forward(&self.stem[0].forward(input, cache, train)?, cache, train)?;
        let mut skips = Vec::new();
        for lvl in &self.encoder {
            if let Some(d) = &lvl.down {
                x = d.forward(&x, cache, train)?;
            }
            for b in &lvl.blocks {
                x = b.forward(&x, cache, train)?;
            }
            skips.push(x.clone());
        }
        skips.pop();
        for lvl in &self.decoder {
            let skip = skips.pop().expect("one skip per decoder level");
            let up = lvl.up.forward(&x, &skip.coords, cache, train)?;
            x = skip.with_features((&skip.features + &up.features)?)?;
            for b in &lvl.blocks {
                x = b.forward(&x, cache, train)?;
            }
        }
        let h = self.head.forward(&x, cache, train)?;
        h.with_features(self.logits.forward(&h.features)?)
    }
}

/// The full fine grid of one batch count, with its kernel maps (built once, kept).
struct FullGrid {
    fine: Arc<CoordSet>,
    cache: KernelMapCache,
}

/// `D_ssc`: the SSCNet-style dense decoder on the whole grid. On the fine grid, conv
/// classes -> stem, stem -> stem, stem -> stem with stride 2 (to half resolution); a residual
/// block stem -> width and `ssc_res_blocks` width -> width; per dilation `d` a pair
/// `x1 = cbr_d(x)`, `x2 = cbr_d(x1)`, `x = x1 + x2` (each pair feeds the next); the pairs'
/// outputs concatenated; a 1x1 convolution + ReLU to `ssc_head`, a 1x1 one to the classes;
/// then a 1x1 convolution classes -> 8 classes and a 3D pixel shuffle back to full resolution.
/// Every 3x3x3 convolution is conv + BN + ReLU.
pub struct SscDecoder {
    dims: [usize; 3],
    first: OntoCbr,
    stem: [ConvBnAct; 2],
    blocks: Vec<Residual>,
    pairs: Vec<(ConvBnAct, ConvBnAct)>,
    fuse: Linear,
    logits: Linear,
    up: Linear,
    classes: usize,
    grids: Mutex<HashMap<usize, Arc<FullGrid>>>,
}

impl std::fmt::Debug for SscDecoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SscDecoder").field("dims", &self.dims).finish()
    }
}

impl SscDecoder {
    /// Builds `D_ssc` for a fine grid of `dims` voxels (every size even), parameters under
    /// `ssc.`.
    pub fn new(
        config: &ExtAConfig,
        classes: usize,
        dims: [usize; 3],
        p: &mut Params,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Result<Self> {
        let (s, w) = (config.ssc_stem, config.ssc_width);
        let sub = ConvKind::Submanifold;
        let first = OntoCbr::new(p, "ssc.conv.0", false, classes, s, rng, device)?;
        let stem = [
            cbr(p, "ssc.conv.1", sub, 3, s, s, rng, device)?,
            cbr(p, "ssc.conv.2", ConvKind::Strided, 3, s, s, rng, device)?,
        ];
        let mut blocks = vec![Residual::new(p, "ssc.res.0", s, w, rng, device)?];
        for b in 0..config.ssc_res_blocks {
            blocks.push(Residual::new(
                p,
                &format!("ssc.res.{}", b + 1),
                w,
                w,
                rng,
                device,
            )?);
        }
        let pairs = config
            .dilations
            .iter()
            .enumerate()
            .map(|(i, &d)| {
                let k = ConvKind::Dilated(d);
                Ok((
                    cbr(p, &format!("ssc.dil.{i}.a"), k, 3, w, w, rng, device)?,
                    cbr(p, &format!("ssc.dil.{i}.b"), k, 3, w, w, rng, device)?,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        let cat = w * config.dilations.len();
        Ok(Self {
            dims,
            first,
            stem,
            blocks,
            pairs,
            fuse: Linear::new(p, "ssc.fuse", cat, config.ssc_head, true, rng, device)?,
            logits: Linear::new(p, "ssc.logits", config.ssc_head, classes, true, rng, device)?,
            up: Linear::new(p, "ssc.up", classes, 8 * classes, true, rng, device)?,
            classes,
            grids: Mutex::new(HashMap::new()),
        })
    }

    fn grid(&self, batches: usize) -> Result<Arc<FullGrid>> {
        let mut grids = self.grids.lock().expect("full grid lock");
        if let Some(g) = grids.get(&batches) {
            return Ok(g.clone());
        }
        let fine = Arc::new(full_set(batches, self.dims)?);
        let g = Arc::new(FullGrid {
            fine,
            cache: KernelMapCache::new(),
        });
        grids.insert(batches, g.clone());
        Ok(g)
    }

    /// Kernel maps kept between calls (those of the full grids, which do not depend on the
    /// input): constant once every grid has been seen.
    pub fn kept_maps(&self) -> usize {
        self.grids
            .lock()
            .expect("full grid lock")
            .values()
            .map(|g| g.cache.len())
            .sum()
    }

    /// `(B X Y Z, classes)` logits of every fine voxel (rows in `(b, x, y, z)` order, z
    /// fastest) from `D_seg`'s output `seg` on the input voxels of `batches` frames.
    pub fn forward(&self, seg: &SparseTensor, batches: usize, train: bool) -> Result<Tensor> {
        let g = self.grid(batches)?;
        let cache = &g.cache;
        check_inside(&seg.coords, batches, self.dims)?;
        // Conv 3x3x3 of the scores scattered into the grid = the convolution from the input
        // voxels onto every voxel (the map's pairs are the input's only). That map depends on
        // this call's input, so it is built in a cache of its own, dropped with the call: kept
        // in the grid's cache, every step's map stayed (a new input set each time, about
        // 280 MB a step at 256 x 256 x 32: 24 GB after 84 steps) until training ran out of memory.
        let mut x = self.first.forward(seg, &g.fine, &KernelMapCache::new(), train)?;
        for c in &self.stem {
            x = c.forward(&x, cache, train)?;
        }
        for b in &self.blocks {
            x = b.forward(&x, cache, train)?;
        }
        let mut outs = Vec::with_capacity(self.pairs.len());
        for (a, b) in &self.pairs {
            let x1 = a.forward(&x, cache, train)?;
            let x2 = b.forward(&x1, cache, train)?;
            x = x1.with_features((&x1.features + &x2.features)?)?;
            outs.push(x.features.clone());
        }
        let cat = Tensor::cat(&outs, 1)?;
        let h = self.fuse.forward(&cat)?.relu()?;
        let logits = self.logits.forward(&h)?;
        let up = self.up.forward(&logits)?;
        let half = self.dims.map(|d| d / 2);
        pixel_shuffle_3d(&up, batches, half, self.classes)
    }
}

/// The coordinate set of every voxel of `batches` grids of `dims` (stride 1), sorted: row
/// `((b X + x) Y + y) Z + z`.
pub fn full_set(batches: usize, dims: [usize; 3]) -> Result<CoordSet> {
    let mut v = Vec::with_capacity(batches * dims.iter().product::<usize>());
    for b in 0..batches as i32 {
        for x in 0..dims[0] as i32 {
            for y in 0..dims[1] as i32 {
                for z in 0..dims[2] as i32 {
                    v.push([b, x, y, z]);
                }
            }
        }
    }
    Ok(CoordSet::new(&v, 1).map_err(NnError::Sparse)?)
}

/// Checks that stride-1 voxels lie inside `batches` grids of `dims`.
fn check_inside(set: &CoordSet, batches: usize, dims: [usize; 3]) -> Result<()> {
    if set.stride() != 1 {
        candle_core::bail!(
            "extension A's decoder: input at stride {} (needs 1)",
            set.stride()
        );
    }
    for c in set.iter() {
        let inside = c[0] >= 0
            && (c[0] as usize) < batches
            && (0..3).all(|a| c[a + 1] >= 0 && (c[a + 1] as usize) < dims[a]);
        if !inside {
            candle_core::bail!("voxel {c:?} lies outside {batches} grids of {dims:?}");
        }
    }
    Ok(())
}

/// The 3D pixel shuffle (upscale 2) on channels-last rows: `x` `(B X Y Z, 8 C)` over a grid of
/// `dims` = (X, Y, Z) -> `(B 2X 2Y 2Z, C)`, output voxel `(2x + i, 2y + j, 2z + k)` channel `c`
/// taking input voxel `(x, y, z)` channel `8 c + 4 i + 2 j + k` (PyTorch's pixel-shuffle
/// channel order, extended to three axes).
pub fn pixel_shuffle_3d(x: &Tensor, batches: usize, dims: [usize; 3], classes: usize) -> Result<Tensor> {
    let [nx, ny, nz] = dims;
    let (n, c8) = x.dims2()?;
    if n != batches * nx * ny * nz || c8 != 8 * classes {
        candle_core::bail!(
            "pixel_shuffle_3d: ({n}, {c8}) rows for {batches} grids of {dims:?} and {classes} classes"
        );
    }
    x.reshape(vec![batches, nx, ny, nz, classes, 2, 2, 2])?
        .permute(vec![0, 1, 5, 2, 6, 3, 7, 4])?
        .contiguous()?
        .reshape((batches * nx * ny * nz * 8, classes))
}

/// Extension A's inference labelling: the class of each of `voxels` (linear indices into a
/// grid of `dims`, z fastest) is the class of its nearest voxel (Euclidean distance on voxel
/// indices) whose `ssc` class is not 0; 0 for every voxel when `ssc` has no non-empty voxel.
/// Among equally near voxels, kiddo's tree picks one.
pub fn nearest_class(ssc: &[u8], dims: [usize; 3], voxels: &[u32]) -> Vec<u8> {
    let pos = |k: usize| {
        [
            (k / (dims[1] * dims[2])) as f32,
            ((k / dims[2]) % dims[1]) as f32,
            (k % dims[2]) as f32,
        ]
    };
    let (points, classes): (Vec<[f32; 3]>, Vec<u8>) = ssc
        .iter()
        .enumerate()
        .filter(|(_, c)| **c != 0)
        .map(|(k, &c)| (pos(k), c))
        .unzip();
    if points.is_empty() {
        return vec![0; voxels.len()];
    }
    let tree: ImmutableKdTree<f32, 3> =
        ImmutableKdTree::new_from_slice(&points).expect("non-empty point set");
    voxels
        .par_iter()
        .map(|&k| {
            let nn = tree
                .query(&pos(k as usize))
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute();
            classes[nn.item as usize]
        })
        .collect()
}

/// Extension A's two networks.
pub(crate) struct ExtA {
    pub(crate) config: ExtAConfig,
    pub(crate) seg: SegNet,
    pub(crate) ssc: SscDecoder,
}

impl ExtA {
    pub(crate) fn new(
        config: ExtAConfig,
        classes: usize,
        dims: [usize; 3],
        p: &mut Params,
        device: &Device,
    ) -> Result<Self> {
        config.validate(classes, dims).map_err(NnError::Model)?;
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let seg = SegNet::new(&config, classes, p, &mut rng, device)?;
        let ssc = SscDecoder::new(&config, classes, dims, p, &mut rng, device)?;
        Ok(Self { config, seg, ssc })
    }

    /// `D_seg` on stride-1 input voxels (one feature of 1.0 each).
    pub(crate) fn segment(&self, input: &Arc<CoordSet>, train: bool) -> Result<SparseTensor> {
        let x = SparseTensor::new(
            input.clone(),
            Tensor::ones((input.len(), 1), DType::F32, &self.ssc_device()?)?,
        )?;
        let cache = KernelMapCache::new();
        self.seg.forward(&x, &cache, train)
    }

    fn ssc_device(&self) -> Result<Device> {
        Ok(self.ssc.up.weight.device().clone())
    }
}
