//! Evaluation of a model with the official protocol: the SDF at every voxel centre,
//! occupied where `abs(f) < v_th`, one confusion matrix per threshold accumulated over all
//! frames (`../shared/LODE.md` §6), next to the input's own score (the "Input" row of the
//! paper's Table I).

use std::path::Path;
use std::sync::Arc;

use candle_core::Result;
use lode_data::{CompletionEvaluator, CompletionLut, CompletionScores, VoxelFrame};
use lode_geom::VoxelGrid;
use lode_sparse::CoordSet;
use serde::Serialize;

use crate::lode::{Lode, QueryRegion};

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

/// Accumulates the per-threshold confusion matrices over frames.
#[derive(Debug, Clone)]
pub struct ThresholdEvaluator {
    thresholds: Vec<f32>,
    evaluators: Vec<CompletionEvaluator>,
    input: CompletionEvaluator,
    lut: CompletionLut,
}

impl ThresholdEvaluator {
    /// For `thresholds` and a dataset's label map (its number of classes and LUT).
    pub fn new(thresholds: &[f32], map: &lode_data::LabelMap) -> Self {
        let n = map.num_classes();
        Self {
            thresholds: thresholds.to_vec(),
            evaluators: thresholds.iter().map(|_| CompletionEvaluator::new(n)).collect(),
            input: CompletionEvaluator::new(n),
            lut: map.completion_lut(),
        }
    }

    /// Adds a frame: `sdf` at every voxel centre (z fastest), the frame's input occupancy,
    /// ground-truth raw labels and invalid mask.
    pub fn add(&mut self, sdf: &[f32], frame: &VoxelFrame) -> Result<()> {
        let Some(labels) = &frame.labels else {
            candle_core::bail!("evaluation needs ground truth: the frame has no voxels/*.label");
        };
        let target: Vec<u8> = labels.iter().map(|&l| self.lut.map(l)).collect();
        let err = |e: lode_data::MetricInputError| candle_core::Error::Msg(e.to_string());
        // Without semantics, every occupied voxel is predicted as class 1: the completion
        // scores only look at occupied vs empty.
        let occ = |b: bool| if b { 1u8 } else { 0 };
        let input: Vec<u8> = frame.input.iter().map(|&b| occ(b)).collect();
        self.input
            .add_mapped(&input, &target, &frame.invalid)
            .map_err(err)?;
        for (th, e) in self.thresholds.iter().zip(&mut self.evaluators) {
            let pred: Vec<u8> = sdf.iter().map(|f| occ(f.abs() < *th)).collect();
            e.add_mapped(&pred, &target, &frame.invalid).map_err(err)?;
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
        }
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
    CoordSet::from_unsorted(&coords, 1)
        .map(Arc::new)
        .map_err(|e| candle_core::Error::Msg(e.to_string()))
}

/// The raw prediction volume for a threshold: occupied voxels get `raw_label` (a raw id that
/// the learning map keeps, so the official evaluation can score it), others 0.
pub fn prediction_volume(sdf: &[f32], threshold: f32, raw_label: u16) -> Vec<u16> {
    sdf.iter()
        .map(|f| if f.abs() < threshold { raw_label } else { 0 })
        .collect()
}

/// Evaluates `model` on frames `(sequence_dir, frame)`, the MLP queried in `region`, calling
/// `on_frame` after each with the frame and its SDF (to write predictions or pictures).
pub fn evaluate_frames(
    model: &Lode,
    frames: &[(std::path::PathBuf, u32)],
    thresholds: &[f32],
    map: &lode_data::LabelMap,
    region: QueryRegion,
    mut on_frame: impl FnMut(&Path, u32, &VoxelFrame, &[f32]) -> Result<()>,
) -> Result<EvalReport> {
    let mut ev = ThresholdEvaluator::new(thresholds, map);
    for (dir, f) in frames {
        let frame = VoxelFrame::read(dir, *f).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let encoded = model.encode(&input_coords(&frame)?)?;
        let sdf = model.sdf_on_lattice_in(&encoded, 1, region)?;
        ev.add(&sdf, &frame)?;
        on_frame(dir, *f, &frame, &sdf)?;
    }
    Ok(ev.report())
}
