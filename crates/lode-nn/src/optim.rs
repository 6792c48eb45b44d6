//! Optimiser utilities of the reference training: Adam's hyper-parameters (the optimiser
//! itself is [`crate::Adam`]), step learning-rate decay and gradient-norm clipping, which
//! candle-nn lacks.

use candle_core::backprop::GradStore;
use candle_core::{DType, Result, Var};
use serde::{Deserialize, Serialize};

/// Adam hyper-parameters; the defaults are the reference's (lr 1e-4, PyTorch's betas, eps).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamConfig {
    /// Base learning rate (1e-4).
    pub lr: f64,
    /// First-moment decay (0.9).
    pub beta1: f64,
    /// Second-moment decay (0.999).
    pub beta2: f64,
    /// Denominator offset (1e-8).
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 1e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Step decay: `lr(epoch) = base * gamma^(epoch / step_epochs)` (integer division), PyTorch's
/// `StepLR`. The reference: x0.9 every 10 epochs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StepLr {
    /// Learning rate of epoch 0 (1e-4).
    pub base_lr: f64,
    /// Factor per step (0.9).
    pub gamma: f64,
    /// Epochs per step (10).
    pub step_epochs: usize,
}

impl Default for StepLr {
    fn default() -> Self {
        Self {
            base_lr: 1e-4,
            gamma: 0.9,
            step_epochs: 10,
        }
    }
}

impl StepLr {
    /// The learning rate of a (0-based) epoch.
    pub fn lr_at(&self, epoch: usize) -> f64 {
        let steps = epoch / self.step_epochs.max(1);
        self.base_lr * self.gamma.powi(steps as i32)
    }
}

/// The L2 norm over all gradients of `vars` present in `grads` (missing ones count as zero),
/// accumulated in f64 in the order of `vars`.
pub fn global_grad_norm(grads: &GradStore, vars: &[Var]) -> Result<f64> {
    let mut sq = 0f64;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            sq += g.to_dtype(DType::F64)?.sqr()?.sum_all()?.to_scalar::<f64>()?;
        }
    }
    Ok(sq.sqrt())
}

/// Clips the gradients of `vars` in place so that their global L2 norm is at most
/// `max_norm`, as PyTorch's `clip_grad_norm_`: if `norm > max_norm` every gradient is scaled
/// by `max_norm / (norm + 1e-6)`. Returns the norm before clipping.
pub fn clip_grad_norm(grads: &mut GradStore, vars: &[Var], max_norm: f64) -> Result<f64> {
    let norm = global_grad_norm(grads, vars)?;
    let scale = max_norm / (norm + 1e-6);
    if scale < 1.0 {
        for v in vars {
            if let Some(g) = grads.get(v.as_tensor()) {
                let scaled = (g * scale)?;
                grads.insert(v.as_tensor(), scaled);
            }
        }
    }
    Ok(norm)
}
