//! `lode curves`: several training runs side by side: validation IoU against the step, read
//! from each run's `metrics.jsonl` (on the real set of `[real_validation]` or on the training
//! data's validation split), as one PNG with a curve per run and a Markdown table of each
//! run's best step.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use lode_nn::StepMetrics;

use crate::plot::{CURVE_COLOURS, ChartLabels, Series, line_chart};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Set {
    /// `real_val_iou`: the `[real_validation]` set.
    Real,
    /// `val_iou`: the training data's own validation split (synthetic or real).
    #[value(alias = "synthetic")]
    Dataset,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// `NAME=RUN_DIR` pairs: a run's name and its directory (with `metrics.jsonl`).
    #[arg(required = true, value_name = "NAME=RUN_DIR")]
    runs: Vec<String>,
    /// Which validation to draw.
    #[arg(long, value_enum, default_value = "real")]
    set: Set,
    /// Where to write the IoU-versus-step PNG.
    #[arg(long, default_value = "curves.png")]
    plot: PathBuf,
}

/// A run's name, its validation IoU % per step, and its metrics lines.
type Curve = (String, Vec<(f64, f64)>, Vec<StepMetrics>);

pub fn run(a: Args) -> Result<()> {
    let mut curves: Vec<Curve> = Vec::new();
    for r in &a.runs {
        let Some((name, dir)) = r.split_once('=') else {
            bail!("{r:?}: expected NAME=RUN_DIR (a run's name and its directory)")
        };
        let path = PathBuf::from(dir).join("metrics.jsonl");
        let text =
            std::fs::read_to_string(&path).with_context(|| format!("{}: cannot read", path.display()))?;
        let mut lines = Vec::new();
        for (i, l) in text.lines().enumerate() {
            let m: StepMetrics = serde_json::from_str(l)
                .with_context(|| format!("{}:{}: not a metrics.jsonl line", path.display(), i + 1))?;
            lines.push(m);
        }
        let pts: Vec<(f64, f64)> = lines
            .iter()
            .filter_map(|m| {
                let v = match a.set {
                    Set::Real => m.real_val_iou,
                    Set::Dataset => m.val_iou,
                }?;
                Some((m.step as f64, 100.0 * v))
            })
            .collect();
        if pts.is_empty() {
            bail!(
                "{}: no {} validation in this run",
                path.display(),
                match a.set {
                    Set::Real => "real ([real_validation])",
                    Set::Dataset => "validation-split",
                }
            );
        }
        curves.push((name.to_string(), pts, lines));
    }
    println!("| run | steps | best IoU % | at step | validations |");
    println!("|---|---|---|---|---|");
    for (name, pts, lines) in &curves {
        let best = pts.iter().fold(pts[0], |b, p| if p.1 > b.1 { *p } else { b });
        println!(
            "| {name} | {} | {:.1} | {} | {} |",
            lines.last().map_or(0, |m| m.step),
            best.1,
            best.0,
            pts.len()
        );
    }
    let series: Vec<Series<'_>> = curves
        .iter()
        .enumerate()
        .map(|(i, (name, pts, _))| Series {
            points: pts,
            colour: CURVE_COLOURS[i % CURVE_COLOURS.len()],
            name,
        })
        .collect();
    line_chart(
        &a.plot,
        &ChartLabels {
            title: match a.set {
                Set::Real => "IoU on the real validation frames",
                Set::Dataset => "IoU on the training data's validation frames",
            },
            x: "training step",
            y: "IoU % (best threshold)",
        },
        &series,
        false,
        800,
        400,
    )?;
    eprintln!("IoU versus step: {}", a.plot.display());
    Ok(())
}
