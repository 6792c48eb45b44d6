//! Sparse tensors on candle, and the `lode-sparse` kernels as candle custom ops with backward.
//!
//! A [`SparseTensor`] is a coordinate set (`lode_sparse::CoordSet`, shared by `Arc`) plus an
//! `(N, C)` f32 feature tensor whose row `i` belongs to coordinate `i`. Every op here runs its
//! forward on the CPU through `lode-sparse` and defines its backward, so a loss over the
//! output can be differentiated with one `backward()` call.
//!
//! Device: the kernels run on the CPU; on another device the custom ops return candle's
//! "no cuda implementation" error (the `cuda` feature compiles, the GPU kernels are a seam
//! of `lode_sparse::Backend` to fill).

use std::sync::Arc;

use candle_core::{CpuStorage, CustomOp1, CustomOp2, DType, Layout, Result, Shape, Tensor};
use lode_sparse::{CoordSet, DenseGrid, KernelMap, PoolMap, UnionMap};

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
    candle_core::Error::Msg(e.to_string())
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

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (n, cin) = l1.shape().dims2()?;
        let (k, cin2, cout) = l2.shape().dims3()?;
        if n != self.map.in_len() || k != self.map.kernel_volume() || cin != cin2 {
            candle_core::bail!(
                "sparse-conv: features ({n}, {cin}) and weights ({k}, {cin2}, {cout}) do not fit a map of {} inputs and {} offsets",
                self.map.in_len(),
                self.map.kernel_volume()
            );
        }
        let x = cpu_f32(s1, l1, "sparse-conv features")?;
        let w = cpu_f32(s2, l2, "sparse-conv weights")?;
        let out = lode_sparse::conv_forward(&self.map, x, w, cin, cout).map_err(sparse_err)?;
        Ok((CpuStorage::F32(out), Shape::from((self.map.out_len(), cout))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (_, cin) = x.dims2()?;
        let (_, _, cout) = w.dims3()?;
        let g = lode_sparse::conv_backward(&self.map, &to_vec(x)?, &to_vec(w)?, &to_vec(grad)?, cin, cout)
            .map_err(sparse_err)?;
        let gx = Tensor::from_vec(g.input, x.shape(), x.device())?;
        let gw = Tensor::from_vec(g.weights, w.shape(), w.device())?;
        Ok((Some(gx), Some(gw)))
    }
}

/// `out = conv(map, features, weights)`: features `(N_in, C_in)`, weights `(K, C_in, C_out)`.
pub fn sparse_conv(map: &Arc<KernelMap>, features: &Tensor, weights: &Tensor) -> Result<Tensor> {
    features
        .contiguous()?
        .apply_op2(&weights.contiguous()?, ConvOp { map: map.clone() })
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

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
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
    }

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
            Some(Tensor::from_vec(ga, a.shape(), a.device())?),
            Some(Tensor::from_vec(gb, b.shape(), b.device())?),
        ))
    }
}

/// The union of two sparse tensors at the same stride, features added (zero where a tensor
/// has no voxel): the skip connection of the generative decoder.
pub fn union_add(a: &SparseTensor, b: &SparseTensor) -> Result<SparseTensor> {
    let map = a.coords.union(&b.coords).map_err(sparse_err)?;
    let coords = Arc::new(map.set.clone());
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
