//! A recording decoded with rerun's own crates.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

use dldl::robot::Robot;
use dldl::sim::scene::default_scene_path;
use dldl::sim::{Sim, SimParams};
use dldl::viz::session::record_standing;
use dldl::viz::Sink;
use rerun::external::re_log_encoding::DecoderApp;
use rerun::log::{Chunk, LogMsg};

#[test]
fn a_recording_holds_the_expected_entities_and_rows() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g1.rrd");
    let robot = Arc::new(Robot::by_name("g1").unwrap());
    let mut sim = Sim::at_task(robot.clone(), &default_scene_path(), "sneak", false, SimParams::default()).unwrap();
    let seconds = 1.0;
    record_standing(&mut sim, &Sink::File(path.clone()), seconds).unwrap();
    let steps = 50usize;

    let mut temporal: BTreeMap<String, usize> = BTreeMap::new();
    let mut statics: BTreeSet<String> = BTreeSet::new();
    let mut timelines: BTreeSet<String> = BTreeSet::new();
    let reader = std::io::BufReader::new(std::fs::File::open(&path).unwrap());
    for msg in DecoderApp::decode_lazy(reader) {
        if let LogMsg::ArrowMsg(store, arrow) = msg.unwrap() {
            if store.kind() != rerun::StoreKind::Recording {
                continue;
            }
            let chunk = Chunk::from_arrow_msg(&arrow).unwrap();
            let entity = chunk.entity_path().to_string();
            if chunk.is_static() {
                statics.insert(entity);
            } else {
                *temporal.entry(entity).or_default() += chunk.num_rows();
                timelines.extend(chunk.timelines().keys().map(|t| t.as_str().to_string()));
            }
        }
    }
    assert!(timelines.contains("step") && timelines.contains("sim_time"), "{timelines:?}");
    for link in &robot.model.links {
        let e = format!("/world/robot/g1/{}", link.name);
        assert_eq!(temporal.get(&e), Some(&steps), "{e}");
        assert!(statics.iter().any(|s| s.starts_with(&format!("{e}/"))), "shapes of {e}");
    }
    for j in &robot.model.joints {
        assert_eq!(temporal.get(&format!("/plots/joints/g1/{}", j.name)), Some(&steps), "{}", j.name);
    }
    for e in ["/plots/base/linvel/x", "/plots/base/angvel/z", "/plots/height/base", "/world/contacts/g1/points", "/world/contacts/g1/forces", "/world/robot/g1/com"] {
        assert_eq!(temporal.get(e), Some(&steps), "{e}");
    }
    for e in ["/world/scene/floor", "/world/scene/shutter_curtain", "/world/scene/conveyor_belt", "/world/scene/cargo_obstacle"] {
        assert!(statics.contains(e), "{e} in {statics:?}");
    }
}
