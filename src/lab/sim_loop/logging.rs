//! The lab loop's logging: each robot's loggers per stream (the viewer's, the record
//! toggle's file), the thread that logs the steps the loop hands it, and the toggle's
//! file started, flushed and stopped. The loop (`super`) steps; this logs what it stepped.

use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use rerun::RecordingStream;

use super::SimLoop;
use crate::eval::Rollout;
use crate::lab::controls::{lock, Controls, Status};
use crate::robot::Robot;
use crate::viz::follow::FollowCamera;
use crate::viz::session::{RolloutFrame, StepLog};
use crate::viz::FileLog;

/// One stream's loggers, one per robot, and how much of each step it takes.
#[derive(Default)]
pub(super) struct Output {
    pub(super) logs: Vec<StepLog>,
    /// Takes the rows (poses, markers, plots) of one step in `stride` (0 and 1: every
    /// step), and of the last step of each hand-off and of each episode; every step's
    /// events. The viewer's at full speed ([`viewer_stride`]); the file's always 1.
    pub(super) stride: u64,
    /// Steps since the last one whose rows it took.
    pub(super) skipped: u64,
}

impl Output {
    pub(super) fn rec(&self) -> Option<&RecordingStream> {
        self.logs.first().map(|l| &l.rec)
    }

    pub(super) fn send_series(&mut self, which: Held) -> Result<()> {
        self.logs.iter_mut().try_for_each(|l| match which {
            Held::All => l.send_series(),
            Held::Due => l.send_series_if_due(),
        })
    }
}

/// Which of the loggers' held series a drain sends: every one (before a flush, a new
/// episode or file, a single step), or those due (an idle pass).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Held {
    All,
    Due,
}

/// The viewer's and the file's outputs, handed to the logging thread and back.
pub(super) type Outputs = (Option<Output>, Option<Output>);

/// A job the logging thread gives back: the outputs, the steps' logging result and
/// the file flush's.
pub(super) type JobDone = (Outputs, Result<()>, Result<()>);

/// What the loop got when it looked for the logging thread's job ([`SimLoop::reclaim`]).
pub(super) enum Back {
    Done(JobDone),
    NotYet,
    /// The thread is gone (not reached: it catches panics).
    Gone,
    /// Held for good while the record toggle's file took no bytes: why.
    Stuck(String),
}

/// Control steps not logged yet: each step's frames (rollout index, frame) and its lab step.
pub(super) type Steps = Vec<(Vec<(usize, RolloutFrame)>, u64)>;
/// The record toggle's file flush, started by the logging thread after a job's steps.
pub(super) type Flush = Box<dyn FnOnce() -> Result<()> + Send>;

/// The record toggle's file flush, on whichever thread holds the file's output: its
/// held series go out first, so the flush covers every step logged to it.
fn flush_file(file: &mut Output, flush: impl FnOnce() -> Result<()>) -> Result<()> {
    file.send_series(Held::All)?;
    flush()
}

/// How often at most the loop wakes the logging thread. Waking it cost the loop 200 us
/// a time on this 2-core VM (`dldl bench lab`, 2026-12-17), as much as a tenth of a
/// control step when it was woken for every step; at full speed the steps of this long
/// go over together. At real time each step goes alone (a step is 20 ms).
pub(super) const HANDOFF_EVERY: Duration = Duration::from_millis(20);

/// Steps held at most while the logging thread is busy; then the loop waits for it.
pub(super) const MAX_PENDING: usize = 100;
/// How long the loop waits for the logging thread before it looks at the record
/// toggle's file again ([`SimLoop::reclaim`]).
pub(super) const LOGGER_WAIT_SLICE: Duration = Duration::from_millis(500);

/// The robot steps a wall second (rows of one robot's poses, markers and plots) the
/// window's viewer is to be sent: five times real time for one robot, so below 10x
/// nothing is thinned, and one G1 at full speed (~25x here) or two at ~15x each are
/// still drawn and plotted at 8-12 Hz of simulated time, or more with the last step
/// of each hand-off. The viewer's intake and drawing grow with the rows it is sent:
/// at full speed this cut the UI's work per frame by about a third against every
/// step (docs/lab.md).
pub const VIEWER_RATE: f64 = 250.0;

/// The viewer takes one step's rows in this many when the loop runs `robot_steps` robot
/// steps a wall second and is to be sent `rate` (`None`: every step): 1 below twice
/// `rate`, then their ratio rounded down, so that it is sent between `rate` and twice it.
pub fn viewer_stride(rate: Option<f64>, robot_steps: f64) -> u64 {
    match rate {
        Some(r) if r > 0.0 && robot_steps.is_finite() => ((robot_steps / r).floor() as u64).max(1),
        _ => 1,
    }
}

/// The thread that logs the steps the loop hands it while the loop takes the next ones:
/// the outputs go over with the steps and come back logged, the loop not waiting
/// unless it needs them. The physics stays on the loop's thread; a `rayon::join` per
/// step moved it between pool threads, which cost more wall time than the logging it
/// hid (docs/lab.md).
pub(super) struct Logger {
    pub(super) jobs: mpsc::Sender<(Outputs, Steps, Option<Flush>)>,
    done: mpsc::Receiver<JobDone>,
    /// The outputs are with the thread.
    pub(super) busy: bool,
    last_handoff: Instant,
}

impl Logger {
    pub(super) fn spawn() -> Result<Self> {
        let (jobs, rx) = mpsc::channel::<(Outputs, Steps, Option<Flush>)>();
        let (tx, done) = mpsc::channel();
        std::thread::Builder::new()
            .name("lab-logging".into())
            .spawn(move || {
                crate::viz::lower_this_threads_priority();
                // Ends when the loop drops its sender. The outputs always go back, a
                // panic in logging included (as an error), with the steps' logging
                // result and the file flush's apart (a flush that fails ends the file).
                for (mut outputs, steps, flush) in rx {
                    let job = || -> (Result<()>, Result<()>) {
                        let mut outs: Vec<&mut Output> = outputs.0.iter_mut().chain(outputs.1.iter_mut()).collect();
                        let logged = log_steps(&mut outs, &steps);
                        // After steps that failed to log, the due flush waits for the
                        // next (a simulated second on).
                        let flushed = match (&logged, flush, outputs.1.as_mut()) {
                            (Ok(()), Some(flush), Some(file)) => flush_file(file, flush),
                            _ => Ok(()),
                        };
                        (logged, flushed)
                    };
                    let (logged, flushed) = std::panic::catch_unwind(std::panic::AssertUnwindSafe(job))
                        .unwrap_or_else(|panic| (Err(anyhow::anyhow!("the lab's logging panicked: {}", crate::lab::panic_message(panic.as_ref()))), Ok(())));
                    if tx.send((outputs, logged, flushed)).is_err() {
                        break;
                    }
                }
            })
            .context("cannot start the lab's logging thread")?;
        Ok(Self { jobs, done, busy: false, last_handoff: Instant::now() })
    }
}

impl SimLoop {
    /// Waits until the viewer stream has taken everything logged so far.
    pub fn flush(&mut self) -> Result<()> {
        self.drain(Held::All)?;
        let t0 = Instant::now();
        // A disabled stream (logging off) has nothing to flush, and rerun warns if asked.
        if let Some(rec) = self.viewer.as_ref().and_then(|v| v.rec()).filter(|r| r.is_enabled()) {
            crate::viz::flush_or_give_up(rec, "the viewer stream", None, crate::viz::FLUSH_STALL_TIMEOUT)?;
        }
        self.times.logging_here += t0.elapsed();
        Ok(())
    }

    /// Takes the outputs back from the logging thread, then logs the pending steps (on
    /// this thread) and sends `which` held series.
    pub(super) fn drain(&mut self, which: Held) -> Result<()> {
        let back = self.reclaim(true);
        let t0 = Instant::now();
        let pending = std::mem::take(&mut self.pending);
        self.thin_viewer();
        let mut outputs: Vec<&mut Output> = self.viewer.iter_mut().chain(self.file.iter_mut().map(|(o, _)| o)).collect();
        let logged = log_steps(&mut outputs, &pending).and_then(|()| outputs.iter_mut().try_for_each(|o| o.send_series(which)));
        // A file flush that fell due while the logging thread was busy, and no step
        // followed to carry it (paused, or the episode over), goes out with these steps.
        if std::mem::take(&mut self.file_flush_due) {
            if let (Ok(()), Some((o, f))) = (&logged, &mut self.file) {
                if let Err(e) = flush_file(o, f.flusher()) {
                    self.file_failed(e);
                }
            }
        }
        self.times.logging_here += t0.elapsed();
        back.and(logged)
    }

    /// Hands the pending steps to the logging thread if it is free and [`HANDOFF_EVERY`]
    /// has passed or the file's flush is due (waiting for it once [`MAX_PENDING`] steps
    /// are held), with the flush if due; the result of the job that came back, if one did.
    pub(super) fn hand_off(&mut self) -> Result<()> {
        let full = self.pending.len() >= MAX_PENDING;
        let back = self.reclaim(full);
        if back.is_err() && self.logger.is_none() {
            // The thread was let go with the outputs: nothing to hand a new one.
            return back;
        }
        self.thin_viewer();
        let every = self.handoff_every;
        let logger = match self.logger.take() {
            Some(l) => l,
            None => Logger::spawn()?,
        };
        let logger = self.logger.insert(logger);
        if logger.busy || !(full || self.file_flush_due || logger.last_handoff.elapsed() >= every) {
            return back;
        }
        let t0 = Instant::now();
        let outputs = (self.viewer.take(), self.file.as_mut().map(|(o, _)| std::mem::take(o)));
        let flush = if std::mem::take(&mut self.file_flush_due) { self.file.as_ref().map(|(_, f)| Box::new(f.flusher()) as Flush) } else { None };
        let sent = match logger.jobs.send((outputs, std::mem::take(&mut self.pending), flush)) {
            Ok(()) => {
                logger.busy = true;
                logger.last_handoff = Instant::now();
                Ok(())
            }
            Err(mpsc::SendError((outputs, steps, _))) => {
                // The thread is gone (not reached): the outputs stay, the next hand-off starts a new one.
                self.logger = None;
                self.put_back(outputs);
                Err(anyhow::anyhow!("the lab's logging thread had stopped; {} steps were not logged", steps.len()))
            }
        };
        self.times.handoff += t0.elapsed();
        back.and(sent)
    }

    /// Takes the outputs back if the logging thread has them and is done (or, with
    /// `wait`, once it is); its job's result. While the record toggle's file is open,
    /// the wait is in slices, watching the file: a writer held inside a write (a
    /// network disk that stopped answering) can hold the thread for ever
    /// (`viz::WriteWatch`), and then the logging is given up
    /// ([`Self::give_up_logging`]) rather than the loop, and the window's close with
    /// it, held too.
    pub(super) fn reclaim(&mut self, wait: bool) -> Result<()> {
        let Some(logger) = self.logger.as_mut().filter(|l| l.busy) else { return Ok(()) };
        let t0 = Instant::now();
        let back = if wait {
            // The file's watch is made once a slice has passed (a wait that short is no
            // writer held); its first look is the size the next slice's is compared with.
            let mut watch: Option<crate::viz::WriteWatch> = None;
            loop {
                match logger.done.recv_timeout(LOGGER_WAIT_SLICE) {
                    Ok(job) => break Back::Done(job),
                    Err(mpsc::RecvTimeoutError::Disconnected) => break Back::Gone,
                    Err(mpsc::RecvTimeoutError::Timeout) => {
                        let Some((_, file)) = &self.file else { continue };
                        match &mut watch {
                            None => watch = Some(crate::viz::WriteWatch::new(file.partial(), self.logging_stall)),
                            Some(w) => {
                                if let Some(why) = w.stuck() {
                                    break Back::Stuck(why);
                                }
                            }
                        }
                    }
                }
            }
        } else {
            match logger.done.try_recv() {
                Ok(job) => Back::Done(job),
                Err(mpsc::TryRecvError::Empty) => Back::NotYet,
                Err(mpsc::TryRecvError::Disconnected) => Back::Gone,
            }
        };
        self.times.handoff += t0.elapsed();
        match back {
            Back::Done((outputs, logged, flushed)) => {
                logger.busy = false;
                self.put_back(outputs);
                if let Err(e) = flushed {
                    self.file_failed(e);
                }
                logged
            }
            Back::NotYet => Ok(()),
            Back::Gone => {
                // Not reached (the thread catches panics); its outputs are gone.
                self.logger = None;
                Err(anyhow::anyhow!("the lab's logging thread has stopped; the viewer and file loggers are lost"))
            }
            Back::Stuck(why) => Err(self.give_up_logging(&why)),
        }
    }

    /// The logging thread is held for good while the record toggle's file takes no
    /// bytes (`why`: its writer held inside a write, or the hold before the file): the
    /// thread is let go with the viewer's and the file's outputs it holds. The file is
    /// left as its `.partial` (named at the lab's exit), the toggle turns off, and the
    /// episode ends, since its viewer recording can take no more: play starts the next
    /// in a new one.
    pub(super) fn give_up_logging(&mut self, why: &str) -> anyhow::Error {
        self.logger = None;
        self.viewer = None;
        self.pending.clear();
        self.rollouts.clear();
        self.layout_owed = true;
        let name = self.file.as_ref().map_or("?".into(), |(_, f)| f.partial().display().to_string());
        self.file_failed(anyhow::anyhow!("cannot write {name}: {why}"));
        anyhow::anyhow!("the lab's logging thread was held up while the record toggle's file {name} stopped being written: {why}. The episode's viewer recording is lost: play starts the next episode in a new one")
    }

    /// The record toggle's file cannot be written (a write failed, its disk full, or
    /// the logging held while it took no bytes): given up as its `.partial` (named at
    /// the lab's exit, as a file that could not be closed), the toggle off with why
    /// beside it; the loop runs on. Its stream is closed only when its writer has
    /// stopped at an error; otherwise it may be held, or would write on to a full
    /// disk, and closing would wait for it.
    pub(super) fn file_failed(&mut self, e: anyhow::Error) {
        if let Some((_, f)) = self.file.take() {
            let partial = f.partial().to_path_buf();
            if crate::viz::write_error(&partial).is_some() {
                f.give_up();
            } else {
                f.abandon();
            }
            let mut st = lock(&self.status);
            st.recording = None;
            st.unclosed.push(partial);
        }
        // Why beside the toggle, then the toggle off (the panel reads the controls first).
        record_failed(&self.status, e.context("the recording stopped; its file is left as it is"));
        lock(&self.controls).record = false;
    }

    /// The viewer's stride as the last measured rate asks ([`viewer_stride`]), while
    /// its output is with the loop.
    pub(super) fn thin_viewer(&mut self) {
        if let Some(v) = &mut self.viewer {
            v.stride = self.viewer_stride;
        }
    }

    pub(super) fn put_back(&mut self, (viewer, file): Outputs) {
        self.viewer = viewer;
        if let (Some((o, _)), Some(f)) = (&mut self.file, file) {
            *o = f;
        }
    }

    /// Step loggers for `rec`, one per rollout; `header` logs the scene and shapes.
    /// Each view follows its robot with `cameras[i]` (one joining an episode under way),
    /// or else with a new camera from the task's eye (an episode at its start).
    pub(super) fn loggers(&self, rec: &RecordingStream, robot: &Arc<Robot>, rollouts: &[Rollout], names: &[String], header: bool, cameras: &[Option<FollowCamera>]) -> Result<Vec<StepLog>> {
        let mut logs = vec![];
        for (i, (r, name)) in rollouts.iter().zip(names).enumerate() {
            let mut log = StepLog::new(rec.clone(), robot.clone(), r.ep.sim.scene.clone(), name);
            log.map = self.model.as_ref().and_then(|m| m.map.clone());
            if header {
                let b = r.ep.sim.state().base.translation.vector;
                log.header(name == &names[0], [b.x, b.y])?;
            }
            // Before the start pose: it places the anchor.
            if let Some(cam) = cameras.get(i).cloned().flatten().or_else(|| self.eye.map(FollowCamera::new)) {
                log.follow(cam);
            }
            if !header && log.map.is_none() {
                // The recording goes on from a model that had a map.
                log.clear_latent_map();
            }
            log.rollout_header(r)?;
            crate::viz::set_lab_step(rec, self.lab_step);
            log.pose(r)?;
            logs.push(log);
        }
        Ok(logs)
    }

    pub(super) fn start_file(&mut self, c: &Controls) -> Result<()> {
        self.drain(Held::All)?;
        // UTC to the second, readable and in time order; two in one second get `-2`.
        let stamp = jiff::Timestamp::now().strftime("%Y%m%d-%H%M%SZ");
        let path = crate::viz::unused_recording_path(&self.recordings, &format!("lab-{}-{}-{stamp}", c.robot, c.task));
        let names = self.names.clone();
        let file = FileLog::create(&path, &format!("lab {} {}", c.robot, c.task), self.layout(&names))?;
        // The episode is under way: the file's anchors go on from the viewer's (which
        // took every step while it was on), or else from where each robot has come to
        // since the task's start.
        let on = |o: &&Output| o.rec().is_some_and(|r| r.is_enabled());
        let viewed: Vec<Option<FollowCamera>> = self.viewer.iter().filter(on).flat_map(|o| &o.logs).map(|l| l.camera().cloned()).collect();
        let cameras: Vec<Option<FollowCamera>> = (self.rollouts.iter().enumerate())
            .map(|(i, r)| {
                viewed.get(i).cloned().flatten().or_else(|| {
                    let (eye, scene) = (self.eye?, r.ep.sim.scene.as_ref()?);
                    let start = scene.task(&c.task).ok()?.start.translation.vector.xy();
                    Some(FollowCamera::joined(eye, start, r.ep.sim.state().base.translation.vector.xy(), r.ep.sim.time()))
                })
            })
            .collect();
        // A file whose loggers cannot start holds nothing of the session: discarded,
        // not left as an orphaned `.partial` with its lock held.
        let logs = match self.robot(&c.robot).and_then(|robot| self.loggers(&file.rec, &robot, &self.rollouts, &names, true, &cameras)) {
            Ok(logs) => logs,
            Err(e) => {
                file.discard();
                return Err(e);
            }
        };
        self.file = Some((Output { logs, ..Output::default() }, file));
        lock(&self.status).recording = Some(path);
        Ok(())
    }

    /// Closes the file recording: flushed, then moved from `.partial` into place. Gives
    /// the pending steps' logging result (to every output, the viewer's included) and
    /// the close's apart: the file is closed even when the logging failed, since one
    /// left open would keep its lock and take the next layout's steps.
    pub(super) fn stop_file(&mut self) -> (Result<()>, Result<()>) {
        let drained = self.drain(Held::All);
        let Some((out, file)) = self.file.take() else { return (drained, Ok(())) };
        drop(out);
        let path = file.path().to_path_buf();
        let finished = file.finish();
        // Not recording any more either way; saved only if it was.
        let mut st = lock(&self.status);
        st.recording = None;
        match &finished {
            Ok(()) => st.saved.push(path),
            Err(_) => st.unclosed.push(crate::viz::partial_path(&path)),
        }
        (drained, finished)
    }
}

/// The record toggle's file failed to start or close: shown beside the toggle, and said
/// on the terminal at once (the window may be all the user is not looking at).
pub(super) fn record_failed(status: &Mutex<Status>, e: anyhow::Error) {
    let text = format!("{e:#}");
    eprintln!("error: the record toggle: {text}");
    lock(status).record_error = Some(text);
}

/// Logs each of `steps` into every output, in order: the last one's rows in full
/// whatever an output's stride, so a viewer shows where the loop stands when it pauses.
pub(super) fn log_steps(outputs: &mut [&mut Output], steps: &Steps) -> Result<()> {
    let last = steps.len().saturating_sub(1);
    steps.iter().enumerate().try_for_each(|(k, (frames, lab_step))| log_frames(outputs, frames, *lab_step, k == last))
}

/// Logs `frames` (one per rollout that stepped) at `lab_step` into every output, with
/// their rows where the output's stride takes them, or `whole`, or a rollout ended
/// there. The timeline is set here because a stream's time is per thread.
pub(super) fn log_frames(outputs: &mut [&mut Output], frames: &[(usize, RolloutFrame)], lab_step: u64, whole: bool) -> Result<()> {
    if frames.is_empty() {
        return Ok(());
    }
    let ended = frames.iter().any(|(_, f)| f.ending.is_some());
    for o in outputs.iter_mut() {
        if let Some(rec) = o.rec() {
            crate::viz::set_lab_step(rec, lab_step);
        }
        let rows = whole || ended || o.skipped + 1 >= o.stride;
        o.skipped = if rows { 0 } else { o.skipped + 1 };
        for (i, f) in frames {
            let log = o.logs.get_mut(*i).with_context(|| format!("no logger for robot {i} (the loggers were lost)"))?;
            log.rollout_step_thinned(f, rows)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::viewer_stride;

    /// A Phi-alone loop recording into `dir`, 3 steps in, whose steps stay pending (no
    /// hand-off within the hour; the file's flush falls due at step 50).
    fn recording_loop(dir: &std::path::Path) -> super::SimLoop {
        let mut c = super::Controls::new("g1", "open", None);
        c.record = true;
        let open: super::super::OpenViewer = Box::new(|_: &str, _| Ok(rerun::RecordingStream::disabled()));
        let mut sim = super::SimLoop::new(std::sync::Arc::new(std::sync::Mutex::new(c)), crate::sim::scene::default_scene_path(), Default::default(), 5.0, open);
        sim.recordings = dir.to_path_buf();
        sim.handoff_every = std::time::Duration::from_secs(3600);
        for _ in 0..3 {
            assert!(sim.tick().unwrap());
        }
        sim
    }

    /// Hands the logging thread the outputs and the pending steps with `flush` for the
    /// file, as a hand-off does; the file's `.partial`.
    fn hand_off_with(sim: &mut super::SimLoop, flush: super::Flush) -> std::path::PathBuf {
        let outputs = (sim.viewer.take(), sim.file.as_mut().map(|(o, _)| std::mem::take(o)));
        let steps = std::mem::take(&mut sim.pending);
        let logger = sim.logger.as_mut().expect("started by the first step");
        logger.jobs.send((outputs, steps, Some(flush))).unwrap();
        logger.busy = true;
        sim.file.as_ref().unwrap().1.partial().to_path_buf()
    }

    /// Steps that fail to log as the record toggle closes its file pause the loop with
    /// the error; the episode stays and play goes on with it (it was discarded, as
    /// when controls fail to apply).
    #[test]
    fn a_logging_error_as_the_file_closes_pauses_the_loop_and_keeps_the_episode() {
        use super::lock;
        let dir = tempfile::tempdir().unwrap();
        let mut sim = recording_loop(dir.path());
        assert_eq!(sim.pending.len(), 3);
        // The file's loggers lost: its pending steps cannot be logged.
        sim.file.as_mut().unwrap().0.logs.clear();
        let steps = sim.rollouts[0].ep.steps;
        lock(&sim.controls).record = false;
        let e = sim.tick().unwrap_err();
        assert!(format!("{e:#}").contains("no logger for robot 0"), "{e:#}");
        assert!(!lock(&sim.controls).playing, "paused");
        assert!(sim.file.is_none() && lock(&sim.status).saved.len() == 1, "the file is closed");
        assert_eq!((sim.rollouts.len(), sim.rollouts[0].ep.steps), (1, steps), "the episode is kept");
        lock(&sim.controls).playing = true;
        assert!(sim.tick().unwrap());
        assert_eq!(sim.rollouts[0].ep.steps, steps + 1, "play goes on with the same episode");
        assert_eq!(lock(&sim.status).error, None);
    }

    /// A logging thread held for good while the record toggle's file takes no bytes
    /// (here its flush is held; a writer held inside a write holds it so) is let go
    /// once the file has not grown for the stall: the loop pauses, the file is left as
    /// its `.partial` and named, the toggle turns off, and play starts a new episode.
    #[test]
    fn a_logging_thread_held_while_the_file_takes_no_bytes_is_let_go_and_play_starts_afresh() {
        use super::lock;
        let dir = tempfile::tempdir().unwrap();
        let mut sim = recording_loop(dir.path());
        sim.logging_stall = std::time::Duration::from_millis(300);
        // A flush that does not end (until the test does).
        let (release, held) = std::sync::mpsc::channel::<()>();
        let partial = hand_off_with(
            &mut sim,
            Box::new(move || {
                let _ = held.recv();
                Ok(())
            }),
        );
        // Closing the file waits for the thread.
        lock(&sim.controls).record = false;
        let e = format!("{:#}", sim.tick().unwrap_err());
        // The hold here is the flush on the logging thread, not the file's writer.
        assert!(e.contains("held up while the record toggle's file") && e.contains("took no bytes for 0.3 s while its writer waited for them"), "{e}");
        let st = lock(&sim.status).clone();
        assert_eq!(st.unclosed, vec![partial.clone()]);
        assert!(st.recording.is_none() && st.record_error.is_some() && partial.exists(), "{st:?}");
        assert!(!lock(&sim.controls).playing && !lock(&sim.controls).record && sim.rollouts.is_empty());
        lock(&sim.controls).playing = true;
        sim.tick().unwrap();
        assert!(sim.tick().unwrap(), "a new episode steps");
        assert!(sim.viewer.is_some() && sim.rollouts[0].ep.steps == 1);
        drop(release);
    }

    /// A record toggle's file whose flush fails (`viz::flush_regularly` on a full disk)
    /// is given up as its `.partial`: the toggle turns off with why beside it, and the
    /// loop runs on with the same episode.
    #[test]
    fn a_file_whose_flush_fails_turns_the_toggle_off_and_the_loop_runs_on() {
        use super::lock;
        let dir = tempfile::tempdir().unwrap();
        let mut sim = recording_loop(dir.path());
        let partial = hand_off_with(&mut sim, Box::new(|| anyhow::bail!("its disk is full (0 bytes free)")));
        sim.reclaim(true).unwrap();
        let st = lock(&sim.status).clone();
        assert!(st.record_error.as_deref().is_some_and(|e| e.contains("the recording stopped") && e.contains("disk is full")), "{st:?}");
        assert_eq!((st.unclosed, st.recording), (vec![partial], None));
        assert!(sim.file.is_none() && !lock(&sim.controls).record);
        let steps = sim.rollouts[0].ep.steps;
        assert!(sim.tick().unwrap() && sim.tick().unwrap(), "the loop runs on");
        assert_eq!((sim.rollouts[0].ep.steps, lock(&sim.status).error.clone()), (steps + 2, None));
    }

    /// A file whose flush fails as a new layout closes it is not followed by another
    /// in that pass (it would fail alike, and clear the message why).
    #[test]
    fn a_file_that_fails_as_a_new_layout_closes_it_starts_no_other() {
        use super::lock;
        let dir = tempfile::tempdir().unwrap();
        let mut sim = recording_loop(dir.path());
        let partial = hand_off_with(&mut sim, Box::new(|| anyhow::bail!("its disk is full (0 bytes free)")));
        lock(&sim.controls).second = Some(crate::lab::controls::LatentChoice::Library(0));
        sim.tick().unwrap();
        let st = lock(&sim.status).clone();
        assert!(st.record_error.as_deref().is_some_and(|e| e.contains("disk is full")), "{st:?}");
        assert_eq!((st.recording, st.unclosed, sim.rollouts.len()), (None, vec![partial.clone()], 2));
        assert!(sim.file.is_none() && !lock(&sim.controls).record);
        let files: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().path()).collect();
        assert_eq!(files, vec![partial]);
    }

    #[test]
    fn the_viewer_is_thinned_only_past_twice_its_rate() {
        assert_eq!(viewer_stride(None, 1e6), 1);
        for (steps, stride) in [(0.0, 1), (50.0, 1), (999.0, 1), (1000.0, 2), (1499.0, 2), (2100.0, 4), (f64::NAN, 1)] {
            assert_eq!(viewer_stride(Some(500.0), steps), stride, "{steps} robot steps a second");
        }
    }
}
