//! Per-class label biases for extension B: a post-process, not part of the paper.
//!
//! The reference labels a kept voxel with the argmax of its label head's logits. The head is
//! trained with class weights `(max f / f_c)^(1/3)`, which lift the rare classes: on the
//! synthetic validation split the shipped model predicts fence ten times as often as there is
//! fence (precision 6 %, recall 63 %), while it rarely dares to say bicyclist (precision 34 %,
//! recall 4 %). Adding one bias per class to the logits before the argmax moves each class's
//! decision boundary; [`LabelCalibration::fit`] chooses the biases that maximise the mIoU of
//! `evaluate_completion.py` on a calibration split (coordinate ascent, each class's bias
//! exactly optimal given the others), and the checkpoint keeps them (`lode calibrate`).
//!
//! The same fit can also tighten v_th per class: a voxel labelled `c` is kept only where
//! `abs(f) < s_c v_th`, `s_c` in (0, 1] ([`LabelCalibration::best_scale`], exact as well).
//! On the synthetic data the model is surest of a fence, a trunk or a pole right at the
//! surface, and the voxels it keeps farther out are mostly empty in the ground truth; the
//! completion IoU barely moves (docs/RESULTS.md). Scales never exceed 1, so no voxel the plain
//! threshold drops is ever labelled, and inference queries the label head at no more voxels.
//! Calibrate on frames the evaluation does not score.

use lode_data::{CompletionLut, IGNORED, VoxelFrame};

/// The class of the largest biased logit, `argmax_c (logits[c] + bias[c])`; the first on a tie.
pub fn biased_argmax(logits: &[f32], bias: &[f32]) -> u8 {
    let mut best = 0usize;
    let mut top = f32::NEG_INFINITY;
    for (c, (l, b)) in logits.iter().zip(bias).enumerate() {
        let v = l + b;
        if v > top {
            top = v;
            best = c;
        }
    }
    best as u8
}

/// Whether a voxel of `abs_f = abs(f)` and v_th scale `s` is kept at `threshold`: `abs(f) / s
/// < v_th`, the very test [`crate::Lode::apply_label_scale`]'s field meets in an evaluation
/// (`abs(f) < v_th` where `s` is 1).
pub fn kept_at_scale(abs_f: f32, s: f32, threshold: f32) -> bool {
    if s < 1.0 {
        abs_f / s < threshold
    } else {
        abs_f < threshold
    }
}

/// The class a calibrated label decision gives a voxel of label-head logits `logits` and
/// `abs(f) = abs_f` at `threshold`: the biased argmax `c` ([`biased_argmax`]), or 0 (empty)
/// where [`kept_at_scale`] drops it at `scale[c]`. `scale[0]` is 1.
pub fn calibrated_class(logits: &[f32], abs_f: f32, threshold: f32, bias: &[f32], scale: &[f32]) -> u8 {
    let c = biased_argmax(logits, bias);
    if kept_at_scale(abs_f, scale[c as usize], threshold) {
        c
    } else {
        0
    }
}

/// The voxels of a calibration split that a label decision can change, and the counts it
/// cannot: for a threshold v_th, every scored voxel (valid, ground truth not 255) with
/// `abs(f) < v_th` keeps its label head's logits, its `abs(f)` and its ground-truth class;
/// every scored voxel of a class `c >= 1` outside that set is a false negative of `c`
/// whatever the decision.
#[derive(Debug, Clone)]
pub struct LabelCalibration {
    classes: usize,
    logits: Vec<f32>,
    /// `abs(f)` of each voxel.
    dist: Vec<f32>,
    truth: Vec<u8>,
    missed: Vec<u64>,
    /// The v_th of every frame (0 before the first).
    threshold: f32,
    frames: usize,
}

/// Per-class counts of one label decision: predicted, ground truth, true positives.
#[derive(Debug, Clone)]
struct Counts {
    pred: Vec<u64>,
    gt: Vec<u64>,
    tp: Vec<u64>,
}

fn iou(pred: u64, gt: u64, tp: u64) -> f64 {
    // evaluate_completion.py: TP / (TP + FP + FN + 1e-15), FP = pred - TP, FN = gt - TP.
    tp as f64 / ((pred + gt - tp) as f64 + 1e-15)
}

impl Counts {
    /// No voxel decided yet; `missed` false negatives per class.
    fn new(missed: &[u64]) -> Self {
        let n = missed.len();
        Self {
            pred: vec![0; n],
            gt: missed.to_vec(),
            tp: vec![0; n],
        }
    }

    /// Counts a voxel of ground truth `t` predicted as `p` (class 0: empty, not counted).
    fn add(&mut self, p: usize, t: usize) {
        if p != 0 {
            self.pred[p] += 1;
        }
        if t != 0 {
            self.gt[t] += 1;
            if p == t {
                self.tp[t] += 1;
            }
        }
    }

    /// Undoes [`Counts::add`].
    fn remove(&mut self, p: usize, t: usize) {
        if p != 0 {
            self.pred[p] -= 1;
        }
        if t != 0 {
            self.gt[t] -= 1;
            if p == t {
                self.tp[t] -= 1;
            }
        }
    }

    /// Class `k`'s IoU (0 for class 0, which the mIoU leaves out).
    fn class_iou(&self, k: usize) -> f64 {
        if k == 0 {
            0.0
        } else {
            iou(self.pred[k], self.gt[k], self.tp[k])
        }
    }

    fn miou(&self) -> f64 {
        let n = self.pred.len();
        if n < 2 {
            return 0.0;
        }
        (1..n).map(|c| self.class_iou(c)).sum::<f64>() / (n - 1) as f64
    }
}

impl LabelCalibration {
    /// Empty, for a model of `classes` classes (class 0 empty).
    pub fn new(classes: usize) -> Self {
        Self {
            classes,
            logits: Vec::new(),
            dist: Vec::new(),
            truth: Vec::new(),
            missed: vec![0; classes],
            threshold: 0.0,
            frames: 0,
        }
    }

    /// Classes, class 0 included.
    pub fn classes(&self) -> usize {
        self.classes
    }

    /// Frames added.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Voxels whose label the biases decide.
    pub fn voxels(&self) -> usize {
        self.truth.len()
    }

    /// Adds a frame: `sdf` at every voxel centre (z fastest), `logits` of the voxels
    /// `kept` (row-major, `classes` per voxel), `threshold` the v_th that keeps a voxel, `lut`
    /// the dataset's learning map. Every voxel with `abs(f) < threshold` must be in `kept`.
    pub fn add_frame(
        &mut self,
        sdf: &[f32],
        kept: &[u32],
        logits: &[f32],
        threshold: f32,
        frame: &VoxelFrame,
        lut: &CompletionLut,
    ) -> candle_core::Result<()> {
        let Some(labels) = &frame.labels else {
            candle_core::bail!("label calibration needs ground truth: the frame has no voxels/*.label");
        };
        if labels.len() != sdf.len() || frame.invalid.len() != sdf.len() {
            candle_core::bail!(
                "label calibration: {} SDF values for a grid of {} voxels",
                sdf.len(),
                labels.len()
            );
        }
        if self.frames > 0 && threshold != self.threshold {
            candle_core::bail!(
                "label calibration: v_th {threshold} for a frame, {} for the others",
                self.threshold
            );
        }
        if logits.len() != kept.len() * self.classes {
            candle_core::bail!(
                "label calibration: {} logits for {} voxels of {} classes",
                logits.len(),
                kept.len(),
                self.classes
            );
        }
        let mut row = vec![usize::MAX; sdf.len()];
        for (i, &k) in kept.iter().enumerate() {
            row[k as usize] = i;
        }
        let mut logit_rows = Vec::new();
        let mut dist = Vec::new();
        let mut truth = Vec::new();
        let mut missed = vec![0u64; self.classes];
        for (k, (&f, (&l, &inv))) in sdf.iter().zip(labels.iter().zip(&frame.invalid)).enumerate() {
            let t = lut.map(l);
            if inv || t == IGNORED {
                continue;
            }
            if t as usize >= self.classes {
                candle_core::bail!(
                    "label calibration: ground-truth class {t} for {} classes",
                    self.classes
                );
            }
            if f.abs() < threshold {
                let i = row[k];
                if i == usize::MAX {
                    candle_core::bail!("label calibration: voxel {k} is kept but has no logits");
                }
                logit_rows.extend_from_slice(&logits[i * self.classes..(i + 1) * self.classes]);
                dist.push(f.abs());
                truth.push(t);
            } else if t != 0 {
                missed[t as usize] += 1;
            }
        }
        self.logits.extend(logit_rows);
        self.dist.extend(dist);
        self.truth.extend(truth);
        self.missed.iter_mut().zip(missed).for_each(|(m, n)| *m += n);
        self.threshold = threshold;
        self.frames += 1;
        Ok(())
    }

    fn counts(&self, rule: &LabelRule) -> Counts {
        let mut c = Counts::new(&self.missed);
        for ((row, &d), &t) in self
            .logits
            .chunks_exact(self.classes)
            .zip(&self.dist)
            .zip(&self.truth)
        {
            c.add(
                calibrated_class(row, d, self.threshold, &rule.bias, &rule.scale) as usize,
                t as usize,
            );
        }
        c
    }

    /// The mIoU over classes `1..N` (`evaluate_completion.py`'s) of the split's voxels with
    /// the label decision `rule` ([`LabelRule::plain`]: the reference's argmax).
    pub fn miou(&self, rule: &LabelRule) -> f64 {
        self.counts(rule).miou()
    }

    /// Every class's IoU with the label decision `rule` (class 0, empty, is not scored: 0).
    pub fn class_iou(&self, rule: &LabelRule) -> Vec<f64> {
        let c = self.counts(rule);
        (0..self.classes).map(|k| c.class_iou(k)).collect()
    }

    /// Completion IoU (occupied = any class but 0) of the split's voxels with `rule`: the
    /// scored voxels the calibration keeps, plus those it missed.
    pub fn completion_iou(&self, rule: &LabelRule) -> f64 {
        let gt_missed: u64 = self.missed[1..].iter().sum();
        let (mut pred, mut gt, mut tp) = (0u64, gt_missed, 0u64);
        for ((row, &d), &t) in self
            .logits
            .chunks_exact(self.classes)
            .zip(&self.dist)
            .zip(&self.truth)
        {
            let p = calibrated_class(row, d, self.threshold, &rule.bias, &rule.scale) != 0;
            pred += p as u64;
            gt += (t != 0) as u64;
            tp += (p && t != 0) as u64;
        }
        iou(pred, gt, tp)
    }

    /// The bias of class `c` in `[-limit, limit]` that maximises the mIoU with the other
    /// biases as in `bias`, and that mIoU. Exact: class `c` wins a voxel exactly when its bias
    /// exceeds the margin `max_{k != c} (l_k + b_k) - l_c`, so a sweep over the sorted
    /// margins visits every distinct decision. Of equal optima, the one nearest the current
    /// bias.
    fn best_bias(&self, rule: &LabelRule, c: usize, limit: f32) -> (f32, f64) {
        let n = self.classes;
        let (bias, scale) = (&rule.bias, &rule.scale);
        // What a voxel at `d` labelled k is predicted as: k, or empty beyond k's scale.
        let kept = |k: usize, d: f32| {
            if kept_at_scale(d, scale[k], self.threshold) {
                k
            } else {
                0
            }
        };
        // The decision without class c: the best other class and the margin c must beat.
        let mut others: Vec<(f32, u8, u8, f32)> = Vec::with_capacity(self.truth.len());
        for ((row, &d), &t) in self.logits.chunks_exact(n).zip(&self.dist).zip(&self.truth) {
            let mut best = usize::MAX;
            let mut top = f32::NEG_INFINITY;
            for k in (0..n).filter(|&k| k != c) {
                let v = row[k] + bias[k];
                if v > top {
                    top = v;
                    best = k;
                }
            }
            others.push((top - row[c], best as u8, t, d));
        }
        others.sort_by(|a, b| a.0.total_cmp(&b.0));
        // State j: the j voxels of smallest margin go to c (bias in (m_{j-1}, m_j)).
        let mut counts = Counts::new(&self.missed);
        for &(_, a, t, d) in &others {
            counts.add(kept(a as usize, d), t as usize);
        }
        let mut sum: f64 = (1..n).map(|k| counts.class_iou(k)).sum();
        let denom = (n.max(2) - 1) as f64;
        let current = bias[c];
        let mut best: Option<(f32, f64)> = None;
        let mut lo = f32::NEG_INFINITY;
        for j in 0..=others.len() {
            // State j holds for biases in (lo, hi); its representative lies in [-limit, limit].
            let hi = others.get(j).map_or(f32::INFINITY, |o| o.0);
            let (l, h) = (lo.max(-limit), hi.min(limit));
            if l < h {
                let b = if current > l && current < h {
                    current
                } else {
                    0.5 * (l + h)
                };
                let m = sum / denom;
                let better = best.is_none_or(|(bb, bm)| {
                    m > bm + 1e-9 || ((m - bm).abs() <= 1e-9 && (b - current).abs() < (bb - current).abs())
                });
                if better {
                    best = Some((b, m));
                }
            }
            if j == others.len() || hi > limit {
                break;
            }
            // Voxel j moves from its best other class a (never c) to c, each of them kept
            // or empty by its scale.
            let (_, a, t, d) = others[j];
            let (from, to, t) = (kept(a as usize, d), kept(c, d), t as usize);
            if from != to {
                sum -= counts.class_iou(from) + counts.class_iou(to);
                counts.remove(from, t);
                counts.add(to, t);
                sum += counts.class_iou(from) + counts.class_iou(to);
            }
            lo = hi;
        }
        best.unwrap_or((current, self.miou(rule)))
    }

    /// The v_th scale of class `c` in (0, 1] that maximises the mIoU with the rest of `rule`
    /// as it is, and that mIoU. Exact: of the voxels whose biased argmax is `c`, a scale `s`
    /// keeps those with `abs(f) / v_th < s` and empties the others, which changes class
    /// `c`'s IoU alone; a sweep over their sorted `abs(f)` visits every distinct choice. Of
    /// equal optima, the one nearest the current scale. (The fit recounts each choice with
    /// [`kept_at_scale`], so a rounding at a boundary never lowers its mIoU.)
    fn best_scale(&self, rule: &LabelRule, c: usize) -> (f32, f64) {
        let n = self.classes;
        let mut mine: Vec<(f32, u8)> = Vec::new();
        let mut counts = Counts::new(&self.missed);
        for ((row, &d), &t) in self.logits.chunks_exact(n).zip(&self.dist).zip(&self.truth) {
            let k = biased_argmax(row, &rule.bias) as usize;
            if k == c {
                mine.push((d / self.threshold, t));
                counts.add(0, t as usize);
            } else {
                let kept = kept_at_scale(d, rule.scale[k], self.threshold);
                counts.add(if kept { k } else { 0 }, t as usize);
            }
        }
        mine.sort_by(|a, b| a.0.total_cmp(&b.0));
        let rest: f64 = (1..n).filter(|&k| k != c).map(|k| counts.class_iou(k)).sum();
        let denom = (n.max(2) - 1) as f64;
        let current = rule.scale[c];
        let mut best: Option<(f32, f64)> = None;
        // State j keeps the j nearest voxels: scale in (d_{j-1}, d_j], or (d_{last}, 1].
        let mut lo = 0.0f32;
        for j in 0..=mine.len() {
            let hi = mine.get(j).map_or(1.0, |m| m.0.min(1.0));
            if lo < hi || (j == mine.len() && lo <= hi) {
                let s = if current > lo && current <= hi {
                    current
                } else if j == mine.len() {
                    1.0
                } else {
                    0.5 * (lo + hi)
                };
                let m = (rest + counts.class_iou(c)) / denom;
                let better = best.is_none_or(|(bs, bm)| {
                    m > bm + 1e-9 || ((m - bm).abs() <= 1e-9 && (s - current).abs() < (bs - current).abs())
                });
                if better {
                    best = Some((s, m));
                }
            }
            if j == mine.len() {
                break;
            }
            let (d, t) = mine[j];
            counts.remove(0, t as usize);
            counts.add(c, t as usize);
            lo = d.max(lo);
        }
        best.unwrap_or((current, self.miou(rule)))
    }

    /// Whether the split's ground truth holds class `c` (in a scored voxel).
    fn present(&self, c: usize) -> bool {
        self.missed[c] > 0 || self.truth.iter().any(|&t| t as usize == c)
    }

    /// How many classes `1..N` the split's ground truth holds. Under two, it cannot judge a
    /// label decision (a geometry-only ground truth, as the real-frame proxy's, marks every
    /// surface as one class).
    pub fn ground_truth_classes(&self) -> usize {
        (1..self.classes).filter(|&c| self.present(c)).count()
    }

    /// The label decision that maximises the mIoU: coordinate ascent over the classes `1..N`
    /// the split's ground truth holds, each bias in `[-limit, limit]` and, with `scales`, each
    /// class's v_th scale in (0, 1] after its bias, for `rounds` rounds or until a round gains
    /// less than 1e-6. Class 0 (empty) keeps bias 0 and scale 1, as only differences matter,
    /// and so does every class the split lacks: its IoU there is 0 however often it is
    /// predicted, so its bias would only trade the other classes' voxels on this split (a
    /// larger one makes it a dustbin for their doubtful voxels, a smaller one silences it),
    /// and data that holds the class would pay for either. The mIoU never falls from the plain
    /// argmax's.
    pub fn fit(&self, rounds: usize, limit: f32, scales: bool) -> LabelRule {
        let mut rule = LabelRule::plain(self.classes);
        let mut m = self.miou(&rule);
        let fitted: Vec<usize> = (1..self.classes).filter(|&c| self.present(c)).collect();
        // Recounted after each move, so that a rounding at a margin can never lower the mIoU.
        let accept = |rule: &mut LabelRule, old: LabelRule, m: &mut f64| {
            let mb = self.miou(rule);
            if mb > *m {
                *m = mb;
            } else {
                *rule = old;
            }
        };
        for _ in 0..rounds {
            let start = m;
            for &c in &fitted {
                let (b, _) = self.best_bias(&rule, c, limit);
                let old = rule.clone();
                rule.bias[c] = b;
                accept(&mut rule, old, &mut m);
                if scales {
                    let (s, _) = self.best_scale(&rule, c);
                    let old = rule.clone();
                    rule.scale[c] = s;
                    accept(&mut rule, old, &mut m);
                }
            }
            if m - start < 1e-6 {
                break;
            }
        }
        rule
    }
}

/// Extension B's calibrated label decision ([`calibrated_class`]): one bias per class added
/// to the label head's logits, and one scale per class of v_th, in (0, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct LabelRule {
    /// Added to the logits before the argmax.
    pub bias: Vec<f32>,
    /// A voxel labelled `c` is kept only where `abs(f) < scale[c] v_th`; `scale[0]` is 1.
    pub scale: Vec<f32>,
}

impl LabelRule {
    /// The reference's plain argmax: biases 0, scales 1.
    pub fn plain(classes: usize) -> Self {
        Self {
            bias: vec![0.0; classes],
            scale: vec![1.0; classes],
        }
    }

    /// Whether any scale is below 1.
    pub fn has_scales(&self) -> bool {
        self.scale.iter().any(|&s| s < 1.0)
    }
}

/// Label biases as the checkpoint's `label_bias` entry (or scales as its `label_scale`):
/// comma separated.
pub fn format_label_bias(bias: &[f32]) -> String {
    bias.iter().map(|b| b.to_string()).collect::<Vec<_>>().join(",")
}

/// Parses a checkpoint's `label_scale` entry: one v_th scale per class, each in (0, 1], the
/// first (class 0, empty) 1.
pub fn parse_label_scale(s: &str) -> Result<Vec<f32>, String> {
    let v = parse_per_class("label_scale", s)?;
    if let Some(x) = v.iter().find(|&&x| !(x > 0.0 && x <= 1.0)) {
        return Err(format!("label_scale: {x} is not in (0, 1]"));
    }
    if v.first().is_some_and(|&x| x != 1.0) {
        return Err("label_scale: class 0 (empty) must have scale 1".into());
    }
    Ok(v)
}

/// Parses a checkpoint's `label_bias` entry ([`format_label_bias`]).
pub fn parse_label_bias(s: &str) -> Result<Vec<f32>, String> {
    parse_per_class("label_bias", s)
}

/// Comma-separated finite numbers, one per class, of the checkpoint entry `key`.
fn parse_per_class(key: &str, s: &str) -> Result<Vec<f32>, String> {
    s.split(',')
        .map(|x| {
            let v: f32 = x
                .trim()
                .parse()
                .map_err(|_| format!("{key}: {x:?} is not a number"))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(format!("{key}: {x:?} is not finite"))
            }
        })
        .collect()
}

/// Collects a model's [`LabelCalibration`] at `threshold` over frames `(sequence_dir,
/// frame)`, the MLP queried in `region`, carved as [`crate::evaluate_frames`] carves, calling
/// `on_frame` after each. An error for a model without a label head (extension A labels by
/// nearest neighbour, geometry models have no labels) or of another class count than `map`.
pub fn collect_label_calibration(
    model: &crate::Lode,
    frames: &[(std::path::PathBuf, u32)],
    threshold: f32,
    map: &lode_data::LabelMap,
    region: crate::QueryRegion,
    carving: Option<&lode_geom::Carving>,
    mut on_frame: impl FnMut(),
) -> crate::NnResult<LabelCalibration> {
    if model.label_head().is_none() {
        return Err(candle_core::Error::msg(
            "label biases calibrate extension B's label head: the model has none (a geometry model, or extension A, which labels by nearest neighbour)",
        )
        .into());
    }
    model.check_classes(map)?;
    let lut = map.completion_lut();
    let mut cal = LabelCalibration::new(map.num_classes());
    for (dir, f) in frames {
        let frame = VoxelFrame::read(dir, *f)?;
        let encoded = model.encode(&crate::input_coords(&frame)?)?;
        let sdf = crate::completion_field(model, &encoded, &frame.input, 1, region, carving)?;
        let kept: Vec<u32> = sdf
            .iter()
            .enumerate()
            .filter(|(_, v)| v.abs() < threshold)
            .map(|(k, _)| k as u32)
            .collect();
        let logits = model
            .label_logits_at_voxels(&encoded, &kept)?
            .expect("a model with a label head has logits");
        cal.add_frame(&sdf, &kept, &logits, threshold, &frame, &lut)
            .map_err(|e| crate::NnError::dataset(dir, format!("frame {f:06}: {e}")))?;
        on_frame();
    }
    Ok(cal)
}

#[cfg(test)]
mod tests {
    use super::*;
    use lode_data::CompletionEvaluator;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A calibration set of `n` voxels over `classes` classes: ground truth drawn with
    /// class 0 common, logits that favour the true class (noisy), class `inflated` lifted by
    /// `lift` everywhere; plus `missed` false negatives per class.
    fn random_set(n: usize, classes: usize, inflated: usize, lift: f32, seed: u64) -> LabelCalibration {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut cal = LabelCalibration::new(classes);
        for _ in 0..n {
            let t = if rng.random::<f32>() < 0.3 {
                0
            } else {
                rng.random_range(1..classes)
            };
            for c in 0..classes {
                let mut l = rng.random::<f32>() * 2.0 - 1.0;
                if c == t {
                    l += 0.8;
                }
                if c == inflated {
                    l += lift;
                }
                cal.logits.push(l);
            }
            cal.dist.push(rng.random::<f32>() * 0.02);
            cal.truth.push(t as u8);
        }
        for c in 1..classes {
            cal.missed[c] = rng.random_range(0..20);
        }
        cal.threshold = 0.02;
        cal
    }

    #[test]
    fn the_biased_argmax_takes_the_largest_sum_and_the_first_on_a_tie() {
        assert_eq!(biased_argmax(&[1.0, 2.0, 0.5], &[0.0; 3]), 1);
        assert_eq!(biased_argmax(&[1.0, 2.0, 0.5], &[0.0, 0.0, 2.0]), 2);
        assert_eq!(biased_argmax(&[1.0, 1.0, 0.0], &[0.0; 3]), 0);
    }

    /// The calibration's mIoU is evaluate_completion.py's on the same voxels: the official
    /// metric's confusion matrix, absent classes counted as 0.
    #[test]
    fn its_miou_is_the_official_metrics_on_the_same_voxels() {
        let cal = random_set(3000, 6, 2, 0.7, 1);
        let mut rule = LabelRule {
            bias: vec![0.0, 0.3, -0.5, 0.0, 1.1, -0.2],
            scale: vec![1.0, 0.5, 1.0, 0.2, 0.9, 1.0],
        };
        for round in 0..3 {
            let mut pred = Vec::new();
            let mut target = Vec::new();
            for ((row, &d), &t) in cal.logits.chunks_exact(6).zip(&cal.dist).zip(&cal.truth) {
                // As an evaluation decides: the field scaled, then abs(f) < v_th.
                let c = biased_argmax(row, &rule.bias);
                let s = rule.scale[c as usize];
                let f = if s < 1.0 { d / s } else { d };
                pred.push(if f < 0.02 { c } else { 0 });
                target.push(t);
            }
            for (c, &m) in cal.missed.iter().enumerate() {
                for _ in 0..m {
                    pred.push(0);
                    target.push(c as u8);
                }
            }
            // A class nobody has nor predicts: class 5 out of both.
            let mut ev = CompletionEvaluator::new(6);
            let invalid = vec![false; pred.len()];
            ev.add_mapped(&pred, &target, &invalid).unwrap();
            let s = ev.scores();
            approx::assert_abs_diff_eq!(cal.miou(&rule), s.miou, epsilon = 1e-12);
            approx::assert_abs_diff_eq!(cal.completion_iou(&rule), s.iou, epsilon = 1e-12);
            for (a, b) in cal.class_iou(&rule).iter().zip(&s.class_iou).skip(1) {
                approx::assert_abs_diff_eq!(*a, *b, epsilon = 1e-12);
            }
            match round {
                0 => rule.scale = vec![1.0; 6],
                _ => rule = LabelRule::plain(6),
            }
        }
    }

    /// Each class's bias is the best there is given the others: no bias on a fine grid of
    /// [-limit, limit] scores higher, and the mIoU it reports is the recounted one.
    #[test]
    fn one_class_bias_is_optimal_against_a_brute_force_grid() {
        let cal = random_set(1500, 5, 3, 0.9, 2);
        for scale in [vec![1.0; 5], vec![1.0, 0.4, 1.0, 0.7, 0.3]] {
            let rule = LabelRule {
                bias: vec![0.0, 0.2, -0.3, 0.0, 0.4],
                scale,
            };
            for c in 1..5 {
                let (b, m) = cal.best_bias(&rule, c, 3.0);
                assert!(b.abs() <= 3.0, "class {c}: bias {b}");
                let mut at = rule.clone();
                at.bias[c] = b;
                approx::assert_abs_diff_eq!(cal.miou(&at), m, epsilon = 1e-9);
                for i in 0..=1200 {
                    at.bias[c] = -3.0 + 6.0 * i as f32 / 1200.0;
                    assert!(
                        cal.miou(&at) <= m + 1e-9,
                        "class {c}: bias {} scores {} > {m}",
                        at.bias[c],
                        cal.miou(&at)
                    );
                }
            }
        }
    }

    /// Each class's v_th scale is the best in (0, 1] given the rest of the decision, against
    /// a fine grid, and the mIoU it reports is the recounted one.
    #[test]
    fn one_class_scale_is_optimal_against_a_brute_force_grid() {
        let cal = random_set(1500, 5, 3, 0.9, 5);
        let rule = LabelRule {
            bias: vec![0.0, 0.2, -0.3, 0.0, 0.4],
            scale: vec![1.0, 0.6, 1.0, 0.8, 1.0],
        };
        for c in 1..5 {
            let (s, m) = cal.best_scale(&rule, c);
            assert!(s > 0.0 && s <= 1.0, "class {c}: scale {s}");
            let mut at = rule.clone();
            at.scale[c] = s;
            approx::assert_abs_diff_eq!(cal.miou(&at), m, epsilon = 1e-9);
            for i in 1..=1000 {
                at.scale[c] = i as f32 / 1000.0;
                assert!(
                    cal.miou(&at) <= m + 1e-9,
                    "class {c}: scale {} scores {} > {m}",
                    at.scale[c],
                    cal.miou(&at)
                );
            }
        }
    }

    /// A class whose voxels far from the surface are mostly wrong gets a scale below 1 there,
    /// and the fit with scales scores at least the biases alone.
    #[test]
    fn the_fit_tightens_v_th_for_a_class_sure_only_at_the_surface() {
        let mut cal = random_set(4000, 6, 0, 0.0, 6);
        cal.missed[3] = 0;
        // Class 3 wins every voxel it is true of; beyond half of v_th, it also wins empty ones.
        let n = cal.truth.len();
        for i in 0..n {
            let row = &mut cal.logits[i * 6..(i + 1) * 6];
            let t = cal.truth[i] as usize;
            if t == 3 || (t == 0 && cal.dist[i] >= 0.01) {
                row[3] = 5.0;
                if t == 3 {
                    cal.dist[i] *= 0.5;
                }
            }
        }
        let biases = cal.fit(3, 8.0, false);
        assert!(!biases.has_scales(), "{biases:?}");
        let rule = cal.fit(3, 8.0, true);
        assert!(rule.scale[3] < 0.6 && rule.scale[3] > 0.4, "{rule:?}");
        assert_eq!((rule.bias[0], rule.scale[0]), (0.0, 1.0));
        let iou3 = |r: &LabelRule| cal.class_iou(r)[3];
        assert!(
            iou3(&rule) > 0.98 && iou3(&biases) < 0.9,
            "{} {}",
            iou3(&rule),
            iou3(&biases)
        );
        assert!(cal.miou(&rule) > cal.miou(&biases) + 0.02);
    }

    /// A class the logits over-predict gets a negative bias, and the fit raises the mIoU.
    #[test]
    fn the_fit_lowers_an_over_predicted_class_and_raises_the_miou() {
        let cal = random_set(4000, 6, 4, 1.2, 3);
        let zero = LabelRule::plain(6);
        let rule = cal.fit(3, 8.0, false);
        let bias = &rule.bias;
        assert_eq!(bias[0], 0.0);
        assert!(bias[4] < -0.5, "{bias:?}");
        assert_eq!(rule.scale, vec![1.0; 6]);
        let (before, after) = (cal.miou(&zero), cal.miou(&rule));
        assert!(after > before + 0.02, "mIoU {before} -> {after}");
        // More rounds never lower it, nor do the scales.
        assert!(cal.miou(&cal.fit(6, 8.0, false)) >= after - 1e-12);
        assert!(cal.miou(&cal.fit(3, 8.0, true)) >= after - 1e-12);
    }

    /// A class the split lacks keeps bias 0, though another bias for it would score higher
    /// on this split.
    #[test]
    fn a_class_the_split_lacks_is_not_a_dustbin() {
        let mut cal = random_set(3000, 6, 4, 0.0, 4);
        // Class 5: no ground truth, no false negatives.
        for t in cal.truth.iter_mut() {
            if *t == 5 {
                *t = 1;
            }
        }
        cal.missed[5] = 0;
        let rule = cal.fit(3, 8.0, true);
        assert_eq!((rule.bias[5], rule.scale[5]), (0.0, 1.0), "{rule:?}");
        assert_eq!(cal.ground_truth_classes(), 4);
        // What it refuses: another bias for class 5 scores higher on this split.
        let (b, m) = cal.best_bias(&rule, 5, 8.0);
        assert!(m > cal.miou(&rule) + 1e-4, "{b} {m}");
    }

    #[test]
    fn label_biases_round_trip_and_bad_ones_are_named() {
        let b = vec![0.0, -1.25, 3.5e-3];
        assert_eq!(parse_label_bias(&format_label_bias(&b)).unwrap(), b);
        let e = parse_label_bias("0,x,1").unwrap_err();
        assert!(e.contains("\"x\""), "{e}");
        assert!(parse_label_bias("0,inf").unwrap_err().contains("not finite"));
        let s = vec![1.0, 0.25, 1.0];
        assert_eq!(parse_label_scale(&format_label_bias(&s)).unwrap(), s);
        assert!(parse_label_scale("1,0,1").unwrap_err().contains("not in (0, 1]"));
        assert!(parse_label_scale("1,1.5").unwrap_err().contains("not in (0, 1]"));
        assert!(parse_label_scale("0.5,1").unwrap_err().contains("class 0"));
        assert!(
            parse_label_scale("1,y")
                .unwrap_err()
                .contains("label_scale: \"y\"")
        );
    }
}
