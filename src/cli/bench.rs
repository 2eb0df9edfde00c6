//! `dldl bench sim`: physics steps per second, robots standing under the balance loop.

use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;

use crate::control::StandController;
use crate::robot::Robot;
use crate::sim::{Sim, SimParams};

#[derive(clap::Subcommand, Debug)]
pub enum BenchCommand {
    /// Physics steps/s for each robot standing, one thread.
    Sim(SimBenchArgs),
}

#[derive(clap::Args, Debug)]
pub struct SimBenchArgs {
    /// Robots to time.
    #[arg(long, value_delimiter = ',', default_value = "g1,h1_2")]
    pub robots: Vec<String>,
    /// Physics steps (s) to time.
    #[arg(long, value_delimiter = ',', default_value = "0.002,0.005")]
    pub dt: Vec<f64>,
    /// Solver substeps per physics step.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    pub iterations: Vec<usize>,
    /// Simulated seconds per configuration.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
}

pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Sim(a) => sim(a),
    }
}

fn sim(a: SimBenchArgs) -> Result<()> {
    println!("robot  dof  dt_ms  iters  physics_steps_per_s  controller_us_per_call  realtime_x  height_drift_mm  foot_slide_mm");
    for name in &a.robots {
        let robot = Arc::new(Robot::by_name(name)?);
        for &dt in &a.dt {
            for &iterations in &a.iterations {
                let params = SimParams { dt, iterations, ..SimParams::default() };
                let mut sim = Sim::new(robot.clone(), None, params)?;
                let ctrl = StandController::new(robot.clone());
                let control_steps = (a.seconds * params.control_hz).round() as usize;
                let (mut physics_s, mut ctrl_s) = (0.0, 0.0);
                let z0 = sim.state().base.translation.z;
                let mut drift: f64 = 0.0;
                let foot0 = sim.state().link_poses[robot.feet[0]].translation.vector;
                for _ in 0..control_steps {
                    let t = Instant::now();
                    let state = sim.state();
                    let (targets, _) = ctrl.act(&state);
                    sim.set_targets(&targets)?;
                    ctrl_s += t.elapsed().as_secs_f64();
                    let t = Instant::now();
                    sim.step_control();
                    physics_s += t.elapsed().as_secs_f64();
                    drift = drift.max((sim.state().base.translation.z - z0).abs());
                }
                let slide = (sim.state().link_poses[robot.feet[0]].translation.vector - foot0).xy().norm();
                let steps = control_steps * params.substeps();
                println!(
                    "{:<6} {:>4} {:>6} {:>6} {:>20.0} {:>23.1} {:>11.1} {:>16.2} {:>14.2}",
                    name,
                    robot.model.joints.len(),
                    dt * 1e3,
                    iterations,
                    steps as f64 / physics_s,
                    ctrl_s / control_steps as f64 * 1e6,
                    a.seconds / (physics_s + ctrl_s),
                    drift * 1e3,
                    slide * 1e3
                );
            }
        }
    }
    Ok(())
}
