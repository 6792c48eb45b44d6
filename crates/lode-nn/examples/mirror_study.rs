//! Does averaging a completion with that of the scan's mirror image help? The SemanticKITTI
//! grid is symmetric in y (y in [-25.6, 25.6] m), so mirroring a scan left-right maps the grid
//! onto itself voxel for voxel: the model completes the scan and its mirror image, the second
//! SDF is mirrored back, and the two are averaged. Scores the original, the mirrored-back and
//! the average over the labelled frames of the validation split (what `lode eval --data
//! DATASET_ROOT` scores), by the paper's protocol and carved.
//!
//! `cargo run --release -p lode-nn --example mirror_study -- CKPT DATASET_ROOT`

use candle_core::Device;
use lode_data::{DatasetIndex, Split, VoxelFrame};
use lode_geom::{Carving, VoxelGrid};
use lode_nn::{
    QueryRegion, REFERENCE_THRESHOLDS, ThresholdEvaluator, carve_seen_free, input_coords, load_model,
};

/// A volume (z fastest) mirrored in y: voxel (x, y, z) goes to (x, 255 - y, z).
fn mirror_y<T: Copy>(v: &[T]) -> Vec<T> {
    let g = VoxelGrid::SEMANTIC_KITTI;
    let [nx, ny, nz] = g.dims;
    let mut out = v.to_vec();
    for x in 0..nx {
        for y in 0..ny {
            let a = g.linear([x, y, 0]);
            let b = g.linear([x, ny - 1 - y, 0]);
            out[b..b + nz].copy_from_slice(&v[a..a + nz]);
        }
    }
    out
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 {
        return Err("usage: mirror_study CKPT DATASET_ROOT".into());
    }
    let model = load_model(&args[0], &Device::Cpu)?;
    // The frames `lode eval --data DATASET_ROOT` scores: the validation split's labelled ones.
    let index = DatasetIndex::open(&args[1])?;
    let frames = lode_data::labelled_frames(&index.split_sequences(Split::Valid)?);
    let map = index.config.kind.label_map();
    let names = ["original", "mirrored", "average"];
    let mut evs: Vec<[ThresholdEvaluator; 2]> = names
        .iter()
        .map(|_| {
            [
                ThresholdEvaluator::new(&REFERENCE_THRESHOLDS, map),
                ThresholdEvaluator::new(&REFERENCE_THRESHOLDS, map),
            ]
        })
        .collect();
    for (dir, f) in &frames {
        let frame = VoxelFrame::read(dir, *f)?;
        let mut mirrored = frame.clone();
        mirrored.input = mirror_y(&frame.input);
        let a = model.sdf_on_lattice_in(&model.encode(&input_coords(&frame)?)?, 1, QueryRegion::Support)?;
        let b = mirror_y(&model.sdf_on_lattice_in(
            &model.encode(&input_coords(&mirrored)?)?,
            1,
            QueryRegion::Support,
        )?);
        let avg: Vec<f32> = a.iter().zip(&b).map(|(p, q)| 0.5 * (p + q)).collect();
        for (ev, sdf) in evs.iter_mut().zip([a, b, avg]) {
            ev[0].add(&sdf, &frame)?;
            let mut carved = sdf;
            carve_seen_free(&mut carved, &frame.input, 1, &Carving::DEFAULT);
            ev[1].add(&carved, &frame)?;
        }
        eprint!(".");
    }
    eprintln!();
    for (name, ev) in names.iter().zip(&evs) {
        for (protocol, e) in ["paper", "carved"].iter().zip(ev) {
            let r = e.report();
            let best = &r.thresholds[r.best];
            println!(
                "{name:9} {protocol:7} best IoU {:.2} % (precision {:.2} %, recall {:.2} %, v_th {}), input {:.2} %",
                100.0 * best.scores.iou,
                100.0 * best.scores.precision,
                100.0 * best.scores.recall,
                best.threshold,
                100.0 * r.input.iou
            );
        }
    }
    Ok(())
}
