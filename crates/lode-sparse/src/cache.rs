//! Kernel maps reused across layers, keyed by coordinate-set identity and kernel shape.

use std::sync::{Arc, Mutex, MutexGuard};

use rustc_hash::FxHashMap;

use crate::coords::CoordSet;
use crate::error::Result;
use crate::map::{KernelMap, MapKind, PoolMap};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Derived {
    /// `downsample(factor)` of a set: strided-conv outputs (factor 2) and pooling outputs.
    Down(i32),
    /// The 8 children of every voxel: generative transposed-conv outputs.
    Children,
}

/// A coordinate manager in the spirit of MinkowskiEngine's: it hands out kernel maps and
/// derived coordinate sets, building each once per (input set, output set, map kind).
///
/// Layers that share coordinates (every submanifold conv of a U-Net level) share one map;
/// the strided conv k2 and the pooling k2 of one set share one output set, so everything
/// built on that output shares maps too. Sets are identified by [`CoordSet::id`], which a
/// clone keeps. Thread-safe; maps are built outside the lock.
#[derive(Debug, Default)]
pub struct KernelMapCache {
    maps: Mutex<FxHashMap<(u64, u64, MapKind), Arc<KernelMap>>>,
    sets: Mutex<FxHashMap<(u64, Derived), Arc<CoordSet>>>,
    pools: Mutex<FxHashMap<(u64, i32), Arc<PoolMap>>>,
}

/// The kernel size as stored in [`MapKind`]; sizes that do not fit are rejected by the map
/// builders anyway, so map them to 0 (never a valid size) instead of truncating onto a valid one.
fn k8(kernel: usize) -> u8 {
    u8::try_from(kernel).unwrap_or(0)
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding the lock cannot leave a half-inserted entry, so poison is harmless.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl KernelMapCache {
    /// An empty cache.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of cached kernel maps.
    pub fn len(&self) -> usize {
        lock(&self.maps).len()
    }

    /// Whether no kernel map is cached.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Drops every cached map and set (call between scenes).
    pub fn clear(&self) {
        lock(&self.maps).clear();
        lock(&self.sets).clear();
        lock(&self.pools).clear();
    }

    fn map(
        &self,
        key: (u64, u64, MapKind),
        build: impl FnOnce() -> Result<KernelMap>,
    ) -> Result<Arc<KernelMap>> {
        if let Some(m) = lock(&self.maps).get(&key) {
            return Ok(m.clone());
        }
        let m = Arc::new(build()?);
        Ok(lock(&self.maps).entry(key).or_insert(m).clone())
    }

    fn set(&self, key: (u64, Derived), build: impl FnOnce() -> Result<CoordSet>) -> Result<Arc<CoordSet>> {
        if let Some(s) = lock(&self.sets).get(&key) {
            return Ok(s.clone());
        }
        let s = Arc::new(build()?);
        Ok(lock(&self.sets).entry(key).or_insert(s).clone())
    }

    /// The submanifold map of `set` (see [`KernelMap::submanifold`]).
    pub fn submanifold(&self, set: &CoordSet, kernel: usize) -> Result<Arc<KernelMap>> {
        let kind = MapKind::Submanifold { kernel: k8(kernel) };
        self.map((set.id(), set.id(), kind), || KernelMap::submanifold(set, kernel))
    }

    /// The map from `input` onto `output` at one stride (see [`KernelMap::onto`]).
    pub fn onto(&self, input: &CoordSet, output: &CoordSet, kernel: usize) -> Result<Arc<KernelMap>> {
        let kind = MapKind::Onto { kernel: k8(kernel) };
        self.map((input.id(), output.id(), kind), || {
            KernelMap::onto(input, output, kernel)
        })
    }

    /// The dilated submanifold map of `set` (see [`KernelMap::submanifold_dilated`]).
    pub fn submanifold_dilated(
        &self,
        set: &CoordSet,
        kernel: usize,
        dilation: usize,
    ) -> Result<Arc<KernelMap>> {
        let kind = MapKind::SubmanifoldDilated {
            kernel: k8(kernel),
            dilation: k8(dilation),
        };
        self.map((set.id(), set.id(), kind), || {
            KernelMap::submanifold_dilated(set, kernel, dilation)
        })
    }

    /// The strided (stride 2) map of `input` and its output set (see [`KernelMap::strided`]).
    pub fn strided(&self, input: &CoordSet, kernel: usize) -> Result<(Arc<CoordSet>, Arc<KernelMap>)> {
        let out = self.set((input.id(), Derived::Down(2)), || Ok(input.downsample(2)?.0))?;
        let kind = MapKind::Strided { kernel: k8(kernel) };
        let map = self.map((input.id(), out.id(), kind), || {
            KernelMap::strided_onto(input, &out, kernel)
        })?;
        Ok((out, map))
    }

    /// The generative transposed map of `input` and its output set (see
    /// [`KernelMap::generative_transposed`]).
    pub fn generative_transposed(&self, input: &CoordSet) -> Result<(Arc<CoordSet>, Arc<KernelMap>)> {
        let out = self.set((input.id(), Derived::Children), || {
            Ok(KernelMap::generative_transposed(input)?.0)
        })?;
        let map = self.map((input.id(), out.id(), MapKind::GenerativeTransposed), || {
            let mut m = KernelMap::transposed_onto(input, &out, 2)?;
            m.set_kind(MapKind::GenerativeTransposed);
            Ok(m)
        })?;
        Ok((out, map))
    }

    /// The transposed map from `input` onto `targets` (see [`KernelMap::transposed_onto`]).
    pub fn transposed_onto(
        &self,
        input: &CoordSet,
        targets: &CoordSet,
        kernel: usize,
    ) -> Result<Arc<KernelMap>> {
        let kind = MapKind::TransposedOnto { kernel: k8(kernel) };
        self.map((input.id(), targets.id(), kind), || {
            KernelMap::transposed_onto(input, targets, kernel)
        })
    }

    /// The average-pooling map of `input` and its output set (see [`PoolMap::new`]).
    pub fn avg_pool(&self, input: &CoordSet, factor: i32) -> Result<(Arc<CoordSet>, Arc<PoolMap>)> {
        let out = self.set((input.id(), Derived::Down(factor)), || {
            Ok(input.downsample(factor)?.0)
        })?;
        if let Some(p) = lock(&self.pools).get(&(input.id(), factor)) {
            return Ok((out, p.clone()));
        }
        let p = Arc::new(PoolMap::onto(input, &out, factor)?);
        let p = lock(&self.pools).entry((input.id(), factor)).or_insert(p).clone();
        Ok((out, p))
    }
}
