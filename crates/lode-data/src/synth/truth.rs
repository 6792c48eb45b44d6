//! Completion ground truth, made the way SemanticKITTI's voxelizer makes it.
//!
//! For a frame: the labelled points of a window of scans are moved into the frame's lidar
//! frame and voxelised in the 256 x 256 x 32 grid; each voxel takes its majority label (ties:
//! the smallest id); points of moving classes count only from the frame's own scan, so moving
//! objects leave no smears. Visibility follows the voxelizer's `occludedBy`: a voxel is seen
//! from a viewpoint when the line of sight from the viewpoint reaches it without passing an
//! occupied voxel. `.occluded` is "not seen from the frame's own viewpoint" (occupied voxels
//! included, as in the real files); `.invalid` is "empty and not seen from any viewpoint of
//! the window". Lines of sight are walked with the exact Amanatides-Woo traversal, one line
//! from the viewpoint to the centre of every voxel on the grid's boundary, so every voxel
//! lies on some line.

use lode_geom::{Transform, VoxelGrid};
use rayon::prelude::*;

use super::classes::is_moving;
use super::config::{InvalidMode, TruthConfig};
use super::sensor::SimScan;

/// A dense bit set over the grid's linear voxel indices.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VoxelBits {
    words: Vec<u64>,
    len: usize,
}

impl VoxelBits {
    /// All clear.
    pub fn new(len: usize) -> Self {
        Self {
            words: vec![0; len.div_ceil(64)],
            len,
        }
    }

    /// Whether voxel `k` is set.
    #[inline]
    pub fn get(&self, k: usize) -> bool {
        self.words[k >> 6] >> (k & 63) & 1 == 1
    }

    /// Sets voxel `k`.
    #[inline]
    pub fn set(&mut self, k: usize) {
        self.words[k >> 6] |= 1 << (k & 63);
    }

    /// Bitwise OR in place.
    pub fn or(&mut self, o: &VoxelBits) {
        for (a, b) in self.words.iter_mut().zip(&o.words) {
            *a |= *b;
        }
    }

    /// Number of set voxels.
    pub fn count(&self) -> usize {
        self.words.iter().map(|w| w.count_ones() as usize).sum()
    }

    /// As one bool per voxel (the writers' format).
    pub fn to_bools(&self) -> Vec<bool> {
        (0..self.len).map(|k| self.get(k)).collect()
    }
}

/// The four voxel files of a frame, in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameTruth {
    /// `.bin`: the frame's own scan voxelised.
    pub input: Vec<bool>,
    /// `.label`: raw class id per voxel, 0 = empty.
    pub labels: Vec<u16>,
    /// `.invalid`.
    pub invalid: Vec<bool>,
    /// `.occluded`.
    pub occluded: Vec<bool>,
}

/// A scan of the window with its sensor-to-world pose.
#[derive(Debug, Clone, Copy)]
pub struct WindowScan<'a> {
    /// Scan index relative to the frame (0 = the frame itself).
    pub offset: isize,
    /// Sensor-to-world pose.
    pub pose: &'a Transform,
    /// The scan.
    pub scan: &'a SimScan,
}

/// Computes the frame's ground truth from the scans of its window (which must include the
/// frame itself, `offset == 0`).
pub fn frame_truth(window: &[WindowScan<'_>], cfg: &TruthConfig) -> FrameTruth {
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let own = window
        .iter()
        .find(|w| w.offset == 0)
        .expect("frame_truth: the window must contain the frame itself");
    let to_frame = own.pose.inverse();

    // Input: the frame's own scan.
    let mut input = vec![false; grid.len()];
    for p in &own.scan.points {
        if let Some(v) = grid.voxel_of(*p) {
            input[grid.linear(v)] = true;
        }
    }

    // Label votes: (voxel << 16 | label), sorted; a run of equal voxels is one histogram.
    let transforms: Vec<[[f32; 4]; 3]> = window.iter().map(|w| to_f32(&(to_frame * *w.pose))).collect();
    let mut keys: Vec<u64> = window
        .par_iter()
        .zip(transforms.par_iter())
        .flat_map_iter(|(w, m)| {
            let own_scan = w.offset == 0;
            w.scan
                .points
                .iter()
                .zip(&w.scan.semantic)
                .filter_map(move |(p, &label)| {
                    if label == 0 || (!own_scan && is_moving(label)) {
                        return None;
                    }
                    let v = grid.voxel_of(apply(m, *p))?;
                    Some(((grid.linear(v) as u64) << 16) | u64::from(label))
                })
        })
        .collect();
    keys.par_sort_unstable();
    let mut labels = vec![0u16; grid.len()];
    let mut occupied = VoxelBits::new(grid.len());
    let mut i = 0;
    while i < keys.len() {
        let voxel = (keys[i] >> 16) as usize;
        let (mut best, mut best_n) = (0u16, 0usize);
        while i < keys.len() && (keys[i] >> 16) as usize == voxel {
            let label = (keys[i] & 0xFFFF) as u16;
            let mut n = 0;
            while i < keys.len() && keys[i] == ((voxel as u64) << 16 | u64::from(label)) {
                n += 1;
                i += 1;
            }
            // Strictly greater: ties keep the smaller id (keys are sorted by label).
            if n > best_n {
                best = label;
                best_n = n;
            }
        }
        labels[voxel] = best;
        occupied.set(voxel);
    }

    // Visibility from the frame's own viewpoint and from the window's viewpoints.
    let own_vis = line_of_sight(&grid, [0.0; 3], &occupied);
    let seen = match cfg.invalid {
        InvalidMode::LineOfSight => {
            let stride = cfg.visibility_stride.max(1) as isize;
            let views: Vec<[f32; 3]> = window
                .iter()
                .filter(|w| w.offset != 0 && w.offset.rem_euclid(stride) == 0)
                .map(|w| {
                    let t = (to_frame * *w.pose).translation();
                    t.map(|v| v as f32)
                })
                .collect();
            let mut seen = views
                .par_iter()
                .map(|&p| line_of_sight(&grid, p, &occupied))
                .reduce(
                    || VoxelBits::new(grid.len()),
                    |mut a, b| {
                        a.or(&b);
                        a
                    },
                );
            seen.or(&own_vis);
            seen
        }
        InvalidMode::SensorRays => window
            .par_iter()
            .zip(transforms.par_iter())
            .map(|(w, m)| {
                let o = apply(m, [0.0; 3]);
                let mut bits = VoxelBits::new(grid.len());
                for p in &w.scan.points {
                    for v in grid.traverse(o, apply(m, *p)) {
                        bits.set(grid.linear(v));
                    }
                }
                bits
            })
            .reduce(
                || VoxelBits::new(grid.len()),
                |mut a, b| {
                    a.or(&b);
                    a
                },
            ),
    };
    let invalid = (0..grid.len())
        .map(|k| !occupied.get(k) && !seen.get(k))
        .collect();
    let occluded = (0..grid.len()).map(|k| !own_vis.get(k)).collect();
    FrameTruth {
        input,
        labels,
        invalid,
        occluded,
    }
}

/// Voxels reached from viewpoint `p` (grid frame) before any occupied voxel, along the lines
/// from `p` to the centres of all boundary voxels of the grid. Occupied voxels themselves are
/// never "reached" (as in the voxelizer, an occupied voxel occludes itself).
pub fn line_of_sight(grid: &VoxelGrid, p: [f32; 3], occupied: &VoxelBits) -> VoxelBits {
    let [nx, ny, nz] = grid.dims;
    let mut targets: Vec<[usize; 3]> = Vec::with_capacity(2 * (nx * ny + ny * nz + nx * nz));
    for x in 0..nx {
        for y in 0..ny {
            targets.push([x, y, 0]);
            targets.push([x, y, nz - 1]);
        }
    }
    for z in 1..nz - 1 {
        for x in 0..nx {
            targets.push([x, 0, z]);
            targets.push([x, ny - 1, z]);
        }
        for y in 1..ny - 1 {
            targets.push([0, y, z]);
            targets.push([nx - 1, y, z]);
        }
    }
    targets
        .par_chunks(4096)
        .map(|chunk| {
            let mut vis = VoxelBits::new(grid.len());
            for &t in chunk {
                for v in grid.traverse(p, grid.voxel_centre(t)) {
                    let k = grid.linear(v);
                    if occupied.get(k) {
                        break;
                    }
                    vis.set(k);
                }
            }
            vis
        })
        .reduce(
            || VoxelBits::new(grid.len()),
            |mut a, b| {
                a.or(&b);
                a
            },
        )
}

fn to_f32(t: &Transform) -> [[f32; 4]; 3] {
    std::array::from_fn(|r| std::array::from_fn(|c| t.m[r][c] as f32))
}

#[inline]
fn apply(m: &[[f32; 4]; 3], p: [f32; 3]) -> [f32; 3] {
    std::array::from_fn(|r| m[r][0] * p[0] + m[r][1] * p[1] + m[r][2] * p[2] + m[r][3])
}
