//! What the panel sets and the loop reads (`Controls`), and what the loop reports
//! back (`Status`). Both sit behind a mutex: the panel writes a changed copy, the loop
//! takes a copy at the start of each control step, so a change takes effect at the
//! next step.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};

use crate::eval::Archive;

/// How the action is chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// The PoE of Phi and pi at the panel's x.
    Fused,
    /// Phi alone.
    BaselineOnly,
    /// pi alone (x -> +inf).
    PolicyOnly,
}

/// Which latent the policy is conditioned on.
#[derive(Clone, Debug, PartialEq)]
pub enum LatentChoice {
    /// Entry k of the checkpoint's latent library.
    Library(usize),
    /// z ~ U(-1, 1)^d drawn from this seed (as `dldl eval --latents random`).
    Random(u64),
    /// The library mean plus these multiples of the library's standard deviation along
    /// its principal directions.
    Manual(Vec<f32>),
}

impl LatentChoice {
    /// `random` (drawn from `seed`) or a library index, as `--latent` takes it.
    pub fn parse(text: &str, seed: u64) -> Result<Self> {
        if text == "random" {
            return Ok(Self::Random(seed));
        }
        // Digits only: `+1` as `1` would be the one signed form taken, `-0` refused.
        match text.parse() {
            Ok(k) if text.bytes().all(|b| b.is_ascii_digit()) => Ok(Self::Library(k)),
            _ => bail!("--latent {text}: expected `random` or a library index (0, 1, ...)"),
        }
    }

    pub fn describe(&self) -> String {
        match self {
            Self::Library(k) => format!("library latent {k}"),
            Self::Random(s) => format!("random latent (seed {s})"),
            Self::Manual(c) => format!("manual latent {c:.2?} (library std along its principal directions)"),
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Controls {
    pub robot: String,
    pub task: String,
    /// None: Phi alone (no policy).
    pub checkpoint: Option<PathBuf>,
    /// The baseline covariance exponent x of Sigma_Phi = exp(x) I.
    pub x: f64,
    pub mode: Mode,
    pub stochastic: bool,
    pub latent: LatentChoice,
    /// A second robot from the same start with its own latent (Fig. 1).
    pub second: Option<LatentChoice>,
    pub playing: bool,
    /// Bumped by "step": while paused, the loop's next pass runs one control step if
    /// it was bumped since the last (clicks between two passes, a millisecond apart in
    /// the window, count once: a step is not queued to fire after a reset).
    pub step_requests: u64,
    /// Bumped by "reset".
    pub reset_requests: u64,
    /// Bumped by "reset views": the viewer's layout and cameras as the lab began them,
    /// each view following its robot again (after a pan, say); the episode goes on.
    pub view_resets: u64,
    /// Simulated seconds per wall second; infinite runs as fast as it can.
    pub speed: f64,
    /// Start the next episode by itself when one ends.
    pub auto_restart: bool,
    /// Record to a .rrd file while set.
    pub record: bool,
    /// The start perturbation and random draws of the first episode (later ones count up).
    pub seed: u64,
}

/// The lab's starting x. The shipped G1 open model walks the zone for 40 s with no
/// fallback at -3.6 and at the evaluation's -2.4 with the lab's default latent; at
/// -2.4 more of its library latents fall (README, "The lab"; docs/training.md).
pub const DEFAULT_X: f64 = -3.6;

/// The starting x of the shipped models whose starting latent falls at [`DEFAULT_X`]:
/// - G1 side: at -3.6 its library latents 0-3 end 118-145 steps in, at -4.8 they walk
///   the corridor's 20 s (`dldl record --task side --latent K --x X --seconds 20`,
///   2026-12-24); the library sweep says the same;
/// - H1-2 open (the model of 2026-12-25): its starting latent, entry 3, falls at step
///   914 at -3.6 and walks the lab's 40 s at -4.8 with 11 fallback steps (`dldl record
///   --robot h1_2 --checkpoint assets/models/h1_2-open.safetensors --latent 3 --x X
///   --seconds 40`). One latent: over 10 drawn from the library `sweep` has -3.6 a
///   little ahead (1983 against 1818 steps), so this is the lab's start, not eval's.
pub const LOWER_X: f64 = -4.8;

/// The x the lab starts `robot` on `task` with: [`DEFAULT_X`], but for the shipped
/// models that fall there ([`LOWER_X`]).
pub fn starting_x(robot: &str, task: &str) -> f64 {
    match (robot, task) {
        ("g1", "side") | ("h1_2", "open") => LOWER_X,
        _ => DEFAULT_X,
    }
}

impl Controls {
    pub fn new(robot: &str, task: &str, checkpoint: Option<PathBuf>) -> Self {
        Self {
            robot: robot.into(),
            task: task.into(),
            checkpoint,
            x: starting_x(robot, task),
            mode: Mode::Fused,
            stochastic: false,
            latent: LatentChoice::Library(0),
            second: None,
            playing: true,
            step_requests: 0,
            reset_requests: 0,
            view_resets: 0,
            speed: 1.0,
            auto_restart: true,
            record: false,
            seed: 0,
        }
    }
}

impl Controls {
    /// Each robot's latent choice: robot A's, then B's when there is a second robot.
    pub fn latent_choices(&self) -> impl Iterator<Item = &LatentChoice> {
        std::iter::once(&self.latent).chain(self.second.as_ref())
    }
}

/// One robot's state as the panel shows it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RobotStatus {
    pub name: String,
    pub latent: Vec<f32>,
    /// Phi's mean weight in the last executed action (1: all Phi).
    pub phi_share: f64,
    /// The last step executed Phi's action (the fused one was unusable).
    pub fell_back: bool,
    pub fallback_steps: u64,
    pub survival_steps: u64,
    /// Why the episode ended, once it has.
    pub ending: Option<String>,
    /// The episode's mean world-frame base velocity so far (its QD descriptor).
    pub velocity: [f64; 3],
    /// How the robot's last finished episode went: survival steps and its ending.
    pub last_episode: Option<String>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Status {
    pub sim_time: f64,
    /// The length of an episode (s).
    pub episode_seconds: f64,
    pub episode_steps: u64,
    /// Control steps since the lab started (all episodes).
    pub session_steps: u64,
    pub episodes: u64,
    /// Simulated seconds per wall second over the last two seconds of play at the
    /// speed set now (`sim_loop::SHOWN_RATE_WINDOWS`).
    pub real_time_factor: f64,
    /// The viewer is sent the rows of one step in this many (`sim_loop::viewer_stride`).
    pub viewer_stride: u64,
    pub robots: Vec<RobotStatus>,
    /// What is loaded: checkpoint and library, or why not.
    pub model: String,
    /// The library's entries, labelled with their gait styles (empty without one).
    pub library: Vec<String>,
    /// The entry the "library" button picks: `lab::default_latent`.
    pub default_entry: usize,
    pub latent_dim: usize,
    /// Principal directions available for manual latents.
    pub manual_axes: usize,
    pub recording: Option<PathBuf>,
    /// The recordings written this session, the last one last.
    pub saved: Vec<PathBuf>,
    /// The session's QD archive (c = 10) over every finished episode of both robots,
    /// since the robot, task or checkpoint last changed (episodes of two robots, zones or
    /// models in one archive would score nothing in particular).
    pub archive: Archive,
    /// What the archive holds episodes of: "g1 open, g1-open.safetensors".
    pub archive_of: String,
    /// What paused the loop; cleared when play is pressed again.
    pub error: Option<String>,
    /// Why the checkpoint did not load (the loop runs Phi alone); cleared by the next load.
    pub model_error: Option<String>,
    /// Why the record toggle's file could not be made (the toggle turns itself off) or
    /// closed; the loop runs on. Cleared when a file starts.
    pub record_error: Option<String>,
    /// Recordings that could not be closed, left as `.partial`s (the lab's exit names them).
    pub unclosed: Vec<PathBuf>,
    /// Why a robot's latent choice could not be used (it keeps its latent, or starts
    /// with a zero latent); cleared once every robot's choice applies.
    pub latent_error: Option<String>,
    /// Something the loop runs on regardless (a checkpoint of another robot, a model
    /// trained on other physics), shown apart from errors.
    pub warning: Option<String>,
}

impl Default for Status {
    fn default() -> Self {
        Self {
            sim_time: 0.0,
            episode_seconds: 0.0,
            episode_steps: 0,
            session_steps: 0,
            episodes: 0,
            real_time_factor: 0.0,
            viewer_stride: 1,
            robots: vec![],
            model: String::new(),
            library: vec![],
            default_entry: 0,
            latent_dim: 0,
            manual_axes: 0,
            recording: None,
            saved: vec![],
            archive: Archive::velocity(SESSION_CELLS),
            archive_of: String::new(),
            error: None,
            model_error: None,
            latent_error: None,
            record_error: None,
            unclosed: vec![],
            warning: None,
        }
    }
}

/// Cells per dimension of the session archive.
pub const SESSION_CELLS: usize = 10;

/// Locks a shared value; a panicked holder leaves data that is still whole (plain
/// values), so take it rather than propagate the poison.
pub fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Checkpoints for `robot` and `task` that the panel offers: the shipped models and
/// those under `checkpoints/`.
pub fn find_checkpoints(robot: &str, task: &str) -> Vec<PathBuf> {
    let mut found = vec![];
    for dir in [crate::lab::models_dir(), PathBuf::from("checkpoints")] {
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        let mut here: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
                name.starts_with(&format!("{robot}-{task}")) && name.ends_with(".safetensors")
            })
            .collect();
        here.sort();
        found.extend(here);
    }
    found
}

/// The checkpoint the lab starts with for `robot` and `task`: the shipped model if
/// there is one.
pub fn default_checkpoint(robot: &str, task: &str) -> Option<PathBuf> {
    let p = crate::lab::models_dir().join(format!("{robot}-{task}.safetensors"));
    p.exists().then_some(p)
}

/// A checkpoint the lab was pointed at must exist (an error naming it otherwise).
pub fn check_exists(path: &std::path::Path) -> Result<()> {
    std::fs::metadata(path).map(|_| ()).with_context(|| format!("checkpoint {} not found", path.display()))
}
