//! `lode score`: the official completion metric over prediction files.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use lode_data::{
    DatasetConfig, DatasetIndex, PairedScore, Split, ground_truth_classes, paired_bootstrap, score_frames,
    score_predictions,
};

use crate::KindArg;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Dataset root (the directory that contains `sequences/`).
    #[arg(long)]
    data: PathBuf,
    /// Prediction root, laid out as `PRED/sequences/XX/predictions/NNNNNN.label`.
    #[arg(long)]
    predictions: PathBuf,
    /// Split to score (from the dataset's lode-dataset.toml, or the official splits).
    #[arg(long, default_value = "valid")]
    split: Split,
    /// Score these sequences instead of a split (comma separated, e.g. `08,09`).
    #[arg(long, value_delimiter = ',')]
    sequences: Option<Vec<String>>,
    /// Dataset kind, overriding lode-dataset.toml (decides the label map).
    #[arg(long, value_enum)]
    kind: Option<KindArg>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// A second prediction root of the same frames: compare the two by a paired bootstrap
    /// over frames (each one's score and `predictions - baseline`, with intervals).
    #[arg(long, value_name = "PRED")]
    baseline: Option<PathBuf>,
    /// Bootstrap resamples (with `--baseline`).
    #[arg(long, default_value_t = 2000, requires = "baseline")]
    resamples: usize,
    /// Seed of the bootstrap's generator (with `--baseline`).
    #[arg(long, default_value_t = 0, requires = "baseline")]
    seed: u64,
    /// Coverage of the bootstrap intervals, in (0, 1) (with `--baseline`).
    #[arg(long, default_value_t = 0.95, requires = "baseline")]
    confidence: f64,
}

pub fn run(a: Args) -> Result<()> {
    let mut config = DatasetConfig::for_root(&a.data)?;
    if let Some(k) = a.kind {
        config.kind = k.into();
    }
    let index = DatasetIndex::open_with(&a.data, config)?;
    let seqs = index.sequences_or_split(a.sequences.as_deref(), a.split)?;
    if let Some(baseline) = &a.baseline {
        return compare(&a, &index, &seqs, baseline);
    }
    let s = score_predictions(&index, &a.predictions, &seqs, || {})?;
    let names: Vec<&str> = seqs.iter().map(|s| s.name.as_str()).collect();
    let map = index.config.kind.label_map();
    let semantic = ground_truth_classes(&s) > 1;
    if a.json {
        let mut v = serde_json::to_value(&s)?;
        v["semantic"] = serde_json::json!(semantic);
        v["sequences"] = serde_json::json!(names);
        v["class_names"] = serde_json::json!(map.classes);
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "Scored {} frames of sequences {} ({} voxels)",
        s.frames,
        names.join(", "),
        s.voxels
    );
    println!();
    println!("  Completion IoU   {:6.2} %", 100.0 * s.iou);
    println!("  Precision        {:6.2} %", 100.0 * s.precision);
    println!("  Recall           {:6.2} %", 100.0 * s.recall);
    if !semantic {
        println!("  mIoU: not scored, the ground truth holds one class at most (geometry only)");
        return Ok(());
    }
    println!("  mIoU (SSC)       {:6.2} %", 100.0 * s.miou);
    println!();
    crate::output::print_class_rows(&s, map);
    Ok(())
}

/// `--baseline`: the paired bootstrap of `a.predictions` against `baseline` over the frames
/// of `seqs`, as a table or JSON.
fn compare(a: &Args, index: &DatasetIndex, seqs: &[&lode_data::SequenceInfo], baseline: &Path) -> Result<()> {
    if a.resamples == 0 {
        bail!("--resamples must be at least 1");
    }
    if !(a.confidence > 0.0 && a.confidence < 1.0) {
        bail!("--confidence {} is not in (0, 1)", a.confidence);
    }
    let fa = score_frames(index, &a.predictions, seqs, || {})?;
    let fb = score_frames(index, baseline, seqs, || {})?;
    let ea: Vec<_> = fa.into_iter().map(|f| f.evaluator).collect();
    let eb: Vec<_> = fb.into_iter().map(|f| f.evaluator).collect();
    let r = paired_bootstrap(&ea, &eb, a.resamples, a.seed, a.confidence);
    let names: Vec<&str> = seqs.iter().map(|s| s.name.as_str()).collect();
    if a.json {
        let mut v = serde_json::to_value(&r)?;
        v["sequences"] = serde_json::json!(names);
        v["predictions"] = serde_json::json!(a.predictions);
        v["baseline"] = serde_json::json!(baseline);
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "Paired bootstrap over {} frames of sequences {}: {} resamples (seed {}), {} % percentile intervals",
        r.frames,
        names.join(", "),
        r.resamples,
        r.seed,
        100.0 * r.confidence
    );
    println!("  A = {}", a.predictions.display());
    println!("  B = {} (--baseline)", baseline.display());
    println!();
    println!(
        "  {:<16} {:>24} {:>24} {:>28} {:>9}",
        "score %", "A [interval]", "B [interval]", "A - B [interval]", "A ahead"
    );
    let row = |name: &str, p: &PairedScore| {
        let iv = |i: &lode_data::Interval, sign: bool| {
            let pc = |x: f64| {
                if sign {
                    format!("{:+.2}", 100.0 * x)
                } else {
                    format!("{:.2}", 100.0 * x)
                }
            };
            format!("{} [{}, {}]", pc(i.estimate), pc(i.lo), pc(i.hi))
        };
        println!(
            "  {:<16} {:>24} {:>24} {:>28} {:>8.1}%",
            name,
            iv(&p.a, false),
            iv(&p.b, false),
            iv(&p.diff, true),
            100.0 * p.a_ahead
        );
    };
    row("Completion IoU", &r.iou);
    row("Precision", &r.precision);
    row("Recall", &r.recall);
    match &r.miou {
        Some(m) => row("mIoU (SSC)", m),
        None => {
            println!("  mIoU: not compared, the ground truth holds one class at most (geometry only)")
        }
    }
    println!();
    println!(
        "A ahead: the share of resamples in which A scores more than B. The frames are resampled, not the voxels: \
         the intervals say how much the scores depend on which frames were drawn."
    );
    Ok(())
}
