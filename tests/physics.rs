//! Physics: standing balance, PD tracking, falls, determinism. Run with `--release`.

use std::sync::Arc;

use dldl::control::stand::run_standing;
use dldl::control::StandController;
use dldl::robot::Robot;
use dldl::sim::{Sim, SimParams};

fn robot(name: &str) -> Arc<Robot> {
    Arc::new(Robot::by_name(name).unwrap())
}

#[test]
fn both_robots_stand_ten_seconds_with_the_balance_loop() {
    for name in ["g1", "h1_2"] {
        let r = robot(name);
        let mut sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
        let ctrl = StandController::new(r);
        let rep = run_standing(&mut sim, &ctrl, 10.0, |_, _, _, _| Ok(())).unwrap();
        assert!(rep.fall.is_none(), "{name}: {rep:?}");
        assert!(rep.height_drift < 0.02, "{name}: drift {} m", rep.height_drift);
        assert!(rep.max_tilt_deg < 3.0, "{name}: tilt {} deg", rep.max_tilt_deg);
        assert!(rep.foot_slide < 0.005, "{name}: slide {} m", rep.foot_slide);
        assert_eq!(rep.non_foot_steps, 0, "{name}");
        let c = sim.contacts();
        assert!(sim.robot.feet.iter().all(|&f| c.on_floor[f]), "{name}: both feet on the floor");
        assert!(c.non_foot.is_empty(), "{name}: {:?}", c.non_foot);
        assert!(!c.points.is_empty(), "{name}: contact points reported");
        let weight: f64 = c.points.iter().map(|p| p.force.z).sum();
        let mg = sim.robot.model.total_mass() * 9.81;
        assert!((weight - mg).abs() / mg < 0.05, "{name}: floor carries {weight} N of {mg} N");
    }
}

#[test]
fn pure_pd_at_the_learned_policy_gains_falls_and_the_fall_is_detected() {
    let r = robot("g1");
    let mut sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
    let q = r.table.q_default.clone();
    let mut fell = None;
    for _ in 0..250 {
        sim.set_targets(&q).unwrap();
        sim.step_control();
        if let Some(f) = sim.fall(&sim.state()) {
            fell = Some((f, sim.time()));
            break;
        }
    }
    let (_, t) = fell.expect("a PD-held G1 without balance tips over within 5 s");
    assert!(t > 0.2, "not at once: {t} s");
    // A blown-up state is a fall too (compared, NaN is neither low nor tilted): the
    // episode ends there instead of stepping on with NaN targets.
    let standing = Sim::new(r, None, SimParams::default()).unwrap().state();
    let mut nan = standing.clone();
    nan.base.translation.z = f64::NAN;
    let sim = Sim::new(robot("g1"), None, SimParams::default()).unwrap();
    assert_eq!(sim.fall(&standing), None);
    assert!(matches!(sim.fall(&nan), Some(dldl::sim::Fall::NotFinite)), "{:?}", sim.fall(&nan));
}

#[test]
fn a_joint_tracks_a_new_target_within_a_second() {
    for (name, joint, target) in [("g1", "left_shoulder_pitch_joint", -0.6), ("h1_2", "torso_joint", 0.3)] {
        let r = robot(name);
        let j = r.model.joint_index(joint).unwrap();
        let mut sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
        let mut ctrl = StandController::new(r);
        ctrl.q_des[j] = target;
        let rep = run_standing(&mut sim, &ctrl, 1.5, |_, _, _, _| Ok(())).unwrap();
        assert!(rep.fall.is_none(), "{name}");
        let q = sim.state().q[j];
        assert!((q - target).abs() < 0.02, "{name} {joint}: {q} vs {target}");
    }
}

#[test]
fn targets_are_clamped_to_limits_and_non_finite_ones_rejected() {
    let r = robot("g1");
    let mut sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
    let mut q = r.table.q_default.clone();
    let knee = r.model.joint_index("left_knee_joint").unwrap();
    q[knee] = 100.0;
    sim.set_targets(&q).unwrap();
    assert_eq!(sim.targets()[knee], r.model.joints[knee].upper);
    let before = sim.targets().to_vec();
    q[knee] = f64::NAN;
    let e = sim.set_targets(&q).unwrap_err().to_string();
    assert!(e.contains("left_knee_joint"), "{e}");
    assert_eq!(sim.targets(), &before[..]);
    assert!(sim.set_targets(&q[..3]).is_err());
    // Resets take the same checks.
    let e = sim.reset(&nalgebra::Isometry3::identity(), &q).unwrap_err().to_string();
    assert!(e.contains("left_knee_joint"), "{e}");
}

#[test]
fn each_robot_steps_with_its_own_solver_substeps_unless_told() {
    // robot.toml `[physics] solver_iterations`: 1 for the G1, 2 for the H1-2.
    for (r, own) in [(robot("g1"), 1), (robot("h1_2"), 2)] {
        let name = &r.config.name;
        assert_eq!(Sim::new(r.clone(), None, SimParams::default()).unwrap().params.iterations, Some(own), "{name}");
        let told = SimParams { iterations: Some(3), ..SimParams::default() };
        assert_eq!(Sim::new(r.clone(), None, told).unwrap().params.iterations, Some(3), "{name}");
    }
}

#[test]
fn bad_physics_settings_are_errors() {
    let r = robot("g1");
    for p in [
        SimParams { dt: 0.003, ..SimParams::default() },
        SimParams { dt: 0.0, ..SimParams::default() },
        SimParams { iterations: Some(0), ..SimParams::default() },
        SimParams { iterations: Some(65), ..SimParams::default() },
        SimParams { control_hz: f64::NAN, ..SimParams::default() },
    ] {
        assert!(Sim::new(r.clone(), None, p).is_err(), "{p:?}");
    }
}

#[test]
fn the_same_inputs_give_the_same_trajectory() {
    let r = robot("h1_2");
    let run = || {
        let mut sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
        let ctrl = StandController::new(r.clone());
        run_standing(&mut sim, &ctrl, 1.0, |_, _, _, _| Ok(())).unwrap();
        sim.state()
    };
    let (a, b) = (run(), run());
    assert_eq!(a.q, b.q);
    assert_eq!(a.base, b.base);
}

/// vendor/rapier3d's mass-matrix assembly skips the Jacobian columns a link doesn't move
/// with. It has to give the published code's bits, on a walk with contacts, for both robots.
#[test]
fn the_patched_mass_matrix_walks_the_same_bits_as_the_published_one() {
    use dldl::eval::Rollout;
    use dldl::sim::{use_mass_matrix, MassMatrix};
    for name in ["g1", "h1_2"] {
        let r = Arc::new(Robot::by_name(name).unwrap().for_walking());
        let run = |m| {
            use_mass_matrix(m);
            let scene = dldl::sim::scene::default_scene_path();
            let mut roll = Rollout::new(&r, &scene, "side", SimParams::default(), 1.5, 7).unwrap();
            let out = roll.run(|_, _| Ok(())).unwrap();
            use_mass_matrix(MassMatrix::Patched);
            (out.survival_steps, roll.ep.sim.state())
        };
        let (dense, patched) = (run(MassMatrix::Dense), run(MassMatrix::Patched));
        assert_eq!(dense.0, patched.0, "{name}");
        assert_eq!(dense.1.q, patched.1.q, "{name}");
        assert_eq!(dense.1.qd, patched.1.qd, "{name}");
        assert_eq!(dense.1.base, patched.1.base, "{name}");
    }
}

#[test]
fn joint_limits_hold_when_a_limp_knee_folds() {
    // Knees without gains: the robot sinks until the knee limit stops it. With a
    // single substep the limit gives more (measured 0.077 rad past it).
    let mut r = Robot::by_name("g1").unwrap();
    let knees: Vec<usize> = ["left_knee_joint", "right_knee_joint"].iter().map(|n| r.model.joint_index(n).unwrap()).collect();
    for &k in &knees {
        r.table.kp[k] = 0.0;
        r.table.kd[k] = 0.0;
    }
    let r = Arc::new(r);
    for (iterations, give) in [(2, 0.03), (1, 0.1)] {
        let mut sim = Sim::new(r.clone(), None, SimParams { iterations: Some(iterations), ..SimParams::default() }).unwrap();
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for _ in 0..150 {
            sim.set_targets(&r.table.q_default).unwrap();
            sim.step_control();
            for &k in &knees {
                let q = sim.state().q[k];
                lo = lo.min(q);
                hi = hi.max(q);
            }
        }
        let j = &r.model.joints[knees[0]];
        assert!(hi > j.upper - 0.3, "{iterations} substeps: the knees folded towards their limit: max {hi}");
        assert!(hi < j.upper + give && lo > j.lower - give, "{iterations} substeps: knee range [{lo}, {hi}] vs limits [{}, {}]", j.lower, j.upper);
    }
}

#[test]
fn a_push_changes_the_robots_momentum_by_its_impulse() {
    let r = robot("g1");
    let mut sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
    let ctrl = StandController::new(r.clone());
    run_standing(&mut sim, &ctrl, 0.5, |_, _, _, _| Ok(())).unwrap();
    let momentum = |s: &dldl::sim::SimState| -> nalgebra::Vector3<f64> {
        r.model.links.iter().zip(&s.link_com_vel).map(|(l, v)| l.inertial.mass * v).sum()
    };
    let before = momentum(&sim.state());
    // 10 N·s sideways over 0.1 s: the floor's friction also acts, so compare loosely.
    sim.push(nalgebra::Vector3::new(0.0, 10.0, 0.0), 0.1).unwrap();
    for _ in 0..5 {
        sim.set_targets(&ctrl.act(&sim.state()).0).unwrap();
        sim.step_control();
    }
    let dp = momentum(&sim.state()) - before;
    assert!(dp.y > 3.0 && dp.y < 10.5, "momentum change {dp:?}");
    assert!(sim.push(nalgebra::Vector3::new(f64::NAN, 0.0, 0.0), 0.1).is_err());
}

#[test]
fn the_observation_matches_its_layout_and_reads_an_upright_robot() {
    use dldl::sim::observation::{action_of_targets, layout, observe, targets_of_action};
    let r = robot("h1_2");
    let sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
    let n = r.model.joints.len();
    let s = observe(&r, &sim.state(), &vec![0.0; n], 0.0);
    let names = layout(&r);
    assert_eq!(s.len(), names.len());
    assert_eq!(s.len(), 11 + 3 * n);
    assert!((s[2] + 1.0).abs() < 1e-9 && s[0].abs() < 1e-9, "gravity along -z of an upright base: {:?}", &s[..3]);
    assert!(s[9..9 + n].iter().all(|v| v.abs() < 1e-6), "starts at the default pose");
    assert_eq!(names[9], format!("q_rel/{}", r.model.joints[0].name));
    assert_eq!((s[s.len() - 2], s[s.len() - 1]), (0.0, 1.0));
    let t: Vec<f64> = r.table.q_default.iter().map(|q| q + 0.1).collect();
    let back = targets_of_action(&r, &action_of_targets(&r, &t));
    assert!(back.iter().zip(&t).all(|(a, b)| (a - b).abs() < 1e-12));
}

/// A reset after steps starts at rest: the state's velocities are the reset's (zero),
/// not the old motion's (the bodies kept theirs until the next step).
#[test]
fn a_reset_after_a_push_reports_no_motion() {
    let r = robot("g1");
    let mut sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
    let start = sim.state().base;
    sim.push(nalgebra::Vector3::new(0.0, 20.0, 0.0), 0.1).unwrap();
    for _ in 0..5 {
        sim.step_control();
    }
    assert!(sim.state().base_linvel.norm() > 0.1, "the push moved the base");
    sim.reset(&start, &r.table.q_default).unwrap();
    let s = sim.state();
    assert_eq!((s.base_linvel.norm(), s.base_angvel.norm()), (0.0, 0.0));
    assert!(s.link_com_vel.iter().all(|v| v.norm() == 0.0), "{:?}", s.link_com_vel);
}

/// The effort limit binds in the physics, not only in the PD law: with its knees
/// allowed 1 N·m the same balance loop that holds the G1 up on the URDF's limits
/// (139 N·m) lets it sink. (At its 0.3 rad crouch the knees need a few N·m: at 2 N·m
/// it falls, at 5 it stands, measured when this test was written.)
#[test]
fn knees_limited_below_the_robots_weight_cannot_hold_it_up() {
    let full = robot("g1");
    let knees: Vec<usize> = full.model.joints.iter().enumerate().filter(|(_, j)| j.name.contains("knee")).map(|(i, _)| i).collect();
    assert_eq!(knees.len(), 2);
    let mut weak = (*full).clone();
    for &k in &knees {
        assert!(weak.model.joints[k].effort > 100.0, "the URDF's knee limit");
        weak.model.joints[k].effort = 1.0;
    }
    let sag = |r: Arc<Robot>| {
        let mut sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
        let start = sim.state().base.translation.z;
        let ctrl = StandController::new(r);
        let mut lowest = start;
        let rep = run_standing(&mut sim, &ctrl, 2.0, |_, s, _, _| {
            lowest = lowest.min(s.base.translation.z);
            Ok(())
        })
        .unwrap();
        (start - lowest, rep.fall.is_some())
    };
    let (sank, fell) = sag(full);
    assert!(sank < 0.02 && !fell, "on the URDF's limits: sank {sank} m, fell {fell}");
    let (sank, fell) = sag(Arc::new(weak));
    assert!(sank > 0.1 && fell, "knees at 1 N·m: sank {sank} m, fell {fell}");
}
