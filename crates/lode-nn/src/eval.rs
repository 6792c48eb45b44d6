//! Evaluation of a model with the official protocol: the SDF at every voxel centre,
//! occupied where `abs(f) < v_th`, one confusion matrix per threshold accumulated over all
//! frames (semantic-kitti-api's `evaluate_completion.py`), next to the input's own score (the "Input" row of the
//! paper's Table I).

use std::path::Path;
use std::sync::Arc;

use candle_core::Result;
use lode_data::{CompletionEvaluator, CompletionLut, CompletionScores, VoxelFrame};
use lode_geom::{Carving, Lattice, TriangleMesh, VoxelGrid, marching_cubes};
use lode_sparse::CoordSet;
use serde::Serialize;

use crate::error::{NnError, NnResult};
use crate::lode::{Lode, OUTSIDE_BAND, QueryRegion};
use crate::unet::UNetOutput;

/// The thresholds the reference sweeps.
pub const REFERENCE_THRESHOLDS: [f32; 8] = [0.015, 0.012, 0.011, 0.01, 0.008, 0.006, 0.004, 0.002];

/// Scores of one threshold.
#[derive(Debug, Clone, Serialize)]
pub struct ThresholdScores {
    /// `v_th`.
    pub threshold: f32,
    /// The completion scores at it (class IoUs are meaningless without semantics: every
    /// predicted voxel is counted as one class).
    #[serde(flatten)]
    pub scores: CompletionScores,
}

/// The scored voxels of one z-layer of the grid (`lode eval --per-layer`): where a model's
/// false positives and negatives lie in height.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LayerCounts {
    /// The layer, 0 at the bottom of the grid.
    pub z: usize,
    /// Scored voxels of the layer (valid, not ignored).
    pub voxels: u64,
    /// Occupied in both the prediction and the ground truth.
    pub true_positive: u64,
    /// Predicted occupied, empty in the ground truth.
    pub false_positive: u64,
    /// Occupied in the ground truth, predicted empty.
    pub false_negative: u64,
    /// The false positives that lie at the ground's level ([`ground_level`]): in the lowest
    /// occupied layer of the ground truth within [`GROUND_RADIUS`] columns. On a ground truth
    /// made of laser evidence (`../shared/data/semantickitti-proxy`) these are largely ground
    /// between the scan rings that grazing rays marked empty, which a correct completion fills.
    pub false_positive_at_ground: u64,
}

impl LayerCounts {
    /// IoU of the layer (0 where it has neither a prediction nor a target).
    pub fn iou(&self) -> f64 {
        let d = self.true_positive + self.false_positive + self.false_negative;
        if d == 0 {
            0.0
        } else {
            self.true_positive as f64 / d as f64
        }
    }
}

/// Accumulates the per-threshold confusion matrices over frames, and per threshold the
/// counts of every z-layer.
#[derive(Debug, Clone)]
pub struct ThresholdEvaluator {
    thresholds: Vec<f32>,
    evaluators: Vec<CompletionEvaluator>,
    input: CompletionEvaluator,
    layers: Vec<Vec<LayerCounts>>,
    input_layers: Vec<LayerCounts>,
    lut: CompletionLut,
    semantic: bool,
}

/// How many columns around a voxel's column (Chebyshev distance; 2 = 0.4 m) [`ground_level`]
/// looks in for the ground.
pub const GROUND_RADIUS: usize = 2;

/// The voxels at the ground's level (z fastest in a `dims` volume): those in the lowest layer
/// that holds a scored, occupied ground-truth voxel among the columns within
/// [`GROUND_RADIUS`] of theirs (none in a neighbourhood without an occupied voxel).
pub fn ground_level(target: &[u8], invalid: &[bool], dims: [usize; 3]) -> Vec<bool> {
    let [nx, ny, nz] = dims;
    let none = usize::MAX;
    // The lowest occupied layer of every column, then its minimum over the neighbourhood
    // (separably: along y, then along x).
    let low: Vec<usize> = (0..nx * ny)
        .map(|c| {
            (0..nz)
                .find(|&z| {
                    let k = c * nz + z;
                    target[k] != 0 && target[k] != lode_data::IGNORED && !invalid[k]
                })
                .unwrap_or(none)
        })
        .collect();
    let r = GROUND_RADIUS;
    let mut along_y = vec![none; nx * ny];
    for x in 0..nx {
        for y in 0..ny {
            along_y[x * ny + y] = (y.saturating_sub(r)..(y + r + 1).min(ny))
                .map(|j| low[x * ny + j])
                .min()
                .unwrap_or(none);
        }
    }
    let mut out = vec![false; nx * ny * nz];
    for x in 0..nx {
        for y in 0..ny {
            let z = (x.saturating_sub(r)..(x + r + 1).min(nx))
                .map(|i| along_y[i * ny + y])
                .min()
                .unwrap_or(none);
            if z != none {
                out[(x * ny + y) * nz + z] = true;
            }
        }
    }
    out
}

/// Adds a frame's binary prediction to per-layer counts (`z` fastest in the volume);
/// `ground` marks the voxels at the ground's level ([`ground_level`]).
fn add_layers(
    layers: &mut [LayerCounts],
    pred: impl Iterator<Item = bool>,
    target: &[u8],
    invalid: &[bool],
    ground: &[bool],
) {
    let nz = layers.len();
    for (k, ((p, &t), &inv)) in pred.zip(target).zip(invalid).enumerate() {
        if t == lode_data::IGNORED || inv {
            continue;
        }
        let l = &mut layers[k % nz];
        l.voxels += 1;
        match (p, t != 0) {
            (true, true) => l.true_positive += 1,
            (true, false) => {
                l.false_positive += 1;
                l.false_positive_at_ground += ground[k] as u64;
            }
            (false, true) => l.false_negative += 1,
            (false, false) => {}
        }
    }
}

impl ThresholdEvaluator {
    /// For `thresholds` and a dataset's label map (its number of classes and LUT).
    pub fn new(thresholds: &[f32], map: &lode_data::LabelMap) -> Self {
        let n = map.num_classes();
        let nz = VoxelGrid::SEMANTIC_KITTI.dims[2];
        let layers: Vec<LayerCounts> = (0..nz)
            .map(|z| LayerCounts {
                z,
                ..Default::default()
            })
            .collect();
        Self {
            thresholds: thresholds.to_vec(),
            evaluators: thresholds.iter().map(|_| CompletionEvaluator::new(n)).collect(),
            input: CompletionEvaluator::new(n),
            layers: thresholds.iter().map(|_| layers.clone()).collect(),
            input_layers: layers,
            lut: map.completion_lut(),
            semantic: false,
        }
    }

    /// Adds a frame: `sdf` at every voxel centre (z fastest), the frame's input occupancy,
    /// ground-truth raw labels and invalid mask.
    pub fn add(&mut self, sdf: &[f32], frame: &VoxelFrame) -> Result<()> {
        self.add_with_classes(sdf, None, frame)
    }

    /// Like [`ThresholdEvaluator::add`] for a semantic model: `classes` is the label head's
    /// class at every voxel (z fastest; read only where `abs(f)` is under a threshold). A
    /// voxel is predicted as its class where `abs(f) < v_th`, and empty where that class is 0.
    pub fn add_with_classes(
        &mut self,
        sdf: &[f32],
        classes: Option<&[u8]>,
        frame: &VoxelFrame,
    ) -> Result<()> {
        if let Some(c) = classes
            && c.len() != sdf.len()
        {
            candle_core::bail!("evaluation: {} classes for {} SDF values", c.len(), sdf.len());
        }
        self.semantic |= classes.is_some();
        let class_of = |k: usize| classes.map_or(1u8, |c| c[k]);
        let Some(labels) = &frame.labels else {
            candle_core::bail!("evaluation needs ground truth: the frame has no voxels/*.label");
        };
        let target: Vec<u8> = labels.iter().map(|&l| self.lut.map(l)).collect();
        let err = |e: lode_data::MetricInputError| candle_core::Error::from(NnError::Metric(e));
        // Without semantics, every occupied voxel is predicted as class 1: the completion
        // scores only look at occupied vs empty.
        let occ = |b: bool| if b { 1u8 } else { 0 };
        if sdf.len() != target.len() {
            candle_core::bail!(
                "evaluation: {} SDF values for a grid of {} voxels",
                sdf.len(),
                target.len()
            );
        }
        // Every check first, then the updates: a frame is added whole or not at all.
        let input: Vec<u8> = frame.input.iter().map(|&b| occ(b)).collect();
        let mut input_ev = self.input.clone();
        input_ev
            .add_mapped(&input, &target, &frame.invalid)
            .map_err(err)?;
        let mut evs = self.evaluators.clone();
        for (th, e) in self.thresholds.iter().zip(&mut evs) {
            let pred: Vec<u8> = sdf
                .iter()
                .enumerate()
                .map(|(k, f)| if f.abs() < *th { class_of(k) } else { 0 })
                .collect();
            e.add_mapped(&pred, &target, &frame.invalid).map_err(err)?;
        }
        self.input = input_ev;
        self.evaluators = evs;
        let ground = ground_level(&target, &frame.invalid, VoxelGrid::SEMANTIC_KITTI.dims);
        add_layers(
            &mut self.input_layers,
            frame.input.iter().copied(),
            &target,
            &frame.invalid,
            &ground,
        );
        for (th, l) in self.thresholds.iter().zip(&mut self.layers) {
            add_layers(
                l,
                sdf.iter()
                    .enumerate()
                    .map(|(k, f)| f.abs() < *th && class_of(k) != 0),
                &target,
                &frame.invalid,
                &ground,
            );
        }
        Ok(())
    }

    /// The report so far.
    pub fn report(&self) -> EvalReport {
        let per: Vec<ThresholdScores> = self
            .thresholds
            .iter()
            .zip(&self.evaluators)
            .map(|(&threshold, e)| ThresholdScores {
                threshold,
                scores: e.scores(),
            })
            .collect();
        let best = per
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.scores.iou.total_cmp(&b.1.scores.iou))
            .map(|(i, _)| i)
            .unwrap_or(0);
        EvalReport {
            frames: self.input.frames(),
            input: self.input.scores(),
            thresholds: per,
            best,
            per_layer: self.layers.get(best).cloned().unwrap_or_default(),
            input_per_layer: self.input_layers.clone(),
            semantic: self.semantic && self.ground_truth_classes() > 1,
        }
    }

    /// How many classes `1..N` the ground truth scored so far holds (in voxels that count). A
    /// ground truth of one class is geometry only (the real-frame proxy marks every seen
    /// surface as one class): it cannot score a model's classes.
    pub fn ground_truth_classes(&self) -> usize {
        let n = self.input.num_classes();
        (1..n)
            .filter(|&gt| (0..n).any(|pred| self.input.confusion(pred, gt) > 0))
            .count()
    }
}

/// Scores per threshold and the input's own.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Frames scored.
    pub frames: usize,
    /// The input occupancy scored as a prediction.
    pub input: CompletionScores,
    /// Every threshold.
    pub thresholds: Vec<ThresholdScores>,
    /// Index of the threshold with the highest IoU.
    pub best: usize,
    /// Counts of every z-layer at the best threshold.
    pub per_layer: Vec<LayerCounts>,
    /// Counts of every z-layer of the input scored as a prediction.
    pub input_per_layer: Vec<LayerCounts>,
    /// Whether the predictions carried classes (a semantic model) and the ground truth holds
    /// more than one class: only then do `miou` and `class_iou` mean anything.
    pub semantic: bool,
}

/// The input voxels of a frame as a stride-1 coordinate set of batch 0.
pub fn input_coords(frame: &VoxelFrame) -> Result<Arc<CoordSet>> {
    let g = VoxelGrid::SEMANTIC_KITTI;
    let coords: Vec<[i32; 4]> = frame
        .input
        .iter()
        .enumerate()
        .filter(|(_, b)| **b)
        .map(|(k, _)| {
            let v = g.unlinear(k);
            [0, v[0] as i32, v[1] as i32, v[2] as i32]
        })
        .collect();
    Ok(Arc::new(
        CoordSet::from_unsorted(&coords, 1).map_err(NnError::Sparse)?,
    ))
}

/// The raw prediction volume for a threshold: occupied voxels get `raw_label` (a raw id that
/// the learning map keeps, so the official evaluation can score it), others 0.
pub fn prediction_volume(sdf: &[f32], threshold: f32, raw_label: u16) -> Vec<u16> {
    sdf.iter()
        .map(|f| if f.abs() < threshold { raw_label } else { 0 })
        .collect()
}

/// The raw prediction volume of a semantic model: each voxel with `abs(f) < threshold` gets
/// the raw id of its class ([`lode_data::LabelMap::raw_of_class`]; class 0: empty).
pub fn semantic_prediction_volume(
    sdf: &[f32],
    classes: &[u8],
    threshold: f32,
    map: &lode_data::LabelMap,
) -> Vec<u16> {
    let raw: Vec<u16> = (0..=u8::MAX).map(|c| map.raw_of_class(c)).collect();
    sdf.iter()
        .zip(classes)
        .map(|(f, &c)| if f.abs() < threshold { raw[c as usize] } else { 0 })
        .collect()
}

/// What an SDF sample in space the scan saw empty is set to ([`carve_seen_free`]): farther
/// from the surface than every threshold.
pub const CARVED: f32 = OUTSIDE_BAND;

/// Carves the space the scan itself saw empty out of an SDF lattice of `resolution` samples
/// per voxel edge (z fastest, as [`Lode::sdf_on_lattice_in`] returns it): every sample in a
/// voxel that a ray from the sensor (the grid frame's origin) to an input voxel crossed
/// ([`lode_geom::seen_free`]) gets [`CARVED`], so that no threshold calls it occupied and a
/// mesh of `abs(f)` ends there. Not part of the paper's method: a post-process that keeps a
/// completion from contradicting the measurement it was made from (docs/RESULTS.md).
///
/// # Panics
/// If `input` is not one grid of voxels or `sdf` not its lattice at `resolution`.
pub fn carve_seen_free(sdf: &mut [f32], input: &[bool], resolution: usize, carving: &Carving) {
    let g = VoxelGrid::SEMANTIC_KITTI;
    let r = resolution.max(1);
    assert_eq!(sdf.len(), g.len() * r * r * r, "SDF lattice of another size");
    let free = lode_geom::seen_free(&g, input, [0.0; 3], carving);
    if r == 1 {
        sdf.iter_mut().zip(&free).for_each(|(f, c)| {
            if *c {
                *f = CARVED;
            }
        });
        return;
    }
    let dims = g.dims.map(|d| d * r);
    for (k, f) in sdf.iter_mut().enumerate() {
        let z = k % dims[2];
        let y = (k / dims[2]) % dims[1];
        let x = k / (dims[2] * dims[1]);
        if free[g.linear([x / r, y / r, z / r])] {
            *f = CARVED;
        }
    }
}

/// A semantic model's class (extension B's label head, extension A's nearest SSC voxel) at
/// every voxel whose `abs(f)` is under the largest of `thresholds` (0 elsewhere); `None` for a
/// geometry-only model.
pub fn volume_classes(
    model: &Lode,
    encoded: &UNetOutput,
    sdf: &[f32],
    thresholds: &[f32],
) -> Result<Option<Vec<u8>>> {
    if !model.is_semantic() {
        return Ok(None);
    }
    let top = thresholds.iter().copied().fold(0.0f32, f32::max);
    let voxels: Vec<u32> = sdf
        .iter()
        .enumerate()
        .filter(|(_, f)| f.abs() < top)
        .map(|(k, _)| k as u32)
        .collect();
    let mut out = vec![0u8; sdf.len()];
    if let Some(c) = model.classes_at_voxels(encoded, &voxels)? {
        for (&k, c) in voxels.iter().zip(c) {
            out[k as usize] = c;
        }
    }
    Ok(Some(out))
}

/// The SDF of an encoded scan at every point of the lattice that subdivides each voxel
/// `resolution` times (z fastest), the MLP queried in `region`, and the space the scan
/// (`input`, its voxel occupancy) saw empty carved out when `carving` is given. With
/// [`QueryRegion::Support`], the model's background field at `resolution` must be ready
/// ([`crate::prepare_background`]) or it is computed here.
pub fn completion_field(
    model: &Lode,
    encoded: &UNetOutput,
    input: &[bool],
    resolution: usize,
    region: QueryRegion,
    carving: Option<&Carving>,
) -> Result<Vec<f32>> {
    let mut sdf = model.sdf_on_lattice_in(encoded, resolution, region)?;
    if let Some(c) = carving {
        carve_seen_free(&mut sdf, input, resolution, c);
    }
    Ok(sdf)
}

/// The surface of a completion: marching cubes on `abs(f) = threshold` over `field`, the SDF
/// on the lattice of `resolution` ([`completion_field`]), vertices in metres of the
/// SemanticKITTI grid.
pub fn mesh_completion(field: &[f32], resolution: usize, threshold: f32) -> NnResult<TriangleMesh> {
    let g = VoxelGrid::SEMANTIC_KITTI;
    let r = resolution.max(1);
    let abs: Vec<f32> = field.iter().map(|f| f.abs()).collect();
    Ok(marching_cubes(
        &abs,
        g.dims.map(|d| d * r),
        threshold,
        Lattice::voxel_centres(&g, r),
    )?)
}

/// Evaluates `model` on frames `(sequence_dir, frame)`, the MLP queried in `region`, the space
/// each scan saw empty carved out when `carving` is given ([`carve_seen_free`]), calling
/// `on_frame` after each with the frame and its SDF (to write predictions or pictures).
pub fn evaluate_frames(
    model: &Lode,
    frames: &[(std::path::PathBuf, u32)],
    thresholds: &[f32],
    map: &lode_data::LabelMap,
    region: QueryRegion,
    carving: Option<&Carving>,
    mut on_frame: impl FnMut(&Path, u32, &VoxelFrame, &[f32], Option<&[u8]>) -> Result<()>,
) -> NnResult<EvalReport> {
    model.check_classes(map)?;
    let mut ev = ThresholdEvaluator::new(thresholds, map);
    for (dir, f) in frames {
        let frame = VoxelFrame::read(dir, *f)?;
        let encoded = model.encode(&input_coords(&frame)?)?;
        let mut sdf = completion_field(model, &encoded, &frame.input, 1, region, carving)?;
        let classes = volume_classes(model, &encoded, &sdf, thresholds)?;
        if let Some(c) = &classes {
            model.apply_label_scale(&mut sdf, c);
        }
        ev.add_with_classes(&sdf, classes.as_deref(), &frame)?;
        on_frame(dir, *f, &frame, &sdf, classes.as_deref())?;
    }
    Ok(ev.report())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A semantic model's classes on a ground truth of `gt_raw` ids: the report's `semantic`.
    fn semantic_report(gt_raw: &[u16]) -> (bool, usize) {
        use lode_data::{LabelMap, VOLUME_VOXELS, VoxelFrame};
        let mut ev = ThresholdEvaluator::new(&[0.01], LabelMap::semantic_kitti());
        let mut labels = vec![0u16; VOLUME_VOXELS];
        for (k, l) in labels.iter_mut().take(300).enumerate() {
            *l = gt_raw[k % gt_raw.len()];
        }
        let frame = VoxelFrame {
            input: (0..VOLUME_VOXELS).map(|k| k < 50).collect(),
            labels: Some(labels),
            invalid: vec![false; VOLUME_VOXELS],
        };
        let sdf: Vec<f32> = (0..VOLUME_VOXELS)
            .map(|k| if k < 200 { 0.0 } else { 1.0 })
            .collect();
        let classes: Vec<u8> = (0..VOLUME_VOXELS)
            .map(|k| if k % 2 == 0 { 1 } else { 9 })
            .collect();
        ev.add_with_classes(&sdf, Some(&classes), &frame).unwrap();
        (ev.report().semantic, ev.ground_truth_classes())
    }

    #[test]
    fn a_ground_truth_of_one_class_scores_no_classes() {
        // The real-frame proxy: every seen surface is raw 40 (road).
        assert_eq!(semantic_report(&[40]), (false, 1));
        // Cars and roads: the classes are scored.
        assert_eq!(semantic_report(&[10, 40]), (true, 2));
    }

    #[test]
    fn ground_level_is_the_lowest_occupied_layer_nearby() {
        let dims = [8, 8, 4];
        let k = |x: usize, y: usize, z: usize| (x * 8 + y) * 4 + z;
        let mut target = vec![0u8; 8 * 8 * 4];
        let mut invalid = vec![false; target.len()];
        // Ground at z 1 in column (0, 0), a wall at z 2-3 in column (7, 7); in column (0, 0)
        // an occupied voxel at z 0 that is invalid and one that is ignored do not count.
        target[k(0, 0, 1)] = 9;
        target[k(7, 7, 2)] = 13;
        target[k(7, 7, 3)] = 13;
        target[k(0, 0, 0)] = 9;
        invalid[k(0, 0, 0)] = true;
        target[k(1, 1, 0)] = lode_data::IGNORED;
        let g = ground_level(&target, &invalid, dims);
        let marked = |x: usize, y: usize| -> Vec<usize> { (0..4).filter(|&z| g[k(x, y, z)]).collect() };
        // Within 2 columns of (0, 0): layer 1 only.
        for (x, y) in [(0, 0), (2, 2), (0, 2), (2, 0), (1, 1)] {
            assert_eq!(marked(x, y), vec![1], "column ({x}, {y})");
        }
        // Within 2 of (7, 7) only: the wall's lowest layer.
        for (x, y) in [(5, 5), (7, 5), (5, 7)] {
            assert_eq!(marked(x, y), vec![2], "column ({x}, {y})");
        }
        // Near neither: nothing.
        for (x, y) in [(3, 0), (0, 3), (4, 4), (7, 0)] {
            assert!(marked(x, y).is_empty(), "column ({x}, {y})");
        }
    }
}
