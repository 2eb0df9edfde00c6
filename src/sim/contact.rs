//! Contact classification: which links touch the floor, and which non-foot
//! links touch anything (floor, scene or the robot itself).

use nalgebra::Vector3;

use super::scene::Scene;
use crate::robot::Robot;

/// What a robot link touches.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Other {
    Floor,
    /// Index into the scene's objects.
    Object(usize),
    /// Another link of the robot.
    Link(usize),
}

#[derive(Clone, Debug)]
pub struct ContactPoint {
    pub link: usize,
    pub other: Other,
    /// World position (m).
    pub position: Vector3<f64>,
    /// Force on the link (N), world frame, normal part.
    pub force: Vector3<f64>,
}

/// Contacts of one control period (or one physics step).
#[derive(Clone, Debug, Default)]
pub struct Contacts {
    /// Per link: touched the floor.
    pub on_floor: Vec<bool>,
    /// Non-foot link touching something: (link, other), each once; a self-contact
    /// between two non-foot links appears from both sides.
    pub non_foot: Vec<(usize, Other)>,
    /// Foot touching a scene object (stepping on cargo): (foot link, object).
    pub feet_on_objects: Vec<(usize, usize)>,
    /// Points of the last physics step.
    pub points: Vec<ContactPoint>,
}

impl Contacts {
    /// Measured centre of pressure (the ZMP on flat floor): floor contact points of
    /// the last physics step weighted by their normal force; None off the floor.
    pub fn floor_cop(&self) -> Option<Vector3<f64>> {
        let (mut sum, mut weight) = (Vector3::zeros(), 0.0);
        for c in self.points.iter().filter(|c| c.other == Other::Floor) {
            let f = c.force.z.max(0.0);
            sum += c.position * f;
            weight += f;
        }
        (weight > 1e-6).then(|| sum / weight)
    }

    /// Support polygon: convex hull (counter-clockwise, x-y) of the floor contact points.
    pub fn support_polygon(&self) -> Vec<[f64; 2]> {
        let pts: Vec<[f64; 2]> = self.points.iter().filter(|c| c.other == Other::Floor).map(|c| [c.position.x, c.position.y]).collect();
        convex_hull(pts)
    }

    pub fn new(links: usize) -> Self {
        Self { on_floor: vec![false; links], ..Default::default() }
    }

    pub fn clear(&mut self) {
        self.on_floor.iter_mut().for_each(|c| *c = false);
        self.non_foot.clear();
        self.feet_on_objects.clear();
        self.points.clear();
    }

    pub(crate) fn add_non_foot(&mut self, link: usize, other: Other) {
        if !self.non_foot.contains(&(link, other)) {
            self.non_foot.push((link, other));
        }
    }

    /// A non-foot link touched the floor or a scene object (the episode-ending kind).
    pub fn non_foot_with_scene(&self) -> bool {
        self.non_foot.iter().any(|(_, o)| !matches!(o, Other::Link(_)))
    }
}

/// "left_elbow_link touches conveyor_rail (conveyor)".
pub fn describe_contact(robot: &Robot, scene: Option<&Scene>, (link, other): &(usize, Other)) -> String {
    let name = |l: usize| robot.model.links[l].name.clone();
    let what = match other {
        Other::Floor => "the floor".to_string(),
        Other::Link(l) => name(*l),
        Other::Object(k) => scene
            .and_then(|s| s.objects.get(*k))
            .map(|o| format!("{} ({})", o.name, o.kind))
            .unwrap_or_else(|| format!("scene object #{k}")),
    };
    format!("{} touches {what}", name(*link))
}


/// Andrew's monotone chain; counter-clockwise, no repeated first point.
pub fn convex_hull(mut pts: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 { Box::new(pts.iter()) } else { Box::new(pts.iter().rev()) };
        for &p in iter {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

#[cfg(test)]
mod tests {
    use super::convex_hull;

    #[test]
    fn hull_of_a_square_with_inner_points() {
        let pts = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5], [0.2, 0.7], [1.0, 0.5]];
        assert_eq!(convex_hull(pts), vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]);
    }
}
