//! The Table III sweep: QD scores of the fused DLDL policy over x (the baseline's
//! covariance exponent), tasks and archive resolutions c, beside comparison rows
//! scored on the same evaluations (same seeds, so the same start perturbations and,
//! for DLDL, the same latents): Phi alone, the DLDL policy alone, and a latent-free
//! AWAC policy fused the same way.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, ensure, Context, Result};
use serde::{Deserialize, Serialize};

use super::archive::Archive;
use super::evaluate::{evaluate_all, EvalReport, EvalSetting, Latents, Shard};
use super::rollout::Execution;
use crate::learn::act::Policy;
use crate::learn::encode::LatentLibrary;
use crate::learn::Checkpoint;
use crate::robot::Robot;
use crate::sim::SimParams;

/// What a row of the table runs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum RowKind {
    /// The DLDL policy fused with Phi at the row's x (Table III proper).
    Dldl,
    /// Phi alone.
    Baseline,
    /// The (DLDL) policy alone, no PoE.
    PolicyOnly,
    /// The latent-free AWAC policy fused with Phi at the row's x.
    Awac,
    /// The AWAC policy alone (`eval --mode policy` of a latent-free model): it was
    /// labelled "pi alone", as if DLDL's.
    AwacPolicyOnly,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub kind: RowKind,
    pub x: Option<f64>,
}

impl Row {
    pub fn label(&self) -> String {
        match (self.kind, self.x) {
            (RowKind::Dldl, Some(x)) => format!("DLDL x={x}"),
            (RowKind::Awac, Some(x)) => format!("AWAC x={x}"),
            (RowKind::Baseline, _) => "Phi alone".into(),
            (RowKind::PolicyOnly, _) => "pi alone".into(),
            (RowKind::AwacPolicyOnly, _) => "AWAC alone".into(),
            (k, None) => format!("{k:?}"),
        }
    }

    /// The entity-path-safe name.
    pub fn slug(&self) -> String {
        match (self.kind, self.x) {
            (RowKind::Dldl, Some(x)) => format!("dldl_x{x}"),
            (RowKind::Awac, Some(x)) => format!("awac_x{x}"),
            (RowKind::Baseline, _) => "phi".into(),
            (RowKind::PolicyOnly, _) => "dldl_pi".into(),
            (RowKind::AwacPolicyOnly, _) => "awac_pi".into(),
            (k, None) => format!("{k:?}").to_lowercase(),
        }
    }
}

#[derive(Clone, Debug)]
pub struct SweepConfig {
    pub tasks: Vec<String>,
    pub xs: Vec<f64>,
    pub cells: Vec<usize>,
    pub evals: usize,
    pub steps: u64,
    pub seed: u64,
    /// DLDL checkpoint per task.
    pub checkpoints: BTreeMap<String, PathBuf>,
    /// AWAC checkpoint per task (no AWAC rows when empty).
    pub awac: BTreeMap<String, PathBuf>,
    /// Rows to run besides the DLDL ones.
    pub baseline: bool,
    pub policy_only: bool,
    /// Latents from each DLDL checkpoint's library (NAME.latents.json) instead of U(-1, 1).
    pub library: bool,
    pub stochastic: bool,
    pub scene: PathBuf,
    pub params: SimParams,
    /// The robot the models must be of (`dldl sweep --robot`: the results are filed
    /// under its name); None: any, one for all.
    pub robot: Option<String>,
}

/// Which checkpoint file a library belongs to: NAME.safetensors -> NAME.latents.json.
pub fn library_path(checkpoint: &Path) -> PathBuf {
    crate::fsutil::with_suffix(&checkpoint.with_extension(""), ".latents.json")
}

/// One (task, row) of a sweep.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Entry {
    pub task: String,
    pub row: Row,
    pub report: EvalReport,
}

/// A sweep's (or a single evaluation's) results; shards of one sweep merge.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SweepResult {
    pub robot: String,
    pub evals: usize,
    pub steps: u64,
    pub seed: u64,
    pub cells: Vec<usize>,
    pub latents: String,
    /// The evaluations this file holds: "i/n".
    pub shards: Vec<String>,
    pub entries: Vec<Entry>,
    /// What else its evaluations ran with, which shards of one run share (None in
    /// results written before 2026-12-24).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run: Option<RunOf>,
}

/// The settings of a run besides those [`SweepResult`] names: the execution, the
/// physics, the scene and the models (file name, size and content fingerprint, with
/// the latent library's when library latents are drawn). Name and size alone let a
/// retrained model of one architecture, or another zone's, pass for the run's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunOf {
    pub stochastic: bool,
    pub dt: f64,
    /// Solver substeps, the robot's own when not given.
    pub iterations: usize,
    pub control_hz: f64,
    pub scene: String,
    /// Per task, "NAME.safetensors (N bytes, content F)" of the DLDL model (and of its
    /// library, with library latents), then of the AWAC one.
    pub models: BTreeMap<String, Vec<String>>,
}

impl RunOf {
    /// `read` holds the files' fingerprints ([`contents`]), taken before the run read them.
    fn of(cfg: &SweepConfig, robot: &Robot, read: &[(PathBuf, String)]) -> Self {
        let name = |p: &Path| p.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
        let content = |p: &Path| read.iter().find(|(q, _)| q == p).map_or_else(|| crate::fsutil::file_fingerprint(p), |(_, f)| f.clone());
        let file = |p: &PathBuf| format!("{} ({} bytes, content {})", name(p), std::fs::metadata(p).map(|m| m.len()).unwrap_or(0), content(p));
        let models = cfg
            .tasks
            .iter()
            .map(|t| {
                let library = cfg.checkpoints.get(t).filter(|_| cfg.library).map(|m| library_path(m));
                (t.clone(), cfg.checkpoints.get(t).into_iter().chain(library.as_ref()).chain(cfg.awac.get(t)).map(file).collect())
            })
            .collect();
        let scene = format!("{} (content {})", name(&cfg.scene), content(&cfg.scene));
        Self { stochastic: cfg.stochastic, dt: cfg.params.dt, iterations: cfg.params.solver_iterations(robot), control_hz: cfg.params.control_hz, scene, models }
    }

    /// How `self` and `other` differ, in words.
    fn differences(&self, other: &RunOf) -> Vec<String> {
        let mut d = vec![];
        if self.stochastic != other.stochastic {
            let how = |s: bool| if s { "a sample (--stochastic)" } else { "the mean" };
            d.push(format!("executing {} against {}", how(self.stochastic), how(other.stochastic)));
        }
        if (self.dt, self.iterations, self.control_hz) != (other.dt, other.iterations, other.control_hz) {
            d.push(format!("physics dt {} s, {} substeps, {} Hz against dt {} s, {} substeps, {} Hz", self.dt, self.iterations, self.control_hz, other.dt, other.iterations, other.control_hz));
        }
        if self.scene != other.scene {
            d.push(format!("scene {} against {}", self.scene, other.scene));
        }
        for (task, models) in &self.models {
            match other.models.get(task) {
                Some(m) if m != models => d.push(format!("{task}: models {} against {}", models.join(", "), m.join(", "))),
                _ => {}
            }
        }
        d
    }
}

/// The content fingerprint of every file a run reads (models, libraries, the scene),
/// by path.
fn contents(cfg: &SweepConfig) -> Vec<(PathBuf, String)> {
    let libraries = cfg.checkpoints.values().filter(|_| cfg.library).map(|m| library_path(m));
    let files = cfg.checkpoints.values().cloned().chain(libraries).chain(cfg.awac.values().cloned()).chain([cfg.scene.clone()]);
    files.map(|p| {
        let f = if p.exists() { crate::fsutil::file_fingerprint(&p) } else { "none".into() };
        (p, f)
    })
    .collect()
}

/// Every model file the sweep reads is there, or all that are not are named at once,
/// each with how it is made: the command line's check, before its progress bar and any
/// episode (a sweep had stopped at the first, one run per missing file). [`run`]
/// itself reads them as they are.
pub fn check_models_there(cfg: &SweepConfig) -> Result<()> {
    let mut missing: Vec<(&PathBuf, String)> = vec![];
    for task in &cfg.tasks {
        if let Some(path) = cfg.checkpoints.get(task).filter(|p| !p.exists()) {
            let how = match crate::fsutil::in_checkout(path) {
                Some(there) => format!("relative to the current folder; the checkout's is {}", there.display()),
                None => format!("`dldl train --dataset ... --out {}`", path.with_extension("").display()),
            };
            missing.push((path, format!("{} (task {task} of --checkpoints: {how})", path.display())));
        }
        if let Some(path) = cfg.awac.get(task).filter(|p| !p.exists()) {
            missing.push((path, format!("{} (task {task} of --awac: `dldl train --awac --dataset ... --out {}`)", path.display(), path.with_extension("").display())));
        }
    }
    if missing.is_empty() {
        return Ok(());
    }
    // The fresh-clone hint is for the default folder's names, not the user's.
    let default_folder = missing.iter().any(|(p, _)| p.components().any(|c| c.as_os_str() == "checkpoints"));
    let missing: Vec<String> = missing.into_iter().map(|(_, said)| said).collect();
    let hint = if default_folder {
        "; `checkpoints/` holds what `dldl train` writes and is not in git: on a fresh clone sweep the shipped models, --checkpoints 'assets/models/{robot}-{task}.safetensors' --awac none"
    } else {
        ""
    };
    bail!("not found: {}{hint}", missing.join(", "))
}

/// Loads what a sweep needs and runs every (task, row) in one parallel queue.
pub fn run(cfg: &SweepConfig, shard: Shard, progress: &(dyn Fn() + Sync)) -> Result<SweepResult> {
    prepare(cfg)?.run(shard, progress)
}

/// A sweep loaded and checked, its episodes not yet run: what [`prepare`] read.
pub struct Prepared {
    /// The sweep it was prepared for: its episodes and the files held unchanged.
    cfg: SweepConfig,
    settings: Vec<(EvalSetting, Option<Arc<Policy>>)>,
    labels: Vec<(String, Row)>,
    robot_name: Option<String>,
    run: Option<RunOf>,
    read_before: Vec<(PathBuf, String)>,
}

/// Reads and checks every model and library a sweep needs, before any episode: the
/// command line calls it before its progress bar, so a wrong file (a stale library, a
/// model of another robot) is said with nothing drawn.
pub fn prepare(cfg: &SweepConfig) -> Result<Prepared> {
    ensure!(!cfg.tasks.is_empty() && !cfg.cells.is_empty(), "a sweep needs at least one task and one c");
    // Taken before anything is read and again after the episodes: a file changed in
    // between (a model trained over, an edited scene, read again by each episode) would
    // give results of two versions under one's name.
    let read_before = contents(cfg);
    let mut settings: Vec<(EvalSetting, Option<Arc<Policy>>)> = vec![];
    let mut labels: Vec<(String, Row)> = vec![];
    let mut robot_name = None;
    let mut last_robot: Option<Arc<Robot>> = None;
    for task in &cfg.tasks {
        let path = cfg.checkpoints.get(task).with_context(|| format!("no DLDL checkpoint for task {task}"))?;
        let ckpt = Checkpoint::read(path)?;
        if let Some(want) = &cfg.robot {
            ensure!(ckpt.layout.robot == *want, "{} is a model of robot {}, not --robot {want}", path.display(), ckpt.layout.robot);
        }
        let robot = Arc::new(Robot::by_name(&ckpt.layout.robot)?.for_walking());
        last_robot = Some(robot.clone());
        let physics = crate::data::collect::physics(&robot, &cfg.params);
        if let Some(d) = physics.differs_from(ckpt.layout.physics) {
            log::warn!("{}: {d}", path.display());
        }
        if let Some(r) = &robot_name {
            ensure!(*r == ckpt.layout.robot, "the checkpoints are for different robots ({r}, {})", ckpt.layout.robot);
        }
        robot_name = Some(ckpt.layout.robot.clone());
        if let Some(why) = ckpt.untrained(path) {
            log::warn!("{why}: its rows score a policy as initialised");
        }
        let policy = Arc::new(Policy::from_checkpoint(&ckpt).with_context(|| format!("checkpoint {}", path.display()))?);
        // Checked before any episode, not inside each: a shard holding none wrote results
        // for a task or scene that do not exist, or a rate the policy does not act at.
        policy.check_rate(cfg.params.control_hz).with_context(|| format!("{}", path.display()))?;
        crate::eval::rollout::check_fits(&policy, &robot).with_context(|| format!("checkpoint {}", path.display()))?;
        // A model of its own task the scene lacks (a dataset imported from a log) is
        // said to be one, with what to give instead.
        crate::sim::scene::Scene::load(&cfg.scene, robot.config.nominal_height, None)?.task(task).with_context(|| {
            let own = if ckpt.layout.task == *task { format!(" ({} was trained on it: a dataset imported from a log? give one of the scene's tasks, eval --task or sweep --tasks)", path.display()) } else { String::new() };
            format!("task {task}{own}")
        })?;
        // After the task is known to be the scene's: an unknown one is an error alone.
        if ckpt.layout.task != *task {
            log::warn!("{} was trained on task {}, evaluated on {task}", path.display(), ckpt.layout.task);
        }
        let latents = if cfg.library {
            ensure!(!policy.latent_free, "{} is an AWAC (latent-free) model: it takes no latent, so it has no latent library (use --latents random, which it ignores; `dldl sweep` takes it as --awac)", path.display());
            let lib = LatentLibrary::load_for(&library_path(path), path, &ckpt).with_context(|| crate::learn::encode::how_to_encode(path, ckpt.acting_only))?;
            ensure!(!lib.episodes.is_empty(), "{}: the latent library holds no entry (encoded from an empty dataset?): encode it again, or use --latents random", library_path(path).display());
            Latents::Library(Arc::new(lib))
        } else {
            Latents::Random
        };
        let base = EvalSetting {
            robot: robot.clone(),
            scene: cfg.scene.clone(),
            task: task.clone(),
            params: cfg.params,
            steps: cfg.steps,
            evals: cfg.evals,
            seed: cfg.seed,
            cells: cfg.cells.clone(),
            execution: Execution::Baseline,
            latents,
        };
        let fused = |x: f64| Execution::Fused { x, stochastic: cfg.stochastic };
        let mut add = |row: Row, execution: Execution, policy: Option<Arc<Policy>>| {
            settings.push((EvalSetting { execution, ..base.clone() }, policy));
            labels.push((task.clone(), row));
        };
        // `dldl eval` of an AWAC checkpoint labels its rows as such.
        let kind = if ckpt.config.latent_free { RowKind::Awac } else { RowKind::Dldl };
        for &x in &cfg.xs {
            add(Row { kind, x: Some(x) }, fused(x), Some(policy.clone()));
        }
        if cfg.baseline {
            add(Row { kind: RowKind::Baseline, x: None }, Execution::Baseline, None);
        }
        if cfg.policy_only {
            let alone = if ckpt.config.latent_free { RowKind::AwacPolicyOnly } else { RowKind::PolicyOnly };
            add(Row { kind: alone, x: None }, Execution::policy_only(cfg.stochastic), Some(policy.clone()));
        }
        if let Some(awac_path) = cfg.awac.get(task) {
            let ck = Checkpoint::read(awac_path)?;
            ensure!(ck.config.latent_free, "{} is not a latent-free (AWAC) checkpoint", awac_path.display());
            if let Some(why) = ck.untrained(awac_path) {
                log::warn!("{why}: its rows score a policy as initialised");
            }
            ensure!(ck.layout.robot == ckpt.layout.robot, "{} is for robot {}, not {}", awac_path.display(), ck.layout.robot, ckpt.layout.robot);
            if let Some(d) = physics.differs_from(ck.layout.physics) {
                log::warn!("{}: {d}", awac_path.display());
            }
            let awac = Arc::new(Policy::from_checkpoint(&ck).with_context(|| format!("checkpoint {}", awac_path.display()))?);
            for &x in &cfg.xs {
                add(Row { kind: RowKind::Awac, x: Some(x) }, fused(x), Some(awac.clone()));
            }
        }
    }
    // Each (task, row) once: its entry is found by that label (a latent-free model given
    // as the DLDL checkpoint and as --awac made the AWAC rows twice, one of them hidden).
    for (i, (task, row)) in labels.iter().enumerate() {
        if labels[..i].contains(&labels[i]) {
            bail!("{task}: the row {} comes twice (a latent-free AWAC model belongs in --awac only, not also as the DLDL checkpoint)", row.label());
        }
    }
    // The files as they were read (a model trained over in the meantime would otherwise
    // be recorded as the run's); the check below holds them unchanged to the end.
    let run = last_robot.map(|r| RunOf::of(cfg, &r, &read_before));
    Ok(Prepared { cfg: cfg.clone(), settings, labels, robot_name, run, read_before })
}

impl Prepared {
    /// The episodes of `shard`, then the check that no file read changed meanwhile.
    pub fn run(self, shard: Shard, progress: &(dyn Fn() + Sync)) -> Result<SweepResult> {
        let Prepared { cfg, settings, labels, robot_name, run, read_before } = self;
        let cfg = &cfg;
        let reports = evaluate_all(&settings, shard, progress)?;
        let changed: Vec<String> = read_before.iter().zip(contents(cfg)).filter(|(a, b)| **a != *b).map(|((p, _), _)| p.display().to_string()).collect();
        ensure!(changed.is_empty(), "{} changed while the run read {}: its results would mix two versions, and are not kept; run it again", changed.join(", "), if changed.len() == 1 { "it" } else { "them" });
        Ok(SweepResult {
            robot: robot_name.unwrap_or_default(),
            evals: cfg.evals,
            steps: cfg.steps,
            seed: cfg.seed,
            cells: cfg.cells.clone(),
            latents: if cfg.library { "library" } else { "random" }.into(),
            shards: vec![format!("{}/{}", shard.part, shard.count)],
            entries: labels.into_iter().zip(reports).map(|((task, row), report)| Entry { task, row, report }).collect(),
            run,
        })
    }
}

/// Column headings of Table III.
fn task_title(task: &str) -> &str {
    match task {
        "open" => "Forward walking",
        "side" => "Side stepping",
        "sneak" => "Sneaking",
        other => other,
    }
}

impl SweepResult {
    fn tasks(&self) -> Vec<String> {
        let mut t: Vec<String> = vec![];
        for e in &self.entries {
            if !t.contains(&e.task) {
                t.push(e.task.clone());
            }
        }
        t
    }

    fn rows(&self) -> Vec<Row> {
        let mut rows: Vec<Row> = vec![];
        for e in &self.entries {
            if !rows.contains(&e.row) {
                rows.push(e.row.clone());
            }
        }
        rows
    }

    fn entry(&self, task: &str, row: &Row) -> Option<&Entry> {
        self.entries.iter().find(|e| e.task == task && e.row == *row)
    }

    /// The table in Table III's layout: rows, then per task a column per c; QD scores,
    /// then the same grid of coverage (filled share of the c^3 cells) and of mean survival.
    pub fn table(&self) -> String {
        let tasks = self.tasks();
        let mut out = String::new();
        let width = 8;
        // Wide enough for the per-task lines ("1413 / 19.9%", "l_ankle_pitch 29.2%")
        // whatever the number of c.
        let block = (width * self.cells.len()).max(24);
        // A shard's table counts what it holds, not the whole run's --evals.
        let held = self.entries.first().map_or(0, |e| e.report.records.len());
        let plural = if held == 1 { "" } else { "s" };
        let of = if self.shards.len() == 1 && self.shards[0] != "0/1" {
            format!("{held} evaluation{plural} (shard {} of a run of {})", self.shards[0], self.evals)
        } else {
            format!("{held} evaluation{plural}")
        };
        let _ = writeln!(out, "QD score (Eq. 35) of {of} per cell, {} control steps each, robot {}, latents {}", self.steps, self.robot, self.latents);
        let mut header = format!("{:<16}", "");
        for t in &tasks {
            let _ = write!(header, "| {:<block$}", task_title(t));
        }
        let mut sub = format!("{:<16}", "");
        for _ in &tasks {
            let cells: String = self.cells.iter().map(|c| format!("{:<width$}", format!("c={c}"))).collect();
            let _ = write!(sub, "| {cells:<block$}");
        }
        let _ = writeln!(out, "{header}\n{sub}");
        type Cell<'a> = &'a dyn Fn(&EvalReport, usize) -> String;
        let qd: Cell = &|r, c| r.archive(c).map(|a| format!("{:.0}", a.qd_score())).unwrap_or_default();
        let cov: Cell = &|r, c| r.archive(c).map(|a| format!("{:.3}%", 100.0 * a.coverage())).unwrap_or_default();
        for (title, cell) in [("", qd), ("coverage", cov)] {
            if !title.is_empty() {
                let _ = writeln!(out, "{title}");
            }
            for row in self.rows() {
                let mut line = format!("{:<16}", row.label());
                for t in &tasks {
                    let cells: String = self.cells.iter().map(|&c| format!("{:<width$}", self.entry(t, &row).map(|e| cell(&e.report, c)).unwrap_or_else(|| "-".into()))).collect();
                    let _ = write!(line, "| {cells:<block$}");
                }
                let _ = writeln!(out, "{line}");
            }
        }
        // One cell per task: the report's own line, or "-".
        let per_task = |out: &mut String, title: &str, cell: &dyn Fn(&EvalReport) -> Option<String>| {
            let _ = writeln!(out, "{title}");
            for row in self.rows() {
                let mut line = format!("{:<16}", row.label());
                for t in &tasks {
                    let v = self.entry(t, &row).and_then(|e| cell(&e.report)).unwrap_or_else(|| "-".into());
                    let _ = write!(line, "| {v:<block$}");
                }
                let _ = writeln!(out, "{line}");
            }
        };
        per_task(&mut out, "mean survival steps / fallback steps (share of all steps)", &|r| {
            Some(format!("{:.0} / {:.1}%", r.mean_survival(), 100.0 * r.fallbacks.steps as f64 / r.steps() as f64))
        });
        per_task(&mut out, "joint most often past its limit when falling back (share of all steps)", &|r| {
            let (joint, n) = *r.fallbacks.worst_joints(1).first()?;
            Some(format!("{} {:.1}%", short_joint(joint), 100.0 * n as f64 / r.steps() as f64))
        });
        out
    }

    /// One line per (task, row, c).
    pub fn csv(&self) -> String {
        let mut out = String::from("task,row,x,c,qd_score,filled,coverage,evals,mean_survival_steps,fallback_steps,fallback_non_finite,fallback_out_of_bounds\n");
        for e in &self.entries {
            for a in &e.report.archives {
                let _ = writeln!(
                    out,
                    "{},{},{},{},{},{},{},{},{:.1},{},{},{}",
                    e.task,
                    e.row.label(),
                    e.row.x.map(|x| x.to_string()).unwrap_or_default(),
                    a.cells,
                    a.qd_score(),
                    a.filled(),
                    a.coverage(),
                    e.report.records.len(),
                    e.report.mean_survival(),
                    e.report.fallbacks.steps,
                    e.report.fallbacks.non_finite,
                    e.report.fallbacks.out_of_bounds
                );
            }
        }
        out
    }

    pub fn save_json(&self, path: &Path) -> Result<()> {
        crate::fsutil::create_parent(path)?;
        crate::fsutil::write_atomic(path, serde_json::to_string(self)?)
    }

    pub fn load_json(path: &Path) -> Result<Self> {
        /// No walk's mean base velocity comes near it (the descriptor's box is +-0.5 m/s).
        const MAX_DESCRIPTOR_SPEED: f64 = 100.0;
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let r: SweepResult = serde_json::from_str(&text).with_context(|| format!("{}: not a `dldl eval`/`dldl sweep` result", path.display()))?;
        for e in &r.entries {
            for a in &e.report.archives {
                Archive::new(a.lower.clone(), a.upper.clone(), a.cells)
                    .ok()
                    .filter(|x| x.scores.len() == a.scores.len())
                    .with_context(|| format!("{}: archive of {} {} is malformed", path.display(), e.task, e.row.label()))?;
                // A score is the survival steps of one evaluation: 0..=steps.
                if let Some(v) = a.scores.iter().flatten().find(|v| !(v.is_finite() && (0.0..=r.steps as f64).contains(*v))) {
                    bail!("{}: archive of {} {} holds a score of {v}, not 0..={} survival steps", path.display(), e.task, e.row.label(), r.steps);
                }
            }
            // The descriptor: a mean base velocity (an edited 1e30 was merged as it was).
            if let Some(rec) = e.report.records.iter().find(|rec| !rec.velocity.iter().all(|v| v.is_finite() && v.abs() <= MAX_DESCRIPTOR_SPEED)) {
                bail!("{}: {} {} evaluation {} has mean velocity {:?}, not within {MAX_DESCRIPTOR_SPEED} m/s", path.display(), e.task, e.row.label(), rec.index, rec.velocity);
            }
        }
        Ok(r)
    }

    /// Merges shards of the same sweep (cell-wise max of the archives).
    pub fn merge(&mut self, other: &SweepResult) -> Result<()> {
        // Each setting that differs, with both values (one line for all had said only
        // that one of six did).
        let mut d = vec![];
        let mut differ = |what: &str, a: String, b: String| {
            if a != b {
                d.push(format!("{what} {a} against {b}"));
            }
        };
        differ("robot", self.robot.clone(), other.robot.clone());
        differ("evals", self.evals.to_string(), other.evals.to_string());
        differ("steps", self.steps.to_string(), other.steps.to_string());
        differ("seed", self.seed.to_string(), other.seed.to_string());
        differ("c", format!("{:?}", self.cells), format!("{:?}", other.cells));
        differ("latents", self.latents.clone(), other.latents.clone());
        ensure!(d.is_empty(), "the results are of different sweeps: {}", d.join("; "));
        match (&self.run, &other.run) {
            (Some(a), Some(b)) => {
                let d = a.differences(b);
                ensure!(d.is_empty(), "the results are of different runs: {}", d.join("; "));
            }
            (None, None) => {}
            // Written before the run's settings were: nothing to compare them by.
            _ => bail!("one of the results was written by an older dldl, which did not record its run's execution, physics and models: run that shard again"),
        }
        let settings = |r: &SweepResult| r.entries.iter().map(|e| format!("{} {}", e.task, e.row.label())).collect::<Vec<_>>();
        if settings(self) != settings(other) {
            bail!("the results hold different settings (tasks, x or rows): {} against {}", settings(self).join(", "), settings(other).join(", "));
        }
        for e in &other.entries {
            match self.entries.iter_mut().find(|m| m.task == e.task && m.row == e.row) {
                Some(m) => m.report.merge(&e.report).with_context(|| format!("{} {}", e.task, e.row.label()))?,
                None => self.entries.push(e.clone()),
            }
        }
        self.shards.extend(other.shards.iter().cloned());
        Ok(())
    }

    /// The shards held are all of one split (`k/n`, the same n) and every k is there
    /// once: otherwise the table would report fewer evaluations than it says.
    pub fn check_complete(&self) -> Result<()> {
        let parsed: Vec<Shard> = self.shards.iter().map(|s| Shard::parse(s)).collect::<Result<_>>()?;
        let Some(n) = parsed.first().map(|s| s.count) else { bail!("the results name no shard") };
        ensure!(parsed.iter().all(|s| s.count == n), "the shards are of different splits: {}", self.shards.join(", "));
        let missing: Vec<String> = (0..n).filter(|k| !parsed.iter().any(|s| s.part == *k)).map(|k| format!("{k}/{n}")).collect();
        ensure!(missing.is_empty(), "shard{} {} of the {n} missing (held: {})", if missing.len() == 1 { "" } else { "s" }, missing.join(", "), self.shards.join(", "));
        ensure!(parsed.len() == n, "a shard is held twice: {}", self.shards.join(", "));
        // Each setting holds every evaluation once, each within the episode's length:
        // a shard edited or cut would otherwise be averaged as whole.
        ensure!(!self.entries.is_empty(), "the results hold no settings");
        for e in &self.entries {
            let mut held: Vec<usize> = e.report.records.iter().map(|r| r.index).collect();
            held.sort_unstable();
            ensure!(held.iter().copied().eq(0..self.evals), "{} {}: evaluations {held:?} held, not 0..{} once each", e.task, e.row.label(), self.evals);
            if let Some(r) = e.report.records.iter().find(|r| r.survival_steps > self.steps) {
                bail!("{} {}: evaluation {} survived {} steps of an episode of {}", e.task, e.row.label(), r.index, r.survival_steps, self.steps);
            }
        }
        Ok(())
    }
}

/// A joint's name for a table cell: `left_ankle_pitch_joint` -> `l_ankle_pitch`.
fn short_joint(name: &str) -> String {
    let n = name.strip_suffix("_joint").unwrap_or(name);
    match (n.strip_prefix("left_"), n.strip_prefix("right_")) {
        (Some(rest), _) => format!("l_{rest}"),
        (_, Some(rest)) => format!("r_{rest}"),
        _ => n.to_string(),
    }
}
