//! Training configuration: Table II as the defaults of a TOML file.
//!
//! The shipped `assets/configs/dldl.toml` *is* the default (compiled in), so the
//! file and the code cannot drift apart. Unknown keys are an error, in files and
//! in `--set name=value` overrides alike.

use std::collections::BTreeSet;
use std::path::Path;

use anyhow::{bail, ensure, Context, Result};
use serde::{Deserialize, Serialize};

/// The shipped defaults (Table II plus the documented extras).
pub const DEFAULT_TOML: &str = include_str!("../../assets/configs/dldl.toml");

/// Bounds on the sizes a config may ask for (`TrainConfig::validate`).
pub const MAX_BATCH: usize = 1 << 16;
pub const MAX_WIDTH: usize = 8192;
pub const MAX_LAYERS: usize = 32;
/// The most main-loop (or T_init) iterations: a billion is weeks at Table II's sizes;
/// more is a typo (`--steps 18446744073709551614` wrapped the step count to 0).
pub const MAX_STEPS: usize = 1_000_000_000;
/// The largest `mi_latent_range` (assets/configs/dldl.toml has 2).
pub const MAX_MI_LATENT_RANGE: f64 = 1000.0;
/// The most the networks' training state may take by [`TrainConfig::estimated_bytes`]:
/// each size can be within its bound and their product still far past any memory.
pub const MAX_TRAIN_BYTES: f64 = 16.0 * (1u64 << 30) as f64;

/// The largest weight a loss term takes (`lambda_mi`, the KL weights).
pub const MAX_LOSS_WEIGHT: f64 = 1e6;

/// Every hyperparameter of the DLDL trainer. Field docs live in `assets/configs/dldl.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub seed: u64,
    pub steps: usize,
    pub init_steps: usize,
    pub batch_size: usize,
    pub latent_dim: usize,
    pub lr_policy: f64,
    pub lr_critic: f64,
    pub lr_posterior: f64,
    pub lr_likelihood: f64,
    pub lr_mutual_information: f64,
    pub gamma: f64,
    pub tau_policy: f64,
    pub tau_critic: f64,
    pub policy_update_every: usize,
    pub alpha_pi: f64,
    pub alpha_q: f64,
    pub lambda_mi: f64,
    pub policy_hidden: usize,
    pub policy_layers: usize,
    pub critic_hidden: usize,
    pub critic_layers: usize,
    pub posterior_hidden: usize,
    pub posterior_layers: usize,
    pub likelihood_hidden: usize,
    pub likelihood_layers: usize,
    pub weight_max: f64,
    pub log_std_min: f64,
    pub log_std_max: f64,
    pub mi_latent_range: f64,
    pub init_kl_weight: f64,
    pub clamp_policy_actions: bool,
    /// Self-normalised advantage weights (`losses::advantage_weight_normalized`).
    /// Absent from older checkpoints, hence the default.
    #[serde(default)]
    pub normalize_weights: bool,
    /// AWAC: no latent (z held at 0) and no inference networks; the `dldl sweep`
    /// comparison row. Absent from older checkpoints, hence the default.
    #[serde(default)]
    pub latent_free: bool,
    /// Line 6 bootstraps from the target policy's mean instead of a sample of it
    /// (a TD3-style deterministic target; docs/training.md). Absent from older
    /// checkpoints, hence the default.
    #[serde(default)]
    pub target_action_mean: bool,
    /// Eq. (34)'s log pi weighted per dimension by sg(sigma^(2 beta))
    /// (`losses::gaussian_log_prob_beta`); 0 is Eq. (34) as printed. Absent from older
    /// checkpoints, hence the default.
    #[serde(default)]
    pub policy_nll_beta: f64,
    /// Line 13 also minimises T_init's KL to N(0, I) at this weight (`losses::prior_term`;
    /// 0 is Algorithm 1 as printed): without it nothing ties the posterior's latents to
    /// the U(-1, 1) box random latents are drawn from (docs/training.md). Absent from
    /// older checkpoints, hence the default.
    #[serde(default)]
    pub posterior_kl_weight: f64,
    pub adam_beta1: f64,
    pub adam_beta2: f64,
    pub adam_eps: f64,
    pub log_every: usize,
    pub checkpoint_every: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self::from_toml(DEFAULT_TOML, "the built-in defaults").expect("shipped dldl.toml is valid")
    }
}

impl TrainConfig {
    /// Parses a complete config (every field present) and validates it.
    pub fn from_toml(text: &str, what: &str) -> Result<Self> {
        let config: TrainConfig = toml::from_str(text).with_context(|| format!("{what}: not a valid DLDL config"))?;
        config.validate().with_context(|| format!("{what}: invalid DLDL config"))?;
        Ok(config)
    }

    /// Defaults, then a user file (which may set only some fields), then `name=value` overrides.
    pub fn load(file: Option<&Path>, overrides: &[String]) -> Result<Self> {
        Self::load_as(file, &[], overrides)
    }

    /// [`Self::load`] with `named` overrides first, each `(flag, name=value)` (`--awac`
    /// sets two keys), said by their flag in the errors.
    pub fn load_as(file: Option<&Path>, named: &[(&str, &str)], overrides: &[String]) -> Result<Self> {
        Self::load_with_sources(file, named, overrides).map(|(config, _, _)| config)
    }

    /// [`Self::load_as`] for a new training run: also [`Self::check_trainable`] and
    /// [`Self::check_cadence`], whose errors say where the config came from as the
    /// loading's own do (`--set log_every=7` was not named). With it, the keys the file,
    /// `named` and `overrides` gave (the rest are the defaults).
    pub fn load_to_train(file: Option<&Path>, named: &[(&str, &str)], overrides: &[String]) -> Result<(Self, BTreeSet<String>)> {
        let (config, what, given) = Self::load_with_sources(file, named, overrides)?;
        config.check_trainable().and_then(|()| config.check_cadence()).with_context(|| format!("{what}: cannot train with it"))?;
        Ok((config, given))
    }

    /// [`Self::load_to_train`] without [`Self::check_cadence`]: for a resume, whose
    /// given keys are then compared with its checkpoint's (its own `log_every` is not
    /// held to the defaults' `checkpoint_every`).
    pub fn load_given(file: Option<&Path>, named: &[(&str, &str)], overrides: &[String]) -> Result<(Self, BTreeSet<String>)> {
        let (config, what, given) = Self::load_with_sources(file, named, overrides)?;
        config.check_trainable().with_context(|| format!("{what}: cannot train with it"))?;
        Ok((config, given))
    }

    /// The config, what it came from ("the default config", "the config from
    /// tiny.toml, --set seed=3") and the keys given.
    fn load_with_sources(file: Option<&Path>, named: &[(&str, &str)], overrides: &[String]) -> Result<(Self, String, BTreeSet<String>)> {
        let defaults: toml::Table = toml::from_str(DEFAULT_TOML).expect("shipped dldl.toml is valid");
        let mut table = defaults.clone();
        // Where each value given came from, for the errors.
        let mut given: Vec<(String, String)> = vec![];
        if let Some(path) = file {
            let text = std::fs::read_to_string(path).with_context(|| format!("cannot read config {}", path.display()))?;
            let user: toml::Table =
                toml::from_str(&text).with_context(|| format!("{}: not valid TOML", path.display()))?;
            for (key, value) in user {
                ensure!(table.contains_key(&key), "{}: unknown config key `{key}`{}", path.display(), did_you_mean(&key, &defaults));
                given.push((key.clone(), path.display().to_string()));
                table.insert(key, value);
            }
        }
        let named = named.iter().map(|(flag, item)| (flag.to_string(), item.to_string()));
        for (from, item) in named.chain(overrides.iter().map(|item| (format!("--set {item}"), item.clone()))) {
            let (key, value) = parse_override(&item)?;
            ensure!(table.contains_key(&key), "{from}: unknown config key `{key}`{}", did_you_mean(&key, &defaults));
            given.push((key.clone(), from));
            table.insert(key, value);
        }
        // A value of the wrong type is named with where it came from (the merged text's
        // line numbers would point nowhere the user wrote).
        if let Err(e) = toml::Value::Table(table.clone()).try_into::<TrainConfig>() {
            // The first value given that is wrong on its own, with its own error (a key
            // given twice is tried with the value that stands).
            let standing = given.iter().enumerate().filter(|(i, (key, _))| !given[i + 1..].iter().any(|(later, _)| later == key));
            let culprit = standing.map(|(_, g)| g).find_map(|(key, from)| {
                let mut one = defaults.clone();
                one.insert(key.clone(), table[key.as_str()].clone());
                toml::Value::Table(one).try_into::<TrainConfig>().err().map(|e| (key, from, e))
            });
            return Err(match culprit {
                Some((key, from, e)) => anyhow::anyhow!("{from}: `{key}` = {}: {}", table[key.as_str()], e.message()),
                None => anyhow::anyhow!("not a valid DLDL config: {}", e.message()),
            });
        }
        let mut sources: Vec<&str> = given.iter().map(|(_, from)| from.as_str()).collect();
        sources.dedup();
        let what = if sources.is_empty() { "the default config".to_string() } else { format!("the config from {}", sources.join(", ")) };
        let keys = given.into_iter().map(|(key, _)| key).collect();
        Ok((Self::from_toml(&toml::to_string(&table)?, &what)?, what, keys))
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("config serialises")
    }

    fn validate(&self) -> Result<()> {
        // The upper bounds catch typos before the allocator does: `batch_size=100000000`
        // asked for 32 GB and aborted the process. They are far above Table II's sizes.
        ensure!((2..=MAX_BATCH).contains(&self.batch_size), "batch_size must be 2..={MAX_BATCH} (got {})", self.batch_size);
        ensure!((1..=MAX_WIDTH).contains(&self.latent_dim), "latent_dim must be 1..={MAX_WIDTH} (got {})", self.latent_dim);
        ensure!(self.policy_update_every >= 1, "policy_update_every must be at least 1");
        for (name, hidden, layers) in [
            ("policy", self.policy_hidden, self.policy_layers),
            ("critic", self.critic_hidden, self.critic_layers),
            ("posterior", self.posterior_hidden, self.posterior_layers),
            ("likelihood", self.likelihood_hidden, self.likelihood_layers),
        ] {
            ensure!(hidden >= 1 && layers >= 1, "{name}: hidden width and layer count must be at least 1");
            ensure!(hidden <= MAX_WIDTH && layers <= MAX_LAYERS, "{name}: hidden width {hidden} and layer count {layers} must be at most {MAX_WIDTH} and {MAX_LAYERS}");
        }
        for (name, v) in [
            ("lr_policy", self.lr_policy),
            ("lr_critic", self.lr_critic),
            ("lr_posterior", self.lr_posterior),
            ("lr_likelihood", self.lr_likelihood),
            ("lr_mutual_information", self.lr_mutual_information),
            ("alpha_pi", self.alpha_pi),
            ("alpha_q", self.alpha_q),
            ("weight_max", self.weight_max),
            ("adam_eps", self.adam_eps),
            ("mi_latent_range", self.mi_latent_range),
        ] {
            // The networks run in f32: 1e-50 would become 0 there, 1e39 infinity.
            let f = v as f32;
            ensure!(f.is_normal() && f > 0.0, "{name} must be a positive number within f32's range, 1.2e-38..3.4e38 (got {v})");
        }
        // z_r ~ U(-r, r)^d: past f32::MAX / 2 the range's span is infinite (the draw
        // panicked); a latent of a thousand is already far outside any prior's mass.
        ensure!(self.mi_latent_range <= MAX_MI_LATENT_RANGE, "mi_latent_range must be at most {MAX_MI_LATENT_RANGE} (got {})", self.mi_latent_range);
        for (name, v) in [("gamma", self.gamma), ("tau_policy", self.tau_policy), ("tau_critic", self.tau_critic)] {
            ensure!((0.0..=1.0).contains(&v), "{name} must be in [0, 1] (got {v})");
        }
        for (name, v) in [("adam_beta1", self.adam_beta1), ("adam_beta2", self.adam_beta2)] {
            ensure!((0.0..1.0).contains(&v), "{name} must be in [0, 1) (got {v})");
        }
        // Table II's lambda is 1; 1e30 passed, and the run diverged at its second step
        // with no word of which setting did it.
        for (name, v) in [("lambda_mi", self.lambda_mi), ("init_kl_weight", self.init_kl_weight), ("posterior_kl_weight", self.posterior_kl_weight)] {
            ensure!(v.is_finite() && (0.0..=MAX_LOSS_WEIGHT).contains(&v), "{name} must be a number in [0, {MAX_LOSS_WEIGHT:e}] (got {})", crate::sim::readable(v));
        }
        // exp(2 * 20) is 2e17, past any action's variance; further would overflow f32's exp.
        for (name, v) in [("log_std_min", self.log_std_min), ("log_std_max", self.log_std_max)] {
            ensure!(v.is_finite() && v.abs() <= 20.0, "{name} must be a number in [-20, 20] (got {v})");
        }
        ensure!(self.log_std_min < self.log_std_max, "log_std_min must be below log_std_max");
        ensure!((0.0..=1.0).contains(&self.policy_nll_beta), "policy_nll_beta must be in [0, 1] (got {})", self.policy_nll_beta);
        ensure!(
            !self.latent_free || self.posterior_kl_weight == 0.0,
            "latent_free (AWAC) has no posterior for posterior_kl_weight to act on: leave it at 0"
        );
        ensure!(
            !self.latent_free || self.init_steps == 0,
            "latent_free (AWAC) has no inference networks to initialise: set init_steps=0 (`dldl train --awac` does)"
        );
        ensure!(self.log_every >= 1 && self.checkpoint_every >= 1, "log_every and checkpoint_every must be at least 1");
        Ok(())
    }

    /// What training with this config needs beyond [`Self::validate`] (which every
    /// checkpoint read passes too, so a run trained on a larger machine still loads):
    /// a main loop, and sizes that fit in memory together.
    pub fn check_trainable(&self) -> Result<()> {
        ensure!((1..=MAX_STEPS).contains(&self.steps), "steps (main-loop iterations) must be 1..={MAX_STEPS} (got {})", self.steps);
        ensure!(self.init_steps <= MAX_STEPS, "init_steps must be at most {MAX_STEPS} (got {})", self.init_steps);
        self.check_fits()
    }

    /// The networks' training state within [`MAX_TRAIN_BYTES`] by [`Self::estimated_bytes`].
    pub fn check_fits(&self) -> Result<()> {
        let bytes = self.estimated_bytes();
        ensure!(bytes <= MAX_TRAIN_BYTES, "the networks' sizes would take about {:.0} GB to train (widths, layers and batch_size together; at most {:.0} GB)", bytes / 1e9, MAX_TRAIN_BYTES / 1e9);
        Ok(())
    }

    /// Periodic checkpoints on metrics rows: a run resumed from a checkpoint between two
    /// rows would log a shorter row. A new run is held to it; a resumed one of an older
    /// build is only warned (the row is the cost, and the checkpoint's config is fixed).
    pub fn check_cadence(&self) -> Result<()> {
        ensure!(
            self.checkpoint_every.is_multiple_of(self.log_every),
            "checkpoint_every ({}) must be a multiple of log_every ({}): a run resumed from a checkpoint between two metrics rows would log a shorter row",
            self.checkpoint_every,
            self.log_every
        );
        Ok(())
    }

    /// A rough size (bytes, f32) of the training state the hidden layers make: each
    /// network's weights with their gradients and Adam moments (a second set for the
    /// policy's L_I optimiser, target copies of the policy and both critics), and a
    /// few batch-sized activations per layer. It leaves out the input and output
    /// layers (the dataset's sizes): it bounds typos, not memory use.
    pub fn estimated_bytes(&self) -> f64 {
        let square = |hidden: usize, layers: usize| (hidden as f64).powi(2) * layers.saturating_sub(1) as f64;
        let weights = 7.0 * square(self.policy_hidden, self.policy_layers)
            + 2.0 * 5.0 * square(self.critic_hidden, self.critic_layers)
            + 4.0 * square(self.posterior_hidden, self.posterior_layers)
            + 4.0 * square(self.likelihood_hidden, self.likelihood_layers);
        let widths = [(self.policy_hidden, self.policy_layers), (self.critic_hidden, 2 * self.critic_layers), (self.posterior_hidden, self.posterior_layers), (self.likelihood_hidden, self.likelihood_layers)];
        let activations: f64 = widths.iter().map(|&(h, l)| 8.0 * self.batch_size as f64 * h as f64 * l as f64).sum();
        4.0 * (weights + activations)
    }
}

/// The command line's `--set` items each name another key. Two of one key had let the
/// last win silently (a script's default and the user's value, say), whichever was
/// meant. ([`TrainConfig::load`] itself applies them in order: a caller's defaults,
/// then its extras.)
pub fn check_each_key_once(overrides: &[String]) -> Result<()> {
    let mut set_by: Vec<(String, &String)> = vec![];
    for item in overrides {
        let (key, _) = parse_override(item)?;
        if let Some((_, earlier)) = set_by.iter().find(|(k, _)| *k == key) {
            bail!("--set {earlier} and --set {item} both set `{key}`: give one");
        }
        set_by.push((key, item));
    }
    Ok(())
}

/// `name=value`, the value read as TOML (numbers, booleans) or else as a string.
fn parse_override(item: &str) -> Result<(String, toml::Value)> {
    let Some((key, raw)) = item.split_once('=') else { bail!("--set {item}: expected name=value") };
    let key = key.trim().to_string();
    let raw = raw.trim();
    let value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    Ok((key, value))
}

/// " (did you mean `KEY`?)" for the known key closest to a mistyped one, if any is
/// close; else nothing. The same words in another order come first (`policy_lr` is
/// `lr_policy`, which Jaro-Winkler's weight on a shared prefix would miss for
/// `policy_layers`); two keys about as close are both named.
fn did_you_mean(key: &str, known: &toml::Table) -> String {
    fn words(k: &str) -> Vec<&str> {
        let mut w: Vec<&str> = k.split('_').collect();
        w.sort_unstable();
        w
    }
    if let Some(k) = known.keys().find(|k| words(k) == words(key)) {
        return format!(" (did you mean `{k}`?)");
    }
    let mut scored: Vec<(f64, &String)> = known.keys().map(|k| (strsim::jaro_winkler(key, k), k)).collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    match scored.as_slice() {
        [(a, k), (b, l), ..] if *a >= 0.85 && a - b < 0.02 => format!(" (did you mean `{k}` or `{l}`?)"),
        [(a, k), ..] if *a >= 0.85 => format!(" (did you mean `{k}`?)"),
        _ => String::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_table_ii() {
        let c = TrainConfig::default();
        assert_eq!(c.batch_size, 256);
        assert_eq!(c.latent_dim, 16);
        assert_eq!((c.policy_hidden, c.policy_layers, c.critic_hidden, c.critic_layers), (1024, 2, 1024, 2));
        assert_eq!((c.posterior_hidden, c.likelihood_hidden), (1024, 1024));
        assert_eq!(c.policy_update_every, 2);
        assert!((c.alpha_pi - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!((c.alpha_q, c.lambda_mi, c.gamma), (1.0, 2.0, 0.99));
        assert_eq!((c.lr_policy, c.lr_mutual_information, c.tau_critic), (3e-4, 6e-5, 5e-3));
    }

    #[test]
    fn overrides_apply_and_unknown_keys_fail() {
        let c = TrainConfig::load(None, &["batch_size=32".into(), "alpha_q=0.5".into()]).unwrap();
        assert_eq!((c.batch_size, c.alpha_q), (32, 0.5));
        // A mistyped key, with the known key it is closest to: a typo; the same words in
        // another order; two as close; none close.
        for (given, said) in [
            ("batch=32", "unknown config key `batch` (did you mean `batch_size`?)"),
            ("posterior_kl_weigth=1", "unknown config key `posterior_kl_weigth` (did you mean `posterior_kl_weight`?)"),
            ("policy_lr=1e-4", "(did you mean `lr_policy`?)"),
            ("log_std=1", "(did you mean `log_std_max` or `log_std_min`?)"),
            ("zzz=1", "unknown config key `zzz`"),
        ] {
            let e = format!("{:#}", TrainConfig::load(None, &[given.into()]).unwrap_err());
            assert!(e.ends_with(said), "{given}: {e}");
        }
        let e = TrainConfig::load(None, &["gamma=1.5".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("gamma must be in [0, 1]"), "{e:#}");
        let e = TrainConfig::load(None, &["batch_size=many".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("--set batch_size=many: `batch_size` = \"many\""), "{e:#}");
        // Each error names where the value came from, never the merged text's lines.
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("tiny.toml");
        std::fs::write(&file, "seed = -1\n").unwrap();
        let e = format!("{:#}", TrainConfig::load(Some(&file), &[]).unwrap_err());
        assert!(e.contains("tiny.toml: `seed` = -1") && !e.contains("line"), "{e}");
        std::fs::write(&file, "batch_size = 64\n").unwrap();
        let e = format!("{:#}", TrainConfig::load(Some(&file), &["lr_policy=nan".into(), "seed=3".into()]).unwrap_err());
        assert!(e.contains("the config from") && e.contains("tiny.toml, --set lr_policy=nan, --set seed=3") && e.contains("lr_policy"), "{e}");
        let e = format!("{:#}", TrainConfig::load(Some(&file), &["seed=-2".into()]).unwrap_err());
        assert!(e.starts_with("--set seed=-2: `seed` = -2"), "{e}");
        // Two wrong values: the first named, with its own error.
        let e = format!("{:#}", TrainConfig::load(None, &["batch_size=many".into(), "seed=-1".into()]).unwrap_err());
        assert!(e.starts_with("--set batch_size=many: `batch_size` = \"many\"") && !e.contains("-1"), "{e}");
        // One key set twice by --set is refused, naming both (the last had won
        // silently); a file's value and a --set of the same key is an override.
        let e = format!("{:#}", check_each_key_once(&["seed=1".into(), "batch_size=32".into(), "seed = 2".into()]).unwrap_err());
        assert_eq!(e, "--set seed=1 and --set seed = 2 both set `seed`: give one");
        check_each_key_once(&["seed=1".into(), "batch_size=32".into()]).unwrap();
        let seeded = dir.path().join("seeded.toml");
        std::fs::write(&seeded, "seed = 5\n").unwrap();
        assert_eq!(TrainConfig::load(Some(&seeded), &["seed=3".into()]).unwrap().seed, 3);
        // A flag's own keys are said by the flag.
        let e = format!("{:#}", TrainConfig::load_as(None, &[("--awac", "latent_free=true")], &["gamma=2".into()]).unwrap_err());
        assert!(e.contains("the config from --awac, --set gamma=2"), "{e}");
        // Values that are 0 or infinite in the networks' f32 (these panicked in training).
        for v in ["mi_latent_range=1e-50", "mi_latent_range=1e39", "lr_policy=1e-40"] {
            let e = format!("{:#}", TrainConfig::load(None, &[v.into()]).unwrap_err());
            assert!(e.contains("within f32's range"), "{v}: {e}");
        }
        TrainConfig::load(None, &["mi_latent_range=1e-30".into()]).unwrap();
        for v in ["lambda_mi=1e30", "init_kl_weight=-1", "posterior_kl_weight=nan"] {
            let e = format!("{:#}", TrainConfig::load(None, &[v.into()]).unwrap_err());
            assert!(e.contains(&format!("{} must be a number in [0, 1e6]", v.split('=').next().unwrap())), "{v}: {e}");
        }
        let e = format!("{:#}", TrainConfig::load(None, &["mi_latent_range=3e38".into()]).unwrap_err());
        assert!(e.contains("mi_latent_range must be at most 1000"), "{e}");
        for v in ["log_std_max=inf", "log_std_min=-1e30"] {
            let e = format!("{:#}", TrainConfig::load(None, &[v.into()]).unwrap_err());
            assert!(e.contains("must be a number in [-20, 20]"), "{v}: {e}");
        }
        // Sizes that would abort on allocation are refused first.
        let e = TrainConfig::load(None, &["batch_size=100000000".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("batch_size must be 2..=65536"), "{e:#}");
        let e = TrainConfig::load(None, &["policy_hidden=100000".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("policy: hidden width 100000"), "{e:#}");
        // Each within its bound, together past any memory (this aborted on allocation).
        let big: Vec<String> = ["policy_hidden=8192", "policy_layers=32", "critic_hidden=8192", "critic_layers=32", "batch_size=65536"].map(String::from).to_vec();
        let e = TrainConfig::load(None, &big).unwrap().check_trainable().unwrap_err();
        assert!(format!("{e:#}").contains("would take about"), "{e:#}");
        // Table II's sizes are far within it.
        TrainConfig::load(None, &[]).unwrap().check_trainable().unwrap();
        assert!(TrainConfig::load(None, &["steps=0".into()]).unwrap().check_trainable().is_err());
        assert!(TrainConfig::load(None, &["steps=1000000001".into()]).unwrap().check_trainable().is_err());
        // Read back (a checkpoint's config), these load: only training refuses them.
        let odd = TrainConfig::load(None, &["log_every=30".into()]).unwrap();
        assert!(format!("{:#}", odd.check_cadence().unwrap_err()).contains("multiple of log_every (30)"));
        odd.check_trainable().unwrap();
        TrainConfig::load(None, &["log_every=50".into()]).unwrap().check_cadence().unwrap();
        // For a new run both checks say where the values came from.
        let e = format!("{:#}", TrainConfig::load_to_train(None, &[], &["log_every=30".into()]).unwrap_err());
        assert!(e.starts_with("the config from --set log_every=30: cannot train with it: checkpoint_every (500) must be a multiple of log_every (30)"), "{e}");
        let e = format!("{:#}", TrainConfig::load_to_train(Some(&file), &[("--steps", "steps=0")], &[]).unwrap_err());
        assert!(e.contains("tiny.toml, --steps: cannot train with it: steps (main-loop iterations) must be 1..="), "{e}");
        let (_, given) = TrainConfig::load_to_train(Some(&file), &[("--awac", "init_steps=0")], &["log_every=50".into()]).unwrap();
        assert_eq!(given.into_iter().collect::<Vec<_>>(), ["batch_size", "init_steps", "log_every"], "the file's, the flag's and --set's keys, not the defaults");
    }
}
