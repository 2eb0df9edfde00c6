//! `dldl eval` (one setting), `dldl sweep` (Table III) and `dldl archive merge` (shards).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};

use super::PhysicsArgs;
use crate::eval::evaluate::Shard;
use crate::eval::sweep::{self, SweepConfig, SweepResult};
use crate::viz::eval::EvalLog;

/// What the evaluation and the sweep share.
#[derive(clap::Args, Debug, Clone)]
pub struct EvalCommon {
    /// Evaluations (episodes, one latent each) per setting.
    #[arg(long, default_value_t = 30)]
    pub evals: usize,
    /// Archive resolutions c (cells per velocity dimension).
    #[arg(long, value_delimiter = ',', default_value = "10,25,50")]
    pub c: Vec<usize>,
    /// Control steps per episode (2000 at 50 Hz is 40 s).
    #[arg(long, default_value_t = 2000)]
    pub steps: u64,
    /// Latents: random (z ~ U(-1,1)^d) or library (the checkpoint's NAME.latents.json from `dldl encode`).
    #[arg(long, value_enum, default_value_t = LatentArg::Random)]
    pub latents: LatentArg,
    /// Execute a sample of the fused Gaussian instead of its mean.
    #[arg(long)]
    pub stochastic: bool,
    /// Evaluation i uses seed S + i (start perturbation, latent, action noise).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Parallel episodes (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Run only evaluations i with i % n == k: `--shard k/n`; merge with `dldl archive merge`.
    #[arg(long, default_value = "0/1")]
    pub shard: String,
    /// Scene file.
    #[arg(long, default_value_os_t = crate::sim::scene::default_scene_path())]
    pub scene: PathBuf,
    #[command(flatten)]
    pub physics: PhysicsArgs,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq)]
pub enum LatentArg {
    Random,
    Library,
}

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// DLDL checkpoint (NAME.safetensors).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Task: open, side or sneak (default: the checkpoint's).
    #[arg(long)]
    pub task: Option<String>,
    /// Baseline covariance exponent x: Sigma_Phi = exp(x) I (default -2.4; only with --mode fused).
    #[arg(long, allow_hyphen_values = true)]
    pub x: Option<f64>,
    /// fused (PoE at x), baseline (Phi alone) or policy (pi alone).
    #[arg(long, value_enum, default_value_t = ModeArg::Fused)]
    pub mode: ModeArg,
    #[command(flatten)]
    pub common: EvalCommon,
    /// Output name: writes NAME.json (results, mergeable), NAME.csv, NAME.txt (the printed table) and NAME.rrd (heat maps, profiles).
    /// Default: evals/<checkpoint>-<task>-<mode>, the mode x<X>, phi or pi (evals/g1-sneak-sneak-x-2.4),
    /// then -library, -stochastic and -seed<S> when given (not 0), and -shard<k>of<n> for a shard.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq)]
pub enum ModeArg {
    Fused,
    Baseline,
    Policy,
}

#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// Robot: g1 or h1_2 (fills {robot} in --checkpoints and --awac).
    #[arg(long, default_value = "g1")]
    pub robot: String,
    /// One path template for every task's DLDL checkpoint (not a list): {robot} and {task}
    /// are replaced by the robot and each task's name.
    #[arg(long, default_value = "checkpoints/{robot}-{task}.safetensors")]
    pub checkpoints: String,
    /// Latent-free AWAC checkpoint per task ({robot}, {task} replaced); "none" leaves the AWAC rows out.
    #[arg(long, default_value = "checkpoints/{robot}-{task}-awac.safetensors")]
    pub awac: String,
    /// Tasks (columns).
    #[arg(long, value_delimiter = ',', default_value = "open,side,sneak")]
    pub tasks: Vec<String>,
    /// Baseline covariance exponents x (rows).
    #[arg(long, value_delimiter = ',', default_value = "-1.2,-2.4,-3.6,-4.8", allow_hyphen_values = true)]
    pub x: Vec<f64>,
    /// Leave out the Phi-alone and pi-alone comparison rows.
    #[arg(long)]
    pub no_comparisons: bool,
    #[command(flatten)]
    pub common: EvalCommon,
    /// Output name: writes NAME.json, NAME.csv, NAME.txt (the table) and NAME.rrd.
    /// Default: sweeps/table3 (G1), sweeps/table3-h1_2 (H1-2), then -library, -stochastic
    /// and -seed<S> when given (not 0), and -shard<k>of<n> for a shard.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(clap::Subcommand, Debug)]
pub enum ArchiveCommand {
    /// Merge the results of shards (`--shard k/n`) of one eval or sweep: cell-wise max of the archives.
    Merge {
        /// Result files (NAME.json from `dldl eval` or `dldl sweep`).
        #[arg(required = true, num_args = 2..)]
        inputs: Vec<PathBuf>,
        /// Output name (NAME.json, NAME.csv, NAME.txt).
        #[arg(long)]
        out: PathBuf,
    },
}

/// Workers for `--jobs` (default: rayon's count), at most one per episode: `--jobs
/// 100000` would start as many threads for nothing.
fn pool(jobs: Option<usize>, episodes: usize) -> Result<rayon::ThreadPool> {
    super::check_threads("--jobs", jobs)?;
    let threads = jobs.unwrap_or_else(rayon::current_num_threads).min(episodes.max(1));
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().context("cannot start the worker threads")
}

fn progress_bar(total: usize, what: &str) -> indicatif::ProgressBar {
    let bar = crate::progress::bar(total as u64, "{bar:30} {pos}/{len} episodes {per_sec} eta {eta}  {msg}");
    bar.set_message(what.to_string());
    bar
}

/// The most cells per velocity dimension `--c` takes; and the cells of all its values
/// together, per setting, are at most `MAX_C`^3 (2.1 M, 34 MB of archive): c = 256 held
/// 0.4 GB and wrote 84 MB of JSON for each setting, 16 values near it 5 GB.
pub const MAX_C: usize = 128;

fn config(common: &EvalCommon, tasks: Vec<String>, xs: Vec<f64>) -> Result<SweepConfig> {
    if let Some(c) = common.c.iter().find(|&&c| !(1..=MAX_C).contains(&c)) {
        bail!("--c {c}: each must be 1..={MAX_C} (cells per velocity dimension)");
    }
    super::check_once("--c", &common.c)?;
    let cells: usize = common.c.iter().map(|c| c.pow(3)).sum();
    ensure!(cells <= MAX_C.pow(3), "--c {}: {cells} cells per setting, more than {} (c = {MAX_C} alone; each setting keeps an archive per c, and writes each in its results)", common.c.iter().map(usize::to_string).collect::<Vec<_>>().join(","), MAX_C.pow(3));
    ensure!(common.steps >= 1, "--steps must be at least 1");
    // The evaluations are listed before any runs: 1e11 of them hung in the listing.
    ensure!((1..=MAX_EVALS).contains(&common.evals), "--evals must be 1..={MAX_EVALS} (got {})", common.evals);
    ensure!(tasks.iter().all(|t| !t.trim().is_empty()), "--tasks has an empty name: {:?}", tasks.join(","));
    super::check_once("--tasks", &tasks)?;
    super::check_once("--x", &xs)?;
    let params = common.physics.params();
    params.validate()?;
    crate::control::stand::check_duration(common.steps as f64 / params.control_hz).context("--steps")?;
    Ok(SweepConfig {
        tasks,
        xs,
        cells: common.c.clone(),
        evals: common.evals,
        steps: common.steps,
        seed: common.seed,
        checkpoints: BTreeMap::new(),
        awac: BTreeMap::new(),
        baseline: false,
        policy_only: false,
        library: common.latents == LatentArg::Library,
        stochastic: common.stochastic,
        scene: common.scene.clone(),
        params,
        robot: None,
    })
}

/// Removes `NAME.rrd`, an earlier run's recording beside results just written (`what`)
/// that would pass for theirs; whether there was one.
fn remove_earlier_rrd(out: &Path, what: &str) -> Result<bool> {
    let rrd = crate::fsutil::with_suffix(out, ".rrd");
    if !rrd.exists() {
        return Ok(false);
    }
    std::fs::remove_file(&rrd).with_context(|| format!("cannot remove {}, an earlier run's recording beside {what}", rrd.display()))?;
    Ok(true)
}

/// Runs `cfg` with a progress bar, then writes NAME.json, NAME.csv, NAME.txt, NAME.rrd.
fn run_and_write(cfg: &SweepConfig, common: &EvalCommon, out: &Path, title: &str) -> Result<SweepResult> {
    // Before the episodes, not after: NAME.rrd could not be written.
    crate::viz::check_logging_on()?;
    let inputs = inputs_of(cfg);
    check_out_name(out, &inputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(), "NAME.json, .csv, .txt and .rrd")?;
    // Held until every file is written: two runs given one name left one's results
    // beside the other's recording.
    let _lock = crate::fsutil::OutputLock::take(out, crate::fsutil::NAME_LOCK_HOLDERS)?;
    // Watched from here: a Ctrl-C while the models load killed the run with no word;
    // now no evaluation starts after it, and nothing is written.
    crate::interrupt::watch()?;
    let replacing = crate::fsutil::with_suffix(out, ".json").exists();
    let shard = Shard::parse(&common.shard)?;
    let settings = cfg.tasks.len() * (cfg.xs.len() * (1 + usize::from(!cfg.awac.is_empty())) + usize::from(cfg.baseline) + usize::from(cfg.policy_only));
    let per_setting = (0..cfg.evals).filter(|&i| shard.contains(i)).count();
    // Written all the same (a script running shards 0..n of any --evals merges them
    // all), but said: its files hold no episode.
    if per_setting == 0 {
        log::warn!("--shard {} takes no evaluation of --evals {} (it runs those i with i % {} == {}): its files will hold no episode", common.shard, cfg.evals, shard.count, shard.part);
    }
    // Every missing model named before the progress bar shows.
    sweep::check_models_there(cfg)?;
    // And every file read and checked (a stale library, a model of another robot).
    let prepared = sweep::prepare(cfg)?;
    let bar = progress_bar(settings * per_setting, title);
    let start = std::time::Instant::now();
    let pool = pool(common.jobs, settings * per_setting)?;
    let result = pool.install(|| prepared.run(shard, &|| bar.inc(1)))?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    let table = result.table();
    print!("{table}");
    write_outputs(&result, out, &table)?;
    let rrd = crate::fsutil::with_suffix(out, ".rrd");
    // The .json, .csv and .txt are this run's now: an earlier run's .rrd beside them
    // would pass for theirs if this one's is not made (a kill, a full disk).
    remove_earlier_rrd(out, "this run's results")?;
    if let Some(first) = result.entries.first() {
        let log = || -> Result<()> {
            let log = EvalLog::create(&rrd, title, (&first.task, &first.row.slug()), &cfg.cells)?;
            for e in &result.entries {
                log.log(&e.task, &e.row.slug(), &e.report, cfg.steps)?;
            }
            log.finish()
        };
        // The results are kept: say which of the files are this run's.
        log().with_context(|| format!("{}.json, .csv and .txt hold this run's results, but its recording {} could not be written", out.display(), rrd.display()))?;
    }
    let threads = pool.current_num_threads();
    println!(
        "{} episode{} in {secs:.1} s on {threads} thread{}; wrote {}.json, .csv, .txt and .rrd{}",
        settings * per_setting,
        if settings * per_setting == 1 { "" } else { "s" },
        if threads == 1 { "" } else { "s" },
        out.display(),
        if replacing { " (replacing an earlier evaluation's)" } else { "" }
    );
    Ok(result)
}

/// `--out NAME` of an evaluation (`writes`: what it writes, for the messages) must name
/// files, none of them an input, and may replace only an earlier evaluation's files:
/// NAME.csv or NAME.rrd with no result NAME.json beside them are someone else's (`--out
/// run.metrics` would have replaced a training run's run.metrics.csv).
fn check_out_name(out: &Path, inputs: &[&Path], writes: &str) -> Result<()> {
    if let Some(ext) = out.extension().and_then(|e| e.to_str()).filter(|e| OUTPUTS.contains(&e.to_ascii_lowercase().as_str())) {
        bail!("--out {}: give the name without .{ext} ({writes} are written)", out.display());
    }
    if out.as_os_str().to_string_lossy().ends_with(std::path::MAIN_SEPARATOR) || out.file_name().is_none() {
        bail!("--out {}: give a name for the files ({writes}), not a folder", out.display());
    }
    OUTPUTS.iter().try_for_each(|ext| {
        let file = crate::fsutil::with_suffix(out, &format!(".{ext}"));
        crate::fsutil::check_not_folder(&file)?;
        crate::fsutil::check_not_input("--out", &file, inputs)
    })?;
    let json = crate::fsutil::with_suffix(out, ".json");
    let there = OUTPUTS.iter().map(|ext| crate::fsutil::with_suffix(out, &format!(".{ext}"))).find(|f| f.exists());
    // A result of any version (one this build cannot merge is still an evaluation's).
    if let Some(file) = there.filter(|_| !crate::fsutil::json_with_keys(&json, &["entries", "robot"])) {
        let why = if json.exists() { format!("{} is not an evaluation's result", json.display()) } else { format!("no evaluation result {} is beside it", json.display()) };
        bail!("--out {}: {} is there and {why}; an evaluation replaces only an earlier evaluation's files: give another name", out.display(), file.display());
    }
    Ok(())
}

/// Every file a sweep reads: its models and their latent libraries, the scene.
fn inputs_of(cfg: &SweepConfig) -> Vec<PathBuf> {
    let models = cfg.checkpoints.values().chain(cfg.awac.values());
    models.flat_map(|m| [m.clone(), sweep::library_path(m)]).chain([cfg.scene.clone()]).collect()
}

/// The most evaluations per setting (a million 40 s episodes is a year of simulated
/// time; more is a typo).
pub(super) const MAX_EVALS: usize = 1_000_000;

/// The largest |x| an evaluation takes: Phi's variance exp(x) is then 1e-22 or 5e21
/// against pi's, one expert all of the action (the limits are `--mode`s).
const MAX_X: f64 = 50.0;

/// An evaluation's `--x`: a number within [`MAX_X`].
fn check_x(x: f64) -> Result<()> {
    ensure!(x.is_finite() && x.abs() <= MAX_X, "--x {x}: must be a number in [-{MAX_X}, {MAX_X}] (its limits, Phi alone and pi alone, are `eval --mode baseline|policy` and rows of the sweep's own)");
    Ok(())
}

/// The files an evaluation's `--out NAME` writes: NAME.json, .csv, .txt, .rrd.
const OUTPUTS: [&str; 4] = ["json", "csv", "txt", "rrd"];

fn write_outputs(result: &SweepResult, out: &Path, table: &str) -> Result<()> {
    result.save_json(&crate::fsutil::with_suffix(out, ".json"))?;
    crate::fsutil::write_atomic(&crate::fsutil::with_suffix(out, ".csv"), result.csv())?;
    crate::fsutil::write_atomic(&crate::fsutil::with_suffix(out, ".txt"), table)
}

/// `--mode` with `--x` and `--stochastic` as `eval` and `record --checkpoint` take them:
/// the execution, and its name in output names (x<X>, phi, pi). Flags a mode would not
/// use are refused rather than ignored (a --stochastic Phi run ran as a plain one, but
/// its results would not merge with one).
pub(super) fn mode_execution(mode: ModeArg, x: Option<f64>, stochastic: bool) -> Result<(crate::eval::Execution, String)> {
    use crate::eval::Execution;
    match mode {
        ModeArg::Fused => {
            let x = x.unwrap_or(-2.4);
            check_x(x)?;
            Ok((Execution::Fused { x, stochastic }, format!("x{x}")))
        }
        ModeArg::Baseline => {
            ensure!(x.is_none(), "--x: Phi alone (--mode baseline) has no x; it is the limit x -> -inf");
            ensure!(!stochastic, "--stochastic: Phi alone (--mode baseline) executes its mean target; there is nothing to sample");
            Ok((Execution::Baseline, "phi".into()))
        }
        ModeArg::Policy => {
            ensure!(x.is_none(), "--x: pi alone (--mode policy) has no x; it is the limit x -> +inf");
            Ok((Execution::policy_only(stochastic), "pi".into()))
        }
    }
}

pub fn eval(a: EvalArgs) -> Result<()> {
    let ck = crate::learn::Checkpoint::read(&a.checkpoint)?;
    let task = a.task.clone().unwrap_or_else(|| ck.layout.task.clone());
    // Said as `--task` (the checkpoint's own, when not given): `config` says `--tasks`.
    ensure!(!task.trim().is_empty(), "--task is empty{}", if a.task.is_none() { format!(" (the task {} was trained on)", a.checkpoint.display()) } else { String::new() });
    let (execution, mode) = mode_execution(a.mode, a.x, a.common.stochastic)?;
    ensure!(a.mode != ModeArg::Baseline || a.common.latents == LatentArg::Random, "--latents library: Phi alone (--mode baseline) takes no latent");
    let mut cfg = config(&a.common, vec![task.clone()], vec![])?;
    cfg.checkpoints.insert(task.clone(), a.checkpoint.clone());
    if let (ModeArg::Fused, crate::eval::Execution::Fused { x, .. }) = (a.mode, execution) {
        cfg.xs = vec![x];
    }
    cfg.baseline = a.mode == ModeArg::Baseline;
    cfg.policy_only = a.mode == ModeArg::Policy;
    let stem = a.checkpoint.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| "eval".into());
    let out = a.out.clone().map_or_else(|| default_out(format!("evals/{stem}-{task}-{mode}"), &a.common), Ok)?;
    run_and_write(&cfg, &a.common, &out, &format!("dldl eval {} {task} {mode}", a.checkpoint.display()))?;
    Ok(())
}

pub fn sweep(a: SweepArgs) -> Result<()> {
    ensure!(!a.x.is_empty(), "--x needs a value");
    a.x.iter().try_for_each(|&x| check_x(x))?;
    ensure!(crate::robot::ROBOTS.contains(&a.robot.as_str()), "unknown robot '{}' ({})", a.robot, crate::robot::ROBOTS.join(", "));
    let mut cfg = config(&a.common, a.tasks.clone(), a.x.clone())?;
    for t in &a.tasks {
        if !crate::sim::scene::TASKS.contains(&t.as_str()) {
            bail!("--tasks: unknown task '{t}' ({})", crate::sim::scene::TASKS.join(", "));
        }
        let path = |template: &str| PathBuf::from(template.replace("{robot}", &a.robot).replace("{task}", t));
        cfg.checkpoints.insert(t.clone(), path(&a.checkpoints));
        if a.awac != "none" {
            cfg.awac.insert(t.clone(), path(&a.awac));
        }
    }
    cfg.robot = Some(a.robot.clone());
    cfg.baseline = !a.no_comparisons;
    cfg.policy_only = !a.no_comparisons;
    let name = if a.robot == "g1" { "sweeps/table3".to_string() } else { format!("sweeps/table3-{}", a.robot) };
    let out = a.out.clone().map_or_else(|| default_out(name, &a.common), Ok)?;
    run_and_write(&cfg, &a.common, &out, "dldl sweep")?;
    Ok(())
}

/// The default `--out`: `name`, or for a shard `name-shard<k>of<n>`, so that shards run
/// in one folder do not replace each other's files.
/// `name` with the settings that make another evaluation of the same model, task and
/// mode: two runs that differ in them had replaced each other's files under one name.
fn default_out(name: String, common: &EvalCommon) -> Result<PathBuf> {
    let shard = Shard::parse(&common.shard)?;
    let mut name = name;
    if common.latents == LatentArg::Library {
        name.push_str("-library");
    }
    if common.stochastic {
        name.push_str("-stochastic");
    }
    if common.seed != 0 {
        name.push_str(&format!("-seed{}", common.seed));
    }
    if shard.count > 1 {
        name.push_str(&format!("-shard{}of{}", shard.part, shard.count));
    }
    Ok(PathBuf::from(name))
}

pub fn archive(c: ArchiveCommand) -> Result<()> {
    match c {
        ArchiveCommand::Merge { inputs, out } => {
            check_out_name(&out, &inputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(), "NAME.json, .csv and .txt")?;
            // As eval and sweep hold it: a merge into a running evaluation's name left
            // its results beside that run's recording.
            let _lock = crate::fsutil::OutputLock::take(&out, crate::fsutil::NAME_LOCK_HOLDERS)?;
            let mut merged = SweepResult::load_json(&inputs[0])?;
            for p in &inputs[1..] {
                let r = SweepResult::load_json(p)?;
                merged.merge(&r).with_context(|| format!("cannot merge {} into {}", p.display(), inputs[0].display()))?;
            }
            merged.check_complete().context("cannot merge these results")?;
            let table = merged.table();
            print!("{table}");
            write_outputs(&merged, &out, &table)?;
            println!("merged {} files (shards {}); wrote {}.json, .csv and .txt", inputs.len(), merged.shards.join(", "), out.display());
            // As eval does: an earlier run's .rrd must not pass for the merged results'
            // (`--out` is none of the inputs: `check_out_name`).
            if remove_earlier_rrd(&out, "the merged results")? {
                println!("removed {}: an earlier run's recording, not the merged results' (a merge writes none; each shard's .rrd has its evaluations)", crate::fsutil::with_suffix(&out, ".rrd").display());
            }
            Ok(())
        }
    }
}
