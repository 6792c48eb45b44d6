//! `lode score`: the official completion metric over prediction files.

use std::path::PathBuf;

use anyhow::Result;
use lode_data::{DatasetConfig, DatasetIndex, Split, score_predictions};

use crate::KindArg;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Dataset root (the directory that contains `sequences/`).
    #[arg(long)]
    data: PathBuf,
    /// Prediction root, laid out as `PRED/sequences/XX/predictions/NNNNNN.label`.
    #[arg(long)]
    predictions: PathBuf,
    /// Split to score (from the dataset's lode-dataset.toml, or the official splits).
    #[arg(long, default_value = "valid")]
    split: Split,
    /// Score these sequences instead of a split (comma separated, e.g. `08,09`).
    #[arg(long, value_delimiter = ',')]
    sequences: Option<Vec<String>>,
    /// Dataset kind, overriding lode-dataset.toml (decides the label map).
    #[arg(long, value_enum)]
    kind: Option<KindArg>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<()> {
    let mut config = DatasetConfig::for_root(&a.data)?;
    if let Some(k) = a.kind {
        config.kind = k.into();
    }
    let index = DatasetIndex::open_with(&a.data, config)?;
    let seqs = index.sequences_or_split(a.sequences.as_deref(), a.split)?;
    let s = score_predictions(&index, &a.predictions, &seqs, || {})?;
    let names: Vec<&str> = seqs.iter().map(|s| s.name.as_str()).collect();
    let map = index.config.kind.label_map();
    if a.json {
        let mut v = serde_json::to_value(&s)?;
        v["sequences"] = serde_json::json!(names);
        v["class_names"] = serde_json::json!(map.classes);
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "Scored {} frames of sequences {} ({} voxels)",
        s.frames,
        names.join(", "),
        s.voxels
    );
    println!();
    println!("  Completion IoU   {:6.2} %", 100.0 * s.iou);
    println!("  Precision        {:6.2} %", 100.0 * s.precision);
    println!("  Recall           {:6.2} %", 100.0 * s.recall);
    println!("  mIoU (SSC)       {:6.2} %", 100.0 * s.miou);
    println!();
    crate::output::print_class_rows(&s, map);
    Ok(())
}
