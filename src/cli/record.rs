//! `dldl record` and `dldl stand`.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{bail, Result};

use super::PhysicsArgs;
use crate::control::stand::{run_standing, StandReport};
use crate::control::StandController;
use crate::robot::Robot;
use crate::sim::scene::default_scene_path;
use crate::sim::Sim;
use crate::control::episode::Episode;
use crate::control::walk::GaitStyle;
use crate::viz::session::{record_rollout, record_standing, record_walking};
use crate::viz::{self, Sink};

#[derive(clap::Args, Debug)]
pub struct RecordArgs {
    /// Robot: g1 or h1_2 (default: the checkpoint's, else g1).
    #[arg(long)]
    pub robot: Option<String>,
    /// Task (zone) to start in: open, side or sneak (default: the checkpoint's, else sneak).
    #[arg(long)]
    pub task: Option<String>,
    /// Load only the task's zone instead of the whole warehouse (a --checkpoint rollout,
    /// as eval's and the lab's, always runs in its zone alone).
    #[arg(long, conflicts_with = "checkpoint")]
    pub alone: bool,
    /// Simulated seconds.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Output .rrd (default recordings/<robot>-<task>.rrd).
    #[arg(long, conflicts_with_all = ["spawn", "connect"])]
    pub out: Option<PathBuf>,
    /// Stream to a newly spawned Rerun viewer (`rerun` on PATH) instead of a file.
    #[arg(long, conflicts_with = "connect")]
    pub spawn: bool,
    /// Stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy.
    #[arg(long, value_name = "ADDR")]
    pub connect: Option<String>,
    /// Scene file.
    #[arg(long, default_value_os_t = default_scene_path())]
    pub scene: PathBuf,
    /// What drives the robot: the standing balance loop, or the walking controller
    /// (Phi, with the robot's `[walking]` gains).
    #[arg(long, value_enum, default_value_t = Controller::Stand)]
    pub controller: Controller,
    /// Walking: forward speed (m/s).
    #[arg(long, default_value_t = 0.0)]
    pub speed: f64,
    /// Walking: sideways speed (m/s, + left).
    #[arg(long, default_value_t = 0.0)]
    pub lateral: f64,
    /// Walking: turn rate (rad/s, + left).
    #[arg(long, default_value_t = 0.0)]
    pub turn: f64,
    /// Walking: gait-style overrides applied after --speed/--lateral/--turn, e.g.
    /// `body_height=0.2,step_duration=0.45` (names: see README, "Gait styles").
    #[arg(long, default_value = "")]
    pub style: String,
    /// Drive the robot with this DLDL checkpoint fused with Phi (the loop `dldl eval` scores).
    #[arg(long, conflicts_with_all = ["speed", "lateral", "turn", "style", "controller"])]
    pub checkpoint: Option<PathBuf>,
    /// With --checkpoint: `random` (z ~ U(-1,1)^d, from --seed) or the index of an
    /// episode in the checkpoint's latent library (NAME.latents.json).
    #[arg(long, default_value = "random", requires = "checkpoint")]
    pub latent: String,
    /// With --checkpoint: the baseline covariance exponent x (Sigma_Phi = exp(x) I);
    /// `inf` runs the policy alone.
    #[arg(long, default_value_t = -2.4, allow_hyphen_values = true, requires = "checkpoint")]
    pub x: f64,
    /// With --checkpoint: execute a sample of the fused Gaussian instead of its mean.
    #[arg(long, requires = "checkpoint")]
    pub stochastic: bool,
    /// With --checkpoint: the start perturbation and random draws (as evaluation `seed`).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub physics: PhysicsArgs,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq)]
pub enum Controller {
    Stand,
    /// The baseline controller Phi (the DCM walker).
    #[value(alias = "baseline")]
    Walk,
}

#[derive(clap::Args, Debug)]
pub struct StandArgs {
    /// Robot: g1 or h1_2.
    #[arg(long, default_value = "g1")]
    pub robot: String,
    /// Simulated seconds.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    #[command(flatten)]
    pub physics: PhysicsArgs,
}

/// A robot in a scene at a task's start, ready to step.
pub fn setup(robot: &str, scene_path: &std::path::Path, task: &str, alone: bool, physics: &PhysicsArgs) -> Result<Sim> {
    let robot = Arc::new(Robot::by_name(robot)?);
    for w in &robot.model.warnings {
        log::warn!("{w}");
    }
    Sim::at_task(robot, scene_path, task, alone, physics.params())
}

pub fn record(a: RecordArgs) -> Result<()> {
    crate::control::stand::check_duration(a.seconds)?;
    // Before the file is made: an error from the first step on leaves it as `.partial`.
    crate::control::episode::control_steps(a.seconds, a.physics.params().control_hz)?;
    if a.controller == Controller::Stand && a.checkpoint.is_none() && ((a.speed, a.lateral, a.turn) != (0.0, 0.0, 0.0) || !a.style.is_empty()) {
        bail!("--speed, --lateral, --turn and --style command the walking controller: add --controller walk");
    }
    let model = a.checkpoint.as_deref().map(crate::lab::model::Model::load).transpose()?;
    let task = a.task.clone().or_else(|| model.as_ref().map(|m| m.task.clone())).unwrap_or_else(|| "sneak".into());
    let robot_name = match (&model, &a.robot) {
        (Some(m), Some(r)) if &m.robot != r => bail!("--robot {r}, but checkpoint {} is for robot '{}'", m.path.display(), m.robot),
        (Some(m), _) => m.robot.clone(),
        (None, r) => r.clone().unwrap_or_else(|| "g1".into()),
    };
    let sink = match (&a.out, a.spawn, &a.connect) {
        (_, true, _) => Sink::Spawn,
        (_, _, Some(addr)) => Sink::Connect(addr.clone()),
        (Some(p), _, _) => Sink::File(p.clone()),
        (None, _, _) => Sink::File(PathBuf::from(format!("recordings/{robot_name}-{task}.rrd"))),
    };
    if let Sink::File(p) = &sink {
        if !viz::is_rrd(p) {
            bail!("--out {} should end in .rrd", p.display());
        }
        crate::fsutil::check_not_others_recording("--out", p)?;
    }
    // The first Ctrl-C ends the recording at the next step, closed under its name.
    crate::interrupt::watch()?;
    if let Some(model) = model {
        record_fused(&a, &model, &task, &sink)?;
        if let Sink::File(p) = &sink {
            println!("wrote {}", p.display());
        }
        return Ok(());
    }
    match a.controller {
        Controller::Stand => {
            let mut sim = setup(&robot_name, &a.scene, &task, a.alone, &a.physics)?;
            let report = record_standing(&mut sim, &sink, a.seconds)?;
            print_report(&sim, &report);
        }
        Controller::Walk => {
            let robot = Arc::new(Robot::by_name(&robot_name)?.for_walking());
            let sim = Sim::at_task(robot.clone(), &a.scene, &task, a.alone, a.physics.params())?;
            let mut style = GaitStyle::forward(&robot, a.speed);
            style.lateral_speed = a.lateral;
            style.turn_rate = a.turn;
            let style = style.with_overrides(&a.style)?;
            if let Err(e) = style.check_in(&robot.config.gait) {
                log::warn!("{e} (robot.toml [gait]); running it anyway");
            }
            let direction = sim.scene.as_ref().map(|s| s.task(&task)).transpose()?.map(|t| t.direction).unwrap_or_else(nalgebra::Vector2::x);
            let mut ep = Episode::new(sim, style, direction, a.seconds)?;
            let r = record_walking(&mut ep, &sink)?;
            let sim = &ep.sim;
            println!(
                "{}: {:.1} s walking, mean velocity ({:+.3}, {:+.3}) m/s, non-foot contact steps {}, emergency steps {}, {}",
                sim.robot.config.name,
                r.seconds,
                r.mean_velocity.x,
                r.mean_velocity.y,
                r.non_foot_steps,
                r.emergency_steps,
                r.fall.as_ref().map(|f| format!("FELL ({f})")).unwrap_or_else(|| "on its feet".into())
            );
        }
    }
    if let Sink::File(p) = &sink {
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// `record --checkpoint`: the fused rollout of `dldl eval` and the lab, logged.
fn record_fused(a: &RecordArgs, m: &crate::lab::model::Model, task: &str, sink: &Sink) -> Result<()> {
    use crate::eval::{Execution, Rollout};
    // The range `eval` takes: what is recorded can be scored.
    super::eval::check_x(a.x)?;
    let robot = Arc::new(Robot::by_name(&m.robot)?.for_walking());
    m.warn_if_physics_differs(&robot, &a.physics.params());
    if m.task != task {
        log::warn!("{} was trained on task {}, recorded on {task}", m.path.display(), m.task);
    }
    let choice = crate::lab::LatentChoice::parse(&a.latent, a.seed)?;
    m.check_asked(&choice)?;
    let latent = m.latent(&choice)?;
    let execution = Execution::Fused { x: a.x, stochastic: a.stochastic };
    let mut r = Rollout::new(&robot, &a.scene, task, a.physics.params(), a.seconds, a.seed)?.with_policy(m.policy.clone(), latent, execution)?;
    let o = record_rollout(&mut r, sink, m.map.clone())?;
    println!(
        "{} {task}, {}, x {}: survived {} steps ({}), mean velocity ({:+.3}, {:+.3}, {:+.3}) m/s, {} steps fell back to Phi",
        robot.config.name,
        if m.policy.latent_free { "no latent (AWAC)".to_string() } else { choice.describe() },
        a.x,
        o.survival_steps,
        o.ending,
        o.velocity[0],
        o.velocity[1],
        o.velocity[2],
        o.fallbacks.total()
    );
    Ok(())
}

fn print_report(sim: &Sim, r: &StandReport) {
    println!(
        "{}: {:.1} s, height drift {:.1} mm, max tilt {:.2} deg, foot slide {:.2} mm, non-foot contact steps {}, {}",
        sim.robot.config.name,
        r.seconds,
        r.height_drift * 1e3,
        r.max_tilt_deg,
        r.foot_slide * 1e3,
        r.non_foot_steps,
        match &r.fall {
            Some(f) => format!("FELL ({f})"),
            None => "standing".to_string(),
        }
    );
}

pub fn stand(a: StandArgs) -> Result<()> {
    let robot = Arc::new(Robot::by_name(&a.robot)?);
    let mut sim = Sim::new(robot.clone(), None, a.physics.params())?;
    let ctrl = StandController::new(robot);
    let report = run_standing(&mut sim, &ctrl, a.seconds, |_, _, _, _| Ok(()))?;
    print_report(&sim, &report);
    Ok(())
}
