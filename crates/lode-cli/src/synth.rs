//! `lode synth`: write a synthetic SemanticKITTI or SemanticPOSS dataset.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use lode_data::DatasetKind;
use lode_data::synth::{self, SynthConfig};

use crate::KindArg;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output root: `OUT/sequences/XX/...` and `OUT/lode-dataset.toml` are written.
    #[arg(long)]
    out: PathBuf,
    /// Number of sequences (the last one is the validation split).
    #[arg(long)]
    sequences: Option<usize>,
    /// Frames per sequence (voxel ground truth for every 5th; the sequence holds the 70
    /// scans after them too, the last frames' windows).
    #[arg(long)]
    frames: Option<usize>,
    /// Seed: the same seed and configuration give the same bytes.
    #[arg(long)]
    seed: Option<u64>,
    /// The dataset simulated: semantic-kitti (an HDL-64E in streets, configs/synth.toml) or
    /// semantic-poss (a Pandar40 on a campus, configs/synth-semanticposs.toml, with tag/
    /// files). Default: the configuration's `dataset`, else semantic-kitti.
    #[arg(long, value_enum)]
    dataset: Option<KindArg>,
    /// TOML configuration (see configs/synth.toml); flags override its values, and keys it
    /// leaves out take the defaults of its dataset.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Also write a bird's-eye PNG of the first voxel frame of each sequence (its input
    /// voxels and its ground truth, invalid columns grey) to `OUT/preview/XX_000000.png`,
    /// in SemanticKITTI's colours and ids (SemanticPOSS classes as their SemanticKITTI
    /// counterparts).
    #[arg(long)]
    preview: bool,
    /// Write only what training and evaluation read (`voxels/`, poses, calibration), not
    /// the scans and their point labels: a seventh of the bytes (`write_scans = false`).
    #[arg(long)]
    voxels_only: bool,
    /// Print the summary as one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<()> {
    let dataset = a.dataset.map(DatasetKind::from);
    let mut cfg = match &a.config {
        Some(p) => SynthConfig::load_for(p, dataset)?,
        None => SynthConfig::for_dataset(dataset.unwrap_or_default()),
    };
    cfg.sequences = a.sequences.unwrap_or(cfg.sequences);
    cfg.frames = a.frames.unwrap_or(cfg.frames);
    cfg.seed = a.seed.unwrap_or(cfg.seed);
    if a.voxels_only {
        cfg.write_scans = false;
    }
    anyhow::ensure!(
        cfg.sequences > 0 && cfg.frames > 0,
        "--sequences and --frames must be positive"
    );
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} voxel frames  {msg}  ETA {eta}",
        )
        .expect("valid progress template"),
    );
    let t0 = Instant::now();
    let summary = synth::generate(&cfg, &a.out, &mut |p| {
        bar.set_length(p.total as u64);
        bar.set_position(p.done as u64);
        bar.set_message(format!("sequence {:02} frame {:06}", p.sequence, p.frame));
    })
    .with_context(|| format!("writing the synthetic dataset to {}", a.out.display()))?;
    bar.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    if a.preview {
        for name in &summary.sequences {
            let png = a.out.join("preview").join(format!("{name}_000000.png"));
            write_preview(&a.out.join("sequences").join(name), &png, cfg.dataset)?;
            if !a.json {
                println!("preview {}", png.display());
            }
        }
    }
    let vf = &summary.voxel_frames;
    let mean = |f: &dyn Fn(&synth::FrameStats) -> f64| vf.iter().map(f).sum::<f64>() / vf.len().max(1) as f64;
    if a.json {
        let v = serde_json::json!({
            "out": a.out,
            "seed": cfg.seed,
            "summary": summary,
            "seconds": secs,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "wrote {} ({}, seed {})",
        a.out.display(),
        cfg.dataset.label_map().name,
        cfg.seed
    );
    println!(
        "  sequences        {} ({}; validation: {})",
        summary.sequences.len(),
        summary.sequences.join(", "),
        summary.sequences.last().map_or("-", |s| s.as_str())
    );
    if summary.styles.iter().any(|s| !s.is_empty()) {
        let mut counts: std::collections::BTreeMap<&str, usize> = Default::default();
        for s in &summary.styles {
            *counts.entry(s.as_str()).or_default() += 1;
        }
        let list: Vec<String> = counts.iter().map(|(k, n)| format!("{k} {n}")).collect();
        println!(
            "  styles           {} (validation: {})",
            list.join(", "),
            summary.styles.last().map_or("-", |s| s.as_str())
        );
    }
    println!("  scans            {}", summary.scans);
    println!(
        "  points per scan  {:.0} (mean)",
        summary.points as f64 / summary.scans.max(1) as f64
    );
    println!("  voxel frames     {}", vf.len());
    if !vf.is_empty() {
        println!(
            "  points in grid   {:.0} (mean per voxel frame)",
            mean(&|s| s.points_in_grid as f64)
        );
        println!(
            "  input voxels     {:.0} (mean)",
            mean(&|s| s.input_voxels as f64)
        );
        println!(
            "  label voxels     {:.0} (mean)",
            mean(&|s| s.label_voxels as f64)
        );
        println!(
            "  invalid          {:.1}% of the grid (mean)",
            100.0 * mean(&|s| s.invalid_fraction)
        );
        println!(
            "  occluded         {:.1}% of the grid (mean)",
            100.0 * mean(&|s| s.occluded_fraction)
        );
    }
    println!(
        "  time             {secs:.1} s ({:.2} s per voxel frame)",
        secs / vf.len().max(1) as f64
    );
    Ok(())
}

/// Bird's-eye PNG of frame 0 of a sequence: input voxels (coloured by their ground-truth
/// class) beside the ground truth.
fn write_preview(seq_dir: &std::path::Path, png: &std::path::Path, kind: DatasetKind) -> Result<()> {
    let frame = lode_data::VoxelFrame::read(seq_dir, 0)?;
    let mut gt = frame.labels.context("frame 0 has no ground truth")?;
    // The picture's palette is SemanticKITTI's.
    for l in &mut gt {
        *l = synth::palette_id(kind, *l);
    }
    let input: Vec<u16> = frame
        .input
        .iter()
        .zip(&gt)
        .map(|(&b, &l)| {
            if !b {
                0
            } else if l == 0 {
                1
            } else {
                l
            }
        })
        .collect();
    let pic = synth::birds_eye(&[(&input, None), (&gt, Some(&frame.invalid))], 2);
    let img = image::RgbImage::from_raw(pic.width as u32, pic.height as u32, pic.rgb)
        .context("picture buffer size")?;
    crate::output::save_png(png, &img)
}
