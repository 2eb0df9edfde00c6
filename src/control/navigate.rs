//! Keeping to a task's line and steering around obstacles on it: a velocity
//! command across the line that moves the robot beside a box ahead, back onto the
//! line once past it, and holds it on the line in between (in the side corridor the
//! line is the corridor's middle, and "across" is the robot's forward axis).

use nalgebra::{Isometry3, UnitQuaternion, Vector2, Vector3};

use super::walk::GaitStyle;

use crate::sim::{Scene, Task};

#[derive(Clone, Debug)]
pub struct Navigator {
    origin: Vector2<f64>,
    direction: Vector2<f64>,
    /// Obstacles as (progress range, offset range) along / across the line.
    boxes: Vec<([f64; 2], [f64; 2])>,
    /// Half the robot's width plus a margin (m).
    pub clearance: f64,
    /// Start moving aside this far ahead of a box (m).
    pub lookahead: f64,
    /// Proportional gain on the offset error (1/s) and the speed limit (m/s).
    pub gain: f64,
    pub max_lateral: f64,
    /// Away from obstacles, steer back onto the line (true) or leave the robot where
    /// its own gait takes it (false: sideways drift is diversity on open floor).
    pub hold_line: bool,
}

impl Navigator {
    /// For `task` in `scene`, with boxes of kind `obstacle` to steer around.
    pub fn new(scene: &Scene, task: &Task, robot_half_width: f64) -> Self {
        let origin = task.start.translation.vector.xy();
        let direction = task.direction;
        let left = Vector2::new(-direction.y, direction.x);
        let boxes = scene
            .objects
            .iter()
            .filter(|o| o.kind == "obstacle")
            .map(|o| {
                // The box's footprint corners, in line coordinates.
                let (mut s, mut d) = ([f64::INFINITY, f64::NEG_INFINITY], [f64::INFINITY, f64::NEG_INFINITY]);
                for (sx, sy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
                    let c = o.pose * nalgebra::Point3::new(sx * o.half.x, sy * o.half.y, 0.0);
                    let r = c.coords.xy() - origin;
                    let (ps, pd) = (r.dot(&direction), r.dot(&left));
                    s = [s[0].min(ps), s[1].max(ps)];
                    d = [d[0].min(pd), d[1].max(pd)];
                }
                (s, d)
            })
            .collect();
        Self { origin, direction, boxes, clearance: robot_half_width + 0.15, lookahead: 4.0, gain: 0.5, max_lateral: 0.12, hold_line: true }
    }

    /// For `robot`, whose half width (default pose, collision shapes) sets the clearance.
    pub fn for_robot(scene: &Scene, task: &Task, robot: &crate::robot::Robot) -> Self {
        let poses = robot.model.forward_kinematics(&Isometry3::identity(), &robot.table.q_default);
        let (lo, hi) = robot.model.collision_bounds(&poses);
        Self::new(scene, task, (hi.y - lo.y) / 2.0)
    }

    /// The rule collection and evaluation share: in the corridor and the door frame the
    /// robot keeps to the line; on open floor it drifts freely (sideways drift is
    /// diversity) but still rounds the box.
    pub fn for_task(scene: &Scene, task_name: &str, robot: &crate::robot::Robot) -> anyhow::Result<Self> {
        let mut n = Self::for_robot(scene, scene.task(task_name)?, robot);
        n.hold_line = task_name != "open";
        Ok(n)
    }

    /// Where across the line the robot should be at progress `s` (m, + left).
    pub fn target_offset(&self, s: f64, d: f64) -> f64 {
        self.avoid(s, d).unwrap_or(0.0)
    }

    /// The offset that clears an obstacle near progress `s`, if one is near.
    fn avoid(&self, s: f64, d: f64) -> Option<f64> {
        let mut target = None;
        for (bs, bd) in &self.boxes {
            let near = s > bs[0] - self.lookahead && s < bs[1] + self.clearance;
            let (lo, hi) = (bd[0] - self.clearance, bd[1] + self.clearance);
            let t: f64 = target.unwrap_or(if self.hold_line { 0.0 } else { d });
            if near && t > lo && t < hi {
                // Pass on the side the robot is already nearer to.
                target = Some(if (d - lo).abs() < (hi - d).abs() { lo } else { hi });
            }
        }
        target
    }

    /// Speed command across the line (m/s, + left of the direction of travel) at base position `p`.
    pub fn lateral_speed(&self, p: Vector2<f64>) -> f64 {
        let r = p - self.origin;
        let left = Vector2::new(-self.direction.y, self.direction.x);
        let (s, d) = (r.dot(&self.direction), r.dot(&left));
        let target = match self.avoid(s, d) {
            Some(t) => t,
            None if self.hold_line => 0.0,
            None => return 0.0,
        };
        (self.gain * (target - d)).clamp(-self.max_lateral, self.max_lateral)
    }

    /// The same command as a world-frame velocity.
    pub fn correction(&self, p: Vector2<f64>) -> Vector2<f64> {
        Vector2::new(-self.direction.y, self.direction.x) * self.lateral_speed(p)
    }

    /// `style` with the correction at base pose `base` added in the robot's heading
    /// frame: to the lateral speed when it walks along the line, to the step length
    /// when it side-steps along it.
    pub fn steer(&self, style: &GaitStyle, base: &Isometry3<f64>) -> GaitStyle {
        let (_, _, yaw) = base.rotation.euler_angles();
        let c = self.correction(base.translation.vector.xy());
        let v = UnitQuaternion::from_euler_angles(0.0, 0.0, -yaw) * Vector3::new(c.x, c.y, 0.0);
        GaitStyle { step_length: style.step_length + v.x * style.step_duration, lateral_speed: style.lateral_speed + v.y, ..*style }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scene::default_scene_path;

    #[test]
    fn steers_beside_the_box_and_back_onto_the_line() {
        let scene = Scene::load(&default_scene_path(), 1.3, Some("open")).unwrap();
        let task = scene.task("open").unwrap();
        let n = Navigator::new(&scene, task, 0.27);
        let o = task.start.translation.vector.xy();
        // Far from the box (2 m behind the start): stay on the line.
        assert_eq!(n.lateral_speed(o - task.direction * 2.0), 0.0);
        // Just before the box (1.5 H ahead of the zone origin, the start 1 H behind it): move aside.
        let before = o + task.direction * (2.5 * 1.3 - 0.4);
        assert!(n.lateral_speed(before).abs() > 0.1);
        // Beside it already: hold the offset.
        let target = n.target_offset(2.5 * 1.3, 0.0);
        assert!(target.abs() > 0.26 + 0.27, "{target}");
        let beside = before + Vector2::new(-task.direction.y, task.direction.x) * target;
        assert!(n.lateral_speed(beside).abs() < 1e-9);
        // Well past it: back to the line.
        let past = o + task.direction * 6.0 + Vector2::new(-task.direction.y, task.direction.x) * target;
        assert!(n.lateral_speed(past) * target < 0.0);
    }
}
