//! The baseline walking controller Phi (Sec. III-D): a DCM walker.
//!
//! STATUS: work in progress for issue 3. With `Robot::for_walking` gains (robot.toml
//! `[walking]`) it walks forward on flat floor (G1 0.3 m/s, H1-2 0.4 m/s; tested) and
//! `dldl check-controller` measures the scenarios; see README for the table.
//! Open: side-stepping without touching the corridor, sneaking, turning in place,
//! pushes above 10 N·s (G1), H1-2 steering around the box, the style sweep.
//! Capture-point stepping (`k_step` > 0) made the in-place gait drift forward
//! 0.05-0.15 m/s, so it is off.
//!
//! Each step the CoP sits on the stance sole; the DCM reference comes from the next
//! three footholds (Englsberger's backward recursion, ending at rest), the CoM
//! reference from integrating the LIPM towards it. Feedback: the CoP moves with the
//! DCM error (ankle torque, as in standing) and the swing foot lands where the
//! error says it must (capture-point stepping; off by default, see STATUS). Pelvis and feet poses go through
//! the leg IK; the quasi-static torques of the desired posture are folded into the
//! PD targets. DCM rather than ZMP preview: the plan is closed-form per step, so a
//! foothold moved by feedback re-plans at no cost.

use std::f64::consts::PI;
use std::sync::Arc;

use anyhow::{bail, Result};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector2, Vector3};

use super::statics::{floor_forces, left_share, Feedforward, Measured, Reaction};
use crate::robot::kinematics::{Chain, IkOptions};
use crate::robot::Robot;
use crate::sim::{tilt_degrees, SimState};

/// How the robot walks. Speeds follow from the style: forward speed is
/// `step_length / step_duration`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GaitStyle {
    /// Forward advance per step (m; negative walks backwards).
    pub step_length: f64,
    /// Lateral distance between the feet centres (m).
    pub stance_width: f64,
    /// Swing apex above the floor (m).
    pub step_height: f64,
    /// Crouch: pelvis lowered this much below its standing height (m).
    pub body_height: f64,
    /// Forward lean of the pelvis (rad).
    pub torso_pitch: f64,
    /// Shoulder-pitch swing amplitude (rad).
    pub arm_swing: f64,
    /// Sideways speed (m/s, + left).
    pub lateral_speed: f64,
    /// Yaw rate (rad/s, + left).
    pub turn_rate: f64,
    /// Duration of one step (s).
    pub step_duration: f64,
    /// Fraction of each step with both feet down.
    pub double_support: f64,
}

impl GaitStyle {
    /// Stepping in place with the robot's own stance.
    pub fn in_place(robot: &Robot) -> Self {
        let h = robot.config.nominal_height;
        Self {
            step_length: 0.0,
            stance_width: robot_stance_width(robot),
            step_height: 0.05 * h,
            body_height: 0.03 * h,
            torso_pitch: 0.0,
            arm_swing: 0.0,
            lateral_speed: 0.0,
            turn_rate: 0.0,
            step_duration: 0.4 + 0.1 * (h - 1.3),
            double_support: 0.2,
        }
    }

    /// Forward walking at `speed` m/s.
    pub fn forward(robot: &Robot, speed: f64) -> Self {
        let s = Self::in_place(robot);
        Self { step_length: speed * s.step_duration, arm_swing: 0.2, ..s }
    }

    pub fn validate(&self) -> Result<()> {
        let finite = [
            self.step_length,
            self.stance_width,
            self.step_height,
            self.body_height,
            self.torso_pitch,
            self.arm_swing,
            self.lateral_speed,
            self.turn_rate,
            self.step_duration,
            self.double_support,
        ];
        if !finite.iter().all(|v| v.is_finite()) {
            bail!("gait style has a non-finite parameter: {self:?}");
        }
        if !(self.step_duration > 0.1 && (0.0..0.8).contains(&self.double_support) && self.stance_width > 0.0 && self.step_height >= 0.0) {
            bail!("gait style out of range: {self:?}");
        }
        Ok(())
    }
}

/// Distance between the sole centres in the default pose.
fn robot_stance_width(robot: &Robot) -> f64 {
    let poses = robot.model.forward_kinematics(&Isometry3::identity(), &robot.table.q_default);
    let c = super::statics::sole_centre(robot);
    ((poses[robot.feet[0]] * c).y - (poses[robot.feet[1]] * c).y).abs()
}

#[derive(Clone, Copy, Debug)]
pub struct WalkParams {
    /// CoP = p + (1 + k / omega) (DCM - DCM_ref).
    pub k_dcm: f64,
    /// Largest foothold correction from the DCM error (m).
    pub max_step_adjust: f64,
    /// Past this swing fraction the foothold is frozen.
    pub freeze_after: f64,
    /// Tilt (degrees) past which the controller gives up.
    pub emergency_tilt_deg: f64,
    /// Share of the predicted end-of-step DCM error the foothold absorbs.
    pub k_step: f64,
    /// Share of the measured trunk roll / pitch error the stance leg's IK corrects.
    pub k_roll: f64,
    pub k_pitch: f64,
    /// Fastest change of the crouch depth (m/s).
    pub max_crouch_rate: f64,
}

impl Default for WalkParams {
    fn default() -> Self {
        Self { k_dcm: 3.0, max_step_adjust: 0.15, freeze_after: 0.7, emergency_tilt_deg: 25.0, k_step: 0.0, k_roll: 1.0, k_pitch: 1.0, max_crouch_rate: 0.1 }
    }
}

/// What the walker did this control step (for logging and the PoE later).
#[derive(Clone, Debug)]
pub struct WalkInfo {
    pub dcm: Vector2<f64>,
    pub dcm_ref: Vector2<f64>,
    pub cop: Vector2<f64>,
    pub com_ref: Vector2<f64>,
    /// Planned footholds (world): the swing target, then the two after it.
    pub footholds: [Vector2<f64>; 3],
    /// Gait phase in [0, 2π): one period is two steps.
    pub phase: f64,
    /// Index of the foot in stance (None during the initial weight shift).
    pub stance: Option<usize>,
    /// Desired pelvis and foot poses this step (world).
    pub pelvis_target: Isometry3<f64>,
    pub feet_target: [Isometry3<f64>; 2],
}

#[derive(Clone, Debug, PartialEq)]
pub enum WalkStatus {
    Ok,
    /// The state left what the walker handles; its targets are not to be trusted.
    Emergency { tilt_deg: f64 },
}

pub struct Walker {
    robot: Arc<Robot>,
    feedforward: Feedforward,
    legs: [Chain; 2],
    pub style: GaitStyle,
    pub params: WalkParams,
    dt: f64,
    /// Foot poses where they stand / are to land (world).
    feet: [Isometry3<f64>; 2],
    /// Swing foot pose at lift-off.
    swing_start: Isometry3<f64>,
    /// 0 before the first step; then stance alternates right, left, ...
    step: u64,
    t_step: f64,
    heading: f64,
    com_ref: Vector2<f64>,
    /// Crouch now (m): follows `style.body_height` at a bounded rate.
    crouch: f64,
    /// Standing posture of the pelvis relative to the CoM (heading frame).
    pelvis_from_com: Vector3<f64>,
    q_ik: Vec<f64>,
}

impl Walker {
    /// Starts from the measured state (both feet down) with `style`.
    pub fn new(robot: Arc<Robot>, state: &SimState, style: GaitStyle, control_dt: f64) -> Result<Self> {
        style.validate()?;
        let legs = [Chain::to_link(&robot.model, robot.feet[0])?, Chain::to_link(&robot.model, robot.feet[1])?];
        let m = Measured::of(&robot, state);
        let (_, _, heading) = state.base.rotation.euler_angles();
        let feet = [state.link_poses[robot.feet[0]], state.link_poses[robot.feet[1]]];
        let yaw_inv = UnitQuaternion::from_euler_angles(0.0, 0.0, -heading);
        let pelvis_from_com = yaw_inv * (state.base.translation.vector - m.com);
        Ok(Self {
            feedforward: Feedforward::new(&robot),
            legs,
            style,
            params: WalkParams::default(),
            dt: control_dt,
            feet,
            swing_start: feet[0],
            step: 0,
            t_step: 0.0,
            heading,
            com_ref: m.com.xy(),
            crouch: 0.0,
            pelvis_from_com,
            q_ik: state.q.clone(),
            robot,
        })
    }

    fn stance(&self) -> Option<usize> {
        // Step 1 stands on the right foot (index 1), step 2 on the left, ...
        (self.step > 0).then_some(if self.step % 2 == 1 { 1 } else { 0 })
    }

    fn sole_xy(&self, foot: &Isometry3<f64>) -> Vector2<f64> {
        (foot * super::statics::sole_centre(&self.robot)).coords.xy()
    }

    /// Nominal foothold for `foot` placed relative to the other foot's pose, after `steps_ahead` steps.
    fn next_foothold(&self, foot: usize, other: &Isometry3<f64>, steps_ahead: f64) -> Isometry3<f64> {
        let s = &self.style;
        let yaw = self.heading + s.turn_rate * s.step_duration * steps_ahead;
        let side = if foot == 0 { 1.0 } else { -1.0 };
        let rot = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
        let offset = rot * Vector3::new(s.step_length, side * s.stance_width + s.lateral_speed * s.step_duration, 0.0);
        Isometry3::from_parts(Translation3::from(other.translation.vector + offset), rot)
    }

    /// Joint targets for this control step.
    pub fn act(&mut self, state: &SimState) -> (Vec<f64>, WalkInfo, WalkStatus) {
        let robot = self.robot.clone();
        let model = &robot.model;
        let s = self.style;
        let p = self.params;
        let tilt = tilt_degrees(&state.base);
        let m = Measured::of(&robot, state);
        let omega = m.omega;

        // Step bookkeeping: a new step when the last one is over.
        if self.t_step >= s.step_duration {
            // The swing foot has landed where it was sent; its planned pose stays.
            self.step += 1;
            self.t_step = 0.0;
            let swing = (self.step as usize + 1) % 2; // step 1 swings the left foot (0)
            self.swing_start = self.feet[swing];
        }
        let stance = self.stance();
        let frac = self.t_step / s.step_duration;
        self.heading += s.turn_rate * self.dt;

        // The CoP plan: this step's support point, then the next three footholds. The
        // foot that swings next (the left one before the first step) lands first; in
        // the initial weight shift the right foot's "foothold" is where it stands.
        let swing = (self.step as usize + 1) % 2;
        let p0 = match stance {
            Some(st) => self.sole_xy(&self.feet[st]),
            None => (self.sole_xy(&self.feet[0]) + self.sole_xy(&self.feet[1])) / 2.0,
        };
        if stance.is_some() && frac < p.freeze_after {
            self.feet[swing] = self.next_foothold(swing, &self.feet[1 - swing], 1.0);
        }
        let mut plan = [self.feet[swing]; 3];
        plan[1] = self.next_foothold(1 - swing, &plan[0], 2.0);
        plan[2] = self.next_foothold(swing, &plan[1], 3.0);
        let b = (-omega * s.step_duration).exp();
        let f: Vec<Vector2<f64>> = plan.iter().map(|f| self.sole_xy(f)).collect();
        let eos2 = f[2];
        let eos1 = f[1] + b * (eos2 - f[1]);
        let eos0 = f[0] + b * (eos1 - f[0]);
        let dcm_ref = p0 + (omega * (self.t_step - s.step_duration)).exp() * (eos0 - p0);
        let err = m.dcm - dcm_ref;

        // Capture-point stepping: move the swing foothold by the error it will have grown to.
        if stance.is_some() && frac < p.freeze_after {
            let grow = (omega * (s.step_duration - self.t_step)).exp();
            let mut adjust = p.k_step * err * grow;
            if adjust.norm() > p.max_step_adjust {
                adjust *= p.max_step_adjust / adjust.norm();
            }
            self.feet[swing].translation.vector += Vector3::new(adjust.x, adjust.y, 0.0);
        }
        let cop = p0 + (1.0 + p.k_dcm / omega) * err;

        // CoM reference follows the LIPM towards the DCM reference.
        self.com_ref += omega * (dcm_ref - self.com_ref) * self.dt;

        // Desired pelvis pose.
        let yaw = UnitQuaternion::from_euler_angles(0.0, 0.0, self.heading);
        let pelvis_xy = self.com_ref + (yaw * self.pelvis_from_com).xy();
        // A crouch commanded at once throws the robot: lower (or raise) it gradually.
        let step_change = p.max_crouch_rate * self.dt;
        self.crouch += (s.body_height - self.crouch).clamp(-step_change, step_change);
        let pelvis_z = m.floor + robot.config.nominal_pelvis_height - self.crouch;
        let pelvis = Isometry3::from_parts(
            Translation3::new(pelvis_xy.x, pelvis_xy.y, pelvis_z),
            UnitQuaternion::from_euler_angles(0.0, s.torso_pitch, self.heading),
        );

        // Desired feet: stance where it is planned; swing along its arc during single support.
        let mut feet_des = self.feet;
        if stance.is_some() {
            let ss_start = s.double_support;
            let u = ((frac - ss_start) / (1.0 - ss_start)).clamp(0.0, 1.0);
            let smooth = u * u * (3.0 - 2.0 * u);
            let from = self.swing_start.translation.vector;
            let to = self.feet[swing].translation.vector;
            let mut pos = from + (to - from) * smooth;
            pos.z += s.step_height * (PI * u).sin();
            let rot = self.swing_start.rotation.slerp(&self.feet[swing].rotation, smooth);
            feet_des[swing] = Isometry3::from_parts(Translation3::from(pos), rot);
        }

        // Leg IK in the pelvis frame. The swing leg sees the pelvis tilted as it is, so
        // its foot follows world targets; the stance leg sees it tilted the other way by
        // the measured error, so its joints push the trunk back upright.
        let (er, ep, _) = (pelvis.rotation.inverse() * state.base.rotation).euler_angles();
        let measured_att = UnitQuaternion::from_euler_angles(er, ep, 0.0);
        let mut q_des = robot.table.q_default.clone();
        for (k, foot) in feet_des.iter().enumerate() {
            let swinging = stance.is_some_and(|st| st != k) && frac >= s.double_support;
            let att = if swinging { measured_att } else { UnitQuaternion::from_euler_angles(-p.k_roll * er, -p.k_pitch * ep, 0.0) };
            let frame = Isometry3::from_parts(pelvis.translation, pelvis.rotation * att);
            let target = frame.inverse() * foot;
            let sol = self.legs[k].inverse(model, &target, &self.q_ik, &IkOptions { max_iterations: 10, ..IkOptions::default() });
            for &j in &self.legs[k].joints {
                q_des[j] = sol.q[j];
                self.q_ik[j] = sol.q[j];
            }
        }
        let phase = ((self.step % 2) as f64 + frac) * PI;
        for (j, spec) in model.joints.iter().enumerate() {
            if spec.name.contains("shoulder_pitch") {
                let side = if spec.name.starts_with("left") { 1.0 } else { -1.0 };
                q_des[j] += side * s.arm_swing * phase.sin();
            }
        }

        // Floor forces: all on the stance sole in single support, shared in double support.
        let virtual_poses = model.forward_kinematics(&pelvis, &q_des);
        let in_ss = stance.is_some() && frac >= s.double_support;
        let share = match stance {
            Some(st) if in_ss => {
                if st == 0 {
                    1.0
                } else {
                    0.0
                }
            }
            // Both feet down: the weight sits where the CoP is, along the line between them.
            _ => left_share(cop, m.soles[0].xy(), m.soles[1].xy()),
        };
        // The LIPM's reaction, pointing at the CoM, so every joint gets the torque that
        // carries the trunk without rotating it. (A vertical force at the CoM clamped
        // into the stance sole under-estimates the stance hip's load ~4x in single support.)
        let reaction = Reaction { point: cop, left_share: share, margin: 0.01, lipm: Some((m.com, omega)) };
        let forces = floor_forces(&robot, state, &m, &virtual_poses, &reaction);
        let targets = self.feedforward.targets(&robot, &q_des, &virtual_poses, &forces, &forces);

        self.t_step += self.dt;
        let info = WalkInfo {
            dcm: m.dcm,
            dcm_ref,
            cop,
            com_ref: self.com_ref,
            footholds: [f[0], f[1], f[2]],
            phase: phase % (2.0 * PI),
            stance,
            pelvis_target: pelvis,
            feet_target: feet_des,
        };
        let status = if tilt > p.emergency_tilt_deg { WalkStatus::Emergency { tilt_deg: tilt } } else { WalkStatus::Ok };
        (targets, info, status)
    }
}

/// How a walk went.
#[derive(Clone, Debug)]
pub struct WalkReport {
    pub seconds: f64,
    pub fall: Option<crate::sim::Fall>,
    /// Mean base velocity over the walk (world x, y).
    pub mean_velocity: Vector2<f64>,
    /// Control steps with a non-foot link touching the floor or scene.
    pub non_foot_steps: usize,
    /// Control steps the walker reported an emergency.
    pub emergency_steps: usize,
}

/// Runs the walker for `seconds` from the sim's current state; `on_step` sees every
/// control step (and may act on the sim or the walker: push it, steer). The loop
/// `record --controller walk`, `check-controller` and the tests share.
pub fn run_walking(
    sim: &mut crate::sim::Sim,
    walker: &mut Walker,
    seconds: f64,
    mut on_step: impl FnMut(&mut crate::sim::Sim, &mut Walker, u64, &SimState, &crate::sim::Contacts, &WalkInfo) -> Result<()>,
) -> Result<WalkReport> {
    super::stand::check_duration(seconds)?;
    let steps = (seconds * sim.params.control_hz).round() as u64;
    let start = sim.state().base.translation.vector.xy();
    let mut report = WalkReport { seconds, fall: None, mean_velocity: Vector2::zeros(), non_foot_steps: 0, emergency_steps: 0 };
    for step in 0..steps {
        let (targets, info, status) = walker.act(&sim.state());
        if status != WalkStatus::Ok {
            report.emergency_steps += 1;
        }
        sim.set_targets(&targets)?;
        let contacts = sim.step_control().clone();
        let state = sim.state();
        on_step(sim, walker, step + 1, &state, &contacts, &info)?;
        let (scene_contact, fall) = sim.step_outcome(&state, &contacts);
        report.non_foot_steps += usize::from(scene_contact);
        if let Some(f) = fall {
            report.fall = Some(f);
            report.seconds = state.time;
            break;
        }
    }
    let t = sim.time().max(1e-9);
    report.mean_velocity = (sim.state().base.translation.vector.xy() - start) / t;
    Ok(report)
}
