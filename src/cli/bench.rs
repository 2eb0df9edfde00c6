//! `dldl bench sim`: physics steps per second, robots standing under the balance loop.

use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;

use crate::control::stand::run_standing;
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
    crate::control::stand::check_duration(a.seconds)?;
    println!("robot  dof  dt_ms  iters  steps_per_s  controller_us  realtime_x  height_drift_mm  foot_slide_mm  result");
    for name in &a.robots {
        let robot = Arc::new(Robot::by_name(name)?);
        for &dt in &a.dt {
            for &iterations in &a.iterations {
                let params = SimParams { dt, iterations, ..SimParams::default() };
                let mut sim = Sim::new(robot.clone(), None, params)?;
                let ctrl = StandController::new(robot.clone());
                // The standing loop as `dldl stand` runs it; the controller's share is timed apart.
                let t = Instant::now();
                let rep = run_standing(&mut sim, &ctrl, a.seconds, |_, _, _, _| Ok(()))?;
                let total = t.elapsed().as_secs_f64();
                let state = sim.state();
                let reps = 200;
                let t = Instant::now();
                for _ in 0..reps {
                    std::hint::black_box(ctrl.act(&state));
                }
                let ctrl_s = t.elapsed().as_secs_f64() / reps as f64;
                let control_steps = (rep.seconds * params.control_hz).round();
                let physics_s = (total - ctrl_s * control_steps).max(1e-9);
                let steps = control_steps * params.substeps() as f64;
                println!(
                    "{:<6} {:>4} {:>6} {:>6} {:>12.0} {:>14.1} {:>11.1} {:>16.2} {:>14.2}  {}",
                    name,
                    robot.model.joints.len(),
                    dt * 1e3,
                    iterations,
                    steps / physics_s,
                    ctrl_s * 1e6,
                    rep.seconds / total,
                    rep.height_drift * 1e3,
                    rep.foot_slide * 1e3,
                    if rep.fall.is_some() { "FELL" } else { "standing" }
                );
            }
        }
    }
    Ok(())
}
