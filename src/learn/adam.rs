//! Adam (PyTorch's formulation and defaults), one pass over memory per parameter.
//!
//! burn's own Adam composes ~12 tensor ops per parameter, each a full pass over
//! 1M-element weights; on the CPU backend that was the largest cost around the
//! matmuls. Here each parameter is updated in one fused loop over its host
//! buffer (zero-copy on the CPU backend when the tensor is not shared). The
//! moments live on the host, so checkpoints store them as they are.

use burn::module::{Module, ModuleMapper, Param};
use burn::tensor::Gradients;
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;

/// Moments of one parameter.
#[derive(Clone, Debug, PartialEq)]
pub struct Moments {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
}

/// Adam state for one module at one learning rate.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Updates taken so far (bias correction uses it).
    pub steps: u64,
    /// One entry per float parameter, in traversal order (empty before the first step).
    pub moments: Vec<Moments>,
}

const CHUNK: usize = 1 << 15;

impl Adam {
    pub fn new(beta1: f64, beta2: f64, eps: f64) -> Self {
        Self { beta1, beta2, eps, steps: 0, moments: vec![] }
    }

    /// One Adam step on every parameter of `module` that has a gradient in `grads`.
    pub fn step<M: Module>(&mut self, module: M, grads: &Gradients, lr: f64) -> M {
        self.step_sum(module, &[grads], lr)
    }

    /// One Adam step on the sum of the gradients in `parts` (a loss whose terms were
    /// differentiated separately).
    pub fn step_sum<M: Module>(&mut self, module: M, parts: &[&Gradients], lr: f64) -> M {
        self.steps += 1;
        // Past i32::MAX steps beta^t is 0 in f64 anyway; `as` would wrap negative.
        let t = i32::try_from(self.steps).unwrap_or(i32::MAX);
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        let mut mapper = Step {
            adam: self,
            parts,
            index: 0,
            step_size: (lr / bc1) as f32,
            bc2_sqrt: bc2.sqrt() as f32,
        };
        module.map(&mut mapper)
    }
}

struct Step<'a> {
    adam: &'a mut Adam,
    parts: &'a [&'a Gradients],
    index: usize,
    step_size: f32,
    bc2_sqrt: f32,
}

impl ModuleMapper for Step<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let index = self.index;
        self.index += 1;
        let (id, tensor, mapper) = param.consume();
        let mut grad: Option<TensorData> = None;
        for part in self.parts {
            if let Some(g) = tensor.grad(part) {
                let g = g.into_data();
                grad = Some(match grad {
                    None => g,
                    Some(mut sum) => {
                        let dst = sum.as_mut_slice::<f32>().expect("f32 gradients");
                        dst.iter_mut().zip(g.as_slice::<f32>().expect("f32 gradients")).for_each(|(a, b)| *a += b);
                        sum
                    }
                });
            }
        }
        let Some(grad) = grad else {
            return Param::from_mapped_value(id, tensor, mapper);
        };
        let inner = tensor.inner();
        let device = inner.device();
        let mut data = inner.into_data();
        let p = data.as_mut_slice::<f32>().expect("f32 parameters");
        let g = grad.as_slice::<f32>().expect("f32 gradients");
        if self.adam.moments.len() <= index {
            self.adam.moments.resize(index + 1, Moments { m: vec![], v: vec![] });
        }
        let mo = &mut self.adam.moments[index];
        if mo.m.is_empty() {
            mo.m = vec![0.0; p.len()];
            mo.v = vec![0.0; p.len()];
        }
        // Checkpoint::into_trainer checks the shapes it restores; anything else is a bug here.
        assert!(mo.m.len() == p.len() && mo.v.len() == p.len(), "Adam moments {index} do not fit their parameter");
        let (b1, b2, eps) = (self.adam.beta1 as f32, self.adam.beta2 as f32, self.adam.eps as f32);
        let (step_size, bc2_sqrt) = (self.step_size, self.bc2_sqrt);
        p.par_chunks_mut(CHUNK)
            .zip(mo.m.par_chunks_mut(CHUNK))
            .zip(mo.v.par_chunks_mut(CHUNK))
            .zip(g.par_chunks(CHUNK))
            .for_each(|(((p, m), v), g)| {
                for i in 0..p.len() {
                    let gi = g[i];
                    let mi = b1 * m[i] + (1.0 - b1) * gi;
                    let vi = b2 * v[i] + (1.0 - b2) * gi * gi;
                    m[i] = mi;
                    v[i] = vi;
                    p[i] -= step_size * mi / (vi.sqrt() / bc2_sqrt + eps);
                }
            });
        let updated = Tensor::<D>::from_data(data, &device);
        Param::from_mapped_value(id, Tensor::from_inner(updated).require_grad(), mapper)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::nets::Mlp;
    use burn::tensor::Device;

    /// Two steps on f(w) = sum(w * c) against Adam worked by hand: the gradient is c
    /// every step, so m_hat = c and v_hat = c^2 and each step moves w by
    /// -lr * c / (|c| + eps) = -lr * sign(c) (up to eps).
    #[test]
    fn two_steps_match_the_closed_form() {
        let device = Device::flex().autodiff();
        let mlp = Mlp::new(2, 1, 3, 1, 0, &device);
        let before = crate::learn::params::export(&mlp);
        let mut adam = Adam::new(0.9, 0.999, 1e-8);
        let mut m = mlp;
        let x = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, -2.0], [1, 2]), &Device::flex());
        for _ in 0..2 {
            // Gradient of the output w.r.t. the last bias is 1: it moves by -lr per step.
            let y = m.forward(x.clone()).sum();
            let grads = y.backward();
            m = adam.step(m, &grads, 0.01);
        }
        let after = crate::learn::params::export(&m);
        let (name, b0) = &before[3];
        assert_eq!(name, "layers.1.bias");
        let b1 = &after[3].1;
        assert!((b1.values[0] - (b0.values[0] - 0.02)).abs() < 1e-6, "{} -> {}", b0.values[0], b1.values[0]);
        assert_eq!(adam.steps, 2);
        assert_eq!(adam.moments.len(), 4);
        // m after two steps of gradient 1: 0.1 + 0.9 * 0.1 = 0.19.
        assert!((adam.moments[3].m[0] - 0.19).abs() < 1e-6);
    }
}
