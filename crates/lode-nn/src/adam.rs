//! Adam with its state exposed, so that a checkpoint can hold the moments and a resumed run
//! continues exactly (candle-nn's `AdamW` keeps its moments private): the one optimiser of
//! training, the per-scene baselines and the benches.

use candle_core::backprop::GradStore;
use candle_core::{Device, Result, Var};

use crate::checkpoint::Checkpoint;
use crate::error::NnError;
use crate::layers::Params;
use crate::optim::AdamConfig;

/// Adam (PyTorch's `torch.optim.Adam`, bias-corrected, no weight decay) over a fixed list of
/// variables, with first and second moments that can be saved and restored.
#[derive(Debug)]
pub struct Adam {
    vars: Vec<Var>,
    m: Vec<Var>,
    v: Vec<Var>,
    t: u64,
    lr: f64,
    config: AdamConfig,
}

impl Adam {
    /// Adam over `vars`, moments zero.
    pub fn new(vars: Vec<Var>, config: &AdamConfig) -> Result<Self> {
        let zeros = |v: &Var| Var::zeros(v.shape(), v.dtype(), v.device());
        let m = vars.iter().map(zeros).collect::<Result<Vec<_>>>()?;
        let v2 = vars.iter().map(zeros).collect::<Result<Vec<_>>>()?;
        Ok(Self {
            vars,
            m,
            v: v2,
            t: 0,
            lr: config.lr,
            config: config.clone(),
        })
    }

    /// Sets the learning rate (the schedule changes it per epoch).
    pub fn set_learning_rate(&mut self, lr: f64) {
        self.lr = lr;
    }

    /// The learning rate.
    pub fn learning_rate(&self) -> f64 {
        self.lr
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// One update from `grads` (variables without a gradient are left alone, their moments
    /// unchanged, as PyTorch does for parameters whose `.grad` is None).
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.t += 1;
        let (b1, b2, eps) = (self.config.beta1, self.config.beta2, self.config.eps);
        let c1 = 1.0 - b1.powi(self.t as i32);
        let c2 = 1.0 - b2.powi(self.t as i32);
        for ((var, m), v) in self.vars.iter().zip(&mut self.m).zip(&mut self.v) {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            // Gradients may still hang on to the graph of the step that made them; moments
            // built from them as fresh tensors kept every step's graph alive through the
            // m_t -> m_{t-1} chain (measured: +350 MB per step). Detached gradients and
            // moments updated in place, as candle-nn's AdamW does, keep memory flat.
            let g = g.detach();
            let m_new = ((m.as_tensor() * b1)? + (&g * (1.0 - b1))?)?;
            let v_new = ((v.as_tensor() * b2)? + (g.sqr()? * (1.0 - b2))?)?;
            m.set(&m_new)?;
            v.set(&v_new)?;
            let update = ((m_new / c1)? / ((v_new / c2)?.sqrt()? + eps)?)?;
            var.set(&(var.as_tensor().detach() - (update * self.lr)?)?)?;
        }
        Ok(())
    }

    /// Registers the moments as buffers `adam.m.<i>` / `adam.v.<i>` in `params` (for
    /// [`crate::save_checkpoint`]).
    pub fn add_state_tensors(&self, params: &mut Params) -> Result<()> {
        for (i, (m, v)) in self.m.iter().zip(&self.v).enumerate() {
            params.add_buffer(format!("adam.m.{i}"), m.as_tensor().clone());
            params.add_buffer(format!("adam.v.{i}"), v.as_tensor().clone());
        }
        Ok(())
    }

    /// Metadata entries of the state (the step count).
    pub fn state_metadata(&self) -> Vec<(&'static str, String)> {
        vec![("adam_steps", self.t.to_string())]
    }

    /// Restores the moments and step count from a checkpoint written with
    /// [`Adam::add_state_tensors`] and [`Adam::state_metadata`].
    pub fn load_state(&mut self, ck: &Checkpoint, device: &Device) -> Result<()> {
        self.t = ck
            .extra("adam_steps")
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| {
                NnError::Checkpoint(ck.metadata_error("no optimiser state (adam_steps)".into()))
            })?;
        for (i, var) in self.vars.iter().enumerate() {
            self.m[i].set(&ck.tensor(&format!("adam.m.{i}"), var.dims(), device)?)?;
            self.v[i].set(&ck.tensor(&format!("adam.v.{i}"), var.dims(), device)?)?;
        }
        Ok(())
    }
}
