//! `lode complete`: one scan in, a completed volume, a mesh and pictures out.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use lode_data::{VOLUME_VOXELS, VoxelFrame, synth, write_voxel_labels};
use lode_geom::VoxelGrid;
use lode_nn::{
    completion_field, input_coords, load_model, mesh_completion, prediction_volume,
    semantic_prediction_volume, volume_classes,
};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A `voxels/NNNNNN.bin` input volume, or a raw `velodyne/NNNNNN.bin` scan (voxelised on
    /// the reference grid).
    input: PathBuf,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Model checkpoint; default the shipped model of the input's dataset (the `kind` of the
    /// lode-dataset.toml above it: models/lode-cpu-small-semanticposs.safetensors for
    /// SemanticPOSS, else the semantic model models/lode-cpu-small-semantic.safetensors,
    /// which writes classes; models/lode-cpu-small.safetensors is the geometry-only one).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Mesh lattice resolution: samples per voxel edge (1: 256x256x32, 2: 512x512x64, ...).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=4))]
    resolution: u32,
    /// Occupancy threshold v_th on abs(f) (normalised units; 0.015 is about 0.38 m); default
    /// the checkpoint's own (the best threshold of the validation that selected it), else 0.015.
    #[arg(long)]
    threshold: Option<f32>,
    /// Raw label id written for occupied voxels by a geometry-only model; default one the
    /// input's dataset keeps (SemanticKITTI 40 road, SemanticPOSS 22 ground).
    #[arg(long)]
    occupied_label: Option<u16>,
    #[command(flatten)]
    region: crate::RegionArgs,
    #[command(flatten)]
    carve: crate::CarveArgs,
    #[command(flatten)]
    label_bias: crate::LabelBiasArgs,
    /// Device.
    #[arg(long, value_enum, default_value = "cpu")]
    device: crate::DeviceArg,
}

/// The class colour of every mesh vertex: the class of the voxel it lies in, else of the
/// nearest labelled voxel of its 3 x 3 x 3 neighbourhood (a marching-cubes vertex lies between
/// samples), grey where none is.
fn vertex_class_colours(vertices: &[[f32; 3]], pred: &[u16]) -> Vec<[u8; 3]> {
    let g = VoxelGrid::SEMANTIC_KITTI;
    vertices
        .iter()
        .map(|p| {
            let Some(v) = g.voxel_of(*p) else {
                return [128, 128, 128];
            };
            let here = pred[g.linear(v)];
            if here != 0 {
                return synth::class_colour(here);
            }
            let mut best: Option<(f32, u16)> = None;
            for dx in -1i64..=1 {
                for dy in -1i64..=1 {
                    for dz in -1i64..=1 {
                        let u = [v[0] as i64 + dx, v[1] as i64 + dy, v[2] as i64 + dz];
                        if (0..3).any(|a| u[a] < 0 || u[a] >= g.dims[a] as i64) {
                            continue;
                        }
                        let u = u.map(|x| x as usize);
                        let l = pred[g.linear(u)];
                        if l == 0 {
                            continue;
                        }
                        let c = g.voxel_centre(u);
                        let d = (0..3).map(|a| (c[a] - p[a]).powi(2)).sum::<f32>();
                        if best.is_none_or(|(bd, _)| d < bd) {
                            best = Some((d, l));
                        }
                    }
                }
            }
            best.map_or([128, 128, 128], |(_, l)| synth::class_colour(l))
        })
        .collect()
}

/// The input occupancy of a voxel `.bin` or a velodyne scan.
fn read_input(path: &Path) -> Result<Vec<bool>> {
    let input = lode_data::FrameInput::read(path)?;
    let occ = input.occupancy();
    if matches!(input, lode_data::FrameInput::Volume(_)) {
        return Ok(occ);
    }
    if !occ.iter().any(|&b| b) {
        bail!(
            "{}: no point of the scan lies inside the completion grid",
            path.display()
        );
    }
    Ok(occ)
}

pub fn run(a: Args) -> Result<()> {
    let device = crate::device(a.device)?;
    let kind = lode_data::dataset_kind_of(&a.input)?.unwrap_or_default();
    let ckpt = match &a.checkpoint {
        Some(p) => p.clone(),
        None => crate::output::completion_model_for(kind)?,
    };
    let occupied_label = a
        .occupied_label
        .unwrap_or_else(|| kind.label_map().default_occupied_raw());
    let mut model = load_model(&ckpt, &device)?;
    a.label_bias.apply(&mut model, false)?;
    let (threshold, origin) = match a.threshold {
        Some(t) => (t, "--threshold"),
        None => match lode_nn::Checkpoint::read(&ckpt)?.operating_threshold()? {
            Some(t) => (t, "the checkpoint's"),
            None => (0.015, "the reference's"),
        },
    };
    let carving = a.carve.carving(Some(&ckpt))?;
    let input = read_input(&a.input)?;
    let stem = crate::output::output_stem(&a.input, &a.out)?;
    let frame = VoxelFrame {
        input,
        labels: None,
        invalid: vec![false; VOLUME_VOXELS],
    };
    let region = a.region.region();
    crate::prepare_background(&model, &ckpt, 1, region)?;
    let t = std::time::Instant::now();
    let encoded = model.encode(&input_coords(&frame)?)?;
    let mut sdf = completion_field(&model, &encoded, &frame.input, 1, region, carving.as_ref())?;
    // A semantic model writes each kept voxel's class (raw ids of the dataset its class count
    // names); a geometry-only one `--occupied-label`.
    let classes = volume_classes(&model, &encoded, &sdf, &[threshold])?;
    if let Some(c) = &classes {
        model.apply_label_scale(&mut sdf, c);
    }
    let map = match &classes {
        None => None,
        Some(_) => {
            let map = kind.label_map();
            model
                .check_classes(map)
                .with_context(|| format!("{} on {}", ckpt.display(), a.input.display()))?;
            Some(map)
        }
    };
    let pred = match (&classes, map) {
        (Some(c), Some(map)) => semantic_prediction_volume(&sdf, c, threshold, map),
        _ => prediction_volume(&sdf, threshold, occupied_label),
    };
    let occupied = pred.iter().filter(|&&l| l != 0).count();
    let label_path = a.out.join(format!("{stem}.label"));
    write_voxel_labels(&label_path, &pred)?;
    eprintln!(
        "completed {} input voxels to {occupied} voxels at v_th {threshold} ({origin}){} in {:.1} s: {}",
        frame.input.iter().filter(|&&b| b).count(),
        match &carving {
            Some(c) => format!(", the space the scan saw empty carved out ({c})"),
            None => String::new(),
        },
        t.elapsed().as_secs_f64(),
        label_path.display()
    );
    // Mesh abs(f) = v_th on the requested lattice.
    let r = a.resolution as usize;
    let field = if r == 1 {
        sdf.clone()
    } else {
        crate::prepare_background(&model, &ckpt, r, region)?;
        completion_field(&model, &encoded, &frame.input, r, region, carving.as_ref())?
    };
    let mut mesh = mesh_completion(&field, r, threshold)?;
    let dims = VoxelGrid::SEMANTIC_KITTI.dims.map(|d| d * r);
    if classes.is_some() {
        mesh.colors = Some(vertex_class_colours(&mesh.vertices, &pred));
    }
    let ply = a.out.join(format!("{stem}.ply"));
    mesh.write_ply(&ply)?;
    eprintln!(
        "mesh of {} triangles on a {}x{}x{} lattice: {}",
        mesh.triangles.len(),
        dims[0],
        dims[1],
        dims[2],
        ply.display()
    );
    // Bird's-eye pictures: the input and the completion (occupied columns, top voxel).
    let input_labels: Vec<u16> = frame
        .input
        .iter()
        .map(|&b| if b { occupied_label } else { 0 })
        .collect();
    let before = a.out.join(format!("{stem}_input.png"));
    let after = a.out.join(format!("{stem}_completed.png"));
    if let Some(map) = map {
        let mut present: Vec<u16> = pred.iter().copied().filter(|&l| l != 0).collect();
        present.sort_unstable();
        present.dedup();
        let names: Vec<String> = present
            .iter()
            .map(|&l| map.raw_name(l).unwrap_or("?").to_string())
            .collect();
        eprintln!("classes in the completion: {}", names.join(", "));
    }
    crate::output::save_picture(synth::birds_eye(&[(&input_labels, None)], 2), &before)?;
    crate::output::save_picture(synth::birds_eye(&[(&pred, None)], 2), &after)?;
    eprintln!("pictures: {} and {}", before.display(), after.display());
    Ok(())
}
