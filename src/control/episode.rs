//! One control step of an episode: observe, let the baseline Phi propose its mean
//! action, let the caller choose the action (Phi itself, Phi plus noise, a fused
//! policy), step the physics, score it. Collection, evaluation, recording and the
//! lab all go through [`Episode::step`], so what is recorded is what is scored.

use std::sync::Arc;

use anyhow::{bail, Context, Result};
use nalgebra::{Vector2, Vector3};

use super::walk::{GaitStyle, WalkInfo, WalkStatus, Walker};
use crate::robot::Robot;
use crate::sim::observation::{action_of_targets, observe, targets_of_action};
use crate::sim::{Contacts, Fall, Sim, SimState};

/// Per-step reward of a task (README, "Reward"):
/// r = alive + progress * min(v_dir, speed_cap) / speed_cap - energy * P - contact * [non-foot contact],
/// with v_dir the base velocity along the task direction and P the mechanical power
/// of the PD torques (W, sum over joints of |tau * qd|).
#[derive(Clone, Copy, Debug)]
pub struct Reward {
    pub alive: f64,
    pub progress: f64,
    /// Speed (m/s) past which going faster earns nothing more: many gaits are equally good.
    pub speed_cap: f64,
    pub energy: f64,
    pub contact: f64,
}

impl Reward {
    /// The default for a robot: the speed cap is 0.1 body heights per second
    /// (0.13 m/s for the G1, 0.18 m/s for the H1-2), reachable crouched or sideways.
    pub fn for_robot(robot: &Robot) -> Self {
        Self { alive: 1.0, progress: 1.0, speed_cap: 0.1 * robot.config.nominal_height, energy: 1e-3, contact: 1.0 }
    }

    pub fn of(&self, v_dir: f64, power: f64, non_foot_contact: bool) -> f64 {
        self.alive + self.progress * v_dir.min(self.speed_cap) / self.speed_cap - self.energy * power - if non_foot_contact { self.contact } else { 0.0 }
    }
}

/// Why an episode ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Ending {
    Fall(Fall),
    /// A body other than the feet touched the floor or the scene.
    Contact,
    TimeLimit,
}

impl Ending {
    pub fn label(&self) -> &'static str {
        match self {
            Ending::Fall(_) => "fall",
            Ending::Contact => "contact",
            Ending::TimeLimit => "time_limit",
        }
    }

    /// In words, for the lab's panel.
    pub fn describe(&self) -> String {
        match self {
            Ending::Fall(f) => format!("fell ({f})"),
            Ending::Contact => "ended by a non-foot contact".into(),
            Ending::TimeLimit => "ran to the time limit".into(),
        }
    }
}

/// What one control step saw and did.
pub struct Step {
    pub obs: Vec<f64>,
    /// Phi's deterministic mean action mu_Phi(s) (DESIGN.md §3 action convention).
    pub mu_phi: Vec<f64>,
    /// The action executed (after clamping the targets to the joint limits).
    pub action: Vec<f64>,
    pub reward: f64,
    pub next_obs: Vec<f64>,
    pub state: SimState,
    pub contacts: Contacts,
    pub info: WalkInfo,
    pub status: WalkStatus,
    pub non_foot_contact: bool,
    /// Set when this step ended the episode.
    pub ending: Option<Ending>,
}

pub struct Episode {
    pub sim: Sim,
    pub walker: Walker,
    pub reward: Reward,
    /// Unit direction of progress (world x-y).
    pub direction: Vector2<f64>,
    /// Terminate on non-foot contact with the floor or scene (the dataset's rule);
    /// off, contacts are only counted (the controller checks).
    pub end_on_contact: bool,
    pub max_steps: u64,
    pub steps: u64,
    obs: Vec<f64>,
}

/// The control steps an episode of `seconds` runs at `control_hz`: a run length
/// ([`super::stand::check_duration`]) of at least one step.
pub fn control_steps(seconds: f64, control_hz: f64) -> Result<u64> {
    // The rate's own error, not an episode "shorter than inf s".
    crate::sim::check_control_hz(control_hz)?;
    super::stand::check_duration(seconds)?;
    let steps = (seconds * control_hz).round() as u64;
    if steps == 0 {
        bail!("an episode of {} s is shorter than one control step ({} s)", crate::sim::readable(seconds), 1.0 / control_hz);
    }
    Ok(steps)
}

/// [`control_steps`] of a length given as `flag`, which its errors name (the rate's
/// own error is the rate's, not `flag`'s).
pub fn control_steps_for(flag: &str, seconds: f64, control_hz: f64) -> Result<u64> {
    crate::sim::check_control_hz(control_hz)?;
    control_steps(seconds, control_hz).with_context(|| flag.to_string())
}

impl Episode {
    /// An episode from the sim's current state, the walker started with `style`.
    pub fn new(sim: Sim, style: GaitStyle, direction: Vector2<f64>, seconds: f64) -> Result<Self> {
        let max_steps = control_steps(seconds, sim.params.control_hz)?;
        let robot = sim.robot.clone();
        let state = sim.state();
        let walker = Walker::new(robot.clone(), &state, style, 1.0 / sim.params.control_hz)?;
        let prev_action = vec![0.0; robot.model.joints.len()];
        let obs = observe(&robot, &state, &prev_action, walker.gait_phase());
        let direction = if direction.norm() > 1e-9 { direction.normalize() } else { bail!("episode direction is zero") };
        Ok(Self { reward: Reward::for_robot(&robot), sim, walker, direction, end_on_contact: false, max_steps, steps: 0, obs })
    }

    pub fn robot(&self) -> &Arc<Robot> {
        &self.sim.robot
    }

    /// The observation the next step acts on.
    pub fn observation(&self) -> &[f64] {
        &self.obs
    }

    /// One control step. `choose(obs, mu_phi)` returns the action to execute; a
    /// non-finite action is an error (the caller falls back before this).
    pub fn step(&mut self, choose: impl FnOnce(&[f64], &[f64]) -> Vec<f64>) -> Result<Step> {
        if self.steps >= self.max_steps {
            bail!("episode already over ({} steps)", self.max_steps);
        }
        let robot = self.sim.robot.clone();
        let state = self.sim.state();
        let (targets, info, status) = self.walker.act(&state);
        let mu_phi = action_of_targets(&robot, &targets);
        let chosen = choose(&self.obs, &mu_phi);
        if chosen.len() != mu_phi.len() {
            bail!("chosen action has {} components, expected {}", chosen.len(), mu_phi.len());
        }
        if let Some(k) = chosen.iter().position(|a| !a.is_finite()) {
            // Phi's own too: its targets come from the state, so a state blown up (a scene
            // far out of range, say) shows here.
            let whose = if mu_phi.iter().any(|a| !a.is_finite()) { "the walking controller's action is not finite either (the robot's state is not)" } else { "Phi's action is finite" };
            bail!("chosen action component {k} is {} ({whose})", chosen[k]);
        }
        self.sim.set_targets(&targets_of_action(&robot, &chosen))?;
        // What the physics runs: the targets after the joint-limit clamp.
        let action = action_of_targets(&robot, self.sim.targets());
        let contacts = self.sim.step_control().clone();
        let next = self.sim.state();
        self.steps += 1;
        let (non_foot_contact, fall) = self.sim.step_outcome(&next, &contacts);
        let ending = match fall {
            Some(f) => Some(Ending::Fall(f)),
            None if non_foot_contact && self.end_on_contact => Some(Ending::Contact),
            None if self.steps >= self.max_steps => Some(Ending::TimeLimit),
            None => None,
        };
        let v_dir = next.base_linvel.xy().dot(&self.direction);
        let reward = self.reward.of(v_dir, pd_power(&robot, self.sim.targets(), &next), non_foot_contact);
        let next_obs = observe(&robot, &next, &action, self.walker.gait_phase());
        let obs = std::mem::replace(&mut self.obs, next_obs.clone());
        Ok(Step { obs, mu_phi, action, reward, next_obs, state: next, contacts, info, status, non_foot_contact, ending })
    }
}

/// Mechanical power of the PD torques (W): sum |tau * qd| with the explicit saturated
/// PD law at the state (the physics uses its implicit form; the two differ by less
/// than one physics step's damping).
pub fn pd_power(robot: &Robot, targets: &[f64], state: &SimState) -> f64 {
    let t = &robot.table;
    robot
        .model
        .joints
        .iter()
        .enumerate()
        .map(|(j, spec)| {
            let tau = (t.kp[j] * (targets[j] - state.q[j]) - t.kd[j] * state.qd[j]).clamp(-spec.effort, spec.effort);
            (tau * state.qd[j]).abs()
        })
        .sum()
}

/// How a walk went.
#[derive(Clone, Debug)]
pub struct WalkReport {
    pub seconds: f64,
    pub fall: Option<Fall>,
    pub ending: Ending,
    /// The base's displacement over the walk's time (world frame), the step that ended
    /// it included. Not eval's QD descriptor, which is the mean base velocity over the
    /// steps before an ending fall or contact (`eval::Rollout::outcome`).
    pub mean_velocity: Vector3<f64>,
    /// Control steps with a non-foot link touching the floor or scene.
    pub non_foot_steps: usize,
    /// Control steps the walker reported an emergency.
    pub emergency_steps: usize,
}

/// Runs the episode to its end with Phi's own mean action; `on_step` sees every step
/// (and may act on the sim or the walker: push it, steer). The loop `record
/// --controller walk`, `check-controller` and the tests share.
pub fn run_walking(ep: &mut Episode, mut on_step: impl FnMut(&mut Episode, &Step) -> Result<()>) -> Result<WalkReport> {
    let start = ep.sim.state().base.translation.vector;
    let t0 = ep.sim.time();
    let (mut non_foot_steps, mut emergency_steps) = (0, 0);
    let ending = loop {
        let step = ep.step(|_, mu| mu.to_vec())?;
        non_foot_steps += usize::from(step.non_foot_contact);
        emergency_steps += usize::from(step.status != WalkStatus::Ok);
        on_step(ep, &step)?;
        if let Some(e) = step.ending {
            break e;
        }
    };
    let t = (ep.sim.time() - t0).max(1e-9);
    let mean_velocity = (ep.sim.state().base.translation.vector - start) / t;
    let fall = match &ending {
        Ending::Fall(f) => Some(f.clone()),
        _ => None,
    };
    Ok(WalkReport { seconds: ep.sim.time() - t0, fall, ending, mean_velocity, non_foot_steps, emergency_steps })
}
