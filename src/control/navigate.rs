//! Steering around obstacles on a task's line: a lateral-speed command that moves
//! the robot beside a box ahead and back onto the line once past it.

use nalgebra::Vector2;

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
        Self { origin, direction, boxes, clearance: robot_half_width + 0.08, lookahead: 2.0, gain: 0.8, max_lateral: 0.15 }
    }

    /// Where across the line the robot should be at progress `s` (m, + left).
    pub fn target_offset(&self, s: f64, d: f64) -> f64 {
        let mut target: f64 = 0.0;
        for (bs, bd) in &self.boxes {
            let near = s > bs[0] - self.lookahead && s < bs[1] + self.clearance;
            let (lo, hi) = (bd[0] - self.clearance, bd[1] + self.clearance);
            if near && target > lo && target < hi {
                // Pass on the side the robot is already nearer to.
                target = if (d - lo).abs() < (hi - d).abs() { lo } else { hi };
            }
        }
        target
    }

    /// Lateral speed command (m/s, + left of the direction of travel) at base position `p`.
    pub fn lateral_speed(&self, p: Vector2<f64>) -> f64 {
        let r = p - self.origin;
        let left = Vector2::new(-self.direction.y, self.direction.x);
        let (s, d) = (r.dot(&self.direction), r.dot(&left));
        (self.gain * (self.target_offset(s, d) - d)).clamp(-self.max_lateral, self.max_lateral)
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
        // At the start, far from the box: stay on the line.
        assert_eq!(n.lateral_speed(o), 0.0);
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
