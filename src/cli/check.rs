//! `dldl check-controller`: the walking controller's acceptance scenarios as a table.

use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;

use super::PhysicsArgs;
use crate::control::check::{run_scenario, run_sweep, scenarios};
use crate::control::walk::GaitStyle;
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
    /// Under each scenario, list each seed's first non-foot contact.
    #[arg(long)]
    pub contacts: bool,
    /// Instead of the scenarios: walk this many styles drawn from each robot's
    /// documented `[gait]` ranges on flat floor; print survival and velocity spread.
    #[arg(long, value_name = "STYLES")]
    pub sweep: Option<u64>,
    /// Seconds per style in the sweep [default: 20].
    #[arg(long)]
    pub sweep_seconds: Option<f64>,
    /// First seed of the sweep (style i uses seed + i) [default: 0].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Write every sweep style and its outcome to this CSV (one file per robot:
    /// `<stem>-<robot>.csv`).
    #[arg(long, value_name = "CSV")]
    pub sweep_out: Option<std::path::PathBuf>,
    #[command(flatten)]
    pub physics: PhysicsArgs,
}

/// The most seeds per scenario, and styles per robot in a sweep (each a walk of its
/// seconds; more is a typo, run with nothing written until its end).
const MAX_RUNS: u64 = 100_000;

pub fn run(a: CheckArgs) -> Result<()> {
    if !(1..=MAX_RUNS).contains(&a.seeds) {
        anyhow::bail!("--seeds {}: must be 1..={MAX_RUNS}", a.seeds);
    }
    super::check_once("--robots", &a.robots)?;
    // Each kind's flags with it, not ignored without a word.
    if a.sweep.is_none() && (a.sweep_out.is_some() || a.sweep_seconds.is_some() || a.seed.is_some()) {
        anyhow::bail!("--sweep-out, --sweep-seconds and --seed set the sweep's styles: give --sweep STYLES too");
    }
    if a.sweep.is_some() && (a.only.is_some() || a.contacts) {
        anyhow::bail!("--only and --contacts choose and list the scenarios, which --sweep does not run");
    }
    // Every robot found before the first is run.
    let robots: Vec<(&String, Arc<Robot>)> = a.robots.iter().map(|n| Ok((n, Arc::new(Robot::by_name(n)?.for_walking())))).collect::<Result<_>>()?;
    if let Some(n) = a.sweep {
        return sweep(&a, &robots, n);
    }
    let picked = |robot: &Robot| scenarios(robot).into_iter().filter(|s| a.only.as_ref().is_none_or(|o| s.name.contains(o.as_str()))).collect::<Vec<_>>();
    // Names differ between robots (their speeds): --only must match some robot's.
    if robots.iter().all(|(_, r)| picked(r).is_empty()) {
        let names: Vec<String> = robots.iter().flat_map(|(n, r)| scenarios(r).into_iter().map(move |s| format!("{n}: {}", s.name))).collect();
        anyhow::bail!("--only {:?}: no scenario's name contains it (they are: {})", a.only.as_deref().unwrap_or(""), names.join("; "));
    }
    println!(
        "{:<6} {:<44} {:>9} {:>13} {:>6} {:>22} {:>15} {:>12} {:>7}",
        "robot", "scenario", "survived", "contact-free", "goal", "mean v fwd/left (m/s)", "turned mean/min", "first fall s", "wall s"
    );
    for (name, robot) in &robots {
        for sc in &picked(robot) {
            let t = Instant::now();
            let out = run_scenario(robot, sc, a.seeds, a.physics.params())?;
            let n = out.len() as f64;
            let survived = out.iter().filter(|o| !o.fell).count();
            let clean = out.iter().filter(|o| !o.fell && o.contact_steps == 0).count();
            let (vf, vl) = out.iter().fold((0.0, 0.0), |(f, l), o| (f + o.velocity.x / n, l + o.velocity.y / n));
            let turned = out.iter().map(|o| o.turned).sum::<f64>() / n;
            let min_turned = out.iter().map(|o| o.turned.abs()).fold(f64::INFINITY, f64::min);
            let first_fall = out.iter().filter_map(|o| o.fell_at).fold(f64::INFINITY, f64::min);
            let first_fall = if first_fall.is_finite() { format!("{first_fall:.1}") } else { "-".into() };
            println!(
                "{:<6} {:<44} {:>6}/{:<2} {:>10}/{:<2} {:>3}/{:<2} {:>10.3} / {:<9.3} {:>7.2} / {:<5.2} {:>12} {:>7.1}",
                name,
                sc.name,
                survived,
                out.len(),
                clean,
                out.len(),
                out.iter().filter(|o| !o.fell && o.reached_goal).count(),
                out.len(),
                vf,
                vl,
                turned,
                min_turned,
                first_fall,
                t.elapsed().as_secs_f64()
            );
            if a.contacts {
                for (seed, o) in out.iter().enumerate() {
                    if let Some((at, what)) = &o.first_contact {
                        println!("         seed {seed}: t = {at:.2} s {what}");
                    }
                }
            }
        }
    }
    Ok(())
}

fn sweep(a: &CheckArgs, robots: &[(&String, Arc<Robot>)], n: u64) -> Result<()> {
    let (seconds, seed) = (a.sweep_seconds.unwrap_or(20.0), a.seed.unwrap_or(0));
    if !(1..=MAX_RUNS).contains(&n) {
        anyhow::bail!("--sweep {n}: must be 1..={MAX_RUNS} styles");
    }
    a.physics.params().validate()?;
    crate::control::episode::control_steps_for("--sweep-seconds", seconds, a.physics.params().control_hz)?;
    // The folder is made (and a bad path found) before the sweep runs, not after.
    if let Some(path) = &a.sweep_out {
        // F.csv names the files F-<robot>.csv: a folder (`out/`) or another extension
        // (`d.mcap` -> `d-g1.csv`) would be written as something it does not say.
        crate::fsutil::check_output("--sweep-out", path, "csv", &[])?;
        // Written only over a sweep's own CSV: a file of that name holding anything else
        // was replaced without a word.
        for name in &a.robots {
            let file = sweep_csv(path, name);
            // (An empty one holds nothing to lose.)
            let ours = std::fs::read_to_string(&file).map(|t| t.is_empty() || t.starts_with(&sweep_header()));
            if file.exists() && !matches!(ours, Ok(true)) {
                anyhow::bail!("{} exists and is not a controller sweep's CSV (its header is not `{}`): give another --sweep-out", file.display(), sweep_header().trim_end());
            }
        }
        crate::fsutil::create_parent(path)?;
    }
    for (name, robot) in robots {
        let t = Instant::now();
        let out = run_sweep(robot, n, seconds, seed, a.physics.params())?;
        let alive: Vec<_> = out.iter().filter(|o| o.fell_at.is_none()).collect();
        println!(
            "{name}: {} styles x {} s from {}'s [gait] ranges: survived {}/{} ({:.1} %), wall {:.0} s",
            n,
            seconds,
            robot.config.path.display(),
            alive.len(),
            out.len(),
            100.0 * alive.len() as f64 / out.len() as f64,
            t.elapsed().as_secs_f64()
        );
        println!("  average velocity over alive steps, all styles (m/s):");
        println!("  {:>4} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}", "", "min", "p5", "median", "p95", "max", "std");
        for (k, axis) in ["vx", "vy", "vz"].iter().enumerate() {
            let mut v: Vec<f64> = out.iter().map(|o| o.velocity[k]).collect();
            v.sort_by(f64::total_cmp);
            let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let std = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
            println!("  {axis:>4} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>8.3}", v[0], q(0.05), q(0.5), q(0.95), v[v.len() - 1], std);
        }
        // The QD view of the same spread: cells of a 10^3 grid over [-0.5, 0.5]^3 reached by a survivor.
        let mut archive = crate::eval::archive::Archive::velocity(10);
        for o in &alive {
            archive.add(&[o.velocity.x, o.velocity.y, o.velocity.z], 1.0)?;
        }
        println!("  survivors fill {} cells of the c = 10 velocity grid", archive.filled());
        println!("  survival where each parameter is in the lower / upper third of its range:");
        for (k, (pname, [lo, hi])) in robot.config.gait.named().iter().enumerate() {
            let third = (hi - lo) / 3.0;
            let rate = |f: &dyn Fn(f64) -> bool| {
                let sel: Vec<_> = out.iter().filter(|o| f(o.style.to_array()[k])).collect();
                let s = sel.iter().filter(|o| o.fell_at.is_none()).count();
                if sel.is_empty() { "-".to_string() } else { format!("{s}/{}", sel.len()) }
            };
            println!("    {pname:<15} [{lo:>6.3}, {hi:>6.3}]  {:>8} / {:<8}", rate(&|v| v < lo + third), rate(&|v| v > hi - third));
        }
        if let Some(path) = &a.sweep_out {
            let file = sweep_csv(path, name);
            let mut text = sweep_header();
            for (i, o) in out.iter().enumerate() {
                let style: Vec<String> = o.style.to_array().iter().map(|v| format!("{v:.5}")).collect();
                let fell = o.fell_at.map(|t| format!("{t:.2}")).unwrap_or_default();
                text += &format!("{},{},{fell},{:.5},{:.5},{:.5}\n", seed.wrapping_add(i as u64), style.join(","), o.velocity.x, o.velocity.y, o.velocity.z);
            }
            crate::fsutil::write_atomic(&file, &text)?;
            println!("  wrote {}", file.display());
        }
    }
    Ok(())
}

/// `--sweep-out F.csv`'s file for robot `name`: `F-<name>.csv`.
fn sweep_csv(path: &std::path::Path, name: &str) -> std::path::PathBuf {
    std::path::PathBuf::from(format!("{}-{name}.csv", path.with_extension("").display()))
}

/// The sweep CSV's first line.
fn sweep_header() -> String {
    format!("seed,{},fell_at,vx,vy,vz\n", GaitStyle::names().join(","))
}
