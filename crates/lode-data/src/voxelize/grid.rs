//! The voxel grid of one frame: label histograms, majority votes, and the original's
//! occlusion walks with their cache and visiting order.
//!
//! Voxels are indexed `(x * ny + y) * nz + z` (z fastest), the order of the output files.
//! The original indexes x fastest and caches the index of the occluding voxel; only two
//! facts about that index ever reach its output (is it -1, is it the voxel's own index), and
//! a voxel is its own occluder exactly when it is occupied, so a state per voxel
//! ([`UNSET`], [`VISIBLE`], [`OCCLUDED`]) carries the same information in a quarter of the
//! memory.

use super::config::GridSpec;
use super::float::trunc_to_i32;

/// Cache state: no walk has crossed the voxel in this pass (the original's -2).
pub(crate) const UNSET: i8 = -2;
/// The walk that crossed the voxel last left the grid or reached the viewpoint (-1).
pub(crate) const VISIBLE: i8 = -1;
/// The walk that crossed the voxel last met an occupied voxel (an index >= 0).
pub(crate) const OCCLUDED: i8 = 0;

/// The geometry of a grid and the visiting order of its occlusion passes.
#[derive(Debug, Clone)]
pub(crate) struct Geometry {
    pub spec: GridSpec,
    /// Voxel centres along each axis, rounded as the original's `voxel2position`.
    centres: [Vec<f32>; 3],
    /// Index step of +1 along each axis.
    strides: [isize; 3],
    /// The columns `x * ny + y` in the order a pass visits them (each column z = 0 .. nz),
    /// revisits included: shell o visits the plane x = nx-1-o, then the rows y = o and
    /// y = ny-1-o for x < nx-1-o.
    visits: Vec<u32>,
}

impl Geometry {
    pub fn new(spec: GridSpec) -> Geometry {
        let [nx, ny, nz] = spec.size;
        let res = spec.resolution;
        let centres = std::array::from_fn(|a| {
            (0..spec.size[a])
                .map(|i| ((spec.offset[a] + i as f32 * res) as f64 + 0.5 * res as f64) as f32)
                .collect()
        });
        let shells = nx.min((0.5 * ny as f64).ceil() as usize);
        let mut visits = Vec::new();
        for o in 0..shells {
            let x = nx - o - 1;
            visits.extend((0..ny).map(|y| (x * ny + y) as u32));
            for y in [o, ny - o - 1] {
                visits.extend((0..x).map(|x| (x * ny + y) as u32));
            }
        }
        Geometry {
            spec,
            centres,
            strides: [(ny * nz) as isize, nz as isize, 1],
            visits,
        }
    }

    pub fn len(&self) -> usize {
        self.spec.len()
    }

    /// Calls `f(x, y, z, index)` for every voxel of every column in [`Geometry::visits`] order
    /// (z = 0 .. nz within a column), revisits included: the order of an occlusion pass.
    #[inline(always)]
    fn for_each_pass_voxel(&self, mut f: impl FnMut(usize, usize, usize, usize)) {
        let nz = self.spec.size[2];
        let ny = self.spec.size[1];
        for vi in 0..self.visits.len() {
            let col = self.visits[vi] as usize;
            let (x, y) = (col / ny, col % ny);
            for z in 0..nz {
                f(x, y, z, col * nz + z);
            }
        }
    }

    /// Index of voxel (x, y, z).
    #[inline(always)]
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        (x * self.spec.size[1] + y) * self.spec.size[2] + z
    }

    /// The voxel of a point already in the frame's lidar frame, as the original's
    /// `VoxelGrid::insert` computes it (`floor((p - offset) / res)` in float), or `None`
    /// outside the grid.
    #[inline(always)]
    pub fn voxel_of(&self, p: [f32; 3]) -> Option<usize> {
        let mut v = [0usize; 3];
        for a in 0..3 {
            let i = trunc_to_i32(((p[a] - self.spec.offset[a]) / self.spec.resolution).floor());
            if i < 0 || i as usize >= self.spec.size[a] {
                return None;
            }
            v[a] = i as usize;
        }
        Some(self.index(v[0], v[1], v[2]))
    }
}

/// The per-pass constants of walks towards one viewpoint: per axis and per voxel coordinate,
/// the first crossing parameter and its increment, with the step and the "out" index.
struct Walks {
    /// Per axis and voxel coordinate, what a walk from there needs along that axis (one load
    /// per axis at the start of a walk).
    axes: [Vec<AxisWalk>; 3],
    /// The viewpoint's voxel (truncated towards zero, as the original's `position2voxel`),
    /// as an index when it lies in the grid: a walk stops on reaching it.
    end: Option<usize>,
}

/// A walk's constants along one axis.
#[derive(Debug, Clone, Copy)]
struct AxisWalk {
    /// Parameter of the first boundary crossing.
    next: f32,
    /// Parameter increment per crossing.
    delta: f32,
    /// Index change of one step (+-stride).
    index_step: isize,
    /// Steps along the axis until the walk ends there: at "out" (index 0 for a walk towards
    /// -axis, where it stops without testing; the size for +axis), or at -1 for a walk
    /// towards -axis that starts at index 0 (the original's bounds test).
    steps_left: u32,
}

impl Walks {
    fn new(g: &Geometry, endpoint: [f32; 3]) -> Walks {
        let res = g.spec.resolution;
        let half = 0.5 * res as f64;
        let mut w = Walks {
            axes: Default::default(),
            end: None,
        };
        for a in 0..3 {
            let stride = g.strides[a];
            for (i, &c) in g.centres[a].iter().enumerate() {
                let dir = endpoint[a] - c;
                // `dir < 0` is false for -0.0 and NaN, as in the original.
                w.axes[a].push(if dir < 0.0 {
                    AxisWalk {
                        next: (-half / dir as f64) as f32,
                        delta: -res / dir,
                        index_step: -stride,
                        steps_left: i.max(1) as u32,
                    }
                } else {
                    AxisWalk {
                        next: (half / dir as f64) as f32,
                        delta: res / dir,
                        index_step: stride,
                        steps_left: (g.spec.size[a] - i) as u32,
                    }
                });
            }
        }
        let e: [i32; 3] = std::array::from_fn(|a| trunc_to_i32((endpoint[a] - g.spec.offset[a]) / res));
        if (0..3).all(|a| e[a] >= 0 && (e[a] as usize) < g.spec.size[a]) {
            w.end = Some(g.index(e[0] as usize, e[1] as usize, e[2] as usize));
        }
        w
    }
}

/// Occupancy as one bit a voxel (256 KiB for SemanticKITTI's grid: it stays in the CPU's
/// cache while the walks jump across the grid).
#[derive(Debug, Clone)]
pub(crate) struct Occupancy {
    words: Vec<u64>,
}

impl Occupancy {
    pub fn from_bools(occupied: &[bool]) -> Self {
        let mut words = vec![0u64; occupied.len().div_ceil(64)];
        for (i, _) in occupied.iter().enumerate().filter(|(_, o)| **o) {
            words[i >> 6] |= 1 << (i & 63);
        }
        Occupancy { words }
    }

    #[inline(always)]
    fn get(&self, idx: usize) -> bool {
        (self.words[idx >> 6] >> (idx & 63)) & 1 != 0
    }
}

/// Scratch state of the occlusion passes of one frame.
pub(crate) struct Occlusion<'g> {
    g: &'g Geometry,
    /// One walk's traversed voxels.
    traversed: Vec<u32>,
    /// `occludedBy_`: the last walk result of every voxel in the current pass.
    cache: Vec<i8>,
}

impl<'g> Occlusion<'g> {
    pub fn new(g: &'g Geometry) -> Self {
        Occlusion {
            g,
            traversed: Vec::with_capacity(4 * g.spec.size.iter().sum::<usize>()),
            cache: vec![UNSET; g.len()],
        }
    }

    /// `updateOcclusions()`: the walks towards the frame's own origin. Returns the occlusion
    /// state of every voxel ([`VISIBLE`] or [`OCCLUDED`]; an occupied voxel occludes itself).
    pub fn occlusions(&mut self, occupied: &Occupancy) -> Vec<i8> {
        let walks = Walks::new(self.g, [0.0; 3]);
        self.cache.fill(UNSET);
        let mut occl = vec![VISIBLE; self.g.len()];
        self.g.for_each_pass_voxel(|x, y, z, idx| {
            if self.cache[idx] == UNSET {
                self.cache[idx] = self.walk(occupied, &walks, [x, y, z], idx);
            }
            occl[idx] = self.cache[idx];
        });
        occl
    }

    /// `updateInvalid(viewpoint)`: voxels still occluded in `invalid` that the walk towards
    /// `viewpoint` finds visible become [`VISIBLE`].
    pub fn update_invalid(&mut self, occupied: &Occupancy, invalid: &mut [i8], viewpoint: [f32; 3]) {
        let walks = Walks::new(self.g, viewpoint);
        self.cache.fill(UNSET);
        self.g.for_each_pass_voxel(|x, y, z, idx| {
            if invalid[idx] == VISIBLE {
                return;
            }
            if self.cache[idx] == UNSET {
                self.cache[idx] = self.walk(occupied, &walks, [x, y, z], idx);
            }
            if self.cache[idx] == VISIBLE {
                invalid[idx] = VISIBLE;
            }
        });
    }

    /// `occludedBy(voxel, viewpoint)`: an Amanatides-Woo walk from the voxel's centre; every
    /// voxel it crosses takes its result in the cache.
    #[inline]
    fn walk(&mut self, occupied: &Occupancy, w: &Walks, start: [usize; 3], start_idx: usize) -> i8 {
        let [x, y, z] = start;
        let (a0, a1, a2) = (w.axes[0][x], w.axes[1][y], w.axes[2][z]);
        let (mut n0, mut n1, mut n2) = (a0.next, a1.next, a2.next);
        let (d0, d1, d2) = (a0.delta, a1.delta, a2.delta);
        let (s0, s1, s2) = (a0.index_step, a1.index_step, a2.index_step);
        let (mut l0, mut l1, mut l2) = (a0.steps_left, a1.steps_left, a2.steps_left);
        let end = w.end.unwrap_or(usize::MAX);
        let mut idx = start_idx;
        self.traversed.clear();
        // Three named axes instead of arrays indexed by the chosen axis: the crossing
        // parameters stay in registers (measured 2x faster than the array form).
        let result = loop {
            if occupied.get(idx) {
                break OCCLUDED;
            }
            self.traversed.push(idx as u32);
            // The original's table {2, 1, 2, 1, 2, 2, 0, 0} on
            // bits = (t0 < t1) << 2 | (t0 < t2) << 1 | (t1 < t2), spelled out.
            let (lt01, lt02, lt12) = (n0 < n1, n0 < n2, n1 < n2);
            let left = if lt01 & lt02 {
                n0 += d0;
                idx = idx.wrapping_add_signed(s0);
                l0 -= 1;
                l0
            } else if !lt01 & lt12 {
                n1 += d1;
                idx = idx.wrapping_add_signed(s1);
                l1 -= 1;
                l1
            } else {
                n2 += d2;
                idx = idx.wrapping_add_signed(s2);
                l2 -= 1;
                l2
            };
            // Out of the grid, or "out" reached (index 0 of a walk towards -axis, which is
            // not tested), or the viewpoint's voxel.
            if left == 0 || idx == end {
                break VISIBLE;
            }
        };
        for &t in &self.traversed {
            self.cache[t as usize] = result;
        }
        result
    }
}

/// Label histograms of the points inserted into a grid, gathered as `(voxel, label)` keys.
#[derive(Debug, Default)]
pub(crate) struct Histogram {
    keys: Vec<u64>,
}

impl Histogram {
    pub fn with_capacity(n: usize) -> Self {
        Histogram {
            keys: Vec::with_capacity(n),
        }
    }

    #[inline(always)]
    pub fn insert(&mut self, voxel: usize, label: u16) {
        self.keys.push((voxel as u64) << 16 | label as u64);
    }

    /// Occupancy (any point) and the majority label of every voxel: labels in ascending id,
    /// a label replaces the best only with a strictly larger count (ties go to the smaller
    /// id); an empty voxel is 0.
    pub fn finish(mut self, len: usize) -> (Vec<bool>, Vec<u16>) {
        self.keys.sort_unstable();
        let mut occupied = vec![false; len];
        let mut labels = vec![0u16; len];
        let mut best_count = 0usize;
        let mut i = 0;
        while i < self.keys.len() {
            let key = self.keys[i];
            let mut j = i + 1;
            while j < self.keys.len() && self.keys[j] == key {
                j += 1;
            }
            let voxel = (key >> 16) as usize;
            let label = (key & 0xFFFF) as u16;
            if !occupied[voxel] {
                occupied[voxel] = true;
                best_count = 0;
            }
            if j - i > best_count {
                best_count = j - i;
                labels[voxel] = label;
            }
            i = j;
        }
        (occupied, labels)
    }
}
