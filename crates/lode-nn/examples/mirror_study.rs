//! Does averaging a completion with that of the scan's mirror image help? The SemanticKITTI
//! grid is symmetric in y (y in [-25.6, 25.6] m), so mirroring a scan left-right maps the grid
//! onto itself voxel for voxel: the model completes the scan and its mirror image, the second
//! SDF is mirrored back, and the two are averaged. Scores the original, the mirrored-back and
//! the average over every frame of a dataset, by the paper's protocol and carved.
//!
//! `cargo run --release -p lode-nn --example mirror_study -- CKPT DATASET_ROOT`

use std::path::PathBuf;

use candle_core::Device;
use lode_data::{LabelMap, VoxelFrame};
use lode_geom::Carving;
use lode_nn::{
    QueryRegion, REFERENCE_THRESHOLDS, ThresholdEvaluator, carve_seen_free, input_coords, load_model,
};

const DIMS: [usize; 3] = [256, 256, 32];

fn mirror_y<T: Copy>(v: &[T]) -> Vec<T> {
    let mut out = v.to_vec();
    for x in 0..DIMS[0] {
        for y in 0..DIMS[1] {
            let a = (x * DIMS[1] + y) * DIMS[2];
            let b = (x * DIMS[1] + (DIMS[1] - 1 - y)) * DIMS[2];
            out[b..b + DIMS[2]].copy_from_slice(&v[a..a + DIMS[2]]);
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
    let root = PathBuf::from(&args[1]).join("sequences");
    let mut frames = Vec::new();
    let mut seqs: Vec<_> = std::fs::read_dir(&root)?.flatten().map(|e| e.path()).collect();
    seqs.sort();
    for s in seqs {
        let mut fs: Vec<u32> = std::fs::read_dir(s.join("voxels"))?
            .flatten()
            .filter_map(|e| {
                let n = e.file_name().into_string().ok()?;
                n.strip_suffix(".label")?.parse().ok()
            })
            .collect();
        fs.sort();
        frames.extend(fs.into_iter().map(|f| (s.clone(), f)));
    }
    let map = LabelMap::semantic_kitti();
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
            let best = r
                .thresholds
                .iter()
                .max_by(|p, q| p.scores.iou.total_cmp(&q.scores.iou))
                .expect("thresholds");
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
