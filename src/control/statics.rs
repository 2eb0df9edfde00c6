//! Quasi-static joint torques: what each joint must exert so that its distal
//! subtree is in equilibrium under gravity and given ground reaction forces.
//! The balance loop (and later the walking controller) folds these into the PD
//! targets as q* = q_des + tau / kp, so the soft learned-policy gains need not sag.

use nalgebra::{Isometry3, Point3, Vector2, Vector3};

use crate::robot::{Robot, RobotModel};
use crate::sim::{SimState, GRAVITY};

/// A force applied to a link at a world point (e.g. the floor pushing on a sole at its CoP).
#[derive(Clone, Copy, Debug)]
pub struct PointForce {
    pub link: usize,
    pub point: Vector3<f64>,
    pub force: Vector3<f64>,
}

/// Precomputed subtree membership for a model.
#[derive(Clone, Debug)]
pub struct Statics {
    /// Links distal of each joint.
    subtrees: Vec<Vec<usize>>,
    in_subtree: Vec<Vec<bool>>,
}

impl Statics {
    pub fn new(model: &RobotModel) -> Self {
        let subtrees = model.subtrees();
        let in_subtree = subtrees
            .iter()
            .map(|s| {
                let mut v = vec![false; model.links.len()];
                s.iter().for_each(|&l| v[l] = true);
                v
            })
            .collect();
        Self { subtrees, in_subtree }
    }

    /// tau_j = -a_j · sum over the subtree of (r - p_j) x f, for gravity at each link's COM
    /// and the given external forces. Poses are world link poses.
    pub fn joint_torques(&self, model: &RobotModel, poses: &[Isometry3<f64>], external: &[PointForce]) -> Vec<f64> {
        let g = Vector3::new(0.0, 0.0, -GRAVITY);
        let coms: Vec<Vector3<f64>> =
            model.links.iter().zip(poses).map(|(l, p)| (p * Point3::from(l.inertial.com)).coords).collect();
        model
            .joints
            .iter()
            .enumerate()
            .map(|(j, spec)| {
                let frame = poses[spec.child];
                let p = frame.translation.vector;
                let axis = frame.rotation * spec.axis.into_inner();
                let mut moment = Vector3::zeros();
                for &l in &self.subtrees[j] {
                    moment += (coms[l] - p).cross(&(g * model.links[l].inertial.mass));
                }
                for f in external.iter().filter(|f| self.in_subtree[j][f.link]) {
                    moment += (f.point - p).cross(&f.force);
                }
                -axis.dot(&moment)
            })
            .collect()
    }
}

/// Gravity feed-forward folded into PD targets, the way both controllers use it.
///
/// The floor force at the commanded CoP drives the ankles only (ankle strategy);
/// every other joint gets the torque for the force under the CoM, i.e. it just
/// holds the posture: giving the hips the CoP shift too rocks the trunk on them.
/// Torques are evaluated at the desired posture (gravity compensation at q_des):
/// feeding the measured posture back through the feed-forward destabilises the
/// heavy H1-2 trunk at a 50 Hz control rate.
#[derive(Clone, Debug)]
pub struct Feedforward {
    statics: Statics,
    /// Joints that move a foot directly (the foot's joint and its parent's).
    ankle: Vec<bool>,
}

impl Feedforward {
    pub fn new(robot: &Robot) -> Self {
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
        Self { statics: Statics::new(model), ankle }
    }

    /// q* = q_des + tau / kp, clamped to the limits. `poses` are the link poses of the
    /// desired posture; `posture` the floor forces under the CoM, `cop` at the commanded CoP.
    pub fn targets(&self, robot: &Robot, q_des: &[f64], poses: &[Isometry3<f64>], posture: &[PointForce], cop: &[PointForce]) -> Vec<f64> {
        let model = &robot.model;
        let tau_posture = self.statics.joint_torques(model, poses, posture);
        let tau_cop = self.statics.joint_torques(model, poses, cop);
        (0..model.joints.len())
            .map(|j| {
                let tau = if self.ankle[j] { tau_cop[j] } else { tau_posture[j] };
                let (kp, spec) = (robot.table.kp[j], &model.joints[j]);
                if kp > 0.0 { (q_des[j] + tau / kp).clamp(spec.lower, spec.upper) } else { q_des[j] }
            })
            .collect()
    }
}

/// Centre of mass, its velocity, the sole centres and the divergent component of
/// motion (DCM) of the measured state.
#[derive(Clone, Debug)]
pub struct Measured {
    pub com: Vector3<f64>,
    pub vcom: Vector3<f64>,
    /// Sole centres on their undersides, left then right (world).
    pub soles: [Vector3<f64>; 2],
    /// Height of the lower sole's underside (the floor under the robot).
    pub floor: f64,
    /// LIPM natural frequency sqrt(g / h).
    pub omega: f64,
    pub dcm: Vector2<f64>,
}

impl Measured {
    pub fn of(robot: &Robot, state: &SimState) -> Self {
        let model = &robot.model;
        let poses = &state.link_poses;
        let mass = model.total_mass();
        let com = model.com(poses);
        let vcom = model.links.iter().zip(&state.link_com_vel).map(|(l, v)| l.inertial.mass * v).sum::<Vector3<f64>>() / mass;
        let centre = sole_centre(robot);
        let soles = [(poses[robot.feet[0]] * centre).coords, (poses[robot.feet[1]] * centre).coords];
        let floor = soles[0].z.min(soles[1].z);
        let omega = (GRAVITY / (com.z - floor).max(0.1)).sqrt();
        let dcm = com.xy() + vcom.xy() / omega;
        Self { com, vcom, soles, floor, omega, dcm }
    }
}

/// Centre of the sole's underside in the foot frame.
pub fn sole_centre(robot: &Robot) -> Point3<f64> {
    let s = &robot.config.sole;
    Point3::new((s.x[0] + s.x[1]) / 2.0, 0.0, s.bottom)
}

/// A world point projected into a sole's rectangle (shrunk by `margin`) on its
/// underside, in foot coordinates.
pub fn sole_point(robot: &Robot, foot: &Isometry3<f64>, p: &Vector3<f64>, margin: f64) -> Point3<f64> {
    let s = &robot.config.sole;
    let local = foot.inverse_transform_point(&Point3::from(*p));
    let cx = local.x.clamp(s.x[0] + margin, s.x[1] - margin);
    let cy = local.y.clamp(-s.half_width + margin, s.half_width - margin);
    Point3::new(cx, cy, s.bottom)
}

/// Share of the weight on the left foot for a CoP on the line between the soles.
pub fn left_share(cop: Vector2<f64>, left: Vector2<f64>, right: Vector2<f64>) -> f64 {
    let d = left - right;
    ((cop - right).dot(&d) / d.norm_squared().max(1e-9)).clamp(0.0, 1.0)
}

/// A floor reaction to turn into forces on the feet.
#[derive(Clone, Copy, Debug)]
pub struct Reaction {
    /// Where the CoP is (world xy).
    pub point: Vector2<f64>,
    /// Share of the weight on the left foot.
    pub left_share: f64,
    /// The CoP stays this far inside each sole (m).
    pub margin: f64,
    /// `Some((com, omega))`: the force points at the CoM as the LIPM's reaction does;
    /// `None`: vertical.
    pub lipm: Option<(Vector3<f64>, f64)>,
}

/// The floor's reaction as forces: the weight split by `left_share`, each sole
/// pressed at its centre plus the CoP's offset from the split point, placed on the
/// feet of `virtual_poses`.
pub fn floor_forces(robot: &Robot, state: &SimState, m: &Measured, virtual_poses: &[Isometry3<f64>], reaction: &Reaction) -> Vec<PointForce> {
    let Reaction { point, left_share, margin, lipm } = *reaction;
    let mass = robot.model.total_mass();
    let (cl, cr) = (m.soles[0].xy(), m.soles[1].xy());
    let r = point - (cr + left_share * (cl - cr));
    (0..2)
        .filter_map(|k| {
            let share = if k == 0 { left_share } else { 1.0 - left_share };
            if share <= 1e-6 {
                return None;
            }
            let foot = robot.feet[k];
            let target = m.soles[k] + Vector3::new(r.x, r.y, 0.0);
            let local = sole_point(robot, &state.link_poses[foot], &target, margin);
            let horizontal = match lipm {
                Some((com, omega)) => omega * omega * (com.xy() - (state.link_poses[foot] * local).coords.xy()),
                None => Vector2::zeros(),
            };
            let force = share * mass * Vector3::new(horizontal.x, horizontal.y, GRAVITY);
            Some(PointForce { link: foot, point: (virtual_poses[foot] * local).coords, force })
        })
        .collect()
}
