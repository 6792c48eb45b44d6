//! The discriminative model: parameter count, shapes, pruning with teacher forcing, and
//! gradients reaching every parameter.

use std::sync::Arc;

use candle_core::{Device, Tensor};
use lode_nn::{SparseTensor, UNet, UNetConfig, prune_loss};
use lode_sparse::CoordSet;

#[test]
fn reference_model_has_about_62_7_m_parameters() {
    let net = UNet::new(UNetConfig::default(), &Device::Cpu).unwrap();
    let n = net.params().count();
    assert!((62_000_000..63_400_000).contains(&n), "{n} parameters");
    let encoder: usize = net
        .params()
        .vars()
        .iter()
        .filter(|(name, _)| name.starts_with("enc."))
        .map(|(_, v)| v.elem_count())
        .sum();
    assert!((48_000_000..49_200_000).contains(&encoder), "encoder {encoder}");
    // Names are unique and the order is the construction order (deterministic).
    let names: Vec<&str> = net.params().vars().iter().map(|(n, _)| n.as_str()).collect();
    let mut sorted = names.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(sorted.len(), names.len());
    assert_eq!(names[0], "enc.0.conv.conv.weight");
}

fn small_config() -> UNetConfig {
    UNetConfig {
        channels: vec![4, 8, 8, 16],
        res_blocks: 1,
        prune: vec![true; 3],
        embedding_hidden: vec![8],
        embedding_dim: 16,
        ..UNetConfig::default()
    }
}

/// A slab of ground and a box, with the input a sparse subset of it (every 3rd voxel).
fn toy_frame(batch: i32) -> (CoordSet, CoordSet) {
    let mut gt = Vec::new();
    for x in 0..48 {
        for y in 0..48 {
            gt.push([batch, x, y, 2]);
            if (10..20).contains(&x) && (10..22).contains(&y) {
                for z in 3..9 {
                    gt.push([batch, x, y, z]);
                }
            }
        }
    }
    let input: Vec<_> = gt
        .iter()
        .copied()
        .enumerate()
        .filter(|(i, _)| i % 3 == 0)
        .map(|(_, c)| c)
        .collect();
    (
        CoordSet::from_unsorted(&input, 1).unwrap(),
        CoordSet::from_unsorted(&gt, 1).unwrap(),
    )
}

#[test]
fn forward_backward_with_teacher_forcing() {
    let net = UNet::new(small_config(), &Device::Cpu).unwrap();
    let (a_in, a_gt) = toy_frame(0);
    let (b_in, b_gt) = toy_frame(1);
    let merge = |a: &CoordSet, b: &CoordSet| {
        let mut v = a.coords();
        v.extend(b.coords());
        CoordSet::from_unsorted(&v, 1).unwrap()
    };
    let input = Arc::new(merge(&a_in, &b_in));
    let gt = merge(&a_gt, &b_gt);
    let x = SparseTensor::new(
        input.clone(),
        Tensor::ones((input.len(), 1), candle_core::DType::F32, &Device::Cpu).unwrap(),
    )
    .unwrap();
    let out = net.forward(&x, Some(&gt), true).unwrap();
    assert_eq!(out.prune.len(), 3);
    assert_eq!(
        out.prune.iter().map(|p| p.stride).collect::<Vec<_>>(),
        vec![4, 2, 1]
    );
    assert_eq!(out.embedding.stride(), 4);
    assert_eq!(out.embedding.channels(), 16);
    // Embedding rows are unit vectors.
    let norms = out
        .embedding
        .features
        .sqr()
        .unwrap()
        .sum(1)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert!(norms.iter().all(|n| (n - 1.0).abs() < 1e-4 || *n == 0.0));
    // Teacher forcing: at strides 4 and 2 every ground-truth cell survived the pruning, so
    // the next level's targets are all reachable; the stride-2 level contains every
    // ground-truth 2-cell.
    let s2 = &out.prune[1];
    let t = s2.target.as_ref().unwrap();
    let gt2 = gt.downsample(2).unwrap().0;
    assert_eq!(t.iter().filter(|&&b| b).count(), gt2.len());
    // The dense embedding grid has the reference's layout.
    let dense = net.dense_embedding(&out, 2, [48, 48, 16]).unwrap();
    assert_eq!(dense.dims(), &[2, 16, 12, 12, 4]);
    // One backward reaches every parameter of the encoder, decoder, heads and embedding head.
    let loss = (prune_loss(&out.prune).unwrap() * 100.0).unwrap();
    let emb_term = out.embedding.features.sum_all().unwrap();
    let total = (loss + emb_term).unwrap();
    let grads = total.backward().unwrap();
    for (name, v) in net.params().vars() {
        assert!(grads.get(v.as_tensor()).is_some(), "no gradient for {name}");
    }
    // Evaluation mode with no ground truth: only logits decide.
    let out = net.forward(&x, None, false).unwrap();
    assert!(out.prune.iter().all(|p| p.target.is_none()));
}
