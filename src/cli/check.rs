//! `dldl check-controller`: the walking controller's acceptance scenarios as a table.

use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;

use super::PhysicsArgs;
use crate::control::check::{run_scenario, scenarios};
use crate::robot::Robot;

#[derive(clap::Args, Debug)]
pub struct CheckArgs {
    /// Robots to check.
    #[arg(long, value_delimiter = ',', default_value = "g1,h1_2")]
    pub robots: Vec<String>,
    /// Seeds (random initial perturbations) per scenario.
    #[arg(long, default_value_t = 20)]
    pub seeds: u64,
    /// Only scenarios whose name contains this.
    #[arg(long)]
    pub only: Option<String>,
    #[command(flatten)]
    pub physics: PhysicsArgs,
}

pub fn run(a: CheckArgs) -> Result<()> {
    if a.seeds == 0 {
        anyhow::bail!("--seeds must be at least 1");
    }
    println!(
        "{:<6} {:<44} {:>9} {:>13} {:>22} {:>9} {:>12} {:>7}",
        "robot", "scenario", "survived", "contact-free", "mean v fwd/left (m/s)", "turned", "first fall s", "wall s"
    );
    for name in &a.robots {
        let robot = Arc::new(Robot::by_name(name)?.for_walking());
        for sc in scenarios(&robot).iter().filter(|s| a.only.as_ref().is_none_or(|o| s.name.contains(o.as_str()))) {
            let t = Instant::now();
            let out = run_scenario(&robot, sc, a.seeds, a.physics.params())?;
            let n = out.len() as f64;
            let survived = out.iter().filter(|o| !o.fell).count();
            let clean = out.iter().filter(|o| !o.fell && o.contact_steps == 0).count();
            let (vf, vl) = out.iter().fold((0.0, 0.0), |(f, l), o| (f + o.velocity.x / n, l + o.velocity.y / n));
            let turned = out.iter().map(|o| o.turned).sum::<f64>() / n;
            let first_fall = out.iter().filter_map(|o| o.fell_at).fold(f64::INFINITY, f64::min);
            let first_fall = if first_fall.is_finite() { format!("{first_fall:.1}") } else { "-".into() };
            println!(
                "{:<6} {:<44} {:>6}/{:<2} {:>10}/{:<2} {:>10.3} / {:<9.3} {:>8.2} {:>12} {:>7.1}",
                name,
                sc.name,
                survived,
                out.len(),
                clean,
                out.len(),
                vf,
                vl,
                turned,
                first_fall,
                t.elapsed().as_secs_f64()
            );
        }
    }
    Ok(())
}
