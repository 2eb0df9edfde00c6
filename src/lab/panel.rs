//! The lab's control panel (egui): robot, task and checkpoint; the latent (library
//! entry, random draw or manual along the library's principal directions); x and the
//! baseline-only / policy-only modes; play, pause, step, reset and speed; a second
//! robot; recording; and what the loop reports, with the session's QD archive.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use re_viewer::external::egui::{self, Color32, RichText, Ui};

use super::controls::{default_checkpoint, find_checkpoints, lock, starting_x, Controls, LatentChoice, Mode, Status};
use super::frames::FrameStats;
use crate::robot::ROBOTS;
use crate::sim::scene::TASKS;

/// Text colours of the panel's problems.
const ERROR: Color32 = Color32::from_rgb(255, 110, 90);
const WARNING: Color32 = Color32::from_rgb(230, 180, 60);

/// The x slider's range (the issue's -6..0); `dldl lab --x` must be in it, or the
/// slider would clamp it without a word.
pub const X_RANGE: std::ops::RangeInclusive<f64> = -6.0..=0.0;
/// The speed slider's range, x real time; past it only "as fast as it runs" (`inf`).
pub const SPEED_RANGE: std::ops::RangeInclusive<f64> = 0.1..=10.0;

/// Labels the tests find widgets by.
pub const X_SLIDER: &str = "baseline covariance exponent x";
pub const PLAY: &str = "play";
pub const PAUSE: &str = "pause";
pub const STEP: &str = "step";
pub const RESET: &str = "reset";
pub const RESET_VIEWS: &str = "reset views";

pub struct Panel {
    pub controls: Arc<Mutex<Controls>>,
    pub status: Arc<Mutex<Status>>,
    /// The window's recent frames, recorded by the app around each update, shown here.
    pub frames: FrameStats,
    /// Checkpoints on offer for (robot, task), looked up when those change.
    choices: (String, String, Vec<PathBuf>),
}

impl Panel {
    pub fn new(controls: Arc<Mutex<Controls>>, status: Arc<Mutex<Status>>) -> Self {
        Self { controls, status, frames: FrameStats::default(), choices: (String::new(), String::new(), vec![]) }
    }

    pub fn ui(&mut self, ui: &mut Ui) {
        // Controls first: the loop writes its error before it pauses itself, so a frame
        // that shows the pause shows why.
        let before = lock(&self.controls).clone();
        let st = lock(&self.status).clone();
        let mut c = before.clone();
        egui::ScrollArea::vertical().auto_shrink([false, false]).show(ui, |ui| {
            ui.heading("dldl lab");
            self.robot_ui(ui, &mut c, &st);
            ui.separator();
            latent_ui(ui, &mut c, &st);
            ui.separator();
            execution_ui(ui, &mut c, &st);
            ui.separator();
            sim_ui(ui, &mut c, &st);
            ui.separator();
            second_ui(ui, &mut c, &st);
            ui.separator();
            record_ui(ui, &mut c, &st);
            ui.separator();
            robots_ui(ui, &c, &st);
            ui.separator();
            archive_ui(ui, &st);
            if let Some(f) = self.frames.summary() {
                ui.separator();
                ui.label(RichText::new(format!("UI {f}")).small());
            }
        });
        if c != before {
            let mut shared = lock(&self.controls);
            // The loop may have paused itself (an error), or turned the record toggle
            // off (the file could not be made), since `before`: keep that.
            if shared.playing != before.playing {
                c.playing = shared.playing && c.playing;
            }
            if shared.record != before.record {
                c.record = shared.record && c.record;
            }
            // Or moved the latents to a new model's start entry: kept, unless this
            // frame picked one itself.
            if shared.latent != before.latent && c.latent == before.latent {
                c.latent = shared.latent.clone();
            }
            if shared.second != before.second && c.second == before.second {
                c.second = shared.second.clone();
            }
            *shared = c;
        }
    }

    fn robot_ui(&mut self, ui: &mut Ui, c: &mut Controls, st: &Status) {
        let (robot, task) = (c.robot.clone(), c.task.clone());
        egui::ComboBox::from_label("robot").selected_text(&c.robot).show_ui(ui, |ui| {
            for r in ROBOTS {
                ui.selectable_value(&mut c.robot, r.to_string(), r);
            }
        });
        egui::ComboBox::from_label("task").selected_text(&c.task).show_ui(ui, |ui| {
            for t in TASKS {
                ui.selectable_value(&mut c.task, t.to_string(), t);
            }
        });
        if c.robot != robot || c.task != task {
            c.checkpoint = default_checkpoint(&c.robot, &c.task);
            // An x the user has moved stays where they put it.
            if c.x == starting_x(&robot, &task) {
                c.x = starting_x(&c.robot, &c.task);
            }
        }
        if self.choices.0 != c.robot || self.choices.1 != c.task {
            self.choices = (c.robot.clone(), c.task.clone(), find_checkpoints(&c.robot, &c.task));
        }
        let name = |p: &Option<PathBuf>| p.as_ref().map_or("none (Phi alone)".to_string(), |p| p.display().to_string());
        egui::ComboBox::from_label("checkpoint").selected_text(name(&c.checkpoint)).width(220.0).show_ui(ui, |ui| {
            ui.selectable_value(&mut c.checkpoint, None, name(&None));
            for p in &self.choices.2 {
                ui.selectable_value(&mut c.checkpoint, Some(p.clone()), name(&Some(p.clone())));
            }
        });
        ui.label(RichText::new(&st.model).small());
        if let Some(w) = &st.warning {
            ui.label(RichText::new(w).color(WARNING));
        }
        for e in [&st.model_error, &st.latent_error, &st.error].into_iter().flatten() {
            ui.label(RichText::new(e).color(ERROR));
        }
    }
}

fn latent_ui(ui: &mut Ui, c: &mut Controls, st: &Status) {
    ui.strong("Latent z (robot A)");
    if st.latent_dim == 0 {
        ui.label("no policy: Phi alone");
        return;
    }
    let b_seed = c.second.as_ref().and_then(random_seed);
    latent_choice_ui(ui, &mut c.latent, st, "a", st.default_entry, 0, b_seed);
}

/// The seed of a random latent choice.
fn random_seed(choice: &LatentChoice) -> Option<u64> {
    match choice {
        LatentChoice::Random(s) => Some(*s),
        _ => None,
    }
}

/// The seed robot B's random latent starts from: another than robot A's.
fn other_seed(a: &LatentChoice) -> u64 {
    random_seed(a).map_or(1, |s| s + 1)
}

/// The library entry robot B starts on: another than robot A's, so that the two
/// differ (the same latent from the same start walks the same walk).
fn other_entry(a: &LatentChoice, st: &Status) -> usize {
    match a {
        LatentChoice::Library(k) if st.library.len() > 1 => (k + 1) % st.library.len(),
        _ => st.default_entry,
    }
}

/// Library / random / manual for one robot's latent; "library" picks `entry`, "random"
/// starts from `seed`, and "draw another" passes over `other` (the other robot's
/// random seed: the same latent from the same start walks the same walk).
fn latent_choice_ui(ui: &mut Ui, choice: &mut LatentChoice, st: &Status, id: &str, entry: usize, seed: u64, other: Option<u64>) {
    ui.horizontal(|ui| {
        let is_lib = matches!(choice, LatentChoice::Library(_));
        if ui.selectable_label(is_lib, "library").clicked() && !is_lib {
            *choice = LatentChoice::Library(entry);
        }
        let is_rand = matches!(choice, LatentChoice::Random(_));
        if ui.selectable_label(is_rand, "random").clicked() && !is_rand {
            *choice = LatentChoice::Random(seed);
        }
        let is_manual = matches!(choice, LatentChoice::Manual(_));
        if st.manual_axes > 0 && ui.selectable_label(is_manual, "manual").clicked() && !is_manual {
            *choice = LatentChoice::Manual(vec![0.0; st.manual_axes]);
        }
    });
    match choice {
        LatentChoice::Library(k) => {
            if st.library.is_empty() {
                ui.label("no latent library beside the checkpoint (dldl encode)");
            } else {
                ui.label(RichText::new("each entry: the dataset episode it encodes and that episode's (first) gait style").small()).on_hover_text(
                    "len step length (m), h crouch below standing height (m), lat sideways speed (m/s, + left), turn yaw rate (rad/s, + left), T step duration (s), arm shoulder swing (rad)",
                );
            }
            egui::ScrollArea::vertical().id_salt(format!("library-{id}")).max_height(140.0).show(ui, |ui| {
                for (i, label) in st.library.iter().enumerate() {
                    ui.selectable_value(k, i, format!("{id}{i}: {label}"));
                }
            });
        }
        LatentChoice::Random(seed) => {
            ui.horizontal(|ui| {
                ui.label(format!("z ~ U(-1, 1)^{} from seed {seed}", st.latent_dim))
                    .on_hover_text("not a library latent: the library's are the posterior's means over whole episodes and can lie far out; the latent map shows where this draw falls");
                if ui.button(format!("draw another ({id})")).clicked() {
                    *seed = seed.wrapping_add(1);
                    if Some(*seed) == other {
                        *seed = seed.wrapping_add(1);
                    }
                }
            });
        }
        LatentChoice::Manual(coeffs) => {
            coeffs.resize(st.manual_axes, 0.0);
            ui.label("library mean + k std along principal direction");
            for (k, v) in coeffs.iter_mut().enumerate() {
                ui.add(egui::Slider::new(v, -3.0..=3.0).text(format!("PC{} ({id})", k + 1)));
            }
        }
    }
}

fn execution_ui(ui: &mut Ui, c: &mut Controls, st: &Status) {
    ui.strong("Execution (PoE, Eqs. 36-38)");
    ui.add_enabled(st.latent_dim > 0 && c.mode == Mode::Fused, egui::Slider::new(&mut c.x, X_RANGE).text(X_SLIDER))
        .on_hover_text("Phi's covariance is exp(x) I: the lower x, the more of each action is Phi's (at -6 almost all of it); the higher, the more pi's, as far as pi's own variance lets it");
    // With no policy there is only Phi to run.
    ui.add_enabled_ui(st.latent_dim > 0, |ui| {
        ui.horizontal(|ui| {
            ui.radio_value(&mut c.mode, Mode::Fused, "fused");
            ui.radio_value(&mut c.mode, Mode::BaselineOnly, "baseline only");
            ui.radio_value(&mut c.mode, Mode::PolicyOnly, "policy only");
        });
    });
    // Phi alone has nothing to sample.
    ui.add_enabled(st.latent_dim > 0 && c.mode != Mode::BaselineOnly, egui::Checkbox::new(&mut c.stochastic, "stochastic (sample the fused Gaussian)"));
}

fn sim_ui(ui: &mut Ui, c: &mut Controls, st: &Status) {
    ui.strong("Simulation");
    ui.horizontal(|ui| {
        if ui.button(if c.playing { PAUSE } else { PLAY }).clicked() {
            c.playing = !c.playing;
        }
        if ui.add_enabled(!c.playing, egui::Button::new(STEP)).clicked() {
            c.step_requests += 1;
        }
        if ui.button(RESET).clicked() {
            c.reset_requests += 1;
        }
        let views = ui.button(RESET_VIEWS).on_hover_text("the viewer's layout and cameras as the lab began them, each view following its robot again; the episode goes on");
        if views.clicked() {
            c.view_resets += 1;
        }
    });
    let mut fastest = !c.speed.is_finite();
    let mut speed = if fastest { 1.0 } else { c.speed };
    ui.add_enabled(!fastest, egui::Slider::new(&mut speed, SPEED_RANGE).logarithmic(true).text("speed (x real time)"));
    ui.checkbox(&mut fastest, "as fast as it runs");
    c.speed = if fastest { f64::INFINITY } else { speed };
    ui.checkbox(&mut c.auto_restart, "restart when the episode ends");
    ui.label(format!(
        "t = {:.2} s of {} s, step {}, episodes done {}, {:.1}x real time",
        st.sim_time, st.episode_seconds, st.episode_steps, st.episodes, st.real_time_factor
    ));
    if st.viewer_stride > 1 {
        // What the viewer draws and plots at this speed; the file keeps every step.
        ui.label(format!("the viewer gets 1 step in {} (every event; the record toggle's file every step)", st.viewer_stride));
    }
}

fn second_ui(ui: &mut Ui, c: &mut Controls, st: &Status) {
    let mut on = c.second.is_some();
    ui.checkbox(&mut on, "second robot B, same start, its own latent");
    let (entry, seed) = (other_entry(&c.latent, st), other_seed(&c.latent));
    match (on, &mut c.second) {
        (true, None) => c.second = Some(if st.library.len() > 1 { LatentChoice::Library(entry) } else { LatentChoice::Random(seed) }),
        (false, Some(_)) => c.second = None,
        _ => {}
    }
    if let (Some(choice), true) = (&mut c.second, st.latent_dim > 0) {
        latent_choice_ui(ui, choice, st, "b", entry, seed, random_seed(&c.latent));
    }
}

fn record_ui(ui: &mut Ui, c: &mut Controls, st: &Status) {
    ui.checkbox(&mut c.record, "record to .rrd");
    if let Some(p) = &st.recording {
        ui.label(format!("recording {}", p.display()));
    } else if let Some(p) = st.saved.last() {
        let more = match st.saved.len() - 1 {
            0 => String::new(),
            1 => " (and 1 before)".to_string(),
            n => format!(" (and {n} before)"),
        };
        ui.label(format!("saved {}{more}", p.display()));
    }
    if let Some(e) = &st.record_error {
        ui.label(RichText::new(e).color(ERROR));
    }
}

fn robots_ui(ui: &mut Ui, c: &Controls, st: &Status) {
    for r in &st.robots {
        ui.label(format!(
            "{}: {} steps {}; Phi's share of the last action {:.2}, fallback steps {}; episode mean velocity (world vx, vy, vz) ({:+.2}, {:+.2}, {:+.2}) m/s",
            r.name,
            r.survival_steps,
            r.ending.as_deref().map_or("alive".to_string(), |e| format!("ended ({e})")),
            r.phi_share,
            r.fallback_steps,
            r.velocity[0],
            r.velocity[1],
            r.velocity[2]
        ));
        // Why the action is (nearly) all Phi's, where a policy could act.
        if st.latent_dim > 0 && c.mode != Mode::BaselineOnly {
            if r.fell_back {
                ui.label(RichText::new("  the last step fell back to Phi: the fused action left the joint limits (or pi's output was unusable)").small());
            } else if c.mode == Mode::Fused && r.phi_share > 0.9 {
                ui.label(RichText::new("  the action is mostly Phi's: pi is unsure here against Phi at this x; a higher x gives pi more weight").small());
            }
        }
        if let Some(last) = &r.last_episode {
            ui.label(RichText::new(format!("  last episode: {last}")).small());
        }
    }
}

/// The session archive: numbers, and a vx-vy heat map of the best survival over vz.
fn archive_ui(ui: &mut Ui, st: &Status) {
    let a = &st.archive;
    ui.strong(format!("Session QD archive (c = {}): {}", a.cells, st.archive_of)).on_hover_text("every finished episode (of both robots, with two) that had an alive step since the robot, task or checkpoint last changed (it starts empty then; other x and latents go on filling it), filed at its mean velocity (vx, vy, vz) with its survival steps as score; a cell keeps its best score, and QD (Eq. 35) is the sum of the cells' scores");
    ui.label(format!("{} of {} cells ({c}x{c}x{c}) filled, QD {:.0}, coverage {:.2} %", a.filled(), a.scores.len(), a.qd_score(), 100.0 * a.coverage(), c = a.cells));
    if a.filled() == 0 {
        ui.label(RichText::new("(filled as episodes end)").small());
    }
    let (c, map) = crate::viz::eval::heat_map(a);
    let best = map.iter().copied().fold(0f32, f32::max).max(1.0);
    let size = 12.0;
    let (rect, _) = ui.allocate_exact_size(egui::vec2(size * c as f32, size * c as f32), egui::Sense::hover());
    let painter = ui.painter_at(rect);
    for iy in 0..c {
        for ix in 0..c {
            let v = map[iy * c + ix];
            // vy grows upwards.
            let min = rect.left_top() + egui::vec2(ix as f32 * size, (c - 1 - iy) as f32 * size);
            let colour = if v > 0.0 {
                let t = v / best;
                Color32::from_rgb((40.0 + 215.0 * t) as u8, (60.0 + 140.0 * t) as u8, (120.0 - 80.0 * t) as u8)
            } else {
                Color32::from_gray(45)
            };
            painter.rect_filled(egui::Rect::from_min_size(min, egui::vec2(size - 1.0, size - 1.0)), 0.0, colour);
        }
    }
    ui.label(RichText::new(format!("above: vx (right) against vy (up), each over [-0.5, 0.5] m/s in {c} cells; a square's colour: the best survival among the {c} vz cells behind it")).small());
}
