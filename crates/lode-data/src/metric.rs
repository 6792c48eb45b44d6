//! The official SemanticKITTI completion metric (`evaluate_completion.py` of the
//! semantic-kitti-api), reproduced exactly.
//!
//! Both prediction and ground truth go through the dataset's learning map with the completion
//! rule ([`LabelMap::completion_lut`]); voxels whose ground truth is 255 or that are marked
//! invalid are left out; one confusion matrix (rows = prediction, columns = ground truth) is
//! accumulated over every frame of the split. From it:
//! - completion IoU = sum(C[1:, 1:]) / (sum(C) - C[0, 0]): occupied vs empty;
//! - precision = sum(C[1:, 1:]) / (sum(C[1:, :]) + eps), recall = sum(C[1:, 1:]) / (sum(C[:, 1:]) + eps),
//!   with eps = f32::EPSILON as in the script;
//! - class IoU = TP / (TP + FP + FN + 1e-15) per class, and mIoU = the mean over classes 1.. .

use serde::Serialize;

use crate::labelmap::{CompletionLut, IGNORED, LabelMap};

/// A prediction that the official evaluation cannot score: a class it maps to 255 (ignored)
/// or outside the label map. The official script fails on these (an index error); so do we,
/// with the voxel and the value.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("voxel {voxel} ({xyz:?}): {what}")]
pub struct MetricInputError {
    /// Linear voxel index.
    pub voxel: usize,
    /// Voxel coordinates `[x, y, z]`.
    pub xyz: [usize; 3],
    /// What is wrong with it.
    pub what: String,
}

/// Accumulates the confusion matrix of the completion metric over frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CompletionEvaluator {
    n: usize,
    /// Row-major `n x n`, `conf[pred * n + gt]`.
    conf: Vec<u64>,
    frames: usize,
}

fn xyz(k: usize) -> [usize; 3] {
    lode_geom::VoxelGrid::SEMANTIC_KITTI.unlinear(k)
}

impl CompletionEvaluator {
    /// An empty evaluator over `n_classes` learning classes (20 for SemanticKITTI).
    pub fn new(n_classes: usize) -> Self {
        assert!((1..=255).contains(&n_classes), "1..=255 classes");
        Self {
            n: n_classes,
            conf: vec![0; n_classes * n_classes],
            frames: 0,
        }
    }

    /// An evaluator for a label map's classes.
    pub fn for_label_map(map: &LabelMap) -> Self {
        Self::new(map.num_classes())
    }

    /// Number of classes.
    pub fn num_classes(&self) -> usize {
        self.n
    }

    /// Adds one frame given in completion learning ids (0 empty, 1.. classes, 255 ignored in
    /// the ground truth). `invalid[k]` masks voxel `k` out. All three slices must have the
    /// same length.
    pub fn add_mapped(
        &mut self,
        pred: &[u8],
        target: &[u8],
        invalid: &[bool],
    ) -> Result<(), MetricInputError> {
        let n = self.n;
        self.add_with(pred, target, invalid, |k, p, t| {
            if t == IGNORED {
                return Ok(None);
            }
            if t as usize >= n {
                return Err(MetricInputError {
                    voxel: k,
                    xyz: xyz(k),
                    what: format!("ground-truth class {t} is outside the {n} classes"),
                });
            }
            if p as usize >= n {
                return Err(MetricInputError {
                    voxel: k,
                    xyz: xyz(k),
                    what: if p == IGNORED {
                        "predicted a class that the completion rule ignores (255): predictions \
                         must use raw ids that map to a learning class (raw 1, 52 and 99 map to 0)"
                            .into()
                    } else {
                        format!("predicted class {p} is outside the {n} classes")
                    },
                });
            }
            Ok(Some((p as usize, t as usize)))
        })
    }

    /// Adds one frame given in raw label ids (the files' content), mapping both through `lut`.
    pub fn add_raw(
        &mut self,
        pred: &[u16],
        target: &[u16],
        invalid: &[bool],
        lut: &CompletionLut,
    ) -> Result<(), MetricInputError> {
        let n = self.n;
        self.add_with(pred, target, invalid, |k, p, t| {
            let t = lut.map(t);
            if t == IGNORED {
                return Ok(None);
            }
            let pm = lut.map(p);
            if pm as usize >= n {
                return Err(MetricInputError {
                    voxel: k,
                    xyz: xyz(k),
                    what: format!(
                        "predicted raw label {p}, which the learning map sends to 0 or does not \
                         define, so the completion rule ignores it (255); the official \
                         evaluation cannot score it"
                    ),
                });
            }
            Ok(Some((pm as usize, t as usize)))
        })
    }

    /// Adds one frame: `cell(k, pred, target)` gives voxel `k`'s (predicted, true) class, or
    /// `None` for a voxel the metric ignores. Counted into a copy that is kept only when every
    /// voxel is valid: a frame is added whole or not at all.
    fn add_with<T: Copy>(
        &mut self,
        pred: &[T],
        target: &[T],
        invalid: &[bool],
        cell: impl Fn(usize, T, T) -> Result<Option<(usize, usize)>, MetricInputError>,
    ) -> Result<(), MetricInputError> {
        assert_eq!(pred.len(), target.len(), "prediction and ground truth lengths");
        assert_eq!(pred.len(), invalid.len(), "prediction and invalid-mask lengths");
        let n = self.n;
        let mut conf = self.conf.clone();
        for (k, ((&p, &t), &inv)) in pred.iter().zip(target).zip(invalid).enumerate() {
            if inv {
                continue;
            }
            if let Some((p, t)) = cell(k, p, t)? {
                conf[p * n + t] += 1;
            }
        }
        self.conf = conf;
        self.frames += 1;
        Ok(())
    }

    /// Adds the counts of another evaluator (frames scored in parallel).
    pub fn merge(&mut self, other: &CompletionEvaluator) {
        assert_eq!(self.n, other.n, "merging evaluators of different class counts");
        for (a, b) in self.conf.iter_mut().zip(&other.conf) {
            *a += b;
        }
        self.frames += other.frames;
    }

    /// `C[pred][gt]`.
    pub fn confusion(&self, pred: usize, gt: usize) -> u64 {
        self.conf[pred * self.n + gt]
    }

    /// Frames added so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// The scores of everything added so far.
    pub fn scores(&self) -> CompletionScores {
        let n = self.n;
        let c = |p: usize, g: usize| self.conf[p * n + g] as f64;
        let total: f64 = self.conf.iter().map(|&v| v as f64).sum();
        let mut occ_occ = 0.0;
        let mut pred_occ = 0.0;
        let mut gt_occ = 0.0;
        for p in 0..n {
            for g in 0..n {
                let v = c(p, g);
                if p > 0 && g > 0 {
                    occ_occ += v;
                }
                if p > 0 {
                    pred_occ += v;
                }
                if g > 0 {
                    gt_occ += v;
                }
            }
        }
        let eps = f32::EPSILON as f64;
        // Per class: voxels predicted as it (its row) and in the ground truth (its column).
        let predicted: Vec<f64> = (0..n).map(|i| (0..n).map(|g| c(i, g)).sum()).collect();
        let actual: Vec<f64> = (0..n).map(|i| (0..n).map(|p| c(p, i)).sum()).collect();
        let class_iou: Vec<f64> = (0..n)
            .map(|i| {
                let tp = c(i, i);
                let (fp, fn_) = (predicted[i] - tp, actual[i] - tp);
                tp / (tp + fp + fn_ + 1e-15)
            })
            .collect();
        let class_precision: Vec<f64> = (0..n).map(|i| c(i, i) / (predicted[i] + 1e-15)).collect();
        let class_recall: Vec<f64> = (0..n).map(|i| c(i, i) / (actual[i] + 1e-15)).collect();
        let class_voxels: Vec<u64> = actual.iter().map(|&v| v as u64).collect();
        let miou = if n > 1 {
            class_iou[1..].iter().sum::<f64>() / (n - 1) as f64
        } else {
            f64::NAN
        };
        CompletionScores {
            iou: occ_occ / (total - c(0, 0)),
            precision: occ_occ / (pred_occ + eps),
            recall: occ_occ / (gt_occ + eps),
            miou,
            class_iou,
            class_precision,
            class_recall,
            class_voxels,
            frames: self.frames,
            voxels: total as u64,
            true_positive: occ_occ as u64,
            false_positive: (pred_occ - occ_occ) as u64,
            false_negative: (gt_occ - occ_occ) as u64,
        }
    }
}

/// Scores of the completion metric. Fractions in 0..1 (the script prints them times 100).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CompletionScores {
    /// Completion IoU, occupied vs empty.
    pub iou: f64,
    /// Completion precision.
    pub precision: f64,
    /// Completion recall.
    pub recall: f64,
    /// Semantic mIoU over classes 1.. .
    pub miou: f64,
    /// IoU of every learning class, class 0 (empty) included.
    pub class_iou: Vec<f64>,
    /// Precision of every class, `TP / (TP + FP)` (0 for a class never predicted).
    pub class_precision: Vec<f64>,
    /// Recall of every class, `TP / (TP + FN)` (0 for a class absent from the ground truth).
    pub class_recall: Vec<f64>,
    /// Scored ground-truth voxels of every class.
    pub class_voxels: Vec<u64>,
    /// Frames scored.
    pub frames: usize,
    /// Voxels scored (valid, not ignored).
    pub voxels: u64,
    /// Occupied in both.
    pub true_positive: u64,
    /// Predicted occupied, empty in the ground truth.
    pub false_positive: u64,
    /// Occupied in the ground truth, predicted empty.
    pub false_negative: u64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labelmap::LabelMap;

    #[test]
    fn a_frame_with_a_bad_voxel_is_not_counted_at_all() {
        // The bad voxel comes last, after valid ones that the old loop had already counted.
        let mut e = CompletionEvaluator::new(4);
        e.add_mapped(&[1, 0], &[1, 0], &[false; 2]).unwrap();
        let before: Vec<u64> = (0..16).map(|k| e.confusion(k / 4, k % 4)).collect();
        assert!(e.add_mapped(&[1, 1, 0, 7], &[1, 1, 0, 2], &[false; 4]).is_err());
        let lut = LabelMap::semantic_kitti().completion_lut();
        // Raw 10 (car) then raw 52 (other-structure: mapped to 0, then ignored as a prediction).
        assert!(e.add_raw(&[10, 52], &[10, 10], &[false; 2], &lut).is_err());
        let after: Vec<u64> = (0..16).map(|k| e.confusion(k / 4, k % 4)).collect();
        assert_eq!(before, after);
        assert_eq!(e.frames(), 1);
    }

    #[test]
    fn hand_computed_binary() {
        // Four classes; gt / pred over 10 voxels, two of them masked.
        //   k:      0  1  2  3  4  5  6  7  8  9
        //   gt:     0  0  1  1  2  2  0  3  1  255
        //   pred:   0  1  1  0  2  1  0  3  2  1
        //   invalid:                              k=8
        let gt = [0, 0, 1, 1, 2, 2, 0, 3, 1, 255];
        let pred = [0, 1, 1, 0, 2, 1, 0, 3, 2, 1];
        let mut invalid = [false; 10];
        invalid[8] = true;
        let mut e = CompletionEvaluator::new(4);
        e.add_mapped(&pred, &gt, &invalid).unwrap();
        // Scored voxels: 0..=7 (8 voxels). Occupied-occupied: k 2, 4, 5, 7 = 4.
        // Pred occupied: 1, 2, 4, 5, 7 = 5. GT occupied: 2, 3, 4, 5, 7 = 5. C[0][0]: k 0, 6 = 2.
        let s = e.scores();
        assert_eq!(s.voxels, 8);
        assert!((s.iou - 4.0 / 6.0).abs() < 1e-12);
        assert!((s.precision - 4.0 / 5.0).abs() < 1e-6);
        assert!((s.recall - 4.0 / 5.0).abs() < 1e-6);
        // Class 1: TP k2 = 1, FP (pred 1, gt != 1) k1, k5 = 2, FN (gt 1, pred != 1) k3 = 1.
        assert!((s.class_iou[1] - 1.0 / 4.0).abs() < 1e-12);
        assert!((s.class_precision[1] - 1.0 / 3.0).abs() < 1e-12);
        assert!((s.class_recall[1] - 1.0 / 2.0).abs() < 1e-12);
        // Class 2: TP k4 = 1, FP 0, FN k5 = 1.
        assert!((s.class_iou[2] - 0.5).abs() < 1e-12);
        assert!((s.class_precision[2] - 1.0).abs() < 1e-12);
        assert!((s.class_recall[2] - 0.5).abs() < 1e-12);
        // Ground-truth voxels per class: k 0, 1, 6 / 2, 3 / 4, 5 / 7 (k 8 invalid, k 9 ignored).
        assert_eq!(s.class_voxels, vec![3, 2, 2, 1]);
        // Class 3: TP 1.
        assert!((s.class_iou[3] - 1.0).abs() < 1e-12);
        assert!((s.miou - (0.25 + 0.5 + 1.0) / 3.0).abs() < 1e-12);
    }

    #[test]
    fn accumulates_over_frames_not_averages() {
        // Frame A: IoU 1/1; frame B: IoU 1/3. Accumulated: 2/4, not the mean 2/3.
        let mut e = CompletionEvaluator::new(2);
        e.add_mapped(&[1, 0], &[1, 0], &[false; 2]).unwrap();
        e.add_mapped(&[1, 1, 0], &[1, 0, 1], &[false; 3]).unwrap();
        let s = e.scores();
        assert_eq!(s.frames, 2);
        assert!((s.iou - 0.5).abs() < 1e-12);
        let mut a = CompletionEvaluator::new(2);
        a.add_mapped(&[1, 0], &[1, 0], &[false; 2]).unwrap();
        let mut b = CompletionEvaluator::new(2);
        b.add_mapped(&[1, 1, 0], &[1, 0, 1], &[false; 3]).unwrap();
        a.merge(&b);
        assert_eq!(a, e);
    }

    #[test]
    fn raw_labels_with_the_255_rule() {
        let map = LabelMap::semantic_kitti();
        let lut = map.completion_lut();
        // gt raw: 0 empty, 40 road, 52 other-structure (ignored), 99 (ignored), 10 car.
        let gt = [0u16, 40, 52, 99, 10];
        let pred = [40u16, 40, 0, 0, 0];
        let mut e = CompletionEvaluator::for_label_map(map);
        e.add_raw(&pred, &gt, &[false; 5], &lut).unwrap();
        let s = e.scores();
        assert_eq!(s.voxels, 3, "the two ignored voxels are not scored");
        assert_eq!((s.true_positive, s.false_positive, s.false_negative), (1, 1, 1));
        assert!((s.iou - 1.0 / 3.0).abs() < 1e-12);
        // Predicting raw 1 (outlier -> 255) is refused, as the official script refuses it.
        let err = e.add_raw(&[1, 0, 0, 0, 0], &gt, &[false; 5], &lut).unwrap_err();
        assert_eq!(err.voxel, 0);
    }

    #[test]
    fn ground_truth_against_itself_is_perfect() {
        let map = LabelMap::semantic_kitti();
        let lut = map.completion_lut();
        let gt: Vec<u16> = (0..5000)
            .map(|i| [0u16, 40, 48, 50, 70, 10, 1, 81][i % 8])
            .collect();
        let mut e = CompletionEvaluator::for_label_map(map);
        e.add_raw(&gt, &gt, &vec![false; gt.len()], &lut).unwrap();
        let s = e.scores();
        assert!((s.iou - 1.0).abs() < 1e-12);
        assert!((s.precision - 1.0).abs() < 1e-6 && (s.recall - 1.0).abs() < 1e-6);
        for c in [9, 11, 13, 15, 1, 19] {
            assert!((s.class_iou[c] - 1.0).abs() < 1e-12, "class {c}");
        }
    }
}
