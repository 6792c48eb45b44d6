//! `lode render`: a bird's-eye PNG of a scan, a voxel frame or a prediction, in the
//! SemanticKITTI class colours with a legend.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use lode_data::{VOLUME_VOXELS, read_scan, read_voxel_bits, read_voxel_labels, synth};
use lode_geom::VoxelGrid;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A velodyne scan (`velodyne/*.bin`), a voxel volume (`voxels/*.bin`, `.invalid`,
    /// `.occluded`) or a label volume (`voxels/*.label`, `predictions/*.label`).
    input: PathBuf,
    /// The PNG to write.
    #[arg(long)]
    out: PathBuf,
    /// Pixels per voxel.
    #[arg(long, default_value_t = 2)]
    scale: usize,
    /// Show a frame's `.invalid` voxels in grey (label volumes; default: the `.invalid` next to
    /// the input, if any).
    #[arg(long)]
    invalid: Option<PathBuf>,
}

pub fn run(a: Args) -> Result<()> {
    let p = &a.input;
    let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
    let size = std::fs::metadata(p)
        .with_context(|| format!("{}: cannot read", p.display()))?
        .len();
    // One u16 per voxel: a label volume as is, occupancy as class 1, a scan voxelised with
    // its point labels when `labels/NNNNNN.label` sits beside `velodyne/`.
    let labels: Vec<u16> = match ext {
        "label" if size == lode_data::LABEL_BYTES as u64 => read_voxel_labels(p)?,
        "invalid" | "occluded" => read_voxel_bits(p)?.iter().map(|&b| b as u16).collect(),
        "bin" if lode_data::is_voxel_volume(p)? => read_voxel_bits(p)?.iter().map(|&b| b as u16).collect(),
        "bin" => {
            let scan = read_scan(p)?;
            let label_path = p.parent().and_then(|d| d.parent()).map(|s| {
                s.join("labels")
                    .join(p.with_extension("label").file_name().unwrap_or_default())
            });
            let point_labels = match label_path.filter(|l| l.exists()) {
                Some(l) => Some(lode_data::read_labelled_scan(p, &l)?.1),
                None => None,
            };
            let g = VoxelGrid::SEMANTIC_KITTI;
            let mut vol = vec![0u16; VOLUME_VOXELS];
            for (i, q) in scan.points.iter().enumerate() {
                if let Some(v) = g.voxel_of(*q) {
                    vol[g.linear(v)] = point_labels.as_ref().map_or(1, |l| l.semantic[i].max(1));
                }
            }
            vol
        }
        _ => bail!(
            "{}: cannot render this file: expected a velodyne scan, a voxel .bin/.invalid/.occluded or a .label volume",
            p.display()
        ),
    };
    let invalid_path = a.invalid.clone().or_else(|| {
        let sib = p.with_extension("invalid");
        (ext == "label" && sib.exists()).then_some(sib)
    });
    let invalid = match &invalid_path {
        Some(ip) => Some(read_voxel_bits(ip)?),
        None => None,
    };
    let pic = synth::birds_eye(&[(&labels, invalid.as_deref())], a.scale.max(1));
    let (w, h) = (pic.width, pic.height);
    crate::output::save_picture(pic, &a.out)?;
    println!("{} ({w}x{h} pixels)", a.out.display());
    Ok(())
}
