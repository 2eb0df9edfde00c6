//! The 3-D views follow their robot: a fixed eye lost it (in the open zone a 40 s
//! episode walks it out of the picture). Each step logs an anchor, the task view's
//! target carried along with the robot's low-passed base, and the view tracks it
//! (`EyeControls3D` tracking_entity). Rerun then keeps the view's direction and
//! distance, which the user may orbit and zoom while it follows; panning hands the
//! camera over.
//!
//! Rerun's tracking puts the eye at 1.5x the tracked entity's bounding sphere from its
//! centre when it begins, so the anchor is a line of zero width (which draws nothing;
//! rerun's lines ignore alpha) across a box whose sphere gives the task view's own
//! distance. Tracking the robot's link entities instead put the eye 1 m from the
//! pelvis, too close to see the obstacles; tracking a logged Pinhole camera lets the
//! user take it only whole, orbiting a point 1 m before the eye with the horizon tilted.

use anyhow::Result;
use nalgebra::{Vector2, Vector3};
use rerun::RecordingStream;

use super::Eye;

/// Time constant of the anchor's low-pass on the base's position (s): on the base
/// itself the view would sway with every step of the gait.
pub const FOLLOW_TAU: f64 = 1.0;

/// How far rerun's tracking puts the eye from the tracked entity's centre, in its
/// bounding sphere's radii (`re_view_spatial` 0.36.3, `eye.rs`).
const TRACKING_RADII: f32 = 1.5;

/// Where the view's anchor is at a control step, from the task's view and the base's path.
#[derive(Clone, Debug)]
pub struct FollowCamera {
    eye: Eye,
    filter: Option<Filter>,
}

#[derive(Clone, Debug)]
struct Filter {
    /// The base where the episode began (the view is the task's there).
    start: Vector2<f64>,
    /// The low-passed base.
    at: Vector2<f64>,
    /// The last base sample and its time.
    base: Vector2<f64>,
    time: f64,
}

impl FollowCamera {
    pub fn new(eye: Eye) -> Self {
        Self { eye, filter: None }
    }

    /// One that joins an episode under way at `time`, the base at `base` after it began
    /// at `start`, with no history to say how far behind the low-pass would be: it
    /// starts on the base.
    pub fn joined(eye: Eye, start: Vector2<f64>, base: Vector2<f64>, time: f64) -> Self {
        Self { eye, filter: Some(Filter { start, at: base, base, time }) }
    }

    /// The anchor at simulated time `time` with the base at `base` (x, y): the task
    /// view's target moved by as far as the low-passed base has come from where it
    /// began. The filter is exact for a base moving linearly between samples, so a
    /// viewer that takes one step in k sees the same path. A time before the last one
    /// starts again (a new episode).
    pub fn target(&mut self, time: f64, base: Vector2<f64>) -> [f32; 3] {
        let f = match &mut self.filter {
            Some(f) if time >= f.time => {
                let dt = time - f.time;
                if dt > 0.0 {
                    // First-order low-pass of a ramp from f.base to base over dt.
                    let slope = (base - f.base) / dt;
                    let a = (-dt / FOLLOW_TAU).exp();
                    f.at = base - slope * FOLLOW_TAU + (f.at - f.base + slope * FOLLOW_TAU) * a;
                }
                f.base = base;
                f.time = time;
                f
            }
            slot => slot.insert(Filter { start: base, at: base, base, time }),
        };
        let d = f.at - f.start;
        let t = self.eye.target;
        [t[0] + d.x as f32, t[1] + d.y as f32, t[2]]
    }

    /// Half the side of the anchor's box: its bounding sphere at [`TRACKING_RADII`]
    /// radii is the task view's distance from eye to target.
    pub fn half_size(&self) -> f32 {
        let distance = (Vector3::from(self.eye.position) - Vector3::from(self.eye.target)).norm();
        distance / (TRACKING_RADII * 3f32.sqrt())
    }
}

/// The anchor's shape at `path` (static): one line from corner to corner of its box,
/// of zero width (drawn nowhere; the transparent colour is for viewers that blend).
pub fn log_anchor(rec: &RecordingStream, path: &rerun::EntityPath, half_size: f32) -> Result<()> {
    let h = half_size;
    rec.log_static(
        path.clone(),
        &rerun::LineStrips3D::new([[[-h, -h, -h], [h, h, h]]]).with_radii([0.0f32]).with_colors([rerun::Color::from_unmultiplied_rgba(0, 0, 0, 0)]),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eye() -> Eye {
        Eye { position: [-3.0, -2.0, 1.8], target: [1.0, 0.0, 0.3] }
    }

    #[test]
    fn the_anchors_sphere_puts_rerun_at_the_views_own_distance() {
        let cam = FollowCamera::new(eye());
        let h = cam.half_size();
        let sphere = (3.0 * h * h).sqrt();
        let distance = (Vector3::from(eye().position) - Vector3::from(eye().target)).norm();
        assert!((TRACKING_RADII * sphere - distance).abs() < 1e-5, "{h} {distance}");
    }

    #[test]
    fn the_anchor_starts_at_the_tasks_target_and_catches_up_with_the_base_at_its_time_constant() {
        let mut cam = FollowCamera::new(eye());
        let start = Vector2::new(-1.0, 0.0);
        assert_eq!(cam.target(0.0, start), eye().target);
        // The base steps 1 m ahead over one 20 ms control step and stays: at one time
        // constant the anchor has come 1 - 0.990 e^-0.98 of it (0.628; 1 - e^-1 =
        // 0.632 for a jump).
        let ahead = start + Vector2::new(1.0, 0.0);
        cam.target(0.02, ahead);
        let p = cam.target(FOLLOW_TAU, ahead);
        assert!((p[0] - (eye().target[0] + 0.6284)).abs() < 1e-3, "{p:?}");
        assert_eq!((p[1], p[2]), (eye().target[1], eye().target[2]), "only x moved");
        // Long after, it sits 1 m on.
        let p = cam.target(30.0, ahead);
        assert!((p[0] - (eye().target[0] + 1.0)).abs() < 1e-4, "{p:?}");
    }

    #[test]
    fn a_walking_base_sampled_every_step_or_one_in_eight_gives_the_same_anchor() {
        // 0.5 m/s along x with a sway in y, sampled at 50 Hz and at 50 / 8 Hz.
        let base = |t: f64| Vector2::new(0.5 * t, 0.05 * (t * std::f64::consts::PI).sin());
        let (mut every, mut thinned) = (FollowCamera::new(eye()), FollowCamera::new(eye()));
        let (mut a, mut b) = ([0.0; 3], [0.0; 3]);
        for k in 0..=400 {
            let t = k as f64 * 0.02;
            a = every.target(t, base(t));
            if k % 8 == 0 {
                b = thinned.target(t, base(t));
            }
        }
        // After 8 s at 0.5 m/s: about 3.5 m on (4 m less the ~0.5 m lag of a 1 s filter).
        assert!((a[0] - eye().target[0] - 3.5).abs() < 0.05, "{a:?}");
        // Exact in x (a ramp); the sway is not linear between the thinned samples. A
        // filter taking each sample as held over the gap was 0.034 m off in x.
        assert!((a[0] - b[0]).abs() < 1e-5 && (a[1] - b[1]).abs() < 6e-4, "{a:?} vs {b:?}");
    }

    #[test]
    fn one_joining_an_episode_starts_on_the_base_moved_from_the_start() {
        let mut cam = FollowCamera::joined(eye(), Vector2::new(-1.0, 0.0), Vector2::new(1.5, 0.25), 8.0);
        let p = cam.target(8.0, Vector2::new(1.5, 0.25));
        assert!((p[0] - (eye().target[0] + 2.5)).abs() < 1e-6 && (p[1] - (eye().target[1] + 0.25)).abs() < 1e-6, "{p:?}");
    }

    #[test]
    fn a_time_before_the_last_begins_again_at_the_tasks_target() {
        let mut cam = FollowCamera::new(eye());
        cam.target(0.0, Vector2::new(0.0, 0.0));
        cam.target(10.0, Vector2::new(4.0, 1.0));
        assert_eq!(cam.target(0.02, Vector2::new(7.0, 7.0)), eye().target);
    }
}
