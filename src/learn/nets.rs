//! The Table II networks: ReLU MLPs, and diagonal-Gaussian heads on top of them.
//!
//! Weights are drawn from our own seeded generator (PyTorch's `nn.Linear` rule,
//! U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weights and biases), not from the
//! backend's global one, so a seed gives the same networks on every backend and
//! a resumed run needs no generator state.

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `layers` hidden layers of width `hidden` with ReLU, then a linear output layer.
/// `Default` is the empty network, a placeholder while an optimizer owns the real one.
#[derive(Module, Debug, Default)]
pub struct Mlp {
    pub layers: Vec<Linear>,
}

impl Mlp {
    pub fn new(input: usize, output: usize, hidden: usize, layers: usize, seed: u64, device: &Device) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut dims = vec![input];
        dims.extend(std::iter::repeat_n(hidden, layers));
        dims.push(output);
        let layers = dims.windows(2).map(|w| linear(w[0], w[1], &mut rng, device)).collect();
        Self { layers }
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        let mut x = x;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = relu(x);
            }
        }
        x
    }

    pub fn input_dim(&self) -> usize {
        self.layers[0].weight.dims()[0]
    }

    pub fn output_dim(&self) -> usize {
        self.layers[self.layers.len() - 1].weight.dims()[1]
    }
}

fn linear(input: usize, output: usize, rng: &mut ChaCha8Rng, device: &Device) -> Linear {
    let bound = 1.0 / (input as f32).sqrt();
    let mut draw = |n: usize| (0..n).map(|_| rng.random_range(-bound..bound)).collect::<Vec<f32>>();
    let weight = Tensor::<2>::from_data(TensorData::new(draw(input * output), [input, output]), device);
    let bias = Tensor::<1>::from_data(TensorData::new(draw(output), [output]), device);
    Linear { weight: Param::from_tensor(weight), bias: Some(Param::from_tensor(bias)) }
}

/// A diagonal Gaussian: the MLP's output is `[mean, log_std]`, log-std clamped.
#[derive(Module, Debug, Default)]
pub struct Gaussian {
    pub net: Mlp,
}

/// Mean and (clamped) log standard deviation, each `[batch, dim]`.
#[derive(Clone, Debug)]
pub struct GaussianOut {
    pub mean: Tensor<2>,
    pub log_std: Tensor<2>,
}

impl Gaussian {
    pub fn new(input: usize, output: usize, hidden: usize, layers: usize, seed: u64, device: &Device) -> Self {
        Self { net: Mlp::new(input, 2 * output, hidden, layers, seed, device) }
    }

    pub fn forward(&self, x: Tensor<2>, log_std_min: f64, log_std_max: f64) -> GaussianOut {
        let y = self.net.forward(x);
        let d = self.output_dim();
        let mut halves = y.split(d, 1).into_iter();
        let mean = halves.next().expect("mean half");
        let log_std = halves.next().expect("log-std half").clamp(log_std_min, log_std_max);
        GaussianOut { mean, log_std }
    }

    /// Dimension of the distribution (half the MLP's output).
    pub fn output_dim(&self) -> usize {
        self.net.output_dim() / 2
    }
}

impl GaussianOut {
    /// The reparameterised sample `mean + exp(log_std) * eps`.
    pub fn sample(&self, eps: Tensor<2>) -> Tensor<2> {
        self.mean.clone() + self.log_std.clone().exp() * eps
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_and_seeded_init() {
        let device = Device::flex();
        let a = Mlp::new(5, 3, 8, 2, 7, &device);
        let b = Mlp::new(5, 3, 8, 2, 7, &device);
        assert_eq!(a.layers.len(), 3);
        assert_eq!((a.input_dim(), a.output_dim()), (5, 3));
        let x = Tensor::<2>::from_data(TensorData::new(vec![0.5f32; 10], [2, 5]), &device);
        let ya = a.forward(x.clone()).into_data().try_to_vec::<f32>().unwrap();
        let yb = b.forward(x).into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(ya, yb, "same seed, same network");
        let w = a.layers[0].weight.val().into_data().try_to_vec::<f32>().unwrap();
        let bound = 1.0 / 5f32.sqrt();
        assert!(w.iter().all(|v| v.abs() <= bound) && w.iter().any(|v| v.abs() > bound / 2.0));
        let g = Gaussian::new(5, 3, 8, 2, 1, &device);
        let out = g.forward(Tensor::zeros([4, 5], &device), -5.0, 2.0);
        assert_eq!((out.mean.dims(), out.log_std.dims()), ([4, 3], [4, 3]));
    }
}
