//! A recorded session: a controller's loop with every control step logged.

use anyhow::{Context, Result};
use rerun::RecordingStream;

use super::{flush, log_event, log_floor, log_robot_shapes, log_scene, log_step, open, partial_path, paths, Sink};
use crate::control::stand::{run_standing, StandReport};
use crate::control::episode::{run_walking, Episode, Step, WalkReport};
use crate::control::{BalanceInfo, StandController};
use crate::eval::{Outcome, Rollout};
use crate::sim::contact::describe_contact;
use crate::sim::{Contacts, Other, Sim, SimState};

/// The standing loop with every control step logged to `sink`.
pub fn record_standing(sim: &mut Sim, sink: &Sink, seconds: f64) -> Result<StandReport> {
    let header = Header::of(sim, (seconds * sim.params.control_hz).round() as u64);
    record_with(header, sink, "standing", |log| {
        let ctrl = StandController::new(sim.robot.clone());
        let rep = run_standing(sim, &ctrl, seconds, |step, state, contacts, info| log.step(step, state, contacts, Some(info)))?;
        log.fall(rep.fall.as_ref(), rep.seconds)?;
        Ok(rep)
    })
}

/// The walking controller's episode with every control step logged to `sink`:
/// footholds, CoM, DCM and commanded CoP, measured ZMP, support polygon, and the
/// commanded vs achieved velocity.
pub fn record_walking(ep: &mut Episode, sink: &Sink) -> Result<WalkReport> {
    let header = Header::of(&ep.sim, ep.max_steps);
    record_with(header, sink, "walking", |log| {
        let rep = run_walking(ep, |ep, step| log.walking_step(ep, step))?;
        log.fall(rep.fall.as_ref(), rep.seconds)?;
        Ok(rep)
    })
}

/// A fused-controller rollout (`eval::Rollout`, the loop `dldl eval` scores) with every
/// step logged: what `record_walking` logs, plus the latent z, Phi's share of the fused
/// action, and the steps that fell back to Phi.
pub fn record_rollout(r: &mut Rollout, sink: &Sink) -> Result<Outcome> {
    let header = Header::of(&r.ep.sim, r.ep.max_steps);
    record_with(header, sink, "fused rollout", |log| {
        for k in 0..r.latent.len() {
            log.rec.log_static(paths::latent(k), &rerun::SeriesLines::new().with_names([format!("z{k}")]))?;
        }
        let out = r.run(|r, s| {
            log.walking_step(&r.ep, &s.step)?;
            for (k, z) in r.latent.iter().enumerate() {
                log.rec.log(paths::latent(k), &rerun::Scalars::single(*z as f64))?;
            }
            log.rec.log(paths::poe("phi_share"), &rerun::Scalars::single(s.phi_share))?;
            log.rec.log(paths::poe("fallback_steps"), &rerun::Scalars::single(r.fallbacks.total() as f64))?;
            if let (Some(why), 1) = (&s.fallback, r.fallbacks.total()) {
                log_event(log.rec, &format!("t = {:.2} s: first fallback to Phi ({why:?})", s.step.state.time))?;
            }
            Ok(())
        })?;
        if let Some(crate::control::episode::Ending::Fall(f)) = &r.ep_ending() {
            log.fall(Some(f), r.ep.sim.time())?;
        }
        Ok(out)
    })
}

/// Per-step logging shared by every recorded loop.
struct StepLog<'a> {
    rec: &'a RecordingStream,
    sink: &'a Sink,
    robot: std::sync::Arc<crate::robot::Robot>,
    scene: Option<std::sync::Arc<crate::sim::Scene>>,
    seen: Vec<(usize, Other)>,
    flush_every: u64,
    bar: indicatif::ProgressBar,
}

impl StepLog<'_> {
    /// One walking-controller step: the robot, footholds, CoM, measured ZMP, support
    /// polygon, DCM and commanded CoP, commanded vs achieved velocity.
    fn walking_step(&mut self, ep: &Episode, step: &Step) -> Result<()> {
        let (state, contacts, info) = (&step.state, &step.contacts, &step.info);
        self.step(ep.steps, state, contacts, None)?;
        let name = &self.robot.config.name;
        let feet = info.footholds.iter().map(|f| [f.x as f32, f.y as f32, 0.005]);
        self.rec.log(paths::footsteps(name), &rerun::Points3D::new(feet).with_radii([0.02f32]).with_colors([[80u8, 160, 255]]))?;
        let com = crate::control::statics::Measured::of(&self.robot, state).com;
        self.rec.log(paths::com(name), &rerun::Points3D::new([[com.x as f32, com.y as f32, com.z as f32]]).with_radii([0.02f32]).with_colors([[40u8, 200, 90]]))?;
        match contacts.floor_cop() {
            Some(z) => self.rec.log(paths::zmp(name), &rerun::Points3D::new([[z.x as f32, z.y as f32, 0.006]]).with_radii([0.015f32]).with_colors([[255u8, 255, 255]]))?,
            None => self.rec.log(paths::zmp(name), &rerun::Clear::flat())?,
        }
        let mut poly: Vec<[f32; 3]> = contacts.support_polygon().iter().map(|p| [p[0] as f32, p[1] as f32, 0.004]).collect();
        if let Some(first) = poly.first().copied() {
            poly.push(first);
        }
        self.rec.log(paths::support_polygon(name), &rerun::LineStrips3D::new([poly]).with_colors([[120u8, 255, 120]]))?;
        let (cmd, got) = (ep.walker.commanded_velocity(), ep.walker.achieved_velocity());
        for (k, axis) in ["vx", "vy"].iter().enumerate() {
            self.rec.log(paths::velocity("commanded", axis), &rerun::Scalars::single(cmd[k]))?;
            self.rec.log(paths::velocity("achieved", axis), &rerun::Scalars::single(got[k]))?;
        }
        self.rec.log(
            paths::dcm(name),
            &rerun::Points3D::new([[info.dcm.x as f32, info.dcm.y as f32, 0.005], [info.cop.x as f32, info.cop.y as f32, 0.005]])
                .with_radii([0.015f32])
                .with_colors([[255u8, 60, 200], [255, 200, 40]]),
        )?;
        Ok(())
    }

    fn fall(&self, fall: Option<&crate::sim::Fall>, at: f64) -> Result<()> {
        if let Some(f) = fall {
            log_event(self.rec, &format!("fell at t = {at:.2} s: {f:?}"))?;
        }
        Ok(())
    }

    fn step(&mut self, step: u64, state: &SimState, contacts: &Contacts, balance: Option<&BalanceInfo>) -> Result<()> {
        log_step(self.rec, &self.robot, step, state, contacts, balance)?;
        for pair in &contacts.non_foot {
            // A self-contact is listed from both links: report it once.
            let mirrored = matches!(pair.1, Other::Link(m) if m < pair.0);
            if !mirrored && !self.seen.contains(pair) {
                self.seen.push(*pair);
                let text = format!("t = {:.2} s: {}", state.time, describe_contact(&self.robot, self.scene.as_deref(), pair));
                log::info!("{text}");
                log_event(self.rec, &text)?;
            }
        }
        // Flush once per simulated second so a killed run leaves a readable file.
        if step.is_multiple_of(self.flush_every) {
            flush(self.rec, self.sink)?;
        }
        self.bar.inc(1);
        Ok(())
    }
}

/// What a recording's header needs from the sim, taken before the loop borrows it.
struct Header {
    robot: std::sync::Arc<crate::robot::Robot>,
    scene: Option<std::sync::Arc<crate::sim::Scene>>,
    base: nalgebra::Vector3<f64>,
    control_hz: f64,
    steps: u64,
}

impl Header {
    fn of(sim: &Sim, steps: u64) -> Self {
        Self { robot: sim.robot.clone(), scene: sim.scene.clone(), base: sim.state().base.translation.vector, control_hz: sim.params.control_hz, steps }
    }
}

/// Opens the recording, logs the scene and robot, runs `body`, then closes the
/// recording (a file is renamed from `.partial` only when all went well).
fn record_with<R>(h: Header, sink: &Sink, what: &str, body: impl FnOnce(&mut StepLog<'_>) -> Result<R>) -> Result<R> {
    let robot = h.robot.clone();
    let rec = open(sink, &format!("{} {what}", robot.config.name))?;
    let result = (|| {
        match &h.scene {
            Some(scene) => log_scene(&rec, scene)?,
            None => log_floor(&rec, [h.base.x, h.base.y], [2.0, 2.0])?,
        }
        log_robot_shapes(&rec, &robot)?;
        let bar = indicatif::ProgressBar::new(h.steps);
        bar.set_style(indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} steps  {elapsed} (eta {eta})").expect("valid template"));
        let mut log = StepLog { rec: &rec, sink, robot: robot.clone(), scene: h.scene.clone(), seen: Vec::new(), flush_every: h.control_hz.round().max(1.0) as u64, bar };
        let out = body(&mut log)?;
        log.bar.finish_and_clear();
        flush(&rec, sink)?;
        Ok(out)
    })();
    match (sink, &result) {
        (Sink::File(path), Ok(_)) => {
            drop(rec); // writes the footer and closes the file
            let partial = partial_path(path);
            std::fs::rename(&partial, path).with_context(|| format!("cannot move {} to {}", partial.display(), path.display()))?;
        }
        (Sink::File(path), Err(_)) => log::warn!("incomplete recording left in {}", partial_path(path).display()),
        // Dropping a stream whose viewer went away blocks on its retries; we are exiting anyway.
        (_, Err(_)) => std::mem::forget(rec),
        (_, Ok(_)) => {}
    }
    result
}
