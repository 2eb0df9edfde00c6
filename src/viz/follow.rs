//! The 3-D views' follow camera: the task's view, carried along as the robot walks.
//! A fixed eye lost the robot: in the open zone it is a few pixels tall by the end of
//! a 40 s episode. Rerun's own entity tracking frames the entity at 1.5x its box, too
//! close to see the obstacles, so we log a camera (a Pinhole with a pose per step) and
//! the view tracks it; dragging the view hands the camera back to the user.

use anyhow::Result;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};
use rerun::RecordingStream;

use super::Eye;

/// Time constant of the camera's low-pass on the base's position (s): a camera on the
/// base itself would sway with every step of the gait.
pub const FOLLOW_TAU: f64 = 1.0;

/// The camera's vertical field of view: the viewer's own default eye's (55 degrees).
pub const FOV_Y: f32 = 55.0 * std::f32::consts::PI / 180.0;

/// Where the camera is at a control step, from the task's view and the base's path.
#[derive(Clone, Debug)]
pub struct FollowCamera {
    eye: Eye,
    anchor: Option<Anchor>,
}

#[derive(Clone, Debug)]
struct Anchor {
    /// The base where the episode began (the view is the task's there).
    start: Vector2<f64>,
    /// The low-passed base.
    at: Vector2<f64>,
    time: f64,
}

impl FollowCamera {
    pub fn new(eye: Eye) -> Self {
        Self { eye, anchor: None }
    }

    /// The camera's position and its rotation (RDF camera axes into the world) at
    /// simulated time `time` with the base at `base` (x, y): the task's view moved by
    /// as far as the low-passed base has come from where it began. The filter runs on
    /// time, not on calls, so a viewer that takes one step in k sees the same path. A
    /// time before the last one starts again (a new episode).
    pub fn pose(&mut self, time: f64, base: Vector2<f64>) -> ([f32; 3], UnitQuaternion<f32>) {
        let a = match &mut self.anchor {
            Some(a) if time >= a.time => {
                let k = 1.0 - (-(time - a.time) / FOLLOW_TAU).exp();
                a.at += (base - a.at) * k;
                a.time = time;
                a
            }
            slot => slot.insert(Anchor { start: base, at: base, time }),
        };
        let d = a.at - a.start;
        let moved = |p: [f32; 3]| [p[0] + d.x as f32, p[1] + d.y as f32, p[2]];
        let (position, target) = (moved(self.eye.position), moved(self.eye.target));
        (position, look_at(position, target))
    }
}

/// The rotation of a camera at `eye` looking at `target`, z up: its axes right, down
/// and forward (RDF, the Pinhole's default) as world directions.
pub fn look_at(eye: [f32; 3], target: [f32; 3]) -> UnitQuaternion<f32> {
    let forward = (Vector3::from(target) - Vector3::from(eye)).normalize();
    let across = forward.cross(&Vector3::z());
    // Straight down or up: any horizontal right will do.
    let right = if across.norm() < 1e-6 { Vector3::x() } else { across.normalize() };
    let down = forward.cross(&right);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, down, forward])))
}

/// The camera at `path` (static): a Pinhole with the viewer's field of view, its
/// frustum drawn nowhere (transparent, no width, before the near plane), since the
/// view that tracks it looks through it.
pub fn log_camera(rec: &RecordingStream, path: &rerun::EntityPath) -> Result<()> {
    rec.log_static(
        path.clone(),
        &rerun::Pinhole::from_fov_and_aspect_ratio(FOV_Y, 16.0 / 10.0)
            .with_image_plane_distance(0.001)
            .with_color(rerun::Color::from_unmultiplied_rgba(0, 0, 0, 0))
            .with_line_width(0.0),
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
    fn the_camera_looks_at_its_target_with_the_image_upright() {
        let (e, t) = ([-3.0f32, -2.0, 1.8], [1.0f32, 0.0, 0.3]);
        let q = look_at(e, t);
        let forward = q * Vector3::z();
        let want = (Vector3::from(t) - Vector3::from(e)).normalize();
        assert!((forward - want).norm() < 1e-5, "{forward:?} vs {want:?}");
        // Image right is level, image down points down.
        assert!((q * Vector3::x()).z.abs() < 1e-6);
        assert!((q * Vector3::y()).z < 0.0);
        // Straight down still gives a rotation.
        let down = look_at([0.0, 0.0, 2.0], [0.0, 0.0, 0.0]) * Vector3::z();
        assert!((down + Vector3::z()).norm() < 1e-5, "{down:?}");
    }

    #[test]
    fn the_camera_starts_at_the_tasks_view_and_catches_up_with_the_base_at_its_time_constant() {
        let mut cam = FollowCamera::new(eye());
        let start = Vector2::new(-1.0, 0.0);
        let (p, q) = cam.pose(0.0, start);
        assert_eq!(p, eye().position);
        assert!((q * Vector3::z() - look_at(eye().position, eye().target) * Vector3::z()).norm() < 1e-6);
        // The base jumps 1 m ahead: after one time constant the camera has come 63 % of it.
        let ahead = start + Vector2::new(1.0, 0.0);
        let (p, _) = cam.pose(FOLLOW_TAU, ahead);
        assert!((p[0] - (eye().position[0] + 0.632)).abs() < 1e-3, "{p:?}");
        assert_eq!((p[1], p[2]), (eye().position[1], eye().position[2]), "only x moved");
        // Steps of 20 ms reach the same point as one step of the same time.
        let mut fine = FollowCamera::new(eye());
        fine.pose(0.0, start);
        let mut p2 = [0.0; 3];
        for i in 1..=50 {
            p2 = fine.pose(i as f64 * 0.02, ahead).0;
        }
        assert!((p2[0] - p[0]).abs() < 1e-4, "{p2:?} vs {p:?}");
        // Long after, it sits 1 m on, looking the same way.
        let (p, q) = cam.pose(30.0, ahead);
        assert!((p[0] - (eye().position[0] + 1.0)).abs() < 1e-4, "{p:?}");
        assert!((q * Vector3::z() - look_at(eye().position, eye().target) * Vector3::z()).norm() < 1e-5);
    }

    #[test]
    fn a_time_before_the_last_begins_again_at_the_tasks_view() {
        let mut cam = FollowCamera::new(eye());
        cam.pose(0.0, Vector2::new(0.0, 0.0));
        cam.pose(10.0, Vector2::new(4.0, 1.0));
        let (p, _) = cam.pose(0.02, Vector2::new(7.0, 7.0));
        assert_eq!(p, eye().position);
    }
}
