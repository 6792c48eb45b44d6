//! Sparse tensors on candle, and the `lode-sparse` kernels as candle ops with backward.
//!
//! A [`SparseTensor`] is a coordinate set (`lode_sparse::CoordSet`, shared by `Arc`) plus an
//! `(N, C)` f32 feature tensor whose row `i` belongs to coordinate `i`. Every op here can be
//! differentiated with one `backward()` call over a loss of its output.
//!
//! Two paths behind one seam ([`SparsePath`]): on the CPU, `lode-sparse`'s multithreaded
//! kernels as custom ops with hand-written backward passes (the fast path); on any other
//! device, or when asked for (`LODE_SPARSE_PATH=portable`, [`set_sparse_path`]), a portable
//! path written in candle tensor ops (per kernel offset: `index_select` the input rows,
//! `matmul` with the offset's weights, `index_add` into the output rows; pooling, union and
//! densify as `index_add`), differentiated by candle's own autograd. Kernel maps are built on
//! the CPU by `lode-sparse` either way; the portable path uploads a map's index lists once
//! per map and device (kept with the map, [`KernelMap::attachment`]). The portable path is
//! tested against the fast one on the CPU (forward and both gradients of every map kind, and
//! a few training steps); it has not been run on a GPU by us.

use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Mutex};

use candle_core::{
    CpuStorage, CustomOp1, CustomOp2, DType, Device, DeviceLocation, Layout, Result, Shape, Tensor,
};
use lode_sparse::{
    Backend as _, ConvGradsMut, ConvOperands, CoordSet, DenseGrid, KernelMap, PoolMap, UnionMap,
};

use crate::error::NnError;

/// Which implementation the sparse ops (and the trilinear sampling of `crate::sampling`) use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SparsePath {
    /// The fast path on the CPU, the portable one elsewhere (the default).
    Auto,
    /// Candle tensor ops on every device, the CPU included (for testing the portable path,
    /// or a backend whose custom ops are missing).
    Portable,
}

/// 0: not read yet; 1: auto; 2: portable.
static PATH: AtomicU8 = AtomicU8::new(0);

/// Chooses the sparse path for the whole process (overrides `LODE_SPARSE_PATH`).
pub fn set_sparse_path(path: SparsePath) {
    PATH.store(
        match path {
            SparsePath::Auto => 1,
            SparsePath::Portable => 2,
        },
        Ordering::Relaxed,
    );
}

/// The sparse path in force: [`set_sparse_path`]'s, else `LODE_SPARSE_PATH` (`portable` or
/// `auto`; unset: auto).
pub fn sparse_path() -> SparsePath {
    match PATH.load(Ordering::Relaxed) {
        1 => SparsePath::Auto,
        2 => SparsePath::Portable,
        _ => {
            let p = match std::env::var("LODE_SPARSE_PATH").as_deref() {
                Ok("portable") => SparsePath::Portable,
                Ok("auto") | Err(_) => SparsePath::Auto,
                Ok(other) => {
                    eprintln!(
                        "warning: LODE_SPARSE_PATH={other:?} is neither `auto` nor `portable`; using auto"
                    );
                    SparsePath::Auto
                }
            };
            set_sparse_path(p);
            p
        }
    }
}

/// Whether an op on `t` takes the portable path.
pub(crate) fn portable(t: &Tensor) -> bool {
    !t.device().is_cpu() || sparse_path() == SparsePath::Portable
}

/// A u32 index tensor on `device`.
pub(crate) fn index_tensor(rows: Vec<u32>, device: &Device) -> Result<Tensor> {
    let n = rows.len();
    Tensor::from_vec(rows, n, device)
}

/// A sparse tensor: coordinates and `(N, C)` features.
#[derive(Debug, Clone)]
pub struct SparseTensor {
    /// Sorted unique `(batch, x, y, z)` coordinates, with their tensor stride.
    pub coords: Arc<CoordSet>,
    /// `(N, C)` f32 features, row `i` for coordinate `i`.
    pub features: Tensor,
}

impl SparseTensor {
    /// Pairs coordinates with features, checking that the row counts agree.
    pub fn new(coords: Arc<CoordSet>, features: Tensor) -> Result<Self> {
        let (n, _) = features.dims2()?;
        if n != coords.len() {
            candle_core::bail!("sparse tensor: {} coordinates but {n} feature rows", coords.len());
        }
        Ok(Self { coords, features })
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.coords.len()
    }

    /// Whether there is no voxel.
    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    /// Number of channels.
    pub fn channels(&self) -> usize {
        self.features.dims()[1]
    }

    /// Tensor stride.
    pub fn stride(&self) -> i32 {
        self.coords.stride()
    }

    /// The same coordinates with other features.
    pub fn with_features(&self, features: Tensor) -> Result<Self> {
        Self::new(self.coords.clone(), features)
    }
}

/// The contiguous f32 data of a CPU storage under a layout.
pub(crate) fn cpu_f32<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let data = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("{what}: expected a contiguous f32 tensor"),
    }
}

fn sparse_err(e: lode_sparse::SparseError) -> candle_core::Error {
    NnError::Sparse(e).into()
}

pub(crate) fn to_vec(t: &Tensor) -> Result<Vec<f32>> {
    t.contiguous()?.flatten_all()?.to_vec1::<f32>()
}

/// Sparse convolution over a kernel map: features `(N_in, C_in)`, weights `(K, C_in, C_out)`
/// -> `(N_out, C_out)`.
#[derive(Debug, Clone)]
struct ConvOp {
    map: Arc<KernelMap>,
}

impl CustomOp2 for ConvOp {
    fn name(&self) -> &'static str {
        "sparse-conv"
    }

    cpu_fwd!(self, (s1, l1), (s2, l2), {
        // Shapes checked by `sparse_conv`, the only caller.
        let (_, cin) = l1.shape().dims2()?;
        let (_, _, cout) = l2.shape().dims3()?;
        let x = cpu_f32(s1, l1, "sparse-conv features")?;
        let w = cpu_f32(s2, l2, "sparse-conv weights")?;
        let out = lode_sparse::conv_forward(&self.map, x, w, cin, cout).map_err(sparse_err)?;
        Ok((CpuStorage::F32(out), Shape::from((self.map.out_len(), cout))))
    });

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (_, cin) = x.dims2()?;
        let (_, _, cout) = w.dims3()?;
        // Only the gradients candle will use: an input that no variable reaches (the U-Net's
        // first features, a frozen weight) gets none, and its GEMMs are skipped.
        let mut gx = x.track_op().then(|| vec![0.0f32; x.elem_count()]);
        let mut gw = w.track_op().then(|| vec![0.0f32; w.elem_count()]);
        if gx.is_none() && gw.is_none() {
            return Ok((None, None));
        }
        let grads = ConvGradsMut {
            input: gx.as_deref_mut(),
            weights: gw.as_deref_mut(),
        };
        let (xv, wv) = (to_vec(x)?, to_vec(w)?);
        let conv = ConvOperands::new(&self.map, &xv, &wv, cin, cout);
        lode_sparse::CpuBackend::new()
            .conv_backward(conv, &to_vec(grad)?, grads)
            .map_err(sparse_err)?;
        let gx = gx
            .map(|g| Tensor::from_vec(g, x.shape(), x.device()))
            .transpose()?;
        let gw = gw
            .map(|g| Tensor::from_vec(g, w.shape(), w.device()))
            .transpose()?;
        Ok((gx, gw))
    }
}

/// `out = conv(map, features, weights)`: features `(N_in, C_in)`, weights `(K, C_in, C_out)`.
pub fn sparse_conv(map: &Arc<KernelMap>, features: &Tensor, weights: &Tensor) -> Result<Tensor> {
    let (n, cin) = features.dims2()?;
    let (k, cin2, cout) = weights.dims3()?;
    if n != map.in_len() || k != map.kernel_volume() || cin != cin2 {
        candle_core::bail!(
            "sparse-conv: features ({n}, {cin}) and weights ({k}, {cin2}, {cout}) do not fit a map of {} inputs and {} offsets",
            map.in_len(),
            map.kernel_volume()
        );
    }
    if portable(features) {
        return sparse_conv_portable(map, features, weights);
    }
    features
        .contiguous()?
        .apply_op2(&weights.contiguous()?, ConvOp { map: map.clone() })
}

/// A kernel map's per-offset index lists on each device it has been used on.
#[derive(Default)]
struct DevicePairs(Mutex<Vec<(DeviceLocation, Arc<OffsetIndices>)>>);

/// Per kernel offset with pairs: (offset, input rows, output rows) as u32 tensors.
type OffsetIndices = Vec<(usize, Tensor, Tensor)>;

fn offset_indices(map: &KernelMap, device: &Device) -> Result<Arc<OffsetIndices>> {
    let kept = map.attachment(DevicePairs::default);
    let mut kept = kept.0.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, t)) = kept.iter().find(|(l, _)| *l == device.location()) {
        return Ok(t.clone());
    }
    let mut v = Vec::new();
    for k in 0..map.kernel_volume() {
        let pairs = map.offset_pairs(k);
        if pairs.is_empty() {
            continue;
        }
        let rows = |j: usize| index_tensor(pairs.iter().map(|p| p[j]).collect(), device);
        v.push((k, rows(0)?, rows(1)?));
    }
    let v = Arc::new(v);
    kept.push((device.location(), v.clone()));
    Ok(v)
}

/// [`sparse_conv`] in candle tensor ops, on any device: per offset, the input rows of its
/// pairs times the offset's weights, added into the output rows.
fn sparse_conv_portable(map: &KernelMap, features: &Tensor, weights: &Tensor) -> Result<Tensor> {
    let (_, _, cout) = weights.dims3()?;
    let features = features.contiguous()?;
    let mut out = Tensor::zeros((map.out_len(), cout), features.dtype(), features.device())?;
    for (k, inputs, outputs) in offset_indices(map, features.device())?.iter() {
        let y = features.index_select(inputs, 0)?.matmul(&weights.get(*k)?)?;
        out = out.index_add(outputs, &y, 0)?;
    }
    Ok(out)
}

/// Sparse average pooling: `(N_in, C)` -> `(N_out, C)`, the mean over present voxels.
#[derive(Debug, Clone)]
struct PoolOp {
    map: Arc<PoolMap>,
}

impl CustomOp1 for PoolOp {
    fn name(&self) -> &'static str {
        "sparse-avg-pool"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (_, c) = l.shape().dims2()?;
        let out = self
            .map
            .forward(cpu_f32(s, l, "avg-pool features")?, c)
            .map_err(sparse_err)?;
        Ok((CpuStorage::F32(out), Shape::from((self.map.out_len(), c))))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (_, c) = x.dims2()?;
        let g = self.map.backward(&to_vec(grad)?, c).map_err(sparse_err)?;
        Ok(Some(Tensor::from_vec(g, x.shape(), x.device())?))
    }
}

/// Average pooling over a pool map.
pub fn sparse_avg_pool(map: &Arc<PoolMap>, features: &Tensor) -> Result<Tensor> {
    if portable(features) {
        let (n, c) = features.dims2()?;
        if n != map.in_len() {
            candle_core::bail!("avg-pool: {n} feature rows for a map of {} inputs", map.in_len());
        }
        let dev = features.device();
        let parents = index_tensor(map.parents().to_vec(), dev)?;
        let inv: Vec<f32> = map
            .child_counts()
            .iter()
            .map(|&k| 1.0 / k.max(1) as f32)
            .collect();
        let inv = Tensor::from_vec(inv, (map.out_len(), 1), dev)?.to_dtype(features.dtype())?;
        let sum = Tensor::zeros((map.out_len(), c), features.dtype(), dev)?.index_add(
            &parents,
            &features.contiguous()?,
            0,
        )?;
        return sum.broadcast_mul(&inv);
    }
    features.contiguous()?.apply_op1(PoolOp { map: map.clone() })
}

/// Union-add with zero fill: `a` `(N_a, C)` and `b` `(N_b, C)` -> `(N_union, C)`.
#[derive(Debug, Clone)]
struct UnionAddOp {
    map: Arc<UnionMap>,
}

impl CustomOp2 for UnionAddOp {
    fn name(&self) -> &'static str {
        "sparse-union-add"
    }

    cpu_fwd!(self, (s1, l1), (s2, l2), {
        let (_, c) = l1.shape().dims2()?;
        let out = self
            .map
            .add(
                cpu_f32(s1, l1, "union-add a")?,
                cpu_f32(s2, l2, "union-add b")?,
                c,
            )
            .map_err(sparse_err)?;
        let n = out.len() / c.max(1);
        Ok((CpuStorage::F32(out), Shape::from((n, c))))
    });

    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (_, c) = a.dims2()?;
        let (ga, gb) = self.map.add_backward(&to_vec(grad)?, c).map_err(sparse_err)?;
        Ok((
            a.track_op()
                .then(|| Tensor::from_vec(ga, a.shape(), a.device()))
                .transpose()?,
            b.track_op()
                .then(|| Tensor::from_vec(gb, b.shape(), b.device()))
                .transpose()?,
        ))
    }
}

/// The union of two sparse tensors at the same stride, features added (zero where a tensor
/// has no voxel): the skip connection of the generative decoder.
pub fn union_add(a: &SparseTensor, b: &SparseTensor) -> Result<SparseTensor> {
    let map = a.coords.union(&b.coords).map_err(sparse_err)?;
    let coords = Arc::new(map.set.clone());
    if portable(&a.features) {
        let (dev, c) = (a.features.device(), a.channels());
        let f = Tensor::zeros((map.set.len(), c), a.features.dtype(), dev)?
            .index_add(
                &index_tensor(map.a_rows.clone(), dev)?,
                &a.features.contiguous()?,
                0,
            )?
            .index_add(
                &index_tensor(map.b_rows.clone(), dev)?,
                &b.features.contiguous()?,
                0,
            )?;
        return SparseTensor::new(coords, f);
    }
    let map = Arc::new(map);
    let f = a
        .features
        .contiguous()?
        .apply_op2(&b.features.contiguous()?, UnionAddOp { map })?;
    SparseTensor::new(coords, f)
}

/// Keeps the voxels where `keep` is true (features gathered with gradient).
pub fn prune(x: &SparseTensor, keep: &[bool]) -> Result<SparseTensor> {
    let (set, rows) = x.coords.prune(keep).map_err(sparse_err)?;
    let idx = Tensor::from_vec(rows, (set.len(),), x.features.device())?;
    let f = x.features.index_select(&idx, 0)?;
    SparseTensor::new(Arc::new(set), f)
}

/// Scatters a sparse tensor into a dense `(B, C, X, Y, Z)` array over `grid`, zero where no
/// voxel exists.
#[derive(Debug, Clone)]
struct DensifyOp {
    set: Arc<CoordSet>,
    grid: DenseGrid,
}

impl CustomOp1 for DensifyOp {
    fn name(&self) -> &'static str {
        "sparse-densify"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (_, c) = l.shape().dims2()?;
        let out = lode_sparse::densify(&self.set, cpu_f32(s, l, "densify features")?, c, &self.grid)
            .map_err(sparse_err)?;
        let [x, y, z] = self.grid.dims;
        Ok((CpuStorage::F32(out), Shape::from((self.grid.batches, c, x, y, z))))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (_, c) = x.dims2()?;
        let g = lode_sparse::gather_dense(&self.set, &to_vec(grad)?, c, &self.grid).map_err(sparse_err)?;
        Ok(Some(Tensor::from_vec(g, x.shape(), x.device())?))
    }
}

/// A dense `(B, C, X, Y, Z)` tensor from a sparse one (with gradient back to the features).
pub fn densify(x: &SparseTensor, grid: DenseGrid) -> Result<Tensor> {
    if portable(&x.features) {
        let cells = grid.cells();
        let rows: Vec<u32> = lode_sparse::dense_cells(&x.coords, &grid)
            .map_err(sparse_err)?
            .into_iter()
            .map(|(b, cell)| u32::try_from(b * cells + cell))
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| NnError::GridTooLarge {
                what: "densify",
                cells: (grid.batches * cells) as u64,
            })?;
        let (dev, c) = (x.features.device(), x.channels());
        let [gx, gy, gz] = grid.dims;
        return Tensor::zeros((grid.batches * cells, c), x.features.dtype(), dev)?
            .index_add(&index_tensor(rows, dev)?, &x.features.contiguous()?, 0)?
            .reshape((grid.batches, cells, c))?
            .transpose(1, 2)?
            .contiguous()?
            .reshape((grid.batches, c, gx, gy, gz));
    }
    x.features.contiguous()?.apply_op1(DensifyOp {
        set: x.coords.clone(),
        grid,
    })
}

/// Ensures a tensor is f32 (the sparse kernels are f32 only).
pub(crate) fn check_f32(t: &Tensor, what: &str) -> Result<()> {
    if t.dtype() != DType::F32 {
        candle_core::bail!("{what}: the sparse kernels need f32, got {:?}", t.dtype());
    }
    Ok(())
}
