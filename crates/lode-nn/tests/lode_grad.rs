//! The second-order path of the whole model: the gradient, with respect to encoder and MLP
//! parameters, of a loss that contains grad_x f (eikonal and normal terms), against central
//! finite differences, in both gradient modes. f32 throughout (the sparse kernels are f32),
//! so differences use a step of 1e-2 on a smooth loss and a loose tolerance; a wrong
//! parameter gradient (candle's detached double backward) is off by O(1), far outside it.

use candle_core::{Device, Tensor, Var};
use lode_data::TrainingSample;
use lode_nn::{InputGradMode, Lode, LodeBatch, LodeConfig, MlpConfig, SdfLossWeights, UNetConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn sample() -> TrainingSample {
    let mut r = ChaCha8Rng::seed_from_u64(3);
    let mut input = Vec::new();
    let mut gt = Vec::new();
    for x in 0..12 {
        for y in 0..12 {
            gt.push([x, y, 3]);
            if (x + y) % 3 == 0 {
                input.push([x, y, 3]);
            }
        }
    }
    // A 16 x 16 x 8 grid: normalised = (i + 0.5) / 8 - 1.
    let n = 60;
    let points = (0..n)
        .map(|_| {
            [
                r.random_range(-1.0f32..0.4),
                r.random_range(-1.0f32..0.4),
                r.random_range(-1.0f32..-0.05),
            ]
        })
        .collect();
    let normals = (0..n)
        .map(|i| if i < 30 { [0.0, 0.0, 1.0] } else { [0.0; 3] })
        .collect();
    let on_surface = (0..n).map(|i| i < 30).collect();
    TrainingSample {
        input,
        ground_truth: gt,
        points,
        normals,
        on_surface,
        labels: Vec::new(),
        label_invalid: Vec::new(),
        label_points: Vec::new(),
        label_point_labels: Vec::new(),
        label_point_invalid: Vec::new(),
        volume_labels: Vec::new(),
        volume_invalid: Vec::new(),
        partial: false,
    }
}

fn model(mode: InputGradMode) -> Lode {
    let cfg = LodeConfig {
        unet: UNetConfig {
            channels: vec![3, 4],
            res_blocks: 0,
            // No pruning head: the kept voxel set cannot flip under a perturbation.
            prune: vec![false],
            embedding_hidden: vec![],
            embedding_dim: 4,
            embedding_scale: 4,
            ..UNetConfig::default()
        },
        mlp: MlpConfig {
            embed_dim: 4,
            width: 16,
            hidden_layers: 2,
            omega: 3.0,
            ..MlpConfig::default()
        },
        grad_mode: mode,
        // Only the terms with grad_x f, plus a small sdf term.
        losses: SdfLossWeights {
            sdf: 1.0,
            inter: 0.0,
            normal: 1.0,
            eikonal: 1.0,
            inter_alpha: 100.0,
        },
        prune_weight: 0.0,
        grid_dims: [16, 16, 8],
        ..LodeConfig::default()
    };
    Lode::new(cfg, &Device::Cpu).unwrap()
}

fn check(mode: InputGradMode) {
    let m = model(mode);
    let batch = LodeBatch::from_samples(&[sample()]).unwrap();
    // No pruning head means no pruning loss; the losses call needs a ground truth anyway.
    let loss = || {
        m.losses(&batch, true)
            .unwrap()
            .sdf
            .total
            .to_scalar::<f32>()
            .unwrap()
    };
    let l = m.losses(&batch, true).unwrap();
    let grads = l.sdf.total.backward().unwrap();
    let mut r = ChaCha8Rng::seed_from_u64(11);
    let mut checked = 0;
    for (name, var) in m.params().vars() {
        let is_encoder = name.starts_with("enc.") || name.starts_with("dec.") || name.starts_with("se.");
        let wanted =
            name.contains("mlp") || (is_encoder && name.ends_with("weight") && name.contains("conv"));
        if !wanted {
            continue;
        }
        let g = grads
            .get(var.as_tensor())
            .unwrap_or_else(|| panic!("no gradient for {name}"));
        let g = g.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let base = var.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let scale = g.iter().fold(1e-2f32, |a, v| a.max(v.abs()));
        for _ in 0..3 {
            let i = r.random_range(0..base.len());
            let set = |v: &Var, d: f32| {
                let mut b = base.clone();
                b[i] += d;
                v.set(&Tensor::from_vec(b, v.shape(), &Device::Cpu).unwrap())
                    .unwrap();
            };
            let eps = 1e-2f32;
            set(var, eps);
            let lp = loss();
            set(var, -eps);
            let lm = loss();
            set(var, 0.0);
            let fd = (lp - lm) / (2.0 * eps);
            assert!(
                (fd - g[i]).abs() <= 0.05 * scale + 0.02 * fd.abs(),
                "{mode:?} {name}[{i}]: finite difference {fd} vs backward {} (scale {scale})",
                g[i]
            );
            checked += 1;
        }
    }
    assert!(checked >= 12, "{checked} entries checked");
}

#[test]
fn encoder_and_mlp_gradients_of_eikonal_losses_reference_mode() {
    check(InputGradMode::Reference);
}

#[test]
fn encoder_and_mlp_gradients_of_eikonal_losses_exact_mode() {
    check(InputGradMode::Exact);
}

#[test]
fn exact_mode_differs_from_reference_mode() {
    // The exact gradient includes de/dx; on a trilinear field it changes the loss.
    let batch = LodeBatch::from_samples(&[sample()]).unwrap();
    let a = model(InputGradMode::Reference)
        .losses(&batch, true)
        .unwrap()
        .sdf
        .eikonal
        .to_scalar::<f32>()
        .unwrap();
    let b = model(InputGradMode::Exact)
        .losses(&batch, true)
        .unwrap()
        .sdf
        .eikonal
        .to_scalar::<f32>()
        .unwrap();
    assert!((a - b).abs() > 1e-4, "{a} vs {b}");
}

/// `Lode::step_gradients` (what `lode train` runs: the fused SDF step for the MLP, the graph
/// for the encoder through dL/de) against one `backward()` of the full graph: the same loss
/// value and the same gradient for every parameter, encoder and MLP, to rounding.
#[test]
fn the_training_step_gradients_equal_the_graph() {
    let mut cfg = model(InputGradMode::Reference).config().clone();
    // The reference's weights, the inter term included, and a pruning loss.
    cfg.losses = SdfLossWeights::default();
    cfg.unet.prune = vec![true];
    cfg.prune_weight = 100.0;
    let m = Lode::new(cfg, &Device::Cpu).unwrap();
    let batch = LodeBatch::from_samples(&[sample()]).unwrap();
    let graph = m.losses(&batch, true).unwrap();
    let graph_grads = graph.total.backward().unwrap();
    let (fused, fused_grads) = m.step_gradients(&batch, lode_nn::TrainStage::Full).unwrap();
    let value = |t: &Tensor| t.to_scalar::<f32>().unwrap();
    let (a, b) = (value(&fused.total), value(&graph.total));
    assert!((a - b).abs() <= 1e-4 * b.abs(), "total: fused {a}, graph {b}");
    let (a, b) = (value(&fused.sdf.total), value(&graph.sdf.total));
    assert!((a - b).abs() <= 1e-4 * b.abs(), "sdf total: fused {a}, graph {b}");
    let mut mlp = 0;
    for (name, var) in m.params().vars() {
        let (Some(f), Some(g)) = (fused_grads.get(var.as_tensor()), graph_grads.get(var.as_tensor())) else {
            assert!(
                fused_grads.get(var.as_tensor()).is_none() && graph_grads.get(var.as_tensor()).is_none(),
                "{name}: a gradient from one path only"
            );
            continue;
        };
        let max = |t: &Tensor| {
            t.abs()
                .unwrap()
                .flatten_all()
                .unwrap()
                .max(0)
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        };
        let diff = max(&(f - g).unwrap());
        let scale = max(g).max(1e-6);
        assert!(
            diff <= 1e-3 * scale,
            "{name}: max difference {diff} against max {scale}"
        );
        mlp += name.contains("mlp") as usize;
    }
    assert!(mlp > 0, "the MLP's gradients were compared");
}
