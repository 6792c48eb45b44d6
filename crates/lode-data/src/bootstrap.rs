//! Paired bootstrap over frames: how sure is the difference between two predictions of the
//! same frames?
//!
//! The official metric pools one confusion matrix over a split, so a model's score is not a
//! mean of per-frame scores and has no textbook standard error. The bootstrap resamples the
//! frames instead: draw as many frames as the split has, with replacement, pool the drawn
//! frames' confusion matrices of both predictions and score them as the metric does; repeat.
//! The spread of a score over the resamples is its uncertainty from the choice of frames; the
//! spread of the difference, with both predictions scored on the same draw of frames (paired),
//! is the uncertainty of the comparison, which is far smaller than either spread alone when
//! the two predictions err on the same frames.
//!
//! Intervals are percentile intervals (numpy's default linear interpolation between order
//! statistics). The generator is seeded ChaCha8, so a run is reproducible to the bit.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::metric::{CompletionEvaluator, CompletionScores};

/// An estimate on all frames and its bootstrap percentile interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Interval {
    /// The score on all frames, as the metric computes it.
    pub estimate: f64,
    /// Lower end of the interval.
    pub lo: f64,
    /// Upper end of the interval.
    pub hi: f64,
}

/// One score of the two predictions, each with its interval, and their difference.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PairedScore {
    /// The first prediction (`predictions`).
    pub a: Interval,
    /// The second prediction (`baseline`).
    pub b: Interval,
    /// `a - b`, both scored on the same resampled frames.
    pub diff: Interval,
    /// Fraction of resamples in which `a` scores strictly more than `b`.
    pub a_ahead: f64,
}

/// The result of [`paired_bootstrap`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairedBootstrap {
    /// Frames resampled.
    pub frames: usize,
    /// Number of resamples.
    pub resamples: usize,
    /// Seed of the generator.
    pub seed: u64,
    /// Coverage of the intervals, e.g. 0.95.
    pub confidence: f64,
    /// Completion IoU (occupied vs empty).
    pub iou: PairedScore,
    /// Completion precision.
    pub precision: PairedScore,
    /// Completion recall.
    pub recall: PairedScore,
    /// Semantic mIoU over classes 1.., absent where the ground truth holds one class at most
    /// (geometry only, as the real-frame proxy's): there it only says how many voxels carry
    /// that one class.
    pub miou: Option<PairedScore>,
}

/// The `q`-quantile (0..=1) of `sorted` (ascending, not empty), interpolating linearly
/// between order statistics as numpy's `percentile` does by default.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    assert!(!sorted.is_empty(), "quantile of nothing");
    assert!((0.0..=1.0).contains(&q), "quantile {q} outside 0..=1");
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (pos - lo as f64) * (sorted[hi] - sorted[lo])
}

fn interval(estimate: f64, mut draws: Vec<f64>, confidence: f64) -> Interval {
    draws.sort_by(f64::total_cmp);
    let tail = (1.0 - confidence) / 2.0;
    Interval {
        estimate,
        lo: quantile(&draws, tail),
        hi: quantile(&draws, 1.0 - tail),
    }
}

/// Classes 1.. that the scored ground truth holds.
pub fn ground_truth_classes(s: &CompletionScores) -> usize {
    s.class_voxels.iter().skip(1).filter(|&&v| v > 0).count()
}

/// Paired bootstrap of two predictions of the same frames: `a[i]` and `b[i]` are the
/// evaluators of frame `i` (one frame each, same class count). `resamples` draws of
/// `a.len()` frames with replacement, pooled and scored for both; intervals at `confidence`
/// (in 0..1). Panics on empty or unequal inputs, a class-count mismatch, or no resamples:
/// those are the caller's bugs, not the user's input.
pub fn paired_bootstrap(
    a: &[CompletionEvaluator],
    b: &[CompletionEvaluator],
    resamples: usize,
    seed: u64,
    confidence: f64,
) -> PairedBootstrap {
    assert!(!a.is_empty(), "no frames to resample");
    assert_eq!(a.len(), b.len(), "paired bootstrap of unequal frame lists");
    assert!(resamples > 0, "no resamples");
    assert!(
        confidence > 0.0 && confidence < 1.0,
        "confidence {confidence} outside (0, 1)"
    );
    let n_classes = a[0].num_classes();
    assert!(
        a.iter().chain(b).all(|e| e.num_classes() == n_classes),
        "evaluators of different class counts"
    );
    let pool = |frames: &[CompletionEvaluator], idx: &[usize]| {
        let mut total = CompletionEvaluator::new(n_classes);
        for &i in idx {
            total.merge(&frames[i]);
        }
        total.scores()
    };
    let all: Vec<usize> = (0..a.len()).collect();
    let (full_a, full_b) = (pool(a, &all), pool(b, &all));
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut idx = vec![0; a.len()];
    let mut draws: Vec<(CompletionScores, CompletionScores)> = Vec::with_capacity(resamples);
    for _ in 0..resamples {
        for i in idx.iter_mut() {
            *i = rng.random_range(0..a.len());
        }
        draws.push((pool(a, &idx), pool(b, &idx)));
    }
    let paired = |score: fn(&CompletionScores) -> f64| {
        let da: Vec<f64> = draws.iter().map(|(x, _)| score(x)).collect();
        let db: Vec<f64> = draws.iter().map(|(_, y)| score(y)).collect();
        let dd: Vec<f64> = da.iter().zip(&db).map(|(x, y)| x - y).collect();
        let a_ahead = dd.iter().filter(|&&d| d > 0.0).count() as f64 / resamples as f64;
        PairedScore {
            a: interval(score(&full_a), da, confidence),
            b: interval(score(&full_b), db, confidence),
            diff: interval(score(&full_a) - score(&full_b), dd, confidence),
            a_ahead,
        }
    };
    PairedBootstrap {
        frames: a.len(),
        resamples,
        seed,
        confidence,
        iou: paired(|s| s.iou),
        precision: paired(|s| s.precision),
        recall: paired(|s| s.recall),
        miou: (ground_truth_classes(&full_a) > 1).then(|| paired(|s| s.miou)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A two-class frame with `tp` voxels right, `fp` predicted wrongly, `fn_` missed, and
    /// `tn` right-empty.
    fn frame(tp: usize, fp: usize, fn_: usize, tn: usize) -> CompletionEvaluator {
        let mut pred = vec![1u8; tp + fp];
        pred.extend(vec![0u8; fn_ + tn]);
        let mut gt = vec![1u8; tp];
        gt.extend(vec![0u8; fp]);
        gt.extend(vec![1u8; fn_]);
        gt.extend(vec![0u8; tn]);
        let mut e = CompletionEvaluator::new(2);
        e.add_mapped(&pred, &gt, &vec![false; pred.len()]).unwrap();
        e
    }

    #[test]
    fn quantile_matches_numpy() {
        // numpy.percentile([1, 2, 3, 4], [0, 2.5, 25, 50, 97.5, 100]).
        let x = [1.0, 2.0, 3.0, 4.0];
        for (q, want) in [
            (0.0, 1.0),
            (0.025, 1.075),
            (0.25, 1.75),
            (0.5, 2.5),
            (0.975, 3.925),
            (1.0, 4.0),
        ] {
            assert!(
                (quantile(&x, q) - want).abs() < 1e-12,
                "q {q}: {}",
                quantile(&x, q)
            );
        }
        assert_eq!(quantile(&[7.0], 0.3), 7.0);
    }

    #[test]
    fn one_frame_has_no_spread() {
        let a = [frame(8, 2, 2, 20)];
        let b = [frame(6, 1, 4, 21)];
        let r = paired_bootstrap(&a, &b, 50, 3, 0.95);
        let (ia, ib) = (a[0].scores().iou, b[0].scores().iou);
        assert_eq!((r.iou.a.lo, r.iou.a.estimate, r.iou.a.hi), (ia, ia, ia));
        assert_eq!((r.iou.b.lo, r.iou.b.hi), (ib, ib));
        assert_eq!((r.iou.diff.lo, r.iou.diff.hi), (ia - ib, ia - ib));
        assert_eq!(r.iou.a_ahead, 1.0, "8/12 beats 6/11 in every resample");
        assert_eq!(r.miou, None, "one class in the ground truth: no mIoU");
    }

    #[test]
    fn identical_predictions_differ_by_exactly_nothing() {
        let a = [frame(8, 2, 2, 20), frame(1, 5, 3, 9), frame(30, 1, 0, 4)];
        let r = paired_bootstrap(&a, &a, 200, 1, 0.9);
        assert_eq!(
            (r.iou.diff.lo, r.iou.diff.estimate, r.iou.diff.hi),
            (0.0, 0.0, 0.0)
        );
        assert_eq!(r.iou.a_ahead, 0.0);
        // Each one's own interval is not a point: the frames differ.
        assert!(r.iou.a.lo < r.iou.a.estimate && r.iou.a.estimate < r.iou.a.hi);
        assert_eq!(r.iou.a, r.iou.b);
    }

    #[test]
    fn every_resample_is_scored_as_the_pooled_metric() {
        // Three frames: the only possible pooled IoUs are those of the 10 multisets of three
        // frames; every interval end must be between the smallest and the largest of them,
        // and the endpoints of a wide enough interval are attained ones.
        let a = [frame(8, 2, 2, 20), frame(1, 5, 3, 9), frame(30, 1, 0, 4)];
        let b = [frame(7, 1, 3, 21), frame(2, 2, 2, 13), frame(20, 0, 10, 5)];
        let mut pooled = Vec::new();
        for i in 0..3 {
            for j in i..3 {
                for k in j..3 {
                    let mut e = CompletionEvaluator::new(2);
                    for f in [i, j, k] {
                        e.merge(&a[f]);
                    }
                    pooled.push(e.scores().iou);
                }
            }
        }
        pooled.sort_by(f64::total_cmp);
        let r = paired_bootstrap(&a, &b, 4000, 7, 0.999);
        assert_eq!(
            r.iou.a.lo, pooled[0],
            "4,000 draws include three copies of the worst frame"
        );
        assert_eq!(r.iou.a.hi, pooled[pooled.len() - 1]);
        let r = paired_bootstrap(&a, &b, 500, 7, 0.5);
        for v in [r.iou.a.lo, r.iou.a.hi] {
            assert!(v >= pooled[0] && v <= pooled[pooled.len() - 1]);
        }
    }

    #[test]
    fn a_consistent_gain_is_sure_and_a_mixed_one_is_not() {
        // a beats b by two voxels on every frame: ahead in every resample, interval above 0.
        let b: Vec<_> = (0..12).map(|i| frame(10 + i, 4, 5, 30)).collect();
        let a: Vec<_> = (0..12).map(|i| frame(12 + i, 4, 3, 30)).collect();
        let r = paired_bootstrap(&a, &b, 1000, 0, 0.95);
        assert_eq!(r.iou.a_ahead, 1.0);
        assert!(r.iou.diff.lo > 0.0);
        // a is better on half of the frames and as much worse on the other half.
        let a: Vec<_> = (0..12)
            .map(|i| {
                if i % 2 == 0 {
                    frame(12 + i, 4, 3, 30)
                } else {
                    frame(8 + i, 4, 7, 30)
                }
            })
            .collect();
        let r = paired_bootstrap(&a, &b, 1000, 0, 0.95);
        assert!(r.iou.diff.lo < 0.0 && r.iou.diff.hi > 0.0, "{:?}", r.iou.diff);
        assert!(r.iou.a_ahead > 0.05 && r.iou.a_ahead < 0.95, "{}", r.iou.a_ahead);
    }

    #[test]
    fn miou_is_compared_where_the_ground_truth_has_classes() {
        // Three classes; frame 0 holds class 1, frame 1 class 2. A labels both right, B calls
        // everything class 1: same completion, A's mIoU 1 against B's (1/2 + 0) / 2.
        let frame = |gt: u8, pred: u8| {
            let mut e = CompletionEvaluator::new(3);
            e.add_mapped(&[pred, pred, 0], &[gt, gt, 0], &[false; 3]).unwrap();
            e
        };
        let a = [frame(1, 1), frame(2, 2)];
        let b = [frame(1, 1), frame(2, 1)];
        let r = paired_bootstrap(&a, &b, 100, 0, 0.95);
        assert_eq!(r.iou.diff.estimate, 0.0);
        let m = r.miou.expect("two classes in the ground truth");
        assert!((m.a.estimate - 1.0).abs() < 1e-12 && (m.b.estimate - 0.25).abs() < 1e-12);
        assert!(m.diff.lo >= 0.0 && m.a_ahead > 0.0);
    }

    #[test]
    fn the_same_seed_gives_the_same_intervals() {
        let a: Vec<_> = (0..9).map(|i| frame(10 + 2 * i, 3, i, 30)).collect();
        let b: Vec<_> = (0..9).map(|i| frame(9 + i, 2, 2 + i, 30)).collect();
        let r1 = paired_bootstrap(&a, &b, 300, 42, 0.95);
        assert_eq!(r1, paired_bootstrap(&a, &b, 300, 42, 0.95));
        assert_ne!(r1.iou.diff, paired_bootstrap(&a, &b, 300, 43, 0.95).iou.diff);
    }
}
