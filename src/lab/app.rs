//! The lab window: the Rerun viewer (re_viewer) embedded in an eframe app, the panel
//! on its left; or, with an external viewer, the panel alone in its window. The sim
//! loop runs in its own thread and reaches the embedded viewer through an in-process
//! log channel, so the UI never waits on the simulation.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{anyhow, Context, Result};
use re_viewer::external::re_log_channel::{self, LogReceiver, LogSender, LogSource};
use re_viewer::external::egui::RichText;
use re_viewer::external::{eframe, egui};
use rerun::log::LogMsg;
use rerun::sink::{CallbackSink, LogSink};
use rerun::RecordingStreamBuilder;

use super::controls::{lock, Controls, Status};
use super::frames::FrameSummary;
use super::panel::Panel;
use super::sim_loop::{OpenViewer, SimLoop};
use crate::sim::SimParams;
use crate::viz::{self, Sink};

/// Where the viewer is.
#[derive(Clone, Debug, PartialEq)]
pub enum Viewer {
    /// Inside the lab window.
    Embedded,
    /// A separately started `rerun` viewer (`spawn`, or `connect` to an address); the
    /// panel gets its own window.
    External(Sink),
}

pub struct WindowOptions {
    pub viewer: Viewer,
    /// Save a PNG of the window this many seconds after it opens.
    pub screenshot: Option<(PathBuf, f64)>,
    /// Close the window after this many seconds (and print the frame times).
    pub quit_after: Option<f64>,
    pub scene: PathBuf,
    pub params: SimParams,
    pub episode_seconds: f64,
    /// The window's inner size (logical points); None: the size it had when last
    /// closed (eframe keeps it), 1600x1000 the first time.
    pub size: Option<[f32; 2]>,
    pub msaa: Msaa,
    /// The embedded viewer's memory limit (None: its own setting).
    pub memory_limit: Option<re_viewer::external::re_memory::MemoryLimit>,
    /// Robot steps a wall second the viewer is sent whole (`SimLoop::viewer_rate`).
    pub viewer_rate: Option<f64>,
    /// The controls' checkpoint, loaded already (checked at the start): the sim
    /// loop's first load takes it instead of reading the file again.
    pub model: Option<super::model::Model>,
}

/// Multisampling of the viewer's 3-D and 2-D views.
#[derive(Clone, Copy, Debug, PartialEq, clap::ValueEnum)]
pub enum Msaa {
    /// 4x, except on a software rasterizer (lavapipe, llvmpipe), where it is off.
    Auto,
    /// 4x, as the Rerun viewer draws.
    On,
    Off,
}

/// The sim loop's streams for the embedded viewer: every message goes over `tx`, the
/// in-process channel the viewer reads on the UI thread. `dldl bench lab --to viewer`
/// times the loop on this path.
pub fn embedded_viewer_stream(tx: LogSender) -> OpenViewer {
    Box::new(move |title: &str, layout: viz::Layout| {
        viz::check_logging_on()?;
        let tx = tx.clone();
        let sink = CallbackSink::new(move |msgs: &[LogMsg]| {
            for m in msgs {
                // The receiver goes away only when the window closes.
                tx.send(m.clone().into()).ok();
            }
        });
        let sinks: Vec<Box<dyn LogSink>> = vec![Box::new(sink)];
        let rec = RecordingStreamBuilder::new(viz::APP_ID).recording_name(title).set_sinks(sinks)?;
        viz::send_layout(&rec, layout)?;
        Ok(rec)
    })
}

/// The sim loop running in its own thread, and what the lab's app needs to show it:
/// what the window and the offscreen lab share.
pub(super) struct Started {
    pub controls: Arc<Mutex<Controls>>,
    pub status: Arc<Mutex<Status>>,
    stop: Arc<AtomicBool>,
    sim_thread: std::thread::JoinHandle<Result<()>>,
    pub runtime: tokio::runtime::Runtime,
    /// The embedded viewer's end of the loop's stream.
    pub rx: Option<LogReceiver>,
}

/// Starts the sim loop on `controls`, streaming to `opts.viewer`.
pub(super) fn start(controls: Controls, opts: &mut WindowOptions) -> Result<Started> {
    crate::interrupt::watch()?;
    let controls = Arc::new(Mutex::new(controls));
    // The viewer's data arrives over this channel (embedded) or over the network.
    let (tx, rx) = re_log_channel::log_channel(LogSource::Sdk);
    let (open, rx): (OpenViewer, _) = match &opts.viewer {
        Viewer::Embedded => (embedded_viewer_stream(tx), Some(rx)),
        Viewer::External(sink) => {
            let sink = sink.clone();
            (Box::new(move |title: &str, layout: viz::Layout| viz::open_with(&sink, title, layout)), None)
        }
    };
    let mut sim = SimLoop::new(controls.clone(), opts.scene.clone(), opts.params, opts.episode_seconds, open);
    sim.viewer_rate = opts.viewer_rate;
    sim.preloaded = opts.model.take();
    let status = sim.status.clone();
    let stop = Arc::new(AtomicBool::new(false));
    // rayon's global pool (the viewer uses it) takes the nice value of the thread that
    // starts it: start it here, not from the sim thread below. Already started is fine.
    // Two robots step on a pool of the sim thread's own, at its nice 10 (`step_rollouts`).
    rayon::ThreadPoolBuilder::new().build_global().ok();
    let sim_thread = {
        let (stop, status) = (stop.clone(), status.clone());
        std::thread::Builder::new().name("dldl-lab-sim".into()).spawn(move || {
            // The window comes first: where cores are few, a sim at full speed gets what
            // the UI and the rasterizer leave (docs/lab.md: 14 % less frame time).
            viz::lower_this_threads_priority();
            // A panic is shown in the panel as an error is (the window had gone on with
            // a frozen status and said nothing until it closed).
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| sim.run(stop))).unwrap_or_else(|panic| {
                let said = format!("the simulation thread panicked: {}", super::panic_message(panic.as_ref()));
                lock(&status).error = Some(said.clone());
                Err(anyhow!(said))
            })
        }).context("cannot start the simulation thread")?
    };
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().context("cannot start the viewer's async runtime")?;
    Ok(Started { controls, status, stop, sim_thread, runtime, rx })
}

/// Stops the sim loop once the UI has ended (`ui`: how it ended), then says what the
/// session left: the frame times, the record toggle's file, recordings not closed.
/// `scripted` (`--quit-after`): a run that ended paused on the loop's error, or with its
/// record toggle failed, fails.
pub(super) fn finish(s: Started, ui: Result<()>, frames: &Mutex<Option<FrameSummary>>, scripted: bool) -> Result<()> {
    s.stop.store(true, Ordering::Relaxed);
    let sim_result = s.sim_thread.join().map_err(|_| anyhow!("the simulation thread panicked"))?;
    ui?;
    if let Some(f) = *lock(frames) {
        let st = lock(&s.status);
        println!("{f}; sim {:.1}x real time, {} control steps", st.real_time_factor, st.session_steps);
    }
    for p in &lock(&s.status).saved {
        println!("wrote {}", p.display());
    }
    sim_result?;
    // Each was said when it happened; a run that lost a recording does not end well.
    let unclosed = lock(&s.status).unclosed.clone();
    if !unclosed.is_empty() {
        let names: Vec<String> = unclosed.iter().map(|p| p.display().to_string()).collect();
        return Err(anyhow!("recordings not closed, left as they were written: {}", names.join(", ")));
    }
    // A scripted session left paused on the loop's error did not do what it was asked
    // (in a window the user saw it, and may have closed the window for it).
    if let Some(e) = lock(&s.status).error.clone().filter(|_| scripted) {
        return Err(anyhow!("the lab ended paused on an error: {e}"));
    }
    // Nor one whose record toggle failed (turned off, the lab ran on: in a window the
    // panel shows it; a script had only the line on stderr, and exit status 0).
    if let Some(e) = lock(&s.status).record_error.clone().filter(|_| scripted) {
        return Err(anyhow!("the record toggle failed: {e}"));
    }
    crate::interrupt::check()
}

/// What a [`LabApp`] is made of, besides the viewer it makes.
pub(super) struct AppParts {
    pub panel: Panel,
    /// The embedded viewer's stream; None: the viewer is outside.
    pub rx: Option<LogReceiver>,
    pub msaa: Msaa,
    pub memory_limit: Option<re_viewer::external::re_memory::MemoryLimit>,
    pub screenshot: Option<(PathBuf, f64)>,
    pub quit_after: Option<f64>,
    pub resize: Option<[f32; 2]>,
    pub frames: Arc<Mutex<Option<FrameSummary>>>,
}

/// The lab's app on `cc`: the embedded viewer (when `parts.rx` is its stream) and the panel.
pub(super) fn lab_app(cc: &eframe::CreationContext<'_>, parts: AppParts) -> Result<LabApp> {
    let AppParts { panel, rx, msaa, memory_limit, screenshot, quit_after, resize, frames } = parts;
    // The viewer's own memory limit, put back in its settings when they are saved.
    let mut saved_limit = None;
    let viewer = match rx {
        Some(rx) => {
            let token = re_viewer::MainThreadToken::i_promise_i_am_on_the_main_thread();
            setup_renderer(cc, msaa).context("cannot set up the viewer's renderer")?;
            let mut app = re_viewer::App::new(
                token,
                re_viewer::build_info(),
                re_viewer::AppEnvironment::Custom("dldl lab".into()),
                re_viewer::StartupOptions::default(),
                cc,
                None,
                re_viewer::AsyncRuntimeHandle::from_current_tokio_runtime_or_wasmbindgen().map_err(|e| anyhow!("the viewer's async runtime: {e}"))?,
            );
            app.add_log_receiver(rx);
            if let Some(limit) = memory_limit {
                saved_limit = Some((std::mem::replace(&mut app.app_options_mut().memory_limit, limit), limit));
            }
            Some(app)
        }
        None => None,
    };
    Ok(LabApp { viewer, panel, opened: Instant::now(), update_began: None, resize, screenshot, shot_asked: false, quit_after, frames, saved_limit })
}

/// Opens the lab window on `controls` and runs until it is closed (or Ctrl-C).
pub fn run_window(controls: Controls, mut opts: WindowOptions) -> Result<()> {
    let embedded = opts.viewer == Viewer::Embedded;
    let mut s = start(controls, &mut opts)?;
    let _guard = s.runtime.enter();
    let panel = Panel::new(s.controls.clone(), s.status.clone());
    let mut native = if embedded {
        re_viewer::native::eframe_options(None)
    } else {
        eframe::NativeOptions { renderer: eframe::Renderer::Wgpu, ..Default::default() }
    };
    // Opaque and decorated: a transparent, custom-decorated window captures as black
    // under X servers without a compositor (Xvfb).
    // eframe keeps each app id's window size: the panel alone must not come back at
    // the embedded window's size.
    native.viewport = native.viewport.with_app_id(if embedded { "dldl-lab" } else { "dldl-lab-panel" }).with_title("dldl lab").with_transparent(false).with_decorations(true).with_inner_size(if embedded { opts.size.unwrap_or([1600.0, 1000.0]) } else { [380.0, 900.0] });
    let frames = Arc::new(Mutex::new(None));
    // eframe opens at the size it kept over the one asked for: an asked size is set once open.
    let parts = AppParts { panel, rx: s.rx.take(), msaa: opts.msaa, memory_limit: opts.memory_limit, screenshot: opts.screenshot.clone(), quit_after: opts.quit_after, resize: opts.size.filter(|_| embedded), frames: frames.clone() };
    // eframe shows an app's error by its top line: the whole chain goes into it.
    let result = eframe::run_native("dldl lab", native, Box::new(move |cc| lab_app(cc, parts).map(|app| Box::new(app) as Box<dyn eframe::App>).map_err(|e| format!("{e:#}").into())));
    drop(_guard);
    let scripted = opts.quit_after.is_some();
    finish(s, result.map_err(window_error), &frames, scripted)
}

/// eframe's error, with what to do when the display named is not there (a DISPLAY left
/// over from another session: winit's message names only its own source file).
fn window_error(e: eframe::Error) -> anyhow::Error {
    match e {
        eframe::Error::Winit(_) | eframe::Error::WinitEventLoop(_) => {
            let var = |name: &str| std::env::var(name).map_or("unset".to_string(), |v| format!("'{v}'"));
            anyhow!(
                "the lab window failed: {e}; no display could be opened (DISPLAY {}, WAYLAND_DISPLAY {}): start that display or Xvfb, or unset them for a headless run (`dldl` alone records the default; `dldl lab --offscreen` draws with no window)",
                var("DISPLAY"),
                var("WAYLAND_DISPLAY")
            )
        }
        e => anyhow!("the lab window failed: {e}"),
    }
}

pub(super) struct LabApp {
    viewer: Option<re_viewer::App>,
    panel: Panel,
    opened: Instant,
    /// When this frame's update (`logic`, then `ui`) began.
    update_began: Option<Instant>,
    /// `--size`, sent to the window on the first frame.
    resize: Option<[f32; 2]>,
    screenshot: Option<(PathBuf, f64)>,
    shot_asked: bool,
    quit_after: Option<f64>,
    /// The recent frames' figures, handed out when the window closes.
    frames: Arc<Mutex<Option<FrameSummary>>>,
    /// With `--memory-limit`: the viewer's own setting, which its saved settings keep
    /// (the flag is for this run), and the flag's.
    saved_limit: Option<(re_viewer::external::re_memory::MemoryLimit, re_viewer::external::re_memory::MemoryLimit)>,
}

impl LabApp {
    /// The panel alone, no viewer: what stands in where an app must be had and the
    /// viewer's could not be made.
    pub(super) fn panel_only(panel: Panel) -> Self {
        Self { viewer: None, panel, opened: Instant::now(), update_began: None, resize: None, screenshot: None, shot_asked: false, quit_after: None, frames: Default::default(), saved_limit: None }
    }

    /// The frame figures start over (the frames before were not drawn).
    pub(super) fn restart_frame_stats(&mut self) {
        self.panel.frames = Default::default();
    }

    /// The time to the next frame is not a frame's (it was spent on something else).
    pub(super) fn skip_next_interval(&mut self) {
        self.panel.frames.hidden();
    }
}

impl eframe::App for LabApp {
    fn save(&mut self, storage: &mut dyn eframe::Storage) {
        if let Some(v) = &mut self.viewer {
            match self.saved_limit {
                // Unless the user changed it in the viewer's settings during the run.
                Some((own, flag)) if v.app_options().memory_limit == flag => {
                    v.app_options_mut().memory_limit = own;
                    v.save(storage);
                    v.app_options_mut().memory_limit = flag;
                }
                _ => v.save(storage),
            }
        }
    }

    /// In the last second before a `--screenshot`, the pointer is gone: Xvfb leaves it
    /// over the 3-D view, whose hover card then covered part of the picture.
    fn raw_input_hook(&mut self, _ctx: &egui::Context, raw_input: &mut egui::RawInput) {
        if self.screenshot.as_ref().is_some_and(|(_, after)| self.opened.elapsed().as_secs_f64() >= after - 1.0) {
            raw_input.events.retain(|e| !matches!(e, egui::Event::PointerMoved(_)));
            raw_input.events.push(egui::Event::PointerGone);
        }
    }

    fn logic(&mut self, ctx: &egui::Context, frame: &mut eframe::Frame) {
        if self.update_began.replace(Instant::now()).is_some() {
            // The last update drew nothing (`ui` did not run): the window is hidden.
            self.panel.frames.hidden();
        }
        if let Some(v) = &mut self.viewer {
            v.logic(ctx, frame);
        }
        // Ctrl-C in the terminal closes the window as its close button does: the sim
        // thread stops and the record toggle's file is closed under its name. Checked
        // here, not in `ui`: eframe skips `ui` while the window is hidden or covered.
        if crate::interrupt::requested() {
            ctx.send_viewport_cmd(egui::ViewportCommand::Close);
        }
        // `--quit-after` here too: a covered window (a spawned viewer over the panel's)
        // draws no frame, and would never close.
        if self.quit_after.is_some_and(|q| self.opened.elapsed().as_secs_f64() >= q) && self.screenshot.is_none() {
            ctx.send_viewport_cmd(egui::ViewportCommand::Close);
        }
        // Woken at least this often, so a Ctrl-C is seen when nothing else asks for a frame.
        ctx.request_repaint_after(std::time::Duration::from_millis(250));
    }

    fn ui(&mut self, ui: &mut egui::Ui, frame: &mut eframe::Frame) {
        match &mut self.viewer {
            Some(v) => {
                egui::Panel::left("dldl-lab-panel").default_size(340.0).show(ui, |ui| self.panel.ui(ui));
                v.ui(ui, frame);
            }
            // The viewer is outside: the panel has the window to itself (beside an
            // empty central panel it was squeezed to a column a letter wide).
            None => {
                egui::CentralPanel::default().show(ui, |ui| {
                    ui.label(RichText::new("streaming to the Rerun viewer").small());
                    self.panel.ui(ui);
                });
            }
        }
        let ctx = ui.ctx().clone();
        if let Some(began) = self.update_began.take() {
            self.panel.frames.pass(ctx.cumulative_frame_nr(), began, Instant::now());
        }
        *lock(&self.frames) = self.panel.frames.summary();
        if let Some([w, h]) = self.resize.take() {
            ctx.send_viewport_cmd(egui::ViewportCommand::InnerSize(egui::vec2(w, h)));
        }
        // The sim streams continuously: keep drawing.
        ctx.request_repaint();
        let t = self.opened.elapsed().as_secs_f64();
        if let Some((path, after)) = &self.screenshot {
            if !self.shot_asked && t >= *after {
                ctx.send_viewport_cmd(egui::ViewportCommand::Screenshot(Default::default()));
                self.shot_asked = true;
            }
            let image = ctx.input(|i| i.raw.events.iter().find_map(|e| if let egui::Event::Screenshot { image, .. } = e { Some(image.clone()) } else { None }));
            if let Some(image) = image {
                match save_png(path, &image) {
                    Ok(()) => println!("wrote {}", path.display()),
                    Err(e) => eprintln!("error: {e:#}"),
                }
                self.screenshot = None;
                if self.quit_after.is_none() {
                    ctx.send_viewport_cmd(egui::ViewportCommand::Close);
                }
            }
        }
    }
}

fn save_png(path: &std::path::Path, image: &egui::ColorImage) -> Result<()> {
    let [w, h] = image.size;
    let bytes: Vec<u8> = image.pixels.iter().flat_map(|c| c.to_array()).collect();
    save_rgba_png(path, w, h, &bytes)
}

/// An RGBA8 picture `w` x `h` to `path`, through a `.partial` beside it.
pub(super) fn save_rgba_png(path: &std::path::Path, w: usize, h: usize, bytes: &[u8]) -> Result<()> {
    crate::fsutil::create_parent(path)?;
    let partial = crate::fsutil::with_suffix(path, ".partial");
    image::save_buffer_with_format(&partial, bytes, w as u32, h as u32, image::ColorType::Rgba8, image::ImageFormat::Png)
        .with_context(|| format!("cannot write {}", partial.display()))?;
    std::fs::rename(&partial, path).with_context(|| format!("cannot move {} to {}", partial.display(), path.display()))
}

/// re_viewer's renderer setup (`re_viewer::customize_eframe_and_setup_renderer`), with
/// the views' multisampling chosen here: under lavapipe 4x MSAA cost 17-23 % of the
/// frame time (docs/lab.md), and a software rasterizer is where frames are dear.
fn setup_renderer(cc: &eframe::CreationContext<'_>, msaa: Msaa) -> Result<(), re_viewer::external::re_renderer::RenderContextError> {
    use re_viewer::external::re_renderer::{external::wgpu, MsaaMode, RenderConfig, RenderContext};
    if let Some(rs) = &cc.wgpu_render_state {
        let info = rs.adapter.get_info();
        let software = info.device_type == wgpu::DeviceType::Cpu;
        let msaa_mode = match msaa {
            Msaa::On => MsaaMode::Msaa4x,
            Msaa::Auto if !software => MsaaMode::Msaa4x,
            Msaa::Auto | Msaa::Off => MsaaMode::Off,
        };
        if software && msaa == Msaa::Auto {
            eprintln!("note: software rasterizer ({}): the viewer draws without MSAA (--msaa on keeps it)", info.name);
        }
        if let Some(warning) = leaky_lavapipe(&info.driver, &info.driver_info) {
            eprintln!("warning: {warning}");
        }
        let ctx = RenderContext::new(&rs.adapter, rs.device.clone(), rs.queue.clone(), rs.target_format, move |_| RenderConfig { msaa_mode })?;
        // The viewer finds its renderer among the paint callbacks' resources.
        rs.renderer.write().callback_resources.insert(ctx);
    }
    re_viewer::external::re_ui::apply_style_and_install_loaders(&cc.egui_ctx);
    Ok(())
}

/// Mesa 22.3.6's lavapipe (Debian 12's) keeps ~2.7 MB for every frame the viewer's
/// 3-D view draws, 1-2 GB a minute; Mesa 25.0.7's keeps none, same binary and
/// flags (docs/lab.md). Versions between were not measured, so any lavapipe
/// before 25 is named.
fn leaky_lavapipe(driver: &str, driver_info: &str) -> Option<String> {
    if driver != "llvmpipe" {
        return None;
    }
    let version = driver_info.split_whitespace().skip_while(|w| *w != "Mesa").nth(1)?;
    let major: u32 = version.split('.').next()?.parse().ok()?;
    (major < 25).then(|| {
        format!(
            "lavapipe from Mesa {version} was measured to grow the lab's memory by ~2.7 MB a frame \
             (Mesa 25.0.7's does not); on Debian 12, with bookworm-backports among apt's sources: apt-get install -t bookworm-backports mesa-vulkan-drivers"
        )
    })
}

#[cfg(test)]
mod tests {
    use super::leaky_lavapipe;

    #[test]
    fn only_a_lavapipe_older_than_mesa_25_is_warned_of() {
        let old = leaky_lavapipe("llvmpipe", "Mesa 22.3.6 (LLVM 15.0.6)").expect("Mesa 22.3.6 is the leaky one");
        assert!(old.contains("Mesa 22.3.6"), "{old}");
        assert_eq!(leaky_lavapipe("llvmpipe", "Mesa 25.0.7-2~bpo12+1 (LLVM 15.0.6)"), None);
        assert_eq!(leaky_lavapipe("NVIDIA", "580.95.05"), None);
        // A version it cannot read is not guessed at.
        assert_eq!(leaky_lavapipe("llvmpipe", "unknown"), None);
    }
}
