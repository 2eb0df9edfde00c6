//! `dldl train` (Algorithm 1 on an offline dataset) and `dldl encode` (the latent library).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};

use crate::learn::checkpoint::{self, Checkpoint};
use crate::learn::data::TrainingData;
use crate::learn::encode::encode;
use crate::learn::metrics::{MetricsCsv, Window};
use crate::learn::trainer::{Dims, Dldl};
use crate::learn::{device, TrainConfig};
use crate::viz::training::TrainingLog;

#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Offline dataset (MCAP from `dldl collect` or `dldl dataset import-ros2`).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Output name: writes NAME.safetensors (checkpoint), NAME.metrics.csv and NAME.train.rrd
    /// (and NAME.eval.csv with --eval-episodes).
    #[arg(long)]
    pub out: PathBuf,
    /// Main-loop iterations (the config's `steps`); with --resume, the new total.
    #[arg(long)]
    pub steps: Option<usize>,
    /// A TOML file of config fields (any subset of assets/configs/dldl.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one config field, e.g. --set batch_size=128 (repeatable, each key once).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    pub set: Vec<String>,
    /// Continue from NAME.safetensors, bit for bit as if never interrupted.
    #[arg(long)]
    pub resume: bool,
    /// Train the latent-free AWAC comparison policy instead (sets latent_free=true, init_steps=0).
    #[arg(long)]
    pub awac: bool,
    /// Training device: cpu (default build); cuda or libtorch with those cargo features.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// CPU threads for the tensor kernels (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Training-time evaluation: each checkpoint written is scored as `dldl eval
    /// --checkpoint NAME.safetensors --evals N --steps S --c 10` scores it (the fused
    /// controller at x -2.4, random latents, seed 0, in the dataset's zone, at the
    /// dataset's physics), a row of NAME.eval.csv each. 0: none.
    #[arg(long, default_value_t = 0)]
    pub eval_episodes: usize,
    /// Control steps of each training-time evaluation episode (default 500).
    #[arg(long, requires = "eval_episodes")]
    pub eval_steps: Option<u64>,
}

/// The cells per velocity dimension of the training-time evaluation's archive.
const TRAIN_EVAL_CELLS: usize = 10;

/// `--eval-episodes`: the setting `dldl eval` would score the checkpoint at `path` with
/// (so the rows are what eval prints for it), checked before training starts.
fn train_eval_config(a: &TrainArgs, layout: &crate::data::Layout, path: &Path) -> Result<crate::eval::sweep::SweepConfig> {
    ensure!(
        crate::robot::ROBOTS.contains(&layout.robot.as_str()) && crate::sim::scene::TASKS.contains(&layout.task.as_str()),
        "--eval-episodes: the dataset is robot '{}' in task '{}', not one of ours in a warehouse zone, so there is nowhere to run its policy",
        layout.robot,
        layout.task
    );
    ensure!((1..=super::eval::MAX_EVALS).contains(&a.eval_episodes), "--eval-episodes must be 0..={}", super::eval::MAX_EVALS);
    let steps = a.eval_steps.unwrap_or(500);
    ensure!(steps >= 1, "--eval-steps must be at least 1");
    // The dataset's physics, which the policy acts at (an imported log's none: the
    // defaults); `eval` with the same --control-hz, --dt and --iterations scores alike.
    let mut params = crate::sim::SimParams { control_hz: layout.control_hz, ..Default::default() };
    if let Some(p) = layout.physics {
        (params.dt, params.iterations) = (p.dt, Some(p.solver_iterations));
    }
    params.validate().context("--eval-episodes: the dataset's physics")?;
    crate::control::stand::check_duration(steps as f64 / params.control_hz).context("--eval-steps")?;
    Ok(crate::eval::sweep::SweepConfig {
        tasks: vec![layout.task.clone()],
        xs: vec![-2.4],
        cells: vec![TRAIN_EVAL_CELLS],
        evals: a.eval_episodes,
        steps,
        seed: 0,
        checkpoints: [(layout.task.clone(), path.to_path_buf())].into(),
        awac: Default::default(),
        baseline: false,
        policy_only: false,
        library: false,
        stochastic: false,
        scene: crate::sim::scene::default_scene_path(),
        params,
        robot: None,
    })
}

/// The training-time evaluation's CSV: a row per checkpoint scored.
const TRAIN_EVAL_HEADER: &str = "step,evals,steps,x,c,mean_survival_steps,qd_score,coverage,fallback_steps\n";

/// Scores the checkpoint just written (eval's own run), appends its row to `csv` and
/// says it.
fn train_eval(cfg: &crate::eval::sweep::SweepConfig, step: usize, csv: &Path, bar: &indicatif::ProgressBar) -> Result<()> {
    let result = crate::eval::sweep::run(cfg, crate::eval::evaluate::Shard { part: 0, count: 1 }, &|| {})?;
    let report = &result.entries[0].report;
    let archive = &report.archives[0];
    let row = format!("{step},{},{},-2.4,{TRAIN_EVAL_CELLS},{},{},{},{}\n", cfg.evals, cfg.steps, report.mean_survival(), archive.qd_score(), archive.coverage(), report.fallbacks.steps);
    let mut file = std::fs::OpenOptions::new().append(true).create(true).open(csv).with_context(|| format!("cannot open {}", csv.display()))?;
    if file.metadata().map_or(0, |m| m.len()) == 0 {
        std::io::Write::write_all(&mut file, TRAIN_EVAL_HEADER.as_bytes()).with_context(|| format!("cannot write {}", csv.display()))?;
    }
    std::io::Write::write_all(&mut file, row.as_bytes()).with_context(|| format!("cannot write {}", csv.display()))?;
    let said = format!(
        "step {step}: eval of {} episodes of {} steps: mean survival {:.1} steps, QD {} (c = {TRAIN_EVAL_CELLS}), coverage {:.2} %, {} fallback steps",
        cfg.evals,
        cfg.steps,
        report.mean_survival(),
        archive.qd_score(),
        100.0 * archive.coverage(),
        report.fallbacks.steps
    );
    bar.suspend(|| eprintln!("{said}"));
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct EncodeArgs {
    /// Checkpoint from `dldl train` (NAME.safetensors).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Dataset whose episodes to encode.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Output JSON (default: next to the checkpoint, NAME.latents.json).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `checkpoints/NAME` or `checkpoints/NAME.safetensors` -> `checkpoints/NAME`.
fn base_name(out: &Path) -> PathBuf {
    if out.extension().is_some_and(|e| e == "safetensors") {
        out.with_extension("")
    } else {
        out.to_path_buf()
    }
}

fn with_ext(base: &Path, ext: &str) -> PathBuf {
    crate::fsutil::with_suffix(base, ext)
}

pub fn set_threads(threads: Option<usize>) -> Result<()> {
    crate::learn::keep_freed_memory();
    if let Some(n) = threads {
        super::check_threads("--threads", Some(n))?;
        rayon::ThreadPoolBuilder::new().num_threads(n).build_global().context("cannot set the thread count")?;
    }
    Ok(())
}

/// `--resume` goes on with the run's own data: the dataset's layout (zone, rate,
/// physics) is the checkpoint's, and the state normaliser fitted to it is the one the
/// checkpoint holds (fitted from the same states, it is the same to the bit; another
/// dataset's differs).
fn check_same_dataset(ck: &Checkpoint, dataset: &crate::data::Dataset, path: &Path, ckpt_path: &Path) -> Result<()> {
    let (have, want) = (dataset.layout(), &ck.layout);
    let other = |what: String| anyhow::anyhow!("--resume: {} is not the dataset {} was trained on ({what}); resume with the run's own dataset", path.display(), ckpt_path.display());
    if (&have.task, have.control_hz) != (&want.task, want.control_hz) {
        return Err(other(format!("zone {} at {} Hz, the checkpoint's {} at {} Hz", have.task, have.control_hz, want.task, want.control_hz)));
    }
    if have.physics != want.physics {
        let said = |p: &Option<crate::data::Physics>| p.map_or("no physics recorded (imported)".to_string(), |p| p.to_string());
        return Err(other(format!("simulated with {}, the checkpoint's data with {}", said(&have.physics), said(&want.physics))));
    }
    let fit = crate::learn::data::Normalizer::fit(&dataset.obs, have.obs_names.len());
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    if (bits(&fit.mean), bits(&fit.std)) != (bits(&ck.norm.mean), bits(&ck.norm.std)) {
        return Err(other("its states' mean and spread are not those the checkpoint's normaliser was fitted to".into()));
    }
    Ok(())
}

/// The `--set` item that sets `key`, if any (`name=value`, spaces around either allowed).
fn set_item<'a>(set: &'a [String], key: &str) -> Option<&'a String> {
    set.iter().find(|item| item.split('=').next().is_some_and(|k| k.trim() == key))
}

/// The keys, but `steps`, whose values differ between a checkpoint's config and one
/// given again, each with both values (`given` is what this command gives itself; the
/// rest it takes from the defaults, and says so).
fn config_differences(have: &TrainConfig, asked: &TrainConfig, given: &BTreeSet<String>) -> Vec<String> {
    let table = |c: &TrainConfig| toml::Value::try_from(c).ok().and_then(|v| v.as_table().cloned()).unwrap_or_default();
    let (have, asked) = (table(have), table(asked));
    have.iter()
        .filter(|(key, value)| key.as_str() != "steps" && asked.get(key.as_str()) != Some(value))
        .map(|(key, value)| {
            let how = if given.contains(key.as_str()) { "given" } else { "the default, not given here," };
            format!("{key} (the checkpoint's {value}, {how} {})", asked.get(key.as_str()).map_or("none".to_string(), |v| v.to_string()))
        })
        .collect()
}

/// The config `a` asks for: defaults, `--config`, `--awac`, `--set`, then `--steps`,
/// each named in the errors by where it came from; with it the keys they gave (the
/// rest are the defaults). Checked as a new run's (`to_train`), or, for `--resume`,
/// only read: the keys given are then compared with the checkpoint's.
fn new_run_config(a: &TrainArgs, to_train: bool) -> Result<(TrainConfig, BTreeSet<String>)> {
    crate::learn::config::check_each_key_once(&a.set)?;
    let mut named: Vec<(&str, String)> = vec![];
    if a.awac {
        named.extend([("--awac", "latent_free=true".to_string()), ("--awac", "init_steps=0".to_string())]);
    }
    if let Some(s) = a.steps {
        // Both given, one would silently win.
        if let Some(set) = set_item(&a.set, "steps") {
            bail!("--steps {s} and --set {set} both set the main-loop iterations: give one");
        }
        named.push(("--steps", format!("steps={s}")));
    }
    let named: Vec<(&str, &str)> = named.iter().map(|(flag, item)| (*flag, item.as_str())).collect();
    let init = set_item(&a.set, "init_steps").and_then(|item| item.split_once('=')).map(|(_, v)| v.trim());
    ensure!(
        !a.awac || init.is_none_or(|v| v.parse::<u64>() == Ok(0)),
        "--awac trains the latent-free baseline, which has no inference networks to initialise: leave out --set init_steps (it sets 0)"
    );
    let load = if to_train { TrainConfig::load_to_train } else { TrainConfig::load_given };
    let (config, given) = load(a.config.as_deref(), &named, &a.set)?;
    ensure!(!a.awac || config.latent_free, "--awac trains the latent-free baseline: --set latent_free=false contradicts it");
    Ok((config, given))
}

pub fn train(a: TrainArgs) -> Result<()> {
    set_threads(a.threads)?;
    // Named as the flag (the config's check says `steps`, its own key).
    if let Some(s) = a.steps.filter(|s| !(1..=crate::learn::config::MAX_STEPS).contains(s)) {
        bail!("--steps {s}: main-loop iterations must be 1..={}", crate::learn::config::MAX_STEPS);
    }
    let base = base_name(&a.out);
    let (ckpt_path, csv_path, rrd_path) = (with_ext(&base, ".safetensors"), with_ext(&base, ".metrics.csv"), with_ext(&base, ".train.rrd"));
    let eval_csv = with_ext(&base, ".eval.csv");
    let dev = device(&a.device)?;
    for out in [&ckpt_path, &csv_path, &rrd_path, &eval_csv] {
        crate::fsutil::check_not_input("--out", out, &[&a.dataset])?;
    }
    // Held before any output is looked at: a second run given this --out, started while
    // the first had written its CSV but no checkpoint yet, was told to remove the first's
    // files as an earlier run's. `NAME.train.dldl-lock`: an evaluation's `NAME.dldl-lock`
    // guards other files.
    let _hold = crate::fsutil::OutputLock::take(&with_ext(&base, ".train"), "training run")?;
    // Watched from here: a Ctrl-C while the dataset or checkpoint loads (seconds for a
    // large one) killed the run with no word; now it stops before any output is made.
    crate::interrupt::watch()?;
    let stop_if_asked = || -> Result<()> {
        if crate::interrupt::requested() {
            return Err(crate::interrupt::stopped("stopped before training began: nothing written"));
        }
        Ok(())
    };
    // A new run's config is checked before its dataset is read (seconds for a large one).
    let config = if a.resume { None } else { Some(new_run_config(&a, true)?.0) };
    let dataset = crate::data::read(&a.dataset, false)?;
    // Checked before any output is made.
    let eval = (a.eval_episodes > 0).then(|| train_eval_config(&a, dataset.layout(), &ckpt_path)).transpose()?;

    // The log is made (its `.partial` locked) before the metrics CSV is touched: a
    // second run given this --out is refused before it empties the first's CSV.
    let open_log = || stop_if_asked().and_then(|()| TrainingLog::create(&rrd_path, &format!("DLDL training {}", base.display())));
    let (mut dldl, data, log, mut csv, kept, carried) = if a.resume {
        ensure!(ckpt_path.exists(), "--resume: no checkpoint {} to continue", ckpt_path.display());
        let ck = Checkpoint::read(&ckpt_path)?;
        // The first run's own command with --resume added is taken: its --config, --set
        // and --awac must give the checkpoint's config (but for steps).
        // A `steps` of theirs is the new total, as --steps is.
        let mut steps = a.steps;
        if a.config.is_some() || !a.set.is_empty() || a.awac {
            let (asked, given) = new_run_config(&a, false)?;
            let differ = config_differences(&ck.config, &asked, &given);
            ensure!(differ.is_empty(), "--resume continues with the checkpoint's own config; --config, --set and --awac here would change {}", differ.join(", "));
            if given.contains("steps") {
                steps = Some(asked.steps);
            }
        }
        ensure!(
            !ck.acting_only,
            "--resume: {} is an exported model (`dldl export`: the policy alone, without the critics, inference networks and Adam moments); resume from its training checkpoint",
            ckpt_path.display()
        );
        ck.check_layout(dataset.layout(), &ckpt_path).with_context(|| format!("--resume on dataset {}", a.dataset.display()))?;
        check_same_dataset(&ck, &dataset, &a.dataset, &ckpt_path)?;
        let data = TrainingData::from_dataset(&dataset, Some(ck.norm.clone())).with_context(|| format!("dataset {}", a.dataset.display()))?;
        let step = ck.step;
        let saved_window = ck.metrics_window.as_deref().map(|w| Window::from_json(w, &ckpt_path.display().to_string())).transpose()?;
        let mut dldl = ck.into_trainer(&dev).with_context(|| format!("checkpoint {}", ckpt_path.display()))?;
        if let Some(s) = steps {
            dldl.config.steps = s;
        }
        dldl.config.check_trainable()?;
        if let Err(e) = dldl.config.check_cadence() {
            log::warn!("{ckpt_path}: {e:#}; resuming with it", ckpt_path = ckpt_path.display());
        }
        // Only forward: a total before the checkpoint's step would rewrite the metrics
        // and leave the checkpoint as it was.
        ensure!(dldl.total_steps() >= step, "--resume: --steps {} (the new total, {} with T_init) ends before the checkpoint's step {step}", dldl.config.steps, dldl.total_steps());
        if dldl.total_steps() == step {
            // Nothing to train: said, and every file left as it is.
            println!(
                "{} is at step {step}, its run's total ({} main-loop steps and T_init's {}): nothing to train; --steps counts the main loop's, so give more than {} to go on",
                ckpt_path.display(),
                dldl.config.steps,
                dldl.config.init_steps,
                dldl.config.steps
            );
            return Ok(());
        }
        let library = crate::eval::sweep::library_path(&ckpt_path);
        if library.exists() && dldl.total_steps() > step {
            // Encoded from the dataset the library names, which need not be the training one.
            let dataset = crate::learn::encode::LatentLibrary::load(&library).map(|l| l.dataset).unwrap_or_else(|_| a.dataset.display().to_string());
            log::warn!("{}: encoded from the checkpoint at step {step}; once this run has trained on, `dldl encode --checkpoint {} --dataset {dataset}` makes it again (eval --latents library refuses a library of another policy, the lab and record take only random latents then)", library.display(), ckpt_path.display());
        }
        if !csv_path.exists() {
            log::warn!("{}: not there; the resumed run's metrics (and its {}) start at step {step}", csv_path.display(), rrd_path.display());
        }
        let log = open_log()?;
        // A run that ended inside a metrics window, resumed to go further: the window
        // goes on, its short row dropped, so the rows are an unstopped run's.
        let carried = saved_window.filter(|w| dldl.total_steps() > step && w.from < step);
        let (csv, kept) = match MetricsCsv::resume(&csv_path, carried.as_ref().map_or(step, |w| w.from)) {
            Ok(r) => r,
            Err(e) => {
                log.discard();
                return Err(e);
            }
        };
        (dldl, data, log, csv, kept, carried)
    } else {
        if ckpt_path.exists() {
            bail!("{} exists: pass --resume to continue it, or choose another --out", ckpt_path.display());
        }
        // What a run that stopped before its first checkpoint left is a look at where it
        // went wrong: not replaced unasked.
        if let Some(left) = [&csv_path, &rrd_path, &eval_csv].into_iter().find(|p| p.exists()) {
            bail!("{} is there without a checkpoint {}: an earlier run's, stopped before its first save; remove what it left ({}.metrics.csv, .train.rrd, .train.rrd.partial, .eval.csv) or choose another --out", left.display(), ckpt_path.display(), base.display());
        }
        let config = config.expect("a new run's config is loaded before its dataset");
        let data = TrainingData::from_dataset(&dataset, None).with_context(|| format!("dataset {}", a.dataset.display()))?;
        // A dataset labelled with one of our robots must be that robot's layout: a model
        // of it would otherwise train, then be refused by every rollout.
        action_limits_of(dataset.layout(), &a.dataset)?;
        if config.batch_size > data.len {
            log::warn!("batch_size {} is more than the {} transitions of {}: each batch draws them with replacement, many times over", config.batch_size, data.len, a.dataset.display());
        }
        let dims = Dims { state: data.state_dim, action: data.action_dim, latent: config.latent_dim };
        let dldl = Dldl::new(config, dims, &dev);
        // Only once the inputs and the config are good, so a failed start leaves no empty folder.
        crate::fsutil::create_parent(&base)?;
        let log = open_log()?;
        match MetricsCsv::create(&csv_path) {
            Ok(csv) => (dldl, data, log, csv, vec![], None),
            Err(e) => {
                log.discard();
                return Err(e);
            }
        }
    };

    let total = dldl.total_steps();
    for r in &kept {
        let cols: Vec<(&str, f64)> = r.values.iter().filter(|(k, _)| k != "phase" && k != "seconds").map(|(k, v)| (k.as_str(), *v)).collect();
        log.log(r.step, &cols)?;
    }
    let c = dldl.config.clone();
    println!(
        "training on {} ({} transitions, {} episodes; s {} a {} z {}), steps {}..{} (T_init {}), device {}",
        a.dataset.display(),
        data.len,
        dataset.episodes.len(),
        dldl.dims.state,
        dldl.dims.action,
        if c.latent_free { "none (AWAC)".to_string() } else { dldl.dims.latent.to_string() },
        dldl.step,
        total,
        c.init_steps,
        a.device
    );
    // From the checkpoint's step, which is not this run's progress (its rate and ETA).
    let bar = crate::progress::bar_from(total as u64, dldl.step as u64, "{bar:30} {pos}/{len} {per_sec} eta {eta}  {msg}");
    let start = Instant::now();
    let mut last = None;
    let mut window = carried.unwrap_or_else(|| Window::starting_at(dldl.step));
    // This run's last step's metrics: a stop's short row takes its names and phase.
    let mut last_step: Option<crate::learn::trainer::StepMetrics> = None;
    // A metrics window ends every log_every steps, at the end of T_init (so no row
    // mixes T_init steps with main-loop ones) and at the run's end.
    let window_end = |step: usize| {
        let end = ((step / c.log_every + 1) * c.log_every).min(total);
        if step < c.init_steps { end.min(c.init_steps) } else { end }
    };
    while dldl.step < total {
        if crate::interrupt::requested() {
            // Stopped after the step under way, not at the window's end: a scheduler's
            // grace period (SLURM's KillWait, 30 s) can be shorter than a window. Kept
            // as a run's end off the grid is: the window's short row written (without
            // the MI estimate, which only a window's last step makes) and its sums
            // saved with the checkpoint, so a resume that goes further drops the row
            // and goes on with the window, its rows those of a run never stopped.
            // (A resumed run stopped before its first step has no step to take the
            // row's names from: its window is saved, its short row not written again.)
            bar.finish_and_clear();
            let carried = (!window.is_empty()).then(|| window.to_json());
            if let Some(m) = last_step.as_ref().filter(|_| !window.is_empty()) {
                let row = window.clone().take(m, dldl.step);
                csv.append(&row, start.elapsed().as_secs_f64())?;
                log.log(row.step, &row.columns())?;
            }
            checkpoint::save_with_window(&dldl, &data.layout, &data.norm, &ckpt_path, carried)?;
            log.finish()?;
            let msg = format!("stopped at step {} of {total}; saved {} ({} goes on from it)", dldl.step, ckpt_path.display(), resume_command(&a, &base));
            return Err(crate::interrupt::stopped(msg));
        }
        let t = dldl.step;
        let full = t + 1 == window_end(t);
        let saves = (t + 1) % c.checkpoint_every == 0 || t + 1 == total;
        let stepped = (|| -> Result<()> {
            let m = dldl.train_step(&data, full)?;
            // The run's end off a window boundary: the window is saved with it, so that
            // a resume with more steps goes on with it, this step as an unstopped run
            // takes it (without the MI estimate, which only a window's last step makes).
            let boundary = (t + 1).is_multiple_of(c.log_every) || t + 1 == c.init_steps;
            let tail = (full && t + 1 == total && !boundary).then(|| {
                let mut w = window.clone();
                w.add(&crate::learn::trainer::StepMetrics { mi_estimate: f64::NAN, ..m.clone() });
                w.to_json()
            });
            window.add(&m);
            last_step = Some(m.clone());
            if full {
                // One row per window: the means over its steps.
                let steps = t + 1 - window.from;
                let row = window.take(&m, t + 1);
                csv.append(&row, start.elapsed().as_secs_f64())?;
                log.log(row.step, &row.columns())?;
                bar.set_message(if row.init {
                    format!("init {:.4}", row.loss_init)
                } else if c.latent_free {
                    // AWAC has no posterior, likelihood or L_I: their NaNs read as divergence.
                    format!("Q {:.4} pi {:.3}", row.loss_critic, row.loss_policy)
                } else {
                    format!("Q {:.4} pi {:.3} q {:.3} l {:.4} I {:.3} MI {:.2}", row.loss_critic, row.loss_policy, row.loss_posterior, row.loss_likelihood, row.loss_mi, row.mi_estimate)
                });
                last = Some((row, steps));
            }
            if saves {
                checkpoint::save_with_window(&dldl, &data.layout, &data.norm, &ckpt_path, tail)?;
            }
            Ok(())
        })();
        if let Err(e) = stepped {
            // What ran is kept for a look at where it went wrong: the metrics so far,
            // the log closed, the checkpoint as last saved (if it was).
            bar.finish_and_clear();
            let log = match log.finish() {
                Ok(()) => format!("{} and {} hold the run so far", csv_path.display(), rrd_path.display()),
                Err(le) => format!("{} holds the run so far ({le:#})", csv_path.display()),
            };
            let ckpt = if ckpt_path.exists() { format!("the last checkpoint {} is kept", ckpt_path.display()) } else { "no checkpoint was saved yet".to_string() };
            return Err(e.context(format!("training stopped at step {t}; {ckpt}; {log}")));
        }
        if let Some(cfg) = eval.as_ref().filter(|_| saves) {
            // The checkpoint at t + 1 is saved: a failed or stopped evaluation of it
            // leaves the run there, and says how its row can still be had.
            if let Err(e) = train_eval(cfg, t + 1, &eval_csv, &bar) {
                bar.finish_and_clear();
                log.finish()?;
                let p = cfg.params;
                let again = format!(
                    "`dldl eval --checkpoint {} --evals {} --steps {} --c 10 --control-hz {} --dt {} --iterations {}` scores it",
                    ckpt_path.display(),
                    cfg.evals,
                    cfg.steps,
                    p.control_hz,
                    p.dt,
                    p.solver_iterations(&crate::robot::Robot::by_name(&data.layout.robot)?)
                );
                let resume = format!("{} goes on from it", resume_command(&a, &base));
                let at = format!("at step {} of {total}, in the training-time evaluation of its checkpoint {} (no row for it in {}; {again})", t + 1, ckpt_path.display(), eval_csv.display());
                if crate::interrupt::is_interrupted(&e) {
                    return Err(crate::interrupt::stopped(format!("stopped {at}; {resume}")));
                }
                return Err(e.context(format!("training stopped {at}; {resume}")));
            }
        }
        bar.inc(1);
        if t + 1 == c.init_steps {
            // The main loop's steps take about twice T_init's: its ETA from its own rate.
            bar.reset_eta();
        }
    }
    bar.finish_and_clear();
    log.finish()?;
    if !ckpt_path.exists() {
        checkpoint::save(&dldl, &data.layout, &data.norm, &ckpt_path)?;
    }
    let secs = start.elapsed().as_secs_f64();
    let evals = if eval.is_some() { format!(", {}", eval_csv.display()) } else { String::new() };
    println!("wrote {} (step {total}), {}, {}{evals} in {secs:.1} s", ckpt_path.display(), csv_path.display(), rrd_path.display());
    if let Some((m, steps)) = last {
        // Means over the last logging window.
        let show = |v: f64| if v.is_finite() { format!("{v:.4}") } else { "-".into() };
        println!(
            "last {} steps to step {}: critic {} policy {} posterior {} likelihood {} L_I {} init {} MI {} nats",
            steps,
            m.step,
            show(m.loss_critic),
            show(m.loss_policy),
            show(m.loss_posterior),
            show(m.loss_likelihood),
            show(m.loss_mi),
            show(m.loss_init),
            show(m.mi_estimate)
        );
    }
    Ok(())
}

/// The command that resumes this run, with its training-time evaluation (a resume
/// without `--eval-episodes` scores none of its checkpoints).
fn resume_command(a: &TrainArgs, base: &Path) -> String {
    let mut more = String::new();
    if a.eval_episodes > 0 {
        more.push_str(&format!(" --eval-episodes {}", a.eval_episodes));
        if let Some(steps) = a.eval_steps {
            more.push_str(&format!(" --eval-steps {steps}"));
        }
    }
    // Where it trains goes on as it was (a cuda run's resume had gone on on the CPU).
    if a.device != "cpu" {
        more.push_str(&format!(" --device {}", a.device));
    }
    if let Some(threads) = a.threads {
        more.push_str(&format!(" --threads {threads}"));
    }
    format!("`dldl train --dataset {} --out {} --resume{more}`", a.dataset.display(), base.display())
}

pub fn encode_cmd(a: EncodeArgs) -> Result<()> {
    let own = with_ext(&base_name(&a.checkpoint), ".latents.json");
    let out = a.out.clone().unwrap_or_else(|| own.clone());
    crate::fsutil::check_output("--out", &out, "json", &[&a.checkpoint, &a.dataset])?;
    // Elsewhere only over a library (of any version, or with bad values: its keys are
    // there): `--out` may name an evaluation's JSON, or any file. Its own name beside
    // the checkpoint is always its to write: a library cut short there would be a dead
    // end, as every tool reads that name.
    if out.exists() && !crate::fsutil::same_file(&out, &own) {
        ensure!(crate::fsutil::json_with_keys(&out, &["checkpoint", "episodes"]), "--out {} exists and is not a latent library (encode writes only over one): give another name", out.display());
    }
    let ck = Checkpoint::read(&a.checkpoint)?;
    ensure!(
        !ck.acting_only,
        "{} is an exported model (`dldl export`), which holds only the policy: encode its training checkpoint, then export that again to ship the library with it",
        a.checkpoint.display()
    );
    if let Some(why) = ck.untrained(&a.checkpoint) {
        log::warn!("{why}: the library's policy fits describe a policy as initialised");
    }
    ensure!(
        !ck.config.latent_free,
        "{}: an AWAC (latent_free) checkpoint acts without a latent; there is nothing to encode (its posterior was never trained)",
        a.checkpoint.display()
    );
    crate::interrupt::watch()?;
    let dataset = crate::data::read(&a.dataset, false)?;
    let limits = action_limits_of(dataset.layout(), &a.dataset)?;
    // Allowed (another zone's styles, read by this posterior), but eval and the lab run
    // the library's latents in the checkpoint's zone, not the one they came from.
    let (data_task, ck_task) = (&dataset.layout().task, &ck.layout.task);
    if data_task != ck_task {
        log::warn!(
            "{}: episodes from task '{data_task}', checkpoint {} was trained on '{ck_task}': the library holds '{data_task}' behaviours as this posterior reads them, and eval and the lab run them in '{ck_task}'",
            a.dataset.display(),
            a.checkpoint.display()
        );
    }
    // One pass over the data, then the fits (about 20 s for 200 episodes on 2 cores).
    let spin = crate::progress::spinner(format!("encoding {} episodes, {} transitions", dataset.episodes.len(), dataset.len()));
    let lib = encode(&ck, &dataset, (&a.checkpoint, &a.dataset), limits.as_ref(), &device("cpu")?);
    spin.finish_and_clear();
    let lib = match lib {
        Err(e) if crate::interrupt::is_interrupted(&e) => return Err(crate::interrupt::nothing_written(&out)),
        other => other?,
    };
    if crate::interrupt::requested() {
        return Err(crate::interrupt::nothing_written(&out));
    }
    // Made only now: a stopped or failed encoding leaves no new folder behind.
    crate::fsutil::create_parent(&out)?;
    lib.save(&out)?;
    println!("wrote {}: {} episode latents ({}-dim) from {}", out.display(), lib.episodes.len(), lib.latent_dim, a.dataset.display());
    println!("policy fit: mean |mu_pi(s, mu_q(s, a)) - a| = {:.3} action units over the dataset", lib.policy_fit);
    for (name, fit) in [("library", &lib.library_fit), ("random U(-1,1)", &lib.random_fit)] {
        let Some(f) = fit else { continue };
        let outside = f.outside_limits.map(|o| format!(", mean outside the joint limits on {:.1} % of the states (the fused execution falls back there)", 100.0 * o)).unwrap_or_default();
        println!("policy with {name} latents: mean |mu_pi(s, z) - a| = {:.3}{outside}", f.fit);
    }
    if let Some(d) = lib.data_at_limits {
        println!("data actions with a joint within {} of its limit: {:.1} % of the transitions", crate::learn::encode::AT_LIMIT, 100.0 * d);
    }
    Ok(())
}

/// The joint limits in action units when the dataset is one of our robots' (its layout
/// must then be the one `dldl collect` writes for that robot); None for other data
/// (synthetic tests).
fn action_limits_of(layout: &crate::data::Layout, dataset: &Path) -> Result<Option<crate::learn::encode::ActionLimits>> {
    if !crate::robot::ROBOTS.contains(&layout.robot.as_str()) {
        return Ok(None);
    }
    let r = crate::robot::Robot::by_name(&layout.robot)?;
    let params = crate::sim::SimParams { control_hz: layout.control_hz, ..Default::default() };
    layout.check_matches(&crate::data::collect::layout(&r, &layout.task, &params), &dataset.display().to_string())?;
    Ok(Some(crate::sim::observation::action_limits(&r)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn our_robots_data_must_have_the_layout_collect_writes_and_other_data_has_no_limits() {
        let r = crate::robot::Robot::by_name("g1").unwrap();
        let ours = crate::data::collect::layout(&r, "open", &Default::default());
        let path = Path::new("g1-open.mcap");
        assert!(action_limits_of(&ours, path).unwrap().is_some());
        let mut swapped = ours.clone();
        swapped.action_names.swap(0, 1);
        let e = format!("{:#}", action_limits_of(&swapped, path).unwrap_err());
        assert!(e.contains("g1-open.mcap") && e.contains("action layout differs") && e.contains("#0"), "{e}");
        let synthetic = crate::data::Layout { robot: "synthetic".into(), ..ours };
        assert!(action_limits_of(&synthetic, path).unwrap().is_none());
    }

    /// The resume command a stopped run prints keeps its training-time evaluation: a
    /// resume without `--eval-episodes` had scored none of its checkpoints.
    #[test]
    fn the_resume_command_keeps_the_runs_evaluation() {
        #[derive(clap::Parser)]
        struct Wrap {
            #[command(flatten)]
            a: TrainArgs,
        }
        let parse = |extra: &[&str]| <Wrap as clap::Parser>::try_parse_from(["train", "--dataset", "d.mcap", "--out", "ck/run"].iter().chain(extra)).unwrap().a;
        let base = Path::new("ck/run");
        assert_eq!(resume_command(&parse(&[]), base), "`dldl train --dataset d.mcap --out ck/run --resume`");
        assert_eq!(resume_command(&parse(&["--eval-episodes", "3"]), base), "`dldl train --dataset d.mcap --out ck/run --resume --eval-episodes 3`");
        assert_eq!(resume_command(&parse(&["--eval-episodes", "3", "--eval-steps", "80", "--threads", "2"]), base), "`dldl train --dataset d.mcap --out ck/run --resume --eval-episodes 3 --eval-steps 80 --threads 2`");
    }
}
