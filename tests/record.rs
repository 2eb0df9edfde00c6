//! A recording decoded with rerun's own crates.

use std::sync::Arc;

mod common;
use common::decode;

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
    for link in &robot.model.links {
        let e = format!("/world/robot/g1/{}", link.name);
        assert_eq!(temporal.get(&e), Some(&steps), "{e}");
        assert!(statics.iter().any(|s| s.starts_with(&format!("{e}/"))), "shapes of {e}");
    }
    // One entity per plot, one series per joint / axis, named statically.
    for e in ["/plots/joints/g1", "/plots/base/g1/linvel", "/plots/base/g1/angvel"] {
        assert!(statics.contains(e), "series names of {e}");
    }
    for e in ["/plots/joints/g1", "/plots/base/g1/linvel", "/plots/base/g1/angvel", "/plots/height/g1", "/world/contacts/g1/points", "/world/contacts/g1/forces", "/world/robot/g1/com"] {
        assert_eq!(temporal.get(e), Some(&steps), "{e}");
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
