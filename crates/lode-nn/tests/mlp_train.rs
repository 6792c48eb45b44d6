//! Parameter count, optimiser utilities, and an overfit test of the MLP alone.

mod mlp_support;

use candle_core::{DType, Device, Result, Tensor, Var};
use lode_nn::{
    Adam, AdamConfig, InputGradMode, Mlp, MlpConfig, PositionalEncodingConfig, SdfLossWeights, StepLr,
    clip_grad_norm, global_grad_norm, sdf_losses,
};
use mlp_support::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn reference_mlp_has_about_0_28_m_parameters_in_a_fixed_order() -> Result<()> {
    let cfg = MlpConfig::default();
    assert_eq!(cfg.in_dim(), 319);
    let mlp = Mlp::new(cfg, 0, DType::F32, &Device::Cpu)?;
    // 319*256+256 + 3*(256*256+256) + 256+1
    assert_eq!(mlp.num_parameters(), 279_553);
    let names: Vec<String> = mlp.named_vars().into_iter().map(|(n, _)| n).collect();
    assert_eq!(names.len(), 10);
    assert_eq!(names[0], "mlp.l0.weight");
    assert_eq!(names[1], "mlp.l0.bias");
    assert_eq!(names[9], "mlp.l4.bias");
    let shapes: Vec<Vec<usize>> = mlp.vars().iter().map(|v| v.dims().to_vec()).collect();
    assert_eq!(shapes[0], vec![256, 319]);
    assert_eq!(shapes[8], vec![1, 256]);

    // Reference initialisation bounds, and determinism of the seed.
    let w0 = mlp.vars()[0].flatten_all()?.to_vec1::<f32>()?;
    assert!(w0.iter().all(|w| w.abs() <= 1.0 / 319.0));
    let w1 = mlp.vars()[2].flatten_all()?.to_vec1::<f32>()?;
    let bound = (6.0f32 / 256.0).sqrt() / 30.0;
    assert!(w1.iter().all(|w| w.abs() <= bound));
    assert!(w1.iter().any(|w| w.abs() > 0.9 * bound));
    let again = Mlp::new(MlpConfig::default(), 0, DType::F32, &Device::Cpu)?;
    assert_eq!(again.vars()[2].flatten_all()?.to_vec1::<f32>()?, w1);
    let other = Mlp::new(MlpConfig::default(), 1, DType::F32, &Device::Cpu)?;
    assert_ne!(other.vars()[2].flatten_all()?.to_vec1::<f32>()?, w1);
    Ok(())
}

#[test]
fn config_round_trips_through_json_with_defaults() {
    let cfg: MlpConfig = serde_json::from_str("{\"width\": 128}").unwrap();
    assert_eq!(cfg.width, 128);
    assert_eq!(cfg.omega, 30.0);
    assert_eq!(cfg.pe, PositionalEncodingConfig::default());
    let back: MlpConfig = serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
    assert_eq!(back, cfg);
}

#[test]
fn step_lr_clipping_and_adam() -> Result<()> {
    let s = StepLr::default();
    assert_eq!(s.lr_at(0), 1e-4);
    assert_eq!(s.lr_at(9), 1e-4);
    assert!((s.lr_at(10) - 0.9e-4).abs() < 1e-18);
    assert!((s.lr_at(25) - 0.81e-4).abs() < 1e-18);

    let dev = Device::Cpu;
    let a = Var::from_tensor(&Tensor::new(&[1.0f64, 2.0], &dev)?)?;
    let b = Var::from_tensor(&Tensor::new(&[[3.0f64]], &dev)?)?;
    // loss = 3 a0 + 4 a1 + 12 b: gradient (3, 4, 12), norm 13.
    let l = ((a.as_tensor() * &Tensor::new(&[3.0f64, 4.0], &dev)?)?.sum_all()?
        + (b.as_tensor() * 12.0)?.sum_all()?)?;
    let mut grads = l.backward()?;
    let vars = [a.clone(), b.clone()];
    assert!((global_grad_norm(&grads, &vars)? - 13.0).abs() < 1e-12);
    let before = clip_grad_norm(&mut grads, &vars, 1.0)?;
    assert!((before - 13.0).abs() < 1e-12);
    assert!((global_grad_norm(&grads, &vars)? - 1.0).abs() < 1e-6);
    // Below the threshold nothing changes.
    assert!((clip_grad_norm(&mut grads, &vars, 10.0)? - 1.0).abs() < 1e-6);

    // Adam's first step moves every parameter by lr against the sign of its gradient.
    let mut adam = Adam::new(
        vars.to_vec(),
        &AdamConfig {
            lr: 0.1,
            ..Default::default()
        },
    )?;
    adam.step(&grads)?;
    let a_new = a.to_vec1::<f64>()?;
    assert!((a_new[0] - 0.9).abs() < 1e-6 && (a_new[1] - 1.9).abs() < 1e-6);
    assert!((b.flatten_all()?.to_vec1::<f64>()?[0] - 2.9).abs() < 1e-6);
    adam.set_learning_rate(s.lr_at(10));
    assert_eq!(adam.learning_rate(), 0.9e-4);
    Ok(())
}

/// Adam over several steps of changing gradients is PyTorch's `torch.optim.Adam` (bias
/// corrected, eps outside the square root), computed here by hand in f64; a variable without
/// a gradient in a step is left alone with its moments, as PyTorch skips a `.grad` of None.
#[test]
fn adam_matches_pytorch_update_over_steps() -> Result<()> {
    let dev = Device::Cpu;
    let (lr, b1, b2, eps) = (0.01, 0.9, 0.999, 1e-8);
    let a = Var::from_tensor(&Tensor::new(&[1.0f64, -2.0, 0.5], &dev)?)?;
    let b = Var::from_tensor(&Tensor::new(&[4.0f64], &dev)?)?;
    let mut adam = Adam::new(
        vec![a.clone(), b.clone()],
        &AdamConfig {
            lr,
            beta1: b1,
            beta2: b2,
            eps,
        },
    )?;
    let (mut x, mut m, mut v) = ([1.0f64, -2.0, 0.5], [0.0f64; 3], [0.0f64; 3]);
    let mut b_steps = 0i32;
    let (mut xb, mut mb, mut vb) = (4.0f64, 0.0f64, 0.0f64);
    for t in 1..=6 {
        // loss = sum(c_t * a^2) (+ b^3 on odd steps): gradient 2 c_t a (and 3 b^2).
        let c = [0.5 * t as f64, -1.0, 3.0 / t as f64];
        let mut l = (a.as_tensor().sqr()? * &Tensor::new(&c, &dev)?)?.sum_all()?;
        if t % 2 == 1 {
            l = (l + b.as_tensor().powf(3.0)?.sum_all()?)?;
        }
        let grads = if t % 2 == 1 {
            l.backward()?
        } else {
            // b is not part of this loss: no gradient for it at all.
            let mut g = l.backward()?;
            g.remove(b.as_tensor());
            g
        };
        adam.step(&grads)?;
        let (c1, c2) = (1.0 - b1.powi(t), 1.0 - b2.powi(t));
        for k in 0..3 {
            let g = 2.0 * c[k] * x[k];
            m[k] = b1 * m[k] + (1.0 - b1) * g;
            v[k] = b2 * v[k] + (1.0 - b2) * g * g;
            x[k] -= lr * (m[k] / c1) / ((v[k] / c2).sqrt() + eps);
        }
        if t % 2 == 1 {
            // PyTorch counts steps per parameter (`state["step"]`): b's bias correction
            // uses the updates b has had, not the optimiser's steps.
            b_steps += 1;
            let (cb1, cb2) = (1.0 - b1.powi(b_steps), 1.0 - b2.powi(b_steps));
            let g = 3.0 * xb * xb;
            mb = b1 * mb + (1.0 - b1) * g;
            vb = b2 * vb + (1.0 - b2) * g * g;
            xb -= lr * (mb / cb1) / ((vb / cb2).sqrt() + eps);
        }
        let got = a.to_vec1::<f64>()?;
        for k in 0..3 {
            assert!(
                (got[k] - x[k]).abs() < 1e-12,
                "step {t}, a[{k}]: {} vs {}",
                got[k],
                x[k]
            );
        }
        let got_b = b.to_vec1::<f64>()?[0];
        assert!((got_b - xb).abs() < 1e-12, "step {t}, b: {got_b} vs {xb}");
    }
    assert_eq!((adam.steps(), b_steps), (6, 3));
    Ok(())
}

/// Points on a sphere of radius 0.5 (with outward normals) and uniform off-surface points.
fn sphere_batch(n_on: usize, n_off: usize, rng: &mut ChaCha8Rng) -> Result<Batch> {
    let dev = Device::Cpu;
    let mut x = Vec::with_capacity((n_on + n_off) * 3);
    let mut nrm = Vec::with_capacity((n_on + n_off) * 3);
    let mut on = Vec::with_capacity(n_on + n_off);
    for _ in 0..n_on {
        let d = uniform(rng, 3, -1.0, 1.0);
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-6);
        for k in 0..3 {
            x.push(0.5 * d[k] / len);
            nrm.push(d[k] / len);
        }
        on.push(1.0);
    }
    for _ in 0..n_off {
        x.extend(uniform(rng, 3, -1.0, 1.0));
        nrm.extend([0.0, 0.0, 0.0]);
    }
    on.resize(n_on + n_off, 0.0);
    let n = n_on + n_off;
    Ok(Batch {
        x: Tensor::from_vec(x, (n, 3), &dev)?.to_dtype(DType::F32)?,
        e: None,
        normals: Tensor::from_vec(nrm, (n, 3), &dev)?.to_dtype(DType::F32)?,
        on: Tensor::from_vec(on, n, &dev)?.to_dtype(DType::F32)?,
    })
}

#[test]
fn siren_alone_overfits_a_sphere() -> Result<()> {
    // A coordinate SIREN like the per-scene baseline (no embedding), reduced in size.
    let cfg = MlpConfig {
        embed_dim: 0,
        pe: PositionalEncodingConfig {
            levels: 0,
            include_input: true,
            ..Default::default()
        },
        width: 64,
        hidden_layers: 3,
        ..Default::default()
    };
    let mlp = Mlp::new(cfg, 5, DType::F32, &Device::Cpu)?;
    let mut adam = Adam::new(
        mlp.vars(),
        &AdamConfig {
            lr: 1e-3,
            ..Default::default()
        },
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let weights = SdfLossWeights::default();
    let vars = mlp.vars();
    let mut first = None;
    let mut last = 0.0;
    let b = sphere_batch(400, 400, &mut rng)?;
    for _ in 0..300 {
        let out = mlp.forward_with_input_grad(None, &b.x, InputGradMode::Reference)?;
        let losses = sdf_losses(&out.f, &out.grad_x, &b.normals, &b.on, &weights)?;
        let mut grads = losses.total.backward()?;
        clip_grad_norm(&mut grads, &vars, 1e3)?;
        adam.step(&grads)?;
        let v = losses.values()?;
        first.get_or_insert(v.total);
        last = v.total;
    }
    let first = first.unwrap();
    println!("sphere overfit: total loss {first:.3} -> {last:.4}");
    assert!(last * 10.0 <= first, "loss fell only from {first} to {last}");
    Ok(())
}
