//! `lode train`: trains LODE with a configuration file, with progress, metrics, loss curve,
//! checkpoints, Ctrl-C and `--resume`.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use lode_nn::{StepMetrics, TrainConfig, TrainEvent, train};

use crate::plot::{ChartLabels, Series, draw_line_chart, draw_loss_chart, stacked_png};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Training configuration (TOML; see configs/).
    #[arg(long)]
    config: PathBuf,
    /// Dataset root (with `sequences/`); the training split comes from its lode-dataset.toml.
    #[arg(long, default_value = "data/synth")]
    data: PathBuf,
    /// Run directory for checkpoints, metrics.jsonl and loss.png (default runs/<config name>).
    #[arg(long)]
    run: Option<PathBuf>,
    /// Continue from the run's last checkpoint, exactly. The configuration must be the run's;
    /// only `epochs` may differ, to lengthen or shorten the run (the steps before both ends are
    /// the same).
    #[arg(long)]
    resume: bool,
    /// Stop after global step N with a checkpoint, as Ctrl-C does (a budgeted session;
    /// `--resume` continues exactly from there).
    #[arg(long, value_name = "N")]
    until: Option<usize>,
    /// Device to train on.
    #[arg(long, value_enum, default_value = "cpu")]
    device: crate::DeviceArg,
}

/// Writes `loss.png` from `metrics.jsonl`: the total loss per step (log scale) and, below it
/// when the run validated, the validation IoU per step on the training data's validation split
/// and on the real set (`real_validation`).
pub fn write_loss_curve(run: &Path) -> Result<PathBuf> {
    let text = std::fs::read_to_string(run.join("metrics.jsonl"))?;
    let m: Vec<StepMetrics> = text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let total: Vec<(f64, f64)> = m.iter().map(|m| (m.step as f64, m.loss)).collect();
    let sdf: Vec<(f64, f64)> = m.iter().map(|m| (m.step as f64, m.sdf.total)).collect();
    let png = run.join("loss.png");
    let (loss, xr, yr) = draw_loss_chart(&total, &sdf);
    let split: Vec<(f64, f64)> = m
        .iter()
        .filter_map(|m| Some((m.step as f64, 100.0 * m.val_iou?)))
        .collect();
    let real: Vec<(f64, f64)> = m
        .iter()
        .filter_map(|m| Some((m.step as f64, 100.0 * m.real_val_iou?)))
        .collect();
    let miou: Vec<(f64, f64)> = m
        .iter()
        .filter_map(|m| Some((m.step as f64, 100.0 * m.val_miou?)))
        .collect();
    let mut panels = vec![loss];
    if !split.is_empty() || !real.is_empty() {
        let (val, _, _) = draw_line_chart(
            &ChartLabels {
                title: "validation IoU (best threshold)",
                x: "step",
                y: "IoU %",
            },
            &[
                Series {
                    points: &split,
                    colour: [30, 150, 60],
                    name: if split.is_empty() { "" } else { "validation split" },
                },
                Series {
                    points: &real,
                    colour: [200, 130, 0],
                    name: if real.is_empty() { "" } else { "real frames" },
                },
                Series {
                    points: &miou,
                    colour: [130, 50, 170],
                    name: if miou.is_empty() {
                        ""
                    } else {
                        "validation-split mIoU"
                    },
                },
            ],
            false,
            800,
            300,
        );
        panels.push(val);
    }
    stacked_png(&png, &panels)?;
    // The caption names the validation series the chart has, no more.
    let drawn: Vec<&str> = [
        (!split.is_empty(), "green validation-split IoU"),
        (!real.is_empty(), "orange real-frame IoU"),
        (!miou.is_empty(), "purple validation-split mIoU"),
    ]
    .into_iter()
    .filter_map(|(drawn, name)| drawn.then_some(name))
    .collect();
    let below = if drawn.is_empty() {
        String::new()
    } else {
        format!("; below: validation ({})", drawn.join(", "))
    };
    eprintln!(
        "loss curve {}: red total, blue SDF terms; steps {:.0}..{:.0}, loss 10^{:.2}..10^{:.2}{below}",
        png.display(),
        xr[0],
        xr[1],
        yr[0],
        yr[1],
    );
    Ok(png)
}

pub fn run(a: Args) -> Result<()> {
    let config = TrainConfig::load(&a.config)?;
    if !a.data.join("sequences").is_dir() {
        bail!(
            "{}: no dataset there (no sequences/); make one with `lode synth --out {}`",
            a.data.display(),
            a.data.display()
        );
    }
    let run = a.run.unwrap_or_else(|| {
        PathBuf::from("runs").join(a.config.file_stem().and_then(|s| s.to_str()).unwrap_or("run"))
    });
    let device = crate::device(a.device)?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::Relaxed) {
                eprintln!("\nsecond Ctrl-C: exiting without a checkpoint");
                std::process::exit(130);
            }
            eprintln!("\nCtrl-C: finishing the step and writing a checkpoint (Ctrl-C again to quit now)");
        })
        .context("installing the Ctrl-C handler")?;
    }
    let bar = ProgressBar::hidden();
    let mut last_validation = None;
    let summary = train(&config, &a.data, &run, a.resume, &device, &stop, |e| match e {
        TrainEvent::Start { step, total, frames } => {
            if a.until.is_some_and(|n| n <= *step) {
                stop.store(true, Ordering::Relaxed);
            }
            eprintln!(
                "training on {frames} frames of {}, {total} steps{}; run directory {}",
                a.data.display(),
                if *step > 0 {
                    format!(", resuming at step {step}")
                } else {
                    String::new()
                },
                run.display()
            );
            bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
            bar.set_length(*total as u64);
            bar.set_position(*step as u64);
            bar.set_style(
                ProgressStyle::with_template("{bar:30} {pos}/{len} steps  {per_sec}  ETA {eta}  {msg}")
                    .expect("valid template"),
            );
            bar.reset_eta();
        }
        TrainEvent::Step(m) => {
            if a.until.is_some_and(|n| m.step >= n) {
                stop.store(true, Ordering::Relaxed);
            }
            bar.set_position(m.step as u64);
            bar.set_message(format!(
                "loss {:.3} (prune {:.3}, sdf {:.4}, inter {:.4}, normal {:.3}, eik {:.3}) lr {:.1e}",
                m.loss, m.prune, m.sdf.sdf, m.sdf.inter, m.sdf.normal, m.sdf.eikonal, m.lr
            ));
        }
        TrainEvent::Validation { step, set, report } => {
            let best = &report.thresholds[report.best];
            bar.println(format!(
                "step {step}: {set} validation IoU {:.1} % (precision {:.1} %) at v_th {} (input {:.1} %, {:.2}x) on {} frames",
                100.0 * best.scores.iou,
                100.0 * best.scores.precision,
                best.threshold,
                100.0 * report.input.iou,
                best.scores.iou / report.input.iou.max(1e-9),
                report.frames
            ));
            last_validation = Some((*set, best.scores.iou));
        }
        TrainEvent::Checkpoint { step, path } => {
            bar.println(format!("step {step}: checkpoint {}", path.display()));
        }
    })?;
    bar.finish_and_clear();
    write_loss_curve(&run)?;
    // The last checkpoint holds the optimiser moments for --resume; model.safetensors holds
    // the weights only, for eval / complete / shipping.
    // model.safetensors: the selected checkpoint (best validation IoU, on the real set when
    // the configuration has one, or best validation-split mIoU with `select_by = "miou"`) with its
    // threshold, else the last one.
    let (source, mut meta) = match &summary.best {
        Some(b) => (
            b.path.clone(),
            vec![
                ("steps", b.step.to_string()),
                ("threshold", b.threshold.to_string()),
                (
                    "selected_by",
                    match b.miou {
                        Some(m) => format!("{} validation mIoU {m:.4} (IoU {:.4})", b.set, b.iou),
                        None => format!("{} validation IoU {:.4}", b.set, b.iou),
                    },
                ),
            ],
        ),
        None => (
            summary.checkpoint.clone(),
            vec![("steps", summary.steps.to_string())],
        ),
    };
    if summary.best.as_ref().is_some_and(|b| b.set == "real")
        && config.real_validation.as_ref().is_some_and(|r| r.carve)
    {
        meta.push(("carving", lode_geom::Carving::DEFAULT.to_string()));
    }
    meta.push(("train_steps", summary.steps.to_string()));
    let model = lode_nn::load_model(&source, &device)?;
    let out = run.join("model.safetensors");
    lode_nn::save_checkpoint(&out, model.params(), &model.config_json(), &meta)?;
    match &summary.best {
        Some(b @ lode_nn::BestCheckpoint { miou: Some(miou), .. }) => eprintln!(
            "selected step {} by its {} validation mIoU {:.1} % (completion IoU {:.1} % at v_th {})",
            b.step,
            b.set,
            100.0 * miou,
            100.0 * b.iou,
            b.threshold
        ),
        Some(b) => eprintln!(
            "selected step {} by its {} validation IoU {:.1} % at v_th {}",
            b.step,
            b.set,
            100.0 * b.iou,
            b.threshold
        ),
        None => {}
    }
    println!(
        "{} after {} steps: {} (weights only: {}){}",
        if summary.interrupted {
            "stopped"
        } else {
            "finished"
        },
        summary.steps,
        summary.checkpoint.display(),
        out.display(),
        last_validation
            .map(|(set, v)| format!("; last {set} validation IoU {:.1} %", 100.0 * v))
            .unwrap_or_default()
    );
    Ok(())
}
