//! Quasi-static joint torques: what each joint must exert so that its distal
//! subtree is in equilibrium under gravity and given ground reaction forces.
//! The balance loop (and later the walking controller) folds these into the PD
//! targets as q* = q_des + tau / kp, so the soft learned-policy gains need not sag.

use nalgebra::{Isometry3, Point3, Vector3};

use crate::robot::RobotModel;
use crate::sim::GRAVITY;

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
