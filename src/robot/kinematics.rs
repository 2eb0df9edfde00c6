//! Serial chains of the model (base -> foot), their forward kinematics and a
//! damped-least-squares inverse kinematics with joint limits.

use anyhow::{bail, Result};
use nalgebra::{Isometry3, Matrix6, Vector3, Vector6};

use super::model::RobotModel;

/// A joint's position and axis in the chain's base frame.
pub type JointFrame = (Vector3<f64>, Vector3<f64>);

/// The joints from the base link down to a tip link, in order.
#[derive(Clone, Debug)]
pub struct Chain {
    pub joints: Vec<usize>,
    pub tip: usize,
}

#[derive(Clone, Copy, Debug)]
pub struct IkOptions {
    pub max_iterations: usize,
    /// Damping λ of (J Jᵀ + λ² I)⁻¹.
    pub damping: f64,
    /// Stop below this position error (m) and orientation error (rad).
    pub tolerance: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self { max_iterations: 30, damping: 1e-3, tolerance: 1e-7 }
    }
}

#[derive(Clone, Debug)]
pub struct IkSolution {
    /// Full joint vector with the chain's joints replaced.
    pub q: Vec<f64>,
    pub position_error: f64,
    pub rotation_error: f64,
    pub iterations: usize,
}

impl Chain {
    /// The chain from the root link to `tip`.
    pub fn to_link(model: &RobotModel, tip: usize) -> Result<Self> {
        if tip >= model.links.len() {
            bail!("no link #{tip}");
        }
        let mut joints = Vec::new();
        let mut link = tip;
        while let (Some(parent), Some(j)) = (model.links[link].parent, model.links[link].joint) {
            joints.push(j);
            link = parent;
        }
        joints.reverse();
        Ok(Self { joints, tip })
    }

    /// Tip pose in the base frame, and each chain joint's (position, axis) in the base frame.
    pub fn forward(&self, model: &RobotModel, q: &[f64]) -> (Isometry3<f64>, Vec<JointFrame>) {
        let mut pose = Isometry3::identity();
        let mut frames = Vec::with_capacity(self.joints.len());
        for &j in &self.joints {
            let spec = &model.joints[j];
            let at_joint = pose * spec.origin;
            frames.push((at_joint.translation.vector, at_joint.rotation * spec.axis.into_inner()));
            pose *= spec.transform(q[j]);
        }
        (pose, frames)
    }

    /// Solves for the chain joints so the tip reaches `target` (base frame), starting at `q`.
    /// Joint limits are respected; an unreachable target gives the closest pose found
    /// and its errors (check them).
    pub fn inverse(&self, model: &RobotModel, target: &Isometry3<f64>, q: &[f64], opts: &IkOptions) -> IkSolution {
        let mut q = q.to_vec();
        let n = self.joints.len();
        let mut iterations = 0;
        let (mut pos_err, mut rot_err);
        loop {
            let (tip, frames) = self.forward(model, &q);
            let dp = target.translation.vector - tip.translation.vector;
            let dr = (target.rotation * tip.rotation.inverse()).scaled_axis();
            pos_err = dp.norm();
            rot_err = dr.norm();
            if (pos_err < opts.tolerance && rot_err < opts.tolerance) || iterations >= opts.max_iterations {
                break;
            }
            iterations += 1;
            // Geometric Jacobian (rows: linear, angular), at most 6 columns used per leg.
            let mut jac = nalgebra::DMatrix::<f64>::zeros(6, n);
            for (c, (p, a)) in frames.iter().enumerate() {
                let lin = a.cross(&(tip.translation.vector - p));
                jac.fixed_view_mut::<3, 1>(0, c).copy_from(&lin);
                jac.fixed_view_mut::<3, 1>(3, c).copy_from(a);
            }
            let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
            let jjt: Matrix6<f64> = (&jac * jac.transpose()).fixed_view::<6, 6>(0, 0).into_owned()
                + Matrix6::identity() * opts.damping * opts.damping;
            let Some(inv) = jjt.try_inverse() else { break };
            let dq = jac.transpose() * (inv * e);
            for (c, &j) in self.joints.iter().enumerate() {
                let spec = &model.joints[j];
                q[j] = (q[j] + dq[c]).clamp(spec.lower, spec.upper);
            }
        }
        IkSolution { q, position_error: pos_err, rotation_error: rot_err, iterations }
    }
}
