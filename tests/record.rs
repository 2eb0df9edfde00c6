//! A recording decoded with rerun's own crates.

use std::sync::Arc;

mod common;
use common::{decode, rows_of};

use dldl::robot::Robot;
use dldl::sim::scene::default_scene_path;
use dldl::sim::{Sim, SimParams};
use dldl::viz::session::record_standing;
use dldl::viz::Sink;

#[test]
fn a_recording_holds_the_expected_entities_and_rows() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g1.rrd");
    let robot = Arc::new(Robot::by_name("g1").unwrap());
    let mut sim = Sim::at_task(robot.clone(), &default_scene_path(), "sneak", false, SimParams::default()).unwrap();
    let seconds = 1.0;
    record_standing(&mut sim, &Sink::File(path.clone()), seconds).unwrap();
    let steps = 50usize;

    let (temporal, statics, timelines) = decode(&path);
    assert!(timelines.contains("step") && timelines.contains("sim_time"), "{timelines:?}");
    // The warehouse, the events (contacts, falls), base velocity, height, joints: a
    // standing robot has no commanded velocity to plot.
    assert_eq!(common::blueprint_views(&path), 5);
    // Every link's pose at every step, on one entity (one chunk per batch of steps), and
    // its shapes drawn in that link's frame.
    let links = robot.model.links.len();
    assert_eq!(temporal.get("/world/robot/g1/link_poses"), Some(&(steps * links)));
    let (poses, drawn_in) = common::frames(&path);
    assert_eq!(poses.len(), links, "{poses:?}");
    for (link, pose) in robot.model.links.iter().zip(&sim.state().link_poses) {
        let (e, frame) = (format!("/world/robot/g1/{}", link.name), format!("g1/{}", link.name));
        let given = &poses[&frame];
        assert_eq!(given.len(), steps, "{frame}");
        // The last step's pose is the sim's last state, into this link's own frame.
        let (last, want) = (given[steps - 1], pose.translation.vector.cast::<f32>());
        assert_eq!(last, [want.x, want.y, want.z], "{frame}");
        let shapes: Vec<_> = statics.iter().filter(|s| s.starts_with(&format!("{e}/"))).collect();
        assert!(!shapes.is_empty(), "shapes of {e}");
        for s in shapes {
            assert_eq!(drawn_in.get(s.as_str()), Some(&frame), "{s}");
        }
    }
    // One entity per plot, one series per joint / axis, named statically.
    for e in ["/plots/joints/g1", "/plots/base/g1/linvel", "/plots/base/g1/angvel"] {
        assert!(statics.contains(e), "series names of {e}");
    }
    for e in ["/plots/joints/g1", "/plots/base/g1/linvel", "/plots/base/g1/angvel", "/plots/height/g1", "/world/contacts/g1/points", "/world/contacts/g1/forces", "/world/robot/g1/com"] {
        assert_eq!(temporal.get(e), Some(&steps), "{e}");
    }
    // At a task's start the view follows the robot's anchor: a place each step, its
    // shape once.
    assert_eq!(temporal.get("/world/robot/g1/view_anchor"), Some(&steps));
    assert!(statics.contains("/world/robot/g1/view_anchor"), "the anchor's shape");
    // It starts at the task view's target; a standing robot barely moves it.
    let view = dldl::viz::Eye::of_task(sim.scene.as_ref().unwrap().task("sneak").unwrap()).unwrap();
    let at = rows_of::<[f32; 3], [f32; 3]>(&path, "/world/robot/g1/view_anchor", rerun::Transform3D::descriptor_translation().component);
    assert_eq!(at.len(), steps);
    // The first row is the target itself, after one step of the base (micrometres).
    assert!((0..3).all(|k| (at[0].1[0][k] - view.target[k]).abs() < 1e-4), "{:?} vs {:?}", at[0], view.target);
    for (_, p) in &at {
        let off = (0..3).map(|k| (p[0][k] - view.target[k]).abs()).fold(0.0f32, f32::max);
        assert!(off < 0.01, "anchor at {p:?}, the view's target {:?}", view.target);
    }
    for e in ["/world/scene/floor", "/world/scene/shutter_curtain", "/world/scene/conveyor_belt", "/world/scene/cargo_obstacle"] {
        assert!(statics.contains(e), "{e} in {statics:?}");
    }
}

#[test]
fn a_walking_recording_logs_the_plan_the_support_polygon_and_commanded_vs_achieved_velocity() {
    use dldl::control::episode::Episode;
    use dldl::control::walk::GaitStyle;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("walk.rrd");
    let robot = Arc::new(Robot::by_name("g1").unwrap().for_walking());
    let sim = Sim::at_task(robot.clone(), &default_scene_path(), "open", true, SimParams::default()).unwrap();
    let mut ep = Episode::new(sim, GaitStyle::forward(&robot, 0.2), nalgebra::Vector2::x(), 1.0).unwrap();
    let rep = dldl::viz::session::record_walking(&mut ep, &Sink::File(path.clone())).unwrap();
    assert!(rep.fall.is_none());
    let (temporal, _, _) = decode(&path);
    // And the commanded vs achieved velocity's view.
    assert_eq!(common::blueprint_views(&path), 6);
    for e in [
        "/world/robot/g1/footsteps",
        "/world/robot/g1/dcm_cop",
        "/world/robot/g1/com",
        "/world/robot/g1/zmp",
        "/world/robot/g1/support_polygon",
        "/plots/velocity/g1/commanded/vx",
        "/plots/velocity/g1/achieved/vy",
        "/plots/velocity/g1/achieved/vz",
    ] {
        assert_eq!(temporal.get(e), Some(&50), "{e}: {:?}", temporal.keys().collect::<Vec<_>>());
    }
    // The commanded speed is the style's 0.2 m/s (ramped up to it), the achieved is what
    // the robot did: two different series.
    let scalars = rerun::Scalars::descriptor_scalars().component;
    let series = |e: &str| {
        let mut rows = rows_of::<f64, f64>(&path, e, scalars);
        rows.sort_by_key(|(step, _)| *step);
        rows.into_iter().flat_map(|(_, v)| v).collect::<Vec<f64>>()
    };
    let (commanded, achieved) = (series("/plots/velocity/g1/commanded/vx"), series("/plots/velocity/g1/achieved/vx"));
    let ramps_up = commanded.windows(2).all(|w| w[1] >= w[0]) && commanded.iter().all(|v| (0.0..=0.2 + 1e-9).contains(v));
    assert!(ramps_up && commanded[commanded.len() - 1] > 0.19, "{commanded:?}");
    assert_ne!(commanded, achieved);
    // The last row of each achieved series is the walker's own figure (vx, vy) and the
    // base's vertical velocity (vz), each on its own axis.
    let got = ep.walker.achieved_velocity();
    let last = |e: &str| *series(e).last().unwrap();
    assert_eq!((last("/plots/velocity/g1/achieved/vx"), last("/plots/velocity/g1/achieved/vy")), (got.x, got.y));
    assert_eq!(last("/plots/velocity/g1/achieved/vz"), ep.sim.state().base_linvel.z);
    // The two axes differ, so a swap would show. (That figure is the base's own
    // travel: tests/walk.rs checks it.)
    assert_ne!(got.x, got.y);
}

#[test]
fn dataset_info_plots_the_velocity_spread_to_a_recording() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("d.mcap");
    let robot = Arc::new(Robot::by_name("g1").unwrap().for_walking());
    let mut cfg = dldl::data::collect::CollectConfig::new("open", 2);
    cfg.seconds = 0.5;
    dldl::data::collect::collect(&robot, &cfg, &data, |_| {}).unwrap();
    let plot = dir.path().join("spread.rrd");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dldl")).args(["dataset", "info"]).arg(&data).arg("--plot").arg(&plot).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (_, statics, _) = decode(&plot);
    for e in ["/dataset/velocity", "/dataset/velocity_xy", "/dataset/velocity_xz"] {
        assert!(statics.contains(e), "{e} in {statics:?}");
    }
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_dldl")).args(["dataset", "info"]).arg(&data).arg("--plot").arg(dir.path().join("x.png")).output().unwrap();
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("should end in .rrd"));
}

#[test]
fn the_series_buffer_sends_every_row_at_its_own_time_with_its_own_values() {
    use dldl::viz::series::SeriesBuffer;
    use rerun::EntityPath;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("series.rrd");
    let rec = rerun::RecordingStreamBuilder::new("series-test").save(&path).unwrap();
    let (a, b, p) = (EntityPath::from("a"), EntityPath::from("b"), EntityPath::from("p"));
    let (pose, arrows) = (EntityPath::from("r/link_poses"), EntityPath::from("arrows"));
    let mut buf = SeriesBuffer::default();
    for i in 0..7i64 {
        rec.set_time_sequence("step", i);
        buf.begin_row(&rec).unwrap();
        // 0, 1 or 2 values a row; `b` every other row; `p` an empty row every other row.
        buf.scalars(&a, (0..i % 3).map(|k| (10 * i + k) as f64));
        if i % 2 == 0 {
            buf.scalars(&b, [i as f64]);
        }
        buf.points(&p, (0..i % 2).map(|_| [i as f32, 1.0, 2.0]));
        // Two child frames a row: two chunk rows at the row's time.
        for (k, frame) in ["f0", "f1"].iter().enumerate() {
            buf.frame_transform(&pose, &(*frame).into(), [i as f32, k as f32, 0.5], rerun::Quaternion::from_xyzw([0.0, 0.0, 0.0, 1.0]));
        }
        buf.arrows(&arrows, (0..i % 3).map(|k| ([k as f32, 0.0, 1.0], [i as f32, 0.0, 0.0])));
        if i == 3 {
            buf.send(&rec).unwrap();
        }
    }
    // Another timeline: what is held goes out first, at its own times.
    rec.set_time_sequence("other", 0);
    buf.begin_row(&rec).unwrap();
    buf.scalars(&a, [99.0]);
    assert_eq!(buf.rows(), 1);
    buf.send(&rec).unwrap();
    assert_eq!(buf.rows(), 0);
    drop(rec);

    let scalars = rerun::Scalars::descriptor_scalars().component;
    let a_rows = rows_of::<f64, f64>(&path, "/a", scalars);
    let want: Vec<(i64, Vec<f64>)> =
        vec![(0, vec![]), (1, vec![10.0]), (2, vec![20.0, 21.0]), (3, vec![]), (4, vec![40.0]), (5, vec![50.0, 51.0]), (6, vec![]), (6, vec![99.0])];
    assert_eq!(a_rows, want);
    assert_eq!(rows_of::<f64, f64>(&path, "/b", scalars), vec![(0, vec![0.0]), (2, vec![2.0]), (4, vec![4.0]), (6, vec![6.0])]);
    let p_rows = rows_of::<[f32; 3], [f32; 3]>(&path, "/p", rerun::Points3D::descriptor_positions().component);
    let want: Vec<(i64, Vec<[f32; 3]>)> = (0..7).map(|i| (i, (0..i % 2).map(|_| [i as f32, 1.0, 2.0]).collect())).collect();
    assert_eq!(p_rows, want);
    let translations = rows_of::<[f32; 3], [f32; 3]>(&path, "/r/link_poses", rerun::Transform3D::descriptor_translation().component);
    assert_eq!(translations, (0..7).flat_map(|i| [(i, vec![[i as f32, 0.0, 0.5]]), (i, vec![[i as f32, 1.0, 0.5]])]).collect::<Vec<_>>());
    let quaternions = rows_of::<[f32; 4], [f32; 4]>(&path, "/r/link_poses", rerun::Transform3D::descriptor_quaternion().component);
    assert_eq!(quaternions.len(), 14);
    // Each pose went into its own frame.
    let (poses, _) = common::frames(&path);
    for (k, frame) in ["f0", "f1"].iter().enumerate() {
        assert_eq!(poses[*frame], (0..7).map(|i| [i as f32, k as f32, 0.5]).collect::<Vec<_>>(), "{frame}");
    }
    let vectors = rows_of::<[f32; 3], [f32; 3]>(&path, "/arrows", rerun::Arrows3D::descriptor_vectors().component);
    let origins = rows_of::<[f32; 3], [f32; 3]>(&path, "/arrows", rerun::Arrows3D::descriptor_origins().component);
    assert_eq!(vectors, (0..7).map(|i| (i, (0..i % 3).map(|k| [k as f32, 0.0, 1.0]).collect())).collect::<Vec<_>>());
    assert_eq!(origins, (0..7).map(|i| (i, (0..i % 3).map(|_| [i as f32, 0.0, 0.0]).collect())).collect::<Vec<_>>());
}

/// A recording whose file stops taking bytes (a file-size limit: the disk has room)
/// ends the run with the writer's own error, not a wait for a flush; the steps written
/// before it stay readable in the `.partial`, and the earlier recording at `--out`
/// stays.
#[cfg(target_os = "linux")]
#[test]
fn a_recording_whose_file_cannot_grow_fails_with_why_and_keeps_what_was_written() {
    use std::os::unix::process::CommandExt;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r.rrd");
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models/g1-open.safetensors");
    let record = |seconds: &str| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_dldl"));
        cmd.args(["record", "--latent", "1", "--x", "-3.6", "--seconds", seconds, "--checkpoint"]).arg(&model).arg("--out").arg(&out).current_dir(dir.path()).env_remove("DLDL_HOME").env_remove("RERUN");
        cmd
    };
    let earlier = record("1").output().unwrap();
    assert!(earlier.status.success(), "{}", String::from_utf8_lossy(&earlier.stderr));
    let earlier = std::fs::read(&out).unwrap();
    let mut cmd = record("40");
    // SAFETY: async-signal-safe calls only, in the child before exec.
    unsafe {
        cmd.pre_exec(|| {
            // A write past the limit then fails with EFBIG instead of killing the process.
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            let limit = libc::rlimit { rlim_cur: 1_000_000, rlim_max: 1_000_000 };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &limit) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let run = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success(), "{err}");
    // The run's own error says why (rerun's writer only logged it, and the run then
    // waited on a flush).
    let last = err.lines().rfind(|l| l.starts_with("error: ")).unwrap_or_default();
    assert!(last.contains("cannot write recording") && last.contains("r.rrd.partial") && last.contains("File too large"), "{err}");
    assert!(std::fs::read(&out).unwrap() == earlier, "the earlier recording is kept");
    let partial = dldl::viz::partial_path(&out);
    let rows = common::decode_partial(&partial);
    assert!(rows.get("/world/robot/g1/link_poses").is_some_and(|&n| n > 0), "{rows:?}");
}
