//! The robot model every later stage reads: a tree of rigid links joined by
//! actuated revolute joints, with fixed links already merged into their parents.

use std::path::PathBuf;

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

/// Mass properties of one (merged) link, in the link frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Inertial {
    pub mass: f64,
    /// Centre of mass in the link frame.
    pub com: Vector3<f64>,
    /// Inertia tensor about the centre of mass, in link axes.
    pub inertia: Matrix3<f64>,
}

impl Inertial {
    pub fn zero() -> Self {
        Self { mass: 0.0, com: Vector3::zeros(), inertia: Matrix3::zeros() }
    }
}

/// Collision or visual primitive. Capsules and cylinders run along the shape's local z axis.
#[derive(Clone, Debug, PartialEq)]
pub enum Geom {
    Box { half: Vector3<f64> },
    Capsule { half_length: f64, radius: f64 },
    Cylinder { half_length: f64, radius: f64 },
    Sphere { radius: f64 },
    /// Convex proxy of a mesh (the hull of its vertices, in the shape frame).
    Hull { points: Vec<Point3<f64>>, source: PathBuf },
}

#[derive(Clone, Debug, PartialEq)]
pub struct Shape {
    /// Pose of the shape in the link frame.
    pub pose: Isometry3<f64>,
    pub geom: Geom,
}

#[derive(Clone, Debug)]
pub struct Link {
    pub name: String,
    /// Index of the parent link; `None` for the floating base.
    pub parent: Option<usize>,
    /// Index into [`RobotModel::joints`] of the joint that moves this link.
    pub joint: Option<usize>,
    pub inertial: Inertial,
    pub collisions: Vec<Shape>,
    pub visuals: Vec<Shape>,
    /// Names of the fixed-jointed URDF links merged into this one.
    pub merged: Vec<String>,
}

/// One actuated revolute joint, with the limits of the official model.
#[derive(Clone, Debug, PartialEq)]
pub struct JointSpec {
    pub name: String,
    pub parent: usize,
    pub child: usize,
    /// Pose of the joint (= child link) frame in the parent link frame at q = 0.
    pub origin: Isometry3<f64>,
    /// Rotation axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    pub lower: f64,
    pub upper: f64,
    /// Effort limit (N·m).
    pub effort: f64,
    /// Velocity limit (rad/s).
    pub velocity: f64,
}

/// Where an original URDF link ended up after merging.
#[derive(Clone, Debug)]
pub struct Frame {
    pub link: usize,
    pub pose: Isometry3<f64>,
}

#[derive(Clone, Debug)]
pub struct RobotModel {
    pub name: String,
    pub source: PathBuf,
    /// Root first; every parent comes before its children.
    pub links: Vec<Link>,
    /// Actuated joints in URDF order (the action order).
    pub joints: Vec<JointSpec>,
    /// Every URDF link name (merged or not) -> link and pose in it.
    pub frames: Vec<(String, Frame)>,
    /// Problems that were worked around while loading (missing meshes, floored inertias).
    pub warnings: Vec<String>,
}

impl RobotModel {
    pub fn total_mass(&self) -> f64 {
        self.links.iter().map(|l| l.inertial.mass).sum()
    }

    pub fn joint_names(&self) -> Vec<&str> {
        self.joints.iter().map(|j| j.name.as_str()).collect()
    }

    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// A URDF link name (possibly merged away) -> its merged link and pose there.
    pub fn frame(&self, name: &str) -> Option<&Frame> {
        self.frames.iter().find(|(n, _)| n == name).map(|(_, f)| f)
    }

    /// Forward kinematics: world pose of every link for a base pose and joint positions
    /// (in joint order).
    pub fn forward_kinematics(&self, base: &Isometry3<f64>, q: &[f64]) -> Vec<Isometry3<f64>> {
        assert_eq!(q.len(), self.joints.len(), "one position per actuated joint");
        let mut poses = vec![Isometry3::identity(); self.links.len()];
        for i in 0..self.links.len() {
            poses[i] = match (self.links[i].parent, self.links[i].joint) {
                (Some(p), Some(j)) => poses[p] * self.joints[j].transform(q[j]),
                _ => *base,
            };
        }
        poses
    }

    /// Links distal of each joint (the joint's child and all its descendants).
    pub fn subtrees(&self) -> Vec<Vec<usize>> {
        let mut out = vec![Vec::new(); self.joints.len()];
        for i in 0..self.links.len() {
            let mut cur = Some(i);
            while let Some(c) = cur {
                if let Some(j) = self.links[c].joint {
                    out[j].push(i);
                }
                cur = self.links[c].parent;
            }
        }
        out
    }

    /// Whole-body centre of mass in world coordinates for given link poses.
    pub fn com(&self, poses: &[Isometry3<f64>]) -> Vector3<f64> {
        let mut acc = Vector3::zeros();
        for (l, p) in self.links.iter().zip(poses) {
            acc += l.inertial.mass * (p * Point3::from(l.inertial.com)).coords;
        }
        acc / self.total_mass()
    }

    /// World-axis-aligned bounds of all collision shapes, for given link poses.
    pub fn collision_bounds(&self, poses: &[Isometry3<f64>]) -> (Vector3<f64>, Vector3<f64>) {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for (i, pose) in poses.iter().enumerate().take(self.links.len()) {
            if let Some((l, h)) = self.link_bounds(i, pose) {
                lo = lo.inf(&l);
                hi = hi.sup(&h);
            }
        }
        (lo, hi)
    }

    /// World-axis-aligned bounds of one link's collision shapes at `pose`; `None` without shapes.
    pub fn link_bounds(&self, link: usize, pose: &Isometry3<f64>) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for s in &self.links[link].collisions {
            for c in s.geom.sample_points() {
                let w = (pose * s.pose * c).coords;
                lo = lo.inf(&w);
                hi = hi.sup(&w);
            }
        }
        lo.x.is_finite().then_some((lo, hi))
    }
}

impl JointSpec {
    /// Parent-to-child transform at joint position `q`.
    pub fn transform(&self, q: f64) -> Isometry3<f64> {
        self.origin * Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&self.axis, q))
    }
}

impl Geom {
    /// Points whose convex hull bounds the shape (corners of its box hull).
    pub fn sample_points(&self) -> Vec<Point3<f64>> {
        let corners = |h: Vector3<f64>| -> Vec<Point3<f64>> {
            let mut v = Vec::with_capacity(8);
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    for sz in [-1.0, 1.0] {
                        v.push(Point3::new(sx * h.x, sy * h.y, sz * h.z));
                    }
                }
            }
            v
        };
        match self {
            Geom::Box { half } => corners(*half),
            Geom::Capsule { half_length, radius } => corners(Vector3::new(*radius, *radius, half_length + radius)),
            Geom::Cylinder { half_length, radius } => corners(Vector3::new(*radius, *radius, *half_length)),
            Geom::Sphere { radius } => corners(Vector3::repeat(*radius)),
            Geom::Hull { points, .. } => points.clone(),
        }
    }
}
