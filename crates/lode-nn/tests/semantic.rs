//! Extension B's label head: the class-weighted cross-entropy against a hand computation and
//! central finite differences (f64), the reference's class weights from its counts, the label
//! loss's parameter gradients through the whole model, and geometry-only configurations
//! serialised as before (old checkpoints still load).

use candle_core::{Device, Tensor, Var};
use lode_data::TrainingSample;
use lode_nn::{
    Lode, LodeBatch, LodeConfig, MlpConfig, SemanticConfig, SemanticMode, UNetConfig,
    class_weights_from_counts, weighted_cross_entropy,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn weighted_cross_entropy_by_hand_and_finite_differences() {
    let (n, c) = (7, 4);
    let mut r = ChaCha8Rng::seed_from_u64(5);
    let logits: Vec<f64> = (0..n * c).map(|_| r.random_range(-2.0..2.0)).collect();
    let targets = [0u8, 3, 255, 1, 2, 3, 255];
    let w = [1.0f64, 2.5, 0.5, 4.0];
    let by_hand = |l: &[f64]| {
        let (mut num, mut den) = (0.0, 0.0);
        for i in 0..n {
            let t = targets[i];
            if t == 255 {
                continue;
            }
            let row = &l[i * c..(i + 1) * c];
            let m = row.iter().cloned().fold(f64::MIN, f64::max);
            let lse = m + row.iter().map(|v| (v - m).exp()).sum::<f64>().ln();
            num += w[t as usize] * (lse - row[t as usize]);
            den += w[t as usize];
        }
        num / den
    };
    let dev = Device::Cpu;
    let var = Var::from_tensor(&Tensor::from_vec(logits.clone(), (n, c), &dev).unwrap()).unwrap();
    let wt = Tensor::from_vec(w.to_vec(), c, &dev).unwrap();
    let loss = weighted_cross_entropy(var.as_tensor(), &targets, Some(&wt)).unwrap();
    let got = loss.to_scalar::<f64>().unwrap();
    assert!(
        (got - by_hand(&logits)).abs() < 1e-12,
        "{got} vs {}",
        by_hand(&logits)
    );
    let g = loss.backward().unwrap();
    let g = g
        .get(var.as_tensor())
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
    for i in 0..n * c {
        let eps = 1e-6;
        let mut p = logits.clone();
        p[i] += eps;
        let mut m = logits.clone();
        m[i] -= eps;
        let fd = (by_hand(&p) - by_hand(&m)) / (2.0 * eps);
        assert!((fd - g[i]).abs() < 1e-8, "logit {i}: {fd} vs {}", g[i]);
    }
    // Ignored rows get no gradient; no kept point: a zero loss.
    assert!(g[2 * c..3 * c].iter().all(|&v| v == 0.0));
    let none = weighted_cross_entropy(var.as_tensor(), &[255; 7], None).unwrap();
    assert_eq!(none.to_scalar::<f64>().unwrap(), 0.0);
    // A target outside the classes is an error, not a wrong loss.
    assert!(weighted_cross_entropy(var.as_tensor(), &[0, 4, 0, 0, 0, 0, 0], None).is_err());
}

#[test]
fn class_weights_reproduce_the_reference() {
    // The reference code's SemanticKITTI counts and weights (AIR-DISCOVER/LODE).
    let counts = [
        7632350044u64,
        15783539,
        125136,
        118809,
        646799,
        821951,
        262978,
        283696,
        204750,
        61688703,
        4502961,
        44883650,
        2269923,
        56840218,
        15719652,
        158442623,
        2061623,
        36970522,
        1151988,
        334146,
    ];
    let want = [
        1.0, 7.849, 39.363, 40.05, 22.767, 21.019, 30.731, 29.964, 33.405, 4.983, 11.923, 5.540, 14.981,
        5.121, 7.860, 3.639, 15.470, 5.910, 18.782, 28.373,
    ];
    let got = class_weights_from_counts(&counts);
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 5e-3, "{g} vs {w}");
    }
    // A class never seen takes the largest weight, not infinity.
    let w = class_weights_from_counts(&[100, 0, 1]);
    assert_eq!(w[1], w[2]);
    assert!(w.iter().all(|v| v.is_finite()));
}

fn config(semantic: bool) -> LodeConfig {
    LodeConfig {
        unet: UNetConfig {
            channels: vec![3, 4],
            res_blocks: 0,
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
        prune_weight: 0.0,
        grid_dims: [16, 16, 8],
        semantic: SemanticConfig {
            mode: if semantic {
                SemanticMode::B
            } else {
                SemanticMode::None
            },
            classes: 3,
            weight: 1.0,
            class_weights: vec![1.0, 2.0, 3.0],
            a: None,
        },
        ..LodeConfig::default()
    }
}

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
    let on_surface: Vec<bool> = (0..n).map(|i| i < 30).collect();
    TrainingSample {
        input,
        ground_truth: gt,
        points,
        normals: (0..n)
            .map(|i| if i < 30 { [0.0, 0.0, 1.0] } else { [0.0; 3] })
            .collect(),
        labels: (0..n)
            .map(|i| if i < 30 { [40u16, 50][i % 2] } else { 0 })
            .collect(),
        label_invalid: (0..n).map(|i| i == 7).collect(),
        label_points: Vec::new(),
        label_point_labels: Vec::new(),
        label_point_invalid: Vec::new(),
        on_surface,
        volume_labels: Vec::new(),
        volume_invalid: Vec::new(),
        partial: false,
    }
}

/// A three-class map: raw 40 -> 1, raw 50 -> 2.
fn three_class_map() -> lode_data::LabelMap {
    lode_data::LabelMap::from_toml(
        std::path::Path::new("three.toml"),
        "name = \"three\"\nclasses = [\"empty\", \"road\", \"building\"]\n[labels]\n0 = \"unlabeled\"\n40 = \"road\"\n50 = \"building\"\n[learning_map]\n0 = 0\n40 = 1\n50 = 2\n",
    )
    .unwrap()
}

fn batch() -> LodeBatch {
    let mut b = LodeBatch::from_samples(&[sample()]).unwrap();
    let map = three_class_map();
    b.set_classes(&map.completion_lut()).unwrap();
    b
}

#[test]
fn label_loss_gradients_through_the_model() {
    let m = Lode::new(config(true), &Device::Cpu).unwrap();
    let b = batch();
    let classes = b.classes.as_ref().unwrap();
    assert_eq!(classes[0], 1);
    assert_eq!(classes[1], 2);
    assert_eq!(classes[7], 255, "invalid voxel ignored");
    assert_eq!(classes[40], 0, "off-surface: empty");
    let loss = || {
        m.losses(&b, true)
            .unwrap()
            .label
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    };
    let l = m.losses(&b, true).unwrap();
    let ce = l.label.clone().unwrap();
    let grads = ce.backward().unwrap();
    let mut checked = 0;
    let mut r = ChaCha8Rng::seed_from_u64(2);
    for (name, var) in m.params().vars() {
        let wanted = name.starts_with("label.") || (name.contains("conv") && name.ends_with("weight"));
        if !wanted {
            continue;
        }
        let g = grads
            .get(var.as_tensor())
            .unwrap_or_else(|| panic!("no gradient for {name}"))
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let base = var.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let scale = g.iter().fold(1e-2f32, |a, v| a.max(v.abs()));
        for _ in 0..2 {
            let i = r.random_range(0..base.len());
            let set = |d: f32| {
                let mut v = base.clone();
                v[i] += d;
                var.set(&Tensor::from_vec(v, var.shape(), &Device::Cpu).unwrap())
                    .unwrap();
            };
            let eps = 1e-2f32;
            set(eps);
            let lp = loss();
            set(-eps);
            let lm = loss();
            set(0.0);
            let fd = (lp - lm) / (2.0 * eps);
            assert!(
                (fd - g[i]).abs() <= 0.05 * scale + 0.02 * fd.abs(),
                "{name}[{i}]: finite difference {fd} vs backward {}",
                g[i]
            );
            checked += 1;
        }
    }
    assert!(checked >= 8, "{checked}");
    // The total carries weight x label.
    let no_label = (&l.total - &ce).unwrap().to_scalar::<f32>().unwrap();
    let sdf = (&l.sdf.total + (&l.prune * 0.0).unwrap())
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!((no_label - sdf).abs() < 1e-5);
    // Inference: one class per point, in range.
    let enc = m.encode(&b.input).unwrap();
    let c = m.classes(&enc, &b.points, &b.batch, 16).unwrap().unwrap();
    assert_eq!(c.len(), b.points.len());
    assert!(c.iter().all(|&k| k < 3));
}

/// The batch with its last `m` points moved to the label head's extra points.
fn batch_with_label_points(m: usize) -> LodeBatch {
    let full = batch();
    let n = full.points.len() - m;
    let mut b = full.clone();
    b.points.truncate(n);
    b.batch.truncate(n);
    b.normals.truncate(n);
    b.on_surface.truncate(n);
    b.labels.truncate(n);
    b.label_invalid.truncate(n);
    b.label_points = full.points[n..].to_vec();
    b.label_batch = full.batch[n..].to_vec();
    b.label_point_labels = full.labels[n..].to_vec();
    b.label_point_invalid = full.label_invalid[n..].to_vec();
    let map = three_class_map();
    b.set_classes(&map.completion_lut()).unwrap();
    b
}

#[test]
fn extra_label_points_train_the_label_head_as_shared_points_would() {
    let m = Lode::new(config(true), &Device::Cpu).unwrap();
    let shared = batch();
    // Points 25..60 (on- and off-surface ones) become the label head's own points.
    let extra = batch_with_label_points(35);
    assert_eq!(extra.points.len(), 25);
    assert_eq!(extra.label_points.len(), 35);
    assert_eq!(
        extra.classes, shared.classes,
        "the points' targets, then the extra points'"
    );
    let a = m.losses(&shared, true).unwrap();
    let b = m.losses(&extra, true).unwrap();
    // The same inputs in the same order: the same cross-entropy.
    let ce = |l: &lode_nn::LodeLosses| l.label.as_ref().unwrap().to_scalar::<f32>().unwrap();
    assert!(
        (ce(&a) - ce(&b)).abs() <= 1e-6 * ce(&a).abs(),
        "{} vs {}",
        ce(&a),
        ce(&b)
    );
    // The SDF head sees only the shared points.
    let sdf = |l: &lode_nn::LodeLosses| l.sdf.total.to_scalar::<f32>().unwrap();
    assert!((sdf(&a) - sdf(&b)).abs() > 1e-3 * sdf(&a).abs());
    // And the same gradients of the cross-entropy, into the head and through the embeddings.
    let ga = a.label.as_ref().unwrap().backward().unwrap();
    let gb = b.label.as_ref().unwrap().backward().unwrap();
    let mut compared = 0;
    for (name, var) in m.params().vars() {
        let (Some(x), Some(y)) = (ga.get(var.as_tensor()), gb.get(var.as_tensor())) else {
            assert!(
                ga.get(var.as_tensor()).is_none() && gb.get(var.as_tensor()).is_none(),
                "{name}: a gradient in one batch only"
            );
            continue;
        };
        let x = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let y = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let scale = x.iter().fold(1e-6f32, |s, v| s.max(v.abs()));
        for (u, v) in x.iter().zip(&y) {
            assert!((u - v).abs() <= 1e-4 * scale, "{name}: {u} vs {v}");
        }
        compared += 1;
    }
    assert!(compared >= 8, "{compared}");
    // Mismatched extra-point arrays are refused when batched.
    let mut s = lode_data::TrainingSample {
        label_points: vec![[0.0; 3]; 2],
        label_point_labels: vec![40],
        ..sample()
    };
    assert!(LodeBatch::from_samples(std::slice::from_ref(&s)).is_err());
    s.label_point_labels.push(50);
    s.label_point_invalid = vec![false; 2];
    assert!(LodeBatch::from_samples(&[s]).is_ok());
}

#[test]
fn geometry_only_configuration_is_serialised_as_before() {
    let m = Lode::new(config(false), &Device::Cpu).unwrap();
    assert!(!m.config_json().contains("semantic"));
    assert!(m.label_head().is_none());
    let s = Lode::new(config(true), &Device::Cpu).unwrap();
    assert!(s.config_json().contains("\"semantic\""));
    assert!(s.params().vars().iter().any(|(n, _)| n == "label.l2.weight"));
    let shape = s
        .params()
        .vars()
        .iter()
        .find(|(n, _)| n == "label.l2.weight")
        .unwrap()
        .1
        .dims()
        .to_vec();
    assert_eq!(shape, vec![3, 16]);
    // A semantic batch without class targets is an error.
    let mut b = batch();
    b.classes = None;
    assert!(s.losses(&b, true).is_err());
    // Wrong class weights: refused.
    let mut bad = config(true);
    bad.semantic.class_weights = vec![1.0];
    assert!(Lode::new(bad, &Device::Cpu).is_err());
}

/// Label biases (`lode calibrate`): kept in the checkpoint's metadata, loaded with the model,
/// and applied before the argmax (the classes are the biased argmax of the logits); a bias
/// list that does not fit the model is an error naming the file, and a geometry model takes
/// none.
#[test]
fn label_biases_load_from_the_checkpoint_and_move_the_argmax() {
    let d = tempfile::tempdir().unwrap();
    let m = Lode::new(config(true), &Device::Cpu).unwrap();
    let b = batch();
    let enc = m.encode(&b.input).unwrap();
    let logits = m.label_logits(&enc, &b.points, &b.batch, 16).unwrap().unwrap();
    assert_eq!(logits.len(), 3 * b.points.len());
    let plain = m.classes(&enc, &b.points, &b.batch, 16).unwrap().unwrap();
    let zero = [0.0f32; 3];
    let by_hand: Vec<u8> = logits
        .chunks(3)
        .map(|r| lode_nn::biased_argmax(r, &zero))
        .collect();
    assert_eq!(plain, by_hand);

    // A bias that makes class 2 win everywhere.
    let save = |name: &str, bias: &str| {
        let p = d.path().join(name);
        lode_nn::save_checkpoint(&p, m.params(), &m.config_json(), &[("label_bias", bias.into())]).unwrap();
        p
    };
    let p = save("biased.safetensors", "0,0,100");
    let loaded = lode_nn::load_model(&p, &Device::Cpu).unwrap();
    assert_eq!(loaded.label_bias(), Some(&[0.0, 0.0, 100.0][..]));
    let enc = loaded.encode(&b.input).unwrap();
    let c = loaded.classes(&enc, &b.points, &b.batch, 16).unwrap().unwrap();
    assert!(c.iter().all(|&k| k == 2), "{c:?}");
    // A milder bias: exactly the biased argmax of the same logits.
    let p = save("mild.safetensors", "0,0.05,-0.05");
    let loaded = lode_nn::load_model(&p, &Device::Cpu).unwrap();
    let c = loaded.classes(&enc, &b.points, &b.batch, 16).unwrap().unwrap();
    let bias = [0.0, 0.05, -0.05];
    let by_hand: Vec<u8> = logits
        .chunks(3)
        .map(|r| lode_nn::biased_argmax(r, &bias))
        .collect();
    assert_eq!(c, by_hand);

    // Two biases for three classes, and a word: errors naming the file.
    for (name, bias, what) in [
        ("short.safetensors", "0,1", "2 label biases for 3 classes"),
        ("word.safetensors", "0,x,1", "\"x\""),
    ] {
        let p = save(name, bias);
        let e = lode_nn::load_model(&p, &Device::Cpu).unwrap_err().to_string();
        assert!(e.contains(name) && e.contains(what), "{e}");
    }
    // A geometry model has no label head to bias.
    let mut g = Lode::new(config(false), &Device::Cpu).unwrap();
    let e = g.set_label_bias(Some(vec![0.0; 3])).unwrap_err().to_string();
    assert!(e.contains("label head"), "{e}");
}

/// Per-class v_th scales (`lode calibrate`): loaded from the checkpoint's metadata, and a
/// voxel of class `c` is kept exactly where `abs(f) < s_c v_th`, at every threshold of an
/// evaluation's sweep; scales out of (0, 1] are errors naming the file.
#[test]
fn label_scales_load_from_the_checkpoint_and_tighten_v_th_per_class() {
    let d = tempfile::tempdir().unwrap();
    let m = Lode::new(config(true), &Device::Cpu).unwrap();
    let save = |name: &str, scale: &str| {
        let p = d.path().join(name);
        lode_nn::save_checkpoint(&p, m.params(), &m.config_json(), &[("label_scale", scale.into())]).unwrap();
        p
    };
    let loaded = lode_nn::load_model(save("scaled.safetensors", "1,0.5,0.25"), &Device::Cpu).unwrap();
    let scale = [1.0f32, 0.5, 0.25];
    assert_eq!(loaded.label_scale(), Some(&scale[..]));
    assert_eq!(loaded.label_bias(), None);
    // Fields of both signs, every class, against the rule by hand.
    let sdf: Vec<f32> = (0..600).map(|k| (k as f32 - 300.0) * 1e-4).collect();
    let classes: Vec<u8> = (0..600).map(|k| (k % 3) as u8).collect();
    let mut scaled = sdf.clone();
    loaded.apply_label_scale(&mut scaled, &classes);
    for th in [0.004f32, 0.01, 0.015, 0.03] {
        for k in 0..600 {
            let by_hand = sdf[k].abs() < scale[classes[k] as usize] * th;
            assert_eq!(
                scaled[k].abs() < th,
                by_hand,
                "v_th {th}, f {}, class {}",
                sdf[k],
                classes[k]
            );
            assert_eq!(scaled[k].signum(), sdf[k].signum());
        }
    }
    // Without scales: the field as it was.
    let mut same = sdf.clone();
    m.apply_label_scale(&mut same, &classes);
    assert_eq!(same, sdf);
    for (name, scale, what) in [
        ("zero.safetensors", "1,0,1", "not in (0, 1]"),
        ("large.safetensors", "1,2,1", "not in (0, 1]"),
        ("empty-class.safetensors", "0.5,1,1", "class 0"),
        ("short.safetensors", "1,1", "2 label scales for 3 classes"),
    ] {
        let e = lode_nn::load_model(save(name, scale), &Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(e.contains(name) && e.contains(what), "{e}");
    }
    let mut g = Lode::new(config(false), &Device::Cpu).unwrap();
    let e = g.set_label_scale(Some(vec![1.0; 3])).unwrap_err().to_string();
    assert!(e.contains("label head"), "{e}");
}
