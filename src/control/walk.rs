//! The baseline walking controller Phi (Sec. III-D): a DCM walker.
//!
//! STATUS (issue 3): `dldl check-controller` measures the acceptance scenarios (README
//! has the table); spinning on past a full turn, one H1-2 seed of 20 falls.
//! Capture-point stepping acts only beyond a dead band and only sideways: stepping on
//! every error made the in-place gait drift forward 0.05-0.15 m/s, and a swing foot
//! sent across the stance foot made the legs collide (G1 pushes of 15 N·s fell in
//! 20 of 20 seeds until footholds were kept on their own side).
//!
//! Feedback on top of the plan, each found missing by a scenario: landed feet
//! re-anchor the plan (position and yaw) and the heading is steered back to the
//! command; a speed loop trims the footholds by the achieved-speed shortfall; the
//! pelvis offset follows the desired posture's CoM; the stance leg corrects trunk
//! roll, pitch and yaw; the command ramps up over the first second.
//!
//! Each step the CoP sits on the stance sole; the DCM reference comes from the next
//! three footholds (Englsberger's backward recursion, ending at rest), the CoM
//! reference from integrating the LIPM towards it. Feedback: the CoP moves with the
//! DCM error (ankle torque, as in standing) and the swing foot lands where the
//! error says it must (capture-point stepping beyond a dead band, see STATUS). Pelvis and feet poses go through
//! the leg IK; the quasi-static torques of the desired posture are folded into the
//! PD targets. DCM rather than ZMP preview: the plan is closed-form per step, so a
//! foothold moved by feedback re-plans at no cost.

use std::f64::consts::PI;
use std::sync::Arc;

use anyhow::{bail, Result};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector2, Vector3};

use super::statics::{floor_forces, left_share, Feedforward, Measured, Reaction};
use crate::robot::config::GaitRanges;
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

    /// A style drawn uniformly from the robot's documented ranges (robot.toml `[gait]`).
    pub fn sample(ranges: &GaitRanges, rng: &mut impl rand::Rng) -> Self {
        let mut v = ranges.named().map(|(_, [lo, hi])| if hi > lo { rng.random_range(lo..hi) } else { lo });
        // Sideways and turning: half the styles keep them at zero, or nearly every
        // style would drift and spin and straight gaits would be rare in the data.
        for k in [6, 7] {
            if rng.random_bool(0.5) {
                v[k] = 0.0;
            }
        }
        Self::from_array(v)
    }

    /// Field values in `GaitRanges::named` order.
    pub fn to_array(&self) -> [f64; 10] {
        [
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
        ]
    }

    pub fn from_array(v: [f64; 10]) -> Self {
        Self {
            step_length: v[0],
            stance_width: v[1],
            step_height: v[2],
            body_height: v[3],
            torso_pitch: v[4],
            arm_swing: v[5],
            lateral_speed: v[6],
            turn_rate: v[7],
            step_duration: v[8],
            double_support: v[9],
        }
    }

    /// Names of the fields, in `to_array` order.
    pub fn names() -> [&'static str; 10] {
        ["step_length", "stance_width", "step_height", "body_height", "torso_pitch", "arm_swing", "lateral_speed", "turn_rate", "step_duration", "double_support"]
    }

    /// Errors naming each parameter outside the robot's documented range.
    pub fn check_in(&self, ranges: &GaitRanges) -> Result<()> {
        let bad: Vec<String> = ranges
            .named()
            .iter()
            .zip(self.to_array())
            .filter(|((_, [lo, hi]), v)| !(lo - 1e-9..=hi + 1e-9).contains(v))
            .map(|((name, [lo, hi]), v)| format!("{name} = {} outside [{lo}, {hi}]", shown_outside(v, *lo, *hi)))
            .collect();
        if !bad.is_empty() {
            bail!("gait style outside the documented ranges: {}", bad.join(", "));
        }
        Ok(())
    }

    /// Applies `name=value,name=value` overrides (the `--style` argument).
    pub fn with_overrides(mut self, spec: &str) -> Result<Self> {
        let mut v = self.to_array();
        let mut given = std::collections::BTreeSet::new();
        for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (name, value) = part.split_once('=').ok_or_else(|| anyhow::anyhow!("style override '{part}' is not name=value"))?;
            let k = Self::names().iter().position(|n| *n == name.trim()).ok_or_else(|| anyhow::anyhow!("unknown style parameter '{name}' (known: {})", Self::names().join(", ")))?;
            if !given.insert(k) {
                bail!("style parameter {} given twice", Self::names()[k]);
            }
            v[k] = value.trim().parse().map_err(|e| anyhow::anyhow!("style parameter {name}: '{value}' is not a number ({e})"))?;
        }
        self = Self::from_array(v);
        self.validate()?;
        Ok(self)
    }

    pub fn validate(&self) -> Result<()> {
        if let Some((name, v)) = Self::names().iter().zip(self.to_array()).find(|(_, v)| !v.is_finite()) {
            bail!("gait style parameter {name} is {v}, not finite");
        }
        // Lengths (m), angles (rad), speeds and rates past 10, or a step over 10 s, are
        // no gait of a humanoid: a stance_width of 1e308 was warned of, run, and its
        // first step's leg IK gave a NaN action.
        if let Some((name, v)) = Self::names().iter().zip(self.to_array()).find(|(_, v)| v.abs() > MAX_STYLE_VALUE) {
            bail!("gait style parameter {name} is {}: past {MAX_STYLE_VALUE} (m, rad, m/s, rad/s or s), no humanoid's gait", crate::sim::readable(v));
        }
        // What the walker can take at all (the documented ranges are narrower).
        let rules = [
            (self.step_duration > 0.1, "step_duration", self.step_duration, "must be over 0.1 s"),
            ((0.0..0.8).contains(&self.double_support), "double_support", self.double_support, "must be from 0 to under 0.8"),
            (self.stance_width > 0.0, "stance_width", self.stance_width, "must be positive"),
            (self.step_height >= 0.0, "step_height", self.step_height, "must not be negative"),
        ];
        let bad: Vec<String> = rules.iter().filter(|(ok, ..)| !ok).map(|(_, name, v, rule)| format!("{name} = {v} {rule}")).collect();
        if !bad.is_empty() {
            bail!("gait style out of range: {}", bad.join(", "));
        }
        Ok(())
    }
}

/// `v` to 6 decimal places, trailing zeros dropped: a style scaled from its range
/// (2.0075000000000003) said as 2.0075.
fn six_places(v: f64) -> String {
    let s = format!("{v:.6}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// `v`, outside `[lo, hi]`, as [`six_places`] says it, or whole where that rounds it
/// into the range (0.0900004 against [0.04, 0.09] had read "0.09 outside").
fn shown_outside(v: f64, lo: f64, hi: f64) -> String {
    let short = six_places(v);
    match short.parse::<f64>() {
        Ok(r) if (lo..=hi).contains(&r) || r == 0.0 => v.to_string(),
        _ => short,
    }
}

/// The largest magnitude [`GaitStyle::validate`] takes of any parameter.
pub const MAX_STYLE_VALUE: f64 = 10.0;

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
    /// Share of the predicted end-of-step DCM error beyond `step_deadband` (m) the
    /// foothold absorbs, sideways.
    pub k_step: f64,
    pub step_deadband: f64,
    /// Share of the measured trunk roll / pitch error the stance leg's IK corrects.
    pub k_roll: f64,
    pub k_pitch: f64,
    pub k_yaw_att: f64,
    /// Fastest change of the crouch depth (m/s).
    pub max_crouch_rate: f64,
    /// Share of a landed foot's yaw shortfall the heading takes on.
    pub k_anchor_yaw: f64,
    /// Per control step, the share by which the pelvis-from-CoM offset moves to the
    /// desired posture's own.
    pub k_com_offset: f64,
    /// Share of the last step's speed shortfall added to the footholds, and the
    /// largest extra step (m).
    pub k_speed: f64,
    pub max_trim: f64,
    /// Share of the heading drift (command - plan) the next footholds turn back, and
    /// the most per foothold (rad).
    pub k_yaw: f64,
    pub max_yaw_fix: f64,
    /// Seconds from standstill to the full speed and turn command.
    pub ramp_seconds: f64,
}

impl Default for WalkParams {
    fn default() -> Self {
        Self { k_dcm: 3.0, max_step_adjust: 0.15, freeze_after: 0.7, emergency_tilt_deg: 25.0, k_step: 1.0, step_deadband: 0.08, k_roll: 1.0, k_pitch: 1.0, k_yaw_att: 1.0, max_crouch_rate: 0.1, k_anchor_yaw: 1.0, k_com_offset: 0.1, k_speed: 0.3, max_trim: 0.06, k_yaw: 0.5, max_yaw_fix: 0.1, ramp_seconds: 1.0 }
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
    /// Heading the command asks for (start heading + integrated turn rate).
    heading_cmd: f64,
    com_ref: Vector2<f64>,
    /// Crouch now (m): follows `style.body_height` at a bounded rate.
    crouch: f64,
    /// Standing posture of the pelvis relative to the CoM (heading frame).
    pelvis_from_com: Vector3<f64>,
    q_ik: Vec<f64>,
    /// Extra step (heading frame, m) the speed loop adds to every foothold, and the
    /// base position at the last touchdown it measures from.
    trim: Vector2<f64>,
    last_touchdown: Vector2<f64>,
    /// Base velocity achieved over the last step (heading frame: forward, left).
    achieved: Vector2<f64>,
    /// Start-up ramp of the command, 0 to 1.
    ramp: f64,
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
            heading_cmd: heading,
            com_ref: m.com.xy(),
            crouch: 0.0,
            pelvis_from_com,
            q_ik: state.q.clone(),
            trim: Vector2::zeros(),
            last_touchdown: state.base.translation.vector.xy(),
            achieved: Vector2::zeros(),
            ramp: 0.0,
            robot,
        })
    }

    /// The gait clock (rad, one period = two steps) at the next `act`: the
    /// observation's clock_sin/cos, so a policy sees where in the gait it is.
    pub fn gait_phase(&self) -> f64 {
        let frac = (self.t_step / self.style.step_duration).min(1.0);
        (((self.step % 2) as f64 + frac) * PI) % (2.0 * PI)
    }

    /// Steps begun so far (0 during the initial weight shift).
    pub fn steps_begun(&self) -> u64 {
        self.step
    }

    /// The style's velocity in the heading frame (forward, left; m/s).
    pub fn commanded_velocity(&self) -> Vector2<f64> {
        let (step, lateral, _) = self.ramped();
        Vector2::new(step, lateral * self.style.step_duration) / self.style.step_duration
    }

    /// Step length, lateral speed and turn rate, scaled by the start-up ramp: from a
    /// standstill the full command at once tipped some seeds over within 2.5 s.
    fn ramped(&self) -> (f64, f64, f64) {
        let r = self.ramp;
        (r * self.style.step_length, r * self.style.lateral_speed, r * self.style.turn_rate)
    }

    /// Base velocity achieved over the last whole step (heading frame).
    pub fn achieved_velocity(&self) -> Vector2<f64> {
        self.achieved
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
        let (step, lateral, turn) = self.ramped();
        let yaw = self.heading + turn * s.step_duration * steps_ahead;
        let side = if foot == 0 { 1.0 } else { -1.0 };
        let rot = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
        let offset = rot * Vector3::new(step + self.trim.x, side * s.stance_width + lateral * s.step_duration + self.trim.y, 0.0);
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
            // The swing foot has landed, short of its target (soft PD): the plan goes on
            // from where it is, and the heading takes the yaw it missed, or the error
            // piles up step after step (turning in place fell after ~1 turn of 0.06 rad/step).
            if self.step > 0 {
                let landed = (self.step as usize + 1) % 2;
                let measured = state.link_poses[self.robot.feet[landed]];
                let (_, _, yaw_m) = measured.rotation.euler_angles();
                let (_, _, yaw_p) = self.feet[landed].rotation.euler_angles();
                let missed = (yaw_m - yaw_p + PI).rem_euclid(2.0 * PI) - PI;
                let planned = self.feet[landed];
                self.feet[landed] = Isometry3::from_parts(
                    Translation3::new(measured.translation.x, measured.translation.y, planned.translation.z),
                    UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_m),
                );
                self.heading += self.params.k_anchor_yaw * missed;
                // The plan now drifts from the command (side-stepping lands each foot
                // ~0.02 rad off and the heading walked away): turn part of it back.
                let drift = (self.heading_cmd - self.heading + PI).rem_euclid(2.0 * PI) - PI;
                self.heading += (self.params.k_yaw * drift).clamp(-self.params.max_yaw_fix, self.params.max_yaw_fix);
            }
            // Speed loop: soft PD lands every foot a little short, so the achieved speed
            // falls behind the command (sneaking made half of it): the footholds
            // take a share of the shortfall each step, bounded.
            let base = state.base.translation.vector.xy();
            let heading_inv = UnitQuaternion::from_euler_angles(0.0, 0.0, -self.heading);
            let moved = heading_inv * Vector3::new(base.x - self.last_touchdown.x, base.y - self.last_touchdown.y, 0.0);
            self.achieved = moved.xy() / s.step_duration;
            self.last_touchdown = base;
            if self.step > 1 {
                let shortfall = self.commanded_velocity() - self.achieved;
                self.trim += self.params.k_speed * shortfall * s.step_duration;
                let max = self.params.max_trim;
                self.trim = self.trim.map(|t| t.clamp(-max, max));
            }
            self.step += 1;
            self.t_step = 0.0;
            let swing = (self.step as usize + 1) % 2; // step 1 swings the left foot (0)
            self.swing_start = self.feet[swing];
        }
        let stance = self.stance();
        let frac = self.t_step / s.step_duration;
        let (_, _, turn) = self.ramped();
        self.heading += turn * self.dt;
        self.heading_cmd += turn * self.dt;
        self.ramp = (self.ramp + self.dt / p.ramp_seconds.max(1e-9)).min(1.0);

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
            // Only the part beyond a dead band: small errors are the ankles' job (stepping
            // on every small error made the in-place gait drift).
            let predicted = err * grow;
            let excess = predicted * (1.0 - p.step_deadband / predicted.norm().max(1e-9)).max(0.0);
            // Sideways only: forward errors are the speed loop's (adjusting both made
            // forward walking fall within 5 s).
            let yaw_inv = UnitQuaternion::from_euler_angles(0.0, 0.0, -self.heading);
            let local = yaw_inv * Vector3::new(excess.x, excess.y, 0.0);
            let side = UnitQuaternion::from_euler_angles(0.0, 0.0, self.heading) * Vector3::new(0.0, local.y, 0.0);
            let mut adjust = p.k_step * side.xy();
            if adjust.norm() > p.max_step_adjust {
                adjust *= p.max_step_adjust / adjust.norm();
            }
            self.feet[swing].translation.vector += Vector3::new(adjust.x, adjust.y, 0.0);
            // Never across the stance foot: the legs would collide.
            if let Some(st) = stance {
                let side_sign = if swing == 0 { 1.0 } else { -1.0 };
                let rel = yaw_inv * (self.feet[swing].translation.vector - self.feet[st].translation.vector);
                let min_gap = 0.6 * s.stance_width;
                if side_sign * rel.y < min_gap {
                    let fix = UnitQuaternion::from_euler_angles(0.0, 0.0, self.heading) * Vector3::new(0.0, side_sign * min_gap - rel.y, 0.0);
                    self.feet[swing].translation.vector += fix;
                }
            }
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
        // Yaw too: a swing foot placed relative to a pelvis that has yawed off lands
        // yawed off by as much, and a stance leg that ignores it lets the trunk wobble
        // ±0.1 rad per step sideways (the H1-2's knees met the corridor walls).
        let (er, ep, ey) = (pelvis.rotation.inverse() * state.base.rotation).euler_angles();
        let measured_att = UnitQuaternion::from_euler_angles(er, ep, ey);
        let mut q_des = robot.table.q_default.clone();
        for (k, foot) in feet_des.iter().enumerate() {
            let swinging = stance.is_some_and(|st| st != k) && frac >= s.double_support;
            let att = if swinging { measured_att } else { UnitQuaternion::from_euler_angles(-p.k_roll * er, -p.k_pitch * ep, -p.k_yaw_att * ey) };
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
        // Crouch, lean and arm swing move the CoM within the body: keep the pelvis
        // offset that puts the desired posture's CoM on the reference (a standing-pose
        // offset let a 0.22 m crouch walk backwards at 0.11 m/s when told 0.15 forward).
        let offset = yaw.inverse() * (pelvis.translation.vector - model.com(&virtual_poses));
        self.pelvis_from_com += p.k_com_offset * (Vector3::new(offset.x, offset.y, self.pelvis_from_com.z) - self.pelvis_from_com);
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

#[cfg(test)]
mod tests {
    #[test]
    fn six_places_drops_float_noise_and_trailing_zeros() {
        assert_eq!(super::six_places(2.0075000000000003), "2.0075");
        assert_eq!(super::six_places(0.3), "0.3");
        assert_eq!(super::six_places(1.0), "1");
        assert_eq!(super::six_places(-0.1234567), "-0.123457");
        // Never rounded into the range it is said to be outside.
        assert_eq!(super::shown_outside(0.0900004, 0.04, 0.09), "0.0900004");
        assert_eq!(super::shown_outside(-0.0000001, 0.0, 0.15), "-0.0000001");
        assert_eq!(super::shown_outside(2.0075000000000003, 0.1, 2.0), "2.0075");
    }
}
