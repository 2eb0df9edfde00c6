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

