//! The lab: its panel (egui_kittest) drives the loop the window runs; the shipped
//! models fit the current network layout; `record` and the record toggle write
//! recordings with the expected entities; exported models act like the checkpoint.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};

mod common;
use common::{decode, decode_partial, tiny_checkpoint, tiny_library, walking_g1};

use dldl::eval::Execution;
use dldl::lab::panel::{PAUSE, PLAY, STEP, X_SLIDER};
use dldl::lab::sim_loop::OpenViewer;
use dldl::lab::{Controls, Panel, SimLoop};
use dldl::sim::scene::default_scene_path;
use egui_kittest::kittest::Queryable;
use re_viewer::external::egui;
use egui_kittest::Harness;

/// A loop on a tiny checkpoint (with a 3-entry library) in `dir`, viewer stream off.
fn tiny_loop(dir: &Path) -> SimLoop {
    tiny_loop_of(dir, 5.0)
}

/// [`tiny_loop`] with episodes of `seconds`.
fn tiny_loop_of(dir: &Path, seconds: f64) -> SimLoop {
    let robot = walking_g1();
    tiny_checkpoint(&robot, dir);
    tiny_library(dir, 3);
    let controls = Controls::new("g1", "open", Some(dir.join("tiny.safetensors")));
    let off: OpenViewer = Box::new(|_: &str, _: &[String]| Ok(rerun::RecordingStream::disabled()));
    let mut sim = SimLoop::new(Arc::new(Mutex::new(controls)), default_scene_path(), Default::default(), seconds, off);
    sim.recordings = dir.join("recordings");
    sim
}

/// The G1 pelvis rows readable in `partial`, read as the loop idles until there are
/// `at_least` (rerun's writer may lag on a loaded machine) or 30 s have passed.
fn pelvis_rows_once_written(sim: &mut SimLoop, partial: &Path, at_least: usize) -> usize {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    loop {
        sim.tick().unwrap();
        let n = decode_partial(partial).get("/world/robot/g1/pelvis").copied().unwrap_or(0);
        if n >= at_least || std::time::Instant::now() > deadline {
            return n;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

fn harness(sim: &SimLoop) -> Harness<'static, Panel> {
    let panel = Panel::new(sim.controls.clone(), sim.status.clone());
    Harness::builder().with_size(egui::vec2(420.0, 1600.0)).build_ui_state(|ui, p: &mut Panel| p.ui(ui), panel)
}

fn x_of(sim: &SimLoop) -> f64 {
    match sim.rollouts[0].execution {
        Execution::Fused { x, .. } => x,
        e => panic!("not fused: {e:?}"),
    }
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
        let off: OpenViewer = Box::new(|_: &str, _: &[String]| Ok(rerun::RecordingStream::disabled()));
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
    assert_eq!(x_of(&sim), dldl::lab::controls::DEFAULT_X, "not before the next control step");
    sim.tick().unwrap();
    assert_eq!(x_of(&sim), x);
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
    sim.tick().unwrap();
    assert_eq!(sim.rollouts[0].latent, lib.episodes[2].latent);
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
    {
        let mut c = sim.controls.lock().unwrap();
        c.second = Some(dldl::lab::LatentChoice::Library(1));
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
    // Read once rerun's writer has caught up.
    sim.controls.lock().unwrap().playing = false;
    let recording: PathBuf = sim.status.lock().unwrap().recording.clone().expect("recording");
    let partial = dldl::viz::partial_path(&recording);
    let last_flush = recorded as usize - 25;
    let flushed = pelvis_rows_once_written(&mut sim, &partial, last_flush);
    assert_eq!(sim.rollouts[0].ep.steps, recorded, "paused, no step is taken");
    assert!((last_flush..=recorded as usize).contains(&flushed), "{flushed} of {recorded} steps in {} while recording", partial.display());
    sim.controls.lock().unwrap().record = false;
    sim.tick().unwrap();
    let saved: PathBuf = sim.status.lock().unwrap().saved.clone().expect("a saved recording");
    let (temporal, statics, timelines) = decode(&saved);
    assert!(timelines.contains("lab_step"), "{timelines:?}");
    // Steps are logged while the next ones run: stopping the recording still writes
    // every step taken while it was on, once, and none after.
    for e in ["/world/robot/g1/pelvis", "/world/robot/g1_b/pelvis"] {
        assert_eq!(temporal.get(e), Some(&(recorded as usize)), "{e}");
    }
    for e in ["/world/robot/g1/pelvis", "/world/robot/g1_b/pelvis", "/plots/latent/g1_b", "/plots/poe/g1/phi_share", "/latent_map/g1"] {
        assert!(temporal.contains_key(e), "{e} in {:?}", temporal.keys().collect::<Vec<_>>());
    }
    assert!(statics.contains("/latent_map/library"));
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
    let rows = pelvis_rows_once_written(&mut sim, &partial, steps);
    assert_eq!(rows, steps, "the ended episode's steps in {}", partial.display());
    assert_eq!(sim.rollouts[0].ep.steps as usize, steps, "not restarted");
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

#[test]
fn record_with_a_checkpoint_logs_the_latent_its_map_and_the_poe_split() {
    let dir = tempfile::tempdir().unwrap();
    let (mut cmd, out) = tiny_record(dir.path(), "0.5");
    let status = cmd.output().unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    let (temporal, statics, _) = decode(&out);
    for e in ["/plots/latent/g1", "/plots/poe/g1/phi_share", "/plots/velocity/g1/achieved/vz", "/world/robot/g1/pelvis"] {
        assert_eq!(temporal.get(e), Some(&25), "{e}");
    }
    assert_eq!(temporal.get("/latent_map/g1"), Some(&1), "the latent's place on the map, logged once (it does not change)");
    assert!(statics.contains("/latent_map/library"));
}

/// A `record` killed mid-run leaves its `.partial`, readable up to the last steps written.
#[test]
fn a_killed_record_leaves_a_readable_partial_file() {
    let dir = tempfile::tempdir().unwrap();
    let (mut cmd, out) = tiny_record(dir.path(), "600");
    let mut child = cmd.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null()).spawn().unwrap();
    let partial = dldl::viz::partial_path(&out);
    let rows = |p: &Path| decode_partial(p).get("/world/robot/g1/pelvis").copied().unwrap_or(0);
    // Past two of its once-a-second flushes (50 steps each).
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while rows(&partial) < 100 && std::time::Instant::now() < deadline && child.try_wait().unwrap().is_none() {
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    // A second run given the same --out is refused: the two streams would interleave.
    let second = tiny_record(dir.path(), "0.5").0.output().unwrap();
    let e = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success() && e.contains("is being written by another recording"), "{e}");
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!out.exists(), "a killed run is not moved into place");
    let left = rows(&partial);
    assert!(left >= 100, "{left} steps readable in {}", partial.display());
    // The killed run's lock went with it: the next run takes the path over.
    let again = tiny_record(dir.path(), "0.5").0.output().unwrap();
    assert!(again.status.success() && out.exists(), "{}", String::from_utf8_lossy(&again.stderr));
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
    if dldl::learn::act::acts_in_f16() {
        // The checkpoint acts with f16 weights and f32 biases, and so does its export.
        assert_eq!((&da.mean, &da.var), (&db.mean, &db.var), "the export acts differently from its checkpoint");
    } else {
        // The checkpoint acts in f32 here, its export with f16 weights.
        let diff = da.mean.iter().zip(&db.mean).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        assert!(diff < 5e-3, "exported policy differs by {diff}");
    }
    let Err(err) = small.into_trainer(&dldl::learn::device("cpu").unwrap()) else { panic!("an exported model resumed") };
    assert!(format!("{err:#}").contains("holds only the policy"), "{err:#}");
    assert!(std::fs::metadata(&out).unwrap().len() < std::fs::metadata(dir.path().join("tiny.safetensors")).unwrap().len() / 4);
}

#[test]
fn the_shipped_models_load_and_fit_the_current_network_layout() {
    let dir = dldl::lab::models_dir();
    let mut seen = 0;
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
    assert!(seen >= 1);
}

/// The lab window under Xvfb (Vulkan through lavapipe): it opens, streams, and its
/// screenshot is a real picture (the panel beside the viewer; README describes one).
#[test]
fn the_lab_window_opens_under_xvfb_and_takes_a_screenshot() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("lab.png");
    let out = Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 1600x1000x24"])
        .arg(env!("CARGO_BIN_EXE_dldl"))
        .args(["lab", "--screenshot"])
        .arg(&png)
        .args(["--screenshot-after", "6", "--seconds", "5", "--quit-after", "7", "--size", "1400x900"])
        .env("WGPU_BACKEND", "vulkan")
        // eframe's kept state (window size, viewer settings) stays in the test's folder.
        .env("XDG_DATA_HOME", dir.path())
        .output()
        .expect("xvfb-run (Debian package xvfb; .ci/run installs it)");
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "dldl lab failed:\n{stdout}\n{stderr}");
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
}

#[test]
fn a_viewer_that_fails_to_open_pauses_the_loop_with_the_error_until_play_tries_again() {
    let dir = tempfile::tempdir().unwrap();
    let robot = walking_g1();
    tiny_checkpoint(&robot, dir.path());
    let controls = Controls::new("g1", "open", Some(dir.path().join("tiny.safetensors")));
    let opened = Arc::new(Mutex::new(0));
    let count = opened.clone();
    let flaky: OpenViewer = Box::new(move |_: &str, _: &[String]| {
        let mut n = count.lock().unwrap();
        *n += 1;
        if *n == 1 { anyhow::bail!("no viewer listening") } else { Ok(rerun::RecordingStream::disabled()) }
    });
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
