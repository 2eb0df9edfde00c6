//! The warehouse zones against the robots' bodies.

use std::sync::Arc;

use dldl::control::StandController;
use dldl::robot::Robot;
use dldl::sim::scene::default_scene_path;
use dldl::sim::{Other, Scene, Sim, SimParams};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

/// Kinds of scene object non-foot links touch within `seconds` of standing at `pose`.
fn touched(robot: &str, task: &str, pose: Option<(f64, f64, f64)>, seconds: f64) -> Vec<String> {
    touched_in(&default_scene_path(), robot, task, pose, seconds)
}

/// [`touched`] in the scene at `scene`.
fn touched_in(scene: &std::path::Path, robot: &str, task: &str, pose: Option<(f64, f64, f64)>, seconds: f64) -> Vec<String> {
    let r = Arc::new(Robot::by_name(robot).unwrap());
    let mut sim = Sim::at_task(r.clone(), scene, task, true, SimParams::default()).unwrap();
    if let Some((x, y, yaw)) = pose {
        let start = Isometry3::from_parts(Translation3::new(x, y, 0.0), UnitQuaternion::from_euler_angles(0.0, 0.0, yaw));
        sim.reset(&start, &r.table.q_default).unwrap();
    }
    let scene = sim.scene.clone().unwrap();
    let ctrl = StandController::new(r);
    let mut kinds = Vec::new();
    for _ in 0..(seconds * sim.params.control_hz) as usize {
        let (t, _) = ctrl.act(&sim.state());
        sim.set_targets(&t).unwrap();
        for (_, o) in &sim.step_control().non_foot {
            if let Other::Object(k) = o {
                let kind = scene.objects[*k].kind.clone();
                if !kinds.contains(&kind) {
                    kinds.push(kind);
                }
            }
        }
    }
    kinds
}

#[test]
fn a_standing_robot_under_the_shutter_touches_it() {
    for r in ["g1", "h1_2"] {
        let kinds = touched(r, "sneak", Some((0.0, 0.0, 0.0)), 0.1);
        assert!(kinds.contains(&"shutter".to_string()), "{r}: {kinds:?}");
    }
}

#[test]
fn in_the_corridor_facing_forward_the_shoulders_touch_both_sides() {
    for r in ["g1", "h1_2"] {
        let kinds = touched(r, "side", Some((0.0, 0.0, 0.0)), 0.1);
        assert!(kinds.contains(&"conveyor".to_string()) && kinds.contains(&"cargo".to_string()), "{r}: {kinds:?}");
    }
}

#[test]
fn sideways_in_the_corridor_and_at_every_task_start_nothing_touches() {
    for r in ["g1", "h1_2"] {
        for task in ["side", "sneak", "open"] {
            let kinds = touched(r, task, None, 1.0);
            assert!(kinds.is_empty(), "{r} at the {task} start: {kinds:?}");
        }
    }
}

#[test]
fn each_zone_loads_alone_and_the_warehouse_has_all_three() {
    let path = default_scene_path();
    let all = Scene::load(&path, 1.3, None).unwrap();
    assert_eq!(all.tasks.len(), 3);
    for task in ["open", "side", "sneak"] {
        let one = Scene::load(&path, 1.3, Some(task)).unwrap();
        assert_eq!(one.tasks.len(), 1);
        assert!(one.objects.iter().all(|o| o.zone == task));
        assert!(one.task(task).unwrap().goal_distance > 0.0);
        // Each zone says where the viewer's camera starts, in the same frame as its task.
        let (t, in_all) = (one.task(task).unwrap(), all.task(task).unwrap());
        let ((eye, target), (eye_all, _)) = (t.view.unwrap(), in_all.view.unwrap());
        assert!((eye - target).norm() > 1.0, "{task}: {eye} looks at {target}");
        let shift = in_all.start.translation.vector - t.start.translation.vector;
        assert!((eye_all - eye - shift).norm() < 1e-9, "{task}: moves with its zone");
    }
    // Down the passage: level with the start across it, so neither side hides the legs.
    let side = Scene::load(&path, 1.3, Some("side")).unwrap();
    let (t, (eye, _)) = (side.task("side").unwrap(), side.task("side").unwrap().view.unwrap());
    assert!((eye.y - t.start.translation.y).abs() < 1e-9);
    // Lengths scale with the robot's height.
    let tall = Scene::load(&path, 2.6, Some("sneak")).unwrap();
    let short = Scene::load(&path, 1.3, Some("sneak")).unwrap();
    let z = |s: &Scene| s.objects.iter().find(|o| o.kind == "shutter").unwrap().pose.translation.z;
    assert!((z(&tall) - 2.0 * z(&short)).abs() < 1e-9);
    assert!(format!("{:#}", Scene::load(&path, 1.3, Some("roof")).unwrap_err()).contains("no zone/task 'roof'"));
}

#[test]
fn a_bad_scene_file_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("broken.toml");
    std::fs::write(&p, "name = \"x\"\nfloor_friction = 1.0\n[[zones]]\nname = 3\n").unwrap();
    let e = format!("{:#}", Scene::load(&p, 1.3, None).unwrap_err());
    assert!(e.contains("broken.toml"), "{e}");
    // Well-formed TOML, meaningless numbers.
    let good = std::fs::read_to_string(default_scene_path()).unwrap();
    for (from, to, says) in [
        ("floor_friction = 1.0", "floor_friction = -1.0", "floor_friction"),
        ("floor_friction = 1.0", "floor_friction = 1e308", "floor_friction 1e308 must be a number in [0, 10]"),
        ("size = [0.4, 0.4, 0.4]", "size = [0.4, 0.0, 0.4]", "size"),
        // parry's contact query panicked on this box (an index out of bounds in EPA).
        ("size = [0.4, 0.4, 0.4]", "size = [1e20, 0.4, 0.4]", "within 10000 robot heights"),
        ("origin = [0.0, 12.0]", "origin = [0.0, 1e30]", "within 10000 robot heights"),
        ("goal_distance = 4.0", "goal_distance = inf", "finite"),
        ("direction = [1.0, 0.0], goal_distance = 4.0", "direction = [0.0, 0.0], goal_distance = 4.0", "direction"),
        ("name = \"open\"", "name = \"side\"", "two zones"),
        ("start = [-1.0, 0.0, 0.0]", "start = [1.4, 0.1, 0.0]", "task 'open' starts against object 'cargo_obstacle'"),
        // In front of its face (1.3), and beside it turned 45 degrees.
        ("start = [-1.0, 0.0, 0.0]", "start = [1.25, 0.0, 0.0]", "starts against object 'cargo_obstacle'"),
        ("start = [-1.0, 0.0, 0.0]", "start = [1.5, 0.35, 0.785]", "starts against object 'cargo_obstacle'"),
        ("target = [0.0, 0.0, 0.3]", "target = [-3.2, -2.6, 2.5]", "apart"),
        ("view = { eye = [-3.2, -2.6, 2.5]", "view = { eye = [-3.2, -2.6, nan]", "finite"),
        // A misspelt kind: the navigator would not steer around it.
        ("kind = \"obstacle\"", "kind = \"obstacles\"", "kind 'obstacles' is none of"),
    ] {
        assert!(good.contains(from), "{from}");
        std::fs::write(&p, good.replace(from, to)).unwrap();
        let e = format!("{:#}", Scene::load(&p, 1.3, None).unwrap_err());
        assert!(e.contains("broken.toml") && e.contains(says), "{to}: {e}");
    }
    // A bad object in a zone not loaded is the scene's error too: `collect` of one
    // zone had taken a scene that `eval` of all refused.
    std::fs::write(&p, good.replace("size = [3.6, 0.68, 0.5]", "size = [0.0, -0.5, nan]")).unwrap();
    let e = format!("{:#}", Scene::load(&p, 1.3, Some("open")).unwrap_err());
    assert!(e.contains("zone 'side' object 'conveyor_belt': size must be positive"), "{e}");
    let side_task = "-1.5707963267948966], direction = [1.0, 0.0], goal_distance = 2.4";
    assert!(good.contains(side_task));
    std::fs::write(&p, good.replace(side_task, "-1.5707963267948966], direction = [1.0, 0.0], goal_distance = 0.0")).unwrap();
    let e = format!("{:#}", Scene::load(&p, 1.3, Some("open")).unwrap_err());
    assert!(e.contains("zone 'side': task needs a direction and a positive goal distance"), "{e}");
}

/// The start check's footprint (`START_FOOTPRINT`) holds both robots standing in their
/// default pose: with the open zone's box at its edge, ahead, behind or beside, nothing
/// touches within 0.2 s; the check's own cases (a start against the box) are refused above.
#[test]
fn a_robot_standing_just_outside_the_start_footprint_touches_nothing() {
    use dldl::sim::scene::START_FOOTPRINT;
    let [ahead, behind, side] = START_FOOTPRINT;
    for r in ["g1", "h1_2"] {
        let h = Robot::by_name(r).unwrap().config.nominal_height;
        // The box spans x 1.3..1.7 H, y -0.2..0.2 H; the robot faces +x, the box at the
        // footprint's edge.
        for (what, x, y) in [("ahead", 1.3 - ahead, 0.0), ("behind", 1.7 + behind, 0.0), ("beside", 1.5, 0.2 + side)] {
            let kinds = touched(r, "open", Some((x * h, y * h, 0.0)), 0.2);
            assert!(kinds.is_empty(), "{r} with the box {what}: {kinds:?}");
        }
    }
}

/// The shipped scene with a 0.4 H square beam, 0.1 H thick, in the open zone at x
/// (zone frame, H) with its bottom at `bottom` H, written to `dir/name.toml`.
fn scene_with_beam(dir: &std::path::Path, name: &str, x: f64, bottom: f64) -> std::path::PathBuf {
    let good = std::fs::read_to_string(default_scene_path()).unwrap();
    let objects = "objects = [\n  { name = \"cargo_obstacle\"";
    assert!(good.contains(objects));
    let beam = format!("objects = [\n  {{ name = \"beam\", kind = \"obstacle\", center = [{x}, 0.0, {}], size = [0.4, 0.4, 0.1] }},\n  {{ name = \"cargo_obstacle\"", bottom + 0.05);
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, good.replace(objects, &beam)).unwrap();
    p
}

/// Overhead, the start must be clear to `START_HEADROOM`: a beam over the open start
/// with its bottom below it is refused, one at it touches neither robot.
#[test]
fn a_beam_over_the_start_is_refused_below_the_headroom_and_clear_at_it() {
    use dldl::sim::scene::START_HEADROOM;
    let dir = tempfile::tempdir().unwrap();
    let with_beam = |bottom: f64| scene_with_beam(dir.path(), &format!("beam-{bottom}"), -1.0, bottom);
    let low = with_beam(START_HEADROOM - 0.02);
    let e = format!("{:#}", Scene::load(&low, 1.3, None).unwrap_err());
    assert!(e.contains("task 'open' starts against object 'beam'"), "{e}");
    let high = with_beam(START_HEADROOM + 1e-6);
    for r in ["g1", "h1_2"] {
        let kinds = touched_in(&high, r, "open", None, 0.2);
        assert!(kinds.is_empty(), "{r} under a beam at {START_HEADROOM} H: {kinds:?}");
    }
}

/// A link touches an object only when it reaches it: rapier also lists contacts up to
/// 2 cm apart (predictive), and those had counted, a beam 1 cm above the head ending
/// every episode under it. The beam stands behind the open start, the robot under it.
#[test]
fn a_beam_a_centimetre_above_the_head_is_not_touched_and_one_into_it_is() {
    let dir = tempfile::tempdir().unwrap();
    for r in ["g1", "h1_2"] {
        let robot = Arc::new(Robot::by_name(r).unwrap());
        let h = robot.config.nominal_height;
        // The head's top, standing there (the reset puts the feet on the floor).
        let mut sim = Sim::at_task(robot.clone(), &default_scene_path(), "open", true, SimParams::default()).unwrap();
        let under = Isometry3::from_parts(Translation3::new(-3.0 * h, 0.0, 0.0), UnitQuaternion::identity());
        sim.reset(&under, &robot.table.q_default).unwrap();
        let top = robot.model.collision_bounds(&sim.state().link_poses).1.z;
        for (gap, touches) in [(0.01, false), (-0.005, true)] {
            let p = scene_with_beam(dir.path(), &format!("{r}-beam{gap}"), -3.0, (top + gap) / h);
            let kinds = touched_in(&p, r, "open", Some((-3.0 * h, 0.0, 0.0)), 0.2);
            assert_eq!(kinds.contains(&"obstacle".to_string()), touches, "{r}, beam {gap} m above the head: {kinds:?}");
        }
    }
}
