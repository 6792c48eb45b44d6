//! `lode inspect`: what a file or directory holds.

use std::path::PathBuf;

use anyhow::Result;
use lode_data::{ClassCount, DatasetKind, Inspection, SequenceStats, inspect};

use crate::KindArg;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A velodyne scan, point-label file, voxel file, sequence or dataset directory.
    path: PathBuf,
    /// Label map for class names (default: the `kind` of the dataset the path lies in, from
    /// its lode-dataset.toml, else semantic-kitti).
    #[arg(long, value_enum)]
    kind: Option<KindArg>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

fn print_histogram(title: &str, h: &[ClassCount]) {
    let total: u64 = h.iter().map(|c| c.count).sum();
    println!("  {title}:");
    for c in h {
        println!(
            "    {:>5}  {:<22} {:>9}  {:5.1} %",
            c.id,
            c.name,
            c.count,
            100.0 * c.count as f64 / total.max(1) as f64
        );
    }
}

fn print_sequence(s: &SequenceStats) {
    let range = |v: &[u32]| match (v.first(), v.last()) {
        (Some(a), Some(b)) => format!("{} ({a:06}..{b:06})", v.len()),
        _ => "0".to_string(),
    };
    println!("sequence {} ({})", s.info.name, s.info.dir.display());
    println!("  scans (velodyne)      {}", range(&s.info.scans));
    println!("  point-label files     {}", s.label_files);
    println!("  voxel input frames    {}", range(&s.info.voxel_frames));
    println!("  ground-truth frames   {}", range(&s.info.label_frames));
    println!("  poses                 {}", s.poses);
    println!("  calib Tr              {}", if s.has_tr { "yes" } else { "no" });
    if let Some(d) = s.path_length_m {
        println!("  path length           {d:.1} m");
    }
}

pub fn run(a: Args) -> Result<()> {
    let kind = match a.kind {
        Some(k) => DatasetKind::from(k),
        None => lode_data::dataset_kind_of(&a.path)?.unwrap_or_default(),
    };
    let ins = inspect(&a.path, kind)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&ins)?);
        return Ok(());
    }
    match &ins {
        Inspection::Scan { path, stats: s } => {
            println!("velodyne scan {}", path.display());
            println!("  points                {}", s.points);
            println!("  non-finite (dropped)  {}", s.non_finite);
            println!("  x range               {:.3} .. {:.3} m", s.min[0], s.max[0]);
            println!("  y range               {:.3} .. {:.3} m", s.min[1], s.max[1]);
            println!("  z range               {:.3} .. {:.3} m", s.min[2], s.max[2]);
            println!(
                "  remission range       {:.3} .. {:.3}",
                s.remission_range[0], s.remission_range[1]
            );
            println!("  points in grid        {}", s.points_in_grid);
            println!("  occupied grid voxels  {}", s.occupied_voxels);
            let m = |v: Option<f32>| v.map_or("-".to_string(), |v| format!("{v:.2} m"));
            let r = &s.ground_rings;
            println!(
                "  first ground ring     ahead {}, behind {}, left {}, right {}",
                m(r.ahead),
                m(r.behind),
                m(r.left),
                m(r.right)
            );
            if let Some(d) = r.spacing_ahead_6m {
                println!("  ring spacing at 6 m   {d:.3} m (median, ahead)");
            }
        }
        Inspection::PointLabels { path, stats: s } => {
            println!("point labels {}", path.display());
            println!("  points                {}", s.points);
            println!("  instances             {}", s.instances);
            print_histogram("semantic classes (raw ids)", &s.histogram);
        }
        Inspection::VoxelBits { path, stats: s } => {
            println!("voxel mask {} ({})", path.display(), s.mask);
            println!(
                "  set voxels            {} of 2097152 ({:.2} %)",
                s.occupied,
                100.0 * s.fraction
            );
            let pct = |z: usize| s.layer_fractions.get(z).map_or(0.0, |f| 100.0 * f);
            println!(
                "  bottom layers z=0,1,2 {:.1} %, {:.1} %, {:.1} %",
                pct(0),
                pct(1),
                pct(2)
            );
            match s.first_release_layout {
                Some(true) => println!(
                    "  layout                looks like SemanticKITTI's FIRST release (before \
                     August 2020): every voxel one place up in z, the bottom layer almost \
                     never invalid; the current release and `lode voxelize` write it one \
                     place down"
                ),
                Some(false) => {
                    println!("  layout                current release (bottom layer invalid under the road)")
                }
                None => {}
            }
        }
        Inspection::VoxelLabels { path, stats: s } => {
            println!("voxel labels {}", path.display());
            println!("  occupied voxels       {}", s.occupied);
            print_histogram("raw classes", &s.histogram);
            print_histogram("completion classes", &s.learning_histogram);
        }
        Inspection::Tag { path, stats: s } => {
            println!("SemanticPOSS tag {}", path.display());
            println!(
                "  set pixels            {} of 72000 (40 lines x 1800 firings)",
                s.pixels
            );
            if let Some(n) = s.scan_points {
                println!("  scan points           {n} (matches)");
            }
            let lines: Vec<String> = s.per_line.iter().map(|n| n.to_string()).collect();
            println!("  per line (top first)  {}", lines.join(" "));
        }
        Inspection::Sequence { stats } => print_sequence(stats),
        Inspection::Dataset { path, stats } => {
            let map = stats.config.kind.label_map();
            println!(
                "dataset {} ({}, {} classes)",
                path.display(),
                map.name,
                map.num_classes()
            );
            println!("  train {:?}", stats.config.splits.train);
            println!("  valid {:?}", stats.config.splits.valid);
            println!("  test  {:?}", stats.config.splits.test);
            for s in &stats.sequences {
                print_sequence(s);
            }
        }
    }
    Ok(())
}
