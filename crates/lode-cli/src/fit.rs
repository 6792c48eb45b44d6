//! `lode fit`: one per-scene Eikonal baseline (SIREN, Fourier Features, BACON, DiGS) fitted
//! to one scan, its prediction, a mesh and a picture, and the scores when the frame's ground
//! truth is next to the input.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use lode_data::{VoxelFrame, synth, voxel_path, write_voxel_labels};
use lode_geom::{Lattice, VoxelGrid, marching_cubes};
use lode_nn::{
    BaselineConfig, EvalReport, FitProgress, Method, PREDICT_CHUNK, REFERENCE_THRESHOLDS, ScanPoints,
    ThresholdEvaluator, fit_scan, predict_grid, prediction_volume,
};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The baseline: siren, ff, bacon or digs.
    #[arg(long)]
    method: Method,
    /// A `voxels/NNNNNN.bin` input volume (the occupied voxel centres are the points), or a
    /// raw `velodyne/NNNNNN.bin` scan (its points inside the completion grid).
    input: PathBuf,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Iterations (overrides the configuration's `fit.iterations`).
    #[arg(long)]
    iters: Option<usize>,
    /// Baseline configuration (TOML); default the papers' values. `configs/baselines/` holds
    /// the values chosen on the synthetic training split.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seed of the initialisation and the sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Occupancy threshold v_th on abs(f) of the written prediction and mesh.
    #[arg(long, default_value_t = 0.015)]
    threshold: f32,
    /// Raw label id written for occupied voxels; default one the input's dataset keeps
    /// (SemanticKITTI 40 road, SemanticPOSS 22 ground).
    #[arg(long)]
    occupied_label: Option<u16>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

/// The configuration of `method`: the file (which must not name another method) or the
/// built-in defaults, with `--iters` applied.
pub(crate) fn load_config(
    method: Method,
    path: Option<&Path>,
    iters: Option<usize>,
) -> Result<BaselineConfig> {
    let mut config = match path {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("{}: cannot read", p.display()))?;
            let config = BaselineConfig::from_toml(&text)
                .map_err(|e| anyhow::anyhow!("{}: invalid baseline configuration: {e}", p.display()))?;
            let names_method = text
                .parse::<toml::Table>()
                .is_ok_and(|t| t.contains_key("method"));
            if names_method && config.method != method {
                bail!(
                    "{} configures method {} but --method is {method}",
                    p.display(),
                    config.method
                );
            }
            config
        }
        None => BaselineConfig::for_method(method),
    };
    config.method = method;
    if let Some(n) = iters {
        config.fit.iterations = n;
    }
    if config.fit.iterations == 0 {
        bail!("--iters / fit.iterations must be at least 1");
    }
    Ok(config)
}

/// A progress bar over iterations showing the loss.
pub(crate) fn iteration_bar(iterations: usize, hidden: bool) -> ProgressBar {
    if hidden {
        return ProgressBar::hidden();
    }
    ProgressBar::new(iterations as u64).with_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} iterations  {per_sec}  ETA {eta}  {msg}")
            .expect("template"),
    )
}

/// The loss shown on the bar.
pub(crate) fn progress_message(p: &FitProgress) -> String {
    match p.divergence {
        Some(d) => format!("loss {:.4}  div {:.3}", p.terms.total, d),
        None => format!("loss {:.4}", p.terms.total),
    }
}

/// Where a frame's voxel files live: `(sequence directory, frame number)`, for an input at
/// `SEQ/voxels/NNNNNN.bin` or `SEQ/velodyne/NNNNNN.bin`.
fn frame_of(input: &Path) -> Option<(PathBuf, u32)> {
    let frame: u32 = input.file_stem()?.to_str()?.parse().ok()?;
    let seq = input.parent()?.parent()?.to_path_buf();
    Some((seq, frame))
}

/// The points of an input file: the occupied voxel centres of a `voxels/*.bin` volume, or the
/// points of a raw scan inside the completion grid.
pub(crate) fn read_points(path: &Path, config: &BaselineConfig) -> Result<ScanPoints> {
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let scan = match lode_data::FrameInput::read(path)? {
        lode_data::FrameInput::Volume(bits) => ScanPoints::from_voxels(&bits, &grid, &config.fit),
        lode_data::FrameInput::Scan(scan) => ScanPoints::from_scan(&scan.points, &grid, &config.fit),
    };
    if scan.points.is_empty() {
        bail!(
            "{}: no point of the input lies inside the completion grid: nothing to fit",
            path.display()
        );
    }
    Ok(scan)
}

/// The scores of a report as JSON (the format of `lode eval --json`).
pub(crate) fn report_json(report: &EvalReport) -> serde_json::Value {
    let best = &report.thresholds[report.best];
    serde_json::json!({
        "frames": report.frames,
        "input": { "iou": report.input.iou, "precision": report.input.precision, "recall": report.input.recall },
        "best_threshold": best.threshold,
        "thresholds": report.thresholds.iter().map(|t| serde_json::json!({
            "threshold": t.threshold, "iou": t.scores.iou, "precision": t.scores.precision, "recall": t.scores.recall,
            "true_positive": t.scores.true_positive, "false_positive": t.scores.false_positive,
            "false_negative": t.scores.false_negative,
        })).collect::<Vec<_>>(),
    })
}

/// The semantic scores of a semantic model's report as JSON: mIoU per threshold and the
/// per-class IoU at the best threshold, classes named by the dataset's label map.
pub(crate) fn semantic_json(report: &EvalReport, map: &lode_data::LabelMap) -> serde_json::Value {
    let best = &report.thresholds[report.best];
    serde_json::json!({
        "miou": best.scores.miou,
        "miou_per_threshold": report.thresholds.iter().map(|t| serde_json::json!({
            "threshold": t.threshold, "miou": t.scores.miou,
        })).collect::<Vec<_>>(),
        "class_iou": best.scores.class_iou.iter().enumerate().skip(1).map(|(c, iou)| serde_json::json!({
            "class": c, "name": map.classes.get(c).cloned().unwrap_or_default(), "iou": iou,
        })).collect::<Vec<_>>(),
    })
}

/// The per-class table of a semantic model's report at the best threshold, and its mIoU
/// (over classes 1.., as semantic-kitti-api's evaluate_completion.py).
pub(crate) fn print_semantic_table(report: &EvalReport, map: &lode_data::LabelMap) {
    let best = &report.thresholds[report.best];
    println!("per class at v_th {}:", best.threshold);
    println!("  class             IoU %");
    for (c, iou) in best.scores.class_iou.iter().enumerate().skip(1) {
        println!(
            "  {:<16} {:6.2}",
            map.classes.get(c).map_or("?", String::as_str),
            100.0 * iou
        );
    }
    println!("  mIoU             {:6.2}", 100.0 * best.scores.miou);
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

/// The per-layer counts as JSON.
pub(crate) fn layers_json(report: &EvalReport) -> serde_json::Value {
    serde_json::json!({
        "threshold": report.thresholds[report.best].threshold,
        "layers": report.per_layer.iter().zip(&report.input_per_layer).map(|(l, i)| serde_json::json!({
            "z": l.z, "voxels": l.voxels, "true_positive": l.true_positive,
            "false_positive": l.false_positive, "false_negative": l.false_negative,
            "false_positive_at_ground": l.false_positive_at_ground,
            "iou": l.iou(), "input_iou": i.iou(),
        })).collect::<Vec<_>>(),
    })
}

pub fn run(a: Args) -> Result<()> {
    let config = load_config(a.method, a.config.as_deref(), a.iters)?;
    let scan = read_points(&a.input, &config)?;
    let stem = a
        .input
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("frame")
        .to_string();
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let device = candle_core::Device::Cpu;

    let bar = iteration_bar(config.fit.iterations, a.json);
    let t = Instant::now();
    let net = fit_scan(&scan, &config, a.seed, &device, |p| {
        bar.set_position(p.iteration as u64);
        if p.iteration % 10 == 0 || p.iteration == p.iterations {
            bar.set_message(progress_message(p));
        }
    })?;
    bar.finish_and_clear();
    let fit_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let sdf = predict_grid(&net, &grid, PREDICT_CHUNK, &device)?;
    let predict_s = t.elapsed().as_secs_f64();

    let occupied_label = match a.occupied_label {
        Some(l) => l,
        None => lode_data::dataset_kind_of(&a.input)?
            .unwrap_or_default()
            .label_map()
            .default_occupied_raw(),
    };
    let pred = prediction_volume(&sdf, a.threshold, occupied_label);
    let occupied = pred.iter().filter(|&&l| l != 0).count();
    let label_path = a.out.join(format!("{stem}.label"));
    write_voxel_labels(&label_path, &pred)?;
    let abs: Vec<f32> = sdf.iter().map(|f| f.abs()).collect();
    let mesh = marching_cubes(&abs, grid.dims, a.threshold, Lattice::voxel_centres(&grid, 1))?;
    let ply = a.out.join(format!("{stem}.ply"));
    mesh.write_ply(&ply)?;
    let png = a.out.join(format!("{stem}.png"));
    crate::render::save_picture(synth::birds_eye(&[(&pred, None)], 2), &png)?;

    // Scores when the frame's ground truth is next to the input.
    let report = match frame_of(&a.input) {
        Some((seq, frame)) if voxel_path(&seq, frame, "label").exists() => {
            let vf = VoxelFrame::read(&seq, frame)?;
            let map = lode_data::DatasetConfig::for_root(seq.parent().and_then(Path::parent).unwrap_or(&seq))
                .map(|c| c.kind)
                .unwrap_or(lode_data::DatasetKind::SemanticKitti)
                .label_map();
            let mut ev = ThresholdEvaluator::new(&REFERENCE_THRESHOLDS, map);
            ev.add(&sdf, &vf)?;
            Some(ev.report())
        }
        _ => None,
    };

    if a.json {
        let v = serde_json::json!({
            "method": a.method.name(),
            "input": a.input.display().to_string(),
            "points": scan.points.len(),
            "iterations": config.fit.iterations,
            "parameters": net.num_parameters(),
            "fit_seconds": fit_s,
            "predict_seconds": predict_s,
            "threshold": a.threshold,
            "occupied": occupied,
            "label": label_path.display().to_string(),
            "mesh": ply.display().to_string(),
            "picture": png.display().to_string(),
            "scores": report.as_ref().map(report_json),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "{}: {} points, {} iterations, {} parameters: fitted in {fit_s:.1} s, grid predicted in {predict_s:.1} s",
        a.method,
        scan.points.len(),
        config.fit.iterations,
        net.num_parameters()
    );
    println!(
        "prediction (v_th {}): {occupied} voxels, {}",
        a.threshold,
        label_path.display()
    );
    println!("mesh: {} triangles, {}", mesh.triangles.len(), ply.display());
    println!("picture: {}", png.display());
    match &report {
        Some(r) => {
            println!();
            print_report_table(r);
        }
        None => println!("(no ground truth next to the input: no scores)"),
    }
    Ok(())
}
