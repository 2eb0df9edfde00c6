//! The observation vector s of DESIGN.md §3: proprioception in the base frame.
//! One function builds it for collection, evaluation, recording and the lab.

use nalgebra::Vector3;

use super::SimState;
use crate::robot::Robot;

/// Action convention (unitree_rl_gym): a = (q* - q_default) / ACTION_SCALE.
pub const ACTION_SCALE: f64 = 0.25;

/// Names of every component of the observation, in order.
pub fn layout(robot: &Robot) -> Vec<String> {
    let mut names = Vec::new();
    for part in ["gravity", "angvel", "linvel"] {
        for axis in ["x", "y", "z"] {
            names.push(format!("base_{part}_{axis}"));
        }
    }
    let joints = &robot.model.joints;
    names.extend(joints.iter().map(|j| format!("q_rel/{}", j.name)));
    names.extend(joints.iter().map(|j| format!("qd/{}", j.name)));
    names.extend(joints.iter().map(|j| format!("prev_action/{}", j.name)));
    names.push("clock_sin".into());
    names.push("clock_cos".into());
    names
}

/// Joint targets (rad) -> action.
pub fn action_of_targets(robot: &Robot, targets: &[f64]) -> Vec<f64> {
    targets.iter().zip(&robot.table.q_default).map(|(t, d)| (t - d) / ACTION_SCALE).collect()
}

/// The joint limits in action units (lower, upper): where the fused execution falls back.
pub fn action_limits(robot: &Robot) -> (Vec<f64>, Vec<f64>) {
    let joints = &robot.model.joints;
    let lower = action_of_targets(robot, &joints.iter().map(|j| j.lower).collect::<Vec<_>>());
    let upper = action_of_targets(robot, &joints.iter().map(|j| j.upper).collect::<Vec<_>>());
    (lower, upper)
}

/// Action -> joint targets (rad).
pub fn targets_of_action(robot: &Robot, action: &[f64]) -> Vec<f64> {
    action.iter().zip(&robot.table.q_default).map(|(a, d)| d + a * ACTION_SCALE).collect()
}

/// s = [projected gravity, base angular velocity, base linear velocity (base frame),
/// q - q_default, qd, previous action, sin/cos of the gait phase (rad)].
pub fn observe(robot: &Robot, state: &SimState, prev_action: &[f64], gait_phase: f64) -> Vec<f64> {
    let inv = state.base.rotation.inverse();
    assemble(robot, &(inv * Vector3::new(0.0, 0.0, -1.0)), &(inv * state.base_angvel), &(inv * state.base_linvel), &state.q, &state.qd, prev_action, gait_phase)
}

/// The observation from its parts, already in the base frame: the one place its
/// order is written (simulation and imported real-robot logs both use it).
#[allow(clippy::too_many_arguments)]
pub fn assemble(robot: &Robot, gravity: &Vector3<f64>, angvel: &Vector3<f64>, linvel: &Vector3<f64>, q: &[f64], qd: &[f64], prev_action: &[f64], gait_phase: f64) -> Vec<f64> {
    let mut s = Vec::with_capacity(11 + 3 * q.len());
    s.extend(gravity.iter().chain(angvel.iter()).chain(linvel.iter()));
    s.extend(q.iter().zip(&robot.table.q_default).map(|(q, d)| q - d));
    s.extend(qd);
    s.extend(prev_action);
    s.push(gait_phase.sin());
    s.push(gait_phase.cos());
    s
}
