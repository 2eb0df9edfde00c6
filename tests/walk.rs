//! The walking controller's interface (issue 3 is still open: no walking claims here).

use std::sync::Arc;

use dldl::control::walk::{GaitStyle, Walker};
use dldl::robot::Robot;
use dldl::sim::{Sim, SimParams};

#[test]
fn bad_gait_styles_are_rejected() {
    let r = Arc::new(Robot::by_name("g1").unwrap());
    let sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
    for bad in [
        GaitStyle { step_duration: 0.0, ..GaitStyle::in_place(&r) },
        GaitStyle { double_support: 0.9, ..GaitStyle::in_place(&r) },
        GaitStyle { step_length: f64::NAN, ..GaitStyle::in_place(&r) },
    ] {
        assert!(Walker::new(r.clone(), &sim.state(), bad, 0.02).is_err(), "{bad:?}");
    }
}

#[test]
fn the_walker_alternates_stance_on_schedule_and_plans_footholds_on_the_swing_side() {
    let r = Arc::new(Robot::by_name("g1").unwrap());
    let mut sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
    let style = GaitStyle::forward(&r, 0.1);
    let mut w = Walker::new(r.clone(), &sim.state(), style, 0.02).unwrap();
    let per_step = (style.step_duration / 0.02).round() as usize;
    let mut stances = Vec::new();
    for i in 0..3 * per_step {
        let state = sim.state();
        let (t, info, _) = w.act(&state);
        assert!(t.iter().all(|q| q.is_finite()) && info.dcm.iter().all(|v| v.is_finite()));
        if i % per_step == per_step / 2 {
            // Mid-step: who stands, and where the swing foot is going relative to the stance foot.
            let stance_y = state.link_poses[r.feet[info.stance.unwrap_or(1)]].translation.y;
            stances.push((info.stance, info.footholds[0].y - stance_y));
        }
        sim.set_targets(&t).unwrap();
        sim.step_control();
    }
    assert_eq!(stances.iter().map(|s| s.0).collect::<Vec<_>>(), vec![None, Some(1), Some(0)]);
    // Standing on the right foot the left one lands to its left, and vice versa.
    assert!(stances[1].1 > 0.05 && stances[2].1 < -0.05, "{stances:?}");
}

/// Walks `seconds` on flat floor; returns (fell at, mean forward speed).
fn walk(robot: &str, speed: f64, seconds: f64) -> (Option<f64>, f64) {
    let r = Arc::new(Robot::by_name(robot).unwrap().for_walking());
    let mut sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
    let mut w = Walker::new(r.clone(), &sim.state(), GaitStyle::forward(&r, speed), 0.02).unwrap();
    let x0 = sim.state().base.translation.x;
    for _ in 0..(seconds * 50.0) as usize {
        let (t, _, _) = w.act(&sim.state());
        sim.set_targets(&t).unwrap();
        sim.step_control();
        if sim.fall(&sim.state()).is_some() {
            return (Some(sim.time()), 0.0);
        }
    }
    (None, (sim.state().base.translation.x - x0) / sim.time())
}

#[test]
fn both_robots_walk_forward_at_their_speed_on_flat_floor() {
    for (robot, speed) in [("g1", 0.3), ("h1_2", 0.4)] {
        let (fell, v) = walk(robot, speed, 10.0);
        assert!(fell.is_none(), "{robot} fell at {fell:?} s");
        assert!((v - speed).abs() < 0.15 * speed, "{robot}: {v} m/s for {speed}");
    }
}

#[test]
fn the_acceptance_harness_runs_seeds_and_g1_survives_a_small_push() {
    use dldl::control::check::{run_scenario, scenarios};
    let r = Arc::new(Robot::by_name("g1").unwrap().for_walking());
    let sc = scenarios(&r).into_iter().find(|s| s.name.starts_with("push 5 ")).unwrap();
    let out = run_scenario(&r, &sc, 2, SimParams::default()).unwrap();
    assert_eq!(out.len(), 2);
    assert!(out.iter().all(|o| !o.fell && o.contact_steps == 0), "{out:?}");
    assert!(out.iter().all(|o| (o.velocity.x - 0.3).abs() < 0.15 * 0.3), "{out:?}");
    // Different seeds perturb differently.
    assert_ne!(out[0].velocity, out[1].velocity);
}
