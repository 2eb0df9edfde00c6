//! Dataset collection with the baseline controller: what it writes, and that it
//! does not depend on the number of threads.

use std::sync::Arc;

use dldl::data::collect::{collect, collect_episode, task_style, CollectConfig};
use dldl::robot::Robot;

fn g1() -> Arc<Robot> {
    Arc::new(Robot::by_name("g1").unwrap().for_walking())
}

fn small(task: &str) -> CollectConfig {
    let mut cfg = CollectConfig::new(task, 3);
    cfg.seconds = 1.0;
    cfg.seed = 11;
    cfg.switch_probability = 1.0;
    cfg
}

#[test]
fn the_same_seed_gives_the_same_dataset_whatever_the_thread_count() {
    let r = g1();
    // 9 short episodes: batches of 4 x threads split them 4/4/1 on one thread, 8/1 on
    // two, so the order across batch boundaries is compared too.
    let cfg = CollectConfig { episodes: 9, seconds: 0.2, ..small("open") };
    let dir = tempfile::tempdir().unwrap();
    let mut files = Vec::new();
    for threads in [1, 2] {
        let out = dir.path().join(format!("t{threads}.mcap"));
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| collect(&r, &cfg, &out, |_| {})).unwrap();
        files.push(dldl::data::read(&out, false).unwrap());
    }
    let (a, b) = (&files[0], &files[1]);
    assert_eq!(a.episodes, b.episodes);
    assert_eq!((&a.obs, &a.action, &a.reward, &a.next_obs, &a.done), (&b.obs, &b.action, &b.reward, &b.next_obs, &b.done));
    assert_eq!((&a.episode, &a.step, &a.terminated, &a.base_pose, &a.base_velocity), (&b.episode, &b.step, &b.terminated, &b.base_pose, &b.base_velocity));
    assert_eq!(a.stats, b.stats);
    assert_eq!(a.episodes.len(), 9);
    // The file says what physics made it: the G1's own 1 substep at 5 ms.
    assert_eq!(a.layout().physics, Some(dldl::data::Physics { dt: 0.005, solver_iterations: 1 }));
    // Another seed is another dataset.
    let other = collect_episode(&r, &CollectConfig { seed: 12, ..cfg.clone() }, 0).unwrap();
    assert_ne!(other.0.style_values, a.episodes[0].style_values);
}

#[test]
fn collected_transitions_chain_and_carry_the_episode_description() {
    let r = g1();
    for task in ["open", "side", "sneak"] {
        let cfg = small(task);
        let (ep, tr) = collect_episode(&r, &cfg, 1).unwrap();
        assert_eq!((ep.robot.as_str(), ep.task.as_str(), ep.seed), ("g1", task, 12));
        assert_eq!(ep.steps as usize, tr.len());
        assert_eq!(ep.termination, "time_limit", "{task}: 1 s of walking ends by the clock");
        assert_eq!(tr.len(), 50);
        // With a style switch: first style, the switch time, then the second style.
        assert_eq!(ep.style_names.len(), 21);
        assert_eq!(ep.style_names[10], "switch_at_s");
        // The time the second style took over, as a gait step began (the clock near
        // phase 0 or pi), not the time drawn (anywhere in a step).
        let at = ep.style_values[10];
        let k = (at * 50.0).round() as usize;
        let od = tr[k].obs.len();
        assert!((at * 50.0 - k as f64).abs() < 1e-6 && tr[k].obs[od - 2].abs() < 0.2, "{task}: switch at {at} s, clock sin {}", tr[k].obs[od - 2]);
        for (k, t) in tr.iter().enumerate() {
            assert_eq!((t.episode, t.step as usize), (1, k));
            assert_eq!(t.done, k + 1 == tr.len());
            assert!(!t.terminated);
            assert_eq!((t.base_pose.len(), t.base_velocity.len()), (7, 6));
            if k + 1 < tr.len() {
                assert_eq!(t.next_obs, tr[k + 1].obs, "{task} step {k}: s' is the next step's s");
            }
            // The previous action in s' is the executed action.
            let n = r.model.joints.len();
            let prev = &t.next_obs[9 + 2 * n..9 + 3 * n];
            assert_eq!(prev, &t.action[..]);
        }
        // Executed actions stay inside the joint limits.
        for t in &tr {
            let targets = dldl::sim::observation::targets_of_action(&r, &t.action.iter().map(|&a| a as f64).collect::<Vec<_>>());
            for (q, j) in targets.iter().zip(&r.model.joints) {
                assert!(*q >= j.lower - 1e-5 && *q <= j.upper + 1e-5, "{}: {q}", j.name);
            }
        }
    }
}

/// A fall is terminal (the critic does not bootstrap through it), only at the last
/// transition; the clock's end is not (the test above).
#[test]
fn a_fall_ends_the_episode_as_terminated() {
    let r = g1();
    // Noise of 2 action units (0.5 rad on every joint target) fells the robot in a few steps.
    let cfg = CollectConfig { seconds: 4.0, action_noise: 2.0, switch_probability: 0.0, ..small("open") };
    let (ep, tr) = collect_episode(&r, &cfg, 0).unwrap();
    assert_eq!(ep.termination, "fall");
    assert!(tr.len() < 200 && ep.steps as usize == tr.len(), "{} steps", tr.len());
    let last = tr.last().unwrap();
    assert!(last.done && last.terminated);
    assert!(tr[..tr.len() - 1].iter().all(|t| !t.done && !t.terminated));
}

#[test]
fn task_styles_do_what_the_task_needs_and_bad_settings_are_errors() {
    use rand::SeedableRng;
    let r = g1();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let need = (1.0 - 0.86 + 0.03) * r.config.nominal_height;
    let mut sneak_lateral = 0f64;
    for _ in 0..50 {
        let open = task_style(&r, "open", &mut rng).unwrap();
        assert!(open.step_length > 0.0);
        let side = task_style(&r, "side", &mut rng).unwrap();
        assert!(side.lateral_speed > 0.08 && side.step_length == 0.0 && side.turn_rate == 0.0);
        let sneak = task_style(&r, "sneak", &mut rng).unwrap();
        assert!(sneak.body_height >= need && sneak.step_length > 0.0);
        // Within the navigator's 0.12 m/s, which holds the door's line.
        assert!(sneak.lateral_speed.abs() <= 0.103 && sneak.turn_rate == 0.0, "{sneak:?}");
        sneak_lateral = sneak_lateral.max(sneak.lateral_speed.abs());
    }
    assert!(sneak_lateral > 0.05, "the sneak styles drew no lateral speed: {sneak_lateral}");
    assert!(task_style(&r, "dance", &mut rng).is_err());
    for bad in [
        CollectConfig { episodes: 0, ..small("open") },
        CollectConfig { action_noise: f64::NAN, ..small("open") },
        CollectConfig { switch_probability: 2.0, ..small("open") },
        CollectConfig { seconds: -1.0, ..small("open") },
    ] {
        assert!(bad.validate().is_err(), "{bad:?}");
    }
    let e = format!("{:#}", collect_episode(&r, &small("nowhere"), 0).unwrap_err());
    assert!(e.contains("nowhere"), "{e}");
    // An unknown task fails before any file is made.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.mcap");
    assert!(collect(&r, &small("nowhere"), &out, |_| {}).is_err());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

/// Ctrl-C during `collect` (sent twice at once, as GNU `timeout -s INT` does): it
/// starts no more episodes, exits 130 saying how many were written to the `.partial`,
/// and leaves the dataset already at `--out` as it was.
#[cfg(unix)]
#[test]
fn ctrl_c_during_collect_keeps_the_earlier_dataset_and_says_where_the_episodes_are() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("d.mcap");
    // An earlier dataset (--replace writes only over one).
    collect(&g1(), &CollectConfig { episodes: 1, seconds: 0.1, ..small("open") }, &out, |_| {}).unwrap();
    let earlier = std::fs::read(&out).unwrap();
    let partial = dir.path().join("d.mcap.partial");
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_dldl"))
        .args(["collect", "--episodes", "2000", "--seconds", "1", "--jobs", "1", "--replace", "--out"])
        .arg(&out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Once a batch is written (the file past its header).
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while std::fs::metadata(&partial).map_or(0, |m| m.len()) < 20_000 {
        assert!(std::time::Instant::now() < deadline, "no episodes written in 60 s");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    for _ in 0..2 {
        // SAFETY: a signal to our own child, not yet waited for.
        assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    }
    let done = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(130), "{err}");
    assert!(err.contains("of 2000 episodes;") && err.contains("d.mcap.partial holds them"), "{err}");
    assert_eq!(err.matches("holds them").count(), 1, "said once: {err}");
    assert!(std::fs::read(&out).unwrap() == earlier, "the earlier dataset changed");
    // The count said is what the .partial holds, whole.
    let said: usize = err.split("stopped after ").nth(1).and_then(|r| r.split(' ').next()).and_then(|n| n.parse().ok()).unwrap_or_else(|| panic!("no count in: {err}"));
    let kept = dldl::data::store::salvage(&partial, &dir.path().join("kept.mcap")).unwrap();
    assert!((1..2000).contains(&said), "{err}");
    assert_eq!((kept.episodes, kept.partial_episodes, kept.broken_episodes), (said, 0, 0), "{err}");
}

/// An error after some episodes were written (here the scene file gone between two
/// batches) says where they are kept: the .partial, which salvage makes a dataset of
/// (a full disk had left it unnamed, and the next run refused it).
#[test]
fn an_error_after_written_episodes_names_the_partial_that_holds_them() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene.toml");
    std::fs::copy(dldl::sim::scene::default_scene_path(), &scene).unwrap();
    let cfg = CollectConfig { episodes: 8, seconds: 0.1, scene: scene.clone(), ..small("open") };
    let out = dir.path().join("d.mcap");
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let e = pool.install(|| collect(&g1(), &cfg, &out, |_| drop(std::fs::remove_file(&scene)))).unwrap_err();
    let e = format!("{e:#}");
    assert!(e.contains("stopped after 4 of 8 episodes") && e.contains("d.mcap.partial holds them"), "{e}");
    let kept = dir.path().join("kept.mcap");
    assert_eq!(dldl::data::store::salvage(&dir.path().join("d.mcap.partial"), &kept).unwrap().episodes, 4);
}
