//! The warehouse (`assets/scenes/warehouse.toml`): zones of boxes and one task per zone,
//! every length in units of the robot's standing height so one file fits both robots.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector2, Vector3};
use serde::Deserialize;

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneSpec {
    pub name: String,
    pub floor_friction: f64,
    pub zones: Vec<ZoneSpec>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZoneSpec {
    /// Also the task name (`open`, `side`, `sneak`).
    pub name: String,
    pub description: String,
    /// Zone origin in the warehouse, (x, y) in H.
    pub origin: [f64; 2],
    pub task: TaskSpec,
    /// Where the viewer's 3-D camera starts (else the viewer's own choice, which in
    /// the narrow passage looked from behind the cargo stacks).
    #[serde(default)]
    pub view: Option<ViewSpec>,
    #[serde(default)]
    pub objects: Vec<ObjectSpec>,
}

/// A camera: its position and the point it looks at, (x, y, z) in H in the zone frame.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewSpec {
    pub eye: [f64; 3],
    pub target: [f64; 3],
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    /// Start (x, y) in H in the zone frame, and yaw (rad).
    pub start: [f64; 3],
    /// Direction of travel in the zone frame (normalised on load).
    pub direction: [f64; 2],
    /// Distance along `direction` that completes the task (H).
    pub goal_distance: f64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    pub name: String,
    /// What it is, one of [`OBJECT_KINDS`]: for contact reports and colour; the
    /// navigator steers around `obstacle`s.
    pub kind: String,
    /// Box centre in the zone frame (H).
    pub center: [f64; 3],
    /// Full edge lengths (H).
    pub size: [f64; 3],
    #[serde(default)]
    pub yaw: f64,
}

/// One static box of the scene, in metres, world frame.
#[derive(Clone, Debug)]
pub struct SceneObject {
    pub name: String,
    pub kind: String,
    pub zone: String,
    pub pose: Isometry3<f64>,
    pub half: Vector3<f64>,
}

#[derive(Clone, Debug)]
pub struct Task {
    pub name: String,
    pub description: String,
    /// Start pose of the base projected on the floor (z = 0), world frame.
    pub start: Isometry3<f64>,
    pub direction: Vector2<f64>,
    pub goal_distance: f64,
    /// The zone's camera (eye, target), world frame, metres.
    pub view: Option<(Point3<f64>, Point3<f64>)>,
}

#[derive(Clone, Debug)]
pub struct Scene {
    pub name: String,
    pub source: PathBuf,
    /// Robot height the zones were scaled to (m).
    pub scale: f64,
    pub floor_friction: f64,
    pub objects: Vec<SceneObject>,
    pub tasks: Vec<Task>,
}

/// The warehouse's tasks (zones), as the tools offer them.
pub const TASKS: [&str; 3] = ["open", "side", "sneak"];

/// The largest size or distance a scene may give, in robot heights: parry's contact
/// query panicked on a box 1e20 across, and a scene this large is a typo.
pub const MAX_EXTENT: f64 = 1e4;

/// The kinds a scene's object may be. Checked: a misspelt `obstacle` would be walked
/// into, as the navigator steers only around those.
pub const OBJECT_KINDS: [&str; 5] = ["door_frame", "shutter", "conveyor", "cargo", "obstacle"];

/// The floor a robot starting in its default pose needs clear, in robot heights:
/// ahead of the base, behind it, and to each side. Measured (tests/scene.rs): a box
/// ahead touched the G1 within 0.2 s of standing up to 0.09 H away (not at 0.10),
/// behind up to 0.06 H, beside up to 0.18 H (its hands; the H1-2 needed less); each
/// with 0.01 H more. The side zone's start, its back 0.105 H from the conveyor's rail,
/// passes.
pub const START_FOOTPRINT: [f64; 3] = [0.11, 0.08, 0.20];

/// How high the start must be clear, in robot heights: a box whose bottom was up to
/// 1.015 H above the floor touched the G1's head within 0.2 s of standing (a review,
/// 2026-12-24; 1.01 H the H1-2's); 0.015 H more.
/// (Both this and [`START_FOOTPRINT`] were measured when contacts up to 2 cm apart
/// counted as touching, before `sim::TOUCH_DISTANCE`: they leave that much more room.)
pub const START_HEADROOM: f64 = 1.03;

/// Whether two rectangles on the floor (centre, yaw, half extents) overlap, by the
/// separating-axis test on their four edge directions.
fn rects_overlap(a: (Vector2<f64>, f64, Vector2<f64>), b: (Vector2<f64>, f64, Vector2<f64>)) -> bool {
    let axes = |yaw: f64| [Vector2::new(yaw.cos(), yaw.sin()), Vector2::new(-yaw.sin(), yaw.cos())];
    let (ax, bx) = (axes(a.1), axes(b.1));
    let d = b.0 - a.0;
    ax.iter().chain(&bx).all(|n| {
        let reach = |r: &[Vector2<f64>; 2], h: &Vector2<f64>| h.x * r[0].dot(n).abs() + h.y * r[1].dot(n).abs();
        d.dot(n).abs() < reach(&ax, &a.2) + reach(&bx, &b.2)
    })
}

/// `assets/scenes/warehouse.toml` (see `fsutil::shipped`).
pub fn default_scene_path() -> PathBuf {
    crate::fsutil::shipped("assets/scenes/warehouse.toml")
}

impl SceneSpec {
    /// A zone (task) named `name` is there, or which are.
    fn has_zone(&self, name: &str) -> Result<()> {
        if !self.zones.iter().any(|z| z.name == name) {
            let names: Vec<&str> = self.zones.iter().map(|z| z.name.as_str()).collect();
            bail!("no zone/task '{name}' (have: {})", names.join(", "));
        }
        Ok(())
    }
}

impl Scene {
    /// Loads a scene scaled to robot height `scale` (m). With `only`, just that zone,
    /// moved to the world origin (a task on its own).
    pub fn load(path: &Path, scale: f64, only: Option<&str>) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read scene {}", path.display()))?;
        let spec: SceneSpec = toml::from_str(&text).with_context(|| format!("invalid scene {}", path.display()))?;
        // A zone the scene lacks is the asker's error, not the scene's.
        if let Some(name) = only {
            spec.has_zone(name).with_context(|| format!("scene {}", path.display()))?;
        }
        Self::from_spec(&spec, scale, only).with_context(|| format!("invalid scene {}", path.display())).map(|mut s| {
            s.source = path.to_path_buf();
            s
        })
    }

    pub fn from_spec(spec: &SceneSpec, scale: f64, only: Option<&str>) -> Result<Self> {
        if !(scale.is_finite() && scale > 0.1) {
            bail!("robot height {scale} m is not a height");
        }
        // Past 10 no floor is (rubber on concrete is about 1); 1e308 had been taken.
        if !(spec.floor_friction.is_finite() && (0.0..=10.0).contains(&spec.floor_friction)) {
            bail!("floor_friction {} must be a number in [0, 10]", super::readable(spec.floor_friction));
        }
        for (i, z) in spec.zones.iter().enumerate() {
            if spec.zones[..i].iter().any(|o| o.name == z.name) {
                bail!("two zones are named '{}'", z.name);
            }
            let t = &z.task;
            let numbers = z.origin.iter().chain(&t.start).chain(&t.direction).chain([&t.goal_distance]);
            if !numbers.into_iter().all(|v| v.is_finite() && v.abs() <= MAX_EXTENT) {
                bail!("zone '{}': origin and task numbers must be finite and within {MAX_EXTENT} robot heights", z.name);
            }
            if !(Vector2::from(t.direction).norm() > 1e-9 && t.goal_distance > 0.0) {
                bail!("zone '{}': task needs a direction and a positive goal distance", z.name);
            }
            if let Some(v) = &z.view {
                if !v.eye.iter().chain(&v.target).all(|x| x.is_finite()) || v.eye == v.target {
                    bail!("zone '{}': the view's eye and target must be finite and apart", z.name);
                }
            }
            // Every zone's task and objects, not only the one loaded: `collect` on one zone had
            // taken a scene that `eval` of all of them refused.
            for o in &z.objects {
                if !o.size.iter().all(|v| v.is_finite() && *v > 0.0 && *v <= MAX_EXTENT) || !o.center.iter().chain([&o.yaw]).all(|v| v.is_finite() && v.abs() <= MAX_EXTENT) {
                    bail!("zone '{}' object '{}': size must be positive, and numbers finite, all within {MAX_EXTENT} robot heights", z.name, o.name);
                }
                if !OBJECT_KINDS.contains(&o.kind.as_str()) {
                    bail!("zone '{}' object '{}': kind '{}' is none of {} (the navigator steers around 'obstacle's only)", z.name, o.name, o.kind, OBJECT_KINDS.join(", "));
                }
            }
        }
        if let Some(name) = only {
            spec.has_zone(name)?;
        }
        let mut scene = Scene {
            name: spec.name.clone(),
            source: PathBuf::new(),
            scale,
            floor_friction: spec.floor_friction,
            objects: Vec::new(),
            tasks: Vec::new(),
        };
        for z in spec.zones.iter().filter(|z| only.is_none_or(|n| n == z.name)) {
            let origin = if only.is_some() { Vector2::zeros() } else { Vector2::from(z.origin) * scale };
            let d = Vector2::from(z.task.direction);
            let [sx, sy, yaw] = z.task.start;
            scene.tasks.push(Task {
                name: z.name.clone(),
                description: z.description.clone(),
                start: Isometry3::from_parts(
                    Translation3::new(origin.x + sx * scale, origin.y + sy * scale, 0.0),
                    UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
                ),
                direction: d.normalize(),
                goal_distance: z.task.goal_distance * scale,
                view: z.view.as_ref().map(|v| {
                    let world = |p: [f64; 3]| Point3::new(origin.x + p[0] * scale, origin.y + p[1] * scale, p[2] * scale);
                    (world(v.eye), world(v.target))
                }),
            });
            for o in &z.objects {
                let c = Vector3::from(o.center) * scale;
                scene.objects.push(SceneObject {
                    name: o.name.clone(),
                    kind: o.kind.clone(),
                    zone: z.name.clone(),
                    pose: Isometry3::from_parts(
                        Translation3::new(origin.x + c.x, origin.y + c.y, c.z),
                        UnitQuaternion::from_euler_angles(0.0, 0.0, o.yaw),
                    ),
                    half: Vector3::from(o.size) * scale / 2.0,
                });
            }
        }
        // A start in or against a box puts the robot's body in it: the episode ends on
        // contact at its first step, which says nothing of the policy.
        let [ahead, behind, side] = START_FOOTPRINT.map(|v| v * scale);
        let half = Vector2::new((ahead + behind) / 2.0, side);
        for t in &scene.tasks {
            let yaw = t.start.rotation.euler_angles().2;
            let centre = t.start.translation.vector.xy() + Vector2::new(yaw.cos(), yaw.sin()) * (ahead - behind) / 2.0;
            let at = (centre, yaw, half);
            for o in scene.objects.iter().filter(|o| o.pose.translation.z - o.half.z < START_HEADROOM * scale && o.pose.translation.z + o.half.z > 0.0) {
                if rects_overlap(at, (o.pose.translation.vector.xy(), o.pose.rotation.euler_angles().2, o.half.xy())) {
                    bail!(
                        "task '{}' starts against object '{}' of zone '{}': the robot standing there needs {:.2} H clear ahead, {:.2} H behind and {:.2} H to each side, up to {START_HEADROOM} H",
                        t.name,
                        o.name,
                        o.zone,
                        START_FOOTPRINT[0],
                        START_FOOTPRINT[1],
                        START_FOOTPRINT[2]
                    );
                }
            }
        }
        Ok(scene)
    }

    pub fn task(&self, name: &str) -> Result<&Task> {
        self.tasks.iter().find(|t| t.name == name).with_context(|| {
            let names: Vec<&str> = self.tasks.iter().map(|t| t.name.as_str()).collect();
            format!("scene '{}' has no task '{name}' (have: {})", self.name, names.join(", "))
        })
    }
}
