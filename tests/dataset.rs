//! MCAP datasets: exact round trip, truncation, corruption, layout checks.

use dldl::data::{read, DatasetWriter, Episode, Layout, Transition};

fn layout() -> Layout {
    Layout {
        robot: "g1".into(),
        task: "open".into(),
        control_hz: 50.0,
        obs_names: (0..5).map(|i| format!("o{i}")).collect(),
        action_names: (0..3).map(|i| format!("a{i}")).collect(),
        physics: Some(dldl::data::Physics { dt: 0.005, solver_iterations: 1 }),
    }
}

/// Deterministic pseudo-random values.
fn value(k: u64) -> f32 {
    let x = k.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    ((x >> 40) as f32 / (1u64 << 24) as f32) - 0.5
}

fn episode(e: u32, steps: u32) -> (Episode, Vec<Transition>) {
    let ep = Episode {
        episode: e,
        robot: "g1".into(),
        task: "open".into(),
        seed: 1000 + e as u64,
        steps,
        termination: if e.is_multiple_of(2) { "time_limit".into() } else { "fall".into() },
        style_names: vec!["step_length".into()],
        style_values: vec![0.1 * e as f64],
    };
    let ts = (0..steps)
        .map(|s| {
            let k = (e as u64) << 32 | s as u64;
            Transition {
                episode: e,
                step: s,
                obs: (0..5).map(|i| value(k * 31 + i)).collect(),
                action: (0..3).map(|i| value(k * 37 + i)).collect(),
                reward: value(k * 41),
                next_obs: (0..5).map(|i| value(k * 43 + i)).collect(),
                done: s + 1 == steps,
                terminated: s + 1 == steps && e % 2 == 1,
                base_pose: vec![value(k), 0.0, 0.7, 0.0, 0.0, 0.0, 1.0],
                base_velocity: vec![value(k + 1); 6],
            }
        })
        .collect();
    (ep, ts)
}

fn write(path: &std::path::Path, episodes: u32, steps: u32, chunk: u64) -> Vec<(Episode, Vec<Transition>)> {
    let mut w = DatasetWriter::with_chunk_size(path, layout(), chunk).unwrap();
    let all: Vec<_> = (0..episodes).map(|e| episode(e, steps)).collect();
    for (ep, ts) in &all {
        w.write_episode(ep, ts).unwrap();
    }
    w.finish().unwrap();
    all
}

/// Row `i` of `d` is transition `t`, every field (5 observations, 3 actions).
fn assert_row(d: &dldl::data::Dataset, i: usize, t: &Transition) {
    assert_eq!(&d.obs[i * 5..i * 5 + 5], &t.obs[..]);
    assert_eq!(&d.next_obs[i * 5..i * 5 + 5], &t.next_obs[..]);
    assert_eq!(&d.action[i * 3..i * 3 + 3], &t.action[..]);
    assert_eq!((d.reward[i], d.done[i], d.terminated[i], d.episode[i], d.step[i]), (t.reward, t.done, t.terminated, t.episode, t.step));
    assert_eq!(&d.base_pose[i * 7..i * 7 + 7], &t.base_pose[..]);
    assert_eq!(&d.base_velocity[i * 6..i * 6 + 6], &t.base_velocity[..]);
}

/// Every row of a salvaged read is a transition as written, each at most once: what
/// salvage keeps is whole, not shifted or made up.
fn assert_rows_as_written(d: &dldl::data::Dataset, all: &[(Episode, Vec<Transition>)]) {
    let mut seen = std::collections::BTreeSet::new();
    for i in 0..d.len() {
        let (e, s) = (d.episode[i], d.step[i]);
        assert!(seen.insert((e, s)), "row {i}: episode {e} step {s} twice");
        assert_row(d, i, &all[e as usize].1[s as usize]);
    }
}

#[test]
fn a_dataset_reads_back_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.mcap");
    let all = write(&path, 4, 120, 1 << 20);
    assert!(!dir.path().join("d.mcap.partial").exists());
    let d = read(&path, false).unwrap();
    assert_eq!(d.layout(), &layout());
    assert!(d.lost.is_none());
    assert_eq!(d.episodes, all.iter().map(|(e, _)| e.clone()).collect::<Vec<_>>());
    let ts: Vec<&Transition> = all.iter().flat_map(|(_, t)| t).collect();
    assert_eq!(d.len(), ts.len());
    for (i, t) in ts.iter().enumerate() {
        assert_row(&d, i, t);
    }
    // Normalisation statistics from the writer match the data.
    // Every component's mean and sample std (n - 1), computed here in two passes; a
    // constant component's std is 1 (normalising leaves it at 0).
    let stats = d.stats.unwrap();
    let n = ts.len() as f64;
    let moments = |x: &dyn Fn(&Transition) -> &[f32], k: usize| {
        let mean = ts.iter().map(|t| x(t)[k] as f64).sum::<f64>() / n;
        let var = ts.iter().map(|t| (x(t)[k] as f64 - mean).powi(2)).sum::<f64>() / (n - 1.0);
        (mean, if var.sqrt() > 1e-6 { var.sqrt() } else { 1.0 })
    };
    for k in 0..5 {
        let (mean, std) = moments(&|t| &t.obs, k);
        assert!((stats.obs_mean[k] - mean).abs() < 1e-9 && (stats.obs_std[k] - std).abs() < 1e-9, "obs {k}: {stats:?}");
    }
    for k in 0..3 {
        let (mean, std) = moments(&|t| &t.action, k);
        assert!((stats.action_mean[k] - mean).abs() < 1e-9 && (stats.action_std[k] - std).abs() < 1e-9, "action {k}: {stats:?}");
    }
}

#[test]
fn a_truncated_file_is_an_error_and_salvage_keeps_the_complete_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.mcap");
    let all = write(&path, 6, 200, 16 << 10);
    let total: usize = all.iter().map(|(_, t)| t.len()).sum();
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let e = format!("{:#}", read(&cut, false).unwrap_err());
    assert!(e.contains("cut.mcap") && e.contains("truncated"), "{e}");
    let d = read(&cut, true).unwrap();
    assert!(!d.is_empty() && d.len() < total, "{} of {total}", d.len());
    assert_rows_as_written(&d, &all);
    assert!(d.lost.as_deref().unwrap().contains("lost"), "{:?}", d.lost);
    assert!(d.stats.is_none(), "the statistics record sits at the end");
}

/// `dataset salvage` makes a dataset of a cut file's whole episodes, each as it was
/// written, leaving out the one the cut went through.
#[test]
fn salvage_writes_the_whole_episodes_of_a_cut_file_into_a_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.mcap");
    let all = write(&path, 6, 200, 16 << 10);
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let out = dir.path().join("kept.mcap");
    let s = dldl::data::store::salvage(&cut, &out).unwrap();
    let d = read(&out, false).unwrap();
    assert!(s.episodes >= 1 && s.episodes < 6 && s.lost.is_some(), "kept {} episodes", s.episodes);
    assert_eq!((d.episodes.len(), d.len()), (s.episodes, s.transitions));
    for ep in &d.episodes {
        let (want_ep, want) = &all[ep.episode as usize];
        assert_eq!(ep, want_ep);
        let rows: Vec<usize> = (0..d.len()).filter(|&i| d.episode[i] == ep.episode).collect();
        assert_eq!(rows.len(), want.len());
        for (&i, t) in rows.iter().zip(want) {
            assert_row(&d, i, t);
        }
    }
    // An interrupted collect's NAME.mcap.partial salvaged to NAME.mcap: the writer's own
    // .partial is the input, refused before anything is touched; and an existing
    // dataset is not written over.
    let partial = dir.path().join("x.mcap.partial");
    std::fs::copy(&cut, &partial).unwrap();
    let e = format!("{:#}", dldl::data::store::salvage(&partial, &dir.path().join("x.mcap")).err().expect("refused"));
    assert!(e.contains("the input") && std::fs::read(&partial).unwrap() == std::fs::read(&cut).unwrap(), "{e}");
    let e = format!("{:#}", dldl::data::store::salvage(&cut, &out).err().expect("refused"));
    assert!(e.contains("exists"), "{e}");
    // Its own input is refused, and a file with no whole episode writes nothing.
    let e = format!("{:#}", dldl::data::store::salvage(&cut, &cut).err().expect("its own input refused"));
    assert!(e.contains("is the input"), "{e}");
    let tiny = dir.path().join("tiny.mcap");
    std::fs::write(&tiny, &bytes[..bytes.len() / 20]).unwrap();
    let none = dir.path().join("none.mcap");
    let e = dldl::data::store::salvage(&tiny, &none).err().map(|e| format!("{e:#}")).unwrap_or_default();
    assert!(e.contains("no whole episode to keep"), "{e}");
    assert!(!none.exists() && !dir.path().join("none.mcap.partial").exists(), "{e}");
}

#[test]
fn a_corrupt_chunk_is_an_error_and_salvage_skips_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("c.mcap");
    let all = write(&path, 6, 200, 16 << 10);
    let total: usize = all.iter().map(|(_, t)| t.len()).sum();
    let mut bytes = std::fs::read(&path).unwrap();
    let mid = bytes.len() / 2;
    for b in &mut bytes[mid..mid + 8] {
        *b ^= 0x5a;
    }
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let e = format!("{:#}", read(&bad, false).unwrap_err());
    assert!(e.contains("bad.mcap") && (e.contains("corrupt") || e.contains("truncated")), "{e}");
    let d = read(&bad, true).unwrap();
    assert!(!d.is_empty() && d.len() < total, "{} of {total}", d.len());
    assert_rows_as_written(&d, &all);
    assert!(d.lost.is_some());
}

#[test]
fn layouts_that_do_not_match_are_clear_errors() {
    let mut other = layout();
    other.action_names[1] = "a_other".into();
    let e = layout().check_matches(&other, "checkpoint x").unwrap_err().to_string();
    assert!(e.contains("action layout differs") && e.contains("#1"), "{e}");
    other = layout();
    other.robot = "h1_2".into();
    assert!(layout().check_matches(&other, "x").unwrap_err().to_string().contains("h1_2"));
    // A transition of the wrong size is refused at write time.
    let dir = tempfile::tempdir().unwrap();
    let mut w = DatasetWriter::create(&dir.path().join("w.mcap"), layout()).unwrap();
    let (ep, mut ts) = episode(0, 3);
    ts[1].obs.pop();
    assert!(w.write_episode(&ep, &ts).is_err());
    ts[1].obs.push(f32::NAN);
    assert!(w.write_episode(&ep, &ts).unwrap_err().to_string().contains("non-finite"));
    // Finite but past what training takes (what the networks read; the base's are eval's).
    *ts[1].obs.last_mut().unwrap() = 0.0;
    ts[1].obs[2] = 3e38;
    let e = w.write_episode(&ep, &ts).unwrap_err().to_string();
    assert!(e.contains("transition 0/1 has obs[2] = 3e38, past 1e6"), "{e}");
    ts[1].obs[2] = 0.0;
    ts[1].base_pose[0] = 3e38;
    w.write_episode(&ep, &ts).unwrap();
}

#[test]
fn a_file_that_is_not_a_dataset_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("junk.mcap");
    std::fs::write(&p, b"not an mcap file at all").unwrap();
    let e = format!("{:#}", read(&p, false).unwrap_err());
    assert!(e.contains("junk.mcap"), "{e}");
    assert!(read(&p, true).is_err());
}

#[test]
fn dataset_info_reports_the_contents_and_refuses_a_truncated_file_without_salvage() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("i.mcap");
    write(&path, 4, 50, 16 << 10);
    let bin = env!("CARGO_BIN_EXE_dldl");
    let out = std::process::Command::new(bin).args(["dataset", "info"]).arg(&path).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("4 episodes, 200 transitions"), "{text}");
    assert!(text.contains("survival 50.0 %"), "{text}");
    assert!(text.contains("style step_length"), "{text}");
    // The episode mean velocity is eval's descriptor: the step that ended a fall is left out.
    let fell = dir.path().join("fell.mcap");
    let mut w = DatasetWriter::create(&fell, layout()).unwrap();
    for e in [0, 1] {
        let (ep, mut ts) = episode(e, 4);
        for t in &mut ts {
            t.base_velocity = vec![0.1; 6];
        }
        if e == 1 {
            assert!(ts[3].terminated);
            ts[3].base_velocity[0] = 100.0;
        }
        w.write_episode(&ep, &ts).unwrap();
    }
    w.finish().unwrap();
    let out = std::process::Command::new(bin).args(["dataset", "info"]).arg(&fell).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("episode mean vx (m/s)   min +0.100  mean +0.100  max +0.100"), "{text}");
    // A value that is not finite (no writer of ours makes one) is said before the
    // figures it spoils: what train reads, then eval's descriptor.
    let layout_json = serde_json::to_string(&layout()).unwrap();
    for (field, says) in [
        ("reward", "the dataset's reward is NaN at transition 2 (episode 0, step 2); `dldl train` refuses this dataset"),
        ("base_velocity", "the dataset's base velocity component 1 is NaN at transition 2 (episode 0, step 2); train does not read it"),
        ("base_pose", "the dataset's base pose component 1 is NaN at transition 2 (episode 0, step 2); train does not read it"),
    ] {
        let (_, mut ts) = episode(0, 4);
        match field {
            "reward" => ts[2].reward = f32::NAN,
            "base_pose" => ts[2].base_pose[1] = f32::NAN,
            _ => ts[2].base_velocity[1] = f32::NAN,
        }
        let nan = dir.path().join("nan.mcap");
        write_raw(&nan, &layout_json, &ts);
        let out = std::process::Command::new(bin).args(["dataset", "info"]).arg(&nan).output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success() && text.contains(&format!("BAD VALUE: {says}")), "{field}: {text}{}", String::from_utf8_lossy(&out.stderr));
    }
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let out = std::process::Command::new(bin).args(["dataset", "info"]).arg(&path).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let out = std::process::Command::new(bin).args(["dataset", "info", "--salvage"]).arg(&path).output().unwrap();
    assert!(String::from_utf8_lossy(&out.stdout).contains("SALVAGED"));
}

#[test]
fn a_ros2_bag_converts_into_our_layout_with_its_values_resampled() {
    use dldl::data::ros2::{import, Ros2Topics};
    // tests/fixtures/make_ros2_bag.py wrote the bag with mcap-ros2-support (an encoder
    // that is not ours): joints in reverse order at 200 Hz, q_i = 0.1 sin(t + i),
    // commands q_i + 0.05 at 50 Hz, IMU rolled 0.1 rad, odometry 0.3 m/s forward.
    let bag = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/g1_ros2_bag.mcap");
    let robot = dldl::robot::Robot::by_name("g1").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("real.mcap");
    let topics = Ros2Topics { command: Some("/joint_commands".into()), odometry: Some("/odom".into()), ..Ros2Topics::default() };
    let rep = import(&bag, &robot, &topics, 50.0, "real", &out).unwrap();
    assert_eq!(rep.transitions, 99);
    let d = read(&out, false).unwrap();
    let l = d.layout();
    assert_eq!((l.robot.as_str(), l.task.as_str(), d.len()), ("g1", "real", 99));
    assert_eq!(l.physics, None, "a bag is not our simulation");
    let (od, ad) = (l.obs_names.len(), l.action_names.len());
    let n = robot.model.joints.len();
    for k in [0usize, 10, 98] {
        let t = k as f64 * 0.02;
        let s = &d.obs[k * od..(k + 1) * od];
        // Projected gravity of a 0.1 rad roll, the IMU's yaw rate, odometry's forward speed.
        let g = [0.0, -(0.1f64).sin(), -(0.1f64).cos()];
        for a in 0..3 {
            assert!((s[a] as f64 - g[a]).abs() < 1e-5, "gravity {a}: {}", s[a]);
        }
        assert!((s[5] - 0.2).abs() < 1e-6 && (s[6] - 0.3).abs() < 1e-6);
        for j in 0..n {
            let q = 0.1 * (t + j as f64).sin();
            assert!((s[9 + j] as f64 - (q - robot.table.q_default[j])).abs() < 1e-5, "q_rel {j} at step {k}");
            let a = (q + 0.05 - robot.table.q_default[j]) / 0.25;
            assert!((d.action[k * ad + j] as f64 - a).abs() < 1e-4, "action {j} at step {k}");
        }
        assert_eq!(&s[od - 2..], &[0.0, 1.0]);
    }
    assert!(d.done[98] && !d.done[97]);
    // Reward of the state each step led to: alive 1 + capped progress 1 (0.3 m/s > the
    // cap) - 0.001 x power, with efforts 1 N·m and qd_i = 0.1 cos(t + i).
    for k in [0usize, 50] {
        let t = (k + 1) as f64 * 0.02;
        let power: f64 = (0..n).map(|j| (0.1 * (t + j as f64).cos()).abs()).sum();
        assert!((d.reward[k] as f64 - (2.0 - 1e-3 * power)).abs() < 1e-5, "reward {k}: {}", d.reward[k]);
    }
    // A missing topic or a robot whose joints the log lacks is an error naming it.
    let e = format!("{:#}", import(&bag, &robot, &Ros2Topics { imu: "/nope".into(), ..Ros2Topics::default() }, 50.0, "real", &out).unwrap_err());
    assert!(e.contains("no messages on /nope (the file's topics: /imu, /joint_commands, /joint_states, /odom)"), "{e}");
    let h1 = dldl::robot::Robot::by_name("h1_2").unwrap();
    let e = format!("{:#}", import(&bag, &h1, &Ros2Topics::default(), 50.0, "real", &out).unwrap_err());
    assert!(e.contains("has no joint") && e.contains("h1_2"), "{e}");
    // Without the command topic the action is the next measured position (and it says so).
    let rep = import(&bag, &robot, &Ros2Topics::default(), 50.0, "real", &out).unwrap();
    assert!(rep.warnings.iter().any(|w| w.contains("next sample")));
    let d = read(&out, false).unwrap();
    for j in [0usize, 7] {
        let q_next = 0.1 * (11.0 * 0.02 + j as f64).sin();
        assert!((d.action[10 * ad + j] as f64 - (q_next - robot.table.q_default[j]) / 0.25).abs() < 1e-4);
    }
    assert!(import(&bag, &robot, &Ros2Topics::default(), 0.0, "real", &out).is_err());

    // Commands published 0.8-1.2 ms after their state (jitter), the first state message
    // gone (so the states begin after the commands): each action is still its own
    // state's command. On a grid phased by the topic that began last it was the state
    // before's (5 ms); on ticks exactly on the commands, jitter moved it to the command
    // before.
    let p = dir.path().join("lagged.mcap");
    let bytes = std::fs::read(&bag).unwrap();
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
    let (mut first, mut commands_seen) = (None, 0u64);
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let mut m = m.unwrap();
        let t0 = *first.get_or_insert(m.log_time);
        if m.log_time == t0 && m.channel.topic != "/joint_commands" {
            continue;
        }
        if m.channel.topic == "/joint_commands" {
            commands_seen += 1;
            m.log_time += if commands_seen % 2 == 0 { 1_200_000 } else { 800_000 };
            m.publish_time = m.log_time;
        }
        w.write(&m).unwrap();
    }
    w.finish().unwrap();
    let rep = import(&p, &robot, &topics, 50.0, "real", &out).unwrap();
    let d = read(&out, false).unwrap();
    assert!(rep.transitions >= 95, "{} transitions", rep.transitions);
    for k in [0usize, 10, 50] {
        // The grid starts on the first command after the states begin, at 0.02 s.
        let t = (k + 1) as f64 * 0.02;
        let s = &d.obs[k * od..(k + 1) * od];
        for j in [0usize, 9, 22] {
            let q = 0.1 * (t + j as f64).sin();
            assert!((s[9 + j] as f64 - (q - robot.table.q_default[j])).abs() < 1e-5, "q_rel {j} at step {k}");
            let a = (q + 0.05 - robot.table.q_default[j]) / 0.25;
            assert!((d.action[k * ad + j] as f64 - a).abs() < 1e-4, "action {j} at step {k}: {} against {a}", d.action[k * ad + j]);
        }
    }

    // Commands at 25 Hz on the 50 Hz grid: each is held over two ticks while the
    // observations go on (sampled at the command's time, every other transition had
    // its state twice).
    let p = dir.path().join("slow-commands.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
    let (mut first, mut commands_seen) = (None, 0u64);
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        first.get_or_insert(m.log_time);
        if m.channel.topic == "/joint_commands" {
            commands_seen += 1;
            if commands_seen % 2 == 0 {
                continue;
            }
        }
        w.write(&m).unwrap();
    }
    w.finish().unwrap();
    import(&p, &robot, &topics, 50.0, "real", &out).unwrap();
    let d = read(&out, false).unwrap();
    for k in [0usize, 1, 2, 3, 41] {
        let t = k as f64 * 0.02;
        let s = &d.obs[k * od..(k + 1) * od];
        let q = 0.1 * t.sin();
        assert!((s[9] as f64 - (q - robot.table.q_default[0])).abs() < 1e-5, "q_rel 0 at step {k}: the state of its own tick");
        // The command in force: the one at the tick, or held from the tick before.
        let tc = (k / 2 * 2) as f64 * 0.02;
        let a = (0.1 * tc.sin() + 0.05 - robot.table.q_default[0]) / 0.25;
        assert!((d.action[k * ad] as f64 - a).abs() < 1e-4, "action 0 at step {k}: {} against {a}", d.action[k * ad]);
    }

    // A JointState topic with no velocities or efforts (the command topic read as the
    // joints), one message dropped (at 0.5 s): qd is the positions' change over the
    // samples' time apart, held while no new sample comes, and both are said.
    let p = dir.path().join("dropped.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
    let mut first = None;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let t0 = *first.get_or_insert(m.log_time);
        if !(m.channel.topic == "/joint_commands" && m.log_time - t0 == 500_000_000) {
            w.write(&m).unwrap();
        }
    }
    w.finish().unwrap();
    let rep = import(&p, &robot, &Ros2Topics { joints: "/joint_commands".into(), ..Ros2Topics::default() }, 50.0, "real", &out).unwrap();
    assert!(rep.warnings.iter().any(|w| w.contains("/joint_commands carries no joint velocities")), "{:?}", rep.warnings);
    assert!(rep.warnings.iter().any(|w| w.contains("/joint_commands carries no joint efforts")), "{:?}", rep.warnings);
    let d = read(&out, false).unwrap();
    let qd0 = 9 + n;
    for k in [1usize, 40] {
        for j in [0usize, 12] {
            let (t, before) = (k as f64 * 0.02, (k - 1) as f64 * 0.02);
            let want = 0.1 * ((t + j as f64).sin() - (before + j as f64).sin()) / 0.02;
            let s = &d.obs[k * od..(k + 1) * od];
            assert!((s[qd0 + j] as f64 - want).abs() < 1e-4, "qd {j} at step {k}: {} against {want}", s[qd0 + j]);
        }
    }
    assert_eq!(d.obs[qd0], 0.0, "no velocity before a first difference");
    // Tick 25 (0.5 s) holds the 0.48 s sample: its velocity is the one before; tick 26
    // differences 0.52 s against 0.48 s, over 0.04 s.
    let qd_at = |k: usize| d.obs[k * od + qd0] as f64;
    assert_eq!(qd_at(25), qd_at(24), "held with its sample");
    let want = 0.1 * ((0.52f64).sin() - (0.48f64).sin()) / 0.04;
    assert!((qd_at(26) - want).abs() < 1e-4, "qd across the gap: {} against {want}", qd_at(26));
}

#[test]
fn the_physics_a_dataset_was_made_with_round_trips_and_a_different_one_is_named() {
    use dldl::data::Physics;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.mcap");
    write(&path, 1, 3, 2);
    let recorded = dldl::data::read(&path, false).unwrap().layout().physics;
    assert_eq!(recorded, Some(Physics { dt: 0.005, solver_iterations: 1 }));
    let same = Physics { dt: 0.005, solver_iterations: 1 };
    assert_eq!(same.differs_from(recorded), None);
    let two = Physics { solver_iterations: 2, ..same };
    let d = two.differs_from(recorded).expect("1 against 2 substeps");
    assert!(d.contains("dt 5 ms, 1 solver substep,") && d.contains("dt 5 ms, 2 solver substeps"), "{d}");
    // Files that did not say (imported, or written before the field) are not compared.
    assert_eq!(two.differs_from(None), None);
    let old = r#"{"robot":"g1","task":"open","control_hz":50.0,"obs_names":["o"],"action_names":["a"]}"#;
    assert_eq!(serde_json::from_str::<Layout>(old).unwrap().physics, None);
}

#[test]
fn a_record_length_past_the_end_of_the_file_is_an_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("l.mcap");
    write(&path, 2, 20, 16 << 10);
    let good = std::fs::read(&path).unwrap();
    // The first record's length follows the 8 magic bytes and its opcode. mcap 0.25's
    // own reader panicked on u64::MAX and asked for 32 TB on 2^45.
    for len in [u64::MAX, 1 << 45, good.len() as u64] {
        let mut bytes = good.clone();
        bytes[9..17].copy_from_slice(&len.to_le_bytes());
        let bad = dir.path().join("badlen.mcap");
        std::fs::write(&bad, &bytes).unwrap();
        for salvage in [false, true] {
            let e = format!("{:#}", read(&bad, salvage).unwrap_err());
            assert!(e.contains("badlen.mcap") && e.contains("truncated or corrupt"), "{len}: {e}");
            // Said in words, not as mcap's "length exceeds limit".
            if len > good.len() as u64 {
                assert!(e.contains(&format!("says it holds {len} bytes, more than the whole file's {}", good.len())), "{len}: {e}");
            }
        }
    }
    // Cut anywhere: `dataset salvage` is offered only where it keeps an episode.
    let (mut offered, mut not) = (0, 0);
    for cut in (16..good.len()).step_by(97) {
        let bad = dir.path().join("cut.mcap");
        std::fs::write(&bad, &good[..cut]).unwrap();
        let e = format!("{:#}", read(&bad, false).unwrap_err());
        if e.contains("dldl dataset salvage") {
            assert!(!read(&bad, true).unwrap().episodes.is_empty(), "cut at {cut}: {e}");
            offered += 1;
        } else {
            assert!(e.contains("nothing to salvage") || e.contains("before its layout record"), "cut at {cut}: {e}");
            assert!(read(&bad, true).map_or(true, |d| d.episodes.is_empty()), "cut at {cut}: salvage would keep an episode: {e}");
            not += 1;
        }
    }
    assert!(offered > 0 && not > 0, "{offered} cuts offered salvage, {not} not");
    // Not an MCAP file at all: said so.
    let json = dir.path().join("l.json");
    std::fs::write(&json, "{\"checkpoint\": 1}").unwrap();
    let e = format!("{:#}", read(&json, false).unwrap_err());
    assert!(e.contains("l.json is not an MCAP file"), "{e}");
    // Shorter than the magic: another file's bytes, or the magic cut short.
    std::fs::write(&json, "{}").unwrap();
    assert!(format!("{:#}", read(&json, false).unwrap_err()).contains("l.json is not an MCAP file"));
    std::fs::write(&json, &good[..5]).unwrap();
    let e = format!("{:#}", read(&json, false).unwrap_err());
    assert!(e.contains("truncated or corrupt") && e.contains("ends after 5 bytes, inside MCAP's 8-byte magic"), "{e}");
    // The magic, then nothing but 0xff.
    let junk = dir.path().join("ff.mcap");
    std::fs::write(&junk, [&good[..8], &[0xff; 64][..]].concat()).unwrap();
    assert!(format!("{:#}", read(&junk, false).unwrap_err()).contains("ff.mcap"));
}

/// A dataset written by hand (not by `DatasetWriter`, which refuses these): `layout`
/// as its layout record, then `transitions` as episode 0 (its record first).
fn write_raw(path: &std::path::Path, layout: &str, transitions: &[Transition]) {
    write_raw_then(path, layout, transitions, None)
}

/// As [`write_raw`], with another layout record after the transitions.
fn write_raw_then(path: &std::path::Path, layout: &str, transitions: &[Transition], then: Option<&str>) {
    use prost::Message;
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(path).unwrap())).unwrap();
    let meta = [("format".to_string(), dldl::data::store::FORMAT.to_string()), ("layout".to_string(), layout.to_string())].into();
    w.write_metadata(&mcap::records::Metadata { name: "dldl.layout".into(), metadata: meta }).unwrap();
    let schema = w.add_schema("dldl.Transition", "protobuf", &[]).unwrap();
    let channel = w.add_channel(schema, dldl::data::store::TRANSITION_TOPIC, "protobuf", &Default::default()).unwrap();
    let episode_schema = w.add_schema("dldl.Episode", "protobuf", &[]).unwrap();
    let episode_channel = w.add_channel(episode_schema, dldl::data::store::EPISODE_TOPIC, "protobuf", &Default::default()).unwrap();
    let record = Episode { steps: transitions.len() as u32, ..episode(0, 0).0 };
    let header = mcap::records::MessageHeader { channel_id: episode_channel, sequence: 0, log_time: 0, publish_time: 0 };
    w.write_to_known_channel(&header, &record.encode_to_vec()).unwrap();
    for (k, t) in transitions.iter().enumerate() {
        let header = mcap::records::MessageHeader { channel_id: channel, sequence: k as u32 + 1, log_time: k as u64, publish_time: k as u64 };
        w.write_to_known_channel(&header, &t.encode_to_vec()).unwrap();
    }
    if let Some(second) = then {
        let meta = [("format".to_string(), dldl::data::store::FORMAT.to_string()), ("layout".to_string(), second.to_string())].into();
        w.write_metadata(&mcap::records::Metadata { name: "dldl.layout".into(), metadata: meta }).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn a_layout_or_a_row_that_does_not_fit_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("raw.mcap");
    let layout_json = serde_json::to_string(&layout()).unwrap();
    let (_, ts) = episode(0, 4);
    write_raw(&p, &layout_json, &ts);
    assert_eq!(read(&p, false).unwrap().len(), 4, "the hand-written file itself reads");
    // A task name that the writer now refuses still reads (files written before the
    // check), and the writer refuses it.
    let old_task = Layout { task: "re/l".into(), ..layout() };
    write_raw(&p, &serde_json::to_string(&old_task).unwrap(), &ts);
    assert_eq!(read(&p, false).unwrap().layout().task, "re/l");
    let e = format!("{:#}", dldl::data::store::DatasetWriter::create(&dir.path().join("new.mcap"), old_task).err().expect("refused"));
    assert!(e.contains("new.mcap") && e.contains("task name \"re/l\" is not a word"), "{e}");
    // Salvage copies such a file as it was written, its task name with it (it failed).
    let kept = dir.path().join("kept.mcap");
    assert_eq!(dldl::data::store::salvage(&p, &kept).unwrap().episodes, 1);
    assert_eq!((read(&kept, false).unwrap().layout().task.as_str(), read(&kept, false).unwrap().len()), ("re/l", 4));
    // No names: training divided by zero on this.
    let empty = serde_json::to_string(&Layout { obs_names: vec![], action_names: vec![], ..layout() }).unwrap();
    write_raw(&p, &empty, &[]);
    let e = format!("{:#}", read(&p, false).unwrap_err());
    assert!(e.contains("raw.mcap") && e.contains("0 observation and 0 action"), "{e}");
    let no_rate = serde_json::to_string(&Layout { control_hz: 0.0, ..layout() }).unwrap();
    write_raw(&p, &no_rate, &[]);
    assert!(format!("{:#}", read(&p, false).unwrap_err()).contains("control rate 0 Hz"));
    // A layout no run makes: a name twice, a rate or physics past any use.
    let twice = Layout { obs_names: vec!["o0".into(), "o1".into(), "o0".into(), "o3".into(), "o4".into()], ..layout() };
    let fast = Layout { control_hz: 1e9, ..layout() };
    let bad_dt = Layout { physics: Some(dldl::data::Physics { dt: -1.0, solver_iterations: 1 }), ..layout() };
    let no_substeps = Layout { physics: Some(dldl::data::Physics { dt: 0.005, solver_iterations: 0 }), ..layout() };
    for (bad, says) in [(twice, "observation component 'o0' twice (#2)"), (fast, "1000000000 Hz is past 10000 Hz"), (bad_dt, "dt -1 s is outside"), (no_substeps, "0 solver substeps")] {
        write_raw(&p, &serde_json::to_string(&bad).unwrap(), &[]);
        let e = format!("{:#}", read(&p, false).unwrap_err());
        assert!(e.contains("raw.mcap") && e.contains(says), "{e}");
    }
    // An ending before the last step, the episode going on (the critic's mask cut it).
    for (field, says) in [("terminated", "transition 1 (episode 0, step 1) ends its episode (terminated), but step 2 follows"), ("done", "(episode 0, step 2) ends its episode (done)")] {
        let mut early = ts.clone();
        match field {
            "terminated" => early[1].terminated = true,
            _ => early[2].done = true,
        }
        write_raw(&p, &layout_json, &early);
        let e = format!("{:#}", read(&p, false).unwrap_err());
        assert!(e.contains("raw.mcap") && e.contains(says), "{e}");
    }
    // One row a value short, one a value long: the rest must not shift.
    let mut odd = ts.clone();
    odd[1].obs.pop();
    odd[2].obs.push(0.5);
    write_raw(&p, &layout_json, &odd);
    let e = format!("{:#}", read(&p, false).unwrap_err());
    assert!(e.contains("raw.mcap") && e.contains("transition 0/1: sizes 4/5/3/7/6"), "{e}");
    let mut short_pose = ts.clone();
    short_pose[3].base_pose.truncate(3);
    write_raw(&p, &layout_json, &short_pose);
    assert!(format!("{:#}", read(&p, false).unwrap_err()).contains("transition 0/3"));
    // A second layout after the rows would have given the arrays another meaning.
    let wider = serde_json::to_string(&Layout { obs_names: (0..6).map(|i| format!("o{i}")).collect(), ..layout() }).unwrap();
    write_raw_then(&p, &layout_json, &ts, Some(&wider));
    let e = format!("{:#}", read(&p, false).unwrap_err());
    assert!(e.contains("raw.mcap") && e.contains("a second layout record"), "{e}");
}

#[test]
fn a_truncated_file_says_so_even_before_its_layout() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.mcap");
    write(&path, 1, 10, 16 << 10);
    let bytes = std::fs::read(&path).unwrap();
    for (name, keep) in [("empty.mcap", 0), ("head.mcap", 20)] {
        let cut = dir.path().join(name);
        std::fs::write(&cut, &bytes[..keep]).unwrap();
        let e = format!("{:#}", read(&cut, false).unwrap_err());
        assert!(e.contains(name) && e.contains("truncated"), "{e}");
    }
}

/// The ROS 2 fixture bag (tests/fixtures/make_ros2_bag.py): its path, its bytes, and
/// the G1 it was recorded for.
fn ros2_fixture() -> (std::path::PathBuf, Vec<u8>, dldl::robot::Robot) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/g1_ros2_bag.mcap");
    let bytes = std::fs::read(&path).unwrap();
    (path, bytes, dldl::robot::Robot::by_name("g1").unwrap())
}

#[test]
fn a_ros2_bag_with_a_long_gap_is_refused_and_a_short_one_is_reported() {
    use dldl::data::ros2::{import, Ros2Topics};
    let (path, bytes, robot) = ros2_fixture();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("real.mcap");
    // The fixture's messages again, less `topic`'s between `from` and `to` (s).
    let cut = |topic: &str, from: f64, to: f64| {
        let p = dir.path().join(format!("cut{from}-{to}.mcap"));
        let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
        let mut first = None;
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let t = (m.log_time - *first.get_or_insert(m.log_time)) as f64 * 1e-9;
            if !(m.channel.topic == topic && t > from && t < to) {
                w.write(&m).unwrap();
            }
        }
        w.finish().unwrap();
        p
    };
    let with_gap = |gap: f64| cut("/imu", 0.3, 0.3 + gap);
    let e = format!("{:#}", import(&with_gap(1.5), &robot, &Ros2Topics::default(), 50.0, "real", &out).unwrap_err());
    assert!(e.contains("/imu has no message for 1.5") && e.contains("split the bag"), "{e}");
    assert!(!out.exists());
    // A command topic that stops early ends the import there: its last command is not
    // held over the rest of the log.
    let topics = Ros2Topics { command: Some("/joint_commands".into()), ..Ros2Topics::default() };
    let rep = import(&cut("/joint_commands", 0.5, 9.0), &robot, &topics, 50.0, "real", &out).unwrap();
    assert!((20..=25).contains(&rep.transitions), "{} transitions", rep.transitions);
    let rep = import(&with_gap(0.3), &robot, &Ros2Topics::default(), 50.0, "real", &out).unwrap();
    assert!(rep.warnings.iter().any(|w| w.contains("/imu: the longest gap, 30")), "{:?}", rep.warnings);
    // A topic whose time jumps back (two logs in one file) is refused, not interleaved;
    // one message 20 ms out of order is sorted in. (The /imu message 1 s in, moved
    // back and marked with an angular velocity the fixture's IMU never has (its others
    // are all alike); `in_order`: the same messages written in time order.)
    let shifted = |name: &str, by_ns: u64, all: bool, in_order: bool| {
        let p = dir.path().join(name);
        let (mut first, mut done, mut msgs) = (None, false, vec![]);
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let mut m = m.unwrap();
            let t0 = *first.get_or_insert(m.log_time);
            if m.channel.topic == "/imu" && m.log_time - t0 >= 1_000_000_000 && !done {
                m.log_time -= by_ns;
                m.publish_time = m.log_time;
                let mut data = m.data.to_vec();
                let at = data.len() - 24 * 8;
                data[at..at + 8].copy_from_slice(&0.7f64.to_le_bytes());
                m.data = data.into();
                done = !all;
            }
            msgs.push(m);
        }
        if in_order {
            msgs.sort_by_key(|m| m.log_time);
        }
        let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
        for m in &msgs {
            w.write(m).unwrap();
        }
        w.finish().unwrap();
        p
    };
    let e = format!("{:#}", import(&shifted("back.mcap", 500_000_000, true, false), &robot, &Ros2Topics::default(), 50.0, "real", &out).unwrap_err());
    assert!(e.contains("back.mcap") && e.contains("on /imu the log time goes back 0.") && e.contains("two logs in one file"), "{e}");
    let rows_of = |p: &std::path::Path| {
        let o = dir.path().join("rows.mcap");
        let _ = std::fs::remove_file(&o);
        import(p, &robot, &Ros2Topics::default(), 50.0, "real", &o).unwrap();
        dldl::data::read(&o, false).unwrap()
    };
    let jitter = rows_of(&shifted("jitter.mcap", 20_000_000, false, false));
    let (in_order, unmoved, plain) = (rows_of(&shifted("in_order.mcap", 20_000_000, false, true)), rows_of(&shifted("unmoved.mcap", 0, false, false)), rows_of(&path));
    assert!(jitter.len() == in_order.len() && jitter.obs == in_order.obs, "not as if written in order");
    // The marked sample is held one control step (20 ms) earlier than where it was.
    let marked = |d: &dldl::data::Dataset| -> Vec<usize> {
        assert_eq!(d.len(), plain.len());
        let s = d.obs.len() / d.len();
        (0..d.len()).filter(|&i| d.obs[i * s..(i + 1) * s] != plain.obs[i * s..(i + 1) * s]).collect()
    };
    let (moved, there) = (marked(&jitter), marked(&unmoved));
    assert!(there.len() == 1 && (45..=55).contains(&there[0]), "the marked sample held at {there:?}");
    assert_eq!(moved, vec![there[0] - 1], "moved back 20 ms");

    // A NaN angular velocity is named by topic and time, before anything is written.
    // (An Imu message ends in 24 f64s: angular velocity, its covariance, linear
    // acceleration, its covariance.)
    let p = dir.path().join("nan.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let mut m = m.unwrap();
        if m.channel.topic == "/imu" {
            let mut data = m.data.to_vec();
            let at = data.len() - 24 * 8;
            data[at..at + 8].copy_from_slice(&f64::NAN.to_le_bytes());
            m.data = data.into();
        }
        w.write(&m).unwrap();
    }
    w.finish().unwrap();
    let nan_out = dir.path().join("nan-out.mcap");
    let e = format!("{:#}", import(&p, &robot, &Ros2Topics::default(), 50.0, "real", &nan_out).unwrap_err());
    assert!(e.contains("nan.mcap: /imu at 0.000 s has a non-finite orientation or angular velocity"), "{e}");
    assert!(!nan_out.exists());

    // A joint named twice (here the wrist's entry renamed as the ankle's, both 21
    // bytes) is said as that, not as the joint it leaves missing.
    let p = dir.path().join("twice.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
    let (from, to) = (b"left_wrist_roll_joint", b"left_ankle_roll_joint");
    let mut renamed = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let mut m = m.unwrap();
        if m.channel.topic == "/joint_states" {
            let mut data = m.data.to_vec();
            if let Some(at) = data.windows(from.len()).position(|win| win == from) {
                data[at..at + to.len()].copy_from_slice(to);
                renamed += 1;
            }
            m.data = data.into();
        }
        w.write(&m).unwrap();
    }
    w.finish().unwrap();
    assert!(renamed > 0, "the fixture names the wrist joint");
    let e = format!("{:#}", import(&p, &robot, &Ros2Topics::default(), 50.0, "real", &nan_out).unwrap_err());
    assert!(e.contains("twice.mcap: /joint_states names joint 'left_ankle_roll_joint' twice (entries"), "{e}");
}

/// With --header-stamps the topics are aligned on when each message was measured: an
/// IMU received 30 ms late (its own transport delay) gives the dataset of the bag as
/// stamped, where the log time shifts its samples; and a bag whose publisher does not
/// stamp is refused with that mode, naming the topic.
#[test]
fn header_stamps_align_topics_on_measurement_time() {
    use dldl::data::ros2::{import, Ros2Topics};
    let (fixture, bytes, robot) = ros2_fixture();
    let dir = tempfile::tempdir().unwrap();
    // The fixture's messages with `edit` applied to /imu's.
    let edited = |name: &str, edit: &dyn Fn(&mut mcap::Message)| {
        let p = dir.path().join(name);
        let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let mut m = m.unwrap();
            if m.channel.topic == "/imu" {
                edit(&mut m);
            }
            w.write(&m).unwrap();
        }
        w.finish().unwrap();
        p
    };
    let late = edited("late.mcap", &|m| m.log_time += 30_000_000);
    let topics = |header_stamps| Ros2Topics { command: Some("/joint_commands".into()), odometry: Some("/odom".into()), header_stamps, ..Ros2Topics::default() };
    let imported = |bag: &std::path::Path, header_stamps: bool, name: &str| {
        let out = dir.path().join(name);
        import(bag, &robot, &topics(header_stamps), 50.0, "real", &out).unwrap();
        read(&out, false).unwrap()
    };
    // The fixture's stamps are its log times: both modes read it alike.
    let fixture_data = imported(&fixture, false, "f.mcap");
    assert_eq!(imported(&fixture, true, "fh.mcap").obs, fixture_data.obs);
    let by_stamp = imported(&late, true, "lh.mcap");
    assert_eq!((&by_stamp.obs, &by_stamp.action), (&fixture_data.obs, &fixture_data.action));
    assert_ne!(imported(&late, false, "l.mcap").obs, fixture_data.obs, "the log time must shift the late IMU's samples");
    // A stamp of 0 (the 8 bytes after the 4-byte CDR encapsulation header).
    let unstamped = edited("unstamped.mcap", &|m| {
        let mut d = m.data.to_vec();
        d[4..12].fill(0);
        m.data = d.into();
    });
    let e = format!("{:#}", import(&unstamped, &robot, &topics(true), 50.0, "real", &dir.path().join("u.mcap")).unwrap_err());
    assert!(e.contains("on /imu") && e.contains("header stamp is 0"), "{e}");
    // A simulation's clock, every topic stamped from exactly 0: taken (only times
    // relative to the first count).
    let p = dir.path().join("sim-time.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let mut m = m.unwrap();
        let mut d = m.data.to_vec();
        let sec = u32::from_le_bytes(d[4..8].try_into().unwrap()) - 1_734_567_890;
        d[4..8].copy_from_slice(&sec.to_le_bytes());
        m.data = d.into();
        w.write(&m).unwrap();
    }
    w.finish().unwrap();
    let sim_time = imported(&p, true, "st.mcap");
    assert_eq!((&sim_time.obs, &sim_time.action), (&fixture_data.obs, &fixture_data.action));
}

/// The `.partial` a writer dropped unfinished leaves (an interrupted or failed run) is
/// kept when it holds an episode, and taken over when it holds none.
#[test]
fn a_left_partial_is_kept_if_it_holds_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.mcap");
    let partial = dir.path().join("d.mcap.partial");
    drop(DatasetWriter::create(&path, layout()).unwrap());
    assert!(std::fs::metadata(&partial).unwrap().len() > 0, "the dropped writer left its header");
    let mut w = DatasetWriter::create(&path, layout()).expect("an empty .partial is taken over");
    let (ep, ts) = episode(0, 20);
    w.write_episode(&ep, &ts).unwrap();
    drop(w);
    let e = format!("{:#}", DatasetWriter::create(&path, layout()).err().expect("one with an episode is kept"));
    assert!(e.contains("an interrupted run left") && e.contains("dldl dataset salvage"), "{e}");
    assert_eq!(read(&partial, true).unwrap().episodes.len(), 1);
    // One that is not a dataset of ours is kept too, without the salvage hint (salvage
    // could not read it either).
    std::fs::write(&partial, b"someone's notes").unwrap();
    let e = format!("{:#}", DatasetWriter::create(&path, layout()).err().expect("a foreign file is kept"));
    assert!(e.contains("do not read as a dataset of this tool's") && !e.contains("salvage"), "{e}");
    assert_eq!(std::fs::read(&partial).unwrap(), b"someone's notes");
}

/// A corrupt statistics record (metadata has no CRC) is an error pointing to salvage,
/// which keeps every episode without it and writes fresh statistics.
#[test]
fn a_corrupt_statistics_record_is_refused_and_salvaged_around() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.mcap");
    write(&path, 1, 20, 4 << 20);
    let mut bytes = std::fs::read(&path).unwrap();
    let key = b"\"obs_std\":[";
    let at = bytes.windows(key.len()).position(|w| w == key).expect("the stats record") + key.len();
    bytes[at] = b'x';
    std::fs::write(&path, &bytes).unwrap();
    let e = format!("{:#}", read(&path, false).unwrap_err());
    assert!(e.contains("bad stats record") && e.contains("dldl dataset salvage"), "{e}");
    let kept = read(&path, true).unwrap();
    assert_eq!(kept.episodes.len(), 1);
    assert!(kept.stats.is_none() && kept.lost.as_deref().is_some_and(|l| l.contains("statistics record")), "{:?}", kept.lost);
    let out = dir.path().join("saved.mcap");
    let s = dldl::data::store::salvage(&path, &out).unwrap();
    assert_eq!(s.episodes, 1);
    assert!(read(&out, false).unwrap().stats.is_some());
}

/// Two writers given one path: the second is refused while the first writes, and the
/// first's file is not emptied by it; once the first is done the path is free again.
#[test]
fn a_dataset_being_written_is_refused_to_a_second_writer() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.mcap");
    let mut first = DatasetWriter::create(&path, layout()).unwrap();
    let (ep, ts) = episode(0, 20);
    first.write_episode(&ep, &ts).unwrap();
    let e = format!("{:#}", DatasetWriter::create(&path, layout()).err().expect("a second writer"));
    assert!(e.contains("d.mcap.partial is being written by another run"), "{e}");
    // Nor is it read as a damaged file to salvage (it is cut at its last chunk).
    let salvage = dldl::data::store::salvage(first.partial(), &dir.path().join("s.mcap"));
    let e = format!("{:#}", salvage.err().expect("a file being written"));
    assert!(e.contains("d.mcap.partial is being written by a running run"), "{e}");
    first.finish().unwrap();
    assert_eq!(read(&path, false).unwrap().len(), 20, "the first writer's file is whole");
    DatasetWriter::create(&path, layout()).unwrap();
}

/// Messages written as they come, by hand (`DatasetWriter` refuses these): an episode
/// record or a transition each.
enum Message {
    Record(Episode),
    Step(Transition),
}

/// A dataset of [`layout`] holding `messages` in order, written by hand.
fn write_messages(path: &std::path::Path, messages: &[Message]) {
    use prost::Message as _;
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(path).unwrap())).unwrap();
    let meta = [("format".to_string(), dldl::data::store::FORMAT.to_string()), ("layout".to_string(), serde_json::to_string(&layout()).unwrap())].into();
    w.write_metadata(&mcap::records::Metadata { name: "dldl.layout".into(), metadata: meta }).unwrap();
    let schema = w.add_schema("dldl.Transition", "protobuf", &[]).unwrap();
    let steps = w.add_channel(schema, dldl::data::store::TRANSITION_TOPIC, "protobuf", &Default::default()).unwrap();
    let schema = w.add_schema("dldl.Episode", "protobuf", &[]).unwrap();
    let records = w.add_channel(schema, dldl::data::store::EPISODE_TOPIC, "protobuf", &Default::default()).unwrap();
    for (k, m) in messages.iter().enumerate() {
        let (channel, bytes) = match m {
            Message::Record(e) => (records, e.encode_to_vec()),
            Message::Step(t) => (steps, t.encode_to_vec()),
        };
        let header = mcap::records::MessageHeader { channel_id: channel, sequence: k as u32, log_time: k as u64, publish_time: k as u64 };
        w.write_to_known_channel(&header, &bytes).unwrap();
    }
    w.finish().unwrap();
}

/// An episode's record, then its transitions.
fn messages_of(ep: Episode, ts: Vec<Transition>) -> Vec<Message> {
    std::iter::once(Message::Record(ep)).chain(ts.into_iter().map(Message::Step)).collect()
}

/// A second record of an episode (its transitions written once) is refused on reading,
/// naming the file and salvage; salvage copies that episode once and says it ignored
/// the record. The writer refuses to make such a file.
#[test]
fn an_episode_recorded_twice_is_refused_and_salvaged_once() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("twice.mcap");
    let (ep0, ts0) = episode(0, 5);
    let (ep1, ts1) = episode(1, 4);
    let mut messages = messages_of(ep0, ts0);
    messages.extend(messages_of(ep1.clone(), ts1.clone()));
    messages.push(Message::Record(ep1.clone()));
    write_messages(&path, &messages);
    let e = format!("{:#}", read(&path, false).unwrap_err());
    assert!(e.contains("twice.mcap: episode 1 has two records; `dldl dataset salvage"), "{e}");
    let out = dir.path().join("kept.mcap");
    let s = dldl::data::store::salvage(&path, &out).unwrap();
    assert_eq!((s.episodes, s.transitions, s.duplicate_records, s.partial_episodes), (2, 9, 1, 0));
    let d = read(&out, false).unwrap();
    assert_eq!((d.episodes.len(), d.len()), (2, 9));
    let mut w = DatasetWriter::create(&dir.path().join("w.mcap"), layout()).unwrap();
    w.write_episode(&ep1, &ts1).unwrap();
    let e = format!("{:#}", w.write_episode(&ep1, &ts1).unwrap_err());
    assert!(e.contains("episode 1 is written already"), "{e}");
}

/// Transitions that disagree with their episode's record (fewer than it says, steps out
/// of order, an episode with no record, one split by another's) are refused on reading,
/// and by the writer before it writes them.
#[test]
fn transitions_that_disagree_with_their_episode_record_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let refused = |name: &str, messages: &[Message]| {
        let path = dir.path().join(name);
        write_messages(&path, messages);
        format!("{:#}", read(&path, false).unwrap_err())
    };
    let (mut long, ts) = episode(0, 5);
    long.steps = 6;
    let e = refused("short.mcap", &messages_of(long.clone(), ts.clone()));
    assert!(e.contains("short.mcap") && e.contains("episode 0 has 5 transitions, its record says 6 steps"), "{e}");
    let mut w = DatasetWriter::create(&dir.path().join("w.mcap"), layout()).unwrap();
    assert!(format!("{:#}", w.write_episode(&long, &ts).unwrap_err()).contains("episode 0: 5 transitions, its record says 6 steps"));
    let (ep, mut swapped) = episode(0, 5);
    swapped.swap(1, 2);
    let e = refused("swapped.mcap", &messages_of(ep.clone(), swapped.clone()));
    assert!(e.contains("transition 1 is step 2 of episode 0, expected step 1"), "{e}");
    assert!(format!("{:#}", w.write_episode(&ep, &swapped).unwrap_err()).contains("episode 0: transition 1 is step 2 of episode 0"));
    let (ep, mut stray) = episode(0, 5);
    stray[4].episode = 7;
    let e = refused("stray.mcap", &messages_of(ep, stray));
    assert!(e.contains("transition 4 is of episode 7, which has no episode record"), "{e}");
    let (ep0, ts0) = episode(0, 4);
    let (ep1, ts1) = episode(1, 2);
    let mut split = messages_of(ep0, ts0[..2].to_vec());
    split.extend(messages_of(ep1, ts1));
    split.extend(ts0[2..].iter().cloned().map(Message::Step));
    let e = refused("split.mcap", &split);
    assert!(e.contains("episode 0's transitions are split"), "{e}");
}

/// Bytes past the end magic were read past in silence (salvage said the file was
/// whole): an appended tail, or two datasets joined.
#[test]
fn bytes_after_the_end_of_the_file_are_an_error_and_salvage_keeps_what_came_before() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.mcap");
    write(&path, 2, 10, 16 << 10);
    let bytes = std::fs::read(&path).unwrap();
    for (name, tail) in [("garbage.mcap", vec![0x5au8; 1000]), ("twice.mcap", bytes.clone())] {
        let joined = dir.path().join(name);
        std::fs::write(&joined, [bytes.as_slice(), tail.as_slice()].concat()).unwrap();
        let e = format!("{:#}", read(&joined, false).unwrap_err());
        assert!(e.contains(&format!("{name} has bytes past its end: read whole")) && e.contains(&format!("then {} bytes after the file's end magic, from byte {}", tail.len(), bytes.len())), "{e}");
        let d = read(&joined, true).unwrap();
        assert_eq!(d.len(), 20, "{name}: the first file's transitions");
        assert!(d.lost.as_deref().is_some_and(|l| l.contains("bytes after the file's end magic")), "{:?}", d.lost);
    }
    // The file itself reads whole.
    assert!(read(&path, false).unwrap().lost.is_none());
}

/// An episode of no step (a collect whose first step blew up writes one) is a
/// dataset's episode: written, read, and salvaged (salvage's early-ending check
/// panicked on it); the writer refuses an episode that ends before its last step.
#[test]
fn an_episode_of_no_step_is_salvaged_and_the_writer_refuses_an_early_ending() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("z.mcap");
    let mut w = DatasetWriter::create(&path, layout()).unwrap();
    let (ep0, ts0) = episode(0, 3);
    w.write_episode(&ep0, &ts0).unwrap();
    w.write_episode(&episode(1, 0).0, &[]).unwrap();
    let (ep2, mut ts2) = episode(2, 4);
    ts2[1].terminated = true;
    let e = format!("{:#}", w.write_episode(&ep2, &ts2).unwrap_err());
    assert!(e.contains("episode 2: step 1 ends it (terminated), but step 2 follows"), "{e}");
    w.finish().unwrap();
    assert_eq!(read(&path, false).unwrap().episodes.len(), 2);
    let s = dldl::data::store::salvage(&path, &dir.path().join("zs.mcap")).unwrap();
    assert_eq!((s.episodes, s.transitions, s.broken_episodes), (2, 3, 0));
}

/// A damaged record's error is one plain line: mcap's parser's message had carried
/// colour codes, a boxed backtrace and its source paths.
#[test]
fn a_damaged_records_error_is_plain_text() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.mcap");
    write(&path, 2, 10, 16 << 10);
    let bytes = std::fs::read(&path).unwrap();
    let flipped = dir.path().join("flipped.mcap");
    let mut parse_errors = 0;
    for at in (0..bytes.len() - 8).step_by(24) {
        let mut b = bytes.clone();
        b[at..at + 8].fill(0xff);
        std::fs::write(&flipped, &b).unwrap();
        let Err(e) = read(&flipped, false) else { continue };
        let e = format!("{e:#}");
        assert!(!e.contains('\u{1b}') && !e.contains("Backtrace") && !e.contains(".rs:") && !e.contains('\n'), "flipped at {at}: {e}");
        parse_errors += usize::from(e.contains(", while parsing field"));
    }
    assert!(parse_errors > 0, "no flip reached the record parser");
}

/// An episode that ends before its last step, or holds a value that is not finite,
/// is refused on reading with salvage's hint; salvage then leaves it out and keeps the
/// rest (it had copied it, or failed in its writer, and the hint looped).
#[test]
fn salvage_leaves_out_episodes_that_end_early_or_are_not_finite() {
    let dir = tempfile::tempdir().unwrap();
    for (name, spoil) in [("early", 0), ("nan-pose", 1)] {
        let path = dir.path().join(format!("{name}.mcap"));
        let (ep0, ts0) = episode(0, 5);
        let (ep1, mut ts1) = episode(1, 4);
        let (ep2, ts2) = episode(2, 3);
        match spoil {
            0 => ts1[1].done = true,
            _ => ts1[2].base_pose[0] = f32::NAN,
        }
        let mut messages = messages_of(ep0, ts0);
        messages.extend(messages_of(ep1, ts1));
        messages.extend(messages_of(ep2, ts2));
        write_messages(&path, &messages);
        if spoil == 0 {
            let e = format!("{:#}", read(&path, false).unwrap_err());
            assert!(e.contains("ends its episode (done), but step 2 follows; `dldl dataset salvage"), "{e}");
        }
        let out = dir.path().join(format!("{name}-kept.mcap"));
        let s = dldl::data::store::salvage(&path, &out).unwrap();
        assert_eq!((s.episodes, s.transitions, s.broken_episodes, s.partial_episodes), (2, 8, 1, 0), "{name}");
        let d = read(&out, false).unwrap();
        assert_eq!(d.episodes.iter().map(|e| e.episode).collect::<Vec<_>>(), [0, 2], "{name}");
    }
}
