//! The walking controller: its interface, the episode step every loop shares, and forward walking.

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

/// The walker's achieved velocity (what the lab and `record` plot against the
/// command) is the base's own travel: at each touchdown, the distance the base moved
/// since the one before over the step's duration, in the heading frame (so its length
/// is that of the world-frame travel).
#[test]
fn the_achieved_velocity_is_the_base_travel_between_touchdowns() {
    let r = Arc::new(Robot::by_name("g1").unwrap().for_walking());
    let mut sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
    let style = GaitStyle::forward(&r, 0.3);
    let mut w = Walker::new(r.clone(), &sim.state(), style, 0.02).unwrap();
    let mut touchdowns = vec![];
    let mut last = w.achieved_velocity();
    for _ in 0..250 {
        let state = sim.state();
        let (t, _, _) = w.act(&state);
        if w.achieved_velocity() != last {
            last = w.achieved_velocity();
            touchdowns.push((sim.time(), state.base.translation.vector.xy(), last));
        }
        sim.set_targets(&t).unwrap();
        sim.step_control();
    }
    assert!(sim.fall(&sim.state()).is_none());
    assert!(touchdowns.len() >= 8, "{} touchdowns in 5 s", touchdowns.len());
    for pair in touchdowns.windows(2) {
        let ((t0, p0, _), (t1, p1, v)) = (pair[0], pair[1]);
        assert!((t1 - t0 - style.step_duration).abs() < 0.021, "touchdowns {t0} and {t1} s, steps of {} s", style.step_duration);
        let travel = (p1 - p0).norm() / style.step_duration;
        assert!((v.norm() - travel).abs() < 1e-9, "achieved {v:?} against the base's {travel} m/s");
        assert!(v.x > 0.0 && v.y.abs() < v.x, "forward: {v:?}");
    }
    // Over the late steps, about the commanded speed.
    let late: Vec<f64> = touchdowns[touchdowns.len() - 4..].iter().map(|t| t.2.x).collect();
    let mean = late.iter().sum::<f64>() / late.len() as f64;
    assert!((mean - 0.3).abs() < 0.06, "late touchdowns at {late:?} m/s");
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

/// Phi in the warehouse's zones (README: it "side-steps the corridor, sneaks under the
/// shutter, steers around the box"): each scenario, two seeds, reaches its goal
/// untouched and standing.
#[test]
fn the_g1_side_steps_the_corridor_sneaks_under_the_shutter_and_walks_round_the_box() {
    use dldl::control::check::{run_scenario, scenarios};
    let r = Arc::new(Robot::by_name("g1").unwrap().for_walking());
    let all = scenarios(&r);
    for prefix in ["side-step", "sneak", "forward"] {
        let sc = all.iter().find(|s| s.name.starts_with(prefix)).unwrap();
        let out = run_scenario(&r, sc, 2, SimParams::default()).unwrap();
        assert!(out.iter().all(|o| !o.fell && o.contact_steps == 0 && o.reached_goal), "{}: {out:?}", sc.name);
    }
}

#[test]
fn sampled_styles_stay_in_the_documented_ranges_and_overrides_are_checked() {
    use rand::SeedableRng;
    for name in ["g1", "h1_2"] {
        let r = Robot::by_name(name).unwrap();
        let ranges = &r.config.gait;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let styles: Vec<GaitStyle> = (0..200).map(|_| GaitStyle::sample(ranges, &mut rng)).collect();
        for s in &styles {
            s.check_in(ranges).unwrap();
            s.validate().unwrap();
        }
        // The draws cover each range (not stuck at one end) and half keep lateral/turn at zero.
        for (k, (pname, [lo, hi])) in ranges.named().iter().enumerate() {
            let v: Vec<f64> = styles.iter().map(|s| s.to_array()[k]).collect();
            let (min, max) = v.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(*x), b.max(*x)));
            assert!(min < lo + 0.2 * (hi - lo) && max > hi - 0.2 * (hi - lo), "{name} {pname}: [{min}, {max}]");
        }
        // Lateral speed and turn rate are each zero in about half the draws, both in a quarter.
        let straight = styles.iter().filter(|s| s.lateral_speed == 0.0).count();
        let no_turn = styles.iter().filter(|s| s.turn_rate == 0.0).count();
        let neither = styles.iter().filter(|s| s.lateral_speed == 0.0 && s.turn_rate == 0.0).count();
        assert!((60..140).contains(&straight) && (60..140).contains(&no_turn) && (25..75).contains(&neither), "{straight} {no_turn} {neither}");
    }
    let r = Robot::by_name("g1").unwrap();
    let s = GaitStyle::in_place(&r).with_overrides("body_height=0.1, step_duration=0.45").unwrap();
    assert_eq!((s.body_height, s.step_duration), (0.1, 0.45));
    let e = GaitStyle::in_place(&r).with_overrides("crouch=0.1").unwrap_err().to_string();
    assert!(e.contains("unknown style parameter 'crouch'"), "{e}");
    let e = GaitStyle::in_place(&r).with_overrides("step_duration=0.01").unwrap_err().to_string();
    assert!(e.contains("gait style out of range: step_duration = 0.01 must be over 0.1 s"), "{e}");
    let e = GaitStyle::in_place(&r).with_overrides("body_height=0.2, body_height=0.1").unwrap_err().to_string();
    assert!(e.contains("style parameter body_height given twice"), "{e}");
    let e = GaitStyle { turn_rate: 2.0, ..GaitStyle::in_place(&r) }.check_in(&r.config.gait).unwrap_err().to_string();
    assert!(e.contains("turn_rate = 2 outside"), "{e}");
}

#[test]
fn an_episode_step_executes_phi_observes_the_gait_clock_and_scores_the_task_reward() {
    use dldl::control::episode::{Episode, Ending, Reward};
    use dldl::sim::observation::action_of_targets;
    let r = Arc::new(Robot::by_name("g1").unwrap().for_walking());
    let sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
    let mut ep = Episode::new(sim, GaitStyle::forward(&r, 0.3), nalgebra::Vector2::x(), 0.5).unwrap();
    let n = r.model.joints.len();
    let mut last_phase = 0.0;
    for i in 0..25 {
        let phase = ep.walker.gait_phase();
        let obs = ep.observation().to_vec();
        // The observation ends with the gait clock the walker is at.
        assert!((obs[obs.len() - 2] - phase.sin()).abs() < 1e-12 && (obs[obs.len() - 1] - phase.cos()).abs() < 1e-12);
        let step = ep.step(|o, mu| {
            assert_eq!(o, &obs[..]);
            mu.to_vec()
        })
        .unwrap();
        // Phi's mean executed as is (inside the limits), and the next observation is built from it.
        assert_eq!(step.action.len(), n);
        let clamped: Vec<f64> = dldl::sim::observation::targets_of_action(&r, &step.mu_phi).iter().zip(&r.model.joints).map(|(t, j)| t.clamp(j.lower, j.upper)).collect();
        let max_diff = step.action.iter().zip(action_of_targets(&r, &clamped)).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(max_diff < 1e-9, "{max_diff}");
        // The next observation, part by part (base frame first, 9 components): joint
        // positions from the default pose, velocities, this action, the walker's clock.
        let (next, st) = (&step.next_obs, &step.state);
        assert_eq!(next.len(), 11 + 3 * n);
        let from_default: Vec<f64> = st.q.iter().zip(&r.table.q_default).map(|(q, d)| q - d).collect();
        assert_eq!(&next[9..9 + n], &from_default[..]);
        assert_eq!(&next[9 + n..9 + 2 * n], &st.qd[..]);
        assert_eq!(&next[9 + 2 * n..9 + 3 * n], &step.action[..]);
        let clock = ep.walker.gait_phase();
        assert_eq!(&next[9 + 3 * n..], &[clock.sin(), clock.cos()]);
        // Gravity in the base frame: a unit vector, pointing down for a standing robot.
        let g = nalgebra::Vector3::new(next[0], next[1], next[2]);
        assert!((g.norm() - 1.0).abs() < 1e-9 && g.z < -0.9, "{g:?}");
        // The sim holds the clamped targets the action stands for.
        let held = ep.sim.targets().iter().zip(&clamped).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(held < 1e-9, "{held}");
        assert!(step.reward.is_finite());
        assert_eq!(step.ending.is_some(), i == 24, "{:?}", step.ending);
        if i == 24 {
            assert_eq!(step.ending, Some(Ending::TimeLimit));
        }
        last_phase = phase;
    }
    assert!(last_phase > 0.0, "the gait clock advanced");
    assert!(ep.step(|_, mu| mu.to_vec()).is_err(), "stepping past the end is an error");
    // The reward formula on hand-computed values: cap 0.1 H/s, energy 1e-3 per W.
    let rw = Reward::for_robot(&r);
    let cap = 0.1 * r.config.nominal_height;
    assert!((rw.of(cap / 2.0, 100.0, false) - (1.0 + 0.5 - 0.1)).abs() < 1e-12);
    assert!((rw.of(3.0 * cap, 0.0, true) - (1.0 + 1.0 - 1.0)).abs() < 1e-12);
    // A chooser returning garbage is refused before it reaches the physics.
    let sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
    let mut ep = Episode::new(sim, GaitStyle::in_place(&r), nalgebra::Vector2::x(), 1.0).unwrap();
    let before = ep.sim.targets().to_vec();
    assert!(ep.step(|_, mu| mu.iter().map(|_| f64::NAN).collect()).is_err());
    assert_eq!(ep.sim.targets(), &before[..]);
}

#[test]
fn the_style_sweep_is_the_same_whatever_the_thread_count() {
    use dldl::control::check::run_sweep;
    let r = Arc::new(Robot::by_name("g1").unwrap().for_walking());
    let on = |threads| rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| run_sweep(&r, 2, 1.0, 5, SimParams::default()).unwrap());
    let (a, b) = (on(1), on(2));
    assert_eq!(a.len(), 2);
    assert_ne!(a[0].style, a[1].style);
    assert_eq!(b.len(), a.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!((x.style, x.fell_at, x.velocity), (y.style, y.fell_at, y.velocity));
    }
}

#[test]
fn the_g1_recovers_from_a_15_ns_push_and_turns_360_degrees_in_place() {
    use dldl::control::check::{run_scenario, scenarios};
    let r = Arc::new(Robot::by_name("g1").unwrap().for_walking());
    let all = scenarios(&r);
    let push = all.iter().find(|s| s.name.starts_with("push 15 ")).unwrap();
    let out = run_scenario(&r, push, 2, SimParams::default()).unwrap();
    assert!(out.iter().all(|o| !o.fell && o.contact_steps == 0), "{out:?}");
    // The push is really given: twice as hard fells it (README: 30 N·s survives 0 of 5).
    let hard = all.iter().find(|s| s.name.starts_with("push 30 ")).unwrap();
    let out = run_scenario(&r, hard, 1, SimParams::default()).unwrap();
    assert!(out[0].fell, "a 30 N·s push did not fell the G1: {out:?}");
    let turn = all.iter().find(|s| s.name.starts_with("turn 360")).unwrap();
    let out = run_scenario(&r, turn, 1, SimParams::default()).unwrap();
    assert!(!out[0].fell && out[0].turned >= 2.0 * std::f64::consts::PI, "{out:?}");
}
