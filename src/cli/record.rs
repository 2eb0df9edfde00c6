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
    /// Task (zone) to start in: open, side or sneak (default: the checkpoint's if it is
    /// one, else open, as the lab takes it).
    #[arg(long)]
    pub task: Option<String>,
    /// Load only the task's zone instead of the whole warehouse (a --checkpoint rollout,
    /// as eval's and the lab's, always runs in its zone alone).
    #[arg(long, conflicts_with = "checkpoint")]
    pub alone: bool,
    /// Simulated seconds.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Output .rrd. Default: recordings/<robot>-<task>.rrd standing, <robot>-<task>-walk.rrd
    /// walking, and with --checkpoint <checkpoint>-<task>-<mode>.rrd (the mode x<X>, phi
    /// or pi, as eval names it), then -latent<K>, -stochastic and -seed<S> when given (S
    /// not 0).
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
    /// With --checkpoint: the baseline covariance exponent x (Sigma_Phi = exp(x) I), in
    /// [-50, 50] (default -2.4; only with --mode fused).
    #[arg(long, allow_hyphen_values = true, requires = "checkpoint")]
    pub x: Option<f64>,
    /// With --checkpoint: what acts, as `eval --mode` (fused: the PoE of Phi and pi at
    /// --x; baseline: Phi alone, eval's x -> -inf; policy: pi alone, x -> +inf, Phi
    /// still taking over where pi's action is unusable).
    #[arg(long, value_enum, default_value_t = super::eval::ModeArg::Fused, requires = "checkpoint")]
    pub mode: super::eval::ModeArg,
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
    /// The baseline controller Phi (the DCM walker); `baseline` names it too.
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
    Sim::at_task(robot, scene_path, task, alone, physics.params())
}

pub fn record(a: RecordArgs) -> Result<()> {
    // Before the file is made: an error from the first step on leaves it as `.partial`.
    a.physics.params().validate()?;
    crate::control::episode::control_steps_for("--seconds", a.seconds, a.physics.params().control_hz)?;
    if a.controller == Controller::Stand && a.checkpoint.is_none() && ((a.speed, a.lateral, a.turn) != (0.0, 0.0, 0.0) || !a.style.is_empty()) {
        bail!("--speed, --lateral, --turn and --style command the walking controller: add --controller walk");
    }
    let model = a.checkpoint.as_deref().map(crate::lab::model::Model::load).transpose()?;
    let task = super::lab::zone_task(a.task.as_deref(), model.as_ref().map(|m| m.task.as_str()));
    let robot_name = super::lab::lab_robot(a.robot.as_deref(), model.as_ref().map(|m| m.robot.as_str()), model.as_ref().map(|m| m.path.as_path()))?;
    let execution = model.as_ref().map(|_| fused_execution(&a)).transpose()?;
    // Parsed once, before any file is made: it names the default file and picks the latent.
    let choice = model.as_ref().map(|_| crate::lab::LatentChoice::parse(&a.latent, a.seed)).transpose()?;
    let default_name = match (&model, &execution, &choice) {
        (Some(m), Some((_, mode)), Some(choice)) => {
            let stem = m.path.file_stem().map_or("model".into(), |s| s.to_string_lossy().to_string());
            // As eval names its runs, with the library entry: every setting that makes
            // another rollout (the seed draws the start, and a random latent).
            // The parsed entry, so `--latent 01` names the same file as `--latent 1`.
            let latent = match choice {
                crate::lab::LatentChoice::Library(k) if a.mode != super::eval::ModeArg::Baseline && !m.policy.latent_free => format!("-latent{k}"),
                _ => String::new(),
            };
            let stochastic = if a.stochastic { "-stochastic" } else { "" };
            let seed = if a.seed != 0 { format!("-seed{}", a.seed) } else { String::new() };
            format!("{stem}-{task}-{mode}{latent}{stochastic}{seed}")
        }
        _ if a.controller == Controller::Walk => format!("{robot_name}-{task}-walk"),
        _ => format!("{robot_name}-{task}"),
    };
    let sink = match (&a.out, a.spawn, &a.connect) {
        (_, true, _) => Sink::Spawn,
        (_, _, Some(addr)) => Sink::Connect(addr.clone()),
        (Some(p), _, _) => Sink::File(p.clone()),
        (None, _, _) => Sink::File(PathBuf::from(format!("recordings/{default_name}.rrd"))),
    };
    let _hold = match &sink {
        Sink::File(p) => {
            if !viz::is_rrd(p) {
                bail!("--out {} should end in .rrd", p.display());
            }
            Some(crate::fsutil::hold_recording_name("--out", p)?)
        }
        _ => None,
    };
    // Said, as eval says it: the default names of two models with one file stem
    // (assets/models/g1-open, checkpoints/g1-open) are one name.
    let replacing = if matches!(&sink, Sink::File(p) if p.exists()) { " (replacing an earlier recording)" } else { "" };
    // The first Ctrl-C ends the recording at the next step, closed under its name.
    crate::interrupt::watch()?;
    if let (Some(model), Some((execution, _)), Some(choice)) = (model, execution, choice) {
        record_fused(&a, &model, &task, execution, &choice, &sink)?;
        if let Sink::File(p) = &sink {
            println!("wrote {}{replacing}", p.display());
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
            // Named by their flags, not by the style parameters they set.
            for (flag, v) in [("--speed", a.speed), ("--lateral", a.lateral), ("--turn", a.turn)] {
                anyhow::ensure!(v.is_finite() && v.abs() <= crate::control::walk::MAX_STYLE_VALUE, "{flag} {}: must be a number within +-{}", crate::sim::readable(v), crate::control::walk::MAX_STYLE_VALUE);
            }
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
        println!("wrote {}{replacing}", p.display());
    }
    Ok(())
}

/// `record --checkpoint`'s execution and its name, as eval takes `--mode`, `--x` and
/// `--stochastic` (what is recorded can be scored).
fn fused_execution(a: &RecordArgs) -> Result<(crate::eval::Execution, String)> {
    let execution = super::eval::mode_execution(a.mode, a.x, a.stochastic)?;
    anyhow::ensure!(a.mode != super::eval::ModeArg::Baseline || a.latent == "random", "--latent {}: Phi alone (--mode baseline) takes no latent", a.latent);
    Ok(execution)
}

/// `record --checkpoint`: the fused rollout of `dldl eval` and the lab, logged.
fn record_fused(a: &RecordArgs, m: &crate::lab::model::Model, task: &str, execution: crate::eval::Execution, choice: &crate::lab::LatentChoice, sink: &Sink) -> Result<()> {
    use crate::eval::{Execution, Rollout};
    let robot = Arc::new(Robot::by_name(&m.robot)?.for_walking());
    m.warn_if_physics_differs(&robot, &a.physics.params());
    if m.task != task {
        log::warn!("{} was trained on task {}, recorded on {task}", m.path.display(), m.task);
    }
    let mut r = Rollout::new(&robot, &a.scene, task, a.physics.params(), a.seconds, a.seed)?;
    let (acting, latent_said) = match execution {
        Execution::Baseline => ("Phi alone".to_string(), "no latent".to_string()),
        Execution::Fused { x, .. } => {
            m.check_asked(choice)?;
            r = r.with_policy(m.policy.clone(), m.latent(choice)?, execution)?;
            let acting = if x == f64::INFINITY { "pi alone".to_string() } else { format!("x {x}") };
            (acting, if m.policy.latent_free { "no latent (AWAC)".to_string() } else { choice.describe() })
        }
    };
    let o = record_rollout(&mut r, sink, m.map.clone())?;
    println!(
        "{} {task}, {latent_said}, {acting}{}: survived {} ({}), mean velocity ({:+.3}, {:+.3}, {:+.3}) m/s, {} fell back to Phi",
        robot.config.name,
        if matches!(execution, Execution::Fused { stochastic: true, .. }) { ", stochastic" } else { "" },
        crate::progress::counted(o.survival_steps, "step"),
        o.ending,
        o.velocity[0],
        o.velocity[1],
        o.velocity[2],
        crate::progress::counted(o.fallbacks.total(), "step")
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
    a.physics.params().validate()?;
    crate::control::episode::control_steps_for("--seconds", a.seconds, a.physics.params().control_hz)?;
    let robot = Arc::new(Robot::by_name(&a.robot)?);
    let mut sim = Sim::new(robot.clone(), None, a.physics.params())?;
    let ctrl = StandController::new(robot);
    let report = run_standing(&mut sim, &ctrl, a.seconds, |_, _, _, _| Ok(()))?;
    print_report(&sim, &report);
    Ok(())
}
