//! Times the parts of one reference training step on the real frame 000000 (a profile for
//! docs/RESULTS.md): `cargo run --release -p lode-nn --example profile_step`.

use std::path::PathBuf;
use std::time::Instant;

use candle_core::Device;
use lode_data::{FrameGeometry, SampleConfig, VOLUME_VOXELS, VoxelFrame, draw_sample, read_voxel_bits};
use lode_geom::VoxelGrid;
use lode_nn::{Lode, LodeBatch, LodeConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn main() {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/semantickitti-mini/sequences/00/voxels/000000.bin");
    let input = read_voxel_bits(&p).expect("the real frame in ../shared/data");
    let g = VoxelGrid::SEMANTIC_KITTI;
    let mut labels = vec![0u16; VOLUME_VOXELS];
    for (k, &b) in input.iter().enumerate() {
        if b {
            let [x, y, z] = g.unlinear(k);
            for dx in 0..3usize {
                for dy in 0..3usize {
                    if (1..257).contains(&(x + dx)) && (1..257).contains(&(y + dy)) {
                        labels[g.linear([x + dx - 1, y + dy - 1, z])] = 40;
                    }
                }
            }
        }
    }
    let frame = VoxelFrame {
        input,
        labels: Some(labels),
        invalid: vec![false; VOLUME_VOXELS],
    };
    let cfg = SampleConfig::default();
    let t = Instant::now();
    let geometry = FrameGeometry::new(frame.labels.as_ref().unwrap(), &cfg);
    println!(
        "normals of {} voxels: {:.3} s",
        geometry.occupied.len(),
        t.elapsed().as_secs_f64()
    );
    let t = Instant::now();
    let sample = draw_sample(&frame, &geometry, &cfg, &mut ChaCha8Rng::seed_from_u64(0));
    println!("draw sample (with rotation): {:.3} s", t.elapsed().as_secs_f64());
    let batch = LodeBatch::from_samples(&[sample]).unwrap();
    // `profile_step [CONFIG.toml]`: the reference model by default.
    let config = match std::env::args().nth(1) {
        Some(p) => {
            lode_nn::TrainConfig::load(&p)
                .expect("training configuration")
                .model
        }
        None => LodeConfig::default(),
    };
    let model = Lode::new(config, &Device::Cpu).unwrap();
    for _ in 0..2 {
        let t = Instant::now();
        let out = model
            .unet()
            .forward(
                &lode_nn::SparseTensor::new(
                    batch.input.clone(),
                    candle_core::Tensor::ones((batch.input.len(), 1), candle_core::DType::F32, &Device::Cpu)
                        .unwrap(),
                )
                .unwrap(),
                Some(&batch.ground_truth),
                true,
            )
            .unwrap();
        println!(
            "U-Net forward: {:.3} s ({} completed voxels, {} embeddings)",
            t.elapsed().as_secs_f64(),
            out.completed.len(),
            out.embedding.len()
        );
        let t = Instant::now();
        let losses = model.losses(&batch, true).unwrap();
        println!(
            "losses (U-Net + sampling + MLP + grad): {:.3} s",
            t.elapsed().as_secs_f64()
        );
        let t = Instant::now();
        let grads = losses.total.backward().unwrap();
        println!(
            "backward: {:.3} s ({} tensors)",
            t.elapsed().as_secs_f64(),
            model
                .params()
                .vars()
                .iter()
                .filter(|(_, v)| grads.get(v.as_tensor()).is_some())
                .count()
        );
    }
}
