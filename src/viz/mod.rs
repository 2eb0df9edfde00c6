//! Everything sent to Rerun: the scene, the robot's links with their shapes,
//! joint and base time series, contacts; plus the default blueprint.

pub mod dataset;
pub mod eval;
pub mod follow;
pub mod lab;
pub mod paths;
pub mod rrd_file;
pub mod series;
pub mod session;
pub mod training;

use std::path::Path;

use anyhow::{Context, Result};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rerun::blueprint::{Blueprint, ContainerLike, Horizontal, Spatial3DView, TextLogView, TimePanel, TimeSeriesView, Vertical};
use rerun::{RecordingStream, RecordingStreamBuilder};

use crate::control::BalanceInfo;
use crate::robot::{Geom, Robot};
use crate::sim::{Contacts, Scene, SimState};

pub const APP_ID: &str = "dldl-lab";

/// Where a recording goes.
#[derive(Clone, Debug, PartialEq)]
pub enum Sink {
    File(std::path::PathBuf),
    /// Start a `rerun` viewer (must be on PATH) and stream to it.
    Spawn,
    /// Stream to a running viewer, e.g. `rerun+http://127.0.0.1:9876/proxy`.
    Connect(String),
}

/// The default layout: 3-D scene left, its `camera` an eye to start at and the
/// entity to follow then ([`follow`]; with none, the viewer's choice), the events
/// (contacts, falls) below it; commanded vs achieved velocity (`walking`: a standing
/// robot has none), base velocity, height and joints right.
pub fn blueprint(camera: Option<(Eye, String)>, walking: bool) -> Layout {
    let mut eyes = vec![];
    let mut plots: Vec<ContainerLike> = vec![];
    let mut shares = vec![];
    let mut looks = vec![];
    let (events, text_logs) = events_view();
    if walking {
        let velocity = TimeSeriesView::new("Commanded vs achieved velocity").with_origin(paths::VELOCITY_PLOTS).into();
        looks.extend(PlotLook::velocity(&velocity, true));
        plots.push(velocity);
        shares.push(2.0);
    }
    plots.extend([
        TimeSeriesView::new("Base velocity").with_origin(paths::BASE_PLOTS).into(),
        TimeSeriesView::new("Base height").with_origin(paths::HEIGHT_PLOTS).into(),
        TimeSeriesView::new("Joint positions").with_origin(paths::JOINT_PLOTS).into(),
    ]);
    shares.extend([2.0, 1.0, 2.0]);
    let blueprint = Blueprint::new(Horizontal::new([
        Vertical::new([view_with_eye(Spatial3DView::new("Warehouse").with_origin(paths::WORLD), camera, &mut eyes), events]).with_row_shares([5.0, 1.0]).into(),
        Vertical::new(plots).with_row_shares(shares).into(),
    ])
    .with_column_shares([3.0, 2.0]))
    .with_time_panel(TimePanel::new().with_timeline(paths::SIM_TIME));
    Layout { blueprint, eyes, plots: looks, text_logs }
}

/// A recording laid out as a walking one, its camera the viewer's choice.
pub fn open(sink: &Sink, recording_name: &str) -> Result<RecordingStream> {
    open_with(sink, recording_name, blueprint(None, true))
}

/// Where a 3-D view's camera starts: its position and the point it looks at (and
/// orbits), world frame, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Eye {
    pub position: [f32; 3],
    pub target: [f32; 3],
}

impl Eye {
    /// A task's camera (`sim::Task::view`).
    pub fn of_task(task: &crate::sim::scene::Task) -> Option<Self> {
        let p = |v: &nalgebra::Point3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        task.view.as_ref().map(|(eye, target)| Eye { position: p(eye), target: p(target) })
    }
}

/// A blueprint and where its 3-D views' cameras start. re_sdk 0.36's blueprint builder
/// sets no 3-D view property, so [`send_layout`] adds the eyes as rows of the
/// blueprint's own store, where the viewer reads a view's properties.
pub struct Layout {
    pub blueprint: Blueprint,
    pub eyes: Vec<ViewEye>,
    /// How some time series views draw (their legend, their y range): set as the eyes
    /// are, the builder having no view properties either.
    pub plots: Vec<PlotLook>,
    /// Text log views (blueprint paths) drawn without their entity path column: every
    /// event is at one path, and the column took the width the messages need.
    pub text_logs: Vec<rerun::EntityPath>,
}

/// A time series view's legend and y range.
#[derive(Clone, Debug, PartialEq)]
pub struct PlotLook {
    /// The view's blueprint path.
    pub view: rerun::EntityPath,
    /// The corner the legend sits in; none: no legend (series told apart by colour and
    /// named on hover, where a legend would cover the plot).
    pub legend: Option<rerun::blueprint::components::Corner2D>,
    /// The y axis's range at the start (zoomable), instead of the data's: one series'
    /// spikes (a falling base's vz) flattened the others.
    pub y_range: Option<[f64; 2]>,
}

impl PlotLook {
    /// The look of `view` (a time series view as a layout's entry).
    pub fn of(view: &ContainerLike, legend: Option<rerun::blueprint::components::Corner2D>, y_range: Option<[f64; 2]>) -> Option<Self> {
        Some(Self { view: view_path(view)?, legend, y_range })
    }

    /// A commanded-vs-achieved velocity view's look: on [`VELOCITY_Y_RANGE`] (a fall's
    /// vz no longer sets it), its legend (`with_legend`) in the bottom left, below the
    /// walk (vx forward, vy small) and over the oldest steps, not the newest the view
    /// follows on its right.
    pub fn velocity(view: &ContainerLike, with_legend: bool) -> Option<Self> {
        Self::of(view, with_legend.then_some(rerun::blueprint::components::Corner2D::LeftBottom), Some(VELOCITY_Y_RANGE))
    }
}

/// The events (contacts, fallbacks, falls) as a text log, and its path for
/// [`Layout::text_logs`] (its columns: level and text).
pub fn events_view() -> (ContainerLike, Vec<rerun::EntityPath>) {
    let events: ContainerLike = TextLogView::new("Events").with_origin(paths::INFO).into();
    let text_logs = view_path(&events).into_iter().collect();
    (events, text_logs)
}

/// A view's blueprint path (none for a container).
pub fn view_path(view: &ContainerLike) -> Option<rerun::EntityPath> {
    match view {
        ContainerLike::View(v) => Some(v.blueprint_path()),
        _ => None,
    }
}

/// The velocity plots' y range at the start (m/s): the archive's descriptor bounds,
/// +-0.5 m/s, with room around them.
pub const VELOCITY_Y_RANGE: [f64; 2] = [-0.6, 0.6];

/// A 3-D view's camera: where it starts and the entity it then tracks.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewEye {
    /// The view's blueprint path.
    pub view: rerun::EntityPath,
    pub eye: Eye,
    /// The anchor the view follows (its robot's [`paths::view_anchor`], see [`follow`]).
    pub follows: String,
}

impl From<Blueprint> for Layout {
    fn from(blueprint: Blueprint) -> Self {
        Layout { blueprint, eyes: vec![], plots: vec![], text_logs: vec![] }
    }
}

/// `view` as a layout's entry, its `camera` (an eye and the entity it follows; if
/// any) noted in `eyes`.
pub fn view_with_eye(view: impl Into<ContainerLike>, camera: Option<(Eye, String)>, eyes: &mut Vec<ViewEye>) -> ContainerLike {
    let view = view.into();
    if let (Some((eye, follows)), Some(path)) = (camera, view_path(&view)) {
        eyes.push(ViewEye { view: path, eye, follows });
    }
    view
}

/// Sends `layout` to `rec` as the default blueprint, made active (as
/// `RecordingStreamBuilder::with_blueprint` does), its eyes with it.
pub fn send_layout(rec: &RecordingStream, layout: Layout) -> Result<()> {
    use rerun::blueprint::BlueprintActivation;
    use rerun::external::re_sdk_types::blueprint::archetypes::EyeControls3D;
    use rerun::log::LogMsg;
    // Logging off (`RERUN=off`): rerun's blueprint maker makes nothing and then panics.
    if !rec.is_enabled() {
        return Ok(());
    }
    let activation = BlueprintActivation { make_active: true, make_default: true };
    if layout.eyes.is_empty() && layout.plots.is_empty() && layout.text_logs.is_empty() {
        return layout.blueprint.send(rec, activation).context("cannot send the blueprint");
    }
    // The blueprint's messages as rerun makes them, caught in memory.
    let (mem, storage) = RecordingStreamBuilder::new(APP_ID).memory().context("cannot make the blueprint")?;
    layout.blueprint.send(&mem, activation).context("cannot make the blueprint")?;
    mem.flush_blocking().context("cannot make the blueprint")?;
    let mut msgs = storage.take();
    let cmd = msgs.iter().position(|m| matches!(m, LogMsg::BlueprintActivationCommand(_))).map(|i| msgs.remove(i));
    let Some(LogMsg::BlueprintActivationCommand(cmd)) = cmd else {
        anyhow::bail!("rerun made a blueprint without its activation command");
    };
    let id = cmd.blueprint_id.clone();
    // The memory stream's own recording is not the blueprint's.
    msgs.retain(|m| m.store_id() == &id);
    // The eyes (and legends), in the same blueprint store, at the time rerun logs the
    // blueprint at: re_sdk's builder sets no view property.
    let (eyes, eye_rows) = RecordingStreamBuilder::new(id.application_id().clone())
        .recording_id(id.recording_id().clone())
        .blueprint()
        .memory()
        .context("cannot make the blueprint")?;
    eyes.set_time_sequence("blueprint", 0);
    for v in &layout.eyes {
        let controls = EyeControls3D::new().with_position(v.eye.position).with_look_target(v.eye.target).with_tracking_entity(v.follows.as_str());
        eyes.log(format!("{}/EyeControls3D", v.view), &controls)?;
    }
    for view in &layout.text_logs {
        use rerun::external::re_sdk_types::blueprint::{archetypes::TextLogColumns, datatypes::{TextLogColumn, TextLogColumnKind}};
        let column = |kind, visible: bool| TextLogColumn { kind, visible: visible.into() };
        let columns = [column(TextLogColumnKind::EntityPath, false), column(TextLogColumnKind::LogLevel, true), column(TextLogColumnKind::Body, true)];
        eyes.log(format!("{view}/TextLogColumns"), &TextLogColumns::new().with_text_log_columns(columns))?;
    }
    for p in &layout.plots {
        use rerun::external::re_sdk_types::blueprint::archetypes::{PlotLegend, ScalarAxis};
        let legend = PlotLegend::new().with_visible(p.legend.is_some());
        let legend = match p.legend {
            Some(corner) => legend.with_corner(corner),
            None => legend,
        };
        eyes.log(format!("{}/PlotLegend", p.view), &legend)?;
        if let Some(range) = p.y_range {
            eyes.log(format!("{}/ScalarAxis", p.view), &ScalarAxis::new().with_range(range).with_zoom_lock(false))?;
        }
    }
    eyes.flush_blocking().context("cannot make the blueprint")?;
    msgs.extend(eye_rows.take().into_iter().filter(|m| matches!(m, LogMsg::ArrowMsg(..))));
    rec.send_blueprint(msgs, cmd);
    Ok(())
}

/// [`open`] with another default layout.
pub fn open_with(sink: &Sink, recording_name: &str, layout: impl Into<Layout>) -> Result<RecordingStream> {
    let rec = open_bare(sink, recording_name)?;
    send_layout(&rec, layout.into())?;
    Ok(rec)
}

/// A stream to `sink`, no blueprint sent yet.
fn open_bare(sink: &Sink, recording_name: &str) -> Result<RecordingStream> {
    check_logging_on()?;
    let b = RecordingStreamBuilder::new(APP_ID).recording_name(recording_name);
    Ok(match sink {
        Sink::File(path) => {
            crate::fsutil::check_not_folder(path)?;
            crate::fsutil::create_parent(path)?;
            let partial = partial_path(path);
            claim(&partial)?;
            let (rec, status) = at_background_priority(|| stream_to_file(b, &partial)).inspect_err(|_| release(&partial))?;
            watch_claim(&partial, status);
            rec
        }
        Sink::Spawn => b.spawn().context("cannot spawn a Rerun viewer (is `rerun` on PATH?)")?,
        Sink::Connect(addr) => {
            check_listening(addr)?;
            b.connect_grpc_opts(addr.clone()).with_context(|| format!("cannot connect to viewer at {addr}"))?
        }
    })
}

/// A stream written to `partial` by our [`rrd_file::RrdFile`] (rerun's `FileSink`
/// does not say when it fails), and what happens to that writing.
fn stream_to_file(b: RecordingStreamBuilder, partial: &Path) -> Result<(RecordingStream, std::sync::Arc<rrd_file::WriteStatus>)> {
    let sink = rrd_file::RrdFile::create(partial)?;
    let status = sink.status();
    let (_, store_info, properties, batcher_config, batcher_hooks, _) = b.into_args();
    let rec = RecordingStream::new(store_info, properties, batcher_config, batcher_hooks, Box::new(sink)).with_context(|| format!("cannot write recording {}", partial.display()))?;
    Ok((rec, status))
}

/// rerun's `RERUN` environment variable (`off`, `0`, `false`) makes every stream a
/// disabled one that takes everything and keeps nothing: an empty file, a blank
/// viewer. Said instead.
pub fn check_logging_on() -> Result<()> {
    if !rerun::decide_logging_enabled(true) {
        anyhow::bail!("rerun's logging is off in this environment (RERUN={}): nothing would be recorded or shown; unset RERUN", std::env::var("RERUN").unwrap_or_default());
    }
    Ok(())
}

/// Runs `f` on a thread at background priority (nice 10), so the threads it starts
/// inherit it: rerun's chunk batcher and sending thread and our file writer, which
/// encode and write a recording while the simulation runs. On a machine with few
/// cores the scheduler then gives the simulation's thread precedence over them.
fn at_background_priority<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    std::thread::scope(|s| {
        s.spawn(|| {
            lower_this_threads_priority();
            f()
        })
        .join()
        .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
    })
}

/// Nice 10 for the calling thread (Linux keeps the nice value per thread). Failing
/// leaves the priority as it was: it only changes who waits when cores are short.
pub fn lower_this_threads_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: plain system calls on the calling thread's own id.
    unsafe {
        libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, 10);
    }
}

/// Where a recording is written until it is complete: `NAME.rrd.partial`, renamed
/// to `NAME.rrd` at the end, so a failed run never replaces an earlier recording
/// (and a killed one leaves a readable `.partial`, flushed every simulated second).
pub fn partial_path(path: &Path) -> std::path::PathBuf {
    crate::fsutil::with_suffix(path, ".partial")
}

/// A recording written to `NAME.rrd.partial` and moved to `NAME.rrd` by
/// [`FileLog::finish`] (training curves, evaluation results).
pub struct FileLog {
    pub rec: RecordingStream,
    partial: std::path::PathBuf,
    out: std::path::PathBuf,
}

impl FileLog {
    pub fn create(out: &Path, title: &str, layout: impl Into<Layout>) -> Result<Self> {
        let rec = open_with(&Sink::File(out.to_path_buf()), title, layout)?;
        Ok(Self { rec, partial: partial_path(out), out: out.to_path_buf() })
    }

    /// Where the recording ends up.
    pub fn path(&self) -> &Path {
        &self.out
    }

    /// Writes out everything logged so far (the `.partial` stays readable if the
    /// process dies after this).
    pub fn flush(&self) -> Result<()> {
        flush_file(&self.rec, &self.partial, FLUSH_STALL_TIMEOUT)
    }

    /// [`flush_regularly`] of this file, to run on another thread (the stream is shared,
    /// not moved).
    pub fn flusher(&self) -> impl FnOnce() -> Result<()> + Send + 'static {
        let (rec, sink) = (self.rec.clone(), Sink::File(self.out.clone()));
        move || flush_regularly(&rec, &sink)
    }

    /// Where it is written until it is finished.
    pub fn partial(&self) -> &Path {
        &self.partial
    }

    /// Gives up a recording whose writer is not held: stopped at an error (its stream's
    /// close then writes nothing), or held with a handle already forgotten by the flush
    /// that found it ([`flush_or_give_up`]). The stream closed, the file left as its
    /// `.partial`, its lock let go.
    pub fn give_up(self) {
        drop(self.rec);
        release(&self.partial);
    }

    /// Gives up a recording whose writer may be held ([`WriteWatch`]) or is still
    /// writing: left as its `.partial`, its lock let go, its stream not waited for
    /// (dropping its last handle would join the writer's thread).
    pub fn abandon(self) {
        std::mem::forget(self.rec);
        release(&self.partial);
    }

    /// Flushes and moves the recording into place.
    pub fn finish(self) -> Result<()> {
        self.finish_within(FLUSH_STALL_TIMEOUT)
    }

    /// Drops a recording that has nothing worth keeping (a run that failed before its
    /// first row): its `.partial` removed, its lock let go.
    pub fn discard(self) {
        drop(self.rec);
        let _ = std::fs::remove_file(&self.partial);
        release(&self.partial);
    }

    /// [`Self::finish`], giving up after `stall` with no progress. A recording that
    /// cannot be flushed stays the `.partial` it is, and lets its lock go now rather
    /// than at exit (the lab's next recording takes another name, since this
    /// `.partial` is there; a later `--out` of this name may empty it).
    fn finish_within(self, stall: std::time::Duration) -> Result<()> {
        if let Err(e) = flush_file(&self.rec, &self.partial, stall) {
            self.give_up();
            return Err(e);
        }
        close_file(self.rec, &self.out)
    }
}

/// Closes a file recording (dropping the stream writes the footer) and moves its
/// `.partial` to `path`.
pub fn close_file(rec: RecordingStream, path: &Path) -> Result<()> {
    close_file_as(rec, path, path)
}

/// [`close_file`], the recording meant for `path` moved to `to` instead.
/// A recording whose writing failed (its footer included) is not moved: it stays the
/// `.partial` it is, readable up to the error.
pub fn close_file_as(rec: RecordingStream, path: &Path, to: &Path) -> Result<()> {
    drop(rec);
    let partial = partial_path(path);
    let moved = match write_error(&partial) {
        Some(e) => Err(anyhow::anyhow!("{e}; the recording is left as {}, readable up to there", partial.display())),
        None => std::fs::rename(&partial, to).with_context(|| format!("cannot move {} to {}", partial.display(), to.display())),
    };
    release(&partial);
    moved
}

/// Where a run cut short by Ctrl-C puts its recording meant for `path`: `path` itself,
/// unless a recording is there already (an earlier run's, which the cut run must not
/// replace); then the first of `NAME.interrupted.rrd`, `NAME.interrupted-2.rrd`, ...
/// that is free.
pub fn interrupted_path(path: &Path) -> std::path::PathBuf {
    if !path.exists() {
        return path.to_path_buf();
    }
    let stem = path.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
    unused_recording_path(path.parent().unwrap_or(Path::new("")), &format!("{stem}.interrupted"))
}

/// `dir/STEM.rrd`, or `STEM-2.rrd`, `STEM-3.rrd`, ...: the first no recording has (nor
/// a `.partial` of one), so a recording started within the same stamp as another
/// never replaces it.
pub fn unused_recording_path(dir: &Path, stem: &str) -> std::path::PathBuf {
    (1..)
        .map(|k| dir.join(if k == 1 { format!("{stem}.rrd") } else { format!("{stem}-{k}.rrd") }))
        .find(|p| !p.exists() && !partial_path(p).exists())
        .expect("an unbounded range of names")
}

/// The `.partial`s this process writes, each held with an exclusive lock (`flock`):
/// two runs given one `--out` would otherwise write into one file, each truncating
/// the other's stream. The lock goes with the process, so a killed run's file is
/// taken over by the next.
/// Beside each lock, its writer's status once the file is being written.
static WRITING: std::sync::Mutex<std::collections::BTreeMap<std::path::PathBuf, Claim>> = std::sync::Mutex::new(std::collections::BTreeMap::new());

struct Claim {
    _lock: std::fs::File,
    status: Option<std::sync::Arc<rrd_file::WriteStatus>>,
}

fn writing() -> std::sync::MutexGuard<'static, std::collections::BTreeMap<std::path::PathBuf, Claim>> {
    WRITING.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Locks `partial` for this run, or says who holds it.
fn claim(partial: &Path) -> Result<()> {
    let file = crate::fsutil::lock_partial(partial, "recording")?;
    writing().insert(partial.to_path_buf(), Claim { _lock: file, status: None });
    Ok(())
}

/// Keeps the status of the writing of `partial` (claimed) beside its lock.
fn watch_claim(partial: &Path, status: std::sync::Arc<rrd_file::WriteStatus>) {
    if let Some(c) = writing().get_mut(partial) {
        c.status = Some(status);
    }
}

/// What happens to the writing of `partial`, a recording this process writes.
fn write_status(partial: &Path) -> Option<std::sync::Arc<rrd_file::WriteStatus>> {
    writing().get(partial).and_then(|c| c.status.clone())
}

/// Why the writing of `partial`, a recording this process writes, failed, if it did.
pub fn write_error(partial: &Path) -> Option<String> {
    write_status(partial).and_then(|s| s.error().map(str::to_string))
}

/// Lets `partial` go (after it was moved into place, or given up).
fn release(partial: &Path) {
    writing().remove(partial);
}

/// Fails fast when nothing listens at a viewer URL (the SDK would retry forever).
fn check_listening(url: &str) -> Result<()> {
    use std::net::ToSocketAddrs;
    let rest = url.split_once("://").map(|(_, r)| r).unwrap_or(url);
    let hostport = rest.split('/').next().unwrap_or(rest);
    let addrs: Vec<_> = hostport
        .to_socket_addrs()
        .with_context(|| format!("viewer address '{url}' has no host:port (e.g. rerun+http://127.0.0.1:9876/proxy)"))?
        .collect();
    for a in &addrs {
        if std::net::TcpStream::connect_timeout(a, std::time::Duration::from_secs(2)).is_ok() {
            return Ok(());
        }
    }
    anyhow::bail!("no Rerun viewer is listening at {url} (start one with `rerun --serve-grpc --port PORT`)")
}

/// The flush a long recording makes once per simulated second, so a killed run
/// leaves a readable file: a file's is started and not waited for (waiting for rerun's
/// writer cost the loop ~20 ms a time on a 2-core VM, `dldl bench lab --record`); a
/// viewer's is [`flush`].
pub fn flush_regularly(rec: &RecordingStream, sink: &Sink) -> Result<()> {
    match sink {
        Sink::File(path) => {
            // A flush not waited for says nothing itself: the writer's error, and a
            // disk about to fill, are asked here.
            let partial = partial_path(path);
            if let Some(e) = write_error(&partial) {
                anyhow::bail!("{e}");
            }
            if let Some(free) = crate::fsutil::free_bytes(&partial).filter(|f| *f < DISK_FULL_BELOW) {
                anyhow::bail!("cannot write recording {}: its disk is full ({free} bytes free)", partial.display());
            }
            rec.flush_async().with_context(|| format!("cannot write recording {}", path.display()))
        }
        Sink::Spawn | Sink::Connect(_) => flush(rec, sink),
    }
}

/// Flushes a stream: blocking for a file; for a viewer at most a few seconds, so a
/// viewer that isn't there is an error instead of a hang.
pub fn flush(rec: &RecordingStream, sink: &Sink) -> Result<()> {
    match sink {
        Sink::File(path) => flush_file(rec, &partial_path(path), FLUSH_STALL_TIMEOUT),
        Sink::Spawn | Sink::Connect(_) => rec
            .flush_with_timeout(std::time::Duration::from_secs(5))
            .with_context(|| format!("the Rerun viewer ({sink:?}) did not take the data within 5 s; is it running?")),
    }
}

/// How long a flush may go without progress before it counts as stuck: a writer that
/// fails says so at once ([`rrd_file`]), but one held inside a write (a network disk
/// that stopped answering) holds every flush behind it. A 300 s `dldl record` wrote
/// its 20 MB in 6 s here, so a minute with the file not growing is no slow disk.
pub const FLUSH_STALL_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(60);

/// Flushes a file recording written to `partial`: [`flush_or_give_up`] watching it grow.
fn flush_file(rec: &RecordingStream, partial: &Path, stall: std::time::Duration) -> Result<()> {
    flush_or_give_up(rec, &format!("recording {}", partial.display()), Some(partial), stall)
}

/// Flushes `rec` (`what` in errors), waiting as long as `file` (if any) keeps
/// growing, and giving up once it counts as stuck ([`WriteWatch`]).
pub fn flush_or_give_up(rec: &RecordingStream, what: &str, file: Option<&Path>, stall: std::time::Duration) -> Result<()> {
    let mut watch = file.map(|f| WriteWatch::new(f, stall));
    let since = std::time::Instant::now();
    loop {
        match rec.flush_with_timeout(stall.min(std::time::Duration::from_secs(1))) {
            Ok(()) => return Ok(()),
            Err(rerun::sink::SinkFlushError::Timeout) => {
                let why = match &mut watch {
                    Some(w) => w.stuck(),
                    None => (since.elapsed() >= stall).then(|| format!("it made no progress for {} s", stall.as_secs_f64())),
                };
                if let Some(why) = why {
                    // The stream's sending thread waits on for ever, and dropping the
                    // stream's last handle would join it: this one is never dropped.
                    std::mem::forget(rec.clone());
                    anyhow::bail!("cannot write {what}: {why}");
                }
            }
            Err(e) => match file.and_then(write_error) {
                // The writer's own error names the file.
                Some(why) => anyhow::bail!("{why}"),
                None => return Err(e).with_context(|| format!("cannot write {what}")),
            },
        }
    }
}

/// Below this many bytes free, a file recording's disk counts as full: its regular
/// flush is an error ([`flush_regularly`]), before its writes fail and the disk has
/// no room left for anything else.
pub const DISK_FULL_BELOW: u64 = 1 << 20;

/// Watches a recording being written, for a writer held inside a write: every flush
/// then waits behind it, and so would a thread that flushes, for as long as it is held.
pub struct WriteWatch {
    file: std::path::PathBuf,
    stall: std::time::Duration,
    last: Option<u64>,
    since: std::time::Instant,
    /// Its writer's, when this process writes it: where the hold is.
    status: Option<std::sync::Arc<rrd_file::WriteStatus>>,
}

impl WriteWatch {
    pub fn new(file: &Path, stall: std::time::Duration) -> Self {
        let mut w = Self { file: file.to_path_buf(), stall, last: None, since: std::time::Instant::now(), status: write_status(file) };
        w.last = w.size();
        w
    }

    fn size(&self) -> Option<u64> {
        std::fs::metadata(&self.file).ok().map(|m| m.len())
    }

    /// Why the writing counts as stopped, looked at now: the file has not grown for
    /// `stall`, and where the hold is, when its writer is known: inside its write, or
    /// before the file (the writer waiting for bytes). A write that fails is no stop:
    /// the flush says it at once.
    pub fn stuck(&mut self) -> Option<String> {
        let now = self.size();
        if now != self.last {
            (self.last, self.since) = (now, std::time::Instant::now());
            return None;
        }
        if self.since.elapsed() < self.stall {
            return None;
        }
        let stall = self.stall.as_secs_f64();
        if let Some(e) = self.status.as_ref().and_then(|s| s.error()) {
            return Some(format!("it took no bytes for {stall} s, its writer stopped ({e})"));
        }
        Some(match self.status.as_ref().map(|s| s.in_write_for()) {
            Some(Some(held)) => format!("it took no bytes for {stall} s, its writer inside one write for {:.1} s (a disk that stopped answering?)", held.as_secs_f64()),
            Some(None) => format!("it took no bytes for {stall} s while its writer waited for them: what held them was before the file (the viewer's stream?)"),
            None => format!("its writer made no progress for {stall} s (held inside a write?)"),
        })
    }
}

fn f3(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

fn quat(q: &UnitQuaternion<f64>) -> rerun::Quaternion {
    let q = q.quaternion();
    rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32])
}

const KIND_COLOURS: [(&str, [u8; 3]); 5] = [
    ("door_frame", [120, 120, 130]),
    ("shutter", [200, 150, 60]),
    ("conveyor", [70, 90, 160]),
    ("cargo", [170, 120, 70]),
    ("obstacle", [190, 60, 50]),
];

/// Logs a floor tile around `centre` (static), `half` metres each way.
pub fn log_floor(rec: &RecordingStream, centre: [f64; 2], half: [f64; 2]) -> Result<()> {
    rec.log_static(
        paths::FLOOR,
        &rerun::Boxes3D::from_centers_and_half_sizes(
            [[centre[0] as f32, centre[1] as f32, -0.005]],
            [[half[0] as f32, half[1] as f32, 0.005]],
        )
        .with_colors([[60u8, 60, 60]])
        .with_fill_mode(rerun::FillMode::Solid),
    )?;
    Ok(())
}

/// Logs the scene's boxes and a floor under them (static).
pub fn log_scene(rec: &RecordingStream, scene: &Scene) -> Result<()> {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in scene.objects.iter().map(|o| o.pose.translation.vector).chain(scene.tasks.iter().map(|t| t.start.translation.vector)) {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if lo[0].is_finite() {
        let margin = scene.scale * 1.5;
        log_floor(rec, [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0], [(hi[0] - lo[0]) / 2.0 + margin, (hi[1] - lo[1]) / 2.0 + margin])?;
    }
    for o in &scene.objects {
        let colour = KIND_COLOURS.iter().find(|(k, _)| *k == o.kind).map(|(_, c)| *c).unwrap_or([150, 150, 150]);
        rec.log_static(
            paths::scene_object(&o.name),
            &rerun::Boxes3D::from_centers_and_half_sizes([f3(&o.pose.translation.vector)], [f3(&o.half)])
                .with_quaternions([quat(&o.pose.rotation)])
                .with_colors([colour])
                .with_fill_mode(rerun::FillMode::Solid),
        )?;
    }
    Ok(())
}

/// Logs each link's collision shapes (static, in the link frame), under entity name `name`
/// (the robot's own, or another for a second robot in the same recording).
pub fn log_robot_shapes(rec: &RecordingStream, robot: &Robot, name: &str) -> Result<()> {
    for (i, link) in robot.model.links.iter().enumerate() {
        // Drawn in the link's frame, which each step's `link_poses` row places.
        let frame = rerun::CoordinateFrame::new(paths::link_frame(name, &link.name));
        let log = |kind: &str, shapes: &dyn rerun::AsComponents| rec.log_static(paths::link_shapes(name, &link.name, kind), &[shapes, &frame as &dyn rerun::AsComponents]);
        let colour: [u8; 3] = if robot.feet.contains(&i) { [40, 40, 40] } else { [200, 200, 210] };
        let (mut boxes, mut cyls, mut caps, mut balls) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for s in &link.collisions {
            match &s.geom {
                Geom::Box { half } => boxes.push((s.pose, *half)),
                Geom::Cylinder { half_length, radius } => cyls.push((s.pose, *half_length, *radius)),
                Geom::Capsule { half_length, radius } => caps.push((s.pose, *half_length, *radius)),
                Geom::Sphere { radius } => balls.push((s.pose, *radius)),
                Geom::Hull { points, .. } => {
                    // Drawn as its bounding box.
                    let (lo, hi) = points.iter().fold(
                        (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY)),
                        |(lo, hi), p| (lo.inf(&p.coords), hi.sup(&p.coords)),
                    );
                    let c = s.pose * nalgebra::Point3::from((lo + hi) / 2.0);
                    boxes.push((Isometry3::from_parts(c.coords.into(), s.pose.rotation), (hi - lo) / 2.0));
                }
            }
        }
        if !boxes.is_empty() {
            log(
                "boxes",
                &rerun::Boxes3D::from_centers_and_half_sizes(
                    boxes.iter().map(|(p, _)| f3(&p.translation.vector)),
                    boxes.iter().map(|(_, h)| f3(h)),
                )
                .with_quaternions(boxes.iter().map(|(p, _)| quat(&p.rotation)))
                .with_colors([colour])
                .with_fill_mode(rerun::FillMode::Solid),
            )?;
        }
        if !cyls.is_empty() {
            log(
                "cylinders",
                &rerun::Cylinders3D::from_lengths_and_radii(
                    cyls.iter().map(|(_, h, _)| (2.0 * h) as f32),
                    cyls.iter().map(|(_, _, r)| *r as f32),
                )
                .with_centers(cyls.iter().map(|(p, _, _)| f3(&p.translation.vector)))
                .with_quaternions(cyls.iter().map(|(p, _, _)| quat(&p.rotation)))
                .with_colors([colour]),
            )?;
        }
        if !caps.is_empty() {
            // Rerun capsules start at their origin and run along +z.
            log(
                "capsules",
                &rerun::Capsules3D::from_lengths_and_radii(
                    caps.iter().map(|(_, h, _)| (2.0 * h) as f32),
                    caps.iter().map(|(_, _, r)| *r as f32),
                )
                .with_translations(caps.iter().map(|(p, h, _)| f3(&(p.translation.vector - p.rotation * Vector3::z() * *h))))
                .with_quaternions(caps.iter().map(|(p, _, _)| quat(&p.rotation)))
                .with_colors([colour]),
            )?;
        }
        if !balls.is_empty() {
            log(
                "spheres",
                &rerun::Ellipsoids3D::from_centers_and_radii(
                    balls.iter().map(|(p, _)| f3(&p.translation.vector)),
                    balls.iter().map(|(_, r)| *r as f32),
                )
                .with_colors([colour]),
            )?;
        }
    }
    rec.log_static(paths::joint_positions(name), &rerun::SeriesLines::new().with_names(robot.model.joints.iter().map(|j| format!("{name} {}", j.name))))?;
    for kind in ["linvel", "angvel"] {
        rec.log_static(paths::base_velocity(name, kind), &rerun::SeriesLines::new().with_names(["x", "y", "z"].map(|a| format!("{name} {kind} {a}"))))?;
    }
    Ok(())
}

/// Logs one control step of a robot (its entities `p`) into `series`, a row at the
/// step's time: link poses, joints, base velocity, contacts, CoM.
pub fn log_step(
    rec: &RecordingStream,
    series: &mut series::SeriesBuffer,
    p: &paths::RobotPaths,
    step: u64,
    state: &SimState,
    contacts: &Contacts,
    balance: Option<&BalanceInfo>,
) -> Result<()> {
    set_step_time(rec, step, state.time);
    series.begin_row(rec)?;
    for (frame, pose) in p.link_frames.iter().zip(&state.link_poses) {
        series.frame_transform(&p.link_poses, frame, f3(&pose.translation.vector), quat(&pose.rotation));
    }
    series.scalars(&p.joints, state.q.iter().copied());
    series.scalars(&p.linvel, [0, 1, 2].map(|k| state.base_linvel[k]));
    series.scalars(&p.angvel, [0, 1, 2].map(|k| state.base_angvel[k]));
    series.scalars(&p.height, [state.base.translation.z]);
    series.points(&p.contact_points, contacts.points.iter().map(|c| f3(&c.position)));
    // Arrow length: 1 m per 500 N.
    series.arrows(&p.contact_forces, contacts.points.iter().map(|c| (f3(&(c.force / 500.0)), f3(&c.position))));
    if let Some(b) = balance {
        series.points(&p.com, [f3(&b.com)]);
    }
    Ok(())
}

/// The time a control step's data is logged at, on this thread: its step and simulated time.
/// Not on a disabled stream (`bench lab`'s logging-off loop), which warns of it.
pub fn set_step_time(rec: &RecordingStream, step: u64, time: f64) {
    if rec.is_enabled() {
        rec.set_time_sequence(paths::STEP, step as i64);
        rec.set_duration_secs(paths::SIM_TIME, time);
    }
}

/// The lab's own step for what is logged next on this thread (not on a disabled stream,
/// as [`set_step_time`]).
pub fn set_lab_step(rec: &RecordingStream, lab_step: u64) {
    if rec.is_enabled() {
        rec.set_time_sequence(paths::LAB_STEP, lab_step as i64);
    }
}

/// Writes a one-line event into the recording's log at `level`
/// (`rerun::TextLogLevel::{ERROR, WARN, INFO}`: the Events view colours it).
pub fn log_event(rec: &RecordingStream, level: &str, text: &str) -> Result<()> {
    rec.log(paths::events(), &rerun::TextLog::new(text).with_level(level))?;
    Ok(())
}

/// True if `path` ends in `.rrd`.
pub fn is_rrd(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "rrd")
}

/// The nice value of each of this process's threads named `name` (Linux /proc), for tests.
#[cfg(all(test, target_os = "linux"))]
pub(crate) fn nice_of_threads(name: &str) -> Vec<i64> {
    let mut nice = vec![];
    for task in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
        let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        if comm.trim() != name {
            continue;
        }
        // A thread of another test may end between the listing and this read.
        let Ok(stat) = std::fs::read_to_string(task.path().join("stat")) else { continue };
        // Fields after the parenthesised command; nice is field 19 of stat(5).
        let rest = &stat[stat.rfind(')').unwrap() + 2..];
        nice.push(rest.split(' ').nth(16).unwrap().parse().unwrap());
    }
    nice
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A recording that grows is not stuck; one that stops is, once it has not grown
    /// for the stall (its disk here is not full).
    #[test]
    fn a_write_watch_counts_a_file_stuck_only_once_it_stops_growing_for_the_stall() {
        use std::io::Write;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.rrd.partial");
        let mut f = std::fs::File::create(&path).unwrap();
        assert!(crate::fsutil::free_bytes(&path).is_some_and(|b| b >= super::DISK_FULL_BELOW), "this test's disk has room");
        let mut w = super::WriteWatch::new(&path, std::time::Duration::from_millis(500));
        f.write_all(b"RRF2").unwrap();
        assert_eq!(w.stuck(), None, "it grew");
        assert_eq!(w.stuck(), None, "not grown, within the stall");
        std::thread::sleep(std::time::Duration::from_millis(600));
        assert!(w.stuck().is_some_and(|why| why.contains("made no progress for 0.5 s")));
        f.write_all(b"more").unwrap();
        assert_eq!(w.stuck(), None, "it grew again");
        // A folder that does not exist yet is asked of its nearest that does.
        assert!(crate::fsutil::free_bytes(&dir.path().join("a/b/c")).is_some());
    }

    /// A watched recording that takes no bytes for the stall says where the hold is:
    /// its writer inside one write, or waiting for bytes (the hold before the file).
    #[test]
    fn a_write_watch_says_whether_the_writer_is_held_inside_a_write() {
        /// Once armed, holds each write until `open` goes.
        struct Gate(std::sync::Arc<std::sync::atomic::AtomicBool>, std::sync::mpsc::Receiver<()>);
        impl std::io::Write for Gate {
            fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
                if self.0.load(std::sync::atomic::Ordering::SeqCst) {
                    let _ = self.1.recv();
                }
                Ok(buf.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let stall = std::time::Duration::from_millis(300);
        let look = |partial: &Path| {
            let mut w = WriteWatch::new(partial, stall);
            std::thread::sleep(stall + std::time::Duration::from_millis(100));
            w.stuck().unwrap_or_default()
        };
        for held in [false, true] {
            let partial = dir.path().join(format!("{held}.rrd.partial"));
            claim(&partial).unwrap();
            let (open, gate) = std::sync::mpsc::channel();
            let armed = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let sink = at_background_priority(|| rrd_file::RrdFile::to(Gate(armed.clone(), gate), &partial)).unwrap();
            watch_claim(&partial, sink.status());
            let sinks: Vec<Box<dyn rerun::sink::LogSink>> = vec![Box::new(sink)];
            let rec = RecordingStreamBuilder::new(APP_ID).set_sinks(sinks).unwrap();
            // What the stream sends first is written, the gate open.
            rec.flush_blocking().unwrap();
            armed.store(held, std::sync::atomic::Ordering::SeqCst);
            if held {
                rec.log("x", &rerun::Points2D::new([[0.0, 0.0]])).unwrap();
                rec.flush_async().unwrap();
                // The writer (at nice 10) in its write, on a loaded machine too.
                let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
                while write_status(&partial).unwrap().in_write_for().is_none() && std::time::Instant::now() < deadline {
                    std::thread::sleep(std::time::Duration::from_millis(10));
                }
            }
            let why = look(&partial);
            // Opened before any assert: the stream's drop waits for the writer.
            drop(open);
            drop(rec);
            release(&partial);
            let want = if held { "its writer inside one write for" } else { "while its writer waited for them" };
            assert!(why.contains("took no bytes for 0.3 s") && why.contains(want), "held {held}: {why}");
        }
    }

    /// Each 3-D view's eye, and the anchor it follows, is a row of the blueprint's own
    /// store, at the view's path, before the command that makes the blueprint active.
    #[test]
    fn a_layouts_eyes_go_into_its_blueprint_store_before_it_is_activated() {
        use rerun::external::re_sdk_types::blueprint::archetypes::EyeControls3D;
        use rerun::log::{Chunk, LogMsg};
        let eye = Eye { position: [1.0, -2.0, 3.0], target: [0.5, 0.0, 0.4] };
        let names = ["g1".to_string(), paths::second_robot("g1")];
        let layout = lab::blueprint(&names, Some(eye));
        let views: Vec<String> = layout.eyes.iter().map(|v| v.view.to_string()).collect();
        assert_eq!(views.len(), 2, "one eye per robot's view");
        // The latent and PoE plots draw no legend, the velocity plot's is in the bottom
        // left; velocity and PoE start on a set y range.
        let looks: Vec<(String, Option<u8>, Option<[f64; 2]>)> = layout.plots.iter().map(|p| (p.view.to_string(), p.legend.map(|c| c as u8), p.y_range)).collect();
        // Two robots: no velocity legend either (10 entries covered the plot).
        assert_eq!(looks.iter().map(|(_, l, y)| (*l, *y)).collect::<Vec<_>>(), [(None, None), (None, Some(VELOCITY_Y_RANGE)), (None, Some([-0.05, 1.05]))]);
        let one = lab::blueprint(&names[..1], Some(eye));
        assert_eq!(one.plots.iter().map(|p| p.legend.map(|c| c as u8)).collect::<Vec<_>>(), [None, Some(3), None], "one robot's velocity legend, bottom left");
        let (mut legends, mut ranges) = (vec![], vec![]);
        let follows: Vec<String> = layout.eyes.iter().map(|v| v.follows.clone()).collect();
        let (rec, storage) = RecordingStreamBuilder::new(APP_ID).memory().unwrap();
        send_layout(&rec, layout).unwrap();
        rec.flush_blocking().unwrap();
        let msgs = storage.take();
        let last = msgs.iter().rposition(|m| matches!(m, LogMsg::BlueprintActivationCommand(_))).expect("an activation command");
        let LogMsg::BlueprintActivationCommand(cmd) = &msgs[last] else { unreachable!() };
        let (mut eyes, mut blueprint_views) = (vec![], vec![]);
        for (i, m) in msgs.iter().enumerate() {
            let LogMsg::ArrowMsg(store, arrow) = m else { continue };
            if store != &cmd.blueprint_id {
                continue;
            }
            assert!(i < last, "a blueprint row after the activation");
            let chunk = Chunk::from_arrow_msg(arrow).unwrap();
            let path = chunk.entity_path().to_string();
            if let Some(view) = path.strip_suffix("/EyeControls3D") {
                let at: Vec<[f32; 3]> = chunk.iter_slices::<[f32; 3]>(EyeControls3D::descriptor_position().component).flat_map(|r| r.to_vec()).collect();
                let looks: Vec<[f32; 3]> = chunk.iter_slices::<[f32; 3]>(EyeControls3D::descriptor_look_target().component).flat_map(|r| r.to_vec()).collect();
                let tracks: Vec<String> = chunk.iter_slices::<String>(EyeControls3D::descriptor_tracking_entity().component).flat_map(|r| r.into_iter().map(|s| s.to_string())).collect();
                eyes.push((view.to_string(), at, looks, tracks));
            } else if let Some(view) = path.strip_suffix("/PlotLegend") {
                use rerun::external::re_sdk_types::blueprint::archetypes::PlotLegend;
                let visible: Vec<bool> = chunk.iter_slices::<bool>(PlotLegend::descriptor_visible().component).flat_map(|r| r.iter().collect::<Vec<bool>>()).collect();
                let corner: Vec<u8> = chunk.iter_slices::<u8>(PlotLegend::descriptor_corner().component).flat_map(|r| r.to_vec()).collect();
                legends.push((view.to_string(), visible, corner));
            } else if let Some(view) = path.strip_suffix("/ScalarAxis") {
                use rerun::external::re_sdk_types::blueprint::archetypes::ScalarAxis;
                let range: Vec<[f64; 2]> = chunk.iter_slices::<[f64; 2]>(ScalarAxis::descriptor_range().component).flat_map(|r| r.to_vec()).collect();
                ranges.push((view.to_string(), range));
            } else if views.contains(&path) {
                blueprint_views.push(path);
            }
        }
        eyes.sort_by(|a, b| a.0.cmp(&b.0));
        let mut want: Vec<_> = views.iter().zip(&follows).map(|(v, f)| (v.clone(), vec![eye.position], vec![eye.target], vec![f.clone()])).collect();
        want.sort_by(|a, b| a.0.cmp(&b.0));
        assert_eq!(eyes, want);
        // Each view follows its own robot's anchor.
        let mut want_follows: Vec<String> = names.iter().map(|n| paths::view_anchor(n)).collect();
        let mut follows = follows;
        follows.sort();
        want_follows.sort();
        assert_eq!(follows, want_follows);
        blueprint_views.sort();
        blueprint_views.dedup();
        assert_eq!(blueprint_views.len(), 2, "the eyes' views are the blueprint's: {views:?}");
        legends.sort();
        ranges.sort_by(|a, b| a.0.cmp(&b.0));
        let mut want_legends: Vec<_> = looks.iter().map(|(v, l, _)| (v.clone(), vec![l.is_some()], l.iter().copied().collect::<Vec<u8>>())).collect();
        want_legends.sort();
        assert_eq!(legends, want_legends, "each plot's legend, as its look says");
        let mut want_ranges: Vec<_> = looks.iter().filter_map(|(v, _, y)| Some((v.clone(), vec![(*y)?]))).collect();
        want_ranges.sort_by(|a, b| a.0.cmp(&b.0));
        assert_eq!(ranges, want_ranges, "the y ranges set");
    }

    #[test]
    fn a_recording_name_in_use_gets_the_next_number() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        assert_eq!(super::unused_recording_path(d, "lab-g1-open-7"), d.join("lab-g1-open-7.rrd"));
        std::fs::write(d.join("lab-g1-open-7.rrd"), b"").unwrap();
        assert_eq!(super::unused_recording_path(d, "lab-g1-open-7"), d.join("lab-g1-open-7-2.rrd"));
        std::fs::write(d.join("lab-g1-open-7-2.rrd.partial"), b"").unwrap();
        assert_eq!(super::unused_recording_path(d, "lab-g1-open-7"), d.join("lab-g1-open-7-3.rrd"), "one being written counts");
    }

    /// A stream holding one logged row whose sink never answers a flush, as a writer
    /// held inside a write (and rerun's own, stopped by a write error).
    fn stuck_stream() -> RecordingStream {
        struct Stuck;
        impl rerun::sink::LogSink for Stuck {
            fn send(&self, _: rerun::log::LogMsg) {}
            fn flush_blocking(&self, _: std::time::Duration) -> Result<(), rerun::sink::SinkFlushError> {
                loop {
                    std::thread::sleep(std::time::Duration::from_secs(3600));
                }
            }
        }
        let sinks: Vec<Box<dyn rerun::sink::LogSink>> = vec![Box::new(Stuck)];
        let rec = RecordingStreamBuilder::new(APP_ID).set_sinks(sinks).unwrap();
        rec.log("x", &rerun::Points2D::new([[0.0, 0.0]])).unwrap();
        rec
    }

    /// A flush that nothing answers (a writer held inside a write) is
    /// an error naming the file after the timeout, and the stream can then be dropped
    /// without joining its stuck sending thread.
    #[test]
    fn a_flush_that_never_finishes_is_an_error_not_a_hang() {
        let rec = stuck_stream();
        let partial = Path::new("out.rrd.partial");
        let err = flush_file(&rec, partial, std::time::Duration::from_millis(200)).unwrap_err();
        assert!(format!("{err:#}").contains("cannot write recording out.rrd.partial: its writer made no progress for 0.2 s"), "{err:#}");
        drop(rec);
    }

    /// A file recording that cannot be flushed is an error, and its `.partial` is
    /// free to be written again at once (its lock was let go).
    #[test]
    fn a_recording_that_cannot_be_finished_lets_its_partial_go() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("r.rrd");
        let partial = partial_path(&out);
        claim(&partial).unwrap();
        let log = FileLog { rec: stuck_stream(), partial: partial.clone(), out: out.clone() };
        let err = log.finish_within(std::time::Duration::from_millis(200)).unwrap_err();
        assert!(format!("{err:#}").contains("made no progress"), "{err:#}");
        assert!(partial.exists() && !out.exists(), "the recording stays the .partial it is");
        let again = open(&Sink::File(out.clone()), "again").unwrap();
        close_file(again, &out).unwrap();
        assert!(out.exists());
    }

    /// A file recording's writer thread runs below the caller's priority, and the
    /// caller's own priority is untouched.
    #[cfg(target_os = "linux")]
    #[test]
    fn a_recordings_writer_thread_runs_at_background_priority() {
        let dir = tempfile::tempdir().unwrap();
        let before = unsafe { libc::getpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t) };
        let rec = open(&Sink::File(dir.path().join("t.rrd")), "priority").unwrap();
        // The thread names itself once it first runs, which at nice 10 on a busy
        // machine may be a while.
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        let writers = loop {
            let w = nice_of_threads("rrd_writer");
            if !w.is_empty() || std::time::Instant::now() > deadline {
                break w;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        };
        assert!(!writers.is_empty(), "the recording's writer thread was found");
        assert!(writers.iter().all(|&n| n >= 10), "writer nice values {writers:?}");
        assert_eq!(unsafe { libc::getpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t) }, before);
        rec.flush_blocking().unwrap();
    }

    #[test]
    fn a_recording_path_being_written_is_refused_until_it_is_closed() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("r.rrd");
        let sink = Sink::File(out.clone());
        let first = open(&sink, "first").unwrap();
        let e = format!("{:#}", open(&sink, "second").unwrap_err());
        assert!(e.contains("r.rrd.partial is being written by another recording"), "{e}");
        close_file(first, &out).unwrap();
        let again = open(&sink, "again").unwrap();
        close_file(again, &out).unwrap();
        assert!(out.exists());
    }
}
