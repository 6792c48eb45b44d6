//! Kernel maps: which input row feeds which output row through which kernel offset.

use std::any::Any;
use std::fmt;
use std::sync::{Arc, Mutex, OnceLock};

use rayon::prelude::*;

use crate::coords::{CoordSet, check_stride, key_delta, pack, unpack, z_field};
use crate::error::{Result, SparseError, check_len};

/// Marks "no neighbour" in a neighbour table.
pub(crate) const NONE: u32 = u32::MAX;

/// Rows of a neighbour table filled by one rayon task.
const TABLE_CHUNK_ROWS: usize = 1024;

/// The kind and kernel shape of a [`KernelMap`] (part of the cache key).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MapKind {
    /// Submanifold convolution, kernel 1 or 3: outputs = inputs, offsets centred.
    Submanifold {
        /// Kernel size per axis (1 or 3).
        kernel: u8,
    },
    /// Strided convolution with stride 2, kernel 2 (offsets 0..1) or 3 (offsets -1..1):
    /// outputs at the input coordinates floored to twice the stride.
    Strided {
        /// Kernel size per axis (2 or 3).
        kernel: u8,
    },
    /// Dilated submanifold convolution (kernel 3): outputs = inputs, the centred offsets
    /// scaled by the dilation (`d_k * dilation`), as a dense convolution with
    /// `padding = dilation` does on a full grid.
    SubmanifoldDilated {
        /// Kernel size per axis (3).
        kernel: u8,
        /// Spacing of the kernel taps, in voxels of the set's stride (1: [`MapKind::Submanifold`]).
        dilation: u8,
    },
    /// Convolution at one stride from an input set onto another output set (kernel 1 or 3,
    /// centred offsets): [`MapKind::Submanifold`] with the outputs given.
    Onto {
        /// Kernel size per axis (1 or 3).
        kernel: u8,
    },
    /// Generative transposed convolution kernel 2 stride 2: every input creates its 8 children.
    GenerativeTransposed,
    /// Transposed convolution stride 2 onto given target coordinates (kernel 2 or 3), the
    /// adjoint of [`MapKind::Strided`] from the targets to the inputs.
    TransposedOnto {
        /// Kernel size per axis (2 or 3).
        kernel: u8,
    },
}

/// The kernel offsets of a kernel size, in units of the finer of the two strides, in kernel
/// order: index `k = (ix * n + iy) * n + iz` for per-axis positions `ix, iy, iz` in `0..n`
/// (z fastest). Odd kernels are centred (`-r..=r`), even kernels start at 0 (`0..n`), as in
/// MinkowskiEngine.
pub fn kernel_offsets(kernel: usize) -> Vec<[i32; 3]> {
    let n = kernel as i32;
    let lo = if kernel % 2 == 1 { -(n / 2) } else { 0 };
    let mut v = Vec::with_capacity(kernel.pow(3));
    for x in 0..n {
        for y in 0..n {
            for z in 0..n {
                v.push([lo + x, lo + y, lo + z]);
            }
        }
    }
    v
}

/// Input-output pairs grouped by kernel offset (for the weight gradient).
#[derive(Debug)]
pub(crate) struct PairLists {
    /// `starts[k]..starts[k + 1]` are the pairs of offset `k`.
    pub(crate) starts: Vec<usize>,
    /// `(input row, output row)`, ascending output row within an offset.
    pub(crate) pairs: Vec<[u32; 2]>,
}

/// A kernel map: for every output row and kernel offset, the input row that contributes
/// (if any). A convolution with weights `W` of shape `(K, C_in, C_out)` computes
/// `out[o] = sum over pairs (i, o, k) of in[i] · W[k]`.
///
/// Build one with [`KernelMap::submanifold`], [`KernelMap::strided`],
/// [`KernelMap::generative_transposed`] or [`KernelMap::transposed_onto`], or through a
/// [`KernelMapCache`](crate::KernelMapCache). The map remembers the identities of its input
/// and output sets and the kernels check them.
pub struct KernelMap {
    kind: MapKind,
    offsets: Vec<[i32; 3]>,
    in_len: usize,
    out_len: usize,
    in_id: u64,
    out_id: u64,
    in_stride: i32,
    out_stride: i32,
    /// `(out_len, K)`: input row or `NONE`.
    out_table: Vec<u32>,
    /// `(in_len, K)`: output row or `NONE`; `None` when the map is its own mirror
    /// (submanifold: `in_table[i][k] = out_table[i][K - 1 - k]`).
    in_table: Option<Vec<u32>>,
    pairs_per_offset: Vec<usize>,
    pair_lists: OnceLock<PairLists>,
    /// What other code keeps with the map (a backend's device copies of its pair lists),
    /// one value per type, dropped with the map.
    attachments: Mutex<Vec<Arc<dyn Any + Send + Sync>>>,
}

impl fmt::Debug for KernelMap {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("KernelMap")
            .field("kind", &self.kind)
            .field("in_len", &self.in_len)
            .field("out_len", &self.out_len)
            .field("in_stride", &self.in_stride)
            .field("out_stride", &self.out_stride)
            .field("pairs", &self.num_pairs())
            .finish()
    }
}

/// A borrowed neighbour table: `get(row, k)` is the partner row or `NONE`.
#[derive(Clone, Copy)]
pub(crate) struct Table<'a> {
    pub(crate) data: &'a [u32],
    pub(crate) k: usize,
    pub(crate) mirrored: bool,
}

impl Table<'_> {
    #[inline]
    pub(crate) fn get(&self, row: usize, k: usize) -> u32 {
        let kk = if self.mirrored { self.k - 1 - k } else { k };
        self.data[row * self.k + kk]
    }

    pub(crate) fn rows(&self) -> usize {
        self.data.len().checked_div(self.k).unwrap_or(0)
    }
}

impl KernelMap {
    /// Submanifold convolution map (kernel 1 or 3): the outputs are the inputs, and output `o`
    /// takes input `i` through offset `k` when `coord(i) = coord(o) + d_k * stride`.
    ///
    /// ```
    /// # use lode_sparse::{CoordSet, KernelMap};
    /// // Voxels z = 0, 1, 2 in a row: the middle one sees all three (offsets 12, 13, 14 are
    /// // d = (0, 0, -1), (0, 0, 0), (0, 0, 1)).
    /// let set = CoordSet::new(&[[0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 2]], 1)?;
    /// let map = KernelMap::submanifold(&set, 3)?;
    /// assert_eq!([12, 13, 14].map(|k| map.input_of(1, k)), [Some(0), Some(1), Some(2)]);
    /// assert_eq!(map.input_of(0, 12), None);
    /// assert_eq!(map.num_pairs(), 7);
    /// # Ok::<(), lode_sparse::SparseError>(())
    /// ```
    pub fn submanifold(set: &CoordSet, kernel: usize) -> Result<Self> {
        CENTRED.check("submanifold convolution", kernel)?;
        let kind = MapKind::Submanifold { kernel: kernel as u8 };
        let offsets = kernel_offsets(kernel);
        Ok(Self::build(kind, offsets, set, set, set.stride(), true))
    }

    /// Dilated submanifold convolution map (kernel 3): the outputs are the inputs, and output
    /// `o` takes input `i` through offset `k` when `coord(i) = coord(o) + d_k * dilation * s`.
    /// On a set holding every voxel of a grid this is the dense 3D convolution with dilation
    /// `dilation` and zero padding `dilation` (the SSCNet-style decoder of extension A);
    /// [`KernelMap::offsets`] returns the scaled offsets `d_k * dilation`.
    ///
    /// ```
    /// # use lode_sparse::{CoordSet, KernelMap};
    /// // Voxels z = 0, 2, 4: with dilation 2 the middle one sees both others.
    /// let set = CoordSet::new(&[[0, 0, 0, 0], [0, 0, 0, 2], [0, 0, 0, 4]], 1)?;
    /// let map = KernelMap::submanifold_dilated(&set, 3, 2)?;
    /// assert_eq!([12, 13, 14].map(|k| map.input_of(1, k)), [Some(0), Some(1), Some(2)]);
    /// assert_eq!(map.offsets()[14], [0, 0, 2]);
    /// assert_eq!(map.num_pairs(), 7);
    /// # Ok::<(), lode_sparse::SparseError>(())
    /// ```
    pub fn submanifold_dilated(set: &CoordSet, kernel: usize, dilation: usize) -> Result<Self> {
        THREE.check("dilated submanifold convolution", kernel)?;
        let Some(dil) = u8::try_from(dilation).ok().filter(|&d| d >= 1) else {
            return Err(SparseError::InvalidParameter {
                name: "dilation",
                reason: "must be 1..=255",
            });
        };
        let offsets: Vec<[i32; 3]> = kernel_offsets(kernel)
            .into_iter()
            .map(|d| d.map(|v| v * dil as i32))
            .collect();
        let kind = MapKind::SubmanifoldDilated {
            kernel: kernel as u8,
            dilation: dil,
        };
        // The scaled offsets are still centred (d_{K-1-k} = -d_k), so the map is its own mirror.
        Ok(Self::build(kind, offsets, set, set, set.stride(), true))
    }

    /// Convolution map at one stride from `input` onto another set `output` (kernel 1 or 3):
    /// output `o` takes input `i` through offset `k` when `coord(i) = coord(o) + d_k * s`. With
    /// `output` every voxel of a grid, this is the dense convolution of the input scattered
    /// into the grid (zero elsewhere), at the cost of the input's pairs only (extension A's
    /// first decoder convolution, from the input voxels onto the full grid).
    ///
    /// ```
    /// # use lode_sparse::{CoordSet, KernelMap};
    /// let input = CoordSet::new(&[[0, 0, 0, 1]], 1)?;
    /// let output = CoordSet::new(&[[0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 2], [0, 0, 0, 3]], 1)?;
    /// let map = KernelMap::onto(&input, &output, 3)?;
    /// // z = 0 reads z = 1 through d = (0, 0, 1) (offset 14), z = 2 through offset 12.
    /// assert_eq!([0, 1, 2, 3].map(|o| map.input_of(o, 14)), [Some(0), None, None, None]);
    /// assert_eq!(map.input_of(2, 12), Some(0));
    /// assert_eq!(map.num_pairs(), 3);
    /// # Ok::<(), lode_sparse::SparseError>(())
    /// ```
    pub fn onto(input: &CoordSet, output: &CoordSet, kernel: usize) -> Result<Self> {
        CENTRED.check("convolution onto given outputs", kernel)?;
        if input.stride() != output.stride() {
            return Err(SparseError::StrideMismatch {
                expected: output.stride(),
                actual: input.stride(),
            });
        }
        let kind = MapKind::Onto { kernel: kernel as u8 };
        let offsets = kernel_offsets(kernel);
        Ok(Self::build(kind, offsets, input, output, input.stride(), false))
    }

    /// Strided convolution map, stride 2, kernel 2 or 3. Returns the output set: the input
    /// coordinates floored to the new stride `2 s`. Output `o` takes input `i` through offset
    /// `k` when `coord(i) = coord(o) + d_k * s`.
    ///
    /// ```
    /// # use lode_sparse::{CoordSet, KernelMap};
    /// // Inputs z = 0, 1, 3 (stride 1) give outputs z = 0, 2 (stride 2).
    /// let set = CoordSet::new(&[[0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 3]], 1)?;
    /// let (out, map) = KernelMap::strided(&set, 2)?;
    /// assert_eq!(out.coords(), [[0, 0, 0, 0], [0, 0, 0, 2]]);
    /// assert_eq!(out.stride(), 2);
    /// // Kernel 2: offset 0 is d = (0, 0, 0), offset 1 is d = (0, 0, 1).
    /// assert_eq!((map.input_of(0, 0), map.input_of(0, 1)), (Some(0), Some(1)));
    /// assert_eq!((map.input_of(1, 0), map.input_of(1, 1)), (None, Some(2)));
    /// # Ok::<(), lode_sparse::SparseError>(())
    /// ```
    pub fn strided(input: &CoordSet, kernel: usize) -> Result<(CoordSet, Self)> {
        STRIDE_TWO.check("strided convolution", kernel)?;
        let (output, _) = input.downsample(2)?;
        let map = Self::strided_onto(input, &output, kernel)?;
        Ok((output, map))
    }

    /// The strided map onto an output set that is `input.downsample(2)` (the cache passes its
    /// cached copy).
    pub(crate) fn strided_onto(input: &CoordSet, output: &CoordSet, kernel: usize) -> Result<Self> {
        STRIDE_TWO.check("strided convolution", kernel)?;
        let kind = MapKind::Strided { kernel: kernel as u8 };
        let offsets = kernel_offsets(kernel);
        Ok(Self::build(kind, offsets, input, output, input.stride(), false))
    }

    /// Generative transposed convolution map, kernel 2 stride 2 (MinkowskiEngine's generative
    /// transposed convolution): every input voxel `u` at stride `2 s` creates its 8 children
    /// `u + d * s`, `d` in `{0, 1}^3`, and child `u + d_k * s` takes input `u` through offset
    /// `k`. Returns the output set (all children, stride `s`).
    ///
    /// ```
    /// # use lode_sparse::{CoordSet, KernelMap};
    /// let set = CoordSet::new(&[[0, 0, 0, 0]], 2)?;
    /// let (out, map) = KernelMap::generative_transposed(&set)?;
    /// assert_eq!(out.len(), 8);
    /// assert_eq!(out.coord(5), [0, 1, 0, 1]);
    /// // Child (1, 0, 1) = parent + d_5 with d_5 = (1, 0, 1).
    /// assert_eq!(map.input_of(5, 5), Some(0));
    /// assert_eq!(map.num_pairs(), 8);
    /// # Ok::<(), lode_sparse::SparseError>(())
    /// ```
    pub fn generative_transposed(input: &CoordSet) -> Result<(CoordSet, Self)> {
        let s2 = input.stride();
        if s2 % 2 != 0 {
            return Err(SparseError::InvalidParameter {
                name: "input stride",
                reason: "must be even: a transposed convolution goes from stride 2 s to s",
            });
        }
        let s = s2 / 2;
        let offsets = kernel_offsets(2);
        let keys: Vec<u64> = input
            .keys()
            .par_iter()
            .flat_map_iter(|&k| {
                offsets
                    .iter()
                    .map(move |d| k.wrapping_add(key_delta([d[0] * s, d[1] * s, d[2] * s])))
            })
            .collect();
        let output = CoordSet::from_keys_unsorted(keys, s);
        let mut map = Self::transposed_onto(input, &output, 2)?;
        map.kind = MapKind::GenerativeTransposed;
        Ok((output, map))
    }

    /// Transposed convolution map, stride 2 (kernel 2 or 3), from `input` at stride `2 s` onto
    /// given `targets` at stride `s`: target `o` takes input `i` through offset `k` when
    /// `coord(o) = coord(i) + d_k * s`. It is the adjoint of the [`KernelMap::strided`] map
    /// from `targets` to `input`: the same pairs with inputs and outputs swapped.
    ///
    /// ```
    /// # use lode_sparse::{CoordSet, KernelMap};
    /// let input = CoordSet::new(&[[0, 0, 0, 2]], 2)?;
    /// let targets = CoordSet::new(&[[0, 0, 0, 1], [0, 0, 0, 2], [0, 0, 0, 5]], 1)?;
    /// let map = KernelMap::transposed_onto(&input, &targets, 3)?;
    /// // Kernel 3: offset 12 is d = (0, 0, -1), 13 is d = 0; z = 5 is out of reach.
    /// assert_eq!(map.input_of(0, 12), Some(0));
    /// assert_eq!(map.input_of(1, 13), Some(0));
    /// assert_eq!(map.num_pairs(), 2);
    /// # Ok::<(), lode_sparse::SparseError>(())
    /// ```
    pub fn transposed_onto(input: &CoordSet, targets: &CoordSet, kernel: usize) -> Result<Self> {
        STRIDE_TWO.check("transposed convolution", kernel)?;
        check_stride(targets.stride())?;
        if input.stride() != 2 * targets.stride() {
            return Err(SparseError::StrideMismatch {
                expected: 2 * targets.stride(),
                actual: input.stride(),
            });
        }
        let kind = MapKind::TransposedOnto { kernel: kernel as u8 };
        let offsets = kernel_offsets(kernel);
        // Target `o` reads input `coord(o) - d_k * s`.
        let s = targets.stride();
        Ok(Self::build(kind, offsets, input, targets, -s, false))
    }

    /// The map from `input` onto `output` through `offsets`: output `o` takes input `i`
    /// through offset `k` when `coord(i) = coord(o) + offsets[k] * scale` (see
    /// [`build_table`]). `mirrored` maps (the outputs are the inputs, the offsets centred)
    /// keep no separate input table.
    fn build(
        kind: MapKind,
        offsets: Vec<[i32; 3]>,
        input: &CoordSet,
        output: &CoordSet,
        scale: i32,
        mirrored: bool,
    ) -> Self {
        let (out_table, pairs_per_offset) = build_table(output, input, &offsets, scale);
        let k = offsets.len();
        let in_table = (!mirrored).then(|| {
            let mut t = vec![NONE; input.len() * k];
            for (o, row) in out_table.chunks_exact(k).enumerate() {
                for (kk, &i) in row.iter().enumerate() {
                    if i != NONE {
                        t[i as usize * k + kk] = o as u32;
                    }
                }
            }
            t
        });
        Self {
            kind,
            offsets,
            in_len: input.len(),
            out_len: output.len(),
            in_id: input.id(),
            out_id: output.id(),
            in_stride: input.stride(),
            out_stride: output.stride(),
            out_table,
            in_table,
            pairs_per_offset,
            pair_lists: OnceLock::new(),
            attachments: Mutex::new(Vec::new()),
        }
    }

    pub(crate) fn set_kind(&mut self, kind: MapKind) {
        self.kind = kind;
    }

    /// The map type and kernel shape.
    pub fn kind(&self) -> MapKind {
        self.kind
    }

    /// Number of kernel offsets `K` (the first dimension of the weights).
    pub fn kernel_volume(&self) -> usize {
        self.offsets.len()
    }

    /// The kernel offsets in kernel order (see [`kernel_offsets`]), in units of the finer stride.
    pub fn offsets(&self) -> &[[i32; 3]] {
        &self.offsets
    }

    /// Number of input rows.
    pub fn in_len(&self) -> usize {
        self.in_len
    }

    /// Number of output rows.
    pub fn out_len(&self) -> usize {
        self.out_len
    }

    /// Identity of the input set.
    pub fn in_id(&self) -> u64 {
        self.in_id
    }

    /// Identity of the output set.
    pub fn out_id(&self) -> u64 {
        self.out_id
    }

    /// Tensor stride of the input set.
    pub fn in_stride(&self) -> i32 {
        self.in_stride
    }

    /// Tensor stride of the output set.
    pub fn out_stride(&self) -> i32 {
        self.out_stride
    }

    /// Number of (input, output) pairs for each kernel offset.
    pub fn pairs_per_offset(&self) -> &[usize] {
        &self.pairs_per_offset
    }

    /// Total number of pairs (a convolution costs `2 * pairs * C_in * C_out` FLOPs).
    pub fn num_pairs(&self) -> usize {
        self.pairs_per_offset.iter().sum()
    }

    /// The input row feeding output `o` through offset `k`, if any. Panics if `o` or `k` is
    /// out of range.
    pub fn input_of(&self, o: usize, k: usize) -> Option<usize> {
        let v = self.out_table[o * self.kernel_volume() + k];
        (v != NONE).then_some(v as usize)
    }

    /// The output row that input `i` feeds through offset `k`, if any. Panics if `i` or `k` is
    /// out of range.
    pub fn output_of(&self, i: usize, k: usize) -> Option<usize> {
        let v = self.in_table().get(i, k);
        (v != NONE).then_some(v as usize)
    }

    /// All pairs `(input row, output row, offset)`, ordered by offset, then output row.
    pub fn pairs(&self) -> Vec<(usize, usize, usize)> {
        let pl = self.pair_lists();
        let mut v = Vec::with_capacity(pl.pairs.len());
        for k in 0..self.kernel_volume() {
            for p in &pl.pairs[pl.starts[k]..pl.starts[k + 1]] {
                v.push((p[0] as usize, p[1] as usize, k));
            }
        }
        v
    }

    /// The pairs `[input row, output row]` of kernel offset `k`, ascending output row (each
    /// output row at most once): what a backend on another device uploads, one gather and
    /// one scatter index list per offset. Built on first use, then kept. Panics if `k` is not
    /// below [`KernelMap::kernel_volume`].
    ///
    /// ```
    /// # use lode_sparse::{CoordSet, KernelMap};
    /// let set = CoordSet::new(&[[0, 0, 0, 0], [0, 0, 0, 1]], 1)?;
    /// let map = KernelMap::submanifold(&set, 3)?;
    /// // Offset 13 is the centre: every voxel onto itself; offset 14 is +z.
    /// assert_eq!(map.offset_pairs(13), [[0, 0], [1, 1]]);
    /// assert_eq!(map.offset_pairs(14), [[1, 0]]);
    /// # Ok::<(), lode_sparse::SparseError>(())
    /// ```
    pub fn offset_pairs(&self, k: usize) -> &[[u32; 2]] {
        let pl = self.pair_lists();
        &pl.pairs[pl.starts[k]..pl.starts[k + 1]]
    }

    /// The value of type `T` kept with this map, made by `init` on first request: a backend
    /// keeps its device-resident copy of the tables here, so that it is built once per map
    /// and freed with it.
    pub fn attachment<T: Any + Send + Sync>(&self, init: impl FnOnce() -> T) -> Arc<T> {
        let mut a = self.attachments.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(t) = a.iter().find_map(|x| x.clone().downcast::<T>().ok()) {
            return t;
        }
        let t = Arc::new(init());
        a.push(t.clone());
        t
    }

    /// Checks that this map was built for these input and output sets.
    pub fn check_sets(&self, input: &CoordSet, output: &CoordSet) -> Result<()> {
        if input.id() != self.in_id || output.id() != self.out_id {
            return Err(SparseError::MapMismatch(
                "the coordinate sets are not the ones this map was built for",
            ));
        }
        Ok(())
    }

    pub(crate) fn out_table(&self) -> Table<'_> {
        Table {
            data: &self.out_table,
            k: self.kernel_volume(),
            mirrored: false,
        }
    }

    pub(crate) fn in_table(&self) -> Table<'_> {
        match &self.in_table {
            Some(t) => Table {
                data: t,
                k: self.kernel_volume(),
                mirrored: false,
            },
            None => Table {
                data: &self.out_table,
                k: self.kernel_volume(),
                mirrored: true,
            },
        }
    }

    pub(crate) fn pair_lists(&self) -> &PairLists {
        self.pair_lists.get_or_init(|| {
            let k = self.kernel_volume();
            let per: Vec<Vec<[u32; 2]>> = (0..k)
                .into_par_iter()
                .map(|kk| {
                    let mut v = Vec::with_capacity(self.pairs_per_offset[kk]);
                    for (o, row) in self.out_table.chunks_exact(k).enumerate() {
                        if row[kk] != NONE {
                            v.push([row[kk], o as u32]);
                        }
                    }
                    v
                })
                .collect();
            let mut starts = Vec::with_capacity(k + 1);
            starts.push(0);
            let mut pairs = Vec::with_capacity(self.num_pairs());
            for v in per {
                pairs.extend_from_slice(&v);
                starts.push(pairs.len());
            }
            PairLists { starts, pairs }
        })
    }

    pub(crate) fn check_features(
        &self,
        input: &[f32],
        weights: &[f32],
        cin: usize,
        cout: usize,
    ) -> Result<()> {
        check_len(
            "convolution input features (N_in x C_in)",
            self.in_len * cin,
            input.len(),
        )?;
        check_len(
            "convolution weights (K x C_in x C_out)",
            self.kernel_volume() * cin * cout,
            weights.len(),
        )
    }
}

/// The kernel sizes a map type supports, and the reason its error gives for the others.
struct KernelSizes {
    sizes: &'static [usize],
    reason: &'static str,
}

/// Centred kernels (submanifold and onto maps).
const CENTRED: KernelSizes = KernelSizes {
    sizes: &[1, 3],
    reason: "kernel must be 1 or 3",
};
/// Kernel 3 only (dilated maps).
const THREE: KernelSizes = KernelSizes {
    sizes: &[3],
    reason: "kernel must be 3",
};
/// The kernels of the stride-2 maps (strided and transposed).
const STRIDE_TWO: KernelSizes = KernelSizes {
    sizes: &[2, 3],
    reason: "kernel must be 2 or 3 (stride 2)",
};

impl KernelSizes {
    /// Fails with [`SparseError::UnsupportedKernel`] for `map` unless `kernel` is supported.
    fn check(&self, map: &'static str, kernel: usize) -> Result<()> {
        if self.sizes.contains(&kernel) {
            Ok(())
        } else {
            Err(SparseError::UnsupportedKernel {
                map,
                kernel,
                reason: self.reason,
            })
        }
    }
}

/// Fills a `(query.len(), K)` neighbour table: `table[q][k]` = row of `query[q] + delta_k` in
/// `target`, or `NONE`. `offsets` are the kernel offsets and `scale` turns them into voxels
/// (`delta_k = offsets[k] * scale`).
///
/// Both sets are sorted by (b, x, y, z), so each `(b, x, y)` column is a contiguous run of
/// rows ascending in z. The offsets form `n * n` groups that share `(dx, dy)`. Per group, the
/// target column of each query column is found by a merge join over the sorted column keys
/// (one forward-only cursor per group), and the z offsets of all the query voxels of the
/// column are then resolved by a merge walk along that target column. No hashing at all: every
/// access is a forward scan, which measured 2-3x faster than 27 hash probes per voxel on the
/// KITTI scans (the probes miss L2 at 0.05 m).
fn build_table(
    query: &CoordSet,
    target: &CoordSet,
    offsets: &[[i32; 3]],
    scale: i32,
) -> (Vec<u32>, Vec<usize>) {
    let k = offsets.len();
    let qcols = query.columns();
    let tcols = target.columns();
    let qkeys = query.keys();
    let tkeys = target.keys();
    // Groups of offsets sharing (dx, dy): the column delta and the (offset, dz) list by dz.
    let mut groups: Vec<(u64, Vec<(usize, i64)>)> = Vec::new();
    for (kk, d) in offsets.iter().enumerate() {
        let cd = key_delta([d[0] * scale, d[1] * scale, 0]);
        let dz = (d[2] * scale) as i64;
        match groups.iter_mut().find(|g| g.0 == cd) {
            Some(g) => g.1.push((kk, dz)),
            None => groups.push((cd, vec![(kk, dz)])),
        }
    }
    for g in &mut groups {
        g.1.sort_by_key(|e| e.1);
    }
    // Split the table at column boundaries into chunks of about TABLE_CHUNK_ROWS rows.
    let mut table = vec![NONE; query.len() * k];
    let mut chunks: Vec<(usize, usize, &mut [u32])> = Vec::new();
    let mut rest: &mut [u32] = &mut table;
    let ncols = qcols.keys.len();
    let mut c0 = 0;
    while c0 < ncols {
        let r0 = qcols.starts[c0] as usize;
        let mut c1 = c0 + 1;
        while c1 < ncols && (qcols.starts[c1] as usize) - r0 < TABLE_CHUNK_ROWS {
            c1 += 1;
        }
        let rows = qcols.starts[c1] as usize - r0;
        let (head, tail) = rest.split_at_mut(rows * k);
        chunks.push((c0, c1, head));
        rest = tail;
        c0 = c1;
    }
    let tck = &tcols.keys;
    // Pairs per offset are counted on the way (integers: the sum order does not matter).
    let counts = chunks
        .into_par_iter()
        .map_init(
            || vec![0usize; groups.len()],
            |cursor, (c0, c1, rows)| {
                let mut counts = vec![0usize; k];
                let base_row = qcols.starts[c0] as usize;
                // One merge cursor per group into the target's sorted column keys: query columns
                // ascend, so `query column + (dx, dy)` ascends too and each cursor only moves forward.
                for (g, (cd, _)) in groups.iter().enumerate() {
                    let first = qcols.keys[c0].wrapping_add(*cd);
                    cursor[g] = tck.partition_point(|&t| t < first);
                }
                for c in c0..c1 {
                    let (r0, r1) = (qcols.starts[c] as usize, qcols.starts[c + 1] as usize);
                    let ck = qcols.keys[c];
                    for (g, (cd, ks)) in groups.iter().enumerate() {
                        let want = ck.wrapping_add(*cd);
                        let mut tc = cursor[g];
                        while tc < tck.len() && tck[tc] < want {
                            tc += 1;
                        }
                        cursor[g] = tc;
                        if tc == tck.len() || tck[tc] != want {
                            continue;
                        }
                        let (t0, t1) = (tcols.starts[tc] as usize, tcols.starts[tc + 1] as usize);
                        let tz = |p: usize| z_field(tkeys[p]);
                        let dz_min = ks[0].1;
                        let mut p = t0;
                        for r in r0..r1 {
                            let qz = z_field(qkeys[r]);
                            while p < t1 && tz(p) < qz + dz_min {
                                p += 1;
                            }
                            let mut pp = p;
                            let row = &mut rows[(r - base_row) * k..][..k];
                            for &(kk, dz) in ks {
                                let want = qz + dz;
                                while pp < t1 && tz(pp) < want {
                                    pp += 1;
                                }
                                if pp < t1 && tz(pp) == want {
                                    row[kk] = pp as u32;
                                    counts[kk] += 1;
                                }
                            }
                        }
                    }
                }
                counts
            },
        )
        .reduce(
            || vec![0usize; k],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                a
            },
        );
    (table, counts)
}

/// A sparse average pooling map (kernel = stride = `factor`): every output cell is the mean of
/// the input voxels present in it (not of all `factor^3` positions).
#[derive(Debug, Clone)]
pub struct PoolMap {
    in_len: usize,
    in_id: u64,
    out_id: u64,
    /// For every input row, its output row.
    parent: Vec<u32>,
    /// `child_starts[o]..child_starts[o + 1]` index `children`.
    child_starts: Vec<u32>,
    /// Input rows grouped by output row, ascending within a group.
    children: Vec<u32>,
}

impl PoolMap {
    /// Average pooling with kernel = stride = `factor` (in units of the input stride). Returns
    /// the output set (input coordinates floored to stride `factor * s`) and the map.
    ///
    /// ```
    /// # use lode_sparse::{CoordSet, PoolMap};
    /// let set = CoordSet::new(&[[0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 5]], 1)?;
    /// let (out, pool) = PoolMap::new(&set, 4)?;
    /// assert_eq!(out.coords(), [[0, 0, 0, 0], [0, 0, 0, 4]]);
    /// assert_eq!(pool.forward(&[1.0, 3.0, 7.0], 1)?, [2.0, 7.0]);
    /// # Ok::<(), lode_sparse::SparseError>(())
    /// ```
    pub fn new(input: &CoordSet, factor: i32) -> Result<(CoordSet, Self)> {
        let (output, parent) = input.downsample(factor)?;
        let map = Self::with_parents(input, &output, parent);
        Ok((output, map))
    }

    /// The pooling map onto an output set that is `input.downsample(factor)` (the cache passes
    /// its cached copy).
    pub(crate) fn onto(input: &CoordSet, output: &CoordSet, factor: i32) -> Result<Self> {
        let s = input.stride() * factor;
        if output.stride() != s {
            return Err(SparseError::StrideMismatch {
                expected: s,
                actual: output.stride(),
            });
        }
        let okeys = output.keys();
        let parent = input
            .keys()
            .par_iter()
            .map(|&k| {
                let p = pack(crate::coords::floor_coord(unpack(k), s));
                okeys.binary_search(&p).map(|r| r as u32).map_err(|_| {
                    SparseError::MapMismatch("pooling output set is not the input's downsampled set")
                })
            })
            .collect::<Result<Vec<u32>>>()?;
        Ok(Self::with_parents(input, output, parent))
    }

    fn with_parents(input: &CoordSet, output: &CoordSet, parent: Vec<u32>) -> Self {
        let mut child_starts = vec![0u32; output.len() + 1];
        for &p in &parent {
            child_starts[p as usize + 1] += 1;
        }
        for o in 0..output.len() {
            child_starts[o + 1] += child_starts[o];
        }
        let mut fill = child_starts.clone();
        let mut children = vec![0u32; parent.len()];
        for (i, &p) in parent.iter().enumerate() {
            children[fill[p as usize] as usize] = i as u32;
            fill[p as usize] += 1;
        }
        Self {
            in_len: input.len(),
            in_id: input.id(),
            out_id: output.id(),
            parent,
            child_starts,
            children,
        }
    }

    /// Number of input rows.
    pub fn in_len(&self) -> usize {
        self.in_len
    }

    /// Number of output rows.
    pub fn out_len(&self) -> usize {
        self.child_starts.len() - 1
    }

    /// Identity of the input set.
    pub fn in_id(&self) -> u64 {
        self.in_id
    }

    /// Identity of the output set.
    pub fn out_id(&self) -> u64 {
        self.out_id
    }

    /// For every input row, its output row.
    pub fn parents(&self) -> &[u32] {
        &self.parent
    }

    /// The input rows pooled into output `o`, ascending.
    pub fn children(&self, o: usize) -> &[u32] {
        &self.children[self.child_starts[o] as usize..self.child_starts[o + 1] as usize]
    }

    /// For every output row, the number of input rows pooled into it.
    pub fn child_counts(&self) -> Vec<u32> {
        self.child_starts.windows(2).map(|w| w[1] - w[0]).collect()
    }

    /// `(out_len, C)` means of the `(in_len, C)` input features over each cell's voxels.
    pub fn forward(&self, input: &[f32], channels: usize) -> Result<Vec<f32>> {
        check_len(
            "pooling input features (N_in x C)",
            self.in_len * channels,
            input.len(),
        )?;
        let mut out = vec![0.0f32; self.out_len() * channels];
        if channels == 0 {
            return Ok(out);
        }
        out.par_chunks_mut(channels).enumerate().for_each(|(o, row)| {
            let ch = self.children(o);
            for &i in ch {
                let src = &input[i as usize * channels..][..channels];
                row.iter_mut().zip(src).for_each(|(a, b)| *a += b);
            }
            let inv = 1.0 / ch.len() as f32;
            row.iter_mut().for_each(|a| *a *= inv);
        });
        Ok(out)
    }

    /// `(in_len, C)` input gradient of [`PoolMap::forward`]: `grad_in[i] = grad_out[parent(i)] /
    /// count(parent(i))`.
    pub fn backward(&self, grad_out: &[f32], channels: usize) -> Result<Vec<f32>> {
        check_len(
            "pooling output gradient (N_out x C)",
            self.out_len() * channels,
            grad_out.len(),
        )?;
        let mut g = vec![0.0f32; self.in_len * channels];
        if channels == 0 {
            return Ok(g);
        }
        g.par_chunks_mut(channels)
            .zip(self.parent.par_iter())
            .for_each(|(row, &p)| {
                let p = p as usize;
                let n = self.child_starts[p + 1] - self.child_starts[p];
                let inv = 1.0 / n as f32;
                let src = &grad_out[p * channels..][..channels];
                row.iter_mut().zip(src).for_each(|(a, b)| *a = b * inv);
            });
        Ok(g)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_deltas_move_coordinates() {
        let c = [1, -5, 7, 100];
        let k = pack(c);
        assert_eq!(unpack(k.wrapping_add(key_delta([-3, 2, -200]))), [1, -8, 9, -100]);
    }

    #[test]
    fn kernel_offsets_order() {
        let o = kernel_offsets(3);
        assert_eq!(o[0], [-1, -1, -1]);
        assert_eq!(o[1], [-1, -1, 0]);
        assert_eq!(o[13], [0, 0, 0]);
        assert_eq!(kernel_offsets(2)[1], [0, 0, 1]);
        assert_eq!(kernel_offsets(1), vec![[0, 0, 0]]);
    }
}
