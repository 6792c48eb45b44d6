//! Training samples of the reference recipe (the reference code, AIR-DISCOVER/LODE): on-surface points with
//! PCA normals, off-surface points, and the rotation augmentation, from a frame's voxel files.

use lode_geom::{NormalOrientation, VoxelGrid, pca_normals};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::borrow::Cow;

use crate::voxels::{VOLUME_VOXELS, VoxelFrame};

/// How training normals are oriented.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum NormalOrient {
    /// `n_z >= 0` (the reference).
    #[default]
    PositiveZ,
    /// Towards the sensor, which sits at the origin of the frame's lidar coordinates.
    Sensor,
}

impl NormalOrient {
    /// The orientation [`pca_normals`] takes, for points whose sensor sits at `sensor` in
    /// their coordinates: the one mapping of the configuration's choice to the geometry's.
    pub fn with_sensor_at(self, sensor: [f32; 3]) -> NormalOrientation {
        match self {
            Self::PositiveZ => NormalOrientation::PositiveZ,
            Self::Sensor => NormalOrientation::Towards(sensor),
        }
    }
}

/// Counts and options of the sample recipe; the defaults are the reference's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SampleConfig {
    /// On-surface points: centres of ground-truth voxels with label != 0, drawn with
    /// replacement.
    pub on_surface: usize,
    /// Off-surface points drawn uniformly in the grid's normalised box.
    pub off_uniform: usize,
    /// Off-surface points at centres of label-0 voxels.
    pub off_empty: usize,
    /// Neighbours of the PCA normal estimate.
    pub normal_neighbours: usize,
    /// Normal orientation.
    pub normal_orient: NormalOrient,
    /// Maximal rotation of the augmentation, whole degrees (0 disables it).
    pub max_rotation_deg: i32,
    /// The ground truth is only partly known (not the reference; for data such as
    /// `semantickitti-proxy`, where a real frame's later scans tell the surfaces they saw and
    /// the space their rays crossed): `.invalid` voxels are then *unknown*, not merely
    /// unscored. Off-surface centres are drawn only from valid label-0 voxels, and the
    /// pruning loss skips the cells that hold no valid voxel ([`TrainingSample::partial`]).
    /// The default (false) is the reference, which treats every label-0 voxel as empty.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub partial_ground_truth: bool,
    /// Extra points for a semantic model's label head alone (not the reference, which trains
    /// it on the SDF head's points): centres of occupied ground-truth voxels, drawn with
    /// replacement, each labelled with its voxel's class. The label head needs no input
    /// gradient, so its points cost a small part of an SDF point's. Default 0.
    #[serde(skip_serializing_if = "is_zero")]
    pub label_on_surface: usize,
    /// Extra label-head points at centres of (known) empty voxels, labelled 0. Default 0.
    #[serde(skip_serializing_if = "is_zero")]
    pub label_off_empty: usize,
    /// Extra label-head points at centres of (known) empty voxels next to an occupied one (of
    /// its 26 neighbours), labelled 0: where inference asks the head, at the voxels the SDF
    /// keeps near a surface, and where a uniform draw over the empty voxels, most of them far
    /// from any surface, rarely lands. Default 0.
    #[serde(skip_serializing_if = "is_zero")]
    pub label_near_empty: usize,
}

/// The empty voxels (label 0; valid too with a partial ground truth) among the 26 neighbours
/// of the `occupied` ones, ascending. `labels` `None`: no ground truth, none.
fn near_empty(occupied: &[u32], labels: Option<&[u16]>, invalid: &[bool], partial: bool) -> Vec<u32> {
    let Some(labels) = labels else {
        return Vec::new();
    };
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let d = grid.dims;
    let mut near = vec![false; labels.len()];
    for &k in occupied {
        let [x, y, z] = grid.unlinear(k as usize);
        for nx in x.saturating_sub(1)..=(x + 1).min(d[0] - 1) {
            for ny in y.saturating_sub(1)..=(y + 1).min(d[1] - 1) {
                for nz in z.saturating_sub(1)..=(z + 1).min(d[2] - 1) {
                    let n = grid.linear([nx, ny, nz]);
                    if labels[n] == 0 && !(partial && invalid[n]) {
                        near[n] = true;
                    }
                }
            }
        }
    }
    near.iter()
        .enumerate()
        .filter(|(_, b)| **b)
        .map(|(k, _)| k as u32)
        .collect()
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl Default for SampleConfig {
    fn default() -> Self {
        Self {
            on_surface: 16_000,
            off_uniform: 8_000,
            off_empty: 8_000,
            normal_neighbours: 30,
            normal_orient: NormalOrient::PositiveZ,
            max_rotation_deg: 45,
            partial_ground_truth: false,
            label_on_surface: 0,
            label_off_empty: 0,
            label_near_empty: 0,
        }
    }
}

/// Normalised coordinate of a fine voxel index: `(i + 0.5) / half_extent - 1`, the reference's
/// convention (half_extent = 128 for SemanticKITTI, so x, y in [-1, 1], z in [-1, -0.75)).
#[inline]
pub fn normalise_index(i: f32, half_extent: f32) -> f32 {
    (i + 0.5) / half_extent - 1.0
}

/// The per-frame part that does not depend on the random draw: occupied ground-truth voxels,
/// their normals, the empty voxels. Compute once per frame and reuse across epochs.
#[derive(Debug, Clone)]
pub struct FrameGeometry {
    /// Linear indices of voxels with a non-zero label (255-class ones included), ascending.
    pub occupied: Vec<u32>,
    /// Unit normal of each occupied voxel, in voxel units of the grid.
    pub normals: Vec<[f32; 3]>,
    /// Linear indices of label-0 voxels, ascending.
    pub empty: Vec<u32>,
}

impl FrameGeometry {
    /// Computes occupied / empty voxels and the PCA normals of a labelled volume.
    pub fn new(labels: &[u16], config: &SampleConfig) -> Self {
        let grid = VoxelGrid::SEMANTIC_KITTI;
        assert_eq!(labels.len(), VOLUME_VOXELS, "a 256x256x32 label volume");
        let mut occupied = Vec::new();
        let mut empty = Vec::new();
        for (k, &l) in labels.iter().enumerate() {
            if l != 0 {
                occupied.push(k as u32);
            } else {
                empty.push(k as u32);
            }
        }
        let pts: Vec<[f32; 3]> = occupied
            .iter()
            .map(|&k| grid.unlinear(k as usize).map(|v| v as f32))
            .collect();
        // The sensor is at the lidar origin: voxel position (0, 128, 10) in grid units.
        let sensor = [
            -grid.origin[0] / grid.voxel_size,
            -grid.origin[1] / grid.voxel_size,
            -grid.origin[2] / grid.voxel_size,
        ];
        let orient = config.normal_orient.with_sensor_at(sensor.map(|v| v - 0.5));
        let normals = pca_normals(&pts, config.normal_neighbours, orient);
        Self {
            occupied,
            normals,
            empty,
        }
    }
}

/// One frame's training sample, in the reference's normalised coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingSample {
    /// Occupied input voxels (`.bin`), integer `[x, y, z]`.
    pub input: Vec<[i32; 3]>,
    /// Occupied ground-truth voxels (label != 0), integer `[x, y, z]`: the pruning targets.
    pub ground_truth: Vec<[i32; 3]>,
    /// `(N, 3)` query points, normalised: on-surface first, then off-surface.
    pub points: Vec<[f32; 3]>,
    /// `(N, 3)` unit normals (zero for off-surface points).
    pub normals: Vec<[f32; 3]>,
    /// `(N,)` whether each point is on the surface.
    pub on_surface: Vec<bool>,
    /// `(N,)` the raw ground-truth label of each point for the semantic head: an on-surface
    /// point takes its voxel's, an off-surface point 0 (empty), as the reference labels them.
    pub labels: Vec<u16>,
    /// `(N,)` whether the point's voxel is `.invalid` (its label is then ignored).
    pub label_invalid: Vec<bool>,
    /// `(M, 3)` extra points of the label head alone ([`SampleConfig::label_on_surface`],
    /// [`SampleConfig::label_off_empty`]), normalised voxel centres: occupied first, then empty.
    pub label_points: Vec<[f32; 3]>,
    /// `(M,)` the raw ground-truth label of each extra point (0 for the empty ones).
    pub label_point_labels: Vec<u16>,
    /// `(M,)` whether each extra point's voxel is `.invalid`.
    pub label_point_invalid: Vec<bool>,
    /// The (rotated) frame's raw label volume, every voxel of the grid, z fastest: the dense
    /// targets of semantic extension A (its segmentation and SSC losses); empty when the
    /// frame has no labels or for a hand-made sample.
    pub volume_labels: Vec<u16>,
    /// The (rotated) frame's `.invalid` mask beside `volume_labels` (voxels rotated in from
    /// outside the grid are invalid); empty with it.
    pub volume_invalid: Vec<bool>,
    /// Drawn with [`SampleConfig::partial_ground_truth`]: `volume_invalid` marks the voxels
    /// whose occupancy is unknown, which the pruning loss then skips.
    pub partial: bool,
}

/// The rotation of the augmentation: voxel `(x, y)` of the rotated frame takes the value of
/// the source voxel at the inverse rotation about the grid centre (127.5, 127.5), nearest
/// neighbour; `None` where the source lies outside the grid.
fn rotation_source(deg: i32) -> impl Fn(usize, usize) -> Option<(usize, usize)> {
    let (s, c) = (-(deg as f64).to_radians()).sin_cos();
    let dims = VoxelGrid::SEMANTIC_KITTI.dims;
    move |x, y| {
        let (dx, dy) = (x as f64 - 127.5, y as f64 - 127.5);
        let sx = (c * dx - s * dy + 127.5).round();
        let sy = (s * dx + c * dy + 127.5).round();
        if sx < 0.0 || sy < 0.0 || sx >= dims[0] as f64 || sy >= dims[1] as f64 {
            None
        } else {
            Some((sx as usize, sy as usize))
        }
    }
}

/// Rotates a frame about the vertical axis by `deg` degrees (nearest neighbour, fill 0 for
/// input and labels, 1 for invalid), with the normals of `geometry` carried along. Returns the
/// rotated frame and its geometry.
pub fn rotate_frame(frame: &VoxelFrame, geometry: &FrameGeometry, deg: i32) -> (VoxelFrame, FrameGeometry) {
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let [nx, ny, nz] = grid.dims;
    let src = rotation_source(deg);
    let mut input = vec![false; VOLUME_VOXELS];
    let mut invalid = vec![true; VOLUME_VOXELS];
    let mut labels = frame.labels.as_ref().map(|_| vec![0u16; VOLUME_VOXELS]);
    // Source voxel of each rotated voxel (u32::MAX outside), to carry the normals.
    let mut source = vec![u32::MAX; VOLUME_VOXELS];
    for x in 0..nx {
        for y in 0..ny {
            let Some((sx, sy)) = src(x, y) else { continue };
            for z in 0..nz {
                let k = grid.linear([x, y, z]);
                let sk = grid.linear([sx, sy, z]);
                input[k] = frame.input[sk];
                invalid[k] = frame.invalid[sk];
                if let (Some(l), Some(sl)) = (labels.as_mut(), frame.labels.as_ref()) {
                    l[k] = sl[sk];
                }
                source[k] = sk as u32;
            }
        }
    }
    let (s, c) = (deg as f32).to_radians().sin_cos();
    let mut occupied = Vec::new();
    let mut normals = Vec::new();
    let mut empty = Vec::new();
    if let Some(l) = &labels {
        for (k, &v) in l.iter().enumerate() {
            if v != 0 {
                let sk = source[k];
                let row = geometry
                    .occupied
                    .binary_search(&sk)
                    .expect("occupied source voxel has a normal");
                let n = geometry.normals[row];
                occupied.push(k as u32);
                normals.push([c * n[0] - s * n[1], s * n[0] + c * n[1], n[2]]);
            } else {
                empty.push(k as u32);
            }
        }
    }
    (
        VoxelFrame {
            input,
            labels,
            invalid,
        },
        FrameGeometry {
            occupied,
            normals,
            empty,
        },
    )
}

/// Draws one training sample from a frame with ground truth (after the optional rotation
/// augmentation). `geometry` must come from the same frame's labels.
pub fn draw_sample(
    frame: &VoxelFrame,
    geometry: &FrameGeometry,
    config: &SampleConfig,
    rng: &mut ChaCha8Rng,
) -> TrainingSample {
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let (frame, geometry) = if config.max_rotation_deg > 0 {
        let deg = rng.random_range(-config.max_rotation_deg..=config.max_rotation_deg);
        let (f, g) = rotate_frame(frame, geometry, deg);
        (Cow::Owned(f), Cow::Owned(g))
    } else {
        (Cow::Borrowed(frame), Cow::Borrowed(geometry))
    };
    let h = grid.dims[0] as f32 / 2.0;
    let voxel = |k: u32| grid.unlinear(k as usize);
    let norm_centre = |v: [usize; 3]| v.map(|i| normalise_index(i as f32, h));
    let n_total = config.on_surface + config.off_uniform + config.off_empty;
    let mut points = Vec::with_capacity(n_total);
    let mut normals = Vec::with_capacity(n_total);
    let mut on_surface = Vec::with_capacity(n_total);
    let mut labels = Vec::with_capacity(n_total);
    let mut label_invalid = Vec::with_capacity(n_total);
    let gt = frame.labels.as_deref();
    if !geometry.occupied.is_empty() {
        for _ in 0..config.on_surface {
            let r = rng.random_range(0..geometry.occupied.len());
            let k = geometry.occupied[r];
            points.push(norm_centre(voxel(k)));
            normals.push(geometry.normals[r]);
            on_surface.push(true);
            labels.push(gt.map_or(0, |l| l[k as usize]));
            label_invalid.push(frame.invalid[k as usize]);
        }
    }
    let zmax = normalise_index(grid.dims[2] as f32 - 0.5, h);
    for _ in 0..config.off_uniform {
        points.push([
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..zmax),
        ]);
        normals.push([0.0; 3]);
        on_surface.push(false);
        labels.push(0);
        label_invalid.push(false);
    }
    // With a partial ground truth only the label-0 voxels known to be empty are empty.
    let known_empty: Cow<'_, [u32]> = if config.partial_ground_truth {
        Cow::Owned(
            geometry
                .empty
                .iter()
                .copied()
                .filter(|&k| !frame.invalid[k as usize])
                .collect(),
        )
    } else {
        Cow::Borrowed(&geometry.empty)
    };
    if !known_empty.is_empty() {
        for _ in 0..config.off_empty {
            let r = rng.random_range(0..known_empty.len());
            let k = known_empty[r];
            points.push(norm_centre(voxel(k)));
            normals.push([0.0; 3]);
            on_surface.push(false);
            labels.push(0);
            label_invalid.push(frame.invalid[k as usize]);
        }
    }
    // The label head's extra points, drawn after the shared ones (so that a recipe without
    // them draws exactly as before).
    let n_label = config.label_on_surface + config.label_off_empty + config.label_near_empty;
    let mut label_points = Vec::with_capacity(n_label);
    let mut label_point_labels = Vec::with_capacity(n_label);
    let mut label_point_invalid = Vec::with_capacity(n_label);
    if !geometry.occupied.is_empty() {
        for _ in 0..config.label_on_surface {
            let k = geometry.occupied[rng.random_range(0..geometry.occupied.len())];
            label_points.push(norm_centre(voxel(k)));
            label_point_labels.push(gt.map_or(0, |l| l[k as usize]));
            label_point_invalid.push(frame.invalid[k as usize]);
        }
    }
    // `n` empty label points drawn from `pool` (none from an empty pool).
    let mut draw_empty = |pool: &[u32], n: usize, rng: &mut ChaCha8Rng| {
        if pool.is_empty() {
            return;
        }
        for _ in 0..n {
            let k = pool[rng.random_range(0..pool.len())];
            label_points.push(norm_centre(voxel(k)));
            label_point_labels.push(0);
            label_point_invalid.push(frame.invalid[k as usize]);
        }
    };
    draw_empty(&known_empty, config.label_off_empty, rng);
    if config.label_near_empty > 0 {
        let near = near_empty(
            &geometry.occupied,
            frame.labels.as_deref(),
            &frame.invalid,
            config.partial_ground_truth,
        );
        draw_empty(&near, config.label_near_empty, rng);
    }
    let to_i32 = |v: [usize; 3]| v.map(|i| i as i32);
    let (volume_labels, volume_invalid) = match &frame.labels {
        Some(l) => (l.clone(), frame.invalid.clone()),
        None => (Vec::new(), Vec::new()),
    };
    TrainingSample {
        input: frame
            .input
            .iter()
            .enumerate()
            .filter(|(_, b)| **b)
            .map(|(k, _)| to_i32(grid.unlinear(k)))
            .collect(),
        ground_truth: geometry.occupied.iter().map(|&k| to_i32(voxel(k))).collect(),
        points,
        normals,
        on_surface,
        labels,
        label_invalid,
        label_points,
        label_point_labels,
        label_point_invalid,
        volume_labels,
        volume_invalid,
        partial: config.partial_ground_truth,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn toy_frame() -> VoxelFrame {
        let grid = VoxelGrid::SEMANTIC_KITTI;
        let mut labels = vec![0u16; VOLUME_VOXELS];
        let mut input = vec![false; VOLUME_VOXELS];
        for x in 40..120 {
            for y in 60..200 {
                labels[grid.linear([x, y, 8])] = 40;
                if (x + y) % 4 == 0 {
                    input[grid.linear([x, y, 8])] = true;
                }
            }
        }
        VoxelFrame {
            input,
            labels: Some(labels),
            invalid: vec![false; VOLUME_VOXELS],
        }
    }

    #[test]
    fn sample_counts_ranges_and_normals() {
        let f = toy_frame();
        let cfg = SampleConfig {
            max_rotation_deg: 0,
            ..SampleConfig::default()
        };
        let g = FrameGeometry::new(f.labels.as_ref().unwrap(), &cfg);
        assert_eq!(g.occupied.len(), 80 * 140);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let s = draw_sample(&f, &g, &cfg, &mut rng);
        assert_eq!(s.points.len(), 32_000);
        assert_eq!(s.on_surface.iter().filter(|&&b| b).count(), 16_000);
        for (p, (n, &on)) in s.points.iter().zip(s.normals.iter().zip(&s.on_surface)) {
            assert!(p[0] >= -1.0 && p[0] <= 1.0 && p[1] >= -1.0 && p[1] <= 1.0);
            assert!(p[2] >= -1.0 && p[2] < -0.75, "{p:?}");
            if on {
                // The plane z = 8: centre (8 + 0.5) / 128 - 1, normal +z.
                assert!((p[2] - (8.5 / 128.0 - 1.0)).abs() < 1e-6);
                assert!((n[2] - 1.0).abs() < 1e-5, "{n:?}");
            }
        }
        assert_eq!(s.input.len(), f.input.iter().filter(|&&b| b).count());
        // Labels: the voxel's raw id on the surface, 0 off it.
        assert_eq!(s.labels.len(), s.points.len());
        assert_eq!(s.label_invalid.len(), s.points.len());
        for (&l, &on) in s.labels.iter().zip(&s.on_surface) {
            assert_eq!(l, if on { 40 } else { 0 });
        }
        // The frame's whole volume rides along (extension A's dense targets).
        assert_eq!(Some(&s.volume_labels), f.labels.as_ref());
        assert_eq!(s.volume_invalid, f.invalid);
    }

    #[test]
    fn label_points_are_voxel_centres_drawn_after_the_shared_points() {
        let f = toy_frame();
        let grid = VoxelGrid::SEMANTIC_KITTI;
        let base = SampleConfig {
            max_rotation_deg: 20,
            ..SampleConfig::default()
        };
        let extra = SampleConfig {
            label_on_surface: 3_000,
            label_off_empty: 1_000,
            ..base.clone()
        };
        let g = FrameGeometry::new(f.labels.as_ref().unwrap(), &base);
        // A seed whose rotation (the first draw) is not zero.
        let deg_of = |seed: u64| ChaCha8Rng::seed_from_u64(seed).random_range(-20..=20);
        let seed = (0..).find(|&s| deg_of(s) != 0).unwrap();
        let plain = draw_sample(&f, &g, &base, &mut ChaCha8Rng::seed_from_u64(seed));
        let s = draw_sample(&f, &g, &extra, &mut ChaCha8Rng::seed_from_u64(seed));
        // The shared points are those of the recipe without extra points.
        assert_eq!(s.points, plain.points);
        assert_eq!(s.labels, plain.labels);
        assert!(plain.label_points.is_empty());
        assert_eq!(s.label_points.len(), 4_000);
        assert_eq!(s.label_point_labels.len(), 4_000);
        assert_eq!(s.label_point_invalid.len(), 4_000);
        // The rotated frame the sample was drawn from.
        let (r, _) = rotate_frame(&f, &g, deg_of(seed));
        let h = grid.dims[0] as f32 / 2.0;
        let points = s
            .label_points
            .iter()
            .zip(&s.label_point_labels)
            .zip(&s.label_point_invalid);
        for (i, ((p, &l), &inv)) in points.enumerate() {
            // A voxel centre: (i + 0.5) / h - 1 for integer i.
            let idx = p.map(|c| (c + 1.0) * h - 0.5);
            assert!(idx.iter().all(|v| (v - v.round()).abs() < 1e-3), "{p:?}");
            let k = grid.linear(idx.map(|v| v.round() as usize));
            // Occupied voxels of the rotated frame first, then empty ones, each with its flag.
            let gt = r.labels.as_ref().unwrap()[k];
            assert_eq!(l, gt);
            assert_eq!(gt != 0, i < 3_000, "point {i}");
            assert_eq!(inv, r.invalid[k]);
        }
    }

    /// `label_near_empty` points: centres of empty voxels with an occupied one among their 26
    /// neighbours (in the rotated frame), labelled 0, drawn after the other label points, and
    /// every such voxel can be drawn: on the toy plane, the layers just above and below it.
    #[test]
    fn near_empty_label_points_lie_next_to_the_surface() {
        let f = toy_frame();
        let grid = VoxelGrid::SEMANTIC_KITTI;
        let base = SampleConfig {
            max_rotation_deg: 0,
            label_on_surface: 500,
            label_off_empty: 500,
            ..SampleConfig::default()
        };
        let near = SampleConfig {
            label_near_empty: 20_000,
            ..base.clone()
        };
        let g = FrameGeometry::new(f.labels.as_ref().unwrap(), &base);
        let plain = draw_sample(&f, &g, &base, &mut ChaCha8Rng::seed_from_u64(3));
        let s = draw_sample(&f, &g, &near, &mut ChaCha8Rng::seed_from_u64(3));
        assert_eq!(s.label_points[..1_000], plain.label_points[..]);
        assert_eq!(s.label_points.len(), 21_000);
        let h = grid.dims[0] as f32 / 2.0;
        let labels = f.labels.as_ref().unwrap();
        let mut layers = std::collections::BTreeSet::new();
        let mut seen = std::collections::HashSet::new();
        for (p, &l) in s.label_points[1_000..].iter().zip(&s.label_point_labels[1_000..]) {
            let idx = p.map(|c| ((c + 1.0) * h - 0.5).round() as usize);
            let k = grid.linear(idx);
            assert_eq!((l, labels[k]), (0, 0), "{idx:?}");
            // Next to the plane x 40..120, y 60..200 at z 8: its ring and the layers 7 and 9.
            assert!(
                (39..=120).contains(&idx[0]) && (59..=200).contains(&idx[1]),
                "{idx:?}"
            );
            assert!((7..=9).contains(&idx[2]), "{idx:?}");
            layers.insert(idx[2]);
            seen.insert(k);
        }
        assert_eq!(layers.into_iter().collect::<Vec<_>>(), vec![7, 8, 9]);
        // 82 x 142 x 2 layers plus the ring of z 8: 23,288 + 444 voxels to draw from.
        assert_eq!(
            near_empty(&g.occupied, Some(labels), &f.invalid, false).len(),
            82 * 142 * 2 + 444
        );
        assert!(seen.len() > 10_000, "{}", seen.len());
    }

    #[test]
    fn rotation_keeps_the_plane_and_carries_normals() {
        let f = toy_frame();
        let cfg = SampleConfig::default();
        let g = FrameGeometry::new(f.labels.as_ref().unwrap(), &cfg);
        let (r, rg) = rotate_frame(&f, &g, 30);
        // Same plane height, about the same area (nearest-neighbour resampling).
        let n = rg.occupied.len() as f64;
        assert!((n / g.occupied.len() as f64 - 1.0).abs() < 0.05, "{n}");
        assert!(rg.normals.iter().all(|n| (n[2] - 1.0).abs() < 1e-5));
        // Corners rotated in from outside are invalid.
        assert!(r.invalid[0]);
        // Zero rotation is the identity.
        let (z, zg) = rotate_frame(&f, &g, 0);
        assert_eq!(z.labels, f.labels);
        assert_eq!(zg.occupied, g.occupied);
    }

    #[test]
    fn a_partial_ground_truth_draws_empty_points_only_where_empty_is_known() {
        let grid = VoxelGrid::SEMANTIC_KITTI;
        let mut f = toy_frame();
        // Unknown: every voxel with x < 128 (the known empty space is x >= 128).
        for x in 0..128 {
            for y in 0..256 {
                for z in 0..32 {
                    f.invalid[grid.linear([x, y, z])] = true;
                }
            }
        }
        let draw = |partial: bool| {
            let cfg = SampleConfig {
                max_rotation_deg: 0,
                partial_ground_truth: partial,
                ..SampleConfig::default()
            };
            let g = FrameGeometry::new(f.labels.as_ref().unwrap(), &cfg);
            draw_sample(&f, &g, &cfg, &mut ChaCha8Rng::seed_from_u64(3))
        };
        // The empty-voxel centres are the last `off_empty` points.
        let off_empty_x = |s: &TrainingSample| -> Vec<f32> {
            s.points[s.points.len() - 8_000..].iter().map(|p| p[0]).collect()
        };
        let reference = draw(false);
        assert!(!reference.partial);
        assert!(
            off_empty_x(&reference).iter().any(|&x| x < 0.0),
            "the reference draws unknown voxels too"
        );
        let partial = draw(true);
        assert!(partial.partial);
        assert_eq!(partial.points.len(), reference.points.len());
        assert!(off_empty_x(&partial).iter().all(|&x| x > 0.0));
        assert!(
            partial.label_invalid[partial.points.len() - 8_000..]
                .iter()
                .all(|&i| !i)
        );
        assert_eq!(partial.volume_invalid, f.invalid);
    }
}
