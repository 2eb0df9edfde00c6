//! The lab: its panel (egui_kittest) drives the loop the window runs; the shipped
//! models fit the current network layout; `record` and the record toggle write
//! recordings with the expected entities; exported models act like the checkpoint.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};

mod common;
use common::{decode, tiny_checkpoint, tiny_library, walking_g1};

use dldl::eval::Execution;
use dldl::lab::panel::{PAUSE, PLAY, STEP, X_SLIDER};
use dldl::lab::sim_loop::OpenViewer;
use dldl::lab::{Controls, Panel, SimLoop};
use dldl::sim::scene::default_scene_path;
use dldl::viz::Layout;
use egui_kittest::kittest::Queryable;
use re_viewer::external::egui;
use egui_kittest::Harness;

/// A loop on a tiny checkpoint (with a 3-entry library) in `dir`, viewer stream off.
fn tiny_loop(dir: &Path) -> SimLoop {
    tiny_loop_of(dir, 5.0)
}

/// [`tiny_loop`] with episodes of `seconds`.
fn tiny_loop_of(dir: &Path, seconds: f64) -> SimLoop {
    tiny_loop_viewed(dir, seconds, Box::new(|_: &str, _: Layout| Ok(rerun::RecordingStream::disabled())))
}

/// [`tiny_loop_of`] with the viewer stream `open` makes.
fn tiny_loop_viewed(dir: &Path, seconds: f64, open: OpenViewer) -> SimLoop {
    let robot = walking_g1();
    tiny_checkpoint(&robot, dir);
    tiny_library(dir, 3);
    let controls = Controls::new("g1", "open", Some(dir.join("tiny.safetensors")));
    let mut sim = SimLoop::new(Arc::new(Mutex::new(controls)), default_scene_path(), Default::default(), seconds, open);
    sim.recordings = dir.join("recordings");
    sim
}

/// Viewer streams kept in memory, each sent its layout as the lab's viewer is: the
/// opener, and the storage of every recording it opened, in order.
fn viewer_in_memory() -> (OpenViewer, Arc<Mutex<Vec<rerun::sink::MemorySinkStorage>>>) {
    let storage = Arc::new(Mutex::new(vec![]));
    let kept = storage.clone();
    let open: OpenViewer = Box::new(move |_: &str, layout: Layout| {
        let (rec, mem) = rerun::RecordingStreamBuilder::new(dldl::viz::APP_ID).memory()?;
        dldl::viz::send_layout(&rec, layout)?;
        kept.lock().unwrap().push(mem);
        Ok(rec)
    });
    (open, storage)
}

/// A viewer stream written to the file `to`.
fn viewer_file(to: PathBuf) -> OpenViewer {
    Box::new(move |title: &str, layout: Layout| dldl::viz::open_with(&dldl::viz::Sink::File(to.clone()), title, layout))
}

/// The G1's control steps readable in `partial`, read as the loop idles until there are
/// `at_least` (the file's writer may lag on a loaded machine) or 30 s have passed.
fn steps_once_written(sim: &mut SimLoop, partial: &Path, at_least: usize) -> usize {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    loop {
        sim.tick().unwrap();
        let n = g1_steps_partial(partial);
        if n >= at_least || std::time::Instant::now() > deadline {
            return n;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// The G1's links (each control step logs one pose per link).
fn g1_links() -> usize {
    static N: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *N.get_or_init(|| walking_g1().model.links.len())
}

/// Robot `name`'s control steps in a decoded recording: its `link_poses` rows, one per link a step.
fn steps_of(temporal: &std::collections::BTreeMap<String, usize>, name: &str) -> Option<usize> {
    let rows = *temporal.get(&format!("/world/robot/{name}/link_poses"))?;
    assert_eq!(rows % g1_links(), 0, "{name}: {rows} link poses is not a whole number of steps");
    Some(rows / g1_links())
}

/// The G1's control steps readable in a `.partial` (0 before there are any).
fn g1_steps_partial(partial: &Path) -> usize {
    common::pose_steps_partial(partial, "g1", g1_links())
}

/// A viewer stream (off) whose `k`-th opening fails with "no viewer listening", and
/// the count of openings.
fn viewer_failing_at(k: usize) -> (OpenViewer, Arc<Mutex<usize>>) {
    let opened = Arc::new(Mutex::new(0));
    let count = opened.clone();
    let open: OpenViewer = Box::new(move |_: &str, _: Layout| {
        let mut n = count.lock().unwrap();
        *n += 1;
        if *n == k { anyhow::bail!("no viewer listening") } else { Ok(rerun::RecordingStream::disabled()) }
    });
    (open, opened)
}

fn harness(sim: &SimLoop) -> Harness<'static, Panel> {
    let panel = Panel::new(sim.controls.clone(), sim.status.clone());
    Harness::builder().with_size(egui::vec2(420.0, 1600.0)).build_ui_state(|ui, p: &mut Panel| p.ui(ui), panel)
}

/// Phi's share of the fused action robot A's next step would have with `latent`, as a
/// function of x (the mean over joints of var_pi / (var_pi + exp(x)), Eq. 37).
fn phi_share_at(sim: &SimLoop, latent: &[f32]) -> impl Fn(f64) -> f64 {
    let r = &sim.rollouts[0];
    let var = r.policy.clone().unwrap().act(r.ep.observation(), latent).unwrap().var;
    move |x| var.iter().map(|v| v / (v + x.exp())).sum::<f64>() / var.len() as f64
}

fn x_of(sim: &SimLoop) -> f64 {
    match sim.rollouts[0].execution {
        Execution::Fused { x, .. } => x,
        e => panic!("not fused: {e:?}"),
    }
}

/// Picking the G1's side zone in the panel starts x where its model walks (-4.8); an
/// x the user has moved stays where they put it when the zone changes again.
#[test]
fn a_zone_picked_in_the_panel_starts_at_its_x_unless_x_was_moved() {
    use dldl::lab::controls::{DEFAULT_X, LOWER_X};
    use egui::accesskit::Role;
    let dir = tempfile::tempdir().unwrap();
    let mut sim = tiny_loop(dir.path());
    // The x slider is on once a policy is loaded.
    sim.tick().unwrap();
    let mut h = harness(&sim);
    h.run();
    let pick = |h: &mut Harness<'static, Panel>, task: &str| {
        h.get_by_role_and_label(Role::ComboBox, "task").click();
        h.run();
        h.get_by_label(task).click();
        h.run();
    };
    pick(&mut h, "side");
    let x = || sim.controls.lock().unwrap().x;
    let task = sim.controls.lock().unwrap().task.clone();
    assert_eq!((task.as_str(), x()), ("side", LOWER_X));
    pick(&mut h, "sneak");
    assert_eq!(x(), DEFAULT_X);
    pick(&mut h, "side");
    h.get_by_role_and_label(Role::Slider, X_SLIDER).focus();
    h.run();
    h.key_press(egui::Key::ArrowRight);
    h.run();
    let moved = x();
    assert!(moved > LOWER_X, "the slider did not move: x {moved}");
    pick(&mut h, "open");
    assert_eq!(x(), moved, "a moved x stays");
}

/// The tiny checkpoint's data says 1 substep (the G1's own): a loop simulating 2 names
/// the difference in the panel's warning (not as an error), and the model still acts.
#[test]
fn a_model_trained_on_other_physics_is_named_in_the_status_and_still_acts() {
    let dir = tempfile::tempdir().unwrap();
    tiny_checkpoint(&walking_g1(), dir.path());
    tiny_library(dir.path(), 3);
    for (iterations, warned) in [(None, false), (Some(2), true)] {
        let controls = Controls::new("g1", "open", Some(dir.path().join("tiny.safetensors")));
        let off: OpenViewer = Box::new(|_: &str, _: Layout| Ok(rerun::RecordingStream::disabled()));
        let params = dldl::sim::SimParams { iterations, ..Default::default() };
        let mut sim = SimLoop::new(Arc::new(Mutex::new(controls)), default_scene_path(), params, 5.0, off);
        sim.tick().unwrap();
        let st = sim.status.lock().unwrap();
        assert_eq!(st.error, None);
        let said = st.warning.clone().unwrap_or_default();
        assert_eq!(said.contains("simulated with dt 5 ms, 1 solver substep, this run simulates dt 5 ms, 2 solver substeps"), warned, "{said:?}");
        assert_eq!(st.latent_dim, 2, "the policy acts either way");
        assert!(sim.rollouts[0].ep.steps > 0);
    }
}

#[test]
fn moving_the_x_slider_changes_the_x_the_loop_uses() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = tiny_loop(dir.path());
    sim.tick().unwrap();
    assert_eq!(x_of(&sim), dldl::lab::controls::DEFAULT_X);
    let mut h = harness(&sim);
    h.run();
    h.get_by_role_and_label(egui::accesskit::Role::Slider, X_SLIDER).focus();
    h.run();
    for _ in 0..5 {
        h.key_press(egui::Key::ArrowRight);
        h.run();
    }
    let x = sim.controls.lock().unwrap().x;
    assert!(x > dldl::lab::controls::DEFAULT_X, "the slider did not move: x {x}");
    // The next control step is the first with the new x: Phi's share of that step's
    // action is what x gives pi's variance on the state it acted on.
    let share = phi_share_at(&sim, &sim.rollouts[0].latent.clone());
    sim.tick().unwrap();
    assert_eq!(x_of(&sim), x);
    let got = sim.rollouts[0].last_phi_share;
    assert!((got - share(x)).abs() < 1e-9 && (got - share(dldl::lab::controls::DEFAULT_X)).abs() > 1e-6, "the step had Phi's share {got}: x {x} gives {}, the old x {}", share(x), share(dldl::lab::controls::DEFAULT_X));
    // "baseline only" runs Phi, "policy only" is the x -> +inf limit.
    h.get_by_label("baseline only").click();
    h.run();
    sim.tick().unwrap();
    assert_eq!(sim.rollouts[0].execution, Execution::Baseline);
    h.get_by_label("policy only").click();
    h.run();
    sim.tick().unwrap();
    assert_eq!(x_of(&sim), f64::INFINITY);
}

#[test]
fn picking_a_latent_changes_the_policy_input() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = tiny_loop(dir.path());
    // Entry 0 an episode that fell: the "library" button goes to entry 1.
    let path = dir.path().join("tiny.latents.json");
    let mut lib = dldl::learn::encode::LatentLibrary::load(&path).unwrap();
    lib.episodes[0].termination = "fall".into();
    lib.save(&path).unwrap();
    sim.tick().unwrap();
    assert_eq!(sim.rollouts[0].latent, lib.episodes[0].latent);
    let mut h = harness(&sim);
    h.run();
    let label = format!("a2: {}", dldl::learn::latent_map::style_label(&lib.episodes[2]));
    h.get_by_label(&label).click();
    h.run();
    // The step the next tick takes is given the new latent (its Phi share follows pi's
    // variance for that latent, not the old one's).
    let x = x_of(&sim);
    let (new, old) = (phi_share_at(&sim, &lib.episodes[2].latent)(x), phi_share_at(&sim, &lib.episodes[0].latent)(x));
    sim.tick().unwrap();
    assert_eq!(sim.rollouts[0].latent, lib.episodes[2].latent);
    let got = sim.rollouts[0].last_phi_share;
    assert!((got - new).abs() < 1e-9 && (got - old).abs() > 1e-9, "the step had Phi's share {got}: the new latent gives {new}, the old {old}");
    // What the policy is given at the next step is that latent.
    let obs = sim.rollouts[0].ep.observation().to_vec();
    let policy = sim.rollouts[0].policy.clone().unwrap();
    let want = policy.act(&obs, &lib.episodes[2].latent).unwrap().mean;
    let s = sim.rollouts[0].step().unwrap();
    assert_eq!(s.mu_pi.unwrap(), want);
    // A random draw and a manual latent along the library's principal directions.
    h.get_by_label("random").click();
    h.run();
    sim.tick().unwrap();
    assert!(sim.rollouts[0].latent.iter().all(|z| (-1.0..1.0).contains(z)));
    assert_ne!(sim.rollouts[0].latent, lib.episodes[2].latent);
    h.get_by_label("manual").click();
    h.run();
    sim.tick().unwrap();
    let map = dldl::learn::latent_map::LatentMap::of(&lib).unwrap();
    assert_eq!(sim.rollouts[0].latent, map.mean, "manual starts at the library mean");
    h.get_by_label("library").click();
    h.run();
    sim.tick().unwrap();
    assert_eq!(sim.rollouts[0].latent, lib.episodes[1].latent, "the first entry of a whole episode");
    // Robot B starts on another entry than A's: the same latent from the same start
    // would walk the same walk.
    h.get_by_label("second robot B, same start, its own latent").click();
    h.run();
    sim.tick().unwrap();
    assert_eq!(sim.rollouts.len(), 2);
    assert_eq!(sim.rollouts[1].latent, lib.episodes[2].latent);
}

#[test]
fn pause_stops_the_sim_clock_and_step_runs_one_control_step() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = tiny_loop(dir.path());
    for _ in 0..3 {
        sim.tick().unwrap();
    }
    let t = sim.sim_time();
    assert!(t > 0.0);
    let mut h = harness(&sim);
    h.run();
    h.get_by_label(PAUSE).click();
    h.run();
    for _ in 0..5 {
        sim.tick().unwrap();
    }
    assert_eq!(sim.sim_time(), t, "paused, the clock stands");
    h.get_by_label(STEP).click();
    h.run();
    for _ in 0..5 {
        sim.tick().unwrap();
    }
    assert!((sim.sim_time() - t - 0.02).abs() < 1e-9, "one control step: {} -> {}", t, sim.sim_time());
    h.get_by_label(PLAY).click();
    h.run();
    sim.tick().unwrap();
    assert!(sim.sim_time() > t + 0.03);
}

#[test]
fn a_second_robot_starts_beside_the_first_and_the_record_toggle_writes_a_readable_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = tiny_loop(dir.path());
    // Every step to the logging thread: the one that stops the file finds it busy.
    sim.handoff_every = std::time::Duration::ZERO;
    sim.tick().unwrap();
    // B added while paused: the episode starts again with both, not yet stepped, and
    // B's start is A's (the same perturbed pose, whatever its latent).
    {
        let mut c = sim.controls.lock().unwrap();
        c.second = Some(dldl::lab::LatentChoice::Library(1));
        c.playing = false;
    }
    sim.tick().unwrap();
    assert_eq!(sim.rollouts.len(), 2);
    let start = |i: usize| {
        let s = sim.rollouts[i].ep.sim.state();
        format!("{:?} {:?} {:?} {:?}", s.base, s.q, s.qd, s.base_linvel)
    };
    assert_eq!(sim.rollouts[0].ep.steps, 0);
    assert_eq!(start(0), start(1), "B starts where A does");
    {
        let mut c = sim.controls.lock().unwrap();
        c.playing = true;
        c.record = true;
    }
    // Past the file's flush each simulated second (50 steps), and over several
    // hand-offs to the logging thread.
    for _ in 0..120 {
        sim.tick().unwrap();
    }
    assert_eq!(sim.rollouts.len(), 2);
    let (a, b) = (&sim.rollouts[0], &sim.rollouts[1]);
    assert!(a.ep.steps > 0 && a.ep.steps == b.ep.steps && a.ep.sim.time() == b.ep.sim.time(), "A and B start together and step together");
    assert_ne!(sim.rollouts[0].latent, sim.rollouts[1].latent);
    let recorded = a.ep.steps;
    assert!(recorded > 100, "the episode ended after {recorded} steps, before the part this test is for");
    // While it records, the `.partial` is readable and holds the steps up to the file's
    // last flush (each simulated second, 50 steps; rerun's own batching writes them
    // sooner still): what a killed lab leaves. Paused, as a lab the user stops to look:
    // its idle passes hand on what the loop still holds (the logging thread may have
    // been busy through the last steps on a loaded machine), the due flush with it.
    // Read once the file's writer has caught up.
    sim.controls.lock().unwrap().playing = false;
    let recording: PathBuf = sim.status.lock().unwrap().recording.clone().expect("recording");
    let partial = dldl::viz::partial_path(&recording);
    let last_flush = recorded as usize - 25;
    let flushed = steps_once_written(&mut sim, &partial, last_flush);
    assert_eq!(sim.rollouts[0].ep.steps, recorded, "paused, no step is taken");
    // Up to every step and the start pose: rerun's batcher may have written them all.
    assert!((last_flush..=recorded as usize + 1).contains(&flushed), "{flushed} of {recorded} steps in {} while recording", partial.display());
    sim.controls.lock().unwrap().record = false;
    sim.tick().unwrap();
    let saved: PathBuf = sim.status.lock().unwrap().saved.last().cloned().expect("a saved recording");
    // Named for robot, zone and the UTC second it began: lab-g1-open-YYYYMMDD-HHMMSSZ.rrd.
    let name = saved.file_name().unwrap().to_string_lossy().to_string();
    let stamp = name.strip_prefix("lab-g1-open-").and_then(|s| s.strip_suffix("Z.rrd")).unwrap_or_else(|| panic!("{name}"));
    assert!(stamp.len() == 15 && stamp.chars().enumerate().all(|(i, c)| if i == 8 { c == '-' } else { c.is_ascii_digit() }) && stamp.starts_with("20"), "{name}");
    let (temporal, statics, timelines) = decode(&saved);
    assert!(timelines.contains("lab_step"), "{timelines:?}");
    // Steps are logged while the next ones run: stopping the recording still writes
    // every step taken while it was on, once, and none after; before them, the pose
    // the robots stood in when it began (step 0 here).
    for name in ["g1", "g1_b"] {
        assert_eq!(steps_of(&temporal, name), Some(recorded as usize + 1), "{name}");
    }
    for e in ["/plots/latent/g1_b", "/plots/poe/g1/phi_share", "/latent_map/g1"] {
        assert!(temporal.contains_key(e), "{e} in {:?}", temporal.keys().collect::<Vec<_>>());
    }
    assert!(temporal.contains_key("/latent_map/library") && !statics.contains("/latent_map/library"), "the library at a time");
}

/// At full speed the viewer is sent the rows of one step in a few (the last before a
/// pause among them) and every event; the record toggle's file every step.
#[test]
fn a_fast_loop_thins_the_viewers_steps_but_not_its_events_nor_the_files_steps() {
    let dir = tempfile::tempdir().unwrap();
    let viewer = dir.path().join("viewer.rrd");
    let to = viewer.clone();
    let mut sim = tiny_loop_viewed(dir.path(), 5.0, viewer_file(to));
    // One robot step a second: thinned once the loop's rate is measured (after half a
    // second of play), by far more than the 5 waited for.
    sim.viewer_rate = Some(1.0);
    // Hand-offs by the file's flush (each 50 steps) alone: each hand-off's last step
    // goes to the viewer whole, and one every 20 ms of a slow machine's wall clock
    // would be more than the thinning leaves.
    sim.handoff_every = std::time::Duration::from_secs(3600);
    {
        let mut c = sim.controls.lock().unwrap();
        // The file and the viewer's loggers start with the same episode, so they see the same events.
        c.record = true;
        // The untrained policy alone: it falls, and episodes end and restart.
        c.mode = dldl::lab::Mode::PolicyOnly;
    }
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while sim.status.lock().unwrap().viewer_stride < 5 {
        sim.tick().unwrap();
        assert!(std::time::Instant::now() < deadline, "not thinned: {:?}", sim.status.lock().unwrap().viewer_stride);
    }
    // Steps logged from here on are thinned (the viewer's stride is set as steps go to be logged).
    let (thinned_from, steps0) = (sim.lab_step(), sim.session_steps());
    while sim.session_steps() < steps0 + 500 {
        sim.tick().unwrap();
    }
    sim.controls.lock().unwrap().playing = false;
    sim.tick().unwrap();
    sim.flush().unwrap();
    let last = sim.lab_step() as i64;
    sim.controls.lock().unwrap().record = false;
    sim.tick().unwrap();
    let file: PathBuf = sim.status.lock().unwrap().saved.last().cloned().expect("a saved recording");
    let steps = |path: &Path| {
        let mut t = common::times_of(path, "/world/robot/g1/link_poses", "lab_step");
        t.dedup();
        t
    };
    // The viewer's stream is still open: read as the viewer would, from its `.partial`.
    let viewer = dldl::viz::partial_path(&viewer);
    let (all, shown) = (steps(&file), steps(&viewer));
    // Every step, and each episode's start pose at a lab step of its own (the first at
    // 0), so no episode's last step is hidden by the next one's start.
    assert_eq!(all, (0..=last).collect::<Vec<_>>(), "the file takes every step");
    assert!(last > sim.session_steps() as i64 + 1, "episodes restarted: {last} lab steps, {} control steps", sim.session_steps());
    assert_eq!(shown.last(), Some(&last), "the viewer shows the step the loop paused at");
    let late = shown.iter().filter(|&&t| t > thinned_from as i64).count();
    assert!(late > 0 && late < 250, "the viewer took {late} of the last 500 steps");
    let events = |path: &Path, timeline| common::times_of(path, &format!("/{}", dldl::viz::paths::events()), timeline);
    let (in_file, in_viewer) = (events(&file, "lab_step"), events(&viewer, "lab_step"));
    assert_eq!(in_viewer, in_file, "every step's events reach the viewer");
    assert!(!in_file.is_empty(), "no event in 600+ steps of an untrained policy alone");
    // A contact or a fall ends the episode, and its last step is sent whole. The
    // latent's place on the map is logged with each episode's start pose, which every
    // output takes whole.
    let map = |path: &Path, timeline| common::times_of(path, "/latent_map/g1", timeline);
    let on_map = map(&viewer, "lab_step");
    assert_eq!(on_map, map(&file, "lab_step"), "the latent's moves on the map reach the viewer");
    assert!(on_map.len() > 2 && on_map.iter().all(|t| shown.binary_search(t).is_ok()), "{on_map:?} not with start poses the viewer shows");
    // At their own episode steps, not those of the last step sent whole.
    assert_eq!(map(&viewer, "step"), map(&file, "step"));
    assert_eq!(events(&viewer, "step"), events(&file, "step"));
    // Paused, the rate falls to 0 within half a second (the pause restarts it), and
    // the thinning goes.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while sim.status.lock().unwrap().viewer_stride > 1 {
        sim.tick().unwrap();
        assert!(std::time::Instant::now() < deadline, "still thinned while paused");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert_eq!(sim.status.lock().unwrap().real_time_factor, 0.0);
}

/// With "restart when the episode ends" off, the ended episode's last steps still
/// reach the recording (they once waited for a reset or quit).
#[test]
fn an_episode_that_ends_without_restart_sends_its_last_steps() {
    let dir = tempfile::tempdir().unwrap();
    // 123 steps: the file's flush each 50 steps hands the steps to 100 on; the rest wait.
    let mut sim = tiny_loop_of(dir.path(), 2.46);
    // No hand-off to the logging thread on its own: steps wait for a flush or a drain.
    sim.handoff_every = std::time::Duration::from_secs(3600);
    {
        let mut c = sim.controls.lock().unwrap();
        c.auto_restart = false;
        c.record = true;
        c.seed = 3;
    }
    let mut ticks = 0;
    while sim.rollouts.is_empty() || !sim.rollouts[0].is_over() {
        sim.tick().unwrap();
        ticks += 1;
        assert!(ticks < 2000, "the episode did not end");
    }
    let steps = sim.rollouts[0].ep.steps as usize;
    assert!(!steps.is_multiple_of(50), "{steps} steps: the last flush would carry them all");
    let partial = dldl::viz::partial_path(&sim.status.lock().unwrap().recording.clone().expect("recording"));
    // Its steps and the start pose.
    let rows = steps_once_written(&mut sim, &partial, steps + 1);
    assert_eq!(rows, steps + 1, "the ended episode's steps in {}", partial.display());
    assert_eq!(sim.rollouts[0].ep.steps as usize, steps, "not restarted");
    // Over, the lab is paused (the panel offers play and step); play starts the next.
    assert!(!sim.controls.lock().unwrap().playing, "an ended episode pauses the lab");
    sim.controls.lock().unwrap().playing = true;
    sim.tick().unwrap();
    sim.tick().unwrap();
    assert!(sim.rollouts[0].ep.steps < 5 && !sim.rollouts[0].is_over(), "play did not start the next episode");
}

/// A new episode (a robot picked while paused) shows its robot at once, standing at
/// the start: the viewer is sent its pose before any step.
#[test]
fn a_robot_picked_while_paused_is_shown_at_its_start_before_any_step() {
    use rerun::log::{Chunk, LogMsg};
    let dir = tempfile::tempdir().unwrap();
    let (open, storage) = viewer_in_memory();
    let mut sim = tiny_loop_viewed(dir.path(), 5.0, open);
    sim.controls.lock().unwrap().playing = false;
    sim.tick().unwrap();
    sim.controls.lock().unwrap().checkpoint = None;
    sim.controls.lock().unwrap().robot = "h1_2".into();
    sim.tick().unwrap();
    sim.flush().unwrap();
    assert_eq!(sim.session_steps(), 0, "paused: no step");
    // The H1-2's recording (the second the viewer was sent): its link poses at step 0.
    let msgs = storage.lock().unwrap().get(1).expect("the H1-2's recording").take();
    let at = |entity: &str| {
        let mut steps = vec![];
        for m in &msgs {
            let LogMsg::ArrowMsg(_, arrow) = m else { continue };
            let chunk = Chunk::from_arrow_msg(arrow).unwrap();
            // The static marker styles have no time.
            if let (true, Some(t)) = (chunk.entity_path().to_string() == entity, chunk.timelines().get(&rerun::TimelineName::from("step"))) {
                steps.extend(t.times_raw().to_vec());
            }
        }
        steps
    };
    let poses = at("/world/robot/h1_2/link_poses");
    assert!(!poses.is_empty() && poses.iter().all(|&t| t == 0), "the H1-2's start pose in the viewer, at step 0: {poses:?}");
    // Its markers too (an episode before's would otherwise stay where it ended).
    for marker in ["com", "footsteps"] {
        assert_eq!(at(&format!("/world/robot/h1_2/{marker}")), vec![0], "{marker}");
    }
}

/// A latent on the entry the old model starts on moves to the new model's starting
/// entry when the model changes (as x moves to the zone's start); one picked stays.
#[test]
fn a_latent_on_the_old_models_start_moves_to_the_new_ones() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = tiny_loop(dir.path());
    sim.tick().unwrap();
    // Another model whose first entry fell: it starts on entry 1.
    std::fs::copy(dir.path().join("tiny.safetensors"), dir.path().join("other.safetensors")).unwrap();
    let mut lib = tiny_library(dir.path(), 3);
    lib.episodes[0].termination = "fall".into();
    lib.checkpoint = "other.safetensors".into();
    lib.save(&dir.path().join("other.latents.json")).unwrap();
    for (start, after) in [(0, 1), (2, 2)] {
        {
            let mut c = sim.controls.lock().unwrap();
            c.checkpoint = Some(dir.path().join("tiny.safetensors"));
            c.latent = dldl::lab::LatentChoice::Library(start);
        }
        sim.tick().unwrap();
        sim.controls.lock().unwrap().checkpoint = Some(dir.path().join("other.safetensors"));
        sim.tick().unwrap();
        assert_eq!(sim.status.lock().unwrap().default_entry, 1);
        assert_eq!(sim.controls.lock().unwrap().latent, dldl::lab::LatentChoice::Library(after), "from entry {start}");
    }
    // Robot B on the entry A moves to moves on to the next: the two stay apart.
    {
        let mut c = sim.controls.lock().unwrap();
        c.checkpoint = Some(dir.path().join("tiny.safetensors"));
        c.latent = dldl::lab::LatentChoice::Library(0);
        c.second = Some(dldl::lab::LatentChoice::Library(1));
    }
    sim.tick().unwrap();
    sim.controls.lock().unwrap().checkpoint = Some(dir.path().join("other.safetensors"));
    sim.tick().unwrap();
    let c = sim.controls.lock().unwrap().clone();
    assert_eq!((c.latent, c.second), (dldl::lab::LatentChoice::Library(1), Some(dldl::lab::LatentChoice::Library(2))));
}

/// A robot whose control step fails pauses the loop, but the other robot's step of
/// that pass is still logged (and the pause's error clears once stepping resumes).
#[test]
fn one_robots_failed_step_keeps_the_others_and_its_error_clears_on_resume() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = tiny_loop(dir.path());
    {
        let mut c = sim.controls.lock().unwrap();
        c.second = Some(dldl::lab::LatentChoice::Library(1));
        c.record = true;
    }
    for _ in 0..10 {
        sim.tick().unwrap();
    }
    let before = sim.rollouts[1].ep.steps as usize;
    // Robot A's policy input of the wrong size: its next step is an error.
    let good = std::mem::replace(&mut sim.rollouts[0].latent, vec![0.0]);
    let err = sim.tick().unwrap_err();
    assert!(format!("{err:#}").contains("g1's control step failed"), "{err:#}");
    assert_eq!(sim.rollouts[1].ep.steps as usize, before + 1, "B stepped");
    assert_eq!(sim.rollouts[0].ep.steps as usize, before, "A's bad latent is caught before its physics steps");
    assert!(!sim.controls.lock().unwrap().playing, "the error paused the loop");
    assert!(sim.status.lock().unwrap().error.is_some());
    sim.rollouts[0].latent = good;
    sim.controls.lock().unwrap().playing = true;
    assert!(sim.tick().unwrap());
    assert_eq!(sim.status.lock().unwrap().error, None, "play clears what paused it");
    sim.controls.lock().unwrap().record = false;
    sim.tick().unwrap();
    let saved: PathBuf = sim.status.lock().unwrap().saved.last().cloned().expect("a saved recording");
    let (temporal, _, _) = decode(&saved);
    // The start pose, the failed pass's B step (A took none); then one more step each.
    assert_eq!(steps_of(&temporal, "g1_b"), Some(1 + before + 2), "B's steps");
    assert_eq!(steps_of(&temporal, "g1"), Some(1 + before + 1), "A's steps");
}

/// A robot whose policy fails inside a step (the physics went ahead with Phi's action)
/// pauses the loop; that step is logged, with an event saying why.
#[test]
fn a_policy_that_fails_inside_a_step_pauses_the_loop_and_its_step_is_logged_with_why() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = tiny_loop(dir.path());
    sim.controls.lock().unwrap().record = true;
    for _ in 0..5 {
        sim.tick().unwrap();
    }
    let before = sim.rollouts[0].ep.steps as usize;
    // The PoE refuses x = NaN after Phi has been asked for its action.
    sim.rollouts[0].execution = Execution::Fused { x: f64::NAN, stochastic: false };
    let err = format!("{:#}", sim.tick().unwrap_err());
    assert!(err.contains("g1's control step failed") && err.contains("x is NaN"), "{err}");
    assert_eq!(sim.rollouts[0].ep.steps as usize, before + 1, "the physics stepped with Phi's action");
    assert!(!sim.controls.lock().unwrap().playing, "the error paused the loop");
    sim.controls.lock().unwrap().record = false;
    sim.tick().unwrap();
    let saved: PathBuf = sim.status.lock().unwrap().saved.last().cloned().expect("a saved recording");
    let (temporal, _, _) = decode(&saved);
    assert_eq!(steps_of(&temporal, "g1"), Some(1 + before + 1), "the start pose, the steps, the failed one");
    let events = common::event_texts(&saved);
    assert!(events.iter().any(|t| t.starts_with("g1, t = ") && t.contains("the policy failed in this step") && t.contains("x is NaN")), "{events:?}");
}

/// A change made while the loop applies the controls (x moved as the viewer opens, as
/// it may be during a long model load) applies before the next step, not after it.
#[test]
fn a_change_made_while_the_controls_apply_takes_effect_at_the_next_step() {
    let dir = tempfile::tempdir().unwrap();
    tiny_checkpoint(&walking_g1(), dir.path());
    tiny_library(dir.path(), 3);
    let controls = Arc::new(Mutex::new(Controls::new("g1", "open", Some(dir.path().join("tiny.safetensors")))));
    let (panel, mut opened) = (controls.clone(), 0.0);
    let open: OpenViewer = Box::new(move |_: &str, _: Layout| {
        opened += 1.0;
        panel.lock().unwrap().x = -opened;
        Ok(rerun::RecordingStream::disabled())
    });
    let mut sim = SimLoop::new(controls, default_scene_path(), Default::default(), 5.0, open);
    sim.recordings = dir.path().join("recordings");
    assert!(!sim.tick().unwrap(), "no step at the x the panel has moved from");
    assert_eq!(sim.session_steps(), 0);
    assert!(sim.tick().unwrap());
    assert_eq!((sim.session_steps(), x_of(&sim)), (1, -1.0), "the first step is at the new x");
    // Paused, a step asked for with a second robot (a new layout): x moves as it opens,
    // and the step asked for runs on the next pass, at that x.
    {
        let mut c = sim.controls.lock().unwrap();
        (c.playing, c.second, c.step_requests) = (false, Some(dldl::lab::LatentChoice::Library(1)), c.step_requests + 1);
    }
    assert!(!sim.tick().unwrap());
    assert!(sim.tick().unwrap(), "the step asked for is kept");
    assert_eq!((sim.session_steps(), x_of(&sim), sim.rollouts.len()), (2, -2.0, 2));
    assert!(!sim.tick().unwrap(), "and runs once");
}

/// A record toggle whose file cannot be made turns itself off and says why beside it,
/// while the loop runs on; the message goes once a file starts.
#[test]
fn a_recording_that_cannot_be_made_turns_the_toggle_off_and_says_why() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = tiny_loop(dir.path());
    // Where the recordings would go is a file.
    std::fs::write(dir.path().join("recordings"), b"").unwrap();
    sim.tick().unwrap();
    sim.controls.lock().unwrap().record = true;
    for _ in 0..3 {
        assert!(sim.tick().unwrap(), "the loop runs on");
    }
    assert!(!sim.controls.lock().unwrap().record, "the toggle is off");
    let st = sim.status.lock().unwrap().clone();
    assert!(st.record_error.as_deref().is_some_and(|e| e.contains("recordings")) && st.recording.is_none() && st.error.is_none(), "{st:?}");
    // Once recordings can be made, the next try starts one and the message goes.
    std::fs::remove_file(dir.path().join("recordings")).unwrap();
    sim.controls.lock().unwrap().record = true;
    sim.tick().unwrap();
    let st = sim.status.lock().unwrap().clone();
    assert!(st.recording.is_some() && st.record_error.is_none(), "{st:?}");
}

/// A new layout with the record toggle on closes the old file and starts another:
/// when the old one cannot be closed, that stays said beside the toggle; when the new
/// layout fails to start, the next play starts the file.
#[test]
fn a_layout_change_while_recording_reports_a_lost_file_and_records_again_after_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let robot = walking_g1();
    tiny_checkpoint(&robot, dir.path());
    let mut controls = Controls::new("g1", "open", Some(dir.path().join("tiny.safetensors")));
    controls.record = true;
    // The third viewer recording (the second layout change) fails to open.
    let (flaky, _) = viewer_failing_at(3);
    let mut sim = SimLoop::new(Arc::new(Mutex::new(controls)), default_scene_path(), Default::default(), 5.0, flaky);
    sim.recordings = dir.path().join("recordings");
    sim.tick().unwrap();
    let first: PathBuf = sim.status.lock().unwrap().recording.clone().expect("recording");
    // The first file cannot be moved into place: a folder has its name.
    std::fs::create_dir_all(&first).unwrap();
    sim.controls.lock().unwrap().second = Some(dldl::lab::LatentChoice::Library(1));
    sim.tick().unwrap();
    let st = sim.status.lock().unwrap().clone();
    assert!(st.record_error.as_deref().is_some_and(|e| e.contains("cannot move")), "{st:?}");
    let second = st.recording.clone().expect("the new layout records");
    assert_ne!(second, first);
    // The next layout fails to start after closing the second file: paused, nothing
    // records; play starts the episode, and the next pass its file.
    sim.controls.lock().unwrap().second = None;
    assert!(sim.tick().is_err());
    for _ in 0..3 {
        sim.tick().unwrap();
        assert_eq!(sim.status.lock().unwrap().recording, None, "paused after the error");
    }
    sim.controls.lock().unwrap().playing = true;
    sim.tick().unwrap();
    sim.tick().unwrap();
    let st = sim.status.lock().unwrap().clone();
    assert!(st.recording.is_some(), "recording again");
    // The lost first file is still counted (the lab's exit names it); the message went.
    assert_eq!(st.unclosed, vec![dldl::viz::partial_path(&first)]);
    assert_eq!(st.record_error, None);
    // With the one-robot layout: a file of one robot.
    let third = st.recording.unwrap();
    sim.controls.lock().unwrap().record = false;
    sim.tick().unwrap();
    let (temporal, _, _) = decode(&third);
    assert!(steps_of(&temporal, "g1").is_some() && steps_of(&temporal, "g1_b").is_none(), "{:?}", temporal.keys().collect::<Vec<_>>());
    // Every file written is kept in order (the lab's exit names each), the lost one not.
    assert_eq!(sim.status.lock().unwrap().saved, vec![second, third]);
}

/// A latent the model cannot give is shown, the robot keeps its latent, and the
/// message goes once a latent it can give is picked.
#[test]
fn a_latent_that_cannot_be_had_is_shown_until_one_that_can_is_picked() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = tiny_loop(dir.path());
    sim.tick().unwrap();
    let before = sim.rollouts[0].latent.clone();
    sim.controls.lock().unwrap().latent = dldl::lab::LatentChoice::Library(9);
    sim.tick().unwrap();
    let shown = sim.status.lock().unwrap().latent_error.clone();
    assert!(shown.as_deref().is_some_and(|e| e.contains("latent 9") && e.contains("3 entries")), "{shown:?}");
    assert_eq!(sim.rollouts[0].latent, before, "kept its latent");
    assert!(sim.controls.lock().unwrap().playing, "not an error that pauses");
    sim.controls.lock().unwrap().latent = dldl::lab::LatentChoice::Library(2);
    sim.tick().unwrap();
    assert_eq!(sim.status.lock().unwrap().latent_error, None);
    let lib = dldl::learn::encode::LatentLibrary::load(&dir.path().join("tiny.latents.json")).unwrap();
    assert_eq!(sim.rollouts[0].latent, lib.episodes[2].latent);
}

/// `dldl record` of `seconds` on a tiny checkpoint (library latent 1, x -2.4) written
/// in `dir`, and where it records to.
fn tiny_record(dir: &Path, seconds: &str) -> (Command, PathBuf) {
    tiny_checkpoint(&walking_g1(), dir);
    tiny_library(dir, 3);
    let out = dir.join("r.rrd");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_dldl"));
    cmd.args(["record", "--checkpoint"]).arg(dir.join("tiny.safetensors"));
    cmd.args(["--task", "open", "--latent", "1", "--x", "-2.4", "--seconds", seconds, "--out"]).arg(&out);
    (cmd, out)
}

/// A 600 s [`tiny_record`] started with its output to `stdio`, once `steps` steps are
/// readable in its `.partial` (or it has exited, or 120 s have passed).
/// rerun's own batching is held off (its tick and size limits out of reach), so what
/// reaches the file before the end is what the recorder sent of itself: its held rows,
/// at most 200 ms old (`viz::series`), and its once-a-second flush.
fn long_record_past(dir: &Path, steps: usize, stdio: fn() -> std::process::Stdio) -> (std::process::Child, PathBuf) {
    let (mut cmd, out) = tiny_record(dir, "600");
    cmd.env("RERUN_FLUSH_TICK_SECS", "1000000").env("RERUN_FLUSH_NUM_BYTES", "1000000000000").env("RERUN_FLUSH_NUM_ROWS", "1000000000000");
    let mut child = cmd.stdout(stdio()).stderr(stdio()).spawn().unwrap();
    let partial = dldl::viz::partial_path(&out);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while g1_steps_partial(&partial) < steps && std::time::Instant::now() < deadline && child.try_wait().unwrap().is_none() {
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    (child, out)
}

#[test]
fn record_with_a_checkpoint_logs_the_latent_its_map_and_the_poe_split() {
    let dir = tempfile::tempdir().unwrap();
    let (mut cmd, out) = tiny_record(dir.path(), "0.5");
    let status = cmd.output().unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    let (temporal, statics, _) = decode(&out);
    for e in ["/plots/latent/g1", "/plots/poe/g1/phi_share", "/plots/velocity/g1/achieved/vz"] {
        assert_eq!(temporal.get(e), Some(&25), "{e}");
    }
    assert_eq!(steps_of(&temporal, "g1"), Some(25));
    // The latent logged is the one asked for (library entry 1), at every step.
    let want: Vec<f64> = tiny_library(dir.path(), 3).episodes[1].latent.iter().map(|&z| z as f64).collect();
    let rows = common::rows_of::<f64, f64>(&out, "/plots/latent/g1", rerun::Scalars::descriptor_scalars().component);
    assert!(rows.len() == 25 && rows.iter().all(|(_, z)| *z == want), "{rows:?}");
    assert!(String::from_utf8_lossy(&status.stdout).contains("library latent 1, x -2.4:"), "{}", String::from_utf8_lossy(&status.stdout));
    assert_eq!(temporal.get("/latent_map/g1"), Some(&1), "the latent's place on the map, logged once (it does not change)");
    assert_eq!(temporal.get("/latent_map/library"), Some(&1), "the library, logged once at the first step");
    assert!(!statics.contains("/latent_map/library"));
    // Laid out as the lab is: the latent, velocity and PoE plots' legends (hidden, in
    // the bottom left, hidden) and two y ranges (velocity, PoE); the events without
    // their path column.
    let blueprint = common::blueprint_entities(&out);
    let count = |end: &str| blueprint.iter().filter(|e| e.ends_with(end)).count();
    assert_eq!((count("/PlotLegend"), count("/ScalarAxis"), count("/TextLogColumns")), (3, 2, 1), "{blueprint:?}");
    // The robot and events; velocity, base velocity, height and joints (tabs); the
    // latent, its map, the PoE split: every plot logged has a view.
    assert_eq!(common::blueprint_views(&out), 9, "{blueprint:?}");
    assert_eq!(temporal.get("/plots/joints/g1"), Some(&25));
}

/// A `record` killed mid-run leaves its `.partial`, readable up to the last steps written.
#[test]
fn a_killed_record_leaves_a_readable_partial_file() {
    let dir = tempfile::tempdir().unwrap();
    // Past two of its once-a-second flushes (50 steps each).
    let (mut child, out) = long_record_past(dir.path(), 100, std::process::Stdio::null);
    let partial = dldl::viz::partial_path(&out);
    let rows = |p: &Path| g1_steps_partial(p);
    // A second run given the same --out is refused: the two streams would interleave.
    let second = tiny_record(dir.path(), "0.5").0.output().unwrap();
    let e = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success() && e.contains("is being written by another evaluation, merge or recording"), "{e}");
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!out.exists(), "a killed run is not moved into place");
    let left = rows(&partial);
    assert!(left >= 100, "{left} steps readable in {}", partial.display());
    // The killed run's lock went with it: the next run takes the path over.
    let again = tiny_record(dir.path(), "0.5").0.output().unwrap();
    assert!(again.status.success() && out.exists(), "{}", String::from_utf8_lossy(&again.stderr));
}

/// Ctrl-C ends a `record` after the step under way: the file is closed under its own
/// name (no `.partial`) with every step taken, and the exit status is 130 (143 for
/// SIGTERM, which stops it the same way).
#[test]
fn ctrl_c_ends_a_record_with_its_file_in_place() {
    let dir = tempfile::tempdir().unwrap();
    let (child, out) = long_record_past(dir.path(), 50, std::process::Stdio::piped);
    let partial = dldl::viz::partial_path(&out);
    // SAFETY: a signal to our own child, which has not been waited for (its pid is live).
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let done = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(130), "{stderr}");
    assert!(out.exists() && !partial.exists(), "{stderr}");
    let said: usize = stderr
        .split("stopped by Ctrl-C after ")
        .nth(1)
        .and_then(|t| t.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no step count in: {stderr}"));
    assert!((50..30_000).contains(&said), "{said} steps");
    let (temporal, _, _) = decode(&out);
    assert_eq!(steps_of(&temporal, "g1"), Some(said), "every step taken is in {}", out.display());
    // Again into the same --out, stopped by SIGTERM (what `kill`, `timeout` and a batch
    // scheduler send) as Ctrl-C stops it: the whole earlier recording is kept, the cut
    // run goes beside it, and the status is SIGTERM's.
    let (before, beside) = (std::fs::read(&out).unwrap(), dldl::viz::interrupted_path(&out));
    let (child, _) = long_record_past(dir.path(), 50, std::process::Stdio::piped);
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let done = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(143), "{stderr}");
    assert!(stderr.contains("SIGTERM: stopping at the next safe point") && stderr.contains("stopped by SIGTERM after "), "{stderr}");
    assert!(std::fs::read(&out).unwrap() == before && beside.exists() && stderr.contains("is the earlier recording, kept"), "{stderr}");
}

#[test]
fn an_exported_model_acts_like_its_checkpoint_and_cannot_be_resumed() {
    let dir = tempfile::tempdir().unwrap();
    let robot = walking_g1();
    let ck = tiny_checkpoint(&robot, dir.path());
    let out = dir.path().join("small.safetensors");
    ck.export_acting(&out).unwrap();
    let small = dldl::learn::Checkpoint::read(&out).unwrap();
    assert!(small.acting_only);
    let (a, b) = (dldl::learn::act::Policy::from_checkpoint(&ck).unwrap(), dldl::learn::act::Policy::from_checkpoint(&small).unwrap());
    let obs: Vec<f64> = (0..ck.dims.state).map(|k| (k as f64 * 0.37).sin()).collect();
    let (da, db) = (a.act(&obs, &[0.3, -0.6]).unwrap(), b.act(&obs, &[0.3, -0.6]).unwrap());
    // The checkpoint acts with its weights rounded to f16 and f32 biases, on every CPU
    // (with F16C or without), and so does its export: bit for bit.
    assert_eq!((&da.mean, &da.var), (&db.mean, &db.var), "the export acts differently from its checkpoint");
    let Err(err) = small.into_trainer(&dldl::learn::device("cpu").unwrap()) else { panic!("an exported model resumed") };
    assert!(format!("{err:#}").contains("holds only the policy"), "{err:#}");
    assert!(std::fs::metadata(&out).unwrap().len() < std::fs::metadata(dir.path().join("tiny.safetensors")).unwrap().len() / 4);
}

#[test]
fn the_shipped_models_load_and_fit_the_current_network_layout() {
    let dir = dldl::lab::models_dir();
    let mut seen = 0;
    // Every robot and zone has its model, named for them (the lab picks them by name).
    for robot in dldl::robot::ROBOTS {
        for task in dldl::sim::scene::TASKS {
            let path = dir.join(format!("{robot}-{task}.safetensors"));
            let m = dldl::lab::model::Model::load(&path).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
            assert_eq!((m.robot.as_str(), m.task.as_str()), (robot, task), "{}", path.display());
        }
    }
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "safetensors") {
            continue;
        }
        let m = dldl::lab::model::Model::load(&path).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
        let robot = dldl::robot::Robot::by_name(&m.robot).unwrap().for_walking();
        let layout = dldl::data::collect::layout(&robot, &m.task, &Default::default());
        assert_eq!(m.policy.state_dim, layout.obs_names.len(), "{}", path.display());
        assert_eq!(m.policy.action_dim, layout.action_names.len(), "{}", path.display());
        let ck = dldl::learn::Checkpoint::read(&path).unwrap();
        ck.layout.check_matches(&layout, "shipped model").unwrap();
        // Its data's digest, which the read above checked (a file without one is read unchecked).
        let bytes = std::fs::read(&path).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        assert!(String::from_utf8_lossy(&bytes[8..8 + n]).contains("\"content_fnv1a\":"), "{} holds no digest: export it again", path.display());
        let lib = m.library.as_ref().unwrap_or_else(|| panic!("{} ships without its latent library", path.display()));
        assert!(!lib.episodes.is_empty());
        // The lab starts on the first entry of an episode that ran its full length.
        let k = dldl::lab::default_latent(Some(lib));
        assert_eq!(lib.episodes[k].termination, "time_limit", "{}", path.display());
        assert!(lib.episodes[..k].iter().all(|e| e.termination != "time_limit"), "{}", path.display());
        let mut none_whole = lib.clone();
        none_whole.episodes.iter_mut().for_each(|e| e.termination = "fall".into());
        assert_eq!(dldl::lab::default_latent(Some(&none_whole)), 0);
        seen += 1;
    }
    assert!(dldl::lab::default_model().exists(), "the lab's default model {} is missing", dldl::lab::default_model().display());
    assert_eq!(seen, dldl::robot::ROBOTS.len() * dldl::sim::scene::TASKS.len());
}

/// The lab window under Xvfb (Vulkan through lavapipe): it opens, streams, and its
/// screenshot is a real picture (the panel beside the viewer; README describes one).
/// Then Ctrl-C closes it as its close button would: the record toggle's file is closed
/// under its name, and the exit status is 130.
#[test]
fn the_lab_window_opens_under_xvfb_takes_a_screenshot_and_closes_on_ctrl_c() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("lab.png");
    let child = Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 1600x1000x24"])
        .arg(env!("CARGO_BIN_EXE_dldl"))
        .args(["lab", "--record", "--screenshot"])
        .arg(&png)
        .args(["--screenshot-after", "6", "--seconds", "5", "--quit-after", "120", "--size", "1400x900"])
        .lab_in(dir.path())
        .spawn()
        .expect("xvfb-run (Debian package xvfb; .ci/run installs it)");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(100);
    while !png.exists() && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    // xvfb-run's shell runs dldl as its child.
    let lab = children_of(child.id()).into_iter().find(|(_, name)| name == "dldl").map(|(pid, _)| pid);
    if let Some(pid) = lab {
        // SAFETY: a signal to a live process of this test's.
        assert_eq!(unsafe { libc::kill(pid, libc::SIGINT) }, 0);
    }
    let out = child.wait_with_output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(lab.is_some(), "no dldl under xvfb-run:\n{stdout}\n{stderr}");
    assert_eq!(out.status.code(), Some(130), "dldl lab, then Ctrl-C:\n{stdout}\n{stderr}");
    let img = image::open(&png).unwrap().to_rgba8();
    assert_eq!((img.width(), img.height()), (1400, 900), "the window is --size");
    // `--msaa auto` turns multisampling off on a CPU adapter (lavapipe here, which
    // egui-wgpu names a software rasterizer) and says so; on a GPU it keeps it.
    let software = stderr.contains("Software rasterizer detected");
    assert_eq!(stderr.contains("the viewer draws without MSAA"), software, "{stderr}");
    assert!(stdout.contains("frame time") && stdout.contains("UI work"), "{stdout}");
    // Not a blank frame: many distinct colours (panel text, 3-D view, plots).
    let colours: std::collections::HashSet<[u8; 4]> = img.pixels().step_by(7).map(|p| p.0).collect();
    assert!(colours.len() > 200, "only {} distinct colours", colours.len());
    assert_robot_shown(&img);
    // The recording, in place and readable.
    let files: Vec<PathBuf> = std::fs::read_dir(dir.path().join("recordings")).unwrap().map(|e| e.unwrap().path()).collect();
    assert!(files.len() == 1 && files[0].extension().is_some_and(|e| e == "rrd"), "{files:?}");
    let (temporal, _, _) = decode(&files[0]);
    assert!(steps_of(&temporal, "g1").is_some_and(|n| n > 0), "{:?}", temporal.keys().collect::<Vec<_>>());
}

/// `dldl lab --offscreen`: the same app drawn with no display at all (no X server,
/// Vulkan through lavapipe here): it steps and draws frames, says on what, prints the
/// frame times with the drawing's, and its screenshot, read back from the texture the
/// frames are drawn into, is the whole window's picture.
#[test]
fn the_lab_draws_offscreen_with_no_display_and_prints_its_frame_times() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("offscreen.png");
    let lab_at = |at: &Path, args: &[&str]| {
        let mut child = Command::new(env!("CARGO_BIN_EXE_dldl")).arg("lab").args(args).env_remove("DISPLAY").env_remove("WAYLAND_DISPLAY").lab_in(at).spawn().unwrap();
        // A lab that does not end by itself fails the test rather than hanging it.
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
        while child.try_wait().unwrap().is_none() {
            if std::time::Instant::now() > deadline {
                child.kill().ok();
                panic!("dldl lab {args:?} still running after 120 s: {:?}", child.wait_with_output().unwrap());
            }
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        child.wait_with_output().unwrap()
    };
    let lab = |args: &[&str]| lab_at(dir.path(), args);
    let out = lab(&["--offscreen", "--quit-after", "5", "--size", "900x600", "--seconds", "5", "--screenshot", png.to_str().unwrap(), "--screenshot-after", "3"]);
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "dldl lab --offscreen:\n{stdout}\n{stderr}");
    assert!(stdout.contains("drawing offscreen at 900x600 on "), "{stdout}");
    let frames: usize = stdout.split(" frames; the last").next().and_then(|s| s.rsplit('\n').next()).and_then(|n| n.trim().parse().ok()).unwrap_or_else(|| panic!("no frame count:\n{stdout}"));
    // A loaded machine's lavapipe may take seconds a frame (the first compiles its
    // pipelines): one drawn is what this shows.
    assert!(frames >= 1, "{frames} frames in 5 s");
    assert!(stdout.contains("drawing (until the device is done)") && stdout.contains("frame time") && stdout.contains("UI work"), "{stdout}");
    let img = image::open(&png).unwrap().to_rgba8();
    assert_eq!((img.width(), img.height()), (900, 600), "the picture is --size");
    let colours: std::collections::HashSet<[u8; 4]> = img.pixels().step_by(7).map(|p| p.0).collect();
    assert!(colours.len() > 200, "only {} distinct colours", colours.len());
    assert_robot_shown(&img);
    // What it cannot do is said, not tried.
    let out = lab(&["--offscreen"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--quit-after"), "{}", String::from_utf8_lossy(&out.stderr));
    let out = lab(&["--offscreen", "--quit-after", "1", "--viewer", "spawn"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--offscreen draws the embedded viewer"), "{}", String::from_utf8_lossy(&out.stderr));
    // A robot or task the loop could not run is said before anything opens (the loop
    // failed at its first pass, and only the panel said so).
    for (flag, value, why) in [("--robot", "foo", "unknown robot 'foo'"), ("--task", "foo", "no zone/task 'foo'")] {
        let out = lab(&["--offscreen", "--quit-after", "1", flag, value]);
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && e.contains(flag) && e.contains(why), "{e}");
    }
    // The screenshot's default 10 s would come after the end.
    let out = lab(&["--offscreen", "--quit-after", "2", "--screenshot", "late.png"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("is not before --quit-after"), "{}", String::from_utf8_lossy(&out.stderr));
    // Without --quit-after a screenshot ends the run once taken, as in the window.
    let only = dir.path().join("only.png");
    let out = lab(&["--offscreen", "--size", "640x480", "--seconds", "5", "--screenshot", only.to_str().unwrap(), "--screenshot-after", "1"]);
    assert!(out.status.success() && only.is_file(), "{}", String::from_utf8_lossy(&out.stderr));
    // A scripted run whose record toggle failed ends in failure (it said so on stderr,
    // ran on, and exited 0).
    let blocked = tempfile::tempdir().unwrap();
    std::fs::write(blocked.path().join("recordings"), b"a file where the folder goes").unwrap();
    let out = lab_at(blocked.path(), &["--offscreen", "--quit-after", "1", "--size", "640x480", "--record"]);
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.code() == Some(1) && e.contains("error: the record toggle failed:") && e.contains("recordings is a file"), "{e}");
}

/// The robot is in the picture: its links' light blue-grey (`viz`'s [200, 200, 210]:
/// blue 1.05 times red, however lit) covers more pixels than anything else has of it.
/// At 900x600 the robot covered about 2 100 such pixels, the rest of the window (the
/// interface's greys, the door frame's [120, 120, 130] at 1.08) under 20. An empty
/// 3-D view (the viewer given no data) has none.
fn assert_robot_shown(img: &image::RgbaImage) {
    let robot = img.pixels().filter(|p| {
        let [r, g, b, _] = p.0.map(f64::from);
        (100.0..=235.0).contains(&r) && (r - g).abs() <= 4.0 && (1.035..=1.065).contains(&(b / r))
    });
    let n = robot.count();
    assert!(n >= 400, "{n} pixels of the robot's colour: is the robot in the picture?");
}

/// How the lab tests run `dldl lab`: Vulkan (lavapipe here), in `dir`, output caught.
trait LabIn {
    fn lab_in(&mut self, dir: &Path) -> &mut Self;
}

impl LabIn for Command {
    fn lab_in(&mut self, dir: &Path) -> &mut Self {
        self.env("WGPU_BACKEND", "vulkan")
            // eframe's kept state (window size, viewer settings) stays in the test's folder.
            .env("XDG_DATA_HOME", dir)
            .current_dir(dir)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
    }
}

/// The processes whose parent is `pid`, with their names (Linux `/proc`).
fn children_of(pid: u32) -> Vec<(i32, String)> {
    let Ok(entries) = std::fs::read_dir("/proc") else { return vec![] };
    entries
        .filter_map(|e| {
            let stat = std::fs::read_to_string(e.ok()?.path().join("stat")).ok()?;
            // `pid (name) state ppid ...`; the name may hold spaces, so split at the last ')'.
            let (head, tail) = stat.rsplit_once(')')?;
            let (child, name) = head.split_once(" (")?;
            let ppid: u32 = tail.split_whitespace().nth(1)?.parse().ok()?;
            (ppid == pid).then(|| Some((child.trim().parse().ok()?, name.to_string())))?
        })
        .collect()
}

/// The model `dldl lab` loaded at the start is the one the loop acts with: its file is
/// not read again (here it is gone before the first pass).
#[test]
fn a_preloaded_model_is_taken_without_reading_its_file_again() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = tiny_loop(dir.path());
    let path = dir.path().join("tiny.safetensors");
    sim.preloaded = Some(dldl::lab::model::Model::load(&path).unwrap());
    std::fs::remove_file(&path).unwrap();
    sim.tick().unwrap();
    let st = sim.status.lock().unwrap();
    assert_eq!((st.model_error.clone(), st.latent_dim, st.library.len()), (None, 2, 3), "model {:?}", st.model);
}

/// Models swapped while the viewer's recording goes on: each part of it shows the
/// library of the model acting then (logged on the lab's timeline, not static, where
/// the last would stand for all), and Phi alone after them empties the map's library
/// and the robot's point on it.
#[test]
fn each_model_swapped_in_shows_its_own_library_and_phi_alone_empties_the_latent_map() {
    use rerun::log::{Chunk, LogMsg};
    let dir = tempfile::tempdir().unwrap();
    // A second model, its library of 5 entries.
    let other = dir.path().join("other");
    std::fs::create_dir(&other).unwrap();
    tiny_checkpoint(&walking_g1(), &other);
    tiny_library(&other, 5);
    let (open, storage) = viewer_in_memory();
    let mut sim = tiny_loop_viewed(dir.path(), 5.0, open);
    // The first model (the loop's own), the second, then none.
    for swap in [None, Some(Some(other.join("tiny.safetensors"))), Some(None)] {
        if let Some(checkpoint) = swap {
            sim.controls.lock().unwrap().checkpoint = checkpoint;
        }
        for _ in 0..3 {
            sim.tick().unwrap();
        }
    }
    sim.flush().unwrap();
    let msgs = storage.lock().unwrap().first().expect("the viewer's stream").take();
    // Points on the map by the lab's step (the view's timeline), then row id (the
    // batcher may send chunks out of order): the library's and the robot's.
    let (mut library, mut robot, mut margin) = (vec![], vec![], vec![]);
    for m in &msgs {
        let LogMsg::ArrowMsg(_, arrow) = m else { continue };
        let chunk = Chunk::from_arrow_msg(arrow).unwrap();
        let points = chunk.iter_slices::<[f32; 2]>(rerun::Points2D::descriptor_positions().component).map(|r| r.len());
        let at = |what: &str| chunk.timelines().get(&rerun::TimelineName::from("lab_step")).unwrap_or_else(|| panic!("{what} at a lab step")).times_raw().to_vec();
        let rows = match chunk.entity_path().to_string().as_str() {
            "/latent_map/library" => &mut library,
            "/latent_map/margin/g1" => &mut margin,
            "/latent_map/g1" => &mut robot,
            _ => continue,
        };
        rows.extend(at(&chunk.entity_path().to_string()).into_iter().zip(chunk.row_ids()).zip(points));
    }
    for rows in [&mut library, &mut robot, &mut margin] {
        rows.sort();
    }
    fn counts<T>(rows: &[(T, usize)]) -> Vec<usize> {
        rows.iter().map(|(_, n)| *n).collect()
    }
    // Once per episode: a model's library again at each of its episodes' starts.
    let mut libraries = counts(&library);
    libraries.dedup();
    assert_eq!(libraries, [3, 5, 0], "the libraries' points, by lab step: {library:?}");
    // The robot's point moves to the second model's map (its start), then is emptied.
    let robot_counts = counts(&robot);
    assert_eq!((robot_counts.first(), robot_counts.last()), (Some(&1), Some(&0)), "the robot's point: {robot:?}");
    assert!(robot_counts.iter().filter(|&&n| n == 1).count() >= 2, "a point on each model's map: {robot:?}");
    // The unseen corners that keep the point inside the view go with it.
    let margin: Vec<usize> = counts(&margin);
    assert_eq!((margin.first(), margin.last()), (Some(&2), Some(&0)), "the point's margin corners: {margin:?}");
}

/// "reset views" (clicked in the panel) sends the lab's layout again to the viewer
/// recording it has, each view's camera following its robot's anchor again; no new
/// recording is opened, and the episode goes on.
#[test]
fn reset_views_sends_the_layout_again_and_the_episode_goes_on() {
    use rerun::external::re_sdk_types::blueprint::archetypes::EyeControls3D;
    use rerun::log::{Chunk, LogMsg};
    let dir = tempfile::tempdir().unwrap();
    let (open, storage) = viewer_in_memory();
    let mut sim = tiny_loop_viewed(dir.path(), 5.0, open);
    // Steps go to the logging thread at every step, the viewer's output with them: the
    // click is read while the thread may hold it.
    sim.handoff_every = std::time::Duration::ZERO;
    sim.controls.lock().unwrap().second = Some(dldl::lab::LatentChoice::Library(1));
    for _ in 0..5 {
        sim.tick().unwrap();
    }
    let mut panel = harness(&sim);
    panel.get_by_label(dldl::lab::panel::RESET_VIEWS).click();
    panel.run();
    assert_eq!(sim.controls.lock().unwrap().view_resets, 1);
    for _ in 0..5 {
        sim.tick().unwrap();
    }
    sim.flush().unwrap();
    assert_eq!(sim.rollouts[0].ep.steps, 10, "the episode went on");
    let opened = storage.lock().unwrap();
    assert_eq!(opened.len(), 1, "one viewer recording");
    let msgs = opened[0].take();
    let activations: Vec<_> = msgs
        .iter()
        .filter_map(|m| match m {
            LogMsg::BlueprintActivationCommand(c) => Some(c.clone()),
            _ => None,
        })
        .collect();
    assert_eq!(activations.len(), 2, "the layout at the start, and again");
    assert!(activations[1].make_active && activations[1].blueprint_id != activations[0].blueprint_id);
    // The second blueprint's cameras track the two robots' anchors.
    let mut tracked = vec![];
    for m in &msgs {
        let LogMsg::ArrowMsg(store, arrow) = m else { continue };
        if store != &activations[1].blueprint_id {
            continue;
        }
        let chunk = Chunk::from_arrow_msg(arrow).unwrap();
        if chunk.entity_path().to_string().ends_with("/EyeControls3D") {
            tracked.extend(chunk.iter_slices::<String>(EyeControls3D::descriptor_tracking_entity().component).flat_map(|r| r.into_iter().map(|s| s.to_string())));
        }
    }
    tracked.sort();
    let mut want = vec![dldl::viz::paths::view_anchor("g1"), dldl::viz::paths::view_anchor(&dldl::viz::paths::second_robot("g1"))];
    want.sort();
    assert_eq!(tracked, want);
}

/// Paused on an ended episode, "step" starts the next one (at its start); the request
/// is served then, not kept to fire after a later reset.
#[test]
fn a_step_asked_for_on_an_ended_episode_starts_the_next_and_is_served_once() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = tiny_loop_of(dir.path(), 0.1);
    {
        let mut c = sim.controls.lock().unwrap();
        c.mode = dldl::lab::Mode::BaselineOnly;
        c.auto_restart = false;
        c.speed = f64::INFINITY;
    }
    while !sim.rollouts.first().is_some_and(|r| r.is_over()) {
        sim.tick().unwrap();
    }
    assert_eq!(sim.rollouts[0].ep.steps, 5, "0.1 s at 50 Hz");
    {
        let mut c = sim.controls.lock().unwrap();
        c.playing = false;
        c.step_requests += 1;
    }
    assert!(!sim.tick().unwrap(), "starting the next episode is not a step");
    assert_eq!(sim.rollouts[0].ep.steps, 0, "the next episode, at its start");
    assert!(!sim.tick().unwrap(), "nothing more was asked for");
    sim.controls.lock().unwrap().step_requests += 1;
    assert!(sim.tick().unwrap());
    assert_eq!(sim.rollouts[0].ep.steps, 1);
}

#[test]
fn a_viewer_that_fails_to_open_pauses_the_loop_with_the_error_until_play_tries_again() {
    let dir = tempfile::tempdir().unwrap();
    let robot = walking_g1();
    tiny_checkpoint(&robot, dir.path());
    let controls = Controls::new("g1", "open", Some(dir.path().join("tiny.safetensors")));
    let (flaky, opened) = viewer_failing_at(1);
    let mut sim = SimLoop::new(Arc::new(Mutex::new(controls)), default_scene_path(), Default::default(), 5.0, flaky);
    assert!(sim.tick().is_err());
    for _ in 0..5 {
        assert!(!sim.tick().unwrap(), "paused: nothing steps");
    }
    assert_eq!(*opened.lock().unwrap(), 1, "not retried on every pass");
    assert!(!sim.controls.lock().unwrap().playing);
    assert!(sim.status.lock().unwrap().error.as_deref().unwrap().contains("no viewer listening"));
    sim.controls.lock().unwrap().playing = true;
    sim.tick().unwrap();
    assert!(sim.tick().unwrap(), "play opened the viewer again and stepped");
    assert_eq!(*opened.lock().unwrap(), 2);
}

/// A layout change (robot B added) whose viewer failed to open, then a reset while
/// paused: the new layout is still owed, so the reset opens it, not the two robots'
/// loggers into the old one-robot recording (B had no shapes or view there).
#[test]
fn a_reset_after_a_failed_layout_change_opens_the_new_layout() {
    let dir = tempfile::tempdir().unwrap();
    let (flaky, opened) = viewer_failing_at(2);
    let mut sim = tiny_loop_viewed(dir.path(), 5.0, flaky);
    sim.tick().unwrap();
    sim.controls.lock().unwrap().second = Some(dldl::lab::LatentChoice::Library(1));
    assert!(sim.tick().is_err(), "the second layout's viewer fails to open");
    assert!(!sim.controls.lock().unwrap().playing, "paused on the error");
    sim.controls.lock().unwrap().reset_requests += 1;
    sim.tick().unwrap();
    assert_eq!(*opened.lock().unwrap(), 3, "the reset opened the two robots' layout");
    assert_eq!(sim.rollouts.len(), 2);
}

/// The record toggle turned on mid-episode: the file's view anchor goes on from where
/// the viewer's has come to (the robot has walked on), not from the task's view; with
/// the viewer's stream off, from where the robot has come to.
#[test]
fn a_file_begun_mid_episode_places_the_view_anchor_where_the_walk_has_brought_it() {
    let dir = tempfile::tempdir().unwrap();
    let to = dir.path().join("viewer.rrd");
    let viewed = tiny_loop_viewed(dir.path(), 20.0, viewer_file(to));
    let (moved, walked) = anchor_of_a_file_begun_after_4_s(viewed);
    // A 1 s low-pass of a walk at ~0.3 m/s, 4 s on: well past the start, behind the base.
    assert!(moved > 0.25 && moved < walked, "the anchor moved {moved} m, the base {walked} m");
    let other = tempfile::tempdir().unwrap();
    let (moved, walked) = anchor_of_a_file_begun_after_4_s(tiny_loop_of(other.path(), 20.0));
    assert!((moved - walked).abs() < 0.05, "with no viewer the anchor moved {moved} m, the base {walked} m");
}

/// Phi walks 4 s, then a file records 20 steps: how far its first view anchor is past
/// the task view's target, and how far the base had come from the task's start.
fn anchor_of_a_file_begun_after_4_s(mut sim: SimLoop) -> (f64, f64) {
    {
        let mut c = sim.controls.lock().unwrap();
        c.mode = dldl::lab::Mode::BaselineOnly;
        c.speed = f64::INFINITY;
    }
    while sim.rollouts.first().is_none_or(|r| r.ep.sim.time() < 4.0) {
        sim.tick().unwrap();
    }
    let task = sim.rollouts[0].ep.sim.scene.as_ref().unwrap().task("open").unwrap().clone();
    let walked = sim.rollouts[0].ep.sim.state().base.translation.x - task.start.translation.x;
    assert!(walked > 0.5, "Phi walked {walked} m in 4 s");
    sim.controls.lock().unwrap().record = true;
    for _ in 0..20 {
        sim.tick().unwrap();
    }
    sim.controls.lock().unwrap().record = false;
    sim.tick().unwrap();
    let saved: PathBuf = sim.status.lock().unwrap().saved.last().cloned().expect("a saved recording");
    let at = common::rows_of::<[f32; 3], [f32; 3]>(&saved, "/world/robot/g1/view_anchor", rerun::Transform3D::descriptor_translation().component);
    let target = dldl::viz::Eye::of_task(&task).unwrap().target;
    let (step, first) = at.iter().min_by_key(|(step, _)| *step).expect("anchor rows in the file");
    assert!(*step > 150, "the file began at episode step {step}");
    // No row of the file (its start pose's included) puts the anchor back at the task's
    // view: it would jump there and back.
    let least = at.iter().flat_map(|(_, v)| v).map(|p| p[0] - target[0]).fold(f32::INFINITY, f32::min);
    assert!(least > 0.2, "an anchor row {least} m past the task view's target");
    ((first[0][0] - target[0]) as f64, walked)
}

/// The loop in its own thread (`SimLoop::run`, as the window runs it) held up inside its
/// viewer's opening: the panel goes on drawing and takes a pause; once the loop is free
/// it applies the pause before any step (none is taken), then play runs it, and `stop`
/// ends it.
#[test]
fn the_panel_stays_live_while_the_loop_thread_is_held_up_and_its_changes_apply_after() {
    let dir = tempfile::tempdir().unwrap();
    let (release, held) = std::sync::mpsc::channel::<()>();
    let (entered, inside) = std::sync::mpsc::channel::<()>();
    let (held, entered) = (Mutex::new(held), Mutex::new(entered));
    let open: OpenViewer = Box::new(move |_: &str, _: Layout| {
        entered.lock().unwrap().send(()).ok();
        held.lock().unwrap().recv().ok();
        Ok(rerun::RecordingStream::disabled())
    });
    let sim = tiny_loop_viewed(dir.path(), 5.0, open);
    let (controls, status) = (sim.controls.clone(), sim.status.clone());
    let mut h = harness(&sim);
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let thread = std::thread::spawn({
        let stop = stop.clone();
        move || sim.run(stop)
    });
    // Held up for certain (and the model, loaded before the viewer opens, in the
    // status): the panel's layout no longer changes under the click below.
    inside.recv_timeout(std::time::Duration::from_secs(60)).expect("the loop opens its viewer");
    for _ in 0..3 {
        h.run();
    }
    h.get_by_label(PAUSE).click();
    h.run();
    assert!(!controls.lock().unwrap().playing, "the panel took the pause while the loop was held up");
    assert_eq!(status.lock().unwrap().session_steps, 0);
    release.send(()).unwrap();
    let wait_for = |what: &str, done: &dyn Fn(&dldl::lab::Status) -> bool| {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
        while !done(&status.lock().unwrap()) {
            assert!(std::time::Instant::now() < deadline, "{what}: not within 60 s");
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    };
    wait_for("the model loaded", &|st| st.model.contains("tiny.safetensors"));
    // Paused from the start: however long it is given, it takes no step.
    std::thread::sleep(std::time::Duration::from_millis(300));
    assert_eq!(status.lock().unwrap().session_steps, 0, "a step ran though the pause came first");
    h.run();
    h.get_by_label(PLAY).click();
    h.run();
    wait_for("steps after play", &|st| st.session_steps > 0);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    thread.join().unwrap().unwrap();
}

/// Once an episode ends and the next has begun, the panel's robot line still says how
/// the last one went (restart on, it would show only the new one's "alive").
#[test]
fn the_last_episode_is_described_while_the_next_runs() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = tiny_loop_of(dir.path(), 0.1);
    for _ in 0..12 {
        sim.tick().unwrap();
    }
    let st = sim.status.lock().unwrap().clone();
    assert!(st.episodes >= 1 && st.robots[0].ending.is_none(), "a later episode runs: {st:?}");
    let last = st.robots[0].last_episode.clone().expect("the last episode described");
    assert!(last == "5 steps, ran to the time limit" || last.contains("fell (") || last.contains("non-foot contact"), "{last}");
    assert_eq!(st.episode_seconds, 0.1);
}

/// A checkpoint refused for one robot (another robot's) is loaded when the robot it is
/// for is picked with the same checkpoint path, and the refusal's warning goes.
#[test]
fn picking_the_robot_a_refused_checkpoint_is_for_loads_it() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = tiny_loop(dir.path());
    sim.controls.lock().unwrap().robot = "h1_2".into();
    sim.tick().unwrap();
    {
        let st = sim.status.lock().unwrap();
        assert!(st.warning.as_deref().is_some_and(|w| w.contains("is a g1 checkpoint; running Phi alone on h1_2")), "{:?}", st.warning);
        assert_eq!(st.latent_dim, 0);
    }
    sim.controls.lock().unwrap().robot = "g1".into();
    sim.tick().unwrap();
    let st = sim.status.lock().unwrap();
    // (The tiny model is untrained: that is all the warning says now.)
    assert!(st.warning.as_deref().is_none_or(|w| !w.contains("running Phi alone")), "{:?}", st.warning);
    assert_eq!(st.latent_dim, 2, "{:?}", st.model);
}

/// The session archive fills as episodes end, goes on filling when x changes (what the
/// session explores), and starts again for another zone (or robot, or checkpoint):
/// one archive of two zones' episodes scores nothing in particular.
#[test]
fn the_session_archive_is_of_one_robot_zone_and_model() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = tiny_loop_of(dir.path(), 0.1);
    let ticks = |sim: &mut SimLoop, n: usize| (0..n).for_each(|_| {
        sim.tick().unwrap();
    });
    ticks(&mut sim, 12);
    let (filled, qd, of, episodes) = {
        let st = sim.status.lock().unwrap();
        (st.archive.filled(), st.archive.qd_score(), st.archive_of.clone(), st.episodes)
    };
    assert!(filled >= 1 && qd > 0.0 && episodes == 2, "{filled} cells after {episodes} episodes");
    assert_eq!(of, "g1 open, tiny.safetensors");
    sim.controls.lock().unwrap().x = -1.0;
    ticks(&mut sim, 6);
    let st = sim.status.lock().unwrap().clone();
    // An episode ended at the new x, and the archive was not started again.
    assert_eq!(st.episodes, episodes + 1);
    assert!(st.archive.filled() >= filled && st.archive.qd_score() >= qd && st.archive_of == of, "x changed: the archive went on");
    sim.controls.lock().unwrap().task = "side".into();
    ticks(&mut sim, 1);
    let st = sim.status.lock().unwrap().clone();
    assert_eq!((st.archive.filled(), st.archive_of.as_str()), (0, "g1 side, tiny.safetensors"));
    ticks(&mut sim, 12);
    assert!(sim.status.lock().unwrap().archive.filled() >= 1);
    // A checkpoint that does not load: the archive is named for what runs, Phi alone.
    sim.controls.lock().unwrap().checkpoint = Some(dir.path().join("missing.safetensors"));
    ticks(&mut sim, 1);
    assert_eq!(sim.status.lock().unwrap().archive_of, "g1 side, Phi alone");
}
