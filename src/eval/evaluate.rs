//! One evaluation setting (Sec. III-C): `evals` episodes, each with its own latent,
//! scored into QD archives of several resolutions c. Evaluation `i` draws everything
//! (start perturbation, latent, action noise) from seed `seed + i` alone, so results are
//! the same whatever the number of jobs, and a shard (`i % n == k`) is a subset of
//! the whole whose archives merge (cell-wise max) into the whole's.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{bail, ensure, Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::archive::Archive;
use super::rollout::{Execution, Fallbacks, Outcome, Rollout};
use crate::learn::act::Policy;
use crate::learn::encode::LatentLibrary;
use crate::robot::Robot;
use crate::sim::SimParams;

/// Where each evaluation's latent comes from.
#[derive(Clone, Debug)]
pub enum Latents {
    /// z ~ U(-1, 1)^d (DESIGN.md §3).
    Random,
    /// An episode's posterior mean latent, drawn uniformly from the library.
    Library(Arc<LatentLibrary>),
}

/// A part of an evaluation: the evaluations with `index % count == part`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub part: usize,
    pub count: usize,
}

impl Shard {
    pub const WHOLE: Shard = Shard { part: 0, count: 1 };

    /// `i/n`, 0-based: `--shard 0/4` .. `--shard 3/4`.
    pub fn parse(text: &str) -> Result<Self> {
        let parsed = text.split_once('/').and_then(|(i, n)| Some((i.trim().parse().ok()?, n.trim().parse().ok()?)));
        let Some((part, count)) = parsed else { bail!("--shard {text}: expected i/n, e.g. 0/4") };
        ensure!(count >= 1 && part < count, "--shard {text}: need 0 <= i < n");
        Ok(Self { part, count })
    }

    pub fn contains(&self, index: usize) -> bool {
        index % self.count == self.part
    }
}

#[derive(Clone, Debug)]
pub struct EvalSetting {
    pub robot: Arc<Robot>,
    pub scene: PathBuf,
    pub task: String,
    pub params: SimParams,
    /// Control steps per episode.
    pub steps: u64,
    pub evals: usize,
    pub seed: u64,
    pub cells: Vec<usize>,
    pub execution: Execution,
    pub latents: Latents,
}

/// One evaluation's result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalRecord {
    pub index: usize,
    pub seed: u64,
    pub latent: Vec<f32>,
    /// The library episode the latent came from.
    pub library_episode: Option<u32>,
    pub survival_steps: u64,
    pub velocity: [f64; 3],
    pub ending: String,
    pub fallback_steps: u64,
    /// Base velocity (vx, vy, vz) every `PROFILE_EVERY` control steps, for the plots
    /// (in the Rerun log, not in the JSON).
    #[serde(skip)]
    pub profile: Vec<[f32; 3]>,
}

impl EvalRecord {
    /// Control steps the episode took: its alive steps, and the step that ended it by
    /// a fall or contact.
    pub fn steps_taken(&self) -> u64 {
        self.survival_steps + u64::from(matches!(self.ending.as_str(), "fall" | "contact"))
    }
}

/// Control steps between two points of a velocity profile.
pub const PROFILE_EVERY: u64 = 10;

/// An evaluation setting's archives (one per c) and records.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvalReport {
    pub records: Vec<EvalRecord>,
    pub archives: Vec<Archive>,
    pub fallbacks: FallbackTotals,
}

#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FallbackTotals {
    pub non_finite: u64,
    pub out_of_bounds: u64,
    pub steps: u64,
    /// Per joint name, the out-of-bounds steps on which it was past its limit.
    #[serde(default)]
    pub past_limit: BTreeMap<String, u64>,
}

impl FallbackTotals {
    fn add(&mut self, other: &FallbackTotals) {
        self.non_finite += other.non_finite;
        self.out_of_bounds += other.out_of_bounds;
        self.steps += other.steps;
        for (joint, n) in &other.past_limit {
            *self.past_limit.entry(joint.clone()).or_default() += n;
        }
    }

    /// The joints past their limits on the most steps, most first, with that count.
    pub fn worst_joints(&self, n: usize) -> Vec<(&str, u64)> {
        let mut v: Vec<(&str, u64)> = self.past_limit.iter().map(|(j, c)| (j.as_str(), *c)).collect();
        v.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(b.0)));
        v.truncate(n);
        v
    }
}

impl EvalReport {
    /// The archive of resolution `c`.
    pub fn archive(&self, c: usize) -> Option<&Archive> {
        self.archives.iter().find(|a| a.cells == c)
    }

    /// Steps taken over all evaluations, at least 1: the denominator of the fallback
    /// shares. A fall or contact ends an episode on a step that is not alive but was
    /// taken, and may have fallen back: it counts.
    pub fn steps(&self) -> u64 {
        self.records.iter().map(EvalRecord::steps_taken).sum::<u64>().max(1)
    }

    pub fn mean_survival(&self) -> f64 {
        if self.records.is_empty() {
            // Not an empty f64 sum, which is -0 (a shard holding none printed "-0").
            return 0.0;
        }
        self.records.iter().map(|r| r.survival_steps as f64).sum::<f64>() / self.records.len() as f64
    }
}

/// The latent of evaluation `index` (its own stream, apart from the rollout's).
pub fn draw_latent(latents: &Latents, dim: usize, seed: u64) -> Result<(Vec<f32>, Option<u32>)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_1A7E_u64);
    Ok(match latents {
        Latents::Random => (crate::learn::random_latent(&mut rng, dim), None),
        Latents::Library(lib) => {
            ensure!(!lib.episodes.is_empty(), "the latent library is empty");
            ensure!(lib.latent_dim == dim, "the latent library has {}-dim latents, the policy takes {dim}", lib.latent_dim);
            let e = &lib.episodes[rng.random_range(0..lib.episodes.len())];
            (e.latent.clone(), Some(e.episode))
        }
    })
}

/// Runs evaluation `index` of `setting`: its record and its fallback steps by reason.
pub fn run_one(setting: &EvalSetting, policy: Option<&Arc<Policy>>, index: usize) -> Result<(EvalRecord, Fallbacks)> {
    let seed = setting.seed.wrapping_add(index as u64);
    let seconds = setting.steps as f64 / setting.params.control_hz;
    let mut rollout = Rollout::new(&setting.robot, &setting.scene, &setting.task, setting.params, seconds, seed)?;
    let (latent, library_episode) = match (policy, setting.execution) {
        // An AWAC policy takes no latent: none is drawn or recorded (it is given zeros).
        (Some(p), Execution::Fused { .. }) if p.latent_free => {
            rollout = rollout.with_policy(p.clone(), vec![0.0; p.latent_dim], setting.execution)?;
            (vec![], None)
        }
        (Some(p), Execution::Fused { .. }) => {
            let (z, e) = draw_latent(&setting.latents, p.latent_dim, seed)?;
            rollout = rollout.with_policy(p.clone(), z.clone(), setting.execution)?;
            (z, e)
        }
        (None, Execution::Fused { .. }) => bail!("a fused execution needs a policy"),
        (_, Execution::Baseline) => (vec![], None),
    };
    let mut profile = Vec::with_capacity((setting.steps / PROFILE_EVERY) as usize + 1);
    let outcome: Outcome = rollout.run(|r, s| {
        if (r.ep.steps - 1) % PROFILE_EVERY == 0 {
            let v = s.step.state.base_linvel;
            profile.push([v.x as f32, v.y as f32, v.z as f32]);
        }
        Ok(())
    })?;
    let record = EvalRecord {
        index,
        seed,
        latent,
        library_episode,
        survival_steps: outcome.survival_steps,
        velocity: outcome.velocity,
        ending: outcome.ending,
        fallback_steps: outcome.fallbacks.total(),
        profile,
    };
    Ok((record, outcome.fallbacks))
}

/// Every evaluation of `setting` in `shard`, in parallel on the current rayon pool;
/// `progress()` after each.
pub fn evaluate(setting: &EvalSetting, policy: Option<&Arc<Policy>>, shard: Shard, progress: &(dyn Fn() + Sync)) -> Result<EvalReport> {
    let mut all = evaluate_all(&[(setting.clone(), policy.cloned())], shard, progress)?;
    Ok(all.remove(0))
}

/// Several settings at once: their evaluations share one parallel queue (no setting
/// waits for another's slowest episode).
pub fn evaluate_all(settings: &[(EvalSetting, Option<Arc<Policy>>)], shard: Shard, progress: &(dyn Fn() + Sync)) -> Result<Vec<EvalReport>> {
    for (s, _) in settings {
        ensure!(s.evals >= 1, "--evals must be at least 1");
        ensure!(s.steps >= 1, "episodes need at least one control step");
    }
    let jobs: Vec<(usize, usize)> = settings.iter().enumerate().flat_map(|(k, (s, _))| (0..s.evals).filter(|&i| shard.contains(i)).map(move |i| (k, i))).collect();
    let done: Vec<(usize, EvalRecord, Fallbacks)> = jobs
        .par_iter()
        .map(|&(k, i)| {
            // Ctrl-C (when watched): no evaluation starts after it; nothing is written.
            if crate::interrupt::requested() {
                return Err(crate::interrupt::stopped("stopped before all evaluations ran; nothing written, the earlier results (if any) are as they were"));
            }
            let (setting, policy) = &settings[k];
            let r = run_one(setting, policy.as_ref(), i)
                .with_context(|| format!("{} evaluation {i} (seed {})", setting.task, setting.seed.wrapping_add(i as u64)))?;
            progress();
            Ok((k, r.0, r.1))
        })
        .collect::<Result<_>>()?;
    let mut reports: Vec<EvalReport> = settings
        .iter()
        .map(|(s, _)| EvalReport { records: vec![], archives: s.cells.iter().map(|&c| Archive::velocity(c)).collect(), fallbacks: FallbackTotals::default() })
        .collect();
    for (k, r, f) in done {
        let report = &mut reports[k];
        let joints = &settings[k].0.robot.model.joints;
        let past_limit = f.past_limit.iter().enumerate().filter(|(_, n)| **n > 0).map(|(j, n)| (joints[j].name.clone(), *n)).collect();
        report.fallbacks.add(&FallbackTotals { non_finite: f.non_finite, out_of_bounds: f.out_of_bounds, steps: f.total(), past_limit });
        report.file(r)?;
    }
    Ok(reports)
}

impl EvalReport {
    /// Files one evaluation: into every archive at its descriptor, then its record. An
    /// episode with no alive step has no mean velocity (its (0, 0, 0) would fill the
    /// centre cell): it counts in the survival mean only.
    fn file(&mut self, r: EvalRecord) -> Result<()> {
        if r.survival_steps > 0 {
            for a in &mut self.archives {
                a.add(&r.velocity, r.survival_steps as f64).with_context(|| format!("evaluation {}", r.index))?;
            }
        }
        self.records.push(r);
        Ok(())
    }

    /// Merges another shard of the same setting: archives cell-wise max, records joined.
    pub fn merge(&mut self, other: &EvalReport) -> Result<()> {
        ensure!(self.archives.len() == other.archives.len(), "the shards were scored on different resolutions c");
        for r in &other.records {
            ensure!(self.records.iter().all(|s| s.index != r.index), "evaluation {} is in two shards", r.index);
        }
        for (a, b) in self.archives.iter_mut().zip(&other.archives) {
            a.merge(b)?;
        }
        self.records.extend(other.records.iter().cloned());
        self.records.sort_by_key(|r| r.index);
        self.fallbacks.add(&other.fallbacks);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(survival_steps: u64, ending: &str, fallback_steps: u64) -> EvalRecord {
        EvalRecord { index: 0, seed: 0, latent: vec![], library_episode: None, survival_steps, velocity: [0.0; 3], ending: ending.into(), fallback_steps, profile: vec![] }
    }

    /// The fallback share's denominator: the steps each episode took, the one that
    /// ended it by a fall or contact included, a time limit adding none. (That every
    /// such step counts as a fallback when it falls back: tests/eval.rs.)
    #[test]
    fn the_steps_taken_count_the_step_that_ended_an_episode() {
        let records = vec![record(10, "fall", 0), record(0, "contact", 0), record(2000, "time_limit", 0)];
        let report = EvalReport { records, archives: vec![], fallbacks: FallbackTotals::default() };
        assert_eq!(report.steps(), 11 + 1 + 2000);
    }

    /// An evaluation that ended on its first step fills no cell (it has no descriptor),
    /// and still counts in the mean survival.
    #[test]
    fn an_episode_with_no_alive_step_fills_no_cell() {
        let mut report = EvalReport { records: vec![], archives: vec![Archive::velocity(10)], fallbacks: FallbackTotals::default() };
        // None yet (a shard that holds none): 0, printed "0", not "-0".
        assert_eq!(format!("{:.0}", report.mean_survival()), "0");
        report.file(record(0, "contact", 0)).unwrap();
        assert_eq!(report.archives[0].scores.iter().flatten().count(), 0);
        report.file(EvalRecord { velocity: [0.1, 0.0, 0.0], ..record(40, "fall", 0) }).unwrap();
        assert_eq!(report.archives[0].scores.iter().flatten().count(), 1);
        assert_eq!(report.mean_survival(), 20.0);
    }
}
