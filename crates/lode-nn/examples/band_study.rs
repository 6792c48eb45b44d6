//! How wide the inference band must be: for a checkpoint and some voxel frames, the number of
//! band voxels per radius and how many thresholded voxels differ from the full grid.
//!
//! `cargo run --release -p lode-nn --example band_study -- CKPT|reference SEQ_DIR FRAME...`

use std::path::PathBuf;
use std::time::Instant;

use candle_core::Device;
use lode_data::VoxelFrame;
use lode_nn::{QueryRegion, REFERENCE_THRESHOLDS, input_coords, load_model};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 3 {
        return Err("usage: band_study CKPT SEQ_DIR FRAME...".into());
    }
    // `reference`: the reference sizes with their initial weights.
    let model = if args[0] == "reference" {
        lode_nn::Lode::new(lode_nn::LodeConfig::default(), &Device::Cpu)?
    } else {
        load_model(&args[0], &Device::Cpu)?
    };
    let dir = PathBuf::from(&args[1]);
    for f in &args[2..] {
        let f: u32 = f.parse()?;
        let frame = VoxelFrame::read(&dir, f)?;
        let t = Instant::now();
        let enc = model.encode(&input_coords(&frame)?)?;
        let t_enc = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let full = model.sdf_on_lattice(&enc, 1)?;
        let t_full = t.elapsed().as_secs_f64();
        println!(
            "frame {f}: kept {} voxels, encode {t_enc:.2} s, full grid {t_full:.2} s",
            enc.completed.len()
        );
        let t = Instant::now();
        model.background_field(1)?;
        let t_bg = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let sup = model.sdf_on_lattice_in(&enc, 1, QueryRegion::Support)?;
        let t_sup = t.elapsed().as_secs_f64();
        let max_diff = full
            .iter()
            .zip(&sup)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        let bitwise = full
            .iter()
            .zip(&sup)
            .filter(|(a, b)| a.to_bits() != b.to_bits())
            .count();
        let bg_occ = model
            .background_field(1)?
            .iter()
            .filter(|a| a.abs() < REFERENCE_THRESHOLDS[0])
            .count();
        let t = Instant::now();
        let enc2 = model.encode(&input_coords(&frame)?)?;
        let t_enc2 = t.elapsed().as_secs_f64();
        let t = Instant::now();
        model.sdf_on_lattice_in(&enc2, 1, QueryRegion::Support)?;
        println!(
            "  warm: encode {t_enc2:.2} s, support MLP {:.2} s, {} embeddings",
            t.elapsed().as_secs_f64(),
            enc2.embedding.coords.len()
        );
        println!(
            "  support: background {t_bg:.2} s (occupied at 0.015: {bg_occ}), support pass {t_sup:.2} s, max |diff| {max_diff:e}, {bitwise} values not bitwise equal"
        );
        for radius in 0..=4 {
            let t = Instant::now();
            let band = model.sdf_on_lattice_in(&enc, 1, QueryRegion::Band { radius })?;
            let t_band = t.elapsed().as_secs_f64();
            let n_band = model.band_voxels(&enc, radius).len();
            let diffs: Vec<usize> = REFERENCE_THRESHOLDS
                .iter()
                .map(|&th| {
                    full.iter()
                        .zip(&band)
                        .filter(|(a, b)| (a.abs() < th) != (b.abs() < th))
                        .count()
                })
                .collect();
            let occ = full.iter().filter(|a| a.abs() < REFERENCE_THRESHOLDS[0]).count();
            println!(
                "  radius {radius}: {n_band} band voxels ({:.1} %), {t_band:.2} s, occupied(0.015) {occ}, differing per threshold {diffs:?}",
                100.0 * n_band as f64 / full.len() as f64
            );
        }
    }
    Ok(())
}
