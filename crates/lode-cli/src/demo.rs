//! `lode demo`: the whole pipeline on built-in defaults, no download: a small synthetic
//! dataset, its validation frames completed by the shipped model, scored against the ground
//! truth and against the input alone, one scene meshed, and a report with pictures.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use lode_data::synth::{self, SynthConfig};
use lode_data::{DatasetIndex, Split, VoxelFrame};
use lode_nn::{
    REFERENCE_THRESHOLDS, completion_field, evaluate_frames, input_coords, load_model, mesh_completion,
    prediction_volume,
};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output directory (dataset, pictures, mesh, report.md).
    #[arg(long, default_value = "demo-out")]
    out: PathBuf,
    /// Model checkpoint; default the shipped geometry model (models/lode-cpu-small.safetensors).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Scans per synthetic sequence (two sequences: one to look at, one for validation).
    #[arg(long, default_value_t = 30)]
    frames: usize,
    /// Seed of the synthetic dataset (the shipped model never saw seed 2026).
    #[arg(long, default_value_t = 2026)]
    seed: u64,
    #[command(flatten)]
    region: crate::RegionArgs,
    #[command(flatten)]
    carve: crate::CarveArgs,
}

pub fn run(a: Args) -> Result<()> {
    let start = Instant::now();
    let ckpt = match &a.checkpoint {
        Some(p) => p.clone(),
        None => crate::output::shipped_model()?,
    };
    let model = load_model(&ckpt, &candle_core::Device::Cpu)?;
    let carving = a.carve.carving(Some(&ckpt))?;
    crate::prepare_background(&model, &ckpt, 1, a.region.region())?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;

    // 1. A small synthetic dataset (seed unseen in training).
    let data = a.out.join("data");
    let cfg = SynthConfig {
        sequences: 2,
        frames: a.frames,
        seed: a.seed,
        ..SynthConfig::default()
    };
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template("synthetic frames {bar:30} {pos}/{len}  ETA {eta}").expect("template"),
    );
    synth::generate(&cfg, &data, &mut |p| {
        bar.set_length(p.total as u64);
        bar.set_position(p.done as u64)
    })?;
    bar.finish_and_clear();
    eprintln!(
        "dataset: {} ({:.0} s)",
        data.display(),
        start.elapsed().as_secs_f64()
    );

    // 2. Complete and score the validation frames, every threshold, and the input alone.
    let index = DatasetIndex::open(&data)?;
    let map = index.config.kind.label_map();
    let frames = lode_data::labelled_frames(&index.split_sequences(Split::Valid)?);
    let bar = ProgressBar::new(frames.len() as u64).with_style(
        ProgressStyle::with_template("completing {bar:30} {pos}/{len} frames  ETA {eta}").expect("template"),
    );
    let pictures = a.out.join("pictures");
    std::fs::create_dir_all(&pictures)?;
    let mut first: Option<(VoxelFrame, Vec<f32>)> = None;
    let report = evaluate_frames(
        &model,
        &frames,
        &REFERENCE_THRESHOLDS,
        map,
        a.region.region(),
        carving.as_ref(),
        |_, _, frame, sdf, _| {
            if first.is_none() {
                first = Some((frame.clone(), sdf.to_vec()));
            }
            bar.inc(1);
            Ok(())
        },
    )?;
    bar.finish_and_clear();
    let best = &report.thresholds[report.best];

    // 3. Pictures and a mesh of the first validation frame.
    let (frame, sdf) = first.context("no validation frame")?;
    let gt = frame.labels.clone().unwrap_or_default();
    let input: Vec<u16> = frame
        .input
        .iter()
        .zip(&gt)
        .map(|(&b, &l)| if b { l.max(1) } else { 0 })
        .collect();
    // The completion coloured by the ground-truth class where it is right, grey elsewhere.
    let pred = prediction_volume(&sdf, best.threshold, 1);
    let completed: Vec<u16> = pred
        .iter()
        .zip(&gt)
        .map(|(&p, &l)| if p != 0 { l.max(1) } else { 0 })
        .collect();
    crate::output::save_picture(
        synth::birds_eye(&[(&input, None)], 2),
        &pictures.join("input.png"),
    )?;
    crate::output::save_picture(
        synth::birds_eye(&[(&completed, None)], 2),
        &pictures.join("completed.png"),
    )?;
    crate::output::save_picture(
        synth::birds_eye(&[(&gt, Some(&frame.invalid))], 2),
        &pictures.join("ground_truth.png"),
    )?;
    let encoded = model.encode(&input_coords(&frame)?)?;
    crate::prepare_background(&model, &ckpt, 2, a.region.region())?;
    let fine = completion_field(
        &model,
        &encoded,
        &frame.input,
        2,
        a.region.region(),
        carving.as_ref(),
    )?;
    let mesh = mesh_completion(&fine, 2, best.threshold)?;
    let ply = a.out.join("scene.ply");
    mesh.write_ply(&ply)?;
    let pts: Vec<(f64, f64)> = report
        .thresholds
        .iter()
        .map(|t| (t.threshold as f64, 100.0 * t.scores.iou))
        .collect();
    crate::plot::iou_chart(
        &pictures.join("iou_vs_threshold.png"),
        &[("LODE", pts)],
        100.0 * report.input.iou,
        600,
        400,
    )?;

    // 4. The report.
    let mut md = String::new();
    let _ = writeln!(md, "# LODE-rs demo\n");
    let _ = writeln!(
        md,
        "Synthetic SemanticKITTI-format dataset (2 sequences x {} scans, seed {}), validation \
         sequence completed by `{}`, scored with the official completion metric (one confusion \
         matrix per threshold over {} frames){}. Total time {:.0} s.\n",
        a.frames,
        a.seed,
        ckpt.display(),
        report.frames,
        match &carving {
            Some(c) => format!(
                "; the space each scan saw empty carved out of the completion (`--carve {c}`, the \
                 checkpoint's operating point; not part of the paper's method, `--no-carve` turns it off)"
            ),
            None => String::new(),
        },
        start.elapsed().as_secs_f64()
    );
    let _ = writeln!(
        md,
        "| method | v_th | IoU % | precision % | recall % |\n|---|---|---|---|---|"
    );
    let _ = writeln!(
        md,
        "| Input (the scan's own voxels) | - | {:.1} | {:.1} | {:.1} |",
        100.0 * report.input.iou,
        100.0 * report.input.precision,
        100.0 * report.input.recall
    );
    for t in &report.thresholds {
        let _ = writeln!(
            md,
            "| LODE{} | {} | {:.1} | {:.1} | {:.1} |",
            if t.threshold == best.threshold {
                " (best)"
            } else {
                ""
            },
            t.threshold,
            100.0 * t.scores.iou,
            100.0 * t.scores.precision,
            100.0 * t.scores.recall
        );
    }
    let _ = writeln!(
        md,
        "\n![IoU versus threshold (red: LODE, grey: input)](pictures/iou_vs_threshold.png)\n\n\
         Bird's-eye views of the first validation frame (top voxel of each column, coloured by its \
         ground-truth class; in the completion, red (id 1) marks voxels predicted where the ground \
         truth is empty):\n\n\
         | input | completed (v_th {}) | ground truth (grey: invalid) |\n|---|---|---|\n\
         | ![](pictures/input.png) | ![](pictures/completed.png) | ![](pictures/ground_truth.png) |\n\n\
         Mesh of the same frame, marching cubes on abs(f) = {} on the 512 x 512 x 64 lattice: \
         [scene.ply](scene.ply) ({} triangles).",
        best.threshold,
        best.threshold,
        mesh.triangles.len()
    );
    let report_path = a.out.join("report.md");
    lode_data::write_atomic(&report_path, md.as_bytes())?;
    println!(
        "IoU {:.1} % (input {:.1} %) on {} synthetic validation frames; report: {}",
        100.0 * best.scores.iou,
        100.0 * report.input.iou,
        report.frames,
        report_path.display()
    );
    Ok(())
}
