//! Acting with a trained policy, one state at a time: pi(a | s, z) as host
//! matrix-vector products. A tensor library adds dispatch and allocation per layer at
//! batch 1, and its thread pool would fight the rollouts' (evaluation runs episodes in
//! parallel); this loop is the same on every thread count, so evaluation is
//! deterministic per seed whatever `--jobs`.
//!
//! At batch 1 the cost is reading the weights: the 2 x 1024 policy's 4.8 MB of f32 do
//! not fit in L2 and took 172 us per action (memory-bound, ~27 GB/s). On CPUs with
//! F16C the weights are kept as f16 (half the bytes) and widened on the fly, summing
//! in f32; README gives the measured speed and the difference to the f32 network.

use anyhow::{bail, ensure, Context, Result};

use super::checkpoint::Checkpoint;
use super::data::Normalizer;
use super::params::export;

/// One linear layer, weights row-major `[input, output]` (burn's `Linear` layout).
#[derive(Clone, Debug)]
struct Layer {
    input: usize,
    output: usize,
    /// The weights rounded to f16 values (on every CPU, so that every CPU acts as the
    /// same network: without F16C they are summed from these f32s, with the same bits);
    /// as trained in [`Policy::exact_from_checkpoint`].
    weight: Vec<f32>,
    /// The weights as f16 bits, where the CPU can widen them (F16C + AVX2).
    weight_f16: Option<Vec<u16>>,
    bias: Vec<f32>,
}

/// The policy network of a checkpoint, with its state normaliser.
#[derive(Clone, Debug)]
pub struct Policy {
    layers: Vec<Layer>,
    norm: Normalizer,
    pub state_dim: usize,
    pub latent_dim: usize,
    pub action_dim: usize,
    log_std_min: f32,
    log_std_max: f32,
    /// Trained latent-free (AWAC): z is held at 0, whatever the caller passes.
    pub latent_free: bool,
    /// The control rate of its training data (Hz): the rate it must act at.
    pub control_hz: f64,
    /// What its inputs and outputs are, in order (its training data's layout): sizes
    /// that match another robot's or order would not say it is the wrong one.
    pub obs_names: Vec<String>,
    pub action_names: Vec<String>,
}

/// Mean and variance of pi(. | s, z), per action component.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionDist {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
}

impl Policy {
    /// A run stepping at `hz` may act with it: its observations (the previous action,
    /// the gait clock) and its actions are per control step, so at another rate it
    /// sees and does something else.
    pub fn check_rate(&self, hz: f64) -> Result<()> {
        ensure!((self.control_hz - hz).abs() <= 1e-9 * hz, "the policy was trained at {} Hz control, this run steps at {hz} Hz (`--control-hz {}`)", self.control_hz, self.control_hz);
        Ok(())
    }

    /// The policy of `ckpt`; shapes are checked against the checkpoint's dimensions.
    pub fn from_checkpoint(ckpt: &Checkpoint) -> Result<Self> {
        Self::build(ckpt, false)
    }

    /// The same policy with its weights in f32 as trained (the trained network exactly;
    /// slower at batch 1): what the f16 rounding changes is measured against it.
    pub fn exact_from_checkpoint(ckpt: &Checkpoint) -> Result<Self> {
        Self::build(ckpt, true)
    }

    fn build(ckpt: &Checkpoint, exact: bool) -> Result<Self> {
        let net = ckpt.policy(&super::device("cpu")?)?;
        let params = export(&net);
        let mut layers = vec![];
        for pair in params.chunks(2) {
            ensure!(pair.len() == 2 && pair[0].0.ends_with("weight") && pair[1].0.ends_with("bias"), "policy parameters are not weight/bias pairs");
            let (w, b) = (&pair[0].1, &pair[1].1);
            ensure!(w.shape.len() == 2 && b.shape == [w.shape[1]], "policy layer {} has shapes {:?} and {:?}", pair[0].0, w.shape, b.shape);
            let halves: Vec<half::f16> = w.values.iter().map(|&v| half::f16::from_f32(v)).collect();
            // Past f16's range a weight would act as infinity: every step a fallback.
            if let Some(i) = halves.iter().position(|h| !h.is_finite()) {
                bail!("tensor `nets.policy.{}` holds {} at index {i}, past what an f16 holds (acting rounds the weights to f16)", pair[0].0, w.values[i]);
            }
            let weight_f16 = (!exact && acts_in_f16()).then(|| halves.iter().map(|h| h.to_bits()).collect());
            let weight = if exact { w.values.clone() } else { halves.iter().map(|h| h.to_f32()).collect() };
            layers.push(Layer { input: w.shape[0], output: w.shape[1], weight, weight_f16, bias: b.values.clone() });
        }
        let d = ckpt.dims;
        let first = layers.first().context("policy has no layers")?;
        ensure!(first.input == d.state + d.latent, "policy input {} is not s {} + z {}", first.input, d.state, d.latent);
        ensure!(layers.last().expect("non-empty").output == 2 * d.action, "policy output is not 2 x {} actions", d.action);
        Ok(Self {
            layers,
            norm: ckpt.norm.clone(),
            state_dim: d.state,
            latent_dim: d.latent,
            action_dim: d.action,
            log_std_min: ckpt.config.log_std_min as f32,
            log_std_max: ckpt.config.log_std_max as f32,
            latent_free: ckpt.config.latent_free,
            control_hz: ckpt.layout.control_hz,
            obs_names: ckpt.layout.obs_names.clone(),
            action_names: ckpt.layout.action_names.clone(),
        })
    }

    /// pi(. | s, z) for a raw (unnormalised) observation `obs`.
    pub fn act(&self, obs: &[f64], z: &[f32]) -> Result<ActionDist> {
        ensure!(obs.len() == self.state_dim, "policy: observation has {} values, the checkpoint expects {}", obs.len(), self.state_dim);
        ensure!(z.len() == self.latent_dim, "policy: latent has {} values, the checkpoint expects {}", z.len(), self.latent_dim);
        let mut x: Vec<f32> = Vec::with_capacity(self.state_dim + self.latent_dim);
        x.extend(obs.iter().zip(self.norm.mean.iter().zip(&self.norm.std)).map(|(&o, (m, s))| (o as f32 - m) / s));
        if self.latent_free {
            x.extend(std::iter::repeat_n(0.0, self.latent_dim));
        } else {
            x.extend_from_slice(z);
        }
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(&x);
            if i < last {
                // Not `v.max(0.0)`: that turns a NaN into 0, and a NaN must reach the
                // fallback check rather than pass as an action.
                x.iter_mut().filter(|v| **v < 0.0).for_each(|v| *v = 0.0);
            }
        }
        let (mean, log_std) = x.split_at(self.action_dim);
        Ok(ActionDist {
            mean: mean.iter().map(|&m| m as f64).collect(),
            var: log_std.iter().map(|&l| (2.0 * l.clamp(self.log_std_min, self.log_std_max) as f64).exp()).collect(),
        })
    }
}

impl Layer {
    fn forward(&self, x: &[f32]) -> Vec<f32> {
        let mut y = self.bias.clone();
        match &self.weight_f16 {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `weight_f16` is only built where `acts_in_f16()`.
            Some(w) => unsafe { axpy_rows_f16(&mut y, x, w, self.output) },
            _ => axpy_rows(&mut y, x, &self.weight, self.output),
        }
        y
    }
}

/// Whether acting holds the weights as f16 bits on this CPU (AVX2 and F16C);
/// elsewhere it sums the same f16 values held as f32.
pub fn acts_in_f16() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("f16c");
    #[allow(unreachable_code)]
    false
}

/// y += sum_i x[i] * W[i, :] with W as f16 bits, widened 8 at a time (F16C).
/// Rows whose x[i] is 0 (about half of them after a ReLU) are skipped: they add only
/// zeros, and at batch 1 reading the weights is the cost.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,f16c")]
unsafe fn axpy_rows_f16(y: &mut [f32], x: &[f32], w: &[u16], n: usize) {
    use std::arch::x86_64::*;
    let lanes = n / 8 * 8;
    for (xi, row) in x.iter().zip(w.chunks_exact(n)) {
        if *xi == 0.0 {
            continue;
        }
        let xv = _mm256_set1_ps(*xi);
        let mut j = 0;
        while j < lanes {
            // SAFETY: j + 8 <= n = row.len() = y.len().
            let h = _mm_loadu_si128(row.as_ptr().add(j) as *const __m128i);
            let prod = _mm256_mul_ps(xv, _mm256_cvtph_ps(h));
            let acc = _mm256_loadu_ps(y.as_ptr().add(j));
            _mm256_storeu_ps(y.as_mut_ptr().add(j), _mm256_add_ps(acc, prod));
            j += 8;
        }
        for k in lanes..n {
            y[k] += xi * half::f16::from_bits(row[k]).to_f32();
        }
    }
}

/// y += sum_i x[i] * W[i, :], W row-major with rows of `n`.
fn axpy_rows(y: &mut [f32], x: &[f32], w: &[f32], n: usize) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has the features the function is compiled for.
        unsafe { axpy_rows_avx2(y, x, w, n) };
        return;
    }
    axpy_rows_plain(y, x, w, n);
}

/// Zero rows skipped, as in `axpy_rows_f16`.
#[inline(always)]
fn axpy_rows_plain(y: &mut [f32], x: &[f32], w: &[f32], n: usize) {
    for (xi, row) in x.iter().zip(w.chunks_exact(n)) {
        if *xi == 0.0 {
            continue;
        }
        for (yj, wij) in y.iter_mut().zip(row) {
            // Multiply then add (no FMA), so both compilations give the same bits.
            *yj += xi * wij;
        }
    }
}

/// The same loop, compiled for AVX2 (the default target has only SSE2): 8 lanes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn axpy_rows_avx2(y: &mut [f32], x: &[f32], w: &[f32], n: usize) {
    axpy_rows_plain(y, x, w, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axpy_matches_the_definition() {
        let (x, w) = ([1.0f32, -2.0, 0.0, 0.5], [1.0f32, 2.0, 3.0, 4.0, 7.0, 9.0, 5.0, 6.0]);
        let mut y = vec![0.5f32, -0.5];
        axpy_rows(&mut y, &x, &w, 2);
        assert_eq!(y, vec![0.5 + 1.0 - 6.0 + 2.5, -0.5 + 2.0 - 8.0 + 3.0]);
    }

    /// The F16C kernel must give, bit for bit, the scalar loop's sums (zero rows skipped,
    /// a tail past the 8 lanes): acting in f16 is then the f16 network exactly.
    #[test]
    fn f16_kernel_gives_the_scalar_loops_bits() {
        if !acts_in_f16() {
            // No F16C: acting uses the f32 weights, and there is no kernel to check.
            eprintln!("f16_kernel_gives_the_scalar_loops_bits: SKIPPED, this CPU has no F16C");
            return;
        }
        let (rows, n) = (11, 21);
        let x: Vec<f32> = (0..rows).map(|i| if i % 3 == 1 { 0.0 } else { (i as f32 * 0.37).sin() * 1.7 }).collect();
        let w: Vec<u16> = (0..rows * n).map(|k| half::f16::from_f32((k as f32 * 0.61).cos() * 0.9).to_bits()).collect();
        let y0: Vec<f32> = (0..n).map(|j| (j as f32 * 0.13).sin() * 1e-3).collect();
        let mut want = y0.clone();
        for (xi, row) in x.iter().zip(w.chunks_exact(n)) {
            if *xi != 0.0 {
                want.iter_mut().zip(row).for_each(|(yj, &h)| *yj += xi * half::f16::from_bits(h).to_f32());
            }
        }
        let mut got = y0;
        // SAFETY: acts_in_f16() checked the CPU features.
        unsafe { axpy_rows_f16(&mut got, &x, &w, n) };
        assert_eq!(got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), want.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
    }
}
