//! Times the parts of extension A's dense decoder on the full 256 x 256 x 32 grid at the
//! widths of `configs/cpu-small-a.toml` (a profile for docs/RESULTS.md):
//! `cargo run --release -p lode-nn --example ssc_step_profile`.

use std::sync::Arc;
use std::time::Instant;

use candle_core::{Device, Tensor, Var};
use lode_nn::{
    ExtAConfig, Params, SparseTensor, SscDecoder, full_set, pixel_shuffle_3d, weighted_cross_entropy,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn main() -> candle_core::Result<()> {
    let dev = Device::Cpu;
    let cfg = ExtAConfig {
        seg_channels: vec![8, 16, 32, 32, 64],
        seg_res_blocks: 1,
        ssc_stem: 4,
        ssc_width: 8,
        ssc_res_blocks: 1,
        dilations: vec![1, 2, 4, 8],
        ssc_head: 16,
        ..ExtAConfig::default()
    };
    let (classes, dims) = (20, [256usize, 256, 32]);
    let mut p = Params::new();
    let dec = SscDecoder::new(
        &cfg,
        classes,
        dims,
        &mut p,
        &mut ChaCha8Rng::seed_from_u64(0),
        &dev,
    )?;
    // 2 % of the voxels as the input (a scan's share).
    let all = full_set(1, dims)?;
    let input: Vec<[i32; 4]> = all
        .iter()
        .enumerate()
        .filter(|(i, _)| i % 50 == 0)
        .map(|(_, c)| c)
        .collect();
    let set =
        Arc::new(lode_sparse::CoordSet::new(&input, 1).map_err(|e| candle_core::Error::Msg(e.to_string()))?);
    let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (set.len(), classes), &dev)?)?;
    let n: usize = dims.iter().product();
    let targets: Vec<u8> = (0..n)
        .map(|i| if i % 7 == 0 { (i % 20) as u8 } else { 0 })
        .collect();
    for rep in 0..2 {
        let t = Instant::now();
        let s = SparseTensor::new(set.clone(), x.as_tensor().clone())?;
        let logits = dec.forward(&s, 1, true)?;
        let t_fwd = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let ce = weighted_cross_entropy(&logits, &targets, None)?;
        let t_ce = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let _g = ce.backward()?;
        let t_bwd = t.elapsed().as_secs_f64();
        // The pixel shuffle alone.
        let up = Tensor::randn(0f32, 1.0, (n / 8, 8 * classes), &dev)?;
        let t = Instant::now();
        let _ = pixel_shuffle_3d(&up, 1, [128, 128, 16], classes)?;
        let t_ps = t.elapsed().as_secs_f64();
        println!(
            "rep {rep}: decoder forward {t_fwd:.2} s (first call builds the maps), cross-entropy {t_ce:.2} s, backward {t_bwd:.2} s, pixel shuffle alone {t_ps:.2} s"
        );
    }
    Ok(())
}
