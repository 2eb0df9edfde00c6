//! The acceptance scenarios of the baseline controller (issue 3), each run over
//! seeds with small random initial perturbations; `dldl check-controller` prints them.

use std::sync::Arc;

use anyhow::Result;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::episode::{run_walking, Episode};
use super::walk::GaitStyle;
use crate::robot::Robot;
use crate::sim::{Sim, SimParams};

#[derive(Clone, Debug)]
pub struct Scenario {
    pub name: String,
    pub task: String,
    pub style: GaitStyle,
    pub seconds: f64,
    /// Lateral push on the pelvis: (time s, impulse N·s), over 0.1 s.
    pub push: Option<(f64, f64)>,
    /// Steer around the task's obstacles.
    pub navigate: bool,
    /// Stop turning (turn rate 0, stepping on in place) once the base has turned this far (rad).
    pub turn_until: Option<f64>,
}

/// One seed's outcome.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub fell: bool,
    /// When it fell (s).
    pub fell_at: Option<f64>,
    pub contact_steps: usize,
    /// Mean velocity in the start heading's frame (forward, left).
    pub velocity: Vector2<f64>,
    /// Yaw turned (rad, unwrapped).
    pub turned: f64,
    /// Distance travelled along the task direction (m) and whether it reached the task's goal.
    pub progress: f64,
    pub reached_goal: bool,
    /// The first non-foot contact with the floor or scene: (time s, "link touches object").
    pub first_contact: Option<(f64, String)>,
}

/// Resets `sim` to `start` with the small random perturbations every scenario seed and
/// collected episode starts from: yaw ±0.02 rad, position ±1 cm, joints ±0.02 rad.
/// Returns the perturbed yaw.
pub fn perturbed_start(sim: &mut Sim, start: &Isometry3<f64>, rng: &mut impl Rng) -> Result<f64> {
    let (_, _, yaw0) = start.rotation.euler_angles();
    let yaw = yaw0 + rng.random_range(-0.02..0.02);
    let t = start.translation.vector + Vector3::new(rng.random_range(-0.01..0.01), rng.random_range(-0.01..0.01), 0.0);
    let q: Vec<f64> = sim.robot.table.q_default.iter().map(|q| q + rng.random_range(-0.02..0.02)).collect();
    sim.reset(&Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)), &q)?;
    Ok(yaw)
}

/// Runs `scenario` for `robot` from its task start with seed-dependent perturbations
/// ([`perturbed_start`]).
pub fn run_seed(robot: &Arc<Robot>, scenario: &Scenario, seed: u64, params: SimParams) -> Result<Outcome> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut sim = Sim::at_task(robot.clone(), &crate::sim::scene::default_scene_path(), &scenario.task, true, params)?;
    let start = sim.scene.as_ref().expect("at_task loads a scene").task(&scenario.task)?.start;
    let (_, _, yaw0) = start.rotation.euler_angles();
    let yaw = perturbed_start(&mut sim, &start, &mut rng)?;
    let (mut last_yaw, mut turned) = (yaw, 0.0);
    let push = scenario.push;
    let mut pushed = false;
    let heading = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw0);
    let scene = sim.scene.clone().expect("at_task loads a scene");
    let task = scene.task(&scenario.task)?.clone();
    let navigator = scenario.navigate.then(|| crate::control::navigate::Navigator::for_robot(&scene, &task, robot));
    let task_dir = task.direction;
    let from = sim.state().base.translation.vector.xy();
    let mut ep = Episode::new(sim, scenario.style, task_dir, scenario.seconds)?;
    let mut first_contact = None;
    let scene = ep.sim.scene.clone();
    let rep = run_walking(&mut ep, |ep, step| {
        let state = &step.state;
        if first_contact.is_none() && step.non_foot_contact {
            if let Some(pair) = step.contacts.non_foot.iter().find(|p| !matches!(p.1, crate::sim::Other::Link(_))) {
                first_contact = Some((state.time, crate::sim::contact::describe_contact(robot, scene.as_deref(), pair)));
            }
        }
        if let Some(n) = &navigator {
            ep.walker.style = n.steer(&scenario.style, &state.base);
        }
        let (_, _, y) = state.base.rotation.euler_angles();
        let d = (y - last_yaw + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
        turned += d;
        last_yaw = y;
        if scenario.turn_until.is_some_and(|limit| turned.abs() >= limit) {
            ep.walker.style.turn_rate = 0.0;
        }
        if let Some((at, impulse)) = push {
            if !pushed && state.time >= at {
                pushed = true;
                // Sideways in the robot's frame.
                let side = state.base.rotation * Vector3::y() * impulse;
                ep.sim.push(Vector3::new(side.x, side.y, 0.0), 0.1)?;
            }
        }
        Ok(())
    })?;
    let v = heading.inverse() * Vector3::new(rep.mean_velocity.x, rep.mean_velocity.y, 0.0);
    let progress = (ep.sim.state().base.translation.vector.xy() - from).dot(&task_dir);
    Ok(Outcome {
        fell: rep.fall.is_some(),
        fell_at: rep.fall.as_ref().map(|_| rep.seconds),
        contact_steps: rep.non_foot_steps,
        velocity: Vector2::new(v.x, v.y),
        turned,
        progress,
        reached_goal: progress >= task.goal_distance,
        first_contact,
    })
}

/// The scenarios for a robot: forward, side-step, sneak, turn, pushes.
/// The forward speed of the open-floor scenario (m/s).
fn open_speed(robot: &Robot) -> f64 {
    if robot.config.name == "g1" { 0.3 } else { 0.4 }
}

/// Head below the shutter edge (0.86 H) with 3 % of H to spare (m of crouch).
fn shutter_crouch(robot: &Robot) -> f64 {
    (1.0 - 0.86 + 0.03) * robot.config.nominal_height
}

/// The style that does `task` in its acceptance scenario: forward walking on open
/// floor, side-stepping in the corridor, crouched walking under the shutter. It is the
/// baseline controller Phi's style in evaluation, where diversity is the policy's.
pub fn task_style_nominal(robot: &Robot, task: &str) -> Result<GaitStyle> {
    let h = robot.config.nominal_height;
    Ok(match task {
        "open" => GaitStyle::forward(robot, open_speed(robot)),
        // Commanded a little above the 0.15 m/s goal: the mean counts the start.
        // Half the usual crouch: crouching swings the thighs forward, towards the cargo.
        "side" => GaitStyle { lateral_speed: 0.17, body_height: 0.015 * h, ..GaitStyle::in_place(robot) },
        "sneak" => GaitStyle { body_height: shutter_crouch(robot), ..GaitStyle::forward(robot, 0.15) },
        other => anyhow::bail!("no nominal style for task '{other}' (open, side, sneak)"),
    })
}

pub fn scenarios(robot: &Robot) -> Vec<Scenario> {
    let speed = open_speed(robot);
    let nominal = |task: &str| task_style_nominal(robot, task).expect("known task");
    let fwd = nominal("open");
    let crouch = shutter_crouch(robot);
    let mut v = vec![
        Scenario { name: format!("forward {speed} m/s around the box, 30 s"), task: "open".into(), style: fwd, seconds: 30.0, push: None, navigate: true, turn_until: None },
        Scenario {
            name: "side-step, command 0.17 m/s, 30 s".into(),
            task: "side".into(),
            style: nominal("side"),
            seconds: 30.0,
            push: None,
            navigate: true,
            turn_until: None,
        },
        Scenario {
            name: format!("sneak 0.15 m/s, crouch {crouch:.2} m, 40 s"),
            task: "sneak".into(),
            style: nominal("sneak"),
            seconds: 40.0,
            push: None,
            navigate: true,
            turn_until: None,
        },
        Scenario {
            name: "turn 360° in place at 0.4 rad/s, 20 s".into(),
            task: "open".into(),
            style: GaitStyle { turn_rate: 0.4, ..GaitStyle::in_place(robot) },
            seconds: 20.0,
            push: None,
            navigate: false,
            turn_until: Some(2.0 * std::f64::consts::PI),
        },
    ];
    for impulse in [5.0, 10.0, 15.0, 20.0, 25.0, 30.0] {
        v.push(Scenario {
            name: format!("push {impulse} N·s sideways at 3 s, walking"),
            task: "open".into(),
            style: fwd,
            seconds: 6.0,
            push: Some((3.0, impulse)),
            navigate: false,
            turn_until: None,
        });
    }
    v
}

/// All seeds of a scenario, in parallel; results in seed order.
pub fn run_scenario(robot: &Arc<Robot>, scenario: &Scenario, seeds: u64, params: SimParams) -> Result<Vec<Outcome>> {
    (0..seeds).into_par_iter().map(|s| run_seed(robot, scenario, s, params)).collect()
}

/// One style of the sweep and how it went.
#[derive(Clone, Debug)]
pub struct SweepOutcome {
    pub style: GaitStyle,
    pub fell_at: Option<f64>,
    /// The walk's mean world-frame velocity, its displacement over its time (vx, vy, vz;
    /// `episode::WalkReport::mean_velocity`, not eval's descriptor).
    pub velocity: Vector3<f64>,
}

/// `n` styles drawn from the robot's `[gait]` ranges, each walked `seconds` on flat
/// floor from a perturbed stance; style i uses seed `seed + i`, so the result does
/// not depend on the thread count.
pub fn run_sweep(robot: &Arc<Robot>, n: u64, seconds: f64, seed: u64, params: SimParams) -> Result<Vec<SweepOutcome>> {
    (0..n)
        .into_par_iter()
        .map(|i| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(i));
            let style = GaitStyle::sample(&robot.config.gait, &mut rng);
            let mut sim = Sim::new(robot.clone(), None, params)?;
            let q: Vec<f64> = robot.table.q_default.iter().map(|q| q + rng.random_range(-0.02..0.02)).collect();
            let yaw = rng.random_range(-0.02..0.02);
            sim.reset(&Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)), &q)?;
            let mut ep = Episode::new(sim, style, Vector2::x(), seconds)?;
            let rep = run_walking(&mut ep, |_, _| Ok(()))?;
            Ok(SweepOutcome { style, fell_at: rep.fall.map(|_| rep.seconds), velocity: rep.mean_velocity })
        })
        .collect()
}
