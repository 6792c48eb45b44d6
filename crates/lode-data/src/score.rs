//! Scoring prediction files against a dataset's ground truth, as `evaluate_completion.py`.

use std::path::Path;

use rayon::prelude::*;

use crate::error::{DataError, Result};
use crate::index::{DatasetIndex, SequenceInfo};
use crate::metric::{CompletionEvaluator, CompletionScores};
use crate::voxels::{prediction_path, read_voxel_bits, read_voxel_labels, voxel_path};

/// Scores the prediction files `PRED_ROOT/sequences/XX/predictions/NNNNNN.label` of every
/// frame of `sequences` that has a ground-truth `voxels/NNNNNN.label`, with one confusion
/// matrix over all of them. As the official script, every prediction file must exist; the
/// error lists the missing ones. `on_frame` is called once per scored frame (for a progress
/// bar). Frames are read and scored in parallel; the integer confusion matrix makes the
/// result independent of the order.
pub fn score_predictions(
    index: &DatasetIndex,
    pred_root: impl AsRef<Path>,
    sequences: &[&SequenceInfo],
    on_frame: impl Fn() + Sync,
) -> Result<CompletionScores> {
    let frames = score_frames(index, pred_root, sequences, on_frame)?;
    let mut total = CompletionEvaluator::new(index.config.kind.label_map().num_classes());
    for f in &frames {
        total.merge(&f.evaluator);
    }
    Ok(total.scores())
}

/// One scored frame of [`score_frames`].
#[derive(Debug, Clone)]
pub struct FrameEvaluation {
    /// Sequence name, e.g. `08`.
    pub sequence: String,
    /// Frame number.
    pub frame: u32,
    /// This frame's confusion matrix alone.
    pub evaluator: CompletionEvaluator,
}

/// As [`score_predictions`], but one evaluator per frame, in the order of `sequences` and of
/// their frames (the same order for any two prediction roots of the same frames: a paired
/// bootstrap pairs them by position).
pub fn score_frames(
    index: &DatasetIndex,
    pred_root: impl AsRef<Path>,
    sequences: &[&SequenceInfo],
    on_frame: impl Fn() + Sync,
) -> Result<Vec<FrameEvaluation>> {
    let pred_root = pred_root.as_ref();
    let map = index.config.kind.label_map();
    let lut = map.completion_lut();
    let jobs: Vec<(&SequenceInfo, u32)> = sequences
        .iter()
        .flat_map(|s| s.label_frames.iter().map(move |&f| (*s, f)))
        .collect();
    if jobs.is_empty() {
        return Err(DataError::invalid(
            &index.root,
            format!(
                "no ground truth to score against: sequences {:?} have no voxels/*.label files",
                sequences.iter().map(|s| &s.name).collect::<Vec<_>>()
            ),
        ));
    }
    let missing: Vec<_> = jobs
        .iter()
        .map(|(s, f)| prediction_path(pred_root, &s.name, *f))
        .filter(|p| !p.exists())
        .collect();
    match missing.as_slice() {
        [] => {}
        [one] => {
            return Err(DataError::Missing {
                path: one.clone(),
                what: "prediction file (every ground-truth frame needs one)",
            });
        }
        [first, ..] => {
            return Err(DataError::invalid(
                first,
                format!(
                    "missing prediction file, and {} more: {} of {} ground-truth frames have no prediction",
                    missing.len() - 1,
                    missing.len(),
                    jobs.len()
                ),
            ));
        }
    }
    let n = map.num_classes();
    jobs.par_iter()
        .map(|(s, f)| {
            let gt_path = voxel_path(&s.dir, *f, "label");
            let gt = read_voxel_labels(&gt_path)?;
            let invalid = read_voxel_bits(voxel_path(&s.dir, *f, "invalid"))?;
            let pp = prediction_path(pred_root, &s.name, *f);
            let pred = read_voxel_labels(&pp)?;
            let mut e = CompletionEvaluator::new(n);
            e.add_raw(&pred, &gt, &invalid, &lut)
                .map_err(|err| DataError::invalid(&pp, err.to_string()))?;
            on_frame();
            Ok(FrameEvaluation {
                sequence: s.name.clone(),
                frame: *f,
                evaluator: e,
            })
        })
        .collect()
}
