//! The latent library: each dataset episode's posterior mean latent, beside the gait
//! style that produced it (what the lab and the evaluation pick behaviours from).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::checkpoint::Checkpoint;
use crate::data::store::Dataset;
use crate::fsutil::write_atomic;

/// One episode's latent.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeLatent {
    pub episode: u32,
    pub task: String,
    pub seed: u64,
    pub steps: u32,
    pub termination: String,
    /// Gait style parameters the episode was collected with.
    pub style: BTreeMap<String, f64>,
    /// Mean over the episode's transitions of the posterior mean mu_q(s, a).
    pub latent: Vec<f32>,
    /// Mean over the episode of the posterior standard deviation.
    pub latent_std: Vec<f32>,
}

/// All episodes of a dataset, encoded by one checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LatentLibrary {
    pub checkpoint: String,
    pub dataset: String,
    pub robot: String,
    pub latent_dim: usize,
    /// Mean |mu_pi(s, mu_q(s, a)) - a| over the dataset (action units): how closely the
    /// policy reproduces the data given each transition's own latent.
    #[serde(default)]
    pub policy_fit: f64,
    pub episodes: Vec<EpisodeLatent>,
}

/// Rows per posterior pass.
const CHUNK: usize = 4096;

/// Encodes every episode of `dataset` with the checkpoint's posterior.
pub fn encode(ckpt: &Checkpoint, dataset: &Dataset, names: (&Path, &Path), device: &Device) -> Result<LatentLibrary> {
    ckpt.check_layout(dataset.layout(), names.0)?;
    let posterior = ckpt.posterior(device)?;
    let (s_dim, a_dim, z_dim) = (ckpt.dims.state, ckpt.dims.action, ckpt.dims.latent);
    let states = ckpt.norm.apply(&dataset.obs);
    let n_ep = dataset.episodes.len();
    let index: BTreeMap<u32, usize> = dataset.episodes.iter().enumerate().map(|(i, e)| (e.episode, i)).collect();
    let policy = ckpt.policy(device)?;
    let (mut fit_sum, mut fit_n) = (0f64, 0usize);
    let mut sum_mean = vec![vec![0f64; z_dim]; n_ep];
    let mut sum_std = vec![vec![0f64; z_dim]; n_ep];
    let mut count = vec![0usize; n_ep];
    for start in (0..dataset.len()).step_by(CHUNK) {
        let end = (start + CHUNK).min(dataset.len());
        let rows = end - start;
        let mut x = Vec::with_capacity(rows * (s_dim + a_dim));
        for i in start..end {
            x.extend_from_slice(&states[i * s_dim..(i + 1) * s_dim]);
            x.extend_from_slice(&dataset.action[i * a_dim..(i + 1) * a_dim]);
        }
        let x = Tensor::<2>::from_data(TensorData::new(x, [rows, s_dim + a_dim]), device);
        let out = posterior.forward(x.clone(), ckpt.config.log_std_min, ckpt.config.log_std_max);
        // How well pi reproduces the data given each transition's own latent.
        let sz = Tensor::cat(vec![x.narrow(1, 0, s_dim), out.mean.clone()], 1);
        let mu_pi = policy.forward(sz, ckpt.config.log_std_min, ckpt.config.log_std_max).mean.into_data().try_to_vec::<f32>().expect("f32");
        for (r, row) in mu_pi.chunks_exact(a_dim).enumerate() {
            let a = &dataset.action[(start + r) * a_dim..(start + r + 1) * a_dim];
            fit_sum += row.iter().zip(a).map(|(p, t)| (p - t).abs() as f64).sum::<f64>();
            fit_n += a_dim;
        }
        let mean = out.mean.into_data().try_to_vec::<f32>().expect("f32");
        let log_std = out.log_std.into_data().try_to_vec::<f32>().expect("f32");
        for r in 0..rows {
            let Some(&e) = index.get(&dataset.episode[start + r]) else { continue };
            count[e] += 1;
            for k in 0..z_dim {
                sum_mean[e][k] += mean[r * z_dim + k] as f64;
                sum_std[e][k] += (log_std[r * z_dim + k] as f64).exp();
            }
        }
    }
    let episodes = dataset
        .episodes
        .iter()
        .enumerate()
        .filter(|(i, _)| count[*i] > 0)
        .map(|(i, e)| {
            let n = count[i] as f64;
            EpisodeLatent {
                episode: e.episode,
                task: e.task.clone(),
                seed: e.seed,
                steps: e.steps,
                termination: e.termination.clone(),
                style: e.style_names.iter().cloned().zip(e.style_values.iter().cloned()).collect(),
                latent: sum_mean[i].iter().map(|v| (v / n) as f32).collect(),
                latent_std: sum_std[i].iter().map(|v| (v / n) as f32).collect(),
            }
        })
        .collect();
    Ok(LatentLibrary {
        policy_fit: fit_sum / fit_n.max(1) as f64,
        checkpoint: names.0.display().to_string(),
        dataset: names.1.display().to_string(),
        robot: ckpt.layout.robot.clone(),
        latent_dim: z_dim,
        episodes,
    })
}

impl LatentLibrary {
    pub fn save(&self, path: &Path) -> Result<()> {
        write_atomic(path, &serde_json::to_string_pretty(self)?)
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read latent library {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("{}: not a latent library", path.display()))
    }
}
