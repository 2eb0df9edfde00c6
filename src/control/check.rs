//! The acceptance scenarios of the baseline controller (issue 3), each run over
//! seeds with small random initial perturbations; `dldl check-controller` prints them.

use std::sync::Arc;

use anyhow::Result;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::walk::{run_walking, GaitStyle, Walker};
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
}

/// Runs `scenario` for `robot` from its task start with seed-dependent perturbations
/// (joints ±0.02 rad, position ±1 cm, yaw ±0.02 rad).
pub fn run_seed(robot: &Arc<Robot>, scenario: &Scenario, seed: u64, params: SimParams) -> Result<Outcome> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut sim = Sim::at_task(robot.clone(), &crate::sim::scene::default_scene_path(), &scenario.task, true, params)?;
    let start = sim.scene.as_ref().expect("at_task loads a scene").task(&scenario.task)?.start;
    let (_, _, yaw0) = start.rotation.euler_angles();
    let yaw = yaw0 + rng.random_range(-0.02..0.02);
    let t = start.translation.vector + Vector3::new(rng.random_range(-0.01..0.01), rng.random_range(-0.01..0.01), 0.0);
    let q: Vec<f64> = robot.table.q_default.iter().map(|q| q + rng.random_range(-0.02..0.02)).collect();
    sim.reset(&Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)), &q)?;
    let mut walker = Walker::new(robot.clone(), &sim.state(), scenario.style, 1.0 / params.control_hz)?;
    let (mut last_yaw, mut turned) = (yaw, 0.0);
    let push = scenario.push;
    let mut pushed = false;
    let heading = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw0);
    let navigator = scenario.navigate.then(|| {
        let scene = sim.scene.clone().expect("at_task loads a scene");
        let poses = robot.model.forward_kinematics(&Isometry3::identity(), &robot.table.q_default);
        let (lo, hi) = robot.model.collision_bounds(&poses);
        crate::control::navigate::Navigator::new(&scene, scene.task(&scenario.task).expect("task exists"), (hi.y - lo.y) / 2.0)
    });
    let rep = run_walking(&mut sim, &mut walker, scenario.seconds, |sim, walker, _, state, _, _| {
        if let Some(n) = &navigator {
            walker.style.lateral_speed = scenario.style.lateral_speed + n.lateral_speed(state.base.translation.vector.xy());
        }
        let (_, _, y) = state.base.rotation.euler_angles();
        let d = (y - last_yaw + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
        turned += d;
        last_yaw = y;
        if let Some((at, impulse)) = push {
            if !pushed && state.time >= at {
                pushed = true;
                // Sideways in the robot's frame.
                let side = state.base.rotation * Vector3::y() * impulse;
                sim.push(Vector3::new(side.x, side.y, 0.0), 0.1)?;
            }
        }
        Ok(())
    })?;
    let v = heading.inverse() * Vector3::new(rep.mean_velocity.x, rep.mean_velocity.y, 0.0);
    Ok(Outcome { fell: rep.fall.is_some(), fell_at: rep.fall.as_ref().map(|_| rep.seconds), contact_steps: rep.non_foot_steps, velocity: Vector2::new(v.x, v.y), turned })
}

/// The scenarios for a robot: forward, side-step, sneak, turn, pushes.
pub fn scenarios(robot: &Robot) -> Vec<Scenario> {
    let h = robot.config.nominal_height;
    let speed = if robot.config.name == "g1" { 0.3 } else { 0.4 };
    let fwd = GaitStyle::forward(robot, speed);
    // Head below the shutter edge (0.86 H) with 3 % of H to spare.
    let crouch = (1.0 - 0.86 + 0.03) * h;
    let mut v = vec![
        Scenario { name: format!("forward {speed} m/s around the box, 30 s"), task: "open".into(), style: fwd, seconds: 30.0, push: None, navigate: true },
        Scenario {
            name: "side-step 0.15 m/s, 20 s".into(),
            task: "side".into(),
            style: GaitStyle { lateral_speed: 0.15, ..GaitStyle::in_place(robot) },
            seconds: 20.0,
            push: None,
            navigate: false,
        },
        Scenario {
            name: format!("sneak 0.15 m/s, crouch {crouch:.2} m, 20 s"),
            task: "sneak".into(),
            style: GaitStyle { body_height: crouch, ..GaitStyle::forward(robot, 0.15) },
            seconds: 20.0,
            push: None,
            navigate: false,
        },
        Scenario {
            name: "turn in place 0.5 rad/s, 13 s".into(),
            task: "open".into(),
            style: GaitStyle { turn_rate: 0.5, ..GaitStyle::in_place(robot) },
            seconds: 13.0,
            push: None,
            navigate: false,
        },
    ];
    for impulse in [5.0, 10.0, 15.0, 20.0, 30.0] {
        v.push(Scenario {
            name: format!("push {impulse} N·s sideways at 3 s, walking"),
            task: "open".into(),
            style: fwd,
            seconds: 6.0,
            push: Some((3.0, impulse)),
            navigate: false,
        });
    }
    v
}

/// All seeds of a scenario, in parallel; results in seed order.
pub fn run_scenario(robot: &Arc<Robot>, scenario: &Scenario, seeds: u64, params: SimParams) -> Result<Vec<Outcome>> {
    (0..seeds).into_par_iter().map(|s| run_seed(robot, scenario, s, params)).collect()
}
