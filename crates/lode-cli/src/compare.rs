//! `lode compare`: several `lode eval --json` results side by side (the paper's Table I and
//! its IoU-versus-threshold figure): a Markdown table of IoU per threshold with each method's
//! best, the input's own row, and one PNG with a curve per method; for semantic models also
//! mIoU and per-class IoU (the paper's Table VII).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use lode_nn::EvalJson;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// `NAME=FILE` pairs: a method's name and its `lode eval --json` output.
    #[arg(required = true, value_name = "NAME=FILE")]
    results: Vec<String>,
    /// Where to write the IoU-versus-threshold PNG.
    #[arg(long, default_value = "compare-iou.png")]
    plot: PathBuf,
}

pub fn run(a: Args) -> Result<()> {
    let mut methods: Vec<(String, EvalJson)> = Vec::new();
    for r in &a.results {
        let Some((name, file)) = r.split_once('=') else {
            bail!("{r:?}: expected NAME=FILE (a method name and its `lode eval --json` output)")
        };
        let text = std::fs::read_to_string(file).with_context(|| format!("{file}: cannot read"))?;
        let e: EvalJson = serde_json::from_str(&text)
            .with_context(|| format!("{file}: not the JSON of `lode eval --json`"))?;
        if e.thresholds.is_empty() {
            bail!("{file}: no thresholds");
        }
        methods.push((name.to_string(), e));
    }
    let (first_name, first) = &methods[0];
    let ths: Vec<f64> = first.thresholds.iter().map(|t| t.threshold).collect();
    for (name, e) in &methods[1..] {
        let other: Vec<f64> = e.thresholds.iter().map(|t| t.threshold).collect();
        if other.len() != ths.len() || other.iter().zip(&ths).any(|(a, b)| (a - b).abs() > 1e-9) {
            bail!("{name} was evaluated at other thresholds than {first_name}: {other:?} vs {ths:?}");
        }
        if e.frames != first.frames || (e.input.iou - first.input.iou).abs() > 1e-9 {
            bail!(
                "{name} and {first_name} were not evaluated on the same frames ({} vs {} frames, input IoU {:.4} vs {:.4})",
                e.frames,
                first.frames,
                e.input.iou,
                first.input.iou
            );
        }
    }
    // Table: one row per method, IoU % per threshold, the best in bold.
    let mut md = String::new();
    md.push_str(&format!(
        "IoU % on {} frames, one confusion matrix per threshold (bold: each method's best)\n\n| method |",
        first.frames
    ));
    for t in &ths {
        md.push_str(&format!(" {} |", *t as f32));
    }
    md.push_str(" best |\n|---|");
    md.push_str(&"---|".repeat(ths.len() + 1));
    md.push('\n');
    md.push_str(&format!(
        "| Input | {}{:.1} |\n",
        "- | ".repeat(ths.len()),
        100.0 * first.input.iou
    ));
    for (name, e) in &methods {
        let best = e
            .thresholds
            .iter()
            .map(|t| t.iou)
            .fold(f64::NEG_INFINITY, f64::max);
        md.push_str(&format!("| {name} |"));
        for t in &e.thresholds {
            if t.iou == best {
                md.push_str(&format!(" **{:.1}** |", 100.0 * t.iou));
            } else {
                md.push_str(&format!(" {:.1} |", 100.0 * t.iou));
            }
        }
        md.push_str(&format!(" {:.1} |\n", 100.0 * best));
    }
    // Semantic models: mIoU and per-class IoU at each one's best threshold (the paper's
    // Table VII); geometry-only methods have no row.
    if let Some(classes) = methods.iter().find_map(|(_, e)| e.semantic.as_ref()) {
        let names: Vec<&str> = classes.class_iou.iter().map(|c| c.name.as_str()).collect();
        md.push_str("\nSemantic completion, IoU % at each model's best threshold\n\n| method | mIoU |");
        for n in &names {
            md.push_str(&format!(" {n} |"));
        }
        md.push_str("\n|---|---|");
        md.push_str(&"---|".repeat(names.len()));
        md.push('\n');
        for (name, e) in &methods {
            let Some(sem) = &e.semantic else { continue };
            let these: Vec<&str> = sem.class_iou.iter().map(|c| c.name.as_str()).collect();
            if these != names {
                bail!("{name} has other classes than the first semantic model: {these:?} vs {names:?}");
            }
            md.push_str(&format!("| {name} | {:.1} |", 100.0 * sem.miou));
            for c in &sem.class_iou {
                md.push_str(&format!(" {:.1} |", 100.0 * c.iou));
            }
            md.push('\n');
        }
    }
    print!("{md}");

    let curves: Vec<(&str, Vec<(f64, f64)>)> = methods
        .iter()
        .map(|(name, e)| {
            let c = e
                .thresholds
                .iter()
                .map(|t| (t.threshold, 100.0 * t.iou))
                .collect();
            (name.as_str(), c)
        })
        .collect();
    crate::plot::iou_chart(&a.plot, &curves, 100.0 * first.input.iou, 800, 450)?;
    eprintln!("IoU-versus-threshold chart: {}", a.plot.display());
    Ok(())
}
