//! The losses of Algorithm 1, each one function named for its equation.
//!
//! Shapes: batch-major, columns of one value per sample are `[B, 1]`; every loss
//! returns a one-element tensor. Equation numbers are the supplement's.

use burn::tensor::Tensor;

/// ln(sqrt(2 pi)), the per-dimension constant of a Gaussian log-density.
const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_7;

/// Log-density of `x` under the diagonal Gaussian (`mean`, `log_std`), summed over
/// the last dimension: `[B, D] -> [B, 1]`.
pub fn gaussian_log_prob(x: Tensor<2>, mean: Tensor<2>, log_std: Tensor<2>) -> Tensor<2> {
    gaussian_log_prob_per_dim(x, mean, log_std).sum_dim(1)
}

/// [`gaussian_log_prob`] with each dimension's term weighted by its variance to the
/// power `beta`, held constant (beta-NLL, Seitzer et al. 2022): `sum_d sg(sigma_d^(2 beta))
/// log N(x_d; mu_d, sigma_d)`. The plain log-density's gradient on a mean is
/// `(x - mu) / sigma^2`, so a dimension whose std grew early stops fitting its mean
/// (docs/training.md measured a mean 2.2 units off a constant target that way);
/// at `beta` = 1 the mean's gradient is the squared error's, whatever the std.
/// `beta` = 0 is [`gaussian_log_prob`] itself.
pub fn gaussian_log_prob_beta(x: Tensor<2>, mean: Tensor<2>, log_std: Tensor<2>, beta: f64) -> Tensor<2> {
    if beta == 0.0 {
        return gaussian_log_prob(x, mean, log_std);
    }
    let weight = log_std.clone().mul_scalar(2.0 * beta).exp().detach();
    (gaussian_log_prob_per_dim(x, mean, log_std) * weight).sum_dim(1)
}

/// Each dimension's log-density, `[B, D] -> [B, D]`.
fn gaussian_log_prob_per_dim(x: Tensor<2>, mean: Tensor<2>, log_std: Tensor<2>) -> Tensor<2> {
    let standardized = (x - mean) * log_std.clone().neg().exp();
    (standardized.powi_scalar(2).mul_scalar(-0.5) - log_std).sub_scalar(LN_SQRT_2PI)
}

/// Algorithm 1, line 7: the critic target
/// `y = r + gamma (1 - done) min(Q1'(s', a', z), Q2'(s', a', z))`, with the next state
/// and the target networks (DESIGN §3; the supplement prints `s` for `s'`).
pub fn critic_target(reward: Tensor<2>, not_done: Tensor<2>, q1_next: Tensor<2>, q2_next: Tensor<2>, gamma: f64) -> Tensor<2> {
    reward + not_done * q1_next.min_pair(q2_next).mul_scalar(gamma)
}

/// Algorithm 1, lines 8-9: the twin critics' squared TD error,
/// `mean (y - Q1)^2 + mean (y - Q2)^2`.
pub fn critic_loss(q1: Tensor<2>, q2: Tensor<2>, target: Tensor<2>) -> Tensor<1> {
    td_loss(q1, target.clone()) + td_loss(q2, target)
}

/// One critic's term of [`critic_loss`], `mean (y - Q)^2`. The critics share no
/// parameters, so each term's gradient is the sum's: the trainer updates them apart,
/// one per core.
pub fn td_loss(q: Tensor<2>, target: Tensor<2>) -> Tensor<1> {
    (q - target).powi_scalar(2).mean()
}

/// Algorithm 1, line 10: `A(s, a, z) = min Q(s, a, z) - min Q(s, a_pi, z)`.
pub fn advantage(q1_data: Tensor<2>, q2_data: Tensor<2>, q1_pi: Tensor<2>, q2_pi: Tensor<2>) -> Tensor<2> {
    q1_data.min_pair(q2_data) - q1_pi.min_pair(q2_pi)
}

/// Eqs. (19) and (30): the exponential advantage weight `exp(A / alpha)`, clamped at
/// `max` (AWAC/DiveOff practice; an overflow to +inf clamps too).
pub fn advantage_weight(advantage: Tensor<2>, alpha: f64, max: f64) -> Tensor<2> {
    advantage.div_scalar(alpha).exp().clamp_max(max)
}

/// The weights of [`advantage_weight`] self-normalised over the batch (AWR practice, not
/// the supplement's): `exp((A - max A) / alpha)` scaled to a batch mean of 1, then clamped
/// at `max`. Only the advantages' differences count, so a critic that lifts every
/// Q(s, a_pi) far above Q(s, a) cannot drive all weights to 0 (docs/training.md).
pub fn advantage_weight_normalized(advantage: Tensor<2>, alpha: f64, max: f64) -> Tensor<2> {
    let top = advantage.clone().max();
    let w = (advantage - top.unsqueeze()).div_scalar(alpha).exp();
    let mean = w.clone().mean();
    (w / mean.unsqueeze()).clamp_max(max)
}

/// Eq. (34): the advantage-weighted policy loss `-E[W_pi log pi(a | s, z)]`.
pub fn policy_loss_eq34(w_pi: Tensor<2>, log_pi: Tensor<2>) -> Tensor<1> {
    (w_pi * log_pi).mean().neg()
}

/// Eq. (23): the advantage-weighted posterior loss `-E_{z ~ q_old}[W_q log q(z | s, a)]`.
/// `z` drawn from the posterior before this update plays `q_old` (DESIGN §3).
pub fn posterior_loss_eq23(w_q: Tensor<2>, log_q: Tensor<2>) -> Tensor<1> {
    (w_q * log_q).mean().neg()
}

/// L_l: the likelihood loss of `l(s, a | z)`, the mean squared reconstruction error
/// of `[s, a]` (a unit-variance Gaussian log-likelihood up to scale and constant).
pub fn likelihood_loss(reconstruction: Tensor<2>, target: Tensor<2>) -> Tensor<1> {
    (reconstruction - target).powi_scalar(2).mean()
}

/// Eq. (12), fixed-variance form: `L_I = E ||mu_q(s, mu_pi(s, z_r)) - z_r||^2`,
/// summed over latent dimensions and averaged over the batch.
pub fn mutual_information_loss_eq12(posterior_mean: Tensor<2>, z_r: Tensor<2>) -> Tensor<1> {
    (posterior_mean - z_r).powi_scalar(2).sum_dim(1).mean()
}

/// `KL(q(z | s, a) || N(0, I))`, summed over latent dimensions, averaged over the batch.
pub fn kl_to_standard_normal(mean: Tensor<2>, log_std: Tensor<2>) -> Tensor<1> {
    let var = log_std.clone().mul_scalar(2.0).exp();
    (mean.powi_scalar(2) + var - log_std.mul_scalar(2.0)).sub_scalar(1.0).mul_scalar(0.5).sum_dim(1).mean()
}

/// The T_init objective (inference-network initialisation): the negative ELBO of a
/// unit-variance Gaussian likelihood per data dimension, times 2 so its
/// reconstruction part is exactly [`likelihood_loss`]:
/// `L_l + kl_weight * 2 KL(q || N(0, I)) / dim([s, a])`.
pub fn inference_init_loss(
    reconstruction: Tensor<2>,
    target: Tensor<2>,
    posterior_mean: Tensor<2>,
    posterior_log_std: Tensor<2>,
    kl_weight: f64,
) -> Tensor<1> {
    let data_dim = target.dims()[1];
    likelihood_loss(reconstruction, target) + prior_term(posterior_mean, posterior_log_std, kl_weight, data_dim)
}

/// The ELBO's KL part on [`likelihood_loss`]'s scale, `kl_weight * 2 KL(q || N(0, I)) /
/// dim([s, a])`: T_init's, and (`posterior_kl_weight`, not in Algorithm 1) line 13's,
/// which pulls the posterior toward N(0, I), whose bulk covers the U(-1, 1) box random
/// latents are drawn from.
pub fn prior_term(posterior_mean: Tensor<2>, posterior_log_std: Tensor<2>, kl_weight: f64, data_dim: usize) -> Tensor<1> {
    kl_to_standard_normal(posterior_mean, posterior_log_std).mul_scalar(2.0 * kl_weight / data_dim as f64)
}

/// Minibatch estimate of the mutual information I(z; s, a) in nats:
/// `mean_i [log q(z_i | x_i) - log (1/B sum_j q(z_i | x_j))]`, the aggregate posterior
/// over the batch standing in for p(z). Bounded by ln B; for a posterior that
/// separates k equally likely modes and nothing else it is ln k.
pub fn mutual_information_estimate(mean: &[f32], log_std: &[f32], z: &[f32], dim: usize) -> f64 {
    let b = z.len() / dim;
    let log_q = |i: usize, j: usize| -> f64 {
        (0..dim)
            .map(|k| {
                let (zi, m, ls) = (z[i * dim + k] as f64, mean[j * dim + k] as f64, log_std[j * dim + k] as f64);
                let t = (zi - m) / ls.exp();
                -0.5 * t * t - ls - LN_SQRT_2PI
            })
            .sum()
    };
    let mut total = 0.0;
    for i in 0..b {
        let row: Vec<f64> = (0..b).map(|j| log_q(i, j)).collect();
        let max = row.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let lse = max + row.iter().map(|v| (v - max).exp()).sum::<f64>().ln();
        total += row[i] - (lse - (b as f64).ln());
    }
    total / b as f64
}

#[cfg(test)]
mod tests {
    //! Each loss against values worked out by hand (in the comments).
    use super::*;
    use burn::tensor::{Device, TensorData};

    fn t(rows: usize, cols: usize, v: &[f32]) -> Tensor<2> {
        Tensor::from_data(TensorData::new(v.to_vec(), [rows, cols]), &Device::flex())
    }
    fn scalar(x: Tensor<1>) -> f64 {
        x.into_data().try_to_vec::<f32>().unwrap()[0] as f64
    }
    fn col(x: Tensor<2>) -> Vec<f32> {
        x.into_data().try_to_vec::<f32>().unwrap()
    }
    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-5 * (1.0 + b.abs()), "{a} != {b}");
    }

    #[test]
    fn log_prob_of_a_diagonal_gaussian() {
        // Row 0: x=(1, 0), mean 0, std 1: -0.5 - 2 ln sqrt(2 pi) = -2.337877.
        // Row 1: x=2, mean 1, log_std ln 2 (one dim used twice): z=0.5 -> 2(-0.125 - ln 2 - 0.918939) = -3.474172.
        let lp = col(gaussian_log_prob(
            t(2, 2, &[1.0, 0.0, 2.0, 2.0]),
            t(2, 2, &[0.0, 0.0, 1.0, 1.0]),
            t(2, 2, &[0.0, 0.0, 2f32.ln(), 2f32.ln()]),
        ));
        close(lp[0] as f64, -2.337877);
        close(lp[1] as f64, -3.474172);
    }

    #[test]
    fn beta_weighted_log_prob() {
        let (x, mean, log_std) = (t(1, 2, &[1.0, 0.0]), t(1, 2, &[0.0, 0.0]), t(1, 2, &[0.0, 2f32.ln()]));
        // beta 0 is the plain log-density: -0.5 - 0.918939 + (-ln 2 - 0.918939) = -3.031025.
        close(col(gaussian_log_prob_beta(x.clone(), mean.clone(), log_std.clone(), 0.0))[0] as f64, -3.031025);
        // beta 1: the second term weighted by sigma^2 = 4: -1.418939 + 4 (-1.612086) = -7.867284.
        close(col(gaussian_log_prob_beta(x, mean, log_std, 1.0))[0] as f64, -7.867284);
        // The weight is held constant: at beta 1 the gradient on a mean is the squared
        // error's, -(mu - x), whatever the std (the plain form gives -(mu - x) / sigma^2).
        let grad_on_mean = |beta: f64| {
            let d = Device::flex().autodiff();
            let m = Tensor::<2>::from_data(TensorData::new(vec![0.5f32], [1, 1]), &d).require_grad();
            let s = Tensor::<2>::from_data(TensorData::new(vec![3f32.ln()], [1, 1]), &d);
            let x = Tensor::<2>::from_data(TensorData::new(vec![2.0f32], [1, 1]), &d);
            let g = gaussian_log_prob_beta(x, m.clone(), s, beta).sum().backward();
            m.grad(&g).unwrap().into_data().try_to_vec::<f32>().unwrap()[0] as f64
        };
        close(grad_on_mean(0.0), 1.5 / 9.0);
        close(grad_on_mean(1.0), 1.5);
        close(grad_on_mean(0.5), 1.5 / 3.0);
    }

    #[test]
    fn critic_target_and_td_loss() {
        // y = r + 0.9 (1 - d) min(q1', q2'): (1 + 0.9*2, 0.5 + 0) = (2.8, 0.5).
        let y = critic_target(t(2, 1, &[1.0, 0.5]), t(2, 1, &[1.0, 0.0]), t(2, 1, &[2.0, 7.0]), t(2, 1, &[3.0, -1.0]), 0.9);
        let yv = col(y.clone());
        close(yv[0] as f64, 2.8);
        close(yv[1] as f64, 0.5);
        // Q1 = (3, 0): errors (0.2, -0.5) -> mean 0.145; Q2 = (2.8, 1.5): (0, 1) -> 0.5. Sum 0.645.
        close(scalar(critic_loss(t(2, 1, &[3.0, 0.0]), t(2, 1, &[2.8, 1.5]), y)), 0.645);
    }

    #[test]
    fn advantage_and_weights() {
        // min(1, 2) - min(0.5, 3) = 0.5; min(-1, 0) - min(1, 1) = -2.
        let a = advantage(t(2, 1, &[1.0, -1.0]), t(2, 1, &[2.0, 0.0]), t(2, 1, &[0.5, 1.0]), t(2, 1, &[3.0, 1.0]));
        let av = col(a.clone());
        close(av[0] as f64, 0.5);
        close(av[1] as f64, -2.0);
        // alpha 1/3: exp(1.5) = 4.481689, exp(-6) = 0.002479; clamp 100 untouched.
        let w = col(advantage_weight(a, 1.0 / 3.0, 100.0));
        close(w[0] as f64, 1.5f64.exp());
        close(w[1] as f64, (-6f64).exp());
        // A huge advantage overflows exp and clamps at the bound.
        let w = col(advantage_weight(t(1, 1, &[1000.0]), 1.0, 100.0));
        assert_eq!(w[0], 100.0);
        // Normalised, alpha 1: exp(0), exp(-1) over their mean (1 + e^-1) / 2, the
        // same for advantages shifted by -500 (plain weights would all be 0 there).
        for shift in [0.0, -500.0] {
            let w = col(advantage_weight_normalized(t(2, 1, &[1.0 + shift, shift]), 1.0, 100.0));
            let mean = (1.0 + (-1f64).exp()) / 2.0;
            close(w[0] as f64, 1.0 / mean);
            close(w[1] as f64, (-1f64).exp() / mean);
        }
        // Then clamped: 4 equal-but-one weights, the large one at the bound 2.
        let w = col(advantage_weight_normalized(t(4, 1, &[10.0, 0.0, 0.0, 0.0]), 1.0, 2.0));
        assert_eq!(w[0], 2.0);
    }

    #[test]
    fn weighted_log_likelihood_losses() {
        // -mean(w * logp) = -(2 * -1 + 0.5 * -4) / 2 = 2.
        close(scalar(policy_loss_eq34(t(2, 1, &[2.0, 0.5]), t(2, 1, &[-1.0, -4.0]))), 2.0);
        close(scalar(posterior_loss_eq23(t(2, 1, &[1.0, 3.0]), t(2, 1, &[0.5, -1.0]))), 1.25);
    }

    #[test]
    fn likelihood_mi_and_init_losses() {
        // mean of (1, 4, 0, 1) = 1.5.
        close(scalar(likelihood_loss(t(2, 2, &[1.0, 2.0, 0.0, 1.0]), t(2, 2, &[0.0, 0.0, 0.0, 0.0]))), 1.5);
        // rows: (1-0)^2 + (2-0)^2 = 5; (0-1)^2 + (1-1)^2 = 1 -> mean 3.
        close(scalar(mutual_information_loss_eq12(t(2, 2, &[1.0, 2.0, 0.0, 1.0]), t(2, 2, &[0.0, 0.0, 1.0, 1.0]))), 3.0);
        // KL(N(1, e^2) || N(0,1)) per dim = 0.5 (1 + e^2 - 2 - 1) = 0.5 (e^2 - 2): one sample, one dim.
        let e2 = 1f64.exp().powi(2);
        close(scalar(kl_to_standard_normal(t(1, 1, &[1.0]), t(1, 1, &[1.0]))), 0.5 * (e2 - 2.0));
        // init loss = mse + w * 2 KL / D with D = 2: 0.5 + 0.5 * 2 * 0.5 (e^2 - 2) / 2.
        let l = inference_init_loss(t(1, 2, &[1.0, 0.0]), t(1, 2, &[0.0, 0.0]), t(1, 1, &[1.0]), t(1, 1, &[1.0]), 0.5);
        close(scalar(l), 0.5 + 0.5 * (e2 - 2.0) / 2.0);
    }

    #[test]
    fn mutual_information_estimate_of_separated_and_identical_posteriors() {
        // Four far-apart, sharp posteriors, each z at its own mean: the estimate is ln 4.
        let mean = [0.0f32, 10.0, 20.0, 30.0];
        let log_std = [-3.0f32; 4];
        close(mutual_information_estimate(&mean, &log_std, &mean, 1), 4f64.ln());
        // All posteriors the same: nothing is encoded, the estimate is 0.
        let same = [1.0f32; 4];
        close(mutual_information_estimate(&same, &[0.0; 4], &[0.3, -1.0, 2.0, 0.0], 1), 0.0);
    }
}
