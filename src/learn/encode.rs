//! The latent library: each dataset episode's posterior mean latent, beside the gait
//! style that produced it (what the lab and the evaluation pick behaviours from).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, ensure, Context, Result};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::checkpoint::Checkpoint;
use super::nets::Gaussian;
use crate::control::poe;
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

/// The largest latent (or posterior std) component a library holds, in size: the prior is
/// N(0, I) and the shipped libraries' largest is 74 (g1-open's), so this leaves room for
/// any trained posterior. A finite 1e30 in a library was taken, and every step of it
/// fell back to Phi, with no word.
pub const MAX_LATENT: f32 = 1e4;

impl EpisodeLatent {
    /// Why this entry is no library's (of `d`-dim latents), if it is not: its latent of
    /// another size, or a component of it or of its std not finite, past [`MAX_LATENT`],
    /// or (the std) negative.
    pub fn unusable(&self, d: usize) -> Option<String> {
        if self.latent.len() != d {
            return Some(format!("has {} values, the library says latent_dim {d}", self.latent.len()));
        }
        let bad = |v: &f32| !(v.is_finite() && v.abs() <= MAX_LATENT);
        if let Some(v) = self.latent.iter().find(|v| bad(v)) {
            return Some(format!("has a latent component {v:e}: not finite or past {MAX_LATENT:e}, where no posterior mean lies"));
        }
        if let Some(v) = self.latent_std.iter().find(|v| bad(v) || **v < 0.0) {
            return Some(format!("has a posterior std {v:e}: not a number from 0 to {MAX_LATENT:e}"));
        }
        None
    }
}

/// All episodes of a dataset, encoded by one checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LatentLibrary {
    pub checkpoint: String,
    pub dataset: String,
    pub robot: String,
    pub latent_dim: usize,
    /// [`Checkpoint::policy_id`] of the policy it was encoded for: a library left
    /// beside a model retrained at the same path is refused. None in libraries made
    /// before 2026-12-24 (not checked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy_id: Option<String>,
    /// Mean |mu_pi(s, mu_q(s, a)) - a| over the dataset (action units): how closely the
    /// policy reproduces the data given each transition's own latent.
    #[serde(default)]
    pub policy_fit: f64,
    /// The policy on the dataset's states given each episode's library latent.
    #[serde(default)]
    pub library_fit: Option<LatentFit>,
    /// The same with one random latent z ~ U(-1, 1)^d per episode (what `eval --latents random` draws).
    #[serde(default)]
    pub random_fit: Option<LatentFit>,
    /// Share of transitions whose data action has a component within [`AT_LIMIT`] of a
    /// joint limit (Phi drives a joint to its limit there); None without limits.
    #[serde(default)]
    pub data_at_limits: Option<f64>,
    pub episodes: Vec<EpisodeLatent>,
}

/// How the policy's mean acts on the dataset's own states with a given latent per episode:
/// open loop, on the data, so it says before any rollout how often the fused execution
/// would fall back to Phi for leaving the joint limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LatentFit {
    /// Mean |mu_pi(s, z) - a| over the dataset (action units).
    pub fit: f64,
    /// Share of transitions where mu_pi(s, z) has a component outside the joint limits;
    /// None without limits.
    pub outside_limits: Option<f64>,
}

/// Joint limits in action units (lower, upper), in the dataset's action order.
pub type ActionLimits = (Vec<f64>, Vec<f64>);

/// How close to a joint limit (action units) a data action counts as at it.
pub const AT_LIMIT: f64 = 0.02;

/// Seed of the random latents of [`LatentLibrary::random_fit`].
const RANDOM_FIT_SEED: u64 = 0;

/// Rows per posterior pass.
const CHUNK: usize = 4096;

/// How to make the latent library the model at `model` lacks: `dldl encode` it, or for
/// an exported model (which encode refuses) its training checkpoint, exported again.
pub fn how_to_encode(model: &Path, acting_only: bool) -> String {
    if acting_only {
        format!("{} is an exported model: `dldl encode` its training checkpoint, then `dldl export` it again, which brings the library along", model.display())
    } else {
        format!("run `dldl encode --checkpoint {} --dataset ITS_DATASET.mcap`", model.display())
    }
}

/// Encodes every episode of `dataset` with the checkpoint's posterior, then measures the
/// policy on the data with those latents and with random ones (`limits`: the joint limits
/// in action units, to count where the policy's mean leaves them).
pub fn encode(ckpt: &Checkpoint, dataset: &Dataset, names: (&Path, &Path), limits: Option<&ActionLimits>, device: &Device) -> Result<LatentLibrary> {
    ckpt.check_layout(dataset.layout(), names.0).with_context(|| format!("dataset {}", names.1.display()))?;
    // The posterior reads a step's transition at the rate it was trained on (the gait
    // clock, the action's change per step): another rate's latents would mean nothing.
    let (have, want) = (dataset.layout().control_hz, ckpt.layout.control_hz);
    ensure!(have == want, "{}: its steps are at {have} Hz, checkpoint {} was trained on steps at {want} Hz; encode a dataset collected at --control-hz {want}", names.1.display(), names.0.display());
    super::data::check_values(dataset).with_context(|| format!("{}", names.1.display()))?;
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
        crate::interrupt::check()?;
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
    let library: Vec<Vec<f32>> = (0..n_ep).map(|i| sum_mean[i].iter().map(|v| (v / count[i].max(1) as f64) as f32).collect()).collect();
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
                latent: library[i].clone(),
                latent_std: sum_std[i].iter().map(|v| (v / n) as f32).collect(),
            }
        })
        .collect::<Vec<EpisodeLatent>>();
    let row_episode: Vec<Option<usize>> = dataset.episode.iter().map(|e| index.get(e).copied()).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(RANDOM_FIT_SEED);
    let random: Vec<Vec<f32>> = (0..n_ep).map(|_| super::random_latent(&mut rng, z_dim)).collect();
    let fit_of = |latents: &[Vec<f32>]| fit_with_latents(ckpt, &policy, &states, dataset, &row_episode, latents, limits, device);
    let data_at_limits = limits.map(|lim| share(dataset.action.chunks_exact(a_dim).map(|a| near_limit(a, lim, AT_LIMIT))));
    // Finite weights can still overflow: a library of NaN latents is not one.
    if let Some((e, why)) = episodes.iter().find_map(|e| Some((e, e.unusable(z_dim)?))) {
        bail!("{}: the posterior's latent for episode {} {why} ({:?}, std {:?}): no library written", names.0.display(), e.episode, e.latent, e.latent_std);
    }
    let policy_fit = fit_sum / fit_n.max(1) as f64;
    let (library_fit, random_fit) = (fit_of(&library)?, fit_of(&random)?);
    if ![policy_fit, library_fit.fit, random_fit.fit].iter().all(|v| v.is_finite()) {
        bail!("{}: the policy's mean is not finite on this dataset (fits {policy_fit}, {}, {}): no library written", names.0.display(), library_fit.fit, random_fit.fit);
    }
    Ok(LatentLibrary {
        library_fit: Some(library_fit),
        random_fit: Some(random_fit),
        data_at_limits,
        policy_fit,
        checkpoint: names.0.display().to_string(),
        dataset: names.1.display().to_string(),
        robot: ckpt.layout.robot.clone(),
        latent_dim: z_dim,
        policy_id: Some(ckpt.policy_id()),
        episodes,
    })
}

/// [`LatentFit`] of the policy's mean on every transition whose episode has a latent.
#[allow(clippy::too_many_arguments)]
fn fit_with_latents(ckpt: &Checkpoint, policy: &Gaussian, states: &[f32], dataset: &Dataset, row_episode: &[Option<usize>], latents: &[Vec<f32>], limits: Option<&ActionLimits>, device: &Device) -> Result<LatentFit> {
    let (s_dim, a_dim, z_dim) = (ckpt.dims.state, ckpt.dims.action, ckpt.dims.latent);
    let rows: Vec<(usize, usize)> = row_episode.iter().enumerate().filter_map(|(r, e)| e.map(|e| (r, e))).collect();
    let (mut abs_sum, mut outside) = (0f64, Vec::with_capacity(rows.len()));
    for chunk in rows.chunks(CHUNK) {
        crate::interrupt::check()?;
        let mut x = Vec::with_capacity(chunk.len() * (s_dim + z_dim));
        for &(r, e) in chunk {
            x.extend_from_slice(&states[r * s_dim..(r + 1) * s_dim]);
            x.extend_from_slice(&latents[e]);
        }
        let x = Tensor::<2>::from_data(TensorData::new(x, [chunk.len(), s_dim + z_dim]), device);
        let mu = policy.forward(x, ckpt.config.log_std_min, ckpt.config.log_std_max).mean.into_data().try_to_vec::<f32>().expect("f32");
        for (&(r, _), m) in chunk.iter().zip(mu.chunks_exact(a_dim)) {
            let a = &dataset.action[r * a_dim..(r + 1) * a_dim];
            abs_sum += m.iter().zip(a).map(|(p, t)| (p - t).abs() as f64).sum::<f64>();
            if let Some((lower, upper)) = limits {
                let m: Vec<f64> = m.iter().map(|&v| v as f64).collect();
                outside.push(poe::within_bounds(&m, lower, upper).is_err());
            }
        }
    }
    Ok(LatentFit { fit: abs_sum / (rows.len() * a_dim).max(1) as f64, outside_limits: limits.map(|_| share(outside.into_iter())) })
}

/// Whether a component of `a` lies within `tol` of (or past) its joint limit.
fn near_limit(a: &[f32], (lower, upper): &ActionLimits, tol: f64) -> bool {
    a.iter().zip(lower.iter().zip(upper)).any(|(&v, (lo, hi))| (v as f64) < lo + tol || (v as f64) > hi - tol)
}

/// Share of `true` in `flags` (0 when empty).
fn share(flags: impl Iterator<Item = bool>) -> f64 {
    let (mut yes, mut n) = (0usize, 0usize);
    for f in flags {
        yes += f as usize;
        n += 1;
    }
    yes as f64 / n.max(1) as f64
}

impl LatentLibrary {
    /// The first entry whose episode ran its whole length (to its time limit, with no
    /// fall or contact, or to the end of an imported log).
    pub fn first_whole_episode(&self) -> Option<usize> {
        self.episodes.iter().position(|e| crate::data::messages::ran_its_length(&e.termination))
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        write_atomic(path, &serde_json::to_string_pretty(self)?)
    }

    /// Written beside `path`, to be put in place with the model it goes with.
    pub fn stage(&self, path: &Path) -> Result<crate::fsutil::Staged> {
        crate::fsutil::stage(path, serde_json::to_string_pretty(self)?)
    }

    /// The library at `path` (beside `model`, read as `ck`), which must be of its robot,
    /// hold latents of its size and, when the library says, come from its policy.
    pub fn load_for(path: &Path, model: &Path, ck: &Checkpoint) -> Result<Self> {
        let (robot, latent_dim) = (ck.layout.robot.as_str(), ck.dims.latent);
        let lib = Self::load(path)?;
        ensure!(lib.robot == robot, "{}: a library of robot {}, but {} is {robot}'s", path.display(), lib.robot, model.display());
        ensure!(lib.latent_dim == latent_dim, "{}: {}-dim latents, but {} takes {latent_dim}", path.display(), lib.latent_dim, model.display());
        if let Some(id) = &lib.policy_id {
            let have = ck.policy_id();
            ensure!(
                *id == have,
                "{}: encoded for another policy (id {id}) than {}'s ({have}): retrained since? Run `dldl encode` with its training checkpoint again",
                path.display(),
                model.display()
            );
        }
        // A library copied beside another model of the same robot and size fits it in
        // shape only; a renamed copy of its own model is fine, so this is said, not refused.
        let name = |p: &Path| p.file_name().map(|n| n.to_string_lossy().to_string());
        if name(Path::new(&lib.checkpoint)) != name(model) {
            log::warn!("{}: encoded with {}, used with {} (another model's latents mean something else to it)", path.display(), lib.checkpoint, model.display());
        }
        Ok(lib)
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read latent library {}", path.display()))?;
        let lib: Self = serde_json::from_str(&text).with_context(|| format!("{}: not a latent library", path.display()))?;
        let d = lib.latent_dim;
        if let Some((i, e, why)) = lib.episodes.iter().enumerate().find_map(|(i, e)| Some((i, e, e.unusable(d)?))) {
            bail!("latent library {}: entry {i} (episode {}) {why}", path.display(), e.episode);
        }
        Ok(lib)
    }
}
