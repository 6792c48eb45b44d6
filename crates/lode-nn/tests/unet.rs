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

/// A partial ground truth: a cell is known when one of its fine voxels is valid, outside the
/// grid is known, against a brute-force scan of every cell.
#[test]
fn known_cells_match_brute_force() {
    use lode_nn::KnownCells;
    let dims = [20usize, 12, 6];
    let mut invalid = vec![true; dims.iter().product()];
    // A few valid voxels, one in a partial last cell (x = 19 at stride 8).
    for &(x, y, z) in &[(0usize, 0usize, 0usize), (5, 7, 3), (19, 11, 5), (9, 2, 1)] {
        invalid[(x * dims[1] + y) * dims[2] + z] = false;
    }
    let k = KnownCells::from_invalid(&invalid, dims, 8);
    for s in [1i32, 2, 4, 8] {
        for x in (0..24).step_by(s as usize) {
            for y in (0..16).step_by(s as usize) {
                for z in (0..8).step_by(s as usize) {
                    let inside = x < dims[0] as i32 && y < dims[1] as i32 && z < dims[2] as i32;
                    let mut expect = !inside;
                    for fx in x..(x + s).min(dims[0] as i32) {
                        for fy in y..(y + s).min(dims[1] as i32) {
                            for fz in z..(z + s).min(dims[2] as i32) {
                                let i = (fx as usize * dims[1] + fy as usize) * dims[2] + fz as usize;
                                expect |= inside && !invalid[i];
                            }
                        }
                    }
                    assert_eq!(k.known([x, y, z], s), expect, "cell {x},{y},{z} at stride {s}");
                }
            }
        }
    }
    assert!(k.known([-2, 0, 0], 2), "outside the grid is known (empty)");
}

/// The pruning BCE of a partial ground truth: unknown voxels count as zeros of the mean and
/// get no gradient; with every voxel known it is the reference's loss.
#[test]
fn prune_loss_skips_unknown_voxels() {
    use candle_core::Var;
    use lode_nn::{PruneOutput, bce_with_logits};
    let dev = Device::Cpu;
    let logits = Var::from_vec(vec![2.0f32, -1.0, 0.5, -3.0, 1.5], (5, 1), &dev).unwrap();
    let target = vec![true, false, false, true, true];
    let known = vec![true, true, false, false, true];
    let head = |known: Option<Vec<bool>>| PruneOutput {
        stride: 1,
        logits: logits.as_tensor().clone(),
        target: Some(target.clone()),
        known,
    };
    let y = Tensor::from_vec(
        target.iter().map(|&t| t as u8 as f32).collect::<Vec<_>>(),
        (5, 1),
        &dev,
    )
    .unwrap();
    let full = bce_with_logits(logits.as_tensor(), &y)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    let all = prune_loss(&[head(Some(vec![true; 5]))])
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!((all - full).abs() < 1e-6);
    let masked = prune_loss(&[head(Some(known.clone()))]).unwrap();
    // By hand: softplus(-l) for a positive target, softplus(l) for a negative one.
    let sp = |v: f32| (1.0 + v.exp()).ln();
    let terms = [sp(-2.0), sp(-1.0), sp(0.5), sp(3.0), sp(-1.5)];
    let expect: f32 = terms
        .iter()
        .zip(&known)
        .filter(|(_, k)| **k)
        .map(|(t, _)| t)
        .sum::<f32>()
        / 5.0;
    assert!((masked.to_scalar::<f32>().unwrap() - expect).abs() < 1e-5);
    let g = masked.backward().unwrap();
    let g = g
        .get(logits.as_tensor())
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    for (i, (&gi, &k)) in g.iter().zip(&known).enumerate() {
        assert_eq!(gi == 0.0, !k, "voxel {i}: gradient {gi}");
    }
}

/// `forward_known` records which voxels of every head are known, and with everything known it
/// is `forward`.
#[test]
fn forward_known_marks_the_heads() {
    let dev = Device::Cpu;
    let net = UNet::new(small_config(), &dev).unwrap();
    let (input, gt) = toy_frame(0);
    let input = Arc::new(input);
    let x = SparseTensor::new(
        input.clone(),
        Tensor::ones((input.len(), 1), candle_core::DType::F32, &dev).unwrap(),
    )
    .unwrap();
    let half = |c: [i32; 4], _s: i32| c[1] < 24;
    let out = net.forward_known(&x, Some(&gt), Some(&half), true).unwrap();
    let plain = net.forward(&x, Some(&gt), true).unwrap();
    for (p, q) in out.prune.iter().zip(&plain.prune) {
        let k = p.known.as_ref().expect("known recorded");
        assert_eq!(k.len(), p.target.as_ref().unwrap().len());
        assert!(
            k.iter().any(|&b| b) && k.iter().any(|&b| !b),
            "stride {}",
            p.stride
        );
        assert!(q.known.is_none());
    }
    let all = |_: [i32; 4], _: i32| true;
    let everything = net.forward_known(&x, Some(&gt), Some(&all), true).unwrap();
    let (a, b) = (
        prune_loss(&everything.prune).unwrap().to_scalar::<f32>().unwrap(),
        prune_loss(&plain.prune).unwrap().to_scalar::<f32>().unwrap(),
    );
    assert!((a - b).abs() < 1e-6, "{a} {b}");
}
