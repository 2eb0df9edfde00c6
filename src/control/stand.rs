//! Standing balance: DCM feedback places the centre of pressure, the floor's
//! reaction is split between the feet at that CoP, and the quasi-static torques
//! that hold the body there are folded into the PD targets (ankle strategy with
//! gravity feed-forward).

use std::sync::Arc;

use nalgebra::{Isometry3, UnitQuaternion, Vector2, Vector3};

use super::statics::{floor_forces, left_share, sole_centre, Feedforward, Measured, Reaction};
use crate::robot::Robot;
use crate::sim::SimState;

#[derive(Clone, Copy, Debug)]
pub struct StandParams {
    /// CoP = DCM + k (DCM - reference): k > 0 pushes the DCM back to the reference.
    pub k_dcm: f64,
    /// The CoP stays this far inside each sole (m).
    pub cop_margin: f64,
}

impl Default for StandParams {
    fn default() -> Self {
        Self { k_dcm: 1.0, cop_margin: 0.01 }
    }
}

/// What the balance loop computed this step (for logging).
#[derive(Clone, Debug)]
pub struct BalanceInfo {
    pub com: Vector3<f64>,
    pub dcm: Vector2<f64>,
    pub cop: Vector2<f64>,
    /// Share of the weight on the left foot.
    pub left_share: f64,
}

pub struct StandController {
    robot: Arc<Robot>,
    feedforward: Feedforward,
    pub params: StandParams,
    /// Posture to hold (rad, joint order).
    pub q_des: Vec<f64>,
}

impl StandController {
    pub fn new(robot: Arc<Robot>) -> Self {
        let feedforward = Feedforward::new(&robot);
        let q_des = robot.table.q_default.clone();
        Self { robot, feedforward, params: StandParams::default(), q_des }
    }

    /// Joint targets for this control step.
    pub fn act(&self, state: &SimState) -> (Vec<f64>, BalanceInfo) {
        let robot = &self.robot;
        let model = &robot.model;
        let m = Measured::of(robot, state);
        let (cl, cr) = (m.soles[0].xy(), m.soles[1].xy());
        let reference = (cl + cr) / 2.0;
        let cop = m.dcm + self.params.k_dcm * (m.dcm - reference);

        // Weight share along the line between the feet; the rest of the CoP offset goes to both.
        let share = left_share(cop, cl, cr);
        let (_, _, yaw) = state.base.rotation.euler_angles();
        let upright = Isometry3::from_parts(state.base.translation, UnitQuaternion::from_euler_angles(0.0, 0.0, yaw));
        let virtual_poses = model.forward_kinematics(&upright, &self.q_des);
        let margin = self.params.cop_margin;
        let reaction = |point| Reaction { point, left_share: share, margin, lipm: None };
        let posture = floor_forces(robot, state, &m, &virtual_poses, &reaction(m.com.xy()));
        let at_cop = floor_forces(robot, state, &m, &virtual_poses, &reaction(cop));
        let targets = self.feedforward.targets(robot, &self.q_des, &virtual_poses, &posture, &at_cop);
        (targets, BalanceInfo { com: m.com, dcm: m.dcm, cop, left_share: share })
    }
}

/// How well the robot stood.
#[derive(Clone, Debug)]
pub struct StandReport {
    pub seconds: f64,
    /// Largest |base height - initial base height| (m).
    pub height_drift: f64,
    /// Largest base tilt from upright (degrees).
    pub max_tilt_deg: f64,
    /// Largest horizontal displacement of either sole from where it started (m).
    pub foot_slide: f64,
    pub fall: Option<crate::sim::Fall>,
    /// Control steps with a non-foot link touching the floor or scene.
    pub non_foot_steps: usize,
}

/// A run length must be a positive number of seconds, at most [`MAX_SECONDS`].
pub fn check_duration(seconds: f64) -> anyhow::Result<()> {
    if !(seconds.is_finite() && seconds > 0.0) {
        anyhow::bail!("duration {} s must be a positive, finite number of seconds", crate::sim::readable(seconds));
    }
    // Episodes hold their steps in memory: a typo of 1e12 s must not ask for petabytes.
    if seconds > MAX_SECONDS {
        anyhow::bail!("duration {} s is over a day ({MAX_SECONDS} s), the longest this runs", crate::sim::readable(seconds));
    }
    Ok(())
}

/// The longest episode or run (s).
pub const MAX_SECONDS: f64 = 86_400.0;

/// Runs the balance loop for `seconds` from the sim's current state; `on_step` sees
/// every control step (for logging). This is the loop `record` and `stand` share.
pub fn run_standing(
    sim: &mut crate::sim::Sim,
    ctrl: &StandController,
    seconds: f64,
    mut on_step: impl FnMut(u64, &SimState, &crate::sim::Contacts, &BalanceInfo) -> anyhow::Result<()>,
) -> anyhow::Result<StandReport> {
    let steps = crate::control::episode::control_steps(seconds, sim.params.control_hz)?;
    let centre = sole_centre(&sim.robot);
    let feet = sim.robot.feet;
    let start = sim.state();
    let z0 = start.base.translation.z;
    let feet0: Vec<Vector3<f64>> = feet.iter().map(|&f| (start.link_poses[f] * centre).coords).collect();
    let mut report = StandReport { seconds, height_drift: 0.0, max_tilt_deg: 0.0, foot_slide: 0.0, fall: None, non_foot_steps: 0 };
    for step in 0..steps {
        let state = sim.state();
        let (targets, info) = ctrl.act(&state);
        sim.set_targets(&targets)?;
        let contacts = sim.step_control().clone();
        let state = sim.state();
        on_step(step + 1, &state, &contacts, &info)?;
        report.height_drift = report.height_drift.max((state.base.translation.z - z0).abs());
        report.max_tilt_deg = report.max_tilt_deg.max(crate::sim::tilt_degrees(&state.base));
        for (k, &f) in feet.iter().enumerate() {
            let d = (state.link_poses[f] * centre).coords - feet0[k];
            report.foot_slide = report.foot_slide.max(d.xy().norm());
        }
        let (scene_contact, fall) = sim.step_outcome(&state, &contacts);
        report.non_foot_steps += usize::from(scene_contact);
        if let Some(f) = fall {
            report.fall = Some(f);
            report.seconds = state.time;
            break;
        }
    }
    Ok(report)
}
