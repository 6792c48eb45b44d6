//! `infer/complete_frame/*`: one frame completed (sparse network, MLP on the 256 x 256 x 32
//! voxel centres, thresholding) on the real input
//! `../shared/data/semantickitti-mini/sequences/00/voxels/000000.bin`, per query region:
//!
//! - `cpu_small/*`: the shipped model (`models/lode-cpu-small.safetensors`);
//! - `reference/*`: the reference model sizes (configs/semantickitti.toml) with their initial
//!   weights; what the pruning keeps, and so the support, depends on the weights, so this
//!   measures the cost of the reference sizes, not of a trained reference model.
//!
//! `support` reuses the model's background field, as `lode eval` does from the second frame
//! on (the first frame also pays for the background: about one `full_grid`).
//! Skips with a message when the shared data is absent.

use std::path::PathBuf;
use std::time::Duration;

use candle_core::Device;
use criterion::{Criterion, criterion_group, criterion_main};
use lode_data::{VOLUME_VOXELS, VoxelFrame, read_voxel_bits};
use lode_nn::{Lode, LodeConfig, QueryRegion, input_coords, load_model, prediction_volume};

fn benches(c: &mut Criterion) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let p = root.join("../../../shared/data/semantickitti-mini/sequences/00/voxels/000000.bin");
    if !p.exists() {
        eprintln!("skipping infer benches: {} not found", p.display());
        return;
    }
    let frame = VoxelFrame {
        input: read_voxel_bits(&p).unwrap(),
        labels: None,
        invalid: vec![false; VOLUME_VOXELS],
    };
    let input = input_coords(&frame).unwrap();
    let small = load_model(root.join("../../models/lode-cpu-small.safetensors"), &Device::Cpu).unwrap();
    let reference = Lode::new(LodeConfig::default(), &Device::Cpu).unwrap();
    let regions = [
        ("full_grid", QueryRegion::FullGrid),
        ("support", QueryRegion::Support),
        ("band2", QueryRegion::Band { radius: 2 }),
    ];
    let mut g = c.benchmark_group("infer/complete_frame");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(20))
        .warm_up_time(Duration::from_secs(1));
    for (name, model) in [("cpu_small", &small), ("reference", &reference)] {
        let enc = model.encode(&input).unwrap();
        model.background_field(1).unwrap();
        eprintln!(
            "{name}: {} input voxels, {} kept by the last pruning, {} embeddings",
            input.len(),
            enc.completed.len(),
            enc.embedding.coords.len()
        );
        for (region_name, region) in regions {
            g.bench_function(format!("{name}/{region_name}"), |b| {
                b.iter(|| {
                    let enc = model.encode(&input).unwrap();
                    let sdf = model.sdf_on_lattice_in(&enc, 1, region).unwrap();
                    prediction_volume(&sdf, 0.015, 40)
                })
            });
        }
    }
    g.finish();
}

criterion_group!(infer, benches);
criterion_main!(infer);
