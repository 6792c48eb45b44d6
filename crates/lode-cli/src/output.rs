//! What several subcommands share: the shipped models, atomic PNG writers and the tables of
//! an evaluation report.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use lode_data::synth;
use lode_nn::EvalReport;

/// The shipped SemanticKITTI geometry model: `models/lode-cpu-small.safetensors` next to the
/// working directory or in the source tree this binary was built from.
pub(crate) fn shipped_model() -> Result<PathBuf> {
    shipped_model_for(lode_data::DatasetKind::SemanticKitti)
}

/// The shipped model for a dataset: `models/lode-cpu-small.safetensors` for SemanticKITTI,
/// `models/lode-cpu-small-semanticposs.safetensors` for SemanticPOSS (trained on the
/// simulated Pandar40), next to the working directory or in the source tree.
pub(crate) fn shipped_model_for(kind: lode_data::DatasetKind) -> Result<PathBuf> {
    find_shipped(match kind {
        lode_data::DatasetKind::SemanticKitti => "models/lode-cpu-small.safetensors",
        lode_data::DatasetKind::SemanticPoss => "models/lode-cpu-small-semanticposs.safetensors",
    })
}

/// The default model of `lode complete` for a dataset: for SemanticKITTI the shipped semantic
/// model, `models/lode-cpu-small-semantic.safetensors` (classes as well as the completion,
/// which it scores at least as well as the geometry model on the real frames:
/// docs/RESULTS.md), else [`shipped_model_for`]'s.
pub(crate) fn completion_model_for(kind: lode_data::DatasetKind) -> Result<PathBuf> {
    match kind {
        lode_data::DatasetKind::SemanticKitti => find_shipped("models/lode-cpu-small-semantic.safetensors"),
        other => shipped_model_for(other),
    }
}

/// `name` next to the working directory or in the source tree this binary was built from.
fn find_shipped(name: &str) -> Result<PathBuf> {
    let candidates = [
        PathBuf::from(name),
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(name),
    ];
    candidates
        .iter()
        .find(|p| p.exists())
        .cloned()
        .with_context(|| format!("no --checkpoint given and the shipped model {name} is not there"))
}

/// The file stem that names what is written for `input` (`frame` if it has none), with the
/// output directory `out` created.
pub(crate) fn output_stem(input: &Path, out: &Path) -> Result<String> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    Ok(input
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("frame")
        .to_string())
}

/// Writes a PNG through a temporary file in the same folder and a rename, so that a reader
/// never sees a half-written picture.
pub(crate) fn save_png(path: &Path, img: &image::RgbImage) -> Result<()> {
    if let Some(dir) = path.parent()
        && !dir.as_os_str().is_empty()
    {
        std::fs::create_dir_all(dir)?;
    }
    let mut bytes = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .with_context(|| format!("encoding {}", path.display()))?;
    lode_data::write_atomic(path, &bytes).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Writes a rendered picture as PNG, atomically ([`save_png`]).
pub(crate) fn save_picture(pic: synth::Picture, path: &Path) -> Result<()> {
    let img = image::RgbImage::from_raw(pic.width as u32, pic.height as u32, pic.rgb)
        .context("picture buffer size")?;
    save_png(path, &img)
}

/// The per-class table of a semantic model's report at the best threshold, and its mIoU
/// (over classes 1.., as semantic-kitti-api's evaluate_completion.py).
pub(crate) fn print_semantic_table(report: &EvalReport, map: &lode_data::LabelMap) {
    let best = &report.thresholds[report.best];
    println!("per class at v_th {}:", best.threshold);
    print_class_rows(&best.scores, map);
    println!("  mIoU             {:6.2}", 100.0 * best.scores.miou);
}

/// One row per class 1..: IoU, precision, recall and the class's share of the scored
/// ground-truth voxels ("absent": none in the ground truth, an IoU of 0 that the mIoU averages
/// in, as evaluate_completion.py does).
pub(crate) fn print_class_rows(s: &lode_data::CompletionScores, map: &lode_data::LabelMap) {
    let occupied: u64 = s.class_voxels.iter().skip(1).sum();
    println!("  class             IoU %   precision %   recall %   share of occupied %");
    for c in 1..s.class_iou.len() {
        let share = if s.class_voxels[c] == 0 {
            "absent".to_string()
        } else {
            format!("{:.2}", 100.0 * s.class_voxels[c] as f64 / occupied.max(1) as f64)
        };
        println!(
            "  {:<16} {:6.2}   {:11.2}   {:8.2}   {:>19}",
            map.classes.get(c).map_or("?", String::as_str),
            100.0 * s.class_iou[c],
            100.0 * s.class_precision[c],
            100.0 * s.class_recall[c],
            share
        );
    }
}

/// The per-threshold table of a report.
pub(crate) fn print_report_table(report: &EvalReport) {
    let best = report.thresholds[report.best].threshold;
    println!("  v_th      IoU %   precision %   recall %");
    for t in &report.thresholds {
        println!(
            "  {:<7} {:7.2}   {:11.2}   {:8.2}{}",
            t.threshold,
            100.0 * t.scores.iou,
            100.0 * t.scores.precision,
            100.0 * t.scores.recall,
            if t.threshold == best { "   <- best" } else { "" }
        );
    }
    println!(
        "  input   {:7.2}   {:11.2}   {:8.2}",
        100.0 * report.input.iou,
        100.0 * report.input.precision,
        100.0 * report.input.recall
    );
}

/// The per-layer table of a report (`lode eval --per-layer`): per z-layer at the best
/// threshold, the scored voxels, true and false positives, false negatives and IoU, beside
/// the input's IoU of the layer, and the false positives at the ground's level
/// (`lode_nn::ground_level`). Layers with nothing scored are left out.
pub(crate) fn print_layer_table(report: &EvalReport) {
    let best = report.thresholds[report.best].threshold;
    let (fp, fn_, fpg, tp) = report.per_layer.iter().fold((0, 0, 0, 0), |(a, b, c, d), l| {
        (
            a + l.false_positive,
            b + l.false_negative,
            c + l.false_positive_at_ground,
            d + l.true_positive,
        )
    });
    println!("per z-layer at v_th {best} (z 0 = bottom of the grid, 0.2 m a layer):");
    println!(
        "   z    scored   true pos   false pos (share)   false neg (share)   IoU %   input IoU %   false pos at ground"
    );
    let share = |x: u64, t: u64| if t == 0 { 0.0 } else { 100.0 * x as f64 / t as f64 };
    for (l, i) in report.per_layer.iter().zip(&report.input_per_layer) {
        if l.voxels == 0 {
            continue;
        }
        println!(
            "  {:2}  {:8}   {:8}   {:9} ({:5.1} %)   {:9} ({:5.1} %)   {:5.1}   {:11.1}   {:19}",
            l.z,
            l.voxels,
            l.true_positive,
            l.false_positive,
            share(l.false_positive, fp),
            l.false_negative,
            share(l.false_negative, fn_),
            100.0 * l.iou(),
            100.0 * i.iou(),
            l.false_positive_at_ground
        );
    }
    println!(
        "false positives at the ground's level (the lowest occupied layer of the ground truth within {} columns): {fpg} of {fp} ({:.1} %); precision without them {:.2} %",
        lode_nn::GROUND_RADIUS,
        share(fpg, fp),
        share(tp, tp + fp - fpg)
    );
}
