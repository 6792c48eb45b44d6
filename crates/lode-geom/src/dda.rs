//! Exact voxel traversal of a segment (Amanatides & Woo, "A Fast Voxel Traversal Algorithm
//! for Ray Tracing", Eurographics 1987).

use crate::VoxelGrid;

/// The voxels of a [`VoxelGrid`] that a segment passes through, in order from its start,
/// 6-connected (consecutive voxels share a face). Made by [`VoxelGrid::traverse`].
///
/// Arithmetic is in f64 so that long rays (tens of metres in 0.2 m voxels) step exactly. The
/// number of steps per axis is fixed up front from the start and end voxels, so the walk
/// always ends in the voxel that contains the (clipped) end point, whatever the rounding.
#[derive(Debug, Clone)]
pub struct VoxelTraversal {
    cur: [i64; 3],
    step: [i64; 3],
    t_next: [f64; 3],
    t_delta: [f64; 3],
    left: [u64; 3],
    /// False once the last voxel was returned (or for a segment that misses the grid).
    live: bool,
}

impl VoxelGrid {
    /// The voxels that the segment `from -> to` (metres, grid frame) passes through, from
    /// `from` towards `to`, including the voxels containing each end point when they lie in
    /// the grid. Parts of the segment outside the grid are skipped.
    pub fn traverse(&self, from: [f32; 3], to: [f32; 3]) -> VoxelTraversal {
        let a: [f64; 3] = from.map(f64::from);
        let b: [f64; 3] = to.map(f64::from);
        let d: [f64; 3] = std::array::from_fn(|k| b[k] - a[k]);
        let size = f64::from(self.voxel_size);
        let lo: [f64; 3] = self.origin.map(f64::from);
        let hi: [f64; 3] = std::array::from_fn(|k| lo[k] + self.dims[k] as f64 * size);
        let dead = VoxelTraversal {
            cur: [0; 3],
            step: [0; 3],
            t_next: [f64::INFINITY; 3],
            t_delta: [0.0; 3],
            left: [0; 3],
            live: false,
        };
        if !(a.iter().chain(b.iter()).all(|v| v.is_finite())) {
            return dead;
        }
        // Clip the parameter range [0, 1] to the grid box.
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for k in 0..3 {
            if d[k] == 0.0 {
                if a[k] < lo[k] || a[k] >= hi[k] {
                    return dead;
                }
                continue;
            }
            let ta = (lo[k] - a[k]) / d[k];
            let tb = (hi[k] - a[k]) / d[k];
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
        if t0 > t1 {
            return dead;
        }
        let voxel_at = |t: f64| -> [i64; 3] {
            std::array::from_fn(|k| {
                let p = a[k] + t * d[k];
                (((p - lo[k]) / size).floor() as i64).clamp(0, self.dims[k] as i64 - 1)
            })
        };
        let start = voxel_at(t0);
        let end = voxel_at(t1);
        let mut step = [0i64; 3];
        let mut t_next = [f64::INFINITY; 3];
        let mut t_delta = [f64::INFINITY; 3];
        let mut left = [0u64; 3];
        for k in 0..3 {
            left[k] = (end[k] - start[k]).unsigned_abs();
            if left[k] == 0 {
                continue;
            }
            step[k] = (end[k] - start[k]).signum();
            // The end voxel lies on the side the segment moves to, so d[k] has this sign.
            let boundary = if step[k] > 0 {
                lo[k] + (start[k] + 1) as f64 * size
            } else {
                lo[k] + start[k] as f64 * size
            };
            if d[k] != 0.0 {
                t_next[k] = (boundary - a[k]) / d[k];
                t_delta[k] = size / d[k].abs();
            } else {
                // Only reachable through rounding at a boundary: step this axis first.
                t_next[k] = t0;
                t_delta[k] = 0.0;
            }
        }
        VoxelTraversal {
            cur: start,
            step,
            t_next,
            t_delta,
            left,
            live: true,
        }
    }
}

impl Iterator for VoxelTraversal {
    type Item = [usize; 3];

    #[inline]
    fn next(&mut self) -> Option<[usize; 3]> {
        if !self.live {
            return None;
        }
        let out = self.cur.map(|c| c as usize);
        // Choose the axis whose boundary comes first among those with steps left.
        let mut axis = usize::MAX;
        let mut best = f64::INFINITY;
        for k in 0..3 {
            if self.left[k] > 0 && (axis == usize::MAX || self.t_next[k] < best) {
                axis = k;
                best = self.t_next[k];
            }
        }
        if axis == usize::MAX {
            self.live = false;
        } else {
            self.cur[axis] += self.step[axis];
            self.t_next[axis] += self.t_delta[axis];
            self.left[axis] -= 1;
        }
        Some(out)
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = if self.live {
            (self.left.iter().sum::<u64>() + 1) as usize
        } else {
            0
        };
        (n, Some(n))
    }
}

impl ExactSizeIterator for VoxelTraversal {}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    fn lcg(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*state >> 11) as f64) / (1u64 << 53) as f64
    }

    /// Whether the segment a -> b meets the box [lo, hi] (slab test, exact in f64).
    fn segment_meets_box(a: [f64; 3], b: [f64; 3], lo: [f64; 3], hi: [f64; 3]) -> bool {
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for k in 0..3 {
            let d = b[k] - a[k];
            if d == 0.0 {
                if a[k] < lo[k] || a[k] > hi[k] {
                    return false;
                }
                continue;
            }
            let ta = (lo[k] - a[k]) / d;
            let tb = (hi[k] - a[k]) / d;
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
        t0 <= t1
    }

    /// Brute force over every voxel: those whose box, shrunk (`eps < 0`) or grown
    /// (`eps > 0`) by `eps`, meets the segment.
    fn brute(g: &VoxelGrid, a: [f32; 3], b: [f32; 3], eps: f64) -> BTreeSet<[usize; 3]> {
        let s = f64::from(g.voxel_size);
        let a64 = a.map(f64::from);
        let b64 = b.map(f64::from);
        let mut out = BTreeSet::new();
        for i in 0..g.dims[0] {
            for j in 0..g.dims[1] {
                for k in 0..g.dims[2] {
                    let v = [i, j, k];
                    let lo: [f64; 3] =
                        std::array::from_fn(|q| f64::from(g.origin[q]) + v[q] as f64 * s - eps);
                    let hi: [f64; 3] = std::array::from_fn(|q| lo[q] + s + 2.0 * eps);
                    if segment_meets_box(a64, b64, lo, hi) {
                        out.insert(v);
                    }
                }
            }
        }
        out
    }

    /// DDA against brute force: every voxel the segment truly crosses (by more than a hair)
    /// is visited, every visited voxel is touched by the segment, the walk is 6-connected and
    /// visits no voxel twice.
    #[test]
    fn dda_equals_brute_force_on_random_segments() {
        let g = VoxelGrid {
            origin: [-0.7, 0.3, -0.45],
            voxel_size: 0.3,
            dims: [9, 7, 5],
        };
        let mut s = 99u64;
        let mut nonempty = 0;
        for n in 0..4000 {
            // Endpoints in a box a bit larger than the grid, so segments enter and leave it.
            let mut p = || -> [f32; 3] {
                std::array::from_fn(|k| {
                    let lo = g.origin[k] as f64 - 1.0;
                    let ext = g.dims[k] as f64 * g.voxel_size as f64 + 2.0;
                    (lo + lcg(&mut s) * ext) as f32
                })
            };
            let a = p();
            let mut b = p();
            if n % 10 == 0 {
                b[2] = a[2]; // axis-parallel cases
            }
            if n % 17 == 0 {
                b[0] = a[0];
                b[1] = a[1];
            }
            let got: Vec<[usize; 3]> = g.traverse(a, b).collect();
            let set: BTreeSet<_> = got.iter().copied().collect();
            assert_eq!(set.len(), got.len(), "voxel visited twice");
            for w in got.windows(2) {
                let dist: usize = (0..3).map(|k| w[0][k].abs_diff(w[1][k])).sum();
                assert_eq!(dist, 1, "walk is not 6-connected: {:?}", w);
            }
            let inner = brute(&g, a, b, -1e-5);
            let outer = brute(&g, a, b, 1e-5);
            assert!(
                inner.is_subset(&set),
                "missed voxels {:?}",
                inner.difference(&set).collect::<Vec<_>>()
            );
            assert!(
                set.is_subset(&outer),
                "extra voxels {:?}",
                set.difference(&outer).collect::<Vec<_>>()
            );
            if !set.is_empty() {
                nonempty += 1;
                // First voxel is the one nearest the start.
                if let Some(v) = g.voxel_of(a) {
                    assert_eq!(got[0], v);
                }
                if let Some(v) = g.voxel_of(b) {
                    assert_eq!(*got.last().unwrap(), v);
                }
            }
        }
        assert!(nonempty > 2000);
    }

    /// Dense sampling along the ray: every sampled point's voxel is visited.
    #[test]
    fn dda_contains_sampled_voxels_on_the_real_grid() {
        let g = VoxelGrid::SEMANTIC_KITTI;
        let mut s = 5u64;
        for _ in 0..300 {
            let a = [0.0f32, 0.0, 0.0];
            let b = [
                (lcg(&mut s) * 80.0 - 20.0) as f32,
                (lcg(&mut s) * 60.0 - 30.0) as f32,
                (lcg(&mut s) * 8.0 - 3.0) as f32,
            ];
            let set: BTreeSet<_> = g.traverse(a, b).collect();
            for i in 0..=4000 {
                let t = i as f32 / 4000.0;
                let p = std::array::from_fn(|k| a[k] + t * (b[k] - a[k]));
                if let Some(v) = g.voxel_of(p) {
                    // Points within a hair of a voxel boundary may round to the neighbour.
                    let near_boundary = (0..3).any(|k| {
                        let f = (p[k] - g.origin[k]) / g.voxel_size;
                        (f - f.round()).abs() < 1e-3
                    });
                    assert!(
                        set.contains(&v) || near_boundary,
                        "sample {p:?} in {v:?} not visited"
                    );
                }
            }
        }
    }

    #[test]
    fn degenerate_segments() {
        let g = VoxelGrid::SEMANTIC_KITTI;
        let p = [10.05, 0.05, 0.05];
        assert_eq!(g.traverse(p, p).collect::<Vec<_>>(), vec![g.voxel_of(p).unwrap()]);
        assert_eq!(g.traverse([-5.0, 0.0, 0.0], [-1.0, 0.0, 0.0]).count(), 0);
        assert_eq!(g.traverse([f32::NAN, 0.0, 0.0], [1.0, 0.0, 0.0]).count(), 0);
        // Straight along x through the whole grid: 256 voxels.
        assert_eq!(g.traverse([-1.0, 0.1, 0.1], [60.0, 0.1, 0.1]).len(), 256);
    }
}
