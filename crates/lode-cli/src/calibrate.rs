//! `lode calibrate`: per-class label biases and v_th scales for extension B's label head,
//! chosen on a calibration split and written into the checkpoint.

use std::path::PathBuf;

use anyhow::{Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use lode_data::{DatasetIndex, Split};
use lode_nn::{
    Checkpoint, LabelRule, collect_label_calibration, format_label_bias, load_model, update_checkpoint_extras,
};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// An extension-B checkpoint (a label head); the biases are written into it.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Dataset root of the calibration frames: frames the model did not train on and the
    /// evaluation does not score, from many streets (one street's class mix does not carry
    /// over; the shipped semantic model's: the 400 frames of data/campus-cal, twenty streets
    /// of a seed no stage uses, `cargo xtask train-semantic`).
    #[arg(long, required_unless_present = "reset")]
    data: Option<PathBuf>,
    /// Split to calibrate on.
    #[arg(long, default_value = "valid")]
    split: Split,
    /// Calibrate on these sequences instead of a split (comma separated).
    #[arg(long, value_delimiter = ',')]
    sequences: Option<Vec<String>>,
    /// Use only the first N frames.
    #[arg(long)]
    limit: Option<usize>,
    /// The v_th on abs(f) whose kept voxels are labelled; default the checkpoint's operating
    /// threshold.
    #[arg(long)]
    threshold: Option<f32>,
    /// Coordinate-ascent rounds over the classes.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// The largest bias, in logits, either way.
    #[arg(long, default_value_t = 8.0)]
    max_bias: f32,
    /// Fit the biases alone: keep every class at v_th (no per-class v_th scales).
    #[arg(long)]
    no_scales: bool,
    /// Print the biases and scores, write nothing.
    #[arg(long)]
    dry_run: bool,
    /// Remove the checkpoint's label biases and v_th scales (back to the reference's plain
    /// argmax at v_th) and stop.
    #[arg(long, conflicts_with = "dry_run")]
    reset: bool,
    #[command(flatten)]
    region: crate::RegionArgs,
    #[command(flatten)]
    carve: crate::CarveArgs,
    /// Device.
    #[arg(long, value_enum, default_value = "cpu")]
    device: crate::DeviceArg,
}

pub fn run(a: Args) -> Result<()> {
    if a.reset {
        update_checkpoint_extras(
            &a.checkpoint,
            &[
                ("label_bias", None),
                ("label_scale", None),
                ("label_bias_source", None),
            ],
        )?;
        eprintln!(
            "{}: label biases and v_th scales removed (the reference's argmax at v_th)",
            a.checkpoint.display()
        );
        return Ok(());
    }
    if !(a.max_bias.is_finite() && a.max_bias > 0.0) {
        bail!("--max-bias {}: must be a positive number", a.max_bias);
    }
    let data = a.data.clone().expect("clap requires --data without --reset");
    let index = DatasetIndex::open(&data)?;
    let map = index.config.kind.label_map();
    let seqs = index.sequences_or_split(a.sequences.as_deref(), a.split)?;
    let names: Vec<&str> = seqs.iter().map(|s| s.name.as_str()).collect();
    let mut frames = lode_data::labelled_frames(&seqs);
    if let Some(n) = a.limit {
        frames.truncate(n);
    }
    if frames.is_empty() {
        bail!(
            "{}: sequences {} have no frames with ground truth",
            data.display(),
            names.join(", ")
        );
    }
    let ck = Checkpoint::read(&a.checkpoint)?;
    let threshold = match a.threshold {
        Some(t) if t.is_finite() && t > 0.0 => t,
        Some(t) => bail!("--threshold {t}: must be a positive number"),
        None => ck.operating_threshold()?.ok_or_else(|| {
            anyhow::anyhow!(
                "{}: no operating threshold in its metadata; give --threshold",
                a.checkpoint.display()
            )
        })?,
    };
    let carving = a.carve.carving(Some(&a.checkpoint))?;
    let device = crate::device(a.device)?;
    let mut model = load_model(&a.checkpoint, &device)?;
    if model.label_head().is_none() {
        bail!(
            "{}: label biases calibrate extension B's label head, and this model has none (a geometry model, or extension A, which labels by nearest neighbour)",
            a.checkpoint.display()
        );
    }
    let previous = model.label_bias().is_some() || model.label_scale().is_some();
    model.set_label_bias(None)?;
    model.set_label_scale(None)?;
    let region = a.region.region();
    crate::prepare_background(&model, &a.checkpoint, 1, region)?;
    let bar = ProgressBar::new(frames.len() as u64).with_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} frames  {per_sec}  ETA {eta}").expect("template"),
    );
    let cal = collect_label_calibration(&model, &frames, threshold, map, region, carving.as_ref(), || {
        bar.inc(1)
    })?;
    bar.finish_and_clear();
    if cal.ground_truth_classes() < 2 {
        bail!(
            "{}: the ground truth of sequences {} holds {} class(es) at most, so it cannot judge labels (a geometry-only ground truth, as the real-frame proxy's?); nothing written",
            data.display(),
            names.join(", "),
            cal.ground_truth_classes()
        );
    }
    let n = cal.classes();
    let zero = LabelRule::plain(n);
    let rule = cal.fit(a.rounds, a.max_bias, !a.no_scales);
    let (before, after) = (cal.miou(&zero), cal.miou(&rule));
    let (iou0, iou1) = (cal.class_iou(&zero), cal.class_iou(&rule));
    let (comp0, comp1) = (cal.completion_iou(&zero), cal.completion_iou(&rule));
    println!(
        "{} frames of sequences {} of {}, v_th {threshold}{}: {} voxels labelled",
        cal.frames(),
        names.join(", "),
        data.display(),
        carving.map_or(String::new(), |c| format!(", carved {c}")),
        cal.voxels()
    );
    println!();
    println!("| class | bias | v_th scale | IoU % argmax | IoU % calibrated |");
    println!("|---|---:|---:|---:|---:|");
    for c in 1..n {
        println!(
            "| {} | {:+.2} | {:.3} | {:.1} | {:.1} |",
            map.classes.get(c).map_or("?", String::as_str),
            rule.bias[c],
            rule.scale[c],
            100.0 * iou0[c],
            100.0 * iou1[c]
        );
    }
    println!(
        "| **mIoU** | | | **{:.2}** | **{:.2}** |",
        100.0 * before,
        100.0 * after
    );
    println!(
        "| completion IoU | | | {:.2} | {:.2} |",
        100.0 * comp0,
        100.0 * comp1
    );
    println!();
    if a.dry_run {
        println!("--dry-run: {} unchanged", a.checkpoint.display());
        return Ok(());
    }
    let source = format!(
        "lode calibrate{} on {} frames of sequences {} of {}, v_th {threshold}{}: mIoU {:.2} -> {:.2} %",
        if a.no_scales { " --no-scales" } else { "" },
        cal.frames(),
        names.join(", "),
        data.display(),
        carving.map_or(String::new(), |c| format!(", carved {c}")),
        100.0 * before,
        100.0 * after
    );
    update_checkpoint_extras(
        &a.checkpoint,
        &[
            ("label_bias", Some(format_label_bias(&rule.bias))),
            (
                "label_scale",
                rule.has_scales().then(|| format_label_bias(&rule.scale)),
            ),
            ("label_bias_source", Some(source)),
        ],
    )?;
    println!(
        "{}: label biases{} written{} (`lode eval`, `lode complete` and `lode demo` apply them; --no-label-bias for the reference's argmax at v_th; `lode calibrate --reset` removes them)",
        a.checkpoint.display(),
        if rule.has_scales() { " and v_th scales" } else { "" },
        if previous {
            ", replacing the earlier ones"
        } else {
            ""
        }
    );
    Ok(())
}
