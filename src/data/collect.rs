//! Dataset collection: episodes driven by the baseline controller Phi with a gait
//! style drawn per episode (and optionally switched mid-episode), small Gaussian
//! action noise and random initial perturbations, stepped through the one episode
//! path (`control::episode`). Episode `i` uses seed `seed + i` alone, so a dataset
//! is the same whatever the number of threads.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;

use super::messages::{Episode as EpisodeMsg, Transition};
use super::store::{DatasetWriter, Layout, Physics, Stats};
use crate::control::episode::{Ending, Episode};
use crate::control::navigate::Navigator;
use crate::control::walk::GaitStyle;
use crate::robot::Robot;
use crate::sim::observation;
use crate::sim::{Sim, SimParams};

#[derive(Clone, Debug)]
pub struct CollectConfig {
    pub task: String,
    pub scene: PathBuf,
    pub episodes: u32,
    /// Episode length (s).
    pub seconds: f64,
    pub seed: u64,
    /// Standard deviation of the Gaussian noise added to Phi's action (action units:
    /// 0.05 is 0.0125 rad on the joint target); `default_action_noise` per task.
    pub action_noise: f64,
    /// Chance that an episode switches to a second style at a random time in its middle half.
    pub switch_probability: f64,
    pub params: SimParams,
}

/// The action noise a task's data is collected with by default (action units). The
/// executed noise is what puts states off Phi's path, with Phi's correction as the
/// label, into the data: a policy cloned from 0.05-noise data fell within seconds once
/// it acted, from 0.3-noise data it walked (docs/training.md, "Action noise in the data"). 0.3 is as much
/// as the open zone allows (half the episodes still run their 20 s); in the side
/// corridor and the door frame it ends nearly every episode on a contact, 0.15 does not.
pub fn default_action_noise(task: &str) -> f64 {
    match task {
        "open" => 0.3,
        _ => 0.15,
    }
}

/// The most episodes one dataset is collected with: a million of 20 s is about 0.5 TB
/// (4294967295 had run on; more is a typo).
pub const MAX_EPISODES: u32 = 1_000_000;

/// The largest `--action-noise` taken (action units).
pub const MAX_ACTION_NOISE: f64 = 2.0;

impl CollectConfig {
    pub fn new(task: &str, episodes: u32) -> Self {
        Self {
            task: task.into(),
            scene: crate::sim::scene::default_scene_path(),
            episodes,
            seconds: 20.0,
            seed: 0,
            action_noise: default_action_noise(task),
            switch_probability: 0.5,
            params: SimParams::default(),
        }
    }

    pub fn validate(&self) -> Result<()> {
        if !(1..=MAX_EPISODES).contains(&self.episodes) {
            bail!("--episodes {}: must be 1..={MAX_EPISODES}", self.episodes);
        }
        self.params.validate()?;
        // Before the dataset's file is made: a run refused here leaves none.
        crate::control::episode::control_steps_for("--seconds", self.seconds, self.params.control_hz)?;
        if !(self.action_noise.is_finite() && self.action_noise >= 0.0) {
            bail!("--action-noise {} must be finite and >= 0", self.action_noise);
        }
        // 2 is 0.5 rad of noise on each joint target: past it the data is noise, not
        // Phi's corrections (0.3 already ends half the open zone's episodes).
        if self.action_noise > MAX_ACTION_NOISE {
            bail!("--action-noise {} is past {MAX_ACTION_NOISE} (action units; 0.3 is the open zone's default)", self.action_noise);
        }
        if !(0.0..=1.0).contains(&self.switch_probability) {
            bail!("--switch-probability {} outside [0, 1]", self.switch_probability);
        }
        self.params.validate()
    }
}

/// The share of the drawn lateral speed a `sneak` style keeps: +-0.17 m/s becomes
/// +-0.10, within what the navigator's line holding can take back.
const SNEAK_LATERAL_SHARE: f64 = 0.6;

/// A style for `task` drawn from the robot's documented ranges, with the
/// parameters the task needs pinned to the part of their range that does it: in
/// `open` the robot walks forward, in `side` it steps sideways (see below), under
/// the `sneak` shutter it crouches below the edge. What the task leaves free stays drawn from the full range: that
/// is the diversity.
pub fn task_style(robot: &Robot, task: &str, rng: &mut impl Rng) -> Result<GaitStyle> {
    let g = &robot.config.gait;
    let mut s = GaitStyle::sample(g, rng);
    let mut within = |[lo, hi]: [f64; 2], from: f64, to: f64| lo + (hi - lo) * rng.random_range(from..to);
    match task {
        "open" => s.step_length = within(g.step_length, 0.5, 1.0),
        "side" => {
            // Between walls in front and behind: a slight forward lean, no arm swing,
            // low crouch and lift (both swing the thighs forward), no turning.
            s.lateral_speed = within(g.lateral_speed, 0.75, 1.0);
            // Forward/back is the navigator's, holding the corridor's middle: a drawn
            // forward step walked the robot into the cargo against it.
            s.step_length = 0.0;
            s.turn_rate = 0.0;
            s.body_height = within(g.body_height, 0.0, 0.05);
            s.step_height = within(g.step_height, 0.0, 0.3);
            s.torso_pitch = within(g.torso_pitch, 0.25, 0.5);
            s.arm_swing = 0.0;
        }
        "sneak" => {
            // Head below the shutter edge (0.86 H) with 3 % of H to spare (with 2 %
            // the torso of 1 in 4 episodes touched it).
            let need = (1.0 - 0.86 + 0.03) * robot.config.nominal_height;
            if g.body_height[1] < need {
                bail!("robot {}: gait.body_height reaches {} m, the shutter needs {need:.3} m", robot.config.name, g.body_height[1]);
            }
            s.body_height = within([need, g.body_height[1]], 0.0, 1.0);
            // Crouched, the fastest steps and highest lifts bob the head into the
            // shutter (7 of 40 episodes with the full upper half of each range).
            s.step_length = within(g.step_length, 0.5, 0.85);
            s.step_height = within(g.step_height, 0.0, 0.6);
            s.turn_rate = 0.0;
            // The navigator holds the door's line with at most 0.12 m/s sideways: a drawn
            // lateral speed past that walked the robot into a door post (14 of the 36
            // such episodes in 200, against 1 of the other 164). Scaled, not redrawn:
            // half the styles still keep it at zero, and the other draws stay as they were.
            s.lateral_speed *= SNEAK_LATERAL_SHARE;
        }
        other => bail!("no collection rule for task '{other}' (open, side, sneak)"),
    }
    s.validate()?;
    Ok(s)
}

/// One episode and its transitions, from seed `seed` (the episode's own).
pub fn collect_episode(robot: &Arc<Robot>, cfg: &CollectConfig, index: u32) -> Result<(EpisodeMsg, Vec<Transition>)> {
    let seed = cfg.seed.wrapping_add(index as u64);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut sim = Sim::at_task(robot.clone(), &cfg.scene, &cfg.task, true, cfg.params)?;
    let scene = sim.scene.clone().context("collection needs a scene")?;
    let task = scene.task(&cfg.task)?.clone();
    crate::control::check::perturbed_start(&mut sim, &task.start, &mut rng)?;

    let first = task_style(robot, &cfg.task, &mut rng)?;
    let switch = rng.random_bool(cfg.switch_probability).then(|| -> Result<(f64, GaitStyle)> {
        Ok((cfg.seconds * rng.random_range(0.25..0.75), task_style(robot, &cfg.task, &mut rng)?))
    });
    let switch = switch.transpose()?;
    let noise = Normal::new(0.0, cfg.action_noise.max(1e-12)).expect("finite, positive std");
    let navigator = Navigator::for_task(&scene, &cfg.task, robot)?;

    let mut ep = Episode::new(sim, first, task.direction, cfg.seconds)?;
    ep.end_on_contact = true;
    let mut style = first;
    let mut due_at_step: Option<u64> = None;
    // When the second style took over (its label): not the drawn time, up to a step
    // before it, and none if the episode ended first (it had been labelled switched).
    let mut switched_at: Option<f64> = None;
    let mut transitions: Vec<Transition> = Vec::with_capacity((ep.max_steps as usize).min(1 << 16));
    let ending = loop {
        // The second style takes over when the first step after its time begins:
        // changing step duration or stance width mid-step tipped the robot over.
        if let Some((at, second)) = switch {
            if ep.sim.time() >= at && due_at_step.is_none() {
                due_at_step = Some(ep.walker.steps_begun() + 1);
            }
            if due_at_step.is_some_and(|n| ep.walker.steps_begun() >= n) {
                style = second;
                switched_at.get_or_insert(ep.sim.time());
            }
        }
        // The task line: back onto it (and round the open zone's box), on top of the drawn style.
        ep.walker.style = navigator.steer(&style, &ep.sim.state().base);

        let step = ep.step(|_, mu| if cfg.action_noise > 0.0 { mu.iter().map(|a| a + noise.sample(&mut rng)).collect() } else { mu.to_vec() })?;
        if let Some(e @ Ending::Fall(crate::sim::Fall::NotFinite)) = &step.ending {
            // A blown-up step's values are not finite (the writer refuses them): the
            // episode ends on the step before, as a fall.
            if let Some(last) = transitions.last_mut() {
                (last.done, last.terminated) = (true, true);
            }
            log::warn!("episode {index}: {e:?} at {:.2} s, its last step left out", ep.sim.time());
            break e.clone();
        }
        let s = &step.state;
        let q = s.base.rotation.coords; // (x, y, z, w)
        transitions.push(Transition {
            episode: index,
            step: (ep.steps - 1) as u32,
            obs: step.obs.iter().map(|&v| v as f32).collect(),
            action: step.action.iter().map(|&v| v as f32).collect(),
            reward: step.reward as f32,
            next_obs: step.next_obs.iter().map(|&v| v as f32).collect(),
            done: step.ending.is_some(),
            terminated: matches!(step.ending, Some(Ending::Fall(_) | Ending::Contact)),
            base_pose: [s.base.translation.x, s.base.translation.y, s.base.translation.z, q.x, q.y, q.z, q.w].iter().map(|&v| v as f32).collect(),
            base_velocity: s.base_linvel.iter().chain(s.base_angvel.iter()).map(|&v| v as f32).collect(),
        });
        if let Some(e) = step.ending {
            let what: Vec<String> = step.contacts.non_foot.iter().map(|pair| crate::sim::contact::describe_contact(robot, Some(&scene), pair)).collect();
            log::debug!("episode {index} ({:?}) ended at {:.2} s: {e:?} {}", ep.walker.style, ep.sim.time(), what.join("; "));
            break e;
        }
    };
    let mut style_names: Vec<String> = GaitStyle::names().iter().map(|s| s.to_string()).collect();
    let mut style_values: Vec<f64> = first.to_array().to_vec();
    if let (Some((_, second)), Some(at)) = (switch, switched_at) {
        style_names.push("switch_at_s".into());
        style_values.push(at);
        style_names.extend(GaitStyle::names().iter().map(|n| format!("switch.{n}")));
        style_values.extend(second.to_array());
    }
    let msg = EpisodeMsg {
        episode: index,
        robot: robot.config.name.clone(),
        task: cfg.task.clone(),
        seed,
        steps: transitions.len() as u32,
        termination: ending.label().into(),
        style_names,
        style_values,
    };
    Ok((msg, transitions))
}

/// The dataset's layout for `robot` on `task`.
pub fn layout(robot: &Robot, task: &str, params: &SimParams) -> Layout {
    Layout {
        robot: robot.config.name.clone(),
        task: task.into(),
        control_hz: params.control_hz,
        obs_names: observation::layout(robot),
        action_names: robot.model.joints.iter().map(|j| j.name.clone()).collect(),
        physics: Some(physics(robot, params)),
    }
}

/// The physics `params` simulate `robot` with (its own substeps unless told).
pub fn physics(robot: &Robot, params: &SimParams) -> Physics {
    Physics { dt: params.dt, solver_iterations: params.solver_iterations(robot) }
}

/// Collects `cfg.episodes` episodes into `out` (MCAP), in parallel on the current
/// rayon pool, written in episode order; `progress(done)` after each batch.
pub fn collect(robot: &Arc<Robot>, cfg: &CollectConfig, out: &Path, mut progress: impl FnMut(u32)) -> Result<Stats> {
    cfg.validate()?;
    // A task the scene lacks or the robot's ranges can't do fails before the file is created.
    crate::sim::Scene::load(&cfg.scene, robot.config.nominal_height, Some(&cfg.task))?;
    task_style(robot, &cfg.task, &mut ChaCha8Rng::seed_from_u64(cfg.seed))?;
    let mut writer = DatasetWriter::create(out, layout(robot, &cfg.task, &cfg.params))?;
    // Batches bound the memory (a 20 s episode is ~0.5 MB in memory) and keep the order.
    let batch = (4 * rayon::current_num_threads()).max(1) as u32;
    let mut done = 0;
    // Ctrl-C (when watched): no episode starts after it, the batch under way is
    // dropped, what is written stays in the .partial.
    let partial = writer.partial().to_path_buf();
    let earlier = if out.exists() { format!(", {} is as it was", out.display()) } else { String::new() };
    let salvaged = super::store::salvaged_name(out);
    // Where the episodes `kept` (as the error has them) are, and how to make a dataset of them.
    let kept_in_partial = |kept: &str| {
        let (partial, salvaged) = (partial.display(), salvaged.display());
        format!("{partial} holds {kept} (`dldl dataset salvage {partial} --out {salvaged}` makes a dataset of them){earlier}")
    };
    // Ctrl-C or any other error: the episodes already written stay in the .partial,
    // and the error says where (a full disk had left it unnamed, and the next run
    // refused it); with none written, the .partial goes.
    let ended = |e: anyhow::Error, written: u32, writer: DatasetWriter| {
        if written == 0 {
            let _ = crate::data::store::discard_saying(writer);
            return e.context(format!("stopped before the first episode was written: nothing written{earlier}"));
        }
        e.context(format!("stopped after {written} of {} episodes; {}", cfg.episodes, kept_in_partial("them")))
    };
    while done < cfg.episodes {
        let end = (done + batch).min(cfg.episodes);
        let episodes: Vec<_> = match (done..end).into_par_iter().map(|i| crate::interrupt::check().and_then(|()| collect_episode(robot, cfg, i))).collect::<Result<_>>() {
            Ok(e) => e,
            Err(e) => return Err(ended(e, done, writer)),
        };
        // Counted as written, so that a write failing inside a batch says what is kept.
        for (msg, transitions) in &episodes {
            if let Err(e) = writer.write_episode(msg, transitions) {
                return Err(ended(e, done, writer));
            }
            done += 1;
        }
        debug_assert_eq!(done, end);
        progress(done);
    }
    // The last write (statistics and summary) failing leaves every episode in the .partial.
    writer.finish().map_err(|e| e.context(format!("all {done} episodes given to the writer, but the file's end not written; {}", kept_in_partial("those that reached the disk"))))
}
