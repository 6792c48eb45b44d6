//! `lode fit`: one per-scene Eikonal baseline (SIREN, Fourier Features, BACON, DiGS) fitted
//! to one scan, its prediction, a mesh and a picture, and the scores when the frame's ground
//! truth is next to the input.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use lode_data::{VoxelFrame, synth, voxel_path, write_voxel_labels};
use lode_geom::VoxelGrid;
use lode_nn::{
    BaselineConfig, FitProgress, Method, PREDICT_CHUNK, REFERENCE_THRESHOLDS, ScanPoints, ThresholdEvaluator,
    fit_scan, predict_grid, prediction_volume,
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

pub fn run(a: Args) -> Result<()> {
    let config = BaselineConfig::load(a.method, a.config.as_deref(), a.iters)?;
    let scan = read_points(&a.input, &config)?;
    let stem = crate::output::output_stem(&a.input, &a.out)?;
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
    let mesh = lode_nn::mesh_completion(&sdf, 1, a.threshold)?;
    let ply = a.out.join(format!("{stem}.ply"));
    mesh.write_ply(&ply)?;
    let png = a.out.join(format!("{stem}.png"));
    crate::output::save_picture(synth::birds_eye(&[(&pred, None)], 2), &png)?;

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
            "scores": report.as_ref().map(|r| r.to_json(lode_data::LabelMap::semantic_kitti(), false)),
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
            crate::output::print_report_table(r);
        }
        None => println!("(no ground truth next to the input: no scores)"),
    }
    Ok(())
}
