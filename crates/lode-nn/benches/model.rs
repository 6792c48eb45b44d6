//! `model_step/reference/kitti_frame` and `model_infer/reference/kitti_frame`: the reference
//! model on the real input `../shared/data/semantickitti-mini/sequences/00/voxels/000000.bin`
//! (11,677 voxels). The mini set has no completion ground truth, so the step uses a synthetic
//! one on the same grid: the input dilated by one voxel in x and y (about 6x the input's
//! voxels, like real ground truth, which has 5-10x), with the reference's 32,000 points per
//! frame drawn from it. Skips with a message when the shared data is absent.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use candle_core::Device;
use criterion::{Criterion, criterion_group, criterion_main};
use lode_data::{FrameGeometry, SampleConfig, VOLUME_VOXELS, VoxelFrame, draw_sample, read_voxel_bits};
use lode_geom::VoxelGrid;
use lode_nn::{Adam, AdamConfig, Lode, LodeBatch, LodeConfig, clip_grad_norm};
use lode_sparse::CoordSet;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn frame() -> Option<VoxelFrame> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/semantickitti-mini/sequences/00/voxels/000000.bin");
    if !p.exists() {
        eprintln!("skipping model benches: {} not found", p.display());
        return None;
    }
    let input = read_voxel_bits(&p).unwrap();
    let g = VoxelGrid::SEMANTIC_KITTI;
    let mut labels = vec![0u16; VOLUME_VOXELS];
    for (k, &b) in input.iter().enumerate() {
        if !b {
            continue;
        }
        let [x, y, z] = g.unlinear(k);
        for dx in -1i64..=1 {
            for dy in -1i64..=1 {
                let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                if (0..256).contains(&nx) && (0..256).contains(&ny) {
                    labels[g.linear([nx as usize, ny as usize, z])] = 40;
                }
            }
        }
    }
    Some(VoxelFrame {
        input,
        labels: Some(labels),
        invalid: vec![false; VOLUME_VOXELS],
    })
}

fn benches(c: &mut Criterion) {
    let Some(frame) = frame() else { return };
    let cfg = SampleConfig::default();
    let geometry = FrameGeometry::new(frame.labels.as_ref().unwrap(), &cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let sample = draw_sample(&frame, &geometry, &cfg, &mut rng);
    eprintln!(
        "input {} voxels, ground truth {} voxels, {} points",
        sample.input.len(),
        sample.ground_truth.len(),
        sample.points.len()
    );
    let batch = LodeBatch::from_samples(std::slice::from_ref(&sample)).unwrap();
    let model = Lode::new(LodeConfig::default(), &Device::Cpu).unwrap();
    let vars: Vec<_> = model.params().vars().iter().map(|(_, v)| v.clone()).collect();
    let mut opt = Adam::new(vars.clone(), &AdamConfig::default()).unwrap();

    let mut g = c.benchmark_group("model_step");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(30))
        .warm_up_time(Duration::from_secs(1));
    g.bench_function("reference/kitti_frame", |b| {
        b.iter(|| {
            let losses = model.losses(&batch, true).unwrap();
            let mut grads = losses.total.backward().unwrap();
            clip_grad_norm(&mut grads, &vars, 1.0).unwrap();
            opt.step(&grads).unwrap();
        })
    });
    g.finish();

    let input: Vec<[i32; 4]> = sample.input.iter().map(|v| [0, v[0], v[1], v[2]]).collect();
    let input = Arc::new(CoordSet::from_unsorted(&input, 1).unwrap());
    let mut g = c.benchmark_group("model_infer");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(10))
        .warm_up_time(Duration::from_secs(1));
    g.bench_function("reference/kitti_frame", |b| {
        b.iter(|| model.encode(&input).unwrap())
    });
    g.finish();
}

criterion_group!(model, benches);
criterion_main!(model);
