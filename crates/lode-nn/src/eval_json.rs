//! The JSON form of an evaluation: what `lode eval --json` prints (and `lode fit --json`
//! under `scores`), and what `lode compare` reads back. One type, serialised and parsed, so
//! the writer and the reader cannot drift apart.
//!
//! Fields are in alphabetical order, and thresholds are widened to f64 as they always were
//! printed, so the output is byte for byte what earlier versions wrote.

use lode_geom::Carving;
use serde::{Deserialize, Serialize};

use crate::eval::EvalReport;

/// An evaluation as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalJson {
    /// The threshold with the highest IoU.
    pub best_threshold: f64,
    /// The carving applied (`null`: none, the paper's protocol).
    #[serde(default)]
    pub carving: Option<CarvingJson>,
    /// The checkpoint evaluated (absent for a baseline).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<String>,
    /// Frames scored.
    pub frames: usize,
    /// The input occupancy scored as a prediction.
    pub input: InputJson,
    /// Counts per z-layer at the best threshold (`--per-layer`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub per_layer: Option<PerLayerJson>,
    /// Semantic scores (a semantic model on a ground truth of more than one class only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub semantic: Option<SemanticJson>,
    /// The sequences scored (`null` where the caller named none).
    #[serde(default)]
    pub sequences: Option<Vec<String>>,
    /// Every threshold.
    pub thresholds: Vec<ThresholdJson>,
}

/// The input's own scores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputJson {
    /// IoU.
    pub iou: f64,
    /// Precision.
    pub precision: f64,
    /// Recall.
    pub recall: f64,
}

/// The scores at one threshold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThresholdJson {
    /// Occupied in the ground truth, predicted empty.
    pub false_negative: u64,
    /// Predicted occupied, empty in the ground truth.
    pub false_positive: u64,
    /// IoU.
    pub iou: f64,
    /// Precision.
    pub precision: f64,
    /// Recall.
    pub recall: f64,
    /// `v_th`.
    pub threshold: f64,
    /// Occupied in both.
    pub true_positive: u64,
}

/// The carving margins ([`Carving`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CarvingJson {
    /// The shortest stop, metres.
    pub min_margin: f64,
    /// The stop as a fraction of the ray's length.
    pub rel_margin: f64,
}

/// Counts per z-layer at one threshold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerLayerJson {
    /// Every layer, bottom first.
    pub layers: Vec<LayerJson>,
    /// The threshold they were counted at.
    pub threshold: f64,
}

/// One z-layer's counts ([`crate::LayerCounts`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LayerJson {
    /// False negatives.
    pub false_negative: u64,
    /// False positives.
    pub false_positive: u64,
    /// False positives at the ground's level.
    pub false_positive_at_ground: u64,
    /// The input's IoU in this layer.
    pub input_iou: f64,
    /// IoU.
    pub iou: f64,
    /// True positives.
    pub true_positive: u64,
    /// Scored voxels.
    pub voxels: u64,
    /// The layer.
    pub z: usize,
}

/// Semantic scores: mIoU per threshold and per-class IoU at the best one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SemanticJson {
    /// IoU of classes 1.. at the best threshold.
    pub class_iou: Vec<ClassIouJson>,
    /// The per-class label biases added to extension B's logits (`lode calibrate`; absent:
    /// the reference's plain argmax).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_bias: Option<Vec<f32>>,
    /// The per-class v_th scales of extension B's labels (`lode calibrate`; absent: every
    /// class kept at v_th).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_scale: Option<Vec<f32>>,
    /// mIoU at the best threshold.
    pub miou: f64,
    /// mIoU at every threshold.
    pub miou_per_threshold: Vec<MiouJson>,
}

/// One class's scores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassIouJson {
    /// The class index.
    pub class: usize,
    /// Scored ground-truth voxels of the class (absent from reports written before 2026-12-22).
    #[serde(default)]
    pub ground_truth_voxels: u64,
    /// IoU.
    pub iou: f64,
    /// The class name from the dataset's label map.
    pub name: String,
    /// Precision (absent from reports written before 2026-12-22).
    #[serde(default)]
    pub precision: f64,
    /// Recall (absent from reports written before 2026-12-22).
    #[serde(default)]
    pub recall: f64,
}

/// mIoU at one threshold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MiouJson {
    /// mIoU.
    pub miou: f64,
    /// `v_th`.
    pub threshold: f64,
}

impl EvalReport {
    /// The report as JSON: scores per threshold, the semantic scores of a semantic model
    /// (classes named by `map`), the per-layer counts with `per_layer`; the carving, sequences
    /// and checkpoint are the caller's to fill in.
    pub fn to_json(&self, map: &lode_data::LabelMap, per_layer: bool) -> EvalJson {
        let best = &self.thresholds[self.best];
        EvalJson {
            best_threshold: best.threshold as f64,
            carving: None,
            checkpoint: None,
            frames: self.frames,
            input: InputJson {
                iou: self.input.iou,
                precision: self.input.precision,
                recall: self.input.recall,
            },
            per_layer: per_layer.then(|| PerLayerJson {
                layers: self
                    .per_layer
                    .iter()
                    .zip(&self.input_per_layer)
                    .map(|(l, i)| LayerJson {
                        false_negative: l.false_negative,
                        false_positive: l.false_positive,
                        false_positive_at_ground: l.false_positive_at_ground,
                        input_iou: i.iou(),
                        iou: l.iou(),
                        true_positive: l.true_positive,
                        voxels: l.voxels,
                        z: l.z,
                    })
                    .collect(),
                threshold: best.threshold as f64,
            }),
            semantic: self.semantic.then(|| SemanticJson {
                class_iou: best
                    .scores
                    .class_iou
                    .iter()
                    .enumerate()
                    .skip(1)
                    .map(|(c, &iou)| ClassIouJson {
                        class: c,
                        ground_truth_voxels: best.scores.class_voxels[c],
                        iou,
                        name: map.classes.get(c).cloned().unwrap_or_default(),
                        precision: best.scores.class_precision[c],
                        recall: best.scores.class_recall[c],
                    })
                    .collect(),
                label_bias: None,
                label_scale: None,
                miou: best.scores.miou,
                miou_per_threshold: self
                    .thresholds
                    .iter()
                    .map(|t| MiouJson {
                        miou: t.scores.miou,
                        threshold: t.threshold as f64,
                    })
                    .collect(),
            }),
            sequences: None,
            thresholds: self
                .thresholds
                .iter()
                .map(|t| ThresholdJson {
                    false_negative: t.scores.false_negative,
                    false_positive: t.scores.false_positive,
                    iou: t.scores.iou,
                    precision: t.scores.precision,
                    recall: t.scores.recall,
                    threshold: t.threshold as f64,
                    true_positive: t.scores.true_positive,
                })
                .collect(),
        }
    }
}

impl From<&Carving> for CarvingJson {
    fn from(c: &Carving) -> Self {
        Self {
            min_margin: c.min_margin as f64,
            rel_margin: c.rel_margin as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use lode_data::{LabelMap, VOLUME_VOXELS, VoxelFrame};

    use super::*;
    use crate::eval::ThresholdEvaluator;

    fn report(semantic: bool) -> (EvalReport, &'static LabelMap) {
        let map = LabelMap::semantic_kitti();
        let mut ev = ThresholdEvaluator::new(&[0.02, 0.01], map);
        // A ground truth of cars (raw 10) and roads (raw 40) in the first voxels; an SDF that
        // finds some of them at one threshold and more at the other.
        let mut labels = vec![0u16; VOLUME_VOXELS];
        let mut sdf = vec![1.0f32; VOLUME_VOXELS];
        for k in 0..400 {
            labels[k] = if k % 2 == 0 { 10 } else { 40 };
            sdf[k] = if k % 3 == 0 { 0.015 } else { 0.005 };
        }
        for f in sdf.iter_mut().skip(400).take(50) {
            *f = 0.001;
        }
        let frame = VoxelFrame {
            input: (0..VOLUME_VOXELS).map(|k| k < 100).collect(),
            labels: Some(labels),
            invalid: vec![false; VOLUME_VOXELS],
        };
        if semantic {
            let classes: Vec<u8> = (0..VOLUME_VOXELS)
                .map(|k| if k % 2 == 0 { 1 } else { 9 })
                .collect();
            ev.add_with_classes(&sdf, Some(&classes), &frame).unwrap();
        } else {
            ev.add(&sdf, &frame).unwrap();
        }
        (ev.report(), map)
    }

    /// `a` and `b` have the same keys, strings and integers, and floats equal to 1e-15.
    fn same_json(a: &serde_json::Value, b: &serde_json::Value) {
        use serde_json::Value;
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                assert_eq!(x.keys().collect::<Vec<_>>(), y.keys().collect::<Vec<_>>());
                x.iter().for_each(|(k, v)| same_json(v, &y[k]));
            }
            (Value::Array(x), Value::Array(y)) => {
                assert_eq!(x.len(), y.len());
                x.iter().zip(y).for_each(|(v, w)| same_json(v, w));
            }
            (Value::Number(x), Value::Number(y)) if x.is_f64() || y.is_f64() => {
                let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
                assert!((x - y).abs() <= 1e-15 * x.abs().max(1.0), "{x} vs {y}");
            }
            _ => assert_eq!(a, b),
        }
    }

    #[test]
    fn the_json_round_trips_and_is_what_the_old_writer_printed() {
        for (semantic, per_layer) in [(false, false), (true, true)] {
            let (r, map) = report(semantic);
            let mut j = r.to_json(map, per_layer);
            j.sequences = Some(vec!["08".into()]);
            j.carving = Some(CarvingJson::from(&Carving::DEFAULT));
            j.checkpoint = semantic.then(|| "m.safetensors".to_string());
            let text = serde_json::to_string_pretty(&j).unwrap();
            // The old writer built a serde_json::Value, whose keys are sorted: the struct's
            // field order must give the same bytes.
            let value = serde_json::to_value(&j).unwrap();
            assert_eq!(text, serde_json::to_string_pretty(&value).unwrap());
            // Read back: the same document (serde_json's parser may move a float's last bit).
            let back: EvalJson = serde_json::from_str(&text).unwrap();
            same_json(&serde_json::to_value(&back).unwrap(), &value);
            assert_eq!(j.semantic.is_some(), semantic);
            assert_eq!(j.per_layer.is_some(), per_layer);
            assert_eq!(text.contains("\"checkpoint\""), semantic);
            // The figures are the report's.
            let best = &r.thresholds[r.best];
            assert_eq!(j.best_threshold, best.threshold as f64);
            assert_eq!(j.thresholds[r.best].true_positive, best.scores.true_positive);
            assert_eq!(j.input.iou, r.input.iou);
        }
        // A file with a field this schema does not know is not silently read.
        let (r, map) = report(false);
        let mut v = serde_json::to_value(r.to_json(map, false)).unwrap();
        v["extra"] = serde_json::json!(1);
        assert!(serde_json::from_value::<EvalJson>(v).is_err());
    }
}
