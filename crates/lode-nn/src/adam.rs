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
///
/// As in PyTorch, each variable counts its own steps (the updates it has had), so a variable
/// that first gets a gradient late (extension A's LODE after the first stage) starts with a
/// first step's bias correction, not the run's.
#[derive(Debug)]
pub struct Adam {
    vars: Vec<Var>,
    m: Vec<Var>,
    v: Vec<Var>,
    /// Steps taken.
    t: u64,
    /// Updates each variable has had (PyTorch's per-parameter `state["step"]`).
    var_t: Vec<u64>,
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
            var_t: vec![0; vars.len()],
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
        for (((var, m), v), t) in self
            .vars
            .iter()
            .zip(&mut self.m)
            .zip(&mut self.v)
            .zip(&mut self.var_t)
        {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            *t += 1;
            let c1 = 1.0 - b1.powi(*t as i32);
            let c2 = 1.0 - b2.powi(*t as i32);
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

    /// Metadata entries of the state (the step count, and each variable's).
    pub fn state_metadata(&self) -> Vec<(&'static str, String)> {
        let var_steps: Vec<String> = self.var_t.iter().map(u64::to_string).collect();
        vec![
            ("adam_steps", self.t.to_string()),
            ("adam_var_steps", var_steps.join(",")),
        ]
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
        // Checkpoints written before the per-variable counts: every variable had every step
        // (the count this optimiser then used for all of them).
        self.var_t = match ck.extra("adam_var_steps") {
            None => vec![self.t; self.vars.len()],
            Some(list) => {
                let t: Vec<u64> = list
                    .split(',')
                    .map(|x| x.parse())
                    .collect::<std::result::Result<_, _>>()
                    .map_err(|e| NnError::Checkpoint(ck.metadata_error(format!("adam_var_steps: {e}"))))?;
                if t.len() != self.vars.len() {
                    return Err(NnError::Checkpoint(ck.metadata_error(format!(
                        "adam_var_steps has {} counts for {} variables",
                        t.len(),
                        self.vars.len()
                    )))
                    .into());
                }
                t
            }
        };
        for (i, var) in self.vars.iter().enumerate() {
            self.m[i].set(&ck.tensor(&format!("adam.m.{i}"), var.dims(), device)?)?;
            self.v[i].set(&ck.tensor(&format!("adam.v.{i}"), var.dims(), device)?)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A variable that first gets a gradient at the second step takes PyTorch's first Adam
    /// step (m / sqrt(v) = g / |g|: an update of lr), not the second step's bias correction
    /// (0.74 lr here), while the other variable's second step is the usual one.
    #[test]
    fn a_variable_first_updated_late_starts_with_a_first_step() {
        let dev = Device::Cpu;
        let a = Var::new(&[1.0f32], &dev).unwrap();
        let b = Var::new(&[1.0f32], &dev).unwrap();
        let config = AdamConfig {
            lr: 0.01,
            ..AdamConfig::default()
        };
        let mut adam = Adam::new(vec![a.clone(), b.clone()], &config).unwrap();
        let scalar = |v: &Var| v.as_tensor().to_vec1::<f32>().unwrap()[0] as f64;
        // Step 1: a alone (loss 3a).
        let g = (a.as_tensor() * 3.0)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        adam.step(&g).unwrap();
        assert!((scalar(&a) - (1.0 - 0.01)).abs() < 1e-6);
        assert_eq!(scalar(&b), 1.0);
        // Step 2: both (loss 3a + 2b).
        let loss = ((a.as_tensor() * 3.0).unwrap() + (b.as_tensor() * 2.0).unwrap()).unwrap();
        let g = loss.sum_all().unwrap().backward().unwrap();
        adam.step(&g).unwrap();
        assert!((scalar(&b) - (1.0 - 0.01)).abs() < 1e-6, "b = {}", scalar(&b));
        // a: the same gradient twice is again m_hat / sqrt(v_hat) = 1.
        assert!((scalar(&a) - (1.0 - 0.02)).abs() < 1e-6, "a = {}", scalar(&a));
        assert_eq!(adam.steps(), 2);
        assert_eq!(
            adam.state_metadata(),
            vec![
                ("adam_steps", "2".to_string()),
                ("adam_var_steps", "2,1".to_string())
            ]
        );
    }
}
