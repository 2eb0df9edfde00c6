//! The `dldl` command line.

mod bench;
mod check;
mod collect;
mod dataset;
mod eval;
mod lab;
mod record;
mod robot;
mod train;

use anyhow::Result;
use clap::{Parser, Subcommand};

use crate::sim::SimParams;

/// The most threads a `--jobs` or `--threads` starts: more is a typo (40 000 stalled a
/// training run's start for minutes on 2 cores).
pub const MAX_THREADS: usize = 1024;

/// A thread count given as `flag`: 1..=[`MAX_THREADS`].
pub fn check_threads(flag: &str, n: Option<usize>) -> Result<()> {
    if let Some(n) = n.filter(|n| !(1..=MAX_THREADS).contains(n)) {
        let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
        anyhow::bail!("{flag} {n}: must be 1..={MAX_THREADS} (this machine has {cores} cores)");
    }
    Ok(())
}

/// A list flag's values, each once: one named twice ran (and printed, or wrote its
/// file) twice, or went into one table cell twice.
pub fn check_once<T: PartialEq + std::fmt::Display>(flag: &str, values: &[T]) -> Result<()> {
    if let Some(v) = values.iter().enumerate().find_map(|(i, v)| values[..i].contains(v).then_some(v)) {
        anyhow::bail!("{flag} names {v} twice");
    }
    Ok(())
}

#[derive(Parser, Debug)]
#[command(name = "dldl", version, about = "DLDL lab: Unitree humanoids in a simulated warehouse, recorded to Rerun")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
}

impl Cli {
    /// The process's arguments, a negative number being a value wherever one is asked
    /// for (`--lateral -0.1`, not a flag `-0`): no command has a digit for a flag.
    pub fn parse_args() -> Self {
        fn negatives(c: clap::Command) -> clap::Command {
            c.allow_negative_numbers(true).mut_subcommands(negatives)
        }
        let m = negatives(<Self as clap::CommandFactory>::command()).get_matches();
        <Self as clap::FromArgMatches>::from_arg_matches(&m).unwrap_or_else(|e| e.exit())
    }
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run the simulation (standing balance or the walking controller) and write or stream a Rerun recording.
    ///
    /// Ctrl-C ends it after the step under way, with the file closed under its name, or
    /// as NAME.interrupted.rrd when an earlier recording is there (kept); exit status
    /// 130; a second Ctrl-C exits at once. SIGTERM does the same (status 143).
    Record(record::RecordArgs),
    /// Run the walking controller's acceptance scenarios over seeds and print the table.
    CheckController(check::CheckArgs),
    /// Stand a robot for a while and report height drift, tilt and foot slide.
    Stand(record::StandArgs),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Inspect or convert robot models.
    #[command(subcommand)]
    Robot(robot::RobotCommand),
    /// Collect a diverse offline dataset (MCAP) with the baseline controller.
    Collect(collect::CollectArgs),
    /// Train DLDL (Algorithm 1) on an offline dataset: checkpoint, metrics CSV, Rerun curves.
    Train(train::TrainArgs),
    /// Encode each dataset episode to its posterior mean latent (the latent library).
    Encode(train::EncodeArgs),
    /// Score a checkpoint's behaviours: QD archive and score (Eq. 35) of one setting.
    Eval(eval::EvalArgs),
    /// The Table III sweep: QD over x, tasks and c, beside Phi alone, pi alone and AWAC.
    Sweep(eval::SweepArgs),
    /// QD archives: merge shards.
    #[command(subcommand)]
    Archive(eval::ArchiveCommand),
    /// The lab: the Rerun viewer with a control panel for latents and x, the fused
    /// controller running live (the default when no subcommand is given).
    ///
    /// Ctrl-C in the terminal closes the window as its close button does (exit status 130;
    /// SIGTERM too, 143).
    Lab(lab::LabArgs),
    /// Write a checkpoint's acting part (policy in f16, normaliser, latent library):
    /// the small model the lab ships with.
    Export(lab::ExportArgs),
    /// Inspect offline datasets (MCAP).
    #[command(subcommand)]
    Dataset(dataset::DatasetCommand),
}

/// Physics settings shared by every command that simulates.
#[derive(clap::Args, Debug, Clone)]
pub struct PhysicsArgs {
    /// Physics step (s).
    #[arg(long, default_value_t = SimParams::default().dt)]
    pub dt: f64,
    /// Solver substeps per physics step [default: the robot's, `[physics]` in robot.toml]
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Control rate (Hz).
    #[arg(long, default_value_t = SimParams::default().control_hz)]
    pub control_hz: f64,
}

impl Default for PhysicsArgs {
    fn default() -> Self {
        let p = SimParams::default();
        Self { dt: p.dt, iterations: p.iterations, control_hz: p.control_hz }
    }
}

impl PhysicsArgs {
    pub fn params(&self) -> SimParams {
        SimParams { dt: self.dt, iterations: self.iterations, control_hz: self.control_hz }
    }
}

pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Some(Command::Record(a)) => record::record(a),
        Some(Command::Stand(a)) => record::stand(a),
        Some(Command::CheckController(a)) => check::run(a),
        Some(Command::Bench(b)) => bench::run(b),
        Some(Command::Robot(r)) => robot::run(r),
        Some(Command::Collect(a)) => collect::run(a),
        Some(Command::Dataset(d)) => dataset::run(d),
        Some(Command::Train(a)) => train::train(a),
        Some(Command::Encode(a)) => train::encode_cmd(a),
        Some(Command::Eval(a)) => eval::eval(a),
        Some(Command::Sweep(a)) => eval::sweep(a),
        Some(Command::Archive(c)) => eval::archive(c),
        Some(Command::Lab(a)) => lab::lab(a),
        Some(Command::Export(a)) => lab::export(a),
        None => lab::default_run(),
    }
}
