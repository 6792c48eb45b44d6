//! Forward-mode "jets": a (N, w) quantity carried through a network together with its three
//! spatial derivatives and, when asked for, its Laplacian, all as candle tensor ops.
//!
//! candle's `backward()` detaches the gradients it produces (candle-core 0.11), so a
//! loss that contains grad_x f or Laplace f taken from a first `backward()` gets silently
//! wrong parameter gradients. A jet builds both from ordinary tensor ops, so ONE
//! `loss.backward()` differentiates through them exactly. The rules, per layer:
//!
//! ```text
//! linear   z = h W^T + b          J_z = J_h W^T                 L_z = L_h W^T
//! sine     a = sin(om z + phi)    J_a = om cos(.) J_z           L_a = om cos(.) L_z - om^2 sin(.) sum_k J_z,k^2
//! relu     a = relu(z)            J_a = 1[z > 0] J_z            L_a = 1[z > 0] L_z
//! product  p = u v                J_p = J_u v + u J_v           L_p = L_u v + u L_v + 2 sum_k J_u,k J_v,k
//! ```
//!
//! The three derivative directions are stacked as one (3, N, w) tensor, so that a linear layer
//! is one (3N, in) x (in, out) GEMM for all of them.

use candle_core::{Result, Tensor};

/// A (N, w) quantity with its spatial derivatives (see the module documentation).
#[derive(Clone, Debug)]
pub struct Jet {
    /// (N, w) values.
    pub value: Tensor,
    /// (3, N, w): the derivative of `value` along x_0, x_1, x_2.
    pub grad: Tensor,
    /// (N, w) Laplacian `sum_k d^2 value / d x_k^2`, when carried.
    pub laplacian: Option<Tensor>,
}

impl Jet {
    /// The jet of the input points themselves: `x` (N, 3), derivative the identity, Laplacian
    /// zero (carried when `laplacian`).
    pub fn input(x: &Tensor, laplacian: bool) -> Result<Self> {
        let n = x.dim(0)?;
        let eye = Tensor::eye(3, x.dtype(), x.device())?;
        let grad = eye.unsqueeze(1)?.broadcast_as((3, n, 3))?.contiguous()?;
        let laplacian = if laplacian { Some(x.zeros_like()?) } else { None };
        Ok(Self {
            value: x.clone(),
            grad,
            laplacian,
        })
    }

    /// `z = h W^T + b` for a weight (out, in) and an optional bias (out,).
    pub fn linear(&self, weight: &Tensor, bias: Option<&Tensor>) -> Result<Self> {
        let (n, w_in) = self.value.dims2()?;
        let out = weight.dim(0)?;
        let wt = weight.t()?;
        let mut value = self.value.matmul(&wt)?;
        if let Some(b) = bias {
            value = value.broadcast_add(b)?;
        }
        let grad = self
            .grad
            .reshape((3 * n, w_in))?
            .matmul(&wt)?
            .reshape((3, n, out))?;
        let laplacian = self.laplacian.as_ref().map(|l| l.matmul(&wt)).transpose()?;
        Ok(Self {
            value,
            grad,
            laplacian,
        })
    }

    /// `sin(omega z + phase)`.
    pub fn sine(&self, omega: f64, phase: f64) -> Result<Self> {
        let a = self.value.affine(omega, phase)?;
        let s = a.sin()?;
        let oc = (a.cos()? * omega)?;
        let grad = self.grad.broadcast_mul(&oc.unsqueeze(0)?)?;
        let laplacian = match &self.laplacian {
            Some(l) => {
                let sq = self.grad.sqr()?.sum(0)?;
                Some((l.mul(&oc)? - (s.mul(&sq)? * (omega * omega))?)?)
            }
            None => None,
        };
        Ok(Self {
            value: s,
            grad,
            laplacian,
        })
    }

    /// `relu(z)`; its second derivative is zero almost everywhere.
    pub fn relu(&self) -> Result<Self> {
        let mask = self.value.gt(0.0)?.to_dtype(self.value.dtype())?;
        let value = self.value.relu()?;
        let grad = self.grad.broadcast_mul(&mask.unsqueeze(0)?)?;
        let laplacian = self.laplacian.as_ref().map(|l| l.mul(&mask)).transpose()?;
        Ok(Self {
            value,
            grad,
            laplacian,
        })
    }

    /// The elementwise product `u v` by the product rule.
    pub fn mul(&self, o: &Jet) -> Result<Self> {
        let value = self.value.mul(&o.value)?;
        let grad = (self.grad.broadcast_mul(&o.value.unsqueeze(0)?)?
            + o.grad.broadcast_mul(&self.value.unsqueeze(0)?)?)?;
        let laplacian = match (&self.laplacian, &o.laplacian) {
            (Some(a), Some(b)) => {
                let cross = (self.grad.mul(&o.grad)?.sum(0)? * 2.0)?;
                Some(((a.mul(&o.value)? + b.mul(&self.value)?)? + cross)?)
            }
            _ => None,
        };
        Ok(Self {
            value,
            grad,
            laplacian,
        })
    }

    /// The columns of several jets side by side.
    pub fn cat(jets: &[Jet]) -> Result<Self> {
        let values: Vec<&Tensor> = jets.iter().map(|j| &j.value).collect();
        let grads: Vec<&Tensor> = jets.iter().map(|j| &j.grad).collect();
        let laplacian = if jets.iter().all(|j| j.laplacian.is_some()) {
            let ls: Vec<&Tensor> = jets.iter().filter_map(|j| j.laplacian.as_ref()).collect();
            Some(Tensor::cat(&ls, 1)?)
        } else {
            None
        };
        Ok(Self {
            value: Tensor::cat(&values, 1)?,
            grad: Tensor::cat(&grads, 2)?,
            laplacian,
        })
    }

    /// For a one-column jet (a scalar field f): f (N, 1), grad_x f (N, 3) and Laplace f
    /// (N, 1) when carried.
    pub fn into_field(self) -> Result<FieldDerivatives> {
        let grad = self.grad.squeeze(2)?.t()?.contiguous()?;
        Ok(FieldDerivatives {
            f: self.value,
            grad_x: grad,
            laplacian: self.laplacian,
        })
    }
}

/// A scalar field at N points with its explicit derivatives, all in the graph.
#[derive(Clone, Debug)]
pub struct FieldDerivatives {
    /// (N, 1) values f(x).
    pub f: Tensor,
    /// (N, 3) grad_x f.
    pub grad_x: Tensor,
    /// (N, 1) Laplace f, when computed.
    pub laplacian: Option<Tensor>,
}
