//! Finite-difference tests (f64) of the positional encoding, of grad_x f in both modes, and of
//! the parameter gradients of losses that contain grad_x f, for both kernels.

mod mlp_support;

use candle_core::{DType, Device, Result, Tensor};
use lode_nn::{
    InputGradMode, Mlp, MlpActivation, MlpKernel, PeConvention, PositionalEncoding, PositionalEncodingConfig,
};
use mlp_support::*;

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max)
}

fn rows(t: &Tensor) -> Vec<f64> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

/// x with coordinate `j` of every point shifted by `h`.
fn shift(x: &Tensor, j: usize, h: f64) -> Result<Tensor> {
    let n = x.dim(0)?;
    let mut d = vec![0f64; n * 3];
    for i in 0..n {
        d[i * 3 + j] = h;
    }
    x.add(&Tensor::from_vec(d, (n, 3), &Device::Cpu)?)
}

#[test]
fn positional_encoding_layout_and_jacobian() -> Result<()> {
    for (include_input, convention) in [(true, PeConvention::NoPi), (false, PeConvention::Pi)] {
        let pe = PositionalEncoding::new(PositionalEncodingConfig {
            levels: 4,
            include_input,
            convention,
        });
        let b = batch(7, 0, 1, DType::F64)?;
        let enc = pe.encode(&b.x)?;
        let o = if include_input { 3 } else { 0 };
        assert_eq!(enc.dims(), &[7, o + 24]);
        // Layout: column o + 6k + 2j + s.
        let xs = b.x.to_vec2::<f64>()?;
        let es = enc.to_vec2::<f64>()?;
        let w = if convention == PeConvention::Pi {
            std::f64::consts::PI
        } else {
            1.0
        };
        for (x, e) in xs.iter().zip(&es) {
            for k in 0..4 {
                for j in 0..3 {
                    let a = w * 2f64.powi(k) * x[j];
                    assert!((e[o + 6 * k as usize + 2 * j] - a.sin()).abs() < 1e-14);
                    assert!((e[o + 6 * k as usize + 2 * j + 1] - a.cos()).abs() < 1e-14);
                }
            }
            if include_input {
                assert_eq!(&e[..3], &x[..]);
            }
        }
        // Jacobian against central differences.
        let jac = pe.jacobian(&b.x)?; // (N, D, 3)
        let h = 1e-6;
        let mut worst = 0f64;
        for j in 0..3 {
            let fd = ((pe.encode(&shift(&b.x, j, h)?)? - pe.encode(&shift(&b.x, j, -h)?)?)? / (2.0 * h))?;
            let an = jac.narrow(2, j, 1)?.squeeze(2)?;
            worst = worst.max(max_abs_diff(&rows(&fd), &rows(&an)));
        }
        println!("PE jacobian max abs error {worst:.2e}");
        assert!(worst < 1e-7, "PE jacobian error {worst}");
        // vjp = cotangent contracted with the Jacobian.
        let cot = batch(7, o + 24, 2, DType::F64)?.e.unwrap();
        let vjp = pe.vjp(&b.x, &cot)?;
        let want = cot.unsqueeze(2)?.broadcast_mul(&jac)?.sum(1)?;
        assert!(max_abs_diff(&rows(&vjp), &rows(&want)) < 1e-12);
    }
    Ok(())
}

#[test]
fn input_gradient_matches_finite_differences() -> Result<()> {
    let h = 1e-6;
    for activation in [MlpActivation::Sine, MlpActivation::Relu] {
        for kernel in kernels() {
            let d_e = 4;
            let mlp =
                Mlp::new(small_config(activation, d_e), 3, DType::F64, &Device::Cpu)?.with_kernel(kernel);
            let b = batch(16, d_e, 4, DType::F64)?;
            let emb = Embedding::new(d_e, 5)?;

            // Reference mode: e held fixed.
            let out = mlp.forward_with_input_grad(b.e.as_ref(), &b.x, InputGradMode::Reference)?;
            assert_eq!(out.f.dims(), &[16, 1]);
            assert_eq!(out.grad_x.dims(), &[16, 3]);
            assert!(out.df_de.is_none());
            let f_at = |x: &Tensor, e: Option<&Tensor>| mlp.forward(&mlp.input(e, x).unwrap()).unwrap();
            let f0 = f_at(&b.x, b.e.as_ref());
            assert!(max_abs_diff(&rows(&f0), &rows(&out.f)) < 1e-12);
            let mut worst_ref = 0f64;
            let mut worst_exact = 0f64;
            let exact = mlp.forward_with_input_grad(Some(&emb.eval(&b.x)?), &b.x, InputGradMode::Exact)?;
            let g_exact = exact.exact_grad_x(&emb.jacobian(&b.x)?)?;
            for j in 0..3 {
                let (xp, xm) = (shift(&b.x, j, h)?, shift(&b.x, j, -h)?);
                let fd = ((f_at(&xp, b.e.as_ref()) - f_at(&xm, b.e.as_ref()))? / (2.0 * h))?;
                let an = out.grad_x.narrow(1, j, 1)?;
                worst_ref = worst_ref.max(max_abs_diff(&rows(&fd), &rows(&an)));
                // Exact mode: e = e(x) moves with x.
                let fd =
                    ((f_at(&xp, Some(&emb.eval(&xp)?)) - f_at(&xm, Some(&emb.eval(&xm)?)))? / (2.0 * h))?;
                let an = g_exact.narrow(1, j, 1)?;
                worst_exact = worst_exact.max(max_abs_diff(&rows(&fd), &rows(&an)));
            }
            let scale = rows(&g_exact).iter().fold(0f64, |m, v| m.max(v.abs()));
            println!(
                "{activation:?} {kernel:?}: grad_x max abs error reference {worst_ref:.2e}, exact {worst_exact:.2e} (max |g| {scale:.2})"
            );
            assert!(worst_ref < 1e-6 * scale.max(1.0), "reference {worst_ref}");
            assert!(worst_exact < 1e-6 * scale.max(1.0), "exact {worst_exact}");
        }
    }
    Ok(())
}

/// The key test: one backward() of a loss that contains grad_x f gives the parameter gradients
/// that central finite differences give, in both modes and for both kernels.
#[test]
fn parameter_gradients_of_gradient_losses_match_finite_differences() -> Result<()> {
    let h = 1e-6;
    for activation in [MlpActivation::Sine, MlpActivation::Relu] {
        for kernel in kernels() {
            if activation == MlpActivation::Relu && kernel == MlpKernel::Fused {
                continue; // the ReLU variant has one implementation
            }
            for mode in [InputGradMode::Reference, InputGradMode::Exact] {
                let d_e = 4;
                let mlp =
                    Mlp::new(small_config(activation, d_e), 7, DType::F64, &Device::Cpu)?.with_kernel(kernel);
                let b = batch(12, d_e, 8, DType::F64)?;
                let emb = Embedding::new(d_e, 9)?;
                let emb = (mode == InputGradMode::Exact).then_some(&emb);
                let grads = loss(&mlp, &b, mode, emb)?.backward()?;
                let mut worst_rel = 0f64;
                for (k, (name, var)) in mlp.named_vars().into_iter().enumerate() {
                    let g = grads
                        .get(var.as_tensor())
                        .expect("every parameter has a gradient");
                    let g = rows(g);
                    let idx = probe_indices(g.len(), 6, k as u64);
                    let fd = fd_var(&var, &idx, h, || scalar(&loss(&mlp, &b, mode, emb).unwrap()));
                    let an: Vec<f64> = idx.iter().map(|&i| g[i]).collect();
                    let scale = an.iter().chain(&fd).fold(1e-3f64, |m, v| m.max(v.abs()));
                    let rel = max_abs_diff(&an, &fd) / scale;
                    worst_rel = worst_rel.max(rel);
                    assert!(
                        rel < 1e-5,
                        "{activation:?} {kernel:?} {mode:?} {name}: {an:?} vs {fd:?}"
                    );
                }
                println!("{activation:?} {kernel:?} {mode:?}: worst relative error {worst_rel:.2e}");
            }
        }
    }
    Ok(())
}

/// The fused f32 kernel agrees with the plain one (values and parameter gradients).
#[test]
fn fused_kernel_matches_plain_in_f32() -> Result<()> {
    let d_e = 8;
    let mut cfg = small_config(MlpActivation::Sine, d_e);
    cfg.width = 64;
    cfg.hidden_layers = 4;
    let b = batch(300, d_e, 11, DType::F32)?;
    let mut results = Vec::new();
    for kernel in kernels() {
        let mlp = Mlp::new(cfg.clone(), 12, DType::F32, &Device::Cpu)?.with_kernel(kernel);
        let l = loss(&mlp, &b, InputGradMode::Reference, None)?;
        let grads = l.backward()?;
        let g: Vec<Vec<f64>> = mlp
            .vars()
            .iter()
            .map(|v| rows(&grads.get(v.as_tensor()).unwrap().to_dtype(DType::F64).unwrap()))
            .collect();
        results.push((scalar(&l), g));
    }
    let (l0, g0) = &results[0];
    let (l1, g1) = &results[1];
    assert!((l0 - l1).abs() < 1e-4 * l0.abs(), "{l0} vs {l1}");
    for (a, b) in g0.iter().zip(g1) {
        let scale = a.iter().fold(1e-6f64, |m, v| m.max(v.abs()));
        let err = max_abs_diff(a, b) / scale;
        assert!(err < 2e-3, "relative gradient difference {err}");
    }
    Ok(())
}

/// The gradient reaching the shape embedding (what trains the encoder) matches finite
/// differences, in the reference mode (e an input) and the exact mode (e = e(x; A)).
#[test]
fn embedding_gradients_match_finite_differences() -> Result<()> {
    let h = 1e-6;
    let d_e = 4;
    for kernel in kernels() {
        let mlp = Mlp::new(
            small_config(MlpActivation::Sine, d_e),
            13,
            DType::F64,
            &Device::Cpu,
        )?
        .with_kernel(kernel);
        let mut b = batch(10, d_e, 14, DType::F64)?;
        let e = candle_core::Var::from_tensor(b.e.as_ref().unwrap())?;
        b.e = Some(e.as_tensor().clone());
        let grads = loss(&mlp, &b, InputGradMode::Reference, None)?.backward()?;
        let g = rows(grads.get(e.as_tensor()).unwrap());
        let idx = probe_indices(g.len(), 8, 1);
        let fd = fd_var(&e, &idx, h, || {
            let mut b2 = batch(10, d_e, 14, DType::F64).unwrap();
            b2.e = Some(e.as_tensor().copy().unwrap());
            scalar(&loss(&mlp, &b2, InputGradMode::Reference, None).unwrap())
        });
        let an: Vec<f64> = idx.iter().map(|&i| g[i]).collect();
        let scale = an.iter().fold(1e-3f64, |m, v| m.max(v.abs()));
        let rel = max_abs_diff(&an, &fd) / scale;
        println!("{kernel:?}: d loss / d e relative error {rel:.2e}");
        assert!(rel < 1e-5, "{an:?} vs {fd:?}");

        // Exact mode: the embedding's own parameters A receive the gradient through both e(x)
        // and de/dx.
        let emb = Embedding::new(d_e, 15)?;
        let a = candle_core::Var::from_tensor(&emb.a)?;
        let emb = Embedding {
            a: a.as_tensor().clone(),
            c: emb.c,
        };
        let grads = loss(&mlp, &b, InputGradMode::Exact, Some(&emb))?.backward()?;
        let g = rows(grads.get(a.as_tensor()).unwrap());
        let idx: Vec<usize> = (0..g.len()).collect();
        let fd = fd_var(&a, &idx, h, || {
            let emb2 = Embedding {
                a: a.as_tensor().copy().unwrap(),
                c: emb.c.clone(),
            };
            scalar(&loss(&mlp, &b, InputGradMode::Exact, Some(&emb2)).unwrap())
        });
        let scale = g.iter().fold(1e-3f64, |m, v| m.max(v.abs()));
        let rel = max_abs_diff(&g, &fd) / scale;
        println!("{kernel:?}: exact mode d loss / d A relative error {rel:.2e}");
        assert!(rel < 1e-5, "{g:?} vs {fd:?}");
    }
    Ok(())
}

/// Chunked accumulation gives the one-graph loss values and gradients (parameters and e).
#[test]
fn chunked_backward_equals_one_graph() -> Result<()> {
    let d_e = 4;
    let mlp = Mlp::new(
        small_config(MlpActivation::Sine, d_e),
        17,
        DType::F64,
        &Device::Cpu,
    )?;
    let b = batch(23, d_e, 18, DType::F64)?;
    let e = candle_core::Var::from_tensor(b.e.as_ref().unwrap())?;
    let out = mlp.forward_with_input_grad(Some(e.as_tensor()), &b.x, InputGradMode::Reference)?;
    let weights = lode_nn::SdfLossWeights::default();
    let losses = lode_nn::sdf_losses(&out.f, &out.grad_x, &b.normals, &b.on, &weights)?;
    let whole = losses.values()?;
    let grads = losses.total.backward()?;
    let chunked = lode_nn::sdf_backward_chunked(&mlp, b.e.as_ref(), &b.x, &b.normals, &b.on, &weights, 5)?;
    assert!((chunked.values.total - whole.total).abs() < 1e-12 * whole.total.abs());
    assert!((chunked.values.eikonal - whole.eikonal).abs() < 1e-12);
    for v in mlp.vars() {
        let a = rows(grads.get(v.as_tensor()).unwrap());
        let c = rows(chunked.grads.get(v.as_tensor()).unwrap());
        assert!(max_abs_diff(&a, &c) < 1e-10, "{a:?} vs {c:?}");
    }
    let de = rows(grads.get(e.as_tensor()).unwrap());
    let de_chunked = rows(chunked.d_loss_d_e.as_ref().unwrap());
    assert!(max_abs_diff(&de, &de_chunked) < 1e-10);
    Ok(())
}
