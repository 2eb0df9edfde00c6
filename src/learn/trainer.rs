//! DLDL training, Algorithm 1 of the supplement ("Joint Training via AWAC"), in one file.
//!
//! Step `t` of a run is either an inference-network initialisation step
//! (`t < init_steps`, the T_init phase) or one iteration of Algorithm 1's loop.
//! Every random draw of step `t` comes from a generator seeded by `(seed, t)`, so a
//! run resumed from a checkpoint at step `t` continues bit for bit.

use anyhow::{bail, Result};
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::adam::Adam;
use super::config::TrainConfig;
use super::data::{Batch, TrainingData};
use super::losses::*;
use super::nets::{Gaussian, GaussianOut, Mlp};
use super::params::soft_update;

/// Sizes of s, a and z.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims {
    pub state: usize,
    pub action: usize,
    pub latent: usize,
}

/// The five networks of Algorithm 1 (lines 1-2) plus the target copies.
#[derive(Module, Debug, Default)]
pub struct Networks {
    /// pi(a | s, z)
    pub policy: Gaussian,
    /// Q1, Q2 (s, a, z)
    pub q1: Mlp,
    pub q2: Mlp,
    /// q_Theta(z | s, a)
    pub posterior: Gaussian,
    /// l_Theta(s, a | z): decodes z to [s, a]
    pub likelihood: Mlp,
}

/// Soft-updated copies (inner backend, never differentiated).
#[derive(Module, Debug, Default)]
pub struct Targets {
    pub policy: Gaussian,
    pub q1: Mlp,
    pub q2: Mlp,
}

/// One Adam state per (network, learning rate): line 13 updates the policy too, at
/// the L_I learning rate, with its own moments (as a separate parameter group would).
#[derive(Clone, Debug, PartialEq)]
pub struct Optimizers {
    pub policy: Adam,
    pub q1: Adam,
    pub q2: Adam,
    pub posterior: Adam,
    pub likelihood: Adam,
    pub policy_mi: Adam,
}

/// What one step measured. `NaN` where the step did not compute it.
#[derive(Clone, Debug, PartialEq)]
pub struct StepMetrics {
    pub step: usize,
    pub init: bool,
    /// Whether this main-loop step updated the policy and the inference networks (lines 10-13).
    pub policy_step: bool,
    /// T_init's `inference_init_loss`.
    pub loss_init: f64,
    /// Lines 7-9: both critics' TD error.
    pub loss_critic: f64,
    /// Eq. (34), line 12.
    pub loss_policy: f64,
    /// Eq. (23), line 13.
    pub loss_posterior: f64,
    /// L_l, line 13.
    pub loss_likelihood: f64,
    /// L_I, Eq. (12), before its weight lambda_mi.
    pub loss_mi: f64,
    pub q_mean: f64,
    pub advantage_mean: f64,
    pub advantage_max: f64,
    /// W_pi, Eq. (30).
    pub w_pi_mean: f64,
    pub w_pi_max: f64,
    /// Fraction of W_pi at the clamp.
    pub w_pi_clamped: f64,
    /// W_q, Eq. (19).
    pub w_q_mean: f64,
    pub w_q_max: f64,
    /// Mean posterior standard deviation.
    pub posterior_std: f64,
    /// Mean KL(q(z | s, a) || N(0, I)) in nats over the batch: how far the posterior has
    /// gone from the prior (Algorithm 1's main loop does not hold it there;
    /// `posterior_kl_weight` adds `weight * 2 KL / dim([s, a])` to line 13).
    pub kl_prior: f64,
    /// Minibatch mutual-information estimate I(z; s, a) in nats (see `losses`).
    pub mi_estimate: f64,
}

impl StepMetrics {
    pub(crate) fn new(step: usize, init: bool) -> Self {
        let n = f64::NAN;
        Self {
            step,
            init,
            policy_step: false,
            loss_init: n,
            loss_critic: n,
            loss_policy: n,
            loss_posterior: n,
            loss_likelihood: n,
            loss_mi: n,
            q_mean: n,
            advantage_mean: n,
            advantage_max: n,
            w_pi_mean: n,
            w_pi_max: n,
            w_pi_clamped: n,
            w_q_mean: n,
            w_q_max: n,
            posterior_std: n,
            kl_prior: n,
            mi_estimate: n,
        }
    }

    /// The metric columns' names, in order.
    pub fn column_names() -> Vec<&'static str> {
        Self::new(0, false).columns().into_iter().map(|(n, _)| n).collect()
    }

    /// Sets every column from `values`, in `columns()` order.
    pub fn set_columns(&mut self, values: &[f64]) {
        let fields = [
            &mut self.loss_init,
            &mut self.loss_critic,
            &mut self.loss_policy,
            &mut self.loss_posterior,
            &mut self.loss_likelihood,
            &mut self.loss_mi,
            &mut self.q_mean,
            &mut self.advantage_mean,
            &mut self.advantage_max,
            &mut self.w_pi_mean,
            &mut self.w_pi_max,
            &mut self.w_pi_clamped,
            &mut self.w_q_mean,
            &mut self.w_q_max,
            &mut self.posterior_std,
            &mut self.kl_prior,
            &mut self.mi_estimate,
        ];
        assert_eq!(fields.len(), values.len(), "one value per column");
        for (f, v) in fields.into_iter().zip(values) {
            *f = *v;
        }
    }

    /// Column names and values, for CSV rows and Rerun plots.
    pub fn columns(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("loss_init", self.loss_init),
            ("loss_critic", self.loss_critic),
            ("loss_policy", self.loss_policy),
            ("loss_posterior", self.loss_posterior),
            ("loss_likelihood", self.loss_likelihood),
            ("loss_mi", self.loss_mi),
            ("q_mean", self.q_mean),
            ("advantage_mean", self.advantage_mean),
            ("advantage_max", self.advantage_max),
            ("w_pi_mean", self.w_pi_mean),
            ("w_pi_max", self.w_pi_max),
            ("w_pi_clamped", self.w_pi_clamped),
            ("w_q_mean", self.w_q_mean),
            ("w_q_max", self.w_q_max),
            ("posterior_std", self.posterior_std),
            ("kl_prior", self.kl_prior),
            ("mi_estimate", self.mi_estimate),
        ]
    }
}

/// The whole training state: networks, targets, optimizer moments and the step count.
pub struct Dldl {
    pub config: TrainConfig,
    pub dims: Dims,
    /// Autodiff device the trained networks live on.
    pub device: Device,
    pub nets: Networks,
    pub targets: Targets,
    pub optim: Optimizers,
    /// Steps taken (initialisation and main loop together).
    pub step: usize,
    /// When set, seconds spent in each part of the main loop accumulate here (`dldl bench train`).
    pub profile: Option<Vec<(&'static str, f64)>>,
}

impl Dldl {
    /// Algorithm 1, lines 1-2: fresh networks from the config's seed; targets start as copies.
    pub fn new(config: TrainConfig, dims: Dims, device: &Device) -> Self {
        let device = device.clone().autodiff();
        let c = &config;
        let (s, a, z) = (dims.state, dims.action, dims.latent);
        let seed = |k: u64| c.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(k);
        let nets = Networks {
            policy: Gaussian::new(s + z, a, c.policy_hidden, c.policy_layers, seed(1), &device),
            q1: Mlp::new(s + a + z, 1, c.critic_hidden, c.critic_layers, seed(2), &device),
            q2: Mlp::new(s + a + z, 1, c.critic_hidden, c.critic_layers, seed(3), &device),
            posterior: Gaussian::new(s + a, z, c.posterior_hidden, c.posterior_layers, seed(4), &device),
            likelihood: Mlp::new(z, s + a, c.likelihood_hidden, c.likelihood_layers, seed(5), &device),
        };
        // `valid()` is the same parameters on the inner backend, without autodiff.
        let targets = Targets { policy: nets.policy.valid(), q1: nets.q1.valid(), q2: nets.q2.valid() };
        let adam = || Adam::new(c.adam_beta1, c.adam_beta2, c.adam_eps);
        let optim = Optimizers { policy: adam(), q1: adam(), q2: adam(), posterior: adam(), likelihood: adam(), policy_mi: adam() };
        Self { config, dims, device, nets, targets, optim, step: 0, profile: None }
    }

    /// Total steps of a run: T_init plus the main loop.
    pub fn total_steps(&self) -> usize {
        self.config.init_steps + self.config.steps
    }

    /// One step: T_init phase first, then Algorithm 1's loop. `full_metrics` adds the
    /// O(B^2) mutual-information estimate.
    pub fn train_step(&mut self, data: &TrainingData, full_metrics: bool) -> Result<StepMetrics> {
        let t = self.step;
        let mut rng = ChaCha8Rng::seed_from_u64(step_seed(self.config.seed, t as u64));
        // Algorithm 1, line 4: a mini-batch from D.
        let idx: Vec<usize> = (0..self.config.batch_size).map(|_| rng.random_range(0..data.len)).collect();
        let batch = data.batch(&idx, &self.device.clone().inner());
        let metrics = if t < self.config.init_steps {
            self.init_step(&batch, &mut rng, full_metrics)
        } else {
            self.main_step(&batch, &mut rng, full_metrics)
        };
        for (name, v) in metrics.columns() {
            if computed(name, &metrics, self.config.latent_free) && !v.is_finite() {
                bail!("step {t}: {name} is {v} (the networks diverged; lower the learning rates or check the data)");
            }
        }
        self.step += 1;
        Ok(metrics)
    }

    /// T_init: the posterior and likelihood alone, as a VAE on [s, a].
    fn init_step(&mut self, b: &Batch, rng: &mut ChaCha8Rng, full_metrics: bool) -> StepMetrics {
        let c = &self.config;
        let mut m = StepMetrics::new(self.step, true);
        let sa = Tensor::cat(vec![b.state.clone(), b.action.clone()], 1);
        let q = self.nets.posterior.forward(sa.clone(), c.log_std_min, c.log_std_max);
        let eps = self.normal(rng, self.dims.latent);
        let z = q.sample(eps);
        let reconstruction = self.nets.likelihood.forward(z.clone());
        let loss = inference_init_loss(reconstruction, sa, q.mean.clone(), q.log_std.clone(), c.init_kl_weight);
        m.loss_init = scalar(&loss);
        let grads = loss.backward();
        let (lr_q, lr_l) = (c.lr_posterior, c.lr_likelihood);
        self.nets.posterior = self.optim.posterior.step(std::mem::take(&mut self.nets.posterior), &grads, lr_q);
        self.nets.likelihood = self.optim.likelihood.step(std::mem::take(&mut self.nets.likelihood), &grads, lr_l);
        posterior_metrics(&mut m, &q, &z.inner(), full_metrics);
        m
    }

    /// Algorithm 1, lines 5-13.
    fn main_step(&mut self, b: &Batch, rng: &mut ChaCha8Rng, full_metrics: bool) -> StepMetrics {
        let c = self.config.clone();
        let n = c.batch_size;
        let mut m = StepMetrics::new(self.step, false);
        let mut clock = std::time::Instant::now();
        let update_policy = (self.step - c.init_steps).is_multiple_of(c.policy_update_every);
        let (std_min, std_max) = (c.log_std_min, c.log_std_max);
        let sa = Tensor::cat(vec![b.state.clone(), b.action.clone()], 1);

        // Line 5: z ~ q(z | s, a). The posterior is unchanged until line 13, so on a
        // policy step this one differentiable pass also serves Eq. (23) and L_l.
        // AWAC (`latent_free`) holds z at 0: a zero input is a latent-free network.
        let eps_z = self.normal(rng, self.dims.latent);
        let q = if c.latent_free {
            None
        } else if update_policy {
            Some(self.nets.posterior.forward(sa.clone(), std_min, std_max))
        } else {
            Some(self.nets.posterior.valid().forward(sa.clone(), std_min, std_max))
        };
        let z_reparam = match &q {
            Some(q) => q.sample(eps_z),
            None => Tensor::zeros([n, self.dims.latent], &self.device),
        };
        let z = z_reparam.clone().inner();

        // Line 6: a' ~ pi(a' | s', z), from the target policy (Table II's policy update rate).
        let eps_next = self.normal(rng, self.dims.action);
        let next = self.targets.policy.forward(Tensor::cat(vec![b.next_state.clone(), z.clone()], 1), std_min, std_max);
        // `target_action_mean`: the mean instead (eps_next is drawn either way, so the
        // random stream, and everything else a run draws, stays the same).
        let a_next = if c.target_action_mean { next.mean } else { next.sample(eps_next) };
        let a_next = self.bound(a_next, b);

        // Line 7: y = r + gamma (1 - done) min Q'(s', a', z). Independent networks run
        // side by side (one per core: the CPU matmul kernels scale poorly past one thread
        // at these sizes: docs/benchmarks.md, "Training step").
        let x_next = Tensor::cat(vec![b.next_state.clone(), a_next, z.clone()], 1);
        let (t1, t2) = (&self.targets.q1, &self.targets.q2);
        let (q1_next, q2_next) = rayon::join(|| t1.forward(x_next.clone()), || t2.forward(x_next.clone()));
        let y = critic_target(b.reward.clone(), b.not_done.clone(), q1_next, q2_next, c.gamma);
        self.lap(&mut clock, "z, a' and critic target");

        // Lines 8-9: update Q1, Q2 on the TD error (each critic's term of `critic_loss`).
        let x = Tensor::cat(vec![b.state.clone(), b.action.clone(), z.clone()], 1);
        let update = |net: Mlp, adam: &mut Adam| {
            let q = net.forward(x.clone());
            let loss = td_loss(q.clone(), y.clone());
            let value = scalar(&loss);
            let grads = loss.backward();
            (adam.step(net, &grads, c.lr_critic), value, q.inner())
        };
        let (n1, n2) = (std::mem::take(&mut self.nets.q1), std::mem::take(&mut self.nets.q2));
        let (o1, o2) = (&mut self.optim.q1, &mut self.optim.q2);
        let ((n1, l1, q1), (n2, l2, _)) = rayon::join(|| update(n1, o1), || update(n2, o2));
        self.nets.q1 = n1;
        self.nets.q2 = n2;
        m.loss_critic = l1 + l2;
        m.q_mean = scalar(&q1.mean());
        self.lap(&mut clock, "critic update");

        // Lines 10-13 run on every `policy_update_every`-th step only, as in the PyTorch
        // yardstick (line 13 updates pi too; README, "Deviations").
        if !update_policy {
            if let Some(q) = &q {
                posterior_metrics(&mut m, q, &z, full_metrics);
            }
            return m;
        }
        m.policy_step = true;

        // Line 10: A = min Q(s, a, z) - min Q(s, a_pi, z), a_pi ~ pi(. | s, z), with the
        // updated critics; the data and policy actions go through in one batch.
        let sz = Tensor::cat(vec![b.state.clone(), z.clone()], 1);
        let pi = self.nets.policy.forward(sz, std_min, std_max);
        let eps_pi = self.normal(rng, self.dims.action);
        let a_pi = self.bound(pi.sample(eps_pi).inner(), b);
        let x_pi = Tensor::cat(vec![b.state.clone(), a_pi, z.clone()], 1);
        let both = Tensor::cat(vec![x, x_pi], 0);
        let (c1, c2) = (self.nets.q1.valid(), self.nets.q2.valid());
        let (q1_both, q2_both) = rayon::join(|| c1.forward(both.clone()), || c2.forward(both.clone()));
        let [q1_data, q1_pi]: [Tensor<2>; 2] = q1_both.split(n, 0).try_into().expect("two halves");
        let [q2_data, q2_pi]: [Tensor<2>; 2] = q2_both.split(n, 0).try_into().expect("two halves");
        let adv = advantage(q1_data, q2_data, q1_pi, q2_pi);

        // Line 11: W_pi (Eq. 30) and W_q (Eq. 19), clamped.
        let weight = if c.normalize_weights { advantage_weight_normalized } else { advantage_weight };
        let w_pi = weight(adv.clone(), c.alpha_pi, c.weight_max);
        let w_q = weight(adv.clone(), c.alpha_q, c.weight_max);
        weight_metrics(&mut m, &adv, &w_pi, &w_q, c.weight_max);
        self.lap(&mut clock, "advantage and weights");

        let log_pi = gaussian_log_prob_beta(b.action.clone(), pi.mean.clone(), pi.log_std.clone(), c.policy_nll_beta);
        let loss_pi = policy_loss_eq34(w_pi, log_pi);
        let Some(q) = q else {
            // AWAC: line 12 alone, then the target updates.
            m.loss_policy = scalar(&loss_pi);
            let grads = loss_pi.backward();
            self.nets.policy = self.optim.policy.step(std::mem::take(&mut self.nets.policy), &grads, c.lr_policy);
            self.soft_update_targets();
            return m;
        };

        // Line 12 and the posterior and likelihood terms of line 13 share no parameters:
        // they are differentiated side by side, one per core.
        let log_q = gaussian_log_prob(z.clone(), q.mean.clone(), q.log_std.clone());
        let loss_post = posterior_loss_eq23(w_q, log_q);
        let (policy, policy_adam) = (std::mem::take(&mut self.nets.policy), &mut self.optim.policy);
        let likelihood = &self.nets.likelihood;
        let ((policy, l_pi), (grads_ql, l_q, l_l)) = rayon::join(
            // Line 12: update pi with L_pi, Eq. (34).
            || {
                let value = scalar(&loss_pi);
                let grads = loss_pi.backward();
                (policy_adam.step(policy, &grads, c.lr_policy), value)
            },
            // Line 13, L_q + L_l (and, with `posterior_kl_weight`, T_init's KL to the prior).
            || {
                let data_dim = sa.dims()[1];
                let loss_lik = likelihood_loss(likelihood.forward(z_reparam), sa);
                let (l_q, l_l) = (scalar(&loss_post), scalar(&loss_lik));
                let loss = loss_post + loss_lik;
                let loss = if c.posterior_kl_weight > 0.0 { loss + prior_term(q.mean.clone(), q.log_std.clone(), c.posterior_kl_weight, data_dim) } else { loss };
                (loss.backward(), l_q, l_l)
            },
        );
        self.nets.policy = policy;
        (m.loss_policy, m.loss_posterior, m.loss_likelihood) = (l_pi, l_q, l_l);
        self.lap(&mut clock, "policy update");

        // Line 13, lambda L_I, with the policy updated on line 12; then one step of q, l and
        // pi on the whole of L_q + L_l + lambda L_I (its gradient is the sum of the parts').
        let z_r = self.uniform(rng, self.dims.latent, c.mi_latent_range);
        let a_r = self.nets.policy.forward(Tensor::cat(vec![b.state.clone(), z_r.clone()], 1), std_min, std_max).mean;
        let z_back = self.nets.posterior.forward(Tensor::cat(vec![b.state.clone(), a_r], 1), std_min, std_max).mean;
        let loss_mi = mutual_information_loss_eq12(z_back, z_r);
        m.loss_mi = scalar(&loss_mi);
        let grads_mi = loss_mi.mul_scalar(c.lambda_mi).backward();
        let posterior = std::mem::take(&mut self.nets.posterior);
        self.nets.posterior = self.optim.posterior.step_sum(posterior, &[&grads_ql, &grads_mi], c.lr_posterior);
        self.nets.likelihood = self.optim.likelihood.step(std::mem::take(&mut self.nets.likelihood), &grads_ql, c.lr_likelihood);
        self.nets.policy = self.optim.policy_mi.step(std::mem::take(&mut self.nets.policy), &grads_mi, c.lr_mutual_information);
        self.lap(&mut clock, "inference update");

        self.soft_update_targets();
        self.lap(&mut clock, "target updates");
        posterior_metrics(&mut m, &q, &z, full_metrics);
        m
    }

    /// Soft target updates, at the policy's update frequency.
    fn soft_update_targets(&mut self) {
        let c = &self.config;
        self.targets.q1 = soft_update(std::mem::take(&mut self.targets.q1), &self.nets.q1, c.tau_critic);
        self.targets.q2 = soft_update(std::mem::take(&mut self.targets.q2), &self.nets.q2, c.tau_critic);
        self.targets.policy = soft_update(std::mem::take(&mut self.targets.policy), &self.nets.policy, c.tau_policy);
    }

    /// With `clamp_policy_actions`, a sampled action is held to the dataset's range.
    pub fn bound(&self, a: Tensor<2>, b: &Batch) -> Tensor<2> {
        if self.config.clamp_policy_actions {
            a.max_pair(b.action_low.clone()).min_pair(b.action_high.clone())
        } else {
            a
        }
    }

    fn lap(&mut self, clock: &mut std::time::Instant, name: &'static str) {
        if let Some(p) = &mut self.profile {
            let dt = clock.elapsed().as_secs_f64();
            match p.iter_mut().find(|(n, _)| *n == name) {
                Some(e) => e.1 += dt,
                None => p.push((name, dt)),
            }
            *clock = std::time::Instant::now();
        }
    }

    fn normal(&self, rng: &mut ChaCha8Rng, dim: usize) -> Tensor<2> {
        let n = self.config.batch_size;
        let v: Vec<f32> = (0..n * dim).map(|_| rng.sample(StandardNormal)).collect();
        Tensor::from_data(TensorData::new(v, [n, dim]), &self.device.clone().inner())
    }

    fn uniform(&self, rng: &mut ChaCha8Rng, dim: usize, range: f64) -> Tensor<2> {
        let n = self.config.batch_size;
        let r = range as f32;
        let v: Vec<f32> = (0..n * dim).map(|_| rng.random_range(-r..r)).collect();
        Tensor::from_data(TensorData::new(v, [n, dim]), &self.device.clone().inner())
    }
}

/// A distinct, well-mixed seed for every (run seed, step) pair (SplitMix64).
pub fn step_seed(seed: u64, step: u64) -> u64 {
    let mut x = seed ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Whether `name` is a loss this step computed (a NaN there is divergence, not "absent").
fn computed(name: &str, m: &StepMetrics, latent_free: bool) -> bool {
    match name {
        "loss_init" => m.init,
        "loss_critic" | "q_mean" => !m.init,
        "loss_policy" => m.policy_step,
        "loss_posterior" | "loss_likelihood" | "loss_mi" => m.policy_step && !latent_free,
        _ => false,
    }
}

fn scalar<const D: usize>(t: &Tensor<D>) -> f64 {
    t.clone().inner().into_data().try_to_vec::<f32>().expect("f32")[0] as f64
}

fn host(t: &Tensor<2>) -> Vec<f32> {
    t.clone().inner().into_data().try_to_vec::<f32>().expect("f32")
}

/// The most batch rows the mutual-information estimate is taken over (it is O(rows^2)).
const MI_ESTIMATE_ROWS: usize = 1024;

fn posterior_metrics(m: &mut StepMetrics, q: &GaussianOut, z: &Tensor<2>, full: bool) {
    let (mean, log_std) = (host(&q.mean), host(&q.log_std));
    m.posterior_std = log_std.iter().map(|v| (*v as f64).exp()).sum::<f64>() / log_std.len() as f64;
    let rows = q.mean.dims()[0];
    m.kl_prior = kl_to_standard_normal_host(&mean, &log_std) / rows as f64;
    if full {
        // Pairwise over the rows: at most the batch's first MI_ESTIMATE_ROWS (a batch of
        // 65536 took minutes a metrics row).
        let d = q.mean.dims()[1];
        let n = q.mean.dims()[0].min(MI_ESTIMATE_ROWS) * d;
        m.mi_estimate = mutual_information_estimate(&mean[..n], &log_std[..n], &host(z)[..n], d);
    }
}

/// KL(N(mean, exp(log_std)^2) || N(0, I)) summed over every row and dimension, in f64:
/// [`kl_to_standard_normal`] on the host, for the metrics.
fn kl_to_standard_normal_host(mean: &[f32], log_std: &[f32]) -> f64 {
    mean.iter().zip(log_std).map(|(&m, &l)| {
        let (m, l) = (m as f64, l as f64);
        0.5 * (m * m + (2.0 * l).exp() - 2.0 * l - 1.0)
    }).sum()
}

fn weight_metrics(m: &mut StepMetrics, adv: &Tensor<2>, w_pi: &Tensor<2>, w_q: &Tensor<2>, max: f64) {
    let (a, wp, wq) = (host(adv), host(w_pi), host(w_q));
    let mean = |v: &[f32]| v.iter().map(|x| *x as f64).sum::<f64>() / v.len() as f64;
    let maxv = |v: &[f32]| v.iter().map(|x| *x as f64).fold(f64::NEG_INFINITY, f64::max);
    m.advantage_mean = mean(&a);
    m.advantage_max = maxv(&a);
    m.w_pi_mean = mean(&wp);
    m.w_pi_max = maxv(&wp);
    m.w_pi_clamped = wp.iter().filter(|w| **w as f64 >= max).count() as f64 / wp.len() as f64;
    m.w_q_mean = mean(&wq);
    m.w_q_max = maxv(&wq);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The metric's host KL is the loss's KL (`kl_to_standard_normal`, a batch mean)
    /// summed over the rows, and 0 at the prior itself.
    #[test]
    fn the_kl_prior_metric_is_the_losses_kl() {
        let device = burn::tensor::Device::flex();
        let (mean, log_std) = (vec![0.5f32, -1.0, 2.0, 0.0, 0.1, -0.3], vec![0.0f32, -0.5, 0.7, 0.2, -2.0, 0.0]);
        let t = |v: &[f32]| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [3, 2]), &device);
        let want = kl_to_standard_normal(t(&mean), t(&log_std)).into_data().try_to_vec::<f32>().unwrap()[0] as f64 * 3.0;
        let got = kl_to_standard_normal_host(&mean, &log_std);
        assert!((got - want).abs() < 1e-5 * want, "{got} against {want}");
        assert_eq!(kl_to_standard_normal_host(&[0.0; 4], &[0.0; 4]), 0.0);
    }
}
