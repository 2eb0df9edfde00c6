//! Standing balance: DCM feedback places the centre of pressure, the floor's
//! reaction is split between the feet at that CoP, and the quasi-static torques
//! that hold the body there are folded into the PD targets (ankle strategy with
//! gravity feed-forward).

use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Vector2, Vector3};

use super::statics::{PointForce, Statics};
use crate::robot::Robot;
use crate::sim::{SimState, GRAVITY};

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
    statics: Statics,
    pub params: StandParams,
    /// Posture to hold (rad, joint order).
    pub q_des: Vec<f64>,
    /// Joints that move a foot directly (the foot's joint and its parent's): the ankles.
    ankle: Vec<bool>,
}

impl StandController {
    pub fn new(robot: Arc<Robot>) -> Self {
        let statics = Statics::new(&robot.model);
        let q_des = robot.table.q_default.clone();
        let model = &robot.model;
        let mut ankle = vec![false; model.joints.len()];
        for &foot in &robot.feet {
            let mut link = foot;
            for _ in 0..2 {
                if let (Some(j), Some(parent)) = (model.links[link].joint, model.links[link].parent) {
                    ankle[j] = true;
                    link = parent;
                }
            }
        }
        Self { robot, statics, params: StandParams::default(), q_des, ankle }
    }

    /// Joint targets for this control step.
    pub fn act(&self, state: &SimState) -> (Vec<f64>, BalanceInfo) {
        let robot = &self.robot;
        let model = &robot.model;
        let sole = &robot.config.sole;
        let mass = model.total_mass();
        let poses = &state.link_poses;

        let com = model.com(poses);
        let vcom = model.links.iter().zip(&state.link_com_vel).map(|(l, v)| l.inertial.mass * v).sum::<Vector3<f64>>() / mass;
        let sole_centre = Point3::new((sole.x[0] + sole.x[1]) / 2.0, 0.0, sole.bottom);
        let feet: Vec<Vector3<f64>> = robot.feet.iter().map(|&f| (poses[f] * sole_centre).coords).collect();
        let floor_z = (feet[0].z + feet[1].z) / 2.0;
        let omega = (GRAVITY / (com.z - floor_z).max(0.1)).sqrt();
        let xy = |v: &Vector3<f64>| Vector2::new(v.x, v.y);
        let dcm = xy(&com) + xy(&vcom) / omega;
        let reference = (xy(&feet[0]) + xy(&feet[1])) / 2.0;
        let cop = dcm + self.params.k_dcm * (dcm - reference);

        // Weight share along the line between the feet; the rest of the CoP offset goes to both.
        let (cl, cr) = (xy(&feet[0]), xy(&feet[1]));
        let d = cl - cr;
        let left_share = ((cop - cr).dot(&d) / d.norm_squared().max(1e-9)).clamp(0.0, 1.0);
        let offset = cop - (cr + left_share * d);
        // Torques are evaluated at the desired posture with the base upright (gravity
        // compensation at q_des): feeding back the measured posture through the
        // feed-forward destabilises the heavy H1-2 trunk at a 50 Hz control rate.
        let (_, _, yaw) = state.base.rotation.euler_angles();
        let upright = Isometry3::from_parts(state.base.translation, nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, yaw));
        let virtual_poses = model.forward_kinematics(&upright, &self.q_des);
        // The floor force at the commanded CoP drives the ankles only (ankle strategy);
        // every other joint gets the torque for the force under the CoM, i.e. it just
        // holds the posture. Giving the hips the CoP shift too rocks the trunk on them.
        let com_offset = xy(&com) - (cr + left_share * d);
        let forces_at = |off: Vector2<f64>| -> Vec<PointForce> {
            robot
                .feet
                .iter()
                .enumerate()
                .map(|(k, &foot)| {
                    let share = if k == 0 { left_share } else { 1.0 - left_share };
                    let target = Vector3::new(feet[k].x + off.x, feet[k].y + off.y, feet[k].z);
                    let local = sole_point(&poses[foot], &target, sole.x, sole.half_width, sole.bottom, self.params.cop_margin);
                    PointForce { link: foot, point: (virtual_poses[foot] * local).coords, force: Vector3::new(0.0, 0.0, share * mass * GRAVITY) }
                })
                .collect()
        };
        let tau_posture = self.statics.joint_torques(model, &virtual_poses, &forces_at(com_offset));
        let tau_cop = self.statics.joint_torques(model, &virtual_poses, &forces_at(offset));
        let tau: Vec<f64> =
            (0..model.joints.len()).map(|j| if self.ankle[j] { tau_cop[j] } else { tau_posture[j] }).collect();
        let targets = self
            .q_des
            .iter()
            .zip(&tau)
            .zip(&robot.table.kp)
            .zip(&model.joints)
            .map(|(((q, t), kp), j)| if *kp > 0.0 { (q + t / kp).clamp(j.lower, j.upper) } else { *q })
            .collect();
        (targets, BalanceInfo { com, dcm, cop, left_share })
    }
}

/// A world point projected into a sole's rectangle (shrunk by `margin`) on its
/// underside, in foot coordinates.
fn sole_point(foot: &Isometry3<f64>, p: &Vector3<f64>, x: [f64; 2], half_width: f64, bottom: f64, margin: f64) -> Point3<f64> {
    let local = foot.inverse_transform_point(&Point3::from(*p));
    let cx = local.x.clamp(x[0] + margin, x[1] - margin);
    let cy = local.y.clamp(-half_width + margin, half_width - margin);
    Point3::new(cx, cy, bottom)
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

/// Runs the balance loop for `seconds` from the sim's current state; `on_step` sees
/// every control step (for logging). This is the loop `record` and `stand` share.
pub fn run_standing(
    sim: &mut crate::sim::Sim,
    ctrl: &StandController,
    seconds: f64,
    mut on_step: impl FnMut(u64, &SimState, &crate::sim::Contacts, &BalanceInfo) -> anyhow::Result<()>,
) -> anyhow::Result<StandReport> {
    let steps = (seconds * sim.params.control_hz).round() as u64;
    let sole = &sim.robot.config.sole;
    let centre = Point3::new((sole.x[0] + sole.x[1]) / 2.0, 0.0, sole.bottom);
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
        if contacts.non_foot_with_scene() {
            report.non_foot_steps += 1;
        }
        if let Some(f) = sim.fall(&state) {
            report.fall = Some(f);
            report.seconds = state.time;
            break;
        }
    }
    Ok(report)
}
