//! A recorded session: a controller's loop with every control step logged.

use std::sync::Arc;

use anyhow::Result;
use nalgebra::Vector2;
use rerun::RecordingStream;

use super::follow::{log_anchor, FollowCamera};
use super::series::SeriesBuffer;
use super::{blueprint, close_file, close_file_as, flush, flush_regularly, log_event, log_floor, log_robot_shapes, log_scene, log_step, open_with, partial_path, paths, set_step_time, Eye, Layout, Sink};
use crate::control::episode::{run_walking, Ending, Episode, Step, WalkReport};
use crate::control::stand::{run_standing, StandReport};
use crate::control::{BalanceInfo, StandController};
use crate::control::poe::Fallback;
use crate::eval::{Outcome, Rollout, RolloutStep};
use crate::learn::latent_map::LatentMap;
use crate::robot::Robot;
use crate::sim::contact::describe_contact;
use crate::sim::observation::ACTION_SCALE;
use crate::sim::{Contacts, Other, Scene, Sim, SimState};

/// The standing loop with every control step logged to `sink`.
pub fn record_standing(sim: &mut Sim, sink: &Sink, seconds: f64) -> Result<StandReport> {
    let header = Header::of(sim, (seconds * sim.params.control_hz).round() as u64);
    record_with(header, sink, "standing", standing_layout, |log| {
        let ctrl = StandController::new(sim.robot.clone());
        let rep = run_standing(sim, &ctrl, seconds, |step, state, contacts, info| log.tick(step, |l| l.step(step, state, contacts, Some(info))))?;
        log.log.fall(rep.fall.as_ref(), rep.seconds)?;
        Ok(rep)
    })
}

/// The walking controller's episode with every control step logged to `sink`:
/// footholds, CoM, DCM and commanded CoP, measured ZMP, support polygon, and the
/// commanded vs achieved velocity.
pub fn record_walking(ep: &mut Episode, sink: &Sink) -> Result<WalkReport> {
    let header = Header::of(&ep.sim, ep.max_steps);
    record_with(header, sink, "walking", walking_layout, |log| {
        let rep = run_walking(ep, |ep, step| log.tick(ep.steps, |l| l.walking_step(ep, step)))?;
        log.log.fall(rep.fall.as_ref(), rep.seconds)?;
        Ok(rep)
    })
}

/// A fused-controller rollout (`eval::Rollout`, the loop `dldl eval` scores) with every
/// step logged: what `record_walking` logs, plus the latent z (and its place on the
/// library's latent map, when there is one), Phi's share of the fused action, and the
/// steps that fell back to Phi.
pub fn record_rollout(r: &mut Rollout, sink: &Sink, map: Option<Arc<LatentMap>>) -> Result<Outcome> {
    let header = Header::of(&r.ep.sim, r.ep.max_steps);
    // The lab's layout: the latent, its map and the PoE split have views there.
    record_with(header, sink, "fused rollout", super::lab::recording, |log| {
        log.log.map = map;
        log.log.rollout_header(r)?;
        r.run(|r, s| log.tick(r.ep.steps, |l| l.rollout_step(&RolloutFrame::of(r, s))))
    })
}

/// What logging one rollout step needs, taken out of the rollout: the lab logs step t
/// on one core while the rollout takes step t + 1 on the other.
pub struct RolloutFrame {
    pub steps: u64,
    pub s: RolloutStep,
    pub commanded: Vector2<f64>,
    pub achieved: Vector2<f64>,
    pub latent: Vec<f32>,
    pub fallbacks: u64,
    /// Set on the rollout's last step.
    pub ending: Option<Ending>,
}

impl RolloutFrame {
    pub fn of(r: &Rollout, s: RolloutStep) -> Self {
        Self {
            steps: r.ep.steps,
            s,
            commanded: r.ep.walker.commanded_velocity(),
            achieved: r.ep.walker.achieved_velocity(),
            latent: r.latent.clone(),
            fallbacks: r.fallbacks.total(),
            ending: r.ep_ending(),
        }
    }
}

/// Logs one robot's control steps into a stream under the entity name `name`; the same
/// logging for `dldl record` and the lab (which logs two robots into one stream).
pub struct StepLog {
    pub rec: RecordingStream,
    pub robot: Arc<Robot>,
    pub scene: Option<Arc<Scene>>,
    pub name: String,
    /// The library's latent map, to place the current latent on it.
    pub map: Option<Arc<LatentMap>>,
    paths: paths::RobotPaths,
    /// The per-step data, sent by [`Self::send_series`] and when [`SERIES_MAX_ROWS`] or
    /// [`SERIES_MAX_AGE`] is reached.
    series: SeriesBuffer,
    seen: Vec<(usize, Other)>,
    last_latent: Vec<f32>,
    /// What the robot's 3-D view tracks to follow it, if it does ([`Self::follow`]), and
    /// whether the anchor's shape is logged yet.
    camera: Option<FollowCamera>,
    anchor_shown: bool,
    /// The robot's point on the latent map is to be emptied at the next step logged
    /// (at that step's time: [`Self::clear_latent_map`]).
    clear_point: bool,
    /// The library (`map`'s, or none) is to be logged at the next step logged: at a
    /// time, not static, so a recording where the model changed shows each part of it
    /// the library its points were placed on.
    library_due: bool,
}

/// Control steps held before they go out: a chunk of many rows costs the SDK and the
/// viewer far less than many chunks of few. 250 rather than 50 halved the logging CPU
/// of the lab loop at full speed, and made its .rrd 30 % smaller (docs/lab.md);
/// at real time [`SERIES_MAX_AGE`] comes first, and a file's flush every simulated
/// second sends what is held.
pub const SERIES_MAX_ROWS: usize = 250;
/// How long held steps wait at most (what a viewer lags by, beyond its own ingestion).
pub const SERIES_MAX_AGE: std::time::Duration = std::time::Duration::from_millis(200);

impl StepLog {
    pub fn new(rec: RecordingStream, robot: Arc<Robot>, scene: Option<Arc<Scene>>, name: &str) -> Self {
        let paths = paths::RobotPaths::new(name, robot.model.links.iter().map(|l| l.name.as_str()));
        Self { rec, robot, scene, name: name.to_string(), map: None, paths, series: SeriesBuffer::default(), seen: vec![], last_latent: vec![], camera: None, anchor_shown: false, clear_point: false, library_due: false }
    }

    /// Static data: the scene (or a floor tile around `base`), the robot's shapes and
    /// its markers' sizes and colours.
    pub fn header(&self, with_scene: bool, base: [f64; 2]) -> Result<()> {
        if with_scene {
            match &self.scene {
                Some(scene) => log_scene(&self.rec, scene)?,
                None => log_floor(&self.rec, base, [2.0, 2.0])?,
            }
        }
        log_robot_shapes(&self.rec, &self.robot, &self.name)?;
        log_marker_styles(&self.rec, &self.paths, &self.name)
    }

    /// From now on each logged step also places the anchor the robot's 3-D view
    /// tracks ([`paths::view_anchor`]): `camera`'s target, carried along with the base.
    /// A new episode's logger takes `FollowCamera::new(task eye)`; one that joins an
    /// episode (the record toggle) a copy of the viewer's ([`Self::camera`]).
    pub fn follow(&mut self, camera: FollowCamera) {
        self.camera = Some(camera);
    }

    /// What [`Self::follow`] was given, as it stands now.
    pub fn camera(&self) -> Option<&FollowCamera> {
        self.camera.as_ref()
    }

    /// The latent map emptied, the library and this robot's point, at the next step
    /// logged (whose time is set then; rerun's time is per thread, so now it could land
    /// before the point): a model without a library follows one with in a recording
    /// that goes on.
    pub fn clear_latent_map(&mut self) {
        self.clear_point = true;
        self.library_due = true;
    }

    /// Series names of a rollout's latent and PoE plots (static).
    pub fn rollout_header(&mut self, r: &Rollout) -> Result<()> {
        let name = &self.name;
        self.rec.log_static(self.paths.latent.clone(), &rerun::SeriesLines::new().with_names((0..r.latent.len()).map(|k| format!("{name} z{k}"))))?;
        let (share, fallback) = (robot_colour(name), plot_colour(AXIS_COLOURS[2], name));
        self.rec.log_static(self.paths.phi_share.clone(), &rerun::SeriesLines::new().with_names([format!("{name} Phi's share")]).with_colors([share]))?;
        self.rec.log_static(self.paths.fallback_share.clone(), &rerun::SeriesLines::new().with_names([format!("{name} fallback share")]).with_colors([fallback]))?;
        self.library_due |= self.map.is_some();
        self.last_latent.clear();
        Ok(())
    }

    /// The robot as it stands before its next step, at that step's time (an episode
    /// just started, or a recording that joins one): a paused lab shows it at once,
    /// not only after the next step.
    pub fn pose(&mut self, r: &Rollout) -> Result<()> {
        if !self.rec.is_enabled() {
            return Ok(());
        }
        let (state, contacts) = (r.ep.sim.state(), r.ep.sim.contacts());
        self.step(r.ep.steps, &state, contacts, None)?;
        // The walking markers as they stand, so an episode before's are not left where
        // it ended (footholds and the DCM come with the next step: a file that joins an
        // episode shows them from there).
        self.markers(&state, contacts, &[], None);
        self.latent_point(&r.latent)?;
        self.send_series()
    }

    /// The walking markers of one step: footholds, CoM, measured ZMP, support polygon,
    /// and the DCM with the commanded CoP (`dcm_cop`, none before the walker's first step).
    fn markers(&mut self, state: &SimState, contacts: &Contacts, footholds: &[Vector2<f64>], dcm_cop: Option<[Vector2<f64>; 2]>) {
        let p = &self.paths;
        let series = &mut self.series;
        series.points(&p.footsteps, footholds.iter().map(|f| [f.x as f32, f.y as f32, 0.005]));
        let com = crate::control::statics::Measured::of(&self.robot, state).com;
        series.points(&p.com, [[com.x as f32, com.y as f32, com.z as f32]]);
        // No floor contact: an empty row, nothing drawn.
        series.points(&p.zmp, contacts.floor_cop().map(|z| [z.x as f32, z.y as f32, 0.006]));
        let mut poly: Vec<[f32; 3]> = contacts.support_polygon().iter().map(|p| [p[0] as f32, p[1] as f32, 0.004]).collect();
        if let Some(first) = poly.first().copied() {
            poly.push(first);
        }
        series.strip(&p.support_polygon, poly);
        series.points(&p.dcm, dcm_cop.into_iter().flatten().map(|v| [v.x as f32, v.y as f32, 0.005]));
    }

    /// The latent's place on the map when it moved (or emptied, after a model with no
    /// map), at the time set.
    fn latent_point(&mut self, latent: &[f32]) -> Result<()> {
        if std::mem::take(&mut self.library_due) {
            match &self.map {
                Some(map) => log_latent_map(&self.rec, map)?,
                None => {
                    self.rec.log(paths::LATENT_MAP_LIBRARY, &no_points())?;
                    self.rec.log(paths::LATENT_MAP_LIBRARY_MARGIN, &no_points())?;
                }
            }
        }
        if std::mem::take(&mut self.clear_point) {
            self.rec.log(self.paths.latent_map.clone(), &no_points())?;
            self.rec.log(self.paths.latent_map_margin.clone(), &no_points())?;
        }
        if latent != self.last_latent.as_slice() {
            if let Some(map) = &self.map {
                let p = map.project(latent);
                let name = &self.name;
                self.rec.log(
                    self.paths.latent_map.clone(),
                    &rerun::Points2D::new([p]).with_radii([rerun::components::Radius::new_ui_points(6.0)]).with_colors([robot_colour(name)]).with_labels([name.as_str()]),
                )?;
                // Room for the marker and its label, also past the library's edge: the
                // view frames each entity's points by their mean +- 2 sigma, here +- 2 m.
                let m = map.margin();
                self.rec.log(self.paths.latent_map_margin.clone(), &unseen([[p[0] - m[0], p[1] - m[1]], [p[0] + m[0], p[1] + m[1]]]))?;
            }
            self.last_latent = latent.to_vec();
        }
        Ok(())
    }

    /// One fused-rollout step: the walking step, the latent, the PoE split, fallbacks;
    /// on the last step, how the rollout ended.
    pub fn rollout_step(&mut self, f: &RolloutFrame) -> Result<()> {
        self.rollout_step_thinned(f, true)
    }

    /// [`Self::rollout_step`]; with `rows` false only what happened at the step (a new
    /// contact, the first fallback, a failed policy, a fall, a latent moved on the
    /// map), not its rows of poses, markers and plots: the lab's viewer at full speed
    /// takes one step's rows in a few (`lab::sim_loop`), and no event is lost.
    pub fn rollout_step_thinned(&mut self, f: &RolloutFrame, rows: bool) -> Result<()> {
        let s = &f.s;
        // The anchor's filter takes every step handed here, its rows logged or not: a
        // file that joins the episode goes on from it (`lab::sim_loop`). Again at this
        // step (in `step`) is a no-op.
        if let Some(cam) = &mut self.camera {
            cam.target(s.step.state.time, s.step.state.base.translation.vector.xy());
        }
        if !self.rec.is_enabled() {
            return Ok(());
        }
        if rows {
            self.walking(f.steps, &s.step, f.commanded, f.achieved)?;
            self.series.scalars(&self.paths.latent, f.latent.iter().map(|z| *z as f64));
            self.series.scalars(&self.paths.phi_share, [s.phi_share]);
            // A share, not a count: it goes on the same 0..1 axis as Phi's share.
            self.series.scalars(&self.paths.fallback_share, [f.fallbacks as f64 / f.steps.max(1) as f64]);
        } else {
            set_step_time(&self.rec, f.steps, s.step.state.time);
            self.contact_events(&s.step.state, &s.step.contacts)?;
        }
        self.latent_point(&f.latent)?;
        let name = &self.name;
        if let (Some(why), 1) = (&s.fallback, f.fallbacks) {
            log_event(&self.rec, rerun::TextLogLevel::WARN, &format!("{name}, t = {:.2} s: first fallback to Phi: {}", s.step.state.time, describe_fallback(why, &self.robot)))?;
        }
        if let Some(why) = &s.policy_failed {
            log_event(&self.rec, rerun::TextLogLevel::ERROR, &format!("{name}, t = {:.2} s: {why}", s.step.state.time))?;
        }
        if let Some(Ending::Fall(fall)) = &f.ending {
            self.fall(Some(fall), s.step.state.time)?;
        }
        Ok(())
    }

    /// One walking-controller step: the robot, footholds, CoM, measured ZMP, support
    /// polygon, DCM and commanded CoP, commanded vs achieved velocity.
    pub fn walking_step(&mut self, ep: &Episode, step: &Step) -> Result<()> {
        self.walking(ep.steps, step, ep.walker.commanded_velocity(), ep.walker.achieved_velocity())
    }

    fn walking(&mut self, steps: u64, step: &Step, cmd: Vector2<f64>, got: Vector2<f64>) -> Result<()> {
        let (state, contacts, info) = (&step.state, &step.contacts, &step.info);
        self.step(steps, state, contacts, None)?;
        self.markers(state, contacts, &info.footholds, Some([info.dcm, info.cop]));
        let p = &self.paths;
        let series = &mut self.series;
        for k in 0..2 {
            series.scalars(&p.commanded[k], [cmd[k]]);
            series.scalars(&p.achieved[k], [got[k]]);
        }
        // The heading frame turns about z only, so vz is the base's own (nothing commands it).
        series.scalars(&p.achieved[2], [state.base_linvel.z]);
        Ok(())
    }

    /// Sends the held series (before a flush).
    pub fn send_series(&mut self) -> Result<()> {
        self.series.send(&self.rec)
    }

    /// Sends the held series once there are [`SERIES_MAX_ROWS`] of them or the oldest is
    /// [`SERIES_MAX_AGE`] old.
    pub fn send_series_if_due(&mut self) -> Result<()> {
        if self.series.rows() >= SERIES_MAX_ROWS || self.series.age() >= SERIES_MAX_AGE {
            self.send_series()?;
        }
        Ok(())
    }

    pub fn fall(&self, fall: Option<&crate::sim::Fall>, at: f64) -> Result<()> {
        if let Some(f) = fall {
            log_event(&self.rec, rerun::TextLogLevel::ERROR, &format!("{} fell at t = {at:.2} s: {f}", self.name))?;
        }
        Ok(())
    }

    pub fn step(&mut self, step: u64, state: &SimState, contacts: &Contacts, balance: Option<&BalanceInfo>) -> Result<()> {
        self.send_series_if_due()?;
        log_step(&self.rec, &mut self.series, &self.paths, step, state, contacts, balance)?;
        if let Some(cam) = &mut self.camera {
            let at = cam.target(state.time, state.base.translation.vector.xy());
            if self.anchor_shown {
                self.series.translation(&self.paths.view_anchor, at);
            } else {
                // The first place goes out before the shape: a shape with no place yet is
                // at the origin, and the view would fly there.
                self.rec.log(self.paths.view_anchor.clone(), &rerun::Transform3D::from_translation(at))?;
                log_anchor(&self.rec, &self.paths.view_anchor, cam.half_size())?;
                self.anchor_shown = true;
            }
        }
        self.contact_events(state, contacts)
    }

    /// Each contact of a link with something other than the floor, the first time it is seen.
    fn contact_events(&mut self, state: &SimState, contacts: &Contacts) -> Result<()> {
        for pair in &contacts.non_foot {
            // A self-contact is listed from both links: report it once.
            let mirrored = matches!(pair.1, Other::Link(m) if m < pair.0);
            if !mirrored && !self.seen.contains(pair) {
                self.seen.push(*pair);
                let text = format!("{}, t = {:.2} s: {}", self.name, state.time, describe_contact(&self.robot, self.scene.as_deref(), pair));
                log::info!("{text}");
                log_event(&self.rec, rerun::TextLogLevel::WARN, &text)?;
            }
        }
        Ok(())
    }
}

impl Drop for StepLog {
    /// Whatever is still held goes out with the stream. Callers send before their
    /// flushes; this covers the viewer's loggers when the lab closes and any logger
    /// dropped on an error path.
    fn drop(&mut self) {
        if let Err(e) = self.send_series() {
            log::warn!("{} series lost: {e:#}", self.name);
        }
    }
}

/// Colours of the velocity plots' axes: vx blue, vy green, vz red.
const AXIS_COLOURS: [[u8; 3]; 3] = [[60, 150, 255], [70, 200, 90], [235, 80, 80]];

/// `c` as robot `name` plots it: robot B's darker, as its lines share A's plots.
fn plot_colour(c: [u8; 3], name: &str) -> [u8; 3] {
    if paths::is_second_robot(name) { c.map(|v| (v as f32 * 0.6) as u8) } else { c }
}

/// Sizes and colours of the per-step markers and the velocity plots, once (static): the
/// rows carry values only. Commanded is drawn paler and thinner than achieved, in the
/// same axis colour.
fn log_marker_styles(rec: &RecordingStream, p: &paths::RobotPaths, name: &str) -> Result<()> {
    // vx and vy are the walker's, averaged over its last step; vz is the base's own now.
    for (k, label) in ["achieved vx", "achieved vy", "vz (instant)"].iter().enumerate() {
        let c = AXIS_COLOURS[k];
        // vz swings with each step (nothing commands it): thin, so the vx and vy it
        // crosses stay readable.
        let width = if k == 2 { 1.0 } else { 2.0 };
        rec.log_static(p.achieved[k].clone(), &rerun::SeriesLines::new().with_colors([plot_colour(c, name)]).with_widths([width]).with_names([format!("{name} {label}")]))?;
        if let Some(commanded) = p.commanded.get(k) {
            let pale = plot_colour(c.map(|v| ((v as u16 + 255) / 2) as u8), name);
            rec.log_static(commanded.clone(), &rerun::SeriesLines::new().with_colors([pale]).with_widths([1.0]).with_names([format!("{name} commanded {}", &label[9..])]))?;
        }
    }
    let points = |radius: f32, colours: &[[u8; 3]]| rerun::Points3D::update_fields().with_radii([radius]).with_colors(colours.iter().copied());
    rec.log_static(p.contact_points.clone(), &points(0.01, &[[255, 80, 40]]))?;
    rec.log_static(p.contact_forces.clone(), &rerun::Arrows3D::update_fields().with_colors([[255u8, 200, 40]]))?;
    rec.log_static(p.com.clone(), &points(0.02, &[[40, 200, 90]]))?;
    rec.log_static(p.footsteps.clone(), &points(0.02, &[[80, 160, 255]]))?;
    rec.log_static(p.zmp.clone(), &points(0.015, &[[255, 255, 255]]))?;
    // The DCM, then the commanded CoP.
    rec.log_static(p.dcm.clone(), &points(0.015, &[[255, 60, 200], [255, 200, 40]]))?;
    rec.log_static(p.support_polygon.clone(), &rerun::LineStrips3D::update_fields().with_colors([[120u8, 255, 120]]))?;
    Ok(())
}

/// The first robot blue-ish, the second orange (latent map, labels).
pub fn robot_colour(name: &str) -> [u8; 3] {
    if paths::is_second_robot(name) { [255, 150, 40] } else { [60, 170, 255] }
}

/// The latent library on its two principal directions, each entry labelled with the
/// style it came from, at the time set.
fn log_latent_map(rec: &RecordingStream, map: &LatentMap) -> Result<()> {
    rec.log(
        paths::LATENT_MAP_LIBRARY,
        &rerun::Points2D::new(map.points.iter().copied())
            // In UI points: libraries span from about 1 to 20 latent units across.
            .with_radii([rerun::components::Radius::new_ui_points(2.5)])
            .with_colors([[170u8, 170, 170]])
            .with_labels(map.labels.iter().map(|l| l.as_str())),
    )?;
    rec.log(paths::LATENT_MAP_LIBRARY_MARGIN, &library_frame(map).map_or_else(no_points, unseen))?;
    Ok(())
}

/// The share of a library's points, at each end of each axis, that the latent map's
/// view may leave out: the view frames an entity's points by their mean +- 2 sigma
/// (rerun's `point_cloud_bounds`), which cut a skewed cloud's tail at the view's edge;
/// the whole bounding box shrank the G1 open library's 198 other points into a corner
/// for its two far outliers (docs/lab.md, "The latent map's bounds stay the viewer's").
const LATENT_MAP_LEFT_OUT: f32 = 0.02;

/// The unseen corners that make the latent map's view hold the library's central
/// points ([`LATENT_MAP_LEFT_OUT`]) and a margin of 4 % of their extent (the robot
/// point's, when they are one point along an axis): two points at c +- a are framed
/// as c +- 2a, so the corners sit at half that extent.
fn library_frame(map: &LatentMap) -> Option<[[f32; 2]; 2]> {
    let [lo, hi] = map.central_extent(LATENT_MAP_LEFT_OUT)?;
    let m = [0, 1].map(|k| if hi[k] > lo[k] { 0.04 * (hi[k] - lo[k]) } else { map.margin()[k] });
    let (c, half) = ([0, 1].map(|k| (lo[k] + hi[k]) / 2.0), [0, 1].map(|k| ((hi[k] - lo[k]) / 2.0 + m[k]) / 2.0));
    Some([[c[0] - half[0], c[1] - half[1]], [c[0] + half[0], c[1] + half[1]]])
}

/// No points: what was at an entity is drawn no more.
fn no_points() -> rerun::Points2D {
    rerun::Points2D::new(Vec::<[f32; 2]>::new())
}

/// Points that hold a 2-D view's default bounds and are not drawn.
fn unseen(corners: [[f32; 2]; 2]) -> rerun::Points2D {
    rerun::Points2D::new(corners).with_radii([0.0]).with_colors([rerun::Color::from_unmultiplied_rgba(0, 0, 0, 0)])
}

/// A recording's step logger with its flushing and progress bar.
struct Recorder<'a> {
    log: StepLog,
    sink: &'a Sink,
    flush_every: u64,
    bar: indicatif::ProgressBar,
}

impl Recorder<'_> {
    /// Logs one step with `f`, flushing once per simulated second so a killed run leaves
    /// a readable file.
    /// After a Ctrl-C ([`crate::interrupt`]) the step is logged, then the run ends.
    fn tick(&mut self, step: u64, f: impl FnOnce(&mut StepLog) -> Result<()>) -> Result<()> {
        f(&mut self.log)?;
        if step.is_multiple_of(self.flush_every) {
            self.log.send_series()?;
            flush_regularly(&self.log.rec, self.sink)?;
        }
        self.bar.inc(1);
        crate::interrupt::check()
    }
}

/// What a recording's header needs from the sim, taken before the loop borrows it.
struct Header {
    robot: Arc<Robot>,
    scene: Option<Arc<Scene>>,
    base: nalgebra::Vector3<f64>,
    control_hz: f64,
    steps: u64,
}

impl Header {
    fn of(sim: &Sim, steps: u64) -> Self {
        Self { robot: sim.robot.clone(), scene: sim.scene.clone(), base: sim.state().base.translation.vector, control_hz: sim.params.control_hz, steps }
    }

    /// The camera of the task the robot starts at: the one whose start is within a
    /// metre (zones lie metres apart; a start is perturbed by centimetres).
    fn eye(&self) -> Option<Eye> {
        let away = |t: &&crate::sim::scene::Task| (t.start.translation.vector - self.base).xy().norm();
        self.scene.as_ref()?.tasks.iter().filter(|t| away(t) < 1.0).min_by(|a, b| away(a).total_cmp(&away(b))).and_then(Eye::of_task)
    }
}

/// The default layout, its 3-D view following robot `name` from `eye`.
fn walking_layout(name: &str, eye: Option<Eye>) -> Layout {
    blueprint(eye.map(|e| (e, paths::view_anchor(name))), true)
}

/// [`walking_layout`] without the velocity plot: standing commands none.
fn standing_layout(name: &str, eye: Option<Eye>) -> Layout {
    blueprint(eye.map(|e| (e, paths::view_anchor(name))), false)
}

/// Opens the recording (laid out by `layout`), logs the scene and robot, runs `body`, then closes the
/// recording (a file is renamed from `.partial` only when all went well, or when
/// Ctrl-C ended it: then it holds the steps taken).
fn record_with<R>(h: Header, sink: &Sink, what: &str, layout: impl FnOnce(&str, Option<Eye>) -> Layout, body: impl FnOnce(&mut Recorder<'_>) -> Result<R>) -> Result<R> {
    let name = h.robot.config.name.clone();
    let eye = h.eye();
    let rec = open_with(sink, &format!("{name} {what}"), layout(&name, eye))?;
    let result = (|| {
        let mut log = StepLog::new(rec.clone(), h.robot.clone(), h.scene.clone(), &name);
        log.header(true, [h.base.x, h.base.y])?;
        if let Some(eye) = eye {
            log.follow(FollowCamera::new(eye));
        }
        let bar = crate::progress::bar(h.steps, "{bar:40} {pos}/{len} steps  {elapsed} (eta {eta})");
        let mut r = Recorder { log, sink, flush_every: h.control_hz.round().max(1.0) as u64, bar };
        let out = body(&mut r);
        let stopped = out.as_ref().err().is_some_and(crate::interrupt::is_interrupted);
        // Read before the bar is finished (which sets it to its length).
        let steps = r.bar.position();
        if out.is_ok() || stopped {
            r.log.send_series()?;
            r.bar.finish_and_clear();
            flush(&rec, sink)?;
        } else if let Err(e) = r.log.send_series() {
            // The plots up to the error, for the partial file left behind; the error
            // that ended the run is the one returned.
            log::warn!("the plots' last rows were not logged: {e:#}");
        }
        if stopped {
            eprintln!("stopped by {} after {steps} of {} control steps", crate::interrupt::cause(), h.steps);
        }
        out
    })();
    match (sink, &result) {
        (Sink::File(path), Ok(_)) => close_file(rec, path)?,
        (Sink::File(path), Err(e)) if crate::interrupt::is_interrupted(e) => {
            let to = super::interrupted_path(path);
            close_file_as(rec, path, &to)?;
            if to == *path {
                eprintln!("wrote {} (the steps before {})", path.display(), crate::interrupt::cause());
            } else {
                eprintln!("wrote {} (the steps before {}; {} is the earlier recording, kept)", to.display(), crate::interrupt::cause(), path.display());
            }
        }
        (Sink::File(path), Err(_)) => {
            log::warn!("incomplete recording left in {}", partial_path(path).display());
            drop(rec);
            super::stream::release(&partial_path(path));
        }
        // Dropping a stream whose viewer went away blocks on its retries; we are exiting anyway.
        (_, Err(_)) => std::mem::forget(rec),
        (_, Ok(_)) => {}
    }
    result
}

/// Why a step fell back, in words: the joints past their limits (in rad) or a non-finite policy.
fn describe_fallback(why: &Fallback, robot: &Robot) -> String {
    match why {
        Fallback::NonFinitePolicy => "the policy's output is not finite".into(),
        Fallback::OutOfBounds(past) => {
            let worst = past.iter().max_by(|a, b| a.by.total_cmp(&b.by));
            let Some(w) = worst else { return "out of bounds".into() };
            let joint = robot.model.joints.get(w.joint).map_or("?", |j| j.name.as_str());
            let more = match past.len() {
                1 => String::new(),
                2 => " (and 1 more joint)".to_string(),
                n => format!(" (and {} more joints)", n - 1),
            };
            // A target a hair past its limit reads as such (1.2e-4), not as 0.000.
            let by = w.by * ACTION_SCALE;
            let by = if by >= 1e-3 { format!("{by:.3}") } else { format!("{by:.1e}") };
            format!("target of {joint} {by} rad past its limit{more}")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What the viewer's 2-D view frames of `points` (rerun's region of interest), `[min, max]`.
    fn framed(points: &[[f32; 2]]) -> [[f32; 2]; 2] {
        let v: Vec<glam::Vec3> = points.iter().map(|p| glam::Vec3::new(p[0], p[1], 0.0)).collect();
        let r = re_viewer::external::re_renderer::util::point_cloud_bounds(&v).region_of_interest;
        [[r.min.x, r.min.y], [r.max.x, r.max.y]]
    }

    #[test]
    fn the_latent_maps_view_holds_the_librarys_bulk_not_its_far_outliers() {
        // 184 entries in a skewed cloud (a tail to +x, as the G1 open library's, and one
        // to -y), and 4 far out at each end of each axis: the 2 % of 200 left out there.
        let tail = |j: usize| -(1.0 - j as f32 / 200.0).ln();
        let mut points: Vec<[f32; 2]> = (0..184).map(|i| [3.0 * tail(i), -2.0 * tail((i * 37) % 184)]).collect();
        let far = |i: usize| 60.0 + i as f32;
        points.extend((0..4).flat_map(|i| [[far(i), 0.0], [-far(i), 0.0], [0.0, far(i) / 2.0], [0.0, -far(i) / 2.0]]));
        let map = LatentMap { mean: vec![], axes: vec![], scales: vec![], points: points.clone(), labels: vec![] };
        let inside = |b: [[f32; 2]; 2], p: &[f32; 2]| (0..2).all(|k| b[0][k] <= p[k] && p[k] <= b[1][k]);
        let cloud_in = |b: [[f32; 2]; 2]| points[..184].iter().filter(|p| inside(b, p)).count();
        // The library's own points leave its tails out of view...
        let own = framed(&points);
        assert!(cloud_in(own) < 178, "{own:?}: {}", cloud_in(own));
        // ...the unseen corners are framed as the 5th lowest to the 5th highest along
        // each axis (4 of 200 left out at each end), 4 % of that wider each way...
        let frame = framed(&library_frame(&map).unwrap());
        for k in 0..2 {
            let mut v: Vec<f32> = points.iter().map(|p| p[k]).collect();
            v.sort_by(f32::total_cmp);
            let (lo, hi) = (v[4], v[195]);
            let (m, tol) = (0.04 * (hi - lo), 1e-3 * (hi - lo));
            assert!((frame[0][k] - (lo - m)).abs() < tol && (frame[1][k] - (hi + m)).abs() < tol, "axis {k}: {frame:?} against {lo}..{hi} +- {m}");
        }
        // ...so the view holds the whole cloud, and not the far ones, which would
        // shrink the rest into a corner.
        let view = [[own[0][0].min(frame[0][0]), own[0][1].min(frame[0][1])], [own[1][0].max(frame[1][0]), own[1][1].max(frame[1][1])]];
        assert_eq!(cloud_in(view), 184, "{view:?}");
        assert!(view[0][0] > -20.0 && view[1][0] < 20.0 && view[0][1] > -15.0 && view[1][1] < 15.0, "{view:?}");
    }
}
