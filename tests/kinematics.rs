//! Leg forward/inverse kinematics round trips.

use dldl::robot::kinematics::{Chain, IkOptions};
use dldl::robot::Robot;

/// Small deterministic generator in [0, 1).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[test]
fn leg_ik_reaches_poses_made_by_forward_kinematics() {
    let mut rng = Lcg(7);
    for name in ["g1", "h1_2"] {
        let r = Robot::by_name(name).unwrap();
        for &foot in &r.feet {
            let chain = Chain::to_link(&r.model, foot).unwrap();
            assert_eq!(chain.joints.len(), 6, "{name}: a leg has six joints");
            for trial in 0..50 {
                // A pose within ±0.35 rad of standing, 0.05 rad inside the limits, knee bent
                // by at least 0.2 rad (the walking workspace; a straight knee is singular).
                let mut q = r.table.q_default.clone();
                for &j in &chain.joints {
                    let s = &r.model.joints[j];
                    let lower = if s.name.contains("knee") { 0.2 } else { s.lower + 0.05 };
                    q[j] = (q[j] + (rng.next() - 0.5) * 0.7).clamp(lower, s.upper - 0.05);
                }
                let (target, _) = chain.forward(&r.model, &q);
                let sol = chain.inverse(&r.model, &target, &r.table.q_default, &IkOptions::default());
                assert!(sol.position_error < 1e-6 && sol.rotation_error < 1e-6, "{name} foot {foot} trial {trial}: {sol:?}");
                let (reached, _) = chain.forward(&r.model, &sol.q);
                assert!((reached.translation.vector - target.translation.vector).norm() < 1e-6);
                for &j in &chain.joints {
                    let s = &r.model.joints[j];
                    assert!(sol.q[j] >= s.lower && sol.q[j] <= s.upper);
                }
                // Only the chain's joints move.
                for j in (0..q.len()).filter(|j| !chain.joints.contains(j)) {
                    assert_eq!(sol.q[j], r.table.q_default[j]);
                }
            }
        }
    }
}

/// The chain's FK (which the IK test above checks itself with) against the whole body's,
/// position and orientation, at standing and at random leg poses of both robots.
#[test]
fn forward_kinematics_of_the_chain_matches_the_whole_body_fk() {
    let mut rng = Lcg(11);
    for name in ["g1", "h1_2"] {
        let r = Robot::by_name(name).unwrap();
        for &foot in &r.feet {
            let chain = Chain::to_link(&r.model, foot).unwrap();
            for trial in 0..20 {
                let mut q = r.table.q_default.clone();
                if trial > 0 {
                    for &j in &chain.joints {
                        let s = &r.model.joints[j];
                        q[j] = s.lower + rng.next() * (s.upper - s.lower);
                    }
                }
                let whole = r.model.forward_kinematics(&nalgebra::Isometry3::identity(), &q)[foot];
                let (tip, _) = chain.forward(&r.model, &q);
                let (dp, dr) = ((tip.translation.vector - whole.translation.vector).norm(), tip.rotation.angle_to(&whole.rotation));
                assert!(dp < 1e-12 && dr < 1e-9, "{name} foot {foot} trial {trial}: {dp} m, {dr} rad");
            }
        }
    }
}

#[test]
fn an_unreachable_target_reports_its_error() {
    let r = Robot::by_name("g1").unwrap();
    let chain = Chain::to_link(&r.model, r.feet[0]).unwrap();
    let (mut target, _) = chain.forward(&r.model, &r.table.q_default);
    target.translation.vector.z -= 1.0; // a metre below a straight leg
    let sol = chain.inverse(&r.model, &target, &r.table.q_default, &IkOptions::default());
    assert!(sol.position_error > 0.3, "{sol:?}");
}
