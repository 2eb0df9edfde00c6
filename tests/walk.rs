//! The walking controller's interface (issue 3 is still open: no walking claims here).

use std::sync::Arc;

use dldl::control::walk::{GaitStyle, Walker};
use dldl::robot::Robot;
use dldl::sim::{Sim, SimParams};

#[test]
fn bad_gait_styles_are_rejected() {
    let r = Arc::new(Robot::by_name("g1").unwrap());
    let sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
    for bad in [
        GaitStyle { step_duration: 0.0, ..GaitStyle::in_place(&r) },
        GaitStyle { double_support: 0.9, ..GaitStyle::in_place(&r) },
        GaitStyle { step_length: f64::NAN, ..GaitStyle::in_place(&r) },
    ] {
        assert!(Walker::new(r.clone(), &sim.state(), bad, 0.02).is_err(), "{bad:?}");
    }
}

#[test]
fn walker_targets_are_finite_and_within_limits() {
    let r = Arc::new(Robot::by_name("g1").unwrap());
    let mut sim = Sim::new(r.clone(), None, SimParams::default()).unwrap();
    let mut w = Walker::new(r.clone(), &sim.state(), GaitStyle::forward(&r, 0.2), 0.02).unwrap();
    for _ in 0..25 {
        let (t, info, _) = w.act(&sim.state());
        assert!(info.dcm.iter().all(|v| v.is_finite()));
        for (q, j) in t.iter().zip(&r.model.joints) {
            assert!(q.is_finite() && *q >= j.lower && *q <= j.upper, "{}: {q}", j.name);
        }
        sim.set_targets(&t).unwrap();
        sim.step_control();
    }
}
