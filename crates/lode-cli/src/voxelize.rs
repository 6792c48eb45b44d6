//! `lode voxelize`: SemanticKITTI's completion ground truth from a labelled sequence (an
//! exact port of the original tool; see `lode_data::voxelize`), or SemanticPOSS's with its
//! preset (`--dataset semantic-poss`).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use lode_data::voxelize::{VoxelizeConfig, voxelize_sequence};
use lode_data::{DatasetKind, PossSequence};

use crate::KindArg;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Sequence directory: `velodyne/`, `labels/`, `poses.txt`, `calib.txt` (with `Tr`).
    sequence: PathBuf,
    /// Output sequence directory: the files go to `OUT/voxels/NNNNNN.{bin,label,invalid,
    /// occluded}`. Must not be inside the input sequence.
    #[arg(long)]
    out: PathBuf,
    /// TOML configuration (see configs/voxelize-semantickitti.toml and
    /// configs/voxelize-semanticposs.toml); default: the dataset's preset.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The dataset (default: the `kind` of the lode-dataset.toml of the dataset the sequence
    /// lies in, else semantic-kitti): semantic-kitti (the settings of SemanticKITTI's
    /// released ground truth) or semantic-poss (its preset: no car box, unknown ids joined into unlabeled;
    /// the sequence's tag/ files, labels and poses are checked first).
    #[arg(long, value_enum)]
    dataset: Option<KindArg>,
    /// Frames voxelized at once (default: one per core). The output is the same for any N.
    #[arg(long, value_name = "N")]
    jobs: Option<usize>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    json: bool,
    /// An occupancy ground truth from an unlabelled sequence (no `labels/`): every point
    /// counts as one class (raw id 40, as semantickitti-proxy marks geometry), so the voxels
    /// any scan hit are occupied and `.invalid` holds the voxels no viewpoint saw. For
    /// fine-tuning on your own scans with `[samples] partial_ground_truth = true`. Moving
    /// objects are not told apart without labels: their trails stay in the ground truth.
    #[arg(long)]
    geometry_only: bool,
}

/// The raw id `--geometry-only` gives every point.
const GEOMETRY_ID: u16 = 40;

pub fn run(a: Args) -> Result<()> {
    // The dataset: the flag, else the `kind` of the lode-dataset.toml above the sequence.
    let dataset = match a.dataset {
        Some(k) => DatasetKind::from(k),
        None => lode_data::dataset_kind_of(&a.sequence)?.unwrap_or_default(),
    };
    let mut cfg = match (&a.config, dataset) {
        (Some(p), _) => VoxelizeConfig::load(p)?,
        (None, DatasetKind::SemanticKitti) => VoxelizeConfig::default(),
        (None, DatasetKind::SemanticPoss) => VoxelizeConfig::semantic_poss(),
    };
    if a.geometry_only {
        let labels = a.sequence.join("labels");
        anyhow::ensure!(
            !labels.exists(),
            "--geometry-only is for a sequence without labels, but {} exists: drop the flag to \
             voxelize its classes",
            labels.display()
        );
        cfg.unlabelled_id = GEOMETRY_ID;
    }
    if dataset == DatasetKind::SemanticPoss {
        // A SemanticPOSS sequence as it ships: every scan with its labels (POSS ids) and
        // tag (as many set pixels as points), and the poses the accumulation needs.
        let seq = PossSequence::open(&a.sequence)?;
        seq.require_poses()?;
        seq.check()
            .with_context(|| format!("checking the SemanticPOSS sequence {}", a.sequence.display()))?;
    }
    anyhow::ensure!(a.jobs != Some(0), "--jobs must be at least 1");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.jobs.unwrap_or(0))
        .build()
        .context("starting the worker threads")?;
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} frames  ETA {eta}")
            .expect("valid progress template"),
    );
    if a.json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let t0 = Instant::now();
    let summary = pool
        .install(|| {
            voxelize_sequence(&a.sequence, &a.out, &cfg, &|done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            })
        })
        .with_context(|| format!("voxelizing {}", a.sequence.display()))?;
    bar.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    if a.json {
        let v = serde_json::json!({
            "sequence": a.sequence,
            "out": a.out,
            "dataset": dataset,
            "config": cfg,
            "threads": pool.current_num_threads(),
            "summary": summary,
            "seconds": secs,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    let n = summary.frames.len();
    println!("wrote {n} frames to {}", summary.voxels_dir.display());
    println!("  scans            {}", summary.scans);
    if summary.missing_labels > 0 {
        let counted = if cfg.unlabelled_id == 0 {
            "counted as unlabelled".to_string()
        } else {
            format!("every point counted as raw id {}", cfg.unlabelled_id)
        };
        println!("  without labels   {} ({counted})", summary.missing_labels);
    }
    if !summary.skipped.is_empty() {
        let list: Vec<String> = summary.skipped.iter().map(|f| format!("{f:06}")).collect();
        println!("  skipped          {} (no labelled point ahead)", list.join(", "));
    }
    if n > 0 {
        let mean = |f: &dyn Fn(&lode_data::voxelize::FrameStats) -> usize| {
            summary.frames.iter().map(f).sum::<usize>() as f64 / n as f64
        };
        let grid = cfg.grid_voxels() as f64;
        println!("  scans per frame  {:.1} (mean)", mean(&|s| s.scans));
        println!("  input voxels     {:.0} (mean)", mean(&|s| s.input_voxels));
        println!("  label voxels     {:.0} (mean)", mean(&|s| s.label_voxels));
        println!(
            "  invalid          {:.1}% of the grid (mean)",
            100.0 * mean(&|s| s.invalid_voxels) / grid
        );
        println!(
            "  occluded         {:.1}% of the grid (mean)",
            100.0 * mean(&|s| s.occluded_voxels) / grid
        );
    }
    println!(
        "  time             {secs:.1} s ({:.2} s per frame, {} threads)",
        secs / n.max(1) as f64,
        pool.current_num_threads()
    );
    Ok(())
}
