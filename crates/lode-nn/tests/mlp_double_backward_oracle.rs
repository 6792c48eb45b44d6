//! Second oracle: candle's own double backward, made correct by `CANDLE_GRAD_DO_NOT_DETACH=1`
//! (candle's backward detaches the gradients it builds unless that variable is set, so a loss
//! of grad_x f gets no parameter gradient through them). candle reads that variable once per
//! thread, at the first backward, so every test of this binary sets it before any candle op,
//! and no other test binary sets it.

mod mlp_support;

use candle_core::{DType, Device, Result, Tensor, Var};
use lode_nn::{InputGradMode, Mlp, MlpActivation, SdfLossWeights, sdf_losses};
use mlp_support::*;

fn enable_double_backward() {
    static SET: std::sync::Once = std::sync::Once::new();
    // SAFETY: every test of this binary calls this before its first candle op, and `Once`
    // makes the others wait until the one call has returned, so no thread of this binary reads
    // the environment while it is written (libtest read its own variables before starting the
    // test threads).
    SET.call_once(|| unsafe { std::env::set_var("CANDLE_GRAD_DO_NOT_DETACH", "1") });
}

#[test]
fn explicit_input_gradient_matches_candle_double_backward() -> Result<()> {
    enable_double_backward();
    let d_e = 4;
    for activation in [MlpActivation::Sine, MlpActivation::Relu] {
        let cfg = small_config(activation, d_e);
        let b = batch(20, d_e, 21, DType::F64)?;
        let weights = SdfLossWeights::default();

        // Oracle: grad_x f by candle's autograd with x a variable, then a second backward.
        let oracle_mlp =
            Mlp::new(cfg.clone(), 22, DType::F64, &Device::Cpu)?.with_kernel(lode_nn::MlpKernel::Plain);
        let x = Var::from_tensor(&b.x)?;
        let f = oracle_mlp.forward(&oracle_mlp.input(b.e.as_ref(), x.as_tensor())?)?;
        let g_auto = f.sum_all()?.backward()?.remove(x.as_tensor()).unwrap();
        let l_auto = sdf_losses(&f, &g_auto, &b.normals, &b.on, &weights)?.total;
        let grads_auto = l_auto.backward()?;

        for kernel in kernels() {
            let mlp = Mlp::new(cfg.clone(), 22, DType::F64, &Device::Cpu)?.with_kernel(kernel);
            let out = mlp.forward_with_input_grad(b.e.as_ref(), &b.x, InputGradMode::Reference)?;
            let g_err = (&out.grad_x - &g_auto)?.abs()?.max_all()?.to_scalar::<f64>()?;
            let l = sdf_losses(&out.f, &out.grad_x, &b.normals, &b.on, &weights)?.total;
            let grads = l.backward()?;
            let mut worst = 0f64;
            for ((name, v), (_, v_auto)) in mlp.named_vars().iter().zip(oracle_mlp.named_vars()) {
                let a: &Tensor = grads.get(v.as_tensor()).unwrap();
                let o: &Tensor = grads_auto.get(v_auto.as_tensor()).unwrap();
                let scale = o.abs()?.max_all()?.to_scalar::<f64>()?.max(1e-6);
                let err = (a - o)?.abs()?.max_all()?.to_scalar::<f64>()? / scale;
                assert!(
                    err < 1e-9,
                    "{activation:?} {kernel:?} {name}: relative error {err}"
                );
                worst = worst.max(err);
            }
            println!(
                "{activation:?} {kernel:?}: grad_x error {g_err:.2e}, parameter gradients vs double backward {worst:.2e}"
            );
            assert!(g_err < 1e-12);
        }
    }
    Ok(())
}
