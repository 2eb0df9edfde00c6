//! The offline dataset as the trainer sees it: z-scored states, actions, rewards and
//! continuation flags in flat host arrays, and mini-batches drawn from them.

use anyhow::{ensure, Result};
use burn::tensor::{Device, Tensor, TensorData};

use crate::data::store::{Dataset, Layout};

/// Per-dimension z-scoring of the state, from dataset statistics (stored in checkpoints).
#[derive(Clone, Debug, PartialEq)]
pub struct Normalizer {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

/// Dimensions below this standard deviation are constant in the data: they are centred
/// but not scaled (a 1e-9 spread must not become a unit one).
const MIN_STD: f64 = 1e-6;

impl Normalizer {
    /// Mean and standard deviation over every state of the dataset.
    pub fn fit(obs: &[f32], dim: usize) -> Self {
        let n = (obs.len() / dim).max(1) as f64;
        let mut mean = vec![0f64; dim];
        for row in obs.chunks_exact(dim) {
            for (m, &x) in mean.iter_mut().zip(row) {
                *m += x as f64;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let mut var = vec![0f64; dim];
        for row in obs.chunks_exact(dim) {
            for ((v, &x), m) in var.iter_mut().zip(row).zip(&mean) {
                *v += (x as f64 - m).powi(2);
            }
        }
        let std = var.iter().map(|v| (v / n).sqrt()).map(|s| if s < MIN_STD { 1.0 } else { s }).map(|s| s as f32).collect();
        Self { mean: mean.into_iter().map(|m| m as f32).collect(), std }
    }

    pub fn apply(&self, obs: &[f32]) -> Vec<f32> {
        let dim = self.mean.len();
        let mut out = Vec::with_capacity(obs.len());
        for row in obs.chunks_exact(dim) {
            out.extend(row.iter().zip(&self.mean).zip(&self.std).map(|((x, m), s)| (x - m) / s));
        }
        out
    }
}

/// What the trainer learns from: flat row-major arrays of `len` transitions.
#[derive(Clone, Debug)]
pub struct TrainingData {
    pub layout: Layout,
    pub state_dim: usize,
    pub action_dim: usize,
    pub len: usize,
    pub norm: Normalizer,
    pub state: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_state: Vec<f32>,
    /// 0 where the episode terminated (fall or contact), 1 otherwise: a time limit
    /// is not a terminal state, so its successor still bootstraps.
    pub not_done: Vec<f32>,
    /// Dataset episode of each transition.
    pub episode: Vec<u32>,
    /// Per-dimension smallest and largest action in the dataset.
    pub action_low: Vec<f32>,
    pub action_high: Vec<f32>,
}

/// One mini-batch on the inner (no autodiff) device.
#[derive(Clone, Debug)]
pub struct Batch {
    pub state: Tensor<2>,
    pub action: Tensor<2>,
    pub reward: Tensor<2>,
    pub next_state: Tensor<2>,
    pub not_done: Tensor<2>,
    /// The dataset's action range, one row per sample.
    pub action_low: Tensor<2>,
    pub action_high: Tensor<2>,
}

/// Every value a network reads is finite and within [`crate::data::store::MAX_VALUE`]
/// (a file written by another tool, or before the writer checked it); the first that
/// is not is named by its transition (episode, step) and component.
pub fn check_values(ds: &Dataset) -> Result<()> {
    use crate::data::store::MAX_VALUE;
    let layout = ds.layout();
    let (obs, act) = (&layout.obs_names, &layout.action_names);
    let columns: [(&str, &[f32], &[String]); 4] = [("observation", &ds.obs, obs), ("action", &ds.action, act), ("next observation", &ds.next_obs, obs), ("reward", &ds.reward, &[])];
    for (name, values, names) in columns {
        if let Some(i) = values.iter().position(|x| !(x.is_finite() && x.abs() <= MAX_VALUE)) {
            let width = names.len().max(1);
            let t = i / width;
            let component = names.get(i % width).map(|n| format!(" component '{n}'")).unwrap_or_default();
            let at = match (ds.episode.get(t), ds.step.get(t)) {
                (Some(e), Some(s)) => format!(" (episode {e}, step {s})"),
                _ => String::new(),
            };
            let (value, past) = match values[i] {
                v if v.is_finite() => (format!("{v:e}"), format!(", past {MAX_VALUE:e}: no {name} is that large")),
                v => (v.to_string(), String::new()),
            };
            anyhow::bail!("the dataset's {name}{component} is {value} at transition {t}{at}{past}");
        }
    }
    Ok(())
}

impl TrainingData {
    /// From a dataset read with `data::store::read`; `norm` is fitted on it unless given
    /// (a resumed run keeps the checkpoint's).
    pub fn from_dataset(ds: &Dataset, norm: Option<Normalizer>) -> Result<Self> {
        let layout = ds.layout().clone();
        let (state_dim, action_dim, len) = (layout.obs_names.len(), layout.action_names.len(), ds.len());
        ensure!(len > 0, "the dataset has no transitions");
        check_values(ds)?;
        let norm = norm.unwrap_or_else(|| Normalizer::fit(&ds.obs, state_dim));
        ensure!(norm.mean.len() == state_dim, "normaliser has {} dimensions, the dataset's states {state_dim}", norm.mean.len());
        let mut action_low = vec![f32::INFINITY; action_dim];
        let mut action_high = vec![f32::NEG_INFINITY; action_dim];
        for row in ds.action.chunks_exact(action_dim) {
            for (k, &v) in row.iter().enumerate() {
                action_low[k] = action_low[k].min(v);
                action_high[k] = action_high[k].max(v);
            }
        }
        Ok(Self {
            action_low,
            action_high,
            state: norm.apply(&ds.obs),
            next_state: norm.apply(&ds.next_obs),
            action: ds.action.clone(),
            reward: ds.reward.clone(),
            not_done: ds.terminated.iter().map(|&t| if t { 0.0 } else { 1.0 }).collect(),
            episode: ds.episode.clone(),
            layout,
            state_dim,
            action_dim,
            len,
            norm,
        })
    }

    /// The rows `idx` as tensors on `device`.
    pub fn batch(&self, idx: &[usize], device: &Device) -> Batch {
        let rows = |src: &[f32], dim: usize| {
            let mut v = Vec::with_capacity(idx.len() * dim);
            for &i in idx {
                v.extend_from_slice(&src[i * dim..(i + 1) * dim]);
            }
            Tensor::<2>::from_data(TensorData::new(v, [idx.len(), dim]), device)
        };
        Batch {
            state: rows(&self.state, self.state_dim),
            action: rows(&self.action, self.action_dim),
            reward: rows(&self.reward, 1),
            next_state: rows(&self.next_state, self.state_dim),
            not_done: rows(&self.not_done, 1),
            action_low: Tensor::<2>::from_data(TensorData::new(self.action_low.repeat(idx.len()), [idx.len(), self.action_dim]), device),
            action_high: Tensor::<2>::from_data(TensorData::new(self.action_high.repeat(idx.len()), [idx.len(), self.action_dim]), device),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalizer_z_scores_and_leaves_constants_unscaled() {
        let obs = [1.0f32, 5.0, 3.0, 5.0];
        let n = Normalizer::fit(&obs, 2);
        assert_eq!(n.mean, vec![2.0, 5.0]);
        assert_eq!(n.std, vec![1.0, 1.0], "the second dimension is constant");
        assert_eq!(n.apply(&obs), vec![-1.0, 0.0, 1.0, 0.0]);
        let n = Normalizer::fit(&[0.0, 4.0], 1);
        assert_eq!((n.mean[0], n.std[0]), (2.0, 2.0));
    }

    /// The critic bootstraps through a time limit and not through a fall: the mask is
    /// `terminated`'s, not `done`'s (which ends both episodes).
    #[test]
    fn a_time_limit_bootstraps_and_a_fall_does_not() {
        let layout = crate::data::Layout { robot: "synthetic".into(), task: "t".into(), control_hz: 50.0, obs_names: vec!["s".into()], action_names: vec!["a".into()], physics: None };
        // Episode 0 runs 3 steps to its time limit, episode 1 falls at its 2nd.
        let (episode, done, terminated) = (vec![0, 0, 0, 1, 1], vec![false, false, true, false, true], vec![false, false, false, false, true]);
        let ds = Dataset {
            layout: Some(layout),
            step: vec![0, 1, 2, 0, 1],
            obs: vec![0.0, 1.0, 2.0, 3.0, 4.0],
            next_obs: vec![1.0, 2.0, 3.0, 4.0, 5.0],
            action: vec![0.1; 5],
            reward: vec![1.0; 5],
            episode,
            done,
            terminated,
            ..Default::default()
        };
        assert_eq!(TrainingData::from_dataset(&ds, None).unwrap().not_done, vec![1.0, 1.0, 1.0, 1.0, 0.0]);
    }
}
