//! `model_step/reference/kitti_frame` and `model_infer/reference/kitti_frame`: the reference
//! model on the real input `../shared/data/semantickitti-mini/sequences/00/voxels/000000.bin`
//! (11,677 voxels). The mini set has no completion ground truth, so the step uses a synthetic
//! one on the same grid: the input dilated by one voxel in x and y (about 6x the input's
//! voxels, like real ground truth, which has 5-10x), with the reference's 32,000 points per
//! frame drawn from it. Skips with a message when the shared data is absent.
//!
//! `train_step/cpu_small`: one training step of the shipped CPU model
//! (`configs/cpu-small.toml`: its U-Net, MLP, losses and 4,000 points a frame) on the same
//! frame, exactly what `lode train` times per step (forward, one backward, clipping, Adam; the
//! sample is drawn on another thread there, so it is not timed here). With
//! `LODE_TRAIN_PROFILE=1` it first prints the time of each phase (median of 9 steps).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use candle_core::Device;
use criterion::{Criterion, criterion_group, criterion_main};
use lode_data::{FrameGeometry, SampleConfig, VOLUME_VOXELS, VoxelFrame, draw_sample, read_voxel_bits};
use lode_geom::VoxelGrid;
use lode_nn::{Adam, AdamConfig, Lode, LodeBatch, LodeConfig, TrainConfig, TrainStage, clip_grad_norm};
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

/// One `lode train` step, timed per phase: (U-Net forward, losses and all gradients
/// ([`Lode::step_gradients`], or with `graph` one `backward()` of the whole graph), clipping
/// and Adam).
fn step_phases(
    model: &Lode,
    opt: &mut Adam,
    vars: &[candle_core::Var],
    batch: &LodeBatch,
    graph: bool,
) -> [f64; 2] {
    let t0 = std::time::Instant::now();
    let mut grads = if graph {
        model.losses(batch, true).unwrap().total.backward().unwrap()
    } else {
        model.step_gradients(batch, TrainStage::Full).unwrap().1
    };
    let t1 = std::time::Instant::now();
    clip_grad_norm(&mut grads, vars, 1.0).unwrap();
    opt.step(&grads).unwrap();
    let t2 = std::time::Instant::now();
    [(t1 - t0).as_secs_f64(), (t2 - t1).as_secs_f64()]
}

fn train_step(c: &mut Criterion, frame: &VoxelFrame) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/cpu-small.toml");
    let config = TrainConfig::load(&path).unwrap();
    let geometry = FrameGeometry::new(frame.labels.as_ref().unwrap(), &config.samples);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let sample = draw_sample(frame, &geometry, &config.samples, &mut rng);
    let batch = LodeBatch::from_samples(std::slice::from_ref(&sample)).unwrap();
    let model = Lode::new(config.model.clone(), &Device::Cpu).unwrap();
    let vars: Vec<_> = model.params().vars().iter().map(|(_, v)| v.clone()).collect();
    let mut opt = Adam::new(vars.clone(), &config.optim.adam).unwrap();
    if std::env::var("LODE_TRAIN_PROFILE").as_deref() == Ok("1") {
        step_phases(&model, &mut opt, &vars, &batch, false);
        let mut runs: Vec<[f64; 2]> = (0..9)
            .map(|_| step_phases(&model, &mut opt, &vars, &batch, false))
            .collect();
        runs.sort_by(|a, b| a.iter().sum::<f64>().total_cmp(&b.iter().sum::<f64>()));
        let m = runs[4];
        println!(
            "cpu_small step: forward+losses+gradients {:.3} s, clip+adam {:.3} s, total {:.3} s",
            m[0],
            m[1],
            m.iter().sum::<f64>()
        );
    }
    let mut g = c.benchmark_group("train_step");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(15))
        .warm_up_time(Duration::from_secs(2));
    // What `lode train` runs, then the same step through one backward of the whole graph.
    g.bench_function("cpu_small", |b| {
        b.iter(|| step_phases(&model, &mut opt, &vars, &batch, false))
    });
    g.bench_function("cpu_small_graph", |b| {
        b.iter(|| step_phases(&model, &mut opt, &vars, &batch, true))
    });
    g.finish();
}

fn benches(c: &mut Criterion) {
    let Some(frame) = frame() else { return };
    train_step(c, &frame);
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
        b.iter(|| step_phases(&model, &mut opt, &vars, &batch, false))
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
