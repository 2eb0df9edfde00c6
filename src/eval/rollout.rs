//! The rollout of the fused controller (Sec. III-D): each control step the baseline
//! Phi proposes mu_Phi(s), the policy pi(. | s, z) its mean and variance, and the
//! Product of Experts (Eqs. 36-38) fuses them; the physics runs the result through
//! the one episode step (`control::episode`). `dldl eval`, `dldl sweep`, `dldl record
//! --checkpoint` and the lab all step through [`Rollout::step`], so what is watched is
//! what is scored.

use std::path::Path;
use std::sync::Arc;

use anyhow::{bail, ensure, Context, Result};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::control::episode::{Ending, Episode, Step};
use crate::control::navigate::Navigator;
use crate::control::poe::{self, Fallback};
use crate::control::walk::GaitStyle;
use crate::learn::act::Policy;
use crate::robot::Robot;
use crate::sim::observation::action_limits;
use crate::sim::{Sim, SimParams};

/// How each step's action is chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Execution {
    /// Phi alone (no policy).
    Baseline,
    /// The PoE of Phi and pi with Sigma_Phi = exp(x) I: its mean mu_f, or a sample of
    /// N(mu_f, Sigma_f) when `stochastic`. x = +inf is the policy alone, x = -inf Phi.
    Fused { x: f64, stochastic: bool },
}

impl Execution {
    /// The policy alone: the PoE's x -> +inf limit; `stochastic`, a sample of pi.
    pub fn policy_only(stochastic: bool) -> Self {
        Execution::Fused { x: f64::INFINITY, stochastic }
    }
}

/// Steps that fell back to Phi, by reason (Sec. III-D's safety net, reported by eval).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Fallbacks {
    pub non_finite: u64,
    pub out_of_bounds: u64,
    /// Per joint, the out-of-bounds steps on which that joint was past its limit.
    pub past_limit: Vec<u64>,
}

impl Fallbacks {
    pub fn total(&self) -> u64 {
        self.non_finite + self.out_of_bounds
    }

    /// Counts one fallback step.
    pub fn count(&mut self, why: &Fallback) {
        match why {
            Fallback::NonFinitePolicy => self.non_finite += 1,
            Fallback::OutOfBounds(past) => {
                self.out_of_bounds += 1;
                for p in past {
                    if self.past_limit.len() <= p.joint {
                        self.past_limit.resize(p.joint + 1, 0);
                    }
                    self.past_limit[p.joint] += 1;
                }
            }
        }
    }
}

/// One step of a rollout: the episode step, and what the PoE did.
pub struct RolloutStep {
    pub step: Step,
    /// pi's mean, when a policy ran.
    pub mu_pi: Option<Vec<f64>>,
    /// Mean over joints of Phi's weight in the executed action (1: all Phi, 0: all pi).
    pub phi_share: f64,
    pub fallback: Option<Fallback>,
    /// Why the policy failed in this step, when it did ([`Rollout::step_kept`]): the
    /// physics went ahead with Phi's action, and a log shows the step and why.
    pub policy_failed: Option<String>,
}

/// How an evaluation went: the QD archive's score and descriptor.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    /// Control steps survived: all of them at the time limit, else the steps before the
    /// one that fell or touched the scene.
    pub survival_steps: u64,
    /// Average world-frame base velocity (vx, vy, vz) over the alive steps.
    pub velocity: [f64; 3],
    pub ending: String,
    pub fallbacks: Fallbacks,
}

pub struct Rollout {
    pub ep: Episode,
    pub navigator: Navigator,
    /// Phi's style before steering.
    pub style: GaitStyle,
    pub policy: Option<Arc<Policy>>,
    /// The latent z the policy is conditioned on (live: the lab swaps it).
    pub latent: Vec<f32>,
    /// Live: the lab moves x.
    pub execution: Execution,
    pub fallbacks: Fallbacks,
    /// Phi's share of the last executed action (the lab shows it).
    pub last_phi_share: f64,
    /// Whether the last step executed Phi's action in place of an unusable fused one.
    pub last_fell_back: bool,
    lower: Vec<f64>,
    upper: Vec<f64>,
    rng: ChaCha8Rng,
    alive_steps: u64,
    velocity_sum: Vector3<f64>,
    ending: Option<Ending>,
}

impl Rollout {
    /// An episode of `task` from its start, perturbed by `seed` as every collected episode
    /// and controller check is, Phi walking the task's nominal style; the rollout's
    /// own draws (stochastic actions) come from the same seed's stream.
    pub fn new(robot: &Arc<Robot>, scene: &Path, task: &str, params: SimParams, seconds: f64, seed: u64) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut sim = Sim::at_task(robot.clone(), scene, task, true, params)?;
        let scene = sim.scene.clone().context("a rollout needs a scene")?;
        let start = scene.task(task)?.start;
        crate::control::check::perturbed_start(&mut sim, &start, &mut rng)?;
        let style = crate::control::check::task_style_nominal(robot, task)?;
        let navigator = Navigator::for_task(&scene, task, robot)?;
        let mut ep = Episode::new(sim, style, scene.task(task)?.direction, seconds)?;
        ep.end_on_contact = true;
        let (lower, upper) = action_limits(robot);
        Ok(Self {
            ep,
            navigator,
            style,
            policy: None,
            latent: vec![],
            execution: Execution::Baseline,
            fallbacks: Fallbacks::default(),
            last_phi_share: 1.0,
            last_fell_back: false,
            lower,
            upper,
            rng,
            alive_steps: 0,
            velocity_sum: Vector3::zeros(),
            ending: None,
        })
    }

    /// Acts with `policy` conditioned on `latent`, executed as `execution` (it must fit
    /// the robot: [`check_fits`]).
    pub fn with_policy(mut self, policy: Arc<Policy>, latent: Vec<f32>, execution: Execution) -> Result<Self> {
        check_fits(&policy, self.ep.robot())?;
        ensure!(latent.len() == policy.latent_dim, "latent has {} values, the policy takes {}", latent.len(), policy.latent_dim);
        policy.check_rate(self.ep.sim.params.control_hz)?;
        self.policy = Some(policy);
        self.latent = latent;
        self.execution = execution;
        Ok(self)
    }

    /// Why the episode ended, once it has.
    pub fn ep_ending(&self) -> Option<Ending> {
        self.ending.clone()
    }

    pub fn is_over(&self) -> bool {
        self.ending.is_some()
    }

    /// One control step: steer Phi along the task line, fuse, step the physics. A step
    /// the policy failed in is an error (the physics went ahead with Phi's action).
    pub fn step(&mut self) -> Result<RolloutStep> {
        match self.step_kept()? {
            (s, None) => Ok(s),
            (_, Some(e)) => Err(e),
        }
    }

    /// [`Self::step`], keeping a step the policy failed in: the physics has stepped with
    /// Phi's action, so the step comes back (to be logged, its `policy_failed` said)
    /// with the policy's error beside it. An error here is a step not taken.
    pub fn step_kept(&mut self) -> Result<(RolloutStep, Option<anyhow::Error>)> {
        ensure!(self.ending.is_none(), "the rollout is over ({:?})", self.ending);
        if let Some(p) = &self.policy {
            // Before the physics: a latent of the wrong size fails with no step taken.
            ensure!(self.latent.len() == p.latent_dim, "latent has {} values, the policy takes {}", self.latent.len(), p.latent_dim);
        }
        self.ep.walker.style = self.navigator.steer(&self.style, &self.ep.sim.state().base);
        let (policy, latent, execution) = (self.policy.clone(), &self.latent, self.execution);
        let (lower, upper, rng) = (&self.lower, &self.upper, &mut self.rng);
        let mut mu_pi = None;
        let mut fallback = None;
        let mut phi_share = 1.0;
        let mut step_error = None;
        let step = self.ep.step(|obs, mu_phi| {
            let (Execution::Fused { x, stochastic }, Some(policy)) = (execution, policy) else { return mu_phi.to_vec() };
            let dist = match policy.act(obs, latent) {
                Ok(d) => d,
                Err(e) => {
                    step_error = Some(e);
                    return mu_phi.to_vec();
                }
            };
            let checked = match poe::fuse_checked(mu_phi, x, &dist.mean, &dist.var, lower, upper) {
                Ok(c) => c,
                Err(e) => {
                    step_error = Some(e);
                    return mu_phi.to_vec();
                }
            };
            let chosen = checked.and_then(|f| {
                let share = f.phi_share();
                if !stochastic {
                    return Ok((f.mean, share));
                }
                let a = poe::sample(&f, (0..f.mean.len()).map(|_| StandardNormal.sample(&mut *rng)));
                poe::within_bounds(&a, lower, upper).map(|()| (a, share))
            });
            mu_pi = Some(dist.mean);
            match chosen {
                Ok((a, share)) => {
                    phi_share = share;
                    a
                }
                Err(why) => {
                    fallback = Some(why);
                    mu_phi.to_vec()
                }
            }
        })?;
        if let Some(why) = &fallback {
            self.fallbacks.count(why);
        }
        match &step.ending {
            Some(Ending::Fall(_) | Ending::Contact) => {}
            _ => {
                self.alive_steps += 1;
                self.velocity_sum += step.state.base_linvel;
            }
        }
        // Kept even when the policy failed mid-step: the physics has stepped (with
        // Phi's action), so the rollout counts the step and knows if it ended.
        self.ending = step.ending.clone();
        self.last_phi_share = phi_share;
        self.last_fell_back = fallback.is_some();
        let failed = step_error.map(|e| e.context("the policy failed in this step; it went ahead with Phi's action"));
        let policy_failed = failed.as_ref().map(|e| format!("{e:#}"));
        Ok((RolloutStep { step, mu_pi, phi_share, fallback, policy_failed }, failed))
    }

    /// Survival steps and the velocity descriptor so far.
    pub fn outcome(&self) -> Outcome {
        let v = if self.alive_steps > 0 { self.velocity_sum / self.alive_steps as f64 } else { Vector3::zeros() };
        Outcome {
            survival_steps: self.alive_steps,
            velocity: [v.x, v.y, v.z],
            ending: self.ending.as_ref().map(|e| e.label().to_string()).unwrap_or_else(|| "running".into()),
            fallbacks: self.fallbacks.clone(),
        }
    }

    /// Steps to the end; `on_step` sees each step, one the policy failed in too (then
    /// the policy's error ends the run).
    pub fn run(&mut self, mut on_step: impl FnMut(&Rollout, RolloutStep) -> Result<()>) -> Result<Outcome> {
        while !self.is_over() {
            let (s, failed) = self.step_kept()?;
            on_step(self, s)?;
            if let Some(e) = failed {
                return Err(e);
            }
        }
        Ok(self.outcome())
    }
}

/// Whether `policy` acts on `robot`: its observation and action sizes, then each
/// component's meaning as the policy learnt it (the same sizes are not the same
/// layout).
pub fn check_fits(policy: &Policy, robot: &Robot) -> Result<()> {
    let obs = crate::sim::observation::layout(robot);
    let (s, a) = (obs.len(), robot.model.joints.len());
    ensure!(
        policy.state_dim == s && policy.action_dim == a,
        "the policy acts on s {} a {} (a model of another robot?), robot {} has s {s} a {a}",
        policy.state_dim,
        policy.action_dim,
        robot.config.name
    );
    let joints: Vec<String> = robot.model.joints.iter().map(|j| j.name.clone()).collect();
    for (kind, have, want) in [("observation", &policy.obs_names, &obs), ("action", &policy.action_names, &joints)] {
        if let Some(k) = have.iter().zip(want.iter()).position(|(a, b)| a != b) {
            bail!("the policy's {kind} component {k} is '{}', robot {}'s is '{}' (trained on another layout: retrain, or convert the robot as it was)", have[k], robot.config.name, want[k]);
        }
    }
    Ok(())
}
