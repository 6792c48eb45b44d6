//! The axis-aligned voxel grid of the semantic scene completion benchmark.

/// An axis-aligned voxel grid: `dims` voxels of edge `voxel_size` metres from `origin`.
///
/// Voxel `[i, j, k]` covers `origin + [i, j, k] * voxel_size` to one voxel further; its
/// linear index in SemanticKITTI's files is `i * dims[1] * dims[2] + j * dims[2] + k` (z fastest).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoxelGrid {
    /// Lower corner of voxel `[0, 0, 0]`, in metres, in the scan's lidar frame.
    pub origin: [f32; 3],
    /// Edge length of a voxel in metres.
    pub voxel_size: f32,
    /// Number of voxels along x, y, z.
    pub dims: [usize; 3],
}

impl VoxelGrid {
    /// SemanticKITTI's completion grid: x 0..51.2 m forward, y -25.6..25.6 m, z -2.0..4.4 m,
    /// 0.2 m voxels, 256 x 256 x 32.
    pub const SEMANTIC_KITTI: Self = Self {
        origin: [0.0, -25.6, -2.0],
        voxel_size: 0.2,
        dims: [256, 256, 32],
    };

    /// SemanticKITTI's completion volume at another voxel size (256 x 256 x 32 at 0.2 m,
    /// 1024 x 1024 x 128 at 0.05 m).
    pub fn semantic_kitti_at(voxel_size: f32) -> Self {
        let n = |len: f32| (len / voxel_size).round() as usize;
        Self {
            voxel_size,
            dims: [n(51.2), n(51.2), n(6.4)],
            ..Self::SEMANTIC_KITTI
        }
    }

    /// Total number of voxels.
    pub const fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// Whether the grid has no voxels.
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Linear index of voxel `v` (z fastest), as in SemanticKITTI's files.
    #[inline]
    pub const fn linear(&self, v: [usize; 3]) -> usize {
        (v[0] * self.dims[1] + v[1]) * self.dims[2] + v[2]
    }

    /// Voxel of a linear index; inverse of [`VoxelGrid::linear`].
    #[inline]
    pub const fn unlinear(&self, k: usize) -> [usize; 3] {
        let z = k % self.dims[2];
        let y = (k / self.dims[2]) % self.dims[1];
        let x = k / (self.dims[2] * self.dims[1]);
        [x, y, z]
    }

    /// The voxel that contains point `p` (metres), or `None` outside the grid or for a
    /// non-finite point.
    #[inline]
    pub fn voxel_of(&self, p: [f32; 3]) -> Option<[usize; 3]> {
        let mut v = [0usize; 3];
        for a in 0..3 {
            let f = ((p[a] - self.origin[a]) / self.voxel_size).floor();
            // `(0.0..dims).contains` is false for NaN too.
            if !(0.0..self.dims[a] as f32).contains(&f) {
                return None;
            }
            v[a] = f as usize;
        }
        Some(v)
    }

    /// Centre of voxel `v` in metres.
    #[inline]
    pub fn voxel_centre(&self, v: [usize; 3]) -> [f32; 3] {
        std::array::from_fn(|a| self.origin[a] + (v[a] as f32 + 0.5) * self.voxel_size)
    }

    /// Upper corner of the grid in metres.
    pub fn max_corner(&self) -> [f32; 3] {
        std::array::from_fn(|a| self.origin[a] + self.dims[a] as f32 * self.voxel_size)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_matches_semantickitti_layout() {
        let g = VoxelGrid::SEMANTIC_KITTI;
        assert_eq!(g.len(), 2_097_152);
        assert_eq!(g.linear([1, 0, 0]), 8192);
        assert_eq!(g.linear([0, 1, 0]), 32);
        assert_eq!(g.linear([0, 0, 1]), 1);
        for k in [0, 1, 31, 32, 8191, 8192, 2_097_151] {
            assert_eq!(g.linear(g.unlinear(k)), k);
        }
    }

    #[test]
    fn semantic_kitti_at_0_2_m_is_the_benchmark_grid() {
        assert_eq!(VoxelGrid::semantic_kitti_at(0.2), VoxelGrid::SEMANTIC_KITTI);
        assert_eq!(VoxelGrid::semantic_kitti_at(0.05).dims, [1024, 1024, 128]);
    }

    #[test]
    fn voxel_of_bounds_and_nan() {
        let g = VoxelGrid::SEMANTIC_KITTI;
        assert_eq!(g.voxel_of([0.0, -25.6, -2.0]), Some([0, 0, 0]));
        assert_eq!(g.voxel_of([51.19, 25.59, 4.39]), Some([255, 255, 31]));
        assert_eq!(g.voxel_of([51.2, 0.0, 0.0]), None);
        assert_eq!(g.voxel_of([-0.01, 0.0, 0.0]), None);
        assert_eq!(g.voxel_of([f32::NAN, 0.0, 0.0]), None);
        assert_eq!(g.voxel_of([f32::INFINITY, 0.0, 0.0]), None);
    }
}
