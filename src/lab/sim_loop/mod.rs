//! The lab's simulation-and-inference loop: one or two fused rollouts
//! (`eval::Rollout`, the loop `dldl eval` scores) stepped under the panel's
//! controls, logged to the viewer (and to a file while recording), with the session's
//! QD archive. It runs in its own thread ([`SimLoop::run`]); [`SimLoop::tick`] is one
//! pass (apply the controls, maybe one control step), which tests call directly.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use rerun::RecordingStream;

use super::controls::{lock, Controls, LatentChoice, Mode, RobotStatus, Status};
use super::model::Model;
use crate::eval::{Execution, Rollout};
use crate::robot::Robot;
use crate::sim::SimParams;
use crate::viz::paths;
use crate::viz::session::RolloutFrame;
use crate::viz::{FileLog, Layout};

mod logging;

use logging::{record_failed, Held, Logger, Output, Steps, HANDOFF_EVERY};
pub use logging::{viewer_stride, VIEWER_RATE};

/// Opens a viewer recording named by its first argument, laid out as the second says
/// (one per robot/task/second-robot layout: a new layout starts a new recording rather
/// than clearing an old one).
pub type OpenViewer = Box<dyn FnMut(&str, Layout) -> Result<RecordingStream> + Send>;

/// The panel's rate is over the last this many half-second windows at the speed set:
/// over one it read up to a tenth above the set speed while the pacing caught up a
/// slow frame.
pub const SHOWN_RATE_WINDOWS: usize = 4;

/// Where the loop thread's wall time went, accumulated over the session (what
/// `dldl bench lab` reports: logging that overlaps the physics costs the loop nothing).
#[derive(Clone, Copy, Debug, Default)]
pub struct LoopTimes {
    /// Stepping the rollouts.
    pub physics: Duration,
    /// Handing steps to the logging thread and waiting for it to give the outputs back.
    pub handoff: Duration,
    /// Logging on the loop thread itself: drains and [`SimLoop::flush`].
    pub logging_here: Duration,
}

pub struct SimLoop {
    pub controls: Arc<Mutex<Controls>>,
    pub status: Arc<Mutex<Status>>,
    /// Where the record toggle writes (default `recordings/`).
    pub recordings: PathBuf,
    applied: Option<Controls>,
    scene: PathBuf,
    params: SimParams,
    episode_seconds: f64,
    model: Option<Model>,
    robots: Vec<(String, Arc<Robot>)>,
    pub rollouts: Vec<Rollout>,
    /// Steps two robots side by side ([`step_rollouts`]).
    pool: Option<rayon::ThreadPool>,
    /// Steps not handed to the logging thread yet; logged by [`Self::drain`] before
    /// anything else touches the streams.
    pending: Steps,
    /// The viewer's loggers' names (the outputs may be with the logging thread).
    names: Vec<String>,
    /// The task's camera for the views (`viz::Eye::of_task`).
    eye: Option<crate::viz::Eye>,
    open_viewer: OpenViewer,
    viewer: Option<Output>,
    /// The record toggle's file and its loggers.
    file: Option<(Output, FileLog)>,
    /// A simulated second has passed since the file was last flushed: the next
    /// hand-off takes the flush to the logging thread.
    file_flush_due: bool,
    /// Started on the first step that logs.
    logger: Option<Logger>,
    /// Rollouts whose outcome is already in the session archive (kept in the status).
    scored: Vec<bool>,
    /// Per robot, how its last finished episode went (the panel shows it while the
    /// next runs); cleared with a new layout.
    last_episodes: Vec<Option<String>>,
    episode_seed: u64,
    episodes: u64,
    session_steps: u64,
    /// The `lab_step` timeline's time: one per control step, and one more for each
    /// episode started in a recording that goes on (its start pose has a time of its
    /// own, after the last step of the episode before).
    lab_step: u64,
    /// A new layout (robots, zone) failed to start: the next episode opens it.
    layout_owed: bool,
    /// Step requests already served.
    steps_served: u64,
    /// The window over which the real-time factor is measured.
    rtf_window: (Instant, u64),
    rtf: f64,
    /// The last windows' (steps, wall seconds) at the speed set now, for the rate shown.
    rate_windows: VecDeque<(u64, f64)>,
    pub times: LoopTimes,
    /// How often at most steps go to the logging thread ([`HANDOFF_EVERY`]).
    pub handoff_every: Duration,
    /// Robot steps a wall second the viewer is to be sent the rows of
    /// ([`viewer_stride`]; `None`, the default: every step). The window sets
    /// [`VIEWER_RATE`]; the record toggle's file always takes every step.
    pub viewer_rate: Option<f64>,
    viewer_stride: u64,
    /// A model loaded already, taken by the first load of its checkpoint.
    pub preloaded: Option<Model>,
    /// How long the record toggle's file may go without growing while the loop waits
    /// for the logging thread, before the logging is given up ([`Self::reclaim`];
    /// `viz::FLUSH_STALL_TIMEOUT`).
    pub logging_stall: Duration,
}

impl SimLoop {
    pub fn new(controls: Arc<Mutex<Controls>>, scene: PathBuf, params: SimParams, episode_seconds: f64, open_viewer: OpenViewer) -> Self {
        let status = Arc::new(Mutex::new(Status::default()));
        Self {
            controls,
            status,
            recordings: PathBuf::from("recordings"),
            applied: None,
            scene,
            params,
            episode_seconds,
            model: None,
            robots: vec![],
            rollouts: vec![],
            pool: None,
            pending: vec![],
            names: vec![],
            eye: None,
            open_viewer,
            viewer: None,
            file: None,
            logger: None,
            scored: vec![],
            last_episodes: vec![],
            episode_seed: 0,
            episodes: 0,
            session_steps: 0,
            lab_step: 0,
            layout_owed: false,
            steps_served: 0,
            rtf_window: (Instant::now(), 0),
            rtf: 0.0,
            rate_windows: VecDeque::new(),
            times: LoopTimes::default(),
            file_flush_due: false,
            handoff_every: HANDOFF_EVERY,
            viewer_rate: None,
            viewer_stride: 1,
            preloaded: None,
            logging_stall: crate::viz::FLUSH_STALL_TIMEOUT,
        }
    }

    /// The episode's simulated time: the longest-running robot's (one that ended
    /// leaves the other to run on).
    pub fn sim_time(&self) -> f64 {
        self.rollouts.iter().map(|r| r.ep.sim.time()).fold(0.0, f64::max)
    }

    pub fn session_steps(&self) -> u64 {
        self.session_steps
    }

    /// The last time logged on the `lab_step` timeline.
    pub fn lab_step(&self) -> u64 {
        self.lab_step
    }

    /// One pass: apply what changed in the controls, then run one control step if
    /// playing (or a step was asked for). Returns whether a step ran. An error pauses
    /// the loop and shows in the status, as in the window.
    pub fn tick(&mut self) -> Result<bool> {
        self.pass_or_pause(true)
    }

    /// [`Self::tick`]; with `due` false a playing loop only applies the controls (the
    /// pacing says the next step is not due yet).
    fn pass(&mut self, due: bool) -> Result<bool> {
        let c = lock(&self.controls).clone();
        if self.applied.as_ref().is_some_and(|p| (p.playing, p.speed) != (c.playing, c.speed)) {
            self.restart_rate();
        }
        let resumed = c.playing && self.applied.as_ref().is_some_and(|p| !p.playing);
        if resumed {
            // Play after a pause: what paused it has been seen (if it still holds, it
            // pauses the loop again and shows again).
            lock(&self.status).error = None;
        }
        let logged = match self.apply(&c) {
            Ok(logged) => logged,
            Err(e) => {
                // Not retried on every pass (the error would flicker and the model reload
                // each millisecond): these controls count as applied, nothing runs, and
                // the next change, reset or play tries again. The record toggle counts as
                // applied only if a file is open (the error may have come between closing
                // the old one and starting the new): otherwise the next pass starts one.
                let record = self.file.is_some();
                self.applied = Some(Controls { record, ..c });
                self.rollouts.clear();
                return Err(e);
            }
        };
        // Served here whatever follows (but a pass that leaves its step to the next, below):
        // a request is not kept to fire after a reset.
        let requested = c.step_requests > self.steps_served;
        let served_before = std::mem::replace(&mut self.steps_served, c.step_requests);
        // Steps that failed to log while the controls applied pause the loop; the
        // episode stays where it is.
        logged?;
        if self.rollouts.is_empty() {
            // After an error: play tries again.
            if c.playing {
                self.start_episode(&c, true)?;
            } else {
                self.publish_if_rate_due();
            }
            return Ok(false);
        }
        let over = self.rollouts.iter().all(|r| r.is_over());
        if over {
            // Paused, a step asked for on an ended episode starts the next (it is not
            // kept for after a reset).
            // Play pressed on an ended episode starts the next too.
            if (c.auto_restart && c.playing) || (requested && !c.playing) || resumed {
                self.episode_seed = self.episode_seed.wrapping_add(1);
                self.start_episode(&c, false)?;
            } else {
                if c.playing {
                    // Over, with no restart: the lab pauses (the panel then offers play
                    // and step, either of which starts the next episode).
                    self.pause();
                }
                // The episode's last steps and series go out, as when paused.
                self.drain(Held::Due)?;
                self.publish_if_rate_due();
            }
            return Ok(false);
        }
        if !((c.playing && due) || (requested && !c.playing)) {
            // Idle: the last step goes out now rather than with the next one (its series
            // once due).
            self.drain(Held::Due)?;
            self.publish_if_rate_due();
            return Ok(false);
        }
        // A change made while this pass applied the controls (a model load or a viewer
        // opening can take seconds), a pause among them, is not a step late: the next
        // pass applies it, then steps (a step asked for stays asked for).
        if self.applied.as_ref() != Some(&*lock(&self.controls)) {
            if requested {
                self.steps_served = served_before;
            }
            return Ok(false);
        }
        self.step()?;
        if !c.playing {
            self.drain(Held::All)?;
        }
        Ok(true)
    }

    fn step(&mut self) -> Result<()> {
        let t0 = Instant::now();
        let stepped = step_rollouts(&mut self.rollouts, &mut self.pool)?;
        self.session_steps += 1;
        self.lab_step += 1;
        self.times.physics += t0.elapsed();
        let mut frames = vec![];
        // One robot's failed step does not lose the other's: it is logged and scored,
        // then the error pauses the loop.
        let mut failed = None;
        for ((i, r), s) in self.rollouts.iter_mut().enumerate().zip(stepped) {
            let name = self.names.get(i).map_or("a robot", |n| n.as_str());
            let s = match s {
                None => continue,
                Some(Ok((s, policy_failed))) => {
                    // The physics stepped (with Phi's action): logged, its event saying why.
                    if let Some(e) = policy_failed {
                        failed = failed.or(Some(e.context(format!("{name}'s control step failed"))));
                    }
                    s
                }
                Some(Err(e)) => {
                    failed = failed.or(Some(e.context(format!("{name}'s control step failed"))));
                    continue;
                }
            };
            frames.push((i, RolloutFrame::of(r, s)));
        }
        // Scored once over, a step that failed after the physics moved included.
        for (i, (r, scored)) in self.rollouts.iter().zip(self.scored.iter_mut()).enumerate() {
            if r.is_over() && !*scored {
                let out = r.outcome();
                let ending = r.ep_ending();
                let how = ending.as_ref().map_or_else(|| out.ending.clone(), |e| e.describe());
                if let Some(last) = self.last_episodes.get_mut(i) {
                    *last = Some(last_episode_line(out.survival_steps, ending.as_ref(), &how, r.ep.sim.time()));
                }
                // As eval: no alive step, no descriptor to file. One that cannot be
                // filed (a blown-up step's NaN velocity) is an error after the step is
                // logged: returned here, it had lost the step, its fall event with it.
                if out.survival_steps > 0 {
                    if let Err(e) = lock(&self.status).archive.add(&out.velocity, out.survival_steps as f64) {
                        let name = self.names.get(i).map_or("a robot", |n| n.as_str());
                        failed = failed.or(Some(e.context(format!("{name}'s episode could not be scored"))));
                    }
                }
                *scored = true;
            }
        }
        if self.rollouts.iter().all(|r| r.is_over()) {
            self.episodes += 1;
        }
        // Logged while the next steps run, when anything is logged at all.
        let enabled = |o: &Output| o.rec().is_some_and(|r| r.is_enabled());
        let busy = self.logger.as_ref().is_some_and(|l| l.busy);
        let logging = busy || self.viewer.as_ref().is_some_and(enabled) || self.file.as_ref().is_some_and(|(o, _)| enabled(o));
        // Flush the file once per simulated second, so a killed lab leaves a readable
        // file: on the logging thread, after the steps it takes with it, and not
        // waited for (`viz::flush_regularly`).
        if self.file.is_some() && self.session_steps.is_multiple_of(self.params.control_hz.round().max(1.0) as u64) {
            self.file_flush_due = true;
        }
        // A logging error after this step is taken and scored: only the log missed it.
        let logged = if logging && !frames.is_empty() {
            self.pending.push((frames, self.lab_step));
            self.hand_off()
        } else {
            Ok(())
        };
        self.publish();
        if let Some(e) = failed {
            return Err(e);
        }
        logged
    }

    /// Applies changed controls: a new robot, task, checkpoint, reset or second robot
    /// restarts the episode; x, mode and latents change the running rollouts. An error
    /// is controls that could not be applied (the loop then has no rollouts); `Ok(Err)`
    /// is steps that failed to log on the way (the file closed or the views reset),
    /// with the controls applied and the episode kept.
    fn apply(&mut self, given: &Controls) -> Result<Result<()>> {
        let prev = self.applied.clone();
        let mut c = given;
        let changed = |f: &dyn Fn(&Controls) -> bool| prev.as_ref().is_none_or(f);
        let layout = changed(&|p| p.robot != c.robot || p.task != c.task || p.second.is_some() != c.second.is_some());
        // A new robot too: a model refused for the old robot (another robot's) may fit
        // the new one under the same path, and its warnings are the new pair's.
        let model = changed(&|p| p.checkpoint != c.checkpoint || p.robot != c.robot);
        let reset = changed(&|p| p.reset_requests != c.reset_requests || p.seed != c.seed);
        // The session archive is of one robot, zone and model; x and the latents, what
        // the session explores, go on filling it. Named once the model is loaded (below).
        let new_archive = changed(&|p| p.robot != c.robot || p.task != c.task || p.checkpoint != c.checkpoint);
        // A new layout is sent with the new recording anyway.
        let views = changed(&|p| p.view_resets != c.view_resets) && !layout;
        // A new layout starts a new file: the old one is closed first, so it gets
        // nothing of the new robots.
        let refile = changed(&|p| p.record != c.record) || (layout && c.record);
        // A file that cannot be closed is reported beside the toggle (and kept there
        // when the next one starts in this pass); the loop runs on. Steps that failed
        // to log pause it, as any logging error does, once the controls are applied:
        // the log missed them, the episode goes on.
        let mut close_failed = false;
        let mut logged = Ok(());
        if refile {
            let closed;
            (logged, closed) = self.stop_file();
            if let Err(e) = closed {
                record_failed(&self.status, e);
                close_failed = true;
            }
        }
        let moved;
        if model {
            let entry = |st: &Status| (st.default_entry, st.library.len());
            let (k0, n0) = entry(&lock(&self.status));
            self.load_model(c);
            let (k, n) = entry(&lock(&self.status));
            // B's entry is the one after A's (`panel::other_entry`).
            let after = |k: usize, n: usize| LatentChoice::Library(if n > 1 { (k + 1) % n } else { k });
            // A latent on the entry the old model starts on moves to the new model's,
            // as x moves to the zone's start (an entry picked elsewhere stays); B on
            // the entry after it moves to the one after A's new one, and B never stays
            // on the entry A moves to.
            if prev.is_some() && c.latent == LatentChoice::Library(k0) && k != k0 {
                let second = match &c.second {
                    Some(b) if (*b == after(k0, n0) || *b == LatentChoice::Library(k)) && n > 1 => Some(after(k, n)),
                    b => b.clone(),
                };
                {
                    // Unless the panel changed them while the model loaded: that pick is
                    // newer, and the next pass applies it.
                    // (B's move follows A's: with A picked anew, B stays as it is.)
                    let mut shared = lock(&self.controls);
                    if shared.latent == c.latent {
                        shared.latent = LatentChoice::Library(k);
                        if shared.second == c.second {
                            shared.second = second.clone();
                        }
                    }
                }
                moved = Controls { latent: LatentChoice::Library(k), second, ..c.clone() };
                c = &moved;
            }
        }
        if new_archive {
            // Named for what loaded: a checkpoint refused or failed to load runs Phi alone.
            let model = self.model.as_ref().and_then(|m| m.path.file_name()).map_or("Phi alone".to_string(), |n| n.to_string_lossy().to_string());
            let mut st = lock(&self.status);
            st.archive = crate::eval::archive::Archive::velocity(super::controls::SESSION_CELLS);
            st.archive_of = format!("{} {}, {model}", c.robot, c.task);
        }
        if layout || model || reset {
            if changed(&|p| p.seed != c.seed) {
                self.episode_seed = c.seed;
            }
            self.start_episode(c, layout)?;
            // A load, a new recording or an ended episode's idle before is not the
            // play's rate (an episode that restarts by itself goes on counting).
            self.restart_rate();
        } else if prev.as_ref() != Some(c) {
            let mut latent_error = None;
            // The layout is unchanged: one rollout per latent choice.
            for (r, choice) in self.rollouts.iter_mut().zip(c.latent_choices()) {
                r.execution = execution(c, self.model.is_some());
                if let Some(m) = &self.model {
                    // A latent that cannot be had leaves the robot on the one it has.
                    match m.latent(choice) {
                        Ok(z) => r.latent = z,
                        Err(e) => latent_error = latent_error.or(Some(format!("{e:#}"))),
                    }
                }
            }
            lock(&self.status).latent_error = latent_error;
        }
        // With no rollouts (after an error) the file waits for the episode that play
        // starts, so that it gets that episode's layout.
        // Not if the toggle turned itself off in this pass (the file closed above could
        // not be written: a second one would fail alike, and clear the message why).
        if refile && c.record && lock(&self.controls).record && !self.rollouts.is_empty() {
            match self.start_file(c) {
                Ok(()) if !close_failed => lock(&self.status).record_error = None,
                Ok(()) => {}
                Err(e) => {
                    // Not recording: why beside the toggle, then the toggle off (the panel
                    // reads the controls first); the loop runs on.
                    record_failed(&self.status, e);
                    lock(&self.controls).record = false;
                }
            }
        }
        if views {
            // The logging thread may hold the viewer's output: take it back first. Its
            // job's error and the layout's are logging errors, as above.
            logged = logged.and(self.reclaim(true));
            if let Some(rec) = self.viewer.as_ref().and_then(|v| v.rec()) {
                logged = logged.and(crate::viz::send_layout(rec, self.layout(&self.names)).context("cannot reset the views"));
            }
        }
        if prev.as_ref() != Some(c) {
            self.publish();
        }
        // The record toggle counts as applied only with a file open: one that waits
        // for an episode starts on the pass after it.
        self.applied = Some(Controls { record: self.file.is_some(), ..c.clone() });
        Ok(logged)
    }

    fn load_model(&mut self, c: &Controls) {
        // A robot that fails to load is reported when the episode starts.
        let robot = self.robot(&c.robot).ok();
        self.model = None;
        // The last episodes were the old model's.
        self.last_episodes.clear();
        // Loaded before the status is locked: the panel reads it every frame.
        let loaded = match (self.preloaded.take(), c.checkpoint.as_deref()) {
            (Some(m), Some(p)) if m.path == p => Ok(Some(m)),
            (_, p) => p.map(Model::load).transpose(),
        };
        let mut st = lock(&self.status);
        (st.model_error, st.warning) = (None, None);
        match loaded {
            Ok(Some(m)) if m.robot != c.robot => {
                st.warning = Some(format!("{} is a {} checkpoint; running Phi alone on {}", m.path.display(), m.robot, c.robot));
                st.model = "none".into();
            }
            Ok(m) => {
                st.model = m.as_ref().map_or("none: Phi alone".into(), |m| m.describe());
                // Shown in the panel; the model still acts.
                if let (Some(m), Some(r)) = (&m, &robot) {
                    let said: Vec<String> = m.untrained.iter().cloned().chain(m.warn_if_physics_differs(r, &self.params)).collect();
                    st.warning = (!said.is_empty()).then(|| said.join("; "));
                }
                self.model = m;
            }
            Err(e) => {
                // Said on the terminal too: the window may not be where the user looks.
                eprintln!("error: {e:#} (the lab runs Phi alone)");
                st.model_error = Some(format!("{e:#}"));
                st.model = "none".into();
            }
        }
        let lib = self.model.as_ref().and_then(|m| m.map.as_ref());
        st.library = lib.map(|m| m.labels.clone()).unwrap_or_default();
        st.default_entry = crate::lab::default_latent(self.model.as_ref().and_then(|m| m.library.as_ref()));
        st.manual_axes = lib.map_or(0, |m| m.axes.len().min(MANUAL_AXES));
        st.latent_dim = self.model.as_ref().map_or(0, |m| m.policy.latent_dim);
    }

    fn robot(&mut self, name: &str) -> Result<Arc<Robot>> {
        if let Some((_, r)) = self.robots.iter().find(|(n, _)| n == name) {
            return Ok(r.clone());
        }
        let r = Arc::new(Robot::by_name(name)?.for_walking());
        self.robots.push((name.to_string(), r.clone()));
        Ok(r)
    }

    /// Both robots from the task's start (perturbed by the episode seed); with
    /// `new_layout`, in a new viewer recording.
    fn start_episode(&mut self, c: &Controls, new_layout: bool) -> Result<()> {
        // A new layout whose start failed is still owed: a reset or a model change
        // after it would otherwise log the new robots into the old layout's recording.
        let new_layout = new_layout || self.layout_owed;
        self.layout_owed = new_layout;
        self.drain(Held::All)?;
        if new_layout {
            self.last_episodes.clear();
        }
        // One entry per robot of this layout (a new model cleared them all).
        self.last_episodes.resize(c.latent_choices().count(), None);
        let robot = self.robot(&c.robot)?;
        let mut rollouts = vec![];
        let mut latent_error = None;
        for choice in c.latent_choices() {
            let mut r = Rollout::new(&robot, &self.scene, &c.task, self.params, self.episode_seconds, self.episode_seed)?;
            if let Some(m) = &self.model {
                let z = match m.latent(choice) {
                    Ok(z) => z,
                    Err(e) => {
                        latent_error = latent_error.or(Some(format!("{e:#}")));
                        vec![0.0; m.policy.latent_dim]
                    }
                };
                r = r.with_policy(m.policy.clone(), z, execution(c, true))?;
            }
            rollouts.push(r);
        }
        lock(&self.status).latent_error = latent_error;
        let names: Vec<String> = (0..rollouts.len()).map(|i| if i == 0 { robot.config.name.clone() } else { paths::second_robot(&robot.config.name) }).collect();
        // The task's camera, for each robot's view (they start alike).
        self.eye = rollouts.first().and_then(|r| r.ep.sim.scene.as_ref()?.task(&c.task).ok().and_then(crate::viz::Eye::of_task));
        // In a recording that goes on, the start pose gets a lab step of its own: at the
        // last one it would hide the episode before's last step there.
        let goes_on = (self.viewer.as_ref().and_then(|v| v.rec()).is_some() && !new_layout) || self.file.is_some();
        if goes_on && self.lab_step > 0 {
            self.lab_step += 1;
        }
        let viewer = match self.viewer.as_ref().and_then(|v| v.rec()) {
            Some(rec) if !new_layout => self.loggers(&rec.clone(), &robot, &rollouts, &names, false, &[])?,
            _ => {
                let layout = self.layout(&names);
                let rec = (self.open_viewer)(&format!("lab {} {}", c.robot, c.task), layout)?;
                self.loggers(&rec, &robot, &rollouts, &names, true, &[])?
            }
        };
        // Its stride is set before anything is logged to it (`thin_viewer`).
        self.viewer = Some(Output { logs: viewer, ..Output::default() });
        self.layout_owed = false;
        self.names = names.clone();
        if let Some(rec) = self.file.as_ref().map(|(_, f)| f.rec.clone()) {
            // A file begun with no rollout (after an error) has no scene or shapes yet.
            let header = self.file.as_ref().is_some_and(|(o, _)| o.logs.is_empty());
            let logs = self.loggers(&rec, &robot, &rollouts, &names, header, &[])?;
            if let Some((o, _)) = &mut self.file {
                o.logs = logs;
            }
        }
        self.scored = vec![false; rollouts.len()];
        self.rollouts = rollouts;
        self.publish();
        Ok(())
    }

    /// The layout of the views of robots `names`, each camera starting at the task's.
    fn layout(&self, names: &[String]) -> Layout {
        crate::viz::lab::blueprint(names, self.eye)
    }

    /// [`Self::publish`] once the rate's window is over, with no step to do it: paused,
    /// the panel's rate falls to 0x and the viewer's "1 step in k" goes (within half a
    /// second: the pause restarts the rate).
    fn publish_if_rate_due(&mut self) {
        if self.rtf_window.0.elapsed().as_secs_f64() >= 0.5 {
            self.publish();
        }
    }

    /// The rate is measured afresh from now: the speed was changed, play or pause
    /// pressed, or a model, layout or reset applied.
    fn restart_rate(&mut self) {
        self.rtf_window = (Instant::now(), self.session_steps);
        self.rate_windows.clear();
    }

    /// Copies the loop's state into the shared status.
    fn publish(&mut self) {
        let (t0, s0) = self.rtf_window;
        let wall = t0.elapsed().as_secs_f64();
        if wall >= 0.5 {
            let steps = self.session_steps - s0;
            self.rtf = steps as f64 / self.params.control_hz / wall;
            self.rtf_window = (Instant::now(), self.session_steps);
            if self.rate_windows.len() == SHOWN_RATE_WINDOWS {
                self.rate_windows.pop_front();
            }
            self.rate_windows.push_back((steps, wall));
            // The robots still stepping: one that ended leaves the other to run alone.
            let stepping = self.rollouts.iter().filter(|r| !r.is_over()).count().max(1);
            self.viewer_stride = viewer_stride(self.viewer_rate, self.rtf * self.params.control_hz * stepping as f64);
        }
        let mut st = lock(&self.status);
        st.viewer_stride = self.viewer_stride;
        st.sim_time = self.sim_time();
        st.episode_seconds = self.episode_seconds;
        st.episode_steps = self.rollouts.iter().map(|r| r.ep.steps).max().unwrap_or(0);
        st.session_steps = self.session_steps;
        st.episodes = self.episodes;
        // The windows and the one under way, once it is long enough to say something.
        let (t0, s0) = self.rtf_window;
        let now = (self.session_steps - s0, t0.elapsed().as_secs_f64());
        let current = (now.1 >= 0.1).then_some(now);
        let (steps, wall) = self.rate_windows.iter().copied().chain(current).fold((0, 0.0), |(n, w), (dn, dw)| (n + dn, w + dw));
        st.real_time_factor = if wall > 0.0 { steps as f64 / self.params.control_hz / wall } else { 0.0 };
        let names = &self.names;
        st.robots = self
            .rollouts
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let o = r.outcome();
                RobotStatus {
                    name: names.get(i).cloned().unwrap_or_default(),
                    latent: r.latent.clone(),
                    phi_share: r.last_phi_share,
                    fell_back: r.last_fell_back,
                    fallback_steps: o.fallbacks.total(),
                    survival_steps: o.survival_steps,
                    ending: r.is_over().then(|| o.ending.clone()),
                    velocity: o.velocity,
                    last_episode: self.last_episodes.get(i).cloned().flatten(),
                }
            })
            .collect();
    }

    /// Runs until `stop`, pacing control steps at the panel's speed against the wall
    /// clock (never catching up more than a quarter second it fell behind). An error
    /// pauses the loop and shows in the status.
    pub fn run(mut self, stop: Arc<AtomicBool>) -> Result<()> {
        let mut clock = (Instant::now(), self.session_steps);
        let mut last_speed = f64::NAN;
        while !stop.load(Ordering::Relaxed) {
            let (playing, speed) = {
                let c = lock(&self.controls);
                (c.playing, c.speed)
            };
            if !playing || speed != last_speed {
                clock = (Instant::now(), self.session_steps);
                last_speed = speed;
            }
            let due = if speed.is_finite() {
                clock.1 as f64 + clock.0.elapsed().as_secs_f64() * speed * self.params.control_hz
            } else {
                f64::INFINITY
            };
            if playing && (self.session_steps as f64) < due {
                if due - self.session_steps as f64 > 0.25 * speed * self.params.control_hz {
                    clock = (Instant::now(), self.session_steps);
                }
                // An error is shown in the panel. Nothing to run (the episode over, not
                // restarting) must not spin a core the window needs.
                if !self.pass_or_pause(true).unwrap_or(false) {
                    std::thread::sleep(Duration::from_millis(1));
                }
            } else {
                let _ = self.pass_or_pause(false);
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        let (drained, closed) = self.stop_file();
        closed.and(drained)
    }

    /// A pass whose error pauses the loop (and is shown) instead of ending it.
    fn pass_or_pause(&mut self, due: bool) -> Result<bool> {
        self.pass(due).inspect_err(|e| {
            // The error before the pause: the panel reads the controls, then the status.
            // Said on the terminal too, once (it pauses): a scripted run has no panel.
            eprintln!("error: {e:#} (the lab paused)");
            lock(&self.status).error = Some(format!("{e:#}"));
            self.pause();
        })
    }

    /// The loop pauses itself: in the shared controls, and as applied, so that the next
    /// play (even one before the next pass) is seen as one.
    fn pause(&mut self) {
        lock(&self.controls).playing = false;
        if let Some(a) = &mut self.applied {
            a.playing = false;
        }
    }
}

/// The panel's line on an ended episode: the steps survived, as eval scores them; one
/// that ended early ended on the step after them, at `at` (s), the time its event
/// names (the panel said 94 steps beside an event at step 95's time; the events view's
/// step column is the lab's, which runs on across episodes).
fn last_episode_line(survival_steps: u64, ending: Option<&crate::control::episode::Ending>, how: &str, at: f64) -> String {
    use crate::control::episode::Ending;
    match ending {
        Some(Ending::Fall(_) | Ending::Contact) => format!("{survival_steps} steps survived, then {how} at t = {at:.2} s"),
        _ => format!("{survival_steps} steps, {how}"),
    }
}

/// One rollout's step (`Rollout::step_kept`: with the policy's error, when it failed in
/// a step the physics took), `None` when it was already over.
pub type StepResult = Option<Result<(crate::eval::RolloutStep, Option<anyhow::Error>)>>;

/// One control step of every rollout not over; two step side by side on two cores, on
/// `pool` (made on first use, by the calling thread).
///
/// The pool is the loop's own, not rayon's global one: its threads take the nice value
/// of the thread that makes them, the window's sim thread (nice 10), so two robots at
/// full speed yield to the UI and the rasterizer as one does. The viewer's work on the
/// global pool keeps the UI's priority.
pub fn step_rollouts(rollouts: &mut [Rollout], pool: &mut Option<rayon::ThreadPool>) -> Result<Vec<StepResult>> {
    if rollouts.len() > 1 {
        use rayon::prelude::*;
        let pool = match pool {
            Some(p) => p,
            None => pool.insert(
                rayon::ThreadPoolBuilder::new().num_threads(rollouts.len()).thread_name(|i| format!("lab-sim-{i}")).build().context("cannot start the threads that step two robots")?,
            ),
        };
        Ok(pool.install(|| rollouts.par_iter_mut().map(|r| (!r.is_over()).then(|| r.step_kept())).collect()))
    } else {
        Ok(rollouts.iter_mut().map(|r| (!r.is_over()).then(|| r.step_kept())).collect())
    }
}

/// Principal directions the panel offers sliders for.
pub const MANUAL_AXES: usize = 4;

/// The execution the controls ask for (Phi alone without a policy).
pub fn execution(c: &Controls, has_policy: bool) -> Execution {
    match (c.mode, has_policy) {
        (_, false) | (Mode::BaselineOnly, _) => Execution::Baseline,
        (Mode::PolicyOnly, true) => Execution::policy_only(c.stochastic),
        (Mode::Fused, true) => Execution::Fused { x: c.x, stochastic: c.stochastic },
    }
}

#[cfg(test)]
mod tests {
    /// An episode that fell or touched is said to have ended after the steps it
    /// survived, at its event's time; one that ran out its time, in all its steps.
    #[test]
    fn the_last_episode_line_names_the_step_it_ended_on() {
        use crate::control::episode::Ending;
        let fell = Ending::Fall(crate::sim::Fall::Tilted { degrees: 46.0 });
        assert_eq!(super::last_episode_line(94, Some(&fell), &fell.describe(), 1.9), format!("94 steps survived, then {} at t = 1.90 s", fell.describe()));
        assert_eq!(super::last_episode_line(2000, Some(&Ending::TimeLimit), "ran to the time limit", 40.0), "2000 steps, ran to the time limit");
    }

    /// Two robots step on threads at the priority of the thread that first steps them
    /// (the window's sim thread: nice 10), not on rayon's global pool.
    #[cfg(target_os = "linux")]
    #[test]
    fn two_robots_step_on_threads_of_the_calling_threads_priority() {
        let robot = std::sync::Arc::new(crate::robot::Robot::by_name("g1").unwrap().for_walking());
        let scene = crate::sim::scene::default_scene_path();
        let pool = std::thread::spawn(move || {
            crate::viz::lower_this_threads_priority();
            let mut rollouts: Vec<_> = (0..2).map(|seed| crate::eval::Rollout::new(&robot, &scene, "open", Default::default(), 1.0, seed).unwrap()).collect();
            let mut pool = None;
            let stepped = super::step_rollouts(&mut rollouts, &mut pool).unwrap();
            assert!(stepped.into_iter().all(|s| s.is_some_and(|s| s.is_ok())));
            pool
        })
        .join()
        .unwrap();
        assert!(pool.is_some());
        // A thread takes its name when it first runs: one that had no work yet may not have.
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        let nice = loop {
            let nice: Vec<i64> = ["lab-sim-0", "lab-sim-1"].iter().flat_map(|n| crate::viz::nice_of_threads(n)).collect();
            if nice.len() == 2 || std::time::Instant::now() > deadline {
                break nice;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        };
        assert_eq!(nice.len(), 2, "the pool's two threads, alive while it is");
        assert!(nice.iter().all(|&n| n >= 10), "nice values {nice:?}");
    }
}
