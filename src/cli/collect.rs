//! `dldl collect`: a diverse offline dataset from the baseline controller.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};

use super::PhysicsArgs;
use crate::data::collect::{collect, CollectConfig};
use crate::robot::Robot;

#[derive(clap::Args, Debug)]
pub struct CollectArgs {
    /// Robot: g1 or h1_2.
    #[arg(long, default_value = "g1")]
    pub robot: String,
    /// Task (zone): open, side or sneak.
    #[arg(long, default_value = "open")]
    pub task: String,
    /// Episodes to run (each with its own drawn style and seed).
    #[arg(long, default_value_t = 200)]
    pub episodes: u32,
    /// Output MCAP (default datasets/<robot>-<task>.mcap).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Episode i uses seed + i: the same seed gives the same episodes, record for record,
    /// whatever --jobs (the order of the file's closing summary records can differ).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Episode length (s).
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Std of the Gaussian noise on Phi's action (action units; 0.1 = 0.025 rad).
    /// Default: the task's, 0.3 for open and 0.15 for side and sneak; at most 2.
    #[arg(long)]
    pub action_noise: Option<f64>,
    /// Chance of switching to a second style mid-episode.
    #[arg(long, default_value_t = 0.5)]
    pub switch_probability: f64,
    /// Scene file.
    #[arg(long, default_value_os_t = crate::sim::scene::default_scene_path())]
    pub scene: PathBuf,
    /// Write over a dataset already at --out (without it, one there is refused).
    #[arg(long)]
    pub replace: bool,
    #[command(flatten)]
    pub physics: PhysicsArgs,
}

pub fn run(a: CollectArgs) -> Result<()> {
    let robot = Arc::new(Robot::by_name(&a.robot)?.for_walking());
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from(format!("datasets/{}-{}.mcap", a.robot, a.task)));
    crate::fsutil::check_output("--out", &out, "mcap", &[&a.scene])?;
    let _hold = crate::data::store::hold_replaceable(&out, a.replace)?;
    let cfg = CollectConfig {
        task: a.task.clone(),
        scene: a.scene.clone(),
        episodes: a.episodes,
        seconds: a.seconds,
        seed: a.seed,
        action_noise: a.action_noise.unwrap_or_else(|| crate::data::collect::default_action_noise(&a.task)),
        switch_probability: a.switch_probability,
        params: a.physics.params(),
    };
    cfg.validate()?;
    super::check_threads("--jobs", a.jobs)?;
    crate::interrupt::watch()?;
    // No more threads than episodes: the rest would only wait.
    // Without --jobs, rayon's own count (RAYON_NUM_THREADS, else the cores).
    let jobs = a.jobs.unwrap_or_else(rayon::current_num_threads);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(jobs.min(a.episodes.max(1) as usize)).build().context("cannot start the worker threads")?;
    let bar = crate::progress::bar(a.episodes as u64, "{bar:40} {pos}/{len} episodes  {elapsed} (eta {eta})");
    let t = Instant::now();
    pool.install(|| collect(&robot, &cfg, &out, |done| bar.set_position(done as u64)))?;
    bar.finish_and_clear();
    let secs = t.elapsed().as_secs_f64();
    let d = crate::data::read(&out, false)?;
    let survived = d.episodes.iter().filter(|e| e.ran_its_length()).count();
    let bytes = std::fs::metadata(&out)?.len();
    println!(
        "wrote {}: {} ({} survived the {} s, action noise {}), {} transitions in {:.1} s on {} thread(s): {:.0} transitions/s, {:.0} bytes/transition",
        out.display(),
        crate::progress::counted(d.episodes.len() as u64, "episode"),
        survived,
        a.seconds,
        cfg.action_noise,
        d.len(),
        secs,
        pool.current_num_threads(),
        d.len() as f64 / secs,
        bytes as f64 / d.len().max(1) as f64
    );
    Ok(())
}
