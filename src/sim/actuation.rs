//! PD actuation at physics rate, effort-clamped.
//!
//! Formulation: tau = clamp(kp (q* - q) - kd qd, ±effort). Within the limit it is
//! applied implicitly, as rapier's multibody joint spring (stiffness kp, rest q*) and
//! joint damping kd, both integrated backward-Euler in the mass matrix; saturated, as
//! an explicit constant torque ±effort on the joint's two bodies. The implicit form
//! holds still at 5 ms even for the 0.1 kg wrist links (an explicit kd there would
//! need dt < 2 I / kd), and unlike rapier's ForceBased motor it is not solved
//! together with friction, so feet don't creep at low solver iteration counts.

/// What the physics applies on one joint for one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum JointDrive {
    /// Implicit spring-damper: stiffness, rest position, damping.
    Implicit { kp: f64, target: f64, kd: f64 },
    /// Explicit torque at the effort limit (N·m).
    Saturated { torque: f64 },
}

/// Chooses the drive for one joint from the state at the start of the step.
pub fn pd_drive(kp: f64, kd: f64, effort: f64, target: f64, q: f64, qd: f64) -> JointDrive {
    let tau = kp * (target - q) - kd * qd;
    if tau.abs() <= effort {
        JointDrive::Implicit { kp, target, kd }
    } else {
        JointDrive::Saturated { torque: effort.copysign(tau) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn within_the_limit_the_drive_is_implicit() {
        assert_eq!(pd_drive(100.0, 2.0, 50.0, 0.1, 0.0, 0.0), JointDrive::Implicit { kp: 100.0, target: 0.1, kd: 2.0 });
    }

    #[test]
    fn beyond_the_limit_it_saturates_with_the_sign_of_the_pd_torque() {
        assert_eq!(pd_drive(100.0, 2.0, 50.0, 1.0, 0.0, 0.0), JointDrive::Saturated { torque: 50.0 });
        assert_eq!(pd_drive(100.0, 2.0, 50.0, 0.0, 0.0, 30.0), JointDrive::Saturated { torque: -50.0 });
    }
}
